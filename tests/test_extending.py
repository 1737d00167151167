"""docs/extending.md's recipes, done: a new parameter block with a compiled sensor reading
that reads its record by name, and every code name the page cites exists."""

import importlib
import re
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from tactile_recovery.errors import ConfigError
from tactile_recovery.parameters import block, markdown_table, param, record
from tactile_recovery.sensing.sensors import rand_normal, trial_seeds

DOC = (Path(__file__).resolve().parents[1] / "docs" / "extending.md").read_text()


@block("barometer")
class BarometerParams:
    """A barometer, declared as the recipe says."""

    noise_std: float = param(0.1, "m", "altitude noise", lo=0, hi=100)
    rate: float = param(50.0, "Hz", "readings per second", lo=0, hi=1000, lo_open=True)
    offset: float = param(0.0, "m", "the reading's bias", lo=-100, hi=100)

    def check(self) -> None:
        if self.noise_std == 0 and self.offset != 0:
            raise ConfigError("barometer.offset: needs noise_std > 0 (a toy rule joining two)")

    def record(self, dt: float):
        return record(noise_std=self.noise_std, per_step=self.rate * dt, offset=self.offset)


@njit(cache=False)
def barometer_read(x, bp, rng):
    """The compiled reading: altitude plus bias and noise, the record read by name."""
    return x[2] + bp.offset + bp.noise_std * rand_normal(rng)


def test_a_declared_block_validates_reads_toml_and_documents_itself():
    b = BarometerParams(noise_std=0.2)
    assert b.rate == 50.0 and isinstance(b.noise_std, float)
    with pytest.raises(ConfigError, match=r"barometer.rate: 0.0 is out of range \(0, 1000\]"):
        BarometerParams(rate=0.0)
    with pytest.raises(ConfigError, match="barometer.offset: needs noise_std"):
        BarometerParams(noise_std=0.0, offset=1.0)
    got = BarometerParams.from_table({"rate": 20}, "s.toml: barometer")
    assert got.rate == 20.0
    with pytest.raises(ConfigError, match=r"s.toml: barometer: unknown key 'rte'"):
        BarometerParams.from_table({"rte": 20}, "s.toml: barometer")
    with pytest.raises(ConfigError, match=r"s.toml: barometer.rate: expected a number"):
        BarometerParams.from_table({"rate": "fast"}, "s.toml: barometer")
    with pytest.raises(ConfigError, match=r"barometer.rate: must be finite"):
        BarometerParams.from_table({"rate": float("nan")}, "s.toml: barometer")
    table = markdown_table(BarometerParams)
    assert "| `rate` | `50.0` | Hz | (0, 1000] | readings per second |" in table


def test_a_sensor_kernel_reads_its_record_by_name_with_the_trials_own_noise():
    bp = BarometerParams(noise_std=0.5, offset=0.25).record(0.002)
    assert bp.per_step == pytest.approx(0.1)
    x = np.zeros(17)
    x[2] = 3.0
    rng = trial_seeds(7, 0, 1)[0]
    reads = np.array([barometer_read(x, bp, rng) for _ in range(4000)])
    assert reads.mean() == pytest.approx(3.25, abs=0.03)
    assert reads.std() == pytest.approx(0.5, rel=0.05)
    again = trial_seeds(7, 0, 1)[0]
    assert barometer_read(x, bp, again) == reads[0]  # a function of (seed, trial) only


def test_every_name_the_recipes_cite_exists():
    """Each code name in backticks is a module attribute, a field of the loop's arrays or
    records, or a scenario key: the recipes point at places that exist."""
    from tactile_recovery.experiments.scenario import BLOCKS
    from tactile_recovery.simulation.loop import LOG_FIELDS, LOOP_STATE, TrialArrays

    modules = ["tactile_recovery.parameters", "tactile_recovery.simulation.loop",
               "tactile_recovery.simulation.simulator", "tactile_recovery.control.cascade",
               "tactile_recovery.control.reflex", "tactile_recovery.estimation.kf",
               "tactile_recovery.estimation.filter", "tactile_recovery.sensing.sensors",
               "tactile_recovery.experiments.scenario", "tactile_recovery.simulation",
               "tactile_recovery.planning.field"]
    known = set()
    for m in modules:
        known.update(vars(importlib.import_module(m)))
    known.update(TrialArrays._fields, LOOP_STATE.names, LOG_FIELDS)
    records = {"ep": BLOCKS["estimator"]().record(0.002, BLOCKS["sensors"]())}
    keys = {f"{name}.{k}" for name, cls in BLOCKS.items() for k in cls.KEYS}
    members = {"Block": BarometerParams, "Param": importlib.import_module(
        "tactile_recovery.parameters").Param}
    missing = []
    for name in set(re.findall(r"`([A-Za-z_][\w.]*)`", DOC)):
        head, _, rest = name.partition(".")
        if name.endswith(".py") or name in keys:
            continue
        if head == "tactile_recovery":
            mod, _, attr = name.rpartition(".")
            ok = hasattr(importlib.import_module(mod), attr)
        elif head in records:
            ok = rest in records[head].dtype.names
        elif rest:
            owner = members.get(head) or next((getattr(importlib.import_module(m), head)
                                               for m in modules
                                               if hasattr(importlib.import_module(m), head)), None)
            ok = owner is not None and (hasattr(owner, rest) or rest in getattr(owner, "_fields", ()))
        else:
            ok = name in known
        if not ok:
            missing.append(name)
    assert not missing, missing
    root = Path(__file__).resolve().parents[1]
    for path in re.findall(r"`((?:tactile_recovery|scripts)/[\w/]+\.py)`", DOC):
        assert (root / "src" / path).is_file() or (root / path).is_file(), path

"""Shipped scenarios behave; malformed scenarios get one clear line and exit code 2."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tactile_recovery.cli import main
from tactile_recovery.experiments.metrics import vertex_heights
from tactile_recovery.experiments.scenario import ConfigError, load_scenario
from tactile_recovery.simulation import SimLog

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "scenarios"


def test_wall_4ms_touches_with_the_front_vertices_and_stays_off_the_ground():
    sc = load_scenario(SCEN / "wall-4ms.toml")
    log = sc.run()
    flags = log.contact_flags[:, 0]
    first = np.argmax((flags == 1).any(axis=1))
    assert first > 0
    # the two front vertices, within the first 4 ms of the contact (which meets the wall
    # first turns on hundredths of a degree of yaw)
    assert np.flatnonzero((flags[first:first + 3] == 1).any(axis=0)).tolist() == [1, 3]
    assert log.velocity[first - 1, 0, 0] == pytest.approx(4.0, abs=0.05)  # at 4 m/s
    t_impact = log.time[first]
    window = (log.time >= t_impact) & (log.time <= t_impact + 0.2)
    assert not (flags[window] == 2).any()  # no ground contact within 0.2 s of the impact
    assert vertex_heights(log, sc.vehicle.vertices)[window, 0].min() > 0.5
    assert log.status_names == ["completed"]


def test_hover_scenario_reaches_its_reference():
    log = load_scenario(SCEN / "hover.toml").run()
    np.testing.assert_allclose(log.final_state[0, 0:3], [0, 0, 1.0], atol=0.01)


def test_run_writes_the_documented_files(tmp_path):
    out = tmp_path / "wall"
    rc = main(["run", str(SCEN / "wall-4ms.toml"), "--out", str(out), "--plot", "--trials", "3"])
    assert rc == 0
    log = SimLog.load(out / "log.npz")
    T = log.time.shape[0]
    assert log.position.shape == (T, 3, 3)
    assert log.contact_flags.shape == (T, 3, 12)
    assert log.vertex_force.shape == (T, 3, 12, 3)
    with np.load(out / "log.npz") as data:
        # every array but fault_draws, which only a log with [lo, hi] fault ranges has
        assert set(SimLog.ARRAYS) - {"fault_draws"} | {"status_names"} == set(data.files)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_trials"] == 3
    assert [t["status"] for t in summary["trials"]] == ["completed"] * 3
    assert set(summary["trials"][0]["first_contact_vertices"]) <= {1, 3}  # front ones
    assert summary["trials"][0]["first_contact_vertices"]
    for name in ("position", "velocity", "attitude", "body_rates", "motor_thrusts", "contacts"):
        png = out / f"{name}.png"
        assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_trials_draw_their_jitter_from_seed_and_index_only():
    sc = load_scenario(SCEN / "wall-4ms.toml")
    sc.initial["position_jitter"] = [0.0, 0.2, 0.1]
    x_all, _, _ = sc.build(trials=8)
    x_tail, _, _ = sc.build(trials=3, first=5)
    np.testing.assert_array_equal(x_all[5:], x_tail)
    assert np.ptp(x_all[:, 1]) > 0.05


BAD = [
    ("trials = 0", "trials: 0 is out of range"),
    ("trials = 2.5", "trials: expected an integer"),
    ('trials = "many"', "trials: expected an integer"),
    ("colour = 3", "unknown key 'colour'"),
    ("[sim]\nduration = nan", "sim.duration: must be finite"),
    ("[sim]\nduration = -1.0", "sim.duration: -1.0 is out of range"),
    ("[sim]\nsubsteps = 0", "sim.substeps: 0 is out of range"),
    ("[sim]\nlog_rate = 300.0", "sim.log_rate: 300 Hz must divide the control rate 500 Hz"),
    ("[vehicle]\nmass = -0.3", "vehicle.mass: -0.3 is out of range"),
    ("[vehicle]\nmass = 5.0", "vehicle.thrust_max: total 10.40 N cannot lift 5.0 kg"),
    ("[vehicle]\nwingspan = 1.0", "vehicle: unknown key 'wingspan'"),
    ("[vehicle]\ninertia = [1.0, 2.0]", "vehicle.inertia: expected 3 numbers (the diagonal) or a 3x3 matrix"),
    ("[vehicle]\npreset = \"x500\"", "vehicle.preset: 'x500' is not one of ['tensegrity']"),
    ("[contact]\ndamping_model = \"magic\"", "contact.damping_model: 'magic' is not one of"),
    ("[contact]\nstiffness = inf", "contact.stiffness: must be finite"),
    ("[controller]\nmax_tilt_deg = 95.0", "controller.max_tilt_deg: 95.0 is out of range"),
    ("[initial]\nposition = [0, 0]", "initial.position: expected a list of 3 numbers"),
    ("[initial]\nvelocity = [0, \"a\", 0]", "initial.velocity[1]: expected a number"),
    ("[reference]\ntype = \"circle\"", "reference.type: 'circle' is not one of"),
    ("[[obstacles]]\ntype = \"box\"\ncenter = [0, 0, 0]", "obstacles[0].size: missing"),
    ("[[obstacles]]\ntype = \"torus\"", "obstacles[0].type: 'torus' is not one of"),
    ("[[obstacles]]\ntype = \"cylinder\"\ncenter = [0,0,0]\nradius = -1.0\nlength = 1.0",
     "obstacles[0].radius: -1.0 is out of range"),
    ("[[obstacles]]\ntype = \"wall\"\npoint = [0,0,0]\nnormal = [0,0,0]",
     "obstacles[0].normal: must be non-zero"),
    ("[[obstacles]]\ntype = \"compound\"\n[[obstacles.parts]]\ntype = \"compound\"",
     "obstacles[0].parts[0].type: 'compound' is not one of"),
    ("[world]\nground = 1", "world.ground: expected true or false"),
    ("[sensors]\ntactile_vertices = [1, 12]",
     "sensors.tactile_vertices: must be distinct vertex indices in [0, 11]"),
    ("[sensors]\ntactile_threshold = 0.0", "sensors.tactile_threshold: 0.0 is out of range"),
    ("[sensors]\nmocap_rate = 1000.0", "sensors.mocap_rate: at most the control rate 500 Hz"),
    ("[sensors]\nsonar = true", "sensors: unknown key 'sonar'"),
    ("[estimator]\nimpulse_model = \"guess\"", "estimator.impulse_model: 'guess' is not one of"),
    ("[estimator]\nrestitution = 1.2", "estimator.restitution: 1.2 is out of range"),
    ("[estimator]\nenabled = \"yes\"", "estimator.enabled: expected true or false"),
]


def _write(tmp_path, extra):
    """A scenario that is valid but for ``extra`` (which fails validation before any run)."""
    p = tmp_path / "bad.toml"
    p.write_text(extra + "\n" if extra.startswith("[") else extra + '\nname = "t"\n')
    return p


@pytest.mark.parametrize("extra, message", BAD)
def test_malformed_scenarios_are_rejected_with_one_line(tmp_path, capsys, extra, message):
    path = _write(tmp_path, extra)
    rc = main(["run", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("tactile-recovery: error: ")
    assert str(path) in err
    assert message in err, err
    assert not (tmp_path / "out" / "log.npz").exists()


def test_malformed_toml_missing_file_and_bad_options(tmp_path, capsys):
    p = tmp_path / "broken.toml"
    p.write_text("trials = [1,\n")
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "malformed TOML" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "no such scenario file" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["run", str(SCEN / "hover.toml"), "--out", str(tmp_path / "o"), "--trials", "-3"])
    assert exc.value.code == 2


def test_the_console_script_exits_2_with_one_line(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("trials = -1\n")
    r = subprocess.run([sys.executable, "-m", "tactile_recovery", "run", str(p), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0
    assert "trials: -1 is out of range [1, 1e+06]" in r.stderr
    assert "Traceback" not in r.stderr


def test_every_shipped_scenario_loads():
    for path in SCEN.glob("*.toml"):
        sc = load_scenario(path)
        assert sc.name == path.stem


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)

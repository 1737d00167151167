"""Identification of e and mu (paper section 3): the fit, the simulated dataset, the CLI."""

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tactile_recovery import VehicleParams
from tactile_recovery.cli import main
from tactile_recovery.experiments.identification import (
    COLUMNS,
    generate_collisions,
    identify,
    read_collisions,
    touched_mask,
    write_parquet,
)
from tactile_recovery.estimation.impulse import impulse_batch
from tactile_recovery.errors import ConfigError
from tactile_recovery.math3d import rotmat

VEH = VehicleParams()


def synthetic(e, mu, model, n=300, noise=0.01, seed=0):
    """Collisions made by the impulse model itself, from random pre-states, plus noise."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    R = rotmat(q)
    v = rng.normal(0, 3, size=(n, 3))
    w = rng.normal(0, 3, size=(n, 3))
    # touch the one or two vertices that approach their assumed surface fastest
    r = np.einsum("bij,vj->bvi", R, VEH.vertices)
    nrm = -np.einsum("bij,vj->bvi", R, VEH.vertex_normals)
    vn = np.einsum("bvi,bvi->bv", v[:, None] + np.cross(w[:, None], r), nrm)
    order = np.argsort(vn, axis=1)
    active = np.zeros((n, VEH.n_vertices), bool)
    active[np.arange(n), order[:, 0]] = True
    two = rng.random(n) < 0.5
    active[np.flatnonzero(two), order[two, 1]] = True
    dv, dw = impulse_batch(v, w, q, active, VEH, e, mu, model)
    v_post = v + dv + rng.normal(0, noise, size=(n, 3))
    w_post = w + dw + rng.normal(0, noise / VEH.shell_radius, size=(n, 3))
    cols = {"trial": np.arange(n)}
    for i, a in enumerate("xyz"):
        cols[f"v_pre_{a}"], cols[f"w_pre_{a}"] = v[:, i], w[:, i]
        cols[f"v_post_{a}"], cols[f"w_post_{a}"] = v_post[:, i], w_post[:, i]
    for i, a in enumerate("wxyz"):
        cols[f"q_{a}"] = q[:, i]
    cols["touched"] = (active * (1 << np.arange(VEH.n_vertices))).sum(axis=1).astype(np.uint16)
    cols["speed"] = np.linalg.norm(v, axis=1)
    cols["contact_duration"] = np.full(n, 0.016)
    return cols


def test_touched_mask_reads_bits():
    m = touched_mask(np.array([0b1010, 1 << 11], dtype=np.uint16), 12)
    assert m[0].nonzero()[0].tolist() == [1, 3]
    assert m[1].nonzero()[0].tolist() == [11]


@pytest.mark.parametrize("model", ["simultaneous", "paper"])
def test_identify_recovers_e_and_mu_of_the_impulse_model(model):
    cols = synthetic(0.7, 0.2, model)
    r = identify(cols, model=model)
    assert r["n"] == 300 and r["model"] == model and r["success"]
    assert abs(r["e"] - 0.7) < 0.01 and abs(r["mu"] - 0.2) < 0.01
    # the standard deviations are honest: small, and they cover the error
    assert 0 < r["e_sd"] < 0.01 and 0 < r["mu_sd"] < 0.01
    assert abs(r["e"] - 0.7) < 4 * r["e_sd"] and abs(r["mu"] - 0.2) < 4 * r["mu_sd"]
    # the residual is the noise (0.01 m/s per axis): sqrt(3) * 0.01
    assert 0.012 < r["rms_v"] < 0.022 and r["rms_v_null"] > 1.0
    # a start far off does not matter
    r2 = identify(cols, model=model, e0=0.2, mu0=1.5)
    assert abs(r2["e"] - r["e"]) < 1e-3 and abs(r2["mu"] - r["mu"]) < 1e-3


def test_identify_tells_the_models_apart():
    # data of the simultaneous model fitted with the paper's model: a worse fit
    cols = synthetic(0.7, 0.2, "simultaneous")
    right, wrong = identify(cols, model="simultaneous"), identify(cols, model="paper")
    assert wrong["rms_v"] > 5 * right["rms_v"]


def test_identify_rejects_bad_input():
    cols = synthetic(0.7, 0.2, "simultaneous", n=1)
    with pytest.raises(ValueError, match="at least 2"):
        identify(cols)
    with pytest.raises(ValueError, match="model"):
        identify(synthetic(0.7, 0.2, "paper", n=5), model="eq5")


@pytest.fixture(scope="module")
def simulated():
    return [generate_collisions(100, seed=s) for s in (0, 1)]


def test_generate_collisions_rows_are_impacts(simulated):
    cols = simulated[0]
    n = len(cols["trial"])
    assert n >= 95  # hardly any trial is dropped
    for c in COLUMNS:
        assert len(cols[c]) == n and np.isfinite(np.asarray(cols[c], float)).all()
    assert cols["touched"].dtype == np.uint16 and np.all(cols["touched"] > 0)
    assert np.all(cols["touched"] < 1 << 12)
    # the wall is x = 0 facing -x: approaching before, leaving after
    assert np.all(cols["v_pre_x"] > 0.5) and np.all(cols["v_post_x"] < 0)
    assert np.all((cols["speed"] >= 1) & (cols["speed"] <= 8))
    v_pre = np.column_stack([cols[f"v_pre_{a}"] for a in "xyz"])
    np.testing.assert_allclose(np.linalg.norm(v_pre, axis=1), cols["speed"], atol=0.02)
    assert np.all((cols["contact_duration"] > 0.005) & (cols["contact_duration"] < 0.05))
    # trial k depends on (seed, k) only: a smaller batch gives the same first rows
    few = generate_collisions(3, seed=0)
    for c in ("v_pre_x", "w_pre_y", "q_z", "v_post_x", "w_post_z", "touched"):
        np.testing.assert_allclose(few[c], cols[c][:3], atol=1e-12)


def test_angular_velocity_is_world_frame():
    # before the contact the body is torque-free, so its world-frame angular momentum
    # R I omega_body stays what it was at the start; I_w w_pre equals it only if w_pre is
    # the world-frame angular velocity
    from tactile_recovery.math3d import quat_from_euler

    cols = generate_collisions(2, seed=5)
    rng = np.random.default_rng([5, 0])  # trial 0's draws, in generate_collisions' order
    rng.uniform(1, 8)  # speed
    rng.uniform(size=2)  # approach direction
    roll, pitch, yaw = np.radians(rng.uniform(-10, 10, size=3))
    omega = rng.normal(0, 3, size=3)
    L0 = rotmat(quat_from_euler(roll, pitch, yaw)) @ VEH.inertia @ omega
    R = rotmat(np.array([cols[f"q_{a}"][0] for a in "wxyz"]))
    w = np.array([cols[f"w_pre_{a}"][0] for a in "xyz"])
    np.testing.assert_allclose(R @ VEH.inertia @ R.T @ w, L0, atol=2e-3 * np.linalg.norm(L0))


def test_identify_on_compliant_simulator_is_stable(simulated):
    fits = [identify(c) for c in simulated]
    for r in fits:
        assert 0.5 < r["e"] < 1.0
        assert r["e_sd"] < 0.05 and r["mu_sd"] < 0.05
        assert 0.0 <= r["mu"] < 0.3
        assert r["rms_v"] < 0.3 * r["rms_v_null"]  # the jump explains most of the change
    assert abs(fits[0]["e"] - fits[1]["e"]) < 0.05


def test_parquet_round_trip_and_validation(tmp_path, simulated):
    cols = simulated[0]
    path = write_parquet(cols, tmp_path / "d.parquet")
    back = read_collisions(path)
    for c in COLUMNS:
        np.testing.assert_array_equal(back[c], cols[c])
    assert back["touched"].dtype == np.uint16
    with pytest.raises(ConfigError, match="no such file"):
        read_collisions(tmp_path / "none.parquet")
    bad = dict(cols)
    bad["w_post_y"] = bad["w_post_y"].copy()
    bad["w_post_y"][7] = np.nan
    write_parquet(bad, tmp_path / "nan.parquet")
    with pytest.raises(ConfigError, match=r"nan.parquet: column 'w_post_y': NaN or inf in row 7"):
        read_collisions(tmp_path / "nan.parquet")


def _one_error_line(capsys, *words):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("tactile-recovery") and "error: " in err
    for w in words:
        assert w in err
    return err


def test_cli_round_trip(tmp_path, capsys):
    data = tmp_path / "d.parquet"
    assert main(["collisions", "--out", str(data), "--n", "20", "--seed", "3",
                 "--speed-min", "2", "--speed-max", "6"]) == 0
    out = capsys.readouterr().out
    assert "wrote" in out and data.is_file()
    table = pq.read_table(data)
    assert set(COLUMNS) <= set(table.column_names)
    assert table.schema.metadata[b"seed"] == b"3"
    assert np.all((table.column("speed").to_numpy() >= 2) & (table.column("speed").to_numpy() <= 6))
    js = tmp_path / "fit.json"
    assert main(["identify", str(data), "--model", "paper", "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "e  = " in out and "mu = " in out and "RMS residual" in out and "paper" in out
    r = json.loads(js.read_text())
    assert r["model"] == "paper" and r["n"] == table.num_rows and "+-" not in r
    assert main(["identify", str(data)]) == 0
    assert "simultaneous" in capsys.readouterr().out


def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys):
    assert main(["identify", str(tmp_path / "missing.parquet")]) == 2
    _one_error_line(capsys, "missing.parquet", "no such file")

    junk = tmp_path / "junk.parquet"
    junk.write_bytes(b"PAR1 this is not parquet at all PAR1")
    assert main(["identify", str(junk)]) == 2
    _one_error_line(capsys, "junk.parquet", "Parquet")

    cols = synthetic(0.7, 0.2, "simultaneous", n=10)
    del cols["v_post_z"]
    short = tmp_path / "short.parquet"
    pq.write_table(pa.table(cols), short)
    assert main(["identify", str(short)]) == 2
    _one_error_line(capsys, "short.parquet", "'v_post_z'", "missing")

    cols = synthetic(0.7, 0.2, "simultaneous", n=10)
    cols["q_x"] = cols["q_x"].copy()
    cols["q_x"][3] = np.nan
    nan = tmp_path / "nan.parquet"
    write_parquet(cols, nan)
    assert main(["identify", str(nan)]) == 2
    _one_error_line(capsys, "nan.parquet", "'q_x'", "NaN")

    assert main(["collisions", "--out", str(tmp_path / "x.parquet"), "--speed-min", "5",
                 "--speed-max", "2"]) == 2
    _one_error_line(capsys, "--speed-min")
    with pytest.raises(SystemExit) as exc:
        main(["collisions", "--out", str(tmp_path / "x.parquet"), "--n", "0"])
    assert exc.value.code == 2
    _one_error_line(capsys, "--n")

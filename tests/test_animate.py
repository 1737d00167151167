"""`animate`: the vehicle geometry the log now keeps, the GIF/MP4 it writes (frame count,
size, vertices lit only in contact) and the command line's errors."""

import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tactile_recovery import VehicleParams, hover_state, simulate
from tactile_recovery.cli import main
from tactile_recovery.experiments.scenario import load_scenario
from tactile_recovery.simulation.simulator import SimLog, SimOptions
from tactile_recovery.vehicle.params import tensegrity_strings
from tactile_recovery.viz.animate import animate

SCEN = Path(__file__).resolve().parents[1] / "scenarios"


@pytest.fixture(scope="module")
def wall(tmp_path_factory):
    """Two trials of the 4 m/s wall impact (first contact about 0.35 s), saved to DIR/log.npz."""
    sc = load_scenario(SCEN / "wall-4ms.toml")
    sc.sim.duration = 0.8
    log = sc.run(trials=2)
    d = tmp_path_factory.mktemp("wall")
    log.save(d / "log.npz")
    return log, d


def _gif(path):
    im = Image.open(path)
    frames = []
    for k in range(im.n_frames):
        im.seek(k)
        frames.append(np.asarray(im.convert("RGB")))
    return im.size, frames


def _red_pixels(frame):
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return int(np.sum((r > 200) & (g < 80) & (b < 80)))


def test_strings_are_the_icosahedron_edges_not_between_parallel_rods():
    veh = VehicleParams()
    v, rods = veh.vertices, veh.rods
    s = tensegrity_strings(v, rods)
    assert s.shape == (24, 2) and np.array_equal(veh.strings, s)
    assert np.array_equal(np.bincount(s.ravel(), minlength=12), np.full(12, 4))
    np.testing.assert_allclose(np.linalg.norm(v[s[:, 0]] - v[s[:, 1]], axis=1),
                               veh.rod_length * np.sqrt(3 / 8))
    axis = {i: int(np.argmax(np.abs(v[a] - v[b]))) for a, b in rods for i in (a, b)}
    assert all(axis[a] != axis[b] for a, b in s)  # never between parallel rods
    # the icosahedron's 30 edges are its 30 shortest vertex pairs: the strings and the 6
    # pairs joining the ends of parallel rods
    pairs = [(i, j) for i in range(12) for j in range(i + 1, 12)]
    d = [np.linalg.norm(v[i] - v[j]) for i, j in pairs]
    edges = {pairs[k] for k in np.argsort(d)[:30]}
    parallel = {(i, j) for i, j in edges if axis[i] == axis[j]}
    assert len(parallel) == 6 and edges - parallel == {tuple(p) for p in s}


def test_log_keeps_the_vehicle_geometry_and_the_ground(tmp_path, wall):
    veh = VehicleParams(rod_length=0.3, rotor_positions=np.array(
        [[0.07, 0.05, 0.0], [-0.07, 0.05, 0.0], [-0.07, -0.05, 0.0], [0.07, -0.05, 0.0]]))
    x0 = hover_state(veh, [0.0, 0.0, 1.0])
    log = simulate(x0, np.r_[x0[:3], 0, 0, 0, 0], veh, options=SimOptions(duration=0.02))
    np.testing.assert_array_equal(log.vertices, veh.vertices)
    np.testing.assert_array_equal(log.rods, np.array(veh.rods))
    np.testing.assert_array_equal(log.rotor_positions, veh.rotor_positions)
    log.meta["ground"] = False
    log.save(tmp_path / "log.npz")
    back = SimLog.load(tmp_path / "log.npz")
    np.testing.assert_array_equal(back.vertices, veh.vertices)
    np.testing.assert_array_equal(back.rotor_positions, veh.rotor_positions)
    assert back.ground is False and back.packed_world().ground_group == -1
    one = wall[0].trial(1)
    assert one.position.shape[1] == 1 and one.vertices.shape == (12, 3) and one.rods.shape == (6, 2)
    assert one.ground is True


def test_old_logs_without_the_geometry_still_load(tmp_path, wall):
    with np.load(wall[1] / "log.npz") as data:
        assert {"vertices", "rods", "rotor_positions", "ground"} <= set(data.files)
        old = {k: data[k] for k in data.files if k not in SimLog.OPTIONAL}
    np.savez_compressed(tmp_path / "old.npz", **old)
    log = SimLog.load(tmp_path / "old.npz")
    default = VehicleParams()
    np.testing.assert_array_equal(log.vertices, default.vertices)
    np.testing.assert_array_equal(log.rotor_positions, default.rotor_positions)
    assert log.ground is True and log.packed_world().ground_group == 0
    out = animate(log, tmp_path / "old.gif", start=0.3, end=0.4, size=(160, 120))
    assert Image.open(out).n_frames == 2


def test_gif_has_the_frames_of_the_window_at_the_requested_size(tmp_path, wall):
    log, _ = wall
    out = animate(log, tmp_path / "a.gif", start=0.1, end=0.6, fps=20, size=(320, 240))
    assert out == tmp_path / "a.gif"
    size, frames = _gif(out)
    assert size == (320, 240) and len(frames) == 10 and frames[0].shape == (240, 320, 3)
    assert Image.open(out).info["duration"] == 50  # ms per frame at 20 fps
    # slow motion: 0.2 s of simulation at half speed is 0.4 s of video, 4 frames at 10 fps;
    # the window's end is clamped to the trial's end (0.8 s): 0.7-0.8 s is 2 frames
    _, slow = _gif(animate(log, tmp_path / "b.gif", trial=1, start=0.3, end=0.5, fps=10, speed=0.5,
                           size=(200, 160), camera="fit"))
    assert len(slow) == 4 and slow[0].shape == (160, 200, 3)
    _, tail = _gif(animate(log, tmp_path / "c.gif", start=0.7, end=5.0, fps=20, size=(96, 64)))
    assert len(tail) == 2
    assert not np.array_equal(frames[0], frames[-1])  # the vehicle moved


def test_vertices_are_lit_red_exactly_while_in_contact(tmp_path, wall):
    log, _ = wall
    rows = np.nonzero(log.contact_flags[:, 0].any(axis=1))[0]
    t_c = float(log.time[rows[0]])
    assert 0.2 < t_c < 0.5
    # frames every 0.05 s from t_c - 0.09: a frame is lit when a log row since the frame
    # before (t - 0.05, t] has a vertex in contact
    start, step = t_c - 0.09, 0.05
    _, frames = _gif(animate(log, tmp_path / "lit.gif", start=start, end=t_c + 0.26, fps=20,
                             size=(320, 240)))
    times = start + step * np.arange(len(frames))
    touching = log.contact_flags[:, 0].any(axis=1)
    expected = [bool(touching[(log.time > t - step) & (log.time <= t)].any()) for t in times]
    assert expected == [False, False, True, True, False, False, False]  # before, at, after
    red = [_red_pixels(f) for f in frames]
    assert [r > 15 for r in red] == expected and all(r == 0 for r, e in zip(red, expected) if not e), red


def test_mp4_has_the_frames_and_size(tmp_path, wall):
    ffmpeg = pytest.importorskip("imageio_ffmpeg")
    out = animate(wall[0], tmp_path / "a.mp4", start=0.2, end=0.5, fps=20, size=(320, 240))
    n, _ = ffmpeg.count_frames_and_secs(str(out))
    meta = next(ffmpeg.read_frames(str(out)))
    assert n == 6 and tuple(meta["size"]) == (320, 240)


def _run(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    return rc, capsys.readouterr()


def test_cli_writes_the_animation(tmp_path, wall, capsys):
    out = tmp_path / "cli.gif"
    rc, cap = _run(["animate", str(wall[1] / "log.npz"), "--out", str(out), "--start", "0.3",
                    "--end", "0.45", "--size", "160x120", "--trial", "1"], capsys)
    assert rc == 0 and "wrote" in cap.out and cap.err == ""
    size, frames = _gif(out)
    assert size == (160, 120) and len(frames) == 3


def test_mp4_without_imageio_ffmpeg_says_what_to_install(tmp_path, wall, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # the import fails
    out = tmp_path / "a.mp4"
    rc, cap = _run(["animate", str(wall[1]), "--out", str(out)], capsys)
    assert rc == 2 and not out.exists()
    assert len(cap.err.strip().splitlines()) == 1
    assert "tactile-recovery[video]" in cap.err and ".gif" in cap.err


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, wall, capsys):
    log = str(wall[1] / "log.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    (tmp_path / "text.npz").write_text("not a zip\n")
    gif = str(tmp_path / "x.gif")
    folder = tmp_path / "already.gif"
    folder.mkdir()
    cases = [
        ([str(tmp_path / "missing.npz"), "--out", gif], "no such file"),
        ([str(tmp_path / "other.npz"), "--out", gif], "not a simulation log"),
        ([str(tmp_path / "text.npz"), "--out", gif], "not a simulation log"),
        ([log, "--out", gif, "--trial", "2"], "--trial: 2 is not a trial"),
        ([log, "--out", str(tmp_path / "x.avi")], "unknown format '.avi'"),
        ([log, "--out", gif, "--start", "0.5", "--end", "0.4"], "--end: 0.4 s is not after"),
        ([log, "--out", gif, "--start", "0.9"], "--start: 0.9 s is outside trial 0"),
        ([log, "--out", gif, "--start", "-1"], "--start"),
        ([log, "--out", gif, "--size", "640"], "--size"),
        ([log, "--out", str(tmp_path / "x.mp4"), "--size", "321x240"], "even width and height"),
        ([log, "--out", str(tmp_path / "nodir" / "x.gif")], "does not exist"),
        ([log, "--out", str(tmp_path)], "unknown format"),
        ([log, "--out", str(folder)], "is a folder"),
    ]
    for args, fragment in cases:
        rc, cap = _run(["animate", *args], capsys)
        lines = cap.err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and fragment in lines[0], (args, cap.err)
        assert lines[0].startswith("tactile-recovery")
    assert not (tmp_path / "x.gif").exists()

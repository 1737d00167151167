"""Campaigns (docs/campaigns.md): seeds from the trial's identity only, identical tables for
any workers, chunking, interruption or Dask; one-line errors for malformed campaign files."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tactile_recovery.cli import main
from tactile_recovery.errors import ConfigError
from tactile_recovery.experiments.campaign import cell_seed, load_campaign, run_campaign
from tactile_recovery.experiments.runners import BLAS_THREADS, _submit_all, _worker_threads

ROOT = Path(__file__).resolve().parents[1]

# a short wall impact: sensor noise makes every trial different
SCENARIO = """
name = "tiny"
[sim]
duration = 0.3
log_rate = 50
[initial]
position = [-0.5, 0.0, 1.0]
velocity = [3.0, 0.0, 0.0]
[reference]
type = "line"
velocity = [3.0, 0.0, 0.0]
[[obstacles]]
type = "wall"
point = [0.0, 0.0, 0.0]
normal = [-1.0, 0.0, 0.0]
"""

# six chunks of some tenths of a second each: long enough to be killed half-way
SLOW_SCENARIO = """
name = "slow"
[sim]
duration = 10.0
substeps = 80
adaptive_substeps = false  # slow for real: 80 substeps in free flight too
log_rate = 10
[initial]
position = [-0.5, 0.3, 0.8]
[reference]
type = "hover"
position = [0.0, 0.0, 1.0]
"""


def same(a: pa.Table, b: pa.Table) -> bool:
    """Equal tables, value for value (NaN equal to NaN, unlike Table.equals)."""
    if not a.schema.equals(b.schema) or a.num_rows != b.num_rows:
        return False
    for name in a.column_names:
        x, y = a[name].combine_chunks(), b[name].combine_chunks()
        if pa.types.is_floating(x.type):
            if not np.array_equal(x.to_numpy(zero_copy_only=False), y.to_numpy(zero_copy_only=False),
                                  equal_nan=True):
                return False
        elif not x.equals(y):
            return False
    return True


def campaign_text(chunk=2, seed=1, stiffness="[5000.0, 7000.0]", trials=5, extra=""):
    return f"""
name = "tiny"
scenario = "scenarios/tiny.toml"
seed = {seed}
trials = {trials}
chunk = {chunk}
{extra}
[grid]
"contact.stiffness" = {stiffness}
start = {{ paths = ["initial.position", "reference.start"], values = [[-0.5, 0.0, 1.0], [-0.4, 0.1, 1.0]] }}
"""


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("campaigns")
    (d / "scenarios").mkdir()
    (d / "scenarios" / "tiny.toml").write_text(SCENARIO)
    (d / "scenarios" / "slow.toml").write_text(SLOW_SCENARIO)

    def write(name, text):
        path = d / name
        path.write_text(text)
        return path

    return d, write


@pytest.fixture(scope="module")
def reference(files):
    """The tiny campaign (2 x 2 cells, 5 trials each, chunks of 2), in this process."""
    d, write = files
    path = write("tiny.toml", campaign_text())
    table = run_campaign(path, d / "ref", workers=1)
    return path, table


def test_cells_columns_and_seeds(reference):
    path, table = reference
    camp = load_campaign(path)
    assert [c.values for c in camp.cells] == [
        {"contact.stiffness": 5000.0, "start": [-0.5, 0.0, 1.0]},
        {"contact.stiffness": 5000.0, "start": [-0.4, 0.1, 1.0]},
        {"contact.stiffness": 7000.0, "start": [-0.5, 0.0, 1.0]},
        {"contact.stiffness": 7000.0, "start": [-0.4, 0.1, 1.0]},
    ]
    # a table entry sets every one of its paths
    assert camp.cells[1].document["initial"]["position"] == [-0.4, 0.1, 1.0]
    assert camp.cells[1].document["reference"]["start"] == [-0.4, 0.1, 1.0]
    assert table.num_rows == 20
    assert table.column_names[:6] == ["campaign", "cell", "contact.stiffness", "start", "trial", "seed"]
    assert table.column("cell").to_pylist() == [c for c in range(4) for _ in range(5)]
    assert table.column("trial").to_pylist() == list(range(5)) * 4  # not the chunk-local index
    assert table.column("start").to_pylist()[5] == "[-0.4, 0.1, 1.0]"  # lists as JSON
    seeds = table.column("seed").to_pylist()
    assert seeds[::5] == [cell_seed(1, c.values) for c in camp.cells]
    assert len(set(seeds[::5])) == 4
    # the cells really fly differently: the start moves the first contact earlier
    t = table.column("first_contact_time").to_pylist()
    assert t[5] < t[0]
    with pq.ParquetFile(path.parent / "ref" / "trials.parquet") as f:
        assert f.metadata.num_rows == 20


def test_same_seed_same_table_other_seed_other_noise(files, reference):
    d, write = files
    _, ref = reference
    again = run_campaign(write("again.toml", campaign_text()), d / "again", workers=1)
    assert same(again, ref)
    assert same(pq.read_table(d / "again" / "trials.parquet"), pq.read_table(d / "ref" / "trials.parquet"))
    speeds = ref.column("impact_speed").to_pylist()
    assert len(set(speeds[:5])) == 5  # the trials of a cell differ from each other
    other = run_campaign(write("other.toml", campaign_text(seed=2)), d / "other", workers=1)
    assert other.column("impact_speed").to_pylist() != speeds


def test_adding_a_grid_value_leaves_the_other_cells_as_they_were(files, reference):
    d, write = files
    _, ref = reference
    more = run_campaign(write("more.toml", campaign_text(stiffness="[5000.0, 6000.0, 7000.0]")),
                        d / "more", workers=1)
    assert more.num_rows == 30
    drop = ["cell"]
    old = ref.filter(ref["contact.stiffness"].to_numpy() == 7000.0).drop(drop)
    new = more.filter(more["contact.stiffness"].to_numpy() == 7000.0).drop(drop)
    assert same(new, old)  # the same seeds, the same numbers, though its cells moved


def test_workers_and_chunking_do_not_change_the_table(files, reference):
    d, write = files
    _, ref = reference
    two = run_campaign(write("tiny.toml", campaign_text()), d / "two", workers=2)
    assert same(two, ref)
    c5 = run_campaign(write("c5.toml", campaign_text(chunk=5)), d / "c5", workers=1)
    assert same(c5, ref)
    assert len(list((d / "c5" / "parts").glob("*.parquet"))) == 4
    assert len(list((d / "ref" / "parts").glob("*.parquet"))) == 12


def test_pool_workers_run_numba_and_blas_on_one_thread():
    keys = ("NUMBA_NUM_THREADS", *BLAS_THREADS)
    env = {k: os.environ.get(k) for k in keys}
    pool, futures = _submit_all(2, _worker_threads, [None, None])
    try:
        assert [f.result(timeout=120) for f in futures] == [(1, 1, "1", "1", "1")] * 2
    finally:
        pool.shutdown()
    assert {k: os.environ.get(k) for k in keys} == env  # the parent's are left as they were


def _sweep_cmd(campaign, out, *more):
    return [sys.executable, "-m", "tactile_recovery", "sweep", str(campaign), "--out", str(out),
            "--quiet", *more]


def _parts(folder):
    p = folder / "parts"
    return sorted(n.name for n in p.glob("cell-*.parquet")) if p.is_dir() else []


def _wait_for_a_part(proc, out, timeout=300):
    t0 = time.monotonic()
    while not _parts(out):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout
        time.sleep(0.005)


def test_killed_then_resumed_equals_uninterrupted(files):
    d, write = files
    path = write("slow.toml", 'scenario = "scenarios/slow.toml"\ntrials = 30\nchunk = 5\n')
    whole = run_campaign(path, d / "whole", workers=1)  # also warms the cache
    out = d / "killed"
    proc = subprocess.Popen(_sweep_cmd(path, out, "--workers", "1"), cwd=d,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _wait_for_a_part(proc, out)
    proc.kill()  # SIGKILL: nothing gets to clean up
    proc.wait()
    done = _parts(out)
    assert 1 <= len(done) < 6, done
    assert not (out / "trials.parquet").exists()
    before = {n: (out / "parts" / n).stat().st_ino for n in done}
    # a temp file as a kill in the middle of a write leaves it
    (out / "parts" / f".{done[0]}.1234-deadbeef.tmp").write_bytes(b"PAR1 half")
    r = subprocess.run(_sweep_cmd(path, out, "--workers", "1"), cwd=d, capture_output=True,
                       text=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    assert f"({len(done)} of 6 chunks were already done)" in r.stdout
    assert {n: (out / "parts" / n).stat().st_ino for n in done} == before  # not redone
    assert same(pq.read_table(out / "trials.parquet"), pq.read_table(d / "whole" / "trials.parquet"))
    assert same(pq.read_table(out / "trials.parquet"), whole)
    names = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    assert names == ["campaign.json", "parts"] + [f"parts/{n}" for n in _parts(out)] + \
        ["trials.parquet"]
    assert len(_parts(out)) == 6


def test_ctrl_c_stops_the_pool_and_says_how_to_resume(files):
    d, write = files
    path = d / "slow.toml"
    if not path.exists():
        write("slow.toml", 'scenario = "scenarios/slow.toml"\ntrials = 30\nchunk = 5\n')
    out = d / "interrupted"
    # Ctrl-C as in a terminal: a shell's background job (nohup cmd &) runs with SIGINT
    # ignored, and an ignored signal stays ignored in every child it starts
    proc = subprocess.Popen(_sweep_cmd(path, out, "--workers", "2"), cwd=d,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    _wait_for_a_part(proc, out)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err  # (what it said, should it ever end otherwise)
    assert "run the same command again to resume" in err
    assert len(_parts(out)) < 6


def test_dask_cluster_gives_the_same_table(files, reference, tmp_path, capsys):
    distributed = pytest.importorskip("dask.distributed",
                                      reason="dask is not installed (pip install '.[dask]')")
    path, ref = reference
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        table = run_campaign(path, tmp_path / "dask", dask=cluster.scheduler_address)
        assert same(table, ref)
        # a rerun skips every finished part: nothing is submitted
        rc = main(["sweep", str(path), "--out", str(tmp_path / "dask"), "--dask",
                   cluster.scheduler_address, "--quiet"])
        assert rc == 0
        assert "(12 of 12 chunks were already done)" in capsys.readouterr().out
    assert same(pq.read_table(tmp_path / "dask" / "trials.parquet"),
                pq.read_table(path.parent / "ref" / "trials.parquet"))


def test_a_dask_worker_killed_mid_campaign_changes_nothing(files, tmp_path):
    """A real LocalCluster; one worker process is killed (SIGKILL) once the first chunk is
    in: the scheduler hands its chunks to the other (the nanny restarts it), the campaign
    finishes and its table is the undisturbed run's, number for number."""
    distributed = pytest.importorskip("dask.distributed",
                                      reason="dask is not installed (pip install '.[dask]')")
    from tactile_recovery.experiments.campaign import Progress, execute

    _, write = files
    path = write("slow-dask.toml", 'scenario = "scenarios/slow.toml"\ntrials = 30\nchunk = 5\n')
    whole = run_campaign(path, tmp_path / "whole", workers=1)
    killed = []

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        pids = sorted(client.run(os.getpid).values())

        class KillOne(Progress):
            def chunk(self, name, done, total, trials, trials_left, elapsed):
                if not killed and done < total:
                    os.kill(pids[0], signal.SIGKILL)  # mid-campaign: chunks still running
                    killed.append(done)

        result = execute(path, tmp_path / "dask", dask=client, progress=KillOne())
        after = sorted(client.run(os.getpid).values())
    assert killed and killed[0] < result.units
    assert pids[0] not in after  # that process is gone (its nanny started a new one)
    assert same(result.table, whole)
    assert same(pq.read_table(tmp_path / "dask" / "trials.parquet"),
                pq.read_table(tmp_path / "whole" / "trials.parquet"))


def test_cli_sweep_prints_a_summary(files, reference, capsys):
    d, _ = files
    path, _ = reference
    rc = main(["sweep", str(path), "--out", str(d / "cli"), "--workers", "1", "--trials", "3"])
    assert rc == 0
    out, err = capsys.readouterr()
    assert "tiny: 4 cell(s) x 3 trial(s) = 12 trials" in out
    assert err.splitlines()[-1].startswith("sweep tiny: 8/8 chunks, ")  # the progress line
    assert str(d / "cli" / "trials.parquet") in out
    meta = json.loads((d / "cli" / "campaign.json").read_text())
    assert meta["campaign"]["trials"] == 3 and len(meta["cells"]) == 4
    assert set(meta["versions"]) >= {"tactile_recovery", "numba", "numpy", "pyarrow"}
    # the same folder with another trial count is another campaign
    rc = main(["sweep", str(path), "--out", str(d / "cli"), "--workers", "1", "--trials", "4"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "new --out" in err[0] and "trials" in err[0]


BAD = {
    "unknown key": ('colour = "red"\n' + campaign_text(), "'colour'"),
    "missing scenario": (campaign_text().replace('scenario = "scenarios/tiny.toml"', ""),
                         "scenario: missing"),
    "no such scenario": (campaign_text().replace("tiny.toml", "nope.toml"), "nope.toml"),
    "grid value not a list": (campaign_text(stiffness="5000.0"), "grid.contact.stiffness"),
    "grid value a date": (campaign_text(stiffness="[2024-01-01]"), "grid.contact.stiffness[0]"),
    "empty grid list": (campaign_text(stiffness="[]"), "grid.contact.stiffness"),
    "trials = 0": (campaign_text(trials=0), "trials"),
    "chunk = 0": (campaign_text(chunk=0), "chunk"),
    "malformed TOML": (campaign_text() + "\n[grid\n", "malformed TOML"),
    "path the scenario rejects": (campaign_text(stiffness="[5000.0]").replace(
        '"contact.stiffness"', '"contact.stiffnes"'), "'stiffnes'"),
    "value the scenario rejects": (campaign_text(stiffness="[5000.0, -1.0]"),
                                   "cell 2 (contact.stiffness=-1.0"),
    "the campaign's seed": (campaign_text() + '"seed" = [1, 2]\n', "grid.seed"),
    "a path into a number": (campaign_text() + '"sim.duration.x" = [1.0]\n', "sim.duration"),
    "table entry without values": (campaign_text() + 'x = { paths = ["sim.duration"] }\n',
                                   "grid.x.values"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_malformed_campaigns_exit_2_with_one_line(files, case, capsys):
    d, write = files
    text, key = BAD[case]
    path = write(f"bad-{case.replace(' ', '_')}.toml", text)
    rc = main(["sweep", str(path), "--out", str(d / "bad-out"), "--workers", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1, err
    assert err[0].startswith("tactile-recovery: error: ") and key in err[0], err[0]
    assert str(path) in err[0]


def test_bad_arguments_are_named_as_the_caller_knows_them(reference, tmp_path, capsys):
    path, _ = reference
    with pytest.raises(ConfigError, match=r"^workers: expected an integer >= 1, got 0$"):
        run_campaign(path, tmp_path / "w", workers=0)
    assert main(["sweep", str(path), "--out", str(path)]) == 2  # a file, not a folder
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"tactile-recovery: error: --out: cannot create {path / 'parts'}")


def test_missing_campaign_file_is_one_line(tmp_path, capsys):
    rc = main(["sweep", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "none.toml: no such campaign file" in err[0]


def test_dask_missing_names_the_extra(reference, tmp_path, monkeypatch, capsys):
    path, _ = reference
    monkeypatch.setitem(sys.modules, "dask", None)  # import dask raises ImportError
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    rc = main(["sweep", str(path), "--out", str(tmp_path / "o"), "--dask", "tcp://127.0.0.1:1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "pip install 'tactile-recovery[dask]'" in err[0]

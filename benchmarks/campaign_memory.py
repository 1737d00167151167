"""The client's memory over a large campaign: peak resident memory of the process that runs
a campaign (the one that would be a Dask client), sampled every 20 ms, against the number of
trials -- the work units' results stream to disk as Parquet parts, so only the final table
grows with the campaign (docs/campaigns.md).

    python benchmarks/campaign_memory.py [--trials 20000 200000] [--workers 2] [--dask]

Prints one line per size and, last, a JSON line ``{"trials": [...], "peak_rss_mb": [...],
"run_peak_rss_mb": [...], "table_mb": [...], "wall_s": [...]}``: ``run_peak`` before the
final combine, ``peak`` over the whole run, ``table``: the combined table's size in memory.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time
from pathlib import Path

SCENARIO = """
name = "tiny-hover"
[sim]
duration = 0.02
log_rate = 50
[initial]
position = [0.0, 0.0, 1.0]
position_jitter = [0.1, 0.1, 0.1]
[reference]
type = "hover"
position = [0.0, 0.0, 1.0]
"""


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


class Sampler:
    def __init__(self):
        self.peak, self.stop, self.marks = 0.0, False, {}
        self.thread = threading.Thread(target=self.run, daemon=True)

    def run(self):
        while not self.stop:
            self.peak = max(self.peak, rss_mb())
            time.sleep(0.02)

    def mark(self, name):
        self.marks[name] = max(self.peak, rss_mb())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, nargs="+", default=[20_000, 200_000])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=2000)
    ap.add_argument("--dask", action="store_true", help="on a local Dask cluster")
    args = ap.parse_args()
    from tactile_recovery.experiments import campaign as C

    out = {"trials": [], "peak_rss_mb": [], "run_peak_rss_mb": [], "table_mb": [],
           "wall_s": []}
    cluster = client = None
    if args.dask:
        from dask.distributed import Client, LocalCluster

        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "tiny.toml").write_text(SCENARIO)
        for n in args.trials:
            (d / f"c{n}.toml").write_text(f'scenario = "tiny.toml"\ntrials = {n}\n'
                                          f'chunk = {args.chunk}\nseed = 1\n')
            sampler = Sampler()
            combine = C.store.combine

            def marked(parts, path, sampler=sampler, combine=combine):
                sampler.mark("run")
                return combine(parts, path)

            C.store.combine = marked
            base = rss_mb()
            sampler.thread.start()
            t0 = time.perf_counter()
            try:
                r = C.execute(d / f"c{n}.toml", d / f"o{n}", workers=args.workers, dask=client)
            finally:
                C.store.combine = combine
            wall = time.perf_counter() - t0
            sampler.stop = True
            sampler.thread.join()
            table_mb = r.table.nbytes / 2**20
            print(f"{n:>8} trials: peak RSS {sampler.peak:7.1f} MB (before the combine "
                  f"{sampler.marks['run']:7.1f} MB, at the start {base:6.1f} MB), the table "
                  f"{table_mb:6.1f} MB, {wall:6.1f} s")
            out["trials"].append(n)
            out["peak_rss_mb"].append(round(sampler.peak, 1))
            out["run_peak_rss_mb"].append(round(sampler.marks["run"], 1))
            out["table_mb"].append(round(table_mb, 1))
            out["wall_s"].append(round(wall, 1))
            del r
    if client is not None:
        client.close()
        cluster.close()
    print(json.dumps(out))


if __name__ == "__main__":
    main()

"""Profile the compiled closed loop with Linux ``perf``: a symbol map for numba's code.

numba's machine code lives in anonymous memory, so ``perf report`` shows bare addresses.
This script flies the benchmark's batch (``bench_sim.make_batch``: level flight into a wall
1 m above the ground, 2 s) and, before it exits, writes perf's map of JIT code
``/tmp/perf-<pid>.map`` (``start size name`` a line) for every function linked into the
loop's kernel, which ``perf report`` reads by itself::

    NUMBA_NUM_THREADS=1 perf record -F 2000 -o loop.data \\
        python benchmarks/perf_map.py reflex --trials 1000
    perf report -i loop.data --sort sym

The function names come from the kernel's LLVM modules, which only a fresh compile has: the
script compiles into a new temporary cache (a few minutes) unless ``--cache DIR`` names one
a previous run of this script filled (its names are kept there). Functions numba inlined
(``inline="always"``) count towards their caller. Modes: ``truth`` (the controller on the
true state), ``filter`` (on the collision-aware filter), ``reflex`` (filter and tactile
reflex), ``field`` (bench_sim's field line: the reflex resumes the path's clearance
field), ``free`` and ``free-filter`` (the same without the wall: free flight).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

MODES = ("truth", "filter", "reflex", "field", "free", "free-filter")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=MODES)
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=2, help="runs of the batch profiled")
    ap.add_argument("--cache", type=Path, default=None,
                    help="numba cache folder of an earlier run (default: a fresh one)")
    args = ap.parse_args()
    cache = args.cache or Path(tempfile.mkdtemp(prefix="perf-map-cache-"))
    os.environ["NUMBA_CACHE_DIR"] = str(cache)  # before numba is imported

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_sim
    from tactile_recovery import SimOptions, World, simulate
    from tactile_recovery.control.reflex import ReflexParams
    from tactile_recovery.estimation.kf import EstimatorParams
    from tactile_recovery.planning import FieldParams
    from tactile_recovery.simulation import loop

    kw = {}
    if args.mode in ("filter", "reflex", "field", "free-filter"):
        kw["estimator"] = EstimatorParams()
    if args.mode == "reflex":
        kw["reflex"] = ReflexParams(trigger="tactile")
    if args.mode == "field":  # bench_sim's field line: the reflex resumes the path's field
        kw["reflex"] = ReflexParams(trigger="tactile", after="resume")
    opts = SimOptions(duration=2.0, log_rate=50.0)

    def kw_of(x0):
        if args.mode != "field":
            return kw
        return {**kw, "path": bench_sim.make_paths(x0),
                "field_params": FieldParams(model="clearance", speed=4.0)}

    def world_of(w):
        return World([], ground=True) if args.mode.startswith("free") else w

    veh, x0, ref, world = bench_sim.make_batch(1)
    simulate(x0, ref, veh, world_of(world), options=opts, **kw_of(x0))  # compile or load
    names_file = cache / "perf-map-names.txt"
    libs = [cres.library for cres in loop.simulate_kernel.overloads.values()]
    names = set()
    for lib in libs:  # a fresh compile: the names of every function linked in
        stack, seen = [lib], set()
        while stack:
            lb = stack.pop()
            if id(lb) in seen:
                continue
            seen.add(id(lb))
            module = getattr(lb, "_final_module", None)
            if module is not None:
                names.update(f.name for f in module.functions if not f.is_declaration)
            stack.extend(getattr(lb, "_linking_libraries", []))
    if names:
        names_file.write_text("\n".join(sorted(names)))
    elif names_file.exists():  # loaded from this script's cache: the names it kept
        names = set(names_file.read_text().split())
    else:
        sys.exit(f"perf_map: {cache} holds compiled code but not its names; give a new --cache")

    veh, x0, ref, world = bench_sim.make_batch(args.trials)
    t = time.perf_counter()
    for _ in range(args.repeat):
        simulate(x0, ref, veh, world_of(world), options=opts, **kw_of(x0))
    wall = time.perf_counter() - t
    print(f"{args.mode}: {args.trials * opts.n_steps * args.repeat / wall:,.0f} drone-steps/s "
          f"(under the profiler)", file=sys.stderr)

    starts = {}
    for lib in libs:
        for name in names:
            try:
                address = lib.get_pointer_to_function(name)
            except Exception:  # not in this library
                continue
            if address:
                starts[address] = name
    order = sorted(starts)
    path = Path(f"/tmp/perf-{os.getpid()}.map")
    with path.open("w") as fh:
        for i, a in enumerate(order):  # each function up to the next one's start
            size = min(order[i + 1] - a, 1 << 20) if i + 1 < len(order) else 1 << 16
            fh.write(f"{a:x} {size:x} {starts[a]}\n")
    print(f"{len(order)} functions mapped into {path}; cache {cache}", file=sys.stderr)


if __name__ == "__main__":
    main()

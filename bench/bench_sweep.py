"""Benchmark: hil sweep's throughput, points per minute, measured in one run:

    python bench/bench_sweep.py            # prints the block
    python bench/bench_sweep.py --docs     # and puts it into docs/performance.md between its sweep markers

The same grid of main-job points (``configs/two_link_sim.toml``, 2 s each, every log
removed) runs on one process (the local engine with one job), on the local pool
(every core), and on a Dask cluster this script starts on loopback with one worker
process per core, not daemons (``distributed.worker.daemon: false``, as docs/sweeps.md
advises: each point is then a fork of its worker; ``BENCH_DAEMON=1`` measures Dask's
default daemonic workers, where each point is a fresh interpreter). Targets (issue 16): the pool at least 1.8x one process; Dask within
20 % of the pool.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.sweep import load_sweep, run_campaign  # noqa: E402
from hil.sweep_engines import DaskEngine, LocalEngine  # noqa: E402

DOCS_PAGE = ROOT / "docs" / "performance.md"
DAEMON = os.environ.get("BENCH_DAEMON", "0") == "1"
START, END = "<!-- sweep-bench:start -->", "<!-- sweep-bench:end -->"


def sweep_file(folder: Path, points: int) -> Path:
    path = folder / "bench.toml"
    path.write_text(f'base = "{ROOT / "configs" / "two_link_sim.toml"}"\nmode = "grid"\nkeep_logs = "none"\n'
                    f'[set]\n"loop.duration_s" = 2.0\n[[axes]]\nkey = "controller.kd"\n'
                    f'linspace = [5.0, 50.0, {points}]\n')
    return path


def timed(sweep, engine, folder: Path) -> tuple[float, int]:
    t0 = time.perf_counter()
    rows = run_campaign(sweep, folder, engine)
    wall = time.perf_counter() - t0
    engine.close()
    assert all(r["stop_reason"] == "completed" and r["error"] is None for r in rows), rows
    return wall, len(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=48)
    ap.add_argument("--docs", action="store_true")
    args = ap.parse_args()
    cores = len(os.sched_getaffinity(0))
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sweep = load_sweep(sweep_file(tmp, args.points))
        results.append(("one process (`--jobs 1`)", *timed(sweep, LocalEngine(jobs=1), tmp / "one")))
        results.append((f"local pool (`--jobs {cores}`)", *timed(sweep, LocalEngine(jobs=cores), tmp / "pool")))
        import dask
        from dask.distributed import LocalCluster
        # Workers that are not daemons fork each point (and kill it at its timeout); daemonic
        # ones (Dask's default) start a fresh interpreter a point (hil.sweep_engines._bounded).
        with dask.config.set({"distributed.worker.daemon": DAEMON}), \
                LocalCluster(n_workers=cores, threads_per_worker=1, processes=True, host="127.0.0.1",
                             dashboard_address=None) as cluster:
            engine = DaskEngine(cluster.scheduler_address)
            results.append((f"Dask, {cores} worker processes on loopback", *timed(sweep, engine, tmp / "dask")))
    rate = {name: n / wall * 60 for name, wall, n in results}
    one, pool, dask = rate.values()
    lines = [f"{args.points} points of `two_link_sim.toml` (2 s lockstep runs, logs removed), {cores} cores, "
             f"{time.strftime('%Y-%m-%d')}, load average {os.getloadavg()[0]:.2f} after:", "",
             "| engine | wall [s] | points per minute |", "|---|---|---|"]
    lines += [f"| {name} | {wall:.1f} | {rate[name]:.0f} |" for name, wall, _ in results]
    workers = "daemonic (Dask's default)" if DAEMON else "not daemons"
    lines += ["", f"The Dask workers are {workers}; every point has the default per-point timeout (600 s), "
                  f"so each runs in a child process of its worker."]
    lines += ["", "| target | measured | met |", "|---|---|---|",
              f"| local pool ≥ 1.8x one process | {pool / one:.2f}x | {'yes' if pool / one >= 1.8 else 'no'} |",
              f"| Dask within 20 % of the pool | {dask / pool:.2f}x | {'yes' if dask / pool >= 0.8 else 'no'} |", ""]
    block = "\n".join(lines)
    print(block)
    if args.docs:
        text = DOCS_PAGE.read_text()
        if text.count(START) != 1 or text.count(END) != 1:
            raise SystemExit(f"bench_sweep: {DOCS_PAGE} needs one {START} ... {END} pair")
        head, rest = text.split(START)
        _, tail = rest.split(END)
        DOCS_PAGE.write_text(f"{head}{START}\n{block}{END}{tail}")


if __name__ == "__main__":
    main()

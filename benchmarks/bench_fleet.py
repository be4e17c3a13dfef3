"""Fleet throughput and memory (issue 18): logs/s and samples/s on 1 and 2 workers, peak memory per worker.

    python benchmarks/bench_fleet.py [--vehicles 4] [--logs 6] [--more 3] [--duration 180]

Generates a simulated fleet (``--vehicles`` vans × ``--logs`` drives of ``--duration`` s at 200 Hz, one van with a
hard-iron change half-way) and a ``--more`` times larger one of the same vans, then runs ``fleet recalibrate``'s work
(:func:`headingkit.offline.fleet.run_fleet` with ``fit=True``) on the first with ``--scheduler none`` (this process),
``local`` with 1 worker and ``local`` with 2 workers, and on both with 2 workers to show that the peak memory of a
worker does not grow with the number of logs. Finally the command a user runs, ``headingkit fleet recalibrate DIR
--out OUT`` (defaults: a LocalCluster with one worker per core), timed as a whole process.

Figures: ``run`` is the wall time from the first log to the last report (cluster start-up apart, printed beside it),
``cpu`` the CPU time of every worker process (what a busy machine does not inflate), ``peak RSS`` each worker
process's maximum resident set. Prints figures only; nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from headingkit.offline.fleet import FleetSettings, expand_sources, run_fleet
from headingkit.offline.fleet.demo import DemoVehicle, make_demo_fleet


def _vehicles(n: int) -> list[DemoVehicle]:
    return [DemoVehicle(name=f"van-{k}", errors_seed=k, drift_from_log=None if k else 3) for k in range(n)]


def _row(label: str, logs: int, res) -> None:  # type: ignore[no-untyped-def]
    t = res.timing
    run_s = t["run_s"]
    rss = ", ".join(f"{mb:.0f}" for mb in t["peak_rss_mb"])
    print(
        f"{label:34s} {logs:4d} logs  run {run_s:6.2f} s  {logs / run_s:6.2f} logs/s  "
        f"{res.samples / run_s / 1e3:7.1f} k samples/s  cpu {t['cpu_s']:6.2f} s "
        f"({res.samples / t['cpu_s'] / 1e3:5.0f} k samples per CPU s)  start-up {t['startup_s']:5.2f} s  "
        f"peak RSS/worker [{rss}] MB"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=4)
    parser.add_argument("--logs", type=int, default=6, help="logs per vehicle of the first fleet")
    parser.add_argument("--more", type=int, default=3, help="the second fleet has this many times more logs")
    parser.add_argument("--duration", type=float, default=180.0, help="s per log")
    args = parser.parse_args()
    print(
        f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}, "
        f"{len(os.sched_getaffinity(0))} usable cores"
    )
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        fleets = {}
        for name, per in (("small", args.logs), ("large", args.logs * args.more)):
            t0 = time.perf_counter()
            demo = make_demo_fleet(
                Path(tmp) / name, _vehicles(args.vehicles), logs_per_vehicle=per, duration_s=args.duration
            )
            fleets[name] = expand_sources([str(demo.directory / "logs")])
            size = sum(Path(p).stat().st_size for p in fleets[name]) / 1e6
            print(
                f"fleet {name}: {len(fleets[name])} logs of {args.duration:g} s at 200 Hz ({size:.0f} MB), "
                f"generated in {time.perf_counter() - t0:.1f} s"
            )
        settings = FleetSettings()
        small, large = fleets["small"], fleets["large"]
        _row("none (this process)", len(small), run_fleet(small, settings, scheduler="none", fit=True))
        for workers in (1, 2):
            res = run_fleet(small, settings, scheduler="local", workers=workers, fit=True)
            _row(f"local, {workers} worker(s)", len(small), res)
        res = run_fleet(large, settings, scheduler="local", workers=2, fit=True)
        _row(f"local, 2 workers, {args.more}x the logs", len(large), res)
        out = Path(tmp) / "out"
        t0 = time.perf_counter()
        cmd = [
            sys.executable,
            "-m",
            "headingkit.cli",
            "fleet",
            "recalibrate",
            str(Path(tmp) / "small" / "logs"),
            "--out",
            str(out),
        ]
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t0
        print(
            f"`headingkit fleet recalibrate DIR --out OUT` (defaults), whole process: {wall:.1f} s for "
            f"{len(small)} logs, exit {done.returncode}"
        )


if __name__ == "__main__":
    main()

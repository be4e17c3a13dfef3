"""Long runs (printed, never asserted): memory and per-block time at the start and at the end of a long session.

Run: ``python benchmarks/bench_longrun.py [--duration 3600] [--no-record]``: the built-in simulated vehicle
(``run --simulate`` through :func:`headingkit.session.run_plan`, not paced, recording on by default) for
``--duration`` s of vehicle time. Every block's pipeline and recording (``Pipeline.process_samples``) is timed and
the process's resident memory (VmRSS) sampled every 50 blocks; printed: peak RSS, RSS after the first tenth of the
run and at its end, and the 99th percentile of the per-block time over the second tenth (the first warms up:
imports, the first refits) and over the last tenth.

The simulator builds the whole drive up front (≈ 200 MB for an hour at 200 Hz, ≈ 5 GB for a day), so the day-long
run of issue 19 (``--duration 86400 --no-record``) needs the simulator to generate the drive block by block first;
an hour shows whether the recorder and the pipeline stay flat.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np


def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=3600.0, help="vehicle time, s")
    parser.add_argument("--no-record", action="store_true", help="do not record")
    args = parser.parse_args()

    from headingkit.config import load_config
    from headingkit.session import SessionPlan, run_plan
    from headingkit.sources import Simulation
    from headingkit.vehicle import default_sim_vehicle

    block_s: list[float] = []
    rss: list[float] = []

    @contextlib.contextmanager
    def timing(pipeline: Any, source: Any, recorder: Any, total: float | None) -> Iterator[None]:
        """Time each block's pipeline and recording (``process_samples``), sample the RSS every 50 blocks."""
        process = pipeline.process_samples

        def timed(*args: Any) -> Any:
            t = time.perf_counter()
            out = process(*args)
            block_s.append(time.perf_counter() - t)
            if len(block_s) % 50 == 0:
                rss.append(_rss_mb())
            return out

        pipeline.process_samples = timed
        yield None

    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        plan = SessionPlan(mode=Simulation(duration_s=args.duration), config=load_config(default_sim_vehicle()),
                           record=not args.no_record, log_dir=Path(tmp))  # fmt: skip
        t0 = time.perf_counter()
        outcome = run_plan(plan, display=timing)
        wall = time.perf_counter() - t0
        size = sum(Path(p).stat().st_size for p in outcome.summary.recordings) / 1e6
    times = np.array(block_s[1:])  # the first includes start-up
    tenth = max(1, times.size // 10)
    start, end = times[tenth : 2 * tenth], times[-tenth:]
    p99_start, p99_end = (float(np.percentile(x, 99)) * 1e3 for x in (start, end))
    rss_arr = np.array(rss)
    rss_start = float(rss_arr[max(0, len(rss_arr) // 10 - 1)]) if rss_arr.size else float("nan")
    print(f"run --simulate, {args.duration:g} s of vehicle time, recording {'off' if args.no_record else 'on'} "
          f"({size:.0f} MB), {len(block_s)} blocks in {wall:.1f} s  [load {load:.2f} at the start]")  # fmt: skip
    print(f"  peak RSS {rss_arr.max():.0f} MB; after the first tenth {rss_start:.0f} MB, at the end "
          f"{rss_arr[-1]:.0f} MB ({100 * (rss_arr[-1] / rss_start - 1):+.1f} %)")  # fmt: skip
    print(
        f"  per-block time, 99th percentile: second tenth {p99_start:.2f} ms, last tenth {p99_end:.2f} ms "
        f"({100 * (p99_end / p99_start - 1):+.1f} %)"
    )
    print("  goal (issue 19): start and end within 10 % of each other")


if __name__ == "__main__":
    main()

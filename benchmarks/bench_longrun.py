"""Long runs (printed, never asserted): memory and per-block time at the start and at the end of a long session.

Run: ``python benchmarks/bench_longrun.py [--duration 3600] [--no-record]``, or ``--day`` for issue 19's day-long
run (``--duration 86400 --no-record``): the built-in simulated vehicle (``run --simulate`` through
:func:`headingkit.session.run_plan`, not paced, recording on by default) for ``--duration`` s of vehicle time.
Every block's pipeline and recording (``Pipeline.process_samples``) is timed and the process's resident memory
(VmRSS) sampled every 50 blocks; printed: the peak RSS (the kernel's high-water mark VmHWM, set-up included), RSS
after the first tenth of the run and at its end, and the 99th percentile of the per-block time over the second tenth
(the first warms up: imports, the first refits) and over the last tenth; the wall and CPU time of the whole run.

The simulator makes the drive piece by piece as its frames are sent (:func:`headingkit.simulation.simulate_stream`,
4096 samples a piece), so memory does not depend on the duration (the whole drive would be ≈ 200 MB for an hour at
200 Hz, ≈ 5 GB for a day). Progress goes to stderr every tenth of the run.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np


def _status_mb(field: str = "VmRSS") -> float:
    """A memory figure of this process from /proc/self/status (VmRSS: resident now; VmHWM: its peak), MB."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=3600.0, help="vehicle time, s")
    parser.add_argument("--no-record", action="store_true", help="do not record")
    parser.add_argument("--day", action="store_true", help="24 h of vehicle time, not recorded (issue 19)")
    args = parser.parse_args()
    if args.day:
        args.duration, args.no_record = 86_400.0, True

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
                rss.append(_status_mb())
            if len(block_s) % tenth_blocks == 0:
                print(f"  … {len(block_s) / tenth_blocks * 10:.0f} % after {time.perf_counter() - t0:.0f} s, "
                      f"RSS {_status_mb():.0f} MB", file=sys.stderr, flush=True)  # fmt: skip
            return out

        pipeline.process_samples = timed
        yield None

    load = os.getloadavg()[0]
    tenth_blocks = max(1, round(args.duration / 10.0))  # blocks of 1 s (the session's default)
    with tempfile.TemporaryDirectory() as tmp:
        plan = SessionPlan(mode=Simulation(duration_s=args.duration), config=load_config(default_sim_vehicle()),
                           record=not args.no_record, log_dir=Path(tmp))  # fmt: skip
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        outcome = run_plan(plan, display=timing)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
        size = sum(Path(p).stat().st_size for p in outcome.summary.recordings) / 1e6
    times = np.array(block_s[1:])  # the first includes start-up
    tenth = max(1, times.size // 10)
    start, end = times[tenth : 2 * tenth], times[-tenth:]
    p99_start, p99_end = (float(np.percentile(x, 99)) * 1e3 for x in (start, end))
    rss_arr = np.array(rss)
    rss_start = float(rss_arr[max(0, len(rss_arr) // 10 - 1)]) if rss_arr.size else float("nan")
    print(f"run --simulate, {args.duration:g} s of vehicle time, recording {'off' if args.no_record else 'on'} "
          f"({size:.0f} MB), {len(block_s)} blocks in {wall:.1f} s wall, {cpu:.1f} s CPU "
          f"({args.duration / wall:.0f}× real time)  [load {load:.2f} at the start, "
          f"{os.getloadavg()[0]:.2f} at the end]")  # fmt: skip
    print(f"  peak RSS {_status_mb('VmHWM'):.0f} MB (sampled: {rss_arr.max():.0f} MB); after the first tenth "
          f"{rss_start:.0f} MB, at the end {rss_arr[-1]:.0f} MB "
          f"({100 * (rss_arr[-1] / rss_start - 1):+.1f} %)")  # fmt: skip
    print(
        f"  per-block time, 99th percentile: second tenth {p99_start:.2f} ms, last tenth {p99_end:.2f} ms "
        f"({100 * (p99_end / p99_start - 1):+.1f} %)"
    )
    tenths = np.array_split(times, 10)
    per_tenth = (f"{np.percentile(x, 99) * 1e3:.1f}/{np.median(x) * 1e3:.1f}" for x in tenths if x.size)
    print("  per tenth, 99th percentile / median (ms): " + ", ".join(per_tenth))
    frames = outcome.summary.source_status
    print(f"  notifier queue: high-water mark {frames.get('max_queued_frames', 0)} of {frames.get('queue_limit', 0)} "
          "frames (unpaced, the emitter waits for room: a full queue is the back-pressure)")  # fmt: skip
    print("  goal (issue 19): start and end within 10 % of each other")


if __name__ == "__main__":
    main()

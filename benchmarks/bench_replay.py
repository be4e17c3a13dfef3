"""Replay throughput (printed, never asserted): `headingkit replay` as a user runs it, beside the API.

Run: ``python benchmarks/bench_replay.py [--minutes 15 60] [--logs DIR]``. For each length a recording is made the
way a user makes one, ``headingkit run --simulate --duration S`` (the built-in van at 200 Hz: ``/can/rx``,
``/imu/raw``, every derived topic, ``/truth/*``; online recalibration as configured), then:

* **CLI**: ``headingkit replay FILE --vehicle configs/simulated.toml --out NEW.mcap`` as a whole process with
  default options (start-up, imports, the worker process, writing and syncing the output included): wall time,
  samples per wall second, and the CPU time of the process and its worker (what a busy machine does not inflate);
* **API**: :func:`headingkit.offline.replay` on the same file in this process (defaults);
* the pipeline alone on the same samples in 2000-sample blocks (no files), for scale.

The machine's load average is printed with each figure: on a shared machine wall-clock figures are only
meaningful when it is quiet (load < ~0.5 on 2 cores); CPU times are less affected. ``--logs DIR`` keeps the
recordings there and reuses them on the next run (the hour takes a few minutes to record).

Goal (issue 15): ≥ 100 000 samples/s end to end for the 1-hour recording with defaults.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VEHICLE = REPO / "configs" / "simulated.toml"


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f} (1 min) {five:.2f} (5 min)"


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _headingkit(*args: str) -> list[str]:
    return [sys.executable, "-m", "headingkit.cli", *args]


def make_recording(directory: Path, minutes: float) -> Path:
    """``headingkit run --simulate --duration`` into ``directory`` (reused when it holds one already)."""
    found = sorted(directory.rglob("*.mcap"))
    if found:
        return found[0]
    t = time.perf_counter()
    cmd = _headingkit("run", "--simulate", "--duration", str(60 * minutes), "--log-dir", str(directory), "--quiet")
    subprocess.run(cmd, check=True, capture_output=True)
    (path,) = sorted(directory.rglob("*.mcap"))
    print(
        f"recorded {path.name}: {minutes:g} min, {path.stat().st_size / 1e6:.0f} MB in {time.perf_counter() - t:.0f} s"
    )
    return path


def cli_replay(path: Path, out: Path) -> tuple[float, float]:
    """Wall and CPU time (s) of ``headingkit replay`` as a whole process (its worker process included)."""
    # the console script as installed (`headingkit`), else the module: either way a fresh interpreter
    script = Path(sys.executable).with_name("headingkit")
    cmd = [str(script)] if script.exists() else _headingkit()
    cmd += ["replay", str(path), "--vehicle", str(VEHICLE), "--out", str(out)]
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    return wall, _children_cpu() - cpu0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, nargs="+", default=[15.0, 60.0], help="recording lengths, min")
    parser.add_argument("--logs", type=Path, default=None, help="keep (and reuse) the recordings here")
    args = parser.parse_args()

    from headingkit.calibration import Calibration
    from headingkit.config import load_config
    from headingkit.offline import load_drive, replay
    from headingkit.pipeline import Pipeline

    config = load_config(VEHICLE)
    cal = Calibration.load(config.calibration_path)
    with tempfile.TemporaryDirectory() as tmp:
        base = args.logs if args.logs is not None else Path(tmp)
        for minutes in args.minutes:
            path = make_recording(base / f"run-{minutes:g}min", minutes)
            os.sync()
            n = len(load_drive([path], config))
            print(f"\n{minutes:g}-minute recording: {n:,} samples ({path.stat().st_size / 1e6:.0f} MB)")

            out = Path(tmp) / f"cli-{minutes:g}.mcap"
            load = _load()
            wall, cpu = cli_replay(path, out)
            print(f"  CLI `headingkit replay` (whole process, defaults): {wall:6.2f} s  {n / wall:9,.0f} samples/s  "
                  f"CPU {cpu:5.2f} s (process + worker)  [{load}]")  # fmt: skip
            out.unlink()

            out = Path(tmp) / f"api-{minutes:g}.mcap"
            load = _load()
            res = replay([path], config, cal, out)
            cpu_text = ", ".join(f"{k} {v:.2f} s" for k, v in res.cpu_s.items())
            print(
                f"  API replay() ({'worker process' if res.parallel else 'one process'}):"
                f"               {res.wall_s:6.2f} s  {res.samples_per_s:9,.0f} samples/s  CPU {cpu_text}  [{load}]"
            )
            for k, v in res.time_s.items():  # fmt: skip
                print(f"      {k:42s} {v:6.2f} s")
            out.unlink()

            drive = load_drive([path], config)
            pipe = Pipeline(config, cal, persist=False)
            load = _load()
            t0, c0 = time.perf_counter(), time.process_time()
            for i in range(0, n, 2000):
                sl = slice(i, i + 2000)
                pipe.process(drive.t[sl], drive.gyr[sl], drive.acc[sl], drive.mag[sl], drive.speed_mps[sl])
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            print(f"  pipeline alone, 2000-sample blocks, no files:   {wall:6.2f} s  {n / wall:9,.0f} samples/s  "
                  f"CPU {cpu:5.2f} s  [{load}]")  # fmt: skip
    print("\ngoal: ≥ 100,000 samples/s end to end (CLI, defaults) for the 1-hour recording")


if __name__ == "__main__":
    main()

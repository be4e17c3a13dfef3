"""Replay throughput (printed, never asserted): `headingkit replay` end to end vs the live pipeline on the same data.

Run: ``python benchmarks/bench_replay.py [--minutes 60]``. A simulated drive at 200 Hz is recorded the way
``headingkit run --simulate`` records it (``/can/rx`` 3 frames per sample, ``/imu/raw``, every derived topic,
``/truth/*``), then:

* replay: :func:`headingkit.offline.replay` (read + copy raw topics + pipeline + record derived topics), with its
  file half in a worker process (the default on ≥ 2 cores) and all in one process (``parallel=False``);
* live: the same samples through :class:`~headingkit.pipeline.Pipeline` in live-sized blocks (10 samples = 50 ms,
  as ``run`` polls) recording to MCAP, and without recording;
* where time goes: reading the log's tables, the pipeline's numeric work alone.

Throughput is per sample and scales linearly, so ``--minutes 10`` gives the 1-hour figure within a few percent.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from headingkit.calibration import Calibration
from headingkit.canbus import drive_frames, frames_to_columns
from headingkit.config import load_config
from headingkit.offline import load_drive, replay
from headingkit.pipeline import Pipeline
from headingkit.recording import Recorder, RecordingSettings, read_tables
from headingkit.session import TruthWriter
from headingkit.simulation import simulate
from headingkit.sources import simulation_epoch
from headingkit.vehicle import data_decimal_year

REPO = Path(__file__).resolve().parents[1]


def _settings(directory: Path) -> RecordingSettings:
    return RecordingSettings(directory=str(directory), max_file_size_mb=0.0, max_duration_s=0.0, fsync="never")


def make_log(directory: Path, minutes: float) -> tuple[list[Path], object]:
    config = load_config(REPO / "configs" / "simulated.toml")
    cal = Calibration.load(config.calibration_path)
    t0 = simulation_epoch()
    drive = simulate("drive", duration_s=60.0 * minutes, seed=1, errors_seed=0, decimal_year=data_decimal_year(t0))
    frames = list(drive_frames(drive, config.can, t0=t0))
    with Recorder(directory, vehicle=config.name, config=config.to_dict(), settings=_settings(directory)) as rec:
        pipe = Pipeline(config, cal, recorder=rec, persist=False)
        truth = TruthWriter(drive, t0)
        fi = 0
        block = 200  # 1 s: the chunks of a live recording
        for i in range(0, len(drive.t), block):
            t = drive.t[i : i + block] + t0
            fj = fi
            while fj < len(frames) and frames[fj].timestamp <= t[-1]:
                fj += 1
            if fj > fi:
                rec.write_block("/can/rx", *frames_to_columns(frames[fi:fj]))
                fi = fj
            sl = slice(i, i + block)
            pipe.process(t, drive.gyr[sl], drive.acc[sl], drive.mag[sl], drive.speed_mps[sl])
            truth.write(rec, t)
        files = list(rec.paths)
    return files, config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--minutes", type=float, default=60.0, help="length of the simulated log, min")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t = time.perf_counter()
        files, config = make_log(d / "log", args.minutes)
        os.sync()  # the log on the disk, as a recorded one is: its write-back must not load the timed runs
        size = sum(p.stat().st_size for p in files) / 1e6
        print(f"log: {args.minutes:g} min at 200 Hz, {size:.0f} MB, made in {time.perf_counter() - t:.1f} s")
        cal = Calibration.load(config.calibration_path)  # type: ignore[attr-defined]

        t = time.perf_counter()
        tables = read_tables(files, ["/imu/raw", "/mag/calibrated", "/heading", "/ekf/state", "/tf", "/can/rx",
                                     "/truth/pose", "/truth/sensor"])  # fmt: skip
        n_msgs = sum(len(tab) for tab in tables.values())
        read_s = time.perf_counter() - t
        del tables  # ~1 GB of rows for an hour: not kept while the replays run
        t = time.perf_counter()
        drive = load_drive(files, config)  # type: ignore[arg-type]
        load_s = time.perf_counter() - t
        n = len(drive)
        print(f"samples {n:,}; messages {n_msgs:,}")
        print(f"  read_tables, every per-sample topic: {read_s:7.2f} s  {n / read_s:10,.0f} samples/s")
        print(f"  load_drive (/imu/raw,/heading,/truth/pose): {load_s:7.2f} s  {n / load_s:10,.0f} samples/s")

        results = {}
        for parallel, label in ((True, "file half in a worker process"), (False, "all in one process")):
            res = replay(files, config, cal, d / f"replayed-{parallel}.mcap", parallel=parallel)  # type: ignore[arg-type]
            os.sync()
            results[parallel] = res
            print(f"replay end to end, {label:30s}: {res.wall_s:7.2f} s  {res.samples_per_s:10,.0f} samples/s")
            for k, v in res.time_s.items():
                print(f"    {k:44s} : {v:7.2f} s  ({100 * v / res.wall_s:4.1f} % of the wall time)")
            cpu = ", ".join(f"{k} {v:.2f} s" for k, v in res.cpu_s.items())
            print(f"    CPU time: {cpu}")
        res = results[True]

        for label, block, record in (
            ("live blocks of 10, recording", 10, True),
            ("live blocks of 10, no recording", 10, False),
            ("blocks of 2000, no recording", 2000, False),
        ):
            with Recorder(d / label.replace(" ", "_").replace(",", ""), vehicle=config.name,  # type: ignore[attr-defined]
                          settings=_settings(d)) if record else _Null() as rec:  # fmt: skip
                pipe = Pipeline(config, cal, recorder=rec if record else None, persist=False)  # type: ignore[arg-type]
                t = time.perf_counter()
                for i in range(0, n, block):
                    sl = slice(i, i + block)
                    pipe.process(drive.t[sl], drive.gyr[sl], drive.acc[sl], drive.mag[sl], drive.speed_mps[sl])
                wall = time.perf_counter() - t
            print(f"pipeline, {label:40s}: {wall:7.2f} s  {n / wall:10,.0f} samples/s")

        print(f"target: ≥ 100,000 samples/s end to end; replay reached {res.samples_per_s:,.0f} samples/s")


class _Null:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


if __name__ == "__main__":
    main()

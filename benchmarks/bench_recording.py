"""Recorder benchmark: throughput and CPU share of recording a 200 Hz pipeline the way ``headingkit run`` does.

Prints figures, asserts nothing. Run: ``python benchmarks/bench_recording.py [--seconds 10] [--block-ms 100]``.

The pipeline records per block (``--block-ms`` of samples): ``/can/rx`` (3 frames per sample), ``/imu/raw``,
``/mag/calibrated``, ``/heading``, ``/ekf/state``, ``/tf``, ``/truth/pose``, ``/truth/sensor`` through
``Recorder.write_block`` (binary topics), plus ``/calibration/residual`` (JSON) once per second.

* throughput: blocks written as fast as possible (default settings: zstd, 1 s chunks, fsync per chunk);
* real time: the same blocks paced at wall-clock speed with and without the recorder; the difference in process
  CPU time (all threads, including the fsync thread) over the wall time is the recording's CPU share;
* encode: one JSON message of the low-rate topics.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from headingkit.recording import Recorder, RecordingSettings, encode_message, info
from headingkit.recording.messages import frame_transform_columns

RATE_HZ = 200.0
T0_NS = 1_767_225_600_000_000_000
PER_SAMPLE_TOPICS = 8


def _blocks(n_samples: int, block: int) -> list[list[tuple[str, np.ndarray, dict[str, np.ndarray]]]]:
    """Synthetic per-block columns of every per-sample topic (values vary so compression sees real floats)."""
    rng = np.random.default_rng(0)
    out = []
    for a in range(0, n_samples, block):
        n = min(block, n_samples - a)
        t_ns = T0_NS + (np.arange(a, a + n) * 1e9 / RATE_HZ).astype(np.int64)
        v3 = rng.normal(size=(n, 3))
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        can_t = np.repeat(t_ns, 3)
        frames = {
            "id": np.tile(np.array([0x100, 0x101, 0x102], dtype=np.uint32), n),
            "dlc": np.full(3 * n, 8, dtype=np.uint8),
            "data": np.pad(rng.integers(0, 256, size=(3 * n, 8), dtype=np.uint8), ((0, 0), (0, 56))),
        }
        heading = {
            "heading_deg": v3[:, 0],
            "true_heading_deg": v3[:, 1],
            "heading_sigma_deg": np.abs(v3[:, 2]),
            "roll_deg": v3[:, 2],
            "pitch_deg": v3[:, 0],
            "flags.at_rest": v3[:, 2] > 0,
        }
        ekf = {
            "quat": q,
            "gyro_bias": v3 * 1e-4,
            "covariance_diag": np.abs(rng.normal(size=(n, 6))),
            "innovations.acc": v3[:, :2],
            "innovations.mag_heading": v3[:, 2],
        }
        truth = {
            "quat": q,
            "heading_deg": v3[:, 0],
            "true_heading_deg": v3[:, 1],
            "roll_deg": v3[:, 2],
            "pitch_deg": v3[:, 0],
            "speed_mps": v3[:, 1],
        }
        out.append(
            [
                ("/can/rx", can_t, frames),
                ("/imu/raw", t_ns, {"acc": v3, "gyr": v3 * 0.01, "mag": v3 * 40.0, "speed_mps": v3[:, 0]}),
                ("/mag/calibrated", t_ns, {"mag": v3 * 40.0, "norm": np.abs(v3[:, 0]) * 40.0}),
                ("/heading", t_ns, heading),
                ("/ekf/state", t_ns, ekf),
                ("/tf", t_ns, frame_transform_columns(q)),
                ("/truth/pose", t_ns, truth),
                ("/truth/sensor", t_ns, {"gyro_bias": v3, "hard_iron": v3, "mag_disturbed": v3[:, 0] > 1}),
            ]
        )
    return out


def _write(rec: Recorder, block: list[tuple[str, np.ndarray, dict[str, np.ndarray]]], k: int, per_s: int) -> None:
    for topic, t_ns, columns in block:
        rec.write_block(topic, t_ns, columns)
    if k % per_s == 0:
        t = int(block[1][1][-1])
        rec.write("/calibration/residual", t, {"field_strength": 48.0, "mean_norm": 48.1, "n_samples": 2000})


def bench_throughput(root: Path, block_ms: float, n_samples: int = 12_000) -> None:
    block = max(1, round(block_ms * RATE_HZ / 1000.0))
    blocks = _blocks(n_samples, block)
    per_s = max(1, round(1000.0 / block_ms))
    settings = RecordingSettings(directory=str(root / "throughput"))
    cpu0, wall0 = time.process_time(), time.perf_counter()
    with Recorder(vehicle="bench", settings=settings, handle_signals=False) as rec:
        for k, b in enumerate(blocks):
            _write(rec, b, k, per_s)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    size = sum(p.stat().st_size for p in rec.paths)
    data_s = n_samples / RATE_HZ
    print(
        f"throughput : {n_samples / wall:,.0f} samples/s ({rec.messages_written / wall:,.0f} messages/s) in blocks of "
        f"{block}; {cpu / n_samples * 1e6:.2f} µs CPU/sample ⇒ {100 * cpu / data_s:.2f} % of a core at 200 Hz"
    )
    print(
        f"file       : {size / 1e6:.2f} MB for {data_s:.0f} s of data → {size / data_s * 3600 / 1e6:.0f} MB/h, "
        f"compressed to {size / rec.bytes_written:.2f} of the message bytes, {info(rec.paths[0]).chunk_count} chunks"
    )


def _paced(blocks: list, block_ms: float, recorder: Recorder | None) -> tuple[float, float]:
    per_s = max(1, round(1000.0 / block_ms))
    cpu0, wall0 = time.process_time(), time.monotonic()
    for k, b in enumerate(blocks):
        delay = wall0 + k * block_ms / 1000.0 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if recorder is not None:
            _write(recorder, b, k, per_s)
    return time.process_time() - cpu0, time.monotonic() - wall0


def bench_realtime(root: Path, seconds: float, block_ms: float) -> None:
    block = max(1, round(block_ms * RATE_HZ / 1000.0))
    blocks = _blocks(round(seconds * RATE_HZ), block)
    base_cpu, base_wall = _paced(blocks, block_ms, None)
    for fsync in ("chunk", "never"):
        settings = RecordingSettings(directory=str(root / f"realtime-{fsync}"), fsync=fsync)
        with Recorder(vehicle="bench", settings=settings, handle_signals=False) as rec:
            rec_cpu, rec_wall = _paced(blocks, block_ms, rec)
        share = (rec_cpu - base_cpu * rec_wall / base_wall) / rec_wall
        print(
            f"real time  : 200 Hz × {PER_SAMPLE_TOPICS} topics in {block_ms:g} ms blocks, {rec_wall:.1f} s, "
            f"fsync={fsync}: recording costs {100 * share:.2f} % of a core (target ≤ 1 %)"
        )


def bench_encode(n: int = 20_000) -> None:
    msg = {"field_strength": 48.0, "mean_norm": 48.1, "std_norm": 0.3, "rms_residual": 0.31, "n_samples": 2000}
    t = time.process_time()
    for i in range(n):
        encode_message(T0_NS + i, msg)
    print(f"JSON encode: {(time.process_time() - t) / n * 1e6:6.2f} µs CPU/message (low-rate topics)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each real-time run, s")
    parser.add_argument("--block-ms", type=float, default=100.0, help="samples per write, as run --block-ms")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        bench_throughput(root, args.block_ms)
        bench_realtime(root, args.seconds, args.block_ms)
        bench_encode()


if __name__ == "__main__":
    main()

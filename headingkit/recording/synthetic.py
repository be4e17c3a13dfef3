"""Synthetic 200 Hz message stream for the recorder's tests and benchmark (no numpy, deterministic).

:func:`sample_messages` gives the 8 messages a full pipeline writes per IMU sample, computed from the sample index
alone, so a test can regenerate exactly what a (killed) recording process wrote. Run as a module it records in
real time and prints ``sample <i>`` after each complete sample (and ``path <file>`` first)::

    python -m headingkit.recording.synthetic --dir /tmp/logs --rate 200 --duration 5
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any

from headingkit.recording.messages import can_frame, frame_transform

__all__ = ["BASE_NS", "TOPICS_PER_SAMPLE", "main", "sample_messages", "sample_time_ns"]

#: Data time of sample 0 (2026-01-01T00:00:00Z), ns.
BASE_NS = 1_767_225_600_000_000_000

#: Topics written per sample, in order.
TOPICS_PER_SAMPLE: tuple[str, ...] = (
    "/can/rx",
    "/imu/raw",
    "/mag/calibrated",
    "/heading",
    "/ekf/state",
    "/tf",
    "/calibration/residual",
    "/truth/pose",
)


def sample_time_ns(i: int, rate_hz: float = 200.0) -> int:
    """Log time of sample ``i``, ns."""
    return BASE_NS + round(i * 1e9 / rate_hz)


def sample_messages(i: int, rate_hz: float = 200.0) -> list[tuple[str, int, dict[str, Any]]]:
    """The ``(topic, t_ns, message)`` triples of sample ``i`` (a slow turn with a little roll and pitch)."""
    t_ns = sample_time_ns(i, rate_hz)
    t = i / rate_hz
    yaw = math.radians((10.0 * t) % 360.0)
    roll = math.radians(2.0 * math.sin(0.5 * t))
    pitch = math.radians(1.5 * math.cos(0.3 * t))
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    quat = [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
    heading = math.degrees(yaw) % 360.0
    mag = [20.0 * math.cos(yaw), -20.0 * math.sin(yaw), 44.0 + 0.01 * math.sin(t)]
    norm = math.sqrt(mag[0] ** 2 + mag[1] ** 2 + mag[2] ** 2)
    acc = [-9.80665 * math.sin(pitch), 9.80665 * math.sin(roll), -9.80665 * math.cos(roll) * math.cos(pitch)]
    gyr = [0.01 * math.cos(0.5 * t), 0.0045 * math.sin(0.3 * t), math.radians(10.0)]
    payload = bytes(((i >> (8 * k)) & 0xFF) for k in range(8))
    return [
        ("/can/rx", t_ns, can_frame(t_ns, 0x18FF1234, payload, is_extended_id=True)),
        ("/imu/raw", t_ns, {"acc": acc, "gyr": gyr, "mag": [mag[0] + 3.0, mag[1] - 5.0, mag[2] + 1.0]}),
        ("/mag/calibrated", t_ns, {"mag": mag, "norm": norm}),
        (
            "/heading",
            t_ns,
            {
                "heading_deg": heading,
                "true_heading_deg": (heading + 2.5) % 360.0,
                "heading_sigma_deg": 0.5 + 0.1 * math.sin(t),
                "roll_deg": math.degrees(roll),
                "pitch_deg": math.degrees(pitch),
                "flags": {"mag_rejected": i % 1000 < 20, "acc_rejected": False, "at_rest": False},
            },
        ),
        (
            "/ekf/state",
            t_ns,
            {
                "quat": quat,
                "gyro_bias": [1e-4, -2e-4, 5e-5 * math.sin(t)],
                "covariance_diag": [1e-4, 1e-4, 2e-4, 1e-8, 1e-8, 1e-8],
                "innovations": {"acc": [0.01 * math.sin(t), -0.02 * math.cos(t)], "mag_heading": 0.001},
            },
        ),
        ("/tf", t_ns, frame_transform(t_ns, quat)),
        (
            "/calibration/residual",
            t_ns,
            {"field_strength": 48.4, "mean_norm": norm, "std_norm": 0.3, "rms_residual": 0.31, "n_samples": 2000},
        ),
        (
            "/truth/pose",
            t_ns,
            {
                "quat": quat,
                "heading_deg": heading,
                "true_heading_deg": (heading + 2.5) % 360.0,
                "roll_deg": math.degrees(roll),
                "pitch_deg": math.degrees(pitch),
                "speed_mps": 12.0,
            },
        ),
    ]


def main(argv: list[str] | None = None) -> int:
    """Record synthetic samples in real time until ``--duration`` or a signal."""
    from headingkit.recording.recorder import Recorder
    from headingkit.recording.settings import RecordingSettings

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", required=True, help="log root directory")
    parser.add_argument("--vehicle", default="synthetic")
    parser.add_argument("--rate", type=float, default=200.0, help="samples per second")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds of data to record")
    parser.add_argument("--flush-interval", type=float, default=1.0, help="chunk flush interval, s")
    parser.add_argument("--fsync", default="chunk", choices=("chunk", "close", "never"))
    args = parser.parse_args(argv)
    settings = RecordingSettings(
        directory=args.dir, chunk_flush_interval_s=args.flush_interval, fsync=args.fsync, max_duration_s=0.0
    )
    n = round(args.duration * args.rate)
    out = sys.stdout
    config = {"name": args.vehicle, "rate_hz": args.rate}
    try:
        with Recorder(vehicle=args.vehicle, config=config, settings=settings) as rec:
            calibration = {"model": "synthetic", "hard_iron": [3.0, -5.0, 1.0], "field_strength": 48.4}
            rec.attach_calibration(calibration, BASE_NS)
            print(f"path {rec.path}", file=out, flush=True)
            start = time.monotonic()
            for i in range(n):
                delay = start + i / args.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                for topic, t_ns, message in sample_messages(i, args.rate):
                    rec.write(topic, t_ns, message)
                print(f"sample {i}", file=out, flush=True)
    except KeyboardInterrupt:  # SIGINT: the recorder has finished the file
        return 130
    return 0  # SIGTERM leaves through SystemExit(143) after the file is finished


if __name__ == "__main__":
    sys.exit(main())

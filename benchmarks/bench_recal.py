"""Online recalibration figures across seeds (issue 6, "Figures to print").

    python benchmarks/bench_recal.py [--seeds 0 1 2 3 4] [--hours 1]

* hard-iron-change (600 s, 50 Hz, +20 % H at 180 s): trigger latency, time to the accepted calibration, heading
  RMSE (fused, vs truth) before the change / during it / after the accept (from +60 s), the same after the change
  with recalibration off, the oracle (same EKF, perfect calibration following the step instantly), the heading error
  the accepted calibration alone causes (noise-free, true attitude: max), and the hard-iron error;
* transient-disturbances (one hour per seed, 50 Hz, 10 s disturbances of 0.5 H every 300 s): false triggers/hour;
* BROAD trial 32 (magnet attached to the sensor): heading RMSE with recalibration off/on.

Prints figures only; nothing is asserted.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "recal"))

from recal_helpers import (  # noqa: E402 - test helpers live beside the tests
    HANDHELD,
    calibration_heading_error_deg,
    fusion_helpers,
    heading_error_deg,
    make_drive,
    truth_calibration,
)

from headingkit.calibration import Calibration  # noqa: E402
from headingkit.fusion.filter import estimate  # noqa: E402
from headingkit.recal import RecalSettings  # noqa: E402
from headingkit.recal.batch import run_with_recalibration  # noqa: E402


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def hard_iron_row(seed: int) -> dict[str, float]:
    drive = make_drive("hard-iron-change", seed=seed, duration_s=600.0, rate_hz=50.0)
    cal0 = truth_calibration(drive)
    args = (drive.t, drive.gyr, drive.acc, drive.mag)
    run = run_with_recalibration(*args, calibration=cal0, earth_field=drive.field)
    off = run_with_recalibration(
        *args, calibration=cal0, earth_field=drive.field, settings=RecalSettings(enabled=False)
    )
    oracle = estimate(
        drive.t, drive.gyr, drive.acc, drive.mag - (drive.hard_iron - drive.hard_iron[0]), calibration=cal0
    )
    t0 = drive.events[0].t_start_s
    trig = next((e.t for e in run.events if e.kind == "triggered"), float("nan"))
    acc = next((e.t for e in run.events if e.kind == "accepted"), float("nan"))
    err = heading_error_deg(run.heading.heading_deg, drive.heading_deg)
    err_off = heading_error_deg(off.heading.heading_deg, drive.heading_deg)
    err_or = heading_error_deg(oracle.heading_deg, drive.heading_deg)
    t = drive.t
    before = (t >= 30.0) & (t < t0)
    during = (t >= t0) & (t < acc) if np.isfinite(acc) else t >= t0
    after = t >= acc + 60.0 if np.isfinite(acc) else np.zeros_like(t, dtype=bool)
    idx = np.flatnonzero(t >= acc) if np.isfinite(acc) else np.empty(0, dtype=int)
    implied = float("nan")
    if idx.size:
        truth = drive.calibration_truth_arrays(float(t[-1]))
        clean = dataclasses.replace(drive, mag=drive.mag.copy())
        clean.mag[idx] = np.linalg.solve(truth["matrix"], drive.field_body[idx].T).T + truth["hard_iron"]
        implied = float(np.abs(calibration_heading_error_deg(clean, run.calibration, idx)).max())
    return {
        "seed": seed,
        "latency_s": trig - t0,
        "accept_s": acc - t0,
        "rms_before": _rms(err[before]),
        "max_during": float(np.abs(err[during]).max()),
        "rms_after": _rms(err[after]),
        "rms_after_off": _rms(err_off[after]),
        "rms_after_oracle": _rms(err_or[after]),
        "implied_max": implied,
        "hard_iron_err_ut": float(np.linalg.norm(run.calibration.hard_iron - drive.hard_iron[-1])),
        "events": len(run.events),
    }


def false_triggers(seed: int, hours: float) -> tuple[int, float]:
    drive = make_drive("transient-disturbances", seed=seed, duration_s=3600.0 * hours, rate_hz=50.0)
    run = run_with_recalibration(
        drive.t, drive.gyr, drive.acc, drive.mag, calibration=truth_calibration(drive), earth_field=drive.field
    )
    return sum(e.kind == "triggered" for e in run.events), hours


def broad() -> tuple[float, float, list[str]]:
    fh = fusion_helpers()
    trial = fh.load_broad(ROOT.parent / "shared" / "data" / "broad" / "32_disturbed_attached_magnet_1cm.npz")
    rest = trial.t < 30.0
    strength = float(np.median(np.linalg.norm(trial.mag[rest], axis=1)))
    noise = float(np.std(np.linalg.norm(trial.mag[rest], axis=1)))
    cal0 = dataclasses.replace(Calibration.identity(strength), residual_rms=noise)
    out, kinds = {}, []
    for enabled in (False, True):
        s = dataclasses.replace(HANDHELD, enabled=enabled)
        run = run_with_recalibration(trial.t, trial.gyr, trial.acc, trial.mag, calibration=cal0, settings=s)
        out[enabled] = fh.broad_errors_deg(fh.q_nb_to_sensor_enu(run.heading.quat), trial.ref_enu, trial.movement)[1]
        if enabled:
            kinds = [f"{e.t:.0f}s {e.kind}" for e in run.events]
    return out[False], out[True], kinds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3, 4])
    parser.add_argument("--hours", type=float, default=1.0, help="hours of transient-disturbances per seed")
    args = parser.parse_args()
    t_start = time.perf_counter()

    print("hard-iron-change, +20 % H at 180 s (600 s, 50 Hz); heading errors in deg vs truth")
    head = "seed  trigger  accepted   rms before  max during  rms after  (off  oracle)  calib-only max  |Δb| µT"
    print(head)
    rows = [hard_iron_row(s) for s in args.seeds]
    for r in rows:
        print(
            f"{r['seed']:4d}  {r['latency_s']:6.1f}s  {r['accept_s']:7.1f}s   {r['rms_before']:9.2f}  "
            f"{r['max_during']:10.2f}  {r['rms_after']:9.2f}  ({r['rms_after_off']:5.2f} {r['rms_after_oracle']:6.2f})"
            f"  {r['implied_max']:14.2f}  {r['hard_iron_err_ut']:7.2f}"
        )
    keys = ("latency_s", "accept_s", "rms_before", "max_during", "rms_after", "rms_after_off", "rms_after_oracle")
    mean = {k: float(np.nanmean([r[k] for r in rows])) for k in (*keys, "implied_max", "hard_iron_err_ut")}
    worst = {k: float(np.nanmax([r[k] for r in rows])) for k in ("latency_s", "accept_s", "max_during", "implied_max")}
    print(
        f"mean  {mean['latency_s']:6.1f}s  {mean['accept_s']:7.1f}s   {mean['rms_before']:9.2f}  "
        f"{mean['max_during']:10.2f}  {mean['rms_after']:9.2f}  ({mean['rms_after_off']:5.2f} "
        f"{mean['rms_after_oracle']:6.2f})  {mean['implied_max']:14.2f}  {mean['hard_iron_err_ut']:7.2f}"
    )
    print(
        f"worst {worst['latency_s']:6.1f}s  {worst['accept_s']:7.1f}s   {'':9s}  {worst['max_during']:10.2f}  "
        f"{'':9s}  {'':15s}  {worst['implied_max']:14.2f}"
    )

    print(f"\ntransient-disturbances ({args.hours:g} h per seed, 50 Hz): false triggers")
    total, hours = 0, 0.0
    for s in args.seeds:
        n, h = false_triggers(s, args.hours)
        total, hours = total + n, hours + h
        print(f"  seed {s}: {n} trigger(s) in {h:g} h")
    print(f"  false triggers per hour: {total / hours:.2f} ({total} in {hours:g} h)")

    off, on, kinds = broad()
    print(f"\nBROAD 32 (magnet attached): heading RMSE recalibration off {off:.2f}°, on {on:.2f}°")
    print(f"  events: {', '.join(kinds)}")
    print(f"\n(benchmark wall time {time.perf_counter() - t_start:.0f} s)")


if __name__ == "__main__":
    main()

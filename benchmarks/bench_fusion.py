"""Throughput of ``headingkit.fusion.estimate`` on 10⁶ samples of real data (the ten BROAD development trials,
repeated) side by side with ``VQF.updateBatch`` and ``vqf.offlineVQF`` in the same run, then on a simulated 200 Hz
drive of 10⁶ samples (with and without wheel speed), piecewise calls as the live pipeline makes them, and a bare
filterpy EKF predict+update loop, and ``smooth`` (forward filter + backward RTS pass) beside ``vqf.offlineVQF``:
samples/s and the peak memory of a fresh process that loads the arrays and smooths them (also for one hour at
200 Hz). Prints figures; asserts nothing about time or memory.

    python benchmarks/bench_fusion.py [--samples 1000000] [--update-rate-hz 10] [--only-smooth]
"""

from __future__ import annotations

import argparse
import concurrent.futures
import multiprocessing
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from vqf import VQF, offlineVQF

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "fusion"))
from broad_cv import trial_paths
from fusion_helpers import load_broad

from headingkit.conventions import R_FRD_FLU
from headingkit.fusion import FusionSettings, HeadingFilter, estimate, smooth
from headingkit.simulation import SimulatedDrive, simulate


def broad_rates(n_target: int, settings: FusionSettings) -> None:
    """The ten BROAD trials one after the other, repeated until ``n_target`` samples: estimate (wall and CPU) and
    VQF online and offline on the very same arrays."""
    trials = [load_broad(p) for p in trial_paths()]
    rate = trials[0].rate_hz
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("gyr", "acc", "mag", "gyr_s", "acc_s", "mag_s")}
    n = 0
    while n < n_target:
        for tr in trials:
            take = min(tr.t.shape[0], n_target - n)
            for k in parts:
                parts[k].append(getattr(tr, k)[:take])
            n += take
            if n >= n_target:
                break
    arrays = {k: np.ascontiguousarray(np.concatenate(v)) for k, v in parts.items()}
    t = np.arange(n) / rate
    start, cpu = time.perf_counter(), time.process_time()
    estimate(t, arrays["gyr"], arrays["acc"], arrays["mag"], settings=settings)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    start = time.perf_counter()
    VQF(1.0 / rate).updateBatch(arrays["gyr_s"], arrays["acc_s"], arrays["mag_s"])
    vqf_online = time.perf_counter() - start
    start = time.perf_counter()
    offlineVQF(arrays["gyr_s"], arrays["acc_s"], arrays["mag_s"], 1.0 / rate)
    vqf_offline = time.perf_counter() - start
    print(f"BROAD data: the ten trials repeated to {n} samples at {rate:.1f} Hz")
    print(f"{'headingkit estimate':40s} {n / wall:12,.0f} samples/s   ({n / cpu:,.0f} per CPU second)")
    print(f"{'VQF.updateBatch (C++)':40s} {n / vqf_online:12,.0f} samples/s")
    print(f"{'vqf.offlineVQF (C++)':40s} {n / vqf_offline:12,.0f} samples/s")


def bare_filterpy_rate(n: int) -> float:
    """Samples/s of the minimum a per-sample filterpy EKF does: predict + a 3-row update on every sample."""
    kf = ExtendedKalmanFilter(dim_x=6, dim_z=3)
    kf.x = np.zeros(6)
    kf.P = np.eye(6) * 1e-3
    kf.Q = np.eye(6) * 1e-8
    h = np.hstack([np.eye(3), np.zeros((3, 3))])
    r = np.eye(3) * 1e-4
    zeros = np.zeros(3)
    z = np.array([1e-3, -1e-3, 2e-3])
    start = time.perf_counter()
    for _ in range(n):
        kf.predict()
        kf.update(z, lambda _x: h, lambda _x: zeros, R=r)
        kf.x[:] = 0.0
    return n / (time.perf_counter() - start)


def piecewise_rate(
    drive: SimulatedDrive, mag: np.ndarray, settings: FusionSettings, piece: int, n_max: int = 120_000
) -> float:
    """Samples/s of ``HeadingFilter.process`` fed in ``piece``-sample calls (with wheel speed), as the pipeline does:
    shows the fixed cost per call (preintegration grid, per-sample outputs) next to the per-update cost."""
    n = min(drive.t.shape[0], n_max)
    filt = HeadingFilter(settings)
    start = time.perf_counter()
    for i in range(0, n, piece):
        sl = slice(i, min(n, i + piece))
        filt.process(drive.t[sl], drive.gyr[sl], drive.acc[sl], mag[sl], speed_mps=drive.speed_mps[sl])
    return n / (time.perf_counter() - start)


def _peak_rss_mb() -> float:
    """This process's peak RSS (the kernel's high-water mark VmHWM), MB; ``ru_maxrss`` where there is no /proc (it
    would carry the parent's peak over into a spawned child on Linux)."""
    status = Path("/proc/self/status")
    if status.exists():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def _fresh_process_job(what: str, path: Path, n: int, update_rate_hz: float) -> tuple[float, float, float, float]:
    """In a fresh process: load the first ``n`` samples of the drive saved in the directory ``path`` and run
    ``what`` (``smooth`` with wheel speed, or ``offlineVQF``); returns (s, peak RSS before the call MB, peak RSS
    after MB, heading RMSE ° or NaN)."""
    d = {f.stem: np.array(np.load(f, mmap_mode="r")[:n]) for f in path.glob("*.npy")}  # only n samples read
    before = _peak_rss_mb()
    start = time.perf_counter()
    rmse = float("nan")
    if what == "smooth":
        settings = FusionSettings(update_rate_hz=update_rate_hz)
        res = smooth(d["t"], d["gyr"], d["acc"], d["mag"], settings=settings, speed_mps=d["speed"])
        elapsed = time.perf_counter() - start
        err = (res.heading_deg - d["heading"] + 180.0) % 360.0 - 180.0
        rmse = float(np.sqrt(np.mean(err**2)))
    else:
        flu = [np.ascontiguousarray(d[k] @ R_FRD_FLU) for k in ("gyr", "acc", "mag")]
        before = _peak_rss_mb()
        start = time.perf_counter()
        offlineVQF(*flu, float(d["t"][1] - d["t"][0]))
        elapsed = time.perf_counter() - start
    return elapsed, before, _peak_rss_mb(), rmse


def smooth_figures(drive: SimulatedDrive, mag: np.ndarray, update_rate_hz: float) -> None:
    """``smooth`` and ``offlineVQF`` on the drive, each in a fresh (spawned) process so that its peak RSS is its own;
    then ``smooth`` on the drive's first hour."""
    n = drive.t.shape[0]
    hour = min(n, int(3600 * drive.rate_hz))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp)
        arrays = {"t": drive.t, "gyr": drive.gyr, "acc": drive.acc, "mag": mag, "speed": drive.speed_mps}
        for name, values in (arrays | {"heading": drive.heading_deg}).items():
            np.save(path / f"{name}.npy", values)
        jobs = [("smooth", n), ("offlineVQF", n), ("smooth", hour)]
        ctx = multiprocessing.get_context("spawn")
        figures = []
        for what, m in jobs:  # one at a time: the timings do not share the CPU with each other
            with concurrent.futures.ProcessPoolExecutor(1, mp_context=ctx) as pool:
                figures.append(pool.submit(_fresh_process_job, what, path, m, update_rate_hz).result())
    for (what, m), (elapsed, before, peak, rmse) in zip(jobs, figures, strict=True):
        label = f"{'headingkit smooth (forward + RTS)' if what == 'smooth' else 'vqf.offlineVQF (C++)'}"
        label += f", {m / drive.rate_hz / 3600:.2f} h"
        extra = f", heading RMSE {rmse:.2f}° (speed)" if what == "smooth" else ""
        print(
            f"{label:40s} {m / elapsed:12,.0f} samples/s   peak RSS {peak:,.0f} MB "
            f"(process with imports and arrays loaded: {before:,.0f} MB){extra}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--update-rate-hz", type=float, default=10.0)
    parser.add_argument("--only-smooth", action="store_true", help="only the smoother beside offlineVQF")
    args = parser.parse_args()
    rate_hz = 200.0
    settings = FusionSettings(update_rate_hz=args.update_rate_hz)
    if not args.only_smooth:
        broad_rates(args.samples, settings)
        print()
    drive = simulate("drive", duration_s=(args.samples - 1) / rate_hz, rate_hz=rate_hz, seed=0)
    n = drive.t.shape[0]
    cal = drive.calibration_truth()
    mag = cal.apply(drive.mag)
    print(
        f"simulated drive: {n} samples at {rate_hz:.0f} Hz ({n / rate_hz / 3600:.2f} h), "
        f"updates at {args.update_rate_hz:g} Hz"
    )
    if args.only_smooth:
        smooth_figures(drive, mag, args.update_rate_hz)
        return

    start, cpu = time.perf_counter(), time.process_time()
    res = estimate(drive.t, drive.gyr, drive.acc, mag, settings=settings)
    hk = n / (time.perf_counter() - start)
    hk_cpu = n / (time.process_time() - cpu)
    err = (res.heading_deg - drive.heading_deg + 180.0) % 360.0 - 180.0

    # The same with wheel speed (speed compensation and the accelerometer-bias states active).
    start, cpu = time.perf_counter(), time.process_time()
    res_v = estimate(drive.t, drive.gyr, drive.acc, mag, settings=settings, speed_mps=drive.speed_mps)
    hk_v = n / (time.perf_counter() - start)
    hk_v_cpu = n / (time.process_time() - cpu)
    err_v = (res_v.heading_deg - drive.heading_deg + 180.0) % 360.0 - 180.0

    # VQF works in z-up sensor axes: FRD → FLU is the same diagonal flip.
    flu = [np.ascontiguousarray(v @ R_FRD_FLU) for v in (drive.gyr, drive.acc, mag)]
    start = time.perf_counter()
    offlineVQF(*flu, 1.0 / rate_hz)
    vq = n / (time.perf_counter() - start)

    pieces = {piece: piecewise_rate(drive, mag, settings, piece) for piece in (200, 2000)}
    pieces[20] = piecewise_rate(drive, mag, settings, 20, n_max=24_000)  # the live loop's 100 ms blocks

    n_bare = min(n, 20_000)
    bare = bare_filterpy_rate(n_bare)

    rmse = float(np.sqrt(np.mean(err**2)))
    print(f"{'headingkit estimate (filterpy EKF)':40s} {hk:12,.0f} samples/s   heading RMSE {rmse:.2f}° (no speed)")
    print(f"{'  same, per CPU second of this process':40s} {hk_cpu:12,.0f} samples/s   (shared machines)")
    rmse_v = float(np.sqrt(np.mean(err_v**2)))
    print(f"{'headingkit estimate with wheel speed':40s} {hk_v:12,.0f} samples/s   heading RMSE {rmse_v:.2f}° (speed)")
    print(f"{'  same, per CPU second of this process':40s} {hk_v_cpu:12,.0f} samples/s")
    for piece, rate in sorted(pieces.items()):
        label = f"HeadingFilter.process, {piece}-sample calls"
        print(f"{label:40s} {rate:12,.0f} samples/s   ({piece / rate * 1e6:,.0f} µs per call, wheel speed)")
    print(f"{'vqf.offlineVQF (C++)':40s} {vq:12,.0f} samples/s")
    print(f"{'bare filterpy predict+update per sample':40s} {bare:12,.0f} samples/s   (timed on {n_bare} samples)")
    print(f"one hour of 200 Hz data: headingkit {720_000 / hk:.1f} s, offlineVQF {720_000 / vq:.2f} s")
    smooth_figures(drive, mag, args.update_rate_hz)


if __name__ == "__main__":
    main()

"""CPU share of ``headingkit run`` at 200 Hz input: CAN decode + pipeline + recording (printed, never asserted).

Run: ``python benchmarks/bench_run.py [--duration S] [--realtime-duration S]``.

Two measurements of the same command on the built-in simulated vehicle (three IMU frames per sample = 600
frames/s over a python-can virtual bus):

* as fast as possible: process CPU time per second of vehicle time (what a 200 Hz bus would cost);
* ``--realtime``: the command paced at wall-clock speed, CPU time over wall time (includes polling and the
  emitter thread that stands in for the bus).

Each also runs with ``--no-record`` so the recorder's share is visible.

Under load (issue 19): ``--background-load 3200`` (J1939-like traffic of other controllers; with the IMU's ≈ 600
frames/s about a full 500 kbit/s bus of 8-byte frames) at 200 Hz, paced in real time for ``--load-duration`` s
(default 120), recording on: CPU share per thread, the notifier queue's high-water mark against its limit, frames
dropped, and whether ``/imu/raw`` holds every sample the simulator sent. ``--only-load`` runs just that.

Live stream (issue 17): the same paced 200 Hz run, recording on, for ``--live-duration`` s (default 40) without
``--foxglove``, with it and no viewer, with one viewer subscribed to ``/heading``, ``/mag/calibrated``,
``/ekf/state`` and ``/tf``, and with one subscribed to every topic (``/can/rx`` included). The viewer is
``tests/ws_viewer.py`` in a process of its own (its CPU is not counted); the CPU share is that of every thread of
the run's process (the Foxglove SDK's native threads included, read from /proc) over the steady part, less the
simulator's emitter; each configuration ``--live-repeats`` times (default 2), interleaved. ``--only-live`` runs
just that.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import resource
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from headingkit.cli import main as cli_main


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _measure(args: list[str]) -> tuple[float, float]:
    cpu0, wall0 = _cpu_s(), time.perf_counter()
    try:
        cli_main(args)
    except SystemExit as exc:
        if exc.code not in (0, None):
            raise
    return _cpu_s() - cpu0, time.perf_counter() - wall0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, default=120.0, help="vehicle time of the fast runs, s")
    parser.add_argument("--realtime-duration", type=float, default=40.0, help="length of the paced runs, s")
    parser.add_argument("--load-duration", type=float, default=120.0, help="length of the paced run under load, s")
    parser.add_argument("--background-load", type=float, default=3200.0, help="other traffic, frames/s")
    parser.add_argument("--only-load", action="store_true", help="only the run under background load")
    parser.add_argument("--live-duration", type=float, default=40.0, help="length of the paced --foxglove runs, s")
    parser.add_argument("--live-repeats", type=int, default=2, help="runs of each --foxglove configuration")
    parser.add_argument("--only-live", action="store_true", help="only the runs with and without --foxglove")
    opts = parser.parse_args()
    if opts.only_load:
        _under_load(opts.background_load, opts.load_duration)
        return
    if opts.only_live:
        _live_stream(opts.live_duration, opts.live_repeats)
        return
    with tempfile.TemporaryDirectory() as tmp:
        logs = str(Path(tmp) / "logs")
        base = ["run", "--simulate", "--quiet", "--seed", "1"]
        _measure([*base, "--duration", "5", "--no-record"])  # warm-up: imports, WMM, DBC
        rows = []
        for record in (False, True):
            extra = ["--log-dir", logs] if record else ["--no-record"]
            for mode, flags, short, long in (
                ("fast", [], opts.duration / 4, opts.duration),
                ("realtime", ["--realtime"], opts.realtime_duration / 4, opts.realtime_duration),
            ):
                # Two lengths, differenced: start-up (imports, simulation, WMM, DBC) cancels out.
                cpu_a, wall_a = _measure([*base, "--duration", str(short), *flags, *extra])
                cpu_b, wall_b = _measure([*base, "--duration", str(long), *flags, *extra])
                d_cpu, d_wall, d_veh = cpu_b - cpu_a, wall_b - wall_a, long - short
                share = d_cpu / (d_wall if mode == "realtime" else d_veh)
                rows.append((mode, record, long, cpu_b, wall_b, share))
        threads = {}
        for record in (False, True):
            extra = ["--log-dir", logs] if record else ["--no-record"]
            for block_ms in (50, 100):
                threads[record, block_ms] = _per_thread(
                    [
                        *base,
                        "--duration",
                        str(opts.realtime_duration),
                        "--realtime",
                        "--block-ms",
                        str(block_ms),
                        *extra,
                    ]
                )
    print("\nheadingkit run --simulate at 200 Hz (decode + pipeline [+ recording]); target ≤ 5 % of one core")
    print("(CPU share from the difference of a long and a short run, so start-up cost is excluded)")
    print(f"{'mode':<9} {'record':<7} {'vehicle s':>9} {'cpu s':>7} {'wall s':>7} {'CPU share':>10}")
    for mode, record, dur, cpu, wall, share in rows:
        print(f"{mode:<9} {'yes' if record else 'no':<7} {dur:9.1f} {cpu:7.2f} {wall:7.2f} {100 * share:9.2f} %")
    print("\nreal-time runs, CPU share per thread over the steady part (sampled from /proc):")
    for (record, block_ms), shares in threads.items():
        live = sum(v for k, v in shares.items() if not k.startswith("headingkit-emitter"))
        parts = ", ".join(f"{k} {100 * v:.2f} %" for k, v in sorted(shares.items(), key=lambda kv: -kv[1]))
        print(f"  recording {'on ' if record else 'off'}, --block-ms {block_ms}: {parts}")
        print(
            f"    => a live run (all threads but the simulator's emitter, which stands in for the CAN controller): "
            f"{100 * live:.2f} % of one core"
        )
    _live_stream(opts.live_duration, opts.live_repeats)


def _under_load(frames_per_s: float, duration_s: float) -> None:
    """The paced run with background traffic: CPU per thread, the queue, and every IMU sample recorded."""
    from headingkit.recording import read_tables

    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        out = io.StringIO()
        args = ["run", "--simulate", "--quiet", "--seed", "1", "--duration", str(duration_s), "--realtime",
                "--background-load", str(frames_per_s), "--log-dir", tmp, "--json"]  # fmt: skip
        with contextlib.redirect_stdout(out):
            shares = _per_thread(args)
        summary = json.loads(out.getvalue())
        imu = read_tables(summary["recordings"], ["/imu/raw"])["/imu/raw"]
    sent = round(duration_s * 200) + 1
    live = sum(v for k, v in shares.items() if not k.startswith("headingkit-emitter"))
    parts = ", ".join(f"{k} {100 * v:.2f} %" for k, v in sorted(shares.items(), key=lambda kv: -kv[1]))
    q = summary["queue"]
    print(f"\nunder load: --background-load {frames_per_s:g} frames/s + the IMU at 200 Hz, paced {duration_s:g} s, "
          f"recording on  [load {load:.2f} at the start]")  # fmt: skip
    print(f"  frames received {summary['frames']:,} (background, not the IMU's: {summary['rejects']['unknown_id']:,})")
    print(
        f"  IMU samples sent {sent:,}, processed {summary['samples']:,}, on /imu/raw {len(imu):,}: "
        f"{'none lost' if len(imu) == sent else f'{sent - len(imu)} LOST'}"
    )
    print(
        f"  notifier queue: high-water mark {q['max_queued_frames']} of {q['queue_limit']} frames, "
        f"{q['dropped_frames']} dropped"
    )
    print(f"  CPU per thread: {parts}")
    print(f"    => a live run (all threads but the simulator's emitter): {100 * live:.2f} % of one core")


LIVE_TOPICS = ("/heading", "/mag/calibrated", "/ekf/state", "/tf")
"""What a viewer watching the heading subscribes to (the issue's case; the target: ≤ 1 % of a core added)."""
VIEWER = Path(__file__).resolve().parents[1] / "tests" / "ws_viewer.py"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _live_stream(duration_s: float, repeats: int = 2) -> None:
    """CPU share of the paced 200 Hz run without and with --foxglove (no viewer, 4 topics, every topic), each
    configuration run ``repeats`` times, interleaved (the machine's other load drifts between runs)."""
    load = os.getloadavg()[0]
    configs = (
        ("recording, no --foxglove", False, None),
        ("--foxglove, no viewer", True, None),
        (f"--foxglove, 1 viewer: {', '.join(LIVE_TOPICS)}", True, LIVE_TOPICS),
        ("--foxglove, 1 viewer: every topic (/can/rx included)", True, ()),
    )
    runs: dict[str, list[tuple[float, float, dict[str, Any], dict[str, int]]]] = {c[0]: [] for c in configs}
    with tempfile.TemporaryDirectory() as tmp:
        base = ["run", "--simulate", "--quiet", "--seed", "1", "--duration", str(duration_s), "--realtime",
                "--log-dir", tmp, "--json"]  # fmt: skip
        for _ in range(repeats):
            for label, live, topics in configs:
                runs[label].append(_live_run(base, live, topics))
    print(f"\nlive stream: paced 200 Hz run, recording on, {duration_s:g} s each, {repeats} runs per line, "
          f"interleaved  [load {load:.2f} at the start]")  # fmt: skip
    base_share = float(np.mean([r[0] for r in runs[configs[0][0]]]))
    for label, live, _ in configs:
        shares = [r[0] for r in runs[label]]
        mean = float(np.mean(shares))
        each = ", ".join(f"{100 * v:.2f}" for v in shares)
        added = f"; added: {100 * (mean - base_share):+.2f} % of a core" if live else ""
        print(f"  {label}: {100 * mean:.2f} % of one core (runs: {each} %){added}")
        if live:
            summary, got = runs[label][-1][2:]
            fox = summary["foxglove"]
            sdk_mean = float(np.mean([r[1] for r in runs[label]]))
            print(f"    the sender thread and the SDK's threads alone: {100 * sdk_mean:.2f} %; last run: sent "
                  f"{fox['messages_sent']:,} messages, dropped {fox['messages_dropped']}, the viewer got "
                  f"{sum(got.values()):,} ({got.get('/heading', 0):,} on /heading of {summary['samples']:,} "
                  f"samples); block latency max {summary['block_latency']['max_ms']:.1f} ms")  # fmt: skip


def _live_run(
    base: list[str], live: bool, topics: tuple[str, ...] | None
) -> tuple[float, float, dict[str, Any], dict[str, int]]:
    """One paced run (with a viewer process subscribed to ``topics``, () = every topic, None = no viewer): the CPU
    share of the run's threads less the emitter, that of the live stream's own threads, the summary, what the
    viewer got per topic."""
    port = _free_port()
    args = [*base, *(["--foxglove", "--foxglove-port", str(port)] if live else [])]
    viewer = None
    if topics is not None:
        cmd = [sys.executable, str(VIEWER), f"ws://127.0.0.1:{port}", *topics]
        viewer = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        shares = _task_shares(args)
    summary = json.loads(out.getvalue())
    got = json.loads(viewer.communicate(timeout=120)[0] or "{}") if viewer is not None else {}
    share = sum(v for k, v in shares.items() if not k.startswith("headingkit-emitter"))
    own = sum(v for k, v in shares.items() if k.startswith(("tokio", "headingkit-foxglove")))
    return share, own, summary, got


def _task_shares(args: list[str], *, skip_s: float = 3.0, period_s: float = 0.5) -> dict[str, float]:
    """Run ``args`` in this process; each thread's CPU share over the steady part, every native thread included
    (``/proc/self/task``: named by Python when it is a Python thread, else by the kernel's ``comm``)."""
    first: dict[int, tuple[str, float, float]] = {}
    last: dict[int, tuple[float, float]] = {}
    done = threading.Event()
    me = threading.get_native_id()

    def sample() -> None:
        t_start = time.perf_counter()
        while not done.wait(period_s):
            now = time.perf_counter()
            if now - t_start < skip_s:
                continue
            names = {th.native_id: th.name for th in threading.enumerate() if th.native_id is not None}
            for entry in os.listdir("/proc/self/task"):
                tid = int(entry)
                if tid == me:
                    continue
                cpu = _thread_cpu_s(tid)
                if cpu is None:
                    continue
                name = names.get(tid) or _comm(tid)
                first.setdefault(tid, (name, cpu, now))
                last[tid] = (cpu, now)

    sampler = threading.Thread(target=sample, name="bench-sampler", daemon=True)
    sampler.start()
    me = sampler.native_id or me
    try:
        _measure(args)
    finally:
        done.set()
        sampler.join()
    shares: dict[str, float] = {}
    for tid, (name, cpu0, t0) in first.items():
        cpu1, t1 = last[tid]
        if t1 > t0:
            key = name.split(" for bus")[0]
            shares[key] = shares.get(key, 0.0) + (cpu1 - cpu0) / (t1 - t0)
    return shares


def _comm(tid: int) -> str:
    try:
        with open(f"/proc/self/task/{tid}/comm") as fh:
            return fh.read().strip()
    except OSError:
        return f"thread {tid}"


def _thread_cpu_s(native_id: int) -> float | None:
    try:
        with open(f"/proc/self/task/{native_id}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _per_thread(args: list[str], *, skip_s: float = 3.0, period_s: float = 0.5) -> dict[str, float]:
    """Run ``args`` and return each thread's CPU share over the run's steady part (Linux /proc)."""
    first: dict[int, tuple[str, float, float]] = {}
    last: dict[int, tuple[float, float]] = {}
    done = threading.Event()

    def sample() -> None:
        t_start = time.perf_counter()
        while not done.wait(period_s):
            now = time.perf_counter()
            for th in threading.enumerate():
                if th.native_id is None or th.name == "bench-sampler":
                    continue
                cpu = _thread_cpu_s(th.native_id)
                if cpu is None:
                    continue
                if now - t_start < skip_s:
                    continue
                first.setdefault(th.native_id, (th.name, cpu, now))
                last[th.native_id] = (cpu, now)

    sampler = threading.Thread(target=sample, name="bench-sampler", daemon=True)
    sampler.start()
    try:
        _measure(args)
    finally:
        done.set()
        sampler.join()
    shares: dict[str, float] = {}
    for tid, (name, cpu0, t0) in first.items():
        cpu1, t1 = last[tid]
        if t1 > t0:
            key = name.split(" for bus")[0]
            shares[key] = shares.get(key, 0.0) + (cpu1 - cpu0) / (t1 - t0)
    return shares


if __name__ == "__main__":
    main()

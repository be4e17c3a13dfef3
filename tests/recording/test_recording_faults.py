"""Disk faults while recording: a full disk (ENOSPC) and a directory that turns read-only.

The writer keeps going (no exception reaches it), the status says what happened, the cut file is readable up to
its last complete chunk and passes the conformance check after repair, and recording resumes in a new file (whose
``/log`` says what happened) once the disk takes data again. A full disk is real, on a small tmpfs where this process
may mount one (root on Linux); a full disk and a read-only file system are also injected as writer errors, which
runs everywhere (a mounted file system cannot be turned read-only while a file on it is open for writing).
"""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from headingkit.recording import Recorder, RecordingSettings, read_messages, read_tables, recorder, repair
from headingkit.recording.conformance import check

RATE = 200
PERIOD_NS = 1_000_000_000 // RATE
T0 = 1_700_000_000_000_000_000


def _block(rec: Recorder, k: int, n: int = 20) -> np.ndarray:
    """Write samples k..k+n of a 200 Hz run as a live block (IMU, heading, a CAN frame per sample)."""
    t = T0 + np.arange(k, k + n, dtype=np.int64) * PERIOD_NS
    rng = np.random.default_rng(k)
    rec.write_block(
        "/can/rx", t, {"id": np.full(n, 0x123), "dlc": np.full(n, 8), "data": rng.integers(0, 255, (n, 64))}
    )
    rec.write_block("/imu/raw", t, {"acc": rng.normal(size=(n, 3)), "gyr": rng.normal(size=(n, 3)),
                                    "mag": rng.normal(size=(n, 3))})  # fmt: skip
    rec.write_block("/heading", t, {"heading_deg": rng.uniform(0, 360, n)})
    rec.end_block()
    return t


@pytest.fixture(autouse=True)
def _fast_retry(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(recorder, "RETRY_S", 0.0)


def _settings(directory: Path) -> RecordingSettings:
    return RecordingSettings(directory=str(directory), fsync="never", max_duration_s=0.0, max_file_size_mb=0.0,
                             chunk_flush_interval_s=0.1)  # fmt: skip


def _assert_cut_file_is_good(path: Path, last_written_ns: int) -> None:
    """The cut file, repaired, is conformant and holds everything up to the fault within 1 s."""
    fixed = repair(path).output
    report = check(fixed)
    assert report.ok, str(report)
    imu = read_tables([fixed], ["/imu/raw"])["/imu/raw"]
    assert len(imu) > 0
    assert last_written_ns - int(imu.t_ns[-1]) <= 1_000_000_000
    assert np.all(np.diff(imu.t_ns) == PERIOD_NS)  # no gap inside: a prefix of what was written


class _Disk:
    """Streams that fail with ``errno`` while ``failing`` (an injected full disk or read-only directory)."""

    def __init__(self) -> None:
        self.failing: int | None = None

    def wrap(self, stream: Any) -> Any:
        disk = self

        class Stream:
            def __getattr__(self, name: str) -> Any:
                return getattr(stream, name)

            def write(self, data: Any) -> int:
                if disk.failing is not None:
                    raise OSError(disk.failing, os.strerror(disk.failing))
                return int(stream.write(data))

            def flush(self) -> None:
                if disk.failing is not None:
                    raise OSError(disk.failing, os.strerror(disk.failing))
                stream.flush()

        return Stream()


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS])
def test_an_injected_write_error_suspends_then_recording_resumes(tmp_path: Path, monkeypatch, code: int) -> None:
    disk = _Disk()
    real_new_path = Recorder._new_path

    def new_path(self: Recorder) -> tuple[Path, Any]:
        path, stream = real_new_path(self)  # a new file is created; writing to it fails while the disk does
        return path, disk.wrap(stream)

    monkeypatch.setattr(Recorder, "_new_path", new_path)
    with Recorder(vehicle="van", settings=_settings(tmp_path)) as rec:
        k = 0
        for _ in range(30):  # 3 s of data
            last = _block(rec, k)
            k += 20
        first = rec.path
        disk.failing = code
        for _ in range(20):  # the disk fails: the writer is not told, the status is
            _block(rec, k)
            k += 20
        st = rec.status()
        assert st.state == "suspended" and st.faults == 1
        assert os.strerror(code) in st.problem
        assert st.cut_files == (first,)
        assert st.dropped_messages > 0
        disk.failing = None
        for _ in range(10):
            _block(rec, k)
            k += 20
        assert rec.status().state == "recording"
        second = rec.path
    assert second != first and rec.paths == [first, second]
    _assert_cut_file_is_good(first, int(last[-1]))
    report = check(second)
    assert report.ok, str(report)
    notes = [m.data["message"] for m in read_messages(second, "/log")]
    assert len(notes) == 1 and "recording resumed after a disk fault" in notes[0] and first.name in notes[0]
    assert os.strerror(code) in notes[0]


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 2 MB tmpfs (skipped where this process may not mount one)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if sys.platform != "linux" or os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root on Linux to mount a small tmpfs")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode(errors='replace').strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True, check=False)


def test_a_full_disk_suspends_and_recording_resumes_when_space_returns(small_disk: Path) -> None:
    filler = small_disk / "filler"
    filler.write_bytes(b"\0" * 1_600_000)  # about 400 kB left
    with Recorder(vehicle="van", settings=_settings(small_disk / "logs")) as rec:
        k = 0
        while rec.status().state == "recording" and k < 200 * 120:
            last = _block(rec, k)
            k += 20
        st = rec.status()
        assert st.state == "suspended", "the disk never filled"
        assert "No space left on device" in st.problem
        (cut,) = st.cut_files
        for _ in range(5):  # still full: nothing raised, still suspended
            _block(rec, k)
            k += 20
        assert rec.status().state == "suspended"
        filler.unlink()  # space returns
        for _ in range(10):
            _block(rec, k)
            k += 20
        assert rec.status().state == "recording"
        resumed = rec.path
    assert resumed is not None and resumed != cut
    fixed_dir = small_disk.parent / "repaired"
    fixed_dir.mkdir()
    shutil.copy(cut, fixed_dir / cut.name)
    _assert_cut_file_is_good(fixed_dir / cut.name, int(last[-1]))
    assert check(resumed).ok


def test_run_simulate_goes_on_when_the_disk_fills(small_disk: Path) -> None:
    """The whole command on a 2 MB disk: the run completes (exit 0, every sample processed), says what happened,
    and the cut file repairs into a conformant one."""
    cmd = [sys.executable, "-m", "headingkit.cli", "run", "--simulate", "--duration", "60", "--log-dir",
           str(small_disk), "--json"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    import json

    summary = json.loads(done.stdout)
    assert summary["samples"] == 12_001
    (problem,) = summary["recording_problems"]
    assert "No space left on device" in problem
    (first, *_) = sorted(Path(p) for p in summary["recordings"])
    out = small_disk.parent / "first.mcap"
    shutil.copy(first, out)
    fixed = repair(out).output
    assert check(fixed).ok

"""A real 200 Hz recording process: SIGKILL loses at most ~1 s (after repair); SIGINT/SIGTERM lose nothing."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from recording_helpers import nan_equal, with_timestamp

from headingkit.recording import info, read_messages, repair
from headingkit.recording.synthetic import TOPICS_PER_SAMPLE, sample_messages, sample_time_ns

RATE_HZ = 200.0
PERIOD_NS = int(1e9 / RATE_HZ)


def _record_then_signal(tmp_path: Path, signum: int, after_samples: int) -> tuple[Path, int, int, str]:
    """Start the synthetic recorder, send ``signum`` once it has written ``after_samples``; (file, last, rc, err)."""
    cmd = [
        sys.executable,
        "-m",
        "headingkit.recording.synthetic",
        "--dir",
        str(tmp_path),
        "--rate",
        str(RATE_HZ),
        "--duration",
        "60",
        "--fsync",
        "never",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    path: Path | None = None
    last = -1
    deadline = time.monotonic() + 30.0
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            kind, _, value = line.strip().partition(" ")
            if kind == "path":
                path = Path(value)
            elif kind == "sample":
                last = int(value)
                if last >= after_samples:
                    proc.send_signal(signum)
                    break
            if time.monotonic() > deadline:
                pytest.fail("recording subprocess did not reach the sample count in time")
        rest, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    for line in rest.splitlines():  # samples completed between our read and the signal
        kind, _, value = line.partition(" ")
        if kind == "sample":
            last = int(value)
    assert path is not None
    return path, last, proc.returncode, err


def _expected(n_samples: int) -> list[tuple[str, int, dict]]:
    return [(t, ts, with_timestamp(t, ts, m)) for i in range(n_samples) for t, ts, m in sample_messages(i, RATE_HZ)]


def test_sigkill_loses_at_most_about_one_second(tmp_path: Path) -> None:
    path, last, rc, _ = _record_then_signal(tmp_path, signal.SIGKILL, after_samples=500)  # 2.5 s of data
    assert rc == -signal.SIGKILL
    assert not info(path).finished
    fixed = repair(path).output
    got = [(m.topic, m.t_ns, m.data) for m in read_messages(fixed)]
    expected = _expected(last + 2)
    # everything recovered is exactly what was written, in order, without gaps
    assert got == expected[: len(got)]
    last_recovered_ns = got[-1][1]
    # Lost: the open chunk, which spans < 1 s of data (flush interval), plus one sample split across the chunk
    # boundary and one that may have been written but not yet reported.
    assert sample_time_ns(last, RATE_HZ) - last_recovered_ns <= 1_000_000_000 + 2 * PERIOD_NS
    # the reader gives the same directly from the unfinished file
    assert [(m.topic, m.t_ns, m.data) for m in read_messages(path)] == nan_equal(got)


@pytest.mark.parametrize(("signum", "exit_code"), [(signal.SIGINT, 130), (signal.SIGTERM, 128 + signal.SIGTERM)])
def test_sigint_and_sigterm_finish_the_file_and_lose_nothing(tmp_path: Path, signum: int, exit_code: int) -> None:
    path, last, rc, err = _record_then_signal(tmp_path, signum, after_samples=150)
    assert rc == exit_code, err
    assert "Traceback" not in err
    result = info(path)
    assert result.finished, "summary written"
    got = [(m.topic, m.t_ns, m.data) for m in read_messages(path)]
    assert result.message_count == len(got)
    n_topics = len(TOPICS_PER_SAMPLE)
    # every sample reported as written is there; after them at most the one being written when the signal came,
    # partial or whole (a signal between its last write and its report line leaves it whole but unreported)
    assert (last + 1) * n_topics <= len(got) <= (last + 2) * n_topics
    assert got == _expected(last + 2)[: len(got)]

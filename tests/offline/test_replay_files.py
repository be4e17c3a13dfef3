"""The replay's file half in a worker process: the same output as in-process, errors and ends handled."""

from __future__ import annotations

import io
import os
from pathlib import Path

import pytest
from mcap.reader import make_reader

from headingkit.calibration import Calibration
from headingkit.config import load_config
from headingkit.errors import RecordingError, SourceError
from headingkit.offline import replay
from headingkit.offline.replay_files import _InWorker, _Spec, open_file_side


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    """Every message in file order (chunk by chunk, as written), CRCs checked by mcap's own reader."""
    with open(path, "rb") as f:
        reader = make_reader(io.BytesIO(f.read()), validate_crcs=True)
        return [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]


def _child_processes() -> list[int]:
    """This process's child processes (Linux /proc; empty elsewhere), but multiprocessing's resource tracker, a
    helper that lives as long as this process once any multiprocessing queue was made."""
    pid = os.getpid()
    path = Path(f"/proc/{pid}/task/{pid}/children")
    children = [int(p) for p in path.read_text().split()] if path.exists() else []

    def command(child: int) -> bytes:
        try:
            return Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            return b""

    return [c for c in children if b"resource_tracker" not in command(c)]


def _chunk_count(path: Path) -> int:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    return summary.statistics.chunk_count


def test_worker_and_in_process_replays_write_the_same_file(tmp_path, wrong_drive) -> None:
    config = load_config(wrong_drive.config)
    cal = Calibration.load(wrong_drive.calibration)
    out = {}
    for parallel in (False, True):
        out[parallel] = tmp_path / f"parallel-{parallel}.mcap"
        res = replay(wrong_drive.logs, config, cal, out[parallel], parallel=parallel)
        assert res.parallel is parallel
        assert res.samples > 0 and res.copied > 0
    serial, worker = (_messages(out[p]) for p in (False, True))
    assert len(serial) > 10_000
    assert serial == worker  # same messages, same order, same bytes
    assert _chunk_count(out[False]) == _chunk_count(out[True])
    # one chunk per 2000-sample block (150 s at 200 Hz in 60 s windows: 6 + 6 + 3 blocks), every topic in it
    n_blocks = sum(-(-min(12_000, res.samples - k) // 2000) for k in range(0, res.samples, 12_000))
    assert n_blocks <= _chunk_count(out[True]) <= n_blocks + 3
    assert {t for t, _, _ in worker} >= {"/imu/raw", "/heading", "/ekf/state", "/tf", "/can/rx", "/truth/pose"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["parallel-False.mcap", "parallel-True.mcap"]  # no leftovers


def test_an_unreadable_input_is_reported_from_the_worker(tmp_path, good_drive) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all" * 10)
    config = load_config(good_drive.config)
    cal = Calibration.load(good_drive.calibration)
    with pytest.raises(SourceError, match=r"bad\.mcap"):
        replay([bad], config, cal, tmp_path / "out.mcap", parallel=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap"]  # no output, no temporary directory


def test_a_failure_in_the_pipeline_half_stops_the_worker(tmp_path, good_drive) -> None:
    config = load_config(good_drive.config)
    cal = Calibration.load(good_drive.calibration)

    class Stop(Exception):
        pass

    def stop(fraction: float) -> None:
        raise Stop

    with pytest.raises(Stop):
        replay(good_drive.logs, config, cal, tmp_path / "out.mcap", parallel=True, progress=stop)
    assert list(tmp_path.iterdir()) == []
    assert _child_processes() == []  # the worker is gone


def test_a_worker_that_dies_is_an_error_not_a_hang(tmp_path, good_drive) -> None:
    config = load_config(good_drive.config)
    side = _InWorker(_Spec(good_drive.logs, tmp_path, config.name, config.to_dict(), 10_000_000_000))
    windows = side.windows()
    first = next(windows)
    assert first.t_ns.size > 0
    side._process.kill()
    with pytest.raises(RecordingError, match="ended unexpectedly"):
        for _ in windows:  # the windows it had already sent, then the end of the pipe
            pass
    side.abort()
    assert side._process.exitcode is not None


def test_auto_mode_uses_a_worker_when_two_cores_are_usable(tmp_path, good_drive) -> None:
    config = load_config(good_drive.config)
    side, in_worker = open_file_side(good_drive.logs, tmp_path, vehicle=config.name, config=config.to_dict())
    try:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        assert in_worker is (cores is not None and cores >= 2)
    finally:
        side.abort()


def test_raw_topics_are_copied_byte_for_byte(tmp_path, wrong_drive) -> None:
    from headingkit.recording import read_tables

    config = load_config(wrong_drive.config)
    out = tmp_path / "out.mcap"
    replay(wrong_drive.logs, config, Calibration.load(wrong_drive.calibration), out)
    topics = ["/imu/raw", "/can/rx", "/truth/pose", "/truth/sensor"]
    before, after = read_tables(wrong_drive.logs, topics), read_tables([out], topics)
    for topic in topics:
        assert len(before[topic]) > 1000, topic
        assert after[topic].t_ns.tolist() == before[topic].t_ns.tolist(), topic
        assert after[topic].raw().tobytes() == before[topic].raw().tobytes(), topic  # temperature etc. kept


@pytest.mark.parametrize("parallel", [True, False])
def test_sigterm_stops_the_replay_and_leaves_nothing_behind(tmp_path, good_drive, parallel) -> None:
    import signal

    config = load_config(good_drive.config)
    cal = Calibration.load(good_drive.calibration)
    before = signal.getsignal(signal.SIGTERM)

    def terminate(fraction: float) -> None:
        os.kill(os.getpid(), signal.SIGTERM)

    with pytest.raises(SystemExit) as stopped:
        replay(good_drive.logs, config, cal, tmp_path / "out.mcap", parallel=parallel, progress=terminate)
    assert stopped.value.code == 143
    assert list(tmp_path.iterdir()) == []  # no output, no temporary directory
    assert _child_processes() == []  # the worker is gone
    assert signal.getsignal(signal.SIGTERM) is before  # handler restored

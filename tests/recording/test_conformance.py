"""Every kind of MCAP file headingkit produces passes the conformance check with no error and no warning.

The kinds: a ``run --simulate`` recording, a rotated pair, a file repaired after ``kill -9``, a replayed file (of an
MCAP recording and of a CAN log), a repaired copy of a file another writer left out of order. The check itself is
shown to find what it is for (messages out of order, a wrong statistic, a missing message index).
"""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.writer import Writer

from headingkit.recording import repair
from headingkit.recording.conformance import check

REPO = Path(__file__).resolve().parents[2]


def _vehicle(directory: Path, rotate_s: float) -> Path:
    """configs/simulated.toml with files rotated every ``rotate_s`` of data."""
    directory.mkdir(parents=True, exist_ok=True)
    text = (REPO / "configs" / "simulated.toml").read_text(encoding="utf-8")
    text = text.replace('file = "simulated.cal.toml"', f'file = "{REPO / "configs" / "simulated.cal.toml"}"')
    text = text.replace("max_duration_s = 3600.0", f'max_duration_s = {rotate_s}\nfsync = "never"')
    text = text.replace("enabled = true                # NMEA", "enabled = false               # NMEA")
    path = directory / "vehicle.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "headingkit.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)


def _assert_conformant(path: Path) -> None:
    report = check(path)
    assert report.messages > 0, path
    assert report.ok, str(report)


@pytest.fixture(scope="module")
def simulated(tmp_path_factory) -> tuple[Path, list[Path]]:
    """A 30 s `run --simulate` of the `drive` scenario, files rotated every 12 s: (vehicle, files)."""
    base = tmp_path_factory.mktemp("conformance")
    vehicle = _vehicle(base / "vehicle", 12.0)
    done = _run("run", "--simulate", "--scenario", "drive", "--duration", "30", "--vehicle", str(vehicle),
                "--log-dir", str(base / "logs"), "--quiet")  # fmt: skip
    assert done.returncode == 0, done.stderr
    files = sorted((base / "logs").rglob("*.mcap"))
    assert len(files) == 3
    return vehicle, files


def test_a_simulated_run_and_its_rotated_files_are_conformant(simulated) -> None:
    _, files = simulated
    for path in files:
        _assert_conformant(path)
    # every topic of the run is in every file, also those that stayed empty
    from headingkit.recording import info

    for path in files:
        topics = {t.topic: t.message_count for t in info(path).topics}
        assert {"/calibration/events", "/log", "/truth/pose", "/can/rx"} <= set(topics)
    assert info(files[0]).topics and all(t.message_count == 0 for t in info(files[0]).topics if t.topic == "/log")


def test_replayed_files_are_conformant(simulated, tmp_path: Path) -> None:
    vehicle, files = simulated
    out = tmp_path / "replayed.mcap"
    done = _run("replay", *map(str, files), "--vehicle", str(vehicle), "--out", str(out))
    assert done.returncode == 0, done.stderr
    _assert_conformant(out)
    can_log = tmp_path / "drive.log"
    done = _run("simulate", "--duration", "20", "--out", str(can_log))
    assert done.returncode == 0, done.stderr
    out_can = tmp_path / "replayed-can.mcap"
    done = _run("replay", str(can_log), "--vehicle", str(vehicle), "--out", str(out_can))
    assert done.returncode == 0, done.stderr
    _assert_conformant(out_can)


def test_a_recording_repaired_after_kill_9_is_conformant(tmp_path: Path) -> None:
    vehicle = _vehicle(tmp_path / "vehicle", 3600.0)
    logs = tmp_path / "logs"
    cmd = [sys.executable, "-m", "headingkit.cli", "run", "--simulate", "--duration", "600", "--vehicle",
           str(vehicle), "--log-dir", str(logs), "--quiet"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            found = list(logs.rglob("*.mcap"))
            if found and found[0].stat().st_size > 3_000_000:  # several chunks written
                break
            time.sleep(0.05)
        else:
            pytest.fail("the run did not write its recording in time")
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    (cut,) = logs.rglob("*.mcap")
    assert not check(cut).ok  # unfinished: no summary, no footer
    fixed = repair(cut).output
    _assert_conformant(fixed)


def _out_of_order_file(path: Path) -> None:
    """A file as mcap's own Writer makes it when messages are added out of log-time order (as headingkit did)."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=2000)
        w.start(library="test")
        sid = w.register_schema("s", "jsonschema", b"{}")
        channels = [w.register_channel(f"/t{k}", "json", sid) for k in range(2)]
        for block in range(5):
            for c in channels:  # topic by topic within a block: times go back at each topic
                for i in range(20):
                    w.add_message(c, 1_000 + block * 100 + i * 5, b"{}", 1_000 + block * 100 + i * 5)
        w.finish()


def test_the_check_finds_out_of_order_messages_and_repair_puts_them_in_order(tmp_path: Path) -> None:
    bad = tmp_path / "old.mcap"
    _out_of_order_file(bad)
    report = check(bad)
    assert not report.errors
    assert any("is less than the latest log time" in w for w in report.warnings)
    _assert_conformant(repair(bad).output)


def test_the_check_finds_a_wrong_statistic_and_a_missing_index(tmp_path: Path) -> None:
    from headingkit.recording.mcapwriter import McapWriter, Messages

    def write(**kwargs) -> bytes:
        import numpy as np

        buf = io.BytesIO()
        w = McapWriter(buf, library="test")
        w.start()
        sid = w.add_schema("s", "jsonschema", b"{}")
        c = w.add_channel("/t", "json", sid)
        w.write_chunk([Messages(c, np.arange(10, dtype=np.int64), [b"{}"] * 10, np.arange(10))])
        w.finish()
        return buf.getvalue()

    good = write()
    path = tmp_path / "x.mcap"
    path.write_bytes(good)
    _assert_conformant(path)
    # the Statistics record holds the message count as a u64 right after its opcode and length
    from mcap.reader import make_reader

    summary = make_reader(io.BytesIO(good)).get_summary()
    assert summary is not None
    offset = _summary_record(good, 0x0B)
    damaged = bytearray(good)
    damaged[offset + 9] += 1  # message_count + 1
    path.write_bytes(bytes(damaged))
    report = check(path)
    assert any("Statistics.message_count" in e for e in report.errors)
    assert any("summary CRC" in e for e in report.errors)
    # drop the chunk's MessageIndex by turning its opcode into an unknown one
    index_at = next(iter(summary.chunk_indexes)).message_index_offsets
    (pos,) = index_at.values()
    damaged = bytearray(good)
    damaged[pos] = 0x7F
    path.write_bytes(bytes(damaged))
    report = check(path)
    assert any("no MessageIndex record for channel" in w for w in report.warnings)


def _summary_record(data: bytes, opcode: int) -> int:
    """Offset of the first record with ``opcode`` in the summary section (from the Footer's summary_start)."""
    import struct

    footer_at = len(data) - 8 - (9 + 20)
    (summary_start,) = struct.unpack_from("<Q", data, footer_at + 9)
    pos = summary_start
    while pos < footer_at:
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == opcode:
            return pos
        pos += 9 + length
    raise AssertionError(f"no record {opcode:#x} in the summary")

"""``headingkit logs info|repair``: right output, clear errors, exit codes, never a traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from headingkit.cli import app, main
from headingkit.recording import info, salvage
from headingkit.recording.synthetic import TOPICS_PER_SAMPLE

runner = CliRunner()


@pytest.fixture
def recorded(record_synthetic) -> tuple[Path, list]:
    paths, expected = record_synthetic(400)
    return paths[0], expected


def _main(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        main(args)
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def test_info_json_reports_duration_topics_vehicle_calibrations(recorded) -> None:
    path, expected = recorded
    result = runner.invoke(app, ["logs", "info", str(path), "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["finished"] is True
    assert doc["message_count"] == len(expected)
    assert doc["duration_s"] == pytest.approx(399 / 200.0)
    assert {t: v["count"] for t, v in doc["topics"].items()} == dict.fromkeys(TOPICS_PER_SAMPLE, 400)
    assert doc["vehicle"] == "test-van"
    assert [c["model"] for c in doc["calibrations"]] == ["full"]


def test_info_text_output(recorded) -> None:
    path, _ = recorded
    result = runner.invoke(app, ["logs", "info", str(path)])
    assert result.exit_code == 0, result.output
    for text in (
        "finished",
        "test-van",
        "/heading",
        "headingkit/msg/Heading",
        "foxglove_msgs/msg/FrameTransform",
        "model=full",
    ):
        assert text in result.stdout


def test_info_on_cut_file_warns_and_repair_writes_a_finished_copy(recorded, tmp_path: Path, capsys) -> None:
    path, _ = recorded
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size * 3 // 4])  # inside the second chunk
    code, out, err = _main(["logs", "info", str(cut)], capsys)
    assert code == 0
    assert "UNFINISHED" in out and "logs repair" in err
    code, out, err = _main(["logs", "repair", str(cut), "--out", str(tmp_path / "fixed.mcap")], capsys)
    assert code == 0, err
    assert "wrote" in err  # one-line facts go to stderr (issue 14)
    fixed = info(tmp_path / "fixed.mcap")
    assert fixed.finished and fixed.message_count == salvage(cut).report.messages > 0
    code, _, err = _main(["logs", "repair", str(cut), "--out", str(tmp_path / "fixed.mcap")], capsys)
    assert code != 0 and "already exists" in err


@pytest.mark.parametrize(
    ("kind", "info_says", "repair_says"),
    [
        ("empty", "is empty", "is empty"),
        ("text", "not an MCAP file", "not an MCAP file"),
        ("cut-in-first-chunk", "no complete chunk could be read", "nothing could be salvaged"),
        ("missing", "no such file", "no such file"),
    ],
)
def test_bad_input_gives_clear_message_and_nonzero_exit(
    recorded, tmp_path: Path, capsys, kind: str, info_says: str, repair_says: str
) -> None:
    path, _ = recorded
    bad = tmp_path / f"{kind}.mcap"
    if kind == "empty":
        bad.write_bytes(b"")
    elif kind == "text":
        bad.write_text("timestamp,heading\n0,12.5\n")
    elif kind == "cut-in-first-chunk":
        first = min(r.offset for r in salvage(path).chunks)
        bad.write_bytes(path.read_bytes()[: first + 200])
    for command, needle in (("info", info_says), ("repair", repair_says)):
        code, out, err = _main(["logs", command, str(bad)], capsys)
        assert code != 0
        assert "Traceback" not in err + out
        text = "".join(err.split())  # rich wraps long lines: compare without whitespace
        assert "".join(needle.split()) in text
        assert bad.name in text
    assert not (tmp_path / f"{kind}.repaired.mcap").exists()


def test_subprocess_never_prints_a_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a recording")
    proc = subprocess.run(
        [sys.executable, "-m", "headingkit.cli", "logs", "info", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr and "not an MCAP file" in " ".join(proc.stderr.split())


def test_info_verify_finds_a_damaged_chunk_in_a_finished_file(recorded, tmp_path: Path, capsys) -> None:
    path, _ = recorded
    victim = min(salvage(path).chunks, key=lambda r: r.offset)
    data = bytearray(path.read_bytes())
    data[victim.offset + 9 + victim.length - 3] ^= 0x55
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    code, out, _ = _main(["logs", "info", str(bad)], capsys)  # the summary alone looks fine
    assert code == 0 and "finished" in out
    code, out, _ = _main(["logs", "info", "--verify", "--json", str(bad)], capsys)
    assert code == 0
    doc = json.loads(out)
    assert doc["salvage"]["chunks_dropped"] == 1 and "dropped" in doc["salvage"]["problem"]

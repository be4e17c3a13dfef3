"""Salvage and repair: every complete chunk of a cut or damaged file is kept, CRC-checked; inputs never touched."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader, make_reader
from recording_helpers import nan_equal

from headingkit.errors import RecordingError
from headingkit.recording import info, read_messages, repair, salvage
from headingkit.recording.mcapfile import MAGIC, read_chunk


def _cut(src: Path, dst: Path, size: int) -> Path:
    dst.write_bytes(src.read_bytes()[:size])
    return dst


def _triples(paths) -> list[tuple[str, int, dict]]:
    return [(m.topic, m.t_ns, m.data) for m in read_messages(paths)]


def _mcap_reads_with_crcs(path: Path) -> int:
    with open(path, "rb") as f:
        n_seek = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
    with open(path, "rb") as f:
        n_stream = sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages())
    assert n_seek == n_stream
    return n_seek


@pytest.fixture
def recording(record_synthetic, tmp_path: Path) -> tuple[Path, list]:
    # flush every 0.25 s of data → ~12 chunks in 3 s, so cuts land in many different chunks
    paths, expected = record_synthetic(600, chunk_flush_interval_s=0.25)
    return paths[0], expected


def test_every_cut_keeps_a_prefix_of_whole_chunks(recording, tmp_path: Path) -> None:
    path, expected = recording
    size = path.stat().st_size
    full = salvage(path)
    assert full.report is not None and full.report.finished and full.report.problem is None
    assert full.report.data_crc_ok is True
    boundaries = sorted(r.offset + 9 + r.length for r in full.chunks)
    previous = -1
    cuts = {*range(40, size, size // 7), *(b - 1 for b in boundaries[::3]), *boundaries[1::3]}
    for cut in sorted(cuts):
        part = _cut(path, tmp_path / "part.mcap", cut)
        contents = salvage(part)
        report = contents.report
        assert report is not None and not report.finished
        got = _triples(part)
        # a prefix of what was written, made of whole chunks only: exactly the chunks ending before the cut
        kept_chunks = sum(1 for b in boundaries if b <= cut)
        assert report.chunks_kept == kept_chunks
        assert got == expected[: len(got)]
        assert len(got) >= previous
        previous = len(got)
        if report.messages:
            out = repair(part, tmp_path / "fixed.mcap", overwrite=True)
            assert out.messages_written == len(got)
            assert _mcap_reads_with_crcs(out.output) == len(got)
            assert _triples(out.output) == nan_equal(got)
            assert info(out.output).finished


def test_damaged_chunk_is_dropped_by_salvage_and_refused_by_the_reader(recording, tmp_path: Path) -> None:
    path, expected = recording
    chunks = sorted(salvage(path).chunks, key=lambda r: r.offset)
    victim = chunks[3]
    data = bytearray(path.read_bytes())
    data[victim.offset + 9 + victim.length - 5] ^= 0xFF  # flip a byte inside the compressed records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=r"chunk at offset \d+ is damaged"):
        list(read_messages(bad))
    report = salvage(bad).report
    assert report is not None and report.chunks_dropped == 1 and report.chunks_kept == len(chunks) - 1
    fixed = repair(bad).output
    assert fixed.name == "bad.repaired.mcap"
    with open(path, "rb") as f:
        sizes = [len(read_chunk(f, c, path)) for c in chunks]
    first = sum(sizes[:3])
    got = _triples(fixed)
    assert got == expected[:first] + expected[first + sizes[3] :]
    assert _mcap_reads_with_crcs(fixed) == len(got)


def test_zeroed_tail_after_power_cut_is_ignored(recording, tmp_path: Path) -> None:
    path, expected = recording
    data = path.read_bytes()
    cut = len(data) // 2
    part = tmp_path / "zeros.mcap"
    part.write_bytes(data[:cut] + b"\x00" * 4096)  # file length grew but the blocks never reached the disk
    got = _triples(part)
    assert got and got == expected[: len(got)]
    report = salvage(part).report
    assert report is not None and report.problem is not None


def test_reader_salvages_a_truncated_last_file_across_rotation(record_synthetic, tmp_path: Path) -> None:
    paths, expected = record_synthetic(800, max_duration_s=1.0)
    assert len(paths) >= 3
    last = paths[-1]
    _cut(last, last, last.stat().st_size * 2 // 3)  # simulate the crash of the last file
    reports = []
    got = [(m.topic, m.t_ns, m.data) for m in read_messages(paths, on_salvage=reports.append)]
    assert [r.path for r in reports] == [last]
    assert got == expected[: len(got)]
    assert len(got) > sum(info(p).message_count for p in paths[:-1])


def test_repair_never_touches_the_input(recording, tmp_path: Path) -> None:
    path, _ = recording
    part = _cut(path, tmp_path / "crash.mcap", path.stat().st_size // 2)
    before = part.read_bytes()
    with pytest.raises(RecordingError, match="refusing to overwrite the input"):
        repair(part, part)
    with pytest.raises(RecordingError, match="refusing to overwrite the input"):
        repair(part, tmp_path / "." / "crash.mcap", overwrite=True)
    out = repair(part).output
    with pytest.raises(RecordingError, match="already exists"):
        repair(part)
    repair(part, overwrite=True)
    assert part.read_bytes() == before
    assert out.exists() and not list(tmp_path.glob(".*tmp*"))


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"", "is empty"),
        (b"hello world, not mcap at all", "not an MCAP file"),
        (b"\x89MCA", "not an MCAP file"),
    ],
)
def test_non_mcap_input_is_refused_clearly(tmp_path: Path, content: bytes, match: str) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    for call in (info, salvage, repair, lambda q: list(read_messages(q))):
        with pytest.raises(RecordingError, match=match):
            call(p)


def test_header_only_file_has_nothing_to_repair(recording, tmp_path: Path) -> None:
    path, _ = recording
    first_chunk = min(r.offset for r in salvage(path).chunks)
    part = _cut(path, tmp_path / "early.mcap", first_chunk + 100)  # cut inside the first chunk
    assert list(read_messages(part)) == []
    with pytest.raises(RecordingError, match="nothing could be salvaged"):
        repair(part)
    assert info(part).message_count == 0


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such file"):
        info(tmp_path / "nope.mcap")
    with pytest.raises(RecordingError, match=r"holds no \.mcap files"):
        list(read_messages(tmp_path))
    shutil.copyfile(__file__, tmp_path / "a.mcap")
    assert MAGIC not in (tmp_path / "a.mcap").read_bytes()[:8]
    with pytest.raises(RecordingError, match="not an MCAP file"):
        list(read_messages(tmp_path))


def test_unchunked_file_from_another_writer_is_read(tmp_path: Path) -> None:
    from mcap.writer import Writer

    p = tmp_path / "plain.mcap"
    with open(p, "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start()
        sid = w.register_schema("headingkit.Heading", "jsonschema", b"{}")
        cid = w.register_channel("/heading", "json", sid)
        for k in (3, 1, 2):
            w.add_message(cid, k, b'{"heading_deg":%d}' % k, k)
        w.finish()
    assert [(m.t_ns, m.data["heading_deg"]) for m in read_messages(p)] == [(1, 1), (2, 2), (3, 3)]
    assert info(p).message_count == 3

"""headingkit's own MCAP writer: the numpy chunk builder equals the plain one, and mcap's own readers read its files."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader

from headingkit.errors import RecordingError
from headingkit.recording.mcapwriter import McapWriter, Messages, chunk_records, chunk_records_plain


def _pieces(seed: int) -> list[Messages]:
    """Random pieces like a block's: fixed-size topics at shared and own times, JSON singles, equal times, times
    older than ``latest`` (raised), several pieces of one channel."""
    rng = np.random.default_rng(seed)
    base = 1_000 + np.sort(rng.integers(0, 400, size=40)).astype(np.int64)
    pieces = []
    for k in range(int(rng.integers(1, 9))):
        channel = int(rng.integers(1, 6))
        kind = rng.integers(0, 3)
        if kind == 0:  # a per-sample topic at the block's sample times
            times = base
        elif kind == 1:  # frames at their own times, some equal to sample times
            times = np.sort(np.concatenate([base[::3], rng.integers(900, 1500, size=11)])).astype(np.int64)
        else:
            times = rng.integers(900, 1500, size=int(rng.integers(1, 4))).astype(np.int64)
        n = times.shape[0]
        seqs = np.arange(1, n + 1) + 100 * k
        if kind == 2:
            payloads: np.ndarray | list[bytes] = [rng.bytes(int(rng.integers(0, 30))) for _ in range(n)]
        else:
            payloads = rng.integers(0, 256, size=(n, 8 + channel), dtype=np.uint8)
        publish = None if rng.random() < 0.5 else times + 7
        pieces.append(Messages(channel, times, payloads, seqs, publish))
    return pieces


@pytest.mark.parametrize("seed", range(40))
def test_numpy_chunk_builder_equals_the_plain_one(seed: int) -> None:
    pieces = _pieces(seed)
    latest = 1_000 + seed * 10  # some messages are older than what was written before
    plain, fast = chunk_records_plain(pieces, latest), chunk_records(pieces, latest)
    assert bytes(fast.records) == bytes(plain.records)
    assert (fast.count, fast.start_ns, fast.end_ns) == (plain.count, plain.start_ns, plain.end_ns)
    assert fast.index.keys() == plain.index.keys()
    for c in plain.index:
        assert np.array_equal(fast.index[c], plain.index[c])


def _write(pieces_per_chunk: list[list[Messages]], **kwargs) -> bytes:
    buf = io.BytesIO()
    w = McapWriter(buf, library="test", **kwargs)
    w.start()
    sid = w.add_schema("s", "jsonschema", b"{}")
    for k in range(5):
        w.add_channel(f"/t{k + 1}", "json", sid)
    w.add_metadata("m", {"a": "1"})
    w.add_attachment(5, 6, "cal.toml", "application/toml", b"x = 1")
    for pieces in pieces_per_chunk:
        w.write_chunk(pieces)
    w.finish()
    return buf.getvalue()


def test_mcaps_own_readers_read_what_the_writer_wrote() -> None:
    chunks = [_pieces(s) for s in range(6)]
    data = _write(chunks)
    expected = []
    latest = 0
    for pieces in chunks:  # what each chunk holds, as the plain builder says
        content = chunk_records_plain(pieces, latest)
        latest = max(latest, content.end_ns)
        expected.extend(sorted(((int(c), int(t)) for c, e in content.index.items() for t, _ in e), key=lambda x: x[1]))
    with_index = make_reader(io.BytesIO(data), validate_crcs=True)
    summary = with_index.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(expected) == sum(len(m) for p in chunks for m in p)
    assert summary.statistics.chunk_count == len(chunks)
    got = [(c.id, m.log_time) for _, c, m in with_index.iter_messages(log_time_order=False)]
    assert sorted(got) == sorted(expected)
    streamed = [m.log_time for _, _, m in NonSeekingReader(io.BytesIO(data), validate_crcs=True).iter_messages()]
    assert streamed == sorted(streamed), "log times never decrease in file order"
    assert [a.name for a in with_index.iter_attachments()] == ["cal.toml"]
    assert [m.metadata for m in with_index.iter_metadata()] == [{"a": "1"}]


def test_zstd_level_changes_only_the_compressed_bytes() -> None:
    chunks = [_pieces(s) for s in range(4)]
    fast, small = _write(chunks, zstd_level=1), _write(chunks, zstd_level=19)
    assert fast != small

    def contents(data: bytes) -> list[tuple[int, int, bytes]]:
        return [(c.id, m.log_time, m.data) for _, c, m in make_reader(io.BytesIO(data)).iter_messages()]

    assert contents(fast) == contents(small)


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_other_compressions_read_back(compression: str) -> None:
    chunks = [_pieces(s) for s in range(3)]
    ref = _write(chunks)
    data = _write(chunks, compression=compression)

    def contents(data: bytes) -> list[tuple[int, int, bytes]]:
        return [(c.id, m.log_time, m.data) for _, c, m in make_reader(io.BytesIO(data)).iter_messages()]

    assert contents(data) == contents(ref)


def test_misuse_is_refused_with_a_named_reason() -> None:
    w = McapWriter(io.BytesIO(), library="test")
    with pytest.raises(RecordingError, match="start"):
        w.add_schema("s", "jsonschema", b"{}")
    w.start()
    with pytest.raises(RecordingError, match="schema 3"):
        w.add_channel("/x", "json", 3)
    with pytest.raises(RecordingError, match="channel 1"):
        w.write_chunk([Messages(1, np.array([1]), [b"{}"], np.array([1]))])
    with pytest.raises(RecordingError, match="compression"):
        McapWriter(io.BytesIO(), library="test", compression="brotli")

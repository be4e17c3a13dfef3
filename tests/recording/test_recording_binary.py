"""Binary (ros2msg + CDR) per-sample topics: bulk writes, bulk reads, and an independent CDR decoder agrees."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from headingkit.errors import RecordingError
from headingkit.recording import (
    TOPICS,
    Recorder,
    RecordingSettings,
    encode_message,
    read_messages,
    read_tables,
    stamp,
)
from headingkit.recording.mcapfile import scan

T0 = 1_767_225_600_000_000_000
BINARY = sorted(name for name, topic in TOPICS.items() if topic.layout is not None)


def _columns(name: str, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Random values for every settable field of a topic's layout."""
    layout = TOPICS[name].layout
    assert layout is not None
    out = {}
    for field in layout.field_names:
        if field.startswith("timestamp.") or field in ("parent_frame_id", "child_frame_id"):
            continue
        dtype = layout.dtype[field]
        shape = (n, *dtype.shape)
        if dtype.base.kind == "f":
            out[field] = rng.normal(size=shape)
        elif field.startswith("flags.") or field.startswith("is_") or field == "mag_disturbed":
            out[field] = rng.random(shape) < 0.5
        else:
            out[field] = rng.integers(0, 200, size=shape)
    return out


def _record(
    directory: Path, blocks: list[tuple[str, np.ndarray, dict[str, np.ndarray]]], **settings: object
) -> list[Path]:
    s = RecordingSettings(directory=str(directory), fsync="never", **settings)  # type: ignore[arg-type]
    with Recorder(vehicle="van", settings=s) as rec:
        for topic, t_ns, columns in blocks:
            rec.write_block(topic, t_ns, columns)
        return rec.paths


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], dict[str, tuple[np.ndarray, dict]]]:
    rng = np.random.default_rng(7)
    blocks = []
    written: dict[str, tuple[list[np.ndarray], list[dict]]] = {name: ([], []) for name in BINARY}
    for b in range(12):  # 12 blocks of 50 samples at 200 Hz: 3 s, so several chunks
        t_ns = T0 + (np.arange(50) + 50 * b) * 5_000_000
        for name in BINARY:
            cols = _columns(name, 50, rng)
            blocks.append((name, t_ns, cols))
            written[name][0].append(t_ns)
            written[name][1].append(cols)
    paths = _record(tmp_path_factory.mktemp("binary"), blocks)
    expected = {
        name: (np.concatenate(ts), {k: np.concatenate([c[k] for c in cs]) for k in cs[0]})
        for name, (ts, cs) in written.items()
    }
    return paths, expected


def test_read_tables_returns_exactly_what_was_written(recorded) -> None:
    paths, expected = recorded
    tables = read_tables(paths, BINARY)
    for name in BINARY:
        t_ns, cols = expected[name]
        table = tables[name]
        assert np.array_equal(table.t_ns, t_ns), name
        for field, values in cols.items():
            assert np.array_equal(table[field], values.astype(table[field].dtype)), (name, field)
        assert np.array_equal(table["timestamp.sec"], t_ns // 1_000_000_000)
        assert np.array_equal(table["timestamp.nanosec"], t_ns % 1_000_000_000)


def test_an_independent_cdr_decoder_reads_the_same_values(recorded) -> None:
    """mcap-ros2-support (the ROS 2 CDR decoder Foxglove's ecosystem uses) decodes every field to our values."""
    paths, expected = recorded
    seen = dict.fromkeys(BINARY, 0)
    with open(paths[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            t_ns, cols = expected[channel.topic]
            i = int(np.searchsorted(t_ns, message.log_time))
            assert decoded.timestamp.sec * 1_000_000_000 + decoded.timestamp.nanosec == message.log_time
            for field, values in cols.items():
                node = decoded
                for part in field.split("."):
                    node = getattr(node, part)
                got = np.frombuffer(node, dtype=np.uint8) if isinstance(node, bytes) else np.asarray(node)
                assert np.array_equal(got, np.asarray(values[i]).astype(got.dtype)), (channel.topic, field)
            if channel.topic == "/tf":
                assert (decoded.parent_frame_id, decoded.child_frame_id) == ("world", "base_link")
            seen[channel.topic] += 1
    assert seen == {name: len(expected[name][0]) for name in BINARY}


def test_read_messages_gives_the_dict_form_of_binary_topics(recorded) -> None:
    paths, expected = recorded
    t_ns, cols = expected["/heading"]
    got = [m for m in read_messages(paths, "/heading")]
    assert [m.t_ns for m in got] == t_ns.tolist()
    assert got[3].data["heading_deg"] == cols["heading_deg"][3]
    assert got[3].data["flags"]["at_rest"] is bool(cols["flags.at_rest"][3])
    assert got[3].data["timestamp"] == stamp(int(t_ns[3]))


def test_a_truncated_file_without_message_indexes_is_read_by_walking_its_chunks(recorded, tmp_path: Path) -> None:
    paths, expected = recorded
    data = paths[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    contents = scan(cut)
    assert contents.report is not None and contents.chunks  # salvaged
    table = read_tables([cut], ["/imu/raw"])["/imu/raw"]
    t_ns, cols = expected["/imu/raw"]
    n = len(table)
    assert 0 < n < len(t_ns)
    assert np.array_equal(table.t_ns, t_ns[:n]) and np.array_equal(table["acc"], cols["acc"][:n])


def test_rows_copied_with_write_rows_are_byte_identical(recorded, tmp_path: Path) -> None:
    paths, _ = recorded
    source = read_tables(paths, ["/can/rx", "/truth/pose"])
    with Recorder(vehicle="copy", settings=RecordingSettings(directory=str(tmp_path), fsync="never")) as rec:
        for name, table in source.items():
            rec.write_rows(name, table.t_ns, table.raw())
        out = rec.paths
    copied = read_tables(out, ["/can/rx", "/truth/pose"])
    for name in source:
        assert np.array_equal(copied[name].t_ns, source[name].t_ns)
        assert copied[name].raw().tobytes() == source[name].raw().tobytes()


def test_json_recordings_of_per_sample_topics_still_read_as_tables(tmp_path: Path) -> None:
    """Logs written before the binary encoding (JSON on /imu/raw) convert row by row into the same tables."""
    from mcap.writer import Writer

    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("headingkit.ImuSample", "jsonschema", b"{}")
        cid = w.register_channel("/imu/raw", "json", sid)
        for i in range(5):
            t = T0 + i * 5_000_000
            msg = {"acc": [0.0, 0.0, -9.8], "gyr": [0.1 * i, 0.0, 0.0], "mag": [20.0, 0.0, 40.0]}
            if i % 2:
                msg["speed_mps"] = 3.0
            w.add_message(cid, t, encode_message(t, msg), t)
        w.finish()
    table = read_tables([path], ["/imu/raw"])["/imu/raw"]
    assert np.allclose(table["gyr"][:, 0], 0.1 * np.arange(5))
    assert np.isnan(table["speed_mps"][0]) and table["speed_mps"][1] == 3.0


def test_bad_blocks_are_refused_with_the_field_named(tmp_path: Path) -> None:
    s = RecordingSettings(directory=str(tmp_path), fsync="never")
    with Recorder(vehicle="van", settings=s) as rec:
        t = T0 + np.arange(3)
        with pytest.raises(RecordingError, match="no field 'heading'"):
            rec.write_block("/heading", t, {"heading": np.zeros(3)})
        with pytest.raises(RecordingError, match="acc"):
            rec.write_block("/imu/raw", t, {"acc": np.zeros((3, 2))})
        with pytest.raises(RecordingError, match=r"shape \(3,\), expected \(3, 3\)"):
            rec.write_block("/imu/raw", t, {"gyr": np.zeros(3)})  # would broadcast silently
        with pytest.raises(RecordingError, match="JSON topic"):
            rec.write_block("/log", t, {})
        with pytest.raises(RecordingError, match="≥ 0"):
            rec.write_block("/heading", np.array([-1, 0, 1]), {})
        with pytest.raises(RecordingError, match="not a per-sample"):
            read_tables(rec.paths, ["/calibration/events"])

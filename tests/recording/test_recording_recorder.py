"""Recorder: exact round trip of every topic, right summary, metadata/attachments, rotation, naming, errors."""

from __future__ import annotations

import itertools
import json
import re
import threading
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, make_reader
from recording_helpers import nan_equal, with_timestamp

from headingkit.errors import ConfigError, RecordingError
from headingkit.recording import Recorder, RecordingSettings, info, read_messages, stamp
from headingkit.recording.messages import calibration_event, location_fix
from headingkit.recording.recorder import CALIBRATION_ATTACHMENT, CONFIG_METADATA, RECORDING_METADATA
from headingkit.recording.synthetic import TOPICS_PER_SAMPLE


def _mcap_messages(path: Path, *, seeking: bool) -> list[tuple[str, int, bytes]]:
    """Messages as mcap's own reader sees them, with CRC validation (NonSeekingReader also checks the data CRC)."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True) if seeking else NonSeekingReader(f, validate_crcs=True)
        return [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages(log_time_order=seeking)]


def test_every_topic_round_trips_exactly(settings: RecordingSettings) -> None:
    t0 = 1_767_225_600_000_000_000
    written = []
    with Recorder(vehicle="van", settings=settings) as rec:
        for k in range(3):
            t = t0 + k * 5_000_000
            items = [
                (
                    "/can/rx",
                    {"id": 0x18FF0001 + k, "is_extended_id": True, "dlc": 2, "data": "AQI=", "is_error_frame": False},
                ),
                ("/imu/raw", {"acc": [0.1, -0.2, -9.81], "gyr": [0.001, 0.002, -0.003], "mag": [20.1, -3.3, 44.7]}),
                ("/mag/calibrated", {"mag": [19.0, -2.0, 44.0], "norm": 47.97}),
                (
                    "/heading",
                    {
                        "heading_deg": 359.99,
                        "true_heading_deg": 2.49,
                        "heading_sigma_deg": 0.4,
                        "roll_deg": -1.0,
                        "pitch_deg": 0.5,
                        "flags": {"mag_rejected": True, "acc_rejected": False, "at_rest": False},
                    },
                ),
                (
                    "/ekf/state",
                    {
                        "quat": [1.0, 0.0, 0.0, 0.0],
                        "gyro_bias": [1e-5, 0.0, -1e-5],
                        "covariance_diag": [1e-3] * 6,
                        "innovations": {"acc": [0.1, 0.2], "mag_heading": 0.1},
                    },
                ),
                ("/calibration/residual", {"field_strength": 48.0, "rms_residual": 0.3, "n_samples": 10}),
                ("/calibration/events", calibration_event(t, "accepted", "better_fit", calibration={"model": "full"})),
                (
                    "/tf",
                    {
                        "parent_frame_id": "world",
                        "child_frame_id": "base_link",
                        "translation": {"x": 0.0, "y": 0.0, "z": 0.0},
                        "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                    },
                ),
                ("/location", location_fix(t, 52.0, 4.0)),
                (
                    "/truth/pose",
                    {
                        "quat": [1.0, 0.0, 0.0, 0.0],
                        "heading_deg": 1.0,
                        "true_heading_deg": 3.5,
                        "roll_deg": 0.0,
                        "pitch_deg": 0.0,
                    },
                ),
                ("/truth/sensor", {"gyro_bias": [0.0, 0.0, 0.0], "hard_iron": [1.0, 2.0, 3.0], "mag_disturbed": True}),
            ]
            for topic, msg in items:
                rec.write(topic, t, msg)
                written.append((topic, t, with_timestamp(topic, t, msg)))
            rec.log("error", f"sample {k} failed", t)
            written.append(
                ("/log", t, {"timestamp": stamp(t), "level": 4, "message": f"sample {k} failed", "name": "headingkit"})
            )
        path = rec.path
    got = [(m.topic, m.t_ns, m.data) for m in read_messages(path)]
    assert got == written
    assert len(_mcap_messages(path, seeking=True)) == len(written)


def test_summary_statistics_metadata_and_calibrations(record_synthetic) -> None:
    paths, expected = record_synthetic(450)
    (path,) = paths
    result = info(path)
    assert result.finished and result.salvage is None
    assert result.message_count == len(expected) == 450 * len(TOPICS_PER_SAMPLE)
    assert {t.topic: t.message_count for t in result.topics} == dict.fromkeys(TOPICS_PER_SAMPLE, 450)
    assert result.start_ns == expected[0][1] and result.end_ns == expected[-1][1]
    assert result.duration_s == pytest.approx(449 / 200.0, abs=1e-9)
    # chunks close at least once per second of data: 449/200 s of data → ≥ 2 chunks
    assert result.chunk_count >= 2
    assert result.vehicle == "test-van"
    assert result.metadata[CONFIG_METADATA]["vehicle.name"] == "test-van"
    assert result.metadata[RECORDING_METADATA]["file_index"] == "0"
    (cal,) = result.calibrations
    assert cal.model == "full" and cal.field_strength == 48.0
    # mcap's own reader agrees, CRCs validated
    with open(path, "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(expected)
    assert summary.statistics.message_start_time == expected[0][1]
    as_written = [(topic, t_ns) for topic, t_ns, _ in expected]
    assert [(t, ts) for t, ts, _ in _mcap_messages(path, seeking=False)] == as_written
    assert [(t, ts) for t, ts, _ in _mcap_messages(path, seeking=True)] == as_written
    assert [(m.topic, m.t_ns, m.data) for m in read_messages(path)] == expected


def test_calibration_is_attached_again_when_it_changes(settings: RecordingSettings) -> None:
    with Recorder(vehicle="van", settings=settings) as rec:
        assert rec.attach_calibration('[calibration]\nmodel = "hard"\nfield_strength = 47.0\n', 10)
        rec.write("/heading", 10, {"heading_deg": 1.0})
        assert not rec.attach_calibration(b'[calibration]\nmodel = "hard"\nfield_strength = 47.0\n', 20)
        assert rec.attach_calibration({"calibration": {"model": "full", "field_strength": 48.0}}, 30)
        path = rec.path
    cals = info(path).calibrations
    assert [(c.log_time_ns, c.model, c.field_strength) for c in cals] == [(10, "hard", 47.0), (30, "full", 48.0)]
    with open(path, "rb") as f:
        attachments = list(make_reader(f).iter_attachments())
    assert all(a.name == CALIBRATION_ATTACHMENT and a.media_type == "application/toml" for a in attachments)
    assert tomllib.loads(attachments[1].data.decode())["calibration"]["model"] == "full"


def test_rotation_by_duration_and_size_keeps_every_message(record_synthetic, tmp_path: Path) -> None:
    # 1200 samples = 6 s of data; rotate every 2 s of data → 3 files (+1 if the last flush lands on a boundary)
    paths, expected = record_synthetic(1200, max_duration_s=2.0)
    assert 3 <= len(paths) <= 4
    for i, p in enumerate(paths):
        r = info(p)
        assert r.finished and r.vehicle == "test-van" and len(r.calibrations) == 1, "each file describes itself"
        assert r.metadata[RECORDING_METADATA]["file_index"] == str(i)
        assert r.metadata[RECORDING_METADATA]["previous_file"] == ("" if i == 0 else paths[i - 1].name)
        # rotation happens at a chunk flush after the limit: ≤ limit + one flush interval of data
        assert r.duration_s <= 2.0 + 1.0 + 0.01
    assert [(m.topic, m.t_ns, m.data) for m in read_messages(reversed(paths))] == expected
    assert [(m.topic, m.t_ns, m.data) for m in read_messages(paths[0].parent)] == expected

    sized, expected2 = record_synthetic(
        1200, max_file_size_mb=0.1, max_duration_s=0.0, directory=str(tmp_path / "sized")
    )
    assert len(sized) >= 3
    assert all(p.stat().st_size < 0.1e6 + 150_000 for p in sized)  # limit + at most one 1-s chunk (~100 kB)
    assert [(m.topic, m.t_ns, m.data) for m in read_messages(sized)] == expected2


def test_time_and_topic_filters(record_synthetic) -> None:
    paths, expected = record_synthetic(400, max_duration_s=0.7)
    lo, hi = expected[800][1], expected[2000][1]
    got = [(m.topic, m.t_ns, m.data) for m in read_messages(paths, ["/heading", "/tf"], lo, hi)]
    assert got == [e for e in expected if e[0] in ("/heading", "/tf") and lo <= e[1] < hi]
    assert [m.topic for m in read_messages(paths, "/imu/raw")] == ["/imu/raw"] * 400


def test_out_of_order_writes_are_written_in_time_order_and_keep_their_own_timestamp(
    settings: RecordingSettings,
) -> None:
    """Within a chunk messages are sorted by log time (equal times in the order written); a message older than an
    earlier chunk's is written at the latest log time so far — its ``timestamp`` field keeps its own time."""
    s = RecordingSettings(directory=settings.directory, fsync="never", chunk_flush_interval_s=0.01)
    times = [t * 3_000_000 for t in (50, 10, 40, 20, 30, 30, 5)]
    with Recorder(vehicle="van", settings=s) as rec:
        for k, t in enumerate(times):
            rec.write("/log", t, {"level": 2, "message": str(k)})
            if k % 3 == 0:
                rec.flush()  # chunks: [50], [10, 40, 20], [30, 30, 5]
        path = rec.path
    written = [(m.log_time, m.publish_time, int(json.loads(m.data)["message"])) for m in _raw_messages(path)]
    log_times = [w[0] for w in written]
    assert log_times == sorted(log_times), "log times never decrease in the order written"
    assert [w[2] for w in written] == [0, 1, 3, 2, 6, 4, 5]  # sorted per chunk, equal times as written
    ms = 3_000_000
    assert log_times == [50 * ms] * 4 + [50 * ms] * 3  # later chunks hold only older messages: raised to 50
    got = {int(m.data["message"]): m.data["timestamp"] for m in read_messages(path)}
    assert {k: v["sec"] * 1_000_000_000 + v["nsec"] for k, v in got.items()} == dict(enumerate(times))
    assert [w[1] for w in written] == [times[w[2]] for w in written]  # publish time: the message's own time


def _raw_messages(path: Path) -> list:
    with open(path, "rb") as f:
        return [m for _, _, m in NonSeekingReader(f, validate_crcs=True).iter_messages()]


def test_file_naming_and_no_overwrite(settings: RecordingSettings) -> None:
    with Recorder(vehicle="van-7", settings=settings) as a, Recorder(vehicle="van-7", settings=settings) as b:
        a.write("/heading", 1, {"heading_deg": 1.0})
        b.write("/heading", 1, {"heading_deg": 2.0})
        pa, pb = a.path, b.path
    assert pa != pb and pa.parent == pb.parent == Path(settings.directory) / "van-7"
    pattern = r"^\d{4}-\d\d-\d\dT\d\d-\d\d-\d\d\.\d{3}Z(-\d+)?\.mcap$"
    assert re.match(pattern, pa.name) and re.match(pattern, pb.name)
    assert next(read_messages(pa)).data["heading_deg"] == 1.0
    assert next(read_messages(pb)).data["heading_deg"] == 2.0


def test_concurrent_writers_lose_nothing(settings: RecordingSettings) -> None:
    with Recorder(vehicle="van", settings=settings) as rec:

        def can_thread() -> None:
            for k in range(2000):
                rec.write(
                    "/can/rx",
                    1000 + 2 * k,
                    {"id": k, "is_extended_id": False, "dlc": 0, "data": "", "is_error_frame": False},
                )

        th = threading.Thread(target=can_thread)
        th.start()
        for k in range(2000):
            rec.write("/heading", 1001 + 2 * k, {"heading_deg": float(k)})
        th.join()
        path = rec.path
    got = list(read_messages(path))
    assert len(got) == 4000
    assert [m.data["id"] for m in got if m.topic == "/can/rx"] == list(range(2000))


def test_fsync_thread_policy_produces_valid_files(tmp_path: Path) -> None:
    s = RecordingSettings(directory=str(tmp_path), fsync="chunk", chunk_flush_interval_s=0.001)
    with Recorder(vehicle="van", settings=s) as rec:
        for k in range(50):
            rec.write("/heading", k * 1_000_000, {"heading_deg": float(k)})
        path = rec.path
    assert info(path).chunk_count >= 25
    assert len(list(read_messages(path))) == 50


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"chunk_flush_interval_s": 0.0}, "chunk_flush_interval_s"),
        ({"chunk_flush_interval_s": 120.0}, r"\(0, 60\]"),
        ({"max_file_size_mb": -1.0}, "max_file_size_mb"),
        ({"max_duration_s": float("nan")}, "max_duration_s"),
        ({"compression": "gzip"}, "zstd, lz4, none"),
        ({"fsync": "always"}, "chunk, close, never"),
        ({"chunk_size_kb": 1}, "chunk_size_kb"),
        ({"directory": ""}, "directory"),
    ],
)
def test_settings_are_validated(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        RecordingSettings(**kwargs)


def test_bad_use_raises_clear_errors(settings: RecordingSettings) -> None:
    with pytest.raises(ConfigError, match="vehicle name"):
        Recorder(vehicle="../etc", settings=settings)
    with Recorder(vehicle="van", settings=settings) as rec:
        with pytest.raises(RecordingError, match="unknown topic '/headng'"):
            rec.write("/headng", 0, {})
        with pytest.raises(RecordingError, match="integer count of nanoseconds"):
            rec.write("/heading", 1.5, {})  # type: ignore[arg-type]
        with pytest.raises(RecordingError, match="must be ≥ 0"):
            rec.write("/heading", -1, {})
        rec.write("/heading", 3, {"heading_deg": 1.0})  # still usable after errors
    with pytest.raises(RecordingError, match="not open"):
        rec.write("/heading", 4, {})
    assert len(list(read_messages(rec.paths))) == 1


def test_write_many_equals_write(settings: RecordingSettings, tmp_path: Path) -> None:
    from headingkit.recording.synthetic import sample_messages

    files = []
    for batched in (False, True):
        # a long flush interval so that wall-clock flushes (machine load) cannot make the chunking differ
        s = RecordingSettings(directory=str(tmp_path / str(batched)), fsync="never", chunk_flush_interval_s=60.0)
        with Recorder(vehicle="van", settings=s) as rec:
            for i in range(300):
                sample = sample_messages(i)
                if batched:
                    rec.write_many(sample[0][1], [(topic, msg) for topic, _, msg in sample])
                else:
                    for topic, t_ns, msg in sample:
                        rec.write(topic, t_ns, msg)
            files.append(rec.path)
    assert list(read_messages(files[0])) == nan_equal(list(read_messages(files[1])))
    assert info(files[0]).chunk_count == info(files[1]).chunk_count


def test_python_logging_goes_to_the_log_topic(settings: RecordingSettings) -> None:
    import logging

    from headingkit.recording import RecordingLogHandler

    logger = logging.getLogger("headingkit.test.recording")
    logger.propagate = False
    with Recorder(vehicle="van", settings=settings) as rec:
        handler = RecordingLogHandler(rec, clock_ns=lambda: 42)
        logger.addHandler(handler)
        try:
            logger.info("not recorded (below WARNING)")
            logger.warning("magnetometer disturbed for %d s", 12)
            logger.error("CAN bus silent")
        finally:
            logger.removeHandler(handler)
        path = rec.path
    got = [m.data for m in read_messages(path, "/log")]
    assert [(d["level"], d["message"], d["name"]) for d in got] == [
        (3, "magnetometer disturbed for 12 s", "headingkit.test.recording"),
        (4, "CAN bus silent", "headingkit.test.recording"),
    ]
    assert got[0]["timestamp"] == {"sec": 0, "nsec": 42} and got[0]["file"].endswith(".py") and got[0]["line"] > 0


def test_vehicle_config_metadata_round_trips(settings: RecordingSettings) -> None:
    class Config:  # stands in for headingkit.config.VehicleConfig (anything with to_dict())
        def to_dict(self) -> dict:
            return {"vehicle": {"name": "van"}, "fusion": {"declination_deg": 2.5, "gates": [1.0, 2.0]}}

    with Recorder(vehicle="van", config=Config(), settings=settings) as rec:
        rec.write("/heading", 1, {"heading_deg": 0.0})
        path = rec.path
    meta = info(path).metadata[CONFIG_METADATA]
    assert tomllib.loads(meta["config_toml"]) == Config().to_dict()
    assert meta["fusion.declination_deg"] == "2.5" and meta["vehicle"] == "van"
    with pytest.raises(ConfigError, match="vehicle config must be"):
        Recorder(vehicle="van", config=42, settings=settings)


def test_calibration_object_is_attached_in_its_own_file_format(settings: RecordingSettings) -> None:
    from headingkit.calibration import Calibration
    from headingkit.recording import read_calibrations
    from headingkit.recording.messages import calibration_parameters

    cal = Calibration.identity(48.0)
    s = RecordingSettings(directory=settings.directory, fsync="never", max_duration_s=0.5)
    with Recorder(vehicle="van", settings=s) as rec:
        rec.attach_calibration(cal, 5)
        for k in range(200):  # 2 s of data → several files, each carrying the calibration
            rec.write("/heading", k * 10_000_000, {"heading_deg": 0.0})
        paths = rec.paths
    assert len(paths) >= 2
    ((t, text),) = read_calibrations(paths)  # repeats across rotated files collapse to one
    assert t == 5
    saved = Path(settings.directory) / "restored.cal.toml"
    saved.write_text(text)
    assert Calibration.load(saved).field_strength == cal.field_strength  # a valid calibration file (contract API)
    params = calibration_parameters(cal)
    assert params["soft_iron"] == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    assert params["field_strength"] == 48.0


def test_write_many_with_an_unknown_topic_writes_nothing(settings: RecordingSettings) -> None:
    with Recorder(vehicle="van", settings=settings) as rec:
        rec.write_many(1, {"/heading": {"heading_deg": 1.0}})
        with pytest.raises(RecordingError, match="unknown topic"):
            rec.write_many(2, [("/heading", {"heading_deg": 2.0}), ("/nope", {})])
        rec.write_many(3, {})
        rec.write_many(4, {"/heading": {"heading_deg": 4.0}, "/mag/calibrated": {"mag": [1, 2, 3], "norm": 3.7}})
        path = rec.path
    with open(path, "rb") as f:
        seqs = [m.sequence for _, c, m in make_reader(f).iter_messages() if c.topic == "/heading"]
    assert seqs == [1, 2], "no sequence number lost to the failed batch"
    assert [m.t_ns for m in read_messages(path)] == [1, 4, 4]


def test_live_blocks_make_one_chunk_per_flush_interval(tmp_path: Path) -> None:
    """The live write order: each 100 ms block's CAN frames, then (once a second) the residual stamped at the
    previous second's last sample, then the block's other topics. The late residual must not split a second."""
    from headingkit.recording import open_recording

    s = RecordingSettings(directory=str(tmp_path), fsync="never")
    rate, block = 200, 20
    with Recorder(vehicle="van", settings=s) as rec:
        for k in range(0, 10 * rate, block):
            t_ns = (np.arange(k, k + block) * (1_000_000_000 // rate)).astype(np.int64)
            rec.write_block("/can/rx", t_ns, {"id": np.full(block, 0x123), "dlc": np.full(block, 8)})
            if k and k % rate == 0:
                rec.write("/calibration/residual", int(t_ns[0]) - 5_000_000, {"state": "ok"})
            rec.write_block("/imu/raw", t_ns, {"acc": np.zeros((block, 3))})
            rec.write_block("/heading", t_ns, {"heading_deg": np.zeros(block)})
        path = rec.path
    chunks = open_recording(path).chunks
    assert len(chunks) == 10  # one per second of data
    starts = sorted(c.start_ns for c in chunks)
    assert all(b - a >= 995_000_000 for a, b in itertools.pairwise(starts))


def test_a_slow_block_is_not_split_across_chunks(settings: RecordingSettings) -> None:
    """A block whose processing takes longer than the flush interval (a refit) closes its chunk at its end, not
    between its topics: no message is raised to a later log time."""
    import time

    s = RecordingSettings(directory=settings.directory, fsync="never", chunk_flush_interval_s=0.01)
    with Recorder(vehicle="van", settings=s) as rec:
        for k in range(3):
            t_ns = np.arange(k * 100, (k + 1) * 100, dtype=np.int64) * 5_000_000
            rec.write_block("/can/rx", t_ns, {"id": np.full(100, 0x123), "dlc": np.full(100, 8)})
            time.sleep(0.03)  # processing, longer than the flush interval
            rec.write("/calibration/residual", int(t_ns[50]), {"state": "ok"})
            rec.write_block("/imu/raw", t_ns, {"acc": np.zeros((100, 3))})
            rec.end_block()
        path = rec.path
    written = _raw_messages(path)
    assert len(written) == 3 * 201
    assert all(m.log_time == m.publish_time for m in written)
    assert [m.log_time for m in written] == sorted(m.log_time for m in written)

"""Reading drives (several files, a truncated last file, CAN logs) and bad input: named reason, exit ≠ 0, the
calibration file untouched."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from headingkit.canbus import write_log
from headingkit.config import load_config
from headingkit.errors import InputError, SourceError
from headingkit.offline import load_drive, replay
from headingkit.recording import read_messages
from headingkit.sources import mcap_frames

RATE_HZ = 200.0


def test_several_files_read_as_one_drive(good_drive, truth) -> None:
    config = load_config(good_drive.config)
    drive = load_drive(good_drive.logs, config)
    assert len(good_drive.logs) >= 3
    assert len(drive) == len(truth.t)  # every sample once, across the rotated files
    dt = np.diff(drive.t)
    assert dt.min() > 0 and dt.max() <= 1.5 / RATE_HZ  # no gap or overlap at the file boundaries
    # same samples in reverse file order
    again = load_drive(list(reversed(good_drive.logs)), config)
    np.testing.assert_array_equal(again.mag, drive.mag)
    assert drive.truth is not None and drive.attitude is not None


def test_truncated_last_file(tmp_path, good_drive) -> None:
    config = load_config(good_drive.config)
    files = []
    for p in good_drive.logs:
        files.append(shutil.copy(p, tmp_path / p.name))
    last = tmp_path / good_drive.logs[-1].name
    data = last.read_bytes()
    last.write_bytes(data[: int(len(data) * 0.6)])  # a crash: no summary, a chunk cut in half
    full = load_drive(good_drive.logs, config)
    cut = load_drive(files, config)
    n = len(cut)
    # The complete files plus the complete chunks of the truncated one: a prefix of the drive, in order.
    n_complete = sum(1 for _ in read_messages(good_drive.logs[:-1], topics="/imu/raw"))
    assert n_complete < n < len(full)
    np.testing.assert_array_equal(cut.mag, full.mag[:n])
    assert np.diff(cut.t).max() <= 1.5 / RATE_HZ
    assert any("unfinished recording salvaged" in note for note in cut.notes)  # said, not hidden
    # replay reads the complete file + the truncated one as one drive too
    res = replay(files[-2:], config, load_vehicle_cal(good_drive), tmp_path / "out.mcap")
    n_before = sum(1 for _ in read_messages(good_drive.logs[:-2], topics="/imu/raw"))
    assert res.samples == n - n_before
    assert any(last.name in note for note in res.notes)


def load_vehicle_cal(vehicle):  # type: ignore[no-untyped-def]
    from headingkit.calibration import Calibration

    return Calibration.load(vehicle.calibration)


def test_can_log_decoded_through_profile(tmp_path, good_drive) -> None:
    """A CAN log (candump .log here) reads into the same samples as the MCAP /imu/raw."""
    config = load_config(good_drive.config)
    frames = [m for p in good_drive.logs[:1] for m in mcap_frames(p)]
    log = tmp_path / "drive.log"
    write_log(log, frames)
    can_drive = load_drive([log], config)
    mcap_drive = load_drive(good_drive.logs[:1], config)
    assert can_drive.kind == "can" and can_drive.attitude is None
    common, i_can, i_mcap = np.intersect1d(np.round(can_drive.t, 6), np.round(mcap_drive.t, 6), return_indices=True)
    assert common.size > 0.95 * len(mcap_drive)
    # same samples at the same times: the MCAP /imu/raw was decoded from the very same frames (1e-9: float repr)
    np.testing.assert_allclose(can_drive.mag[i_can], mcap_drive.mag[i_mcap], atol=1e-9)


# ------------------------------------------------------------------------------------------------ bad input
def _no_mag_log(tmp_path, good_drive):  # type: ignore[no-untyped-def]
    mag_id = 258  # IMU_Mag in configs/dbc/headingkit_imu.dbc
    frames = [m for m in mcap_frames(good_drive.logs[0]) if m.arbitration_id != mag_id]
    path = tmp_path / "nomag.asc"
    write_log(path, frames)
    return path


@pytest.mark.parametrize(
    ("case", "reason", "code"),
    [
        ("no_mag", "no magnetometer data", 2),
        ("coverage", "insufficient_coverage", 3),
        ("vehicle", "vehicle config not found", 2),
        ("unreadable", "cannot read", 4),
        ("unknown_format", "unknown log format", 4),
    ],
)
def test_bad_input_named_reason_calibration_untouched(tmp_path, vehicle_copy, case, reason, code, cli) -> None:
    before = vehicle_copy.calibration.read_bytes()
    logs = [str(p) for p in vehicle_copy.logs]
    vehicle = str(vehicle_copy.config)
    extra: list[str] = []
    if case == "no_mag":
        logs = [str(_no_mag_log(tmp_path, vehicle_copy))]
    elif case == "coverage":
        extra = ["--to", "15"]  # 15 s: a quarter circle
    elif case == "vehicle":
        vehicle = str(tmp_path / "no-such-vehicle.toml")
    elif case == "unreadable":
        bad = tmp_path / "garbage.mcap"
        bad.write_bytes(b"this is not an MCAP file" * 100)
        logs = [str(bad)]
    else:
        bad = tmp_path / "drive.txt"
        bad.write_text("hello")
        logs = [str(bad)]
    res = cli("recalibrate", *logs, "--vehicle", vehicle, "--write", *extra)
    assert res.returncode == code, (res.stdout, res.stderr)
    assert reason in res.stderr
    assert "Traceback" not in res.stderr
    assert vehicle_copy.calibration.read_bytes() == before
    assert not list(vehicle_copy.calibration.parent.glob("vehicle.cal.*.toml"))  # no backup: nothing replaced


def test_replay_never_overwrites_without_force(tmp_path, good_drive, cli) -> None:
    out = tmp_path / "exists.mcap"
    out.write_bytes(b"precious")
    res = cli("replay", *map(str, good_drive.logs), "--vehicle", str(good_drive.config), "--out", str(out))
    assert res.returncode == 6 and "refusing to overwrite" in res.stderr  # the one "already exists" code
    assert out.read_bytes() == b"precious"
    inp = good_drive.logs[0]
    size = inp.stat().st_size
    res = cli("replay", str(inp), "--vehicle", str(good_drive.config), "--out", str(inp))
    assert res.returncode == 2 and inp.stat().st_size == size


def test_load_drive_errors(tmp_path, good_drive) -> None:
    config = load_config(good_drive.config)
    with pytest.raises(SourceError, match="not found"):
        load_drive([tmp_path / "missing.mcap"], config)
    (tmp_path / "x.asc").touch()
    with pytest.raises(InputError, match="not a mix"):
        load_drive([good_drive.logs[0], tmp_path / "x.asc"], config)


def test_replay_of_a_can_log(tmp_path, good_drive) -> None:
    """A CAN log replays through the vehicle's profile into a new recording with every derived topic."""
    config = load_config(good_drive.config)
    log = tmp_path / "drive.log"
    frames = list(mcap_frames(good_drive.logs[0]))
    n_frames = write_log(log, frames)
    res = replay([log], config, load_vehicle_cal(good_drive), tmp_path / "out.mcap")
    assert res.copied == n_frames
    # the samples the live run decoded from the same frames (the files of a drive split topics at different times)
    lo, hi = round(frames[0].timestamp * 1e9), round(frames[-1].timestamp * 1e9)
    n_raw = sum(1 for m in read_messages(good_drive.logs, topics="/imu/raw") if lo <= m.t_ns <= hi)
    assert abs(res.samples - n_raw) <= 2  # give or take the assembler's edges
    topics = {m.topic for m in read_messages(tmp_path / "out.mcap", topics=["/heading", "/ekf/state", "/can/rx"])}
    assert topics == {"/heading", "/ekf/state", "/can/rx"}


def test_selection_on_a_recording(tmp_path, vehicle_copy, cli) -> None:
    from offline_helpers import parse_json

    res = cli("recalibrate", *map(str, vehicle_copy.logs), "--vehicle", str(vehicle_copy.config),
              "--from", "10", "--to", "-10", "--where", "moving and gyro_norm_dps < 30 and abs(roll_deg) < 5",
              "--json")  # fmt: skip
    assert res.returncode == 0, res.stderr
    out = parse_json(res.stdout)
    assert "where moving and gyro_norm_dps < 30" in out["selection"]
    assert out["duration_s"] <= 130.0 + 1e-6  # 150 s drive minus 10 s at each end


def test_recalibrate_from_a_can_log(tmp_path, vehicle_copy, truth, cli) -> None:
    """A CAN log has no attitude: the EKF's attitude is computed offline (wheel speed included) for the ground
    model's gravity reference."""
    from offline_helpers import parse_json

    log = tmp_path / "drive.log"
    write_log(log, (m for p in vehicle_copy.logs for m in mcap_frames(p)))
    res = cli("recalibrate", str(log), "--vehicle", str(vehicle_copy.config), "--json")
    assert res.returncode == 0, res.stderr
    out = parse_json(res.stdout)
    assert out["model"] == "ground" and out["gravity_source"] == "attitude ekf (computed offline)"
    h = truth.field.field_strength_ut
    # z hard iron within 3 % of H (measured 2.1 %: the EKF's tilt in the turns limits the gravity reference; the
    # issue's 2 % holds with the reference attitude, test_recalibrate_replay).
    assert abs(out["calibration"]["hard_iron"][2] - truth.errors.hard_iron[2]) <= 0.03 * h

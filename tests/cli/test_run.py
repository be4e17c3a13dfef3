"""``headingkit run``: the simulated vehicle end to end over the virtual bus, replays, bad invocations."""

from __future__ import annotations

import random
import socket
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from headingkit.canbus import write_log
from headingkit.canbus.logfiles import read_log
from headingkit.recording import info, read_messages

ROOT = Path(__file__).resolve().parents[2]
SIM_VEHICLE = ROOT / "configs" / "simulated.toml"

ALL_LIVE_TOPICS = {
    "/can/rx",
    "/imu/raw",
    "/mag/calibrated",
    "/heading",
    "/ekf/state",
    "/calibration/residual",
    "/tf",
    "/truth/pose",
    "/truth/sensor",
}


def _only_mcap(directory: Path) -> Path:
    files = sorted(directory.rglob("*.mcap"))
    assert len(files) == 1, files
    return files[0]


def _headings(path: Path) -> dict[int, dict[str, Any]]:
    return {m.t_ns: m.data for m in read_messages([path], topics=["/heading"])}


@pytest.fixture(scope="module")
def live_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One 120 s simulated drive through the whole CAN path, recorded to MCAP and to a candump log."""
    from headingkit.cli import main

    out = tmp_path_factory.mktemp("live")
    can_log = out / "drive.log"
    with pytest.raises(SystemExit) as exit_info:
        main(
            [
                "run", "--simulate", "--duration", "120", "--seed", "3", "--quiet",
                "--log-dir", str(out / "logs"), "--can-log", str(can_log),
            ]
        )  # fmt: skip
    assert exit_info.value.code in (0, None)
    return {"mcap": _only_mcap(out / "logs"), "can_log": can_log, "dir": out}


def test_simulated_drive_records_every_topic_and_tracks_truth(live_run: dict[str, Path]) -> None:
    summary = info(live_run["mcap"])
    assert summary.vehicle == "simulated"
    assert ALL_LIVE_TOPICS <= {t.topic for t in summary.topics}
    assert summary.duration_s == pytest.approx(120.0, abs=0.01)
    assert summary.calibrations, "the active calibration is attached"

    heading = _headings(live_run["mcap"])
    truth = {m.t_ns: m.data for m in read_messages([live_run["mcap"]], topics=["/truth/pose"])}
    common = sorted(set(heading) & set(truth))
    assert len(common) == 120 * 200 + 1
    err = np.array([heading[k]["true_heading_deg"] - truth[k]["true_heading_deg"] for k in common])
    err = (err + 180.0) % 360.0 - 180.0
    # Issue 5: heading RMSE vs truth ≤ 1° with the shipped calibration (first 10 s = filter convergence).
    rmse = float(np.sqrt(np.mean(err[10 * 200 :] ** 2)))
    assert rmse <= 1.0, f"heading RMSE {rmse:.3f}° vs truth"


def test_replay_of_the_candump_log_gives_the_live_headings(live_run: dict[str, Path], cli: Any, tmp_path: Path) -> None:
    proc = cli(
        "run", "--replay", str(live_run["can_log"]), "--vehicle", str(SIM_VEHICLE), "--quiet",
        "--log-dir", str(tmp_path),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    live, replayed = _headings(live_run["mcap"]), _headings(_only_mcap(tmp_path))
    assert live.keys() == replayed.keys()
    # candump keeps absolute µs timestamps and the simulation's times are whole µs: the replay is exact.
    worst = max(abs(live[k]["heading_deg"] - replayed[k]["heading_deg"]) for k in live)
    assert worst == 0.0


def test_replay_of_the_mcap_recording_matches_to_timestamp_rounding(live_run: dict[str, Path], cli: Any) -> None:
    proc = cli("run", "--replay", str(live_run["mcap"]), "--vehicle", str(SIM_VEHICLE), "--no-record", "--json")
    assert proc.returncode == 0, proc.stderr
    live_last = _headings(live_run["mcap"])
    last = live_last[max(live_last)]["heading_deg"]
    import json

    replayed = json.loads(proc.stdout)["last"]["heading_deg"]
    # MCAP stores integer ns; at UNIX times of ~1.8e9 s a float64 round trip moves a timestamp by up to ~1e-7 s,
    # which changes the integration step negligibly (measured ≈ 2e-6° after 120 s).
    assert abs(replayed - last) < 1e-3


def test_random_frames_mixed_into_the_stream_are_counted_and_headings_continue(
    live_run: dict[str, Path], cli: Any, tmp_path: Path
) -> None:
    rng = random.Random(5)
    clean = list(read_log(live_run["can_log"]))[: 30 * 200 * 3]  # first 30 s
    mixed: list[can.Message] = []
    for msg in clean:
        mixed.append(msg)
        for _ in range(5):  # ≈ 10⁵ random frames in 30 s of data
            ext = rng.random() < 0.5
            dlc = rng.randint(0, 8)
            mixed.append(
                can.Message(
                    timestamp=msg.timestamp,
                    arbitration_id=rng.getrandbits(29 if ext else 11),
                    is_extended_id=ext,
                    dlc=dlc,
                    data=bytes(rng.getrandbits(8) for _ in range(dlc)),
                )
            )
    assert len(mixed) - len(clean) >= 90_000
    fuzz_log = tmp_path / "fuzz.log"
    write_log(fuzz_log, mixed)
    clean_log = tmp_path / "clean.log"
    write_log(clean_log, clean)
    runs = {}
    for name, path in (("clean", clean_log), ("fuzz", fuzz_log)):
        proc = cli("run", "--replay", str(path), "--vehicle", str(SIM_VEHICLE), "--no-record", "--json")
        assert proc.returncode == 0, proc.stderr
        import json

        runs[name] = json.loads(proc.stdout)
    assert runs["fuzz"]["samples"] >= runs["clean"]["samples"] - 5  # a random frame may hit a real id
    rejects = runs["fuzz"]["rejects"]
    assert rejects["unknown_id"] > 50_000
    assert sum(rejects.values()) >= 0.9 * (len(mixed) - len(clean))
    assert abs(runs["fuzz"]["last"]["heading_deg"] - runs["clean"]["last"]["heading_deg"]) < 1.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ((), "exactly one of"),
        (("--simulate", "--replay", "x.log"), "exactly one of"),
        (("--replay", "drive.log"), "needs --vehicle"),
        (("--replay", "missing.log", "--vehicle", str(SIM_VEHICLE)), "not found"),
        (("--simulate", "--scenario", "moon-landing", "--no-record"), "unknown scenario"),
        (("--simulate", "--vehicle", "configs/no-such-van.toml"), "not found"),
        (("--simulate", "--can-log", "x.txt", "--no-record"), "CAN log format"),
    ],
)
def test_bad_invocations_are_named_errors(args: tuple[str, ...], message: str, cli: Any, tmp_path: Path) -> None:
    proc = cli("run", *args, cwd=ROOT)
    assert proc.returncode != 0
    assert message in " ".join(proc.stderr.split())
    assert "Traceback" not in proc.stderr


def test_unavailable_socketcan_names_the_fix(cli: Any) -> None:
    """Live CAN on a machine without can0 (CI): a clear message with the `ip link` fix, exit ≠ 0."""
    if not hasattr(socket, "PF_CAN"):
        pytest.skip("this Python has no PF_CAN (not Linux): the socketcan path cannot be exercised")
    if Path("/sys/class/net/can0").exists():
        pytest.skip("a real can0 exists here; this test checks the message when it does not")
    proc = cli("run", "--can", "can0", "--vehicle", str(ROOT / "configs" / "example-van.toml"), "--no-record")
    assert proc.returncode != 0
    text = " ".join(proc.stderr.split())
    assert "ip link set can0 up" in text
    assert "Traceback" not in proc.stderr


def test_hard_iron_change_recalibrates_persists_and_the_next_run_loads_it(cli: Any, tmp_path: Path) -> None:
    """Issue 6 through the real command: a toolbox-like hard-iron step is detected, a new calibration accepted,
    written to the vehicle's file (old one kept), recorded on /calibration/events, and used by the next run."""
    import shutil
    import tomllib

    from headingkit.calibration import Calibration
    from headingkit.recording import read_calibrations

    for name in ("simulated.toml", "simulated.cal.toml"):
        shutil.copy(ROOT / "configs" / name, tmp_path / name)
    vehicle = tmp_path / "simulated.toml"
    before = Calibration.load(tmp_path / "simulated.cal.toml")
    proc = cli(
        "run", "--simulate", "--scenario", "hard-iron-change", "--duration", "330", "--vehicle", str(vehicle),
        "--persist", "--log-dir", str(tmp_path / "first"), "--quiet", "--json",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    events = [
        m.data for m in read_messages(sorted((tmp_path / "first").rglob("*.mcap")), topics=["/calibration/events"])
    ]
    kinds = [e["kind"] for e in events]
    assert kinds[0] == "triggered"
    assert "accepted" in kinds
    after = Calibration.load(tmp_path / "simulated.cal.toml")
    # The step is 20 % of H ≈ 10 µT: the persisted hard iron moved by about that much.
    moved = float(np.linalg.norm(after.hard_iron - before.hard_iron))
    assert 0.1 * before.field_strength < moved < 0.3 * before.field_strength
    backups = sorted(tmp_path.glob("simulated.cal.*Z.toml"))
    assert len(backups) == 1
    assert np.allclose(Calibration.load(backups[0]).hard_iron, before.hard_iron)

    proc = cli(
        "run", "--simulate", "--duration", "5", "--vehicle", str(vehicle), "--log-dir", str(tmp_path / "second"),
        "--quiet",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    attached = read_calibrations(sorted((tmp_path / "second").rglob("*.mcap")))
    first_toml = tomllib.loads(attached[0][1])
    assert np.allclose(first_toml["calibration"]["hard_iron"], after.hard_iron)


def test_sigterm_stops_a_live_run_cleanly(tmp_path: Path) -> None:
    """A service manager's SIGTERM: the summary is printed, the recording is finished, exit code 143."""
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "headingkit.cli", "run", "--simulate", "--realtime", "--duration", "60", "--quiet",
         "--log-dir", str(tmp_path)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 30.0
    while not list(tmp_path.rglob("*.mcap")) and time.monotonic() < deadline:  # wait until it records
        time.sleep(0.2)
    time.sleep(1.5)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 143, err
    assert "terminated (SIGTERM)" in " ".join(out.split())
    assert "Traceback" not in err
    summary = info(_only_mcap(tmp_path))
    assert summary.finished
    assert summary.duration_s > 1.0


def test_simulate_works_from_any_directory(cli, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """`headingkit run --simulate` outside the source tree finds the shipped simulated vehicle; logs go to ./logs."""
    result = cli("run", "--simulate", "--duration", "2", "--quiet", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert len(list((tmp_path / "logs" / "simulated").glob("*.mcap"))) == 1


def test_the_shipped_configs_and_dbc_are_package_data() -> None:
    """`headingkit/configs` (a link to configs/) holds what the defaults point at, so a wheel carries them too."""
    from importlib import resources

    from headingkit.canbus.settings import DEFAULT_DBC_PATH

    package = resources.files("headingkit")
    for name in ("configs/simulated.toml", "configs/simulated.cal.toml", "configs/dbc/headingkit_imu.dbc"):
        assert package.joinpath(name).is_file(), name
    assert DEFAULT_DBC_PATH.is_file() and "headingkit" in DEFAULT_DBC_PATH.parent.parent.parent.name

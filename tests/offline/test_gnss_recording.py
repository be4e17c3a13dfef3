"""GNSS through the whole path: simulated receiver → CAN → pipeline → /gnss, /location, /truth/gnss → replay."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from headingkit.calibration import Calibration
from headingkit.config import load_config
from headingkit.offline import load_drive, replay
from headingkit.recording import read_messages, read_tables
from headingkit.recording.conformance import check

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def gnss_log(tmp_path_factory, cli_module) -> tuple[Path, list[Path]]:  # type: ignore[no-untyped-def]
    base = tmp_path_factory.mktemp("gnss")
    (base / "vehicle").mkdir()
    text = (REPO / "configs" / "simulated.toml").read_text(encoding="utf-8")
    config = base / "vehicle" / "vehicle.toml"
    config.write_text(text.replace('file = "simulated.cal.toml"', 'file = "vehicle.cal.toml"'), encoding="utf-8")
    Calibration.load(REPO / "configs" / "simulated.cal.toml").save(base / "vehicle" / "vehicle.cal.toml")
    done = cli_module(
        "run", "--simulate", "--scenario", "drive", "--gnss", "5", "--duration", "30", "--vehicle", str(config),
        "--log-dir", str(base / "logs"), "--quiet",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return config, sorted((base / "logs").rglob("*.mcap"))


def test_run_records_gnss_location_and_truth(gnss_log) -> None:  # type: ignore[no-untyped-def]
    _, files = gnss_log
    t = read_tables(files, ["/gnss", "/truth/gnss", "/imu/raw"])
    g, truth = t["/gnss"], t["/truth/gnss"]
    assert len(g) == len(truth) == 151  # 30 s at 5 Hz, fix 0 included
    assert np.unique(g.t_ns).size == 151
    # compare each fix with the truth at the same time (matched by time: the comparison is about the receiver)
    idx = np.searchsorted(truth.t_ns, g.t_ns)
    same = (idx < len(truth)) & (truth.t_ns[np.minimum(idx, len(truth) - 1)] == g.t_ns)
    assert same.mean() > 0.9
    g_course, g_valid = g["course_deg"][same], g["valid"].astype(bool)[same]
    err = (g_course - truth["course_deg"][idx[same]] + 180.0) % 360.0 - 180.0
    valid = g_valid
    assert 0.1 < valid.mean() < 0.95
    assert np.abs(err[valid]).max() < 3.0  # usable courses are within a few σ of the truth
    ok = g["valid"].astype(bool)
    assert np.isfinite(g["course_sigma_deg"][ok]).all() and np.isinf(g["course_sigma_deg"][~ok]).all()
    fixes = [m for m in read_messages(files, ["/location"])]
    assert len(fixes) == len(g)
    assert fixes[0].data["latitude"] == pytest.approx(52.52, abs=1e-3)  # Berlin, the simulated van's [location]
    for path in files:  # the GNSS topics keep the file in log-time order
        report = check(path)
        assert not report.errors and not report.warnings, (report.errors, report.warnings)


def test_offline_drive_has_the_fixes(gnss_log) -> None:  # type: ignore[no-untyped-def]
    config, files = gnss_log
    drive = load_drive(files, load_config(config))
    assert drive.gnss is not None and len(drive.gnss) == 151
    part = drive.select(drive.t - drive.t[0] >= 15.0)
    assert part.gnss is not None and len(part.gnss) == 76


def test_replay_rejudges_gnss_and_copies_its_truth(gnss_log, tmp_path) -> None:  # type: ignore[no-untyped-def]
    config, files = gnss_log
    cfg = load_config(config)
    out = tmp_path / "replayed.mcap"
    replay(files, cfg, Calibration.load(cfg.calibration_path), out, parallel=False)
    before = read_tables(files, ["/gnss", "/truth/gnss"])
    after = read_tables([out], ["/gnss", "/truth/gnss"])
    for topic in ("/gnss", "/truth/gnss"):
        np.testing.assert_array_equal(after[topic].t_ns, before[topic].t_ns)
    np.testing.assert_array_equal(after["/gnss"]["valid"], before["/gnss"]["valid"])
    np.testing.assert_allclose(after["/gnss"]["course_deg"], before["/gnss"]["course_deg"])
    assert len(list(read_messages([out], ["/location"]))) == len(before["/gnss"])

"""A careless user's afternoon (issue 14): each numbered finding, as the user met it, now ends in a clear message,
the right exit code, no traceback, and no file written or changed."""

from __future__ import annotations

import csv
import json
import os
import re
import stat
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w

from headingkit.calibration import Calibration

ROOT = Path(__file__).resolve().parents[2]
SIM_VEHICLE = ROOT / "configs" / "simulated.toml"
SHIPPED_CAL = ROOT / "configs" / "simulated.cal.toml"


def _plain(text: str) -> str:
    return " ".join(text.split())


def _no_traceback(res: Any) -> None:
    assert "Traceback" not in res.stderr and "Traceback" not in res.stdout


def _files(directory: Path) -> list[str]:
    return sorted(str(p.relative_to(directory)) for p in directory.rglob("*") if p.is_file())


def _vehicle(directory: Path, calibration: Calibration) -> Path:
    """configs/simulated.toml in ``directory`` with its own calibration file (DBC: the shipped default)."""
    directory.mkdir(parents=True, exist_ok=True)
    text = SIM_VEHICLE.read_text(encoding="utf-8").replace('file = "simulated.cal.toml"', 'file = "vehicle.cal.toml"')
    text = text.replace('directory = "logs"', f'directory = "{directory / "logs"}"')
    (directory / "vehicle.toml").write_text(text, encoding="utf-8")
    calibration.save(directory / "vehicle.cal.toml")
    return directory / "vehicle.toml"


@pytest.fixture
def samples_csv(tmp_path: Path, cli: Any) -> Path:
    """A simulated tumble of the simulated van's magnetometer as a sensor CSV (µT)."""
    path = tmp_path / "tumble.csv"
    res = cli("simulate", "--scenario", "tumble", "--duration", "40", "--out", str(path))
    assert res.returncode == 0, res.stderr
    return path


# ------------------------------------------------------------------------------------------------ item 1
@pytest.mark.parametrize("where", ["missing/x.toml", "adir"])
def test_1_calibrate_out_into_a_missing_or_directory_path_is_a_named_error(
    where: str, tmp_path: Path, cli: Any, samples_csv: Path
) -> None:
    (tmp_path / "adir").mkdir()
    before = _files(tmp_path)
    res = cli("calibrate", str(samples_csv), "--out", str(tmp_path / where))
    assert res.returncode == 2, res.stderr
    _no_traceback(res)
    assert ("does not exist" if "missing" in where else "is a directory") in _plain(res.stderr)
    assert _files(tmp_path) == before


def test_1_calibrate_plot_into_a_missing_directory_writes_not_even_the_toml(
    tmp_path: Path, cli: Any, samples_csv: Path
) -> None:
    before = _files(tmp_path)
    res = cli("calibrate", str(samples_csv), "--out", str(tmp_path / "cal.toml"), "--plot", str(tmp_path / "no/r.png"))
    assert res.returncode == 2 and "directory" in res.stderr and "does not exist" in res.stderr
    _no_traceback(res)
    assert _files(tmp_path) == before  # the TOML is not written either (checked before the fit)


@pytest.mark.parametrize("option", ["--out", "--report"])
def test_1_recalibrate_out_and_report_into_a_missing_directory(tmp_path: Path, cli: Any, option: str) -> None:
    log = tmp_path / "drive.log"
    assert cli("simulate", "--out", str(log), "--duration", "2").returncode == 0
    before = _files(tmp_path)
    name = "x.toml" if option == "--out" else "x.png"
    res = cli("recalibrate", str(log), "--vehicle", str(SIM_VEHICLE), option, str(tmp_path / "missing" / name))
    assert res.returncode == 2 and "does not exist" in _plain(res.stderr), res.stderr
    _no_traceback(res)
    assert _files(tmp_path) == before


# ------------------------------------------------------------------------------------------------ item 2
def test_2_a_gauss_calibration_is_converted_at_the_pipeline_edge(tmp_path: Path, cli: Any) -> None:
    """The shipped calibration expressed in gauss (H = 0.518 G) gives the same heading as in µT."""
    shipped = Calibration.load(SHIPPED_CAL)
    gauss = shipped.in_units("G")
    assert gauss.units == "G" and abs(gauss.field_strength - shipped.field_strength / 100.0) < 1e-12
    runs = {}
    for name, cal in (("uT", shipped), ("G", gauss)):
        vehicle = _vehicle(tmp_path / name, cal)
        check = cli("config", "check", str(vehicle))
        assert check.returncode == 0 and "ok" in check.stdout, check.stderr
        res = cli("run", "--simulate", "--vehicle", str(vehicle), "--duration", "30", "--no-record", "--json")
        assert res.returncode == 0, res.stderr
        runs[name] = json.loads(res.stdout)
    assert "file in G" in _plain(check.stdout)
    # converted exactly: the same numbers to rounding (before: 30° off on the same drive)
    assert abs(runs["G"]["last"]["true_heading_deg"] - runs["uT"]["last"]["true_heading_deg"]) < 1e-3
    assert runs["G"]["health"]["mag_rejected_share"] < 0.2


def test_2_a_calibration_in_the_wrong_units_is_refused_by_config_check_and_run(tmp_path: Path, cli: Any) -> None:
    """Gauss numbers labelled µT: H = 0.52 'µT' against WMM's 50.1 µT — refused, with the unit it looks like."""
    wrong = Calibration.load(SHIPPED_CAL).in_units("G").with_units("uT")
    vehicle = _vehicle(tmp_path / "v", wrong)
    check = cli("config", "check", str(vehicle))
    assert check.returncode == 2 and "ok" not in check.stdout
    _no_traceback(check)
    text = _plain(check.stderr)
    # WMM's figure for today (the field changes by ~0.01 µT a week: the date is the run's)
    wmm = re.search(r"WMM field (\d+\.\d\d) µT", text)
    assert wmm is not None and abs(float(wmm.group(1)) - 50.1) < 0.2, text
    assert "look like G" in text and "--units G" in text
    run = cli("run", "--simulate", "--vehicle", str(vehicle), "--duration", "5")
    assert run.returncode == 2 and _plain(run.stderr) == text  # the same check, the same words
    assert not (tmp_path / "v" / "logs").exists()  # refused before anything was recorded


# ------------------------------------------------------------------------------------------------ item 3
def test_3_simulate_makes_the_vehicle_of_run_simulate(tmp_path: Path, cli: Any) -> None:
    log, truth = tmp_path / "drive.log", tmp_path / "truth.csv"
    res = cli("simulate", "--out", str(log), "--truth", str(truth), "--duration", "60")
    assert res.returncode == 0, res.stderr
    res = cli("run", "--replay", str(log), "--vehicle", str(SIM_VEHICLE), "--no-record", "--json")
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["health"]["mag_rejected_share"] < 0.2  # before: rejected for the whole drive
    assert summary["health"]["diagnosis"] is None
    with truth.open(encoding="utf-8") as fh:
        last = list(csv.DictReader(fh))[-1]
    diff = (summary["last"]["true_heading_deg"] - float(last["true_heading_deg"]) + 180.0) % 360.0 - 180.0
    assert abs(diff) < 2.0


def test_3_a_run_whose_field_is_always_rejected_says_so(tmp_path: Path, cli: Any) -> None:
    """Another vehicle's drive (sensor errors of seed 4) replayed with the simulated van's calibration."""
    log = tmp_path / "other.log"
    assert cli("simulate", "--out", str(log), "--duration", "60", "--errors-seed", "4").returncode == 0
    res = cli("run", "--replay", str(log), "--vehicle", str(SIM_VEHICLE), "--no-record")
    assert res.returncode == 0, res.stderr
    text = _plain(res.stdout + res.stderr)
    assert "health: field rejected" in text
    assert "magnetometer rejected" in text and "the calibration does not fit this sensor" in text


# ------------------------------------------------------------------------------------------------ item 4
@pytest.mark.parametrize("problem", ["nan", "missing"])
def test_4_config_check_fails_on_what_run_refuses(problem: str, tmp_path: Path, cli: Any) -> None:
    vehicle = _vehicle(tmp_path / "v", Calibration.load(SHIPPED_CAL))
    cal_file = tmp_path / "v" / "vehicle.cal.toml"
    if problem == "nan":
        doc = tomllib.loads(cal_file.read_text(encoding="utf-8"))
        doc["calibration"]["hard_iron"] = [float("nan"), -7.49, 25.0]
        cal_file.write_text(tomli_w.dumps(doc), encoding="utf-8")
    else:
        cal_file.unlink()
    check = cli("config", "check", str(vehicle))
    run = cli("run", "--simulate", "--vehicle", str(vehicle), "--duration", "5", "--no-record")
    for res in (check, run):
        assert res.returncode == 2
        _no_traceback(res)
    assert "ok" not in check.stdout
    assert _plain(check.stderr) == _plain(run.stderr)  # the same validation code, not a copy
    if problem == "nan":
        assert "non-finite values: [nan, -7.49, 25]" in _plain(check.stderr) and "array(" not in check.stderr
    else:
        assert "does not exist" in check.stderr


# ------------------------------------------------------------------------------------------------ item 5
def test_5_a_gauss_csv_read_as_microtesla_suggests_the_unit(tmp_path: Path, cli: Any, samples_csv: Path) -> None:
    gauss = tmp_path / "gauss.csv"
    with samples_csv.open(encoding="utf-8") as fin, gauss.open("w", newline="", encoding="utf-8") as fout:
        rows = list(csv.DictReader(fin))
        writer = csv.DictWriter(fout, fieldnames=["mx", "my", "mz"])
        writer.writeheader()
        writer.writerows({k: float(r[k]) / 100.0 for k in ("mx", "my", "mz")} for r in rows)
    res = cli("calibrate", str(gauss), "--out", str(tmp_path / "cal.toml"))
    assert res.returncode == 3 and not (tmp_path / "cal.toml").exists()
    _no_traceback(res)
    text = _plain(res.stderr)
    assert "read as uT" in text and "--units G" in text
    ok = cli("calibrate", str(gauss), "--units", "G", "--out", str(tmp_path / "cal.toml"))
    assert ok.returncode == 0, ok.stderr
    assert Calibration.load(tmp_path / "cal.toml").units == "G"


# ------------------------------------------------------------------------------------------------ item 6
def test_6_simulate_checks_every_output_before_writing_any(tmp_path: Path, cli: Any) -> None:
    res = cli("simulate", "--out", str(tmp_path / "a.log"), "--truth", str(tmp_path / "missing" / "t.csv"))
    assert res.returncode == 2 and "does not exist" in _plain(res.stderr)
    _no_traceback(res)
    assert _files(tmp_path) == []


def test_6_a_replay_of_an_empty_log_records_nothing(tmp_path: Path, cli: Any) -> None:
    empty = tmp_path / "empty.log"
    empty.write_text("", encoding="utf-8")
    logs = tmp_path / "logs"
    res = cli("run", "--replay", str(empty), "--vehicle", str(SIM_VEHICLE), "--log-dir", str(logs))
    assert res.returncode == 4 and "no IMU samples" in _plain(res.stderr)
    _no_traceback(res)
    assert "recorded" not in res.stdout + res.stderr
    assert list(logs.rglob("*.mcap")) == []


# ------------------------------------------------------------------------------------------------ item 7
def test_7_an_existing_output_is_refused_with_exit_6_until_force(tmp_path: Path, cli: Any, samples_csv: Path) -> None:
    out = tmp_path / "cal.toml"
    out.write_text("mine", encoding="utf-8")
    res = cli("calibrate", str(samples_csv), "--out", str(out))
    assert res.returncode == 6 and "already exists" in res.stderr and "--force" in res.stderr
    assert out.read_text(encoding="utf-8") == "mine"
    res = cli("calibrate", str(samples_csv), "--out", str(out), "--force")
    assert res.returncode == 0, res.stderr
    assert Calibration.load(out).model in ("full", "diag", "offset")


# ------------------------------------------------------------------------------------------------ item 8
def test_8_replacing_a_file_keeps_its_permissions_new_files_get_the_umask(
    tmp_path: Path, cli: Any, samples_csv: Path
) -> None:
    kept = tmp_path / "kept.toml"
    kept.write_text("old", encoding="utf-8")
    os.chmod(kept, 0o640)
    assert cli("calibrate", str(samples_csv), "--out", str(kept), "--force").returncode == 0
    assert stat.S_IMODE(kept.stat().st_mode) == 0o640
    old = os.umask(0o022)
    try:
        assert cli("calibrate", str(samples_csv), "--out", str(tmp_path / "new.toml")).returncode == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new.toml").stat().st_mode) == 0o644  # not mkstemp's 0600
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary file left


def test_units_conversion_is_exact_both_ways() -> None:
    cal = Calibration.load(SHIPPED_CAL)
    back = cal.in_units("nT").in_units("uT")
    assert np.allclose(back.hard_iron, cal.hard_iron) and np.isclose(back.field_strength, cal.field_strength)
    raw = np.array([[10.0, -20.0, 40.0]])
    assert np.allclose(cal.in_units("G").apply(raw / 100.0) * 100.0, cal.apply(raw))


# ------------------------------------------------------------------------------------------------ item 9
def test_9_piped_output_is_not_wrapped(cli: Any) -> None:
    res = cli("calibrate", "--demo")
    assert res.returncode == 0, res.stderr
    long_lines = [ln for ln in res.stdout.splitlines() if len(ln) > 80]
    assert long_lines, "the demo summary has lines longer than 80 columns"
    assert any(ln.startswith("demo: ") and "noise 0.15 µT" in ln for ln in long_lines)  # one line, not wrapped
    assert "│" not in res.stdout and "┃" not in res.stdout  # no table borders when piped

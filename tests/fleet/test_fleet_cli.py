"""`headingkit fleet` as a user meets it: the output-directory policy, --write, --since, --json, and clear errors."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import pytest
from fleet_helpers import Fleet, read_summary

from headingkit.calibration import Calibration


def _files(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


def test_out_dir_is_created_reused_and_only_our_files_replaced(fleet: Fleet, tmp_path: Path, fleet_cli) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "reports" / "fleet"  # created, parents too
    res = fleet_cli("audit", fleet.logs_dir / "van-a", out)
    assert res.returncode == 0, res.stderr
    assert sorted(_files(out)) == ["summary.json", "van-a/residual.png"]  # audit writes no calibration
    assert read_summary(out)["command"] == "fleet audit"
    mine = {"notes.txt": b"the operator's own notes\n", "van-a/photo.jpg": b"\xff\xd8 not ours"}
    for name, data in mine.items():
        (out / name).write_bytes(data)
    res = fleet_cli("recalibrate", fleet.logs_dir / "van-a", out)
    assert res.returncode == 0, res.stderr
    files = _files(out)
    ours = ["summary.json", "van-a/calibration.toml", "van-a/residual.png"]
    assert sorted(files) == sorted([*ours, *mine])  # no temporary file left behind
    assert all(files[name] == data for name, data in mine.items())  # untouched
    summary = read_summary(out)
    assert summary["command"] == "fleet recalibrate" and summary["vehicles"]["van-a"]["fit"]["ok"]
    cal = Calibration.load(out / "van-a" / "calibration.toml")  # the format `headingkit calibrate` writes
    fit = summary["vehicles"]["van-a"]["fit"]
    assert cal.to_dict() == fit["calibration"]
    context = tomllib.loads((out / "van-a" / "calibration.toml").read_text(encoding="utf-8"))["fit"]["fleet"]
    assert context["residual_before_relative"] == fit["residual_before"]["relative"]
    assert context["residual_after_rms_ut"] == fit["residual_after"]["rms_ut"] and context["logs"] == 6
    png = out / "van-a" / "residual.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_out_that_is_a_file_is_refused_before_any_work(fleet: Fleet, tmp_path: Path, fleet_cli) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "summary.json"
    out.write_text("keep me", encoding="utf-8")
    res = fleet_cli("audit", fleet.logs_dir, out)
    assert res.returncode == 2 and "not a directory" in res.stderr and "Traceback" not in res.stderr
    assert out.read_text(encoding="utf-8") == "keep me"


def test_write_replaces_the_vehicles_calibration_files_only_when_asked(fleet: Fleet, tmp_path: Path, fleet_cli) -> None:  # type: ignore[no-untyped-def]
    configs = tmp_path / "configs"
    shutil.copytree(fleet.demo.directory / "configs", configs)
    before = _files(configs)
    logs = fleet.logs_dir / "van-b"
    res = fleet_cli("recalibrate", logs, tmp_path / "a")
    assert res.returncode == 0 and _files(configs) == before  # no --write: the vehicles' files are untouched
    res = fleet_cli("recalibrate", logs, tmp_path / "b", "--write")
    assert res.returncode == 2 and "--vehicles" in res.stderr
    res = fleet_cli("recalibrate", logs, tmp_path / "b", "--vehicles", str(configs))
    assert res.returncode == 2 and "--write" in res.stderr
    res = fleet_cli("recalibrate", logs, tmp_path / "b", "--write", "--vehicles", str(configs))
    assert res.returncode == 0, res.stderr
    after = _files(configs)
    backups = [name for name in after if name.startswith("van-b.cal.") and name != "van-b.cal.toml"]
    assert len(backups) == 1 and after[backups[0]] == before["van-b.cal.toml"]  # the old one kept
    written, reported = (
        Calibration.load(configs / "van-b.cal.toml"),
        Calibration.load(tmp_path / "b" / "van-b" / "calibration.toml"),
    )
    assert written.to_dict() == reported.to_dict()  # the fit the report holds
    others = ("van-a", "van-c")  # vehicles without logs in this run are left alone
    assert {k: v for k, v in after.items() if k.startswith(others)} == {
        k: v for k, v in before.items() if k.startswith(others)
    }


def test_since_skips_older_logs_and_json(fleet: Fleet, tmp_path: Path, fleet_cli) -> None:  # type: ignore[no-untyped-def]
    res = fleet_cli("audit", fleet.logs_dir / "van-b", tmp_path / "all")
    assert res.returncode == 0, res.stderr
    fourth_day = read_summary(tmp_path / "all")["vehicles"]["van-b"]["residual"]["per_log"][3]["start_utc"][:10]
    res = fleet_cli("audit", fleet.logs_dir / "van-b", tmp_path / "since", "--since", fourth_day, "--json")
    assert res.returncode == 0, res.stderr
    printed = json.loads(res.stdout)
    assert printed == read_summary(tmp_path / "since") | {"generated_utc": printed["generated_utc"]}
    assert len(printed["logs"]["skipped"]) == 3 and printed["logs"]["read"] == 3
    b = printed["vehicles"]["van-b"]
    assert b["logs"] == 3 and b["drift"]["state"] == "drifted"  # all three logs left are above the threshold


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--scheduler", "sometimes"], "use none, local or tcp://HOST:PORT"),
        (["--since", "last tuesday"], "not an ISO 8601 date"),
        (["--workers", "0", "--scheduler", "local"], "--workers"),
    ],
)
def test_bad_options_are_named(fleet: Fleet, tmp_path: Path, fleet_cli, options: list[str], message: str) -> None:  # type: ignore[no-untyped-def]
    res = fleet_cli("audit", fleet.logs_dir, tmp_path / "o", *options)
    assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "o" / "summary.json").exists()


def test_missing_fleet_extra_says_how_to_install(
    fleet: Fleet,
    tmp_path: Path,
    fleet_cli,
    monkeypatch: pytest.MonkeyPatch,  # type: ignore[no-untyped-def]
) -> None:
    import importlib

    from headingkit.offline.fleet import extra

    real = importlib.import_module

    def without_distributed(name: str, package: str | None = None):  # type: ignore[no-untyped-def]
        if name == "distributed":
            raise ImportError("No module named 'distributed'")
        return real(name, package)

    monkeypatch.setattr(extra.importlib, "import_module", without_distributed)
    res = fleet_cli("audit", fleet.logs_dir / "van-a", tmp_path / "o", "--scheduler", "local")
    assert res.returncode == 2 and "pip install 'headingkit[fleet]'" in res.stderr and "distributed" in res.stderr


def test_unreachable_scheduler_is_an_error_not_a_hang(
    fleet: Fleet,
    tmp_path: Path,
    fleet_cli,
    monkeypatch: pytest.MonkeyPatch,  # type: ignore[no-untyped-def]
) -> None:
    import socket

    from headingkit.offline.fleet import engine

    monkeypatch.setattr(engine, "CONNECT_TIMEOUT_S", 2.0)  # the default waits 20 s for a slow cluster
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    res = fleet_cli("audit", fleet.logs_dir / "van-a", tmp_path / "o", "--scheduler", f"tcp://127.0.0.1:{port}")
    assert res.returncode == 4 and "cannot reach the Dask scheduler" in res.stderr


def test_demo_writes_a_fleet_the_commands_read(tmp_path: Path, cli_session, fleet_cli) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "demo"
    res = cli_session("fleet", "demo", "--out", str(out), "--vehicles", "2", "--logs", "2", "--duration", "20")
    assert res.returncode == 0, res.stderr
    assert len(list((out / "logs").rglob("*.mcap"))) == 4
    names = sorted(p.name for p in (out / "configs").glob("*.toml"))
    assert names == ["van-1.cal.toml", "van-1.toml", "van-2.cal.toml", "van-2.toml"]
    res = fleet_cli("audit", out / "logs", out / "report")
    assert res.returncode == 0, res.stderr
    assert sorted(read_summary(out / "report")["vehicles"]) == ["van-1", "van-2"]
    res = cli_session("fleet", "demo", "--out", str(out))  # never into a directory that holds something
    assert res.returncode == 2 and "not an empty directory" in res.stderr

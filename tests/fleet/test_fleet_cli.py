"""`headingkit fleet` as a user meets it: the output-directory policy, --write, --since, --json, and clear errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from fleet_helpers import Fleet, invoke, read_summary

from headingkit.calibration import Calibration


def _files(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


def test_out_dir_is_created_reused_and_only_our_files_replaced(fleet: Fleet, tmp_path: Path) -> None:
    out = tmp_path / "reports" / "fleet"  # created, parents too
    res = invoke("fleet", "audit", str(fleet.logs_dir / "van-a"), "--out", str(out), "--scheduler", "none")
    assert res.returncode == 0, res.stderr
    assert sorted(_files(out)) == ["summary.json", "van-a/residual.png"]  # audit writes no calibration
    assert read_summary(out)["command"] == "fleet audit"
    mine = {"notes.txt": b"the operator's own notes\n", "van-a/photo.jpg": b"\xff\xd8 not ours"}
    for name, data in mine.items():
        (out / name).write_bytes(data)
    res = invoke("fleet", "recalibrate", str(fleet.logs_dir / "van-a"), "--out", str(out), "--scheduler", "none")
    assert res.returncode == 0, res.stderr
    files = _files(out)
    assert sorted(files) == [
        "notes.txt",
        "summary.json",
        "van-a/calibration.toml",
        "van-a/photo.jpg",
        "van-a/residual.png",
    ]
    assert all(files[name] == data for name, data in mine.items())  # untouched
    summary = read_summary(out)
    assert summary["command"] == "fleet recalibrate" and summary["vehicles"]["van-a"]["fit"]["ok"]
    cal = Calibration.load(out / "van-a" / "calibration.toml")  # the format `headingkit calibrate` writes
    assert cal.model == summary["vehicles"]["van-a"]["fit"]["calibration"]["model"]
    png = out / "van-a" / "residual.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_out_that_is_a_file_is_refused_before_any_work(fleet: Fleet, tmp_path: Path) -> None:
    out = tmp_path / "summary.json"
    out.write_text("keep me", encoding="utf-8")
    res = invoke("fleet", "audit", str(fleet.logs_dir), "--out", str(out), "--scheduler", "none")
    assert res.returncode == 2 and "not a directory" in res.stderr and "Traceback" not in res.stderr
    assert out.read_text(encoding="utf-8") == "keep me"


def test_write_replaces_the_vehicles_calibration_files_only_when_asked(fleet: Fleet, tmp_path: Path) -> None:
    configs = tmp_path / "configs"
    shutil.copytree(fleet.demo.directory / "configs", configs)
    before = _files(configs)
    logs = str(fleet.logs_dir / "van-b")
    res = invoke("fleet", "recalibrate", logs, "--out", str(tmp_path / "a"), "--scheduler", "none")
    assert res.returncode == 0 and _files(configs) == before  # no --write: the vehicles' files are untouched
    res = invoke("fleet", "recalibrate", logs, "--out", str(tmp_path / "b"), "--scheduler", "none")
    res = invoke("fleet", "recalibrate", logs, "--out", str(tmp_path / "b"), "--scheduler", "none", "--write")
    assert res.returncode == 2 and "--vehicles" in res.stderr
    res = invoke(
        "fleet",
        "recalibrate",
        logs,
        "--out",
        str(tmp_path / "b"),
        "--scheduler",
        "none",
        "--write",
        "--vehicles",
        str(configs),
    )
    assert res.returncode == 0, res.stderr
    after = _files(configs)
    backups = [name for name in after if name.startswith("van-b.cal.") and name != "van-b.cal.toml"]
    assert len(backups) == 1 and after[backups[0]] == before["van-b.cal.toml"]  # the old one kept
    assert after["van-b.cal.toml"] == (tmp_path / "b" / "van-b" / "calibration.toml").read_bytes()
    assert {k: v for k, v in after.items() if k.startswith(("van-a", "van-c"))} == {
        k: v for k, v in before.items() if k.startswith(("van-a", "van-c"))
    }  # vehicles without logs in this run are left alone


def test_since_skips_older_logs_and_json(fleet: Fleet, tmp_path: Path) -> None:
    first = read_summary_of(fleet, tmp_path / "all")
    fourth_day = first["vehicles"]["van-b"]["residual"]["per_log"][3]["start_utc"][:10]
    res = invoke(
        "fleet",
        "audit",
        str(fleet.logs_dir / "van-b"),
        "--out",
        str(tmp_path / "since"),
        "--scheduler",
        "none",
        "--since",
        fourth_day,
        "--json",
    )
    assert res.returncode == 0, res.stderr
    printed = json.loads(res.stdout)
    assert printed == read_summary(tmp_path / "since") | {"generated_utc": printed["generated_utc"]}
    assert len(printed["logs"]["skipped"]) == 3 and printed["logs"]["read"] == 3
    b = printed["vehicles"]["van-b"]
    assert b["logs"] == 3 and b["drift"]["state"] == "drifted"  # all three logs left are above the threshold


def read_summary_of(fleet: Fleet, out: Path) -> dict:  # type: ignore[type-arg]
    res = invoke("fleet", "audit", str(fleet.logs_dir / "van-b"), "--out", str(out), "--scheduler", "none")
    assert res.returncode == 0, res.stderr
    return read_summary(out)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scheduler", "sometimes"], "use none, local or tcp://HOST:PORT"),
        (["--since", "last tuesday"], "not an ISO 8601 date"),
        (["--workers", "0", "--scheduler", "local"], "--workers"),
    ],
)
def test_bad_options_are_named(fleet: Fleet, tmp_path: Path, args: list[str], message: str) -> None:
    res = invoke("fleet", "audit", str(fleet.logs_dir), "--out", str(tmp_path / "o"), *args)
    assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "o" / "summary.json").exists()


def test_missing_fleet_extra_says_how_to_install(fleet: Fleet, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    from headingkit.offline.fleet import extra

    real = importlib.import_module

    def without_distributed(name: str, package: str | None = None):  # type: ignore[no-untyped-def]
        if name == "distributed":
            raise ImportError("No module named 'distributed'")
        return real(name, package)

    monkeypatch.setattr(extra.importlib, "import_module", without_distributed)
    res = invoke("fleet", "audit", str(fleet.logs_dir / "van-a"), "--out", str(tmp_path / "o"), "--scheduler", "local")
    assert res.returncode == 2 and "pip install 'headingkit[fleet]'" in res.stderr and "distributed" in res.stderr


def test_unreachable_scheduler_is_an_error_not_a_hang(
    fleet: Fleet, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import socket

    from headingkit.offline.fleet import engine

    monkeypatch.setattr(engine, "CONNECT_TIMEOUT_S", 2.0)  # the default waits 20 s for a slow cluster

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    res = invoke(
        "fleet",
        "audit",
        str(fleet.logs_dir / "van-a"),
        "--out",
        str(tmp_path / "o"),
        "--scheduler",
        f"tcp://127.0.0.1:{port}",
    )
    assert res.returncode == 4 and "cannot reach the Dask scheduler" in res.stderr

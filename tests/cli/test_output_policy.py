"""One output policy everywhere: every command that writes a file, with its output into a missing directory, onto
an existing directory and onto an existing file, answers the same way (same words, same exit code), before any
work and without touching anything; ``--force`` replaces the file."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
SIM_VEHICLE = ROOT / "configs" / "simulated.toml"


def _runner(cli: Any) -> Callable[..., tuple[int, str, str]]:
    def run(*args: str) -> tuple[int, str, str]:
        res = cli(*args)
        return res.returncode, res.stdout, res.stderr

    return run


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory, cli_session: Any) -> dict[str, Path]:
    """A sensor CSV, a CAN log and an MCAP recording of a few seconds of the simulated van."""
    _run = _runner(cli_session)
    d = tmp_path_factory.mktemp("inputs")
    assert _run("simulate", "--scenario", "tumble", "--duration", "30", "--out", str(d / "s.csv"))[0] == 0
    assert _run("simulate", "--duration", "3", "--out", str(d / "drive.log"))[0] == 0
    code, _, err = _run("run", "--simulate", "--duration", "3", "--log-dir", str(d / "logs"), "--quiet")
    assert code == 0, err
    return {"csv": d / "s.csv", "log": d / "drive.log", "mcap": next((d / "logs").rglob("*.mcap"))}


# (command line with OUT standing for the output, the option naming it, the output's suffix, cheap to --force)
CASES: list[tuple[str, tuple[str, ...], str, str, bool]] = [
    ("calibrate --out", ("calibrate", "{csv}", "--out", "OUT"), "--out", ".toml", True),
    ("calibrate --plot", ("calibrate", "{csv}", "--plot", "OUT"), "--plot", ".png", True),
    ("recalibrate --out", ("recalibrate", "{log}", "--vehicle", str(SIM_VEHICLE), "--out", "OUT"), "--out", ".toml",
     False),
    ("recalibrate --report", ("recalibrate", "{log}", "--vehicle", str(SIM_VEHICLE), "--report", "OUT"), "--report",
     ".png", False),
    ("simulate --out log", ("simulate", "--duration", "2", "--out", "OUT"), "--out", ".log", True),
    ("simulate --out csv", ("simulate", "--duration", "2", "--out", "OUT"), "--out", ".csv", True),
    ("simulate --truth", ("simulate", "--duration", "2", "--out", "{fresh}.csv", "--truth", "OUT"), "--truth", ".csv",
     True),
    ("replay --out", ("replay", "{mcap}", "--vehicle", str(SIM_VEHICLE), "--out", "OUT"), "--out", ".mcap", True),
    ("logs plot --out", ("logs", "plot", "{mcap}", "--out", "OUT"), "--out", ".png", True),
    ("logs repair --out", ("logs", "repair", "{mcap}", "--out", "OUT"), "--out", ".mcap", True),
    ("run --can-log", ("run", "--simulate", "--duration", "2", "--no-record", "--quiet", "--can-log", "OUT"),
     "--can-log", ".log", True),
]  # fmt: skip


def _argv(template: tuple[str, ...], inputs: dict[str, Path], out: Path, fresh: Path) -> list[str]:
    return [
        str(out) if a == "OUT" else a.format(csv=inputs["csv"], log=inputs["log"], mcap=inputs["mcap"], fresh=fresh)
        for a in template
    ]


def _snapshot(directory: Path) -> dict[str, bytes]:
    return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


@pytest.mark.parametrize(("name", "template", "option", "suffix", "cheap"), CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("state", ["missing directory", "existing directory", "existing file"])
def test_every_output_meets_the_same_policy(
    name: str,
    template: tuple[str, ...],
    option: str,
    suffix: str,
    cheap: bool,
    state: str,
    inputs: dict[str, Path],
    tmp_path: Path,
    cli_session: Any,
) -> None:
    _run = _runner(cli_session)
    if state == "missing directory":
        out = tmp_path / "nowhere" / f"out{suffix}"
        expected, code = f"{option} {out}: directory {out.parent} does not exist", 2
    elif state == "existing directory":
        out = tmp_path / f"adir{suffix}"
        out.mkdir()
        expected, code = f"{option} {out} is a directory; give a file name", 2
    else:
        out = tmp_path / f"existing{suffix}"
        out.write_bytes(b"the user's own file")
        expected, code = f"{option} {out} already exists; refusing to overwrite it (use --force)", 6
    before = _snapshot(tmp_path)
    got, stdout, stderr = _run(*_argv(template, inputs, out, tmp_path / "fresh"))
    assert got == code, stderr
    assert " ".join(stderr.split()) == f"error: {expected}"
    assert "Traceback" not in stderr + stdout
    assert _snapshot(tmp_path) == before  # nothing written, nothing changed, no temporary file left
    if state == "existing file" and cheap:
        got, _, stderr = _run(*_argv(template, inputs, out, tmp_path / "fresh"), "--force")
        assert got == 0, stderr
        assert out.read_bytes() != b"the user's own file"
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # the temporary file was renamed


def test_an_output_directory_is_created_or_reused_and_only_our_files_replaced(tmp_path: Path) -> None:
    from headingkit.errors import OutputError
    from headingkit.outputs import check_output_dir, write_text

    target = tmp_path / "report" / "fleet"
    assert check_output_dir(target) == target and target.is_dir()  # created, with its parents
    (target / "notes.txt").write_text("the user's", encoding="utf-8")
    write_text(target / "summary.json", "{}")
    assert check_output_dir(target) == target  # reused
    write_text(target / "summary.json", '{"n": 1}')
    assert (target / "summary.json").read_text(encoding="utf-8") == '{"n": 1}'
    assert (target / "notes.txt").read_text(encoding="utf-8") == "the user's"
    (tmp_path / "afile").write_text("x", encoding="utf-8")
    with pytest.raises(OutputError, match="exists and is not a directory"):
        check_output_dir(tmp_path / "afile")


def test_every_command_that_writes_has_force(cli_session: Any) -> None:
    """A new command that writes files is held to the policy too: each one here offers --force."""
    _run = _runner(cli_session)
    for argv in (["calibrate"], ["recalibrate"], ["simulate"], ["replay"], ["logs", "plot"], ["logs", "repair"],
                 ["run"]):  # fmt: skip
        _, out, _ = _run(*argv, "--help")
        assert "--force" in out, argv


@pytest.mark.parametrize("sub", ["audit", "recalibrate"])
def test_fleet_output_directories_meet_the_directory_policy(
    sub: str, tmp_path: Path, cli_session: Any, inputs: dict[str, Path]
) -> None:
    """``fleet --out DIR`` is an output directory: a file there is refused before any work, the same words."""
    afile = tmp_path / "report"
    afile.write_text("the user's", encoding="utf-8")
    res = cli_session("fleet", sub, str(inputs["mcap"].parent), "--out", str(afile))
    assert res.returncode == 2
    assert " ".join(res.stderr.split()) == f"error: --out {afile} exists and is not a directory"
    assert afile.read_text(encoding="utf-8") == "the user's"

"""Project-wide test set-up: Hypothesis profiles and the location of the shared data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci", max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("dev", max_examples=25, deadline=None, derandomize=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
BROAD_DIR = SHARED / "data" / "broad"


@pytest.fixture(scope="session")
def broad_dir() -> Path:
    """Directory of the six BROAD development trials (../shared/data/broad)."""
    if not BROAD_DIR.is_dir():
        pytest.fail(f"BROAD data not found at {BROAD_DIR}: ../shared must sit beside the checkout")
    return BROAD_DIR


class CliResult:
    """Exit code and captured output of one in-process ``headingkit`` invocation."""

    def __init__(self, code: int, stdout: str, stderr: str) -> None:
        self.returncode = code
        self.stdout = stdout
        self.stderr = stderr


@pytest.fixture
def cli(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    """Run ``headingkit ARGS`` in this process through ``headingkit.cli.main`` (the real error handler).

    Faster than a subprocess (no second interpreter start-up); subprocess tests remain where a process boundary
    matters (signals, the console script).
    """
    from headingkit.cli import main

    def invoke(*args: str, cwd: Path | None = None) -> CliResult:
        if cwd is not None:
            monkeypatch.chdir(cwd)
        capsys.readouterr()
        try:
            main(list(args))
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        out = capsys.readouterr()
        return CliResult(code, out.out, out.err)

    return invoke


@pytest.fixture(scope="session")
def cli_session():  # type: ignore[no-untyped-def]
    """Like ``cli``, usable from module- and session-scoped fixtures (output captured by redirecting the streams)."""
    import contextlib
    import io

    from headingkit.cli import main

    def invoke(*args: str) -> CliResult:
        out, err = io.StringIO(), io.StringIO()
        code = 0
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main(list(args))
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        return CliResult(code, out.getvalue(), err.getvalue())

    return invoke

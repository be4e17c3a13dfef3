"""``headingkit logs plot``: a drive at a glance as a PNG; bad input is a named error."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from headingkit.offline.timeline import load_timeline

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def disturbed_drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from headingkit.cli import main

    out = tmp_path_factory.mktemp("plot")
    with pytest.raises(SystemExit) as info:
        main(["run", "--simulate", "--scenario", "disturbance", "--duration", "60", "--quiet", "--log-dir", str(out)])
    assert info.value.code in (0, None)
    (path,) = sorted(out.rglob("*.mcap"))
    return path


def test_timeline_holds_heading_truth_and_the_rejected_disturbance(disturbed_drive: Path) -> None:
    tl = load_timeline([disturbed_drive])
    assert tl.t[0] == 0.0 and tl.t[-1] == pytest.approx(60.0, abs=0.01)
    err = tl.error_deg
    assert err is not None
    assert float(np.sqrt(np.mean(err[tl.t > 10.0] ** 2))) < 1.0
    # The 20 s disturbance from 30 s: most of it is rejected, and nothing before it.
    during = (tl.t > 32.0) & (tl.t < 48.0)
    assert tl.mag_rejected[during].mean() > 0.5
    assert tl.mag_rejected[(tl.t > 10.0) & (tl.t < 28.0)].mean() < 0.05
    assert tl.residual_t.size == pytest.approx(60, abs=1)


def test_logs_plot_writes_a_png_and_refuses_to_overwrite(disturbed_drive: Path, cli: Any, tmp_path: Path) -> None:
    png = tmp_path / "drive.png"
    proc = cli("logs", "plot", str(disturbed_drive), "--out", str(png))
    assert proc.returncode == 0, proc.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 50_000  # four panels of lines, not an empty canvas
    assert "RMSE vs truth" in proc.stderr  # a one-line fact: on stderr
    again = cli("logs", "plot", str(disturbed_drive), "--out", str(png))
    assert again.returncode != 0 and "refusing to overwrite" in " ".join(again.stderr.split())


def test_logs_plot_without_heading_messages_is_a_named_error(cli: Any, tmp_path: Path) -> None:
    from headingkit.recording import Recorder

    with Recorder(tmp_path, vehicle="van", handle_signals=False) as rec:
        rec.write("/log", 1_000_000_000, {"level": 2, "message": "hello", "name": "test"})
        path = rec.path
    assert path is not None
    proc = cli("logs", "plot", str(path), "--out", str(tmp_path / "x.png"))
    assert proc.returncode != 0
    assert "no /heading messages" in " ".join(proc.stderr.split())
    assert not (tmp_path / "x.png").exists()

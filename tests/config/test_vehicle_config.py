"""Vehicle configs: the shipped ones validate; every kind of mistake names file and key and exits non-zero."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w

from headingkit.config import load_config, parse_config
from headingkit.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"


def test_config_check_runs_as_a_console_command() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "headingkit.cli", "config", "check", str(CONFIGS / "simulated.toml")],
        cwd=ROOT, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "vehicle 'simulated'" in proc.stdout


@pytest.mark.parametrize("name", ["simulated.toml", "example-van.toml"])
def test_shipped_configs_validate_with_their_calibrations(name: str, cli: Any) -> None:
    config = load_config(CONFIGS / name)
    assert config.calibration_path.is_file()
    assert config.can.dbc_file.is_file()
    proc = cli("config", "check", str(CONFIGS / name))
    assert proc.returncode == 0, proc.stderr
    assert "ok" in proc.stdout


def test_config_round_trips_through_to_dict() -> None:
    config = load_config(CONFIGS / "example-van.toml")
    again = parse_config(tomllib.loads(tomli_w.dumps(config.to_dict())), path=config.path)
    assert again == config


def _broken(tmp_path: Path, edit: dict[str, object] | None = None, drop: tuple[str, str] | None = None) -> Path:
    doc = tomllib.loads((CONFIGS / "simulated.toml").read_text())
    if drop is not None:
        del doc[drop[0]][drop[1]]
    for dotted, value in (edit or {}).items():
        table, key = dotted.split(".")
        doc.setdefault(table, {})[key] = value
    path = tmp_path / "broken.toml"
    path.write_text(tomli_w.dumps(doc))
    (tmp_path / "simulated.cal.toml").write_bytes((CONFIGS / "simulated.cal.toml").read_bytes())
    return path


@pytest.mark.parametrize(
    ("edit", "drop", "expected"),
    [
        (None, ("vehicle", "name"), "missing key 'vehicle.name'"),
        ({"fusion.mag_norm_gate": "wide"}, None, "key 'fusion.mag_norm_gate'"),
        ({"fusion.mag_norm_gaet": 0.1}, None, "unknown key 'fusion.mag_norm_gaet'"),
        ({"mounting.matrix": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]}, None, "mounting.matrix"),
        ({"mounting.matrix": [[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]]}, None, "proper rotation"),
        ({"location.lat_deg": 123.0}, None, "location.lat_deg"),
        ({"can.profile": "canopen"}, None, "profile"),
        ({"foxglove.port": 70000}, None, "foxglove.port (=70000) must be in [0, 65535]"),
        ({"foxglove.prot": 8765}, None, "unknown key 'foxglove.prot'"),
        ({"foxglove.host": "ws://localhost"}, None, "foxglove.host (='ws://localhost') must be a host name"),
    ],
)
def test_config_errors_name_the_key_and_exit_nonzero(
    tmp_path: Path, edit: dict[str, object] | None, drop: tuple[str, str] | None, expected: str, cli: Any
) -> None:
    path = _broken(tmp_path, edit, drop)
    with pytest.raises(ConfigError, match=r"broken\.toml") as info:
        load_config(path)
    assert expected in str(info.value)
    proc = cli("config", "check", str(path))
    assert proc.returncode != 0
    assert expected in " ".join(proc.stderr.split())
    assert "Traceback" not in proc.stderr


def test_not_toml_and_missing_file_are_named(tmp_path: Path, cli: Any) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle\nname = 1")
    for path, words in ((bad, "not valid TOML"), (tmp_path / "nope.toml", "not found")):
        proc = cli("config", "check", str(path))
        assert proc.returncode == 2
        assert words in proc.stderr and str(path.name) in proc.stderr
        assert "Traceback" not in proc.stderr


def test_mounting_rotation_from_angles_and_matrix_agree() -> None:
    doc = tomllib.loads((CONFIGS / "simulated.toml").read_text())
    doc["mounting"] = {"yaw_deg": 90.0}
    by_angle = parse_config(doc, path=CONFIGS / "simulated.toml").mounting.rotation
    doc["mounting"] = {"matrix": [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]}
    by_matrix = parse_config(doc, path=CONFIGS / "simulated.toml").mounting.rotation
    assert np.allclose(by_angle, by_matrix, atol=1e-12)
    # A sensor x axis pointing along the body's right (y) axis: yaw +90° maps sensor x to body y.
    assert np.allclose(by_angle @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)

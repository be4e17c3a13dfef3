"""``run --foxglove`` options and the ``[foxglove]`` section: what turns the live stream on, and every refusal
(a port in use, an unknown host, a missing extra) exits 2 before the run starts, leaving nothing behind."""

from __future__ import annotations

import json
import socket
import tomllib
from pathlib import Path
from typing import Any

import pytest
import tomli_w

pytest.importorskip("foxglove", reason="the live extra (foxglove-sdk) is part of the test extra")

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SHORT = ("run", "--simulate", "--duration", "2", "--seed", "1")


def _vehicle(tmp_path: Path, **foxglove: object) -> Path:
    """The simulated vehicle's config with a ``[foxglove]`` section."""
    doc = tomllib.loads((CONFIGS / "simulated.toml").read_text())
    doc["foxglove"] = foxglove
    path = tmp_path / "live.toml"
    path.write_text(tomli_w.dumps(doc))
    (tmp_path / "simulated.cal.toml").write_bytes((CONFIGS / "simulated.cal.toml").read_bytes())
    return path


def _mcaps(directory: Path) -> list[Path]:
    return sorted(directory.rglob("*.mcap")) if directory.exists() else []


def test_the_config_turns_the_stream_on_and_the_command_line_off(tmp_path: Path, cli: Any) -> None:
    vehicle = _vehicle(tmp_path, enabled=True, port=0)
    on = cli(*SHORT, "--vehicle", str(vehicle), "--no-record", "--json")
    assert on.returncode == 0, on.stderr
    url = json.loads(on.stdout)["foxglove"]["url"]
    assert url.startswith("ws://127.0.0.1:") and not url.endswith(":0")
    assert on.stderr.count("foxglove: live at") == 1 and url in on.stderr
    off = cli(*SHORT, "--vehicle", str(vehicle), "--no-record", "--json", "--no-foxglove")
    assert off.returncode == 0, off.stderr
    assert json.loads(off.stdout)["foxglove"] is None and "foxglove" not in off.stderr


def test_the_summary_names_the_stream(cli: Any) -> None:
    done = cli(*SHORT, "--no-record", "--foxglove", "--foxglove-port", "0")
    assert done.returncode == 0, done.stderr
    assert "foxglove ws://127.0.0.1:" in done.stdout and "0 dropped" in done.stdout


def test_a_port_in_use_exits_2_before_the_run(tmp_path: Path, cli: Any) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        done = cli(*SHORT, "--foxglove", "--foxglove-port", str(port), "--log-dir", str(tmp_path / "logs"))
    assert done.returncode == 2
    assert f"127.0.0.1:{port}" in done.stderr and "in use" in done.stderr
    assert "Traceback" not in done.stderr
    assert _mcaps(tmp_path / "logs") == [], "nothing is recorded when the stream cannot start"


def test_an_unknown_host_exits_2_before_the_run(tmp_path: Path, cli: Any) -> None:
    done = cli(*SHORT, "--foxglove", "--foxglove-host", "no-such-host.invalid", "--log-dir", str(tmp_path / "l"))
    assert done.returncode == 2
    assert "no-such-host.invalid" in done.stderr and "Traceback" not in done.stderr
    assert _mcaps(tmp_path / "l") == []


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("--foxglove-port", "9000"), "add --foxglove"),
        (("--foxglove", "--foxglove-port", "70000"), "foxglove.port (=70000) must be in [0, 65535]"),
        (("--foxglove", "--foxglove-host", "ws://x"), "must be a host name"),
    ],
)
def test_bad_options_exit_2(args: tuple[str, ...], words: str, cli: Any) -> None:
    done = cli(*SHORT, "--no-record", *args)
    assert done.returncode == 2
    assert words in " ".join(done.stderr.split())


def test_without_the_extra_the_message_says_how_to_install(
    tmp_path: Path, cli: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    import headingkit.recording.live as live_module

    def missing(name: str) -> Any:
        raise ImportError(f"No module named {name!r}")

    monkeypatch.setattr(live_module.importlib, "import_module", missing)
    done = cli(*SHORT, "--foxglove", "--log-dir", str(tmp_path / "logs"))
    assert done.returncode == 2
    assert "pip install 'headingkit[live]'" in done.stderr
    assert _mcaps(tmp_path / "logs") == []

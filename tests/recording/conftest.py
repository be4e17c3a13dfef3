"""Fixtures for the recording tests: fast settings and a small synthetic recording with its expected content."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from recording_helpers import Expected, with_timestamp

from headingkit.recording import Recorder, RecordingSettings
from headingkit.recording.synthetic import sample_messages


@pytest.fixture
def settings(tmp_path: Path) -> RecordingSettings:
    # fsync="never": the tests exercise crash safety against process death (page cache survives), and fsync on a
    # shared CI disk only slows them down; the fsync thread has its own test.
    return RecordingSettings(directory=str(tmp_path / "logs"), fsync="never")


@pytest.fixture
def record_synthetic(settings: RecordingSettings) -> Callable[..., tuple[list[Path], Expected]]:
    """Write ``n`` synthetic samples (8 topics each) as fast as possible; returns (files, expected messages)."""

    def run(n: int = 600, **overrides: Any) -> tuple[list[Path], Expected]:
        s = RecordingSettings(**{**_fields(settings), **overrides})
        expected: Expected = []
        with Recorder(vehicle="test-van", config={"vehicle": {"name": "test-van"}}, settings=s) as rec:
            rec.attach_calibration({"model": "full", "field_strength": 48.0, "hard_iron": [1.0, 2.0, 3.0]}, 0)
            for i in range(n):
                for topic, t_ns, message in sample_messages(i):
                    rec.write(topic, t_ns, message)
                    expected.append((topic, t_ns, with_timestamp(topic, t_ns, message)))
        return rec.paths, expected

    return run


def _fields(settings: RecordingSettings) -> dict[str, Any]:
    return {name: getattr(settings, name) for name in settings.__dataclass_fields__}

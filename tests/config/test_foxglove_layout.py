"""The shipped Foxglove layout (configs/foxglove/headingkit-layout.json): valid JSON naming only topics that exist."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from headingkit.recording.topics import TOPICS

LAYOUT = Path(__file__).resolve().parents[2] / "configs" / "foxglove" / "headingkit-layout.json"
TOPIC_KEYS = ("value", "topicPath", "topicToRender", "followTopic", "diffTopicPath")
"""Keys of panel configs whose value is a topic or a message path (``/topic.field[0]``)."""
SCRIPT_TOPIC = "/studio_script/"


def _layout() -> dict[str, Any]:
    return json.loads(LAYOUT.read_text(encoding="utf-8"))


def _paths(node: Any) -> Iterator[str]:
    """Every topic or message path in the panel configs."""
    if isinstance(node, dict):
        for key, value in node.items():
            if key in TOPIC_KEYS and isinstance(value, str) and value:
                yield value
            else:
                yield from _paths(value)
    elif isinstance(node, list):
        for item in node:
            yield from _paths(item)


def _split(path: str) -> tuple[str, str]:
    """``/calibration/residual.cusum`` → (``/calibration/residual``, ``cusum``); a bare topic has no field."""
    topic, _, field = path.partition(".")
    return topic, field


def _script_outputs(layout: dict[str, Any]) -> dict[str, list[str]]:
    """The user scripts' output topic → their input topics, read from their source."""
    out = {}
    for node in layout["userNodes"].values():
        source = node["sourceCode"]
        output = re.search(r'export const output = "([^"]+)"', source)
        inputs = re.search(r"export const inputs = \[([^\]]*)\]", source)
        assert output is not None and inputs is not None, node["name"]
        out[output.group(1)] = re.findall(r'"([^"]+)"', inputs.group(1))
    return out


def _panels(tree: Any) -> Iterator[str]:
    if isinstance(tree, str):
        yield tree
    else:
        yield from _panels(tree["first"])
        yield from _panels(tree["second"])


def test_the_layout_is_json_and_every_panel_is_placed() -> None:
    layout = _layout()
    assert set(_panels(layout["layout"])) == set(layout["configById"])
    kinds = {panel.split("!")[0] for panel in layout["configById"]}
    assert {"Plot", "3D", "map", "RosOut", "RawMessages", "StateTransitions"} <= kinds


def test_the_layout_names_only_topics_that_exist() -> None:
    layout = _layout()
    scripts = _script_outputs(layout)
    for inputs in scripts.values():
        assert set(inputs) <= set(TOPICS), inputs
    used = {_split(path)[0] for path in _paths(layout["configById"])}
    assert used, "the scan found no topic at all"
    unknown = {t for t in used if t not in TOPICS and t not in scripts}
    assert unknown == set()
    assert {"/heading", "/mag/calibrated", "/imu/raw", "/calibration/residual", "/log", "/location"} <= used


def test_binary_topic_fields_in_the_layout_exist() -> None:
    """A message path into a binary topic names a field of its layout (``mag[0]`` → ``mag``)."""
    for path in _paths(_layout()["configById"]):
        topic, field = _split(path)
        spec = TOPICS.get(topic)
        if spec is None or spec.layout is None or not field:
            continue
        name = re.sub(r"\[\d+\]", "", field)
        assert name in spec.layout.field_names, f"{path}: {topic} has no field {name!r}"


@pytest.mark.parametrize("topic", ["/heading", "/tf", "/location"])
def test_the_panels_the_issue_names_are_fed(topic: str) -> None:
    used = {_split(p)[0] for p in _paths(_layout()["configById"])}
    scripts = _script_outputs(_layout())
    fed = used | {i for o, inputs in scripts.items() if o in used for i in inputs}
    if topic == "/tf":  # the 3-D panel follows the frame /tf carries
        assert _layout()["configById"]["3D!tf"]["followTf"] == TOPICS["/tf"].layout.fields[2].const  # type: ignore[union-attr]
    else:
        assert topic in fed

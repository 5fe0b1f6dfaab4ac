"""docs/foxglove-layout.json (issue 12): it is what logs.foxglove_layout writes, its panel tree
and panel settings match one to one, and every topic and message path it plots names a
Foxglove channel and a field of that channel's JSON Schema, so no panel is empty by a typo."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from logs.foxglove_layout import layout, layout_json
from logs.foxglove_view import CHANNELS, channel_schema

LAYOUT_FILE = Path(__file__).resolve().parent.parent / "docs" / "foxglove-layout.json"
_SEGMENT = re.compile(r"^(\w+)((?:\[\d+\])*)$")


def test_the_shipped_file_is_the_generators_output() -> None:
    assert LAYOUT_FILE.read_text() == layout_json(), (
        "run: python -m logs.foxglove_layout > docs/foxglove-layout.json"
    )


def _leaves(tree: Any) -> Iterator[str]:
    if isinstance(tree, str):
        yield tree
    else:
        assert tree["direction"] in ("row", "column")
        yield from _leaves(tree["first"])
        yield from _leaves(tree["second"])


def test_every_panel_is_placed_once_and_configured() -> None:
    data = json.loads(LAYOUT_FILE.read_text())
    placed = list(_leaves(data["layout"]))
    assert sorted(placed) == sorted(data["configById"])
    kinds = {panel_id.split("!", 1)[0] for panel_id in placed}
    assert {"3D", "Plot", "StateTransitions", "RosOut"} <= kinds


def _resolve(schema: dict[str, Any], fields: list[str]) -> dict[str, Any]:
    """The sub-schema a message path's fields name; AssertionError if one does not exist."""
    for field in fields:
        match = _SEGMENT.match(field)
        assert match, f"bad path segment {field!r}"
        name, indices = match.groups()
        assert name in schema.get("properties", {}), f"no field {name!r} (has {sorted(schema['properties'])})"
        schema = schema["properties"][name]
        for index in re.findall(r"\d+", indices):
            assert schema["type"] == "array", f"{name} is not an array"
            assert int(index) < schema.get("maxItems", int(index) + 1), f"{name}[{index}] is out of range"
            schema = schema["items"]
    return schema


def _message_paths() -> list[str]:
    paths = []
    for panel_id, config in layout()["configById"].items():
        if panel_id.startswith(("Plot!", "StateTransitions!")):
            paths += [series["value"] for series in config["paths"]]
    return paths


@pytest.mark.parametrize("path", _message_paths())
def test_every_plotted_path_exists(path: str) -> None:
    topic, *fields = path.split(".")
    assert topic in CHANNELS, f"{topic} is not a Foxglove channel"
    schema = channel_schema(CHANNELS[topic])
    assert schema is not None
    leaf = _resolve(schema, fields)
    assert leaf["type"] in ("number", "string", "boolean", "integer")


def test_the_3d_panel_shows_the_vehicles_topics_in_its_frame() -> None:
    three_d = next(c for k, c in layout()["configById"].items() if k.startswith("3D!"))
    assert set(three_d["topics"]) == {"/vehicle/model", "/vehicle/pose", "/vehicle/target"}
    assert three_d["followTf"] == "fofro"  # the body frame of /tf and of the model's entity

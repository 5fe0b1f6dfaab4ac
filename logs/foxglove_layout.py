"""The Foxglove layout shipped as ``docs/foxglove-layout.json`` (``python -m
logs.foxglove_layout > docs/foxglove-layout.json`` writes it; a test checks the file is this
module's output and that every topic and message path in it exists).

It uses the layout format of Foxglove's "Import from file…" (``configById`` panel settings
and a ``layout`` tree of splits): a 3D panel following the vehicle (the model of
``/vehicle/model``, the pose as axes, the target as an arrow, a ground grid), the position and
attitude tracking errors of Fig. 5, the twelve rotor speeds of Fig. 7, the mode over time and
the STATUSTEXT log. Every series is plotted against the message time, which is vehicle time.
"""

from __future__ import annotations

import json
import sys
from typing import Any

THREE_D = "3D!fofro"
POSITION_ERROR = "Plot!fofro-position-error"
ATTITUDE_ERROR = "Plot!fofro-attitude-error"
ROTOR_SPEEDS = "Plot!fofro-rotor-speeds"
MODES = "StateTransitions!fofro-mode"
LOG = "RosOut!fofro-log"
_AXIS_COLORS = {"x": "#e8453c", "y": "#3cba54", "z": "#4285f4"}


def _series(path: str, label: str, color: str | None = None) -> dict[str, Any]:
    series: dict[str, Any] = {
        "value": path,
        "enabled": True,
        "timestampMethod": "receiveTime",
        "label": label,
    }
    if color is not None:
        series["color"] = color
    return series


def _plot(title: str, y_label: str, paths: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "title": title,
        "paths": paths,
        "showLegend": True,
        "legendDisplay": "floating",
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "xAxisVal": "timestamp",
        "isSynced": True,
        "yAxisLabel": y_label,
    }


def layout() -> dict[str, Any]:
    """The layout as JSON-ready data."""
    three_d = {
        "followTf": "fofro",
        "followMode": "follow-position",
        "cameraState": {
            "distance": 4.0, "perspective": True, "phi": 60.0, "thetaOffset": 45.0,
            "targetOffset": [0.0, 0.0, 0.0], "target": [0.0, 0.0, 0.0],
            "targetOrientation": [0.0, 0.0, 0.0, 1.0], "fovy": 45.0, "near": 0.01, "far": 5000.0,
        },
        "scene": {"transforms": {"axisSize": 0.3, "showLabel": True}},
        "topics": {
            "/vehicle/model": {"visible": True},
            "/vehicle/pose": {"visible": True, "type": "axis", "axisScale": 0.6},
            "/vehicle/target": {"visible": True, "type": "arrow", "color": "#ffb300"},
        },
        "layers": {
            "fofro-grid": {
                "visible": True, "layerId": "foxglove.Grid", "frameId": "world", "size": 50,
                "divisions": 50, "lineWidth": 1, "color": "#808080", "position": [0, 0, 0],
                "rotation": [0, 0, 0], "order": 1,
            }
        },
    }  # fmt: skip
    config = {
        THREE_D: three_d,
        POSITION_ERROR: _plot(
            "Position error P − P_d (ENU)",
            "m",
            [
                *(
                    _series(f"/vehicle/tracking_error.position_m.{a}", f"e_{a}", c)
                    for a, c in _AXIS_COLORS.items()
                ),
                _series("/vehicle/tracking_error.position_norm_m", "‖e‖", "#9e9e9e"),
            ],
        ),
        ATTITUDE_ERROR: _plot(
            "Attitude error Q_e = Q_d⁻¹ ⊗ Q",
            "rad / –",
            [
                _series("/vehicle/tracking_error.attitude_rad", "angle [rad]", "#9e9e9e"),
                *(
                    _series(f"/vehicle/tracking_error.quaternion.{a}", f"q_e{i}", c)
                    for i, (a, c) in enumerate(_AXIS_COLORS.items(), start=1)
                ),
            ],
        ),
        ROTOR_SPEEDS: _plot(
            "Rotor speeds Ω_1..Ω_12",
            "Ω [airframe unit]",
            [_series(f"/vehicle/rotors.omega[{i}]", f"Ω{i + 1}") for i in range(12)],
        ),
        MODES: {
            "paths": [
                {"value": "/vehicle/mode.mode", "timestampMethod": "receiveTime", "label": "mode"},
                {"value": "/vehicle/mode.armed", "timestampMethod": "receiveTime", "label": "armed"},
            ],
            "isSynced": True,
        },
        LOG: {"searchTerms": [], "minLogLevel": 1},
    }
    tree = {
        "direction": "row",
        "splitPercentage": 50,
        "first": {"direction": "column", "splitPercentage": 75, "first": THREE_D, "second": LOG},
        "second": {
            "direction": "column",
            "splitPercentage": 72,
            "first": {
                "direction": "column",
                "splitPercentage": 66,
                "first": {"direction": "column", "first": POSITION_ERROR, "second": ATTITUDE_ERROR},
                "second": ROTOR_SPEEDS,
            },
            "second": MODES,
        },
    }
    return {
        "configById": config,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": tree,
    }


def layout_json() -> str:
    return json.dumps(layout(), indent=2, ensure_ascii=False) + "\n"


if __name__ == "__main__":
    sys.stdout.write(layout_json())

"""The Foxglove layout for flight logs (``foxglove/layout.json`` is ``build_layout((1, 2, 3))``).

Format: the layout file Foxglove exports and imports ("Layouts → Import from file"):
``configById`` maps panel ids ``<type>!<name>`` to panel configs, ``layout`` is the split tree
of panel ids. Panel types used: ``3D``, ``map``, ``Plot``, ``Tab``, ``RosOut`` (the Log panel,
which kept its historical id). Config keys follow Foxglove's panel settings (the same keys
``foxglove.layouts`` in foxglove-sdk emits).

Regenerate after changing channels in ``formation/log.py``:
``python -m formation.layout > foxglove/layout.json``.
"""

from __future__ import annotations

import json
import sys
from typing import Any, Sequence

from formation.errors import EXIT_BAD_INPUT, ConfigError
from formation.log import REFERENCE_FRAME, WORLD_FRAME, frame_id
from formation.palette import agent_hex
from formation.scenario import MAX_AGENT_ID


def _series(value: str, label: str, colour: str | None = None) -> dict[str, Any]:
    s = {"value": value, "enabled": True, "timestampMethod": "receiveTime", "label": label}
    if colour:
        s["color"] = colour
    return s


def _plot(title: str, paths: list[dict[str, Any]], y_label: str) -> dict[str, Any]:
    return {"title": title, "paths": paths, "showLegend": True, "legendDisplay": "floating",
            "showXAxisLabels": True, "showYAxisLabels": True, "isSynced": True,
            "xAxisVal": "timestamp", "yAxisLabel": y_label, "sidebarDimension": 240}


def build_layout(agent_ids: Sequence[int]) -> dict[str, Any]:
    colours = {a: agent_hex(i) for i, a in enumerate(agent_ids)}
    first = frame_id(agent_ids[0])
    config: dict[str, Any] = {}

    config["3D!formation"] = {
        # The camera follows the virtual leader's position, not its heading: the formation
        # flies around it, so it stays in view without the view spinning in every turn. Fixed
        # on the world origin (follow-none), it watched the aircraft leave within seconds.
        # Trails and other world-frame entities stay in the world (ENU) fixed frame.
        "followTf": REFERENCE_FRAME,
        "fixedFrame": WORLD_FRAME,
        "followMode": "follow-position",
        "cameraState": {"perspective": True, "distance": 250.0, "phi": 50.0,
                        "thetaOffset": 45.0, "target": [0, 0, 0], "targetOffset": [0, 0, 0],
                        "targetOrientation": [0, 0, 0, 1], "fovy": 45.0, "near": 0.5,
                        "far": 20000.0},
        "scene": {"transforms": {"showLabel": True, "labelSize": 0.6, "axisScale": 4.0},
                  "labelScaleFactor": 1.0},
        "transforms": {f"frame:{f}": {"visible": True}
                       for f in [WORLD_FRAME, REFERENCE_FRAME] + [frame_id(a) for a in agent_ids]},
        "topics": {"/scene": {"visible": True}, "/trails": {"visible": True}},
        "layers": {"grid": {"visible": True, "layerId": "foxglove.Grid", "frameId": WORLD_FRAME,
                            "size": 1000, "divisions": 20, "lineWidth": 1, "color": "#248eff66",
                            "position": [0, 0, 0], "rotation": [0, 0, 0], "order": 1}},
        "publish": {"type": "point", "poseTopic": "", "pointTopic": "", "poseEstimateTopic": ""},
        "imageMode": {},
    }
    config["map!fleet"] = {
        "layer": "map",
        "zoomLevel": 17,
        "followTopic": f"/{first}/fix",
        "disabledTopics": [],
        "topicColors": {f"/{frame_id(a)}/fix": colours[a] for a in agent_ids},
        "customTileUrl": "",
    }
    config["Plot!formation_error"] = _plot(
        "True formation error [m]",
        [_series(f"/{frame_id(a)}/state.true_formation_error_m", f"{frame_id(a)} error [m]",
                 colours[a]) for a in agent_ids]
        + [_series("/fleet/state.min_separation_m", "min separation [m]", "#888888")],
        "m")
    config["Plot!airspeed"] = _plot(
        "Airspeed and command [m/s]",
        [p for a in agent_ids for p in (
            _series(f"/{frame_id(a)}/state.airspeed_mps", f"{frame_id(a)} airspeed [m/s]",
                    colours[a]),
            _series(f"/{frame_id(a)}/state.cmd_airspeed_mps", f"{frame_id(a)} command [m/s]"))]
        + [_series("/reference/state.speed_mps", "reference speed [m/s]", "#444444")],
        "m/s")
    config["Plot!decision"] = _plot(
        "Observation, action, selector",
        [p for a in agent_ids for p in (
            _series(f"/{frame_id(a)}/state.observation", f"{frame_id(a)} observation"),
            _series(f"/{frame_id(a)}/state.action", f"{frame_id(a)} action"),
            _series(f"/{frame_id(a)}/state.selector", f"{frame_id(a)} selector"))]
        + [_series("/fleet/state.global_state", "global state s", "#444444")],
        "index")
    config["Plot!heading"] = _plot(
        "Heading [deg]",
        [_series(f"/{frame_id(a)}/state.heading_deg", f"{frame_id(a)} heading [deg]", colours[a])
         for a in agent_ids]
        + [_series("/reference/state.heading_deg", "reference heading [deg]", "#444444")],
        "deg")
    config["Tab!plots"] = {
        "activeTabIdx": 0,
        "tabs": [
            {"title": "Formation error", "layout": "Plot!formation_error"},
            {"title": "Airspeed", "layout": "Plot!airspeed"},
            {"title": "Decision", "layout": "Plot!decision"},
            {"title": "Heading", "layout": "Plot!heading"},
        ],
    }
    config["RosOut!events"] = {"topicToRender": "/events", "searchTerms": [], "minLogLevel": 1}

    layout = {
        "direction": "row",
        "first": "3D!formation",
        "second": {
            "direction": "column",
            "first": {"direction": "row", "first": "map!fleet", "second": "RosOut!events",
                      "splitPercentage": 65},
            "second": "Tab!plots",
            "splitPercentage": 45,
        },
        "splitPercentage": 50,
    }
    return {"configById": config, "globalVariables": {}, "userNodes": {},
            "linkedGlobalVariables": [], "playbackConfig": {"speed": 1.0}, "layout": layout}


def panels_in_tree(node: Any) -> list[str]:
    """Every panel id reachable from a layout tree (through splits and Tab panels' ids)."""
    if isinstance(node, str):
        return [node]
    return panels_in_tree(node["first"]) + panels_in_tree(node["second"])


def parse_agent_ids(args: Sequence[str]) -> list[int]:
    """The agent ids a layout is for; ConfigError (one line) for what no scenario can hold.

    Checked like a scenario's ``agents[].id`` (1..250, each once): ``abc`` was a ValueError
    traceback, and ``0`` or a repeated id gave, without a word, a layout of panels for an
    aircraft no log has, or of every series twice."""
    ids: list[int] = []
    for a in args:
        try:
            aid = int(a)
        except ValueError:
            raise ConfigError(f"{a!r} is not an agent id (the scenario's agents[].id, "
                              f"1..{MAX_AGENT_ID})") from None
        if not 1 <= aid <= MAX_AGENT_ID:
            raise ConfigError(f"agent id {aid} is out of range (1..{MAX_AGENT_ID}, "
                              "the MAVLink system ids a scenario allows)")
        if aid in ids:
            raise ConfigError(f"agent id {aid} is given twice")
        ids.append(aid)
    return ids or [1, 2, 3]


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    try:
        ids = parse_agent_ids(args)
    except ConfigError as exc:
        print(f"formation.layout: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    json.dump(build_layout(ids), sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""foxglove/layout.json: generated from formation.layout, and pointing at channels that exist."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from formation.layout import build_layout, panels_in_tree

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mcap_check  # noqa: E402
from test_log import fly  # noqa: E402

LAYOUT = Path(__file__).resolve().parents[1] / "foxglove" / "layout.json"


def test_committed_layout_is_the_generated_one():
    assert json.loads(LAYOUT.read_text()) == build_layout((1, 2, 3))


def test_every_panel_is_configured_and_reachable():
    layout = json.loads(LAYOUT.read_text())
    config = layout["configById"]
    reachable = set(panels_in_tree(layout["layout"]))
    for pid in list(reachable):
        if pid.startswith("Tab!"):
            for tab in config[pid]["tabs"]:
                reachable |= set(panels_in_tree(tab["layout"]))
    assert reachable == set(config)
    assert {pid.split("!")[0] for pid in config} == {"3D", "map", "Plot", "Tab", "RosOut"}


def test_layout_topics_and_fields_exist_in_a_log(tmp_path):
    path = tmp_path / "flight.mcap"
    fly(path, duration_s=1.0)
    py = mcap_check.check_with_python_reader(path)
    layout = build_layout((1, 2, 3))
    config = layout["configById"]
    fields = {topic: set(msgs[0][1]) for topic, msgs in py.messages.items()}
    for pid, panel in config.items():
        if pid.startswith("Plot!"):
            for series in panel["paths"]:
                topic, _, field = series["value"].partition(".")
                assert topic in fields, series["value"]
                assert field in fields[topic], series["value"]
    for topic in config["map!fleet"]["topicColors"]:
        assert py.channels[topic]["schema"] == "foxglove.LocationFix"
    assert py.channels["/scene"]["schema"] == "foxglove.SceneUpdate"
    assert config["3D!formation"]["fixedFrame"] == "world"
    tf_children = {msgs[0][1]["child_frame_id"] for t, msgs in py.messages.items()
                   if t.endswith("/tf")}
    assert {k.removeprefix("frame:") for k in config["3D!formation"]["transforms"]} == \
        tf_children | {"world"}


def test_3d_camera_keeps_the_formation_in_view_without_spinning(tmp_path):
    """The 3D camera looks at the origin of its followed frame (``followTf``) from
    ``cameraState.distance``; only a follow mode that updates the viewport moves it along, and
    only position-following keeps it from turning with that frame. Fixed on the world origin
    (followTf world, follow-none), a formation at 16 m/s left the view within ~7 s."""
    path = tmp_path / "flight.mcap"
    fly(path, duration_s=20.0)
    py = mcap_check.check_with_python_reader(path)
    panel = build_layout((1, 2, 3))["configById"]["3D!formation"]
    assert panel["followMode"] in ("follow-position", "follow-none")  # never turns with it

    def origins(frame):  # log time -> ENU origin of a frame
        (topic,) = [t for t, msgs in py.messages.items()
                    if t.endswith("/tf") and msgs[0][1]["child_frame_id"] == frame]
        return {ns: tuple(m["translation"].get(c, 0.0) for c in "xyz")
                for ns, m in py.messages[topic]}

    # unset, Foxglove's fixed frame is the root of the transform tree: world
    if panel["followTf"] == panel.get("fixedFrame", "world"):
        target = dict.fromkeys((ns for ns, _ in py.messages["/uav1/tf"]), (0.0, 0.0, 0.0))
    else:
        target = origins(panel["followTf"])
        if panel["followMode"] == "follow-none":  # stays where the view started
            target = dict.fromkeys(target, target[min(target)])
    camera = panel["cameraState"]
    # half the height the view spans at the target: an aircraft further off is out of view
    half_view_m = camera["distance"] * math.tan(math.radians(camera["fovy"] / 2))
    for a in (1, 2, 3):
        for ns, position in origins(f"uav{a}").items():
            assert math.dist(position, target[ns]) < half_view_m, (a, ns)

"""Fleets other than the shipped three aircraft: one, six, non-consecutive ids. Real JSBSim,
real logs read back, the real CLI in a fresh interpreter."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import REPO, drawn_figures, run_cli
from mcap_check import check_with_python_reader


def write_fleet(path: Path, ids: list[int], *, duration_s: float = 1.0) -> Path:
    """A straight-line scenario for the fleet ``ids``, written as a user would."""
    offsets = [(-15.0 * k, 20.0 * (k % 2 * 2 - 1) * ((k + 1) // 2), 0.0)
               for k in range(len(ids))]
    doc = {
        "name": path.stem, "duration_s": duration_s, "seed": 1,
        "start_time_utc": "2026-01-01T12:00:00Z",
        "origin": {"latitude_deg": -15.7639, "longitude_deg": -47.8706,
                   "altitude_msl_m": 1100.0},
        "reference": {"speed_mps": 17.0, "altitude_m": 100.0},
        "formation": {"margins": {"eps_d_m": 10.0, "eps_p_m": 10.0, "eps_r_m": 25.0,
                                  "eps_c_m": 100.0},
                      "offsets": [{"agent": a, "main_m": list(o)}
                                  for a, o in zip(ids, offsets)]},
        "agents": [{"id": a, "airframe": "ranger_ex",
                    "initial": {"north_m": o[0] - 20.0, "east_m": o[1], "altitude_m": 100.0,
                                "heading_deg": 0.0, "airspeed_mps": 17.0},
                    "controller": {"type": "pid"}} for a, o in zip(ids, offsets)],
    }
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _layout_cli(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-m", "formation.layout", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120, env=env)


@pytest.mark.parametrize("args, words", [
    (["abc"], "'abc' is not an agent id"),
    (["7", "x12"], "'x12' is not an agent id"),
    (["0"], "agent id 0 is out of range"),
    (["251"], "agent id 251 is out of range"),
    (["7", "12", "7"], "agent id 7 is given twice"),
])
def test_layout_command_refuses_what_no_fleet_has(args, words):
    # docs/foxglove.md: "for other fleets run python -m formation.layout 1 2 3 4"
    proc = _layout_cli(*args)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    assert "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and words in proc.stderr, proc.stderr


def test_layout_command_for_non_consecutive_ids():
    proc = _layout_cli("7", "12", "40")
    assert proc.returncode == 0, proc.stderr
    layout = json.loads(proc.stdout)
    assert list(layout["configById"]["map!fleet"]["topicColors"]) == \
        ["/uav7/fix", "/uav12/fix", "/uav40/fix"]


@pytest.fixture(scope="module")
def six_aircraft_log(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("six")
    scenario = write_fleet(tmp / "six.yaml", [1, 2, 3, 4, 5, 6])
    out = tmp / "six.mcap"
    proc = run_cli(["run", str(scenario), "--out", str(out), "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    return out


def test_six_aircraft_have_six_colours(six_aircraft_log):
    # The Map panel draws each /uavN/fix track in the fix's colour, the 3D panel each model
    # and trail in it: with a palette of five, uav6 was drawn in uav1's red.
    py = check_with_python_reader(six_aircraft_log)
    colours = {}
    for aid in range(1, 7):
        c = py.messages[f"/uav{aid}/fix"][0][1]["color"]
        colours[aid] = (c["r"], c["g"], c["b"])
    assert len(set(colours.values())) == 6, colours
    scene = py.messages["/scene"][0][1]
    models = {}
    for entity in scene["entities"]:
        if entity["id"].startswith("aircraft/"):
            c = entity["cubes"][0]["color"]
            models[entity["id"]] = (c["r"], c["g"], c["b"])
    assert len(set(models.values())) == 6, models


def test_six_aircraft_layout_matches_the_log(six_aircraft_log):
    proc = _layout_cli("1", "2", "3", "4", "5", "6")
    assert proc.returncode == 0, proc.stderr
    topic_colours = json.loads(proc.stdout)["configById"]["map!fleet"]["topicColors"]
    assert len(set(topic_colours.values())) == 6
    py = check_with_python_reader(six_aircraft_log)
    for topic, hex_colour in topic_colours.items():
        c = py.messages[topic][0][1]["color"]
        assert hex_colour == "#" + "".join(f"{round(c[k] * 255):02x}" for k in "rgb")


def test_one_aircraft_separation_figure_says_there_is_no_pair(tmp_path):
    pytest.importorskip("matplotlib")
    import matplotlib

    from formation.plot import make_figures, read_flight

    scenario = write_fleet(tmp_path / "solo.yaml", [7], duration_s=2.0)
    log = tmp_path / "solo.mcap"
    proc = run_cli(["run", str(scenario), "--out", str(log), "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    # SVG text kept as text, so the figure's words can be read back
    with matplotlib.rc_context({"svg.fonttype": "none"}):
        make_figures(read_flight(log), tmp_path / "plots", svg=True)
    svg = (tmp_path / "plots" / "separation.svg").read_text()
    assert "one aircraft: no pair to separate" in svg
    # the axis spans the flight (2 s), not matplotlib's empty-axes 0..1
    assert ">1.5<" in svg or ">1.50<" in svg


SHIPPED_HYBRID = REPO / "scenarios" / "policies" / "hybrid_jesp_h2.json"
SHIPPED_DETACHED = REPO / "scenarios" / "policies" / "detached_jesp_h2.json"


def _with_controller(path: Path, ids: list[int], controller: dict) -> Path:
    write_fleet(path, ids)
    doc = yaml.safe_load(path.read_text())
    for agent in doc["agents"]:
        agent["controller"] = controller
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


@pytest.mark.parametrize("controller", [
    {"type": "hybrid", "policy": str(SHIPPED_HYBRID)},
    {"type": "decpomdp", "policy": str(SHIPPED_DETACHED)},
])
def test_a_lone_aircraft_with_a_policy_controller_is_told_to_fly_pid(tmp_path, controller):
    # The error was "policy is for 3 agents, expected 1", yet no one-agent policy can be made
    # (`formation solve --agents 1` is refused): the user was sent after nothing.
    scenario = _with_controller(tmp_path / "solo.yaml", [7], controller)
    proc = run_cli(["validate", str(scenario)])
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "agents[0].controller.policy" in proc.stderr
    assert "two or more aircraft" in proc.stderr and "{type: pid}" in proc.stderr, proc.stderr


def test_a_policy_for_another_fleet_size_says_how_to_plan_one(tmp_path):
    scenario = _with_controller(tmp_path / "four.yaml", [7, 12, 40, 41],
                                {"type": "hybrid", "policy": str(SHIPPED_HYBRID)})
    proc = run_cli(["validate", str(scenario)])
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "policy is for 3 agents, expected 4" in proc.stderr
    hint = "formation solve hybrid --agents 4 --horizon 2 --solver dp-jesp --out POLICY.json"
    assert hint in proc.stderr, proc.stderr
    # ... and the command it gives makes a policy this fleet validates and flies with
    policy = tmp_path / "POLICY.json"
    proc = run_cli(["solve", "hybrid", "--agents", "4", "--horizon", "2", "--solver", "dp-jesp",
                    "--out", str(policy)])
    assert proc.returncode == 0, proc.stderr
    scenario = _with_controller(tmp_path / "four.yaml", [7, 12, 40, 41],
                                {"type": "hybrid", "policy": str(policy)})
    out = tmp_path / "four.mcap"
    proc = run_cli(["run", str(scenario), "--out", str(out), "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(out.with_suffix(".json").read_text())
    assert summary["status"] == "completed"
    assert set(summary["per_agent"]) == {"7", "12", "40", "41"}


def _figure_texts(log: Path, out: Path) -> dict[str, str]:
    """SVG of each figure, its words kept as text; warnings raised as errors."""
    import warnings

    import matplotlib

    from formation.plot import make_figures, read_flight

    with matplotlib.rc_context({"svg.fonttype": "none"}), warnings.catch_warnings():
        # e.g. "Tight layout not applied": a legend too tall for the figure
        warnings.simplefilter("error")
        make_figures(read_flight(log), out, svg=True)
    return {p.stem: p.read_text() for p in out.glob("*.svg")}


def test_six_aircraft_separation_names_the_ten_closest_pairs(six_aircraft_log, tmp_path):
    # 15 pairs: a legend entry each covered the end of the flight and colours repeated
    pytest.importorskip("matplotlib")
    import re

    svg = _figure_texts(six_aircraft_log, tmp_path / "plots")["separation"]
    assert "15 pairs, the 10 closest in colour" in svg
    assert len(set(re.findall(r">uav\d+-uav\d+<", svg))) == 10
    assert "the other 5 pairs" in svg


@pytest.fixture(scope="module")
def twelve_aircraft_log(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("twelve")
    scenario = write_fleet(tmp / "twelve.yaml", list(range(1, 13)), duration_s=1.0)
    log = tmp / "twelve.mcap"
    proc = run_cli(["run", str(scenario), "--out", str(log), "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    return log


def test_twelve_aircraft_figures_draw_without_warnings(twelve_aircraft_log, tmp_path):
    # 66 pairs: the legend ran off the figure and matplotlib warned on the terminal
    pytest.importorskip("matplotlib")
    import re

    svg = _figure_texts(twelve_aircraft_log, tmp_path / "plots")["separation"]
    assert len(set(re.findall(r">uav\d+-uav\d+<", svg))) == 10
    # the two closest pairs of this fleet are named: its neighbours 25 m apart
    assert ">uav1-uav2<" in svg and ">uav10-uav12<" in svg


def test_twelve_aircraft_legends_cover_no_plot(twelve_aircraft_log, tmp_path, monkeypatch):
    # decision.png had a legend of 12 in each of its three rows: each ran over the row below
    # and hid the end of the flight; trajectories.png's covered the outer aircraft's tracks.
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from formation.plot import make_figures, read_flight

    figures, close = [], plt.close
    monkeypatch.setattr(plt, "close", figures.append)  # keep each drawn figure to measure it
    make_figures(read_flight(twelve_aircraft_log), tmp_path / "plots")
    try:
        assert len(figures) == 5
        for fig in figures:
            renderer = fig.canvas.get_renderer()
            whole = fig.bbox
            plots = [ax.get_window_extent(renderer) for ax in fig.axes]
            legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
            legends += fig.legends
            title = fig.axes[0].get_title()
            assert legends or "reference" in title, title
            for legend in legends:
                box = legend.get_window_extent(renderer)
                assert whole.x0 <= box.x0 and box.x1 <= whole.x1 + 1, title
                assert whole.y0 <= box.y0 and box.y1 <= whole.y1 + 1, title
                assert not any(box.overlaps(p) for p in plots), title
    finally:
        for fig in figures:
            close(fig)


def _figure_colours(log: Path, out: Path) -> list[dict[str, str]]:
    """Per figure of ``log`` with a line per aircraft: {uavN: its one colour there}."""
    import matplotlib.colors as mc
    import matplotlib.pyplot as plt

    figures = drawn_figures(log, out)
    per_figure = []
    try:
        for fig in figures:
            title = fig.axes[0].get_title()
            if not any(w in title for w in ("trajectories", "formation error", "observations")):
                continue
            colours = {}
            for ax in fig.axes:
                for line in ax.get_lines():
                    if line.get_label().startswith("uav") and "-" not in line.get_label():
                        colours.setdefault(line.get_label(), set()).add(
                            mc.to_hex(line.get_color()))
            assert all(len(c) == 1 for c in colours.values()), (title, colours)
            per_figure.append({k: c.pop() for k, c in colours.items()})
    finally:
        for fig in figures:
            plt.close(fig)
    assert len(per_figure) == 3
    return per_figure


def _log_colours(log: Path) -> dict[str, str]:
    """{uavN: the colour of its /uavN/fix track in Foxglove's Map panel}."""
    py = check_with_python_reader(log)
    out = {}
    for topic, messages in py.messages.items():
        if topic.endswith("/fix"):
            c = messages[0][1]["color"]
            out[topic.split("/")[1]] = "#" + "".join(f"{round(c[k] * 255):02x}" for k in "rgb")
    return out


def test_a_figure_draws_each_aircraft_in_its_foxglove_colour(tmp_path):
    # The figures coloured aircraft with matplotlib's ten in id order, the log (3D and Map
    # panels) with its own palette in the scenario's order: uav1 was blue in every figure and
    # red in Foxglove, and with the agents listed 3, 1, 2 the two disagreed on every aircraft.
    pytest.importorskip("matplotlib")
    scenario = write_fleet(tmp_path / "shuffled.yaml", [3, 1, 2], duration_s=1.0)
    log = tmp_path / "shuffled.mcap"
    proc = run_cli(["run", str(scenario), "--out", str(log), "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    per_figure = _figure_colours(log, tmp_path / "plots")
    in_log = _log_colours(log)
    assert sorted(in_log) == ["uav1", "uav2", "uav3"]
    assert len(set(in_log.values())) == 3
    for colours in per_figure:
        assert colours == in_log


def test_twelve_aircraft_have_twelve_colours_in_every_figure(twelve_aircraft_log, tmp_path):
    # The figures cycled matplotlib's ten colours: uav11 was drawn in uav1's blue and uav12 in
    # uav2's orange, in the tracks, the formation errors and the decision rows alike; the log
    # cycled its own ten, so in Foxglove uav11 had uav1's red.
    pytest.importorskip("matplotlib")
    import itertools
    import math

    import matplotlib.colors as mc

    per_figure = _figure_colours(twelve_aircraft_log, tmp_path / "plots")
    first = per_figure[0]
    assert sorted(first, key=lambda k: int(k[3:])) == [f"uav{i}" for i in range(1, 13)]
    assert all(f == first for f in per_figure[1:])  # an aircraft keeps its colour
    assert first == _log_colours(twelve_aircraft_log)  # and has it in Foxglove too
    rgb = [mc.to_rgb(c) for c in first.values()]
    assert min(math.dist(a, b) for a, b in itertools.combinations(rgb, 2)) > 0.2


def test_a_log_of_one_tick_draws_each_sample_as_a_point(tmp_path):
    # A line through one sample draws nothing: the formation error, separation, decision and
    # reference figures of a one-tick flight were empty axes under a legend.
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    scenario = write_fleet(tmp_path / "tick.yaml", [1, 2, 3], duration_s=0.01)  # 100 Hz: 1 tick
    log = tmp_path / "tick.mcap"
    proc = run_cli(["run", str(scenario), "--out", str(log), "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    figures = drawn_figures(log, tmp_path / "plots")
    try:
        assert len(figures) == 5
        drawn = 0
        for fig in figures:
            if "trajectories" in fig.axes[0].get_title():
                continue  # each track has its mark at 0 s
            for ax in fig.axes:
                for line in ax.get_lines():
                    x = [v for v in line.get_xdata() if v == v]
                    if len(x) == 1 and line.get_label() != "_nolegend_" \
                            and not line.get_label().startswith("eps"):
                        assert line.get_marker() not in ("None", "", " ", None), \
                            (fig.axes[0].get_title(), line.get_label())
                        drawn += 1
        # 3 formation errors, 3 pairs, 3 x 3 decision rows, the global state, speed, heading
        assert drawn >= 3 + 3 + 9 + 1 + 2, drawn
    finally:
        for fig in figures:
            plt.close(fig)

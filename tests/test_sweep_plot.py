"""``formation plot SWEEP``: a real sweep's runs drawn from its sweep.json, checked against the
table read independently (the csv module on sweep.csv); bad input is one line and exit 2 with
nothing written."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import yaml

from conftest import REPO, SCENARIOS, run_cli
from formation import sweepplot

SCENARIO = SCENARIOS / "sine_pid.yaml"
# agent 1 starts with its engine failed: from 5 m it hits the ground (aircraft_lost), from
# 100 m it glides through the 4 s; GPS noise makes the two seeds differ
LOST_GRID = ["--seeds", "2", "--set", "duration_s=4", "--set", "sensors.gps.sigma_m=1.5",
             "--set", "faults=[{type: engine_failure, agent: 1, start_s: 0}]",
             "--set", "agents.0.initial.altitude_m=5,100", "--no-progress"]


def _sweep(out: Path, *args: str) -> Path:
    proc = run_cli(["sweep", str(SCENARIO), *args, "--out", str(out)])
    assert proc.returncode in (0, 1), proc.stderr   # 1: a run lost an aircraft
    return out


@pytest.fixture(scope="module")
def grid_sweep(tmp_path_factory) -> Path:
    return _sweep(tmp_path_factory.mktemp("sweepplot") / "grid", *LOST_GRID)


def _csv_rows(out: Path) -> list[dict]:
    with open(out / "sweep.csv", newline="") as f:
        return list(csv.DictReader(f))


def _not_blank(png: Path) -> None:
    import matplotlib.image as mpimg
    import numpy as np

    img = mpimg.imread(png)
    assert img.shape[0] >= 400 and img.shape[1] >= 500, (png.name, img.shape)
    assert float(np.std(img[..., :3])) > 0.02, f"{png.name} looks blank"


def test_a_grid_gets_three_figures_in_its_folder(grid_sweep) -> None:
    proc = run_cli(["plot", str(grid_sweep), "--svg"])
    assert proc.returncode == 0, proc.stderr
    out = grid_sweep / "plots"
    assert proc.stdout.strip() == f"6 figures of 4 runs in {out}"
    for stem in sweepplot.FIGURES:
        _not_blank(out / f"{stem}.png")
        assert "<svg" in (out / f"{stem}.svg").read_text()


def test_the_runs_drawn_are_the_tables_rows(grid_sweep) -> None:
    rows = _csv_rows(grid_sweep)
    data = sweepplot.read_sweep(grid_sweep / "sweep.json")
    assert data.varying == ["agents.0.initial.altitude_m"] and data.seeds == 2
    assert [s.parameters for s in data.sets] == [{"agents.0.initial.altitude_m": 5},
                                                 {"agents.0.initial.altitude_m": 100}]
    for s in data.sets:
        mine = [r for r in rows if float(r["set.agents.0.initial.altitude_m"]) ==
                s.parameters["agents.0.initial.altitude_m"]]
        assert s.runs == len(mine) == 2
        assert s.statuses == Counter(r["status"] for r in mine)
        for col in ("min_separation_m", "steady_state_error_m"):
            assert s.values[col] == [float(r[col]) for r in mine if r[col]], col
        assert s.never.get("join_time_s", 0) == sum(r["join_time_s"] == "" for r in mine)
        assert len(s.values["join_time_s"]) + s.never.get("join_time_s", 0) == 2
    # the margins each set flew, from the scenario file itself
    margins = yaml.safe_load(SCENARIO.read_text())["formation"]["margins"]
    assert [s.margins_m for s in data.sets] == [margins, margins]
    # the grounded set lost an aircraft in both runs, the other completed both
    assert data.sets[0].statuses == {"aircraft_lost": 2}
    assert data.sets[1].statuses == {"completed": 2}
    # one parameter, numbers: drawn at its values, on a linear axis (5 to 100 is < 100x)
    assert sweepplot.numeric_axis(data) == [5.0, 100.0]
    assert sweepplot.axis_scale([5.0, 100.0]) == "linear"
    assert sweepplot.axis_scale([0.1, 1.0, 10.0]) == "log"
    assert sweepplot.axis_scale([-1.0, 1000.0]) == "linear"


def test_cut_short_runs_are_counted_but_not_drawn(grid_sweep, tmp_path) -> None:
    doc = json.loads((grid_sweep / "sweep.json").read_text())
    completed = [r for r in doc["rows"] if r["status"] == "completed"]
    # as the sweep writes them: a controller that failed at 1 s, a separation of one
    # aircraft left (inf, written as a string: strict JSON has no Infinity)
    completed[0].update(status="controller_failed", join_time_s=None)
    completed[1]["min_separation_m"] = "inf"
    (tmp_path / "sweep.json").write_text(json.dumps(doc))
    data = sweepplot.read_sweep(tmp_path)
    s = data.sets[1]
    assert s.statuses == {"controller_failed": 1, "completed": 1}
    assert s.values["min_separation_m"] == []          # one cut short, one infinite
    assert s.values["steady_state_error_m"] == [completed[1]["steady_state_error_m"]]
    # the failed run's missing join time is no "never": it did not fly to the end
    assert s.never.get("join_time_s", 0) == (completed[1]["join_time_s"] is None)
    assert len(sweepplot.make_figures(data, tmp_path / "figs")) == 3


def test_the_median_counts_never_as_later_than_any() -> None:
    s = sweepplot.RunSet({}, values={"join_time_s": [7.0]}, never={"join_time_s": 2})
    assert sweepplot.set_median(s, "join_time_s") is None
    s.values["join_time_s"] = [5.0, 7.0, 9.0]
    assert sweepplot.set_median(s, "join_time_s") == 9.0    # 5, 7, 9, never, never
    s.never["join_time_s"] = 1
    assert sweepplot.set_median(s, "join_time_s") == 8.0    # 5, 7, 9, never
    assert sweepplot.set_median(sweepplot.RunSet({}), "join_time_s") is None


def test_a_seeds_only_sweep_gets_no_per_set_figure(tmp_path) -> None:
    out = _sweep(tmp_path / "seeds", "--seeds", "2", "--set", "duration_s=2",
                 "--set", "sensors.gps.sigma_m=1.5", "--no-progress")
    proc = run_cli(["plot", str(out / "sweep.json"), "--out", str(tmp_path / "figs")])
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == \
        ["sweep_distributions.png", "sweep_outcomes.png"]
    data = sweepplot.read_sweep(out)
    assert data.varying == [] and [s.label() for s in data.sets] == ["all runs"]
    assert data.sets[0].runs == 2


def test_set_labels_name_parameters_by_their_shortest_distinct_end() -> None:
    assert sweepplot.short_names(["sensors.gps.sigma_m", "radio.loss_probability"]) == \
        {"sensors.gps.sigma_m": "sigma_m", "radio.loss_probability": "loss_probability"}
    assert sweepplot.short_names(["agents.0.gains.kp", "agents.1.gains.kp"]) == \
        {"agents.0.gains.kp": "0.gains.kp", "agents.1.gains.kp": "1.gains.kp"}
    # a path that is the end of another keeps the other's longer name apart
    assert sweepplot.short_names(["kp", "gains.kp"]) == {"kp": "kp", "gains.kp": "gains.kp"}
    s = sweepplot.RunSet({"sensors.gps.sigma_m": 0.5, "faults": [{"type": "x"}]})
    assert s.label() == 'sigma_m=0.5, faults=[{"type": "x"}]'


@pytest.mark.parametrize("make, expected", [
    (lambda d: d.mkdir(), "is a directory without sweep.json: not a flight's log"),
    (lambda d: (d.mkdir(), (d / "sweep.json").write_text('{"sweep": {},\n "rows": [')),
     "sweep.json:2: not a sweep.json: Expecting value"),
    (lambda d: (d.mkdir(), (d / "sweep.json").write_text('{"rows": []}')),
     "not a sweep.json (no 'sweep' and 'rows'"),
    (lambda d: (d.mkdir(), (d / "sweep.json").write_text('{"sweep": {}, "rows": []}')),
     "rows: holds no runs to plot"),
    (lambda d: (d.mkdir(), (d / "sweep.json").write_bytes(b"\xff\xfe\x00")),
     "not a sweep.json (not UTF-8 text)"),
])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, make, expected) -> None:
    folder = tmp_path / "sweep"
    make(folder)
    before = sorted(p.name for p in folder.iterdir())
    proc = run_cli(["plot", str(folder)])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert sorted(p.name for p in folder.iterdir()) == before     # no plots/ made


def test_an_out_that_is_a_file_is_refused_before_reading(grid_sweep, tmp_path) -> None:
    target = tmp_path / "taken"
    target.write_text("mine")
    proc = run_cli(["plot", str(grid_sweep), "--out", str(target)])
    assert proc.returncode == 2 and "--out exists and is not a directory" in proc.stderr
    assert target.read_text() == "mine"


def test_plotting_a_sweep_never_imports_the_simulator(grid_sweep, tmp_path) -> None:
    code = ("import sys, argparse, pathlib; from formation import plot; "
            f"plot.execute(argparse.Namespace(log=pathlib.Path({str(grid_sweep)!r}), "
            f"out=pathlib.Path({str(tmp_path / 'o')!r}), svg=False)); "
            "bad = [m for m in sys.modules if m == 'jsbsim' or m.startswith(("
            "'formation.orchestrator', 'formation.fdm', 'formation.log', 'foxglove'))]; "
            "assert not bad, bad")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert len(list((tmp_path / "o").glob("*.png"))) == 3


def test_each_set_is_drawn_against_its_own_margins(grid_sweep, tmp_path) -> None:
    """A grid over eps_p (a near-miss study): sweep.json lists the margins per set in grid
    order, and each set's runs are read against their own."""
    doc = json.loads((grid_sweep / "sweep.json").read_text())
    assert len(doc["sweep"]["margins_m"]) == 2     # one per parameter set
    doc["sweep"]["margins_m"][1] = {**doc["sweep"]["margins_m"][1], "eps_p_m": 40.0}
    (tmp_path / "sweep.json").write_text(json.dumps(doc))
    data = sweepplot.read_sweep(tmp_path)
    assert [s.margins_m["eps_p_m"] for s in data.sets] == [10.0, 40.0]
    # a sweep.json from before the margins were recorded is drawn without them
    del doc["sweep"]["margins_m"]
    (tmp_path / "sweep.json").write_text(json.dumps(doc))
    assert [s.margins_m for s in sweepplot.read_sweep(tmp_path).sets] == [{}, {}]


def _edited(grid_sweep: Path, folder: Path, edit) -> Path:
    doc = json.loads((grid_sweep / "sweep.json").read_text())
    edit(doc)
    folder.mkdir()
    (folder / "sweep.json").write_text(json.dumps(doc))
    return folder


@pytest.mark.parametrize("edit, expected", [
    (lambda d: d["rows"][0].__setitem__("run", "0"), "rows: a row without its run number"),
    (lambda d: d["rows"][0].__setitem__("run", None), "rows: a row without its run number"),
    (lambda d: d["sweep"].__setitem__("parameters", [{"values": [1, 2]}]),
     "sweep.parameters: not a list"),
    (lambda d: d["sweep"]["parameters"][-1].__setitem__("values", 5),
     "sweep.parameters: not a list"),
    (lambda d: d["sweep"].__setitem__("parameters", 5), "sweep.parameters: not a list"),
])
def test_a_hand_edited_sweep_json_is_one_line(grid_sweep, tmp_path, edit, expected) -> None:
    # each was a traceback (TypeError in the rows' sort, KeyError, len() of a number)
    folder = _edited(grid_sweep, tmp_path / "edited", edit)
    proc = run_cli(["plot", str(folder)])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and "Traceback" not in proc.stderr, lines
    assert sorted(p.name for p in folder.iterdir()) == ["sweep.json"]


def _set_value(value):
    def edit(doc: dict) -> None:
        path = doc["sweep"]["parameters"][-1]["path"]
        for row in doc["rows"][:2]:
            row[f"set.{path}"] = value
    return edit


@pytest.mark.parametrize("value", [r"$\frac{$", "$x^$"])
def test_odd_set_values_are_drawn(grid_sweep, tmp_path, value) -> None:
    # a string value with $ was parsed as mathtext (a traceback from matplotlib's parser)
    folder = _edited(grid_sweep, tmp_path / "edited", _set_value(value))
    proc = run_cli(["plot", str(folder)])
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(list((folder / "plots").glob("*.png"))) == 3


def test_a_sweep_of_runs_all_failed_is_drawn_without_warnings(tmp_path) -> None:
    # every run is status error (a controller that cannot be built in a worker), none has a
    # value, and matplotlib warned on stderr of a legend with nothing in it
    from job_support import FAILS_IN_A_WORKER, scenario_failing_in_workers

    out = tmp_path / "failed"
    scenario = scenario_failing_in_workers(tmp_path, SCENARIO)
    proc = run_cli(["sweep", str(scenario), "--seeds", "2", "--set", "duration_s=1",
                    "--set", f"agents.0.controller={FAILS_IN_A_WORKER}", "--no-progress",
                    "--out", str(out)])
    assert proc.returncode == 1, proc.stderr
    proc = run_cli(["plot", str(out)])
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    figures = sorted(p.name for p in (out / "plots").iterdir())
    assert figures == ["sweep_distributions.png", "sweep_outcomes.png"]


def test_many_sets_put_their_legends_below_the_panels(grid_sweep, tmp_path) -> None:
    """Nine parameter sets: a legend over the panel covered its lines; below, it covers none."""
    import matplotlib.pyplot as plt

    doc = json.loads((grid_sweep / "sweep.json").read_text())
    rows = doc["rows"]
    doc["rows"] = [{**rows[i % len(rows)], "run": i, "seed": 1,
                    "set.agents.0.initial.altitude_m": 100 + i} for i in range(9)]
    doc["sweep"].update(seeds=[1], parameters=[{"path": "agents.0.initial.altitude_m",
                                                "values": [100 + i for i in range(9)]}])
    (tmp_path / "sweep.json").write_text(json.dumps(doc))
    data = sweepplot.read_sweep(tmp_path)
    assert len(data.sets) == 9
    figures, close = [], plt.close
    plt.close = figures.append   # keep each drawn figure to look at it
    try:
        sweepplot.make_figures(data, tmp_path / "figs")
    finally:
        plt.close = close
    distributions = figures[1]
    assert distributions.get_suptitle().endswith("9 runs, 1 seed, 9 parameter sets")
    distributions.canvas.draw()
    for ax in distributions.axes:
        legend = ax.get_legend()
        assert legend is not None
        assert legend.get_window_extent().y1 < ax.get_window_extent().y0   # under the axes
    for fig in figures:
        plt.close(fig)

"""The refusal of a formation point below the airframe's floor (orchestrator._lowest_point)
follows the timeline FormationGeometry flies: changes at the tick that applies them, all of a
tick's at once, none after the last tick."""

from __future__ import annotations

import json
import pathlib

from formation.cli import main

REPO = pathlib.Path(__file__).resolve().parents[1]
# ranger_ex's floor is 30 m; sine_pid's reference is at 100 m
_AGENT2 = "    - {agent: 2, main_m: [15.0, 0.0, 0.0], alt_m: [15.0, 0.0, 0.0]}"


def _scenario(tmp_path, changes: list[str], duration_s: float = 100.0) -> tuple[pathlib.Path, str]:
    text = (REPO / "scenarios" / "sine_pid.yaml").read_text()
    assert _AGENT2 in text and "\nduration_s: 100\n" in text
    text = text.replace("\nduration_s: 100\n", f"\nduration_s: {duration_s}\n")
    text = text.replace("\nagents:", "\n  changes:\n" + "\n".join(changes) + "\nagents:", 1)
    path = tmp_path / "changes.yaml"
    path.write_text(text)
    return path, text


def test_two_changes_between_two_ticks_fly_only_the_second(tmp_path, capsys):
    # at 100 Hz both apply at the 2.01 s tick: the point 75 m down (25 m, under the floor) of
    # the first is never flown, and the run was refused for it ("at t = 2.004 s")
    path, _ = _scenario(tmp_path, [
        "    - {at_s: 2.004, agent: 2, main_m: [15.0, 0.0, 75.0]}",
        "    - {at_s: 2.006, agent: 2, main_m: [15.0, 0.0, 0.0]}"])
    assert main(["validate", str(path)]) == 0, capsys.readouterr().err
    summary = tmp_path / "s.json"
    assert main(["run", str(path), "--no-log", "--no-progress", "--duration", "2.5",
                 "--summary", str(summary)]) == 0, capsys.readouterr().err
    changes = [e["time_s"] for e in json.loads(summary.read_text())["events"]
               if e["name"] == "formation_change"]
    assert changes == [2.01, 2.01]


def test_a_change_between_ticks_is_refused_at_the_tick_that_flies_it(tmp_path, capsys):
    path, text = _scenario(tmp_path, ["    - {at_s: 2.004, agent: 2, main_m: [15.0, 0.0, 75.0]}"])
    assert main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert "goes down to 25 m at t = 2.01 s" in err, err


def test_a_change_after_the_last_tick_is_not_refused(tmp_path, capsys):
    # a 10 s run at 100 Hz flies its last tick at 9.99 s: a change at 9.995 s (or 10 s) never
    # happens, as the run warns, and was refused as if the point were flown
    for at_s in ("9.995", "10.0"):
        path, _ = _scenario(tmp_path, [f"    - {{at_s: {at_s}, agent: 2, main_m: [15.0, 0.0, 75.0]}}"],
                            duration_s=10.0)
        assert main(["validate", str(path)]) == 0, capsys.readouterr().err
        err = capsys.readouterr().err
        assert "never happens" in err, err


def test_a_descent_reaching_the_floor_after_the_last_tick_is_not_refused(tmp_path, capsys):
    # the reference descends to 40 m at 10 s and the point is 10.05 m below it: 29.95 m at
    # 10 s, never flown; 30.07 m at the last tick (9.99 s), above the floor
    path, text = _scenario(tmp_path, ["    - {at_s: 0.0, agent: 2, main_m: [15.0, 0.0, 10.05]}"],
                           duration_s=10.0)
    path.write_text(text.replace(
        "  altitude_m: 100.0\nformation:",
        "  altitude_m: {type: piecewise_linear, points: [[0.0, 100.0], [10.0, 40.0]]}\nformation:"))
    assert main(["validate", str(path)]) == 0, capsys.readouterr().err
    # a 10.2 m offset reaches 29.92 m at 9.99 s, which is flown: refused
    path.write_text(path.read_text().replace("10.05]}", "10.2]}"))
    assert main(["validate", str(path)]) == 2
    assert "at t = 9.99 s" in capsys.readouterr().err


def test_points_no_controller_flies_to_are_held_at_no_floor(tmp_path, capsys):
    # the tracking controllers command the main point's altitude and only observe the
    # alternative; a decpomdp agent flies the reference's altitude whatever its offset says:
    # both were refused as "held at the floor" for a point 75 m down (25 m)
    pid = (REPO / "scenarios" / "sine_pid.yaml").read_text()
    alt_down = tmp_path / "alt_down.yaml"
    alt_down.write_text(pid.replace(_AGENT2, _AGENT2.replace("alt_m: [15.0, 0.0, 0.0]",
                                                             "alt_m: [15.0, 0.0, 75.0]")))
    assert main(["validate", str(alt_down)]) == 0, capsys.readouterr().err
    main_down = tmp_path / "main_down.yaml"
    main_down.write_text(pid.replace(_AGENT2, _AGENT2.replace("main_m: [15.0, 0.0, 0.0]",
                                                              "main_m: [15.0, 0.0, 75.0]")))
    assert main(["validate", str(main_down)]) == 2
    assert "formation.offsets[1].main_m" in capsys.readouterr().err
    detached = (REPO / "scenarios" / "sine_detached.yaml").read_text()
    line = "    - {agent: 2, main_m: [15.0, 0.0, 0.0]}"
    assert line in detached
    path = tmp_path / "detached_down.yaml"
    path.write_text(detached.replace(line, line.replace("0.0, 0.0]", "0.0, 75.0]")).replace(
        "policy: policies/", f"policy: {REPO / 'scenarios' / 'policies'}/"))
    assert main(["validate", str(path)]) == 0, capsys.readouterr().err

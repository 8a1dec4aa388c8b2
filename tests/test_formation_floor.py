"""The refusal of a formation point below the airframe's floor (orchestrator._lowest_point):
an offset or a change that puts a flown point under it is refused at its line, following the
timeline FormationGeometry flies (changes at the tick that applies them, all of a tick's at
once, none after the last tick)."""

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


def _refused_at(capsys, scenario: pathlib.Path, text: str, line_text: str, field: str) -> str:
    """validate's one-line refusal (exit 2) at ``line_text``'s line and ``field``."""
    assert main(["validate", str(scenario)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    line = text.splitlines().index(line_text) + 1
    assert f"{scenario}:{line}: {field}:" in err, err
    return err


def test_a_formation_point_offset_below_the_floor_is_refused(tmp_path, capsys):
    # ranger_ex's floor is 30 m: a point 75 m below a reference at 100 m was flown at 30 m
    scenario = tmp_path / "low_point.yaml"
    low = _AGENT2.replace("main_m: [15.0, 0.0, 0.0]", "main_m: [15.0, 0.0, 75.0]")
    text = (REPO / "scenarios" / "sine_pid.yaml").read_text().replace(_AGENT2, low)
    scenario.write_text(text)
    err = _refused_at(capsys, scenario, text, low, "formation.offsets[1].main_m")
    assert "agent 2's formation point, 75 m below the reference, goes down to 25 m at t = 0 s" \
        in err, err
    out = tmp_path / "run.mcap"
    assert main(["run", str(scenario), "--out", str(out), "--no-progress"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert not out.exists()
    # 65 m below keeps it at the floor's 35 m: flown as written
    scenario.write_text(text.replace(low, low.replace("75.0", "65.0")))
    assert main(["validate", str(scenario)]) == 0


def test_a_formation_change_below_the_floor_while_the_reference_descends_is_refused(
        tmp_path, capsys):
    # the point is 40 m down from 20 s on, and the reference descends to 60 m by 30 s: the
    # point would reach 20 m, under the floor, from a change line that alone looks harmless
    scenario = tmp_path / "low_change.yaml"
    text = (REPO / "scenarios" / "sine_pid.yaml").read_text().replace(
        "  altitude_m: 100.0\nformation:",
        "  altitude_m: {type: piecewise_linear, points: [[0.0, 100.0], [25.0, 100.0], "
        "[30.0, 60.0]]}\nformation:")
    change = "    - {at_s: 20.0, agent: 3, main_m: [-15.0, 15.0, 40.0]}"
    text = text.replace("\nagents:", "\n  changes:\n" + change + "\nagents:", 1)
    scenario.write_text(text)
    err = _refused_at(capsys, scenario, text, change, "formation.changes[0].main_m")
    assert "agent 3's formation point, 40 m below the reference, goes down to 20 m at t = 30 s" \
        in err, err
    # the same change after the descent is over is fine: 60 - 25 = 35 m
    scenario.write_text(text.replace("40.0]}", "25.0]}"))
    assert main(["validate", str(scenario)]) == 0, capsys.readouterr().err

"""Scenario warnings: a radio fault window that holds no radio broadcast is named as changing
nothing (and does change nothing when flown); a radio that cannot work as meant, and rates
that decimate a log channel unevenly, are named too."""

from __future__ import annotations

import json
import pathlib

from formation.cli import main

REPO = pathlib.Path(__file__).resolve().parents[1]
_FAULT = "  - {type: radio_silent, agent: 2, start_s: 40.0, end_s: 60.0}"


def _variant(tmp_path, name: str, window: str | None, radio_hz: int) -> pathlib.Path:
    text = (REPO / "scenarios" / "fault_radio_loss.yaml").read_text()
    assert _FAULT in text and "radio_hz: 10," in text
    text = text.replace("radio_hz: 10,", f"radio_hz: {radio_hz},").replace(
        "policy: policies/", f"policy: {REPO}/scenarios/policies/")
    text = text.replace(_FAULT, "  - {type: radio_silent, agent: 2, " + window + "}"
                        if window else "  []").replace("faults:\n  []", "faults: []")
    path = tmp_path / f"{name}.yaml"
    path.write_text(text)
    return path


def _fly(path: pathlib.Path, capsys) -> dict:
    out = path.with_suffix(".json")
    assert main(["run", str(path), "--no-log", "--no-progress", "--duration", "2.5",
                 "--summary", str(out)]) == 0, capsys.readouterr().err
    s = json.loads(out.read_text())
    return {k: s[k] for k in ("radio", "per_agent", "min_separation_m")}


def test_a_window_between_two_outer_ticks_is_named_as_changing_nothing(tmp_path, capsys):
    # 2.003 to 2.007 s holds no tick at 100 Hz: both events act at the 2.01 s tick, the
    # window opening and closing before anything is sent. Named at 10 Hz already when the
    # window held a tick (2.03 to 2.07 s), not when it held none.
    for radio_hz in (10, 100):
        idle = _variant(tmp_path, f"idle{radio_hz}", "start_s: 2.003, end_s: 2.007", radio_hz)
        capsys.readouterr()
        assert main(["validate", str(idle)]) == 0
        err = capsys.readouterr().err
        assert "faults[0].start_s: warning: radio_silent for agent 2 from 2.003 s to 2.007 s " \
               "falls between two radio broadcasts" in err and "changes nothing" in err, err
    # at 100 Hz every tick broadcasts, and flying it changes nothing
    quiet = _fly(_variant(tmp_path, "none", None, 100), capsys)
    assert _fly(idle, capsys) == quiet
    # where a window holding the 2.01 s tick does, and is not named
    holding = _variant(tmp_path, "holding", "start_s: 2.003, end_s: 2.011", 100)
    capsys.readouterr()
    assert main(["validate", str(holding)]) == 0
    assert "warning" not in capsys.readouterr().err
    assert _fly(holding, capsys)["radio"]["sent"] == quiet["radio"]["sent"] - 1


def test_a_radio_that_cannot_work_as_meant_is_named_and_flies_as_named(tmp_path, capsys):
    # latency_s 500 in a 2.5 s run, stale_after_s shorter than the radio period: both
    # validated and flew without a word
    scenario = str(REPO / "scenarios" / "sine_pid.yaml")
    capsys.readouterr()
    assert main(["validate", scenario, "--duration", "2.5", "--set", "radio.latency_s=500",
                 "--set", "radio.stale_after_s=0.05"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert [line.split(": warning: ")[0].split(": ", 1)[1] for line in err] == [
        "radio.latency_s", "radio.stale_after_s"], err
    assert "no packet is ever delivered" in err[0] and "known for part of every" in err[1]
    assert main(["validate", scenario]) == 0
    assert "warning" not in capsys.readouterr().err
    # what the warning says is what the run does: nothing received
    out = tmp_path / "s.json"
    assert main(["run", scenario, "--no-log", "--no-progress", "--duration", "2.5",
                 "--set", "radio.latency_s=500", "--summary", str(out)]) == 0
    s = json.loads(out.read_text())
    assert s["radio"]["sent"] > 0
    assert all(a["radio_packets_received"] == 0 for a in s["per_agent"].values()), s["per_agent"]


def test_rates_that_decimate_unevenly_are_named_with_the_gaps_the_log_has(tmp_path, capsys):
    # scene_hz 20 at log_hz 50 validated and logged /scene 0.04 and 0.06 s apart in turn
    # (the docs said "20 Hz"); the 10 Hz fixes at log_hz 25 came 0.08 and 0.12 s apart
    from mcap.reader import make_reader

    scenario = str(REPO / "scenarios" / "sine_pid.yaml")
    capsys.readouterr()
    assert main(["validate", scenario, "--set", "rates.scene_hz=20"]) == 0
    err = capsys.readouterr().err
    assert "rates.scene_hz: warning: /fleet/state (20 Hz) at log_hz 50 and scene_hz 20: " \
           "0.04 and 0.06 s apart" in err, err
    assert "/scene" not in err  # held to 10 Hz, which 50 Hz spaces evenly
    out = tmp_path / "r.mcap"
    assert main(["run", scenario, "--no-progress", "--duration", "1", "--set",
                 "rates.log_hz=25", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "rates.log_hz: warning: /uavN/fix (10 Hz) at log_hz 25 and scene_hz 10: 0.08 and " \
           "0.12 s apart" in err, err
    with open(out, "rb") as f:
        times = [m.log_time for _, ch, m in make_reader(f).iter_messages(topics=["/uav1/fix"])]
    gaps = sorted({round((b - a) / 1e9, 6) for a, b in zip(times, times[1:])})
    assert gaps == [0.08, 0.12], gaps
    # shipped rates: no warning
    assert main(["validate", scenario]) == 0
    assert "warning" not in capsys.readouterr().err


def test_faults_on_an_agent_already_removed_are_named_and_fly_as_named(tmp_path, capsys):
    """agent_removed takes agent 2 out at 1 s; a radio_silent, a gps_degraded and an
    engine_failure on it later were logged as "already lost: no effect" by the run, and
    validate said ok. Each is now named, and an earlier one (and another agent's) is not; the
    summary says they had no effect."""
    text = (REPO / "scenarios" / "sine_pid.yaml").read_text().replace("duration_s: 100",
                                                                     "duration_s: 3")
    text += ("faults:\n"
             "  - {type: gps_degraded, agent: 2, start_s: 0.5, end_s: 2.5, sigma_m: 5.0}\n"
             "  - {type: agent_removed, agent: 2, start_s: 1.0}\n"
             "  - {type: radio_silent, agent: 2, start_s: 1.5, end_s: 2.0}\n"
             "  - {type: engine_failure, agent: 2, start_s: 2.0}\n"
             "  - {type: radio_silent, agent: 3, start_s: 1.5, end_s: 2.0}\n"
             "termination: {continue_on_aircraft_loss: true}\n")
    path = tmp_path / "removed.yaml"
    path.write_text(text)
    lines = text.splitlines()
    capsys.readouterr()
    assert main(["validate", str(path)]) == 0
    err = capsys.readouterr().err.splitlines()
    expected = [f"{path}:{lines.index(lines[-4 + k]) + 1}: faults[{k + 2}].start_s: warning: "
                f"{kind} for agent 2 at {at} s comes after the agent_removed of faults[1] took "
                f"it out at 1 s: it changes nothing"
                for k, (kind, at) in enumerate((("radio_silent", "1.5"),
                                                ("engine_failure", "2")))]
    assert err == expected, err
    out = tmp_path / "removed.json"
    assert main(["run", str(path), "--no-log", "--no-progress", "--summary", str(out)]) == 0
    assert capsys.readouterr().err.splitlines() == expected
    events = json.loads(out.read_text())["events"]
    void = [e for e in events if e["message"].endswith("already lost: no effect")]
    assert sorted({e["fault"] for e in void}) == [0, 2, 3]   # fault 0's end, 2 and 3 whole

"""What a flight reports when faults overlap, aircraft are lost, or times sit on boundaries:
short real flights of the shipped scenarios with faults added, checked through the summary
and the MCAP log."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from mcap.reader import make_reader

from conftest import SCENARIOS, run_cli
from formation.foxglove_pb import DoubleRecordDecoder


def _variant(tmp_path: Path, base: str, name: str, *, replace: tuple = (),
             append: str = "") -> Path:
    text = (SCENARIOS / f"{base}.yaml").read_text()
    for old, new in replace:
        assert old in text, old
        text = text.replace(old, new)
    text += append
    # policy paths are relative to the scenario file: point them at the shipped policies
    text = re.sub(r"policy: (\S+)", lambda m: f"policy: {SCENARIOS / m.group(1)}", text)
    path = tmp_path / f"{name}.yaml"
    path.write_text(text)
    return path


def _fly(scenario: Path, *, log: bool = False, expect_rc: int = 0) -> dict:
    summary = scenario.with_suffix(".json")
    args = ["run", str(scenario), "--no-progress", "--summary", str(summary)]
    args += ["--out", str(scenario.with_suffix(".mcap"))] if log else ["--no-log"]
    proc = run_cli(args)
    assert proc.returncode == expect_rc, proc.stderr
    return json.loads(summary.read_text())


def _state_series(mcap: Path, topic: str, field: str) -> list[tuple[float, float]]:
    out = []
    with open(mcap, "rb") as f:
        dec = None
        for schema, _, msg in make_reader(f).iter_messages(topics=[topic], log_time_order=True):
            dec = dec or DoubleRecordDecoder(schema.name, schema.data)
            d = dec.decode(msg.data)
            out.append((d["time_s"], d[field]))
    return out


SHORT = ("duration_s: 100", "duration_s: 30")


def test_a_window_nested_in_another_does_not_end_it(tmp_path: Path) -> None:
    """Two radio_silent windows on agent 2, 5-25 s and 10-15 s: it is silent from 5 to 25 s,
    exactly as with the outer window alone (the inner one's end used to end the silence)."""
    outer = "  - {type: radio_silent, agent: 2, start_s: 5.0, end_s: 25.0}\n"
    one = _fly(_variant(tmp_path, "sine_hybrid", "one", replace=(SHORT,),
                        append="faults:\n" + outer))
    nested = _fly(_variant(tmp_path, "sine_hybrid", "nested", replace=(SHORT,), append=(
        "faults:\n" + outer + "  - {type: radio_silent, agent: 2, start_s: 10.0, end_s: 15.0}\n")))
    # 30 s at 10 Hz from two peers, silent for 20 s: 2 x 10 x 10 packets
    assert one["per_agent"]["2"]["radio_packets_received"] == 200
    assert nested["per_agent"]["2"]["radio_packets_received"] == 200
    assert nested["radio"] == one["radio"]


def test_nested_lossy_windows_keep_the_strongest_loss(tmp_path: Path) -> None:
    """radio_lossy 1.0 over 5-25 s with a 0.5 window inside (10-15 s): agent 2 hears nothing
    over the whole 20 s, as with the 1.0 window alone."""
    outer = "  - {type: radio_lossy, agent: 2, start_s: 5.0, end_s: 25.0, loss_probability: 1.0}\n"
    one = _fly(_variant(tmp_path, "sine_hybrid", "one", replace=(SHORT,),
                        append="faults:\n" + outer))
    nested = _fly(_variant(tmp_path, "sine_hybrid", "nested", replace=(SHORT,), append=(
        "faults:\n" + outer + "  - {type: radio_lossy, agent: 2, start_s: 10.0, end_s: 15.0, "
        "loss_probability: 0.5}\n")))
    assert one["per_agent"]["2"]["radio_packets_received"] == 200
    assert nested["per_agent"]["2"]["radio_packets_received"] == 200


def test_overlapping_gps_degraded_windows(tmp_path: Path) -> None:
    """gps_degraded (sigma 15 m) on agent 1 over 5-25 s and 10-15 s, on a noise-free GPS: the
    fix stays noisy until 25 s (it used to be exact again from 15 s) and is exact after."""
    path = _variant(tmp_path, "sine_hybrid", "gps", replace=(SHORT,), append=(
        "faults:\n"
        "  - {type: gps_degraded, agent: 1, start_s: 5.0, end_s: 25.0, sigma_m: 15.0}\n"
        "  - {type: gps_degraded, agent: 1, start_s: 10.0, end_s: 15.0, sigma_m: 15.0}\n"))
    _fly(path, log=True)
    err = _state_series(path.with_suffix(".mcap"), "/uav1/state", "gps_error_m")
    assert max(e for t, e in err if t < 5.0) < 1e-6
    assert max(e for t, e in err if 16.0 <= t < 24.9) > 5.0
    assert max(e for t, e in err if t >= 25.1) < 1e-6


def test_a_loss_does_not_complete_the_join(tmp_path: Path) -> None:
    """Agent 3's engine fails at t = 0: it glides down without ever reaching its point and hits
    the ground. The others fly on; every agent was never within eps_d of its point at once, so
    there is no join time (the crash instant used to be reported as the join)."""
    path = _variant(tmp_path, "fault_engine_failure", "engine0", replace=(
        ("agent: 3, start_s: 50.0", "agent: 3, start_s: 0.0"), ("duration_s: 100", "duration_s: 40")))
    s = _fly(path)
    assert s["status"] == "completed"
    lost = s["per_agent"]["3"]["lost"]
    assert lost is not None and lost["cause"] == "ground_contact"
    assert s["join_time_s"] is None
    # the loss time as the event gives it (it was k * dt + dt's rounding noise)
    lost_events = [e["time_s"] for e in s["events"] if e["name"] == "aircraft_lost"]
    assert lost_events == [lost["time_s"]]


def test_a_loss_after_the_join_keeps_it(tmp_path: Path) -> None:
    """Removal of agent 3 at 20 s, after all three joined: the join time is the one of the
    flight without the removal."""
    base = _fly(_variant(tmp_path, "sine_hybrid", "base", replace=(SHORT,)))
    removed = _fly(_variant(tmp_path, "sine_hybrid", "removed", replace=(SHORT,), append=(
        "faults:\n  - {type: agent_removed, agent: 3, start_s: 20.0}\n"
        "termination: {continue_on_aircraft_loss: true}\n")))
    assert base["join_time_s"] is not None and base["join_time_s"] < 20.0
    assert removed["join_time_s"] == base["join_time_s"]
    assert removed["per_agent"]["3"]["lost"] == {"time_s": 20.0, "cause": "removed by scenario"}


def test_a_loss_that_ends_the_run(tmp_path: Path) -> None:
    """Engine failure of agent 3 without continue_on_aircraft_loss: the run ends at its ground
    contact, exit 1, status aircraft_lost; the fleet's figures are the others' (the final
    angles used to include the crashed aircraft's last position: three gaps, not two)."""
    path = _variant(tmp_path, "fault_engine_failure", "ends", replace=(
        ("termination: {continue_on_aircraft_loss: true}",
         "termination: {continue_on_aircraft_loss: false}"),))
    s = _fly(path, expect_rc=1)
    assert s["status"] == "aircraft_lost"
    lost = s["per_agent"]["3"]["lost"]
    assert lost["cause"] == "ground_contact"
    assert s["sim_time_s"] == lost["time_s"]
    assert [e["name"] for e in s["events"]][-2:] == ["aircraft_lost", "end"]
    assert s["steady_state_error_m"] == max(s["per_agent"][a]["steady_state_error_m"]
                                            for a in ("1", "2"))
    gaps = s["final_angular_separations_deg"]
    assert len(gaps) == 2 and abs(sum(gaps) - 360.0) < 1e-6
    assert s["final_min_angular_separation_deg"] == min(gaps)


def test_a_numerical_blow_up_is_a_lost_aircraft_not_a_traceback(tmp_path: Path) -> None:
    """JSBSim integrated at 20 Hz blows up within a second (airspeed 1.9e5 m/s, then 1e27):
    finite, so not "nan", the next tick's radio encoder raised struct.error and the log was
    closed as "crashed". Now the flight ends at once with a status, exit 1, a complete log."""
    scenario = _variant(tmp_path, "sine_pid", "coarse", replace=(
        ("rates: {integration_hz: 500, outer_loop_hz: 100, radio_hz: 10, log_hz: 50, "
         "scene_hz: 10}",
         "rates: {integration_hz: 20, outer_loop_hz: 10, radio_hz: 10, log_hz: 10, "
         "scene_hz: 10}"),))
    summary = _fly(scenario, log=True, expect_rc=1)
    assert summary["status"] == "aircraft_lost"
    lost = [e["message"] for e in summary["events"] if e["name"] == "aircraft_lost"]
    assert lost and all(m.endswith("lost: diverged") for m in lost), summary["events"]
    assert summary["sim_time_s"] < 3.0
    with open(scenario.with_suffix(".mcap"), "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None   # closed and indexed
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert "crashed" not in json.dumps(meta)


def test_a_removal_is_a_loss_under_the_termination_rules(tmp_path: Path) -> None:
    """agent_removed is logged as aircraft_lost, yet it never ended a run: not without
    continue_on_aircraft_loss, nor with one aircraft left (status completed). Now it ends
    the run as any loss does, after the tick in which it came (flown by the others)."""
    ends = _fly(_variant(tmp_path, "sine_pid", "removed", replace=(SHORT,), append=(
        "faults:\n  - {type: agent_removed, agent: 3, start_s: 5.0}\n")), expect_rc=1)
    assert ends["status"] == "aircraft_lost"
    assert ends["per_agent"]["3"]["lost"] == {"time_s": 5.0, "cause": "removed by scenario"}
    assert abs(ends["sim_time_s"] - 5.01) < 1e-9
    # continuing on losses, the run ends when fewer than two aircraft remain
    lone = _fly(_variant(tmp_path, "sine_pid", "two_removed", replace=(SHORT,), append=(
        "faults:\n  - {type: agent_removed, agent: 3, start_s: 5.0}\n"
        "  - {type: agent_removed, agent: 2, start_s: 8.0}\n"
        "termination: {continue_on_aircraft_loss: true}\n")), expect_rc=1)
    assert lone["status"] == "aircraft_lost" and abs(lone["sim_time_s"] - 8.01) < 1e-9
    # and one removal with two left flies on to the end
    on = _fly(_variant(tmp_path, "sine_pid", "one_removed", replace=(SHORT,), append=(
        "faults:\n  - {type: agent_removed, agent: 3, start_s: 5.0}\n"
        "termination: {continue_on_aircraft_loss: true}\n")))
    assert on["status"] == "completed" and on["per_agent"]["3"]["lost"]["time_s"] == 5.0


def test_a_fault_on_an_aircraft_already_gone_says_it_has_no_effect(tmp_path: Path) -> None:
    """The events of a fault due after its aircraft was lost read as if it struck (a
    warning, "starts for agent 3"); they are now information that it changed nothing. A
    fault on an aircraft still flying keeps its warning."""
    s = _fly(_variant(tmp_path, "sine_pid", "late_faults", replace=(SHORT,), append=(
        "faults:\n  - {type: agent_removed, agent: 3, start_s: 2.0}\n"
        "  - {type: radio_silent, agent: 3, start_s: 4.0, end_s: 6.0}\n"
        "  - {type: gps_degraded, agent: 2, start_s: 4.0, end_s: 6.0, sigma_m: 3.0}\n"
        "  - {type: agent_removed, agent: 3, start_s: 7.0}\n"
        "termination: {continue_on_aircraft_loss: true}\n")))
    events = {(e["name"], e["time_s"]): e for e in s["events"]}
    assert events[("fault_agent_removed_start", 2.0)]["level"] == "warning"
    for name, t in (("fault_radio_silent_start", 4.0), ("fault_radio_silent_end", 6.0),
                    ("fault_agent_removed_start", 7.0)):
        e = events[(name, t)]
        assert e["level"] == "info" and e["message"].endswith("already lost: no effect"), e
    for name, t in (("fault_gps_degraded_start", 4.0), ("fault_gps_degraded_end", 6.0)):
        e = events[(name, t)]
        assert e["level"] == "warning" and "no effect" not in e["message"], e
    assert sum(e["name"] == "aircraft_lost" for e in s["events"]) == 1


def test_faults_and_changes_after_the_run_end_are_named_not_dropped(tmp_path: Path) -> None:
    # `run --duration 5` of a fault scenario flew without its fault and without a word
    proc = run_cli(["run", str(SCENARIOS / "fault_engine_failure.yaml"), "--duration", "5",
                    "--no-log", "--no-progress"])
    assert proc.returncode == 0, proc.stderr
    path = SCENARIOS / "fault_engine_failure.yaml"
    line = next(i for i, text in enumerate(path.read_text().splitlines(), 1)
                if "engine_failure, agent: 3" in text)
    assert (f"{path}:{line}: faults[0].start_s: warning: engine_failure at 50 s comes after "
            "the run's last tick (4.99 s of 5 s): it never happens") in proc.stderr.splitlines()
    # a fault on the last tick happens: no warning; one just past it, in the file itself, is
    # named by validate (the run's last tick is at 9.99 s of a 10 s run)
    scenario = _variant(tmp_path, "time_varying_detached", "late",
                        replace=(("duration_s: 300", "duration_s: 10"),),
                        append="faults:\n"
                               "  - {type: gps_dropout, agent: 1, start_s: 9.99, end_s: 20}\n"
                               "  - {type: gps_dropout, agent: 2, start_s: 9.995, end_s: 20}\n")
    proc = run_cli(["validate", str(scenario)])
    assert proc.returncode == 0, proc.stderr
    warnings = proc.stderr.splitlines()
    # the second fault and the three changes at 50 s never happen; the first fault happens
    # and never ends, so a sweep has no recovery from it to score (it scored "never")
    assert len(warnings) == 5, warnings
    assert warnings[0].startswith(f"{scenario}:") and "faults[1].start_s: warning: " \
        "gps_dropout at 9.995 s comes after the run's last tick (9.99 s of 10 s)" in warnings[0]
    assert all("formation.changes[" in w and "at 50 s" in w for w in warnings[1:4])
    assert warnings[4].startswith(f"{scenario}:") and "faults[0].end_s: warning: gps_dropout " \
        "for agent 1 ends at 20 s, after the run's last tick (9.99 s of 10 s): it lasts to " \
        "the end, and no recovery from it is measured" in warnings[4], warnings[4]
    assert "ok" in proc.stdout


def test_aircraft_with_different_controllers_get_state_schemas_of_their_own(tmp_path) -> None:
    # Two definitions under one schema name (the detached controller's internals on uav1-2,
    # PID's, which add orbit_weight, on uav3): Foxglove offers Plot paths by schema name, so
    # one channel's fields were hidden there
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import mcap_check

    scenario = _variant(tmp_path, "sine_detached", "mixed", replace=(
        ("duration_s: 100", "duration_s: 2"),
        ("    controller: *detached\nsensors", "    controller: {type: pid}\nsensors")))
    _fly(scenario, log=True)
    log = scenario.with_suffix(".mcap")
    with open(log, "rb") as f:
        summary = make_reader(f).get_summary()
    by_topic = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    names = {t: by_topic[t].name for t in ("/uav1/state", "/uav2/state", "/uav3/state")}
    assert names["/uav1/state"] == names["/uav2/state"] == "formation.AgentState"
    assert names["/uav3/state"] == "formation.AgentState2"
    definitions = {}
    for schema in summary.schemas.values():
        assert definitions.setdefault(schema.name, schema.data) == schema.data, schema.name
    fields = {t: set(DoubleRecordDecoder(by_topic[t].name, by_topic[t].data).fields.values())
              for t in names}
    assert fields["/uav3/state"] - fields["/uav1/state"] == {"orbit_weight"}
    mcap_check.check_with_node(log)   # what Foxglove reads it with decodes every message


def test_a_radio_fault_between_two_broadcasts_is_named_as_changing_nothing(tmp_path) -> None:
    # agents broadcast at 10 Hz: a radio_silent window from 2.03 to 2.07 s silenced nothing,
    # the run reporting the fault's start and end as if it had
    short = ("duration_s: 100", "duration_s: 3")
    fault = "  - {type: radio_silent, agent: 2, start_s: 40.0, end_s: 60.0}"

    def variant(name: str, window: str, latency: str = "0.0") -> Path:
        return _variant(tmp_path, "fault_radio_loss", name, replace=(
            short, (fault, "  - {type: radio_silent, agent: 2, " + window + "}"),
            ("latency_s: 0.0", f"latency_s: {latency}")))

    idle = variant("idle", "start_s: 2.03, end_s: 2.07")
    proc = run_cli(["validate", str(idle)])
    assert proc.returncode == 0, proc.stderr
    line = next(i for i, text in enumerate(idle.read_text().splitlines(), 1)
                if "start_s: 2.03" in text)
    assert proc.stderr.splitlines() == [
        f"{idle}:{line}: faults[0].start_s: warning: radio_silent for agent 2 from 2.03 s to "
        "2.07 s falls between two radio broadcasts (radio_hz 10: every 0.1 s): it changes "
        "nothing"], proc.stderr

    def flown(path: Path) -> dict:
        s = _fly(path)
        return {k: s[k] for k in ("radio", "per_agent", "min_separation_m")}

    # and it does change nothing, where a window holding the 2.1 s broadcast does
    quiet = flown(variant("none", "start_s: 40.0, end_s: 60.0"))
    assert flown(idle) == quiet
    holding = variant("holding", "start_s: 2.03, end_s: 2.11")
    assert run_cli(["validate", str(holding)]).stderr == ""
    assert flown(holding)["radio"]["sent"] == quiet["radio"]["sent"] - 1
    # with a latency, packets sent at 2.0 s land at 2.05 s, while the receiver is silent
    assert run_cli(["validate", str(variant("late", "start_s: 2.03, end_s: 2.07",
                                            "0.05"))]).stderr == ""


def test_the_result_line_names_the_aircraft_lost_in_a_completed_run(tmp_path: Path) -> None:
    """With continue_on_aircraft_loss a crash leaves the status "completed" and the figures
    the survivors': `formation run` printed only those, and the crash was in the JSON alone.
    Now a line names each aircraft lost, its cause and time; an aircraft the scenario removed
    is not lost, and a run that lost none prints no such line."""
    path = _variant(tmp_path, "fault_engine_failure", "lostline", replace=(
        ("agent: 3, start_s: 50.0", "agent: 3, start_s: 0.0"), ("duration_s: 100", "duration_s: 40")))
    summary = tmp_path / "lostline.json"
    proc = run_cli(["run", str(path), "--no-progress", "--no-log", "--summary", str(summary)])
    assert proc.returncode == 0, proc.stderr
    s = json.loads(summary.read_text())
    assert s["status"] == "completed" and s["aircraft_lost"] == 1
    lost = s["per_agent"]["3"]["lost"]
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("aircraft lost:")]
    assert lines == [f"aircraft lost: agent 3 ({lost['cause']} at {lost['time_s']:.2f} s)"]
    removed = _variant(tmp_path, "sine_pid", "removed", replace=(("duration_s: 100", "duration_s: 3"),),
                       append=("faults:\n  - {type: agent_removed, agent: 3, start_s: 1.0}\n"
                               "termination: {continue_on_aircraft_loss: true}\n"))
    calm = run_cli(["run", str(removed), "--no-progress", "--no-log",
                    "--summary", str(tmp_path / "removed.json")])
    assert calm.returncode == 0, calm.stderr
    assert json.loads((tmp_path / "removed.json").read_text())["per_agent"]["3"]["lost"]
    assert "aircraft lost" not in calm.stdout


def test_a_silent_receiver_hears_again_when_its_window_ends_whatever_the_latency(
        tmp_path: Path) -> None:
    """radio_silent on agent 2 over 5-10 s with a 0.5 s latency, 13 s: what lands in the
    window is lost, what lands after it is heard. Packets sent in the window's last 0.5 s
    were lost too (the receiver was judged silent when they were sent as well), so agent 2
    was deaf until 10.5 s. 125 broadcasts a peer land within the run, 50 of them in the window:
    2 x 75 packets."""
    path = _variant(tmp_path, "sine_pid", "latency", replace=(
        ("duration_s: 100", "duration_s: 13"),
        ("radio: {loss_probability: 0.0, latency_s: 0.0}",
         "radio: {loss_probability: 0.0, latency_s: 0.5}")),
        append="faults:\n  - {type: radio_silent, agent: 2, start_s: 5.0, end_s: 10.0}\n")
    s = _fly(path)
    assert s["per_agent"]["2"]["radio_packets_received"] == 150
    # the others hear agent 2 except what it did not send in the window: 125 - 50 each
    assert s["per_agent"]["1"]["radio_packets_received"] == 125 + 75
    assert s["per_agent"]["3"]["radio_packets_received"] == 125 + 75


@pytest.mark.parametrize("latency_s", [0.0, 0.5])
def test_a_silent_receiver_neither_hears_nor_loses_packets(tmp_path: Path, latency_s) -> None:
    """radio_silent on agent 2 over 5-10 s on a link losing 30 %: every reception listened
    for is either heard or counted dropped, and a silent receiver listens for none. The
    receiver-silent test moved to delivery had silent receivers draw and count losses
    (dropped + received above the receptions listened for), which also changed the flights
    of latency-0 scenarios."""
    path = _variant(tmp_path, "sine_pid", f"lossy{latency_s}", replace=(
        ("duration_s: 100", "duration_s: 13"),
        ("radio: {loss_probability: 0.0, latency_s: 0.0}",
         f"radio: {{loss_probability: 0.3, latency_s: {latency_s}}}")),
        append="faults:\n  - {type: radio_silent, agent: 2, start_s: 5.0, end_s: 10.0}\n")
    s = _fly(path)
    # landing within the 13 s run: 130 broadcasts a peer at latency 0, 125 at 0.5 s; 50 of
    # each peer's land in agent 2's window, and agent 2 sends 50 fewer
    landed = 130 if latency_s == 0.0 else 125
    listened = 2 * (landed - 50) + 2 * (landed + landed - 50)
    heard = sum(s["per_agent"][a]["radio_packets_received"] for a in ("1", "2", "3"))
    assert heard + s["radio"]["dropped"] == listened
    assert 0.6 * listened < heard < 0.8 * listened

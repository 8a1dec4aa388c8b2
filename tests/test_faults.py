"""Shipped fault scenarios, flown for real: the formation keeps flying what can fly."""

from __future__ import annotations

import functools
import json
import math
import re
from pathlib import Path

import pytest
from mcap.reader import make_reader

from conftest import SCENARIOS, run_cli


def _fly(name: str, tmp_path: Path, *extra: str, log: bool = False) -> dict:
    out = tmp_path / f"{name}.mcap"
    args = ["run", str(SCENARIOS / f"{name}.yaml"), "--no-progress", "--summary",
            str(tmp_path / f"{name}.json")]
    args += ["--out", str(out)] if log else ["--no-log"]
    proc = run_cli(args + list(extra))
    assert proc.returncode == 0, proc.stderr
    return json.loads((tmp_path / f"{name}.json").read_text())


def _events(summary: dict, prefix: str) -> list[dict]:
    return [e for e in summary["events"] if e["name"].startswith(prefix)]


def test_radio_loss_of_one_agent(tmp_path: Path) -> None:
    s = _fly("fault_radio_loss", tmp_path)
    assert s["status"] == "completed"
    assert s["min_separation_m"] >= 3.0
    assert [e["time_s"] for e in _events(s, "fault_radio_silent")] == [40.0, 60.0]
    effect = s["faults"][0]
    assert effect["type"] == "radio_silent" and effect["agent"] == 2
    for aid in ("1", "2", "3"):
        figures = effect["agents"][aid]
        assert figures["mean_error_during_m"] is not None
        assert figures["recovery_time_s"] is not None
    # 100 s at 10 Hz from two peers, less the 20 s window: agent 2 heard nothing for 20 s.
    assert s["per_agent"]["2"]["radio_packets_received"] <= 2 * 10 * 80 + 4
    assert s["per_agent"]["1"]["radio_packets_received"] <= 10 * 100 + 10 * 80 + 4


def test_gps_degraded_window_shows_and_recovers(tmp_path: Path) -> None:
    s = _fly("fault_gps_degraded", tmp_path)
    assert s["status"] == "completed"
    assert s["min_separation_m"] >= 3.0
    a1 = s["faults"][0]["agents"]["1"]
    assert a1["mean_error_during_m"] > a1["mean_error_before_m"]
    assert a1["recovery_time_s"] is not None


def test_engine_failure_leaves_the_formation_and_the_others_fly_on(tmp_path: Path) -> None:
    s = _fly("fault_engine_failure", tmp_path, log=True)
    assert s["status"] == "completed"
    lost = s["per_agent"]["3"]["lost"]
    assert lost is not None and lost["time_s"] > 50.0
    assert lost["cause"] in ("ground_contact", "stall")
    assert s["per_agent"]["1"]["lost"] is None and s["per_agent"]["2"]["lost"] is None
    # the others' steady-state figure ignores the crashed aircraft
    assert s["steady_state_error_m"] == max(s["per_agent"][a]["steady_state_error_m"]
                                            for a in ("1", "2"))
    assert s["min_separation_m"] >= 3.0
    with open(tmp_path / "fault_engine_failure.mcap", "rb") as f:
        texts = []
        for _, ch, msg in make_reader(f).iter_messages(topics=["/events"]):
            texts.append(msg.data)
    assert any(b"engine_failure" in t for t in texts)
    assert any(b"aircraft_lost" in t for t in texts)


def test_turbulence_is_deterministic_per_seed(tmp_path: Path) -> None:
    def payloads(tag: str, seed: str) -> list[bytes]:
        sub = tmp_path / tag
        sub.mkdir()
        _fly("fault_turbulence_step", sub, "--duration", "15", "--seed", seed, log=True)
        with open(sub / "fault_turbulence_step.mcap", "rb") as f:
            return [(c.topic, m.data) for _, c, m in make_reader(f).iter_messages(
                topics=["/uav1/state", "/uav2/state", "/uav3/state"], log_time_order=True)]

    a, b, c = payloads("a", "4"), payloads("b", "4"), payloads("c", "5")
    assert a == b
    assert a != c


def test_removal_dropout_and_lossy_radio(tmp_path: Path) -> None:
    """The remaining fault kinds, in one short flight: each starts and ends as an event, a
    removed agent leaves with that cause, and the others complete the run."""
    text = (SCENARIOS / "sine_hybrid.yaml").read_text()
    text = text.replace("duration_s: 100", "duration_s: 15")
    assert "faults:" not in text
    text += ("faults:\n"
             "  - {type: radio_lossy, agent: 2, start_s: 2.0, end_s: 6.0, loss_probability: 0.5}\n"
             "  - {type: gps_dropout, agent: 1, start_s: 5.0, end_s: 8.0}\n"
             "  - {type: agent_removed, agent: 3, start_s: 10.0}\n"
             "termination: {continue_on_aircraft_loss: true}\n")
    # policy paths are relative to the scenario file: point them at the shipped policies
    text = re.sub(r"policy: (\S+)", lambda m: f"policy: {SCENARIOS / m.group(1)}", text)
    scenario = tmp_path / "faults.yaml"
    scenario.write_text(text)
    proc = run_cli(["run", str(scenario), "--no-log", "--no-progress", "--summary",
                    str(tmp_path / "s.json")])
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["status"] == "completed"
    names = [(e["name"], e["time_s"]) for e in s["events"]]
    assert ("fault_radio_lossy_start", 2.0) in names and ("fault_radio_lossy_end", 6.0) in names
    assert ("fault_gps_dropout_start", 5.0) in names and ("fault_gps_dropout_end", 8.0) in names
    assert ("fault_agent_removed_start", 10.0) in names
    # cause before consequence: the fault's event, then the loss it makes
    order = [e["name"] for e in s["events"] if e["time_s"] == 10.0]
    assert order.index("fault_agent_removed_start") < order.index("aircraft_lost"), order
    assert s["per_agent"]["3"]["lost"] == {"time_s": 10.0, "cause": "removed by scenario"}
    assert s["radio"]["dropped"] > 0
    assert s["per_agent"]["1"]["lost"] is None and s["per_agent"]["2"]["lost"] is None
    # the counters as the README defines them, 10 Hz radio, all in range: a transmission per
    # agent flying per radio tick (3 x 100 before the removal, 2 x 50 after); a reception is
    # dropped or decoded, one per other agent flying (6 x 100, 2 x 50)
    assert s["radio"]["sent"] == 400
    received = sum(s["per_agent"][a]["radio_packets_received"] for a in ("1", "2", "3"))
    assert s["radio"]["dropped"] + received == 700


def _logged_run(tmp_path: Path, text: str, name: str) -> Path:
    """``formation run`` of the scenario ``text`` (written to NAME.yaml), which must succeed:
    its log, NAME.mcap."""
    scenario = tmp_path / f"{name}.yaml"
    scenario.write_text(text)
    out = tmp_path / f"{name}.mcap"
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.mark.parametrize("sigma_m, scale", [(30.0, 30.0 / 4.0), (1.0, 1.0)])
def test_gps_degraded_window_between_noise_draws_acts_at_its_own_times(
        tmp_path: Path, sigma_m: float, scale: float) -> None:
    """The GPS noise is held for 1 / (2 bandwidth): at 0.2 Hz, 2.5 s. A gps_degraded window
    from 5.5 to 6.5 s lies between the draws at 5.0 and 7.5 s; it used to change nothing
    (the held draw kept the sigma of its own draw time). Read back from the log, the raw fix's
    error is the held draw scaled by the sigma in force, tick by tick. A window's sigma below
    the scenario's 4 m degrades nothing (it used to make the GPS better)."""
    text = (SCENARIOS / "sine_pid.yaml").read_text()
    text = text.replace("duration_s: 100", "duration_s: 8")
    text = text.replace("gps: {sigma_m: 0.0, bandwidth_hz: 5.0}",
                        "gps: {sigma_m: 4.0, bandwidth_hz: 0.2, fusion_time_constant_s: 0.0}")
    assert "faults:" not in text and "bandwidth_hz: 0.2" in text
    text += ("faults:\n"
             f"  - {{type: gps_degraded, agent: 1, start_s: 5.5, end_s: 6.5, sigma_m: {sigma_m}}}\n")
    out = _logged_run(tmp_path, text, "gps")
    t0_ns = None
    err = {}  # log tick (50 Hz) -> est - true, north and east
    with open(out, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=["/uav1/state"]):
            fields = _decode_doubles(schema.data, schema.name, message.data)
            t0_ns = message.log_time if t0_ns is None else t0_ns
            tick = round((message.log_time - t0_ns) / 1e9 * 50)
            err[tick] = (fields.get("est_north_m", 0.0) - fields.get("true_north_m", 0.0),
                         fields.get("est_east_m", 0.0) - fields.get("true_east_m", 0.0))
    held = err[250]  # the draw made at 5.0 s, at sigma 4 m
    assert math.hypot(*held) > 0.1
    for tick in range(250, 375):  # 5.0 s to the next draw at 7.5 s
        k = scale if 275 <= tick < 325 else 1.0
        for got, want in zip(err[tick], held):
            assert got == pytest.approx(want * k, abs=1e-6), (tick / 50, err[tick], held)


def _decode_doubles(descriptor_set: bytes, name: str, data: bytes) -> dict[str, float]:
    """One flat message of doubles (the log's state channels) with protobuf's own decoder;
    a field at 0 is absent (proto3)."""
    msg = _message_class(descriptor_set, name).FromString(data)
    return {fd.name: value for fd, value in msg.ListFields()}


@functools.lru_cache(maxsize=None)
def _message_class(descriptor_set: bytes, name: str):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(descriptor_set).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


@pytest.mark.parametrize("writer", ["process", "inline"])
def test_a_run_ended_by_a_loss_ends_its_scene_without_the_lost_aircraft(
        tmp_path: Path, writer: str) -> None:
    """Foxglove shows a log's last /scene until a seek. The removal at 10.05 s falls between
    two 10 Hz scenes and ends the run, so without a scene of the end, the last one (10.0 s)
    drew agent 3 flying on in the formation."""
    import mcap_check

    text = (SCENARIOS / "sine_pid.yaml").read_text().replace("duration_s: 100",
                                                             "duration_s: 12")
    text += "faults:\n  - {type: agent_removed, agent: 3, start_s: 10.05}\n"
    scenario = tmp_path / "removed.yaml"
    scenario.write_text(text)
    out = tmp_path / "removed.mcap"
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(out),
                    "--log-writer", writer])
    assert proc.returncode == 1, proc.stderr
    log = mcap_check.check_with_python_reader(out)
    end_ns = log.messages["/events"][-1][0]
    assert end_ns == log.messages["/events"][0][0] + 10_060_000_000  # the tick after 10.05 s
    scene_ns, scene = log.messages["/scene"][-1]
    assert scene_ns == end_ns
    fleet_ns, fleet = log.messages["/fleet/state"][-1]
    assert fleet_ns == end_ns and fleet["agents_alive"] == 2.0, (fleet_ns, fleet)
    assert math.isnan(fleet["global_state"])  # not known without who heard whom: a gap
    ids = {e["id"] for e in scene["entities"]}
    assert {"aircraft/uav1", "aircraft/uav2", "target/uav1", "target/uav2"} <= ids
    assert not any("uav3" in i for i in ids), ids
    assert {d["id"] for d in scene["deletions"]} == {
        "aircraft/uav3", "target/uav3", "trail/uav3/recent"}
    # the survivors at the end, where the last state says they were
    trails_ns, trails = log.messages["/trails"][-1]
    assert trails_ns == end_ns
    lengths = {e["id"]: len(e["lines"][0]["points"]) for e in trails["entities"]}
    assert set(lengths) == {"trail/uav1", "trail/uav2", "trail/uav3"}
    assert min(lengths.values()) >= 10  # a point a second and the last one drawn


def test_a_loss_in_the_last_scene_period_is_drawn_at_the_end(tmp_path: Path) -> None:
    """With continue_on_aircraft_loss the run completes after a loss; one in its last scene
    period (10.05 s of 10.08) had no scene after it, and the last one drew agent 3 flying."""
    import mcap_check

    text = (SCENARIOS / "sine_pid.yaml").read_text().replace("duration_s: 100",
                                                             "duration_s: 10.08")
    text += ("faults:\n  - {type: agent_removed, agent: 3, start_s: 10.05}\n"
             "termination: {continue_on_aircraft_loss: true}\n")
    scenario = tmp_path / "late.yaml"
    scenario.write_text(text)
    out = tmp_path / "late.mcap"
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    log = mcap_check.check_with_python_reader(out)
    end_ns = log.messages["/events"][-1][0]
    scene_ns, scene = log.messages["/scene"][-1]
    assert scene_ns == end_ns == log.messages["/events"][0][0] + 10_080_000_000
    assert not any("uav3" in e["id"] for e in scene["entities"])
    assert "aircraft/uav3" in {d["id"] for d in scene["deletions"]}
    # the fleet's plot ends there too, with the two left
    fleet_ns, fleet = log.messages["/fleet/state"][-1]
    assert fleet_ns == end_ns and fleet["agents_alive"] == 2.0
    assert log.messages["/fleet/state"][-2][1]["agents_alive"] == 3.0
    assert 0.0 < fleet["min_separation_m"] < math.inf


def test_faults_that_change_nothing_are_named(tmp_path: Path) -> None:
    """A fault's value is the one in force, never better than the scenario's own: a
    gps_degraded sigma at or below the GPS's, a radio_lossy probability at or below the link's
    and a GPS window holding no outer-loop tick flew as no fault at all, without a word (as
    radio windows between broadcasts did). Each is named, file, line and field; the faults
    that do act are not."""
    text = (SCENARIOS / "sine_pid.yaml").read_text()
    text = text.replace("gps: {sigma_m: 0.0, bandwidth_hz: 5.0}", "gps: {sigma_m: 4.0}")
    text = text.replace("radio: {loss_probability: 0.0,", "radio: {loss_probability: 0.2,")
    assert "faults:" not in text and "sigma_m: 4.0}" in text and "loss_probability: 0.2" in text
    text += ("faults:\n"
             "  - {type: gps_degraded, agent: 1, start_s: 5.0, end_s: 6.0, sigma_m: 3.0}\n"
             "  - {type: radio_lossy, agent: 2, start_s: 5.0, end_s: 6.0, loss_probability: 0.2}\n"
             "  - {type: gps_dropout, agent: 3, start_s: 5.003, end_s: 5.007}\n"
             "  - {type: gps_degraded, agent: 1, start_s: 7.0, end_s: 8.0, sigma_m: 4.5}\n"
             "  - {type: radio_lossy, agent: 2, start_s: 7.0, end_s: 8.0, loss_probability: 0.3}\n"
             "  - {type: gps_dropout, agent: 3, start_s: 7.003, end_s: 7.011}\n")
    scenario = tmp_path / "noop.yaml"
    scenario.write_text(text)
    first = text.count("\n", 0, text.index("faults:\n")) + 2  # faults[0]'s line
    proc = run_cli(["validate", str(scenario), "--duration", "10"])
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines == [
        f"{scenario}:{first}: faults[0].sigma_m: warning: gps_degraded for agent 1 from 5 s to "
        "6 s: sigma_m 3 m is not above the GPS's own (sensors.gps.sigma_m 4 m), the sigma in "
        "force: it changes nothing",
        f"{scenario}:{first + 1}: faults[1].loss_probability: warning: radio_lossy for agent 2 "
        "from 5 s to 6 s: loss_probability 0.2 is not above the link's own "
        "(radio.loss_probability 0.2), the loss in force: it changes nothing",
        f"{scenario}:{first + 2}: faults[2].start_s: warning: gps_dropout for agent 3 from "
        "5.003 s to 5.007 s holds no outer-loop tick (outer_loop_hz 100: every 0.01 s): it "
        "changes nothing"], proc.stderr


def test_a_gps_dropout_drifts_as_its_dead_reckoning_error_says(tmp_path: Path) -> None:
    """sine_pid (no GPS noise) with agent 1's GPS out from 10 to 20 s: the estimate coasts on
    a velocity 2 m/s off, so it is ~20 m off at the window's end (on the true velocity, as
    before the error was modelled, it stayed within centimetres), and it is back on the fix
    after the window. With the error at 0 it keeps the old, near-perfect dead reckoning."""
    from formation.plot import read_flight

    def gps_error(error: str) -> tuple[float, float, float]:
        text = (SCENARIOS / "sine_pid.yaml").read_text().replace("duration_s: 100",
                                                                 "duration_s: 25")
        assert "faults:" not in text
        text += ("faults:\n  - {type: gps_dropout, agent: 1, start_s: 10.0, end_s: 20.0"
                 f"{error}}}\n")
        uav1 = read_flight(_logged_run(tmp_path, text, "dropout")).agents[1]
        err = dict(zip((round(t, 2) for t in uav1.time_s), uav1.get("gps_error_m")))
        return err[9.98], err[19.98], err[20.5]

    before, end, after = gps_error(", dead_reckoning_error_mps: 2.0")
    assert before < 1e-6 and after < 1e-6
    assert end == pytest.approx(20.0, abs=0.5)
    _, end_exact, _ = gps_error(", dead_reckoning_error_mps: 0.0")
    assert end_exact < 0.1
    _, end_default, _ = gps_error("")
    assert end_default == pytest.approx(10.0, abs=0.5)  # 1 m/s unless the scenario says

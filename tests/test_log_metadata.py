"""The ``run`` metadata of a simulated run's log and of a flight's (``formation fly --log``)
are one format: the same keys, spelt alike and of the same kinds of value, but for the
explicit lists below, and each aircraft's airframe and controller at its position in
``agents``. Real logs, written by the real writers and read back with the mcap reader."""

from __future__ import annotations

import re
from pathlib import Path

from conftest import SCENARIOS, run_cli

# The keys one kind of log has and the other has not, and why.
FLY_ONLY_KEYS = {
    "mode",           # "fly": a run's log is told apart by having none
    "state_source",   # where the true_* fields come from (the aircraft's telemetry)
    "clock",          # --clock: the vehicles' time_boot_ms or this computer's
    "mavlink",        # --mavlink: the radios or autopilots flown
    "source_system",  # --source-system: the companion's MAVLink id
}
RUN_ONLY_KEYS = {
    "integration_hz",  # JSBSim's integration rate: a flight integrates nothing
}


def _run_metadata(path: Path) -> dict[str, str]:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}["run"]


def _kind(value: str) -> str:
    """A metadata value's kind as a reader parses it: a number, or text."""
    return "number" if re.fullmatch(r"[-+]?(\d+\.?\d*(e[-+]?\d+)?|inf|nan)", value) else "text"


def _flight_log(tmp_path: Path, scenario: Path, agent_ids=None, rate_hz: float = 10.0) -> Path:
    """A flight log as ``formation fly --log`` opens it (no aircraft flown: the metadata is
    written at the opening)."""
    from formation.airframe import load_airframe
    from formation.interfaces import GeodeticOrigin
    from formation.mavlink.flightlog import CompanionLog
    from formation.provenance import policy_paths
    from formation.scenario import load_scenario

    loaded = load_scenario(scenario)
    sc = loaded.scenario
    ids = sorted(a.id for a in sc.agents) if agent_ids is None else agent_ids
    origin = GeodeticOrigin(sc.origin.latitude_deg, sc.origin.longitude_deg,
                            sc.origin.altitude_msl_m)
    airframes = {a.airframe: load_airframe(a.airframe) for a in sc.agents if a.id in ids}
    log = CompanionLog(tmp_path / "fly.mcap", loaded, ids, origin, airframes,
                       policy_paths(sc, ids), rate_hz=rate_hz, clock="vehicle",
                       mavlink=["udpout:127.0.0.1:14551", "tcp:127.0.0.1:5760"],
                       source_system=101)
    log.close("completed", {})
    return log.path


def assert_same_run_metadata(run: dict[str, str], fly: dict[str, str]) -> None:
    """``fly``'s run metadata has ``run``'s keys, with values of the same kinds, except the
    documented lists."""
    assert set(fly) - set(run) == FLY_ONLY_KEYS, "keys only the flight log has"
    assert set(run) - set(fly) == RUN_ONLY_KEYS, "keys only the run log has"
    shared = set(run) & set(fly)
    assert {k: _kind(fly[k]) for k in shared} == {k: _kind(run[k]) for k in shared}


def test_a_flight_logs_run_metadata_is_a_run_logs(tmp_path: Path) -> None:
    scenario = SCENARIOS / "sine_pid.yaml"
    proc = run_cli(["run", str(scenario), "--duration", "0.1", "--no-progress",
                    "--out", str(tmp_path / "run.mcap")])
    assert proc.returncode == 0, proc.stderr
    run = _run_metadata(tmp_path / "run.mcap")
    fly = _run_metadata(_flight_log(tmp_path, scenario))
    assert_same_run_metadata(run, fly)
    # the outer loop's rate under one name: the scenario's in a run, --rate in a flight
    assert (run["outer_loop_hz"], fly["outer_loop_hz"]) == ("100", "10")
    for key in ("scenario", "seed", "eps_p_m", "agents", "airframes",
                "controllers", "scenario_file_sha256", "airframe_ranger_ex_sha256"):
        assert fly[key] == run[key], key
    assert (fly["mavlink"], fly["source_system"]) == (
        "udpout:127.0.0.1:14551 tcp:127.0.0.1:5760", "101")


def test_airframes_and_controllers_line_up_with_agents_in_any_scenario_order(
        tmp_path: Path) -> None:
    """A scenario listing its agents out of id order (2, 3, 1) and flying two airframes and
    two controller types: the flight log lists its aircraft by id, each with its own airframe and
    controller; the run log lists them in the scenario's order, likewise."""
    text = (SCENARIOS / "sine_pid.yaml").read_text()
    head, _, rest = text.partition("agents:\n")
    blocks, tail = rest.split("sensors:", 1)
    agents = re.split(r"(?m)^(?=  - id: )", blocks)[1:]
    a1, a2, a3 = agents
    a1 = a1.replace("airframe: ranger_ex", "airframe: aerosonde")
    policy = SCENARIOS / "policies" / "hand_detached_3agents.json"
    a3 = a3.replace("controller: {type: pid}", (
        f"controller: {{type: decpomdp, policy: '{policy}', v0_mps: 17.0, v_b_mps: 3.5, "
        "omega_b_rps: airframe, formation_points: own}"))
    scenario = tmp_path / "unordered.yaml"
    scenario.write_text(head + "agents:\n" + a2 + a3 + a1 + "sensors:" + tail)

    fly = _run_metadata(_flight_log(tmp_path, scenario))
    assert fly["agents"] == "1,2,3"
    assert fly["airframes"] == "aerosonde,ranger_ex,ranger_ex"
    assert fly["controllers"] == "pid,pid,decpomdp"
    one = _run_metadata(_flight_log(tmp_path, scenario, agent_ids=[3]))  # --agent 3
    assert (one["agents"], one["airframes"], one["controllers"]) == ("3", "ranger_ex", "decpomdp")

    proc = run_cli(["run", str(scenario), "--duration", "0.1", "--no-progress",
                    "--out", str(tmp_path / "run.mcap")])
    assert proc.returncode == 0, proc.stderr
    run = _run_metadata(tmp_path / "run.mcap")
    assert run["agents"] == "2,3,1"
    assert run["airframes"] == "ranger_ex,ranger_ex,aerosonde"
    assert run["controllers"] == "pid,decpomdp,pid"

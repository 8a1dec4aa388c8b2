"""``formation fly --log``: the companion's flight logged as a simulated run's log. Flown
against the simulator's split mode (which logs its own true state), the flight's log passes
the independent readers (pymcap-cli, @mcap/core, the mcap reader), holds every control step
of every aircraft, and its telemetry positions are the simulator's true positions at the same
times; `formation plot` draws it. Bad --log/--live input is one line, exit 2."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import time
from pathlib import Path

import pytest

import mcap_check
from conftest import REPO, SCENARIOS, run_cli
from mavlink_support import LOOPBACK, fly_popen, formation_popen, free_udp_port
from test_log_metadata import assert_same_run_metadata
from test_mavlink_split import _stepped_enough, _wait

SCENARIO = SCENARIOS / "sine_pid.yaml"


def _fly_against_split_mode(tmp_path: Path, duration_s: int, *fly_extra: str,
                            scenario: Path = SCENARIO):
    """``formation run`` in split mode at --realtime 4 and a ``formation fly --log`` flying
    it, both for ``duration_s``: (their processes, the simulator's log, the flight's log);
    fly's summary goes to tmp_path / fly.json."""
    port = free_udp_port()
    sim_log, fly_log = tmp_path / "sim.mcap", tmp_path / "fly.mcap"
    sim = formation_popen(["run", str(scenario), "--duration", str(duration_s), "--vehicles",
                           f"udpin:{LOOPBACK}:{port}", "--realtime", "4", "--no-progress",
                           "--out", str(sim_log)])
    time.sleep(0.5)
    fly = fly_popen([str(scenario), "--mavlink", f"udpout:{LOOPBACK}:{port}", "--duration",
                     str(duration_s), "--log", str(fly_log), "--summary",
                     str(tmp_path / "fly.json"), *fly_extra])
    return sim, fly, sim_log, fly_log


def test_a_flight_log_is_a_run_log_of_the_aircrafts_telemetry(tmp_path: Path) -> None:
    from formation.airframe import load_airframe
    from formation.plot import read_flight

    sim, fly, sim_log, fly_log = _fly_against_split_mode(tmp_path, 6, "--live", "0")
    (rc_fly, out_fly, err_fly), (rc_sim, _, err_sim) = _wait(fly, 90), _wait(sim, 90)
    assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)
    assert f"log: {fly_log}" in out_fly and not fly_log.with_name("fly.mcap.partial").exists()
    assert "formation fly: live on ws://127.0.0.1:" in err_fly   # served as run --live serves
    mcap_check.check_all(fly_log)
    flight, simulated = read_flight(fly_log), read_flight(sim_log)
    assert flight.metadata["run"]["mode"] == "fly"
    assert "GLOBAL_POSITION_INT" in flight.metadata["run"]["state_source"]
    # what it flew, and as whom
    assert re.fullmatch(rf"udpout:{LOOPBACK}:\d+", flight.metadata["run"]["mavlink"])
    assert flight.metadata["run"]["source_system"] == "250"  # the default --source-system
    assert flight.eps("eps_p_m") == 10.0
    # the simulator's own log of the same flight: one run metadata format, but for fly's own
    assert_same_run_metadata(simulated.metadata["run"], flight.metadata["run"])
    limits = load_airframe("ranger_ex").gains.limits
    summary = json.loads((tmp_path / "fly.json").read_text())
    _stepped_enough(summary, 60)   # a companion descheduled on a busy machine skips a few
    steps = summary["control_steps"]
    _rows_are_the_simulators(flight, simulated, steps)
    for aid in (1, 2, 3):
        a = flight.agents[aid]
        # every control step flown, on the 10 Hz grid of the vehicles' clock (simulated time)
        assert all(abs(t * 10 - round(t * 10)) < 1e-6 for t in a.time_s)
        # on the vehicle clock the controller was given the sample itself
        assert a.get("est_north_m") == a.get("true_north_m")
        assert all(limits.airspeed_min_mps <= v <= limits.airspeed_max_mps
                   for v in a.get("cmd_airspeed_mps"))
        assert len(a.get("target_heading_deg")) == steps
    # /fleet/state, whose min_separation_m and global_state the shipped layout plots: a
    # flight log had none. From the aircraft's reported positions, a value a control step
    # (the simulator's own /fleet/state is at its 10 Hz scene rate, on the same grid)
    fleet = flight.fleet
    assert len(fleet.get("min_separation_m")) == steps and set(fleet.values) == {
        "time_s", "min_separation_m", "agents_alive", "global_state"}, fleet.values.keys()
    assert set(fleet.get("agents_alive")) == {3.0}
    sim_min = dict(zip((round(t, 3) for t in simulated.fleet.get("time_s")),
                       simulated.fleet.get("min_separation_m")))
    pairs = [(m, sim_min[round(t, 3)])
             for t, m in zip(fleet.get("time_s"), fleet.get("min_separation_m"))
             if round(t, 3) in sim_min]
    assert len(pairs) >= steps // 2 and all(abs(a - b) < 0.05 for a, b in pairs), pairs[:5]
    proc = run_cli(["plot", str(fly_log), "--out", str(tmp_path / "figs")])
    assert proc.returncode == 0, proc.stderr
    assert len(list((tmp_path / "figs").glob("*.png"))) == 5


def test_a_formation_change_is_an_event_at_the_time_of_its_step(tmp_path: Path) -> None:
    """The step that applies a formation change logs it at its own time, as the simulator
    logs the change: it was stamped at the step before (1.9 s for a change at 2.0 s, whose
    text said t=2.0 s)."""
    text = (SCENARIOS / "crossing_pid.yaml").read_text()
    scenario = tmp_path / "early_changes.yaml"
    scenario.write_text(text.replace("at_s: 40.0", "at_s: 1.0").replace("at_s: 70.0",
                                                                         "at_s: 2.0"))
    sim, fly, sim_log, fly_log = _fly_against_split_mode(tmp_path, 3, scenario=scenario)
    (rc_fly, _, err_fly), (rc_sim, _, err_sim) = _wait(fly, 90), _wait(sim, 90)
    assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)

    def changes(path: Path) -> list[tuple[float, str]]:
        log = mcap_check.check_with_python_reader(path)
        start_ns = int(log.metadata["run"]["start_time_ns"])
        return [((t - start_ns) / 1e9, m["message"]) for t, m in log.messages["/events"]
                if m["name"] == "formation_change"]

    simulated = changes(sim_log)
    assert [t for t, _ in simulated] == [1.0, 2.0, 2.0]
    # fly's text says the step's time too
    assert changes(fly_log) == [(t, f"t={t:.1f} s: {text}") for t, text in simulated]


def test_an_aircrafts_statustext_keeps_its_severity_in_the_events(tmp_path: Path) -> None:
    """The simulator's aircraft announce its events by STATUSTEXT at the event's level (a
    fault at WARNING); the flight log's /events kept the text but logged every one at INFO,
    so a Log panel showing warnings and worse hid them (a real autopilot's CRITICALs too)."""
    text = SCENARIO.read_text() + (
        "faults:\n  - {type: radio_silent, agent: 2, start_s: 1.0, end_s: 2.0}\n")
    scenario = tmp_path / "silent.yaml"
    scenario.write_text(text)
    sim, fly, sim_log, fly_log = _fly_against_split_mode(tmp_path, 3, scenario=scenario)
    (rc_fly, _, err_fly), (rc_sim, _, err_sim) = _wait(fly, 90), _wait(sim, 90)
    assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)
    simulated = {m["message"]: m["level"] for _, m in
                 mcap_check.check_with_python_reader(sim_log).messages["/events"]}
    told = [(m["message"].split(": ", 1)[1], m["level"]) for _, m in
            mcap_check.check_with_python_reader(fly_log).messages["/events"]
            if m["name"] == "statustext" and m["message"].startswith("aircraft 2: ")]
    faults = [(text, level) for text, level in told if text.startswith("fault 0")]
    # foxglove.Log levels: 2 INFO, 3 WARNING
    assert [level for _, level in faults] == [simulated[t] for t, _ in faults] == [3, 3], (
        told, simulated)


def test_a_long_statustext_is_one_event_of_its_whole_text(tmp_path: Path) -> None:
    """A STATUSTEXT over 50 characters comes as MAVLink 2 chunks sharing an id (the
    simulator's aircraft announce a formation change so); the flight log gave each chunk an
    event of its own: "...-> [-15.125, 10.125, -2.5]", then " m"."""
    text = (SCENARIOS / "crossing_pid.yaml").read_text()
    scenario = tmp_path / "long_text.yaml"
    scenario.write_text(text.replace("at_s: 40.0, agent: 1, main_m: [-15.0, 0.0, 0.0]",
                                     "at_s: 1.0, agent: 1, main_m: [-15.125, 10.125, -2.5]"))
    sim, fly, sim_log, fly_log = _fly_against_split_mode(tmp_path, 2, scenario=scenario)
    (rc_fly, _, err_fly), (rc_sim, _, err_sim) = _wait(fly, 90), _wait(sim, 90)
    assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)
    # (the run's start and end, which fly may hear too, are not the change's)
    told = [m["message"] for _, m in mcap_check.check_with_python_reader(fly_log)
            .messages["/events"] if m["name"] == "statustext"
            and not m["message"].startswith(("aircraft 1: scenario ", "aircraft 1: status "))
            and m["message"].startswith("aircraft 1: ")]
    whole = "aircraft 1: agent 1 formation point -> [-15.125, 10.125, -2.5] m"
    assert len(whole) > 50 + len("aircraft 1: ") and told == [whole], told


@pytest.mark.parametrize("extra, expected", [
    (["--live", "0"], "--live: serves the flight's log: give --log too"),
    # named --out, an option fly does not have
    (["--log", "DIR"], "--log: is a directory"),
    (["--log", ""], ".: --log: is a directory"),
])
def test_bad_log_input_is_one_line_exit_2(tmp_path: Path, extra, expected) -> None:
    extra = [str(tmp_path) if e == "DIR" else e for e in extra]
    proc = run_cli(["fly", str(SCENARIO), "--mavlink", f"udpout:{LOOPBACK}:{free_udp_port()}",
                    "--wait", "1", *extra])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and "Traceback" not in proc.stderr, lines


def _read_only_folder(tmp_path: Path) -> Path:
    """A folder this process cannot create files in: a mode 555 one, or for root (whom the
    mode does not stop) sysfs's top, which refuses new files to everyone."""
    if os.geteuid() != 0:
        folder = tmp_path / "ro"
        folder.mkdir(mode=0o555)
        return folder
    if not Path("/sys/kernel").is_dir():
        pytest.skip("root, and no sysfs to be refused by")
    return Path("/sys")


BAD_LOG_PATHS = {
    # the log is renamed over the path at the end: a device or a FIFO would be replaced (a
    # FIFO stands for the device: a failing test must not replace the machine's /dev/null)
    "a_fifo": lambda tmp: _fifo(tmp / "pipe"),
    "under_a_file": lambda tmp: _file(tmp / "afile") / "f.mcap",
    "in_a_read_only_folder": lambda tmp: _read_only_folder(tmp) / "new" / "f.mcap",
    # the log is written as LOG.partial while flying
    "its_partial_is_a_folder": lambda tmp: _folder(tmp / "f.mcap.partial").with_suffix(""),
}


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def _file(path: Path) -> Path:
    path.write_text("x")
    return path


def _folder(path: Path) -> Path:
    path.mkdir()
    return path


@pytest.mark.parametrize("case", sorted(BAD_LOG_PATHS))
def test_a_log_that_cannot_be_written_is_refused_before_waiting_for_telemetry(
        tmp_path: Path, case: str) -> None:
    """No aircraft answers: the bad --log was never told (exit 1, no telemetry), and with
    aircraft it was told only once they had answered, the pilot waiting on the runway."""
    log = BAD_LOG_PATHS[case](tmp_path)
    before = _tree(tmp_path)
    proc = run_cli(["fly", str(SCENARIO), "--mavlink", f"udpout:{LOOPBACK}:{free_udp_port()}",
                    "--wait", "1", "--log", str(log)])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{log}: --log: " in lines[0], lines
    assert "Traceback" not in proc.stderr and "no telemetry" not in proc.stdout
    assert _tree(tmp_path) == before


def test_a_flight_that_never_starts_makes_no_log_folder_and_keeps_the_old_log(
        tmp_path: Path) -> None:
    """The log's folder is made when the log is opened, once the aircraft answer: it was
    made before waiting for them, and left behind, empty, when none did."""
    old = _file(tmp_path / "old.mcap")
    for log in (tmp_path / "new" / "deeper" / "f.mcap", old):
        proc = run_cli(["fly", str(SCENARIO), "--mavlink",
                        f"udpout:{LOOPBACK}:{free_udp_port()}", "--wait", "1", "--log",
                        str(log)])
        assert proc.returncode == 1 and "no telemetry" in proc.stdout, proc.stderr
        assert _tree(tmp_path) == {"old.mcap": b"x"}


def _tree(folder: Path) -> dict[str, bytes | None]:
    """Every entry under ``folder``: a regular file's bytes, anything else None."""
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() and not p.is_symlink()
            else None for p in folder.rglob("*")}


def test_a_companion_that_falls_behind_flies_each_step_on_its_own_times_samples(
        tmp_path: Path) -> None:
    """fly stopped for a while (descheduled on a loaded companion computer) finds several
    steps' telemetry waiting. Each step it flies, and logs, is built from the samples of that
    step's time: the position, attitude and airspeed logged at t are the simulator's at t, not
    the newest sample's (which it used to fly and log as t, a step's travel or more off)."""
    from formation.plot import read_flight

    sim, fly, sim_log, fly_log = _fly_against_split_mode(tmp_path, 8)
    # once the flight is under way, stop fly three times for 0.3 s of wall time (1.2 s of
    # simulated time at --realtime 4: a dozen steps' telemetry queued in its socket)
    deadline = time.monotonic() + 60
    while not fly_log.with_name("fly.mcap.partial").exists() and time.monotonic() < deadline \
            and fly.poll() is None:
        time.sleep(0.05)
    for _ in range(3):
        time.sleep(0.25)
        fly.send_signal(signal.SIGSTOP)
        time.sleep(0.3)
        fly.send_signal(signal.SIGCONT)
    (rc_fly, _, err_fly), (rc_sim, _, err_sim) = _wait(fly, 90), _wait(sim, 90)
    assert (rc_sim, rc_fly) == (0, 0), (err_sim, err_fly)
    summary = json.loads((tmp_path / "fly.json").read_text())
    assert summary["skipped_steps"] >= 10, summary   # it did fall behind
    _rows_are_the_simulators(read_flight(fly_log), read_flight(sim_log),
                             summary["control_steps"])


def _rows_are_the_simulators(flight, simulated, steps: int) -> None:
    """Every step in the fly log, once each, holds the simulator's true state at the step's
    time, as its telemetry of that time carries it."""
    for aid in (1, 2, 3):
        a, b = flight.agents[aid], simulated.agents[aid]
        assert len(a.time_s) == steps and a.time_s == sorted(set(a.time_s))
        at = {round(t, 6): i for i, t in enumerate(b.time_s)}
        for i, t in enumerate(a.time_s):
            j = at[round(t, 6)]
            d = math.dist([a.get(c)[i] for c in ("true_north_m", "true_east_m", "true_down_m")],
                          [b.get(c)[j] for c in ("true_north_m", "true_east_m", "true_down_m")])
            assert d < 0.05, (aid, t, d)   # GLOBAL_POSITION_INT's 1e-7 deg and 1 mm
            # ATTITUDE and VFR_HUD of the same time, to their float32 precision; the heading's
            # rate comes from ATTITUDE's body rates (yawspeed alone reads it low in a bank)
            # (the heading too, in the run's (-pi, pi]: the Heading plot overlays the two)
            for column, tol in (("roll_rad", 1e-6), ("pitch_rad", 1e-6),
                                ("heading_rad", 1e-6), ("heading_deg", 1e-4),
                                ("turn_rate_rps", 1e-6), ("airspeed_mps", 1e-4)):
                assert abs(a.get(column)[i] - b.get(column)[j]) < tol, (aid, t, column)


def test_a_flight_log_the_file_system_refuses_is_one_line_and_no_log_name(tmp_path: Path) -> None:
    """fly --log under a file size limit (as a full disk refuses writes): the log's close
    returned on the failed write's "closed", the .partial stayed, and fly printed
    "log: fly.mcap", a file that did not exist, exit 0. Now exit 1, one line naming the
    cause and the .partial to repair, and no log name."""
    import resource
    import subprocess

    from mavlink_support import cli_env, fly_argv

    def limited() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (40_000, 40_000))

    port = free_udp_port()
    fly_log = tmp_path / "fly.mcap"
    sim = formation_popen(["run", str(SCENARIO), "--duration", "8", "--vehicles",
                           f"udpin:{LOOPBACK}:{port}", "--realtime", "4", "--no-progress",
                           "--no-log"])
    time.sleep(0.5)
    fly = subprocess.Popen(fly_argv() + [str(SCENARIO), "--mavlink", f"udpout:{LOOPBACK}:{port}",
                                         "--duration", "8", "--log", str(fly_log)],
                           cwd=REPO, env=cli_env(), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, preexec_fn=limited)
    (rc_fly, out_fly, err_fly), (rc_sim, _, err_sim) = _wait(fly, 90), _wait(sim, 90)
    assert rc_sim == 0, err_sim
    assert rc_fly == 1, (out_fly, err_fly)
    assert "Traceback" not in err_fly and "log: " not in out_fly, (out_fly, err_fly)
    partial = fly_log.with_name("fly.mcap.partial")
    ours = [ln for ln in err_fly.splitlines() if ln.startswith("formation fly: ")]
    assert len(ours) == 1 and ours[0].startswith(f"formation fly: {partial}: log writer failed: "), \
        err_fly
    assert ": File too large (in " in ours[0]
    assert ours[0].endswith(f"the log up to the failure is {partial} (formation repair {partial})")
    assert partial.exists() and not fly_log.exists()

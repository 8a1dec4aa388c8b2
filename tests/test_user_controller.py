"""Controllers of the user's own (``type: python``), flown for real: the shipped template, the
context their factory is told, the log's record of their file, and bad factories as bad input."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import pytest

import mcap_check
from conftest import REPO, SCENARIOS, run_cli

# Echoes what its factory was told into its internals, and flies straight and level.
ECHO = '''
from formation.interfaces import Commands, ControllerOutput

class Echo:
    def __init__(self, context, *, speed_mps=17.0):
        self.c, self.speed_mps = context, speed_mps
        self.resets = 0

    def reset(self, initial):
        self.resets += 1

    def step(self, inp):
        c = self.c
        return ControllerOutput(Commands(self.speed_mps, 0.0, 100.0), {
            "ctx_agent_id": float(c.agent_id), "ctx_fleet": float(len(c.agent_ids)),
            "ctx_seed": float(c.seed), "ctx_dt_s": c.outer_dt_s, "resets": float(self.resets),
            "ctx_in_scenario_dir": float((c.scenario_dir / "echo.py").is_file()),
            "airspeed_max_mps": c.limits.airspeed_max_mps, "kp_speed": c.gains_speed.kp})

def make(context, **options):
    return Echo(context, **options)
'''


def _scenario(tmp_path: Path, factory: str, options: str = "{}", duration_s: float = 2.0,
              name: str = "user.yaml") -> Path:
    text = (SCENARIOS / "sine_pid.yaml").read_text().replace("duration_s: 100",
                                                             f"duration_s: {duration_s:g}")
    text = text.replace("controller: {type: pid}",
                        f"controller: {{type: python, factory: '{factory}', options: {options}}}")
    path = tmp_path / name
    path.write_text(text)
    return path


def _flown(scenario: Path, out: Path, *extra: str, **run_kw) -> mcap_check.PythonCheck:
    """``formation run`` of ``scenario`` into ``out``, which must succeed; its log, read back."""
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(out), *extra], **run_kw)
    assert proc.returncode == 0, proc.stderr
    return mcap_check.check_with_python_reader(out)


def _state_values(log: mcap_check.PythonCheck, agent: int, key: str) -> list[float]:
    return [msg[key] for _, msg in log.messages[f"/uav{agent}/state"]]


def test_the_shipped_template_flies_the_formation(tmp_path: Path) -> None:
    out, summary = tmp_path / "py.mcap", tmp_path / "py.json"
    proc = run_cli(["run", str(SCENARIOS / "sine_python.yaml"), "--duration", "20",
                    "--no-progress", "--out", str(out), "--summary", str(summary)])
    assert proc.returncode == 0, proc.stderr
    s = json.loads(summary.read_text())
    assert s["status"] == "completed" and s["min_separation_m"] > 10.0
    assert s["join_time_s"] is not None and s["join_time_s"] < 15.0
    log = mcap_check.check_with_python_reader(out)
    # the controller's own internals are logged as the project's are
    along = _state_values(log, 1, "along_track_m")
    assert len(along) == 20 * 50 and abs(along[-1]) < abs(along[0])
    # its file travels with the log, and its hash names the version that flew
    with open(out, "rb") as f:
        from mcap.reader import make_reader

        reader = make_reader(f)
        attached = {a.name: a.data for a in reader.iter_attachments()}
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    source = (SCENARIOS / "controllers" / "pursuit.py").read_bytes()
    assert attached["controllers/pursuit.py"] == source
    import hashlib

    assert meta["run"]["controller_agent2"] == (
        f"controllers/pursuit.py:PursuitController sha256:{hashlib.sha256(source).hexdigest()}")


def test_the_factory_is_told_the_agent_the_fleet_the_seed_and_the_step(tmp_path: Path) -> None:
    (tmp_path / "echo.py").write_text(ECHO)
    scenario = _scenario(tmp_path, "echo.py:make", "{speed_mps: 16.0}")
    log = _flown(scenario, tmp_path / "echo.mcap", "--seed", "7")
    for agent in (1, 2, 3):
        assert set(_state_values(log, agent, "ctx_agent_id")) == {float(agent)}
        assert set(_state_values(log, agent, "ctx_fleet")) == {3.0}
        assert set(_state_values(log, agent, "ctx_seed")) == {7.0}
        assert set(_state_values(log, agent, "ctx_dt_s")) == {0.01}
        assert set(_state_values(log, agent, "resets")) == {1.0}  # reset once, before step
        assert set(_state_values(log, agent, "ctx_in_scenario_dir")) == {1.0}
        assert set(_state_values(log, agent, "airspeed_max_mps")) == {22.0}
    # the option reached it: the commanded airspeed is the logged command
    assert set(_state_values(log, 1, "cmd_airspeed_mps")) == {16.0}


def test_a_module_on_the_path_is_a_factory_too(tmp_path: Path) -> None:
    pkg = tmp_path / "labctl"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "echo.py").write_text(ECHO)
    scenario = _scenario(tmp_path, "labctl.echo:Echo")
    proc = run_cli(["run", str(scenario), "--no-progress", "--no-log", "--summary",
                    str(tmp_path / "s.json")],
                   env={"PYTHONPATH": f"{REPO}{os.pathsep}{tmp_path}"})
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "s.json").read_text())["status"] == "completed"


@pytest.mark.parametrize("factory, options, field, says", [
    ("echo.py", "{}", "factory", "expected FILE.py:NAME or MODULE:NAME"),
    ("missing.py:make", "{}", "factory", "no controller file"),
    ("echo.py:nothing", "{}", "factory", "has no 'nothing'"),
    ("echo.py:ECHO_VALUE", "{}", "factory", "is a int, not a class or function"),
    ("broken.py:make", "{}", "factory", "importing broken.py raised ZeroDivisionError"),
    ("no_such_module_xyz:make", "{}", "factory", "no module 'no_such_module_xyz'"),
    ("echo.py:make", "{bogus: 1}", "options", "unexpected keyword argument 'bogus'"),
    ("echo.py:not_a_controller", "{}", "factory", "which has no reset or step method"),
    # validated "ok", and the first tick raised "reset() missing 1 required positional argument"
    ("echo.py:the_class", "{}", "factory", "returned the class Echo, not an instance of it"),
    ("controllers_pursuit.py:PursuitController", "{lead_s: -1}", "options",
     "raised ValueError: k_speed_per_s >= 0"),
    # a sys.exit() in the user's code ended the command silently, with its exit code (0 here)
    ("exits.py:make", "{}", "factory", "importing exits.py raised SystemExit: 0"),
    ("echo.py:exits", "{}", "options", "echo.py:exits(context, **options) raised SystemExit: 0"),
])
def test_a_factory_that_cannot_build_a_controller_is_bad_input(
        tmp_path: Path, factory: str, options: str, field: str, says: str) -> None:
    (tmp_path / "echo.py").write_text(ECHO + "\nECHO_VALUE = 3\n"
                                      "def not_a_controller(context):\n    return object()\n"
                                      "def the_class(context):\n    return Echo\n"
                                      "def exits(context):\n    import sys\n    sys.exit(0)\n")
    (tmp_path / "broken.py").write_text("x = 1 / 0\n")
    (tmp_path / "exits.py").write_text("import sys\nsys.exit(0)\n")
    (tmp_path / "controllers_pursuit.py").write_bytes(
        (SCENARIOS / "controllers" / "pursuit.py").read_bytes())
    scenario = _scenario(tmp_path, factory, options)
    logs = tmp_path / "logs"
    for command in (["validate", str(scenario)],
                    ["run", str(scenario), "--no-progress", "--out", str(logs / "x.mcap")]):
        proc = run_cli(command, cwd=tmp_path)
        assert proc.returncode == 2, (command, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
        # the file, the line of agent 1's controller, the field
        line = scenario.read_text().splitlines().index(
            next(t for t in scenario.read_text().splitlines() if "type: python" in t)) + 1
        assert f"user.yaml:{line}: agents[0].controller.{field}: " in lines[0], lines[0]
        assert says in lines[0], lines[0]
    assert not logs.exists()


def test_fly_builds_the_scenarios_own_controllers(tmp_path: Path) -> None:
    """The outer loop on a companion computer is the one the simulator flew."""
    import argparse

    from mavlink_support import LOOPBACK, free_udp_port

    from formation.mavlink import fly

    parser = argparse.ArgumentParser()
    fly.configure(parser)
    args = parser.parse_args([str(SCENARIOS / "sine_python.yaml"), "--mavlink",
                              f"udpout:{LOOPBACK}:{free_udp_port()}"])
    flight = fly._Flight(args)
    try:
        assert {type(c.inner).__name__ for c in flight.controllers.values()} == {
            "PursuitController"}
        assert flight.controllers[1].inner.k_speed_per_s == 0.2
    finally:
        for tr in flight.transports:
            tr.close()


def test_fly_tells_the_factory_the_step_it_flies_at(tmp_path: Path) -> None:
    """fly steps at --rate (ControllerInput.dt_s = 1 / rate), but the factory was told the
    scenario's outer-loop step: a controller deriving its filter constants from
    context.outer_dt_s was ten times off on the aircraft at the default 10 Hz."""
    import argparse

    from mavlink_support import LOOPBACK, free_udp_port

    from formation.mavlink import fly

    (tmp_path / "echo.py").write_text(ECHO)
    scenario = _scenario(tmp_path, "echo.py:make")
    parser = argparse.ArgumentParser()
    fly.configure(parser)
    args = parser.parse_args([str(scenario), "--mavlink", f"udpout:{LOOPBACK}:{free_udp_port()}",
                              "--rate", "20"])
    flight = fly._Flight(args)
    try:
        assert {c.inner.c.outer_dt_s for c in flight.controllers.values()} == {0.05}
    finally:
        for tr in flight.transports:
            tr.close()


def test_a_sweep_sets_a_user_controllers_options(tmp_path: Path) -> None:
    (tmp_path / "echo.py").write_text(ECHO)
    scenario = _scenario(tmp_path, "echo.py:make", "{speed_mps: 17.0}")
    out = tmp_path / "sweep"
    proc = run_cli(["sweep", str(scenario), "--seeds", "1", "--no-progress", "--out", str(out),
                    "--set", "agents.0.controller.options.speed_mps=15,19"])
    assert proc.returncode == 0, proc.stderr
    rows = json.loads((out / "sweep.json").read_text())["rows"]
    assert [(r["set.agents.0.controller.options.speed_mps"], r["status"]) for r in rows] == [
        (15, "completed"), (19, "completed")]
    # the seed may matter to a user controller: no "N seeds fly the same run" warning
    assert "fly the same run" not in proc.stderr
    # an option the factory does not take is refused before any run
    proc = run_cli(["sweep", str(scenario), "--seeds", "1", "--no-progress", "--out",
                    str(tmp_path / "sweep2"), "--set", "agents.0.controller.options.bogus=1"])
    assert proc.returncode == 2 and "unexpected keyword argument 'bogus'" in proc.stderr
    assert not (tmp_path / "sweep2").exists()


BROKEN_OUTPUTS = '''
from formation.interfaces import Commands, ControllerOutput

class Returns:
    def __init__(self, context, *, what):
        self.what = what

    def reset(self, initial):
        pass

    def step(self, inp):
        ok = Commands(17.0, 0.0, 100.0)
        return {"tuple": (17.0, 0.0, 100.0),
                "commands": ControllerOutput((17.0, 0.0, 100.0), {}),
                "text_command": ControllerOutput(Commands("17", 0.0, 100.0), {}),
                "text_internal": ControllerOutput(ok, {"mode": "orbit"}),
                "list_internals": ControllerOutput(ok, [1.0]),
                "huge_int": ControllerOutput(Commands(17.0, 0.0, 10 ** 400), {}),
                "many_internals": ControllerOutput(ok, {f"v{i}": 0.0 for i in range(2015)}),
                }[self.what]
'''


@pytest.mark.parametrize("what, says", [
    ("tuple", "returned a tuple, not a formation.interfaces.ControllerOutput"),
    ("commands", "returned commands as a tuple, not a Commands"),
    ("text_command", "commands that are not all numbers"),
    ("text_internal", "internals that are not name: number ('mode': 'orbit')"),
    ("list_internals", "internals as a list, not a mapping of numbers"),
    # passed for numbers, then OverflowError in JSBSim's setter with a traceback
    ("huge_int", "commands with a number no double holds (int too large to convert to float)"),
    # flew unlogged: the log writer refused a state message of 2048 fields
    ("many_internals", "2015 internals: the log's state message holds at most 2014"),
])
def test_a_first_step_that_breaks_the_protocol_is_named_in_one_line(
        tmp_path: Path, what: str, says: str) -> None:
    """An AttributeError or a struct.error from deep in the tick (or the log writer) was all a
    user controller returning the wrong thing got; now the first step is checked."""
    (tmp_path / "broken.py").write_text(BROKEN_OUTPUTS)
    scenario = _scenario(tmp_path, "broken.py:Returns", f"{{what: {what}}}")
    out = tmp_path / "b.mcap"
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(out)])
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    # the file, the line of agent 1's controller, the field that names the code
    line = next(i for i, t in enumerate(scenario.read_text().splitlines(), 1)
                if "type: python" in t)
    assert len(lines) == 1 and lines[0].startswith(
        f"formation run: {scenario}:{line}: agents[0].controller.factory: agent 1's "
        "controller returned ") and says in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
    # bad input: nothing of the run is left, the log it had started included
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.py", "user.yaml"]


def test_a_sweep_keeps_no_log_of_a_run_whose_first_output_breaks_the_protocol(
        tmp_path: Path) -> None:
    """Bad input found at the first tick: `formation run` keeps nothing of such a run, but a
    sweep with --keep-logs left each run's log as runNNNN-seedS.mcap.partial (closed "crashed")."""
    (tmp_path / "broken.py").write_text(BROKEN_OUTPUTS)
    scenario = _scenario(tmp_path, "broken.py:Returns", "{what: tuple}")
    out = tmp_path / "sweep"
    proc = run_cli(["sweep", str(scenario), "--seeds", "2", "--workers", "1", "--keep-logs",
                    "--no-progress", "--out", str(out)])
    assert proc.returncode == 1, proc.stderr
    rows = json.loads((out / "sweep.json").read_text())["rows"]
    assert [r["status"] for r in rows] == ["error", "error"]
    assert all("returned a tuple, not a formation.interfaces.ControllerOutput" in r["error"]
               for r in rows), rows
    assert sorted(p.name for p in (out / "logs").iterdir()) == []


# Flies at the airspeed written in the gains.json beside its own file.
BESIDE_ITS_FILE = '''
import json
from pathlib import Path
from formation.interfaces import Commands, ControllerOutput

class FromItsFolder:
    def __init__(self, context):
        self.speed_mps = json.loads((Path(__file__).parent / "gains.json").read_text())["speed_mps"]

    def reset(self, initial):
        pass

    def step(self, inp):
        return ControllerOutput(Commands(self.speed_mps, 0.0, 100.0), {})
'''


def test_two_copies_of_one_file_in_two_folders_are_two_modules(tmp_path: Path) -> None:
    """The module cache was keyed by the file's stem and content only: agent 2's copy in lab_b/
    was served agent 1's module from lab_a/, whose __file__ read lab_a's gains, and flew them."""
    for folder, speed_mps in (("lab_a", 15.0), ("lab_b", 19.0)):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "ctl.py").write_text(BESIDE_ITS_FILE)
        (tmp_path / folder / "gains.json").write_text(json.dumps({"speed_mps": speed_mps}))
    scenario = _scenario(tmp_path, "lab_a/ctl.py:FromItsFolder")
    text = scenario.read_text()
    first = text.index("lab_a/ctl.py") + 1
    scenario.write_text(text[:first] + text[first:].replace("lab_a/ctl.py", "lab_b/ctl.py", 1))
    log = _flown(scenario, tmp_path / "two.mcap")
    assert set(_state_values(log, 1, "cmd_airspeed_mps")) == {15.0}
    assert set(_state_values(log, 2, "cmd_airspeed_mps")) == {19.0}
    assert set(_state_values(log, 3, "cmd_airspeed_mps")) == {15.0}  # lab_a's, as agent 1


def test_a_package_factory_logs_the_hash_of_the_file_that_defines_it(tmp_path: Path) -> None:
    """``labctl:Echo`` re-exported from labctl/echo.py had labctl/__init__.py's hash logged:
    editing the controller's code left the log's record of it unchanged."""
    import hashlib

    from mcap.reader import make_reader

    pkg = tmp_path / "labctl"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from labctl.echo import Echo\n")
    (pkg / "echo.py").write_text(ECHO)
    scenario = _scenario(tmp_path, "labctl:Echo")
    out = tmp_path / "pkg.mcap"
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(out)],
                   env={"PYTHONPATH": f"{REPO}{os.pathsep}{tmp_path}"})
    assert proc.returncode == 0, proc.stderr
    with open(out, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    digest = hashlib.sha256((pkg / "echo.py").read_bytes()).hexdigest()
    assert meta["run"]["controller_agent1"] == f"labctl:Echo sha256:{digest}"


NAN_LATER = '''
import math
from formation.interfaces import Commands, ControllerOutput

class NanLater:
    def __init__(self, context):
        self.k = 0

    def reset(self, initial):
        pass

    def step(self, inp):
        self.k += 1
        speed_mps = math.nan if self.k >= 30 else 17.0  # 0.0 / 0.0 as numpy gives it
        return ControllerOutput(Commands(speed_mps, 0.0, 100.0), {})
'''


def test_a_non_finite_command_is_named_in_the_loss_it_causes(tmp_path: Path) -> None:
    """A python controller's NaN command passes the clip to its limits: it made JSBSim's state NaN
    and the event said only "agent 1 lost: nan", as a failure of the simulator's own would."""
    (tmp_path / "nan.py").write_text(NAN_LATER)
    scenario = _scenario(tmp_path, "nan.py:NanLater")
    summary = tmp_path / "s.json"
    proc = run_cli(["run", str(scenario), "--no-progress", "--no-log", "--summary", str(summary)])
    assert proc.returncode == 1, proc.stderr
    s = json.loads(summary.read_text())
    assert s["status"] == "aircraft_lost"
    lost = [e["message"] for e in s["events"] if e["name"] == "aircraft_lost"]
    assert lost and all(m.startswith(f"agent {i} lost: ") for i, m in zip((1, 2, 3), lost))
    assert all(m.endswith("(its python controller commanded Commands(airspeed_mps=nan, "
                          "turn_rate_rps=0.0, altitude_m=100.0))") for m in lost), lost


PICKLES_ITS_GAINS = '''
import pickle
from dataclasses import dataclass
from formation.interfaces import Commands, ControllerOutput

@dataclass
class Gains:
    speed_mps: float

class Ctl:
    def __init__(self, context):
        # a copy through pickle, as a controller checkpointing its state makes one
        self.gains = pickle.loads(pickle.dumps(Gains(16.0)))

    def reset(self, initial):
        pass

    def step(self, inp):
        return ControllerOutput(Commands(self.gains.speed_mps, 0.0, 100.0), {})
'''


def test_a_file_with_a_dot_in_its_stem_is_a_module_pickle_can_find(tmp_path: Path) -> None:
    """lab_v1.2.py was imported as module "formation_user_controller_lab_v1.2_<hash>", a
    submodule of a package that does not exist: pickling its classes raised PicklingError."""
    (tmp_path / "lab_v1.2.py").write_text(PICKLES_ITS_GAINS)
    scenario = _scenario(tmp_path, "lab_v1.2.py:Ctl")
    proc = run_cli(["run", str(scenario), "--no-progress", "--no-log", "--summary",
                    str(tmp_path / "s.json")])
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "s.json").read_text())["status"] == "completed"


SPEED_FROM_A_CONSTANT = '''
from formation.interfaces import Commands, ControllerOutput
SPEED_MPS = {speed}

class Ctl:
    def __init__(self, context):
        pass

    def reset(self, initial):
        pass

    def step(self, inp):
        return ControllerOutput(Commands(SPEED_MPS, 0.0, 100.0), {{}})
'''


def test_a_gain_edited_within_the_second_flies_the_edited_code(tmp_path: Path) -> None:
    """The file was run by the import machinery, from __pycache__/ctl.pyc while the file's size
    and whole-second mtime matched it: a tuning loop's same-size edit within the second flew
    the old gain, while the log attached (and hashed) the new file."""
    ctl = tmp_path / "ctl.py"
    scenario = _scenario(tmp_path, "ctl.py:Ctl")
    env = {"PYTHONDONTWRITEBYTECODE": ""}  # as a user's Python does: bytecode is cached
    ctl.write_text(SPEED_FROM_A_CONSTANT.format(speed="15.0"))
    os.utime(ctl, (1_700_000_000.2, 1_700_000_000.2))
    assert run_cli(["validate", str(scenario)], env=env).returncode == 0
    ctl.write_text(SPEED_FROM_A_CONSTANT.format(speed="19.0"))
    os.utime(ctl, (1_700_000_000.7, 1_700_000_000.7))  # the same second, the same size
    log = _flown(scenario, tmp_path / "edited.mcap", env=env)
    assert set(_state_values(log, 1, "cmd_airspeed_mps")) == {19.0}


CONSUMES_ITS_SCHEDULE = '''
from formation.interfaces import Commands, ControllerOutput

class Schedule:
    def __init__(self, context, *, speeds_mps):
        self.speed_mps = speeds_mps.pop(0)  # its own list, to consume

    def reset(self, initial):
        pass

    def step(self, inp):
        return ControllerOutput(Commands(self.speed_mps, 0.0, 100.0), {})
'''


def test_a_factory_consuming_a_list_option_leaves_the_scenarios_alone(tmp_path: Path) -> None:
    """The factory was handed the scenario's own list: its pop() left the log's scenario.json
    saying [16.0, 17.0], and a sweep, which builds each grid point's controllers to check
    them before flying, flew 16.0 where `formation run` flew 15.0."""
    from mcap.reader import make_reader

    (tmp_path / "schedule.py").write_text(CONSUMES_ITS_SCHEDULE)
    scenario = _scenario(tmp_path, "schedule.py:Schedule", "{speeds_mps: [15.0, 16.0, 17.0]}")
    out = tmp_path / "run.mcap"
    log = _flown(scenario, out)
    with open(out, "rb") as f:
        logged = [json.loads(a.data) for a in make_reader(f).iter_attachments()
                  if a.name == "scenario.json"][0]
    assert logged["agents"][0]["controller"]["options"] == {"speeds_mps": [15.0, 16.0, 17.0]}
    assert set(_state_values(log, 2, "cmd_airspeed_mps")) == {15.0}
    sweep = tmp_path / "sweep"
    proc = run_cli(["sweep", str(scenario), "--seeds", "1", "--workers", "1", "--keep-logs",
                    "--no-progress", "--out", str(sweep)])
    assert proc.returncode == 0, proc.stderr
    (flown,) = sorted((sweep / "logs").glob("*.mcap"))
    assert set(_state_values(mcap_check.check_with_python_reader(flown), 1,
                             "cmd_airspeed_mps")) == {15.0}


def test_a_controller_file_imports_the_modules_beside_it(tmp_path: Path) -> None:
    """A lab's controller in two files: `import lab_gains` beside it was found only when the
    run started in that folder (python -m puts the working folder on the path)."""
    lab = tmp_path / "lab"
    lab.mkdir()
    (lab / "lab_gains.py").write_text("SPEED_MPS = 16.5\n")
    (lab / "ctl.py").write_text(ECHO.replace(
        "from formation.interfaces import Commands, ControllerOutput",
        "from formation.interfaces import Commands, ControllerOutput\nimport lab_gains"
    ).replace("def make(context, **options):\n    return Echo(context, **options)",
              "def make(context):\n    return Echo(context, speed_mps=lab_gains.SPEED_MPS)"))
    scenario = _scenario(lab, "ctl.py:make")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    log = _flown(scenario, tmp_path / "o.mcap", cwd=elsewhere)
    assert set(_state_values(log, 1, "cmd_airspeed_mps")) == {16.5}


BEYOND_LIMITS = '''
from formation.interfaces import Commands, ControllerOutput

class Beyond:
    def __init__(self, context):
        pass

    def reset(self, initial):
        pass

    def step(self, inp):
        return ControllerOutput(Commands(40.0, -3.0, 5.0), {})
'''


def test_a_user_controllers_commands_are_clipped_to_the_airframes_limits(tmp_path: Path) -> None:
    """formation fly clips what it sends to the aircraft (as ArduPlane holds its limits); the
    simulator flew a python controller's 40 m/s, -3 rad/s and 5 m as returned, so one flight
    flew two ways. ranger_ex: 11-22 m/s, 0.5 rad/s, floor 30 m."""
    (tmp_path / "beyond.py").write_text(BEYOND_LIMITS)
    scenario = _scenario(tmp_path, "beyond.py:Beyond", duration_s=1.0)
    log = _flown(scenario, tmp_path / "b.mcap")
    from formation.airframe import load_airframe

    lim = load_airframe("ranger_ex").gains.limits
    for agent in (1, 2, 3):
        assert set(_state_values(log, agent, "cmd_airspeed_mps")) == {lim.airspeed_max_mps}
        assert set(_state_values(log, agent, "cmd_turn_rate_rps")) == {-lim.turn_rate_max_rps}
        assert set(_state_values(log, agent, "cmd_altitude_m")) == {lim.altitude_min_m}


# Flies straight and level, then fails at at_s: raises (its own line, deep in the standard
# library's json, or in the formation package it calls), returns None, or logs an object.
FAILS_LATER = '''
import json
from formation.frames import wrap_pi
from formation.interfaces import Commands, ControllerOutput

class Gain:
    pass

class Unprintable(Exception):
    def __str__(self):
        return f"{self.args[0]} at {self.args[1]}"  # raised with one argument: IndexError

class FailsLater:
    def __init__(self, context, *, at_s=1.0, how="raise"):
        self.at_s, self.how = at_s, how

    def reset(self, initial):
        pass

    def step(self, inp):
        if inp.time_s >= self.at_s:
            if self.how == "raise":
                return 1 / 0
            if self.how == "json":
                return json.loads("not json")
            if self.how == "formation":
                wrap_pi("north")
            if self.how == "object":
                return ControllerOutput(Commands(17.0, 0.0, 100.0), {"x": Gain()})
            if self.how == "exit":
                raise SystemExit(0)
            if self.how == "huge":
                return ControllerOutput(Commands(17.0, 0.0, 100.0), {"x": 10 ** 400})
            if self.how == "unprintable":
                raise Unprintable("what went wrong")
            return None
        return ControllerOutput(Commands(17.0, 0.0, 100.0), {"x": 1.0})
'''


def _line_of(text: str, needle: str) -> int:
    return next(i for i, t in enumerate(text.splitlines(), 1) if needle in t)


@pytest.mark.parametrize("how, says", [
    ("raise", "raised ZeroDivisionError: division by zero at fails.py:{raise} in step"),
    # located at the user's line, not inside json/decoder.py
    ("json", "raised JSONDecodeError: Expecting value: line 1 column 1 (char 0) at "
             "fails.py:{json} in step"),
    ("none", "returned a NoneType, not a formation.interfaces.ControllerOutput"),
    # a sys.exit() ended the run silently with exit 0, the log left as .partial
    ("exit", "raised SystemExit: 0 at fails.py:{exit} in step"),
    # struct.error in the log writer's packing, with a traceback
    ("huge", "returned internals with a number no double holds ('x': int too large to "
             "convert to float)"),
    # an exception whose __str__ raised: the simulator's traceback, the log left as .partial
    ("unprintable", "raised Unprintable: <exception str() failed> at fails.py:{unprintable} "
                    "in step"),
])
def test_a_controller_failing_mid_flight_fails_the_flight_and_keeps_its_log(
        tmp_path: Path, how: str, says: str) -> None:
    """A python controller that raised at 1 s (or returned None there) ended `formation run`
    with a traceback through the simulator's own frames, no summary, and the log left as
    .partial. Now the flight fails there with the status controller_failed, exit 1, one line
    naming the agent, the time and the user's line, and keeps its log (the user's traceback in
    its /events) and summary."""
    (tmp_path / "fails.py").write_text(FAILS_LATER)
    says = says.format(**{"raise": _line_of(FAILS_LATER, "1 / 0"),
                          "json": _line_of(FAILS_LATER, "json.loads("),
                          "exit": _line_of(FAILS_LATER, "raise SystemExit(0)"),
                          "unprintable": _line_of(FAILS_LATER, "raise Unprintable(")})
    scenario = _scenario(tmp_path, "fails.py:FailsLater", f"{{how: {how}}}")
    out, summary = tmp_path / "f.mcap", tmp_path / "f.json"
    proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(out),
                    "--summary", str(summary)])
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"formation run: agent 1's python controller {says}"), proc.stderr
    assert "t=1.00 s" in lines[0]
    assert ("traceback in the" in lines[0]) == (how not in ("none", "huge")), lines[0]
    s = json.loads(summary.read_text())
    assert s["status"] == "controller_failed" and s["sim_time_s"] == 1.0
    assert not (tmp_path / "f.mcap.partial").exists()
    log = mcap_check.check_with_python_reader(out)
    assert log.metadata["summary"]["status"] == "controller_failed"
    # flown up to the tick it failed in, not that tick
    assert max(m["time_s"] for _, m in log.messages["/uav1/state"]) < 1.0
    events = {m["name"]: m["message"] for _, m in log.messages["/events"]}
    assert events["controller_failed"] == lines[0].removeprefix("formation run: ").split(
        " (traceback")[0]
    if how in ("none", "huge"):
        assert "controller_traceback" not in events
    else:
        tb = events["controller_traceback"]
        assert tb.startswith("Traceback") and 'File "fails.py", line' in tb
        assert "orchestrator.py" not in tb and "plugin.py" not in tb  # the user's frames only


def test_without_a_log_or_summary_the_traceback_goes_to_the_terminal(tmp_path: Path) -> None:
    (tmp_path / "fails.py").write_text(FAILS_LATER)
    scenario = _scenario(tmp_path, "fails.py:FailsLater")
    proc = run_cli(["run", str(scenario), "--no-progress", "--no-log"])
    assert proc.returncode == 1, proc.stderr
    first, *rest = proc.stderr.strip().splitlines()
    assert first.startswith("formation run: agent 1's python controller raised "
                            "ZeroDivisionError") and "traceback in" not in first
    assert rest[0] == "Traceback (most recent call last):" and rest[-1].startswith(
        "ZeroDivisionError"), proc.stderr


def test_a_sweep_tables_a_failing_controllers_runs_with_the_reason(tmp_path: Path) -> None:
    """Each failed run's row says what failed where; its figures (of a flight its code cut
    short) stay out of the statistics, as an interrupted run's: a 0.5 s failure was the worst
    simulated time and packet count, and its join the worst "never"."""
    (tmp_path / "fails.py").write_text(FAILS_LATER)
    scenario = _scenario(tmp_path, "fails.py:FailsLater", "{at_s: 9}")
    out = tmp_path / "sweep"
    proc = run_cli(["sweep", str(scenario), "--seeds", "2", "--out", str(out), "--workers", "1",
                    "--no-progress", "--set", "agents.1.controller.options.at_s=0.5,9"])
    assert proc.returncode == 1, proc.stderr
    doc = json.loads((out / "sweep.json").read_text())
    rows = doc["rows"]
    assert [(r["status"], r["sim_time_s"]) for r in rows] == [("controller_failed", 0.5)] * 2 \
        + [("completed", 2.0)] * 2
    assert all(r["error"].startswith("agent 2's python controller raised ZeroDivisionError")
               for r in rows[:2]) and rows[2]["error"] is None, rows
    stats = doc["statistics"]
    assert stats["sim_time_s"]["worst"] == 2.0 and stats["sim_time_s"]["missing"] == 2, stats
    # the completed runs are too short to join; the failed ones are not counted
    assert stats["join_time_s"]["never"] == 2, stats["join_time_s"]


@pytest.mark.parametrize("how", ["raise", "object"])
def test_a_failed_flights_log_is_the_same_in_any_folder(tmp_path: Path, how: str) -> None:
    """The traceback kept in the log named the files by their absolute paths, and a logged
    object's repr held its memory address: the same scenario gave a different log in another
    folder, or in the same one the next time."""
    digests = set()
    for folder in ("a", "b", "b"):
        d = tmp_path / folder
        d.mkdir(exist_ok=True)
        (d / "fails.py").write_text(FAILS_LATER)
        scenario = _scenario(d, "fails.py:FailsLater", f"{{how: {how}}}")
        proc = run_cli(["run", str(scenario), "--no-progress", "--out", str(d / "f.mcap")],
                       cwd=d)
        assert proc.returncode == 1, proc.stderr
        digests.add(hashlib.sha256((d / "f.mcap").read_bytes()).hexdigest())
        log = mcap_check.check_with_python_reader(d / "f.mcap")
        texts = [m["message"] for _, m in log.messages["/events"]]
        assert not any(str(tmp_path) in t or "0x" in t for t in texts), texts
    assert len(digests) == 1
    if how == "raise":
        assert 'File "fails.py", line' in next(t for t in texts if t.startswith("Traceback"))
    else:
        assert "internals that are not name: number ('x': a Gain)" in texts[1], texts


def test_the_users_line_is_found_through_a_symlinked_checkout(tmp_path: Path) -> None:
    """A controller that fails inside the formation package it calls is located at its own line;
    with formation imported through a symlink, the package's frames passed for the user's and
    the line named was formation/frames.py's."""
    (tmp_path / "fails.py").write_text(FAILS_LATER)
    scenario = _scenario(tmp_path, "fails.py:FailsLater", "{how: formation}")
    link = tmp_path / "checkout"
    link.symlink_to(REPO, target_is_directory=True)
    proc = run_cli(["run", str(scenario), "--no-progress", "--no-log"], cwd=tmp_path,
                   env={"PYTHONPATH": str(link)})
    assert proc.returncode == 1, proc.stderr
    line = _line_of(FAILS_LATER, 'wrap_pi("north")')
    assert f" at fails.py:{line} in step, t=1.00 s" in proc.stderr.splitlines()[0], proc.stderr
    # the traceback names the package's file by its import path, as it is printed here
    assert 'File "formation/frames.py"' in proc.stderr, proc.stderr


def test_a_controller_failure_survives_pickling() -> None:
    """A sweep worker's exception travels pickled: keyword-only arguments made this one a
    TypeError on the way."""
    import pickle

    from formation.errors import ControllerFailure

    exc = ControllerFailure("agent 1's python controller raised X", agent_id=1, time_s=2.5,
                            details="Traceback ...")
    back = pickle.loads(pickle.dumps(exc))
    assert (type(back), str(back), back.agent_id, back.time_s, back.details) == (
        ControllerFailure, str(exc), 1, 2.5, "Traceback ...")


def test_a_ground_station_hears_the_failure_in_one_line_not_the_traceback(tmp_path: Path) -> None:
    """Live telemetry (--mavlink): the controller_failed event goes to the GCS as STATUSTEXT,
    as every event does; the multi-line traceback, which names no agent, went to every
    aircraft in 50-character chunks."""
    from mavlink_support import ground_station_hears

    (tmp_path / "fails.py").write_text(FAILS_LATER)
    scenario = _scenario(tmp_path, "fails.py:FailsLater")
    rc, stderr, msgs = ground_station_hears([str(scenario), "--realtime", "4", "--no-log",
                                             "--no-progress"])
    assert rc == 1, stderr
    texts = [(m.get_srcSystem(), m.text) for m in msgs if m.get_type() == "STATUSTEXT"]
    assert any(sid == 1 and t.startswith("agent 1's python controller raised ZeroDivision")
               for sid, t in texts), texts
    assert not any("Traceback" in t or "fails.py\"" in t for _, t in texts), texts


NUMPY_NUMBERS = '''
import numpy as np
from fractions import Fraction
from formation.interfaces import Commands, ControllerOutput

class NumpyNumbers:
    def __init__(self, context):
        pass

    def reset(self, initial):
        pass

    def step(self, inp):
        return ControllerOutput(Commands(np.float32(17.0), np.int64(0), Fraction(200, 2)),
                                {"flag": np.bool_(True), "half": Fraction(1, 2), "b": False})
'''


def test_numpy_and_python_scalars_are_numbers_and_are_logged_as_doubles(tmp_path: Path) -> None:
    """A numpy boolean (not a numbers.Real) was refused as "a bool"; the docs call every numpy
    scalar a number."""
    (tmp_path / "np.py").write_text(NUMPY_NUMBERS)
    log = _flown(_scenario(tmp_path, "np.py:NumpyNumbers"), tmp_path / "np.mcap")
    for key, value in (("flag", 1.0), ("half", 0.5), ("b", 0.0), ("cmd_altitude_m", 100.0)):
        assert set(_state_values(log, 1, key)) == {value}, key


def test_options_left_empty_are_no_options(tmp_path: Path) -> None:
    """`options:` with every option commented out (YAML's null) was refused as "Input should be
    a valid dictionary"."""
    (tmp_path / "echo.py").write_text(ECHO)
    scenario = _scenario(tmp_path, "echo.py:make", "null")
    proc = run_cli(["validate", str(scenario)])
    assert proc.returncode == 0, proc.stderr


# Pops the nearest neighbour it is given, as a controller that handles one at a time would.
POPS_NEIGHBOURS = '''
import math
from formation.interfaces import Commands, ControllerOutput

class PopsNearest:
    def __init__(self, context):
        pass

    def reset(self, initial):
        initial.neighbours.clear()

    def step(self, inp):
        heard = len(inp.neighbours)
        own = inp.own.position_ned_m
        inp.neighbours.sort(key=lambda m: math.dist(m.position_ned_m, own))
        if inp.neighbours:
            inp.neighbours.pop(0)
        return ControllerOutput(Commands(17.0, 0.0, 100.0), {"heard": heard})
'''


def test_a_controller_that_edits_its_neighbours_list_changes_no_later_tick(
        tmp_path: Path) -> None:
    """The radio's list of neighbours was handed to the controller itself: popping one of the
    two each tick left it none on the next ticks (until the next broadcast), and the log's
    fleet state, which reads the same list, was told the agents heard no one."""
    (tmp_path / "pops.py").write_text(POPS_NEIGHBOURS)
    log = _flown(_scenario(tmp_path, "pops.py:PopsNearest"), tmp_path / "pops.mcap")
    for agent in (1, 2, 3):
        assert set(_state_values(log, agent, "heard")) == {2.0}, agent


# Reads its inputs, then writes over every record it was given.
VANDAL = '''
from formation.interfaces import Commands, ControllerOutput

class Vandal:
    def __init__(self, context):
        pass

    def reset(self, initial):
        self.step(initial)

    def step(self, inp):
        seen = {"ref_speed": inp.reference.speed_mps, "ref_north": inp.reference.position_ned_m[0],
                "far_neighbour": max([abs(m.position_ned_m[0]) for m in inp.neighbours],
                                     default=0.0),
                "own_north": inp.own.position_ned_m[0], "target_north": inp.targets.main_ned_m[0]}
        inp.own.position_ned_m = (1e6, 1e6, 1e6)
        inp.reference.speed_mps = 0.0
        inp.reference.position_ned_m = (1e6, 1e6, 1e6)
        inp.targets.main_ned_m = (1e6, 1e6, 1e6)
        for m in inp.neighbours:
            m.position_ned_m = (1e6, 1e6, 1e6)
        return ControllerOutput(Commands(17.0, 0.0, 100.0), seen)
'''


def test_a_controller_that_writes_over_its_inputs_changes_nothing_else(tmp_path: Path) -> None:
    """The records a controller is given were the simulator's own: a controller that wrote
    over its estimate, the reference, its targets or a neighbour's message changed the log
    (the reference's path and speed, the estimate, the target point) and what the agents
    stepped after it, and the radio's messages, were given."""
    (tmp_path / "vandal.py").write_text(VANDAL)
    log = _flown(_scenario(tmp_path, "vandal.py:Vandal"), tmp_path / "vandal.mcap")
    ref = [msg for _, msg in log.messages["/reference/state"]]
    assert {m["speed_mps"] for m in ref} == {17.0}, "the log's reference was written over"
    assert max(abs(m["north_m"]) for m in ref) < 1e3
    for agent in (1, 2, 3):
        assert set(_state_values(log, agent, "ref_speed")) == {17.0}, agent
        assert max(map(abs, _state_values(log, agent, "ref_north"))) < 1e3, agent
        assert max(_state_values(log, agent, "far_neighbour")) < 1e3, agent
        for key in ("own_north", "est_north_m", "target_north", "target_north_m"):
            assert max(map(abs, _state_values(log, agent, key))) < 1e3, (agent, key)
    # it heard the others all along (2 s at 10 Hz)
    assert max(_state_values(log, 3, "far_neighbour")) > 0.0


# Finds its own point among the fleet's by its place in context.agent_ids.
FINDS_ITS_POINT = '''
import math
from formation.interfaces import Commands, ControllerOutput

class FindsItsPoint:
    def __init__(self, context):
        self.index = context.agent_ids.index(context.agent_id)

    def reset(self, initial):
        pass

    def step(self, inp):
        mine = inp.targets.all_main_ned_m[self.index]
        return ControllerOutput(Commands(17.0, 0.0, 100.0),
                                {"off_own_point_m": math.dist(mine, inp.targets.main_ned_m)})
'''


def test_the_fleets_points_are_in_the_order_of_the_contexts_agent_ids(tmp_path: Path) -> None:
    """ControllerContext.agent_ids is the fleet in scenario order (as `fly` lists the points
    too), but `run` handed targets.all_main_ned_m sorted by id: with agent 2 listed first,
    agents 1 and 2 each found the other's point at their place."""
    import yaml

    (tmp_path / "finds.py").write_text(FINDS_ITS_POINT)
    doc = yaml.safe_load(_scenario(tmp_path, "finds.py:FindsItsPoint").read_text())
    doc["agents"] = [doc["agents"][1], doc["agents"][0], doc["agents"][2]]
    scenario = tmp_path / "reordered.yaml"
    scenario.write_text(yaml.safe_dump(doc, sort_keys=False))
    log = _flown(scenario, tmp_path / "reordered.mcap")
    for agent in (1, 2, 3):
        assert set(_state_values(log, agent, "off_own_point_m")) == {0.0}, agent

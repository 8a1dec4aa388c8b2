"""README "Adding an airframe", followed as a user does it: a copy of ranger_ex made heavier in
a folder of one's own named by FORMATION_AIRCRAFT_PATH, with the gains.yaml it was copied with.
Real JSBSim and the real airframe files, through the command line."""

from __future__ import annotations

import pathlib
import re
import shutil
import subprocess
import sys

import pytest

from formation.airframe import load_airframe
from formation.cli import main
from formation.errors import AirframeError

REPO = pathlib.Path(__file__).resolve().parents[1]


def _new_airframe(root: pathlib.Path, name: str, mass_kg: float) -> pathlib.Path:
    """The README's steps: systems/ copied, ranger_ex copied and renamed, mass edited."""
    shutil.copytree(REPO / "aircraft" / "systems", root / "systems")
    folder = root / name
    shutil.copytree(REPO / "aircraft" / "ranger_ex", folder)
    (folder / "ranger_ex.xml").rename(folder / f"{name}.xml")
    model = folder / f"{name}.xml"
    text = model.read_text()
    for old, new in (('<fdm_config name="ranger_ex"', f'<fdm_config name="{name}"'),
                     ('<emptywt unit="KG"> 2.8 </emptywt>',
                      f'<emptywt unit="KG"> {mass_kg} </emptywt>')):
        assert old in text, old
        text = text.replace(old, new)
    model.write_text(text)
    return folder


def test_unknown_gain_error_lists_each_known_gain_once(tmp_path):
    folder = _new_airframe(tmp_path, "my_uav", 2.8)
    gains = folder / "gains.yaml"
    gains.write_text(gains.read_text().replace("  speed_kp:", "  sped_kp:", 1))
    with pytest.raises(AirframeError) as info:
        load_airframe("my_uav", root=tmp_path)
    known = re.search(r"known: ([^)]*)\)", str(info.value)).group(1).split(", ")
    assert "speed_kp" in known
    assert len(known) == len(set(known)), known


@pytest.fixture()
def heavy_root(tmp_path, monkeypatch) -> pathlib.Path:
    # 7 kg on the 2.8 kg airframe's wing: the stall (~16.4 m/s) is above the 16 m/s cruise
    # of the gains.yaml copied with it
    _new_airframe(tmp_path, "heavy", 7.0)
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(tmp_path))
    return tmp_path


@pytest.mark.parametrize("command", ["steps", "envelope"])
def test_a_cruise_below_the_new_stall_is_one_line_naming_the_cause_and_the_gains_file(
        heavy_root, command, capsys):
    assert main([command, "heavy"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "below the stall speed" in err, err
    assert "limits.cruise_airspeed_mps" in err and str(heavy_root / "heavy" / "gains.yaml") in err


def test_envelope_says_how_high_above_sea_level_it_was_computed(tmp_path, monkeypatch, capsys):
    # true airspeeds depend on the density: "at 100 m" is not enough to compare its stall
    # speed with a scenario's start (the shipped ones have their origin at 1100 m MSL)
    _new_airframe(tmp_path, "my_uav", 3.9)
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(tmp_path))
    assert main(["envelope", "my_uav", "--altitude", "800", "--rate", "100"]) == 0
    out = capsys.readouterr().out
    header = out.splitlines()[0]
    assert "at 800 m above an origin at 400 m MSL (1200 m MSL" in header, header


def test_derive_py_in_a_copy_rewrites_the_new_airframes_model_file(tmp_path):
    # the copied model's header says to edit derive.py and rerun it: in the copy that wrote a
    # ranger_ex.xml nothing reads, and my_uav.xml kept flying the old mass
    folder = _new_airframe(tmp_path, "my_uav", 2.8)
    derive = folder / "derive.py"
    text = derive.read_text()
    assert '"mass_kg": 2.8,' in text
    derive.write_text(text.replace('"mass_kg": 2.8,', '"mass_kg": 3.92,', 1))
    out = subprocess.run([sys.executable, str(derive)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert not (folder / "ranger_ex.xml").exists()
    model = (folder / "my_uav.xml").read_text()
    assert "<emptywt unit=\"KG\"> 3.92 </emptywt>" in model
    assert '<fdm_config name="my_uav"' in model
    assert load_airframe("my_uav", root=tmp_path).model_file == folder / "my_uav.xml"


def test_a_scenario_naming_the_new_airframe_in_a_shell_without_the_export_says_so(
        tmp_path, monkeypatch, capsys):
    # README: export FORMATION_AIRCRAFT_PATH=~/airframes, then name the airframe in a
    # scenario; in a new terminal the export is gone and validate only said "unknown airframe"
    _new_airframe(tmp_path / "airframes", "my_uav", 3.9)
    scenario = tmp_path / "my_sine.yaml"
    scenario.write_text((REPO / "scenarios" / "sine_pid.yaml").read_text()
                        .replace("airframe: ranger_ex", "airframe: my_uav"))
    monkeypatch.delenv("FORMATION_AIRCRAFT_PATH", raising=False)
    assert main(["validate", str(scenario)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown airframe 'my_uav'" in err
    assert "FORMATION_AIRCRAFT_PATH is not set" in err, err
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(tmp_path / "airframes"))
    assert main(["validate", str(scenario)]) == 0


def test_steps_of_the_new_airframe_without_the_export_says_so(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("FORMATION_AIRCRAFT_PATH", raising=False)
    assert main(["steps", "my_uav_not_shipped"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "FORMATION_AIRCRAFT_PATH is not set" in err, err


def test_an_airframe_given_as_a_path_says_how_to_name_it(tmp_path, monkeypatch, capsys):
    # `formation tune ~/airframes/my_uav` (or `my_uav/` from the shell's completion) said
    # "no /home/.../my_uav.xml", a file nobody looks for, and not how to fly a folder of one's own
    folder = _new_airframe(tmp_path, "my_uav", 2.8)
    monkeypatch.delenv("FORMATION_AIRCRAFT_PATH", raising=False)
    assert main(["steps", str(folder)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"set FORMATION_AIRCRAFT_PATH={tmp_path.resolve()}" in err, err
    assert "name it 'my_uav'" in err and f"no {tmp_path / 'my_uav.xml'}" not in err, err
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    assert main(["tune", "my_uav/", "--no-outer"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "name it 'my_uav'" in err, err
    assert not (tmp_path / "logs").exists()


def test_a_root_set_to_the_airframe_folder_itself_says_which_folder_to_name(
        tmp_path, monkeypatch, capsys):
    # export FORMATION_AIRCRAFT_PATH=~/airframes/my_uav: "known airframes: none", no reason
    folder = _new_airframe(tmp_path, "my_uav", 2.8)
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(folder))
    assert main(["steps", "my_uav"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{folder.resolve()} is itself an airframe folder" in err, err
    assert f"systems/ ({tmp_path.resolve()})" in err, err


# --------------------------------------------------------------- an airframe with a high floor

def _high_floor_root(tmp_path, monkeypatch, floor_m: float = 150.0) -> pathlib.Path:
    """A copy of ranger_ex whose limits.altitude_min_m is above the 100 m the standard
    manoeuvres fly, as a user setting a floor for a site with obstacles would write it."""
    folder = _new_airframe(tmp_path, "my_uav", 2.8)
    gains = folder / "gains.yaml"
    text = gains.read_text()
    assert "  altitude_min_m: 30.0\n" in text
    gains.write_text(text.replace("  altitude_min_m: 30.0\n", f"  altitude_min_m: {floor_m}\n"))
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(tmp_path))
    return tmp_path


def test_tune_flies_the_inner_steps_above_a_floor_higher_than_100_m(tmp_path, monkeypatch):
    # tune and steps trimmed and stepped at 100 m whatever the floor: with a floor at 150 m
    # every inner-loop step flew 50 m below the altitude the airframe's limits allow
    from formation.tune import fly_inner

    _high_floor_root(tmp_path, monkeypatch)
    airframe = load_airframe("my_uav")
    for channel in ("airspeed", "turn_rate", "altitude"):
        flight = fly_inner(airframe, channel, rate_hz=100.0)
        assert flight["lost"] is None
        assert flight["command"]["altitude_m"] >= 150.0 + 20.0, (channel, flight["command"])
        assert min(flight["trace"]["altitude"]) > 150.0 + 15.0, channel


def test_steps_starts_above_a_floor_higher_than_100_m_and_says_where(
        tmp_path, monkeypatch, capsys):
    from formation.stepresponse import altitude_step

    _high_floor_root(tmp_path, monkeypatch)
    m = altitude_step(load_airframe("my_uav"), integration_rate_hz=100.0)
    # from 170 m (20 m above the floor) up the 20 m step
    assert m.final_value_m == pytest.approx(190.0, abs=1.0), m
    assert main(["steps", "my_uav", "--rate", "100"]) in (0, 1)
    header = capsys.readouterr().out.splitlines()[0]
    assert "from trim at cruise, 170 m" in header, header


def test_tune_joins_and_turns_at_the_altitude_written_above_a_high_floor(tmp_path, monkeypatch):
    # the join and the turn flew a 100 m reference: the PIDs clipped its altitude up to the
    # 150 m floor, so both manoeuvres began with a 50 m climb, and the outer-loop figures (and
    # --auto --loop outer's gains) measured that climb
    from formation.orchestrator import Simulation
    from formation.scenario import LoadedScenario, Scenario
    from formation.tune import outer_scenario
    from formation.yamlsrc import SourcedDocument

    _high_floor_root(tmp_path, monkeypatch)
    airframe = load_airframe("my_uav")

    class Heights:
        def __init__(self):
            self.command_m, self.flown_m = [], []

        def on_tick(self, snap):
            for aid, st in snap.states.items():
                self.command_m.append(snap.outputs[aid].commands.altitude_m)
                self.flown_m.append(-st.position_ned_m[2])

        def on_event(self, *args):
            pass

        def close(self):
            pass

    for manoeuvre in ("join", "turn"):
        data = outer_scenario(airframe, manoeuvre)
        data["duration_s"] = 15.0
        written_m = data["reference"]["altitude_m"]
        assert written_m >= 150.0
        doc = SourcedDocument(data=data, lines={}, source=f"<tune {manoeuvre}>")
        loaded = LoadedScenario(Scenario.model_validate(data), doc, tmp_path / "tune.yaml")
        heights = Heights()
        Simulation(loaded, log_path=None, observers=[heights]).run()
        assert heights.command_m and all(c == written_m for c in heights.command_m), manoeuvre
        assert max(abs(h - written_m) for h in heights.flown_m) < 2.0, manoeuvre


def test_envelope_defaults_to_the_height_steps_flies_above_a_high_floor(
        tmp_path, monkeypatch, capsys):
    _high_floor_root(tmp_path, monkeypatch)
    assert main(["envelope", "my_uav", "--rate", "100"]) == 0
    header = capsys.readouterr().out.splitlines()[0]
    assert "at 170 m above an origin at 400 m MSL" in header, header


def _my_sine(tmp_path, airframe: str = "my_uav") -> pathlib.Path:
    scenario = tmp_path / "my_sine.yaml"
    scenario.write_text((REPO / "scenarios" / "sine_pid.yaml").read_text()
                        .replace("airframe: ranger_ex", f"airframe: {airframe}"))
    return scenario


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_a_reference_below_the_airframes_floor_is_refused(tmp_path, monkeypatch, capsys):
    # the controllers clip the altitude command up to limits.altitude_min_m: a scenario at
    # 100 m with a 150 m floor flew at 150 m without a word
    _high_floor_root(tmp_path, monkeypatch)
    scenario = _my_sine(tmp_path)
    assert main(["validate", str(scenario)]) == 2
    err = _one_line_error(capsys)
    line = scenario.read_text().splitlines().index("  altitude_m: 100.0") + 1
    assert f"{scenario}:{line}: reference.altitude_m:" in err, err
    assert "100 m, below agent 1's my_uav floor (150 m, its limits.altitude_min_m)" in err, err
    out = tmp_path / "run.mcap"
    assert main(["run", str(scenario), "--out", str(out), "--no-progress"]) == 2
    _one_line_error(capsys)
    assert not out.exists()


def test_a_scenario_naming_the_airframe_by_a_path_says_what_to_set(tmp_path, monkeypatch, capsys):
    # the scenario's "unknown airframe" said where it looked, not what `formation steps` and
    # `tune` say since the airframe's own message was written: what to set, what to name
    folder = _new_airframe(tmp_path / "airframes", "my_uav", 2.8)
    scenario = _my_sine(tmp_path, str(folder))
    monkeypatch.delenv("FORMATION_AIRCRAFT_PATH", raising=False)
    assert main(["validate", str(scenario)]) == 2
    err = _one_line_error(capsys)
    line = next(i for i, text in enumerate(scenario.read_text().splitlines(), 1)
                if "airframe: " in text)
    assert f"{scenario}:{line}: agents[0].airframe: unknown airframe" in err, err
    assert (f"set FORMATION_AIRCRAFT_PATH={(tmp_path / 'airframes').resolve()} (the folder "
            f"holding it and systems/) and name it 'my_uav'") in err, err
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(folder))
    assert main(["validate", str(_my_sine(tmp_path))]) == 2
    err = _one_line_error(capsys)
    assert f"{folder.resolve()} is itself an airframe folder" in err, err
    assert f"systems/ ({(tmp_path / 'airframes').resolve()})" in err, err



def test_a_speed_floor_below_the_new_stall_is_a_warning_of_validate_run_and_sweep(
        tmp_path, monkeypatch, capsys):
    """4.5 kg on the 2.8 kg airframe's wing stalls at ~14.4 m/s at 1200 m MSL, above the
    13.5 m/s limits.airspeed_min_mps of the gains.yaml copied with it. The controllers clip
    speed commands down to that floor: an aircraft ahead of its point was told 13.5 m/s, sank
    58 m, and the run said "completed" with no word. validate, run and sweep now warn, naming
    the agent's airframe line and the gains file; the shipped ranger_ex gets no warning."""
    folder = _new_airframe(tmp_path, "my_uav", 4.5)
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(tmp_path))
    scenario = _my_sine(tmp_path)
    line = scenario.read_text().splitlines().index("    airframe: my_uav") + 1
    expected = (f"{scenario}:{line}: agents[0].airframe: warning: my_uav cannot fly level at "
                f"its limits.airspeed_min_mps, 13.5 m/s ({folder.resolve() / 'gains.yaml'}), "
                "100 m above the origin (the wing cannot carry the weight, below the stall "
                "speed): its controllers may command a speed at which it sinks; `formation "
                "envelope my_uav` gives its stall speed")
    assert main(["validate", str(scenario)]) == 0
    assert capsys.readouterr().err.splitlines() == [expected]
    assert main(["run", str(scenario), "--duration", "1", "--no-log", "--no-progress"]) == 0
    assert capsys.readouterr().err.splitlines() == [expected]
    assert main(["sweep", str(scenario), "--seeds", "1", "--set", "duration_s=1",
                 "--out", str(tmp_path / "sweep"), "--workers", "1", "--no-progress"]) == 0
    assert f"formation sweep: {expected}" in capsys.readouterr().err.splitlines()
    # a point 30 m above the reference is flown 30 m higher, in thinner air: checked there
    stacked = tmp_path / "stacked.yaml"
    stacked.write_text(scenario.read_text().replace("main_m: [15.0, 0.0, 0.0]",
                                                    "main_m: [15.0, 0.0, -30.0]"))
    assert main(["validate", str(stacked)]) == 0
    assert "13.5 m/s (" in (err := capsys.readouterr().err) and \
        "), 130 m above the origin (" in err, err
    monkeypatch.delenv("FORMATION_AIRCRAFT_PATH")
    assert main(["validate", str(REPO / "scenarios" / "sine_pid.yaml")]) == 0
    assert capsys.readouterr().err == ""


def test_envelope_of_a_heavy_airframe_caps_its_cruise_and_flags_its_speed_limits(
        tmp_path, monkeypatch, capsys):
    """9 kg on a smaller wing and motor than the 2.8 kg airframe's, its cruise moved to 21 m/s so that it trims there:
    1.3 x its stall is above its maximum level speed. The cruise row printed 1.3 x stall, a
    speed the aircraft cannot fly, and nothing compared the gains file's speed limits with the
    envelope. The cruise is now the maximum level speed, saying so, and a note names the
    airspeed_min_mps below the stall."""
    folder = _new_airframe(tmp_path, "heavy", 9.0)
    model = folder / "heavy.xml"
    model.write_text(model.read_text().replace('<wingarea unit="M2"> 0.39 </wingarea>',
                                               '<wingarea unit="M2"> 0.35 </wingarea>'))
    motor = folder / "motor_ranger_ex.xml"
    motor.write_text(motor.read_text().replace('<power unit="WATTS"> 300.0 </power>',
                                               '<power unit="WATTS"> 250.0 </power>'))
    gains = folder / "gains.yaml"
    gains.write_text(gains.read_text().replace("cruise_airspeed_mps: 16.0",
                                               "cruise_airspeed_mps: 21.0"))
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(tmp_path))
    assert main(["envelope", "heavy"]) == 0
    rows = {ln[:36].strip(): ln[36:] for ln in capsys.readouterr().out.splitlines()}
    number = lambda row: float(rows[row].split()[0])   # noqa: E731
    stall, top = number("stall speed (1 g, level)"), number("maximum level speed")
    assert 1.3 * stall > top
    assert number("cruise speed") == top
    assert "the maximum level speed: no speed keeps 1.3 x stall" in rows["cruise speed"]
    notes = [row for row in rows if row.startswith("note: ")]
    assert len(notes) == 1, notes
    note = notes[0] + rows[notes[0]]
    assert note.startswith("note: gains.yaml limits.airspeed_min_mps 13.5 m/s is below the "
                           "stall speed here")
    assert f"1.3 x stall is {1.3 * stall:.2f} m/s" in note


def test_envelope_checks_every_airframes_cruise_trim_before_printing_any(
        heavy_root, capsys):
    """`formation envelope ranger_ex heavy` printed ranger_ex's whole envelope (~5 s), then
    exit 2 on heavy's cruise; now the one line comes first, and nothing is printed."""
    shutil.copytree(REPO / "aircraft" / "ranger_ex", heavy_root / "ranger_ex")
    assert main(["envelope", "ranger_ex", "heavy"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and "'heavy'" in captured.err, captured.err

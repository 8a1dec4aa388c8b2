"""Loading airframes and their gains: faults name the airframe, the file, the line, the field.
Also the FDM layer's property binding, seeds, engine failure and health. Real JSBSim, no mocks."""

from __future__ import annotations

import math
import os
import pathlib
import shutil

import pytest

from formation.airframe import aircraft_root, list_airframes, load_airframe
from formation.errors import AirframeError, PropertyBindingError
from formation.fdm import Aircraft
from formation.interfaces import Commands, GeodeticOrigin, InitialState

REPO = pathlib.Path(__file__).resolve().parents[1]
ORIGIN = GeodeticOrigin(47.0, 8.0, 400.0)


@pytest.fixture()
def tree(tmp_path: pathlib.Path) -> pathlib.Path:
    """A private aircraft root holding a copy of ranger_ex and the shared systems."""
    root = tmp_path / "aircraft"
    shutil.copytree(REPO / "aircraft" / "ranger_ex", root / "ranger_ex")
    shutil.copytree(REPO / "aircraft" / "systems", root / "systems")
    return root


def _edit(path: pathlib.Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, old
    path.write_text(text.replace(old, new, 1))


def test_root_and_listing():
    assert aircraft_root() == REPO / "aircraft"
    assert "ranger_ex" in list_airframes()
    assert "systems" not in list_airframes()


def test_root_from_environment(tree, monkeypatch):
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(tree))
    assert aircraft_root() == tree.resolve()
    assert load_airframe("ranger_ex").directory == (tree / "ranger_ex").resolve()


def test_a_root_that_is_no_folder_is_named_as_such(tree, tmp_path):
    """FORMATION_AIRCRAFT_PATH is one folder. A PATH-like list, or a folder that does not
    exist, gave only "known airframes: none"; the one line now says the root is not a folder
    and, for a list, that it names one folder."""
    from conftest import run_cli

    listed = f"{tree}{os.pathsep}{REPO / 'aircraft'}"
    for value, says in ((listed, f"not a {os.pathsep!r}-separated list"),
                        (str(tmp_path / "nowhere"), "which is not a folder")):
        for args in (["steps", "ranger_ex"], ["envelope"]):
            proc = run_cli(args, env={"FORMATION_AIRCRAFT_PATH": value}, timeout=60)
            assert proc.returncode == 2, proc.stderr
            lines = proc.stderr.strip().splitlines()
            assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
            assert f"FORMATION_AIRCRAFT_PATH={value}, which is not a folder" in lines[0]
            assert says in lines[0], lines[0]


def test_loaded_gains_are_typed():
    af = load_airframe("ranger_ex")
    assert af.gains.speed.kp == pytest.approx(0.2)
    assert af.gains.turn.output_max == pytest.approx(0.3)
    assert af.gains.limits.airspeed_min_mps < af.gains.limits.cruise_airspeed_mps
    assert all(isinstance(v, float) for v in af.gains.inner_loop.values())


def test_unknown_airframe_names_it_and_lists_known():
    with pytest.raises(AirframeError) as err:
        load_airframe("ranger_fx")
    assert "ranger_fx" in str(err.value) and "ranger_ex" in str(err.value)


def test_malformed_xml_names_airframe_file_and_line(tree, monkeypatch):
    xml = tree / "ranger_ex" / "ranger_ex.xml"
    lines = xml.read_text().splitlines(keepends=True)
    idx = next(i for i, line in enumerate(lines) if "<mass_balance>" in line)
    lines[idx] = lines[idx].replace("<mass_balance>", "<mass_balance")
    xml.write_text("".join(lines))
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", str(tree))
    with pytest.raises(AirframeError) as err:
        load_airframe("ranger_ex")
    e = err.value
    assert "ranger_ex" in str(e) and "malformed XML" in str(e)
    assert e.source == str(xml.resolve()) and e.line is not None and abs(e.line - (idx + 1)) <= 1


def test_malformed_engine_file_is_reported(tree):
    _edit(tree / "ranger_ex" / "prop_ranger_ex_11in.xml", "</propeller>", "</propellor>")
    with pytest.raises(AirframeError) as err:
        load_airframe("ranger_ex", root=tree)
    assert "prop_ranger_ex_11in.xml" in (err.value.source or "")


def test_output_block_is_rejected(tree):
    _edit(tree / "ranger_ex" / "ranger_ex.xml", "</fdm_config>",
          '<output name="localhost" type="SOCKET" port="5500"/></fdm_config>')
    with pytest.raises(AirframeError, match="output"):
        load_airframe("ranger_ex", root=tree)


def test_an_inertia_no_body_has_is_refused(tree):
    # the model's I_zz as it was until it was derived from I_xx + I_yy: 0.217 > 0.1098 + 0.0907
    model = tree / "ranger_ex" / "ranger_ex.xml"
    text = model.read_text()
    start = text.index("<izz")
    end = text.index("</izz>") + len("</izz>")
    model.write_text(text[:start] + '<izz unit="KG*M2"> 0.216785 </izz>' + text[end:])
    with pytest.raises(AirframeError) as err:
        load_airframe("ranger_ex", root=tree)
    assert err.value.source == str(model) and err.value.field == "mass_balance"
    assert "0.216785" in str(err.value) and "sum of the other two" in str(err.value)
    # the line of the element, as a scenario's errors give theirs
    assert err.value.line == text.count("\n", 0, text.index("<mass_balance")) + 1


@pytest.mark.parametrize("element, says", [
    ('<emptywt unit="KG"> 0 </emptywt>', "'0' is not a positive number"),
    ('<emptywt unit="KG"> -2.8 </emptywt>', "'-2.8' is not a positive number"),
    ('<emptywt unit="KG"> 2,8 </emptywt>', "'2,8' is not a positive number"),
    ('<emptywt unit="KGS"> 2.8 </emptywt>', "unit 'KGS' is not one of LBS, KG, SLUG, N"),
    ('<emptywt unit="KG"> 0 </emptywt>', "(and no <pointmass> has weight)"),
    ("", "has no <emptywt>"),
])
def test_an_empty_weight_jsbsim_cannot_fly_is_refused(tree, tmp_path, element, says):
    """A zero, negative or unreadable <emptywt>, or none, flew as a massless aircraft: 2,328
    JSBSim "Attempt to divide by zero" lines on stdout, then a trim failure that blamed the
    gains file's cruise airspeed. Now one line names the model file, the line and the field."""
    from conftest import SCENARIOS, run_cli

    model = tree / "ranger_ex" / "ranger_ex.xml"
    text = model.read_text()
    old = '<emptywt unit="KG"> 2.8 </emptywt>'
    assert old in text
    model.write_text(text.replace(old, element))
    line = text.count("\n", 0, text.index("<emptywt" if element else "<mass_balance")) + 1
    proc = run_cli(["validate", str(SCENARIOS / "sine_pid.yaml")],
                   env={"FORMATION_AIRCRAFT_PATH": str(tree)}, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{model.resolve()}:{line}: mass_balance.emptywt: " in lines[0], \
        proc.stderr
    assert says in lines[0]


@pytest.mark.parametrize("element", [
    '<emptywt unit="SLUG"> 0.19186 </emptywt>',
    '<emptywt unit="N"> 27.459 </emptywt>',
    '<emptywt unit="KG"> 0 </emptywt><pointmass name="all"><weight unit="KG"> 2.8 </weight>'
    '<location unit="M"> <x> 0.0748485 </x> <y> 0 </y> <z> 0 </z> </location></pointmass>',
])
def test_an_empty_weight_jsbsim_flies_is_accepted(tree, element):
    """The empty-weight check refused units JSBSim converts (SLUG, N) and a model whose mass
    sits in a point mass, both valid JSBSim models: each is the 2.8 kg Ranger EX again, and
    trims as it does."""
    from formation.interfaces import InitialState

    model = tree / "ranger_ex" / "ranger_ex.xml"
    model.write_text(model.read_text().replace('<emptywt unit="KG"> 2.8 </emptywt>', element))
    origin = GeodeticOrigin(-15.7639, -47.8706, 1100.0)
    trims = []
    for root in (tree, None):
        ac = Aircraft(load_airframe("ranger_ex", root=root), agent_id=1, origin=origin,
                      integration_rate_hz=500, seed=1)
        trims.append(ac.trim_steady(InitialState(0.0, 0.0, 100.0, 0.0, 17.0)))
    assert trims[0].alpha_rad == pytest.approx(trims[1].alpha_rad, abs=1e-3)


def test_an_engine_file_that_is_missing_is_named_with_its_line(tree):
    model = tree / "ranger_ex" / "ranger_ex.xml"
    text = model.read_text()
    model.write_text(text.replace('file="motor_ranger_ex"', 'file="motor_gone"'))
    with pytest.raises(AirframeError) as err:
        load_airframe("ranger_ex", root=tree)
    assert "'motor_gone' not found" in str(err.value) and err.value.field == "engine"
    assert err.value.line == text.count("\n", 0, text.index('file="motor_ranger_ex"')) + 1


def test_a_bad_inertia_is_one_line_exit_2_from_validate(tree, tmp_path):
    from conftest import run_cli

    _edit(tree / "ranger_ex" / "ranger_ex.xml", '<ixx unit="KG*M2"> ', '<ixx unit="KG*M2"> -')
    proc = run_cli(["validate", str(REPO / "scenarios" / "sine_pid.yaml")],
                   env={"FORMATION_AIRCRAFT_PATH": str(tree)}, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "ranger_ex.xml" in lines[0] and "not positive" in lines[0], lines


@pytest.mark.filterwarnings("ignore:the matrix subclass:PendingDeprecationWarning")  # get_J's
@pytest.mark.parametrize("negated", [None, "true", "false"])
def test_the_checked_inertia_is_the_one_jsbsim_flies(tree, negated):
    """The check lays the tensor out as JSBSim does (units, the products' sign convention):
    its principal moments are those of JSBSim's own matrix, with all three products set."""
    import numpy as np
    import xml.etree.ElementTree as ET

    from formation.airframe import inertia_tensor_kgm2

    model = tree / "ranger_ex" / "ranger_ex.xml"
    products = ('<ixy unit="SLUG*FT2"> 0.004 </ixy> <ixz unit="KG*M2"> 0.011 </ixz> '
                '<iyz> -0.003 </iyz>')
    _edit(model, '<ixz unit="KG*M2"> 0 </ixz>', products)
    if negated is not None:
        _edit(model, "<mass_balance>", f'<mass_balance negated_crossproduct_inertia="{negated}">')
    ours = np.array(inertia_tensor_kgm2(ET.parse(model).getroot().find("mass_balance")))
    ac = Aircraft(load_airframe("ranger_ex", root=tree), agent_id=0, origin=ORIGIN,
                  integration_rate_hz=200, seed=1)
    ac.initialise(InitialState(north_m=0.0, east_m=0.0, altitude_m=100.0, heading_rad=0.0,
                               airspeed_mps=16.0))
    theirs = np.array(ac._fdm.get_mass_balance().get_J()) * 1.3558179483314003
    # JSBSim's matrix is ours with y reversed (the same principal moments); its own unit
    # factor differs from the exact one by ~1e-4, far less than a product's sign or unit
    flip_y = np.diag([1.0, -1.0, 1.0])
    assert np.allclose(flip_y @ ours @ flip_y, theirs, rtol=0.0, atol=1e-4 * theirs[2, 2])
    assert abs(theirs[0, 1]) > 5e-3 and abs(theirs[1, 2]) > 3e-3 and abs(theirs[0, 2]) > 1e-2


def _gains_error(tree, old, new) -> AirframeError:
    _edit(tree / "ranger_ex" / "gains.yaml", old, new)
    with pytest.raises(AirframeError) as err:
        load_airframe("ranger_ex", root=tree)
    return err.value


def _line_of(tree, text: str) -> int:
    lines = (tree / "ranger_ex" / "gains.yaml").read_text().splitlines()
    return next(i + 1 for i, line in enumerate(lines) if line.lstrip().startswith(text))


def test_gains_missing_inner_key(tree):
    e = _gains_error(tree, "  roll_kd: ", "  # roll_kd: ")
    assert e.field == "inner_loop.roll_kd" and "missing" in str(e) and "ranger_ex" in str(e)
    assert e.source.endswith("gains.yaml") and e.line == _line_of(tree, "inner_loop:")


def test_gains_missing_outer_key(tree):
    e = _gains_error(tree, "kp: 0.2, ", "")
    assert e.field == "outer_loop.speed.kp" and "missing" in str(e)
    assert e.line == _line_of(tree, "speed:")


def test_gains_unknown_inner_key(tree):
    e = _gains_error(tree, "  roll_kd: ", "  rol_kd: 0.1\n  roll_kd: ")
    assert e.field == "inner_loop.rol_kd" and "unknown" in str(e)
    assert e.line == _line_of(tree, "rol_kd")


def test_gains_unknown_section_key(tree):
    e = _gains_error(tree, "\nlimits:\n", "\nlimitz: {}\nlimits:\n")
    assert e.field == "limitz" and "unknown" in str(e) and e.line == _line_of(tree, "limitz")


@pytest.mark.parametrize("value", ["fast", "'0.4'", "true", "[1, 2]"])
def test_gains_non_numeric_value(tree, value):
    old = (tree / "ranger_ex" / "gains.yaml").read_text().split("  speed_kp: ")[1].split("\n")[0]
    e = _gains_error(tree, f"  speed_kp: {old}", f"  speed_kp: {value}")
    assert e.field == "inner_loop.speed_kp" and e.line == _line_of(tree, "speed_kp")


def test_gains_nan_rejected(tree):
    e = _gains_error(tree, "altitude_min_m: 30.0", "altitude_min_m: .nan")
    assert e.field == "limits.altitude_min_m"


def test_gains_integer_too_large_for_a_float_rejected(tree):
    """float() of a 400-digit integer raises OverflowError: it came out as a traceback."""
    e = _gains_error(tree, "altitude_min_m: 30.0", "altitude_min_m: 1" + "0" * 400)
    assert e.field == "limits.altitude_min_m" and "not a finite number" in str(e)
    assert e.line == _line_of(tree, "altitude_min_m") and len(str(e)) < 200


def test_gains_integer_beyond_the_int_parsing_limit_rejected(tree):
    """YAML's int() of more than 4300 digits raises ValueError: a traceback from the loader."""
    e = _gains_error(tree, "altitude_min_m: 30.0", "altitude_min_m: 1" + "0" * 5000)
    assert e.field == "limits.altitude_min_m" and e.line == _line_of(tree, "altitude_min_m")
    assert len(str(e)) < 300


@pytest.mark.parametrize("old, new, field", [
    ("turn_rate_max_rps: 0.5", "turn_rate_max_rps: -0.5", "limits.turn_rate_max_rps"),
    ("airspeed_min_mps: 13.5", "airspeed_min_mps: -13.5", "limits.airspeed_min_mps"),
    ("  climb_rate_max_mps: 3.0\n  altitude_min_m", "  climb_rate_max_mps: 0\n  altitude_min_m",
     "limits.climb_rate_max_mps"),
    ("altitude_min_m: 30.0", "altitude_min_m: -30.0", "limits.altitude_min_m"),
    ("bank_max_rad: 0.6", "bank_max_rad: -0.6", "inner_loop.bank_max_rad"),
    ("  climb_rate_max_mps: 3.0\n  climb_kp", "  climb_rate_max_mps: -3.0\n  climb_kp",
     "inner_loop.climb_rate_max_mps"),
    ("turn_rate_filter_rps: 4.0", "turn_rate_filter_rps: 0.0", "inner_loop.turn_rate_filter_rps"),
    ("kd: 0.5, n_f: 100.0", "kd: 0.5, n_f: -100.0", "outer_loop.speed.n_f"),
])
def test_gains_negative_limit_rejected(tree, old, new, field):
    """A sign typo in a limit loaded silently: a negative turn-rate limit flew, and a negative
    inner-loop climb-rate limit failed the steps as if the gains were poor."""
    e = _gains_error(tree, old, new)
    assert e.field == field and "must" in str(e) and e.source.endswith("gains.yaml")
    lines = (tree / "ranger_ex" / "gains.yaml").read_text().splitlines()
    assert lines[e.line - 1] == new.split("\n")[0] or new in lines[e.line - 1]


def test_gains_duplicate_key_rejected(tree):
    """PyYAML keeps the last of two equal keys: the line the user edited could be the one
    ignored (and `tune --write` edited the first of them)."""
    e = _gains_error(tree, "  speed_ki: ", "  speed_kp: 0.9\n  speed_ki: ")
    assert e.field == "inner_loop.speed_kp" and "duplicate key" in str(e)
    assert e.line == _line_of(tree, "speed_ki") - 1


def test_bad_gains_file_is_one_line_exit_2_from_the_commands(tree):
    from conftest import run_cli

    _edit(tree / "ranger_ex" / "gains.yaml", "turn_rate_max_rps: 0.5", "turn_rate_max_rps: -0.5")
    for command in ("steps", "tune", "envelope"):
        proc = run_cli([command, "ranger_ex"], env={"FORMATION_AIRCRAFT_PATH": str(tree)},
                       timeout=60)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "gains.yaml:" in lines[0], proc.stderr
        assert "limits.turn_rate_max_rps" in lines[0]


def test_gain_overrides_reach_jsbsim():
    af = load_airframe("ranger_ex", gain_overrides={"roll_kp": 1.25, "outer_loop.turn.kp": 2.0})
    assert af.gains.inner_loop["roll_kp"] == 1.25 and af.gains.turn.kp == 2.0
    ac = Aircraft(af, agent_id=3, origin=ORIGIN, integration_rate_hz=200, seed=5)
    assert ac.property_node("autopilot/gains/roll_kp").get_double_value() == 1.25
    with pytest.raises(AirframeError, match="unknown"):
        load_airframe("ranger_ex", gain_overrides={"rol_kp": 1.0})


def test_binding_refuses_a_misspelt_property():
    ac = Aircraft(load_airframe("ranger_ex"), agent_id=0, origin=ORIGIN,
                  integration_rate_hz=200, seed=1)
    with pytest.raises(PropertyBindingError) as err:
        ac.property_node("fcs/elevatr-cmd-norm")
    assert "ranger_ex" in str(err.value) and "fcs/elevatr-cmd-norm" in str(err.value)


def test_airframe_without_autopilot_fails_binding(tree):
    _edit(tree / "ranger_ex" / "ranger_ex.xml", '<system file="formation_autopilot"/>', "")
    with pytest.raises(AirframeError, match="autopilot"):
        load_airframe("ranger_ex", root=tree)


def _fly_turbulent(seed: int, severity: int = 3) -> tuple[float, ...]:
    ac = Aircraft(load_airframe("ranger_ex"), agent_id=0, origin=ORIGIN,
                  integration_rate_hz=200, seed=seed, turbulence_severity=severity)
    ac.initialise(InitialState(0.0, 0.0, 100.0, 0.0, 16.0))
    ac.step(600)
    s = ac.state()
    return (*s.position_ned_m, s.roll_rad, s.airspeed_mps)


def test_seeds_give_own_turbulence():
    a, b, c = _fly_turbulent(1), _fly_turbulent(1), _fly_turbulent(2)
    assert a == b
    assert a != c and abs(a[3] - c[3]) > 1e-4


def test_engine_failure_cuts_thrust():
    ac = Aircraft(load_airframe("ranger_ex"), agent_id=0, origin=ORIGIN,
                  integration_rate_hz=200, seed=1)
    ac.initialise(InitialState(0.0, 0.0, 100.0, 0.0, 16.0))
    thrust = ac.property_node("propulsion/engine/thrust-lbs")
    ac.step(200)
    assert thrust.get_double_value() > 0.1
    ac.set_engine_running(False)
    ac.step(600)
    assert thrust.get_double_value() <= 0.0
    assert ac.state().airspeed_mps < 15.0


def test_health_reports_ground_contact():
    ac = Aircraft(load_airframe("ranger_ex"), agent_id=0, origin=ORIGIN,
                  integration_rate_hz=100, seed=1)
    ac.initialise(InitialState(0.0, 0.0, 15.0, 0.0, 16.0))
    assert ac.health() is None
    ac.set_commands(Commands(16.0, 0.0, -20.0))   # steer into the ground
    for _ in range(60):
        ac.step(50)
        if ac.health() is not None:
            break
    assert ac.health() == "ground_contact"


def test_steady_wind_starts_trimmed_in_the_air_mass():
    wind = (-5.0, 2.0, 0.0)
    ac = Aircraft(load_airframe("ranger_ex"), agent_id=0, origin=ORIGIN,
                  integration_rate_hz=200, seed=1, wind_ned_mps=wind)
    ac.initialise(InitialState(0.0, 0.0, 100.0, 0.5, 16.0))
    s = ac.state()
    assert s.airspeed_mps == pytest.approx(16.0, abs=1e-3)
    assert abs(s.sideslip_rad) < 1e-3
    # ground velocity = air velocity along the heading + wind
    assert s.velocity_ned_mps[0] == pytest.approx(16.0 * math.cos(0.5) + wind[0], abs=1e-3)
    assert s.velocity_ned_mps[1] == pytest.approx(16.0 * math.sin(0.5) + wind[1], abs=1e-3)
    ac.step(1000)
    s = ac.state()
    assert s.airspeed_mps == pytest.approx(16.0, abs=0.1)
    assert s.altitude_m == pytest.approx(100.0, abs=0.3)


def test_reinitialise_behaves_like_a_fresh_aircraft():
    af = load_airframe("ranger_ex")

    def make():
        return Aircraft(af, agent_id=0, origin=ORIGIN, integration_rate_hz=200, seed=4,
                        turbulence_severity=3)

    used = make()
    used.initialise(InitialState(0.0, 0.0, 100.0, 0.0, 16.0))
    used.set_commands(Commands(19.0, 0.3, 130.0))
    used.step(1000)
    used.initialise(InitialState(0.0, 0.0, 100.0, 0.0, 16.0))
    used.step(600)
    fresh = make()
    fresh.initialise(InitialState(0.0, 0.0, 100.0, 0.0, 16.0))
    fresh.step(600)
    a, b = used.state(), fresh.state()
    assert a.time_s == pytest.approx(b.time_s)
    assert a.airspeed_mps == pytest.approx(b.airspeed_mps, abs=1e-9)
    assert a.roll_rad == pytest.approx(b.roll_rad, abs=1e-9)
    assert a.position_ned_m == pytest.approx(b.position_ned_m, abs=1e-6)


def test_gusts_follow_the_low_altitude_milspec():
    """Severity 3 (light, W20 15 kt) at 100 m AGL: sigma_w = 0.1 W20 = 0.77 m/s, sigma_u =
    sigma_w / (0.177 + 0.000823 h)^0.4 = 1.07 m/s (h in ft). JSBSim's own model read its tables
    at altitude ASL and gave ~2.2 m/s on every axis at a 1100 m MSL site (docs/controllers.md)."""
    from formation.fdm import _DrydenGusts
    from formation.frames import M_PER_FT
    g = _DrydenGusts(3, seed=7)
    h_ft, v_fps, dt = 100.0 / M_PER_FT, 19.2 / M_PER_FT, 0.01
    n, su, sw = 200_000, 0.0, 0.0   # 2000 s: > 100 time constants of w, ~140 of u
    for _ in range(n):
        u, _, w = g.step(dt, v_fps, h_ft)
        su += u * u
        sw += w * w
    sigma_u = math.sqrt(su / n) * M_PER_FT
    sigma_w = math.sqrt(sw / n) * M_PER_FT
    assert sigma_u == pytest.approx(1.07, rel=0.25)
    assert sigma_w == pytest.approx(0.77, rel=0.2)
    # and an aircraft flies in them: the gust enters JSBSim's total wind
    ac = Aircraft(load_airframe("ranger_ex"), agent_id=0, origin=ORIGIN,
                  integration_rate_hz=200, seed=1, turbulence_severity=3)
    ac.initialise(InitialState(0.0, 0.0, 100.0, 0.0, 16.0))
    ac.step(400)
    assert abs(ac.property_node("atmosphere/total-wind-down-fps").get_double_value()) > 0.0

"""The Aerosonde airframe (aircraft/aerosonde/) against its published source.

Chain of evidence, each link tested:
  1. ``_bm_trim`` below solves Beard & McLain's published force/moment equations directly
     (no JSBSim); with the book's g = 9.81 it reproduces the authors' own published trim at
     Va = 25 m/s, gamma = 0 to 1e-5 -> the helper reads the publication correctly.
  2. JSBSim's own trim of aerosonde.xml agrees with ``_bm_trim`` evaluated at the gravity
     JSBSim actually applies -> the XML maps every coefficient correctly.
  3. Hence JSBSim vs the published numbers differ only by gravity: JSBSim's WGS84 gravity
     minus the Earth-rotation centrifugal term is 9.780 m/s^2 at the equator, 0.3 % below the
     book's flat-Earth 9.81, which lowers the trim alpha by ~0.3 mrad (stated tolerances).

Real JSBSim, real files, no mocks.
"""

from __future__ import annotations

import math
from pathlib import Path

import jsbsim
import numpy as np
import pytest
from scipy.optimize import fsolve

from formation.errors import TrimError

REPO_ROOT = Path(__file__).resolve().parents[1]
AIRCRAFT_DIR = REPO_ROOT / "aircraft"

FT_PER_M = 1.0 / 0.3048
NM_PER_LBFFT = 1.3558179483314004
KG_M3_PER_SLUG_FT3 = 515.378818
EARTH_RATE_RPS = 7.292115e-5  # WGS84, what JSBSim's FGInertial uses

# --- The published set (Beard & McLain, revised Aerosonde table, mavsim_python
#     parameters/aerosonde_parameters.py); see aircraft/aerosonde/DERIVATION.md. ---
BM = dict(
    mass_kg=11.0, Jx=0.8244, Jy=1.135, Jz=1.759, Jxz=0.1204,
    S_m2=0.55, b_m=2.8956, c_m=0.18994, rho_kg_m3=1.2682, e=0.9,
    CL0=0.23, CLa=5.61, CLde=0.13, CD0_p=0.0, CDde=0.0135,
    Cm0=0.0135, Cma=-2.74, Cmde=-0.99, M=50.0, alpha0_rad=0.47,
    Cl_da=0.17, Cl_dr=0.0024, Cn_da=-0.011, Cn_dr=-0.069,
    D_prop_m=20 * 0.0254, KV=60.0 / (2 * math.pi * 145.0), R_ohm=0.042, i0_a=1.5, V_max=44.4,
    CQ2=-0.01664, CQ1=0.004970, CQ0=0.005230, CT2=-0.1079, CT1=-0.06044, CT0=0.09357,
)

# The authors' published trim with that set (mavsim_python design_projects/model_coef.py:
# Va_trim = 25, gamma = 0; u_trim = [delta_e, delta_a, delta_r, delta_t]).
PUBLISHED_TRIM_25 = dict(alpha_rad=0.050107, elevator_rad=-0.125044, aileron_rad=0.001837,
                         rudder_rad=-0.000303, throttle=0.676775)


def _bm_prop(va_mps: float, delta_t: float, rho: float) -> tuple[float, float]:
    """Thrust [N] and torque [N m] of the published motor/propeller model."""
    p = BM
    D, KQ = p["D_prop_m"], p["KV"]
    v_in = p["V_max"] * delta_t
    a = rho * D**5 * p["CQ0"] / (2 * math.pi) ** 2
    b = rho * D**4 * p["CQ1"] * va_mps / (2 * math.pi) + KQ * p["KV"] / p["R_ohm"]
    c = rho * D**3 * p["CQ2"] * va_mps**2 - KQ * v_in / p["R_ohm"] + KQ * p["i0_a"]
    omega = (-b + math.sqrt(b * b - 4 * a * c)) / (2 * a)
    n = omega / (2 * math.pi)
    thrust = rho * D**4 * p["CT0"] * n**2 + rho * D**3 * p["CT1"] * va_mps * n + rho * D**2 * p["CT2"] * va_mps**2
    torque = rho * D**5 * p["CQ0"] * n**2 + rho * D**4 * p["CQ1"] * va_mps * n + rho * D**3 * p["CQ2"] * va_mps**2
    return thrust, torque


def _bm_trim(va_mps: float, g_mps2: float, rho: float = BM["rho_kg_m3"]) -> dict[str, float]:
    """Wings-level, gamma = 0 trim of the published equations (B&M ch. 4), solved directly.

    Longitudinal: X, Z force and pitching moment balance in alpha, delta_e, delta_t (theta =
    alpha). Lateral at beta = p = r = 0: the rolling moment must cancel the propeller
    reaction -Q and the yawing moment must vanish -> two linear equations in delta_a, delta_r.
    """
    p = BM
    qS = 0.5 * rho * va_mps**2 * p["S_m2"]
    ar = p["b_m"] ** 2 / p["S_m2"]

    def residual(x):
        alpha, de, dt = x
        e1 = math.exp(-p["M"] * (alpha - p["alpha0_rad"]))
        e2 = math.exp(p["M"] * (alpha + p["alpha0_rad"]))
        sigma = (1 + e1 + e2) / ((1 + e1) * (1 + e2))
        cl_lin = p["CL0"] + p["CLa"] * alpha
        cl = (1 - sigma) * cl_lin + sigma * 2 * math.copysign(1, alpha) * math.sin(alpha) ** 2 * math.cos(alpha)
        cd = p["CD0_p"] + cl_lin**2 / (math.pi * p["e"] * ar)
        lift = qS * (cl + p["CLde"] * de)
        drag = qS * (cd + p["CDde"] * de)
        thrust, _ = _bm_prop(va_mps, dt, rho)
        weight = p["mass_kg"] * g_mps2
        fx = -drag * math.cos(alpha) + lift * math.sin(alpha) + thrust - weight * math.sin(alpha)
        fz = -drag * math.sin(alpha) - lift * math.cos(alpha) + weight * math.cos(alpha)
        my = p["Cm0"] + p["Cma"] * alpha + p["Cmde"] * de
        return [fx, fz, my]

    alpha, de, dt = fsolve(residual, [0.05, -0.1, 0.6], xtol=1e-12)
    _, torque = _bm_prop(va_mps, dt, rho)
    a_mat = np.array([[p["Cl_da"], p["Cl_dr"]], [p["Cn_da"], p["Cn_dr"]]])
    da, dr = np.linalg.solve(a_mat, [torque / (qS * p["b_m"]), 0.0])
    return dict(alpha_rad=alpha, elevator_rad=de, aileron_rad=da, rudder_rad=dr, throttle=dt)


# --- JSBSim side ---------------------------------------------------------------------------

def _load() -> jsbsim.FGFDMExec:
    fdm = jsbsim.FGFDMExec(str(REPO_ROOT), None)
    fdm.set_debug_level(0)
    fdm.set_aircraft_path("aircraft")
    fdm.set_engine_path("aircraft/aerosonde")
    fdm.set_systems_path("aircraft/systems")
    assert fdm.load_model("aerosonde"), "aircraft/aerosonde/aerosonde.xml failed to load"
    fdm["propulsion/engine/set-running"] = 1  # the throttle channel is gated by it
    return fdm


def _set_published_density(fdm: jsbsim.FGFDMExec, altitude_m: float) -> None:
    """Bias the standard atmosphere's temperature so rho = 1.2682 kg/m^3 (B&M's constant
    density) at ``altitude_m``: the published trim is at that density."""
    fdm["ic/h-sl-ft"] = altitude_m * FT_PER_M
    bias_r = -22.0

    def rho_at(bias: float) -> float:
        fdm["atmosphere/delta-T"] = bias
        fdm.run_ic()
        return fdm["atmosphere/rho-slugs_ft3"] * KG_M3_PER_SLUG_FT3

    for _ in range(4):  # secant on an almost linear function: converges in 2-3 steps
        r0, r1 = rho_at(bias_r), rho_at(bias_r + 0.1)
        bias_r += (BM["rho_kg_m3"] - r0) / ((r1 - r0) / 0.1)
    assert abs(rho_at(bias_r) - BM["rho_kg_m3"]) < 1e-9


def _jsbsim_trim(fdm: jsbsim.FGFDMExec, va_mps: float, altitude_m: float = 100.0) -> dict[str, float]:
    """JSBSim's own full trim (do_simple_trim = 1), level, wings-level, heading north."""
    fdm["ic/h-sl-ft"] = altitude_m * FT_PER_M
    fdm["ic/lat-geod-deg"] = 0.0
    fdm["ic/long-gc-deg"] = 0.0
    fdm["ic/psi-true-deg"] = 0.0
    fdm["ic/vt-fps"] = va_mps * FT_PER_M
    fdm["ic/gamma-deg"] = 0.0
    fdm.run_ic()
    try:
        fdm["simulation/do_simple_trim"] = 1
    except jsbsim.TrimFailureError as exc:
        raise TrimError(
            f"aerosonde: no level trim at {va_mps:.1f} m/s, {altitude_m:.0f} m "
            f"(JSBSim: {exc}); the level-flight envelope is about 15.7-36.7 m/s at this density") from exc
    return dict(alpha_rad=fdm["aero/alpha-rad"], elevator_rad=fdm["fcs/elevator-pos-rad"],
                aileron_rad=fdm["fcs/left-aileron-pos-rad"], rudder_rad=fdm["fcs/rudder-pos-rad"],
                throttle=fdm["fcs/throttle-pos-norm"])


def _effective_gravity_mps2(fdm: jsbsim.FGFDMExec) -> float:
    """What the trimmed aircraft weighs per kg in JSBSim: WGS84 gravity minus the centrifugal
    acceleration of the rotating Earth (both radial at the equator, where we trim; heading
    north, the Coriolis term is zero)."""
    g = fdm["accelerations/gravity-ft_sec2"] * 0.3048
    r = fdm["position/radius-to-vehicle-ft"] * 0.3048
    assert abs(fdm["position/lat-geod-deg"]) < 1e-9
    return g - EARTH_RATE_RPS**2 * r


@pytest.fixture(scope="module")
def fdm() -> jsbsim.FGFDMExec:
    fdm = _load()
    _set_published_density(fdm, 100.0)
    return fdm


# --- 1. the helper reads the publication correctly ------------------------------------------

def test_published_equations_reproduce_published_trim():
    ours = _bm_trim(25.0, g_mps2=9.81)
    for key in ("alpha_rad", "elevator_rad", "aileron_rad", "throttle"):
        assert ours[key] == pytest.approx(PUBLISHED_TRIM_25[key], abs=2e-6), key
    # The published rudder (-0.303 mrad) is 3 % off the exact solution of the published
    # equations (-0.293 mrad): at beta = p = r = 0 the yaw balance forces
    # delta_r = -C_n_delta_a / C_n_delta_r * delta_a exactly, and the authors' own published
    # B_lat matrix confirms those two derivatives; the 1e-5 rad residual is the tolerance of
    # their numerical trim (a yaw acceleration of 2e-4 rad/s^2).
    assert ours["rudder_rad"] == pytest.approx(PUBLISHED_TRIM_25["rudder_rad"], abs=1.2e-5)
    assert ours["rudder_rad"] == pytest.approx(
        -BM["Cn_da"] / BM["Cn_dr"] * ours["aileron_rad"], rel=1e-9)


# --- 2. the JSBSim model equals the published equations -------------------------------------

@pytest.mark.parametrize("va_mps", [18.0, 25.0, 35.0])
def test_jsbsim_trim_equals_published_equations(fdm, va_mps):
    model = _jsbsim_trim(fdm, va_mps)
    reference = _bm_trim(va_mps, g_mps2=_effective_gravity_mps2(fdm))
    # Residual differences come from JSBSim's trim tolerances and the propeller speed being
    # computed from the airspeed of the previous frame only (identical in a trim).
    assert model["alpha_rad"] == pytest.approx(reference["alpha_rad"], abs=2e-5)
    assert model["elevator_rad"] == pytest.approx(reference["elevator_rad"], abs=5e-5)
    assert model["throttle"] == pytest.approx(reference["throttle"], abs=2e-4)
    assert model["aileron_rad"] == pytest.approx(reference["aileron_rad"], abs=2e-5)
    assert model["rudder_rad"] == pytest.approx(reference["rudder_rad"], abs=5e-6)


# --- 3. JSBSim vs the published trim point ---------------------------------------------------

def test_jsbsim_trim_reproduces_published_trim_point(fdm):
    """Published (g = 9.81) vs JSBSim (g_eff = 9.780 at the equator): the 0.3 % lighter
    aircraft trims ~0.3 mrad lower in alpha and ~0.8 mrad less nose-up elevator. Tolerances:
    alpha 0.5 mrad, elevator 1.5 mrad, throttle 0.002, aileron 0.05 mrad, rudder 0.02 mrad."""
    model = _jsbsim_trim(fdm, 25.0)
    pub = PUBLISHED_TRIM_25
    assert model["alpha_rad"] == pytest.approx(pub["alpha_rad"], abs=5e-4)
    assert model["elevator_rad"] == pytest.approx(pub["elevator_rad"], abs=1.5e-3)
    assert model["throttle"] == pytest.approx(pub["throttle"], abs=2e-3)
    assert model["aileron_rad"] == pytest.approx(pub["aileron_rad"], abs=5e-5)
    assert model["rudder_rad"] == pytest.approx(pub["rudder_rad"], abs=2e-5)  # see test above
    # and the difference is the gravity one, in sign
    assert model["alpha_rad"] < pub["alpha_rad"]
    assert 9.775 < _effective_gravity_mps2(fdm) < 9.785


# --- envelope --------------------------------------------------------------------------------

@pytest.mark.parametrize("va_mps", [17.0, 22.0, 25.0, 30.0, 36.0])
def test_trims_across_envelope(fdm, va_mps):
    trim = _jsbsim_trim(fdm, va_mps)
    assert 0.0 < trim["throttle"] < 1.0
    assert abs(trim["elevator_rad"]) < math.radians(30)


@pytest.mark.parametrize("va_mps, limit", [(14.0, "elevator"), (39.0, "throttle")])
def test_trim_fails_clearly_outside_envelope(fdm, va_mps, limit, capfd):
    # below ~15.7 m/s the +/-30 deg elevator cannot hold the needed alpha (qdot); above
    # ~36.7 m/s full throttle cannot balance drag (udot): the propeller nears zero thrust
    capfd.readouterr()
    with pytest.raises(TrimError, match=rf"no level trim at {va_mps:.1f} m/s.*envelope"):
        _jsbsim_trim(fdm, va_mps)
    # the message above is this file's own text: which axis failed is JSBSim's word, on stdout
    axis = {"elevator": "qdot", "throttle": "udot"}[limit]
    said = capfd.readouterr().out
    assert f"{axis} doesn't appear to be trimmable" in said, said
    assert "trimmable" not in said.replace(f"{axis} doesn't appear to be trimmable", ""), said


# --- conventions: every sign the mapping relies on, checked on the running model -----------

def _forces_at(fdm, **cmds) -> jsbsim.FGFDMExec:
    fdm["ic/h-sl-ft"] = 100.0 * FT_PER_M
    fdm["ic/vt-fps"] = 25.0 * FT_PER_M
    fdm["ic/alpha-deg"] = 0.0
    fdm["ic/beta-deg"] = 0.0
    for name in ("elevator", "aileron", "rudder", "throttle"):
        fdm[f"fcs/{name}-cmd-norm"] = cmds.get(name, 0.0)
    for name in ("pitch", "roll", "yaw"):
        fdm[f"fcs/{name}-trim-cmd-norm"] = 0.0
    fdm.run_ic()
    fdm.run()
    return fdm


def test_control_and_propulsion_signs(fdm):
    base = _forces_at(fdm)
    m0, l0, n0 = (base[f"moments/{a}-aero-lbsft"] for a in "lmn")
    # positive elevator: trailing edge down, nose-down moment (B&M C_m_delta_e < 0)
    f = _forces_at(fdm, elevator=0.2)
    assert f["fcs/elevator-pos-rad"] > 0 and f["moments/m-aero-lbsft"] < m0
    # positive aileron: right roll (C_ell_delta_a > 0), slight adverse yaw (C_n_delta_a < 0)
    f = _forces_at(fdm, aileron=0.2)
    assert f["moments/l-aero-lbsft"] > l0 and f["moments/n-aero-lbsft"] < n0
    # positive rudder: trailing edge left, nose left (C_n_delta_r < 0)
    f = _forces_at(fdm, rudder=0.2)
    assert f["moments/n-aero-lbsft"] < n0
    # thrust forward along body x, and the airframe feels -Q in roll
    f = _forces_at(fdm, throttle=1.0)
    thrust_n, torque_nm = _bm_prop(25.0, 1.0, f["propulsion/bm/rho-kg_m3"])
    assert f["forces/fbx-external-lbs"] * 4.4482216 == pytest.approx(thrust_n, rel=1e-6)
    assert thrust_n > 0 and torque_nm > 0
    assert f["moments/l-external-lbsft"] * NM_PER_LBFFT == pytest.approx(-torque_nm, rel=1e-6)


def test_inertia_product_follows_bm_convention(fdm):
    """With a pure aileron input and zero rates, JSBSim's angular accelerations must be B&M's
    Gamma equations (ch. 3) with J_xz = +0.1204 kg m^2 (the sign JSBSim's
    negated_crossproduct_inertia attribute decides)."""
    f = _forces_at(fdm, aileron=0.5)
    l_nm = f["moments/l-total-lbsft"] * NM_PER_LBFFT
    n_nm = f["moments/n-total-lbsft"] * NM_PER_LBFFT
    jx, jz, jxz = BM["Jx"], BM["Jz"], BM["Jxz"]
    gam = jx * jz - jxz**2
    assert f["accelerations/pdot-rad_sec2"] == pytest.approx((jz * l_nm + jxz * n_nm) / gam, rel=1e-3)
    assert f["accelerations/rdot-rad_sec2"] == pytest.approx((jxz * l_nm + jx * n_nm) / gam, rel=1e-3)


# --- dynamics: JSBSim's Jacobian vs the authors' published linear model ----------------------

# mavsim_python design_projects/model_coef.py (same trim, Va = 25 m/s): rows/columns
# (u, w, q) of A_lon and (v, p, r) of A_lat, i.e. d(udot, wdot, qdot)/d(u, w, q) and
# d(vdot, pdot, rdot)/d(v, p, r) in SI units.
PUBLISHED_A_LON = [[-0.206751, 0.501088, -1.222177],
                   [-0.561011, -4.463973, 24.370933],
                   [0.200319, -3.992960, -5.294738]]
PUBLISHED_A_LAT = [[-0.776773, 1.252151, -24.968623],
                   [-3.866719, -22.628851, 10.905041],
                   [0.783077, -0.115092, -1.227655]]


def test_linearisation_matches_published_state_space(fdm):
    """Every stability derivative enters these 18 numbers (with its b/2V or c/2V scaling),
    so this checks the whole mapping, lateral signs included, beyond what a trim can.
    Tolerance 1 % + 0.004: the g_eff trim sits 0.3 mrad lower in alpha (moves X_w, X_q by
    ~0.7 %), and JSBSim's drag acts along the wind axis, adding -D/(m Va) = -0.0034 1/s to
    Y_v (B&M's drag is stability-axis)."""
    _jsbsim_trim(fdm, 25.0)
    trim = {"u-fps": fdm["velocities/u-fps"], "v-fps": fdm["velocities/v-fps"],
            "w-fps": fdm["velocities/w-fps"], "p-rad_sec": 0.0, "q-rad_sec": 0.0, "r-rad_sec": 0.0}
    theta_rad, phi_rad = fdm["attitude/theta-rad"], fdm["attitude/phi-rad"]

    def accelerations(name: str, delta: float) -> np.ndarray:
        for key, value in trim.items():
            fdm[f"ic/{key}"] = value + (delta if key == name else 0.0)
        fdm["ic/theta-rad"] = theta_rad
        fdm["ic/phi-rad"] = phi_rad
        fdm.run_ic()  # evaluates forces and accelerations at the set state, no time step
        return np.array([fdm["accelerations/udot-ft_sec2"] * 0.3048, fdm["accelerations/vdot-ft_sec2"] * 0.3048,
                         fdm["accelerations/wdot-ft_sec2"] * 0.3048, fdm["accelerations/pdot-rad_sec2"],
                         fdm["accelerations/qdot-rad_sec2"], fdm["accelerations/rdot-rad_sec2"]])

    def column(name: str) -> np.ndarray:
        step_si = 0.1 if name.endswith("fps") else 0.01  # 0.1 m/s, 0.01 rad/s
        step = step_si * FT_PER_M if name.endswith("fps") else step_si
        return (accelerations(name, step) - accelerations(name, -step)) / (2 * step_si)

    cols = {n: column(n) for n in trim}
    udot, vdot, wdot, pdot, qdot, rdot = range(6)
    a_lon = [[cols[c][row] for c in ("u-fps", "w-fps", "q-rad_sec")] for row in (udot, wdot, qdot)]
    a_lat = [[cols[c][row] for c in ("v-fps", "p-rad_sec", "r-rad_sec")] for row in (vdot, pdot, rdot)]
    np.testing.assert_allclose(a_lon, PUBLISHED_A_LON, rtol=1e-2, atol=4e-3)
    np.testing.assert_allclose(a_lat, PUBLISHED_A_LAT, rtol=1e-2, atol=4e-3)


# --- with the shared autopilot: trim by formation.fdm, inner-loop step responses -------------
#
# Specs of issue #2 (written for the Ranger EX, cruise 16 m/s), scaled to the Aerosonde's own
# cruise speed where they are speeds: airspeed step +3 m/s x (25/16) = +4.69 m/s. The turn
# step is kept at 0.1 rad/s: the Aerosonde sustains 0.27 rad/s at cruise (bank limit 0.6 rad,
# far inside its thrust and lift limits), so no scaling is needed. Measured with
# formation.stepresponse (trim at cruise, 100 m, 200 Hz, the definitions in its docstring).

from formation.airframe import load_airframe  # noqa: E402
from formation.fdm import Aircraft  # noqa: E402
from formation.interfaces import GeodeticOrigin, InitialState  # noqa: E402
from formation.stepresponse import StepSpec, airspeed_step, altitude_step, turn_rate_step  # noqa: E402

RANGER_CRUISE_MPS = 16.0          # the airframe the specs were written for
AEROSONDE_SPEC = StepSpec(airspeed_step_mps=3.0 * 25.0 / RANGER_CRUISE_MPS)
RATES_HZ = [100.0, 200.0, 1000.0]  # the inner loop runs inside JSBSim: must not depend on dt


@pytest.fixture(scope="module")
def airframe():
    return load_airframe("aerosonde")


def _flying(airframe, airspeed_mps: float, altitude_m: float = 100.0) -> Aircraft:
    ac = Aircraft(airframe, agent_id=0, origin=GeodeticOrigin(0.0, 0.0, 0.0),
                  integration_rate_hz=500, seed=1)
    ac.initialise(InitialState(north_m=0.0, east_m=0.0, altitude_m=altitude_m, heading_rad=0.0,
                               airspeed_mps=airspeed_mps))
    return ac


def test_gains_file_loads_and_limits_are_inside_the_trim_envelope(airframe):
    lim = airframe.gains.limits
    assert lim.cruise_airspeed_mps == 25.0
    for speed in (lim.airspeed_min_mps, lim.cruise_airspeed_mps, lim.airspeed_max_mps):
        trim = _flying(airframe, speed).trim_result
        assert 0.0 < trim.throttle < 1.0


# Below ~16.5 m/s the +/-30 deg elevator is the limit; formation.fdm's diagnosis names it either
# "elevator authority exhausted" or "below the stall speed" depending on where its Newton
# iteration stops, so only the speed is matched there.
@pytest.mark.parametrize("va_mps, reason", [(14.0, ""), (39.0, "above the maximum level speed")])
def test_initialise_fails_clearly_outside_envelope(airframe, va_mps, reason):
    with pytest.raises(TrimError, match=rf"'aerosonde': cannot trim level flight at {va_mps:.2f} m/s.*{reason}"):
        _flying(airframe, va_mps)


def test_engine_failure_cuts_thrust(airframe):
    """formation.fdm's fault writes propulsion/engine/set-running = 0; the throttle channel is
    gated by it, so V_in = 0 and the published model gives the braking, short-circuited motor."""
    ac = _flying(airframe, 25.0)
    thrust = ac.property_node("propulsion/bm/thrust-n")
    ac.step(50)
    assert thrust.get_double_value() > 0.5
    ac.set_engine_running(False)
    ac.step(50)
    assert ac.property_node("fcs/throttle-pos-norm").get_double_value() == 0.0
    assert thrust.get_double_value() < -10.0


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_airspeed_step(airframe, rate_hz):
    m = airspeed_step(airframe, integration_rate_hz=rate_hz, spec=AEROSONDE_SPEC)
    print(f"\nairspeed step +{m.step_mps:.2f} m/s: settles (2 %) in {m.settling_time_s:.2f} s, "
          f"overshoot {m.overshoot_pct:.1f} %, altitude excursion {m.max_altitude_deviation_m:.2f} m")
    assert m.passed, m.failures


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_turn_rate_step(airframe, rate_hz):
    m = turn_rate_step(airframe, integration_rate_hz=rate_hz, spec=AEROSONDE_SPEC)
    print(f"\nturn-rate step 0 -> {m.step_rps} rad/s: 90 % at {m.rise90_time_s:.2f} s, steady-state "
          f"error {m.steady_state_error_pct:.2f} %, overshoot {m.overshoot_pct:.1f} %, "
          f"|beta| max {m.max_sideslip_deg:.2f} deg")
    assert m.passed, m.failures
    assert m.overshoot_pct <= 10.0  # not in the spec; keeps the turn PI from being retuned into a bump


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_altitude_step(airframe, rate_hz):
    m = altitude_step(airframe, integration_rate_hz=rate_hz, spec=AEROSONDE_SPEC)
    print(f"\naltitude step +{m.step_m:g} m: settles (1 m) in {m.settling_time_s:.2f} s, overshoot "
          f"{m.overshoot_m:.2f} m, airspeed excursion {m.max_airspeed_deviation_mps:.2f} m/s")
    assert m.passed, m.failures

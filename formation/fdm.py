"""One aircraft's JSBSim instance: load, place in the air, trim, engage the autopilot, step.

The inner loop runs inside JSBSim (aircraft/systems/formation_autopilot.xml); Python only writes
three command properties and reads the state, through property nodes bound once at start-up.
Binding checks each property exists, because a JSBSim write to a misspelt name silently creates
a new property and the aircraft would fly on, ignoring the command.

Trim is our own (see ``_Trimmer``): JSBSim's ``do_trim`` cannot converge with a small electric
propeller at its real inertia, and raising the inertia ~300x (the usual work-around) makes the
propeller a gyroscope strong enough to flip a 3 kg airframe.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import jsbsim
import numpy as np

from formation.airframe import Airframe
from formation.errors import AirframeError, PropertyBindingError, TrimError
from formation.frames import FT_PER_M, M_PER_FT, LocalFrame, ned_to_geodetic, wrap_pi
from formation.interfaces import AgentState, Commands, GeodeticOrigin, InitialState


G_MPS2 = 9.80665
KT_TO_FPS = 1.68781

# MIL-F-8785C low-altitude wind speed at 20 ft for each severity band, numbered as JSBSim's
# Milspec severity (FGWinds.h: 3 = light, 4 = moderate, 6 = severe; W20 15/30/45 kt, milspec
# Fig. 11).
_MILSPEC_W20_KT = {0: 0.0, 1: 15.0, 2: 15.0, 3: 15.0, 4: 30.0, 5: 30.0, 6: 45.0, 7: 45.0}
# Our Dryden gusts (``_DrydenGusts``) are updated at this rate (held between updates): their
# shortest time constant at 100 m AGL is L_w / V ~ 5 s, so 100 Hz is a fine sampling.
_GUST_UPDATE_HZ = 100.0
# simulation/randomseed is a C int: a larger seed is written reduced into its range (the
# gusts, which JSBSim does not draw, take the seed whole)
_JSBSIM_SEED_RANGE = 2**31 - 1

# health(): below this height the aircraft has hit the (flat) ground
_GROUND_CONTACT_AGL_M = 0.3
# health(): "stall" once alpha has stayed beyond this for this long (deep stall, not a buffet)
_DEEP_STALL_ALPHA_RAD = math.radians(25.0)
_DEEP_STALL_TIME_S = 2.0
# health(): "diverged" at or beyond this true airspeed (the speed of sound at sea level): no
# propeller UAV gets there, a numerical blow-up of the integration (too coarse a step) does,
# and its huge but finite numbers must end the flight before they reach the radio encoder
_DIVERGED_VT_FPS = 340.0 / M_PER_FT


@dataclass(frozen=True)
class TrimResult:
    airspeed_mps: float
    altitude_m: float
    alpha_rad: float
    throttle: float
    pitch_trim_norm: float
    gamma_rad: float
    residual_udot_mps2: float
    residual_wdot_mps2: float
    residual_qdot_rps2: float
    iterations: int


def _quiet_jsbsim() -> None:
    # The banner and load reports go to stdout; a fleet would print them once per aircraft.
    jsbsim.FGJSBBase().debug_lvl = 0


class _Props:
    """Property nodes bound once; every name checked to exist."""

    def __init__(self, fdm: jsbsim.FGFDMExec, airframe: str) -> None:
        self._pm = fdm.get_property_manager()
        self._airframe = airframe

    def node(self, path: str) -> jsbsim.FGPropertyNode:
        node = self._pm.get_node(path, False)
        if node is None:
            raise PropertyBindingError(
                f"airframe {self._airframe!r}: property {path!r} does not exist in the loaded "
                "model (misspelt, or the airframe does not include the formation autopilot)",
                field=path)
        return node

    def find(self, path: str) -> jsbsim.FGPropertyNode | None:
        """The node if the model has it (for optional, airframe-specific outputs)."""
        return self._pm.get_node(path, False)


class _DrydenGusts:
    """MIL-F-8785C low-altitude Dryden gusts (u, v, w), evaluated at the height above ground.

    Why not JSBSim's own Milspec model: JSBSim 1.3.3 evaluates its altitude-dependent tables at
    the altitude above *sea level* (``FGWinds::Run`` calls ``Turbulence(in.AltitudeASL)``), so an
    aircraft 100 m above ground at Brasilia (1100 m MSL, 3937 ft) gets the medium/high-altitude
    model: sigma_u = sigma_v = sigma_w from the exceedance table (severity 3: 2.25 m/s), scale
    length 1750 ft (533 m), and the W20 wind speed ignored. Measured on the Ranger EX at 100 m
    AGL, 19.2 m/s, severity 3: 2.1-2.3 m/s in all three axes, against the milspec's 1.07 m/s
    (u, v) and 0.77 m/s (w) for that height (docs/controllers.md "Turbulence").

    Same discrete form as JSBSim's Milspec (Yeager 1998 eqs 30-32, MIL-STD-1797A forward
    difference), same formulas for sigma and L below 1000 ft AGL (clipped to 10..1000 ft: the
    project flies below 300 m), u along the mean wind (north without one, as JSBSim). Not
    reproduced: JSBSim's rotational gusts p, q, r (its gust-rate properties cannot be written).
    The stream is this aircraft's own, from its seed.
    """

    def __init__(self, severity: int, seed: int) -> None:
        self.w20_fps = _MILSPEC_W20_KT[severity] * KT_TO_FPS
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        import random
        self._rng = random.Random(self.seed)
        self.u_fps = self.v_fps = self.w_fps = 0.0

    def step(self, dt_s: float, airspeed_fps: float, h_agl_ft: float) -> tuple[float, float, float]:
        h = 10.0 if h_agl_ft < 10.0 else (1000.0 if h_agl_ft > 1000.0 else h_agl_ft)
        v = airspeed_fps if airspeed_fps > 1.0 else 1.0
        k = 0.177 + 0.000823 * h
        tau_u = h / k ** 1.2 / v          # L_u / V   (milspec Fig. 10)
        tau_w = h / v                     # L_w = h
        sig_w = 0.1 * self.w20_fps        # sigma_w = 0.1 W20; sigma_u = sigma_w / k^0.4 (Fig. 11)
        sig_u = sig_w / k ** 0.4
        g = self._rng.gauss
        self.u_fps = (1.0 - dt_s / tau_u) * self.u_fps + sig_u * math.sqrt(2.0 * dt_s / tau_u) * g()
        self.v_fps = (1.0 - 2.0 * dt_s / tau_u) * self.v_fps \
            + sig_u * math.sqrt(4.0 * dt_s / tau_u) * g()
        self.w_fps = (1.0 - 2.0 * dt_s / tau_w) * self.w_fps \
            + sig_w * math.sqrt(4.0 * dt_s / tau_w) * g()
        return self.u_fps, self.v_fps, self.w_fps


# JSBSim elements that draw random numbers: a sensor's <noise>, the <random/> and <urandom/>
# functions
_RANDOM_ELEMENTS = (b"<noise", b"<random", b"<urandom")


def _draws_random(files) -> bool:
    return any(tag in path.read_bytes() for path in files for tag in _RANDOM_ELEMENTS)


class TrimCache:
    """Level-trim solutions already found in this process, by everything they depend on: the
    airframe's files and inner-loop gains, the integration step, the origin and the initial
    state (and the aircraft's seed, for an airframe that draws random numbers).

    Every run of a seed sweep, and every flight of a tuning loop, starts its aircraft as the
    first did; the Newton search is ~90 % of a trim (~0.3 s an aircraft). The state a trim
    leaves depends on its solution alone (:meth:`Aircraft.initialise` settles it from rest),
    so a run flies the same bytes with or without the cache (tested). One per process or
    worker, passed in explicitly; the oldest entries go beyond ``max_entries``."""

    def __init__(self, max_entries: int = 4096) -> None:
        self.max_entries = max_entries
        # a solution and its iterations, or the message of the TrimError the search ended in
        # (the same key fails the same way: a sweep's every seed of a set that cannot start
        # searched again to fail again)
        self._solutions: dict[tuple, tuple[tuple[float, ...], int] | str] = {}
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._solutions)

    def get(self, key: tuple) -> tuple[tuple[float, ...], int] | None:
        """The solution found for ``key`` before, None if none was searched; raises the
        TrimError a search for it ended in."""
        found = self._solutions.get(key)
        if found is None:
            self.misses += 1
            return None
        self.hits += 1
        if isinstance(found, str):
            raise TrimError(found)
        return found

    def put(self, key: tuple, x, iterations: int) -> None:
        self._keep(key, (tuple(float(v) for v in x), int(iterations)))

    def put_failure(self, key: tuple, error: TrimError) -> None:
        self._keep(key, str(error))

    def _keep(self, key: tuple, entry) -> None:
        self._solutions[key] = entry
        while len(self._solutions) > self.max_entries:
            del self._solutions[next(iter(self._solutions))]


@functools.cache
def process_trim_cache() -> TrimCache:
    """The trim cache of this process, for worker functions (a sweep's runs, a tuning search's
    flights) that fly many starts alike one after another; everything else passes its own or
    none. It cannot change a flight, only how long its start takes."""
    return TrimCache()


class Aircraft:
    """One aircraft (satisfies formation.interfaces.FlightModel)."""

    def __init__(self, airframe: Airframe, *, agent_id: int, origin: GeodeticOrigin,
                 integration_rate_hz: float, seed: int,
                 wind_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 turbulence_severity: int = 0) -> None:
        if not 1.0 <= integration_rate_hz <= 10000.0:
            raise ValueError(f"integration_rate_hz {integration_rate_hz} out of range")
        if turbulence_severity not in _MILSPEC_W20_KT:
            raise ValueError(f"turbulence_severity must be 0..7, got {turbulence_severity}")
        self.agent_id = agent_id
        self.airframe = airframe
        self._origin = origin
        self._frame = LocalFrame(origin)
        self._dt_s = 1.0 / integration_rate_hz
        self._seed = seed
        # Steady wind does not change an air-mass trim, so trim runs in still air; afterwards
        # the ground velocity is set to air velocity + wind and only then the wind switched on
        # (run_ic() resets the atmosphere's wind to the initial condition's, which is zero).
        self._wind_ned_mps = tuple(float(v) for v in wind_ned_mps)
        self._gusts = _DrydenGusts(turbulence_severity, seed) if turbulence_severity else None
        self._gust_every = max(1, round(integration_rate_hz / _GUST_UPDATE_HZ))
        self._gust_dt_s = self._gust_every * self._dt_s
        self._gust_countdown = 0
        self._gusts_on = False
        self._t0_s = 0.0
        self._stall_since_s: float | None = None
        self._initialised = False
        self.trim_result: TrimResult | None = None
        self._load()

    def _load(self) -> None:
        """A freshly loaded JSBSim instance, its property nodes bound. A used one is never
        reset for a new start: ``reset_to_initial_conditions`` keeps the initial condition's
        internal state (its velocities and attitude are recomputed from the last values set,
        in floating point), so a reset instance starts a few ulps away from a fresh one."""
        airframe = self.airframe
        _quiet_jsbsim()
        fdm = jsbsim.FGFDMExec(None)
        fdm.set_debug_level(0)
        # before loading: FCS filters take their coefficients from dt at load time
        fdm.set_dt(self._dt_s)
        try:
            ok = fdm.load_model_with_paths(airframe.name, str(airframe.root),
                                           str(airframe.directory),
                                           str(airframe.systems_directory))
        except jsbsim.BaseError as exc:
            raise AirframeError(f"airframe {airframe.name!r}: JSBSim could not load the model: "
                                f"{exc}", source=str(airframe.model_file)) from None
        if not ok:
            raise AirframeError(f"airframe {airframe.name!r}: JSBSim could not load the model",
                                source=str(airframe.model_file))
        fdm.disable_output()
        self._fdm = fdm
        self._props = _Props(fdm, airframe.name)
        p = self._props.node
        # JSBSim's own random stream, per instance: no shipped airframe draws from it (its
        # turbulence is off, the gusts are _DrydenGusts'), but one that adds a noise element
        # must not give every aircraft the same draws
        self._seed_node = p("simulation/randomseed")
        self._seed_node.set_double_value(float(self._seed % _JSBSIM_SEED_RANGE))
        self._used = False
        for gain, value in airframe.gains.inner_loop.items():
            p(airframe.gain_property(gain)).set_double_value(value)

        # writes
        self._cmd_airspeed = p("autopilot/command/airspeed-mps")
        self._cmd_turn = p("autopilot/command/turn-rate-rps")
        self._cmd_altitude = p("autopilot/command/altitude-m")
        self._engaged = p("autopilot/engaged")
        self._trim_throttle = p("autopilot/trim/throttle-norm")
        self._trim_pitch = p("autopilot/trim/pitch-rad")
        self._running = p("propulsion/engine/set-running")
        # reads (hot path)
        self._t = p("simulation/sim-time-sec")
        self._lat = p("position/lat-geod-deg")
        self._lon = p("position/long-gc-deg")
        self._h_agl_ft = p("position/h-agl-ft")
        self._vn = p("velocities/v-north-fps")
        self._ve = p("velocities/v-east-fps")
        self._vd = p("velocities/v-down-fps")
        self._phi = p("attitude/phi-rad")
        self._theta = p("attitude/theta-rad")
        self._psi = p("attitude/psi-rad")
        self._vt = p("velocities/vt-fps")
        self._psidot = p("velocities/psidot-rad_sec")
        self._beta = p("aero/beta-rad")
        self._alpha = p("aero/alpha-rad")
        self._throttle = p("fcs/throttle-cmd-norm")
        self._nodes_for_trim = {name: p(name) for name in (
            "fcs/throttle-cmd-norm", "fcs/pitch-trim-cmd-norm", "fcs/elevator-cmd-norm",
            "fcs/aileron-cmd-norm", "fcs/rudder-cmd-norm", "fcs/roll-trim-cmd-norm",
            "fcs/yaw-trim-cmd-norm", "accelerations/udot-ft_sec2", "accelerations/wdot-ft_sec2",
            "accelerations/qdot-rad_sec2", "ic/alpha-rad")}
        # environment
        self._wind = (p("atmosphere/wind-north-fps"), p("atmosphere/wind-east-fps"),
                      p("atmosphere/wind-down-fps"))
        self._ic_ground_velocity = (p("ic/vn-fps"), p("ic/ve-fps"), p("ic/vd-fps"))
        self._ic_theta = p("ic/theta-rad")
        # Turbulence: our Dryden gusts (``_DrydenGusts``: JSBSim's Milspec model reads its tables
        # at the altitude above sea level) written into JSBSim's gust wind, which it adds to the
        # total wind; JSBSim's own turbulence stays off. Switched on only after trim: gusts would
        # make the trim residuals noise.
        self._turb_type = p("atmosphere/turb-type")
        self._turb_type.set_double_value(0.0)
        self._gust_nodes = (p("atmosphere/gust-north-fps"), p("atmosphere/gust-east-fps"),
                            p("atmosphere/gust-down-fps"))
        self._ic = {name: p(name) for name in (
            "ic/lat-geod-deg", "ic/long-gc-deg", "ic/terrain-elevation-ft", "ic/h-agl-ft",
            "ic/psi-true-rad", "ic/vt-fps", "ic/gamma-rad", "ic/beta-rad", "ic/phi-rad",
            "ic/alpha-rad", "ic/p-rad_sec", "ic/q-rad_sec", "ic/r-rad_sec")}

    # ----------------------------------------------------------------- set-up

    def initialise(self, initial: InitialState, *, trim_cache: TrimCache | None = None) -> None:
        """Place in the air, trim wings-level at the initial airspeed and altitude, engage the
        autopilot holding them and the initial heading. Raises TrimError.

        ``trim_cache``: solutions found before in this process; an aircraft that starts as one
        did before skips the search and flies bit for bit the same (see :class:`TrimCache`)."""
        key = self.trim_key(initial) if trim_cache is not None else None
        solution = trim_cache.get(key) if key is not None else None
        if solution is None:
            self._place(initial)
            try:
                x, iterations = _Trimmer(self).solve(initial.airspeed_mps)
            except TrimError as exc:
                if key is not None:
                    trim_cache.put_failure(key, exc)
                raise
            if key is not None:
                trim_cache.put(key, x, iterations)
        else:
            x, iterations = solution
        # A fresh instance settled at the solution from rest: the state the flight starts
        # from depends on the solution alone, not on the search that found it (each residual
        # evaluation spins the propeller and servos up from the last one's), so a cached
        # solution flies the same bytes.
        self._place(initial)
        result = _Trimmer(self).settle(initial.airspeed_mps, x, iterations)
        self.trim_result = result
        if any(self._wind_ned_mps):
            self._enter_wind(initial, result)
        self._trim_throttle.set_double_value(result.throttle)
        self._trim_pitch.set_double_value(result.alpha_rad)   # gamma = 0: theta = alpha
        self.set_commands(Commands(initial.airspeed_mps, 0.0, initial.altitude_m))
        self._engaged.set_double_value(1.0)
        self._gusts_on = self._gusts is not None
        self._gust_countdown = 0
        self._t0_s = self._t.get_double_value()
        self._stall_since_s = None
        self._initialised = True

    def trim_steady(self, initial: InitialState, *, throttle: float | None = None) -> TrimResult:
        """Trim without engaging the autopilot: level flight, or with ``throttle`` given the
        steady climb it sustains (envelope calculations). Raises TrimError."""
        self._place(initial)
        return _Trimmer(self).trim(initial.airspeed_mps, throttle=throttle)

    def _enter_wind(self, initial: InitialState, trim: TrimResult) -> None:
        air = (initial.airspeed_mps * math.cos(initial.heading_rad),
               initial.airspeed_mps * math.sin(initial.heading_rad), 0.0)
        for node, a, w in zip(self._ic_ground_velocity, air, self._wind_ned_mps):
            node.set_double_value((a + w) * FT_PER_M)
        self._ic_theta.set_double_value(trim.alpha_rad)
        self._ic["ic/phi-rad"].set_double_value(0.0)
        self._ic["ic/psi-true-rad"].set_double_value(initial.heading_rad)
        self._fdm.run_ic()
        for node, w in zip(self._wind, self._wind_ned_mps):
            node.set_double_value(w * FT_PER_M)
        # one pass with time frozen, so air data (airspeed, sideslip) include the wind at t = 0
        self._fdm.suspend_integration()
        self._fdm.run()
        self._fdm.resume_integration()

    def trim_key(self, initial: InitialState) -> tuple:
        """Everything a level trim's solution and the state it leaves depend on."""
        from formation.provenance import airframe_files, files_sha256

        af = self.airframe
        files = airframe_files(af)
        o = self._origin
        return (af.name, files_sha256(files, af.root),
                tuple(sorted(af.gains.inner_loop.items())), self._dt_s,
                (o.latitude_deg, o.longitude_deg, o.altitude_msl_m),
                (initial.north_m, initial.east_m, initial.altitude_m, initial.heading_rad,
                 initial.airspeed_mps),
                # the trim flies the FCS: an element that draws from JSBSim's random stream
                # makes the solution depend on this aircraft's seed
                self._seed if _draws_random(files) else None)

    def _place(self, initial: InitialState) -> None:
        if self._used:
            # a second start must not inherit integrator, filter or rpm states (nor the
            # random stream, nor the initial condition's round-off): it is a fresh aircraft
            self._load()
        self._used = True
        lat, lon, _ = ned_to_geodetic(self._origin, (initial.north_m, initial.east_m,
                                                     -initial.altitude_m))
        ic = self._ic
        ic["ic/terrain-elevation-ft"].set_double_value(self._origin.altitude_msl_m * FT_PER_M)
        ic["ic/lat-geod-deg"].set_double_value(lat)
        ic["ic/long-gc-deg"].set_double_value(lon)
        ic["ic/h-agl-ft"].set_double_value(initial.altitude_m * FT_PER_M)
        ic["ic/psi-true-rad"].set_double_value(initial.heading_rad)
        self._turb_type.set_double_value(0.0)
        # no gusts during trim; a second initialise restarts the gust stream like a fresh one
        self._gusts_on = False
        if self._gusts is not None:
            self._gusts.reset()
        for node in self._gust_nodes:
            node.set_double_value(0.0)
        self._engaged.set_double_value(0.0)
        self._running.set_double_value(1.0)
        self._initialised = False

    # ----------------------------------------------------------------- hot path

    def set_commands(self, commands: Commands) -> None:
        self._cmd_airspeed.set_double_value(commands.airspeed_mps)
        self._cmd_turn.set_double_value(commands.turn_rate_rps)
        self._cmd_altitude.set_double_value(commands.altitude_m)

    def step(self, n_steps: int) -> None:
        run = self._fdm.run
        if not self._gusts_on:
            for _ in range(n_steps):
                run()
        else:
            for _ in range(n_steps):
                if self._gust_countdown == 0:
                    self._update_gusts()
                    self._gust_countdown = self._gust_every
                self._gust_countdown -= 1
                run()
        alpha = self._alpha.get_double_value()
        if alpha > _DEEP_STALL_ALPHA_RAD or alpha < -_DEEP_STALL_ALPHA_RAD:
            if self._stall_since_s is None:
                self._stall_since_s = self._t.get_double_value()
        else:
            self._stall_since_s = None

    def _update_gusts(self) -> None:
        u, v, w = self._gusts.step(self._gust_dt_s, self._vt.get_double_value(),
                                   self._h_agl_ft.get_double_value())
        wn, we, _ = self._wind_ned_mps
        psiw = math.atan2(we, wn) if (wn or we) else 0.0  # u along the mean wind, as JSBSim
        c, s = math.cos(psiw), math.sin(psiw)
        gn, ge, gd = self._gust_nodes
        gn.set_double_value(c * u - s * v)
        ge.set_double_value(s * u + c * v)
        gd.set_double_value(w)

    @property
    def time_s(self) -> float:
        return self._t.get_double_value() - self._t0_s

    def state(self) -> AgentState:
        lat = self._lat.get_double_value()
        lon = self._lon.get_double_value()
        h_m = self._h_agl_ft.get_double_value() * M_PER_FT
        north, east, _ = self._frame.to_ned(lat, lon, self._origin.altitude_msl_m)
        # positional, in field order: this runs every tick for every aircraft
        return AgentState(
            self._t.get_double_value() - self._t0_s,
            (north, east, -h_m),
            (self._vn.get_double_value() * M_PER_FT,
             self._ve.get_double_value() * M_PER_FT,
             self._vd.get_double_value() * M_PER_FT),
            self._phi.get_double_value(),
            self._theta.get_double_value(),
            wrap_pi(self._psi.get_double_value()),
            self._vt.get_double_value() * M_PER_FT,
            self._psidot.get_double_value(),
            self._beta.get_double_value(),
            h_m,
            lat,
            lon,
            self._throttle.get_double_value(),
        )

    def health(self) -> str | None:
        """None when fine; else "nan", "diverged" (a numerical blow-up: airspeed at Mach 1
        or infinite), "ground_contact" or "stall" (deep stall held 2 s)."""
        h_ft = self._h_agl_ft.get_double_value()
        vt = self._vt.get_double_value()
        if math.isnan(h_ft) or math.isnan(vt) or math.isnan(self._phi.get_double_value()):
            return "nan"
        if vt >= _DIVERGED_VT_FPS or math.isinf(h_ft):
            return "diverged"
        if h_ft * M_PER_FT < _GROUND_CONTACT_AGL_M:
            return "ground_contact"
        if (self._stall_since_s is not None
                and self._t.get_double_value() - self._stall_since_s >= _DEEP_STALL_TIME_S):
            return "stall"
        return None

    def set_engine_running(self, running: bool) -> None:
        self._running.set_double_value(1.0 if running else 0.0)

    # ----------------------------------------------------------------- misc

    @property
    def seed(self) -> int:
        return self._seed

    @property
    def dt_s(self) -> float:
        return self._dt_s

    def property_node(self, path: str) -> jsbsim.FGPropertyNode:
        """A checked property node, for tools (step responses, tuning, benchmarks)."""
        return self._props.node(path)

    # Where an airframe reports the electrical power its motor draws, in order of
    # preference: a model of its own (the aerosonde's published motor model), else JSBSim's
    # electric engine, whose shaft power equals electrical power for a lossless motor.
    _POWER_PROPERTIES = (("propulsion/bm/electric-power-w", 1.0),
                         ("propulsion/engine/power-hp", 745.69987))

    def electric_power_w(self) -> float:
        """Electrical power drawn by the propulsion now [W] (range and endurance need it:
        throttle is not proportional to power for every motor model)."""
        for path, scale in self._POWER_PROPERTIES:
            node = self._props.find(path)
            if node is not None:
                return node.get_double_value() * scale
        raise PropertyBindingError(f"airframe {self.airframe.name!r}: no electrical power "
                                   f"property (one of {[p for p, _ in self._POWER_PROPERTIES]})")


class _Trimmer:
    """Wings-level, constant-altitude trim by Newton iteration on JSBSim's own accelerations.

    Unknowns: angle of attack, throttle, pitch trim. Residuals: udot, wdot, qdot at the initial
    condition. Each residual evaluation first brings the propeller rpm and the servo filters to
    their steady state with the airframe held at the initial condition: ``run_ic()`` resets the
    airframe but not the propeller or the FCS, so alternating ``run_ic(); run()`` integrates the
    engine and servos alone. A coarser time step is used for that spin-up (the rpm time constant
    is 0.3-1 s), then restored. Bounded in iterations, so it fails fast instead of hanging.
    """

    MAX_NEWTON = 25
    MAX_SPIN = 3000
    SPIN_DT_S = 0.02
    TOL_ACC_MPS2 = 1e-3
    TOL_QDOT_RPS2 = 1e-3
    ALPHA_MAX_RAD = math.radians(20.0)

    def __init__(self, aircraft: Aircraft) -> None:
        self.ac = aircraft
        self.fdm = aircraft._fdm
        n = aircraft._nodes_for_trim
        self.throttle = n["fcs/throttle-cmd-norm"]
        self.pitch_trim = n["fcs/pitch-trim-cmd-norm"]
        self.zeroed = [n[k] for k in ("fcs/elevator-cmd-norm", "fcs/aileron-cmd-norm",
                                      "fcs/rudder-cmd-norm", "fcs/roll-trim-cmd-norm",
                                      "fcs/yaw-trim-cmd-norm")]
        self.udot = n["accelerations/udot-ft_sec2"]
        self.wdot = n["accelerations/wdot-ft_sec2"]
        self.qdot = n["accelerations/qdot-rad_sec2"]
        self.ic = aircraft._ic

    def _accelerations(self) -> np.ndarray:
        return np.array([self.udot.get_double_value() * M_PER_FT,
                         self.wdot.get_double_value() * M_PER_FT,
                         self.qdot.get_double_value()])

    def _residual(self, x: np.ndarray) -> np.ndarray:
        alpha, second, pitch_trim = (float(v) for v in x)
        if self.fixed_throttle is None:
            self.throttle.set_double_value(second)
        else:
            self.throttle.set_double_value(self.fixed_throttle)
            self.ic["ic/gamma-rad"].set_double_value(second)
        self.pitch_trim.set_double_value(pitch_trim)
        self.ic["ic/alpha-rad"].set_double_value(alpha)
        fdm = self.fdm
        previous = None
        for k in range(self.MAX_SPIN):
            fdm.run_ic()
            acc = self._accelerations()
            if not np.all(np.isfinite(acc)):
                return acc
            if previous is not None and np.max(np.abs(acc - previous)) < 1e-7:
                return acc
            previous = acc
            # the first steps from rest at the simulation dt: the electric motor's torque at
            # zero rpm is huge and a coarse step would overshoot
            fdm.set_dt(self.ac._dt_s if k < 50 else self.SPIN_DT_S)
            fdm.run()
        return previous if previous is not None else self._accelerations()

    def trim(self, airspeed_mps: float, *, throttle: float | None = None) -> TrimResult:
        """Level flight (throttle free), or, given ``throttle``, the steady climb it sustains
        (flight-path angle free, reported in ``TrimResult.gamma_rad``)."""
        x, r, it = self._search(airspeed_mps, throttle)
        return self._finish(x, r, it, airspeed_mps)

    def solve(self, airspeed_mps: float) -> tuple[tuple[float, ...], int]:
        """Level flight's solution (alpha, throttle, pitch trim) and the Newton iterations it
        took; raises TrimError. :meth:`settle` then puts the aircraft in it."""
        x, r, it = self._search(airspeed_mps, None)
        self._check(x, r, it, airspeed_mps)
        return tuple(float(v) for v in x), it

    def settle(self, airspeed_mps: float, x: tuple[float, ...], iterations: int) -> TrimResult:
        """Level flight at solution ``x`` of :meth:`solve`, engine and servos spun up from the
        state the aircraft is in (from rest, after ``Aircraft._place``)."""
        self._prepare(airspeed_mps, None)
        try:
            r = self._residual(np.array(x))
        finally:
            self.fdm.set_dt(self.ac._dt_s)
        return self._finish(np.array(x), r, iterations, airspeed_mps)

    def _prepare(self, airspeed_mps: float, throttle: float | None) -> None:
        ic = self.ic
        ic["ic/vt-fps"].set_double_value(airspeed_mps * FT_PER_M)
        for key in ("ic/gamma-rad", "ic/beta-rad", "ic/phi-rad", "ic/p-rad_sec", "ic/q-rad_sec",
                    "ic/r-rad_sec"):
            ic[key].set_double_value(0.0)
        for node in self.zeroed:
            node.set_double_value(0.0)
        self.fixed_throttle = throttle

    def _search(self, airspeed_mps: float, throttle: float | None
                ) -> tuple[np.ndarray, np.ndarray, int]:
        """Newton's converged (x, residual, iterations); raises TrimError."""
        name = self.ac.airframe.name
        self._prepare(airspeed_mps, throttle)
        if throttle is None:
            lo = np.array([-0.15, 0.0, -1.0])
            hi = np.array([self.ALPHA_MAX_RAD, 1.0, 1.0])
            x = np.array([0.05, 0.4, 0.0])
        else:   # x[1] is the flight-path angle
            lo = np.array([-0.15, -0.6, -1.0])
            hi = np.array([self.ALPHA_MAX_RAD, 0.6, 1.0])
            x = np.array([0.05, 0.0, 0.0])
        scale = np.array([1.0, 1.0, 0.3])  # qdot is stiffer than the forces
        fdm = self.fdm
        try:
            r = self._residual(x)
            it = 0
            best, stalled = float("inf"), 0
            for it in range(1, self.MAX_NEWTON + 1):
                # no equilibrium exists: stop after 4 iterations without 1 % progress
                norm = float(np.linalg.norm(r * scale)) if np.all(np.isfinite(r)) else float("inf")
                stalled = stalled + 1 if norm > 0.99 * best else 0
                best = min(best, norm)
                if stalled >= 4:
                    break
                if not np.all(np.isfinite(r)):
                    break
                if abs(r[0]) < self.TOL_ACC_MPS2 and abs(r[1]) < self.TOL_ACC_MPS2 \
                        and abs(r[2]) < self.TOL_QDOT_RPS2:
                    return x, r, it
                jac = np.empty((3, 3))
                steps = np.array([1e-3, 1e-3, 1e-3])
                for j in range(3):
                    xp = x.copy()
                    xp[j] += steps[j] if xp[j] + steps[j] <= hi[j] else -steps[j]
                    jac[:, j] = (self._residual(xp) - r) / (xp[j] - x[j])
                try:
                    dx = np.linalg.solve(jac, -r)
                except np.linalg.LinAlgError:
                    break
                # damped step, limited so one bad Jacobian cannot throw the state into a spin
                limit = np.array([0.05, 0.2, 0.2])
                factor = min(1.0, float(np.min(limit / np.maximum(np.abs(dx), 1e-12))))
                x_new = np.clip(x + factor * dx, lo, hi)
                r_new = self._residual(x_new)
                # backtrack when the step made things worse
                for _ in range(4):
                    if np.all(np.isfinite(r_new)) and \
                            np.linalg.norm(r_new * scale) < np.linalg.norm(r * scale):
                        break
                    factor *= 0.5
                    x_new = np.clip(x + factor * dx, lo, hi)
                    r_new = self._residual(x_new)
                x, r = x_new, r_new
            raise TrimError(self._diagnose(name, airspeed_mps, x, r, it))
        finally:
            fdm.set_dt(self.ac._dt_s)

    def _check(self, x: np.ndarray, r: np.ndarray, it: int, airspeed_mps: float) -> None:
        alpha, second, pitch_trim = (float(v) for v in x)
        throttle = second if self.fixed_throttle is None else self.fixed_throttle
        gamma = 0.0 if self.fixed_throttle is None else second
        # a solution on a bound is not an equilibrium the aircraft can hold with margin
        on_bound = (throttle >= 1.0 - 1e-6 or throttle <= 1e-6) if self.fixed_throttle is None \
            else abs(gamma) >= 0.6 - 1e-6
        if on_bound or abs(pitch_trim) >= 1.0 - 1e-6 or alpha >= self.ALPHA_MAX_RAD - 1e-6:
            raise TrimError(self._diagnose(self.ac.airframe.name, airspeed_mps, x, r, it))

    def _finish(self, x: np.ndarray, r: np.ndarray, it: int, airspeed_mps: float) -> TrimResult:
        self._check(x, r, it, airspeed_mps)
        alpha, second, pitch_trim = (float(v) for v in x)
        throttle = second if self.fixed_throttle is None else self.fixed_throttle
        gamma = 0.0 if self.fixed_throttle is None else second
        self.fdm.set_dt(self.ac._dt_s)
        self.fdm.run_ic()
        h_m = self.ic["ic/h-agl-ft"].get_double_value() * M_PER_FT
        return TrimResult(airspeed_mps=airspeed_mps, altitude_m=h_m, alpha_rad=alpha,
                          throttle=throttle, pitch_trim_norm=pitch_trim, gamma_rad=gamma,
                          residual_udot_mps2=float(r[0]), residual_wdot_mps2=float(r[1]),
                          residual_qdot_rps2=float(r[2]), iterations=it)

    def _diagnose(self, name: str, airspeed_mps: float, x: np.ndarray, r: np.ndarray,
                  it: int) -> str:
        alpha, second, pitch_trim = (float(v) for v in x)
        h_m = self.ic["ic/h-agl-ft"].get_double_value() * M_PER_FT
        # the air is the MSL altitude's: "100 m" alone hid an origin at 12 km (or in space)
        # as the reason a scenario's agents could not start
        at = (f"{airspeed_mps:.2f} m/s, {h_m:.0f} m above ground "
              f"({h_m + self.ac._origin.altitude_msl_m:.0f} m MSL)")
        if self.fixed_throttle is not None:
            return (f"airframe {name!r}: no steady climb at {at}, "
                    f"throttle {self.fixed_throttle:.2f} (after {it} iterations: alpha "
                    f"{math.degrees(alpha):.1f} deg, gamma {math.degrees(second):.1f} deg; "
                    f"residual {r[0]:+.3f}, {r[1]:+.3f}, {r[2]:+.3f})")
        throttle = second
        where = f"airframe {name!r}: cannot trim level flight at {at}"
        state = (f"(after {it} iterations: alpha {math.degrees(alpha):.1f} deg, throttle "
                 f"{throttle:.2f}, pitch trim {pitch_trim:+.2f}; residual udot {r[0]:+.3f} m/s^2, "
                 f"wdot {r[1]:+.3f} m/s^2, qdot {r[2]:+.3f} rad/s^2)")
        if not np.all(np.isfinite(r)):
            # at 1-4 Hz it is the step, not the start: the error names agents[].initial, so
            # say which step it was
            return (f"{where}: the model produced NaN integrated at {1.0 / self.ac._dt_s:g} Hz "
                    f"(too coarse a step, or air it cannot model) {state}")
        if throttle >= 1.0 - 1e-3 and r[0] < 0.0:
            return f"{where}: drag exceeds full-throttle thrust, above the maximum level speed {state}"
        if alpha >= self.ALPHA_MAX_RAD - 1e-3 or (r[1] > 0.0 and alpha > math.radians(8.0)):
            return f"{where}: the wing cannot carry the weight, below the stall speed {state}"
        if abs(pitch_trim) >= 1.0 - 1e-3:
            return f"{where}: elevator authority exhausted {state}"
        if throttle <= 1e-3 and r[0] > 0.0:
            return f"{where}: even idle thrust accelerates the aircraft {state}"
        return f"{where}: no convergence {state}"

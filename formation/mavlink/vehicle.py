"""One simulated aircraft as a MAVLink vehicle, and the guided-mode controller it obeys.

``SimVehicle`` is what a ground station or a companion computer sees of one aircraft on one
link: system id = agent id, component MAV_COMP_ID_AUTOPILOT1, an ArduPlane-like HEARTBEAT,
telemetry at per-message intervals (sim time), and answers to what ground stations ask on
connect. One ``SimVehicle`` per aircraft *per link*, as ArduPilot keeps per-channel stream
rates and sequence numbers; the guided targets (``GuidedTargets``) are shared by every link.

Autopilot type: MAV_AUTOPILOT_ARDUPILOTMEGA. The split mode speaks ArduPlane's GUIDED
dialect (MAV_CMD_GUIDED_CHANGE_SPEED/_HEADING/_ALTITUDE, custom_mode = PLANE_MODE_*), so a
ground station must read custom_mode as ArduPlane flight modes (MAVProxy then shows
"GUIDED"/"AUTO"/"LOITER"); with MAV_AUTOPILOT_GENERIC custom_mode has no agreed meaning and
``formation fly`` could not tell GUIDED from a failsafe loiter on a real Pixhawk either.

Guided targets are checked as ArduPlane checks them (same MAV_RESULT for the same input),
plus the airframe's FlightLimits, which ArduPlane enforces through its own parameters:

- CHANGE_SPEED: param1 must be 0 (airspeed), param2 inside [airspeed_min, airspeed_max]
  (ArduPlane: AIRSPEED_MIN/MAX) else DENIED; param3 = acceleration m/s^2, 0 = at once.
- CHANGE_HEADING: param1 0 (course over ground) or 1 (heading), param2 in [0, 360) deg
  else DENIED; param3 = lateral-acceleration limit m/s^2, floored at 0.05 as ArduPlane does.
  NaN in any field is DENIED here (ArduPlane's range checks let a NaN heading through).
  Course over ground is the estimate's ground-velocity direction (heading below 1 m/s).
- CHANGE_ALTITUDE: frame GLOBAL_RELATIVE_ALT (z above home, also COMMAND_LONG param7) or
  GLOBAL (z MSL); z = 0 or -1 DENIED (ArduPlane's guard against default-filled fields);
  outside [altitude_min_m, ALTITUDE_CEILING_M] DENIED (our addition: the airframe's floor).
- Only while the vehicle is in GUIDED (else FAILED, as ArduPlane), only when addressed to
  this system id explicitly: a broadcast (target 0) must never steer the whole fleet.

Turn-rate interpretation of CHANGE_HEADING (the outer loop produces a turn rate omega): the
vehicle turns toward the target heading at omega_cmd = sign(e) min(a_lat / V, |e| / tau_h),
e = wrapped heading error, a_lat = param3, V = airspeed, tau_h = HEADING_TIME_CONSTANT_S.
A sender that wants turn rate omega sends target = heading + omega * lead (lead > tau_h) and
a_lat = V |omega|: the vehicle then flies exactly omega until the next update, and if the
updates stop it rolls out on the target heading instead of circling for ever. ArduPlane's
GUIDED turns on the same two numbers (bank limited to atan(a_lat / g)).

Failsafe: targets older than ``failsafe_timeout_s`` (default 3 s, the timeout ArduPlane's
GUIDED applies to external attitude/throttle overrides; 30 missed updates at 10 Hz) ->
LOITER: a right-hand circle of LOITER_RADIUS_M (ArduPlane's WP_LOITER_RAD default) at cruise
airspeed and the last target altitude. LOITER rejects guided targets (FAILED) until
MAV_CMD_DO_SET_MODE / SET_MODE selects GUIDED again, as on the real aircraft. Note that a
real ArduPlane keeps a CHANGE_HEADING/SPEED/ALTITUDE target for as long as it stays in
GUIDED: there, companion loss has to be caught by its GCS failsafe (docs/mavlink.md).

Time: time_boot_ms = simulated time since the run's t = 0 (the simulator "boots" with the
scenario); SYSTEM_TIME carries the scenario's UTC start + simulated time; TIMESYNC requests
are answered with simulated time in ns.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from formation.frames import (body_rates_frd_from_euler_rates, ned_to_geodetic, wrap_2pi,
                              wrap_pi)
from formation.interfaces import (AgentState, Commands, ControllerInput, ControllerOutput,
                                  Estimate, FlightLimits, GeodeticOrigin)
from formation.radio import sat_cm_int16, sat_int32

COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
HEADING_TIME_CONSTANT_S = 1.0
HEADING_ACCEL_FLOOR_MPS2 = 0.05  # ArduPlane: MAX(param3, 0.05)
LOITER_RADIUS_M = 60.0
ALTITUDE_CEILING_M = 1000.0
DEFAULT_FAILSAFE_TIMEOUT_S = 3.0
STATUSTEXT_CHARS = 50

MODE_AUTO = mavlink.PLANE_MODE_AUTO
MODE_GUIDED = mavlink.PLANE_MODE_GUIDED
MODE_LOITER = mavlink.PLANE_MODE_LOITER
MODE_NAMES = {MODE_AUTO: "AUTO", MODE_GUIDED: "GUIDED", MODE_LOITER: "LOITER"}

# Default stream intervals [s]: HEARTBEAT/SYS_STATUS/SYSTEM_TIME 1 Hz, the flight data 10 Hz.
DEFAULT_INTERVALS_S = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 0.1,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 0.1,
}
# SET_MESSAGE_INTERVAL bounds: faster than 50 Hz buys a companion nothing over a radio and
# would let one request multiply the simulator's packing work; slower than 0.1 Hz is "off".
MIN_INTERVAL_S = 0.02
MAX_INTERVAL_S = 10.0

# what a flying ArduPlane reports present, enabled and healthy (distinct bits: sum = OR)
_SENSORS = sum(getattr(mavlink, "MAV_SYS_STATUS_SENSOR_" + name) for name in (
    "3D_GYRO", "3D_ACCEL", "3D_MAG", "ABSOLUTE_PRESSURE", "DIFFERENTIAL_PRESSURE", "GPS",
    "ANGULAR_RATE_CONTROL", "ATTITUDE_STABILIZATION", "YAW_POSITION", "Z_ALTITUDE_CONTROL",
    "XY_POSITION_CONTROL", "MOTOR_OUTPUTS"))

_SEVERITY = {"error": mavlink.MAV_SEVERITY_ERROR, "warning": mavlink.MAV_SEVERITY_WARNING,
             "notice": mavlink.MAV_SEVERITY_NOTICE, "info": mavlink.MAV_SEVERITY_INFO}

_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
_DENIED = mavlink.MAV_RESULT_DENIED
_FAILED = mavlink.MAV_RESULT_FAILED
_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED


def severity_of(level: str) -> int:
    return _SEVERITY.get(level, mavlink.MAV_SEVERITY_INFO)


class _Buffer:
    """File-like sink for pymavlink's ``*_send``: collects whole packets, one per write."""

    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.packets.append(bytes(data))

    def take(self) -> list[bytes]:
        out, self.packets = self.packets, []
        return out


def _finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _f32(x: float) -> float:
    """``x`` as a float32, the type of the command's parameters and of ArduPlane's limits
    (its parameters are floats): a target clipped to a limit that float32 cannot hold
    exactly, 13.7 m/s say, arrives as 13.6999998 and must still be inside it."""
    return _F32.unpack(_F32.pack(x))[0]


_F32 = struct.Struct("<f")


@dataclass
class GuidedTargets:
    """The latest accepted guided targets of one aircraft (written by the links, read by its
    GuidedController; both run on the simulator's one thread)."""

    limits: FlightLimits
    origin_msl_m: float
    failsafe_timeout_s: float = DEFAULT_FAILSAFE_TIMEOUT_S
    mode: int = MODE_GUIDED
    airspeed_mps: float | None = None
    airspeed_accel_mps2: float = 0.0  # 0: at once
    heading_rad: float | None = None
    heading_is_course: bool = False  # HEADING_TYPE_COURSE_OVER_GROUND
    heading_accel_mps2: float = HEADING_ACCEL_FLOOR_MPS2
    altitude_m: float | None = None
    last_target_s: float | None = None  # sim time of the last accepted target
    now_s: float = 0.0                  # sim time as the links last saw it
    accepted: int = 0
    rejected: int = 0
    ever_targeted: bool = False
    mode_changes: list[tuple[float, int, str]] = field(default_factory=list)

    def set_mode(self, mode: int, time_s: float, why: str) -> None:
        if mode != self.mode:
            self.mode = mode
            self.mode_changes.append((time_s, mode, why))
            if mode == MODE_GUIDED:
                self.last_target_s = time_s  # a fresh GUIDED starts its own timeout

    # ------------------------------------------------------------------ commands
    def command(self, command: int, p: tuple, frame: int | None, time_s: float) -> int:
        """Apply one guided command; returns the MAV_RESULT ArduPlane would give."""
        if command not in (mavlink.MAV_CMD_GUIDED_CHANGE_SPEED,
                           mavlink.MAV_CMD_GUIDED_CHANGE_HEADING,
                           mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE):
            return _UNSUPPORTED
        if self.mode != MODE_GUIDED:
            self.rejected += 1
            return _FAILED
        result = self._command(command, p, frame)
        if result == _ACCEPTED:
            self.accepted += 1
            self.last_target_s = time_s
            self.ever_targeted = True
        else:
            self.rejected += 1
        return result

    def _command(self, command: int, p: tuple, frame: int | None) -> int:
        lim = self.limits
        # param1 is read as ArduPlane reads it, int(packet.param1): truncated, not rounded
        # (0.7 is SPEED_TYPE_AIRSPEED there, 1.5 HEADING_TYPE_HEADING)
        p1, p2, p3 = p[0], p[1], p[2]
        if command == mavlink.MAV_CMD_GUIDED_CHANGE_SPEED:
            if not _finite(p1, p2, p3) or int(p1) != mavlink.SPEED_TYPE_AIRSPEED:
                return _DENIED
            if not _f32(lim.airspeed_min_mps) <= p2 <= _f32(lim.airspeed_max_mps):
                return _DENIED
            self.airspeed_mps = float(p2)
            self.airspeed_accel_mps2 = abs(float(p3))
            return _ACCEPTED
        if command == mavlink.MAV_CMD_GUIDED_CHANGE_HEADING:
            if not _finite(p1, p2, p3) or int(p1) not in (
                    mavlink.HEADING_TYPE_COURSE_OVER_GROUND, mavlink.HEADING_TYPE_HEADING):
                return _DENIED
            if not 0.0 <= p2 < 360.0:
                return _DENIED
            self.heading_rad = wrap_pi(math.radians(p2))
            self.heading_is_course = int(p1) == mavlink.HEADING_TYPE_COURSE_OVER_GROUND
            self.heading_accel_mps2 = max(float(p3), HEADING_ACCEL_FLOOR_MPS2)
            return _ACCEPTED
        # MAV_CMD_GUIDED_CHANGE_ALTITUDE; z is p[6]
        z = p[6]
        if not _finite(z) or z == 0.0 or z == -1.0:
            return _DENIED
        # ArduPlane takes exactly these two frames; COMMAND_LONG (frame None) = above home
        if frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, None):
            alt = float(z)
        elif frame == mavlink.MAV_FRAME_GLOBAL:
            alt = float(z) - self.origin_msl_m
        else:
            return _DENIED
        if not _f32(lim.altitude_min_m) <= alt <= ALTITUDE_CEILING_M:
            return _DENIED
        self.altitude_m = alt
        return _ACCEPTED


class GuidedController:
    """The simulator-side controller of split mode (satisfies formation.interfaces.Controller):
    flies the latest guided targets, clipped to the airframe's FlightLimits, holds them while
    the link is quiet and loiters after the failsafe timeout."""

    def __init__(self, targets: GuidedTargets) -> None:
        self.t = targets
        self._airspeed_cmd_mps = 0.0
        self._hold_heading_rad = 0.0
        self._hold_altitude_m = 0.0
        self._last_time_s = 0.0

    def reset(self, initial: ControllerInput) -> None:
        own = initial.own
        lim = self.t.limits
        # Until a companion speaks: hold what the aircraft is doing (speed, heading, height).
        self._airspeed_cmd_mps = _clip(own.airspeed_mps, lim.airspeed_min_mps, lim.airspeed_max_mps)
        self._hold_heading_rad = own.heading_rad
        self._hold_altitude_m = max(own.altitude_m, lim.altitude_min_m)
        self._last_time_s = initial.time_s
        if self.t.last_target_s is None:
            self.t.last_target_s = initial.time_s

    def step(self, inp: ControllerInput) -> ControllerOutput:
        tg = self.t
        lim = tg.limits
        own = inp.own
        now = inp.time_s
        dt = max(0.0, now - self._last_time_s) or inp.dt_s
        self._last_time_s = now
        age_s = now - (tg.last_target_s if tg.last_target_s is not None else now)
        if tg.mode == MODE_GUIDED and age_s > tg.failsafe_timeout_s:
            tg.set_mode(MODE_LOITER, now, f"no guided target for {age_s:.1f} s")
        altitude = tg.altitude_m if tg.altitude_m is not None else self._hold_altitude_m
        if tg.mode == MODE_LOITER:
            want_airspeed = lim.cruise_airspeed_mps
            turn = min(0.5 * lim.turn_rate_max_rps, lim.cruise_airspeed_mps / LOITER_RADIUS_M)
            heading_error = 0.0
        else:
            want_airspeed = (tg.airspeed_mps if tg.airspeed_mps is not None
                             else self._airspeed_cmd_mps)
            heading = tg.heading_rad if tg.heading_rad is not None else self._hold_heading_rad
            heading_error = wrap_pi(heading - _flown_direction_rad(own, tg.heading_is_course))
            v = max(own.airspeed_mps, lim.airspeed_min_mps)
            rate_limit = min(lim.turn_rate_max_rps, tg.heading_accel_mps2 / v)
            turn = _clip(heading_error / HEADING_TIME_CONSTANT_S, -rate_limit, rate_limit)
        # ArduPlane slews the airspeed target at param3 m/s^2 (0: a step)
        accel = tg.airspeed_accel_mps2 if tg.mode == MODE_GUIDED else 0.0
        if accel > 0.0:
            step = accel * dt
            self._airspeed_cmd_mps += _clip(want_airspeed - self._airspeed_cmd_mps, -step, step)
        else:
            self._airspeed_cmd_mps = want_airspeed
        # Defence in depth: whatever got into the targets, the aircraft is commanded inside
        # the limits (the inner loop then also caps the climb rate).
        airspeed = _clip(self._airspeed_cmd_mps, lim.airspeed_min_mps, lim.airspeed_max_mps)
        self._airspeed_cmd_mps = airspeed
        turn = _clip(turn, -lim.turn_rate_max_rps, lim.turn_rate_max_rps)
        altitude = _clip(altitude, lim.altitude_min_m, ALTITUDE_CEILING_M)
        return ControllerOutput(Commands(airspeed, turn, altitude), {
            "guided": 1.0 if tg.mode == MODE_GUIDED else 0.0,
            "guided_target_age_s": age_s,
            "guided_heading_error_rad": heading_error,
        })


class SimVehicle:
    """One aircraft on one link: telemetry out, requests in."""

    def __init__(self, agent_id: int, *, origin: GeodeticOrigin, limits: FlightLimits,
                 start_time_unix_us: int, guided: GuidedTargets | None,
                 outer_dt_s: float) -> None:
        self.agent_id = agent_id
        self.origin = origin
        self.limits = limits
        self.start_time_unix_us = start_time_unix_us
        self.guided = guided
        self._out = _Buffer()
        self.mav = mavlink.MAVLink(self._out, srcSystem=agent_id, srcComponent=COMPONENT_ID)
        self.intervals_s = dict(DEFAULT_INTERVALS_S)
        self._next_due_s = {mid: 0.0 for mid in self.intervals_s}
        self._outer_dt_s = outer_dt_s
        self.lost = False
        self.gps_ok = True
        self.comm_errors = 0
        self._state: AgentState | None = None
        self._estimate: Estimate | None = None
        # roll and pitch rates [rad/s], backward differences over the last outer-loop tick:
        # AgentState carries the heading's rate only, and ATTITUDE sends body rates
        self._roll_rate_rps = 0.0
        self._pitch_rate_rps = 0.0
        self._time_s = 0.0
        self._statustext_id = 0
        self._param_list_until_s = -1.0
        self.params = {  # real ArduPlane names, read-only here
            "SYSID_THISMAV": float(agent_id),
            "AIRSPEED_MIN": limits.airspeed_min_mps,
            "AIRSPEED_MAX": limits.airspeed_max_mps,
            "AIRSPEED_CRUISE": limits.cruise_airspeed_mps,
            "ARMING_CHECK": 1.0,  # "all checks": ground stations warn when it is missing
        }

    # ------------------------------------------------------------------ state
    @property
    def mode(self) -> int:
        return self.guided.mode if self.guided is not None else MODE_AUTO

    def take(self) -> list[bytes]:
        return self._out.take()

    def _boot_ms(self) -> int:
        return int(round(self._time_s * 1000.0)) & 0xFFFFFFFF

    # ------------------------------------------------------------------ telemetry
    def tick(self, time_s: float, state: AgentState | None, estimate: Estimate | None,
             force: bool = False) -> None:
        """Queue the messages due at ``time_s``; ``state`` None once the aircraft is lost."""
        self._time_s = time_s
        if state is not None:
            prev = self._state
            if prev is not None and state.time_s > prev.time_s:
                dt = state.time_s - prev.time_s
                self._roll_rate_rps = wrap_pi(state.roll_rad - prev.roll_rad) / dt
                self._pitch_rate_rps = (state.pitch_rad - prev.pitch_rad) / dt
            self._state, self._estimate = state, estimate
        eps = 0.5 * self._outer_dt_s
        for mid, interval in self.intervals_s.items():
            if interval <= 0.0:
                continue
            due = self._next_due_s[mid]
            if time_s + eps >= due:
                # catch up without a burst if we fell behind (e.g. after the start gate)
                self._next_due_s[mid] = max(due + interval, time_s + interval - eps)
                self.send_message(mid)
            elif force:
                # a resend while time stands still (the start gate): the schedule stays, or
                # every resend would push the next message one interval later
                self.send_message(mid)

    def send_message(self, mid: int) -> bool:
        """Queue one message by id; False if it has no content yet or is not ours to send."""
        mav = self.mav
        st, est = self._state, self._estimate
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            # ArduPlane's base_mode() in AUTO/GUIDED/LOITER; MANUAL_INPUT_ENABLED is its
            # default STICK_MIXING (FBW) "pilot may override" bit, set in every mode but MANUAL
            base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED |
                    mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED |
                    mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
            if not self.lost:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            status = mavlink.MAV_STATE_FLIGHT_TERMINATION if self.lost else mavlink.MAV_STATE_ACTIVE
            mav.heartbeat_send(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                               base, self.mode, status)
            return True
        if mid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            health = _SENSORS if self.gps_ok else _SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
            # no fence is present; its health bit set means "not breached" (ArduPilot does the
            # same, and MAVProxy announces a breach when the bit goes clear)
            health |= mavlink.MAV_SYS_STATUS_GEOFENCE
            # no battery model: voltage/current/remaining "unknown" per the message spec
            mav.sys_status_send(_SENSORS, _SENSORS, 0 if self.lost else health, 0, 65535, -1, -1,
                                0, min(self.comm_errors, 65535), 0, 0, 0, 0)
            return True
        if mid == mavlink.MAVLINK_MSG_ID_SYSTEM_TIME:
            mav.system_time_send(self.start_time_unix_us + int(round(self._time_s * 1e6)),
                                 self._boot_ms())
            return True
        if st is None or self.lost:
            return False
        boot_ms = self._boot_ms()
        vn, ve, vd = st.velocity_ned_mps
        # the autopilot's velocity estimate (noisy when the scenario says so), as an EKF reports
        evn, eve, evd = getattr(est, "velocity_ned_mps", None) or st.velocity_ned_mps
        heading_deg = math.degrees(wrap_2pi(st.heading_rad))
        lat, lon, alt_msl = ned_to_geodetic(self.origin, est.position_ned_m)
        if mid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            # the autopilot's estimate (GPS + fusion), as a Pixhawk's EKF would report it
            mav.global_position_int_send(boot_ms, sat_int32(lat * 1e7), sat_int32(lon * 1e7),
                                         sat_int32(alt_msl * 1000.0),
                                         sat_int32(est.altitude_m * 1000.0),
                                         sat_cm_int16(evn), sat_cm_int16(eve), sat_cm_int16(evd),
                                         int(round(heading_deg * 100.0)) % 36000)
        elif mid == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            # body rates, as ArduPlane sends its gyros': in a bank the yaw rate is not the
            # heading's (a companion that took yawspeed for the turn rate read it low)
            p, q, r = body_rates_frd_from_euler_rates(st.roll_rad, st.pitch_rad,
                                                      self._roll_rate_rps, self._pitch_rate_rps,
                                                      st.turn_rate_rps)
            mav.attitude_send(boot_ms, st.roll_rad, st.pitch_rad, wrap_pi(st.heading_rad),
                              p, q, r)
        elif mid == mavlink.MAVLINK_MSG_ID_VFR_HUD:
            mav.vfr_hud_send(st.airspeed_mps, math.hypot(vn, ve), int(heading_deg) % 360,
                             int(round(_clip(st.throttle, 0.0, 1.0) * 100.0)), alt_msl, -vd)
        elif mid == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            fix = mavlink.GPS_FIX_TYPE_3D_FIX if self.gps_ok else mavlink.GPS_FIX_TYPE_NO_FIX
            cog = int(round(math.degrees(wrap_2pi(math.atan2(ve, vn))) * 100.0)) % 36000
            mav.gps_raw_int_send(int(round(self._time_s * 1e6)), fix, sat_int32(lat * 1e7),
                                 sat_int32(lon * 1e7), sat_int32(alt_msl * 1000.0), 100, 150,
                                 max(0, min(65534, int(round(math.hypot(vn, ve) * 100.0)))), cog,
                                 12 if self.gps_ok else 0)
        else:
            return False
        return True

    def statustext(self, level: str, text: str) -> None:
        """STATUSTEXT; text longer than 50 characters goes in MAVLink 2 chunks sharing an id."""
        raw = text.encode("ascii", "replace")
        n = STATUSTEXT_CHARS
        chunks = [raw[i:i + n] for i in range(0, len(raw), n)] or [b""]
        msg_id = 0
        if len(chunks) > 1 and len(chunks[-1]) == n:
            # "any null character in the text field is taken to mean this was the last
            # chunk" (MAVLink): a text of a multiple of 50 ends with an empty one
            chunks.append(b"")
        if len(chunks) > 1:
            self._statustext_id = self._statustext_id % 65535 + 1
            msg_id = self._statustext_id
        for seq, chunk in enumerate(chunks):
            self.mav.statustext_send(severity_of(level), chunk, msg_id, seq)

    # ------------------------------------------------------------------ requests
    def handle(self, msg, time_s: float) -> None:
        """React to one decoded message already known to be for us (or broadcast)."""
        if getattr(msg, "target_component", 0) not in (0, COMPONENT_ID):
            # for another component of this system (a camera, a gimbal): ArduPilot's routing
            # forwards it and its autopilot neither acts on it nor answers
            return
        kind = msg.get_type()
        mav = self.mav
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        addressed = getattr(msg, "target_system", 0) == self.agent_id
        if kind == "PARAM_REQUEST_LIST":
            # one list per second of sim time at most: a repeated request while one is being
            # sent is ignored by ArduPilot too, and a flood must not multiply into replies
            if time_s < self._param_list_until_s:
                return
            self._param_list_until_s = time_s + 1.0
            for i, name in enumerate(self.params):
                self._param_value(name, i)
        elif kind == "PARAM_REQUEST_READ":
            names = list(self.params)
            pid = _param_id(msg.param_id)
            if pid in self.params:
                self._param_value(pid, names.index(pid))
            elif pid == "" and 0 <= msg.param_index < len(names):
                self._param_value(names[msg.param_index], msg.param_index)
        elif kind == "PARAM_SET":
            pid = _param_id(msg.param_id)
            if pid in self.params:  # read-only: echo the value in force, as ArduPilot does
                self._param_value(pid, list(self.params).index(pid))
        elif kind in ("MISSION_REQUEST_LIST",):
            mav.mission_count_send(src_sys, src_comp, 0, msg.mission_type)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                mav.timesync_send(int(round(time_s * 1e9)), msg.ts1)
        elif kind == "SET_MODE":
            if addressed:
                # ArduPilot answers SET_MODE, a message, with a COMMAND_ACK whose command is
                # the message's id (11)
                result = self._set_mode(msg.base_mode, int(msg.custom_mode), time_s)
                mav.command_ack_send(mavlink.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, src_sys,
                                     src_comp)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(msg, kind, time_s, addressed)
        elif kind == "FILE_TRANSFER_PROTOCOL":
            if addressed:
                self._ftp_nak(msg)
        # REQUEST_DATA_STREAM: accepted without effect (it has no ack): our rates are the
        # intervals above; SET_MESSAGE_INTERVAL changes them. Everything else: ignored.

    def _param_value(self, name: str, index: int) -> None:
        self.mav.param_value_send(name.encode(), float(self.params[name]),
                                  mavlink.MAV_PARAM_TYPE_REAL32, len(self.params), index)

    def _set_mode(self, base_mode: int, custom_mode: int, time_s: float) -> int:
        # ArduPilot (_set_mode_common) takes custom_mode only when base_mode has
        # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: without it the request is DENIED
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return _DENIED
        if self.guided is None or custom_mode not in (MODE_GUIDED, MODE_LOITER):
            return _DENIED
        self.guided.set_mode(custom_mode, time_s, "mode change requested")
        return _ACCEPTED

    def _command(self, msg, kind: str, time_s: float, addressed: bool) -> None:
        cmd = msg.command
        if kind == "COMMAND_LONG":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            frame = None
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            frame = msg.frame
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(msg, _ACCEPTED)
            self._autopilot_version()
            return
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0]) if _finite(p[0]) else -1
            if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._ack(msg, _ACCEPTED)
                self._autopilot_version()
            elif mid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
                self._ack(msg, _ACCEPTED)
                self._home_position()
            elif mid in self.intervals_s and self.send_message(mid):
                self._ack(msg, _ACCEPTED)
            else:
                self._ack(msg, _DENIED)
            return
        if cmd == mavlink.MAV_CMD_GET_HOME_POSITION:
            self._ack(msg, _ACCEPTED)
            self._home_position()
            return
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(msg, self._set_interval(p[0], p[1]))
            return
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            ok = addressed and _finite(p[0], p[1])
            self._ack(msg, self._set_mode(int(p[0]), int(p[1]), time_s) if ok else _DENIED)
            return
        if cmd in (mavlink.MAV_CMD_GUIDED_CHANGE_SPEED, mavlink.MAV_CMD_GUIDED_CHANGE_HEADING,
                   mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE):
            if self.guided is None:
                result = _FAILED  # the in-process controller flies it: like AUTO on ArduPlane
            elif not addressed:
                result = _DENIED
            else:
                result = self.guided.command(cmd, p, frame, time_s)
            self._ack(msg, result)
            return
        self._ack(msg, _UNSUPPORTED)

    def _set_interval(self, msg_id: float, interval_us: float) -> int:
        if not _finite(msg_id, interval_us):
            return _DENIED
        mid = int(msg_id)
        if mid not in self.intervals_s:
            return _DENIED
        if interval_us == 0:  # 0: back to the default
            self.intervals_s[mid] = DEFAULT_INTERVALS_S[mid]
        elif interval_us < 0:  # -1: stop (HEARTBEAT never stops: it is how a GCS sees us)
            if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                return _DENIED
            self.intervals_s[mid] = 0.0
        else:
            self.intervals_s[mid] = _clip(interval_us * 1e-6, MIN_INTERVAL_S, MAX_INTERVAL_S)
        # On the interval's grid from boot, not from the request's arrival: the messages of one
        # interval then go out in the same tick, as ArduPilot's deferred-message buckets send
        # them, and fly builds each step from one time's GLOBAL_POSITION_INT, ATTITUDE and
        # VFR_HUD (which has no time of its own: one requested later carried older airspeeds).
        # The first is the grid's next after the last tick, whose messages are already out.
        interval = self.intervals_s[mid]
        self._next_due_s[mid] = ((math.floor(self._time_s / interval + 1e-6) + 1) * interval
                                 if interval > 0.0 else self._time_s)
        return _ACCEPTED

    def _ack(self, msg, result: int) -> None:
        self.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(),
                                  msg.get_srcComponent())

    def _home_position(self) -> None:
        o = self.origin  # home = the scenario origin on the ground (relative_alt is above it)
        self.mav.home_position_send(int(round(o.latitude_deg * 1e7)),
                                    int(round(o.longitude_deg * 1e7)),
                                    int(round(o.altitude_msl_m * 1000.0)), 0.0, 0.0, 0.0,
                                    [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                    int(round(self._time_s * 1e6)))

    def _ftp_nak(self, msg) -> None:
        """MAVLink FTP: no files here. A NAK at once lets MAVProxy fall back to
        PARAM_REQUEST_LIST instead of retrying its @PARAM/param.pck download for seconds."""
        req = bytes(msg.payload)
        seq = (req[0] | req[1] << 8) + 1 if len(req) >= 12 else 0
        opcode = req[3] if len(req) >= 12 else 0
        error = _FTP_ERR_FILE_NOT_FOUND if opcode == _FTP_OPEN_FILE_RO else _FTP_ERR_UNKNOWN_COMMAND
        payload = bytearray(251)
        payload[0], payload[1] = seq & 0xFF, (seq >> 8) & 0xFF
        payload[2] = req[2] if len(req) >= 12 else 0
        payload[3], payload[4], payload[5] = _FTP_NAK, 1, opcode
        payload[12] = error
        self.mav.file_transfer_protocol_send(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                             list(payload))

    def _autopilot_version(self) -> None:
        caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 |
                mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT |
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
        self.mav.autopilot_version_send(caps, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                        self.agent_id)


_FTP_NAK = 129
_FTP_OPEN_FILE_RO = 4
_FTP_ERR_UNKNOWN_COMMAND = 7
_FTP_ERR_FILE_NOT_FOUND = 10


def _flown_direction_rad(own: Estimate, course: bool) -> float:
    """Heading, or the course over ground when asked for and the aircraft is moving."""
    if course:
        vn, ve, _ = getattr(own, "velocity_ned_mps", (0.0, 0.0, 0.0))
        if vn * vn + ve * ve > 1.0:
            return math.atan2(ve, vn)
    return own.heading_rad


def _param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0].strip()

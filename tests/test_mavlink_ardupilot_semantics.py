"""The simulated vehicle answers MAVLink bytes as ArduPlane does (GCS_Mavlink.cpp,
GCS_Common.cpp): one SimVehicle in split mode, real encoded requests, its decoded answers.
No sockets, no JSBSim: these are the field-level semantics a companion relies on."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav

from formation.airframe import load_airframe
from formation.interfaces import GeodeticOrigin
from formation.mavlink.vehicle import GuidedTargets, SimVehicle

COMPANION = (250, 191)


def _vehicle() -> SimVehicle:
    limits = load_airframe("ranger_ex").gains.limits  # airspeed 13.5..22 m/s
    guided = GuidedTargets(limits, origin_msl_m=400.0)
    return SimVehicle(1, origin=GeodeticOrigin(47.0, 8.0, 400.0), limits=limits,
                      start_time_unix_us=0, guided=guided, outer_dt_s=0.01)


def _exchange(vehicle: SimVehicle, message) -> list:
    """``message`` (a pymavlink message object) as bytes to the vehicle; its answers decoded."""
    sender = mav.MAVLink(None, srcSystem=COMPANION[0], srcComponent=COMPANION[1])
    (parsed,) = mav.MAVLink(None).parse_buffer(message.pack(sender))
    vehicle.handle(parsed, 1.0)
    parser = mav.MAVLink(None)
    return [m for data in vehicle.take() for m in parser.parse_buffer(data) or []]


def _command_int(vehicle: SimVehicle, command: int, p1: float, p2: float, p3: float,
                 frame: int = mav.MAV_FRAME_GLOBAL, z: float = 0.0) -> int:
    msg = mav.MAVLink_command_int_message(1, 1, frame, command, 0, 0, p1, p2, p3, 0.0, 0, 0, z)
    (ack,) = [m for m in _exchange(vehicle, msg) if m.get_type() == "COMMAND_ACK"]
    assert ack.command == command
    return ack.result


def test_guided_param1_is_truncated_as_arduplane_reads_it():
    # ArduPlane: int(packet.param1), a float truncated. round() took 0.7 for groundspeed (1)
    # and DENIED an airspeed ArduPlane accepts, and 1.5 for HEADING_TYPE_DEFAULT (2).
    v = _vehicle()
    speed, heading = mav.MAV_CMD_GUIDED_CHANGE_SPEED, mav.MAV_CMD_GUIDED_CHANGE_HEADING
    assert _command_int(v, speed, 0.7, 16.0, 0.0) == mav.MAV_RESULT_ACCEPTED
    assert v.guided.airspeed_mps == 16.0
    assert _command_int(v, speed, 1.0, 16.0, 0.0) == mav.MAV_RESULT_DENIED  # groundspeed
    assert _command_int(v, heading, 1.5, 90.0, 1.0) == mav.MAV_RESULT_ACCEPTED
    assert not v.guided.heading_is_course
    assert _command_int(v, heading, 0.6, 90.0, 1.0) == mav.MAV_RESULT_ACCEPTED
    assert v.guided.heading_is_course  # int(0.6) = 0: HEADING_TYPE_COURSE_OVER_GROUND
    assert _command_int(v, heading, 2.0, 90.0, 1.0) == mav.MAV_RESULT_DENIED


def test_a_mode_change_needs_the_custom_mode_flag_and_set_mode_is_acknowledged():
    # ArduPilot's _set_mode_common takes custom_mode only with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    # in the base mode (DO_SET_MODE param1, SET_MODE base_mode), else DENIED; and it answers
    # SET_MODE, a message, with a COMMAND_ACK for command 11 (its message id). A companion
    # that left the flag out was put in LOITER here and refused on the aircraft.
    v = _vehicle()
    flag = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

    def do_set_mode(base: float, mode: int) -> int:
        msg = mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, base, mode,
                                               0, 0, 0, 0, 0)
        (ack,) = [m for m in _exchange(v, msg) if m.get_type() == "COMMAND_ACK"]
        return ack.result

    def set_mode(base: int, mode: int) -> list:
        return [(m.command, m.result) for m in _exchange(v, mav.MAVLink_set_mode_message(
            1, base, mode)) if m.get_type() == "COMMAND_ACK"]

    assert do_set_mode(0, mav.PLANE_MODE_LOITER) == mav.MAV_RESULT_DENIED
    assert v.guided.mode == mav.PLANE_MODE_GUIDED
    assert do_set_mode(flag, mav.PLANE_MODE_LOITER) == mav.MAV_RESULT_ACCEPTED
    assert v.guided.mode == mav.PLANE_MODE_LOITER
    assert set_mode(0, mav.PLANE_MODE_GUIDED) == [(mav.MAVLINK_MSG_ID_SET_MODE,
                                                   mav.MAV_RESULT_DENIED)]
    assert v.guided.mode == mav.PLANE_MODE_LOITER
    assert set_mode(flag | mav.MAV_MODE_FLAG_SAFETY_ARMED, mav.PLANE_MODE_GUIDED) == [
        (mav.MAVLINK_MSG_ID_SET_MODE, mav.MAV_RESULT_ACCEPTED)]
    assert v.guided.mode == mav.PLANE_MODE_GUIDED


def test_the_heartbeat_base_mode_is_arduplanes_in_guided():
    # ArduPlane's base_mode() in GUIDED, armed, default STICK_MIXING (FBW): CUSTOM_MODE |
    # GUIDED | STABILIZE | MANUAL_INPUT | SAFETY_ARMED = 217. MANUAL_INPUT was missing (153).
    v = _vehicle()
    v.send_message(mav.MAVLINK_MSG_ID_HEARTBEAT)
    parser = mav.MAVLink(None)
    (hb,) = [m for data in v.take() for m in parser.parse_buffer(data) or []]
    assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_FIXED_WING, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert (hb.base_mode, hb.custom_mode) == (217, mav.PLANE_MODE_GUIDED)


def test_a_long_statustext_of_a_multiple_of_50_characters_ends_with_a_null_chunk():
    # MAVLink: "Any null character in the text field is taken to mean this was the last
    # chunk". A 100-character text went as two full chunks, so a receiver (QGroundControl,
    # fly) could not know it had ended until the aircraft's next text, or a timeout.
    from formation.mavlink.fly import _Vehicle

    v = _vehicle()
    text = "formation change: " + "x" * 82
    assert len(text) == 100
    v.statustext("warning", text)
    parser = mav.MAVLink(None)
    chunks = [m for data in v.take() for m in parser.parse_buffer(data) or []]
    assert [(m.chunk_seq, len(m.text)) for m in chunks] == [(0, 50), (1, 50), (2, 0)]
    assert len({m.id for m in chunks}) == 1 and chunks[0].id != 0
    companion = _Vehicle(1, 0)
    done = [companion.statustexts(m) for m in chunks]
    assert done == [[], [], [(text, mav.MAV_SEVERITY_WARNING)]]


def test_a_command_for_another_component_is_not_the_autopilots():
    # ArduPilot's routing processes a message locally only when its target_component is 0
    # or the autopilot's (1); one for MAV_COMP_ID_CAMERA of the same system is forwarded, not
    # acted on nor answered. The simulated autopilot took it as its own.
    v = _vehicle()
    for comp, expect in ((mav.MAV_COMP_ID_CAMERA, []), (0, [mav.MAV_RESULT_ACCEPTED])):
        msg = mav.MAVLink_command_int_message(1, comp, mav.MAV_FRAME_GLOBAL,
                                              mav.MAV_CMD_GUIDED_CHANGE_SPEED, 0, 0,
                                              mav.SPEED_TYPE_AIRSPEED, 20.0, 0, 0, 0, 0, 0)
        acks = [m.result for m in _exchange(v, msg) if m.get_type() == "COMMAND_ACK"]
        assert acks == expect, comp
        assert v.guided.airspeed_mps == (20.0 if expect else None)

"""Frames, angles and units.

Local positions are NED metres about a geodetic origin. Conversion to and from geodetic
coordinates uses the WGS-84 ellipsoid's local radii of curvature at the origin: over the few
kilometres a formation flight covers the error is centimetres, far below GPS noise.
"""

from __future__ import annotations

import math

from formation.interfaces import GeodeticOrigin, Vec3

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3
FT_PER_M = 1.0 / 0.3048
M_PER_FT = 0.3048
KT_PER_MPS = 1.0 / 0.514444
MPS_PER_KT = 0.514444
TWO_PI = 2.0 * math.pi
G_MPS2 = 9.80665  # standard gravity, as JSBSim's


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(angle_rad + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


def wrap_2pi(angle_rad: float) -> float:
    """Wrap an angle to [0, 2 pi)."""
    a = math.fmod(angle_rad, TWO_PI)
    return a + TWO_PI if a < 0.0 else a


def _radii_m(latitude_rad: float) -> tuple[float, float]:
    s = math.sin(latitude_rad)
    d = 1.0 - WGS84_E2 * s * s
    meridian = WGS84_A_M * (1.0 - WGS84_E2) / d ** 1.5
    normal = WGS84_A_M / math.sqrt(d)
    return meridian, normal


class LocalFrame:
    """The NED frame about one origin, with its radii of curvature computed once.

    The conversions run several times per tick per aircraft (state read, radio encode and
    decode), so the hot path keeps one of these; :func:`ned_to_geodetic` and
    :func:`geodetic_to_ned` build one per call and so give the same bits."""

    __slots__ = ("origin", "lat0_deg", "lon0_deg", "alt0_m", "rm", "rn", "cos_lat0")

    def __init__(self, origin: GeodeticOrigin) -> None:
        self.origin = origin
        self.lat0_deg = origin.latitude_deg
        self.lon0_deg = origin.longitude_deg
        self.alt0_m = origin.altitude_msl_m
        lat0 = math.radians(origin.latitude_deg)
        self.rm, self.rn = _radii_m(lat0)
        self.cos_lat0 = math.cos(lat0)

    def to_geodetic(self, ned_m: Vec3) -> tuple[float, float, float]:
        """NED metres -> (latitude_deg, longitude_deg, altitude_msl_m), the longitude in
        [-180, 180]."""
        lon = self.lon0_deg + _degrees(ned_m[1] / (self.rn * self.cos_lat0))
        # Across the antimeridian: 180.001 is no longitude (JSBSim and MAVLink readers take
        # it as -179.999); the wrap changes no bit of a longitude already in range.
        if lon > 180.0:
            lon -= 360.0
        elif lon < -180.0:
            lon += 360.0
        return (self.lat0_deg + _degrees(ned_m[0] / self.rm), lon, self.alt0_m - ned_m[2])

    def to_ned(self, latitude_deg: float, longitude_deg: float, altitude_msl_m: float) -> Vec3:
        """Inverse of :meth:`to_geodetic`."""
        dlon = longitude_deg - self.lon0_deg
        # the shorter way round: an aircraft 25 m east of an origin on the antimeridian, at
        # longitude -179.9998, was 40,000 km west of it
        if dlon > 180.0:
            dlon -= 360.0
        elif dlon < -180.0:
            dlon += 360.0
        return (_radians(latitude_deg - self.lat0_deg) * self.rm,
                _radians(dlon) * self.rn * self.cos_lat0,
                self.alt0_m - altitude_msl_m)


_degrees = math.degrees
_radians = math.radians


def ned_to_geodetic(origin: GeodeticOrigin, ned_m: Vec3) -> tuple[float, float, float]:
    """NED metres about ``origin`` -> (latitude_deg, longitude_deg, altitude_msl_m)."""
    return LocalFrame(origin).to_geodetic(ned_m)


def geodetic_to_ned(origin: GeodeticOrigin, latitude_deg: float, longitude_deg: float,
                    altitude_msl_m: float) -> Vec3:
    """Inverse of :func:`ned_to_geodetic`."""
    return LocalFrame(origin).to_ned(latitude_deg, longitude_deg, altitude_msl_m)


def ned_to_enu(v: Vec3) -> Vec3:
    """Foxglove's world frame is ENU."""
    return v[1], v[0], -v[2]


def euler_ned_frd_to_quat_enu_flu(roll_rad: float, pitch_rad: float,
                                  yaw_rad: float) -> tuple[float, float, float, float]:
    """Attitude (NED world, FRD body, aerospace yaw-pitch-roll) as an ENU/FLU quaternion.

    Returns (x, y, z, w). In ENU/FLU the same attitude has roll' = roll, pitch' = -pitch and
    yaw' = pi/2 - yaw, because both world and body frames are mirrored about one axis.
    """
    r, p, y = roll_rad, -pitch_rad, math.pi / 2.0 - yaw_rad
    cr, sr = math.cos(r / 2), math.sin(r / 2)
    cp, sp = math.cos(p / 2), math.sin(p / 2)
    cy, sy = math.cos(y / 2), math.sin(y / 2)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    yq = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    return x, yq, z, w


def rotate_ned_by_heading(offset_fwd_right_down_m: Vec3, heading_rad: float) -> Vec3:
    """Rotate an offset given in a heading-aligned frame (forward, right, down) into NED."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    f, r, d = offset_fwd_right_down_m
    return f * c - r * s, f * s + r * c, d


def body_rates_frd_from_euler_rates(roll_rad: float, pitch_rad: float, roll_rate_rps: float,
                                    pitch_rate_rps: float,
                                    heading_rate_rps: float) -> tuple[float, float, float]:
    """Body angular rates (p, q, r) about FRD axes [rad/s] from the Euler angles' rates
    (aerospace yaw-pitch-roll): what an autopilot's gyros, and MAVLink's ATTITUDE
    rollspeed/pitchspeed/yawspeed, report. In a banked turn r is the heading rate times
    cos(roll) cos(pitch), not the heading rate."""
    sr, cr = math.sin(roll_rad), math.cos(roll_rad)
    sp, cp = math.sin(pitch_rad), math.cos(pitch_rad)
    return (roll_rate_rps - heading_rate_rps * sp,
            pitch_rate_rps * cr + heading_rate_rps * sr * cp,
            -pitch_rate_rps * sr + heading_rate_rps * cr * cp)


def heading_rate_from_body_rates(roll_rad: float, pitch_rad: float, q_rps: float,
                                 r_rps: float) -> float:
    """The heading's rate of change [rad/s] from body rates q, r about FRD axes (the inverse
    of :func:`body_rates_frd_from_euler_rates` for the yaw angle); NaN within 1e-6 of
    pitch +-90 deg, where heading is undefined."""
    cp = math.cos(pitch_rad)
    if abs(cp) < 1e-6:
        return math.nan
    return (q_rps * math.sin(roll_rad) + r_rps * math.cos(roll_rad)) / cp

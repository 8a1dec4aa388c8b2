"""An example controller of the user's own (``controller: {type: python, factory:
controllers/pursuit.py:PursuitController}``): a template to copy, not one of the seed's.

Each agent flies toward a point ``lead_s`` seconds of its formation point's motion ahead of
that point: its heading turns toward the chase point at ``k_heading_per_s`` times the heading
error (plus the point's own turn), its airspeed closes the along-track distance at
``k_speed_per_s`` on top of the point's speed, and it holds the point's altitude. Every
command is clipped to the airframe's limits here (the simulator and ``formation fly`` clip
what they fly too, but a controller that knows its limits does not wind up against them).
Neighbours (``inp.neighbours``) are not used: a controller that avoids them reads them there.
The point's speed is its ground speed, flown as an airspeed: in a wind along the track the
aircraft keeps an along-track lag of about the wind over ``k_speed_per_s`` (a 4 m/s headwind
at 0.2 /s: 20 m behind its point, never joined); a controller for wind estimates it (e.g.
``own.velocity_ned_mps`` less the airspeed along ``own.heading_rad``) or integrates the error.
"""

from __future__ import annotations

import math

from formation.control.plugin import ControllerContext
from formation.interfaces import Commands, ControllerInput, ControllerOutput


class PursuitController:
    def __init__(self, context: ControllerContext, *, k_speed_per_s: float = 0.2,
                 k_heading_per_s: float = 0.8, lead_s: float = 2.0) -> None:
        if not (k_speed_per_s >= 0.0 and k_heading_per_s > 0.0 and lead_s >= 0.0):
            raise ValueError("k_speed_per_s >= 0, k_heading_per_s > 0 and lead_s >= 0 expected")
        self.limits = context.limits
        self.k_speed_per_s = k_speed_per_s
        self.k_heading_per_s = k_heading_per_s
        self.lead_s = lead_s

    def reset(self, initial: ControllerInput) -> None:
        pass  # no state between steps

    def step(self, inp: ControllerInput) -> ControllerOutput:
        lim = self.limits
        own = inp.own
        point = inp.targets.main_ned_m
        vn, ve, _ = inp.targets.main_velocity_ned_mps
        point_speed_mps = math.hypot(vn, ve) or inp.reference.speed_mps
        # the chase point: ahead of the formation point along its motion
        cn = point[0] + vn * self.lead_s
        ce = point[1] + ve * self.lead_s
        dn, de = cn - own.position_ned_m[0], ce - own.position_ned_m[1]
        bearing = math.atan2(de, dn)
        e_psi = math.atan2(math.sin(bearing - own.heading_rad),
                           math.cos(bearing - own.heading_rad))
        # along-track distance to the formation point itself, positive when it is ahead
        course = math.atan2(ve, vn) if (vn or ve) else inp.reference.heading_rad
        along_m = ((point[0] - own.position_ned_m[0]) * math.cos(course)
                   + (point[1] - own.position_ned_m[1]) * math.sin(course))
        airspeed = point_speed_mps + self.k_speed_per_s * along_m
        turn = inp.reference.turn_rate_rps + self.k_heading_per_s * e_psi
        airspeed = min(max(airspeed, lim.airspeed_min_mps), lim.airspeed_max_mps)
        turn = min(max(turn, -lim.turn_rate_max_rps), lim.turn_rate_max_rps)
        altitude = max(-point[2], lim.altitude_min_m)
        distance_m = math.hypot(point[0] - own.position_ned_m[0],
                                point[1] - own.position_ned_m[1])
        return ControllerOutput(Commands(airspeed, turn, altitude),
                                {"e_psi_rad": e_psi, "along_track_m": along_m,
                                 "formation_error_m": distance_m})

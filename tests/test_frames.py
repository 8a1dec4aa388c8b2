"""Euler-angle kinematics between the heading's rate and the body rates that an autopilot's
gyros (MAVLink ATTITUDE) report."""

from __future__ import annotations

import math
import random

import pytest

from formation.frames import body_rates_frd_from_euler_rates, heading_rate_from_body_rates


def test_a_coordinated_turn_yaws_slower_about_the_body_axis_than_the_heading_turns():
    roll, pitch, psi_dot = math.radians(30.0), math.radians(3.0), 0.2
    p, q, r = body_rates_frd_from_euler_rates(roll, pitch, 0.0, 0.0, psi_dot)
    assert r == pytest.approx(psi_dot * math.cos(roll) * math.cos(pitch), rel=1e-12)
    assert q == pytest.approx(psi_dot * math.sin(roll) * math.cos(pitch), rel=1e-12)
    assert p == pytest.approx(-psi_dot * math.sin(pitch), rel=1e-12)
    assert r < 0.87 * psi_dot   # what a companion reading yawspeed as the turn rate got
    assert heading_rate_from_body_rates(roll, pitch, q, r) == pytest.approx(psi_dot, rel=1e-12)


def test_the_heading_rate_comes_back_from_any_body_rates():
    rng = random.Random(7)
    for _ in range(200):
        roll, pitch = rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2)
        rates = [rng.uniform(-1.0, 1.0) for _ in range(3)]
        _, q, r = body_rates_frd_from_euler_rates(roll, pitch, *rates)
        assert heading_rate_from_body_rates(roll, pitch, q, r) == pytest.approx(
            rates[2], abs=1e-12)


def test_the_heading_rate_is_undefined_pointing_straight_up():
    assert math.isnan(heading_rate_from_body_rates(0.3, math.pi / 2, 0.1, 0.1))

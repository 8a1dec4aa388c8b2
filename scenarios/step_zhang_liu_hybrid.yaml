# Step reference after Zhang & Liu (2016), Floriano (2019) §4.2.4, hybrid controller.
#
# Kept from the seed: heading starts at 45 deg and turns at -5.7294 deg/s (-0.1 rad/s) between
# 250 s and 267 s; the speed profile's shape (constant, ramp over 350-370 s, constant, ramp over
# 450-460 s, constant to 800 s); an equilateral triangle of radius 150 m with agent 2 right in
# front of the reference and agents 1 and 3 at +120 / -120 deg (offsets turn with the
# reference); eps_r = 150 m (= |f_i|); no noise; 0.01 s outer loop; 800 s.
# Changed, because of the airframe: every speed x 1.6 so that the final two phases are flyable
# by the Ranger EX (13.5-22 m/s): 2 -> 3.2 m/s, 10 -> 16 m/s (its cruise), 12 -> 19.2 m/s. The
# first phase (3.2 m/s) stays far below the minimum airspeed on purpose: that is the seed's
# "reference slower than the aircraft", and the controller orbits each moving formation point
# at 14 m/s on a 56 m radius (mode 1) until the point's speed passes 14-15.5 m/s. During the
# 250-267 s turn the rotating triangle moves the outer points at up to ~15 m/s, so the
# agents blend toward tracking for those seconds.
# Not in the seed (chosen here): eps_d = eps_p = 10 m (as §4.1.2), eps_c = 400 m (the agents
# are 260 m apart in formation, so they must hear each other), start 40 m behind the points.
# Gains as in sine_hybrid.yaml (the same airframe; the seed's PI gains belong to Zhang & Liu's).
# Policy: policies/hybrid_jesp_h2.json, planned for the seed's hybrid model (builders.hybrid(3))
# by `formation solve hybrid --horizon 2 --solver dp-jesp --out scenarios/policies/hybrid_jesp_h2.json`
# (value 33.66; the seed reports 0 for its model). reference_is_obstacle: false, because the
# agents start behind their points and some pass the virtual leader on the way: Algorithm 2's
# catch-all would call that a collision and hand agent 2 to the Dec-POMDP for nothing (measured
# on sine_hybrid.yaml: with this policy agent 2 then slowed down next to the reference and came
# within 0.5 m of agent 1; seed avoidance, no feed-forward).
name: step_zhang_liu_hybrid
description: Step reference after Zhang & Liu (§4.2.4), speeds x1.6, hybrid controller
duration_s: 800
seed: 1
start_time_utc: "2026-01-01T12:00:00Z"
rates: {integration_hz: 500, outer_loop_hz: 100, radio_hz: 10, log_hz: 50, scene_hz: 10}
origin: {latitude_deg: -15.7639, longitude_deg: -47.8706, altitude_msl_m: 1100.0}
reference:
  initial: {north_m: 0.0, east_m: 0.0, heading_deg: 45.0}
  speed_mps: {type: piecewise_linear, points: [[0.0, 3.2], [350.0, 3.2], [370.0, 16.0], [450.0, 16.0], [460.0, 19.2], [800.0, 19.2]]}
  turn_rate_rps: {type: steps, initial: 0.0, steps: [[250.0, -0.1], [267.0, 0.0]]}
  altitude_m: 100.0
formation:
  frame: reference
  margins: {eps_d_m: 10.0, eps_p_m: 10.0, eps_r_m: 150.0, eps_c_m: 400.0}
  offsets:   # [forward, right, down] m: 150 m at 0, +120 and -120 deg
    - {agent: 1, main_m: [-75.0, 129.904, 0.0]}
    - {agent: 2, main_m: [150.0, 0.0, 0.0]}
    - {agent: 3, main_m: [-75.0, -129.904, 0.0]}
agents:
  - id: 1
    airframe: ranger_ex
    initial: {north_m: -173.2, east_m: 10.5, altitude_m: 100.0, heading_deg: 45.0, airspeed_mps: 16.0}
    controller: &hybrid
      type: hybrid
      policy: policies/hybrid_jesp_h2.json
      reference_is_obstacle: false
      feed_forward: true              # docs/controllers.md "Feed-forward"
      collision_lookahead_s: 4.0      # docs/controllers.md "Collision avoidance"
      action_frame: threat_relative
      base_accelerations: airframe
      hold_until_clear: true
      speed: {kp: 0.2, kd: 0.5}
      turn: {kp: 1.0, kd: 0.0}
  - id: 2
    airframe: ranger_ex
    initial: {north_m: 77.8, east_m: 77.8, altitude_m: 100.0, heading_deg: 45.0, airspeed_mps: 16.0}
    controller: *hybrid
  - id: 3
    airframe: ranger_ex
    initial: {north_m: 10.5, east_m: -173.2, altitude_m: 100.0, heading_deg: 45.0, airspeed_mps: 16.0}
    controller: *hybrid
sensors:
  gps: {sigma_m: 0.0, bandwidth_hz: 5.0}
radio: {loss_probability: 0.0, latency_s: 0.0}

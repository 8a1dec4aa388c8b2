# Sine reference of Floriano (2019) §4.2.2, flown by three Ranger-EX aircraft with the hybrid
# controller (PIDs + Dec-POMDP branch on collision danger).
#
# Kept from the seed: omega_r = 0 until 25 s, then 0.05 sin(0.23 t) rad/s; the formation
# 15 m x {[-1,-1], [1,0], [-1,1]} (seed x = forward, y = right, offsets turn with the reference);
# eps_d = eps_p = 10 m, eps_c = 100 m; no GPS noise; outer loop every 0.01 s; 100 s.
# Changed, because of the airframe: v_r = 17 m/s instead of 42 m/s (the Ranger EX flies
# 13.5-22 m/s); the agents start 20-30 m behind their points instead of all at the origin
# (three real aircraft cannot share one point). eps_r = 25 m (the seed's |f_i| = eps_r does not
# hold for this formation: |f_1| = |f_3| = 21.2 m, |f_2| = 15 m).
# Outer-loop gains: tuned on this scenario with benchmarks/control_closed_loop.py (the seed's
# sine-airframe gains give 8 m steady-state error with this inner loop): speed kp 0.2, kd 0.5;
# turn kp 1.0, kd 0 (1.4 m); with feed_forward of the point's velocity 0.18 m.
# Policy: policies/hybrid_jesp_h2.json, planned for the seed's hybrid model (builders.hybrid(3))
# by `formation solve hybrid --horizon 2 --solver dp-jesp` (value 33.66; the seed reports 0 for its
# model), before the solvers settled the free last stage: the command now gives the same value and
# first actions but other second-step actions, so its output is not this file (docs/controllers.md).
# reference_is_obstacle: false, because the agents start behind their points and some pass the
# virtual leader on the way: Algorithm 2's catch-all would call that a collision and hand agent 2
# to the Dec-POMDP for nothing (measured on sine_hybrid.yaml: with this policy agent 2 then slowed
# down next to the reference and came within 0.5 m of agent 1; seed avoidance, no feed-forward).
name: sine_hybrid
description: Seed sine reference (§4.2.2), hybrid controller, three ranger_ex
duration_s: 100
seed: 1
start_time_utc: "2026-01-01T12:00:00Z"
rates: {integration_hz: 500, outer_loop_hz: 100, radio_hz: 10, log_hz: 50, scene_hz: 10}
origin: {latitude_deg: -15.7639, longitude_deg: -47.8706, altitude_msl_m: 1100.0}
reference:
  initial: {north_m: 0.0, east_m: 0.0, heading_deg: 0.0}
  speed_mps: 17.0
  turn_rate_rps: {type: sine, amplitude: 0.05, angular_frequency_rps: 0.23, start_s: 25.0, before: 0.0}
  altitude_m: 100.0
formation:
  frame: reference
  margins: {eps_d_m: 10.0, eps_p_m: 10.0, eps_r_m: 25.0, eps_c_m: 100.0}
  offsets:
    - {agent: 1, main_m: [-15.0, -15.0, 0.0], alt_m: [-15.0, 15.0, 0.0]}
    - {agent: 2, main_m: [15.0, 0.0, 0.0], alt_m: [15.0, 0.0, 0.0]}
    - {agent: 3, main_m: [-15.0, 15.0, 0.0], alt_m: [-15.0, -15.0, 0.0]}
agents:
  - id: 1
    airframe: ranger_ex
    initial: {north_m: -40.0, east_m: -25.0, altitude_m: 100.0, heading_deg: 0.0, airspeed_mps: 17.0}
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
    initial: {north_m: -15.0, east_m: 0.0, altitude_m: 100.0, heading_deg: 0.0, airspeed_mps: 17.0}
    controller: *hybrid
  - id: 3
    airframe: ranger_ex
    initial: {north_m: -40.0, east_m: 25.0, altitude_m: 100.0, heading_deg: 0.0, airspeed_mps: 17.0}
    controller: *hybrid
sensors:
  gps: {sigma_m: 0.0, bandwidth_hz: 5.0}
radio: {loss_probability: 0.0, latency_s: 0.0}

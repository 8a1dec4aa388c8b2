# Time-varying formation of Floriano (2019) §4.2.3 (after §4.1.2.2), hybrid controller.
#
# Kept from the seed: straight reference (omega_r = 0); formation 15 m x {[-1,-1], [1,0], [-1,1]}
# (x forward, y right); at 50 s agents 1 and 3 exchange their formation points and must pass
# agent 2 without collision; eps_d = eps_p = 10 m, eps_c = 100 m; no noise; 0.01 s outer loop.
# Changed: v_r = 17 m/s instead of 42 m/s (Ranger EX envelope 13.5-22 m/s); agents start behind
# their points, not all at the origin; eps_r = 25 m (|f_1| = |f_3| = 21.2 m); 150 s, long enough
# for the exchange to settle (the seed's hybrid figure shows the swap done well before that).
# Each agent's alternative point is the point it swaps to, so observations 2/4/6 describe the
# exchange. Gains as in sine_hybrid.yaml.
# RESULT with the seed's avoidance (current-distance z = 0, seed accelerations in the aircraft's
# frame): the PIDs fly agents 1 and 3 on mirror-image paths through the same point; z = 0 comes
# ~0.4 s before they meet and the actions cannot change the paths in that time: minimum
# separation 0.2 m at 52.6 s (a collision). With the project's avoidance (the flags below,
# docs/controllers.md "Collision avoidance": 4 s predictive z = 0, threat-relative actions with
# airframe-scaled accelerations, held until the horizontal closest approach is clear) z = 0
# comes at 50.8 s, agent 1 climbs and speeds up, agent 3 descends and slows: minimum separation
# 5.7 m at 53.1 s (agent 2 takes over at 53.45 s as they pass it), swap done, steady-state
# error 0.01 m. See time_varying_hybrid_vertical.yaml
# for the same swap crossed at two heights by design (16.1 m).
# Policy: policies/hybrid_jesp_h2.json, planned for the seed's hybrid model (builders.hybrid(3))
# by `formation solve hybrid --horizon 2 --solver dp-jesp --out scenarios/policies/hybrid_jesp_h2.json`
# (value 33.66; the seed reports 0 for its model). reference_is_obstacle: false, because the
# agents start behind their points and some pass the virtual leader on the way: Algorithm 2's
# catch-all would call that a collision and hand agent 2 to the Dec-POMDP for nothing (measured
# on sine_hybrid.yaml: with this policy agent 2 then slowed down next to the reference and came
# within 0.5 m of agent 1; seed avoidance, no feed-forward).
name: time_varying_hybrid
description: Seed time-varying formation (§4.2.3), agents 1 and 3 swap at 50 s, hybrid controller
duration_s: 150
seed: 1
start_time_utc: "2026-01-01T12:00:00Z"
rates: {integration_hz: 500, outer_loop_hz: 100, radio_hz: 10, log_hz: 50, scene_hz: 10}
origin: {latitude_deg: -15.7639, longitude_deg: -47.8706, altitude_msl_m: 1100.0}
reference:
  initial: {north_m: 0.0, east_m: 0.0, heading_deg: 0.0}
  speed_mps: 17.0
  turn_rate_rps: 0.0
  altitude_m: 100.0
formation:
  frame: reference
  margins: {eps_d_m: 10.0, eps_p_m: 10.0, eps_r_m: 25.0, eps_c_m: 100.0}
  offsets:
    - {agent: 1, main_m: [-15.0, -15.0, 0.0], alt_m: [-15.0, 15.0, 0.0]}
    - {agent: 2, main_m: [15.0, 0.0, 0.0], alt_m: [15.0, 0.0, 0.0]}
    - {agent: 3, main_m: [-15.0, 15.0, 0.0], alt_m: [-15.0, -15.0, 0.0]}
  changes:
    - {at_s: 50.0, agent: 1, main_m: [-15.0, 15.0, 0.0], alt_m: [-15.0, -15.0, 0.0]}
    - {at_s: 50.0, agent: 3, main_m: [-15.0, -15.0, 0.0], alt_m: [-15.0, 15.0, 0.0]}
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

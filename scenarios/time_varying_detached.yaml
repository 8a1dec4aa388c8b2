# Time-varying formation of Floriano (2019) §4.1.2.2, detached Dec-POMDP controller.
#
# Kept from the seed: straight reference (omega_r = 0); lambda = 15 m until 50 s, then 10 m, and
# from then on agent 1 receives only the point [-1, 1] and agent 3 only [-1, -1] (they exchange
# sides and pass agent 2); eps_d = eps_p = 10 m; eps_c = 30 m (to provoke communication loss);
# 300 s (the seed's omega_b = 0.05 rad/s is a project change below). formation_points: own for
# the whole run (before 50 s it makes no
# difference once the formation is reached; the seed gives agents 1 and 3 their own point only
# after the change).
# Changed, as in sine_detached.yaml: v_r = v0 = 17 m/s, v_b = 3.5 m/s; agents start behind
# their points; eps_r = 25 m (unused here, required by the schema's ordering).
# Policy and project changes as in sine_detached.yaml (avoid-on-0 policy, omega_b airframe,
# steering smooth, collision_lookahead_s 4; formation_points own as before).
# RESULT: steady-state error 5.0 m, minimum separation 5.5 m at 62.8 s (the seed's "at least
# 3 m"); with the seed's law and the JESP policy 57.2 m and 0.47 m (a collision); without the
# 4 s prediction 0.49 m (docs/controllers.md "Detached controller": each change alone).
name: time_varying_detached
description: Seed time-varying formation (§4.1.2.2), detached Dec-POMDP controller, three ranger_ex
duration_s: 300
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
  margins: {eps_d_m: 10.0, eps_p_m: 10.0, eps_r_m: 25.0, eps_c_m: 30.0}
  offsets:
    - {agent: 1, main_m: [-15.0, -15.0, 0.0]}
    - {agent: 2, main_m: [15.0, 0.0, 0.0]}
    - {agent: 3, main_m: [-15.0, 15.0, 0.0]}
  changes:   # lambda 15 -> 10 m; agents 1 and 3 exchange points
    - {at_s: 50.0, agent: 1, main_m: [-10.0, 10.0, 0.0]}
    - {at_s: 50.0, agent: 2, main_m: [10.0, 0.0, 0.0]}
    - {at_s: 50.0, agent: 3, main_m: [-10.0, -10.0, 0.0]}
agents:
  - id: 1
    airframe: ranger_ex
    initial: {north_m: -40.0, east_m: -25.0, altitude_m: 100.0, heading_deg: 0.0, airspeed_mps: 17.0}
    controller: &detached
      type: decpomdp
      policy: policies/hand_detached_3agents.json   # see the header
      v0_mps: 17.0
      v_b_mps: 3.5
      omega_b_rps: airframe           # 0.5 x turn_rate_max = 0.25 rad/s (68 m radius)
      steering: smooth                # docs/controllers.md "Detached controller"
      collision_lookahead_s: 4.0      # predictive z = 0, as the hybrid scenarios
      formation_points: own
  - id: 2
    airframe: ranger_ex
    initial: {north_m: -15.0, east_m: 0.0, altitude_m: 100.0, heading_deg: 0.0, airspeed_mps: 17.0}
    controller: *detached
  - id: 3
    airframe: ranger_ex
    initial: {north_m: -40.0, east_m: 25.0, altitude_m: 100.0, heading_deg: 0.0, airspeed_mps: 17.0}
    controller: *detached
sensors:
  gps: {sigma_m: 0.0, bandwidth_hz: 5.0}
radio: {loss_probability: 0.0, latency_s: 0.0}

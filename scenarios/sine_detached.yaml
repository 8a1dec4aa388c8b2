# Sine reference of Floriano (2019) §4.1.2.1, detached Dec-POMDP controller (eqs 3.2-3.3).
#
# Kept from the seed: omega_r = 0 until 25 s, then 0.05 sin(0.23 t) rad/s; v_r = v0; formation
# lambda = 15 m x {[-1,-1], [1,0], [-1,1]} (x forward, y right, turning with the reference);
# eps_d = eps_p = 10 m, eps_c = 100 m; 0.01 s outer loop; 100 s. (The seed's omega_b = 0.05
# rad/s and its shared formation points, Algorithm 1's nearest point of F, are project changes
# below.)
# Changed, because of the airframe: v_r = v0 = 17 m/s instead of 42 m/s, and v_b = 3.5 m/s
# instead of 10 m/s (the seed's ratio 10/42 would give 4 m/s, and 17 - 4 is below the Ranger
# EX's 13.5 m/s minimum); the agents start 20-30 m behind their points, not all at the origin.
# eps_r = 25 m (unused by the detached model, required by the schema's ordering).
# Policy: policies/hand_detached_3agents.json, the stationary avoid-on-0 policy (action 1 on
# z = 0, else 0). The planned policies/detached_jesp_h2.json (`formation solve detached
# --horizon 2 --solver jesp`, value 28.975; the seed reports 28.5) makes agent 2 play action 1
# ("away from the nearest agent") at the second step of every tree whatever it observes (with
# state-only rewards and h = 2 that action cannot change the value): 80 m steady-state error.
# Project changes (docs/controllers.md "Detached controller"): omega_b_rps: airframe (0.25 rad/s:
# the seed's 0.05 rad/s is a 340 m turning circle at 17 m/s), steering: smooth (saturated turn
# toward the point, the reference heading once it is behind, instead of eq 3.3's bang-bang turn
# that makes an agent loop round its point), formation_points: own, collision_lookahead_s: 4.
# RESULT: steady-state error 6.1 m, minimum separation 25.9 m (the seed's law on this airframe:
# 72.6 m and 0.18 m, a collision; what each change does alone: docs/controllers.md "Detached
# controller", e.g. --set 'agents.*.controller.steering=seed' gives 27.2 m and 2.4 m).
# The seed reports errors inside eps_d after 25-50 s: reproduced with these changes.
name: sine_detached
description: Seed sine reference (§4.1.2), detached Dec-POMDP controller, three ranger_ex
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
    - {agent: 1, main_m: [-15.0, -15.0, 0.0]}
    - {agent: 2, main_m: [15.0, 0.0, 0.0]}
    - {agent: 3, main_m: [-15.0, 15.0, 0.0]}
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
      formation_points: own
      steering: smooth                # docs/controllers.md "Detached controller"
      collision_lookahead_s: 4.0      # predictive z = 0, as the hybrid scenarios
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

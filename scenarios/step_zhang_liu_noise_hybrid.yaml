# Step reference after Zhang & Liu with GPS noise, Floriano (2019) §4.2.5, hybrid controller.
#
# As step_zhang_liu_hybrid.yaml (read its header), plus the seed's noise: band-limited white
# noise of sigma = 4 m on every position an agent uses, its own and (through the radio) the
# others'. The seed's GPS has no IMU fusion; this file fuses the fix with an inertial velocity
# (complementary filter, 3 s, see sensors below); the seed's raw fix is
# fusion_time_constant_s: 0, velocity_sigma_mps: 0 (docs/RESULTS.md: 2.15 m against 0.67 m).
# Gains: speed kd = 0 here. With kd = 0.5 the derivative of e_d, whose noise is redrawn at 10 Hz
# (~5 m jumps), saturates the speed correction: steady-state error 5.75 m against 2.15 m with
# kd = 0 on the raw fix, 1.30 m against 0.67 m on the filtered one (--set
# 'agents.*.controller.speed.kd=0.5'; 0.05 m without noise, --set sensors.gps.sigma_m=0).
name: step_zhang_liu_noise_hybrid
description: Step reference after Zhang & Liu with sigma 4 m GPS noise (§4.2.5), speeds x1.6, hybrid controller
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
      speed: {kp: 0.2, kd: 0.0}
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
  # Complementary filter (fix + inertial velocity, 3 s): 0.67 m steady-state error against 2.15 m
  # with the raw fix (seed 1; docs/RESULTS.md). velocity_sigma: an imperfect inertial velocity.
  gps: {sigma_m: 4.0, bandwidth_hz: 5.0, fusion_time_constant_s: 3.0, velocity_sigma_mps: 0.1}
radio: {loss_probability: 0.0, latency_s: 0.0}

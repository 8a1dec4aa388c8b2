# The seed's sine reference (as sine_pid.yaml) flown by a controller of the user's own:
# scenarios/controllers/pursuit.py, a template for a lab's own outer loop. `factory` names
# FILE.py:NAME relative to this file's folder (or MODULE:NAME, importable); `options` are
# passed to it as keyword arguments. See docs/controllers.md, "Your own controller".
name: sine_python
description: Seed sine reference flown by a controller of the user's own (scenarios/controllers/pursuit.py), three ranger_ex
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
    controller:
      type: python
      factory: controllers/pursuit.py:PursuitController
      options: {k_speed_per_s: 0.2, k_heading_per_s: 0.8, lead_s: 2.0}
  - id: 2
    airframe: ranger_ex
    initial: {north_m: -15.0, east_m: 0.0, altitude_m: 100.0, heading_deg: 0.0, airspeed_mps: 17.0}
    controller: {type: python, factory: controllers/pursuit.py:PursuitController}
  - id: 3
    airframe: ranger_ex
    initial: {north_m: -40.0, east_m: 25.0, altitude_m: 100.0, heading_deg: 0.0, airspeed_mps: 17.0}
    controller: {type: python, factory: controllers/pursuit.py:PursuitController}
sensors:
  gps: {sigma_m: 0.0, bandwidth_hz: 5.0}
radio: {loss_probability: 0.0, latency_s: 0.0}

# Gains of the Ranger-EX. inner_loop: the JSBSim autopilot (aircraft/systems/formation_autopilot.xml),
# each key written to autopilot/gains/<key> (units and meaning: aircraft/systems/README.md).
# Tuned on this model at 16 m/s with `formation steps ranger_ex` (grid searches over the
# stepresponse functions); the specs hold from 100 to 1000 Hz and at 13.5 m/s; at 22 m/s all
# but the +3 m/s airspeed step, which settles (2 %) in 10.7 s against 8 s (within 0.2 m/s after
# 4 s: the speed integrator's slow tail).
# outer_loop: the formation PIDs, seed eq. 3.7. Tuned on scenarios/sine_hybrid.yaml with
# benchmarks/control_closed_loop.py (docs/controllers.md): the seed's sine-airframe values
# (speed kp 0.03, kd 1; turn kp 5, kd 3, N_f 100) belong to its own plant and leave 8.4 m of
# steady-state error with this inner loop; these leave ~1.4 m, and 0.18 m with the controller's
# feed_forward of the formation point's velocity (the chapter-4 scenarios switch it on).
# limits: inside the envelope `formation envelope ranger_ex` computes (a test checks it):
# airspeed_min = 1.3 x stall (at the envelope's 500 m MSL, stall 10.39 m/s; at the shipped
# scenarios' 1200 m MSL the stall is 10.73 m/s and 13.5 is 1.26 x), climb and turn rates
# well below the model's maxima. The turn maximum is the airframe's (bank limit lifted): with
# bank_max_rad 0.6 the autopilot sustains g tan(0.6) / V, turn_rate_max_rps 0.5 only at
# 13.5 m/s (0.42 rad/s at 16, 0.31 at 22 m/s).
inner_loop:
  speed_kp: 0.4
  speed_ki: 0.07
  throttle_climb_ff: 0.08
  alt_kp: 0.5
  climb_rate_max_mps: 3.0
  climb_kp: 0.1
  climb_ki: 0.1
  pitch_max_rad: 0.35
  pitch_turn_ff: 0.1
  pitch_kp: 1.0
  pitch_kd: 0.1
  turn_kp: 0.0            # the atan(V w / g) feed-forward does the work; P on psidot adds overshoot
  turn_ki: 0.1
  turn_rate_filter_rps: 4.0
  bank_max_rad: 0.6
  roll_kp: 2.0
  roll_ki: 0.2
  roll_kd: 0.1
  yaw_damper_kr: 2.0
  sideslip_kp: 3.0
  sideslip_ki: 1.0
outer_loop:
  speed: {kp: 0.2, ki: 0.0, kd: 0.5, n_f: 100.0, output_min: -4.0, output_max: 4.0}
  turn: {kp: 1.0, ki: 0.0, kd: 0.0, n_f: 100.0, output_min: -0.3, output_max: 0.3}
limits:
  airspeed_min_mps: 13.5
  airspeed_max_mps: 22.0
  cruise_airspeed_mps: 16.0
  turn_rate_max_rps: 0.5
  climb_rate_max_mps: 3.0
  altitude_min_m: 30.0

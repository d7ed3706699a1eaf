# The default simulator scenario, version 3: a US-101-like section (Los Angeles, southbound near
# Cahuenga, as recorded by NGSIM at 7:50-8:05 am), about 640 m, 5 main lanes, an on-ramp (lane 7)
# joining an auxiliary lane (6) that leaves as an off-ramp (8). Its traffic is version 2's
# (us101-like-v2.yaml: the calibration of speeds, headways and lane changes against the head file),
# with what version 2 claimed but did not do (docs/simulator.md, issue 29):
# - every flow inserted: the route file sorted by departure, so the on-ramp, the auxiliary lane and
#   the off-ramp carry their demand in every minute (version 2's were empty but in its last minute),
#   each demand slice inserting the whole vehicles it owes, and a run whose inserted vehicles are
#   not its demand fails;
# - physically possible positions: the drivers' wander and the measurement noise are bounded so that
#   they never make two footprints overlap that SUMO kept apart (version 2: 1-2 % of agents met
#   another's box within 5 s; the real head file: none);
# - the noise along the road fitted to the head file's short-horizon statistics with
#   benchmarks/sim_noise_fit.py (constant velocity's RMSE at 1, 2 and 5 s, the share of |a| > 3 m/s^2,
#   the acceleration's spectrum): a slow error and a fast one (NGSIM's acceleration has most of its
#   power at 0.5-1.5 Hz), no white part or jitter along the road (both put power above 1.5 Hz, where
#   NGSIM has least); across the road version 2's smoothed error and sparse jitter.
# Any change to this file bumps `version` (and re-runs every simulated result).
name: us101-like
version: 3
description: US-101-like weaving section leaving a queue, 5 lanes + auxiliary lane, on- and off-ramp, every flow inserted
seed: 0

network:
  lane_width_m: 3.6
  main_lanes: 5
  section_length_m: 640.0
  upstream_length_m: 150.0
  downstream_length_m: 100.0
  speed_limit_mps: 29.0          # 65 mph
  merge_m: 183.0                 # ~600 ft: the on-ramp joins, the auxiliary lane starts
  diverge_m: 400.0               # ~1310 ft: the auxiliary lane leaves as the off-ramp
  onramp_parallel_m: 120.0
  offramp_parallel_m: 60.0
  ramp_offset_m: 2.0
  ramp_speed_limit_mps: 22.0
  entry_speed_mps: 13.5          # up to the merge: the head of the queue upstream
  weave_speed_mps: 18.5          # merge to diverge
  exit_speed_mps: 24.0           # diverge to the slow zone
  slow_zone_length_m: 150.0
  slow_zone_speed_mps: 14.0
  slow_zone_release_period_s: 150.0
  slow_zone_release_s: 60.0

demand:
  mainline_vph: 9200.0
  onramp_vph: 500.0
  offramp_share_mainline: 0.03
  offramp_share_onramp: 0.10
  variation: 0.10
  variation_period_s: 600.0
  variation_slice_s: 60.0
  whole_vehicles: true           # each slice inserts the whole vehicles it owes, fractions carried

vehicle_types:
  - {id: car_compact, probability: 0.30, v_class: car, length_m: 4.3, width_m: 1.75, accel_mps2: 2.3, decel_mps2: 4.5, sigma: 0.35, tau_s: 0.5,
     min_gap_m: 1.5, speed_factor: {mean: 1.0, dev: 0.186, min: 0.6, max: 1.4}}
  - {id: car_midsize, probability: 0.35, v_class: car, length_m: 4.8, width_m: 1.85, accel_mps2: 2.3, decel_mps2: 4.5, sigma: 0.35, tau_s: 1.0,
     min_gap_m: 1.5, speed_factor: {mean: 1.0, dev: 0.186, min: 0.6, max: 1.4}}
  - {id: car_large, probability: 0.28, v_class: car, length_m: 5.4, width_m: 2.0, accel_mps2: 2.3, decel_mps2: 4.5, sigma: 0.35, tau_s: 1.3,
     min_gap_m: 1.5, speed_factor: {mean: 0.97, dev: 0.186, min: 0.6, max: 1.4}}
  - {id: truck_medium, probability: 0.04, v_class: truck, length_m: 9.0, width_m: 2.4, accel_mps2: 1.3, decel_mps2: 4.0, sigma: 0.35, tau_s: 1.5,
     min_gap_m: 1.5, max_speed_mps: 30.0, speed_factor: {mean: 0.9, dev: 0.06, min: 0.7, max: 1.1}}
  - {id: truck_heavy, probability: 0.03, v_class: truck, length_m: 16.0, width_m: 2.55, accel_mps2: 1.0, decel_mps2: 4.0, sigma: 0.35, tau_s: 1.7,
     min_gap_m: 1.5, max_speed_mps: 28.0, speed_factor: {mean: 0.85, dev: 0.05, min: 0.7, max: 1.0}}

lane_change:
  model: SL2015
  lateral_resolution_m: 1.2
  strategic: 1.0
  cooperative: 1.0
  speed_gain: 1.0
  keep_right: 0.3
  sublane: 3.0
  impatience: 0.7
  lane_discipline: 1.0
  assertive: 1.2
  max_speed_lat_mps: 1.3
  min_gap_lat_m: 1.0
  lat_alignment: center

lane_keeping:
  wander_m: 0.45
  wander_correlation_s: 2.5

simulation:
  step_length_s: 0.1
  action_step_s: 0.1
  warmup_s: 240.0
  teleport_after_s: 300.0         # a safety valve against a gridlock; a teleport splits the track
  route_order: departure          # the route file sorted by begin: SUMO drops a flow read late
  insertion_check: fail           # a dropped flow, a teleport storm or a count off the demand fails

keep_footprints_apart: true     # the wander and the noise never make footprints overlap

noise:
  enabled: true
  longitudinal_m: 0.45            # the slow error along the road ...
  correlation_s: 0.6              # ... smoothed over this long
  fast_longitudinal_m: 0.095      # the fast error along the road ...
  fast_correlation_s: 0.2         # ... smoothed over this long
  lateral_m: 0.2
  lateral_correlation_s: 1.1
  white_longitudinal_m: 0.0
  white_lateral_m: 0.0
  jitter_share: 0.15              # sparse tracking jitter, across the road only (version 2's): NGSIM's
  jitter_longitudinal_m: 0.0      # lateral acceleration needs it; along the road it would add power
  jitter_lateral_m: 0.035         # above 1.5 Hz, where NGSIM has least

output:
  base_time_ms: 1500000000000
  recording_spacing_ms: 86400000
  first_frame: 1
  global_origin_ft: [6451000.0, 1873000.0]
  heading_deg: -47.8

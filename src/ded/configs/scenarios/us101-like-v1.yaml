# Version 1 of the US-101-like scenario, kept runnable by name (`--scenario us101-like-v1`); it writes
# exactly the bytes it wrote when it was the default. The default is now version 3 (us101-like.yaml).
# A US-101-like section (Los Angeles, southbound near Cahuenga,
# as recorded by NGSIM at 7:50-8:05 am). About 640 m, 5 main lanes, an on-ramp (lane 7) joining
# an auxiliary lane (6) that leaves as an off-ramp (8), cars and trucks with heterogeneous desired
# speeds, SL2015 sub-lane lane changes, congestion from a slow zone downstream (the queue spills
# back through the section with stop-and-go), NGSIM-sized smoothed position noise.
# Never change this file: results made with version 1 must stay reproducible.
name: us101-like
version: 1
description: US-101-like congested weaving section, 5 lanes + auxiliary lane, on- and off-ramp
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
  slow_zone_length_m: 150.0
  slow_zone_speed_mps: 13.5       # the queue it makes moves at about this speed
  slow_zone_release_period_s: 0.0
  slow_zone_release_s: 0.0

demand:
  mainline_vph: 10000.0          # above the slow zone's capacity: the queue is always there
  onramp_vph: 500.0
  offramp_share_mainline: 0.03
  offramp_share_onramp: 0.10

vehicle_types:
  - {id: car_compact, probability: 0.30, v_class: car, length_m: 4.3, width_m: 1.75, accel_mps2: 2.6, decel_mps2: 4.5, sigma: 0.3, tau_s: 1.4,
     speed_factor: {mean: 1.0, dev: 0.15, min: 0.6, max: 1.4}}
  - {id: car_midsize, probability: 0.35, v_class: car, length_m: 4.8, width_m: 1.85, accel_mps2: 2.6, decel_mps2: 4.5, sigma: 0.3, tau_s: 1.4,
     speed_factor: {mean: 1.0, dev: 0.15, min: 0.6, max: 1.4}}
  - {id: car_large, probability: 0.28, v_class: car, length_m: 5.4, width_m: 2.0, accel_mps2: 2.3, decel_mps2: 4.5, sigma: 0.3, tau_s: 1.5,
     speed_factor: {mean: 0.97, dev: 0.15, min: 0.6, max: 1.4}}
  - {id: truck_medium, probability: 0.04, v_class: truck, length_m: 9.0, width_m: 2.4, accel_mps2: 1.3, decel_mps2: 4.0, sigma: 0.3, tau_s: 1.7,
     max_speed_mps: 30.0, speed_factor: {mean: 0.9, dev: 0.06, min: 0.7, max: 1.1}}
  - {id: truck_heavy, probability: 0.03, v_class: truck, length_m: 16.0, width_m: 2.55, accel_mps2: 1.0, decel_mps2: 4.0, sigma: 0.3, tau_s: 1.8,
     max_speed_mps: 28.0, speed_factor: {mean: 0.85, dev: 0.05, min: 0.7, max: 1.0}}

lane_change:
  model: SL2015
  lateral_resolution_m: 1.2
  strategic: 1.0
  cooperative: 1.0
  speed_gain: 6.0
  keep_right: 0.1
  sublane: 3.0
  impatience: 0.7
  lane_discipline: 1.0
  assertive: 1.2
  max_speed_lat_mps: 1.0
  min_gap_lat_m: 1.0
  lat_alignment: center

simulation:
  step_length_s: 0.1
  action_step_s: 0.5
  warmup_s: 240.0
  teleport_after_s: 300.0         # a safety valve against a gridlock; a teleport splits the track
  # added later, without changing a byte: version 1's demand is above the road's capacity by design
  # (about 20 % of the vehicles are still waiting to enter when it ends), so its check only warns
  insertion_check: warn

noise:
  enabled: true
  longitudinal_m: 0.3
  lateral_m: 0.2
  correlation_s: 0.5

# added later, without changing a byte: this version added the wander and the noise without regard to
# the neighbours, which can make footprints overlap
keep_footprints_apart: false

output:
  base_time_ms: 1500000000000
  recording_spacing_ms: 86400000
  first_frame: 1
  global_origin_ft: [6451000.0, 1873000.0]
  heading_deg: -47.8

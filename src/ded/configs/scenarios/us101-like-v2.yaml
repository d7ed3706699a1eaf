# Version 2 of the US-101-like scenario, kept runnable by name (`--scenario us101-like-v2`); it writes
# exactly the bytes it wrote when it was the default (its route_order, whole_vehicles,
# insertion_check and keep_footprints_apart keys were added later and keep them). The default is now
# version 3 (us101-like.yaml), which inserts every flow, keeps footprints apart and fits its noise.
# Never change this file: results made with version 2 must stay reproducible.
# Version 2, the default before version 3: a US-101-like section (Los Angeles, southbound near
# Cahuenga, as recorded by NGSIM at 7:50-8:05 am), calibrated against the head file's full-scene
# stretch (frames 300-577) with benchmarks/traffic_stats.py (docs/results.md, "The simulator").
# About 640 m, 5 main lanes, an on-ramp (lane 7) joining an auxiliary lane (6) that leaves as an
# off-ramp (8). What changed from version 1 (us101-like-v1.yaml), and why:
# - traffic leaves a queue upstream and speeds up along the section, as in NGSIM (about 11 m/s in
#   its first 150 m, 17 m/s beyond 450 m): speed limits rise from 13.5 (entry) to 18.5 (weave) to
#   24 m/s (exit), instead of a permanent downstream queue with stop-and-go; a downstream slow zone
#   that lifts 60 s in every 150 s sends moderate slowdowns back through the section;
# - shorter, heterogeneous time gaps (tau 0.5 .. 1.7 s by vehicle type, min gap 1.5 m): NGSIM's
#   time headways start at about 1 s; less Krauss dawdling (sigma 0.35), drivers deciding every
#   0.1 s; fewer discretionary lane changes (speed gain 1, keep right 0.3);
# - demand 9,200 vph on the mainline, varying by +-10 % over 10 minutes;
# - drivers wander slowly inside their lane (0.45 m, smoothed over 2.5 s), which SUMO does not;
# - a noise model fitted to NGSIM's smoothed video tracks: smoothed errors (0.7 m along the road over
#   0.8 s, 0.2 m across over 1.1 s), a little white noise, and sparse heavy jitter on 15 % of frames.
# Any change to this file bumps `version` (and re-runs every simulated result).
name: us101-like
version: 2
description: US-101-like weaving section leaving a queue, 5 lanes + auxiliary lane, on- and off-ramp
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
  whole_vehicles: false        # added later, without changing a byte: a rate per slice, as made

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
  # version 2 as it was made: its route file lists every time slice of one route before the next
  # route's, so SUMO dropped most flows (the ramps and the auxiliary lane are empty but in the last
  # minute), and its insertion check only warns; kept so that its recordings stay reproducible
  route_order: route
  insertion_check: warn

noise:
  enabled: true
  longitudinal_m: 0.7
  lateral_m: 0.2
  correlation_s: 0.8
  lateral_correlation_s: 1.1
  white_longitudinal_m: 0.008
  white_lateral_m: 0.0
  jitter_share: 0.15
  jitter_longitudinal_m: 0.04
  jitter_lateral_m: 0.035

# added later, without changing a byte: this version added the wander and the noise without regard to
# the neighbours, which can make footprints overlap
keep_footprints_apart: false

output:
  base_time_ms: 1500000000000
  recording_spacing_ms: 86400000
  first_frame: 1
  global_origin_ft: [6451000.0, 1873000.0]
  heading_deg: -47.8

# ded-ahead whose futures fit together (issue 33, item 3): the ded-ahead-cpu preset, every key as it is there
# (a test holds the two equal outside `joint`: the preset system has no inheritance), plus the joint stages:
# one round in which each agent's decoded modes attend to its neighbours' most likely decoded futures
# (the follower reads where its leader will be), and ED's denoiser attending across the scene's agents at
# each step, so that one draw is one future of the scene. Unknown keys are errors (checked against DEDConfig).
model:
  road_context: true
  # and the scene one second earlier: won on val in the road-ahead round (simulated 3.61 against 3.65 m at
  # 5 s at 3,000 steps; the head file 4.25 against 4.38), at 1.13 x ded's time per scene (docs/results.md)
  road_context_last_second: true
  variant: full
  num_modes: 6
  endpoint_representation: cv_residual
  guidance: {hidden: 48, heads: 4, window_longitudinal_m: 30.0, window_lateral_m: 8.0, max_neighbours: 12}
  diffusion:
    diffusion_steps: 100
    schedule: linear
    sampler: ddim
    sample_steps: 3
    eta: 0.0
    num_samples: 8
    hidden: 64
    depth: 2
    conditioning: film
    bandwidth_floor_m: 0.1
  endpoint: {d_model: 48, heads: 4, layers: 2, feedforward: 96, dropout: 0.0}
  decoder: {d_model: 48, heads: 4, layers: 2, feedforward: 96, dropout: 0.0, attention: cross, prior: anchored, queries: 1}
  calibration: {temperature: 1.0, logit_weight: 0.0}
  regime:
    endpoint_noise_m: [0.2, 1.0]
    own_endpoint_share: 0.5
    fit_noise: true
    mse_warmup_steps: 200
    train_num_samples: 16
    train_sample_steps: 5
  joint:
    rounds: 1
    scene_sampling: true
    scene_heads: 2
    scene_width: 16
    d_model: 48
    heads: 4
    feedforward: 96
    window_longitudinal_m: 60.0
    window_lateral_m: 6.0
    max_neighbours: 8
    residual_scale_m: [0.25, 1.0]
    gap_scale_m: [4.0, 30.0]

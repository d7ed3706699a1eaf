# DED with the road context (ded.data.road: the traffic ahead and behind, lane by lane to 250 m, read by GE and EP):
# the ded-cpu preset with road_context on (the scene now and one second earlier), so that the bench shows the context's effect apart from the
# architecture's. Unknown keys are errors (checked against DEDConfig; the train block comes from configs/train/).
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

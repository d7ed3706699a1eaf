# DED sized for a 2-core laptop CPU: training on the shared real file (us101 partial csv, ~110 k
# train targets) in at most 30 minutes, evaluating its test partition in at most 5 minutes with the
# default sampler (DDIM, S = 10, M = 32). Unknown keys are errors (checked against DEDConfig; the train block comes from configs/train/).
model:
  variant: full
  num_modes: 6
  endpoint_representation: cv_residual
  guidance: {hidden: 48, heads: 4, window_longitudinal_m: 30.0, window_lateral_m: 8.0, max_neighbours: 12}
  diffusion:
    diffusion_steps: 100
    schedule: linear
    sampler: ddim
    sample_steps: 10
    eta: 0.0
    num_samples: 32
    hidden: 96
    depth: 2
    conditioning: film
    bandwidth_floor_m: 0.1
  endpoint: {d_model: 48, heads: 4, layers: 2, feedforward: 96, dropout: 0.1}
  decoder: {d_model: 48, heads: 4, layers: 2, feedforward: 96, dropout: 0.1}
  calibration: {temperature: 1.0, logit_weight: 0.0}
  regime:
    endpoint_noise_m: [0.2, 1.0]
    switch_epoch: 2
    mse_warmup_epochs: 1
    train_num_samples: 16
    train_sample_steps: 5

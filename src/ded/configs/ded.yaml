# DED defaults for full NGSIM (six recordings, ~10^6 train targets). Every key is checked against
# DEDConfig: an unknown key is an error.
model:
  variant: full
  num_modes: 6
  endpoint_representation: cv_residual
  guidance: {hidden: 64, heads: 4, window_longitudinal_m: 30.0, window_lateral_m: 8.0, max_neighbours: 16}
  diffusion:
    diffusion_steps: 100
    schedule: linear
    sampler: ddim
    sample_steps: 10
    eta: 0.0
    num_samples: 32
    hidden: 128
    depth: 3
    conditioning: film
    bandwidth_floor_m: 0.1
  endpoint: {d_model: 64, heads: 4, layers: 2, feedforward: 128}
  decoder: {d_model: 64, heads: 4, layers: 2, feedforward: 128}
  calibration: {temperature: 1.0, logit_weight: 0.0}
  regime:
    weight_ed: 1.0
    weight_ep: 1.0
    weight_tp: 1.0
    endpoint_noise_m: [0.2, 1.0]
    own_endpoint_share: 0.5
    fit_noise: true
    mse_warmup_steps: 500
    train_num_samples: 16
    train_sample_steps: 5
train_block: full  # configs/train/full.yaml, unless --train-block says otherwise

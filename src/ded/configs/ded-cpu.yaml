# DED sized for a 2-core laptop CPU. The sizes (TP's cross-attention with one query per mode, a 64-wide
# denoiser) were chosen on simulated val: 14x fewer FLOPs per 100-agent scene than at 87d840e with val RMSE
# at 5 s within 0.02 m of M = 32, S = 10 (docs/results.md, "DED's cost"). The test-time sampler, DDIM with
# S = 3 steps and M = 8 samples, was chosen on real and simulated val (the same section): within 0.01 m of
# M = 32, S = 10 on simulated val and 0.05 m better on real val; S = 2 loses 0.8 m. Unknown keys are
# errors (checked against DEDConfig; the train block comes from configs/train/).
model:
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

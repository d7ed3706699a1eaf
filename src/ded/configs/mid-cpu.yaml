# MID-style (diffusion over the whole 25-point future, Transformer denoiser, GE-like encoder) sized
# for the 2-core CPU machine; test-time sampling DDIM S = 10, M = 16.
# Unknown keys are errors (checked against MIDConfig); the train block comes from configs/train/.
model:
  guidance: {hidden: 48, heads: 4, window_longitudinal_m: 30.0, window_lateral_m: 8.0, max_neighbours: 12}
  diffusion:
    diffusion_steps: 100
    schedule: linear
    sampler: ddim
    sample_steps: 10
    eta: 0.0
    num_samples: 16
  denoiser: {d_model: 48, heads: 4, layers: 2, feedforward: 96, dropout: 0.0}

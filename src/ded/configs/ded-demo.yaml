# DED for `ded demo`: small, a few minutes on a laptop CPU. A demo, not a reported result.
model:
  num_modes: 6
  guidance: {hidden: 32, heads: 4, max_neighbours: 8}
  diffusion: {diffusion_steps: 100, sample_steps: 10, num_samples: 32, hidden: 64, depth: 2}
  endpoint: {d_model: 32, heads: 4, layers: 1, feedforward: 64}
  decoder: {d_model: 32, heads: 4, layers: 1, feedforward: 64}
  regime: {own_endpoint_share: 0.5, mse_warmup_steps: 100, train_num_samples: 16, train_sample_steps: 5}
train_block: demo  # configs/train/demo.yaml

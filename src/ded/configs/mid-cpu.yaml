# MID-style (diffusion over the whole 25-point future, Transformer denoiser, GE-like encoder) sized
# for the 2-core CPU machine; test-time sampling DDIM S = 10, M = 16. The same training settings as
# ded-cpu. Unknown keys are errors (ded.models.registry.MIDRunConfig).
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
train:
  seed: 0
  batch_size: 8
  train_stride: 2
  val_stride: 10
  val_max_scenes: 200
  learning_rate: 5.0e-4
  weight_decay: 0.05
  lr_decay_epochs: 6
  lr_decay: 0.5
  gradient_clip: 1.0
  max_epochs: 15
  max_minutes: 28
  patience: 4
  num_workers: 0
  threads: 1

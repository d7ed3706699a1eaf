# PECNet-style (endpoint CVAE, latent 16, social pooling, endpoint-conditioned MLP decoder) sized for
# the 2-core CPU machine; the same training settings as ded-cpu. Unknown keys are errors
# (ded.models.registry.PECNetRunConfig).
model:
  num_modes: 6
  latent: 16
  past_hidden: [128, 64]
  endpoint_hidden: [16, 16]
  latent_hidden: [64]
  decoder_hidden: [128, 64]
  predictor_hidden: [128, 128]
  pooling_rounds: 3
  pooling_dim: 64
  max_neighbours: 12
  sample_sigma: 1.3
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

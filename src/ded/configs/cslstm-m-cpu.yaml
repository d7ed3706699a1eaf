# CS-LSTM(M): CS-LSTM with 3 x 2 manoeuvre classes (labels from the future at training time only) sized for the 2-core CPU machine; the same
# training settings as ded-cpu. Unknown keys are errors (ded.models.registry.CSLSTMRunConfig).
model:
  embedding: 32
  encoder_hidden: 64
  decoder_hidden: 128
  conv1: 64
  conv2: 16
  manoeuvres: true
  mse_warmup_epochs: 1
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

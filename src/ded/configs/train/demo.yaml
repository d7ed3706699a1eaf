# `ded demo`: a few minutes on a laptop CPU. A demo, not a reported result. Keys not set here keep
# TrainConfig's defaults (ded.training.config).
batch_size: 8
train_stride: 10
val_stride: 20
val_max_scenes: 100
max_train_scenes: 300
max_epochs: 6
max_minutes: 3
patience: 3
lr_decay_epochs: 0

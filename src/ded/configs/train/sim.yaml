# How every learned model trains on simulated traffic (a cache of `ded simulate` recordings). For now the
# same settings as the real block (they were tuned on real val); merged under each *-cpu preset, so that
# every model trains with the same block on the same data (TrainConfig, ded.training.config).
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

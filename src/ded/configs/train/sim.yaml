# How every learned model trains on simulated traffic (a cache of `ded simulate` recordings): a stated
# number of optimiser steps with a cosine learning-rate schedule, validated every 500 steps on the
# scored val targets. Lighter regularisation than the real block: the simulated train partition is
# ten times larger (1.2 M targets for 2 x 15 min), and the real block's settings, tuned on real val,
# made DED under-fit here. Merged under each *-cpu preset (TrainConfig, ded.training.config).
seed: 0
batch_size: 8
train_stride: 2
val_stride: 10
val_max_scenes: 200
learning_rate: 1.0e-3
weight_decay: 1.0e-4
lr_schedule: cosine
lr_warmup_steps: 100
lr_final_ratio: 0.05
gradient_clip: 1.0
max_epochs: 1000
max_steps: 3000
val_every_steps: 500
max_minutes: 0
patience: 1000
num_workers: -1  # auto: ded.data.scenes.default_workers (none on a CPU run)
threads: 1

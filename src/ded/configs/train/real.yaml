# How every learned model trains on real NGSIM (a cache whose recordings are not simulated), sized for
# the shared real file on a 2-core CPU: a stated number of optimiser steps (3,000 of 8 scenes, about
# ten passes over the train partition at stride 2) with a cosine learning-rate schedule, validated
# every 500 steps on the scored val targets. Learning rate and weight decay were tuned on real val.
# Merged under each *-cpu preset, so that every model trains with the same block on the same data
# (TrainConfig, ded.training.config).
seed: 0
batch_size: 8
train_stride: 2
val_stride: 10
val_max_scenes: 200
learning_rate: 5.0e-4
weight_decay: 0.05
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

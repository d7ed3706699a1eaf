# Training on the full NGSIM highway data (six recordings) with a GPU or a many-core machine.
seed: 0
batch_size: 16
train_stride: 1
val_stride: 10
learning_rate: 1.0e-3
weight_decay: 1.0e-4
lr_decay_epochs: 8
lr_decay: 0.5
gradient_clip: 1.0
max_epochs: 40
patience: 6
num_workers: 4

# GBT (LightGBM on the agent's motion and the road ahead, ded.models.baselines.gbt): one booster per
# knot (1..5 s) and axis, early-stopped on val. Fitted in one pass, not by optimiser steps: of the
# train block it reads seed, train_stride, max_train_scenes, val_stride, val_max_scenes, batch_size
# (scenes per feature batch) and threads (LightGBM's; 0: torch's thread count). Unknown keys are errors.
#
# Learning rate and rounds chosen on val of the real partial csv (train stride 2, 55k rows; scored on
# the val targets at stride 5): 0.05 x 400 rounds (early-stopped: 1,324 trees) gave RMSE at 5 s
# 6.57 m, 0.1 x 100 (616 trees) 6.55 m, 0.2 x 50 (274 trees) 6.56 m, 0.3 x 20 (145 trees) 6.68 m:
# 0.2 x 50 keeps the accuracy at a fifth of the trees, which is what a prediction costs.
model:
  knot_steps: [5, 10, 15, 20, 25]
  num_iterations: 50
  learning_rate: 0.2
  num_leaves: 31
  min_data_in_leaf: 50
  feature_fraction: 1.0
  lambda_l2: 0.0
  early_stopping_rounds: 10
  max_train_rows: 300000

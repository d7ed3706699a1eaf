# The recipe of the shipped DED without the road context, ded-us101 (src/ded/weights/ded-us101.json, "preset"): the
# ded-cpu preset with the sampler it was trained and shipped with (DDIM S = 5, M = 16) and its fine-tuning's budget.
# Its resolved config equals the one in the shipped checkpoint (tests/test_shipped.py).
inherits: ded-cpu
model:
  diffusion:
    sample_steps: 5
    num_samples: 16
train:
  max_steps: 3000
  max_minutes: 25.0
  num_workers: 0

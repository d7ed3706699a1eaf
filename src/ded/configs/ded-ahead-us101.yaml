# The recipe of the shipped default, ded-ahead-us101 (src/ded/weights/ded-ahead-us101.json, "preset"): the ded-ahead-cpu
# preset as it was when the model was trained (commit 27074cf), before road_context_last_second was turned on there,
# with the fine-tuning's budget (--max-steps 3000 --set train.max_minutes=45). Its resolved config equals the one in
# the shipped checkpoint (tests/test_shipped.py); `python benchmarks/ship_model.py --remake ded-ahead-us101` prints the
# commands that re-make the model from its card.
inherits: ded-ahead-cpu
model:
  road_context_last_second: false
train:
  max_steps: 3000
  max_minutes: 45.0

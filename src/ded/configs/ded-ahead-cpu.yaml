# DED with the road context (ded.data.road: the traffic ahead and behind, lane by lane to 250 m, read by GE and EP):
# the ded-cpu preset (inherited, so the two never drift apart) with road_context on, the scene now and one second
# earlier, so that the bench shows the context's effect apart from the architecture's. Unknown keys are errors
# (checked against DEDConfig; the train block comes from configs/train/).
inherits: ded-cpu
model:
  road_context: true
  # and the scene one second earlier: won on val in the road-ahead round (simulated 3.61 against 3.65 m at
  # 5 s at 3,000 steps; the head file 4.25 against 4.38), at 1.13 x ded's time per scene (docs/results.md)
  road_context_last_second: true

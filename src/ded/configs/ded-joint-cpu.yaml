# ded-ahead whose futures fit together (issue 33, item 3): the ded-ahead-cpu preset (inherited, so the two never
# drift apart), plus the joint stages: one round in which each agent's decoded modes attend to its neighbours'
# most likely decoded futures (the follower reads where its leader will be), and ED's denoiser attending across
# the scene's agents at each step, so that one draw is one future of the scene. Unknown keys are errors
# (checked against DEDConfig).
inherits: ded-ahead-cpu
model:
  joint:
    rounds: 1
    scene_sampling: true
    scene_heads: 2
    scene_width: 16
    d_model: 48
    heads: 4
    feedforward: 96
    window_longitudinal_m: 60.0
    window_lateral_m: 6.0
    max_neighbours: 8
    residual_scale_m: [0.25, 1.0]
    gap_scale_m: [4.0, 30.0]

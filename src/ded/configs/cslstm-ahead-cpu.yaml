# CS-LSTM with the road context (ded.data.road: the traffic ahead and behind, lane by lane to 250 m, embedded beside
# the own encoding and the social tensor): the cslstm-cpu preset with road_context on. Unknown keys are errors.
model:
  road_context: true
  embedding: 32
  encoder_hidden: 64
  decoder_hidden: 128
  conv1: 64
  conv2: 16
  mse_warmup_steps: 200

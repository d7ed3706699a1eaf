# CS-LSTM with the road context (ded.data.road: the traffic ahead and behind, lane by lane to 250 m, embedded beside
# the own encoding and the social tensor): the cslstm-cpu preset (inherited) with road_context on. Unknown keys are
# errors.
inherits: cslstm-cpu
model:
  road_context: true

# PECNet-style (endpoint CVAE, latent 16, social pooling, endpoint-conditioned MLP decoder) sized for
# the 2-core CPU machine. Unknown keys are errors (checked against PECNetConfig); the train block
# comes from configs/train/.
model:
  num_modes: 6
  latent: 16
  past_hidden: [128, 64]
  endpoint_hidden: [16, 16]
  latent_hidden: [64]
  decoder_hidden: [128, 64]
  predictor_hidden: [128, 128]
  pooling_rounds: 3
  pooling_dim: 64
  max_neighbours: 12
  sample_sigma: 1.3

# V-LSTM (encoder 64, decoder 128, no neighbours) sized for the 2-core CPU machine. Unknown keys are errors (checked against the model config of ded.models.registry; the train block comes from configs/train/).
model:
  embedding: 32
  encoder_hidden: 64
  decoder_hidden: 128
  mse_warmup_steps: 200

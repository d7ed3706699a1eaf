# CS-LSTM (encoder 64, 13 x 3 convolutional social pooling, decoder 128) sized for the 2-core CPU machine. Unknown keys are errors (checked against the model config of ded.models.registry; the train block comes from configs/train/).
model:
  embedding: 32
  encoder_hidden: 64
  decoder_hidden: 128
  conv1: 64
  conv2: 16
  mse_warmup_steps: 200

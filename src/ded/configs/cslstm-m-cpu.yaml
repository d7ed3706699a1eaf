# CS-LSTM(M): CS-LSTM with 3 x 2 manoeuvre classes (labels from the future at training time only) sized for the 2-core CPU machine. Unknown keys are errors (checked against the model config of ded.models.registry; the train block comes from configs/train/).
model:
  embedding: 32
  encoder_hidden: 64
  decoder_hidden: 128
  conv1: 64
  conv2: 16
  manoeuvres: true
  mse_warmup_steps: 200

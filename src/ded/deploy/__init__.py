"""Deployment: the streaming predictor for live traffic (``streaming``) and the ONNX export of DED with
its sampler unrolled (``onnx_export``). Inference only: nothing here loads Lightning or training."""

"""DED, the flagship model: LSTM + graph guidance (``guidance``), the endpoint Transformer (``endpoint``),
the diffusion calibration of its proposals (``calibration``), the Gaussian trajectory decoder (``decoder``),
its config (``config``) and the whole (``model.DED``)."""

"""The LSTM every model uses: ``nn.LSTM`` kept in 32-bit inside mixed precision.

Under ``--precision bf16-mixed`` on a CPU, oneDNN has no bf16 LSTM primitive on many processors
("could not create a primitive descriptor for the LSTM forward propagation primitive"); an LSTM of
a few thousand weights gains nothing from 16 bits anyway. So autocast is switched off inside it and its
input is cast to its weights' dtype; everything around it stays mixed. Its weights and state-dict keys
are ``nn.LSTM``'s, so checkpoints are unchanged.
"""

from __future__ import annotations

import torch
from torch import nn


class LSTM(nn.LSTM):
    """``nn.LSTM`` in its weights' precision whatever autocast says (same arguments, same outputs)."""

    def forward(self, input, hx=None):  # noqa: A002 - nn.LSTM's own argument name
        dtype = self.weight_ih_l0.dtype
        with torch.autocast(device_type=input.device.type, enabled=False):
            if hx is not None:
                hx = tuple(h.to(dtype) for h in hx)
            return super().forward(input.to(dtype), hx)

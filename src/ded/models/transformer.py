"""A small Transformer encoder over history tokens, shared by EP and TP."""

from __future__ import annotations

import torch
from torch import Tensor, nn


def encoder(d_model: int, heads: int, layers: int, feedforward: int, dropout: float) -> nn.TransformerEncoder:
    """Pre-norm Transformer encoder, batch first."""
    layer = nn.TransformerEncoderLayer(
        d_model, heads, feedforward, dropout, activation="gelu", batch_first=True, norm_first=True
    )
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)


class HistoryTokens(nn.Module):
    """(A, 16, F) history features -> (A, 16, d) tokens with learned positional encoding.

    Args:
        feature_dim: features per point.
        d_model: token width.
        points: history length.
    """

    def __init__(self, feature_dim: int, d_model: int, points: int = 16) -> None:
        super().__init__()
        self.project = nn.Linear(feature_dim, d_model)
        self.position = nn.Parameter(nn.init.normal_(torch.empty(points, d_model), std=0.02))

    def forward(self, features: Tensor) -> Tensor:
        return self.project(features) + self.position

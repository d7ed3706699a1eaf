"""EP, endpoint prediction: K candidate endpoints from the agent's OWN history (DESIGN item 3), and, in
`ded-ahead`, the road context around it as one more token."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ded.models.ded.config import EndpointConfig
from ded.models.transformer import HistoryTokens, encoder


class EndpointProposer(nn.Module):
    """A Transformer encoder over the history tokens, pooled by a summary token to K endpoints + logits.

    Args:
        config: the EP settings.
        num_modes: K.
        feature_dim: features per history point.
        context_dim: road-context numbers per agent, read as one more token; 0 for none (the paper's EP).
    """

    def __init__(self, config: EndpointConfig, num_modes: int, feature_dim: int = 7, context_dim: int = 0) -> None:
        super().__init__()
        self.num_modes = num_modes
        self.tokens = HistoryTokens(feature_dim, config.d_model)
        self.summary = nn.Parameter(torch.zeros(1, 1, config.d_model))
        self.road = nn.Linear(context_dim, config.d_model) if context_dim else None
        self.encoder = encoder(config.d_model, config.heads, config.layers, config.feedforward, config.dropout)
        self.norm = nn.LayerNorm(config.d_model)
        self.head = nn.Sequential(
            nn.Linear(config.d_model, config.d_model), nn.GELU(), nn.Linear(config.d_model, num_modes * 3)
        )

    def forward(self, features: Tensor, valid: Tensor, context: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """features (A, 16, F), valid (A, 16), context (A, C) or None -> endpoints (A, K, 2) in the
        representation space, logits (A, K)."""
        a = features.shape[0]
        leading = [self.summary.expand(a, -1, -1)]
        if self.road is not None:
            if context is None:
                raise ValueError("this EP reads the road context; pass context (A, C)")
            leading.append(self.road(context)[:, None])
        tokens = torch.cat([*leading, self.tokens(features)], dim=1)  # (A, 17 or 18, d)
        padding = torch.cat([torch.zeros(a, len(leading), dtype=torch.bool, device=valid.device), ~valid], dim=1)
        summary = self.encoder(tokens, padding, outputs=1)[:, 0]  # (A, d): only the summary token is read
        out = self.head(self.norm(summary)).reshape(a, self.num_modes, 3)
        return out[..., :2], out[..., 2]


def winner_takes_all_loss(
    candidates: Tensor, logits: Tensor, target: Tensor, ce_weight: float
) -> tuple[Tensor, Tensor]:
    """L2 of the closest candidate plus cross-entropy of the logits toward it.

    candidates (A, K, 2), logits (A, K), target (A, 2), all in the representation space.
    Returns the scalar loss and the winner index (A,).
    """
    distance = (candidates - target[:, None]).square().sum(-1)  # (A, K)
    winner = distance.argmin(dim=-1)
    l2 = distance.gather(1, winner[:, None]).squeeze(1).mean()
    return l2 + ce_weight * F.cross_entropy(logits, winner), winner

"""TP, trajectory predictor: ``Y' = Transformer(X, gi, ep)`` -> 25 bivariate Gaussians (DESIGN item 5)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ded.models.ded_config import DecoderConfig
from ded.models.gaussian import gaussian_head
from ded.models.paths import path_prior
from ded.models.transformer import HistoryTokens, encoder
from ded.units import FUTURE_POINTS


class TrajectoryDecoder(nn.Module):
    """Tokens: 16 history points, one guidance token, one endpoint token (unless ablated), and 25
    future-step queries; the queries are read out as Gaussian residuals around the path prior.

    Args:
        config: the TP settings.
        guidance_dim: width of gi.
        use_endpoint: False for ablation variant 3 (no endpoint token, constant-velocity prior).
        endpoint_scale_m: (x, y) scale of the endpoint token's input.
        feature_dim: features per history point.
    """

    def __init__(
        self,
        config: DecoderConfig,
        guidance_dim: int,
        use_endpoint: bool = True,
        endpoint_scale_m: tuple[float, float] = (2.0, 50.0),
        feature_dim: int = 7,
    ) -> None:
        super().__init__()
        self.config = config
        self.use_endpoint = use_endpoint
        d = config.d_model
        self.history = HistoryTokens(feature_dim, d)
        self.guidance = nn.Linear(guidance_dim, d)
        self.endpoint = nn.Linear(2, d) if use_endpoint else None
        self.queries = nn.Parameter(nn.init.normal_(torch.empty(FUTURE_POINTS, d), std=0.02))
        self.type_embedding = nn.Parameter(torch.zeros(3, d))  # guidance, endpoint, query
        self.encoder = encoder(d, config.heads, config.layers, config.feedforward, config.dropout)
        self.norm = nn.LayerNorm(d)
        self.out = nn.Linear(d, 5)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.register_buffer("endpoint_scale", torch.tensor(endpoint_scale_m), persistent=False)
        self.register_buffer("residual_scale", torch.tensor(config.residual_scale_m), persistent=False)
        self.register_buffer("sigma_scale", torch.tensor(config.sigma_scale_m), persistent=False)

    def forward(
        self, features: Tensor, valid: Tensor, guidance: Tensor, velocity: Tensor, endpoint: Tensor | None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Decode one trajectory per row.

        Args:
            features: (A, 16, F) history features; valid: (A, 16) bool.
            guidance: (A, G) gi; velocity: (A, 2) last-step velocity, m/s.
            endpoint: (A, 2) the endpoint to condition on, m relative to the agent (None without).

        Returns:
            mu (A, 25, 2) m, sigma (A, 25, 2) m, rho (A, 25).
        """
        a = features.shape[0]
        tokens = [self.history(features), (self.guidance(guidance) + self.type_embedding[0])[:, None]]
        padding = [~valid, torch.zeros(a, 1, dtype=torch.bool, device=valid.device)]
        if self.use_endpoint:
            if endpoint is None:
                raise ValueError("this decoder was built with an endpoint token; pass an endpoint")
            tokens.append((self.endpoint(endpoint / self.endpoint_scale) + self.type_embedding[1])[:, None])
            padding.append(padding[-1])
        tokens.append((self.queries + self.type_embedding[2]).expand(a, -1, -1))
        padding.append(torch.zeros(a, FUTURE_POINTS, dtype=torch.bool, device=valid.device))
        encoded = self.encoder(torch.cat(tokens, dim=1), src_key_padding_mask=torch.cat(padding, dim=1))
        out = self.out(self.norm(encoded[:, -FUTURE_POINTS:]))  # (A, 25, 5)
        prior = path_prior(velocity, endpoint if self.use_endpoint else None)
        return gaussian_head(
            out, prior, self.residual_scale, self.sigma_scale, self.config.min_sigma_m, self.config.max_abs_rho
        )

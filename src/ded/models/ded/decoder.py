"""TP, trajectory predictor: ``Y' = Transformer(X, gi, ep)`` -> 25 bivariate Gaussians (DESIGN item 5)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ded.models.ded.base import reference_velocity
from ded.models.ded.config import DecoderConfig
from ded.models.gaussian import gaussian_head
from ded.models.paths import constant_velocity_endpoint, future_times, path_prior
from ded.models.transformer import HistoryTokens, attention, encoder
from ded.units import FUTURE_POINTS, HORIZON_S


class QueryLayer(nn.Module):
    """One pre-norm decoder layer of TP's mode queries: self-attention among the queries of each mode,
    cross-attention from all of an agent's K x Q queries to that agent's context tokens (encoded once,
    not once per mode), then a feed-forward block.

    Args:
        d_model, heads, feedforward, dropout: the usual Transformer sizes.
    """

    def __init__(self, d_model: int, heads: int, feedforward: int, dropout: float) -> None:
        super().__init__()
        self.norm_self = nn.LayerNorm(d_model)
        self.self_attention = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.norm_cross = nn.LayerNorm(d_model)
        self.cross_attention = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.norm_ff = nn.LayerNorm(d_model)
        self.feedforward = nn.Sequential(
            nn.Linear(d_model, feedforward), nn.GELU(), nn.Dropout(dropout), nn.Linear(feedforward, d_model)
        )
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor, context: Tensor, context_padding: Tensor) -> Tensor:
        """x (A, K, Q, d) queries, context (A, C, d), context_padding (A, C) bool -> (A, K, Q, d)."""
        a, k, q, d = x.shape
        h = self.norm_self(x).reshape(a * k, q, d)
        if q == 1 and not (self.training and self.self_attention.dropout > 0):
            # one query a mode attends to itself alone with weight 1: the attention is its value projection
            attended = F.linear(h, self.self_attention.in_proj_weight[2 * d:], self.self_attention.in_proj_bias[2 * d:])
            attended = self.self_attention.out_proj(attended)
        else:
            attended = attention(self.self_attention, h)
        x = x + self.dropout(attended).reshape(a, k, q, d)
        h = self.norm_cross(x).reshape(a, k * q, d)
        x = x + self.dropout(attention(self.cross_attention, h, context, context_padding)).reshape(a, k, q, d)
        return x + self.dropout(self.feedforward(self.norm_ff(x)))


class TrajectoryDecoder(nn.Module):
    """TP: from an agent's history, guidance and K endpoints to K trajectories of 25 Gaussians.

    ``config.attention`` picks the layout (``DecoderConfig``): ``cross`` encodes the 17 context tokens
    (16 history points, one guidance token) once per agent and decodes every mode's query tokens
    against them; ``self`` is the earlier layout (history, guidance, endpoint and 25 query tokens in
    one self-attention stack per mode). ``config.prior`` is the path the means refine.

    Args:
        config: the TP settings.
        guidance_dim: width of gi.
        use_endpoint: False for ablation variant 3 (no endpoint token, constant-velocity prior).
        endpoint_scale_m: (x, y) scale of the endpoint token's input in the ``self`` layout.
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
        self.cross = config.attention == "cross"
        self.channels = 6 if config.prior == "gated" else 5  # the Gaussian's 5, and the gate's logit
        d = config.d_model
        self.history = HistoryTokens(feature_dim, d)
        self.guidance = nn.Linear(guidance_dim, d)
        self.endpoint = nn.Linear(2, d) if use_endpoint else None
        self.norm = nn.LayerNorm(d)
        if self.cross:
            self.points_per_query = FUTURE_POINTS // config.queries
            self.queries = nn.Parameter(nn.init.normal_(torch.empty(config.queries, d), std=0.02))
            self.context = encoder(d, config.heads, config.context_layers, config.feedforward, config.dropout)
            self.layers = nn.ModuleList(
                QueryLayer(d, config.heads, config.feedforward, config.dropout) for _ in range(config.layers)
            )
            self.out = nn.Linear(d, self.channels * self.points_per_query)
            endpoint_scale_m = tuple(config.endpoint_input_scale_m)
        else:
            self.queries = nn.Parameter(nn.init.normal_(torch.empty(FUTURE_POINTS, d), std=0.02))
            self.type_embedding = nn.Parameter(torch.zeros(3, d))  # guidance, endpoint, query
            self.encoder = encoder(d, config.heads, config.layers, config.feedforward, config.dropout)
            self.out = nn.Linear(d, self.channels)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.register_buffer("endpoint_scale", torch.tensor(endpoint_scale_m), persistent=False)
        self.register_buffer("residual_scale", torch.tensor(config.residual_scale_m), persistent=False)
        self.register_buffer("sigma_scale", torch.tensor(config.sigma_scale_m), persistent=False)

    def forward(
        self, features: Tensor, valid: Tensor, guidance: Tensor, velocity: Tensor, endpoints: Tensor | None,
        base: Tensor | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Decode K trajectories per agent, one per endpoint.

        Args:
            features: (A, 16, F) history features; valid: (A, 16) bool.
            guidance: (A, G) gi; velocity: (A, 2) last-step velocity, m/s.
            endpoints: (A, K, 2) the endpoints to condition on, m relative to the agent (None without:
                one trajectory per agent).
            base: (A, 25, 2) a base model's paths (``DEDConfig.base``), m, which then take constant
                velocity's place: the prior is the base's path (bent to the endpoint unless ``prior: cv``)
                and the endpoint token reads the endpoint's residual from the base's.

        Returns:
            mu (A, K, 25, 2) m, sigma (A, K, 25, 2) m, rho (A, K, 25).
        """
        if self.use_endpoint and endpoints is None:
            raise ValueError("this decoder was built with an endpoint token; pass endpoints")
        if not self.use_endpoint:
            endpoints = None
        a = features.shape[0]
        k = 1 if endpoints is None else endpoints.shape[1]
        reference = velocity if base is None else reference_velocity(base)  # arrives at the base's endpoint
        out = self._cross(features, valid, guidance, reference, endpoints) if self.cross else \
            self._self(features, valid, guidance, endpoints)  # (A, K, 25, channels)
        if base is None:
            repeated_velocity = velocity[:, None].expand(a, k, 2).reshape(a * k, 2)
            prior = path_prior(repeated_velocity, None).reshape(a, k, FUTURE_POINTS, 2)  # constant velocity
        else:
            prior = base.to(out.dtype)[:, None].expand(a, k, FUTURE_POINTS, 2)
        if endpoints is not None and self.config.prior != "cv" and base is None:
            bend = path_prior(repeated_velocity, endpoints.reshape(a * k, 2)).reshape(prior.shape) - prior
        elif endpoints is not None and self.config.prior != "cv":  # p(t) = b(t) + (e - b(T)) (t / T)^2
            t = future_times(out.device, prior.dtype)[:, None] / HORIZON_S  # (25, 1)
            bend = (endpoints.to(prior.dtype) - prior[:, :, -1])[:, :, None] * t.square()  # (A, K, 25, 2)
        if endpoints is not None and self.config.prior != "cv":
            if self.config.prior == "gated":
                bend = bend * torch.sigmoid(out[..., 5:])  # g_t: 0.5 at initialisation
            prior = prior + bend
        return gaussian_head(
            out, prior, self.residual_scale, self.sigma_scale, self.config.min_sigma_m, self.config.max_abs_rho
        )

    def _cross(self, features: Tensor, valid: Tensor, guidance: Tensor, velocity: Tensor,
               endpoints: Tensor | None) -> Tensor:
        a = features.shape[0]
        context = torch.cat([self.history(features), self.guidance(guidance)[:, None]], dim=1)  # (A, 17, d)
        padding = torch.cat([~valid, torch.zeros(a, 1, dtype=torch.bool, device=valid.device)], dim=1)
        context = self.context(context, padding)
        x = self.queries.expand(a, 1, *self.queries.shape)  # (A, 1, Q, d)
        if endpoints is not None:  # the endpoint as the CV residual it is, scaled
            residual = (endpoints - constant_velocity_endpoint(velocity)[:, None]) / self.endpoint_scale
            x = x + self.endpoint(residual)[:, :, None]  # (A, K, Q, d)
        for layer in self.layers:
            x = layer(x, context, padding)
        k, q = x.shape[1], x.shape[2]
        return self.out(self.norm(x)).reshape(a, k, q * self.points_per_query, self.channels)

    def _self(self, features: Tensor, valid: Tensor, guidance: Tensor, endpoints: Tensor | None) -> Tensor:
        a = features.shape[0]
        k = 1 if endpoints is None else endpoints.shape[1]
        repeat = lambda x: x.repeat_interleave(k, dim=0)  # noqa: E731 - (A, ...) -> (A * K, ...)
        features, valid, guidance = repeat(features), repeat(valid), repeat(guidance)
        rows = a * k
        tokens = [self.history(features), (self.guidance(guidance) + self.type_embedding[0])[:, None]]
        padding = [~valid, torch.zeros(rows, 1, dtype=torch.bool, device=valid.device)]
        if endpoints is not None:
            endpoint = endpoints.reshape(rows, 2)
            tokens.append((self.endpoint(endpoint / self.endpoint_scale) + self.type_embedding[1])[:, None])
            padding.append(padding[-1])
        tokens.append((self.queries + self.type_embedding[2]).expand(rows, -1, -1))
        padding.append(torch.zeros(rows, FUTURE_POINTS, dtype=torch.bool, device=valid.device))
        encoded = self.encoder(torch.cat(tokens, dim=1), torch.cat(padding, dim=1))
        return self.out(self.norm(encoded[:, -FUTURE_POINTS:])).reshape(a, k, FUTURE_POINTS, self.channels)

"""A small Transformer encoder over history tokens, shared by EP, TP and MID-style.

The layers keep ``nn.TransformerEncoderLayer``'s parameters, names and initialisation (checkpoints
load either way; a seed builds the same weights), but attend by ``attention`` below: batched matrix
products and a softmax. On one CPU thread, for DED's 17-token sequences, PyTorch's own paths were
slower (torch 2.13, profiled on a 150-agent scene: docs/results.md, "The latency goal, second
attempt"): the fused encoder fast path spent more time adding the projection bias
(``_transform_bias_rescale_qkv``) and in its masked softmax than in the products, and
``scaled_dot_product_attention`` chose a flash kernel costing about a millisecond a call for TP's
6 x 17 cross-attention scores. In training the attention dropout draws its masks per head, so a
seeded run with dropout > 0 draws other masks than torch's modules would (the same distribution).
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def attention(module: nn.MultiheadAttention, query: Tensor, context: Tensor | None = None,
              padding: Tensor | None = None) -> Tensor:
    """Multi-head attention with ``module``'s weights, batch first, as ``module(q, kv, kv)[0]`` computes it.

    Args:
        module: an ``nn.MultiheadAttention`` with packed input projections (``batch_first`` or not:
            only its weights are read).
        query: (B, Lq, d).
        context: (B, Lk, d) keys and values; None attends ``query`` to itself.
        padding: (B, Lk) bool, True where a key is padding and ignored (every row needs one key that
            is not).

    Returns:
        (B, Lq, d). Attention dropout (``module.dropout``) applies in training mode.
    """
    if not module._qkv_same_embed_dim or module.in_proj_bias is None or module.bias_k is not None or module.add_zero_attn:
        raise ValueError("attention() needs packed, biased input projections without bias_kv or zero_attn")
    d, heads = module.embed_dim, module.num_heads
    dh = d // heads
    weight, bias = module.in_proj_weight, module.in_proj_bias
    if context is None:
        q = k = v = F.linear(query, weight, bias)  # (B, Lq, 3d): [q | k | v]
        offsets = (0, d, 2 * d)
    else:
        q = F.linear(query, weight[:d], bias[:d])  # (B, Lq, d)
        k = v = F.linear(context, weight[d:], bias[d:])  # (B, Lk, 2d): [k | v]
        offsets = (0, 0, d)
    b, lk = k.shape[0], k.shape[1]
    # One batched product per head over strided slices of the projections (no head-major copies of
    # q, k and v), the key padding an additive bias the score product adds in place, and the scores
    # laid out keys first, (B, Lk, Lq), so that the softmax over the keys runs along a strided axis
    # (faster than along rows of 17 on CPU).
    mask = query.new_zeros(b, lk, 1)
    if padding is not None:
        mask = mask.masked_fill(padding[:, :, None], float("-inf"))
    heads_out = []
    for h in range(heads):
        qh = q[..., offsets[0] + h * dh: offsets[0] + (h + 1) * dh]
        kh = k[..., offsets[1] + h * dh: offsets[1] + (h + 1) * dh]
        vh = v[..., offsets[2] + h * dh: offsets[2] + (h + 1) * dh]
        scores = torch.baddbmm(mask, kh, qh.transpose(1, 2), alpha=dh**-0.5)  # (B, Lk, Lq)
        weights = F.dropout(torch.softmax(scores, dim=1), module.dropout, module.training)
        heads_out.append(torch.bmm(weights.transpose(1, 2), vh))  # (B, Lq, dh)
    return F.linear(torch.cat(heads_out, dim=-1), module.out_proj.weight, module.out_proj.bias)


class EncoderLayer(nn.Module):
    """Pre-norm Transformer encoder layer, GELU feed-forward, batch first: the computation and the
    parameter names of ``nn.TransformerEncoderLayer(norm_first=True, activation="gelu")``."""

    def __init__(self, d_model: int, heads: int, feedforward: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.linear1 = nn.Linear(d_model, feedforward)
        self.dropout = nn.Dropout(dropout)
        self.linear2 = nn.Linear(feedforward, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)

    def forward(self, x: Tensor, padding: Tensor | None = None, outputs: int | None = None) -> Tensor:
        """x (B, L, d), padding (B, L) bool (True: ignored as a key) -> (B, L, d); with ``outputs`` only
        the first ``outputs`` tokens are computed, (B, outputs, d), each still attending to all L."""
        normed = self.norm1(x)
        if outputs is None:
            x = x + self.dropout1(attention(self.self_attn, normed, padding=padding))
        else:
            x = x[:, :outputs] + self.dropout1(attention(self.self_attn, normed[:, :outputs], normed, padding))
        return x + self.dropout2(self.linear2(self.dropout(F.gelu(self.linear1(self.norm2(x))))))


class Encoder(nn.Module):
    """A stack of ``EncoderLayer``: ``nn.TransformerEncoder``'s ``layers.N...`` names, no final norm."""

    def __init__(self, d_model: int, heads: int, layers: int, feedforward: int, dropout: float) -> None:
        super().__init__()
        # one layer copied, as nn.TransformerEncoder does: the same initial weights from the same seed
        layer = EncoderLayer(d_model, heads, feedforward, dropout)
        self.layers = nn.ModuleList(copy.deepcopy(layer) for _ in range(layers))

    def forward(self, x: Tensor, padding: Tensor | None = None, outputs: int | None = None) -> Tensor:
        """x (B, L, d), padding (B, L) bool -> (B, L, d), or (B, outputs, d): the first ``outputs``
        tokens alone, when only they are read (the last layer then computes no other token)."""
        last = len(self.layers) - 1
        for index, layer in enumerate(self.layers):
            x = layer(x, padding, outputs if index == last else None)
        return x


def encoder(d_model: int, heads: int, layers: int, feedforward: int, dropout: float) -> Encoder:
    """Pre-norm Transformer encoder, batch first."""
    return Encoder(d_model, heads, layers, feedforward, dropout)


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

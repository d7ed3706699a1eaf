"""The noise predictor eps_theta(e_k, k, gi) of the endpoint diffusion (DESIGN, item 2).

A residual MLP over the 2-D noisy endpoint. The condition is the step embedding and the guidance
``gi`` together (the "context"); every residual block reads it, either concatenated to the block's
input (``"concat"``) or as a feature-wise affine modulation (``"film"``, Perez et al. 2018).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from ded.models.diffusion.scene import OnScene, SceneAttention, SceneNeighbours

CONDITIONINGS = ("concat", "film")


def sinusoidal_embedding(k: Tensor, dim: int, max_period: float = 10_000.0) -> Tensor:
    """Sinusoidal embedding of integer steps (Vaswani et al. 2017, as used by Ho et al. 2020).

    k (...) int64 -> (..., dim): ``[sin(k w_i), cos(k w_i)]`` with ``w_i = max_period^(-i / (dim/2))``.
    """
    if dim % 2:
        raise ValueError(f"the step embedding width must be even, got {dim}")
    half = dim // 2
    frequencies = torch.exp(
        -math.log(max_period) * torch.arange(half, dtype=torch.float32, device=k.device) / half
    )  # (half,)
    angles = k.to(torch.float32)[..., None] * frequencies  # (..., half)
    return torch.cat([angles.sin(), angles.cos()], dim=-1)  # (..., dim)


class ResidualBlock(nn.Module):
    """Pre-norm residual MLP block, ``h + W2 SiLU(cond(W1 SiLU(LN h), context))``."""

    def __init__(self, hidden: int, context_dim: int, conditioning: str) -> None:
        """Args:
        hidden: width of the block's input and output.
        context_dim: width of the context (step embedding + guidance).
        conditioning: ``"concat"`` or ``"film"``.
        """
        super().__init__()
        _check_conditioning(conditioning)
        self.conditioning = conditioning
        self.norm = nn.LayerNorm(hidden)
        if conditioning == "concat":
            self.fc1 = nn.Linear(hidden + context_dim, hidden)
        else:
            self.fc1 = nn.Linear(hidden, hidden)
            self.film = nn.Linear(context_dim, 2 * hidden)
        self.fc2 = nn.Linear(hidden, hidden)

    def forward(self, h: Tensor, context: Tensor) -> Tensor:
        """h (..., hidden), context (..., context_dim) -> (..., hidden); context broadcasts against h."""
        return self.modulated(h, self.context_terms(context))

    def context_linear(self) -> tuple[Tensor, Tensor]:
        """The weight (out, context_dim) and bias of the block's linear map of the context: its terms
        are ``F.linear(context, *context_linear())``, (..., hidden) for concat, (..., 2 hidden) for FiLM."""
        if self.conditioning == "concat":
            hidden = self.norm.normalized_shape[0]
            return self.fc1.weight[:, hidden:], self.fc1.bias
        return self.film.weight, self.film.bias

    def context_terms(self, context: Tensor) -> Tensor:
        """The block's linear terms in the context alone (bias included). Computed once per condition,
        they are shared by every sample of it."""
        return F.linear(context, *self.context_linear())

    def modulated(self, h: Tensor, terms: Tensor) -> Tensor:
        """The block given its context terms (``context_terms``), which broadcast against h."""
        x = F.silu(self.norm(h))
        if self.conditioning == "concat":
            x = F.linear(x, self.fc1.weight[:, : x.shape[-1]]) + terms
        else:
            scale, shift = terms.chunk(2, dim=-1)  # (..., hidden) each
            x = torch.addcmul(shift, self.fc1(x), 1 + scale)  # fc1(x) (1 + scale) + shift
        return h + self.fc2(F.silu(x))


class Denoiser(nn.Module):
    """eps_theta(e_k, k, cond): the noise in a noisy 2-D endpoint, given its step and guidance."""

    def __init__(
        self,
        cond_dim: int,
        hidden: int = 128,
        depth: int = 3,
        conditioning: str = "film",
        step_embedding: int = 64,
        point_dim: int = 2,
        scene_attention: bool = False,
        scene_heads: int = 2,
        scene_width: int = 16,
    ) -> None:
        """Args:
        cond_dim: width C of the guidance ``cond`` (``gi_n``).
        hidden: width of the residual MLP.
        depth: number of residual blocks.
        conditioning: ``"concat"`` or ``"film"``; anything else raises ValueError.
        step_embedding: width of the sinusoidal step embedding (even); a two-layer SiLU MLP maps
            it to the same width before it joins the context.
        point_dim: dimension of the diffused point (2: lateral x, longitudinal y).
        scene_attention: after each residual block, attention across the scene's agents within each draw
            (``ded.models.diffusion.scene``); the denoiser then needs the scene's neighbours at every call.
        scene_heads, scene_width: that attention's heads and the width of its queries, keys and values.
        """
        super().__init__()
        _check_conditioning(conditioning)
        if depth < 1:
            raise ValueError(f"the denoiser needs at least one residual block, got depth={depth}")
        self.step_embedding = step_embedding
        self.step_mlp = nn.Sequential(
            nn.Linear(step_embedding, step_embedding),
            nn.SiLU(),
            nn.Linear(step_embedding, step_embedding),
        )
        context_dim = step_embedding + cond_dim
        self.input = nn.Linear(point_dim, hidden)
        self.blocks = nn.ModuleList(
            ResidualBlock(hidden, context_dim, conditioning) for _ in range(depth)
        )
        self.scene_blocks = nn.ModuleList(
            SceneAttention(hidden, scene_heads, width=scene_width) for _ in range(depth)
        ) if scene_attention else None
        self.output_norm = nn.LayerNorm(hidden)
        self.output = nn.Linear(hidden, point_dim)
        # Zero-initialised last layer: the untrained model predicts eps = 0 and starts training
        # from the identity residual path, as in lucidrains' and guided-diffusion's U-Nets.
        nn.init.zeros_(self.output.weight)
        nn.init.zeros_(self.output.bias)

    def forward(self, e_k: Tensor, k: Tensor, cond: Tensor, cache: dict | None = None,
                scene: SceneNeighbours | None = None) -> Tensor:
        """e_k (..., 2) noisy endpoint, k (...) int64 step index, cond (..., C) -> eps (..., 2).

        The leading shapes broadcast against each other: the samplers pass one scalar ``k`` and
        ``cond`` as (A, 1, C) for (A, M, 2) samples, so that the step embedding and each block's
        conditioning terms are computed once per agent and step, not once per sample (the same
        numbers, a fraction of the work). The context is [step embedding, cond], so each block's
        context terms split into a step part and a cond part; with a ``cache`` (a dict, empty at a
        sampling run's first step: ``conditioned``) the cond part is computed once and reused, so
        that a sampler pays for it once, not at each of its S steps. A denoiser with scene attention
        takes ``scene``, the neighbours of the A agents on the leading axis of e_k (A, *S, 2).
        """
        if (self.scene_blocks is None) != (scene is None):
            raise ValueError("a denoiser with scene attention needs the scene's neighbours, and only it takes them")
        e = self.step_embedding
        linears = [block.context_linear() for block in self.blocks]
        fixed = None if cache is None else cache.get("cond_terms")
        if fixed is None:
            cond = cond.to(e_k.dtype)
            fixed = [F.linear(cond, weight[:, e:], bias) for weight, bias in linears]  # (..., out) per block
            if cache is not None:
                cache["cond_terms"] = fixed
        relations = None if cache is None or scene is None else cache.get("scene_relations")
        if scene is not None and relations is None:
            relations = [block.relation_terms(scene) for block in self.scene_blocks]  # (A, J, 2W) per block
            if cache is not None:
                cache["scene_relations"] = relations
        step = self.step_mlp(sinusoidal_embedding(k, e).to(e_k.dtype))  # (k..., E)
        h = self.input(e_k)  # (..., hidden)
        for index, (block, (weight, _), terms) in enumerate(zip(self.blocks, linears, fixed, strict=True)):
            h = block.modulated(h, terms + F.linear(step, weight[:, :e]))
            if scene is not None:
                h = self.scene_blocks[index](h, scene, relations[index])
        return self.output(F.silu(self.output_norm(h)))  # (..., 2)

    def on_scene(self, scene: SceneNeighbours) -> OnScene:
        """This denoiser bound to one scene's neighbours, for the samplers."""
        return OnScene(self, scene)

    def conditioned(self, cond: Tensor) -> Callable[[Tensor, Tensor], Tensor]:
        """``eps_theta(., ., cond)`` as a function of (e_k, k) for one sampling run: each call goes
        through ``forward`` (hooks and FLOP counts see it), the terms of ``cond`` alone computed at
        the first call and reused at the others."""
        cache: dict = {}
        return lambda e_k, k: self(e_k, k, cond, cache=cache)


def _check_conditioning(conditioning: str) -> None:
    if conditioning not in CONDITIONINGS:
        raise ValueError(
            f"unknown conditioning {conditioning!r}; choose one of {', '.join(CONDITIONINGS)}"
        )

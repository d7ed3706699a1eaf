"""Attention across the agents of a scene inside the endpoint denoiser: one draw, one future of the scene.

With it, agent i's noise prediction at every step reads the noisy endpoints of its neighbours' draw of
the same index m (their hidden states at that step), so that the M draws of a scene are M joint
futures of all its agents, not M independent draws per agent (``ded-joint``'s scene-consistent
sampling). In training every agent of a scene is noised to the same step, as in sampling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn


@dataclass
class SceneNeighbours:
    """Which of A flattened agents each agent attends to: only agents of its own scene, inside its window.

    ``index`` rows into the same A agents; ``relation`` the neighbour's anchor position and velocity
    relative to the agent's, scaled; ``scene`` the scene of each agent, ``num_scenes`` how many.
    """

    index: Tensor  # (A, J) int64
    valid: Tensor  # (A, J) bool
    relation: Tensor  # (A, J, 4) scaled (dx, dy, dvx, dvy), j - i
    scene: Tensor  # (A,) int64
    num_scenes: int

    def __len__(self) -> int:
        return self.index.shape[0]


class SceneAttention(nn.Module):
    """A pre-norm residual block: each agent's hidden states (one per draw) attend to its neighbours' states
    of the same draw, their relation added to keys and values; the output projection starts at zero,
    so that a fresh block is the identity (the denoiser without it).

    Args:
        hidden: width of the states.
        heads: attention heads (dividing ``width``).
        relation_dim: numbers per neighbour relation.
        width: width of the queries, keys and values (the attention runs for every draw of every
            agent and neighbour at each step: narrower than the states, it costs a fraction of them).
    """

    def __init__(self, hidden: int, heads: int = 4, relation_dim: int = 4, width: int | None = None) -> None:
        super().__init__()
        width = hidden if width is None else width
        if width % heads:
            raise ValueError(f"scene attention: width ({width}) must be divisible by heads ({heads})")
        self.heads = heads
        self.norm = nn.LayerNorm(hidden)
        self.query = nn.Linear(hidden, width)
        self.key_value = nn.Linear(hidden, 2 * width)
        self.relation = nn.Sequential(nn.Linear(relation_dim, width), nn.SiLU(), nn.Linear(width, 2 * width))
        self.out = nn.Linear(width, hidden)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def relation_terms(self, scene: SceneNeighbours) -> Tensor:
        """The relations' part of the keys and values (A, J, 2W): one per scene, shared by every draw and step."""
        return self.relation(scene.relation)

    def forward(self, h: Tensor, scene: SceneNeighbours, relation: Tensor | None = None) -> Tensor:
        """h (A, *S, H) states (S: the draw axes, (M,) in sampling, () in training) -> (A, *S, H); ``relation``
        the block's ``relation_terms`` where a sampler computed them once."""
        a, j = scene.index.shape
        draws = h.shape[1:-1]
        x = self.norm(h)
        q = self.query(x)  # (A, *S, W)
        relation = self.relation_terms(scene) if relation is None else relation
        widen = (a, j, *([1] * len(draws)), -1)
        kv = self.key_value(x)[scene.index] + relation.reshape(widen)  # (A, J, *S, 2W)
        k, v = kv.chunk(2, dim=-1)
        heads, width = self.heads, q.shape[-1] // self.heads
        split = lambda t: t.reshape(*t.shape[:-1], heads, width)  # noqa: E731
        scores = (split(q)[:, None] * split(k)).sum(-1) / math.sqrt(width)  # (A, J, *S, heads)
        valid = scene.valid.reshape(a, j, *([1] * (len(draws) + 1)))
        has = scene.valid.any(dim=1).reshape(a, *([1] * (len(draws) + 1)))  # (A, 1.., 1)
        scores = scores.masked_fill(~valid, -math.inf).masked_fill(~has[:, None], 0.0)
        weights = torch.softmax(scores, dim=1)  # over the neighbours
        attended = (weights[..., None] * split(v)).sum(dim=1).flatten(-2)  # (A, *S, W)
        return h + torch.where(has, self.out(attended), torch.zeros_like(h))


class OnScene:
    """A denoiser bound to one scene's neighbours, called as the samplers call a denoiser (``__call__``
    and ``conditioned``)."""

    def __init__(self, denoiser: nn.Module, scene: SceneNeighbours) -> None:
        self.denoiser, self.scene = denoiser, scene

    def __call__(self, e_k: Tensor, k: Tensor, cond: Tensor) -> Tensor:
        return self.denoiser(e_k, k, cond, scene=self.scene)

    def conditioned(self, cond: Tensor):
        cache: dict = {}
        return lambda e_k, k: self.denoiser(e_k, k, cond, cache=cache, scene=self.scene)

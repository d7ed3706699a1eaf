"""What DED's public inference steps pass between them (``DED.encode`` -> ``candidates`` -> ``decode``)."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from ded.models.diffusion import GaussianKDE
from ded.models.noise import KeyedNoise


@dataclass
class AgentInputs:
    """The per-agent inputs of the heads, flattened over the selected agents (A of them)."""

    features: Tensor  # (A, 16, 7) scaled history features
    valid: Tensor  # (A, 16) bool
    velocity: Tensor  # (A, 2) last-step velocity, m/s
    guidance: Tensor  # (A, G) gi
    noise: KeyedNoise | None = None  # the agents' keyed sampling noise (inference), else the global generator
    context: Tensor | None = None  # (A, C) road context (`ded-ahead`), None for the paper's model

    def subset(self, rows: Tensor, detach: bool = True) -> AgentInputs:
        """The agents at ``rows`` (A,) bool alone, detached from the graph unless ``detach`` is False."""
        keep = (lambda x: x[rows].detach()) if detach else (lambda x: x[rows])  # noqa: E731
        return AgentInputs(keep(self.features), self.valid[rows], keep(self.velocity), keep(self.guidance),
                           context=None if self.context is None else keep(self.context))


@dataclass
class CalibrationView:
    """EP's endpoints (A, K, 2) m and logits (A, K), their NLL (A, K) under ED's kernel density of its M
    samples (A, M, 2) m, and that density (in each agent's frame: relative to its position at the anchor)."""

    endpoints: Tensor
    logits: Tensor
    nll: Tensor
    samples: Tensor
    density: GaussianKDE


@dataclass
class Candidates:
    """Endpoint candidates of each agent with their calibrated probabilities."""

    endpoints: Tensor  # (A, K, 2) m relative to the agent
    probs: Tensor  # (A, K)
    best: Tensor  # (A,) index of the most likely candidate (largest probability)

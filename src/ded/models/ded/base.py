"""DED on a base model (``DEDConfig.base``, issue 33): the network learns the residual of a fitted model's path.

Ours, not in the paper. With ``base: idm`` (the whole scene rolled forward by the fitted Intelligent
Driver Model, ``ded.models.baselines.idm``), ``base: gbt`` (the trees) or ``base: gbt-scene`` (the
trees reading the scene: the leader's features and, for two rounds, its predicted future), the base's most likely path of
every agent, relative to the agent's anchor position, takes constant velocity's place in DED:

- EP's proposals and ED's samples are endpoints standardised as their residual from the base's
  endpoint (the paper's: from constant velocity's), so a fresh EP proposes near the base's endpoint;
- TP's prior path is the base's path bent to the candidate endpoint,
  ``p(t) = b(t) + (e - b(T)) (t / T)^2`` (``anchored``), or the base's path alone (``cv``);
- TP's endpoint token reads ``e - b(T)``.

The base is fitted once, before the network's first step, on the train partition (its rules and its
spread on val, as `ded train --model idm|gbt` fits it), with its preset's settings (the config
defaults), and its buffers travel in the checkpoint. It runs outside autograd; its path is an input.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ded.data.batch import Batch
from ded.models.base import TrajectoryModel
from ded.models.baselines.gbt import GBTConfig, GradientBoostedTrees
from ded.models.baselines.idm import IDMConfig, IDMRollout
from ded.units import HORIZON_S

SCENE_TREES = {"leader_features": True, "scene_rounds": 2}  # ``base: gbt-scene``: the bench's `gbt-scene` row's


def build_base(name: str) -> TrajectoryModel | None:
    """The unfitted base model of ``DEDConfig.base`` (None for ``none``)."""
    if name == "none":
        return None
    if name == "idm":
        return IDMRollout(IDMConfig())
    if name == "gbt":
        return GradientBoostedTrees(GBTConfig())
    if name == "gbt-scene":
        return GradientBoostedTrees(GBTConfig(**SCENE_TREES))
    raise ValueError(f"unknown base {name!r}")


@torch.no_grad()
def base_paths(base: TrajectoryModel, batch: Batch) -> Tensor:
    """(B, N, 25, 2) the base's most likely path of every agent, m relative to its anchor position
    (zeros where no agent is), on the batch's device."""
    device = batch.history.device
    prediction = base.forward(batch.to("cpu") if device.type != "cpu" else batch)
    return prediction.most_likely().to(device=device, dtype=batch.history.dtype)


def reference_velocity(base_path: Tensor) -> Tensor:
    """(A, 25, 2) a base's paths -> (A, 2) the velocity that arrives at their endpoints in 5 s: what the
    endpoint standardiser measures residuals from (``ResidualStandardiser``'s constant velocity)."""
    return base_path[:, -1] / HORIZON_S


__all__ = ["base_paths", "build_base", "reference_velocity"]

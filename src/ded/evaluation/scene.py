"""Scene consistency: whether the predicted futures of a scene fit together (PROTOCOL section 4, docs/scene-metrics.md).

Each agent is drawn as its footprint at every future step (0.2 .. 5 s): an axis-aligned box of the
vehicle's length along the road and its width across it. In NGSIM's convention ``Local_Y`` is the
front bumper, so the box is ``[y - length, y]`` along and ``[x - width / 2, x + width / 2]`` across;
recordings whose position is the vehicle's centre (highD, generic tracks files) get
``[y - length / 2, y + length / 2]``. Two boxes *meet* when both intervals overlap by more than zero
(touching is not an overlap). An agent *overlaps* when its box meets another predicted agent's box at
the same step, within the 5 s.

Counted, over the scored agents (targets of the partition) of the scenes looked at, against every
predicted agent of the same scene (``predicted``: every agent with a full history in ``ded evaluate``'s
scene anchors, every agent of the file in ``ded score``):

- ``overlap_agents``: the share of scored agents whose most likely future overlaps; ``overlap_agent_steps``
  the share of their (agent, step) pairs that do;
- ``recorded_overlap_agents`` / ``recorded_overlap_agent_steps``: the same for the recorded futures of the
  same agents among the same predicted agents, at the steps where each is recorded;
- models with K > 1 modes, scene sample k being every predicted agent's mode k:
  ``sampled_scene_overlap``, the share of (scene, k) scene futures in which any two predicted agents
  meet; ``joint_min_ade_m`` / ``joint_min_fde_m``, per scene the smallest over k of the scored agents'
  summed ADE (FDE), summed over scenes and divided by the scored agents (so it is comparable with, and
  never below, the per-agent ``marginal_min_ade_m`` / ``marginal_min_fde_m`` on the same agents).

Agents of unknown length or width (a file without ``v_Length`` / ``v_Width``) have no footprint: they are
neither counted nor obstacles, and their number is reported.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from ded.data.batch import CENTRE_LAYOUTS, Batch

FOOTPRINT_RULE = ("axis-aligned box, length along the road x width across it; the recorded position is the front "
                  "bumper (NGSIM: [y - length, y]) or, for highD and tracks files, the centre")


def front_bumper_recordings(recordings: Sequence[dict]) -> list[bool]:
    """Per recording of a cache's meta, whether its position is the front bumper (NGSIM's convention)."""
    return [r.get("layout", "ngsim") not in CENTRE_LAYOUTS for r in recordings]


def overlapping(points: Tensor, valid: Tensor, length: Tensor, width: Tensor, front_bumper: bool) -> Tensor:
    """(..., N, S) bool: whether agent i's footprint meets another agent's at step s.

    points (..., N, S, 2) (x lateral, y longitudinal) in one frame, m; valid (..., N, S) bool (an agent is
    nowhere where it is False); length, width (N,) m. Pairwise over the N agents, vectorised:
    O(N^2 S) per leading index (a 150-agent scene at K = 6 is 3.4 M pairs).
    """
    x, y = points[..., 0], points[..., 1]  # (..., N, S)
    back = length if front_bumper else length / 2  # (N,) m behind the position
    ahead = torch.zeros_like(length) if front_bumper else length / 2
    low, high = y - back[:, None], y + ahead[:, None]  # (..., N, S)
    along = (low[..., :, None, :] < high[..., None, :, :]) & (low[..., None, :, :] < high[..., :, None, :])  # (..., N, N, S)
    reach = (width[:, None] + width[None, :])[..., None] / 2  # (N, N, 1)
    across = (x[..., :, None, :] - x[..., None, :, :]).abs() < reach
    both = valid[..., :, None, :] & valid[..., None, :, :]
    n = points.shape[-3]
    other = ~torch.eye(n, dtype=torch.bool, device=points.device)[..., None]  # (N, N, 1)
    return (along & across & both & other).any(dim=-2)


class SceneConsistency:
    """Sums of the scene metrics (module docstring) over the scenes given to ``update``.

    Args:
        front_bumper: per recording index, whether its position is the front bumper (``front_bumper_recordings``).
    """

    def __init__(self, front_bumper: Sequence[bool]) -> None:
        self.front_bumper = list(front_bumper)
        self.scenes = 0
        self.agents = self.agents_overlapping = self.agent_steps = self.steps_overlapping = 0
        self.recorded_agents_overlapping = self.recorded_steps = self.recorded_steps_overlapping = 0
        self.without_size = 0
        self.k = 0
        self.samples = self.samples_overlapping = 0
        self.joint_ade = self.joint_fde = self.marginal_ade = self.marginal_fde = 0.0
        self.joint_agents = 0

    def update(self, batch: Batch, trajectories: Tensor, probs: Tensor, predicted: Tensor, scored: Tensor) -> None:
        """Add the scenes of ``batch``: trajectories (B, N, K, 25, 2) agent-relative, m; probs (B, N, K);
        ``predicted`` (B, N) the agents whose predictions count; ``scored`` (B, N) the agents counted (targets,
        a subset of ``predicted``)."""
        lengths, widths = batch.lengths(), batch.widths()  # (B, N) m, NaN unknown
        sized = lengths.isfinite() & widths.isfinite()
        self.k = max(self.k, trajectories.shape[2])
        for b in torch.nonzero((scored & predicted).any(dim=1)).flatten().tolist():
            self.without_size += int((scored[b] & predicted[b] & ~sized[b]).sum())
            agents = torch.nonzero(predicted[b] & sized[b]).flatten()
            counted = scored[b, agents]  # (n,) bool
            if not counted.any():
                continue
            self._scene(batch, b, agents, counted, trajectories[b, agents].double(), probs[b, agents],
                        lengths[b, agents].double(), widths[b, agents].double())

    def _scene(self, batch: Batch, b: int, agents: Tensor, counted: Tensor, modes: Tensor, probs: Tensor,
               length: Tensor, width: Tensor) -> None:
        front = self.front_bumper[int(batch.recording[b])]
        anchor = batch.position[b, agents].double()[:, None, None, :]  # (n, 1, 1, 2) relative to the scene origin
        modes = modes + anchor  # (n, K, 25, 2) in the scene's frame
        steps = modes.shape[2]
        best = modes[torch.arange(len(agents)), probs.argmax(dim=-1)]  # (n, 25, 2)
        everywhere = torch.ones(best.shape[:2], dtype=torch.bool)
        predicted = overlapping(best, everywhere, length, width, front)[counted]  # (c, 25)
        future_valid = batch.future_valid[b, agents]  # (n, 25)
        recorded_points = batch.future[b, agents].double() + anchor[:, 0]  # (n, 25, 2)
        recorded = overlapping(recorded_points, future_valid, length, width, front)[counted]
        self.scenes += 1
        self.agents += int(counted.sum())
        self.agents_overlapping += int(predicted.any(dim=-1).sum())
        self.agent_steps += int(counted.sum()) * steps
        self.steps_overlapping += int(predicted.sum())
        self.recorded_agents_overlapping += int(recorded.any(dim=-1).sum())
        self.recorded_steps += int(future_valid[counted].sum())
        self.recorded_steps_overlapping += int(recorded.sum())
        k = modes.shape[1]
        if k < 2:
            return
        samples = overlapping(modes.transpose(0, 1), everywhere.expand(k, -1, -1), length, width, front)  # (K, n, 25)
        self.samples += k
        self.samples_overlapping += int(samples.flatten(1).any(dim=1).sum())
        full = counted & future_valid.all(dim=-1)  # joint errors need the whole recorded future
        if full.any():
            error = (modes[full] - recorded_points[full][:, None]).norm(dim=-1)  # (t, K, 25) m
            ade, fde = error.mean(dim=-1), error[..., -1]  # (t, K)
            self.joint_ade += float(ade.sum(dim=0).min())
            self.joint_fde += float(fde.sum(dim=0).min())
            self.marginal_ade += float(ade.min(dim=1).values.sum())
            self.marginal_fde += float(fde.min(dim=1).values.sum())
            self.joint_agents += int(full.sum())

    def compute(self) -> dict[str, Any]:
        """The metrics (module docstring) as a JSON-ready dict; shares are None where nothing was counted."""
        def share(part: float, whole: float) -> float | None:
            return part / whole if whole else None

        joint = self.k >= 2 and self.joint_agents > 0
        return {
            "footprint": FOOTPRINT_RULE,
            "scenes": self.scenes,
            "agents": self.agents,
            "agents_without_size": self.without_size,
            "overlap_agents": share(self.agents_overlapping, self.agents),
            "overlap_agent_steps": share(self.steps_overlapping, self.agent_steps),
            "recorded_overlap_agents": share(self.recorded_agents_overlapping, self.agents),
            "recorded_overlap_agent_steps": share(self.recorded_steps_overlapping, self.recorded_steps),
            "k": self.k,
            "sampled_scene_overlap": share(self.samples_overlapping, self.samples) if self.k >= 2 else None,
            "joint_min_ade_m": self.joint_ade / self.joint_agents if joint else None,
            "joint_min_fde_m": self.joint_fde / self.joint_agents if joint else None,
            "marginal_min_ade_m": self.marginal_ade / self.joint_agents if joint else None,
            "marginal_min_fde_m": self.marginal_fde / self.joint_agents if joint else None,
        }


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{100 * value:.2f} %"


def format_scene(scene: dict | None) -> list[str]:
    """The printed lines of a result's scene metrics (none where the result has none)."""
    if not scene or not scene.get("agents"):
        return [] if not scene else [f"scene consistency: n/a ({scene.get('agents_without_size', 0):,} scored agents "
                                     "without a length and width)"]
    lines = [f"scene consistency ({scene['agents']:,} agents in {scene['scenes']:,} scenes): most likely futures "
             f"overlap for {_percent(scene['overlap_agents'])} of agents, {_percent(scene['overlap_agent_steps'])} "
             f"of agent-steps | recorded futures {_percent(scene['recorded_overlap_agents'])}, "
             f"{_percent(scene['recorded_overlap_agent_steps'])}"]
    if scene.get("sampled_scene_overlap") is not None:
        joint = ""
        if scene.get("joint_min_ade_m") is not None:
            joint = (f" | joint minADE@{scene['k']} {scene['joint_min_ade_m']:.2f} m, minFDE@{scene['k']} "
                     f"{scene['joint_min_fde_m']:.2f} m (per agent {scene['marginal_min_ade_m']:.2f}, "
                     f"{scene['marginal_min_fde_m']:.2f} m)")
        lines.append(f"scene samples (mode k of every agent): {_percent(scene['sampled_scene_overlap'])} of the "
                     f"{scene['k']} x {scene['scenes']:,} scene futures overlap" + joint)
    return lines


__all__ = ["CENTRE_LAYOUTS", "FOOTPRINT_RULE", "SceneConsistency", "format_scene", "front_bumper_recordings",
           "overlapping"]

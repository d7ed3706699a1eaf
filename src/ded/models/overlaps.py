"""Most likely scene futures that fit together: the footprints of a scene's most likely futures pushed
apart where they meet (issue 33; docs/joint.md, "Overlaps resolved").

Each agent's most likely future is a path of Gaussians (the model's ``sigma`` per step); the recorded
futures never overlap (PROTOCOL section 4's footprint rule: an axis-aligned box of the vehicle's
length along the road, NGSIM's front bumper at the position, and its width across). Where two
agents' boxes meet at a step, the pair is moved apart, shared between the two in proportion to
their variances, each to its nearer side, along the road or across it, whichever costs less under
the two Gaussians: the most probable pair of positions at that step that do not meet (the maximum
of the two independent Gaussians over the four half-planes that part them). Keeping each lane's
order instead (the pair's arrangement at 0.2 s deciding the way apart, so that a follower never
ends through its leader) was tried and scored worse on val (docs/joint.md). Every meeting pair of
every step is moved at once, up to ``iterations`` times until none of them meets; each of ``ROUNDS``
rounds then looks again over every pair for meetings the moves made, the pairs met before kept in. Steps are treated independently; agents without a length or width are
neither moved nor obstacles.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ded.data.batch import Batch
from ded.models.base import Prediction

MARGIN_M = 0.05  # how far past touching a resolved pair is left, m
ITERATIONS = 24  # moves of the meeting pairs per round
ROUNDS = 8  # looks for new meetings that the moves made
RESOLVE_MODES = ("most-likely", "all")  # which futures resolve_scene_overlaps moves apart (joint.resolve_modes)


def resolve_overlaps(points: Tensor, sigma: Tensor, valid: Tensor, length: Tensor, width: Tensor,
                     front_bumper: bool = True, iterations: int = ITERATIONS,
                     margin: float = MARGIN_M, pairable: Tensor | None = None,
                     rounds: int = ROUNDS) -> tuple[Tensor, int]:
    """The most likely future ``points`` (n, S, 2) of one scene's agents (x across, y along the road, one
    frame, m) with their meetings resolved; returns them and how many (pair, step) meetings were left.

    sigma (n, S, 2) the standard deviations of those points, m (> 0); valid (n,) bool the agents that
    take part (a length and width known); length, width (n,) m; ``front_bumper``: the position is the
    front bumper (NGSIM), else the centre (highD, tracks files).

    The meetings are found over every pair (O(n^2 S), once per round); the pairs that meet are then
    moved on their own until they part, and a new round looks for meetings the moves made.
    """
    points = points.clone()
    if points.shape[0] < 2 or int(valid.sum()) < 2:
        return points, 0
    variance = sigma.to(points.dtype).clamp_min(1e-3) ** 2  # (n, S, 2)
    half = length / 2  # (n,)
    behind = half if front_bumper else torch.zeros_like(half)  # how far the box's centre is behind the position
    n = points.shape[0]
    pairs = torch.zeros(0, dtype=torch.long, device=points.device)  # i * n + j of every pair that has met
    for _ in range(rounds):
        first, second = _meeting_pairs(points, valid, half, behind, width, pairable=pairable)
        if first.numel() == 0:
            return points, 0
        # the pairs met in earlier rounds stay in: parted once, they must stay parted while others move
        pairs = torch.unique(torch.cat([pairs, first * n + second]))
        first, second = pairs // n, pairs % n
        sizes = [torch.stack([x[first], x[second]], dim=1) for x in (length, width, behind)]  # (P, 2) each
        var_first, var_second = variance[first], variance[second]  # (P, S, 2)
        var_y = var_first[..., 1] + var_second[..., 1]  # (P, S)
        var_x = var_first[..., 0] + var_second[..., 0]
        # the first agent's share of a move, per axis (P, S, 2); the second's is the rest
        shares = torch.stack([var_first[..., 0] / var_x, var_first[..., 1] / var_y], dim=-1)
        for _ in range(iterations):
            a = points[first]  # (P, S, 2)
            along, across, dy, dx = box_overlaps(a, points[second], *sizes)  # dy > 0: the first's centre ahead
            meeting = (along > 0) & (across > 0)
            if not bool(meeting.any()):
                break
            gap_y, gap_x = along + margin, across + margin
            by_along = gap_y ** 2 / var_y <= gap_x ** 2 / var_x  # the cheaper way apart under the two Gaussians
            sign_y = torch.where(dy >= 0, 1.0, -1.0).to(points.dtype)  # each to its nearer side (level: first ahead)
            sign_x = torch.where(dx >= 0, 1.0, -1.0).to(points.dtype)
            move = torch.zeros_like(a)  # the first agent's move; the second's is the rest of the gap, opposite
            move[..., 1] = torch.where(meeting & by_along, sign_y * gap_y, 0.0)
            move[..., 0] = torch.where(meeting & ~by_along, sign_x * gap_x, 0.0)
            points.index_add_(0, first, move * shares)
            points.index_add_(0, second, -move * (1 - shares))
    first, _ = _meeting_pairs(points, valid, half, behind, width, count_steps=True, pairable=pairable)
    return points, int(first.numel())


def _meeting_pairs(points: Tensor, valid: Tensor, half: Tensor, behind: Tensor, width: Tensor,
                   count_steps: bool = False, pairable: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """The pairs (i < j) whose boxes meet at some step, as two index tensors (with ``count_steps``, one
    entry per meeting (pair, step) instead). Only the pairs whose whole paths' boxes meet are looked at
    step by step (on a highway, an agent's lane neighbours within its 5 s of travel)."""
    n = points.shape[0]
    x, y = points[..., 0], points[..., 1] - behind[:, None]  # (n, S): box centres
    low_y, high_y = y.amin(dim=1) - half, y.amax(dim=1) + half  # (n,) the path's box
    reach_x = width / 2
    low_x, high_x = x.amin(dim=1) - reach_x, x.amax(dim=1) + reach_x
    near = ((low_y[:, None] < high_y[None, :]) & (low_y[None, :] < high_y[:, None])
            & (low_x[:, None] < high_x[None, :]) & (low_x[None, :] < high_x[:, None]))
    near &= torch.ones(n, n, dtype=torch.bool, device=points.device).triu(1) & valid[:, None] & valid[None, :]
    if pairable is not None:
        near &= pairable
    first, second = torch.nonzero(near, as_tuple=True)
    sizes = [torch.stack([v[first], v[second]], dim=1) for v in (2 * half, width, behind)]  # (P, 2) each
    along, across, _, _ = box_overlaps(points[first], points[second], *sizes)
    meeting = (along > 0) & (across > 0)
    if count_steps:
        rows = torch.nonzero(meeting, as_tuple=True)[0]
        return first[rows], second[rows]
    rows = meeting.any(dim=1)
    return first[rows], second[rows]


def box_overlaps(first: Tensor, second: Tensor, length: Tensor, width: Tensor, behind: Tensor
                 ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The footprint rule for P pairs at each step: how far the two boxes overlap along the road and across
    it (P, S) m (both > 0: they meet), and the first's box centre minus the second's along and across (P, S).

    first, second (P, S, 2) the two agents' points (x across, y along the road, one frame, m); length,
    width, behind (P, 2) the two agents' lengths, widths and how far each box's centre is behind its
    position (half the length for NGSIM's front bumper, 0 for a centre), m.
    """
    dy = (first[..., 1] - behind[:, :1]) - (second[..., 1] - behind[:, 1:])
    dx = first[..., 0] - second[..., 0]
    along = (length.sum(dim=1, keepdim=True) / 2) - dy.abs()
    across = (width.sum(dim=1, keepdim=True) / 2) - dx.abs()
    return along, across, dy, dx


def overlap_depth(first: Tensor, second: Tensor, length: Tensor, width: Tensor, behind: Tensor) -> Tensor:
    """How far each of P pairs of footprints overlaps at each step (P, S), m: the shorter of the two ways
    apart, along the road or across it (0 where the boxes do not meet); differentiable in the points.

    first, second (P, S, 2) the two agents' points (x across, y along the road, one frame, m); length,
    width, behind (P, 2) the two agents' lengths, widths and how far each box's centre is behind its
    position (half the length for NGSIM's front bumper, 0 for a centre), m. The footprint rule is
    ``box_overlaps``'.
    """
    along, across, _, _ = box_overlaps(first, second, length, width, behind)
    return torch.minimum(along, across).clamp_min(0.0)


def resolve_scene_overlaps(prediction: Prediction, batch: Batch, agents: Tensor,
                           modes: str = "most-likely") -> tuple[Prediction, int]:
    """``prediction`` (B, N, ...) with the futures of ``agents`` (B, N) bool resolved per scene
    (``resolve_overlaps``): with ``modes`` "most-likely" each agent's most likely mode against the others'
    most likely; with "all" every scene sample k (mode k of every agent) against the others' mode k and,
    at once, the most likely modes against each other as well (one projection of all K N paths over
    both kinds of pair, so that neither undoes the other); the spreads and the probabilities unchanged
    (with "most-likely" the other modes too); each scene's positions the front bumper, or the centre where
    ``batch.centre_positions`` says so. Returns it and the (pair, step) meetings left over every scene."""
    if modes not in RESOLVE_MODES:
        raise ValueError(f"modes must be one of {', '.join(RESOLVE_MODES)}, got {modes!r}")
    trajectories = prediction.trajectories.clone()
    best = prediction.most_likely_index()  # (B, N)
    lengths, widths = batch.lengths(), batch.widths()  # NaN unknown
    k = trajectories.shape[2]
    left = 0
    for b in torch.nonzero(agents.sum(dim=1) > 1).flatten().tolist():
        rows = torch.nonzero(agents[b]).flatten()
        n = rows.numel()
        offset = batch.position[b, rows].to(trajectories.dtype)[:, None, :]  # agent-relative -> the scene's frame
        length, width = lengths[b, rows].to(trajectories.dtype), widths[b, rows].to(trajectories.dtype)
        sized = length.isfinite() & width.isfinite()
        centre = batch.centre_positions is not None and bool(batch.centre_positions[b])
        if modes == "most-likely":
            mode = best[b, rows]
            points = trajectories[b, rows, mode] + offset  # (n, 25, 2)
            sigma = (prediction.sigma[b, rows, mode] if prediction.sigma is not None
                     else torch.ones_like(points))
            moved, remaining = resolve_overlaps(points, sigma, sized, length.nan_to_num(), width.nan_to_num(),
                                                front_bumper=not centre)
            trajectories[b, rows, mode] = moved - offset
        else:  # every sample at once, sample-major: row k * n + i is agent i's mode k
            points = (trajectories[b, rows] + offset[:, None]).transpose(0, 1).reshape(k * n, -1, 2)
            sigma = (prediction.sigma[b, rows].transpose(0, 1).reshape(k * n, -1, 2)
                     if prediction.sigma is not None else torch.ones_like(points))
            sample = torch.arange(k, device=points.device).repeat_interleave(n)  # (k n,)
            likeliest = (best[b, rows][None, :] == torch.arange(k, device=points.device)[:, None]).flatten()
            pairable = (sample[:, None] == sample[None, :]) | (likeliest[:, None] & likeliest[None, :])
            moved, remaining = resolve_overlaps(points, sigma, sized.repeat(k), length.nan_to_num().repeat(k),
                                                width.nan_to_num().repeat(k), front_bumper=not centre,
                                                pairable=pairable, rounds=ROUNDS * k)  # K times the paths
            trajectories[b, rows] = moved.reshape(k, n, -1, 2).transpose(0, 1) - offset[:, None]
        left += remaining
    return Prediction(trajectories, prediction.probs, prediction.sigma, prediction.rho), left


__all__ = ["ITERATIONS", "MARGIN_M", "RESOLVE_MODES", "box_overlaps", "overlap_depth", "resolve_overlaps", "resolve_scene_overlaps"]

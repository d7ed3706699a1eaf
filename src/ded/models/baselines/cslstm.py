"""CS-LSTM: LSTM encoder (64), convolutional social pooling over a 13 x 3 grid, LSTM decoder (128)
(Deo & Trivedi 2018; DESIGN, Baselines). One mode; with ``manoeuvres`` it is CS-LSTM(M): 3 lateral x 2
longitudinal manoeuvre classes, labelled from the future at training time only, and at test time
six modes (one per manoeuvre) whose probabilities are the classifier's, so that the most likely
mode is the most likely manoeuvre (no ground truth).

Manoeuvre labels (we have no future Lane_ID in a scene, so they are geometric; stated): lateral
left / right when the 5 s lateral displacement is beyond -+1.8 m (half a 12 ft lane), else keep;
longitudinal braking when the mean speed over the next 5 s is below 0.8 x that over the last 3 s.

The grid: 13 cells of 15 ft along the road (centred on the agent, |dy| < 97.5 ft) by 3 lanes
(left, own, right by Lane_ID). Where either agent's Lane_ID is unknown, the 3 columns are 12 ft
wide and centred on the agent (|dx| < 18 ft). As in V-LSTM here, the decoder's means are residuals
around constant velocity (stated in every result's model details).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ded.data.batch import Batch
from ded.data.road import check_road_context_switches, road_context, road_context_dim
from ded.models.base import LossTerms, Prediction, scatter_modes
from ded.models.baselines.lstm_gaussian import LSTMBaselineConfig, LSTMGaussianBaseline
from ded.models.features import scaled_features
from ded.models.recurrent import LSTM
from ded.units import FEET_TO_METRES, FUTURE_POINTS

CELL_LONGITUDINAL_M = 15.0 * FEET_TO_METRES
CELL_LATERAL_M = 12.0 * FEET_TO_METRES  # only where Lane_ID is unknown
GRID_ROWS, GRID_COLUMNS = 13, 3


@dataclass
class CSLSTMConfig(LSTMBaselineConfig):
    """CS-LSTM's sizes: encoder 64, decoder 128, 64 3x3 and 16 3x1 convolutions."""

    dynamics: int = 32  # the own-history encoding's projection
    conv1: int = 64
    conv2: int = 16
    manoeuvres: bool = False  # CS-LSTM(M)
    # how neighbours fill the grid: "positions" (every agent in a cell, encodings summed, partial
    # histories included, each history relative to its own agent) or "authors" (as their code: one
    # vehicle a cell, the nearest; a full 3 s history required; histories relative to the target)
    neighbours: str = "positions"
    # the road ahead and behind, lane by lane to 250 m (``ded.data.road``), embedded beside the own encoding
    # and the social tensor: the `cslstm-ahead` entry; off is the authors' model
    road_context: bool = False
    road_context_last_second: bool = False  # with it, also the context one second before the anchor

    def __post_init__(self) -> None:
        check_road_context_switches(self.road_context, self.road_context_last_second)
        if self.neighbours not in ("positions", "authors"):
            raise ValueError(f"unknown CS-LSTM neighbours rule {self.neighbours!r}; expected positions or authors")
    lane_change_m: float = 1.8  # lateral displacement at 5 s that labels a lane change
    braking_ratio: float = 0.8  # future / past mean speed below which a target is braking


LATERAL, LONGITUDINAL = 3, 2  # keep / left / right; normal / braking
# every way this model differs from Deo & Trivedi's code (nachiket92/conv-social-pooling), from a
# side-by-side reading; printed in every result's model details
CSLSTM_DIFFERENCES = (
    "the mean is a residual around constant velocity from the last step (theirs: absolute offsets from the "
    "current position); kept: an untrained model is exactly CV",
    "with neighbours: positions (the default), each neighbour's history is encoded relative to that neighbour's "
    "own current position (theirs: relative to the target, so exact gaps survive), neighbours sharing a cell "
    "have their encodings summed (theirs: the .mat grid, one vehicle a cell) and neighbours with a partial 3 s "
    "history are included (theirs: the full 3 s required); neighbours: authors does all three as they do (the "
    "nearest vehicle of a cell standing for their last-written one); on real val the two tie (7.73 vs 7.72 m at "
    "5 s, docs/results.md) and positions stays the default, one LSTM pass per agent instead of per pair",
    "the grid is built from positions and lane ids at the anchor (theirs: from the .mat file's grid, the same "
    "13 x 3 cells)",
    "inputs are 7 scaled features per history point (position, velocity, acceleration, validity) in metres "
    "(theirs: x, y in feet)",
    "manoeuvre labels are geometric (lateral displacement at 5 s beyond 1.8 m, braking below 0.8 x past "
    "speed), since scenes carry no future lane (theirs: from lane ids and 8 s windows)",
    "training: AdamW with the shared train block (cosine schedule, step budget, MSE warm-up in steps), "
    "lateral mirror augmentation (theirs: Adam, lr 1e-3, MSE pre-training epochs, no augmentation)",
)


def manoeuvre_labels(history: Tensor, future: Tensor, lane_change_m: float, braking_ratio: float) -> Tensor:
    """(A,) int64 manoeuvre index lateral * 2 + longitudinal from the future (training only).

    history (A, 16, 2) and future (A, 25, 2), relative to the anchor, m.
    """
    dx = future[:, -1, 0]
    lateral = torch.where(dx < -lane_change_m, 1, torch.where(dx > lane_change_m, 2, 0))
    past_speed = -history[:, 0, 1] / 3.0  # m/s over the last 3 s
    future_speed = future[:, -1, 1] / 5.0  # m/s over the next 5 s
    braking = (future_speed < braking_ratio * past_speed).long()
    return lateral * LONGITUDINAL + braking


def grid_cells(position: Tensor, lane_id: Tensor, agent_valid: Tensor) -> Tensor:
    """(B, N, N) int64: the cell (row * 3 + column, 0..38) of agent j in agent i's grid, -1 outside.

    position (B, N, 2) m, lane_id (B, N) (-1 unknown), agent_valid (B, N) bool.
    """
    offset = position[:, None, :, :] - position[:, :, None, :]  # (B, N, N, 2) j - i
    row = torch.floor(offset[..., 1] / CELL_LONGITUDINAL_M + GRID_ROWS / 2).long()  # 0..12 inside
    lane_delta = lane_id[:, None, :] - lane_id[:, :, None]  # (B, N, N); NGSIM lanes count from the left
    known = (lane_id[:, None, :] >= 0) & (lane_id[:, :, None] >= 0)
    by_offset = torch.round(offset[..., 0] / CELL_LATERAL_M).long()
    column = torch.where(known, lane_delta, by_offset) + 1  # 0 left, 1 own, 2 right
    inside = (row >= 0) & (row < GRID_ROWS) & (column >= 0) & (column < GRID_COLUMNS)
    inside &= agent_valid[:, :, None] & agent_valid[:, None, :]
    inside &= ~torch.eye(position.shape[1], dtype=torch.bool, device=position.device)
    return torch.where(inside, row * GRID_COLUMNS + column, torch.full_like(row, -1))


class ConvSocialLSTM(LSTMGaussianBaseline):
    """Own-history LSTM encoding + the social tensor of the neighbours' encodings -> 25 Gaussians.

    Args:
        config: sizes and output scales.
    """

    name = "cslstm"

    def __init__(self, config: CSLSTMConfig) -> None:
        super().__init__(config)
        self.name = ("cslstm-m" if config.manoeuvres else "cslstm") + ("-ahead" if config.road_context else "")
        self.most_likely = "the manoeuvre with the highest predicted probability" if config.manoeuvres else "one mode"
        extra = LATERAL + LONGITUDINAL if config.manoeuvres else 0
        self.dynamics = nn.Sequential(nn.Linear(config.encoder_hidden, config.dynamics), nn.LeakyReLU(0.1))
        self.social = nn.Sequential(
            nn.Conv2d(config.encoder_hidden, config.conv1, 3), nn.LeakyReLU(0.1),  # (13, 3) -> (11, 1)
            nn.Conv2d(config.conv1, config.conv2, (3, 1)), nn.LeakyReLU(0.1),  # -> (9, 1)
            nn.MaxPool2d((2, 1), padding=(1, 0)),  # -> (5, 1)
        )
        social_dim = config.conv2 * 5
        road_dim = config.dynamics if config.road_context else 0
        context_dim = road_context_dim(config.road_context_last_second)
        self.road = nn.Sequential(nn.Linear(context_dim, road_dim), nn.LeakyReLU(0.1)) if road_dim else None
        width = config.dynamics + social_dim + road_dim
        self.decoder = LSTM(width + extra, config.decoder_hidden, batch_first=True)
        if config.manoeuvres:
            self.lateral = nn.Linear(width, LATERAL)
            self.longitudinal = nn.Linear(width, LONGITUDINAL)
        self._init_output()

    def context(self, batch: Batch, select: Tensor) -> Tensor:
        """(A, dynamics + 80 [+ dynamics]): own encoding, social tensor [and road context] of the agents
        where ``select`` (B, N)."""
        cfg = self.config
        b, n = batch.agent_valid.shape
        features = scaled_features(batch.history, batch.history_valid, tuple(cfg.feature_scales))
        encoding = self.encode_history(features.reshape(b * n, *features.shape[2:])).reshape(b, n, -1)  # (B, N, 64)
        cells = grid_cells(batch.position, batch.lane_id, batch.agent_valid)[select]  # (A, N)
        owner = torch.nonzero(select)[:, 0]  # (A,) scene of each selected agent
        a = len(owner)
        grid = encoding.new_zeros(a, GRID_ROWS * GRID_COLUMNS + 1, encoding.shape[-1])  # last slot: outside
        if cfg.neighbours == "authors":
            self._authors_grid(grid, batch, select, owner, cells, features)
        else:
            slot = torch.where(cells >= 0, cells, torch.full_like(cells, GRID_ROWS * GRID_COLUMNS))
            grid.scatter_add_(1, slot[..., None].expand(-1, -1, encoding.shape[-1]), encoding[owner])
        social = grid[:, :-1].reshape(a, GRID_ROWS, GRID_COLUMNS, -1).permute(0, 3, 1, 2)  # (A, 64, 13, 3)
        social = self.social(social).flatten(1)  # (A, 80)
        parts = [self.dynamics(encoding[select]), social]
        if self.road is not None:
            parts.append(self.road(road_context(batch, last_second=cfg.road_context_last_second)[select]))
        return torch.cat(parts, dim=-1)

    def _authors_grid(self, grid: Tensor, batch: Batch, select: Tensor, owner: Tensor, cells: Tensor,
                      features: Tensor) -> None:
        """Fill ``grid`` (A, 40, H) as the authors' code does: per cell the one nearest neighbour with
        a full 3 s history, its history encoded relative to the target's current position."""
        full = batch.history_valid.all(dim=-1)[owner]  # (A, N) neighbours with the whole 3 s
        target_position = batch.position[select]  # (A, 2)
        offset = batch.position[owner] - target_position[:, None]  # (A, N, 2) neighbour - target, m
        distance = offset.norm(dim=-1)
        inside = (cells >= 0) & full
        outside = GRID_ROWS * GRID_COLUMNS
        slot = torch.where(inside, cells, torch.full_like(cells, outside))
        score = torch.where(inside, distance, torch.full_like(distance, float("inf")))
        nearest = torch.full((len(owner), outside + 1), float("inf"), dtype=score.dtype, device=score.device)
        nearest = nearest.scatter_reduce(1, slot, score, reduce="amin")
        chosen = inside & (score == nearest.gather(1, slot))  # (A, N) one a cell (exact ties aside)
        pair_target, pair_agent = torch.nonzero(chosen, as_tuple=True)  # (P,)
        if len(pair_target) == 0:
            return
        scene = owner[pair_target]
        relative = features[scene, pair_agent].clone()  # (P, 16, 7)
        scale = relative.new_tensor(self.config.feature_scales[:2])
        relative[..., :2] = relative[..., :2] + offset[pair_target, pair_agent][:, None] / scale
        encoded = self.encode_history(relative)  # (P, H)
        grid[pair_target, slot[pair_target, pair_agent]] = encoded

    def decode(
        self, context: Tensor, history: Tensor, valid: Tensor, manoeuvre: Tensor | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """context (A, C), history (A, 16, 2), manoeuvre (A,) index or None -> mu, sigma (A, 25, 2), rho (A, 25)."""
        cfg = self.config
        if cfg.manoeuvres:
            lateral = F.one_hot(manoeuvre // LONGITUDINAL, LATERAL).to(context.dtype)
            longitudinal = F.one_hot(manoeuvre % LONGITUDINAL, LONGITUDINAL).to(context.dtype)
            context = torch.cat([context, lateral, longitudinal], dim=-1)
        decoded, _ = self.decoder(context[:, None].expand(-1, FUTURE_POINTS, -1))  # (A, 25, 128)
        return self.head(decoded, history, valid)

    def manoeuvre_log_probs(self, context: Tensor) -> Tensor:
        """(A, 6) log p(lateral) + log p(longitudinal), index lateral * 2 + longitudinal."""
        lateral = torch.log_softmax(self.lateral(context), dim=-1)  # (A, 3)
        longitudinal = torch.log_softmax(self.longitudinal(context), dim=-1)  # (A, 2)
        return (lateral[:, :, None] + longitudinal[:, None, :]).reshape(len(context), -1)

    def forward(self, batch: Batch, select: Tensor | None = None, noise_seed: int | None = None) -> Prediction:
        select = batch.agent_valid if select is None else select & batch.agent_valid
        context = self.context(batch, select)
        history, valid = batch.history[select], batch.history_valid[select]
        a = len(context)
        if self.config.manoeuvres:  # one mode per manoeuvre, with the classifier's probabilities
            k = LATERAL * LONGITUDINAL
            index = torch.arange(k, device=context.device).repeat(a)  # (A * 6,)
            mu, sigma, rho = self.decode(context.repeat_interleave(k, 0), history.repeat_interleave(k, 0),
                                         valid.repeat_interleave(k, 0), index)
            probs = self.manoeuvre_log_probs(context).exp()
        else:
            k = 1
            mu, sigma, rho = self.decode(context, history, valid)
            probs = mu.new_ones(a, 1)
        return scatter_modes(select, mu.reshape(a, k, FUTURE_POINTS, 2), sigma.reshape(a, k, FUTURE_POINTS, 2),
                             rho.reshape(a, k, FUTURE_POINTS), probs)

    def loss(self, batch: Batch, partition: str = "train") -> LossTerms:
        """Exact Gaussian NLL of the targets' future (MSE during the warm-up); with manoeuvres the
        decoder is conditioned on the true manoeuvre and the classifiers add their cross-entropy."""
        cfg = self.config
        mask = batch.target_mask(partition)
        future = batch.future[mask]
        if len(future) == 0:
            zero = batch.future.new_zeros((), requires_grad=True)
            return LossTerms(zero, {"nll": zero.detach()}, 0)
        context = self.context(batch, mask)
        history, valid = batch.history[mask], batch.history_valid[mask]
        manoeuvre = manoeuvre_labels(history, future, cfg.lane_change_m, cfg.braking_ratio) if cfg.manoeuvres else None
        mu, sigma, rho = self.decode(context, history, valid, manoeuvre)
        total, nll = self.trajectory_loss(mu, sigma, rho, future)
        parts = {"nll": nll.detach()}
        if cfg.manoeuvres:
            classification = F.nll_loss(self.manoeuvre_log_probs(context), manoeuvre)
            total = total + classification
            parts["manoeuvre_ce"] = classification.detach()
        return LossTerms(total, parts, int(mask.sum()))

    def describe(self) -> dict:
        return {"model": self.name, "k": 6 if self.config.manoeuvres else 1, "sampler": None,
                "most_likely": "the most likely manoeuvre (classifier, no ground truth)" if self.config.manoeuvres
                else "the single mode",
                "grid": "13 x 15 ft along the road x 3 lanes (12 ft columns where Lane_ID is unknown)",
                "prior": "constant velocity from the last step; the decoder predicts the residual",
                "neighbours": self.config.neighbours,
                "differences_from_authors_code": list(CSLSTM_DIFFERENCES)}

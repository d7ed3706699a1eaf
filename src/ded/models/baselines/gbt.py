"""GBT: gradient-boosted trees (LightGBM) on hand-made features of the agent and the road ahead (DESIGN, Baselines).

Ours, not in the paper: the bar any network must clear. One mode (probability 1) with a Gaussian
per future step:

- Mean: constant velocity from the last step (the `cv` rule) plus a residual predicted by trees
  from ``gbt_features.scene_features`` (every feature documented there with its unit). One LightGBM
  regressor per (knot step, axis) predicts the residual at that future step; the 25-point residual
  path is the cubic spline through residual 0 at the anchor (with zero slope: CV already holds the
  current velocity) and the knots, natural at the last knot. The spline is linear in the knot
  values, so the path is one fixed (25, K) matrix times the K knot residuals. By default the knots
  are 1, 2, 3, 4 and 5 s (10 boosters), which keeps a 150-agent scene inside the 10 ms cost goal
  (benchmarks/out/gbt-cost.json); ``knot_steps`` = every step 1..25 gives one booster per step
  and axis (the spline is then the identity).
- Spread: ``sigma`` (25, 2) and ``rho`` (25,) are the root-mean-square residuals and their
  correlation over the held-out val targets, with the final trees: the same Gaussian for every
  agent (homoscedastic), so that NLL and coverage are reported like every other row.

Fitting (``fit``, called by `ded train`, which dispatches on ``fitted``): the train targets'
residuals at the knots, at most ``max_train_rows`` rows (evenly spaced), L2 boosting with early
stopping on the val targets, deterministic for a seed. The checkpoint is our format: each booster's
model text as a uint8 buffer of the state dict (no pickle), beside ``sigma`` and ``rho``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from ded.data.batch import Batch
from ded.errors import DedError
from ded.models.base import Prediction, TrajectoryModel, scatter_modes
from ded.models.baselines.gbt_features import FEATURE_NAMES, NUM_FEATURES, scene_features
from ded.models.baselines.gbt_text import MAX_LEAVES, check_booster_text
from ded.models.features import last_step_velocity
from ded.models.paths import constant_velocity_path
from ded.units import FUTURE_POINTS, STEP_DT_S

AXES = ("x", "y")  # x lateral, y longitudinal (Batch axis order)


@dataclass
class GBTConfig:
    """The trees' hyper-parameters (LightGBM's names) and the knots of the residual path."""

    knot_steps: list[int] = field(default_factory=lambda: [5, 10, 15, 20, 25])  # future steps (1..25) with a booster per axis
    num_iterations: int = 50  # boosting rounds at most per booster (early stopping on val picks fewer)
    learning_rate: float = 0.2  # with 50 rounds as good on val as 0.05 with 400, at a fifth of the trees
    num_leaves: int = 31
    min_data_in_leaf: int = 50
    feature_fraction: float = 1.0
    lambda_l2: float = 0.0
    early_stopping_rounds: int = 10  # stop when val L2 has not improved for this many rounds (0: never)
    max_train_rows: int = 300_000  # train targets used at most (evenly spaced over the train scenes)
    min_sigma_m: float = 0.01  # floor of the val spread
    max_abs_rho: float = 0.95

    def __post_init__(self) -> None:
        steps = list(self.knot_steps)
        if not steps or steps != sorted(set(steps)) or steps[0] < 1 or steps[-1] != FUTURE_POINTS:
            raise ValueError(f"knot_steps must be increasing future steps in 1..{FUTURE_POINTS} ending at "
                             f"{FUTURE_POINTS}, got {steps}")
        if self.num_iterations < 1 or self.min_data_in_leaf < 1 or self.max_train_rows < 1:
            raise ValueError("num_iterations, min_data_in_leaf and max_train_rows must be >= 1")
        if not 2 <= self.num_leaves <= MAX_LEAVES:
            raise ValueError(f"num_leaves must be in 2 .. {MAX_LEAVES} (LightGBM's bound), got {self.num_leaves}")
        if not 0.0 < self.learning_rate <= 1.0 or not 0.0 < self.feature_fraction <= 1.0:
            raise ValueError("learning_rate and feature_fraction must be in (0, 1]")
        if not (math.isfinite(self.lambda_l2) and self.lambda_l2 >= 0):
            raise ValueError(f"lambda_l2 must be a finite number >= 0, got {self.lambda_l2}")
        if self.early_stopping_rounds < 0 or not (math.isfinite(self.min_sigma_m) and self.min_sigma_m > 0) \
                or not 0 <= self.max_abs_rho < 1:
            raise ValueError("early_stopping_rounds >= 0, a finite min_sigma_m > 0 and 0 <= max_abs_rho < 1 are required")


def spline_matrix(knot_steps: list[int]) -> Tensor:
    """(25, K) float64: the residual at the 25 future steps from the residuals at the K knots.

    The cubic spline through (0 s, 0) and (t_k, r_k), first derivative 0 at 0 s, second derivative
    0 at the last knot (scipy's ``CubicSpline``, which is linear in the r_k: column k is the spline
    of the k-th unit vector).
    """
    from scipy.interpolate import CubicSpline

    times = np.concatenate([[0.0], np.asarray(knot_steps, dtype=np.float64) * STEP_DT_S])
    steps = np.arange(1, FUTURE_POINTS + 1) * STEP_DT_S
    columns = []
    for k in range(len(knot_steps)):
        values = np.zeros(len(times))
        values[k + 1] = 1.0
        columns.append(CubicSpline(times, values, bc_type=((1, 0.0), (2, 0.0)))(steps))
    return torch.from_numpy(np.stack(columns, axis=1))


def _first_line(error: Exception) -> str:
    """LightGBM's message without the C++ source location it appends."""
    return str(error).strip().splitlines()[0].split(" at /")[0][:200] if str(error).strip() else type(error).__name__


def _booster_buffer(axis: str, step: int) -> str:
    return f"booster_{axis}_step{step:02d}"


@dataclass
class _Rows:
    """Feature rows of targets and their residuals from constant velocity."""

    features: np.ndarray  # (T, F) float64, NaN = missing
    residual: np.ndarray  # (T, 25, 2) float64, m


def collect_rows(batches: Iterable[Batch], partition: str, max_rows: int | None = None) -> _Rows:
    """The features and CV residuals of every target of ``partition`` in ``batches`` (evenly thinned to ``max_rows``)."""
    features, residuals = [], []
    for batch in batches:
        mask = batch.target_mask(partition)
        if not mask.any():
            continue
        velocity = last_step_velocity(batch.history[mask], batch.history_valid[mask])  # (t, 2) m/s
        residuals.append((batch.future[mask] - constant_velocity_path(velocity)).double().numpy())
        features.append(scene_features(batch)[mask].double().numpy())
    if not features:
        return _Rows(np.zeros((0, NUM_FEATURES)), np.zeros((0, FUTURE_POINTS, 2)))
    rows = _Rows(np.concatenate(features), np.concatenate(residuals))
    if max_rows is not None and len(rows.features) > max_rows:
        pick = np.linspace(0, len(rows.features) - 1, max_rows).round().astype(np.int64)
        rows = _Rows(rows.features[pick], rows.residual[pick])
    return rows


class GradientBoostedTrees(TrajectoryModel):
    """CV plus a tree-predicted residual path, one Gaussian per step from the val residuals.

    Args:
        config: the trees' hyper-parameters and the knot steps.
    """

    name = "gbt"
    most_likely = "one mode (CV plus the trees' residual)"
    fitted = True  # fitted in one pass by ``fit`` (`ded train` dispatches on it), not by optimiser steps

    def __init__(self, config: GBTConfig) -> None:
        super().__init__()
        self.config = config
        self.register_buffer("spline", spline_matrix(config.knot_steps).float(), persistent=False)  # (25, K)
        self.register_buffer("sigma", torch.ones(FUTURE_POINTS, 2))  # (25, 2) m, from val residuals
        self.register_buffer("rho", torch.zeros(FUTURE_POINTS))  # (25,)
        for axis in AXES:
            for step in config.knot_steps:  # LightGBM model text, UTF-8 bytes; empty until fitted
                self.register_buffer(_booster_buffer(axis, step), torch.zeros(0, dtype=torch.uint8))
        self._boosters: list | None = None  # parsed from the buffers, [axis][knot]

    # ----------------------------------------------------------------- the state dict
    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        # a booster's text has its own length: take the stored size before torch copies into the buffer
        for axis in AXES:
            for step in self.config.knot_steps:
                key = prefix + _booster_buffer(axis, step)
                if key in state_dict:
                    self._buffers[_booster_buffer(axis, step)] = torch.zeros_like(state_dict[key], dtype=torch.uint8)
        self._boosters = None
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def boosters(self) -> list[list]:
        """The LightGBM boosters, [axis][knot], parsed once from the buffers; an unfitted model is an error."""
        if self._boosters is None:
            import lightgbm

            parsed = []
            for axis in AXES:
                row = []
                for step in self.config.knot_steps:
                    text = getattr(self, _booster_buffer(axis, step))
                    if text.numel() == 0:
                        raise DedError("the gbt model is not fitted; fit it with `ded train --model gbt`.")
                    where = f"gbt booster {_booster_buffer(axis, step)}"
                    model_text = check_booster_text(bytes(text.cpu().numpy()), where, FEATURE_NAMES)
                    try:
                        booster = lightgbm.Booster(model_str=model_text)
                    except lightgbm.basic.LightGBMError as error:
                        raise DedError(f"{where}: LightGBM refuses its text ({_first_line(error)}); fit the "
                                       "model again.") from None
                    row.append(booster)
                parsed.append(row)
            self._boosters = parsed
        return self._boosters

    def _store(self, boosters: list[list]) -> None:
        for axis, row in zip(AXES, boosters, strict=True):
            for step, booster in zip(self.config.knot_steps, row, strict=True):
                text = np.frombuffer(booster.model_to_string().encode("utf-8"), dtype=np.uint8).copy()
                setattr(self, _booster_buffer(axis, step), torch.from_numpy(text))
        self._boosters = None

    # ----------------------------------------------------------------- inference
    def knot_residuals(self, features: np.ndarray) -> np.ndarray:
        """(A, F) features -> (A, K, 2) predicted CV residuals at the knot steps, m."""
        out = np.zeros((len(features), len(self.config.knot_steps), 2))
        if len(features) == 0:
            return out
        threads = torch.get_num_threads()
        for a, row in enumerate(self.boosters()):
            for k, booster in enumerate(row):
                out[:, k, a] = booster.predict(features, num_threads=threads)
        return out

    def forward(self, batch: Batch, select: Tensor | None = None, noise_seed: int | None = None) -> Prediction:
        select = batch.agent_valid if select is None else select & batch.agent_valid
        features = scene_features(batch.to("cpu") if batch.history.device.type != "cpu" else batch)[select.cpu()]
        knots = torch.from_numpy(self.knot_residuals(features.double().numpy())).to(self.spline)  # (A, K, 2)
        residual = torch.einsum("sk,akd->asd", self.spline, knots)  # (A, 25, 2) m
        history, valid = batch.history[select], batch.history_valid[select]
        mu = constant_velocity_path(last_step_velocity(history, valid)) + residual.to(history)  # (A, 25, 2)
        a = len(mu)
        sigma = self.sigma.to(mu).expand(a, 1, -1, -1)
        rho = self.rho.to(mu).expand(a, 1, -1)
        return scatter_modes(select, mu[:, None], sigma, rho, mu.new_ones(a, 1))

    # ----------------------------------------------------------------- fitting
    def fit(self, train_batches: Iterable[Batch], val_batches: Iterable[Batch], threads: int = 1, seed: int = 0,
            log: Callable[[str], None] = lambda line: None) -> dict:
        """Fit the trees on the train targets of ``train_batches``, early-stopped on the val targets of
        ``val_batches``, and the spread on the val residuals; returns what was fitted (JSON-ready)."""
        import lightgbm

        cfg = self.config
        train = collect_rows(train_batches, "train", cfg.max_train_rows)
        val = collect_rows(val_batches, "val")
        if len(train.features) == 0 or len(val.features) == 0:
            raise DedError(f"fitting gbt needs train and val targets; found {len(train.features)} train and "
                           f"{len(val.features)} val targets.")
        log(f"gbt: {len(train.features):,} train rows, {len(val.features):,} val rows, {NUM_FEATURES} features, "
            f"{len(cfg.knot_steps)} knots x 2 axes, {threads} thread(s)")
        params = {
            "objective": "regression", "learning_rate": cfg.learning_rate, "num_leaves": cfg.num_leaves,
            "min_data_in_leaf": cfg.min_data_in_leaf, "feature_fraction": cfg.feature_fraction,
            "lambda_l2": cfg.lambda_l2, "seed": seed, "deterministic": True, "force_row_wise": True,
            "num_threads": threads, "verbosity": -1,
        }
        knot_index = [step - 1 for step in cfg.knot_steps]
        boosters, iterations = [], {}
        for a, axis in enumerate(AXES):
            row = []
            for step, index in zip(cfg.knot_steps, knot_index, strict=True):
                train_set = lightgbm.Dataset(train.features, train.residual[:, index, a],
                                             feature_name=list(FEATURE_NAMES), params=params, free_raw_data=True)
                val_set = lightgbm.Dataset(val.features, val.residual[:, index, a], reference=train_set)
                callbacks = ([lightgbm.early_stopping(cfg.early_stopping_rounds, verbose=False)]
                             if cfg.early_stopping_rounds > 0 else [])
                try:
                    booster = lightgbm.train(params, train_set, num_boost_round=cfg.num_iterations,
                                             valid_sets=[val_set], callbacks=callbacks)
                except lightgbm.basic.LightGBMError as error:  # a setting LightGBM's own checks refuse
                    raise DedError(f"gbt: LightGBM refuses the settings ({_first_line(error)}); see the "
                                   "model block of the gbt config.") from None
                best = booster.best_iteration if booster.best_iteration > 0 else booster.current_iteration()
                row.append(lightgbm.Booster(model_str=booster.model_to_string(num_iteration=best)))
                iterations[f"{axis}_step{step:02d}"] = int(best)
                log(f"gbt: {axis} at step {step} ({step * STEP_DT_S:.1f} s): {best} trees")
            boosters.append(row)
        self._store(boosters)
        self.fit_spread(val)
        return {"train_rows": len(train.features), "val_rows": len(val.features), "features": list(FEATURE_NAMES),
                "knot_steps": list(cfg.knot_steps), "trees": iterations, "threads": threads, "seed": seed,
                "val_sigma_m": self.sigma.tolist(), "val_rho": self.rho.tolist()}

    def fit_spread(self, val: _Rows) -> None:
        """``sigma`` (25, 2) and ``rho`` (25,) from the residuals of the fitted mean on ``val``'s targets."""
        knots = torch.from_numpy(self.knot_residuals(val.features))  # (T, K, 2)
        error = torch.from_numpy(val.residual) - torch.einsum("sk,tkd->tsd", self.spline.double(), knots)  # (T, 25, 2)
        sigma = error.square().mean(dim=0).sqrt().clamp(min=self.config.min_sigma_m)  # (25, 2)
        rho = (error[..., 0] * error[..., 1]).mean(dim=0) / (sigma[:, 0] * sigma[:, 1])
        self.sigma = sigma.float()
        self.rho = rho.clamp(-self.config.max_abs_rho, self.config.max_abs_rho).float()

    def tree_count(self) -> int:
        """Trees over every booster (0 before fitting)."""
        if all(getattr(self, _booster_buffer(AXES[0], s)).numel() == 0 for s in self.config.knot_steps):
            return 0
        return sum(booster.num_trees() for row in self.boosters() for booster in row)

    def describe(self) -> dict:
        return {"model": "gbt", "k": 1, "sampler": None, "most_likely": "the single mode (one Gaussian per step)",
                "prior": "constant velocity from the last step; the trees predict the residual at the knots, "
                         "a cubic spline between them",
                "knot_steps": list(self.config.knot_steps), "features": len(FEATURE_NAMES), "trees": self.tree_count(),
                "spread": "per step and axis, from the val residuals (the same for every agent)"}


__all__ = ["GBTConfig", "GradientBoostedTrees", "collect_rows", "spline_matrix"]

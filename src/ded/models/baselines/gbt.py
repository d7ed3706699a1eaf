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
from ded.models.baselines.gbt_features import (
    FEATURE_NAMES,
    FUTURE_STEPS,
    NUM_FEATURES,
    SceneRows,
    concatenated,
    design,
    design_names,
    scene_features,
    scene_rows,
    time_halves,
)
from ded.models.baselines.gbt_text import MAX_LEAVES, check_booster_text
from ded.models.features import last_step_velocity
from ded.models.paths import constant_velocity_path
from ded.units import FUTURE_POINTS, STEP_DT_S

AXES = ("x", "y")  # x lateral, y longitudinal (Batch axis order)
MAX_SCENE_ROUNDS = 4
CROSS_FIT_FOLDS = 2  # a round's train predictions, read by the next round, are cross-fitted over time halves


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
    # the scene (issue 33): each agent's trees also read its leader's own features, and for
    # ``scene_rounds`` further rounds the leader's future as the round before predicted it
    leader_features: bool = False
    scene_rounds: int = 0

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
        if not 0 <= self.scene_rounds <= MAX_SCENE_ROUNDS:
            raise ValueError(f"scene_rounds must be in 0 .. {MAX_SCENE_ROUNDS}, got {self.scene_rounds}")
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


def _booster_buffer(axis: str, step: int, round_: int = 0) -> str:
    return f"booster_{axis}_step{step:02d}" if round_ == 0 else f"booster_scene{round_}_{axis}_step{step:02d}"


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
        pick = _evenly(len(rows.features), max_rows)
        rows = _Rows(rows.features[pick], rows.residual[pick])
    return rows


def _evenly(count: int, max_rows: int) -> np.ndarray:
    """Indices of at most ``max_rows`` of ``count`` rows, evenly spaced (all of them where they fit)."""
    if count <= max_rows:
        return np.arange(count)
    return np.linspace(0, count - 1, max_rows).round().astype(np.int64)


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
        for name in self._buffer_names():  # LightGBM model text, UTF-8 bytes; empty until fitted
            self.register_buffer(name, torch.zeros(0, dtype=torch.uint8))
        self._boosters: list | None = None  # parsed from the buffers, [round][axis][knot]

    @property
    def rounds(self) -> int:
        """Rounds of trees: the first on the agents' features, then ``scene_rounds`` reading the leader's future."""
        return 1 + self.config.scene_rounds

    @property
    def reads_scene(self) -> bool:
        """Whether an agent's prediction depends on other agents' rows (its leader's features or future)."""
        return self.config.leader_features or self.config.scene_rounds > 0

    def _buffer_names(self) -> list[str]:
        return [_booster_buffer(axis, step, r) for r in range(self.rounds) for axis in AXES
                for step in self.config.knot_steps]

    # ----------------------------------------------------------------- the state dict
    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        # a booster's text has its own length: take the stored size before torch copies into the buffer
        for name in self._buffer_names():
            if prefix + name in state_dict:
                self._buffers[name] = torch.zeros_like(state_dict[prefix + name], dtype=torch.uint8)
        self._boosters = None
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def boosters(self) -> list[list[list]]:
        """The LightGBM boosters, [round][axis][knot], parsed once from the buffers; an unfitted model is an error."""
        if self._boosters is None:
            import lightgbm

            parsed = []
            for r in range(self.rounds):
                names = design_names(self.config.leader_features, r > 0)
                per_axis = []
                for axis in AXES:
                    row = []
                    for step in self.config.knot_steps:
                        text = getattr(self, _booster_buffer(axis, step, r))
                        if text.numel() == 0:
                            raise DedError("the gbt model is not fitted; fit it with `ded train --model gbt`.")
                        where = f"gbt booster {_booster_buffer(axis, step, r)}"
                        model_text = check_booster_text(bytes(text.cpu().numpy()), where, names)
                        try:
                            booster = lightgbm.Booster(model_str=model_text)
                        except lightgbm.basic.LightGBMError as error:
                            raise DedError(f"{where}: LightGBM refuses its text ({_first_line(error)}); fit the "
                                           "model again.") from None
                        row.append(booster)
                    per_axis.append(row)
                parsed.append(per_axis)
            self._boosters = parsed
        return self._boosters

    def _store(self, boosters: list[list[list]]) -> None:
        for r, per_axis in enumerate(boosters):
            for axis, row in zip(AXES, per_axis, strict=True):
                for step, booster in zip(self.config.knot_steps, row, strict=True):
                    text = np.frombuffer(booster.model_to_string().encode("utf-8"), dtype=np.uint8).copy()
                    setattr(self, _booster_buffer(axis, step, r), torch.from_numpy(text))
        self._boosters = None

    # ----------------------------------------------------------------- inference
    def knot_residuals(self, features: np.ndarray, round_: int | None = None) -> np.ndarray:
        """(A, F) features of a round (the last by default) -> (A, K, 2) predicted CV residuals at the knot steps, m."""
        if len(features) == 0:
            return np.zeros((0, len(self.config.knot_steps), 2))
        return _predict(self.boosters()[self.rounds - 1 if round_ is None else round_], features,
                        torch.get_num_threads())

    def future_residual_y(self, knots: np.ndarray) -> np.ndarray:
        """(A, K, 2) knot residuals -> (A, 5) the longitudinal residual at 1..5 s (the spline's), what the
        next round reads of a leader."""
        rows = self.spline.double().numpy()[[step - 1 for step in FUTURE_STEPS]]  # (5, K)
        return knots[..., 1] @ rows.T

    def scene_knots(self, rows: SceneRows) -> np.ndarray:
        """(P, K, 2) the last round's knot residuals of every row: round 0 on the agents' features (and their
        leaders'), each later round reading the leader's future as the round before predicted it."""
        leader_features, previous = self.config.leader_features, None
        knots = np.zeros((len(rows.leader), len(self.config.knot_steps), 2))
        for r in range(self.rounds):
            knots = self.knot_residuals(design(rows, leader_features, previous), r)
            previous = self.future_residual_y(knots)
        return knots

    def forward(self, batch: Batch, select: Tensor | None = None, noise_seed: int | None = None) -> Prediction:
        select = batch.agent_valid if select is None else select & batch.agent_valid
        cpu = batch.to("cpu") if batch.history.device.type != "cpu" else batch
        if self.reads_scene:  # every agent of the scenes is a row: the selected agents' leaders are read
            rows, present = scene_rows(cpu)
            knots_all = self.scene_knots(rows)
            chosen = select.cpu()[present].numpy()
            knots = torch.from_numpy(knots_all[chosen]).to(self.spline)  # (A, K, 2)
        else:
            features = scene_features(cpu)[select.cpu()]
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
        ``val_batches``, and the spread on the val residuals; returns what was fitted (JSON-ready).

        With the scene (``leader_features``, ``scene_rounds``), every present agent is a row (a target's
        leader need not be a target): each round's trees are fitted on the train targets, and the next
        round reads, for each train row, that round's prediction by trees fitted on the other half of its
        recording in time (``time_halves``: cross-fitted, so that the next round learns from predictions as
        far off as those it will read at inference); val rows read the round's own trees."""
        cfg = self.config
        if self.reads_scene:
            train_rows, train = collect_scene_rows(train_batches, "train")
            val_rows, val = collect_scene_rows(val_batches, "val")
        else:
            train, val = collect_rows(train_batches, "train", cfg.max_train_rows), collect_rows(val_batches, "val")
        if len(train.features) == 0 or len(val.features) == 0:
            raise DedError(f"fitting gbt needs train and val targets; found {len(train.features)} train and "
                           f"{len(val.features)} val targets.")
        fitter = _Fitter(cfg, threads, seed, log)
        if not self.reads_scene:
            log(f"gbt: {len(train.features):,} train rows, {len(val.features):,} val rows, {NUM_FEATURES} features, "
                f"{len(cfg.knot_steps)} knots x 2 axes, {threads} thread(s)")
            self._store([fitter.fit(train.features, train.residual, val.features, val.residual, FEATURE_NAMES)])
            iterations = fitter.iterations
            self.fit_spread(val)
        else:
            iterations = self._fit_scene(fitter, train_rows, val_rows, val, log)
        names = design_names(cfg.leader_features, cfg.scene_rounds > 0)
        return {"train_rows": min(len(train.features), cfg.max_train_rows), "val_rows": int(len(val.features)), "features": list(names),
                "knot_steps": list(cfg.knot_steps), "trees": iterations, "threads": threads, "seed": seed,
                "leader_features": cfg.leader_features, "scene_rounds": cfg.scene_rounds,
                "val_sigma_m": self.sigma.tolist(), "val_rho": self.rho.tolist()}

    def _fit_scene(self, fitter: _Fitter, train_rows: _SceneSet, val_rows: _SceneSet, val: _Rows,
                   log: Callable[[str], None]) -> dict:
        """The rounds of a model that reads the scene (``fit``); returns the trees per booster."""
        cfg = self.config
        fit_index = _thinned(train_rows.target, cfg.max_train_rows)  # the train targets fitted on (rows)
        val_index = np.flatnonzero(val_rows.target)
        folds = time_halves(train_rows.rows.recording, train_rows.rows.frame, train_rows.target)
        previous_train = previous_val = None
        boosters = []
        for r in range(self.rounds):
            names = design_names(cfg.leader_features, r > 0)
            x_train = design(train_rows.rows, cfg.leader_features, previous_train)
            x_val = design(val_rows.rows, cfg.leader_features, previous_val)
            what = "the agents' own trees" if r == 0 else f"scene round {r} of {cfg.scene_rounds}"
            log(f"gbt: {what}: {len(fit_index):,} train rows, {len(val_index):,} val rows, "
                f"{len(names)} features, {len(cfg.knot_steps)} knots x 2 axes")
            fitter.prefix = f"scene{r}_" if r > 0 else ""
            per_axis = fitter.fit(x_train[fit_index], train_rows.residual[fit_index], x_val[val_index],
                                  val_rows.residual[val_index], names)
            boosters.append(per_axis)
            if r + 1 == self.rounds:
                break
            # what the next round reads: val rows from this round's trees, train rows cross-fitted
            previous_val = self.future_residual_y(_predict(per_axis, x_val))
            previous_train = np.full((len(folds), len(FUTURE_STEPS)), np.nan)
            for fold in range(CROSS_FIT_FOLDS):
                half = fit_index[folds[fit_index] != fold]
                if len(half) == 0:
                    raise DedError("gbt: scene_rounds cross-fit the train rows over two halves of each recording in "
                                   "time, and one half holds no train target; use more train scenes or "
                                   "scene_rounds: 0.")
                log(f"gbt: {what}, what the next round reads of each recording's {('first', 'second')[fold]} half "
                    f"in time: trees fitted on the other half's targets ({len(half):,} rows)")
                held = fitter.fit(x_train[half], train_rows.residual[half], x_val[val_index],
                                  val_rows.residual[val_index], names, axes=(1,), record=False)
                rows = folds == fold
                previous_train[rows] = self.future_residual_y(_predict(held, x_train[rows]))
        self._store(boosters)
        self.fit_spread(val, features=x_val[val_index])
        return fitter.iterations

    def fit_spread(self, val: _Rows, features: np.ndarray | None = None) -> None:
        """``sigma`` (25, 2) and ``rho`` (25,) from the residuals of the fitted mean on ``val``'s targets
        (``features``: the last round's, for a model that reads the scene)."""
        knots = torch.from_numpy(self.knot_residuals(val.features if features is None else features))  # (T, K, 2)
        error = torch.from_numpy(val.residual) - torch.einsum("sk,tkd->tsd", self.spline.double(), knots)  # (T, 25, 2)
        sigma = error.square().mean(dim=0).sqrt().clamp(min=self.config.min_sigma_m)  # (25, 2)
        rho = (error[..., 0] * error[..., 1]).mean(dim=0) / (sigma[:, 0] * sigma[:, 1])
        self.sigma = sigma.float()
        self.rho = rho.clamp(-self.config.max_abs_rho, self.config.max_abs_rho).float()

    def tree_count(self) -> int:
        """Trees over every booster (0 before fitting)."""
        if all(getattr(self, name).numel() == 0 for name in self._buffer_names()):
            return 0
        return sum(booster.num_trees() for per_axis in self.boosters() for row in per_axis for booster in row)

    def describe(self) -> dict:
        cfg = self.config
        scene = ({"scene": f"{'the leader features; ' if cfg.leader_features else ''}{cfg.scene_rounds} round(s) "
                           "reading the leader's predicted future"} if self.reads_scene else {})
        return {"model": "gbt", "k": 1, "sampler": None, "most_likely": "the single mode (one Gaussian per step)",
                "prior": "constant velocity from the last step; the trees predict the residual at the knots, "
                         "a cubic spline between them",
                "knot_steps": list(cfg.knot_steps),
                "features": len(design_names(cfg.leader_features, cfg.scene_rounds > 0)), "trees": self.tree_count(),
                "spread": "per step and axis, from the val residuals (the same for every agent)"} | scene


@dataclass
class _SceneSet:
    """Every present agent of a partition's scenes as a row (``SceneRows``, with its recording and anchor
    frame), with its CV residual and whether it is a target of the partition."""

    rows: SceneRows
    residual: np.ndarray  # (P, 25, 2) float64 m (zeros where the agent is not a target)
    target: np.ndarray  # (P,) bool


def collect_scene_rows(batches: Iterable[Batch], partition: str) -> tuple[_SceneSet, _Rows]:
    """Every present agent of the scenes as a row, and the partition's targets among them as ``_Rows``
    (the agents' own features and residuals)."""
    parts, residuals, targets = [], [], []
    for batch in batches:
        rows, present = scene_rows(batch)
        velocity = last_step_velocity(batch.history, batch.history_valid)  # (B, N, 2)
        target = batch.target_mask(partition)
        residual = torch.where(target[..., None, None], batch.future - constant_velocity_path(velocity), 0.0)
        parts.append(rows)
        residuals.append(residual[present].double().numpy())
        targets.append(target[present].numpy())
    if not parts:
        empty = SceneRows(np.zeros((0, NUM_FEATURES)), np.zeros(0, dtype=np.int64), np.zeros(0),
                          np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        return (_SceneSet(empty, np.zeros((0, FUTURE_POINTS, 2)), np.zeros(0, dtype=bool)),
                _Rows(np.zeros((0, NUM_FEATURES)), np.zeros((0, FUTURE_POINTS, 2))))
    scene_set = _SceneSet(concatenated(parts), np.concatenate(residuals), np.concatenate(targets))
    return scene_set, _Rows(scene_set.rows.features[scene_set.target], scene_set.residual[scene_set.target])


def _thinned(mask: np.ndarray, max_rows: int) -> np.ndarray:
    """The rows of ``mask``, evenly thinned to at most ``max_rows`` (as ``collect_rows`` thins)."""
    index = np.flatnonzero(mask)
    return index[_evenly(len(index), max_rows)]


def _predict(per_axis: list[list], features: np.ndarray, threads: int | None = None) -> np.ndarray:
    """(A, K, 2) knot residuals of fitted boosters [axis][knot] (an axis not fitted: zeros); ``threads``
    LightGBM's (None: the boosters' own setting)."""
    out = np.zeros((len(features), max(len(row) for row in per_axis), 2))
    extra = {} if threads is None else {"num_threads": threads}
    for a, row in enumerate(per_axis):
        for k, booster in enumerate(row):
            out[:, k, a] = booster.predict(features, **extra)
    return out


class _Fitter:
    """LightGBM boosters, one per (axis, knot), at the config's settings with early stopping on val."""

    def __init__(self, config: GBTConfig, threads: int, seed: int, log: Callable[[str], None]) -> None:
        self.config, self.log = config, log
        self.params = {
            "objective": "regression", "learning_rate": config.learning_rate, "num_leaves": config.num_leaves,
            "min_data_in_leaf": config.min_data_in_leaf, "feature_fraction": config.feature_fraction,
            "lambda_l2": config.lambda_l2, "seed": seed, "deterministic": True, "force_row_wise": True,
            "num_threads": threads, "verbosity": -1,
        }
        self.iterations: dict[str, int] = {}
        self.prefix = ""

    def fit(self, x: np.ndarray, residual: np.ndarray, x_val: np.ndarray, residual_val: np.ndarray,
            names: tuple[str, ...], axes: tuple[int, ...] = (0, 1), record: bool = True) -> list[list]:
        """[axis][knot] boosters on (x, residual at the knot); an axis outside ``axes`` gets none."""
        import lightgbm

        cfg = self.config
        boosters = []
        for a, axis in enumerate(AXES):
            row = []
            for step in cfg.knot_steps if a in axes else ():
                index = step - 1
                train_set = lightgbm.Dataset(x, residual[:, index, a], feature_name=list(names), params=self.params,
                                             free_raw_data=True)
                val_set = lightgbm.Dataset(x_val, residual_val[:, index, a], reference=train_set)
                callbacks = ([lightgbm.early_stopping(cfg.early_stopping_rounds, verbose=False)]
                             if cfg.early_stopping_rounds > 0 else [])
                try:
                    booster = lightgbm.train(self.params, train_set, num_boost_round=cfg.num_iterations,
                                             valid_sets=[val_set], callbacks=callbacks)
                except lightgbm.basic.LightGBMError as error:  # a setting LightGBM's own checks refuse
                    raise DedError(f"gbt: LightGBM refuses the settings ({_first_line(error)}); see the "
                                   "model block of the gbt config.") from None
                best = booster.best_iteration if booster.best_iteration > 0 else booster.current_iteration()
                row.append(lightgbm.Booster(model_str=booster.model_to_string(num_iteration=best)))
                if record:
                    self.iterations[f"{self.prefix}{axis}_step{step:02d}"] = int(best)
                    self.log(f"gbt: {self.prefix.replace('scene', 'scene round ').replace('_', ' ')}{axis} at step "
                             f"{step} ({step * STEP_DT_S:.1f} s): {best} trees")
            boosters.append(row)
        return boosters


__all__ = ["GBTConfig", "GradientBoostedTrees", "collect_rows", "collect_scene_rows", "spline_matrix"]

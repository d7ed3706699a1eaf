"""Constant-velocity Kalman filter with noise fitted on train: the `cv-kalman` baseline (DESIGN, Baselines).

Each axis (x lateral, y longitudinal) is an independent filter on the state ``[position, velocity]``
with white-noise-acceleration process noise ``q`` (m^2/s^3, the spectral density of the
acceleration) and measurement noise ``r`` (m^2). The filter runs over the 16 history points
(0.2 s apart; invalid points are predicted through without an update), starts at the first valid
point with position variance ``r`` and a broad zero-mean velocity prior, and is then propagated to
the 25 future points. The prediction is one mode: the mean trajectory and, per step, the Gaussian
of the *measured* future position (filter covariance plus ``r``); ``rho = 0`` because the axes are
independent.

Fitting (``CVKalman.fit``) minimises the exact mean Gaussian NLL of the true future at 1..5 s,
computed from the moments of the targets' (history, future) positions. The filter maths and the
fitting search are pure functions in ``kalman_filter``; this module holds the model: its
parameters, forward pass, fitting from a loader and description.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable

import torch
from torch import Tensor

from ded.data.batch import Batch
from ded.errors import DedError
from ded.models.base import Prediction, TrajectoryModel
from ded.models.baselines.kalman_filter import (
    DEFAULT_VELOCITY_PRIOR_VAR_M2_S2,
    FILTER_DTYPE,
    axis_moments,
    filter_history,
    fit_axis,
    on_search_bound,
    predictive_gaussian,
)
from ded.units import FUTURE_POINTS, HORIZON_STEPS, STEP_DT_S

AXES = ("x", "y")  # x lateral, y longitudinal (Batch axis order)
HORIZON_INDICES = tuple(step - 1 for step in HORIZON_STEPS)  # (4, 9, 14, 19, 24)


def _collect_targets(
    batches: Iterable[Batch], partition: str, max_targets: int
) -> tuple[Tensor, Tensor]:
    """History (T, 16, 2) and future at the horizons (T, H, 2), float64, of the partition's targets."""
    histories, futures, total = [], [], 0
    for batch in batches:
        mask = batch.target_mask(partition)
        mask = mask & batch.history_valid.all(dim=-1) & batch.future_valid.all(dim=-1)
        history = batch.history[mask].detach().to("cpu", FILTER_DTYPE)  # (t, 16, 2)
        future = (
            batch.future[mask][:, list(HORIZON_INDICES)].detach().to("cpu", FILTER_DTYPE)
        )  # (t, H, 2)
        take = min(history.shape[0], max_targets - total)
        histories.append(history[:take])
        futures.append(future[:take])
        total += take
        if total >= max_targets:
            break
    if total == 0:
        raise DedError(f"cv-kalman: no {partition} targets to fit the noise parameters on")
    return torch.cat(histories), torch.cat(futures)


# --- the model ------------------------------------------------------------------------------------


class CVKalman(TrajectoryModel):
    """Per-axis constant-velocity Kalman filter; one mode with per-step Gaussians (rho = 0).

    Args:
        q_x: process noise of the lateral axis, white-acceleration spectral density, m^2/s^3.
        q_y: process noise of the longitudinal axis, m^2/s^3.
        r_x: measurement noise variance of the lateral position, m^2.
        r_y: measurement noise variance of the longitudinal position, m^2.
        velocity_prior_var_m2_s2: variance of the zero-mean velocity prior at the first valid
            history point, m^2/s^2 (broad: (100 m/s)^2 by default).

    The defaults are plausible highway values so that an unfitted model is usable; ``fit`` replaces
    them with values fitted on a partition (and ``describe`` says which).
    """

    name = "cv-kalman"
    most_likely = "one mode: the Kalman filter's mean (not in the paper)"

    def __init__(
        self,
        q_x: float = 0.1,
        q_y: float = 1.0,
        r_x: float = 0.05,
        r_y: float = 0.05,
        velocity_prior_var_m2_s2: float = DEFAULT_VELOCITY_PRIOR_VAR_M2_S2,
    ) -> None:
        super().__init__()
        for label, value in (
            ("q_x", q_x),
            ("q_y", q_y),
            ("r_x", r_x),
            ("r_y", r_y),
            ("velocity_prior_var_m2_s2", velocity_prior_var_m2_s2),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(
                    f"cv-kalman: {label} must be a positive finite number, got {value!r}"
                )
        self.register_buffer("q_m2_s3", torch.tensor([q_x, q_y], dtype=FILTER_DTYPE))  # (2,) x, y
        self.register_buffer("r_m2", torch.tensor([r_x, r_y], dtype=FILTER_DTYPE))  # (2,) x, y
        self.register_buffer(
            "velocity_prior_var_m2_s2", torch.tensor(velocity_prior_var_m2_s2, dtype=FILTER_DTYPE)
        )
        # Provenance of the parameters (0 targets and NaN NLL: not fitted).
        self.register_buffer("fit_num_targets", torch.tensor(0, dtype=torch.int64))
        self.register_buffer(
            "fit_partition_code", torch.tensor(-1, dtype=torch.int64)
        )  # -1 none, 3 all
        self.register_buffer(
            "fit_nll", torch.full((2,), float("nan"), dtype=FILTER_DTYPE)
        )  # per axis, nats

    def forward(self, batch: Batch, select: Tensor | None = None, noise_seed: int | None = None) -> Prediction:
        dtype = batch.history.dtype
        device = batch.history.device
        history_m = batch.history.to(FILTER_DTYPE).transpose(-1, -2)  # (B, N, 2, 16)
        valid = batch.history_valid[:, :, None, :]  # (B, N, 1, 16)
        q_m2_s3 = self.q_m2_s3.to(device, FILTER_DTYPE)  # (2,) broadcast over (B, N, 2)
        r_m2 = self.r_m2.to(device, FILTER_DTYPE)
        state = filter_history(
            history_m, valid, q_m2_s3, r_m2, float(self.velocity_prior_var_m2_s2)
        )  # (B, N, 2)
        horizons_s = (
            torch.arange(1, FUTURE_POINTS + 1, dtype=FILTER_DTYPE, device=device) * STEP_DT_S
        )  # (25,)
        mean_m, var_m2 = predictive_gaussian(state, q_m2_s3, r_m2, horizons_s)  # (B, N, 2, 25)
        trajectories = mean_m.transpose(-1, -2)[:, :, None].to(dtype)  # (B, N, 1, 25, 2)
        sigma = var_m2.sqrt().transpose(-1, -2)[:, :, None].to(dtype)  # (B, N, 1, 25, 2)
        probs = torch.ones(*trajectories.shape[:2], 1, dtype=dtype, device=device)  # (B, N, 1)
        rho = torch.zeros(sigma.shape[:-1], dtype=dtype, device=device)  # (B, N, 1, 25)
        return Prediction(trajectories=trajectories, probs=probs, sigma=sigma, rho=rho)

    @classmethod
    def fit(
        cls,
        batches: Iterable[Batch],
        partition: str = "train",
        max_targets: int = 200_000,
        velocity_prior_var_m2_s2: float = DEFAULT_VELOCITY_PRIOR_VAR_M2_S2,
    ) -> CVKalman:
        """A model whose (q, r) per axis minimise the mean Gaussian NLL of the true future at 1..5 s.

        Uses the first ``max_targets`` targets of ``partition`` in the order ``batches`` yields them
        (give a shuffled or strided loader if the order is by time). Per axis: the best point of a
        log-spaced grid (q in 1e-5..1e2 m^2/s^3, r in 1e-6..1e1 m^2, 8 points per decade), then a
        zoomed local grid on (log q, log r) inside the same bounds (4 rounds of 9 x 9, each a quarter
        of the previous spacing: final resolution ~0.002 decade). The objective is exact (moments,
        see ``kalman_filter``), so this costs well under a second whatever the number of
        targets. An optimum on a bound is listed by ``describe`` (``fit_on_bound``) and warned about,
        except r on its lower bound (1 mm standard deviation: smoothed data such as NGSIM's
        longitudinal positions, where the NLL is flat below it).
        """
        history, future = _collect_targets(batches, partition, max_targets)  # (T, 16, 2), (T, H, 2)
        horizons_s = torch.tensor(HORIZON_STEPS, dtype=FILTER_DTYPE) * STEP_DT_S  # (5,) 1..5 s
        moments = [axis_moments(history[..., axis], future[..., axis]) for axis in range(2)]

        fitted, nlls = [], []
        for axis, moments_of_axis in zip(AXES, moments, strict=True):
            log_q, log_r, nll = fit_axis(moments_of_axis, velocity_prior_var_m2_s2, horizons_s)
            for name in on_search_bound(10**log_q, 10**log_r, axis):
                if name != f"r_{axis}_m2 (lower)":  # 1e-6 m^2 is below any position resolution
                    warnings.warn(f"cv-kalman fit: {name} is on its search bound", stacklevel=2)
            fitted.append((10**log_q, 10**log_r))
            nlls.append(nll)

        model = cls(
            q_x=fitted[0][0],
            q_y=fitted[1][0],
            r_x=fitted[0][1],
            r_y=fitted[1][1],
            velocity_prior_var_m2_s2=velocity_prior_var_m2_s2,
        )
        model.fit_num_targets.fill_(history.shape[0])
        model.fit_partition_code.fill_({"train": 0, "val": 1, "test": 2}.get(partition or "all", 3))
        model.fit_nll.copy_(torch.tensor(nlls, dtype=FILTER_DTYPE))
        return model

    def describe(self) -> dict:
        """The noise parameters with their units, and where they come from, for printing beside a result."""
        code = int(self.fit_partition_code)
        fitted = code >= 0
        nll = self.fit_nll.tolist()
        return {
            "model": self.name,
            "q_x_m2_s3": float(self.q_m2_s3[0]),
            "q_y_m2_s3": float(self.q_m2_s3[1]),
            "r_x_m2": float(self.r_m2[0]),
            "r_y_m2": float(self.r_m2[1]),
            "velocity_prior_var_m2_s2": float(self.velocity_prior_var_m2_s2),
            "fitted": fitted,
            "fit_partition": {0: "train", 1: "val", 2: "test", 3: "all"}.get(code),
            "fit_num_targets": int(self.fit_num_targets),
            # Mean NLL of the fitting targets at 1..5 s, nats: per axis and the bivariate total.
            "fit_nll_x": nll[0] if fitted else None,
            "fit_nll_y": nll[1] if fitted else None,
            "fit_nll": nll[0] + nll[1] if fitted else None,
            "fit_horizons_s": [step * STEP_DT_S for step in HORIZON_STEPS],
            "fit_on_bound": [
                name
                for axis, q, r in zip(AXES, self.q_m2_s3.tolist(), self.r_m2.tolist(), strict=True)
                for name in on_search_bound(q, r, axis)
            ]
            if fitted
            else [],
        }

"""What is added to SUMO's positions before they are written: the drivers' lane-keeping wander and the
measurement noise, bounded so that they never make two footprints overlap that SUMO kept apart.

The bound (``keep_footprints_apart``): every pair of vehicles at a frame is kept apart by the axis on
which SUMO separated them more (lateral or longitudinal clearance of their boxes, NGSIM's
front-bumper convention, `ded.sim.footprints`), and each of the two may move at most half that
clearance toward the other along it. The per-row bounds are tightened over a window (a running
minimum of +-`BOUND_WINDOW_FRAMES`) and then smoothed inside it (a geometric mean), which keeps them below every bound
they cover and makes them change smoothly; the displacement is then compressed smoothly into them
(identity up to half the bound), so the recorded motion stays smooth.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import minimum_filter1d

from ded.sim.footprints import near_pairs, pair_clearances
from ded.sim.scenario import ScenarioConfig
from ded.units import FRAME_RATE_HZ

__all__ = ["bounded", "displaced", "displacements", "smoothed_noise"]

BOUND_WINDOW_FRAMES = 15  # 1.5 s: a bound applies this early and late, and changes over this long
REACH_M = 8.0  # pairs whose boxes are further apart than this along the road are not bounded ...
FREE_M = 0.5 * REACH_M  # ... so a bound never exceeds this
TINY_M = 1e-4  # a bound of 0 in the geometric mean
MARGIN_M = 0.01  # kept free of half the clearance: the written positions are rounded to 0.01 ft


def smoothed_noise(rng: np.random.Generator, starts: np.ndarray, n: int, sigma_frames: float) -> np.ndarray:
    """Unit-variance Gaussian-smoothed white noise, independent per block of rows beginning at ``starts``."""
    radius = max(1, int(4.0 * sigma_frames + 0.5))
    taps = np.arange(-radius, radius + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (taps / sigma_frames) ** 2)
    kernel /= np.sqrt(np.sum(kernel**2))
    lengths = np.diff(np.append(starts, n))
    block = np.repeat(np.arange(len(starts)), lengths)
    # Each block gets `radius` samples of its own white noise on each side, so blocks never mix.
    padded_start = np.cumsum(np.r_[0, lengths[:-1] + 2 * radius])
    white = rng.standard_normal(int(lengths.sum() + 2 * radius * len(starts)))
    smooth = np.convolve(white, kernel, mode="same")
    return smooth[padded_start[block] + radius + (np.arange(n) - starts[block])]


def displacements(
    config: ScenarioConfig, first_rows: np.ndarray, lateral_m: np.ndarray, lane: np.ndarray, on_main: np.ndarray,
    behaviour_seed: int, noise_seed: int | None,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The parts of the (lateral, longitudinal) displacement of each row in metres, in the order they
    are added: the wander, then the noise when ``noise_seed`` is given; unbounded (`bounded` keeps
    them apart). Arrays (n,), rows sorted by vehicle, then frame; ``first_rows``: each vehicle's first."""
    n, width = len(lateral_m), config.network.lane_width_m
    dx: list[np.ndarray] = []
    dy: list[np.ndarray] = []
    if config.lane_keeping.wander_m > 0:
        # inside the main lanes: full at the lane centre, fading to 0 at its lines, so that the motion
        # stays continuous through a lane change and the wander never moves a vehicle out of its Lane_ID
        wander = config.lane_keeping.wander_m * smoothed_noise(
            np.random.default_rng(behaviour_seed), first_rows, n,
            config.lane_keeping.wander_correlation_s * FRAME_RATE_HZ)
        half = 0.5 * width
        fade = np.clip(1.0 - np.abs(lateral_m - (lane - 0.5) * width) / half, 0.0, 1.0)
        dx.append(np.where(on_main, fade * np.clip(wander, -0.99 * half, 0.99 * half), 0.0))
    if noise_seed is not None:
        noise, rng = config.noise, np.random.default_rng(noise_seed)
        dy.append(noise.longitudinal_m * smoothed_noise(rng, first_rows, n, noise.correlation_s * FRAME_RATE_HZ))
        lateral_frames = (noise.lateral_correlation_s or noise.correlation_s) * FRAME_RATE_HZ
        dx.append(noise.lateral_m * smoothed_noise(rng, first_rows, n, lateral_frames))
        if noise.white_longitudinal_m > 0 or noise.white_lateral_m > 0:
            dy.append(noise.white_longitudinal_m * rng.standard_normal(n))
            dx.append(noise.white_lateral_m * rng.standard_normal(n))
        if noise.jitter_share > 0:
            hit = rng.random(n) < noise.jitter_share
            dy.append(np.where(hit, noise.jitter_longitudinal_m * rng.standard_normal(n), 0.0))
            dx.append(np.where(hit, noise.jitter_lateral_m * rng.standard_normal(n), 0.0))
        if noise.fast_longitudinal_m > 0:  # drawn last: the versions without it keep their bytes
            dy.append(noise.fast_longitudinal_m * smoothed_noise(
                rng, first_rows, n, noise.fast_correlation_s * FRAME_RATE_HZ))
    return dx, dy


def displaced(
    config: ScenarioConfig, frame: np.ndarray, lateral_m: np.ndarray, along_m: np.ndarray, length_m: np.ndarray,
    width_m: np.ndarray, parts: tuple[list[np.ndarray], list[np.ndarray]],
) -> tuple[np.ndarray, np.ndarray]:
    """(Local_X, Local_Y) in metres: the true positions plus the displacement ``parts`` (`displacements`),
    bounded when the scenario keeps footprints apart, else added part by part as versions 1 and 2 did."""
    x_parts, y_parts = parts
    if not config.keep_footprints_apart:
        local_x, local_y = lateral_m.copy(), along_m.copy()
        for part in x_parts:
            local_x += part
        for part in y_parts:
            local_y += part
        return local_x, local_y
    dx, dy = bounded(frame, lateral_m, along_m, length_m, width_m, sum(x_parts, np.zeros(len(frame))),
                     sum(y_parts, np.zeros(len(frame))))
    return lateral_m + dx, along_m + dy


def _room(
    frame: np.ndarray, x: np.ndarray, y: np.ndarray, length: np.ndarray, width: np.ndarray,
) -> np.ndarray:
    """(4, n): how far each row may move toward -x, +x, -y, +y (metres, <= `FREE_M`) at its own frame."""
    n = len(frame)
    room = np.full((4, n), FREE_M)
    behind, ahead = near_pairs(frame, y, float(length.max(initial=0.0)) + REACH_M)
    lateral, longitudinal = pair_clearances(behind, ahead, x, y, length, width)
    # each of the two may use half the larger clearance (0 where SUMO itself let them overlap)
    half = np.clip(0.5 * np.maximum(lateral, longitudinal) - MARGIN_M, 0.0, FREE_M)
    across = lateral >= longitudinal
    left = np.where(x[behind] <= x[ahead], behind, ahead)
    right = np.where(x[behind] <= x[ahead], ahead, behind)
    np.minimum.at(room[0], right[across], half[across])  # the right one may not move left by more
    np.minimum.at(room[1], left[across], half[across])
    np.minimum.at(room[2], ahead[~across], half[~across])
    np.minimum.at(room[3], behind[~across], half[~across])
    return room


def _smooth_bound(room: np.ndarray) -> np.ndarray:
    """Running minimum over +-W rows, then a triangular geometric mean inside +-W: still <= every bound
    it covers (each value averaged is), and a tightening spread evenly in ratio over the window."""
    w = BOUND_WINDOW_FRAMES
    tight = np.log(np.maximum(minimum_filter1d(room, size=2 * w + 1, axis=-1, mode="nearest"), TINY_M))
    taps = np.r_[np.arange(1, w + 2), np.arange(w, 0, -1)].astype(np.float64)
    taps /= taps.sum()
    padded = np.pad(tight, ((0, 0), (w, w)), mode="edge")
    smooth = np.exp(np.stack([np.convolve(row, taps, mode="valid") for row in padded]))
    return np.where(smooth <= TINY_M * 1.0001, 0.0, smooth)


def _compress(d: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """``d`` where ``d <= bound / 2``, else smoothly toward ``bound`` (never reaching it); d, bound >= 0."""
    knee = 0.5 * bound
    over = np.maximum(d - knee, 0.0)
    safe = np.where(knee > 0, knee, 1.0)
    return np.where(d <= knee, d, knee + knee * np.tanh(over / safe))


def bounded(
    frame: np.ndarray, x: np.ndarray, y: np.ndarray, length: np.ndarray, width: np.ndarray,
    dx: np.ndarray, dy: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The displacements (dx, dy) compressed so that no two boxes that SUMO kept apart at a frame
    (true positions x, y: front bumper, metres) meet once displaced. Rows sorted by vehicle, frame."""
    bound = _smooth_bound(_room(frame, x, y, length, width))
    dx = np.where(dx >= 0, _compress(dx, bound[1]), -_compress(-dx, bound[0]))
    dy = np.where(dy >= 0, _compress(dy, bound[3]), -_compress(-dy, bound[2]))
    return dx, dy

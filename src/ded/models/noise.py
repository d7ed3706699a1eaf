"""Sampling noise keyed per prediction: (recording, vehicle, anchor time, seed) -> the same numbers, always.

At inference, a sampling model's noise for one agent at one anchor is a pure function of that key and
of the position of each number in the sampler's draws; so no prediction depends on the batch size,
the anchor stride, which scenes or agents share a batch, or the order they come in, and the
streaming ``Predictor`` reproduces the batch path exactly. The numbers are a counter-based hash
(SplitMix64 finalizer, in wrapping uint64 arithmetic) turned into standard normals by Box-Muller.
Training keeps torch's global generator (nothing is keyed there).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_TOP53 = np.float64(2.0**-53)


def _mix(x: np.ndarray) -> np.ndarray:
    """SplitMix64's finalizer on uint64 arrays (wrapping arithmetic)."""
    x = x + _GOLDEN
    x = (x ^ (x >> np.uint64(30))) * _M1
    x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


def prediction_keys(recording: Tensor, vehicle_id: Tensor, frame: Tensor, seed: int) -> Tensor:
    """One int64 key per (recording index, vehicle id, anchor frame) and ``seed``; broadcasting shapes."""
    rec, veh, fr = torch.broadcast_tensors(recording.long(), vehicle_id.long(), frame.long())
    with np.errstate(over="ignore"):
        key = _mix(np.full(rec.shape, np.uint64(seed & 0xFFFFFFFFFFFFFFFF), dtype=np.uint64))
        for part in (rec, veh, fr):
            key = _mix(key ^ part.cpu().numpy().astype(np.int64).view(np.uint64))
    return torch.from_numpy(key.view(np.int64).copy()).to(recording.device)


def batch_keys(batch, seed: int) -> Tensor:
    """(B, N) keys of every agent of a batch at its scene's anchor: its time in 0.1 s (``Batch.time_key``, the
    frame number at 10 Hz; so the same traffic recorded at 25 Hz draws the same noise), else its frame."""
    when = batch.frame if getattr(batch, "time_key", None) is None else batch.time_key
    return prediction_keys(batch.recording[:, None], batch.vehicle_id, when[:, None], seed)


class KeyedNoise:
    """Standard normal draws for A agents, each agent's numbers a function of its key only.

    ``normal(shape, draw)`` returns (A, *shape): the ``draw``-th block of numbers of each agent (a
    sampler numbers its draws: x_T is draw 0, the noise of its i-th step draw i + 1).
    """

    def __init__(self, keys: Tensor) -> None:
        if keys.ndim != 1:
            raise ValueError(f"keys must be (A,), got shape {tuple(keys.shape)}")
        self.keys = keys

    def __len__(self) -> int:
        return len(self.keys)

    def subset(self, index: Tensor) -> KeyedNoise:
        """The noise of the agents at ``index`` (a bool mask or indices into these A)."""
        return KeyedNoise(self.keys[index])

    def normal(self, shape: tuple[int, ...], draw: int, dtype=torch.float32, device=None) -> Tensor:
        count = math.prod(shape)
        keys = self.keys.cpu().numpy().view(np.uint64)  # (A,)
        with np.errstate(over="ignore"):
            block = _mix(keys ^ _mix(np.array([draw], dtype=np.uint64) + np.uint64(0x5851F42D4C957F2D)))  # (A,)
            counters = np.arange(2 * count, dtype=np.uint64)  # two uniforms per normal
            bits = _mix(block[:, None] ^ _mix(counters)[None, :])  # (A, 2 * count)
        uniform = ((bits >> np.uint64(11)).astype(np.float64) + 0.5) * _TOP53  # in (0, 1)
        u1, u2 = uniform[:, 0::2], uniform[:, 1::2]
        normal = np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)  # (A, count)
        out = torch.from_numpy(normal.reshape(len(keys), *shape))
        return out.to(device=device or self.keys.device, dtype=dtype)

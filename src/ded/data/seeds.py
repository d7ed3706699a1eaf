"""Simulator seeds: which are for training corpora and which are kept for evaluation.

`ded simulate` is deterministic: a (scenario, seed, demand) gives the same bytes on every machine,
and recording 0 of a seed is the same whatever ``--recordings`` is, so a shorter run of a seed is the
first minutes of the longer one. A model pretrained on a seed's recordings has therefore seen (the
train partition of) every later simulation with that seed. Seeds from ``EVALUATION_SEED_START`` up
are reserved for evaluation: the demo, the tests' unseen recordings and the documentation's figures
use them, and no pretraining corpus does (the bench refuses to pretrain on them, and the shipped
model's card lists the recordings it was pretrained on, all below it). `ded demo --train` trains
a throwaway model on its own simulation's train partition and scores it on that recording's test
partition, as any split of one recording does; that model is never shipped.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

EVALUATION_SEED_START = 1000  # seeds >= this are evaluation-only; training corpora use 0 .. 999
DEMO_SEED = EVALUATION_SEED_START  # `ded demo`'s default

# the stem `ded simulate` gives a recording: <scenario>-v<version>-seed<seed>[-demand<level>]-rec<index>
SIMULATED_NAME = re.compile(
    r"(?P<scenario>.+)-v(?P<version>\d+)-seed(?P<seed>\d+)(-demand(?P<demand>[0-9.]+))?-rec(?P<index>\d+)"
)


@dataclass(frozen=True)
class SimulatedRecording:
    """What a simulated recording's name says about how it was made."""

    scenario: str
    version: int
    seed: int
    demand: float  # a multiple of the scenario's own demand (1 when the name has none)
    index: int  # the recording's index within its run (rec<index>)


def is_evaluation_seed(seed: int) -> bool:
    """Whether ``seed`` is reserved for evaluation (never for a training corpus)."""
    return seed >= EVALUATION_SEED_START


def parse_simulated_name(name: str) -> SimulatedRecording | None:
    """The scenario, version, seed, demand and index in a recording's name, or None when `ded
    simulate` did not name it (a real NGSIM recording, say)."""
    match = SIMULATED_NAME.fullmatch(name)
    if match is None:
        return None
    return SimulatedRecording(match["scenario"], int(match["version"]), int(match["seed"]),
                              float(match["demand"]) if match["demand"] else 1.0, int(match["index"]))


def is_simulated(recording_name: str) -> bool:
    """Whether a cache recording was written by `ded simulate` (by the name it gives its files)."""
    return SIMULATED_NAME.fullmatch(recording_name) is not None

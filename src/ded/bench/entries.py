"""What the bench runs: its settings and the rows of the paper's tables.

The rows: Table I is every model of the registry, Table III the ablations.

The labels come from ``ded.models.registry`` and each model says how it picks its most likely
prediction (``TrajectoryModel.most_likely``); this file keeps only what is the bench's own: the
paper's figures beside ours and the ablation variants.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from ded.evaluation.paired import DEFAULT_RULE, VerdictRule
from ded.models.ded.base import SCENE_TREES as SCENE_TREES_SETTINGS
from ded.models.registry import ARCHITECTURES, SAMPLING
from ded.training.config import TrainBudget


@dataclass(frozen=True)
class Entry:
    """One row of the paper's tables: how to build, train and label it."""

    name: str
    label: str
    table: str  # "I" or "III"
    arch: str | None  # a trainable architecture, or None for an untrained baseline (cv, cv-kalman)
    preset: str | None = None
    overrides: tuple[str, ...] = ()
    paper: tuple[float, ...] | None = None  # the paper's RMSE (m) at 1..5 s on full NGSIM
    derived_from: str | None = None  # an entry whose trained model this one re-uses (no training of its own)
    # a derived entry that takes its parent's model with ``joint.resolve_overlaps`` on (ded.models.overlaps)
    # instead of tuning its calibration
    resolve_overlaps: bool = False


# the paper's Table I, RMSE (m) at 1..5 s on full NGSIM; a model it does not have gets no figures
PAPER_RMSE = {
    "cv": (0.73, 1.78, 3.13, 4.78, 6.68),
    "vlstm": (0.68, 1.65, 2.91, 4.46, 6.27),
    "cslstm": (0.61, 1.27, 2.09, 3.10, 4.37),
    "cslstm-m": (0.62, 1.29, 2.13, 3.20, 4.52),
    "pecnet": (0.53, 1.13, 1.90, 2.96, 4.26),
    "mid": (0.48, 1.01, 1.75, 2.84, 3.99),
    "ded": (0.32, 0.83, 1.59, 2.46, 3.52),
}
ABLATIONS = (
    Entry("ded-variant1", "variant 1 (without EP)", "III", "ded", "ded-cpu", ("model.variant=variant1",),
          paper=(0.45, 1.04, 1.78, 2.71, 3.84)),
    Entry("ded-variant2", "variant 2 (without ED)", "III", "ded", "ded-cpu", ("model.variant=variant2",),
          paper=(0.51, 1.07, 2.06, 3.04, 4.33)),
    Entry("ded-variant3", "variant 3 (without both)", "III", "ded", "ded-cpu", ("model.variant=variant3",),
          paper=(0.59, 1.30, 2.23, 3.25, 4.47)),
)
# DED's model with its calibration (temperature, EP-logit weight) chosen on val; the row called DED
# keeps the paper's rule
TUNED = Entry("ded-tuned", "DED (calibration tuned on val)", "I", "ded", "ded-cpu", derived_from="ded")
# `ded-joint` on a fitted base model (``DEDConfig.base``): the network learns the residual of the trees'
# or the IDM rollout's path (issue 33; docs/joint.md); the trees' base trains without the lateral mirror
ON_BASES = (
    Entry("ded-joint-gbt", "DED + road ahead, joint, on GBT (ours)", "I", "ded-joint", "ded-joint-cpu",
          ("model.base=gbt", "train.mirror_lateral=false")),
    Entry("ded-joint-idm", "DED + road ahead, joint, on IDM (ours)", "I", "ded-joint", "ded-joint-cpu",
          ("model.base=idm",)),
    Entry("ded-joint-gbt-tuned", "DED + road ahead, joint, on GBT (calibration tuned on val)", "I", "ded-joint",
          "ded-joint-cpu", ("model.base=gbt", "train.mirror_lateral=false"), derived_from="ded-joint-gbt"),
)
# the same trained models with the scene's most likely futures pushed apart where their footprints meet
# (``joint.resolve_overlaps``, at inference; docs/joint.md "Overlaps resolved")
RESOLVED = (
    Entry("ded-ahead-resolved", "DED + road ahead (overlaps resolved)", "I", "ded-ahead", "ded-ahead-cpu",
          derived_from="ded-ahead", resolve_overlaps=True),
    Entry("ded-joint-gbt-resolved", "DED + road ahead, joint, on GBT (tuned, overlaps resolved)", "I", "ded-joint",
          "ded-joint-cpu", ("model.base=gbt", "train.mirror_lateral=false"), derived_from="ded-joint-gbt-tuned",
          resolve_overlaps=True),
)
# `ded-joint-gbt` trained with the penalty on its decoded scene futures' footprints meeting
# (``joint.overlap_weight``, 50: chosen on val, docs/joint.md "Overlaps in training"), with its calibration
# tuned on val, and that with the overlaps left resolved at inference
APART = ("model.base=gbt", "train.mirror_lateral=false", "model.joint.overlap_weight=50")
TRAINED_APART = (
    Entry("ded-joint-gbt-apart", "DED + road ahead, joint, on GBT, trained apart (ours)", "I", "ded-joint",
          "ded-joint-cpu", APART),
    Entry("ded-joint-gbt-apart-tuned", "DED + road ahead, joint, on GBT, trained apart (calibration tuned on val)",
          "I", "ded-joint", "ded-joint-cpu", APART, derived_from="ded-joint-gbt-apart"),
    Entry("ded-joint-gbt-apart-resolved", "DED + road ahead, joint, on GBT, trained apart (tuned, overlaps resolved)",
          "I", "ded-joint", "ded-joint-cpu", APART, derived_from="ded-joint-gbt-apart-tuned", resolve_overlaps=True),
)
# the scene in the trees (issue 33): `gbt` whose trees also read each agent's leader's features and, for two
# more rounds, the leader's future as the round before predicted it (``GBTConfig.scene_rounds``; docs/joint.md,
# "The scene in the trees"), and `ded-joint-gbt-apart` on those trees (``base: gbt-scene``, the same settings)
SCENE_APART = ("model.base=gbt-scene", "train.mirror_lateral=false", "model.joint.overlap_weight=50")
SCENE_TREES = (
    Entry("gbt-scene", "GBT reading the leader's predicted future (ours)", "I", "gbt", "gbt-cpu",
          tuple(f"model.{name}={str(value).lower()}" for name, value in SCENE_TREES_SETTINGS.items())),
    Entry("ded-joint-gbt-scene-apart", "DED + road ahead, joint, on the scene's GBT, trained apart (ours)", "I",
          "ded-joint", "ded-joint-cpu", SCENE_APART),
    Entry("ded-joint-gbt-scene-apart-tuned", "DED + road ahead, joint, on the scene's GBT, trained apart "
          "(calibration tuned on val)", "I", "ded-joint", "ded-joint-cpu", SCENE_APART,
          derived_from="ded-joint-gbt-scene-apart"),
)
ENTRIES: tuple[Entry, ...] = tuple(
    Entry(a.name, a.label, "I", a.name if a.trained else None, a.preset, paper=PAPER_RMSE.get(a.name))
    for a in ARCHITECTURES.values()
) + (TUNED,) + ON_BASES + RESOLVED + TRAINED_APART + SCENE_TREES + ABLATIONS
ENTRY_NAMES = tuple(entry.name for entry in ENTRIES)
# table II: the paper's relative FLOPs and parameters (DED = 1)
PAPER_COMPLEXITY = {"ded": (1.0, 1.0), "pecnet": (1.07, 6.12), "mid": (5.61, 2.94)}
SAMPLING_MODELS = SAMPLING  # the registry's models that sample: scored with DDIM and, on a subsample, with DDPM


def entry_named(name: str) -> Entry:
    return next(e for e in ENTRIES if e.name == name)


# --quick: the whole pipeline on a tiny budget (CI); numbers from it are not results. Every default
# that --quick changes is here: each training run's budget, and the bench settings below.
QUICK_BUDGET = TrainBudget(max_steps=2, max_train_scenes=12, val_max_scenes=6, val_every_steps=0, lr_warmup_steps=1)
QUICK_SETTINGS = {"latency_agents": 20, "latency_repeats": 1, "latency_warmup": 1, "bootstrap": 100,
                  "tune_stride": 50}  # BenchSettings fields


@dataclass(frozen=True)
class BenchSettings:
    """One bench: its data, budget (optimiser steps, the same for every learned model), seeds, and
    optionally the simulated cache every learned model is pretrained on first."""

    data: Path
    out: Path
    name: str
    steps_per_model: int = 3000
    max_minutes_per_model: float = 25.0  # a safety cap on each training run (the tables say if one hit it)
    seed: int = 0
    extra_seeds: tuple[int, ...] = ()  # further seeds for the seed_models, each reported
    seed_models: tuple[str, ...] = ("ded",)
    pretrain_data: Path | None = None  # a simulated cache: pretrain every learned model there first
    pretrain_steps: int = 3000
    # where the pretraining runs go (default OUT/pretrain): the folds of `--folds` share their parent's, since a
    # pretraining depends on the simulated cache, the config, the steps and the seed, never on the fold
    pretrain_out: Path | None = None
    test_stride: int = 1
    ddpm_stride: int = 20
    models: tuple[str, ...] = ENTRY_NAMES
    results: Path | None = None
    quick: bool = False
    batch_size: int = 16
    bootstrap: int = 1000
    latency_agents: int = 100
    latency_repeats: int = 10
    latency_warmup: int = 3  # untimed passes before the timed ones
    tune_stride: int = 10  # val anchor stride of DED's calibration tuning
    command: str = ""
    merge: tuple[Path, ...] = ()  # other output folders of the same bench whose finished entries join the tables
    verdict: VerdictRule = DEFAULT_RULE  # how the tables' paired verdicts are decided (not part of a row's key)
    floor: Path | None = None  # a `ded simulate --forks` report shown beside CV in Table I (not part of a row's key)

    def train_budget(self, seed: int, steps: int) -> TrainBudget:
        """The typed budget of one training run of this bench: ``steps`` optimiser steps (the entry's, or
        the pretraining's) within the time cap, with ``seed``; with ``quick``, ``QUICK_BUDGET``'s instead."""
        if self.quick:
            return replace(QUICK_BUDGET, seed=seed)
        return TrainBudget(seed=seed, max_steps=steps, max_minutes=self.max_minutes_per_model)

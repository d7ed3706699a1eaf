"""How much of the 5 s error is the leader's future? Trees with and without where the leader will be.

Issue 33's premise: a follower's future is decided by where its leader *will be*. This probe measures
how much that is worth on val, with the `gbt` baseline's features and trees (``gbt_features``,
LightGBM at `gbt`'s settings), one booster per axis at 5 s, CV residuals as `gbt` fits them:

- ``trees``: `gbt`'s features alone (the `gbt` row at its 5 s knot);
- ``+ leader, predicted``: plus the same-lane leader's residual from constant velocity at 1..5 s as
  the first trees predict it (one booster per step and axis), and the gap to it at 1..5 s were this
  agent to keep its speed: a cascade, the second trees reading the first trees' futures of the leader.
  The first trees' train-partition predictions are cross-fitted (two halves of each recording in time,
  as `gbt`'s scene rounds: scenes a few anchors apart hold the same vehicles), so the
  second trees learn from predictions as noisy as those they will see; val is predicted by first trees
  fitted on the whole train partition. ``--rounds R`` repeats it (the leader's round r-1 prediction);
- ``+ leader, recorded`` (an oracle): the leader's recorded future instead, the most that reading the
  leader's future can give to trees of this kind.

Every row is scored on the same val targets (RMSE at 5 s, m, with constant velocity's beside).
Diagnostics, not a ranking: val only, never test.

    python benchmarks/leader_future_probe.py --data CACHE --out benchmarks/out/leader-future-probe-v3.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from ded.data.batch import Batch
from ded.data.cache import TrajectoryCache
from ded.data.scenes import SceneDataset, scene_loader
from ded.models.baselines.gbt import GBTConfig
from ded.models.baselines.gbt_features import FEATURE_NAMES, scene_features_and_leaders, time_halves
from ded.models.features import last_step_velocity
from ded.models.paths import constant_velocity_path
from ded.provenance import provenance

STEPS = (5, 10, 15, 20, 25)  # 1..5 s
PARTITION = {"train": 0, "val": 1}


KINEMATICS = ("vy_fit_1s", "vy_fit_2s", "vy_fit_3s_quadratic", "ay_fit_3s_quadratic", "vx_fit_1s", "vx_fit_2s")


def _fit(history: torch.Tensor, valid: torch.Tensor, points: int, degree: int) -> torch.Tensor:
    """Least-squares polynomial of ``degree`` through the last ``points`` history points (B, N, 16, 2),
    per axis: (B, N, 2, degree + 1) coefficients in powers of the time from the anchor (s); NaN where a
    point is missing."""
    t = (torch.arange(points, dtype=torch.float64) - (points - 1)) * 0.2  # (P,) s, 0 at the anchor
    design = torch.stack([t ** d for d in range(degree + 1)], dim=-1)  # (P, D)
    solve = torch.linalg.pinv(design)  # (D, P)
    window = history[..., -points:, :].double()  # (B, N, P, 2)
    coefficients = torch.einsum("dp,bnpa->bnad", solve, window)
    full = valid[..., -points:].all(dim=-1)  # (B, N)
    return torch.where(full[..., None, None], coefficients, float("nan"))


def smoothed_kinematics(batch: Batch) -> torch.Tensor:
    """(B, N, 6) velocities (and the longitudinal acceleration) fitted by least squares over the last 1, 2
    and 3 s of history (``KINEMATICS``), less noisy than the last-step difference the CV rule uses."""
    h, v = batch.history, batch.history_valid & batch.agent_valid[..., None]
    one, two, three = _fit(h, v, 6, 1), _fit(h, v, 11, 1), _fit(h, v, 16, 2)
    return torch.stack([one[..., 1, 1], two[..., 1, 1], three[..., 1, 1], 2 * three[..., 1, 2],
                        one[..., 0, 1], two[..., 0, 1]], dim=-1)


def collect(cache: TrajectoryCache, partition: str, stride: int, batch_size: int, max_scenes: int | None) -> dict:
    """Every present agent of the partition's scenes: features, CV residuals, whether it is a target of
    the partition, its leader's row (-1: none), the scene's number, and its anchor position and velocity."""
    dataset = SceneDataset(cache, partition, stride=stride, max_scenes=max_scenes)
    parts: dict[str, list] = {k: [] for k in ("features", "kinematics", "residual", "target", "leader", "scene", "y",
                                               "vy", "has", "recording", "frame", "partition")}
    rows = scenes = 0
    for batch in scene_loader(dataset, batch_size=batch_size):
        present = batch.agent_valid
        velocity = last_step_velocity(batch.history, batch.history_valid)  # (B, N, 2)
        residual = batch.future - constant_velocity_path(velocity)  # (B, N, 25, 2)
        has = batch.future_valid[..., [s - 1 for s in STEPS]]  # (B, N, 5)
        features, lead = scene_features_and_leaders(batch)  # lead: the agent `leader_gap_m` measures
        row = torch.full(present.shape, -1, dtype=torch.long)
        row[present] = torch.arange(int(present.sum())) + rows
        lead_row = torch.where(lead >= 0, row.gather(1, lead.clamp(min=0)), -1)
        parts["features"].append(features[present].double().numpy())
        parts["kinematics"].append(smoothed_kinematics(batch)[present].double().numpy())
        parts["residual"].append(residual[present][:, [s - 1 for s in STEPS]].double().numpy())
        parts["target"].append(batch.target_mask(partition)[present].numpy())
        parts["leader"].append(lead_row[present].numpy())
        scene = torch.arange(present.shape[0])[:, None].expand_as(present) + scenes
        parts["scene"].append(scene[present].numpy())
        parts["y"].append(batch.position[..., 1][present].double().numpy())
        parts["vy"].append(velocity[..., 1][present].double().numpy())
        parts["has"].append(has[present].numpy())
        parts["recording"].append(batch.recording[:, None].expand_as(present)[present].numpy())
        parts["frame"].append(batch.frame[:, None].expand_as(present)[present].numpy())
        parts["partition"].append(batch.partition[present].numpy())
        rows += int(present.sum())
        scenes += present.shape[0]
    return {k: np.concatenate(v) for k, v in parts.items()} | {"scenes": scenes}


def leader_columns(rows: dict, leader_residual: np.ndarray) -> np.ndarray:
    """(T, 10) per agent: its leader's longitudinal residual at 1..5 s (``leader_residual`` (T, 5), by row)
    and the gap to the leader at 1..5 s were this agent to keep its speed (the leader on its given path)."""
    lead = rows["leader"]
    ok = lead >= 0
    t = np.asarray(STEPS) * 0.2
    out = np.full((len(lead), 10), np.nan)
    lr = leader_residual[lead[ok]]  # (t, 5)
    leader_y = rows["y"][lead[ok], None] + rows["vy"][lead[ok], None] * t + lr
    own_y = rows["y"][ok, None] + rows["vy"][ok, None] * t
    out[ok, :5] = lr
    out[ok, 5:] = leader_y - own_y
    return out


class Trees:
    """One LightGBM booster per (step, axis) at `gbt`'s settings."""

    def __init__(self, config: GBTConfig, threads: int, seed: int) -> None:
        self.params = {"objective": "regression", "learning_rate": config.learning_rate,
                       "num_leaves": config.num_leaves, "min_data_in_leaf": config.min_data_in_leaf,
                       "seed": seed, "deterministic": True, "force_row_wise": True, "num_threads": threads,
                       "verbosity": -1}
        self.rounds, self.stop = config.num_iterations, config.early_stopping_rounds
        self.max_rows = config.max_train_rows

    def fit_predict(self, x, y, x_val, y_val, predict: list[np.ndarray], steps=None, axes=(0, 1)):
        """Fit on (x, y[:, step, axis]) early-stopped on val; returns for each array of ``predict`` its
        predictions (len, 5, 2) (NaN at steps and axes not fitted)."""
        import lightgbm

        if len(x) > self.max_rows:
            pick = np.linspace(0, len(x) - 1, self.max_rows).round().astype(np.int64)
            x, y = x[pick], y[pick]
        out = [np.full((len(p), len(STEPS), 2), np.nan) for p in predict]
        for s in range(len(STEPS)) if steps is None else steps:
            for a in axes:
                train = lightgbm.Dataset(x, y[:, s, a], params=self.params, free_raw_data=True)
                val = lightgbm.Dataset(x_val, y_val[:, s, a], reference=train)
                booster = lightgbm.train(self.params, train, num_boost_round=self.rounds, valid_sets=[val],
                                         callbacks=[lightgbm.early_stopping(self.stop, verbose=False)])
                for o, p in zip(out, predict, strict=True):
                    o[:, s, a] = booster.predict(p, num_iteration=booster.best_iteration or None)
        return out


def rmse_5s(predicted: np.ndarray, residual: np.ndarray) -> float:
    """RMSE at 5 s of predicted residuals (T, 5, 2) against the true ones (the CV part cancels)."""
    return float(np.sqrt(((predicted[:, -1] - residual[:, -1]) ** 2).sum(-1).mean()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--train-stride", type=int, default=2)
    parser.add_argument("--val-stride", type=int, default=10)
    parser.add_argument("--max-scenes", type=int, default=None, help="at most this many scenes per partition")
    parser.add_argument("--rounds", type=int, default=1, help="cascade rounds (each reads the round before)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    started = time.perf_counter()
    cache = TrajectoryCache.open(args.data)
    train = collect(cache, "train", args.train_stride, 16, args.max_scenes)
    val = collect(cache, "val", args.val_stride, 16, args.max_scenes)
    trees = Trees(GBTConfig(), args.threads, args.seed)
    tt, vt = train["target"], val["target"]
    y_train, y_val = train["residual"][tt], val["residual"][vt]
    cv = float(np.sqrt((val["residual"][vt][:, -1] ** 2).sum(-1).mean()))
    report: dict = {"data": str(args.data), "cache_key": cache.meta["key"], "train_scenes": train["scenes"],
                    "val_scenes": val["scenes"], "train_targets": int(tt.sum()), "val_targets": int(vt.sum()),
                    "leader_share_val": float((val["leader"][vt] >= 0).mean()),
                    # a leader of the train partition is predicted by trees fitted on it (at nearby anchors)
                    "leader_in_train_share_val": float((val["partition"][val["leader"][vt & (val["leader"] >= 0)]]
                                                        == PARTITION["train"]).mean()),
                    "features": list(FEATURE_NAMES), "cv_rmse_5s_m": cv, "rows": {}}

    def fit_rows(x, xv, label):
        (pred,) = trees.fit_predict(x[tt], y_train, xv[vt], y_val, [xv[vt]], steps=[len(STEPS) - 1])
        report["rows"][label] = round(rmse_5s(pred, y_val), 4)
        print(f"{label}: RMSE at 5 s {report['rows'][label]:.3f} m (CV {cv:.3f})", flush=True)

    def leader_features(rows, columns):  # the leader's own columns (NaN where there is none)
        out = np.full((len(rows["leader"]), columns.shape[1]), np.nan)
        ok = rows["leader"] >= 0
        out[ok] = columns[rows["leader"][ok]]
        return out

    def recorded(rows):  # the leader's recorded longitudinal residuals (NaN where its future is not recorded)
        return np.where(rows["has"], rows["residual"][..., 1], np.nan)

    kin_train = np.hstack([train["kinematics"], train["kinematics"] - train["vy"][:, None]])
    kin_val = np.hstack([val["kinematics"], val["kinematics"] - val["vy"][:, None]])
    own_train = np.hstack([train["features"], kin_train])
    own_val = np.hstack([val["features"], kin_val])
    scene_train = np.hstack([own_train, leader_features(train, own_train)])
    scene_val = np.hstack([own_val, leader_features(val, own_val)])
    designs = {"trees": (train["features"], val["features"]),
               "+ smoothed kinematics": (own_train, own_val),
               "+ smoothed kinematics + the leader's features": (scene_train, scene_val)}
    for label, (x_train, x_val) in designs.items():
        fit_rows(x_train, x_val, label)
        fit_rows(np.hstack([x_train, leader_columns(train, recorded(train))]),
                 np.hstack([x_val, leader_columns(val, recorded(val))]), f"{label}, + leader, recorded")
    # the cascade on the richest design: first trees' predictions of every present agent, cross-fitted on train
    fold = time_halves(train["recording"], train["frame"], tt)  # as gbt's scene rounds cross-fit
    prev_train, prev_val = None, None
    for r in range(1, args.rounds + 1):
        def design(x, rows, prev):
            return x if prev is None else np.hstack([x, leader_columns(rows, prev)])
        x_all, xv_all = design(scene_train, train, prev_train), design(scene_val, val, prev_val)
        lead_train = np.full((len(fold), len(STEPS)), np.nan)
        for k in (0, 1):
            fit = tt & (fold != k)
            (held,) = trees.fit_predict(x_all[fit], train["residual"][fit], xv_all[vt], y_val, [x_all[fold == k]],
                                        axes=(1,))
            lead_train[fold == k] = held[..., 1]
        (lead_val,) = trees.fit_predict(x_all[tt], y_train, xv_all[vt], y_val, [xv_all], axes=(1,))
        prev_train, prev_val = lead_train, lead_val[..., 1]
        fit_rows(design(scene_train, train, prev_train), design(scene_val, val, prev_val),
                 f"+ smoothed kinematics + the leader's features, + leader, predicted (round {r})")
    report["seconds"] = round(time.perf_counter() - started, 1)
    report["command"] = "python benchmarks/leader_future_probe.py " + " ".join(argv if argv is not None else sys.argv[1:])
    report["provenance"] = provenance()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out} ({report['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

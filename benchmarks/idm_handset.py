"""The fitted `idm` against hand-set IDM parameters on the same val scenes (issue 33's reference rollouts).

Usage:
  python benchmarks/idm_handset.py --data CACHE --checkpoint RUN/best.pt [--out benchmarks/out/idm-handset.json]

The val scenes are the ones `ded train` validates a fitted model on by default (stride 10, at most 200
scenes). Rows: the checkpoint as fitted (its rules and parameters); the issue's hand-set rollout (a = 0.5
m/s^2, b = 1.0 m/s^2, T = 0.6 s, s0 = 1.5 m, speeds over the last second, the front agent of each lane
holding its speed; v0 is not given there: 40 m/s here, above every speed seen, so the free-road term
hardly acts); the same with textbook T = 1.2 s, s0 = 2.5 m. Lanes and lateral positions are kept in
every row. RMSE (m) of the val targets at 1..5 s, pooled.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ded.data.cache import TrajectoryCache
from ded.data.scenes import SceneDataset, scene_loader
from ded.io import write_result_json
from ded.models.baselines.idm import SceneState
from ded.models.baselines.idm_rollout import FRONT_RULES
from ded.models.checkpoint import load_model
from ded.provenance import provenance

HAND_SET = {"hand-set (T 0.6 s, s0 1.5 m)": (0.6, 1.5), "textbook (T 1.2 s, s0 2.5 m)": (1.2, 2.5)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, type=Path)
    parser.add_argument("--checkpoint", required=True, type=Path, help="a fitted idm run's best.pt")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/idm-handset.json"))
    args = parser.parse_args(argv)
    cache = TrajectoryCache.open(args.data)
    model, payload = load_model(args.checkpoint)
    window = int(model.speed_window)
    val = [(SceneState.of(b, sorted({1, window, 5})), b.future[b.agent_valid].double().numpy(),
            b.target_mask("val")[b.agent_valid].numpy())
           for b in scene_loader(SceneDataset(cache, "val", stride=10, max_scenes=200), batch_size=8)]

    def rmse(front: str, speed_window: int, shrink: float, lateral_decay_s: float | None = None) -> list[float]:
        error = np.concatenate([(model.rollout(s, front, speed_window, shrink, lateral_decay_s) - f)[t]
                                for s, f, t in val])
        return np.sqrt(np.mean(np.sum(error[:, 4::5] ** 2, axis=-1), axis=0)).round(3).tolist()

    rows = {"fitted": rmse(FRONT_RULES[int(model.front_rule)], window, float(model.shrink))}
    fitted = model.class_params.clone()
    for label, (headway, jam) in HAND_SET.items():
        table = fitted.clone()
        table[:, 0], table[:, 1], table[:, 2], table[:, 3], table[:, 4] = 40.0, headway, jam, 0.5, 1.0
        model.class_params = table
        rows[label] = rmse("hold", 5, 0.0, lateral_decay_s=0.0)  # lateral positions kept
    model.class_params = fitted
    for label, values in rows.items():
        print(f"{label:32s} " + " / ".join(f"{v:.2f}" for v in values))
    write_result_json({"what": "val RMSE (m) at 1..5 s of IDM rollouts, val stride 10, at most 200 scenes",
                       "data": str(args.data), "checkpoint": str(args.checkpoint), "model": model.describe(),
                       "targets": int(sum(int(t.sum()) for _, _, t in val)), "rows": rows, **provenance()}, args.out)
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

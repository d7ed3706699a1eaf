"""DED's calibration tuned on val: the temperature and the weight of EP's logits that minimise the
val RMSE at 5 s of the most likely mode (the row `DED (calibration tuned on val)`; the row called DED
keeps the paper's rule, the density alone).

``probs = softmax(-NLL / temperature + logit_weight * log_softmax(logits))`` (``calibrate``): with
``logit_weight = 0`` the choice is the paper's Select whatever the temperature; a large weight
approaches EP's own ranking. Every candidate's trajectory, NLL and logit are computed once per val
scene, then every grid point is scored on them, so the grid costs one pass.
"""

from __future__ import annotations

import itertools

import torch

from ded.data.scenes import SceneDataset, scene_loader
from ded.models.ded.calibration import calibrate
from ded.models.ded.model import DED, require_full_ded

TEMPERATURES = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
LOGIT_WEIGHTS = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 16.0)


@torch.inference_mode()
def tune_calibration(model: DED, dataset: SceneDataset, batch_size: int = 8, seed: int = 0,
                     temperatures=TEMPERATURES, logit_weights=LOGIT_WEIGHTS) -> dict:
    """Grid search on ``dataset`` (a val partition) for the calibration of a full DED.

    Returns ``{"best": {"temperature", "logit_weight", "val_rmse_5s_m"}, "paper": the paper's rule's
    val RMSE at 5 s, "grid": [...], "targets": n}``; ties go to the paper's rule, then to the smaller
    logit weight.
    """
    require_full_ded(model, "calibration tuning needs")
    torch.manual_seed(seed)
    model.eval()
    grid = list(itertools.product(temperatures, logit_weights))
    squared = torch.zeros(len(grid), dtype=torch.float64)
    targets = 0
    for batch in scene_loader(dataset, batch_size=batch_size):
        mask = batch.target_mask(dataset.partition)
        if not mask.any():
            continue
        inputs = model.encode(batch, mask, noise_seed=seed)
        endpoints, logits, nll, _ = model.scored_proposals(inputs)  # (A, K, 2), (A, K), (A, K)
        mu, _, _ = model.decode(inputs, endpoints, model.calibrated_probs(nll, logits))  # (A, K, 25, 2)
        # the targets' rows (a `ded-joint` decodes its whole scenes, its neighbours read at the model's setting)
        mu, nll, logits = inputs.chosen(mu), inputs.chosen(nll), inputs.chosen(logits)
        error = (mu[:, :, -1] - batch.future[mask][:, None, -1]).square().sum(-1).double()  # (A, K) at 5 s
        for index, (temperature, weight) in enumerate(grid):
            choice = calibrate(nll, logits, temperature, weight).argmax(-1)
            squared[index] += error.gather(1, choice[:, None]).sum()
        targets += int(mask.sum())
    if targets == 0:
        raise ValueError(f"no {dataset.partition} targets to tune the calibration on")
    rmse = (squared / targets).sqrt()
    rows = [{"temperature": t, "logit_weight": w, "val_rmse_5s_m": round(float(r), 4)}
            for (t, w), r in zip(grid, rmse, strict=True)]
    paper = min(r["val_rmse_5s_m"] for r in rows if r["logit_weight"] == 0.0)
    best = min(rows, key=lambda r: (r["val_rmse_5s_m"], r["logit_weight"] != 0.0, r["logit_weight"]))
    return {"best": best, "paper_rule_val_rmse_5s_m": paper, "grid": rows, "targets": targets,
            "partition": dataset.partition, "stride": dataset.stride}


__all__ = ["LOGIT_WEIGHTS", "TEMPERATURES", "tune_calibration"]

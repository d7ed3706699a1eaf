"""Where DED's error comes from: its stages scored one by one, with oracles beside them.

A diagnostic, never a ranking: several rows use the ground truth (marked ``oracle``). For every
scored target of a partition, the 5-s trajectory of each row is decoded by the same TP and its error
pooled as RMSE at 1..5 s (PROTOCOL section 4), over all targets and split into those that change
lane within the 5 s (lateral displacement at 5 s beyond ``LANE_CHANGE_M``, the rule of CS-LSTM's
manoeuvre labels) and those that keep it.

Rows (each a choice of endpoint, then TP decoded from it, unless said otherwise):

- ``cv``: constant velocity (no model);
- ``tp_true_endpoint`` (oracle): TP decoded from the true endpoint, the most TP can do;
- ``nearest_candidate`` (oracle): of TP's K decoded modes, the one nearest the truth at 5 s;
- ``ep_nearest_endpoint`` (oracle): EP's K raw endpoints, the nearest one: the root mean square of
  its distance to the truth at 5 s (an endpoint error). The mean of that distance, minFDE@K as the
  field defines it, is ``min_fde_m`` beside the rows;
- ``calibrated`` (the DED row): the candidate of highest calibrated probability (paper's Select);
- ``ep_logits``: the candidate EP's own logits rank first;
- ``ed_mean``: the mean of ED's M samples, as the endpoint.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ded.data.scenes import SceneDataset, scene_loader
from ded.models.baselines.cv import ConstantVelocity
from ded.models.ded.model import DED, require_full_ded
from ded.units import HORIZON_STEPS

LANE_CHANGE_M = 1.8  # as cslstm's manoeuvre labels (CSLSTMConfig.lane_change_m)
ROWS = {
    "cv": "constant velocity",
    "tp_true_endpoint": "TP decoded from the true endpoint (oracle)",
    "nearest_candidate": "the decoded candidate nearest the truth at 5 s (oracle)",
    "ep_nearest_endpoint": "EP's nearest raw endpoint, root mean square at 5 s (oracle; endpoint error)",
    "calibrated": "the calibrated choice: lowest NLL under ED (the DED row)",
    "ep_logits": "the candidate EP's logits rank first",
    "ed_mean": "ED's sample mean as the endpoint",
}
# JSON written before the RMS row was named so: its `ep_min_fde` row is that root mean square
LEGACY_ROWS = {"ep_min_fde": ROWS["ep_nearest_endpoint"]}
HORIZON_INDEX = [step - 1 for step in HORIZON_STEPS]


class _Pool:
    """Sums of squared errors at 1..5 s per row and group."""

    def __init__(self) -> None:
        self.sums: dict[tuple[str, str], Tensor] = {}
        self.counts: dict[str, int] = {}
        self.distance_sums: dict[str, float] = {}

    def add(self, row: str, groups: dict[str, Tensor], squared: Tensor) -> None:
        """squared (A, 5) squared errors at the five horizons."""
        for group, mask in groups.items():
            key = (row, group)
            self.sums[key] = self.sums.get(key, torch.zeros(squared.shape[1], dtype=torch.float64)) + \
                squared[mask].double().sum(0)

    def add_distance(self, groups: dict[str, Tensor], distance: Tensor) -> None:
        """distance (A,) of each target, averaged (not rooted) per group."""
        for group, mask in groups.items():
            self.distance_sums[group] = self.distance_sums.get(group, 0.0) + float(distance[mask].double().sum())

    def count(self, groups: dict[str, Tensor]) -> None:
        for group, mask in groups.items():
            self.counts[group] = self.counts.get(group, 0) + int(mask.sum())

    def table(self) -> dict:
        out: dict = {"targets": dict(self.counts), "rows": {}}
        for (row, group), total in self.sums.items():
            n = max(self.counts.get(group, 0), 1)
            out["rows"].setdefault(row, {})[group] = [round(float(v), 4) for v in (total / n).sqrt()]
        out["min_fde_m"] = {group: round(total / max(self.counts.get(group, 0), 1), 4)
                            for group, total in self.distance_sums.items()}
        return out


def _squared_at_horizons(path: Tensor, future: Tensor) -> Tensor:
    """path, future (A, 25, 2) -> (A, 5) squared errors at 1..5 s."""
    return (path[:, HORIZON_INDEX] - future[:, HORIZON_INDEX]).square().sum(-1)


@torch.inference_mode()
def diagnose(model: DED, dataset: SceneDataset, batch_size: int = 8, seed: int = 0) -> dict:
    """The diagnostic table (module docstring) of a full DED over ``dataset``'s partition targets."""
    require_full_ded(model, "the diagnostics need")
    torch.manual_seed(seed)
    model.eval()
    cfg = model.config
    pool = _Pool()
    cv = ConstantVelocity()
    for batch in scene_loader(dataset, batch_size=batch_size):
        mask = batch.target_mask(dataset.partition)
        if not mask.any():
            continue
        future = batch.future[mask]
        groups = {"all": torch.ones(len(future), dtype=torch.bool),
                  "lane_change": future[:, -1, 0].abs() > LANE_CHANGE_M}
        groups["lane_keep"] = ~groups["lane_change"]
        pool.count(groups)
        pool.add("cv", groups, _squared_at_horizons(cv(batch).most_likely()[mask], future))

        inputs = model.encode(batch, mask, noise_seed=seed)
        endpoints, logits, nll, samples = model.scored_proposals(inputs)  # (A, K, 2), (A, K), (A, K), (A, M, 2)
        probs = model.calibrated_probs(nll, logits)
        # the truth and ED's mean as two more modes of every row (a `ded-joint` decodes its whole scenes;
        # their rows' futures outside the targets are no label, and their extra modes are never read)
        extra = torch.stack([batch.future[inputs.grid][:, -1], samples.mean(dim=1)], dim=1)  # (A, 2, 2)
        mu, _, _ = model.decode(inputs, torch.cat([endpoints, extra], dim=1), probs)  # (A, K + 2, 25, 2)
        endpoints, logits, probs, mu = (inputs.chosen(x) for x in (endpoints, logits, probs, mu))  # the targets'
        k = endpoints.shape[1]
        rows = torch.arange(len(future))
        pool.add("tp_true_endpoint", groups, _squared_at_horizons(mu[:, k], future))
        pool.add("ed_mean", groups, _squared_at_horizons(mu[:, k + 1], future))
        pool.add("calibrated", groups, _squared_at_horizons(mu[rows, probs.argmax(-1)], future))
        pool.add("ep_logits", groups, _squared_at_horizons(mu[rows, logits.argmax(-1)], future))
        nearest = (mu[:, :k, -1] - future[:, None, -1]).square().sum(-1).argmin(-1)
        pool.add("nearest_candidate", groups, _squared_at_horizons(mu[rows, nearest], future))
        ep_error = (endpoints - future[:, None, -1]).square().sum(-1).min(-1).values  # (A,) squared distance
        pool.add("ep_nearest_endpoint", groups,
                 torch.nn.functional.pad(ep_error[:, None], (4, 0), value=float("nan")))
        pool.add_distance(groups, ep_error.sqrt())
    table = pool.table()
    table["descriptions"] = ROWS
    table["k"] = cfg.num_modes
    table["partition"] = dataset.partition
    table["stride"] = dataset.stride
    table["sampler"] = model.sampler_description()
    return table


def _number(value) -> str:
    """A value of the table; NaN (in memory) or null (read back from JSON) is ``-``."""
    return "-" if value is None or value != value else f"{value:.2f}"


def format_diagnostics(table: dict) -> str:
    """A markdown table: one line per row, RMSE at 5 s for all / lane change / lane keep, and 1..5 s for
    all; then minFDE@K. ``table`` is ``diagnose``'s, or the same read back from ``--json``."""
    counts = table["targets"]
    lines = [
        f"{table['partition']} targets: {counts.get('all', 0):,} (lane change {counts.get('lane_change', 0):,}, "
        f"lane keep {counts.get('lane_keep', 0):,}); stride {table['stride']}; diagnostics, not a ranking",
        "",
        f"| stage | all 1..5 s (m) | 5 s all | 5 s lane change ({counts.get('lane_change', 0):,}) | "
        f"5 s lane keep ({counts.get('lane_keep', 0):,}) |",
        "|---|---|---|---|---|",
    ]
    descriptions = {**table["descriptions"], **{k: v for k, v in ROWS.items() if k in table["descriptions"]},
                    **{k: v for k, v in LEGACY_ROWS.items() if k in table["descriptions"]}}
    for row, description in descriptions.items():
        values = table["rows"].get(row)
        if values is None:
            continue
        every = "-" if all(_number(v) == "-" for v in values["all"][:-1]) else " / ".join(
            _number(v) for v in values["all"])
        lines.append(f"| {description} | {every} | {_number(values['all'][-1])} | "
                     f"{_number(values['lane_change'][-1])} | {_number(values['lane_keep'][-1])} |")
    min_fde = table.get("min_fde_m")
    if min_fde:
        k = table.get("k", "K")
        lines += ["", f"EP's minFDE@{k} (oracle: the mean distance of its nearest raw endpoint to the truth at 5 s): "
                  f"all {_number(min_fde.get('all'))} m, lane change {_number(min_fde.get('lane_change'))} m, "
                  f"lane keep {_number(min_fde.get('lane_keep'))} m."]
    return "\n".join(lines)


__all__ = ["LANE_CHANGE_M", "ROWS", "diagnose", "format_diagnostics"]

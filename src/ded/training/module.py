"""The Lightning module: the joint loss on train targets, validation RMSE on a strided val subset."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import lightning as L
import torch

from ded.data.batch import Batch
from ded.errors import DedError
from ded.evaluation.metrics import TrajectoryMetrics
from ded.models.base import TrajectoryModel
from ded.training.config import TrainConfig


def mirror_lateral(batch: Batch) -> Batch:
    """The same scenes seen in a mirror across the road's axis: x -> -x (a left lane change becomes a
    right one); longitudinal motion is untouched.

    Lane ids are mirrored with the positions, so that a vehicle in the lane to the left of another is
    in the lane to its right afterwards (CS-LSTM builds its grid columns from lane differences). Each
    scene's known lanes are reflected within their own range, lane -> (L_min + L_max) - lane: every
    lane difference inside a scene changes sign, the ids stay within the lanes of the scene (so they
    remain valid, non-negative ids), and mirroring twice gives the scene back. Unknown lanes (-1, and
    padding) stay unknown; where they are, CS-LSTM falls back to columns by lateral offset, which the
    flipped x already mirrors. The scene's lane model (``lane_edges``, ``lane_numbers``) is mirrored with
    the positions (edges x -> -x, read right to left, numbers reflected as the known lanes), so that lanes
    derived from positions are the reflection of the derived lanes before, as the known ones are.
    """
    flip = torch.tensor([-1.0, 1.0], dtype=batch.history.dtype, device=batch.history.device)
    lane = batch.lane_id  # (B, N), -1 unknown
    known = lane >= 0  # (B, N)
    big = torch.iinfo(lane.dtype).max
    lane_min = torch.where(known, lane, torch.full_like(lane, big)).amin(dim=1, keepdim=True)  # (B, 1)
    lane_max = torch.where(known, lane, torch.full_like(lane, -1)).amax(dim=1, keepdim=True)  # (B, 1)
    mirrored_lane = torch.where(known, lane_min + lane_max - lane, lane)  # (B, N); a scene without known lanes keeps -1
    edges, numbers = _mirrored_lane_model(batch.lane_edges, batch.lane_numbers, known, lane_min + lane_max)
    return replace(
        batch, history=batch.history * flip, future=batch.future * flip, position=batch.position * flip,
        scene_origin=batch.scene_origin * flip.double(), lane_id=mirrored_lane,
        lane_edges=edges, lane_numbers=numbers,
    )


def _mirrored_lane_model(edges, numbers, known, known_range):
    """A scene's lane model seen in the mirror x -> -x: edges (B, E) negated and read right to left, numbers
    (B, E + 1) reflected as the known lanes (``known_range`` (B, 1) = L_min + L_max; a scene without a known
    lane about its model's own first and last numbers). None (a batch made by hand) stays None."""
    if edges is None or numbers is None:
        return edges, numbers
    count = torch.isfinite(edges).sum(dim=1, keepdim=True)  # (B, 1) real edges
    slots = torch.arange(edges.shape[1] + 1, device=edges.device)[None, :]  # (1, E + 1)
    read = (count - slots).clamp(min=0)  # slot k of the mirror reads slot count - k (the padding the last lane)
    reflect = torch.where(known.any(dim=1, keepdim=True), known_range.double(),
                          numbers[:, :1] + numbers.gather(1, count))  # (B, 1)
    mirrored_numbers = reflect - numbers.gather(1, read)
    mirrored_edges = torch.where(slots[:, :-1] < count, -edges.gather(1, (count - 1 - slots[:, :-1]).clamp(min=0)),
                                 torch.full_like(edges, float("inf")))
    return mirrored_edges, mirrored_numbers


class NonFiniteLoss(DedError):
    """A NaN or infinite training loss: training stops, nothing after the last good checkpoint is written."""


class TrajectoryLightning(L.LightningModule):
    """Wraps a plain model with ``loss(batch, partition)``; the model itself knows nothing of Lightning.

    Args:
        model: the model (DED or a learned baseline), its data statistics already fitted.
        train_config: optimiser and schedule settings.
    """

    def __init__(self, model: TrajectoryModel, train_config: TrainConfig) -> None:
        super().__init__()
        self.model = model
        self.train_config = train_config
        self.val_metrics = TrajectoryMetrics()
        self.validation_seconds = 0.0  # wall clock spent validating (inside the training time)

    def on_train_batch_end(self, outputs, batch: Batch, batch_index: int) -> None:
        """One optimiser step more on the weights' own count (``trained_steps``, which the regimes read)."""
        self.model.trained_steps += 1
        message = self.model.regime_change(self.model.steps)
        if message:
            self.print(message)

    def training_step(self, batch: Batch, batch_index: int) -> torch.Tensor:
        if self.train_config.mirror_lateral and torch.rand(()) < 0.5:
            batch = mirror_lateral(batch)
        terms = self.model.loss(batch, partition="train")
        finite = bool(torch.isfinite(terms.total.detach()))
        if self.trainer.world_size > 1:  # every process stops together (else the others wait in the all-reduce)
            finite = self.trainer.strategy.reduce_boolean_decision(finite, all=True)
        if not finite:
            parts = ", ".join(f"{k} {float(v):.4g}" for k, v in terms.parts.items())
            raise NonFiniteLoss(
                f"the training loss is {float(terms.total):.4g} at optimiser step {int(self.model.trained_steps) + 1} "
                f"({parts}); training stopped. The weights of the last validation that was kept are in best.pt "
                "(and Lightning's last.ckpt); try a lower train.lr or a smaller train.gradient_clip."
            )
        size = max(terms.targets, 1)
        self.log("train_loss", terms.total, prog_bar=True, batch_size=size)
        self.log_dict({f"train_{k}": v for k, v in terms.parts.items()}, batch_size=size, on_epoch=True,
                      on_step=False, sync_dist=True)
        return terms.total

    def on_validation_epoch_start(self) -> None:
        self._validation_started = time.perf_counter()

    def validation_step(self, batch: Batch, batch_index: int) -> None:
        mask = batch.target_mask("val")
        # the heads run for the scored targets only; noise keyed per target (the same at every validation)
        prediction = self.model(batch, mask, noise_seed=0)
        scored = prediction.select(mask)
        self.val_metrics.update(scored.trajectories, scored.probs, batch.future[mask], scored.sigma, scored.rho)

    def on_validation_epoch_end(self) -> None:
        scores = self.val_metrics.compute()
        self.val_metrics.reset()
        self.validation_seconds += time.perf_counter() - getattr(self, "_validation_started", time.perf_counter())
        # plain floats: Lightning makes them tensors on this process's device (NCCL reduces no CPU tensor)
        logged = {f"val_rmse_{h}s": float(v) for h, v in zip(range(1, 6), scores["rmse_m"], strict=True)}
        logged["val_ade"] = float(scores["ade_m"])
        logged["val_min_fde"] = float(scores["min_fde_m"])
        if scores["nll"] is not None:
            logged["val_nll"] = float(scores["nll"])
        if scores["coverage95"] is not None:  # share inside the most likely mode's 95 % ellipse at 5 s
            logged["val_coverage95_5s"] = float(scores["coverage95"][-1])
        # the metric states were summed over every process, so these values are the same on each
        # (sync_dist only says so to Lightning: a mean of equal values)
        self.log("val_rmse_5s", logged.pop("val_rmse_5s"), prog_bar=True, sync_dist=True)
        self.log_dict(logged, prog_bar=False, sync_dist=True)

    def configure_optimizers(self):
        cfg = self.train_config
        optimiser = torch.optim.AdamW(self.model.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
        if cfg.lr_schedule == "cosine":
            def factor(step: int) -> float:
                if step < cfg.lr_warmup_steps:
                    return (step + 1) / cfg.lr_warmup_steps
                progress = min((step - cfg.lr_warmup_steps) / max(cfg.max_steps - cfg.lr_warmup_steps, 1), 1.0)
                return cfg.lr_final_ratio + (1 - cfg.lr_final_ratio) * 0.5 * (1 + math.cos(math.pi * progress))

            scheduler = torch.optim.lr_scheduler.LambdaLR(optimiser, factor)
            return {"optimizer": optimiser, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
        if cfg.lr_decay_epochs <= 0:
            return optimiser
        scheduler = torch.optim.lr_scheduler.StepLR(optimiser, step_size=cfg.lr_decay_epochs, gamma=cfg.lr_decay)
        return {"optimizer": optimiser, "lr_scheduler": scheduler}

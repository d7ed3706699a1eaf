"""Where a training run runs: accelerator, processes, machines, precision; and the rules that keep a run
on N processes the same run as on one.

The rules (DESIGN's training section states them too):

- **Global batch.** ``train.batch_size`` is the global batch: each of the ``devices x num_nodes``
  processes takes ``batch_size / world`` scenes a step (it must divide), so the optimiser sees the same
  number of scenes per step, the same ``max_steps`` and the same learning rate whatever the world
  size; a run on 2 processes follows the loss curve of a run on 1 within sampling noise.
- **Sharding.** Training scenes are sharded by torch's ``DistributedSampler`` (reshuffled each epoch
  by the run's seed); validation scenes by ``ShardSampler``, each scene scored exactly once, and the
  metrics (torchmetrics states) summed across processes before they are computed.
- **Files.** Only global rank 0 writes ``run.json``, ``best.pt``, ``train-summary.json`` and
  ``lightning/last.ckpt``; decisions that write (the periodic checkpoint) and stops (a non-finite
  loss on any process) are taken together.
"""

from __future__ import annotations

import lightning as L

from ded.data.scenes import SceneDataset, scene_loader


class ShardedScenes(L.LightningDataModule):
    """The training and validation loaders, each process's share (see the module's rules)."""

    def __init__(self, train_set: SceneDataset, val_set: SceneDataset, per_device_batch: int, num_workers: int,
                 seed: int, pin_memory: bool) -> None:
        super().__init__()
        self.train_set, self.val_set = train_set, val_set
        self.batch, self.num_workers, self.seed, self.pin_memory = per_device_batch, num_workers, seed, pin_memory

    def _shard(self) -> tuple[int, int]:
        return self.trainer.global_rank, self.trainer.world_size

    def train_dataloader(self):
        return scene_loader(self.train_set, batch_size=self.batch, shuffle=True, num_workers=self.num_workers,
                            seed=self.seed, shard=self._shard(), pin_memory=self.pin_memory)

    def val_dataloader(self):
        return scene_loader(self.val_set, batch_size=self.batch, num_workers=self.num_workers, shard=self._shard(),
                            pin_memory=self.pin_memory)

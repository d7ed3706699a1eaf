"""Where a training run runs (accelerator, processes, machines, precision), without importing Lightning:
the command line builds it before anything heavy loads. The rules it enforces are in
``ded.training.distributed``."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ded.errors import DedError

ACCELERATORS = ("auto", "cpu", "gpu", "cuda")  # not mps: the caches' positions and the metrics are float64
STRATEGIES = ("auto", "ddp")
PRECISIONS = ("32-true", "bf16-mixed", "16-mixed", "64-true")


@dataclass(frozen=True)
class Hardware:
    """Lightning's placement settings for ``ded train`` (not part of the run config: they do not change
    what is learned beyond floating-point noise, except ``precision``, which the summary records)."""

    accelerator: str = "auto"
    devices: int = 1  # processes per machine (GPUs on a GPU machine)
    num_nodes: int = 1  # machines
    strategy: str = "auto"  # ddp: one process per device, gradients all-reduced (gloo on CPU, NCCL on GPU)
    precision: str = "32-true"

    def __post_init__(self) -> None:
        for name, allowed in (("accelerator", ACCELERATORS), ("strategy", STRATEGIES), ("precision", PRECISIONS)):
            if getattr(self, name) not in allowed:
                raise DedError(f"--{name} {getattr(self, name)!r}: expected one of {', '.join(allowed)}.")
        if self.devices < 1 or self.num_nodes < 1:
            raise DedError(f"--devices {self.devices} --num-nodes {self.num_nodes}: expected at least 1 each.")
        if self.world_size > 1 and self.strategy == "auto":
            object.__setattr__(self, "strategy", "ddp")
        if self.precision == "16-mixed" and not _cuda():
            raise DedError("--precision 16-mixed needs a CUDA GPU; on a CPU use bf16-mixed.")

    @property
    def world_size(self) -> int:
        return self.devices * self.num_nodes

    def per_device_batch(self, global_batch: int) -> int:
        """Scenes per process and step under the global-batch rule."""
        if global_batch % self.world_size:
            raise DedError(
                f"train.batch_size={global_batch} is the global batch and must divide over the {self.world_size} "
                f"processes (--devices {self.devices} x --num-nodes {self.num_nodes}); choose a multiple of "
                f"{self.world_size}."
            )
        return global_batch // self.world_size

    @property
    def uses_cuda(self) -> bool:
        """Whether the run lands on CUDA GPUs (pinned loaders, workers): ``auto``, ``gpu`` or ``cuda``
        with a CUDA device present."""
        return self.accelerator in ("auto", "gpu", "cuda") and _cuda()

    def trainer_arguments(self) -> dict:
        """The Trainer's keyword arguments for these settings."""
        strategy: object = self.strategy
        if self.strategy == "ddp":
            from lightning.pytorch.strategies import DDPStrategy

            # every parameter of every model (DED's variants and regimes too) gets a gradient each step
            strategy = DDPStrategy(start_method="popen", find_unused_parameters=False)
        accelerator = self.accelerator
        if accelerator == "auto":  # a CUDA GPU if there is one, else the CPU (never Apple's MPS: no float64)
            accelerator = "cuda" if self.uses_cuda else "cpu"
        return {"accelerator": accelerator, "devices": self.devices, "num_nodes": self.num_nodes,
                "strategy": strategy, "precision": self.precision}

    def summary(self, global_batch: int) -> dict:
        return {**asdict(self), "world_size": self.world_size, "global_batch": global_batch,
                "per_device_batch": self.per_device_batch(global_batch),
                "lr_rule": "the global batch is fixed, so the learning rate is the config's at any world size"}



def _cuda() -> bool:
    import torch

    return torch.cuda.is_available()


def global_rank() -> int:
    """This process's global rank as the launcher set it (0 before Lightning launches any other)."""
    from lightning.fabric.utilities.rank_zero import rank_zero_only

    return int(getattr(rank_zero_only, "rank", 0) or 0)

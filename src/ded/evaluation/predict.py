"""`ded predict`: every agent with a full 16-point history at each anchor, no future needed (PROTOCOL section 5)."""

from __future__ import annotations

from pathlib import Path

import torch

from ded.data.cache import TrajectoryCache
from ded.data.scenes import SceneDataset, scene_loader
from ded.errors import DedError
from ded.evaluation.export import PredictionWriter
from ded.io import release_memory
from ded.models.base import TrajectoryModel

RELEASE_EVERY = 10  # batches between giving freed memory back to the OS


def predict_cache(
    model: TrajectoryModel,
    cache: TrajectoryCache,
    out: str | Path,
    stride: int = 1,
    batch_size: int = 16,
    seed: int = 0,
    progress: bool = False,
) -> dict:
    """Write predictions of every agent with a full history, at every ``stride``-th anchor, to ``out``
    (sampling noise keyed per prediction and ``seed``: the same at any stride or batch size)."""
    dataset = SceneDataset(cache, partition="all", stride=stride, require_future=False)
    if len(dataset) == 0:
        raise DedError(
            f"no agent of {', '.join(cache.recording_names)} has a full 16-point (3 s) history at anchor "
            f"stride {stride}; nothing to predict."
        )
    torch.manual_seed(seed)
    loader = scene_loader(dataset, batch_size=batch_size)
    if progress:
        from tqdm import tqdm

        loader = tqdm(loader, desc="predict", unit="batch", leave=False)
    agents = 0
    with PredictionWriter(out, cache.recording_names) as writer:
        for index, batch in enumerate(loader):
            full_history = batch.agent_valid & batch.history_valid.all(dim=-1)  # (B, N)
            prediction = model.predict(batch, full_history, noise_seed=seed)
            writer.write(batch, prediction, full_history)
            agents += int(full_history.sum())
            if index % RELEASE_EVERY == RELEASE_EVERY - 1:
                release_memory()  # resident memory stays bounded however long the file
    return {"scenes": len(dataset), "agents": agents, "rows": writer.rows}

"""The untrained baselines of the registry (``cv``, ``cv-kalman``), built for one cache: a baseline with
parameters (the Kalman filter's noise) is fitted on that cache's train partition."""

from __future__ import annotations

from ded.data.cache import TrajectoryCache
from ded.data.scenes import SceneDataset, scene_loader
from ded.errors import DedError
from ded.models.base import TrajectoryModel
from ded.models.registry import architecture


def build_untrained(name: str, cache: TrajectoryCache) -> TrajectoryModel:
    """An untrained baseline, its parameters fitted on the train partition of ``cache`` where it has any."""
    arch = architecture(name)
    if arch.trained:
        raise DedError(f"{name} is a trained model; train it with `ded train --model {name}`.")
    if not arch.fits_on_train:
        return arch.model()
    train = SceneDataset(cache, partition="train", stride=5)
    if len(train) == 0:
        raise DedError(f"{cache.root}: the train partition has no targets to fit {name} on.")
    return arch.model.fit(scene_loader(train, batch_size=32), partition="train")

"""What the tests share: small models of every architecture of the registry (import from here, not from
another test module)."""

from __future__ import annotations

import torch

from ded.config import load_config
from ded.models.ded.config import DEDConfig, GuidanceConfig
from ded.models.ded.model import DED
from ded.models.diffusion import DiffusionConfig
from ded.models.registry import architecture


def small_ded_config(**overrides) -> DEDConfig:
    """A DED small enough for unit tests."""
    from ded.models.ded.config import DecoderConfig, EndpointConfig

    return DEDConfig(
        num_modes=overrides.pop("num_modes", 3),
        guidance=GuidanceConfig(hidden=16, heads=2, max_neighbours=6),
        diffusion=DiffusionConfig(diffusion_steps=40, sample_steps=4, num_samples=8, hidden=32, depth=1),
        endpoint=EndpointConfig(d_model=16, heads=2, layers=1, feedforward=32),
        decoder=DecoderConfig(d_model=16, heads=2, layers=1, feedforward=32),
        **overrides,
    )


# small configs for unit tests; a model not listed here is tested with its config's defaults
TINY = {
    "cslstm": {"encoder_hidden": 16, "decoder_hidden": 32, "conv1": 8, "conv2": 4},
    "cslstm-m": {"encoder_hidden": 16, "decoder_hidden": 32, "conv1": 8, "conv2": 4, "manoeuvres": True},
    "cslstm-ahead": {"encoder_hidden": 16, "decoder_hidden": 32, "conv1": 8, "conv2": 4, "road_context": True},
    "ded-ahead": {"num_modes": 3, "road_context": True, "guidance": {"hidden": 16, "heads": 2, "max_neighbours": 6},
                  "diffusion": {"diffusion_steps": 40, "sample_steps": 4, "num_samples": 8, "hidden": 32, "depth": 1},
                  "endpoint": {"d_model": 16, "heads": 2, "layers": 1, "feedforward": 32},
                  "decoder": {"d_model": 16, "heads": 2, "layers": 1, "feedforward": 32}},
    "vlstm": {"encoder_hidden": 16, "decoder_hidden": 32},
    "pecnet": {"num_modes": 3, "past_hidden": [32, 16], "decoder_hidden": [32], "predictor_hidden": [32],
               "latent_hidden": [32], "pooling_dim": 16, "pooling_rounds": 1},
    "mid": {"guidance": {"hidden": 16, "heads": 2, "max_neighbours": 6},
            "diffusion": {"diffusion_steps": 40, "sample_steps": 4, "num_samples": 8},
            "denoiser": {"d_model": 16, "heads": 2, "layers": 1, "feedforward": 32}},
    "gbt": {"num_iterations": 20, "min_data_in_leaf": 5, "num_leaves": 7, "early_stopping_rounds": 5},
}
# output layers that start at zero get random weights, so that the outputs are real and non-trivial
OUTPUT_LAYER = {"cslstm": "out", "cslstm-m": "out", "cslstm-ahead": "out", "vlstm": "out", "pecnet": "predictor.2",
                "mid": "diffusion.denoiser.out"}


def build(name: str, batches, val_batches=None) -> torch.nn.Module:
    """Every model of the registry (DED as ``ded:VARIANT``), small, its statistics fitted on ``batches``
    (a fitted model, ``gbt``, fitted on them, early-stopped on ``val_batches``)."""
    torch.manual_seed(0)
    if name.startswith("ded:"):
        model = DED(small_ded_config(variant=name.split(":")[1]))
    else:
        arch = architecture(name)
        if not arch.trained:
            return arch.model.fit(batches, partition="train") if arch.fits_on_train else arch.model()
        model = arch.model(load_config(arch.config, TINY.get(name)))
    if model.fitted:
        model.fit(batches, val_batches if val_batches is not None else batches, threads=1, seed=0)
    model.fit_statistics(batches)
    if name in OUTPUT_LAYER:
        torch.nn.init.normal_(model.get_submodule(OUTPUT_LAYER[name]).weight, std=0.1)
    return model

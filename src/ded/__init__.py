"""ded: multi-agent highway trajectory prediction with Denoised Endpoint Distributions."""

from ded.version import __version__

__all__ = ["Predictor", "__version__"]


def __getattr__(name: str):
    """``ded.Predictor`` (the streaming predictor), imported on first use so that ``import ded`` stays light."""
    if name == "Predictor":
        from ded.deploy.streaming import Predictor

        return Predictor
    raise AttributeError(f"module 'ded' has no attribute {name!r}")

"""ded: multi-agent highway trajectory prediction with Denoised Endpoint Distributions."""

from ded.version import __version__

__all__ = ["__version__"]

"""ded: multi-agent highway trajectory prediction with Denoised Endpoint Distributions."""

__version__ = "0.1.0"

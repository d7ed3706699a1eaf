"""The package version: the bottom layer, imported by the package root, provenance and the CLI."""

__version__ = "0.1.0"

"""One config system: typed dataclasses, YAML files merged over them with OmegaConf (unknown keys are errors)."""

from __future__ import annotations

from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any, TypeVar

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ded.errors import DedError

T = TypeVar("T")
PACKAGE_CONFIGS = Path(__file__).resolve().parent / "configs"


def resolve_config_path(name_or_path: str | Path) -> Path:
    """A YAML path as given, or the name of a preset shipped in ``ded/configs`` (``ded-cpu``)."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    preset = PACKAGE_CONFIGS / f"{name_or_path}.yaml"
    if preset.is_file():
        return preset
    shipped = sorted(p.stem for p in PACKAGE_CONFIGS.glob("*.yaml"))
    raise DedError(f"{name_or_path}: no such config file or preset (presets: {', '.join(shipped)}).")


Source = str | Path | dict


def load_config(schema: type[T], source: Source | list[Source] | None = None,
                overrides: list[str] | None = None) -> T:
    """An instance of the dataclass ``schema``: its defaults, then each source (a YAML file or preset
    name, or a dict) merged in order, then ``key=value`` overrides; unknown keys and invalid values
    are errors that name their source."""
    base = OmegaConf.structured(schema)
    sources = source if isinstance(source, list) else ([] if source is None else [source])
    origin = "the config"
    try:
        for item in sources:
            if isinstance(item, dict):
                loaded, origin = OmegaConf.create(item), "the config"
            else:
                path = resolve_config_path(item)
                loaded, origin = OmegaConf.load(path), str(path)
            base = OmegaConf.merge(base, loaded)
        if overrides:
            origin = "the overrides"
            base = OmegaConf.merge(base, OmegaConf.from_dotlist(list(overrides)))
        origin = "the config"
        return OmegaConf.to_object(base)  # type: ignore[return-value]
    except OmegaConfBaseException as error:
        message = str(error).splitlines()[0]
        raise DedError(f"{origin}: {message} (the schema is {schema.__name__}).") from None
    except ValueError as error:  # a dataclass's own validation (__post_init__)
        raise DedError(f"{origin}: {error} (the schema is {schema.__name__}).") from None


def to_dict(config: Any) -> dict:
    """A dataclass config as plain nested dicts (for checkpoints and results)."""
    if not is_dataclass(config):
        raise TypeError(f"expected a dataclass config, got {type(config).__name__}")
    return asdict(config)

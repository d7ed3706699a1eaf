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


INHERITS = "inherits"  # a preset's key naming the preset it extends (its own keys merged over the parent's)


def load_preset(name_or_path: str | Path, _seen: tuple[Path, ...] = ()) -> dict:
    """A preset (or YAML file) as plain dicts, with ``inherits: PARENT`` resolved: the parent's keys (itself
    resolved the same way), then this file's merged over them. A cycle is an error naming the files."""
    path = resolve_config_path(name_or_path)
    if path in _seen:
        raise DedError(f"{path}: inherits from itself ({' -> '.join(str(p.name) for p in (*_seen, path))}).")
    try:
        own = OmegaConf.to_container(OmegaConf.load(path)) or {}
    except OmegaConfBaseException as error:
        raise DedError(f"{path}: {str(error).splitlines()[0]}") from None
    if not isinstance(own, dict):
        raise DedError(f"{path}: a preset is a mapping of sections, got {type(own).__name__}.")
    parent = own.pop(INHERITS, None)
    if parent is None:
        return own
    if not isinstance(parent, str):
        raise DedError(f"{path}: {INHERITS} must name one preset, got {parent!r}.")
    merged = OmegaConf.merge(OmegaConf.create(load_preset(parent, (*_seen, path))), OmegaConf.create(own))
    return OmegaConf.to_container(merged)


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
                loaded, origin = OmegaConf.create(load_preset(path)), str(path)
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

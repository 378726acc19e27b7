"""The one config system: dataclass schemas, YAML files in ``configs/``, command-line ``key=value`` overrides.

Schemas are plain (frozen-by-convention) dataclasses defined next to the code they configure. OmegaConf
validates YAML files and overrides against them (unknown keys and wrong types are errors that name the key),
then the result is turned back into the dataclass, so library code sees typed objects only.

Example::

    cfg = load_config(EkfConfig, "configs/estimators/ekf.yaml", ["gate_sigma=4.0"])
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

__all__ = ["load_config", "to_yaml", "config_dir", "ConfigError"]

T = TypeVar("T")


class ConfigError(ValueError):
    """A config file or override that does not fit its schema."""


def config_dir() -> Path:
    """The ``configs/`` folder of the geoloc checkout (geoloc is installed editable from its repository)."""
    return Path(__file__).resolve().parent.parent / "configs"


def _load_yaml(path: str | Path):
    p = Path(path)
    if not p.exists() and (config_dir() / p).exists():
        p = config_dir() / p
    if not p.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        return OmegaConf.load(p)
    except Exception as e:  # yaml errors come in several types
        raise ConfigError(f"{p}: cannot parse YAML: {e}") from e


def load_config(
    schema: type[T],
    path: str | Path | None = None,
    overrides: Sequence[str] = (),
    sections: Mapping[str, str | Path] | None = None,
) -> T:
    """Loads a config: schema defaults, then shared section files, then the YAML file, then ``key=value``
    overrides (dotted keys).

    Args:
        schema: a dataclass type.
        path: YAML file; a relative path that does not exist is looked up in :func:`config_dir`.
        overrides: e.g. ``["imu.accel_noise_density_mps2_rthz=0.02", "gate_sigma=5"]``.
        sections: key -> YAML file whose content becomes that key before ``path`` is applied (one file shared
            by several configs, e.g. ``{"graph": "estimators/graph.yaml"}``; ``path`` may still override it).

    Returns:
        An instance of ``schema``.

    Raises:
        ConfigError: naming the file or override and the offending key.
    """
    base = OmegaConf.structured(schema)
    layers = [base]
    for key, section_path in (sections or {}).items():
        layers.append(OmegaConf.create({key: _load_yaml(section_path)}))
    if path is not None:
        layers.append(_load_yaml(path))
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r}: expected key=value")
    try:
        merged = OmegaConf.merge(*layers)
        if overrides:
            merged = OmegaConf.merge(merged, OmegaConf.from_dotlist(list(overrides)))
        obj = OmegaConf.to_object(merged)
    except (OmegaConfBaseException, ValueError) as e:  # ValueError: a schema's own __post_init__ check
        files = [*(str(v) for v in (sections or {}).values()), *([str(path)] if path is not None else [])]
        where = " + ".join(files) if files else "overrides"
        if path is not None and overrides:
            where += f" with overrides {list(overrides)}"
        raise ConfigError(f"{where}: {e}".replace("\n", "; ")) from e
    return obj  # type: ignore[return-value]


def to_yaml(cfg: Any) -> str:
    """Serialises a config dataclass to YAML (for artifacts that record what made them)."""
    if dataclasses.is_dataclass(cfg):
        return OmegaConf.to_yaml(OmegaConf.structured(cfg))
    return OmegaConf.to_yaml(OmegaConf.create(cfg))

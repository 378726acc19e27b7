"""The one config system: dataclass schemas, YAML files in ``configs/``, command-line ``key=value`` overrides.

Schemas are plain (frozen-by-convention) dataclasses defined next to the code they configure. OmegaConf
validates YAML files and overrides against them (unknown keys and wrong types are errors that name the key),
then the result is turned back into the dataclass, so library code sees typed objects only.

Example::

    cfg = load_config(EkfConfig, "configs/estimators/ekf.yaml", ["gate_sigma=4.0"])
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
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


def load_config(
    schema: type[T],
    path: str | Path | None = None,
    overrides: Sequence[str] = (),
) -> T:
    """Loads a config: schema defaults, then the YAML file, then ``key=value`` overrides (dotted keys).

    Args:
        schema: a dataclass type.
        path: YAML file; a relative path that does not exist is looked up in :func:`config_dir`.
        overrides: e.g. ``["imu.accel_noise_density_mps2_rthz=0.02", "gate_sigma=5"]``.

    Returns:
        An instance of ``schema``.

    Raises:
        ConfigError: naming the file or override and the offending key.
    """
    base = OmegaConf.structured(schema)
    layers = [base]
    if path is not None:
        p = Path(path)
        if not p.exists() and (config_dir() / p).exists():
            p = config_dir() / p
        if not p.is_file():
            raise ConfigError(f"{path}: config file not found")
        try:
            layers.append(OmegaConf.load(p))
        except Exception as e:  # yaml errors come in several types
            raise ConfigError(f"{p}: cannot parse YAML: {e}") from e
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r}: expected key=value")
    try:
        merged = OmegaConf.merge(*layers)
        if overrides:
            merged = OmegaConf.merge(merged, OmegaConf.from_dotlist(list(overrides)))
        obj = OmegaConf.to_object(merged)
    except (OmegaConfBaseException, ValueError) as e:  # ValueError: a schema's own __post_init__ check
        where = f"{path}" if path is not None else "overrides"
        if path is not None and overrides:
            where += f" with overrides {list(overrides)}"
        raise ConfigError(f"{where}: {e}".replace("\n", "; ")) from e
    return obj  # type: ignore[return-value]


def to_yaml(cfg: Any) -> str:
    """Serialises a config dataclass to YAML (for artifacts that record what made them)."""
    if dataclasses.is_dataclass(cfg):
        return OmegaConf.to_yaml(OmegaConf.structured(cfg))
    return OmegaConf.to_yaml(OmegaConf.create(cfg))

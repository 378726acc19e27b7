"""The one config system: dataclass schemas, YAML files in ``configs/``, command-line ``key=value`` overrides.

Schemas are plain (frozen-by-convention) dataclasses defined next to the code they configure. OmegaConf
validates YAML files and overrides against them (unknown keys and wrong types are errors that name the key),
then the result is turned back into the dataclass, so library code sees typed objects only. Values are checked
too: a schema may declare ``RANGES`` (field name -> allowed range, see :func:`check_ranges`), and every loaded
config is checked against them, the error naming the key by its full dotted path.

Example::

    cfg = load_config(EkfConfig, "configs/estimators/ekf.yaml", ["gate_sigma=4.0"])
"""

from __future__ import annotations

import dataclasses
import functools
import numbers
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

__all__ = ["load_config", "check_ranges", "to_yaml", "config_dir", "ConfigError"]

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
    from geoloc.io.text import read_text

    read_text(p, "config")  # UTF-8 (with or without BOM) or an error naming the line and the encoding
    try:
        return OmegaConf.load(p)
    except Exception as e:  # yaml errors come in several types
        raise ConfigError(f"{p}: cannot parse YAML: {e}") from e


def load_config(
    schema: type[T],
    path: str | Path | None = None,
    overrides: Sequence[str] = (),
    sections: Mapping[str, str | Path] | None = None,
    name: str = "",
) -> T:
    """Loads a config: schema defaults, then shared section files, then the YAML file, then ``key=value``
    overrides (dotted keys).

    Args:
        schema: a dataclass type.
        path: YAML file; a relative path that does not exist is looked up in :func:`config_dir`.
        overrides: e.g. ``["imu.accel_noise_density_mps2_rthz=0.02", "gate_sigma=5"]``.
        sections: key -> YAML file whose content becomes that key before ``path`` is applied (one file shared
            by several configs, e.g. ``{"graph": "estimators/graph.yaml"}``; ``path`` may still override it).
        name: the config's prefix on the command line, for messages (``start``: keys shown as ``start.KEY``).

    Returns:
        An instance of ``schema``.

    Raises:
        ConfigError: naming the file or override and the offending key (its dotted path for a value out of the
            range its schema declares: :func:`check_ranges`).
        TypeError: a schema's ``RANGES`` that does not fit the schema (a programming error).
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
        check_ranges(obj, name)
    except (OmegaConfBaseException, ValueError) as e:  # ValueError: __post_init__ checks, ConfigError: RANGES
        files = [*(str(v) for v in (sections or {}).values()), *([str(path)] if path is not None else [])]
        shown = [f"{name}.{o}" for o in overrides] if name else list(overrides)
        where = " + ".join(files) if files else f"overrides {shown}"
        if path is not None and overrides:
            where += f" with overrides {shown}"
        raise ConfigError(f"{where}: {e}".replace("\n", "; ")) from e
    return obj  # type: ignore[return-value]


_NUM = r"[-+]?(?:inf|(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
_INTERVAL = re.compile(rf"\s*([\[(])\s*({_NUM})\s*,\s*({_NUM})\s*([\])])\s*")
_ONE_SIDED = re.compile(rf"\s*(>=|<=|>|<)\s*({_NUM})\s*")


class _Range(NamedTuple):
    """A parsed ``RANGES`` spec: bounds (None: unbounded), whether each is included, the rule as text."""

    lo: float | None
    lo_closed: bool
    hi: float | None
    hi_closed: bool
    text: str

    def holds(self, v: float) -> bool:  # NaN holds no rule
        if self.lo is not None and not (v >= self.lo if self.lo_closed else v > self.lo):
            return False
        return self.hi is None or bool(v <= self.hi if self.hi_closed else v < self.hi)


def _fmt(x: float) -> str:
    return f"{x:g}"


def _parse_range(spec: str) -> _Range:
    """Parses ``"(0, 1)"``, ``"[0, 1]"``, ``"(0, 1]"``, ``"[1, 100]"``, ``">0"``, ``">=0"``, ``"<0"``, ``"<=1"``.

    Raises:
        ValueError: not one of these forms, or an empty interval.
    """
    if m := _INTERVAL.fullmatch(spec):
        lo, hi = float(m[2]), float(m[3])
        lo_closed, hi_closed = m[1] == "[", m[4] == "]"
        if not (lo < hi or (lo == hi and lo_closed and hi_closed)):
            raise ValueError(f"empty interval {spec!r}")
        return _Range(lo, lo_closed, hi, hi_closed, f"in {m[1]}{_fmt(lo)}, {_fmt(hi)}{m[4]}")
    if m := _ONE_SIDED.fullmatch(spec):
        op, x = m[1], float(m[2])
        if op[0] == ">":
            return _Range(x, op == ">=", None, False, f"{op} {_fmt(x)}")
        return _Range(None, False, x, op == "<=", f"{op} {_fmt(x)}")
    raise ValueError(f"bad range {spec!r}: expected an interval like '(0, 1)', '[0, 1]', '(0, 1]', or '>0', '>=0'")


@functools.cache
def _ranges_of(cls: type) -> dict[str, _Range]:
    """The parsed ``RANGES`` of a dataclass type (checked once per class)."""
    declared = getattr(cls, "RANGES", None) or {}
    if not isinstance(declared, Mapping):
        raise TypeError(f"{cls.__qualname__}.RANGES: expected a dict of field name -> range, got {declared!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    out = {}
    for name, spec in declared.items():
        if name not in names:
            raise TypeError(f"{cls.__qualname__}.RANGES: {name!r} is not a field of {cls.__qualname__}")
        if not isinstance(spec, str):
            raise TypeError(f"{cls.__qualname__}.RANGES[{name!r}]: expected a string like '>0', got {spec!r}")
        try:
            out[name] = _parse_range(spec)
        except ValueError as e:
            raise TypeError(f"{cls.__qualname__}.RANGES[{name!r}]: {e}") from None
    return out


def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _check_value(cls: type, key: str, value: Any, rule: _Range) -> None:
    if value is None:
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_value(cls, f"{key}[{i}]", v, rule)
        return
    if not _is_number(value):
        raise TypeError(f"{cls.__qualname__}.RANGES: {key} holds {type(value).__name__} {value!r}, not a number")
    if not rule.holds(value):
        shown = repr(int(value)) if isinstance(value, numbers.Integral) else repr(float(value))
        raise ConfigError(f"{key}={shown}: must be {rule.text}")


def _walk(value: Any, key: str) -> None:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        check_ranges(value, key)
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _walk(v, f"{key}[{i}]")
    elif isinstance(value, Mapping):
        for k, v in value.items():
            _walk(v, f"{key}.{k}")


def check_ranges(obj: Any, prefix: str = "") -> None:
    """Checks a config dataclass, and every dataclass inside it, against their ``RANGES``.

    A config dataclass declares the allowed values of its numeric fields as a class attribute
    ``RANGES: ClassVar[dict[str, str]]``, field name -> range: an interval ``"(0, 1)"``, ``"[0, 1]"``, ``"(0, 1]"``,
    ``"[1, 100)"`` (any numbers, ``inf`` included) or a one-sided bound ``">0"``, ``">=0"``, ``"<0"``, ``"<=1"``.
    ``None`` passes (optional fields); a list or tuple is checked element by element; NaN fails every range.
    Nested dataclass fields and dataclasses in lists, tuples and dicts are walked.

    Args:
        obj: a dataclass instance.
        prefix: dotted path of ``obj`` inside the whole config (``""`` at the top).

    Raises:
        ConfigError: the first value out of range, e.g. ``isam2.lag_s=-3.0: must be >= 0``.
        TypeError: a ``RANGES`` key that is not a field, a spec that does not parse, or a ranged field that holds
            something else than numbers (programming errors; the message names the class).
    """
    if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        raise TypeError(f"check_ranges: expected a dataclass instance, got {type(obj).__name__}")
    cls = type(obj)
    rules = _ranges_of(cls)
    dot = f"{prefix}." if prefix else ""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.name in rules:
            _check_value(cls, f"{dot}{f.name}", value, rules[f.name])
        _walk(value, f"{dot}{f.name}")


def to_yaml(cfg: Any) -> str:
    """Serialises a config dataclass to YAML (for artifacts that record what made them)."""
    if dataclasses.is_dataclass(cfg):
        return OmegaConf.to_yaml(OmegaConf.structured(cfg))
    return OmegaConf.to_yaml(OmegaConf.create(cfg))

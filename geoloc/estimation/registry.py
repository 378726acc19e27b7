"""The estimator registry: every estimator declares once what a run needs to know about it.

A :class:`EstimatorSpec` names an estimator's config schema and file, the shared config files loaded before it
(the factor graph of the GTSAM estimators), how to build it, the comparison rows it yields and what it can do.
The experiment layer (geoloc.experiment) asks the registry, never a chain of names.

Specs come from the ``geoloc.estimators`` entry points (pyproject.toml): each names a sequence of specs, so a
package adds estimators without geoloc importing it (``geoloc.estimation.ekf:SPECS`` for ``imu_only`` and
``ekf``, ``factors.specs:SPECS`` for ``isam2`` and ``batch``). :func:`register` adds one at run time (tests,
user code).

    spec = get_spec("isam2")
    est = spec.build(cfg, T_body_imu, configs)          # configs: the run's other estimators' configs
    for label, which in spec.rows: ...                  # ("isam2_online", "causal"), ("isam2_smoothed", "final")
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, Literal

import numpy as np

from geoloc.estimation.interface import Estimator

__all__ = [
    "EstimatorSpec",
    "ENTRY_POINT_GROUP",
    "get_spec",
    "estimator_names",
    "register",
    "unregister",
    "load_estimator_config",
    "build",
]

ENTRY_POINT_GROUP = "geoloc.estimators"

#: builds an estimator from its config, the IMU's pose in the body frame (or None) and the run's configs of the
#: other estimators (name -> config; an estimator built on another, such as batch's initialising EKF, reads it)
Builder = Callable[[Any, "np.ndarray | None", Mapping[str, Any]], Estimator]


@dataclass(frozen=True)
class EstimatorSpec:
    """What a run needs to know about one estimator.

    Attributes:
        name: its name on the command line and in configs (``ekf``).
        schema: its config dataclass.
        config_file: its file under configs/ (``estimators/ekf.yaml``).
        build: the builder (see :data:`Builder`).
        rows: the comparison rows it yields, in table order: (label, ``"causal"`` or ``"final"`` trajectory).
        shared_sections: config files loaded as sections before its own file (section -> file under configs/).
        uses: the other estimators whose configs its builder reads (batch: ``ekf``, its initialiser); a run
            loads them with its profile and overrides even when they are not rows.
        takes_measurements: it is updated by measurements (False for IMU-only dead reckoning).
        causal: its prediction carries a covariance while it runs, so it can centre a closed loop's search and
            be updated by its registrations.
        smooths: its final trajectory revises the past (a smoother); False for filters.
        order: position in tables and runs (lower first).
        description: one line for help texts.
    """

    name: str
    schema: type
    config_file: str
    build: Builder
    rows: tuple[tuple[str, Literal["causal", "final"]], ...]
    shared_sections: Mapping[str, str] = field(default_factory=dict)
    uses: tuple[str, ...] = ()
    takes_measurements: bool = True
    causal: bool = True
    smooths: bool = False
    order: int = 100
    description: str = ""

    def __post_init__(self) -> None:
        if not self.rows:
            raise ValueError(f"estimator spec {self.name!r}: no rows")
        for label, which in self.rows:
            if which not in ("causal", "final"):
                raise ValueError(f"estimator spec {self.name!r}: row {label!r} takes {which!r}, not causal|final")


_REGISTRY: dict[str, EstimatorSpec] = {}
_LOADED = False


def register(spec: EstimatorSpec, replace: bool = False) -> EstimatorSpec:
    """Adds ``spec``; a second spec of the same name is an error unless ``replace``."""
    if spec.name in _REGISTRY and not replace and _REGISTRY[spec.name] is not spec:
        raise ValueError(f"estimator {spec.name!r} is registered twice ({_REGISTRY[spec.name]} and {spec})")
    _REGISTRY[spec.name] = spec
    return spec


def unregister(name: str) -> None:
    """Removes the estimator ``name`` (one added with :func:`register`)."""
    _REGISTRY.pop(name, None)


def _load_entry_points() -> None:
    global _LOADED
    if _LOADED:
        return
    _LOADED = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            specs = ep.load()
        except ImportError as e:
            raise ImportError(f"estimator entry point {ep.name!r} ({ep.value}) cannot be imported: {e}") from e
        for spec in specs:
            register(spec)


def _registry() -> dict[str, EstimatorSpec]:
    _load_entry_points()
    if not _REGISTRY:
        raise LookupError(
            f"no estimators registered: the {ENTRY_POINT_GROUP!r} entry points are missing "
            "(install geoloc with `pip install -e .`)"
        )
    return _REGISTRY


def estimator_names() -> tuple[str, ...]:
    """Every registered estimator, in table order."""
    reg = _registry()
    return tuple(sorted(reg, key=lambda n: (reg[n].order, n)))


def get_spec(name: str) -> EstimatorSpec:
    """The spec of estimator ``name``; an error naming the registered ones otherwise."""
    reg = _registry()
    if name not in reg:
        raise ValueError(f"unknown estimator {name!r}; expected one of {estimator_names()}")
    return reg[name]


def load_estimator_config(name: str, path: str | None = None, overrides: Sequence[str] = ()):
    """The config of estimator ``name``: its schema, the shared files of its spec (the graph of iSAM2 and batch),
    ``path`` (default: its spec's file in configs/), then ``overrides``."""
    from geoloc.config import load_config

    spec = get_spec(name)
    return load_config(spec.schema, path or spec.config_file, overrides, dict(spec.shared_sections) or None)


def build(
    name: str, cfg: Any = None, T_body_imu: np.ndarray | None = None, configs: Mapping[str, Any] | None = None
) -> Estimator:
    """Estimator ``name`` from its config (default: its shipped file), the IMU's pose in the body frame, shape
    (4, 4), or None, and the other estimators' configs (see :data:`Builder`)."""
    cfg = cfg if cfg is not None else load_estimator_config(name)
    return get_spec(name).build(cfg, T_body_imu, configs or {})

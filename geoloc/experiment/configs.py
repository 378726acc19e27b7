"""The configs of a run: how the estimators start, what is changed in the drive's measurements, profiles, and
every estimator's config from its file, the profile and the command line.

Profiles: one YAML file per kind of drive (``configs/profiles/<name>.yaml``, or any file) with the sections
``start``, ``metrics``, ``measurements``, ``validation``, ``tracking``, the shared sections of the estimators
(``graph``: the factor graph of iSAM2 and batch) and one per estimator (``imu_only``, ``ekf``, ``isam2``,
``batch``: every registered one, geoloc.estimation.registry). Each estimator's config is its file in
configs/estimators/, then the profile's shared sections it reads, then the profile's section of its own, the
command line's overrides last in the same order (:func:`load_profile`, :func:`load_run_configs`).
``geoloc compare|track|smooth --profile NAME`` and the benchmarks read the same files.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import ClassVar

from geoloc.config import load_config
from geoloc.estimation.registry import estimator_names, get_spec, load_estimator_config
from geoloc.estimation.validate import ValidationConfig
from geoloc.metrics import MetricsConfig
from geoloc.tracking import TrackingConfig, load_tracking_config

__all__ = [
    "COMMON_SECTIONS",
    "StartConfig",
    "MeasurementConfig",
    "Profile",
    "RunConfigs",
    "profile_sections",
    "load_profile",
    "load_run_configs",
    "load_estimator_config",
    "route_overrides",
]

#: the sections of a run that are not an estimator's
COMMON_SECTIONS = ("start", "metrics", "measurements", "validation", "tracking")


def _shared_sections(names: Sequence[str]) -> tuple[str, ...]:
    """The shared config sections (``graph``) of the estimators ``names``, each once."""
    return tuple(dict.fromkeys(s for n in names for s in get_spec(n).shared_sections))


def profile_sections() -> tuple[str, ...]:
    """The sections a profile may have: :data:`COMMON_SECTIONS`, the estimators' shared sections, the estimators."""
    names = estimator_names()
    return (*COMMON_SECTIONS, *_shared_sections(names), *names)


@dataclass
class StartConfig:
    """How the estimators start (override as ``start.KEY=VALUE``).

    Attributes:
        source: ``ground_truth`` (the ground truth's pose at its first epoch inside the IMU's span, with the sigmas
            below) or ``measurements`` (only what the estimators are given: the first measurement's position and
            covariance, its yaw or else the direction of the chord to the first later measurement at least
            ``min_chord_m`` away, with ``sigma_yaw_deg``; it is the start, not also an update).
        sigma_xy_m: sigma of the initial position (``ground_truth``).
        sigma_yaw_deg: sigma of the initial yaw (``ground_truth``, and a chord's yaw).
        min_chord_m: the shortest chord a start yaw is taken from (``measurements``).
        velocity: ``truth`` (finite difference of the ground truth, sigma ``velocity_sigma_mps``) or ``unknown``
            (zero with sigma ``unknown_velocity_sigma_mps``).
        velocity_sigma_mps: sigma of a known initial velocity.
        unknown_velocity_sigma_mps: sigma of an unknown initial velocity.
    """

    source: str = "ground_truth"
    sigma_xy_m: float = 0.5
    sigma_yaw_deg: float = 2.0
    min_chord_m: float = 5.0
    velocity: str = "truth"
    velocity_sigma_mps: float = 0.5
    unknown_velocity_sigma_mps: float = 10.0

    RANGES: ClassVar[dict[str, str]] = {
        "sigma_xy_m": ">0",
        "sigma_yaw_deg": ">0",
        "min_chord_m": ">0",
        "velocity_sigma_mps": ">0",
        "unknown_velocity_sigma_mps": ">0",
    }

    def __post_init__(self):
        if self.source not in ("ground_truth", "measurements"):
            raise ValueError(f"source={self.source!r}: expected 'ground_truth' or 'measurements'")
        if self.velocity not in ("truth", "unknown"):
            raise ValueError(f"velocity={self.velocity!r}: expected 'truth' or 'unknown'")
        if self.source == "measurements" and self.velocity == "truth":
            raise ValueError("velocity='truth' needs source='ground_truth' (set start.velocity=unknown)")


@dataclass
class MeasurementConfig:
    """What the runner changes in a drive's measurements (override as ``measurements.KEY=VALUE``).

    Attributes:
        position_sigma_m: when set, every measurement's position covariance becomes ``position_sigma_m**2 * I``
            (x-y and position-yaw correlations dropped, the yaw variance kept): the sensor's figure where the
            drive's files carry another (e.g. the gtsam KITTI logs converted with GTSAM's example's 0.265 m).
    """

    position_sigma_m: float | None = None

    RANGES: ClassVar[dict[str, str]] = {"position_sigma_m": ">0"}


@dataclass(frozen=True)
class Profile:
    """A profile: per section (:func:`profile_sections`) the ``key=value`` overrides it applies.

    Attributes:
        path: the YAML file.
        overrides: section -> overrides, in file order (sections absent from the file are empty).
    """

    path: str
    overrides: Mapping[str, tuple[str, ...]]

    def section(self, name: str) -> tuple[str, ...]:
        return self.overrides.get(name, ())


def _dotlist(node, prefix: str = "") -> list[str]:
    """Flattens a nested mapping into ``a.b=value`` overrides (YAML scalars: true/false/null, numbers, text)."""
    if isinstance(node, Mapping):
        out = []
        for key, value in node.items():
            out.extend(_dotlist(value, f"{prefix}{key}."))
        return out
    if isinstance(node, bool):
        text = "true" if node else "false"
    elif node is None:
        text = "null"
    elif isinstance(node, (int, float)):
        text = repr(node)
    elif isinstance(node, str):
        text = node
    else:
        raise ValueError(f"{prefix[:-1]}: expected a mapping or a scalar, got {type(node).__name__}")
    return [f"{prefix[:-1]}={text}"]


def load_profile(name_or_path: str) -> Profile:
    """Loads a profile: a name (``gtsam_kitti`` -> ``configs/profiles/gtsam_kitti.yaml``) or a YAML file path.

    Raises:
        FileNotFoundError: no such profile (the message lists the shipped ones).
        ValueError: unparsable YAML, a section that is not one of :data:`profile_sections()`, or a non-mapping section.
    """
    from pathlib import Path

    from omegaconf import OmegaConf

    from geoloc.config import config_dir

    shipped = config_dir() / "profiles"
    path = Path(name_or_path)
    if not path.is_file() and path.suffix == "" and len(path.parts) == 1:
        path = shipped / f"{name_or_path}.yaml"
    if not path.is_file():
        names = sorted(p.stem for p in shipped.glob("*.yaml"))
        raise FileNotFoundError(f"profile {name_or_path!r}: no such file or shipped profile (shipped: {names})")
    from geoloc.io.text import read_text

    read_text(path, "profile")  # UTF-8 (with or without BOM) or an error naming the line and the encoding
    try:
        data = OmegaConf.to_container(OmegaConf.load(path)) or {}
    except Exception as e:  # yaml errors come in several types
        raise ValueError(f"{path}: cannot parse YAML: {e}") from e
    if not isinstance(data, Mapping):
        raise ValueError(f"{path}: expected a mapping of sections {list(profile_sections())}")
    overrides: dict[str, tuple[str, ...]] = {}
    for section, body in data.items():
        if section not in profile_sections():
            raise ValueError(f"{path}: unknown section {section!r}; expected some of {list(profile_sections())}")
        if body is not None and not isinstance(body, Mapping):
            raise ValueError(f"{path}: section {section!r} must be a mapping of keys")
        try:
            overrides[section] = tuple(_dotlist(body or {}))
        except ValueError as e:
            raise ValueError(f"{path}: section {section!r}: {e}") from e
    try:  # a shipped profile is named relative to the repository (the JSON outputs record it)
        shown = str(path.resolve().relative_to(config_dir().resolve().parent))
    except ValueError:
        shown = str(path)
    return Profile(shown, overrides)


@dataclass(frozen=True)
class RunConfigs:
    """Every config of a run.

    Attributes:
        estimators: estimator name -> its config object.
        start: the initial state's settings.
        metrics: the evaluation's settings.
        measurements: what is changed in the drive's measurements.
        validation: the input checks' policy (geoloc.estimation.validate).
        profile: the profile's file, or None.
        tracking: the closed loop's config (geoloc.tracking), for drives registered in the loop.
        support: configs of estimators the run builds without rows of their own (an estimator's
            ``EstimatorSpec.uses``, the closed loop's ``tracking.source_loop``), loaded like the others.
    """

    estimators: Mapping[str, object]
    start: StartConfig
    metrics: MetricsConfig
    measurements: MeasurementConfig
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    profile: str | None = None
    tracking: TrackingConfig = field(default_factory=load_tracking_config)
    support: Mapping[str, object] = field(default_factory=dict)

    def config_of(self, name: str):
        """The run's config of estimator ``name`` (a row's or a supporting one's)."""
        if name in self.estimators:
            return self.estimators[name]
        if name in self.support:
            return self.support[name]
        raise KeyError(f"estimator {name!r}: not in this run's configs ({[*self.estimators, *self.support]})")

    def build_configs(self) -> dict[str, object]:
        """Every config of the run by estimator, for builders that build on another (``EstimatorSpec.build``)."""
        return {**self.support, **self.estimators}


def load_run_configs(
    names: Sequence[str],
    overrides: Sequence[str] = (),
    profile: str | Profile | None = None,
    files: Mapping[str, str] | None = None,
    default: str | None = None,
) -> RunConfigs:
    """The configs of a run: per estimator its file (``files``, default its spec's under configs/), then the
    profile's shared sections (``graph:``, for every estimator that reads that file) and its own section, then the
    command line's overrides in the same order (routed by :func:`route_overrides`; ``default`` as there).

    Raises:
        ValueError: an unknown estimator, or an override that fits no prefix.
    """
    if isinstance(profile, str):
        profile = load_profile(profile)
    for n in names:
        get_spec(n)  # an unknown name: an error listing the registered ones
    ov = route_overrides(overrides, names if default is not None else estimator_names(), default)
    pre = (lambda section: list(profile.section(section))) if profile is not None else (lambda section: [])
    files = files or {}

    def estimator_overrides(name: str) -> list[str]:
        shared = tuple(get_spec(name).shared_sections)
        return [
            *(f"{sec}.{o}" for sec in shared for o in pre(sec)),
            *pre(name),
            *(f"{sec}.{o}" for sec in shared for o in ov.get(sec, [])),
            *ov.get(name, []),
        ]

    tracking = load_tracking_config("tracking.yaml", [*pre("tracking"), *ov["tracking"]])
    estimators = {n: load_estimator_config(n, files.get(n), estimator_overrides(n)) for n in names}
    wanted = [u for n in names for u in get_spec(n).uses]
    if any(get_spec(n).takes_measurements and not get_spec(n).causal for n in names):
        wanted.append(tracking.source_loop)  # a smoother of the closed loop registers in that estimator's loop
    support: dict[str, object] = {}
    for name in wanted:
        if name not in estimators and name not in support:
            support[name] = load_estimator_config(name, files.get(name), estimator_overrides(name))
    return RunConfigs(
        estimators=estimators,
        start=load_config(StartConfig, None, [*pre("start"), *ov["start"]], name="start"),
        metrics=load_config(MetricsConfig, None, [*pre("metrics"), *ov["metrics"]], name="metrics"),
        measurements=load_config(
            MeasurementConfig, None, [*pre("measurements"), *ov["measurements"]], name="measurements"
        ),
        validation=load_config(ValidationConfig, None, [*pre("validation"), *ov["validation"]], name="validation"),
        profile=None if profile is None else profile.path,
        tracking=tracking,
        support=support,
    )


def route_overrides(overrides: Sequence[str], names: Sequence[str], default: str | None = None) -> dict[str, list[str]]:
    """Routes ``key=value`` overrides by their first key: ``start.``, ``metrics.``, ``measurements.``,
    ``validation.``, ``tracking.`` and, with several estimators (``default`` None, as in ``compare``), the
    estimator names (``isam2.isam2.lag_s=10``) and the shared sections of their specs (``graph.imu.x=1``: every
    estimator that reads the graph). With one estimator (``default``, as in ``track``/``smooth``) every other
    override is that estimator's (``isam2.lag_s=10``, ``graph.imu.x=1``).

    Returns:
        prefix -> overrides without the prefix (keys ``start``, ``metrics``, ``measurements``, ``validation``,
        ``tracking``, ``names`` and, without ``default``, the shared sections).

    Raises:
        ValueError: an override that fits no prefix (``compare``).
    """
    common = COMMON_SECTIONS
    shared = _shared_sections(names) if default is None else ()
    prefixes = common if default is not None else (*common, *names, *shared)
    out: dict[str, list[str]] = {p: [] for p in (*common, *names, *shared)}
    for item in overrides:
        head, _, rest = item.partition(".")
        if head in prefixes and rest:
            out[head].append(rest)
        elif default is not None:
            out[default].append(item)
        else:
            raise ValueError(f"override {item!r}: expected PREFIX.key=value with PREFIX one of {list(prefixes)}")
    return out

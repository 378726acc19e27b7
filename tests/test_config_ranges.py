"""Value checks of the config system: ``RANGES`` declarations, :func:`geoloc.config.check_ranges`, and every
shipped YAML in configs/ loading with its schema."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
from dataclasses import dataclass, field
from typing import ClassVar

import pytest

from factors.config import (
    BatchConfig,
    BatchEstimatorConfig,
    ConstraintConfig,
    GraphConfig,
    ImuPreintegrationConfig,
    InitialPriorConfig,
    Isam2Config,
    Isam2EstimatorConfig,
    MeasurementFactorConfig,
    MotionFactorConfig,
)
from geoloc.aerial.fetch import FetchConfig
from geoloc.calibration import CalibrationConfig
from geoloc.config import ConfigError, check_ranges, config_dir, load_config
from geoloc.estimation.ekf import EkfConfig
from geoloc.estimation.registry import estimator_names
from geoloc.estimation.validate import ValidationConfig
from geoloc.experiment import MeasurementConfig, StartConfig, load_estimator_config, load_run_configs
from geoloc.io.dataset_config import DatasetConfig, load_dataset_config
from geoloc.metrics import MetricsConfig
from geoloc.model.config import ModelConfig
from geoloc.odometry import LidarOdometryConfig
from geoloc.sim.drive import AerialConfig, SimulationConfig, load_simulation_config
from geoloc.sim.imu import ImuNoiseConfig
from geoloc.sim.motion import SpeedProfileConfig
from geoloc.sim.rig import RigConfig
from geoloc.sim.route import RouteConfig
from geoloc.sim.sensors import CameraConfig, LidarConfig, SensorConfig
from geoloc.sim.town import STYLES, TownConfig, load_town_config
from geoloc.sim.world import WorldConfig
from geoloc.tracking import LostConfig, SecondPassConfig, TrackingConfig, load_tracking_config
from geoloc.train.data import TrainDataConfig
from geoloc.train.samples import AugmentConfig
from geoloc.train.trainer import OptimConfig, TrainConfig, ValConfig

# ---------------------------------------------------------------- check_ranges on small schemas


@dataclass
class _Leaf:
    RANGES: ClassVar[dict[str, str]] = {
        "p": "(0, 1)",
        "frac": "[0,1]",
        "half": "(0, 1]",
        "pct": "[1, 100]",
        "sigma_m": ">0",
        "lag_s": ">=0",
        "neg": "<0",
        "cap": "<= 2.5e1",
        "maybe_m": ">0",
        "widths": ">=1",
    }

    p: float = 0.5
    frac: float = 0.0
    half: float = 1.0
    pct: int = 100
    sigma_m: float = 1.0
    lag_s: float = 0.0
    neg: float = -1.0
    cap: float = 25.0
    maybe_m: float | None = None
    widths: list[int] = field(default_factory=lambda: [1, 2, 3])
    name: str = "x"


@dataclass
class _Root:
    RANGES: ClassVar[dict[str, str]] = {"rate_hz": ">0"}

    rate_hz: float = 10.0
    leaf: _Leaf = field(default_factory=_Leaf)
    leaves: list[_Leaf] = field(default_factory=list)
    named: dict[str, _Leaf] = field(default_factory=dict)


def _error(obj, prefix: str = "") -> str:
    with pytest.raises(ConfigError) as e:
        check_ranges(obj, prefix)
    return str(e.value)


def test_defaults_and_boundaries_pass():
    check_ranges(_Root(leaves=[_Leaf()], named={"a": _Leaf()}))
    check_ranges(_Leaf(p=1e-9, frac=1.0, half=1e-9, pct=1, lag_s=0.0, cap=-1e9, maybe_m=0.1, widths=[]))


@pytest.mark.parametrize(
    "change, message",
    [
        ({"p": 0.0}, "p=0.0: must be in (0, 1)"),
        ({"p": 1.0}, "p=1.0: must be in (0, 1)"),
        ({"frac": -0.01}, "frac=-0.01: must be in [0, 1]"),
        ({"frac": 1.5}, "frac=1.5: must be in [0, 1]"),
        ({"half": 0.0}, "half=0.0: must be in (0, 1]"),
        ({"pct": 101}, "pct=101: must be in [1, 100]"),
        ({"sigma_m": 0.0}, "sigma_m=0.0: must be > 0"),
        ({"lag_s": -3.0}, "lag_s=-3.0: must be >= 0"),
        ({"neg": 0.0}, "neg=0.0: must be < 0"),
        ({"cap": 25.5}, "cap=25.5: must be <= 25"),
        ({"maybe_m": -1.0}, "maybe_m=-1.0: must be > 0"),
        ({"sigma_m": float("nan")}, "sigma_m=nan: must be > 0"),
        ({"widths": [4, 0, 2]}, "widths[1]=0: must be >= 1"),
    ],
)
def test_violation_names_key_value_and_rule(change, message):
    assert _error(_Leaf(**change)) == message


def test_nested_paths_in_the_message():
    assert _error(_Root(rate_hz=-1.0)) == "rate_hz=-1.0: must be > 0"
    assert _error(_Root(leaf=_Leaf(p=2.0))) == "leaf.p=2.0: must be in (0, 1)"
    assert _error(_Root(leaves=[_Leaf(), _Leaf(lag_s=-1.0)])) == "leaves[1].lag_s=-1.0: must be >= 0"
    assert _error(_Root(named={"b": _Leaf(widths=[0])})) == "named.b.widths[0]=0: must be >= 1"
    assert _error(_Leaf(p=2.0), "isam2") == "isam2.p=2.0: must be in (0, 1)"


def test_first_violation_in_field_order():
    assert _error(_Leaf(p=2.0, lag_s=-1.0)).startswith("p=2.0")


@dataclass
class NotAField:
    RANGES: ClassVar[dict[str, str]] = {"sigma": ">0"}
    sigma_m: float = 1.0


@dataclass
class _Outer:  # a bad declaration deep inside
    inner: NotAField = field(default_factory=NotAField)


def test_bad_declarations_are_type_errors():
    with pytest.raises(TypeError, match="NotAField.*'sigma' is not a field"):
        check_ranges(NotAField())

    @dataclass
    class BadSpec:
        RANGES: ClassVar[dict[str, str]] = {"sigma_m": "positive"}
        sigma_m: float = 1.0

    with pytest.raises(TypeError, match="BadSpec.*sigma_m.*bad range"):
        check_ranges(BadSpec())

    @dataclass
    class EmptyInterval:
        RANGES: ClassVar[dict[str, str]] = {"sigma_m": "(1, 0)"}
        sigma_m: float = 1.0

    with pytest.raises(TypeError, match="EmptyInterval.*empty interval"):
        check_ranges(EmptyInterval())

    @dataclass
    class NotANumber:
        RANGES: ClassVar[dict[str, str]] = {"name": ">0"}
        name: str = "x"

    with pytest.raises(TypeError, match="NotANumber.*name holds str"):
        check_ranges(NotANumber())
    with pytest.raises(TypeError, match="dataclass instance"):
        check_ranges(_Leaf)
    with pytest.raises(TypeError, match="NotAField"):  # not wrapped into a ConfigError: a programming error
        load_config(_Outer)


def test_load_config_checks_ranges_and_names_the_source(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("leaf:\n  p: 1.5\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: leaf\.p=1\.5: must be in \(0, 1\)"):
        load_config(_Root, f)
    with pytest.raises(ConfigError, match=r"^overrides \['leaf\.lag_s=-3'\]: leaf\.lag_s=-3\.0: must be >= 0"):
        load_config(_Root, None, ["leaf.lag_s=-3"])
    with pytest.raises(ConfigError, match=r"^overrides \['start\.leaf\.lag_s=-3'\]: start\.leaf\.lag_s=-3\.0"):
        load_config(_Root, None, ["leaf.lag_s=-3"], name="start")
    both = r"c\.yaml with overrides \['rate_hz=0', 'leaf\.p=0\.5'\]: rate_hz=0\.0: must be > 0"
    with pytest.raises(ConfigError, match=both):
        load_config(_Root, f, ["rate_hz=0", "leaf.p=0.5"])
    assert load_config(_Root, f, ["leaf.p=0.5"]).leaf.p == 0.5


# ---------------------------------------------------------------- the estimators' configs


def test_estimator_overrides_out_of_range():
    with pytest.raises(ConfigError) as e:
        load_estimator_config("ekf", None, ["gate_probability=2"])
    assert "gate_probability=2.0" in str(e.value) and "(0, 1)" in str(e.value)
    assert "estimators/ekf.yaml" in str(e.value)
    with pytest.raises(ConfigError, match=r"isam2\.lag_s=-3\.0: must be >= 0"):
        load_estimator_config("isam2", None, ["isam2.lag_s=-3"])
    with pytest.raises(ConfigError, match=r"graph\.imu\.gyro_noise_density_radps_rthz=0\.0: must be > 0"):
        load_estimator_config("batch", None, ["graph.imu.gyro_noise_density_radps_rthz=0"])
    assert load_estimator_config("isam2", None, ["isam2.lag_s=0"]).isam2.lag_s == 0.0  # 0: keep every state


# ---------------------------------------------------------------- every touched schema


def _holds_schema(cls: type) -> bool:
    """A ``...Config`` dataclass with a field whose default is a dataclass declaring ``RANGES`` (GraphConfig,
    SensorConfig; not RunConfigs, a run's loaded configs)."""
    if not cls.__name__.endswith("Config"):
        return False
    for f in dataclasses.fields(cls):
        if f.default_factory is not dataclasses.MISSING and "RANGES" in vars(type(f.default_factory())):
            return True
    return False


def _discover_schemas() -> list[type]:
    """Every config dataclass of geoloc/ and factors/ that declares ``RANGES`` or holds a nested schema: found by
    walking the packages, so a new schema is checked without being listed here."""
    found = {}
    for pkg in ("geoloc", "factors"):
        for info in pkgutil.walk_packages(importlib.import_module(pkg).__path__, pkg + "."):
            mod = importlib.import_module(info.name)
            for obj in vars(mod).values():
                if inspect.isclass(obj) and dataclasses.is_dataclass(obj) and obj.__module__ == mod.__name__:
                    if "RANGES" in vars(obj) or _holds_schema(obj):
                        found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return [found[k] for k in sorted(found)]


SCHEMAS = _discover_schemas()


def test_discovery_finds_the_known_schemas():
    """The walk sees schemas of both packages, nested ones and top-level ones (guards the discovery itself)."""
    names = {s.__name__ for s in SCHEMAS}
    assert {"EkfConfig", "GraphConfig", "TrackingConfig", "CalibrationConfig", "ModelConfig", "TrainConfig"} <= names
    assert len(SCHEMAS) >= 38


def _default(schema):
    return schema(path="x") if schema is DatasetConfig else schema()


@pytest.mark.parametrize("schema", SCHEMAS, ids=lambda s: s.__name__)
def test_schema_declarations_are_valid_and_defaults_pass(schema):
    check_ranges(_default(schema))  # a RANGES key that is not a field, or a bad spec, raises TypeError


# one bad value per schema (a probability or sigma where the schema has one); None: the loaded base for overrides
BAD = [
    (EkfConfig, "gate_probability=1.0", None),
    (EkfConfig, "gyro_bias_sigma_radps=-1e-3", None),
    (ImuPreintegrationConfig, "accel_bias_rw_mps2_rts=0", None),
    (InitialPriorConfig, "z_sigma_m=0", None),
    (MeasurementFactorConfig, "loose_sigma=-1", None),
    (ConstraintConfig, "lateral_sigma_mps=0", None),
    (ConstraintConfig, "correlation_s=0", None),
    (GraphConfig, "prior.roll_pitch_sigma_rad=-0.1", None),
    (Isam2Config, "gate_probability=0", None),
    (Isam2Config, "reseed_yaw_sigma_deg=0", None),
    (BatchConfig, "relative_error_tol=-1e-5", None),
    (BatchConfig, "gnc_outlier_weight=1", None),
    (Isam2EstimatorConfig, "isam2.gate_probability=1.5", None),
    (BatchEstimatorConfig, "graph.constraints.vertical_sigma_mps=-0.3", None),
    (MetricsConfig, "lost_threshold_m=0", None),
    (AerialConfig, "jpeg_quality=0", None),
    (SimulationConfig, "sensors.lidar.dropout_prob=1.5", None),
    (WorldConfig, "ground_res_m=0", None),
    (RigConfig, "ring_hfov_deg=180", None),
    (RouteConfig, "intersection_stop_prob=-0.25", None),
    (LidarConfig, "range_sigma_m=-0.02", None),
    (CameraConfig, "white_balance_sigma=-0.06", None),
    (SensorConfig, "camera.sky_zenith_rgb=[0.2,-0.4,0.7]", None),
    (SpeedProfileConfig, "speed_variation=-0.15", None),
    (ImuNoiseConfig, "gyro_bias_sigma_radps=-2e-5", None),
    (TownConfig, "gabled_prob=1.2", None),
    (AugmentConfig, "shift_frac=1.5", None),
    (TrainDataConfig, "duration_s=0", None),
    (OptimConfig, "ema_decay=1.5", None),
    (ValConfig, "frames=0", None),
    (TrainConfig, "augment.colour_jitter=-0.2", None),
    (ModelConfig, "voxel_m=-0.35", None),
    (DatasetConfig, "gps_sigma_m=-1", "datasets/gtsam_kitti.yaml"),
    (MotionFactorConfig, "robust_k=0", None),
    (LidarOdometryConfig, "min_inlier_fraction=1.5", None),
    (FetchConfig, "rate_limit_per_s=0", None),
    (MeasurementConfig, "position_sigma_m=0", None),
    (StartConfig, "min_chord_m=-1", None),
    (CalibrationConfig, "unmeasured_spread=1.5", None),
    (ValidationConfig, "min_measurement_share=2", None),
    (LostConfig, "nis_probability=1", None),
    (LostConfig, "search_n_sigma=0", None),
    (SecondPassConfig, "match_s=-0.01", None),
    (TrackingConfig, "calibration.cov_scale=0", None),
]


@pytest.mark.parametrize("schema, override, path", BAD, ids=lambda v: getattr(v, "__name__", v))
def test_schema_rejects_a_bad_value(schema, override, path):
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=rf"{key.replace('.', r'[.]')}(\[\d+\])?="):
        if schema is DatasetConfig:
            load_dataset_config(path, [override])
        else:
            load_config(schema, path, [override])


def test_every_schema_has_a_bad_value_test():
    ranged = {s for s in SCHEMAS if getattr(s, "RANGES", None)}
    missing = sorted(s.__name__ for s in ranged - {s for s, _, _ in BAD})
    assert not missing, f"schemas without a bad-value case in BAD: {missing}"


def test_ranges_of_optional_fields():
    # DatasetConfig's gtsam_kitti-only options are None for other formats: None passes
    assert load_dataset_config("datasets/kitti360.yaml").gps_sigma_m is None
    assert load_dataset_config("datasets/gtsam_kitti.yaml").gps_sigma_m is None
    with pytest.raises(ConfigError, match="gps_every_n"):
        load_dataset_config("datasets/gtsam_kitti.yaml", ["gps_every_n=0"])


# ---------------------------------------------------------------- every shipped YAML loads


def _load_train(rel: str):
    cfg = load_config(TrainConfig, rel)
    for town in (*cfg.data.train, *cfg.data.val)[:1]:  # the simulator config every town is made with
        load_simulation_config("sim/default.yaml", [f"seed={town.seed}", f"style={town.style}",
                               f"duration_s={cfg.data.duration_s}", *cfg.data.sim_overrides])  # fmt: skip
    return cfg


LOADERS = {
    "calibration.yaml": lambda rel: load_config(CalibrationConfig, rel),
    "tracking.yaml": lambda rel: load_tracking_config(rel),
    "datasets/generic_csv.yaml": lambda rel: load_dataset_config(rel),
    "datasets/gtsam_kitti.yaml": lambda rel: load_dataset_config(rel),
    "datasets/kitti360.yaml": lambda rel: load_dataset_config(rel),
    "datasets/kitti_raw.yaml": lambda rel: load_dataset_config(rel),
    "estimators/ekf.yaml": lambda rel: load_estimator_config("ekf", rel),
    "estimators/isam2.yaml": lambda rel: load_estimator_config("isam2", rel),
    "estimators/batch.yaml": lambda rel: load_estimator_config("batch", rel),
    "estimators/graph.yaml": lambda rel: load_config(GraphConfig, rel),
    "profiles/gtsam_kitti.yaml": lambda rel: load_run_configs(estimator_names(), profile=str(config_dir() / rel)),
    "sim/default.yaml": lambda rel: load_simulation_config(rel),
    "sim/imu_noise.yaml": lambda rel: load_config(ImuNoiseConfig, rel),
    **{f"sim/town_{s}.yaml": (lambda rel, s=s: load_town_config(s)) for s in STYLES},
    "train/default.yaml": _load_train,
    "train/paper.yaml": _load_train,
    "train/accumulate.yaml": _load_train,
    "train/accumulate_wide.yaml": _load_train,
}


def test_every_shipped_yaml_has_a_loader():
    shipped = {str(p.relative_to(config_dir())) for p in config_dir().rglob("*.yaml")}
    assert shipped == set(LOADERS)


@pytest.mark.parametrize("rel", sorted(LOADERS))
def test_shipped_yaml_loads(rel):
    cfg = LOADERS[rel](rel)
    if dataclasses.is_dataclass(cfg):
        check_ranges(cfg)


@pytest.mark.parametrize("name", ["ekf", "isam2", "batch"])
def test_shipped_estimator_yaml_equals_the_code_defaults(name):
    """One source: configs/estimators/*.yaml hold exactly the schema defaults (unit tests that build configs from
    code run what `geoloc compare` runs)."""
    from geoloc.estimation.registry import get_spec, load_estimator_config

    def differences(a, b, prefix=""):
        if dataclasses.is_dataclass(a):
            for f in dataclasses.fields(a):
                yield from differences(getattr(a, f.name), getattr(b, f.name), f"{prefix}{f.name}.")
        elif a != b:
            yield f"{prefix[:-1]}: yaml {a!r}, code {b!r}"

    assert list(differences(load_estimator_config(name), get_spec(name).schema())) == []


# ---------------------------------------------------------------- one source per value


@pytest.mark.parametrize(
    "schema, rel",
    [
        (CalibrationConfig, "calibration.yaml"),
        (TrackingConfig, "tracking.yaml"),
        (EkfConfig, "estimators/ekf.yaml"),
        (Isam2EstimatorConfig, "estimators/isam2.yaml"),
        (BatchEstimatorConfig, "estimators/batch.yaml"),
        (GraphConfig, "estimators/graph.yaml"),
        (SimulationConfig, "sim/default.yaml"),
        (ImuNoiseConfig, "sim/imu_noise.yaml"),
        (TrainConfig, "train/default.yaml"),
    ],
    ids=lambda v: getattr(v, "__name__", v),
)
def test_schema_defaults_are_the_shipped_defaults_file(schema, rel):
    """A library user who builds a config in code gets what the command line gets from its defaults file (the
    fitted calibration and the shipped model's training recipe included): every value of the schema's defaults equals
    the file's. The other recipes (train/paper.yaml, train/accumulate*.yaml, profiles/, datasets/, the town styles)
    are variants on top of the defaults, not defaults themselves."""
    loaded = LOADERS[rel](rel)
    diffs = _differences(schema(), loaded)
    assert not diffs, f"{rel} and {schema.__name__}() differ: {diffs}"


def _differences(a, b, path: str = "") -> list[str]:
    if dataclasses.is_dataclass(a) and type(a) is type(b):
        return [d for f in dataclasses.fields(a) for d in _differences(getattr(a, f.name), getattr(b, f.name),
                                                                     f"{path}.{f.name}")]  # fmt: skip
    return [] if a == b else [f"{path or 'value'}: {a!r} in code, {b!r} in the file"]

"""The experiment layer: from a drive to a result table, for any registered estimator.

- :mod:`~geoloc.experiment.configs`: a run's configs (estimators, start, metrics, profiles, overrides);
- :mod:`~geoloc.experiment.inputs`: a drive's inputs, prepared once for every estimator;
- :mod:`~geoloc.experiment.runs`: runs of registered estimators (geoloc.estimation.registry), evaluated;
- :mod:`~geoloc.experiment.closed_loop`: every estimator in the closed loop (registration in the loop);
- :mod:`~geoloc.experiment.drive_run`: one drive the way the commands run it (loop, drive or cached);
- :mod:`~geoloc.experiment.report`: tables, the comparison JSON, the output files;
- :mod:`~geoloc.experiment.demo`: ``geoloc demo``.

It builds estimators through the registry only, so it names no estimator package (``factors`` registers the
GTSAM ones through an entry point); the runners in runners/ parse arguments and call it.
"""

from geoloc.experiment.configs import (
    MeasurementConfig,
    Profile,
    RunConfigs,
    StartConfig,
    load_estimator_config,
    load_profile,
    load_run_configs,
    route_overrides,
)
from geoloc.experiment.inputs import RunInputs, prepare_inputs
from geoloc.experiment.report import comparison_dict, format_table, write_outputs
from geoloc.experiment.runs import EstimatorRun, estimator_rows, evaluate_rows, run_configs, run_drive, run_named

__all__ = [
    "MeasurementConfig",
    "Profile",
    "RunConfigs",
    "StartConfig",
    "load_estimator_config",
    "load_profile",
    "load_run_configs",
    "route_overrides",
    "RunInputs",
    "prepare_inputs",
    "comparison_dict",
    "format_table",
    "write_outputs",
    "EstimatorRun",
    "estimator_rows",
    "evaluate_rows",
    "run_configs",
    "run_drive",
    "run_named",
]

"""What a run shows and leaves: the metrics table, the comparison JSON, and the output folder's files (TUM,
covariances, geo CSV and GeoJSON, pictures)."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

from geoloc.experiment.inputs import RunInputs
from geoloc.experiment.runs import EstimatorRun

__all__ = ["TABLE_KEYS", "format_table", "format_tables", "comparison_dict", "write_outputs"]

log = logging.getLogger(__name__)

TABLE_KEYS = ("ape_mean_m", "ape_rmse_m", "ape_median_m", "ape_max_m", "yaw_mean_deg", "tracked")


def format_table(runs: Sequence[EstimatorRun], held_out: bool = False) -> str:
    """A fixed-width table of the runs' metrics (all epochs, or the held-out ones)."""
    head = f"{'estimator':<16}" + "".join(f"{k:>14}" for k in (*TABLE_KEYS, "runtime_s"))
    lines = [head, "-" * len(head)]
    for r in runs:
        m = r.metrics_held_out if held_out else r.metrics
        if m is None:
            continue
        cells = []
        for k in TABLE_KEYS:
            val = getattr(m, k)
            cells.append(f"{str(bool(val)):>14}" if k == "tracked" else f"{val:>14.3f}")
        lines.append(f"{r.label:<16}" + "".join(cells) + f"{r.runtime_s:>14.2f}")
    return "\n".join(lines)


def format_tables(runs: Sequence[EstimatorRun], inputs: RunInputs) -> str:
    """The metrics table, and the held-out one when there are held-out epochs."""
    text = format_table(runs)
    if len(inputs.held_out_t_s):
        text += f"\n\nheld-out epochs only ({len(inputs.held_out_t_s)}):\n" + format_table(runs, held_out=True)
    return text


def comparison_dict(runs: Sequence[EstimatorRun], context: Mapping | None = None) -> dict:
    """JSON-ready comparison: per row the required keys, runtime, held-out metrics and statistics."""
    out: dict = {"estimators": {}}
    if context:
        out.update(context)
    for r in runs:
        row: dict = {"runtime_s": r.runtime_s, "n_states": len(r.trajectory)}
        if r.metrics is not None:
            row.update(r.metrics.to_dict())
        if r.metrics_held_out is not None:
            row["held_out"] = r.metrics_held_out.to_dict()
        row.update(r.extra)
        out["estimators"][r.label] = row
    return out


def write_outputs(
    out_dir, runs: Sequence[EstimatorRun], inputs: RunInputs, json_name: str, context: Mapping, anchor=None
) -> dict:
    """Writes OUT/<row>.tum and OUT/<row>.cov.csv for every run; with the drive's geo ``anchor`` also
    OUT/<row>.geo.csv and OUT/trajectories.geojson (geoloc.io.geo_outputs); OUT/<json_name>
    (:func:`comparison_dict`) and the pictures (trajectories.png, errors.png, and comparison.png when there are
    several rows). Returns the JSON dict."""
    from pathlib import Path

    from geoloc.io.atomic import write_json_atomic
    from geoloc.io.geo_outputs import write_cov_csv, write_geo_csv, write_geojson
    from geoloc.io.tum import write_tum
    from geoloc.plots import plot_comparison, plot_errors, plot_trajectories

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for r in runs:
        tr = r.trajectory
        write_tum(out / f"{r.label}.tum", tr.t_s, tr.T_world_body, comment=f"geoloc {r.label}")
        write_cov_csv(out / f"{r.label}.cov.csv", tr.t_s, tr.cov_xy_yaw)
        if anchor is not None:
            write_geo_csv(out / f"{r.label}.geo.csv", anchor, tr.t_s, tr.T_world_body, tr.cov_xy_yaw)
    if anchor is not None:
        lines = [(r.label, "estimate", r.trajectory.t_s, r.trajectory.T_world_body) for r in runs]
        if inputs.ground_truth is not None:
            lines.append(("ground_truth", "ground_truth", inputs.ground_truth.t_s, inputs.ground_truth.T_world_body))
        write_geojson(out / "trajectories.geojson", anchor, lines)
    else:
        log.warning("%s: the drive has no geo anchor: no <row>.geo.csv or trajectories.geojson (local frame only)",
                    context.get("drive", out))  # fmt: skip
    context = {**context, "geo_outputs": anchor is not None}
    result = comparison_dict(runs, context)
    write_json_atomic(out / json_name, result)
    title = str(context.get("drive", ""))
    plot_trajectories(inputs.ground_truth, [r.trajectory for r in runs], out / "trajectories.png", title)
    metrics = [r.metrics for r in runs if r.metrics is not None]
    if metrics:
        plot_errors(metrics, out / "errors.png", title)
        if len(runs) > 1:
            plot_comparison(inputs.ground_truth, [r.trajectory for r in runs], metrics, out / "comparison.png", title)
    return result

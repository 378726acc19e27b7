"""Many drives at once (`geoloc dataset`): throughput on 1 and 2 Dask workers, and the same figures as alone.

Six simulated drives never used elsewhere (seeds 6601-6606, two per style, 60 s, one registered frame a
second), every estimator in the closed loop with the default configuration, as `geoloc dataset` runs them
(geoloc.experiment.dataset). Run three ways in this one process, each into a fresh folder:

1. alone: each drive as its own task, one after another in this process (no Dask), the figures a user gets from
   running each drive by itself;
2. on a local Dask cluster of 1 worker process;
3. on a local Dask cluster of 2 worker processes;

then 3. again into the same folder (every drive must be skipped: finished, same key). Each task uses one torch
thread (the default of `geoloc dataset`).

Targets (issue 23): every drive's figures (each estimator row's mean APE, RMSE, max, tracked) identical in 1, 2
and 3; the wall time with 2 workers at most 0.65x that with 1 (start-up included: what the user waits for);
the rerun skips all six. Exits 1 when one is missed.

    python benchmarks/bench_dataset.py [--work runs/bench_dataset] [--out benchmarks/results/bench_dataset.json]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _machine import cpu_name  # noqa: E402

from geoloc.estimation.registry import estimator_names  # noqa: E402
from geoloc.experiment import load_run_configs  # noqa: E402
from geoloc.experiment.dataset import DatasetResult, dataset_tasks, format_summary, run_dataset  # noqa: E402
from geoloc.io.atomic import write_json_atomic  # noqa: E402
from geoloc.sim.drive import ensure_drive  # noqa: E402

STYLES = ("urban", "suburban", "rural")
DRIVES = tuple((6601 + i, STYLES[i % 3]) for i in range(6))
TARGET_RATIO = 0.65


def figures(result: DatasetResult) -> dict:
    """Per drive, per row: the figures that must not depend on where the drive ran."""
    return {o.name: {r: (v["ape_mean_m"], v["ape_rmse_m"], v["ape_max_m"], v["tracked"]) for r, v in o.rows.items()}
            for o in result.outcomes}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    here = Path(__file__).resolve().parent
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", default=str(here.parent / "runs" / "bench_dataset"), help="drives and outputs")
    p.add_argument("--out", default=str(here / "results" / "bench_dataset.json"))
    p.add_argument("--duration-s", type=float, default=60.0)
    args = p.parse_args(argv)

    work = Path(args.work)
    drives = []
    t0 = time.perf_counter()
    for seed, style in DRIVES:
        root = work / "drives" / f"{style}_{seed}"
        ensure_drive(root, seed, style, args.duration_s, progress=True)
        drives.append(root)
    print(f"{len(drives)} drives ready in {time.perf_counter() - t0:.1f} s", flush=True)

    cfg = load_run_configs(estimator_names())
    runs: dict[str, DatasetResult] = {}
    totals: dict[str, float] = {}
    for label, workers in (("alone", 0), ("workers_1", 1), ("workers_2", 2)):
        out = work / label
        shutil.rmtree(out, ignore_errors=True)
        tasks = dataset_tasks(drives, cfg, out)
        t = time.perf_counter()
        runs[label] = run_dataset(tasks, workers,
                                  on_outcome=lambda o, lb=label: print(f"  {lb}: {o.name} {o.status} "
                                                                       f"{o.elapsed_s:.1f} s", flush=True))  # fmt: skip
        totals[label] = time.perf_counter() - t
        print(f"{label}: {totals[label]:.1f} s (start-up {runs[label].startup_s:.1f} s)\n"
              f"{format_summary(runs[label])}\n", flush=True)  # fmt: skip
    t = time.perf_counter()
    rerun = run_dataset(dataset_tasks(drives, cfg, work / "workers_2"), 2)
    totals["rerun_workers_2"] = time.perf_counter() - t

    ref = figures(runs["alone"])
    same = {label: figures(r) == ref for label, r in runs.items()}
    ratio = totals["workers_2"] / totals["workers_1"]
    checks = {
        "every drive ran": all(r.counts()["done"] == len(drives) for r in runs.values()),
        "the same per-drive figures alone, on 1 and on 2 workers": all(same.values()),
        f"wall time with 2 workers <= {TARGET_RATIO} x with 1": ratio <= TARGET_RATIO,
        "the rerun skips every finished drive": rerun.counts()["skipped"] == len(drives),
    }
    print(f"{'run':<18}{'wall s':>9}{'start-up s':>12}{'drives/min':>12}{'task CPU s':>12}{'peak MB':>9}")
    for label, r in runs.items():
        rate = 60 * len(drives) / totals[label]
        cpu, mb = sum(o.cpu_s for o in r.outcomes), max(o.peak_rss_mb for o in r.outcomes)
        print(f"{label:<18}{totals[label]:>9.1f}{r.startup_s:>12.1f}{rate:>12.2f}{cpu:>12.1f}{mb:>9.0f}")
    print(f"{'rerun_workers_2':<18}{totals['rerun_workers_2']:>9.1f}{rerun.startup_s:>12.1f}")
    print(f"2 workers / 1 worker: {ratio:.2f} (target <= {TARGET_RATIO}); machine {cpu_name()}")
    for k, v in checks.items():
        print(f"{k}: {'PASS' if v else 'FAIL'}")
    write_json_atomic(args.out, {
        "benchmark": "bench_dataset",
        "cpu": cpu_name(),
        "duration_s": args.duration_s,
        "drives": [str(d.name) for d in drives],
        "wall_s": totals,
        "ratio_2_over_1": ratio,
        "target_ratio": TARGET_RATIO,
        "same_figures": same,
        "runs": {label: r.to_dict() for label, r in runs.items()},
        "rerun": rerun.to_dict(),
        "checks": checks,
        "pass": all(checks.values()),
    })  # fmt: skip
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())

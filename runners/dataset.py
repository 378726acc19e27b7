"""``geoloc dataset DRIVES... --out OUT [--workers N | --scheduler ADDRESS]``: every drive of a dataset through
the estimators, as independent tasks on Dask (geoloc.experiment.dataset); one folder per drive named by its
config, so a rerun skips finished drives. Prints the table across drives; writes OUT/summary.json."""

from __future__ import annotations

from pathlib import Path

from geoloc.experiment.configs import load_run_configs
from runners._argtypes import IntermixedParser
from runners._estimators import (
    add_estimators_argument,
    add_loop_arguments,
    add_profile_and_overrides,
    estimators_of,
    overrides_of,
)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "dataset",
        help="many drives at once, on local Dask workers or a cluster",
        description="Run every drive of a dataset (drive folders, a folder of drives, KITTI-360 roots) through the "
        "estimators, each drive a task on Dask: registration in the closed loop where a drive has frames and "
        "aerial tiles, else its own measurements; then smoothing. One folder per drive, OUT/<drive>-<key>, the key "
        "a hash of the configs, model and options: a rerun skips the drives it finished, and a failed drive is "
        "reported without stopping the others. Overrides as geoloc compare's.",
    )
    p.__class__ = IntermixedParser
    p.add_argument("drives", nargs="+", metavar="DRIVE", help="drive folders, folders of drives, KITTI-360 roots")
    p.add_argument("--out", required=True, metavar="OUT", help="the folder of the drives' folders and summary.json")
    p.add_argument("--workers", type=int, default=2, help="local worker processes, one thread each (default 2; "
                   "0: one drive after another in this process, no Dask)")  # fmt: skip
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="a running Dask scheduler "
                   "(tcp://HOST:8786): its workers run the drives (they must see DRIVE and OUT)")  # fmt: skip
    p.add_argument("--torch-threads", type=int, default=1, help="torch threads per drive (default 1)")
    add_estimators_argument(p)
    add_profile_and_overrides(p)
    add_loop_arguments(p, replays=False)
    p.set_defaults(func=run)


def run(args) -> int:
    from tqdm import tqdm

    from geoloc.experiment.dataset import dataset_tasks, format_summary, run_dataset
    from geoloc.io.atomic import write_json_atomic

    cfg = load_run_configs(estimators_of(args), overrides_of(args), args.profile)
    tasks = dataset_tasks(args.drives, cfg, args.out, mode=args.registration, tiles=args.tiles, model=args.model,
                          method=args.method, second_pass=not args.no_second_pass,
                          torch_threads=args.torch_threads)  # fmt: skip
    with tqdm(total=len(tasks), desc="drives", unit="drive") as bar:

        def progress(outcome) -> None:
            bar.update(1)
            bar.write(f"{outcome.name}: {outcome.status} in {outcome.elapsed_s:.1f} s"
                      + (f" ({outcome.error})" if outcome.error else ""))  # fmt: skip

        result = run_dataset(tasks, args.workers, args.scheduler, progress)
    print(format_summary(result))
    write_json_atomic(Path(args.out) / "summary.json", {"command": "dataset", "profile": cfg.profile,
                                                        **result.to_dict()})  # fmt: skip
    return 1 if result.counts()["failed"] else 0

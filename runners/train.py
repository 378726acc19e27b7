"""``geoloc train``: simulate the training towns, cache them, train the registration model (resumable; DDP
under torchrun)."""

from __future__ import annotations

import logging

from geoloc.train.pipeline import load_train_config, run_training

log = logging.getLogger("geoloc.train")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train the registration model (simulated towns, cache, soft-triplet training)",
        description="Simulate the towns of the config (or find them), build the training cache, train the aerial "
        "and ground networks with the paper's soft triplet loss, and write OUT/model.pt (EMA weights). Rerun the "
        "same command to resume after an interruption. Several processes: torchrun --nproc_per_node=N -m "
        "runners.cli train ... (gloo on CPU, nccl on GPU).",
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (towns, cache, checkpoints)")
    parser.add_argument(
        "--config", default="train/default.yaml", metavar="YAML", help="config (default: configs/train/default.yaml)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides, e.g. steps=100")
    parser.set_defaults(func=_run)


def _run(args) -> int:
    cfg = load_train_config(args.config, list(args.overrides))
    path = run_training(cfg, args.out, progress=not args.no_progress)
    log.info("model written to %s", path)
    return 0

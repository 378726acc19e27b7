"""The whole training job as one resumable call: simulate the towns, build the cache, train, write the model.

Artifacts under ``out_dir``: ``towns/<style>_<seed>/`` (drives), ``cache/`` (:mod:`geoloc.train.cache`),
``checkpoint.pt``, ``train_log.jsonl``, ``model.pt`` (the EMA weights) and ``train_config.json``. Rerunning the
same command after an interruption continues where it stopped: finished towns and cached frames are kept and
training resumes from the last checkpoint.
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch.distributed as dist

from geoloc.config import load_config
from geoloc.train.cache import build_cache
from geoloc.train.data import generate_towns
from geoloc.train.trainer import TrainConfig, Trainer, setup_distributed

__all__ = ["load_train_config", "run_training"]

log = logging.getLogger(__name__)


def load_train_config(path: str | Path = "train/default.yaml", overrides: list[str] | None = None) -> TrainConfig:
    """The training config: schema defaults, the YAML file (default ``configs/train/default.yaml``), overrides."""
    return load_config(TrainConfig, path, overrides or [])


def run_training(cfg: TrainConfig, out_dir: str | Path, progress: bool = True) -> Path:
    """Simulates, caches and trains (resuming whatever was done); returns the model file.

    Under ``torchrun`` every process joins the process group; process 0 simulates and caches while the others
    wait, then all train together (DDP).
    """
    out_dir = Path(out_dir)
    distributed = setup_distributed()
    rank = dist.get_rank() if distributed else 0
    towns_dir, cache_dir = out_dir / "towns", out_dir / "cache"
    if rank == 0:
        splits = generate_towns(towns_dir, cfg.data, progress=progress)
        build_cache(splits["train"] + splits["val"], cache_dir, cfg.model, progress=progress)
    if distributed:
        dist.barrier()
    splits = generate_towns(towns_dir, cfg.data, progress=False)  # finds them complete
    train = build_cache(splits["train"], cache_dir, cfg.model, progress=False)
    val = build_cache(splits["val"], cache_dir, cfg.model, progress=False)
    log.info("training on %d drives (%d frames), validating on %d drives", len(train),
             sum(len(d.frames) for d in train), len(val))  # fmt: skip
    trainer = Trainer(cfg, train, val, out_dir, progress=progress)
    path = trainer.fit()
    if distributed:
        dist.barrier()
        dist.destroy_process_group()
    return path

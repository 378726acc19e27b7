"""Training (paper IV-B): soft triplet loss with soft OHEM, RAdam, cosine schedule, decoupled weight decay,
layer decay for a pretrained encoder, an EMA of the weights; checkpoints that resume exactly; DDP.

Determinism: every draw of step ``s`` (which frames, which augmentations) comes from a generator seeded by
``(seed, s, sample index in the global batch)``, so a resumed run and a run on several processes draw the same
samples as one uninterrupted process; process ``r`` of ``W`` takes samples ``r*b .. (r+1)*b - 1`` of the global
batch of ``W*b``. DDP averages gradients over processes, which equals the gradient of the mean loss over the
global batch.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
import torch.distributed as dist

from geoloc.io.atomic import atomic_path, to_json, write_json_atomic
from geoloc.model.config import ModelConfig
from geoloc.model.loss import soft_triplet_loss
from geoloc.model.registration import RegistrationModel, batch_to, load_model, save_model
from geoloc.progress import progress_bar
from geoloc.train.cache import CachedDrive
from geoloc.train.data import TrainDataConfig
from geoloc.train.samples import AugmentConfig, SampleMaker

__all__ = ["OptimConfig", "TrainConfig", "Trainer", "cell_sampler", "param_groups"]

log = logging.getLogger(__name__)


@dataclass
class OptimConfig:
    """The paper's recipe (IV-B).

    Attributes:
        lr: initial learning rate of the cosine schedule (paper 3e-4, for a pretrained encoder; the small network
            trains from scratch at 1e-3).
        weight_decay: decoupled weight decay (paper 1e-3).
        layer_decay: learning-rate decay per encoder layer group towards the input, for a pretrained encoder
            (paper 0.8); ignored for the small network, which trains from scratch.
        ema_decay: decay of the exponential moving average of the weights (paper 0.999).
        warmup_steps: linear warm-up before the cosine decay.
        margin: m of the loss (paper 0.1).
        delta: temperature of the loss (paper 0.1).
        grad_clip: clip the gradient norm (0: no clipping).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "lr": ">0",
        "weight_decay": ">=0",
        "layer_decay": ">0",
        "ema_decay": "[0, 1]",
        "warmup_steps": ">=0",
        "margin": ">=0",
        "delta": ">0",
        "grad_clip": ">=0",
    }

    lr: float = 1e-3
    weight_decay: float = 1e-3
    layer_decay: float = 0.8
    ema_decay: float = 0.999
    warmup_steps: int = 100
    margin: float = 0.1
    delta: float = 0.1
    grad_clip: float = 5.0


@dataclass
class ValConfig:
    """Validation during training: single-frame registration of validation frames at a perturbed prior.

    Attributes:
        every_steps: validate every so many steps (and at the end).
        frames: validation frames (evenly spread over the validation towns).
        prior_offset_m: the prior is the ground truth moved by a uniform draw within this radius ...
        prior_offset_deg: ... and this yaw offset.
        select: validation figures whose sum picks the weights ``model.pt`` holds: the EMA weights of the best
            validation so far (ties go to the later step) are kept in ``best_model.pt``; empty: the last
            weights. The last weights are always in ``last_model.pt``.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "every_steps": ">=1",
        "frames": ">=1",
        "prior_offset_m": ">=0",
        "prior_offset_deg": ">=0",
    }

    every_steps: int = 500
    frames: int = 120
    prior_offset_m: float = 8.0
    prior_offset_deg: float = 5.0
    select: list[str] = field(default_factory=lambda: ["recall_1m", "recall_3m"])


@dataclass
class TrainConfig:
    """Everything that makes a model (``configs/train/default.yaml``).

    Attributes:
        data: the towns.
        model: the model.
        augment: augmentations.
        optim: optimiser and loss.
        val: validation.
        seed: of every draw.
        steps: optimiser steps.
        batch_size: samples per step and process (the paper: 1).
        alpha: minimum overlap share of a hypothesis in training (paper 0.3).
        train_rotations: rotation hypotheses per step (a symmetric random subset of the model's set that holds
            the positive; 0: all). Fewer make a step cheaper on CPU.
        cell_m: samples are drawn uniformly over disjoint square cells of this edge (paper 75 m).
        checkpoint_every: steps between checkpoints.
        threads: torch threads per process (0: torch's default).
        device: ``auto`` (CUDA when available, else CPU), ``cpu`` or ``cuda``; under torchrun each process takes
            GPU ``LOCAL_RANK``.
        init_from: a model file whose weights start the training (fine-tuning, e.g. the shipped model on your own
            drives); its networks must be those of ``model`` (backbone, widths, feature_dim), while the sizes
            (grid, crop, search, rotations, accumulation) may differ: the networks are convolutional. None: random
            (or ``model.backbone_weights``).
    """

    RANGES: ClassVar[dict[str, str]] = {
        "steps": ">=0",
        "batch_size": ">=1",
        "alpha": "[0, 1]",
        "train_rotations": ">=0",
        "cell_m": ">0",
        "checkpoint_every": ">=1",
        "threads": ">=0",
    }

    data: TrainDataConfig = field(default_factory=TrainDataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    val: ValConfig = field(default_factory=ValConfig)
    seed: int = 0
    steps: int = 6000
    batch_size: int = 1
    alpha: float = 0.3
    train_rotations: int = 11
    cell_m: float = 75.0
    checkpoint_every: int = 100
    threads: int = 0
    device: str = "auto"
    init_from: str | None = None


def _init_weights(path: str, cfg: ModelConfig) -> dict:
    """The state dict of model file ``path`` for networks of ``cfg``, or a ValueError naming what differs."""
    src, _ = load_model(path)
    for name in ("backbone", "feature_dim", "widths"):
        if getattr(src.cfg, name) != getattr(cfg, name):
            raise ValueError(
                f"init_from: {path}: model.{name} is {getattr(src.cfg, name)!r} there and {getattr(cfg, name)!r} here; "
                "fine-tuning keeps the networks"
            )
    return src.state_dict()


def cell_sampler(drives: list[CachedDrive], cell_m: float) -> list[tuple[int, np.ndarray]]:
    """The disjoint square cells of ``cell_m`` over every drive's frames: a list of (drive index, frame indices).

    Sampling a cell uniformly, then a frame in it, draws samples uniformly over the cells (paper IV-A)."""
    cells = []
    for d, drive in enumerate(drives):
        keys = np.floor(drive.xy_yaw[:, :2] / cell_m).astype(np.int64)
        _, inverse = np.unique(keys, axis=0, return_inverse=True)
        for c in range(int(inverse.max()) + 1 if len(inverse) else 0):
            cells.append((d, np.flatnonzero(inverse.reshape(-1) == c)))
    return cells


def param_groups(model: RegistrationModel, cfg: OptimConfig, pretrained: bool) -> list[dict]:
    """Parameter groups with layer-wise learning-rate decay for a pretrained ConvNeXt encoder, else one group."""
    if not pretrained:
        return [{"params": list(model.parameters()), "lr_scale": 1.0}]
    groups = []
    for net in (model.aerial_net, model.ground_net):
        layers = net.encoder_layer_groups()
        n = len(layers)
        for i, params in enumerate(layers):
            groups.append({"params": params, "lr_scale": cfg.layer_decay ** (n - i)})
        groups.append({"params": net.decoder_parameters(), "lr_scale": 1.0})
    return groups


def _lr_factor(step: int, total: int, warmup: int) -> float:
    if step < warmup:
        return (step + 1) / warmup
    p = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, p)))


class Trainer:
    """Trains a :class:`RegistrationModel` on cached drives, with checkpoints in ``out_dir``.

    Args:
        cfg: the training config.
        train: cached training drives.
        val: cached validation drives (may be empty).
        out_dir: checkpoints, the log (``train_log.jsonl``), the best-validation weights (``best_model.pt``),
            the last weights (``last_model.pt``) and the model it selects (``model.pt``, :attr:`ValConfig.select`).
        progress: progress bar.
    """

    def __init__(
        self,
        cfg: TrainConfig,
        train: list[CachedDrive],
        val: list[CachedDrive],
        out_dir: str | Path,
        progress: bool = True,
    ):
        self.cfg = cfg
        self.out_dir = Path(out_dir)
        self.train_drives = train
        self.val_drives = val
        self.progress = progress
        self.distributed = dist.is_available() and dist.is_initialized()
        self.rank = dist.get_rank() if self.distributed else 0
        self.world = dist.get_world_size() if self.distributed else 1
        if cfg.threads > 0:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.device = _device(cfg.device)
        self.model = RegistrationModel(cfg.model)
        if cfg.init_from:
            self.model.load_state_dict(_init_weights(cfg.init_from, cfg.model))
        self.model.to(self.device)
        self.pretrained = bool(cfg.model.backbone == "convnext_t" and cfg.model.backbone_weights)
        groups = param_groups(self.model, cfg.optim, self.pretrained)
        self.optimizer = torch.optim.RAdam(
            groups, lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay, decoupled_weight_decay=True
        )
        self.ema = copy.deepcopy(self.model).eval()
        for p in self.ema.parameters():
            p.requires_grad_(False)
        if self.distributed:  # gloo on CPU, nccl on CUDA (chosen where the process group is made)
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.ddp = torch.nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        else:
            self.ddp = self.model
        self.rotations_deg = cfg.model.rotations_deg()
        self.samples = SampleMaker(cfg.model, cfg.augment, self.rotations_deg)
        self.cells = cell_sampler(train, cfg.cell_m)
        if not self.cells:
            raise ValueError("no training frames")
        self.step = 0
        self.best: dict | None = None  # {"step", "score", "val"} of best_model.pt

    # ------------------------------------------------------------ checkpoints

    @property
    def checkpoint_path(self) -> Path:
        return self.out_dir / "checkpoint.pt"

    def save_checkpoint(self) -> None:
        if self.rank != 0:
            return
        state = {
            "step": self.step,
            "model": self.model.state_dict(),
            "ema": self.ema.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "config": asdict(self.cfg),
            "best": self.best,
        }
        with atomic_path(self.checkpoint_path) as tmp:
            torch.save(state, tmp)

    def load_checkpoint(self) -> bool:
        """Resumes from ``checkpoint.pt`` when there is one; True when it did."""
        if not self.checkpoint_path.is_file():
            return False
        state = torch.load(self.checkpoint_path, map_location=self.device, weights_only=True)
        if state["config"]["model"] != asdict(self.cfg.model):
            raise ValueError(f"{self.checkpoint_path}: made with another model config; choose another --out")
        self.model.load_state_dict(state["model"])
        self.ema.load_state_dict(state["ema"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.step = int(state["step"])
        self.best = state.get("best")
        return True

    @property
    def best_model_path(self) -> Path:
        return self.out_dir / "best_model.pt"

    def _info(self, **extra) -> dict:
        cfg = self.cfg
        return {
            "steps": self.step,
            "seed": cfg.seed,
            "world_size": self.world,
            "train_towns": [asdict(t) for t in cfg.data.train],
            "val_towns": [asdict(t) for t in cfg.data.val],
            "weights": "ema",
            **extra,
        }

    def keep_if_best(self, val: dict) -> bool:
        """Writes the EMA weights to ``best_model.pt`` when ``val`` is the best validation so far (rank 0)."""
        select = self.cfg.val.select
        if self.rank != 0 or not select or not val:
            return False
        missing = [k for k in select if k not in val]
        if missing:
            raise ValueError(f"val.select: {missing} are not validation figures (have {sorted(val)})")
        score = float(sum(val[k] for k in select))
        if self.best is not None and score < self.best["score"]:
            return False
        self.best = {"step": self.step, "score": score, "val": val}
        save_model(self.best_model_path, self.ema, self._info(val=val))
        return True

    # ------------------------------------------------------------ steps

    def _subset(self, step: int) -> np.ndarray:
        """The rotation hypotheses of a step (shared by the global batch)."""
        rng = np.random.default_rng([self.cfg.seed, step, 1 << 30])
        return self.samples.rotation_subset(self.cfg.train_rotations, rng)

    def _draw(self, step: int, index: int, subset: np.ndarray):
        rng = np.random.default_rng([self.cfg.seed, step, index])
        d, frames = self.cells[int(rng.integers(len(self.cells)))]
        i = int(frames[int(rng.integers(len(frames)))])
        return self.samples.make(self.train_drives[d], i, rng, subset)

    def train_step(self) -> dict:
        """One optimiser step on this process's share of the global batch; returns its log entry."""
        cfg = self.cfg
        t0 = time.perf_counter()
        b = cfg.batch_size
        subset = self._subset(self.step)
        batch = [self._draw(self.step, self.rank * b + j, subset) for j in range(b)]
        t_data = time.perf_counter() - t0
        factor = _lr_factor(self.step, cfg.steps, cfg.optim.warmup_steps)
        for g in self.optimizer.param_groups:
            g["lr"] = cfg.optim.lr * factor * g.get("lr_scale", 1.0)
        self.model.train()
        dev = self.device
        vol = self.ddp(
            torch.stack([s.aerial for s in batch]).to(dev),
            torch.stack([s.aerial_valid for s in batch]).to(dev),
            [batch_to(s.ground, dev) for s in batch],
            self.rotations_deg[subset],
            self.samples.search_px,
            cfg.alpha,
        )
        positive = torch.tensor([s.positive for s in batch], device=dev)
        loss = soft_triplet_loss(vol.scores, vol.valid, positive, cfg.optim.margin, cfg.optim.delta)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.optim.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.optim.grad_clip)
        self.optimizer.step()
        with torch.no_grad():
            decay = min(cfg.optim.ema_decay, (1 + self.step) / (10 + self.step))
            for pe, pm in zip(self.ema.parameters(), self.model.parameters(), strict=True):
                pe.lerp_(pm.detach(), 1.0 - decay)
            for be, bm in zip(self.ema.buffers(), self.model.buffers(), strict=True):
                be.copy_(bm)
        flat = vol.scores.detach().reshape(len(batch), -1).masked_fill(~vol.valid.reshape(len(batch), -1), -2)
        top1 = float((flat.argmax(dim=1) == positive).float().mean())
        self.step += 1
        return {
            "step": self.step,
            "loss": float(loss.detach()),
            "top1": top1,
            "lr": cfg.optim.lr * factor,
            "data_s": t_data,
            "step_s": time.perf_counter() - t0,
        }

    def validate(self) -> dict:
        """Registration recall of the EMA model on validation frames, at perturbed priors."""
        from geoloc.train.evaluate import evaluate_cached

        if not self.val_drives:
            return {}
        res = evaluate_cached(
            self.ema,
            self.cfg.model,
            self.val_drives,
            n_frames=self.cfg.val.frames,
            prior_offset_m=self.cfg.val.prior_offset_m,
            prior_offset_deg=self.cfg.val.prior_offset_deg,
            seed=self.cfg.seed,
        )
        return {k: v for k, v in res.summary().items() if isinstance(v, (int, float))}

    def fit(self) -> Path:
        """Trains to ``cfg.steps`` (resuming), validating and checkpointing; writes ``model.pt`` (the EMA weights)."""
        cfg = self.cfg
        self.out_dir.mkdir(parents=True, exist_ok=True)
        resumed = self.load_checkpoint()
        if resumed:
            log.info("resumed %s at step %d", self.checkpoint_path, self.step)
        log_path = self.out_dir / "train_log.jsonl"
        bar = progress_bar(
            total=cfg.steps, initial=self.step, desc="train", unit="step", enabled=self.progress and not self.rank
        )
        window: list[dict] = []
        while self.step < cfg.steps:
            entry = self.train_step()
            window.append(entry)
            bar.update(1)
            done = self.step == cfg.steps
            if self.step % cfg.checkpoint_every == 0 or done:
                if self.step % cfg.val.every_steps == 0 or done:
                    entry["val"] = self.validate() if self.rank == 0 else {}
                    entry["best"] = self.keep_if_best(entry["val"])
                entry["mean_loss"] = float(np.mean([w["loss"] for w in window]))
                entry["mean_top1"] = float(np.mean([w["top1"] for w in window]))
                entry["mean_step_s"] = float(np.mean([w["step_s"] for w in window]))
                window = []
                self.save_checkpoint()
                if self.rank == 0:
                    with open(log_path, "a") as fh:
                        fh.write(to_json(entry, indent=None) + "\n")
                    bar.set_postfix(loss=f"{entry['mean_loss']:.3f}", top1=f"{entry['mean_top1']:.2f}")
                    log.info("step %d %s", self.step, json.dumps(entry))
        bar.close()
        model_path = self.out_dir / "model.pt"
        if self.rank == 0:
            save_model(self.out_dir / "last_model.pt", self.ema, self._info())
            if self.best is not None and self.best_model_path.is_file():
                best, info = load_model(self.best_model_path)
                save_model(
                    model_path, best, {**info, "selected": f"best {' + '.join(cfg.val.select)} of {self.step} steps"}
                )
            else:
                save_model(model_path, self.ema, self._info())
            write_json_atomic(self.out_dir / "train_config.json", asdict(cfg))
        return model_path


def _device(name: str) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    return torch.device(name)


def setup_distributed() -> bool:
    """Joins the process group when started by torchrun (RANK / WORLD_SIZE set); gloo on CPU, nccl on CUDA."""
    if "RANK" not in os.environ or "WORLD_SIZE" not in os.environ or dist.is_initialized():
        return dist.is_available() and dist.is_initialized()
    backend = "nccl" if torch.cuda.is_available() else "gloo"
    dist.init_process_group(backend)
    return True

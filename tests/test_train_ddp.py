"""DDP training on CPU (gloo): two processes of batch 1 train the same weights as one process of batch 2, because
sample j of the global batch at step s is drawn from (seed, s, j) wherever it is computed and DDP averages the
gradients (geoloc.train.trainer's docstring)."""

from __future__ import annotations

import datetime
import os
import socket
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from train_fixtures import make_fixture

from geoloc.model.config import ModelConfig
from geoloc.train.cache import load_cached_drive
from geoloc.train.samples import AugmentConfig
from geoloc.train.trainer import OptimConfig, TrainConfig, Trainer, ValConfig

pytestmark = pytest.mark.skipif(
    not (dist.is_available() and dist.is_gloo_available()), reason="torch.distributed with gloo is not available"
)

WORLD = 2
STEPS = 2
ATOL = 1e-6
# the checks assume CPU arithmetic and gloo, also where a GPU is present (TrainConfig.device, when it exists)
CPU = {"device": "cpu"} if "device" in TrainConfig.__dataclass_fields__ else {}


def ddp_config(model: ModelConfig, batch_size: int) -> TrainConfig:
    """A large learning rate without warm-up, so that two steps move the weights far beyond the tolerance."""
    return TrainConfig(
        model=model,
        augment=AugmentConfig(shift_frac=0.3),
        optim=OptimConfig(lr=1e-2, warmup_steps=1),
        val=ValConfig(every_steps=10**6),
        steps=STEPS,
        batch_size=batch_size,
        checkpoint_every=10**6,
        threads=1,
        seed=0,
        train_rotations=3,
        **CPU,
    )


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _worker(rank: int, world: int, port: int, model: ModelConfig, drive_dirs: list[str], out_dir: str) -> None:
    """One DDP process: joins the group, trains STEPS steps of batch 1, saves its weights."""
    os.environ["MASTER_ADDR"] = "127.0.0.1"
    os.environ["MASTER_PORT"] = str(port)
    dist.init_process_group("gloo", rank=rank, world_size=world, timeout=datetime.timedelta(seconds=120))
    try:
        drives = [load_cached_drive(d) for d in drive_dirs]
        tr = Trainer(ddp_config(model, batch_size=1), drives, [], Path(out_dir) / f"rank{rank}", progress=False)
        assert tr.distributed and tr.rank == rank and tr.world == world
        assert isinstance(tr.ddp, torch.nn.parallel.DistributedDataParallel)
        for _ in range(STEPS):
            tr.train_step()
        torch.save({"model": tr.model.state_dict(), "ema": tr.ema.state_dict()}, Path(out_dir) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


def _update_gap(a: dict, b: dict, init: dict) -> tuple[float, dict[str, float]]:
    """How far the updates ``a - init`` are from ``b - init``: relative over all weights, and per tensor."""
    per, num, den = {}, 0.0, 0.0
    for k in b:
        da, db = a[k].double() - init[k].double(), b[k].double() - init[k].double()
        gap, size = float((da - db).norm()), float(db.norm())
        per[k] = gap / max(size, 1e-30)
        num, den = num + gap**2, den + size**2
    return (num / den) ** 0.5, per


@pytest.mark.slow
def test_ddp_two_processes_equal_one_of_double_batch(tmp_path):
    """Two gloo processes of batch 1 hold bit-identical weights (model and EMA) after 2 steps, and these equal the
    weights of one process of batch 2 with the same seed: same global batch, same draws, DDP's averaged gradient.

    "Equal" is up to float round-off, and round-off is not always tiny here: the convolutions of a batch of 2 round
    differently from two batches of 1 (about 1e-7 relative), and a ReLU pre-activation within that distance of 0
    takes the other side of the kink. With this fixture one unit of the ground net's deepest level (1 x 128 px of
    the 1 px high oracle image) sits at -5.6e-7 in the batch of 2 and +4.6e-8 alone, which changes that level's
    gradient by about 1 % (the same gap appears in one process, batch 2 against the mean of the two batch-1
    gradients: not DDP's doing). So instead of atol 1e-6 / rtol 1e-5 on the weights (which holds, at about 1e-8,
    for fixture seeds without such a unit) the updates are compared: within 1 % over all weights (measured 0.14 %;
    6e-6 without a flipped unit) and 3 % per tensor (measured 0.65 %). A single process of batch 1, which differs
    from batch 2 by leaving out rank 1's sample, is 78-100 % away: the check proves that sample entered."""
    model, drives = make_fixture(tmp_path / "fixture", n_frames=6, seed=0)
    out = tmp_path / "out"
    out.mkdir()
    mp.spawn(
        _worker,
        args=(WORLD, _free_port(), model, [str(d.folder) for d in drives], str(out)),
        nprocs=WORLD,
        join=True,
    )
    ranks = [torch.load(out / f"rank{r}.pt", weights_only=True) for r in range(WORLD)]
    for part in ("model", "ema"):
        for k in ranks[0][part]:
            assert torch.equal(ranks[0][part][k], ranks[1][part][k]), f"ranks differ in {part}.{k}"

    single = Trainer(ddp_config(model, batch_size=2), drives, [], tmp_path / "single", progress=False)
    init_state = {k: v.clone() for k, v in single.model.state_dict().items()}
    for _ in range(STEPS):
        single.train_step()
    for part, ref in (("model", single.model.state_dict()), ("ema", single.ema.state_dict())):
        total, per = _update_gap(ranks[0][part], ref, init_state)
        worst = max(per, key=per.get)
        assert total < 0.01, f"DDP vs batch 2, {part}: updates {total:.2%} apart"
        assert per[worst] < 0.03, f"DDP vs batch 2, {part}.{worst}: update {per[worst]:.2%} off"

    moved = max(float((v - init_state[k]).abs().max()) for k, v in single.model.state_dict().items())
    assert moved > 100 * ATOL, f"two steps moved the weights by only {moved:g}"
    half = Trainer(ddp_config(model, batch_size=1), drives, [], tmp_path / "half", progress=False)
    for _ in range(STEPS):
        half.train_step()
    total, _ = _update_gap(half.model.state_dict(), single.model.state_dict(), init_state)
    assert total > 0.3, f"batch 1 must train other weights than batch 2 (updates only {total:.2%} apart)"

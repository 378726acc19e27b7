"""Training data: the simulated towns a model is trained and validated on, generated with ``geoloc simulate``.

Towns are split by seed: the training and validation towns of :class:`TrainDataConfig` never overlap, and the
evaluation towns of ``benchmarks/bench_registration.py`` use seeds outside both. Each town is one drive written by
:func:`geoloc.sim.drive.simulate_drive` (KITTI-360 layout + aerial tiles), so the same code path opens simulated
and real drives; generation resumes where it stopped (the simulator's own resume).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

from geoloc.config import to_yaml
from geoloc.sim.drive import load_simulation_config, simulate_drive

__all__ = ["TownSpec", "TrainDataConfig", "town_dir", "generate_towns"]


@dataclass
class TownSpec:
    """One simulated town and its drive."""

    seed: int
    style: str


_DEFAULT_TRAIN = [(101, "urban"), (102, "suburban"), (103, "rural"), (104, "urban"), (105, "suburban"), (106, "rural"),
                  (107, "urban"), (108, "suburban"), (109, "rural"), (110, "urban"), (111, "rural"), (112, "suburban"),
                  (113, "rural"), (114, "urban"), (115, "rural"), (116, "suburban")]  # fmt: skip
# one rendered frame a second, cameras at the model's input resolution, aerial tiles 60 m around the route
_DEFAULT_SIM_OVERRIDES = ("render_every=10", "rig.perspective_width_px=352", "rig.perspective_height_px=94",
                          "rig.fisheye_size_px=176", "aerial.margin_m=60.0", "preview=false")  # fmt: skip


@dataclass
class TrainDataConfig:
    """Which towns to simulate and how.

    Attributes:
        train: training towns.
        val: validation towns (disjoint seeds).
        duration_s: drive length per town.
        sim_overrides: ``key=value`` overrides of ``configs/sim/default.yaml`` for every town (e.g. the rendered
            frame spacing and camera resolution).
        train_drives: more training drives, any folder :func:`geoloc.io.drive.open_drive` reads (KITTI-360,
            KITTI raw, simulated) with ground truth and an ``aerial/`` tile folder inside.
        val_drives: more validation drives, the same.
    """

    RANGES: ClassVar[dict[str, str]] = {
        "duration_s": ">0",
    }

    # the shipped model's recipe (configs/train/default.yaml; tested equal)
    train: list[TownSpec] = field(default_factory=lambda: [TownSpec(s, st) for s, st in _DEFAULT_TRAIN])
    val: list[TownSpec] = field(default_factory=lambda: [TownSpec(201, "urban"), TownSpec(202, "suburban"),
                                                          TownSpec(203, "rural")])  # fmt: skip
    duration_s: float = 120.0
    sim_overrides: list[str] = field(default_factory=lambda: list(_DEFAULT_SIM_OVERRIDES))
    train_drives: list[str] = field(default_factory=list)
    val_drives: list[str] = field(default_factory=list)

    def __post_init__(self):
        shared = set(self.train_drives) & set(self.val_drives)
        if shared:
            raise ValueError(f"drives in both train_drives and val_drives: {sorted(shared)}")
        seeds_train = {t.seed for t in self.train}
        seeds_val = {t.seed for t in self.val}
        if seeds_train & seeds_val:
            raise ValueError(f"train and val towns share seeds {sorted(seeds_train & seeds_val)}")


def town_dir(root: str | Path, town: TownSpec) -> Path:
    """The drive folder of a town under ``root``: ``<style>_<seed>``."""
    return Path(root) / f"{town.style}_{town.seed}"


def generate_towns(
    root: str | Path, cfg: TrainDataConfig, split: str = "all", progress: bool = True
) -> dict[str, list[Path]]:
    """Simulates (or resumes, or finds complete) every town of the config under ``root``.

    Returns:
        split name (``train``, ``val``) -> drive folders (the simulated towns, then ``train_drives`` /
        ``val_drives``).
    """
    out: dict[str, list[Path]] = {}
    for name, towns in (("train", cfg.train), ("val", cfg.val)):
        if split not in ("all", name):
            continue
        out[name] = []
        for town in towns:
            overrides = [f"seed={town.seed}", f"style={town.style}", f"duration_s={cfg.duration_s}"]
            sim_cfg = load_simulation_config("sim/default.yaml", overrides + list(cfg.sim_overrides))
            d = town_dir(root, town)
            done = d / "town.json"  # written last, after every frame and tile
            if done.is_file() and (d / "simulation.yaml").read_text() == to_yaml(sim_cfg):
                out[name].append(d)
                continue
            simulate_drive(d, sim_cfg, progress=progress)  # new, or resumed (refuses a folder of another config)
            out[name].append(d)
        out[name] += [Path(p) for p in (cfg.train_drives if name == "train" else cfg.val_drives)]
    return out

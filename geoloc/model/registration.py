"""The registration model and single-frame registration: (ground input, aerial crop at a prior) -> score volume
-> best pose with a covariance.

``RegistrationModel`` holds N_A and N_G and computes the score volume of a batch (differentiable, for training);
``Registrator`` registers one frame at a time for users (inference mode, sub-pixel peak, world-frame pose).
The ``ncc`` method runs the same search with normalised cross-correlation of the lidar-lifted image intensity
against the aerial image's (:mod:`geoloc.model.ncc`), the non-learned low-level baseline of the related work.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from geoloc.aerial.crop import AerialCrop
from geoloc.geometry import rot_z
from geoloc.model.config import ModelConfig
from geoloc.model.grid import splat_rotations
from geoloc.model.lifting import GroundInput, lift_features
from geoloc.model.matching import ScoreVolume, correlate, crop_to_world, grid_resolution_var, hypothesis_poses
from geoloc.model.networks import build_feature_net

__all__ = [
    "PointSet",
    "frames_of",
    "RegistrationModel",
    "RegistrationResult",
    "Registrator",
    "ground_batch",
    "batch_to",
    "aerial_batch",
    "save_model",
    "load_model",
    "default_model_path",
    "MODEL_FORMAT",
]

MODEL_FORMAT = "geoloc-registration-model"


def _image_tensor(img: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.array(img, np.float32)).permute(2, 0, 1).div_(255.0)


def ground_batch(ground: GroundInput, xy_grid_m: np.ndarray | None = None, past: list[dict] | None = None) -> dict:
    """One sample's ground tensors: ``images`` (list of (3, h, w) float in [0, 1]), ``grid_uv`` (n_cam, N, 2),
    ``seen`` (n_cam, N), ``xy`` (N, 2) the points in the grid frame (default: the body frame), ``intensity`` (N,);
    ``past``: earlier frames accumulated into the same grid (ground dicts whose ``xy`` are in this frame's grid
    frame), when given."""
    xy = ground.xy_body_m if xy_grid_m is None else xy_grid_m
    out = {
        "images": [_image_tensor(im) for im in ground.images],
        "grid_uv": torch.from_numpy(np.ascontiguousarray(ground.grid_uv, np.float32)),
        "seen": torch.from_numpy(np.ascontiguousarray(ground.seen)),
        "xy": torch.from_numpy(np.ascontiguousarray(xy, np.float32)),
        "intensity": torch.from_numpy(np.ascontiguousarray(ground.intensity, np.float32)),
    }
    if past:
        out["past"] = list(past)
    return out


def frames_of(ground: dict) -> list[dict]:
    """The frames of one sample's ground dict: itself, then the past frames accumulated with it."""
    return [ground, *ground.get("past", ())]


def batch_to(ground: dict, device: torch.device | str) -> dict:
    """A :func:`ground_batch` dict on ``device``."""
    out = {}
    for k, v in ground.items():
        if k == "past":
            out[k] = [batch_to(f, device) for f in v]
        else:
            out[k] = [t.to(device) for t in v] if isinstance(v, list) else v.to(device)
    return out


@dataclass(frozen=True, eq=False)
class PointSet:
    """Lifted ground points of one frame, ready for the grid.

    Attributes:
        xy_m: shape (N, 2) float64, the points' x (forward) and y (left) in the frame they were lifted in (the
            frame's body frame) or moved into (:meth:`moved`).
        values: shape (N, c) float32 tensor, their features (or grey values for NCC).
    """

    xy_m: np.ndarray
    values: torch.Tensor

    def moved(self, T_to_from_xy_yaw: np.ndarray) -> PointSet:
        """The points in another planar frame: ``T_to_from_xy_yaw`` = (x_m, y_m, yaw_rad) of this set's frame in
        the other one."""
        x, y, yaw = (float(v) for v in T_to_from_xy_yaw)
        c, s = math.cos(yaw), math.sin(yaw)
        p = self.xy_m
        return PointSet(np.stack([c * p[:, 0] - s * p[:, 1] + x, s * p[:, 0] + c * p[:, 1] + y], axis=1), self.values)

    @staticmethod
    def concat(sets: list[PointSet]) -> PointSet:
        if len(sets) == 1:
            return sets[0]
        return PointSet(np.concatenate([p.xy_m for p in sets]), torch.cat([p.values for p in sets]))


def aerial_batch(crops: list[AerialCrop]) -> tuple[torch.Tensor, torch.Tensor]:
    """Aerial crops as (B, 3, A, A) float in [0, 1] and validity (B, A, A) bool."""
    img = torch.stack([_image_tensor(c.image) for c in crops])
    valid = torch.stack([torch.from_numpy(np.array(c.valid, bool)) for c in crops])
    return img, valid


class RegistrationModel(nn.Module):
    """N_A and N_G, and the score volume of a batch.

    Args:
        cfg: the model config.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        weights = cfg.backbone_weights or None
        self.aerial_net = build_feature_net(cfg.backbone, cfg.feature_dim, weights, tuple(cfg.widths))
        self.ground_net = build_feature_net(cfg.backbone, cfg.feature_dim, weights, tuple(cfg.widths))

    def ground_feature_maps(self, images: list[torch.Tensor]) -> list[torch.Tensor]:
        """N_G on every image, images of one size batched together: list of (c, h_i, w_i)."""
        out: list[torch.Tensor | None] = [None] * len(images)
        by_size: dict[tuple[int, int], list[int]] = {}
        for i, im in enumerate(images):
            by_size.setdefault(tuple(im.shape[-2:]), []).append(i)
        for idx in by_size.values():
            feats = self.ground_net(torch.stack([images[i] for i in idx]))
            for k, i in enumerate(idx):
                out[i] = feats[k]
        return out  # type: ignore[return-value]

    @torch.no_grad()
    def feature_views(self, aerial: torch.Tensor, ground: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """What one frame's matching sees, for pictures: the aerial features (c, A, A), the lifted ground grid at
        the prior's heading (c, G, G) and its validity (G, G), for a single aerial crop (3, A, A) and ground dict."""
        cfg = self.cfg
        fa = F.normalize(self.aerial_net(aerial[None]), dim=1, eps=1e-6)[0]
        maps = self.ground_feature_maps(ground["images"])
        point_feats = lift_features(maps, ground["grid_uv"], ground["seen"])
        grid, valid = splat_rotations(ground["xy"], point_feats, np.zeros(1), cfg.grid_size_px, cfg.mpp)
        return fa, grid[0], valid[0]

    def forward(
        self,
        aerial: torch.Tensor,
        aerial_valid: torch.Tensor,
        ground: list[dict],
        rotations_deg: np.ndarray,
        search_px: int,
        alpha: float,
    ) -> ScoreVolume:
        """Scores of all hypotheses for a batch.

        Args:
            aerial: shape (B, 3, A, A), RGB in [0, 1].
            aerial_valid: shape (B, A, A) bool.
            ground: B dicts of :func:`ground_batch`.
            rotations_deg: shape (R,).
            search_px: D.
            alpha: minimum overlap share.

        Returns:
            The score volume, (B, R, 2D+1, 2D+1).
        """
        cfg = self.cfg
        fa = F.normalize(self.aerial_net(aerial), dim=1, eps=1e-6)  # (B, c, A, A)
        frames = [frames_of(g) for g in ground]
        maps = self.ground_feature_maps([im for fs in frames for f in fs for im in f["images"]])
        grids, grid_valid = [], []
        k = 0
        for fs in frames:
            xy, feats = [], []
            for f in fs:  # each frame's features lifted with its own cameras, then one grid of all
                n = len(f["images"])
                feats.append(lift_features(maps[k : k + n], f["grid_uv"], f["seen"]))  # (N_f, c)
                xy.append(f["xy"])
                k += n
            xy_all, feats_all = (xy[0], feats[0]) if len(fs) == 1 else (torch.cat(xy), torch.cat(feats))
            grid, valid = splat_rotations(xy_all, feats_all, rotations_deg, cfg.grid_size_px, cfg.mpp)
            grids.append(grid)
            grid_valid.append(valid)
        return correlate(
            fa, aerial_valid, torch.stack(grids), torch.stack(grid_valid), rotations_deg, cfg.mpp, search_px, alpha
        )


@dataclass(frozen=True, eq=False)
class RegistrationResult:
    """One frame's registration.

    Attributes:
        t_s: the frame's time.
        prior_xy_yaw: the pose the search was centred on, (x_m, y_m, yaw_rad) in the world frame.
        xy_yaw: the best hypothesis after sub-pixel refinement, world frame, shape (3,).
        score: S of the best hypothesis.
        cov: shape (3, 3), covariance of (x_m, y_m, yaw_rad) from the score volume (a softmax of temperature
            ``cov_temperature``; uncalibrated).
        n_points: lidar points used.
        n_valid: hypotheses with enough overlap.
        elapsed_s: wall time of the registration (networks, lifting, grid, matching, peak).
        volume: the score volume (kept when asked for).
    """

    t_s: float
    prior_xy_yaw: np.ndarray
    xy_yaw: np.ndarray
    score: float
    cov: np.ndarray
    n_points: int
    n_valid: int
    elapsed_s: float
    volume: ScoreVolume | None = None


def _parabola_vertex(x: np.ndarray, y: np.ndarray) -> float:
    """Abscissa of the vertex of the parabola through three points (x may be unevenly spaced); the middle x when
    the points are not concave."""
    (x0, x1, x2), (y0, y1, y2) = x, y
    d = (x0 - x1) * (x0 - x2) * (x1 - x2)
    a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / d
    b = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / d
    if not a < 0:
        return float(x1)
    return float(np.clip(-b / (2 * a), x0, x2))


def peak_pose_crop(scores: np.ndarray, valid: np.ndarray, rotations_deg: np.ndarray, mpp: float) -> tuple:
    """The best hypothesis of one score volume, refined below the hypothesis spacing.

    Translation: a parabola through the peak and its two neighbours along each axis (at the best rotation);
    rotation: a parabola through the best translation score of the best rotation and of its two neighbours.

    Args:
        scores: shape (R, 2D+1, 2D+1); valid: same shape, bool.

    Returns:
        (pose in the crop frame (forward_m, left_m, yaw_rad), best score, flat index of the best hypothesis).
    """
    s = np.where(valid, scores, -np.inf)
    flat = int(np.argmax(s))
    r, i, j = np.unravel_index(flat, s.shape)
    D = (s.shape[1] - 1) // 2

    def refine(line: np.ndarray, k: int) -> float:
        if 0 < k < len(line) - 1 and np.all(np.isfinite(line[k - 1 : k + 2])):
            return _parabola_vertex(np.array([-1.0, 0.0, 1.0]), line[k - 1 : k + 2]) + k
        return float(k)

    dv = refine(s[r, :, j], i) - D
    du = refine(s[r, i, :], j) - D
    rot = np.asarray(rotations_deg, np.float64)
    yaw_deg = rot[r]
    if 0 < r < len(rot) - 1:
        best_per_rot = s.reshape(len(rot), -1).max(axis=1)
        if np.all(np.isfinite(best_per_rot[r - 1 : r + 2])):
            yaw_deg = _parabola_vertex(rot[r - 1 : r + 2], best_per_rot[r - 1 : r + 2])
    pose = np.array([-dv * mpp, -du * mpp, math.radians(yaw_deg)])
    return pose, float(scores[r, i, j]), flat


def volume_cov_crop(
    scores: np.ndarray, valid: np.ndarray, rotations_deg: np.ndarray, mpp: float, best: np.ndarray, temperature: float
) -> np.ndarray:
    """Covariance of (forward_m, left_m, yaw_rad) about ``best`` under p(h) ~ exp(S_h / temperature), plus the
    hypothesis grid's own resolution (uniform within a cell: spacing^2 / 12). Shape (3, 3)."""
    D = (scores.shape[1] - 1) // 2
    s = np.where(valid, scores, -np.inf)
    near = s >= s.max() - 30.0 * temperature  # the others weigh less than exp(-30)
    poses = hypothesis_poses(rotations_deg, D, mpp)[near]  # (K, 3)
    w = np.exp((s[near] - s.max()) / temperature)
    w /= w.sum()
    d = poses - best
    cov = np.einsum("ki,kj->ij", d * w[:, None], d)  # no BLAS call: its idle threads would spin (lifting)
    cov += np.diag(grid_resolution_var(rotations_deg, mpp))
    return 0.5 * (cov + cov.T)


def crop_cov_to_world(cov_crop: np.ndarray, prior_yaw_rad: float) -> np.ndarray:
    """A (forward, left, yaw) covariance of a crop taken at yaw ``prior_yaw_rad`` in world (x, y, yaw)."""
    J = rot_z(prior_yaw_rad)  # (forward, left, yaw) -> (x, y, yaw): a rotation about z
    return J @ cov_crop @ J.T


class Registrator:
    """Registers single frames against aerial crops taken at a prior pose.

    Args:
        model: a trained (or untrained) :class:`RegistrationModel`; None for ``method='ncc'``.
        cfg: the model config (sizes, rotations, search, alpha).
        method: ``learned`` or ``ncc``.
        keep_volume: keep each result's score volume.
        device: where the networks and the matching run (``cpu``, ``cuda``).
    """

    def __init__(
        self,
        model: RegistrationModel | None,
        cfg: ModelConfig,
        method: str = "learned",
        keep_volume: bool = False,
        device: str = "cpu",
    ):
        if method not in ("learned", "ncc"):
            raise ValueError(f"method {method!r}: expected 'learned' or 'ncc'")
        if method == "learned" and model is None:
            raise ValueError("method 'learned' needs a model")
        self.device = torch.device(device)
        self.model = model.eval().to(self.device) if model is not None else None
        self.cfg = cfg
        self.method = method
        self.keep_volume = keep_volume
        self.rotations_deg = cfg.rotations_deg()

    def lift(self, ground: GroundInput) -> PointSet:
        """A frame's lidar points (body frame) with their lifted features (grey values for ``ncc``): what a frame
        adds to a grid, computed once and reusable when later frames accumulate it."""
        g = batch_to(ground_batch(ground), self.device)
        with torch.inference_mode():
            if self.method == "ncc":
                from geoloc.model.ncc import grey

                vals = lift_features([grey(im) for im in g["images"]], g["grid_uv"], g["seen"])
            else:
                vals = lift_features(self.model.ground_feature_maps(g["images"]), g["grid_uv"], g["seen"])
        return PointSet(np.asarray(ground.xy_body_m, np.float64), vals)

    def volume_of_points(self, points: PointSet, crop: AerialCrop) -> ScoreVolume:
        """The score volume of lifted points (one frame's or several frames' moved into one frame) against a crop,
        (1, R, 2D+1, 2D+1)."""
        cfg = self.cfg
        if crop.height_px != cfg.aerial_size_px or crop.width_px != cfg.aerial_size_px:
            raise ValueError(f"aerial crop is {crop.width_px}x{crop.height_px}, the model takes {cfg.aerial_size_px}")
        if abs(crop.mpp - cfg.mpp) > 1e-9:
            raise ValueError(f"aerial crop has {crop.mpp} m/px, the model takes {cfg.mpp}")
        aerial, aerial_valid = (t.to(self.device) for t in aerial_batch([crop]))
        xy = torch.from_numpy(points.xy_m).to(self.device)
        with torch.inference_mode():
            if self.method == "ncc":
                from geoloc.model.ncc import ncc_scores

                return ncc_scores(aerial, aerial_valid, [(xy, points.values)], self.rotations_deg, cfg,
                                  cfg.search_px, cfg.alpha)  # fmt: skip
            fa = F.normalize(self.model.aerial_net(aerial), dim=1, eps=1e-6)
            grid, valid = splat_rotations(xy, points.values, self.rotations_deg, cfg.grid_size_px, cfg.mpp)
            return correlate(fa, aerial_valid, grid[None], valid[None], self.rotations_deg, cfg.mpp, cfg.search_px,
                             cfg.alpha)  # fmt: skip

    def volume(self, ground: GroundInput | PointSet, crop: AerialCrop, past: tuple[PointSet, ...] = ()) -> ScoreVolume:
        """The score volume of one frame (its ground input, or its points already lifted), (1, R, 2D+1, 2D+1), with
        the lifted points of earlier frames (already moved into this frame's body frame) accumulated into its grid
        when given."""
        points = ground if isinstance(ground, PointSet) else self.lift(ground)
        return self.volume_of_points(PointSet.concat([points, *past]), crop)

    def register(
        self,
        ground: GroundInput | PointSet,
        crop: AerialCrop,
        prior_xy_yaw: np.ndarray,
        t_s: float = float("nan"),
        past: tuple[PointSet, ...] = (),
    ) -> RegistrationResult:
        """Registers one frame.

        Args:
            ground: the frame's ground input (:func:`geoloc.model.lifting.prepare_ground`), or its points already
                lifted (:meth:`lift`).
            crop: the aerial crop centred on the prior with the prior heading up, of the model's size and mpp.
            prior_xy_yaw: (x_m, y_m, yaw_rad), the pose the crop was taken at (world frame).
            t_s: the frame's time, carried into the result.
            past: earlier frames' lifted points in this frame's body frame, accumulated into its grid.
        """
        t0 = time.perf_counter()
        vol = self.volume(ground, crop, past)
        scores = vol.scores[0].double().cpu().numpy()
        valid = vol.valid[0].cpu().numpy()
        prior = np.asarray(prior_xy_yaw, np.float64)
        if not valid.any():
            raise ValueError("no hypothesis has enough overlap (aerial imagery missing around the prior?)")
        pose_crop, score, _ = peak_pose_crop(scores, valid, vol.rotations_deg, vol.mpp)
        cov_crop = volume_cov_crop(scores, valid, vol.rotations_deg, vol.mpp, pose_crop, self.cfg.cov_temperature)
        xy_yaw = crop_to_world(prior, pose_crop)
        return RegistrationResult(
            t_s=float(t_s),
            prior_xy_yaw=prior,
            xy_yaw=xy_yaw,
            score=score,
            cov=crop_cov_to_world(cov_crop, float(prior[2])),
            n_points=len(ground.xy_m) if isinstance(ground, PointSet) else ground.n_points,
            n_valid=int(valid.sum()),
            elapsed_s=time.perf_counter() - t0,
            volume=vol if self.keep_volume else None,
        )


# ---------------------------------------------------------------- model files


def default_model_path() -> Path:
    """The model shipped inside the package."""
    return Path(__file__).resolve().parent / "default_model.pt"


def save_model(path: str | Path, model: RegistrationModel, info: dict | None = None) -> Path:
    """Writes a model file (config, weights, what made it) atomically."""
    from geoloc.io.atomic import atomic_path

    payload = {
        "format": MODEL_FORMAT,
        "version": 1,
        "config": asdict(model.cfg),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "info": info or {},
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return Path(path)


def load_model(path: str | Path | None = None, cfg: ModelConfig | None = None) -> tuple[RegistrationModel, dict]:
    """Loads a model file, or builds an untrained model.

    Args:
        path: a model file; None for the shipped default; ``untrained`` for freshly initialised networks (of
            ``cfg``, default: the shipped model's config when it exists, else :class:`ModelConfig`'s defaults).
        cfg: the config of an untrained model.

    Returns:
        (model in eval mode, info dict of the file: what trained it).

    Raises:
        FileNotFoundError, ValueError: a missing file, or one that is not a geoloc model (naming the file).
    """
    if path is not None and str(path) == "untrained":
        if cfg is None:
            default = default_model_path()
            cfg = ModelConfig(**torch.load(default, weights_only=True)["config"]) if default.exists() else ModelConfig()
        torch.manual_seed(0)
        return RegistrationModel(cfg).eval(), {"untrained": True}
    p = Path(path) if path is not None else default_model_path()
    if not p.is_file():
        raise FileNotFoundError(f"{p}: model file not found")
    try:
        payload = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # torch's text may advise weights_only=False, which would run code from the file: never
        kind = type(e).__name__
        raise ValueError(
            f"{p}: not a geoloc model file (torch cannot read it as a weights-only checkpoint: {kind}); a model "
            "file is written by `geoloc train` (model.pt)"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        raise ValueError(f"{p}: not a geoloc registration model (field 'format' is not {MODEL_FORMAT!r})")
    try:
        mcfg = ModelConfig(**payload["config"])
    except (TypeError, ValueError) as e:
        raise ValueError(f"{p}: field 'config': {e}") from e
    mcfg.backbone_weights = None  # the file's weights replace any initialisation
    model = RegistrationModel(mcfg)
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as e:
        raise ValueError(f"{p}: field 'state_dict' does not fit the config: {str(e).splitlines()[0]}") from e
    return model.eval(), dict(payload.get("info", {}))

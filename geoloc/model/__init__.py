"""The learned registration (paper III-B to III-D): feature networks, lidar lifting, top-down grids, FFT matching
over rotations, the soft triplet loss, and single-frame registration.

Typical use::

    from geoloc.model import load_model, Registrator, prepare_ground
    model, _ = load_model()                      # the shipped default model
    reg = Registrator(model, model.cfg)
    ground = prepare_ground(images, scan, rig, reach_m=model.cfg.reach_m, target_pixels=model.cfg.ground_pixels,
                            voxel_m=model.cfg.voxel_m, max_points=model.cfg.max_points)
    crop = tiles.crop_local(LocalFrame(anchor), *prior_xy_yaw, model.cfg.mpp, model.cfg.aerial_size_px)
    result = reg.register(ground, crop, prior_xy_yaw)   # result.xy_yaw, result.cov
"""

from geoloc.model.config import ModelConfig
from geoloc.model.lifting import GroundInput, lift_features, prepare_ground
from geoloc.model.matching import ScoreVolume, correlate, paper_rotations_deg
from geoloc.model.registration import (
    RegistrationModel,
    RegistrationResult,
    Registrator,
    default_model_path,
    load_model,
    save_model,
)

__all__ = [
    "ModelConfig",
    "GroundInput",
    "lift_features",
    "prepare_ground",
    "ScoreVolume",
    "correlate",
    "paper_rotations_deg",
    "RegistrationModel",
    "RegistrationResult",
    "Registrator",
    "default_model_path",
    "load_model",
    "save_model",
]

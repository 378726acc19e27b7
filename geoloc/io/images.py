"""Image reading with clear errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def read_image(path: Path) -> np.ndarray:
    """Reads an image file as RGB (H, W, 3), or (H, W) when the file is grey; an alpha channel is dropped.

    The dtype is the file's: uint8 for camera images, uint16 for 16-bit PNGs (e.g. depth maps in metres * 256).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file exists but cannot be decoded.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: image file not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: cannot decode image (corrupt or unsupported format)")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return img


def rgb8_and_valid(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An image as OpenCV decodes it (grey, BGR or BGRA; 8- or 16-bit) as imagery: (rgb (H, W, 3) uint8, valid (H, W)
    bool), valid where the alpha channel is at least half (everywhere without one); 16-bit scaled to 8.

    Raises:
        ValueError: another pixel type.
    """
    if img.dtype == np.uint16:
        img = (img // 257).astype(np.uint8)
    if img.dtype != np.uint8:
        raise ValueError(f"pixels are {img.dtype}; expected 8- or 16-bit")
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB), np.ones(img.shape, bool)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB), img[..., 3] >= 128
    return cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB), np.ones(img.shape[:2], bool)

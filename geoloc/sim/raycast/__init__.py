"""Numba kernels of the world's ray casting (used by :class:`geoloc.sim.world.World`; no public API here).

The scene is (a) a ground raster of surface classes (0.1 m cells) whose heights are 0 or the curb height, hit
analytically at its height planes and walked with a 2-D DDA only inside the thin height band, where curb faces
are, crossing blocks of 16 x 16 cells without a raised cell in one step; lane markings are exact segments in a
2 m grid, tested where a ray meets flat ground; (b) solid primitives (convex polytopes given by planes, vertical
cylinders, ellipsoids) listed in a uniform 2-D grid and traversed with a 2-D DDA (Amanatides-Woo), nearest hit
first, skipping blocks of 8 x 8 cells that the ray passes above; (c) a short list of dynamic polytopes (moving
vehicles at the query time), tested against every ray.

Conventions: distances along unit directions; inside the kernels a large finite number (``FAR``) stands for "no
hit" (fastmath is on without its no-NaN/no-Inf assumptions); a miss is written as ``inf``. Parallel over rays
with ``prange``; compiled once and cached on disk (``cache=True``).

Modules:

- :mod:`~geoloc.sim.raycast.constants`: ``FAR``, the fastmath flags, the primitive, face and shading codes, the
  block sizes;
- :mod:`~geoloc.sim.raycast.ground`: texture noise, the ground raster's ray walk, lane markings,
  :func:`ground_lookup` and :func:`raised_blocks`;
- :mod:`~geoloc.sim.raycast.objects`: hits of polytopes, cylinders and ellipsoids, and the object grid's walk;
- :mod:`~geoloc.sim.raycast.cast`: :func:`cast_rays`.

numba's disk cache (``cache=True``) checks only the file a kernel is defined in, so a cached kernel would not be
compiled again when a kernel or constant it uses changes in another module (``cast_rays`` uses ``ground``,
``objects`` and ``constants``; ``ground`` and ``objects`` use ``constants``). :func:`_drop_stale_kernel_cache`
runs before the kernels are imported: when any source file of this package changed since the cache was written,
it removes the package's cached kernels, so every kernel is compiled again from the sources as they are.
"""

import hashlib
import os
from pathlib import Path


def _drop_stale_kernel_cache(here: Path | None = None) -> None:
    """Removes the numba cache of the package in ``here`` (default: this one; ``__pycache__/*.nbi``, ``*.nbc``)
    when its sources changed since the cache was written (their SHA-256 is kept in ``__pycache__/kernels.sha256``).
    A cache elsewhere (``NUMBA_CACHE_DIR``) or a folder that cannot be written is left alone."""
    here = Path(__file__).resolve().parent if here is None else here
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sorted(here.glob("*.py")))).hexdigest()
    cache, stamp = here / "__pycache__", here / "__pycache__" / "kernels.sha256"
    try:
        if stamp.read_text(encoding="ascii") == digest:
            return
    except OSError:
        pass
    for f in [*cache.glob("*.nbi"), *cache.glob("*.nbc")]:
        try:
            f.unlink()
        except OSError:  # another process removed it first, or it cannot be written
            pass
    try:
        cache.mkdir(exist_ok=True)
        tmp = stamp.with_name(f"kernels.sha256.{os.getpid()}.tmp")
        tmp.write_text(digest, encoding="ascii")
        tmp.replace(stamp)
    except OSError:
        pass


_drop_stale_kernel_cache()

from geoloc.sim.raycast.cast import cast_rays  # noqa: E402
from geoloc.sim.raycast.constants import (  # noqa: E402
    BLOCK_GROUND,
    BLOCK_OBJ,
    FACE_BOTTOM,
    FACE_GLASS,
    FACE_SIDE,
    FACE_TOP,
    FAR,
    KIND_CYL,
    KIND_ELL,
    KIND_POLY,
    SHADE_BUILDING,
    SHADE_CANOPY,
    SHADE_PLAIN,
    SHADE_VEHICLE,
)
from geoloc.sim.raycast.ground import ground_lookup, ground_tone, marking_at, raised_blocks  # noqa: E402

__all__ = [
    "FAR",
    "KIND_POLY",
    "KIND_CYL",
    "KIND_ELL",
    "FACE_SIDE",
    "FACE_TOP",
    "FACE_BOTTOM",
    "FACE_GLASS",
    "BLOCK_OBJ",
    "BLOCK_GROUND",
    "SHADE_PLAIN",
    "SHADE_BUILDING",
    "SHADE_CANOPY",
    "SHADE_VEHICLE",
    "cast_rays",
    "ground_lookup",
    "raised_blocks",
    "ground_tone",
    "marking_at",
]

"""Conventions shared by the ray-casting kernels and the arrays the World builds for them: the "no hit" distance,
the fastmath flags, the codes of primitive kinds, faces and shading, and the coarse blocks' sizes."""

from __future__ import annotations

FAR = 1e30
_FM = {"nsz", "arcp", "contract", "afn", "reassoc"}  # fastmath without nnan/ninf

# primitive kinds
KIND_POLY, KIND_CYL, KIND_ELL = 0, 1, 2
# polytope plane kinds
FACE_SIDE, FACE_TOP, FACE_BOTTOM, FACE_GLASS = 0, 1, 2, 3
# coarse levels: object-grid cells per block side, ground-raster cells per block side
BLOCK_OBJ, BLOCK_GROUND = 8, 16
# per-primitive shading rules
SHADE_PLAIN, SHADE_BUILDING, SHADE_CANOPY, SHADE_VEHICLE = 0, 1, 2, 3

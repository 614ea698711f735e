"""Pockets by boolean (manifold3d): square pockets cut into a mesh.

Pocket boxes are built on an integer grid where their positions come from one and
scaled afterwards; boxes at float positions (c * 1.2) leave zero-volume slivers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from carve.mesh import from_manifold, to_manifold
from sim.errors import InputError

__all__ = ["Pocket", "pocketed_plate", "subtract_boxes"]


@dataclass(frozen=True)
class Pocket:
    """A rectangular pocket in the top face of a plate (mm).

    ``x, y`` is the pocket's lower-left corner, ``w, h`` its size, ``depth`` below the top.
    """

    x: float
    y: float
    w: float
    h: float
    depth: float


def subtract_boxes(mesh: trimesh.Trimesh, lows: np.ndarray, highs: np.ndarray) -> trimesh.Trimesh:
    """Subtract axis-aligned boxes ``[lows[i], highs[i]]`` (mm) from a closed mesh."""
    import manifold3d

    lows = np.asarray(lows, dtype=np.float64).reshape(-1, 3)
    highs = np.asarray(highs, dtype=np.float64).reshape(-1, 3)
    if lows.shape != highs.shape or np.any(highs <= lows):
        raise InputError("every box needs highs > lows on all three axes")
    body = to_manifold(mesh)
    if len(lows) == 0:
        return from_manifold(body)
    cutters = [
        manifold3d.Manifold.cube(tuple(hi - lo)).translate(tuple(lo)) for lo, hi in zip(lows, highs)
    ]
    tool = manifold3d.Manifold.batch_boolean(cutters, manifold3d.OpType.Add)
    return from_manifold(body - tool)


def pocketed_plate(
    width: float, height: float, thickness: float, pockets: list[Pocket] | tuple[Pocket, ...] = ()
) -> trimesh.Trimesh:
    """A plate ``[0, width] x [0, height] x [0, thickness]`` (mm) with pockets cut from its top.

    Returns a watertight mesh. A pocket must lie inside the plate and leave a floor.
    """
    for name, value in (("width", width), ("height", height), ("thickness", thickness)):
        if not value > 0:
            raise InputError(f"plate {name} must be > 0 mm, got {value!r}")
    plate = trimesh.creation.box(extents=(width, height, thickness))
    plate.apply_translation((width / 2, height / 2, thickness / 2))
    lows, highs = [], []
    for p in pockets:
        if p.w <= 0 or p.h <= 0 or p.depth <= 0:
            raise InputError(f"pocket {p} needs positive size and depth")
        if p.x < 0 or p.y < 0 or p.x + p.w > width or p.y + p.h > height:
            raise InputError(f"pocket {p} leaves the {width} x {height} mm plate")
        if p.depth >= thickness:
            raise InputError(f"pocket {p} is deeper than the {thickness} mm plate; leave a floor")
        lows.append((p.x, p.y, thickness - p.depth))
        # extend above the top so that the cut faces are not coplanar with the plate's
        highs.append((p.x + p.w, p.y + p.h, thickness + 1.0))
    return subtract_boxes(plate, np.array(lows), np.array(highs))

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

__all__ = ["Pocket", "pocketed_plate", "subtract_boxes", "module_pocket_plate"]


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


def module_pocket_plate(
    depths: np.ndarray,
    module_size: float,
    *,
    quiet_zone: int = 4,
    thickness: float | None = None,
) -> trimesh.Trimesh:
    """A flat plate carrying a module grid with one square pocket per carved module.

    The plate spans the grid plus ``quiet_zone`` modules on every side; its top face is at
    ``z = thickness`` and module ``(row, col)`` (row 0 at the top of the symbol, as in a
    QR matrix) occupies ``x in [(col + q) s, (col + q + 1) s]``,
    ``y in [(h - row - 1 + q) s, (h - row + q) s]`` with ``s = module_size``, ``q = quiet_zone``.
    Pockets are built on the integer module grid and scaled afterwards (boxes placed at
    float positions leave zero-volume slivers where neighbours meet).

    Parameters
    ----------
    depths : (h, w) float, mm
        Pocket depth per module; 0 leaves the module uncarved.
    module_size : float, mm
    quiet_zone : int, modules
    thickness : float, mm
        Plate thickness; default: the deepest pocket + 2 mm.

    Returns
    -------
    trimesh.Trimesh, watertight.
    """
    import manifold3d

    depths = np.asarray(depths, dtype=np.float64)
    if depths.ndim != 2 or depths.size == 0:
        raise InputError(f"depths must be a non-empty (h, w) array, got shape {depths.shape}")
    if not np.all(np.isfinite(depths)) or np.any(depths < 0):
        raise InputError("depths must be finite and >= 0 mm")
    if not module_size > 0:
        raise InputError(f"module_size must be > 0 mm, got {module_size!r}")
    if quiet_zone < 0:
        raise InputError(f"quiet_zone must be >= 0 modules, got {quiet_zone!r}")
    if thickness is None:
        thickness = float(depths.max()) + 2.0
    if not depths.max() < thickness:
        raise InputError(
            f"the deepest pocket ({depths.max():.3g} mm) must stay above the plate bottom "
            f"(thickness {thickness:.3g} mm); use a thicker plate"
        )
    h, w = depths.shape
    q = int(quiet_zone)
    # in grid units: x, y in modules, z in mm; scaled in x, y at the end
    body = manifold3d.Manifold.cube((w + 2 * q, h + 2 * q, thickness))
    rows, cols = np.nonzero(depths > 0)
    cutters = [
        manifold3d.Manifold.cube((1.0, 1.0, depths[r, c] + 1.0)).translate(
            (c + q, h - r - 1 + q, thickness - depths[r, c])
        )
        for r, c in zip(rows, cols)
    ]
    if cutters:
        body = body - manifold3d.Manifold.batch_boolean(cutters, manifold3d.OpType.Add)
    return from_manifold(body.scale((module_size, module_size, 1.0)))

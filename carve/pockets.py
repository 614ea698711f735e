"""Pockets by boolean (manifold3d): square pockets cut into a mesh.

Pocket boxes are built on an integer grid where their positions come from one and
scaled afterwards; boxes at float positions (c * 1.2) leave zero-volume slivers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from carve.mesh import from_manifold, manifold_or_none, to_manifold
from carve.placement import check_module_size
from carve.targets import FLOOR_SHAPES
from sim.errors import InputError, MeshError

__all__ = [
    "connector_volume",
    "Pocket",
    "pocketed_plate",
    "subtract_boxes",
    "module_pocket_plate",
    "TOOL_CLEARANCE_MM",
    "CONNECTOR_HALF_WIDTH_MODULES",
    "CONNECTOR_EXTRA_DEPTH_MM",
    "SIMPLIFY_TOLERANCE_MM",
    "CORNER_NUDGE_MODULES",
    "grid_corner_depths",
    "surface_pockets",
    "relief_corners",
    "FLOOR_SLOPE",
    "FLOOR_SUBDIVISIONS",
    "FLOOR_SHAPES",
    "SlopedFloors",
    "floors_for",
]

#: The top of the prism tools lies this far (mm, along -d) above the highest corner of the grid.
TOOL_CLEARANCE_MM = 1.0
#: Where two pockets meet only diagonally at a grid corner (a pinch: an edge of four faces
#: once a file merges vertices by position), a connector column this wide (modules, each
#: side of the corner) joins them ...
CONNECTOR_HALF_WIDTH_MODULES = 1e-3
#: ... reaching this far (mm) below the shallower of the two floors, so that no face of it
#: is coplanar with a floor.
CONNECTOR_EXTRA_DEPTH_MM = 0.01
#: Edges of the carved mesh shorter than this (mm) are collapsed (rounding leftovers).
SIMPLIFY_TOLERANCE_MM = 1e-6
#: A corner ray that slips between triangles is cast again this far (modules) inside each cell.
CORNER_NUDGE_MODULES = 1e-4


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
    float positions leave zero-volume slivers where neighbours meet). Where two pockets
    meet only diagonally, a connector column ``2 * CONNECTOR_HALF_WIDTH_MODULES`` modules
    wide joins them down to ``CONNECTOR_EXTRA_DEPTH_MM`` below the shallower floor, so that
    the mesh stays watertight after a file merges its vertices by position (STL).

    Parameters
    ----------
    depths : (h, w) float, mm
        Pocket depth per module; 0 leaves the module uncarved.
    module_size : float, mm, in :data:`carve.placement.MODULE_SIZE_RANGE_MM`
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
    module_size = check_module_size(module_size)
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
    # pockets meeting only diagonally pinch the solid to an edge of four faces once a file
    # merges vertices by position: join them with a hair-thin column, as surface_pockets does
    e = CONNECTOR_HALF_WIDTH_MODULES
    for i, j, depth in _pinches(depths):
        reach = depth + CONNECTOR_EXTRA_DEPTH_MM
        cutters.append(
            manifold3d.Manifold.cube((2 * e, 2 * e, reach + 1.0)).translate(
                (j + q - e, h - i + q - e, thickness - reach)
            )
        )
    if cutters:
        body = body - manifold3d.Manifold.batch_boolean(cutters, manifold3d.OpType.Add)
    return from_manifold(body.scale((module_size, module_size, 1.0)))


def connector_volume(depths: np.ndarray, module_size: float) -> float:
    """Volume (mm^3) that the pinch connectors of :func:`module_pocket_plate` remove
    beyond the pockets: in each corner quadrant, the column below that cell's own floor.

    Parameters
    ----------
    depths : (h, w) float, mm
    module_size : float, mm
    """
    depths = np.asarray(depths, dtype=np.float64)
    side = CONNECTOR_HALF_WIDTH_MODULES * module_size
    total = 0.0
    for i, j, depth in _pinches(depths):
        reach = depth + CONNECTOR_EXTRA_DEPTH_MM
        cells = depths[i - 1 : i + 1, j - 1 : j + 1].ravel()
        total += side * side * float(np.clip(reach - cells, 0.0, None).sum())
    return total


def grid_corner_depths(mesh: trimesh.Trimesh, placement, modules: int) -> np.ndarray:
    """Surface depth along ``d`` at the corners of the symbol's module grid.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
    placement : carve.placement.Placement
    modules : int
        Symbol side ``n`` in modules.

    Returns
    -------
    (n + 1, n + 1) float, mm
        ``c[i, j]``: distance along ``d`` from the placement point to the first surface hit
        of the ray through grid corner (row ``i`` from the top, column ``j`` from the left).

    Raises
    ------
    PlacementError
        A corner ray misses the mesh (the region leaves it).
    """
    from sim.errors import PlacementError
    from sim.rays import engine_for

    n = int(modules)
    m, d = placement.module_size, placement.d
    lead = float(np.max((placement.center - np.asarray(mesh.vertices)) @ d))
    start = max(lead, 0.0) + 1.0
    idx = np.arange(n + 1, dtype=np.float64)
    x = (idx[None, :] - n / 2.0) * m + 0.0 * idx[:, None]
    y = (n / 2.0 - idx[:, None]) * m + 0.0 * idx[None, :]
    engine = engine_for(mesh)

    def cast(xx, yy):
        origins = placement.to_world(xx, yy, -start).reshape(-1, 3)
        hits = engine.first_hit(origins, np.broadcast_to(d, origins.shape))
        return np.where(hits.hit, hits.distance - start, np.nan).reshape(xx.shape)

    depth = cast(x, y)
    missed = np.isnan(depth)
    if missed.any():
        # a ray through a vertex or an edge can slip between float32 triangles: nudge it
        eps = CORNER_NUDGE_MODULES * m
        tries = [cast(x[missed] + sx * eps, y[missed] + sy * eps) for sx in (-1, 1) for sy in (-1, 1)]
        depth[missed] = np.nanmean(np.stack(tries), axis=0) if np.isfinite(np.stack(tries)).any() else np.nan
        if np.isnan(depth).any():
            raise PlacementError(
                f"{int(np.isnan(depth).sum())} corners of the module grid lie off the mesh: move the "
                "code away from the edge of the surface, or use smaller modules or a lower version"
            )
    return depth


def _pinches(depths: np.ndarray) -> list[tuple[int, int, float]]:
    """Interior grid corners where pockets meet only diagonally over some depth range.

    Around corner (i, j) the cells (i-1, j-1), (i-1, j), (i, j-1), (i, j) are air down to
    their depths (0 for uncarved); over depths where one diagonal pair is air and the other
    material, the solid and the air each touch themselves along the corner's edge.

    Returns
    -------
    list of (i, j, depth)
        The corner and the depth (mm) down to which the pinch runs (the shallower floor of
        the diagonal pair that is air).
    """
    a, b = depths[:-1, :-1], depths[:-1, 1:]
    c, d = depths[1:, :-1], depths[1:, 1:]
    main = np.minimum(a, d)  # (i-1, j-1) and (i, j) air down to here
    anti = np.minimum(b, c)
    pinch_main = main > np.maximum(b, c)
    pinch_anti = anti > np.maximum(a, d)
    out = []
    for (r, q) in np.argwhere(pinch_main | pinch_anti):
        depth = main[r, q] if pinch_main[r, q] else anti[r, q]
        out.append((int(r) + 1, int(q) + 1, float(depth)))
    return out


def _uncarved_reach(black: np.ndarray) -> int:
    """Modules (index offset) within which every corner of ``black`` finds its nearest uncarved
    module: a corner of a module ``D`` modules (chessboard) from the nearest uncarved one is at
    most ``D sqrt 2`` from it, and a module ``R`` off is at least ``R - 1`` away."""
    from scipy.ndimage import distance_transform_cdt

    if not black.any():
        return 1
    far = int(distance_transform_cdt(np.pad(black, 1, constant_values=False), metric="chessboard").max())
    return int(np.ceil(np.sqrt(2.0) * far)) + 1


def relief_corners(black: np.ndarray, sub: int, slope: float, module_size: float, reach_mm: float,
                   cells: bool = False) -> np.ndarray:
    """(n sub + 1, n sub + 1) float, mm: how far below its rim a sloped floor sinks at each
    corner of a ``sub``-times finer grid than the modules'.

    ``slope`` (mm of depth a mm across) times the distance to the nearest uncarved module
    (the quiet zone counts as uncarved); with ``cells`` also at most ``slope`` times the
    distance to the edge of the module the corner lies in, so that every module sinks to a
    pit of its own (the edges between carved modules stay at the rim). Distances are found
    up to ``reach_mm`` (deeper is cut off by the caller's caps anyway).
    """
    black = np.asarray(black, dtype=bool)
    n = black.shape[0]
    k = int(sub)
    reach = min(int(np.ceil(reach_mm / max(slope * module_size, 1e-9))) + 1, _uncarved_reach(black))
    white = np.pad(~black, reach, constant_values=True)
    t = np.arange(n * k + 1) / k  # corner coordinates, modules
    y, x = np.meshgrid(t, t, indexing="ij")
    dist = np.full(x.shape, np.inf)
    row0 = np.clip(np.floor(y).astype(int), 0, n - 1)
    col0 = np.clip(np.floor(x).astype(int), 0, n - 1)
    zero = np.zeros_like(x)
    for dr in range(-reach, reach + 1):
        for dc in range(-reach, reach + 1):
            a, b = row0 + dr, col0 + dc
            dx = np.maximum.reduce([b - x, zero, x - (b + 1)])
            dy = np.maximum.reduce([a - y, zero, y - (a + 1)])
            dist = np.where(white[a + reach, b + reach], np.minimum(dist, np.hypot(dx, dy)), dist)
    if cells:
        fy, fx = y - np.floor(y), x - np.floor(x)
        dist = np.minimum(dist, np.minimum.reduce([fx, 1 - fx, fy, 1 - fy]))
    return slope * module_size * dist


def _module_tool_mesh(k: int):
    """Faces of a module tool with a ``k x k`` floor: top corners 0-3 (as the prism's), floor
    grid 4 + i (k + 1) + j (i down the rows, j along the columns), wound as the prism's."""
    B = lambda i, j: 4 + i * (k + 1) + j  # noqa: E731
    faces = [[0, 1, 2], [0, 2, 3]]
    for i in range(k):
        for j in range(k):
            a, b, c, d = B(i, j), B(i, j + 1), B(i + 1, j + 1), B(i + 1, j)
            faces += [[a, c, b], [a, d, c]]
    faces += [[0, B(0, j), B(0, j + 1)] for j in range(k)] + [[0, B(0, k), 1]]
    faces += [[1, B(i, k), B(i + 1, k)] for i in range(k)] + [[1, B(k, k), 2]]
    faces += [[2, B(k, j), B(k, j - 1)] for j in range(k, 0, -1)] + [[2, B(k, 0), 3]]
    faces += [[3, B(i, 0), B(i - 1, 0)] for i in range(k, 0, -1)] + [[3, B(0, 0), 0]]
    return np.array(faces, dtype=np.uint32)


def _prism_tools(depths: np.ndarray, corners: np.ndarray, top: float, floors: "SlopedFloors | None" = None,
                 module_size: float = 1.0, max_depths=None):
    """Manifolds of the module prisms in grid units: x = column, y = -row (modules), z = depth (mm).

    With ``floors`` a module's floor is a grid of ``floors.subdivisions`` a side sunk below
    the plane of its four corners (:meth:`SlopedFloors.relief`), no deeper than ``max_depths``.
    """
    rows, cols = np.nonzero(depths > 0)
    k = floors.subdivisions if floors is not None else 1
    relief = None if floors is None else floors.relief(depths, module_size, max_depths)
    faces = _module_tool_mesh(k)
    w = np.linspace(0.0, 1.0, k + 1)
    wi, wj = np.meshgrid(w, w, indexing="ij")  # (k + 1, k + 1): down, along
    tools = []
    boxes = []
    for r, c in zip(rows, cols):
        top_xy = np.array([[c, -r], [c + 1, -r], [c + 1, -r - 1], [c, -r - 1]], dtype=np.float64)
        f = np.array([corners[r, c], corners[r, c + 1], corners[r + 1, c + 1], corners[r + 1, c]]) + depths[r, c]
        z = (f[0] * (1 - wi) * (1 - wj) + f[1] * (1 - wi) * wj + f[2] * wi * wj + f[3] * wi * (1 - wj))
        if relief is not None:
            z = z + relief[r, c]
        floor_xy = np.column_stack([(c + wj).ravel(), (-r - wi).ravel()])
        boxes.append((top_xy, floor_xy, z.ravel(), faces))
    e = CONNECTOR_HALF_WIDTH_MODULES
    pinch_faces = _module_tool_mesh(1)
    for i, j, depth in _pinches(depths):
        # grid corner (i, j): x = j, y = -i
        xy = np.array([[j - e, -i + e], [j + e, -i + e], [j + e, -i - e], [j - e, -i - e]], dtype=np.float64)
        # the floor grid of a 1 x 1 tool runs (0, 0), (0, 1), (1, 0), (1, 1): corners 0, 1, 3, 2
        boxes.append((xy, xy[[0, 1, 3, 2]], np.full(4, corners[i, j] + depth + CONNECTOR_EXTRA_DEPTH_MM),
                      pinch_faces))
    for top_xy, floor_xy, z, f in boxes:
        verts = np.vstack([np.column_stack([top_xy, np.full(4, top)]), np.column_stack([floor_xy, z])])
        tool = manifold_or_none(verts, f)
        if tool is None:
            # the winding convention above failed (a mirrored frame): flip it
            tool = manifold_or_none(verts, f[:, ::-1])
        if tool is None:
            raise MeshError("a pocket prism is degenerate; check the placement's frame (u, v, d)")
        tools.append(tool)
    return tools


def surface_pockets(
    mesh: trimesh.Trimesh,
    placement,
    depths: np.ndarray,
    *,
    corner_depths: np.ndarray | None = None,
    floors: "SlopedFloors | None" = None,
    max_depths: np.ndarray | None = None,
) -> trimesh.Trimesh:
    """Cut one prism pocket per carved module into a closed mesh, along the view direction.

    Each module with a depth > 0 becomes a tool: a prism along ``d`` over the module's
    square in the grid plane, its floor the four grid corners' surface points moved
    ``depth`` along ``d`` (so the floor follows the surface), its top well above the
    surface. The tools are built on the integer module grid (x = column, y = row, in
    modules; depth in mm), united there, mapped through the placement frame and
    subtracted with manifold3d. Where two pockets meet only diagonally at a grid corner, a
    thin connector column (``CONNECTOR_HALF_WIDTH_MODULES``) joins them, so that no edge of
    the result belongs to four faces once vertices are merged by position (an STL file).
    On a flat plate looked at straight on this gives the pockets of
    :func:`module_pocket_plate`, less those hair-thin connectors (a relative volume
    difference below 1e-5 for a QR code).

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
        A closed volume (watertight, outward normals).
    placement : carve.placement.Placement
    depths : (n, n) float, mm, >= 0
        Pocket depth along ``d`` per symbol module (row 0 at the top of the image); 0
        leaves the module uncarved.
    corner_depths : (n + 1, n + 1) float, mm, optional
        :func:`grid_corner_depths` of this mesh and placement (computed when missing; pass
        it when carving the same region many times).

    Returns
    -------
    trimesh.Trimesh
        The carved mesh, watertight.

    Raises
    ------
    InputError
        ``depths`` not a finite (n, n) array >= 0, or ``corner_depths`` of the wrong shape.
    MeshError
        The mesh is not a closed manifold, or the carve left an empty or broken result.
    """
    import manifold3d

    depths = np.asarray(depths, dtype=np.float64)
    if depths.ndim != 2 or depths.shape[0] != depths.shape[1] or depths.size == 0:
        raise InputError(f"depths must be a non-empty (n, n) array, got shape {depths.shape}")
    if not np.all(np.isfinite(depths)) or np.any(depths < 0):
        raise InputError("depths must be finite and >= 0 mm")
    n = depths.shape[0]
    body = to_manifold(mesh)
    if not np.any(depths > 0):
        return from_manifold(body)
    if corner_depths is None:
        corner_depths = grid_corner_depths(mesh, placement, n)
    corners = np.asarray(corner_depths, dtype=np.float64)
    if corners.shape != (n + 1, n + 1) or not np.all(np.isfinite(corners)):
        raise InputError(f"corner_depths must be a finite ({n + 1}, {n + 1}) array, got shape {corners.shape}")
    top = float(corners.min()) - TOOL_CLEARANCE_MM
    tools = _prism_tools(depths, corners, top, floors, placement.module_size, max_depths)
    tool = manifold3d.Manifold.batch_boolean(tools, manifold3d.OpType.Add)
    # grid units -> world: x (column) * m u, y (-row) * m v, z * d, about the grid's top-left corner
    m = placement.module_size
    u, v, d = placement.u, placement.v, placement.d
    origin = placement.center + (-n / 2.0) * m * u + (n / 2.0) * m * v
    affine = np.column_stack([m * u, m * v, d, origin])  # (3, 4)
    tool = tool.transform(affine.tolist())
    # coplanar overlapping floors leave vertices 1e-8 mm apart: collapse them, or a file
    # in float32 (STL) merges them into edges of four faces
    carved = (body - tool).simplify(SIMPLIFY_TOLERANCE_MM)
    status = carved.status()
    if status != manifold3d.Error.NoError or carved.is_empty():
        raise MeshError(
            f"carving the pockets failed ({status.name}); check that the mesh is a closed volume "
            "(merge vertices, fill holes, fix winding) and that the pockets stay inside it"
        )
    return from_manifold(carved)


#: Depth (mm) a sloped floor sinks for every mm away from an uncarved module: 5 puts its
#: faces 79 degrees off the code's plane, so a camera 10 degrees off axis (the ``room``
#: panel's) still sees every face; a lamp 15 degrees off the normal gives a pit's faces a
#: fifth of a flat floor's irradiance on average, a groove's a fifth shining along it.
#: (7.5, 82 degrees, gives a sixth and an eighth, but hides from such a camera the faces
#: turned away from it: the bunny's room carve read 18 of 24 views at 2.22 mm, 5 the same
#: 18 at 1.95 mm.)
FLOOR_SLOPE = 5.0
#: Floor grid cells a module side of a sloped floor.
FLOOR_SUBDIVISIONS = 6


@dataclass(frozen=True, eq=False)
class SlopedFloors:
    """Pocket floors that slope down, steeply, away from the uncarved surface around them.

    A pocket's rim (the module's depth) is where its vertical walls end; below it the floor
    sinks :data:`FLOOR_SLOPE` mm for every mm away from the nearest uncarved module, so a
    run of one module is a V groove along its length and a wide blob a pyramid capped by
    the part's thickness; modules in ``cells`` (the data modules: a decoder samples their
    centres) sink to a pit each, their shared edges staying at the rim, which keeps a wide
    blob as dark as a lone module. The faces are steep, so a lamp near the code's normal
    reaches them at a grazing angle and a lamp low over the code not at all; the narrow
    pits trap the sky's light as a deep pocket would, at a fraction of its volume. Finder,
    timing and alignment patterns (not in ``cells``) keep whole grooves and blobs, which
    decoders' pattern finders need solid; the depth loop carves each wide blob at one depth
    (:meth:`blobs`), so that its floor is one pyramid.

    Parameters
    ----------
    cells : (n, n) bool
        Modules that sink to a pit of their own.
    slope : float > 0
    subdivisions : int >= 2
    """

    cells: np.ndarray
    slope: float = FLOOR_SLOPE
    subdivisions: int = FLOOR_SUBDIVISIONS

    def __post_init__(self):
        if not (np.isfinite(self.slope) and self.slope > 0):
            raise InputError(f"the floor slope must be > 0, got {self.slope!r}")
        if int(self.subdivisions) != self.subdivisions or self.subdivisions < 2:
            raise InputError(f"floor subdivisions must be an integer >= 2, got {self.subdivisions!r}")
        object.__setattr__(self, "cells", np.asarray(self.cells, dtype=bool))

    def relief(self, depths, module_size: float, max_depths=None) -> np.ndarray:
        """(n, n, k + 1, k + 1) float, mm: how far below its rim each module's floor grid sinks
        (``k`` subdivisions), no deeper than ``max_depths`` (n, n) mm below the surface.

        The last result is kept: the depth loop asks for the same depths twice (the pockets,
        then the report of their mean depth)."""
        depths = np.asarray(depths, dtype=np.float64)
        key = (depths.tobytes(), depths.shape, float(module_size),
               None if max_depths is None else np.asarray(max_depths, dtype=np.float64).tobytes())
        last = getattr(self, "_last", None)
        if last is not None and last[0] == key:
            return last[1]
        out = self._relief(depths, module_size, max_depths)
        out.flags.writeable = False
        object.__setattr__(self, "_last", (key, out))
        return out

    def _relief(self, depths: np.ndarray, module_size: float, max_depths) -> np.ndarray:
        n, k = depths.shape[0], int(self.subdivisions)
        if self.cells.shape != depths.shape:
            raise InputError(f"floor cells must be {depths.shape}, got {self.cells.shape}")
        black = depths > 0
        cap = np.full(depths.shape, np.inf) if max_depths is None else np.clip(
            np.asarray(max_depths, dtype=np.float64) - depths, 0.0, None)
        out = np.zeros((n, n, k + 1, k + 1))
        for cells, grid in self._grids(black, module_size, max_depths).items():
            # each module's (k + 1) x (k + 1) corners; neighbours share their edge corners
            windows = np.lib.stride_tricks.sliding_window_view(grid, (k + 1, k + 1))[::k, ::k]
            mine = black & (self.cells == cells)
            out[mine] = np.minimum(windows[mine], cap[mine][:, None, None])
        return out

    def _grids(self, black: np.ndarray, module_size: float, max_depths) -> dict:
        """:func:`relief_corners` of the carved modules, with and without ``cells``, before
        the caps. They depend on which modules are carved, not on how deep: searched as
        far as the deepest cap could reach (``max_depths``, not what a depth leaves of it,
        which gives the same floors once capped), they are kept while the loop changes only
        depths (two calls of 0.2 s an iteration on a V4 code)."""
        n, k = black.shape[0], int(self.subdivisions)
        if max_depths is None:
            reach = self.slope * module_size * n
        else:
            deepest = np.asarray(max_depths, dtype=np.float64)
            reach = float(np.max(np.where(black & np.isfinite(deepest), deepest, 0.0), initial=0.0))
            reach = reach if reach > 0 else self.slope * module_size * n
        key = (black.tobytes(), black.shape, float(module_size), reach)
        kept = getattr(self, "_kept_grids", None)
        if kept is not None and kept[0] == key:
            return kept[1]
        grids = {cells: relief_corners(black, k, self.slope, module_size, reach, cells=cells)
                 for cells in (False, True) if (black & (self.cells == cells)).any()}
        for grid in grids.values():
            grid.flags.writeable = False
        object.__setattr__(self, "_kept_grids", (key, grids))
        return grids

    def blobs(self, black) -> np.ndarray:
        """(n, n) int: a label > 0 for each module of a wide blob of carved modules outside
        ``cells`` (a connected run at least 2 x 2 somewhere: a finder's centre), 0 elsewhere.

        Such a blob is one pocket whose floor is one pyramid; carved at one depth its faces
        join, where depths of its own per module would stack the modules' floors in
        terraces, a shallow one standing up lit in a deep one's funnel (the bunny's room
        carve: a finder centre's middle at 0.2 mm among 2.5-11 mm read as a white hole,
        and zxing-cpp's finder search missed it)."""
        from scipy.ndimage import binary_erosion, label

        black = np.asarray(black, dtype=bool)
        if self.cells.shape != black.shape:
            raise InputError(f"floor cells must be {black.shape}, got {self.cells.shape}")
        solid = black & ~self.cells
        labels, count = label(solid)
        # a module where a 2 x 2 block fits inside the blob
        wide = binary_erosion(solid, structure=np.ones((2, 2), bool), border_value=0)
        keep = np.zeros(count + 1, dtype=bool)
        keep[labels[wide]] = True  # never label 0: a wide module is carved
        return np.where(keep[labels], labels, 0)

    def mean_relief(self, depths, module_size: float, max_depths=None) -> tuple[np.ndarray, np.ndarray]:
        """(n, n) float, mm, twice: the mean and the largest sinking of each module's floor
        below its rim (0 for uncarved modules)."""
        rel = self.relief(depths, module_size, max_depths)
        k = int(self.subdivisions)
        t = np.full(k + 1, 1.0 / k)
        t[[0, -1]] = 0.5 / k
        return np.einsum("rcij,i,j->rc", rel, t, t), rel.max(axis=(2, 3))


def floors_for(shape: str, function_mask) -> SlopedFloors | None:
    """The floors of a shape name (:data:`FLOOR_SHAPES`) for a symbol: None for ``flat``."""
    if shape not in FLOOR_SHAPES:
        raise InputError(f"unknown floor shape {shape!r}; use one of {', '.join(FLOOR_SHAPES)}")
    return None if shape == "flat" else SlopedFloors(cells=~np.asarray(function_mask, dtype=bool))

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
    "BLOB_INSET_MODULES",
    "BLOB_SEEN_FLOOR_MODULES",
    "BLOB_MIN_INSET_MODULES",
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


def _floor_grids(depths: np.ndarray, corners: np.ndarray, floors: "SlopedFloors | None" = None,
                 module_size: float = 1.0, max_depths=None) -> np.ndarray:
    """(n, n, k + 1, k + 1) float, mm: the depth of every module's floor grid (i down the
    rows, j along the columns, ``k`` the floors' subdivisions, 1 without ``floors``).

    Bilinear between the module's four grid corners moved ``depth`` along d, sunk by
    :meth:`SlopedFloors.relief` (which is 0 for uncarved modules)."""
    k = floors.subdivisions if floors is not None else 1
    w = np.linspace(0.0, 1.0, k + 1)
    wi, wj = np.meshgrid(w, w, indexing="ij")  # (k + 1, k + 1): down, along
    f0, f1, f2, f3 = ((c + depths)[..., None, None]
                      for c in (corners[:-1, :-1], corners[:-1, 1:], corners[1:, 1:], corners[1:, :-1]))
    z = f0 * (1 - wi) * (1 - wj) + f1 * (1 - wi) * wj + f2 * wi * wj + f3 * wi * (1 - wj)
    if floors is not None:
        z = z + floors.relief(depths, module_size, max_depths)
    return z


def _prism(top_xy: np.ndarray, floor_xy: np.ndarray, z: np.ndarray, faces: np.ndarray, top: float):
    """The manifold of one prism tool: ``top_xy`` (4, 2) at depth ``top``, its floor grid
    ``floor_xy`` (m, 2) at depths ``z`` (m,), faces of :func:`_module_tool_mesh`."""
    verts = np.vstack([np.column_stack([top_xy, np.full(4, top)]), np.column_stack([floor_xy, z])])
    tool = manifold_or_none(verts, faces)
    if tool is None:
        # the winding of _module_tool_mesh failed (a mirrored frame): flip it
        tool = manifold_or_none(verts, faces[:, ::-1])
    if tool is None:
        raise MeshError("a pocket prism is degenerate; check the placement's frame (u, v, d)")
    return tool


def _connector_tools(depths: np.ndarray, corners: np.ndarray, top: float) -> list:
    """Manifolds of the connector columns at the diagonal pinches (:func:`_pinches`), in the
    grid units of :func:`_prism_tools`."""
    e = CONNECTOR_HALF_WIDTH_MODULES
    faces = _module_tool_mesh(1)
    tools = []
    for i, j, depth in _pinches(depths):
        # grid corner (i, j): x = j, y = -i
        xy = np.array([[j - e, -i + e], [j + e, -i + e], [j + e, -i - e], [j - e, -i - e]], dtype=np.float64)
        # the floor grid of a 1 x 1 tool runs (0, 0), (0, 1), (1, 0), (1, 1): corners 0, 1, 3, 2
        z = np.full(4, corners[i, j] + depth + CONNECTOR_EXTRA_DEPTH_MM)
        tools.append(_prism(xy, xy[[0, 1, 3, 2]], z, faces, top))
    return tools


def _prism_tools(depths: np.ndarray, corners: np.ndarray, top: float, floors: "SlopedFloors | None" = None,
                 module_size: float = 1.0, max_depths=None):
    """Manifolds of the module prisms in grid units: x = column, y = -row (modules), z = depth (mm),
    then the connectors (:func:`_connector_tools`).

    With ``floors`` a module's floor is a grid of ``floors.subdivisions`` a side sunk below
    the plane of its four corners (:meth:`SlopedFloors.relief`), no deeper than ``max_depths``.
    """
    k = floors.subdivisions if floors is not None else 1
    z = _floor_grids(depths, corners, floors, module_size, max_depths)
    faces = _module_tool_mesh(k)
    w = np.linspace(0.0, 1.0, k + 1)
    wi, wj = np.meshgrid(w, w, indexing="ij")  # (k + 1, k + 1): down, along
    insets = () if floors is None else floors.insets(depths, module_size)
    tools = []
    for r, c in zip(*np.nonzero(depths > 0)):
        top_xy = np.array([[c, -r], [c + 1, -r], [c + 1, -r - 1], [c, -r - 1]], dtype=np.float64)
        floor_xy = np.column_stack([(c + wj).ravel(), (-r - wi).ravel()])
        if insets:
            top_xy, floor_xy = _inset_points(top_xy, insets), _inset_points(floor_xy, insets)
        tools.append(_prism(top_xy, floor_xy, z[r, c].ravel(), faces, top))
    return tools + _connector_tools(depths, corners, top)


#: The four modules around a grid corner, in turn about it, as (row, column) offsets from the
#: corner (each meets the corner at its floor grid point (-row k, -column k)). The air below
#: a corner pinches where quadrants 0 and 2, or 1 and 3, alone are carved deeper than a level.
_QUADRANTS = ((-1, -1), (-1, 0), (0, 0), (0, -1))
#: A module's sides as the walls of :func:`_direct_mesh` run along them: the neighbour's
#: (row, column) offset, the corner the side starts from (in modules from the module's
#: top-left) and its step; that way round, d x (the way along) points out of the module,
#: so a wall's faces wind outward.
_SIDES = (
    ((0, 1), (1, 1), (-1, 0)),  # right, up
    ((0, -1), (0, 0), (1, 0)),  # left, down
    ((-1, 0), (0, 1), (0, -1)),  # above, leftward
    ((1, 0), (1, 0), (0, 1)),  # below, rightward
)
#: Depths a grid corner's vertical line holds at most: the top and four floors.
_LEVELS = 5
#: Copies of a vertex on a grid corner's vertical line: shared (0), or one for each side of
#: a pinch (its quadrant + 1).
_COPIES = 5


def _corner_floors(z: np.ndarray, carved: np.ndarray) -> np.ndarray:
    """(n + 1, n + 1, 4) float, mm: the floor depth of the four modules around each grid
    corner (:data:`_QUADRANTS`) at that corner; -inf where a module is uncarved or off the grid."""
    n, k = carved.shape[0], z.shape[-1] - 1
    z = np.where(carved[..., None, None], z, -np.inf)
    out = np.full((n + 1, n + 1, 4), -np.inf)
    for q, (dr, dc) in enumerate(_QUADRANTS):
        out[-dr : n - dr, -dc : n - dc, q] = z[:, :, -dr * k, -dc * k]
    return out


def _corner_levels(floors4: np.ndarray, top: float) -> np.ndarray:
    """(n + 1, n + 1, :data:`_LEVELS`) float, mm: the distinct depths on each grid corner's
    vertical line where the tool has a vertex (its top, the floors there), shallow to deep,
    padded with inf."""
    levels = np.sort(np.concatenate([np.full(floors4.shape[:2] + (1,), top), floors4], axis=-1), axis=-1)
    levels[..., 1:][levels[..., 1:] == levels[..., :-1]] = np.inf
    levels[~np.isfinite(levels)] = np.inf
    return np.sort(levels, axis=-1)


def _pinch_sides(floors4: np.ndarray, level: np.ndarray, quadrant: np.ndarray) -> np.ndarray:
    """(m,) int: which copy of the vertex at depth ``level`` on a grid corner's vertical line
    a face of module ``quadrant`` (0-3) there uses: 0, or ``quadrant + 1`` where the modules
    carved at least that deep are a diagonal pair alone (each side of a pinch keeps its own
    vertices, so that no edge has four faces).

    Parameters
    ----------
    floors4 : (m, 4) float, mm
        :func:`_corner_floors` of each vertex's corner.
    level : (m,) float, mm
    quadrant : (m,) int
    """
    air = floors4 >= level[:, None]
    rows = np.arange(len(level))
    own = [air[rows, (quadrant + s) % 4] for s in range(4)]
    return np.where(own[0] & own[2] & ~own[1] & ~own[3], quadrant + 1, 0)


def _trapezoid_faces(left: np.ndarray, n_left: np.ndarray, right: np.ndarray, n_right: np.ndarray,
                     bottom: np.ndarray) -> np.ndarray:
    """(m, 3) int: triangles over trapezoids of vertical walls, wound counterclockwise with
    the wall's way along as x and depth as y.

    Parameters
    ----------
    left, right : (w, c) int
        Vertex rows of each wall's column at its two ends, shallow to deep, the first
        ``n_left`` (``n_right``) of them (w,) used.
    bottom : (w, b) int
        Rows between the two columns' deepest vertices, on a straight deeper side.
    """
    rows = np.arange(len(left))
    last = left[rows, n_left - 1]
    faces = [np.column_stack([right[:, 0], left[:, i + 1], left[:, i]])[i < n_left - 1]
             for i in range(left.shape[1] - 1)]
    faces += [np.column_stack([last, right[:, j], right[:, j + 1]])[j < n_right - 2]
              for j in range(right.shape[1] - 2)]
    chain = np.column_stack([last, bottom, right[rows, n_right - 1]])
    apex, deep = right[rows, n_right - 2], n_right > 1
    faces += [np.column_stack([apex, chain[:, t + 1], chain[:, t]])[deep] for t in range(chain.shape[1] - 1)]
    return np.concatenate(faces).reshape(-1, 3)


def _weld(keys: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One vertex for each distinct (``keys``, ``depth``) pair of rows: the first row of
    each, and each row's vertex."""
    order = np.lexsort((depth, keys))
    k, d = keys[order], depth[order]
    new = np.ones(len(order), dtype=bool)
    new[1:] = (k[1:] != k[:-1]) | (d[1:] != d[:-1])
    vertex = np.empty(len(order), dtype=np.int64)
    vertex[order] = np.cumsum(new) - 1
    return order[new], vertex


def _split_edges(faces: np.ndarray, u: np.ndarray, v: np.ndarray, mid: np.ndarray) -> np.ndarray:
    """``faces`` (m, 3) with the face holding each edge (``u``, ``v``) (either way round) cut in
    two at row ``mid`` on that edge; a face may hold two such edges (a floor grid's corner)."""
    size = int(max(faces.max(), mid.max(initial=0))) + 1
    while len(u):
        edges = (faces * size + np.roll(faces, -1, axis=1)).ravel()
        want = np.concatenate([u * size + v, v * size + u])
        at = np.flatnonzero(np.isin(edges, want))
        face, first = np.unique(at // 3, return_index=True)  # one cut a face a round
        at = at[first]
        p0, p1, p2 = (faces[face, (at % 3 + s) % 3] for s in range(3))
        cut = np.searchsorted(np.sort(want), edges[at])
        mids = np.concatenate([mid, mid])[np.argsort(want)][cut]
        faces = faces.copy()
        faces[face] = np.column_stack([p0, mids, p2])
        faces = np.vstack([faces, np.column_stack([mids, p1, p2])])
        done = np.isin(mid, mids)
        u, v, mid = u[~done], v[~done], mid[~done]
    return faces


def _grid_xy(X: np.ndarray, Y: np.ndarray, k: int) -> np.ndarray:
    """(m, 2) float: the grid units (x = column, y = -row) of points ``X, Y`` of the floor
    grids (k a module), as :func:`_prism_tools` places them."""
    w = np.linspace(0.0, 1.0, k + 1)
    return np.column_stack([X // k + w[X % k], -(Y // k) - w[Y % k]])


def _inset_points(xy: np.ndarray, insets) -> np.ndarray:
    """Grid points (x = column, y = -row, modules) of each box's pocket moved towards the box's
    centre, so that its outline lies its insets inside the box (:meth:`SlopedFloors.insets`:
    (box, a side along the columns, a side along the rows)); other points as they are."""
    xy = np.array(xy, dtype=np.float64)
    tol = 1e-9
    for box, ex, ey in insets:
        r0, c0, r1, c1 = box
        x, y = xy[:, 0], xy[:, 1]
        inside = (x >= c0 - tol) & (x <= c1 + tol) & (y >= -r1 - tol) & (y <= -r0 + tol)
        cx, cy = 0.5 * (c0 + c1), -0.5 * (r0 + r1)
        sx, sy = _squeeze(box, ex, ey)
        xy[inside, 0] = cx + (x[inside] - cx) * sx
        xy[inside, 1] = cy + (y[inside] - cy) * sy
    return xy


def _squeeze(box, ex: float, ey: float) -> tuple[float, float]:
    """How much an inset box's pocket is narrowed along x (columns, ``ex`` a side) and y (rows)."""
    r0, c0, r1, c1 = box
    return (c1 - c0 - 2.0 * ex) / (c1 - c0), (r1 - r0 - 2.0 * ey) / (r1 - r0)


def _direct_tool(depths: np.ndarray, corners: np.ndarray, top: float, floors: "SlopedFloors | None" = None,
                 module_size: float = 1.0, max_depths=None):
    """The union of the module prisms of :func:`_prism_tools` (not the connectors) as one
    manifold, built from :func:`_direct_mesh`, or None where that is not done (the caller
    unites the prisms instead)."""
    mesh = _direct_mesh(depths, corners, top, floors, module_size, max_depths)
    return None if mesh is None else manifold_or_none(*mesh)


def _direct_mesh(depths: np.ndarray, corners: np.ndarray, top: float, floors: "SlopedFloors | None" = None,
                 module_size: float = 1.0, max_depths=None) -> tuple[np.ndarray, np.ndarray] | None:
    """The union of the module prisms of :func:`_prism_tools` (not the connectors) as one
    closed, edge-manifold triangle mesh in their grid units: vertices (v, 3) float and faces
    (f, 3) int wound outward, or None where it is not built.

    The union's boundary: the prisms' top face over the carved modules, each module's floor
    grid, a vertical wall from the top down to the floor on a side next to an uncarved
    module, and a step wall on a side between two carved modules where their floors
    differ (they share vertices where not). On a grid corner's vertical line each wall
    holds a vertex at every depth of the tool there that it spans (:func:`_corner_levels`);
    where two modules carved diagonally alone meet (a pinch), each keeps its own vertices
    there (:func:`_pinch_sides`). Where two floors cross between the points of their shared
    side (a pit's floor next to a blob's, or floors capped apart), the step wall changes
    sides at a vertex of its own that cuts both floors' faces there. None where a side next
    to an uncarved module does not lie at its rim (its relief is not 0), or where such a
    crossing falls on a point of the side in floating point.
    """
    carved = depths > 0
    n, k = depths.shape[0], floors.subdivisions if floors is not None else 1
    g = k + 1
    z = _floor_grids(depths, corners, floors, module_size, max_depths)
    floors4 = _corner_floors(z, carved)
    levels = _corner_levels(floors4, top)
    X, Y, Z, side, table = _vertex_rows(z, carved, floors4, levels)

    cells = np.argwhere(carved)
    template = _module_tool_mesh(k)
    floor_faces = (np.arange(len(cells))[:, None, None] * g * g + template[2 : 2 + 2 * k * k] - 4).reshape(-1, 3)
    # the top's corners as _module_tool_mesh winds them: (0, 0), (0, 1), (1, 1), (1, 0) modules
    top_ids = np.column_stack([table[cells[:, 0] + a, cells[:, 1] + b, 0, _QUADRANTS.index((-a, -b))]
                               for a, b in ((0, 0), (0, 1), (1, 1), (1, 0))])
    top_faces = top_ids[:, template[:2]].reshape(-1, 3)
    relief = None if floors is None else floors.relief(depths, module_size, max_depths)
    walls = _wall_faces(cells, z, relief, levels, table, len(Z))
    if walls is None:
        return None
    wall_faces, (cross_keys, cross_points, cuts) = walls

    keys = np.concatenate([(Y * (n * k + 1) + X) * _COPIES + side, cross_keys])
    points = np.vstack([np.column_stack([_grid_xy(X, Y, k), Z]), cross_points])
    first, vertex = _weld(keys, points[:, 2])
    faces = vertex[np.concatenate([_split_edges(floor_faces, *cuts), top_faces, wall_faces])]
    verts = points[first]
    insets = () if floors is None else floors.insets(depths, module_size)
    if insets:  # an inset blob has no carved module around it: none of its vertices is shared
        verts[:, :2] = _inset_points(verts[:, :2], insets)
    v = verts[faces]
    if np.einsum("ij,ij->", v[:, 0], np.cross(v[:, 1], v[:, 2])) < 0:
        faces = faces[:, ::-1]  # wound inward: not by the construction above, but cheap to be sure
    return verts, faces


def _vertex_rows(z: np.ndarray, carved: np.ndarray, floors4: np.ndarray, levels: np.ndarray):
    """The vertex rows of :func:`_direct_mesh` before they are welded: each carved module's
    floor grid (row ``a (k + 1)^2 + i (k + 1) + j`` for the a-th module in row-major order),
    then each grid corner's levels (:func:`_corner_levels`) for every quadrant carved at
    least that deep.

    Returns
    -------
    X, Y : (m,) int
        Fine grid column and row (k a module).
    Z : (m,) float, mm
    side : (m,) int
        The pinch side (:func:`_pinch_sides`) of rows on grid corners, else 0.
    table : (n + 1, n + 1, :data:`_LEVELS`, 4) int
        The corners' rows by corner, level and quadrant (-1: none).
    """
    n, k = carved.shape[0], z.shape[-1] - 1
    g = k + 1
    cells = np.argwhere(carved)
    r, c = cells[:, 0, None, None], cells[:, 1, None, None]
    ii, jj = np.meshgrid(np.arange(g), np.arange(g), indexing="ij")
    quadrant = np.full((g, g), -1)
    for q, (dr, dc) in enumerate(_QUADRANTS):
        quadrant[-dr * k, -dc * k] = q
    corner = np.where(quadrant >= 0, (r + ii // k) * (n + 1) + c + jj // k, -1)
    ci, cj, slot, q = np.nonzero(levels[..., None] <= floors4[:, :, None, :])
    table = np.full(levels.shape + (4,), -1)
    table[ci, cj, slot, q] = corner.size + np.arange(len(q))
    X, Y, Z, at, quad = (np.concatenate([np.ravel(a), b]) for a, b in zip(
        (c * k + jj, r * k + ii, z[carved], corner, np.broadcast_to(quadrant, corner.shape)),
        (cj * k, ci * k, levels[ci, cj, slot], ci * (n + 1) + cj, q)))
    side = np.zeros(len(Z), dtype=np.int64)
    on = at >= 0
    side[on] = _pinch_sides(floors4.reshape(-1, 4)[at[on]], Z[on], quad[on])
    return X, Y, Z, side, table


def _wall_faces(cells: np.ndarray, z: np.ndarray, relief, levels: np.ndarray, table: np.ndarray,
                first_row: int):
    """The walls of :func:`_direct_mesh` in its vertex rows (the floor grids', then ``table``
    (n + 1, n + 1, :data:`_LEVELS`, 4) of the corners' depths for each quadrant), or None
    (see there).

    Returns
    -------
    faces : (m, 3) int
    crossings : tuple
        Where two floors cross: weld keys (c,) int and positions (c, 3) float of vertex rows
        from ``first_row`` on (each found from both modules, alike), and the floor edges they
        cut, (u, v, row) each (c,) int.
    """
    n, k = z.shape[0], z.shape[-1] - 1
    g, t = k + 1, np.arange(k + 1)
    index = np.full((n + 2, n + 2), -1)
    index[cells[:, 0] + 1, cells[:, 1] + 1] = np.arange(len(cells))
    r, c = cells[:, 0], cells[:, 1]
    lines = levels.reshape(-1, _LEVELS), table.reshape(-1, _LEVELS, 4)
    faces, crossings = [], []
    made = first_row
    for (dr, dc), (sr, sc), (er, ec) in _SIDES:
        i, j = sr * k + er * t, sc * k + ec * t  # the module's floor grid points along the side
        own = z[r[:, None], c[:, None], i, j]
        own_rows = (np.arange(len(cells)) * g * g)[:, None] + i * g + j
        # the grid corners at its two ends, and the module's quadrant about each
        ends = [((r + a) * (n + 1) + c + b, np.full(len(r), _QUADRANTS.index((-a, -b))))
                for a, b in ((sr, sc), (sr + er, sc + ec))]
        other = index[r + dr + 1, c + dc + 1]

        bare = other < 0  # next to an uncarved module: from the top down to the floor
        if relief is not None and relief[r[bare, None], c[bare, None], i, j].any():
            return None
        faces.append(_bare_wall_faces(own[bare], own_rows[bare], [(p[bare], q[bare]) for p, q in ends], lines))

        step = ~bare
        b = other[step]
        theirs = z[(r + dr)[step, None], (c + dc)[step, None], i - dr * k, j - dc * k]
        theirs_rows = (b * g * g)[:, None] + (i - dr * k) * g + (j - dc * k)
        fine = ((c[step] * k)[:, None] + j, (r[step] * k)[:, None] + i, n * k + 1)
        walls = _step_wall_faces(own[step], own_rows[step], theirs, theirs_rows, [(p[step], q[step]) for p, q in ends],
                                 lines, fine, np.flatnonzero(step) < b, made)
        if walls is None:
            return None
        faces.append(walls[0])
        if walls[1] is not None:
            crossings.append(walls[1])
            made += len(walls[1][0])
    if not crossings:
        none = np.zeros(0, dtype=np.int64)
        return np.concatenate(faces), (none, np.zeros((0, 3)), (none, none, none))
    keys, points, u, v, rows = (np.concatenate(x) for x in zip(*crossings))
    return np.concatenate(faces), (keys, points, (u, v, rows))


def _corner_columns(lines: tuple, corner: np.ndarray, quadrant: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Vertex rows on grid corners' vertical lines from depth ``lo`` to ``hi`` (both among the
    corner's levels), for a module of ``quadrant`` there: (m, :data:`_LEVELS`) int, shallow to
    deep, and how many of them (m,) int.

    ``lines``: :func:`_corner_levels` (c, _LEVELS) and their vertex rows (c, _LEVELS, 4)."""
    levels, table = lines
    first = (levels[corner] < lo[:, None]).sum(axis=1)
    count = (levels[corner] <= hi[:, None]).sum(axis=1) - first
    slots = np.minimum(first[:, None] + np.arange(_LEVELS), _LEVELS - 1)
    return table[corner[:, None], slots, quadrant[:, None]], count


def _bare_wall_faces(floor: np.ndarray, floor_rows: np.ndarray, ends: list, lines: tuple) -> np.ndarray:
    """(m, 3) int: the walls on sides next to an uncarved module, from the top down to the
    floor (``floor`` (w, k + 1) mm, its vertex rows ``floor_rows``, straight: at the rim);
    ``ends``: each end's grid corner and quadrant (w,) int."""
    (p0, q0), (p1, q1) = ends
    top = lines[0][p0, 0]  # a corner's shallowest level is the top
    left, n_left = _corner_columns(lines, p0, q0, top, floor[:, 0])
    right, n_right = _corner_columns(lines, p1, q1, top, floor[:, -1])
    return _trapezoid_faces(left, n_left, right, n_right, floor_rows[:, 1:-1])


def _step_wall_faces(mine, mine_rows, theirs, theirs_rows, ends, lines, fine, mine_first, first_row):
    """The step walls on sides between two carved modules, from the neighbour's floor
    (``theirs`` (w, k + 1) mm, rows ``theirs_rows``) down to this module's (``mine``) where
    this one is deeper, and the vertices where the two floors cross between two points.

    Returns (faces (m, 3) int, crossings or None: as :func:`_wall_faces` returns them), or
    None where a crossing rounds onto a point of the side. ``fine``: the side points' fine
    grid columns and rows (w, k + 1) int and their row length; ``mine_first`` (w,) bool:
    this module numbered before the neighbour.
    """
    k = mine.shape[1] - 1
    diff = mine - theirs
    # each point's column: the two floors (one where they meet), the corners' levels between
    cols = np.zeros(diff.shape + (_LEVELS,), dtype=np.int64)
    cols[..., 0] = np.where(diff > 0, theirs_rows, mine_rows)
    cols[..., 1] = mine_rows
    lengths = 1 + (diff > 0)
    for end, (corner, quadrant) in zip((0, k), ends):
        cols[:, end], lengths[:, end] = _corner_columns(lines, corner, quadrant, theirs[:, end], mine[:, end])
    # each segment's two columns; where the floors cross on it, one is the crossing alone
    left, n_left = cols[:, :-1].copy(), lengths[:, :-1].copy()
    right, n_right = cols[:, 1:].copy(), lengths[:, 1:].copy()
    d0, d1 = diff[:, :-1], diff[:, 1:]
    cross = d0 * d1 < 0
    crossings = None
    if cross.any():
        found = _floor_crossings(mine, theirs, cross, fine, mine_first)
        if found is None:
            return None
        keys, points, (m, s) = found
        rows = first_row + np.arange(len(keys))
        crossings = (keys, points, mine_rows[m, s], mine_rows[m, s + 1], rows)
        # deeper before the crossing: the wall narrows down to it, else it widens from it
        narrows = d0[m, s] > 0
        right[m[narrows], s[narrows], 0], n_right[m[narrows], s[narrows]] = rows[narrows], 1
        left[m[~narrows], s[~narrows], 0], n_left[m[~narrows], s[~narrows]] = rows[~narrows], 1
    wall = cross | ((np.minimum(d0, d1) >= 0) & (np.maximum(d0, d1) > 0))
    faces = _trapezoid_faces(left[wall], n_left[wall], right[wall], n_right[wall],
                             np.zeros((int(wall.sum()), 0), dtype=np.int64))
    return faces, crossings


def _floor_crossings(mine, theirs, cross, fine, mine_first):
    """Where two floors cross on segments ``cross`` (w, k) of the sides of
    :func:`_step_wall_faces`, found alike from either module: along the floor of the module
    numbered first, from the segment's point first in the fine grid. Returns the vertices'
    weld keys (c,) int, positions (c, 3) float, and their (side, segment) (c,) int each, or
    None where a crossing rounds onto a point of the side."""
    X, Y, width = fine
    k = mine.shape[1] - 1
    m, s = np.nonzero(cross)
    flat = Y * width + X
    lo = np.where(flat[m, s] < flat[m, s + 1], s, s + 1)
    hi = 2 * s + 1 - lo
    first = mine_first[m, None]
    f, h = np.where(first, mine[m], theirs[m]), np.where(first, theirs[m], mine[m])
    rows = np.arange(len(m))
    f_lo, f_hi = f[rows, lo], f[rows, hi]
    lam = (f_lo - h[rows, lo]) / ((f_lo - h[rows, lo]) - (f_hi - h[rows, hi]))
    xy_lo, xy_hi = _grid_xy(X[m, lo], Y[m, lo], k), _grid_xy(X[m, hi], Y[m, hi], k)
    xy = xy_lo + lam[:, None] * (xy_hi - xy_lo)
    if not np.all((xy != xy_lo).any(axis=1) & (xy != xy_hi).any(axis=1)):
        return None
    # after every fine grid point's keys (_direct_mesh's), one per segment: its first point, its way
    keys = width**2 * _COPIES + np.minimum(flat[m, s], flat[m, s + 1]) * 2 + (Y[m, lo] != Y[m, hi])
    return keys, np.column_stack([xy, f_lo + lam * (f_hi - f_lo)]), (m, s)


def _pocket_tool(depths: np.ndarray, corners: np.ndarray, top: float, floors: "SlopedFloors | None" = None,
                 module_size: float = 1.0, max_depths=None, connectors: bool = True):
    """The union of :func:`_prism_tools` in their grid units: :func:`_direct_tool` and the
    connectors (without them if not ``connectors``), or where the direct tool is not built,
    the prisms united by manifold3d."""
    import manifold3d

    add = manifold3d.OpType.Add
    tool = _direct_tool(depths, corners, top, floors, module_size, max_depths)
    if tool is None:
        prisms = _prism_tools(depths, corners, top, floors, module_size, max_depths)
        return manifold3d.Manifold.batch_boolean(prisms if connectors else prisms[:int((depths > 0).sum())], add)
    extra = _connector_tools(depths, corners, top) if connectors else []
    return manifold3d.Manifold.batch_boolean([tool, *extra], add) if extra else tool


def surface_pockets(
    mesh: trimesh.Trimesh,
    placement,
    depths: np.ndarray,
    *,
    corner_depths: np.ndarray | None = None,
    floors: "SlopedFloors | None" = None,
    max_depths: np.ndarray | None = None,
    connectors: bool = True,
) -> trimesh.Trimesh:
    """Cut one prism pocket per carved module into a closed mesh, along the view direction.

    Each module with a depth > 0 becomes a tool: a prism along ``d`` over the module's
    square in the grid plane, its floor the four grid corners' surface points moved
    ``depth`` along ``d`` (so the floor follows the surface), its top well above the
    surface. The tools are built on the integer module grid (x = column, y = row, in
    modules; depth in mm), united there (as one mesh, :func:`_direct_mesh`, rather than
    by booleans of hundreds of prisms), mapped through the placement frame and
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
    connectors : bool
        Cut the connector columns at diagonal contacts (default). They are 2e-3 modules
        wide, which no ray of the simulation resolves: the depth loop leaves them out of the
        meshes it only traces (a third of the cut on a V4 code) and cuts them into the one it
        keeps; without them two pockets meeting diagonally share an edge, which a file that
        merges vertices by position (STL) turns into an edge of four faces. A mesh without
        them is not simplified either (:data:`SIMPLIFY_TOLERANCE_MM`: a file's concern, and
        0.1 s of each of the loop's cuts on the bench's bunny; its depths move by 0.5% at most).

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
    tool = _pocket_tool(depths, corners, top, floors, placement.module_size, max_depths, connectors)
    # grid units -> world: x (column) * m u, y (-row) * m v, z * d, about the grid's top-left corner
    m = placement.module_size
    u, v, d = placement.u, placement.v, placement.d
    origin = placement.center + (-n / 2.0) * m * u + (n / 2.0) * m * v
    affine = np.column_stack([m * u, m * v, d, origin])  # (3, 4)
    tool = tool.transform(affine.tolist())
    carved = body - tool
    if connectors:
        # coplanar overlapping floors leave vertices 1e-8 mm apart: collapse them, or a file in
        # float32 (STL) merges them into edges of four faces (a mesh only traced keeps them)
        carved = carved.simplify(SIMPLIFY_TOLERANCE_MM)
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
#: A wide blob's pocket (a finder's centre) is cut up to this far (modules) inside its
#: modules' outline on every side (:meth:`SlopedFloors.insets`): a 3 x 3 centre opens 2.5
#: modules wide, and the light ring around it is 1.25. Post hoc on the bench's room carves
#: (six check seeds of the 24 views of ``room``, views of 144): the bunny 127 cut on the
#: outline, 139 at 0.15, 144 at 0.25, 142 at 0.35 (0.15 *outside* it lost 13 of 96 frames);
#: the demo block 126 -> 144 and the plate 132 -> 144 at 0.25.
BLOB_INSET_MODULES = 0.25
#: ... but no further than leaves a camera ``tilt_deg`` off axis this much (modules) of the
#: opening's floor to see past the wall down to the rim (``rim tan(tilt)`` of it): narrowing a
#: deep opening hides its floor behind the wall. The plate's centres (9 mm rims, 3.6 mm wide,
#: the room panel's 10 degrees) keep 0.24 of a module and gain as above; the default profile's
#: demo block carves them to its limit (12-14 mm rims), where 0.25 lost 5 views of 144 and 30
#: frames of 576 against the outline, and this keeps the least below.
BLOB_SEEN_FLOOR_MODULES = 1.2
#: ... and never less than this (modules), however deep: a tenth of a module costs such a camera
#: 0.12 mm of floor and keeps part of the shade. Post hoc, six check seeds, on the default
#: profile's carves whose centres reach their part's limit: the demo block 125 of 144 views and
#: 522 of 576 frames against 122 and 475 on the outline, the bunny 115 / 483 against 116 / 491.
BLOB_MIN_INSET_MODULES = 0.1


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
    (:meth:`blobs`), so that its floor is one pyramid, and a blob standing alone opens
    inside its outline (:meth:`insets`).

    Parameters
    ----------
    cells : (n, n) bool
        Modules that sink to a pit of their own.
    slope : float > 0
    subdivisions : int >= 2
    inset : float >= 0, modules
        How far inside its outline a lone rectangular blob's pocket is cut at most
        (:data:`BLOB_INSET_MODULES`); 0 cuts it on the outline.
    tilt_deg : float in [0, 90), degrees
        The largest tilt off the view direction of a camera that must read the code (a
        panel's :meth:`~carve.conditions.Conditions.max_tilt_deg`): the inset leaves such a
        camera :data:`BLOB_SEEN_FLOOR_MODULES` of the opening's floor to see.
    """

    cells: np.ndarray
    slope: float = FLOOR_SLOPE
    subdivisions: int = FLOOR_SUBDIVISIONS
    inset: float = BLOB_INSET_MODULES
    tilt_deg: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.slope) and self.slope > 0):
            raise InputError(f"the floor slope must be > 0, got {self.slope!r}")
        if int(self.subdivisions) != self.subdivisions or self.subdivisions < 2:
            raise InputError(f"floor subdivisions must be an integer >= 2, got {self.subdivisions!r}")
        if not (np.isfinite(self.inset) and 0 <= self.inset < 0.5):
            raise InputError(f"the blob inset must be in [0, 0.5) modules, got {self.inset!r}")
        if not (np.isfinite(self.tilt_deg) and 0 <= self.tilt_deg < 90):
            raise InputError(f"the floors' camera tilt must be in [0, 90) degrees, got {self.tilt_deg!r}")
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
            out[mine] = windows[mine]
        for box, ex, ey in self.insets(depths, module_size):
            # narrowed, the pyramid sinks as much less, so its faces keep the slope
            r0, c0, r1, c1 = box
            out[r0:r1, c0:c1] *= min(_squeeze(box, ex, ey))
        return np.minimum(out, cap[:, :, None, None])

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
        """(n, n) float, mm, twice: the mean over each module's area of how far its floor
        sinks below its rim, and the largest sinking (0 for uncarved modules). The mean
        counts the surface an inset blob leaves uncarved (:meth:`insets`) as 0 below the
        surface, so that ``depths + mean`` is the pocket's volume over the module's area."""
        depths = np.asarray(depths, dtype=np.float64)
        rel = self.relief(depths, module_size, max_depths)
        k = int(self.subdivisions)
        t = np.full(k + 1, 1.0 / k)
        t[[0, -1]] = 0.5 / k
        mean = np.einsum("rcij,i,j->rc", rel, t, t)
        for box, ex, ey in self.insets(depths, module_size):
            # the box's pocket covers sx sy of every module of it
            r0, c0, r1, c1 = box
            sx, sy = _squeeze(box, ex, ey)
            part = depths[r0:r1, c0:c1]
            mean[r0:r1, c0:c1] = sx * sy * (part + mean[r0:r1, c0:c1]) - part
        return mean, rel.max(axis=(2, 3))

    def insets(self, depths, module_size: float) -> tuple:
        """The wide blobs (:meth:`blobs`) whose pocket opens inside their outline, each as
        ``((row0, col0, row1, col1), ex, ey)``: its box (half-open) and how far inside it the
        pocket's sides lie along the columns and along the rows (modules), those that fill a
        rectangle and have no carved module around them (a QR finder's centre), so that
        narrowing them moves no wall another pocket shares. Each side lies :attr:`inset` inside,
        or less where a camera :attr:`tilt_deg` off axis, which sees ``rim tan(tilt)`` of the
        wall (the box's deepest rim), would see less than :data:`BLOB_SEEN_FLOOR_MODULES` of the
        floor across the opening, but never less than :data:`BLOB_MIN_INSET_MODULES` (or
        ``inset``, if smaller). Empty with ``inset`` 0."""
        depths = np.asarray(depths, dtype=np.float64)
        black = depths > 0
        if self.inset <= 0:
            return ()
        m = check_module_size(module_size)
        wall = np.tan(np.radians(self.tilt_deg)) / m  # modules of wall seen per mm of rim
        blobs = self.blobs(black)
        padded = np.pad(black, 1, constant_values=False)
        boxes = []
        for label in np.unique(blobs[blobs > 0]):
            rows, cols = np.nonzero(blobs == label)
            r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
            if len(rows) != (r1 - r0) * (c1 - c0):
                continue  # not a rectangle
            if padded[r0:r1 + 2, c0:c1 + 2].sum() != len(rows):
                continue  # a carved module beside it
            seen = float(depths[r0:r1, c0:c1].max()) * wall
            least = min(BLOB_MIN_INSET_MODULES, self.inset)
            ex, ey = (float(np.clip((w - seen - BLOB_SEEN_FLOOR_MODULES) / 2.0, least, self.inset))
                      for w in (c1 - c0, r1 - r0))
            boxes.append(((int(r0), int(c0), int(r1), int(c1)), ex, ey))
        return tuple(boxes)

    def pocket_samples(self, depths, module_size: float, samples: int) -> np.ndarray:
        """(n, n, s, s) bool: the samples of the carved modules that lie over their pocket's
        opening; False for those of an inset blob's modules on the surface it leaves uncarved
        (:meth:`insets`), which the depth loop's rules do not judge. True elsewhere."""
        depths = np.asarray(depths, dtype=np.float64)
        n, s = depths.shape[0], int(samples)
        keep = np.ones((n, n, s, s), dtype=bool)
        sub = (np.arange(s, dtype=np.float64) + 0.5) / s  # as carve.placement lays them out
        for (r0, c0, r1, c1), ex, ey in self.insets(depths, module_size):
            # sample positions in modules from the box's top-left corner, down and along
            down = (np.arange(r1 - r0)[:, None] + sub[None, :])  # (rows, s)
            along = (np.arange(c1 - c0)[:, None] + sub[None, :])  # (cols, s)
            ok_r = (down > ey) & (down < (r1 - r0) - ey)
            ok_c = (along > ex) & (along < (c1 - c0) - ex)
            keep[r0:r1, c0:c1] = ok_r[:, None, :, None] & ok_c[None, :, None, :]
        return keep


def floors_for(shape: str, function_mask, tilt_deg: float = 0.0) -> SlopedFloors | None:
    """The floors of a shape name (:data:`FLOOR_SHAPES`) for a symbol, for cameras up to
    ``tilt_deg`` off axis (:attr:`SlopedFloors.tilt_deg`): None for ``flat``."""
    if shape not in FLOOR_SHAPES:
        raise InputError(f"unknown floor shape {shape!r}; use one of {', '.join(FLOOR_SHAPES)}")
    if shape == "flat":
        return None
    return SlopedFloors(cells=~np.asarray(function_mask, dtype=bool), tilt_deg=float(tilt_deg))

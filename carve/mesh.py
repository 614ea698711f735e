"""Mesh loading, the checks a mesh to carve must pass, and the trimesh <-> manifold3d bridge.

Files are read here and nowhere else in ``carve`` (the numerical core works on
meshes in memory). Units are millimetres; ``scale`` converts a file's own units.

:func:`load_mesh` refuses what cannot be a part (a file that is not of its type, a NaN
or infinite coordinate) and repairs, with a note, the two faults CAD exports often
have and that have one right repair: exact duplicate faces (dropped) and a closed mesh
wound inward (inverted). The notes are kept with the mesh (:func:`mesh_repairs`) for the
report. :func:`check_closed` names what keeps a mesh in memory from being a closed volume.
"""

from __future__ import annotations

import weakref
from pathlib import Path

import numpy as np
import trimesh

from sim.errors import MeshError
from sim.checks import check_mesh

__all__ = [
    "MESH_SUFFIXES",
    "REPAIRS_KEY",
    "load_mesh",
    "mesh_repairs",
    "UNITS_HINT_MM",
    "units_note",
    "check_closed",
    "duplicate_faces",
    "manifold_or_none",
    "to_manifold",
    "from_manifold",
]

#: File types accepted by :func:`load_mesh`.
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".3mf", ".glb", ".gltf")
#: Key of ``mesh.metadata`` under which :func:`load_mesh` keeps its repair notes.
REPAIRS_KEY = "shadowqr_repairs"
#: Largest side (mm) below and above which :func:`units_note` suspects a file not in mm: a
#: part in metres reads 1000 times too small (0.15 for a 150 mm part), one scaled twice or
#: in micrometres 1000 times too large.
UNITS_HINT_MM = (2.0, 5000.0)

# a binary STL: 80-byte header, uint32 triangle count, 50 bytes a triangle
_STL_HEADER, _STL_TRIANGLE = 84, 50
# what the message offers for a mesh that is not a closed volume
_REPAIR = (
    "repair it first: merge vertices (mesh.merge_vertices()), fill holes "
    "(trimesh.repair.fill_holes), fix winding (trimesh.repair.fix_winding, fix_normals), "
    "or in a mesh tool (e.g. Meshmixer, PrusaSlicer's repair)"
)


def load_mesh(path: str | Path, *, scale: float = 1.0, merge: bool = True, repair: bool = True) -> trimesh.Trimesh:
    """Load one triangle mesh from a file, in millimetres.

    Parameters
    ----------
    path : path to an STL, OBJ, PLY, OFF, 3MF or glTF file.
    scale : float
        Factor from the file's units to millimetres (e.g. 1000 for metres).
    merge : bool
        Merge vertices by position (OBJ files split them at UV seams).
    repair : bool
        Drop exact duplicate faces, and invert a closed mesh whose faces are wound inward
        (negative volume), each with a note in :func:`mesh_repairs`.

    Returns
    -------
    trimesh.Trimesh, mm
        ``mesh_repairs(mesh)`` says what was repaired (empty when nothing was).

    Raises
    ------
    MeshError
        The file is missing, of an unknown type, not a valid file of its type, holds no
        triangles, or has a NaN or infinite coordinate.
    """
    path = Path(path)
    if path.is_dir():
        raise MeshError(f"mesh file {str(path)!r} is a folder; give the path to a mesh file in it")
    if not path.is_file():
        raise MeshError(f"mesh file {str(path)!r} not found; give the path to an existing mesh")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(
            f"{path.name}: unknown mesh type {path.suffix!r}; use one of {', '.join(MESH_SUFFIXES)}"
        )
    if not (np.isfinite(scale) and scale > 0):
        raise MeshError(f"scale must be a positive number, got {scale!r}")
    if suffix == ".stl":
        _check_stl(path)
    try:
        # unprocessed: trimesh's processing drops NaN vertices silently, and they must be named
        # (its face normals of them would warn on the terminal)
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for broken files
        raise MeshError(f"{path.name}: not a valid {suffix[1:].upper()} file ({_why(exc)}); "
                        "check the file, or export the mesh again") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(f"{path.name}: the file holds no triangles")
    _check_finite(loaded, path.name)
    if merge:
        # by position: OBJ files split vertices at UV and normal seams
        loaded.merge_vertices(merge_tex=True, merge_norm=True)
    if scale != 1.0:
        loaded.apply_scale(scale)
    loaded.metadata[REPAIRS_KEY] = _repair(loaded) if repair else ()
    return loaded


def mesh_repairs(mesh: trimesh.Trimesh) -> tuple[str, ...]:
    """What :func:`load_mesh` repaired on ``mesh``, one sentence each (empty: nothing)."""
    return tuple(mesh.metadata.get(REPAIRS_KEY, ()))


def units_note(mesh: trimesh.Trimesh, name: str) -> str | None:
    """A note when ``mesh`` (mm) is so small or so large that its file is likely not in mm, else None.

    >>> units_note(trimesh.creation.box((0.04, 0.04, 0.01)), "part.stl")
    'part.stl is only 0.04 mm across: if the file is in metres, give --scale 1000 (inches: --scale 25.4)'
    """
    extent = float(np.max(mesh.extents)) if len(mesh.vertices) else 0.0
    small, large = UNITS_HINT_MM
    if extent < small:
        return (f"{name} is only {extent:.3g} mm across: if the file is in metres, give --scale 1000 "
                "(inches: --scale 25.4)")
    if extent > large:
        return (f"{name} is {extent / 1000:.3g} m across: if the file is not in mm, give --scale with the factor "
                "to mm (0.001 for micrometres), or leave --scale out for a file already in mm")
    return None


def _why(exc: Exception) -> str:
    """A reader's exception in words (a missing text-encoding guesser means: not text)."""
    if isinstance(exc, ImportError):
        if exc.name == "charset_normalizer":  # trimesh asks it only for bytes that are not UTF-8
            return "its bytes are not readable text"
        return f"reading it needs the Python package {exc.name!r}, which is not installed"
    return str(exc) or type(exc).__name__


def _check_stl(path: Path) -> None:
    """Refuse a file that is neither binary STL (size matching its count) nor ASCII STL."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(_STL_HEADER)
    count = int.from_bytes(head[80:84], "little") if len(head) == _STL_HEADER else None
    if count is not None and size == _STL_HEADER + _STL_TRIANGLE * count:
        return
    if head.lstrip().lower().startswith(b"solid"):
        return
    declared = (f"its {size} bytes do not match the {count} triangles its header declares"
                if count is not None else f"it has only {size} bytes")
    raise MeshError(
        f"{path.name}: not a valid STL file: not binary STL ({declared}) and not ASCII STL "
        "(text starting with 'solid'); check the file, or export the mesh again"
    )


def _check_finite(mesh: trimesh.Trimesh, name: str) -> None:
    """Refuse vertices with a NaN or infinite coordinate, naming how many and the first."""
    bad = ~np.all(np.isfinite(np.asarray(mesh.vertices)), axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        faces = int(bad[np.asarray(mesh.faces)].any(axis=1).sum())
        count = int(bad.sum())
        raise MeshError(
            f"{name}: {count} {'vertex has' if count == 1 else 'vertices have'} a NaN or infinite coordinate "
            f"(first: vertex {first} = "
            f"{tuple(float(c) for c in mesh.vertices[first])}, in {faces} triangles); fix or delete them in "
            "a mesh tool and export the mesh again"
        )


def duplicate_faces(mesh: trimesh.Trimesh) -> np.ndarray:
    """(m,) bool: faces whose three vertices an earlier face already has (in any order)."""
    faces = np.sort(np.asarray(mesh.faces), axis=1)
    first = np.zeros(len(faces), dtype=bool)
    first[trimesh.grouping.unique_rows(faces)[0]] = True
    return ~first


def _repair(mesh: trimesh.Trimesh) -> tuple[str, ...]:
    """Drop duplicate faces and invert an inward-wound closed mesh, in place; the notes."""
    notes = []
    dup = duplicate_faces(mesh)
    if dup.any():
        mesh.update_faces(~dup)
        notes.append(f"dropped {int(dup.sum())} duplicated faces (the same three vertices as another face)")
    if mesh.is_watertight and mesh.is_winding_consistent and mesh.volume < 0:
        volume = float(mesh.volume)
        mesh.invert()
        notes.append(f"the faces were wound inward (normals into the part, volume {volume:.4g} mm^3): "
                     "inverted them")
    return tuple(notes)


def check_closed(mesh: trimesh.Trimesh) -> None:
    """Refuse a mesh that is not a closed volume, naming why and offering the repair.

    Raises
    ------
    MeshError
        A NaN or infinite coordinate, duplicated faces, open or non-manifold edges,
        inconsistent winding, or no positive volume (normals pointing inward).
    """
    check_mesh(mesh)
    if not np.all(np.isfinite(np.asarray(mesh.vertices))):
        _check_finite(mesh, "the mesh")
    if not mesh.is_watertight:
        dup = int(duplicate_faces(mesh).sum())
        if dup:
            raise MeshError(
                f"the mesh has {dup} duplicated faces (the same three vertices as another face), so it is not a "
                "closed volume: drop them (carve.mesh.load_mesh does; in trimesh "
                "mesh.update_faces(mesh.unique_faces())) or repair it in a mesh tool"
            )
        _, uses = np.unique(np.asarray(mesh.edges_sorted), axis=0, return_counts=True)
        open_edges, shared = int((uses == 1).sum()), int((uses > 2).sum())
        where = f"{open_edges} open edges" if open_edges else f"{shared} edges shared by more than two faces"
        raise MeshError(f"the mesh is not a closed volume ({where}), so pockets cannot be cut: {_REPAIR}")
    if not mesh.is_winding_consistent:
        raise MeshError(f"the mesh's faces are not consistently wound: {_REPAIR}")
    if not mesh.volume > 0:
        raise MeshError(
            f"the mesh's normals point inward (volume {mesh.volume:.3g} mm^3): invert it (carve.mesh.load_mesh "
            f"does; in trimesh mesh.invert()), or {_REPAIR}"
        )


def manifold_or_none(vertices: np.ndarray, faces: np.ndarray):
    """A ``manifold3d.Manifold`` of a closed triangle mesh, or None where manifold3d refuses it.

    manifold3d 3.x refuses an open or non-manifold mesh with an empty result and a status;
    4.x raises ``ManifoldError``: both come back as None, so callers need one check.

    Parameters
    ----------
    vertices : (n, 3) float, mm (kept in float64: ``Mesh64``)
    faces : (m, 3) int, indices into ``vertices``
    """
    import manifold3d

    mesh = manifold3d.Mesh64(
        # copies: the bindings refuse read-only arrays (trimesh's cached ones are)
        vert_properties=np.array(vertices, dtype=np.float64, order="C"),
        tri_verts=np.array(faces, dtype=np.uint32, order="C"),
    )
    refused = getattr(manifold3d, "ManifoldError", None)
    try:
        m = manifold3d.Manifold(mesh)
    except Exception as exc:  # manifold3d >= 4 raises; 3.x has no ManifoldError
        if refused is not None and isinstance(exc, refused):
            return None
        raise
    if m.status() != manifold3d.Error.NoError or m.is_empty():
        return None
    return m


# the last mesh converted: one (weak reference to it, its content hash, its Manifold), replaced
# whole (one assignment, so a thread never reads one mesh's reference with another's Manifold)
# and dropped with its mesh
_LAST_MANIFOLD: list = [None]


def _forget_manifold(ref) -> None:
    entry = _LAST_MANIFOLD[0]
    if entry is not None and entry[0] is ref:
        _LAST_MANIFOLD[0] = None


def to_manifold(mesh: trimesh.Trimesh):
    """Convert a closed trimesh to a ``manifold3d.Manifold`` (float64 vertices, Mesh64).

    The last mesh's is kept while that mesh lives and its content (trimesh's hash) stays the
    same: the depth loop cuts one mesh every iteration (a Manifold is never changed in place;
    its operations make new ones).

    Raises MeshError when manifold3d refuses the mesh (open or non-manifold), whichever way
    its version refuses (:func:`manifold_or_none`).
    """
    state = hash(mesh)
    entry = _LAST_MANIFOLD[0]
    if entry is not None and entry[0]() is mesh and entry[1] == state:
        return entry[2]
    m = manifold_or_none(mesh.vertices, mesh.faces)
    if m is None:
        raise MeshError(
            "the mesh is not a closed manifold (NotManifold); repair it (close holes, "
            "remove self-intersections) before carving"
        )
    _LAST_MANIFOLD[0] = (weakref.ref(mesh, _forget_manifold), state, m)
    return m


def from_manifold(manifold) -> trimesh.Trimesh:
    """Convert a ``manifold3d.Manifold`` back to a trimesh (float64 vertices)."""
    out = manifold.to_mesh64()
    vertices = np.asarray(out.vert_properties[:, :3], dtype=np.float64)
    faces = np.asarray(out.tri_verts, dtype=np.int64)
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)

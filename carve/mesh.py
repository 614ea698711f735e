"""Mesh loading and the trimesh <-> manifold3d bridge.

Files are read here and nowhere else in ``carve`` (the numerical core works on
meshes in memory). Units are millimetres; ``scale`` converts a file's own units.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from sim.errors import MeshError

__all__ = ["MESH_SUFFIXES", "load_mesh", "manifold_or_none", "to_manifold", "from_manifold"]

#: File types accepted by :func:`load_mesh`.
MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off", ".3mf", ".glb", ".gltf")


def load_mesh(path: str | Path, *, scale: float = 1.0, merge: bool = True) -> trimesh.Trimesh:
    """Load one triangle mesh from a file, in millimetres.

    Parameters
    ----------
    path : path to an STL, OBJ, PLY, OFF, 3MF or glTF file.
    scale : float
        Factor from the file's units to millimetres (e.g. 1000 for metres).
    merge : bool
        Merge vertices by position (OBJ files split them at UV seams).

    Raises
    ------
    MeshError
        The file is missing, of an unknown type, unreadable, or holds no triangles.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"mesh file {str(path)!r} not found; give the path to an existing mesh")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(
            f"{path.name}: unknown mesh type {path.suffix!r}; use one of {', '.join(MESH_SUFFIXES)}"
        )
    if not (np.isfinite(scale) and scale > 0):
        raise MeshError(f"scale must be a positive number, got {scale!r}")
    try:
        loaded = trimesh.load(path, force="mesh", process=merge)
    except Exception as exc:  # trimesh raises many types for broken files
        raise MeshError(f"{path.name}: cannot read the mesh ({exc}); check that the file is a valid mesh") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(f"{path.name}: the file holds no triangles")
    if merge:
        # by position: OBJ files split vertices at UV and normal seams
        loaded.merge_vertices(merge_tex=True, merge_norm=True)
    if scale != 1.0:
        loaded.apply_scale(scale)
    return loaded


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


def to_manifold(mesh: trimesh.Trimesh):
    """Convert a closed trimesh to a ``manifold3d.Manifold`` (float64 vertices, Mesh64).

    Raises MeshError when manifold3d refuses the mesh (open or non-manifold), whichever way
    its version refuses (:func:`manifold_or_none`).
    """
    m = manifold_or_none(mesh.vertices, mesh.faces)
    if m is None:
        raise MeshError(
            "the mesh is not a closed manifold (NotManifold); repair it (close holes, "
            "remove self-intersections) before carving"
        )
    return m


def from_manifold(manifold) -> trimesh.Trimesh:
    """Convert a ``manifold3d.Manifold`` back to a trimesh (float64 vertices)."""
    out = manifold.to_mesh64()
    vertices = np.asarray(out.vert_properties[:, :3], dtype=np.float64)
    faces = np.asarray(out.tri_verts, dtype=np.int64)
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)

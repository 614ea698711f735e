"""Writing a carved mesh for printing: STL (binary), 3MF, PLY (binary) or OBJ, by suffix.

Files are written atomically (temp file + rename, :mod:`sim.files`), never over an
input file, and only for a closed volume unless asked otherwise: a slicer given an
open mesh guesses, and the pockets are what it would guess wrong.

3MF is written here (core specification, one object, ``unit="millimeter"``) rather
than through trimesh, whose 3MF writer needs lxml; STL, PLY and OBJ come from
trimesh's exporters.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from typing import Iterable

import numpy as np
import trimesh

from sim.files import atomic_write_bytes, check_not_input
from sim.errors import InputError, MeshError
from sim.checks import check_mesh

__all__ = ["EXPORT_SUFFIXES", "ZIP_LEVEL", "export_mesh", "mesh_bytes", "three_mf_bytes"]

#: Suffix -> format written for it.
EXPORT_SUFFIXES = {".stl": "stl", ".3mf": "3mf", ".ply": "ply", ".obj": "obj"}

_3MF_CONTENT_TYPES = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">'
    '<Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>'
    '<Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>'
    "</Types>\n"
)
_3MF_RELS = (
    '<?xml version="1.0" encoding="UTF-8"?>\n'
    '<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">'
    '<Relationship Target="/3D/3dmodel.model" Id="rel0" '
    'Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>'
    "</Relationships>\n"
)
#: Fixed zip timestamps so that the same mesh gives the same bytes.
_ZIP_DATE = (2020, 1, 1, 0, 0, 0)


#: Deflate level of a 3MF package: 1 writes the bench's bunny (53 k triangles) in 0.04 s
#: instead of 0.17 s at zlib's default 6, 17% larger (1.2 MB for 1.0).
ZIP_LEVEL = 1


def three_mf_bytes(mesh: trimesh.Trimesh, *, name: str = "shadowqr") -> bytes:
    """A 3MF package (core spec 1.x, millimetres) holding ``mesh`` as one object.

    Coordinates are written with 17 significant digits, so the float64 vertices
    read back exactly.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
    name : str
        The object's name in the file.

    Returns
    -------
    bytes
        The zip package.
    """
    check_mesh(mesh)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    vert_xml = "".join(f'<vertex x="{x!r}" y="{y!r}" z="{z!r}"/>' for x, y, z in vertices.tolist())
    tri_xml = "".join(f'<triangle v1="{a}" v2="{b}" v3="{c}"/>' for a, b, c in faces.tolist())
    safe_name = "".join(ch for ch in name if ch.isalnum() or ch in " -_.") or "shadowqr"
    model = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<model unit="millimeter" xml:lang="en-US" '
        'xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">'
        f'<resources><object id="1" name="{safe_name}" type="model"><mesh>'
        f"<vertices>{vert_xml}</vertices><triangles>{tri_xml}</triangles>"
        '</mesh></object></resources><build><item objectid="1"/></build></model>\n'
    )
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for arcname, text in (
            ("[Content_Types].xml", _3MF_CONTENT_TYPES),
            ("_rels/.rels", _3MF_RELS),
            ("3D/3dmodel.model", model),
        ):
            info = zipfile.ZipInfo(arcname, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, text.encode("utf-8"), compresslevel=ZIP_LEVEL)
    return buffer.getvalue()


def mesh_bytes(mesh: trimesh.Trimesh, file_type: str) -> bytes:
    """The file content of ``mesh`` in one of the formats of :data:`EXPORT_SUFFIXES`.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
    file_type : {'stl', '3mf', 'ply', 'obj'}
        STL and PLY are binary; OBJ is text (vertices and faces, no normals).

    Returns
    -------
    bytes
    """
    check_mesh(mesh)
    if file_type not in EXPORT_SUFFIXES.values():
        raise InputError(
            f"unknown mesh format {file_type!r}; choose one of: {', '.join(sorted(set(EXPORT_SUFFIXES.values())))}"
        )
    if file_type == "3mf":
        return three_mf_bytes(mesh)
    if file_type == "stl":
        data = trimesh.exchange.stl.export_stl(mesh)
    elif file_type == "ply":
        data = trimesh.exchange.ply.export_ply(mesh, encoding="binary", vertex_normal=False)
    else:
        data = trimesh.exchange.obj.export_obj(
            mesh, include_normals=False, include_color=False, include_texture=False, digits=17
        )
    return data.encode("utf-8") if isinstance(data, str) else bytes(data)


def export_mesh(
    mesh: trimesh.Trimesh,
    path: str | Path,
    *,
    inputs: Iterable[str | Path] = (),
    allow_open: bool = False,
) -> Path:
    """Write ``mesh`` for printing, in the format its suffix names, atomically.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm
    path : path ending in .stl, .3mf, .ply or .obj (any case).
    inputs : paths
        Files this run read; ``path`` must not be one of them.
    allow_open : bool
        Write a mesh that is not a closed volume (for inspection, not for printing).

    Returns
    -------
    Path of the written file.

    Raises
    ------
    InputError
        Unknown suffix, or ``path`` is one of ``inputs``.
    MeshError
        The mesh is not watertight, not consistently wound, or encloses no volume
        (unless ``allow_open``).
    """
    check_mesh(mesh)
    path = Path(path)
    file_type = EXPORT_SUFFIXES.get(path.suffix.lower())
    if file_type is None:
        raise InputError(
            f"{path.name}: cannot write mesh type {path.suffix!r}; name the file with one of "
            f"{', '.join(EXPORT_SUFFIXES)}"
        )
    check_not_input(path, inputs)
    if not allow_open:
        _check_closed(mesh)
    return atomic_write_bytes(path, mesh_bytes(mesh, file_type))


def _check_closed(mesh: trimesh.Trimesh) -> None:
    """Raise MeshError unless ``mesh`` is a closed, consistently wound, positive volume."""
    if not mesh.is_watertight:
        edges = trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)
        raise MeshError(
            f"the mesh is not watertight ({len(edges)} open edges): repair it (merge vertices, "
            "fill holes) before printing, or pass allow_open=True to write it as it is"
        )
    if not mesh.is_winding_consistent:
        raise MeshError(
            "the mesh's faces are not consistently wound: fix the winding "
            "(trimesh.repair.fix_winding) before printing, or pass allow_open=True"
        )
    if not mesh.volume > 0:
        raise MeshError(
            f"the mesh encloses a volume of {mesh.volume:.3g} mm^3 (its normals point inward): "
            "invert it (trimesh.repair.fix_inversion) before printing, or pass allow_open=True"
        )

"""carve.export: printable meshes by suffix, atomic, never over an input, closed only."""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
import trimesh

from carve.export import EXPORT_SUFFIXES, export_mesh, mesh_bytes
from carve.pockets import Pocket, pocketed_plate
from sim.errors import InputError, MeshError

#: STL and PLY store float32 vertices: relative volume error of a ~50 mm part.
FLOAT32_VOLUME_RTOL = 1e-5
_3MF_NS = {"m": "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"}


@pytest.fixture(scope="module")
def carved():
    pockets = [Pocket(5.0, 5.0, 2.4, 1.2, 1.5), Pocket(10.0, 8.0, 1.2, 3.6, 2.0)]
    return pocketed_plate(30.0, 20.0, 4.0, pockets)


def _load_3mf(data: bytes) -> tuple[trimesh.Trimesh, str]:
    """Read back the one object of a 3MF package (xml.etree: trimesh's reader needs lxml)."""
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        root = ET.fromstring(archive.read("3D/3dmodel.model"))
    verts = [[float(v.get(k)) for k in "xyz"] for v in root.iterfind(".//m:vertex", _3MF_NS)]
    tris = [[int(t.get(k)) for k in ("v1", "v2", "v3")] for t in root.iterfind(".//m:triangle", _3MF_NS)]
    return trimesh.Trimesh(np.array(verts), np.array(tris), process=False), root.get("unit")


@pytest.mark.parametrize("suffix", sorted(EXPORT_SUFFIXES))
def test_round_trip(tmp_path, carved, suffix):
    path = export_mesh(carved, tmp_path / f"carved{suffix.upper() if suffix == '.stl' else suffix}")
    assert path.is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temp file left
    if suffix == ".3mf":
        back, unit = _load_3mf(path.read_bytes())
        assert unit == "millimeter"
        # 17 significant digits: the float64 vertices come back exactly
        np.testing.assert_array_equal(back.vertices, carved.vertices)
        assert back.volume == pytest.approx(carved.volume, rel=1e-12)
    else:
        back = trimesh.load(path, force="mesh")
        back.merge_vertices()
        assert back.volume == pytest.approx(carved.volume, rel=FLOAT32_VOLUME_RTOL)
    assert back.is_watertight and back.is_winding_consistent
    np.testing.assert_allclose(back.bounds, carved.bounds, atol=1e-5)


def test_stl_is_binary(carved):
    data = mesh_bytes(carved, "stl")
    # binary STL: 80-byte header, uint32 count, 50 bytes a triangle
    assert len(data) == 84 + 50 * len(carved.faces)
    assert int.from_bytes(data[80:84], "little") == len(carved.faces)


def test_3mf_is_deterministic(carved):
    assert mesh_bytes(carved, "3mf") == mesh_bytes(carved, "3mf")


def test_refuses_to_overwrite_an_input(tmp_path, carved):
    src = tmp_path / "part.stl"
    export_mesh(carved, src)
    before = src.read_bytes()
    with pytest.raises(InputError, match="input"):
        export_mesh(pocketed_plate(10, 10, 2), src, inputs=[src])
    assert src.read_bytes() == before


def test_refuses_open_mesh_unless_allowed(tmp_path, carved):
    open_mesh = carved.copy()
    open_mesh.update_faces(np.arange(len(open_mesh.faces)) != 0)
    with pytest.raises(MeshError, match="not watertight"):
        export_mesh(open_mesh, tmp_path / "open.stl")
    assert not (tmp_path / "open.stl").exists()
    path = export_mesh(open_mesh, tmp_path / "open.stl", allow_open=True)
    assert len(trimesh.load(path, force="mesh").faces) == len(open_mesh.faces)


def test_refuses_inverted_mesh(tmp_path, carved):
    inverted = carved.copy()
    inverted.invert()
    with pytest.raises(MeshError, match="inward"):
        export_mesh(inverted, tmp_path / "inverted.3mf")


def test_unknown_suffix(tmp_path, carved):
    with pytest.raises(InputError, match=r"\.step"):
        export_mesh(carved, tmp_path / "part.step")
    with pytest.raises(InputError, match="format"):
        mesh_bytes(carved, "step")

"""carve.placement: defaults resolved on a mesh, the grid frame, placement.json."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from carve.placement import (
    DEFAULT_MODULE_SIZE,
    DEFAULT_QUIET_ZONE,
    DEFAULT_SAMPLES,
    MAX_SNAP_MM,
    PLACEMENT_FORMAT,
    Placement,
    closest_surface_point,
    default_up,
    placement_for,
    read_placement,
    write_placement,
)
from carve.pockets import pocketed_plate
from sim.errors import InputError, PlacementError

#: Float64 noise in frames built from unit vectors.
FRAME_TOL = 1e-12
#: How far (mm) a point on an icosphere of radius 30 (4 subdivisions) may lie inside the sphere.
SPHERE_FACET_TOL_MM = 0.05
#: Angle (cos) between the mean face normal and the true sphere normal at a point.
SPHERE_NORMAL_COS = 0.999

PLATE = (40.0, 30.0, 5.0)


@pytest.fixture(scope="module")
def plate():
    return pocketed_plate(*PLATE)


def test_defaults_on_plate_top(plate):
    p = placement_for(plate, (20.0, 15.0, 5.0))
    assert p.point == (20.0, 15.0, 5.0)
    assert p.direction == (0.0, 0.0, -1.0)
    # looking straight down: image right is +X, image up is +Y
    np.testing.assert_allclose(p.u, [1, 0, 0], atol=FRAME_TOL)
    np.testing.assert_allclose(p.v, [0, 1, 0], atol=FRAME_TOL)
    assert p.module_size == DEFAULT_MODULE_SIZE == 1.2
    assert p.quiet_zone == DEFAULT_QUIET_ZONE == 4
    assert p.samples == DEFAULT_SAMPLES == 5


def test_point_is_snapped_to_the_surface(plate):
    p = placement_for(plate, (12.0, 9.0, 6.5))
    np.testing.assert_allclose(p.point, (12.0, 9.0, 5.0), atol=FRAME_TOL)


def test_point_far_from_surface_refused(plate):
    with pytest.raises(PlacementError, match="from the surface"):
        placement_for(plate, (20.0, 15.0, 5.0 + MAX_SNAP_MM + 1.0))


def test_side_face_looks_at_the_side(plate):
    p = placement_for(plate, (40.5, 15.0, 2.5))
    np.testing.assert_allclose(p.direction, (-1.0, 0.0, 0.0), atol=FRAME_TOL)
    # a horizontal view keeps world +Z up
    np.testing.assert_allclose(p.v, (0.0, 0.0, 1.0), atol=FRAME_TOL)
    # the camera stands at +X looking back along -X: +Y is to its right
    np.testing.assert_allclose(p.u, (0.0, 1.0, 0.0), atol=FRAME_TOL)


def test_sphere_default_direction_is_minus_normal():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
    target = np.array([1.0, 2.0, 2.0]) / 3.0 * 30.0
    p = placement_for(sphere, target)
    assert np.linalg.norm(p.center - target) < SPHERE_FACET_TOL_MM
    assert float(-p.d @ (target / 30.0)) > SPHERE_NORMAL_COS


def test_frame_is_orthonormal_and_up_orthogonalised():
    p = Placement(point=(1, 2, 3), direction=(0, 1, -1), up=(0, 0, 5))
    frame = p.frame
    np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=FRAME_TOL)
    assert np.linalg.det(frame) == pytest.approx(-1.0)
    np.testing.assert_allclose(p.u, np.cross(p.d, p.v), atol=FRAME_TOL)
    assert float(p.v @ [0, 0, 1]) > 0  # up keeps its sense
    np.testing.assert_allclose(p.to_grid(p.to_world(1.5, -2.0, 0.25)), (1.5, -2.0, 0.25), atol=FRAME_TOL)


@pytest.mark.parametrize(
    "direction, up",
    [((0, 0, -1), (0, 1, 0)), ((0, 0, 1), (0, 1, 0)), ((1, 0, 0), (0, 0, 1)), ((0, 0.6, -0.8), (0, 0, 1))],
)
def test_default_up(direction, up):
    np.testing.assert_array_equal(default_up(direction), up)


def test_sample_grid_layout():
    p = Placement(point=(0, 0, 0), direction=(0, 0, -1), up=(0, 1, 0), module_size=1.0, samples=2, quiet_zone=1)
    x, y = p.sample_xy(3)
    assert x.shape == (3, 3, 2, 2)
    # module (0, 0) is the top-left module; its first sample is its top-left quarter
    assert (x[0, 0, 0, 0], y[0, 0, 0, 0]) == (-1.25, 1.25)
    assert (x[2, 2, 1, 1], y[2, 2, 1, 1]) == (1.25, -1.25)
    xq, yq = p.sample_xy(3, quiet_zone=True)
    assert xq.shape == (5, 5, 2, 2)
    np.testing.assert_array_equal(xq[1:4, 1:4], x)
    np.testing.assert_array_equal(yq[1:4, 1:4], y)
    assert p.symbol_width(3) == 5.0


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"direction": (0, 0, 0)}, "direction"),
        ({"up": (0, 0, 2)}, "up"),
        ({"point": (0, np.nan, 0)}, "point"),
        ({"module_size": 0.0}, "module_size"),
        ({"quiet_zone": -1}, "quiet_zone"),
        ({"samples": 0}, "samples"),
        ({"samples": 2.5}, "samples"),
    ],
)
def test_bad_placement_values(kwargs, field):
    args = {"point": (0, 0, 0), "direction": (0, 0, -1), "up": (0, 1, 0)} | kwargs
    with pytest.raises(PlacementError, match=field):
        Placement(**args)


def test_closest_surface_point(plate):
    closest, distance, face = closest_surface_point(plate, (-3.0, 15.0, 2.0))
    np.testing.assert_allclose(closest, (0.0, 15.0, 2.0), atol=FRAME_TOL)
    assert distance == pytest.approx(3.0)
    np.testing.assert_allclose(plate.face_normals[face], (-1, 0, 0), atol=FRAME_TOL)


# --- placement.json ---------------------------------------------------------------------


def _example() -> Placement:
    return Placement(point=(1.5, -2.0, 7.25), direction=(0.1, 0.2, -0.97), up=(0, 0, 1), module_size=0.9,
                     quiet_zone=2, samples=3)


def test_json_round_trip(tmp_path):
    p = _example()
    obj = json.loads(json.dumps(p.to_json()))
    assert obj["format"] == PLACEMENT_FORMAT and obj["schema_version"] == 1
    assert Placement.from_json(obj) == p
    path = write_placement(p, tmp_path / "out" / "placement.json")
    assert read_placement(path) == p
    assert [f.name for f in path.parent.iterdir()] == ["placement.json"]  # no temp file left


def test_write_refuses_an_input(tmp_path):
    src = tmp_path / "placement.json"
    src.write_text("precious")
    with pytest.raises(InputError, match="input"):
        write_placement(_example(), src, inputs=[src])
    assert src.read_text() == "precious"


@pytest.mark.parametrize(
    "change, field",
    [
        ({"format": "something-else"}, "format"),
        ({"schema_version": 99}, "schema_version"),
        ({"module_size_mm": "1.2"}, "module_size_mm"),
        ({"module_size_mm": -1.0}, "module_size_mm"),
        ({"point_mm": [1.0, 2.0]}, "point_mm"),
        ({"direction": [0.0, 0.0, 0.0]}, "direction"),
        ({"up": [0.1, 0.2, -0.97]}, "up"),
        ({"quiet_zone_modules": 1.5}, "quiet_zone_modules"),
        ({"samples_per_module": True}, "samples_per_module"),
        ({"colour": "red"}, "colour"),
    ],
)
def test_malformed_json_names_the_field(tmp_path, change, field):
    obj = _example().to_json() | change
    path = tmp_path / "placement.json"
    path.write_text(json.dumps(obj))
    with pytest.raises(PlacementError, match=field):
        read_placement(path)


def test_missing_field_and_bad_files(tmp_path):
    obj = _example().to_json()
    del obj["up"]
    with pytest.raises(PlacementError, match="'up'"):
        Placement.from_json(obj)
    with pytest.raises(PlacementError, match="JSON object"):
        Placement.from_json([1, 2, 3])
    bad = tmp_path / "placement.json"
    bad.write_text("{not json")
    with pytest.raises(PlacementError, match="not valid JSON"):
        read_placement(bad)
    with pytest.raises(PlacementError, match="not found"):
        read_placement(tmp_path / "absent.json")

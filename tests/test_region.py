"""carve.region.find_region and `shadowqr carve` without --at: the flattest carvable region."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from carve.placement import placement_for, read_placement
from carve.region import Region, _screen, find_region
from carve.surface import (
    MAX_STRETCH,
    MIN_USEFUL_DEPTH_MM,
    MIN_WALL_MM,
    plane_deviation,
    project_grid,
)
from protocols.cli import main
from sim.errors import PlacementError
from sim.rays import engine_for

#: Version 1 (21 modules) at 0.8 mm modules: a 23.2 mm region with its quiet zone.
MODULES = 21
MODULE_MM = 0.8
SAMPLES = 2
CANDIDATES = 150
#: Sample points of a flat face lie on a plane to float32 hit precision (mm).
FLAT_TOL_MM = 1e-3
#: Plate (mm) and the ball through one end of it.
PLATE = (80.0, 40.0, 10.0)
BALL_CENTRE = (68.0, 20.0, 5.0)
BALL_RADIUS = 12.0
#: Bunny: candidates kept few for speed; Version 4 at 1.2 mm as in the bench.
BUNNY_CANDIDATES = 200
BUNNY_MODULES = 33
BUNNY_MODULE_MM = 1.2
BUNNY_LENGTH_MM = 150.0


@pytest.fixture(scope="module")
def plate_with_ball() -> trimesh.Trimesh:
    """A 10 mm plate, 80 x 40 mm, with a ball of radius 12 mm through its right end."""
    plate = trimesh.creation.box(bounds=[(0.0, 0.0, 0.0), PLATE])
    ball = trimesh.creation.icosphere(subdivisions=3, radius=BALL_RADIUS).apply_translation(BALL_CENTRE)
    mesh = trimesh.boolean.union([plate, ball], engine="manifold")
    assert mesh.is_watertight
    return mesh


@pytest.fixture(scope="module")
def plate_region(plate_with_ball) -> Region:
    return find_region(plate_with_ball, MODULES, module_size=MODULE_MM, samples=SAMPLES,
                       n_candidates=CANDIDATES, seed=0)


def _off_the_ball(points: np.ndarray) -> bool:
    """Every point lies on the plate's top or bottom face, clear of the ball."""
    on_face = (np.abs(points[..., 2] - PLATE[2]) < FLAT_TOL_MM) | (np.abs(points[..., 2]) < FLAT_TOL_MM)
    clear = np.linalg.norm(points[..., :2] - np.array(BALL_CENTRE[:2]), axis=-1) > BALL_RADIUS
    return bool(np.all(on_face & clear))


def test_flat_part_of_a_plate_with_a_ball_is_chosen(plate_with_ball, plate_region):
    region = plate_region
    assert isinstance(region, Region)
    assert region.deviation.peak_mm < FLAT_TOL_MM
    assert abs(region.placement.direction[2]) == 1.0  # squarely at a face, not a rounded normal
    assert _off_the_ball(np.asarray(region.surface.points))
    assert region.placement.samples == SAMPLES and region.placement.module_size == MODULE_MM
    assert 0 < region.carvable <= region.candidates
    # seen from above when the top and the bottom are equally flat and thick
    assert region.placement.direction == (0.0, 0.0, -1.0)
    assert region.side == "top (+Z)" and "top (+Z)" in region.describe()


def test_chosen_region_passes_the_full_check(plate_with_ball, plate_region):
    surface = project_grid(plate_with_ball, plate_region.placement, MODULES, check=True)
    assert surface.ok
    assert plane_deviation(surface) == plate_region.deviation
    assert plate_region.max_depth_min == pytest.approx(PLATE[2] - MIN_WALL_MM, abs=FLAT_TOL_MM)


def test_describe_names_point_direction_deviation_and_bend(plate_region):
    text = plate_region.describe()
    p, d = plate_region.placement.point, plate_region.placement.direction
    assert f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})" in text
    assert f"({d[0]:.3f}, {d[1]:.3f}, {d[2]:.3f})" in text
    assert "20 degrees" in text and "peak-to-peak" in text and "module bend" in text
    assert len(text.splitlines()) == 1


def test_same_seed_same_region(plate_with_ball, plate_region):
    again = find_region(plate_with_ball, MODULES, module_size=MODULE_MM, samples=SAMPLES,
                        n_candidates=CANDIDATES, seed=0)
    assert again.placement == plate_region.placement
    assert again.candidates == plate_region.candidates and again.carvable == plate_region.carvable


@pytest.mark.parametrize("direction", [(0.0, 0.0, 1.0), (0.3, 0.0, -1.0)])
def test_fixed_direction_is_kept(plate_with_ball, direction):
    region = find_region(plate_with_ball, MODULES, module_size=MODULE_MM, samples=SAMPLES,
                         direction=direction, n_candidates=CANDIDATES, seed=0)
    unit = np.asarray(direction) / np.linalg.norm(direction)
    np.testing.assert_allclose(region.placement.direction, unit, atol=1e-12)
    assert region.fixed_direction and "along the given direction" in region.describe()
    assert _off_the_ball(np.asarray(region.surface.points))
    project_grid(plate_with_ball, region.placement, MODULES, check=True)


def test_fixed_up_vector_is_used(plate_with_ball):
    region = find_region(plate_with_ball, MODULES, module_size=MODULE_MM, samples=SAMPLES,
                         up=(1.0, 0.0, 0.0), n_candidates=CANDIDATES, seed=0)
    np.testing.assert_allclose(region.placement.up, (1.0, 0.0, 0.0), atol=1e-12)


def test_no_carvable_region_says_what_to_change():
    tiny = trimesh.creation.box(extents=(10.0, 10.0, 10.0))
    with pytest.raises(PlacementError, match="lower version") as info:
        find_region(tiny, MODULES, module_size=MODULE_MM, n_candidates=50)
    message = str(info.value)
    assert "--at" in message and "--module-size" in message and "leave the mesh" in message


def test_a_direction_nothing_faces_is_refused(plate_with_ball):
    with pytest.raises(PlacementError, match="--direction"):
        find_region(plate_with_ball, MODULES, module_size=MODULE_MM, direction=(1.0, 0.0, 0.0),
                    n_candidates=CANDIDATES)


@pytest.mark.parametrize("bad", [{"n_candidates": 0}, {"direction": (0.0, 0.0, 0.0)}, {"samples": 0},
                                 {"module_size": -1.0}])
def test_bad_arguments_are_refused(plate_with_ball, bad):
    with pytest.raises(Exception) as info:
        find_region(plate_with_ball, MODULES, **bad)
    assert type(info.value).__module__ == "sim.errors"


@pytest.fixture(scope="module")
def bunny(shared) -> trimesh.Trimesh:
    path = shared.mesh("bunny.off")
    from carve.mesh import load_mesh

    mesh = load_mesh(path)
    mesh.apply_scale(BUNNY_LENGTH_MM / float(np.ptp(mesh.bounds, axis=0).max()))
    return mesh


def _centre_ray_placement(mesh, samples):
    """The old default: the ray along -Z through the bounding-box centre, facing the surface there."""
    centre = np.asarray(mesh.bounds).mean(axis=0)
    hit = engine_for(mesh).first_hit((centre + (0.0, 0.0, 1000.0))[None], np.array([[0.0, 0.0, -1.0]]))
    return placement_for(mesh, hit.points[0], module_size=BUNNY_MODULE_MM, samples=samples)


def test_bunny_region_is_flatter_than_the_centre_ray(bunny):
    centre = project_grid(bunny, _centre_ray_placement(bunny, 5), BUNNY_MODULES, check=True)
    region = find_region(bunny, BUNNY_MODULES, module_size=BUNNY_MODULE_MM, n_candidates=BUNNY_CANDIDATES)
    assert region.deviation.peak_mm < plane_deviation(centre).peak_mm
    project_grid(bunny, region.placement, BUNNY_MODULES, check=True)


def test_screen_accepts_what_the_full_check_accepts(bunny):
    # the centre-ray region passes at 5 samples but not at 1 with the unscaled depth-jump limit
    p5 = _centre_ray_placement(bunny, 5)
    assert project_grid(bunny, _centre_ray_placement(bunny, 1), BUNNY_MODULES, check=False).problems
    screened = _screen(engine_for(bunny), np.asarray(bunny.vertices), np.array([p5.point]), np.array([p5.direction]),
                       None, modules=BUNNY_MODULES, module_size=BUNNY_MODULE_MM, quiet_zone=p5.quiet_zone,
                       screen_samples=1, jump_limit=2.0 * BUNNY_MODULE_MM * p5.samples, max_stretch=MAX_STRETCH,
                       min_wall=MIN_WALL_MM, min_depth=MIN_USEFUL_DEPTH_MM)
    assert screened.ok[0]


def test_a_candidates_screen_does_not_depend_on_its_batch(bunny, monkeypatch):
    import carve.region as region

    # the centre-ray region (it passes) turned a little every way, and random faces (most fail)
    p5 = _centre_ray_placement(bunny, 5)
    tilts = np.random.default_rng(3).normal(scale=0.15, size=(30, 3))
    turned = np.asarray(p5.direction) + tilts
    faces = np.random.default_rng(4).choice(len(bunny.faces), 30, replace=False)
    points = np.vstack([np.repeat([p5.point], 30, axis=0), bunny.triangles_center[faces]])
    dirs = np.vstack([turned / np.linalg.norm(turned, axis=1, keepdims=True), -bunny.face_normals[faces]])
    kw = dict(modules=BUNNY_MODULES, module_size=BUNNY_MODULE_MM, quiet_zone=p5.quiet_zone, screen_samples=1,
              jump_limit=2.0 * BUNNY_MODULE_MM * p5.samples, max_stretch=MAX_STRETCH, min_wall=MIN_WALL_MM,
              min_depth=MIN_USEFUL_DEPTH_MM)
    engine, hull = engine_for(bunny), np.asarray(bunny.vertices)
    monkeypatch.setattr(region, "_MIN_BATCH", 1000)  # one batch
    whole = region._screen_all(engine, hull, points, dirs, None, **kw)
    monkeypatch.setattr(region, "_MIN_BATCH", 1)
    monkeypatch.setattr(region, "_BATCH", 7)  # nine batches, side by side
    split = region._screen_all(engine, hull, points, dirs, None, **kw)
    assert whole.ok.any() and not whole.ok.all()
    for field in region._Screened.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(split, field), getattr(whole, field), err_msg=field)


def test_cli_without_at_names_the_region(plate_with_ball, tmp_path, capsys):
    mesh_path = tmp_path / "plate.stl"
    plate_with_ball.export(mesh_path)
    out = tmp_path / "out"
    code = main([
        "carve", str(mesh_path), "--data", "shadowqr", "--out", str(out), "--version", "1",
        "--module-size", str(MODULE_MM), "--samples", str(SAMPLES), "--rays", "16", "--spp", "8",
        "--uniform", "2",
    ])
    stdout = capsys.readouterr().out
    assert code in (0, 1), stdout
    report = json.loads((out / "report.json").read_text())
    chosen = report["placement_chosen"]
    assert chosen.startswith("no --at given") and chosen in stdout
    placement = read_placement(out / "placement.json")
    p = placement.point
    assert f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f})" in chosen
    assert report["plane_deviation_mm"]["peak"] < FLAT_TOL_MM


def test_cli_without_at_on_a_tiny_mesh_is_one_line(tmp_path, capsys):
    mesh_path = tmp_path / "cube.stl"
    trimesh.creation.box(extents=(5.0, 5.0, 5.0)).export(mesh_path)
    code = main(["carve", str(mesh_path), "--data", "shadowqr", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--at" in err


def test_a_flat_floor_at_the_bottom_of_a_well_loses_to_an_open_face():
    # a cup: its inner floor is as flat as its outer bottom, but sees little of the sky
    import manifold3d

    from carve.mesh import from_manifold
    from carve.region import MIN_OPENNESS

    outer = manifold3d.Manifold.cylinder(60.0, 30.0, 30.0, 128)
    inner = manifold3d.Manifold.cylinder(60.0, 26.0, 26.0, 128).translate((0.0, 0.0, 4.0))
    cup = from_manifold(outer - inner)
    region = find_region(cup, MODULES, module_size=MODULE_MM, samples=SAMPLES, n_candidates=CANDIDATES, seed=0)
    assert region.openness >= MIN_OPENNESS
    assert region.deviation.peak_mm < FLAT_TOL_MM
    assert np.allclose(region.placement.d, (0.0, 0.0, 1.0)) and region.placement.point[2] == pytest.approx(0.0)
    # the inner floor is carvable and just as flat: only its openness sends the code outside
    inside = placement_for(cup, (0.0, 0.0, 4.0), samples=SAMPLES, module_size=MODULE_MM)
    assert project_grid(cup, inside, MODULES, check=False).ok

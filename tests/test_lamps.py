"""Directional lamps in the irradiance model: analytic oracles for direct and bounced light."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from carve.pockets import Pocket, pocketed_plate
from sim.irradiance import irradiance, lamp_irradiance

#: Points on flat open faces see nothing of the mesh: direct light is exact to float rounding.
EXACT = 1e-9
#: Paths a point in the integrating-sphere check, and its tolerance (E units): Monte Carlo
#: (four standard errors of the mean over the points) plus the facets of the icosphere.
SPHERE_RAYS = 4096
SPHERE_TOL = 0.012
SPHERE_RADIUS_MM = 10.0
SPHERE_ALBEDO = 0.8
#: Elevations this far (degrees) either side of a shadow edge.
EDGE_DEG = 2.0


def _towards(elevation_deg: float, azimuth_deg: float = 0.0) -> np.ndarray:
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


@pytest.mark.parametrize("bounces", [0, None])
def test_open_plate_gets_sin_elevation(bounces):
    plate = pocketed_plate(40.0, 40.0, 5.0)
    pts = np.array([[20.0, 20.0, 5.0], [5.0, 31.0, 5.0]])
    up = np.tile([0.0, 0.0, 1.0], (2, 1))
    elevations = (15.0, 30.0, 60.0, 90.0)
    sky, lamps = lamp_irradiance(plate, pts, up, [_towards(e, 40.0) for e in elevations], albedo=0.87,
                                 bounces=bounces, n_rays=64)
    np.testing.assert_allclose(lamps, np.sin(np.radians(elevations))[:, None] * np.ones((1, 2)), atol=EXACT)
    np.testing.assert_allclose(sky, 1.0, atol=EXACT)


def test_sky_part_is_irradiance():
    plate = pocketed_plate(20.0, 20.0, 5.0, [Pocket(8.0, 8.0, 4.0, 4.0, 2.0)])
    pts = np.array([[10.0, 10.0, 3.0], [9.0, 11.0, 3.0]])
    up = np.tile([0.0, 0.0, 1.0], (2, 1))
    sky, _ = lamp_irradiance(plate, pts, up, _towards(60.0), albedo=0.87, bounces=3, n_rays=128, seed=2)
    np.testing.assert_array_equal(sky, irradiance(plate, pts, up, albedo=0.87, bounces=3, n_rays=128, seed=2))


def test_pocket_floor_shadow_edges():
    """A lamp along x over a square pocket of width w and depth t: the floor's centre is
    lit once tan(elevation) > 2 t / w, and the whole floor is dark below atan(t / w)."""
    w, t = 2.4, 1.2
    plate = pocketed_plate(20.0, 20.0, 5.0, [Pocket(10.0 - w / 2, 10.0 - w / 2, w, w, t)])
    floor = 5.0 - t
    centre = np.array([[10.0, 10.0, floor]])
    up = np.array([[0.0, 0.0, 1.0]])
    edge = math.degrees(math.atan(2 * t / w))
    _, lamps = lamp_irradiance(plate, centre, up, [_towards(edge + EDGE_DEG), _towards(edge - EDGE_DEG)],
                               albedo=0.87, bounces=0, n_rays=16)
    assert lamps[0, 0] == pytest.approx(math.sin(math.radians(edge + EDGE_DEG)), abs=EXACT)
    assert lamps[1, 0] == 0.0
    xs = np.linspace(10.0 - w / 2 + 0.01, 10.0 + w / 2 - 0.01, 25)
    across = np.column_stack([xs, np.full_like(xs, 10.0), np.full_like(xs, floor)])
    ups = np.tile([0.0, 0.0, 1.0], (len(xs), 1))
    dark = math.degrees(math.atan(t / w))
    _, lamps = lamp_irradiance(plate, across, ups, [_towards(dark - EDGE_DEG), _towards(dark + EDGE_DEG)],
                               albedo=0.87, bounces=0, n_rays=16)
    assert np.all(lamps[0] == 0.0)
    assert np.any(lamps[1] > 0.0)


def test_bounced_lamp_light_grows_with_bounces():
    w, t = 2.4, 2.4
    plate = pocketed_plate(20.0, 20.0, 5.0, [Pocket(10.0 - w / 2, 10.0 - w / 2, w, w, t)])
    centre = np.array([[10.0, 10.0, 5.0 - t]])
    up = np.array([[0.0, 0.0, 1.0]])
    values = [lamp_irradiance(plate, centre, up, _towards(35.0), albedo=0.87, bounces=b, n_rays=512)[1][0, 0]
              for b in (0, 1, 4, None)]
    assert values[0] == 0.0  # shadowed floor: no direct light
    assert 0.0 < values[1] <= values[2] <= values[3]


@pytest.mark.parametrize("roulette, paths", [(False, {}), (True, {}),
                                             (True, {"bounce_rays": SPHERE_RAYS // 2, "lamp_rays": SPHERE_RAYS // 6})],
                         ids=["full-paths", "russian-roulette", "depth-loop-windows"])
def test_integrating_sphere_lamp_through_port(roulette, paths):
    """A lamp straight above a sphere with a port: the light entering, P = k A_port (projected),
    is spread by every reflection uniformly over the sphere, so a wall point out of the beam
    gets E = rho (P / A) / (1 - rho (1 - f)), A the whole sphere's area, f the port's share.
    The same with the depth loop's Russian roulette on the bounced paths, and with its fewer
    paths going on and fewer again for the lamps (:data:`carve.depth.BOUNCE_RAY_SHARE`)."""
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=SPHERE_RADIUS_MM)
    keep = sphere.triangles_center[:, 2] < SPHERE_RADIUS_MM / 2.0
    wall = trimesh.Trimesh(sphere.vertices, sphere.faces[keep], process=False)
    f = 1.0 - wall.area / sphere.area
    # the port's area seen from the lamp: the shoelace area of the rim, projected on xy
    edges = wall.edges[trimesh.grouping.group_rows(wall.edges_sorted, require_count=1)]
    a, b = wall.vertices[edges[:, 0]], wall.vertices[edges[:, 1]]
    port = 0.5 * abs(float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1])))
    expected = SPHERE_ALBEDO * port / sphere.area / (1.0 - SPHERE_ALBEDO * (1.0 - f))
    band = np.flatnonzero(np.abs(wall.triangles_center[:, 2]) < SPHERE_RADIUS_MM / 4.0)
    faces = np.random.default_rng(3).choice(band, 12, replace=False)
    pts, nrm = wall.triangles_center[faces], -wall.face_normals[faces]
    _, lamps = lamp_irradiance(wall, pts, nrm, [0.0, 0.0, 1.0], albedo=SPHERE_ALBEDO, bounces=None,
                               n_rays=SPHERE_RAYS, roulette=roulette, **paths)
    assert float(lamps[0].mean()) == pytest.approx(expected, abs=SPHERE_TOL)


"""Sloped pocket floors (carve.pockets.SlopedFloors): geometry by properties, the lamp by an oracle."""

import numpy as np
import pytest

import carve.pockets as pockets
from carve.pockets import (
    BLOB_INSET_MODULES,
    BLOB_MIN_INSET_MODULES,
    BLOB_SEEN_FLOOR_MODULES,
    FLOOR_SLOPE,
    TOOL_CLEARANCE_MM,
    SlopedFloors,
    grid_corner_depths,
    pocketed_plate,
    relief_corners,
    surface_pockets,
)
from carve.placement import placement_for
from sim.errors import InputError
from sim.irradiance import lamp_irradiance
from sim.rays import engine_for

N = 11
M = 1.2
THICK = 12.0
MAX_D = THICK - 1.0
#: The pocket tool built as one mesh and the prisms united by booleans carve one solid.
SAME_SOLID_RTOL = 1e-9


@pytest.fixture(scope="module")
def plate():
    mesh = pocketed_plate(24, 24, THICK)
    return mesh, placement_for(mesh, (12.0, 12.0, THICK), module_size=M, samples=3)


def _depths(cells, rim):
    d = np.zeros((N, N))
    for rc in cells:
        d[rc] = rim
    return d


LONE = [(2, 2)]
GROOVE = [(5, c) for c in range(1, 10)]  # one module wide, 9 long
BLOB = [(r, c) for r in range(8, 11) for c in range(6, 9)]


def test_relief_of_a_lone_module_is_a_pyramid():
    black = np.zeros((3, 3), bool)
    black[1, 1] = True
    rel = relief_corners(black, 4, 2.0, M, reach_mm=10.0)
    pit = rel[4:9, 4:9]  # the module's 5 x 5 corners
    assert np.allclose(pit[[0, -1], :], 0.0) and np.allclose(pit[:, [0, -1]], 0.0)
    assert pit[2, 2] == pytest.approx(2.0 * M * 0.5)  # apex: slope times half a module
    assert pit[1, 2] == pytest.approx(2.0 * M * 0.25)


def test_sloped_floors_stay_watertight_and_remove_what_they_report(plate):
    mesh, pl = plate
    depths = _depths(LONE + GROOVE + BLOB + [(0, 9), (1, 10)], 0.8)  # a diagonal contact too
    func = np.zeros((N, N), bool)
    func[8:11, 6:9] = True  # the blob keeps whole (a finder centre)
    floors = SlopedFloors(cells=~func)
    max_d = np.full((N, N), MAX_D)
    carved = surface_pockets(mesh, pl, depths, floors=floors, max_depths=max_d)
    flat = surface_pockets(mesh, pl, depths)
    assert carved.is_watertight and carved.is_volume and carved.body_count == 1
    mean, most = floors.mean_relief(depths, M, max_d)
    removed = mesh.volume - carved.volume
    assert removed == pytest.approx(((depths + mean) * (depths > 0)).sum() * M * M, rel=1e-6, abs=1e-3)
    assert removed > (mesh.volume - flat.volume) * 1.5  # the floors sink well below the rims
    assert np.all(depths + most <= MAX_D + 1e-9)
    # a pit of its own: the lone module's mean sinking is a third of its apex (a pyramid)
    apex = FLOOR_SLOPE * M / 2
    assert most[2, 2] == pytest.approx(apex)
    assert mean[2, 2] == pytest.approx(apex / 3, rel=0.03)
    # the whole blob sinks deeper than a lone module: at its centre, 1.5 modules from the
    # white around it less the inset of its opening, as far as the thickness lets it
    assert most[9, 7] == pytest.approx(min(FLOOR_SLOPE * (1.5 - BLOB_INSET_MODULES) * M, MAX_D - 0.8))
    assert most[9, 7] > most[2, 2]


def test_a_pit_floor_crossing_a_blob_floor_carves_as_the_prisms_do(plate, monkeypatch):
    """A blob's floor sinks along the side it shares with a pit, whose floor stays at its rim
    there: shallower at the ends of that side, deeper in its middle, the two floors cross
    between points of the floor grid. The tool built as one mesh cuts the pocket the
    prisms united by booleans cut."""
    mesh, pl = plate
    depths = _depths([(r, c) for r in range(4, 7) for c in range(2, 5)], 0.5)
    depths[5, 5] = 1.8
    cells = np.zeros((N, N), bool)
    cells[5, 5] = True
    floors, max_d = SlopedFloors(cells=cells), np.full((N, N), MAX_D)
    corners = grid_corner_depths(mesh, pl, N)
    z = pockets._floor_grids(depths, corners, floors, M, max_d)
    shared = z[5, 4, :, -1] - z[5, 5, :, 0]  # the blob's right side, the pit's left
    assert np.any(shared[:-1] * shared[1:] < 0)
    top = float(corners.min()) - TOOL_CLEARANCE_MM
    assert pockets._direct_tool(depths, corners, top, floors, M, max_d) is not None
    carved = surface_pockets(mesh, pl, depths, floors=floors, max_depths=max_d)
    monkeypatch.setattr(pockets, "_direct_tool", lambda *args: None)  # the prisms united by manifold3d
    united = surface_pockets(mesh, pl, depths, floors=floors, max_depths=max_d)
    assert carved.is_watertight and carved.body_count == 1
    assert carved.volume == pytest.approx(united.volume, rel=SAME_SOLID_RTOL)
    assert mesh.volume - carved.volume == pytest.approx(mesh.volume - united.volume, rel=SAME_SOLID_RTOL)


def test_the_deepest_point_is_inside_the_part(plate):
    mesh, pl = plate
    depths = _depths(BLOB, 4.0)  # its pyramid (7.5 mm, inset) would reach below MAX_D
    floors = SlopedFloors(cells=np.zeros((N, N), bool))
    carved = surface_pockets(mesh, pl, depths, floors=floors, max_depths=np.full((N, N), MAX_D))
    assert carved.bounds[0, 2] == pytest.approx(0.0)  # the plate's bottom is untouched
    z = carved.vertices[:, 2]
    lowest_pocket = THICK - z[(z > 1e-6) & (z < THICK - 1e-6)].min()
    assert lowest_pocket == pytest.approx(MAX_D, abs=1e-6)


def test_a_lamp_along_a_v_groove_lights_its_faces_at_a_grazing_angle(plate):
    """Direct light on a V groove's face, the lamp along the groove: ``sin(e) cos(alpha)``
    with ``tan(alpha)`` the slope (the face normal has no component along the groove)."""
    mesh, pl = plate
    depths = _depths(GROOVE, 0.5)
    floors = SlopedFloors(cells=np.zeros((N, N), bool))
    carved = surface_pockets(mesh, pl, depths, floors=floors, max_depths=np.full((N, N), MAX_D))
    # points in the middle of the groove, a quarter module off its centre line, seen from above
    y = 12.0 + (N / 2 - 5 - 0.5) * M
    xs = 12.0 + (np.linspace(-1.0, 1.0, 9) * M)
    origins = np.column_stack([xs, np.full_like(xs, y + 0.25 * M), np.full_like(xs, THICK + 5)])
    hits = engine_for(carved).first_hit(origins, np.tile([0.0, 0.0, -1.0], (len(xs), 1)))
    assert hits.hit.all()
    normals = np.where((hits.normals @ [0, 0, -1.0])[:, None] > 0, -hits.normals, hits.normals)
    elev = np.radians(60.0)
    lamp = np.array([np.cos(elev), 0.0, np.sin(elev)])  # along the groove (x)
    _sky, lit = lamp_irradiance(carved, hits.points, normals, lamp[None], albedo=0.5, bounces=0, n_rays=16)
    alpha = np.arctan(FLOOR_SLOPE)
    np.testing.assert_allclose(lit[0], np.sin(elev) * np.cos(alpha), rtol=1e-6)
    # a flat floor there would take sin(e): the slope (5) cuts the lamp to a fifth
    assert np.sin(elev) * np.cos(alpha) < np.sin(elev) / 5


def test_bad_floors_are_refused():
    with pytest.raises(InputError, match="slope"):
        SlopedFloors(cells=np.ones((2, 2), bool), slope=0.0)
    with pytest.raises(InputError, match="subdivisions"):
        SlopedFloors(cells=np.ones((2, 2), bool), subdivisions=1)
    with pytest.raises(InputError, match="cells"):
        SlopedFloors(cells=np.ones((2, 2), bool)).relief(np.ones((3, 3)), M)


def test_cli_sloped_floors_with_the_shallowest_search_is_one_line_and_exit_2(tmp_path, capsys):
    from carve.export import export_mesh
    from protocols.cli import EXIT_BAD_INPUT, main

    plate = tmp_path / "plate.stl"
    export_mesh(pocketed_plate(40, 40, 6), plate)
    code = main(["carve", str(plate), "--data", "HI", "--out", str(tmp_path / "out"), "--at", "20,20,6",
                 "--target", "paper", "--uniform", "shallowest", "--floors", "sloped"])
    assert code == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--floors flat" in err[0]
    assert not (tmp_path / "out").exists()


def test_a_paper_carve_with_sloped_floors_reports_its_true_depth(plate, tmp_path):
    from carve.carving import carve
    from carve.settings import CarveSettings, SymbolSettings

    mesh, pl = plate
    s = CarveSettings(symbol=SymbolSettings(version=1), material="lambertian-0.87", depth=0.6, floors="sloped",
                      n_rays=8, optimize_modules=False)
    pl = placement_for(mesh, (12.0, 12.0, THICK), module_size=0.5, samples=3)
    result = carve(mesh, "HI", pl, s)
    assert result.floors == "sloped"
    rim = float(result.depths[result.carved].mean())
    assert rim == pytest.approx(0.6)
    removed_mean = result.removed_volume_mm3 / (result.carved.sum() * 0.5 * 0.5)
    assert result.mean_depth_mm == pytest.approx(removed_mean, rel=0.02)
    assert result.mean_depth_mm > rim + 0.4 and result.max_depth_mm > result.mean_depth_mm


def test_relief_is_slope_times_the_distance_to_the_nearest_uncarved_module():
    """Oracle: brute force over every uncarved module and the quiet zone around the symbol."""
    rng = np.random.default_rng(3)
    n, k, slope = 9, 2, 5.0
    black = rng.random((n, n)) < 0.8
    black[1:7, 1:7] = True  # a wide blob: corners far from any uncarved module
    got = relief_corners(black, k, slope, M, reach_mm=1e3)
    t = np.arange(n * k + 1) / k
    white = [(r, c) for r in range(-1, n + 1) for c in range(-1, n + 1)
             if not (0 <= r < n and 0 <= c < n) or not black[r, c]]
    for i, y in enumerate(t):
        for j, x in enumerate(t):
            d = min(np.hypot(max(c - x, 0.0, x - c - 1), max(r - y, 0.0, y - r - 1)) for r, c in white)
            assert got[i, j] == pytest.approx(slope * M * d, abs=1e-9)


def test_relief_kept_across_depth_changes_equals_a_fresh_search():
    """The loop changes depths, rarely the carved mask: the kept corner grids must give the
    floors that a search from scratch gives, module by module, capped by what each depth
    leaves of its maximal depth."""
    rng = np.random.default_rng(5)
    n, k = 9, 3
    cells = rng.random((n, n)) < 0.6
    floors = SlopedFloors(cells=cells, subdivisions=k)
    max_d = rng.uniform(2.0, 6.0, (n, n))
    black = rng.random((n, n)) < 0.7
    black[2:6, 2:6] = True
    for step in range(4):
        if step == 3:
            black = black.copy()
            black[0, :] = ~black[0, :]  # the mask changes: new grids
        depths = np.where(black, rng.uniform(0.2, 1.8, (n, n)), 0.0)
        got = floors.relief(depths, M, max_d)
        grids = {c: relief_corners(black, k, floors.slope, M, reach_mm=1e3, cells=c) for c in (False, True)}
        for r, c in zip(*np.nonzero(black)):
            window = grids[bool(cells[r, c])][r * k: r * k + k + 1, c * k: c * k + k + 1]
            np.testing.assert_allclose(got[r, c], np.minimum(window, max_d[r, c] - depths[r, c]), atol=1e-12)
        assert not got[~black].any()


def _hit_depths(mesh, pl, x, y):
    """Depth below the plate's top of the first hit straight down at grid-plane points (mm)."""
    origins = pl.to_world(np.asarray(x, float), np.asarray(y, float), np.full(np.shape(x), -1.0))
    hits = engine_for(mesh).first_hit(origins.reshape(-1, 3), np.broadcast_to(pl.d, (np.size(x), 3)))
    return hits.distance - 1.0


def test_a_lone_blob_opens_inside_its_outline(plate):
    """A finder centre (a 3 x 3 blob with nothing carved around it) is cut BLOB_INSET_MODULES
    inside its outline: the band along its edge is the uncarved surface, the opening inside
    it is carved, the part stays closed and removes what mean_relief reports; a blob with a
    carved neighbour keeps its outline, and inset 0 is the outline."""
    mesh, pl = plate
    depths = _depths(BLOB, 0.8)
    func = np.zeros((N, N), bool)
    func[8:11, 6:9] = True
    floors, max_d = SlopedFloors(cells=~func), np.full((N, N), MAX_D)
    assert floors.insets(depths, M) == (((8, 6, 11, 9), BLOB_INSET_MODULES, BLOB_INSET_MODULES),)
    carved = surface_pockets(mesh, pl, depths, floors=floors, max_depths=max_d)
    assert carved.is_watertight and carved.is_volume and carved.body_count == 1
    mean, _ = floors.mean_relief(depths, M, max_d)
    removed = mesh.volume - carved.volume
    assert removed == pytest.approx(((depths + mean) * (depths > 0)).sum() * M * M, rel=1e-6)
    # the blob's left edge is column 6 (x = (6 - N / 2) M); the middle row 9
    left, y = (6 - N / 2) * M, (N / 2 - 9.5) * M
    band, opening = left + 0.5 * BLOB_INSET_MODULES * M, left + 1.5 * BLOB_INSET_MODULES * M
    d_band, d_open = _hit_depths(carved, pl, [band, opening], [y, y])
    assert d_band == pytest.approx(0.0, abs=1e-4)
    assert d_open >= 0.8 - 1e-4
    outline = SlopedFloors(cells=~func, inset=0.0)
    assert outline.insets(depths, M) == ()
    whole = surface_pockets(mesh, pl, depths, floors=outline, max_depths=max_d)
    assert _hit_depths(whole, pl, [band], [y])[0] >= 0.8 - 1e-4
    assert mesh.volume - whole.volume > removed
    touched = depths.copy()
    touched[7, 5] = 0.8  # a diagonal neighbour: its wall corner is shared
    assert floors.insets(touched, M) == ()


def test_the_samples_beside_an_inset_opening_are_not_judged():
    black = _depths(BLOB + LONE, 1.0) > 0
    func = np.zeros((N, N), bool)
    func[8:11, 6:9] = True
    keep = SlopedFloors(cells=~func).pocket_samples(black * 1.0, M, 5)  # samples at 0.1, 0.3, ... of a module
    assert keep[~black].all() and keep[2, 2].all()
    # the blob's outer ring of samples (0.1 module from its edge) lies on the surface; 0.3 is inside
    assert not keep[8, 7, 0].any() and keep[8, 7, 1:].all()
    assert not keep[9, 6][:, 0].any() and keep[9, 6][:, 1:].all()
    assert keep[9, 7].all()
    assert int((~keep).sum()) == 15 * 15 - 13 * 13  # one sample deep round the blob's 15 x 15
    assert SlopedFloors(cells=~func, inset=0.0).pocket_samples(black * 1.0, M, 5).all()


def test_a_deep_opening_gives_way_to_what_a_tilted_camera_sees_of_its_floor():
    """Seen ``tilt`` off axis, a rim ``D`` deep hides ``D tan(tilt)`` of the floor behind its
    wall: the inset is no more than leaves BLOB_SEEN_FLOOR_MODULES of the 3-module opening's
    floor in view, and BLOB_MIN_INSET_MODULES once the wall hides that much of it; without a
    tilt, all of it."""
    func = np.zeros((N, N), bool)
    func[8:11, 6:9] = True
    tilted = SlopedFloors(cells=~func, tilt_deg=10.0)
    seen = np.tan(np.radians(10.0)) / M  # modules of wall a mm of rim shows
    for rim in (1.0, 6.0, 9.0, 11.0, 14.0):
        insets = tilted.insets(_depths(BLOB, rim), M)
        want = min(BLOB_INSET_MODULES, max(BLOB_MIN_INSET_MODULES, (3.0 - rim * seen - BLOB_SEEN_FLOOR_MODULES) / 2))
        assert insets == (((8, 6, 11, 9), want, want),)
    assert tilted.insets(_depths(BLOB, 6.0), M)[0][1] == BLOB_INSET_MODULES  # shallow: all of it
    assert BLOB_MIN_INSET_MODULES < tilted.insets(_depths(BLOB, 9.0), M)[0][1] < BLOB_INSET_MODULES
    assert tilted.insets(_depths(BLOB, 14.0), M)[0][1] == BLOB_MIN_INSET_MODULES
    assert SlopedFloors(cells=~func).insets(_depths(BLOB, 14.0), M)[0][1] == BLOB_INSET_MODULES
    # the box's deepest rim decides
    uneven = _depths(BLOB, 6.0)
    uneven[9, 7] = 14.0
    assert tilted.insets(uneven, M)[0][1] == BLOB_MIN_INSET_MODULES
    # an inset asked below the least is the inset
    assert SlopedFloors(cells=~func, inset=0.05, tilt_deg=10.0).insets(_depths(BLOB, 14.0), M)[0][1] == 0.05


def test_a_bad_inset_or_tilt_is_refused():
    for bad in (-0.1, 0.5, float("nan")):
        with pytest.raises(InputError, match="inset"):
            SlopedFloors(cells=np.zeros((3, 3), bool), inset=bad)
    for bad in (-1.0, 90.0, float("inf")):
        with pytest.raises(InputError, match="tilt"):
            SlopedFloors(cells=np.zeros((3, 3), bool), tilt_deg=bad)


def test_blobs_are_the_wide_runs_outside_the_cells():
    """A finder's 3 x 3 centre is one blob; its ring (one module wide), a lone module, and a
    wide run of pits (``cells``) are none."""
    from carve.qr import encode

    symbol = encode("blobs", version=2, ecc="M")
    floors = SlopedFloors(cells=~symbol.function_mask)
    labels = floors.blobs(symbol.matrix)
    n = symbol.size
    centres = [labels[r0:r0 + 3, c0:c0 + 3] for r0, c0 in ((2, 2), (2, n - 5), (n - 5, 2))]
    assert all(c.min() > 0 and np.unique(c).size == 1 for c in centres)
    assert len({int(c[0, 0]) for c in centres}) == 3
    assert int((labels > 0).sum()) == 27
    black = np.zeros((N, N), bool)
    for rc in LONE + GROOVE + BLOB:
        black[rc] = True
    pits = np.zeros((N, N), bool)
    pits[8:11, 6:9] = True
    assert not SlopedFloors(cells=pits).blobs(black)[pits].any()
    labels = SlopedFloors(cells=np.zeros((N, N), bool)).blobs(black)
    np.testing.assert_array_equal(labels > 0, _depths(BLOB, 1.0) > 0)

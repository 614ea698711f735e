"""Shortcuts of the carve loop against the full computation: same depths, same decodes.

Every shortcut that saves rays (issue 13) is checked here on small cases, a Version-1
code on a flat plate and on a spherical cap: the depths stay within ``DEPTH_RTOL`` of the
full computation's and the same decoders read the path render.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import carve.depth as depth_module
from carve.carving import carve
from carve.decoders import decode_all
from carve.placement import placement_for
from carve.pockets import Pocket, pocketed_plate
from carve.settings import CarveSettings, SymbolSettings
from protocols.report import final_render
from sim import ambient_occlusion
from sim.path import mitsuba_available
from sim.rays import engine_for, ray_tally

PAYLOAD = "shadowqr"
#: Small and quick: Version 1, 3 x 3 samples a module, 32 ray directions, 32 spp renders.
FAST = CarveSettings(symbol=SymbolSettings(version=1), n_rays=32)
SAMPLES = 3
SPP = 32
PX = 8
#: The issue's tolerance: depths of a shortcut within 3% of the full computation's.
DEPTH_RTOL = 0.03
#: Reusing the uncarved modules' samples saves at least this share of the carve's occlusion rays
#: (a V1 code is 40-50% black; module optimization casts rays of its own); with bounced light,
#: where an uncarved sample's paths escape at once and a carved one's bounce on, this share.
MIN_RAYS_SAVED = 0.2
MIN_BOUNCED_RAYS_SAVED = 0.15
#: The reuse radius tried here under the sky alone: the default's
#: (:data:`carve.depth.REUSE_RADIUS_SKY_MODULES`), 2; at 1 the depths move by up to 13%. Under lamps
#: (:data:`carve.depth.REUSE_RADIUS_MODULES`, 4) every change reaches most of a Version-1 code's
#: 21 x 21 modules.
RADIUS = depth_module.REUSE_RADIUS_SKY_MODULES
#: The depth loop's fewer bounced paths under lamps: the modules' mean irradiance, the sky's and
#: a third of a lamp's, within this RMS of all paths' (E units: each estimate's own error against
#: 1024 paths is about 0.01 a module on the bench's bunny), for at least this share of the rays saved.
MODULE_RMS_TOL = 0.01
FEWER_PATHS_SAVED = 0.3


def _plate():
    return pocketed_plate(40.0, 40.0, 8.0)


def _cap():
    return trimesh.creation.icosphere(subdivisions=5, radius=35.0)


def _carve(mesh, material: str, monkeypatch, target: str = "paper", **constants):
    """The carve of ``PAYLOAD`` on top of ``mesh`` for ``target`` with ``carve.depth``'s
    ``constants`` set, and the rays it cast."""
    from carve.settings import TargetSettings

    for name, value in constants.items():
        monkeypatch.setattr(depth_module, name, value)
    placement = placement_for(mesh, (float(mesh.centroid[0]), float(mesh.centroid[1]), float(mesh.bounds[1, 2])),
                              samples=SAMPLES)
    before = sum(ray_tally().snapshot().values())
    result = carve(mesh, PAYLOAD, placement, FAST.replace(material=material, target=TargetSettings(target)))
    return result, sum(ray_tally().snapshot().values()) - before


def _readers(result) -> set[str]:
    image, _sc, _rms = final_render(result, px_per_module=PX, spp=SPP, seed=0)
    return {name for name, r in decode_all(image.to_uint8()).items() if r.text == PAYLOAD}


def _same_carve(full, fast) -> None:
    """``fast`` carved the depths of ``full`` within ``DEPTH_RTOL``, and the same decoders read both."""
    assert fast.meets_target == full.meets_target
    assert np.array_equal(fast.carved, full.carved)
    carved = full.carved
    assert np.allclose(fast.depths[carved], full.depths[carved], rtol=DEPTH_RTOL, atol=0.0)
    readers = _readers(full)
    assert readers, "no decoder read the full computation's path render"
    assert _readers(fast) == readers


#: Each shortcut: the material it serves, the ``carve.depth`` constant that turns it off and on,
#: and the least share of the rays it must save.
SHORTCUTS = {
    # ambient occlusion: the uncarved modules' samples are traced once
    "uncarved-once": ("pla-white-measured", "REUSE_UNCARVED", False, True, MIN_RAYS_SAVED),
    # bounced light under the sky: the same, the uncarved modules' paths traced once
    "uncarved-once-bounced": ("lambertian-0.87", "REUSE_UNCARVED", False, True, MIN_BOUNCED_RAYS_SAVED),
    # bounced light: a sample is traced again when a module near it changed depth
    "near-changes": ("lambertian-0.87", "REUSE_RADIUS_SKY_MODULES", None, RADIUS, 0.0),
    # ambient occlusion: the same
    "near-changes-ao": ("pla-white-measured", "REUSE_RADIUS_SKY_MODULES", None, RADIUS, 0.0),
}


@pytest.mark.skipif(not mitsuba_available(), reason="Mitsuba 3 is not installed")
@pytest.mark.parametrize("make", [_plate, _cap], ids=["plate", "cap"])
@pytest.mark.parametrize("shortcut", list(SHORTCUTS))
def test_a_shortcut_keeps_the_depths_and_the_decodes(make, shortcut, monkeypatch):
    material, constant, off, on, saved = SHORTCUTS[shortcut]
    mesh = make()
    full, full_rays = _carve(mesh, material, monkeypatch, **{constant: off})
    fast, fast_rays = _carve(mesh, material, monkeypatch, **{constant: on})
    assert fast_rays < (1.0 - saved) * full_rays
    _same_carve(full, fast)


def test_reusable_irradiance_forgets_the_samples_near_a_changed_module():
    n, s = 9, 2
    sky = np.random.default_rng(0).random((n, n, s, s))
    lamps = np.stack([sky, 2 * sky])
    depths = np.full((n, n), 1.0)
    new = depths.copy()
    new[4, 4] = 1.5
    kept_sky, kept_lamps = depth_module.reusable_irradiance((sky, lamps), depths, new, 2)
    stale = np.zeros((n, n), bool)
    stale[2:7, 2:7] = True  # within 2 modules (chessboard) of (4, 4)
    assert np.isnan(kept_sky[stale]).all() and np.isnan(kept_lamps[:, stale]).all()
    np.testing.assert_array_equal(kept_sky[~stale], sky[~stale])
    np.testing.assert_array_equal(kept_lamps[:, ~stale], lamps[:, ~stale])
    nothing, _ = depth_module.reusable_irradiance((sky, lamps), depths, depths, 2)
    np.testing.assert_array_equal(nothing, sky)
    everything, _ = depth_module.reusable_irradiance((sky, lamps), depths, depths, None)
    assert np.isnan(everything).all()


def test_a_subset_of_samples_gets_the_values_a_full_pass_gives_it():
    # roulette draws by each sample's id, so tracing a subset changes none of its values
    from sim import irradiance

    plate = pocketed_plate(20.0, 20.0, 8.0, [Pocket(8.0, 8.0, 2.0, 2.0, 3.0)])
    xy = np.random.default_rng(1).uniform(7.5, 10.5, (40, 2))
    points = np.column_stack([xy, np.where((abs(xy - 9.0) < 1.0).all(axis=1), 5.0, 8.0)])
    normals = np.tile([0.0, 0.0, 1.0], (40, 1))
    kw = dict(albedo=0.87, n_rays=16, seed=3, roulette=True)
    full = irradiance(plate, points, normals, **kw)
    some = np.array([3, 17, 18, 39])
    np.testing.assert_array_equal(irradiance(plate, points[some], normals[some], point_ids=some, **kw), full[some])


def test_ray_tally_counts_what_the_engine_traces():
    plate = _plate()
    engine = engine_for(plate)
    points = np.array([[20.0, 20.0, 8.0], [10.0, 10.0, 8.0]])
    normals = np.array([[0.0, 0.0, 1.0]] * 2)
    before = ray_tally().snapshot()
    ambient_occlusion(plate, points, normals, n_rays=16)
    engine.first_hit(points + (0, 0, 5.0), np.array([[0.0, 0.0, -1.0]] * 2))
    after = ray_tally().snapshot()
    assert after["occluded"] - before["occluded"] == 2 * 16
    assert after["intersect"] - before["intersect"] == 2



def test_known_irradiance_of_the_wrong_shape_is_refused():
    from carve.depth import simulate_irradiance
    from carve.surface import project_grid
    from sim.errors import InputError
    from sim.material import get_material

    plate = _plate()
    surface = project_grid(plate, placement_for(plate, (20.0, 20.0, 8.0), samples=SAMPLES), 21)
    lamp = np.array([[0.0, 0.5, 0.8]])
    with pytest.raises(InputError, match="known irradiance must be"):
        simulate_irradiance(plate, surface, get_material("lambertian-0.87"), lamp, n_rays=4,
                            known=(np.zeros((21, 21, SAMPLES, SAMPLES)), np.zeros((2, 21, 21, SAMPLES, SAMPLES))))


def test_the_loops_fewer_bounced_paths_keep_the_module_means():
    """Under lamps the depth loop continues half of a sample's paths past their first hit and
    traces the lamps on a third of those (:data:`carve.depth.BOUNCE_RAY_SHARE`,
    :data:`~carve.depth.LAMP_RAY_SHARE`): on a plate of pockets 1-2.5 mm deep, every module's
    mean under the sky and under each lamp stays within ``MODULE_RMS_TOL`` of all paths' (the
    windows of successive samples cover the direction set), for a third fewer rays or more."""
    from carve.depth import simulate_irradiance
    from carve.pockets import module_pocket_plate
    from carve.surface import project_grid
    from sim.material import get_material

    n, size, q = 21, 1.2, 4
    rng = np.random.default_rng(4)
    depths = np.where(rng.random((n, n)) < 0.45, rng.uniform(1.0, 2.5, (n, n)), 0.0)
    plate = module_pocket_plate(depths, size, quiet_zone=q, thickness=6.0)
    flat = module_pocket_plate(np.zeros((n, n)), size, quiet_zone=q, thickness=6.0)
    centre = (q + n / 2) * size
    surface = project_grid(flat, placement_for(flat, (centre, centre, 6.0), module_size=size, samples=SAMPLES), n)
    lamps = [[0.5, 0.0, 0.866], [-0.35, 0.35, 0.866], [0.0, -0.97, 0.26]]
    material = get_material("lambertian-0.87")

    def traced(**shares):
        for name, value in shares.items():
            setattr(depth_module, name, value)
        before = sum(ray_tally().snapshot().values())
        sky, lamp = simulate_irradiance(plate, surface, material, lamps, n_rays=96)
        return sky.mean(axis=(-2, -1)), lamp.mean(axis=(-2, -1)), sum(ray_tally().snapshot().values()) - before

    shares = dict(BOUNCE_RAY_SHARE=depth_module.BOUNCE_RAY_SHARE, LAMP_RAY_SHARE=depth_module.LAMP_RAY_SHARE)
    try:
        fast_sky, fast_lamps, fast_rays = traced()
        all_sky, all_lamps, all_rays = traced(BOUNCE_RAY_SHARE=1, LAMP_RAY_SHARE=1)
    finally:
        for name, value in shares.items():
            setattr(depth_module, name, value)
    assert fast_rays < (1.0 - FEWER_PATHS_SAVED) * all_rays
    assert np.sqrt(np.mean((fast_sky - all_sky) ** 2)) <= MODULE_RMS_TOL
    # a lamp of the room panel is at most a third of the sky
    assert np.sqrt(np.mean((fast_lamps - all_lamps) ** 2)) / 3.0 <= MODULE_RMS_TOL


@pytest.mark.skipif(not mitsuba_available(), reason="Mitsuba 3 is not installed")
@pytest.mark.parametrize("target", ["paper", "room"])
def test_the_loop_closing_short_of_its_aim_costs_few_rays_and_little_depth(target, monkeypatch):
    """With bounced light the loop closes a bracket once its passing end passes by less than
    the loop's margin (:data:`carve.depth.CLOSE_SHORT`): on the Version-1 plate fewer rays
    (a fifth under ``room``), the mean depth within ``DEPTH_RTOL`` of the loop that creeps on,
    read by the same decoders. (Per module the two searches end apart: they are two paths to
    the target, not one computation with a shortcut. Under ``room`` the spherical cap comes out
    3.0% deeper, the bench's bunny, demo block and plate 1.2-2.1%.)"""
    mesh = _plate()
    full, full_rays = _carve(mesh, "lambertian-0.87", monkeypatch, target, CLOSE_SHORT=False)
    short, short_rays = _carve(mesh, "lambertian-0.87", monkeypatch, target, CLOSE_SHORT=True)
    assert short_rays < (0.85 if target == "room" else 1.0) * full_rays
    assert short.meets_target == full.meets_target
    assert np.array_equal(short.carved, full.carved)
    mean = short.depths[short.carved].mean()
    assert mean == pytest.approx(full.depths[full.carved].mean(), rel=DEPTH_RTOL)
    readers = _readers(full)
    assert readers and _readers(short) == readers

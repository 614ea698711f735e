"""The room target: lamps in the depth loop, decoders in the loop, confirmed on path renders."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import trimesh

from carve.carving import CAMERA_MARGIN_MODULES, carve
from carve.conditions import Conditions, DecoderRequirement, conditions_to_toml
from carve.placement import placement_for
from carve.pockets import BLOB_INSET_MODULES, floors_for
from carve.room import render_px
from carve.settings import DEFAULT_QUIET_ZONE, CarveSettings, SymbolSettings, TargetSettings
from protocols.cli import main
from protocols.report import (
    CONDITIONS_SKY_SPP,
    FRAME_SCALES,
    conditions_check,
    confirm_on_path,
    final_render,
    path_view_fields,
    straight_sky,
)
from sim.conditions import CameraModel, Lamp, Lighting, View
from sim.path import mitsuba_available

PAYLOAD = "shadowqr"
#: Small and quick: Version 1, 3 x 3 samples a module, 32 ray directions.
FAST = dict(symbol=SymbolSettings(version=1), n_rays=32, material="lambertian-0.87")
SAMPLES = 3
#: Re-carves after the path check (the CLI does none by default; two let the small code settle).
PATH_ROUNDS = 2
LAMP_60 = Lighting("lamp-60", lamps=(Lamp(60.0, 0.0, 1.0 / 3.0),))
#: The sky and one lamp at 60 degrees along the image right, a camera at 8 px a module.
PANEL = Conditions(
    name="lamp-60",
    lightings=(Lighting("sky"), LAMP_60),
    cameras=(CameraModel("cam", px_per_module=8.0, blur_sigma_px=0.5, noise_sigma=0.004),),
    views=(View(),),
    decoders=DecoderRequirement(min_count=2),
)

needs_path = pytest.mark.skipif(not mitsuba_available(), reason="the path engine needs Mitsuba 3")
#: The final render against one by Mitsuba's own ``path`` (32 spp each, blurred, denoised): mean
#: |gray| difference, Monte Carlo noise (four seeds: at most 0.006).
MEAN_GRAY_AGREEMENT = 0.012


def _plate():
    return trimesh.creation.box((40.0, 40.0, 8.0))


def _cap():
    """A 44 mm block topped by a spherical cap of radius 60 mm (about 1.3 mm of relief over the code)."""
    import manifold3d

    from carve.mesh import from_manifold

    side, thick, radius = 44.0, 12.0, 60.0
    block = manifold3d.Manifold.cube((side, side, thick + radius)).translate((-side / 2, -side / 2, 0.0))
    sphere = manifold3d.Manifold.sphere(radius, 512).translate((0.0, 0.0, thick - radius))
    return from_manifold(block ^ sphere)


def _lamp_row(result):
    rows, _photos, _misread = conditions_check(dataclasses.replace(result, conditions=PANEL), PAYLOAD, measure=False)
    return next(r for r in rows if r["lighting"] == "lamp-60")


@needs_path
@pytest.mark.parametrize("shape", [_plate, _cap], ids=["plate", "cap"])
def test_room_carve_reads_under_a_60_degree_lamp_where_paper_does_not(shape):
    mesh = shape()
    top = float(mesh.bounds[1, 2])
    placement = placement_for(mesh, (0.0, 0.0, top), module_size=1.2, samples=SAMPLES)
    paper = carve(mesh, PAYLOAD, placement, CarveSettings(target=TargetSettings("paper"), **FAST))
    room_settings = CarveSettings(target=TargetSettings("room", PANEL), **FAST)
    first = carve(mesh, PAYLOAD, placement, room_settings)

    def recarve(extra, start):
        return carve(mesh, PAYLOAD, placement, room_settings, extra_margins=extra, initial_depths=start)

    room, rows, photos, _fields = confirm_on_path(first, recarve, PAYLOAD, rounds=PATH_ROUNDS)
    assert room.mesh.is_watertight and room.mesh.body_count == 1
    # each finder's centre is one pocket at one depth (no terraces), but where the part is thinner
    blobs = floors_for("sloped", room.symbol.function_mask).blobs(room.matrix)
    depths, limit = room.depth.depths, room.depth.max_depths
    assert blobs.any()
    for b in np.unique(blobs[blobs > 0]):
        one = blobs == b
        np.testing.assert_allclose(depths[one], np.minimum(depths[one].max(), limit[one]), rtol=0, atol=1e-9)
    assert not _lamp_row(paper)["met"]
    assert all(r["met"] for r in rows), [(r["lighting"], r["decoded_by"]) for r in rows]
    # and from a little farther too: the frames of each view read as its own does
    assert all(r["frames"] == 1 + len(FRAME_SCALES) and r["frames_met"] == r["frames"] for r in rows), rows
    assert len(photos) == len(PANEL.cases())


@needs_path
def test_cli_room_carve_writes_views_and_rows(tmp_path, capsys):
    mesh = _plate()
    src = tmp_path / "plate.stl"
    mesh.export(src)
    panel = tmp_path / "panel.toml"
    # a camera between whole pixels a module: the views are rendered at 9 and resampled down
    half = dataclasses.replace(PANEL, cameras=(dataclasses.replace(PANEL.cameras[0], px_per_module=8.5),))
    panel.write_text(conditions_to_toml(half), encoding="utf-8")
    out = tmp_path / "out"
    code = main(["carve", str(src), "--data", PAYLOAD, "--out", str(out), "--at", "0,0,4", "--version", "1",
                 "--profile", "lambertian-0.87", "--samples", "3", "--rays", "32", "--spp", "32",
                 "--conditions", str(panel)])
    text = capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    assert report["target"] == "room"
    assert report["floors"] == "sloped"  # the room target's floors; the mean is the pockets' true depth
    # the three finders' centres open inside their outline (the plate is thin: by all of the inset)
    assert report["blob_inset_modules"] == [BLOB_INSET_MODULES] * 3
    assert report["mean_depth_mm"] > report["mean_rim_depth_mm"] > 0
    assert len(report["views"]) == len(PANEL.cases())
    assert {"lighting", "camera", "tilt_deg", "decoded_by", "met", "validator_margin", "wrong_modules"} <= set(report["views"][0])
    n = report["conditions"]["views_read"]
    assert f"read in {n} of {len(PANEL.cases())} views of lamp-60" in text
    frames = report["conditions"]["frames"]
    assert frames == len(PANEL.cases()) * (1 + len(FRAME_SCALES))
    assert sum(v["frames_met"] for v in report["views"]) == report["conditions"]["frames_read"] <= frames
    assert f"{report['conditions']['frames_read']} of {frames} frames" in text
    assert (out / "views.png").is_file()
    assert code == (0 if n == len(PANEL.cases()) else 1)
    # the final render is the check's straight view under the sky (9 px a module, finer than the
    # 8 asked for, and its samples): not traced again
    side = (21 + 2 * DEFAULT_QUIET_ZONE) * 9 + 2 * round(CAMERA_MARGIN_MODULES * 9)
    assert report["render"]["pixels"] == [side, side] and report["render"]["spp"] == CONDITIONS_SKY_SPP


def test_a_carve_confirmed_on_path_renders_may_leave_out_its_predicted_views():
    mesh = _plate()
    placement = placement_for(mesh, (0.0, 0.0, 4.0), module_size=1.2, samples=SAMPLES)
    settings = CarveSettings(target=TargetSettings("room", PANEL), **FAST)
    full = carve(mesh, PAYLOAD, placement, settings)
    lean = carve(mesh, PAYLOAD, placement, settings, predicted_views=False)
    assert len(full.predicted_reads) == len(PANEL.cases()) and "decode_loop" in full.timings_s
    assert lean.predicted_reads == () and "decode_loop" not in lean.timings_s
    # the same carve: the reads decide nothing (carve.room.DECODE_ROUNDS is 0)
    np.testing.assert_array_equal(lean.depths, full.depths)
    assert lean.meets_target == full.depth.meets_target


@needs_path
def test_the_final_render_is_the_checks_straight_view_and_reads_as_mitsubas_own():
    """:func:`protocols.report.final_render` given the conditions check's straight view under the sky
    renders nothing more and makes the very image it traces itself with that camera, samples and
    seed (sim.path.path_light_fields); that image reads as a render by Mitsuba's own ``path``
    integrator does, within the noise of both: the same symbol contrast, the same decoders."""
    from carve.decoders import decode_all
    from sim.render import render

    mesh = _plate()
    placement = placement_for(mesh, (0.0, 0.0, 4.0), module_size=1.2, samples=SAMPLES)
    result = carve(mesh, PAYLOAD, placement, CarveSettings(target=TargetSettings("room", PANEL), **FAST))
    fields = path_view_fields(result, seed=3)
    px = render_px(PANEL.max_px_per_module)
    given, sc_given, rms_given = final_render(result, px_per_module=px, spp=CONDITIONS_SKY_SPP, seed=3,
                                              traced=straight_sky(fields))
    own, sc_own, rms_own = final_render(result, px_per_module=px, spp=CONDITIONS_SKY_SPP, seed=3)
    np.testing.assert_array_equal(given.gray, own.gray)
    assert (sc_given, rms_given) == (sc_own, rms_own) and given.settings == own.settings
    mitsuba = render(result.mesh, own.camera, engine="path", material=result.material, spp=CONDITIONS_SKY_SPP,
                     seed=3, blur_sigma_px=own.settings["blur_sigma_px"], denoise_px=own.settings["denoise_px"])
    assert mitsuba.settings == own.settings
    assert np.abs(own.gray - mitsuba.gray).mean() < MEAN_GRAY_AGREEMENT

    def readers(image):
        return {name for name, r in decode_all(image.to_uint8()).items() if r.text == PAYLOAD}

    assert readers(own) == readers(mitsuba) and readers(own)
    # a trace of another camera is refused
    with pytest.raises(ValueError, match="camera"):
        final_render(result, px_per_module=px + 1, spp=CONDITIONS_SKY_SPP, seed=3, traced=straight_sky(fields))
    # a panel without a straight view has none to give
    tilted = dataclasses.replace(PANEL, views=(View(10.0, 45.0),))
    assert straight_sky(path_view_fields(dataclasses.replace(result, conditions=tilted), sky_spp=4,
                                         lamp_spp=1)) is None


def test_conditions_only_with_the_room_target(tmp_path, capsys):
    src = tmp_path / "plate.stl"
    _plate().export(src)
    code = main(["carve", str(src), "--data", PAYLOAD, "--out", str(tmp_path / "o"), "--target", "paper",
                 "--conditions", "room"])
    assert code == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_worst_check_holds_only_where_every_check_holds():
    from carve.targets import evaluate_target, worst_check

    rng = np.random.default_rng(0)
    matrix = rng.random((5, 5)) < 0.5
    func = np.zeros((5, 5), bool)
    gray = np.where(matrix[:, :, None, None], 0.2, 0.85) * np.ones((5, 5, 3, 3))
    lit = gray.copy()
    row, col = np.argwhere(matrix)[0]
    lit[row, col] = 0.7  # one black module washed out under a lamp
    checks = [evaluate_target(g, matrix, func, "room") for g in (gray, lit)]
    worst = worst_check(checks)
    assert checks[0].meets and not checks[1].meets and not worst.meets
    assert not worst.module_ok[row, col] and worst.module_means[row, col] == checks[1].module_means[row, col]
    assert worst.sc == min(c.sc for c in checks)
    # a margin asked for below the goal tightens the rule
    offset = np.zeros((5, 5))
    offset[matrix] = 1.0
    assert not evaluate_target(gray, matrix, func, "room", goal_offset=offset).meets


def test_predicted_views_trace_only_the_vertical_walls_of_sloped_pockets():
    """Sloped floors are a height field over the grid: a camera reads their gray from the samples;
    only the prisms' vertical walls, which a tilted camera sees, have their light traced."""
    from carve.pockets import FLOOR_SLOPE, floors_for, surface_pockets
    from carve.qr import encode
    from carve.room import WALL_COS, view_fields
    from carve.surface import project_grid
    from sim.material import get_material

    mesh = _plate()
    symbol = encode(PAYLOAD, version=1)
    placement = placement_for(mesh, (0.0, 0.0, 4.0), module_size=1.2, samples=SAMPLES)
    surface = project_grid(mesh, placement, symbol.size)
    depths = np.where(symbol.matrix, 0.6, 0.0)
    carved = surface_pockets(mesh, placement, depths, floors=floors_for("sloped", symbol.function_mask))
    material = get_material("lambertian-0.87")
    kw = dict(n_rays=4, seed=0)
    straight = view_fields(carved, placement, symbol.size, SAMPLES, 6, View(), material, np.zeros((0, 3)), **kw)
    tilted = view_fields(carved, placement, symbol.size, SAMPLES, 6, View(10.0, 45.0), material, np.zeros((0, 3)), **kw)
    assert straight.hit.any() and not straight.wall.any()
    assert tilted.wall.any() and tilted.wall.mean() < 0.1
    # a floor's face (FLOOR_SLOPE) is no wall
    assert len(tilted.wall_sky) == int(tilted.wall.sum()) and WALL_COS < np.cos(np.arctan(FLOOR_SLOPE))


def test_the_advice_follows_what_the_failing_views_share():
    """Views that fail only off axis are the code's bend (a smaller code, a flatter region); one
    that fails straight on under a lamp is the lamp's (fewer or lower lamps, deeper pockets)."""
    from carve.surface import PlaneDeviation
    from protocols.commands.carve import views_advice

    def row(lighting, tilt, met):
        return {"lighting": lighting, "camera": "raw", "tilt_deg": tilt, "met": met}

    curved = PlaneDeviation(rms_mm=0.9, peak_mm=3.5, module_size=1.2)  # 0.5 modules at 10 degrees
    tilted = views_advice([row("sky", 0.0, True), row("sky", 10.0, False), row("lamp-60-0", 10.0, False)], curved)
    assert "every failing view is off axis" in tilted and "bends 0.5 modules seen 10 degrees" in tilted
    assert "a smaller code" in tilted and "a flatter region" in tilted and "lamps" in tilted
    straight = views_advice([row("lamp-75-0", 0.0, False), row("sky", 10.0, True)], curved)
    assert "off axis" not in straight and "fewer or lower lamps" in straight and "thicker region" in straight
    # under the sky alone no lamp is to blame
    assert "lamps" not in views_advice([row("sky", 10.0, False)], curved)

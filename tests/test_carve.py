"""carve.carving and `shadowqr carve`: the whole chain, ending with real decodes of path renders."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from carve.carving import (
    CAMERA_MARGIN_MODULES,
    camera_along,
    carve,
    check_closed,
    plane_deviation,
    printed_image,
)
from carve.mesh import load_mesh
from carve.placement import placement_for, read_placement
from carve.pockets import pocketed_plate
from carve.settings import CarveSettings, SymbolSettings
from carve.surface import project_grid
from sim.denoise import PATH_DENOISE_PX
from sim.path import mitsuba_variant
from protocols.cli import main
from carve.decoders import decode_all
from protocols.report import final_render
from sim.errors import MeshError, PayloadError, PlacementError

PAYLOAD = "shadowqr"
#: Small and quick: Version 1, 3 x 3 samples a module, 32 ray directions, 32 spp renders.
FAST = CarveSettings(symbol=SymbolSettings(version=1), n_rays=32)
SAMPLES = 3
SPP = 32
PX = 8
#: Removed volume against the sum of module area x depth on a plate (hair-thin connectors
#: join pockets that meet only diagonally).
VOLUME_RTOL = 1e-5
#: A flat plate's sample points lie on a plane to float32 hit precision (mm).
FLAT_TOL_MM = 1e-3
#: Printed control: share of symbol pixels whose ink disagrees with the module matrix
#: (pixels straddling a module edge).
PRINTED_EDGE_SHARE = 0.25
#: A faceted sphere against the exact cap's peak-to-peak departure from a plane.
CAP_RTOL = 0.05
OUTPUTS = ("carved.stl", "carved.3mf", "placement.json", "report.json", "simulated.png", "render.png")
REPORT_FIELDS = (
    "schema_version", "payload", "version", "ecc", "mask", "module_size_mm", "profile", "target",
    "flipped_modules", "mean_depth_mm", "mean_depth_code_mm", "max_depth_mm", "removed_volume_mm3",
    "sc_simulated", "sc_path", "grade_simulated", "meets_target", "decoded_by", "timings_s",
)


def _readers(result, spp=SPP):
    image, sc_path, rms = final_render(result, px_per_module=PX, spp=spp, seed=0)
    decoded = decode_all(image.to_uint8())
    return [name for name, r in decoded.items() if r.text == PAYLOAD], sc_path, rms


@pytest.fixture
def plate_file(tmp_path):
    path = tmp_path / "plate.stl"
    pocketed_plate(40.0, 40.0, 8.0).export(path)
    return path


def test_flat_plate_cli_writes_everything_and_decodes(plate_file, tmp_path, capsys):
    before = plate_file.read_bytes()
    out = tmp_path / "out"
    code = main([
        "carve", str(plate_file), "--data", PAYLOAD, "--out", str(out), "--version", "1",
        "--profile", "lambertian-0.87", "--target", "iso-c", "--samples", str(SAMPLES), "--rays", "32",
        "--spp", str(SPP),
    ])
    stdout = capsys.readouterr().out
    assert code == 0, stdout
    assert "top (+Z)" in stdout  # without --at it says where the code went
    assert all((out / name).is_file() for name in OUTPUTS)
    assert plate_file.read_bytes() == before
    report = json.loads((out / "report.json").read_text())
    assert all(key in report for key in REPORT_FIELDS)
    assert report["meets_target"] and any(report["decoded_by"].values())
    assert report["payload"] == PAYLOAD and report["version"] == 1 and report["target"] == "iso-c"
    # how render.png was made: its Monte Carlo noise smoothed within each surface
    assert report["render"]["engine"] == "path" and report["render"]["denoise_px"] == PATH_DENOISE_PX > 0
    assert report["render"]["mitsuba_variant"] == mitsuba_variant()
    carved = load_mesh(out / "carved.stl")
    assert carved.is_watertight and carved.body_count == 1
    mesh_in = load_mesh(plate_file)
    assert mesh_in.volume - carved.volume == pytest.approx(report["removed_volume_mm3"], rel=1e-6)
    assert read_placement(out / "placement.json").direction == (0.0, 0.0, -1.0)
    assert report["mean_depth_code_mm"] < report["mean_depth_mm"] <= report["max_depth_mm"]
    assert report["plane_deviation_mm"]["peak"] < FLAT_TOL_MM


def test_plate_removed_volume_is_the_pockets():
    plate = pocketed_plate(40.0, 40.0, 8.0)
    placement = placement_for(plate, (20.0, 20.0, 8.0), samples=SAMPLES)
    result = carve(plate, PAYLOAD, placement, FAST.replace(material="lambertian-0.87", depth=2.0))
    expected = float((result.depths * placement.module_size**2).sum())
    assert result.removed_volume_mm3 == pytest.approx(expected, rel=VOLUME_RTOL)
    assert np.all(result.depths[result.matrix] == 2.0)


def _sphere():
    return trimesh.creation.icosphere(subdivisions=5, radius=35.0)


def _cylinder():
    mesh = trimesh.creation.cylinder(radius=30.0, height=60.0, sections=256)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0)))
    return mesh


@pytest.mark.parametrize("make", [_sphere, _cylinder], ids=["sphere", "cylinder"])
def test_curved_caps_carve_and_decode(make):
    mesh = make()
    placement = placement_for(mesh, (0.0, 0.0, float(mesh.bounds[1, 2])), samples=SAMPLES)
    result = carve(mesh, PAYLOAD, placement, FAST.replace(material="lambertian-0.87"))
    assert result.meets_target
    assert result.mesh.is_watertight and result.mesh.body_count == 1
    readers, _sc, _rms = _readers(result)
    assert readers, "no decoder read the path render"


def test_thin_shell_gets_shallower_pockets_and_says_so():
    # an upturned cup: the top wall is 4 mm thick, so pockets may go 3 mm deep (1 mm wall);
    # a few finder modules would need more: the result says so, and still decodes
    import manifold3d

    from carve.mesh import from_manifold

    wall = 4.0
    outer = manifold3d.Manifold.cube((44.0, 44.0, 20.0))
    inner = manifold3d.Manifold.cube((44.0 - 2 * wall, 44.0 - 2 * wall, 20.0)).translate((wall, wall, -wall))
    shell = from_manifold(outer - inner)
    placement = placement_for(shell, (22.0, 22.0, 20.0), samples=SAMPLES)
    result = carve(shell, PAYLOAD, placement, FAST.replace(material="lambertian-0.87"))
    assert np.all(result.depths <= wall - 1.0 + 1e-9)
    assert not result.meets_target and result.depth.at_max.any()
    assert any("thicker region" in line for line in result.advice())
    assert result.mesh.is_watertight and result.mesh.body_count == 1
    readers, _sc, _rms = _readers(result)
    assert readers, "no decoder read the path render"


def test_uniform_too_shallow_is_written_and_exits_1(plate_file, tmp_path, capsys):
    out = tmp_path / "shallow"
    code = main([
        "carve", str(plate_file), "--data", PAYLOAD, "--out", str(out), "--version", "1",
        "--at", "20,20,8", "--uniform", "0.4", "--samples", str(SAMPLES), "--rays", "16", "--spp", "4",
    ])
    captured = capsys.readouterr()
    assert code == 1
    assert "not met" in captured.err
    report = json.loads((out / "report.json").read_text())
    assert report["meets_target"] is False and report["uniform_mm"] == 0.4 and report["advice"]


def test_uniform_shallowest_searches_the_depth(plate_file, tmp_path, capsys):
    out = tmp_path / "shallowest"
    code = main([
        "carve", str(plate_file), "--data", PAYLOAD, "--out", str(out), "--version", "1", "--profile",
        "lambertian-0.87", "--at", "20,20,8", "--uniform", "shallowest", "--samples", str(SAMPLES),
        "--rays", "16", "--spp", "16",
    ])
    capsys.readouterr()
    report = json.loads((out / "report.json").read_text())
    assert report["meets_target"] is True and report["method"] == "uniform"
    assert 0.2 < report["uniform_mm"] == pytest.approx(report["max_depth_mm"])
    assert report["mean_depth_mm"] == pytest.approx(report["uniform_mm"])
    assert code in (0, 1) and (code == 0) == any(report["decoded_by"].values())


def test_uniform_word_other_than_shallowest_is_one_line(plate_file, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["carve", str(plate_file), "--data", PAYLOAD, "--out", str(tmp_path / "x"), "--uniform", "deep"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "shallowest" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_tilt_check_reports_each_azimuth_beside_the_ink_control(plate_file, tmp_path, capsys):
    out = tmp_path / "tilted"
    code = main([
        "carve", str(plate_file), "--data", PAYLOAD, "--out", str(out), "--version", "1", "--profile",
        "lambertian-0.87", "--at", "20,20,8", "--samples", str(SAMPLES), "--rays", "16", "--spp", "16",
        "--tilt-check", "20", "--target", "paper",
    ])
    printed = capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    views = report["tilt_check"]
    assert [v["azimuth_deg"] for v in views] == [0.0, 90.0, 180.0, 270.0]
    assert all(v["tilt_deg"] == 20.0 for v in views)
    # a flat plate seen 20 degrees off: the ink control reads every way
    assert all(v["printed_decoded_by"]["zxing-cpp"] for v in views)
    assert all(set(v["decoded_by"]) == set(report["decoded_by"]) for v in views)
    assert "seen 20 deg off axis" in printed and "tilt_check" in report["timings_s"]
    assert code in (0, 1)


@pytest.mark.parametrize("bad", ["0", "75", "steep"])
def test_tilt_check_out_of_range_is_one_line(plate_file, tmp_path, capsys, bad):
    with pytest.raises(SystemExit) as exit_info:
        main(["carve", str(plate_file), "--data", PAYLOAD, "--out", str(tmp_path / "x"), "--tilt-check", bad])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "tilt" in err and len(err.strip().splitlines()) == 1


def test_open_mesh_is_refused(shared, tmp_path, capsys):
    bunny = shared.mesh("stanford-bunny.obj")
    mesh = load_mesh(bunny)
    if mesh.is_watertight:
        pytest.skip("this copy of the bunny is closed")
    with pytest.raises(MeshError, match="merge vertices"):
        check_closed(mesh)
    code = main(["carve", str(bunny), "--data", PAYLOAD, "--out", str(tmp_path / "b"), "--scale", "1000"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "repair" in err


def test_region_off_the_mesh_payload_too_long_and_too_thin():
    plate = pocketed_plate(40.0, 40.0, 8.0)
    with pytest.raises(PlacementError, match="leaves the mesh"):
        carve(plate, PAYLOAD, placement_for(plate, (5.0, 5.0, 8.0), samples=SAMPLES), FAST)
    with pytest.raises(PayloadError):
        carve(plate, "x" * 40, placement_for(plate, (20.0, 20.0, 8.0), samples=SAMPLES), FAST)
    thin = pocketed_plate(40.0, 40.0, 1.4)
    with pytest.raises(PlacementError, match="too thin"):
        carve(thin, PAYLOAD, placement_for(thin, (20.0, 20.0, 1.4), samples=SAMPLES), FAST)


def test_output_over_the_input_is_refused(tmp_path, capsys):
    mesh_path = tmp_path / "carved.stl"
    pocketed_plate(40.0, 40.0, 8.0).export(mesh_path)
    before = mesh_path.read_bytes()
    code = main(["carve", str(mesh_path), "--data", PAYLOAD, "--out", str(tmp_path)])
    assert code == 2 and "input" in capsys.readouterr().err
    assert mesh_path.read_bytes() == before


def test_plane_deviation_of_a_plate_and_a_sphere_cap():
    plate = pocketed_plate(40.0, 40.0, 8.0)
    flat = plane_deviation(project_grid(plate, placement_for(plate, (20.0, 20.0, 8.0), samples=SAMPLES), 21))
    assert flat.peak_mm < FLAT_TOL_MM and flat.bend_modules(20.0) < FLAT_TOL_MM
    radius = 35.0
    sphere = _sphere()
    placement = placement_for(sphere, (0.0, 0.0, float(sphere.bounds[1, 2])), samples=SAMPLES)
    dev = plane_deviation(project_grid(sphere, placement, 21))
    # the best plane of a symmetric cap is level: corner sample minus centre sample
    half = (21 / 2 - 0.5 / SAMPLES) * placement.module_size
    expected = radius - np.sqrt(radius**2 - 2 * half**2)
    assert dev.peak_mm == pytest.approx(expected, rel=CAP_RTOL)
    assert dev.bend_modules(20.0) == pytest.approx(dev.peak_mm * np.sin(np.radians(20.0)) / 1.2)


def test_render_camera_keeps_module_edges_off_the_pixel_blocks():
    # 8 px modules on multiples of 8 px defeat zxing-cpp's 8 x 8 block binarizer
    plate = pocketed_plate(40.0, 40.0, 8.0)
    placement = placement_for(plate, (20.0, 20.0, 8.0), samples=SAMPLES)
    result = carve(plate, PAYLOAD, placement, FAST.replace(material="lambertian-0.87", depth=1.0))
    camera, (x0, y0) = camera_along(result, px_per_module=PX)
    n, q = result.symbol.size, placement.quiet_zone
    margin = CAMERA_MARGIN_MODULES * PX
    assert x0 == y0 == q * PX + margin and x0 % 8 != 0
    assert camera.shape == ((n + 2 * q) * PX + 2 * margin,) * 2


def test_printed_control_is_the_matrix_and_reads_tilted_on_a_plate():
    plate = pocketed_plate(40.0, 40.0, 8.0)
    placement = placement_for(plate, (20.0, 20.0, 8.0), samples=SAMPLES)
    result = carve(plate, PAYLOAD, placement, FAST.replace(material="lambertian-0.87", depth=1.0))
    n = result.symbol.size
    camera, (x0, y0) = camera_along(result, px_per_module=PX)
    image = printed_image(plate, result, camera, supersample=1)
    white = float(result.material.gray(1.0))
    symbol = image[int(y0):int(y0) + n * PX, int(x0):int(x0) + n * PX]
    # every pixel is ink or white, and the ink is the carved matrix, module for module
    assert np.all(np.isclose(image, 0.0) | np.isclose(image, white))
    ink = np.kron(result.matrix, np.ones((PX, PX), dtype=bool))
    assert np.mean(np.isclose(symbol, 0.0) != ink) < PRINTED_EDGE_SHARE / PX
    from sim.color import to_uint8_srgb

    for tilt, azimuth in ((0.0, 0.0), (20.0, 0.0), (20.0, 90.0)):
        camera, _ = camera_along(result, px_per_module=PX, tilt_deg=tilt, azimuth_deg=azimuth)
        decoded = decode_all(to_uint8_srgb(printed_image(plate, result, camera)))
        assert decoded["zxing-cpp"].text == PAYLOAD, (tilt, azimuth)


def test_printed_control_on_a_cap_bends_with_the_relief():
    sphere = _sphere()
    placement = placement_for(sphere, (0.0, 0.0, float(sphere.bounds[1, 2])), samples=SAMPLES)
    cap = carve(sphere, PAYLOAD, placement, FAST.replace(material="lambertian-0.87", depth=1.0))
    plate = pocketed_plate(40.0, 40.0, 8.0)
    flat = carve(plate, PAYLOAD, placement_for(plate, (20.0, 20.0, 8.0), samples=SAMPLES),
                 FAST.replace(material="lambertian-0.87", depth=1.0))
    assert np.array_equal(flat.matrix, cap.matrix)

    def seen(mesh, result, tilt):
        camera, _ = camera_along(result, px_per_module=PX, tilt_deg=tilt)
        return np.isclose(printed_image(mesh, result, camera, supersample=1), 0.0)

    # seen along d the cap's code is the plate's; seen 30 degrees off, its relief bends it
    assert np.mean(seen(sphere, cap, 0.0) != seen(plate, flat, 0.0)) < PRINTED_EDGE_SHARE / PX
    assert np.mean(seen(sphere, cap, 30.0) != seen(plate, flat, 30.0)) > 4 * PRINTED_EDGE_SHARE / PX


def test_simulated_image_of_deep_pockets_has_no_black_specks(tmp_path, capsys):
    """Samples whose AO rays all met a wall (deep, narrow pockets) were drawn black (0) in
    simulated.png though they see some sky; they are traced again with more rays."""
    import cv2

    from protocols.commands.demo import demo_shape

    shape = demo_shape()
    path = tmp_path / "shape.stl"
    shape.export(path)
    top = float(shape.bounds[1, 2])
    out = tmp_path / "out"
    # the demo's shape and default material; one deep uniform depth: every finder pocket 8 mm
    code = main(["carve", str(path), "--data", "hi", "--out", str(out), f"--at=0,0,{top}", "--uniform", "8",
                 "--spp", "8", "--json"])
    assert code in (0, 1), capsys.readouterr().err
    report = json.loads((out / "report.json").read_text())
    n, q, s, k = 17 + 4 * report["version"], 4, 5, 2  # modules, quiet zone, samples, px a sample
    image = cv2.imread(str(out / "simulated.png"), cv2.IMREAD_UNCHANGED)
    assert image.shape == ((n + 2 * q) * s * k,) * 2
    symbol = image[q * s * k:(q + n) * s * k, q * s * k:(q + n) * s * k]
    assert symbol.min() > 0

"""Calibration with no printer: path renders of the plate -> `shadowqr calibrate` -> lambertian-0.87.

The `path` engine (Mitsuba) renders the default plate in lambertian-0.87 (albedo 0.87,
converged bounces, gray = 0.87 E) under a uniform sky, looking straight down; the
render is saved as an 8-bit sRGB JPEG and as a 16-bit linear TIFF. Calibrating on each
must recover gray = 0.87 E on the plate's simulated bounced irradiance, and the profile
must predict the symbol contrast of a carved code rendered by the same engine.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from calib.plate import DEFAULT_DEPTHS, make_plate, plate_mesh, write_plate
from calib.profile import read_profile
from carve.pockets import module_pocket_plate
from carve.qr import encode
from protocols.cli import main
from sim.camera import Camera
from sim.irradiance import irradiance
from sim.measures import SAMPLES_PER_MODULE, measure_image, measure_samples
from sim.path import mitsuba_available
from sim.render import render

pytestmark = pytest.mark.skipif(not mitsuba_available(), reason="Mitsuba 3 is not installed")

#: Render: width in pixels (about 7.5 px per mm on the 59 mm plate) and samples per pixel.
RENDER_WIDTH = 472
RENDER_SPP = 24
#: Recovered curve against gray = 0.87 E over the irradiance range fitted (largest
#: difference, linear gray; about 0.1 to 1; 0.003 measured), and at E = 1 (the white).
CURVE_TOL = 0.01
WHITE_TOL = 0.005
#: Exponent of a plain gamma model when BIC picks it (1.009 and 1.007 measured).
GAMMA_TOL = 0.02
#: Prediction error on held-out pockets (RMS, linear gray): the issue's aim.
HELDOUT_RMS_MAX = 0.02
ALBEDO = 0.87
#: The carved code of the SC check: Version 1, uniform pockets, and how it is rendered.
CODE_PAYLOAD = "shadowqr"
CODE_MODULE = 1.2
CODE_DEPTH = 1.5
CODE_QUIET = 1
CODE_SPP = 96
CODE_RAYS = 128
#: Predicted SC against the rendered one (the issue's aim).
SC_TOL = 0.02
#: The power law on AO alone (0.038 RMS, white overshot by 0.041 measured here; the issue
#: says 0.02 and 0.024 on its plate) against the same form on bounced light (0.012, 0.002).
AO_MISFIT_RMS = 0.025
AO_WHITE_OVERSHOOT = 0.02


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    out = tmp_path_factory.mktemp("roundtrip")
    plate = make_plate()
    write_plate(plate, out)
    cx, cy, top = plate.width_mm / 2, plate.height_mm / 2, plate.thickness_mm
    width_mm = plate.width_mm * 1.06
    height_px = int(RENDER_WIDTH * plate.height_mm * 1.06 / width_mm)
    cam = Camera.look_at((cx, cy, top + 200.0), (cx, cy, top), width_mm=width_mm,
                         resolution=(RENDER_WIDTH, height_px))
    shot = render(plate_mesh(plate), cam, engine="path", material="lambertian-0.87", spp=RENDER_SPP, seed=7)
    cv2.imwrite(str(out / "plate.jpg"), shot.to_uint8(), [cv2.IMWRITE_JPEG_QUALITY, 95])
    cv2.imwrite(str(out / "plate.tif"), np.round(shot.gray * 65535).astype(np.uint16))
    return out, shot


@pytest.fixture(scope="module")
def calibrated(shots):
    """Both photos calibrated once through the CLI: {photo: (exit code, profile path, summary)}."""
    import contextlib
    import io

    folder, _ = shots
    done = {}
    for photo, transfer in (("plate.tif", "linear"), ("plate.jpg", "auto")):
        profile = folder / f"{photo}.toml"
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = main(["calibrate", str(folder / photo), "--plate", str(folder / "plate.json"), "--out",
                         str(profile), "--transfer", transfer, "--material", "ideal matte", "--json"])
        done[photo] = (code, profile, json.loads(buf.getvalue()))
    return done


@pytest.mark.parametrize("photo,source", [("plate.tif", "linear"), ("plate.jpg", "srgb-decoded")])
def test_calibration_recovers_lambertian(shots, calibrated, photo, source):
    folder, _ = shots
    code, path, summary = calibrated[photo]
    assert code == 0, summary["message"]
    profile = read_profile(path)
    assert profile.photos[0].transfer == source and profile.plate_id == make_plate().id
    assert profile.bounces is None and profile.albedo == ALBEDO
    E = np.linspace(*profile.validity.irradiance, 50)
    assert profile.validity.irradiance[0] < 0.15 and profile.validity.irradiance[1] > 0.99
    # at 7.5 px per mm the 0.6 mm pockets have too few floor pixels: left out, and said so
    assert profile.validity.sizes_mm == (0.9, 3.0) and summary["photos"][0]["warnings"]
    assert np.max(np.abs(profile.curve.gray(E) - ALBEDO * E)) < CURVE_TOL
    assert float(profile.curve.gray(1.0)) == pytest.approx(ALBEDO, abs=WHITE_TOL)
    if profile.curve.method == "gamma":
        assert profile.curve.params["gamma"] == pytest.approx(1.0, abs=GAMMA_TOL)
    assert profile.fit.heldout_rms < HELDOUT_RMS_MAX and profile.fit.n_heldout >= 8
    assert (folder / f"{photo}.png").stat().st_size > 0  # the plot
    assert summary["photos"][0]["id_read"] == make_plate().id_number


def _noise_free_sc(a: np.ndarray, b: np.ndarray, grid) -> float:
    """SC of a path render without the bias its sampling noise adds.

    The 10% lightest and darkest pixels of a noisy image sit on the noise's tails, which
    inflates SC in proportion to the noise. Two renders of independent seeds give it at
    noise sigma (each alone) and sigma / sqrt(2) (their mean); the straight line through
    the two is followed to sigma 0.
    """
    single = 0.5 * (measure_image(a, *grid).sc + measure_image(b, *grid).sc)
    mean = measure_image(0.5 * (a + b), *grid).sc
    root2 = np.sqrt(2.0)
    return float((root2 * mean - single) / (root2 - 1.0))


def test_profile_predicts_the_sc_of_a_carved_code(calibrated):
    """The calibrated profile, on the simulator's irradiance, predicts a path-rendered code's SC."""
    _, path, _ = calibrated["plate.tif"]
    material = read_profile(path).material
    matrix = encode(CODE_PAYLOAD, version=1, ecc="M").matrix
    h, w = matrix.shape
    q, s, thickness = CODE_QUIET, SAMPLES_PER_MODULE, CODE_DEPTH + 2.0
    mesh = module_pocket_plate(np.where(matrix, CODE_DEPTH, 0.0), CODE_MODULE, quiet_zone=q, thickness=thickness)
    side = (w + 2 * q) * CODE_MODULE
    # one pixel per sample: 5 px a module, pixel centres on the sample points below
    cam = Camera.look_at((side / 2, side / 2, thickness + 100.0), (side / 2, side / 2, thickness), width_mm=side,
                         resolution=((w + 2 * q) * s, (h + 2 * q) * s))
    a, b = (render(mesh, cam, engine="path", material="lambertian-0.87", spp=CODE_SPP, seed=seed).gray
            for seed in (11, 12))
    rendered = _noise_free_sc(a, b, ((q * s, q * s), s, (h, w)))
    # prediction: irradiance at the 5 x 5 samples of every module (top face or pocket floor)
    t = (np.arange(s) + 0.5) / s
    rows, cols = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    x = (cols[:, :, None, None] + q + t[None, None, None, :]) * CODE_MODULE + 0.0 * t[:, None]
    y = (h - rows[:, :, None, None] - 1 + q + (1 - t)[None, None, :, None]) * CODE_MODULE + 0.0 * t[None, :]
    z = np.where(matrix[:, :, None, None], thickness - CODE_DEPTH, thickness) + 0.0 * x
    points = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    E = irradiance(mesh, points, np.tile([0.0, 0.0, 1.0], (len(points), 1)), albedo=material.albedo,
                   bounces=material.bounces, n_rays=CODE_RAYS)
    predicted = measure_samples(material.gray(E).reshape(h, w, s, s)).sc
    assert predicted == pytest.approx(rendered, abs=SC_TOL)


def test_bad_photos_exit_2_with_one_line(shots, capsys, tmp_path):
    folder, shot = shots
    from sim.color import to_uint8_srgb

    # over-exposed as a camera stores it: sRGB-encoded 8-bit, clipped at 255
    cv2.imwrite(str(tmp_path / "clipped.png"), to_uint8_srgb(shot.gray * 1.7))
    cv2.imwrite(str(tmp_path / "empty.png"), np.full((200, 200), 30, np.uint8))
    other = make_plate(depths=DEFAULT_DEPTHS[:-1] + (4.2,))
    write_plate(other, tmp_path / "other")
    cases = [
        (["calibrate", str(tmp_path / "clipped.png"), "--plate", str(folder / "plate.json")], "clipped"),
        (["calibrate", str(tmp_path / "empty.png"), "--plate", str(folder / "plate.json")], "plate not found"),
        (["calibrate", str(folder / "plate.tif"), "--transfer", "linear",
          "--plate", str(tmp_path / "other" / "plate.json")], "plate.json of the photographed plate"),
    ]
    for argv, words in cases:
        assert main([*argv, "--out", str(tmp_path / "p.toml")]) == 2
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "p.toml").exists()


def test_the_papers_power_law_needs_bounced_irradiance(shots):
    """On AO alone the power law misfits the plate and overshoots white; on bounced light it fits."""
    from calib.fit import fit_response, pocket_irradiance
    from calib.photo import load_photo, measure_plate

    folder, _ = shots
    plate = make_plate()
    mesh = plate_mesh(plate)
    meas = measure_plate(load_photo(folder / "plate.tif", transfer="linear"), plate)
    ok = np.isfinite(meas.floor_gray)
    fits = {}
    for name, bounces in (("ao", 0), ("bounced", None)):
        E = pocket_irradiance(plate, mesh, albedo=ALBEDO, bounces=bounces)[ok]
        fits[name] = fit_response(E, meas.floor_gray[ok], "gamma", poor_rms=1.0)
    assert fits["ao"].rms > AO_MISFIT_RMS and fits["ao"].curve.gray(1.0) - meas.white > AO_WHITE_OVERSHOOT
    assert fits["bounced"].rms < HELDOUT_RMS_MAX
    assert abs(fits["bounced"].curve.gray(1.0) - meas.white) < WHITE_TOL

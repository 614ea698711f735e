"""The validator's calibration: on a carve we made, the modules it marks wrong are the ones module optimization flipped.

A carve knows its truth: ``result.symbol.matrix`` is the symbol decoders should read and
``result.matrix`` the modules carved, so the flipped modules are exactly those that
must read on the wrong side. Each carve (a flat plate and a curved cap, optimized depths
and a uniform depth) is path-rendered (Mitsuba, a path tracer the project did not write),
read by every decoder, and validated through three cameras: the render as stored
(sRGB 8-bit), a phone-like one (blur, noise, JPEG) and a raw-like one (linear values
stored as they are, with noise). Small on purpose: Version 2, 3 x 3 samples a module,
32 rays, 32 spp.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from carve.carving import carve
from carve.placement import placement_for
from carve.pockets import pocketed_plate
from carve.settings import CarveSettings, SymbolSettings
from protocols.report import carved_margin, final_render
from protocols.validate import validate
from sim.color import to_uint8_srgb
from sim.path import mitsuba_available

pytestmark = pytest.mark.skipif(not mitsuba_available(), reason="the path renders need Mitsuba")

PAYLOAD = "SHADOWQR-TRUTH"
FAST = CarveSettings(symbol=SymbolSettings(version=2, ecc="M"), n_rays=32, material="lambertian-0.87")
SAMPLES = 3
SPP = 32
PX = 8
#: Modules the validator may mark beyond or short of the flipped set. None today on
#: these renders; kept at zero so that any drift shows.
MAX_EXTRA_WRONG = 0
MAX_MISSED_FLIPS = 0
#: Phone-like camera: blur (px), noise (linear gray), JPEG quality; raw-like: gain, noise.
PHONE_BLUR_PX, PHONE_NOISE, PHONE_JPEG_QUALITY = 1.0, 0.01, 85
RAW_GAIN, RAW_NOISE = 0.8, 0.01
CAMERA_SEED = 1
#: Uniform depth of the carve without module optimization (mm).
UNFLIPPED_UNIFORM_MM = 3.5


def _plate():
    return pocketed_plate(40.0, 40.0, 8.0), (20.0, 20.0, 8.0)


def _cap():
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=60.0)
    return mesh, (0.0, 0.0, float(mesh.bounds[1, 2]))


CARVES = {
    "flat-optimized": (_plate, {}),
    "cap-optimized": (_cap, {}),
    "flat-uniform-2mm": (_plate, {"depth": 2.0}),
}


@pytest.fixture(scope="module", params=list(CARVES))
def rendered(request):
    make, extra = CARVES[request.param]
    mesh, at = make()
    placement = placement_for(mesh, at, samples=SAMPLES)
    result = carve(mesh, PAYLOAD, placement, FAST.replace(**extra))
    image, _sc, _rms = final_render(result, px_per_module=PX, spp=SPP, seed=0)
    flipped = result.symbol.matrix & ~result.matrix
    return request.param, image, flipped, np.asarray(result.matrix, dtype=bool)


def _clean(render, rng):
    return render.to_uint8()


def _phone(render, rng):
    import cv2

    g = cv2.GaussianBlur(render.gray, (0, 0), PHONE_BLUR_PX) + rng.normal(0.0, PHONE_NOISE, render.gray.shape)
    ok, buf = cv2.imencode(".jpg", to_uint8_srgb(np.clip(g, 0, 1)), [cv2.IMWRITE_JPEG_QUALITY, PHONE_JPEG_QUALITY])
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


def _raw(render, rng):
    # a raw sensor's linear values written as they are (no sRGB encoding), darker, noisy
    g = np.clip(RAW_GAIN * render.gray + rng.normal(0.0, RAW_NOISE, render.gray.shape), 0, 1)
    return np.rint(g * 255).astype(np.uint8)


CAMERAS = {"clean": _clean, "phone": _phone, "raw": _raw}


@pytest.mark.parametrize("camera", list(CAMERAS))
def test_modules_marked_wrong_are_the_flipped_ones(rendered, camera):
    name, render, flipped, _carved = rendered
    image = CAMERAS[camera](render, np.random.default_rng(CAMERA_SEED))
    v = validate(image, expected=PAYLOAD)
    assert v, f"{name} through the {camera} camera was not read"
    assert v.wrong_modules is not None and v.wrong_modules.shape == flipped.shape
    extra = v.wrong_modules & ~flipped
    missed = flipped & ~v.wrong_modules
    assert int(extra.sum()) <= MAX_EXTRA_WRONG, f"{name}/{camera}: marked wrong beyond the flips at {np.argwhere(extra).tolist()}"
    assert int(missed.sum()) <= MAX_MISSED_FLIPS, f"{name}/{camera}: flips read right at {np.argwhere(missed).tolist()}"
    # a carve every decoder reads is not graded F, and whatever lowers its grade is said
    assert v.grade != "F", v.reasons
    if v.grade != "A":
        assert v.reasons


def test_the_margin_as_carved_leaves_out_the_flipped_modules(rendered):
    # the flips read on the side they were carved to: against the symbol as encoded they set
    # the least margin, against the carve every module clears its threshold
    name, render, flipped, carved = rendered
    v = validate(render.to_uint8(), expected=PAYLOAD)
    margin, wrong = carved_margin(v, carved)
    assert wrong == 0 and margin > 0, f"{name}: a module carved as encoded reads on the wrong side ({margin})"
    if flipped.any():
        assert v.min_reflectance_margin < 0 < margin
    else:
        assert margin == pytest.approx(v.min_reflectance_margin)


def test_a_uniform_carve_without_flips_has_no_wrong_module():
    # 3.5 mm: every data module clears the paper target (only finder centres miss it). At
    # 2 mm three modules in the middle of a 5 x 4 blob sit within 0.01 of their local
    # threshold and read light: honestly marginal, and the carve says it misses its target.
    mesh, at = _plate()
    placement = placement_for(mesh, at, samples=SAMPLES)
    result = carve(mesh, PAYLOAD, placement, FAST.replace(optimize_modules=False, depth=UNFLIPPED_UNIFORM_MM))
    image, _sc, _rms = final_render(result, px_per_module=PX, spp=SPP, seed=0)
    v = validate(image.to_uint8(), expected=PAYLOAD)
    assert v and v.n_wrong_modules == 0
    assert v.uec == pytest.approx(1.0)

"""sim: the physics of shadowqr. Knows nothing of QR codes, and its physics reads and writes no files.

Rays over embree (:mod:`sim.rays`), ambient occlusion and bounced irradiance
(:mod:`sim.irradiance`), materials and response curves (:mod:`sim.material`), sRGB
(:mod:`sim.color`), cameras and renders (:mod:`sim.camera`, :mod:`sim.render`,
:mod:`sim.path`), symbol measures (:mod:`sim.measures`). What every package shares, at the
lowest layer: errors (:mod:`sim.errors`), argument checks (:mod:`sim.checks`), safe file
writing and the reader of a user's text file (:mod:`sim.files`), interrupts and versions.
"""

from sim.camera import Camera
from sim.color import from_uint8_srgb, luminance, srgb_decode, srgb_encode, to_uint8_srgb
from sim.errors import ShadowQRError
from sim.irradiance import ambient_occlusion, irradiance
from sim.material import (
    DEFAULT_MATERIAL,
    MATERIALS,
    RESPONSE_METHODS,
    EncodedGammaCurve,
    GammaCurve,
    LinearCurve,
    Material,
    SplineCurve,
    get_material,
    response_curve,
)
from sim.measures import (
    SymbolMeasures,
    grade_modulation,
    grade_symbol_contrast,
    measure_image,
    measure_samples,
    modulation,
    symbol_contrast,
)
from sim.rays import RayEngine
from sim.render import DirectionalLight, Render, render

__all__ = [
    "Camera",
    "DirectionalLight",
    "Render",
    "render",
    "RayEngine",
    "ambient_occlusion",
    "irradiance",
    "Material",
    "MATERIALS",
    "DEFAULT_MATERIAL",
    "get_material",
    "RESPONSE_METHODS",
    "response_curve",
    "LinearCurve",
    "GammaCurve",
    "EncodedGammaCurve",
    "SplineCurve",
    "srgb_encode",
    "srgb_decode",
    "to_uint8_srgb",
    "from_uint8_srgb",
    "luminance",
    "SymbolMeasures",
    "symbol_contrast",
    "modulation",
    "measure_image",
    "measure_samples",
    "grade_symbol_contrast",
    "grade_modulation",
    "ShadowQRError",
]

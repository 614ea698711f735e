"""calib: printer + material profiles from photographs of a reference plate.

The technician's workflow, one module a step:

- :mod:`calib.plate`: the reference plate (square pockets graded in size and depth,
  corner rings, an orientation bar, the carved plate id), its mesh and plate.json;
- :mod:`calib.sheet`: the technician's sheet for a plate (protocol.html, plate.png);
- :mod:`calib.photo`: photos as linear luminance (RAW through rawpy, JPEG/PNG/TIFF
  through colour-science's sRGB decoding), the plate found, rectified and measured;
- :mod:`calib.fit`: the floor irradiance simulated on the plate's mesh and the response
  curve gray = f(E) fitted with lmfit (model chosen by BIC, scored on held-out pockets);
- :mod:`calib.profile`: profile files (TOML) with validation, the shipped profiles
  ``pla-white-measured`` and ``lambertian-0.87``, and :func:`resolve_profile`;
- :mod:`calib.report`: the calibration report (HTML) filed with a profile.

Depends on :mod:`sim` and :mod:`carve` only.
"""

from calib.fit import Calibration, ResponseFit, calibrate_response, fit_response, pocket_irradiance
from calib.photo import Photo, PlateLocation, PlateMeasurement, load_photo, locate_plate, measure_plate
from calib.plate import Plate, make_plate, plate_mesh, read_plate, write_plate
from calib.profile import (
    BUILTIN_PROFILES,
    Profile,
    calibration_profile,
    load_profile,
    read_profile,
    resolve_profile,
    write_profile,
)
from calib.sheet import PrintSettings, protocol_html, write_sheet

__all__ = [
    "Plate",
    "make_plate",
    "plate_mesh",
    "read_plate",
    "write_plate",
    "PrintSettings",
    "protocol_html",
    "write_sheet",
    "Photo",
    "PlateLocation",
    "PlateMeasurement",
    "load_photo",
    "locate_plate",
    "measure_plate",
    "ResponseFit",
    "Calibration",
    "fit_response",
    "calibrate_response",
    "pocket_irradiance",
    "Profile",
    "BUILTIN_PROFILES",
    "read_profile",
    "write_profile",
    "load_profile",
    "resolve_profile",
    "calibration_profile",
]

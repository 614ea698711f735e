"""carve.settings: one frozen settings object, each default defined once and checked where it is made."""

from __future__ import annotations

import argparse
import dataclasses
import warnings

import numpy as np
import pytest

from carve import settings as S
from carve.carving import DEPTH_METHODS, carve
from carve.conditions import DEFAULT_CONDITIONS, get_conditions
from carve.placement import Placement, placement_for
from carve.pockets import pocketed_plate
from carve.qr import encode
from carve.settings import (
    CarveSettings,
    PlacementSettings,
    RenderSettings,
    SymbolSettings,
    TargetSettings,
    settings_from_keywords,
)
from protocols.batch import BatchSettings
from protocols.cli import build_parser
from sim.errors import InputError, PlacementError, ProfileError
from sim.material import MATERIALS

PAYLOAD = "shadowqr"
#: Small and quick: Version 1, 3 x 3 samples a module, 16 ray directions, a few iterations.
FAST = CarveSettings(symbol=SymbolSettings(version=1), n_rays=16, max_iterations=3, material="lambertian-0.87")
SAMPLES = 3


@pytest.fixture(scope="module")
def plate():
    mesh = pocketed_plate(40.0, 40.0, 8.0)
    return mesh, placement_for(mesh, (20.0, 20.0, 8.0), samples=SAMPLES)


def test_defaults_are_the_constants():
    s = CarveSettings()
    assert (s.placement.module_size, s.placement.samples, s.placement.quiet_zone) == (
        S.DEFAULT_MODULE_SIZE, S.DEFAULT_SAMPLES, S.DEFAULT_QUIET_ZONE)
    assert (s.symbol.ecc, s.module_lam, s.seed, s.max_iterations, s.min_depth, s.min_wall) == (
        S.DEFAULT_ECC, S.MODULE_LAM, S.DEFAULT_SEED, S.DEFAULT_MAX_ITERATIONS, S.MIN_DEPTH_MM, S.MIN_WALL_MM)
    assert (s.render.px_per_module, s.render.spp, s.render.tilt_check) == (S.RENDER_PX_PER_MODULE, S.RENDER_SPP, None)
    assert s.material is MATERIALS["pla-white-measured"] and s.target.target.name == "paper"
    assert s.depth == s.depth_method == S.DEPTH_OPTIMIZED and s.target.conditions is None


def test_the_lower_modules_take_their_defaults_from_the_settings():
    import carve.depth
    import carve.placement
    import carve.qr
    import carve.surface

    assert carve.placement.DEFAULT_MODULE_SIZE is S.DEFAULT_MODULE_SIZE
    assert carve.placement.check_module_size is S.check_module_size
    assert carve.depth.AO_N_RAYS == S.AO_N_RAYS and carve.depth.default_rays is S.default_rays
    assert carve.surface.MIN_WALL_MM is S.MIN_WALL_MM and carve.qr.ECC_LEVELS is S.ECC_LEVELS
    assert Placement((0, 0, 0), (0, 0, -1), (0, 1, 0)).samples == S.DEFAULT_SAMPLES


def test_rays_follow_the_material():
    assert CarveSettings(material="pla-white-measured").rays == S.AO_N_RAYS
    assert CarveSettings(material="lambertian-0.87").rays == S.BOUNCE_N_RAYS
    assert CarveSettings(n_rays=7).rays == 7


def test_settings_are_frozen_and_replace_checks_again():
    s = CarveSettings()
    assert s.replace(min_wall=0, min_depth=0).min_wall == 0.0  # as the library allows
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seed = 3
    with pytest.raises(InputError, match="max_iterations must be an integer >= 1"):
        s.replace(max_iterations=0)


@pytest.mark.parametrize(
    "make, error, match",
    [
        (lambda: PlacementSettings(module_size=0.01), PlacementError, "module_size must be a number of mm from 0.1"),
        (lambda: PlacementSettings(samples=0), InputError, "samples must be an integer >= 1"),
        (lambda: SymbolSettings(ecc="X"), InputError, "error-correction level"),
        (lambda: SymbolSettings(version=0), InputError, "version must be an integer >= 1"),
        (lambda: TargetSettings("nope"), InputError, "target"),
        (lambda: TargetSettings("paper", conditions="room"), InputError, "conditions go with the room target"),
        (lambda: RenderSettings(px_per_module=4), InputError, "px_per_module must be from 8 to 64"),
        (lambda: RenderSettings(tilt_check=75.0), InputError, "tilt_check must be degrees"),
        (lambda: CarveSettings(depth="deepest"), InputError, "depth method"),
        (lambda: CarveSettings(depth=-1.0), InputError, "depth must be a length in mm > 0"),
        (lambda: CarveSettings(depth=float("nan")), InputError, "depth must be a length in mm > 0"),
        (lambda: CarveSettings(target=TargetSettings("room"), depth=2.0), InputError, "leave out uniform"),
        (lambda: CarveSettings(material="unobtainium"), ProfileError, "unknown material"),
        (lambda: CarveSettings(seed=2**32), InputError, r"seed must be an integer in \[0, 4294967295\]"),
        (lambda: CarveSettings(n_rays=0), InputError, "n_rays must be an integer >= 1"),
        (lambda: CarveSettings(min_wall=-0.5), InputError, "min_wall must be a length in mm >= 0"),
        (lambda: CarveSettings(layer_height=0.0), InputError, "layer_height must be a length in mm > 0"),
        (lambda: CarveSettings(module_lam=2.0), InputError, r"module_lam must be a number in \[0, 1\]"),
        (lambda: CarveSettings(symbol="M"), InputError, "symbol must be a carve.settings.SymbolSettings"),
    ],
)
def test_bad_settings_are_refused_where_they_are_made(make, error, match):
    with pytest.raises(error, match=match):
        make()


def test_conditioned_target_resolves_its_conditions():
    assert TargetSettings("room").conditions is get_conditions(DEFAULT_CONDITIONS)
    assert TargetSettings("room").conditioned and not TargetSettings("iso-c").conditioned


def test_depth_methods_are_one_mapping():
    assert set(DEPTH_METHODS) == set(S.DEPTH_METHODS)
    assert CarveSettings(depth=2).depth == 2.0 and CarveSettings(depth=2).depth_method == S.DEPTH_UNIFORM


def test_old_keywords_map_onto_the_settings():
    s = settings_from_keywords(material="lambertian-0.87", target="iso-c", version=2, ecc="Q", uniform=1.5,
                               n_rays=8, seed=3)
    assert s.material.name == "lambertian-0.87" and s.target.target.name == "iso-c"
    assert (s.symbol.version, s.symbol.ecc, s.depth, s.n_rays, s.seed) == (2, "Q", 1.5, 8, 3)
    assert settings_from_keywords(uniform="shallowest").depth == S.DEPTH_SHALLOWEST
    assert settings_from_keywords(s, uniform=None).depth == S.DEPTH_OPTIMIZED
    with pytest.raises(InputError, match="unknown carve setting"):
        settings_from_keywords(depth_mm=2.0)


def test_keywords_and_settings_carve_the_same(plate):
    mesh, placement = plate
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        old = carve(mesh, PAYLOAD, placement, material="lambertian-0.87", version=1, n_rays=16, max_iterations=3)
    assert any(issubclass(w.category, DeprecationWarning) for w in caught)
    new = carve(mesh, PAYLOAD, placement, FAST)
    np.testing.assert_array_equal(old.depths, new.depths)
    assert new.depth.method == "optimized" and new.uniform is None


def test_uniform_and_shallowest_dispatch(plate):
    mesh, placement = plate
    uniform = carve(mesh, PAYLOAD, placement, FAST.replace(depth=1.0))
    assert uniform.uniform == 1.0 and np.allclose(uniform.depths[uniform.carved], 1.0)
    shallowest = carve(mesh, PAYLOAD, placement, FAST.replace(depth="shallowest"))
    assert shallowest.uniform == pytest.approx(shallowest.max_depth_mm) and shallowest.meets_target


def test_a_given_symbol_is_not_encoded_again(plate, monkeypatch):
    import carve.carving as carving

    mesh, placement = plate
    symbol = encode(PAYLOAD, version=1, ecc=FAST.symbol.ecc)

    def refuse(*args, **kwargs):
        raise AssertionError("encoded twice")

    monkeypatch.setattr(carving, "encode", refuse)
    result = carve(mesh, PAYLOAD, placement, FAST.replace(depth=1.0), symbol=symbol)
    assert result.symbol.version == 1
    with pytest.raises(InputError, match="symbol must be the QRSymbol of the payload"):
        carve(mesh, "other", placement, FAST.replace(depth=1.0), symbol=symbol)
    with pytest.raises(InputError, match="symbol must be the QRSymbol of the payload"):
        carve(mesh, PAYLOAD, placement, FAST.replace(symbol=SymbolSettings(version=1, ecc="H"), depth=1.0),
              symbol=symbol)


def _parse(*argv) -> argparse.Namespace:
    return build_parser().parse_args(list(argv))


@pytest.mark.parametrize("command", [["carve", "m.stl", "--data", "x", "--out", "o"], ["demo"]])
def test_cli_defaults_are_the_settings(command):
    from protocols.commands.carve import carve_settings

    s = carve_settings(_parse(*command, "--target", "paper"), material=MATERIALS["pla-white-measured"])
    d = CarveSettings()
    assert dataclasses.replace(s, target=d.target) == d
    ecc = next(a for a in build_parser()._subparsers._group_actions[0].choices[command[0]]._actions
               if "--ecc" in a.option_strings)
    assert tuple(ecc.choices) == S.ECC_LEVELS


def test_cli_flags_build_the_settings():
    from protocols.commands.carve import carve_settings

    args = _parse("carve", "m.stl", "--data", "x", "--out", "o", "--module-size", "0.9", "--samples", "3",
                  "--qr-version", "2", "--ecc", "Q", "--uniform", "shallowest", "--rays", "12", "--seed", "4",
                  "--px-per-module", "10", "--spp", "8", "--tilt-check", "20", "--layer-height", "0.2",
                  "--no-module-optimization")
    s = carve_settings(args, material=MATERIALS["lambertian-0.87"])
    assert s.placement == PlacementSettings(module_size=0.9, samples=3)
    assert s.symbol == SymbolSettings(version=2, ecc="Q") and s.target.target.name == "paper"  # --uniform: paper
    assert (s.depth, s.n_rays, s.seed, s.layer_height, s.optimize_modules) == ("shallowest", 12, 4, 0.2, False)
    assert s.render == RenderSettings(px_per_module=10, spp=8, tilt_check=20.0)
    room = carve_settings(_parse("carve", "m.stl", "--data", "x", "--out", "o"), material=MATERIALS["lambertian-0.87"])
    assert room.target.target.name == "room" and room.target.conditions is not None


def test_cli_setting_errors_name_the_flag():
    from protocols.commands.carve import carve_settings

    args = _parse("carve", "m.stl", "--data", "x", "--out", "o", "--samples", "0")
    with pytest.raises(InputError, match="^--samples must be an integer >= 1, got 0$"):
        carve_settings(args, material=MATERIALS["lambertian-0.87"])


def test_batch_settings_are_checked_by_the_carve_settings(tmp_path):
    mesh, place = tmp_path / "m.stl", tmp_path / "p.json"
    mesh.write_text("x")
    place.write_text("x")
    b = BatchSettings(mesh=str(mesh), placement=str(place), uniform=2.0, ecc="Q")
    s = b.carve_settings(MATERIALS["lambertian-0.87"])
    assert (s.depth, s.symbol.ecc, s.render.spp, s.material.name) == (2.0, "Q", S.RENDER_SPP, "lambertian-0.87")
    assert (b.spp, b.px_per_module, b.seed, b.ecc) == (S.RENDER_SPP, S.RENDER_PX_PER_MODULE, S.DEFAULT_SEED, "Q")
    with pytest.raises(InputError, match="px_per_module must be from 8"):
        BatchSettings(mesh=str(mesh), placement=str(place), px_per_module=4)
    with pytest.raises(InputError, match="error-correction level"):
        BatchSettings(mesh=str(mesh), placement=str(place), ecc="X")

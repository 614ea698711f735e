"""calib.profile: the shipped profiles, TOML round trips, validation, `shadowqr profile show`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib.fit import calibrate_response
from calib.profile import (
    BUILTIN_PROFILES,
    SCHEMA_VERSION,
    FitQuality,
    Printer,
    Validity,
    builtin_profile,
    calibration_profile,
    format_profile,
    load_profile,
    parse_profile,
    read_profile,
    resolve_profile,
    write_profile,
)
from protocols.cli import main
from sim.errors import ProfileError
from sim.material import MATERIALS, response_curve

#: Irradiances at which curves are compared.
E_GRID = np.linspace(0.0, 1.0, 11)


def test_builtin_profiles_are_the_sim_materials_once():
    assert BUILTIN_PROFILES == tuple(MATERIALS)
    with pytest.raises(ProfileError, match="no built-in profile"):
        builtin_profile("lambertian-0.5")


@pytest.mark.parametrize("name", list(BUILTIN_PROFILES))
def test_builtin_profiles_are_the_sim_materials(name):
    material = resolve_profile(name)
    assert material == MATERIALS[name]
    profile = load_profile(name)
    assert profile.schema_version == SCHEMA_VERSION and profile.provenance and profile.validity.irradiance
    np.testing.assert_array_equal(material.gray(E_GRID), MATERIALS[name].gray(E_GRID))
    # a valid profile file: written and read back, the same profile
    assert parse_profile(format_profile(profile), source=name) == profile


def test_pla_white_profile_keeps_the_papers_8bit_curve():
    curve = resolve_profile("pla-white-measured").curve
    assert curve.method == "encoded-gamma"
    assert curve.encoded(1.0) * 255 == pytest.approx(195.6, abs=1e-9)


def _profile(**changes):
    base = dict(
        name="test-pla", albedo=0.8, bounces=3, curve=response_curve("gamma-offset", a=0.7, gamma=0.6, b=0.05),
        material_name="PLA", colour="white", printer=Printer("mk4", 0.4, 0.2),
        fit=FitQuality("gamma-offset", "bic", 0.004, 0.005, 40, 10, -100.0, -95.0, "ok"),
        validity=Validity((0.6, 3.0), (0.2, 4.0), (0.05, 1.0)), plate_id="SQP-0001", lighting="window",
    )
    base.update(changes)
    from calib.profile import Profile

    return Profile(**base)


def test_write_read_round_trip(tmp_path):
    profile = _profile()
    path = write_profile(profile, tmp_path / "p.toml")
    back = read_profile(path)
    assert back.created  # set on writing
    from dataclasses import replace

    assert replace(back, created="") == profile
    assert back.material.curve == profile.curve and back.material.bounces == 3


def test_converged_bounces_and_spline_round_trip():
    curve = response_curve("spline", knots_irradiance=[0.0, 0.5, 1.0], knots_gray=[0.05, 0.5, 0.8])
    profile = _profile(bounces=None, curve=curve)
    text = format_profile(profile)
    assert 'bounces = "converged"' in text
    assert parse_profile(text) == profile


BAD_EDITS = [
    ('albedo = 0.8', 'albedo = 1.5', "material.albedo"),
    ('albedo = 0.8', 'albedo = "high"', "material.albedo"),
    ('bounces = 3', 'bounces = -1', "material.bounces"),
    ('method = "gamma-offset"', 'method = "cubic"', "response.method"),
    ('gamma = 0.6', 'gamma = -0.6', "response.params"),
    ('name = "test-pla"\n', 'name = "test-pla"\ncolor = "red"\n', "color"),
    ('rms = 0.004', 'rms = -1.0', "fit.rms"),
    ('sizes_mm = [\n    0.6,\n    3.0,\n]', 'sizes_mm = [3.0, 0.6]', "validity.sizes_mm"),
    # types and ranges of every field, named where the profile is read
    ('a = 0.7', 'a = "0.7"', "response.params.a"),
    ('a = 0.7', 'a = 5.0', "response.params"),  # gray 5.05 at E = 1: reflectance above a perfect white
    ('nozzle_mm = 0.4', 'nozzle_mm = 40.0', "printer.nozzle_mm"),
    ('heldout_rms = 0.005', 'heldout_rms = -0.005', "fit.heldout_rms"),
    ('sizes_mm = [\n    0.6,', 'sizes_mm = [\n    -0.6,', "validity.sizes_mm"),
    ('irradiance = [\n    0.05,', 'irradiance = [\n    -0.05,', "validity.irradiance"),
]


@pytest.mark.parametrize("old,new,field", BAD_EDITS)
def test_malformed_profiles_name_the_field(old, new, field):
    text = format_profile(_profile())
    assert old in text, old
    with pytest.raises(ProfileError, match=field.replace(".", r"\.").replace("[", r"\[")):
        parse_profile(text.replace(old, new, 1), "edited.toml")


def test_missing_field_and_bad_toml_and_future_schema():
    text = format_profile(_profile())
    with pytest.raises(ProfileError, match="material"):
        parse_profile("\n".join(l for l in text.splitlines() if not l.startswith("albedo")))
    with pytest.raises(ProfileError, match="not valid TOML"):
        parse_profile("name = ")
    with pytest.raises(ProfileError, match="newer than this shadowqr reads"):
        parse_profile(text.replace(f"schema_version = {SCHEMA_VERSION}", "schema_version = 99"))


def test_resolve_profile_from_a_file_and_unknown_names(tmp_path):
    path = write_profile(_profile(), tmp_path / "mine.toml")
    assert resolve_profile(str(path)).name == "test-pla"
    with pytest.raises(ProfileError, match="neither a built-in profile"):
        resolve_profile("no-such-profile")


def test_profile_from_a_calibration_validates():
    E = np.linspace(0.05, 1.0, 30)
    cal = calibrate_response(E, 0.8 * E**0.7 + 0.01 * np.sin(7 * E), methods=("gamma", "spline"))
    profile = calibration_profile(cal, name="cal", albedo=0.87, bounces=None, irradiance=E)
    assert parse_profile(format_profile(profile)) == profile
    assert profile.fit.n_heldout == len(cal.heldout) and profile.validity.irradiance == (0.05, 1.0)


def test_profile_show_cli(tmp_path, capsys):
    assert main(["profile", "show", "lambertian-0.87"]) == 0
    out = capsys.readouterr().out
    assert "response  linear: a=0.87" in out and "bounces converged" in out
    assert main(["profile", "show", "pla-white-measured", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["response"]["method"] == "encoded-gamma" and data["material"]["bounces"] == 0
    bad = tmp_path / "future.toml"
    bad.write_text(format_profile(_profile()).replace("schema_version = 1", "schema_version = 2"))
    assert main(["profile", "show", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "newer" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("changes,field", [
    (dict(printer=Printer("mk4", -0.4, 0.2)), "printer.nozzle_mm"),
    (dict(printer=Printer("mk4", 0.4, float("nan"))), "printer.layer_height_mm"),
    (dict(name="  "), "name"),
    (dict(albedo=1.5), "material.albedo"),
])
def test_write_profile_refuses_what_read_profile_would(tmp_path, changes, field):
    """No profile is written that cannot be read back; an older one at the path is kept."""
    path = tmp_path / "p.toml"
    path.write_text("old")
    with pytest.raises(ProfileError, match=field.replace(".", r"\.")):
        write_profile(_profile(**changes), path)
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["p.toml"]


def test_profile_show_prints_spline_knots_in_short(tmp_path, capsys):
    curve = response_curve("spline", knots_irradiance=[0.0, 0.5, 1.0], knots_gray=[0.05, 0.123456789, 0.8])
    path = write_profile(_profile(curve=curve), tmp_path / "s.toml")
    assert main(["profile", "show", str(path)]) == 0
    out = capsys.readouterr().out
    assert "knots_irradiance=[0, 0.5, 1], knots_gray=[0.05, 0.123457, 0.8]" in out


def test_write_profile_to_an_unwritable_path_is_an_input_error(tmp_path):
    from sim.errors import InputError

    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    with pytest.raises(InputError, match="cannot write profile"):
        write_profile(_profile(), blocker / "p.toml")


def _spline_text(knots_irradiance: str, knots_gray: str) -> str:
    return (
        'schema_version = 1\nname = "s"\n[material]\nalbedo = 0.87\nbounces = 0\n[response]\n'
        f'method = "spline"\n[response.params]\nknots_irradiance = {knots_irradiance}\n'
        f"knots_gray = {knots_gray}\n"
    )


@pytest.mark.parametrize("knots_irradiance,knots_gray,field,what", [
    ('["a", "b", "c"]', "[0.1, 0.5, 0.8]", "response.params.knots_irradiance", "list of finite numbers"),
    ('["0", "0.5", "1"]', "[0.1, 0.5, 0.8]", "response.params.knots_irradiance", "list of finite numbers"),
    ("[0.0, 0.5, 1.0]", "[0.1, 2.0, 5.0]", "response.params", "linear gray of 5"),
])
def test_bad_spline_profiles_are_one_line_in_show_and_carve(tmp_path, capsys, knots_irradiance, knots_gray,
                                                            field, what):
    import trimesh

    path = tmp_path / "bad.toml"
    path.write_text(_spline_text(knots_irradiance, knots_gray))
    mesh = tmp_path / "plate.stl"
    trimesh.creation.box(extents=(44.0, 44.0, 10.0)).export(mesh)
    for argv in (["profile", "show", str(path)],
                 ["carve", str(mesh), "--data", "x", "--out", str(tmp_path / "out"), "--profile", str(path)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and f"field '{field}'" in err and what in err, err
    assert not (tmp_path / "out").exists()


def test_covariance_must_be_symmetric_with_variances_at_least_zero():
    base = format_profile(_profile())
    good = base + '\n[response.covariance]\nnames = ["a", "b"]\nmatrix = [[1e-4, 2e-5], [2e-5, 4e-4]]\n'
    assert parse_profile(good).covariance.names == ("a", "b")
    for matrix in ("[[1e-4, 2e-5], [0.0, 4e-4]]", "[[-1e-4, 0.0], [0.0, 4e-4]]"):
        with pytest.raises(ProfileError, match=r"response\.covariance\.matrix.*symmetric"):
            parse_profile(good.replace("[[1e-4, 2e-5], [2e-5, 4e-4]]", matrix))


def test_another_toml_file_given_as_a_profile_is_named_so(tmp_path, capsys):
    # before: "room.toml: field 'schema_version' must be an integer >= 1, got None" for a conditions file
    assert main(["conditions", "show", "room", "--toml"]) == 0
    conditions = tmp_path / "room.toml"
    conditions.write_text(capsys.readouterr().out, encoding="utf-8")
    assert main(["profile", "show", str(conditions)]) == 2
    err = capsys.readouterr().err
    assert "not a shadowqr profile (it has no schema_version)" in err and "pla-white-measured" in err
    assert err.count("\n") == 1
    with pytest.raises(ProfileError, match="must be an integer >= 1, got 0"):
        parse_profile(format_profile(_profile()).replace(f"schema_version = {SCHEMA_VERSION}", "schema_version = 0"))

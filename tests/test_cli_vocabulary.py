"""One CLI vocabulary: shared option names, hidden old spellings, negative vectors, --help
that states every default, --version, checked seeds and sizes. Through the parser or main()."""

from __future__ import annotations

import argparse
import json

import cv2
import numpy as np
import pytest

from carve.pockets import Pocket, pocketed_plate
from protocols.cli import COMMANDS, build_parser, main
from protocols.commands.options import MAX_SEED, join_negative_values
from sim.versions import tool_version


def _subparsers(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield name, sub
                for inner, subsub in _subparsers(sub):
                    yield f"{name} {inner}", subsub


def _options(sub):
    """(command, option, help) of every visible option that takes a value and is not required."""
    for action in sub._actions:
        if not action.option_strings or action.help == argparse.SUPPRESS or action.required:
            continue
        if action.nargs == 0 or isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
            continue
        yield action


PARSER = build_parser()
SUBCOMMANDS = dict(_subparsers(PARSER))
VALUE_OPTIONS = [(name, action) for name, sub in SUBCOMMANDS.items() for action in _options(sub)]


@pytest.mark.parametrize("name,action", VALUE_OPTIONS, ids=[f"{n}:{a.option_strings[-1]}" for n, a in VALUE_OPTIONS])
def test_every_option_help_states_its_default(name, action):
    text = action.help % {"default": action.default} if "%(" in (action.help or "") else action.help or ""
    assert "default" in text.lower(), f"shadowqr {name} {action.option_strings[-1]}: help {text!r} gives no default"
    default = action.default
    if isinstance(default, (int, float, str)) and not isinstance(default, bool) and default != "":
        shown = f"{default:g}" if isinstance(default, float) else str(default)
        assert shown in text, f"shadowqr {name} {action.option_strings[-1]}: default {shown!r} not in {text!r}"


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_help_has_no_rst_markup(name):
    text = SUBCOMMANDS[name].format_help()
    assert "``" not in text and ":func:" not in text and ":mod:" not in text and ":data:" not in text


def test_units_of_the_light_options_are_stated():
    render = {a.dest: a.help for a in SUBCOMMANDS["render"]._actions}
    assert "relative" in render["ambient"] and "E = 1" in render["ambient"]
    assert "relative" in render["light_irradiance"]
    assert "linear gray" in render["background"]


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"shadowqr {tool_version()}"


VECTOR_CASES = [
    ["carve", "m.stl", "--data", "X", "--out", "o", "--at", "-12.3,4,5"],
    ["carve", "m.stl", "--data", "X", "--out", "o", "--direction", "-0,0,-1", "--up", "-1,0,0"],
    ["render", "m.stl", "--out", "o.png", "--direction", "-1,0,0", "--up", "-.5,0,1", "--look-at", "-3,-4,-5",
     "--light-dir", "-1,-1,1"],
    ["render", "m.stl", "--out", "o.png", "--view-dir", "-1,0,0", "--target", "-3,4,5"],  # old spellings
    ["render", "m.stl", "--out", "o.png", "--dir", "-1,0,0"],  # a unique prefix, as argparse allows
]


@pytest.mark.parametrize("argv", VECTOR_CASES)
def test_negative_vectors_parse_without_an_equals_sign(argv):
    args = PARSER.parse_args(join_negative_values(argv, PARSER))
    given = {argv[i]: argv[i + 1] for i in range(len(argv) - 1) if argv[i].startswith("--")}
    dest = {"--at": "at", "--direction": "direction", "--dir": "direction", "--view-dir": "direction", "--up": "up",
            "--look-at": "look_at", "--target": "look_at", "--light-dir": "light_dir"}
    for option, text in given.items():
        if option in dest:
            assert getattr(args, dest[option]) == tuple(float(v) for v in text.split(",")), option


def test_join_leaves_values_and_positionals_alone():
    argv = ["carve", "-m.stl", "--data", "-5", "--out", "o", "--", "--at", "-1,2,3"]
    assert join_negative_values(argv, PARSER) == ["carve", "-m.stl", "--data=-5", "--out", "o", "--", "--at",
                                                   "-1,2,3"]
    assert join_negative_values(["carve", "--json", "-1,2,3"], PARSER) == ["carve", "--json", "-1,2,3"]


def test_negative_at_through_main_reaches_the_placement(tmp_path, capsys):
    # was refused by argparse ("expected one argument"); now the point is checked against the mesh
    mesh = tmp_path / "m.stl"
    pocketed_plate(10.0, 10.0, 4.0).export(mesh)
    code = main(["carve", str(mesh), "--data", "X", "--out", str(tmp_path / "o"), "--at", "-12.3,4,5"])
    err = capsys.readouterr().err
    assert code == 2 and "expected one argument" not in err and "from the surface" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


@pytest.mark.parametrize("old,new,value", [
    (["demo", "--payload", "HI"], ["demo", "--data", "HI"], ("data", "HI")),
    (["carve", "m", "--out", "o", "--payload", "HI"], ["carve", "m", "--out", "o", "--data", "HI"], ("data", "HI")),
    (["carve", "m", "--data", "X", "--out", "o", "--version", "3"],
     ["carve", "m", "--data", "X", "--out", "o", "--qr-version", "3"], ("version", 3)),
    (["render", "m", "--out", "o.png", "--material", "lambertian-0.87"],
     ["render", "m", "--out", "o.png", "--profile", "lambertian-0.87"], ("profile", "lambertian-0.87")),
    (["render", "m", "--out", "o.png", "--view-dir", "1,0,0"],
     ["render", "m", "--out", "o.png", "--direction", "1,0,0"], ("direction", (1.0, 0.0, 0.0))),
    (["render", "m", "--out", "o.png", "--target", "1,2,3"],
     ["render", "m", "--out", "o.png", "--look-at", "1,2,3"], ("look_at", (1.0, 2.0, 3.0))),
])
def test_old_spellings_are_hidden_aliases(old, new, value):
    dest, expected = value
    assert getattr(PARSER.parse_args(old), dest) == getattr(PARSER.parse_args(new), dest) == expected
    visible = SUBCOMMANDS[old[0]].format_help()
    hidden = next(t for t in old if t.startswith("--") and t not in new)
    assert f"{hidden} " not in visible and f"{hidden}\n" not in visible


@pytest.mark.parametrize("command", ["carve", "demo", "render", "batch"])
def test_the_same_thing_has_the_same_name(command):
    options = {s for a in SUBCOMMANDS[command]._actions if a.help != argparse.SUPPRESS for s in a.option_strings}
    assert "--profile" in options and "--seed" in options
    assert not options & {"--payload", "--material", "--view-dir", "--version"}
    if command in ("carve", "demo", "batch"):
        assert {"--target", "--qr-version", "--ecc", "--px-per-module", "--spp"} <= options
    if command in ("carve", "render"):  # demo and batch take the view from the shape or placement.json
        assert "--direction" in options and "--up" in options


@pytest.mark.parametrize("argv", [
    ["carve", "m.stl", "--data", "X", "--out", "o"],
    ["render", "m.stl", "--out", "o.png", "--engine", "path"],
    ["demo"],
    ["batch", "p.csv", "--mesh", "m.stl", "--placement", "p.json", "--out", "o"],
])
@pytest.mark.parametrize("seed", [str(MAX_SEED + 1), "-1", "1.5"])
def test_a_seed_out_of_range_is_one_line_and_exit_2(argv, seed, capsys):
    # 4294967296 was a pybind11 traceback from Mitsuba's sampler (carve, render --engine path)
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--seed", seed])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and len(err.strip().splitlines()) == 1 and "seed" in err and "4294967295" in err


def test_the_largest_seed_is_accepted():
    assert PARSER.parse_args(["render", "m.stl", "--out", "o.png", "--seed", str(MAX_SEED)]).seed == MAX_SEED


@pytest.mark.parametrize("size", ["30000x30000", "8193x10", "5000x5000"])
def test_render_size_is_bounded(size, tmp_path, capsys):
    # 30000x30000 was a numpy MemoryError traceback (53.6 GiB)
    with pytest.raises(SystemExit) as exc:
        main(["render", str(tmp_path / "m.stl"), "--out", str(tmp_path / "o.png"), "--size", size])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "too large" in err and len(err.strip().splitlines()) == 1


@pytest.fixture()
def plate_file(tmp_path):
    path = tmp_path / "plate.stl"
    pocketed_plate(6.0, 6.0, 3.0, [Pocket(2.4, 2.4, 1.2, 1.2, 2.0)]).export(path)
    return path


def test_render_takes_a_calibrated_profile_file_and_up(plate_file, tmp_path, capsys):
    from dataclasses import replace

    from calib.profile import load_profile, write_profile

    mine = write_profile(replace(load_profile("pla-white-measured"), name="my-pla"), tmp_path / "my-pla.toml")
    common = ["--size", "24x16", "--rays", "8", "--json"]
    assert main(["render", str(plate_file), "--out", str(tmp_path / "mine.png"), "--profile", str(mine), *common]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["material"] == "my-pla" and summary["profile"] == str(mine)
    assert summary["schema_version"] == 1 and summary["shadowqr_version"] == tool_version()
    assert main(["render", str(plate_file), "--out", str(tmp_path / "b.png"), *common]) == 0
    capsys.readouterr()
    a, b = (cv2.imread(str(tmp_path / n), cv2.IMREAD_UNCHANGED) for n in ("mine.png", "b.png"))
    assert np.array_equal(a, b)  # the same curve, read from the file
    # --up turns the image: +X up instead of the default +Y
    assert main(["render", str(plate_file), "--out", str(tmp_path / "up.png"), "--up", "1,0,0", *common]) == 0
    assert json.loads(capsys.readouterr().out)["camera"]["up"] == pytest.approx([1.0, 0.0, 0.0])


def test_render_refuses_a_bad_profile_in_one_line(plate_file, tmp_path, capsys):
    code = main(["render", str(plate_file), "--out", str(tmp_path / "o.png"), "--profile", "no-such-profile"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("shadowqr render:") and err.count("\n") == 1
    assert not (tmp_path / "o.png").exists()


@pytest.mark.parametrize("argv, flag, words", [
    # before: "version must be in [1, 40] ...": no flag named (carve, demo, batch)
    (["carve", "m.stl", "--data", "X", "--out", "o", "--qr-version", "41"], "--qr-version", "from 1 to 40"),
    (["demo", "--qr-version", "41"], "--qr-version", "from 1 to 40"),
    # before: an empty code was carved (exit 1), and zbar's "" counted as read
    (["carve", "m.stl", "--data", "", "--out", "o"], "--data", "empty text"),
    # before: "direction is a zero vector", "scale must be a positive number"
    (["carve", "m.stl", "--data", "X", "--out", "o", "--direction", "0,0,0"], "--direction", "zero vector"),
    (["carve", "m.stl", "--data", "X", "--out", "o", "--up", "0,0,0"], "--up", "zero vector"),
    (["carve", "m.stl", "--data", "X", "--out", "o", "--scale", "-1"], "--scale", "factor > 0"),
    (["render", "m.stl", "--out", "o.png", "--light-dir", "0,0,0"], "--light-dir", "zero vector"),
    (["render", "m.stl", "--out", "o.png", "--scale", "nan"], "--scale", "factor > 0"),
    # before: "workers must be an integer >= 1", after study.json and trials.csv were written
    (["study", "quick.toml", "--out", "o", "--workers", "0"], "--workers", ">= 1"),
    (["study", "quick.toml", "--out", "o", "--trials", "0"], "--trials", ">= 1"),
    (["batch", "p.csv", "--mesh", "m.stl", "--placement", "p.json", "--out", "o", "--workers", "0"], "--workers", ">= 1"),
])
def test_a_bad_value_names_its_flag_in_one_line(argv, flag, words, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and f"argument {flag}:" in err and words in err, err
    assert len(err.strip().splitlines()) == 1 and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("option, value, flag", [
    # before: the library's parameter names, which no user typed
    ("--noise", "-1", "--noise"), ("--blur", "-1", "--blur"), ("--background", "2", "--background"),
    ("--tilt", "nan", "--tilt"), ("--supersample", "0", "--supersample"), ("--rays", "0", "--rays"),
    ("--ambient", "-1", "--ambient"),
])
def test_render_errors_name_the_flag(plate_file, tmp_path, capsys, option, value, flag):
    out = tmp_path / "o.png"
    code = main(["render", str(plate_file), "--out", str(out), "--size", "8x8", "--rays", "2", option, value])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith(f"shadowqr render: {flag} ") and err.count("\n") == 1, err
    assert not out.exists()


def test_render_out_onto_a_folder_or_under_a_file_is_refused_before_rendering(plate_file, tmp_path, capsys):
    # before: "cannot read or write .../.x.png.a3cnhsli.tmp: Is a directory", after the render
    folder = tmp_path / "x.png"
    folder.mkdir()
    assert main(["render", str(plate_file), "--out", str(folder), "--size", "8x8", "--rays", "2"]) == 2
    err = capsys.readouterr().err
    assert "is a folder; give the path of a .png file" in err and err.count("\n") == 1
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    assert main(["render", str(plate_file), "--out", str(blocker / "x.png"), "--size", "8x8", "--rays", "2"]) == 2
    err = capsys.readouterr().err
    assert f"cannot read or write {blocker}: it is a file, not a folder" in err and err.count("\n") == 1
    assert not any(folder.iterdir()) and blocker.read_text() == "x"

"""The command line's contract: one line on stderr and exit 2 for bad input, never a traceback."""

import subprocess
import sys

import pytest

from protocols.cli import COMMANDS, EXIT_BAD_INPUT, build_parser, main


def test_every_command_has_help_text():
    parser = build_parser()
    text = parser.format_help()
    for name in COMMANDS:
        assert name in text


@pytest.mark.parametrize("argv", [["no-such-command"], [], ["render"], ["render", "a.stl", "--bogus"]])
def test_usage_errors_are_one_line_and_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "error" in err


def test_project_errors_are_one_line_without_traceback(tmp_path):
    # a real process, as a user runs it: no traceback may reach stderr
    proc = subprocess.run(
        [sys.executable, "-m", "protocols.cli", "render", str(tmp_path / "missing.stl"), "--out", str(tmp_path / "x.png")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == EXIT_BAD_INPUT
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "not found" in lines[0]
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "x.png").exists()


def test_an_unwritable_output_is_one_line_and_exit_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    plate = tmp_path / "plate.stl"
    from carve.export import export_mesh
    from carve.pockets import pocketed_plate

    export_mesh(pocketed_plate(10, 10, 2), plate)
    code = main(["render", str(plate), "--out", str(blocker / "x.png"), "--size", "16x16", "--rays", "4"])
    assert code == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot" in err[0]

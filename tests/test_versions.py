"""sim.versions: one schema version, the tool version and the software versions, stamped on JSON."""

import json
from pathlib import Path

import pytest

from sim.versions import DISTRIBUTIONS, SCHEMA_VERSION, machine, software_versions, stamp, tool_version, utc_now

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


def test_tool_version_matches_pyproject():
    project = tomllib.loads((Path(__file__).parent.parent / "pyproject.toml").read_text())["project"]
    assert tool_version() == project["version"]


def test_software_versions_name_every_library_a_result_depends_on():
    versions = software_versions()
    assert set(versions) == {"python", "zbar", *DISTRIBUTIONS}
    assert versions["shadowqr"] == tool_version()
    for key in ("numpy", "embreex", "manifold3d", "mitsuba", "zxing-cpp", "pyzbar", "opencv-contrib-python-headless"):
        assert isinstance(versions[key], str) and versions[key][0].isdigit(), (key, versions[key])
    assert software_versions(["numpy", "not-a-distribution"]) == {
        "python": versions["python"], "numpy": versions["numpy"], "not-a-distribution": None}


def test_machine_and_time():
    assert machine()["cpu_count"] >= 1
    assert len(utc_now()) == len("2026-01-31T12:00:00Z") and utc_now().endswith("Z")


def test_stamp_puts_versions_first_and_keeps_a_files_own_schema():
    obj = {"payload": "HI", "n": 1}
    stamped = stamp(obj)
    assert list(stamped)[:2] == ["schema_version", "shadowqr_version"]
    assert stamped["schema_version"] == SCHEMA_VERSION == 1 and stamped["shadowqr_version"] == tool_version()
    assert obj == {"payload": "HI", "n": 1}  # not changed in place
    assert stamp({"schema_version": 7})["schema_version"] == 7
    json.dumps(stamped)
    with pytest.raises(TypeError):
        stamp([1, 2])

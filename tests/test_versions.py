"""sim.versions: one schema version, the tool version and the software versions, stamped on JSON."""

import json

import pytest

from sim.versions import SCHEMA_VERSION, SOFTWARE, software_versions, stamp, tool_version


def test_tool_version_matches_pyproject():
    from pathlib import Path

    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    project = tomllib.loads((Path(__file__).parent.parent / "pyproject.toml").read_text())["project"]
    assert tool_version() == project["version"]


def test_software_versions_names_every_library():
    versions = software_versions()
    assert set(versions) == {"shadowqr", "zbar", *SOFTWARE}
    assert versions["shadowqr"] == tool_version()
    # the libraries the project installs are all found
    for key in ("numpy", "embreex", "manifold3d", "mitsuba", "zxing-cpp", "opencv"):
        assert isinstance(versions[key], str) and versions[key][0].isdigit(), (key, versions[key])
    versions["numpy"] = "changed"
    assert software_versions()["numpy"] != "changed"  # a fresh dict each call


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

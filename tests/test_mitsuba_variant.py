"""Which Mitsuba variant sim.path picks: llvm where an LLVM Dr.Jit can use is installed."""

from __future__ import annotations

import os

import sim.path as path


def _libraries(tmp_path, names):
    for name in names:
        (tmp_path / name).write_bytes(b"")
    return (str(tmp_path / "libLLVM*.so*"),)


def test_the_newest_llvm_of_a_usable_major_version_is_found(tmp_path, monkeypatch):
    monkeypatch.setattr(path, "LLVM_GLOBS", _libraries(tmp_path, ["libLLVM-15.so", "libLLVM-19.so", "libLLVM-20.so.1"]))
    assert path._llvm_library() == str(tmp_path / "libLLVM-20.so.1")


def test_llvm_older_than_the_minimum_is_never_used(tmp_path, monkeypatch):
    monkeypatch.setattr(path, "LLVM_GLOBS", _libraries(tmp_path, ["libLLVM-14.so", "libLLVM-15.so.1"]))
    # empty (unset for mitsuba_variant, which sets it) and put back after: a bare delenv of an
    # unset variable records nothing, and the fake library would stay for later renders
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "")
    monkeypatch.delenv("SHADOWQR_MITSUBA_VARIANT", raising=False)
    assert path._llvm_library() is None
    assert path.mitsuba_variant() == path.MITSUBA_VARIANT == "scalar_rgb"


def test_a_found_llvm_selects_the_llvm_variant_and_tells_drjit_where_it_is(tmp_path, monkeypatch):
    monkeypatch.setattr(path, "LLVM_GLOBS", _libraries(tmp_path, ["libLLVM-19.so"]))
    # empty (unset for mitsuba_variant, which sets it) and put back after: a bare delenv of an
    # unset variable records nothing, and the fake library would stay for later renders
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "")
    monkeypatch.delenv("SHADOWQR_MITSUBA_VARIANT", raising=False)
    assert path.mitsuba_variant() == path.LLVM_VARIANT
    assert os.environ["DRJIT_LIBLLVM_PATH"] == str(tmp_path / "libLLVM-19.so")


def test_the_environment_forces_a_variant(monkeypatch):
    monkeypatch.setenv("SHADOWQR_MITSUBA_VARIANT", "scalar_rgb")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "/nowhere/libLLVM-19.so")
    assert path.mitsuba_variant() == "scalar_rgb"


def test_a_preload_starts_one_thread_and_the_render_finds_mitsuba_loaded():
    import sys

    import pytest

    if not path.mitsuba_available():
        pytest.skip("Mitsuba 3 is not installed")
    path.preload_mitsuba()
    path.preload_mitsuba()
    assert len(path._PRELOAD) == 1
    path._PRELOAD[0].join(timeout=120)
    assert not path._PRELOAD[0].is_alive()
    assert path.load_mitsuba() is sys.modules["mitsuba"]
    assert path.load_mitsuba().variant() == path.mitsuba_variant()

"""Fixtures every test file may use: the shared test data beside the repo.

The meshes and photos the tests read live in ``../shared`` (``shared/meshes``,
``shared/photos``), beside the repository, not in it; a test that needs one asks for the
``shared`` fixture and is skipped, saying what is missing, where that folder or file is
absent. Small data a test owns is made in the test (or lives in ``data_fixtures/``).
"""

from __future__ import annotations

from pathlib import Path

import pytest

#: The shared test data: a ``shared/`` folder beside the repository.
SHARED_DIR = Path(__file__).resolve().parents[2] / "shared"


class SharedData:
    """Paths into the shared test data; a missing one skips the test that asked for it."""

    def __init__(self, root: Path):
        self.root = root

    def path(self, *parts: str) -> Path:
        """``root / parts``; skips the calling test, naming the path, when it is absent."""
        path = self.root.joinpath(*parts)
        if not path.exists():
            pytest.skip(f"../shared/{'/'.join(parts)} is absent (the shared test data beside the repo)")
        return path

    def mesh(self, name: str) -> Path:
        """A mesh of ``shared/meshes``."""
        return self.path("meshes", name)

    def photos(self, *parts: str) -> Path:
        """A photo, or a folder of them, under ``shared/photos``."""
        return self.path("photos", *parts)


@pytest.fixture(scope="session")
def shared() -> SharedData:
    """The shared test data (``../shared``); skips when the folder is absent."""
    if not SHARED_DIR.is_dir():
        pytest.skip(f"{SHARED_DIR} is absent: the meshes and photos the tests read live in a shared/ folder "
                    "beside the repository")
    return SharedData(SHARED_DIR)

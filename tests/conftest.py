"""Suite-wide setup: the terrain disk cache (:mod:`gcs.terrain_cache`) of this test session
lies in a temporary folder, so the suite never reads a user's cache (a stale entry would hide a
change) nor leaves worlds in it; subprocesses (``outrider sim``, experiment workers) inherit it."""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

_made: list[str] = []


def pytest_configure(config: pytest.Config) -> None:
    if "OUTRIDER_CACHE_DIR" not in os.environ:
        folder = tempfile.mkdtemp(prefix="outrider-test-cache-")
        _made.append(folder)
        os.environ["OUTRIDER_CACHE_DIR"] = folder


def pytest_unconfigure(config: pytest.Config) -> None:
    for folder in _made:
        shutil.rmtree(folder, ignore_errors=True)

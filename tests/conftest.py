"""Shared fixtures.

Real logs live outside the repository, in ``../shared/data`` beside the clone (or where the
``SFDIA_SHARED_DATA`` environment variable points); tests that need them skip, saying why, where
that folder is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path | None:
    env = os.environ.get("SFDIA_SHARED_DATA")
    cand = Path(env) if env else REPO.parent / "shared" / "data"
    return cand if cand.is_dir() else None


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of the shared real-data folder; skips the test where it is absent."""
    d = shared_data_dir()
    if d is None:
        pytest.skip("real data folder ../shared/data is absent (set SFDIA_SHARED_DATA to point at it)")
    return d


@pytest.fixture(scope="session")
def hdde9():
    from sfdia.signals import load_config

    return load_config("hdde9")

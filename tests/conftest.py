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


@pytest.fixture(scope="session")
def small_hdde9_model():
    """A small hdde9 model of the built-in engine (30 min of training cycle at 5 Hz, one
    hyper-parameter point, ``ours`` thresholds): enough for fault codes and plumbing tests.
    The same (cached) model as the real-time tests' ``trained_model``."""
    from realtime.run_support import trained_model  # tests/ is on sys.path (this file's folder)

    return trained_model()


@pytest.fixture(scope="session")
def messages():
    """A small synthetic J1939 bus recording with known values (``tests/j1939/synth.py``)."""
    from j1939.synth import synthetic_messages

    return synthetic_messages()


@pytest.fixture
def bad_protocols(monkeypatch):
    """``sfdiadeny://`` (a store that refuses every request, as a bucket without the right
    permissions does) and ``sfdiamissing://`` (a backend whose package is not installed: fsspec
    knows it, its import fails), registered for one test."""
    from fsspec.implementations.memory import MemoryFileSystem
    from fsspec.registry import _registry, known_implementations

    class DenyFS(MemoryFileSystem):
        protocol = "sfdiadeny"

        def info(self, path, **kwargs):
            raise PermissionError(f"AccessDenied: {path}")

        def isdir(self, path):
            raise PermissionError(f"AccessDenied: {path}")

    monkeypatch.setitem(_registry, "sfdiadeny", DenyFS)
    monkeypatch.setitem(known_implementations, "sfdiamissing",
                        {"class": "sfdia_no_such_backend.FileSystem",
                         "err": "Install sfdia-no-such-backend to access sfdiamissing"})

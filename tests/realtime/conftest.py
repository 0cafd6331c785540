"""Fixtures of the real-time tests."""

from __future__ import annotations

import pytest

from .synth import synthetic_messages


@pytest.fixture(scope="session")
def messages():
    return synthetic_messages()

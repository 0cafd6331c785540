"""Session fixtures of the plant tests: one hot WHTC run (and its BP-failure twin) shared by all."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def hot_whtc():
    """The nominal engine over the hot WHTC, 10 Hz, open loop, seed 0."""
    from sfdia.plant import simulate

    return simulate("whtc", rate_hz=10.0, seed=0)


@pytest.fixture(scope="session")
def hot_whtc_bp_step():
    """The same run with the seed's BP failure (FM1, +107.085 kPa at 200 s) fed to the EMS."""
    from sfdia.faults import parse_fault_spec
    from sfdia.plant import simulate

    return simulate("whtc", rate_hz=10.0, seed=0, faults=[parse_fault_spec("BP:step:200:107.085")])

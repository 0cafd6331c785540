"""Synthetic scheme traces whose metrics are known by construction."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.evaluation.trace import SchemeTrace

NAMES = ["AT", "BP", "CT", "RPM"]
MONITORED = ["BP", "CT"]
RATE = 10.0


def blank_trace(duration_s: float = 600.0, rate: float = RATE) -> SchemeTrace:
    """A healthy run: nothing accommodated, learning on, S = V = true value."""
    t = np.arange(round(duration_s * rate)) / rate
    n, m, k = t.size, len(NAMES), len(MONITORED)  # noqa: F841  (m documents the shape)
    y = np.column_stack([20 + 0 * t, 150 + 50 * np.sin(t / 40), 85 + 5 * np.sin(t / 90),
                         1200 + 300 * np.sin(t / 25)])
    zeros = np.zeros((n, k))
    return SchemeTrace(
        t=t, names=list(NAMES), monitored=list(MONITORED), S=y.copy(), V=y.copy(),
        A=y[:, [1, 2]].copy(), G=y[:, [1, 2]].copy(), R=zeros.copy(), R_fast=zeros.copy(),
        R_slow=zeros.copy(), LE=np.ones((n, k), bool), AE=np.zeros((n, k), bool),
        latched=np.zeros((n, k), bool), learning=np.ones(n, bool),
        T_fast=np.array([34.851, 3.432]), T_slow=np.array([38.020, 3.588]),
        T_release=np.array([30.0, 3.0]),
    )


def set_on(trace: SchemeTrace, arr: str, sensor: str | None, a: float, b: float | None,
           value: bool = True) -> None:
    """Set flag ``arr`` of ``sensor`` (None: the 1-D learning flag) to ``value`` on [a, b)."""
    t = trace.t
    m = (t >= a - 1e-9) & ((t < b - 1e-9) if b is not None else True)
    x = getattr(trace, arr)
    if sensor is None:
        x[m] = value
    else:
        x[m, trace.monitored_index(sensor)] = value


@pytest.fixture(name="blank_trace", scope="session")
def _blank_trace_factory():
    """The :func:`blank_trace` factory, for tests that need their own length or rate."""
    return blank_trace


@pytest.fixture(name="set_on", scope="session")
def _set_on():
    return set_on


@pytest.fixture
def trace() -> SchemeTrace:
    return blank_trace()


@pytest.fixture
def true_values(trace) -> np.ndarray:
    return trace.S.copy()


def toy_scheme(faults, duration_s: float = 600.0, seed: int = 0):
    """A small stand-in for the scheme (residual filters, hysteresis, latching at the third episode)
    so plots and result files can be checked on a run that looks like the real thing.

    Returns (trace, true_values).
    """
    from sfdia.faults import inject

    tr = blank_trace(duration_s)
    rng = np.random.default_rng(seed)
    y = tr.S.copy()
    S = inject(tr.t, y, tr.names, faults, seed=seed)
    dt = 1.0 / RATE
    a_f, a_s = np.exp(-1.0 * dt), np.exp(-0.3 * dt)  # seed Table 8 bandwidths, exact discretisation
    k = len(tr.monitored)
    cols = [tr.sensor_index(s) for s in tr.monitored]
    scale = np.array([4.0, 0.4])
    G = y[:, cols] + scale * rng.standard_normal((tr.n, k))
    A = y[:, cols] + 0.5 * scale * rng.standard_normal((tr.n, k))
    R = S[:, cols] - G
    rf = np.zeros(k)
    rs = np.zeros(k)
    on = np.zeros(k, bool)
    count = np.zeros(k, int)
    latched = np.zeros(k, bool)
    for j in range(tr.n):
        r = np.nan_to_num(R[j])
        rf = a_f * rf + (1 - a_f) * r
        rs = a_s * rs + (1 - a_s) * r
        le = np.abs(rf) < tr.T_fast
        start = ~on & (np.abs(rs) > tr.T_slow)
        count += start
        on = (on | start) & ~(np.abs(rs) < tr.T_release) | latched
        latched |= on & (count >= 3)
        tr.R_fast[j], tr.R_slow[j], tr.LE[j], tr.AE[j], tr.latched[j] = rf, rs, le, on, latched
        tr.learning[j] = le.all() and not latched.any()
    tr.S, tr.G, tr.A, tr.R = S, G, A, R
    V = S.copy()
    V[:, cols] = np.where(tr.AE, A, S[:, cols])
    tr.V = V
    return tr, y


@pytest.fixture(name="toy_scheme", scope="session")
def _toy_scheme():
    return toy_scheme

"""A small synthetic multichannel process for tests, examples and benchmarks.

Four trusted signals (two smooth random drivers "load" and "speed", and two signals derived from
them) and three monitored ones that depend on them nonlinearly, one through a slow thermal lag, with
Gaussian noise: enough structure for analytical redundancy, cheap to generate, fully seeded.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from sfdia.io.table import Table
from sfdia.signals import SensorConfig, SensorSpec


def synthetic_config() -> SensorConfig:
    s = (
        SensorSpec("LOAD", "%", -10.0, 110.0, "trusted"),
        SensorSpec("SPEED", "rpm", 0.0, 3000.0, "trusted"),
        SensorSpec("TURBO", "rev/s", 0.0, 3000.0, "trusted"),
        SensorSpec("OILT", "degC", -40.0, 160.0, "trusted"),
        SensorSpec("PRES", "kPa", 0.0, 500.0, "monitored"),
        SensorSpec("TEMP", "degC", -40.0, 150.0, "monitored"),
        SensorSpec("FUELP", "kPa", 0.0, 1000.0, "monitored"),
    )
    return SensorConfig("synthetic", s, "synthetic test process")


def _smooth(rng: np.random.Generator, n: int, rate_hz: float, tau_s: float) -> np.ndarray:
    a = np.exp(-1.0 / (rate_hz * tau_s))
    x = lfilter([1 - a], [1, -a], rng.standard_normal(n) * np.sqrt((1 + a) / (1 - a)))
    x = lfilter([1 - a], [1, -a], x)
    return (x - x.min()) / max(np.ptp(x), 1e-12)


def synthetic_table(duration_s: float, rate_hz: float = 5.0, seed: int = 0) -> Table:
    rng = np.random.default_rng(seed)
    n = round(duration_s * rate_hz)
    t = np.arange(n) / rate_hz
    load = _smooth(rng, n, rate_hz, 8.0)
    speed = _smooth(rng, n, rate_hz, 12.0)
    turbo = 200 + 1500 * load * (0.4 + 0.6 * speed)
    a = np.exp(-1.0 / (rate_hz * 60.0))
    heat = lfilter([1 - a], [1, -a], load, zi=[a * load[0]])[0]
    oilt = 80 + 25 * heat
    pres = 100 + 200 * load * (0.3 + 0.7 * speed) ** 1.5
    temp = 82 + 0.6 * (oilt - 80) + 4 * load
    fuelp = 350 + 150 * speed - 40 * load
    cols = {
        "LOAD": 100 * load + rng.normal(0, 0.5, n),
        "SPEED": 600 + 1400 * speed + rng.normal(0, 2, n),
        "TURBO": turbo + rng.normal(0, 5, n),
        "OILT": oilt + rng.normal(0, 0.1, n),
        "PRES": pres + rng.normal(0, 1.0, n),
        "TEMP": temp + rng.normal(0, 0.05, n),
        "FUELP": fuelp + rng.normal(0, 3.0, n),
    }
    cfg = synthetic_config()
    return Table.from_arrays(t, cols, {s.name: s.unit for s in cfg.sensors},
                             meta={"source": f"synthetic(seed={seed})"})

"""The engine's nine sensors: lag, noise, calibration offset, optional J1939 quantisation.

Order and units are those of ``sfdia/configs/hdde9.toml``: AT BP OP OT CT FP BT RPM VTS.
A reading is  y = lag(true) + offset + noise  (seed eq. 12: S = Y + v), optionally rounded to the
sensor's J1939 resolution (``docs/j1939.md``). The first-order lag is integrated inside the compiled
loop at the internal step (exact exponential factor), so it does not depend on the output rate.

Noise: Gaussian white per sample with standard deviation ``noise_sd``; the coolant sensor also has a
slow coloured component (first-order filtered noise, ``CT_OSC_SD``, ``CT_OSC_TAU``) for the small
oscillation the seed saw in its CT data (seed §5.1). FP is the noisiest channel (pump pulsation), as
in the seed. Noise is drawn from a seeded generator for the whole run, so stepping the simulator
sample by sample gives exactly the numbers of a batch run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

SENSOR_NAMES: tuple[str, ...] = ("AT", "BP", "OP", "OT", "CT", "FP", "BT", "RPM", "VTS")
SENSOR_UNITS: dict[str, str] = {
    "AT": "degC", "BP": "kPa", "OP": "kPa", "OT": "degC", "CT": "degC", "FP": "kPa",
    "BT": "degC", "RPM": "rpm", "VTS": "rev/s",
}
N_SENSORS = len(SENSOR_NAMES)


@dataclass(frozen=True)
class SensorModel:
    """Lag time constant [s], white-noise standard deviation and J1939 resolution per sensor."""

    name: str
    tau_s: float
    noise_sd: float
    resolution: float


SENSOR_MODELS: tuple[SensorModel, ...] = (
    SensorModel("AT", 8.0, 0.15, 1.0),
    SensorModel("BP", 0.05, 1.0, 2.0),
    SensorModel("OP", 0.10, 3.0, 4.0),
    SensorModel("OT", 4.0, 0.2, 0.03125),
    SensorModel("CT", 3.0, 0.15, 1.0),
    SensorModel("FP", 0.10, 5.0, 4.0),
    SensorModel("BT", 1.5, 0.3, 1.0),
    SensorModel("RPM", 0.02, 2.0, 0.125),
    SensorModel("VTS", 0.05, 2.0, 4.0 / 60.0),
)
#: coloured (slow) component of the CT reading
CT_OSC_SD = 0.35
CT_OSC_TAU = 25.0
CT_INDEX = SENSOR_NAMES.index("CT")


def lag_tau() -> np.ndarray:
    return np.array([s.tau_s for s in SENSOR_MODELS])


def resolutions() -> np.ndarray:
    return np.array([s.resolution for s in SENSOR_MODELS])


def make_noise(n: int, rate_hz: float, seed: int, enabled: bool = True) -> np.ndarray:
    """Measurement noise for ``n`` output samples, (n, 9) float64; zeros when disabled."""
    if not enabled:
        return np.zeros((n, N_SENSORS))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5E45]))
    sd = np.array([s.noise_sd for s in SENSOR_MODELS])
    noise = rng.standard_normal((n, N_SENSORS)) * sd
    # coloured CT component: stationary AR(1) with time constant CT_OSC_TAU
    a = float(np.exp(-1.0 / (rate_hz * CT_OSC_TAU)))
    drive = rng.standard_normal(n) * CT_OSC_SD * np.sqrt(1.0 - a * a)
    noise[:, CT_INDEX] += _ar1(drive, a, rng.standard_normal() * CT_OSC_SD)
    return noise


@njit(cache=True)
def _ar1(e: np.ndarray, a: float, x0: float) -> np.ndarray:
    out = np.empty_like(e)
    x = x0
    for i in range(e.size):
        x = a * x + e[i]
        out[i] = x
    return out


@njit(cache=True)
def read_sensors(
    lagged: np.ndarray, offsets: np.ndarray, noise_row: np.ndarray, res: np.ndarray,
    quantise: bool, out: np.ndarray,
) -> None:
    """Readings from the lagged true values: + offset + noise, optionally quantised."""
    for i in range(lagged.size):
        y = lagged[i] + offsets[i] + noise_row[i]
        if quantise:
            y = np.floor(y / res[i] + 0.5) * res[i]
        out[i] = y

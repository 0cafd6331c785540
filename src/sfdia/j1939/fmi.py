"""Choosing the J1939 failure mode identifier (FMI) from the nature of a sensor failure.

When the scheme declares a monitored sensor failed, its DM1 entry needs an FMI that says *how* it
failed. :func:`choose_fmi` looks at the window since the failure was declared: the measured values
``y``, the scheme's estimate ``ŷ`` of the true value (the approximation bank's output in the seed)
and the residual ``e = y − ŷ``, in this order:

=====================================================  ======  ==================================
finding                                                FMI     meaning (SAE J1939-73)
=====================================================  ======  ==================================
message stopped arriving (``Reason.TIMEOUT``)          9       abnormal update rate
error / not available / reserved raw values received   19      received network data in error
measured above / below the sensor's valid range        0 / 1   above / below normal, most severe
stuck (``y`` constant while ``ŷ`` moves), or noisy:    2       data erratic, intermittent or
the residual's sample-to-sample roughness exceeds              incorrect
``erratic_ratio`` times its systematic part (noise
burst, spikes)
residual grows steadily with time (linear fit in t)    20/21   data drifted high / low
residual proportional to the value (fit against ŷ)     13      out of calibration (gain error)
a steady offset, ≥ ``severe_frac`` of the span         16/18   above / below normal, moderately
a steady offset, smaller                               15/17   above / below normal, least severe
=====================================================  ======  ==================================

Pure functions over NumPy arrays; nothing here talks to a bus.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from sfdia.j1939.codec import Reason
from sfdia.signals import SensorSpec


class Nature(enum.Enum):
    """What kind of failure a sensor shows."""

    TIMEOUT = "message timed out"
    NETWORK_ERROR = "error / not-available values received"
    ABOVE_RANGE = "above the valid range"
    BELOW_RANGE = "below the valid range"
    ERRATIC = "erratic / noisy"
    STUCK = "stuck"
    DRIFT_HIGH = "drifting high"
    DRIFT_LOW = "drifting low"
    GAIN = "gain (calibration) error"
    BIAS_HIGH = "offset high"
    BIAS_LOW = "offset low"


FMI_ABOVE_SEVERE, FMI_BELOW_SEVERE, FMI_ERRATIC = 0, 1, 2
FMI_UPDATE_RATE, FMI_RATE_OF_CHANGE, FMI_CALIBRATION = 9, 10, 13
FMI_ABOVE_LEAST, FMI_ABOVE_MODERATE, FMI_BELOW_LEAST, FMI_BELOW_MODERATE = 15, 16, 17, 18
FMI_NETWORK_ERROR, FMI_DRIFT_HIGH, FMI_DRIFT_LOW = 19, 20, 21


@dataclass(frozen=True)
class FmiChoice:
    fmi: int
    nature: Nature
    detail: str = ""


def _r2(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Coefficient of determination and slope of the least-squares line y ~ a + b·x."""
    xc, yc = x - x.mean(), y - y.mean()
    sxx, syy = float(xc @ xc), float(yc @ yc)
    if sxx <= 0 or syy <= 0:
        return 0.0, 0.0
    sxy = float(xc @ yc)
    return sxy * sxy / (sxx * syy), sxy / sxx


def choose_fmi(
    spec: SensorSpec,
    measured: np.ndarray | None = None,
    estimate: np.ndarray | None = None,
    t: np.ndarray | None = None,
    reason: Reason | int = Reason.OK,
    *,
    erratic_ratio: float = 1.0,
    fit_r2: float = 0.6,
    severe_frac: float = 0.1,
) -> FmiChoice:
    """FMI of a failed sensor from the window since the failure (see the module docstring).

    ``measured`` and ``estimate`` are the sensor's values and the scheme's estimates over the
    window (same length; NaN samples are left out), ``t`` their times (default: sample index),
    ``reason`` the sampler's reason for the latest sample.
    """
    reason = Reason(int(reason))
    if reason == Reason.TIMEOUT:
        return FmiChoice(FMI_UPDATE_RATE, Nature.TIMEOUT)
    if reason in (Reason.ERROR, Reason.NOT_AVAILABLE, Reason.RESERVED, Reason.SHORT_FRAME):
        return FmiChoice(FMI_NETWORK_ERROR, Nature.NETWORK_ERROR, reason.text)
    if measured is None:
        return FmiChoice(FMI_ERRATIC, Nature.ERRATIC, "no values")
    y = np.asarray(measured, dtype=np.float64)
    yh = np.asarray(estimate, dtype=np.float64) if estimate is not None else np.full_like(y, np.nan)
    tt = np.asarray(t, dtype=np.float64) if t is not None else np.arange(y.size, dtype=np.float64)
    ok = np.isfinite(y)
    if not ok.any():
        return FmiChoice(FMI_ERRATIC, Nature.ERRATIC, "no valid values in the window")
    yv = y[ok]
    above, below = np.mean(yv > spec.hi), np.mean(yv < spec.lo)
    if above >= 0.5:
        return FmiChoice(FMI_ABOVE_SEVERE, Nature.ABOVE_RANGE,
                         f"{above:.0%} of samples > {spec.hi}")
    if below >= 0.5:
        return FmiChoice(FMI_BELOW_SEVERE, Nature.BELOW_RANGE,
                         f"{below:.0%} of samples < {spec.lo}")
    both = ok & np.isfinite(yh)
    if both.sum() < 3:
        return FmiChoice(FMI_ERRATIC, Nature.ERRATIC, "too few samples with an estimate")
    y, yh, tt = y[both], yh[both], tt[both]
    e = y - yh
    span = spec.span
    mean = float(e.mean())
    rough = float(np.std(np.diff(e)) / math.sqrt(2.0))  # ≈ the noise level of e, blind to trends
    floor = 1e-3 * span
    if np.ptp(y) <= floor and np.ptp(yh) > 10 * floor:
        return FmiChoice(FMI_ERRATIC, Nature.STUCK, f"constant at {y[-1]:.4g}")
    # the systematic part of e: what is left of its RMS once the sample-to-sample noise is removed
    smooth = math.sqrt(max(float(np.mean(e * e)) - rough * rough, 0.0))
    if rough > max(erratic_ratio * smooth, floor):
        return FmiChoice(FMI_ERRATIC, Nature.ERRATIC, f"roughness {rough:.3g} vs {smooth:.3g}")
    r2_t, slope_t = _r2(tt, e)
    r2_g, _ = _r2(yh, e) if np.std(yh) > 0.02 * span else (0.0, 0.0)
    grows = slope_t * mean > 0 and abs(slope_t) * np.ptp(tt) > 0.5 * abs(mean)
    if r2_t >= fit_r2 and grows and r2_t >= r2_g:
        hi = slope_t > 0
        return FmiChoice(FMI_DRIFT_HIGH if hi else FMI_DRIFT_LOW,
                         Nature.DRIFT_HIGH if hi else Nature.DRIFT_LOW, f"{slope_t:.3g}/s")
    # e = y − ŷ also correlates with ŷ when y does not follow ŷ at all (a step on a moving
    # engine: y flat, ŷ moving, slope −1); a gain error needs y ≈ b·ŷ + c with 0.5 ≤ b ≤ 2
    if r2_g >= fit_r2 and follows(y, yh, fit_r2):
        return FmiChoice(FMI_CALIBRATION, Nature.GAIN, f"r2 {r2_g:.2f} against the estimate")
    severe = abs(mean) >= severe_frac * span
    if mean > 0:
        return FmiChoice(FMI_ABOVE_MODERATE if severe else FMI_ABOVE_LEAST, Nature.BIAS_HIGH,
                         f"+{mean:.4g} {spec.unit}")
    return FmiChoice(FMI_BELOW_MODERATE if severe else FMI_BELOW_LEAST, Nature.BIAS_LOW,
                     f"{mean:.4g} {spec.unit}")


def follows(y: np.ndarray, a: np.ndarray, r2_min: float = 0.6) -> bool:
    """True if the measurement follows the estimate as a gain error would: y ≈ b·a + c with a
    good fit (R² ≥ ``r2_min``) and 0.5 ≤ b ≤ 2."""
    ok = np.isfinite(y) & np.isfinite(a)
    if ok.sum() < 3:
        return False
    yc, ac = y[ok] - y[ok].mean(), a[ok] - a[ok].mean()
    saa, syy = float(ac @ ac), float(yc @ yc)
    if saa <= 0 or syy <= 0:
        return False
    say = float(ac @ yc)
    b = say / saa
    return say * say / (saa * syy) >= r2_min and 0.5 <= b <= 2.0


#: reasons of an invalid value whose nature is the FMI (error, not available, timeout, …)
BAD_REASONS = (Reason.ERROR, Reason.NOT_AVAILABLE, Reason.RESERVED, Reason.SHORT_FRAME,
               Reason.TIMEOUT)


class FmiTracker:
    """Recent samples of one monitored sensor, and the FMI of its current episode: the live
    core's (:class:`sfdia.realtime.monitor.ValidationCore`) and ``sfdia validate``'s one rule.

    ``push`` every sample; ``declare`` at the start of an episode chooses from the window since
    the estimated onset (back from the newest sample while a filtered residual is above half its
    threshold; at most ``lookback_s``), or from the reason of an invalid value; ``update`` chooses
    once more ``settle_s`` later over the longer window, then keeps it; ``release`` at its end."""

    def __init__(self, spec: SensorSpec, T_fast: float, T_slow: float, rate_hz: float,
                 lookback_s: float, settle_s: float) -> None:
        self.spec = spec
        self.Tf, self.Ts = float(T_fast), float(T_slow)
        self.n = max(8, math.ceil(lookback_s * rate_hz) + 1)
        self.t = np.full(self.n, np.nan)
        self.y = np.full(self.n, np.nan)
        self.a = np.full(self.n, np.nan)
        self.hot = np.zeros(self.n, dtype=bool)
        self.k = 0  # samples pushed
        self.settle_s = settle_s
        self.choice: FmiChoice | None = None
        self.t_declared = math.nan
        self.k_onset = 0
        self.frozen = False

    def push(self, t: float, y: float, a: float, rf: float, rs: float) -> None:
        j = self.k % self.n
        self.t[j], self.y[j], self.a[j] = t, y, a
        self.hot[j] = bool(abs(rf) >= 0.5 * self.Tf or abs(rs) >= 0.5 * self.Ts)
        self.k += 1

    def _window(self, k0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k0 = max(k0, self.k - self.n, 0)
        idx = np.arange(k0, self.k) % self.n
        return self.y[idx], self.a[idx], self.t[idx]

    def declare(self, t: float, reason: Reason) -> FmiChoice:
        self.t_declared = t
        if reason in BAD_REASONS:
            self.choice = choose_fmi(self.spec, reason=reason)
            self.frozen = True  # the reason is the nature: keep it for the episode
            return self.choice
        # onset: back from the newest sample while the residuals are high
        k = self.k - 1
        lim = max(self.k - self.n, 0)
        while k - 1 >= lim and self.hot[(k - 1) % self.n]:
            k -= 1
        self.k_onset = min(k, self.k - 3)
        self.choice = self._choose()
        self.frozen = False
        return self.choice

    def _choose(self) -> FmiChoice:
        y, a, tt = self._window(self.k_onset)
        return choose_fmi(self.spec, y, a, tt)

    def update(self, t: float) -> FmiChoice | None:
        if self.choice is not None and not self.frozen and t - self.t_declared >= self.settle_s:
            self.choice = self._choose()
            self.frozen = True
        return self.choice

    def release(self) -> None:
        self.choice = None
        self.frozen = False

"""The engine simulator: step it sample by sample (closed loop) or run a whole cycle (open loop).

Signal flow per output sample, as in the seed's test cell::

    plant --(lag, noise, offsets)--> measure() --> [faults] --> [SFDIA] --> ems_view --> advance()
                                                                                   EMS --> actuators

:class:`EngineSimulator` holds the compiled plant's state. ``measure()`` gives the readings at the
current sample, ``true_values()`` the noise-, lag- and fault-free values, ``advance(view)`` integrates
one output period with the EMS reading ``view`` (held over the period). Everything is recorded;
``table()`` returns it as a :class:`sfdia.io.table.Table`. Stepping with ``advance(measure())`` gives
exactly the numbers of the one-call open-loop path ``run()`` (same seeded noise, same kernel).

:func:`simulate` is the open-loop convenience with optional failure injection between the sensors
and the EMS (the EMS sees the faulty sensor: a failure without SFDIA).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from sfdia import __version__
from sfdia.errors import ConfigError, SfdiaError
from sfdia.io.table import Table
from sfdia.plant import integrate as I
from sfdia.plant.cycles import Cycle, make_cycle
from sfdia.plant.ems import C_LASTV, C_STEP, N_CTL, EmsRangeCheck, ems_vector
from sfdia.plant.params import default_parameters, idx, to_vector
from sfdia.plant.sensors import (
    SENSOR_NAMES,
    SENSOR_UNITS,
    lag_tau,
    make_noise,
    read_sensors,
    resolutions,
)
from sfdia.plant.variants import Variant, resolve_variant
from sfdia.rates import PLANT_RATE, check_rate

#: channels the engine provides beyond its nine sensors: read by a model that asks for them (e.g.
#: the ``hdde10`` configuration), never fed to the EMS. AP: the barometric (ambient) pressure,
#: J1939 SPN 108 in PGN 65269 — an accurate sensor (noise 0.1 kPa, J1939 resolution 0.5 kPa)
AUX_NAMES: tuple[str, ...] = ("AP",)
AUX_UNITS: dict[str, str] = {"AP": "kPa"}
AP_NOISE_SD = 0.1
AP_RESOLUTION = 0.5
DEFAULT_AMBIENT_C = 25.0
DEFAULT_AMBIENT_KPA = 101.3
#: hot-engine initial thermal state (a hot start: thermostat regulating)
HOT_COOLANT_C = 86.0
HOT_OIL_C = 92.0
PRECONDITION_S = 20.0


def stop_fraction(params: Mapping[str, float], stop_s: float) -> float:
    """The share of a hot engine's excess over ambient left after a stop of ``stop_s`` seconds,
    exp(−stop_s / τ) with τ = C_cool / UA_loss, the coolant circuit's own capacity and its block
    convection to ambient (docs/plant.md): with the engine off neither the pump nor the fan
    moves heat, so the block's convection alone cools it (the built-in engine: τ = 5 000 s, a
    quarter of the excess left after two hours). Oil and intake manifold sit in the same block
    and cool with it (one lumped time constant)."""
    tau = float(params["C_cool"]) / float(params["UA_loss"])
    return math.exp(-float(stop_s) / tau)


def _finite(name: str, v: Any, lo: float | None = None, hi: float | None = None) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected a number, got {v!r}") from None
    if not math.isfinite(f) or (lo is not None and f < lo) or (hi is not None and f > hi):
        rng = f" in [{lo}, {hi}]" if lo is not None and hi is not None else ""
        raise ConfigError(f"{name}: expected a finite number{rng}, got {v!r}")
    return f


def _engine_parameters(params: Mapping[str, float] | None) -> dict[str, float]:
    """The engine's default parameters with ``params`` over them (by name; one ConfigError for a
    name the engine does not have)."""
    base = default_parameters()
    if params:
        unknown = set(params) - set(base)
        if unknown:
            raise ConfigError(f"unknown engine parameter(s) {', '.join(sorted(unknown))}")
        base.update({k: float(v) for k, v in params.items()})
    return base


def _range_check(ems_range_check: bool | Mapping[str, Any]) -> EmsRangeCheck | None:
    """The EMS's out-of-range voltage check of ``EngineSimulator(ems_range_check=...)``."""
    if ems_range_check is True:
        from sfdia.electrical import SEED_ELECTRICAL

        return EmsRangeCheck(list(SENSOR_NAMES), dict(SEED_ELECTRICAL))
    if isinstance(ems_range_check, Mapping):
        return EmsRangeCheck(list(SENSOR_NAMES), dict(ems_range_check))
    if ems_range_check is not False:
        raise ConfigError(f"ems_range_check: expected true, false or a table of transfer "
                          f"functions, got {ems_range_check!r}")
    return None


class EngineSimulator:
    """The built-in heavy-duty diesel in its test cell, one output sample at a time.

    ``cycle`` is a :class:`Cycle` or a name for :func:`make_cycle` (drawn with ``seed``).
    ``ambient_c``/``ambient_kpa`` None: the cycle's ambient schedule if it has one, else 25 °C and
    101.3 kPa; a number overrides the schedule with a constant. ``variant``: see
    :func:`sfdia.plant.variants.resolve_variant`. ``cold_start``: the engine starts soaked at
    ambient (otherwise hot: coolant 86 °C, oil 92 °C). ``stop_s``: the engine stood this long,
    switched off, after running hot (:func:`stop_fraction`; 0: a hot start, ``inf``: the same as
    ``cold_start``). ``params`` / ``ems_params`` override single
    engine / EMS parameters by name. ``dt_s`` is the internal integration step (≤ 1 ms).
    """


    def __init__(
        self,
        cycle: Cycle | str = "whtc",
        rate_hz: float = 10.0,
        variant: str | Variant = "nominal",
        ambient_c: float | None = None,
        ambient_kpa: float | None = None,
        seed: int = 0,
        sensor_noise: bool = True,
        quantise: bool = False,
        cold_start: bool = False,
        *,
        duration_s: float | None = None,
        dt_s: float = 1e-3,
        params: Mapping[str, float] | None = None,
        ems_params: Mapping[str, float] | None = None,
        ems_range_check: bool | Mapping[str, Any] = False,
        stop_s: float | None = None,
    ) -> None:
        """``ems_range_check``: the EMS's own out-of-range voltage check (:class:`EmsRangeCheck`);
        True: on BP, CT and FP with the built-in transfer functions and the seed's limits; a
        mapping sensor → transfer function: on those; False (default): none, as before.

        Long on purpose: one keyword per option of the built-in engine, the names of a
        scenario's ``[data.plant]`` table, of :func:`simulate` and of ``sfdia simulate``; some
        ninety callers pass them by name or position.
        """
        self.sensor_names: list[str] = list(SENSOR_NAMES)
        self.sensor_units: dict[str, str] = dict(SENSOR_UNITS)
        self.seed = int(seed)
        self.rate_hz = check_rate(rate_hz, limit=PLANT_RATE)
        if not 1e-5 <= dt_s <= 1e-3 + 1e-12:
            raise ConfigError(f"dt_s: the internal step must be in [1e-5, 1e-3] s, got {dt_s}")
        if isinstance(cycle, Cycle):
            self.cycle = cycle.truncated(duration_s) if duration_s is not None else cycle
        else:
            self.cycle = make_cycle(str(cycle), seed=self.seed, duration_s=duration_s)
        self.variant = resolve_variant(variant)
        self.sensor_noise = bool(sensor_noise)
        self.quantise = bool(quantise)
        self.cold_start = bool(cold_start)
        self.params = self.variant.apply(_engine_parameters(params))
        self.stop_s: float | None = None
        if stop_s is not None:
            if self.cold_start:
                raise ConfigError("cold_start and stop_s exclude each other (a cold start is a "
                                  "stop long enough to soak: stop_s = inf)")
            self.stop_s = _finite("stop_s", stop_s, 0.0) if stop_s != math.inf else math.inf
            self.cold_start = self.stop_s == math.inf
        self.P = to_vector(self.params)
        self.E = ems_vector(dict(ems_params or {}))
        self._range: EmsRangeCheck | None = _range_check(ems_range_check)
        self._set_ambient(ambient_c, ambient_kpa)
        self._cn = self.cycle.speed_rpm.astype(np.float64).copy()
        self._cm = np.where(np.isfinite(self.cycle.torque_nm), self.cycle.torque_nm, 0.0)
        self._cmot = self.cycle.motoring.astype(np.float64)
        self._set_output_grid(dt_s)
        self._noise = make_noise(self.n_samples, self.rate_hz, self.seed, self.sensor_noise)
        # the auxiliary channels' noise from a stream of its own: the nine sensors' draws (and
        # every earlier result) stay exactly as they were
        self._aux_noise = (np.random.default_rng(np.random.SeedSequence([self.seed, 0xA9B]))
                           .normal(0.0, AP_NOISE_SD, self.n_samples) if self.sensor_noise
                           else np.zeros(self.n_samples))
        self.channel_names: list[str] = list(SENSOR_NAMES) + list(AUX_NAMES)
        self._offsets = self.variant.offset_vector()
        self._lag_a = np.exp(-self.dt_s / lag_tau())
        self._res = resolutions()
        self._rec = np.full((self.n_samples, I.N_REC), np.nan)
        # the EMS's range-check codes per sample and channel (0, FMI 3, FMI 4)
        self._ems_codes = np.zeros((self.n_samples, 9), dtype=np.int8)
        self._k = 0
        self._y = np.zeros(9)
        self._view = np.zeros((1, 9))
        self._init_state()

    def _set_ambient(self, ambient_c: float | None, ambient_kpa: float | None) -> None:
        """The ambient temperature and pressure on the cycle grid (K, Pa): a constant given, else
        the cycle's schedule, else the defaults; ``ambient_c``/``ambient_kpa`` the constant or
        None where it varies."""
        nc = self.cycle.t.size
        if ambient_c is not None:
            ta = np.full(nc, _finite("ambient_c", ambient_c, -50.0, 60.0))
        elif self.cycle.ambient_c is not None:
            ta = self.cycle.ambient_c.copy()
        else:
            ta = np.full(nc, DEFAULT_AMBIENT_C)
        if ambient_kpa is not None:
            pa = np.full(nc, _finite("ambient_kpa", ambient_kpa, 50.0, 110.0))
        elif self.cycle.ambient_kpa is not None:
            pa = self.cycle.ambient_kpa.copy()
        else:
            pa = np.full(nc, DEFAULT_AMBIENT_KPA)
        self._ta = ta + 273.15
        self._pa = pa * 1e3
        self.ambient_c = float(ta[0]) if np.all(ta == ta[0]) else None
        self.ambient_kpa = float(pa[0]) if np.all(pa == pa[0]) else None

    def _set_output_grid(self, dt_s: float) -> None:
        """The output period and samples, the internal steps per sample (≤ ``dt_s`` each) and the
        samples where the engine starts from a soak."""
        self.period = 1.0 / self.rate_hz
        self.n_sub = max(1, round(self.period / dt_s))
        self.dt_s = self.period / self.n_sub
        self.n_samples = math.floor(self.cycle.duration_s * self.rate_hz + 1e-9)
        if self.n_samples < 1:
            raise ConfigError("the cycle is shorter than one output period")
        self._soak = np.zeros(self.n_samples, dtype=np.bool_)
        for s in self.cycle.soak_s:
            k = math.ceil(s * self.rate_hz - 1e-9)
            if 0 <= k < self.n_samples:
                self._soak[k] = True
        if self.cold_start:
            self._soak[0] = True

    # ---------------------------------------------------------------------------------------
    def _init_state(self) -> None:
        P = self.P
        x = np.zeros(I.N_X)
        t_amb = float(self._ta[0])
        p_amb = float(self._pa[0])
        x[I.X_PIM] = p_amb
        x[I.X_PEM] = p_amb * 1.02
        x[I.X_XOIM] = x[I.X_XOEM] = P[idx("X_Oc")]
        x[I.X_WT] = 2000.0
        x[I.X_TIM] = t_amb + 8.0
        x[I.X_TCOOL] = HOT_COOLANT_C + 273.15
        x[I.X_TOIL] = HOT_OIL_C + 273.15
        x[I.X_WAX] = 0.4
        x[I.X_DTUH] = P[idx("k_uh")] * (HOT_COOLANT_C + 273.15 - t_amb) / 1.2
        x[I.X_NE] = self._cn[0]
        x[I.X_FP] = 400.0
        tr = np.zeros(9)
        I.true_sensors(P, x, t_amb, tr)
        x[I.X_LAG:I.X_LAG + 9] = tr
        self._x = x
        self._c = np.zeros(N_CTL)
        self._c[2] = 20.0  # fuel command
        self._c[4] = 80.0  # VGT command
        self._c[5] = 5.0   # timing
        self._c[6] = 1.0
        self._c[13] = float(self._pa[0]) * 1e-3
        self._c[C_LASTV:C_LASTV + 9] = tr
        self._ring_egr = np.zeros(I.RING)
        self._ring_vgt = np.full(I.RING, 80.0)
        # settle the air path and the controllers at the first demand point (not recorded)
        npre = int(PRECONDITION_S * 10)
        const = np.array([self._cn[0], self._cn[0]])
        I.run_samples(
            0, npre, 0.0, 0.1, max(1, round(0.1 / self.dt_s)), self._x, self._c,
            self._ring_egr, self._ring_vgt, P, self.E, 0.0, 1e6, const,
            np.array([self._cm[0]] * 2), np.array([self._cmot[0]] * 2),
            np.array([t_amb] * 2), np.array([p_amb] * 2), np.zeros(npre, dtype=np.bool_),
            np.zeros((1, 9)), False, np.zeros((npre, 9)), np.zeros(9), self._lag_a, self._res, False,
            np.zeros((npre, I.N_REC)),
        )
        # keep the hot thermal state as set (20 s at idle barely moves it)
        x[I.X_TCOOL] = HOT_COOLANT_C + 273.15
        x[I.X_TOIL] = HOT_OIL_C + 273.15
        I.true_sensors(P, x, t_amb, tr)
        x[I.X_LAG:I.X_LAG + 9] = tr
        if self.stop_s is not None and 0.0 < self.stop_s < math.inf:
            I.cool_down(P, x, t_amb, stop_fraction(self.params, self.stop_s))
        self._c[C_STEP] = 0.0

    def _prepare(self) -> None:
        """Apply a soak reset due at the current sample before it is read (once)."""
        k = self._k
        if k < self.n_samples and self._soak[k]:
            I.soak_reset(self.P, self._x, I._interp(0.0, self.cycle.dt, self._ta, k * self.period))
            self._soak[k] = False

    # --- the contract -------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Time of the current output sample [s]."""
        return self._k * self.period

    @property
    def sample_index(self) -> int:
        return self._k

    @property
    def done(self) -> bool:
        return self._k >= self.n_samples

    def measure(self) -> np.ndarray:
        """Readings (9,) at the current sample: lagged true values + offsets + noise."""
        self._check_running("measure")
        self._prepare()
        y = np.empty(9)
        read_sensors(self._x[I.X_LAG:I.X_LAG + 9], self._offsets, self._noise[self._k], self._res,
                     self.quantise, y)
        return y

    def _ap(self, k: int | np.ndarray) -> np.ndarray:
        """(true, reading) of the barometric pressure at sample(s) ``k``."""
        kk = np.atleast_1d(np.asarray(k))
        grid = np.arange(self._pa.size) * self.cycle.dt
        true = np.interp(kk * self.period, grid, self._pa) * 1e-3  # Pa → kPa
        read = true + self._aux_noise[kk]
        if self.quantise:
            read = np.round(read / AP_RESOLUTION) * AP_RESOLUTION
        return true, read

    def measure_channels(self) -> np.ndarray:
        """Readings of every channel (``channel_names``: the nine sensors, then ``AUX_NAMES``)
        at the current sample."""
        y = self.measure()
        return np.concatenate([y, self._ap(self._k)[1]])

    def true_values(self) -> np.ndarray:
        """True values (9,) at the current sample (no noise, lag, offset or fault)."""
        self._check_running("true_values")
        self._prepare()
        out = np.empty(9)
        t_amb = I._interp(0.0, self.cycle.dt, self._ta, self.time_s)
        I.true_sensors(self.P, self._x, t_amb, out)
        return out

    def advance(self, ems_view: np.ndarray | None = None) -> None:
        """Integrate one output period; the EMS reads ``ems_view`` (None: the readings)."""
        self._check_running("advance")
        self._prepare()
        if ems_view is None:
            if self._range is None:
                self._run(self._k + 1, None)
                return
            ems_view = self.measure()
        v = np.asarray(ems_view, dtype=np.float64)
        if v.shape != (9,):
            raise ConfigError(f"advance: ems_view must have 9 values "
                              f"({' '.join(SENSOR_NAMES)}), got shape {v.shape}")
        E = None
        if self._range is not None:
            v, codes = self._range.apply(v)
            self._ems_codes[self._k] = codes
            E = self._range.calibration(self.E, codes)
        self._view[0] = v
        self._run(self._k + 1, self._view, E)

    def run(self, progress: Callable[[int, int], None] | None = None,
            chunk: int = 2000) -> Table:
        """Open loop to the end of the cycle (EMS reads the readings); returns :meth:`table`."""
        while not self.done:
            if self._range is not None:
                # the range check looks at every reading: one sample at a time
                self.advance()
                if progress is not None and (self._k % chunk == 0 or self.done):
                    progress(self._k, self.n_samples)
                continue
            self._prepare()
            self._run(min(self.n_samples, self._k + chunk), None)
            if progress is not None:
                progress(self._k, self.n_samples)
        return self.table()

    @property
    def ems_range_check(self) -> EmsRangeCheck | None:
        """The EMS's out-of-range check, None when off."""
        return self._range

    def ems_fault_codes(self) -> dict[str, np.ndarray]:
        """Per checked channel, the EMS's range-check code of every sample so far (0: in range,
        3: voltage above its high limit, 4: below its low one). Empty when the check is off."""
        if self._range is None:
            return {}
        return {name: self._ems_codes[: self._k, i].astype(np.int64)
                for i, name, *_ in self._range.channels}

    def _run(self, k1: int, views: np.ndarray | None, E: np.ndarray | None = None) -> None:
        I.run_samples(
            self._k, k1, 0.0, self.period, self.n_sub, self._x, self._c, self._ring_egr,
            self._ring_vgt, self.P, self.E if E is None else E, 0.0, self.cycle.dt, self._cn, self._cm, self._cmot,
            self._ta, self._pa, self._soak, views if views is not None else self._view,
            views is not None, self._noise, self._offsets, self._lag_a, self._res,
            self.quantise, self._rec,
        )
        self._k = k1

    def _check_running(self, what: str) -> None:
        if self._k >= self.n_samples:
            raise SfdiaError(f"{what}: the simulation is done ({self.n_samples} samples); "
                             "create a new EngineSimulator to run again")

    # --- results --------------------------------------------------------------------------------
    def table(self) -> Table:
        """Everything recorded so far as a Table (sensor channels, ``<name>_true``, commands,
        torque, power, fuel, proxies; rates are means over the period following each sample)."""
        n = self._k
        rec = self._rec[:n]
        t = np.arange(n) * self.period
        cols: dict[str, np.ndarray] = {}
        units: dict[str, str] = {}
        for i, name in enumerate(SENSOR_NAMES):
            cols[name] = rec[:, I.R_MEAS + i]
            units[name] = SENSOR_UNITS[name]
        for i, name in enumerate(SENSOR_NAMES):
            cols[f"{name}_true"] = rec[:, I.R_TRUE + i]
            units[f"{name}_true"] = SENSOR_UNITS[name]
        ap_true, ap_read = self._ap(np.arange(n)) if n else (np.empty(0), np.empty(0))
        cols["AP"], cols["AP_true"] = ap_read, ap_true
        units["AP"] = units["AP_true"] = AUX_UNITS["AP"]
        for j, (name, unit) in enumerate(I.REC_EXTRA):
            cols[name] = rec[:, I.R_X + j]
            units[name] = unit
        for name, codes in self.ems_fault_codes().items():
            # only with the range check on: the tables of every earlier run stay as they were
            cols[f"ems_fmi_{name}"] = codes.astype(np.float64)
            units[f"ems_fmi_{name}"] = "-"
        return Table.from_arrays(t, cols, units, notes=self._notes(), meta=self.meta())

    def _notes(self) -> list[str]:
        notes = ["simulated by the built-in engine model (sfdia.plant); rates (torque, power, "
                 "fuel, proxies) are means over the output period following each sample",
                 "emission proxies are empirical (docs/plant.md), not certification values"]
        if self.quantise:
            notes.append("sensor channels quantised to their J1939 resolutions")
        return notes

    def meta(self) -> dict[str, Any]:
        import numba

        return {
            "source": "sfdia.plant",
            "cycle": self.cycle.name,
            "cycle_seed": self.cycle.seed,
            "duration_s": self.n_samples * self.period,
            "rate_hz": self.rate_hz,
            "dt_s": self.dt_s,
            "variant": self.variant.to_dict(),
            "ambient_c": self.ambient_c if self.ambient_c is not None else "cycle schedule",
            "ambient_kpa": self.ambient_kpa if self.ambient_kpa is not None else "cycle schedule",
            "seed": self.seed,
            "sensor_noise": self.sensor_noise,
            "quantise": self.quantise,
            "cold_start": self.cold_start,
            # a warm restart's stop (an infinite one is the cold start above)
            **({"stop_s": self.stop_s} if self.stop_s is not None
               and math.isfinite(self.stop_s) else {}),
            **({"ems_range_check": {name: self._range._tfs[name].to_dict()
                                    for _, name, *_ in self._range.channels}}
               if self._range is not None else {}),
            "soak_s": list(self.cycle.soak_s),
            "versions": {"sfdia": __version__, "numpy": np.__version__,
                         "numba": numba.__version__},
        }


# ------------------------------------------------------------------------------------------------
def summarize(table: Table) -> dict[str, float]:
    """Cycle figures from a simulated table: positive work, fuel, BSFC, brake-specific proxies,
    torque-tracking RMS error (non-motoring samples) and mean/ min/ max of the sensor channels."""
    t = table.t
    if len(t) < 2:
        raise SfdiaError("summarize: the table has fewer than two samples")
    dt = float(t[1] - t[0])
    a = table.array(["power_kw", "fuel_gps", "nox_gps", "co_gps", "hc_gps", "co2_gps",
                     "torque_nm", "torque_demand_nm", "motoring"])
    pw, wf, nox, co, hc, co2, m, mdem, mot = a.T
    work = float(np.sum(np.maximum(pw, 0.0)) * dt / 3600.0)
    fuel_g = float(np.sum(wf) * dt)
    run = mot < 0.5
    err = (m - mdem)[run]
    out = {
        "duration_s": float(len(t) * dt),
        "work_kwh": work,
        "fuel_kg": fuel_g / 1e3,
        "bsfc_g_kwh": fuel_g / work if work > 0 else math.nan,
        "nox_g_kwh": float(np.sum(nox) * dt) / work if work > 0 else math.nan,
        "co_g_kwh": float(np.sum(co) * dt) / work if work > 0 else math.nan,
        "hc_g_kwh": float(np.sum(hc) * dt) / work if work > 0 else math.nan,
        "co2_g_kwh": float(np.sum(co2) * dt) / work if work > 0 else math.nan,
        "torque_rms_err_nm": float(np.sqrt(np.mean(err ** 2))) if err.size else math.nan,
        "torque_rms_err_pct": (float(100 * np.sqrt(np.mean(err ** 2)) / 2155.97)
                               if err.size else math.nan),
    }
    for name in SENSOR_NAMES:
        if name in table.channels:
            v = table.array([name])[:, 0]
            out[f"{name}_min"] = float(np.nanmin(v))
            out[f"{name}_max"] = float(np.nanmax(v))
            out[f"{name}_mean"] = float(np.nanmean(v))
    return out


def simulate(
    cycle: Cycle | str = "whtc",
    rate_hz: float = 10.0,
    variant: str | Variant = "nominal",
    ambient_c: float | None = None,
    ambient_kpa: float | None = None,
    seed: int = 0,
    sensor_noise: bool = True,
    quantise: bool = False,
    cold_start: bool = False,
    faults: Sequence[Any] | None = None,
    *,
    duration_s: float | None = None,
    fault_ranges: Mapping[str, float] | None = None,
    progress: Callable[[int, int], None] | None = None,
    **kwargs: Any,
) -> Table:
    """Open-loop run of a whole cycle. With ``faults`` (``sfdia.faults.Fault`` objects) the
    failures are injected between the sensors and the EMS: the EMS reads the faulty vector, and
    the table's sensor channels are the faulty readings (``<name>_true`` stay fault-free).

    Long on purpose: :class:`EngineSimulator`'s options in its order, and the run's."""
    sim = EngineSimulator(cycle, rate_hz, variant, ambient_c, ambient_kpa, seed, sensor_noise,
                          quantise, cold_start, duration_s=duration_s, **kwargs)
    return run_open_loop(sim, faults, fault_ranges=fault_ranges, progress=progress)


def run_open_loop(
    sim: EngineSimulator,
    faults: Sequence[Any] | None = None,
    *,
    fault_ranges: Mapping[str, float] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Table:
    """Run ``sim`` to the end open loop (the EMS reads the readings, faulty where ``faults``)."""
    if not faults:
        return sim.run(progress=progress)
    from sfdia.faults import FaultInjector  # written alongside; imported only when used

    inj = FaultInjector(list(faults), sim.sensor_names, ranges=fault_ranges, seed=sim.seed)
    faulty = np.empty((sim.n_samples, 9))
    step = max(1, sim.n_samples // 100)
    while not sim.done:
        k = sim.sample_index
        y = inj.apply(sim.time_s, sim.measure())
        faulty[k] = y
        sim.advance(y)
        if progress is not None and (k % step == 0 or sim.done):
            progress(sim.sample_index, sim.n_samples)
    tab = sim.table()
    import polars as pl

    tab.frame = tab.frame.with_columns(
        [pl.Series(n, faulty[:, i]).fill_nan(None) for i, n in enumerate(sim.sensor_names)]
    )
    tab.meta["faults"] = [f.to_dict() if hasattr(f, "to_dict") else str(f) for f in faults]
    tab.notes.append("sensor channels carry the injected faults; the EMS read them (no SFDIA)")
    return tab

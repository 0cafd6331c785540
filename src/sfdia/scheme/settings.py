"""Settings of the SFDIA decision logic (filters, thresholds' use, episodes, learning, accommodation).

Names follow the seed: ω_fast/ω_slow are the residual filter bandwidths (Table 8: 1 and 0.3 rad/s);
LE is the learning enable, AE the accommodation enable.

Three presets:

* ``seed-latch`` — the seed's logic for FM1/FM2: the first accommodation latches (for good) and
  stops learning for good;
* ``seed-intermittent`` — the seed's FM3 logic: accommodation follows |slow| > T_slow, released as
  soon as it falls back, latched permanently at the third episode;
* ``unified`` (default) — one logic for every failure mode (seed recommendation c): hysteresis on
  release, latching after ``n_latch`` episodes or one episode longer than ``t_persist_s``; release on
  the fast residual, which hands the signal back to the sensor sooner after an intermittent pulse;
  no decision and no learning in the first ``warmup_s`` seconds, while filters and history
  features settle (the seed's presets have no warm-up).

Online adaptation (``adaptation``): ``protected`` (default) or ``seed``. ``seed`` is the seed's
online learning (every network learns each sample at once while nothing looks suspect, the first
latch stops it for good): a mid-size failure the filters have not yet caught is learned, and an
EMRAN network grows a neuron onto it. ``protected`` keeps the trained networks and adapts a
bounded correction of each output (at most ``track_bound`` · T_slow of its sensor, recursive least
squares with forgetting time ``track_tau_s`` and a prior worth ``track_prior_s`` of samples) from
samples *confirmed healthy*: ``confirm_s`` seconds after them, nothing was suspect for that
network (:mod:`sfdia.scheme.kernel`, step 7). A failure caught within ``confirm_s`` is never
learned; one that is not can move an estimate by at most the bound. The seed's presets keep
``seed``. The bound is the margin the calibration leaves: with T_slow = m · (nominal peak), a
correction of the wrong sign at the nominal peak reaches m·peak·(1/m + b) ≤ T_slow only while
b ≤ 1 − 1/m (0.2 for our m = 1.25), and a test cycle the validation data did not cover eats into
that margin (measured on hot WHTCs: nominal peaks up to 0.95·T_slow), hence 0.1; the slow
forgetting (24 h) and the prior (4 h of samples) make it follow the engine's slow changes, not
the estimator's error in one stretch of a cycle.

Guarded tracking (``track_guard`` g > 1, per sensor, with ``protected``): for a model meant for
many engines. An engine the model never saw reads a little off its estimates everywhere (pump
wear, turbocharger efficiency, sensor tolerances, altitude: boost scales with the ambient
pressure); the correction δ = θ₀ + θ₁·ŷ can learn that, but only from samples it accepts, and a
threshold tight enough for the engine the model was trained on rejects them from the first
decision on. With g > 1 the sensor's thresholds (T_fast for LE and the learning gate, T_slow,
T_release) are multiplied by w = 1 + (g − 1)·u, u = the correction's standard error at the current
output relative to its prior one (1 at the start, falling as confirmed samples accumulate), and
the correction's bound grows by (g − 1)·T_slow. g comes from the calibration on a population of
engines (:func:`sfdia.training.tune.tune` with ``adapted=True``): the fleet-wide peak of the
uncorrected residual over the peak that a per-engine affine correction leaves. The cost: a failure
present from the first minutes, smaller than the widened thresholds, is learned as the engine's
own difference (as with a commissioning stretch); a failure that begins once the correction has
settled meets thresholds near T_slow.

Per-sensor decision settings: ``sensors = {NAME: {key: value}}`` overrides, for one monitored
sensor, any of :data:`PER_SENSOR` (filter bandwidths, persistence, the transient allowance, the guard); the
other sensors keep the global values. :meth:`SchemeSettings.for_sensor` gives the settings one
sensor sees. Sensor names are checked against the model when a scheme is built.

Transient allowance (``activity_gain`` β in seconds, ``activity_tau_s`` τ): the episode threshold
of a sensor becomes T_slow + β·act, with act the low-pass (time constant τ) of the rate of change
|ΔG_i|/Ts of its residual-bank estimate. When the trusted inputs move fast, a residual made of
samples read at different moments of a polling cycle (OBD-II) or at different delays is large for
a while without any failure; act measures that movement, and a failure of the sensor itself
hardly moves it (G_i comes from the other signals, plus the sensor's own slow history where
``own_history`` adds one). β = 0 (default): the seed's fixed threshold.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from sfdia.errors import ConfigError

LOGICS = ("unified", "seed-latch", "seed-intermittent")
ADAPTATIONS = ("protected", "seed")
RELEASE_ON = ("fast", "slow")
#: settings a ``sensors`` entry may override for one monitored sensor
PER_SENSOR = ("omega_fast", "omega_slow", "persist_s", "activity_gain", "activity_tau_s",
              "track_guard", "fast_decides", "track_input", "history_suspect")
#: the per-sensor settings that are switches (true or false), text, the others numbers
PER_SENSOR_SWITCHES = ("fast_decides",)
PER_SENSOR_TEXT = ("track_input",)


@dataclass(frozen=True)
class SchemeSettings:
    omega_fast: float = 1.0
    omega_slow: float = 0.3
    logic: str = "unified"
    n_latch: int = 3
    t_persist_s: float = 30.0
    #: episodes count toward ``n_latch`` only while each starts within this long of the end of
    #: the previous one (inf: every episode of the run counts, the seed)
    latch_window_s: float = math.inf
    #: a latched sensor whose release residual has stayed below its release level for this long
    #: is handed back: its episodes count from zero again and its networks learn again (protected
    #: adaptation: after the confirmation horizon; seed: once nothing is latched, as after a
    #: DM11). A failed sensor does not agree with the estimate the other signals give for
    #: minutes; a latch that does was a transient the estimate could not follow (a healthy
    #: sensor replaced for the rest of the trip otherwise). inf: a latch holds until a restart
    #: or a DM11 (the seed)
    unlatch_s: float = math.inf
    #: an episode opened by an invalid value (NaN, out of range: a dropout or logger gap) counts
    #: toward ``n_latch``; False: it is accommodated but does not bring the latch closer
    invalid_counts: bool = True
    release_on: str = "fast"
    release_ratio: float = 0.7
    accommodation: bool = True
    online_learning: bool = True
    eta_online: float = 1e-4
    learn_while_accommodated: bool = False
    warmup_s: float = 30.0
    persist_s: float = 0.0
    #: > 0: no new episode while a trusted input of a sensor's residual bank lies further than this
    #: fraction of its training span outside the training range (the estimate extrapolates, e.g.
    #: engine off when training kept only running samples), and the estimates are clipped to the
    #: sensor's valid range. 0 = off (the seed's behaviour and presets).
    domain_margin: float = 0.1
    #: with the domain check on: while a sensor's residual-bank inputs are outside the training
    #: domain, pass the sensor itself on (its episode or latch stands, the replacement waits) and
    #: learn nothing — a real process change must reach the engine's protection (seed §3.5)
    domain_handback: bool = True
    #: transient allowance β (s): the episode threshold is T_slow + β·act (module docstring)
    activity_gain: float = 0.0
    #: time constant (s) of act, the low-passed rate of change of the residual-bank estimate
    activity_tau_s: float = 4.0
    #: seconds after the warm-up during which the engine is declared healthy: no decision, no
    #: learning; each estimate is then re-calibrated to this engine (G ← a + b·G, A likewise,
    #: least squares over the stretch; sfdia.scheme.kernel). 0 = none (the seed's behaviour)
    commission_s: float = 0.0
    #: online learning: "protected" (bounded correction from confirmed samples) or "seed"
    adaptation: str = "protected"
    #: protected: a sample is learned only after this long with nothing suspect (seconds)
    confirm_s: float = 60.0
    #: protected: bound of each estimate's correction, as a fraction of its sensor's T_slow
    track_bound: float = 0.1
    #: protected: forgetting time constant of the correction's least squares (seconds)
    track_tau_s: float = 86400.0
    #: protected: weight of the prior "no correction", in seconds of samples
    track_prior_s: float = 14400.0
    #: protected: guarded tracking (≥ 1; 1 = off): a sensor's thresholds stand widened by up to
    #: this factor while its correction is uncertain, and the correction may reach (g − 1)·T_slow
    #: more (module docstring, "Guarded tracking")
    track_guard: float = 1.0
    #: protected: a trusted feature of the model (a sensor or a history feature of one) the
    #: correction is also linear in, δ = θ₀ + θ₁·ŷ + θ₂·z: an engine's own difference that is not
    #: a function of the estimate alone (a worn fuel pump: its pressure short by more at higher
    #: speed). "" = none. Usually per sensor (``track_input@FP=RPM``)
    track_input: str = ""
    #: the stuck-at check (sfdia.scheme.kernel, step 5) for the sensors whose thresholds carry
    #: one (``sfdia tune``'s ours and robust calibrations); False: off
    stuck_check: bool = True
    #: an episode also starts when |R_fast| > T_fast (× the guard's widening), not only when
    #: |R_slow| > T_slow: a large step is caught on the fast filter's lag (sfdia.scheme.kernel,
    #: step 5). False: the slow filter alone decides (the seed). Per sensor too (``sensors``)
    fast_decides: bool = False
    #: > 0: a monitored sensor's own-history features (``own_history``) stop reading it as soon as
    #: its slow residual exceeds this fraction of the threshold in force, not only in an episode:
    #: they follow the approximation bank's A_i + d̄_i instead (sfdia.scheme.kernel, step 2), so
    #: a drift below the threshold cannot drag its own estimate along; back on the reading once
    #: the residual is below that level again. 0 = in episodes only. Per sensor too (``sensors``)
    history_suspect: float = 0.0
    #: per-sensor overrides {monitored sensor: {setting in PER_SENSOR: value}}
    sensors: dict[str, dict[str, float | bool]] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        self._check_filters()
        self._check_switches()
        self._check_times()
        self._check_adaptation()
        self._check_learning_and_activity()
        object.__setattr__(self, "sensors", self._clean_sensors())

    def _check_filters(self) -> None:
        """The decision logic, the release rule, the filters' bandwidths, the release ratio."""
        if self.logic not in LOGICS:
            raise ConfigError(f"scheme logic {self.logic!r}; allowed: {', '.join(LOGICS)}")
        if self.release_on not in RELEASE_ON:
            raise ConfigError(f"release_on {self.release_on!r}; allowed: {', '.join(RELEASE_ON)}")
        for name in ("omega_fast", "omega_slow"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and v > 0 and math.isfinite(v)):
                raise ConfigError(f"{name}: expected a positive bandwidth in rad/s, got {v!r}")
        if not 0 < self.release_ratio <= 1:
            raise ConfigError(f"release_ratio: expected 0 < ratio ≤ 1, got {self.release_ratio}")

    def _check_switches(self) -> None:
        """The on/off settings are booleans (numpy's made plain)."""
        for name in ("invalid_counts", "accommodation", "online_learning",
                     "learn_while_accommodated", "domain_handback", "stuck_check",
                     "fast_decides"):
            v = getattr(self, name)
            if not isinstance(v, bool | np.bool_):
                raise ConfigError(f"{name}: expected true or false, got {v!r}")
            object.__setattr__(self, name, bool(v))

    def _check_times(self) -> None:
        """The latch count and the times of the decisions: persistence, latch window,
        domain margin, commissioning, warm-up."""
        if isinstance(self.n_latch, bool) or not isinstance(self.n_latch, numbers.Integral):
            raise ConfigError(f"n_latch: expected a whole number ≥ 1, got {self.n_latch!r}")
        if int(self.n_latch) < 1:
            raise ConfigError(f"n_latch: expected ≥ 1, got {self.n_latch}")
        if not self.t_persist_s > 0:
            raise ConfigError(f"t_persist_s: expected > 0 (inf for never), got {self.t_persist_s}")
        if not (isinstance(self.latch_window_s, int | float) and self.latch_window_s > 0):
            raise ConfigError(f"latch_window_s: expected > 0 seconds (inf: every episode counts), "
                              f"got {self.latch_window_s!r}")
        if not (isinstance(self.unlatch_s, int | float) and not isinstance(self.unlatch_s, bool)
                and self.unlatch_s > 0):
            raise ConfigError(f"unlatch_s: expected > 0 seconds (inf: a latch holds), got "
                              f"{self.unlatch_s!r}")
        if not (self.persist_s >= 0 and math.isfinite(self.persist_s)):
            raise ConfigError(f"persist_s: expected ≥ 0 seconds, got {self.persist_s}")
        if not (self.domain_margin >= 0 and math.isfinite(self.domain_margin)):
            raise ConfigError(f"domain_margin: expected ≥ 0 (0 = off), got {self.domain_margin}")
        if not (isinstance(self.commission_s, int | float) and self.commission_s >= 0
                and math.isfinite(self.commission_s)):
            raise ConfigError(f"commission_s: expected ≥ 0 seconds (0 = no commissioning), got "
                              f"{self.commission_s!r}")
        if not (self.warmup_s >= 0 and math.isfinite(self.warmup_s)):
            raise ConfigError(f"warmup_s: expected ≥ 0 seconds, got {self.warmup_s}")

    def _check_adaptation(self) -> None:
        """Protected adaptation and guarded tracking: the confirmation delay, the bound,
        guard, forgetting time and prior of the correction."""
        if self.adaptation not in ADAPTATIONS:
            raise ConfigError(f"adaptation {self.adaptation!r}; allowed: {', '.join(ADAPTATIONS)}")
        for name, lo_ok in (("confirm_s", 0.0), ("track_bound", 0.0)):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and v >= lo_ok
                    and math.isfinite(v)):
                raise ConfigError(f"{name}: expected a finite number ≥ 0, got {v!r}")
        if self.confirm_s > 3600.0:
            raise ConfigError(f"confirm_s: expected at most 3600 seconds, got {self.confirm_s}")
        if self.track_bound > 1.0:
            raise ConfigError(f"track_bound: expected a fraction of T_slow in [0, 1], got "
                              f"{self.track_bound}")
        if not (isinstance(self.track_guard, int | float) and not isinstance(self.track_guard, bool)
                and 1.0 <= self.track_guard <= 100.0):
            raise ConfigError(f"track_guard: expected a factor in [1, 100] (1 = off), got "
                              f"{self.track_guard!r}")
        for name in ("track_tau_s", "track_prior_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and v > 0
                    and math.isfinite(v)):
                raise ConfigError(f"{name}: expected a positive time in seconds, got {v!r}")
        if not isinstance(self.track_input, str):
            raise ConfigError(f"track_input: expected a feature name (\"\" = none), got "
                              f"{self.track_input!r}")

    def _check_learning_and_activity(self) -> None:
        """The online learning rate and the activity filter's gain and time constant."""
        if not self.eta_online >= 0:
            raise ConfigError(f"eta_online: expected ≥ 0, got {self.eta_online}")
        if not (isinstance(self.activity_gain, int | float) and self.activity_gain >= 0
                and math.isfinite(self.activity_gain)):
            raise ConfigError(f"activity_gain: expected ≥ 0 seconds (0 = off), got "
                              f"{self.activity_gain!r}")
        if not (isinstance(self.activity_tau_s, int | float) and self.activity_tau_s > 0
                and math.isfinite(self.activity_tau_s)):
            raise ConfigError(f"activity_tau_s: expected a positive time constant in seconds, "
                              f"got {self.activity_tau_s!r}")
        if not (isinstance(self.history_suspect, int | float)
                and not isinstance(self.history_suspect, bool)
                and 0.0 <= self.history_suspect <= 1.0):
            raise ConfigError(f"history_suspect: expected a fraction of the threshold in [0, 1] "
                              f"(0 = off), got {self.history_suspect!r}")

    def _clean_sensors(self) -> dict[str, dict[str, float | bool]]:
        """The per-sensor overrides, each a setting of PER_SENSOR with a number that passes
        the global checks; as plain floats."""
        if not isinstance(self.sensors, Mapping):
            raise ConfigError("sensors: expected a table {sensor name: {setting: value}}, got "
                              f"{self.sensors!r}")
        clean: dict[str, dict[str, float]] = {}
        for name, over in self.sensors.items():
            if not isinstance(over, Mapping):
                raise ConfigError(f"sensors.{name}: expected a table of settings "
                                  f"({', '.join(PER_SENSOR)}), got {over!r}")
            bad = sorted(set(over) - set(PER_SENSOR))
            if bad:
                raise ConfigError(f"sensors.{name}: {', '.join(bad)} cannot be set per sensor; "
                                  f"allowed: {', '.join(PER_SENSOR)}")
            for key, v in over.items():
                if key in PER_SENSOR_SWITCHES:
                    if not isinstance(v, bool | np.bool_):
                        raise ConfigError(f"sensors.{name}.{key}: expected true or false, got "
                                          f"{v!r}")
                elif key in PER_SENSOR_TEXT:
                    if not isinstance(v, str):
                        raise ConfigError(f"sensors.{name}.{key}: expected a feature name, got "
                                          f"{v!r}")
                elif isinstance(v, bool) or not isinstance(v, numbers.Real):
                    raise ConfigError(f"sensors.{name}.{key}: expected a number, got {v!r}")
            try:  # the same checks as the global settings
                replace(self, sensors={}, **over)
            except ConfigError as exc:
                raise ConfigError(f"sensors.{name}.{exc}") from None
            clean[str(name)] = {k: bool(v) if k in PER_SENSOR_SWITCHES
                                else v.strip() if k in PER_SENSOR_TEXT else float(v)
                                for k, v in over.items()}
        return clean

    def for_sensor(self, name: str) -> SchemeSettings:
        """The settings monitored sensor ``name`` sees (global values with its overrides)."""
        over = self.sensors.get(name)
        return replace(self, sensors={}, **over) if over else self

    def check_sensors(self, monitored: Sequence[str]) -> None:
        """ConfigError if a per-sensor override names a sensor that is not monitored."""
        bad = sorted(set(self.sensors) - set(monitored))
        if bad:
            raise ConfigError(f"scheme settings: sensors.{bad[0]}: not a monitored sensor; "
                              f"monitored: {', '.join(monitored)}")

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> SchemeSettings:
        """``unified`` (ours), ``seed-latch`` (seed FM1/FM2) or ``seed-intermittent`` (seed FM3)."""
        if name == "unified":
            base = cls()
        elif name == "seed-latch":
            base = cls(logic=name, n_latch=1, t_persist_s=math.inf, release_on="slow",
                       release_ratio=1.0, learn_while_accommodated=True, warmup_s=0.0,
                       domain_margin=0.0, adaptation="seed")
        elif name == "seed-intermittent":
            base = cls(logic=name, n_latch=3, t_persist_s=math.inf, release_on="slow",
                       release_ratio=1.0, learn_while_accommodated=True, warmup_s=0.0,
                       domain_margin=0.0, adaptation="seed")
        else:
            raise ConfigError(f"unknown scheme preset {name!r}; allowed: {', '.join(LOGICS)}")
        return replace(base, **overrides) if overrides else base

    def with_(self, **overrides: Any) -> SchemeSettings:
        return replace(self, **overrides)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for key in ("t_persist_s", "latch_window_s", "unlatch_s"):
            if math.isinf(d[key]):
                d[key] = "inf"
        if not d["sensors"]:
            del d["sensors"]  # no empty table in manifests without per-sensor settings
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SchemeSettings:
        known = {f.name for f in fields(cls)}
        bad = set(d) - known
        if bad:
            raise ConfigError(
                f"unknown scheme setting(s) {sorted(bad)}; allowed: {', '.join(sorted(known))}"
            )
        d = dict(d)
        for key in ("t_persist_s", "latch_window_s", "unlatch_s"):
            if d.get(key) == "inf":
                d[key] = math.inf
        return cls(**d)

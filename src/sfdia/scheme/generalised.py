"""Every sensor monitored: the generalised observer scheme (seed §3.3, §3.3.2; docs/scheme.md,
"Every sensor monitored").

With no trusted sensor, no residual can be independent of every failure. Instead (seed §3.3.2:
"residual vectors where each component is independent from a specific sensor") the residuals come
in *sets*: set k estimates every other sensor j from the sensors other than j and k, so set k never
reads sensor k. A failure of sensor k leaves set k quiet and disturbs every other set (each has a
residual of k itself), and the *signature table* — which sets a failure of each sensor fires —
names the sensor from the pattern. Optional *pair sets* exclude two sensors, so that two failures
at once leave one set quiet and can be isolated too. The isolated sensor is replaced by its
estimate from the validated others. The step is :func:`sfdia.scheme.gkernel.gos_step`; a stream of
samples (:meth:`GeneralisedScheme.step`) and a batch replay (:meth:`GeneralisedScheme.run`) give
identical numbers.

Names: a set is named by the sensors it excludes (``"BP"``, or ``"BP+CT"`` for a pair set); a
residual by ``SET:TARGET`` (``"BP:CT"``: coolant temperature estimated without BP and CT).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sfdia.errors import ConfigError, DataError, ModelError
from sfdia.io.table import Table
from sfdia.nets.basis import basis_kind, basis_predict_batch, basis_size
from sfdia.rates import check_rate
from sfdia.scheme import gkernel as GK
from sfdia.scheme.model import Feature, FeatureSpace, feature_matrix
from sfdia.scheme.runtime import Scheme
from sfdia.scheme.settings import SchemeSettings
from sfdia.scheme.trace import SchemeTrace
from sfdia.signals import SensorConfig

#: the compiled step's argument groups read from the scheme by name (gkernel.CONST_ARGS, ...)
_CONST = operator.attrgetter(*(GK.ARG_ATTRS.get(n, "_" + n) for n in GK.CONST_ARGS))
_STATE = operator.attrgetter(*(GK.ARG_ATTRS.get(n, "_" + n) for n in GK.STATE_ARGS))
#: estimator families the generalised scheme evaluates (linear in their parameters: n·(n − 1)
#: of them must fit in seconds and run at hundreds of times real time)
FAMILIES = {"ridge": "affine", "poly2": "quadratic"}
#: what the model file says it is (``structure`` in the manifest)
STRUCTURE = "generalised"
#: settings of SchemeSettings the generalised scheme does not have; a value other than the
#: default is refused (one error naming it) rather than silently ignored
UNSUPPORTED = {"commission_s": 0.0, "activity_gain": 0.0, "track_guard": 1.0,
               "unlatch_s": math.inf, "history_suspect": 0.0}


def set_name(excl: Sequence[str]) -> str:
    return "+".join(excl)


@dataclass
class LinearNet:
    """ŷ = pᵀφ(x) on scaled inputs (``family``: ``ridge`` affine, ``poly2`` quadratic)."""

    family: str
    ridge: float
    p: np.ndarray

    @property
    def kind(self) -> int:
        return basis_kind(FAMILIES[self.family])

    def predict(self, X: np.ndarray) -> np.ndarray:
        return basis_predict_batch(np.ascontiguousarray(X, dtype=np.float64), self.p, self.kind)


@dataclass
class Residual:
    """Residual ``target`` of the set excluding ``excluded``: inputs by feature name."""

    excluded: tuple[str, ...]
    target: str
    inputs: list[str]
    net: LinearNet

    @property
    def label(self) -> str:
        return f"{set_name(self.excluded)}:{self.target}"


@dataclass
class ResidualThresholds:
    """T_fast / T_slow per residual (in the order of the model's residuals)."""

    T_fast: np.ndarray
    T_slow: np.ndarray
    method: str = "ours"
    details: dict[str, Any] = field(default_factory=dict)
    labels: list[str] = field(default_factory=list)

    def to_dict(self, monitored: Sequence[str] | None = None) -> dict[str, Any]:
        """``monitored`` is accepted for the interface of :class:`sfdia.scheme.Thresholds`."""
        return {"method": self.method,
                "T_fast": {n: float(v) for n, v in zip(self.labels, self.T_fast, strict=True)},
                "T_slow": {n: float(v) for n, v in zip(self.labels, self.T_slow, strict=True)},
                "details": self.details}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], labels: list[str]) -> ResidualThresholds:
        try:
            tf = np.array([float(d["T_fast"][n]) for n in labels])
            ts = np.array([float(d["T_slow"][n]) for n in labels])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ModelError(f"thresholds: missing or invalid entry {exc}") from None
        return cls(tf, ts, str(d.get("method", "ours")), dict(d.get("details") or {}), labels)


@dataclass
class GeneralisedModel(FeatureSpace):
    """A trained all-monitored model: the residual sets, one accommodation estimator per sensor
    (from every other sensor), scaling, thresholds, settings."""

    config: SensorConfig
    rate_hz: float
    features: list[Feature]
    lo: np.ndarray
    span: np.ndarray
    residuals: list[Residual]
    accommodation: list[LinearNet]
    accommodation_inputs: list[list[str]]
    settings: SchemeSettings = field(default_factory=SchemeSettings)
    thresholds: ResidualThresholds | None = None
    validation_range: dict[str, tuple[float, float]] = field(default_factory=dict)
    training: dict[str, Any] = field(default_factory=dict)
    #: a residual of sensor k must fire for a failure of k when its T_slow is at most this share
    #: of the reference step H (:meth:`signature_table`)
    isolation_ratio: float = 0.9
    #: a hypothesis must stay isolated this long without a break before it is accommodated (at
    #: an onset the sets cross their thresholds one after another; the scheme uses the larger
    #: of this and the settings' ``persist_s``)
    isolation_persist_s: float = 0.5
    structure: str = STRUCTURE

    @property
    def monitored(self) -> list[str]:
        return self.config.names

    def source(self, feature: str) -> str:
        """The sensor a feature (a sensor or a history copy of one) is read from."""
        j = self.feature_index(feature)
        m = len(self.config.names)
        return self.config.names[j] if j < m else self.features[j - m].source

    def ranges(self) -> dict[str, float]:
        out = {n: self.config[n].span for n in self.config.names}
        out.update({n: hi - lo for n, (lo, hi) in self.validation_range.items()})
        return out

    @property
    def sets(self) -> list[tuple[str, ...]]:
        """The excluded sensors of each set, in order of first appearance."""
        out: list[tuple[str, ...]] = []
        for r in self.residuals:
            if r.excluded not in out:
                out.append(r.excluded)
        return out

    @property
    def set_names(self) -> list[str]:
        return [set_name(s) for s in self.sets]

    def sensitivity(self) -> np.ndarray:
        """(sets, sensors) bool: set s reads sensor k (as a target or an input, history features
        included), i.e. a failure of k can disturb set s."""
        names = self.config.names
        sets = self.sets
        sens = np.zeros((len(sets), len(names)), dtype=bool)
        for r in self.residuals:
            s = sets.index(r.excluded)
            sens[s, names.index(r.target)] = True
            for f in r.inputs:
                sens[s, names.index(self.source(f))] = True
        return sens

    def hypotheses(self) -> list[tuple[str, ...]]:
        """Failures the signature table knows: every single sensor, and every pair for which a
        pair set exists."""
        hyp: list[tuple[str, ...]] = [(n,) for n in self.config.names]
        hyp += [s for s in self.sets if len(s) == 2]
        return hyp

    def signature_table(self) -> np.ndarray:
        """(hypotheses, sets) int8: for a failure of each hypothesis, 0 the set stays quiet (it
        reads none of its sensors), 1 the set must fire (it has a residual of one of them whose
        T_slow is at most ``isolation_ratio`` × the reference step H, 50 % of the sensor's
        validation range: a step of H crosses it within −ln(1 − ratio)/ω_slow), −1 it may fire
        (it reads one of them, as an input or through a residual too coarse for H)."""
        sens = self.sensitivity()
        names = self.config.names
        sets = self.sets
        H = {n: 0.5 * v for n, v in self.ranges().items()}
        fine = np.zeros_like(sens)
        for r, res in enumerate(self.residuals):
            s = sets.index(res.excluded)
            ts = math.inf if self.thresholds is None else float(self.thresholds.T_slow[r])
            if self.thresholds is None or ts <= self.isolation_ratio * H[res.target]:
                fine[s, names.index(res.target)] = True
        out = np.zeros((len(self.hypotheses()), sens.shape[0]), dtype=np.int8)
        for h, hyp in enumerate(self.hypotheses()):
            reads = np.zeros(sens.shape[0], dtype=bool)
            must = np.zeros(sens.shape[0], dtype=bool)
            for k in hyp:
                reads |= sens[:, names.index(k)]
                must |= fine[:, names.index(k)]
            out[h] = np.where(must, 1, np.where(reads, -1, 0))
        return out

    def isolability(self) -> dict[str, Any]:
        """Which hypotheses the table can isolate from every other one: h is isolable when it
        has a must-fire set, and for every other hypothesis h' some set must fire for one and
        stay quiet for the other (a failure of h then never matches h'). Also: how many pairs
        of sensors have no pair set (two failures at once fire every set: not isolable)."""
        sig = self.signature_table()
        hyp = [set_name(h) for h in self.hypotheses()]
        ok, bad = [], []
        for a in range(len(hyp)):
            sep = bool(np.any(sig[a] == 1)) and all(
                np.any((sig[a] == 1) & (sig[b] == 0)) or np.any((sig[a] == 0) & (sig[b] == 1))
                for b in range(len(hyp)) if b != a)
            (ok if sep else bad).append(hyp[a])
        names = self.config.names
        pairs = {set_name(s) for s in self.sets if len(s) == 2}
        missing_pairs = sum(1 for a in range(len(names)) for b in range(a + 1, len(names))
                            if f"{names[a]}+{names[b]}" not in pairs)
        return {"isolable": ok, "not_isolable": bad, "pairs_not_isolable": missing_pairs,
                "isolation_ratio": self.isolation_ratio,
                "must_fire_sets": {h: int(np.sum(sig[a] == 1)) for a, h in enumerate(hyp)}}

    def memory_bytes(self) -> int:
        return int(self.lo.nbytes + self.span.nbytes
                   + sum(r.net.p.nbytes for r in self.residuals)
                   + sum(a.p.nbytes for a in self.accommodation))

    def check(self) -> None:
        """Consistency of a loaded or trained model (one error naming the entry)."""
        names = self.config.names
        nf = len(self.feature_names)
        if self.lo.shape != (nf,) or self.span.shape != (nf,) or not np.all(self.span > 0):
            raise ModelError(f"scaling: expected {nf} values with span > 0")
        for r in self.residuals:
            if r.target not in names or any(e not in names for e in r.excluded):
                raise ModelError(f"residual {r.label}: unknown sensor")
            srcs = {self.source(f) for f in r.inputs}
            if r.target in srcs or set(r.excluded) & srcs:
                raise ModelError(f"residual {r.label}: reads a sensor its set excludes")
            _check_net(r.net, len(r.inputs), f"residual {r.label}")
        if len(self.accommodation) != len(names) or len(self.accommodation_inputs) != len(names):
            raise ModelError(f"accommodation: expected one estimator per sensor ({len(names)})")
        for n, net, ins in zip(names, self.accommodation, self.accommodation_inputs, strict=True):
            if n in {self.source(f) for f in ins}:
                raise ModelError(f"accommodation estimator of {n}: reads {n} itself")
            _check_net(net, len(ins), f"accommodation estimator of {n}")
        if self.thresholds is not None:
            k = len(self.residuals)
            for lab, a in (("T_fast", self.thresholds.T_fast), ("T_slow", self.thresholds.T_slow)):
                a = np.asarray(a, dtype=np.float64)
                if a.shape != (k,) or np.any(np.isnan(a)) or np.any(a <= 0):
                    raise ModelError(f"thresholds {lab}: expected {k} positive values, one per "
                                     "residual")


def _check_net(net: LinearNet, n_in: int, what: str) -> None:
    if net.family not in FAMILIES:
        raise ModelError(f"{what}: family {net.family!r}; the generalised scheme evaluates "
                         f"{', '.join(FAMILIES)}")
    size = basis_size(net.kind, n_in)
    if net.p.shape != (size,) or not np.all(np.isfinite(net.p)):
        raise ModelError(f"{what}: expected {size} finite weights, got shape {net.p.shape}")


def check_settings(settings: SchemeSettings) -> None:
    """Settings the generalised scheme cannot honour are one error naming them."""
    for key, default in UNSUPPORTED.items():
        if getattr(settings, key) != default:
            raise ConfigError(f"setting {key} = {getattr(settings, key)}: not available with "
                              "every sensor monitored (the generalised scheme); leave it at "
                              f"{default:g}")
    if settings.sensors:
        raise ConfigError("per-sensor settings (sensors.NAME.KEY) are not available with every "
                          "sensor monitored (the generalised scheme)")


@dataclass
class GeneralisedTrace(SchemeTrace):
    """A :class:`SchemeTrace` (every sensor monitored) plus what the residual sets decided.

    In this trace, per sensor k: A and G the estimate of k from the validated others, R = S − A;
    R_fast / R_slow the *isolation evidence* of k, normalised (T_fast = T_slow = 1): the smallest
    score (max |filtered residual| / threshold) of the sets that read k — a failure of k is
    isolated once every one of them is above 1 and the sets that do not read k stay below.
    ``pattern`` (n,) the code of :data:`sfdia.scheme.gkernel.PATTERNS` at each sample,
    ``hypothesis`` (n,) the isolated hypothesis (index into ``hypotheses``, −1: none),
    ``Z_fast``/``Z_slow`` (n, sets) every set's score, ``RF_all``/``RS_all`` (n, residuals) the
    filtered residuals in sensor units."""

    pattern: np.ndarray | None = None
    hypothesis: np.ndarray | None = None
    Z_fast: np.ndarray | None = None
    Z_slow: np.ndarray | None = None
    RF_all: np.ndarray | None = None
    RS_all: np.ndarray | None = None
    set_names: list[str] = field(default_factory=list)
    hypotheses: list[str] = field(default_factory=list)
    residual_labels: list[str] = field(default_factory=list)
    signature: np.ndarray | None = None

    def pattern_stretches(self, codes: Sequence[int] = (GK.NOT_ISOLABLE, GK.CONFLICT)
                          ) -> list[dict[str, Any]]:
        """Stretches of consecutive samples whose pattern code is in ``codes``: start, end,
        samples, the code's name and the sets that fired most at once."""
        if self.pattern is None or self.n == 0:
            return []
        sel = np.isin(self.pattern, list(codes))
        edges = np.flatnonzero(np.diff(np.concatenate(([0], sel.astype(np.int8), [0]))))
        out = []
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            fired = self.Z_slow[a:b] > 1.0 if self.Z_slow is not None else None
            n_fired = int(fired.sum(axis=1).max()) if fired is not None else None
            out.append({"start_s": float(self.t[a]), "end_s": float(self.t[b - 1]),
                        "samples": int(b - a),
                        "pattern": GK.PATTERNS[int(np.bincount(self.pattern[a:b]).argmax())],
                        "sets_fired_max": n_fired})
        return out

    def isolation_summary(self, limit: int = 50) -> dict[str, Any]:
        """For result files (``isolation_logic``): the structure, samples per pattern, and the
        stretches where the pattern could not be isolated (several failures, a process change)."""
        counts = {name: 0 for name in GK.PATTERNS}
        if self.pattern is not None:
            for code, c in enumerate(np.bincount(self.pattern, minlength=len(GK.PATTERNS))):
                counts[GK.PATTERNS[code]] = int(c)
        stretches = self.pattern_stretches()
        return {
            "structure": STRUCTURE,
            "sets": list(self.set_names),
            "hypotheses": list(self.hypotheses),
            "signature_table": ({h: {"must_fire": [s for s, v in zip(self.set_names, row,
                                                                       strict=True) if v == 1],
                                     "quiet": [s for s, v in zip(self.set_names, row,
                                                                 strict=True) if v == 0]}
                                 for h, row in zip(self.hypotheses, self.signature, strict=True)}
                                if self.signature is not None else None),
            "pattern_samples": counts,
            "not_isolable_count": len(stretches),
            "not_isolable_s": float(sum(s["samples"] for s in stretches) / _rate(self)),
            "not_isolable": stretches[:limit],
        }


def _rate(trace: SchemeTrace) -> float:
    return float(1.0 / np.median(np.diff(trace.t))) if trace.n > 1 else 1.0


def concat_gtraces(parts: list[GeneralisedTrace]) -> GeneralisedTrace:
    """Consecutive runs of one scheme (state carried over) as one trace."""
    if len(parts) == 1:
        return parts[0]
    p0 = parts[0]

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts], axis=0)

    return GeneralisedTrace(
        cat("t"), p0.names, p0.monitored, cat("S"), cat("V"), cat("A"), cat("G"), cat("R"),
        cat("R_fast"), cat("R_slow"), cat("LE"), cat("AE"), cat("latched"), cat("learning"),
        p0.T_fast, p0.T_slow, p0.T_release, None, None, cat("handed_back"),
        cat("pattern"), cat("hypothesis"), cat("Z_fast"), cat("Z_slow"), cat("RF_all"),
        cat("RS_all"), p0.set_names, p0.hypotheses, p0.residual_labels, p0.signature)


@dataclass
class GeneralisedStatus:
    """What one step decided: per sensor (length m) and the pattern."""

    A: np.ndarray
    R: np.ndarray
    LE: np.ndarray
    AE: np.ndarray
    latched: np.ndarray
    pattern: str
    hypothesis: str | None
    Z_slow: np.ndarray
    learning: bool = False


def _net_arrays(model: GeneralisedModel, nets: list[tuple[LinearNet, list[str]]],
                np_max: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The compiled step's arrays of a list of (network, inputs): input feature indices and
    counts, parameters (padded to ``np_max``) and basis kinds."""
    n, nf = len(nets), len(model.feature_names)
    idx_a = np.zeros((n, nf), dtype=np.int64)
    n_a = np.zeros(n, dtype=np.int64)
    p_a = np.zeros((n, np_max))
    kind_a = np.zeros(n, dtype=np.int64)
    for r, (net, ins) in enumerate(nets):
        idx = [model.feature_index(name) for name in ins]
        idx_a[r, : len(idx)] = idx
        n_a[r] = len(idx)
        p_a[r, : net.p.shape[0]] = net.p
        kind_a[r] = net.kind
    return idx_a, n_a, p_a, kind_a


def _step_params(st: SchemeSettings, rate_hz: float, isolation_persist_s: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The generalised step's integer (``GK.I_*``) and real (``GK.F_*``) settings at
    ``rate_hz``; an infinite time is 1e300."""
    ip = np.zeros(GK.N_IPARAMS, dtype=np.int64)
    ip[GK.I_NLATCH] = int(st.n_latch)
    ip[GK.I_ACCOM] = int(st.accommodation)
    ip[GK.I_INVALID_COUNTS] = int(st.invalid_counts)
    fp = np.zeros(GK.N_FPARAMS)
    fp[GK.F_AFAST] = math.exp(-st.omega_fast / rate_hz)
    fp[GK.F_ASLOW] = math.exp(-st.omega_slow / rate_hz)
    fp[GK.F_WARMUP] = st.warmup_s
    fp[GK.F_PERSIST] = max(st.persist_s, isolation_persist_s)
    fp[GK.F_TPERSIST] = st.t_persist_s if math.isfinite(st.t_persist_s) else 1e300
    fp[GK.F_RELEASE] = st.release_ratio
    fp[GK.F_LATCHWIN] = st.latch_window_s if math.isfinite(st.latch_window_s) else 1e300
    return ip, fp


class GeneralisedScheme:
    """The generalised scheme on one model; the interface of :class:`sfdia.scheme.Scheme` where
    it applies (``run``, ``run_recording``, ``step``, ``step_into``, ``trace_of``, ``reset``).
    Nothing adapts online: ``learning`` is always off."""

    def __init__(self, model: GeneralisedModel, settings: SchemeSettings | None = None,
                 thresholds: ResidualThresholds | None = None, rate_hz: float | None = None
                 ) -> None:
        self.model = model
        self.settings = st = settings or model.settings
        check_settings(st)
        th = thresholds or model.thresholds
        if th is None:
            raise ModelError("the model has no thresholds yet: train it with tuning")
        nr = len(model.residuals)
        for label, arr in (("T_fast", th.T_fast), ("T_slow", th.T_slow)):
            a = np.asarray(arr, dtype=np.float64)
            if a.shape != (nr,) or np.any(np.isnan(a)) or np.any(a <= 0):
                raise ModelError(f"thresholds {label}: expected {nr} positive values (one per "
                                 f"residual), got shape {a.shape}")
        self.thresholds = th
        self.rate_hz = float(rate_hz or model.rate_hz)
        check_rate(self.rate_hz, error=ModelError)
        cfg = model.config
        self.names = cfg.names
        self.monitored = cfg.names
        m = len(self.names)
        self._vlo = np.array([s.lo for s in cfg.sensors])
        self._vhi = np.array([s.hi for s in cfg.sensors])
        self._lo = np.ascontiguousarray(model.lo, dtype=np.float64)
        self._span = np.ascontiguousarray(model.span, dtype=np.float64)
        self._extra_src = np.array([cfg.index(f.source) for f in model.features], dtype=np.int64)
        self._extra_a = np.array([f.coefficient(self.rate_hz) for f in model.features])
        sets = model.sets
        self.set_names = model.set_names
        hyps = model.hypotheses()
        self.hypotheses = [set_name(h) for h in hyps]
        self._res_target = np.array([cfg.index(r.target) for r in model.residuals], dtype=np.int64)
        self._res_set = np.array([sets.index(r.excluded) for r in model.residuals], dtype=np.int64)
        np_max = max([r.net.p.shape[0] for r in model.residuals]
                     + [a.p.shape[0] for a in model.accommodation])
        self._res_idx, self._res_n, self._res_p, self._res_kind = _net_arrays(
            model, [(res.net, res.inputs) for res in model.residuals], np_max)
        self._acc_idx, self._acc_n, self._acc_p, self._acc_kind = _net_arrays(
            model, list(zip(model.accommodation, model.accommodation_inputs, strict=True)),
            np_max)
        # k estimated without k and l: the residual of k in the single set excluding l
        self._pair_net = np.full((m, m), -1, dtype=np.int64)
        for r, res in enumerate(model.residuals):
            if len(res.excluded) == 1:
                self._pair_net[cfg.index(res.target), cfg.index(res.excluded[0])] = r
        self._sens = np.ascontiguousarray(model.sensitivity())
        self._hyp_sig = np.ascontiguousarray(model.signature_table())
        self._hyp_a = np.array([cfg.index(h[0]) for h in hyps], dtype=np.int64)
        self._hyp_b = np.array([cfg.index(h[1]) if len(h) > 1 else -1 for h in hyps],
                               dtype=np.int64)
        self._Tf = np.ascontiguousarray(th.T_fast, dtype=np.float64)
        self._Ts = np.ascontiguousarray(th.T_slow, dtype=np.float64)
        self._ip, self._fp = _step_params(st, self.rate_hz, model.isolation_persist_s)
        self._log: list[tuple[int, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.reset()

    # --- state -----------------------------------------------------------------------------------
    def reset(self) -> None:
        """A fresh decision state (filters, histories, episodes)."""
        m = len(self.names)
        q = len(self.model.features)
        nr = len(self.model.residuals)
        self._held = np.zeros(m)
        self._zS = np.zeros(q)
        self._zU = np.zeros(q)
        self._rf = np.zeros(nr)
        self._rs = np.zeros(nr)
        self._fstate = np.zeros((GK.N_FSTATE, m))
        self._istate = np.zeros((GK.N_ISTATE, m), dtype=np.int64)
        self._gstate = np.zeros(GK.N_GSTATE)
        self._hstate = np.full(GK.N_HSTATE, -1, dtype=np.int64)
        self._first = True
        self._n_steps = 0
        self._log = []
        self._buf: tuple[np.ndarray, ...] | None = None

    restart = reset

    def _const(self) -> tuple[np.ndarray, ...]:
        """The compiled step's constant arguments, packed by name (:data:`GK.CONST_ARGS`)."""
        return _CONST(self)

    def _state(self) -> tuple[np.ndarray, ...]:
        """The compiled step's state arguments, packed by name (:data:`GK.STATE_ARGS`)."""
        return _STATE(self)

    # --- streaming ---------------------------------------------------------------------------------
    def _sample_vector(self, sample: np.ndarray | Mapping[str, float]) -> np.ndarray:
        if isinstance(sample, Mapping):
            unknown = set(sample) - set(self.names)
            if unknown:
                raise DataError(f"unknown sensor(s) {sorted(unknown)}; known: "
                                f"{', '.join(self.names)}")
            return np.array([float(sample.get(n, np.nan)) for n in self.names])
        s = np.ascontiguousarray(sample, dtype=np.float64)
        if s.shape != (len(self.names),):
            raise DataError(f"sample has shape {s.shape}; expected ({len(self.names)},) in order "
                            f"{', '.join(self.names)}")
        return s

    def _outputs(self) -> tuple[np.ndarray, ...]:
        m = len(self.names)
        ns, nr = len(self.set_names), len(self.model.residuals)
        return (np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m),
                np.zeros(m, dtype=np.bool_), np.zeros(m, dtype=np.bool_),
                np.zeros(m, dtype=np.bool_), np.empty(ns), np.empty(ns), np.empty(nr),
                np.empty(nr), np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64))

    def _step(self, s: np.ndarray, t: float) -> tuple[np.ndarray, ...]:
        if self._buf is None:
            nf = self._lo.shape[0]
            self._buf = (np.empty(nf), np.empty(nf), np.empty(len(self.names)), np.empty(nf),
                         np.zeros(len(self.set_names), dtype=np.bool_))
        out = self._outputs()
        GK.gos_step(s, float(t), self._first, *self._const(), *self._state(), *self._buf, *out)
        self._first = False
        self._n_steps += 1
        return out

    def step(self, sample: np.ndarray | Mapping[str, float], t: float | None = None
             ) -> tuple[np.ndarray, GeneralisedStatus]:
        """Validate one sample (array in ``names`` order, or a mapping name → value; missing =
        NaN); ``t`` defaults to the sample count / rate. Returns (V, status)."""
        s = self._sample_vector(sample)
        if t is None:
            t = self._n_steps / self.rate_hz
        V, A, R, _, _, LE, AE, LAT, _, ZS, _, _, code, hyp = self._step(s, t)
        h = int(hyp[0])
        return V, GeneralisedStatus(A, R, LE, AE, LAT, GK.PATTERNS[int(code[0])],
                                    self.hypotheses[h] if h >= 0 else None, ZS)

    def step_into(self, s: np.ndarray, t: float, out: tuple[np.ndarray, ...],
                  threshold: np.ndarray | None = None) -> bool:
        """The loop form of :meth:`step` (closed loop): fills the rows (V, A, G, R, R_fast,
        R_slow, LE, AE, latched[, handed_back]) and keeps the pattern for :meth:`trace_of`
        (``threshold``: left as it is; this scheme's thresholds are per residual, in its trace)."""
        V, A, R, EF, ES, LE, AE, LAT, ZF, ZS, RF, RS, code, hyp = self._step(
            np.ascontiguousarray(s, dtype=np.float64), t)
        for dst, src in zip(out, (V, A, A, R, EF, ES, LE, AE, LAT), strict=False):
            dst[:] = src
        if len(out) > 9:
            out[9][:] = False
        self._log.append((int(code[0]), int(hyp[0]), ZF, ZS, RF, RS))
        return False

    # --- batch -----------------------------------------------------------------------------------
    def run(self, data: Table | np.ndarray, t: np.ndarray | None = None, reset: bool = True
            ) -> GeneralisedTrace:
        """Replay a whole recording (a :class:`Table` with every sensor, or an (n, m) array)."""
        if isinstance(data, Table):
            S = data.array(self.names)
            t = data.t
        else:
            S = np.ascontiguousarray(data, dtype=np.float64)
            if S.ndim != 2 or S.shape[1] != len(self.names):
                raise DataError(f"data has shape {S.shape}; expected (n, {len(self.names)})")
            if t is None:
                t = np.arange(S.shape[0]) / self.rate_hz
        S = np.ascontiguousarray(S, dtype=np.float64)
        t = np.ascontiguousarray(t, dtype=np.float64)
        n = S.shape[0]
        if n >= 3:
            dt = np.diff(t)
            ts = 1.0 / self.rate_hz
            if np.any(np.abs(dt - ts) > 1e-3 * ts + 1e-9):
                raise DataError(
                    f"data is not sampled at the scheme's {self.rate_hz:g} Hz (time steps from "
                    f"{dt.min():.4g} to {dt.max():.4g} s); resample it onto the scheme's grid "
                    "first, and run each stretch between time gaps on its own")
        if reset:
            self.reset()
        m, ns, nr = len(self.names), len(self.set_names), len(self.model.residuals)
        V, A, R, EF, ES = (np.empty((n, m)) for _ in range(5))
        LE, AE, LAT = (np.zeros((n, m), dtype=np.bool_) for _ in range(3))
        ZF, ZS = np.empty((n, ns)), np.empty((n, ns))
        RF, RS = np.empty((n, nr)), np.empty((n, nr))
        CODE = np.zeros(n, dtype=np.int64)
        HYP = np.zeros(n, dtype=np.int64)
        if n:
            GK.gos_run(S, t, self._first, *self._const(), *self._state(),
                       V, A, R, EF, ES, LE, AE, LAT, ZF, ZS, RF, RS, CODE, HYP)
            self._first = False
            self._n_steps += n
        return self._trace(t, S, V, A, R, EF, ES, LE, AE, LAT, CODE, HYP, ZF, ZS, RF, RS)

    def run_recording(self, S: np.ndarray, t: np.ndarray) -> GeneralisedTrace:
        """One recording with time gaps from a fresh state, the state carried over the gaps."""
        from sfdia.io.load import recording_runs

        parts = [self.run(S[a:b], t[a:b], reset=(k == 0))
                 for k, (a, b) in enumerate(recording_runs(t, self.rate_hz))]
        return concat_gtraces(parts)

    def _trace(self, t, S, V, A, R, EF, ES, LE, AE, LAT, CODE, HYP, ZF, ZS, RF, RS
               ) -> GeneralisedTrace:
        """The trace record of samples run, from their arrays.

        Long on purpose: one argument per array of the trace record, in GeneralisedTrace's
        order."""
        n, m = V.shape
        ones = np.ones(m)
        return GeneralisedTrace(
            t, list(self.names), list(self.monitored), S, V, A, A.copy(), R, EF, ES, LE, AE, LAT,
            np.zeros(n, dtype=np.bool_), ones, ones.copy(), ones * self.settings.release_ratio,
            None, None, np.zeros((n, m), dtype=np.bool_), CODE, HYP, ZF, ZS, RF, RS,
            list(self.set_names), list(self.hypotheses),
            [r.label for r in self.model.residuals], self._hyp_sig.copy())

    def trace_of(self, t: np.ndarray, S: np.ndarray, V: np.ndarray, A: np.ndarray,
                 G: np.ndarray, R: np.ndarray, RF: np.ndarray, RS: np.ndarray, LE: np.ndarray,
                 AE: np.ndarray, LAT: np.ndarray, LEARN: np.ndarray,
                 HB: np.ndarray | None = None, TSE: np.ndarray | None = None
                 ) -> GeneralisedTrace:
        """The trace of the samples run by a loop of :meth:`step_into` (the last len(t) ones).

        Long on purpose: the signature of Scheme.trace_of (the live core calls either), one
        argument per array of the trace record."""
        n = len(t)
        log = self._log[-n:] if n else []
        if len(log) != n:
            raise DataError(f"trace_of: {n} samples given, {len(log)} stepped since the reset")
        CODE = np.array([g[0] for g in log], dtype=np.int64)
        HYP = np.array([g[1] for g in log], dtype=np.int64)
        ZF, ZS, RFa, RSa = (np.array([g[c] for g in log]) for c in (2, 3, 4, 5))
        return self._trace(t, S, V, A, R, RF, RS, LE, AE, LAT, CODE, HYP, ZF, ZS, RFa, RSa)

    # --- decisions ---------------------------------------------------------------------------------
    def clear_decisions(self, sensors: Sequence[str] | None = None) -> list[str]:
        """A service reset: episodes, latches and episode counts of ``sensors`` (default all)
        are cleared; filters and histories are kept. Returns the sensors that were accommodated."""
        names = list(self.names) if sensors is None else list(sensors)
        unknown = [n for n in names if n not in self.names]
        if unknown:
            raise DataError(f"unknown sensor(s): {', '.join(unknown)}; sensors: "
                            f"{', '.join(self.names)}")
        cleared = []
        for n in names:
            k = self.names.index(n)
            if self._istate[GK.S_ACTIVE, k] or self._istate[GK.S_LATCHED, k]:
                cleared.append(n)
            for row in (GK.S_ACTIVE, GK.S_LATCHED, GK.S_EPISODES, GK.S_BYPATTERN):
                self._istate[row, k] = 0
        return cleared

    @property
    def latched_ever(self) -> bool:
        return bool(self._istate[GK.S_LATCHED].any())

    def commissioning(self) -> dict[str, object]:
        return {"commission_s": 0.0, "applied": False, "sensors": {}, "warnings": []}

    def memory_bytes(self) -> int:
        return int(sum(a.nbytes for a in self._const() + self._state()))


def make_scheme(model: Any, settings: SchemeSettings | None = None, thresholds: Any = None,
                rate_hz: float | None = None) -> Any:
    """The scheme a model runs on: :class:`GeneralisedScheme` for an all-monitored model,
    :class:`sfdia.scheme.Scheme` otherwise."""
    if isinstance(model, GeneralisedModel):
        return GeneralisedScheme(model, settings, thresholds, rate_hz)
    return Scheme(model, settings, thresholds, rate_hz)


def residual_feature_matrix(model: GeneralisedModel, X: np.ndarray) -> np.ndarray:
    """Scaled features (n, m + q) of raw sensor rows, as the step computes them."""
    return feature_matrix(model, X)  # type: ignore[arg-type]

"""The running scheme: ``Scheme.step(sample)`` for streams, ``Scheme.run(frame)`` for whole arrays.

Both call the same compiled :func:`sfdia.scheme.kernel.scheme_step`, so a stream of samples and a
batch replay give identical outputs and identical final network state.

A ``Scheme`` owns a *copy* of the model's networks: online learning adapts the copy, never the model
on disk (``Scheme.adapted_model()`` hands the adapted networks back).
"""

from __future__ import annotations

import copy
import math
import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from sfdia.errors import DataError, ModelError
from sfdia.io.table import Table
from sfdia.nets.emran import inverse_widths
from sfdia.rates import check_rate
from sfdia.scheme import kernel as KN
from sfdia.scheme.model import Model, Thresholds
from sfdia.scheme.settings import SchemeSettings
from sfdia.scheme.trace import SchemeTrace, concat_traces
from sfdia.signals import SensorConfig, SensorSpec

#: the compiled step's argument groups read from a Scheme by name (kernel.CONST_ARGS, STATE_ARGS)
_CONST = operator.attrgetter(*(KN.ARG_ATTRS.get(n, "_" + n) for n in KN.CONST_ARGS))
_STATE = operator.attrgetter(*(KN.ARG_ATTRS.get(n, "_" + n) for n in KN.STATE_ARGS))


@dataclass
class StepStatus:
    """What one step decided, per monitored sensor (arrays of length k) and globally."""

    A: np.ndarray
    G: np.ndarray
    R: np.ndarray
    R_fast: np.ndarray
    R_slow: np.ndarray
    LE: np.ndarray
    AE: np.ndarray
    latched: np.ndarray
    learning: bool
    #: per monitored sensor: in an episode or latched, but handed back to the EMS (outside the
    #: training domain, ``domain_handback``): V is the raw reading at this sample
    handed_back: np.ndarray | None = None


#: share of the samples after a commissioning stretch with the estimate outside the range the
#: stretch covered, above which the commissioning report warns
COVERAGE_WARN_SHARE = 0.10


# --- the constant arrays of the compiled step (sfdia.scheme.kernel's parameter tables) ----------
def _check_thresholds(th: Thresholds, monitored: Sequence[str]) -> None:
    """One ModelError unless T_fast and T_slow hold one positive value per monitored sensor."""
    k_mon = len(monitored)
    for label, arr in (("T_fast", th.T_fast), ("T_slow", th.T_slow)):
        a = np.asarray(arr, dtype=np.float64)
        if a.shape != (k_mon,) or np.any(np.isnan(a)) or np.any(a <= 0):
            raise ModelError(f"thresholds {label}: expected {k_mon} positive values (one per "
                             f"monitored sensor {', '.join(monitored)}), got {a.tolist()}")


def _int_params(st: SchemeSettings) -> np.ndarray:
    """The step's integer settings (``KN.I_*``): latch count and the switches."""
    ip = np.zeros(KN.N_IPARAMS, dtype=np.int64)
    ip[KN.I_NLATCH] = int(st.n_latch)
    ip[KN.I_ACCOM] = int(st.accommodation)
    ip[KN.I_LEARN] = int(st.online_learning and st.eta_online > 0)
    ip[KN.I_LEARN_ACC] = int(st.learn_while_accommodated)
    ip[KN.I_RELEASE_FAST] = int(st.release_on == "fast")
    ip[KN.I_HANDBACK] = int(st.domain_handback)
    ip[KN.I_INVALID_COUNTS] = int(st.invalid_counts)
    ip[KN.I_ADAPT] = int(st.adaptation == "protected")
    return ip


def _float_params(st: SchemeSettings, rate_hz: float, t_trained_s: float) -> np.ndarray:
    """The step's global real settings (``KN.F_*``) at ``rate_hz``; an infinite time is 1e300."""
    fp = np.zeros(KN.N_FPARAMS)
    fp[KN.F_AFAST] = math.exp(-st.omega_fast / rate_hz)
    fp[KN.F_ASLOW] = math.exp(-st.omega_slow / rate_hz)
    fp[KN.F_TPERSIST] = st.t_persist_s if math.isfinite(st.t_persist_s) else 1e300
    fp[KN.F_TLEARN0] = t_trained_s
    fp[KN.F_WARMUP] = st.warmup_s
    fp[KN.F_PERSIST] = st.persist_s
    fp[KN.F_DOMAIN] = st.domain_margin  # 0: no training-domain check
    fp[KN.F_COMMISSION] = st.commission_s
    fp[KN.F_LATCHWIN] = st.latch_window_s if math.isfinite(st.latch_window_s) else 1e300
    fp[KN.F_UNLATCH] = st.unlatch_s if math.isfinite(st.unlatch_s) else 1e300
    return fp


def _sensor_params(st: SchemeSettings, th: Thresholds, cfg: SensorConfig,
                   rate_hz: float) -> np.ndarray:
    """(``KN.N_SPARAMS``, k) the per-monitored-sensor settings (``KN.P_*``; the sensor's own
    values of ``SchemeSettings.sensors`` over the global ones), the stuck-at check and the
    bounds on the accommodated output."""
    monitored = cfg.monitored
    sp = np.zeros((KN.N_SPARAMS, len(monitored)))
    for i, name in enumerate(monitored):
        si = st.for_sensor(name)
        sp[KN.P_AFAST, i] = math.exp(-si.omega_fast / rate_hz)
        sp[KN.P_ASLOW, i] = math.exp(-si.omega_slow / rate_hz)
        sp[KN.P_PERSIST, i] = si.persist_s
        sp[KN.P_ACTGAIN, i] = si.activity_gain * rate_hz  # β / Ts
        sp[KN.P_AACT, i] = math.exp(-1.0 / (si.activity_tau_s * rate_hz))
        sp[KN.P_GUARD, i] = si.track_guard
        sp[KN.P_ADBAR, i] = math.exp(-1.0 / (60.0 * rate_hz))
        sp[KN.P_FAST_DECIDES, i] = float(si.fast_decides)
        sp[KN.P_HSUSPECT, i] = si.history_suspect
        # the jump test, where the calibration set one (+inf: off)
        filt, tau_j, t_j = th.jump.get(name, ("fast", 60.0, np.inf))
        sp[KN.P_AJUMP, i] = math.exp(-1.0 / (tau_j * rate_hz))
        sp[KN.P_TJUMP, i] = t_j
        sp[KN.P_JREL, i] = st.release_ratio * t_j
        sp[KN.P_JFAST, i] = float(filt == "fast")
        # the stuck-at check, where the calibration set one (+inf: off)
        sp[KN.P_STUCK_S, i], sp[KN.P_STUCK_MOVE, i] = th.stuck.get(
            name, (np.inf, np.inf)) if st.stuck_check else (np.inf, np.inf)
        _estimate_bounds(sp, i, cfg, cfg[name])
    return sp


def trusted_feature_index(model: Model, var: str, label: str,
                          error: type[Exception] = ModelError) -> int:
    """The feature index of ``var``, a feature of the model that reads trusted sensors only (a
    trusted sensor or a history feature of one: a regime variable, a tracking input); an
    ``error`` starting with ``label`` else."""
    cfg = model.config
    names = model.feature_names
    if var not in names:
        raise error(f"{label} {var!r} is not a feature of this model: {', '.join(names)}")
    f = names.index(var)
    src = var if f < len(cfg.names) else model.features[f - len(cfg.names)].source
    if src not in cfg.trusted:
        raise error(f"{label} {var!r} reads {src}, a monitored sensor; it must read a "
                    f"trusted one ({', '.join(cfg.trusted)})")
    return f


def _schedule_features(model: Model, th: Thresholds) -> list[int]:
    """Per monitored sensor the feature index its threshold schedule steps on (−1: act, or no
    schedule). A regime variable must read trusted sensors only: one that followed a monitored
    sensor would let that sensor's failure move its own threshold."""
    cfg = model.config
    bad = sorted(set(th.schedule_on) - set(cfg.monitored))
    if bad:
        raise ModelError(f"threshold schedule for {bad[0]}: not a monitored sensor; "
                         f"monitored: {', '.join(cfg.monitored)}")
    return [-1 if (var := th.schedule_on.get(name)) is None
            else trusted_feature_index(model, var, f"threshold schedule of {name}: regime variable")
            for name in cfg.monitored]


def _estimate_bounds(sp: np.ndarray, i: int, cfg: SensorConfig, spec: SensorSpec) -> None:
    """Column ``i`` of ``sp``: the physical bounds on the accommodated output of ``spec``
    (configuration; none: ±inf), each a reference sensor and offset with an optional condition
    and alternative."""
    for row_ref, row_if, b, none in (
            (KN.P_VMIN_REF, KN.P_VMIN_IF_REF, spec.estimate_min, -np.inf),
            (KN.P_VMAX_REF, KN.P_VMAX_IF_REF, spec.estimate_max, np.inf)):
        sp[row_ref, i] = -1.0 if b is None or b.ref is None else cfg.index(b.ref)
        sp[row_ref + 1, i] = none if b is None else b.offset
        cond = None if b is None else b.when
        other = None if b is None else b.otherwise
        sp[row_if, i] = -1.0 if cond is None else cfg.index(cond.ref)
        sp[row_if + 1, i] = 0.0 if cond is None else cond.level
        sp[row_if + 2, i] = 1.0 if cond is None or cond.op == ">" else -1.0
        sp[row_if + 3, i] = (-1.0 if other is None or other.ref is None
                             else cfg.index(other.ref))
        sp[row_if + 4, i] = none if other is None else other.offset


def _bank_arrays(model: Model, nets: Sequence, eta_online: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The 2k networks' constant arrays (residual bank, then approximation bank): input feature
    indices and counts, linear parameters, basis kinds and online-learning vectors."""
    k2 = len(nets)
    inputs = model.residual_inputs + model.approximation_inputs
    in_idx = np.zeros((k2, len(model.feature_names)), dtype=np.int64)
    in_n = np.zeros(k2, dtype=np.int64)
    plin = np.zeros((k2, max(e.p.shape[0] for e in nets)))
    bkind = np.array([e.kind for e in nets], dtype=np.int64)
    P = np.zeros((k2, len(nets[0].config.vector())))
    for b, (est, names) in enumerate(zip(nets, inputs, strict=True)):
        idx = [model.feature_index(n) for n in names]
        in_idx[b, : len(idx)] = idx
        in_n[b] = len(idx)
        plin[b, : est.p.shape[0]] = est.p
        P[b] = est.online_vector(eta_online)
    return in_idx, in_n, plin, bkind, P


def _learning_params(st: SchemeSettings, cfg: SensorConfig, Ts: np.ndarray, span: np.ndarray,
                     rate_hz: float, zfeat: Sequence[int]) -> np.ndarray:
    """(2k, ``KN.N_LPARAMS``) protected adaptation (kernel step 7): the bound B of each network's
    correction, a fraction of its sensor's T_slow in scaled units; forgetting and prior per
    sample; ``zfeat`` per monitored sensor the tracking input's feature index (−1: none)."""
    monitored = cfg.monitored
    k = len(monitored)
    lp = np.zeros((2 * k, KN.N_LPARAMS))
    for b in range(2 * k):
        i = b % k
        j = cfg.index(monitored[i])
        # guarded tracking: the correction may take up the whole widening, g − 1 of T_slow
        bound = st.track_bound + st.for_sensor(monitored[i]).track_guard - 1.0
        lp[b, KN.L_BOUND] = bound * float(Ts[i]) / float(span[j])
        lp[b, KN.L_FORGET] = math.exp(-1.0 / (st.track_tau_s * rate_hz))
        lp[b, KN.L_P0] = 1.0 / max(1.0, st.track_prior_s * rate_hz)
        lp[b, KN.L_ZFEAT] = zfeat[i]
    return lp


def _track_inputs(model: Model, st: SchemeSettings) -> list[int]:
    """Per monitored sensor the feature index of its correction's tracking input
    (``track_input``; −1: none). It must read trusted sensors only: a correction linear in a
    monitored sensor would follow that sensor's failure."""
    return [trusted_feature_index(model, var, f"track_input of {name}:")
            if (var := st.for_sensor(name).track_input) else -1
            for name in model.config.monitored]


class Scheme:
    """SFDIA on one model. ``settings`` and ``thresholds`` default to those stored in the model."""

    def __init__(
        self,
        model: Model,
        settings: SchemeSettings | None = None,
        thresholds: Thresholds | None = None,
        rate_hz: float | None = None,
    ) -> None:
        if not model.config.trusted:
            raise ModelError("every sensor of this model is monitored: it runs on the generalised "
                             "scheme (sfdia.scheme.generalised.GeneralisedScheme, or make_scheme)")
        self.model = model
        self.settings = settings or model.settings
        th = thresholds or model.thresholds
        if th is None:
            raise ModelError("the model has no thresholds yet: run `sfdia tune` on it first")
        self.thresholds = th
        _check_thresholds(th, model.monitored)
        self.rate_hz = float(rate_hz or model.rate_hz)
        check_rate(self.rate_hz, error=ModelError)
        cfg = model.config
        self.names = cfg.names
        self.monitored = cfg.monitored
        nets = model.residual + model.approximation
        nf = len(model.feature_names)
        n_max = max(int(e.config.n_max) for e in nets)
        # --- constant configuration ---------------------------------------------------------
        self._mon = np.array([cfg.index(n) for n in self.monitored], dtype=np.int64)
        self._vlo = np.array([s.lo for s in cfg.sensors])
        self._vhi = np.array([s.hi for s in cfg.sensors])
        self._lo = np.ascontiguousarray(model.lo, dtype=np.float64)
        self._span = np.ascontiguousarray(model.span, dtype=np.float64)
        self._extra_src = np.array([cfg.index(f.source) for f in model.features], dtype=np.int64)
        self._extra_a = np.array([f.coefficient(self.rate_hz) for f in model.features])
        self._Tf = np.ascontiguousarray(th.T_fast, dtype=np.float64)
        self._Ts = np.ascontiguousarray(th.T_slow, dtype=np.float64)
        # T_slow per act bin (Thresholds.schedule, edges per second; the step's act is per
        # sample) or per regime of a trusted feature (edges in its units, the step compares
        # scaled values); one bin, the constant T_slow, without a schedule
        edges, self._sT = th.schedule_arrays(self.monitored)
        sched_feat = _schedule_features(model, th)
        for i, f in enumerate(sched_feat):
            edges[i] = (edges[i] / self.rate_hz if f < 0
                        else (edges[i] - self._lo[f]) / self._span[f])
        self._sedge = np.ascontiguousarray(edges)
        st = self.settings
        # releasing on the fast residual below T_slow too means the restarted slow filter
        # (set to the fast value at release) cannot re-open an episode at once
        base = np.minimum(self._Tf, self._Ts) if st.release_on == "fast" else self._Ts
        self._Tr = base * st.release_ratio
        self._ip = _int_params(st)
        self._fp = _float_params(st, self.rate_hz, model.t_trained_s)
        # per-sensor decision settings (SchemeSettings.sensors overrides the global values)
        st.check_sensors(self.monitored)
        self._sp = _sensor_params(st, th, cfg, self.rate_hz)
        self._sp[KN.P_SCHED_FEAT] = sched_feat
        self._sp[KN.P_SCHED_DWELL] = [th.dwell.get(n, 0.0) for n in self.monitored]
        (self._in_idx, self._in_n, self._plin, self._bkind,
         self._P) = _bank_arrays(model, nets, st.eta_online)
        self._lp = _learning_params(st, cfg, self._Ts, self._span, self.rate_hz,
                                    _track_inputs(model, st))
        self._nbuf = max(1, math.ceil(st.confirm_s * self.rate_hz - 1e-9))
        self._nets0 = (nets, n_max, nf)
        self._t = 0.0
        self.reset()

    # --- state ---------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the model's networks and a fresh decision state."""
        nets, n_max, nf = self._nets0
        k = len(self.monitored)
        m = len(self.names)
        q = len(self.model.features)
        self._C = np.zeros((2 * k, nf, n_max))  # centres input-major, as in sfdia.nets.emran
        self._SIG = np.full((2 * k, n_max), 1e-4)
        self._W = np.zeros((2 * k, n_max))
        self._CNT = np.zeros(2 * k, dtype=np.int64)
        self._EF = np.zeros(2 * k)
        for b, est in enumerate(nets):
            n = est.neurons
            self._C[b, : est.n_inputs, :n] = est.cT[:, :n]
            self._SIG[b, :n] = est.sig[:n]
            self._W[b, :n] = est.w[:n]
            self._CNT[b] = n
            self._EF[b] = est.ef[0]
        self._ISIG = inverse_widths(self._SIG)
        # networks may only grow up to their own n_max
        self._nmax_net = np.array([int(e.config.n_max) for e in nets])
        if np.any(self._nmax_net != n_max):
            raise ModelError("all networks of a model must share n_max")
        self._held = np.zeros(m)
        self._zS = np.zeros(q)
        self._zU = np.zeros(q)
        self._fstate = np.zeros((KN.N_FSTATE, k))
        self._fstate[KN.S_OVERSINCE] = np.nan
        self._fstate[KN.S_AGREE] = np.nan
        self._fstate[KN.S_TOPSINCE] = np.nan
        self._istate = np.zeros((KN.N_ISTATE, k), dtype=np.int64)
        self._gflags = np.zeros(KN.N_GFLAGS, dtype=np.int64)  # kernel G_*
        self._lstate = np.zeros((2 * k, KN.N_LSTATE))
        self._lstate[:, KN.L_P00] = self._lstate[:, KN.L_P11] = self._lp[:, KN.L_P0]
        self._lstate[:, KN.L_P22] = self._lp[:, KN.L_P0]
        self._lstate[:, KN.L_SUSPECT] = self._lstate[:, KN.L_TLAST] = -np.inf
        # per sample ŷ and the target, and the tracking input where a network has one
        tracks = bool(np.any(self._lp[:, KN.L_ZFEAT] >= 0))
        self._ring = np.zeros((2 * k, self._nbuf, 3 if tracks else 2))
        self._rtime = np.zeros(self._nbuf)
        self._gtime = np.zeros(1)
        self._first = True
        self._widening_last: dict[str, float] | None = None
        self._step_buf: tuple[np.ndarray, ...] | None = None
        self._step_out: tuple[np.ndarray, ...] = ()
        self._n_steps = 0

    def disable_stuck_check(self, sensors: list[str]) -> list[str]:
        """Turn the stuck-at check off for ``sensors`` (those of them that had one; returned), e.g.
        :meth:`Thresholds.stuck_on_continuous` where readings arrive quantised."""
        off = []
        for name in sensors:
            i = self.monitored.index(name)
            if math.isfinite(self._sp[KN.P_STUCK_S, i]):
                self._sp[KN.P_STUCK_S, i] = np.inf
                off.append(name)
        return off

    def restart(self) -> None:
        """A new trip of the same engine: filters, history features, warm-up, decisions and the
        confirmation ring start afresh, as at an engine start; what this engine taught the scheme
        stays — the protected corrections with their covariance (so guarded thresholds stay as
        tight as the correction has earned) and the networks as adapted online."""
        keep = (self._C, self._SIG, self._ISIG, self._W, self._CNT, self._EF, self._lstate)
        w = self.widening()
        self.reset()
        self._widening_last = w
        (self._C, self._SIG, self._ISIG, self._W, self._CNT, self._EF, self._lstate) = keep
        # samples of the last trip waiting for confirmation are dropped with the ring; the new
        # trip's clock starts again, so the suspect times of the old one no longer apply
        self._lstate[:, KN.L_SUSPECT] = -np.inf

    def _const(self) -> tuple[np.ndarray, ...]:
        """The compiled step's constant arguments, packed by name (:data:`KN.CONST_ARGS`)."""
        return _CONST(self)

    def _state(self) -> tuple[np.ndarray, ...]:
        """The compiled step's state arguments, packed by name (:data:`KN.STATE_ARGS`)."""
        return _STATE(self)

    # --- streaming -----------------------------------------------------------------------------
    def _sample_vector(self, sample: np.ndarray | Mapping[str, float]) -> np.ndarray:
        if isinstance(sample, Mapping):
            unknown = set(sample) - set(self.names)
            if unknown:
                raise DataError(f"unknown sensor(s) {sorted(unknown)}; known: {', '.join(self.names)}")
            return np.array([float(sample.get(n, np.nan)) for n in self.names])
        s = np.ascontiguousarray(sample, dtype=np.float64)
        if s.shape != (len(self.names),):
            raise DataError(f"sample has shape {s.shape}; expected ({len(self.names)},) in order "
                            f"{', '.join(self.names)}")
        return s

    def step(self, sample: np.ndarray | Mapping[str, float], t: float | None = None
             ) -> tuple[np.ndarray, StepStatus]:
        """Validate one sample (array in ``names`` order, or a mapping name → value; missing = NaN).

        ``t`` defaults to the sample count / rate. Returns the validated vector and the decisions.
        """
        s = self._sample_vector(sample)
        if t is None:
            t = self._n_steps / self.rate_hz
        self._ensure_buffers()
        out = self._step_out
        learning = KN.scheme_step(s, float(t), self._first, *self._const(), *self._state(),
                                  *self._step_buf, *out)
        self._first = False
        self._n_steps += 1
        V, A, G, R, RF, RS, LE, AE, LAT, HB = (a.copy() for a in out)
        return V, StepStatus(A, G, R, RF, RS, LE, AE, LAT, bool(learning), HB)

    def step_into(self, s: np.ndarray, t: float, out: tuple[np.ndarray, ...],
                  threshold: np.ndarray | None = None) -> bool:
        """Fast path of :meth:`step` for loops that record every sample: ``s`` a float64 vector
        in ``names`` order, ``out`` the rows (V, A, G, R, R_fast, R_slow, LE, AE, latched[,
        handed_back]) to fill, e.g. row views of preallocated trace arrays (without a
        handed_back row the flags go to a scratch row); ``threshold`` (k,) receives the episode
        threshold in force at this sample (for :meth:`trace_of`). Returns whether learning was
        on."""
        self._ensure_buffers()
        if len(out) == 9:
            out = (*out, self._step_out[9])
        learning = KN.scheme_step(s, float(t), self._first, *self._const(), *self._state(),
                                  *self._step_buf, *out)
        if threshold is not None:
            threshold[:] = self._fstate[KN.S_TSEFF, : len(self.monitored)]
        self._first = False
        self._n_steps += 1
        return bool(learning)

    def _ensure_buffers(self) -> None:
        if self._step_buf is not None:
            return
        m, k = len(self.names), len(self.monitored)
        nf = self._lo.shape[0]
        n_max = self._SIG.shape[1]
        nn = self._SIG.shape[0]
        self._step_buf = (np.empty(nf), np.empty(nf), np.empty(m), np.empty((nn, nf)),
                          np.empty((nn, n_max)), np.empty((nn, n_max)), np.empty(nn),
                          np.zeros(nn, dtype=np.int64), np.zeros(nn, dtype=np.int64),
                          np.empty(nn), np.empty(nn), np.zeros(nn, dtype=np.bool_))
        self._step_out = (np.empty(m), *(np.empty(k) for _ in range(5)),
                          *(np.zeros(k, dtype=np.bool_) for _ in range(4)))

    # --- batch ---------------------------------------------------------------------------------
    def run(self, data: Table | np.ndarray, t: np.ndarray | None = None, reset: bool = True
            ) -> SchemeTrace:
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
        t = np.ascontiguousarray(t, dtype=np.float64)
        n = S.shape[0]
        if n >= 3:
            dt = np.diff(t)
            ts = 1.0 / self.rate_hz
            if np.any(np.abs(dt - ts) > 1e-3 * ts + 1e-9):
                raise DataError(
                    f"data is not sampled at the scheme's {self.rate_hz:g} Hz (time steps from "
                    f"{dt.min():.4g} to {dt.max():.4g} s); resample it onto the scheme's grid first "
                    "(a scenario's rate_hz; sfdia.io.load.load_data(..., rate_hz)), and run each "
                    "stretch between time gaps on its own"
                )
        if reset:
            self.reset()
        m, k = len(self.names), len(self.monitored)
        V = np.empty((n, m))
        A, G, R, RF, RS = (np.empty((n, k)) for _ in range(5))
        LE, AE, LAT, HB = (np.zeros((n, k), dtype=np.bool_) for _ in range(4))
        LEARN = np.zeros(n, dtype=np.bool_)
        TSE = np.empty((n, k))
        if n:
            KN.scheme_run(S, t, self._first, *self._const(), *self._state(),
                          V, A, G, R, RF, RS, LE, AE, LAT, HB, LEARN, TSE)
            self._first = False
            self._n_steps += n
        return self.trace_of(t, S, V, A, G, R, RF, RS, LE, AE, LAT, LEARN, HB, TSE)

    def run_recording(self, S: np.ndarray, t: np.ndarray) -> SchemeTrace:
        """One recording with time gaps (the resampler leaves no samples inside a gap) from a
        fresh state: :meth:`run` on each stretch of the grid, the state carried over the gaps."""
        from sfdia.io.load import recording_runs

        parts = [self.run(S[a:b], t[a:b], reset=(k == 0))
                 for k, (a, b) in enumerate(recording_runs(t, self.rate_hz))]
        return concat_traces(parts)

    def trace_of(self, t: np.ndarray, S: np.ndarray, V: np.ndarray, A: np.ndarray,
                 G: np.ndarray, R: np.ndarray, RF: np.ndarray, RS: np.ndarray, LE: np.ndarray,
                 AE: np.ndarray, LAT: np.ndarray, LEARN: np.ndarray,
                 HB: np.ndarray | None = None, TSE: np.ndarray | None = None) -> SchemeTrace:
        """The record of samples this scheme ran (by :meth:`run`, or by a loop of
        :meth:`step_into`): the arrays with this scheme's thresholds, the threshold in force
        and the commissioning report. ``HB`` the hand-back flags (None: not recorded); ``TSE``
        (n, k) the episode threshold in force as the compiled step used it at each sample
        (``step_into(..., threshold=)``), needed when it varies (:attr:`threshold_varies`).

        Long on purpose: one argument per array of the trace record, in SchemeTrace's order;
        GeneralisedScheme.trace_of takes the same (the live core calls either)."""
        eff = None
        if self.threshold_varies:
            if TSE is None:
                raise ValueError("trace_of: this scheme's episode threshold varies (a schedule, "
                                 "a transient allowance or guarded tracking); pass the "
                                 "threshold the step recorded (TSE, step_into(threshold=))")
            eff = np.asarray(TSE, dtype=np.float64)
        com = self.commissioning() if self._fp[KN.F_COMMISSION] > 0 else None
        return SchemeTrace(t, list(self.names), list(self.monitored), S, V, A, G, R, RF, RS,
                           LE, AE, LAT, LEARN, self._Tf.copy(), self._Ts.copy(), self._Tr.copy(),
                           eff, com, HB)

    @property
    def threshold_varies(self) -> bool:
        """Whether the episode threshold in force, (T_slow,i(act) + β_i·act_i)·w_i, can differ
        from the constant T_slow: a threshold schedule over act, a transient allowance β > 0, or
        guarded tracking's widening w (``track_guard`` > 1 under ``protected``). The compiled
        step computes it at every sample (``S_TSEFF``); a trace records it only then."""
        guarded = bool(self._ip[KN.I_ADAPT] == 1) and bool(np.any(self._sp[KN.P_GUARD] > 1.0))
        return self._sedge.shape[1] > 0 or bool(np.any(self._sp[KN.P_ACTGAIN] > 0)) or guarded

    # --- introspection -------------------------------------------------------------------------
    def network_state(self) -> dict[str, np.ndarray]:
        return {"C": self._C.copy(), "SIG": self._SIG.copy(), "W": self._W.copy(),
                "CNT": self._CNT.copy(), "EF": self._EF.copy()}

    @property
    def neurons(self) -> dict[str, list[int]]:
        k = len(self.monitored)
        return {"residual": self._CNT[:k].tolist(), "approximation": self._CNT[k:].tolist()}

    def commissioning(self) -> dict[str, object]:
        """The commissioning re-calibration (``SchemeSettings.commission_s``): whether it has
        ended, and per monitored sensor the samples fitted, the corrections G ← a + b·G and
        A ← a + b·A (identity until it ends; b = 1 where only an offset was fitted), and the
        coverage: the estimate's range over the stretch and the share of the samples since then
        with the (corrected) estimate outside it, where the correction extrapolates."""
        f = self._fstate

        def sensor(i: int) -> dict[str, object]:
            lo, hi = f[KN.S_CGMIN, i], f[KN.S_CGMAX, i]
            after = f[KN.S_CAFTER, i]
            return {"samples": int(f[KN.S_CN, i]),
                    "residual_bank": {"a": float(f[KN.S_GA, i]), "b": float(f[KN.S_GB, i])},
                    "approximation_bank": {"a": float(f[KN.S_AA, i]), "b": float(f[KN.S_AB, i])},
                    # the estimate's range over the stretch (uncorrected) and the share of the
                    # samples since with the corrected estimate outside it (extrapolation)
                    "estimate_range": ([float(lo), float(hi)] if np.isfinite(lo) else None),
                    "samples_after": int(after),
                    "outside_share": float(f[KN.S_COUT, i] / after) if after else None}

        sensors = {n: sensor(i) for i, n in enumerate(self.monitored)}
        # the correction was fitted on the stretch: where operation has mostly left the range it
        # covered, it extrapolates; say so, with what to do
        warnings = [
            f"{n}: the estimate was outside the commissioned range {100 * v['outside_share']:.0f} % "
            "of the time since; the correction extrapolates there (commission over a stretch "
            "that covers the operating range, e.g. with motorway driving)"
            for n, v in sensors.items()
            if v["outside_share"] is not None and v["outside_share"] > COVERAGE_WARN_SHARE]
        return {
            "commission_s": float(self._fp[KN.F_COMMISSION]),
            "applied": bool(self._gflags[KN.G_COMMISSIONED]),
            "sensors": sensors,
            "warnings": warnings,
        }

    def clear_decisions(self, sensors: Sequence[str] | None = None) -> list[str]:
        """A service reset, e.g. after a repair (the live core does it on a J1939 DM11 request):
        the episode, the latch and the episode count of each monitored sensor in ``sensors``
        (default: all) are cleared, so the sensor is passed on again from the next sample; the
        filters, histories and networks are kept, so a failure that is still there opens a new
        episode once its residual has persisted as usual. Once no sensor is latched, online
        learning, stopped for good by the first latch (seed §3.3), is allowed again. Returns the
        sensors that were accommodated or latched."""
        names = list(self.monitored) if sensors is None else list(sensors)
        unknown = [n for n in names if n not in self.monitored]
        if unknown:
            raise DataError(f"not monitored: {', '.join(unknown)}; monitored: "
                            f"{', '.join(self.monitored)}")
        cleared = []
        for n in names:
            i = self.monitored.index(n)
            if self._istate[KN.S_ACTIVE, i] or self._istate[KN.S_LATCHED, i]:
                cleared.append(n)
            self._istate[KN.S_ACTIVE, i] = 0
            self._istate[KN.S_LATCHED, i] = 0
            self._istate[KN.S_EPISODES, i] = 0
            self._fstate[KN.S_OVERSINCE, i] = np.nan
            self._fstate[KN.S_AGREE, i] = np.nan
        if not self._istate[KN.S_LATCHED].any():
            self._gflags[KN.G_LATCHED] = 0
        return cleared

    @property
    def latched_ever(self) -> bool:
        return bool(self._gflags[KN.G_LATCHED])

    def memory_bytes(self) -> int:
        arrs = self._const() + self._state()
        return int(sum(a.nbytes for a in arrs))

    def corrections(self) -> dict[str, dict[str, dict[str, float]]]:
        """The protected adaptation so far (``SchemeSettings.adaptation``): per bank and monitored
        sensor, the correction δ = θ₀ + θ₁·ŷ in sensor units at the estimate's mid-range
        (``offset``), its slope θ₁, the bound B, the samples learned and the time of the last
        one learned (``last_learned_s``, None: none yet); with a tracking input z
        (``track_input``) also θ₂ (``theta2``, per scaled unit of z) and the input's name, the
        offset then at z's mid-range too."""
        names = self.model.feature_names
        k = len(self.monitored)
        out: dict[str, dict[str, dict[str, float]]] = {"residual": {}, "approximation": {}}
        for b in range(2 * k):
            i = b % k
            j = self.names.index(self.monitored[i])
            ls, sp = self._lstate[b], float(self._span[j])
            zf = int(self._lp[b, KN.L_ZFEAT])
            th2 = float(ls[KN.L_TH2]) if zf >= 0 else 0.0
            mid = float(np.clip(ls[KN.L_TH0] + 0.5 * ls[KN.L_TH1] + 0.5 * th2,
                                -self._lp[b, KN.L_BOUND], self._lp[b, KN.L_BOUND]))
            extra = {"theta2": th2, "track_input": names[zf]} if zf >= 0 else {}
            out["residual" if b < k else "approximation"][self.monitored[i]] = {**extra,
                "offset": mid * sp, "theta1": float(ls[KN.L_TH1]),
                "bound": float(self._lp[b, KN.L_BOUND]) * sp, "samples": int(ls[KN.L_LEARNED]),
                "last_learned_s": (float(ls[KN.L_TLAST]) if np.isfinite(ls[KN.L_TLAST])
                                   else None)}
        return out

    def widening(self) -> dict[str, float]:
        """Guarded tracking (``track_guard``): per monitored sensor the factor its thresholds stood
        widened by at the last sample (1: not widened, or no sample yet)."""
        if self._first:  # nothing run since the start or a restart: what the last trip left
            return dict(self._widening_last or dict.fromkeys(self.monitored, 1.0))
        return {name: float(self._fstate[KN.S_WIDEN, i]) for i, name in enumerate(self.monitored)}

    def adapted_model(self) -> Model:
        """A copy of the model with the networks as adapted online so far. A protected
        correction δ = θ₀ + θ₁·ŷ is folded into the network's weights (ŷ ← (1 + θ₁)·ŷ + θ₀,
        exact except for the clip of δ to ±B, which a folded network no longer has). A
        correction with a tracking input (θ₂·z, ``track_input``) is not a function of the output
        and cannot be folded: a ModelError."""
        if any(self._lp[b, KN.L_ZFEAT] >= 0 and self._lstate[b, KN.L_TH2] != 0.0
               for b in range(self._lp.shape[0])):
            raise ModelError("the corrections have a tracking input term (track_input), which "
                             "cannot be folded into the networks; keep the scheme's state "
                             "instead (Scheme.restart() carries it from trip to trip)")
        mdl = copy.deepcopy(self.model)
        for b, est in enumerate(mdl.residual + mdl.approximation):
            n = int(self._CNT[b])
            est.cT[:, :n] = self._C[b, : est.n_inputs, :n]
            est.sig[:n] = self._SIG[b, :n]
            est.isig[:] = inverse_widths(est.sig)
            est.w[:n] = self._W[b, :n]
            est.count[0] = n
            est.ef[0] = self._EF[b]
            th0, th1 = self._lstate[b, KN.L_TH0], self._lstate[b, KN.L_TH1]
            if th0 or th1:
                est.p *= 1.0 + th1
                est.p[0] += th0
                est.w[:n] *= 1.0 + th1
        return mdl

"""The compiled time step of the generalised scheme (every sensor monitored; docs/scheme.md,
"Every sensor monitored").

One call of :func:`gos_step` does, for the raw sample S of m sensors:

1. *Input check*: a value that is NaN or outside its sensor's valid range is invalid; every
   estimator then reads the sensor's last valid value (``held``), and the sensor itself is
   accommodated at once (as in the three-sensor scheme).
2. *Residual sets*: residual r (one of nr) belongs to set ``res_set[r]`` and estimates sensor
   ``res_target[r]`` from the sensors (and history features) the set leaves in. Set s excludes
   the sensors ``set_excl[s]`` (one sensor, or a pair): no residual of set s reads them, so a
   failure of an excluded sensor leaves the whole set quiet. R_r = S_target − ĝ_r, filtered fast
   and slow as in the three-sensor scheme (x_k = a·x_{k−1} + (1 − a)·R_k, a = exp(−ω·Ts)); a
   residual whose target is invalid holds its filters.
3. *Set scores*: z_s = max over the residuals r of set s of |slow_r| / T_slow,r (and the same
   with the fast filter and T_fast for the first alarm); set s *fires* when z_s > 1.
4. *Signature table*: hypothesis h (a sensor, or a pair where pair sets exist) fails → each set
   that reads none of its sensors stays quiet (``hyp_sig[h, s]`` = 0), each set with a residual
   of one of its sensors fine enough to see a failure of the reference size must fire (1), and
   the other sets that read one of them may fire (−1). A hypothesis *matches* the fired vector
   when every must-fire set fired and every quiet set stayed quiet. Exactly one match isolates
   it (code ISOLATED); nothing fired is NOMINAL; no match, but some hypothesis whose quiet sets
   are quiet, is a pattern still developing (INCOMPLETE: the sets cross their thresholds one
   after another at an onset); several matches, or none with its quiet sets quiet (every set
   fires with single sets only: two failures at once), is NOT_ISOLABLE: nothing new is
   accommodated.
   A pattern isolating a hypothesis that leaves out a sensor latched on the pattern's evidence
   is a CONFLICT (reported as not isolable, nothing new accommodated).
5. *Episodes*: after the warm-up, a hypothesis isolated for ``F_PERSIST`` seconds without a break
   starts an episode of each of its sensors (and hands back a sensor in an episode it leaves
   out: the evidence has moved on); an episode of sensor k ends when its *evidence sets* (the sets that must
   fire for k and read no other accommodated sensor) are all below ``release_ratio`` on the fast score, and
   their slow filters restart from the fast ones (the hand-back of the three-sensor scheme).
   Latching after ``n_latch`` episodes or an episode longer than ``t_persist``, the episode
   count restarting after ``latch_window`` of normal operation, as in the three-sensor scheme.
6. *Accommodation*: an accommodated sensor k is replaced by A_k, its estimate from the validated
   others (``acc``: every other sensor and their history features; an accommodated input reads
   its previous estimate, and its history features hold). With two sensors k, l accommodated,
   each is estimated by the residual estimator of the set that excludes the other (k from the
   sensors other than k and l), so neither estimate reads the other failed sensor.

Nothing is learned online. Everything is a plain array (layout: :mod:`sfdia.scheme.generalised`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sfdia.nets.basis import basis_forward
from sfdia.scheme.kernel import _features, _features_hold

# pattern codes (one per sample)
NOMINAL = 0
ISOLATED = 1
INCOMPLETE = 2
NOT_ISOLABLE = 3
CONFLICT = 4
PATTERNS = ("nominal", "isolated", "incomplete", "not isolable", "conflict")

# integer parameters
I_NLATCH = 0
I_ACCOM = 1
I_INVALID_COUNTS = 2
N_IPARAMS = 3
# float parameters
F_AFAST = 0
F_ASLOW = 1
F_WARMUP = 2
F_PERSIST = 3
F_TPERSIST = 4
F_RELEASE = 5
F_LATCHWIN = 6
N_FPARAMS = 7
# float state per sensor (rows)
S_EPSTART = 0
S_EPEND = 1
S_APREV = 2
N_FSTATE = 3
# int state per sensor (rows)
S_ACTIVE = 0
S_EPISODES = 1
S_LATCHED = 2
S_BYPATTERN = 3  # the episode was opened by the residual pattern (not by an invalid value)
N_ISTATE = 4
# global float state
G_T0 = 0  # time of the first sample
G_SINCE = 1  # since when the current hypothesis has been isolated
N_GSTATE = 2
# global int state
H_PREV = 0  # the hypothesis isolated at the previous sample (−1: none)
N_HSTATE = 1


@njit(cache=True)
def match_pattern(fired, hyp_sig):
    """(code, hypothesis) of a fired-set vector against the signature table (module docstring,
    step 4); hypothesis −1 unless the code is ISOLATED. ``hyp_sig[h, s]``: 1 set s must fire
    for hypothesis h, 0 it must stay quiet, −1 it may fire (it reads the failed sensor, but its
    residuals are too coarse to see a failure of the table's reference size)."""
    n_h, n_s = hyp_sig.shape
    any_fired = False
    for s in range(n_s):
        if fired[s]:
            any_fired = True
    if not any_fired:
        return NOMINAL, -1
    n_eq = 0
    h_eq = -1
    n_sub = 0
    for h in range(n_h):
        must = True
        quiet = True
        for s in range(n_s):
            if hyp_sig[h, s] == 1 and not fired[s]:
                must = False
            if hyp_sig[h, s] == 0 and fired[s]:
                quiet = False
        if must and quiet:
            n_eq += 1
            h_eq = h
        elif quiet:
            n_sub += 1
    if n_eq == 1:
        return ISOLATED, h_eq
    if n_eq == 0 and n_sub > 0:
        return INCOMPLETE, -1
    return NOT_ISOLABLE, -1


@njit(cache=True)
def rival_pending(h, zf, zs, hyp_sig):
    """Whether another hypothesis than ``h`` (the one the slow pattern isolates) is still as
    possible: its quiet sets quiet on the slow scores ``zs`` and every set it must fire over its
    threshold on the fast scores ``zf``. The fast filters lead the slow ones, so such a rival is
    about to match too: at the onset of a failure of one of two sensors that mostly explain each
    other (on the built-in engine AT/BT, BP/VTS), the partner's fewer must-fire sets complete
    first on the slow scores and would name it for a moment."""
    n_h, n_s = hyp_sig.shape
    for g in range(n_h):
        if g == h:
            continue
        possible = True
        for q in range(n_s):
            if (hyp_sig[g, q] == 0 and zs[q] > 1.0) or (hyp_sig[g, q] == 1 and zf[q] <= 1.0):
                possible = False
                break
        if possible:
            return True
    return False


@njit(cache=True)
def _evidence_score(k, z, hyp_sig, sens, active, m):
    """The largest score of the sets that must fire for a failure of sensor ``k`` (hypothesis
    k) and read no other accommodated sensor (−1: no such set)."""
    n_s = sens.shape[0]
    best = -1.0
    for s in range(n_s):
        if hyp_sig[k, s] != 1:
            continue
        other = False
        for j in range(m):
            if j != k and active[j] == 1 and sens[s, j]:
                other = True
        if not other:
            best = max(best, z[s])
    return best


@njit(cache=True)
def _weakest_evidence(k, z, hyp_sig):
    """For the trace: the smallest score of the sets that must fire for a failure of sensor k
    (hypothesis k): above 1, all of them fire."""
    n_s = hyp_sig.shape[1]
    best = np.inf
    for s in range(n_s):
        if hyp_sig[k, s] == 1:
            best = min(best, z[s])
    return best


#: :func:`gos_step`'s parameters by group, in order (after ``s``/``S``, ``t``, ``first``); the
#: scheme packs the constant and state groups by these names (:data:`ARG_ATTRS`) and
#: tests/scheme/test_kernel_args.py checks both signatures against them (as
#: :data:`sfdia.scheme.kernel.CONST_ARGS`)
CONST_ARGS = ("vlo", "vhi", "lo", "span", "extra_src", "extra_a",
              "res_target", "res_set", "res_idx", "res_n", "res_p", "res_kind",
              "acc_idx", "acc_n", "acc_p", "acc_kind", "pair_net",
              "sens", "hyp_sig", "hyp_a", "hyp_b", "Tf", "Ts", "iparams", "fparams")
STATE_ARGS = ("held", "zS", "zU", "rf", "rs", "fstate", "istate", "gstate", "hstate")
WORK_ARGS = ("FS", "FU", "U", "x", "fired")
STEP_OUT_ARGS = ("V", "A", "R", "EF", "ES", "LE", "AE", "LAT", "ZF", "ZS", "RF", "RS",
                 "out_code", "out_hyp")
RUN_OUT_ARGS = ("V", "A", "R", "EF", "ES", "LE", "AE", "LAT", "ZF", "ZS", "RF", "RS", "CODE",
                "HYP")
ARG_ATTRS = {"iparams": "_ip", "fparams": "_fp"}


@njit(cache=True, nogil=True)
def gos_step(
    s, t, first,
    # constant configuration
    vlo, vhi, lo, span, extra_src, extra_a,
    res_target, res_set, res_idx, res_n, res_p, res_kind,
    acc_idx, acc_n, acc_p, acc_kind, pair_net,
    sens, hyp_sig, hyp_a, hyp_b, Tf, Ts, iparams, fparams,
    # state
    held, zS, zU, rf, rs, fstate, istate, gstate, hstate,
    # work buffers
    FS, FU, U, x, fired,
    # outputs of this sample
    V, A, R, EF, ES, LE, AE, LAT, ZF, ZS, RF, RS, out_code, out_hyp,
):
    """One step of the generalised scheme (module docstring). ``sens[s, k]``: set s reads
    sensor k; ``out_code[0]``/``out_hyp[0]`` the slow pattern's code and hypothesis.

    Long on purpose: one numba-compiled step over flat arrays, as
    :func:`sfdia.scheme.kernel.scheme_step` (docs/benchmarks.md)."""
    m = s.shape[0]
    nr = res_target.shape[0]
    n_s = sens.shape[0]
    mon = np.arange(m)
    if first:
        gstate[G_T0] = t
        gstate[G_SINCE] = t
        hstate[H_PREV] = -1
    warm = t - gstate[G_T0] >= fparams[F_WARMUP]
    a_f = fparams[F_AFAST]
    a_s = fparams[F_ASLOW]
    # 1. input check
    valid = np.empty(m, dtype=np.bool_)
    for j in range(m):
        v = s[j]
        ok = not (math.isnan(v) or v < vlo[j] or v > vhi[j])
        valid[j] = ok
        if ok:
            held[j] = v
        elif first:
            held[j] = 0.5 * (vlo[j] + vhi[j]) if math.isnan(v) else min(max(v, vlo[j]), vhi[j])
    # 2. residual sets on the raw (held) values
    _features(held, zS, extra_src, extra_a, first, lo, span, FS)
    for q in range(n_s):
        ZF[q] = 0.0
        ZS[q] = 0.0
    for r in range(nr):
        n_in = res_n[r]
        for jj in range(n_in):
            x[jj] = FS[res_idx[r, jj]]
        j = res_target[r]
        g = lo[j] + span[j] * basis_forward(x[:n_in], res_p[r], res_kind[r])
        if valid[j]:
            e = s[j] - g
            rf[r] = a_f * rf[r] + (1.0 - a_f) * e
            rs[r] = a_s * rs[r] + (1.0 - a_s) * e
        RF[r] = rf[r]
        RS[r] = rs[r]
        q = res_set[r]
        ZF[q] = max(ZF[q], abs(rf[r]) / Tf[r])
        ZS[q] = max(ZS[q], abs(rs[r]) / Ts[r])
    # 3.–4. the slow pattern decides; the fast one is the first alarm (LE)
    for q in range(n_s):
        fired[q] = ZF[q] > 1.0
    code_f, hyp_f = match_pattern(fired, hyp_sig)
    for q in range(n_s):
        fired[q] = ZS[q] > 1.0
    code, hyp = match_pattern(fired, hyp_sig)
    if code == ISOLATED and rival_pending(hyp, ZF, ZS, hyp_sig):
        code = INCOMPLETE
        hyp = -1
    if code == ISOLATED:
        # a hypothesis must keep every sensor latched on the pattern's evidence (a latch is for
        # good); one in an episode only is handed back when the pattern names another (below)
        for j in range(m):
            if istate[S_LATCHED, j] == 1 and istate[S_BYPATTERN, j] == 1 and valid[j]:
                if hyp_a[hyp] != j and hyp_b[hyp] != j:
                    code = CONFLICT
        if code == CONFLICT:
            hyp = -1
    if code == ISOLATED and hyp == hstate[H_PREV]:
        pass
    else:
        gstate[G_SINCE] = t
    hstate[H_PREV] = hyp
    persisted = code == ISOLATED and t - gstate[G_SINCE] >= fparams[F_PERSIST] - 1e-9
    out_code[0] = code
    out_hyp[0] = hyp
    # 5. episodes
    active0 = istate[S_ACTIVE].copy()
    for k in range(m):
        named = persisted and warm and (hyp_a[hyp] == k or hyp_b[hyp] == k)
        # the pattern, persistently, names a hypothesis without k: the evidence has moved on
        # (an onset's sets cross their thresholds one after another, and a hypothesis with few
        # must-fire sets can match for a moment), so k is handed back
        moved = persisted and warm and not named and istate[S_BYPATTERN, k] == 1
        if istate[S_LATCHED, k] == 0:
            if istate[S_ACTIVE, k] == 1:
                ev = _evidence_score(k, ZF, hyp_sig, sens, active0, m)
                if valid[k] and not named and (moved or 0.0 <= ev < fparams[F_RELEASE]):
                    istate[S_ACTIVE, k] = 0
                    istate[S_BYPATTERN, k] = 0
                    fstate[S_EPEND, k] = t
                    # hand-back: the evidence restarts from the fast filters, so old evidence
                    # in the slow ones cannot re-open the episode at once
                    for r in range(nr):
                        if hyp_sig[k, res_set[r]] == 1:
                            rs[r] = rf[r]
                elif t - fstate[S_EPSTART, k] >= fparams[F_TPERSIST]:
                    istate[S_LATCHED, k] = 1
            elif named or not valid[k]:
                istate[S_ACTIVE, k] = 1
                istate[S_BYPATTERN, k] = 1 if valid[k] else 0
                fstate[S_EPSTART, k] = t
                if istate[S_EPISODES, k] > 0 and t - fstate[S_EPEND, k] > fparams[F_LATCHWIN]:
                    istate[S_EPISODES, k] = 0
                if valid[k] or iparams[I_INVALID_COUNTS] == 1:
                    istate[S_EPISODES, k] += 1
                    if istate[S_EPISODES, k] >= iparams[I_NLATCH]:
                        istate[S_LATCHED, k] = 1
        if istate[S_LATCHED, k] == 1:
            istate[S_ACTIVE, k] = 1
        AE[k] = istate[S_ACTIVE, k] == 1
        LAT[k] = istate[S_LATCHED, k] == 1
        LE[k] = not (AE[k] or (code_f == ISOLATED and (hyp_a[hyp_f] == k or hyp_b[hyp_f] == k)))
        EF[k] = _weakest_evidence(k, ZF, hyp_sig)
        ES[k] = _weakest_evidence(k, ZS, hyp_sig)
    # 6. accommodation estimates from the validated vector
    n_act = 0
    for j in range(m):
        U[j] = held[j]
        if AE[j]:
            n_act += 1
            U[j] = fstate[S_APREV, j] if not first else held[j]
    _features_hold(U, zU, extra_src, extra_a, first, lo, span, FU, mon, istate[S_ACTIVE])
    for k in range(m):
        net = -1
        if n_act == 2 and AE[k]:
            for l2 in range(m):
                if l2 != k and AE[l2]:
                    net = pair_net[k, l2]
        if net >= 0:
            n_in = res_n[net]
            for jj in range(n_in):
                x[jj] = FU[res_idx[net, jj]]
            a = basis_forward(x[:n_in], res_p[net], res_kind[net])
        else:
            n_in = acc_n[k]
            for jj in range(n_in):
                x[jj] = FU[acc_idx[k, jj]]
            a = basis_forward(x[:n_in], acc_p[k], acc_kind[k])
        A[k] = min(max(lo[k] + span[k] * a, vlo[k]), vhi[k])
        R[k] = s[k] - A[k] if valid[k] else np.nan
    for j in range(m):
        fstate[S_APREV, j] = A[j]
        V[j] = A[j] if AE[j] and iparams[I_ACCOM] == 1 else s[j]


@njit(cache=True, nogil=True)
def gos_run(
    S, t, first,
    vlo, vhi, lo, span, extra_src, extra_a,
    res_target, res_set, res_idx, res_n, res_p, res_kind,
    acc_idx, acc_n, acc_p, acc_kind, pair_net,
    sens, hyp_sig, hyp_a, hyp_b, Tf, Ts, iparams, fparams,
    held, zS, zU, rf, rs, fstate, istate, gstate, hstate,
    V, A, R, EF, ES, LE, AE, LAT, ZF, ZS, RF, RS, CODE, HYP,
):
    """Batch replay: :func:`gos_step` over every row of ``S`` in one compiled loop.

    Long on purpose: the flat arguments of :func:`gos_step`, passed through (numba hot loop).
    """
    n = S.shape[0]
    nf = lo.shape[0]
    FS = np.empty(nf)
    FU = np.empty(nf)
    U = np.empty(S.shape[1])
    x = np.empty(nf)
    fired = np.zeros(sens.shape[0], dtype=np.bool_)
    for k in range(n):
        init = first and k == 0
        gos_step(S[k], t[k], init,
                 vlo, vhi, lo, span, extra_src, extra_a,
                 res_target, res_set, res_idx, res_n, res_p, res_kind,
                 acc_idx, acc_n, acc_p, acc_kind, pair_net,
                 sens, hyp_sig, hyp_a, hyp_b, Tf, Ts, iparams, fparams,
                 held, zS, zU, rf, rs, fstate, istate, gstate, hstate,
                 FS, FU, U, x, fired,
                 V[k], A[k], R[k], EF[k], ES[k], LE[k], AE[k], LAT[k], ZF[k], ZS[k], RF[k],
                 RS[k], CODE[k:k + 1], HYP[k:k + 1])

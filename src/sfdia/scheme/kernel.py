"""The compiled SFDIA time step, shared by offline runs and streaming.

One call of :func:`scheme_step` does, for the current raw sample S (seed §3, eq. 19–25):

1. *Input check*: a value that is NaN or outside its sensor's valid range is invalid. A trusted
   input holds its last valid value (learning pauses); an invalid monitored sensor is accommodated.
2. *Residual bank*: G_i = g_i(Sn), trusted inputs only, and the residual R_i = S_i − G_i.
3. *Residual filters*: first-order low-pass, discretised exactly for the sample time Ts,
   x_k = a·x_{k−1} + (1 − a)·R_k with a = exp(−ω·Ts) (ω_fast for LE, ω_slow for AE).
4. *Learning enable* LE_i = |fast_i| ≤ T_fast,i.
5. *Episode logic* (AE, accommodation enable), after a warm-up of ``warmup_s`` from the first
   sample in which filters and history features settle (invalid values are accommodated at once),
   and optionally only once |slow_i| has stayed above T_slow,i for ``persist_s`` (heavy-tailed
   nominal residuals make short excursions that a persistence requirement rejects): an episode of sensor i starts when |slow_i| > T_slow,i
   and ends when the release residual falls below T_release,i; the sensor latches for good after
   ``n_latch`` episodes or an episode longer than ``t_persist``. The first latch stops learning for good
   (seed adaptation). With ``unlatch_s`` finite (off in every preset) a latched sensor whose release
   residual has stayed below T_release,i for that long is handed back, its episode count at zero.
   Two refinements for long real runs, off in the seed's settings: episodes count toward n_latch
   only while they follow each other within ``latch_window_s`` (after that much normal operation the
   count starts again), and an episode opened by an invalid value (a dropout, a logger gap) can be
   kept out of the count (``invalid_counts``); it is accommodated either way.
   With ``domain_margin`` > 0 no episode starts while a trusted input of the sensor's residual
   bank is outside its training range by more than that fraction of the range, and the estimates
   G_i and A_i are clipped to the sensor's valid range. With a transient allowance β_i > 0 the
   episode threshold is T_slow,i + β_i·act_i, act_i the low-pass of |G_i,k − G_i,k−1|/Ts (how
   fast the estimate from the other signals moves). With a threshold *schedule* T_slow,i is itself
   a step function of act_i: T_slow,i = sT[i, b] with b the number of edges sedge[i, ·] ≤ act_i
   (calm operation gets the low threshold that calm nominal residuals allow, transients a higher
   one; without a schedule sT[i, 0] is the sensor's constant T_slow,i and it has no edges). A
   *regime* schedule (``P_SCHED_FEAT`` ≥ 0) steps T_slow,i on a trusted feature's scaled value
   instead of act, e.g. the oil temperature's 60-s low-pass: a warm-up, where the coolant's
   estimate is weakest, gets the threshold its nominal residuals need, warm operation a lower one;
   with a *dwell* (``P_SCHED_DWELL`` > 0) the top regime counts only once its variable has stayed
   in it that long since it entered it or the run (re)started (a warm restart's oil is hot at
   once while the coolant's thermostat is still finding its place).
   Bandwidths, persistence and the allowance are per monitored sensor (``sparams``).
   *The fast filter decides too* (``P_FAST_DECIDES``, per sensor, off in every preset): an
   episode also starts when |fast_i| > T_fast,i·w_i. Both filters' thresholds are calibrated for no alarm on
   the validation data, so this adds no sensitivity to small faults (T_fast lies above T_slow);
   what it changes is the delay of a large step, which the fast filter (ω_fast = 1 rad/s) crosses
   about three times sooner than the slow one — a threshold widened by guarded tracking (an engine
   the model never saw) no longer costs a large failure seconds.
   *Jump test* (``P_TJUMP``, off at +inf): an episode also starts when J_i, the fast or the slow
   residual (``P_JFAST``), has moved by more than T_jump,i from B_i, its own low-pass over τ_J
   (``P_AJUMP``; S_JBASE, not updated in an episode); an episode it opened alone (S_BYJUMP)
   ends only once |J_i − B_i| is below ``P_JREL`` as well: a step is told from where the
   residual has just been, whatever the engine's own offset (not widened by the guard); a drift
   moves B_i along and is left to T_slow.
   *Stuck-at check* (``P_STUCK_S``/``P_STUCK_MOVE``, off at +inf): an episode also starts, and
   cannot end, while a valid reading has kept exactly the same value for at least stuck_s while
   the residual-bank estimate G_i moved over a range of at least stuck_move meanwhile: a frozen
   reading (a stuck sensor, a stale value on a bus) is told from a steady process by the other
   signals, before its residual has grown to T_slow (``sfdia.training.tune`` calibrates both on
   the validation data's own flat stretches, so a coarsely quantised healthy reading does not
   trip it).
   *Commissioning* (``commission_s`` > 0, F_COMMISSION): for that long after the warm-up the
   engine is declared healthy; no episode starts and nothing is learned, while the step sums, per
   monitored sensor, the least-squares statistics of S_i against G_i and against A_i. At its end
   each bank's estimate is re-calibrated to the engine at hand, G_i ← a_i + b_i·G_i (and A_i the
   same with its own a, b), the least-squares fit of S_i on it over the stretch: an engine that has
   aged or left the line a little off (worn pump: its pressure a few per cent lower everywhere)
   then starts from residuals near zero instead of a false alarm from the first decision on. A
   gain b outside [0.5, 2] or an estimate that hardly moved over the stretch gives an offset-only
   correction (b = 1); the residual filters restart at zero. Online learning afterwards adapts the
   networks to (S − a)/b, so the correction and the networks never learn the same error twice.
6. *Approximation bank*: A_i = f_i(V without i) from the validated vector (trusted S, healthy
   monitored S, and for an accommodated sensor its previous estimate), and V_i = A_i if AE_i else S_i.
   An accommodated V_i is then clamped to the physical bounds of the configuration, if any
   (``estimate_min``/``estimate_max``, a constant or another sensor's value plus a constant,
   optionally only while a third sensor is above or below a level, another bound otherwise).
7. *Online learning* (``adaptation``, I_ADAPT), of one of two kinds:

   * ``seed`` (0): both banks learn this sample (EMRAN step with the online rate) while every
     LE_i = 1, every raw residual of this sample is within 2·T_fast (so the first faulty samples,
     which the filters have not yet caught, are not learned), nothing has ever latched, every
     input is valid and (optionally) nothing is accommodated — the seed's scheme, exactly;
   * ``protected`` (1): the trained networks stay as trained; what adapts is a bounded affine
     correction of each network's output, δ = θ₀ + θ₁·ŷ (scaled units; + θ₂·z with a tracking
     input z, ``L_ZFEAT``, a trusted feature), clipped to ±B with B a
     fraction of the sensor's T_slow, fitted by recursive least squares with forgetting. A sample
     is learned only once it is *confirmed healthy*: it waits ``confirm_s`` seconds in a ring
     buffer, and is learned only if nothing was suspect for that network from the sample until
     now. Suspect, for sensor i: LE_i = 0, a raw residual beyond 2·T_fast,i, an episode or latch
     of i, an invalid value, the training domain left; the residual net of i is gated by sensor
     i alone (its inputs are trusted sensors), the approximation net of i by every monitored
     sensor (its inputs are the validated others). So a failure that is detected within
     ``confirm_s`` is never learned at all, by any network, whatever its size, sign or shape; one
     that is not (below the thresholds, or a very slow drift) can move an estimate by at most B,
     which leaves a fault of T_slow + B detectable for ever; and a latch on one sensor stops the
     learning of that sensor's networks only, so the others keep tracking the engine.

Estimator inputs are *features*: the m sensors followed by q low-pass filtered copies of chosen
sensors (history features), all scaled to [0, 1] over the training data. While a monitored sensor is
in an episode, its own history features no longer read it: in the residual bank they are fed its
replacement A_i corrected by d̄_i, the 60-s low-pass of S_i − A_i before the episode (so the
history stays with the process, and a false episode on a slowly moving signal can end), in the
approximation bank they hold their state (A_i fed back into its own inputs could drift). With
``history_suspect`` = α > 0 the residual bank's own history of sensor i follows A_i + d̄_i from
the sample after |R_slow,i| first exceeds α times its threshold in force, and reads S_i again
once it is below (S_SUSPECT); d̄_i is not updated meanwhile: a drift the history would follow
(its residual settling at slope × the history's lag) is caught once it reaches α·T_slow.

State and parameters are plain arrays (see :class:`sfdia.scheme.runtime.Scheme` for their layout).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sfdia.nets.basis import basis_forward
from sfdia.nets.emran import emran_learn, rbf_forward

# integer parameters (iparams)
I_NLATCH = 0
I_ACCOM = 1  # 1: replace accommodated sensors in V
I_LEARN = 2  # 1: online learning allowed at all
I_LEARN_ACC = 3  # 1: learning may continue while a sensor is accommodated (the seed's scheme)
I_RELEASE_FAST = 4  # 1: episodes end on the fast residual (quicker hand-back), 0: on the slow one
I_HANDBACK = 5  # 1: outside the training domain (F_DOMAIN), a sensor is handed back, not replaced
I_INVALID_COUNTS = 6  # 1: an episode opened by an invalid value counts toward n_latch (the seed)
I_ADAPT = 7  # online learning: 0 seed (EMRAN step at once), 1 protected (module docstring)
N_IPARAMS = 8
# float parameters (fparams)
F_AFAST = 0  # global values of the per-sensor rows below (the step reads ``sparams``)
F_ASLOW = 1
F_TPERSIST = 2
F_TLEARN0 = 3  # learning clock offset (seconds of training before this run), for E2(t)
F_WARMUP = 4  # seconds after the first sample without new episodes or learning
F_PERSIST = 5  # |slow| must stay above T_slow this long before an episode starts (0: at once)
F_DOMAIN = 6  # > 0: no new episode while a raw residual-bank input is this far outside [0, 1]
F_COMMISSION = 7  # seconds after the warm-up of commissioning (0: none)
F_LATCHWIN = 8  # episodes count toward n_latch only while less than this apart (inf: always)
F_UNLATCH = 9  # a latch is released after this long below the release level (inf: never)
N_FPARAMS = 10
# per-network parameters of the protected correction (lparams, one row per network): columns
L_BOUND = 0  # B: |δ| ≤ B (scaled units)
L_FORGET = 1  # RLS forgetting factor per learned sample, exp(−Ts/τ)
L_P0 = 2  # RLS covariance at the start and its ceiling (1 / prior weight in samples)
L_ZFEAT = 3  # the tracking input z: a feature index (−1: none, δ = θ₀ + θ₁·ŷ)
N_LPARAMS = 4
# per-network state of the protected correction (lstate): columns
L_TH0 = 0  # δ = θ₀ + θ₁·ŷ
L_TH1 = 1
L_P00 = 2  # RLS covariance (symmetric 2×2)
L_P01 = 3
L_P11 = 4
L_SUSPECT = 5  # last time the network's gate was closed (−inf: never)
L_LEARNED = 6  # samples learned so far
L_TLAST = 7  # time of the last sample learned (−inf: none)
L_TH2 = 8  # with a tracking input: δ = θ₀ + θ₁·ŷ + θ₂·z, covariance 3×3 (P00 … P22)
L_P02 = 9
L_P12 = 10
L_P22 = 11
L_ZNOW = 12  # the tracking input's scaled value at this sample (for the confirmation ring)
N_LSTATE = 13
# global int flags (gflags)
G_LATCHED = 0  # 1 once anything has latched (seed adaptation: learning off for good)
G_COMMISSIONED = 1  # 1 once the commissioning correction has been applied
G_HEAD = 2  # protected adaptation: next slot of the confirmation ring
G_FILLED = 3  # samples in the ring
N_GFLAGS = 4
# per-sensor float parameters (sparams, one column per monitored sensor): rows
P_AFAST = 0  # fast filter coefficient exp(−ω_fast·Ts)
P_ASLOW = 1  # slow filter coefficient exp(−ω_slow·Ts)
P_PERSIST = 2  # persistence (s) before an episode starts
P_ACTGAIN = 3  # β/Ts: threshold allowance per unit of act (act is |ΔG| per sample, low-passed)
P_AACT = 4  # act filter coefficient exp(−Ts/τ)
P_GUARD = 5  # guarded tracking: thresholds × g before the correction has learned (1: off)
P_VMIN_REF = 6  # physical bounds on V while accommodated: V ≥ (V[ref] if ref ≥ 0) + P_VMIN
P_VMIN = 7  # (−inf: no lower bound; ref −1: a constant)
P_VMAX_REF = 8  # V ≤ (V[ref] if ref ≥ 0) + P_VMAX (+inf: no upper bound)
P_VMAX = 9
P_STUCK_S = 10  # stuck-at check: the reading unchanged this long (s; +inf: off) …
P_STUCK_MOVE = 11  # … while the residual-bank estimate moved by at least this much (units)
P_VMIN_IF_REF = 12  # a conditional bound holds only while V[if_ref] > level (dir +1) or < level
P_VMIN_IF_LVL = 13  # (dir −1); the rest of the time the "else" bound holds (ref, offset); if_ref
P_VMIN_IF_DIR = 14  # −1: unconditional
P_VMIN_ELSE_REF = 15
P_VMIN_ELSE = 16
P_VMAX_IF_REF = 17  # the same for the upper bound
P_VMAX_IF_LVL = 18
P_VMAX_IF_DIR = 19
P_VMAX_ELSE_REF = 20
P_VMAX_ELSE = 21
P_ADBAR = 22  # d̄'s filter coefficient exp(−Ts/τ_d), τ_d 60 s
P_FAST_DECIDES = 23  # 1: an episode also starts when |fast| > T_fast (module docstring, step 5)
P_SCHED_FEAT = 24  # the threshold schedule's variable: −1 act, else a residual-bank feature index
P_SCHED_DWELL = 25  # a regime schedule's dwell (s): the top regime counts once held this long
P_HSUSPECT = 26  # history_suspect: own history follows A + d̄ while |slow| > this × threshold
P_AJUMP = 27  # the jump test's baseline B = lp(J): coefficient exp(−Ts/τ_J)
P_TJUMP = 28  # T_jump: an episode also starts when |J − B| > T_jump (+inf: no jump test) …
P_JREL = 29  # … and ends only once |J − B| < this (release_ratio × T_jump) as well
P_JFAST = 30  # J, the jump test's residual: 1 R_fast, 0 R_slow
N_SPARAMS = 31

# float state (fstate) per monitored sensor: rows
S_FAST = 0
S_SLOW = 1
S_EPSTART = 2
S_APREV = 3
S_OVERSINCE = 4  # time |slow| first exceeded T_slow in the current excursion (NaN: not over)
S_GPREV = 5  # previous residual-bank estimate G_i (for act)
S_ACT = 6  # act_i: low-passed |ΔG_i| per sample
# commissioning: sums over the stretch (n, ΣG, ΣG², ΣGS, ΣA, ΣA², ΣAS, ΣS) and the correction
S_CN = 7
S_CG = 8
S_CGG = 9
S_CGS = 10
S_CA = 11
S_CAA = 12
S_CAS = 13
S_CS = 14
S_GA = 15  # G ← a + b·G
S_GB = 16
S_AA = 17  # A ← a + b·A
S_AB = 18
S_EPEND = 19  # time the last episode ended (for the latch window)
S_CGMIN = 20  # range of G over the commissioning stretch (what the correction was fitted on)
S_CGMAX = 21
S_CAFTER = 22  # samples after the stretch, and how many of them had G outside that range
S_COUT = 23
S_WIDEN = 24  # w_i: the factor the sensor's thresholds stand widened by at this sample (guard)
S_FLATSINCE = 25  # stuck-at check: time the reading took its current value (NaN: invalid)
S_FLATVAL = 26  # that value
S_FLATGMIN = 27  # range of the estimate G_i since then
S_FLATGMAX = 28
S_DBAR = 29  # d̄_i: low-passed S_i − A_i outside episodes (the replacement's bias, for the history)
S_TSEFF = 30  # the episode threshold in force at this sample: (T_slow,i(act) + β_i·act_i)·w_i
S_AGREE = 31  # latched: time the release residual went below its level, and stayed (NaN: not)
S_TOPSINCE = 32  # regime schedule: time its variable entered the top regime (NaN: below it)
S_JBASE = 33  # the jump test's baseline B_i: low-passed J_i outside episodes
N_FSTATE = 34
# int state (istate) per monitored sensor: rows
S_ACTIVE = 0
S_EPISODES = 1
S_LATCHED = 2
S_SUSPECT = 3  # 1: at the last sample |slow| exceeded P_HSUSPECT × the threshold in force
S_BYJUMP = 4  # 1: the current episode was opened by the jump test alone
N_ISTATE = 5


@njit(cache=True)
def _features(src, zf, extra_src, extra_a, init, lo, span, out):
    """Scaled feature vector [src, low-passed extras] into ``out``; advances the extras' state."""
    m = src.shape[0]
    q = extra_src.shape[0]
    for j in range(m):
        out[j] = (src[j] - lo[j]) / span[j]
    for e in range(q):
        v = src[extra_src[e]]
        if init:
            zf[e] = v
        else:
            zf[e] = extra_a[e] * zf[e] + (1.0 - extra_a[e]) * v
        out[m + e] = (zf[e] - lo[m + e]) / span[m + e]


@njit(cache=True)
def _features_hold(src, zf, extra_src, extra_a, init, lo, span, out, mon, active):
    """:func:`_features`, except that the history features of a monitored sensor ``mon[i]`` with
    ``active[i] == 1`` (accommodated) keep their state: while a sensor is suspect its history
    stays at what it was before, so a failure neither leaks into the sensor's own-history inputs
    (which would erase its residual) nor feeds the estimate back into itself (which can drift)."""
    m = src.shape[0]
    q = extra_src.shape[0]
    for j in range(m):
        out[j] = (src[j] - lo[j]) / span[j]
    for e in range(q):
        v = src[extra_src[e]]
        frozen = False
        if not init:
            for i in range(mon.shape[0]):
                if mon[i] == extra_src[e] and active[i] == 1:
                    frozen = True
        if init:
            zf[e] = v
        elif not frozen:
            zf[e] = extra_a[e] * zf[e] + (1.0 - extra_a[e]) * v
        out[m + e] = (zf[e] - lo[m + e]) / span[m + e]


@njit(cache=True)
def _features_follow(src, zf, extra_src, extra_a, init, lo, span, out, mon, active, suspect,
                     aprev, dbar):
    """The residual bank's features: as :func:`_features`, except that the history features of a
    monitored sensor ``mon[i]`` with ``active[i] == 1`` (in an episode) or ``suspect[i] == 1``
    (its slow residual above ``history_suspect`` × its threshold at the last sample) no longer
    read it: they are fed its replacement corrected for the replacement's bias, A_i + d̄_i
    (``aprev``: the approximation bank's previous estimate, from the validated other signals;
    ``dbar``: the low-passed S_i − A_i of the samples before the episode, S_DBAR). So a failure
    does not leak into the sensor's own-history inputs (which would erase its residual), and the
    history stays with the process: a false episode on a slowly moving signal (a coolant warming
    after a restart) can end once the reading and the estimate agree again, where a history held
    still would leave a residual growing with the process.

    Long on purpose: a stage of the compiled step on its flat arrays (numba), each passed by
    itself."""
    m = src.shape[0]
    q = extra_src.shape[0]
    for j in range(m):
        out[j] = (src[j] - lo[j]) / span[j]
    for e in range(q):
        v = src[extra_src[e]]
        if not init:
            for i in range(mon.shape[0]):
                if mon[i] == extra_src[e] and (active[i] == 1 or suspect[i] == 1):
                    v = aprev[i] + dbar[i]
        if init:
            zf[e] = v
        else:
            zf[e] = extra_a[e] * zf[e] + (1.0 - extra_a[e]) * v
        out[m + e] = (zf[e] - lo[m + e]) / span[m + e]


@njit(cache=True)
def fit_affine(n, sx, sxx, sxy, sy, lo_span):
    """a, b of the sensor y ≈ a + b·x, x its estimate, from the sums over the stretch: the
    least-squares fit of y on x, the best affine predictor of the sensor from its estimate (it
    minimises the residual the decisions use). Offset only (b = 1) when the estimate hardly moved
    (its standard deviation below 5 % of ``lo_span``, the training span: a gain fitted on a narrow
    band would extrapolate wildly) or b falls outside [0.5, 2]."""
    if n < 2.0:
        return 0.0, 1.0
    mx = sx / n
    my = sy / n
    vx = sxx / n - mx * mx
    if vx > (0.05 * lo_span) ** 2:
        b = (sxy / n - mx * my) / vx
        if 0.5 <= b <= 2.0:
            return my - b * mx, b
    return my - mx, 1.0


@njit(cache=True)
def _correction(ls, lp, y):
    """δ = clip(θ₀ + θ₁·ŷ, ±B): the protected correction of a network whose output is ``y``."""
    d = ls[L_TH0] + ls[L_TH1] * y
    b = lp[L_BOUND]
    return min(max(d, -b), b)


@njit(cache=True)
def _correction_z(ls, lp, y, z):
    """δ = clip(θ₀ + θ₁·ŷ + θ₂·z, ±B) with a tracking input, z its scaled value at this sample
    (a function of its own beside :func:`_correction`: the hot path without one stays as it was)."""
    d = ls[L_TH0] + ls[L_TH1] * y + ls[L_TH2] * z
    b = lp[L_BOUND]
    return min(max(d, -b), b)


@njit(cache=True)
def _widening(ls, lp, y, guard):
    """w = 1 + (g − 1)·u, u = the correction's standard error at the output ``y`` relative to its
    prior one, sqrt(φᵀPφ / (P₀·φᵀφ)) with φ = [1, y] (1 before anything is learned, falling
    as confirmed samples accumulate, rising again while nothing is learned and the forgetting
    lets the covariance grow): guarded tracking widens a sensor's thresholds by the factor w
    while its correction is still uncertain."""
    v = ls[L_P00] + 2.0 * ls[L_P01] * y + ls[L_P11] * y * y
    v0 = lp[L_P0] * (1.0 + y * y)
    u = math.sqrt(max(v, 0.0) / v0) if v0 > 0.0 else 1.0
    return 1.0 + (guard - 1.0) * min(u, 1.0)


@njit(cache=True)
def _widening_z(ls, lp, y, z, guard):
    """:func:`_widening` with a tracking input: φ = [1, y, z]."""
    v = (ls[L_P00] + 2.0 * ls[L_P01] * y + ls[L_P11] * y * y
         + 2.0 * (ls[L_P02] + ls[L_P12] * y) * z + ls[L_P22] * z * z)
    v0 = lp[L_P0] * (1.0 + y * y + z * z)
    u = math.sqrt(max(v, 0.0) / v0) if v0 > 0.0 else 1.0
    return 1.0 + (guard - 1.0) * min(u, 1.0)


@njit(cache=True)
def _rls_learn(ls, lp, y_base, y_target, t_sample):
    """One recursive-least-squares step with forgetting of δ = θ₀ + θ₁·ŷ on the error
    y − (ŷ + δ), regressor φ = [1, ŷ]; the covariance is kept below its start value (no wind-up
    while the regressor hardly moves) and each θ within ±B. With a tracking input:
    :func:`_rls_learn3`."""
    lam = lp[L_FORGET]
    p00, p01, p11 = ls[L_P00], ls[L_P01], ls[L_P11]
    e = y_target - y_base - (ls[L_TH0] + ls[L_TH1] * y_base)
    q0 = p00 + p01 * y_base  # P·φ
    q1 = p01 + p11 * y_base
    den = lam + q0 + q1 * y_base
    k0 = q0 / den
    k1 = q1 / den
    b = lp[L_BOUND]
    ls[L_TH0] = min(max(ls[L_TH0] + k0 * e, -b), b)
    ls[L_TH1] = min(max(ls[L_TH1] + k1 * e, -b), b)
    p00 = (p00 - k0 * q0) / lam
    p01 = (p01 - k0 * q1) / lam
    p11 = (p11 - k1 * q1) / lam
    tr = p00 + p11
    if tr > 2.0 * lp[L_P0]:
        f = 2.0 * lp[L_P0] / tr
        p00 *= f
        p01 *= f
        p11 *= f
    ls[L_P00], ls[L_P01], ls[L_P11] = p00, p01, p11
    ls[L_LEARNED] += 1.0
    ls[L_TLAST] = t_sample


@njit(cache=True)
def _rls_learn3(ls, lp, y_base, y_target, z, t_sample):
    """:func:`_rls_learn` for δ = θ₀ + θ₁·ŷ + θ₂·z, regressor φ = [1, ŷ, z] (z the tracking
    input, scaled): the same forgetting, covariance ceiling (trace ≤ 3·P₀) and bounds."""
    lam = lp[L_FORGET]
    p00, p01, p02 = ls[L_P00], ls[L_P01], ls[L_P02]
    p11, p12, p22 = ls[L_P11], ls[L_P12], ls[L_P22]
    e = y_target - y_base - (ls[L_TH0] + ls[L_TH1] * y_base + ls[L_TH2] * z)
    q0 = p00 + p01 * y_base + p02 * z  # P·φ
    q1 = p01 + p11 * y_base + p12 * z
    q2 = p02 + p12 * y_base + p22 * z
    den = lam + q0 + q1 * y_base + q2 * z
    k0 = q0 / den
    k1 = q1 / den
    k2 = q2 / den
    b = lp[L_BOUND]
    ls[L_TH0] = min(max(ls[L_TH0] + k0 * e, -b), b)
    ls[L_TH1] = min(max(ls[L_TH1] + k1 * e, -b), b)
    ls[L_TH2] = min(max(ls[L_TH2] + k2 * e, -b), b)
    p00 = (p00 - k0 * q0) / lam
    p01 = (p01 - k0 * q1) / lam
    p02 = (p02 - k0 * q2) / lam
    p11 = (p11 - k1 * q1) / lam
    p12 = (p12 - k1 * q2) / lam
    p22 = (p22 - k2 * q2) / lam
    tr = p00 + p11 + p22
    if tr > 3.0 * lp[L_P0]:
        f = 3.0 * lp[L_P0] / tr
        p00 *= f
        p01 *= f
        p02 *= f
        p11 *= f
        p12 *= f
        p22 *= f
    ls[L_P00], ls[L_P01], ls[L_P02] = p00, p01, p02
    ls[L_P11], ls[L_P12], ls[L_P22] = p11, p12, p22
    ls[L_LEARNED] += 1.0
    ls[L_TLAST] = t_sample


@njit(cache=True)
def _protected_learning(t, k, mon, lo, span, s, ybase, gate, lparams, lstate, ring, rtime,
                        gflags, fstate):
    """Step 7, ``protected``: close the gate of every suspect network (``gate[net]`` False: its
    last-suspect time is now), push this sample into the confirmation ring, and learn the oldest
    sample of the ring — ``confirm_s`` old — in every network whose gate stayed open since.
    The ring keeps, per network and sample, ŷ before the correction, the target and, where any
    network tracks an input, the input z (``L_ZNOW``, set where the correction was applied).

    Long on purpose: a stage of the compiled step (a plain numba call), on its flat arrays (numba hot
    loop, docs/benchmarks.md)."""
    nbuf = ring.shape[1]
    for net in range(2 * k):
        if not gate[net]:
            lstate[net, L_SUSPECT] = t
    h = gflags[G_HEAD]
    if gflags[G_FILLED] == nbuf:
        t_old = rtime[h]
        for net in range(2 * k):
            y_old = ring[net, h, 1]
            if t_old > lstate[net, L_SUSPECT] and not math.isnan(y_old):
                if lparams[net, L_ZFEAT] < 0.0:
                    _rls_learn(lstate[net], lparams[net], ring[net, h, 0], y_old, t_old)
                else:  # (the ring has a third column only where a network tracks an input)
                    _rls_learn3(lstate[net], lparams[net], ring[net, h, 0], y_old,
                                ring[net, h, 2], t_old)
    for net in range(2 * k):
        i = net % k
        j = mon[i]
        # the target as the networks see it: the sensor mapped back through the commissioning
        # correction, scaled (NaN while invalid: never learned)
        ca, cb = ((fstate[S_GA, i], fstate[S_GB, i]) if net < k
                  else (fstate[S_AA, i], fstate[S_AB, i]))
        ring[net, h, 0] = ybase[net]
        ring[net, h, 1] = ((s[j] - ca) / cb - lo[j]) / span[j] if gate[net] else np.nan
        if lparams[net, L_ZFEAT] >= 0.0:
            ring[net, h, 2] = lstate[net, L_ZNOW]
    rtime[h] = t
    gflags[G_HEAD] = (h + 1) % nbuf
    if gflags[G_FILLED] < nbuf:
        gflags[G_FILLED] += 1


@njit(cache=True)
def _bound(ref, off, V, held):
    """A physical bound: ``off``, plus the reference sensor's value (its validated output, or its
    last valid value while it is invalid) when ``ref`` ≥ 0."""
    if ref < 0.0:
        return off
    r = int(ref)
    v = V[r]
    if math.isnan(v):
        v = held[r]
    return v + off


@njit(cache=True)
def _bound_in_force(sp, i, ref_row, V, held):
    """The bound of rows ``ref_row`` (reference), ``ref_row + 1`` (offset) in force at this
    sample: itself, or while its condition (rows from ``P_V*_IF_REF``) does not hold, its "else"
    bound (``ref`` −1 and an infinite offset when there is none)."""
    c0 = P_VMIN_IF_REF if ref_row == P_VMIN_REF else P_VMAX_IF_REF
    if sp[c0, i] >= 0.0:
        c = _bound(sp[c0, i], 0.0, V, held)
        if not (c > sp[c0 + 1, i] if sp[c0 + 2, i] > 0.0 else c < sp[c0 + 1, i]):
            return _bound(sp[c0 + 3, i], sp[c0 + 4, i], V, held)
    return _bound(sp[ref_row, i], sp[ref_row + 1, i], V, held)


@njit(cache=True)
def _net_input(F, idx, n_in, x):
    for j in range(n_in):
        x[j] = F[idx[j]]


#: The compiled step's parameters, group by group, in the order :func:`scheme_step` and
#: :func:`scheme_run` take them (after ``s``/``S``, ``t`` and ``first``). The hot loop keeps plain
#: array arguments (grouping them in tuples or records was measured 20–35 % slower in batch,
#: docs/benchmarks.md); the names are kept here instead: :class:`sfdia.scheme.runtime.Scheme`
#: packs each group from its attributes by these names (:data:`ARG_ATTRS`), and
#: tests/scheme/test_kernel_args.py checks both signatures against them, so an argument added,
#: dropped or swapped in one place fails a test instead of compiling silently.
CONST_ARGS = ("mon", "vlo", "vhi", "lo", "span", "extra_src", "extra_a", "Tf", "sedge", "sT", "Tr",
              "iparams", "fparams", "sparams", "in_idx", "in_n", "plin", "bkind", "P", "lparams")
STATE_ARGS = ("C", "SIG", "ISIG", "W", "CNT", "EF", "lstate", "ring", "rtime",
              "held", "zS", "zU", "fstate", "istate", "gflags", "gtime")
WORK_ARGS = ("FS", "FU", "U", "x", "d", "phi", "dmin", "inear", "ifars", "yhat", "ybase", "gate")
STEP_OUT_ARGS = ("V", "A", "G", "R", "RF", "RS", "LE", "AE", "LAT", "HB")
RUN_OUT_ARGS = (*STEP_OUT_ARGS, "LEARN", "TSE")
#: the Scheme attribute holding each constant and state argument (``_<name>`` unless named here)
ARG_ATTRS = {"iparams": "_ip", "fparams": "_fp", "sparams": "_sp", "lparams": "_lp"}


@njit(cache=True, nogil=True)
def scheme_step(
    s, t, first,
    # constant configuration
    mon, vlo, vhi, lo, span, extra_src, extra_a, Tf, sedge, sT, Tr, iparams, fparams, sparams,
    in_idx, in_n, plin, bkind, P, lparams,
    # network state (2k networks: 0..k-1 residual bank, k..2k-1 approximation bank)
    C, SIG, ISIG, W, CNT, EF, lstate, ring, rtime,
    # scheme state
    held, zS, zU, fstate, istate, gflags, gtime,
    # work buffers
    FS, FU, U, x, d, phi, dmin, inear, ifars, yhat, ybase, gate,
    # outputs for this sample
    V, A, G, R, RF, RS, LE, AE, LAT, HB,
):
    """One SFDIA time step; see the module docstring. Returns 1 if learning was on at this step.

    Long on purpose: one numba-compiled step over flat arrays; the named-parts rewrite was
    measured 20–35 % slower and reverted, a split into stages over the same arrays (inlined in
    numba's IR) 2–8 % slower and not kept (docs/benchmarks.md, "Scheme").

    ``HB`` (k, out): 1 where a sensor in an episode or latched is *handed back* at this sample
    (outside the training domain with I_HANDBACK: V_i = S_i although AE would replace it).

    ``gflags``: see G_* (latched ever, commissioning applied, the confirmation ring's head and
    fill). ``gtime``: [0] time of the first sample (warm-up: residual filters and history features
    settle before any decision). ``ybase``/``gate``: per network its output before the protected
    correction and whether it may learn this sample (work buffers).
    """
    protected = iparams[I_ADAPT] == 1
    m = s.shape[0]
    k = mon.shape[0]
    if first:
        gtime[0] = t
        for i in range(k):
            fstate[S_GB, i] = 1.0  # no correction until a commissioning ends
            fstate[S_AB, i] = 1.0
            fstate[S_CGMIN, i] = np.inf
            fstate[S_CGMAX, i] = -np.inf
    warm = t - gtime[0] >= fparams[F_WARMUP]
    # commissioning: decisions and learning wait, the re-calibration sums run (module docstring)
    commissioning = warm and t - gtime[0] < fparams[F_WARMUP] + fparams[F_COMMISSION]
    if fparams[F_COMMISSION] > 0.0 and warm and not commissioning and gflags[G_COMMISSIONED] == 0:
        gflags[G_COMMISSIONED] = 1
        for i in range(k):
            j = mon[i]
            c = fstate[:, i]
            fstate[S_GA, i], fstate[S_GB, i] = fit_affine(c[S_CN], c[S_CG], c[S_CGG], c[S_CGS],
                                                           c[S_CS], span[j])
            fstate[S_AA, i], fstate[S_AB, i] = fit_affine(c[S_CN], c[S_CA], c[S_CAA], c[S_CAS],
                                                           c[S_CS], span[j])
            fstate[S_FAST, i] = 0.0
            fstate[S_SLOW, i] = 0.0
            fstate[S_GPREV, i] = fstate[S_GA, i] + fstate[S_GB, i] * fstate[S_GPREV, i]
    outside = False  # any residual-bank input outside the training domain (F_DOMAIN)
    # 1. input check; trusted invalid inputs hold their last valid value
    inputs_ok = True
    for j in range(m):
        v = s[j]
        if math.isnan(v) or v < vlo[j] or v > vhi[j]:
            if first:
                held[j] = 0.5 * (vlo[j] + vhi[j]) if math.isnan(v) else min(max(v, vlo[j]), vhi[j])
            inputs_ok = False
        else:
            held[j] = v
    # 2. residual bank on trusted features (the held copy of S). History features of a monitored
    # sensor in an episode follow its replacement A + d̄ (_features_follow): residual-bank inputs only
    # with own_history (sfdia.training.fit.default_inputs); without them nothing reads these.
    _features_follow(held, zS, extra_src, extra_a, first, lo, span, FS, mon, istate[S_ACTIVE],
                     istate[S_SUSPECT], fstate[S_APREV], fstate[S_DBAR])
    for i in range(k):
        n_in = in_n[i]
        _net_input(FS, in_idx[i], n_in, x[i, :n_in])
        yr, im, dm, ifar = rbf_forward(x[i, :n_in], C[i, :n_in], ISIG[i], W[i], CNT[i], d[i],
                                       phi[i])
        dmin[i] = dm
        inear[i] = im
        ifars[i] = ifar
        g = basis_forward(x[i, :n_in], plin[i], bkind[i]) + yr
        ybase[i] = g
        w = 1.0
        if protected:
            if lparams[i, L_ZFEAT] < 0.0:
                if sparams[P_GUARD, i] > 1.0:
                    w = _widening(lstate[i], lparams[i], g, sparams[P_GUARD, i])
                g += _correction(lstate[i], lparams[i], g)
            else:
                z = FS[int(lparams[i, L_ZFEAT])]
                lstate[i, L_ZNOW] = z
                if sparams[P_GUARD, i] > 1.0:
                    w = _widening_z(lstate[i], lparams[i], g, z, sparams[P_GUARD, i])
                g += _correction_z(lstate[i], lparams[i], g, z)
        fstate[S_WIDEN, i] = w
        yhat[i] = g
        j = mon[i]
        G[i] = fstate[S_GA, i] + fstate[S_GB, i] * (lo[j] + span[j] * g)
        if fparams[F_DOMAIN] > 0.0:
            # with the domain check on, an estimate never leaves the sensor's valid range (an
            # RBF network extrapolating in a transient can predict 150 kPa for a 110 kPa sensor)
            G[i] = min(max(G[i], vlo[j]), vhi[j])
        # movement of the estimate (transient allowance): act = lp(|ΔG|), from the first sample
        if first:
            fstate[S_ACT, i] = 0.0
        else:
            a_a = sparams[P_AACT, i]
            fstate[S_ACT, i] = (a_a * fstate[S_ACT, i]
                                + (1.0 - a_a) * abs(G[i] - fstate[S_GPREV, i]))
        fstate[S_GPREV, i] = G[i]
        sv = s[j]
        valid = not (math.isnan(sv) or sv < vlo[j] or sv > vhi[j])
        if valid:
            R[i] = sv - G[i]
            # 3. residual filters (state kept while the sensor is invalid)
            a_f = sparams[P_AFAST, i]
            a_s = sparams[P_ASLOW, i]
            fstate[S_FAST, i] = a_f * fstate[S_FAST, i] + (1.0 - a_f) * R[i]
            fstate[S_SLOW, i] = a_s * fstate[S_SLOW, i] + (1.0 - a_s) * R[i]
            # the jump test's baseline: where the residual has been, held in an episode
            rj = fstate[S_FAST, i] if sparams[P_JFAST, i] > 0.5 else fstate[S_SLOW, i]
            if first:
                fstate[S_JBASE, i] = rj
            elif istate[S_ACTIVE, i] == 0:
                a_j = sparams[P_AJUMP, i]
                fstate[S_JBASE, i] = a_j * fstate[S_JBASE, i] + (1.0 - a_j) * rj
        else:
            R[i] = np.nan
        RF[i] = fstate[S_FAST, i]
        RS[i] = fstate[S_SLOW, i]
        # stuck-at check: how long the reading has not changed at all, and how far the estimate
        # moved meanwhile (a live sensor's reading moves with the process it measures)
        if valid and not first and sv == fstate[S_FLATVAL, i] and not math.isnan(
                fstate[S_FLATSINCE, i]):
            fstate[S_FLATGMIN, i] = min(fstate[S_FLATGMIN, i], G[i])
            fstate[S_FLATGMAX, i] = max(fstate[S_FLATGMAX, i], G[i])
        else:
            fstate[S_FLATSINCE, i] = t if valid else np.nan
            fstate[S_FLATVAL, i] = sv
            fstate[S_FLATGMIN, i] = G[i]
            fstate[S_FLATGMAX, i] = G[i]
        stuck = (valid and t - fstate[S_FLATSINCE, i] >= sparams[P_STUCK_S, i] - 1e-9
                 and fstate[S_FLATGMAX, i] - fstate[S_FLATGMIN, i] >= sparams[P_STUCK_MOVE, i])
        # 4. learning enable
        LE[i] = valid and abs(RF[i]) <= Tf[i] * w
        # 5. episode logic
        # threshold schedule: the bin of act, or of a trusted feature's scaled value (regime
        # schedule); no edges: the constant T_slow
        f_s = int(sparams[P_SCHED_FEAT, i])
        v_s = fstate[S_ACT, i] if f_s < 0 else FS[f_s]
        b = 0
        while b < sedge.shape[1] and v_s >= sedge[i, b]:
            b += 1
        if f_s >= 0 and sparams[P_SCHED_DWELL, i] > 0.0:
            # a dwell: the top regime (b past the last finite edge) counts only once its
            # variable has stayed there that long since it entered it or the run (re)started
            top = 0
            while top < sedge.shape[1] and math.isfinite(sedge[i, top]):
                top += 1
            if top > 0 and b == top:
                if first or math.isnan(fstate[S_TOPSINCE, i]):
                    fstate[S_TOPSINCE, i] = t
                if t - fstate[S_TOPSINCE, i] < sparams[P_SCHED_DWELL, i] - 1e-9:
                    b = top - 1
            else:
                fstate[S_TOPSINCE, i] = np.nan
        ts_i = sT[i, b]
        tr_i = Tr[i]
        if f_s >= 0:
            # a regime's release level follows its threshold (Tr is of the last regime's T_slow)
            last = sT[i, sT.shape[1] - 1]
            if iparams[I_RELEASE_FAST] == 1:
                tr_i = Tr[i] * min(Tf[i], ts_i) / min(Tf[i], last)
            else:
                tr_i = Tr[i] * ts_i / last
        if sparams[P_ACTGAIN, i] > 0.0:
            ts_i += sparams[P_ACTGAIN, i] * fstate[S_ACT, i]
        ts_i *= w
        fstate[S_TSEFF, i] = ts_i
        jump_i = abs((RF[i] if sparams[P_JFAST, i] > 0.5 else RS[i]) - fstate[S_JBASE, i])
        jumped = jump_i > sparams[P_TJUMP, i]
        hi_t = abs(RS[i]) > ts_i or (sparams[P_FAST_DECIDES, i] > 0.5 and abs(RF[i]) > Tf[i] * w)
        hi = warm and not commissioning and (hi_t or jumped)
        # suspect: the sensor's own history stops reading it from the next sample on (step 2),
        # before the evidence is enough for an episode, so a drift cannot drag its own estimate
        istate[S_SUSPECT, i] = int(sparams[P_HSUSPECT, i] > 0.0 and warm and valid
                                   and abs(RS[i]) > sparams[P_HSUSPECT, i] * ts_i)
        # training-domain check: a trusted input outside its (scaled) training range by more
        # than the margin means the residual bank extrapolates; decide nothing new then, and
        # (hand-back) pass the sensor itself on: outside the domain the models were never shown,
        # a large residual is as likely a real process change (a real overheat moves coolant and
        # oil temperature together) as a failed sensor, and protection must see the reading
        ood = False
        if fparams[F_DOMAIN] > 0.0:
            for jj in range(n_in):
                fi = in_idx[i, jj]
                if fi < m and (FS[fi] < -fparams[F_DOMAIN] or FS[fi] > 1.0 + fparams[F_DOMAIN]):
                    ood = True
            if ood:
                hi = False
                stuck = False
                outside = True
        stuck = stuck and warm and not commissioning
        if not hi:
            fstate[S_OVERSINCE, i] = np.nan
        elif math.isnan(fstate[S_OVERSINCE, i]):
            fstate[S_OVERSINCE, i] = t
        over = ((not valid) or stuck
                or (hi and t - fstate[S_OVERSINCE, i] >= sparams[P_PERSIST, i] - 1e-9))
        rel = abs(RF[i]) if iparams[I_RELEASE_FAST] == 1 else abs(RS[i])
        # the reading agrees with the estimate again: below the release level, and for an
        # episode the jump test opened, back near the baseline it froze
        agrees = (valid and not stuck and rel < tr_i * w
                  and (istate[S_BYJUMP, i] == 0 or jump_i < sparams[P_JREL, i]))
        if istate[S_LATCHED, i] == 0:
            if istate[S_ACTIVE, i] == 1:
                if agrees:
                    istate[S_ACTIVE, i] = 0
                    fstate[S_EPEND, i] = t
                    if iparams[I_RELEASE_FAST] == 1:
                        # hand-back on the fast residual: restart the slow evidence from it, or
                        # the slow filter (still high) would re-open an episode at once
                        fstate[S_SLOW, i] = fstate[S_FAST, i]
                elif t - fstate[S_EPSTART, i] >= fparams[F_TPERSIST]:
                    istate[S_LATCHED, i] = 1
            elif over:
                istate[S_ACTIVE, i] = 1
                fstate[S_EPSTART, i] = t
                istate[S_BYJUMP, i] = int(valid and not stuck and not hi_t)
                if istate[S_EPISODES, i] > 0 and t - fstate[S_EPEND, i] > fparams[F_LATCHWIN]:
                    istate[S_EPISODES, i] = 0  # long enough normal since the last: count anew
                if valid or iparams[I_INVALID_COUNTS] == 1:
                    istate[S_EPISODES, i] += 1
                    if istate[S_EPISODES, i] >= iparams[I_NLATCH]:
                        istate[S_LATCHED, i] = 1
        elif agrees:
            # latched, and the reading agrees with the other signals' estimate: after unlatch_s
            # of that the latch was a transient the estimate could not follow, not a failure
            if math.isnan(fstate[S_AGREE, i]):
                fstate[S_AGREE, i] = t
            elif t - fstate[S_AGREE, i] >= fparams[F_UNLATCH] - 1e-9:
                istate[S_LATCHED, i] = 0
                istate[S_ACTIVE, i] = 0
                istate[S_EPISODES, i] = 0
                fstate[S_EPEND, i] = t
                fstate[S_AGREE, i] = np.nan
                if iparams[I_RELEASE_FAST] == 1:
                    fstate[S_SLOW, i] = fstate[S_FAST, i]
                # as after a service reset: with nothing latched the seed's learning may resume
                if not np.any(istate[S_LATCHED] == 1):
                    gflags[G_LATCHED] = 0
        else:
            fstate[S_AGREE, i] = np.nan
        if istate[S_LATCHED, i] == 1:
            istate[S_ACTIVE, i] = 1
            gflags[G_LATCHED] = 1
        AE[i] = istate[S_ACTIVE, i] == 1
        HB[i] = False
        if ood and valid and iparams[I_HANDBACK] == 1:
            HB[i] = AE[i]  # reported: the EMS gets the raw reading of a suspect sensor
            AE[i] = False  # the episode (or latch) stands; its replacement waits for the domain
        LAT[i] = istate[S_LATCHED, i] == 1
    # 6. approximation bank on the validated vector
    for j in range(m):
        U[j] = held[j]
    for i in range(k):
        if AE[i]:
            U[mon[i]] = fstate[S_APREV, i] if not first else held[mon[i]]
    _features_hold(U, zU, extra_src, extra_a, first, lo, span, FU, mon, istate[S_ACTIVE])
    for i in range(k):
        b = k + i
        n_in = in_n[b]
        _net_input(FU, in_idx[b], n_in, x[b, :n_in])
        yr, im, dm, ifar = rbf_forward(x[b, :n_in], C[b, :n_in], ISIG[b], W[b], CNT[b], d[b],
                                       phi[b])
        dmin[b] = dm
        inear[b] = im
        ifars[b] = ifar
        a = basis_forward(x[b, :n_in], plin[b], bkind[b]) + yr
        ybase[b] = a
        if protected:
            if lparams[b, L_ZFEAT] < 0.0:
                a += _correction(lstate[b], lparams[b], a)
            else:
                lstate[b, L_ZNOW] = FU[int(lparams[b, L_ZFEAT])]
                a += _correction_z(lstate[b], lparams[b], a, lstate[b, L_ZNOW])
        yhat[b] = a
        j = mon[i]
        A[i] = fstate[S_AA, i] + fstate[S_AB, i] * (lo[j] + span[j] * a)
        if fparams[F_DOMAIN] > 0.0:
            A[i] = min(max(A[i], vlo[j]), vhi[j])  # as G above
        if commissioning and inputs_ok and not outside:
            # the least-squares sums of S against both estimates, on fully valid samples
            sv = s[j]
            fstate[S_CN, i] += 1.0
            fstate[S_CG, i] += G[i]
            fstate[S_CGG, i] += G[i] * G[i]
            fstate[S_CGS, i] += G[i] * sv
            fstate[S_CA, i] += A[i]
            fstate[S_CAA, i] += A[i] * A[i]
            fstate[S_CAS, i] += A[i] * sv
            fstate[S_CS, i] += sv
            fstate[S_CGMIN, i] = min(fstate[S_CGMIN, i], G[i])
            fstate[S_CGMAX, i] = max(fstate[S_CGMAX, i], G[i])
        elif gflags[G_COMMISSIONED] == 1:
            # coverage: how often the engine runs where the stretch never took the estimate
            # (in the corrected scale: the range maps through G ← a + b·G with b > 0)
            fstate[S_CAFTER, i] += 1.0
            ga = fstate[S_GA, i]
            gb = fstate[S_GB, i]
            if G[i] < ga + gb * fstate[S_CGMIN, i] or G[i] > ga + gb * fstate[S_CGMAX, i]:
                fstate[S_COUT, i] += 1.0
    for j in range(m):
        V[j] = s[j]
    for i in range(k):
        fstate[S_APREV, i] = A[i]
        # the replacement's bias against a reading trusted at this sample (for the history)
        sv = s[mon[i]]
        if (istate[S_ACTIVE, i] == 0 and istate[S_SUSPECT, i] == 0
                and not (math.isnan(sv) or sv < vlo[mon[i]] or sv > vhi[mon[i]])):
            if first:
                fstate[S_DBAR, i] = sv - A[i]
            else:
                a_d = sparams[P_ADBAR, i]
                fstate[S_DBAR, i] = a_d * fstate[S_DBAR, i] + (1.0 - a_d) * (sv - A[i])
        if AE[i] and iparams[I_ACCOM] == 1:
            V[mon[i]] = A[i]
    # physical bounds of the configuration on an accommodated sensor's output (the estimate the
    # EMS receives; A itself, fed back to the approximation bank, is left as the networks made it)
    for i in range(k):
        if AE[i] and iparams[I_ACCOM] == 1:
            vb = V[mon[i]]
            vb = max(vb, _bound_in_force(sparams, i, P_VMIN_REF, V, held))
            vb = min(vb, _bound_in_force(sparams, i, P_VMAX_REF, V, held))
            V[mon[i]] = vb
    # 7. online learning, only when nothing is suspect
    if protected:
        if iparams[I_LEARN] == 0:
            return False
        # per network gates (module docstring, step 7); sample-wide conditions first
        common = inputs_ok and warm and not commissioning and not outside
        any_sus = False
        for i in range(k):
            sus = (not LE[i] or not abs(R[i]) <= 2.0 * Tf[i] * fstate[S_WIDEN, i]
                   or istate[S_ACTIVE, i] == 1
                   or istate[S_LATCHED, i] == 1)
            gate[i] = common and not sus
            any_sus = any_sus or sus
        for i in range(k):
            gate[k + i] = common and not any_sus
        _protected_learning(t, k, mon, lo, span, s, ybase, gate, lparams, lstate, ring, rtime,
                            gflags, fstate)
        return common and not any_sus
    learn = (iparams[I_LEARN] == 1 and inputs_ok and gflags[G_LATCHED] == 0 and warm
             and not outside and not commissioning)
    for i in range(k):
        # LE uses the filtered residual, which lags a sudden fault by a few samples; the raw
        # residual of *this* sample must be plausible too (2·T_fast leaves room for noise), or the first faulty samples would be
        # learned (EMRAN would grow a neuron with w = e and absorb the fault in one step).
        if not LE[i] or not abs(R[i]) <= 2.0 * Tf[i]:
            learn = False
        if AE[i] and iparams[I_LEARN_ACC] == 0:
            learn = False
    if learn:
        # the forward passes above left x, d, φ and ŷ of every network for this sample
        tl = fparams[F_TLEARN0] + t
        for net in range(2 * k):
            n_in = in_n[net]
            i = net % k
            j = mon[i]
            # the networks learn the sensor as the commissioning correction maps it back,
            # (S − a)/b, so the correction and the networks do not both absorb the same error
            ca, cb = ((fstate[S_GA, i], fstate[S_GB, i]) if net < k
                      else (fstate[S_AA, i], fstate[S_AB, i]))
            e = ((s[j] - ca) / cb - lo[j]) / span[j] - yhat[net]
            emran_learn(x[net, :n_in], e, tl, C[net, :n_in], SIG[net], ISIG[net], W[net],
                        CNT[net : net + 1], EF[net : net + 1], P[net], d[net], phi[net], dmin[net],
                        inear[net], ifars[net])
    return learn


@njit(cache=True, nogil=True)
def scheme_run(
    S, t, first,
    mon, vlo, vhi, lo, span, extra_src, extra_a, Tf, sedge, sT, Tr, iparams, fparams, sparams,
    in_idx, in_n, plin, bkind, P, lparams,
    C, SIG, ISIG, W, CNT, EF, lstate, ring, rtime,
    held, zS, zU, fstate, istate, gflags, gtime,
    V, A, G, R, RF, RS, LE, AE, LAT, HB, LEARN, TSE,
):
    """Batch replay: :func:`scheme_step` over every row of ``S`` in one compiled loop; ``TSE``
    (n, k) receives the episode threshold in force at each sample (``S_TSEFF``).

    Long on purpose: the flat arguments of :func:`scheme_step`, passed through (numba hot loop,
    docs/benchmarks.md)."""
    n, m = S.shape
    nf = lo.shape[0]
    n_max = SIG.shape[1]
    n_nets = SIG.shape[0]
    FS = np.empty(nf)
    FU = np.empty(nf)
    U = np.empty(m)
    x = np.empty((n_nets, nf))
    d = np.empty((n_nets, n_max))
    phi = np.empty((n_nets, n_max))
    dmin = np.empty(n_nets)
    inear = np.zeros(n_nets, dtype=np.int64)
    ifars = np.zeros(n_nets, dtype=np.int64)
    yhat = np.empty(n_nets)
    ybase = np.empty(n_nets)
    gate = np.zeros(n_nets, dtype=np.bool_)
    for r in range(n):
        init = first and r == 0
        LEARN[r] = scheme_step(
            S[r], t[r], init,
            mon, vlo, vhi, lo, span, extra_src, extra_a, Tf, sedge, sT, Tr, iparams, fparams, sparams,
            in_idx, in_n, plin, bkind, P, lparams,
            C, SIG, ISIG, W, CNT, EF, lstate, ring, rtime,
            held, zS, zU, fstate, istate, gflags, gtime,
            FS, FU, U, x, d, phi, dmin, inear, ifars, yhat, ybase, gate,
            V[r], A[r], G[r], R[r], RF[r], RS[r], LE[r], AE[r], LAT[r], HB[r],
        )
        for i in range(TSE.shape[1]):
            TSE[r, i] = fstate[S_TSEFF, i]

"""EMRAN radial-basis-function network: compiled kernels over plain arrays.

The growing RBF network of the seed (§2.4, eq. 2–10), as the reference "GRBF"/EMRAN S-function
computes it (see ``docs/scheme.md`` for the choices where the literature differs, and the two
documented differences from the reference: the activation cut-off and, on underflow, which
neuron is replaced, :func:`emran_learn`)::

    ŷ_rbf(x) = Σᵢ wᵢ · exp(−‖x − cᵢ‖² / (2 σᵢ²)),   i = 1..N ≤ N_max     (no bias)

One learning step on (x, e = y − ŷ(x)) when the learning enable LE is 1:

1. filtered error  e_f ← p·e_f + (1 − p)·e
2. distance threshold  E2(t) = max(E2_max · γ^t, E2_min), t in seconds (:func:`distance_threshold`;
   constant E2 unless E2_min < E2_max is set: ``EmranConfig.E2_min``, ``sfdia train --E2-min``)
3. growth when |e| > E1 and d_min > E2(t) and |e_f| > E3:
   add a neuron (c = x, σ = λ·d_min, w = e) or, when full and pruning is on, *replace* the least
   activated neuron by it;
4. otherwise gradient update, with σ-modification leakage γ, of every neuron with
   dᵢ ≤ max(radius, d_min) (radius 0: the nearest neuron only, which is EMRAN);
5. clip σ ∈ [1e-4, lim_σ], |w| ≤ lim_w, |c| ≤ lim_c after every change.

State of one network (all arrays, so a bank of networks is a stack of them):
``cT`` (n, N_max) centres, input-major (``cT[:, i]`` is neuron i's centre), ``sig`` (N_max,) widths σ
and ``isig`` (N_max,) = 1/(2σ²) kept beside them (the forward pass multiplies instead of dividing), ``w`` (N_max,) weights, ``count`` (1,) int64 N
and ``ef`` (1,) filtered error. Hyper-parameters are one float64 vector, indexed by the ``P_*``
constants below, so a kernel needs no Python objects.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# --- hyper-parameter vector layout -----------------------------------------------------------
P_E1 = 0  # error threshold E1 (scaled units)
P_E2MAX = 1  # distance threshold E2 at t = 0
P_E2MIN = 2  # distance threshold floor
P_E2GAMMA = 3  # decay of E2 per second
P_E3 = 4  # filtered-error threshold E3
P_POLE = 5  # pole p of the error filter
P_LAMBDA = 6  # overlap factor λ: new width σ = λ·d_min
P_RADIUS = 7  # update radius (0: nearest neuron only)
P_PRUNE = 8  # 1: replace the least activated neuron when full
P_ETA_W = 9  # learning rates η_w, η_σ, η_c
P_ETA_S = 10
P_ETA_C = 11
P_GAM_W = 12  # σ-modification leakage γ_w, γ_σ, γ_c
P_GAM_S = 13
P_GAM_C = 14
P_LIM_W = 15  # clipping limits
P_LIM_S = 16
P_LIM_C = 17
N_PARAMS = 18

SIGMA_MIN = 1e-4
PHI_CUTOFF = 40.0  # ‖x − c‖² / 2σ² above which φ is taken as 0 (φ < 5e-18)


@njit(cache=True, inline="always")
def neg_exp(q):
    """exp(−q) for 0 ≤ q ≤ 40 to within 3e-14 relative, in plain arithmetic that vectorises
    (the library exponential is a scalar call): exp(−q/128)¹²⁸, the inner exponential by its
    Taylor polynomial of degree 12 (remainder < 5e-17 on [0, 0.3125]), then squared 7 times."""
    y = q * (-1.0 / 128.0)
    p = 1.0 / 479001600.0
    p = p * y + 1.0 / 39916800.0
    p = p * y + 1.0 / 3628800.0
    p = p * y + 1.0 / 362880.0
    p = p * y + 1.0 / 40320.0
    p = p * y + 1.0 / 5040.0
    p = p * y + 1.0 / 720.0
    p = p * y + 1.0 / 120.0
    p = p * y + 1.0 / 24.0
    p = p * y + 1.0 / 6.0
    p = p * y + 0.5
    p = p * y + 1.0
    p = p * y + 1.0
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    return p


@njit(cache=True)
def rbf_forward(x, cT, isig, w, n_used, d2, phi):
    """ŷ_rbf(x) of the first ``n_used`` neurons; fills *squared* distances ``d2`` and activations
    ``phi``. Returns (ŷ_rbf, index of the nearest centre, its distance d_min, index of the least
    activated neuron — the largest ‖x − c‖² / 2σ², which orders like the smallest φ but stays
    exact where φ underflows or is cut off).

    Centres are stored input-major, ``cT[j, i]`` = coordinate j of neuron i, so the distance loop
    runs over contiguous neurons and vectorises; each d2[i] still sums its coordinates in order.
    """
    n_in = x.shape[0]
    for i in range(n_used):
        d2[i] = 0.0
    for j in range(n_in):
        xj = x[j]
        row = cT[j]
        for i in range(n_used):
            diff = xj - row[i]
            d2[i] += diff * diff
    # activations in a loop of their own with no reduction in it, so that it vectorises;
    # beyond q = 40 the activation is below 5e-18 and is taken as 0
    for i in range(n_used):
        q = d2[i] * isig[i]
        phi[i] = neg_exp(q) if q < PHI_CUTOFF else 0.0
    y = 0.0
    imin = 0
    d2min = np.inf
    ifar = 0
    qmax = -1.0
    for i in range(n_used):
        s = d2[i]
        y += w[i] * phi[i]
        q = s * isig[i]
        if q > qmax:
            qmax = q
            ifar = i
        if s < d2min:
            d2min = s
            imin = i
    return y, imin, math.sqrt(d2min), ifar


@njit(cache=True)
def _clip(v, lo, hi):
    return lo if v < lo else (hi if v > hi else v)


@njit(cache=True, inline="always")
def distance_threshold(P, t):
    """The growth test's distance threshold at learning time ``t`` [s], the reference's
    E2(t) = max(E2_max · γᵗ, E2_min). With E2_min = E2_max (the default, a constant E2 as the
    seed reports one per model) and γ ≤ 1 it is E2_max at every t, taken without the power."""
    if P[P_E2MAX] <= P[P_E2MIN] and P[P_E2GAMMA] <= 1.0:
        return P[P_E2MIN]
    return max(P[P_E2MAX] * P[P_E2GAMMA] ** t, P[P_E2MIN])


@njit(cache=True)
def emran_learn(x, e, t, cT, sig, isig, w, count, ef, P, d2, phi, dmin, imin, ifar):
    """One EMRAN learning step. ``d2``/``phi``/``dmin``/``imin``/``ifar`` must come from
    ``rbf_forward`` at this ``x``
    with the current state, and ``e = y − ŷ(x)``. Updates the state in place; returns the action:
    1 added, 2 replaced, 3 updated, 0 nothing (a non-finite ``e``, which is never learned).

    Long on purpose: the numba-compiled EMRAN update on the network's flat arrays, called at
    every learning sample.

    *Replaced* is the neuron of largest ‖x − c‖²/2σ² (``ifar``; on equal values the first),
    which is the reference's argmin φ wherever the reference's activations exp(−‖x − c‖²/2σ²)
    differ. Where several of them underflow to the same double (‖x − c‖²/2σ² ≳ 708, all but
    zero), the reference, by its strict ``<``, replaces the first of them; here the one farthest
    from x in that measure. Both are neurons that contribute nothing at x; this rule is kept
    (and documented in docs/scheme.md) so that every trained model behaves as before."""
    n_used = count[0]
    n_max = sig.shape[0]
    n_in = x.shape[0]
    if not math.isfinite(e):
        # never a non-finite error into the state: one would turn e_f, w and σ into NaN for
        # good (the callers mask such samples; this is the last line of defence)
        return 0
    ef[0] = P[P_POLE] * ef[0] + (1.0 - P[P_POLE]) * e
    e2 = distance_threshold(P, t)
    lim_c = P[P_LIM_C]
    grow = abs(e) > P[P_E1] and dmin > e2 and abs(ef[0]) > P[P_E3]
    if grow and (n_used < n_max or P[P_PRUNE] > 0.5):
        if n_used < n_max:
            k = n_used
            count[0] = n_used + 1
            action = 1
        else:
            # replace the neuron least activated at this x (found by the forward pass; where
            # the reference's activations tie on underflow, see the docstring)
            k = ifar
            action = 2
        for j in range(n_in):
            cT[j, k] = _clip(x[j], -lim_c, lim_c)
        sig[k] = _clip(P[P_LAMBDA] * dmin, SIGMA_MIN, P[P_LIM_S])
        isig[k] = 1.0 / (2.0 * sig[k] * sig[k])
        w[k] = _clip(e, -P[P_LIM_W], P[P_LIM_W])
        return action
    # d_i ≤ max(radius, d_min), compared on squares; the nearest neuron always qualifies
    reach2 = max(P[P_RADIUS] * P[P_RADIUS], d2[imin])
    eta_w = P[P_ETA_W]
    eta_s = P[P_ETA_S]
    eta_c = P[P_ETA_C]
    for i in range(n_used):
        if d2[i] > reach2:
            continue
        s = sig[i]
        wi = w[i]
        # σ first, then w, then c with the just-updated w and σ (as the reference code does)
        s_new = s + eta_s * wi * d2[i] * phi[i] / (s * s * s) * e - eta_s * P[P_GAM_S] * s
        s_new = _clip(s_new, SIGMA_MIN, P[P_LIM_S])
        sig[i] = s_new
        isig[i] = 1.0 / (2.0 * s_new * s_new)
        w_new = wi + eta_w * phi[i] * e - eta_w * P[P_GAM_W] * wi
        w_new = _clip(w_new, -P[P_LIM_W], P[P_LIM_W])
        w[i] = w_new
        if eta_c != 0.0:
            g = eta_c * w_new * phi[i] / (s_new * s_new) * e
            for j in range(n_in):
                cij = cT[j, i]
                cij = cij + g * (x[j] - cij) - eta_c * P[P_GAM_C] * cij
                cT[j, i] = _clip(cij, -lim_c, lim_c)
    return 3


@njit(cache=True, nogil=True)
def emran_pass(X, y_target, y_lin, t, learn, cT, sig, isig, w, count, ef, P):
    """Batch pass: for every row predict ŷ = y_lin + ŷ_rbf(X[k]) and learn where ``learn[k]``.

    One compiled loop over the whole array; sample for sample the same arithmetic as a stream of
    ``rbf_forward`` + ``emran_learn`` calls. Returns the predictions made *before* each update.
    """
    n = X.shape[0]
    n_max = sig.shape[0]
    d = np.empty(n_max)
    phi = np.empty(n_max)
    yhat = np.empty(n)
    for k in range(n):
        x = X[k]
        yr, imin, dmin, ifar = rbf_forward(x, cT, isig, w, count[0], d, phi)
        yh = y_lin[k] + yr
        yhat[k] = yh
        if learn[k] and not math.isnan(y_target[k]):
            emran_learn(x, y_target[k] - yh, t[k], cT, sig, isig, w, count, ef, P, d, phi, dmin, imin,
                        ifar)
    return yhat


@njit(cache=True, nogil=True)
def rbf_predict_batch(X, cT, isig, w, n_used):
    n = X.shape[0]
    n_max = isig.shape[0]
    d = np.empty(n_max)
    phi = np.empty(n_max)
    out = np.empty(n)
    for k in range(n):
        out[k] = rbf_forward(X[k], cT, isig, w, n_used, d, phi)[0]
    return out


def inverse_widths(sig: np.ndarray) -> np.ndarray:
    """1/(2σ²) of every neuron, the form the forward pass uses."""
    return 1.0 / (2.0 * sig * sig)

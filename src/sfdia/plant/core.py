"""The Wahlström–Eriksson mean-value model of a heavy-duty diesel with VGT and EGR (compiled).

J. Wahlström, L. Eriksson, "Modelling engines with a variable-geometry turbocharger and exhaust gas
recirculation by optimization of model parameters for capturing non-linear system dynamics",
Proc. IMechE Part D 225(7), 2011. Symbols are the paper's (and ``docs/plant.md``'s):

states   p_im, p_em [Pa], X_Oim, X_Oem [-], ω_t [rad/s]  (+ EGR/VGT actuator states)
inputs   n_e [rpm], u_δ [mg/cycle/cyl], ũ_egr, ũ_vgt [%] (actuator outputs), T_im [K]

    dp_im/dt  = R_a T_im (W_c + W_egr − W_ei) / V_im
    dp_em/dt  = R_e T_em (W_eo − W_t − W_egr) / V_em
    dX_Oim/dt = R_a T_im ((X_Oem − X_Oim) W_egr + (X_Oc − X_Oim) W_c) / (p_im V_im)
    dX_Oem/dt = R_e T_em (X_Oe − X_Oem) W_eo / (p_em V_em)
    dω_t/dt   = (P_t η_m − P_c) / (J_t ω_t)

:func:`we_eval` evaluates the right-hand side and every algebraic quantity (flows, temperatures,
torque) for one state; it is the single place the paper's equations live. Two departures, both
documented in ``docs/plant.md`` §1: the compressor inlet temperature is the inlet-air temperature
(ambient plus under-hood heating) instead of the constant T_amb, and the indicated work and exhaust
temperature take an injection-timing factor (the paper has no timing input; the factor is 1 at the
engine's nominal timing only in :func:`steady_state`, which reproduces the paper exactly).

:func:`steady_state` integrates the paper's model alone (T_im held, no actuator dynamics) with
explicit Euler at 1 ms, for the reference steady states of ``docs/plant.md``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sfdia.plant.params import idx

# parameter indices (compile-time constants in the compiled functions)
C_PA = idx("c_pa")
C_PE = idx("c_pe")
R_A = idx("R_a")
R_E = idx("R_e")
C_VA = idx("c_va")
GAMMA_A = idx("gamma_a")
GAMMA_E = idx("gamma_e")
GAMMA_C = idx("gamma_c")
V_IM = idx("V_im")
V_EM = idx("V_em")
R_CR = idx("r_c")
V_D = idx("V_d")
Q_HV = idx("q_HV")
AFS = idx("AFs")
N_CYL = idx("n_cyl")
T_W = idx("T_w")
D_PIPE = idx("d_pipe")
L_PIPE = idx("l_pipe")
N_PIPE = idx("n_pipe")
R_CMP = idx("R_c")
C_PSI2 = idx("c_psi2")
C_PHI2 = idx("c_phi2")
C_WPSI1 = idx("c_wpsi1")
C_WPSI2 = idx("c_wpsi2")
C_WPSI3 = idx("c_wpsi3")
C_WPHI1 = idx("c_wphi1")
C_WPHI2 = idx("c_wphi2")
C_WPHI3 = idx("c_wphi3")
Q_C11 = idx("Q_c11")
Q_C12 = idx("Q_c12")
Q_C22 = idx("Q_c22")
ETA_CMAX = idx("eta_cmax")
W_COPT = idx("w_copt")
PI_COPT = idx("pi_copt")
C_VOL1 = idx("c_vol1")
C_VOL2 = idx("c_vol2")
C_VOL3 = idx("c_vol3")
X_R_INIT = idx("x_r_Init")
ETA_SC = idx("eta_sc")
X_CV = idx("x_cv")
H_TOT = idx("h_tot")
ETA_IGCH = idx("eta_igch")
A_EGRMAX = idx("A_egrmax")
PI_EGROPT = idx("PI_egropt")
A_VGTMAX = idx("A_vgtmax")
R_T = idx("R_t")
BSR_OPT = idx("BSR_opt")
C_M1 = idx("c_m1")
C_M2 = idx("c_m2")
C_M3 = idx("c_m3")
K_T = idx("K_t")
C_F1 = idx("c_f1")
C_F2 = idx("c_f2")
C_VGT1 = idx("c_vgt1")
C_VGT2 = idx("c_vgt2")
J_T = idx("J_t")
C_EGR1 = idx("c_egr1")
C_EGR2 = idx("c_egr2")
C_EGR3 = idx("c_egr3")
ETA_TMMAX = idx("eta_tmmax")
X_OC = idx("X_Oc")
C_PI = idx("c_pi")
C_FR1 = idx("c_fr1")
C_FR2 = idx("c_fr2")
C_FR3 = idx("c_fr3")
T_IM_PAR = idx("T_im")
T_1_INIT = idx("T_1_Init")
T_AMB_PAR = idx("T_amb")
P_AMB_PAR = idx("p_amb")
TAU_EGR1 = idx("tau_egr1")
TAU_EGR2 = idx("tau_egr2")
K_EGR = idx("K_egr")
TAU_VGT = idx("tau_vgt")
TAU_DEGR = idx("tau_degr")
TAU_DVGT = idx("tau_dvgt")

# outputs of we_eval (indices into its `out` array)
O_DPIM, O_DPEM, O_DXOIM, O_DXOEM, O_DWT = 0, 1, 2, 3, 4
O_WC, O_WEGR, O_WEI, O_WF, O_WT, O_WEO = 5, 6, 7, 8, 9, 10
O_TC, O_TEM, O_ME, O_LAMBDA, O_XOE, O_PC, O_PT = 11, 12, 13, 14, 15, 16, 17
O_ETAC, O_WFRIC = 18, 19
N_OUT = 20

#: floors keeping the explicit integration inside the model's domain (the paper's saturations)
P_FLOOR = 2.0e4
WT_FLOOR = 200.0


@njit(cache=True)
def friction_work(P: np.ndarray, n_e: float) -> float:
    """W_fric = V_d 1e5 (c_fr1 r² + c_fr2 r + c_fr3), r = n_e/1000 [J per cycle]."""
    r = n_e * 1e-3
    return P[V_D] * 1e5 * (P[C_FR1] * r * r + P[C_FR2] * r + P[C_FR3])


@njit(cache=True)
def egr_area_factor(P: np.ndarray, u_egr: float) -> float:
    """A_egr / A_egrmax for valve position u_egr [%] (paper's parabola, clipped at its vertex)."""
    u_top = -P[C_EGR2] / (2.0 * P[C_EGR1])
    u = min(u_egr, u_top)
    return max(0.0, P[C_EGR1] * u * u + P[C_EGR2] * u + P[C_EGR3])


@njit(cache=True)
def we_eval(
    P: np.ndarray,
    p_im: float, p_em: float, x_oim: float, x_oem: float, w_t: float,
    n_e: float, u_d: float, u_egr: float, u_vgt: float,
    t_im: float, t_in: float, p_amb: float, t_1: float,
    eta_theta: float, te_factor: float,
    out: np.ndarray,
) -> None:
    """Right-hand side of the five core states and the algebraic quantities, into ``out``.

    Long on purpose: the numba-compiled right-hand side of the engine model, evaluated at every
    internal step on flat arrays.

    ``t_in`` is the compressor inlet temperature, ``t_1`` the cylinder charge temperature at inlet
    valve closing (the paper's T_1), ``eta_theta`` multiplies the indicated work and ``te_factor``
    the Seiliger exhaust temperature (both 1 in the paper).
    """
    p_im = max(p_im, P_FLOOR)
    p_em = max(p_em, P_FLOOR)
    w_t = max(w_t, WT_FLOOR)
    ga = P[GAMMA_A]
    ge = P[GAMMA_E]
    rc = P[R_CR]
    # --- cylinder: air flow, fuel, oxygen ---
    eta_vol = P[C_VOL1] * math.sqrt(p_im) + P[C_VOL2] * math.sqrt(max(n_e, 0.0)) + P[C_VOL3]
    w_ei = eta_vol * p_im * n_e * P[V_D] / (120.0 * P[R_A] * t_im)
    w_f = 1e-6 * u_d * n_e * P[N_CYL] / 120.0
    w_eo = w_f + w_ei
    if w_f > 1e-12:
        lam = w_ei * x_oim / (w_f * P[AFS] * P[X_OC])
    else:
        lam = 100.0
    x_oe = (w_ei * x_oim - w_f * P[AFS] * P[X_OC]) / max(w_eo, 1e-9)
    x_oe = max(x_oe, 0.0)
    # --- torque ---
    w_ig = (
        P[ETA_IGCH] * eta_theta * min(1.0, lam) * (1.0 - rc ** (1.0 - P[GAMMA_C]))
        * u_d * 1e-6 * P[Q_HV] * P[N_CYL]
    )
    w_p = P[V_D] * (p_em - p_im)
    w_fric = friction_work(P, n_e)
    m_e = (w_ig - w_p - w_fric) / (4.0 * math.pi)
    # --- exhaust temperature: one pass of the Seiliger cycle with residual gas ---
    x_r = P[X_R_INIT]
    q_in = w_f * P[Q_HV] * (1.0 - x_r) / max(w_eo, 1e-9)
    pi_e = p_em / p_im
    rc_g = rc ** (ga - 1.0)
    x_cv = P[X_CV]
    x_p = 1.0 + q_in * x_cv / (P[C_VA] * t_1 * rc_g)
    t_e = (
        P[ETA_SC] * pi_e ** (1.0 - 1.0 / ga) * rc ** (1.0 - ga) * x_p ** (1.0 / ga - 1.0)
        * (q_in * ((1.0 - x_cv) / P[C_PA] + x_cv / P[C_VA]) + t_1 * rc_g)
    )
    t_e = min(1500.0, t_e * te_factor)
    tw = P[T_W]
    t_em = tw + (t_e - tw) * math.exp(
        -P[H_TOT] * math.pi * P[D_PIPE] * P[L_PIPE] * P[N_PIPE] / (max(w_eo, 1e-6) * P[C_PE])
    )
    # --- compressor ---
    pi_c = max(p_im / p_amb, 1.0)
    pr_a = pi_c ** (1.0 - 1.0 / ga) - 1.0
    rcmp = P[R_CMP]
    psi_c = 2.0 * P[C_PA] * t_in * pr_a / (rcmp * rcmp * w_t * w_t)
    c_psi1 = max(0.0, P[C_WPSI1] * w_t * w_t + P[C_WPSI2] * w_t + P[C_WPSI3])
    c_phi1 = max(0.1, P[C_WPHI1] * w_t * w_t + P[C_WPHI2] * w_t + P[C_WPHI3])
    dpsi = psi_c - P[C_PSI2]
    phi_c = max(0.0, P[C_PHI2] + math.sqrt(max(0.0, 1.0 - c_psi1 * dpsi * dpsi) / c_phi1))
    w_c = p_amb * math.pi * rcmp ** 3 * w_t * phi_c / (P[R_A] * t_in)
    chi1 = w_c - P[W_COPT]
    chi2 = (pi_c - 1.0) ** P[C_PI] - P[PI_COPT]
    eta_c = P[ETA_CMAX] - (P[Q_C11] * chi1 * chi1 + 2.0 * P[Q_C12] * chi1 * chi2
                           + P[Q_C22] * chi2 * chi2)
    eta_c = max(eta_c, 0.2)
    t_c = t_in + t_in * pr_a / eta_c
    p_c = w_c * P[C_PA] * (t_c - t_in)
    # --- turbine ---
    pi_t = min(p_amb / p_em, 0.9999)
    pr_e = 1.0 - pi_t ** (1.0 - 1.0 / ge)
    bsr = P[R_T] * w_t / math.sqrt(2.0 * P[C_PE] * t_em * pr_e)
    c_m = P[C_M1] * max(0.0, w_t - P[C_M2]) ** P[C_M3]
    eta_tm = P[ETA_TMMAX] - c_m * (bsr - P[BSR_OPT]) ** 2
    eta_tm = min(max(eta_tm, 0.2), 1.0)
    a = (u_vgt - P[C_VGT2]) / P[C_VGT1]
    f_vgt = max(0.0, P[C_F2] + P[C_F1] * math.sqrt(max(0.0, 1.0 - a * a)))
    w_tf = (
        P[A_VGTMAX] * p_em * math.sqrt(max(0.0, 1.0 - pi_t ** P[K_T])) * f_vgt
        / math.sqrt(t_em * P[R_E])
    )
    p_t = w_tf * P[C_PE] * t_em * pr_e * eta_tm
    # --- EGR valve ---
    pe_opt = P[PI_EGROPT]
    pi_egr = min(max(p_im / p_em, pe_opt), 1.0)
    b = (1.0 - pi_egr) / (1.0 - pe_opt) - 1.0
    psi_egr = 1.0 - b * b
    w_egr = P[A_EGRMAX] * egr_area_factor(P, u_egr) * p_em * psi_egr / math.sqrt(t_em * P[R_E])
    # --- state derivatives ---
    out[O_DPIM] = P[R_A] * t_im * (w_c + w_egr - w_ei) / P[V_IM]
    out[O_DPEM] = P[R_E] * t_em * (w_eo - w_tf - w_egr) / P[V_EM]
    out[O_DXOIM] = P[R_A] * t_im * ((x_oem - x_oim) * w_egr + (P[X_OC] - x_oim) * w_c) / (
        p_im * P[V_IM]
    )
    out[O_DXOEM] = P[R_E] * t_em * (x_oe - x_oem) * w_eo / (p_em * P[V_EM])
    out[O_DWT] = (p_t - p_c) / (P[J_T] * w_t)
    out[O_WC] = w_c
    out[O_WEGR] = w_egr
    out[O_WEI] = w_ei
    out[O_WF] = w_f
    out[O_WT] = w_tf
    out[O_WEO] = w_eo
    out[O_TC] = t_c
    out[O_TEM] = t_em
    out[O_ME] = m_e
    out[O_LAMBDA] = lam
    out[O_XOE] = x_oe
    out[O_PC] = p_c
    out[O_PT] = p_t
    out[O_ETAC] = eta_c
    out[O_WFRIC] = w_fric


@njit(cache=True)
def _steady_state(
    P: np.ndarray, n_e: float, u_d: float, u_egr: float, u_vgt: float, t_end: float, dt: float
) -> np.ndarray:
    out = np.zeros(N_OUT)
    p_amb = P[P_AMB_PAR]
    t_amb = P[T_AMB_PAR]
    t_im = P[T_IM_PAR]
    t_1 = P[T_1_INIT]
    p_im = p_amb
    p_em = p_amb
    x_oim = P[X_OC]
    x_oem = P[X_OC]
    w_t = 2000.0
    n = int(round(t_end / dt))  # noqa: RUF046
    for _ in range(n):
        we_eval(P, p_im, p_em, x_oim, x_oem, w_t, n_e, u_d, u_egr, u_vgt,
                t_im, t_amb, p_amb, t_1, 1.0, 1.0, out)
        p_im = max(p_im + dt * out[O_DPIM], P_FLOOR)
        p_em = max(p_em + dt * out[O_DPEM], P_FLOOR)
        x_oim = min(max(x_oim + dt * out[O_DXOIM], 0.0), P[X_OC])
        x_oem = min(max(x_oem + dt * out[O_DXOEM], 0.0), P[X_OC])
        w_t = max(w_t + dt * out[O_DWT], WT_FLOOR)
    we_eval(P, p_im, p_em, x_oim, x_oem, w_t, n_e, u_d, u_egr, u_vgt,
            t_im, t_amb, p_amb, t_1, 1.0, 1.0, out)
    res = np.empty(6 + N_OUT)
    res[0] = p_im
    res[1] = p_em
    res[2] = x_oim
    res[3] = x_oem
    res[4] = w_t
    res[5] = out[O_ME]
    res[6:] = out
    return res


def steady_state(
    n_e: float, u_delta: float, u_egr: float, u_vgt: float,
    params: np.ndarray | None = None, t_end: float = 40.0, dt: float = 1e-3,
) -> dict[str, float]:
    """Settle the paper's model at fixed inputs (T_im held at its parameter, no actuator dynamics).

    Returns p_im, p_em [Pa], X_Oim, X_Oem [-], omega_t [rad/s], M_e [Nm] and the main flows.
    """
    from sfdia.plant.params import default_parameters, to_vector

    P = params if params is not None else to_vector(default_parameters())
    r = _steady_state(P, float(n_e), float(u_delta), float(u_egr), float(u_vgt), t_end, dt)
    o = r[6:]
    return {
        "p_im": r[0], "p_em": r[1], "X_Oim": r[2], "X_Oem": r[3], "omega_t": r[4], "M_e": r[5],
        "W_c": o[O_WC], "W_egr": o[O_WEGR], "W_ei": o[O_WEI], "W_f": o[O_WF], "T_em": o[O_TEM],
        "lambda_O": o[O_LAMBDA], "T_c": o[O_TC], "eta_c": o[O_ETAC],
    }

"""This project's add-ons to the Wahlström–Eriksson core (compiled): thermal and fluid circuits.

The paper holds T_im constant and has no coolant, oil or fuel circuits; the seed's sensors need them.
Each is a small first-order model with named parameters (``params.ADDON_DEFAULTS``, documented in
``docs/plant.md`` §2), coupled so that the channels carry real information about each other:

* **boost temperature** BT = T_im: compressor outlet T_c → charge-air cooler
  T_cac = T_c − ε_cac (T_c − T_amb) → mixed with cooled EGR (EGR-cooler outlet
  T_egr = T_em − ε_egrc (T_em − T_cool)) by heat capacity flow, first-order lag τ_im; fed back into
  the core model as its T_im;
* **coolant** T_cool: C_cool dT/dt = f_cool·P_fuel + (1 − f_fric_oil)·P_fric + Q_egrc + Q_oc − Q_rad
  − UA_loss (T_cool − T_amb); the radiator flow follows a thermostat wax element (opening from
  T_th_open to T_th_full, lag τ_wax, bypass leak) and a viscous fan (from T_fan_on over dT_fan);
  radiator conductance scales with engine speed (belt-driven pump and fan);
* **oil** T_oil: C_oil dT/dt = f_oil·P_fuel + f_fric_oil·P_fric − Q_oc, Q_oc = UA_oc (T_oil − T_cool)
  (the liquid-to-liquid oil cooler couples OT and CT, seed §3.5);
* **oil pressure** (gauge): crank-driven pump, (op_c0 + op_c1·n)·(μ(T_oil)/μ(op_T_ref))^op_visc_exp,
  μ ratio = exp(op_visc_b (op_T_ref − T_oil)) capped, relief valve op_relief;
* **fuel supply pressure** (gauge): gear pump with regulator, fp_c0 + fp_c1·n − fp_cf·W_f[g/s],
  relief fp_relief, first-order lag τ_fp;
* **inlet-air temperature** AT = T_amb + ΔT_uh: under-hood heating towards
  k_uh (T_cool − T_amb) / (1 + W_c / w_uh) with lag τ_uh (more air flow, less heating); AT is the
  compressor inlet temperature of the core;
* **dynamometer**: engine speed follows the cycle's speed demand with lag τ_dyn;
* **injection timing effect**: MBT timing from the calibration map evaluated at the true speed, load,
  boost and coolant temperature; indicated efficiency (1 − k_θ Δ²)/(1 − k_θ θ_margin²) for
  Δ = θ − θ_MBT (1 at nominal timing θ_MBT − θ_margin, so the paper's η_igch holds there) and
  Seiliger exhaust temperature × (1 + k_te_ret · retard).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sfdia.plant.ems import E_TH0, E_THL, E_THN
from sfdia.plant.params import idx

EPS_CAC = idx("eps_cac")
TAU_IM = idx("tau_im")
EPS_EGRC = idx("eps_egrc")
C_COOL = idx("C_cool")
F_COOL = idx("f_cool")
UA_RAD = idx("UA_rad")
UA_FAN = idx("UA_fan")
UA_LOSS = idx("UA_loss")
T_TH_OPEN = idx("T_th_open")
T_TH_FULL = idx("T_th_full")
TH_LEAK = idx("th_leak")
TAU_WAX = idx("tau_wax")
T_FAN_ON = idx("T_fan_on")
DT_FAN = idx("dT_fan")
C_OIL = idx("C_oil")
F_OIL = idx("f_oil")
F_FRIC_OIL = idx("f_fric_oil")
UA_OC = idx("UA_oc")
OP_C0 = idx("op_c0")
OP_C1 = idx("op_c1")
OP_VISC_B = idx("op_visc_b")
OP_VISC_EXP = idx("op_visc_exp")
OP_VISC_MAX = idx("op_visc_max")
OP_RELIEF = idx("op_relief")
OP_T_REF = idx("op_T_ref")
FP_C0 = idx("fp_c0")
FP_C1 = idx("fp_c1")
FP_CF = idx("fp_cf")
FP_RELIEF = idx("fp_relief")
TAU_FP = idx("tau_fp")
K_UH = idx("k_uh")
W_UH = idx("w_uh")
TAU_UH = idx("tau_uh")
TAU_DYN = idx("tau_dyn")
K_THETA = idx("k_theta")
THETA_MARGIN = idx("theta_margin")
K_TE_RET = idx("k_te_ret")
THETA_BP = idx("theta_bp")
THETA_CT = idx("theta_ct")
C_PA_ = idx("c_pa")
C_PE_ = idx("c_pe")

#: radiator/fan speed scaling: conductance × clip(RAD_S0 + RAD_S1 n/1500, RAD_S0, RAD_SMAX)
RAD_S0 = 0.4
RAD_S1 = 0.6
RAD_SMAX = 1.3
#: oil sump / pan loss to ambient [W/K]
UA_OIL_LOSS = 15.0


@njit(cache=True)
def oil_pressure(P: np.ndarray, n_e: float, t_oil: float) -> float:
    """Gauge oil pressure [kPa] from speed and oil temperature (viscosity), relief-capped."""
    ratio = math.exp(min(P[OP_VISC_B] * (P[OP_T_REF] - t_oil), 10.0))
    f = min(ratio ** P[OP_VISC_EXP], P[OP_VISC_MAX])
    return min(P[OP_RELIEF], max(0.0, (P[OP_C0] + P[OP_C1] * max(n_e, 0.0)) * f))


@njit(cache=True)
def fuel_pressure_target(P: np.ndarray, n_e: float, w_f: float) -> float:
    """Static gauge fuel supply pressure [kPa] from speed and fuel flow [kg/s]."""
    fp = P[FP_C0] + P[FP_C1] * max(n_e, 0.0) - P[FP_CF] * 1e3 * w_f
    return min(max(fp, 0.0), P[FP_RELIEF])


@njit(cache=True)
def mbt_timing(P: np.ndarray, E: np.ndarray, n_e: float, load: float, p_im_kpa: float,
               t_cool_c: float) -> float:
    """The engine's best-torque timing [deg BTDC] at the true operating point."""
    return (
        E[E_TH0] + E[E_THL] * load + E[E_THN] * (n_e - 500.0) / 1500.0
        - P[THETA_BP] * (p_im_kpa - 100.0) + P[THETA_CT] * max(0.0, 80.0 - t_cool_c)
        + P[THETA_MARGIN]
    )


@njit(cache=True)
def timing_effect(P: np.ndarray, theta: float, theta_mbt: float, out2: np.ndarray) -> None:
    """out2[0] = indicated-efficiency factor, out2[1] = exhaust temperature factor, out2[2] = retard
    from nominal timing [deg] (positive = later than the engine's calibrated timing)."""
    d = theta - theta_mbt
    m = P[THETA_MARGIN]
    out2[0] = max(0.5, (1.0 - P[K_THETA] * d * d) / (1.0 - P[K_THETA] * m * m))
    retard = (theta_mbt - m) - theta
    out2[1] = max(0.8, 1.0 + P[K_TE_RET] * retard)
    out2[2] = retard


@njit(cache=True)
def intake_temperature_target(
    P: np.ndarray, t_c: float, t_amb: float, w_c: float, w_egr: float, t_em: float, t_cool: float
) -> float:
    """T_im towards which the intake manifold temperature relaxes: CAC outlet mixed with EGR."""
    t_cac = t_c - P[EPS_CAC] * (t_c - t_amb)
    t_egr = t_em - P[EPS_EGRC] * (t_em - t_cool)
    ha = max(w_c, 1e-6) * P[C_PA_]
    he = max(w_egr, 0.0) * P[C_PE_]
    return (ha * t_cac + he * t_egr) / (ha + he)


@njit(cache=True)
def thermal_rates(
    P: np.ndarray, n_e: float, t_cool: float, t_oil: float, s_wax: float, t_amb: float,
    p_fuel: float, p_fric: float, w_egr: float, t_em: float, out4: np.ndarray,
) -> None:
    """dT_cool/dt, dT_oil/dt, ds_wax/dt and the EGR-cooler duty [W] into out4."""
    q_egrc = max(w_egr, 0.0) * P[C_PE_] * P[EPS_EGRC] * max(t_em - t_cool, 0.0)
    q_oc = P[UA_OC] * (t_oil - t_cool)
    s_target = min(max((t_cool - P[T_TH_OPEN]) / (P[T_TH_FULL] - P[T_TH_OPEN]), 0.0), 1.0)
    flow = P[TH_LEAK] + (1.0 - P[TH_LEAK]) * s_wax
    fan = min(max((t_cool - P[T_FAN_ON]) / P[DT_FAN], 0.0), 1.0)
    spd = min(max(RAD_S0 + RAD_S1 * n_e / 1500.0, RAD_S0), RAD_SMAX)
    q_rad = flow * (P[UA_RAD] + fan * P[UA_FAN]) * spd * (t_cool - t_amb)
    q_in_cool = P[F_COOL] * p_fuel + (1.0 - P[F_FRIC_OIL]) * p_fric + q_egrc + q_oc
    out4[0] = (q_in_cool - q_rad - P[UA_LOSS] * (t_cool - t_amb)) / P[C_COOL]
    out4[1] = (P[F_OIL] * p_fuel + P[F_FRIC_OIL] * p_fric - q_oc
               - UA_OIL_LOSS * (t_oil - t_amb)) / P[C_OIL]
    out4[2] = (s_target - s_wax) / P[TAU_WAX]
    out4[3] = q_egrc


@njit(cache=True)
def underhood_target(P: np.ndarray, t_cool: float, t_amb: float, w_c: float) -> float:
    """ΔT_uh [K] towards which the inlet air heats under the hood."""
    return P[K_UH] * max(t_cool - t_amb, 0.0) / (1.0 + max(w_c, 0.0) / P[W_UH])

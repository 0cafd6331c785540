"""The compiled integration loop: engine core + add-ons + actuators + EMS + sensors + proxies.

One call of :func:`run_samples` advances the whole plant over one or many output samples with
explicit Euler at the internal step ``dt`` (1 ms by default; the manifolds' time constants are
10–50 ms). At each output sample k it first records the sensor readings and true values at t_k,
then integrates the output period [t_k, t_k + 1/rate) with the EMS reading a view held over the
period (closed loop: the view passed in; open loop: the readings just taken), and records the
period means of torque, power, fuel and emission proxies (so cycle integrals from the table are
exact) and the actuator commands at the end of the period.

The EMS and the test cell's torque controller tick every ``ems_dt`` (10 ms). EGR and VGT commands
pass through the paper's actuator models: transport delays (ring buffer of commands), the EGR
valve's two-time-constant overshoot and the VGT's first-order lag.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sfdia.plant import addons as A
from sfdia.plant import core as K
from sfdia.plant import ems as M
from sfdia.plant.emissions import proxies
from sfdia.plant.sensors import read_sensors

# ---- plant state vector x ----
X_PIM, X_PEM, X_XOIM, X_XOEM, X_WT = 0, 1, 2, 3, 4
X_EGR1, X_EGR2, X_VGT = 5, 6, 7
X_TIM, X_TCOOL, X_TOIL, X_WAX, X_DTUH, X_NE, X_FP = 8, 9, 10, 11, 12, 13, 14
X_MLAST = 15          # torque M_e of the last step [Nm] (the load cell reads it)
X_LAG = 16            # 9 lagged true sensor values (the sensors' own first-order lag)
N_X = X_LAG + 9

RING = 512            # actuator delay ring buffer length (steps)

# ---- record layout (columns of `rec`) ----
#: name, unit (sensor columns are filled by the simulator's naming)
REC_EXTRA: tuple[tuple[str, str], ...] = (
    ("speed_demand_rpm", "rpm"),
    ("torque_demand_nm", "Nm"),
    ("motoring", "-"),
    ("torque_request_nm", "Nm"),
    ("torque_nm", "Nm"),
    ("power_kw", "kW"),
    ("fuel_gps", "g/s"),
    ("nox_gps", "g/s"),
    ("co_gps", "g/s"),
    ("hc_gps", "g/s"),
    ("co2_gps", "g/s"),
    ("u_delta_mg", "mg/cycle/cyl"),
    ("u_egr_pct", "%"),
    ("u_vgt_pct", "%"),
    ("soi_deg", "deg BTDC"),
    ("egr_valve_pct", "%"),
    ("vgt_pos_pct", "%"),
    ("bp_setpoint_kpa", "kPa"),
    ("derate", "-"),
    ("fuel_limited", "-"),
    ("lambda_o", "-"),
    ("x_oim", "-"),
    ("egr_fraction", "-"),
    ("p_em_kpa", "kPa"),
    ("t_em_c", "degC"),
    ("w_air_kgps", "kg/s"),
    ("w_egr_kgps", "kg/s"),
    ("timing_retard_deg", "deg"),
    ("thermostat_open", "-"),
    ("ambient_c", "degC"),
    ("ambient_kpa", "kPa"),
)
R_MEAS = 0
R_TRUE = 9
R_X = 18
N_REC = R_X + len(REC_EXTRA)
(RX_NDEM, RX_MDEM, RX_MOT, RX_MREQ, RX_M, RX_PW, RX_WF, RX_NOX, RX_CO, RX_HC, RX_CO2, RX_UD,
 RX_UEGR, RX_UVGT, RX_SOI, RX_EGRV, RX_VGTP, RX_BPSP, RX_DER, RX_LIM, RX_LAM, RX_XOIM, RX_XEGR,
 RX_PEM, RX_TEM, RX_WC, RX_WEGR, RX_RET, RX_WAX, RX_TA, RX_PA) = range(R_X, N_REC)


@njit(cache=True)
def _interp(tc0: float, dtc: float, arr: np.ndarray, t: float) -> float:
    u = (t - tc0) / dtc
    if u <= 0.0:
        return arr[0]
    i = int(u)
    if i >= arr.size - 1:
        return arr[arr.size - 1]
    f = u - i
    return arr[i] * (1.0 - f) + arr[i + 1] * f


@njit(cache=True)
def _nearest(tc0: float, dtc: float, arr: np.ndarray, t: float) -> float:
    i = int(math.floor((t - tc0) / dtc + 0.5))  # noqa: RUF046
    i = min(max(i, 0), arr.size - 1)
    return arr[i]


@njit(cache=True)
def true_sensors(P: np.ndarray, x: np.ndarray, t_amb: float, out: np.ndarray) -> None:
    """True (noise-, lag- and fault-free) values of the nine channels, hdde9 units."""
    out[0] = t_amb + x[X_DTUH] - 273.15
    out[1] = x[X_PIM] * 1e-3
    out[2] = A.oil_pressure(P, x[X_NE], x[X_TOIL])
    out[3] = x[X_TOIL] - 273.15
    out[4] = x[X_TCOOL] - 273.15
    out[5] = x[X_FP]
    out[6] = x[X_TIM] - 273.15
    out[7] = x[X_NE]
    out[8] = x[X_WT] / (2.0 * math.pi)


@njit(cache=True)
def soak_reset(P: np.ndarray, x: np.ndarray, t_amb: float) -> None:
    """A long soak (engine off, cooled down to ambient): thermal states and sensors at ambient."""
    cool_down(P, x, t_amb, 0.0)


@njit(cache=True)
def cool_down(P: np.ndarray, x: np.ndarray, t_amb: float, frac: float) -> None:
    """A stop (engine off): every thermal state's excess over ambient shrinks to ``frac`` of
    itself (0: soaked at ambient, 1: as it was), the sensors' lags with them; the thermostat
    closes once the coolant is below its opening temperature."""
    x[X_TCOOL] = t_amb + frac * (x[X_TCOOL] - t_amb)
    x[X_TOIL] = t_amb + frac * (x[X_TOIL] - t_amb)
    x[X_TIM] = t_amb + frac * (x[X_TIM] - t_amb)
    x[X_DTUH] = frac * x[X_DTUH]
    if frac <= 0.0 or x[X_TCOOL] < P[A.T_TH_OPEN]:
        x[X_WAX] = 0.0
    tr = np.empty(9)
    true_sensors(P, x, t_amb, tr)
    for i in (0, 3, 4, 6):
        x[X_LAG + i] = tr[i]


@njit(cache=True)
def run_samples(
    k0: int, k1: int, t_out0: float, period: float, n_sub: int,
    x: np.ndarray, c: np.ndarray, ring_egr: np.ndarray, ring_vgt: np.ndarray,
    P: np.ndarray, E: np.ndarray,
    tc0: float, dtc: float, cyc_n: np.ndarray, cyc_m: np.ndarray, cyc_mot: np.ndarray,
    cyc_ta: np.ndarray, cyc_pa: np.ndarray, soak: np.ndarray,
    views: np.ndarray, use_views: bool,
    noise: np.ndarray, offsets: np.ndarray, lag_a: np.ndarray, res: np.ndarray, quantise: bool,
    rec: np.ndarray,
) -> None:
    """Advance samples k0..k1-1 (times t_out0 + k·period), recording row k of ``rec`` each.

    Long on purpose: the plant's numba-compiled integration loop over flat arrays (one call per
    run; docs/benchmarks.md).

    ``views`` row (k − k0) is the EMS view for sample k when ``use_views``; otherwise the EMS
    reads the readings of sample k. ``noise`` row k is sample k's measurement noise.
    """
    dt = period / n_sub
    ems_dt = E[M.E_DT]
    ems_every = max(1, int(round(ems_dt / dt)))  # noqa: RUF046
    nd_egr = min(RING - 1, int(round(P[K.TAU_DEGR] / dt)))  # noqa: RUF046
    nd_vgt = min(RING - 1, int(round(P[K.TAU_DVGT] / dt)))  # noqa: RUF046
    a_e1 = math.exp(-dt / P[K.TAU_EGR1])
    a_e2 = math.exp(-dt / P[K.TAU_EGR2])
    a_v = math.exp(-dt / P[K.TAU_VGT])
    a_im = math.exp(-dt / P[A.TAU_IM])
    a_uh = math.exp(-dt / P[A.TAU_UH])
    a_dyn = math.exp(-dt / P[A.TAU_DYN])
    a_fp = math.exp(-dt / P[A.TAU_FP])
    k_egr = P[K.K_EGR]
    t_im_par = P[K.T_IM_PAR]
    t1_init = P[K.T_1_INIT]
    u_ref = E[M.E_UREF]
    wo = np.zeros(K.N_OUT)
    th = np.zeros(3)
    tr = np.zeros(9)
    y = np.zeros(9)
    em = np.zeros(4)
    q4 = np.zeros(4)
    v = np.zeros(9)
    for k in range(k0, k1):
        t_k = t_out0 + k * period
        t_amb = _interp(tc0, dtc, cyc_ta, t_k)
        if soak[k]:
            soak_reset(P, x, t_amb)
        # readings and true values at t_k
        read_sensors(x[X_LAG:X_LAG + 9], offsets, noise[k], res, quantise, y)
        true_sensors(P, x, t_amb, tr)
        for i in range(9):
            rec[k, R_MEAS + i] = y[i]
            rec[k, R_TRUE + i] = tr[i]
            v[i] = views[k - k0, i] if use_views else y[i]
        s_m = 0.0
        s_wf = 0.0
        s_nox = 0.0
        s_co = 0.0
        s_hc = 0.0
        s_co2 = 0.0
        s_lam = 0.0
        s_wc = 0.0
        s_wegr = 0.0
        s_ret = 0.0
        s_pw = 0.0
        n_dem = 0.0
        m_dem = 0.0
        mot = False
        p_amb = _interp(tc0, dtc, cyc_pa, t_k)
        for j in range(n_sub):
            t = t_k + j * dt
            step = int(c[M.C_STEP])
            n_dem = _interp(tc0, dtc, cyc_n, t)
            if step % ems_every == 0:
                m_dem = _interp(tc0, dtc, cyc_m, t)
                mot = _nearest(tc0, dtc, cyc_mot, t) > 0.5
                t_amb = _interp(tc0, dtc, cyc_ta, t)
                p_amb = _interp(tc0, dtc, cyc_pa, t)
                M.test_cell_update(E, c, m_dem, mot, x[X_MLAST], ems_dt)
                M.ems_update(E, c, v, mot, ems_dt)
            c[M.C_STEP] = step + 1
            # actuator transport delays
            r = int(c[M.C_RING])
            ring_egr[r] = c[M.C_UEGR]
            ring_vgt[r] = c[M.C_UVGT]
            ue_d = ring_egr[(r - nd_egr) % RING]
            uv_d = ring_vgt[(r - nd_vgt) % RING]
            c[M.C_RING] = (r + 1) % RING
            x[X_EGR1] = ue_d + (x[X_EGR1] - ue_d) * a_e1
            x[X_EGR2] = ue_d + (x[X_EGR2] - ue_d) * a_e2
            x[X_VGT] = uv_d + (x[X_VGT] - uv_d) * a_v
            u_egr = k_egr * x[X_EGR1] - (k_egr - 1.0) * x[X_EGR2]
            u_d = c[M.C_UD]
            n_e = x[X_NE]
            t_im = x[X_TIM]
            t_in = t_amb + x[X_DTUH]
            t_1 = t1_init + (t_im - t_im_par)
            t_cool = x[X_TCOOL]
            mbt = A.mbt_timing(P, E, n_e, u_d / u_ref, x[X_PIM] * 1e-3, t_cool - 273.15)
            A.timing_effect(P, c[M.C_THETA], mbt, th)
            K.we_eval(P, x[X_PIM], x[X_PEM], x[X_XOIM], x[X_XOEM], x[X_WT], n_e, u_d, u_egr,
                      x[X_VGT], t_im, t_in, p_amb, t_1, th[0], th[1], wo)
            w_f = wo[K.O_WF]
            w_c = wo[K.O_WC]
            w_egr = wo[K.O_WEGR]
            t_em = wo[K.O_TEM]
            m_e = wo[K.O_ME]
            omega_e = n_e * math.pi / 30.0
            p_fric = wo[K.O_WFRIC] * n_e / 120.0
            A.thermal_rates(P, n_e, t_cool, x[X_TOIL], x[X_WAX], t_amb, w_f * P[K.Q_HV], p_fric,
                            w_egr, t_em, q4)
            proxies(P, w_f, wo[K.O_LAMBDA], x[X_XOIM], t_im, th[2], t_cool, em)
            # --- Euler / exact first-order updates ---
            x[X_PIM] = max(x[X_PIM] + dt * wo[K.O_DPIM], K.P_FLOOR)
            x[X_PEM] = max(x[X_PEM] + dt * wo[K.O_DPEM], K.P_FLOOR)
            x[X_XOIM] = min(max(x[X_XOIM] + dt * wo[K.O_DXOIM], 0.0), P[K.X_OC])
            x[X_XOEM] = min(max(x[X_XOEM] + dt * wo[K.O_DXOEM], 0.0), P[K.X_OC])
            x[X_WT] = max(x[X_WT] + dt * wo[K.O_DWT], K.WT_FLOOR)
            t_im_tgt = A.intake_temperature_target(P, wo[K.O_TC], t_amb, w_c, w_egr, t_em, t_cool)
            x[X_TIM] = t_im_tgt + (x[X_TIM] - t_im_tgt) * a_im
            x[X_TCOOL] += dt * q4[0]
            x[X_TOIL] += dt * q4[1]
            x[X_WAX] = min(max(x[X_WAX] + dt * q4[2], 0.0), 1.0)
            uh = A.underhood_target(P, t_cool, t_amb, w_c)
            x[X_DTUH] = uh + (x[X_DTUH] - uh) * a_uh
            x[X_NE] = n_dem + (x[X_NE] - n_dem) * a_dyn
            fpt = A.fuel_pressure_target(P, n_e, w_f)
            x[X_FP] = fpt + (x[X_FP] - fpt) * a_fp
            x[X_MLAST] = m_e
            true_sensors(P, x, t_amb, tr)
            for i in range(9):
                x[X_LAG + i] = tr[i] + (x[X_LAG + i] - tr[i]) * lag_a[i]
            # period sums
            s_m += m_e
            s_pw += m_e * omega_e
            s_wf += w_f
            s_nox += em[0]
            s_co += em[1]
            s_hc += em[2]
            s_co2 += em[3]
            s_lam += min(wo[K.O_LAMBDA], 10.0)
            s_wc += w_c
            s_wegr += w_egr
            s_ret += th[2]
        inv = 1.0 / n_sub
        rec[k, RX_NDEM] = n_dem
        rec[k, RX_MDEM] = m_dem
        rec[k, RX_MOT] = 1.0 if mot else 0.0
        rec[k, RX_MREQ] = c[M.C_MREQ]
        rec[k, RX_M] = s_m * inv
        rec[k, RX_PW] = s_pw * inv * 1e-3
        rec[k, RX_WF] = s_wf * inv * 1e3
        rec[k, RX_NOX] = s_nox * inv
        rec[k, RX_CO] = s_co * inv
        rec[k, RX_HC] = s_hc * inv
        rec[k, RX_CO2] = s_co2 * inv
        rec[k, RX_UD] = c[M.C_UD]
        rec[k, RX_UEGR] = c[M.C_UEGR]
        rec[k, RX_UVGT] = c[M.C_UVGT]
        rec[k, RX_SOI] = c[M.C_THETA]
        rec[k, RX_EGRV] = k_egr * x[X_EGR1] - (k_egr - 1.0) * x[X_EGR2]
        rec[k, RX_VGTP] = x[X_VGT]
        rec[k, RX_BPSP] = c[M.C_BPSP]
        rec[k, RX_DER] = c[M.C_DERATE]
        rec[k, RX_LIM] = c[M.C_LIMIT]
        rec[k, RX_LAM] = s_lam * inv
        rec[k, RX_XOIM] = x[X_XOIM]
        s_wc_m = s_wc * inv
        s_we_m = s_wegr * inv
        rec[k, RX_XEGR] = s_we_m / max(s_wc_m + s_we_m, 1e-9)
        rec[k, RX_PEM] = x[X_PEM] * 1e-3
        rec[k, RX_TEM] = wo[K.O_TEM] - 273.15
        rec[k, RX_WC] = s_wc_m
        rec[k, RX_WEGR] = s_we_m
        rec[k, RX_RET] = s_ret * inv
        rec[k, RX_WAX] = x[X_WAX]
        rec[k, RX_TA] = t_amb - 273.15
        rec[k, RX_PA] = p_amb * 1e-3

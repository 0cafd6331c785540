"""The engine controller (EMS) and the test cell's torque controller.

The EMS reads ONLY the sensor vector it is given (the ``ems_view``: the SFDIA-validated vector in
closed loop, the raw readings in open loop; order AT BP OP OT CT FP BT RPM VTS) and the torque it is
asked for. It never sees a plant state, so a wrong sensor really disturbs the engine (seed §5.4.2):

* **fuel** u_δ [mg/cycle/cyl]: feed-forward inversion of the torque model (the EMS's calibration of
  the nominal engine: η_igch, friction polynomial) for the requested torque, limited by
  - a smoke limiter from BP and BT (speed-density charge mass, the paper's η_vol): a BP reading that
    is too high lets too much fuel in, one too low starves the engine;
  - the full-fuel limit, and protection derates on high CT, low OP and low FP;
* **VGT** u_vgt [%]: feed-forward map plus PI on the boost error BP_sp(n, load) − BP (100 % = open);
* **EGR** u_egr [%]: speed/load map, more EGR when BP reads above its set-point (excess air), none
  on a cold engine (CT);
* **injection timing** θ [deg before TDC]: speed/load map retarded by BP (high boost, high cylinder
  pressure) and advanced on a cold engine (CT). A BP reading that is too high retards timing, the
  mechanism the seed observed.

Load is u_δ / ``u_ref`` (the fuel of the previous EMS tick), as an ECU's fuel-quantity-based maps.

The test cell's torque controller (the dynamometer's "throttle" loop, as the seed's cell ran the
FTP) turns the cycle's torque demand into the torque request: demand feed-forward plus PI on the
load-cell torque. The dynamometer holds the speed (``addons``). During motoring points the request
is zero (fuel cut) and the PI is frozen.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from numba import njit

from sfdia.electrical import TransferFunction, range_codes, value_limits
from sfdia.errors import ConfigError
from sfdia.plant.params import default_parameters

#: EMS calibration: name -> (default, unit, meaning). docs/plant.md §3.
EMS_DEFAULTS: dict[str, tuple[float, str, str]] = {
    "ems_dt": (0.01, "s", "EMS and test-cell controller period"),
    # test-cell torque controller
    "kp_tq": (0.15, "-", "torque PI proportional gain"),
    "ki_tq": (3.0, "1/s", "torque PI integral gain"),
    "tau_lc": (0.05, "s", "load-cell filter time constant"),
    # fuel
    "u_max": (300.0, "mg", "absolute fuel limit per cycle and cylinder"),
    "u_ref": (250.0, "mg", "fuel defining load = 1 for the maps"),
    "lam_smoke": (1.25, "-", "smoke limiter: minimum charge-mass / (AFs · fuel)"),
    # boost set-point BP_sp = bp0 + bp_load·L·shape(n), capped
    "bp0": (104.0, "kPa", "boost set-point at zero load"),
    "bp_load": (175.0, "kPa", "boost set-point rise at full load (at and above n_bp_hi)"),
    "n_bp_lo": (550.0, "rpm", "speed where the boost set-point rise starts"),
    "n_bp_hi": (1000.0, "rpm", "speed where the boost set-point rise is full"),
    "bp_max": (290.0, "kPa", "boost set-point cap"),
    # VGT
    "vgt_ff0": (85.0, "%", "VGT feed-forward at zero load"),
    "vgt_ff1": (60.0, "%", "VGT feed-forward at full load"),
    "kp_vgt": (0.6, "%/kPa", "VGT boost PI proportional gain"),
    "ki_vgt": (1.0, "%/(kPa s)", "VGT boost PI integral gain"),
    "kd_vgt": (0.12, "%/(kPa/s)", "VGT derivative gain on the boost rate"),
    "td_vgt": (0.2, "s", "boost-rate filter time constant"),
    "vgt_auth": (30.0, "%", "authority of the boost closed loop around the feed-forward map"),
    "vgt_min": (20.0, "%", "VGT lower limit (most closed)"),
    "vgt_max": (100.0, "%", "VGT upper limit (open)"),
    # EGR
    "egr_max": (40.0, "%", "EGR map peak valve position"),
    "egr_l0": (0.05, "-", "load where EGR starts"),
    "egr_l1": (0.85, "-", "load where EGR ends"),
    "egr_n0": (600.0, "rpm", "speed below which EGR is off"),
    "egr_n1": (900.0, "rpm", "speed from which the EGR map is full"),
    "k_egr_bp": (0.5, "%/kPa", "EGR opening per kPa of boost above its set-point"),
    "egr_ct0": (40.0, "degC", "no EGR below this coolant temperature"),
    "egr_ct1": (65.0, "degC", "full EGR map from this coolant temperature"),
    # injection timing θ = th0 + th_load·L + th_speed·(n − 500)/1500 − theta_bp·(BP − 100)
    #                       + theta_ct·max(0, 80 − CT)
    "th0": (3.0, "deg", "timing at zero load, 500 rpm, BP 100 kPa, hot"),
    "th_load": (6.0, "deg", "timing advance at full load"),
    "th_speed": (5.0, "deg", "timing advance from 500 to 2000 rpm"),
    "th_bp": (0.035, "deg/kPa", "timing retard per kPa of boost"),
    "th_ct": (0.08, "deg/K", "timing advance per K of coolant below 80 degC"),
    "th_min": (-6.0, "deg", "timing lower limit"),
    "th_max": (22.0, "deg", "timing upper limit"),
    # protection derates (fuel limit factor)
    "ct_derate0": (105.0, "degC", "coolant temperature where the derate starts"),
    "ct_derate1": (115.0, "degC", "coolant temperature of the deepest derate"),
    "ct_derate_min": (0.5, "-", "deepest coolant derate"),
    "op_derate0": (70.0, "kPa", "oil pressure below which the derate starts (engine running)"),
    "op_derate1": (35.0, "kPa", "oil pressure of the deepest derate"),
    "op_derate_min": (0.4, "-", "deepest oil-pressure derate"),
    "fp_derate0": (250.0, "kPa", "fuel pressure below which the derate starts"),
    "fp_derate1": (150.0, "kPa", "fuel pressure of the deepest derate"),
    "fp_derate_min": (0.4, "-", "deepest fuel-pressure derate"),
    # the EMS's copy of the nominal engine (speed-density and torque model)
    "ems_c_vol1": (0.0, "-", "η_vol coefficient (from the nominal engine)"),
    "ems_c_vol2": (0.0, "-", "η_vol coefficient"),
    "ems_c_vol3": (0.0, "-", "η_vol coefficient"),
    "ems_kig": (0.0, "J/mg", "indicated work per mg of fuel (η_igch (1 − r_c^(1−γ)) q_HV n_cyl)"),
    "ems_fr1": (0.0, "J", "friction polynomial (× V_d 1e5)"),
    "ems_fr2": (0.0, "J", "friction polynomial"),
    "ems_fr3": (0.0, "J", "friction polynomial"),
    "ems_vd": (0.0, "m3", "displacement"),
    "ems_ra": (0.0, "J/(kg K)", "gas constant of air"),
    "ems_afs": (0.0, "-", "stoichiometric air-fuel ratio"),
    "ems_ncyl": (0.0, "-", "cylinders"),
}
EMS_NAMES: tuple[str, ...] = tuple(EMS_DEFAULTS)
_EI = {n: i for i, n in enumerate(EMS_NAMES)}


def eidx(name: str) -> int:
    return _EI[name]


def ems_vector(overrides: dict[str, float] | None = None) -> np.ndarray:
    """The EMS calibration vector, its engine copy taken from the NOMINAL engine parameters."""
    d = {k: v[0] for k, v in EMS_DEFAULTS.items()}
    p = default_parameters()
    d["ems_c_vol1"], d["ems_c_vol2"], d["ems_c_vol3"] = p["c_vol1"], p["c_vol2"], p["c_vol3"]
    d["ems_kig"] = p["eta_igch"] * (1.0 - p["r_c"] ** (1.0 - p["gamma_c"])) * 1e-6 * p["q_HV"] * p[
        "n_cyl"
    ]
    vd = p["V_d"] * 1e5
    d["ems_fr1"], d["ems_fr2"], d["ems_fr3"] = vd * p["c_fr1"], vd * p["c_fr2"], vd * p["c_fr3"]
    d["ems_vd"], d["ems_ra"], d["ems_afs"], d["ems_ncyl"] = p["V_d"], p["R_a"], p["AFs"], p["n_cyl"]
    for k, v in (overrides or {}).items():
        if k not in _EI:
            raise ConfigError(f"unknown EMS parameter {k!r}; known: {', '.join(EMS_NAMES)}")
        d[k] = float(v)
    return np.array([d[n] for n in EMS_NAMES], dtype=np.float64)


E_DT = eidx("ems_dt")
E_KP_TQ, E_KI_TQ, E_TAU_LC = eidx("kp_tq"), eidx("ki_tq"), eidx("tau_lc")
E_UMAX, E_UREF, E_LAMS = eidx("u_max"), eidx("u_ref"), eidx("lam_smoke")
E_BP0, E_BPL, E_NBP0, E_NBP1, E_BPMAX = (
    eidx("bp0"), eidx("bp_load"), eidx("n_bp_lo"), eidx("n_bp_hi"), eidx("bp_max"))
E_KDV, E_TDV, E_VAUTH = eidx("kd_vgt"), eidx("td_vgt"), eidx("vgt_auth")
E_KPV, E_KIV, E_VMIN, E_VMAX = eidx("kp_vgt"), eidx("ki_vgt"), eidx("vgt_min"), eidx("vgt_max")

#: VGT feed-forward map [%] over speed [rpm] × requested load [-]: the position that holds the
#: boost set-point at steady state on the nominal engine without EGR (found by bisection on
#: ``core.steady_state``; the zero-load column and the idle row set to a moderately open vane)
VGT_FF_N = np.array([500.0, 700.0, 900.0, 1100.0, 1300.0, 1500.0, 1700.0, 2000.0])
VGT_FF_L = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
VGT_FF = np.array([
    [60.0, 50.0, 45.0, 40.0, 35.0, 35.0],
    [50.0, 20.0, 23.7, 27.1, 30.9, 33.7],
    [45.0, 20.9, 22.6, 24.0, 24.8, 25.1],
    [45.0, 25.5, 27.9, 30.2, 32.9, 36.2],
    [55.0, 33.4, 38.4, 43.8, 49.8, 56.5],
    [65.0, 41.8, 50.4, 59.8, 70.2, 82.3],
    [80.0, 50.4, 63.8, 78.8, 98.2, 100.0],
    [100.0, 61.6, 84.1, 100.0, 100.0, 99.3],
])
E_EGRMAX, E_EL0, E_EL1, E_EN0, E_EN1, E_KEBP, E_ECT0, E_ECT1 = (
    eidx("egr_max"), eidx("egr_l0"), eidx("egr_l1"), eidx("egr_n0"), eidx("egr_n1"),
    eidx("k_egr_bp"), eidx("egr_ct0"), eidx("egr_ct1"))
E_TH0, E_THL, E_THN, E_THBP, E_THCT, E_THMIN, E_THMAX = (
    eidx("th0"), eidx("th_load"), eidx("th_speed"), eidx("th_bp"), eidx("th_ct"), eidx("th_min"),
    eidx("th_max"))
E_CTD0, E_CTD1, E_CTDM = eidx("ct_derate0"), eidx("ct_derate1"), eidx("ct_derate_min")
E_OPD0, E_OPD1, E_OPDM = eidx("op_derate0"), eidx("op_derate1"), eidx("op_derate_min")
E_FPD0, E_FPD1, E_FPDM = eidx("fp_derate0"), eidx("fp_derate1"), eidx("fp_derate_min")
E_CV1, E_CV2, E_CV3, E_KIG = eidx("ems_c_vol1"), eidx("ems_c_vol2"), eidx("ems_c_vol3"), eidx(
    "ems_kig")
E_FR1, E_FR2, E_FR3 = eidx("ems_fr1"), eidx("ems_fr2"), eidx("ems_fr3")
E_VD, E_RA, E_AFS, E_NCYL = eidx("ems_vd"), eidx("ems_ra"), eidx("ems_afs"), eidx("ems_ncyl")

# controller state vector `c` (float64), shared with the integration loop
C_TQ_I = 0      # torque PI integral [Nm]
C_VGT_I = 1     # boost PI integral [%]
C_UD = 2        # fuel command [mg]
C_UEGR = 3      # EGR command [%]
C_UVGT = 4      # VGT command [%]
C_THETA = 5     # timing command [deg]
C_DERATE = 6    # protection factor [-]
C_MLC = 7       # filtered load-cell torque [Nm]
C_BPSP = 8      # boost set-point [kPa]
C_MREQ = 9      # torque request [Nm]
C_STEP = 10     # integration step counter (EMS ticks every ems_dt)
C_RING = 11     # actuator delay ring index
C_LIMIT = 12    # 1 when the fuel is limited (smoke/full fuel/derate), else 0
C_BPF = 13      # filtered BP for the boost-rate term [kPa]
C_LASTV = 16    # 9 slots: the last valid reading of each channel of the view
N_CTL = 32


@njit(cache=True)
def _clip(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


@njit(cache=True)
def _ramp(x: float, x0: float, x1: float) -> float:
    """0 at x0, 1 at x1, linear and clipped in between (x1 may be below x0)."""
    return _clip((x - x0) / (x1 - x0), 0.0, 1.0)


@njit(cache=True)
def _table2(xs: np.ndarray, ys: np.ndarray, z: np.ndarray, x: float, y: float) -> float:
    """Bilinear interpolation in a table z[len(xs), len(ys)], clamped at the edges."""
    x = _clip(x, xs[0], xs[-1])
    y = _clip(y, ys[0], ys[-1])
    i = 0
    while i < xs.size - 2 and x > xs[i + 1]:
        i += 1
    j = 0
    while j < ys.size - 2 and y > ys[j + 1]:
        j += 1
    fx = (x - xs[i]) / (xs[i + 1] - xs[i])
    fy = (y - ys[j]) / (ys[j + 1] - ys[j])
    return ((1 - fx) * ((1 - fy) * z[i, j] + fy * z[i, j + 1])
            + fx * ((1 - fy) * z[i + 1, j] + fy * z[i + 1, j + 1]))


@njit(cache=True)
def timing_map(E: np.ndarray, n: float, load: float, bp_kpa: float, ct_c: float) -> float:
    """θ [deg BTDC] of the calibration map with its BP and CT corrections."""
    th = (
        E[E_TH0] + E[E_THL] * load + E[E_THN] * (n - 500.0) / 1500.0
        - E[E_THBP] * (bp_kpa - 100.0) + E[E_THCT] * max(0.0, 80.0 - ct_c)
    )
    return _clip(th, E[E_THMIN], E[E_THMAX])


@njit(cache=True)
def boost_setpoint(E: np.ndarray, n: float, load: float) -> float:
    sp = E[E_BP0] + E[E_BPL] * _clip(load, 0.0, 1.0) * _ramp(n, E[E_NBP0], E[E_NBP1])
    return min(sp, E[E_BPMAX])


@njit(cache=True)
def test_cell_update(
    E: np.ndarray, c: np.ndarray, m_dem: float, motoring: bool, m_loadcell: float, dt: float
) -> None:
    """Torque request from the cycle demand: feed-forward + PI on the load-cell torque."""
    c[C_MLC] += (m_loadcell - c[C_MLC]) * min(1.0, dt / E[E_TAU_LC])
    if motoring:
        c[C_MREQ] = 0.0
        return
    err = m_dem - c[C_MLC]
    # anti-windup: freeze the integral while the EMS limits fuel and the error asks for more
    if not (c[C_LIMIT] > 0.5 and err > 0.0):
        c[C_TQ_I] += E[E_KI_TQ] * err * dt
        c[C_TQ_I] = _clip(c[C_TQ_I], -400.0, 400.0)
    c[C_MREQ] = m_dem + E[E_KP_TQ] * err + c[C_TQ_I]


@njit(cache=True)
def ems_update(E: np.ndarray, c: np.ndarray, v: np.ndarray, motoring: bool, dt: float) -> None:
    """One EMS tick from the view ``v`` (AT BP OP OT CT FP BT RPM VTS) and the torque request."""
    # a missing reading (NaN, e.g. a J1939 "not available"): the EMS keeps the last valid one
    for i in range(9):
        if v[i] == v[i]:
            c[C_LASTV + i] = v[i]
    bp = c[C_LASTV + 1]
    op = c[C_LASTV + 2]
    ct = c[C_LASTV + 4]
    fp = c[C_LASTV + 5]
    bt = c[C_LASTV + 6]
    n = max(c[C_LASTV + 7], 300.0)
    load = c[C_UD] / E[E_UREF]
    # --- fuel ---
    w_fric = E[E_FR1] * (n * 1e-3) ** 2 + E[E_FR2] * n * 1e-3 + E[E_FR3]
    if motoring or c[C_MREQ] <= -1e6:
        u_req = 0.0
    else:
        u_req = max(0.0, (4.0 * math.pi * c[C_MREQ] + w_fric) / E[E_KIG])
    bp_pa = max(bp, 20.0) * 1e3
    eta_vol = E[E_CV1] * math.sqrt(bp_pa) + E[E_CV2] * math.sqrt(n) + E[E_CV3]
    m_charge = eta_vol * bp_pa * E[E_VD] / (E[E_NCYL] * E[E_RA] * (max(bt, -40.0) + 273.15))
    u_smoke = 1e6 * m_charge / (E[E_AFS] * E[E_LAMS])
    derate = 1.0
    derate = min(derate, 1.0 - (1.0 - E[E_CTDM]) * _ramp(ct, E[E_CTD0], E[E_CTD1]))
    if n > 400.0:
        derate = min(derate, 1.0 - (1.0 - E[E_OPDM]) * _ramp(op, E[E_OPD0], E[E_OPD1]))
    derate = min(derate, 1.0 - (1.0 - E[E_FPDM]) * _ramp(fp, E[E_FPD0], E[E_FPD1]))
    u_lim = min(u_smoke, E[E_UMAX]) * derate
    if u_req > u_lim:
        c[C_UD] = u_lim
        c[C_LIMIT] = 1.0
    else:
        c[C_UD] = u_req
        c[C_LIMIT] = 0.0
    c[C_DERATE] = derate
    load = c[C_UD] / E[E_UREF]
    # boost and EGR follow the requested load: in a smoke-limited transient the set-point is
    # already high (VGT closes, turbo spools) and the EGR valve closes
    load_req = min(u_req / E[E_UREF], 1.2)
    # --- boost (VGT) ---
    sp = boost_setpoint(E, n, load_req)
    c[C_BPSP] = sp
    e_bp = bp - sp  # > 0: too much boost -> open the VGT
    ff = _table2(VGT_FF_N, VGT_FF_L, VGT_FF, n, load_req)
    # filtered boost rate (derivative action on the measurement: damps the turbo's overshoot)
    c[C_BPF] += (bp - c[C_BPF]) * min(1.0, dt / E[E_TDV])
    dbp = (bp - c[C_BPF]) / E[E_TDV]
    # the closed loop trims the map within a limited authority (as ECUs do)
    auth = E[E_VAUTH]
    trim = _clip(E[E_KPV] * e_bp + E[E_KDV] * dbp + c[C_VGT_I], -auth, auth)
    u_v = ff + trim
    # conditional integration and an integral bounded to the authority (anti-windup)
    if not ((u_v >= E[E_VMAX] and e_bp > 0.0) or (u_v <= E[E_VMIN] and e_bp < 0.0)
            or (trim >= auth and e_bp > 0.0) or (trim <= -auth and e_bp < 0.0)):
        c[C_VGT_I] += E[E_KIV] * e_bp * dt
    c[C_VGT_I] = _clip(c[C_VGT_I], max(E[E_VMIN] - ff, -auth), min(E[E_VMAX] - ff, auth))
    c[C_UVGT] = _clip(u_v, E[E_VMIN], E[E_VMAX])
    # --- EGR ---
    l0 = E[E_EL0]
    l1 = E[E_EL1]
    bump = 0.0
    if load_req > l0 and load_req < l1:
        s = (load_req - l0) / (l1 - l0)
        bump = math.sin(math.pi * s) ** 0.7
    u_e = E[E_EGRMAX] * bump * _ramp(n, E[E_EN0], E[E_EN1])
    u_e += E[E_KEBP] * (bp - sp) * (1.0 if u_e > 0.0 else 0.0)
    u_e *= _ramp(ct, E[E_ECT0], E[E_ECT1])
    c[C_UEGR] = _clip(u_e, 0.0, 80.0)
    # --- injection timing ---
    c[C_THETA] = timing_map(E, n, load, bp, ct)


# --- the EMS's own out-of-range check (seed §4.1) -----------------------------------------------
#: What the EMS uses instead of a reading whose voltage is out of range, and why (docs/electrical.md).
EMS_SUBSTITUTES: dict[str, tuple[float, str]] = {
    "BP": (100.0, "kPa: atmospheric, no boost credit: the smoke limiter fuels as a naturally "
                  "aspirated engine (the limp-home power cut) and the boost loop is frozen"),
    "CT": (90.0, "degC: a warm engine: no cold-start timing advance nor EGR cut, no "
                 "over-temperature derate"),
    "FP": (400.0, "kPa: the nominal supply pressure: no low-fuel-pressure derate"),
}
#: EMS calibration entries zeroed while BP is out of range: the boost loop runs on its map only and
#: the EGR boost correction is off (they would act on a substituted value).
_BP_LOOP = ("kp_vgt", "ki_vgt", "kd_vgt", "k_egr_bp")


class EmsRangeCheck:
    """The EMS's out-of-range check on the channels of its view (AT BP OP OT CT FP BT RPM VTS).

    A reading whose voltage (through the sensor's transfer function) is below / above the
    channel's ``limits_v`` sets that channel's code to FMI 4 / 3 at once (no debounce) and the EMS
    uses the channel's substitute value (:data:`EMS_SUBSTITUTES`) for as long as it lasts; back in
    range, the reading is used again. A missing reading (NaN) is no range fault (the EMS keeps the
    last valid one). ``electrical``: sensor → transfer function; only those with ``limits_v`` and
    a substitute are checked.
    """

    def __init__(self, names: Sequence[str], electrical: Mapping[str, TransferFunction]) -> None:
        self.names = list(names)
        self.channels: list[tuple[int, str, float, float, float]] = []
        for name, tf in electrical.items():
            lim = value_limits(tf)
            if lim is None or name not in self.names:
                continue
            if name not in EMS_SUBSTITUTES:
                raise ConfigError(f"the built-in EMS has no substitute value for {name}; its range "
                                  f"check covers {', '.join(EMS_SUBSTITUTES)}")
            self.channels.append((self.names.index(name), name, lim[0], lim[1],
                                  EMS_SUBSTITUTES[name][0]))
        self._tfs = {name: electrical[name] for _, name, *_ in self.channels}

    def apply(self, view: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(the view the EMS uses, the FMI code per channel: 0, 3 or 4)."""
        out = np.array(view, dtype=np.float64, copy=True)
        codes = np.zeros(len(self.names), dtype=np.int8)
        for i, name, _lo, _hi, sub in self.channels:
            code = int(range_codes(self._tfs[name], out[i]))
            if code:
                codes[i] = code
                out[i] = sub
        return out, codes

    def calibration(self, E: np.ndarray, codes: np.ndarray) -> np.ndarray:
        """The calibration vector for this tick: the boost loop frozen while BP is out of range."""
        if "BP" not in self.names or not codes[self.names.index("BP")]:
            return E
        E2 = E.copy()
        for k in _BP_LOOP:
            E2[_EI[k]] = 0.0
        return E2

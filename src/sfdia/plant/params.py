"""Engine parameters: the Wahlström–Eriksson core set plus this project's add-on parameters.

The core parameters are read at run time from the package data file
``sfdia/data/engine/wahlstrom_eriksson_parameters.json`` (names as in the paper: J. Wahlström,
L. Eriksson, Proc. IMechE Part D 225(7), 2011; see ``sfdia/data/engine/ATTRIBUTION.md``). Vector
parameters of the file are flattened (``c_wpsiVec`` -> ``c_wpsi1..3``, ``Q_c`` -> ``Q_c11, Q_c12,
Q_c22`` ...). The add-on parameters (thermal and fluid circuits, injection-timing effect, emission
proxies) are ours; every one has a name, a unit and a default in :data:`ADDON_DEFAULTS` and is
documented in ``docs/plant.md``.

The compiled model reads one flat float64 vector; :data:`NAMES` fixes its order and :func:`idx`
gives the index of a name (the compiled code uses these indices as compile-time constants).
"""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources
from typing import Any

import numpy as np

from sfdia.errors import ConfigError

#: Core (paper) parameter names, in vector order, after flattening.
CORE_NAMES: tuple[str, ...] = (
    "c_pa", "c_pe", "R_a", "R_e", "c_va", "c_ve", "gamma_a", "gamma_e", "gamma_c",
    "T_amb", "p_amb", "V_im", "T_im", "V_em", "r_c", "V_d", "q_HV", "AFs", "n_cyl",
    "T_w", "d_pipe", "l_pipe", "n_pipe", "R_c", "c_psi2", "c_phi2",
    "c_wpsi1", "c_wpsi2", "c_wpsi3", "c_wphi1", "c_wphi2", "c_wphi3",
    "Q_c11", "Q_c12", "Q_c22", "eta_cmax", "w_copt", "pi_copt",
    "c_vol1", "c_vol2", "c_vol3", "T_1_Init", "x_r_Init", "eta_sc", "x_cv", "h_tot", "eta_igch",
    "A_egrmax", "tau_degr", "PI_egropt", "A_vgtmax", "R_t", "BSR_opt",
    "c_m1", "c_m2", "c_m3", "w_tlin", "c_mlin", "tau_vgt", "K_t",
    "c_f1", "c_f2", "c_vgt1", "c_vgt2", "J_t", "omega_t_Init",
    "c_egr1", "c_egr2", "c_egr3", "eta_tmmax", "tau_egr1", "tau_egr2", "K_egr", "tau_dvgt",
    "X_Oc", "c_pi", "c_fr1", "c_fr2", "c_fr3",
)

#: Add-on parameters: name -> (default, unit, meaning). See docs/plant.md §2.
ADDON_DEFAULTS: dict[str, tuple[float, str, str]] = {
    # intake temperature (boost temperature BT)
    "eps_cac": (0.80, "-", "charge-air cooler effectiveness"),
    "tau_im": (1.5, "s", "thermal lag of the charge-air cooler / intake manifold temperature"),
    "eps_egrc": (0.90, "-", "EGR-cooler effectiveness towards coolant temperature"),
    # coolant circuit
    "C_cool": (3.0e5, "J/K", "lumped heat capacity of coolant and wetted metal"),
    "f_cool": (0.20, "-", "fraction of fuel power rejected to the coolant through the cylinder walls"),
    "UA_rad": (3.5e3, "W/K", "radiator conductance, thermostat fully open, fan off"),
    "UA_fan": (3.0e3, "W/K", "extra radiator conductance with the fan fully engaged"),
    "UA_loss": (60.0, "W/K", "engine block convection to ambient"),
    "T_th_open": (355.15, "K", "thermostat starts to open (82 degC)"),
    "T_th_full": (365.15, "K", "thermostat fully open (92 degC)"),
    "th_leak": (0.03, "-", "radiator flow fraction with the thermostat closed (bypass leak)"),
    "tau_wax": (12.0, "s", "thermostat wax-element time constant"),
    "T_fan_on": (366.15, "K", "viscous fan starts to engage (93 degC)"),
    "dT_fan": (4.0, "K", "temperature span from fan engagement to fully engaged"),
    # oil circuit
    "C_oil": (8.0e4, "J/K", "lumped heat capacity of oil and sump"),
    "f_oil": (0.035, "-", "fraction of fuel power into the oil (piston cooling jets)"),
    "f_fric_oil": (0.5, "-", "fraction of friction power into the oil (rest into the coolant)"),
    "UA_oc": (1.6e3, "W/K", "liquid-to-liquid oil-cooler conductance"),
    # oil pressure (gauge)
    "op_c0": (30.0, "kPa", "oil pressure offset, hot oil"),
    "op_c1": (0.2, "kPa/rpm", "oil pump pressure gain with engine speed, hot oil"),
    "op_visc_b": (0.032, "1/K", "oil viscosity temperature coefficient (ln mu per K)"),
    "op_visc_exp": (0.35, "-", "exponent of the viscosity ratio in the oil pressure"),
    "op_visc_max": (3.0, "-", "cap of the viscosity factor"),
    "op_relief": (520.0, "kPa", "oil pressure relief valve setting"),
    "op_T_ref": (373.15, "K", "oil temperature at which op_c0/op_c1 hold"),
    # fuel supply pressure (gauge)
    "fp_c0": (330.0, "kPa", "fuel supply pressure at zero speed and flow (regulator crack)"),
    "fp_c1": (0.10, "kPa/rpm", "gear pump pressure gain with engine speed"),
    "fp_cf": (2.0, "kPa/(g/s)", "fuel supply pressure drop per fuel flow (filter, lines)"),
    "fp_relief": (560.0, "kPa", "fuel supply relief setting"),
    "tau_fp": (0.15, "s", "fuel supply pressure dynamics"),
    # inlet-air temperature
    "k_uh": (0.08, "-", "under-hood heating: fraction of (coolant - ambient) reaching the inlet air"),
    "w_uh": (0.15, "kg/s", "air flow halving the under-hood heating"),
    "tau_uh": (200.0, "s", "under-hood temperature time constant"),
    # dynamometer speed control
    "tau_dyn": (0.25, "s", "dynamometer speed-control time constant"),
    # injection timing effect (not in the paper: the paper has no timing input)
    "k_theta": (0.0015, "1/deg^2", "indicated-efficiency loss per squared degree off MBT"),
    "theta_margin": (2.0, "deg", "nominal timing retard from MBT (NOx calibration)"),
    "k_te_ret": (0.006, "1/deg", "relative exhaust temperature rise per degree of retard"),
    "theta_bp": (0.035, "deg/kPa", "MBT retard per kPa of boost pressure"),
    "theta_ct": (0.08, "deg/K", "MBT advance per K of coolant below 80 degC"),
    # emission proxies (empirical, per kg of fuel)
    "c_nox": (22.0, "g/kg", "NOx proxy at X_Oim = X_Oc, reference timing"),
    "k_nox_o2": (0.45, "1/(0.01)", "NOx proxy: log slope per 0.01 of intake oxygen fraction"),
    "k_nox_adv": (0.10, "1/deg", "NOx proxy: log slope per degree of advance"),
    "k_nox_tim": (0.010, "1/K", "NOx proxy: log slope per K of intake temperature"),
    "c_co": (2.5, "g/kg", "CO proxy floor"),
    "k_co_lam": (25.0, "-", "CO proxy rich-side gain"),
    "s_co_lam": (0.18, "-", "CO proxy lambda scale"),
    "k_co_ret": (0.10, "1/deg", "CO proxy: log slope per degree of retard"),
    "c_hc": (0.6, "g/kg", "HC proxy floor"),
    "k_hc_lam": (4.0, "-", "HC proxy rich-side gain"),
    "s_hc_lam": (0.35, "-", "HC proxy lambda scale"),
    "k_hc_ret": (0.12, "1/deg", "HC proxy: log slope per degree of retard"),
    "k_hc_cold": (0.02, "1/K", "HC proxy: log slope per K of coolant below 80 degC"),
}

NAMES: tuple[str, ...] = CORE_NAMES + tuple(ADDON_DEFAULTS)
_INDEX = {n: i for i, n in enumerate(NAMES)}
N_PARAMS = len(NAMES)

_FLATTEN = {
    "c_wpsiVec": ("c_wpsi1", "c_wpsi2", "c_wpsi3"),
    "c_wphiVec": ("c_wphi1", "c_wphi2", "c_wphi3"),
    "c_volVec": ("c_vol1", "c_vol2", "c_vol3"),
    "c_mVec": ("c_m1", "c_m2", "c_m3"),
    "c_egr": ("c_egr1", "c_egr2", "c_egr3"),
    "c_fricVec": ("c_fr1", "c_fr2", "c_fr3"),
}
#: File entries not used by the model (initial values of states we initialise ourselves).
_UNUSED = {"p_im_Init", "p_em_Init", "uInit_egr", "uInit_vgt"}


def idx(name: str) -> int:
    """Index of parameter ``name`` in the flat vector."""
    return _INDEX[name]


def data_path(name: str):
    """A file of the shipped engine data (``sfdia/data/engine/<name>``) as a Traversable."""
    return resources.files("sfdia") / "data" / "engine" / name


@lru_cache(maxsize=1)
def core_parameters() -> dict[str, float]:
    """The paper's parameters from the shipped JSON file, flattened to scalars."""
    raw: dict[str, Any] = json.loads(data_path("wahlstrom_eriksson_parameters.json").read_text())
    out: dict[str, float] = {}
    for k, v in raw.items():
        if k in _UNUSED:
            continue
        if k in _FLATTEN:
            for name, val in zip(_FLATTEN[k], v, strict=True):
                out[name] = float(val)
        elif k == "Q_c":
            out["Q_c11"], out["Q_c12"], out["Q_c22"] = float(v[0][0]), float(v[0][1]), float(v[1][1])
        else:
            out[k] = float(v)
    missing = [n for n in CORE_NAMES if n not in out]
    if missing:  # pragma: no cover - the shipped file is complete
        raise ConfigError(f"engine parameter file lacks {', '.join(missing)}")
    return out


def default_parameters() -> dict[str, float]:
    """All parameters (core + add-ons) by name, default values."""
    d = dict(core_parameters())
    d.update({k: v[0] for k, v in ADDON_DEFAULTS.items()})
    return d


def to_vector(params: dict[str, float]) -> np.ndarray:
    """The flat float64 vector the compiled model reads; unknown names are an error."""
    unknown = set(params) - set(NAMES)
    if unknown:
        raise ConfigError(
            f"unknown engine parameter(s) {', '.join(sorted(unknown))}; see sfdia.plant.params.NAMES"
        )
    p = np.empty(N_PARAMS, dtype=np.float64)
    base = default_parameters()
    for i, n in enumerate(NAMES):
        p[i] = float(params.get(n, base[n]))
    return p

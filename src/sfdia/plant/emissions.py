"""Emission proxies (compiled): empirical, for comparing runs — NOT certification values.

The seed compared a failed-sensor run with a fault-free baseline (seed Tables 17, 24, 26) on brake-
specific HC, NOx, CO and CO2. These proxies reproduce the directions of the known dependencies, with
named parameters (``params.ADDON_DEFAULTS``; ``docs/plant.md`` §2) and per kg of fuel:

* NOx  = c_nox · exp(k_nox_o2 (X_Oim − X_Oc)/0.01 − k_nox_adv · retard + k_nox_tim (T_im − 313 K))
  (steep in intake oxygen fraction — EGR — and in injection advance);
* CO   = c_co · (1 + k_co_lam · exp(−(λ_O − 1)/s_co_lam)) · exp(k_co_ret · max(retard, 0))
  (soot/CO rising steeply as λ_O falls towards 1 and as timing retards);
* HC   = c_hc · (1 + k_hc_lam · exp(−(λ_O − 1)/s_hc_lam)) · exp(k_hc_ret · max(retard, 0)
  + k_hc_cold · max(0, 80 °C − T_cool));
* CO2  = 3.16 g per g of fuel (carbon balance of diesel).

``retard`` is the timing [deg] later than the engine's calibrated timing at the true operating
point (``addons.timing_effect``). Rates are in g/s.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from sfdia.plant.params import idx

C_NOX = idx("c_nox")
K_NOX_O2 = idx("k_nox_o2")
K_NOX_ADV = idx("k_nox_adv")
K_NOX_TIM = idx("k_nox_tim")
C_CO = idx("c_co")
K_CO_LAM = idx("k_co_lam")
S_CO_LAM = idx("s_co_lam")
K_CO_RET = idx("k_co_ret")
C_HC = idx("c_hc")
K_HC_LAM = idx("k_hc_lam")
S_HC_LAM = idx("s_hc_lam")
K_HC_RET = idx("k_hc_ret")
K_HC_COLD = idx("k_hc_cold")
X_OC_ = idx("X_Oc")

CO2_PER_FUEL = 3.16


@njit(cache=True)
def proxies(
    P: np.ndarray, w_f: float, lam: float, x_oim: float, t_im: float, retard: float,
    t_cool: float, out4: np.ndarray,
) -> None:
    """NOx, CO, HC, CO2 proxy rates [g/s] into out4 for fuel flow ``w_f`` [kg/s]."""
    fuel_kg = max(w_f, 0.0)
    lam = min(max(lam, 0.3), 50.0)
    e_nox = (P[K_NOX_O2] * (x_oim - P[X_OC_]) / 0.01 - P[K_NOX_ADV] * retard
             + P[K_NOX_TIM] * (t_im - 313.0))
    out4[0] = fuel_kg * P[C_NOX] * math.exp(min(e_nox, 5.0))
    rt = max(retard, 0.0)
    out4[1] = fuel_kg * P[C_CO] * (1.0 + P[K_CO_LAM] * math.exp(-(lam - 1.0) / P[S_CO_LAM])) * (
        math.exp(min(P[K_CO_RET] * rt, 5.0)))
    out4[2] = fuel_kg * P[C_HC] * (1.0 + P[K_HC_LAM] * math.exp(-(lam - 1.0) / P[S_HC_LAM])) * (
        math.exp(min(P[K_HC_RET] * rt + P[K_HC_COLD] * max(0.0, 353.15 - t_cool), 5.0)))
    out4[3] = fuel_kg * 1e3 * CO2_PER_FUEL

"""The seed's own published numbers (the dissertation this project implements; see the README's references), for side-by-side tables.

Everything here is *quoted*, never computed; the report labels it "seed". Sensors: BP boost
pressure, CT coolant temperature, FP fuel pressure; times in seconds from failure onset.
"""

from __future__ import annotations

MONITORED = ("BP", "CT", "FP")

#: Tables 4 and 6: validation RMS % of the approximation and residual-generation models
RMS_PCT = {"approximation": {"BP": 1.46, "CT": 8.13, "FP": 1.84},
           "residual": {"BP": 2.11, "CT": 7.93, "FP": 2.46}}
#: Tables 33 and 34: neurons and EMRAN constants per model
NETWORKS = {
    "approximation": {"BP": (145, 0.3, 0.3, 0.3), "CT": (38, 0.25, 0.9, 0.5),
                      "FP": (187, 0.2, 0.35, 0.3)},
    "residual": {"BP": (208, 0.2, 0.25, 0.3), "CT": (103, 0.25, 0.5, 0.5),
                 "FP": (190, 0.2, 0.35, 0.3)},
}  # (neurons, E1, E2, λ)
#: Tables 8 and 35: validation range, H, max fast residual, factors, thresholds
TUNING = {
    "BP": {"val_max": 310.68, "val_min": 96.51, "H": 107.085, "max_fast": 31.68, "factor_fast": 1.1,
           "factor_slow": 1.2, "T_fast": 34.851, "T_slow": 38.020, "unit": "kPa"},
    "CT": {"val_max": 90.73, "val_min": 79.47, "H": 5.630, "max_fast": 3.12, "factor_fast": 1.1,
           "factor_slow": 1.15, "T_fast": 3.432, "T_slow": 3.588, "unit": "°C"},
    "FP": {"val_max": 529.52, "val_min": 354.46, "H": 87.534, "max_fast": 48.52, "factor_fast": 1.1,
           "factor_slow": 1.15, "T_fast": 53.370, "T_slow": 55.796, "unit": "kPa"},
}
OMEGA_FAST = 1.0  # rad/s, Table 8
OMEGA_SLOW = 0.3

#: Table 9 / spec §4: failure onsets (s) per mode and sensor; FM3: first pulse
ONSET = {"FM1": {"BP": 200.0, "CT": 300.0, "FP": 400.0},
         "FM2": {"BP": 200.0, "CT": 400.0, "FP": 600.0},
         "FM3": {"BP": 200.0, "CT": 320.0, "FP": 400.0}}
RAMP_S = 100.0  # FM2: slope 0.01·H per second
PULSE_S, GAP_S, PULSES = 20.0, 20.0, 3

#: accommodation delay: Tables 10, 11, 13 (offline) and 18, 20, 22 (real time)
ACCOMMODATION_OFFLINE = {"FM1": {"BP": 1.6, "CT": 1.4, "FP": 3.8},
                         "FM2": {"BP": 40.4, "CT": 78.4, "FP": 53.8},
                         "FM3": {"BP": (1.6, 1.6, 1.6), "CT": (0.8, 2.0, 0.8),
                                 "FP": (3.8, 2.8, 3.0)}}
ACCOMMODATION_REALTIME = {"FM1": {"BP": 1.4, "CT": 4.7, "FP": 3.2},
                          "FM2": {"BP": 53.7, "CT": 61.7, "FP": 71.1},
                          "FM3": {"BP": (1.4, 1.8, 1.4), "CT": (4.3, 3.1, 4.2),
                                  "FP": (3.2, 3.1, 3.7)}}
#: learning stop after onset: FM1 0.2–0.3 s; FM2 36.8 s offline / 51.8 s real time; FM3 BP Table 12
LEARNING_STOP = {"FM1": "0.2–0.3", "FM2": "36.8 / 51.8", "FM3": "BP pulses 0.2, 0.2, 0.4"}
#: Tables 19, 21, 23: RMS % of the validated signal during accommodation (real time)
RMS_ACCOMMODATED = {"FM1": {"BP": 2.35, "CT": 14.89, "FP": 3.27},
                    "FM2": {"BP": 4.39, "CT": 13.79, "FP": 2.98},
                    "FM3": {"BP": 2.68, "CT": 12.90, "FP": 3.70}}
#: Table 17: BP step at 200 s without accommodation, FTP cycle (bhp-hr units; % differences)
NO_ACCOMMODATION = {"work": 0.13, "hc": 85.63, "nox": -25.63, "co": 233.54, "co2": -0.46,
                    "fuel": 1.22}
#: Table 26: RMS % vs. baseline during accommodation, real time
ENGINE_RMS = {"nox": {"FM1": 1.41, "FM2": 1.36, "FM3": 1.38},
              "hc": {"FM1": 4.13, "FM2": 2.13, "FM3": 1.23},
              "co": {"FM1": 1.75, "FM2": 3.37, "FM3": 1.72},
              "co2": {"FM1": 0.56, "FM2": 0.52, "FM3": 0.56},
              "power": {"FM1": 0.64, "FM2": 0.61, "FM3": 0.64}}

#: Tables 14, 15 and 16 (seed §5.4.1–5.4.2): repeat hot-start FTPs of the real engine — without
#: the breakout panels (14), with them (15), and the later baseline of the failure study (16).
#: Quantities: total work [bhp-hr], brake-specific HC, NOx, CO, CO2 [g/bhp-hr]; "limits" are the
#: ASTM E178 outlier limits at 1 % significance (maximum, minimum), as printed
REPEAT_QUANTITIES = ("work", "hc", "nox", "co", "co2")
REPEATS = {
    "14": {"title": "without breakout panels",
           "runs": ((24.35, 0.118, 2.50, 1.12, 559.65), (24.33, 0.118, 2.51, 1.09, 560.21),
                    (24.32, 0.119, 2.56, 1.08, 560.63)),
           "average": (24.33, 0.118, 2.53, 1.10, 560.16),
           "sd": (0.015, 0.001, 0.033, 0.017, 0.495),
           "cov_pct": (0.06, 0.62, 1.32, 1.54, 0.09),
           "max": (24.35, 0.119, 2.56, 1.12, 560.73),
           "min": (24.31, 0.118, 2.49, 1.08, 559.59)},
    "15": {"title": "with breakout panels",
           "runs": ((24.33, 0.120, 2.52, 1.08, 559.87), (24.32, 0.118, 2.55, 1.07, 560.50),
                    (24.33, 0.117, 2.49, 1.08, 559.45)),
           "average": (24.32, 0.118, 2.52, 1.08, 559.94),
           "sd": (5.92e-3, 1.15e-3, 0.030, 0.010, 0.53),
           "cov_pct": (0.02, 0.98, 1.19, 0.97, 0.09),
           "max": (24.33, 0.120, 2.56, 1.09, 560.55),
           "min": (24.32, 0.117, 2.49, 1.07, 559.33)},
    "16": {"title": "baseline of the failure study (panels and DAQ attached)",
           "runs": ((24.23, 0.140, 2.54, 1.09, 560.37), (24.24, 0.140, 2.54, 1.09, 560.35),
                    (24.24, 0.140, 2.54, 1.07, 560.78)),
           "average": (24.23, 0.140, 2.54, 1.09, 560.50),
           "sd": (2.59e-3, 3.61e-4, 2.70e-3, 0.011, 0.24),
           "cov_pct": (0.01, 0.26, 0.11, 1.01, 0.04),
           "max": (24.24, 0.141, 2.54, 1.10, 560.78),
           "min": (24.23, 0.140, 2.54, 1.07, 560.22)},
}
#: Table 37 (appendix G): 40 CFR regression of the FTP run with the BP failure at 200 s and no
#: accommodation — (minimum, cycle value, maximum) per statistic; intercept and SEE in rpm,
#: ft-lb and bhp; work in bhp-hr (the run's, with the ±5 % band around the reference's)
CYCLE_REGRESSION = {
    "speed": {"intercept": (-65.200, 13.301, 65.200), "slope": (0.950, 0.992, 1.030),
              "r2": (0.970, 0.999, 1.000), "see": (0.000, 9.251, 105.000)},
    "torque": {"intercept": (-28.338, 13.051, 28.338), "slope": (0.830, 0.935, 1.030),
               "r2": (0.850, 0.914, 1.000), "see": (0.000, 116.818, 141.690)},
    "power": {"intercept": (-7.532, 4.144, 7.532), "slope": (0.830, 0.955, 1.030),
              "r2": (0.850, 0.917, 1.000), "see": (0.000, 33.554, 37.660)},
}
CYCLE_WORK = {"actual": (23.679, 24.267, 26.171), "reference": 24.925}
CYCLE_UNITS = {"speed": "rpm", "torque": "ft-lb", "power": "bhp"}

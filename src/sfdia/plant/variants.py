"""Engine variations: named presets (aging, fouling, pump wear, sensor offsets) and seeded spread.

A :class:`Variant` scales engine parameters (multiplicative factors on ``params`` names) and adds
sensor calibration offsets (sensor units, added to the readings, never to the true values). The EMS
keeps its calibration of the nominal engine, so on a variant the controller is as mismatched as on
a real engine that has aged or left the production line a little off.

Specifications (``resolve_variant``): a preset name (``VARIANTS``), a preset at a fraction of its
effect (``aged@0.5``: every factor f becomes 1 + 0.5·(f − 1), every offset half: an engine half way
to the ``aged`` state), ``random:SEED`` (production spread: every parameter of ``SPREAD`` scaled by
1 + σ·z, z standard normal truncated to ±2, and sensor offsets of ``OFFSET_SPREAD``), or several
joined with ``+`` (``aged@0.3+random:7``): factors multiply, offsets add.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sfdia.errors import ConfigError
from sfdia.plant.params import NAMES
from sfdia.plant.sensors import SENSOR_NAMES


@dataclass(frozen=True)
class Variant:
    """Multiplicative parameter factors and additive sensor offsets."""

    name: str
    scale: dict[str, float] = field(default_factory=dict)
    offsets: dict[str, float] = field(default_factory=dict)
    description: str = ""

    def apply(self, params: dict[str, float]) -> dict[str, float]:
        out = dict(params)
        for k, f in self.scale.items():
            out[k] = out[k] * f
        return out

    def offset_vector(self) -> np.ndarray:
        return np.array([self.offsets.get(n, 0.0) for n in SENSOR_NAMES], dtype=np.float64)

    def to_dict(self) -> dict[str, object]:
        return {"name": self.name, "scale": dict(self.scale), "offsets": dict(self.offsets)}


VARIANTS: dict[str, Variant] = {
    "nominal": Variant("nominal", description="the engine as calibrated"),
    "aged": Variant(
        "aged",
        scale={
            "eta_cmax": 0.94, "eta_tmmax": 0.94,         # compressor and turbine efficiency
            "eps_egrc": 0.80, "A_egrmax": 0.90,          # EGR-cooler and valve fouling
            "op_c1": 0.85, "op_c0": 0.9, "fp_c1": 0.85,  # oil and fuel pump wear
            "c_fr3": 1.05, "eps_cac": 0.95, "UA_rad": 0.9,
        },
        description="high mileage: turbocharger efficiency −6 %, EGR cooler fouled, pumps worn",
    ),
    "fouled_egr": Variant(
        "fouled_egr", scale={"eps_egrc": 0.70, "A_egrmax": 0.80},
        description="EGR cooler effectiveness −30 %, EGR valve area −20 % (deposits)",
    ),
    "worn_pumps": Variant(
        "worn_pumps", scale={"op_c1": 0.75, "op_c0": 0.8, "fp_c1": 0.70, "fp_c0": 0.95},
        description="oil pump −25 %, fuel gear pump −30 % speed gain",
    ),
    "low_turbo_eff": Variant(
        "low_turbo_eff", scale={"eta_cmax": 0.92, "eta_tmmax": 0.92},
        description="compressor and turbine peak efficiency −8 %",
    ),
    "offsets": Variant(
        "offsets",
        offsets={"AT": 0.5, "BP": 3.0, "OP": -6.0, "OT": 0.8, "CT": 1.0, "FP": -8.0, "BT": 1.0},
        description="sensor calibration offsets within typical tolerances",
    ),
}

#: production spread: parameter -> relative standard deviation
SPREAD: dict[str, float] = {
    "eta_cmax": 0.015, "eta_tmmax": 0.015, "eta_igch": 0.01, "A_vgtmax": 0.03, "A_egrmax": 0.04,
    "c_vol3": 0.01, "c_fr3": 0.03, "eps_egrc": 0.03, "eps_cac": 0.02, "UA_rad": 0.05,
    "UA_oc": 0.05, "C_cool": 0.05, "op_c0": 0.10, "op_c1": 0.05, "fp_c0": 0.02, "fp_c1": 0.05,
    "fp_cf": 0.10, "f_cool": 0.04,
}
#: sensor calibration offset spread: sensor -> standard deviation (sensor units)
OFFSET_SPREAD: dict[str, float] = {
    "AT": 0.3, "BP": 1.0, "OP": 4.0, "OT": 0.5, "CT": 0.5, "FP": 5.0, "BT": 0.5,
}
assert set(SPREAD) <= set(NAMES)


def random_variant(seed: int) -> Variant:
    """A seeded production-spread engine (parameters and sensor offsets)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7A51]))
    z = np.clip(rng.standard_normal(len(SPREAD)), -2.0, 2.0)
    scale = {k: float(1.0 + s * zi) for (k, s), zi in zip(SPREAD.items(), z, strict=True)}
    zo = np.clip(rng.standard_normal(len(OFFSET_SPREAD)), -2.0, 2.0)
    offsets = {k: float(s * zi) for (k, s), zi in zip(OFFSET_SPREAD.items(), zo, strict=True)}
    return Variant(f"random:{int(seed)}", scale, offsets, "production spread")


def resolve_variant(spec: str | Variant) -> Variant:
    """A :class:`Variant` from a specification string (see the module docstring)."""
    if isinstance(spec, Variant):
        return spec
    text = str(spec).strip()
    allowed = (f"{', '.join(VARIANTS)} (each also as NAME@FRACTION, e.g. aged@0.5), random:SEED, "
               "or several joined with '+'")
    if not text:
        raise ConfigError(f"empty engine variant; allowed: {allowed}")
    parts = [p.strip() for p in text.split("+")]
    scale: dict[str, float] = {}
    offsets: dict[str, float] = {}
    for p in parts:
        if p.lower().startswith("random:"):
            s = p.split(":", 1)[1]
            try:
                v = random_variant(int(s))
            except ValueError:
                raise ConfigError(f"engine variant {p!r}: seed must be an integer; allowed: "
                                  f"{allowed}") from None
        elif p.lower() in VARIANTS:
            v = VARIANTS[p.lower()]
        elif "@" in p and p.split("@", 1)[0].strip().lower() in VARIANTS:
            v = _fraction(VARIANTS[p.split("@", 1)[0].strip().lower()], p, allowed)
        else:
            raise ConfigError(f"unknown engine variant {p!r}; allowed: {allowed}")
        for k, f in v.scale.items():
            scale[k] = scale.get(k, 1.0) * f
        for k, o in v.offsets.items():
            offsets[k] = offsets.get(k, 0.0) + o
    return Variant("+".join(parts), scale, offsets,
                   "; ".join(filter(None, (VARIANTS.get(p.split("@", 1)[0].lower(),
                                                        Variant(p)).description
                                           for p in parts))))


def _fraction(v: Variant, spec: str, allowed: str) -> Variant:
    """``v`` at a fraction ``a`` of its effect (``NAME@a``, 0 ≤ a ≤ 2): factors 1 + a·(f − 1),
    offsets a·o."""
    text = spec.split("@", 1)[1].strip()
    try:
        a = float(text)
    except ValueError:
        a = float("nan")
    if not 0.0 <= a <= 2.0:  # NaN fails too
        raise ConfigError(f"engine variant {spec!r}: the fraction after '@' must be a number in "
                          f"[0, 2], got {text!r}; allowed: {allowed}")
    return Variant(f"{v.name}@{a:g}", {k: 1.0 + a * (f - 1.0) for k, f in v.scale.items()},
                   {k: a * o for k, o in v.offsets.items()}, v.description)

"""A sensor configuration built from what a CAN log carries (``sfdia config --from-log``).

No shipped configuration fits a given truck: which J1939 parameters an engine sends, and which of
them are "not available", differs from one engine to the next (the research truck of the shared
data sends no oil temperature, fuel delivery pressure nor air inlet temperature, the seed's
``hdde9`` needs all three). :func:`survey` looks at every parameter of the J1939 database in a log;
:func:`config_from_log` turns it into a :class:`~sfdia.signals.SensorConfig` by this rule:

1. **Available**: a parameter is a candidate if its group is in the log and at least
   ``min_valid`` (90 %) of its frames carry a valid value (not "not available", not an error
   indicator, inside the J1939 range), all from one sender. A parameter with valid values from
   two source addresses (the research truck's battery voltage, from the engine and the cab
   controller) is left out: two senders cannot be merged into one channel.
2. **Sensors only**: accumulating counters (engine hours, distance, fuel used) and settings
   (cruise set speed, desired speed, selected gear) are never chosen by the rule: their
   ``SignalKind`` in the DBC says what they are.
3. **Moving**: a parameter that spans fewer than ``min_steps`` (5) steps over the log is
   *steady* and is left out (a step: the parameter's resolution, or 0.05 % of its J1939 range if
   that is coarser, so a 0.03125 °C temperature moving by a third of a degree is steady): an input that does not move teaches an estimator nothing and puts
   every later value outside the training domain (the scheme then hands the sensor back); a
   monitored sensor that does not move cannot be estimated.
4. **Monitored**: the first ``max_monitored`` (3) available, moving parameters of
   :data:`MONITOR_PRIORITY`, the sensors the engine controller acts on (boost pressure, coolant
   temperature, fuel delivery pressure, oil pressure, intake manifold temperature, …) in the
   seed's order (it monitors BP, CT, FP).
5. **Trusted**: the other available, moving parameters (measured, or computed by the controller:
   torque, load, fuel rate), the operating point first (:data:`TRUST_PRIORITY`), then in the
   DBC's order, at most ``max_trusted`` (12).

``monitor=`` / ``trust=`` / ``exclude=`` (by short name, DBC signal name or SPN) override the rule:
a parameter named there is taken as asked whenever it has valid values at all. Names are the
DBC's ``ShortName`` (``BP``, ``CT``, ``RPM``, ``MAF``: the seed's names where it has them), units
the DBC's, ranges the DBC's J1939 ranges; boost (SPN 102, gauge on J1939) is made absolute with
the barometric pressure, as for ``hdde9``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sfdia.errors import ConfigError, DataError
from sfdia.io.canlog import CanFrames, read_can_log
from sfdia.j1939.codec import default_codec
from sfdia.j1939.loginfo import summarise_frames
from sfdia.signals import SensorConfig, SensorSpec, config_to_toml

#: SPNs monitored by default, in order: boost (intake manifold) pressure, coolant temperature, fuel
#: delivery pressure (the seed's three), oil pressure, intake manifold temperature, oil
#: temperature, air inlet temperature, inlet air mass flow, rail pressure, exhaust gas temperature
MONITOR_PRIORITY = (102, 110, 94, 100, 105, 175, 172, 132, 157, 173)
#: SPNs trusted first (the operating point): engine speed, actual torque, fuel rate, load,
#: accelerator pedal, turbo speed, vehicle speed
TRUST_PRIORITY = (190, 513, 183, 92, 91, 103, 84)
SPN_BARO = 108
BARO_MAX_KPA = 125.0  # the J1939 range of SPN 108, added to a gauge range to make it absolute

MIN_VALID = 0.9
MIN_STEPS = 5
STEP_OF_RANGE = 5e-4
MAX_MONITORED = 3
MAX_TRUSTED = 12


@dataclass
class Candidate:
    """One parameter of the database as the log carries it."""

    spn: int
    name: str  # the sensor name it gets (the DBC's short name, else its signal name)
    signal: str  # the DBC signal name
    message: str
    pgn: int
    unit: str
    kind: str
    resolution: float
    dbc_range: tuple[float, float]
    senders: list[int] = field(default_factory=list)  # source addresses with valid values
    sa: int | None = None  # the sender used
    frames: int = 0
    valid: int = 0
    lo: float | None = None
    hi: float | None = None
    gauge: bool = False
    role: str | None = None  # "monitored" / "trusted" / None (not in the configuration)
    why: str = ""  # why it is not in the configuration (or how it got in)

    @property
    def valid_share(self) -> float:
        return self.valid / self.frames if self.frames else 0.0

    @property
    def step(self) -> float:
        """The smallest meaningful change: the resolution, or 0.05 % of the J1939 range if that
        is coarser (a 16-bit temperature resolves 0.03125 °C over 2008 °C)."""
        return max(self.resolution, STEP_OF_RANGE * (self.dbc_range[1] - self.dbc_range[0]))

    @property
    def steps(self) -> float:
        """How many steps (:attr:`step`) the valid values span."""
        if self.lo is None or self.hi is None:
            return 0.0
        return (self.hi - self.lo) / self.step if self.step > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"spn": self.spn, "name": self.name, "signal": self.signal,
                "message": self.message, "pgn": self.pgn, "unit": self.unit, "kind": self.kind,
                "sa": self.sa, "senders": self.senders, "frames": self.frames,
                "valid": self.valid, "valid_share": self.valid_share, "min": self.lo,
                "max": self.hi, "steps": self.steps, "role": self.role, "why": self.why}


def survey(frames, codec=None) -> list[Candidate]:
    """Every parameter of ``codec``'s database whose group occurs in ``frames``
    (:class:`~sfdia.io.canlog.CanFrames`), with its senders, valid share and range."""
    codec = codec or default_codec()
    rows = summarise_frames(frames, codec)["parameters"]
    by_spn: dict[int, list[dict]] = {}
    for r in rows:
        by_spn.setdefault(r["spn"], []).append(r)
    names: dict[str, int] = {}
    out = []
    for p in codec.parameters:  # the DBC's order
        rs = by_spn.get(p.spn)
        if not rs:
            continue
        name = p.sensor_name
        if name in names or name == "time_s" or "@" in name:
            name = f"{name}_{p.spn}"
        names[name] = p.spn
        c = Candidate(p.spn, name, p.name, p.message, p.pgn, p.unit, p.kind, p.resolution,
                      (p.minimum, p.maximum), gauge=p.pressure_ref == "gauge")
        live = [r for r in rs if r["valid"]]
        c.senders = sorted(r["sa"] for r in live)
        # the sender used: the one with valid values, else the busiest
        best = max(live or rs, key=lambda r: (r["valid"], r["frames"]))
        c.sa, c.frames, c.valid, c.lo, c.hi = (best["sa"], best["frames"], best["valid"],
                                               best["min"], best["max"])
        out.append(c)
    return out


def _resolve(names: Iterable[str] | None, cands: Sequence[Candidate], what: str) -> list[int]:
    """SPNs of ``names`` (short name, DBC signal name or SPN number, case-insensitive);
    ``what``: the parameter they were given as (for the error)."""
    out: list[int] = []
    for raw in names or ():
        for token in str(raw).split(","):
            key = token.strip()
            if not key:
                continue
            hit = [c for c in cands if c.name.lower() == key.lower()
                   or c.signal.lower() == key.lower() or (key.isdigit() and c.spn == int(key))]
            if not hit:
                known = ", ".join(c.name for c in cands if c.valid) or "none"
                raise ConfigError(f"not a parameter with values in this log; parameters "
                                  f"with values: {known}", param=what, value=key)
            if hit[0].spn not in out:
                out.append(hit[0].spn)
    return out


def choose(cands: list[Candidate], *, monitor: Iterable[str] | None = None,
           trust: Iterable[str] | None = None, exclude: Iterable[str] | None = None,
           min_valid: float = MIN_VALID, min_steps: float = MIN_STEPS,
           max_monitored: int = MAX_MONITORED, max_trusted: int = MAX_TRUSTED,
           everything: bool = False) -> list[Candidate]:
    """Set each candidate's ``role`` and ``why`` by the module's rule and the overrides; returns
    ``cands``. ``everything``: every parameter with a valid value goes in (``sfdia convert
    --all-spns``), roles by the rule where it gives one, trusted otherwise."""
    if not 0 < min_valid <= 1:
        raise ConfigError(f"min_valid {min_valid}: expected a share in (0, 1]")
    if min_steps < 0 or max_monitored < 1 or max_trusted < 1:
        raise ConfigError("min_steps must be >= 0, max_monitored and max_trusted >= 1")
    by = {c.spn: c for c in cands}
    mon_asked = _resolve(monitor, cands, "monitor")
    trust_asked = _resolve(trust, cands, "trust")
    excl = set(_resolve(exclude, cands, "exclude"))
    both = set(mon_asked) & set(trust_asked)
    if both:
        raise ConfigError("named both {monitor} and {trust}: "
                          + ", ".join(by[s].name for s in sorted(both)),
                          refs=("monitor", "trust"))
    for c in cands:
        c.role, c.why = None, ""
        if not c.valid:
            c.why = "never valid (not available / error)"
        elif len(c.senders) > 1:
            c.why = (f"valid values from several senders (SA {', '.join(map(str, c.senders))}): "
                     "they cannot be merged into one channel")
        elif c.valid_share < min_valid:
            c.why = f"valid in {100 * c.valid_share:.0f} % of its frames (< {100 * min_valid:g} %)"
        elif c.kind in ("counter", "setting"):
            c.why = f"a {c.kind}, not a sensor"
        elif c.steps < min_steps:
            c.why = (f"steady: {c.lo:g}..{c.hi:g} {c.unit}, {c.steps:.2g} step(s) of "
                     f"{c.step:g} (< {min_steps:g})")
        if c.spn in excl:
            c.why = "excluded (--exclude)"
    # the overrides, whenever a parameter has values at all
    for s in mon_asked + trust_asked:
        c = by[s]
        if not c.valid or len(c.senders) > 1:
            raise ConfigError(f"{c.name} (SPN {c.spn}): {c.why}; it cannot be a sensor")
        if s in excl:
            raise ConfigError(f"{c.name}: named in {{exclude}} and in {{monitor}}/{{trust}}",
                              refs=("exclude", "monitor", "trust"))
    for s in mon_asked:
        by[s].role, by[s].why = "monitored", "--monitor"
    for s in trust_asked:
        by[s].role, by[s].why = "trusted", "--trust"
    fit = [c for c in cands if c.role is None and not c.why]
    if not mon_asked:
        pri = [by[s] for s in MONITOR_PRIORITY if s in by and by[s] in fit]
        for c in pri[:max_monitored]:
            c.role, c.why = "monitored", "default rule: a sensor the engine controller acts on"
    if not trust_asked:
        rest = [c for c in fit if c.role is None]
        first = [by[s] for s in TRUST_PRIORITY if s in by and by[s] in rest]
        ordered = first + [c for c in rest if c not in first]
        for c in ordered[:max_trusted]:
            c.role, c.why = "trusted", "default rule"
        for c in ordered[max_trusted:]:
            c.why = f"beyond the {max_trusted} trusted inputs (--max-trusted)"
    if everything:
        for c in cands:
            if c.role is None and c.valid and len(c.senders) <= 1:
                c.role = "trusted"
    return cands


def build_config(cands: Sequence[Candidate], name: str, description: str) -> SensorConfig:
    """The :class:`SensorConfig` of the candidates that have a role (in the DBC's order)."""
    specs = []
    for c in cands:
        if c.role is None:
            continue
        lo, hi = c.dbc_range
        if c.gauge:  # made absolute with the barometric pressure (sfdia.j1939.channels)
            hi += BARO_MAX_KPA
        desc = (f"{c.signal} (SPN {c.spn}, {c.message} PGN {c.pgn} from SA {c.sa})"
                + (", absolute: J1939 gauge + barometric pressure" if c.gauge else ""))
        specs.append(SensorSpec(c.name, c.unit or "1", float(lo), float(hi), c.role, c.spn,
                                desc))
    mon = [s for s in specs if s.monitored]
    tru = [s for s in specs if not s.monitored]
    if not mon or not tru:
        have = ", ".join(f"{c.name} ({c.why})" for c in cands if c.valid) or "none"
        raise DataError(
            "the log does not carry enough sensors for a configuration: "
            f"{len(mon)} monitored and {len(tru)} trusted by the rule (at least one of each is "
            f"needed); parameters with values: {have}; name them with {{monitor}} / {{trust}}",
            refs=("monitor", "trust"))
    return SensorConfig(name, tuple(specs), description, f"<from log {name}>")


def config_from_log(log: str | Path | Any, *, name: str | None = None, codec=None,
                    channel: str | None = None, **rule: Any) -> tuple[SensorConfig,
                                                                       list[Candidate]]:
    """A sensor configuration of what a CAN log carries, by the module's rule; ``rule``: the
    keyword arguments of :func:`choose`. Returns the configuration and the survey (every
    candidate with its role or why it has none)."""
    frames = log if isinstance(log, CanFrames) else read_can_log(log, channel=channel)
    if len(frames) == 0:
        raise DataError(f"{frames.source}: no CAN frames")
    cands = choose(survey(frames, codec), **rule)
    if not cands:
        raise DataError(f"{frames.source}: none of its parameter groups is in the J1939 "
                        "database (sfdia info LOG lists what it carries)")
    stem = Path(frames.source).stem if frames.source else "log"
    cfg_name = name or "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in stem)
    dur = float(frames.t[-1] - frames.t[0]) if len(frames) > 1 else 0.0
    desc = (f"built by sfdia config from {Path(frames.source).name} ({dur:.0f} s, "
            f"{len(frames)} frames)")
    return build_config(cands, cfg_name, desc), cands


def config_toml(config: SensorConfig, cands: Sequence[Candidate], source: str) -> str:
    """The configuration as TOML, headed by comments: the rule, and every parameter left out
    with the reason (so the file says what the log had)."""
    head = [f"# Sensor configuration built by `sfdia config --from-log` from {source}.",
            "# Rule (docs/real-data.md, 'A real truck'): sensors with valid values in >= 90 % of",
            "# their frames from one sender, not counters or settings, moving over >= 5 steps",
            "# (resolution, or 0.05 % of the J1939 range if coarser); monitored: the first 3 of BP, CT, FP, OP, BT, OT, AT, MAF,",
            "# RAIL_P, EGT; trusted: the rest, operating point first. Edit the roles freely.",
            "#", "# in the log:"]
    for c in cands:
        rng = "" if c.lo is None else f" {c.lo:.6g}..{c.hi:.6g} {c.unit}"
        state = c.role or f"left out: {c.why}"
        head.append(f"#   {c.name:<14} SPN {c.spn:<5} {c.message:<7} SA {c.sa!s:<3} valid "
                    f"{100 * c.valid_share:3.0f} %{rng}: {state}")
    body = config_to_toml(config)
    return "\n".join(head) + "\n\n" + body


"""Sensor specifications and sensor configurations.

A :class:`SensorConfig` names every signal the scheme sees, its unit, its valid range and its role:

* ``monitored`` sensors are validated: each has a residual-bank and an approximation-bank estimator
  and may be replaced by its estimate (accommodated);
* ``trusted`` sensors are inputs only (the seed's ``Sn``).

Nothing about a particular engine is hard-coded: the seed's nine-sensor diesel is the built-in
configuration ``hdde9`` (``sfdia/configs/hdde9.toml``); any TOML file of the same shape works.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from sfdia.electrical import TransferFunction, electrical_from_dict
from sfdia.errors import ConfigError

ROLES = ("monitored", "trusted")
_SENSOR_KEYS = {"unit", "range", "role", "spn", "description", "electrical", "estimate_min",
                "estimate_max"}


@dataclass(frozen=True)
class BoundCondition:
    """When a bound holds: sensor ``ref`` above (``op`` ``">"``) or below (``"<"``) ``level``, at
    the same sample (``"OT > 60"``: while the oil is warmer than 60 °C)."""

    ref: str
    op: str
    level: float

    def holds(self, value: float) -> bool:
        return value > self.level if self.op == ">" else value < self.level

    def __str__(self) -> str:
        return f"{self.ref} {self.op} {self.level!r}"


@dataclass(frozen=True)
class EstimateBound:
    """A physical bound on a monitored sensor's estimate: ``offset``, plus the value of sensor
    ``ref`` at the same sample when one is named (``"AP - 5"``: ambient pressure minus 5 units).

    Optionally conditional: ``when`` names when the bound holds, and ``otherwise`` the bound in
    force the rest of the time (none: no bound then). A physical bound is often true only in
    one state of the engine: a warm engine's coolant is well above the ambient air, a cold
    one's is not (``"AT + 10 when OT > 60 else AT - 10"``).

    Written in a configuration as a number (``estimate_min = 80.0``) or as a string
    ``"NAME"``, ``"NAME + c"`` or ``"NAME - c"``, optionally followed by
    ``"when NAME > c"`` (or ``<``) and then ``"else BOUND"``.
    """

    offset: float
    ref: str | None = None
    when: BoundCondition | None = None
    otherwise: EstimateBound | None = None

    def __post_init__(self) -> None:
        if self.otherwise is not None and (self.when is None or self.otherwise.when is not None):
            raise ValueError("an 'otherwise' bound needs a condition, and has none of its own")

    def refs(self) -> list[str]:
        """Every sensor the bound reads (its reference, the condition's, the other bound's)."""
        out = [] if self.ref is None else [self.ref]
        if self.when is not None:
            out.append(self.when.ref)
        if self.otherwise is not None:
            out += self.otherwise.refs()
        return out

    def _plain(self) -> float | str:
        if self.ref is None:
            return self.offset
        if self.offset == 0:
            return self.ref
        return f"{self.ref} {'-' if self.offset < 0 else '+'} {abs(self.offset)!r}"

    def to_toml(self) -> float | str:
        """The value as written in a configuration (a number, or ``"NAME ± c"``, with its
        condition)."""
        if self.when is None:
            return self._plain()
        text = f"{self._plain()} when {self.when}"
        if self.otherwise is not None:
            text += f" else {self.otherwise._plain()}"
        return text

    def __str__(self) -> str:
        return str(self.to_toml())


_NUM = r"[+-]?[0-9.]+(?:[eE][+-]?[0-9]+)?"
_BOUND_RE = re.compile(r"^\s*([^\s+\-@]+)\s*(?:([+-])\s*([0-9.]+(?:[eE][+-]?[0-9]+)?))?\s*$")
_COND_RE = re.compile(rf"^\s*([^\s<>]+)\s*([<>])\s*({_NUM})\s*$")


def _plain_bound(source: str, key: str, v: str, whole: str) -> EstimateBound:
    v = v.strip()
    try:
        c = float(v)
    except ValueError:
        pass
    else:
        if not math.isfinite(c):
            raise _fail(source, key, f"a bound must be finite, got {whole!r}")
        return EstimateBound(c)
    m = _BOUND_RE.match(v)
    if m is None:
        raise _fail(source, key, f"expected a number or \"SENSOR\", \"SENSOR + c\", "
                                 f"\"SENSOR - c\" (e.g. \"AP - 5\"), optionally with "
                                 f"\"when SENSOR > c [else BOUND]\", got {whole!r}")
    off = 0.0
    if m.group(2):
        try:
            off = float(m.group(3))
        except ValueError:
            raise _fail(source, key, f"bad number {m.group(3)!r} in {whole!r}") from None
        if m.group(2) == "-":
            off = -off
    if not math.isfinite(off):
        raise _fail(source, key, f"the offset must be finite, got {whole!r}")
    return EstimateBound(off, m.group(1))


def parse_bound(source: str, key: str, v: Any) -> EstimateBound:
    """An ``estimate_min``/``estimate_max`` value: a finite number, ``"NAME ± c"``, optionally
    ``"… when NAME > c"`` / ``"… when NAME < c"`` and then ``"else NAME ± c"``."""
    if isinstance(v, str):
        parts = re.split(r"\s+when\s+", v, maxsplit=1)
        bound = _plain_bound(source, key, parts[0], v)
        if len(parts) == 1:
            return bound
        cond_text, *rest = re.split(r"\s+else\s+", parts[1], maxsplit=1)
        m = _COND_RE.match(cond_text)
        if m is None:
            raise _fail(source, key, f"expected a condition \"SENSOR > c\" or \"SENSOR < c\" "
                                     f"after 'when', got {cond_text.strip()!r} in {v!r}")
        level = float(m.group(3))
        if not math.isfinite(level):
            raise _fail(source, key, f"the condition's level must be finite, got {v!r}")
        other = _plain_bound(source, key, rest[0], v) if rest else None
        return replace(bound, when=BoundCondition(m.group(1), m.group(2), level), otherwise=other)
    return EstimateBound(_number(source, key, v))


@dataclass(frozen=True)
class SensorSpec:
    """One signal: name, unit, valid range [lo, hi], role, optional J1939 SPN and optional
    electrical transfer function (``[sensors.NAME.electrical]``, :mod:`sfdia.electrical`).

    ``estimate_min``/``estimate_max`` (monitored sensors only, default none): physical bounds
    the validated output is clamped to while the sensor is accommodated (boost pressure never
    below ambient pressure minus a margin); see :class:`EstimateBound`.
    """

    name: str
    unit: str
    lo: float
    hi: float
    role: str = "trusted"
    spn: int | None = None
    description: str = ""
    electrical: TransferFunction | None = None
    estimate_min: EstimateBound | None = None
    estimate_max: EstimateBound | None = None

    @property
    def span(self) -> float:
        return self.hi - self.lo

    @property
    def monitored(self) -> bool:
        return self.role == "monitored"

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "unit": self.unit,
            "range": [self.lo, self.hi],
            "role": self.role,
            "description": self.description,
        }
        if self.spn is not None:
            d["spn"] = self.spn
        if self.electrical is not None:
            d["electrical"] = self.electrical.to_dict()
        if self.estimate_min is not None:
            d["estimate_min"] = self.estimate_min.to_toml()
        if self.estimate_max is not None:
            d["estimate_max"] = self.estimate_max.to_toml()
        return d


@dataclass(frozen=True)
class SensorConfig:
    """An ordered set of sensors. The order is the column order of every array the scheme uses."""

    name: str
    sensors: tuple[SensorSpec, ...]
    description: str = ""
    source: str = field(default="<memory>", compare=False)

    def __post_init__(self) -> None:
        names = [s.name for s in self.sensors]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ConfigError(f"{self.source}: duplicate sensor names {dup}")
        if not any(s.monitored for s in self.sensors):
            raise ConfigError(f"{self.source}: no sensor has role = \"monitored\"")
        # no trusted sensor at all is allowed: every sensor monitored, the generalised scheme
        # (sfdia.scheme.generalised); the three-sensor scheme refuses such a configuration
        if all(s.monitored for s in self.sensors) and len(self.sensors) < 3:
            raise ConfigError(
                f"{self.source}: every sensor has role = \"monitored\" (none \"trusted\") but "
                f"there are only {len(self.sensors)}; with no trusted sensor each must be "
                "estimated from the others without a second one (the generalised scheme), which "
                "needs at least 3 sensors")
        for s in self.sensors:
            for key in ("estimate_min", "estimate_max"):
                b = getattr(s, key)
                if b is None:
                    continue
                where = f"{self.source}: sensors.{s.name}.{key}"
                if not s.monitored:
                    raise ConfigError(f"{where}: only a monitored sensor is ever replaced by its "
                                      "estimate; remove the key or make the sensor monitored")
                for ref in b.refs():
                    if ref not in names or ref == s.name:
                        raise ConfigError(f"{where}: {ref!r} is not another sensor of the "
                                          f"configuration; sensors: {', '.join(names)}")
            lo_b, hi_b = s.estimate_min, s.estimate_max
            if (lo_b is not None and hi_b is not None and lo_b.ref == hi_b.ref
                    and lo_b.when is None and hi_b.when is None
                    and not lo_b.offset < hi_b.offset):
                raise ConfigError(f"{self.source}: sensors.{s.name}: estimate_min ({lo_b}) must "
                                  f"be below estimate_max ({hi_b})")

    # --- views -------------------------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        return [s.name for s in self.sensors]

    @property
    def monitored(self) -> list[str]:
        return [s.name for s in self.sensors if s.monitored]

    @property
    def trusted(self) -> list[str]:
        return [s.name for s in self.sensors if not s.monitored]

    @property
    def all_monitored(self) -> bool:
        """Every sensor monitored (no trusted one): the generalised scheme's configuration."""
        return all(s.monitored for s in self.sensors)

    @property
    def electrical(self) -> dict[str, TransferFunction]:
        """Sensor name → transfer function, for the sensors whose table gives one."""
        return {s.name: s.electrical for s in self.sensors if s.electrical is not None}

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise ConfigError(
                f"unknown sensor {name!r} in configuration {self.name!r}; known: {', '.join(self.names)}"
            ) from None

    def __getitem__(self, name: str) -> SensorSpec:
        return self.sensors[self.index(name)]

    def __len__(self) -> int:
        return len(self.sensors)

    def __iter__(self):
        return iter(self.sensors)

    def subset(self, names: Iterable[str]) -> SensorConfig:
        keep = list(names)
        for n in keep:
            self.index(n)
        def kept(s: SensorSpec) -> SensorSpec:
            # a bound that refers to a sensor left out cannot be evaluated: it goes too
            drop = {b: None for b in ("estimate_min", "estimate_max")
                    if getattr(s, b) is not None
                    and any(r not in keep for r in getattr(s, b).refs())}
            return replace(s, **drop) if drop else s

        return SensorConfig(
            self.name, tuple(kept(s) for s in self.sensors if s.name in keep), self.description,
            self.source
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "config": {"name": self.name, "description": self.description},
            "sensors": {s.name: s.to_dict() for s in self.sensors},
        }


def _fail(source: str, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{source}: {key}: {msg}")


def _number(source: str, key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _fail(source, key, f"expected a number, got {v!r}")
    if not math.isfinite(float(v)):
        raise _fail(source, key, f"expected a finite number, got {v!r}")
    return float(v)


def config_from_dict(doc: Mapping[str, Any], source: str = "<memory>") -> SensorConfig:
    """Build and validate a :class:`SensorConfig` from a parsed TOML/JSON document."""
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{source}: expected a table with [config] and [sensors.NAME] sections")
    unknown = set(doc) - {"config", "sensors"}
    if unknown:
        raise _fail(source, sorted(unknown)[0], "unknown section; allowed: config, sensors")
    meta = doc.get("config", {})
    if not isinstance(meta, Mapping):
        raise _fail(source, "config", "expected a table")
    name = meta.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise _fail(source, "config.name", "expected a non-empty string")
    sensors_doc = doc.get("sensors")
    if not isinstance(sensors_doc, Mapping) or not sensors_doc:
        raise _fail(source, "sensors", "expected at least one [sensors.NAME] table")
    specs = []
    for sname, sd in sensors_doc.items():
        key = f"sensors.{sname}"
        if not isinstance(sd, Mapping):
            raise _fail(source, key, "expected a table")
        if sname == "time_s" or "@" in str(sname):
            # time_s is every table's time column; NAME@lp30s names a history input
            raise _fail(source, key, "a sensor may not be called 'time_s' nor contain '@'")
        extra = set(sd) - _SENSOR_KEYS
        if extra:
            raise _fail(
                source, f"{key}.{sorted(extra)[0]}", f"unknown key; allowed: {', '.join(sorted(_SENSOR_KEYS))}"
            )
        unit = sd.get("unit")
        if not isinstance(unit, str) or not unit:
            raise _fail(source, f"{key}.unit", "required, a non-empty string such as \"kPa\"")
        rng = sd.get("range")
        if not isinstance(rng, list) or len(rng) != 2:
            raise _fail(source, f"{key}.range", "required, [low, high] in the sensor's unit")
        lo = _number(source, f"{key}.range[0]", rng[0])
        hi = _number(source, f"{key}.range[1]", rng[1])
        if not lo < hi:
            raise _fail(source, f"{key}.range", f"low must be below high, got [{lo}, {hi}]")
        role = sd.get("role", "trusted")
        if role not in ROLES:
            raise _fail(source, f"{key}.role", f"got {role!r}; allowed: {', '.join(ROLES)}")
        spn = sd.get("spn")
        if spn is not None and (isinstance(spn, bool) or not isinstance(spn, int) or not 0 <= spn < 2**19):
            raise _fail(source, f"{key}.spn", f"expected an integer 0..524287, got {spn!r}")
        desc = sd.get("description", "")
        if not isinstance(desc, str):
            raise _fail(source, f"{key}.description", "expected a string")
        elec = sd.get("electrical")
        tf = None if elec is None else electrical_from_dict(elec, f"{source}: {key}.electrical")
        bounds = [None if sd.get(b) is None else parse_bound(source, f"{key}.{b}", sd[b])
                  for b in ("estimate_min", "estimate_max")]
        specs.append(SensorSpec(str(sname), unit, lo, hi, role, spn, desc, electrical=tf,
                                estimate_min=bounds[0], estimate_max=bounds[1]))
    return SensorConfig(name, tuple(specs), str(meta.get("description", "")), source)


def builtin_configs() -> list[str]:
    """Names of the configurations shipped inside the package."""
    root = resources.files("sfdia") / "configs"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def load_config(path_or_name: str | Path) -> SensorConfig:
    """Load a sensor configuration from a TOML file, or a built-in one by name (e.g. ``"hdde9"``)."""
    p = Path(path_or_name)
    if not p.suffix and not p.exists():
        name = str(path_or_name)
        res = resources.files("sfdia") / "configs" / f"{name}.toml"
        if not res.is_file():
            raise ConfigError(
                f"no configuration file {name!r} and no built-in configuration of that name; "
                f"built-in: {', '.join(builtin_configs())}"
            )
        text, source = res.read_text(encoding="utf-8"), f"<built-in {name}>"
    else:
        if p.is_dir():
            raise ConfigError(f"{p}: a directory, not a configuration file (a .toml file or a "
                              f"built-in name: {', '.join(builtin_configs())})")
        if not p.is_file():
            raise ConfigError(f"{p}: no such configuration file")
        try:
            text, source = p.read_text(encoding="utf-8"), str(p)
        except UnicodeDecodeError:
            raise ConfigError(f"{p}: not a text (UTF-8) file, so not a TOML configuration") \
                from None
        except OSError as exc:
            raise ConfigError(f"{p}: cannot be read ({exc.strerror or exc})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
    return config_from_dict(doc, source)


def config_to_toml(config: SensorConfig) -> str:
    """The configuration as TOML text that :func:`load_config` reads back unchanged."""

    def q(s: str) -> str:
        return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'

    lines = ["[config]", f"name = {q(config.name)}", f"description = {q(config.description)}", ""]
    for s in config.sensors:
        lines += [f"[sensors.{q(s.name)}]", f"description = {q(s.description)}", f"unit = {q(s.unit)}",
                  f"range = [{s.lo!r}, {s.hi!r}]", f"role = {q(s.role)}"]
        if s.spn is not None:
            lines.append(f"spn = {s.spn}")
        for b in ("estimate_min", "estimate_max"):
            v = getattr(s, b)
            if v is not None:
                t = v.to_toml()
                lines.append(f"{b} = {q(t) if isinstance(t, str) else repr(t)}")
        lines.append("")
        if s.electrical is not None:
            lines.append(f"[sensors.{q(s.name)}.electrical]")
            for k, v in s.electrical.to_dict().items():
                lines.append(f"{k} = {q(v) if isinstance(v, str) else repr(v)}")
            lines.append("")
    return "\n".join(lines)

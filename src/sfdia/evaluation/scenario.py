"""Scenario files: which data to run the scheme on and which failures to inject (TOML).

The format is the stable contract of ``docs/evaluation.md``::

    [data]
    file = "logs/drive8.csv"        # a recorded log (relative paths: from the scenario's folder)
    # plant = { cycle = "whtc", seed = 3, ambient_c = 25.0, variant = "nominal" }
    rate_hz = 10.0                  # rate the scheme runs at (omitted: the model's rate)
    closed_loop = true              # plant only: the EMS is fed the validated output
    accommodation = true            # false: detect but never replace

    [[fault]]                       # none = a nominal run (measures false alarms)
    sensor = "BP"
    mode = "step"
    start_s = 200.0
    amplitude = 107.085

Besides the contract, a scenario may carry top-level ``name``, ``description`` and ``seed`` (the
seed of the noise fault mode; default 0), a ``[scheme]`` table overriding the model's scheme
settings (``preset = "seed-latch"`` and any :class:`~sfdia.scheme.settings.SchemeSettings` field),
and, instead of ``[[fault]]`` tables, a ``[sweep]`` table (:mod:`sfdia.evaluation.sweep`): a grid
of one-fault cases. Every mistake is one :class:`~sfdia.errors.ConfigError` naming the file, the
key and the allowed values.

A scenario file and its ``[data] file`` may be fsspec URLs (``s3://fleet/scenarios/a.toml``,
``file = "s3://fleet/logs/trip.parquet"``): a relative ``file`` in a scenario at a URL is taken
from the scenario's URL "folder" (its parent prefix), and the log is fetched when it is read
(:func:`sfdia.io.load.load_data`, :mod:`sfdia.io.remote`).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sfdia.errors import ConfigError
from sfdia.evaluation.sweep_spec import SweepSpec
from sfdia.faults import Fault, fault_from_dict
from sfdia.io import remote
from sfdia.io.remote import Location
from sfdia.rates import DATA_RATE

TOP_KEYS = ("name", "description", "seed", "data", "fault", "scheme", "sweep")
DATA_KEYS = ("file", "plant", "rate_hz", "closed_loop", "accommodation")
#: The highest scheme rate a scenario may ask for (as ``sfdia validate`` / ``convert --rate-hz``).
MAX_RATE_HZ = DATA_RATE.hi  # sfdia.rates: the one owner of rate limits
#: Keys of the built-in plant's table (types checked here; values are the plant's business).
PLANT_KEYS: dict[str, tuple[type, ...]] = {
    "cycle": (str,), "seed": (int,), "ambient_c": (int, float), "ambient_kpa": (int, float),
    "variant": (str,), "duration_s": (int, float), "cold_start": (bool,), "stop_s": (int, float),
    "ems_range_check": (bool,),
}


@dataclass(frozen=True)
class Scenario:
    """A parsed, validated scenario. Exactly one of ``file`` and ``plant`` is set."""

    source: str
    file: Location | None = None
    plant: dict[str, Any] | None = None
    rate_hz: float | None = None
    closed_loop: bool = True
    accommodation: bool = True
    faults: tuple[Fault, ...] = ()
    seed: int = 0
    name: str = ""
    description: str = ""
    scheme: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    #: a ``[sweep]`` table (:class:`~sfdia.evaluation.sweep_spec.SweepSpec`): a grid of one-fault
    #: cases instead of ``faults``
    sweep: Any = None

    @property
    def nominal(self) -> bool:
        """No fault injected and no sweep: the run measures false alarms."""
        return not self.faults and self.sweep is None

    def check(
        self,
        *,
        names: Sequence[str] | None = None,
        span: tuple[float, float] | None = None,
        ranges: Mapping[str, float] | None = None,
    ) -> Scenario:
        """Check the faults against what is known once the model and data are loaded.

        ``names``: the sensors available (the model's); ``span``: the data's (first, last) time in
        seconds; ``ranges``: sensor ranges for ``amplitude_pct_range``. Returns ``self``.
        """
        for k, f in enumerate(self.faults):
            where = f"{self.source}: fault[{k}]"
            if names is not None and f.sensor not in names:
                raise ConfigError(f"{where}.sensor: unknown sensor {f.sensor!r}; allowed: "
                                  f"{', '.join(names)}")
            if span is not None:
                a, b = float(span[0]), float(span[1])
                if not a <= f.start_s < b:
                    raise ConfigError(f"{where}.start_s: {f.start_s} s is outside the data, which "
                                      f"runs from {a:g} s to {b:g} s")
            if f.amplitude_pct_range is not None and ranges is not None:
                if f.sensor not in ranges:
                    known = ", ".join(sorted(ranges))
                    raise ConfigError(f"{where}.amplitude_pct_range: no range known for "
                                      f"{f.sensor!r}; ranges known for: {known}")
        return self

    def to_dict(self) -> dict[str, Any]:
        """The scenario as a document (for result-file provenance)."""
        data: dict[str, Any] = {}
        if self.file is not None:
            data["file"] = str(self.file)
        if self.plant is not None:
            data["plant"] = dict(self.plant)
        data.update(rate_hz=self.rate_hz, closed_loop=self.closed_loop,
                    accommodation=self.accommodation)
        out = {"source": self.source, "name": self.name, "description": self.description,
               "seed": self.seed, "data": data, "fault": [f.to_dict() for f in self.faults],
               "scheme": dict(self.scheme)}
        if self.sweep is not None:
            out["sweep"] = self.sweep.to_dict()
        return out


def _fail(source: str, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{source}: {key}: {msg}")


def _bool(source: str, key: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise _fail(source, key, f"expected true or false, got {v!r}")
    return v


def scenario_from_dict(
    doc: Mapping[str, Any],
    source: str = "<scenario>",
    *,
    base_dir: str | Path | None = None,
    check_file: bool = True,
    names: Sequence[str] | None = None,
    span: tuple[float, float] | None = None,
    ranges: Mapping[str, float] | None = None,
) -> Scenario:
    """Build and validate a :class:`Scenario` from a parsed TOML document.

    A relative ``file`` is taken from ``base_dir`` (the scenario's folder); ``check_file`` requires
    it to exist. ``names``/``span``/``ranges`` as in :meth:`Scenario.check`.
    """
    if not isinstance(doc, Mapping):
        raise ConfigError(f"{source}: expected a [data] table and [[fault]] tables")
    for k in doc:
        if k not in TOP_KEYS:
            raise _fail(source, str(k), f"unknown key; allowed: {', '.join(TOP_KEYS)}")
    name = doc.get("name", Path(source).stem if source and not source.startswith("<") else "")
    desc = doc.get("description", "")
    for key, v in (("name", name), ("description", desc)):
        if not isinstance(v, str):
            raise _fail(source, key, f"expected a string, got {v!r}")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _fail(source, "seed", f"expected an integer >= 0, got {seed!r}")

    data = doc.get("data")
    if not isinstance(data, Mapping):
        raise _fail(source, "data", "required: a [data] table with file = \"...\" or plant = {...}")
    for k in data:
        if k not in DATA_KEYS:
            raise _fail(source, f"data.{k}", f"unknown key; allowed: {', '.join(DATA_KEYS)}")
    has_file, has_plant = "file" in data, "plant" in data
    if has_file == has_plant:
        raise _fail(source, "data", "give exactly one of file = \"<log file>\" or plant = {...}"
                    + (" (both given)" if has_file else ""))
    file: Location | None = None
    plant: dict[str, Any] | None = None
    if has_file:
        file = _data_file(source, data["file"], base_dir, check_file)
    else:
        plant = _plant_options(source, data["plant"])
    rate = data.get("rate_hz")
    if rate is not None:
        if isinstance(rate, bool) or not isinstance(rate, int | float) or not (
                DATA_RATE.allows(rate)):
            raise _fail(source, "data.rate_hz", f"expected a number of samples per second in "
                        f"{DATA_RATE}, got {rate!r}")
        rate = float(rate)
    closed = _bool(source, "data.closed_loop", data.get("closed_loop", True))
    acc = _bool(source, "data.accommodation", data.get("accommodation", True))

    raw_faults = doc.get("fault", [])
    if isinstance(raw_faults, Mapping):
        raise _fail(source, "fault", "write each fault as an array table [[fault]], not [fault]")
    if not isinstance(raw_faults, list):
        raise _fail(source, "fault", "expected [[fault]] tables")
    faults = tuple(fault_from_dict(d, f"{source}: fault[{k}]") for k, d in enumerate(raw_faults))
    scheme = _scheme_table(source, doc.get("scheme", {}))
    sweep = None
    if "sweep" in doc:
        if raw_faults:
            raise _fail(source, "sweep", "a sweep makes its own faults (one per case): remove "
                        "the [[fault]] tables, or the [sweep] table to run those faults")
        sweep = SweepSpec.from_dict(doc["sweep"], source)

    scn = Scenario(source=source, file=file, plant=plant, rate_hz=rate, closed_loop=closed,
                   accommodation=acc, faults=faults, seed=seed, name=name, description=desc,
                   scheme=dict(scheme), raw=dict(doc), sweep=sweep)
    return scn.check(names=names, span=span, ranges=ranges)


def _data_file(source: str, fv: Any, base_dir: str | Path | None, check_file: bool
               ) -> Location:
    """``data.file``: the log's path (a relative one from ``base_dir``), existing if
    ``check_file``; a URL, or a relative path in a scenario at a URL (``base_dir`` a URL):
    :func:`sfdia.io.remote.resolve`, checked at its store."""
    if not isinstance(fv, str) or not fv:
        raise _fail(source, "data.file", f"expected a file name, got {fv!r}")
    if remote.is_url(fv) or remote.is_url(base_dir):
        loc = remote.resolve(base_dir if base_dir is not None else ".", fv)
        if check_file and remote.is_url(loc) and not remote.isfile(loc):
            raise _fail(source, "data.file", f"no such data file {str(loc)!r}"
                        + (" (relative paths are taken from the scenario's folder "
                           f"{base_dir})" if not remote.is_url(fv) else ""))
        if check_file and not remote.is_url(loc) and not Path(loc).is_file():
            raise _fail(source, "data.file", f"no such data file {str(loc)!r}")
        return loc
    file = Path(fv).expanduser()
    if not file.is_absolute() and base_dir is not None:
        file = Path(base_dir) / file
    if check_file and not file.is_file():
        hint = f" (relative paths are taken from {base_dir})" if base_dir is not None else ""
        raise _fail(source, "data.file", f"no such data file {str(file)!r}{hint}")
    return file


def _plant_options(source: str, pv: Any) -> dict[str, Any]:
    """``data.plant``: the built-in engine's options, each of the type :data:`PLANT_KEYS` gives."""
    if not isinstance(pv, Mapping):
        raise _fail(source, "data.plant", "expected a table such as "
                    "{ cycle = \"whtc\", seed = 3 }")
    for k, v in pv.items():
        if k not in PLANT_KEYS:
            raise _fail(source, f"data.plant.{k}",
                        f"unknown key; allowed: {', '.join(PLANT_KEYS)}")
        types = PLANT_KEYS[k]
        if (isinstance(v, bool) and types != (bool,)) or not isinstance(v, types):
            kind = "a string" if types == (str,) else (
                "an integer" if types == (int,) else (
                    "true or false" if types == (bool,) else "a number"))
            raise _fail(source, f"data.plant.{k}", f"expected {kind}, got {v!r}")
        if isinstance(v, float) and not math.isfinite(v):
            raise _fail(source, f"data.plant.{k}", f"expected a finite number, got {v!r}")
    if "ambient_kpa" in pv and pv["ambient_kpa"] <= 0:
        raise _fail(source, "data.plant.ambient_kpa", f"must be > 0, got {pv['ambient_kpa']}")
    if "duration_s" in pv and pv["duration_s"] <= 0:
        raise _fail(source, "data.plant.duration_s", f"must be > 0, got {pv['duration_s']}")
    if "stop_s" in pv:
        if pv["stop_s"] < 0:
            raise _fail(source, "data.plant.stop_s", f"must be ≥ 0, got {pv['stop_s']}")
        if pv.get("cold_start"):
            raise _fail(source, "data.plant.stop_s", "cold_start and stop_s exclude each other "
                        "(a cold start is a stop long enough to soak)")
    return dict(pv)


def _scheme_table(source: str, scheme: Any) -> Mapping[str, Any]:
    """``[scheme]``: scheme settings (an optional ``preset`` and overrides), checked here so that
    a bad one fails when the scenario is read, not when it runs."""
    if not isinstance(scheme, Mapping):
        raise _fail(source, "scheme", "expected a [scheme] table of scheme settings")
    if scheme:
        from sfdia.scheme.settings import SchemeSettings

        sd = dict(scheme)
        preset = sd.pop("preset", None)
        try:
            base = SchemeSettings.preset(preset) if preset is not None else SchemeSettings()
            SchemeSettings.from_dict({**base.to_dict(), **sd})
        except ConfigError as exc:
            raise ConfigError(f"{source}: scheme: {exc}") from None
    return scheme


def load_scenario(
    path: str | Path,
    *,
    names: Sequence[str] | None = None,
    span: tuple[float, float] | None = None,
    ranges: Mapping[str, float] | None = None,
    check_file: bool = True,
) -> Scenario:
    """Load and validate a scenario TOML file (see the module docstring); a URL is read from
    its store (an unknown protocol, a missing backend, a missing file, a permission refused:
    one error naming it)."""
    p = remote.location(path)
    if not remote.isfile(p):
        raise ConfigError(f"{p}: no such scenario file")
    try:
        doc = tomllib.loads(remote.read_bytes(p).decode("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text (UTF-8) TOML file") from None
    return scenario_from_dict(doc, str(p), base_dir=remote.parent(p), check_file=check_file,
                              names=names, span=span, ranges=ranges)


__all__ = ["DATA_KEYS", "PLANT_KEYS", "TOP_KEYS", "Scenario", "load_scenario",
           "scenario_from_dict"]

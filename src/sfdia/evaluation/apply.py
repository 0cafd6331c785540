"""Applying a trained model to recorded logs: the validated signals, the episodes, the fault codes.

This is the block behind ``sfdia validate`` (``docs/validate.md``). Nothing is injected and nothing
is scored: a recording is taken as it is, the scheme runs over it once, and what it decided is
handed back sample by sample. Symbols are the seed's (§3.3): S the raw sensor values, V the
validated vector, A the approximation-bank estimates, R = S − G the residuals of the residual bank,
AE accommodation (sensor i replaced by A_i), LE learning enable.

* :func:`read_log` reads one recording as every other command does — tables (CSV including the
  tolerant OBD wide-CSV path, Parquet, MDF4) through :mod:`sfdia.io.formats`, CAN logs (candump
  ``.log``, ``.asc``, ``.blf``, ``.trc``, bus-logging ``.mf4``) through
  :func:`sfdia.j1939.logtable.can_log_to_table` as ``sfdia convert`` does — and puts it on the scheme's
  rate with the documented gap policy (:func:`sfdia.io.resample.resample`); every repair is in the
  table's notes.
* :func:`validate_table` runs a fresh :class:`~sfdia.scheme.Scheme` over one recording (each file
  is its own recording: filters, histories, latches and online learning start anew) and returns
  the validated table, a JSON-ready summary and the scheme's trace. A time gap inside a recording
  (the resampler produces no samples inside it) does not restart the scheme: its state carries
  over the gap, and the output has no rows inside it.
* The validated table uses the column names of the live status log of ``sfdia run``
  (:class:`sfdia.realtime.monitor.StatusRecorder`): ``<S>`` the validated value V, ``<S>_meas`` the
  raw reading; per monitored sensor ``_est`` (A), ``_res`` (R), ``_res_fast``, ``_res_slow``,
  ``_accommodated``, ``_latched``, ``_handed_back`` (0/1), plus ``_threshold`` (the episode threshold in force:
  T_slow, or the threshold schedule's / transient allowance's value at that sample) and, for a
  sensor with a J1939 SPN, ``_fmi`` (the FMI its DTC carries while accommodated, empty otherwise);
  then ``learning`` (0/1).
* Fault codes: for a configuration with SPNs (``hdde9``) each episode gets the DTC the live DM1
  would send, chosen by :func:`sfdia.j1939.fmi.choose_fmi` over the same window the live core
  uses (:mod:`sfdia.realtime.monitor`): from the estimated onset (the run of samples before the
  declaration whose filtered residual is above half its threshold) to the declaration, re-chosen
  once ``fmi_settle_s`` later over the longer window. A CAN log keeps the reason of every missing
  value (``meta["missing"]`` of :func:`sfdia.j1939.logtable.can_log_to_table`), so an episode declared
  on a missing reading gets the live core's FMI: 9 when the message stopped, 19 for error /
  not-available / reserved values or short frames (a table ``sfdia convert`` made keeps them).
  Other tables have no such reasons: a missing reading there is judged by its values like any
  other (FMI 2 when the window has no valid value).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from sfdia.errors import DataError, ModelError
from sfdia.evaluation.metrics import episodes
from sfdia.io import remote
from sfdia.io.describe import MONITORED_SUFFIXES, column, suffix_unit
from sfdia.io.load import grid_runs, on_grid, recording_runs
from sfdia.io.remote import Location, location
from sfdia.io.suffixes import (
    CAN_LOG_SUFFIXES,
    LOG_SUFFIXES,
    MDF4,
    SUMMARY_SUFFIXES,
    TABLE_ONLY_SUFFIXES,
)
from sfdia.io.table import Table
from sfdia.provenance import jsonable, versions
from sfdia.rates import check_rate
from sfdia.scheme import Model, Scheme, SchemeSettings, SchemeTrace
from sfdia.scheme.trace import concat_traces, hand_back_summary
from sfdia.signals import SensorConfig, SensorSpec

FORMAT = "sfdia-validate/1"

#: Table files read by :func:`sfdia.io.formats.read_table`; CAN logs decoded by
#: :func:`sfdia.j1939.logtable.can_log_to_table` (``.mf4``: a bus log, or a table of channels when
#: it holds no CAN frames); all of them. The lists are io.suffixes' (the one owner).
TABLE_SUFFIXES = TABLE_ONLY_SUFFIXES
CAN_SUFFIXES = CAN_LOG_SUFFIXES

#: Defaults of the live core (:class:`sfdia.realtime.monitor.CoreOptions`): the FMI window.
FMI_LOOKBACK_S = 30.0
FMI_SETTLE_S = 3.0

#: Columns of the per-episode summary CSV.
EPISODE_FIELDS = ("file", "sensor", "start_s", "end_s", "duration_s", "latched", "latched_s",
                  "invalid_samples", "spn", "fmi", "fmi_nature", "fmi_detail", "fmi_initial")


class Validated(NamedTuple):
    """What :func:`validate_table` returns: the output table, its summary, the scheme's trace."""

    table: Table
    summary: dict[str, Any]
    trace: SchemeTrace


# --- reading ------------------------------------------------------------------------------------
def check_log_path(path: str | Path) -> Location:
    """``path`` as a location (a Path; a URL's text) if it is an existing log file of a supported
    type, else one DataError (a URL: also its protocol unknown or its package missing, a
    permission refused; :mod:`sfdia.io.remote`)."""
    p = location(path)
    suf = remote.suffix(p)
    if suf.lower() not in LOG_SUFFIXES:
        raise DataError(f"{p}: unsupported file type {suf or '(no suffix)'!r}; supported: "
                        f"{', '.join(LOG_SUFFIXES)}")
    if remote.is_url(p):
        remote.check_file(str(p))
        return p
    assert isinstance(p, Path)
    if not p.exists():
        raise DataError(f"{p}: no such file")
    if p.is_dir():
        raise DataError(f"{p}: is a directory, not a log file")
    return p


def read_log(path: str | Path, config: SensorConfig, rate_hz: float, *,
             channel: str | None = None, source_address: int | None = None,
             source: str | None = None) -> Table:
    """One recording → a :class:`Table` on the ``rate_hz`` grid.

    A table file keeps every channel it has until :func:`validate_table` checks and selects the
    sensors (so a missing sensor is reported with its role); a CAN log is decoded to ``config``'s
    channels (a parameter never on the bus is an all-missing column) and starts at the first
    sample at which every sensor on the bus has a value. ``channel`` keeps one bus channel of a
    multi-channel CAN log, ``source_address`` the sensors' parameter groups of one sender
    (:func:`sfdia.j1939.logtable.can_log_to_table`). ``path`` is a local file; a URL is fetched
    to a temporary local copy first, read and deleted (:class:`sfdia.io.remote.LocalCopies`).
    ``source``: the name the log goes by when ``path`` is its local copy (its URL): the table's
    ``source`` and its errors name it.
    """
    if remote.is_url(path):
        url = str(check_log_path(path))
        with remote.LocalCopies() as copies:
            return read_log(copies.path(url), config, rate_hz, channel=channel,
                            source_address=source_address, source=source or url)
    with remote.reported_as(Path(path), source or path):
        table = _read_local_log(Path(path), config, rate_hz, channel, source_address)
    if source is not None and source != str(path):
        _rename_source(table, str(path), source)
    return table


def _rename_source(table: Table, local: str, source: str) -> None:
    """A table read from ``local``, the copy of ``source``, names ``source`` (meta, notes)."""
    remote.rename_source(table.meta, table.notes, local, source)


def _read_local_log(p: Path, config: SensorConfig, rate_hz: float, channel: str | None,
                    source_address: int | None) -> Table:
    """:func:`read_log` of a local file."""
    from sfdia.io.formats import read_table
    from sfdia.io.resample import resample

    check_log_path(p)
    suf = p.suffix.lower()
    if suf in CAN_SUFFIXES or suf == MDF4:
        from sfdia.io.canlog import read_can_log
        from sfdia.j1939.logtable import can_log_to_table

        frames = read_can_log(p, channel=channel) if suf != MDF4 else _mf4_frames(p, channel)
        if frames is not None:
            table = _from_first_complete(
                can_log_to_table(frames, config, rate_hz=rate_hz, source_address=source_address),
                config)
            table.meta.setdefault("source", str(p))
            # decoded from a bus: each reading in its parameter's raw steps (validate_table)
            table.meta["quantised"] = True
            return table
    table = read_table(p)
    if not on_grid(table.t, rate_hz):
        table = resample(table, rate_hz)
    table.meta.setdefault("source", str(p))
    return table


def _mf4_frames(p: Path, channel: str | None):
    """The CAN frames of an MF4 bus log; None for an MF4 of channels (read as a table)."""
    from sfdia.io.canlog import read_can_log

    frames = read_can_log(p, "mf4", channel=channel)
    return frames if len(frames) else None


def _from_first_complete(table: Table, config: SensorConfig) -> Table:
    """A decoded capture from the first sample at which every sensor on the bus has sent a value,
    as ``sfdia run`` starts its scheme (the parameter groups arrive at their own rates: at the
    first frame most sensors have no value yet). A sensor never seen does not hold it up."""
    X = table.array(config.names)
    seen = np.isfinite(X)
    have = seen.any(axis=0)
    if not have.any():
        return table
    k0 = int(max(np.argmax(seen[:, c]) for c in np.flatnonzero(have)))
    if k0 == 0:
        return table
    t = table.t
    notes = [*table.notes, f"the first {t[k0] - t[0]:g} s ({k0} samples), before every sensor "
                           "on the bus had sent a value, left out (as sfdia run starts the scheme)"]
    return Table(table.frame.slice(k0), dict(table.units), notes, dict(table.meta))


# --- checks -------------------------------------------------------------------------------------
def check_sensors(table: Table, config: SensorConfig, source: str) -> None:
    """Raise one :class:`DataError` naming every sensor the model needs that ``table`` lacks
    (with its role), every unit that contradicts the configuration, and every trusted sensor
    without a single valid value (the estimates are built from the trusted sensors; a monitored
    sensor that is never valid is simply accommodated throughout)."""
    from sfdia.io.formats import same_unit

    missing = [s for s in config if s.name not in table.channels]
    problems = []
    if missing:
        problems.append("lacks sensor(s) the model needs: "
                        + ", ".join(f"{s.name} ({s.role})" for s in missing))
    units = [f"{s.name} is in {table.units[s.name]!r}, the model expects {s.unit!r}"
             for s in config if s.name in table.channels and table.units.get(s.name)
             and not same_unit(table.units[s.name], s.unit)]
    problems.extend(units)
    present = [s for s in config if s.name in table.channels and not s.monitored]
    hint = ""
    if present:
        X = table.array([s.name for s in present])
        dead = [s.name for k, s in enumerate(present) if not np.isfinite(X[:, k]).any()]
        if dead:
            problems.append(f"trusted sensor(s) {', '.join(dead)} never have a valid value "
                            "(the estimates need them)")
            hint = (f"this model's configuration {config.name!r} does not fit this recording: "
                    f"`sfdia info {source}` lists what it carries, `sfdia config --from-log "
                    f"{source} -o CONFIG.toml` builds a configuration of its sensors to train a "
                    "model with (docs/real-data.md, 'A real truck')")
    if problems:
        have = f"; it has: {', '.join(table.channels)}" if missing else ""
        raise DataError(f"{source}: " + "; ".join(problems) + have + (f". Next: {hint}" if hint
                                                                          else ""))


def model_identity(model_dir: str | Path) -> dict[str, Any]:
    """What identifies a model directory: its path, its manifest's format and configuration, the
    thresholds' method, the sfdia version that wrote it and a SHA-256 of its two files. A URL
    is hashed from its local copy (:func:`sfdia.training.bundle.local_model_dir`) and keeps its
    URL as ``path``."""
    if remote.is_url(model_dir):
        from sfdia.training.bundle import local_model_dir

        return {**model_identity(local_model_dir(model_dir)), "path": str(model_dir)}
    d = Path(model_dir)
    mf = d / "manifest.json"
    try:
        doc = json.loads(mf.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ModelError(f"{mf}: cannot read the manifest ({exc})") from None
    h = hashlib.sha256()
    for name in ("manifest.json", "networks.npz"):
        with open(d / name, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    th = doc.get("thresholds") or {}
    return {
        "path": str(d),
        "format": doc.get("format"),
        "config": (doc.get("config") or {}).get("config", {}).get("name"),
        "rate_hz": doc.get("rate_hz"),
        "thresholds_method": th.get("method"),
        "written_by": (doc.get("versions") or {}).get("sfdia"),
        "sha256": h.hexdigest(),
    }


# --- the run ------------------------------------------------------------------------------------
def run_recording(scheme: Scheme, S: np.ndarray, t: np.ndarray) -> SchemeTrace:
    """One recording through a fresh ``scheme``, segment after segment (state kept over gaps):
    :meth:`Scheme.run_recording <sfdia.scheme.Scheme.run_recording>`."""
    return scheme.run_recording(S, t)


def episode_threshold(trace: SchemeTrace) -> np.ndarray:
    """(n, k) the episode threshold in force: ``T_slow_eff`` where it is recorded, else T_slow."""
    if trace.T_slow_eff is not None:
        return np.asarray(trace.T_slow_eff, dtype=np.float64)
    return np.broadcast_to(np.asarray(trace.T_slow, dtype=np.float64), trace.A.shape).copy()


def invalid_mask(S: np.ndarray, config: SensorConfig) -> np.ndarray:
    """(n, m) True where a reading is invalid: missing or outside the sensor's valid range."""
    lo = np.array([s.lo for s in config])
    hi = np.array([s.hi for s in config])
    with np.errstate(invalid="ignore"):
        return ~np.isfinite(S) | (S < lo) | (S > hi)


def reason_at(runs: Sequence[Sequence[float]] | None, t: float, tol: float):
    """The :class:`~sfdia.j1939.codec.Reason` of a missing value at time ``t`` from a CAN log's
    runs (``[t_start, t_end, code]``, see :func:`sfdia.j1939.logtable.missing_runs`); ``OK`` where no
    run covers ``t`` (within ``tol``)."""
    from sfdia.j1939.codec import Reason

    for a, b, code in runs or ():
        if a - tol <= t <= b + tol:
            try:
                return Reason(int(code))
            except ValueError:
                return Reason.OK  # a code this version does not know: judged by the values
    return Reason.OK


def episode_fmi(spec: SensorSpec, t: np.ndarray, y: np.ndarray, a: np.ndarray, rf: np.ndarray,
                rs: np.ndarray, T_fast: float, T_slow: float, start: int, end: int,
                rate_hz: float, *, lookback_s: float = FMI_LOOKBACK_S,
                settle_s: float = FMI_SETTLE_S, reason=None) -> tuple[Any, Any, int | None]:
    """The FMI the live core chooses for an episode [start, end) of one monitored sensor.

    Long on purpose: one sensor's arrays and thresholds as FmiTracker takes them, and the live
    core's FMI window by name.

    ``y`` the raw readings, ``a`` the estimates, ``rf``/``rs`` the filtered residuals of the whole
    recording; ``reason`` why the reading at the declaration is missing, if it is and that is
    known (:func:`reason_at`; default ``Reason.OK``: judged by the values). Returns (choice at
    the declaration, choice in force at the episode's end, index of the sample where it was
    re-chosen or None), :class:`~sfdia.j1939.fmi.FmiChoice` each, exactly as
    :class:`sfdia.realtime.monitor.ValidationCore` does on a live bus."""
    from sfdia.j1939.codec import Reason
    from sfdia.j1939.fmi import FmiTracker

    # the live core's tracker, fed the samples it would hold at the declaration, then onwards
    trk = FmiTracker(spec, T_fast, T_slow, rate_hz, lookback_s, settle_s)
    for j in range(max(start + 1 - trk.n, 0), start + 1):
        trk.push(t[j], y[j], a[j], rf[j], rs[j])
    first = trk.declare(t[start], Reason.OK if reason is None else reason)
    settled, at = first, None
    for j in range(start, end):
        if j > start:
            trk.push(t[j], y[j], a[j], rf[j], rs[j])
        if trk.frozen:
            break
        c = trk.update(t[j])
        if trk.frozen:
            settled, at = c, j
            break
    return first, settled, at


def _s(x: float) -> float:
    return round(float(x), 6)


class _Decisions(NamedTuple):
    """A trace's per-sample decisions as arrays: ``thr`` the episode threshold in force, ``bad``
    the invalid readings (n × sensors), ``AE``/``LAT``/``HB`` accommodated, latched, handed back
    (n × monitored, bool)."""

    thr: np.ndarray
    bad: np.ndarray
    AE: np.ndarray
    LAT: np.ndarray
    HB: np.ndarray

    @classmethod
    def of(cls, trace: SchemeTrace, config: SensorConfig) -> _Decisions:
        LAT = np.asarray(trace.latched, dtype=bool)
        HB = (np.zeros_like(LAT) if trace.handed_back is None
              else np.asarray(trace.handed_back, dtype=bool))
        return cls(episode_threshold(trace), invalid_mask(trace.S, config),
                   np.asarray(trace.AE, dtype=bool), LAT, HB)


class _FmiWindow(NamedTuple):
    """Where fault codes come from: ``spn_cfg`` the configuration with the SPNs, ``missing`` a CAN
    log's reasons for missing values, the live core's FMI window (``lookback_s``, ``settle_s``)."""

    spn_cfg: SensorConfig
    missing: Mapping[str, Any]
    lookback_s: float
    settle_s: float


def validate_table(
    model: Model,
    table: Table,
    *,
    settings: SchemeSettings | None = None,
    rate_hz: float | None = None,
    source: str | None = None,
    config: SensorConfig | None = None,
    hygiene: bool = False,
    model_info: Mapping[str, Any] | None = None,
    fmi_lookback_s: float = FMI_LOOKBACK_S,
    fmi_settle_s: float = FMI_SETTLE_S,
    scheme: Scheme | None = None,
    continued: bool = False,
) -> Validated:
    """Run the scheme of ``model`` over one recording and return the validated table, a summary
    and the trace.

    ``table`` needs the model's sensors (other channels are ignored); it is resampled to the
    scheme's rate (``rate_hz``, default the model's) if it is not on that grid. ``settings``
    override the model's scheme settings. ``config`` gives the SPNs of the fault codes (default:
    the model's configuration). ``hygiene`` adds the real-data hygiene findings
    (:func:`sfdia.io.hygiene.check`) to the summary; they do not change any decision.
    ``model_info`` (e.g. :func:`model_identity`) goes into the provenance.

    ``scheme``: run this :class:`~sfdia.scheme.Scheme` (of ``model``, at the rate) instead of a
    fresh one; with ``continued`` the recording is the next trip of the engine the scheme last
    ran on: :meth:`Scheme.restart <sfdia.scheme.Scheme.restart>` (filters, histories, warm-up and
    decisions anew; the online corrections and adapted networks kept) and run from that state
    (``sfdia validate --by-vehicle``). ``settings`` are then the scheme's own.
    """
    if model.thresholds is None:
        raise ModelError("the model has no thresholds yet: run `sfdia tune` on it first")
    cfg = model.config
    src = source or str(table.meta.get("source", "data"))
    rate = check_rate(rate_hz or model.rate_hz, error=DataError)
    fw = _FmiWindow(config or cfg, table.meta.get("missing") or {}, fmi_lookback_s, fmi_settle_s)
    table, notes = _on_model_grid(table, cfg, src, rate)
    resumed = scheme is not None and continued
    scheme = _scheme_at(model, settings, scheme, src, rate)
    notes.extend(_stuck_check_notes(table, scheme))
    S, t = table.array(cfg.names), table.t
    if resumed:
        scheme.restart()
        trace = concat_traces([scheme.run(S[a:b], t[a:b], reset=False)
                               for a, b in recording_runs(t, rate)])
    else:
        trace = run_recording(scheme, S, t)
    dec = _Decisions.of(trace, cfg)
    cols, units, fmi_cols = _output_columns(trace, dec, cfg, fw.spn_cfg)
    eps, per_sensor = _episodes_and_sensors(trace, dec, t, cfg, fw, fmi_cols, rate)
    summary = _run_summary(trace, dec, table, cfg, fw.spn_cfg, src=src, rate=rate,
                           per_sensor=per_sensor, eps=eps, notes=notes, hygiene=hygiene)
    provenance = {
        "format": FORMAT,
        "versions": versions(),
        "model": dict(model_info) if model_info is not None else None,
        # the thresholds in force (their calibration details stay in the model's manifest)
        "thresholds": {k: v for k, v in model.thresholds.to_dict(cfg.monitored).items()
                       if k != "details"},
        "settings": scheme.settings.to_dict(),
        "rate_hz": rate,
        "input": src,
        "fmi": {"lookback_s": fw.lookback_s, "settle_s": fw.settle_s,
                "config": fw.spn_cfg.name} if fmi_cols else None,
    }
    out_notes = [*notes, f"validated by sfdia at {rate:g} Hz"
                 + (f" with the model {model_info['path']}" if model_info else "")
                 + f": {len(eps)} accommodation episode(s)"]
    from sfdia.io.describe import describe_columns

    meta = {"provenance": jsonable(provenance, strict=False),
            "input_meta": jsonable(table.meta, strict=False), "rate_hz": rate,
            # what each column is: the MF4 channel comments, the CSV sidecar
            "channel_info": describe_columns(cols, fw.spn_cfg, source=f"sfdia validate of {src}")}
    out = Table.from_arrays(t, cols, units, out_notes, meta)
    return Validated(out, jsonable(summary, strict=False), trace)


def _on_model_grid(table: Table, cfg: SensorConfig, src: str,
                   rate: float) -> tuple[Table, list[str]]:
    """``table`` reduced to the model's sensors and put on the scheme's grid, with its notes (and
    one naming the channels left out); one DataError for a recording the scheme cannot run on."""
    from sfdia.io.resample import resample

    if len(table) == 0:
        raise DataError(f"{src}: no samples")
    check_sensors(table, cfg, src)
    names = cfg.names
    extra = [c for c in table.channels if c not in names]
    table = _only(table, names)
    if not on_grid(table.t, rate):
        table = resample(table, rate)
    if len(table) < 2:
        raise DataError(f"{src}: {len(table)} sample(s) at {rate:g} Hz; at least 2 are needed "
                        "(is the rate too low for the log's length?)")
    notes = list(table.notes)
    if extra:
        notes.append(f"kept the {len(names)} sensors of the model; not used: {', '.join(extra)}")
    return table, notes


def _scheme_at(model: Model, settings: SchemeSettings | None, scheme: Scheme | None, src: str,
               rate: float) -> Scheme:
    """A fresh scheme of ``model`` at ``rate`` (``settings`` or the model's), or the one carried
    over, which must run at that rate."""
    if scheme is None:
        return Scheme(model, settings or model.settings, rate_hz=rate)
    if abs(scheme.rate_hz - rate) > 1e-9 * rate:
        raise DataError(f"{src}: the scheme carried over runs at {scheme.rate_hz:g} Hz, the "
                        f"log at {rate:g} Hz")
    return scheme


def _stuck_check_notes(table: Table, scheme: Scheme) -> list[str]:
    """For a quantised recording (a bus log), the stuck-at check turned off where it was calibrated
    on continuous readings; the note saying so, if any."""
    if not table.meta.get("quantised"):
        return []
    # as the live core does on the bus: a stuck-at check calibrated on continuous readings
    # would take a quantised reading's flat stretch for a frozen sensor
    off = scheme.disable_stuck_check(scheme.thresholds.stuck_on_continuous())
    if not off:
        return []
    return [f"stuck-at check off for {', '.join(off)}: calibrated on readings that "
            "never repeated, and a bus log's readings are quantised"]


def _output_columns(trace: SchemeTrace, dec: _Decisions, cfg: SensorConfig,
                    spn_cfg: SensorConfig
                    ) -> tuple[dict[str, np.ndarray], dict[str, str], dict[str, np.ndarray]]:
    """The validated table's columns and units (the status log's names), and the ``_fmi``
    columns of the sensors with an SPN (all NaN, filled in per episode)."""
    n = trace.n
    cols: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    for c, s in enumerate(cfg.sensors):
        cols[s.name], units[s.name] = trace.V[:, c], s.unit
        cols[column(s.name, "meas")], units[column(s.name, "meas")] = trace.S[:, c], s.unit
    fmi_cols: dict[str, np.ndarray] = {}
    for i, name in enumerate(cfg.monitored):
        u = cfg[name].unit
        # the status log's columns (io.describe.MONITORED_SUFFIXES, in its order), then the
        # threshold in force
        arrays = (trace.A[:, i], trace.R[:, i], trace.R_fast[:, i], trace.R_slow[:, i],
                  dec.AE[:, i].astype(np.float64), dec.LAT[:, i].astype(np.float64),
                  dec.HB[:, i].astype(np.float64), dec.thr[:, i])
        for suffix, arr in zip((*MONITORED_SUFFIXES, "threshold"), arrays, strict=True):
            cols[column(name, suffix)], units[column(name, suffix)] = arr, suffix_unit(suffix, u)
        if spn_cfg[name].spn is not None:
            fmi_cols[name] = np.full(n, np.nan)
            cols[column(name, "fmi")], units[column(name, "fmi")] = fmi_cols[name], "-"
    cols["learning"], units["learning"] = np.asarray(trace.learning, np.float64), "-"
    return cols, units, fmi_cols


def _episodes_and_sensors(trace: SchemeTrace, dec: _Decisions, t: np.ndarray, cfg: SensorConfig,
                          fw: _FmiWindow, fmi_cols: dict[str, np.ndarray], rate: float
                          ) -> tuple[list[dict[str, Any]], dict[str, dict[str, Any]]]:
    """Every accommodation episode (in time order) with its fault code, and the per-sensor
    summary, over the recording's times ``t``; the episodes' FMIs are written into
    ``fmi_cols``."""
    n, mon = trace.n, cfg.monitored
    eps: list[dict[str, Any]] = []
    per_sensor: dict[str, dict[str, Any]] = {}
    for i, name in enumerate(mon):
        c = cfg.index(name)
        sens_eps = [_episode(trace, dec, t, (i, c, name), e, fw, fmi_cols, rate)
                    for e in episodes(t, dec.AE[:, i])]
        first_lat = np.flatnonzero(dec.LAT[:, i])
        with np.errstate(invalid="ignore"):
            ratio = np.abs(trace.R_slow[:, i]) / dec.thr[:, i]
        fin_r = ratio[np.isfinite(ratio)]
        per_sensor[name] = {
            "role": "monitored",
            "episodes": len(sens_eps),
            "accommodated_samples": int(dec.AE[:, i].sum()),
            "accommodated_share": float(dec.AE[:, i].mean()) if n else 0.0,
            "latched": bool(first_lat.size),
            "latched_s": _s(t[first_lat[0]]) if first_lat.size else None,
            "invalid_samples": int(dec.bad[:, c].sum()),
            "peak_slow_ratio": float(fin_r.max()) if fin_r.size else None,
            "spn": fw.spn_cfg[name].spn,
        }
        eps.extend(sens_eps)
    for c, s in enumerate(cfg.sensors):
        if not s.monitored:
            per_sensor[s.name] = {"role": "trusted", "invalid_samples": int(dec.bad[:, c].sum()),
                                  "spn": fw.spn_cfg[s.name].spn}
    eps.sort(key=lambda d: (d["start_s"], mon.index(d["sensor"])))
    return eps, per_sensor


def _episode(trace: SchemeTrace, dec: _Decisions, t: np.ndarray, sensor: tuple[int, int, str],
             e: Any, fw: _FmiWindow, fmi_cols: dict[str, np.ndarray],
             rate: float) -> dict[str, Any]:
    """One episode ``e`` of a monitored sensor (``sensor``: its index among the monitored, its
    column, its name): its times, latch and invalid readings, and for a sensor with an SPN the
    live core's FMI (written into ``fmi_cols`` too)."""
    i, c, name = sensor
    n, dt = trace.n, 1.0 / rate
    spec = fw.spn_cfg[name]
    end = e.end_idx if e.end_idx is not None else n
    lat = np.flatnonzero(dec.LAT[e.start_idx:end, i])
    d: dict[str, Any] = {
        "sensor": name, "start_s": e.start_s, "end_s": e.end_s,
        "duration_s": _s((t[end - 1] + dt if e.end_idx is None else t[end]) - t[e.start_idx]),
        "latched": bool(lat.size),
        "latched_s": _s(t[e.start_idx + lat[0]]) if lat.size else None,
        "invalid_samples": int(dec.bad[e.start_idx:end, c].sum()),
    }
    if spec.spn is not None:
        why = (reason_at(fw.missing.get(name), float(t[e.start_idx]), 0.5 * dt)
               if not math.isfinite(trace.S[e.start_idx, c]) else None)
        first, fin, at = episode_fmi(
            spec, t, trace.S[:, c], trace.A[:, i], trace.R_fast[:, i], trace.R_slow[:, i],
            float(trace.T_fast[i]), float(trace.T_slow[i]), e.start_idx, end, rate,
            lookback_s=fw.lookback_s, settle_s=fw.settle_s, reason=why)
        col = fmi_cols[name]
        col[e.start_idx:end] = first.fmi
        if at is not None:
            col[at:end] = fin.fmi
        d.update(spn=spec.spn, fmi=fin.fmi, fmi_nature=fin.nature.value,
                 fmi_detail=fin.detail, fmi_initial=first.fmi)
    return d


def _run_summary(trace: SchemeTrace, dec: _Decisions, table: Table, cfg: SensorConfig,
                 spn_cfg: SensorConfig, *, src: str, rate: float,
                 per_sensor: dict[str, dict[str, Any]], eps: list[dict[str, Any]],
                 notes: list[str], hygiene: bool) -> dict[str, Any]:
    """The recording's summary: its grid, the per-sensor lines, the episodes, hand-backs and
    notes, and where they apply the commissioning, electrical range and hygiene findings."""
    t, n, names = table.t, trace.n, cfg.names
    segs = grid_runs(t, rate)
    summary: dict[str, Any] = {
        "file": src,
        "samples": int(n),
        "start_s": _s(t[0]),
        "duration_s": _s(n * (1.0 / rate)),
        "rate_hz": rate,
        "time_gaps": len(segs) - 1,
        "sensors": list(names),
        "monitored": list(cfg.monitored),
        "accommodated": bool(dec.AE.any()),
        "learning_share": float(np.mean(trace.learning)) if n else 0.0,
        "per_sensor": {s: per_sensor[s] for s in names},
        "episodes": eps,
        # suspect sensors passed on unreplaced while the inputs were outside the training domain
        "hand_backs": hand_back_summary(trace.hand_backs()),
        "notes": notes,
    }
    if trace.commissioning is not None:  # settings.commission_s: the corrections and coverage
        summary["commissioning"] = dict(trace.commissioning)
    tfs = spn_cfg.electrical
    if tfs:  # [sensors.X.electrical] with limits: the voltage range check, apart from R (FMI 3/4)
        from sfdia.electrical import range_check

        summary["electrical"] = {
            "transfer_functions": {k: tf.to_dict() for k, tf in tfs.items()},
            "sfdia": range_check(tfs, list(names), t, trace.S)}
    if hygiene:
        from sfdia.io.hygiene import check

        rep = check(table, cfg)
        summary["hygiene"] = rep.to_dict()
        summary["hygiene"]["notes"] = rep.notes()
    return summary


class FileJob(NamedTuple):
    """One log for :func:`validate_file`: where it is, where its table goes, its plots folder
    (each a local path or a URL), and ``local``: a local copy of a URL ``log`` to read instead
    of fetching it again (:class:`sfdia.io.remote.LocalCopies`)."""

    log: Location
    output: Location
    plots: Location | None = None
    local: Path | None = None


def validate_file(model: Model, job: FileJob, *, config: SensorConfig, rate_hz: float,
                  settings: SchemeSettings | None = None, channel: str | None = None,
                  source_address: int | None = None, hygiene: bool = False,
                  model_info: Mapping[str, Any] | None = None, scheme: Scheme | None = None,
                  continued: bool = False, record: Mapping[str, Any] | None = None
                  ) -> dict[str, Any]:
    """Read one log, validate it (:func:`validate_table`; ``scheme``, ``continued`` as there),
    write its plots (with ``job.plots``) and then its table (atomically, last: a table that
    exists is complete with its plots); returns its summary with ``output`` (and ``plots``)
    added. ``record``: stored in the table's metadata as ``validate_job`` with the summary
    (``sfdia validate --resume`` reads it back)."""
    from sfdia.io.formats import write_table

    table = read_log(job.local or job.log, config, rate_hz, channel=channel,
                     source_address=source_address, source=str(job.log))
    res = validate_table(model, table, settings=settings, rate_hz=rate_hz, source=str(job.log),
                         config=config, hygiene=hygiene, model_info=model_info, scheme=scheme,
                         continued=continued)
    s = dict(res.summary)
    s["output"] = str(job.output)
    if job.plots is not None:
        from sfdia.evaluation.plots import write_plots

        with remote.staged_folder(job.plots) as folder:  # a URL: uploaded once all are drawn
            drawn = write_plots(res.trace, folder,
                                units={x.name: x.unit for x in model.config.sensors})
        s["plots"] = [str(remote.join(job.plots, *Path(p).relative_to(folder).parts))
                      for p in drawn]
    out = res.table
    if record is not None:
        out.meta["validate_job"] = jsonable({**dict(record), "summary": s}, strict=False)
    write_table(out, job.output)
    return s


def _only(table: Table, names: Sequence[str]) -> Table:
    from sfdia.io.table import TIME

    return Table(table.frame.select([TIME, *names]), {n: table.units.get(n, "") for n in names},
                 list(table.notes), dict(table.meta))


# --- the summary file ---------------------------------------------------------------------------
def build_summary(files: Sequence[Mapping[str, Any]], *, model_info: Mapping[str, Any] | None,
                  settings: SchemeSettings, rate_hz: float,
                  extra: Mapping[str, Any] | None = None,
                  failed: Sequence[Mapping[str, str]] = ()) -> dict[str, Any]:
    """The summary document over every file (``sfdia-validate/1``); ``failed``: the logs that
    could not be validated (``{"file", "error"}``, ``sfdia validate --keep-going``)."""
    doc: dict[str, Any] = {
        "format": FORMAT,
        "files": [dict(f) for f in files],
        "failed": [dict(f) for f in failed],
        "accommodated": any(f["accommodated"] for f in files),
        "episodes": sum(len(f["episodes"]) for f in files),
        "hand_backs": sum(f.get("hand_backs", {}).get("count", 0) for f in files),
        "provenance": {"versions": versions(), "model": dict(model_info) if model_info else None,
                       "settings": settings.to_dict(), "rate_hz": rate_hz, **dict(extra or {})},
    }
    return jsonable(doc)


def summary_csv(doc: Mapping[str, Any]) -> str:
    """The summary as CSV text: a header line and one row per episode (:data:`EPISODE_FIELDS`;
    an empty cell for "none", ``true``/``false`` for flags). A file without episodes has no row:
    the files, their accommodated shares and the logs that failed are in the sidecar
    (:func:`write_summary`)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=EPISODE_FIELDS, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for f in doc["files"]:
        for e in f["episodes"]:
            w.writerow({k: _cell(e.get(k)) for k in EPISODE_FIELDS if k != "file"}
                       | {"file": f["file"]})
    return buf.getvalue()


def _cell(v: Any) -> Any:
    """A CSV cell: empty for None, ``true``/``false`` for flags."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    return v




def summary_rows(doc: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The fleet table of a summary: one row per log — the validated ones (``status`` ``ok``, or
    ``resumed`` when ``sfdia validate --resume`` kept its output), then those that failed
    (``status`` ``failed`` with the ``error``). Per monitored sensor ``<M>_episodes``,
    ``<M>_accommodated_share``, ``<M>_latched_s`` and ``<M>_peak_slow_ratio``; the DTCs of the
    log's episodes as ``SPN/FMI`` text in ``dtcs``."""
    resumed = set(doc.get("provenance", {}).get("resumed", []))
    mon: list[str] = []
    for f in doc["files"]:
        mon.extend(m for m in f["monitored"] if m not in mon)
    rows = []
    for f in doc["files"]:
        ps = f["per_sensor"]
        row: dict[str, Any] = {
            "file": f["file"], "vehicle": f.get("vehicle"), "output": f.get("output"),
            "status": "resumed" if f["file"] in resumed else "ok", "error": None,
            "samples": f["samples"], "start_s": f["start_s"], "duration_s": f["duration_s"],
            "rate_hz": f["rate_hz"], "time_gaps": f["time_gaps"],
            "episodes": len(f["episodes"]), "accommodated": f["accommodated"],
            "hand_backs": f.get("hand_backs", {}).get("count"),
            "hand_back_samples": f.get("hand_backs", {}).get("samples"),
            "latched": any(ps[m].get("latched") for m in f["monitored"]),
            "learning_share": f["learning_share"],
            "dtcs": " ".join(sorted({f"{e['spn']}/{e['fmi']}" for e in f["episodes"]
                                     if "spn" in e})) or None,
        }
        for m in mon:
            p = ps.get(m) or {}
            row[f"{m}_episodes"] = p.get("episodes")
            row[f"{m}_accommodated_share"] = p.get("accommodated_share")
            row[f"{m}_latched_s"] = p.get("latched_s")
            row[f"{m}_peak_slow_ratio"] = p.get("peak_slow_ratio")
        rows.append(row)
    for f in doc.get("failed", []):
        rows.append({"file": f["file"], "vehicle": f.get("vehicle"), "output": None,
                     "status": "failed", "error": f["error"]})
    return rows


def _summary_parquet(doc: Mapping[str, Any], tmp: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = summary_rows(doc)
    cols: list[str] = []
    for r in rows:
        cols.extend(k for k in r if k not in cols)
    types = {"file": pa.string(), "vehicle": pa.string(), "output": pa.string(),
             "status": pa.string(), "error": pa.string(), "dtcs": pa.string(),
             "samples": pa.int64(), "time_gaps": pa.int64(), "episodes": pa.int64(),
             "hand_backs": pa.int64(), "hand_back_samples": pa.int64(),
             "accommodated": pa.bool_(), "latched": pa.bool_()}
    fields = [pa.field(c, types.get(c, pa.int64() if c.endswith("_episodes")
                                    else pa.float64())) for c in cols]
    meta = {k: v for k, v in doc.items() if k not in ("files", "failed")}
    schema = pa.schema(fields, metadata={"sfdia": json.dumps(jsonable(meta))})
    pq.write_table(pa.Table.from_pylist([{c: r.get(c) for c in cols} for r in rows],
                                        schema=schema), tmp)


def write_summary(path: str | Path, doc: Mapping[str, Any]) -> Location:
    """Write the summary atomically: ``.json`` (strict JSON), ``.csv`` (one row per episode; the
    whole document in the sidecar ``FILE.csv.meta.json``, written before the CSV is renamed, as
    :func:`sfdia.io.formats.write_csv_sidecar` does for tables) or ``.parquet`` (one row per
    log, :func:`summary_rows`; the rest of the document as JSON in the schema metadata
    ``sfdia``)."""
    from sfdia.io.atomic import atomic_path, write_text_atomic

    p = location(path)  # a URL too: written locally, uploaded once complete
    suf = remote.suffix(p).lower()
    if suf == ".json":
        text = json.dumps(jsonable(doc), indent=2, allow_nan=False) + "\n"
    elif suf == ".csv":
        from sfdia.io.formats import write_csv_sidecar

        with atomic_path(p) as tmp:
            tmp.write_text(summary_csv(doc), encoding="utf-8")
            write_csv_sidecar({"columns": list(EPISODE_FIELDS), **jsonable(doc)}, tmp, p)
        return p
    elif suf == ".parquet":
        with atomic_path(p) as tmp:
            _summary_parquet(doc, tmp)
        return p
    else:
        raise DataError(f"{p}: summary file type {remote.suffix(p) or '(none)'!r}; allowed: "
                        f"{', '.join(SUMMARY_SUFFIXES)}")
    write_text_atomic(p, text)
    return p


__all__ = [
    "CAN_SUFFIXES", "EPISODE_FIELDS", "FORMAT", "LOG_SUFFIXES", "SUMMARY_SUFFIXES",
    "TABLE_SUFFIXES", "Validated", "build_summary", "check_sensors", "episode_fmi",
    "episode_threshold", "invalid_mask", "model_identity", "read_log", "run_recording",
    "summary_csv", "summary_rows", "validate_table",
    "write_summary",
]

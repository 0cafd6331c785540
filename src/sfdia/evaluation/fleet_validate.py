"""``sfdia validate`` as tasks of the execution layer (:mod:`sfdia.fleet.executor`).

A task is one log, or with ``carry`` (``--by-vehicle``) the logs of one vehicle in time order:
one scheme runs them one after the other, restarted between them as a new trip of the same
engine (:meth:`sfdia.scheme.Scheme.restart`), so what online learning taught it carries over.
Every log's table is written atomically by :func:`sfdia.evaluation.apply.validate_file`, with a
record in its metadata (``validate_job``): the SHA-256 of the input's content, a key over
everything that decides the output (input content, model, settings, rate, configuration,
options; with ``carry`` also the key of the vehicle's previous log) and the log's summary.
``--resume`` keeps an output whose record has the same key and reads its summary back instead
of validating the log again.

Everything a task needs travels with it (:class:`ValidateSpec`, :class:`LogJob`: paths and
small settings); the model is loaded once per worker process from ``model_dir`` (a shared file
system on a real cluster, or a URL fetched once per worker process, ``docs/fleet.md``).

Logs, outputs, plots and the model may be fsspec URLs (:mod:`sfdia.io.remote`): a task opens them
itself, with the credentials of its worker's environment and fsspec configuration and the
``storage_options`` of the run. A remote log is fetched once to a local temporary file, hashed on
the way, validated from there and deleted; its outputs are written locally and uploaded whole.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sfdia.errors import ModelError, SfdiaError
from sfdia.io import remote
from sfdia.io.remote import Location
from sfdia.scheme import Model, SchemeSettings
from sfdia.signals import SensorConfig

#: Version of the ``validate_job`` record (a change of it invalidates every record for --resume).
RECORD_FORMAT = "sfdia-validate-job/1"

_MODELS: dict[tuple[str, str], Model] = {}


@dataclass(frozen=True)
class ValidateSpec:
    """What every task of one ``sfdia validate`` run shares."""

    model_dir: str
    model_info: dict[str, Any]
    config: SensorConfig
    rate_hz: float
    settings: SchemeSettings | None = None
    channel: str | None = None
    source_address: int | None = None
    hygiene: bool = False
    resume: bool = False
    carry: bool = False
    #: fsspec storage options of the URLs (``--storage-option``), as (key, value) pairs; the
    #: credentials are better left to the workers' environment (docs/fleet.md)
    storage_options: tuple[tuple[str, Any], ...] = ()


@dataclass(frozen=True)
class LogJob:
    """One log: its place in the command line, where it is and where its outputs go (local
    paths or URLs)."""

    index: int
    log: Location
    output: Location
    plots: Location | None = None
    vehicle: str | None = None


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's content (a URL's streamed, :func:`sfdia.io.remote.sha256`)."""
    if remote.is_url(path):
        return remote.sha256(path)
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def remember_model(spec: ValidateSpec, model: Model) -> None:
    """Use ``model`` (already loaded) for the tasks of ``spec`` run in this process."""
    _MODELS[(spec.model_dir, spec.model_info["sha256"])] = model


def model_of(spec: ValidateSpec) -> Model:
    """The model of ``spec``, loaded once per process (keyed by path and content hash). A URL
    is fetched once per process; a model that changed there since the run began is refused."""
    key = (spec.model_dir, spec.model_info["sha256"])
    if key not in _MODELS:
        from sfdia.training import load_model

        if remote.is_url(spec.model_dir):
            from sfdia.training.bundle import MODEL_FILES, local_model_dir

            remote.set_storage_options(dict(spec.storage_options))
            local_model_dir(spec.model_dir)
            got = remote.fetch_folder(spec.model_dir, MODEL_FILES, "models").sha256
            if got != spec.model_info["sha256"]:
                raise ModelError(f"{spec.model_dir}: the model changed since this run began "
                                 f"(SHA-256 {got[:12]}…, the run's {spec.model_info['sha256'][:12]}"
                                 "…); run the command again")
        _MODELS[key] = load_model(spec.model_dir)
    return _MODELS[key]


def warmup(spec: ValidateSpec) -> None:
    """Load the model and run its compiled scheme over a few samples (numba's kernels loaded
    from their cache), so a worker's first log does not pay it."""
    import numpy as np

    from sfdia.scheme import Scheme

    remote.set_storage_options(dict(spec.storage_options))
    model = model_of(spec)
    cfg = model.config
    mid = np.array([(s.lo + s.hi) / 2 if np.isfinite(s.lo + s.hi) else 0.0 for s in cfg])
    n = 20
    Scheme(model, spec.settings, rate_hz=spec.rate_hz).run(
        np.tile(mid, (n, 1)), np.arange(n) / spec.rate_hz)


def _key(spec: ValidateSpec, job: LogJob, input_sha: str, prev: str | None) -> str:
    from sfdia import __version__
    from sfdia.signals import config_to_toml

    model = model_of(spec)
    st = spec.settings or model.settings
    doc = {"format": RECORD_FORMAT, "sfdia": __version__, "input_sha256": input_sha,
           "model_sha256": spec.model_info["sha256"], "settings": st.to_dict(),
           "rate_hz": spec.rate_hz, "config": config_to_toml(spec.config),
           "channel": spec.channel, "source_address": spec.source_address,
           "hygiene": spec.hygiene, "plots": None if job.plots is None else str(job.plots),
           "output": str(job.output), "previous": prev}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def output_record(path: str | Path) -> dict[str, Any] | None:
    """The ``validate_job`` record of a validated table, a local path or a URL (None: none, or
    unreadable). Parquet is read from its footer only (a URL's by ranged reads), CSV from its
    sidecar (when it still describes the CSV: the SHA-256 it names is the CSV's), MF4 whole."""
    p = remote.location(path)
    try:
        if not remote.isfile(p):
            return None
        suf = remote.suffix(p).lower()
        if suf in (".parquet", ".pq"):
            import pyarrow.parquet as pq

            with remote.open_read(p) as fh:
                md = pq.read_schema(fh).metadata or {}
            meta = json.loads(md.get(b"sfdia", b"{}")).get("meta", {})
        elif suf == ".csv":
            meta = _csv_meta(p)
        else:
            from sfdia.io.formats import read_table

            with remote.LocalCopies() as copies:
                meta = read_table(copies.path(p)).meta
        rec = meta.get("validate_job")
        return rec if isinstance(rec, dict) else None
    except Exception:  # an output we cannot read is simply made again
        return None


def _csv_meta(p: Location) -> dict[str, Any]:
    """The metadata of a CSV that sfdia wrote: its sidecar's (``OUT.csv.meta.json``) if that
    still describes it, else the ``# meta.KEY:`` lines of a CSV written before sidecars."""
    from sfdia.io.formats import TABLE_FORMAT, csv_sidecar_path

    side = csv_sidecar_path(p)
    if remote.isfile(side):
        doc = json.loads(remote.read_bytes(side))
        if (isinstance(doc, dict) and doc.get("format") == TABLE_FORMAT
                and doc.get("sha256") == remote.sha256(p)):
            return dict(doc.get("meta") or {})
        return {}
    meta: dict[str, Any] = {}
    with remote.open_read(p) as fh:
        for raw in fh:
            line = raw.decode("utf-8")
            if not line.startswith("#"):
                break
            if line.startswith("# meta.validate_job:"):
                meta["validate_job"] = json.loads(line.split(":", 1)[1])
    return meta


def _keys(spec: ValidateSpec, jobs: tuple[LogJob, ...], copies: remote.LocalCopies
          ) -> tuple[list[str | None], list[str | None]]:
    """The record key and input SHA-256 of each job (None: the log cannot be read; its
    validation then reports why). With ``spec.carry`` a key also covers the previous log's."""
    keys: list[str | None] = []
    shas: list[str | None] = []
    prev: str | None = None
    for job in jobs:
        try:
            sha: str | None = copies.sha256(job.log)
        except (OSError, SfdiaError) as exc:
            sha = None
            prev = f"unreadable:{exc}"
        shas.append(sha)
        keys.append(None if sha is None else _key(spec, job, sha, prev if spec.carry else None))
        prev = keys[-1]
    return keys, shas


def validate_logs(spec: ValidateSpec, jobs: tuple[LogJob, ...]) -> list[dict[str, Any]]:
    """One task: validate ``jobs`` (one log, or with ``spec.carry`` one vehicle's logs in
    order). Returns one result per log: ``{"index", "status": "ok" | "resumed" | "failed",
    "summary" | "error"}``; a log that fails does not stop the others (a carried scheme goes on
    from the state it had). A log at a URL is fetched once, to a local temporary copy that is
    hashed on the way and deleted once the log is done; with ``carry`` every log of the vehicle
    is hashed first, so each is streamed for its hash and fetched when validated (no copies pile
    up)."""
    from sfdia.evaluation.apply import FileJob, validate_file
    from sfdia.scheme import Scheme

    remote.set_storage_options(dict(spec.storage_options))
    model = model_of(spec)
    with remote.LocalCopies(keep=not spec.carry) as copies:
        keys, shas = _keys(spec, jobs, copies)
        if spec.resume:
            kept = [_resumed(job, k) for job, k in zip(jobs, keys, strict=True)]
            if spec.carry and any(r is None for r in kept):
                # a vehicle's state runs through all its logs: all of them again, or none
                kept = [None] * len(jobs)
        else:
            kept = [None] * len(jobs)
        scheme = (Scheme(model, spec.settings or model.settings, rate_hz=spec.rate_hz)
                  if spec.carry else None)
        ran = False
        out: list[dict[str, Any]] = []
        for i, job in enumerate(jobs):
            if kept[i] is not None:
                copies.release(job.log)
                out.append(_result(job, "resumed", kept[i]))
                continue
            rec = None if shas[i] is None else {"format": RECORD_FORMAT, "key": keys[i],
                                                "input_sha256": shas[i]}
            try:
                local = copies.path(job.log) if remote.is_url(job.log) else None
                s = validate_file(model, FileJob(job.log, job.output, job.plots, local),
                                  config=spec.config, rate_hz=spec.rate_hz,
                                  settings=spec.settings, channel=spec.channel,
                                  source_address=spec.source_address, hygiene=spec.hygiene,
                                  model_info=spec.model_info, scheme=scheme, continued=ran,
                                  record=rec)
            except SfdiaError as exc:
                out.append({"index": job.index, "status": "failed", "error": str(exc),
                            "exception": exc})
                continue
            finally:
                copies.release(job.log)
            ran = scheme is not None  # the next log of the vehicle goes on from this one's state
            out.append(_result(job, "ok", s))
    return out


def _result(job: LogJob, status: str, summary: dict[str, Any]) -> dict[str, Any]:
    if job.vehicle is not None:
        summary["vehicle"] = job.vehicle
    return {"index": job.index, "status": status, "summary": summary}


#: At most this many logs in one task of a run without ``carry``; and at least
#: :data:`TASKS_PER_WORKER` tasks a worker (where there are logs enough), so the last ones still
#: balance the load.
LOGS_PER_TASK = 4
TASKS_PER_WORKER = 8


def batched(jobs: list[LogJob], workers: int) -> list[tuple[LogJob, ...]]:
    """The logs of a run (without ``carry``) as tasks of up to :data:`LOGS_PER_TASK`
    consecutive logs, in order.

    Why: a task costs the cluster's scheduler and client a few milliseconds of a core, which the
    workers of a small machine share; one 10-minute log is only ≈ 0.1 s of work, and one task per
    log spent ≈ 10 % of a core on that (``docs/benchmarks.md``, "Fleet validation"). A log that
    fails does not fail the others of its task (:func:`validate_logs`)."""
    if not jobs:
        return []
    per = max(1, min(LOGS_PER_TASK, len(jobs) // (TASKS_PER_WORKER * max(1, workers))))
    return [tuple(jobs[i:i + per]) for i in range(0, len(jobs), per)]


def _resumed(job: LogJob, key: str | None) -> dict[str, Any] | None:
    if key is None:
        return None
    rec = output_record(job.output)
    if rec is None or rec.get("format") != RECORD_FORMAT or rec.get("key") != key:
        return None
    s = rec.get("summary")
    return dict(s) if isinstance(s, dict) else None


__all__ = ["LOGS_PER_TASK", "RECORD_FORMAT", "TASKS_PER_WORKER", "LogJob", "ValidateSpec",
           "batched", "file_sha256", "model_of",
           "output_record", "remember_model", "validate_logs", "warmup"]

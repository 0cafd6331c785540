"""A model on disk is a directory: ``manifest.json`` (human-readable) + ``networks.npz`` (arrays).

The manifest holds the format version, the sensor configuration, scaling, estimator inputs and
hyper-parameters, thresholds, scheme settings (filter bandwidths, logic), the training-data summary
and the versions that produced it. Loading it back reproduces predictions bit for bit (arrays are
stored as float64 in the npz; nothing is recomputed). Written atomically: a new directory is built
beside the target and renamed onto it.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from sfdia.errors import ConfigError, DataError, ModelError, SfdiaError
from sfdia.io import remote
from sfdia.io.remote import fetch_folder, is_url, reported_as
from sfdia.nets import EmranConfig, HybridEstimator
from sfdia.nets.basis import basis_kind, basis_size
from sfdia.nets.estimator import FAMILIES, LSQ_RIDGE
from sfdia.provenance import jsonable, versions
from sfdia.scheme.generalised import GeneralisedModel
from sfdia.scheme.model import Feature, Model, Thresholds
from sfdia.scheme.settings import SchemeSettings
from sfdia.signals import config_from_dict
from sfdia.training.generalised import generalised_from_manifest, generalised_manifest

FORMAT = "sfdia-model/1"

#: The files of a model directory: what its identity hashes, what is fetched of a URL.
MODEL_FILES = ("manifest.json", "networks.npz")


def save_model(model: Model, path: str | Path, extra: dict[str, Any] | None = None
               ) -> Path | str:
    """Write ``model`` (a :class:`Model`, or an all-monitored
    :class:`sfdia.scheme.generalised.GeneralisedModel`) as a model directory, atomically. A URL
    (``s3://bucket/models/m``): written locally, then uploaded (:func:`_save_remote`)."""
    if is_url(path):
        return _save_remote(model, str(path), extra)
    path = Path(path)
    if isinstance(model, GeneralisedModel):
        doc, arrays = generalised_manifest(model)
        return _write(path, {"format": FORMAT, **doc, "versions": versions(), **(extra or {})},
                      arrays)
    arrays: dict[str, np.ndarray] = {"lo": model.lo, "span": model.span}
    nets = []
    for bank, ests, ins in (("residual", model.residual, model.residual_inputs),
                            ("approximation", model.approximation, model.approximation_inputs)):
        for name, est, inp in zip(model.monitored, ests, ins, strict=True):
            key = f"{bank}.{name}"
            for a, v in est.state().items():
                arrays[f"{key}.{a}"] = v
            nets.append({"bank": bank, "sensor": name, "key": key, "inputs": inp,
                         "family": est.family, "ridge": est.ridge,
                         "neurons": est.neurons, "hyper": est.config.to_dict()})
    manifest = {
        "format": FORMAT,
        "config": model.config.to_dict(),
        "rate_hz": model.rate_hz,
        "features": [{"source": f.source, "tau_s": f.tau_s} for f in model.features],
        "feature_names": model.feature_names,
        "scaling": {"lo": model.lo.tolist(), "span": model.span.tolist()},
        "networks": nets,
        "settings": model.settings.to_dict(),
        "thresholds": None if model.thresholds is None else model.thresholds.to_dict(model.monitored),
        "validation_range": {n: list(v) for n, v in model.validation_range.items()},
        "training": model.training,
        "t_trained_s": model.t_trained_s,
        "versions": versions(),
        "memory_bytes": model.memory_bytes(),
    }
    if extra:
        manifest.update(extra)
    return _write(path, manifest, arrays)


def _save_remote(model: Model, url: str, extra: dict[str, Any] | None) -> str:
    """:func:`save_model` to a URL: the model directory written to a local temporary folder,
    then its two files uploaded whole, ``networks.npz`` first and ``manifest.json`` last, so
    that a reader that finds the manifest finds the networks it describes.

    Over a model already there: when its networks are those this process fetched from the URL
    (``sfdia tune`` rewriting the thresholds in place), only the manifest is uploaded, one
    ``put``: a reader finds the old model or the new one. Otherwise the old manifest is deleted
    first, so that a reader in between finds no model rather than the old manifest with the new
    networks. A folder there that is not a model directory is refused, as locally."""
    m_url, n_url = str(remote.join(url, "manifest.json")), str(remote.join(url, "networks.npz"))
    if not_a_model_folder(url):
        raise ModelError(f"{url}: exists and is not a model directory; not overwriting it")
    before = remote.fetched_folder(url, MODEL_FILES)
    with tempfile.TemporaryDirectory(prefix="sfdia-model-") as tmp:
        local = Path(save_model(model, Path(tmp) / "model", extra))
        if before is None or not _same_arrays(before.path / "networks.npz",
                                              local / "networks.npz"):
            remote.remove(m_url)
            remote.upload(local / "networks.npz", n_url)
        remote.upload(local / "manifest.json", m_url)
    return url


def not_a_model_folder(url: str) -> bool:
    """Whether ``url`` is a folder that a model must not be written over: one without a
    ``manifest.json`` that holds anything but a model's files (a ``networks.npz`` left by an
    upload cut short is a model's)."""
    if not remote.isdir(url) or remote.exists(remote.join(url, "manifest.json")):
        return False
    try:
        files = remote.expand(str(remote.join(url, "*")))
    except DataError:  # no file, only folders
        return True
    return any(remote.name(f) not in MODEL_FILES for f in files)


def _same_arrays(a: Path, b: Path) -> bool:
    """Whether two array files hold the same arrays (names, types, shapes, values): the bytes
    of an ``.npz`` also hold the time it was written."""
    try:
        with np.load(a) as x, np.load(b) as y:
            return sorted(x.files) == sorted(y.files) and all(
                x[k].dtype == y[k].dtype and np.array_equal(x[k], y[k]) for k in x.files)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error):
        return False


def _write(path: Path, manifest: dict[str, Any], arrays: dict[str, np.ndarray]) -> Path:
    """The model directory ``path`` from its manifest and arrays, built beside it and renamed."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    except OSError as exc:
        raise DataError(f"{path}: cannot write the model there ({exc.strerror or exc})") from None
    try:
        np.savez(tmp / "networks.npz", **arrays)
        (tmp / "manifest.json").write_text(
            json.dumps(jsonable(manifest, nonfinite="text", strict=False), indent=2) + "\n")
        if path.exists():
            if not (path / "manifest.json").exists() and any(path.iterdir()):
                raise ModelError(f"{path}: exists and is not a model directory; not overwriting it")
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old.", dir=path.parent))
            os.replace(path, old / "m")
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise DataError(f"{path}: cannot write the model there ({exc.strerror or exc})") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _unclean(v: Any) -> Any:
    if v == "inf":
        return math.inf
    return v


def load_model(path: str | Path) -> Model:
    """Read a model directory back (an all-monitored one, ``structure = "generalised"``, as a
    :class:`sfdia.scheme.generalised.GeneralisedModel`); a damaged or hand-edited one is one :class:`ModelError`
    naming the file and what is wrong (never a model that silently computes nonsense). A URL
    (``s3://bucket/model``) is read from its local copy (:func:`local_model_dir`)."""
    if is_url(path):
        local = local_model_dir(path)
        with reported_as(local, path):
            return _load_local(local)
    return _load_local(Path(path))


def local_model_dir(path: str | Path) -> Path:
    """A model directory as a local folder: a local path as it is; a URL's files
    (:data:`MODEL_FILES`) fetched once per process into the local cache, in a folder named by
    their SHA-256 (:func:`sfdia.io.remote.fetch_folder`). A URL that cannot be fetched is one
    ModelError naming it."""
    if not is_url(path):
        return Path(path)
    try:
        return fetch_folder(str(path), MODEL_FILES, "models").path
    except DataError as exc:
        raise ModelError(f"{path}: cannot fetch the model directory ({exc})") from None


def _load_local(path: Path) -> Model:
    """:func:`load_model` of a local directory."""
    mf = path / "manifest.json"
    if not mf.is_file():
        raise ModelError(f"{path}: not a model directory (no manifest.json); train one with `sfdia train`")
    try:
        manifest = json.loads(mf.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelError(f"{mf}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise ModelError(f"{mf}: expected a JSON object with format {FORMAT!r}, got "
                         f"{type(manifest).__name__}")
    if manifest.get("format") != FORMAT:
        raise ModelError(f"{mf}: format {manifest.get('format')!r}; this version reads {FORMAT!r}")
    npz = path / "networks.npz"
    if not npz.is_file():
        raise ModelError(f"{npz}: missing; the model directory is incomplete (train it again)")
    try:
        with np.load(npz) as z:  # allow_pickle stays off: arrays only
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise ModelError(f"{npz}: not a readable array file ({exc}); the model is damaged") from None
    try:
        if manifest.get("structure") == "generalised":
            return generalised_from_manifest(manifest, arrays)  # type: ignore[return-value]
        return _build(manifest, arrays, mf, npz)
    except SfdiaError as exc:
        msg = str(exc)
        if msg.startswith((str(mf), str(npz))):
            raise ModelError(msg) from None
        raise ModelError(f"{mf}: {msg}") from None
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        raise ModelError(f"{mf}: incomplete or inconsistent model ({type(exc).__name__}: {exc})") from None


def _array(arrays: dict[str, np.ndarray], key: str, shape: tuple[int, ...], npz: Path,
           why: str = "") -> np.ndarray:
    """``arrays[key]`` as finite float64 of ``shape`` (-1: any length), else a ModelError."""
    if key not in arrays:
        raise ModelError(f"{npz}: array {key!r} is missing")
    a = arrays[key]
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ModelError(f"{npz}: array {key!r} holds {a.dtype}, expected numbers")
    if a.ndim != len(shape) or any(w not in (-1, n) for w, n in zip(shape, a.shape, strict=True)):
        want = "(" + ", ".join("n" if w == -1 else str(w) for w in shape) + (
            ",)" if len(shape) == 1 else ")")
        raise ModelError(f"{npz}: array {key!r} has shape {a.shape}, expected {want}{why}")
    if not np.all(np.isfinite(a)):
        raise ModelError(f"{npz}: array {key!r} holds NaN or infinite values")
    return a.astype(np.float64)


def _positive(mf: Path, key: str, v: Any) -> float:
    try:
        x = float(v) if not isinstance(v, bool) else math.nan
    except (TypeError, ValueError):
        x = math.nan
    if not (math.isfinite(x) and x > 0):
        raise ModelError(f"{mf}: {key}: expected a positive number, got {v!r}")
    return x


def _build(manifest: dict[str, Any], arrays: dict[str, np.ndarray], mf: Path, npz: Path) -> Model:
    config = config_from_dict(manifest["config"], str(mf))
    rate_hz = _positive(mf, "rate_hz", manifest["rate_hz"])
    features = []
    for k, f in enumerate(manifest["features"]):
        if not isinstance(f, dict) or f.get("source") not in config.names:
            raise ModelError(f"{mf}: features[{k}]: source must be one of the configuration's "
                             f"sensors {', '.join(config.names)}, got {f!r}")
        features.append(Feature(f["source"], _positive(mf, f"features[{k}].tau_s", f["tau_s"])))
    fnames = config.names + [f.name for f in features]
    nf = len(fnames)
    lo = _array(arrays, "lo", (nf,), npz)
    span = _array(arrays, "span", (nf,), npz)
    if not np.all(span > 0):
        raise ModelError(f"{npz}: array 'span' must be positive (the scaling of each input)")
    mon = config.monitored
    ests: dict[tuple[str, str], tuple[HybridEstimator, list[str]]] = {}
    for net in manifest["networks"]:
        bank, sensor = net["bank"], net["sensor"]
        if bank in ("residual", "approximation") and sensor in mon and (bank, sensor) in ests:
            raise ModelError(f"{mf}: networks entry {bank}.{sensor}: given more than once")
        ests[(bank, sensor)] = _network(net, arrays, mon, fnames, mf, npz)
    missing = [f"{b}.{n}" for b in ("residual", "approximation") for n in mon if (b, n) not in ests]
    if missing:
        raise ModelError(f"{mf}: networks: no estimator for {', '.join(missing)}")
    vrange = {}
    for n, v in manifest.get("validation_range", {}).items():
        if n not in config.names or not isinstance(v, list) or len(v) != 2 or not all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                for x in v) or not v[0] <= v[1]:
            raise ModelError(f"{mf}: validation_range.{n}: expected [low, high] of a sensor of "
                             f"the configuration, got {v!r}")
        vrange[n] = (float(v[0]), float(v[1]))
    th = manifest.get("thresholds")
    model = Model(
        config=config, rate_hz=rate_hz, features=features, lo=lo, span=span,
        residual=[ests[("residual", n)][0] for n in mon],
        residual_inputs=[ests[("residual", n)][1] for n in mon],
        approximation=[ests[("approximation", n)][0] for n in mon],
        approximation_inputs=[ests[("approximation", n)][1] for n in mon],
        settings=SchemeSettings.from_dict(manifest["settings"]),
        thresholds=None if th is None else Thresholds.from_dict(th, mon),
        validation_range=vrange,
        training=manifest.get("training", {}),
        t_trained_s=float(manifest.get("t_trained_s", 0.0)),
    )
    if model.thresholds is not None:
        for name, arr in (("T_fast", model.thresholds.T_fast), ("T_slow", model.thresholds.T_slow)):
            bad = [n for n, v in zip(mon, arr, strict=True) if not v > 0]  # NaN, 0, < 0
            if bad:
                raise ModelError(f"{mf}: thresholds.{name}.{bad[0]}: expected a positive number; "
                                 "run `sfdia tune` on the model again")
    return model


def _network(net: dict[str, Any], arrays: dict[str, np.ndarray], mon: list[str],
             fnames: list[str], mf: Path, npz: Path) -> tuple[HybridEstimator, list[str]]:
    """One ``networks`` entry of the manifest with its arrays: the estimator and its inputs;
    one ModelError naming the entry for anything that does not fit."""
    bank, sensor = net["bank"], net["sensor"]
    where = f"networks entry {bank}.{sensor}"
    if bank not in ("residual", "approximation") or sensor not in mon:
        raise ModelError(f"{mf}: {where}: expected bank residual or approximation and a "
                         f"monitored sensor ({', '.join(mon)})")
    inputs = net["inputs"]
    if not isinstance(inputs, list) or not inputs or any(i not in fnames for i in inputs):
        raise ModelError(f"{mf}: {where}: inputs must be features of this model "
                         f"({', '.join(fnames)}), got {inputs!r}")
    key, n_in = net["key"], len(inputs)
    # models written before the estimator families are the seed's hybrid
    family = net.get("family", "emran")
    if family not in FAMILIES:
        raise ModelError(f"{mf}: {where}: family {family!r}; allowed: {', '.join(FAMILIES)}")
    ridge = net.get("ridge", LSQ_RIDGE)
    if isinstance(ridge, bool) or not isinstance(ridge, int | float) or not (
            math.isfinite(ridge) and ridge >= 0):
        raise ModelError(f"{mf}: {where}: ridge: expected a number ≥ 0, got {ridge!r}")
    n_p = basis_size(basis_kind(FAMILIES[family][0]), n_in)
    why = f" (for the {n_in} inputs of {where}, family {family}, in the manifest)"
    sig = _array(arrays, f"{key}.sig", (-1,), npz)
    n = sig.shape[0]
    state = {"p": _array(arrays, f"{key}.p", (n_p,), npz, why),
             "c": _array(arrays, f"{key}.c", (n, n_in), npz, why), "sig": sig,
             "w": _array(arrays, f"{key}.w", (n,), npz, why),
             "ef": _array(arrays, f"{key}.ef", (1,), npz)}
    if not np.all(sig > 0):
        raise ModelError(f"{npz}: array {key + '.sig'!r} must be positive (neuron widths)")
    try:
        hyper = EmranConfig.from_dict({k: _unclean(v) for k, v in net["hyper"].items()})
    except ConfigError as exc:  # e.g. an E2_min above E2: named with its network
        raise ModelError(f"{mf}: {where}: hyper: {exc}") from None
    if n > hyper.n_max:
        raise ModelError(f"{mf}: {where}: {n} neurons, more than its n_max = {hyper.n_max}")
    return HybridEstimator.from_state(state, hyper, family, float(ridge)), inputs

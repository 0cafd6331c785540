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
from pathlib import Path
from typing import Any

import numpy as np

from sfdia.errors import ModelError
from sfdia.nets import EmranConfig, HybridEstimator
from sfdia.provenance import jsonable, versions
from sfdia.scheme.model import Feature, Model, Thresholds
from sfdia.scheme.settings import SchemeSettings
from sfdia.signals import config_from_dict

FORMAT = "sfdia-model/1"


def save_model(model: Model, path: str | Path, extra: dict[str, Any] | None = None) -> Path:
    path = Path(path)
    arrays: dict[str, np.ndarray] = {"lo": model.lo, "span": model.span}
    nets = []
    for bank, ests, ins in (("residual", model.residual, model.residual_inputs),
                            ("approximation", model.approximation, model.approximation_inputs)):
        for name, est, inp in zip(model.monitored, ests, ins, strict=True):
            key = f"{bank}.{name}"
            for a, v in est.state().items():
                arrays[f"{key}.{a}"] = v
            nets.append({"bank": bank, "sensor": name, "key": key, "inputs": inp,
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
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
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
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _unclean(v: Any) -> Any:
    if v == "inf":
        return math.inf
    return v


def load_model(path: str | Path) -> Model:
    path = Path(path)
    mf = path / "manifest.json"
    if not mf.is_file():
        raise ModelError(f"{path}: not a model directory (no manifest.json); train one with `sfdia train`")
    try:
        manifest = json.loads(mf.read_text())
    except json.JSONDecodeError as exc:
        raise ModelError(f"{mf}: not valid JSON ({exc})") from None
    if manifest.get("format") != FORMAT:
        raise ModelError(f"{mf}: format {manifest.get('format')!r}; this version reads {FORMAT!r}")
    try:
        arrays = dict(np.load(path / "networks.npz"))
    except (OSError, ValueError) as exc:
        raise ModelError(f"{path / 'networks.npz'}: cannot read ({exc})") from None
    try:
        config = config_from_dict(manifest["config"], str(mf))
        features = [Feature(f["source"], float(f["tau_s"])) for f in manifest["features"]]
        ests: dict[tuple[str, str], tuple[HybridEstimator, list[str]]] = {}
        for net in manifest["networks"]:
            hyper = {k: _unclean(v) for k, v in net["hyper"].items()}
            state = {a: arrays[f"{net['key']}.{a}"] for a in ("p", "c", "sig", "w", "ef")}
            ests[(net["bank"], net["sensor"])] = (
                HybridEstimator.from_state(state, EmranConfig.from_dict(hyper)), net["inputs"])
        mon = config.monitored
        th = manifest.get("thresholds")
        model = Model(
            config=config, rate_hz=float(manifest["rate_hz"]), features=features,
            lo=arrays["lo"], span=arrays["span"],
            residual=[ests[("residual", n)][0] for n in mon],
            residual_inputs=[ests[("residual", n)][1] for n in mon],
            approximation=[ests[("approximation", n)][0] for n in mon],
            approximation_inputs=[ests[("approximation", n)][1] for n in mon],
            settings=SchemeSettings.from_dict(manifest["settings"]),
            thresholds=None if th is None else Thresholds.from_dict(th, mon),
            validation_range={n: tuple(v) for n, v in manifest.get("validation_range", {}).items()},
            training=manifest.get("training", {}),
            t_trained_s=float(manifest.get("t_trained_s", 0.0)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"{mf}: incomplete or inconsistent model ({type(exc).__name__}: {exc})") from None
    return model

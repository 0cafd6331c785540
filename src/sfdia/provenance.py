"""What every output file records about how it was made: library versions, and the conversion of
arbitrary values (numpy scalars and arrays, paths, non-finite floats, objects with ``to_dict``)
to plain JSON types."""

from __future__ import annotations

import functools
import math
import platform
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from sfdia import __version__


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def versions() -> dict[str, str | None]:
    """Versions of sfdia and of the libraries its numbers depend on, and the platform."""
    return dict(_versions())


@functools.lru_cache(maxsize=1)
def _versions() -> tuple[tuple[str, str | None], ...]:
    # read once per process: package metadata is parsed from disk (milliseconds a call, which
    # a sweep of hundreds of result files would pay each time)
    return (("sfdia", __version__), ("python", platform.python_version()),
            ("numpy", np.__version__), ("numba", _version("numba")), ("scipy", _version("scipy")),
            ("platform", platform.platform()))


_TEXT = {math.inf: "inf", -math.inf: "-inf"}


def jsonable(x: Any, *, nonfinite: str = "null", strict: bool = True) -> Any:
    """``x`` in plain JSON types. Non-finite floats become ``None`` (``nonfinite="null"``) or the
    strings ``"inf"``, ``"-inf"``, ``"nan"`` (``"text"``, which a manifest reads back). A value of
    another type raises ``TypeError`` when ``strict``, else becomes its ``str``."""
    if isinstance(x, Mapping):
        return {str(k): jsonable(v, nonfinite=nonfinite, strict=strict) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v, nonfinite=nonfinite, strict=strict) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist(), nonfinite=nonfinite, strict=strict)
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, int | np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        v = float(x)
        if math.isfinite(v):
            return v
        return None if nonfinite == "null" else _TEXT.get(v, "nan")
    if x is None or isinstance(x, str):
        return x
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "to_dict"):
        return jsonable(x.to_dict(), nonfinite=nonfinite, strict=strict)
    if strict:
        raise TypeError(f"cannot write {type(x).__name__} to a JSON file")
    return str(x)


#: The blocks of a result document that differ between two runs of the same work (wall times,
#: versions, paths, host): left out when two documents are compared.
RUN_DETAILS = ("timing", "provenance")


def without_run_details(doc: Any) -> Any:
    """``doc`` (a result document: nested dicts and lists) without its :data:`RUN_DETAILS`
    blocks, at any depth: what two runs of the same work must agree on exactly (in process and on
    a cluster, one worker or two)."""
    if isinstance(doc, Mapping):
        return {k: without_run_details(v) for k, v in doc.items() if k not in RUN_DETAILS}
    if isinstance(doc, list):
        return [without_run_details(v) for v in doc]
    return doc

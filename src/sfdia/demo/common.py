"""What the demo's parts share: the cache keys of what they make, their stages' timing, and the
calibration's false-alarm target (so :mod:`sfdia.demo.experiment` and the sections it runs,
e.g. :mod:`sfdia.demo.allmon`, import it from below rather than from each other)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: nominal hours per expected false alarm for our calibration's extreme-value floor
OURS_TARGET_HOURS = 10.0


def _code_hash(*packages: str) -> str:
    """Hash of the source of sfdia's ``packages`` (default: the plant), so cached data and results
    are made again when the code that made them changes."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in packages or ("plant",):
        base = root / pkg
        files = sorted(base.glob("*.py")) if base.is_dir() else [root / f"{pkg}.py"]
        for p in files:
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _key(doc: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class Stage:
    name: str
    seconds: float
    cached: bool = False
    detail: str = ""

"""Keep numba's on-disk cache of the plant coherent across source edits.

numba keys a cached function on its own source file only; the plant's compiled functions also
bake in constants and callees from sibling modules (parameter indices of ``params``, the EMS of
``ems`` ...). After an edit of one of those, a stale cached kernel would run with old indices. On
import we fingerprint every ``sfdia/plant/*.py`` (size and modification time) and, when it differs
from the one stored beside the cache, drop the cached kernels so numba compiles afresh.
"""

from __future__ import annotations

import contextlib
import hashlib
from pathlib import Path


def check_cache() -> None:
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for p in sorted(here.glob("*.py")):
        st = p.stat()
        h.update(f"{p.name}:{st.st_size}:{st.st_mtime_ns};".encode())
    digest = h.hexdigest()
    cache = here / "__pycache__"
    stamp = cache / "sfdia_plant_sources.sha256"
    with contextlib.suppress(OSError):
        if stamp.is_file() and stamp.read_text().strip() == digest:
            return
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)

"""Keep numba's on-disk cache coherent across source edits.

numba keys a cached function on its own source file only, but compiled functions inline their
callees from sibling modules (the scheme's step calls the EMRAN kernels of ``sfdia.nets``). After
an edit of a callee a stale cached caller would run old code. On import we fingerprint the sources
(size and modification time) of the packages concerned and, when that differs from the stamp
stored beside their caches, drop the cached kernels so numba compiles afresh. An installed package
never changes, so this costs one ``stat`` per file.
"""

from __future__ import annotations

import contextlib
import hashlib
from pathlib import Path


def check(dirs: list[Path], stamp_name: str) -> None:
    h = hashlib.sha256()
    for d in dirs:
        for p in sorted(d.glob("*.py")):
            st = p.stat()
            h.update(f"{d.name}/{p.name}:{st.st_size}:{st.st_mtime_ns};".encode())
    digest = h.hexdigest()
    caches = [d / "__pycache__" for d in dirs]
    stamp = caches[0] / stamp_name
    with contextlib.suppress(OSError):
        if stamp.is_file() and stamp.read_text().strip() == digest:
            return
        for cache in caches:
            for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
                f.unlink(missing_ok=True)
        caches[0].mkdir(exist_ok=True)
        stamp.write_text(digest)

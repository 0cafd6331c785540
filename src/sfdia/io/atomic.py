"""Write files atomically: to a temporary file beside the target, then rename.

A crash or a full disk never leaves a half-written output; the old file (if any) stays intact.
A target that cannot be written at all (read-only folder, a file where a folder should be) is
one :class:`~sfdia.errors.DataError` naming it.

A target that is a URL (``s3://…``, ``file://…``; :mod:`sfdia.io.remote`) is written to a local
temporary file and uploaded once complete: one ``put`` to an object store, which shows an object
only once it is whole; a temporary name moved onto the target elsewhere.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from sfdia.errors import DataError
from sfdia.io.remote import is_url, staged_output


@contextlib.contextmanager
def atomic_path(target: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success rename it onto ``target``.

    ``suffix`` defaults to the target's suffix, so writers that pick a format by suffix still work.
    A URL target: a local temporary file uploaded onto it on success
    (:func:`sfdia.io.remote.staged_output`).
    """
    if is_url(target):
        with staged_output(str(target), suffix) as tmp:
            yield tmp
        return
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{target.name}.", suffix=suffix if suffix is not None else target.suffix,
            dir=target.parent,
        )
    except OSError as exc:  # a read-only place, a file where a folder should be, a full disk
        raise DataError(f"{target}: cannot write there ({exc.strerror or exc})") from None
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp creates 0600; give the output the permissions a plain open() would
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_text_atomic(target: str | Path, text: str) -> None:
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes_atomic(target: str | Path, data: bytes) -> None:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)

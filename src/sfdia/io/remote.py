"""Files at fsspec URLs: logs, model directories and outputs in object storage (``s3://``,
``gs://``, ``az://``), in memory (``memory://``), on a local disk (``file://``) or through a chain
(``simplecache::s3://…``); ``docs/fleet.md``, "Logs and outputs in object storage".

* A **location** is a local path (:class:`~pathlib.Path`) or a URL (``str``): :func:`location`
  turns a command-line argument into one (``Path`` would fold ``s3://b`` into ``s3:/b``). The
  helpers here (:func:`name`, :func:`suffix`, :func:`join`, :func:`isdir`, :func:`sha256`, …) take
  either; a local path never touches fsspec, which is imported only for a URL.
* **Reading**: sfdia's readers (asammdf, python-can's ``.blf`` / ``.asc`` / ``.trc`` readers,
  the CSV reader with its sidecar) want a local file, so a remote file is *fetched* whole to a
  temporary file of the same name (a CSV with its sidecar ``.meta.json``), hashed on the way,
  read and deleted (:class:`LocalCopies`). Streaming would spare the disk but not the network:
  the SHA-256 that ``--resume`` keys on reads every byte anyway. :func:`local_copy` gives one
  reader its copy; within :func:`shared_copies` (a command that reads its logs several times,
  ``sfdia train``) each file is fetched once and its copy kept until the block ends.
* **Writing**: every output is written to a local temporary file first and :func:`upload`\\ ed
  when complete. To an object store (:data:`OBJECT_STORES`) it is one ``put``: the store shows
  an object only once its upload is complete. To a file system with a real rename (``file://``,
  ``sftp://``, ``hdfs://``, …) it is uploaded to a hidden temporary name beside the target and
  moved onto it. Either way no reader ever sees half a file. An upload into a folder fetched
  in this process (a model directory rewritten by ``sfdia tune``) makes the next read fetch it
  again.
* **Folders** fetched whole (a model directory, :func:`fetch_folder`) are fetched once per
  process into the local cache ``$SFDIA_CACHE_DIR`` (default ``~/.cache/sfdia``), in a folder
  named by the SHA-256 of their content.
* **Storage options** come the fsspec way: its configuration files and ``FSSPEC_<PROTOCOL>_<KEY>``
  variables, the credentials of each backend (``AWS_*``, ``GOOGLE_APPLICATION_CREDENTIALS``,
  ``AZURE_STORAGE_*``), plus those of :func:`set_storage_options` (``--storage-option``), given
  to the protocol of each URL's target (the last link of a chain).
* **Errors**: an unknown protocol, a protocol whose package is missing (with the package and
  the extra ``sfdia[cloud]`` to install), a missing file, a glob that matches nothing, a
  permission refused, a storage that cannot be reached: one :class:`~sfdia.errors.DataError`
  naming the URL.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import json
import os
import re
import shutil
import tempfile
import uuid
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path, PurePosixPath
from typing import Any, NamedTuple

from sfdia.errors import ConfigError, DataError, SfdiaError

#: A local path or a URL.
Location = str | Path

#: Protocols whose stores make an object visible only once its upload is complete, and whose
#: "move" is a copy and a delete: an output is one ``put`` there, not a temporary name moved.
OBJECT_STORES = frozenset({"s3", "s3a", "gs", "gcs", "az", "abfs", "abfss", "adl", "oci",
                           "oss", "r2"})

#: The package of each cloud protocol: the extra ``sfdia[cloud]`` installs them.
CLOUD_PACKAGES = {"s3": "s3fs", "s3a": "s3fs", "gs": "gcsfs", "gcs": "gcsfs", "az": "adlfs",
                  "abfs": "adlfs", "abfss": "adlfs"}

_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.\-]*://")
_MAGIC = re.compile(r"[*?\[]")
_CHUNK = 1 << 20
_OPTIONS: dict[str, Any] = {}


# --- locations ---------------------------------------------------------------------------------
def is_url(loc: object) -> bool:
    """Whether ``loc`` is a URL (``proto://…``, or a chain ``a::proto://…``), not a local path."""
    return isinstance(loc, str) and bool(_SCHEME.match(loc) or ("::" in loc and "://" in loc))


def location(arg: str | Path) -> Location:
    """A command-line argument as a location: the URL's text as given, else a :class:`Path`."""
    return arg if is_url(arg) else Path(arg)


def _target(url: str) -> str:
    """The last link of a chained URL (``simplecache::s3://b/k`` -> ``s3://b/k``)."""
    return url.rsplit("::", 1)[-1]


def protocol(url: str) -> str:
    """The protocol of the target of ``url`` (``file`` for a chain ending in a plain path)."""
    t = _target(url)
    return t.split("://", 1)[0] if "://" in t else "file"


def name(loc: Location) -> str:
    """The last part of the location's path (``s3://b/logs/a.blf`` -> ``a.blf``)."""
    if not is_url(loc):
        return Path(loc).name
    rest = _target(str(loc)).split("://", 1)[-1].rstrip("/")
    return rest.rsplit("/", 1)[-1]


def suffix(loc: Location) -> str:
    """The file suffix of the location's name, as :attr:`Path.suffix` (``.blf``)."""
    return PurePosixPath(name(loc)).suffix if is_url(loc) else Path(loc).suffix


def stem(loc: Location) -> str:
    """The location's name without its suffix, as :attr:`Path.stem`."""
    return PurePosixPath(name(loc)).stem if is_url(loc) else Path(loc).stem


def parent(loc: Location) -> Location:
    """The folder of a location (a URL's parent prefix; its bucket at most)."""
    if not is_url(loc):
        return Path(loc).parent
    url = str(loc).rstrip("/")
    head, sep, _ = url.rpartition("/")
    return head if sep and not head.endswith(":/") and not head.endswith("::") else url


def join(loc: Location, *parts: str) -> Location:
    """``loc / part / …``: a path below a local folder or a URL prefix."""
    if not is_url(loc):
        return Path(loc).joinpath(*parts)
    return "/".join([str(loc).rstrip("/"), *(p.strip("/") for p in parts)])


def resolve(folder: Location, ref: str) -> Location:
    """A file named by ``ref`` in a document kept in ``folder`` (a scenario's ``[data] file``):
    a URL as it is; an absolute local path (``~`` expanded) as it is; a relative one below
    ``folder``, a local folder's or a URL's (``..`` taken out of a URL's path, which an object
    store would keep as a name)."""
    if is_url(ref):
        return ref
    p = Path(ref).expanduser()
    if p.is_absolute() or not is_url(folder):
        return p if p.is_absolute() else Path(folder) / p
    head, sep, rest = str(join(folder, ref)).rpartition("://")
    bucket, _, key = rest.partition("/")
    parts: list[str] = []
    for part in key.split("/"):
        if part == "..":
            if parts:
                parts.pop()
        elif part not in ("", "."):
            parts.append(part)
    return f"{head}{sep}{'/'.join([bucket, *parts])}"


def identity(loc: Location) -> str:
    """What names the same file whichever way it is written: a resolved local path (a
    ``file://`` URL's too), else the URL without a trailing slash. Used to refuse an output that
    would overwrite an input or another output."""
    if not is_url(loc):
        return str(Path(loc).resolve())
    url = str(loc)
    if "::" not in url and protocol(url) in ("file", "local"):
        return str(Path(url.split("://", 1)[1]).resolve())
    return url.rstrip("/")


def sidecar_of(loc: Location, ext: str) -> Location:
    """``loc`` with ``ext`` appended to its name (``a.csv`` -> ``a.csv.meta.json``)."""
    return str(loc) + ext if is_url(loc) else Path(loc).with_name(Path(loc).name + ext)


# --- storage options ---------------------------------------------------------------------------
def parse_storage_options(items: Iterable[str]) -> dict[str, Any]:
    """``KEY=VALUE`` texts as storage options: a value that reads as JSON (``true``, ``8``,
    ``{"a": 1}``) is that value, else the text; a dotted key nests (``client_kwargs.region_name``).
    A text without ``=`` is one :class:`ConfigError`."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError("expected KEY=VALUE", param="storage_options", value=item)
        try:
            value: Any = json.loads(text)
        except ValueError:
            value = text
        *path, last = key.strip().split(".")
        d = out
        for k in path:
            d = d.setdefault(k, {})
            if not isinstance(d, dict):
                raise ConfigError(f"{k} is set both as a value and as a group of options",
                                  param="storage_options", value=item)
        d[last] = value
    return out


def set_storage_options(options: Mapping[str, Any] | None) -> None:
    """Use ``options`` (besides fsspec's own configuration) for every URL opened from now on in
    this process; None or empty: fsspec's configuration only."""
    _OPTIONS.clear()
    _OPTIONS.update(options or {})


def storage_options() -> dict[str, Any]:
    """The options :func:`set_storage_options` set in this process."""
    return dict(_OPTIONS)


# --- file systems and errors -------------------------------------------------------------------
def _protocols(url: str) -> list[str]:
    out = []
    for bit in url.split("::"):
        if "://" in bit:
            out.append(bit.split("://", 1)[0])
        elif re.fullmatch(r"[A-Za-z][A-Za-z0-9+.\-]*", bit):
            out.append(bit)
    return out


def _check_protocols(url: str) -> None:
    """One DataError for a protocol of ``url`` that fsspec does not know or cannot load."""
    from fsspec.registry import get_filesystem_class

    for proto in _protocols(url):
        try:
            get_filesystem_class(proto)
        except ImportError as exc:
            pkg = CLOUD_PACKAGES.get(proto)
            how = (f"; `pip install \"sfdia[cloud]\"` installs it (with the other cloud "
                   f"backends), or `pip install {pkg}`" if pkg else "")
            raise DataError(f"{url}: the {proto}:// protocol needs a package that is not "
                            f"installed ({exc}){how}") from None
        except ValueError:
            raise DataError(f"{url}: unknown protocol {proto!r}: not one fsspec knows "
                            "(fsspec.available_protocols() lists them)") from None


def filesystem(url: str, *, write: bool = False) -> tuple[Any, str]:
    """The fsspec file system of ``url`` and the path on it. ``write``: the file system of the
    chain's target (outputs are written to the store itself, not through a cache)."""
    from fsspec.core import url_to_fs

    _check_protocols(url)
    u = _target(url) if write else url
    opts = dict(_OPTIONS)
    kwargs = {protocol(url): opts} if ("::" in u and opts) else opts
    with storage_errors(url, "open the storage"):
        return url_to_fs(u, **kwargs)


@contextlib.contextmanager
def storage_errors(url: Location, doing: str) -> Iterator[None]:
    """Turn what a storage raises while ``doing`` something with ``url`` into one DataError
    naming the URL: a missing file, a permission refused, anything else of the backend (a
    network or credentials error of s3fs is not always an OSError)."""
    try:
        yield
    except SfdiaError:
        raise
    except FileNotFoundError:
        raise DataError(f"{url}: no such file") from None
    except PermissionError as exc:
        raise DataError(f"{url}: permission denied ({exc})") from None
    except IsADirectoryError:
        raise DataError(f"{url}: is a directory, not a file") from None
    except Exception as exc:  # the backend's own errors: botocore, google.auth, azure.core
        raise DataError(f"{url}: cannot {doing} ({type(exc).__name__}: {exc})") from None


def _info(url: str) -> dict[str, Any] | None:
    fs, path = filesystem(url)
    with storage_errors(url, "look it up"):
        try:
            return fs.info(path)
        except FileNotFoundError:
            return None


def exists(loc: Location) -> bool:
    """Whether a file or folder is at ``loc``."""
    return _info(str(loc)) is not None if is_url(loc) else Path(loc).exists()


def isdir(loc: Location) -> bool:
    """Whether ``loc`` is a folder (for a URL: a prefix with objects below it)."""
    if not is_url(loc):
        return Path(loc).is_dir()
    fs, path = filesystem(str(loc))
    with storage_errors(loc, "look it up"):
        return bool(fs.isdir(path))


def isfile(loc: Location) -> bool:
    """Whether ``loc`` is a file."""
    if not is_url(loc):
        return Path(loc).is_file()
    info = _info(str(loc))
    return info is not None and info.get("type") != "directory"


def check_file(url: str) -> None:
    """One DataError unless ``url`` is an existing file (not a folder) that can be looked up."""
    info = _info(url)
    if info is None:
        raise DataError(f"{url}: no such file")
    if info.get("type") == "directory":
        raise DataError(f"{url}: is a directory, not a log file")


def expand(url: str) -> list[str]:
    """The files a URL names: itself, or those its glob pattern (``*``, ``?``, ``[…]``, ``**``)
    matches, sorted, each written as the pattern was (protocol, chain). A pattern that matches
    no file is one DataError."""
    if not _MAGIC.search(_target(url).split("://", 1)[-1]):
        return [url]
    fs, pattern = filesystem(url)
    with storage_errors(url, "list it"):
        found = fs.glob(pattern, detail=True)
    files = sorted(p for p, info in found.items() if info.get("type") != "directory")
    if not files:
        raise DataError(f"{url}: matches no file")
    return [_as_given(url, pattern, p, fs) for p in files]


def _as_given(url: str, pattern: str, path: str, fs: Any) -> str:
    """A path that ``pattern`` matched, written as the URL of the pattern is."""
    k = _MAGIC.search(pattern)
    cut = pattern.rfind("/", 0, k.start() if k else len(pattern)) + 1
    tail = pattern[cut:]
    if url.endswith(tail) and path.startswith(pattern[:cut]):
        return url[: len(url) - len(tail)] + path[cut:]
    chain = url.rsplit("::", 1)[0] + "::" if "::" in url else ""
    return chain + fs.unstrip_protocol(path)


# --- reading -----------------------------------------------------------------------------------
@contextlib.contextmanager
def open_read(loc: Location) -> Iterator[Any]:
    """A binary file object over ``loc`` (a seekable stream for a URL: a Parquet footer is read
    without fetching the file)."""
    if not is_url(loc):
        with open(loc, "rb") as fh:
            yield fh
        return
    fs, path = filesystem(str(loc))
    with storage_errors(loc, "read it"), fs.open(path, "rb") as fh:
        yield fh


def read_bytes(loc: Location) -> bytes:
    """The whole content of ``loc``."""
    with open_read(loc) as fh, storage_errors(loc, "read it"):
        return fh.read()


def sha256(loc: Location) -> str:
    """SHA-256 of the content of ``loc`` (a URL streamed, not stored)."""
    h = hashlib.sha256()
    with open_read(loc) as fh, storage_errors(loc, "read it"):
        for block in iter(lambda: fh.read(_CHUNK), b""):
            h.update(block)
    return h.hexdigest()


def fetch(url: str, dest: Path, also: Any = None) -> str:
    """Copy the file at ``url`` to the local file ``dest``, returning the SHA-256 of what was
    copied (hashed on the way: one read of the remote file); ``also``: another hash object
    fed the same bytes."""
    h = hashlib.sha256()
    dest.parent.mkdir(parents=True, exist_ok=True)
    with open_read(url) as src, open(dest, "wb") as dst, storage_errors(url, "read it"):
        for block in iter(lambda: src.read(_CHUNK), b""):
            h.update(block)
            if also is not None:
                also.update(block)
            dst.write(block)
    return h.hexdigest()


#: Files that belong to a file and are fetched with it when they exist (the CSV's sidecar).
COMPANIONS = {".csv": (".meta.json",)}


class LocalCopies:
    """Local copies of the remote files one task reads, for readers that need a path.

    Each URL is fetched into its own folder under one temporary folder (made at the first URL,
    removed with everything in it when the ``with`` block ends), under its own name (a reader
    picks the format by the suffix; two logs of the same name from two vehicles do not meet),
    with its companions (:data:`COMPANIONS`). A local path is used where it is. ``keep``:
    :meth:`sha256` keeps the copy it fetched for :meth:`path` (one download per log); without
    it a URL is hashed as a stream and fetched again when read (no copy piles up while the
    hashes of a long run of logs are taken first)."""

    def __init__(self, keep: bool = True) -> None:
        self.keep = keep
        self._root: Path | None = None
        self._copies: dict[str, tuple[Path, str]] = {}

    def __enter__(self) -> LocalCopies:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._root is not None:
            shutil.rmtree(self._root, ignore_errors=True)
            self._root = None
        self._copies.clear()

    def _fetch(self, url: str) -> tuple[Path, str]:
        if url not in self._copies:
            if self._root is None:
                self._root = Path(tempfile.mkdtemp(prefix="sfdia-in-"))
            dest = self._root / str(len(self._copies)) / name(url)
            sha = fetch(url, dest)
            for ext in COMPANIONS.get(suffix(url).lower(), ()):
                with contextlib.suppress(DataError):  # none there: the file reads without it
                    if isfile(url + ext):
                        fetch(url + ext, dest.with_name(dest.name + ext))
            self._copies[url] = (dest, sha)
        return self._copies[url]

    def sha256(self, loc: Location) -> str:
        """SHA-256 of the content of ``loc``."""
        if not is_url(loc):
            return sha256(loc)
        if self.keep:
            return self._fetch(str(loc))[1]
        return sha256(loc)

    def path(self, loc: Location) -> Path:
        """A local path with the content of ``loc``: itself, or its copy."""
        return self._fetch(str(loc))[0] if is_url(loc) else Path(loc)

    def release(self, loc: Location) -> None:
        """Delete the copy of ``loc`` (done with it)."""
        got = self._copies.pop(str(loc), None)
        if got is not None:
            shutil.rmtree(got[0].parent, ignore_errors=True)


@contextlib.contextmanager
def reported_as(local: Path | None, loc: Location) -> Iterator[None]:
    """An SfdiaError raised while reading ``local``, the copy of ``loc``, names ``loc``."""
    try:
        yield
    except SfdiaError as exc:
        if local is None or str(local) == str(loc) or type(exc).__init__ is not \
                SfdiaError.__init__:
            raise
        detail = exc.detail.replace(str(local), str(loc))
        value = None if exc.value is None else exc.value.replace(str(local), str(loc))
        raise type(exc)(detail, param=exc.param, value=value, refs=exc.refs) from None


_SHARED: contextvars.ContextVar[LocalCopies | None] = contextvars.ContextVar(
    "sfdia_shared_copies", default=None)


@contextlib.contextmanager
def shared_copies() -> Iterator[LocalCopies]:
    """Within the block, each remote file read through :func:`local_copy` is fetched once and
    kept until the block ends (a command that reads its logs several times, ``sfdia train``:
    the data, the hygiene mask, the inner models of ``--cross-fit``). Outside such a block a
    remote file is fetched for each read and deleted after it."""
    with LocalCopies() as copies:
        token = _SHARED.set(copies)
        try:
            yield copies
        finally:
            _SHARED.reset(token)


@contextlib.contextmanager
def local_copy(loc: Location) -> Iterator[Path]:
    """A local path with the content of ``loc`` for a reader that needs one: a local path as it
    is; a URL's copy (checked to be a file first; kept by an enclosing :func:`shared_copies`,
    else deleted when the block ends). An SfdiaError raised in the block names ``loc``, not
    the copy (:func:`reported_as`)."""
    if not is_url(loc):
        yield Path(loc)
        return
    url = str(loc)
    shared = _SHARED.get()
    with contextlib.ExitStack() as stack:
        copies = shared if shared is not None else stack.enter_context(LocalCopies())
        if url not in copies._copies:
            check_file(url)
        local = copies.path(url)
        with reported_as(local, url):
            yield local


def rename_source(meta: dict[str, Any], notes: list[str], local: str, source: str) -> None:
    """A table read from ``local``, the copy of ``source``, names ``source``: its ``meta``
    (``source`` and any text naming the copy) and ``notes``, changed in place."""
    meta["source"] = source
    for k, v in list(meta.items()):
        if isinstance(v, str) and local in v:
            meta[k] = v.replace(local, source)
    notes[:] = [n.replace(local, source) for n in notes]


# --- writing -----------------------------------------------------------------------------------
def upload(local: Path, url: str) -> None:
    """Put the complete local file ``local`` at ``url``, never as half a file: one ``put`` to an
    object store (:data:`OBJECT_STORES`), else a hidden temporary name beside the target moved
    onto it. A failure leaves the target as it was and is one DataError naming it."""
    fs, path = filesystem(url, write=True)
    proto = protocol(url)
    _forget_folders(url)  # a folder fetched in this process that holds url is out of date
    with storage_errors(url, "write there"):
        if proto in OBJECT_STORES:
            fs.put_file(str(local), path)
            return
        folder = fs._parent(path)
        if folder:
            fs.makedirs(folder, exist_ok=True)
        tmp = f"{folder.rstrip('/')}/.{name(url)}.{uuid.uuid4().hex[:12]}.part"
        try:
            fs.put_file(str(local), tmp)
            fs.mv(tmp, path)
        except BaseException:
            with contextlib.suppress(Exception):
                if fs.exists(tmp):
                    fs.rm(tmp)
            raise


def remove(url: str) -> None:
    """Delete the file at ``url`` (none there: nothing to do); one DataError naming it if the
    storage refuses."""
    fs, path = filesystem(url, write=True)
    _forget_folders(url)
    with storage_errors(url, "delete it"):
        if fs.exists(path):
            fs.rm(path)


@contextlib.contextmanager
def staged_output(url: str, suffix_: str | None = None) -> Iterator[Path]:
    """Yield a local temporary file named as ``url`` (its suffix, or ``suffix_``: writers pick
    the format by it); once the block ends without error it is :func:`upload`\\ ed onto ``url``.
    The local file is deleted either way."""
    folder = Path(tempfile.mkdtemp(prefix="sfdia-out-"))
    nm = name(url)
    tmp = folder / (nm if suffix_ is None or nm.endswith(suffix_) else nm + suffix_)
    try:
        yield tmp
        upload(tmp, url)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@contextlib.contextmanager
def staged_folder(loc: Location) -> Iterator[Path]:
    """A local folder to write files into for ``loc``: ``loc`` itself, or for a URL a temporary
    folder whose every file is :func:`upload`\\ ed below ``loc`` once the block ends without
    error."""
    if not is_url(loc):
        yield Path(loc)
        return
    folder = Path(tempfile.mkdtemp(prefix="sfdia-out-"))
    try:
        yield folder
        for f in sorted(p for p in folder.rglob("*") if p.is_file()):
            upload(f, str(join(loc, *f.relative_to(folder).parts)))
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def check_writable(url: str, *, directory: bool = False) -> None:
    """Before any work: ``url`` can be written (a file, or with ``directory`` a folder to write
    files into). Its protocol must load, a file must not be a folder (and a folder not a file),
    and a small probe object written where it goes (removed at once; on a file system with
    folders, in the nearest folder that exists: none is made) proves the permission. One
    DataError naming what is wrong."""
    fs, path = filesystem(url, write=True)
    with storage_errors(url, "look it up"):
        is_dir = bool(fs.isdir(path))
        is_file = not is_dir and bool(fs.exists(path))
    if not directory and is_dir:
        raise DataError(f"{url}: is a directory; give a file name")
    if directory and is_file:
        raise DataError(f"{url}: exists and is not a directory")
    folder = path if directory else fs._parent(path)
    with storage_errors(url, "write there"):
        if protocol(url) not in OBJECT_STORES:
            # folders are made by the writers: probe the nearest one that exists, make none
            while folder and not fs.exists(folder) and fs._parent(folder) != folder:
                folder = fs._parent(folder)
        probe = f"{folder.rstrip('/')}/.sfdia-probe.{uuid.uuid4().hex[:12]}"
        fs.pipe_file(probe, b"")
    with contextlib.suppress(Exception):  # allowed to write but not to delete: harmless
        fs.rm(probe)


# --- folders fetched whole and cached -------------------------------------------------------------
class Fetched(NamedTuple):
    """A remote folder's local copy: where it is, and the SHA-256 over its files' contents in
    the order they were named."""

    path: Path
    sha256: str


_FOLDERS: dict[tuple[str, tuple[str, ...]], Fetched] = {}


def fetched_folder(url: str, names: Sequence[str]) -> Fetched | None:
    """The local copy :func:`fetch_folder` made of the files ``names`` of ``url`` in this
    process (None: none, or one written over since)."""
    got = _FOLDERS.get((url, tuple(names)))
    return got if got is not None and got.path.is_dir() else None


def _forget_folders(url: str) -> None:
    """Forget the fetched folders that ``url`` is in: a later read fetches them again."""
    for key in [k for k in _FOLDERS if url == k[0] or url.startswith(k[0].rstrip("/") + "/")]:
        del _FOLDERS[key]


def cache_dir() -> Path:
    """The local cache of fetched folders: ``$SFDIA_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/sfdia`` (``~/.cache/sfdia``)."""
    env = os.environ.get("SFDIA_CACHE_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "sfdia"


def fetch_folder(url: str, names: Sequence[str], kind: str) -> Fetched:
    """The files ``names`` of the remote folder ``url``, fetched once per process into
    ``cache_dir()/kind/<sha256>/`` (the SHA-256 over their contents in order; a folder that
    changed at the URL gets a new one; two processes that fetch the same content share it,
    each moving its complete copy into place by a rename). A missing file is one DataError."""
    key = (url, tuple(names))
    if key in _FOLDERS and _FOLDERS[key].path.is_dir():
        return _FOLDERS[key]
    base = cache_dir() / kind
    try:
        base.mkdir(parents=True, exist_ok=True)
        incoming = Path(tempfile.mkdtemp(prefix=".incoming-", dir=base))
    except OSError as exc:
        raise DataError(f"{base}: cannot make the local cache there ({exc.strerror or exc}); "
                        "set SFDIA_CACHE_DIR to a writable folder") from None
    try:
        h = hashlib.sha256()  # over the contents one after the other, as a local folder's
        for n in names:
            fetch(str(join(url, n)), incoming / n, also=h)
        digest = h.hexdigest()
        final = base / digest
        if not final.is_dir():
            with contextlib.suppress(OSError):  # another process was first: same content
                os.replace(incoming, final)
    finally:
        shutil.rmtree(incoming, ignore_errors=True)
    _FOLDERS[key] = Fetched(final, digest)
    return _FOLDERS[key]


__all__ = ["CLOUD_PACKAGES", "COMPANIONS", "OBJECT_STORES", "Fetched", "LocalCopies", "Location",
           "cache_dir", "check_file", "check_writable", "exists", "expand", "fetch",
           "fetch_folder", "fetched_folder", "filesystem", "identity", "is_url", "isdir",
           "isfile", "join", "local_copy", "location", "name", "open_read", "parent",
           "parse_storage_options", "protocol", "read_bytes", "remove", "rename_source",
           "reported_as", "resolve", "set_storage_options", "sha256", "shared_copies",
           "sidecar_of", "staged_folder", "staged_output", "stem", "storage_errors",
           "storage_options", "suffix", "upload"]

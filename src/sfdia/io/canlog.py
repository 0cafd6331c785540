"""CAN log readers and the log -> sensor table conversion.

Readers return :class:`CanFrames`: flat NumPy arrays (time, identifier, extended flag, data length,
data as ``(n, 8)`` bytes) plus what was skipped and why. Formats:

* candump log format ``(1634254884.935126) can1 0CF00100#FFFFFFFF00FFFFFF`` and candump's pretty
  format `` (000.005001)  can0  18FEDF00   [8]  8A A0 28 7D ...`` (absolute, zero-based or delta
  timestamps; with or without ``-x`` direction columns): own parsers, vectorised in polars (regular
  expressions over all lines at once), so an hour of a loaded bus reads in seconds. The format is
  sniffed from the content, not the suffix (both occur as ``.log``).
* ``.asc``, ``.blf``, ``.trc``, ``.mf4`` (ASAM bus logging): python-can's readers.

Lines that are not frames (garbage, truncated lines, error frames, remote frames, CAN FD frames
longer than 8 bytes) are counted and reported, never fatal. Each frame keeps its bus channel
(candump: the interface, ``can0``; .asc / .blf / .trc: the channel number as the file writes it,
``1``, ``2``): ``read_can_log(..., channel=)`` keeps one, and :func:`can_log_to_table` refuses to
merge several channels that carry the sensors' parameter groups. A truncated .blf (python-can
stops silently at a short last container) is detected from the file size and object count its
header announces and reported as "truncated at object N / byte B". :func:`can_log_to_table` decodes the
J1939 parameters of a sensor configuration (:mod:`sfdia.realtime.codec`,
:mod:`sfdia.realtime.channels`) and resamples them to a uniform grid by zero-order hold with a
staleness limit: a channel whose message stopped arriving becomes missing instead of being held
forever.
"""

from __future__ import annotations

import gc
import math
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from sfdia.errors import DataError
from sfdia.io.table import Table

CANDUMP_LOG = "candump-log"
CANDUMP_PRETTY = "candump"
PYTHON_CAN_SUFFIXES = {".asc": "asc", ".blf": "blf", ".trc": "trc", ".mf4": "mf4"}
FORMATS = (CANDUMP_LOG, CANDUMP_PRETTY, "asc", "blf", "trc", "mf4")
_EXAMPLES = 3  # garbage lines quoted in the notes

_RE_LOG = (
    r"^\s*\((?<ts>\d+(?:\.\d*)?)\)\s+(?<ch>\S+)\s+(?<id>[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})"
    r"(?<sep>##?)(?<data>[0-9A-Fa-f]*|R\d*)(?:\s+\S+)?\s*$"
)
_RE_PRETTY = (
    r"^\s*(?:\((?<ts>\d+(?:\.\d*)?)\)\s+)?(?<ch>\S+)\s+(?:(?:RX|TX)\s+\S+\s+\S+\s+)?"
    r"(?<id>[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})\s+\[(?<dlc>\d{1,2})\]"
    r"(?<data>(?:\s+[0-9A-Fa-f]{2})*)(?<rest>\s+(?:remote request|'.*'|ERRORFRAME.*)?)?\s*$"
)


@dataclass
class CanFrames:
    """Frames of a log as arrays, with the reader's account of what it skipped."""

    t: np.ndarray  # float64 seconds (as recorded; sorted)
    can_id: np.ndarray  # uint32, 11 or 29 bits
    extended: np.ndarray  # bool
    dlc: np.ndarray  # uint8, 0..8
    data: np.ndarray  # (n, 8) uint8, bytes past dlc are 0xFF
    source: str = ""
    format: str = ""
    lines: int = 0  # text lines read (text formats)
    garbage: int = 0  # lines / records that are not frames
    garbage_examples: list[tuple[int, str]] = field(default_factory=list)
    skipped: Counter = field(default_factory=Counter)  # reason -> count (error/remote/FD frames)
    notes: list[str] = field(default_factory=list)
    # per frame, the index of its bus channel in ``channel_names`` (candump: the interface name,
    # can0; .asc / .blf / .trc: the channel number as the file writes it, 1, 2, ...)
    channel: np.ndarray = field(default_factory=lambda: np.empty(0, np.uint16))
    channel_names: list[str] = field(default_factory=list)
    truncated: str | None = None  # where a truncated file ends (.blf), else None
    out_of_order: int = 0  # frames whose timestamp was earlier than the previous frame's (sorted)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def channel_counts(self) -> dict[str, int]:
        """Frames per channel name (one unnamed channel when the reader gave none)."""
        if self.channel.shape[0] != len(self) or not self.channel_names:
            return {"": len(self)} if len(self) else {}
        n = np.bincount(self.channel, minlength=len(self.channel_names))
        return {name: int(n[k]) for k, name in enumerate(self.channel_names) if n[k]}

    def select(self, mask: np.ndarray) -> CanFrames:
        """The frames where ``mask`` is true (the reader's account kept)."""
        ch = self.channel[mask] if self.channel.shape[0] == len(self) else self.channel
        return CanFrames(self.t[mask], self.can_id[mask], self.extended[mask], self.dlc[mask],
                         self.data[mask], self.source, self.format, self.lines, self.garbage,
                         list(self.garbage_examples), Counter(self.skipped), list(self.notes),
                         ch, list(self.channel_names), self.truncated, self.out_of_order)

    def only_channel(self, name: str) -> CanFrames:
        """The frames of channel ``name``; a :class:`DataError` listing the channels if the log
        has none of it."""
        counts = self.channel_counts()
        if name not in self.channel_names or name not in counts:
            raise DataError(f"{self.source}: no frames on channel {name!r}; channels in the log: "
                            + (_describe(counts) or "none"))
        k = self.channel_names.index(name)
        out = self.select(self.channel == k)
        out.notes.append(f"{self.source}: channel {name}: {len(out)} of {len(self)} frames kept "
                         f"({_describe(counts)})")
        return out

    def report(self) -> list[str]:
        """Human-readable notes: garbage and skipped frames, repairs."""
        out = list(self.notes)
        if self.garbage:
            ex = "; ".join(f"line {n}: {s[:60]!r}" if n > 0 else repr(s[:80])
                           for n, s in self.garbage_examples)
            out.append(f"{self.source}: {self.garbage} garbage line(s)/record(s) skipped ({ex})")
        for why, n in sorted(self.skipped.items()):
            out.append(f"{self.source}: {n} {why} skipped")
        return out


def _describe(counts: dict[str, int]) -> str:
    return ", ".join(f"{name or '(unnamed)'} {n} frame(s)" for name, n in counts.items())


def _codes(names: pl.Series) -> tuple[np.ndarray, list[str]]:
    """Channel names per frame -> (uint16 codes, names in order of first appearance)."""
    uniq = names.unique(maintain_order=True).to_list()
    codes = names.replace_strict(uniq, list(range(len(uniq))), return_dtype=pl.UInt16)
    return codes.to_numpy().astype(np.uint16), [str(u) for u in uniq]


# --- format detection ---------------------------------------------------------------------------

def sniff_format(path: str | Path) -> str:
    """Format of a CAN log: by suffix for binary/vendor formats, by content for candump text."""
    p = Path(path)
    suf = p.suffix.lower()
    if suf in PYTHON_CAN_SUFFIXES:
        return PYTHON_CAN_SUFFIXES[suf]
    try:
        with open(p, "rb") as fh:
            head = fh.read(65536).decode("utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise DataError(f"{p}: cannot read: {exc.strerror}") from None
    n_log = n_pretty = 0
    import re

    rl, rp = re.compile(_RE_LOG.replace("?<", "?P<")), re.compile(_RE_PRETTY.replace("?<", "?P<"))
    for line in head[:500]:
        if rl.match(line):
            n_log += 1
        elif rp.match(line):
            n_pretty += 1
    if n_log == 0 and n_pretty == 0:
        raise DataError(
            f"{p}: not a recognised CAN log (no candump lines in its first {min(len(head), 500)} "
            f"lines); supported: candump log / pretty text, {', '.join(PYTHON_CAN_SUFFIXES)}"
        )
    return CANDUMP_LOG if n_log >= n_pretty else CANDUMP_PRETTY


# --- candump text (vectorised) ------------------------------------------------------------------

CHUNK_BYTES = 64 << 20  # text read and parsed at a time: bounds memory on hour-long logs


def _read_chunks(path: Path, chunk_bytes: int = CHUNK_BYTES):
    """Text of ``path`` in pieces that end at a line break (the last piece may not)."""
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise DataError(f"{path}: cannot read: {exc.strerror}") from None
    with fh:
        rest = b""
        while True:
            block = fh.read(chunk_bytes)
            if not block:
                break
            block = rest + block
            cut = block.rfind(b"\n")
            if cut < 0:
                rest = block
                continue
            rest = block[cut + 1:]
            yield block[:cut].decode("utf-8", errors="replace")
        if rest:
            yield rest.decode("utf-8", errors="replace")


def _hex_to_bytes(hexdata: pl.Series) -> np.ndarray:
    """(n,) hex strings of at most 16 digits (even length) -> (n, 8) uint8, padded with 0xFF."""
    n = hexdata.len()
    padded = hexdata.str.pad_end(16, "F")
    hi = padded.str.slice(0, 8).str.to_integer(base=16, strict=False).cast(pl.UInt32).to_numpy()
    lo = padded.str.slice(8, 8).str.to_integer(base=16, strict=False).cast(pl.UInt32).to_numpy()
    out = np.empty((n, 8), dtype=np.uint8)
    out[:, :4] = hi.astype(">u4").view(np.uint8).reshape(n, 4)
    out[:, 4:] = lo.astype(">u4").view(np.uint8).reshape(n, 4)
    return out


def _read_candump(path: Path, fmt: str, chunk_bytes: int = CHUNK_BYTES) -> CanFrames:
    frames = CanFrames(*_empty(), source=str(path), format=fmt)
    parts: list[tuple[np.ndarray, ...]] = []
    counts = {"matched": 0, "no_ts": 0}
    for text in _read_chunks(path, chunk_bytes):
        lines = pl.Series("line", [text]).str.split("\n").explode()
        part = _parse_lines(lines, fmt, frames.lines, frames, counts)
        frames.lines += lines.len()
        if part is not None:
            parts.append(part)
    if counts["matched"] and counts["no_ts"] == counts["matched"]:
        raise DataError(
            f"{path}: candump lines without timestamps; record with `candump -t a` (or -t z, -L)"
        )
    if counts["no_ts"]:
        frames.garbage += counts["no_ts"]
        frames.notes.append(f"{path}: {counts['no_ts']} frame line(s) without a timestamp skipped")
    if not parts:
        frames.notes.append(f"{path}: no CAN frames in {frames.lines} lines")
        return frames
    frames.t, frames.can_id, frames.extended, frames.dlc, frames.data = (
        np.concatenate([p[k] for p in parts]) for k in range(5)
    )
    frames.channel, frames.channel_names = _codes(pl.concat([p[5] for p in parts]))
    t = frames.t
    if fmt == CANDUMP_PRETTY and t.size > 2:
        d = np.diff(t)
        if np.count_nonzero(d < 0) > 0.01 * d.size:
            frames.t = np.cumsum(t)
            frames.notes.append(f"{path}: delta timestamps (candump -t d) integrated to times")
    _sort_by_time(frames)
    return frames


def _parse_lines(
    lines: pl.Series, fmt: str, line0: int, frames: CanFrames, counts: dict[str, int]
) -> tuple[np.ndarray, ...] | None:
    """Frames of one piece of a candump file (line numbers from ``line0 + 1``); garbage and
    skipped frames are added to ``frames``' counters."""
    n_lines = lines.len()
    stripped = lines.str.strip_chars()
    blank = (stripped.str.len_chars() == 0) | stripped.str.starts_with("#")
    regex = _RE_LOG if fmt == CANDUMP_LOG else _RE_PRETTY
    g = lines.str.extract_groups(regex).struct.unnest()
    lineno = np.arange(line0 + 1, line0 + n_lines + 1, dtype=np.int64)
    g = g.with_columns(pl.Series("lineno", lineno))
    matched = g["id"].is_not_null()
    bad = ~matched & ~blank
    n_bad = int(bad.sum())
    if n_bad:
        frames.garbage += n_bad
        idx = np.flatnonzero(bad.to_numpy())[:_EXAMPLES]
        _keep_examples(frames, [(line0 + int(i) + 1, lines[int(i)]) for i in idx])
    g = g.filter(matched)
    if g.height == 0:
        return None

    id_str = g["id"]
    if fmt == CANDUMP_LOG:
        data = g["data"]
        fd = g["sep"] == "##"
        remote = data.str.starts_with("R")
        nbytes = data.str.len_chars() // 2
        odd = (data.str.len_chars() % 2 == 1) & ~remote & ~fd
        too_long = (nbytes > 8) & ~fd
        dlc_ok = ~fd & ~remote & ~odd & ~too_long
        if int(odd.sum()) or int(too_long.sum()):
            _add_garbage(frames, g, odd | too_long, "odd or over-long data field")
        dlc = nbytes
    else:
        data = g["data"].str.replace_all(r"\s+", "")
        dlc = g["dlc"].cast(pl.Int64, strict=False)
        nbytes = data.str.len_chars() // 2
        rest = g["rest"].fill_null("").str.strip_chars()
        remote = rest.str.starts_with("remote")
        errf = rest.str.starts_with("ERRORFRAME")
        fd = (dlc > 8) & ~remote
        mismatch = (nbytes != dlc) & ~remote & ~fd & ~errf
        if int(mismatch.sum()):
            _add_garbage(frames, g, mismatch, "data length mismatch")
        dlc_ok = ~fd & ~remote & ~mismatch & ~errf
        if int(errf.sum()):
            frames.skipped["error frame(s)"] += int(errf.sum())
    ids = id_str.str.to_integer(base=16, strict=False).cast(pl.Int64).to_numpy()
    ext = (id_str.str.len_chars() == 8).to_numpy()
    err_flag = ext & (ids > 0x1FFFFFFF)  # CAN_ERR_FLAG (0x20000000) set: an error frame
    ok = dlc_ok.to_numpy()
    keep = ok & ~err_flag
    if int(remote.sum()):
        frames.skipped["remote frame(s)"] += int(remote.sum())
    if int(fd.sum()):
        frames.skipped["CAN FD frame(s) (not J1939 classic)"] += int(fd.sum())
    if int((err_flag & ok).sum()):
        frames.skipped["error frame(s)"] += int((err_flag & ok).sum())
    ts = g["ts"].cast(pl.Float64, strict=False).to_numpy()
    counts["matched"] += int(keep.sum())
    no_ts = keep & ~np.isfinite(ts)
    counts["no_ts"] += int(no_ts.sum())
    keep &= ~no_ts
    return (
        ts[keep],
        ids[keep].astype(np.uint32),
        ext[keep],
        dlc.to_numpy()[keep].astype(np.uint8),
        _hex_to_bytes(data.filter(pl.Series(keep))),
        g["ch"].filter(pl.Series(keep)),
    )


def _add_garbage(frames: CanFrames, g: pl.DataFrame, mask: pl.Series, why: str) -> None:
    frames.garbage += int(mask.sum())
    sub = g.filter(mask).head(_EXAMPLES)
    _keep_examples(frames, [(int(r["lineno"]), f"{why}: {r['id']} {r['data']}")
                            for r in sub.iter_rows(named=True)])


def _keep_examples(frames: CanFrames, new: list[tuple[int, str]]) -> None:
    """Keep the first garbage lines of the file (by line number) as examples."""
    frames.garbage_examples = sorted(frames.garbage_examples + new)[:_EXAMPLES]


def _empty():
    return (np.empty(0), np.empty(0, np.uint32), np.empty(0, bool), np.empty(0, np.uint8),
            np.empty((0, 8), np.uint8))


def _sort_by_time(frames: CanFrames) -> None:
    t = frames.t
    if t.size > 1 and np.any(np.diff(t) < 0):
        n_back = int(np.count_nonzero(np.diff(t) < 0))
        frames.out_of_order += n_back
        order = np.argsort(t, kind="stable")
        frames.t, frames.can_id = t[order], frames.can_id[order]
        frames.extended, frames.dlc, frames.data = (
            frames.extended[order], frames.dlc[order], frames.data[order]
        )
        if frames.channel.shape[0] == t.shape[0]:
            frames.channel = frames.channel[order]
        frames.notes.append(f"{frames.source}: {n_back} frame(s) out of time order; sorted by time")


# --- python-can formats -------------------------------------------------------------------------

_STOP = object()
_MAX_RESUMES = 100_000


def _resilient(reader, fmt: str, frames: CanFrames):
    """Messages of a python-can reader, surviving malformed records.

    python-can's text readers (.asc, .trc) raise on some malformed lines, which ends their
    generator. Their file stays open after the bad line, so a new generator over the same reader
    (its header step disabled: the header was read already) carries on after it. Each such line
    counts as garbage. Binary readers cannot resume: reading stops there, noted."""
    it = iter(reader)
    resumes = 0
    while True:
        try:
            msg = next(it)
        except StopIteration:
            return
        except Exception as exc:  # a damaged record: count it, carry on where possible
            frames.garbage += 1
            if len(frames.garbage_examples) < _EXAMPLES:
                frames.garbage_examples.append((0, f"{type(exc).__name__}: {exc}"))
            if fmt in ("asc", "trc") and resumes < _MAX_RESUMES and hasattr(reader, "file"):
                resumes += 1
                reader._extract_header = lambda: None  # resume after the bad line
                it = iter(reader)
                continue
            frames.notes.append(
                f"{frames.source}: reading stopped at a damaged record: {type(exc).__name__}: {exc}"
            )
            yield _STOP
            return
        yield msg


def _read_python_can(path: Path, fmt: str) -> CanFrames:
    import can

    frames = CanFrames(*_empty(), source=str(path), format=fmt)
    t, ids, ext, dlcs, rows, chans = [], [], [], [], [], []
    # python-can counts .asc / .blf channels from 0; the files (and Vector's tools) from 1
    one_based = fmt in ("asc", "blf")
    objects = 0
    skipped: Counter = Counter()
    err = None
    old_hook = sys.unraisablehook
    # asammdf's half-built reader of a damaged MF4 raises again in __del__; keep that off stderr
    sys.unraisablehook = lambda _: None
    try:
        try:
            # the reader of the format asked for: can.LogReader would go by the suffix and
            # read (and label) a file given with --format as something else
            reader = {"asc": can.ASCReader, "blf": can.BLFReader, "trc": can.TRCReader,
                      "mf4": can.MF4Reader}[fmt](str(path))
        except Exception as exc:
            err = f"{type(exc).__name__}: {exc}" if not str(exc) else str(exc)
        gc.collect()
    finally:
        sys.unraisablehook = old_hook
    if err is not None:
        raise DataError(f"{path}: cannot open as a {fmt} CAN log: {err}")
    with reader:
        for msg in _resilient(reader, fmt, frames):
            if msg is _STOP:
                break
            objects += 1
            if msg.is_error_frame:
                skipped["error frame(s)"] += 1
                continue
            if msg.is_remote_frame:
                skipped["remote frame(s)"] += 1
                continue
            d = bytes(msg.data)
            if msg.is_fd and len(d) > 8:
                skipped["CAN FD frame(s) (not J1939 classic)"] += 1
                continue
            if len(d) > 8 or msg.arbitration_id > (0x1FFFFFFF if msg.is_extended_id else 0x7FF):
                frames.garbage += 1
                continue
            ch = msg.channel
            chans.append("" if ch is None else str(ch + 1) if one_based and isinstance(ch, int)
                         else str(ch))
            t.append(msg.timestamp)
            ids.append(msg.arbitration_id)
            ext.append(msg.is_extended_id)
            dlcs.append(len(d))
            rows.append(d.ljust(8, b"\xff"))
        if fmt == "blf":
            _check_blf_size(path, reader, objects, frames)
    frames.skipped = skipped
    frames.lines = len(t) + frames.garbage + sum(skipped.values())
    if t:
        frames.channel, frames.channel_names = _codes(pl.Series(chans, dtype=pl.String))
        frames.t = np.asarray(t, dtype=np.float64)
        frames.can_id = np.asarray(ids, dtype=np.uint32)
        frames.extended = np.asarray(ext, dtype=bool)
        frames.dlc = np.asarray(dlcs, dtype=np.uint8)
        frames.data = np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(-1, 8).copy()
        _sort_by_time(frames)
    return frames


_BLF_HEADER_SIZE = 144  # python-can's (and Vector's) file header: a header never updated


def _check_blf_size(path: Path, reader, objects: int, frames: CanFrames) -> None:
    """python-can ends a truncated .blf silently (a short last container reads as the end of
    the file): compare the file with the size and object count its header announces."""
    want = getattr(reader, "file_size", None)
    count = getattr(reader, "object_count", None)
    try:
        size = path.stat().st_size
    except OSError:
        return
    if not isinstance(want, int) or not isinstance(count, int):
        return
    if want > size:
        frames.truncated = f"object {objects + 1} / byte {size}"
        frames.notes.append(
            f"{path}: truncated at object {objects + 1} / byte {size}: the header announces "
            f"{want} bytes and {count} objects; {objects} object(s) read, the rest is missing")
    elif want <= _BLF_HEADER_SIZE < size and count == 0:
        frames.notes.append(f"{path}: the file's header was never completed (the recording was "
                            "not closed): whether the file is complete cannot be checked")


def read_can_log(path: str | Path, fmt: str | None = None,
                 channel: str | None = None) -> CanFrames:
    """Read a CAN log into :class:`CanFrames`. ``fmt``: one of :data:`FORMATS` or None (sniff).
    ``channel``: keep only that bus channel (the interface name for candump logs, ``can1``; the
    channel number as written in the file for .asc / .blf / .trc, ``1``, ``2``)."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: no such file")
    if fmt is None or fmt == "auto":
        fmt = sniff_format(p)
    if fmt not in FORMATS:
        raise DataError(f"unknown CAN log format {fmt!r}; allowed: auto, {', '.join(FORMATS)}")
    frames = _read_candump(p, fmt) if fmt in (CANDUMP_LOG, CANDUMP_PRETTY) else \
        _read_python_can(p, fmt)
    return frames.only_channel(str(channel)) if channel is not None else frames


# --- decode + resample --------------------------------------------------------------------------

def hold_resample(
    t_src: np.ndarray, v_src: np.ndarray, grid: np.ndarray, stale_s: float
) -> np.ndarray:
    """Zero-order hold of samples (t_src sorted) onto ``grid``: the latest sample at or before each
    grid time, NaN where there is none or it is older than ``stale_s``."""
    out = np.full(grid.shape, np.nan)
    if t_src.size == 0:
        return out
    k = np.searchsorted(t_src, grid, side="right") - 1
    ok = k >= 0
    kk = np.where(ok, k, 0)
    ok &= (grid - t_src[kk]) <= stale_s
    out[ok] = v_src[kk[ok]]
    return out


def hold_reasons(
    t_src: np.ndarray, r_src: np.ndarray, grid: np.ndarray, stale_s: float
) -> np.ndarray:
    """The reason (:class:`sfdia.realtime.codec.Reason` code) of each held grid sample of
    :func:`hold_resample`: the held frame's own reason, ``TIMEOUT`` where the latest frame is
    older than ``stale_s``, ``NO_DATA`` before the first frame — what the live sampler reports."""
    from sfdia.realtime.codec import Reason

    out = np.full(grid.shape, int(Reason.NO_DATA), dtype=np.uint8)
    if t_src.size == 0:
        return out
    k = np.searchsorted(t_src, grid, side="right") - 1
    seen = k >= 0
    kk = np.where(seen, k, 0)
    fresh = seen & ((grid - t_src[kk]) <= stale_s)
    out[fresh] = r_src[kk[fresh]]
    out[seen & ~fresh] = int(Reason.TIMEOUT)
    return out


def missing_runs(t: np.ndarray, reasons: np.ndarray, limit: int = 10_000) -> list[list]:
    """Runs of samples without a valid value, ``[t_start, t_end, reason code]`` (times of the
    first and last sample of the run), at most ``limit`` (the first ones)."""
    bad = reasons != 0
    if not bad.any():
        return []
    # a run starts where the reason changes to a non-zero one
    change = np.flatnonzero(np.diff(reasons.astype(np.int16), prepend=-1) != 0)
    out = []
    for j, a in enumerate(change):
        if not bad[a]:
            continue
        b = (change[j + 1] if j + 1 < change.size else reasons.size) - 1
        out.append([float(t[a]), float(t[b]), int(reasons[a])])
        if len(out) >= limit:
            break
    return out


def default_stale_s(period_s: float | None) -> float:
    """Staleness limit / timeout of a message: three nominal periods (3 s if the period is
    unknown)."""
    return 3.0 * period_s if period_s else 3.0


def _one_channel(frames: CanFrames, smap, codec) -> CanFrames:
    """The frames to decode when no channel was chosen (see :func:`can_log_to_table`)."""
    from sfdia.realtime.j1939 import pgns_of

    counts = frames.channel_counts()
    if len(counts) <= 1:
        return frames
    wanted = {c.pgn for c in smap.channels}
    if smap.baro is not None:
        wanted.add(smap.baro.pgn)
    relevant = np.isin(pgns_of(frames.can_id), np.array(sorted(wanted), dtype=np.uint32))
    relevant &= frames.extended
    per = np.bincount(frames.channel[relevant], minlength=len(frames.channel_names))
    carrying = [frames.channel_names[k] for k in np.flatnonzero(per)]
    detail = ", ".join(f"{name or '(unnamed)'} {n} frame(s), "
                       f"{int(per[frames.channel_names.index(name)])} with the sensors' "
                       f"parameter groups" for name, n in counts.items())
    if len(carrying) > 1:
        raise DataError(
            f"{frames.source}: frames of {len(counts)} CAN channels ({detail}); the sensors' "
            f"parameters are on {', '.join(carrying)} and cannot be merged: choose one with "
            f"--channel (one of {', '.join(n for n in counts if n)})")
    if not carrying:
        frames.notes.append(f"{frames.source}: frames of {len(counts)} CAN channels ({detail}); "
                            "none carries the sensors' parameter groups")
        return frames
    out = frames.only_channel(carrying[0])
    out.notes[-1] = (f"{frames.source}: frames of {len(counts)} CAN channels ({detail}): "
                     f"only {carrying[0]} carries the sensors' parameter groups, it is used "
                     "(--channel to choose)")
    return out


def _one_source(frames: CanFrames, smap, source_address: int | None) -> CanFrames:
    """The frames to decode by source address: J1939 decodes by parameter group from any sender,
    so a group sent by two nodes (two engine controllers, or sfdia's own validated groups logged
    beside the engine's) would interleave two values into one channel. With ``source_address``
    only that node's frames of the sensors' groups are kept; without it, a group of the sensors
    sent from several addresses is refused with the addresses and counts, unless only one of
    them carries valid values of the sensors' parameters (a cab controller repeating a group with
    every field "not available", as the research truck's SA 49 does with LFE and CCVS): the
    others' frames of that group are then left out, noted."""
    from sfdia.realtime.j1939 import pgns_of

    wanted = {c.pgn for c in smap.channels}
    if smap.baro is not None:
        wanted.add(smap.baro.pgn)
    pgn = pgns_of(frames.can_id)
    sa = (frames.can_id & 0xFF).astype(np.int64)
    relevant = np.isin(pgn, np.array(sorted(wanted), dtype=np.uint32)) & frames.extended
    if source_address is not None:
        if not 0 <= int(source_address) <= 253:
            raise DataError(f"source address {source_address}: expected 0..253")
        keep = ~relevant | (sa == int(source_address))
        if not (relevant & keep).any():
            seen = sorted(set(sa[relevant].tolist()))
            raise DataError(f"{frames.source}: no frame of the sensors' parameter groups from "
                            f"source address {int(source_address)}; they come from "
                            + (", ".join(str(x) for x in seen) or "nobody"))
        out = frames.select(keep)
        n = int((relevant & ~keep).sum())
        if n:
            out.notes.append(f"{frames.source}: {n} frame(s) of the sensors' parameter groups "
                             f"from other source addresses than {int(source_address)} left out")
        return out
    clash, drop, dropped = [], np.zeros(len(frames), dtype=bool), []
    params = [c.parameter for c in smap.channels] + ([smap.baro] if smap.baro is not None else [])
    for g in sorted(wanted):
        m = relevant & (pgn == g)
        senders = np.unique(sa[m])
        if senders.size <= 1:
            continue
        # a sender whose frames of the group carry no valid value of the sensors' parameters
        # (a cab controller repeating the group with every field "not available") adds nothing
        # and is left out; two senders with values cannot be merged
        live = [int(a) for a in senders if _any_valid(frames, m & (sa == a), params, g)]
        if len(live) == 1:
            out_of = m & (sa != live[0])
            drop |= out_of
            dropped.append(f"PGN {g} from SA {', '.join(str(int(a)) for a in senders if a != live[0])}"
                           f" ({int(out_of.sum())} frame(s), no valid value)")
            continue
        if not live:
            continue  # nothing valid from anyone: the channel is missing either way
        counts = ", ".join(f"SA {int(a)}: {int(np.count_nonzero(sa[m] == a))}" for a in senders)
        clash.append(f"PGN {g} ({counts})")
    if clash:
        raise DataError(f"{frames.source}: parameter groups of the sensors come from several "
                        f"source addresses, {'; '.join(clash)}: their values cannot be merged "
                        "into one channel; choose the sender with --source-address")
    if dropped:
        out = frames.select(~drop)
        out.notes.append(f"{frames.source}: left out the frames of other senders that carry none "
                         "of the sensors' values: " + "; ".join(dropped))
        return out
    return frames


def _any_valid(frames: CanFrames, mask: np.ndarray, params, pgn: int) -> bool:
    """True if a frame of ``mask`` carries a valid value of one of ``params`` of group ``pgn``."""
    from sfdia.realtime.codec import Reason

    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return False
    word = np.ascontiguousarray(frames.data[idx]).view("<u8").reshape(-1)
    dlc = frames.dlc[idx]
    for p in params:
        if p.pgn != pgn:
            continue
        raw = (word >> np.uint64(p.start)) & np.uint64(p.raw_mask)
        ok = (p.classify_array(raw) == Reason.OK) & (dlc >= p.n_bytes_needed)
        if ok.any():
            return True
    return False


def can_log_to_table(
    log: str | Path | CanFrames,
    config=None,
    rate_hz: float = 10.0,
    stale_s: float | None = None,
    fmt: str | None = None,
    dbc: str | Path | None = None,
    channel: str | None = None,
    source_address: int | None = None,
) -> Table:
    """Decode a CAN log into a :class:`Table` of the sensor configuration's channels, in its names
    and units, on a uniform grid at ``rate_hz`` (``time_s`` from 0 at the first frame).

    ``channel`` keeps one bus channel of a multi-channel log (see :func:`read_can_log`). Without
    it, a log whose frames come from several channels is decoded only if the configuration's
    parameter groups occur on one of them (that channel is used, the counts are noted); if they
    occur on several, a :class:`DataError` lists the channels: the same parameters from two buses
    (or both sides of a gateway, the same frames twice) cannot be merged into one value.
    ``source_address`` keeps the sensors' parameter groups of that sender only; without it, a
    group that comes from several source addresses is refused the same way (:func:`_one_source`).
    ``meta["missing"]`` keeps, per sensor, why its samples have no value: runs
    ``[t_start, t_end, reason code]`` (:func:`missing_runs`, codes of
    :class:`sfdia.realtime.codec.Reason`: timed out, error, not available, …), which
    ``sfdia validate`` turns into the live core's FMI."""
    from sfdia.realtime.channels import SensorMap
    from sfdia.realtime.codec import J1939Codec, Reason, default_codec
    from sfdia.signals import SensorConfig, load_config

    if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and 0 < rate_hz <= 10000):
        raise DataError(f"rate must be a number of Hz in (0, 10000], got {rate_hz!r}")
    if stale_s is not None and not (math.isfinite(stale_s) and stale_s > 0):
        raise DataError(f"staleness limit must be a positive number of seconds, got {stale_s!r}")
    cfg = config if isinstance(config, SensorConfig) else load_config(config or "hdde9")
    codec = default_codec() if dbc is None else J1939Codec(dbc)
    smap = SensorMap.from_config(cfg, codec)
    frames = log if isinstance(log, CanFrames) else read_can_log(log, fmt)
    if channel is not None:
        frames = frames.only_channel(str(channel))
    else:
        frames = _one_channel(frames, smap, codec)
    frames = _one_source(frames, smap, source_address)
    notes = frames.report()
    if len(frames) == 0:
        raise DataError(f"{frames.source}: no CAN frames to decode")
    dec = codec.decode_arrays(frames.can_id, frames.data, frames.dlc, frames.extended, smap.spns)
    t0, t1 = float(frames.t[0]), float(frames.t[-1])
    n = math.floor((t1 - t0) * rate_hz + 1e-9) + 1
    # times from the log's start exactly k / rate (t0 + k/rate − t0 would carry the rounding of
    # an absolute timestamp, ~1e-7 s at 1.7e9 s, into every time and gap of the table)
    rel = np.arange(n) / rate_hz
    grid = t0 + rel
    columns: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    counts: dict[str, dict[str, int]] = {}
    stale_used: dict[str, float] = {}

    def held(spn: int) -> tuple[np.ndarray, float]:
        d = dec[spn]
        lim = stale_s if stale_s is not None else default_stale_s(d.parameter.period_s)
        return hold_resample(frames.t[d.index], d.value, grid, lim), lim

    missing: dict[str, list[list]] = {}  # why a sample has no value: sfdia validate's FMI

    baro = None
    if smap.needs_baro:
        b_arr = dec.get(smap.baro.spn) if smap.baro is not None else None
        if b_arr is not None and np.isfinite(b_arr.value).any():
            baro, _ = held(smap.baro.spn)
            n_def = int(np.count_nonzero(~np.isfinite(baro)))
            msg = "barometric pressure SPN 108 (AMB) from the log"
            if n_def:
                msg += f", {smap.baro_default_kpa} kPa default at {n_def} of {n} samples without it"
        else:
            msg = (f"default barometric pressure {smap.baro_default_kpa} kPa "
                   "(no valid SPN 108 in the log)")
        baro = smap.baro_or_default(baro if baro is not None else np.full(n, np.nan))
        gauged = ", ".join(c.sensor for c in smap.channels if c.add_baro)
        notes.append(f"{gauged}: J1939 gauge pressure made absolute with {msg}")

    for ch in smap.channels:
        d = dec[ch.spn]
        counts[ch.sensor] = d.counts()
        v, lim = held(ch.spn)
        stale_used[ch.sensor] = lim
        columns[ch.sensor] = ch.to_sensor(v, baro) if ch.add_baro else ch.to_sensor(v)
        runs = missing_runs(rel, hold_reasons(frames.t[d.index], d.reason, grid, lim))
        if runs:
            missing[ch.sensor] = runs
        units[ch.sensor] = ch.unit
        p = d.parameter
        n_frames = int(d.index.size)
        if n_frames == 0:
            notes.append(
                f"{ch.sensor} (SPN {ch.spn}, {p.message} PGN {p.pgn}): no frames in the log"
            )
            continue
        bad = {k: v2 for k, v2 in counts[ch.sensor].items() if k != Reason.OK.text}
        if bad:
            txt = ", ".join(f"{v2} {k}" for k, v2 in bad.items())
            notes.append(
                f"{ch.sensor} (SPN {ch.spn}, {p.message}): {n_frames} frame(s), {txt} "
                f"(missing values, not numbers)"
            )
        n_miss = int(np.count_nonzero(~np.isfinite(columns[ch.sensor])))
        if n_miss:
            notes.append(
                f"{ch.sensor}: {n_miss} of {n} samples missing (not available, error, or no "
                f"message within {lim:g} s)"
            )
    for s in smap.not_on_bus:
        notes.append(f"{s}: no SPN in the configuration, not taken from the bus")
    notes.append(
        f"resampled to {rate_hz:g} Hz by zero-order hold (latest value at or before each sample, "
        f"missing when older than the staleness limit: 3 message periods unless set)"
    )
    meta = {
        "source": frames.source,
        "format": frames.format,
        "frames": len(frames),
        "garbage": frames.garbage,
        "skipped": dict(frames.skipped),
        "channels": frames.channel_counts(),
        "truncated": frames.truncated,
        "t0_s": t0,
        "rate_hz": float(rate_hz),
        "stale_s": stale_used,
        "reason_counts": counts,
        "missing": missing,
        "config": cfg.name,
    }
    return Table.from_arrays(rel, columns, units, notes, meta)


# --- what is in a log (sfdia info LOG) ------------------------------------------------------------

DEFAULT_BITRATE = 250_000  # bit/s: J1939-11/-15; 500 kbit/s (J1939-14) is the other common one


def frame_bits(extended: np.ndarray, dlc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bits on the wire of classic CAN data frames: (without stuffing, with the worst-case
    stuffing). A frame is SOF, identifier (11 or 29 bits with SRR and IDE), RTR, two reserved
    bits, DLC (4), data (8 per byte), CRC (15) and its delimiter, ACK slot and delimiter, end of
    frame (7) and the interframe space (3): 47 + 8·n bits standard, 67 + 8·n extended. Stuffing
    (a bit after 5 equal ones) applies from SOF to the CRC, 34 + 8·n or 54 + 8·n bits, at most
    one stuff bit per 4 bits after the first."""
    n = dlc.astype(np.int64)
    ext = np.asarray(extended, dtype=bool)
    base = np.where(ext, 67, 47) + 8 * n
    stuffed_region = np.where(ext, 54, 34) + 8 * n
    return base, base + (stuffed_region - 1) // 4


def summarise_frames(frames: CanFrames, codec=None, bitrate: float = DEFAULT_BITRATE) -> dict:
    """What is in a CAN log, for ``sfdia info LOG``: duration and timing, bus load at
    ``bitrate``, the parameter groups per source address with their names and rates, the source
    addresses, every parameter of the J1939 database the log carries (per sender: frames, valid /
    not available / error shares, min and max of the valid values), and the errors found
    (garbage lines, skipped frames, out-of-order timestamps, groups the database does not know,
    standard-id frames, a truncated file). A JSON-ready dict."""
    from sfdia.realtime.codec import Reason, default_codec
    from sfdia.realtime.j1939 import pgns_of
    from sfdia.realtime.pgn_names import SA_NAMES, pgn_name

    if not (isinstance(bitrate, int | float) and math.isfinite(bitrate) and bitrate > 0):
        raise DataError(f"bit rate must be a positive number of bit/s, got {bitrate!r}")
    codec = codec or default_codec()
    n = len(frames)
    t = frames.t
    duration = float(t[-1] - t[0]) if n > 1 else 0.0
    out: dict = {
        "file": frames.source, "format": frames.format, "frames": n, "lines": frames.lines,
        "duration_s": duration,
        "start": None, "timestamps": "none" if n == 0 else (
            "absolute" if float(t[0]) > 1e8 else "relative"),
        "channels": frames.channel_counts(),
        "bitrate": float(bitrate),
    }
    if n and float(t[0]) > 1e8:  # seconds since 1970 (candump -t a, .blf, .asc with a date)
        import datetime as dt

        out["start"] = dt.datetime.fromtimestamp(float(t[0]), dt.UTC).isoformat()
    ext = frames.extended
    bits, bits_worst = frame_bits(ext, frames.dlc)
    load = {"mean_pct": None, "mean_worst_stuffing_pct": None, "peak_1s_pct": None,
            "peak_1s_at_s": None}
    if duration > 0:
        load["mean_pct"] = 100.0 * float(bits.sum()) / (duration * bitrate)
        load["mean_worst_stuffing_pct"] = 100.0 * float(bits_worst.sum()) / (duration * bitrate)
        if duration >= 1.0:
            sec = np.floor(t - t[0]).astype(np.int64)
            per = np.bincount(sec, weights=bits)[: max(1, math.floor(duration))]
            k = int(np.argmax(per))
            load["peak_1s_pct"] = 100.0 * float(per[k]) / bitrate
            load["peak_1s_at_s"] = float(k)
    out["bus_load"] = load
    if n > 1:  # the longest time without any frame: a logger dropout or the bus going quiet
        d_all = np.diff(t)
        k = int(np.argmax(d_all))
        out["longest_silence_s"] = float(d_all[k])
        out["longest_silence_at_s"] = float(t[k] - t[0])
    pgn = pgns_of(frames.can_id)
    sa = (frames.can_id & 0xFF).astype(np.int64)
    groups = []
    keys = np.where(ext, pgn.astype(np.int64) * 256 + sa, -1)
    for key in np.unique(keys[ext]):
        m = keys == key
        g, a = int(key) // 256, int(key) % 256
        tt = t[m]
        d = np.diff(tt)
        acr, name = pgn_name(g)
        params = codec.by_pgn.get(g, [])
        if not name and params:
            name = params[0].message
        period = params[0].period_s if params else None
        groups.append({
            "pgn": g, "pgn_hex": f"0x{g:04X}", "acronym": acr, "name": name, "sa": a,
            "frames": int(m.sum()),
            "rate_hz": float(d.size / (tt[-1] - tt[0])) if d.size and tt[-1] > tt[0] else None,
            "median_period_s": float(np.median(d)) if d.size else None,
            "max_gap_s": float(d.max()) if d.size else None,
            "nominal_period_s": period,
            "dlc": sorted({int(x) for x in frames.dlc[m]}),
            "decoded": bool(params),
        })
    out["groups"] = groups
    sas = []
    for a in np.unique(sa[ext]):
        m = ext & (sa == a)
        sas.append({"sa": int(a), "name": SA_NAMES.get(int(a), ""), "frames": int(m.sum()),
                    "pgns": len(np.unique(pgn[m]))})
    out["source_addresses"] = sas
    dec = codec.decode_arrays(frames.can_id, frames.data, frames.dlc, ext) if n else {}
    rows = []
    for spn, arr in dec.items():
        if arr.index.size == 0:
            continue
        p = arr.parameter
        senders = sa[arr.index]
        for a in np.unique(senders):
            k = senders == a
            r, v = arr.reason[k], arr.value[k]
            ok = r == Reason.OK
            cnt = np.bincount(r, minlength=len(Reason))
            rows.append({
                "spn": int(spn), "name": p.name, "short_name": p.short_name, "kind": p.kind,
                "unit": p.unit, "pgn": p.pgn, "message": p.message, "sa": int(a),
                "frames": int(k.sum()),
                "valid": int(cnt[Reason.OK]), "not_available": int(cnt[Reason.NOT_AVAILABLE]),
                "error": int(cnt[Reason.ERROR]), "reserved": int(cnt[Reason.RESERVED]),
                "short_frame": int(cnt[Reason.SHORT_FRAME]),
                "valid_share": float(ok.mean()),
                "min": float(v[ok].min()) if ok.any() else None,
                "max": float(v[ok].max()) if ok.any() else None,
                "distinct": int(np.unique(v[ok]).size),
                "dbc_range": [p.minimum, p.maximum],
            })
    out["parameters"] = sorted(rows, key=lambda r: (r["pgn"], r["spn"], r["sa"]))
    unknown = sorted({int(g) for g in np.unique(pgn[ext]) if int(g) not in codec.by_pgn})
    errors = {
        "garbage": frames.garbage,
        "garbage_examples": [{"line": ln, "text": txt} for ln, txt in frames.garbage_examples],
        "skipped": dict(frames.skipped),
        "out_of_order": frames.out_of_order,
        "standard_frames": int(np.count_nonzero(~ext)),
        "groups_not_decoded": len(unknown),
        "frames_not_decoded": int(np.count_nonzero(ext & ~np.isin(pgn, np.array(
            sorted(codec.by_pgn), dtype=np.uint32)))),
        "truncated": frames.truncated,
        "notes": frames.report(),
    }
    out["errors"] = errors
    return out


"""CAN log readers: the frames of a log as arrays, whatever the file format.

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
``1``, ``2``): ``read_can_log(..., channel=)`` keeps one. A truncated .blf (python-can stops
silently at a short last container) is detected from the file size and object count its header
announces and reported as "truncated at object N / byte B". :func:`frame_bits` gives the bits a
frame takes on the wire (bus load).

The readers know no higher-layer protocol: the J1939 decoding of the frames into a table of
sensor channels is :func:`sfdia.j1939.logtable.can_log_to_table`, what a log carries
:func:`sfdia.j1939.loginfo.summarise_frames`.
"""

from __future__ import annotations

import gc
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from sfdia.errors import DataError
from sfdia.io.suffixes import PYTHON_CAN_LOGS

CANDUMP_LOG = "candump-log"
CANDUMP_PRETTY = "candump"
PYTHON_CAN_SUFFIXES = PYTHON_CAN_LOGS  # io.suffixes: the one owner of suffix lists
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


# --- bits on the wire (bus load) ---------------------------------------------------------------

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

"""What is in a CAN log, for ``sfdia info LOG``: timing, bus load, parameter groups per sender,
the J1939 parameters it carries and the errors found (:func:`summarise_frames`)."""

from __future__ import annotations

import math

import numpy as np

from sfdia.errors import DataError
from sfdia.io.canlog import DEFAULT_BITRATE, CanFrames, frame_bits
from sfdia.j1939.codec import J1939Codec, Reason, default_codec
from sfdia.j1939.ids import pgns_of
from sfdia.j1939.pgn_names import SA_NAMES, pgn_name


def summarise_frames(frames: CanFrames, codec=None, bitrate: float = DEFAULT_BITRATE) -> dict:
    """What is in a CAN log, for ``sfdia info LOG``: duration and timing, bus load at
    ``bitrate``, the parameter groups per source address with their names and rates, the source
    addresses, every parameter of the J1939 database the log carries (per sender: frames, valid /
    not available / error shares, min and max of the valid values), and the errors found
    (garbage lines, skipped frames, out-of-order timestamps, groups the database does not know,
    standard-id frames, a truncated file). A JSON-ready dict."""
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
    out["bus_load"] = _bus_load(frames, duration, bitrate)
    if n > 1:  # the longest time without any frame: a logger dropout or the bus going quiet
        d_all = np.diff(t)
        k = int(np.argmax(d_all))
        out["longest_silence_s"] = float(d_all[k])
        out["longest_silence_at_s"] = float(t[k] - t[0])
    ext = frames.extended
    pgn = pgns_of(frames.can_id)
    sa = (frames.can_id & 0xFF).astype(np.int64)
    out["groups"] = _groups(frames, pgn, sa, codec)
    sas = []
    for a in np.unique(sa[ext]):
        m = ext & (sa == a)
        sas.append({"sa": int(a), "name": SA_NAMES.get(int(a), ""), "frames": int(m.sum()),
                    "pgns": len(np.unique(pgn[m]))})
    out["source_addresses"] = sas
    out["parameters"] = _parameters(frames, sa, codec)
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


def _bus_load(frames: CanFrames, duration: float, bitrate: float) -> dict:
    """The bus load in % of ``bitrate``: the mean (nominal and with worst-case bit stuffing) and
    the busiest second (logs of at least 1 s)."""
    t = frames.t
    bits, bits_worst = frame_bits(frames.extended, frames.dlc)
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
    return load


def _groups(frames: CanFrames, pgn: np.ndarray, sa: np.ndarray, codec: J1939Codec) -> list[dict]:
    """Per parameter group and source address of the extended frames: name, frames, rate and
    gaps against the database's period, data lengths, whether the database decodes it."""
    t, ext = frames.t, frames.extended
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
    return groups


def _parameters(frames: CanFrames, sa: np.ndarray, codec: J1939Codec) -> list[dict]:
    """Every parameter of the database the log carries, per sender: frames, valid / not
    available / error / reserved / short-frame counts, the valid values' range; sorted by
    group, SPN and sender."""
    ext = frames.extended
    dec = codec.decode_arrays(frames.can_id, frames.data, frames.dlc, ext) if len(frames) else {}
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
    return sorted(rows, key=lambda r: (r["pgn"], r["spn"], r["sa"]))

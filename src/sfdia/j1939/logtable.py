"""A J1939 CAN log decoded into a table of sensor channels on a uniform grid.

:func:`can_log_to_table` takes the frames of a log (:class:`~sfdia.io.canlog.CanFrames`, read by
:func:`sfdia.io.canlog.read_can_log`), keeps one bus channel and one sender per parameter group,
decodes the J1939 parameters of a sensor configuration (:mod:`sfdia.j1939.codec`,
:mod:`sfdia.j1939.channels`) and resamples them to a uniform grid by zero-order hold with a
staleness limit (:func:`hold_resample`): a channel whose message stopped arriving becomes missing
instead of being held forever, and :func:`hold_reasons` / :func:`missing_runs` keep why, as the
live sampler (:mod:`sfdia.realtime.sampler`) reports it. :func:`default_stale_s` is the one
staleness rule of both.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from sfdia.errors import DataError
from sfdia.io.canlog import CanFrames, read_can_log
from sfdia.io.table import Table
from sfdia.j1939.channels import SensorChannel, SensorMap
from sfdia.j1939.codec import DecodedArrays, J1939Codec, Reason, default_codec
from sfdia.j1939.ids import pgns_of
from sfdia.rates import DATA_RATE, check_rate
from sfdia.signals import SensorConfig, load_config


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
    """The reason (:class:`sfdia.j1939.codec.Reason` code) of each held grid sample of
    :func:`hold_resample`: the held frame's own reason, ``TIMEOUT`` where the latest frame is
    older than ``stale_s``, ``NO_DATA`` before the first frame — what the live sampler reports."""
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
            f"{{channel}} (one of {', '.join(n for n in counts if n)})", refs=("channel",))
    if not carrying:
        frames.notes.append(f"{frames.source}: frames of {len(counts)} CAN channels ({detail}); "
                            "none carries the sensors' parameter groups")
        return frames
    out = frames.only_channel(carrying[0])
    out.notes[-1] = (f"{frames.source}: frames of {len(counts)} CAN channels ({detail}): "
                     f"only {carrying[0]} carries the sensors' parameter groups, it is used "
                     "(the channel parameter chooses another)")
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
                        "into one channel; choose the sender with {source_address}",
                        refs=("source_address",))
    if dropped:
        out = frames.select(~drop)
        out.notes.append(f"{frames.source}: left out the frames of other senders that carry none "
                         "of the sensors' values: " + "; ".join(dropped))
        return out
    return frames


def _any_valid(frames: CanFrames, mask: np.ndarray, params, pgn: int) -> bool:
    """True if a frame of ``mask`` carries a valid value of one of ``params`` of group ``pgn``."""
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


class _Held:
    """A log's decoded parameters (``dec``, per SPN) held onto the table's ``grid`` from the
    frames' times ``t``; ``stale_s`` the staleness limit (None: each parameter's default)."""

    def __init__(self, dec: dict[int, DecodedArrays], t: np.ndarray, grid: np.ndarray, stale_s: float | None) -> None:
        self.dec, self.t, self.grid, self.stale_s = dec, t, grid, stale_s

    def values(self, spn: int) -> tuple[np.ndarray, float]:
        """The parameter's values on the grid (zero-order hold) and the staleness limit used."""
        d = self.dec[spn]
        lim = self.stale_s if self.stale_s is not None else default_stale_s(d.parameter.period_s)
        return hold_resample(self.t[d.index], d.value, self.grid, lim), lim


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
    :class:`sfdia.j1939.codec.Reason`: timed out, error, not available, …), which
    ``sfdia validate`` turns into the live core's FMI."""
    check_rate(rate_hz, limit=DATA_RATE, error=DataError)
    if stale_s is not None and not (math.isfinite(stale_s) and stale_s > 0):
        raise DataError(f"staleness limit must be a positive number of seconds, got {stale_s!r}")
    cfg = config if isinstance(config, SensorConfig) else load_config(config or "hdde9")
    codec = default_codec() if dbc is None else J1939Codec(dbc)
    smap = SensorMap.from_config(cfg, codec)
    frames = _frames_of(log, smap, codec, fmt=fmt, channel=channel,
                        source_address=source_address)
    notes = frames.report()
    if len(frames) == 0:
        raise DataError(f"{frames.source}: no CAN frames to decode")
    dec = codec.decode_arrays(frames.can_id, frames.data, frames.dlc, frames.extended, smap.spns)
    t0, t1 = float(frames.t[0]), float(frames.t[-1])
    n = math.floor((t1 - t0) * rate_hz + 1e-9) + 1
    # times from the log's start exactly k / rate (t0 + k/rate − t0 would carry the rounding of
    # an absolute timestamp, ~1e-7 s at 1.7e9 s, into every time and gap of the table)
    rel = np.arange(n) / rate_hz
    held = _Held(dec, frames.t, t0 + rel, stale_s)
    baro = _barometric(smap, held, n, notes) if smap.needs_baro else None
    columns: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    counts: dict[str, dict[str, int]] = {}
    stale_used: dict[str, float] = {}
    missing: dict[str, list[list]] = {}  # why a sample has no value: sfdia validate's FMI
    for ch in smap.channels:
        d = dec[ch.spn]
        counts[ch.sensor] = d.counts()
        v, lim = held.values(ch.spn)
        stale_used[ch.sensor] = lim
        columns[ch.sensor] = ch.to_sensor(v, baro) if ch.add_baro else ch.to_sensor(v)
        runs = missing_runs(rel, hold_reasons(frames.t[d.index], d.reason, held.grid, lim))
        if runs:
            missing[ch.sensor] = runs
        units[ch.sensor] = ch.unit
        notes.extend(_channel_notes(ch, d, counts[ch.sensor], columns[ch.sensor], lim))
    for s in smap.not_on_bus:
        notes.append(f"{s}: no SPN in the configuration, not taken from the bus")
    notes.append(
        f"resampled to {rate_hz:g} Hz by zero-order hold (latest value at or before each sample, "
        f"missing when older than the staleness limit: 3 message periods unless set)"
    )
    meta = {**_frames_meta(frames), "t0_s": t0, "rate_hz": float(rate_hz),
            "stale_s": stale_used, "reason_counts": counts, "missing": missing,
            "config": cfg.name}
    return Table.from_arrays(rel, columns, units, notes, meta)


def _frames_meta(frames: CanFrames) -> dict[str, object]:
    """What the table's metadata keeps of the frames read: their source and format, how many,
    what was skipped or garbled, the bus channels, whether the log was cut short."""
    return {
        "source": frames.source,
        "format": frames.format,
        "frames": len(frames),
        "garbage": frames.garbage,
        "skipped": dict(frames.skipped),
        "channels": frames.channel_counts(),
        "truncated": frames.truncated,
    }


def _frames_of(log: str | Path | CanFrames, smap: SensorMap, codec: J1939Codec, *,
               fmt: str | None, channel: str | None, source_address: int | None) -> CanFrames:
    """The log's frames (read if need be) of one bus channel and one sender per parameter
    group: ``channel`` / ``source_address`` as given, else the only ones that carry the
    sensors' groups (:func:`_one_channel`, :func:`_one_source`)."""
    frames = log if isinstance(log, CanFrames) else read_can_log(log, fmt)
    if channel is not None:
        frames = frames.only_channel(str(channel))
    else:
        frames = _one_channel(frames, smap, codec)
    return _one_source(frames, smap, source_address)


def _barometric(smap: SensorMap, held: _Held, n: int, notes: list[str]) -> np.ndarray:
    """The barometric pressure that makes the J1939 gauge pressures absolute: SPN 108 from the
    log where it has a value, the configured default elsewhere (and the note saying which)."""
    baro = None
    b_arr = held.dec.get(smap.baro.spn) if smap.baro is not None else None
    if b_arr is not None and np.isfinite(b_arr.value).any():
        baro, _ = held.values(smap.baro.spn)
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
    return baro


def _channel_notes(ch: SensorChannel, d: DecodedArrays, counts: dict[str, int], column: np.ndarray,
                   lim: float) -> list[str]:
    """The notes on one sensor's parameter ``ch`` (decoded as ``d``): no frames at all, frames
    without a number, samples missing on the grid (staleness limit ``lim``)."""
    p = d.parameter
    n_frames = int(d.index.size)
    if n_frames == 0:
        return [f"{ch.sensor} (SPN {ch.spn}, {p.message} PGN {p.pgn}): no frames in the log"]
    notes = []
    bad = {k: v2 for k, v2 in counts.items() if k != Reason.OK.text}
    if bad:
        txt = ", ".join(f"{v2} {k}" for k, v2 in bad.items())
        notes.append(
            f"{ch.sensor} (SPN {ch.spn}, {p.message}): {n_frames} frame(s), {txt} "
            f"(missing values, not numbers)"
        )
    n_miss = int(np.count_nonzero(~np.isfinite(column)))
    if n_miss:
        notes.append(
            f"{ch.sensor}: {n_miss} of {column.size} samples missing (not available, error, or no "
            f"message within {lim:g} s)"
        )
    return notes

"""A simulated engine ECU that answers service 01 from a logged trip (ISO 15765-4 over CAN).

:class:`TripSource` replays an OBD-II log (e.g. a carOBD Etios trip read by
:func:`sfdia.io.obd.read_obd_csv`) on the wall clock: row ``floor(elapsed · rows_per_s)``, by
default at the rate the logger wrote rows per second of engine time (the log's run-time counter,
``meta["clock_rows_per_s"]``: 2.03 for the Etios trips), the last row held after the end.

:class:`SimulatedEcu` answers on a python-can bus like engine ECU n: functional requests on 0x7DF
and physical ones on 0x7E0 + n, answers on 0x7E8 + n through ``can-isotp`` (a multi-PID answer
longer than 7 bytes goes as first frame + consecutive frames after the tester's flow control).
It supports the PIDs of the log's columns that sfdia knows (its bitmaps for 0x00, 0x20, 0x40, …
say so), leaves unsupported PIDs out of an answer, does not answer a functional request for none
of its PIDs (a physical one gets NRC 0x31) and, like a real car, answers after a delay (uniform
in ``reply_delay_s``) and now and then not at all (``miss_rate``, seeded: reproducible). A value
missing in the log (an empty cell) is left out of the answer.
"""

from __future__ import annotations

import math
import random
import threading
import time
from pathlib import Path

import numpy as np

from sfdia.obd import pids as P
from sfdia.obd.link import FUNCTIONAL_ID, REQUEST_BASE, RESPONSE_BASE, _import_isotp


class TripSource:
    """PID values of a logged trip at the wall clock (see the module docstring)."""

    def __init__(self, table, rows_per_s: float | None = None, start_row: int = 0) -> None:
        self.table = table
        rate = rows_per_s or table.meta.get("clock_rows_per_s") or 1.0
        self.rows_per_s = float(rate)
        if not (math.isfinite(self.rows_per_s) and self.rows_per_s > 0):
            raise ValueError(f"rows_per_s must be > 0, got {rows_per_s}")
        self.columns: dict[int, np.ndarray] = {}
        for name in table.channels:
            p = P.pid_for_sensor(name)
            if p is not None and p.pid not in self.columns:
                self.columns[p.pid] = table.array([name])[:, 0]
        self.n = len(table)
        self.start_row = int(start_row)
        self.t0 = time.perf_counter()

    @classmethod
    def from_file(cls, path: str | Path, rows_per_s: float | None = None,
                  start_row: int = 0) -> TripSource:
        from sfdia.io.obd import read_obd_csv

        return cls(read_obd_csv(path), rows_per_s, start_row)

    @property
    def supported(self) -> set[int]:
        return set(self.columns)

    def restart(self) -> None:
        self.t0 = time.perf_counter()

    def row(self, now: float | None = None) -> int:
        el = (time.perf_counter() if now is None else now) - self.t0
        return min(self.start_row + int(max(el, 0.0) * self.rows_per_s), self.n - 1)

    @property
    def finished(self) -> bool:
        return self.row() >= self.n - 1

    def value(self, pid: int, row: int | None = None) -> float:
        col = self.columns.get(pid)
        if col is None:
            return math.nan
        return float(col[self.row() if row is None else row])

    def answer(self, pids: list[int], row: int | None = None) -> list[tuple[int, bytes]]:
        """(PID, data) of the asked PIDs this trip can answer (bitmaps included)."""
        r = self.row() if row is None else row
        maps = P.bitmaps_for(self.columns)
        out = []
        for p in pids:
            if p in P.BITMAP_PIDS:
                if p in maps:
                    out.append((p, maps[p]))
                continue
            v = self.value(p, r)
            if p in P.PIDS and math.isfinite(v):
                out.append((p, P.PIDS[p].encode(v)))
        return out


class SimulatedEcu:
    """Engine ECU ``n`` on ``bus`` answering service 01 from ``source`` (module docstring).

    :meth:`start` / :meth:`stop`; counts in :attr:`requests`, :attr:`answered`,
    :attr:`missed` (answers left out on purpose), :attr:`refused`."""

    def __init__(self, bus, source: TripSource, *, n: int = 0,
                 reply_delay_s: tuple[float, float] = (0.002, 0.008), miss_rate: float = 0.0,
                 seed: int = 0, padding: int = 0x55) -> None:
        import can

        isotp = _import_isotp()
        lo, hi = reply_delay_s
        if not (0 <= lo <= hi < 1.0):
            raise ValueError(f"reply_delay_s: expected 0 <= lo <= hi < 1 s, got {reply_delay_s}")
        if not 0 <= miss_rate < 1:
            raise ValueError(f"miss_rate: expected 0 <= rate < 1, got {miss_rate}")
        self.source = source
        self.delay = (float(lo), float(hi))
        self.miss_rate = float(miss_rate)
        self._rng = random.Random(seed)
        self.notifier = can.Notifier(bus, [], timeout=0.05)
        params = {"tx_padding": padding, "stmin": 0, "blocksize": 0}
        self.phys = isotp.NotifierBasedCanStack(
            bus, self.notifier, address=isotp.Address(
                isotp.AddressingMode.Normal_11bits, txid=RESPONSE_BASE + n,
                rxid=REQUEST_BASE + n), params=params, read_timeout=0.01)
        # functional requests (single frames on 0x7DF); answered through ``phys``
        mode = isotp.AddressingMode.Normal_11bits
        self.func = isotp.NotifierBasedCanStack(
            bus, self.notifier, address=isotp.AsymmetricAddress(
                tx_addr=isotp.Address(mode, txid=RESPONSE_BASE + n, tx_only=True),
                rx_addr=isotp.Address(mode, rxid=FUNCTIONAL_ID, rx_only=True)),
            params=params, read_timeout=0.01)
        self.requests = self.answered = self.missed = self.refused = 0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()

    def start(self) -> SimulatedEcu:
        self.phys.start()
        self.func.start()
        self.source.restart()
        for st, functional in ((self.phys, False), (self.func, True)):
            th = threading.Thread(target=self._serve, args=(st, functional), daemon=True,
                                  name="sfdia-ecu")
            th.start()
            self._threads.append(th)
        return self

    def _serve(self, stack, functional: bool) -> None:
        while not self._stop.is_set():
            data = stack.recv(block=True, timeout=0.05)
            if data is None:
                continue
            t_req = time.perf_counter()
            try:
                pids = P.parse_request(bytes(data))
            except P.ObdError:
                continue  # not service 01: ignored (a real ECU might NRC 0x11)
            with self._lock:
                self.requests += 1
                miss = self._rng.random() < self.miss_rate
                delay = self._rng.uniform(*self.delay)
            ans = self.source.answer(pids)
            if not ans:
                if not functional:
                    self.refused += 1
                    self.phys.send(bytes([P.NEGATIVE, P.SERVICE_01, 0x31]))
                continue
            if miss:
                with self._lock:
                    self.missed += 1
                continue
            wait = t_req + delay - time.perf_counter()
            if wait > 0:
                self._stop.wait(wait)
            self.phys.send(P.response(ans))
            with self._lock:
                self.answered += 1

    def stop(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)
        self.phys.stop()
        self.func.stop()
        self.notifier.stop(timeout=1.0)

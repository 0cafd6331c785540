"""Asking a car: service 01 over ISO 15765-4 CAN (ISO-TP through ``can-isotp``) or an ELM327.

Both links answer the same two questions, so the live loop (:mod:`sfdia.obd.live`) does not care
which adapter is plugged in:

* :meth:`discover`: which ECU supports which PIDs (the bitmaps of PIDs 0x00, 0x20, 0x40, …);
* :meth:`query`: ask some PIDs once; the decoded data bytes per PID, with the time the request
  went out and the time its answers were in, the PIDs not answered and why.

:class:`CanObdLink` (any python-can bus on the OBD connector's CAN pins, 500 kbit/s, 11-bit
identifiers): the request goes out *functionally* on 0x7DF (any ECU that supports a PID answers)
as one single frame ``len 01 PID … 55 …`` padded to 8 bytes; each ECU answers on 0x7E8 + n. The
answers, single frames or first frame + consecutive frames, are read by one ``can-isotp`` stack
per ECU, which sends the flow control ``30 00 00`` physically to 0x7E0 + n as ISO 15765-4 wants.
An ECU that supports one of the PIDs asked and has not answered within P2 (50 ms; a negative
response "response pending", NRC 0x78, extends it to P2* = 5 s) is a timeout. Up to six PIDs per
request. A PID answered by several ECUs is taken from the first ECU that announced it (the
engine ECU 0x7E8 on most cars).

:class:`ElmObdLink`: an ELM327 adapter (serial, USB, Bluetooth RFCOMM) through the ``obd``
package (python-OBD); one PID per query (python-OBD's interface), its raw answer decoded here.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

from sfdia.errors import ConfigError
from sfdia.obd import pids as P

FUNCTIONAL_ID = 0x7DF
REQUEST_BASE = 0x7E0  # physical request to ECU n: 0x7E0 + n
RESPONSE_BASE = 0x7E8  # its answers: 0x7E8 + n
P2_S = 0.050  # ISO 15765-4 P2CAN max: the first answer frame after the request
P2_STAR_S = 5.0  # after "response pending" (NRC 0x78)
ISOTP_HINT = ("live OBD-II over CAN needs the can-isotp package: pip install \"sfdia[obd]\" "
              "(or pip install can-isotp)")
ELM_HINT = ("live OBD-II through an ELM327 needs the obd package: pip install \"sfdia[obd]\" "
            "(or pip install obd)")


@dataclass
class QueryResult:
    """One request and its answers. Times are ``time.perf_counter()`` seconds."""

    pids: list[int]
    t_sent: float
    t_done: float
    values: dict[int, bytes] = field(default_factory=dict)  # PID -> data bytes
    t_values: dict[int, float] = field(default_factory=dict)  # PID -> when its answer was in
    missing: list[int] = field(default_factory=list)  # asked, not answered
    timeouts: int = 0  # ECUs expected to answer that did not within P2
    negative: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)  # malformed answers


def _import_isotp():
    try:
        import isotp
    except ImportError:
        raise ConfigError(ISOTP_HINT) from None
    return isotp


class CanObdLink:
    """Service 01 over ISO 15765-4 on a python-can ``bus`` (see the module docstring).

    ``ecus``: the ECU numbers n listened to (responses 0x7E8 + n); after :meth:`discover` only
    those that answered keep a stack. ``p2_s``: the answer deadline. The bus stays the caller's.
    """

    max_pids = P.MAX_PIDS_PER_REQUEST

    def __init__(self, bus, *, ecus: range | list[int] = range(8), p2_s: float = P2_S,
                 padding: int = 0x55) -> None:
        import can

        isotp = _import_isotp()
        self.name = "ISO 15765-4 CAN (11-bit, functional 0x7DF)"
        self.bus = bus
        self.p2_s = float(p2_s)
        self.padding = padding
        self.notifier = can.Notifier(bus, [], timeout=0.05)
        params = {"tx_padding": padding, "stmin": 0, "blocksize": 0,
                  "rx_consecutive_frame_timeout": 200, "rx_flowcontrol_timeout": 200}
        self.stacks: dict[int, Any] = {}
        for n in ecus:
            addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=REQUEST_BASE + n,
                                 rxid=RESPONSE_BASE + n)
            st = isotp.NotifierBasedCanStack(bus, self.notifier, address=addr, params=params,
                                             read_timeout=0.01)
            st.start()
            self.stacks[RESPONSE_BASE + n] = st
        self.supported: dict[int, set[int]] = {}  # response id -> PIDs
        self.owner: dict[int, int] = {}  # PID -> the response id it is read from
        self.late = 0  # answers that arrived after their request's deadline
        self._rx_idle = isotp.TransportLayer.RxState.IDLE

    # --- requests -------------------------------------------------------------------------------
    def _send_functional(self, payload: bytes) -> None:
        import can

        frame = bytes([len(payload)]) + payload
        frame += bytes([self.padding]) * (8 - len(frame))
        self.bus.send(can.Message(arbitration_id=FUNCTIONAL_ID, is_extended_id=False,
                                  data=frame), timeout=0.05)

    def _flush(self) -> None:
        for st in self.stacks.values():
            while st.available():
                st.recv()
                self.late += 1

    def _ask(self, payload: bytes, expect: list[int], wait_all_s: float | None = None
             ) -> tuple[float, dict[int, tuple[float, bytes]], list[str]]:
        """Send ``payload`` functionally; the answers of the ``expect`` ECUs (response id ->
        (time, payload)) by the deadline, and the negative responses. An answer naming a PID
        that was not asked is a late answer to an earlier request: counted, skipped."""
        self._flush()
        asked = set(payload[1:])
        t0 = time.perf_counter()
        self._send_functional(payload)
        deadline = t0 + (wait_all_s if wait_all_s is not None else self.p2_s)
        got: dict[int, tuple[float, bytes]] = {}
        neg: list[str] = []
        for rid in expect:
            st = self.stacks.get(rid)
            if st is None:
                continue
            while True:
                left = deadline - time.perf_counter()
                busy = st.rx_state != self._rx_idle  # a multi-frame answer under way
                if left <= 0 and not busy:
                    break
                data = st.recv(block=True, timeout=max(left, 0.0) + (0.1 if busy else 0.0))
                if data is None:
                    if busy:
                        continue
                    break
                data = bytes(data)
                if len(data) >= 3 and data[0] == P.NEGATIVE and data[2] == 0x78:
                    deadline = max(deadline, time.perf_counter() + P2_STAR_S)
                    continue  # response pending: the answer follows
                if len(data) >= 3 and data[0] == P.NEGATIVE:
                    neg.append(f"{rid:#05x}: " + str(P.NegativeResponse(data[2])))
                    break
                if not self._answers_to(data, asked):
                    self.late += 1
                    continue
                got[rid] = (time.perf_counter(), data)
                break
        return t0, got, neg

    @staticmethod
    def _answers_to(data: bytes, asked: set[int]) -> bool:
        if not data or data[0] != P.POSITIVE_01:
            return True  # not ours to judge: parse_response reports it
        try:
            return set(P.parse_response(data)) <= asked
        except P.ObdError:
            return True

    def discover(self, wait_s: float = 0.2) -> dict[int, set[int]]:
        """Ask the bitmaps 0x00, 0x20, … of every ECU (waiting ``wait_s`` for each, asking a
        bitmap up to 3 times) and keep the stacks of the ECUs that answered; response id ->
        supported PIDs."""
        sup: dict[int, set[int]] = {}
        todo = {rid: 0x00 for rid in self.stacks}
        tries: dict[tuple[int, int], int] = {}
        while todo:
            bases = sorted(set(todo.values()))
            base = bases[0]
            ask = [r for r, b in todo.items() if b == base]
            _, got, _ = self._ask(P.request([base]), ask, wait_all_s=wait_s)
            for rid in ask:
                if rid not in got:
                    # a car may miss a request: asked up to 3 times (an absent ECU costs
                    # 3 waits at start-up)
                    n = tries[(rid, base)] = tries.get((rid, base), 0) + 1
                    if n < 3:
                        continue
                    todo.pop(rid)
                    continue
                todo.pop(rid)
                try:
                    ans = P.parse_response(got[rid][1])
                except P.ObdError:
                    continue
                if base not in ans:
                    continue
                s = P.supported_in(base, ans[base])
                sup.setdefault(rid, set()).update(p for p in s if p not in P.BITMAP_PIDS)
                if base + 0x20 in s and base + 0x20 in P.BITMAP_PIDS:
                    todo[rid] = base + 0x20
        for rid in list(self.stacks):
            if rid not in sup:
                self.stacks.pop(rid).stop()
        self.supported = sup
        self.owner = {}
        for rid in sorted(sup):
            for p in sorted(sup[rid]):
                self.owner.setdefault(p, rid)
        return sup

    def query(self, pids: list[int]) -> QueryResult:
        """Ask ``pids`` (at most six) once; see :class:`QueryResult`."""
        expect = sorted({self.owner[p] for p in pids if p in self.owner}
                        or set(self.stacks))
        t0, got, neg = self._ask(P.request(pids), expect)
        res = QueryResult(list(pids), t0, time.perf_counter(), negative=neg)
        res.timeouts = sum(1 for r in expect if r not in got and not any(
            n.startswith(f"{r:#05x}") for n in neg))
        if res.timeouts:
            # the answer may still come: let it arrive (and be dropped as late) before the next
            # request, which could otherwise take it for its own when it asks the same PIDs
            time.sleep(self.p2_s)
            self._flush()
        answers: dict[int, dict[int, bytes]] = {}
        for rid, (_t, payload) in got.items():
            try:
                answers[rid] = P.parse_response(payload)
            except P.ObdError as exc:
                res.errors.append(f"{rid:#05x}: {exc}")
                continue
        for p in pids:
            rid = self.owner.get(p)
            src = rid if rid in answers and p in answers[rid] else next(
                (r for r in sorted(answers) if p in answers[r]), None)
            if src is None:
                res.missing.append(p)
            else:
                res.values[p] = answers[src][p]
                res.t_values[p] = got[src][0]
        return res

    def close(self) -> None:
        for st in self.stacks.values():
            st.stop()
        self.stacks.clear()
        self.notifier.stop(timeout=1.0)


class ElmObdLink:
    """Service 01 through an ELM327 adapter with python-OBD (see the module docstring).

    ``port``: the serial device (``/dev/ttyUSB0``, ``/dev/rfcomm0``, ``COM3``) or None to let
    python-OBD scan; ``connection``: an already open ``obd.OBD`` (or an object with its
    ``status``, ``supports``, ``query`` and ``close``: tests)."""

    max_pids = 1

    def __init__(self, port: str | None = None, baudrate: int | None = None, *,
                 timeout_s: float = 0.2, connection=None) -> None:
        try:
            import obd
        except ImportError:
            raise ConfigError(ELM_HINT) from None
        self._obd = obd
        self.name = f"ELM327 {port or '(auto)'}"
        if connection is None:
            connection = obd.OBD(port, baudrate, fast=True, timeout=timeout_s)
        self.conn = connection
        st = self.conn.status()
        if st != obd.OBDStatus.CAR_CONNECTED:
            self.conn.close()
            raise ConfigError(f"ELM327 adapter {port or '(auto)'}: {st} (expected "
                              f"{obd.OBDStatus.CAR_CONNECTED!r}: adapter plugged in, ignition "
                              "on, the right port and baud rate?)")
        self.supported: dict[int, set[int]] = {}
        self.owner: dict[int, int] = {}
        self.late = 0

    def _cmd(self, pid: int):
        return self._obd.commands[1][pid]

    def discover(self, wait_s: float = 0.0) -> dict[int, set[int]]:
        """The PIDs sfdia knows that the adapter reports as supported (python-OBD reads the
        bitmaps when it connects); all under the engine ECU's 0x7E8."""
        sup = {p for p in P.PIDS if self._obd.commands.has_pid(1, p)
               and self.conn.supports(self._cmd(p))}
        self.supported = {RESPONSE_BASE: sup}
        self.owner = dict.fromkeys(sup, RESPONSE_BASE)
        return self.supported

    def query(self, pids: list[int]) -> QueryResult:
        res = QueryResult(list(pids), time.perf_counter(), 0.0)
        for p in pids:
            r = self.conn.query(self._cmd(p))
            t = time.perf_counter()
            if r is None or r.is_null() or not r.messages:
                res.missing.append(p)
                res.timeouts += 1
                continue
            data = bytes(r.messages[0].data)
            if len(data) >= 3 and data[0] == P.NEGATIVE:
                res.negative.append(str(P.NegativeResponse(data[2])))
                res.missing.append(p)
                continue
            if len(data) < 2 or data[0] != P.POSITIVE_01 or data[1] != p:
                res.errors.append(f"PID {p:#04x}: unexpected answer {data.hex(' ')}")
                res.missing.append(p)
                continue
            res.values[p] = data[2:]
            res.t_values[p] = t
        res.t_done = time.perf_counter()
        return res

    def close(self) -> None:
        self.conn.close()


def decode_values(pid_of: dict[str, P.Pid], values: dict[int, bytes]) -> dict[str, float]:
    """Sensor name -> value for the PIDs of a query (an undecodable one is NaN)."""
    out: dict[str, float] = {}
    for name, pid in pid_of.items():
        data = values.get(pid.pid)
        if data is None:
            continue
        try:
            out[name] = pid.decode(data)
        except P.ObdError:
            out[name] = math.nan
    return out

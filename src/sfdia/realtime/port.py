"""One bus of a live run as its loops use it: a counted send, a receive that rides out errors.

:class:`BusPort` wraps one bus for the loops of :mod:`sfdia.realtime.loops`; its counters are
thread-safe: a send's are bumped under the port's lock (in gateway mode the EMS side is sent to
from two threads, the forwarder and the scheme thread), a receive's are owned by the one thread
that receives on the port. :func:`traffic` and :func:`last_errors` sum a run's ports for its
summary.

* :meth:`BusPort.send` sends one message under the port's lock (sends on one bus from several
  threads never interleave) and counts it, as sent under a name (``frames_out``, ``frames_back``)
  or as dropped with its error (a full queue or a bus error never raises);
  :meth:`BusPort.send_frames` does so for the validation core's ``(t, id, data)`` frames;
* :meth:`BusPort.recv` counts and keeps a receive error (a controller overflow, a bus-off
  recovery) and reads it as "no frame" after a short pause, so a failing interface is not spun
  on; one that persists for ``error_limit_s`` without a frame in between is raised
  (:class:`FailureStreak`, shared with the OBD-II poll loop), which ends the run with the reason
  among its problems.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sfdia.realtime.monitor import Frame

SEND_ERRORS_KEPT = 20
RECV_ERRORS_KEPT = 5


class FailureStreak:
    """How long an operation has kept failing with no success in between: :meth:`failed`
    returns the seconds since the first failure of the streak, :meth:`ok` ends the streak.
    Owned by the one thread that does the operation."""

    def __init__(self, limit_s: float) -> None:
        self.limit_s = float(limit_s)
        self._since: float | None = None

    def failed(self, now: float) -> float:
        if self._since is None:
            self._since = now
        return now - self._since

    def over(self, now: float) -> bool:
        """Record a failure at ``now``; True once the streak has lasted ``limit_s``."""
        return self.failed(now) >= self.limit_s

    def ok(self) -> None:
        self._since = None


class BusPort:
    """One bus (``side``: a name for the messages, e.g. ``"sensor"``) with counted sends and a
    receive that rides out errors (see the module docstring). ``stop``: the run's stop event (a
    failing receive pauses on it).

    Counters: the sends' (:meth:`counts`) are bumped under the port's lock, the one every send
    holds anyway; the receives' (:attr:`received`, :attr:`recv_errors`) are owned by the one
    thread that receives on the port. Other threads only read them."""

    def __init__(self, bus, side: str, *, send_timeout_s: float, recv_error_limit_s: float,
                 stop: threading.Event | None = None) -> None:
        import can

        self.bus = bus
        self.side = side
        self.send_timeout_s = send_timeout_s
        self.stop = stop or threading.Event()
        self._lock = threading.Lock()
        self._sent: dict[str, int] = {}  # under _lock
        self._dropped = 0  # under _lock
        self._send_errors: collections.deque[tuple[float, str]] = collections.deque(
            maxlen=SEND_ERRORS_KEPT)  # under _lock: (perf_counter, text)
        self.received = 0  # owned by the receiving thread
        self.recv_errors = 0  # owned by the receiving thread
        self.recv_error_texts: collections.deque[tuple[float, str]] = collections.deque(
            maxlen=RECV_ERRORS_KEPT)  # owned by the receiving thread
        self._streak = FailureStreak(recv_error_limit_s)
        self._can_error = can.CanError
        self._message = can.Message

    def send(self, msg, counter: str = "frames_out") -> bool:
        """Send ``msg``; counted under ``counter`` when sent, as dropped when not."""
        with self._lock:
            try:
                self.bus.send(msg, timeout=self.send_timeout_s)
            except self._can_error as exc:
                self._dropped += 1
                self._send_errors.append((time.perf_counter(), str(exc)))
                return False
            self._sent[counter] = self._sent.get(counter, 0) + 1
        return True

    def send_frames(self, frames: Iterable[Frame], counter: str = "frames_out") -> int:
        """The core's frames (stamped with their bus time); returns how many were sent."""
        n = 0
        for t, cid, data in frames:
            n += self.send(self._message(timestamp=t, arbitration_id=cid, is_extended_id=True,
                                         data=data), counter)
        return n

    def counts(self) -> dict[str, int]:
        """Frames sent, per counter name, and ``dropped``."""
        with self._lock:
            return {**self._sent, "dropped": self._dropped}

    def send_errors(self) -> list[tuple[float, str]]:
        """The last send errors kept, (perf_counter, text), oldest first."""
        with self._lock:
            return list(self._send_errors)

    def recv(self, timeout: float):
        """``bus.recv``, riding out receive errors (see the module docstring)."""
        try:
            msg = self.bus.recv(timeout=timeout)
        except (self._can_error, OSError) as exc:
            now = time.perf_counter()
            self.recv_errors += 1
            self.recv_error_texts.append((now, f"{self.side}: {type(exc).__name__}: {exc}"))
            since = self._streak.failed(now)
            if since >= self._streak.limit_s:
                raise self._can_error(f"receive on the {self.side} side failing for "
                                      f"{since:.1f} s ({self.recv_errors} errors; last: "
                                      f"{exc})") from exc
            self.stop.wait(min(timeout, 0.01))
            return None
        self._streak.ok()
        if msg is not None:
            self.received += 1
        return msg


def traffic(inbound: BusPort, ports: Iterable[BusPort | None]) -> dict[str, int]:
    """A run's frame counters: ``frames_in`` (received on ``inbound``), the sends of every port
    summed per name, ``dropped`` and ``receive_errors``."""
    out: dict[str, int] = {"frames_in": inbound.received, "frames_out": 0, "dropped": 0,
                           "receive_errors": 0}
    for p in ports:
        if p is None:
            continue
        for k, v in p.counts().items():
            out[k] = out.get(k, 0) + v
        out["receive_errors"] += p.recv_errors
    return out


def last_errors(ports: Iterable[BusPort | None]) -> tuple[str | None, str | None]:
    """The latest (send error, receive error) over ``ports``, None where there was none."""
    sends, recvs = [], []
    for p in ports:
        if p is not None:
            sends += p.send_errors()
            recvs += list(p.recv_error_texts)
    return (max(sends)[1] if sends else None, max(recvs)[1] if recvs else None)


__all__ = ["BusPort", "FailureStreak", "last_errors", "traffic"]

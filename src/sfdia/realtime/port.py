"""One bus of a live run as its loops use it: a counted send, a receive that rides out errors.

:class:`Traffic` holds a run's frame counters and the last error texts. It is thread-safe: every
bump is made under its lock (in gateway mode frames are sent from two threads, the forwarder and
the scheme thread, and received on two). :class:`BusPort` wraps one bus for the loops of
:mod:`sfdia.realtime.loops`:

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


class Traffic:
    """The frame counters of a run (``frames_in``, ``frames_out``, ``dropped``, …) and its last
    send and receive errors, safe to bump from any thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._n: dict[str, int] = {}
        self.send_errors: collections.deque[str] = collections.deque(maxlen=SEND_ERRORS_KEPT)
        self.recv_errors: collections.deque[str] = collections.deque(maxlen=RECV_ERRORS_KEPT)

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._n[name] = self._n.get(name, 0) + n

    def dropped(self, error: str) -> None:
        """A frame that could not be sent, and why."""
        with self._lock:
            self._n["dropped"] = self._n.get("dropped", 0) + 1
            self.send_errors.append(error)

    def recv_failed(self, error: str) -> int:
        """A failed receive, and why; returns the run's receive errors so far."""
        with self._lock:
            n = self._n["receive_errors"] = self._n.get("receive_errors", 0) + 1
            self.recv_errors.append(error)
            return n

    def __getitem__(self, name: str) -> int:
        with self._lock:
            return self._n.get(name, 0)

    def as_dict(self) -> dict[str, int]:
        with self._lock:
            return dict(self._n)

    def last_errors(self) -> tuple[str | None, str | None]:
        """The latest (send error, receive error), None where there was none."""
        with self._lock:
            return (self.send_errors[-1] if self.send_errors else None,
                    self.recv_errors[-1] if self.recv_errors else None)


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
    failing receive pauses on it)."""

    def __init__(self, bus, side: str, traffic: Traffic, *, send_timeout_s: float,
                 recv_error_limit_s: float, stop: threading.Event | None = None) -> None:
        import can

        self.bus = bus
        self.side = side
        self.traffic = traffic
        self.send_timeout_s = send_timeout_s
        self.stop = stop or threading.Event()
        self._lock = threading.Lock()
        self._streak = FailureStreak(recv_error_limit_s)
        self._can_error = can.CanError
        self._message = can.Message

    def send(self, msg, counter: str = "frames_out") -> bool:
        """Send ``msg``; counted under ``counter`` when sent, as dropped when not."""
        try:
            with self._lock:
                self.bus.send(msg, timeout=self.send_timeout_s)
        except self._can_error as exc:
            self.traffic.dropped(str(exc))
            return False
        self.traffic.add(counter)
        return True

    def send_frames(self, frames: Iterable[Frame], counter: str = "frames_out") -> int:
        """The core's frames (stamped with their bus time); returns how many were sent."""
        n = 0
        for t, cid, data in frames:
            n += self.send(self._message(timestamp=t, arbitration_id=cid, is_extended_id=True,
                                         data=data), counter)
        return n

    def recv(self, timeout: float):
        """``bus.recv``, riding out receive errors (see the module docstring)."""
        try:
            msg = self.bus.recv(timeout=timeout)
        except (self._can_error, OSError) as exc:
            now = time.perf_counter()
            n = self.traffic.recv_failed(f"{self.side}: {type(exc).__name__}: {exc}")
            since = self._streak.failed(now)
            if since >= self._streak.limit_s:
                raise self._can_error(f"receive on the {self.side} side failing for "
                                      f"{since:.1f} s ({n} errors; last: {exc})") from exc
            self.stop.wait(min(timeout, 0.01))
            return None
        self._streak.ok()
        return msg


__all__ = ["BusPort", "FailureStreak", "Traffic"]

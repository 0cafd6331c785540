"""What every live run shares, J1939 (:class:`~sfdia.realtime.run.Runner`) and OBD-II
(:class:`~sfdia.obd.live.ObdRunner`) alike: its threads, how it stops, its problems, its end.

:class:`LiveRun` starts the run's threads under a guard (a thread that raises is reported among
the problems and ends the run cleanly), sets the interpreter's thread switch interval for the
run's latency and restores it, and gives the control the command line uses: :meth:`stop` (safe
from a signal handler), :meth:`alive`, :meth:`wait`, :meth:`run` (start, wait for the end,
finish). A subclass gives :meth:`start` and :meth:`finish`; :meth:`_close_status_log` completes a
status log streamed during the run (renamed onto its target only now; never half-written).
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable, Iterable
from typing import Any


class LiveRun:
    """Threads, stop event, problems and :attr:`fatal` of a live run (see the module
    docstring). ``switch_interval_s``: the interpreter's thread switch interval during the run
    (None or 0: left as it is)."""

    def __init__(self, switch_interval_s: float | None) -> None:
        self.stop_event = threading.Event()
        self.problems: list[str] = []  # appended from any thread (list.append is atomic)
        self.fatal: str | None = None  # why the run could not work at all (the CLI's error)
        self._threads: list[threading.Thread] = []
        self._switch_interval_s = switch_interval_s
        self._old_switch: float | None = None

    # --- threads --------------------------------------------------------------------------------
    def _set_switch_interval(self) -> None:
        if self._switch_interval_s and self._old_switch is None:
            self._old_switch = sys.getswitchinterval()
            sys.setswitchinterval(self._switch_interval_s)

    def _start_threads(self, targets: Iterable[tuple[Callable[[], None], str]]) -> None:
        for fn, name in targets:
            th = threading.Thread(target=self._guard(fn), name=name, daemon=True)
            self._threads.append(th)
            th.start()

    def _guard(self, fn: Callable[[], None]) -> Callable[[], None]:
        def run() -> None:
            try:
                fn()
            except Exception as exc:  # a thread died: report it and end the run cleanly
                self.problems.append(f"{threading.current_thread().name}: "
                                     f"{type(exc).__name__}: {exc}")
                self.stop_event.set()
        return run

    def _join(self, timeout_s: float = 5.0) -> None:
        """Stop, join the threads, restore the switch interval."""
        self.stop()
        for th in self._threads:
            th.join(timeout=timeout_s)
        if self._old_switch is not None:
            sys.setswitchinterval(self._old_switch)
            self._old_switch = None

    # --- control --------------------------------------------------------------------------------
    def start(self) -> None:
        raise NotImplementedError

    def finish(self) -> Any:
        raise NotImplementedError

    def stop(self) -> None:
        """Ask the run to end (safe from a signal handler)."""
        self.stop_event.set()

    def alive(self) -> bool:
        return any(th.is_alive() for th in self._threads)

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the run ended by itself or was stopped; True if it ended."""
        return self.stop_event.wait(timeout)

    def run(self) -> Any:
        """Start, wait for the end (duration, stop, failure), finish; the summary."""
        self.start()
        try:
            while self.alive() and not self.stop_event.is_set():
                self.stop_event.wait(0.1)
        finally:
            summary = self.finish()
        return summary

    # --- the status log -------------------------------------------------------------------------
    def _close_status_log(self, writer, recorder, target, *, notes: list[str],
                          meta: Callable[[], dict[str, Any]]) -> tuple[str | None, int]:
        """Complete the status log ``writer`` streamed ``recorder``'s rows to: renamed onto
        ``target`` with ``notes`` and ``meta()`` (the summary) when a sample was recorded, else
        removed with a problem noted; (path written or None, rows). Never half-written: the
        temporary file is removed whatever fails."""
        if writer is None or recorder is None:
            return None, 0
        try:
            if not len(recorder):
                self.problems.append("no scheme sample was run: status log not written")
                return None, 0
            m = meta()
            recorder.flush()
            writer.close(notes=notes, meta=m)
            return str(target), len(recorder)
        finally:
            if not writer.closed:
                writer.abort()


__all__ = ["LiveRun"]

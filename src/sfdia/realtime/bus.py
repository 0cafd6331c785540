"""Thin python-can helpers: open a bus with a clear error, convert frames, probe SocketCAN.

Everything else in :mod:`sfdia.realtime` works on plain ``(can_id, data)`` tuples and bus-clock
times; this module is the one place that touches python-can buses.

Buses people have, and what each needs:

* ``socketcan`` (Linux; ``vcan`` for a bench on one machine), ``pcan``, ``kvaser``, ``vector``,
  ``ixxat``, … : real adapters. sfdia opens them with ``receive_own_messages=False``, which they
  honour: a node never reads its own frames back.
* ``udp_multicast``: python-can's bus between processes (and machines of one LAN) over IP
  multicast, the channel a multicast address (``239.74.163.2``; IPv6 ``ff15:7079:7468:6f6e:6465:
  6d6f:6d63:6173``). It needs ``msgpack`` (``pip install "sfdia[live]"``) and it hands every frame
  back to its sender whatever ``receive_own_messages`` says: :class:`EchoFilter` drops those
  echoes (a frame this bus sent, the same identifier and data, within ``ECHO_WINDOW_S``).
* ``virtual``: python-can's in-process bus. Buses on one channel name share traffic only inside
  one Python process (:func:`virtual_peers`): two ``sfdia`` commands never hear each other on it.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Iterable

from sfdia.errors import ConfigError

#: interfaces that honour ``receive_own_messages=False`` (python-can 4): no echo filter needed
HONOURS_OWN_MESSAGES_OFF = frozenset({"socketcan", "virtual", "kvaser", "vector", "pcan",
                                      "ixxat", "neovi", "nixnet", "etas", "systec"})
#: a frame received within this many seconds of sending the same one is taken as our echo
ECHO_WINDOW_S = 0.5
#: what to say when the multicast bus lacks its serialiser (about ``interface udp_multicast``)
MSGPACK_HINT = ("needs the msgpack package: pip install \"sfdia[live]\" (or pip install "
                "msgpack)")
#: across processes: what to use instead of the virtual bus
CROSS_PROCESS_HINT = ("across processes on one machine use the udp_multicast interface on "
                      "channel 239.74.163.2 (pip install \"sfdia[live]\"), or SocketCAN's vcan "
                      "(interface socketcan, channel vcan0)")


def _no_msgpack() -> ConfigError:
    return ConfigError(MSGPACK_HINT, param="interface", value="udp_multicast")


def open_bus(interface: str, channel: str, bitrate: int | None = None, *,
             drop_own_echoes: bool = True, **kwargs):
    """A python-can bus, or a :class:`ConfigError` naming the interface and channel.

    Opened with ``receive_own_messages=False``; on an interface that does not honour it
    (``udp_multicast``, serial adapters, …) the bus is wrapped in an :class:`EchoFilter` unless
    ``drop_own_echoes`` is False (a caller that needs the raw ``can.BusABC``)."""
    import can

    if interface not in can.VALID_INTERFACES:
        raise ConfigError(
            f"not a python-can interface; allowed: {', '.join(sorted(can.VALID_INTERFACES))}",
            param="interface", value=repr(interface))
    if interface == "udp_multicast":
        try:
            import msgpack  # noqa: F401
        except ImportError:
            raise _no_msgpack() from None
    if bitrate is not None:
        kwargs["bitrate"] = bitrate
    kwargs.setdefault("receive_own_messages", False)
    try:
        bus = can.Bus(interface=interface, channel=channel, **kwargs)
    except Exception as exc:  # python-can raises many kinds: one clear line for the user
        if "msgpack" in str(exc):
            raise _no_msgpack() from None
        raise ConfigError(f"cannot open CAN bus {interface}:{channel}: {exc}") from None
    if interface == "udp_multicast":
        _own_group_only(bus)
    if drop_own_echoes and interface not in HONOURS_OWN_MESSAGES_OFF:
        return EchoFilter(bus)
    return bus


def _own_group_only(bus) -> None:
    """Linux delivers to a multicast socket bound to a port the datagrams of *every* group joined
    on the machine on that port (``IP_MULTICAST_ALL``, on by default), and python-can binds each
    ``udp_multicast`` bus to the same port: two channels (a gateway's two sides) would be one
    bus. Turn it off, so a bus receives its own group only."""
    import socket

    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if sock is None:
        return
    try:
        if sock.family == socket.AF_INET:
            sock.setsockopt(socket.IPPROTO_IP, getattr(socket, "IP_MULTICAST_ALL", 49), 0)
        else:
            sock.setsockopt(socket.IPPROTO_IPV6, getattr(socket, "IPV6_MULTICAST_ALL", 29), 0)
    except OSError:  # not Linux (other systems filter by group already) or an old kernel
        pass


def interface_of(bus) -> str | None:
    """The python-can interface name of ``bus`` (through an :class:`EchoFilter`), or None for a
    class python-can does not list (a test's wrapper)."""
    if isinstance(bus, EchoFilter):
        return interface_of(bus.bus)
    try:
        from can.interfaces import BACKENDS
    except ImportError:  # pragma: no cover - python-can always has it
        return None
    cls = type(bus)
    for name, (mod, cname) in BACKENDS.items():
        if cls.__name__ == cname and cls.__module__.startswith(mod):
            return name
    return None


def echoes_own_frames(bus) -> bool:
    """True if ``bus`` may hand its own sent frames back and is not filtered yet."""
    if isinstance(bus, EchoFilter):
        return False
    name = interface_of(bus)
    return name is not None and name not in HONOURS_OWN_MESSAGES_OFF


def virtual_peers(bus) -> int | None:
    """Other python-can virtual buses on ``bus``'s channel in this process (None: not virtual).

    The virtual bus is a queue per bus in a module-level table: only buses of this process share
    it, so 0 means nothing can ever be received."""
    inner = bus.bus if isinstance(bus, EchoFilter) else bus
    if interface_of(inner) != "virtual":
        return None
    from can.interfaces import virtual

    with virtual.channels_lock:
        return max(0, len(virtual.channels.get(inner.channel_id, ())) - 1)


def virtual_alone_message(channel: str, what: str = "arrive on") -> str:
    """Why nothing can ``what`` ("arrive on", "be heard from") the virtual bus ``channel`` when
    no other bus of this process is on it."""
    return (f"nothing can {what} the virtual bus {channel!r}: python-can's virtual interface "
            "carries frames only between buses of one Python process, and no other bus of this "
            "process is on that channel (an sfdia command in another process is not heard); "
            f"{CROSS_PROCESS_HINT}; in one process, `sfdia run --obd --simulate-ecu TRIP.csv` "
            "(OBD-II) or the Python API (docs/realtime.md)")


class EchoFilter:
    """A bus that drops its own frames handed back by the interface (``udp_multicast`` echoes
    every frame to its sender): a received frame with the identifier, the kind (11/29-bit) and
    the data of a frame this bus sent less than ``window_s`` ago cancels that send and is not
    returned (each send cancels at most one received copy). Counted in :attr:`echoes`.

    Thread-safe (one thread may send while another receives). Only ``send``, ``recv`` and
    ``shutdown`` are filtered; other attributes are the wrapped bus's."""

    def __init__(self, bus, window_s: float = ECHO_WINDOW_S) -> None:
        self.bus = bus
        self.window_s = float(window_s)
        self.echoes = 0
        self._lock = threading.Lock()
        self._pending: dict[tuple[int, bool, bytes], collections.deque[float]] = {}
        self._order: collections.deque[tuple[float, tuple[int, bool, bytes]]] = \
            collections.deque()

    def __getattr__(self, name: str):
        return getattr(self.bus, name)

    def _expire(self, now: float) -> None:
        cut = now - self.window_s
        order, pending = self._order, self._pending
        while order and order[0][0] < cut:
            _, key = order.popleft()
            q = pending.get(key)
            while q and q[0] < cut:
                q.popleft()
            if q is not None and not q:
                del pending[key]

    def send(self, msg, timeout: float | None = None) -> None:
        # noted before sending: the echo may be received (another thread) before send returns
        key = (msg.arbitration_id, bool(msg.is_extended_id), bytes(msg.data))
        now = time.monotonic()
        with self._lock:
            self._expire(now)
            self._pending.setdefault(key, collections.deque()).append(now)
            self._order.append((now, key))
        try:
            self.bus.send(msg, timeout=timeout)
        except BaseException:  # a frame that did not go out has no echo
            with self._lock:
                q = self._pending.get(key)
                if q:
                    q.pop()
                    if not q:
                        del self._pending[key]
            raise

    def recv(self, timeout: float | None = None):
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if end is None else max(0.0, end - time.monotonic())
            msg = self.bus.recv(timeout=left)
            if msg is None:
                return None
            if self._pending and not msg.is_error_frame:
                key = (msg.arbitration_id, bool(msg.is_extended_id), bytes(msg.data))
                with self._lock:
                    self._expire(time.monotonic())
                    q = self._pending.get(key)
                    if q:
                        q.popleft()
                        if not q:
                            del self._pending[key]
                        self.echoes += 1
                        continue
            return msg

    @property
    def pending(self) -> int:
        """Sent frames whose echo has not come back yet (within the window)."""
        with self._lock:
            return sum(len(q) for q in self._pending.values())

    def shutdown(self) -> None:
        self.bus.shutdown()


def to_message(can_id: int, data: bytes, t: float | None = None):
    import can

    return can.Message(arbitration_id=can_id, data=data, is_extended_id=True,
                       timestamp=t if t is not None else 0.0)


def send_frames(
    bus, frames: Iterable[tuple[int, bytes]], timeout: float = 0.01, t: float | None = None,
    errors: list[str] | None = None,
) -> tuple[int, int]:
    """Send frames (stamped ``t`` for buses that keep timestamps); returns (sent, failed). A full
    queue or a bus error never raises: it is counted, and its message appended to ``errors``."""
    import can

    sent = failed = 0
    for cid, data in frames:
        try:
            bus.send(to_message(cid, data, t), timeout=timeout)
            sent += 1
        except can.CanError as exc:
            failed += 1
            if errors is not None:
                errors.append(str(exc))
    return sent, failed


def socketcan_available(channel: str = "vcan0") -> bool:
    """True if a SocketCAN channel can be opened here (False on machines without vcan)."""
    try:
        import can

        bus = can.Bus(interface="socketcan", channel=channel)
    except Exception:
        return False
    bus.shutdown()
    return True

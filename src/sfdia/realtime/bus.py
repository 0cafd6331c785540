"""Thin python-can helpers: open a bus with a clear error, convert frames, probe SocketCAN.

Everything else in :mod:`sfdia.realtime` works on plain ``(can_id, data)`` tuples and bus-clock
times; this module is the one place that touches python-can buses.
"""

from __future__ import annotations

from collections.abc import Iterable

from sfdia.errors import ConfigError


def open_bus(interface: str, channel: str, bitrate: int | None = None, **kwargs):
    """A python-can bus, or a :class:`ConfigError` naming the interface and channel."""
    import can

    if interface not in can.VALID_INTERFACES:
        raise ConfigError(
            f"--interface {interface!r} is not a python-can interface; allowed: "
            f"{', '.join(sorted(can.VALID_INTERFACES))}"
        )
    if bitrate is not None:
        kwargs["bitrate"] = bitrate
    try:
        return can.Bus(interface=interface, channel=channel, **kwargs)
    except Exception as exc:  # python-can raises many kinds: one clear line for the user
        raise ConfigError(f"cannot open CAN bus {interface}:{channel}: {exc}") from None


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

"""A DBC file of what ``sfdia run`` sends under its own source address, for loggers and
CANalyzer-type tools (``sfdia dbc``).

:func:`published_dbc` writes, for a sensor configuration and a source address:

* one message per **validated parameter group** (monitor mode): the group of each monitored sensor
  on the bus (IC1 for boost pressure, ET1 for coolant temperature, ...), from sfdia's address,
  with the signals sfdia fills (the validated values V in J1939 units and scaling, as in
  ``sfdia_j1939.dbc``); every other parameter of the group is sent "not available" and is not in
  the file. Value tables name the raw codes sfdia sends for a missing value (error indicator)
  and the J1939 "not available" code;
* **DM1** (active DTCs, PGN 65226) and **DM2** (previously active, sent on request): lamp and
  flash status and the first DTC (SPN in two signals, the low 16 bits and the high 3 bits,
  because J1939-73 splits it; FMI, occurrence count, conversion method). More than one DTC is
  sent by BAM (TP.CM PGN 60416 and TP.DT PGN 60160 from the same address): a J1939 tool
  reassembles it; DTC *n* is then at bytes 3 + 4(n - 1) .. 6 + 4(n - 1) of the payload;
* **Address Claimed** (PGN 60928): sfdia's 64-bit NAME, field by field.

Frame identifiers carry the source address given (default 0x80, the one ``sfdia run`` claims
first) and priority 6; if address claiming moves sfdia to another address (the run's summary
says which), export again with that ``--source-address``, or use a tool that matches J1939
parameter groups by PGN (the messages are marked ``VFrameFormat J1939PG``). In gateway mode the
forwarded frames keep their senders' identifiers and layouts: ``sfdia_j1939.dbc`` decodes them.
"""

from __future__ import annotations

from pathlib import Path

from sfdia.errors import ConfigError
from sfdia.io.atomic import write_text_atomic
from sfdia.j1939.channels import SensorMap
from sfdia.j1939.codec import J1939Codec, Parameter, default_codec
from sfdia.j1939.ids import GLOBAL_ADDRESS, PGN_DM1, PGN_DM2, pack_id
from sfdia.signals import SensorConfig

PGN_ADDRESS_CLAIMED = 60928
_EXTENDED = 0x80000000  # DBC's flag of a 29-bit identifier
_LAMPS = ('0 "Off" 1 "On" 2 "Reserved" 3 "NotAvailable"')
_FLASH = ('0 "SlowFlash" 1 "FastFlash" 2 "Reserved" 3 "NotAvailable"')

# (signal, start bit, length, comment) of the DM1 / DM2 layout (SAE J1939-73)
_DM_SIGNALS = (
    ("ProtectLampStatus", 0, 2, "protect lamp"),
    ("AmberWarningLampStatus", 2, 2, "amber warning lamp (on while sfdia has an active DTC)"),
    ("RedStopLampStatus", 4, 2, "red stop lamp"),
    ("MalfunctionIndicatorLampStatus", 6, 2, "malfunction indicator lamp (MIL)"),
    ("FlashProtectLamp", 8, 2, "flash status of the protect lamp"),
    ("FlashAmberWarningLamp", 10, 2, "flash status of the amber warning lamp"),
    ("FlashRedStopLamp", 12, 2, "flash status of the red stop lamp"),
    ("FlashMalfunctionIndicatorLamp", 14, 2, "flash status of the MIL"),
    ("DTC1_SPN", 16, 16, "first DTC: SPN, low 16 bits (SPN = DTC1_SPN + 65536 * DTC1_SPN_High); "
                         "0 with FMI 0: no active DTC"),
    ("DTC1_FMI", 32, 5, "first DTC: failure mode identifier"),
    ("DTC1_SPN_High", 37, 3, "first DTC: SPN, high 3 bits"),
    ("DTC1_OccurrenceCount", 40, 7, "first DTC: occurrence count (127: not available)"),
    ("DTC1_SPN_ConversionMethod", 47, 1, "first DTC: SPN conversion method (0: J1939-73 method 4)"),
)
# (signal, start bit, length) of the NAME (SAE J1939-81, as sfdia.j1939.address)
_NAME_SIGNALS = (
    ("IdentityNumber", 0, 21), ("ManufacturerCode", 21, 11), ("ECUInstance", 32, 3),
    ("FunctionInstance", 35, 5), ("Function", 40, 8), ("Reserved", 48, 1),
    ("VehicleSystem", 49, 7), ("VehicleSystemInstance", 56, 4), ("IndustryGroup", 60, 3),
    ("ArbitraryAddressCapable", 63, 1),
)


def _num(x: float) -> str:
    """A DBC number: integers without a decimal point, others in their shortest form."""
    return str(int(x)) if float(x).is_integer() else repr(float(x))


def _q(text: str) -> str:
    return text.replace('"', "'")


def published_groups(config: SensorConfig, codec: J1939Codec | None = None
                     ) -> dict[int, list[tuple[str, Parameter]]]:
    """The parameter groups sfdia publishes for ``config``: PGN -> [(sensor, parameter)], the
    monitored sensors that have an SPN of the database (as :class:`ValidatedEncoder`)."""
    smap = SensorMap.from_config(config, codec or default_codec())
    groups: dict[int, list[tuple[str, Parameter]]] = {}
    for ch in smap.channels:
        if config[ch.sensor].monitored:
            groups.setdefault(ch.pgn, []).append((ch.sensor, ch.parameter))
    return dict(sorted(groups.items()))


class _Dbc:
    """The sections of a DBC file as they are built: messages with their signals, comments,
    attribute values, value tables."""

    def __init__(self) -> None:
        self.msgs: list[str] = []
        self.comments: list[str] = []
        self.attrs: list[str] = []
        self.values: list[str] = []

    def message(self, fid: int, name: str, sigs: list[str], comment: str,
                period_ms: int | None) -> None:
        """One message ``fid`` of ``name`` with its signal lines, comment and cycle time."""
        self.msgs.append(f"BO_ {fid} {name}: 8 SFDIA\n" + "".join(sigs))
        self.comments.append(f'CM_ BO_ {fid} "{_q(comment)}";')
        self.attrs.append(f'BA_ "VFrameFormat" BO_ {fid} 3;')
        if period_ms:
            self.attrs.append(f'BA_ "GenMsgCycleTime" BO_ {fid} {period_ms};')


def published_dbc(config: SensorConfig, *, sa: int = 0x80, priority: int = 6,
                  codec: J1939Codec | None = None) -> str:
    """The DBC text of what sfdia publishes for ``config`` from source address ``sa`` (see the
    module docstring)."""
    if not 0 <= sa <= 253:
        raise ConfigError(f"source address must be 0..253, got {sa}")
    codec = codec or default_codec()
    groups = published_groups(config, codec)
    if not groups:
        raise ConfigError(f"configuration {config.name!r}: no monitored sensor has a J1939 SPN; "
                          "sfdia publishes no validated parameter group for it")
    dbc = _Dbc()
    for pgn, members in groups.items():
        _validated_group(dbc, config, pgn, members, sa=sa, priority=priority)
    _dm_messages(dbc, sa=sa, priority=priority)
    fid = pack_id(priority, PGN_ADDRESS_CLAIMED, sa, GLOBAL_ADDRESS) | _EXTENDED
    sigs = [f" SG_ {s} : {b}|{n}@1+ (1,0) [0|{(1 << n) - 1}] \"\" Vector__XXX\n"
            for s, b, n in _NAME_SIGNALS]
    dbc.message(fid, "AddressClaimed", sigs,
                f"Address Claimed (PGN 60928) by sfdia for {sa:#04x}: its NAME (J1939-81); sent "
                "before any other traffic and on request", None)

    head = (
        'VERSION "sfdia published J1939 groups 1"\n\n\n'
        "NS_ :\n\tNS_DESC_\n\tCM_\n\tBA_DEF_\n\tBA_\n\tVAL_\n\tBA_DEF_DEF_\n\n"
        "BS_:\n\nBU_: SFDIA\n\n\n"
    )
    defs = [
        'BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","J1939PG";',
        'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;',
        'BA_DEF_ SG_ "SPN" INT 0 524287;',
        'BA_DEF_ SG_ "PressureReference" ENUM "none","gauge","absolute";',
        'BA_DEF_DEF_ "VFrameFormat" "J1939PG";',
        'BA_DEF_DEF_ "GenMsgCycleTime" 0;',
        'BA_DEF_DEF_ "SPN" 0;',
        'BA_DEF_DEF_ "PressureReference" "none";',
    ]
    top = (f'CM_ "What sfdia sends from source address {sa:#04x} for configuration '
           f'{_q(config.name)}: the validated parameter groups of its monitored sensors, DM1, '
           'DM2 and its address claim (written by sfdia dbc).";')
    comments = [top, 'CM_ BU_ SFDIA "sfdia: sensor failure detection, isolation and '
                     'accommodation (monitor mode)";', *dbc.comments]
    return (head + "\n".join(dbc.msgs) + "\n\n" + "\n".join(comments) + "\n" + "\n".join(defs)
            + "\n" + "\n".join(dbc.attrs) + "\n" + "\n".join(dbc.values) + "\n")


def _validated_group(dbc: _Dbc, config: SensorConfig, pgn: int, members: list, *, sa: int,
                     priority: int) -> None:
    """The message of one validated parameter group (``members``: its sensors and their
    parameters), each signal with its SPN, pressure reference and special values."""
    fid = pack_id(priority, pgn, sa) | _EXTENDED
    msg_name = members[0][1].message
    sigs, periods = [], []
    for sensor, p in members:
        sigs.append(f' SG_ {p.name} : {p.start}|{p.length}@1+ ({_num(p.scale)},'
                    f'{_num(p.offset)}) [{_num(p.minimum)}|{_num(p.maximum)}] '
                    f'"{p.unit}" Vector__XXX\n')
        ref = {"gauge": " (gauge: add the barometric pressure for absolute)"}.get(
            p.pressure_ref, "")
        dbc.comments.append(
            f'CM_ SG_ {fid} {p.name} "{_q(config[sensor].description or sensor)} ({sensor}),'
            f' validated by sfdia: the measurement while healthy, its estimate while '
            f'accommodated; SPN {p.spn}{ref}. Raw {p.raw_error:#x}: error indicator '
            f'(no valid value), {p.raw_not_available:#x}: not available.";')
        dbc.attrs.append(f'BA_ "SPN" SG_ {fid} {p.name} {p.spn};')
        if p.pressure_ref in ("gauge", "absolute"):
            dbc.attrs.append(f'BA_ "PressureReference" SG_ {fid} {p.name} '
                             f'{1 if p.pressure_ref == "gauge" else 2};')
        dbc.values.append(f'VAL_ {fid} {p.name} {p.raw_error} "ErrorIndicator" '
                          f'{p.raw_not_available} "NotAvailable" ;')
        if p.period_s:
            periods.append(p.period_s)
    period = round(1000 * max(periods)) if periods else None
    sensors = ", ".join(s for s, _ in members)
    dbc.message(fid, f"SFDIA_{msg_name}", sigs,
                f"{msg_name} (PGN {pgn}) from sfdia at {sa:#04x}: validated {sensors}; the "
                "group's other parameters are sent not available. Sent at the first scheme "
                "sample after each new source frame of the group, else at the group's period.",
                period)


def _dm_messages(dbc: _Dbc, *, sa: int, priority: int) -> None:
    """DM1 and DM2: the first DTC and the lamps as signals, with their value tables."""
    for pgn, name, what in ((PGN_DM1, "DM1", "active diagnostic trouble codes, once a second "
                             "and at once on change"),
                            (PGN_DM2, "DM2", "previously active diagnostic trouble codes, on "
                             "request")):
        fid = pack_id(priority, pgn, sa) | _EXTENDED
        sigs = [f" SG_ {s} : {b}|{n}@1+ (1,0) [0|{(1 << n) - 1}] \"\" Vector__XXX\n"
                for s, b, n, _ in _DM_SIGNALS]
        dbc.message(fid, name, sigs,
                    f"{name} (PGN {pgn}) from sfdia at {sa:#04x}: {what}. One DTC fits this "
                    "frame; more are sent by BAM (TP.CM PGN 60416, TP.DT PGN 60160), DTC n at "
                    "bytes 3+4(n-1)..6+4(n-1) of the reassembled payload.",
                    1000 if pgn == PGN_DM1 else None)
        for s, _, _, c in _DM_SIGNALS:
            dbc.comments.append(f'CM_ SG_ {fid} {s} "{_q(c)}";')
        for s, _, _, _ in _DM_SIGNALS[:4]:
            dbc.values.append(f"VAL_ {fid} {s} {_LAMPS} ;")
        for s, _, _, _ in _DM_SIGNALS[4:8]:
            dbc.values.append(f"VAL_ {fid} {s} {_FLASH} ;")


def write_published_dbc(path: str | Path, config: SensorConfig, *, sa: int = 0x80,
                        priority: int = 6) -> Path:
    """Write :func:`published_dbc` to ``path`` atomically, after checking that cantools parses
    it back; returns the path."""
    import cantools

    text = published_dbc(config, sa=sa, priority=priority)
    cantools.database.load_string(text, database_format="dbc")  # never write a DBC tools reject
    p = Path(path)
    write_text_atomic(p, text)
    return p


__all__ = ["PGN_ADDRESS_CLAIMED", "published_dbc", "published_groups", "write_published_dbc"]

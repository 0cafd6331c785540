"""The DBC of what sfdia publishes (``sfdia dbc``): cantools decodes sfdia's own frames of a live
monitor run with it, to the values sfdia's codec reads from them."""

from __future__ import annotations

import math
from dataclasses import fields

import cantools
import pytest

from realtime.run_support import BP_H, SA, run_monitor
from sfdia.cli import main
from sfdia.j1939.address import PGN_ADDRESS_CLAIMED, J1939Name
from sfdia.j1939.codec import Reason, default_codec
from sfdia.j1939.dm1 import DM1
from sfdia.j1939.ids import PGN_DM1, pgn_of
from sfdia.j1939.published import published_dbc
from sfdia.signals import load_config


@pytest.fixture(scope="module")
def run():
    return run_monitor(40.0, faults=[f"BP:step:15:{BP_H}"])


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_string(published_dbc(load_config("hdde9"), sa=SA),
                                         database_format="dbc")


def test_cantools_decodes_every_validated_group_sfdia_sent(run, db):
    codec = default_codec()
    ours = [m for m in run.heard if m.is_extended_id and m.arbitration_id & 0xFF == SA]
    ids = {m.frame_id for m in db.messages}
    seen: dict[str, int] = {}
    for m in ours:
        pgn = pgn_of(m.arbitration_id)
        if pgn not in codec.by_pgn:
            continue
        assert m.arbitration_id in ids, f"sfdia sent {m.arbitration_id:#x}, not in the DBC"
        got = db.decode_message(m.arbitration_id, bytes(m.data))
        msg = db.get_message_by_frame_id(m.arbitration_id)
        for d in codec.decode(m.arbitration_id, bytes(m.data)):
            if d.name not in msg.signal_tree:
                # a parameter sfdia does not fill: sent not available, left out of the DBC
                assert d.reason == Reason.NOT_AVAILABLE, d
                continue
            v = got[d.name]
            if d.reason == Reason.OK:
                assert v == pytest.approx(d.value, abs=1e-9), (d.name, v, d.value)
            else:
                assert str(v) == {Reason.ERROR: "ErrorIndicator",
                                  Reason.NOT_AVAILABLE: "NotAvailable"}[d.reason]
            seen[d.name] = seen.get(d.name, 0) + 1
    # the monitored sensors of hdde9: boost, coolant temperature, fuel pressure
    assert set(seen) == {"IntakeManifold1Pressure", "EngineCoolantTemp", "FuelDeliveryPressure"}
    assert min(seen.values()) >= 10


def test_cantools_decodes_dm1_and_the_address_claim(run, db):
    dm1 = [m for m in run.heard if m.arbitration_id & 0xFF == SA
           and pgn_of(m.arbitration_id) == PGN_DM1]
    assert dm1
    with_dtc = 0
    for m in dm1:
        got = db.decode_message(m.arbitration_id, bytes(m.data))
        ref = DM1.from_bytes(bytes(m.data))
        assert str(got["AmberWarningLampStatus"]) == ("On" if ref.lamps.amber else "Off")
        if ref.dtcs:
            with_dtc += 1
            spn = got["DTC1_SPN"] + 65536 * got["DTC1_SPN_High"]
            assert (spn, got["DTC1_FMI"], got["DTC1_OccurrenceCount"]) == \
                (ref.dtcs[0].spn, ref.dtcs[0].fmi, ref.dtcs[0].oc)
        else:
            assert got["DTC1_SPN"] == 0 and got["DTC1_FMI"] == 0
    assert with_dtc and any(DM1.from_bytes(bytes(m.data)).dtcs[0].spn == 102 for m in dm1
                            if DM1.from_bytes(bytes(m.data)).dtcs)
    claims = [m for m in run.heard if m.arbitration_id & 0xFF == SA
              and pgn_of(m.arbitration_id) == PGN_ADDRESS_CLAIMED]
    assert claims
    got = db.decode_message(claims[0].arbitration_id, bytes(claims[0].data))
    name = J1939Name.from_bytes(bytes(claims[0].data))
    camel = {f.name: "".join(w.capitalize() for w in f.name.split("_")) for f in fields(name)}
    camel["ecu_instance"] = "ECUInstance"
    for f, sig in camel.items():
        assert got[sig] == getattr(name, f), f


def test_sfdia_dbc_command(tmp_path, capsys):
    out = tmp_path / "pub.dbc"
    assert main(["dbc", "--config", "hdde9", "--source-address", "0x81", "--out", str(out)]) == 0
    assert "IC1 (BP)" in capsys.readouterr().out
    db = cantools.database.load_file(str(out))
    assert {m.name for m in db.messages} == {"SFDIA_IC1", "SFDIA_ET1", "SFDIA_EFL_P1", "DM1",
                                            "DM2", "AddressClaimed"}
    assert all(m.frame_id & 0xFF == 0x81 or m.name == "AddressClaimed" for m in db.messages)
    ic1 = db.get_message_by_name("SFDIA_IC1")
    assert ic1.frame_id == 0x18FEF681 and ic1.cycle_time == 500
    assert ic1.get_signal_by_name("IntakeManifold1Pressure").dbc.attributes["SPN"].value == 102
    # a NaN (no valid value) is sent as the error indicator, which the DBC names
    cid, data = default_codec().encode(65270, {102: math.nan}, 0x81)
    assert str(db.decode_message(cid, data)["IntakeManifold1Pressure"]) == "ErrorIndicator"
    assert main(["dbc", "--out", str(out)]) == 2
    assert "give one of --model DIR or --config" in capsys.readouterr().err
    assert main(["dbc", "--config", "hdde9", "--out", str(tmp_path / "x.txt")]) == 2
    assert main(["dbc", "--config", "hdde9", "--source-address", "300", "--out", str(out)]) == 2

"""The real carOBD Toyota Etios trips (../shared/data/obd_toyota_etios): every file loads, the repairs
are reported, the hygiene report finds the engine-off stretches; plus the configuration and the
``sfdia info`` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sfdia.cli import main
from sfdia.io.formats import read_table, write_table
from sfdia.io.hygiene import check
from sfdia.io.obd import PID_UNITS
from sfdia.io.resample import ENGINE_OFF, resample
from sfdia.signals import builtin_configs, load_config

MONITORED = {"INTAKE_MANIFOLD_PRESSURE", "COOLANT_TEMPERATURE", "INTAKE_AIR_TEMP"}


@pytest.fixture(scope="session")
def obd_cfg():
    return load_config("obd_toyota_etios")


@pytest.fixture(scope="session")
def obd_files(shared_data: Path) -> list[Path]:
    files = sorted((shared_data / "obd_toyota_etios").glob("*.csv"))
    if not files:
        pytest.skip("no OBD logs in ../shared/data/obd_toyota_etios")
    return files


@pytest.fixture(scope="session")
def loaded(obd_files, obd_cfg):
    return {p.name: (read_table(p), read_table(p, config=obd_cfg)) for p in obd_files}


def test_config_shape(obd_cfg) -> None:
    assert "obd_toyota_etios" in builtin_configs()
    assert MONITORED <= set(obd_cfg.monitored)
    assert len(obd_cfg.trusted) >= 8
    # every sensor is an OBD-II column name with its J1979 unit
    for s in obd_cfg:
        assert PID_UNITS[s.name] == s.unit, s.name
    # ECU values computed from a monitored sensor are not trusted inputs
    assert "ENGINE_LOAD" not in obd_cfg.names and "TIMING_ADVANCE" not in obd_cfg.names


def test_every_file_loads_and_repairs_are_reported(loaded, obd_cfg) -> None:
    assert len(loaded) >= 20
    for name, (raw, tab) in loaded.items():
        assert len(raw.channels) == 27, name
        assert "ENGINE_RUN_TIME" in raw.channels and "ENGINE_RUN_TINE" not in raw.channels
        notes = " | ".join(raw.notes)
        assert "misspelt 'ENGINE_RUN_TINE'" in notes, name
        assert "implicit time base at 1 Hz" in notes, name
        assert np.array_equal(raw.t, np.arange(len(raw), dtype=float)), name
        assert tab.channels == obd_cfg.names, name
        x = tab.array(obd_cfg.names)
        assert np.all(np.isfinite(x)), name  # these trips have no empty cells
        assert len(raw) > 300, name


def test_specific_quirks(loaded) -> None:
    idle1 = " | ".join(loaded["idle1.csv"][0].notes)
    assert "truncated last line" in idle1 and "trailing delimiter" in idle1
    assert "truncated last line" in " | ".join(loaded["ufpe4.csv"][0].notes)
    live11 = loaded["live11.csv"][0]
    assert not any("trailing" in n for n in live11.notes)  # the other number format
    assert live11.meta["clock_jumps"]  # the logger missed data: engine clock jumps
    # the engine clock runs at about two rows per second in these logs (reported)
    assert 1.5 < loaded["drive1.csv"][0].meta["clock_rows_per_s"] < 2.5


def test_hygiene_finds_engine_off_stretches(loaded, obd_cfg) -> None:
    with_off = 0
    for name, (_, tab) in loaded.items():
        rep = check(tab, obd_cfg)
        rpm = tab.array(["ENGINE_RPM"])[:, 0]
        off = rep.by_kind("engine_off")
        assert sum(f.samples for f in off) == int(np.count_nonzero(rpm == 0)), name
        assert np.array_equal((rep.usable.reasons & ENGINE_OFF) != 0, rpm == 0), name
        assert not np.any(rep.mask & (rpm == 0)), name
        if off:
            with_off += 1
            assert off[0].start_s == 0.0, name  # key-on before the start
        assert rep.mask.mean() > 0.9, name
    assert with_off >= len(loaded) - 1  # idle2 starts with the engine running


def test_resample_and_write_real_trip(loaded, tmp_path: Path) -> None:
    tab = loaded["drive5.csv"][1]
    r = resample(tab, 2.0)
    assert len(r) == 2 * len(tab) - 1
    assert np.allclose(r.array(["ENGINE_RPM"])[::2], tab.array(["ENGINE_RPM"]))
    back = read_table(write_table(r, tmp_path / "d5.parquet"))
    assert back.units == r.units and back.notes == r.notes


def test_info_on_a_real_file(obd_files, capsys) -> None:
    f = next(p for p in obd_files if p.name == "idle1.csv")
    assert main(["info", str(f)]) == 0
    out = capsys.readouterr().out
    assert "1212 samples" in out and "ENGINE_RUN_TIME" in out and "truncated last line" in out
    assert main(["info", "--json", "--config", "obd_toyota_etios", str(f)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["samples"] == 1212 and doc["hygiene"]["reasons"]["engine_off"] == 14
    assert [c["name"] for c in doc["channels"]][:3] == ["INTAKE_MANIFOLD_PRESSURE",
                                                        "COOLANT_TEMPERATURE", "INTAKE_AIR_TEMP"]

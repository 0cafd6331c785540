"""benchmarks/warm_restarts.py on tiny settings: the same runs for every stop, the coolant the
stop leaves, the totals from the rows, and the command line's result file."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _module():
    spec = importlib.util.spec_from_file_location("warm_restarts_bench",
                                                  ROOT / "benchmarks" / "warm_restarts.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


wr = _module()


def test_every_run_is_repeated_for_every_stop_and_starts_cooler_the_longer_it(small_hdde9_model):
    res = wr.study(small_hdde9_model, cycles=("steady",), ambient_c=(5.0,), engines=("nominal",),
                   stops_s=(0.0, 1800.0, 5400.0), run_s=120.0)
    rows = res["rows"]
    assert [r["stop_s"] for r in rows] == [0.0, 1800.0, 5400.0]
    assert len({(r["cycle"], r["cycle_seed"], r["ambient_c"], r["variant"]) for r in rows}) == 1
    ct0 = [r["coolant_start_c"] for r in rows]
    # the plant's cool-down, by hand: 5 + (86 − 5)·exp(−stop / 5000)
    for r, c in zip(rows, ct0, strict=True):
        assert c == pytest.approx(5.0 + 81.0 * math.exp(-r["stop_s"] / 5000.0), abs=0.3)
    for s, tot in res["totals"].items():
        mine = [r for r in rows if f"{r['stop_s']:g}" == s]
        assert tot["runs"] == len(mine) == 1
        assert tot["false_episodes"] == sum(r["false_episodes"] for r in mine)
        assert tot["replaced_s"] == pytest.approx(sum(r["replaced_s"] for r in mine))


def test_the_command_line_writes_its_result_and_rejects_bad_stops(tmp_path, capsys, monkeypatch,
                                                                  small_hdde9_model):
    from sfdia.training import save_model

    mdir = tmp_path / "model"
    save_model(small_hdde9_model, mdir)
    monkeypatch.setattr(wr, "CYCLES", ("urban",))
    monkeypatch.setattr(wr, "AMBIENT_C", (20.0,))
    monkeypatch.setattr(wr, "ENGINES", ("nominal",))
    out = tmp_path / "warm.json"
    assert wr.main(["--model", str(mdir), "--stops-s", "0,3600", "--run-s", "90",
                    "--json", str(out)]) == 0
    doc = json.loads(out.read_text(encoding="utf-8"))
    assert doc["schema"] == "sfdia-warm-restarts/1" and len(doc["rows"]) == 2
    assert doc["configuration"]["stops_s"] == [0.0, 3600.0] and "settings" in doc
    assert "| 3600 | 1 |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        wr.main(["--model", str(mdir), "--stops-s", "-60"])
    assert "--stops-s must be" in capsys.readouterr().err
    assert list(tmp_path.glob("warm.json*")) == [out]  # nothing half-written beside it

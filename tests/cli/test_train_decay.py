"""``sfdia train --E2-min / --E2-gamma``: the reference's decaying E2 as an option, stored in the
model; a floor above an --E2 value, or a decay without a floor, is one line naming the flags."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sfdia.cli import main
from sfdia.io.formats import write_table
from sfdia.signals import config_to_toml
from sfdia.synthetic import synthetic_config, synthetic_table

GRID = ["--E1", "0.05", "--E2", "0.2,0.4", "--lambda", "0.6"]


@pytest.fixture(scope="module")
def d(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("decay")
    (d / "cfg.toml").write_text(config_to_toml(synthetic_config()))
    write_table(synthetic_table(900, 5.0, seed=51), d / "train.parquet")
    write_table(synthetic_table(400, 5.0, seed=52), d / "val.parquet")
    return d


def _train(d: Path, out: Path, *extra: str) -> int:
    return main(["train", str(d / "train.parquet"), "--val", str(d / "val.parquet"), "--config",
                 str(d / "cfg.toml"), "--out", str(out), *GRID, "--no-tune", *extra])


def test_the_decay_option_is_stored_in_every_network(d, tmp_path, capsys):
    assert _train(d, tmp_path / "m", "--E2-min", "0.15", "--E2-gamma", "0.995") == 0
    # at the floor after ln(0.15/0.2)/ln(0.995) = 57.4 s and ln(0.15/0.4)/ln(0.995) = 195.7 s
    assert "E2(t) = max(E2·0.995^t, 0.15), at its floor after 57–196 s" in capsys.readouterr().out
    mf = json.loads((tmp_path / "m" / "manifest.json").read_text())
    for net in mf["networks"]:
        h = net["hyper"]
        assert (h["E2_min"], h["E2_gamma"]) == (0.15, 0.995) and h["E2"] in (0.2, 0.4)
    assert mf["training"]["base"]["E2_min"] == 0.15
    # --E2-min alone: the reference's γ = 0.999
    assert _train(d, tmp_path / "m2", "--E2-min", "0.15") == 0
    mf = json.loads((tmp_path / "m2" / "manifest.json").read_text())
    assert {n["hyper"]["E2_gamma"] for n in mf["networks"]} == {0.999}


def test_without_the_option_e2_is_constant(d, tmp_path, capsys):
    assert _train(d, tmp_path / "m") == 0
    assert "E2 decays" not in capsys.readouterr().out
    mf = json.loads((tmp_path / "m" / "manifest.json").read_text())
    assert {n["hyper"]["E2_min"] for n in mf["networks"]} == {None}


@pytest.mark.parametrize(("extra", "needles"), [
    (["--E2-min", "0.3"], ["--E2-min 0.3 is above --E2 0.2", "give --E2-min ≤ every --E2"]),
    (["--E2-gamma", "0.99"], ["--E2-gamma sets the decay of E2 and needs --E2-min"]),
    (["--E2-min", "0.1", "--E2-gamma", "1.5"], ["--E2-gamma: expected the decay per second"]),
    (["--E2-min", "0.1", "--E2-gamma", "0"], ["--E2-gamma: expected the decay per second"]),
    (["--E2-min", "-0.1"], ["--E2-min: expected a positive distance"]),
    (["--E2-min", "nan"], ["--E2-min: expected a positive distance"]),
])
def test_bad_decay_options_are_one_line_naming_the_flags(d, tmp_path, capsys, extra, needles):
    out = tmp_path / "m"
    assert _train(d, out, *extra) == 2
    cap = capsys.readouterr()
    lines = [x for x in cap.err.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in cap.err + cap.out, cap.err
    for n in needles:
        assert n in lines[0], lines[0]
    assert not out.exists()

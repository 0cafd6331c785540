"""`sfdia train`, `info` and `evaluate` with every sensor monitored."""

from __future__ import annotations

import json

import pytest

from sfdia.cli import main
from sfdia.io.formats import write_table
from sfdia.signals import config_to_toml
from sfdia.synthetic import synthetic_table


@pytest.fixture(scope="module")
def workdir(tmp_path_factory, gos_config):
    d = tmp_path_factory.mktemp("allmon")
    (d / "cfg.toml").write_text(config_to_toml(gos_config))
    write_table(synthetic_table(2400, 5.0, seed=11), d / "train.parquet")
    write_table(synthetic_table(1200, 5.0, seed=12), d / "val.parquet")
    write_table(synthetic_table(900, 5.0, seed=13), d / "test.parquet")
    assert main(["train", str(d / "train.parquet"), "--val", str(d / "val.parquet"), "--config",
                 str(d / "cfg.toml"), "--out", str(d / "model"), "--feature", "LOAD@lp60s"]) == 0
    return d


def test_train_writes_a_generalised_model(workdir):
    mf = json.loads((workdir / "model" / "manifest.json").read_text())
    assert mf["format"] == "sfdia-model/1" and mf["structure"] == "generalised"
    assert len(mf["sets"]) == 7 and len(mf["networks"]) == 7 * 6 + 7
    assert mf["thresholds"]["method"] == "ours" and "PRES:TEMP" in mf["thresholds"]["T_slow"]
    assert mf["isolability"]["not_isolable"] == []


def test_evaluate_gives_the_contract_with_the_isolation_matrix(workdir):
    scn = workdir / "step.toml"
    scn.write_text(f'[data]\nfile = "{workdir}/test.parquet"\nrate_hz = 5.0\n[[fault]]\n'
                   'sensor = "SPEED"\nmode = "step"\nstart_s = 300.0\namplitude_pct_range = 50\n')
    out = workdir / "r.json"
    assert main(["evaluate", "--model", str(workdir / "model"), "--scenario", str(scn),
                 "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["format"] == "sfdia-evaluation/1" and len(r["monitored"]) == 7
    f = r["faults"][0]
    assert f["isolated_correctly"] is True and f["accommodated_s"] <= 3.0
    row = r["isolation_matrix"]["SPEED"]
    assert row["SPEED"] == 1 and sum(row.values()) == 1
    assert r["false_accommodations"] == []
    assert r["isolation_logic"]["structure"] == "generalised"
    assert r["isolation_logic"]["signature_table"]["SPEED"]["quiet"] == ["SPEED"]


def test_info_shows_the_model(workdir, capsys):
    assert main(["info", str(workdir / "model")]) == 0
    out = capsys.readouterr()
    assert "cannot be used" not in out.err
    assert "PRES" in out.out and "generalised" in out.out


def test_bad_flags_with_every_sensor_monitored_are_one_error(workdir, capsys):
    rc = main(["train", str(workdir / "train.parquet"), "--val", str(workdir / "val.parquet"),
               "--config", str(workdir / "cfg.toml"), "--out", str(workdir / "m2"),
               "--family", "poly2+rbf"])
    assert rc == 2 and "with every sensor monitored" in capsys.readouterr().err
    rc = main(["train", str(workdir / "train.parquet"), "--val", str(workdir / "val.parquet"),
               "--out", str(workdir / "m3"), "--pairs"])
    assert rc == 2 and "--pairs belongs to a configuration with every sensor monitored" in \
        capsys.readouterr().err

"""`sfdia evaluate` prints the voltage range check of a run (the result's ``electrical`` block)."""

from __future__ import annotations

import json

from sfdia.cli import main
from sfdia.training import save_model


def test_evaluate_prints_the_voltage_range_check(small_hdde9_model, tmp_path, capsys):
    save_model(small_hdde9_model, tmp_path / "model")
    scn = tmp_path / "open_ct.toml"
    scn.write_text('[data]\nplant = { cycle = "whtc", seed = 3, duration_s = 240.0 }\n'
                   'rate_hz = 10.0\nclosed_loop = false\n\n'
                   '[[fault]]\nsensor = "CT"\nmode = "open"\nstart_s = 100.0\nend_s = 140.0\n')
    out = tmp_path / "r.json"
    assert main(["evaluate", "--model", str(tmp_path / "model"), "--scenario", str(scn),
                 "--json", str(out)]) == 0
    text = capsys.readouterr().out
    ev = json.loads(out.read_text())["electrical"]["sfdia"]
    # an open thermistor: the pull-up's 5 V, above the 4.92 V limit, for the 40 s of the fault
    assert ev["CT"] == [{"fmi": 3, "start_s": 100.0, "end_s": 140.0, "samples": 400}]
    assert ev["BP"] == [] and ev["FP"] == []
    assert "voltage out of range (sfdia), CT: FMI 3 (high) 100.0–140.0 s (400 samples)" in text

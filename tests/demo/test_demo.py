"""``sfdia demo --quick`` end to end: the report's tables hold sensible values, and a second run
uses the cache. This is also the closed-loop test of the seed's finding (Table 17 vs. Table 26):
a BP step without accommodation moves the engine clearly, with accommodation it stays close."""

from __future__ import annotations

import re

import pytest

from sfdia.cli import main

pytestmark = pytest.mark.slow


def _table(md: str, heading: str) -> list[list[str]]:
    """The first Markdown table after ``heading`` (rows as cell lists, header included)."""
    part = md[md.index(heading):]
    lines = [ln for ln in part.splitlines() if ln.startswith("|")]
    rows, started = [], False
    for ln in part.splitlines():
        if ln.startswith("|"):
            started = True
            rows.append([c.strip() for c in ln.strip("|").split("|")])
        elif started:
            break
    assert lines, f"no table after {heading!r}"
    return [rows[0], *rows[2:]]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    d = tmp_path_factory.mktemp("demo")
    rc = main(["demo", "--quick", "--out", str(d / "out"), "--cache", str(d / "cache")])
    assert rc == 0, "the demo's own checks failed"
    return d


def test_report_files(demo):
    md = (demo / "out" / "report.md").read_text()
    html = (demo / "out" / "report.html").read_text()
    assert "seed paper" in md and "## Checks of this run" in md and "checks, all passed." in md
    # a table of contents linking every section, the glossary, the command that made it
    assert "- [Checks of this run](#checks-of-this-run)" in md
    assert "- [Symbols and terms](#symbols-and-terms)" in md and "| **T_slow** |" in md
    assert "`sfdia demo --out " in md and "--seed 0 --quick`" in md
    assert '<h2 id="checks-of-this-run">' in html and '<a href="#checks-of-this-run">' in html
    assert html.count("data:image/png;base64,") >= 10  # figures embedded, self-contained
    assert (demo / "out" / "figures" / "engine_bp_step.png").stat().st_size > 20_000


def test_every_fault_accommodated_and_no_false_alarm(demo):
    md = (demo / "out" / "report.md").read_text()
    acc = _table(md, "## Time to accommodate")
    head = acc[0]
    for row in acc[1:]:
        for col in ("our seed-style (s)", "ours (s)"):
            cell = row[head.index(col)]
            assert "—" not in cell, f"{row[0]} {row[1]} not accommodated ({col})"
            delays = [float(x) for x in cell.split(",")]
            limit = 120.0 if row[0] == "FM2" else 10.0  # a ramp takes time to cross
            assert all(0 <= d <= limit for d in delays), (row, col)
    fa = _table(md, "## False alarms")
    for row in fa[1:]:
        if row[0] in ("seed nominal", "ours nominal", "seed FM1", "ours FM1", "seed FM3", "ours FM3"):
            assert row[1] == "0", f"false accommodation in {row[0]}"


def test_no_accommodation_deviates_more_than_accommodated(demo):
    md = (demo / "out" / "report.md").read_text()
    rms = {r[0]: (float(r[1]), float(r[2])) for r in _table(md, "RMS % against the baseline over")[1:]}
    # seed Table 17: a failed BP moves power and emissions clearly ...
    assert rms["nox"][0] > 4.0 and rms["co"][0] > 50.0
    # ... seed Table 26: with accommodation they stay close (about 1 % in the seed)
    assert rms["power"][1] < 2.0 and rms["nox"][1] < 3.0
    for key in ("power", "nox", "co", "hc", "co2"):
        assert rms[key][1] < rms[key][0], key
    bs = {r[0]: r for r in _table(md, "## The engine without and with accommodation")[1:]}
    assert abs(float(bs["NOx proxy"][3])) > 5.0 > abs(float(bs["NOx proxy"][5]))


def test_estimators_and_thresholds_are_sensible(demo):
    md = (demo / "out" / "report.md").read_text()
    est = _table(md, "## Estimators")
    h = est[0]
    for row in est[1:]:
        for i, col in enumerate(h):
            if col.startswith("RMS %") and "paper" not in col:
                assert 0.5 < float(row[i]) < 20.0, (row, col)
    th = _table(md, "## Settings and thresholds")
    for row in th[1:]:
        nums = [float(x) for x in row if re.fullmatch(r"-?\d+(\.\d+)?", x)]
        assert all(v > 0 for v in nums)


@pytest.fixture(scope="module")
def second_run(demo):
    """A second quick run on the first one's cache, with the fleet section on: everything the
    first run made is taken from the cache, only the matrix and the fleet stage run."""
    out = demo / "out2"
    rc = main(["demo", "--quick", "--fleet", "--out", str(out), "--cache", str(demo / "cache")])
    assert rc == 0, "the demo's own checks failed"
    return out


def test_second_run_uses_the_cache(demo, second_run):
    md = (second_run / "report.md").read_text()
    stages = _table(md, "| stage |")
    cached = {r[0]: r[2] for r in stages[1:]}
    assert cached["data: training"] == "cached" and cached["model: ours"] == "cached"
    assert cached["sensitivity sweeps"] == "cached" and cached["model: peer"] == "cached"
    # the cached models reproduce the first run's numbers exactly
    first = (demo / "out" / "report.md").read_text()
    assert _table(first, "## Time to accommodate") == _table(md, "## Time to accommodate")
    def sensitivity(text: str) -> str:  # up to the next section (the second run adds one)
        a = text.index("## Sensitivity")
        return text[a:text.index("\n## ", a + 1)]

    assert sensitivity(first) == sensitivity(md)


def test_sensitivity_section_has_every_model_and_a_clean_nominal_run(demo):
    md = (demo / "out" / "report.md").read_text()
    rows = _table(md, "### steps and stuck-at, % of range")
    assert {r[0] for r in rows[1:]} == {"seed", "ours", "peer"}
    nominal = [r for r in rows[1:] if r[1] == "nominal run"]
    assert len(nominal) == 3 and all(r[3].startswith("0 false") for r in nominal)
    # ours catches every step of 1.5 × T_slow and more, on every sensor, each isolated right
    grid = md[md.index("### steps of 1.5"):]
    cells = _table(grid, "Per cell")
    assert cells[1:] and all(r[5].split("/")[0] == r[5].split("/")[1] for r in cells[1:])
    assert all(r[8].split("/")[0] == r[8].split("/")[1] for r in cells[1:])


def test_cycle_statistics_section(demo):
    """Seed Tables 14–16: three repeat runs each, COV small, sfdia in the loop inside the E178
    limits of the runs without it; Table 37: every failed run regressed, ours all within."""
    md = (demo / "out" / "report.md").read_text()
    without = _table(md, "### Without sfdia")
    assert sum(r[0].startswith("run ") for r in without) == 3
    cov = next(r for r in without if r[0] == "COV %")
    assert all(0.0 <= float(c) < 1.0 for c in cov[1:])  # the seed's are 0.01–1.5 %
    with_ = _table(md, "### With sfdia in the loop")
    inside = next(r for r in with_ if r[0].startswith("inside"))
    assert all(c == "yes, yes, yes" for c in inside[1:])
    t37 = _table(md, "### 40 CFR 1065.514 cycle validation")
    assert len(t37) > 12 and all(r[4] in ("yes", "**no**", "") for r in t37[1:])
    runs = _table(md, "Every failed run")
    names = {r[0]: r[-1] for r in runs[1:]}
    for name in ("BP step with accommodation", "ours FM1", "ours FM2", "ours FM3"):
        assert names[name] == "all met", (name, names[name])
    assert {"seed FM1", "peer FM3", "BP step without accommodation"} <= set(names)


def test_electrical_section(demo):
    """Seed §4.1: a BP step inside the voltage limits is seen by sfdia alone; an open CT by the
    EMS too, and with sfdia in the loop the EMS is fed the estimate (nothing out of range)."""
    md = (demo / "out" / "report.md").read_text()
    rows = {r[0]: r for r in _table(md, "## The electrical layer")[1:]}
    inside, inside_alone = (rows[f"BP step inside the voltage limits, {w}"]
                            for w in ("with sfdia", "EMS alone"))
    assert inside[2] == inside[3] == inside_alone[2] == "none"
    assert inside[4].startswith("after ") and float(inside[4].split()[1]) < 1.0
    assert float(inside_alone[5]) > 3 * float(inside[5])  # the engine moves without sfdia
    ct, ct_alone = (rows[f"CT open circuit (outside the limits), {w}"]
                    for w in ("with sfdia", "EMS alone"))
    assert ct[2] == "none" and ct[3] == "FMI 3 300–400 s"
    assert ct_alone[2] == "FMI 3 300–400 s (runs on 90)" and ct_alone[4] == "off"


def test_default_demo_has_no_fleet_section(demo):
    from sfdia.demo.report import FLEET_HEADING

    assert FLEET_HEADING not in (demo / "out" / "report.md").read_text()
    assert not (demo / "out" / "fleet.json").exists()


def test_fleet_section_matches_the_fleet_results(second_run):
    import json

    from sfdia.demo import DemoConfig
    from sfdia.demo.experiment import FLEET_STUDIES
    from sfdia.demo.report import FLEET_HEADING

    md = (second_run / "report.md").read_text()
    assert FLEET_HEADING in md
    assert f">{FLEET_HEADING.removeprefix('## ')}</h2>" in (second_run / "report.html").read_text()
    sec = md[md.index(FLEET_HEADING):]
    docs = json.loads((second_run / "fleet.json").read_text())
    assert list(docs) == list(FLEET_STUDIES)
    engines = DemoConfig.make(quick=True, fleet=True).fleet_populations()["evaluation"].engines
    totals = {r[0]: r for r in _table(sec, "Totals per model")[1:]}
    for label, doc in docs.items():
        s, runs = doc["summary"], doc["runs"]
        assert s["engines"] == engines and len(runs) == 3 * engines  # nominal, FM1, FM2
        # the document's summary is its runs' (FleetResult.summary over the same cases)
        nominal = [r for r in runs if r["mode"] == "nominal"]
        assert s["false_accommodations_nominal"] == sum(r["false_accommodations"] for r in nominal)
        row = totals[label]
        assert int(row[1]) == engines and int(row[2]) == len(runs)
        assert int(row[4]) == s["false_accommodations_nominal"]
        assert int(row[5]) == s["false_accommodations_fault_runs"]
        assert int(row[6]) == s["engines_with_false_accommodations"]
        assert float(row[7]) == pytest.approx(s["in_domain_min"], abs=0.006)
    delays = _table(sec, "Accommodation delays")
    assert len(delays) - 1 == len(docs) * 2 * 3  # studies × FM1/FM2 × BP/CT/FP
    for row in delays[1:]:
        d = docs[row[0]]["summary"]["delays"][row[1]][row[2]]
        for cell, v in ((row[3], d["median_s"]), (row[4], d["max_s"])):
            assert (cell == "—") if v is None else float(cell) == pytest.approx(v, abs=0.006)
        assert row[5] == f"{d['missed']} of {d['cases']}"
        assert row[8] == ("met" if d["missed"] == 0 and d["max_s"] <= float(row[7]) else "not met")
    served = next(k for k, (m, svc) in FLEET_STUDIES.items() if m == "fleet" and svc)
    per_engine = _table(sec, "Engine by engine")
    assert len(per_engine) - 1 == engines
    runs = docs[served]["runs"]
    for row in per_engine[1:]:
        fm1 = next(r for r in runs if r["engine"] == int(row[0]) and r["mode"] == "FM1")
        nom = next(r for r in runs if r["engine"] == int(row[0]) and r["mode"] == "nominal")
        start = (nom["start"] if nom.get("stop_s") is None
                 else f"warm ({nom['stop_s'] / 60:g} min stop)")
        assert row[1] == nom["variant"] and row[3] == start
        assert int(row[5].split()[0]) == nom["false_accommodations"]
        v = fm1["BP_accommodated_s"]
        assert (row[7] == "—") if v is None else float(row[7]) == pytest.approx(v, abs=0.006)
    assert (second_run / "figures" / "fleet_false_accommodations.png").stat().st_size > 5_000


def test_the_fleet_model_is_trained_on_every_kind_of_load_and_releases_latches(demo,
                                                                               second_run):
    from sfdia.demo.experiment import FLEET_CYCLES, FLEET_STOPS_S, FLEET_UNLATCH_S, DemoConfig
    from sfdia.io.formats import read_table
    from sfdia.training import load_model

    (path,) = (demo / "cache" / "models").glob("fleet-*")
    assert load_model(path).settings.unlatch_s == FLEET_UNLATCH_S
    for kind in ("training", "validation"):
        (data,) = (demo / "cache" / "data").glob(f"fleet-{kind}-*.parquet")
        runs = [p["meta"]["population_run"] for p in read_table(data).meta["parts"]]
        assert {r["cycle"] for r in runs} <= set(FLEET_CYCLES)
        assert len({r["cycle"] for r in runs}) >= 2  # a mix, not the training generator alone
    # warm restarts are starts of their own in the populations (the quick ones too)
    pops = DemoConfig.make(quick=True, fleet=True).fleet_populations()
    assert all(p.stops_s == FLEET_STOPS_S for p in pops.values())
    assert {r.start for r in pops["evaluation"].runs()} == {"hot", "cold", "warm"}

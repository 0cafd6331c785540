"""Parts of the demo report that need no demo run: the table of contents and its anchors, the
checks listed one by one, the engine figure's window, the command that reproduces a report."""

from __future__ import annotations

import numpy as np
import pytest

from sfdia.demo.experiment import DemoConfig, DemoResult, RunRecord, demo_checks, failed_checks
from sfdia.demo.report import (
    GLOSSARY,
    _checks_section,
    _to_html,
    _toc,
    engine_window,
    reproduce_command,
    slug,
)


def test_slug_follows_githubs_rule_and_numbers_repeats():
    assert slug("Time to accommodate (seed Tables 10–13, 18)") == \
        "time-to-accommodate-seed-tables-1013-18"
    assert slug("RMS % of the validated signal") == "rms--of-the-validated-signal"
    seen: dict[str, int] = {}
    assert [slug("Figures", seen), slug("Figures", seen), slug("Figures", seen)] == \
        ["figures", "figures-1", "figures-2"]


def test_toc_links_every_section_and_the_html_ids_match():
    body = ["## Checks of this run\n\ntext", "## Figures\n\n### Figures\n\nx", "## Figures"]
    toc = _toc(body)
    assert toc.splitlines()[2:] == ["- [Checks of this run](#checks-of-this-run)",
                                    "- [Figures](#figures)", "- [Figures](#figures-2)"]
    html = _to_html("# Title\n\n" + "\n\n".join(body), base=None)  # type: ignore[arg-type]
    for anchor in ("checks-of-this-run", "figures", "figures-1", "figures-2"):
        assert f'id="{anchor}"' in html
    html = _to_html(toc, base=None)  # type: ignore[arg-type]
    assert '<li><a href="#figures-2">Figures</a></li>' in html


def test_glossary_defines_the_symbols_the_report_uses():
    keys = " ".join(k for k, _ in GLOSSARY)
    for sym in ("G", "A", "V", "R", "T_fast", "T_slow", "H", "E1", "E2", "λ"):
        assert sym in keys.replace(",", " ").split(), sym
    assert all("|" not in k + v for k, v in GLOSSARY)  # a pipe would break the table


def _run(name: str, variant: str, mode: str, accommodated_s, fa: int = 0) -> RunRecord:
    faults = [{"sensor": "BP", "accommodated_s": accommodated_s}] if mode != "nominal" else []
    return RunRecord(name, variant, mode, None,
                     {"false_accommodations": [{"sensor": "CT"}] * fa, "faults": faults})


def _result(runs) -> DemoResult:
    return DemoResult(DemoConfig.make(quick=True, seed=7), [], {}, {}, {}, runs,
                      None)  # type: ignore[arg-type]


def test_checks_are_listed_one_by_one_with_their_figures():
    res = _result([_run("ours nominal", "ours", "nominal", None, fa=2),
                   _run("ours FM1", "ours", "FM1", 0.85),
                   _run("seed FM1", "seed", "FM1", None),
                   _run("peer FM1", "peer", "FM1", None)])  # peer: not checked
    checks = demo_checks(res)
    got = [(c.name, c.passed, c.figure) for c in checks]
    assert got == [
        ("ours nominal: no false accommodation on a fault-free run", False,
         "2 false accommodations"),
        ("ours FM1: the BP failure is accommodated", True, "after 0.85 s"),
        ("ours FM1: no false accommodation", True, "0 false accommodations"),
        ("seed FM1: the BP failure is accommodated", False, "never"),
        ("seed FM1: no false accommodation", True, "0 false accommodations"),
    ]
    assert failed_checks(res) == [
        "ours nominal: 2 false accommodation(s) on a fault-free run",
        "seed FM1: the BP failure was never accommodated"]
    md = _checks_section(res)
    assert "5 checks, **2 FAILED**" in md
    assert "| ✓ | ours FM1: the BP failure is accommodated | after 0.85 s |" in md
    assert "| ✗ FAILED | seed FM1: the BP failure is accommodated | never |" in md


def test_engine_window_is_the_most_loaded_stretch_after_the_onset():
    t = np.arange(0.0, 1000.0, 0.5)
    p = np.zeros_like(t)
    p[(t >= 600) & (t < 700)] = 100.0  # the load
    p[(t >= 50) & (t < 100)] = 500.0  # before the onset: never chosen
    a, b = engine_window(t, p, onset=200.0, length=180.0)
    assert b - a == pytest.approx(180.0)
    assert a <= 600.0 and b >= 700.0 - 1e-9 and a >= 170.0
    # a run shorter than the window: all of it from 30 s before the onset
    assert engine_window(t[:500], p[:500], onset=200.0) == (170.0, 249.5)


def test_reproduce_command_names_seed_and_mode():
    res = _result([])
    assert reproduce_command(res, "out/demo") == "sfdia demo --out out/demo --seed 7 --quick"


def test_engine_figure_is_drawn_on_the_loaded_window_with_the_baseline_on_top(tmp_path,
                                                                              monkeypatch):
    """Constructed runs: the figure is written, its x range is the most loaded window after the
    onset, and the baseline is the last (top) line of every panel, dashed."""
    from types import SimpleNamespace

    from sfdia.demo.report import _engine_figure
    from sfdia.io.table import Table

    t = np.arange(0.0, 1200.0, 1.0)
    power = np.where((t >= 800) & (t < 900), 150.0, 5.0)
    cols = {"BP": 100.0 + power, "torque_nm": 10 * power, "power_kw": power, "nox_gps": power / 50}
    base = Table.from_arrays(t, cols, {k: "-" for k in cols})
    V = np.column_stack([np.zeros_like(t), cols["BP"], np.zeros_like(t)])

    def run(mode, shift):
        tab = Table.from_arrays(t, {k: v + shift for k, v in cols.items()}, {k: "-" for k in cols})
        return RunRecord(mode, "ours", mode, "BP", {}, SimpleNamespace(t=t, V=V + shift), None,
                         tab)

    res = _result([run("BP-step", 1.0), run("BP-step-noacc", 30.0)])
    res.baseline = base
    captured = {}
    import matplotlib.figure

    orig = matplotlib.figure.Figure.savefig

    def keep(self, *a, **k):
        captured["fig"] = self
        return orig(self, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    path = _engine_figure(res, tmp_path / "engine.png")
    assert path is not None and path.stat().st_size > 10_000
    axes = captured["fig"].axes
    lo, hi = axes[0].get_xlim()
    a, b = engine_window(t, power, 200.0)
    assert a <= 800.0 and b >= 899.0 and lo <= a + 10 and hi >= b - 10
    for ax in axes:
        top = ax.get_lines()[-1]
        assert top.get_linestyle() == "--" and top.get_label().startswith("baseline")

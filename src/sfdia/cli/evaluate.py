"""``sfdia evaluate``: run a scenario and write its result file (and plots)."""

from __future__ import annotations

from pathlib import Path

import click
from rich.table import Table as RichTable

from sfdia.cli.common import check_not_input, check_output, console, progress_bar


def fault_table(result: dict) -> RichTable:
    tab = RichTable(title="Faults")
    for col in ("sensor", "mode", "start s", "learning stopped s", "accommodated s", "latched s",
                "episodes", "RMS % accommodated", "isolated (s)", "correct"):
        tab.add_column(col, justify="left" if col in ("sensor", "mode", "isolated (s)")
                       else "right")

    def f(v, fmt="{:.2f}"):
        return "—" if v is None else fmt.format(v)

    for fm in result["faults"]:
        tab.add_row(fm["sensor"], fm["mode"], f(fm["start_s"], "{:g}"), f(fm["learning_stopped_s"]),
                    f(fm["accommodated_s"]), f(fm["latched_s"]), str(len(fm["episodes"])),
                    f(fm["rms_pct_accommodated"]), isolation_text(fm.get("isolation")),
                    {True: "yes", False: "no"}.get(fm.get("isolated_correctly"), "—"))
    return tab


def isolation_text(iso: dict | None) -> str:
    """The sensors accommodated during a fault's window, with their first time after onset."""
    got = [(s, v) for s, v in (iso or {}).items() if v is not None]
    return ", ".join(f"{s} {v:.2f}" for s, v in sorted(got, key=lambda x: x[1])) if got else "none"


@click.command("evaluate")
@click.option("--model", "model_dir", required=True, type=click.Path(file_okay=False),
              help="Model directory (from sfdia train).")
@click.option("--scenario", "scenario_path", required=True, type=click.Path(dir_okay=False),
              help="Scenario TOML (docs/evaluation.md).")
@click.option("--json", "json_out", required=True, type=click.Path(dir_okay=False),
              help="Result file to write (sfdia-evaluation/1).")
@click.option("--plots", "plots_dir", default=None, type=click.Path(file_okay=False),
              help="Directory for PNG plots per monitored sensor.")
def command(model_dir, scenario_path, json_out, plots_dir) -> None:
    """Run SCENARIO through MODEL and score detection, isolation and accommodation."""
    from sfdia.evaluation.pipeline import evaluate
    from sfdia.evaluation.results import write_result
    from sfdia.evaluation.scenario import load_scenario
    from sfdia.training import load_model

    check_output(json_out, "--json")
    if plots_dir:
        check_output(plots_dir, "--plots", directory=True)
    model = load_model(model_dir)
    scn = load_scenario(scenario_path, names=model.config.names, ranges=model.ranges())
    inputs = [scenario_path, scn.file, Path(model_dir) / "manifest.json",
              Path(model_dir) / "networks.npz"]
    check_not_input(json_out, inputs, "--json")
    with progress_bar("scenario") as upd:
        run = evaluate(model, scn, model_path=model_dir, progress=upd)
    write_result(json_out, run.result)
    r = run.result
    for n in r.get("notes", []):
        console.print(f"  note: {n}", markup=False, highlight=False)
    console.print(fault_table(r))
    console.print(f"false accommodations: {len(r['false_accommodations'])} "
                  f"({r['nominal_hours']:.3f} nominal hours); false learning stops: "
                  f"{r['false_learning_stops']}")
    if r.get("commissioning"):
        from sfdia.cli.common import commissioning_lines

        for line in commissioning_lines(r["commissioning"]):
            console.print(line, markup=False, highlight=False, soft_wrap=True)
    if r.get("engine") and r["faults"]:
        e = r["engine"]
        console.print("engine vs. baseline: " + ", ".join(
            f"{k} {e[k + '_rms_pct']:.2f} %" for k in ("power", "nox", "co", "hc")
            if e.get(k + "_rms_pct") is not None) + f"  (RMS % over {e['phase']})")
    if plots_dir:
        from sfdia.evaluation.plots import write_plots

        paths = write_plots(run.trace, plots_dir, true_values=run.truth, faults=list(scn.faults),
                            units={s.name: s.unit for s in model.config.sensors})
        console.print(f"{len(paths)} plots written to {plots_dir}")
    console.print(f"result written to {json_out}")

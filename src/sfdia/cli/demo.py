"""``sfdia demo``: generate data, train, tune, run the seed's experiment matrix, write a report."""

from __future__ import annotations

import os
from pathlib import Path

import click
from rich.table import Table as RichTable

from sfdia.cli.common import check_output, console, err_console, quiet


def _default_cache() -> Path:
    base = os.environ.get("SFDIA_CACHE") or os.environ.get("XDG_CACHE_HOME")
    return Path(base) / "sfdia" if base else Path.home() / ".cache" / "sfdia"


@click.command("demo")
@click.option("--out", "out_dir", default="sfdia-demo", show_default=True,
              type=click.Path(file_okay=False), help="Directory for the report and figures.")
@click.option("--quick", is_flag=True, help="Smaller data and fewer search points (for tests).")
@click.option("--cache", "cache_dir", default=None, type=click.Path(file_okay=False),
              help="Cache of generated data and trained models (default: ~/.cache/sfdia).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of every random thing.")
@click.option("--fleet", is_flag=True,
              help="Add the section 'A fleet of engines the model never saw' (a fleet model "
                   "trained and calibrated on populations of engines, 20 engines × FM1/FM2 "
                   "closed loop; well beyond the default run's 5 minutes; with --quick: 3 "
                   "engines, short runs).")
def command(out_dir, quick, cache_dir, seed, fleet) -> None:
    """Reproduce the seed's experiment on the built-in engine and write report.md / report.html.

    Data, models and sweeps are cached; the closed-loop runs (the experiment matrix, and the
    repeat runs and 40 CFR 1065.514 regressions of the seed's cycle statistics) are made every
    time (docs/cycle-statistics.md). Exit status 1 when one of the report's checks fails."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from sfdia.demo import Demo, DemoConfig, failed_checks, summary_rows, write_report

    cfg = DemoConfig.make(quick, seed, fleet=fleet)
    cache = Path(cache_dir) if cache_dir else _default_cache()
    # both folders are checked before the long run, not when the report is written at its end
    check_output(out_dir, "--out", directory=True)
    check_output(cache, "--cache", directory=True)
    show = err_console.is_terminal and not quiet()
    prog = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                    TextColumn("{task.percentage:>3.0f}%"), TimeElapsedColumn(),
                    console=err_console, transient=True, disable=not show)
    tasks: dict[str, int] = {}

    def progress(stage: str, done: int, total: int) -> None:
        key = stage.split(":")[0]
        if key not in tasks:
            tasks[key] = prog.add_task(stage, total=total)
            if not show and not quiet():  # a log, not a terminal: one line per stage
                console.print(f"  {key} …")
        prog.update(tasks[key], completed=done, total=total, description=stage)

    if not show:
        console.print("sfdia demo: generating data, training, running the experiment matrix …")
    with prog:
        res = Demo(cfg, cache, progress).run()
    md, html_path = write_report(res, Path(out_dir))
    tab = RichTable(title="sfdia demo — time to accommodate (s) and RMS % during accommodation")
    for col in ("mode", "sensor", "seed paper s", "seed-style s", "ours s", "seed paper RMS %",
                "seed-style RMS %", "ours RMS %"):
        tab.add_column(col, justify="left" if col in ("mode", "sensor") else "right")

    def f(v):
        if v is None:
            return "—"
        if isinstance(v, list | tuple):
            return ", ".join(f(x) for x in v)
        return f"{v:.2f}"

    for r in summary_rows(res):
        tab.add_row(r["mode"], r["sensor"], f(r["seed_paper_s"]), f(r.get("seed_s")),
                    f(r.get("ours_s")), f(r["seed_paper_rms"]), f(r.get("seed_rms")),
                    f(r.get("ours_rms")))
    console.print(tab)
    for s in res.stages:
        console.print(f"  {s.name:<28} {s.seconds:7.1f} s {'(cached)' if s.cached else ''}")
    console.print(f"report: {md} and {html_path}  ({res.seconds:.1f} s in all)")
    problems = failed_checks(res)
    if problems:
        for p in problems:
            err_console.print(f"[red]check failed:[/] {p}")
        raise click.exceptions.Exit(1)

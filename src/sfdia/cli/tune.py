"""``sfdia tune``: calibrate a model's thresholds on fault-free validation data (seed §5.2)."""

from __future__ import annotations

import click
from rich.table import Table as RichTable

from sfdia.cli.common import console, parse_factors
from sfdia.cli.train import tune_summary_table


@click.command("tune")
@click.option("--model", "model_dir", required=True, type=click.Path(file_okay=False),
              help="Model directory (updated in place, atomically).")
@click.option("--val", "val", multiple=True, required=True, type=click.Path(dir_okay=False),
              help="Fault-free validation data; repeatable.")
@click.option("--method", type=click.Choice(["ours", "seed", "robust"]), default="ours", show_default=True,
              help="seed: T = factor·max|fast|; ours: each filter's own peak with an extreme-value "
              "floor; robust: as ours, per recording after its warm-up, hygiene-masked, "
              "persistence-aware (real logs).")
@click.option("--fast-factor", type=float, default=None, help="Factor on max|fast| for T_fast.")
@click.option("--slow-factor", default=None,
              help="Factor for T_slow: one number or per sensor, e.g. BP=1.2,CT=1.15,FP=1.15.")
@click.option("--target-hours", type=float, default=None,
              help="ours: raise thresholds to the level a Gumbel fit expects once in this many "
                   "nominal hours (extreme-value floor; off by default).")
def command(model_dir, val, method, fast_factor, slow_factor, target_hours) -> None:
    """Calibrate T_fast and T_slow of MODEL and print the seed's Table 35 for it."""
    from sfdia.io.load import load_many
    from sfdia.training import load_model, save_model, tune

    model = load_model(model_dir)
    va = load_many(list(val), model.config, model.rate_hz)
    mask = None
    if method == "robust":
        from sfdia.training.robust import hygiene_mask

        mask = hygiene_mask(list(val), model.config, model.rate_hz)
    res = tune(model, va, method=method, fast_factor=fast_factor,
               slow_factor=parse_factors(slow_factor), target_hours=target_hours, mask=mask)
    model.thresholds = res.thresholds
    save_model(model, model_dir)
    console.print(tune_summary_table(res.rows, method))
    console.print(tradeoff_table(res.tradeoff))
    console.print(f"thresholds written to {model_dir}")


def tradeoff_table(rows: list[dict]) -> RichTable:
    """False alarms against detection delay (seed rec. c): T_slow for a range of factors on each
    filter's nominal peak, and the accommodation delay it predicts for a step of H."""
    tab = RichTable(title="Trade-off: T_slow and predicted delay for a step of H = 50 % of range "
                          "(larger factor: fewer false alarms, slower detection)")
    factors = sorted({r["factor"] for r in rows})
    tab.add_column("sensor")
    tab.add_column("base")
    for f in factors:
        tab.add_column(f"×{f:g}", justify="right")
    by: dict[tuple[str, str], dict[float, dict]] = {}
    for r in rows:
        by.setdefault((r["sensor"], r["base"]), {})[r["factor"]] = r
    for (sensor, base), cells in by.items():
        tab.add_row(sensor, base, *(
            f"{cells[f]['T_slow']:.3g} / {cells[f]['predicted_step_delay_s']:.1f} s"
            if cells[f]["predicted_step_delay_s"] != float("inf") else f"{cells[f]['T_slow']:.3g} / never"
            for f in factors))
    return tab

"""``sfdia tune``: calibrate a model's thresholds on fault-free validation data (seed §5.2)."""

from __future__ import annotations

import math

import click
from rich.table import Table as RichTable

from sfdia.cli.common import (
    PathOrURL,
    check_output,
    check_remote_inputs,
    console,
    expand_locations,
    parse_factors,
    storage_option,
    use_storage_options,
)
from sfdia.cli.train import guard_table, starts_note, tune_summary_table, warn_detectability
from sfdia.errors import ConfigError


@click.command("tune")
@click.option("--model", "model_dir", required=True, type=PathOrURL(file_okay=False),
              metavar="DIR|URL",
              help="Model directory (updated in place, atomically), or its URL (rewritten there: "
                   "the manifest uploaded whole, one object).")
@click.option("--val", "val", multiple=True, required=True, type=PathOrURL(dir_okay=False),
              help="Fault-free validation data; repeatable. A URL too (a quoted glob expanded "
                   "by fsspec), fetched to a local temporary copy.")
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
@click.option("--schedule-bins", default=None,
              help="robust: T_slow per bin of the estimate's activity (operating-condition-"
                   "dependent thresholds): one number of bins for every sensor or per sensor, "
                   "e.g. INTAKE_MANIFOLD_PRESSURE=4 (0 or 1: one constant T_slow; default).")
@click.option("--adapted", is_flag=True, default=False,
              help="ours, validation data of many engines (one file, or a population, each "
                   "recording an engine): calibrate for a scheme adapted to its engine and set "
                   "each sensor's track_guard (guarded tracking, docs/fleet-training.md).")
@click.option("--stuck-check/--no-stuck-check", default=True, show_default=True,
              help="ours, robust: also calibrate each sensor's stuck-at check (a reading that "
                   "does not change while its estimate moves; docs/scheme.md) on the "
                   "validation data's flat stretches.")
@click.option("--regime", default=None, metavar="FEATURE=EDGE",
              help="ours: T_slow of the regime at or above EDGE of a trusted feature (e.g. "
                   "OT@lp60s=75: the warm engine) calibrated on its own samples; below it (a "
                   "warm-up) the whole data's threshold (docs/scheme.md, regime thresholds).")
@click.option("--regime-dwell", "regime_dwell", type=float, default=0.0, show_default=True,
              metavar="SECONDS",
              help="with --regime: the upper regime counts only once FEATURE has stayed at or "
                   "above EDGE this long since it got there or the run started (e.g. 300: a "
                   "warm restart is calibrated with the warm-up).")
@click.option("--jump", "jumps", multiple=True, metavar="SENSOR=FILTER:SECONDS",
              help="ours: a jump test for SENSOR (repeatable; e.g. CT=fast:30): an episode also "
                   "starts when its fast or slow residual moves by more than T_jump from its "
                   "own SECONDS low-pass, calibrated on the same data (docs/scheme.md).")
@click.option("--jump-factor", type=float, default=None,
              help="with --jump: the factor on the jump's nominal peak (default: the slow "
                   "factor).")
@storage_option
def command(model_dir, val, method, fast_factor, slow_factor, target_hours,
            schedule_bins, adapted, stuck_check, regime, regime_dwell, jumps, jump_factor,
            storage_items) -> None:
    """Calibrate T_fast and T_slow of MODEL and print the seed's Table 35 for it.

    A sensor the thresholds leave blind (T_slow at or above H, 50 % of its validation range:
    predicted step delay "never"; or above 25 % of it) gets a warning line naming it, also
    noted in the manifest (thresholds.details.detectability).

    MODEL and --val may be fsspec URLs (s3://, gs://, az://, file://; docs/fleet.md).

    \f
    Long on purpose: a click command, one parameter per option (click's convention), passed on
    to :func:`_tune`."""
    from sfdia.io import remote

    use_storage_options(storage_items)
    val, model_dir = expand_locations(val), remote.location(model_dir)
    check_remote_inputs(val)
    with remote.shared_copies():  # a remote file is fetched once (robust reads it twice)
        _tune(model_dir, val, method, fast_factor, slow_factor, target_hours, schedule_bins,
              adapted, stuck_check, parse_regime(regime), regime_dwell, parse_jumps(jumps),
              jump_factor)


def _tune(model_dir, val, method, fast_factor, slow_factor, target_hours, schedule_bins,
          adapted, stuck_check, regime=None, regime_dwell=0.0, jump=None,
          jump_factor=None) -> None:
    """``sfdia tune`` once its files are locations (local paths or URLs).

    Long on purpose: one parameter per option of the command, each checked here with an error
    naming its option before the model or the data are read."""
    from sfdia.io.load import load_many
    from sfdia.io.remote import is_url
    from sfdia.training import load_model, save_model, tune

    slow = parse_factors(slow_factor, "--slow-factor")
    bins = parse_bins(schedule_bins)
    _check_factor("--fast-factor", fast_factor)
    for name, v in (slow.items() if isinstance(slow, dict) else [("", slow)]):
        _check_factor(f"--slow-factor {name}" if name else "--slow-factor", v)
    if regime_dwell and regime is None:
        raise ConfigError("--regime-dwell: needs --regime FEATURE=EDGE (the regime it delays)")
    if not (math.isfinite(regime_dwell) and regime_dwell >= 0):
        raise ConfigError(f"--regime-dwell: expected a number of seconds >= 0, got "
                          f"{regime_dwell:g}")
    if jump and method != "ours":
        raise ConfigError("--jump: the jump test is calibrated by --method ours")
    if jump_factor is not None and not jump:
        raise ConfigError("--jump-factor: needs --jump SENSOR=FILTER:SECONDS (the test it scales)")
    _check_factor("--jump-factor", jump_factor)
    if target_hours is not None:
        if not (math.isfinite(target_hours) and target_hours > 0):
            raise ConfigError(f"--target-hours: expected a positive number of hours, got "
                              f"{target_hours:g}")
        if method == "seed":
            raise ConfigError("--target-hours: the seed method has no extreme-value floor; use it "
                              "with --method ours or robust")
    model = load_model(model_dir)
    if is_url(model_dir):  # a model at a URL is rewritten there: can it be, at all?
        check_output(model_dir, "--model", directory=True)
    # (--schedule-bins names are checked by the robust method itself)
    unknown = sorted(set(slow) - set(model.monitored)) if isinstance(slow, dict) else []
    if unknown:
        raise ConfigError(f"--slow-factor: {unknown[0]} is not a monitored sensor of the model; "
                          f"monitored: {', '.join(model.monitored)}")
    unknown = sorted(set(jump or {}) - set(model.monitored))
    if unknown:
        raise ConfigError(f"--jump: {unknown[0]} is not a monitored sensor of the model; "
                          f"monitored: {', '.join(model.monitored)}")
    va = load_many(list(val), model.config, model.rate_hz)
    mask = None
    if method == "robust":
        from sfdia.training.robust import hygiene_mask

        mask = hygiene_mask(list(val), model.config, model.rate_hz)
    res = tune(model, va, method=method, fast_factor=fast_factor, slow_factor=slow,
               target_hours=target_hours, mask=mask, schedule_bins=bins, adapted=adapted,
               stuck=stuck_check, regime=regime, regime_dwell_s=regime_dwell, jump=jump,
               jump_factor=jump_factor)
    model.thresholds = res.thresholds
    if adapted:
        model.settings = res.guarded_settings(model.settings)
        console.print(guard_table(res.rows))
    console.print(tune_summary_table(res.rows, method))
    starts_note(model.thresholds)
    found = warn_detectability(model.thresholds, res.rows, res.tradeoff)
    save_model(model, model_dir)
    if res.thresholds.schedule and not res.thresholds.schedule_on:
        console.print(schedule_table(res.rows))
    if regime is not None:
        console.print(regime_table(res.rows, regime, regime_dwell))
    if res.tradeoff:
        console.print(tradeoff_table(res.tradeoff))
    for name, (filt, tau, tj) in res.thresholds.jump.items():
        unit = model.config[name].unit
        console.print(f"jump test {name}: the {filt} residual {tj:.3g} {unit} from its {tau:g}-s "
                      f"low-pass", markup=False, highlight=False)
    for name, (dur, move) in res.thresholds.stuck.items():
        unit = model.config[name].unit
        console.print(f"stuck-at check {name}: unchanged for {dur:g} s while the estimate moves "
                      f"{move:.3g} {unit}", markup=False, highlight=False)
    console.print(f"thresholds written to {model_dir}"
                  + (f" (with {len(found)} detectability warning(s), noted in the manifest)"
                     if found else ""))


def _check_factor(option: str, v: float | None) -> None:
    """A threshold factor is a finite number > 0 (a threshold of 0 or below flags everything)."""
    if v is not None and not (math.isfinite(v) and v > 0):
        raise ConfigError(f"{option}: expected a factor > 0 (e.g. 1.25), got {v:g}")


def parse_bins(text: str | None) -> int | dict[str, int]:
    """``4`` or ``MAP=4,CT=2`` for ``--schedule-bins`` (None: 0, no schedule)."""
    f = parse_factors(text, "--schedule-bins")
    if f is None:
        return 0
    vals = f.values() if isinstance(f, dict) else [f]
    if any(not math.isfinite(v) or v != int(v) for v in vals):
        raise ConfigError(f"--schedule-bins {text!r}: expected whole numbers of bins")
    return {k: int(v) for k, v in f.items()} if isinstance(f, dict) else int(f)


def parse_regime(text: str | None) -> tuple[str, float] | None:
    """``OT@lp60s=75`` for ``--regime`` (None: no regime thresholds)."""
    if text is None:
        return None
    name, sep, edge = str(text).rpartition("=")
    try:
        value = float(edge)
    except ValueError:
        value = math.nan
    if not sep or not name.strip() or not math.isfinite(value):
        raise ConfigError(f"--regime {text!r}: expected FEATURE=EDGE, a trusted feature of the "
                          f"model and a finite level of it (e.g. OT@lp60s=75)")
    return name.strip(), value


def parse_jumps(items: tuple[str, ...] | list[str]) -> dict[str, tuple[str, float]] | None:
    """``CT=fast:30`` (repeatable) for ``--jump``: {sensor: (filter, seconds)}; None: none."""
    from sfdia.scheme.model import JUMP_FILTERS

    out: dict[str, tuple[str, float]] = {}
    for text in items:
        name, sep, spec = str(text).partition("=")
        filt, colon, secs = spec.partition(":")
        try:
            tau = float(secs)
        except ValueError:
            tau = math.nan
        if (not sep or not colon or not name.strip() or filt.strip() not in JUMP_FILTERS
                or not (math.isfinite(tau) and tau > 0)):
            raise ConfigError(f"--jump {text!r}: expected SENSOR=FILTER:SECONDS, a monitored "
                              f"sensor, {' or '.join(JUMP_FILTERS)} and a time constant > 0 s "
                              f"(e.g. CT=fast:30)")
        if name.strip() in out:
            raise ConfigError(f"--jump: {name.strip()} given twice")
        out[name.strip()] = (filt.strip(), tau)
    return out or None


def regime_table(rows: list[dict], regime: tuple[str, float],
                 dwell_s: float = 0.0) -> RichTable:
    """T_slow below and at or above the regime edge (``tune --regime``), per sensor."""
    feat, edge = regime
    held = f", held {dwell_s:g} s" if dwell_s else ""
    tab = RichTable(title=f"T_slow by regime of {feat} (edge {edge:g}{held}; scheduled where "
                          f"the upper regime needs at least 5 % less)")
    for c in ("sensor", "regime", "share", "recordings", "max |slow|", "Gumbel", "T_slow",
              "scheduled"):
        tab.add_column(c, justify="left" if c in ("sensor", "regime") else "right")
    for r in rows:
        reg = r.get("regime") or []
        for b, label in zip(reg, (f"< {edge:g}", f"≥ {edge:g}"), strict=False):
            tab.add_row(r["sensor"], label, f"{100 * b['share']:.0f} %",
                        str(b.get("recordings", "?")), f"{b['max_slow']:.3g}",
                        f"{b['gumbel_slow']:.3g}", f"{b['T_slow']:.3g}",
                        "yes" if "T_slow_constant" in r else "no")
    return tab


def schedule_table(rows: list[dict]) -> RichTable:
    """T_slow per activity bin of each scheduled sensor (``tune --schedule-bins``)."""
    tab = RichTable(title="T_slow per activity bin (act: low-passed rate of change of the "
                          "residual-bank estimate, per second)")
    for c in ("sensor", "act from", "act to", "share", "max persistent", "Gumbel", "T_slow"):
        tab.add_column(c, justify="left" if c == "sensor" else "right")
    for r in rows:
        for b in r.get("schedule", []):
            tab.add_row(r["sensor"], f"{b['act_from']:.3g}", f"{b['act_to']:.3g}",
                        f"{100 * b['share']:.0f} %", f"{b['max_slow_persistent']:.3g}",
                        f"{b['gumbel_slow']:.3g}", f"{b['T_slow']:.3g}")
    return tab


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

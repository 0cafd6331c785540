"""``sfdia train``: fit both estimator banks on fault-free data, tune thresholds, save a model."""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import click
from rich.table import Table as RichTable

from sfdia.cli.common import (
    PathOrURL,
    check_not_input,
    check_output,
    check_rate,
    check_remote_inputs,
    config_option,
    console,
    expand_locations,
    parse_floats,
    progress_bar,
    storage_option,
    use_storage_options,
)
from sfdia.errors import ConfigError, DataError
from sfdia.io.remote import location


def parse_settings(items: tuple[str, ...]) -> dict:
    """``("omega_slow=0.1", "persist_s@COOLANT_TEMPERATURE=2")`` -> a dict of scheme settings
    (numbers, true/false, inf or text); ``KEY@SENSOR`` sets KEY for one monitored sensor only
    (``sensors`` of :class:`SchemeSettings`). Unknown keys are refused by
    :meth:`SchemeSettings.from_dict`."""
    out: dict = {}
    for item in items:
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, e.g. omega_slow=0.1")
        key, at, sensor = key.strip().partition("@")
        if at and not (key.strip() and sensor.strip()):
            raise ConfigError(f"--set {item!r}: expected KEY@SENSOR=VALUE, e.g. "
                              "persist_s@COOLANT_TEMPERATURE=2")
        v = text.strip()
        val: object
        if v.lower() in ("true", "false"):
            val = v.lower() == "true"
        elif v == "inf":
            val = "inf"
        else:
            try:
                val = int(v)
            except ValueError:
                try:
                    val = float(v)
                except ValueError:
                    val = v
        if at:
            out.setdefault("sensors", {}).setdefault(sensor.strip(), {})[key.strip()] = val
        else:
            out[key.strip()] = val
    return out


def train_summary_table(rows: list[dict]) -> RichTable:
    tab = RichTable(title="Estimators (validation RMS % of range, seed eq. 26; detection peak "
                          "max(|slow|, 0.75·|fast|) where the residual bank is chosen by it)")
    for col in ("bank", "sensor", "family", "inputs", "E1", "E2", "λ", "ridge", "neurons",
                "RMS % val", "linear only", "RMS % train", "peak val"):
        tab.add_column(col, justify="right" if col not in ("bank", "sensor", "family") else "left")
    for r in rows:
        fam = r.get("family", "emran")
        em = "emran" in fam  # E1, E2 belong to a sequentially fitted RBF part, λ to any
        peak = r.get("peak_val")
        tab.add_row(r["bank"], r["sensor"], fam, str(r["inputs"]),
                    f"{r['E1']:g}" if em else "—", f"{r['E2']:g}" if em else "—",
                    f"{r['lambda']:g}" if em or "rbf" in fam else "—", f"{r.get('ridge', 0):g}",
                    str(r["neurons"]), f"{r['rms_pct_val']:.2f}",
                    f"{r['rms_pct_val_linear']:.2f}", f"{r['rms_pct_train']:.2f}",
                    "—" if peak is None or not math.isfinite(peak) else f"{peak:.3g}")
    return tab


#: a step fault of this share of a sensor's validation range (%) should be caught; a T_slow at
#: or above it leaves such a step undetected for ever (warned, not refused)
WEAK_STEP_PCT = 25.0


def detectability(rows: list[dict], trade: list[dict] | None = None) -> list[dict]:
    """The monitored sensors the calibrated thresholds leave (nearly) blind, from the tune rows.

    A step of height h on sensor i drives its slow residual towards h, so a step is caught only
    if h > T_slow: T_slow is the smallest step the scheme can ever accommodate. A sensor is
    ``undetectable`` when T_slow ≥ H (the tune's reference step, 50 % of its validation range;
    its predicted step delay is infinite) and ``weak`` when T_slow ≥ :data:`WEAK_STEP_PCT` % of
    its range. ``trade`` (the trade-off rows): whether even the nominal residual peak itself
    (factor 1) is beyond H, i.e. the estimator, not the factor, is the cause. Each entry:
    sensor, level, T_slow, H, min_step_pct (T_slow as % of the validation range), message.
    """
    out = []
    for r in rows:
        T, H = float(r["T_slow"]), float(r["H"])
        span = float(r["val_max"]) - float(r["val_min"])
        if not (math.isfinite(H) and math.isfinite(span) and span > 0 and H > 0):
            continue
        pct = 100.0 * T / span
        if T >= H or not math.isfinite(r.get("predicted_step_delay_s", 0.0)):
            level = "undetectable"
        elif pct >= WEAK_STEP_PCT:
            level = "weak"
        else:
            continue
        mine = [t for t in trade or [] if t["sensor"] == r["sensor"]]
        never_all = bool(mine) and all(not math.isfinite(t["predicted_step_delay_s"])
                                       for t in mine)
        u = r.get("unit", "")
        msg = (f"{r['sensor']} cannot be detected at these thresholds: T_slow = {T:.4g} {u} ≥ "
               f"H = {H:.4g} {u}, so no step up to {100 * H / span:.0f} % of its validation range "
               "is ever accommodated" if level == "undetectable" else
               f"{r['sensor']} is hardly detectable at these thresholds: only a step above "
               f"T_slow = {T:.4g} {u} ({pct:.0f} % of its validation range) is ever "
               "accommodated")
        msg += ("; even at the nominal residual peak itself (factor 1) the predicted delay is "
                "'never': the estimator is too poor for this sensor (more or better inputs, "
                "or do not monitor it)" if never_all else
                "; lower the slow factor (see the trade-off of `sfdia tune`) or improve its "
                "estimator")
        out.append({"sensor": r["sensor"], "level": level, "T_slow": T, "H": H,
                    "min_step_pct": pct, "message": msg})
    return out


#: fewer recordings of one kind of start than this: the calibration says its thresholds for
#: the minutes after such a start rest on them
FEW_STARTS = 3


def starts_note(thresholds) -> None:
    """One line: how many recordings the calibration replayed and, where the data say (the
    built-in engine's populations), how many started hot, cold or warm; a note for a kind of
    start held by fewer than :data:`FEW_STARTS` recordings."""
    d = thresholds.details
    n, starts = d.get("recordings"), d.get("starts") or {}
    if not n:
        return
    kinds = {"warm": "warm restart", "hot": "hot start", "cold": "cold start"}
    told = ", ".join(f"{c} {kinds.get(k, k)}{'s' if c != 1 else ''}"
                     for k, c in sorted(starts.items(), key=lambda kv: -kv[1]))
    console.print(f"calibrated on {n} recording{'s' if n != 1 else ''}"
                  + (f": {told}" if told else ""), markup=False, highlight=False)
    for k, c in sorted(starts.items()):
        if c < FEW_STARTS:
            console.print(f"note: only {c} {kinds.get(k, k)}{'s' if c != 1 else ''} in the "
                          f"validation data: the thresholds of the minutes after one rest on "
                          f"{'them' if c != 1 else 'it'} (docs/fleet-training.md)",
                          markup=False, highlight=False)


def warn_detectability(thresholds, rows: list[dict], trade: list[dict] | None = None
                       ) -> list[dict]:
    """Print one warning line per sensor :func:`detectability` finds and note them in the
    thresholds' details (the model manifest: ``thresholds.details.detectability``)."""
    found = detectability(rows, trade)
    thresholds.details["detectability"] = found
    for d in found:
        console.print(f"warning: {d['message']}", markup=False, highlight=False, soft_wrap=True,
                      style="bold yellow")
    return found


def guard_table(rows: list[dict]) -> RichTable:
    """Adapted calibration: the thresholds for the adapted scheme, those the fleet-blind one
    would need, and the guard (their ratio) each sensor's tracking starts from."""
    tab = RichTable(title="Guarded tracking: thresholds adapted to the engine, unadapted, and the "
                          "guard (thresholds × guard until the correction settles)")
    for c in ("sensor", "T_fast", "T_slow", "T_fast unadapted", "T_slow unadapted", "guard"):
        tab.add_column(c, justify="left" if c == "sensor" else "right")
    for r in rows:
        tab.add_row(r["sensor"], f"{r['T_fast']:.3g}", f"{r['T_slow']:.3g}",
                    f"{r['T_fast_unadapted']:.3g}", f"{r['T_slow_unadapted']:.3g}",
                    f"{r['guard']:.2f}")
    return tab


def tune_summary_table(rows: list[dict], method: str) -> RichTable:
    tab = RichTable(title=f"Thresholds ({method} calibration, seed Table 35)")
    for col in ("sensor", "val max", "val min", "H", "max |fast|", "max |slow|", "factor fast",
                "factor slow", "T_fast", "T_slow", "step delay (pred.)"):
        tab.add_column(col, justify="right" if col != "sensor" else "left")
    for r in rows:
        u = r["unit"]
        tab.add_row(r["sensor"], f"{r['val_max']:.2f} {u}", f"{r['val_min']:.2f}", f"{r['H']:.3f}",
                    f"{r['max_fast']:.3f}", f"{r['max_slow']:.3f}", f"{r['factor_fast']:g}",
                    f"{r['factor_slow']:g}", f"{r['T_fast']:.3f}", f"{r['T_slow']:.3f}",
                    f"{r['predicted_step_delay_s']:.2f} s")
    return tab


@click.command("train")
@click.argument("data", nargs=-1, required=True, type=PathOrURL(dir_okay=False))
@click.option("--val", "val", multiple=True, required=True, type=PathOrURL(dir_okay=False),
              help="Fault-free validation data (model selection and threshold tuning); "
                   "repeatable. A URL too, as DATA.")
@click.option("--out", "out", required=True, type=PathOrURL(file_okay=False),
              metavar="DIR|URL",
              help="Model directory, or its URL (written locally, then its two files uploaded "
                   "whole, the manifest last).")
@config_option
@click.option("--rate-hz", type=float, default=None, help="Sample rate of the scheme (default: the data's).")
@click.option("--feature", "features", multiple=True,
              help="History input: a low-pass copy of a sensor, e.g. RPM@lp30s (repeatable).")
@click.option("--feature-search/--no-feature-search", default=True, show_default=True,
              help="With --feature: each network also tries its inputs without history features "
                   "and keeps the better on validation.")
@click.option("--grid", type=click.Choice(["full", "quick"]), default="full", show_default=True,
              help="Hyper-parameter grid over E1, E2, λ (seed Table 2 ranges).")
@click.option("--E1", "e1", default=None, help="Comma-separated E1 values (overrides the grid).")
@click.option("--E2", "e2", default=None, help="Comma-separated E2 values.")
@click.option("--lambda", "lam", default=None, help="Comma-separated overlap factors λ.")
@click.option("--E2-min", "e2_min", type=float, default=None,
              help="Let E2 decay with training time, as the reference EMRAN code does: E2(t) = "
                   "max(E2·γᵗ, E2-min), t in seconds, each --E2 value the start (≥ E2-min). "
                   "Default: a constant E2, the seed's one value per model.")
@click.option("--E2-gamma", "e2_gamma", type=float, default=None,
              help="With --E2-min: the decay γ of E2 per second, 0 < γ ≤ 1 (default 0.999, "
                   "the reference's).")
@click.option("--n-max", type=int, default=200, show_default=True, help="Maximum neurons per network.")
@click.option("--passes", type=int, default=1, show_default=True, help="EMRAN passes over the data.")
@click.option("--jobs", type=int, default=None,
              help="Parallel fits: threads of this process (default: all cores).")
@click.option("--workers", type=int, default=None, metavar="N",
              help="Run the search's candidate fits on a local Dask cluster of N worker "
                   "processes instead of threads (docs/fleet.md); the same model.")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run the search's candidate fits on a running Dask cluster (tcp://HOST:8786; "
                   "default $DASK_SCHEDULER_ADDRESS when set and neither --workers nor --jobs "
                   "is given; docs/fleet.md); the same model.")
@click.option("--logic", type=click.Choice(["unified", "seed-latch", "seed-intermittent"]),
              default="unified", show_default=True, help="Decision logic stored with the model.")
@click.option("--tune/--no-tune", default=True, show_default=True,
              help="Calibrate thresholds on the validation data right away.")
@click.option("--tune-method", type=click.Choice(["ours", "seed", "robust"]), default="ours",
              show_default=True, help="Calibration used with --tune (see `sfdia tune --help`).")
@click.option("--scale-on", type=click.Choice(["train", "train+val"]), default="train",
              show_default=True,
              help="Data the input scaling and the training domain (domain_margin) are taken "
                   "over: the training files, or the training and validation files.")
@click.option("--adapted", is_flag=True, default=False,
              help="With --tune (ours): validation data of many engines; calibrate for the "
                   "scheme adapted to its engine, with guarded tracking (see `sfdia tune --help`, "
                   "docs/fleet-training.md); with --select detection the search judges each "
                   "validation file's residual after its own affine correction too.")
@click.option("--own-history", type=click.Choice(["none", "residual", "both"]), default=None,
              help="Give each monitored sensor's residual (or both) estimators its own history "
                   "features (--feature on that sensor); never its current value. Default: none "
                   "(residual with --warmup-inputs).")
@click.option("--hygiene", is_flag=True, default=False,
              help="Train only on the samples the hygiene check keeps (engine off, engine "
                   "start, stale rows, glitches, gaps excluded; docs/data.md).")
@click.option("--warmup-inputs", is_flag=True, default=False,
              help="Cold-start data: every sensor that warms up in the training data (a "
                   "temperature rising by more than 20 % of its range early in a recording) gets "
                   "history inputs SENSOR@lp10s and SENSOR@lp60s, and a warming monitored sensor's "
                   "residual estimator its own history (--own-history residual), so the warm-up "
                   "is predictable (docs/scheme.md, Cold starts). With --own-history none only the "
                   "trusted sensors' warm-ups become inputs: a drift of the monitored sensor stays "
                   "visible (docs/fleet-training.md).")
@click.option("--set", "sets", multiple=True, metavar="KEY[@SENSOR]=VALUE",
              help="Scheme setting stored with the model, e.g. omega_slow=0.1, or for one "
                   "monitored sensor, e.g. persist_s@COOLANT_TEMPERATURE=2 (repeatable).")
@click.option("--family", "families", default="emran", show_default=True,
              help="Comma-separated estimator families each network may take: emran (the "
                   "seed's ADALINE + EMRAN), ridge, poly2 (quadratic ridge), poly2+emran, poly2+rbf "
                   "(quadratic + an RBF network fitted in one batch).")
@click.option("--select", type=click.Choice(["rms", "detection"]), default="rms",
              show_default=True,
              help="How each network is chosen: lowest validation RMS %, or (detection) the "
                   "residual bank by its lowest nominal detection peak (docs/scheme.md).")
@click.option("--pairs", is_flag=True, default=False,
              help="Every sensor monitored (a configuration without trusted sensors): also fit "
                   "a residual set excluding each pair of sensors, so that two failures at once "
                   "can be isolated (m·(m−1)/2 more sets; docs/scheme.md).")
@click.option("--cross-fit", "cross_fit", type=int, default=None, metavar="K",
              help="Calibrate the thresholds on every log out of fold (cross-fitting): the DATA "
                   "and --val logs dealt into K groups, K inner models each trained and selected "
                   "without one group, and each log replayed by the inner model that never saw "
                   "it; thresholds that hold on the next trip or vehicle as on these. Costs K "
                   "more trainings (docs/fleet-training.md).")
@click.option("--cross-fit-by", type=click.Choice(["file", "folder"]), default="file",
              show_default=True,
              help="What --cross-fit deals into groups: each log file, or each folder of logs "
                   "(one vehicle or engine per folder: thresholds for the next vehicle).")
@storage_option
def command(data, val, out, storage_items, **options) -> None:
    """Fit the residual and approximation banks on fault-free DATA files.

    DATA and --val files may be fsspec URLs (s3://bucket/logs/*.parquet quoted: the glob is
    expanded by fsspec; gs://, az://, file://; s3fs / gcsfs / adlfs from
    pip install "sfdia[cloud]"): each is fetched once to a local temporary copy, deleted when
    the command ends; the manifest records the URLs. --out may be a URL (docs/fleet.md).

    With --tune, a sensor the thresholds leave blind gets a warning line naming it (see
    `sfdia tune --help`), also noted in the manifest.

    A configuration with every sensor monitored (no role = "trusted", e.g. --config hdde9_all)
    is trained as the generalised scheme: residual set k estimates every other sensor without
    sensor k, a signature table names the failed sensor (docs/scheme.md, "Every sensor
    monitored"). Its estimators are ridge or poly2 (default poly2), thresholds by the ours rule.

    \f"""
    from sfdia.io import remote

    use_storage_options(storage_items)
    data, val, out = expand_locations(data), expand_locations(val), location(out)
    with remote.shared_copies():  # a remote log is fetched once, however often it is read
        _train(data, val, out, **options)


def _train(data, val, out, config_name, rate_hz, features, feature_search, grid, e1, e2, lam,
           e2_min, e2_gamma, n_max, passes, jobs, workers, scheduler, logic, tune, tune_method,
           scale_on, adapted, own_history, hygiene, warmup_inputs, sets, families, select, pairs,
           cross_fit, cross_fit_by) -> None:
    """``sfdia train`` once its files are locations (local paths or URLs).

    Long on purpose: the options of the click command, one parameter per option, each checked
    and turned into the library's arguments here."""
    if adapted and not (tune and tune_method == "ours"):
        raise ConfigError("--adapted calibrates with --tune --tune-method ours (the default); "
                          "it cannot be combined with --no-tune or another method")
    if cross_fit is not None and not (tune and tune_method in ("ours", "robust")):
        raise ConfigError("--cross-fit calibrates the thresholds: it needs --tune with "
                          "--tune-method ours (the default) or robust")
    from sfdia.io.load import load_many
    from sfdia.scheme import SchemeSettings
    from sfdia.signals import load_config
    from sfdia.training import SearchGrid, save_model

    # every argument and the output folder are checked before the (long) training
    _check_options(data, val, out, rate_hz, n_max=n_max, passes=passes, jobs=jobs,
                   workers=workers, scheduler=scheduler)
    cfg = load_config(config_name)
    if pairs and not cfg.all_monitored:
        raise ConfigError("--pairs belongs to a configuration with every sensor monitored (no "
                          f"trusted sensor); {cfg.name} has trusted sensors "
                          f"{', '.join(cfg.trusted)}")
    feats = _features(features, cfg)
    if cfg.all_monitored:
        _train_generalised(data, val, out, cfg, rate_hz, feats, feature_search, logic, tune,
                           tune_method, sets, families, pairs, hygiene,
                           {"--adapted": adapted, "--warmup-inputs": warmup_inputs,
                            "--own-history": own_history not in (None, "none"),
                            "--scale-on": scale_on != "train", "--E2-min": e2_min is not None,
                            "--select": select != "rms", "--workers": workers is not None,
                            "--scheduler": scheduler is not None,
                            "--cross-fit": cross_fit is not None})
        return
    g = SearchGrid() if grid == "full" else SearchGrid.quick()
    g = SearchGrid(parse_floats(e1, "E1") or g.E1, parse_floats(e2, "E2") or g.E2,
                   parse_floats(lam, "lambda") or g.lam)
    g.check()
    base = _emran_base(n_max, e2_min, e2_gamma, g)
    fams = _families(families)
    if rate_hz is None:
        rate_hz = _rate_of_first(data, cfg)
    tr = load_many(list(data), cfg, rate_hz)
    va = load_many(list(val), cfg, rate_hz)
    console.print(f"training data: {len(tr)} samples at {rate_hz:g} Hz; validation: {len(va)}")
    for n in tr.notes + va.notes:
        console.print(f"  note: {n}")
    from sfdia.training.robust import find_warmups

    wu_tr, wu_va = find_warmups(tr, cfg), find_warmups(va, cfg)
    for label, wus in (("training", wu_tr), ("validation", wu_va)):
        if wus:
            console.print(f"warm-ups (cold starts) in the {label} data: " + "; ".join(
                w.describe(cfg[w.sensor].unit) for w in wus))
    if warmup_inputs:
        feats, own_history = _with_warmup_inputs(feats, own_history, wu_tr, cfg)
    own_history = own_history or "none"
    settings = SchemeSettings.preset(logic)
    if sets:
        settings = SchemeSettings.from_dict({**settings.to_dict(), **parse_settings(sets)})
    tr_mask = va_mask = None
    if hygiene:
        from sfdia.training.robust import hygiene_mask

        tr_mask = hygiene_mask(list(data), cfg, rate_hz)
        va_mask = hygiene_mask(list(val), cfg, rate_hz)
        console.print(f"hygiene: training on {int(tr_mask.sum())} of {len(tr_mask)} samples, "
                      f"validating on {int(va_mask.sum())} of {len(va_mask)}")
    search_kw = {"rate_hz": rate_hz, "features": feats, "grid": g, "base": base,
                 "settings": settings, "passes": passes, "feature_search": feature_search,
                 "own_history": own_history, "families": fams, "select": select,
                 "scale_on": scale_on, "adapted": adapted}
    res = _search(tr, va, cfg, jobs, workers, scheduler, train_mask=tr_mask, val_mask=va_mask,
                  **search_kw)
    model = res.model
    for label in ("train", "val"):
        bad = model.training.get(f"{label}_out_of_range") or {}
        if bad:
            console.print(f"  note: {'training' if label == 'train' else 'validation'} data: "
                          "samples with a value outside its sensor's range are not used ("
                          + ", ".join(f"{n} {c}" for n, c in bad.items()) + ")")
    model.training["train_files"] = [str(p) for p in data]
    model.training["val_files"] = [str(p) for p in val]
    console.print(train_summary_table(res.table_rows()))
    if base.decays:
        # where in the training data the decaying threshold reached its floor
        at = [math.log(base.E2_min / e) / math.log(base.E2_gamma) for e in g.E2
              if e > base.E2_min]
        console.print(f"E2 decays with learning time: E2(t) = max(E2·{base.E2_gamma:g}^t, "
                      f"{base.E2_min:g}), at its floor after {min(at):.0f}–{max(at):.0f} s "
                      f"(training data: {model.training['train_duration_s'] * passes:.0f} s "
                      f"over {passes} pass(es))")
    if tune and cross_fit is not None:
        cal, cal_mask, rec_models, groups = _cross_fitted(
            data, val, cfg, cross_fit, cross_fit_by, hygiene, (jobs, workers, scheduler),
            search_kw)
        model.training["cross_fit"] = {"k": cross_fit, "by": cross_fit_by, "groups": groups}
        _tune_model(model, cal, tune_method, cal_mask, adapted=adapted,
                    recording_models=rec_models)
    elif tune:
        _tune_model(model, va, tune_method, va_mask, adapted=adapted)
    if tune:
        if wu_va:
            _warmup_note(model, va, wu_va, warmup_inputs)
    model.training["warmups"] = {"training": [asdict(w) for w in wu_tr],
                                 "validation": [asdict(w) for w in wu_va]}
    save_model(model, out)
    n_warn = len(model.thresholds.details.get("detectability", [])) if tune else 0
    console.print(f"model written to {out} ({model.memory_bytes() / 1024:.0f} KiB of networks; "
                  f"{res.seconds:.1f} s)"
                  + (f"; {n_warn} sensor(s) with a detectability warning, noted in the manifest"
                     if n_warn else ""))


def _check_options(data, val, out, rate_hz, *, n_max, passes, jobs, workers, scheduler) -> None:
    """One ConfigError for an option of ``sfdia train`` that cannot work: the rate, the search
    sizes, how the fits run, an output folder that is an input or not a model's."""
    check_rate(rate_hz)
    if n_max < 1 or passes < 1:
        raise ConfigError("--n-max and --passes must be ≥ 1")
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs: expected a number of parallel fits >= 1, got {jobs}")
    from sfdia.fleet import resolve_scheduler

    if workers is not None and (workers < 1 or jobs is not None):
        raise ConfigError(f"--workers {workers}: expected a number of worker processes >= 1"
                          if workers < 1 else "--jobs and --workers: give one (--jobs: threads "
                          "of this process; --workers: a local cluster of worker processes)")
    if scheduler is not None and jobs is not None:
        raise ConfigError("--jobs and --scheduler: give one (--jobs: threads of this process; "
                          "--scheduler: a running cluster)")
    resolve_scheduler(scheduler, workers)  # --workers with --scheduler: one clear error
    check_remote_inputs([*data, *val])
    check_output(out, "--out", directory=True)
    check_not_input(out, [*data, *val], "--out")
    from sfdia.io.remote import is_url
    from sfdia.training.bundle import not_a_model_folder

    if is_url(out):
        if not_a_model_folder(out):
            raise ConfigError(f"--out {out}: exists and is not a model directory; not "
                              "overwriting it")
    elif Path(out).is_dir() and not (Path(out) / "manifest.json").exists() and any(
            Path(out).iterdir()):
        raise ConfigError(f"--out {out}: exists and is not a model directory; not overwriting it")


def _features(features, cfg) -> list:
    """The ``--feature`` history features, each of a sensor of ``cfg`` and given once."""
    from sfdia.scheme import Feature

    feats = [Feature.parse(f) for f in features]
    for f in feats:
        cfg.index(f.source)
    names = [f.name for f in feats]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"--feature {dup[0]} is given more than once")
    return feats


def _families(families: str) -> list[str]:
    """``--family``: distinct estimator family names, comma-separated."""
    from sfdia.nets.estimator import check_family

    try:
        fams = [check_family(f.strip()) for f in families.split(",") if f.strip()]
    except ConfigError as exc:
        raise ConfigError(f"--family: {exc}") from None
    if not fams or len(set(fams)) != len(fams):
        raise ConfigError(f"--family: expected distinct family names, got {families!r}")
    return fams


def _with_warmup_inputs(feats: list, own_history: str | None, wu_tr: list, cfg
                        ) -> tuple[list, str]:
    """``--warmup-inputs``: the history features of the training data's warm-ups added (and the
    residual bank's own history, unless ``--own-history`` is given), said in one line. With
    ``--own-history none`` only the trusted sensors' warm-ups: an estimate that reads the
    monitored sensor's own past follows a drift of it (docs/scheme.md, Cold starts)."""
    from sfdia.training.robust import warmup_features

    extra = [f for f in warmup_features(wu_tr, cfg, trusted_only=own_history == "none")
             if f.name not in {x.name for x in feats}]
    feats = feats + extra
    if own_history is None:
        own_history = "residual" if any(f.source in cfg.monitored for f in extra) else "none"
    console.print("warm-up inputs: " + (", ".join(f.name for f in extra) + (
        f" (own history: {own_history})") if extra else "none (no warm-up in the training "
                                                         "data)"))
    return feats, own_history


def _tune_model(model, va, tune_method: str, va_mask, *, adapted: bool,
                recording_models=None) -> None:
    """``--tune``: the model's thresholds calibrated on the validation data (and with
    ``--adapted`` its guards), the tables and the detectability warnings printed;
    ``recording_models``: each recording's out-of-fold model (``--cross-fit``)."""
    from sfdia.training import tune as tune_fn

    tr_res = tune_fn(model, va, method=tune_method,
                     mask=va_mask if tune_method == "robust" else None, adapted=adapted,
                     recording_models=recording_models)
    model.thresholds = tr_res.thresholds
    console.print(tune_summary_table(tr_res.rows, tune_method))
    starts_note(model.thresholds)
    warn_detectability(model.thresholds, tr_res.rows, tr_res.tradeoff)
    if adapted:
        model.settings = tr_res.guarded_settings(model.settings)
        console.print(guard_table(tr_res.rows))


def _cross_fitted(data, val, cfg, k: int, by: str, hygiene: bool, how: tuple, search_kw: dict):
    """``--cross-fit K``: the calibration table of every DATA and --val log (group after group),
    its hygiene mask (or None), the model replaying each of its recordings and the groups (the
    log files each inner model was trained without). For each of the K groups of files (or
    folders) an inner model is searched as the final one (``search_kw``; ``how``: jobs, workers,
    scheduler) on the other groups' DATA logs and selected on their --val logs
    (:mod:`sfdia.training.crossfit`)."""
    from sfdia.io import remote
    from sfdia.io.load import load_many
    from sfdia.training.crossfit import deal, models_by_recording
    from sfdia.training.robust import hygiene_mask

    logs = [(p, "train") for p in data] + [(p, "val") for p in val]

    def unit(p) -> str:  # a URL's "folder": its parent prefix
        q = remote.identity(p)
        return str(remote.parent(q) if remote.is_url(q) else Path(q).parent) \
            if by == "folder" else q

    units = sorted({unit(p) for p, _ in logs})
    if not 2 <= k <= len(units):
        raise ConfigError(f"--cross-fit {k}: expected 2 to {len(units)} groups (the DATA and "
                          f"--val logs make {len(units)} {'folders' if by == 'folder' else 'files'})")
    rate_hz = search_kw["rate_hz"]
    order: list[str] = []
    part_models: list = []
    held_logs: list[list[str]] = []
    for gi, group in enumerate(deal(units, k, seed=0)):
        held = set(group)
        tr_f = [p for p, r in logs if r == "train" and unit(p) not in held]
        va_f = [p for p, r in logs if r == "val" and unit(p) not in held]
        if not tr_f or not va_f:
            raise ConfigError(f"--cross-fit {k}: group {gi + 1} holds every "
                              f"{'DATA' if not tr_f else '--val'} log, so its inner model has "
                              "none to " + ("train on" if not tr_f else "be selected on")
                              + "; give more logs of that kind or a smaller K")
        console.print(f"cross-fitting: inner model {gi + 1} of {k} ({len(group)} "
                      f"{'folder' if by == 'folder' else 'file'}(s) held out)")
        masks = ({"train_mask": hygiene_mask(tr_f, cfg, rate_hz),
                  "val_mask": hygiene_mask(va_f, cfg, rate_hz)} if hygiene else {})
        inner = _search(load_many(tr_f, cfg, rate_hz), load_many(va_f, cfg, rate_hz), cfg,
                        *how, **masks, **search_kw).model
        mine = [p for p, _ in logs if unit(p) in held]
        held_logs.append([str(p) for p in mine])
        order += mine
        part_models += [inner] * len(mine)
    cal = load_many(order, cfg, rate_hz)
    return (cal, hygiene_mask(order, cfg, rate_hz) if hygiene else None,
            models_by_recording(cal, part_models), held_logs)


def _search(tr, va, cfg, jobs: int | None, workers: int | None, scheduler: str | None,
            **kw):
    """The estimator search: on threads of this process (``--jobs``, the default), or each
    candidate fit a task of the execution layer (``--workers`` / ``--scheduler`` /
    ``$DASK_SCHEDULER_ADDRESS``, docs/fleet.md)."""
    import contextlib

    from sfdia.cli.common import fleet_progress
    from sfdia.fleet import InProcess, executor
    from sfdia.training import train

    layer = (contextlib.nullcontext(InProcess()) if jobs is not None
             else executor(workers=workers, scheduler=scheduler))
    with layer as ex:
        if ex.kind == "in-process":
            with progress_bar("estimator search") as upd:
                return train(tr, va, cfg, n_jobs=jobs, progress=upd, **kw)
        console.print(f"estimator search on {ex.workers} Dask worker(s) ({ex.kind}, "
                      f"{ex.address})", markup=False, highlight=False)
        with contextlib.ExitStack() as stack:
            bar: list = []

            def upd(done: int, total: int, label: str) -> None:
                if not bar:
                    bar.append(stack.enter_context(fleet_progress("estimator search", total)))
                bar[0](done, 0)

            return train(tr, va, cfg, progress=upd, executor=ex, **kw)


def _emran_base(n_max: int, e2_min: float | None, e2_gamma: float | None, grid):
    """The EMRAN settings every grid point shares (the seed's training settings), with the
    decaying E2 of ``--E2-min`` / ``--E2-gamma``; a bad combination is one error naming the
    flags, before any data is read."""
    from sfdia.nets import EmranConfig

    if e2_gamma is not None and e2_min is None:
        raise ConfigError("--E2-gamma sets the decay of E2 and needs --E2-min (the floor it "
                          "decays to); without --E2-min, E2 is constant")
    if e2_min is not None:
        if not (math.isfinite(e2_min) and e2_min > 0):
            raise ConfigError(f"--E2-min: expected a positive distance, got {e2_min:g}")
        low = [v for v in grid.E2 if v < e2_min]
        if low:
            raise ConfigError(f"--E2-min {e2_min:g} is above --E2 {', '.join(f'{v:g}' for v in low)}"
                              ": E2(t) = max(E2·γᵗ, E2-min) starts at each --E2 value and decays "
                              "to --E2-min; give --E2-min ≤ every --E2 value")
    if e2_gamma is not None and not (math.isfinite(e2_gamma) and 0 < e2_gamma <= 1):
        raise ConfigError(f"--E2-gamma: expected the decay per second, 0 < γ ≤ 1, got "
                          f"{e2_gamma:g}")
    # each grid point sets its own E2; the shared one only has to sit above the floor
    decay = {} if e2_min is None else {"E2": max(grid.E2), "E2_min": e2_min,
                                       **({} if e2_gamma is None else {"E2_gamma": e2_gamma})}
    return EmranConfig(E3=0.01, eta_w=1e-6, eta_sigma=1e-6, eta_c=1e-6, n_max=n_max, **decay)


def _warmup_note(model, va, warmups, warmup_inputs: bool) -> None:
    """Which of warm-up or warm engine sets each warming monitored sensor's T_slow, and what to
    do about a threshold the warm-ups inflate (docs/scheme.md, Cold starts)."""
    from sfdia.training.robust import warmup_peaks

    warming = {w.sensor for w in warmups}
    tab = RichTable(title="Nominal max |slow| during the warm-ups of the validation data and "
                          "on the warm engine")
    for col in ("sensor", "warm-up", "warm engine", "T_slow"):
        tab.add_column(col, justify="left" if col == "sensor" else "right")
    rows = [(i, r) for i, r in enumerate(warmup_peaks(model, va, warmups))
            if r["sensor"] in warming]
    for i, r in rows:
        tab.add_row(r["sensor"], f"{r['max_slow_warmup']:.3g}", f"{r['max_slow_warm']:.3g}",
                    f"{model.thresholds.T_slow[i]:.3g}")
    if not rows:
        return
    console.print(tab)
    if not warmup_inputs:
        # a static map fitted over warm-ups and warm operation is poor in both (docs/scheme.md)
        names = [r["sensor"] for _, r in rows]
        console.print(f"note: {', '.join(names)} warm{'s' if len(names) == 1 else ''} up in "
                      "these data (cold starts); a static estimator maps a temperature from "
                      "signals that cannot tell a warm-up from a load, which inflates the "
                      "thresholds. --warmup-inputs makes warm-ups predictable (docs/scheme.md, "
                      "Cold starts).")


def _train_generalised(data, val, out, cfg, rate_hz, feats, feature_search, logic, tune,
                       tune_method, sets, families, pairs, hygiene, unused: dict) -> None:
    """``sfdia train`` for a configuration with every sensor monitored (the generalised scheme,
    :mod:`sfdia.training.generalised`).

    Long on purpose: the options of ``sfdia train`` that apply here, passed on from its click
    command; ``unused`` those that do not (flag → given)."""
    from sfdia.io.load import load_many
    from sfdia.scheme import SchemeSettings
    from sfdia.training import save_model
    from sfdia.training.generalised import train_generalised, tune_generalised

    given = [flag for flag, on in unused.items() if on]
    if given:
        raise ConfigError(f"{given[0]}: not available with every sensor monitored (the "
                          f"generalised scheme of {cfg.name})")
    fams = [f.strip() for f in families.split(",") if f.strip()]
    if fams == ["emran"]:  # the default of the three-sensor scheme
        fams = ["poly2"]
    if len(fams) != 1 or fams[0] not in ("ridge", "poly2"):
        raise ConfigError(f"--family {families}: with every sensor monitored each of the "
                          "m·(m − 1) estimators is ridge or poly2 (one family)")
    if tune and tune_method != "ours":
        raise ConfigError(f"--tune-method {tune_method}: with every sensor monitored the "
                          "thresholds are calibrated by the ours rule only")
    if rate_hz is None:
        rate_hz = _rate_of_first(data, cfg)
    tr = load_many(list(data), cfg, rate_hz)
    va = load_many(list(val), cfg, rate_hz)
    console.print(f"every sensor monitored ({len(cfg.names)}): the generalised scheme; "
                  f"training data: {len(tr)} samples at {rate_hz:g} Hz; validation: {len(va)}")
    for n in tr.notes + va.notes:
        console.print(f"  note: {n}")
    settings = SchemeSettings.preset(logic)
    if sets:
        settings = SchemeSettings.from_dict({**settings.to_dict(), **parse_settings(sets)})
    tr_mask = va_mask = None
    if hygiene:
        from sfdia.training.robust import hygiene_mask

        tr_mask = hygiene_mask(list(data), cfg, rate_hz)
        va_mask = hygiene_mask(list(val), cfg, rate_hz)
    with progress_bar("residual sets") as upd:
        res = train_generalised(tr, va, cfg, rate_hz=rate_hz, features=feats, family=fams[0],
                                feature_search=feature_search and bool(feats), pairs=pairs,
                                settings=settings, train_mask=tr_mask, val_mask=va_mask,
                                progress=upd)
    model = res.model
    model.training["train_files"] = [str(p) for p in data]
    model.training["val_files"] = [str(p) for p in val]
    n_sets = len(model.sets)
    console.print(f"{n_sets} residual sets, {len(model.residuals)} residual estimators and "
                  f"{len(model.accommodation)} accommodation estimators ({fams[0]}) in "
                  f"{res.seconds:.1f} s")
    if tune:
        model.thresholds, rows = tune_generalised(model, va, mask=va_mask)
        console.print(generalised_tune_table(rows))
        _warn_generalised(model, rows, pairs)
    save_model(model, out)
    console.print(f"model written to {out} ({model.memory_bytes() / 1024:.0f} KiB of estimators)")


def _rate_of_first(data, cfg) -> float:
    """The sample rate of the first training file (its median interval), for a command given no
    --rate-hz."""
    import math

    from sfdia.io.load import load_data
    from sfdia.io.resample import median_interval

    first = load_data(data[0], cfg)
    dt = median_interval(first.t)
    if not (math.isfinite(dt) and dt > 0):
        raise DataError(f"{data[0]}: {len(first)} sample(s): the sample rate cannot be "
                        "inferred; give --rate-hz")
    rate_hz = round(1.0 / dt, 6)
    check_rate(rate_hz, f"{data[0]}: sample rate")
    return rate_hz


def _warn_generalised(model, rows: list[dict], pairs: bool) -> None:
    """The warnings of a tuned generalised model: sets that may fire for a failure they are not
    waited for, sensors not separable by the signature table, pairs not isolable."""
    iso = model.isolability()
    for r in rows:
        if not r["detectable"]:
            console.print(f"warning: {r['sensor']}: its residual in set {r['worst_set']} "
                          f"needs a step above T_slow = {r['T_slow_max']:.4g} {r['unit']} "
                          f"(≥ H = {r['H']:.4g}, 50 % of its validation range); that set "
                          "may fire for a failure of it, it is not waited for",
                          markup=False, highlight=False, soft_wrap=True, style="bold yellow")
    if iso["not_isolable"]:
        console.print(f"warning: not separable from every other sensor by the signature "
                      f"table at the reference step: {', '.join(iso['not_isolable'])} "
                      "(a failure of one may be taken for another until more sets fire; "
                      "docs/scheme.md)", markup=False, highlight=False, soft_wrap=True,
                      style="bold yellow")
    console.print(f"two failures at once: {iso['pairs_not_isolable']} sensor pair(s) without "
                  "a pair set are not isolable (every set fires)"
                  + ("" if pairs else "; --pairs adds them"), markup=False, highlight=False)


def generalised_tune_table(rows: list[dict]) -> RichTable:
    tab = RichTable(title="Thresholds of the residual sets (ours calibration): per sensor, its "
                          "residuals over the sets that estimate it")
    for col in ("sensor", "val min", "val max", "H", "median T_slow", "largest T_slow",
                "in set", "H detectable"):
        tab.add_column(col, justify="left" if col in ("sensor", "in set") else "right")
    for r in rows:
        u = r["unit"]
        tab.add_row(r["sensor"], f"{r['val_min']:.2f} {u}", f"{r['val_max']:.2f}", f"{r['H']:.3g}",
                    f"{r['T_slow_median']:.3g}", f"{r['T_slow_max']:.3g}",
                    r["worst_set"].split(":")[0], "yes" if r["detectable"] else "no")
    return tab

"""``sfdia evaluate``: run a scenario and write its result file (and plots)."""

from __future__ import annotations

import math
from pathlib import Path

import click
from rich.table import Table as RichTable

from sfdia.cli.common import (
    PathOrURL,
    check_not_input,
    check_output,
    console,
    fleet_progress,
    progress_bar,
    storage_option,
    use_storage_options,
)
from sfdia.io import remote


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


def _print_hand_backs(hb: dict | None, units: dict[str, str]) -> None:
    """The hand-backs of a result (``hand_backs`` of the result file), one line each."""
    from sfdia.scheme.trace import HandBack, hand_back_lines

    if not hb or not hb.get("count"):
        console.print("hand-backs outside the training domain: none")
        return
    items = [HandBack(h["sensor"], h["t_start_s"], h["t_end_s"], h["samples"], h["latched"],
                      h["max_deviation"]) for h in hb["list"]]
    for line in hand_back_lines(items, units):
        console.print(line, markup=False, highlight=False, soft_wrap=True)


def isolation_text(iso: dict | None) -> str:
    """The sensors accommodated during a fault's window, with their first time after onset."""
    got = [(s, v) for s, v in (iso or {}).items() if v is not None]
    return ", ".join(f"{s} {v:.2f}" for s, v in sorted(got, key=lambda x: x[1])) if got else "none"


def cell_table(doc: dict) -> RichTable:
    """The sweep's cells: per sensor, mode, amplitude and sign."""
    bound = doc.get("max_delay_s")
    tab = RichTable(title="Sweep cells" + (f" (detected = accommodated within {bound:g} s)"
                                           if bound else ""))
    for col in ("sensor", "mode", "× T_slow", "% range", "sign", "detected", "median delay s",
                "max delay s", "isolated right", "RMS % acc.", "× nominal", "false acc."):
        tab.add_column(col, justify="left" if col in ("sensor", "mode") else "right")

    def f(v, fmt="{:.2f}"):
        return "—" if v is None else fmt.format(v)

    for c in doc["cells"]:
        sign = "" if c["sign"] is None else ("+" if c["sign"] > 0 else "−")
        tab.add_row(c["sensor"], c["mode"], f(c["amplitude_T_slow"], "{:.3g}"),
                    f(c["amplitude_pct_range"], "{:.3g}"), sign,
                    f"{c['detected']}/{c['cases']}", f(c["delay_median_s"]), f(c["delay_max_s"]),
                    f"{c['isolated_correctly']}/{c['cases']}", f(c["rms_pct_median"]),
                    f(c.get("rms_ratio_median")), str(c["false_accommodations"]))
    return tab


def min_detectable_lines(doc: dict) -> list[str]:
    """One line per sensor and mode: the minimum detectable fault of the sweep."""
    units = doc.get("units") or {}
    unit_key = "amplitude_T_slow" if doc.get("unit") == "T_slow" else "amplitude_pct_range"
    out = []
    for m in doc["min_detectable"]:
        head = f"minimum detectable {m['sensor']} {m['mode']}: "
        if "largest_swept" not in m:
            out.append(head + f"no amplitude; {m['detected']} of {m['cases']} cases detected")
        elif m["amplitude"] is None:
            big = (f"{m['largest_swept']:g} × T_slow" if doc["unit"] == "T_slow"
                   else f"{m['largest_swept']:g} % of range")
            out.append(head + f"none within the sweep (at the largest swept amplitude, {big}, "
                       f"{m['detected']} of {m['cases']} cases detected)")
        else:
            u = units.get(m["sensor"], "")
            t_txt = f"{m['amplitude_T_slow']:.3g} × T_slow"
            p_txt = f"{m['amplitude_pct_range']:.3g} % of range"
            a, b = (t_txt, p_txt) if unit_key == "amplitude_T_slow" else (p_txt, t_txt)
            size = f"{m['amplitude_units']:.4g} {u}".strip()
            out.append(head + f"{a} ({b}, {size}; all {m['cases']} cases from there up "
                       "detected)")
    return out


def _sweep(model, model_dir, scn, scenario_path, json_out, plots_dir, cases_dir, max_delay_s,
           workers, processes, scheduler) -> None:
    import contextlib
    import functools

    from sfdia.evaluation.sweep import csv_path, run_sweep, write_sweep
    from sfdia.fleet import InProcess, executor

    inputs = [scenario_path, scn.file, *_model_files(model_dir)]
    check_not_input(csv_path(json_out), inputs, "--json")
    if cases_dir:
        check_not_input(cases_dir, inputs, "--cases")
    # --workers N: threads of this process (the default, as before); --processes: a local
    # cluster of N worker processes; --scheduler / $DASK_SCHEDULER_ADDRESS: a running cluster
    threads = workers if not processes else None
    layer = (contextlib.nullcontext(InProcess()) if threads is not None
             else executor(workers=workers, scheduler=scheduler,
                           warmup=functools.partial(warm_worker, model,
                                                    remote.storage_options())))
    with layer as ex:
        if ex.kind == "in-process":
            with progress_bar("sweep") as upd:
                res = run_sweep(model, scn, model_path=model_dir, max_delay_s=max_delay_s,
                                workers=threads if not processes else 1, progress=upd)
        else:
            console.print(f"sweep on {ex.workers} Dask worker(s) ({ex.kind}, {ex.address})",
                          markup=False, highlight=False)
            with contextlib.ExitStack() as stack:
                bar: list = []

                def upd(done: int, total: int, label: str) -> None:
                    if not bar:  # the number of cases is known once the data are read
                        bar.append(stack.enter_context(fleet_progress("sweep", total)))
                    bar[0](done, 0)

                res = run_sweep(model, scn, model_path=model_dir, max_delay_s=max_delay_s,
                                progress=upd, executor=ex)
    doc = res.document()
    written = write_sweep(json_out, doc, cases_dir=cases_dir)
    first = doc["nominal_case"] or doc["cases"][0]
    for n in first.get("notes", []):
        console.print(f"  note: {n}", markup=False, highlight=False)
    console.print(cell_table(doc))
    for line in min_detectable_lines(doc):
        console.print(line, markup=False, highlight=False)
    nom = doc["nominal"]
    if nom is not None:
        console.print(f"nominal case: {nom['false_accommodations']} false accommodations "
                      f"({nom['nominal_hours']:.3f} h), {nom['false_learning_stops']} false "
                      "learning stops")
    t = doc["timing"]
    unit = "worker" if "Dask" in t["mode"] else "thread"
    console.print(f"{t['cases']} cases in {t['wall_s']:.1f} s ({t['mode']}, {t['workers']} "
                  f"{unit}{'s' if t['workers'] > 1 else ''})")
    if plots_dir:
        from sfdia.evaluation.plots import write_sweep_plots

        paths = write_sweep_plots(doc, plots_dir)
        console.print(f"{len(paths)} plots written to {plots_dir}")
    if cases_dir:
        console.print(f"{len(written['cases'])} case results written to {cases_dir}")
    console.print(f"sweep written to {json_out}, its cells to {written['csv']}")


def _model_files(model_dir) -> list:
    """The two files of a model directory (a local one's or a URL's): no output may be one."""
    d = remote.location(model_dir)
    return [remote.join(d, "manifest.json"), remote.join(d, "networks.npz")]


def warm_worker(model, options: dict) -> None:
    """Run once on each Dask worker as it joins: this command's ``--storage-option`` options for
    the URLs its tasks open (a scenario's log, plots at a URL), then the model's kernels
    compiled (:func:`sfdia.evaluation.sweep.warm_up`)."""
    from sfdia.evaluation.sweep import warm_up

    remote.set_storage_options(options)
    warm_up(model)


def _check_layer_options(workers, processes, scheduler) -> None:
    from sfdia.errors import ConfigError

    if workers is not None and workers < 1:
        raise ConfigError(f"--workers {workers}: expected a number of "
                          f"{'worker processes' if processes else 'threads'} >= 1")
    if processes and workers is None:
        raise ConfigError("--processes: give the number of worker processes with --workers N")
    if processes and scheduler is not None:
        raise ConfigError("--processes and --scheduler: give one (--processes starts a local "
                          "cluster; --scheduler uses a running one)")
    if scheduler is not None and workers is not None:
        raise ConfigError("--workers and --scheduler: give one (--workers: threads of this "
                          "process, or with --processes a local cluster; --scheduler: a running "
                          "cluster)")


_GLOB = set("*?[")


def scenario_files(args) -> list:
    """The scenario files of the arguments: a file as given, a folder's ``*.toml`` (sorted), a
    glob pattern's matches (sorted; quoted, so the shell left it alone); local paths or fsspec
    URLs alike (a URL folder: the ``*.toml`` objects below its prefix). A path that does not
    exist, a folder without ``*.toml`` or a pattern without match is one error; so are two
    scenarios with the same file name (their results would have the same name)."""
    from sfdia.errors import ConfigError

    files: list = []
    for a in args:
        files += _url_scenarios(str(a)) if remote.is_url(str(a)) else _local_scenarios(a)
    seen: dict[str, object] = {}
    for f in files:
        st = remote.stem(f)
        if st in seen:
            if remote.identity(seen[st]) == remote.identity(f):  # type: ignore[arg-type]
                raise ConfigError(f"{f}: given twice")
            raise ConfigError(f"{seen[st]} and {f}: two scenarios named {st!r} would "
                              f"write the same result {st}.json; rename one")
        seen[st] = f
    return files


def _local_scenarios(a) -> list[Path]:
    """:func:`scenario_files` of one local argument."""
    import glob

    from sfdia.errors import ConfigError

    p = Path(a)
    if p.is_dir():
        got = sorted(q for q in p.glob("*.toml") if q.is_file())
        if not got:
            raise ConfigError(f"{p}: a folder without scenario files (*.toml)")
        return got
    if p.exists():
        return [p]
    if _GLOB & set(str(a)):
        got = sorted(Path(q) for q in glob.glob(str(a)) if Path(q).is_file())
        if not got:
            raise ConfigError(f"{a}: no scenario file matches")
        return got
    raise ConfigError(f"{p}: no such scenario file")


def _url_scenarios(url: str) -> list[str]:
    """:func:`scenario_files` of one URL: a file, a glob pattern, or a folder (prefix)."""
    from sfdia.errors import ConfigError, DataError

    magic = bool(_GLOB & set(url.split("://", 1)[-1]))
    if not magic and remote.isdir(url):
        try:
            return remote.expand(str(remote.join(url, "*.toml")))
        except DataError:
            raise ConfigError(f"{url}: a folder without scenario files (*.toml)") from None
    if magic:
        try:
            return remote.expand(url)
        except DataError as exc:
            if "matches no file" not in exc.detail:
                raise
            raise ConfigError(f"{url}: no scenario file matches") from None
    if not remote.isfile(url):
        raise ConfigError(f"{url}: no such scenario file")
    return [url]


def _batch(args, model_dir, out_dir, summary_path, plots_dir, cases_dir, max_delay_s, workers,
           processes, scheduler) -> None:
    """Many scenarios on one execution layer (sfdia.evaluation.batch)."""
    import contextlib
    import functools

    from sfdia.cli.common import err_console, quiet
    from sfdia.errors import ConfigError, SfdiaError
    from sfdia.evaluation.batch import run_batch
    from sfdia.evaluation.scenario import load_scenario
    from sfdia.fleet import Threads, executor
    from sfdia.training import load_model

    if max_delay_s is not None and not (math.isfinite(max_delay_s) and max_delay_s > 0):
        raise ConfigError(f"--max-delay-s {max_delay_s:g}: expected a number of seconds > 0")
    files = scenario_files(args)
    out = remote.location(out_dir)
    outputs = _batch_outputs(files, out, model_dir, summary_path, plots_dir, cases_dir)
    model = load_model(model_dir)
    loaded: list = []
    for f in files:
        try:
            loaded.append((str(f), load_scenario(f, names=model.config.names,
                                                 ranges=model.ranges())))
        except SfdiaError as exc:
            loaded.append((str(f), exc))
    show = not quiet()
    threads = workers if not processes else None
    # --workers N: threads of this process; --processes: a local cluster; --scheduler (or
    # $DASK_SCHEDULER_ADDRESS): a running one; none: one scenario after the other, here
    layer = (contextlib.nullcontext(Threads(threads)) if threads is not None
             else executor(workers=workers, scheduler=scheduler,
                           warmup=functools.partial(warm_worker, model,
                                                    remote.storage_options())))
    writer = _BatchWriter(outputs, plots_dir, cases_dir, show)
    with layer as ex:
        if ex.kind != "in-process" and show:
            err_console.print(f"{len(files)} scenario(s) on {ex.workers} Dask worker(s) "
                              f"({ex.kind}, {ex.address})", markup=False, highlight=False)
        with contextlib.ExitStack() as stack:
            bar: list = []

            def upd(done: int, total: int, failed: int) -> None:
                if not bar:  # the number of cases is known once the sweeps are planned
                    bar.append(stack.enter_context(fleet_progress("evaluate", total)))
                bar[0](done, failed)

            entries = run_batch(model, loaded, executor=ex, model_path=model_dir,
                                max_delay_s=max_delay_s,
                                plots_of=(lambda i: remote.join(plots_dir,
                                                                remote.stem(files[i])))
                                if plots_dir else None,
                                progress=upd, on_done=writer.on_done)
        execution = {"kind": ex.kind, "workers": ex.workers,
                     "threads": threads is not None}
    written = [writer.written.get(e.index) for e in entries]
    if show:
        console.print(batch_table(entries, written))
    if summary_path is not None:
        _write_batch_summary(summary_path, entries, model_dir, execution, written)
    n_bad = sum(1 for e in entries if not e.ok)
    n_cases = sum(e.cases for e in entries if e.ok)
    if show:
        console.print(f"{len(entries) - n_bad} of {len(entries)} scenario(s) evaluated "
                      f"({n_cases} case(s)), results in {out}"
                      + (f"; summary written to {summary_path}" if summary_path else ""))
    if n_bad:
        if show:
            console.print(f"{n_bad} scenario(s) failed: "
                          + ", ".join(remote.name(e.source) for e in entries if not e.ok))
        raise click.exceptions.Exit(2)


def _batch_outputs(files: list, out, model_dir, summary_path, plots_dir,
                   cases_dir) -> dict[str, object]:
    """The result file of each scenario in ``out``, every output checked: writable, and none of
    them one of the inputs (the scenarios, the model) or another output."""
    from sfdia.errors import ConfigError

    check_output(out, "--out", directory=True)
    for opt, d in (("--plots", plots_dir), ("--cases", cases_dir)):
        if d:
            check_output(d, opt, directory=True)
    if summary_path is not None:
        check_output(summary_path, "--summary")
        if remote.suffix(summary_path).lower() != ".json":
            raise ConfigError(f"--summary {summary_path}: a JSON file (.json)")
    from sfdia.evaluation.sweep import csv_path

    outputs = {remote.stem(f): remote.join(out, f"{remote.stem(f)}.json") for f in files}
    inputs = [*files, *_model_files(model_dir)]
    for o in outputs.values():
        check_not_input(o, inputs, "--out")
        check_not_input(csv_path(o), inputs, "--out")
    if summary_path is not None:
        check_not_input(summary_path, inputs, "--summary")
        if remote.identity(summary_path) in {remote.identity(o) for o in outputs.values()}:
            raise ConfigError(f"--summary {summary_path} would overwrite a scenario's result")
    return outputs


class _BatchWriter:
    """Writes each scenario's result as it completes (a sweep's cases and plots too) and prints
    its line; a scenario that failed, or whose result cannot be written, is printed as failed.
    ``written``: scenario index → result file."""

    def __init__(self, outputs: dict, plots_dir, cases_dir, show: bool) -> None:
        self.outputs, self.plots_dir, self.cases_dir, self.show = (outputs, plots_dir,
                                                                   cases_dir, show)
        self.written: dict[int, str] = {}

    def on_done(self, e) -> None:
        from sfdia.cli.common import err_console
        from sfdia.errors import SfdiaError
        from sfdia.evaluation.results import write_result
        from sfdia.evaluation.sweep import write_sweep

        if not e.ok:
            err_console.print(f"sfdia: {e.source}: failed: {e.error}", markup=False,
                              highlight=False, soft_wrap=True)
            return
        dst = self.outputs[e.name]
        try:
            if e.kind == "sweep":
                cdir = remote.join(self.cases_dir, e.name) if self.cases_dir else None
                write_sweep(dst, e.result, cases_dir=cdir)
                if self.plots_dir:
                    from sfdia.evaluation.plots import write_sweep_plots

                    write_sweep_plots(e.result, remote.join(self.plots_dir, e.name))
            else:
                write_result(dst, e.result)
        except SfdiaError as exc:
            e.status, e.error = "failed", str(exc)
            err_console.print(f"sfdia: {e.source}: failed: {e.error}", markup=False,
                              highlight=False, soft_wrap=True)
            return
        self.written[e.index] = str(dst)
        if self.show:
            console.print(f"{e.source}: {_entry_line(e)} → {dst}", markup=False,
                          highlight=False, soft_wrap=True)


def _write_batch_summary(summary_path, entries: list, model_dir, execution: dict,
                         written: list[str | None]) -> None:
    """The batch's summary document (``--summary``), written atomically."""
    import json

    from sfdia.errors import ConfigError
    from sfdia.evaluation.batch import batch_document
    from sfdia.io.atomic import write_text_atomic

    doc = batch_document(entries, model_path=model_dir, execution=execution, outputs=written)
    try:
        write_text_atomic(summary_path, json.dumps(doc, indent=2, allow_nan=False) + "\n")
    except OSError as exc:
        raise ConfigError(f"--summary {summary_path}: cannot write it "
                          f"({exc.strerror or exc})") from None


def _check_one_scenario(json_out, out_dir, summary_path, plots_dir, cases_dir,
                        max_delay_s) -> None:
    """The outputs of one scenario (``--json``, ``--plots``, ``--cases``) and its delay bound
    checked; the options of many scenarios refused."""
    from sfdia.errors import ConfigError

    for opt, v in (("--out", out_dir), ("--summary", summary_path)):
        if v is not None:
            raise ConfigError(f"{opt}: for many scenarios (given as arguments); one scenario "
                              "writes --json")
    if json_out is None:
        raise ConfigError("--json: give the result file to write (--json OUT.json)")
    check_output(json_out, "--json")
    if plots_dir:
        check_output(plots_dir, "--plots", directory=True)
    if cases_dir:
        check_output(cases_dir, "--cases", directory=True)
    if max_delay_s is not None and not (math.isfinite(max_delay_s) and max_delay_s > 0):
        raise ConfigError(f"--max-delay-s {max_delay_s:g}: expected a number of seconds > 0")


def _print_result(r: dict, model) -> None:
    """One scenario's result on the terminal: notes, the fault table, false accommodations and
    learning stops, hand-backs, the electrical range checks, commissioning, the engine against
    its baseline and the cycle validation."""
    for n in r.get("notes", []):
        console.print(f"  note: {n}", markup=False, highlight=False)
    console.print(fault_table(r))
    console.print(f"false accommodations: {len(r['false_accommodations'])} "
                  f"({r['nominal_hours']:.3f} nominal hours); false learning stops: "
                  f"{r['false_learning_stops']}")
    _print_hand_backs(r.get("hand_backs"), {s.name: s.unit for s in model.config.sensors})
    if r.get("electrical"):
        from sfdia.electrical import range_lines

        el = r["electrical"]
        lines = range_lines(el["sfdia"]) + (range_lines(
            {n: e["events"] for n, e in el["ems"].items()}, who="the engine's EMS")
            if el.get("ems") is not None else [])
        for line in lines:
            console.print(line, markup=False, highlight=False, soft_wrap=True)
    if r.get("commissioning"):
        from sfdia.cli.common import commissioning_lines

        for line in commissioning_lines(r["commissioning"]):
            console.print(line, markup=False, highlight=False, soft_wrap=True)
    if r.get("engine") and r["faults"]:
        e = r["engine"]
        console.print("engine vs. baseline: " + ", ".join(
            f"{k} {e[k + '_rms_pct']:.2f} %" for k in ("power", "nox", "co", "hc")
            if e.get(k + "_rms_pct") is not None) + f"  (RMS % over {e['phase']})")
    cv = (r.get("engine") or {}).get("cycle_validation")
    if cv:
        verdict = (cv["error"] if "error" in cv else "all limits met" if cv["passed"]
                   else "outside: " + ", ".join(cv["failures"]))
        console.print(f"cycle validation (40 CFR 1065.514): {verdict}", markup=False,
                      highlight=False)


def _entry_line(e) -> str:
    """One line per completed scenario."""
    from sfdia.evaluation.batch import entry_row

    r = entry_row(e)
    if e.kind == "sweep":
        fa = r["false_accommodations"]
        return (f"sweep, {r['cases']} cases: {r['detected']}/{r['faults']} detected, "
                f"{r['isolated_correctly']} isolated right"
                + ("" if fa is None else f", {fa} false accommodation(s) in the nominal case"))
    return (f"{r['faults']} fault(s): {r['accommodated']} accommodated, "
            f"{r['isolated_correctly']} isolated right; {r['false_accommodations']} false "
            "accommodation(s)")


def batch_table(entries, outputs) -> RichTable:
    """The closing table of a run over many scenarios: one row per scenario."""
    from sfdia.evaluation.batch import entry_row

    tab = RichTable(title="Scenarios")
    for col in ("scenario", "kind", "status", "cases", "faults", "detected", "isolated right",
                "false acc.", "s", "result"):
        tab.add_column(col, justify="left" if col in ("scenario", "kind", "status", "result")
                       else "right")

    def f(v, fmt="{}"):
        return "—" if v is None else fmt.format(v)

    for e, o in zip(entries, outputs, strict=True):
        r = entry_row(e)
        tab.add_row(remote.name(e.source), f(r["kind"]), e.status,  # the error: printed above
                    f(r["cases"] if e.ok else None), f(r["faults"]), f(r["detected"]),
                    f(r["isolated_correctly"]), f(r["false_accommodations"]),
                    f(r["wall_s"], "{:.1f}"), f(remote.name(o) if o else None))
    return tab


@click.command("evaluate")
@click.argument("scenarios", nargs=-1, type=PathOrURL())
@click.option("--model", "model_dir", required=True, type=PathOrURL(file_okay=False),
              metavar="DIR|URL", help="Model directory (from sfdia train), or its URL.")
@click.option("--scenario", "scenario_path", default=None, type=PathOrURL(dir_okay=False),
              metavar="FILE|URL",
              help="Scenario TOML (docs/evaluation.md); with --json. For many scenarios give "
                   "them as arguments with --out instead.")
@click.option("--json", "json_out", default=None, type=PathOrURL(dir_okay=False),
              metavar="FILE|URL",
              help="Result file to write (sfdia-evaluation/1; a [sweep] scenario: sfdia-sweep/1, "
                   "with its cell table as CSV beside it).")
@click.option("--out", "out_dir", default=None, type=PathOrURL(file_okay=False),
              metavar="DIR|URL",
              help="Many scenarios: the folder of their results, OUT/<name>.json per scenario "
                   "file <name>.toml (a sweep: and OUT/<name>.csv).")
@click.option("--summary", "summary_path", default=None, type=PathOrURL(dir_okay=False),
              metavar="FILE|URL",
              help="Many scenarios: also write one row per scenario (status, cases, detected, "
                   "isolated, false accommodations, output) to this JSON file "
                   "(sfdia-evaluate-batch/1).")
@click.option("--plots", "plots_dir", default=None, type=PathOrURL(file_okay=False),
              metavar="DIR|URL",
              help="Directory for PNG plots per monitored sensor (a sweep: per swept sensor); "
                   "many scenarios: PLOTS/<name>/.")
@click.option("--cases", "cases_dir", default=None, type=PathOrURL(file_okay=False),
              metavar="DIR|URL",
              help="Sweep only: also write each case's result (sfdia-evaluation/1) here; many "
                   "scenarios: CASES/<name>/.")
@click.option("--max-delay-s", "max_delay_s", default=None, type=float,
              help="Sweep only: a case counts as detected only if accommodated within this "
                   "many seconds of the onset (overrides the [sweep] table's max_delay_s).")
@click.option("--workers", default=None, type=int, metavar="N",
              help="A sweep or many scenarios: threads of this process for batch replays "
                   "(default: a sweep's on the cores, many scenarios one at a time; a closed "
                   "loop holds the GIL); with --processes: N worker processes of a local Dask "
                   "cluster (docs/fleet.md).")
@click.option("--processes", is_flag=True, default=False,
              help="A sweep or many scenarios: run the cases on a local Dask cluster of "
                   "--workers N worker processes (closed loops too), instead of threads of "
                   "this process.")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="A sweep or many scenarios: run the cases on a running Dask cluster "
                   "(tcp://HOST:8786; default $DASK_SCHEDULER_ADDRESS when set and --workers "
                   "is not given; docs/fleet.md).")
@storage_option
def command(scenarios, model_dir, scenario_path, json_out, out_dir, summary_path, plots_dir,
            cases_dir, max_delay_s, workers, processes, scheduler, storage_items) -> None:
    """Run SCENARIO through MODEL and score detection, isolation and accommodation.

    One scenario: --scenario FILE.toml --json OUT.json. Many: give the scenario files (or
    folders of *.toml, or quoted glob patterns) as SCENARIOS with --out DIR; their cases share
    one execution layer, each result is written as its scenario completes, a scenario that
    fails is reported and the others go on (exit status 2 at the end), and a table per
    scenario closes the run (docs/evaluation.md, "Many scenarios").

    A closed-loop plant scenario also scores the engine against its baseline run and
    validates the run against its reference cycle with the 40 CFR 1065.514 regressions
    (docs/cycle-statistics.md). A scenario with a [sweep] table runs a grid of one-fault cases
    instead and writes a sweep summary (docs/evaluation.md, "Sweeps"). Hand-backs outside the
    training domain are printed and written to the result file (hand_backs).

    The model, the scenario files, a scenario's [data] file (a relative one from the scenario's
    own folder or URL prefix) and every output may be fsspec URLs (s3://, gs://, az://,
    file://; docs/fleet.md): inputs are fetched, outputs written locally and uploaded whole.

    \f
    Long on purpose: a click command, one parameter per option (click's convention), each
    checked and turned into the library's arguments here."""
    use_storage_options(storage_items)
    from sfdia.errors import ConfigError
    from sfdia.evaluation.pipeline import evaluate
    from sfdia.evaluation.results import write_result
    from sfdia.evaluation.scenario import load_scenario
    from sfdia.training import load_model

    if scenario_path is not None and scenarios:
        raise ConfigError("--scenario and SCENARIOS: give one scenario with --scenario, or "
                          "several as arguments")
    if len(scenarios) == 1 and json_out is not None:
        scenario_path = str(scenarios[0])  # one scenario as an argument, with --json: as before
        scenarios = ()
    if scenarios:
        if json_out is not None:
            raise ConfigError(f"--json: one scenario's result file; for {len(scenarios)} "
                              "scenarios give a folder with --out DIR")
        if out_dir is None:
            raise ConfigError("SCENARIOS: give the folder of their results with --out DIR")
        _check_layer_options(workers, processes, scheduler)
        _batch(scenarios, model_dir, out_dir, summary_path, plots_dir, cases_dir, max_delay_s,
               workers, processes, scheduler)
        return
    if scenario_path is None:
        raise ConfigError("no scenario: give --scenario FILE.toml --json OUT.json, or "
                          "scenario files with --out DIR")
    _check_one_scenario(json_out, out_dir, summary_path, plots_dir, cases_dir, max_delay_s)
    _check_layer_options(workers, processes, scheduler)
    model = load_model(model_dir)
    scn = load_scenario(scenario_path, names=model.config.names, ranges=model.ranges())
    inputs = [scenario_path, scn.file, *_model_files(model_dir)]
    check_not_input(json_out, inputs, "--json")
    if scn.sweep is not None:
        _sweep(model, model_dir, scn, scenario_path, json_out, plots_dir, cases_dir, max_delay_s,
               workers, processes, scheduler)
        return
    for opt, v in (("--cases", cases_dir), ("--max-delay-s", max_delay_s),
                   ("--workers", workers), ("--processes", processes or None),
                   ("--scheduler", scheduler)):
        if v is not None:
            raise ConfigError(f"{opt}: only for a scenario with a [sweep] table; "
                              f"{scenario_path} has none")
    with progress_bar("scenario") as upd:
        run = evaluate(model, scn, model_path=model_dir, progress=upd)
    write_result(json_out, run.result)
    _print_result(run.result, model)
    if plots_dir:
        from sfdia.evaluation.plots import write_plots

        paths = write_plots(run.trace, plots_dir, true_values=run.truth, faults=list(scn.faults),
                            units={s.name: s.unit for s in model.config.sensors})
        console.print(f"{len(paths)} plots written to {plots_dir}")
    console.print(f"result written to {json_out}")

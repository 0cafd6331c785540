"""``sfdia simulate``: run the built-in engine over a cycle and write a data file.

The table holds the nine sensor channels (``hdde9`` names and units), their true values
(``<name>_true``), actuator commands, torque, power, fuel flow and the emission proxies, with units;
Parquet, CSV or MF4 by the suffix of ``--out``. Optional failures (``--fault``, repeatable, or a
scenario TOML's ``[[fault]]`` tables) are injected between the sensors and the EMS, so the controller
acts on the faulty reading: the seed's "failure without SFDIA". ``amplitude_pct_range`` percentages
refer to the sensor ranges of the ``hdde9`` configuration.
"""

from __future__ import annotations

import math
import time
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

import click

from sfdia.cli.common import check_not_input, check_output
from sfdia.cli.simulate_bus import bus_options
from sfdia.errors import ConfigError
from sfdia.io.suffixes import WRITABLE_SUFFIXES
from sfdia.rates import SIMULATE_RATE, check_rate

if TYPE_CHECKING:
    from sfdia.faults import Fault

OUT_SUFFIXES = WRITABLE_SUFFIXES
#: the longest run simulated in one go (the table is held in memory: ~40 columns a sample)
MAX_SAMPLES = 10_000_000


def _read_toml(p: Path, missing: str) -> dict:
    """The TOML document of ``p``; one clear error (``missing`` when there is no such file)."""
    if not p.is_file():
        raise ConfigError(missing)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None


def _faults(specs: tuple[str, ...], names: list[str]) -> list[tuple[str, Fault]]:
    """(where, fault) from ``SENSOR:MODE:START[:AMPLITUDE][:k=v]`` shorthands or scenario TOML
    files; every fault's sensor is one of ``names``."""
    if not specs:
        return []
    from sfdia import faults as F  # written alongside the plant; imported only when used

    out: list[tuple[str, Fault]] = []
    for s in specs:
        if s.lower().endswith(".toml"):
            p = Path(s)
            doc = _read_toml(p, f"--fault {s}: no such scenario file")
            entries = doc.get("fault", [])
            if not isinstance(entries, list) or not entries:
                raise ConfigError(f"{p}: no [[fault]] tables")
            for k, d in enumerate(entries):
                where = f"{p}: fault[{k}]"
                out.append((where, F.fault_from_dict(d, where)))
        else:
            out.append((f"--fault {s}", F.parse_fault_spec(s)))
    for where, f in out:
        if f.sensor not in names:
            raise ConfigError(f"{where}: unknown sensor {f.sensor!r}; allowed: {', '.join(names)}")
    return out


@click.command("simulate")
@click.option("--cycle", default="whtc", show_default=True,
              help="whtc, training, validation, steady, ramps, urban, highway, warmup, or a CSV "
                   "file (time_s, speed_rpm, torque_nm[, motoring, ambient_c, ambient_kpa]).")
@click.option("--rate-hz", type=float, default=10.0, show_default=True, help="Output rate.")
@click.option("--duration-s", type=float, default=None,
              help="Length: truncates the WHTC / a file, sets the length of generated cycles "
                   f"(at most {MAX_SAMPLES:,} samples at --rate-hz).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the generated cycle, sensor noise and fault noise.")
@click.option("--ambient-c", type=float, default=None,
              help="Constant ambient temperature [degC] (default: the cycle's schedule, or 25).")
@click.option("--ambient-kpa", type=float, default=None,
              help="Constant ambient pressure [kPa] (default: the cycle's schedule, or 101.3).")
@click.option("--variant", default="nominal", show_default=True,
              help="Engine: nominal, aged, fouled_egr, worn_pumps, low_turbo_eff, offsets, "
                   "random:SEED, or several joined with '+'.")
@click.option("--cold-start", is_flag=True, help="Start soaked at ambient (else hot).")
@click.option("--stop-s", type=float, default=None,
              help="A warm restart: the hot engine stood switched off this long before the run "
                   "and cooled toward ambient meanwhile (docs/plant.md, \"Starts\"; 0: hot, "
                   "inf: the same as --cold-start).")
@click.option("--hot", is_flag=True,
              help="Keep the engine warm throughout: drop the cycle's soak (cold start) events, "
                   "as in the seed's test cell.")
@click.option("--quantise", is_flag=True, help="Round the sensor readings to J1939 resolutions.")
@click.option("--no-noise", is_flag=True, help="Sensors without measurement noise.")
@click.option("--fault", "fault_specs", multiple=True,
              help="Failure injected before the EMS: SENSOR:MODE:START[:AMPLITUDE][:key=value], "
                   "e.g. BP:step:200:107.085, CT:open:900:end_s=1000 (electrical modes: open, "
                   "short_gnd, short_supply, supply_shift; docs/electrical.md), or a scenario TOML "
                   "with [[fault]] tables. Repeatable.")
@click.option("--ems-range-check", is_flag=True,
              help="The EMS's own out-of-range voltage check on BP, CT and FP (the seed's limits): "
                   "FMI 3/4 in the ems_fmi_* columns and a substitute value while out of range "
                   "(docs/electrical.md). Default off.")
@click.option("--population", "population", default=None, metavar="N|FILE.toml",
              help="A fleet in one table: N engines of the production spread and aging states, "
                   "each run on a point of an ambient grid from a hot or a cold start, or a TOML "
                   "file with a [population] table (docs/fleet-training.md). --cycle (a comma "
                   "list: a mix, one per run in turn), --duration-s (per run) and --seed apply "
                   "to it.")
@click.option("--out", "out_path", required=False, type=click.Path(dir_okay=False),
              help="Output file: .parquet, .csv or .mf4 (optional with --interface).")
@bus_options
@click.pass_context
def command(ctx: click.Context, cycle: str, rate_hz: float, duration_s: float | None, seed: int,
            ambient_c: float | None, ambient_kpa: float | None, variant: str, cold_start: bool,
            stop_s: float | None, hot: bool, quantise: bool, no_noise: bool, fault_specs: tuple[str, ...],
            ems_range_check: bool, population: str | None, out_path: str | None,
            **bus_kw) -> None:
    """Run the built-in engine model over a cycle and write a data file.

    \f
    Long on purpose: a click command, one parameter per option (click's convention), each checked
    and turned into the library's arguments here."""
    from sfdia.cli.common import console, progress_bar
    from sfdia.cli.simulate_bus import run_on_bus, wants_bus

    if population is not None:
        _population(ctx, population, cycle, rate_hz, duration_s, seed, quantise, no_noise,
                    out_path, bus_kw)
        return

    if out_path is None and not wants_bus(bus_kw):
        raise ConfigError("--out is required (or --interface and --channel to publish on a bus)")
    out = Path(out_path) if out_path is not None else None
    if out is not None and out.suffix.lower() not in OUT_SUFFIXES:
        raise ConfigError(f"--out {out}: unsupported file type {out.suffix or '(none)'!r}; "
                          f"allowed: {', '.join(OUT_SUFFIXES)}")
    check_rate(rate_hz, limit=SIMULATE_RATE)
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"--duration-s: expected a positive number of seconds, got {duration_s}")
    if duration_s is not None and duration_s * rate_hz > MAX_SAMPLES:
        # the whole run is held in memory: a typo (1e9 s) must not exhaust it
        raise ConfigError(f"--duration-s {duration_s:g}: {duration_s * rate_hz:.3g} samples at "
                          f"{rate_hz:g} Hz; at most {MAX_SAMPLES:,} (split a longer run)")
    if out is not None:
        check_output(out, "--out")
        check_not_input(out, [cycle if cycle.lower().endswith(".csv") else None,
                              *(f for f in fault_specs if f.lower().endswith(".toml"))], "--out")
    from sfdia.plant import EngineSimulator, summarize
    from sfdia.plant.simulator import run_open_loop
    from sfdia.signals import load_config

    hdde9 = load_config("hdde9")
    ranges = {s.name: s.span for s in hdde9}
    labelled = _faults(fault_specs, hdde9.names)
    faults = [f for _, f in labelled]
    if hot and cold_start:
        raise ConfigError("--hot and --cold-start exclude each other")
    if stop_s is not None and hot:
        raise ConfigError("--stop-s and --hot exclude each other (--hot keeps the engine warm "
                          "throughout)")
    if stop_s is not None and cold_start:
        raise ConfigError("--stop-s and --cold-start exclude each other (a cold start is a stop "
                          "long enough to soak: --stop-s inf)")
    if stop_s is not None and not stop_s >= 0:
        raise ConfigError(f"--stop-s: expected a number of seconds ≥ 0, got {stop_s}")
    t0 = time.perf_counter()
    cyc: object = cycle
    if hot:
        import dataclasses

        from sfdia.plant import make_cycle

        cyc = dataclasses.replace(make_cycle(cycle, seed=seed, duration_s=duration_s), soak_s=())
        duration_s = None
    sim = EngineSimulator(cyc, rate_hz, variant, ambient_c, ambient_kpa, seed, not no_noise,
                          quantise, cold_start, duration_s=duration_s,
                          ems_range_check=ems_range_check, stop_s=stop_s)
    run_s = sim.n_samples / sim.rate_hz
    for where, f in labelled:
        if not 0.0 <= f.start_s < run_s:
            raise ConfigError(f"{where}: start_s {f.start_s:g} s is outside the run, which lasts "
                              f"{run_s:g} s")
    if wants_bus(bus_kw):  # the engine on a CAN bus in real time (sfdia.cli.simulate_bus)
        run_on_bus(sim, faults, bus_kw, out)
        return
    with progress_bar("simulate", sim.n_samples) as update:
        table = run_open_loop(sim, faults or None, fault_ranges=ranges,
                              progress=lambda k, n: update(k, n, ""))
    elapsed = time.perf_counter() - t0
    from sfdia.io.formats import write_table

    write_table(table, out)
    s = summarize(table)
    console.print(
        f"{out}: {len(table)} samples, {s['duration_s']:.0f} s at {rate_hz:g} Hz, "
        f"cycle {table.meta['cycle']}, engine {table.meta['variant']['name']}"
        + (f", {len(faults)} fault(s)" if faults else "")
        + f" ({elapsed:.1f} s)"
    )
    console.print(
        f"work {s['work_kwh']:.2f} kWh, BSFC {s['bsfc_g_kwh']:.0f} g/kWh, NOx "
        f"{s['nox_g_kwh']:.2f} CO {s['co_g_kwh']:.2f} HC {s['hc_g_kwh']:.3f} g/kWh (proxies), "
        f"torque tracking RMS {s['torque_rms_err_nm']:.0f} Nm ({s['torque_rms_err_pct']:.1f} %)"
    )
    console.print(
        "ranges: " + ", ".join(f"{n} {s[n + '_min']:.0f}–{s[n + '_max']:.0f}"
                               for n in ("BP", "CT", "FP", "OP", "OT", "BT", "AT"))
    )
    if ems_range_check:
        from sfdia.electrical import range_events

        ev = [f"{n} FMI {e['fmi']} {e['start_s']:g}–{e['end_s']:g} s"
              for n, c in sim.ems_fault_codes().items() for e in range_events(table.t, c)]
        console.print("EMS range check: " + (", ".join(ev) if ev else "no out-of-range voltage"))


def _population(ctx: click.Context, spec: str, cycle: str, rate_hz: float,
                duration_s: float | None, seed: int, quantise: bool, no_noise: bool,
                out_path: str | None, bus_kw: dict) -> None:
    """``--population``: a fleet of engines simulated and joined into one table."""
    from click.core import ParameterSource

    from sfdia.cli.common import console, progress_bar
    from sfdia.cli.simulate_bus import wants_bus
    from sfdia.plant.population import Population, simulate_population

    given = {k for k in ("variant", "ambient_c", "ambient_kpa", "cold_start", "stop_s", "hot",
                         "fault_specs", "ems_range_check")
             if ctx.get_parameter_source(k) not in (ParameterSource.DEFAULT, None)}
    if given or wants_bus(bus_kw):
        flags = sorted("--" + k.replace("_specs", "").replace("_", "-") for k in given)
        raise ConfigError(f"--population sets the engines, ambients and starts itself; "
                          f"{', '.join(flags) or 'a bus'} cannot be combined with it")
    if out_path is None:
        raise ConfigError("--population needs --out")
    out = Path(out_path)
    if out.suffix.lower() not in OUT_SUFFIXES:
        raise ConfigError(f"--out {out}: unsupported file type {out.suffix or '(none)'!r}; "
                          f"allowed: {', '.join(OUT_SUFFIXES)}")
    check_rate(rate_hz, limit=SIMULATE_RATE)
    doc: dict = {}
    if spec.lower().endswith(".toml"):
        p = Path(spec)
        full = _read_toml(p, f"--population {spec}: no such file")
        if not isinstance(full.get("population"), dict):
            raise ConfigError(f"{p}: no [population] table")
        doc = dict(full["population"])
        where = f"{p}: [population]"
        check_not_input(out, [spec], "--out")
    else:
        try:
            doc = {"engines": int(spec)}
        except ValueError:
            raise ConfigError(f"--population {spec!r}: expected a number of engines or a .toml "
                              "file with a [population] table") from None
        where = "--population"
    if ctx.get_parameter_source("cycle") is not ParameterSource.DEFAULT:
        # else the population's (a seeded training cycle), not the WHTC; a comma list: a mix
        doc["cycle"] = [c.strip() for c in cycle.split(",")] if "," in cycle else cycle
    if duration_s is not None:
        doc["run_s"] = duration_s
    if ctx.get_parameter_source("seed") is not ParameterSource.DEFAULT:
        doc["seed"] = seed
    pop = Population.from_dict(doc, where)
    from sfdia.plant.cycles import make_cycle

    for c in pop.cycles:  # an unknown cycle or a bad file fails before any run
        make_cycle(c, seed=0, duration_s=60.0)
    check_output(out, "--out")
    t0 = time.perf_counter()
    with progress_bar("population", pop.n_runs) as update:
        table = simulate_population(pop, rate_hz, sensor_noise=not no_noise, quantise=quantise,
                                    progress=lambda k, n, lab: update(k, n, lab))
    from sfdia.io.formats import write_table

    write_table(table, out)
    which = (f"{pop.engines} engines" if pop.spread or any(a > 0 for a in pop.aging)
             else "the nominal engine")
    plural = "s" if len(pop.cycles) > 1 else ""
    console.print(
        f"{out}: {pop.n_runs} runs of {which}, {pop.hours:.2f} h at {rate_hz:g} Hz "
        f"({len(table)} samples) on the {pop.cycle_label()} cycle{plural}, ambient "
        f"{min(pop.ambient_c):g}…"
        f"{max(pop.ambient_c):g} °C and {min(pop.ambient_kpa):g}…{max(pop.ambient_kpa):g} kPa, "
        f"{'/'.join(pop.starts)} starts"
        + (f" and warm restarts after {', '.join(f'{v:g}' for v in pop.stops_s)} s stops"
           if pop.stops_s else "")
        + f" ({time.perf_counter() - t0:.1f} s)")

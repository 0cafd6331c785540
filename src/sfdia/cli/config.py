"""``sfdia config --from-log LOG [-o OUT.toml]``: a sensor configuration of what a CAN log carries.

Every parameter of the J1939 database (sfdia's DBC, or ``--dbc``) whose group is in the log is
surveyed: its sender, share of valid values, range. The configuration takes the available,
moving sensors, monitors the first three of the sensors the engine controller acts on (boost
pressure, coolant temperature, fuel delivery pressure, oil pressure, intake manifold
temperature, …) and trusts the rest, operating point first (the rule:
:mod:`sfdia.j1939.logconfig`, docs/real-data.md). ``--monitor`` / ``--trust`` / ``--exclude`` name
sensors (short name, DBC signal name or SPN) to override it. The TOML is written atomically,
headed by comments listing every parameter of the log and why it was left out; the
configuration feeds ``sfdia convert``, ``train``, ``tune`` and ``validate`` (``--config``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import click

from sfdia.cli.common import check_not_input, check_output
from sfdia.errors import ConfigError


@click.command("config")
@click.option("--from-log", "log", required=True,
              type=click.Path(dir_okay=False, path_type=Path),
              help="CAN log to build the configuration from (.log candump, .asc, .blf, .trc, "
                   "bus-logging .mf4).")
@click.option("--out", "-o", "out", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Configuration file to write (.toml); default: print it.")
@click.option("--monitor", multiple=True, metavar="NAME[,NAME]",
              help="Sensors to monitor (short name, DBC signal name or SPN), instead of the rule's "
                   "choice; repeatable.")
@click.option("--trust", multiple=True, metavar="NAME[,NAME]",
              help="Sensors to trust (estimator inputs), instead of the rule's choice; "
                   "repeatable.")
@click.option("--exclude", multiple=True, metavar="NAME[,NAME]",
              help="Parameters to leave out whatever the rule says; repeatable.")
@click.option("--max-monitored", type=int, default=3, show_default=True,
              help="Sensors the rule monitors at most.")
@click.option("--max-trusted", type=int, default=12, show_default=True,
              help="Trusted inputs the rule takes at most.")
@click.option("--min-valid", type=float, default=90.0, show_default=True, metavar="PCT",
              help="A sensor needs valid values in at least this share of its frames (%).")
@click.option("--min-steps", type=float, default=5.0, show_default=True,
              help="A sensor must move over at least this many steps (resolution, or 0.05 % of "
                   "its J1939 range if coarser) in the log; fewer is 'steady'.")
@click.option("--name", default=None, help="Configuration name (default: the log's stem).")
@click.option("--channel", default=None,
              help="Only this bus channel of a multi-channel log.")
@click.option("--dbc", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="J1939 DBC to survey with instead of sfdia's own (signals need an SPN "
                   "attribute; the other commands then need the same --dbc).")
@click.option("--json", "as_json", is_flag=True,
              help="Print the survey (every parameter, its role or why it has none) as JSON.")
@click.option("--quiet", "-q", is_flag=True, help="Print only errors.")
def command(log: Path, out: Path | None, monitor: tuple[str, ...], trust: tuple[str, ...],
            exclude: tuple[str, ...], max_monitored: int, max_trusted: int, min_valid: float,
            min_steps: float, name: str | None, channel: str | None, dbc: Path | None,
            as_json: bool, quiet: bool) -> None:
    """Build a sensor configuration from what a CAN log carries.

    \f
    Long on purpose: a click command, one parameter per option (click's convention), each checked
    and turned into the library's arguments here."""
    from rich.console import Console

    from sfdia.io.atomic import atomic_path
    from sfdia.j1939.codec import J1939Codec
    from sfdia.j1939.logconfig import config_from_log, config_toml

    if not 0 < min_valid <= 100:
        raise ConfigError(f"--min-valid {min_valid}: expected a percentage in (0, 100]")
    if out is not None:
        if out.suffix.lower() != ".toml":
            raise ConfigError(f"--out {out}: a configuration is a .toml file")
        check_output(out, "--out")
        check_not_input(out, [log, dbc], "--out")
    codec = J1939Codec(dbc) if dbc is not None else None
    cfg, cands = config_from_log(
        log, name=name, codec=codec, channel=channel, monitor=monitor, trust=trust,
        exclude=exclude, min_valid=min_valid / 100.0, min_steps=min_steps,
        max_monitored=max_monitored, max_trusted=max_trusted)
    text = config_toml(cfg, cands, str(log))
    if as_json:
        click.echo(json.dumps({"config": cfg.to_dict(), "survey": [c.to_dict() for c in cands]},
                              indent=2))
    elif out is None:
        click.echo(text)
    if out is not None:
        with atomic_path(out) as tmp:
            Path(tmp).write_text(text, encoding="utf-8")
    # the summary goes with a written file; printed TOML or JSON stays alone on stdout
    quiet = quiet or bool(os.environ.get("SFDIA_QUIET")) or out is None
    console = Console(stderr=True, quiet=quiet)
    console.print(f"{out}: {len(cfg)} sensors from {log}", highlight=False)
    console.print(f"  monitored: {', '.join(cfg.monitored)}", highlight=False)
    console.print(f"  trusted:   {', '.join(cfg.trusted)}", highlight=False)
    left = [c for c in cands if c.role is None and c.valid]
    if left:
        from collections import Counter

        why = Counter(c.why.split(":")[0].split(" (")[0] for c in left)
        console.print(f"  {len(left)} more with values left out ("
                      + ", ".join(f"{k}: {n}" for k, n in why.most_common())
                      + f"), each listed with its reason at the top of {out}", highlight=False)
    console.print(f"next: sfdia convert {log} --config {out} --out TABLE.parquet, then sfdia "
                  f"train (docs/real-data.md)", highlight=False)

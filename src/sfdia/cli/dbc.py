"""``sfdia dbc --out OUT.dbc``: a DBC of what ``sfdia run`` publishes, for loggers and tools.

The file describes the frames sfdia sends under its own source address in monitor mode: the
validated parameter groups of the configuration's monitored sensors, DM1 (active DTCs), DM2
(previously active, on request) and its address claim (:mod:`sfdia.j1939.published`). The
sensors come from ``--model`` (its configuration) or ``--config``. See ``docs/realtime.md``.
"""

from __future__ import annotations

from pathlib import Path

import click

from sfdia.cli.common import check_output, parse_address
from sfdia.errors import ConfigError


@click.command("dbc")
@click.option("--out", "-o", "out", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="The DBC file to write (.dbc).")
@click.option("--model", "model_dir", default=None, type=click.Path(file_okay=False),
              help="A model directory: its configuration's monitored sensors.")
@click.option("--config", "config_name", default=None,
              help="A sensor configuration (built-in name or .toml file) instead of --model.")
@click.option("--source-address", "sa", default="0x80", show_default=True,
              help="sfdia's source address in the frame identifiers (as `sfdia run "
                   "--source-address`).")
@click.option("--priority", type=click.IntRange(0, 7), default=6, show_default=True,
              help="J1939 priority in the identifiers (sfdia run sends at 6).")
def command(out: Path, model_dir: str | None, config_name: str | None, sa: str,
            priority: int) -> None:
    """Write a DBC of the J1939 frames sfdia publishes (validated groups, DM1, DM2, address
    claim) for CANalyzer-type tools, loggers and cantools."""
    from sfdia.j1939.published import published_groups, write_published_dbc

    if (model_dir is None) == (config_name is None):
        raise ConfigError("give one of --model DIR or --config NAME|FILE")
    if out.suffix.lower() != ".dbc":
        raise ConfigError(f"--out {out}: expected a .dbc file name")
    check_output(out, "--out")
    if model_dir is not None:
        from sfdia.training import load_model

        cfg = load_model(model_dir).config
    else:
        from sfdia.signals import load_config

        cfg = load_config(config_name)
    address = parse_address(sa)
    assert address is not None
    write_published_dbc(out, cfg, sa=address, priority=priority)
    groups = published_groups(cfg)
    names = ", ".join(f"{p[0][1].message} ({', '.join(s for s, _ in p)})" for p in groups.values())
    click.echo(f"wrote {out}: from source address {address:#04x}: {names}; DM1, DM2, "
               "Address Claimed")

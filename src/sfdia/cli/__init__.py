"""The ``sfdia`` command: one group, one module per sub-command.

Each sub-command lives in ``sfdia/cli/<name>.py`` and exposes a ``click.Command`` named ``command``;
modules are imported only when their command runs, so ``sfdia --help`` stays fast and a slow import
(numba, matplotlib) is paid only by the commands that need it.

User mistakes raise :class:`sfdia.errors.SfdiaError`; they are printed as one line and the command
exits with status 2. Ctrl-C exits with 130.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

import click

from sfdia import __version__
from sfdia.errors import SfdiaError

# name -> (module, one-line help). Order is the order shown in --help.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("sfdia.cli.demo", "The seed's whole experiment on the built-in engine, with a report."),
    "simulate": ("sfdia.cli.simulate", "Run the built-in engine model and write a data file."),
    "train": ("sfdia.cli.train", "Fit the estimator banks on fault-free data into a model directory."),
    "tune": ("sfdia.cli.tune", "Calibrate the thresholds of a model on fault-free validation data."),
    "evaluate": ("sfdia.cli.evaluate", "Run a scenario (data + injected faults) and score the scheme."),
    "validate": ("sfdia.cli.validate", "Apply a model to recorded logs: validated signals, episodes, fault codes."),
    "config": ("sfdia.cli.config", "Build a sensor configuration from what a CAN log carries."),
    "convert": ("sfdia.cli.convert", "Convert a CAN log or a data file into a table of sensor channels."),
    "run": ("sfdia.cli.run", "Run the scheme in real time on a CAN bus (J1939 monitor or gateway) or a car's OBD-II port."),
    "ecu": ("sfdia.cli.ecu", "A simulated engine ECU answering OBD-II service 01 from a logged trip."),
    "info": ("sfdia.cli.info", "Show built-in configurations, a model directory, a data file or a CAN log."),
    "dbc": ("sfdia.cli.dbc", "Write a DBC of the J1939 frames sfdia publishes (validated groups, DM1)."),
}


class LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return [n for n, (mod, _) in COMMANDS.items() if importlib.util.find_spec(mod) is not None]

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        mod_name, _ = COMMANDS[name]
        if importlib.util.find_spec(mod_name) is None:
            return None
        return importlib.import_module(mod_name).command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(n, COMMANDS[n][1]) for n in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="sfdia")
def cli() -> None:
    """sfdia: sensor failure detection, isolation and accommodation for engines."""


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    try:
        # without standalone mode click returns a command's exit status (click.exceptions.Exit)
        rc = cli.main(args=argv, prog_name="sfdia", standalone_mode=False)
    except SfdiaError as exc:
        from sfdia.cli.common import error_line

        click.echo(f"sfdia: error: {error_line(exc)}", err=True)
        return 2
    except click.exceptions.Abort:
        click.echo("sfdia: interrupted", err=True)
        return 130
    except KeyboardInterrupt:
        click.echo("sfdia: interrupted", err=True)
        return 130
    except click.ClickException as exc:
        exc.show()
        return exc.exit_code
    except click.exceptions.Exit as exc:
        return exc.exit_code
    return rc if isinstance(rc, int) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""Pieces shared by the sub-commands: console, progress bars, option parsing helpers."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

import click
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from sfdia.errors import ConfigError, SfdiaError
from sfdia.rates import DATA_RATE, RateLimit

#: The command line's flag for each library parameter an error may name (``SfdiaError.param``
#: and ``refs``: a Python keyword or configuration key). A parameter not listed here has no flag
#: and is printed as the library names it.
FLAGS: dict[str, str] = {
    "sa": "--source-address",
    "source_address": "--source-address",
    "sensor_sa": "--sensor-address",
    "duration_s": "--duration-s",
    "status_log": "--status-log",
    "interface": "--interface",
    "channel": "--channel",
    "out_channel": "--out-channel",
    "rate_hz": "--rate-hz",
    "step_hz": "--step-hz",
    "stale_s": "--stale-s",
    "speed": "--speed",
    "silence": "--silence",
    "workers": "--workers",
    "scheduler": "--scheduler",
    "monitor": "--monitor",
    "trust": "--trust",
    "exclude": "--exclude",
    "max_trusted": "--max-trusted",
    "storage_options": "--storage-option",
}


def flag_of(param: str) -> str:
    """The flag that sets library parameter ``param`` (itself where there is none)."""
    return FLAGS.get(param, param)


def error_line(exc: SfdiaError) -> str:
    """The one line the command prints for ``exc``: its parameters named by their flags."""
    return exc.render(flag_of)


console = Console(stderr=False, highlight=False, width=None if sys.stdout.isatty() else 140)
err_console = Console(stderr=True, highlight=False)


def quiet() -> bool:
    return bool(os.environ.get("SFDIA_QUIET"))


@contextlib.contextmanager
def progress_bar(description: str, total: int | None = None
                 ) -> Iterator[Callable[[int, int, str], None]]:
    """A rich progress bar on a terminal; yields ``update(done, total, label)``. Silent when
    stderr is not a terminal (logs, CI) or SFDIA_QUIET is set."""
    if quiet() or not err_console.is_terminal:
        yield lambda done, total, label="": None
        return
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TextColumn("{task.fields[label]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                  console=err_console, transient=False) as prog:
        task = prog.add_task(description, total=total, label="")

        def update(done: int, tot: int, label: str = "") -> None:
            prog.update(task, completed=done, total=tot, label=label)

        yield update


def ci() -> bool:
    """Running under CI (``CI=true``, as CI services set it)."""
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


@contextlib.contextmanager
def fleet_progress(description: str, total: int) -> Iterator[Callable[[int, int], None]]:
    """The progress bar of a fleet run on stderr: tasks done and failed, throughput, elapsed
    time and ETA; yields ``update(done, failed)``. Silent when stderr is not a terminal, under CI
    (``CI=true``) or with SFDIA_QUIET."""
    if quiet() or ci() or not err_console.is_terminal:
        yield lambda done, failed: None
        return
    import time

    t0 = time.perf_counter()
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                  TextColumn("{task.completed}/{task.total} done"),
                  TextColumn("{task.fields[failed]}"), TextColumn("{task.fields[rate]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=err_console,
                  transient=False) as prog:
        task = prog.add_task(description, total=total, failed="", rate="")

        def update(done: int, failed: int) -> None:
            el = time.perf_counter() - t0
            rate = f"{done / el:.3g}/s" if el > 0 and done else ""
            prog.update(task, completed=done, failed=f"{failed} failed" if failed else "",
                        rate=rate)

        yield update


def check_output(path: str | Path, option: str, *, directory: bool = False) -> Path | str:
    """Check before any work that ``path`` can be written: a file (or, with ``directory``, a
    folder) whose nearest existing ancestor is a writable directory. Missing parent folders are
    fine (the writers create them). Raises one :class:`ConfigError` naming the option. A URL
    (``s3://…``): its protocol loads, it is not a folder (or a file, with ``directory``) and a
    probe object can be written there (:func:`sfdia.io.remote.check_writable`)."""
    from sfdia.io.remote import check_writable, is_url

    if is_url(path):
        try:
            check_writable(str(path), directory=directory)
        except SfdiaError as exc:
            raise ConfigError(f"{option} {exc.detail}") from None
        return path  # type: ignore[return-value]
    p = Path(path)
    if not directory and p.is_dir():
        raise ConfigError(f"{option} {p}: is a directory; give a file name")
    if directory and p.exists() and not p.is_dir():
        raise ConfigError(f"{option} {p}: exists and is not a directory")
    anc = p if directory else p.parent
    anc = anc if str(anc) else Path(".")
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise ConfigError(f"{option} {p}: {anc} is a file, not a directory")
    # access() says yes to root on read-only mounts and /proc: try for real
    try:
        fd, probe = tempfile.mkstemp(prefix=".sfdia-probe.", dir=anc)
    except OSError as exc:
        raise ConfigError(f"{option} {p}: cannot write in {anc} ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)
    return p


def check_not_input(out: str | Path, inputs: Iterable[str | Path | None], option: str) -> None:
    """``out`` must not be one of the input files, nor (for an output folder that is replaced
    whole, a model directory) contain one: an output never overwrites what the command reads.
    Local paths and URLs alike (a ``file://`` URL is the local file it names;
    :func:`sfdia.io.remote.identity`)."""
    from sfdia.io.remote import identity

    o = identity(out)
    below = o.rstrip("/") + "/"
    for i in inputs:
        if i is None:
            continue
        r = identity(i)
        if r == o or r.startswith(below):
            raise ConfigError(f"{option} {out} would overwrite the input {i}")


class PathOrURL(click.ParamType):
    """A command-line path that may also be an fsspec URL (``s3://b/k``, ``memory://…``): a URL
    is passed on as its text (``click.Path`` would check it as a local file); a local path is
    checked by ``click.Path(file_okay=…, dir_okay=…)`` exactly as before."""

    name = "path"

    def __init__(self, *, file_okay: bool = True, dir_okay: bool = True) -> None:
        self._local = click.Path(file_okay=file_okay, dir_okay=dir_okay)

    def convert(self, value, param, ctx):
        from sfdia.io.remote import is_url

        if isinstance(value, str) and is_url(value):
            return value
        return self._local.convert(value, param, ctx)


def expand_locations(args: Iterable[str]) -> list:
    """File arguments as locations (:mod:`sfdia.io.remote`): a local path as given (the shell
    expanded its globs), a :class:`~pathlib.Path`; a URL as given, or the files its glob pattern
    matches (quoted, so the shell left it alone), sorted. A pattern that matches nothing, an
    unknown protocol or a backend not installed is one error naming the URL."""
    from sfdia.io import remote

    out: list = []
    for a in args:
        loc = remote.location(a)
        out.extend(remote.expand(str(a)) if remote.is_url(loc) else [loc])
    return out


def check_remote_inputs(locs: Iterable, option: str = "") -> None:
    """Before any work: every URL among ``locs`` is an existing file (local paths are left to
    the readers, as before). One DataError naming the URL (and ``option``)."""
    from sfdia.io import remote

    for loc in locs:
        if remote.is_url(loc):
            try:
                remote.check_file(str(loc))
            except SfdiaError as exc:
                if not option:
                    raise
                raise type(exc)(f"{option} {exc.detail}") from None


def use_storage_options(items: Iterable[str]) -> None:
    """``--storage-option KEY=VALUE`` texts as the fsspec options of this process's URLs."""
    from sfdia.io import remote

    remote.set_storage_options(remote.parse_storage_options(items))


storage_option = click.option(
    "--storage-option", "storage_items", multiple=True, metavar="KEY=VALUE",
    help="An fsspec storage option for the URLs of this command (e.g. anon=true, "
         "endpoint_url=http://minio:9000, client_kwargs.region_name=eu-west-1; a JSON value or "
         "text); may be given several times. Credentials: the environment or fsspec's "
         "configuration (docs/fleet.md).",
)


def check_rate(rate_hz: float | None, option: str = "--rate-hz",
               limit: RateLimit = DATA_RATE) -> None:
    """A sample rate within ``limit`` (:mod:`sfdia.rates`; None: not given). ``option``: what the
    message names (the flag, or the file whose rate it is)."""
    if rate_hz is not None and not limit.allows(rate_hz):
        raise ConfigError(f"{option} {rate_hz:g}: expected a rate in Hz in {limit}")


def parse_floats(text: str | None, name: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ConfigError(f"--{name}: expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise ConfigError(f"--{name}: no values given")
    return vals


def parse_address(text: str | None, option: str = "--source-address") -> int | None:
    """A J1939 source address 0..253 given as ``128`` or ``0x80`` (None stays None)."""
    if text is None:
        return None
    try:
        v = int(str(text), 0)
    except ValueError:
        raise ConfigError(f"{option}: expected a number 0..253 (e.g. 128 or 0x80), got "
                          f"{text!r}") from None
    if not 0 <= v <= 253:
        raise ConfigError(f"{option}: expected 0..253, got {v}")
    return v


def parse_factors(text: str | None, option: str = "factor") -> float | dict[str, float] | None:
    """``1.15`` or ``BP=1.2,CT=1.15`` (sensors not named keep the method's default)."""
    if text is None:
        return None
    if "=" not in text:
        try:
            return float(text)
        except ValueError:
            raise ConfigError(f"{option}: expected a number or NAME=VALUE,..., got {text!r}") from None
    out = {}
    for part in text.split(","):
        k, _, v = part.partition("=")
        if not k.strip():
            raise ConfigError(f"{option} {part!r}: expected NAME=VALUE")
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise ConfigError(f"{option} {part!r}: expected NAME=VALUE") from None
    return out


config_option = click.option(
    "--config", "config_name", default="hdde9", show_default=True,
    help="Sensor configuration: a built-in name or a TOML file.",
)


def commissioning_lines(com: dict, what: str = "") -> list[str]:
    """The commissioning report (``Scheme.commissioning()``, a result's or a summary's
    ``commissioning`` block) as text lines: the corrections with their coverage, then warnings."""
    head = f"commissioning ({com['commission_s']:g} s after the warm-up{what}"
    if not com["applied"]:
        return [head + ", not finished: no correction)"]
    corr = ", ".join(
        f"{n} G <- {v['residual_bank']['a']:.4g} + {v['residual_bank']['b']:.4f}·G"
        + (f" (outside the stretch's range {100 * v['outside_share']:.0f} % of the time since)"
           if v.get("outside_share") else "")
        for n, v in com["sensors"].items())
    return [f"{head}, applied): {corr}"] + [f"  warning: {w}" for w in com.get("warnings", [])]


def install_stop_signals(runner) -> dict:
    """SIGINT / SIGTERM end a live run cleanly (``runner.stop()``; a second Ctrl-C interrupts at
    once). Returns the previous handlers, to restore; nothing outside the main thread."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}
    old = {}

    def handler(signum, frame):
        if runner.stop_event.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        runner.stop()

    for sig in (signal.SIGINT, signal.SIGTERM):
        old[sig] = signal.signal(sig, handler)
    return old

"""One exception family for everything a user can get wrong.

The command line prints a :class:`SfdiaError` as one line and exits with status 2; anything else is a
bug and is shown with its traceback.

An error about one parameter names it the way the library spells it: the Python keyword or the
configuration key (``duration_s``, ``sa``), given as ``param``; the message is then
``"<param>: <detail>"`` or, with the value, ``"<param> <value>: <detail>"``. Other parameters the
message mentions are written ``{name}`` in ``detail`` and listed in ``refs``. A front end that
spells parameters otherwise renders the same error with its own names
(:meth:`SfdiaError.render`): the command line maps ``duration_s`` to ``--duration-s``
(``sfdia.cli.common.FLAGS``), so the library never names a command-line flag and the command line
never shows a Python keyword for one of its flags.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable


def _plain(name: str) -> str:
    return name


class SfdiaError(Exception):
    """A problem with the user's input (file, configuration, argument), explained in the message.

    ``param``: the parameter the problem is with (a keyword or configuration key), or None;
    ``value``: the value given, shown after the name; ``refs``: other parameters the message
    mentions as ``{name}`` placeholders in ``message``. ``str(error)`` names them all as the
    library does; :meth:`render` with another spelling."""

    def __init__(self, message: str, *, param: str | None = None, value: object = None,
                 refs: Iterable[str] = ()) -> None:
        self.detail = message
        self.param = param
        self.value = None if value is None else str(value)
        self.refs = tuple(refs)
        super().__init__(self.render())

    def render(self, name_of: Callable[[str], str] = _plain) -> str:
        """The message with every parameter called ``name_of(param)`` (the CLI: its flag)."""
        detail = self.detail
        for r in self.refs:  # replaced, not str.format: the text may hold braces of its own
            detail = detail.replace("{" + r + "}", name_of(r))
        if self.param is None:
            return detail
        head = name_of(self.param) + (f" {self.value}" if self.value is not None else "")
        return f"{head}: {detail}"

    def __reduce__(self):
        # pickled across worker processes (sfdia.fleet) with its parameter; a subclass with a
        # constructor of its own is rebuilt from its arguments as usual
        if type(self).__init__ is not SfdiaError.__init__:
            return super().__reduce__()
        return (_rebuild, (type(self), self.detail, self.param, self.value, self.refs))


def _rebuild(cls: type[SfdiaError], detail: str, param: str | None, value: str | None,
             refs: tuple[str, ...]) -> SfdiaError:
    return cls(detail, param=param, value=value, refs=refs)


class ConfigError(SfdiaError):
    """A configuration file or value is invalid."""


class DataError(SfdiaError):
    """A data file is missing, malformed or does not fit what is asked of it."""


class ModelError(SfdiaError):
    """A model directory is missing, incomplete or does not fit the data."""

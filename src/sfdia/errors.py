"""One exception family for everything a user can get wrong.

The command line prints a :class:`SfdiaError` as one line and exits with status 2; anything else is a
bug and is shown with its traceback.
"""

from __future__ import annotations


class SfdiaError(Exception):
    """A problem with the user's input (file, configuration, argument), explained in the message."""


class ConfigError(SfdiaError):
    """A configuration file or value is invalid."""


class DataError(SfdiaError):
    """A data file is missing, malformed or does not fit what is asked of it."""


class ModelError(SfdiaError):
    """A model directory is missing, incomplete or does not fit the data."""

"""Errors a user can act on.

Every error meant for a person derives from :class:`UsdemoError`; the CLI prints
``usdemo: <message>`` on one line and exits non-zero, the GUI shows the message.
The message says what is wrong and what to do about it.
"""

from __future__ import annotations


class UsdemoError(Exception):
    """An error with a one-line, user-facing message."""

    exit_code = 2


class RecordingError(UsdemoError):
    """A recording file is missing, unreadable, of the wrong kind, or incomplete."""


class DeviceError(UsdemoError):
    """A device could not be opened, configured or read."""


class ConfigError(UsdemoError):
    """A configuration (rig file, training config, CLI option) is invalid."""


def describe(exc: BaseException) -> str:
    """The one line a user sees for an error: the message of ours, a labelled bug otherwise."""
    if isinstance(exc, UsdemoError):
        return str(exc)
    return f"internal error: {type(exc).__name__}: {exc} (see the log)"

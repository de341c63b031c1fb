"""Errors a user can act on.

Every error meant for a person derives from :class:`UsdemoError`; the CLI prints
``usdemo: <message>`` on one line and exits non-zero, the GUI shows the message.
The message says what is wrong and what to do about it.
"""

from __future__ import annotations

import errno
import re


class UsdemoError(Exception):
    """An error with a one-line, user-facing message."""

    exit_code = 2


class RecordingError(UsdemoError):
    """A recording file is missing, unreadable, of the wrong kind, or incomplete."""


class DeviceError(UsdemoError):
    """A device could not be opened, configured or read."""


class ConfigError(UsdemoError):
    """A configuration (rig file, training config, CLI option) is invalid."""


READ_ONLY = (errno.EROFS, errno.EACCES, errno.EPERM)


def _where(exc: OSError) -> str:
    """The file an OSError is about: its filename, or the name h5py puts in its message."""
    if exc.filename:
        return str(exc.filename)
    found = re.search(r"name = '([^']+)'", str(exc))
    return found.group(1) if found else ""


def describe_os_error(exc: OSError) -> str | None:
    """One line for the file-system errors a user causes and can fix (a read-only folder, a full disk),
    or None for any other OSError."""
    where = _where(exc)
    what = f" {where.replace(chr(92), '/').rsplit('/', 1)[-1]}" if where else ""  # the file's name: the line stays short
    if exc.errno in READ_ONLY:
        why = "read-only folder" if exc.errno == errno.EROFS else "permission denied"
        return (f"cannot write{what} ({why}): nothing was saved; open a study you can write to "
                "(Study > Open study…) or make this one writable")
    if exc.errno == errno.ENOSPC:
        return f"cannot write{what}: the disk is full, nothing more was saved; free some space, then try again"
    return None


def describe(exc: BaseException) -> str:
    """The one line a user sees for an error: the message of ours, a labelled bug otherwise."""
    if isinstance(exc, UsdemoError):
        return str(exc)
    if isinstance(exc, OSError):
        said = describe_os_error(exc)
        if said is not None:
            return said
    return f"internal error: {type(exc).__name__}: {exc} (see the log)"

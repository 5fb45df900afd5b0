"""Logging for the ``vpigeon`` process: configured only here, by the CLI entry point.

Libraries only call ``logging.getLogger(__name__)``; :func:`configure` (called
by :func:`vpigeon.cli.main`) installs one handler on the root logger that
writes to stderr:

- under systemd (``JOURNAL_STREAM`` names the device and inode of stderr)
  each line is ``<P>logger: message`` where ``P`` is the syslog priority, which
  journald turns into the entry's priority (``SyslogLevelPrefix=`` is on by
  default) and stamps with its own time, so no timestamp is written;
- otherwise ``HH:MM:SS LEVEL logger: message``.

The level comes from ``vpigeon --log-level LEVEL``; the default is
:data:`DEFAULT_LEVEL` (``info`` for the daemon, ``warning`` for the rest).
"""

from __future__ import annotations

import logging
import os
import sys

#: the log level of a command when ``--log-level`` is not given
DEFAULT_LEVEL = {"run": "info", "demo": "info"}
LEVELS = ("debug", "info", "warning", "error", "critical")
#: Python level -> syslog priority (sd-daemon(3) prefixes)
SYSLOG_PRIORITY = {logging.DEBUG: 7, logging.INFO: 6, logging.WARNING: 4, logging.ERROR: 3,
                   logging.CRITICAL: 2}


class _StderrHandler(logging.StreamHandler):
    """A stream handler on whatever ``sys.stderr`` is at emit time (tests swap it)."""

    def __init__(self):
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):  # StreamHandler.__init__ assigns it; always follow sys.stderr
        pass


class JournalFormatter(logging.Formatter):
    """``<priority>logger: message``, one prefix per line of the message (journald reads each)."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        prio = SYSLOG_PRIORITY.get(record.levelno, 6 if record.levelno < logging.WARNING else 3)
        return "\n".join(f"<{prio}>{line}" for line in text.splitlines() or [""])


def under_journal(environ=None, stream=None) -> bool:
    """True when stderr is systemd's journal stream (``JOURNAL_STREAM=dev:inode`` matches it)."""
    environ = os.environ if environ is None else environ
    value = environ.get("JOURNAL_STREAM", "")
    if not value:
        return False
    stream = sys.stderr if stream is None else stream
    try:
        dev, ino = (int(v) for v in value.split(":"))
        st = os.fstat(stream.fileno())
    except (ValueError, OSError, AttributeError):
        return True  # set but not comparable (e.g. a wrapped stream): trust the variable
    return (st.st_dev, st.st_ino) == (dev, ino)


def parse_level(name: str) -> int:
    """``"info"`` -> ``logging.INFO``; ValueError for anything not in :data:`LEVELS`."""
    if name.lower() not in LEVELS:
        raise ValueError(name)
    return getattr(logging, name.upper())


def configure(level: int, environ=None) -> logging.Handler:
    """Install the stderr handler on the root logger at ``level``; returns it (see :func:`remove`)."""
    handler = _StderrHandler()
    if under_journal(environ):
        handler.setFormatter(JournalFormatter("%(name)s: %(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s",
                                               datefmt="%H:%M:%S"))
    root = logging.getLogger()
    handler._vpigeon_previous_level = root.level
    root.addHandler(handler)
    root.setLevel(level)
    logging.captureWarnings(True)
    return handler


def remove(handler: logging.Handler) -> None:
    """Undo :func:`configure` (the CLI runs in-process in tests)."""
    root = logging.getLogger()
    root.removeHandler(handler)
    root.setLevel(getattr(handler, "_vpigeon_previous_level", logging.WARNING))
    logging.captureWarnings(False)

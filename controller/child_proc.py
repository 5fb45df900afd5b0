"""Child processes of the rig (content, tracking): start one, stop one.

Both children are ``python -m MODULE`` with shared-memory file descriptors
passed by number and a :mod:`multiprocessing.connection` on a socketpair for
commands and replies. The child's end of the socketpair is always the last
file-descriptor argument, after ``fds``; ``args`` follow it.
"""

from __future__ import annotations

import socket
import subprocess
import sys
from collections.abc import Sequence
from multiprocessing.connection import Connection

#: how long a child gets to leave after ``("close",)`` before it is killed (s)
STOP_TIMEOUT_S = 2.0


def spawn(module: str, fds: Sequence[int], args: Sequence[str] = ()) -> tuple[subprocess.Popen, Connection]:
    """Start ``python -m module FD... CONN_FD ARG...``; returns the process and the parent's connection.

    Parameters
    ----------
    module : str
        The child's module (it parses its ``argv`` in this order).
    fds : sequence of int
        File descriptors the child inherits, passed by number; a negative one
        is passed as given (the child's "none") and not inherited.
    args : sequence of str
        Further arguments after the connection's descriptor.
    """
    parent, child = socket.socketpair()
    try:
        proc = subprocess.Popen([sys.executable, "-m", module, *map(str, fds), str(child.fileno()), *args],
                                pass_fds=tuple(fd for fd in (*fds, child.fileno()) if fd >= 0), close_fds=True)
    except BaseException:
        parent.close()
        raise
    finally:
        child.close()
    return proc, Connection(parent.detach())


def stop(proc: subprocess.Popen, conn: Connection, timeout_s: float = STOP_TIMEOUT_S) -> None:
    """Ask the child to leave (``("close",)``), kill it after ``timeout_s``; close the connection."""
    if proc.poll() is None:
        try:
            conn.send(("close",))
            proc.wait(timeout_s)
        except (OSError, subprocess.TimeoutExpired):
            proc.kill()
            proc.wait(timeout_s)
    conn.close()

"""The X server's cookie for the rig's own X server unit (``vpigeon display xauth`` / ``wait``).

``systemd/vpigeon-x.service`` starts an X server with ``-auth FILE`` so that
only holders of the cookie in FILE may connect; :func:`write_xauthority`
writes that file (the ``.Xauthority`` format: a ``MIT-MAGIC-COOKIE-1`` entry
for display number ``N`` of family *local* with this host's name -- python-xlib
only matches those -- and the same cookie of family *wild*, which libX11 takes
for any host name), readable by the daemon's group. :func:`wait_for_display` is the unit's readiness
check: it returns once the server accepts a connection with the cookie.
"""

from __future__ import annotations

import grp
import os
import secrets
import socket
import struct
import time
from pathlib import Path

from controller.render.monitors import split_display
from vpigeon.errors import RenderError

FAMILY_LOCAL, FAMILY_WILD = 256, 0xFFFF
COOKIE_NAME = b"MIT-MAGIC-COOKIE-1"


def _field(data: bytes) -> bytes:
    return struct.pack(">H", len(data)) + data


def xauthority_entry(family: int, address: bytes, display_number: int, cookie: bytes) -> bytes:
    """One ``.Xauthority`` record: family, address, display number, auth name, auth data."""
    return (struct.pack(">H", family) + _field(address) + _field(str(display_number).encode())
            + _field(COOKIE_NAME) + _field(cookie))


def write_xauthority(path: str | Path, display: str, group: str | None = None) -> Path:
    """Write a fresh random cookie for ``display`` (":0") to ``path``, mode 0640 (group ``group``)."""
    base, _ = split_display(display)
    number = int(base.rsplit(":", 1)[1])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o640)
    with os.fdopen(fd, "wb") as fh:
        cookie = secrets.token_bytes(16)
        fh.write(xauthority_entry(FAMILY_LOCAL, socket.gethostname().encode(), number, cookie))
        fh.write(xauthority_entry(FAMILY_WILD, b"", number, cookie))
    os.chmod(tmp, 0o640)
    if group:
        try:
            os.chown(tmp, -1, grp.getgrnam(group).gr_gid)
        except KeyError:
            raise RenderError(f"group {group!r} does not exist", hint="create the daemon's user first "
                              "(systemd/install.sh does) or pass another --group") from None
    os.replace(tmp, path)
    return path


def wait_for_display(display: str, timeout_s: float = 20.0) -> float:
    """Block until the X server ``display`` accepts a connection (with ``$XAUTHORITY``); seconds waited."""
    from controller.render.monitors import _open_display

    start = time.monotonic()
    while True:
        try:
            _open_display(display).close()
            return time.monotonic() - start
        except RenderError as exc:
            if time.monotonic() - start > timeout_s:
                raise RenderError(f"the X server {display} did not accept a connection within "
                                  f"{timeout_s:g} s ({exc})",
                                  hint="journalctl -u vpigeon-x shows the X server's log") from None
            time.sleep(0.1)

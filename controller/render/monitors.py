"""The monitors of an X display: every X screen, every active RandR output, with EDID identity.

``vpigeon display list`` and the window target's monitor choice read them
here, through the X protocol (``python-xlib``), not through glfw: glfw opens
one X screen only (the one ``$DISPLAY`` names), so with ``Xvfb -screen 0 ...
-screen 1 ...`` (or a multi-screen Xorg layout) it cannot see ``:N.1``. This
module opens the display once and walks every screen; on each screen it lists
the RandR outputs that are connected and lit (they have a CRTC), the primary
first, the others in the server's order -- the order and the set glfw uses,
so the index within a screen matches glfw's. A screen without RandR counts as
one monitor of the screen's size.

Indices are global: screen 0's monitors first, then screen 1's, and so on.
``display.monitor`` takes an index, a name (the RandR output name, e.g.
``HDMI-1``), a qualified name (``:0.1/HDMI-1``: X screen and output, for
names that repeat across screens), or the EDID model name (``VIEWPixx``);
a name may be a unique case-insensitive substring.

Refresh rate: the current mode's pixel clock over its total pixels (exact,
e.g. 119.880 Hz, not glfw's integer); 0.0 when the server does not say
(Xvfb's modes have no timings).
"""

from __future__ import annotations

import dataclasses
import os
import re

from vpigeon.errors import RenderError

NO_DISPLAY_HINT = ("set DISPLAY to the rig's X server (e.g. DISPLAY=:0; for the installed service "
                   "see README \"Deploying on a rig PC\"), or run under Xvfb for tests "
                   "(apt-get install -y xvfb)")
_RR_CONNECTED = 0
_RR_INTERLACE, _RR_DOUBLESCAN = 0x10, 0x20
_EDID_HEADER = bytes([0, 255, 255, 255, 255, 255, 255, 0])


@dataclasses.dataclass(frozen=True)
class EdidInfo:
    """What a monitor's EDID block says about it (bytes 8-17 and the text descriptors)."""

    manufacturer: str  # three-letter PNP id, e.g. "DEL"
    product_code: int
    serial_number: int  # the 32-bit binary serial (0 = not given)
    name: str = ""  # descriptor 0xFC, e.g. "DELL U2415"
    serial_text: str = ""  # descriptor 0xFF
    year: int = 0  # year of manufacture

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class MonitorInfo:
    """One monitor: a lit RandR output of an X screen (or a whole screen without RandR).

    Attributes
    ----------
    index : int
        Global index (``vpigeon display list`` order).
    name : str
        RandR output name (``HDMI-1``; Xvfb: ``screen``).
    size_px : (int, int)
        Current mode, width x height.
    refresh_hz : float
        Current mode's refresh rate (0.0 = unknown).
    physical_size_mm : (int, int)
    position_px : (int, int)
        Top-left corner within its X screen.
    screen : int
        X screen number.
    display : str
        X display of that screen, e.g. ``":0.1"``.
    primary : bool
    output_id : int
        RandR output XID (0 without RandR).
    edid : EdidInfo or None
    """

    index: int
    name: str
    size_px: tuple[int, int]
    refresh_hz: float
    physical_size_mm: tuple[int, int]
    position_px: tuple[int, int]
    screen: int = 0
    display: str = ""
    primary: bool = False
    output_id: int = 0
    edid: EdidInfo | None = None

    @property
    def qualified_name(self) -> str:
        """``DISPLAY/NAME``, unique across screens (``:0.1/HDMI-1``)."""
        return f"{self.display}/{self.name}"

    def as_dict(self) -> dict:
        """JSON-ready facts (session metadata, ``display list --json``)."""
        out = dataclasses.asdict(self)
        out.update(size_px=list(self.size_px), physical_size_mm=list(self.physical_size_mm),
                   position_px=list(self.position_px), qualified_name=self.qualified_name,
                   edid=None if self.edid is None else self.edid.as_dict())
        return out


def parse_edid(blob: bytes) -> EdidInfo | None:
    """Identity from an EDID base block (128+ bytes), or None when it is not one."""
    blob = bytes(blob)
    if len(blob) < 128 or blob[:8] != _EDID_HEADER:
        return None
    word = (blob[8] << 8) | blob[9]
    maker = "".join(chr(64 + ((word >> shift) & 31)) for shift in (10, 5, 0))
    product = blob[10] | (blob[11] << 8)
    serial = int.from_bytes(blob[12:16], "little")
    texts = {}
    for start in range(54, 126, 18):  # four 18-byte descriptors
        block = blob[start:start + 18]
        if block[0] == 0 and block[1] == 0 and block[3] in (0xFC, 0xFF):
            texts[block[3]] = block[5:18].split(b"\n")[0].decode("ascii", "replace").strip()
    return EdidInfo(maker, product, serial, texts.get(0xFC, ""), texts.get(0xFF, ""),
                    1990 + blob[17] if blob[17] else 0)


def split_display(name: str) -> tuple[str, int]:
    """``"host:0.1"`` -> (``"host:0"``, 1); ``":0"`` -> (``":0"``, 0)."""
    match = re.fullmatch(r"(.*:\d+)(?:\.(\d+))?", name.strip())
    if match is None:
        raise RenderError(f"DISPLAY={name!r} is not an X display name like :0 or :0.1",
                          hint=NO_DISPLAY_HINT)
    return match.group(1), int(match.group(2) or 0)


def mode_refresh_hz(dot_clock: int, h_total: int, v_total: int, flags: int = 0) -> float:
    """Refresh rate of a RandR mode line (0.0 when it has no timings)."""
    if not (dot_clock and h_total and v_total):
        return 0.0
    rate = dot_clock / (h_total * v_total)
    if flags & _RR_DOUBLESCAN:
        rate /= 2.0
    if flags & _RR_INTERLACE:
        rate *= 2.0
    return float(rate)


def _open_display(name: str | None):
    name = name if name is not None else os.environ.get("DISPLAY", "")
    if not name:
        raise RenderError("no X display: DISPLAY is not set", hint=NO_DISPLAY_HINT)
    try:
        from Xlib import display as xdisplay
        from Xlib.error import DisplayError
    except ImportError as exc:
        raise RenderError(f"python-xlib is unusable: {exc}",
                          hint="pip install 'python-xlib>=0.33' into the rig's venv") from exc
    try:
        return xdisplay.Display(name)
    except (DisplayError, OSError, ValueError) as exc:
        raise RenderError(f"cannot open the X display {name!r} ({exc})", hint=NO_DISPLAY_HINT) from None


def list_monitors(display: str | None = None) -> list[MonitorInfo]:
    """Every monitor of every screen of X display ``display`` (default ``$DISPLAY``).

    Raises :class:`RenderError` (with what to set) when no X server is reachable.
    """
    d = _open_display(display)
    base, _ = split_display(d.get_display_name())
    try:
        found: list[MonitorInfo] = []
        has_randr = d.has_extension("RANDR")
        for screen in range(d.screen_count()):
            rows = _screen_monitors(d, screen, f"{base}.{screen}") if has_randr else []
            whole = _whole_screen(d, screen, f"{base}.{screen}")
            if not rows:
                rows = [whole]
            elif len(rows) == 1 and rows[0].physical_size_mm == (0, 0):  # e.g. Xvfb: the screen's mm
                rows = [dataclasses.replace(rows[0], physical_size_mm=whole.physical_size_mm)]
            found += [dataclasses.replace(m, index=len(found) + i) for i, m in enumerate(rows)]
        return found
    finally:
        d.close()


def _whole_screen(d, screen: int, name: str) -> MonitorInfo:
    s = d.screen(screen)
    return MonitorInfo(0, "screen", (int(s.width_in_pixels), int(s.height_in_pixels)), 0.0,
                       (int(s.width_in_mms), int(s.height_in_mms)), (0, 0), screen, name, True)


def _screen_monitors(d, screen: int, name: str) -> list[MonitorInfo]:
    """The lit RandR outputs of one screen, primary first (glfw's order)."""
    from Xlib.ext import randr

    root = d.screen(screen).root
    res = randr.get_screen_resources_current(root)
    modes = {m.id: m for m in res.modes}
    primary = randr.get_output_primary(root).output
    edid_atom = d.intern_atom("EDID", only_if_exists=True)
    rows = []
    for output in res.outputs:
        info = randr.get_output_info(d, output, res.config_timestamp)
        if info.connection != _RR_CONNECTED or not info.crtc:
            continue
        crtc = randr.get_crtc_info(d, info.crtc, res.config_timestamp)
        mode = modes.get(crtc.mode)
        rate = mode_refresh_hz(mode.dot_clock, mode.h_total, mode.v_total, mode.flags) if mode else 0.0
        row = MonitorInfo(0, str(info.name), (int(crtc.width), int(crtc.height)), rate,
                          (int(info.mm_width), int(info.mm_height)), (int(crtc.x), int(crtc.y)),
                          screen, name, output == primary, int(output),
                          _edid(d, output, edid_atom))
        if row.primary:
            rows.insert(0, row)
        else:
            rows.append(row)
    return rows


def _edid(d, output: int, atom: int) -> EdidInfo | None:
    if not atom:
        return None
    from Xlib import X
    from Xlib.ext import randr

    reply = randr.get_output_property(d, output, atom, X.AnyPropertyType, 0, 64)
    value = getattr(reply, "value", None)
    return parse_edid(bytes(value)) if value else None


def describe_monitors(monitors: list[MonitorInfo]) -> str:
    """One line naming every monitor (for error messages)."""
    if not monitors:
        return "no monitors are connected"
    return "available: " + "; ".join(
        f"{m.index}: {m.qualified_name if m.display else m.name!r} {m.size_px[0]}x{m.size_px[1]} @ "
        + (f"{m.refresh_hz:g} Hz" if m.refresh_hz else "? Hz")
        + (f" ({m.edid.name})" if m.edid is not None and m.edid.name else "") for m in monitors)


def select_monitor(monitors: list[MonitorInfo], choice: int | str) -> MonitorInfo:
    """Pick a monitor by index, name, ``DISPLAY/NAME`` or EDID name; the error lists them all."""
    if isinstance(choice, int) or (isinstance(choice, str) and choice.strip().isdigit()):
        index = int(choice)
        if 0 <= index < len(monitors):
            return monitors[index]
        raise RenderError(f"monitor index {index} not found; {describe_monitors(monitors)}",
                          hint="set display.monitor to an index or name from `vpigeon display list`")
    choice = str(choice).strip()
    keys = [(m, (m.name, m.qualified_name, m.edid.name if m.edid else "")) for m in monitors]
    exact = [m for m, names in keys if choice in names]
    loose = [m for m, names in keys if any(choice.lower() in n.lower() for n in names if n)]
    if len(exact) == 1 or (not exact and len(loose) == 1):
        return (exact or loose)[0]
    what = "is ambiguous" if (exact or loose) else "not found"
    raise RenderError(f"monitor {choice!r} {what}; {describe_monitors(monitors)}",
                      hint="set display.monitor to a listed index or DISPLAY/NAME "
                           "(`vpigeon display list`)")


def format_table(monitors: list[MonitorInfo]) -> list[str]:
    """``vpigeon display list`` lines: one header, one row per monitor."""
    lines = [f"{'#':>2}  {'monitor':<22} {'position':>11} {'size px':>11} {'size mm':>9} "
             f"{'refresh Hz':>10}  identity"]
    for m in monitors:
        ident = ("EDID " + " ".join(p for p in (m.edid.manufacturer, m.edid.name,
                                                  m.edid.serial_text or str(m.edid.serial_number or ""))
                                     if p)) if m.edid else "no EDID"
        rate = f"{m.refresh_hz:.3f}" if m.refresh_hz else "unknown"
        lines.append(f"{m.index:>2}{'*' if m.primary else ' '} {m.qualified_name:<22} "
                     f"{m.position_px[0]:>5}+{m.position_px[1]:<5} "
                     f"{m.size_px[0]:>5}x{m.size_px[1]:<5} {m.physical_size_mm[0]:>4}x"
                     f"{m.physical_size_mm[1]:<4} {rate:>10}  {ident}")
    return lines

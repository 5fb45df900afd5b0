"""The control commands: every command, its arguments, their types, ranges and defaults.

This table is the one place the control protocol's arguments are defined.
:class:`controller.control.ControlServer` checks each request against it
(:func:`parse_request`) before anything reaches the loop, so a malformed
command is answered with ``{"ok": false, "error": ..., "hint": ...}`` naming
the argument and never touches the running session.
:meth:`controller.session_factory.SessionFactory.resolve_mode` re-checks the
mode arguments with :func:`check_arg` (its requests also come from the
daemon's autostart and from replayed logs).

=========  ===========================================  =======================================
command    arguments                                    notes
=========  ===========================================  =======================================
status                                                  answered by the server at once
start      mode, seed, trial, seconds, path             idle -> running
mode       mode, seed, trial                            running: switch content mode
stall      ms (default 100, at most 10 000), frame      inject a stall (tests, watchdog checks)
stop                                                    running -> idle (log closed)
shutdown                                                end the daemon
=========  ===========================================  =======================================

Unknown commands and unknown arguments are refused. ``stall.ms`` is capped
at :data:`STALL_MAX_MS` (10 s): the watchdog check stalls about 1 s, and a
longer stall would hold every other command for as long. ``seconds`` is
capped at :data:`SESSION_MAX_S` (30 days). ``start.path`` is a bare file
name; the session file is created inside ``session.log_dir``
(:func:`session_file`).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import re
from pathlib import Path
from typing import Any

from controller.records import MODE_CODES
from vpigeon.errors import VPigeonError
from vpigeon.values import Check, Invalid, Num, OneOf, Text, shown

#: the longest stall ``stall`` may inject (ms)
STALL_MAX_MS = 10_000.0
#: the longest ``start --seconds`` session (s): 30 days
SESSION_MAX_S = 30 * 86_400.0
#: deepest JSON nesting accepted in a request line (a request is one flat object)
MAX_DEPTH = 4
_INT63 = Num(0, 2**63, integer=True, hi_open=True)
_STRINGS = re.compile(rb'"(?:[^"\\]|\\.)*"')
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")


class CommandError(VPigeonError):
    """A control request is malformed: unknown command or argument, wrong type or range."""

    default_hint = "see `vpigeon ctl --help` and docs/rig.md (control protocol)"


@dataclasses.dataclass(frozen=True)
class Arg:
    """One argument: its rule, its default (None: absent unless given) and a line of help."""

    rule: Any
    help: str
    default: Any = None


def _one_line(text: str) -> bool:
    return "\n" not in text and "\r" not in text


ARGS: dict[str, Arg] = {
    "mode": Arg(OneOf(tuple(MODE_CODES)), "content mode (default: session.mode)"),
    "seed": Arg(_INT63, "generator seed (default: session.seed)"),
    "trial": Arg(Text(non_empty=True), "playback trial, a .npz container path (default: session.trial)"),
    "seconds": Arg(Num(0, SESSION_MAX_S, lo_open=True), "stop the daemon after this many seconds"),
    "path": Arg(Check(Text(max_len=255, non_empty=True), lambda v: _is_bare_name(v),
                      "a bare file name (no directory part) of at most 255 characters"),
                "session file name; the file is created inside session.log_dir"),
    "subject": Arg(Check(Text(max_len=200), _one_line, "one line of at most 200 characters"),
                   "the animal's ID (default: session.subject)"),
    "condition": Arg(Check(Text(max_len=200), _one_line, "one line of at most 200 characters"),
                     "the experimental condition (default: session.condition)"),
    "notes": Arg(Text(max_len=10_000), "free notes, at most 10,000 characters (default: session.notes)"),
    "behaviour": Arg(Check(Text(max_len=100, non_empty=True), str.isidentifier, "a [[behaviour]] name"),
                     "closedloop: the behaviour (default: tracking.behaviour, else the first)"),
    "ms": Arg(Num(0, STALL_MAX_MS), "stall length (ms)", default=100.0),
    "frame": Arg(_INT63, "stall the first slot shown from this frame on (default: the next)"),
}

#: command -> its arguments (names in :data:`ARGS`); ``status`` is answered by the server
COMMANDS: dict[str, tuple[str, ...]] = {
    "status": (),
    "start": ("mode", "seed", "trial", "seconds", "path", "subject", "condition", "notes", "behaviour"),
    "mode": ("mode", "seed", "trial", "behaviour"),
    "stall": ("ms", "frame"),
    "stop": (),
    "shutdown": (),
}


def usage(cmd: str) -> str:
    """One line: the command and its arguments, e.g. ``{"cmd": "stall", "ms": <...>, "frame": <...>}``."""
    args = "".join(f', "{a}": <{ARGS[a].rule.text}>' for a in COMMANDS[cmd])
    return f'{{"cmd": "{cmd}"{args}}}'


def check_arg(cmd: str, name: str, value: Any) -> Any:
    """``value`` converted by argument ``name``'s rule; raises CommandError naming it."""
    try:
        return ARGS[name].rule(value)
    except Invalid as exc:
        raise CommandError(f"{cmd}: argument {name!r} must be {exc}, got {shown(value)}",
                           hint=f"send {usage(cmd)}") from None


def parse_request(request: Any) -> tuple[str, dict]:
    """``(command, arguments)`` of a decoded JSON request, checked and with defaults filled in.

    Raises
    ------
    CommandError
        Not an object with a string ``cmd``; unknown command; unknown
        argument; an argument of the wrong type or out of range.
    """
    if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
        raise CommandError('a request is one JSON object {"cmd": NAME, ...} on one line',
                           hint=f"commands: {', '.join(COMMANDS)}")
    args = dict(request)
    cmd = args.pop("cmd")
    if cmd not in COMMANDS:
        raise CommandError(f"unknown command {shown(cmd)}", hint=f"commands: {', '.join(COMMANDS)}")
    allowed = COMMANDS[cmd]
    unknown = sorted(k for k in args if k not in allowed)
    if unknown:
        raise CommandError(f"{cmd}: unknown argument(s) {', '.join(shown(k) for k in unknown)}",
                           hint=f"send {usage(cmd)}")
    out = {name: check_arg(cmd, name, value) for name, value in args.items()}
    for name in allowed:
        if name not in out and ARGS[name].default is not None:
            out[name] = ARGS[name].default
    return cmd, out


def parse_line(line: bytes) -> tuple[str, dict]:
    """:func:`parse_request` of one raw request line (:func:`decode_line`); raises CommandError."""
    return parse_request(decode_line(line))


def decode_line(line: bytes):
    """Parse one request line: UTF-8, JSON, nesting <= :data:`MAX_DEPTH`; raises CommandError."""
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CommandError(f"bad request: not UTF-8 (byte {exc.start})",
                           hint="send UTF-8 JSON, one object per line") from None
    depth = nesting_depth(line)
    if depth > MAX_DEPTH:
        raise CommandError(f"bad request: JSON nested more than {MAX_DEPTH} deep",
                           hint='a request is one flat object, e.g. {"cmd": "status"}')
    try:
        return json.loads(text, parse_constant=_no_constant, object_pairs_hook=_no_duplicates)
    except ValueError as exc:
        raise CommandError(f"bad request: {exc}", hint='send one JSON object per line, '
                           'e.g. {"cmd": "mode", "mode": "hold"}') from None


def nesting_depth(line: bytes) -> int:
    """Deepest ``[``/``{`` nesting of a JSON text (strings skipped); linear, no recursion."""
    depth = best = 0
    for b in _STRINGS.sub(b'""', line).translate(None, _NOT_BRACKETS):
        if b in b"[{":
            depth += 1
            best = max(best, depth)
        else:
            depth -= 1
    return best


def _no_constant(name: str):
    raise ValueError(f"{name} is not a number this protocol accepts")


def _no_duplicates(pairs: list) -> dict:
    keys = collections.Counter(k for k, _ in pairs)
    dup = [k for k, n in keys.items() if n > 1]
    if dup:
        raise ValueError(f"duplicate key(s) {dup}")
    return dict(pairs)


def session_file(log_dir: Path, name: str | None, default_name: str) -> Path:
    """The session file ``log_dir / name``; ``name`` must be a bare file name (raises CommandError)."""
    if name is None:
        return Path(log_dir) / default_name
    try:
        return Path(log_dir) / check_arg("start", "path", name)
    except CommandError as exc:
        raise CommandError(str(exc), hint=f"sessions are written inside session.log_dir ({log_dir}); "
                           "pass a file name such as bird7-day3.sqlite") from None


def _is_bare_name(name: str) -> bool:
    return Path(name).name == name and name not in (".", "..") and "\\" not in name

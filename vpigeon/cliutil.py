"""Helpers every ``vpigeon`` subcommand shares: a parser that suggests, and output paths.

- :class:`ArgumentParser`: :class:`argparse.ArgumentParser` that answers a
  mistyped subcommand, choice or option with ``hint: did you mean ...?``
  (its subparsers are of the same class). Use it instead of
  ``argparse.ArgumentParser`` in a ``cli_*.py`` module.
- :func:`suggest`: the one "did you mean" rule (``difflib``), also used by the
  top-level dispatcher in :mod:`vpigeon.cli`.
- :func:`output_file` / :func:`output_dir`: the one rule for output paths:
  missing parent folders are created (``mkdir -p``), an existing output file
  is replaced, and a path that cannot be used (a folder where a file is
  wanted, no permission) is an :class:`vpigeon.errors.OutputPathError`
  naming the path, raised before any work is done.
"""

from __future__ import annotations

import argparse
import difflib
import sys
from pathlib import Path
from typing import Iterable

from vpigeon.errors import OutputPathError


def suggest(word: str, candidates: Iterable[str]) -> str | None:
    """The candidate closest to ``word``, or None when none is close (``difflib``, cutoff 0.6)."""
    close = difflib.get_close_matches(str(word), [str(c) for c in candidates], n=1, cutoff=0.6)
    return close[0] if close else None


class ArgumentParser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` whose errors say ``hint: did you mean X?``.

    Covers an unknown subcommand or choice (``invalid choice``) and an unknown
    long option (whatever error argparse reports for it), matching against this
    parser's and its subparsers' option strings. Exit code 2, as argparse.
    """

    def _check_value(self, action, value):  # argparse's choice check, plus a suggestion
        if action.choices is not None and value not in action.choices:
            choices = ", ".join(map(str, action.choices))
            message = f"invalid choice: {value!r} (choose from {choices})"
            close = suggest(value, action.choices)
            if close is not None:
                message += f"\nhint: did you mean {close!r}?"
            raise argparse.ArgumentError(action, message)
        return super()._check_value(action, value)

    def parse_known_args(self, args=None, namespace=None):
        self._raw_args = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(args, namespace)

    def error(self, message: str):
        hint = self._option_hint()
        self.print_usage(sys.stderr)
        text = f"{self.prog}: error: {message}\n"
        if hint is not None and "\nhint:" not in message:
            text += f"hint: {hint}\n"
        self.exit(2, text)

    def _option_hint(self) -> str | None:
        """``did you mean --x?`` for the first unknown option in the arguments with a close match."""
        options = self._all_option_strings()
        for word in getattr(self, "_raw_args", ()):
            name = word.split("=", 1)[0]
            if word.startswith("--") and name not in options:
                close = suggest(name, sorted(options))
                if close is not None:
                    return f"did you mean {close}? (`{self.prog} --help` lists the options)"
        return None

    def _all_option_strings(self) -> set[str]:
        found, stack = set(), [self]
        while stack:
            parser = stack.pop()
            found.update(parser._option_string_actions)
            for action in parser._actions:
                if isinstance(action, argparse._SubParsersAction):
                    stack.extend(action.choices.values())
        return found


def output_file(path: str | Path, what: str = "output file") -> Path:
    """Check an output file path and create its parent folder; returns it as a Path.

    Raises
    ------
    OutputPathError
        When ``path`` is an existing folder, or its folder cannot be created or written.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{what} {path} is a folder, not a file",
                              hint="give the path of a file (it may be inside that folder), not the folder")
    _make_dir(path.parent, what, path)
    if path.exists() and not _writable(path):
        raise OutputPathError(f"{what} {path} exists and is not writable",
                              hint="choose another path or fix its permissions")
    return path


def output_dir(path: str | Path, what: str = "output folder") -> Path:
    """Create an output folder (``mkdir -p``); returns it as a Path.

    Raises
    ------
    OutputPathError
        When ``path`` is an existing file, or the folder cannot be created.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputPathError(f"{what} {path} is a file, not a folder",
                              hint="give a folder path (it is created when missing)")
    _make_dir(path, what, path)
    return path


def _make_dir(folder: Path, what: str, target: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputPathError(f"cannot create the folder of {what} {target}: a file is in the way "
                              f"of {folder}", hint="choose another path") from None
    except OSError as exc:
        raise OutputPathError(f"cannot create the folder {folder} for {what} {target} "
                              f"({exc.strerror or exc})",
                              hint="choose a path in a folder you can write to") from None
    if not _writable(folder):
        raise OutputPathError(f"cannot write {what} {target}: folder {folder} is not writable",
                              hint="choose a path in a folder you can write to")


def _writable(path: Path) -> bool:
    import os
    return os.access(path, os.W_OK)

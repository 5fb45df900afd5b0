"""The ``vpigeon`` command: a thin dispatcher over subcommand modules.

Each subcommand lives in the package it belongs to and is imported only when
it is invoked, so running the rig (``vpigeon run``) never imports the training
code in ``model_export``. A subcommand module exposes ``main(argv) -> int``.
"""

from __future__ import annotations

import importlib
import logging
import os
import sys
from typing import Sequence

from vpigeon import __version__
from vpigeon import logsetup
from vpigeon.cliutil import suggest
from vpigeon.errors import VPigeonError

# One dict per package; each package edits only its own. name -> (module exposing main(argv), help)
_DATA_COMMANDS = {
    "synth": ("model_export.cli_data", "generate a synthetic walking pigeon (container, optional C3D/BVH)"),
    "convert": ("model_export.cli_data", "convert BVH, C3D or a container into the container (.npz)"),
    "info": ("model_export.cli_data", "print frames, fps, segments, missing data and sequences of a mocap file"),
}
_MODEL_COMMANDS = {
    "export": ("model_export.cli_export", "export a trained model as a runtime bundle (ONNX)"),
    "bundle": ("controller.cli_bundle", "verify a runtime bundle: `vpigeon bundle check DIR`"),
    "train": ("model_export.cli_train", "train a 1- or 2-layer CRBM and the baselines on mocap files"),
    "evaluate": ("model_export.cli_evaluate", "evaluate a model: head-bob, fill-in, N-step (report.json/md, PNGs)"),
}
_DEVICE_COMMANDS = {
    "device": ("firmware_bridge.cli_device", "sync device: list, ping/info --url URL, virtual [--kind sim|host|simavr]"),
}
_RIG_COMMANDS = {
    "run": ("controller.cli_run", "run the rig daemon (loop, control socket, session log)"),
    "ctl": ("controller.cli_ctl", "control a running daemon: status, start, mode, stop, shutdown"),
    "session": ("controller.cli_session", "session logs: list DIR, summary, report --out DIR, export --csv|--npz|--nwb"),
    "replay": ("controller.cli_replay", "regenerate a session and verify it bit for bit"),
    "display": ("controller.cli_display", "monitors a window target can use: `vpigeon display list [--json]`"),
    "preview": ("controller.cli_preview", "render a clip of the pigeon headless (.mp4, .gif, .png)"),
}
_CALIBRATION_COMMANDS = {
    "calibrate": ("calibration.cli", "calibrate the display: geometry, gamma, photodiode latency, clock, show"),
}
_DEPLOY_COMMANDS = {
    "demo": ("vpigeon.demo", "run the rig headless on the bundled model for 20 s (what `make demo` runs)"),
    "install-systemd": ("vpigeon.deploy", "install/uninstall the rig daemon as a systemd service (systemd/install.sh)"),
}
_BENCH_COMMANDS = {
    "bench": ("benchmarks.cli", "benchmarks: `vpigeon bench model|train ...` (see `vpigeon bench --help`)"),
}

#: every subcommand, in the order the help lists them
COMMANDS: dict[str, tuple[str, str]] = {
    **_DATA_COMMANDS,
    **_MODEL_COMMANDS,
    **_RIG_COMMANDS,
    **_DEVICE_COMMANDS,
    **_CALIBRATION_COMMANDS,
    **_DEPLOY_COMMANDS,
    **_BENCH_COMMANDS,
}


def _usage() -> str:
    width = max((len(n) for n in COMMANDS), default=8)
    lines = [f"vpigeon {__version__}", "", "usage: vpigeon [--log-level LEVEL] COMMAND [ARGS...]", "",
             "commands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "options:", "  --log-level LEVEL  debug, info, warning, error (default: info for run "
              "and demo, else warning)", "  --version          print the version",
              "", "Run `vpigeon COMMAND --help` for a command's options."]
    return "\n".join(lines)


def _split_global(args: list[str]) -> tuple[str | None, list[str]]:
    """``--log-level LEVEL`` (or ``--log-level=LEVEL``) before the command -> (level, rest)."""
    level = None
    while args and args[0].startswith("--log-level"):
        opt = args.pop(0)
        if "=" in opt:
            level = opt.split("=", 1)[1]
        elif args:
            level = args.pop(0)
        else:
            raise VPigeonError("--log-level needs a value", hint=f"one of {', '.join(logsetup.LEVELS)}")
    return level, args


def _fail(exc: VPigeonError) -> int:
    print(f"error: {exc}", file=sys.stderr)
    print(f"hint: {exc.hint}", file=sys.stderr)
    return 2


def _closed_stdout() -> int:
    """stdout's reader went away (``vpigeon ctl status | head``): stop quietly, as a pipe tool does."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush does not fail again
    except (AttributeError, OSError, ValueError):  # stdout without a file descriptor (tests)
        pass
    return 128 + 13  # the shell's code for SIGPIPE


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code.

    Configures logging (:mod:`vpigeon.logsetup`), dispatches to the command's
    module, and turns every :class:`VPigeonError` into ``error:`` / ``hint:``
    and exit 2, a closed stdout (``| head``) into a quiet exit 141, and an
    unexpected :class:`OSError` on a named file into ``error:`` (exit 2).
    """
    try:
        code = _main(list(sys.argv[1:] if argv is None else argv))
        sys.stdout.flush()  # a closed pipe shows up here, inside this handler
        return code
    except BrokenPipeError:
        return _closed_stdout()


def _main(args: list[str]) -> int:
    try:
        level_name, args = _split_global(args)
        level = logsetup.parse_level(level_name or "warning")
    except VPigeonError as exc:
        return _fail(exc)
    except ValueError:
        return _fail(VPigeonError(f"--log-level {level_name!r} is not a log level",
                                  hint=f"use one of {', '.join(logsetup.LEVELS)}"))
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if args[0] == "--version":
        print(__version__)
        return 0
    name = args[0]
    if name not in COMMANDS:
        close = suggest(name, COMMANDS)
        print(f"error: unknown command {name!r}", file=sys.stderr)
        print(f"hint: did you mean {close!r}?" if close else "hint: the commands are listed below",
              file=sys.stderr)
        print(f"\n{_usage()}", file=sys.stderr)
        return 2
    if level_name is None:
        level = logsetup.parse_level(logsetup.DEFAULT_LEVEL.get(name, "warning"))
    handler = logsetup.configure(level)
    try:
        return _run(name, args)
    finally:
        logsetup.remove(handler)


def _run(name: str, args: list[str]) -> int:
    try:
        module = importlib.import_module(COMMANDS[name][0])
        return int(module.main([name, *args[1:]]) or 0)
    except VPigeonError as exc:
        return _fail(exc)
    except BrokenPipeError:  # handled in main()
        raise
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        if exc.filename is None:
            raise
        logging.getLogger(__name__).debug("unhandled OSError", exc_info=True)
        return _fail(VPigeonError(f"{exc.filename}: {exc.strerror or exc}",
                                  hint="check that the path exists and that you may read/write it"))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

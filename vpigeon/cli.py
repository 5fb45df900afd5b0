"""The ``vpigeon`` command: a thin dispatcher over subcommand modules.

Each subcommand lives in the package it belongs to and is imported only when
it is invoked, so running the rig (``vpigeon run``) never imports the training
code in ``model_export``. A subcommand module exposes ``main(argv) -> int``.
"""

from __future__ import annotations

import importlib
import sys
from typing import Sequence

from vpigeon import __version__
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
    "session": ("controller.cli_session", "summarise or export a session log"),
    "replay": ("controller.cli_replay", "regenerate a session and verify it bit for bit"),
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
    lines = [f"vpigeon {__version__}", "", "usage: vpigeon COMMAND [ARGS...]", "", "commands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "Run `vpigeon COMMAND --help` for a command's options."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if args[0] == "--version":
        print(__version__)
        return 0
    name = args[0]
    if name not in COMMANDS:
        print(f"error: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    try:
        return int(module.main([name, *args[1:]]) or 0)
    except VPigeonError as exc:
        print(f"error: {exc}", file=sys.stderr)
        print(f"hint: {exc.hint}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""``vpigeon bench WHAT``: the project's benchmarks, one dispatch table.

Each entry maps a benchmark name to ``(module, help)``; the module exposes
``main(argv) -> int`` with ``argv[0]`` the full command (``"vpigeon bench model"``).
Add a benchmark by adding one line to :data:`BENCHMARKS`.
"""

from __future__ import annotations

import importlib
import sys

BENCHMARKS: dict[str, tuple[str, str]] = {
    "rig": ("benchmarks.rig_bench", "the full rig loop vs the naive loop (also: `vpigeon bench [--seconds S ...]`)"),
    "model": ("benchmarks.model_step", "latency of one CRBM generation / fill-in step vs the physical floor"),
    "train": ("benchmarks.train_speed", "CRBM training throughput"),
    "bridge": ("benchmarks.bridge_pty", "sync-device round trips over a pty / sim:// and send_pulse cost"),
    "simavr": ("benchmarks.bridge_simavr", "sync-device round trips in simulated time under simavr"),
    "render": ("benchmarks.render_speed", "headless render time per frame"),
    "timing": ("benchmarks.timing_targets", "the timing targets kept out of the tests (clock, flush, simavr, stall)"),
}


def _usage() -> str:
    lines = ["usage: vpigeon bench WHAT [ARGS...]", "", "benchmarks:"]
    lines += [f"  {name:<8}  {help_}" for name, (_, help_) in BENCHMARKS.items()]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    args = list(argv[1:])
    if not args or (args[0].startswith("-") and args[0] not in ("-h", "--help")):
        args = ["rig", *args]  # no benchmark named: the rig loop
    if args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if args[0] not in BENCHMARKS:
        print(f"error: unknown benchmark {args[0]!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(BENCHMARKS[args[0]][0])
    return int(module.main([f"vpigeon {argv[0]} {args[0]}", *args[1:]]) or 0)

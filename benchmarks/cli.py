"""``vpigeon bench WHAT``: the project's benchmarks, one dispatch table.

Each entry maps a benchmark name to ``(module, help)``; the module exposes
``main(argv) -> int`` with ``argv[0]`` the full command (``"vpigeon bench model"``).
Add a benchmark by adding one line to :data:`BENCHMARKS`.

Before a benchmark runs, its output paths (:data:`OUTPUTS`) are checked and
their folders created, so a bad ``--json`` path fails at once instead of
after a ten-minute run. The rig benchmark shows a progress bar (wall time of
its planned runs, on a terminal).
"""

from __future__ import annotations

import importlib
import sys
import threading
import time

from vpigeon.cliutil import output_dir, output_file, suggest

BENCHMARKS: dict[str, tuple[str, str]] = {
    "rig": ("benchmarks.rig_bench", "the full rig loop vs the naive loop (also: `vpigeon bench [--seconds S ...]`)"),
    "model": ("benchmarks.model_step", "latency of one CRBM generation / fill-in step vs the physical floor"),
    "train": ("benchmarks.train_speed", "CRBM training throughput"),
    "bridge": ("benchmarks.bridge_pty", "sync-device round trips over a pty / sim:// and send_pulse cost"),
    "simavr": ("benchmarks.bridge_simavr", "sync-device round trips in simulated time under simavr"),
    "render": ("benchmarks.render_speed", "headless render time per frame"),
    "timing": ("benchmarks.timing_targets", "the timing targets kept out of the tests (clock, flush, simavr, stall)"),
    "soak": ("benchmarks.soak", "the daemon through a storm of sync-device faults (unplug, corrupt, hang, reboot)"),
}
#: benchmark -> {option: "file" | "dir"}: the output paths checked before it runs
OUTPUTS: dict[str, dict[str, str]] = {
    "rig": {"--json": "file", "--raw": "file", "--out": "dir"},
    "model": {"--json": "file"},
    "train": {"--json": "file"},
    "render": {"--json": "file"},
    "soak": {"--json": "file", "--out": "dir"},
}


def _usage() -> str:
    lines = ["usage: vpigeon bench WHAT [ARGS...]", "", "benchmarks:"]
    lines += [f"  {name:<8}  {help_}" for name, (_, help_) in BENCHMARKS.items()]
    return "\n".join(lines)


def option_values(args: list[str], option: str) -> list[str]:
    """Every value given to ``option`` in ``args`` (``--opt V`` and ``--opt=V``)."""
    out = []
    for i, a in enumerate(args):
        if a == option and i + 1 < len(args):
            out.append(args[i + 1])
        elif a.startswith(option + "="):
            out.append(a.split("=", 1)[1])
    return out


def check_outputs(name: str, args: list[str]) -> None:
    """Check (and create the folders of) the output paths of benchmark ``name`` before it runs."""
    for option, kind in OUTPUTS.get(name, {}).items():
        for value in option_values(args, option):
            if kind == "dir":
                output_dir(value, what=f"{option} folder")
            else:
                output_file(value, what=f"{option} file")


class WallProgress:
    """A tqdm bar of elapsed wall time against a planned total (s), updated by a thread once a second.

    Nothing runs in the benchmark's threads; on a non-terminal ``file`` the bar is off.
    """

    def __init__(self, total_s: float, desc: str, file=None):
        from tqdm.auto import tqdm
        self.total_s = float(total_s)
        self.bar = tqdm(total=round(self.total_s), desc=desc, unit="s", file=file or sys.stderr,
                        disable=None, dynamic_ncols=True,
                        bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s [{elapsed}<{remaining}]")
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="vpigeon-bench-progress", daemon=True)

    def __enter__(self) -> "WallProgress":
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(1.0):
            self.tick()

    def tick(self) -> None:
        """Show the elapsed seconds (held below the total until the run ends)."""
        self.bar.n = min(round(time.monotonic() - self._t0), max(0, self.bar.total - 1))
        self.bar.refresh()

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        if exc[0] is None:
            self.bar.n = self.bar.total
            self.bar.refresh()
        self.bar.close()


def planned_rig_seconds(args: list[str]) -> float:
    """Wall time the rig benchmark plans: every loop variant's session plus the naive run (s)."""
    from benchmarks import rig_bench
    parsed, _ = rig_bench._parser("vpigeon bench").parse_known_args(args)
    total = sum(parsed.serial_seconds if name == "serial" and parsed.serial_seconds else parsed.seconds
                for name, _ in rig_bench._variants(parsed))
    return total + max(0.0, parsed.naive_seconds)


def main(argv: list[str]) -> int:
    args = list(argv[1:])
    if not args or (args[0].startswith("-") and args[0] not in ("-h", "--help")):
        args = ["rig", *args]  # no benchmark named: the rig loop
    if args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if args[0] not in BENCHMARKS:
        close = suggest(args[0], BENCHMARKS)
        print(f"error: unknown benchmark {args[0]!r}", file=sys.stderr)
        print(f"hint: did you mean {close!r}?" if close else "hint: the benchmarks are listed below",
              file=sys.stderr)
        print(f"\n{_usage()}", file=sys.stderr)
        return 2
    name, rest = args[0], args[1:]
    check_outputs(name, rest)
    module = importlib.import_module(BENCHMARKS[name][0])
    command = [f"vpigeon {argv[0]} {name}", *rest]
    if name == "rig" and not {"-h", "--help"} & set(rest):
        with WallProgress(planned_rig_seconds(rest), "bench rig"):
            return int(module.main(command) or 0)
    return int(module.main(command) or 0)

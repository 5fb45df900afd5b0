"""``vpigeon install-systemd``: install the rig daemon as a systemd service.

A thin front end to ``systemd/install.sh`` (the one implementation), so that a
lab can install from the CLI it already uses. All options pass through: the
daemon unit, the rig's X server unit (``vpigeon-x.service``; ``--monitor``,
``--x-display``, ``--x-server``, ``--no-x-server``), the udev rules and a
starting config with the window target (README, "Deploying on a rig PC").
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from vpigeon.errors import VPigeonError

INSTALL_SCRIPT = Path(__file__).resolve().parents[1] / "systemd" / "install.sh"


def main(argv: list[str]) -> int:
    """Run ``systemd/install.sh`` with ``argv[1:]``; return its exit code."""
    if not INSTALL_SCRIPT.is_file():
        raise VPigeonError(
            f"{INSTALL_SCRIPT} not found",
            hint="install-systemd runs from a source checkout; run it from the cloned repository",
        )
    return subprocess.run(["bash", str(INSTALL_SCRIPT), *argv[1:]], check=False).returncode

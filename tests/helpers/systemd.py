"""Running systemd/install.sh into a staging prefix."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
INSTALL = REPO / "systemd" / "install.sh"
MAX_EXPOSURE = 2.0
#: the X server the staged vpigeon-x.service names (systemd-analyze verify wants it to exist);
#: the staging tests never start it except test_systemd_display.py, which needs Xvfb
X_SERVER = shutil.which("Xvfb") or shutil.which("Xorg") or "/bin/true"


def _install(prefix: Path, *extra: str) -> subprocess.CompletedProcess:
    """Stage an install; ``--allow-hidden-paths`` because the checkout may be under /root or /tmp."""
    return subprocess.run(
        ["bash", str(INSTALL), "--prefix", str(prefix), "--venv", str(REPO / ".venv"),
         "--x-server", X_SERVER, "--allow-hidden-paths", *extra],
        capture_output=True, text=True, check=False,
    )


def _unit(prefix: Path) -> Path:
    return prefix / "etc/systemd/system/vpigeon.service"

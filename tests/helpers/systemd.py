"""Running systemd/install.sh into a staging prefix."""

from __future__ import annotations

import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
INSTALL = REPO / "systemd" / "install.sh"
MAX_EXPOSURE = 3.0


def _install(prefix: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", str(INSTALL), "--prefix", str(prefix), "--venv", str(REPO / ".venv"), *extra],
        capture_output=True, text=True, check=False,
    )


def _unit(prefix: Path) -> Path:
    return prefix / "etc/systemd/system/vpigeon.service"

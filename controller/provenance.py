"""Where a session came from: hashes, software version and commit, display identity.

One place for these facts, used by the start-up report
(:mod:`controller.startup_report`), the session metadata
(:mod:`controller.session_factory`) and replay. Nothing here fails for want
of git or a file: a missing fact is ``None``.
"""

from __future__ import annotations

import functools
import hashlib
import platform
import subprocess
from pathlib import Path

from vpigeon import __version__

_SOURCE_DIR = Path(__file__).resolve().parents[1]


def file_sha256(path: str | Path) -> str:
    """sha256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def bundle_hashes(bundle_dir: str | Path) -> dict[str, str]:
    """sha256 of every file in the bundle directory, by relative path."""
    bundle_dir = Path(bundle_dir)
    return {str(p.relative_to(bundle_dir)): file_sha256(p)
            for p in sorted(bundle_dir.rglob("*")) if p.is_file()}


def bundle_digest(hashes: dict[str, str]) -> str:
    """One sha256 for a whole bundle: over ``"name sha256\\n"`` lines in name order."""
    text = "".join(f"{name} {digest}\n" for name, digest in sorted(hashes.items()))
    return hashlib.sha256(text.encode()).hexdigest()


@functools.lru_cache(maxsize=1)
def git_commit() -> dict | None:
    """``{"commit": sha, "dirty": bool}`` of the source checkout, or None (no git, not a checkout)."""
    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=_SOURCE_DIR, capture_output=True, text=True,
                                 timeout=5)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if not commit:
        return None
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": bool(status) if status is not None else None}


def software() -> dict:
    """vpigeon version and commit, Python, numpy and onnxruntime versions."""
    import numpy as np
    out = {"vpigeon": __version__, "git": git_commit(), "python": platform.python_version(),
           "numpy": np.__version__}
    try:
        import onnxruntime
        out["onnxruntime"] = onnxruntime.__version__
    except ImportError:  # pragma: no cover - a dependency
        out["onnxruntime"] = None
    return out


def display_identity(target) -> dict:
    """Monitor identity and rendered size of a render target (``target.size_px``, ``target.monitor``)."""
    monitor = getattr(target, "monitor", None)
    name = getattr(monitor, "name", None) if monitor is not None else None
    size = list(getattr(target, "size_px", (0, 0)))
    out = {"target": type(target).__name__, "size_px": size, "monitor": name or
           ("headless" if monitor is None else str(monitor))}
    out.update(target.describe() if callable(getattr(target, "describe", None)) else {})  # window facts
    if monitor is not None:
        for key in ("index", "size_px", "refresh_hz", "physical_size_mm", "position_px"):
            value = getattr(monitor, key, None)
            if value is not None:
                out[f"monitor_{key}"] = list(value) if isinstance(value, tuple) else value
    return out

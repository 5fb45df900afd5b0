"""What the daemon runs, said once at start-up: one block in the log, the same facts in every session.

:func:`report_startup` is called once by :class:`controller.daemon.Daemon`
after every part is open. It logs one block (INFO, so the journal under
systemd shows it)::

    vpigeon 0.1.0 (commit 1a2b3c4d5e6f, clean) starting
      config:      /etc/vpigeon/rig.toml (sha256 9f8e...)
      bundle:      /etc/vpigeon/bundle (sha256 5d4c...; 2 layers, order 12, 30 fps, int8)
      target:      window 1920x1080 on 'DELL P2419H' at 120 Hz (display.refresh_hz 120)
      calibration: calibration/dell.json (sha256 77aa...)
      sync device: serial:///dev/vpigeon-sync (firmware 1.0.0, id 0x00c0ffee)
      control:     /run/vpigeon/control.sock
      sessions:    /var/lib/vpigeon/sessions/session-<start>.sqlite (autostart generate, seed 0)

and returns the same facts as a JSON-ready dict, which the daemon stores for
the session metadata (key ``rig``).
"""

from __future__ import annotations

import logging
from pathlib import Path

from controller.config import RigConfig
from controller.provenance import bundle_digest, bundle_hashes, display_identity, file_sha256, software

logger = logging.getLogger(__name__)


def describe_rig(cfg: RigConfig, model=None, target=None, device=None, calibration: dict | None = None) -> dict:
    """The rig's facts: config, bundle, display, calibration, device, socket, session dir, software."""
    source = Path(cfg.source).resolve() if Path(cfg.source).is_file() else Path(cfg.source)
    facts = {"software": software(), "config": {"path": str(source), "sha256": _sha_or_none(source)},
             "bundle": _bundle_facts(cfg.model.bundle, model),
             "display": display_identity(target) if target is not None else None,
             "display_refresh_hz": cfg.display.refresh_hz,
             "calibration": {k: (calibration or {}).get(k) for k in ("file", "sha256")},
             "sync": _device_facts(cfg.sync.url, device), "control_socket": str(cfg.control.socket),
             "session_dir": str(cfg.session.log_dir),
             "autostart": {"on": cfg.session.autostart, "mode": cfg.session.mode, "seed": cfg.session.seed}}
    return facts


def format_report(facts: dict) -> list[str]:
    """The start-up block, one string per line."""
    sw, git = facts["software"], facts["software"].get("git")
    commit = (f"commit {git['commit'][:12]}, {'dirty' if git.get('dirty') else 'clean'}" if git
              else "no git commit")
    b, d, c, y = facts["bundle"], facts["display"], facts["calibration"], facts["sync"]
    model = _model_text(b.get("model", {}))
    lines = [f"vpigeon {sw['vpigeon']} ({commit}) starting",
             f"  config:      {facts['config']['path']} (sha256 {_short(facts['config']['sha256'])})",
             f"  bundle:      {b['dir']} (sha256 {_short(b['sha256'])}{'; ' + model if model else ''})"]
    if d is not None:
        lines.append(f"  target:      {d['target']} {d['size_px'][0]}x{d['size_px'][1]} on "
                     f"{d['monitor']!r} (display.refresh_hz {facts['display_refresh_hz']:g}"
                     + (f", monitor reports {d['monitor_refresh_hz']} Hz" if 'monitor_refresh_hz' in d
                        else "") + ")")
    lines.append(f"  calibration: {c['file']} (sha256 {_short(c['sha256'])})" if c.get("file")
                 else "  calibration: none (default camera, identity gamma)")
    firmware = f" (firmware {y['firmware']}, id {y['device_id']})" if y.get("firmware") else ""
    auto = facts["autostart"]
    lines += [f"  sync device: {y['url']}{firmware}",
              f"  control:     {facts['control_socket']}",
              f"  sessions:    {facts['session_dir']}/session-<start>.sqlite ("
              + (f"autostart {auto['mode']}, seed {auto['seed']})" if auto["on"]
                 else "waiting for `vpigeon ctl start`)")]
    return lines


def report_startup(cfg: RigConfig, model=None, target=None, device=None,
                   calibration: dict | None = None) -> dict:
    """Log the start-up block once (INFO) and return its facts for the session metadata."""
    facts = describe_rig(cfg, model, target, device, calibration)
    for line in format_report(facts):
        logger.info("%s", line)
    return facts


def _bundle_facts(bundle_dir: Path, model) -> dict:
    try:
        digest = bundle_digest(bundle_hashes(bundle_dir))
    except OSError:
        digest = None
    out = {"dir": str(bundle_dir), "sha256": digest}
    if model is not None:
        info = {"layers": getattr(model, "layers", None), "order": getattr(model, "order", None),
                "fps": getattr(model, "fps", None), "precision": getattr(model, "precision", None)}
        out["model"] = {k: (float(v) if k == "fps" else v) for k, v in info.items() if v is not None}
    return out


def _model_text(m: dict) -> str:
    parts = [f"{m['layers']} layer(s)" if "layers" in m else None,
             f"order {m['order']}" if "order" in m else None,
             f"{m['fps']:g} fps" if "fps" in m else None, m.get("precision")]
    return ", ".join(p for p in parts if p)


def _device_facts(url: str, device) -> dict:
    out = {"url": url}
    info = getattr(device, "info", None)
    if info is not None and hasattr(info, "fw_major"):
        out["firmware"] = f"{info.fw_major}.{info.fw_minor}.{info.fw_patch}"
        out["device_id"] = f"0x{info.device_id:08x}"
        out["proto_version"] = info.proto_version
    return out


def _sha_or_none(path: Path) -> str | None:
    try:
        return file_sha256(path) if path.is_file() else None
    except OSError:
        return None


def _short(digest: str | None) -> str:
    return digest[:12] if digest else "-"

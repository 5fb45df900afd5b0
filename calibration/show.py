"""``vpigeon calibrate show``: a readable summary of a calibration file."""

from __future__ import annotations

from pathlib import Path

__all__ = ["describe"]


def describe(doc: dict, path: str | Path = "") -> list[str]:
    """Lines describing a calibration document (as read by ``read_calibration``)."""
    monitor = doc["monitor"]
    width, height = doc["resolution_px"]
    lines = [f"calibration {path} (format {doc['format']} v{doc['version']})",
             f"monitor {monitor['name']!r}" + (f" id {monitor['id']!r}" if monitor.get("id") else "")
             + f", {width}x{height} px; created {doc.get('created_utc')}, updated {doc.get('updated_utc')}"]
    for section, fn in (("geometry", _geometry), ("gamma", _gamma), ("latency", _latency), ("clock", _clock),
                        ("tracking", _tracking)):
        if section in doc:
            lines.append(f"{section} (measured {doc[section].get('measured_utc', '?')}): {fn(doc[section])}")
        else:
            lines.append(f"{section}: not measured")
    return lines


def _geometry(g: dict) -> str:
    w_mm, h_mm = g["screen_size_mm"]
    return (f"screen {w_mm:g} x {h_mm:g} mm, eye {g['viewing_distance_mm']:g} mm away at offset "
            f"{g.get('eye_offset_mm')} mm, screen centre {g.get('screen_center_mm')} mm")


def _gamma(g: dict) -> str:
    parts = [f"{name} gamma {c['gamma']:.3f} ({c['lmin_cd_m2']:.3g}..{c['lmax_cd_m2']:.4g} cd/m2, {c['method']})"
             for name, c in g.get("channels", {}).items()]
    verify = g.get("verification", {})
    tail = f"; verification max error {100 * verify['max_relative_error']:.2f} %" if verify else ""
    return ", ".join(parts) + f"; shader LUT {len(g['shader_lut'])} entries" + tail


def _latency(lat: dict) -> str:
    present = lat.get("edge_minus_present_us") or {}
    pulse = lat["edge_minus_pulse_us"]
    text = f"display latency {lat['display_latency_ms']:.3f} ms; edge - pulse median {pulse['median'] / 1000:.3f} ms"
    if present:
        text += f", edge - present median {present['median'] / 1000:.3f} ms (MAD-sigma {present['mad_sigma'] / 1000:.3f})"
    return text + f"; {lat['matched']}/{lat['flashes']} flashes at {lat['refresh_hz']:g} Hz"


def _clock(c: dict) -> str:
    drift = (f"drift {c['drift_ppm']:+.2f} ± {c['drift_uncertainty_ppm']:.2f} ppm" if c.get("drift_fitted", True)
             else "drift not fitted")
    return f"offset {c['offset_us']:.1f} ± {c['offset_uncertainty_us']:.1f} µs, {drift}, min RTT {c['min_rtt_us']:.1f} µs"


def _tracking(t: dict) -> str:
    return (f"mocap -> world transform from {t['points']} points ({t.get('mocap_units', 'mm')}), residual rms "
            f"{t['rms_mm']:.2f} mm, max {t['max_residual_mm']:.2f} mm, translation "
            f"{[round(v, 1) for v in t['translation_mm']]} mm")

"""``vpigeon calibrate display|gamma|latency|clock|tracking|show``.

Every step reads the rig config (``--config``; defaults otherwise) for the
display's resolution and monitor, the sync URL and the calibration file
(``[calibration] file``), writes its own section of the calibration file and
leaves the others alone. Geometry inputs can live in ``[calibration]``
(``screen_size_mm``, ``viewing_distance_mm``, ``eye_offset_mm``,
``screen_center_mm``, ``screen_yaw_deg``, ``near_mm``, ``far_mm``); command-line
options override them. See docs/calibration.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from calibration.cli_common import CalibrationContext, add_common_options, context_from_args
from vpigeon.errors import CalibrationError

DEFAULT_CAL_FILE = "calibration.json"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vpigeon calibrate",
        description="Calibrate this rig's display: geometry, gamma, photodiode latency, sync clock (docs/calibration.md).")
    sub = parser.add_subparsers(dest="step", required=True, metavar="STEP")
    p = sub.add_parser("display", help="geometry: off-axis life-size camera + ruler test pattern PNG")
    add_common_options(p)
    p.add_argument("--screen-mm", nargs=2, type=float, metavar=("W", "H"), help="visible image size (mm)")
    p.add_argument("--distance-mm", type=float, help="eye to screen plane, perpendicular (mm)")
    p.add_argument("--eye-offset-mm", nargs=2, type=float, metavar=("RIGHT", "UP"),
                   help="eye position from the screen centre, in the screen plane (mm)")
    p.add_argument("--screen-center-mm", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="screen centre in world coordinates; Z = height above the floor (mm)")
    p.add_argument("--screen-yaw-deg", type=float, help="screen rotation about world z (deg)")
    p.add_argument("--png", type=Path, help="test pattern image (default: next to the calibration file)")
    p.add_argument("--grid-mm", type=float, default=10.0, help="grid spacing of the test pattern (mm)")
    _add_show(p)
    p = sub.add_parser("gamma", help="fit photometer readings; store the shader's inverse LUT")
    add_common_options(p)
    p.add_argument("--measurements", type=Path, help="CSV: channel,level,luminance_cd_m2")
    p.add_argument("--write-patches", type=Path, metavar="DIR",
                   help="instead of fitting: write full-screen level patches (PNG) and a CSV template to DIR")
    p.add_argument("--model", choices=("lut", "gamma"), default="lut",
                   help="invert the monotone LUT fit (default) or the gamma model")
    p.add_argument("--lut-size", type=int, default=1024, help="entries of the shader LUT")
    p.add_argument("--verify-steps", type=int, default=11, help="luminance steps of the verification render")
    p.add_argument("--png", type=Path, help="verification wedge image (default: next to the calibration file)")
    _add_show(p)
    p = sub.add_parser("latency", help="photodiode-measured display latency")
    add_common_options(p, device=True)
    p.add_argument("--frames", type=int, default=600, help="frames of flashing (flashes = frames / flash-every)")
    p.add_argument("--flash-every", type=int, default=6, help="frames from one flash to the next")
    p.add_argument("--refresh-hz", type=float, help="frame rate of a headless run (default display.refresh_hz)")
    p = sub.add_parser("clock", help="host <-> device clock offset and drift report")
    add_common_options(p, device=True)
    p.add_argument("--seconds", type=float, default=5.0, help="how long to measure")
    p = sub.add_parser("tracking", help="fit the mocap frame -> world transform to marker points (Kabsch)")
    add_common_options(p)
    p.add_argument("--points", type=Path, required=True,
                   help="CSV: mocap_x,mocap_y,mocap_z and world_x_mm,world_y_mm,world_z_mm (or screen_point)")
    p.add_argument("--mocap-units", choices=("mm", "m"), default="mm", help="units of the mocap columns")
    p.add_argument("--max-residual-mm", type=float, default=20.0,
                   help="refuse the fit when a point is further off than this (default 20 mm)")
    p = sub.add_parser("show", help="print what a calibration file holds")
    add_common_options(p)
    return parser


def _add_show(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--show", action="store_true",
                        help="also show the pattern(s) in the rig's window target, labelled "
                             "(display.monitor; Space: next, Esc: end)")
    parser.add_argument("--show-seconds", type=float, help="with --show: move on after this long")


def _show(paths: list[Path], labels: list[str], args, ctx: CalibrationContext) -> None:
    """Show ``paths`` in the window target with ``labels`` (plus monitor and resolution)."""
    from calibration.show_window import show_in_window

    where = f"monitor {ctx.monitor!r}, {ctx.resolution_px[0]}x{ctx.resolution_px[1]} px"
    show_in_window(paths, [f"{text}\n{where}" for text in labels], args.config, args.show_seconds)


def main(argv: list[str]) -> int:
    """Entry point; ``argv[0]`` is the command name (``calibrate``)."""
    args = _parser().parse_args(argv[1:])
    ctx = context_from_args(args, DEFAULT_CAL_FILE)
    handlers = {"display": _display, "gamma": _gamma, "tracking": _tracking, "show": _describe}
    if args.step in ("latency", "clock"):
        from calibration import cli_device

        handlers = {"latency": cli_device.run_latency, "clock": cli_device.run_clock}
    return handlers[args.step](args, ctx)


def _display(args, ctx: CalibrationContext) -> int:
    from calibration.calfile import geometry_section, update_section
    from calibration.display import measure_bar_px, render_test_pattern, write_png
    from calibration.geometry import eye_position_mm, pixels_per_mm

    geom = ctx.geometry(args)
    update_section(ctx.cal_file, "geometry", geometry_section(geom), ctx.monitor, ctx.resolution_px,
                   allow_mismatch=ctx.allow_mismatch)
    image = render_test_pattern(geom, grid_mm=args.grid_mm)
    png = write_png(args.png or ctx.cal_file.with_suffix(".pattern.png"), image)
    horizontal, vertical = measure_bar_px(image, geom, args.grid_mm)
    ppm = pixels_per_mm(geom)
    print(f"wrote geometry for {ctx.monitor!r} {ctx.resolution_px[0]}x{ctx.resolution_px[1]} to {ctx.cal_file}")
    print(f"pixel density {ppm[0]:.4f} x {ppm[1]:.4f} px/mm; eye at {eye_position_mm(geom).round(1).tolist()} mm (world)")
    print(f"test pattern {png}: 100 mm bars are {horizontal} px wide (expect {100 * ppm[0]:.1f}) "
          f"and {vertical} px tall (expect {100 * ppm[1]:.1f})")
    print("show the PNG full screen and check both bars measure 100 mm and the grid 10 mm with a ruler")
    if args.show:
        w_mm, h_mm = geom.screen_size_mm
        _show([png], [f"ruler pattern: {args.grid_mm:g} mm grid, 100 mm bars (check with a ruler); "
                      f"screen {w_mm:g} x {h_mm:g} mm, {ppm[0]:.3f} px/mm"], args, ctx)
    return 0


def _gamma(args, ctx: CalibrationContext) -> int:
    if args.write_patches is not None:
        return _write_patches(args.write_patches, ctx, args)
    if args.measurements is None:
        raise CalibrationError("gamma: give --measurements FILE.csv (or --write-patches DIR to make the patches)",
                               hint="see docs/calibration.md, step 4")
    return _fit_gamma(args, ctx)


def _write_patches(directory: Path, ctx: CalibrationContext, args=None) -> int:
    from calibration.display import write_png
    from calibration.gamma_patches import patch_images

    rows = ["channel,level,luminance_cd_m2"]
    shown, labels = [], []
    for name, channel, level, image in patch_images(ctx.resolution_px):
        shown.append(write_png(directory / name, image))
        labels.append(f"gamma patch {name}: {channel} at level {level:.6f} (8-bit {round(level * 255)}); "
                      "read the photometer at the centre")
        rows.append(f"{channel},{level:.6f},")
    (directory / "measurements.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    print(f"wrote {len(rows) - 1} patches and {directory / 'measurements.csv'}: show each patch full screen "
          "(no colour management), read the photometer, fill in luminance_cd_m2")
    if args is not None and args.show:
        _show(shown, labels, args, ctx)
    return 0


def _fit_gamma(args, ctx: CalibrationContext) -> int:
    from calibration.calfile import update_section
    from calibration.display import write_png
    from calibration.gamma_csv import fit_measurements, read_measurements
    from calibration.gamma_verify import verify_luminance_steps

    if args.verify_steps < 2:
        raise CalibrationError(f"gamma: --verify-steps must be >= 2, got {args.verify_steps}")
    gamma = fit_measurements(read_measurements(args.measurements), args.model, args.lut_size,
                             source=str(args.measurements))
    check = verify_luminance_steps(gamma, steps=args.verify_steps)
    section = {**gamma.to_dict(), "verification": {
        "requested_cd_m2": check.requested_cd_m2.tolist(), "drive_level": check.drive_level.tolist(),
        "predicted_cd_m2": check.measured_cd_m2.tolist(), "max_relative_error": check.max_relative_error()}}
    update_section(ctx.cal_file, "gamma", section, ctx.monitor, ctx.resolution_px, allow_mismatch=ctx.allow_mismatch)
    png = write_png(args.png or ctx.cal_file.with_suffix(".gamma.png"), check.image)
    for name, fit in gamma.channels.items():
        print(f"{name:>4}: gamma {fit.gamma:.3f}, black {fit.lmin_cd_m2:.3f} cd/m2, white {fit.lmax_cd_m2:.2f} cd/m2,"
              f" rms {fit.rms_gamma_cd_m2:.3f} (model) / {fit.rms_lut_cd_m2:.3f} (lut) cd/m2, {fit.levels.size} levels")
    print(f"shader LUT: {gamma.shader_lut.size} entries ({args.model}) written to {ctx.cal_file}")
    print(f"verification wedge {png} (requested -> predicted cd/m2):")
    for req, got, level in zip(check.requested_cd_m2, check.measured_cd_m2, check.drive_level):
        print(f"  {req:9.3f} -> {got:9.3f}  (drive {level:.4f})")
    print(f"max error {100 * check.max_relative_error():.2f} % of the range; measure the wedge's patches with the"
          f" photometer to confirm on the screen")
    if args.show:
        _show([png], [f"gamma verification wedge: {len(check.requested_cd_m2)} steps, "
                      f"{check.requested_cd_m2[0]:.3g}..{check.requested_cd_m2[-1]:.4g} cd/m2 requested "
                      f"({args.model} LUT)"], args, ctx)
    return 0


def _tracking(args, ctx: CalibrationContext) -> int:
    from calibration.calfile import read_calibration, update_section
    from calibration.geometry import DisplayGeometry
    from calibration.tracking import SECTION, fit_rigid, read_points, screen_points_mm

    screen = None
    if ctx.cal_file.exists() and "geometry" in (doc := read_calibration(ctx.cal_file)):
        screen = screen_points_mm(DisplayGeometry.from_dict(doc["geometry"], f"{ctx.cal_file}: geometry"))
    mocap, world = read_points(args.points, args.mocap_units, screen)
    fit = fit_rigid(mocap, world)
    for i, (r, w) in enumerate(zip(fit.residuals_mm, world)):
        print(f"  point {i + 1}: world {w.round(1).tolist()} mm, residual {r:.2f} mm")
    print(f"residual rms {fit.rms_mm:.2f} mm, max {fit.residuals_mm.max():.2f} mm over {len(world)} points")
    if fit.residuals_mm.max() > args.max_residual_mm:
        raise CalibrationError(f"tracking: point {int(fit.residuals_mm.argmax()) + 1} is "
                               f"{fit.residuals_mm.max():.1f} mm off the fit (more than --max-residual-mm "
                               f"{args.max_residual_mm:g})", hint="check that point's numbers, the mocap units "
                               "(--mocap-units m for metres) and that the marker sat exactly on the point")
    update_section(ctx.cal_file, SECTION, fit.to_dict(len(world), args.mocap_units), ctx.monitor,
                   ctx.resolution_px, allow_mismatch=ctx.allow_mismatch)
    print(f"wrote the tracking transform (mocap -> world) to {ctx.cal_file}")
    return 0


def _describe(args, ctx: CalibrationContext) -> int:
    from calibration.calfile import read_calibration
    from calibration.show import describe

    print("\n".join(describe(read_calibration(ctx.cal_file), ctx.cal_file)))
    return 0

"""Gamma/luminance fits, the inverse LUT, the CSV reader and the shader verification render."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.gamma import fit_channel, gamma_model, inverse_lut
from calibration.gamma_csv import GammaCalibration, fit_measurements, read_measurements
from conftest import require_egl
from vpigeon.errors import CalibrationError

EXAMPLE_CSV = Path(__file__).resolve().parents[1] / "docs" / "example-gamma.csv"


def wiggly_display(level):
    """A display that is not a pure power law (0.5 .. ~118 cd/m², gamma ≈ 2.4 with a ripple)."""
    level = np.asarray(level, float)
    return 0.5 + 115.0 * level ** 2.4 * (1.0 + 0.03 * np.sin(7.0 * level))


def readings(display, n_levels=17, repeats=2, noise_cd_m2=0.3, seed=0):
    rng = np.random.default_rng(seed)
    x = np.repeat(np.linspace(0.0, 1.0, n_levels), repeats)
    return x, display(x) + rng.normal(0.0, noise_cd_m2, x.size)


@pytest.mark.parametrize("gamma", [1.8, 2.2, 2.6])
def test_gamma_model_recovers_parameters_from_noisy_readings(gamma):
    x, y = readings(lambda v: gamma_model(v, 0.4, 150.0, gamma), noise_cd_m2=0.4, seed=int(gamma * 10))
    fit = fit_channel("gray", x, y, method="gamma")
    assert fit.gamma == pytest.approx(gamma, abs=0.03)
    assert fit.lmin_cd_m2 == pytest.approx(0.4, abs=0.5)
    assert fit.lmax_cd_m2 == pytest.approx(150.0, rel=0.01)


def test_one_wild_reading_does_not_drag_the_gamma_fit():
    x, y = readings(lambda v: gamma_model(v, 0.4, 150.0, 2.2), noise_cd_m2=0.2)
    y[10] += 60.0  # a reflection during one reading
    fit = fit_channel("gray", x, y, method="gamma")
    assert fit.gamma == pytest.approx(2.2, abs=0.05)


def test_non_monotone_readings_still_give_a_monotone_lut():
    x = np.linspace(0.0, 1.0, 11)
    y = gamma_model(x, 0.5, 100.0, 2.2)
    y[6] = y[5] - 3.0  # a dip: photometer drift between two readings
    fit = fit_channel("gray", x, y, method="lut")
    assert np.all(np.diff(fit.lut) >= 0)
    assert fit.lut[0] == pytest.approx(0.0, abs=1e-6) and fit.lut[-1] == pytest.approx(1.0, abs=1e-6)
    assert np.all(np.diff(fit.predict_cd_m2(np.linspace(0, 1, 501))) >= -1e-9)


@settings(max_examples=40, deadline=None)
@given(gamma=st.floats(0.5, 4.0), lmin=st.floats(0.0, 5.0), span=st.floats(1.0, 500.0),
       size=st.integers(16, 2048), method=st.sampled_from(["lut", "gamma"]))
def test_inverse_lut_inverts_the_response(gamma, lmin, span, size, method):
    x = np.linspace(0.0, 1.0, 21)
    fit = fit_channel("gray", x, gamma_model(x, lmin, lmin + span, gamma), method=method, lut_size=size)
    assert fit.lut.shape == (size,) and fit.lut.dtype == np.float32
    assert np.all(np.diff(fit.lut) >= 0) and fit.lut.min() >= 0.0 and fit.lut.max() <= 1.0
    rel = np.linspace(0.0, 1.0, size)
    shown = (fit.predict_cd_m2(fit.lut) - lmin) / span
    assert np.max(np.abs(shown - rel)) < 0.01


def test_inverse_lut_of_a_gamma_2_display_is_the_square_root():
    lut, lmin, lmax = inverse_lut(lambda v: 2.0 + 98.0 * v ** 2, 101)
    np.testing.assert_allclose(lut, np.sqrt(np.linspace(0, 1, 101)), atol=2e-3)
    assert (lmin, lmax) == pytest.approx((2.0, 100.0))


@pytest.mark.parametrize("x, y, match", [
    ([0.0, 0.5, 1.0], [0.1, 20.0, 100.0], "only 3 distinct"),
    ([0.0, 0.5, 0.5, 0.5, 1.0], [0.1, 20, 21, 22, 100.0], "only 3 distinct"),
    ([0.3, 0.4, 0.6, 0.8, 1.0], [1, 5, 20, 50, 100.0], "near 0 and near 1"),
    ([0.0, 0.25, 0.5, 0.75, 1.0], [3.0] * 5, "does not change"),
    ([0.0, 0.25, 0.5, 0.75, 1.0], [100.0, 95.0, 78.0, 45.0, 0.5], "did not fit"),  # inverted ramp
])
def test_unusable_measurements_raise_calibration_error(x, y, match):
    with pytest.raises(CalibrationError, match=match) as err:
        fit_channel("gray", np.array(x, float), np.array(y, float))
    assert "gray" in str(err.value) and err.value.hint


def test_example_csv_reads_and_fits():
    data = read_measurements(EXAMPLE_CSV)
    assert set(data) == {"gray", "r", "g", "b"}
    cal = fit_measurements(data, source=str(EXAMPLE_CSV))
    gray = cal.channels["gray"]
    assert gray.gamma == pytest.approx(2.3, abs=0.05)
    assert cal.lmin_lmax_cd_m2() == pytest.approx((0.4, 161.0), abs=1.0)
    assert cal.shader_lut_rgb.shape == (1024, 3)
    assert GammaCalibration.from_dict(cal.to_dict()).shader_lut.tolist() == cal.shader_lut.tolist()


def test_rgb_without_gray_inverts_the_summed_response():
    data = read_measurements(EXAMPLE_CSV)
    del data["gray"]
    cal = fit_measurements(data)
    lmin, lmax = cal.lmin_lmax_cd_m2()
    rel = np.linspace(0, 1, cal.shader_lut.size)
    shown = (cal.predict_gray_cd_m2(cal.shader_lut) - lmin) / (lmax - lmin)
    assert np.max(np.abs(shown - rel)) < 0.01
    with pytest.raises(CalibrationError, match="need 'gray' or all of r, g, b"):
        fit_measurements({"r": data["r"], "g": data["g"]})


@pytest.mark.parametrize("body, match", [
    ("level,luminance_cd_m2\n0,1\n", "lacks channel"),
    ("channel,level,luminance_cd_m2\ngray,0.5\n", ":2: expected at least 3"),
    ("channel,level,luminance_cd_m2\n# c\ngray,0.5,abc\n", ":3: level '0.5' / luminance 'abc'"),
    ("channel,level,luminance_cd_m2\ngray,128,40\n", "outside \\[0, 1\\]"),
    ("channel,level,luminance_cd_m2\npurple,0.5,40\n", "unknown channel 'purple'"),
    ("channel,level,luminance_cd_m2\n", "header only"),
    ("# nothing\n", "no header"),
])
def test_malformed_csv_names_file_and_line(tmp_path, body, match):
    path = tmp_path / "m.csv"
    path.write_text(body)
    with pytest.raises(CalibrationError, match=match) as err:
        read_measurements(path)
    assert "m.csv" in str(err.value)


def test_missing_csv_is_a_calibration_error(tmp_path):
    with pytest.raises(CalibrationError, match="cannot read measurements"):
        read_measurements(tmp_path / "absent.csv")


def test_shader_applies_the_lut_as_numpy_interpolation():
    require_egl()
    from calibration.glpattern import PatternRenderer, lut_lookup
    from calibration.gamma_verify import wedge_quads

    lut = np.sqrt(np.linspace(0.0, 1.0, 7)).astype(np.float32)  # coarse: interpolation matters
    levels = np.linspace(0.0, 1.0, 33)
    with PatternRenderer((33 * 4, 8)) as renderer:
        renderer.set_gamma_lut(lut)
        image = renderer.render(wedge_quads(levels.size), levels, np.eye(4, dtype=np.float32),
                                np.eye(4, dtype=np.float32))
    got = image[4, 2::4, 0].astype(float) / 255.0
    np.testing.assert_allclose(got, lut_lookup(lut, levels), atol=1.0 / 255.0 + 1e-6)


def test_verification_render_shows_the_requested_luminances():
    """Fit noisy readings of a non-power-law display, render a wedge through the shader LUT, and
    'measure' each patch with the true display: within 1 % of the range (8-bit output)."""
    require_egl()
    from calibration.gamma_verify import verify_luminance_steps

    x, y = readings(wiggly_display, noise_cd_m2=0.2)
    cal = fit_measurements({"gray": (x, y)}, method="lut")
    check = verify_luminance_steps(cal, steps=11, photometer=wiggly_display)
    assert check.max_relative_error() < 0.01
    uncorrected = GammaCalibration(channels=cal.channels, shader_lut=np.linspace(0, 1, 256, dtype=np.float32))
    assert verify_luminance_steps(uncorrected, steps=11, photometer=wiggly_display).max_relative_error() > 0.1


def test_verification_refuses_luminances_outside_the_display_range():
    x, y = readings(wiggly_display)
    cal = fit_measurements({"gray": (x, y)})
    from calibration.gamma_verify import verify_luminance_steps

    with pytest.raises(CalibrationError, match="range"):
        verify_luminance_steps(cal, requested_cd_m2=np.array([10.0, 5000.0]))

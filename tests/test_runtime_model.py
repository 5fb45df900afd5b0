"""RuntimeModel: reference parity over many steps, determinism, pipelining, no allocation."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.history import HistoryRing
from controller.runtime_model import RuntimeModel
from model_export import inference
from model_export.export import export_model
from helpers.models import random_model

STEPS = 40


@pytest.fixture(scope="module")
def model2():
    return random_model(seed=11, scale1=0.05)


@pytest.fixture(scope="module")
def bundle2(tmp_path_factory, model2):
    out = tmp_path_factory.mktemp("rt") / "b2"
    export_model(model2, out, weights="float32")
    return out


@pytest.fixture(scope="module")
def bundle1(tmp_path_factory):
    out = tmp_path_factory.mktemp("rt") / "b1"
    export_model(random_model(layers=1, seed=12, scale1=0.1), out, weights="float32")
    return out


def generate_frames(rt: RuntimeModel, n: int, prepare: bool = False) -> np.ndarray:
    out = np.zeros((n, 24), np.float32)
    for t in range(n):
        rt.step_generate(out[t])
        if prepare:
            rt.prepare_generate()
    return out


def test_runtime_follows_the_numpy_reference_with_the_same_noise(bundle2, model2):
    rt = RuntimeModel.load(bundle2)
    rt.reset(seed=5)
    frames = generate_frames(rt, STEPS)
    # the same PCG64 float32 stream drives the numpy reference
    rng = np.random.Generator(np.random.PCG64(5))
    v_past = rt.bundle.seed_v_past.astype(np.float64)
    h1_past = rt.bundle.seed_h1_past.astype(np.float64)
    for t in range(STEPS):
        u = rng.random((30, 20), dtype=np.float32).astype(np.float64)
        v, h1 = inference.generate_step_2layer(model2, v_past, h1_past, u)
        got = (frames[t].astype(np.float64) - model2.norm_mean) / model2.norm_std
        assert np.abs(got - v).max() <= 1e-4, t
        v_past = np.vstack([frames[t:t + 1].astype(np.float64) - model2.norm_mean, v_past[:-1]])
        v_past[0] /= model2.norm_std
        h1_past = np.vstack([h1[None], h1_past[:-1]])


def test_seed_history_matches_the_model(bundle2, model2):
    rt = RuntimeModel.load(bundle2)
    seed = model2.seed_history
    np.testing.assert_allclose(rt.bundle.seed_v_past, seed[-12:][::-1], atol=1e-6)
    h1 = inference.layer1_hidden_history(model2.layer1, seed)[::-1]
    np.testing.assert_allclose(rt.bundle.seed_h1_past, h1, atol=1e-6)


@pytest.mark.parametrize("which", ["bundle1", "bundle2"])
def test_same_seed_bit_identical_other_seed_differs(which, request):
    path = request.getfixturevalue(which)
    a, b = RuntimeModel.load(path), RuntimeModel.load(path)
    a.reset(42)
    b.reset(42)
    fa, fb = generate_frames(a, STEPS), generate_frames(b, STEPS)
    assert fa.tobytes() == fb.tobytes()
    a.reset(43)
    assert not np.array_equal(generate_frames(a, STEPS), fa)
    a.reset(42)
    assert generate_frames(a, STEPS).tobytes() == fa.tobytes()


def test_pipelined_and_direct_generation_are_identical_with_fillin_between(bundle2):
    a, b = RuntimeModel.load(bundle2), RuntimeModel.load(bundle2)
    a.reset(7)
    b.reset(7)
    known = np.arange(24) < 18
    outs = []
    for rt, prepare in ((a, False), (b, True)):
        frames = np.zeros((30, 24), np.float32)
        for t in range(30):
            if t % 10 == 5:
                rt.step_fillin(frames[t - 1], known, frames[t])
            else:
                rt.step_generate(frames[t])
            if prepare:
                rt.prepare_generate()
        outs.append(frames)
    assert outs[0].tobytes() == outs[1].tobytes()


def test_fillin_keeps_known_dims_and_pushes_history(bundle2):
    rt = RuntimeModel.load(bundle2)
    rt.reset(1)
    partial = np.full(24, np.nan, np.float32)
    partial[:12] = np.linspace(-5, 5, 12)
    known = ~np.isnan(partial)
    out = np.zeros(24, np.float32)
    rt.step_fillin(partial, known, out)
    np.testing.assert_array_equal(out[:12], partial[:12])
    assert np.all(np.isfinite(out))
    expected = (out.astype(np.float64) - rt.bundle.norm_mean) / rt.bundle.norm_std
    np.testing.assert_allclose(rt.history[0], expected, atol=1e-4, rtol=1e-4)


def test_reset_with_history_uses_it(bundle2, bundle1):
    for path in (bundle2, bundle1):
        rt = RuntimeModel.load(path)
        hist = np.tile(rt.bundle.norm_mean, (24, 1)) + np.arange(24)[:, None] * 0.1
        rt.reset(3, hist[:12])
        np.testing.assert_allclose(rt.history, (hist[:12] - rt.bundle.norm_mean) / rt.bundle.norm_std,
                                   atol=1e-5)
        a = generate_frames(rt, 5)
        rt.reset(3, hist)
        assert np.all(np.isfinite(a)) and np.all(np.isfinite(generate_frames(rt, 5)))
    with pytest.raises(Exception, match="reset history"):
        rt.reset(0, np.zeros((3, 24)))


def test_steps_do_not_allocate_numpy_arrays(bundle2):
    rt = RuntimeModel.load(bundle2)
    rt.reset(0)
    out = np.zeros(24, np.float32)
    known = np.arange(24) < 12
    for _ in range(5):
        rt.step_generate(out)
        rt.step_fillin(out, known, out)
    tracemalloc.start()
    for _ in range(100):             # onnxruntime's binding keeps a small bounded pool of objects
        rt.step_generate(out)
        rt.step_fillin(out, known, out)
    base, _ = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
    for _ in range(1000):
        rt.step_generate(out)
        rt.prepare_generate()
        rt.step_fillin(out, known, out)
    current, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert current - base < 1024, current - base       # nothing accumulates
    # transient: only the binding's small objects (~400 B measured); a (600,) float32
    # temporary (2.4 kB, paper-size hidden vector) would fail this
    assert peak - base < 1024, peak - base


@settings(max_examples=50, deadline=None)
@given(n=st.integers(1, 8), pushes=st.lists(st.integers(-100, 100), max_size=30))
def test_history_ring_is_a_newest_first_window(n, pushes):
    ring = HistoryRing(n, 2)
    start = np.arange(2 * n, dtype=np.float32).reshape(n, 2)
    ring.fill(start)
    model = [list(r) for r in start]
    for x in pushes:
        ring.push(np.array([x, -x], np.float32))
        model = [[x, -x]] + model[:-1]
        assert ring.window.flags.c_contiguous
        np.testing.assert_array_equal(ring.window, np.array(model, np.float32))


def test_int8_graph_is_close_to_float32_and_deterministic(tmp_path, model2):
    export_model(model2, tmp_path / "b", weights="float32", int8=True)
    f32, q8, q8b = (RuntimeModel.load(tmp_path / "b", precision=p) for p in ("float32", "int8", "auto"))
    assert (f32.precision, q8.precision, q8b.precision) == ("float32", "int8", "int8")
    for rt in (f32, q8, q8b):
        rt.reset(9)
    a, b = np.zeros(24, np.float32), np.zeros(24, np.float32)
    f32.step_generate(a)
    q8.step_generate(b)
    std = f32.bundle.norm_std
    # one step from the same state and noise: int8 error in normalised units
    assert np.abs((a - b) / std).max() < 0.05
    frames_q8 = generate_frames(q8, STEPS)
    q8b.step_generate(b)
    assert generate_frames(q8b, STEPS).tobytes() == frames_q8.tobytes()


def test_int8_missing_is_refused(bundle2):
    from vpigeon.errors import BundleError
    with pytest.raises(BundleError, match="generate_int8"):
        RuntimeModel.load(bundle2, precision="int8")
    assert RuntimeModel.load(bundle2, precision="auto").precision == "float32"


def test_bench_model_reports_every_path(tmp_path, model2, capsys):
    import json

    from benchmarks import model_step
    report = model_step.run_benchmark(model2, steps=30, ref_steps=5)
    assert set(report["results"]) == {"numpy_reference", "onnx_first_built", "runtime_float32", "runtime_int8",
                                      "runtime_int8_2threads",
                                      "runtime_int8_pipelined", "fillin_runtime", "fillin_scipy_cg"}
    leaves = [v for r in report["results"].values() for v in (r.values() if "critical_path" in r else [r])]
    for x in leaves:
        assert x["median_us"] <= x["p99_us"] <= x["p99_9_us"] <= x["max_us"]
        assert x["floor_us"] > 0
    f = report["floor"]
    assert f["dram_read_GBps"] > 0 and f["sgemm_GFLOPs"] > 0 and f["int8_GOPs"] > 0
    report.update(machine=model_step.machine())
    json.dumps(report)
    assert "numpy_reference" in model_step.format_table(report)

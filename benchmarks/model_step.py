"""``vpigeon bench model``: latency of one model step, against the machine's physical floor.

Paths timed, each for ``--steps`` steps (10,000 by default) in one process:

- ``numpy_reference``: ``model_export.inference.generate_step_2layer`` (float64);
- ``onnx_first_built``: ``generate.onnx`` (float32 arithmetic) with
  ``InferenceSession.run`` and dict feeds, history rolled with numpy;
- ``runtime_float32`` / ``runtime_int8``: ``controller.runtime_model.RuntimeModel``
  (IOBinding, ring buffers), the whole step on the critical path;
- ``runtime_int8_pipelined``: the rig's way: ``step_generate`` (critical path,
  tick -> pose ready) with the frame prepared by ``prepare_generate`` after the
  previous one; total CPU per frame = both calls (thread CPU time);
- ``runtime_int8_2threads``: two onnxruntime threads (and whether its frames
  are bit-identical to one thread's);
- ``fillin_runtime``: ``step_fillin`` with both feet missing; ``fillin_scipy_cg``:
  the scipy CG reference (``model_export.fillin.free_energy_fill``).

The floor is measured in the same run, on thread CPU time (best of 10-20):
DRAM read bandwidth (streaming a 256 MB array with BLAS sdot) and
single-thread onnxruntime GEMM throughput (512^3 float32/float64 MatMul,
int8 MatMulInteger). The numpy reference runs with one BLAS thread
(``OPENBLAS_NUM_THREADS=1`` unless set). A path's floor is
``max(weight bytes read per step / bandwidth, 2 * MACs per step / throughput)``.
The machine is shared and noisy: compare paths within one run only. Weight
bytes count each matrix once per step (W2 is re-read from cache by the Gibbs
loop), so the floor is optimistic for the Gibbs part.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import tempfile
import time
from pathlib import Path

# one BLAS thread, like the runtime's one onnxruntime thread (effective only if numpy is not loaded yet)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from vpigeon.cliutil import ArgumentParser  # noqa: E402

DEFAULT_STEPS = 10_000


def _parser(prog: str) -> argparse.ArgumentParser:
    p = ArgumentParser(prog=prog, description="latency of one CRBM generation / fill-in step")
    p.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="steps per path (default 10000)")
    p.add_argument("--json", help="write all results to this JSON file")
    p.add_argument("--model", help="model directory (vpigeon train --out); default: random paper-size "
                   "parameters (2 layers, 600/600 hidden, order 12; timing does not depend on the values)")
    p.add_argument("--test-data", help="mocap container (.npz) for the fill-in accuracy check (optional)")
    p.add_argument("--reference-steps", type=int, default=1000,
                   help="steps of the slow scipy CG fill-in reference and of the accuracy checks (default 1000)")
    return p


def percentiles_us(ns: np.ndarray) -> dict:
    """median, p99, p99.9, max of ``ns`` (int64 ns), in microseconds."""
    us = ns.astype(np.float64) / 1e3
    return {"n": int(us.size), "median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "p99_9_us": float(np.percentile(us, 99.9)), "max_us": float(us.max())}


def time_calls(fn, steps: int, warmup: int = 20, cpu: np.ndarray | None = None) -> np.ndarray:
    """Wall time (ns) of ``steps`` calls of ``fn()``, GC off, into a preallocated array.

    With ``cpu`` (int64, length ``steps``) also each call's thread CPU time:
    on a shared machine wall time includes preemption, CPU time does not.
    """
    for _ in range(warmup):
        fn()
    out = np.empty(steps, np.int64)
    cpu = np.empty(steps, np.int64) if cpu is None else cpu
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    gc.collect()
    gc.disable()
    try:
        for i in range(steps):
            c0 = cpu_clock()
            t0 = clock()
            fn()
            out[i] = clock() - t0
            cpu[i] = cpu_clock() - c0
    finally:
        gc.enable()
    return out


def measure(fn, steps: int, warmup: int = 20) -> dict:
    """Wall-time percentiles of ``fn()`` plus its thread-CPU-time percentiles (``cpu_*``)."""
    cpu = np.empty(steps, np.int64)
    result = percentiles_us(time_calls(fn, steps, warmup, cpu))
    result.update({f"cpu_{k}": v for k, v in percentiles_us(cpu).items() if k != "n"})
    return result


class Floor:
    """Machine limits measured in this run (one thread).

    Attributes
    ----------
    dram_read_GBps : float
        Best of streaming reads of a 256 MB array.
    gemm : dict
        GEMM throughput in G(FL)OP/s by kind: "float32", "float64", "int8".
    """

    def __init__(self, dram_read_GBps: float, gemm: dict):
        self.dram_read_GBps, self.gemm = dram_read_GBps, gemm

    def floor_us(self, cost: dict, kind: str) -> float:
        mem_s = cost["weight_bytes"][kind] / (self.dram_read_GBps * 1e9)
        compute_s = 2 * cost["macs"] / (self.gemm[kind] * 1e9)
        return 1e6 * max(mem_s, compute_s)

    def as_dict(self) -> dict:
        return {"dram_read_GBps": self.dram_read_GBps, "sgemm_GFLOPs": self.gemm["float32"],
                "dgemm_GFLOPs": self.gemm["float64"], "int8_GOPs": self.gemm["int8"]}


def _best_cpu_ns(fn, repeats: int) -> int:
    """Least thread CPU time of ``repeats`` calls (preemption by other processes excluded)."""
    cpu = np.empty(repeats, np.int64)
    time_calls(fn, repeats, warmup=2, cpu=cpu)
    return int(cpu.min())


def _dram_read_GBps(repeats: int = 10) -> float:
    big = np.ones(64 * 2**20, np.float32)                 # 256 MB, far beyond the caches
    return big.nbytes / _best_cpu_ns(lambda: np.dot(big, big), repeats)   # BLAS sdot: one streaming read


def _gemm_rate(kind: str, n: int = 512, repeats: int = 20) -> float:
    """Single-thread onnxruntime GEMM (n x n x n) throughput in G(FL)OP/s."""
    import onnxruntime as ort
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    if kind == "int8":
        a = rng.integers(0, 255, (n, n)).astype(np.uint8)
        b = rng.integers(-127, 127, (n, n)).astype(np.int8)
        op, elem, out_elem = "MatMulInteger", TensorProto.UINT8, TensorProto.INT32
    else:
        a = rng.random((n, n)).astype(kind)
        b = rng.random((n, n)).astype(kind)
        op = "MatMul"
        elem = out_elem = TensorProto.FLOAT if kind == "float32" else TensorProto.DOUBLE
    graph = helper.make_graph([helper.make_node(op, ["a", "b"], ["y"])], "gemm",
                              [helper.make_tensor_value_info("a", elem, [n, n])],
                              [helper.make_tensor_value_info("y", out_elem, [n, n])],
                              [numpy_helper.from_array(b, "b")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    return 2 * n**3 / _best_cpu_ns(lambda: sess.run(None, {"a": a}), repeats)


def measure_floor() -> Floor:
    return Floor(_dram_read_GBps(), {k: _gemm_rate(k) for k in ("float32", "float64", "int8")})


def step_cost(model, gibbs: int = 30, fillin_iters: int = 10) -> dict:
    """Weight bytes read and multiply-accumulates of one step, by path kind.

    Generation reads layer 2's ``[A|B]`` (N2 H1 x (H1+H2)), ``W2`` and
    ``W2^T`` (the graphs keep both layouts; the float64 reference one) and
    layer 1's ``A`` and ``W``; the Gibbs loop does 2 (K + 1) products with W2.
    Fill-in reads layer 1's ``[A|B]``, ``W``, ``W^T``.
    """
    l1, l2 = model.layer1, model.layer2
    V, H1 = l1.W.shape
    H2, N, N2 = l2.n_hidden, l1.order, l2.order
    big = N2 * H1 * (H1 + H2)
    small = N * V * V + H1 * V
    gen_macs = big + 2 * (gibbs + 1) * H1 * H2 + small
    fill_macs = N * V * (V + H1) + fillin_iters * 4 * V * H1
    fill_bytes = 4 * (N * V * (V + H1) + 2 * V * H1)
    return {"generate": {"macs": gen_macs,
                         "weight_bytes": {"float32": 4 * (big + 2 * H1 * H2 + small),
                                          "int8": big + 2 * H1 * H2 + 4 * small,
                                          "float64": 8 * (big + H1 * H2 + small)}},
            "fillin": {"macs": fill_macs,
                       "weight_bytes": {"float32": fill_bytes, "int8": fill_bytes,
                                        "float64": 2 * fill_bytes}}}


def random_paper_model(seed: int = 0):
    from model_export.params import CRBMModel, init_params

    rng = np.random.default_rng(seed)
    l1 = init_params(24, 600, 12, rng, scale=0.05)
    l2 = init_params(600, 600, 12, rng, visible="binary", scale=0.05)
    return CRBMModel(l1, l2, np.zeros(24), np.ones(24), rng.standard_normal((24, 24)) * 0.5,
                     {"fps": 120.0, "init_scale": 0.01})


def numpy_reference_step(model):
    """A closure doing one numpy reference step with history update (float64)."""
    from model_export.inference import generate_step_2layer

    rng = np.random.default_rng(1)
    v_past = np.asarray(model.seed_history[-12:][::-1], np.float64).copy()
    h1_past = rng.random((model.layer2.order, model.layer1.n_hidden))
    K, H2 = 30, model.layer2.n_hidden

    def step():
        v, h1 = generate_step_2layer(model, v_past, h1_past, rng.random((K, H2)))
        v_past[1:] = v_past[:-1].copy()
        v_past[0] = v
        h1_past[1:] = h1_past[:-1].copy()
        h1_past[0] = h1
    return step


def onnx_first_built_step(bundle_dir: Path):
    """A closure doing one step the first way it was built: run() with dict feeds."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(bundle_dir / "generate.onnx"), so, providers=["CPUExecutionProvider"])
    with np.load(bundle_dir / "seed.npz") as z:
        state = {"v_past": z["v_past"].copy(), "h1_past": z["h1_past"].copy()}
    rng = np.random.default_rng(2)
    K, H2 = sess.get_inputs()[2].shape

    def step():
        v, h1, _ = sess.run(None, {**state, "u": rng.random((K, H2), dtype=np.float32)})
        state["v_past"] = np.concatenate([v[None], state["v_past"][:-1]])
        state["h1_past"] = np.concatenate([h1[None], state["h1_past"][:-1]])
    return step


def pipelined_frames(rt, steps: int) -> dict:
    """Critical path (step_generate, prepared) and total CPU per frame (thread time)."""
    out = np.zeros(24, np.float32)
    crit = np.empty(steps, np.int64)
    cpu = np.empty(steps, np.int64)
    wall, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    rt.prepare_generate()
    gc.collect()
    gc.disable()
    try:
        for i in range(steps):
            c0 = cpu_clock()
            t0 = wall()
            rt.step_generate(out)          # tick -> pose ready
            crit[i] = wall() - t0
            rt.prepare_generate()          # after the swap, off the critical path
            cpu[i] = cpu_clock() - c0
    finally:
        gc.enable()
    return {"critical_path": percentiles_us(crit), "cpu_per_frame": percentiles_us(cpu)}  # cpu: thread time


def _same_frames(a, b, n: int = 200) -> bool:
    """Whether two runtime models give bit-identical frames for the same seed."""
    fa, fb = np.zeros((n, 24), np.float32), np.zeros((n, 24), np.float32)
    for rt, frames in ((a, fa), (b, fb)):
        rt.reset(11)
        for t in range(n):
            rt.step_generate(frames[t])
    return fa.tobytes() == fb.tobytes()


def fillin_paths(model, rt, steps: int, ref_steps: int) -> dict:
    from model_export.crbm import dynamic_biases
    from model_export.fillin import free_energy_fill

    known = np.arange(24) < 12                       # both feet missing
    frame = np.zeros(24, np.float32)
    rt.reset(3)
    rt.step_generate(frame)
    partial = frame.copy()
    out = np.zeros(24, np.float32)
    runtime = measure(lambda: rt.step_fillin(partial, known, out), steps)
    l1 = model.layer1
    past = np.asarray(model.seed_history[-12:][::-1], np.float64).reshape(1, -1)
    bv, bh = dynamic_biases(l1, past)
    frame_norm = (partial - model.norm_mean) / model.norm_std
    start = np.where(known, frame_norm, model.seed_history[-1])[None]   # missing dims from the previous frame
    ref = measure(lambda: free_energy_fill(l1, bv, bh, start, known), ref_steps, warmup=3)
    return {"fillin_runtime": runtime, "fillin_scipy_cg": ref}


_POSITION_COLS = np.array([0, 1, 2, 6, 7, 8, 12, 13, 14, 18, 19, 20])
_ANGLE_COLS = np.setdiff1d(np.arange(24), _POSITION_COLS)


def _error_summary(diffs: np.ndarray) -> dict:
    """Max and median over steps of the per-step max |error|; (S, 24) un-normalised diffs."""
    pos, ang = np.abs(diffs[:, _POSITION_COLS]).max(1), np.abs(diffs[:, _ANGLE_COLS]).max(1)
    return {"max_mm": float(pos.max()), "median_mm": float(np.median(pos)),
            "max_rad": float(ang.max()), "median_rad": float(np.median(ang))}


def generation_accuracy(model, n_states: int = 200) -> dict:
    """One-step error of each graph variant against the float64 numpy reference.

    The reference chain runs ``n_states`` steps; at every state each variant
    steps once from the same (float32-rounded) history with the same noise.
    Errors are of the un-normalised frame: mm on position dims, rad on angles.
    """
    import onnxruntime as ort

    from model_export.export import seed_arrays
    from model_export.inference import generate_step_2layer
    from model_export.onnx_graphs import build_generate_2layer

    variants = {"float32": build_generate_2layer(model, 30, np.float32),
                "float16_storage": build_generate_2layer(model, 30, np.float16),
                "int8": build_generate_2layer(model, 30, np.float16, int8=True)}
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sessions = {k: ort.InferenceSession(m.SerializeToString(), so, providers=["CPUExecutionProvider"])
                for k, m in variants.items()}
    seed = seed_arrays(model)
    v_past, h1_past = seed["v_past"].astype(np.float64), seed["h1_past"].astype(np.float64)
    rng = np.random.default_rng(5)
    diffs = {k: np.zeros((n_states, 24)) for k in sessions}
    for t in range(n_states):
        u = rng.random((30, model.layer2.n_hidden), dtype=np.float32)
        feed = {"v_past": v_past.astype(np.float32), "h1_past": h1_past.astype(np.float32), "u": u}
        v, h1 = generate_step_2layer(model, feed["v_past"].astype(np.float64),
                                     feed["h1_past"].astype(np.float64), u.astype(np.float64))
        for k, sess in sessions.items():
            diffs[k][t] = (sess.run(["v"], feed)[0] - v) * model.norm_std
        v_past = np.vstack([v[None], v_past[:-1]])
        h1_past = np.vstack([h1[None], h1_past[:-1]])
    return {k: _error_summary(d) for k, d in diffs.items()}


def fillin_accuracy(model, data_path: str, n_frames: int = 200, iters: int | None = None) -> dict:
    """Fill-in graph (float16 storage) vs converged scipy CG on frames of a mocap container.

    Masks: both feet, right foot, head missing. Reports the max |frame - CG|
    (mm / rad) and the max free-energy excess F(graph) - F(CG).
    """
    import onnxruntime as ort

    from model_export.container import load
    from model_export.crbm import dynamic_biases, free_energy
    from model_export.fillin import free_energy_fill
    from model_export.onnx_graphs import DEFAULT_FILLIN_ITERS, build_fillin

    data, l1 = load(data_path), model.layer1
    frames = (data.frames - model.norm_mean) / model.norm_std
    bounds = list(data.sequence_starts) + [len(frames)]
    valid = np.concatenate([np.arange(a + l1.order, b) for a, b in zip(bounds[:-1], bounds[1:])])
    chosen = np.random.default_rng(0).choice(valid, min(n_frames, valid.size), replace=False)
    graph = build_fillin(model, iters or DEFAULT_FILLIN_ITERS, np.float16)
    sess = ort.InferenceSession(graph.SerializeToString(), providers=["CPUExecutionProvider"])
    masks = {"both_feet": np.arange(24) < 12, "right_foot": np.arange(24) < 18,
             "head": (np.arange(24) < 6) | (np.arange(24) >= 12)}
    out = {}
    for name, known in masks.items():
        diffs, excess = [], []
        for t in chosen:
            v_past = frames[t - l1.order:t][::-1]
            bv, bh = dynamic_biases(l1, v_past.reshape(1, -1))
            ref = free_energy_fill(l1, bv, bh, np.where(known, frames[t], v_past[0])[None], known, 1e-9)
            partial = np.where(known, data.frames[t], np.nan).astype(np.float32)
            v, _, frame = sess.run(None, {"v_past": v_past.astype(np.float32), "partial": partial,
                                          "known": known.astype(np.float32)})
            diffs.append(frame - (ref[0] * model.norm_std + model.norm_mean))
            excess.append(free_energy(l1, v[None].astype(np.float64), bv, bh)[0] - free_energy(l1, ref, bv, bh)[0])
        out[name] = {**_error_summary(np.array(diffs)), "max_free_energy_excess": float(max(excess))}
    return out


def run_benchmark(model, steps: int, ref_steps: int) -> dict:
    from controller.runtime_model import RuntimeModel
    from model_export.export import export_model

    floor = measure_floor()
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        bundle = Path(tmp) / "bundle"
        export_model(model, bundle, weights="float16", int8=True)
        results["numpy_reference"] = measure(numpy_reference_step(model), steps, 3)
        results["onnx_first_built"] = measure(onnx_first_built_step(bundle), steps)
        rts = {p: RuntimeModel.load(bundle, precision=p) for p in ("float32", "int8")}
        for precision, rt in rts.items():
            out = np.zeros(24, np.float32)
            results[f"runtime_{precision}"] = measure(lambda: rt.step_generate(out), steps)
        results["runtime_int8_pipelined"] = pipelined_frames(rts["int8"], steps)
        two = RuntimeModel.load(bundle, precision="int8", threads=2)
        out2 = np.zeros(24, np.float32)
        results["runtime_int8_2threads"] = measure(lambda: two.step_generate(out2), ref_steps)
        results["runtime_int8_2threads"]["bit_identical_to_1_thread"] = _same_frames(rts["int8"], two)
        results.update(fillin_paths(model, rts["float32"], steps, ref_steps))
    cost = step_cost(model)
    for name, r in results.items():
        kind = "int8" if "int8" in name else ("float64" if name in ("numpy_reference", "fillin_scipy_cg")
                                              else "float32")
        path_floor = floor.floor_us(cost["fillin" if name.startswith("fillin") else "generate"], kind)
        for leaf in (r.values() if "critical_path" in r else [r]):
            leaf["floor_us"] = path_floor
            leaf["median_over_floor"] = leaf["median_us"] / path_floor
    return {"results": results, "floor": floor.as_dict(), "cost": cost,
            "accuracy_vs_numpy_reference": generation_accuracy(model, min(200, ref_steps))}


def machine() -> dict:
    return {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "load_avg_1min": os.getloadavg()[0], "python": platform.python_version(),
            "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")}


def format_table(report: dict) -> str:
    lines = [f"{'path':<38}{'n':>6}{'median':>8}{'p99':>8}{'p99.9':>8}{'max':>8}{'cpu med':>8}{'cpu p99':>8}"
             f"{'floor':>7}{'x floor':>8}   (us)"]
    for name, r in report["results"].items():
        leaves = [(f"{name}.{k}", v) for k, v in r.items()] if "critical_path" in r else [(name, r)]
        for label, x in leaves:
            cpu = [f"{x[k]:>8.0f}" if k in x else f"{'':>8}" for k in ("cpu_median_us", "cpu_p99_us")]
            lines.append(f"{label:<38}{x['n']:>6}{x['median_us']:>8.0f}{x['p99_us']:>8.0f}{x['p99_9_us']:>8.0f}"
                         f"{x['max_us']:>8.0f}{''.join(cpu)}{x['floor_us']:>7.0f}{x['median_over_floor']:>8.1f}")
    f = report["floor"]
    lines.append(f"floor: DRAM read {f['dram_read_GBps']:.1f} GB/s, float32 GEMM {f['sgemm_GFLOPs']:.1f} "
                 f"GFLOP/s, int8 GEMM {f['int8_GOPs']:.1f} GOP/s (1 thread)")
    for k, a in report["accuracy_vs_numpy_reference"].items():
        lines.append(f"one-step error vs numpy reference, {k:<16}: max {a['max_mm']:.2g} mm / "
                     f"{a['max_rad']:.2g} rad, median {a['median_mm']:.2g} mm / {a['median_rad']:.2g} rad")
    ref, fast = report["results"]["numpy_reference"], report["results"]["runtime_int8"]
    lines.append(f"speed-up of runtime_int8 over numpy_reference (median): "
                 f"{ref['median_us'] / fast['median_us']:.1f}x")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    args = _parser(argv[0]).parse_args(argv[1:])
    if args.model:
        from model_export.inference import load_model
        model, source = load_model(args.model), args.model
    else:
        model, source = random_paper_model(), "random paper-size parameters"
    ref_steps = args.reference_steps
    report = run_benchmark(model, args.steps, ref_steps)
    report.update(machine=machine(), model=source, steps=args.steps, reference_steps=ref_steps)
    if args.test_data:
        report["fillin_accuracy_vs_scipy_cg"] = fillin_accuracy(model, args.test_data)
        for k, a in report["fillin_accuracy_vs_scipy_cg"].items():
            print(f"fill-in vs scipy CG, {k:<10}: max {a['max_mm']:.2g} mm / {a['max_rad']:.2g} rad, "
                  f"free-energy excess max {a['max_free_energy_excess']:.2g}")
    print(format_table(report))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    return 0

"""The model the rig loop runs: a verified bundle on onnxruntime.

``RuntimeModel`` is the contract of docs/ARCHITECTURE.md ("Runtime seams").
Every buffer is allocated in :meth:`RuntimeModel.__init__`: the history rings
(:class:`controller.history.HistoryRing`), the noise buffers, the graph
outputs. Inputs and outputs are bound once per window with onnxruntime
IOBinding onto those numpy buffers, so a step allocates no arrays.

Noise comes from ``numpy.random.Generator(PCG64(seed))`` into the
preallocated buffers, drawn once per generated frame in frame order; with
one thread (the default) the same seed and the same calls give bit-identical
frames across runs.

Pipelining (extension of the contract): a generated frame depends only on
the history and its noise, so :meth:`prepare_generate` may compute frame
t+1 right after frame t is out (after the swap, off the critical path);
:meth:`step_generate` then only copies it out. Without the call,
:meth:`step_generate` computes the frame itself. Both orders give the same
frames.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort

from controller.bundle import Bundle, check_graph_io, load_bundle
from controller.history import HistoryRing
from vpigeon.errors import BundleError, ModelError


def session_options(threads: int = 1, deterministic: bool = True) -> ort.SessionOptions:
    """onnxruntime options: ``threads`` intra-op threads, sequential, all graph optimisations."""
    so = ort.SessionOptions()
    so.intra_op_num_threads = int(threads)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.use_deterministic_compute = bool(deterministic)
    if threads == 1:
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return so


def _session(bundle: Bundle, name: str, options: ort.SessionOptions) -> ort.InferenceSession:
    try:
        sess = ort.InferenceSession(str(bundle.graph_path(name)), options,
                                    providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types
        raise BundleError(f"{bundle.graph_path(name)}: onnxruntime cannot load it ({exc})") from None
    check_graph_io(bundle, name, sess)
    return sess


class _Binding:
    """One session's IOBinding over fixed numpy buffers; history inputs switch by window."""

    def __init__(self, sess: ort.InferenceSession, fixed: dict, rings: dict, outputs: dict):
        self.sess, self.binding = sess, sess.io_binding()
        self.rings = rings
        self.ring_values = {k: [ort.OrtValue.ortvalue_from_numpy(w) for w in r.windows]
                            for k, r in rings.items()}
        self._keep = [ort.OrtValue.ortvalue_from_numpy(a) for a in (*fixed.values(), *outputs.values())]
        for (name, _), value in zip((*fixed.items(), *outputs.items()), self._keep):
            if name in fixed:
                self.binding.bind_ortvalue_input(name, value)
            else:
                self.binding.bind_ortvalue_output(name, value)

    def run(self) -> None:
        for name, ring in self.rings.items():
            self.binding.bind_ortvalue_input(name, self.ring_values[name][ring.pos])
        self.sess.run_with_iobinding(self.binding)


class RuntimeModel:
    """Generation and fill-in steps of a bundle, allocation-free per step.

    Parameters
    ----------
    bundle : controller.bundle.Bundle
    threads : int
        onnxruntime intra-op threads (1: single-threaded, the default).
    deterministic : bool
        onnxruntime deterministic compute (default True).
    precision : {"float32", "int8", "auto"}
        Generation graph: ``generate.onnx`` (float32 arithmetic, matches the
        numpy reference to 1e-4) or ``generate_int8.onnx`` (layer 2 in int8,
        about 2x less CPU, approximate; docs/performance.md). "auto" (the
        default) takes int8 when the bundle has it (the default bundle does).

    Attributes
    ----------
    fps : float
    order : int
        N, frames of visible history.
    layers : int
    """

    def __init__(self, bundle: Bundle, threads: int = 1, deterministic: bool = True,
                 precision: str = "auto"):
        self.bundle, self.fps, self.order, self.layers = bundle, bundle.fps, bundle.order, bundle.layers
        V, H1, K = bundle.n_visible, bundle.hidden[0], bundle.gibbs
        options = session_options(threads, deterministic)
        self._v_hist = HistoryRing(bundle.order, V)
        self._h1_hist = HistoryRing(max(bundle.order2, 1), H1)
        self._u = np.zeros((K, bundle.hidden[-1]), np.float32)            # (K, H_top) uniforms
        self._z = np.zeros(V, np.float32)                                  # (V,) normals (1 layer)
        self._partial = np.zeros(V, np.float32)                            # (V,) un-normalised
        self._known = np.zeros(V, np.float32)                              # (V,) 1 known, 0 missing
        self._v, self._h1, self._frame = (np.zeros(V, np.float32), np.zeros(H1, np.float32),
                                          np.zeros(V, np.float32))
        outputs = {"v": self._v, "h1": self._h1, "frame": self._frame}
        gen_rings = {"v_past": self._v_hist} | ({"h1_past": self._h1_hist} if self.layers == 2 else {})
        gen_fixed = {"u": self._u} | ({} if self.layers == 2 else {"z": self._z})
        self.precision = self._pick_precision(precision)
        graph = "generate_int8" if self.precision == "int8" else "generate"
        self._gen = _Binding(_session(bundle, graph, options), gen_fixed, gen_rings, outputs)
        self._fill = _Binding(_session(bundle, "fillin", options),
                              {"partial": self._partial, "known": self._known},
                              {"v_past": self._v_hist}, outputs)
        self._prepared = False      # _v/_h1/_frame hold the next generated frame
        self._noise_drawn = False   # _u/_z hold the next generated frame's noise
        self.reset(0, None)

    def _pick_precision(self, precision: str) -> str:
        has_int8 = self.bundle.has_graph("generate_int8")
        if precision == "auto":
            return "int8" if has_int8 else "float32"
        if precision not in ("float32", "int8"):
            raise ModelError(f"unknown precision {precision!r}", hint="use float32, int8 or auto")
        if precision == "int8" and not has_int8:
            raise BundleError(f"{self.bundle.path}: has no generate_int8.onnx",
                              hint="re-export with `vpigeon export --int8`, or use precision float32")
        return precision

    @classmethod
    def load(cls, bundle_dir: str | Path, threads: int = 1, deterministic: bool = True,
             precision: str = "auto") -> "RuntimeModel":
        """Load and verify ``bundle_dir``; raises BundleError on any problem."""
        return cls(load_bundle(bundle_dir), threads=threads, deterministic=deterministic,
                   precision=precision)

    # -- state -------------------------------------------------------------
    def reset(self, seed: int, history: np.ndarray | None = None) -> None:
        """Re-seed the noise and restart the history.

        Parameters
        ----------
        seed : int
            Seed of the PCG64 generator.
        history : ndarray of shape (N, 24) or (N + N2, 24), optional
            Un-normalised frames (mm / rad), **lag 1 first**. None: the
            bundle's seed history. For a 2-layer bundle the layer-1 hidden
            history is computed from the frames (rows beyond N give it its
            own past; with only N rows the oldest row is repeated).
        """
        self._rng = np.random.Generator(np.random.PCG64(seed))
        self._prepared = self._noise_drawn = False
        if history is None:
            self._v_hist.fill(self.bundle.seed_v_past)
            if self.layers == 2:
                self._h1_hist.fill(self.bundle.seed_h1_past)
            return
        frames = self._check_history(history)
        norm = ((frames - self.bundle.norm_mean) / self.bundle.norm_std).astype(np.float32)
        if self.layers == 1:
            self._v_hist.fill(norm[:self.order])
            return
        self._fill_h1_from(frames, norm)

    def _check_history(self, history: np.ndarray) -> np.ndarray:
        frames = np.asarray(history, dtype=np.float64)
        V, N = self.bundle.n_visible, self.order
        if frames.ndim != 2 or frames.shape[1] != V or frames.shape[0] < N or not np.all(np.isfinite(frames)):
            raise ModelError(f"reset history has shape {frames.shape}; need (>= {N}, {V}) finite "
                             "un-normalised frames, lag 1 first",
                             hint="pass the last N frames of a recording, newest first")
        return frames

    def _fill_h1_from(self, frames: np.ndarray, norm: np.ndarray) -> None:
        """h1 of the newest N2 frames, each from its own N past frames (fill-in graph, all known)."""
        N, N2 = self.order, self.bundle.order2
        need = N + N2
        if norm.shape[0] < need:
            pad = np.repeat(norm[-1:], need - norm.shape[0], axis=0)
            norm = np.concatenate([norm, pad])
            frames = np.concatenate([frames, np.repeat(frames[-1:], pad.shape[0], axis=0)])
        self._known[:] = 1.0
        h1_rows = np.zeros((N2, self._h1.shape[0]), np.float32)
        for lag in range(N2 - 1, -1, -1):                 # oldest first
            self._v_hist.fill(norm[lag + 1:lag + 1 + N])
            self._partial[:] = frames[lag]
            self._fill.run()
            h1_rows[lag] = self._h1
        self._v_hist.fill(norm[:N])
        self._h1_hist.fill(h1_rows)

    # -- steps -------------------------------------------------------------
    def _draw_noise(self) -> None:
        if not self._noise_drawn:
            self._rng.random(out=self._u, dtype=np.float32)
            if self.layers == 1:
                self._rng.standard_normal(out=self._z, dtype=np.float32)
            self._noise_drawn = True

    def prepare_generate(self) -> None:
        """Compute the next generated frame now (off the critical path); idempotent."""
        if not self._prepared:
            self._draw_noise()
            self._gen.run()
            self._prepared = True

    def step_generate(self, out: np.ndarray) -> None:
        """Write the next generated frame (24,) un-normalised into ``out`` and push it onto the history."""
        self.prepare_generate()
        np.copyto(out, self._frame, casting="same_kind")
        self._push()
        self._prepared = self._noise_drawn = False

    def step_fillin(self, partial: np.ndarray, known: np.ndarray, out: np.ndarray) -> None:
        """Fill the dims of ``partial`` (24,) where ``known`` (24,) bool is False.

        Known dims pass through; the filled frame (un-normalised) goes to
        ``out`` (24,) and onto the history. A frame prepared by
        :meth:`prepare_generate` is discarded, its noise kept for the next
        generated frame (so the noise sequence does not depend on pipelining).
        """
        np.copyto(self._partial, partial, casting="same_kind")
        np.copyto(self._known, known, casting="unsafe")
        self._prepared = False
        self._fill.run()
        np.copyto(out, self._frame, casting="same_kind")
        self._push()

    def _push(self) -> None:
        self._v_hist.push(self._v)
        if self.layers == 2:
            self._h1_hist.push(self._h1)

    @property
    def history(self) -> np.ndarray:
        """A copy of the visible history (N, 24), normalised, lag 1 first (for tests and logs)."""
        return self._v_hist.window.copy()

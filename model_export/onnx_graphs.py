"""ONNX graphs of one CRBM generation step and of one free-energy fill-in.

The graphs implement docs/ARCHITECTURE.md ("One generation / fill-in step")
node for node, in float32, with every random number as an input tensor (no
random ops), so they can be checked against ``model_export.inference`` to
1e-4. Loops have a fixed trip count and are unrolled (K Gibbs iterations,
T conjugate-gradient iterations): a straight-line graph that onnxruntime runs
without control-flow overhead.

Shapes inside the graphs are row vectors ``(1, D)`` so that every product is a
plain ``MatMul``; graph inputs and outputs are ``(D,)`` or ``(N, D)``.

Weight layout: the dynamic biases of a layer are one fused product
``past (1, N*V) @ [A | B] (N*V, V+H)``, split afterwards, so the large
autoregressive matrices are read once, contiguously, per step.

Weight storage: ``weights_dtype=np.float16`` stores every initializer in
float16 followed by a ``Cast`` to float32 (onnxruntime folds the cast when the
session is created, so the arithmetic stays float32); it halves the bundle.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

#: pinned ONNX operator set and IR version of every graph vpigeon writes
OPSET = 17
IR_VERSION = 8
#: default fixed number of conjugate-gradient iterations of the fill-in graph
DEFAULT_FILLIN_ITERS = 5
#: the CG step is -g.d / max(d.H.d, CURVATURE_FLOOR * d.d); see build_fillin
CURVATURE_FLOOR = 0.05

_F32 = TensorProto.FLOAT


@dataclass
class GraphBuilder:
    """Accumulates nodes and initializers with unique names.

    Parameters
    ----------
    weights_dtype : numpy dtype
        Storage type of weight initializers (float32 or float16).
    """

    weights_dtype: type = np.float32
    nodes: list = field(default_factory=list)
    inits: list = field(default_factory=list)
    count: int = 0

    def fresh(self, stem: str) -> str:
        self.count += 1
        return f"{stem}_{self.count}"

    def op(self, op_type: str, *inputs: str, stem: str | None = None, **attrs) -> str:
        """Add a one-output node; returns its output name."""
        out = self.fresh(stem or op_type.lower())
        self.nodes.append(helper.make_node(op_type, list(inputs), [out], **attrs))
        return out

    def ops(self, op_type: str, inputs: list[str], n_out: int, stem: str, **attrs) -> list[str]:
        """Add a node with ``n_out`` outputs; returns their names."""
        outs = [self.fresh(stem) for _ in range(n_out)]
        self.nodes.append(helper.make_node(op_type, inputs, outs, **attrs))
        return outs

    def weight(self, name: str, array: np.ndarray) -> str:
        """A float weight, stored as ``weights_dtype``, seen by the graph as float32."""
        stored = np.ascontiguousarray(array, dtype=self.weights_dtype)
        if self.weights_dtype == np.float32:
            self.inits.append(numpy_helper.from_array(stored, name))
            return name
        self.inits.append(numpy_helper.from_array(stored, name + "_stored"))
        return self.op("Cast", name + "_stored", stem=name, to=_F32)

    def const(self, name: str, array: np.ndarray) -> str:
        """A small exact constant (float32 or int64), never reduced in precision."""
        self.inits.append(numpy_helper.from_array(np.asarray(array), name))
        return name

    def row(self, x: str, n: int) -> str:
        """Reshape ``x`` to a ``(1, n)`` row vector."""
        return self.op("Reshape", x, self.const(self.fresh("shape"), np.array([1, n], np.int64)))

    def flat(self, x: str, out: str, n: int) -> None:
        """Reshape ``x`` to ``(n,)`` under the graph-output name ``out``."""
        shape = self.const(self.fresh("shape"), np.array([n], np.int64))
        self.nodes.append(helper.make_node("Reshape", [x, shape], [out]))

    def linear(self, x: str, w: str, b: str | None) -> str:
        """``x @ w (+ b)``."""
        y = self.op("MatMul", x, w)
        return y if b is None else self.op("Add", y, b)

    def qweight(self, name: str, w: np.ndarray) -> tuple[str, np.ndarray]:
        """int8 weight with a per-column scale: ``w ~ Wq * scale``; returns (name, scale (M,))."""
        col_max = np.abs(w).max(axis=0)
        scale = np.where(col_max > 0, col_max / 127.0, 1.0)
        return self.const(name, np.clip(np.rint(w / scale), -127, 127).astype(np.int8)), scale

    def qlinear(self, x: str, qw: tuple[str, np.ndarray], b: str | None, kind: str) -> str:
        """``x @ w (+ b)`` with ``w`` in int8 (:meth:`qweight`) and ``x`` in uint8.

        ``kind`` says how ``x`` becomes uint8: ``"bool"`` (a Less result,
        exact) or ``"unit"`` (float in [0, 1], DynamicQuantizeLinear: scale
        ``max(x)/255``, zero point 0). Arithmetic is int32 (MatMulInteger),
        rescaled to float32: ``y_j = s_x s_j sum_i q_i Wq_ij``. onnxruntime
        fuses each chain into one DynamicQuantizeMatMul / MatMulIntegerToFloat.
        """
        wq, scale = qw
        w_scale = self.const(self.fresh("w_scale"), scale.astype(np.float32))
        if kind == "bool":
            y = self.op("MatMulInteger", self.op("Cast", x, to=TensorProto.UINT8), wq)
            y_scale = w_scale
        else:
            xq, x_scale, x_zero = self.ops("DynamicQuantizeLinear", [x], 3, "xq")
            y = self.op("MatMulInteger", xq, wq, x_zero)
            y_scale = self.op("Mul", x_scale, w_scale)
        y = self.op("Mul", self.op("Cast", y, to=_F32), y_scale)
        return y if b is None else self.op("Add", y, b)

    def model(self, name: str, inputs: list, outputs: list, doc: str) -> onnx.ModelProto:
        graph = helper.make_graph(self.nodes, name, inputs, outputs, self.inits, doc_string=doc)
        m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="vpigeon", doc_string=doc)
        m.ir_version = IR_VERSION
        onnx.checker.check_model(m, full_check=True)
        return m


def _tensor(name: str, *shape: int):
    return helper.make_tensor_value_info(name, _F32, list(shape))


def _dynamic_biases(g: GraphBuilder, layer, past: str, n_past: int, tag: str) -> tuple[str, str]:
    """``bv (1, V)``, ``bh (1, H)`` from ``past`` of shape (N, V): one fused product."""
    V, H = layer.W.shape
    ab = g.weight(f"{tag}.AB", np.concatenate([layer.A, layer.B], axis=1))      # (N*V, V+H)
    bias = g.weight(f"{tag}.b_vh", np.concatenate([layer.b_v, layer.b_h])[None])  # (1, V+H)
    dyn = g.linear(g.row(past, n_past * V), ab, bias)
    bv, bh = g.ops("Split", [dyn, g.const(g.fresh("split"), np.array([V, H], np.int64))],
                   2, f"{tag}_bias", axis=1)
    return bv, bh


def _dynamic_biases_int8(g: GraphBuilder, layer, past: str, n_past: int, tag: str) -> tuple[str, str]:
    """As :func:`_dynamic_biases`, with ``[A | B]`` in int8 and ``past`` (in [0, 1]) in uint8."""
    V, H = layer.W.shape
    ab = g.qweight(f"{tag}.AB_int8", np.concatenate([layer.A, layer.B], axis=1))
    bias = g.weight(f"{tag}.b_vh", np.concatenate([layer.b_v, layer.b_h])[None])
    dyn = g.qlinear(g.row(past, n_past * V), ab, bias, "unit")
    bv, bh = g.ops("Split", [dyn, g.const(g.fresh("split"), np.array([V, H], np.int64))],
                   2, f"{tag}_bias", axis=1)
    return bv, bh


def _denormalise(g: GraphBuilder, v_row: str, mean: np.ndarray, std: np.ndarray) -> str:
    """``v * std + mean`` in float32 (normalisation constants are kept exact-ish)."""
    s = g.const("norm.std", np.asarray(std, np.float32)[None])
    m = g.const("norm.mean", np.asarray(mean, np.float32)[None])
    return g.op("Add", g.op("Mul", v_row, s), m)


def _uniform_rows(g: GraphBuilder, u: str, K: int) -> list[str]:
    """Split ``u (K, H)`` into K row vectors ``(1, H)``."""
    if K == 1:
        return [u]
    return g.ops("Split", [u], K, "u_row", axis=0)


def _bernoulli(g: GraphBuilder, u_row: str, p: str) -> str:
    """``h = (u < p)`` as float32."""
    return g.op("Cast", g.op("Less", u_row, p), to=_F32)


def build_generate_2layer(model, gibbs: int, weights_dtype=np.float32, int8: bool = False,
                          final: str = "mean") -> onnx.ModelProto:
    """One 2-layer generation step.

    Parameters
    ----------
    model : model_export.params.CRBMModel
        Two layers; ``norm_mean``/``norm_std`` give the ``frame`` output.
    gibbs : int
        K, Gibbs iterations (unrolled).
    weights_dtype : {numpy.float32, numpy.float16}
        Storage of the float weights.
    int8 : bool
        Layer 2's matrices (``[A|B]``, ``W``, ``W^T``) in int8 with per-column
        scales, its real-valued inputs in uint8 (DynamicQuantizeLinear), and
        samples drawn as ``logit(u) < a``: a faster, approximate variant
        (docs/performance.md gives its accuracy).
    final : {"mean", "sample"}
        End of the Gibbs chain, as ``inference.generate_step_2layer``.

    Returns
    -------
    onnx.ModelProto
        Inputs ``v_past (N, V)``, ``h1_past (N2, H1)``, ``u (K, H2)``; outputs
        ``v (V,)`` normalised, ``h1 (H1,)``, ``frame (V,)`` un-normalised.
    """
    l1, l2 = model.layer1, model.layer2
    V, H1 = l1.W.shape
    H2 = l2.n_hidden
    N, N2 = l1.order, l2.order
    g = GraphBuilder(weights_dtype)
    if int8:
        bv2, bh2 = _dynamic_biases_int8(g, l2, "h1_past", N2, "layer2")
        W2, W2T = g.qweight("layer2.W_int8", l2.W), g.qweight("layer2.WT_int8", l2.W.T)
        up = lambda x: g.qlinear(x, W2, bh2, "unit")                              # noqa: E731
        down = lambda x, kind: g.qlinear(x, W2T, bv2, kind)                       # noqa: E731
    else:
        bv2, bh2 = _dynamic_biases(g, l2, "h1_past", N2, "layer2")
        W2 = g.weight("layer2.W", l2.W)
        W2T = g.op("Transpose", W2, stem="layer2.WT")      # folded to a constant by onnxruntime
        up = lambda x: g.linear(x, W2, bh2)                                       # noqa: E731
        down = lambda x, kind: g.linear(x if kind == "unit" else g.op("Cast", x, to=_F32), W2T, bv2)  # noqa: E731
    h1 = g.op("Slice", "h1_past", g.const("zero", np.array([0], np.int64)),
              g.const("one", np.array([1], np.int64)))                           # (1, H1)
    if int8:   # u < sig(a)  <=>  logit(u) < a: one Log for all K rows instead of K Sigmoids
        one = g.const("one_f", np.ones((1, 1), np.float32))
        u = g.op("Log", g.op("Div", "u", g.op("Sub", one, "u")))
        sample = lambda u_row, h1: g.op("Less", u_row, up(h1))                   # noqa: E731
    else:
        u = "u"
        sample = lambda u_row, h1: g.op("Less", u_row, g.op("Sigmoid", up(h1)))  # noqa: E731
    for u_row in _uniform_rows(g, u, gibbs):
        h2 = sample(u_row, h1)                                                   # bool (1, H2)
        h1 = g.op("Sigmoid", down(h2, "bool"))
    if final == "mean":
        h1 = g.op("Sigmoid", down(g.op("Sigmoid", up(h1)), "unit"))              # final mean-field
    ab1 = g.weight("layer1.A", l1.A)
    bias_v = g.linear(g.row("v_past", N * V), ab1, g.weight("layer1.b_v", l1.b_v[None]))
    v = g.op("Add", g.linear(h1, g.weight("layer1.WT", l1.W.T), None), bias_v)
    frame = _denormalise(g, v, model.norm_mean, model.norm_std)
    for name, x, n in (("v", v, V), ("h1", h1, H1), ("frame", frame, V)):
        g.flat(x, name, n)
    return g.model("generate_2layer" + ("_int8" if int8 else ""),
                   [_tensor("v_past", N, V), _tensor("h1_past", N2, H1), _tensor("u", gibbs, H2)],
                   [_tensor("v", V), _tensor("h1", H1), _tensor("frame", V)],
                   "vpigeon 2-layer CRBM generation step (docs/ARCHITECTURE.md)"
                   + (", layer 2 in int8" if int8 else ""))


def build_generate_1layer(model, gibbs: int, weights_dtype=np.float32) -> onnx.ModelProto:
    """One 1-layer generation step (``init_scale`` from ``model.init_scale``).

    Returns
    -------
    onnx.ModelProto
        Inputs ``v_past (N, V)``, ``u (K, H)``, ``z (V,)``; outputs ``v (V,)``
        normalised, ``h1 (H,)`` (the final hidden probabilities ``p``),
        ``frame (V,)`` un-normalised.
    """
    l1 = model.layer1
    V, H = l1.W.shape
    N = l1.order
    g = GraphBuilder(weights_dtype)
    bv, bh = _dynamic_biases(g, l1, "v_past", N, "layer1")
    W, WT = g.weight("layer1.W", l1.W), g.weight("layer1.WT", l1.W.T)
    v0 = g.op("Slice", "v_past", g.const("zero", np.array([0], np.int64)),
              g.const("one", np.array([1], np.int64)))
    scale = g.const("init_scale", np.array(model.init_scale, np.float32))
    v = g.op("Add", v0, g.op("Mul", g.row("z", V), scale))
    for u_row in _uniform_rows(g, "u", gibbs):
        p = g.op("Sigmoid", g.linear(v, W, bh))
        v = g.linear(_bernoulli(g, u_row, p), WT, bv)
    p = g.op("Sigmoid", g.linear(v, W, bh))
    v = g.linear(p, WT, bv)
    frame = _denormalise(g, v, model.norm_mean, model.norm_std)
    for name, x, n in (("v", v, V), ("h1", p, H), ("frame", frame, V)):
        g.flat(x, name, n)
    return g.model("generate_1layer",
                   [_tensor("v_past", N, V), _tensor("u", gibbs, H), _tensor("z", V)],
                   [_tensor("v", V), _tensor("h1", H), _tensor("frame", V)],
                   "vpigeon 1-layer CRBM generation step (docs/ARCHITECTURE.md)")


def _dot(g: GraphBuilder, a: str, b: str) -> str:
    """``sum(a * b)`` of two ``(1, V)`` rows, as a ``(1, 1)`` tensor."""
    return g.op("ReduceSum", g.op("Mul", a, b), keepdims=1)


def _fe_grad(g: GraphBuilder, v: str, fe: dict) -> tuple[str, str]:
    """Masked free-energy gradient ``m * (v - bv - sig(v W + bh) W^T)`` and ``sig(...)``."""
    s = g.op("Sigmoid", g.linear(v, fe["W"], fe["bh"]))
    grad = g.op("Sub", g.op("Sub", v, fe["bv"]), g.op("MatMul", s, fe["WT"]))
    return g.op("Mul", grad, fe["m"]), s


def _cg_iteration(g: GraphBuilder, v: str, grad: str, s: str, d: str, fe: dict):
    """One Polak-Ribiere+ CG iteration with a Newton step along ``d``.

    The Hessian of F is ``I - W diag(s(1-s)) W^T``, so the curvature along
    ``d`` is ``d.d - sum(s(1-s) (d W)^2)`` (``d`` is zero on known dims). The
    step ``-g.d / max(d.H.d, c d.d)`` is exact for the local quadratic model;
    the floor ``c`` keeps it bounded where F is not convex along ``d`` (the
    Hessian's eigenvalues never exceed 1).
    """
    s_slope = g.op("Mul", s, g.op("Sub", fe["one"], s))
    dw = g.op("MatMul", d, fe["W"])
    dd = _dot(g, d, d)
    curv = g.op("Sub", dd, _dot(g, s_slope, g.op("Mul", dw, dw)))
    curv = g.op("Max", curv, g.op("Mul", dd, fe["floor"]))
    alpha = g.op("Div", g.op("Neg", _dot(g, grad, d)), g.op("Add", curv, fe["tiny"]))
    v = g.op("Add", v, g.op("Mul", alpha, d))
    grad_new, s = _fe_grad(g, v, fe)
    beta = g.op("Div", _dot(g, grad_new, g.op("Sub", grad_new, grad)),
                g.op("Add", _dot(g, grad, grad), fe["tiny"]))
    d = g.op("Sub", g.op("Mul", g.op("Relu", beta), d), grad_new)
    return v, grad_new, s, d


def build_fillin(model, iters: int = DEFAULT_FILLIN_ITERS, weights_dtype=np.float32) -> onnx.ModelProto:
    """Free-energy fill-in of the missing dims with layer 1 (Eq. 2, sigma = 1).

    Minimises ``F(v) = 0.5 ||v - bv||^2 - sum softplus(v W + bh)`` over the dims
    where ``known`` is 0 by ``iters`` unrolled conjugate-gradient iterations,
    starting from ``v_past[0]`` on those dims. Known dims keep the (normalised)
    ``partial`` values; NaN in missing dims of ``partial`` is harmless.

    Returns
    -------
    onnx.ModelProto
        Inputs ``v_past (N, V)`` normalised, ``partial (V,)`` **un-normalised**
        (mm / rad), ``known (V,)`` (1.0 known, 0.0 missing); outputs ``v (V,)``
        normalised filled frame, ``h1 (H1,)`` = ``sig(v W + bh)`` (layer-1
        hidden probabilities of the filled frame, for a 2-layer ``h1_past``),
        ``frame (V,)`` un-normalised, known dims copied from ``partial`` exactly.
    """
    l1 = model.layer1
    V, H = l1.W.shape
    N = l1.order
    g = GraphBuilder(weights_dtype)
    bv, bh = _dynamic_biases(g, l1, "v_past", N, "layer1")
    mean = g.const("norm.mean", np.asarray(model.norm_mean, np.float32)[None])
    std = g.const("norm.std", np.asarray(model.norm_std, np.float32)[None])
    known = g.row("known", V)
    fe = {"W": g.weight("layer1.W", l1.W), "WT": g.weight("layer1.WT", l1.W.T), "bv": bv, "bh": bh,
          "m": g.op("Sub", g.const("one", np.ones((1, 1), np.float32)), known),
          "one": "one", "floor": g.const("floor", np.full((1, 1), CURVATURE_FLOOR, np.float32)),
          "tiny": g.const("tiny", np.full((1, 1), 1e-12, np.float32))}
    partial_row = g.row("partial", V)
    partial_norm = g.op("Div", g.op("Sub", partial_row, mean), std)
    v_prev = g.op("Slice", "v_past", g.const("zero", np.array([0], np.int64)),
                  g.const("one_i", np.array([1], np.int64)))
    is_known = g.op("Greater", known, g.const("half", np.full((1, 1), 0.5, np.float32)))
    v = g.op("Where", is_known, partial_norm, v_prev)
    grad, s = _fe_grad(g, v, fe)
    d = g.op("Neg", grad)
    for _ in range(iters):
        v, grad, s, d = _cg_iteration(g, v, grad, s, d, fe)
    frame = g.op("Where", is_known, partial_row, g.op("Add", g.op("Mul", v, std), mean))
    for name, x, n in (("v", v, V), ("h1", s, H), ("frame", frame, V)):
        g.flat(x, name, n)
    return g.model("fillin_1layer",
                   [_tensor("v_past", N, V), _tensor("partial", V), _tensor("known", V)],
                   [_tensor("v", V), _tensor("h1", H), _tensor("frame", V)],
                   f"vpigeon free-energy fill-in, {iters} CG iterations (docs/ARCHITECTURE.md)")

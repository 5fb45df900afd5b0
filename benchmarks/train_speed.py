"""``vpigeon bench train``: CD-k training throughput at paper size, against this machine's GEMM.

For each layer of the paper's model (layer 1: Gaussian, V = 24, H = 600,
N = 12; layer 2: binary, V = 600, H = 600, N = 12) and each precision, one
epoch of :func:`model_export.training.train_layer` (CD-10, minibatches of
100) runs on ``--frames`` random frames. Reported per case:

- ``frames_epochs_per_s``: training frames x epochs / s;
- ``gflops``: the analytic multiply-add count of CD-k (:func:`cd_flops_per_frame`)
  times that throughput;
- ``gemm_ratio``: ``gflops`` / the GEMM throughput of the same precision,
  measured in the same run (square matrices, ``--gemm-n``), i.e. the share
  of the machine's matrix-multiply speed the trainer reaches.

The machine may be shared: compare numbers of one run only.
"""

from __future__ import annotations

import json
import time

import numpy as np
from vpigeon.cliutil import ArgumentParser

#: the paper's layer shapes: name -> (visible, hidden, order, unit type)
PAPER_LAYERS = {"layer1": (24, 600, 12, "gaussian"), "layer2": (600, 600, 12, "binary")}


def cd_flops_per_frame(V: int, H: int, N: int, k: int) -> float:
    """Floating-point operations of one CD-k update per training frame.

    Dynamic biases ``2 P (V + H)`` with ``P = N V``; positive hiddens ``2 V H``;
    k Gibbs steps ``4 k V H``; gradients of W ``4 V H`` and of A, B ``2 P (V + H)``.
    """
    P = N * V
    return 4.0 * P * (V + H) + 2.0 * V * H + 4.0 * k * V * H + 4.0 * V * H


def gemm_gflops(dtype: str, n: int = 1024, seconds: float = 1.0) -> float:
    """Best GEMM throughput (GFLOP/s) of ``(n, n) @ (n, n)`` in ``dtype`` over ~``seconds``."""
    rng = np.random.default_rng(0)
    a, b = (rng.standard_normal((n, n)).astype(dtype) for _ in range(2))
    out = np.empty((n, n), dtype)
    np.matmul(a, b, out=out)
    best, end = float("inf"), time.perf_counter() + seconds
    while time.perf_counter() < end:
        t0 = time.perf_counter()
        np.matmul(a, b, out=out)
        best = min(best, time.perf_counter() - t0)
    return 2.0 * n ** 3 / best / 1e9


def train_throughput(layer: str, dtype: str, frames: int, epochs: int = 1, cd_k: int = 10) -> dict:
    """Time ``epochs`` epochs of one paper-size layer on random data."""
    from model_export.training import TrainConfig, train_layer

    V, H, N, visible = PAPER_LAYERS[layer]
    rng = np.random.default_rng(1)
    data = rng.standard_normal((frames, V)) if visible == "gaussian" else rng.random((frames, V))
    config = TrainConfig(hidden=H, order=N, epochs=epochs, cd_k=cd_k, dtype=dtype)
    t0 = time.perf_counter()
    train_layer(data, np.array([0]), visible, config, seed=0, progress=False)
    elapsed = time.perf_counter() - t0
    rate = (frames - N) * epochs / elapsed
    return {"layer": layer, "dtype": dtype, "frames": frames - N, "epochs": epochs,
            "seconds": elapsed, "frames_epochs_per_s": rate,
            "gflops": rate * cd_flops_per_frame(V, H, N, cd_k) / 1e9}


def run(frames: int = 3000, dtypes=("float32", "float64"), gemm_n: int = 1024) -> list[dict]:
    """Every (layer, dtype) case with its GEMM ratio; a list of dicts."""
    results = []
    for dtype in dtypes:
        peak = gemm_gflops(dtype, gemm_n)
        for layer in PAPER_LAYERS:
            r = train_throughput(layer, dtype, frames)
            r.update(gemm_gflops=peak, gemm_ratio=r["gflops"] / peak)
            results.append(r)
    return results


def main(argv: list[str]) -> int:
    p = ArgumentParser(prog=argv[0] if argv else "vpigeon bench train",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=3000, help="random training frames (3000)")
    p.add_argument("--dtype", choices=("float32", "float64", "both"), default="both")
    p.add_argument("--gemm-n", type=int, default=1024)
    p.add_argument("--json", help="also write the results to this JSON file")
    args = p.parse_args(argv[1:])
    dtypes = ("float32", "float64") if args.dtype == "both" else (args.dtype,)
    results = run(args.frames, dtypes, args.gemm_n)
    print(f"{'layer':7} {'dtype':8} {'frames*epochs/s':>16} {'GFLOP/s':>8} {'GEMM GFLOP/s':>13} {'ratio':>6}")
    for r in results:
        print(f"{r['layer']:7} {r['dtype']:8} {r['frames_epochs_per_s']:16.0f} {r['gflops']:8.1f} "
              f"{r['gemm_gflops']:13.1f} {r['gemm_ratio']:6.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys
    sys.exit(main(sys.argv))

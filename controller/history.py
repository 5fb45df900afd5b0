"""A history of fixed-size vectors that rolls without allocating or shifting.

The model graphs take the history as one contiguous ``(N, D)`` array, lag 1
first. :class:`HistoryRing` keeps a ``(2N, D)`` buffer and writes every new
row twice (at ``p`` and ``p + N``), so the window ``buf[p:p + N]`` is always
contiguous and lag-1-first; pushing costs two row copies and nothing else.
The N possible windows are fixed views, made once, so a caller can bind
them to onnxruntime once (see :attr:`windows`).
"""

from __future__ import annotations

import numpy as np


class HistoryRing:
    """Last ``n`` rows of width ``dim``, newest first.

    Parameters
    ----------
    n : int
        Number of rows kept (N).
    dim : int
        Row width (D).
    dtype : numpy dtype
        float32 by default.
    """

    def __init__(self, n: int, dim: int, dtype=np.float32):
        self.n, self.dim = n, dim
        self._buf = np.zeros((2 * n, dim), dtype=dtype)
        #: the n contiguous ``(n, dim)`` views; ``windows[pos]`` is the current one
        self.windows = tuple(self._buf[p:p + n] for p in range(n))
        self.pos = 0

    @property
    def window(self) -> np.ndarray:
        """The history ``(n, dim)``, row 0 = newest (lag 1). A view: do not keep it across pushes."""
        return self.windows[self.pos]

    def push(self, row: np.ndarray) -> None:
        """Make ``row`` (dim,) the newest entry; the oldest drops out. Allocation-free."""
        pos = self.pos - 1 if self.pos else self.n - 1
        self._buf[pos] = row
        self._buf[pos + self.n] = row
        self.pos = pos

    def fill(self, rows: np.ndarray) -> None:
        """Replace the whole history with ``rows`` (n, dim), lag 1 first."""
        rows = np.asarray(rows)
        if rows.shape != (self.n, self.dim):
            raise ValueError(f"history rows have shape {rows.shape}, expected {(self.n, self.dim)}")
        self._buf[:self.n] = rows
        self._buf[self.n:] = rows
        self.pos = 0

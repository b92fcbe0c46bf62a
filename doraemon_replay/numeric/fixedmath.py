"""Linear algebra in a fixed order of IEEE operations, the same on every CPU.

Whatever is logged, compared by strict replay or decides an action is computed here
instead of by BLAS (``np.dot``, ``@``, ``np.linalg``). OpenBLAS picks its kernel by the
CPU it runs on (FMA or not, SIMD width, blocking), so the same product differs in its
last bits between a laptop and a cloud runner, and a golden log recorded on one
diverges on the other. numpy's elementwise ufuncs (``*``, ``+``, ``sqrt``) round each
operation once, as IEEE 754 says, whatever SIMD width runs them; so every function
below is built from elementwise operations only, in an order written down here:

- a sum of ``k`` terms is a halving tree: pad to the next power of two with zeros,
  then repeatedly add the upper half to the lower half (``t[:h] + t[h:]``), so term
  ``i`` meets term ``i + h`` first;
- a product of small matrices sums its inner dimension left to right
  (``(a0 b0 + a1 b1) + a2 b2``), each product rounded before its sum (no FMA).

Numbers: a float32 embedding's products are exact in float64 (24 + 24 bits), so only
the sums round. The results differ from BLAS's in the last bits, never by more than
the rounding of the sum. No library offers this (numpy's reductions, einsum and
matmul leave the order to the implementation), hence this module.
"""

from __future__ import annotations

import numpy as np

from doraemon_replay.numeric import compiled

_BLOCK_BYTES = 1 << 24  # the Gram matrix is built in row blocks of at most this many bytes


def tree_sum(terms: np.ndarray) -> np.ndarray:
    """The sum over the last axis of ``terms`` (float64), as a halving tree."""
    t = np.asarray(terms, dtype=np.float64)
    k = t.shape[-1]
    if k == 0:
        return np.zeros(t.shape[:-1])
    width = 1 << (k - 1).bit_length()
    if width != k:
        padded = np.zeros((*t.shape[:-1], width))
        padded[..., :k] = t
        t = padded
    while width > 1:
        width //= 2
        t = t[..., :width] + t[..., width:]
    return t[..., 0]


def dot(a: np.ndarray, b: np.ndarray) -> float:
    """``a . b`` of two 1-D vectors (the compiled kernel, where built, does the same
    operations: it is called per memory node, where numpy's calls cost ten times more)."""
    kern = compiled.kernels()
    if kern is not None and a.ndim == b.ndim == 1 and a.dtype in _DOT_TYPES \
            and b.dtype == np.float64 and a.flags.c_contiguous and b.flags.c_contiguous \
            and a.shape == b.shape:
        return float(kern.tree_dot(a, a.dtype == np.float32, b))
    return float(tree_sum(np.multiply(a, b, dtype=np.float64)))


_DOT_TYPES = (np.dtype(np.float32), np.dtype(np.float64))


def row_dots(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``m @ v``: the dot product of each row of ``m`` (n, k) with ``v`` (k,)."""
    return tree_sum(np.multiply(m, v, dtype=np.float64))


def gram(m: np.ndarray) -> np.ndarray:
    """``m @ m.T`` (n, n), each entry a :func:`dot` of two rows (so it is symmetric)."""
    m = np.ascontiguousarray(m, dtype=np.float64)
    n, k = m.shape
    out = np.empty((n, n))
    kern = compiled.kernels()
    if kern is not None:
        kern.tree_gram(m, n, k, out)
        return out
    rows = max(1, _BLOCK_BYTES // max(1, 8 * n * max(k, 1)))
    for i in range(0, n, rows):
        out[i:i + rows] = tree_sum(m[i:i + rows, None, :] * m[None, :, :])
    return out


def norm(v: np.ndarray) -> float:
    """The Euclidean norm of a 1-D vector: ``sqrt(v . v)`` (sqrt is correctly rounded)."""
    return float(np.sqrt(dot(v, v)))


def matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` for a small inner dimension (rotations, 4x4 transforms, point sets),
    summed left to right: ``((a0 b0 + a1 b1) + a2 b2) + ...``. ``b`` may be a vector."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    vec = b.ndim == 1
    b2 = b[:, None] if vec else b
    if a.shape[-1] != b2.shape[0]:
        raise ValueError(f"matmul: shapes {a.shape} and {b.shape} do not align")
    if a.ndim == 2 and a.shape[0] <= _ROWWISE and b2.shape[1] > a.shape[0]:
        kern = compiled.kernels()
        if kern is not None:  # one pass over the points, the same operations
            a_c, b_c = np.ascontiguousarray(a), np.ascontiguousarray(b2)
            rows = np.empty((a.shape[0], b2.shape[1]))
            kern.small_matmul(a_c, b_c, a.shape[0], a.shape[1], b2.shape[1], rows)
        else:
            rows = _rowwise(a, b2)
        return rows[:, 0] if vec else rows
    # Two buffers for the whole product: each term rounded into ``term``, then added into
    # ``acc``, the same operations as ``acc + a * b``.
    acc: np.ndarray = np.multiply(a[..., :, 0:1], b2[0:1, :])
    term = np.empty_like(acc) if b2.shape[0] > 1 else acc
    for j in range(1, b2.shape[0]):
        np.multiply(a[..., :, j:j + 1], b2[j:j + 1, :], out=term)
        np.add(acc, term, out=acc)
    out: np.ndarray = acc[..., 0] if vec else acc
    return out


def matvec_floats(rows: list[list[float]], v: list[float]) -> list[float]:
    """:func:`matmul` of a small matrix (as nested Python lists) and a vector, in Python
    floats: the same left-to-right sums, each product and sum an IEEE double operation
    rounded once, as numpy's ufuncs round them, so the same bits, without numpy's per-call
    cost (a projection of one point makes eight ufunc calls on four numbers)."""
    out = []
    for row in rows:
        if len(row) != len(v):
            raise ValueError(f"matvec_floats: a row of {len(row)} and a vector of {len(v)}")
        acc = row[0] * v[0]
        for j in range(1, len(v)):
            acc = acc + row[j] * v[j]
        out.append(acc)
    return out


_ROWWISE = 8  # a product with this few rows (a rotation of a frame's points) goes row by row


def _rowwise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`matmul` one output row at a time, as scalar-times-row ufuncs: the very same
    operations, about seven times faster than the broadcast (m, 1) x (1, n) products on a
    camera frame's points (numpy's outer loops are slow there)."""
    m, k = a.shape
    out = np.empty((m, b.shape[1]))
    term = np.empty(b.shape[1])
    for i in range(m):
        row = out[i]
        np.multiply(b[0], a[i, 0], out=row)
        for j in range(1, k):
            np.multiply(b[j], a[i, j], out=term)
            np.add(row, term, out=row)
    return out


def rigid_inverse(t: np.ndarray) -> np.ndarray:
    """The inverse of a rigid 4x4 transform ``[R t; 0 1]``: ``[R^T, -R^T t; 0 1]`` (no LU:
    a rotation's inverse is its transpose)."""
    t = np.asarray(t, dtype=np.float64)
    out = np.zeros((4, 4))
    rt = t[:3, :3].T.copy()
    out[:3, :3] = rt
    out[:3, 3] = -matmul(rt, t[:3, 3])
    out[3, 3] = 1.0
    return out

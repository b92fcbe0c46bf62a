"""The fixed-order arithmetic: BLAS's values within rounding, and its own order exactly."""

from __future__ import annotations

import numpy as np
import pytest

from doraemon_replay.numeric import fixedmath


def test_tree_sum_is_the_halving_tree_written_out() -> None:
    rng = np.random.default_rng(1)
    for k in (1, 2, 3, 5, 8, 384, 1000):
        v = rng.normal(size=k)
        width = 1 << (k - 1).bit_length()
        t = list(v) + [0.0] * (width - k)
        while len(t) > 1:
            h = len(t) // 2
            t = [t[i] + t[i + h] for i in range(h)]
        assert fixedmath.tree_sum(v) == t[0]


def test_products_agree_with_blas_to_rounding_and_are_exact_for_float32_inputs() -> None:
    rng = np.random.default_rng(2)
    e = rng.normal(size=(40, 384)).astype(np.float32)
    q = rng.normal(size=384)
    np.testing.assert_allclose(fixedmath.row_dots(e, q), e.astype(np.float64) @ q, rtol=1e-12,
                               atol=1e-12)
    g = fixedmath.gram(e)
    assert np.array_equal(g, g.T)
    np.testing.assert_allclose(g, e.astype(np.float64) @ e.astype(np.float64).T, rtol=1e-12,
                               atol=1e-11)
    assert all(fixedmath.dot(e[i], q) == fixedmath.row_dots(e, q)[i] for i in range(40))
    assert fixedmath.norm(q) == pytest.approx(float(np.linalg.norm(q)), rel=1e-15)


def test_small_products_sum_left_to_right_without_fma() -> None:
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(3, 3)), rng.normal(size=(3, 7))
    want = np.array([[(a[i, 0] * b[0, j] + a[i, 1] * b[1, j]) + a[i, 2] * b[2, j]
                      for j in range(7)] for i in range(3)])
    assert np.array_equal(fixedmath.matmul(a, b), want)
    assert np.array_equal(fixedmath.matmul(a, b[:, 0]), want[:, 0])
    with pytest.raises(ValueError):
        fixedmath.matmul(a, b.T)


def test_rigid_inverse_inverts_a_pose() -> None:
    c, s = np.cos(0.7), np.sin(0.7)
    t = np.array([[c, -s, 0, 1.5], [s, c, 0, -2.0], [0, 0, 1, 0.4], [0, 0, 0, 1.0]])
    np.testing.assert_allclose(fixedmath.matmul(fixedmath.rigid_inverse(t), t), np.eye(4),
                               atol=1e-15)
    np.testing.assert_allclose(fixedmath.rigid_inverse(t), np.linalg.inv(t), atol=1e-15)


BLAS_NAMES = {"dot", "matmul", "einsum", "tensordot", "vdot", "linalg"}


def test_no_blas_call_in_the_package() -> None:
    """Every product of the package goes through fixedmath: no ``@``, ``np.dot``,
    ``np.linalg``, ``matmul`` or ``einsum`` anywhere else (BLAS picks its kernel by CPU)."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    found = []
    for folder in ("doraemon_replay", "recorders", "evaluators"):
        for path in sorted((root / folder).rglob("*.py")):
            if path.name == "fixedmath.py":
                continue
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, (ast.BinOp, ast.AugAssign)) and isinstance(node.op, ast.MatMult):
                    found.append(f"{path.relative_to(root)}:{node.lineno}: @")
                elif isinstance(node, ast.Attribute) and (
                        node.attr in BLAS_NAMES or (node.attr in ("inner", "outer") and isinstance(
                            node.value, ast.Name) and node.value.id in ("np", "numpy"))) and not (
                        isinstance(node.value, ast.Name) and node.value.id == "fixedmath"):
                    found.append(f"{path.relative_to(root)}:{node.lineno}: .{node.attr}")
    assert found == []


def test_the_compiled_dot_and_gram_are_the_numpy_ones_bit_for_bit(kernels: str) -> None:
    rng = np.random.default_rng(4)
    for k in (0, 1, 3, 384, 513):
        a32 = rng.normal(size=k).astype(np.float32)
        a64, b = rng.normal(size=k), rng.normal(size=k)
        assert fixedmath.dot(a32, b) == float(fixedmath.tree_sum(a32.astype(np.float64) * b))
        assert fixedmath.dot(a64, b) == float(fixedmath.tree_sum(a64 * b))
    for n, k in ((17, 384), (9, 1), (9, 2), (3, 5), (20, 3), (1, 7), (0, 4), (4, 0)):
        m = rng.normal(size=(n, k))
        m[:1, :1] = -0.0  # a signed zero takes the same additions on both paths
        want = np.array([[float(fixedmath.tree_sum(m[i] * m[j])) for j in range(n)]
                         for i in range(n)]).reshape(n, n)
        assert fixedmath.gram(m).tobytes() == want.tobytes(), (n, k)


def test_the_row_by_row_product_is_the_broadcast_one(kernels: str) -> None:
    rng = np.random.default_rng(5)
    for m, k, n in ((3, 3, 1000), (2, 3, 77), (8, 3, 9), (4, 4, 5), (1, 2, 3), (9, 3, 50)):
        a, b = rng.normal(size=(m, k)), rng.normal(size=(k, n))
        acc = a[:, 0:1] * b[0:1, :]
        for j in range(1, k):
            acc = acc + a[:, j:j + 1] * b[j:j + 1, :]
        assert fixedmath.matmul(a, b).tobytes() == acc.tobytes(), (m, k, n)


def test_the_python_float_product_is_matmuls_own_bits() -> None:
    # project()'s path: a rigid transform's inverse times a homogeneous point, in Python
    # floats, is fixedmath.matmul's value bit for bit (and so the logged endpoint pixels).
    rng = np.random.default_rng(11)
    for n in (1, 3, 4, 6):
        for _ in range(200):
            a = rng.normal(size=(n, n)) * rng.choice([1e-3, 1.0, 1e3])
            v = rng.normal(size=n) * rng.choice([1e-3, 1.0, 1e3])
            want = fixedmath.matmul(a, v)
            got = np.array(fixedmath.matvec_floats(a.tolist(), v.tolist()))
            assert got.tobytes() == want.tobytes()
    t = np.eye(4)
    t[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    t[:3, 3] = [0.3, -1.7, 0.88]
    inv = fixedmath.rigid_inverse(t)
    point = [1.25, -0.5, 0.0, 1.0]
    assert np.array(fixedmath.matvec_floats(inv[:3].tolist(), point)).tobytes() \
        == fixedmath.matmul(inv, np.array(point))[:3].tobytes()
    with pytest.raises(ValueError, match="matvec_floats"):
        fixedmath.matvec_floats([[1.0, 2.0]], [1.0])

"""fieldsense.gp.nogil: scipy's LAPACK and BLAS routines called with the interpreter's lock
released. Oracles: the wrappers they replace (scipy.linalg.solve_triangular,
scipy.linalg.blas.dgemm, numpy.linalg.eigvalsh), to the bit, and the definitions (a x = b,
Sigma - C'C, A v = w v) to rounding."""

from __future__ import annotations

from typing import Literal

import numpy as np
import pytest
from numpy.linalg import LinAlgError
from scipy.linalg import blas, solve_triangular

from fieldsense.gp import nogil


def _factor(n: int, seed: int) -> np.ndarray:
    a = np.random.default_rng(seed).standard_normal((n, 2 * n))
    return np.linalg.cholesky(a @ a.T / (2 * n) + np.eye(n))


@pytest.mark.parametrize("order", ["C", "F"])
@pytest.mark.parametrize("lower", [True, False])
@pytest.mark.parametrize("trans", [False, True])
@pytest.mark.parametrize("rhs", [(), (1,), (7,), (40,)])
def test_triangular_solves_are_scipys_to_the_bit(
    order: Literal["C", "F"], lower: bool, trans: bool, rhs: tuple[int, ...]
) -> None:
    low = _factor(23, 1)
    a = np.array(low if lower else low.T, order=order)
    b = np.random.default_rng(2).standard_normal((23, *rhs))
    ours = nogil.solve_triangular(a, b, lower=lower, trans=trans)
    theirs = solve_triangular(a, b, lower=lower, trans=int(trans), check_finite=False)
    assert ours.shape == theirs.shape
    assert np.array_equal(ours, theirs)
    tri = np.tril(a) if lower else np.triu(a)
    np.testing.assert_allclose((tri.T if trans else tri) @ ours, b, rtol=0, atol=1e-12)


def test_triangular_solves_read_one_triangle_and_keep_b() -> None:
    low = _factor(9, 3)
    noisy = low + np.triu(np.full((9, 9), 5.0), 1)  # the other triangle is never read
    b = np.random.default_rng(4).standard_normal((9, 3))
    kept = b.copy()
    x = nogil.solve_triangular(noisy, b, lower=True)
    assert np.array_equal(x, nogil.solve_triangular(low, b, lower=True))
    assert np.array_equal(b, kept)


def test_a_singular_triangle_is_refused_and_shapes_are_checked() -> None:
    low = _factor(5, 5)
    low[2, 2] = 0.0
    with pytest.raises(LinAlgError, match="singular matrix"):
        nogil.solve_triangular(low, np.ones(5), lower=True)
    with pytest.raises(ValueError, match="incompatible"):
        nogil.solve_triangular(np.eye(3), np.ones(4), lower=True)
    assert nogil.solve_triangular(np.eye(3), np.zeros((3, 0)), lower=True).shape == (3, 0)


@pytest.mark.parametrize("order", ["C", "F"])
@pytest.mark.parametrize("k", [0, 1, 5, 31])
def test_minus_gram_is_the_woodbury_steps_dgemm_to_the_bit(
    order: Literal["C", "F"], k: int
) -> None:
    rng = np.random.default_rng(6)
    c = rng.standard_normal((k, 60))
    a = rng.standard_normal((60, 60))
    sigma = np.array(a @ a.T, order=order)
    ours = nogil.minus_gram(c, sigma)
    assert ours.flags.c_contiguous if order == "C" else ours.flags.f_contiguous
    np.testing.assert_allclose(ours, sigma - c.T @ c, rtol=0, atol=1e-12)
    if k:
        # the call spectral._woodbury made before (a C-ordered sigma read as its transpose)
        theirs = blas.dgemm(-1.0, c, c, beta=1.0, c=sigma.T, trans_a=1, overwrite_c=0).T
        assert np.array_equal(ours, theirs)
    with pytest.raises(ValueError, match="incompatible"):
        nogil.minus_gram(c, sigma[:50, :50])


@pytest.mark.parametrize("n", [1, 2, 17, 150])
def test_eigenvalues_are_numpys_to_the_bit(n: int) -> None:
    rng = np.random.default_rng(n)
    a = rng.standard_normal((n, n + 3))
    sym = a @ a.T
    sym[np.triu_indices(n, 1)] += 1e-12  # not exactly symmetric: the lower triangle is read
    ours = nogil.eigvalsh(sym)
    assert np.array_equal(ours, np.linalg.eigvalsh(sym))
    low = np.tril(sym) + np.tril(sym, -1).T
    w_def = np.linalg.eigh(low)[0]  # the definition, from the full (symmetrised) matrix
    np.testing.assert_allclose(ours, w_def, rtol=0, atol=1e-10 * np.abs(w_def).max())
    assert nogil.eigvalsh(np.zeros((0, 0))).shape == (0,)
    with pytest.raises(ValueError, match="square"):
        nogil.eigvalsh(np.zeros((2, 3)))

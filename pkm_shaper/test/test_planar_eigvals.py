"""The compiled real eigenvalue solver of the planar poles (Hessenberg reduction and shifted QR)
against LAPACK's, on random matrices and on ones with real, repeated and zero eigenvalues."""

from __future__ import annotations

import numpy as np
import pytest

from pkm_shaper.planar_modal import real_eigvals


def _eig(A: np.ndarray) -> np.ndarray:
    n = A.shape[0]
    a = np.zeros((n + 1, n + 1))
    a[1:, 1:] = A
    wr, wi = np.zeros(n + 1), np.zeros(n + 1)
    assert real_eigvals(a, n, wr, wi)
    return wr[1:] + 1j * wi[1:]


def _match(got: np.ndarray, want: np.ndarray) -> float:
    """Largest distance from a computed eigenvalue to the nearest wanted one, each used once."""
    want = list(want)
    worst = 0.0
    for g in got:
        k = int(np.argmin([abs(g - w) for w in want]))
        worst = max(worst, abs(g - want.pop(k)))
    return worst


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6, 7])
def test_random_matrices_equal_lapack(n):
    rng = np.random.default_rng(n)
    for _ in range(200):
        A = rng.normal(size=(n, n)) * 10.0 ** rng.uniform(-1, 2)
        want = np.linalg.eigvals(A)
        assert _match(_eig(A), want) <= 1e-12 * np.abs(want).max()


def test_special_spectra():
    cases = [np.diag([3.0, -1.0, 3.0, 0.0]),                       # real, repeated, zero
             np.array([[0.0, 1.0], [-400.0, -2.0]]),                # one lightly damped pair
             np.kron(np.eye(3), np.array([[0.0, 1.0], [-1.0, 0.0]])),  # a triple pair on the axis
             np.zeros((3, 3))]
    for A in cases:
        want = np.linalg.eigvals(A)
        assert _match(_eig(A.copy()), want) <= 1e-12 * max(1.0, np.abs(want).max())

"""Independent numerical re-check of a Lemma A.1 certificate (eq:LMI_delta, eq:LMI_D).

A matrix is accepted as positive semidefinite only when its smallest computed eigenvalue
exceeds a bound on the round-off of forming it and of the eigenvalue computation; radii are
rounded up until the input bound verifies.  Derivation: ``docs/theory/similarity.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np
from scipy.linalg import solve_triangular

from .._numerics import UNIT_ROUNDOFF

__all__ = [
    "ContractionData",
    "certified_operator_norm",
    "certified_psd",
    "certified_radius",
    "contraction_holds",
    "dominate_output",
    "exact_gram",
    "output_gap",
    "product_error",
]

#: Factor of the eigenvalue error bound ``EIG_SAFETY * k * u * ||M||_2`` (LAPACK's symmetric
#: eigensolvers are backward stable with a modest polynomial in k; 64 k leaves a wide margin).
EIG_SAFETY = 64
#: First relative increase of a closed-form radius before its eigenvalue check.
RADIUS_BUMP = 1e-9


def _gamma(k: int) -> float:
    return k * UNIT_ROUNDOFF / (1.0 - k * UNIT_ROUNDOFF)


def product_error(X, Y) -> float:
    """Bound on ``||fl(X @ Y) - X @ Y||_F`` (the dot-product bound ``gamma_k |X| |Y|``).

    Parameters
    ----------
    X : array_like, shape (a, k)
    Y : array_like, shape (k,) or (k, b)
    """
    X, Y = np.asarray(X, dtype=float), np.asarray(Y, dtype=float)
    k = X.shape[-1]
    return _gamma(k + 1) * float(np.linalg.norm(np.abs(X) @ np.abs(Y)))


def _eig_error(eigs: np.ndarray) -> np.ndarray:
    """Error bound of eigvalsh on symmetric matrices with these eigenvalues (last axis)."""
    k = eigs.shape[-1]
    return EIG_SAFETY * k * UNIT_ROUNDOFF * np.max(np.abs(eigs), axis=-1)


def certified_psd(M, *, extra=0.0) -> np.ndarray:
    """Whether the symmetric matrix (or stack) ``M`` is certainly positive semidefinite.

    Parameters
    ----------
    M : array_like, shape (..., k, k)
        Symmetric as computed (``0.5 (M + M^T)`` is taken, exact for symmetric input).
    extra : float or array_like, shape (...)
        Bound on ``||M - M_exact||_2`` from forming ``M`` (added to the eigenvalue error).

    Returns
    -------
    numpy.ndarray of bool, shape (...)
    """
    M = np.asarray(M, dtype=float)
    eigs = np.linalg.eigvalsh(0.5 * (M + np.swapaxes(M, -1, -2)))
    return eigs[..., 0] >= _eig_error(eigs) + np.asarray(extra, dtype=float)


def certified_operator_norm(M, D_out=None, D_in=None, *, m_error: float = 0.0) -> float:
    """Upper bound on ``||D_out^{1/2} M_t D_in^{-1/2}||_2 = max ||M_t e||_{D_out} / ||e||_{D_in}``.

    Valid for every ``M_t`` with ``||M_t - M||_F <= m_error`` (e.g. the exact ``A + B K`` of a
    computed closed loop).  With ``W`` the computed ``V diag(s)^{-1/2}`` of ``D_in = V diag(s) V^T``
    (any invertible ``W`` will do), the bound is ``c`` with ``c^2 W^T D_in W - W^T M_t^T D_out M_t W
    >= 0``, accepted only when :func:`certified_psd`'s test passes with the round-off of forming
    both products.  The congruence keeps the matrix well scaled (``W^T D_in W ~ I``), so the
    eigenvalue error does not grow with the condition number of ``D_in``; no square root is
    trusted.  ``c^2`` starts at the computed largest eigenvalue and is raised by twice the missing
    margin until the test passes.

    Parameters
    ----------
    M : array_like, shape (p, q)
    D_out : array_like, shape (p, p), optional
        Symmetric positive definite; identity by default.
    D_in : array_like, shape (q, q), optional
        Symmetric positive definite; identity by default.
    m_error : float
        Bound on ``||M_t - M||_F``.

    Returns
    -------
    float
    """
    u = UNIT_ROUNDOFF
    M = np.asarray(M, dtype=float)
    p, q = M.shape
    D = np.eye(p) if D_out is None else np.asarray(D_out, dtype=float)
    if D_in is None:
        W, G, err_G = np.eye(q), np.eye(q), 0.0
    else:
        R = np.asarray(D_in, dtype=float)
        vals, vecs = np.linalg.eigh(R)
        W = vecs / np.sqrt(vals)
        Z = R @ W
        G = W.T @ Z
        # G_t = W^T D_in W exactly: the two products, then the symmetrisation below
        err_G = product_error(W.T, Z) + float(np.linalg.norm(W)) * product_error(R, W)
        G = 0.5 * (G + G.T)
        err_G += u * float(np.linalg.norm(G))
        g_eigs = np.linalg.eigvalsh(G)
        if g_eigs[0] <= float(_eig_error(g_eigs)) + err_G:  # pragma: no cover - W^T D_in W ~ I
            raise ArithmeticError("could not certify the whitening of D_in")
    V = M @ W
    # V_t = M_t W: the product's round-off and the error of M
    err_V = product_error(M, W) + float(np.linalg.norm(W)) * m_error
    Y = D @ V
    H = V.T @ Y
    norm_D, norm_V = float(np.linalg.norm(D)), float(np.linalg.norm(V))
    # ||fl(V^T fl(D V)) - V_t^T D V_t||_F: the two products, then V_t = V + F with ||F||_F <= err_V
    err_H = product_error(V.T, Y) + norm_V * product_error(D, V)
    err_H += 2.0 * norm_D * norm_V * err_V + norm_D * err_V**2
    H = 0.5 * (H + H.T)
    err_H += u * float(np.linalg.norm(H))
    norm_G = float(np.linalg.norm(G))
    lam_G = float(np.linalg.eigvalsh(G)[0])
    c2 = max(float(np.linalg.eigvalsh(H)[-1]) / lam_G, 0.0)
    for _ in range(100):
        L = c2 * G - H  # symmetric: G and H are
        eigs = np.linalg.eigvalsh(L)
        # eigvalsh's error, the errors of H and of c2 G, and the rounding of c2 * G and of the subtraction
        need = float(_eig_error(eigs)) + err_H + c2 * err_G + u * (c2 * norm_G + float(np.linalg.norm(L)))
        if eigs[0] >= need:
            # c^2 >= c2: sqrt is correctly rounded, the factor covers it and its own rounding
            return float(np.sqrt(c2)) * (1.0 + 4.0 * u)
        c2 += 2.0 * (need - float(eigs[0])) / lam_G
    raise ArithmeticError("could not certify an operator-norm bound")  # pragma: no cover


@dataclass(frozen=True, eq=False)
class ContractionData:
    """What the contraction LMI of every switch is checked with (:func:`contraction_holds`).

    Attributes
    ----------
    Abar : array_like, shape (n, n)
        ``A + B K`` as computed.
    Bw : array_like, shape (n, nw)
    D : array_like, shape (n, n)
    vertices : array_like, shape (k, n)
        Every vertex ``beta_l`` of the deviation box.
    abar_error : float
        Bound on ``||Abar - (A + B K)||_F`` (round-off of forming the closed loop).
    """

    Abar: np.ndarray
    Bw: np.ndarray
    D: np.ndarray
    vertices: np.ndarray
    abar_error: float = 0.0


def contraction_holds(data: ContractionData, F, lam, alpha, eps_i) -> bool:
    """Whether the contraction LMI of eq:LMI_delta certainly holds at every vertex.

    Checked in the eps-normalised form (congruent to the paper's by ``diag(I, eps_i, I)``):
    ``[[lam D, 0, (D M)^T], [0, alpha^2 - lam, (D b)^T], [D M, D b, D]] >= 0`` with
    ``M = Abar + Bw F`` and ``b = beta / eps_i``, its smallest eigenvalue above the round-off
    bound of forming it and of ``eigvalsh``.

    Parameters
    ----------
    data : ContractionData
        The closed loop, the noise input, the weighting D and the vertices of the deviation box.
    F : array_like, shape (nw, n)
    lam, alpha, eps_i : float

    Returns
    -------
    bool
    """
    Abar, Bw, D, F = (np.asarray(a, dtype=float) for a in (data.Abar, data.Bw, data.D, F))
    vertices, abar_error = data.vertices, data.abar_error
    if not (np.isfinite(lam) and lam >= 0 and np.all(np.isfinite(F))):
        return False
    u = UNIT_ROUNDOFF
    n = Abar.shape[0]
    b = np.asarray(vertices, dtype=float) / float(eps_i)  # (k, n)
    M = Abar + Bw @ F
    err_M = abar_error + product_error(Bw, F) + u * float(np.linalg.norm(M))
    DM = D @ M
    norm_D = float(np.linalg.norm(D, 2))
    err_DM = product_error(D, M) + norm_D * err_M
    Db = b @ D  # rows (D b_l)^T, D symmetric
    err_Db = (_gamma(n + 1) * np.linalg.norm(np.abs(b) @ np.abs(D), axis=1)
              + 2 * u * norm_D * np.linalg.norm(b, axis=1))
    mid = float(alpha) ** 2 - float(lam)
    err_mid = 4 * u * (float(alpha) ** 2 + abs(float(lam)))
    err_lamD = u * float(lam) * float(np.linalg.norm(D))
    k = b.shape[0]
    L = np.zeros((k, 2 * n + 1, 2 * n + 1))
    L[:, :n, :n] = lam * D
    L[:, :n, n + 1:] = DM.T
    L[:, n + 1:, :n] = DM
    L[:, n, n] = mid
    L[:, n, n + 1:] = Db
    L[:, n + 1:, n] = Db
    L[:, n + 1:, n + 1:] = D
    extra = 2 * err_DM + 2 * err_Db + err_mid + err_lamD
    return bool(np.all(certified_psd(L, extra=extra)))


def certified_radius(D, F, eps_i: float) -> float | None:
    """Smallest certified r of the input bound of eq:LMI_delta for this F.

    Closed form ``r0 = eps_i ||F D^{-1/2}||_2`` (the exact smallest r), increased by a relative
    ``1e-9`` and then by factors growing 4x until the eps-normalised input bound
    ``[[D, F^T], [F, (r/eps_i)^2 I]]`` passes :func:`certified_psd`.

    Parameters
    ----------
    D : array_like, shape (n, n)
    F : array_like, shape (nw, n)
    eps_i : float

    Returns
    -------
    float or None
        ``0.0`` for ``F = 0``; None when no radius up to about ``3e5 r0`` verifies.
    """
    D, F = np.asarray(D, dtype=float), np.asarray(F, dtype=float)
    if not np.any(F):
        return 0.0
    chol = np.linalg.cholesky(D)
    FL = solve_triangular(chol, F.T, lower=True).T  # F L^{-T}: same 2-norm as F D^{-1/2}
    r0 = float(eps_i) * float(np.linalg.norm(FL, 2))
    nw = F.shape[0]
    bump = RADIUS_BUMP
    for _ in range(25):
        r = r0 * (1.0 + bump)
        rho = (r / float(eps_i)) ** 2
        block = np.block([[D, F.T], [F, rho * np.eye(nw)]])
        if certified_psd(block, extra=4 * UNIT_ROUNDOFF * rho):
            return r
        bump *= 4.0
    return None


def exact_gram(C) -> tuple[np.ndarray, float]:
    """``C^T C`` as computed and a bound on its round-off (0 when it is exact).

    Exactness is decided with rational arithmetic (``fractions.Fraction``) for small C; a
    larger C gets the standard bound.

    Parameters
    ----------
    C : array_like, shape (p, n)

    Returns
    -------
    (numpy.ndarray, float)
        ``fl(C^T C)`` and a bound on ``||fl(C^T C) - C^T C||_F``.
    """
    C = np.asarray(C, dtype=float)
    G = C.T @ C
    p, n = C.shape
    if n * n * p <= 20_000:
        Cf = [[Fraction(float(v)) for v in row] for row in C]
        exact = all(
            sum((Cf[k][i] * Cf[k][j] for k in range(p)), Fraction(0)) == Fraction(float(G[i, j]))
            for i in range(n) for j in range(n)
        )
        if exact:
            return G, 0.0
    return G, product_error(C.T, C)


def output_gap(D, C) -> float:
    """A certified lower bound on the smallest eigenvalue of ``D - C^T C`` (eq:LMI_D).

    Parameters
    ----------
    D : array_like, shape (n, n)
    C : array_like, shape (p, n)

    Returns
    -------
    float
        ``>= 0`` certifies ``C^T C <= D``.
    """
    D = np.asarray(D, dtype=float)
    G, err_G = exact_gram(C)
    diff = D - G
    eigs = np.linalg.eigvalsh(0.5 * (diff + diff.T))
    err = float(_eig_error(eigs)) + err_G + UNIT_ROUNDOFF * float(np.linalg.norm(diff))
    return float(eigs[0]) - err


def dominate_output(D, C) -> np.ndarray:
    """``D`` lifted by a multiple of I (when needed) so that :func:`output_gap` is ``>= 0``.

    Parameters
    ----------
    D : array_like, shape (n, n)
    C : array_like, shape (p, n)
    """
    D = np.asarray(D, dtype=float)
    D = 0.5 * (D + D.T)
    n = D.shape[0]
    for _ in range(30):
        gap = output_gap(D, C)
        if gap >= 0:
            return D
        lift = 2.0 * (-gap) + 1e-14 * max(1.0, float(np.linalg.norm(D, 2)))
        D = D + lift * np.eye(n)
    raise ArithmeticError("could not lift D above C^T C")  # pragma: no cover

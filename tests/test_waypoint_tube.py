"""The waypoint tubes: App. B and the covariance tube (worst-case start), the gain, the shape."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are
from scipy.optimize import brentq
from scipy.stats import chi2, ncx2

from stochsynth.errors import InvalidValueError
from stochsynth.model._system import LinearStochasticSystem
from stochsynth.similarity import waypoint_bound, waypoint_gain, waypoint_precision, waypoint_shape
from stochsynth.similarity._covariance_tube import _exit_bound
from stochsynth.similarity._tube import appendix_b_slack


def paper_system():
    """Sec. 7.3: A = .9 I, B = .5 I, Bw = .5 I, X = [-20, 5]^2, U = [-5, 5]^2."""
    return LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), 0.5 * np.eye(2),
                                  states=([-20, -20], [5, 5]), inputs=([-5, -5], [5, 5]))


def skew_system():
    """Non-normal closed loop, correlated anisotropic noise."""
    return LinearStochasticSystem([[0.9, 0.3], [0.0, 0.8]], [[0.5, 0.0], [0.1, 0.4]],
                                  [[0.5, 0.1], [0.0, 0.2]], states=([-20, -20], [5, 5]),
                                  inputs=([-5, -5], [5, 5]))


def skew_gain(system):
    """K with A + B K = [[0.3, 0.6], [0, 0.3]] (non-normal: ||Abar|| > spectral radius)."""
    target = np.array([[0.3, 0.6], [0.0, 0.3]])
    return np.linalg.solve(system.B, target - system.A)


def dw_norm(e, Dw):
    return np.sqrt(np.einsum("...i,ij,...j->...", e, Dw, e))


def worst_starts(Abar, Dw, eps, steps, rng, extra=6):
    """Boundary points of {||e||_Dw <= eps}: the maximisers of ||Abar^k e||_Dw, k = 1..steps,
    and random directions."""
    vals, vecs = np.linalg.eigh(Dw)
    root, inv_root = (vecs * np.sqrt(vals)) @ vecs.T, (vecs / np.sqrt(vals)) @ vecs.T
    starts = []
    for k in range(1, steps + 1):
        M = root @ np.linalg.matrix_power(Abar, k) @ inv_root
        y = np.linalg.svd(M)[2][0]  # top right singular vector, ||y|| = 1
        starts += [inv_root @ y * eps, -inv_root @ y * eps]
    d = rng.standard_normal((extra, Abar.shape[0]))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    starts += list((d @ inv_root.T) * eps)
    return np.array(starts)


def exit_frequencies(system, K, Dw, start, radii, runs, rng):
    """Per step k = 1..n_s: frequency of ||e_j||_Dw > rho_j for some j <= k (and for j = k)."""
    Abar = system.A + system.B @ K
    steps = len(radii) - 1
    e = np.tile(start, (runs, 1))
    gone = np.zeros(runs, bool)
    cumulative, marginal = [], []
    for k in range(1, steps + 1):
        e = e @ Abar.T + rng.standard_normal((runs, system.nw)) @ system.Bw.T
        out = dw_norm(e, Dw) > radii[k]
        gone |= out
        cumulative.append(gone.mean())
        marginal.append(out.mean())
    return np.array(cumulative), np.array(marginal)


def ci(p, runs, z=4.0):
    return z * np.sqrt(max(p, 1e-12) * (1 - p) / runs)


# ---------------------------------------------------------------------------------------------
# App. B (the paper's value)
# ---------------------------------------------------------------------------------------------


def test_appendix_b_is_the_papers_value():
    """Sec. 3.2 / App. B: eps_w = 0.5 sqrt(chi2inv(1 - 1e-4, 2)) / (1 - 0.2) = 2.6825."""
    system = paper_system()
    prec = waypoint_bound(system, -1.4 * np.eye(2), 1e-4, steps=3)
    expected = 0.5 * np.sqrt(-2 * np.log(1e-4)) / 0.8  # chi2 with 2 dof: quantile -2 ln(Delta)
    assert expected <= prec.eps_w <= expected * (1 + 2e-9)  # rounded up
    assert abs(prec.eps_w - 2.6825) < 5e-5
    # an edge may miss its target by the contraction margin of the rounding, and no more
    assert 0 < prec.endpoint_slack <= 0.8 * (prec.eps_w - expected)
    assert prec.tube_radii == (prec.eps_w,) * 4
    assert waypoint_precision(system, -1.4 * np.eye(2), 1e-4) == prec.eps_w


# ---------------------------------------------------------------------------------------------
# Covariance tube
# ---------------------------------------------------------------------------------------------


def test_covariance_tube_matches_the_isotropic_closed_form():
    """Isotropic case: e_3 = 0.008 e_0 + N(0, s_3 I), s_3 = 0.25 (1 + 0.04 + 0.0016); the
    smallest eps with sup_{|e_0| <= eps} P(|e_3| > eps) = Delta (1 - Delta)^2 solves a
    non-central chi-square equation (computed here independently with brentq)."""
    system, delta = paper_system(), 1e-4
    prec = waypoint_bound(system, -1.4 * np.eye(2), delta, tube="covariance", steps=3)
    s3 = 0.25 * (1 + 0.04 + 0.0016)
    budget = delta * (1 - delta) ** 2
    eps = brentq(lambda r: ncx2.sf(r * r / s3, 2, (0.008 * r) ** 2 / s3) - budget, 1.0, 4.0, xtol=1e-13)
    assert prec.eps_w == pytest.approx(eps, rel=1e-6)
    assert prec.eps_w >= eps * (1 - 1e-9)  # rounded up, never down
    s1 = 0.25
    rho1 = brentq(lambda r: ncx2.sf(r * r / s1, 2, (0.2 * eps) ** 2 / s1) - delta, 1.0, 4.0, xtol=1e-13)
    assert prec.tube_radii[1] == pytest.approx(rho1, rel=1e-6)
    assert prec.tube_radii[0] == prec.tube_radii[-1] == prec.eps_w
    assert all(b <= d * (1 - delta) ** k for k, (b, d) in enumerate(zip(prec.exit_bounds, [delta] * 3)))
    # the end of an edge may miss the target by the slack: the tube's final radius plus the slack
    # stays within eps (final radius for the start radius eps_w, solved independently)
    needed = brentq(lambda r: ncx2.sf(r * r / s3, 2, (0.008 * prec.eps_w) ** 2 / s3) - budget, 1.0, 4.0, xtol=1e-14)
    assert 0 < prec.endpoint_slack and needed + prec.endpoint_slack <= prec.eps_w


def test_covariance_tube_is_smaller_than_appendix_b_on_the_paper_case():
    system, K = paper_system(), -1.4 * np.eye(2)
    app_b = waypoint_bound(system, K, 1e-4)
    cov = waypoint_bound(system, K, 1e-4, tube="covariance", steps=3)
    assert cov.eps_w < 0.83 * app_b.eps_w  # 2.19 vs 2.68
    assert max(cov.tube_radii) < app_b.eps_w  # every tube too (the largest is 2.41)


@pytest.mark.parametrize("case", ["paper", "skew", "skew_shaped"])
def test_covariance_tube_monte_carlo_from_worst_starts(case):
    """From boundary starts (including the maximisers of ||Abar^k e_0||), the frequency of
    leaving one of the tubes 1..k never exceeds 1 - (1 - Delta)^k beyond 4 standard errors."""
    rng = np.random.default_rng(20)
    delta, steps, runs = 0.02, 3, 200_000
    if case == "paper":
        system = paper_system()
        K, Dw = -1.4 * np.eye(2), np.eye(2)
    else:
        system = skew_system()
        K = skew_gain(system)
        Dw = np.array([[1.5, 0.4], [0.4, 0.6]]) if case == "skew" else waypoint_shape(system, K)
    prec = waypoint_bound(system, K, delta, tube="covariance", steps=steps, Dw=Dw)
    radii = np.array(prec.tube_radii)
    Abar = system.A + system.B @ K
    allowed = 1 - (1 - delta) ** np.arange(1, steps + 1)
    worst = 0.0
    for start in worst_starts(Abar, Dw, prec.eps_w, steps, rng):
        assert dw_norm(start, Dw) == pytest.approx(prec.eps_w, rel=1e-9)
        cumulative, marginal = exit_frequencies(system, K, Dw, start, radii, runs, rng)
        for k in range(steps):
            assert cumulative[k] <= allowed[k] + ci(allowed[k], runs)
            assert marginal[k] <= prec.exit_bounds[k] + ci(prec.exit_bounds[k], runs)
        worst = max(worst, marginal[-1])
    if case == "paper":
        # isotropic: the bound at the binding step is exact for the worst start (not slack)
        assert worst >= prec.exit_bounds[-1] - ci(prec.exit_bounds[-1], runs)


def test_exit_bound_dominates_the_worst_direction_for_anisotropic_noise():
    """sup over ||mu|| = a of P(||mu + nu|| > r), nu ~ N(0, diag(s)), by Monte Carlo over 24
    directions, is below the bound (and the bound is not vacuous)."""
    rng = np.random.default_rng(21)
    s = np.array([0.2, 0.6])
    a, r, runs = 0.7, 2.3, 400_000
    bound = float(_exit_bound(r, a, s, 2)[0])
    nu = rng.standard_normal((runs, 2)) * np.sqrt(s)
    freq = []
    for t in np.linspace(0, np.pi, 24):
        mu = a * np.array([np.cos(t), np.sin(t)])
        freq.append(np.mean(np.linalg.norm(mu + nu, axis=1) > r))
    assert max(freq) <= bound + ci(bound, runs)
    assert bound < 2.5 * max(freq)
    tri = chi2.sf((r - a) ** 2 / s.max(), 2)  # the triangle bound it must never exceed
    assert bound <= tri + 1e-15


def test_covariance_tube_needs_contraction_over_an_edge_only():
    """||Abar|| = 1.2 > 1 (App. B fails) but ||Abar^3|| < 1: the covariance tube exists."""
    system = LinearStochasticSystem([[1.0, 1.5], [0.0, 0.5]], np.eye(2), 0.1 * np.eye(2),
                                    states=([-10, -10], [10, 10]), inputs=([-5, -5], [5, 5]))
    K = np.array([[-0.6, -0.3], [0.0, -0.2]])  # Abar = [[0.4, 1.2], [0, 0.3]]
    with pytest.raises(InvalidValueError, match=r"\|\|A \+ B K\|\|_Dw"):
        waypoint_bound(system, K, 1e-3)
    prec = waypoint_bound(system, K, 1e-3, tube="covariance", steps=3)
    assert prec.tube_radii[1] > prec.eps_w  # the first tube is wider than the waypoints
    with pytest.raises(InvalidValueError, match=r"\(A \+ B K\)\^n_s"):
        waypoint_bound(system, K, 1e-3, tube="covariance", steps=1)


def test_covariance_tube_for_a_given_radius():
    system, K = paper_system(), -1.4 * np.eye(2)
    smallest = waypoint_bound(system, K, 1e-4, tube="covariance", steps=3)
    wider = waypoint_bound(system, K, 1e-4, tube="covariance", steps=3, eps_w=2.6825)
    assert wider.eps_w == 2.6825 and wider.tube_radii[1] > smallest.tube_radii[1]
    with pytest.raises(InvalidValueError, match="too small for the covariance tube"):
        waypoint_bound(system, K, 1e-4, tube="covariance", steps=3, eps_w=2.0)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(tube="exact"), "tube must be one of"),
        (dict(tube="covariance"), "steps"),
        (dict(tube="covariance", steps=0), "steps must be an integer"),
        (dict(eps_w=2.0), "only be given with tube='covariance'"),
    ],
)
def test_bad_tube_options(kwargs, message):
    with pytest.raises(InvalidValueError, match=message):
        waypoint_bound(paper_system(), -1.4 * np.eye(2), 1e-4, **kwargs)


# ---------------------------------------------------------------------------------------------
# Gain and shape
# ---------------------------------------------------------------------------------------------


def test_auto_gain_fits_the_inputs_and_beats_the_papers_gain():
    system = paper_system()
    K = waypoint_gain(system, delta_w=1e-4, steps=3, tube="covariance", input_reserve=0.25)
    prec = waypoint_bound(system, K, 1e-4, tube="covariance", steps=3)
    paper = waypoint_bound(system, -1.4 * np.eye(2), 1e-4, tube="covariance", steps=3)
    assert prec.eps_w <= paper.eps_w + 1e-9  # -1.4 I is an LQR gain that fits too
    # the tube inputs K E(rho_k) use at most 75 % of each input's half range
    support = np.sqrt(np.einsum("ij,jk,ik->i", K, np.eye(2), K)) * max(prec.tube_radii[:-1])
    assert np.all(support <= 0.75 * 5.0 + 1e-9)
    # the deadbeat gain -1.8 I gives the smallest radius (2.146) but uses 77 % of the inputs
    assert prec.eps_w < 2.16


def test_auto_gain_reports_when_nothing_fits():
    system = LinearStochasticSystem(1.1 * np.eye(2), 0.5 * np.eye(2), 2.0 * np.eye(2),  # unstable A
                                    states=([-20, -20], [5, 5]), inputs=([-0.5, -0.5], [0.5, 0.5]))
    with pytest.raises(InvalidValueError, match="no LQR gain whose tube fits"):
        waypoint_gain(system, delta_w=1e-4, steps=3, tube="covariance")


@pytest.mark.parametrize("delta_w", [0.0, 1.5, -1e-3])
def test_auto_gain_names_a_bad_delta_w(delta_w):
    """A bad delta_w is named as such, not reported as "no LQR gain whose tube fits"."""
    system = LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), 0.2 * np.eye(2),
                                    states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
    with pytest.raises(InvalidValueError, match=r"^delta_w must lie in \(0, 1\), got"):
        waypoint_gain(system, delta_w=delta_w, steps=3, tube="covariance")


def test_stationary_shape_whitens_the_stationary_error():
    system = skew_system()
    K = skew_gain(system)
    Dw = waypoint_shape(system, K)
    Abar = system.A + system.B @ K
    sigma = np.eye(2)
    for _ in range(400):
        sigma = Abar @ sigma @ Abar.T + system.Bw @ system.Bw.T
    W = sigma @ Dw
    assert np.allclose(W, W[0, 0] * np.eye(2), atol=1e-9)  # Dw proportional to Sigma^-1
    assert np.mean(np.linalg.eigvalsh(Dw)) == pytest.approx(1.0)


# ---------------------------------------------------------------------------------------------
# App. B's endpoint slack against an exact (rational) re-check
# ---------------------------------------------------------------------------------------------


def _rational(M):
    return [[Fraction(float(v)) for v in row] for row in np.atleast_2d(M)]


def _mul(X, Y):
    return [[sum((X[i][k] * Y[k][j] for k in range(len(Y))), Fraction(0)) for j in range(len(Y[0]))]
            for i in range(len(X))]


def _positive_definite(M):
    """Exact: Gaussian elimination without pivoting keeps positive pivots iff M is PD."""
    M = [row[:] for row in M]
    for k in range(len(M)):
        if M[k][k] <= 0:
            return False
        for i in range(k + 1, len(M)):
            f = M[i][k] / M[k][k]
            for j in range(k, len(M)):
                M[i][j] -= f * M[k][j]
    return True


def appendix_b_margin_holds(system, K, Dw, eps, slack, delta_w):
    """Exact: ``||A + B K||_Dw eps + ||Dw^{1/2} Bw||_2 sqrt(r_w) + slack < eps`` for the exact closed
    loop of the stored floats, in rational arithmetic.  The noise gain is a Cholesky-based value
    raised until ``g^2 I - Bw^T Dw Bw`` is exactly PD, the quantile ``chi2.isf`` enlarged by 1e-13."""
    A, B, Bw, D, Kr = (_rational(M) for M in (system.A, system.B, system.Bw, Dw, K))
    BK = _mul(B, Kr)
    Abar = [[A[i][j] + BK[i][j] for j in range(len(A))] for i in range(len(A))]
    N = _mul([list(r) for r in zip(*Abar)], _mul(D, Abar))
    G = _mul([list(r) for r in zip(*Bw)], _mul(D, Bw))
    g = float(np.linalg.norm(np.linalg.cholesky(Dw).T @ system.Bw, 2))
    while not _positive_definite([[Fraction(g) ** 2 * (i == j) - G[i][j] for j in range(len(G))]
                                  for i in range(len(G))]):
        g *= 1 + 1e-15
    root_q = Fraction(float(np.sqrt(chi2.isf(delta_w, system.nw) * (1 + 1e-13))) * (1 + 1e-15))
    c = (Fraction(eps) - Fraction(g) * root_q - Fraction(slack)) / Fraction(eps)
    return c > 0 and _positive_definite([[c * c * D[i][j] - N[i][j] for j in range(len(D))] for i in range(len(D))])


def random_lqr_case(rng, n=4, m=2):
    A = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    system = LinearStochasticSystem(A, B, 0.1 * rng.standard_normal((n, n)), states=(-10 * np.ones(n), 10 * np.ones(n)),
                                    inputs=(-5 * np.ones(m), 5 * np.ones(m)))
    P = solve_discrete_are(A, B, np.eye(n), np.eye(m))
    return system, -np.linalg.solve(np.eye(m) + B.T @ P @ B, B.T @ P @ A)


def test_appendix_b_slack_is_certified_on_stationary_shapes():
    """With Dw = waypoint_shape (ill-conditioned, ||A + B K||_Dw close to 1) the margin left after
    the endpoint slack stays positive for the exact norms; before the fix 21 of 100 failed."""
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(100):
        system, K = random_lqr_case(rng)
        try:
            Dw = waypoint_shape(system, K)
            prec = waypoint_bound(system, K, 1e-4, Dw=Dw)
        except InvalidValueError:
            continue
        checked += 1
        assert prec.endpoint_slack > 0
        assert appendix_b_margin_holds(system, K, Dw, prec.eps_w, prec.endpoint_slack, 1e-4)
        # a given radius gets the same certified slack
        assert appendix_b_slack(system, K, Dw, 1e-4, prec.eps_w) == prec.endpoint_slack
    assert checked >= 50


def test_given_radius_not_backed_by_appendix_b_is_not_certified():
    system, K = paper_system(), -1.4 * np.eye(2)
    ref = waypoint_bound(system, K, 1e-4)
    assert appendix_b_slack(system, K, None, 1e-4, 0.99 * ref.eps_w) < 0
    assert appendix_b_slack(system, K, None, 1e-4, 2.0 * ref.eps_w) > ref.endpoint_slack


def test_exit_bound_of_a_radius_does_not_depend_on_the_batch():
    """The quadrature nodes depend on the budget's tail only: a batch of radii gets the values
    each gets alone (before, the tail came from the batch: 0.7208 in the batch vs 0.7053 alone at
    r = a), and every value stays above a Monte-Carlo estimate of the worst direction."""
    s, a = np.array([0.2, 0.6]), 0.7
    radii = np.linspace(a, 3.5, 8)
    batch = _exit_bound(radii, a, s, 2)
    alone = np.array([float(_exit_bound(r, a, s, 2)[0]) for r in radii])
    assert np.allclose(batch, alone, rtol=1e-12, atol=0)
    rng = np.random.default_rng(5)
    runs = 200_000
    nu = rng.standard_normal((runs, 2)) * np.sqrt(s)
    for r, bound in zip(radii[::2], batch[::2]):
        worst = max(np.mean(np.linalg.norm(a * np.array([np.cos(t), np.sin(t)]) + nu, axis=1) > r)
                    for t in np.linspace(0, np.pi, 13))
        assert worst <= bound + ci(bound, runs)


def test_covariance_tube_of_a_slow_chain():
    """Integrator chain (tests/test_similarity_gain.py), K = [-5, -6], n_s = 8: the radius search
    stays feasible (it raised before, and waypoint_gain dropped such gains silently)."""
    chain = LinearStochasticSystem([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], noise_cov=0.01 * np.eye(2),
                                   states=([-10, -10], [10, 10]), inputs=([-1.0], [1.0]))
    prec = waypoint_bound(chain, [[-5.0, -6.0]], 1e-4, tube="covariance", steps=8)
    budgets = 1e-4 * (1 - 1e-4) ** np.arange(8)
    assert np.all(np.array(prec.exit_bounds) <= budgets)
    assert prec.tube_radii[0] == prec.tube_radii[-1] == prec.eps_w

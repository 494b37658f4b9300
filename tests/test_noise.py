"""Sound noise cell masses (stochsynth.abstraction._normal, _bivariate, _conditioning, _noise;
docs/theory/correlated_noise.md).

References are independent: scipy's Genz bivariate CDF (``multivariate_normal.cdf``), 1-D and
2-D quadrature (``scipy.integrate``), Monte Carlo with Clopper-Pearson confidence limits.
"""

import math
from decimal import Decimal, localcontext
from fractions import Fraction

import numpy as np
import pytest
from scipy import integrate, special, stats

from stochsynth._numerics import UNIT_ROUNDOFF
from stochsynth.abstraction._bivariate import (
    BIVARIATE_CDF_ERROR,
    BIVARIATE_MARGIN,
    bivariate_normal_cdf,
    bivariate_rectangle_masses,
    correlation_error,
)
from stochsynth.abstraction._conditioning import (
    _TERM_ERROR,
    CONDITIONING_TOLERANCE,
    _chord_terms,
    _conditional_position,
    _sum_down,
    conditioning_rounding_loss,
    gaussian_tv_bound,
)
from stochsynth.abstraction._noise import NoiseModel
from stochsynth.abstraction._normal import ellipse_radius
from stochsynth.errors import InvalidValueError

RHOS = [-0.99, -0.95, -0.925, -0.9, -0.6, -0.2, 0.0, 0.1, 0.3, 0.5, 0.75, 0.9, 0.924, 0.93, 0.97, 0.99]


def _genz(h, k, rho):
    pts = np.stack([np.ravel(h), np.ravel(k)], axis=-1)
    return stats.multivariate_normal.cdf(pts, cov=[[1.0, rho], [rho, 1.0]], abseps=1e-15, releps=1e-15)


def _quad_cdf(h, k, rho):
    """``Phi2(h, k; rho) = int_{-inf}^h phi(x) Phi((k - rho x) / sqrt(1 - rho^2)) dx``."""
    s = math.sqrt(1.0 - rho * rho)
    lo = min(h, -40.0)
    val, _ = integrate.quad(lambda x: stats.norm.pdf(x) * special.ndtr((k - rho * x) / s), lo, h,
                            epsabs=1e-17, epsrel=1e-14, limit=400)
    return val


def _clopper_pearson_upper(counts, n, alpha):
    return np.where(counts >= n, 1.0, stats.beta.isf(alpha, counts + 1, n - counts))


# ------------------------------------------------------------------------------ bivariate CDF
@pytest.mark.parametrize("rho", RHOS)
def test_bivariate_cdf_matches_genz_within_the_error_bound(rho):
    rng = np.random.default_rng(int(1000 * (rho + 1)))
    h = np.concatenate([rng.uniform(-9, 9, 1500), rng.normal(0, 2, 500), [0.0, -0.0, 8.5, -8.5, 12.0]])
    k = np.concatenate([rng.uniform(-9, 9, 1500), h[1500:2000] + rng.normal(0, 0.05, 500), [0.0, 1.0, 8.4, -3.0, -12.0]])
    ours = bivariate_normal_cdf(h, k, rho)
    ref = _genz(h, k, rho)
    assert np.max(np.abs(ours - ref)) <= BIVARIATE_CDF_ERROR
    assert np.all((ours >= -BIVARIATE_CDF_ERROR) & (ours <= 1.0 + BIVARIATE_CDF_ERROR))


@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")
@pytest.mark.parametrize("h, k, rho", [(0.0, 0.0, 0.99), (0.0, 1.0, -0.99), (-5.0, -5.0, 0.99), (3.0, -3.0, -0.99),
                                       (-7.0, 7.0, 0.5), (-6.0, -6.5, 0.95), (2.0, 2.1, 0.999), (0.3, -0.0, 0.4),
                                       (8.0, 8.0, -0.9), (-1.2, 0.7, 0.924), (-1.2, 0.7, 0.926)])
def test_bivariate_cdf_against_quadrature(h, k, rho):
    assert abs(float(bivariate_normal_cdf(h, k, rho)) - _quad_cdf(h, k, rho)) <= BIVARIATE_CDF_ERROR


def test_bivariate_cdf_identities_and_limits():
    rng = np.random.default_rng(3)
    h, k = rng.uniform(-6, 6, 300), rng.uniform(-6, 6, 300)
    for rho in (-0.97, -0.4, 0.0, 0.6, 0.95):
        # Phi2(h, k; rho) + Phi2(h, -k; -rho) = Phi(h)  (P(X <= h, Y <= k) + P(X <= h, Y > k))
        both = bivariate_normal_cdf(h, k, rho) + bivariate_normal_cdf(h, -k, -rho)
        np.testing.assert_allclose(both, special.ndtr(h), atol=2 * BIVARIATE_CDF_ERROR)
        np.testing.assert_allclose(bivariate_normal_cdf(0.0, 0.0, rho), 0.25 + math.asin(rho) / (2 * math.pi),
                                   atol=BIVARIATE_CDF_ERROR)
        np.testing.assert_allclose(bivariate_normal_cdf(np.inf, k, rho), special.ndtr(k), atol=BIVARIATE_CDF_ERROR)
        assert np.all(np.abs(bivariate_normal_cdf(-np.inf, k, rho)) <= BIVARIATE_CDF_ERROR)
    np.testing.assert_allclose(bivariate_normal_cdf(h, k, 0.0), special.ndtr(h) * special.ndtr(k), rtol=1e-15)
    with pytest.raises(InvalidValueError, match=r"rho must lie in \(-1, 1\), got 1.0"):
        bivariate_normal_cdf(0.0, 0.0, 1.0)


# ------------------------------------------------------------------------- rectangle masses
def _genz_rectangles(cov, e0, e1):
    lo = np.stack(np.meshgrid(e0[:-1], e1[:-1], indexing="ij"), -1).reshape(-1, 2)
    hi = np.stack(np.meshgrid(e0[1:], e1[1:], indexing="ij"), -1).reshape(-1, 2)
    ref = np.array([stats.multivariate_normal.cdf(b, cov=cov, lower_limit=a, abseps=1e-15, releps=1e-15)
                    for a, b in zip(lo, hi)])
    return ref.reshape(e0.size - 1, e1.size - 1)


@pytest.mark.parametrize("rho", [-0.99, -0.7, 0.3, 0.93, 0.99])
def test_rectangle_masses_never_exceed_the_reference(rho):
    cov = np.array([[0.09, rho * 0.3 * 0.4], [rho * 0.3 * 0.4, 0.16]])
    e0 = (np.arange(-9, 11) - 0.37) * 0.21
    e1 = (np.arange(-8, 10) + 0.12) * 0.33
    ours = bivariate_rectangle_masses(cov, e0, e1)
    ref = _genz_rectangles(cov, e0, e1)
    reference_error = 4 * 4e-16
    assert np.all(ours <= ref + reference_error)
    assert np.all(ours >= ref - BIVARIATE_MARGIN - 4 * correlation_error(rho) - 4 * BIVARIATE_CDF_ERROR
                  - reference_error)
    assert ours.sum() > 0.99


@pytest.mark.parametrize("gap", [1e-6, 1e-7, 1e-8, -1e-7])
def test_rectangle_masses_stay_below_the_reference_as_rho_nears_one(gap):
    """|rho| -> 1: the cancellation in Owen's k - rho h and the rounding of rho cost about
    u / (2 pi sqrt(1 - rho^2)) per corner (helper review: 7e-13 above the true mass at
    1 - rho = 1e-9 with the fixed margin alone); cells of 0.1 standard units along the diagonal."""
    rho = math.copysign(1.0 - abs(gap), gap)
    cov = np.array([[0.04, rho * 0.04], [rho * 0.04, 0.04]])
    e = (np.arange(-6, 7) + 0.013) * 0.02
    ours = bivariate_rectangle_masses(cov, e, e if rho > 0 else -e[::-1])
    ref = _genz_rectangles(cov, e, e if rho > 0 else -e[::-1])
    assert np.all(ours <= ref + 4 * 4e-16)
    assert ours.sum() > 0.4  # the window holds +-0.6 standard units


def test_rectangle_masses_against_2d_quadrature():
    cov = np.array([[1.0, -0.8], [-0.8, 2.0]])
    inv = np.linalg.inv(cov)
    norm = 1.0 / (2 * math.pi * math.sqrt(np.linalg.det(cov)))

    def density(y, x):
        v = np.array([x, y])
        return norm * math.exp(-0.5 * v @ inv @ v)

    for (a0, b0), (a1, b1) in [((-0.5, 0.25), (0.0, 0.7)), ((1.0, 1.5), (-2.0, -1.0)), ((2.5, 3.0), (-4.0, -3.2)),
                               ((-0.1, 0.1), (-0.1, 0.1))]:
        ref, err = integrate.dblquad(density, a0, b0, a1, b1, epsabs=1e-14, epsrel=1e-12)
        ours = float(bivariate_rectangle_masses(cov, [a0, b0], [a1, b1])[0, 0])
        assert ours <= ref + err
        assert ours >= ref - err - BIVARIATE_MARGIN - 4 * correlation_error(-0.8 / math.sqrt(2.0)) - 4 * BIVARIATE_CDF_ERROR


def test_rectangle_masses_far_tail_and_batches():
    cov = np.array([[1.0, 0.95], [0.95, 1.0]])
    e = np.linspace(5.0, 9.0, 9)
    ours = bivariate_rectangle_masses(cov, e, e)  # far tail, along the correlated diagonal
    ref = _genz_rectangles(cov, e, e)
    assert np.all(ours >= 0.0) and np.all(ours <= ref + 1e-16)
    assert ours[0, 0] > 0.5 * ref[0, 0] > 0.0  # the largest tail cells keep their mass
    # a leading batch of windows gives the rows of the separate calls
    shifts = np.array([0.0, 0.3, -1.1])
    e0 = np.arange(-6, 7) * 0.5
    batch = bivariate_rectangle_masses(cov, e0[None, :] - shifts[:, None], e0[None, :] + shifts[:, None])
    for i, s in enumerate(shifts):
        np.testing.assert_array_equal(batch[i], bivariate_rectangle_masses(cov, e0 - s, e0 + s))


@pytest.mark.parametrize("rho", [0.0, 0.6, 0.97])
def test_ellipse_trimming_drops_at_most_the_truncation(rho):
    cov = np.array([[1.0, rho], [rho, 1.0]])
    e = (np.arange(-20, 21) - 0.5) * 0.4
    truncation = 1e-6
    full = bivariate_rectangle_masses(cov, e, e)
    trimmed = bivariate_rectangle_masses(cov, e, e, radius=ellipse_radius(truncation))
    dropped = trimmed == 0.0
    assert np.all((trimmed == full) | dropped)
    assert full[dropped].sum() <= truncation
    if rho > 0.9:
        assert dropped.mean() > 0.5  # most of the window lies outside a thin ellipse


# --------------------------------------------------------------- blocks of three or more axes
@pytest.mark.parametrize("za, zb", [(-0.3, 0.4), (-1e-4, 2e-4), (2.0, 2.001), (5.0, 6.0), (-8.0, -7.5),
                                    (7.9, 7.90001), (-3.0, 3.0), (0.5, 0.5 + 1e-7), (-12.0, -11.0)])
def test_conditional_position_is_enclosed(za, zb):
    num, _ = integrate.quad(lambda z: (z - za) * stats.norm.pdf(z), za, zb, epsabs=0, epsrel=1e-13)
    den, _ = integrate.quad(stats.norm.pdf, za, zb, epsabs=0, epsrel=1e-13)
    t = num / den / (zb - za)
    lo, hi = _conditional_position(np.array([za]), np.array([zb]))
    assert lo[0] <= t <= hi[0]
    assert hi[0] - lo[0] < 1e-6


def test_conditioning_terms_exceed_their_exact_values_by_at_most_the_term_error():
    """``P B(a)^(1-t) B(b)^t`` through log and exp: for tiny ``B`` the rounding of ``log B`` alone
    is above the 1e-14 by which the interval mass is lowered.  Reference: 60-digit decimals
    (correctly rounded ``ln`` and ``exp``) of the same float inputs."""
    rng = np.random.default_rng(5)
    n = 400
    B = np.exp(-rng.uniform(0.0, 740.0, (1, n + 1, 2)))
    B[0, 7, 1] = 0.0
    P = rng.uniform(0.0, 0.1, (1, n))
    t_lo = rng.uniform(0.0, 1.0, (1, n))
    t_hi = np.minimum(t_lo + rng.uniform(0.0, 1e-6, (1, n)), 1.0)
    got = _chord_terms(B, P, t_lo, t_hi)
    worst = 0.0
    with localcontext() as ctx:
        ctx.prec = 60
        for i in range(n):
            for col in range(2):
                b0, b1 = Decimal(float(B[0, i, col])), Decimal(float(B[0, i + 1, col]))
                if b0 == 0 or b1 == 0:
                    assert got[0, i, col] == 0.0
                    continue
                exact = min(Decimal(float(P[0, i])) * ((1 - t) * b0.ln() + t * b1.ln()).exp()
                            for t in (Decimal(float(t_lo[0, i])), Decimal(float(t_hi[0, i]))))
                value = Decimal(float(got[0, i, col]))
                assert value <= exact * (1 + Decimal(_TERM_ERROR)) + Decimal(8 * 2.0**-1074)
                if exact > 0:
                    worst = max(worst, float(value / exact - 1))
    assert worst > 1e-14  # the failure mode the term error covers


def test_cell_sums_of_the_conditioning_bound_never_exceed_the_exact_sums():
    """A cell sums up to MAX_NODES terms; the rounded sum can exceed the exact one.  Reference: the
    exact sums (fractions) of the terms, each taken as ``computed / (1 + term_error)``, the most
    the contract of ``_sum_down`` lets a term exceed its exact value."""
    rng = np.random.default_rng(3)
    runs = [list(rng.uniform(0.0, 1.0, 4096)) for _ in range(6)] + [list(rng.uniform(0.0, 1e-3, 300)),
                                                                  [5e-324] * 7, [0.3]]
    terms = np.concatenate([np.asarray(r, dtype=float) for r in runs])[:, None] * np.array([1.0, 0.5])
    starts = np.cumsum([0] + [len(r) for r in runs[:-1]])
    ends = list(starts[1:]) + [terms.shape[0]]
    naive = np.add.reduceat(terms, starts, axis=0)
    assert any(Fraction(float(naive[i, 0])) > sum(Fraction(float(t)) for t in terms[lo:hi, 0])
               for i, (lo, hi) in enumerate(zip(starts, ends)))  # the failure mode
    for term_error in (0.0, 1e-12):
        got = _sum_down(terms, starts, term_error)
        for i, (lo, hi) in enumerate(zip(starts, ends)):
            for col in range(2):
                exact = sum(Fraction(float(t)) for t in terms[lo:hi, col]) / (1 + Fraction(term_error))
                assert Fraction(float(got[i, col])) <= exact
                assert float(got[i, col]) >= float(exact) * (1.0 - 1e-11) - 1e-320  # and tight


def _mc_cell_counts(cov, edges, n, rng):
    counts = np.zeros(tuple(e.size - 1 for e in edges), dtype=np.int64)
    chol = np.linalg.cholesky(cov)
    for _ in range(n // 500_000):
        w = rng.standard_normal((500_000, cov.shape[0])) @ chol.T
        idx = [np.searchsorted(e, w[:, i], side="right") - 1 for i, e in enumerate(edges)]
        inside = np.all([(j >= 0) & (j < e.size - 1) for j, e in zip(idx, edges)], axis=0)
        np.add.at(counts, tuple(j[inside] for j in idx), 1)
    return counts


COVARIANCES = {
    "3d-weak": np.array([[0.09, 0.03, 0.02], [0.03, 0.16, -0.04], [0.02, -0.04, 0.1]]),
    "3d-strong": np.array([[1.0, 0.9, 0.5], [0.9, 1.0, 0.6], [0.5, 0.6, 1.0]]),
    "4d": np.array([[1.0, 0.3, 0.2, 0.1], [0.3, 1.0, 0.4, -0.2], [0.2, 0.4, 1.0, 0.3], [0.1, -0.2, 0.3, 1.0]]),
}


@pytest.mark.parametrize("name", sorted(COVARIANCES))
def test_correlated_block_masses_below_monte_carlo_upper_limits(name):
    cov = COVARIANCES[name]
    d = cov.shape[0]
    sig = np.sqrt(np.diag(cov))
    cells = 7 if d == 3 else 5
    edges = [(np.arange(cells + 1) - cells / 2 + 0.1 * i) * 2.4 * sig[i] / cells * 2 for i in range(d)]
    noise = NoiseModel(cov, 1e-12)
    ours = noise.window_masses([e[None, :] for e in edges])[0]
    n = 4_000_000
    counts = _mc_cell_counts(cov, edges, n, np.random.default_rng(7))
    upper = _clopper_pearson_upper(counts, n, 1e-3 / counts.size)  # Bonferroni over the cells
    assert np.all(ours <= upper)
    # tight: the total is within the predicted conditioning loss of the Monte Carlo total
    levels = d - 2
    assert ours.sum() >= counts.sum() / n - 4 * math.sqrt(0.25 / n) - 2 * levels * CONDITIONING_TOLERANCE


@pytest.mark.parametrize("name", ["3d-weak", "3d-strong"])
def test_correlated_block_masses_close_to_genz_qmc(name):
    """Lower bound within a few CONDITIONING_TOLERANCE of scipy's QMC trivariate CDF (not a bound)."""
    cov = COVARIANCES[name]
    sig = np.sqrt(np.diag(cov))
    edges = [(np.arange(6) - 2.7) * 0.6 * sig[i] for i in range(3)]
    ours = NoiseModel(cov, 1e-12).window_masses([e[None, :] for e in edges])[0]
    rng = np.random.default_rng(0)
    for _ in range(6):
        j = tuple(int(v) for v in rng.integers(0, 5, size=3))
        lo = np.array([edges[i][j[i]] for i in range(3)])
        hi = np.array([edges[i][j[i] + 1] for i in range(3)])
        ref = stats.multivariate_normal.cdf(hi, cov=cov, lower_limit=lo, abseps=1e-10, releps=1e-9,
                                            maxpts=2_000_000, rng=np.random.default_rng(1))
        assert ours[j] <= ref * (1 + 1e-6) + 1e-9
        assert ours[j] >= ref * (1 - 5 * CONDITIONING_TOLERANCE) - 1e-9


def test_noise_model_blocks_and_refusals():
    cov = np.array([[0.1, 0.02, 0.0, 0.0], [0.02, 0.1, 0.0, 0.0], [0.0, 0.0, 0.2, 0.0], [0.0, 0.0, 0.0, 0.3]])
    noise = NoiseModel(cov, 1e-9)
    assert noise.blocks == ((0, 1), (2,), (3,))
    assert not noise.is_diagonal and NoiseModel(np.diag([0.1, 0.2]), 1e-9).is_diagonal
    assert noise.halfwidths([0.1, 0.1, 0.1, 0.1]) == tuple(
        int(math.ceil(stats.norm.isf(0.5e-9) * s / 0.1)) for s in np.sqrt(np.diag(cov)))
    singular = np.array([[0.1, 0.1, 0.0], [0.1, 0.1, 0.0], [0.0, 0.0, 0.1]])
    with pytest.raises(InvalidValueError, match=r"noise covariance block on axes \(0, 1\) is singular"):
        NoiseModel(singular, 1e-9)
    # the work count: one CDF value per corner of each correlated pair, of the wanted cells only
    edges = [np.sort(np.random.default_rng(0).normal(size=(10, c + 1)), axis=1) for c in (5, 6, 7, 8)]
    assert noise.cdf_evaluations(edges) == 10 * 6 * 7
    used = [np.arange(c)[None, :].repeat(10, 0) >= 3 for c in (5, 6, 7, 8)]  # the last 2 and 3 cells
    assert noise.cdf_evaluations(edges, used) == 10 * 3 * 4


# -- the rounding of the covariance and of the conditioning (docs/theory/correlated_noise.md §6) --


def _exact_schur(cov, j, rest):
    """The Schur complement and the regression coefficients of ``cov`` (as given) on axis ``j``, exactly."""
    f = [[Fraction(float(x)) for x in row] for row in cov]
    Sc = [[f[r][s] - f[r][j] * f[j][s] / f[j][j] for s in rest] for r in rest]
    return Sc, [f[r][j] / f[j][j] for r in rest]


@pytest.mark.parametrize("scale", [1.0, 2.0**-250])
def test_the_conditioning_loss_covers_the_rounding_of_the_schur_complement(scale):
    """Nearly collinear noise columns: the computed conditional law's masses exceed the exact one's
    by up to 1e-4, and the level's loss brings every one below (the reference: the exact Schur
    complement of the same covariance, rounded once, and the exact shifted edges); also at a scale
    where the squares of the bound's entries underflow (helper-19's counterexample)."""
    rng = np.random.default_rng(1)
    largest_excess = 0.0
    for _ in range(120):
        eta = 10.0 ** rng.uniform(-6, -3)
        base = rng.normal(size=3)
        Bw = np.array([base * rng.uniform(0.5, 2.0)] + [base * rng.uniform(0.5, 2.0) + eta * rng.normal(size=3)
                                                        for _ in range(2)])
        cov = (Bw @ Bw.T) * scale
        j, rest = 0, [1, 2]
        c = cov[rest, j] / cov[j, j]
        Sc = cov[np.ix_(rest, rest)] - np.outer(c, cov[j, rest])  # as _conditioned_masses computes it
        Sc_exact, c_exact = _exact_schur(cov, j, rest)
        Se = np.array([[float(x) for x in row] for row in Sc_exact])
        if np.linalg.eigvalsh(Sc)[0] <= 0.0 or np.linalg.eigvalsh(Se)[0] <= 0.0:
            continue
        v = float(np.sqrt(cov[0, 0]) * rng.uniform(-2.0, 2.0))
        edges = [float(c_exact[k]) * v + np.sqrt(Se[k, k]) * np.linspace(-4.0, 4.0, 9) for k in range(2)]
        computed = bivariate_rectangle_masses(Sc, *[(edges[k] - c[k] * v)[None, :] for k in range(2)])[0]
        exact_edges = [np.array([float(Fraction(float(e)) - c_exact[k] * Fraction(v)) for e in edges[k]])[None, :]
                       for k in range(2)]
        reference = bivariate_rectangle_masses(Se, *exact_edges)[0]  # at most the exact masses ...
        slack = gaussian_tv_bound(Se, 2.0 * UNIT_ROUNDOFF * np.abs(Se)) + 1e-14  # ... up to Se's own rounding
        loss = conditioning_rounding_loss(cov, j, Sc, c, [np.zeros((1, 2)), edges[0][None, :], edges[1][None, :]],
                                          np.array([[v]]))
        largest_excess = max(largest_excess, float(np.max(computed - reference)))
        assert np.all(computed - loss <= reference + slack)
    assert largest_excess > 1e-6  # the rounding matters on these cases


def test_the_total_variation_bound_covers_rectangle_masses_and_the_one_dimensional_case():
    rng = np.random.default_rng(2)
    for _ in range(40):
        L = rng.normal(size=(2, 2))
        cov = L @ L.T + 0.05 * np.eye(2)
        error = 10.0 ** rng.uniform(-6, -3) * np.abs(cov)
        D = error * rng.uniform(-1.0, 1.0, size=(2, 2))
        D = (D + D.T) / 2.0
        edges = [np.sqrt(cov[k, k]) * np.linspace(-3.0, 3.0, 7)[None, :] for k in range(2)]
        diff = np.abs(bivariate_rectangle_masses(cov, *edges) - bivariate_rectangle_masses(cov + D, *edges))
        assert np.all(diff <= gaussian_tv_bound(cov, error) + 3e-14)
    for eps in (1e-8, 1e-4, 1e-2):  # N(0, 1) against N(0, 1 + eps): the densities cross at +-x
        x = math.sqrt((1.0 + eps) * math.log(1.0 + eps) / eps)
        tv = 2.0 * (stats.norm.cdf(x) - stats.norm.cdf(x / math.sqrt(1.0 + eps)))
        assert tv <= gaussian_tv_bound(np.eye(1), np.array([[eps]]))


def test_the_noise_matrix_bound_covers_the_rounding_of_bw_bw_t_and_lowers_correlated_blocks():
    rng = np.random.default_rng(3)
    for k in (3, 5, 40):
        Bw = rng.normal(size=(3, k)) * 10.0 ** rng.uniform(-3, 3, size=(3, k))
        model = NoiseModel.from_noise_matrix(Bw, 1e-9)
        exact = [[sum(Fraction(float(Bw[r, i])) * Fraction(float(Bw[s, i])) for i in range(k)) for s in range(3)]
                 for r in range(3)]
        gap = np.array([[abs(Fraction(float(model.cov[r, s])) - exact[r][s]) for s in range(3)] for r in range(3)],
                       dtype=float)
        assert np.all(gap <= model.cov_error)
    Bw = np.array([[1.0, 0.0], [0.8, 0.6]])  # a correlated pair: its masses lowered by the bound's total variation
    edges = [np.linspace(-3.0, 3.0, 7)[None, :]] * 2
    plain = NoiseModel(Bw @ Bw.T, 1e-9).block_masses((0, 1), edges)
    lowered = NoiseModel.from_noise_matrix(Bw, 1e-9).block_masses((0, 1), edges)
    tv = gaussian_tv_bound(Bw @ Bw.T, NoiseModel.from_noise_matrix(Bw, 1e-9).cov_error)
    assert 0.0 < tv < 1e-14
    np.testing.assert_array_less(lowered, plain + 1e-300)
    np.testing.assert_allclose(lowered, np.fmax(plain - tv, 0.0), atol=1e-15)


@pytest.mark.parametrize("scale", [2.0**-300, 2.0**260])
@pytest.mark.parametrize("axes", [2, 3])
def test_masses_do_not_change_when_the_noise_and_the_edges_scale_by_a_power_of_two(scale, axes):
    """Tiny or huge noise (a state measured in other units): the same masses, no underflow in the
    rounding bounds and no overflow in the conditioning (helper-19: 0.085 on an empty cell at
    2^-300, a crash at 2^+255)."""
    eta = 1e-5
    Bw = np.array([[1.0, 0.0, 0.0], [1.0, eta, 0.0], [1.0, 0.6 * eta, 0.8 * eta]])[:axes, :axes]
    Bw = Bw if axes == 3 else np.array([[1.0, 0.0], [0.8, 0.6]])
    sd = np.sqrt(np.diag(Bw @ Bw.T))
    edges = [sd[k] * np.linspace(-3.0, 3.0, 7)[None, :] for k in range(axes)]
    block = tuple(range(axes))
    plain = NoiseModel.from_noise_matrix(Bw, 1e-9).block_masses(block, edges)
    scaled = NoiseModel.from_noise_matrix(Bw * scale, 1e-9).block_masses(block, [e * scale for e in edges])
    assert np.all(np.isfinite(scaled))
    np.testing.assert_allclose(scaled, plain, rtol=0.0, atol=1e-15)


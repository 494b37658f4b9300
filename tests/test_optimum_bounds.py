"""``optimum_bounds`` on kernels whose sweeps subtract more than their rounding: the FFT blur.

The reference optimum is policy iteration on the abstraction's own masses
(``transition_matrix(u, threshold=0)``) with sparse direct solves, written here; the labels are the
library's successor sets (tested on their own in tests/test_labelling*.py).  An independent review
found the upper bound below this optimum by up to 6e-11 while the FFT blur's margin was not in the
check's slack.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spl

from stochsynth import (
    GridLayers,
    LinearStochasticSystem,
    RegionSet,
    SynthesisProblem,
    TensorSettings,
    reach_relation,
    scltl_to_dfa,
    synthesize,
)
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.synthesis import Values, optimum_bounds
from stochsynth.synthesis._operator import ProductOperator
from stochsynth.synthesis._optimum import guess_passes, guess_slack
from stochsynth.synthesis._warm_start import LiveVector


def _problem(convolution: str, cells: int = 30, scale: float = 1.0, rho: float = 0.05, goal=(1.0, 1.8),
             safe: float = 1.8):
    """``safe U goal`` in 2-D with correlated noise (so the FFT blur is exact only up to its margin)."""
    Bw = scale * np.array([[0.12, rho], [rho, 0.10]])
    system = LinearStochasticSystem(A=0.9 * np.eye(2), B=np.eye(2), Bw=Bw, C=np.eye(2),
                                    states=([-2, -2], [2, 2]), inputs=([-0.5, -0.5], [0.5, 0.5]))
    regions = RegionSet({"goal": {"lower": [goal[0]] * 2, "upper": [goal[1]] * 2},
                         "safe": {"lower": [-safe, -safe], "upper": [safe, safe]}})
    grid = Grid(system.states, (cells, cells))
    K = -0.5 * np.eye(2)
    sketch = reach_relation(system, np.asarray(grid.h), np.asarray(grid.h) / 2, steps=None, K=K)
    ab = build_abstraction(system, grid, InputGrid.from_box(sketch.abstract_inputs, [5, 5]),
                           tensor=TensorSettings(convolution=convolution))
    relation = reach_relation(system, np.asarray(ab.deviation), np.asarray(grid.h) / 2, steps=None, K=K)
    return SynthesisProblem(system, scltl_to_dfa("safe U goal", atoms=regions.atoms), regions,
                            grid=GridLayers(ab, relation))


def _optimum(problem) -> tuple[int, np.ndarray]:
    """The live DFA state and ``V*`` on the cells: policy iteration (ties keep the current input)."""
    backup = ProductOperator(problem).grid
    (q,) = backup.live
    succ = backup.successors_at(None)[0][q]  # (N, n_states): the DFA states a successor cell may give
    accepting, trap = np.asarray(backup.dfa.accepting_mask), np.asarray(backup.dfa.trap_mask)
    assert not np.any(succ[:, ~(accepting | trap)][:, np.flatnonzero(~(accepting | trap)) != q])
    keeps = ~np.any(succ[:, trap], axis=1) & succ[:, q]  # the successor's value is V there
    wins = (~np.any(succ[:, trap], axis=1) & ~succ[:, q] & np.any(succ[:, accepting], axis=1)).astype(float)
    ab = backup.abstraction
    P = [ab.transition_matrix(u, threshold=0.0).tocsr() for u in range(ab.inputs.n_inputs)]
    n = ab.grid.n_cells
    policy = np.zeros(n, dtype=int)
    for _ in range(100):
        chosen = sum(sp.diags((policy == u).astype(float)) @ P[u] for u in range(len(P)))
        V = spl.spsolve((sp.identity(n) - chosen @ sp.diags(keeps.astype(float))).tocsc(), chosen @ wins)
        Q = np.stack([P[u] @ (keeps * V + wins) for u in range(len(P))], axis=1)
        better = Q.max(axis=1) > Q[np.arange(n), policy] + 1e-15
        if not better.any():
            return int(q), V
        policy = np.where(better, Q.argmax(axis=1), policy)
    raise AssertionError("policy iteration did not converge")


def test_the_upper_bound_lies_above_the_optimum_with_an_fft_blur():
    """The FFT blur lowers every expectation by its error bound (up to ~1e-11 here, about 100 times
    the rounding): the check's slack must carry it, or a guess below ``V*`` passes (on this case
    the upper bound was then below ``V*`` at 1598 of the 1600 cells, by up to 6e-11)."""
    problem = _problem("fft", cells=40, scale=3.0, rho=0.08, goal=(0.5, 2.0), safe=1.2)
    shortfall = problem.grid.abstraction.kernel_impl.expectation_shortfall()
    assert 0 < shortfall < 1e-9
    result = synthesize(problem)
    q, V = _optimum(problem)
    bounds = optimum_bounds(result, max_sweeps=400)
    assert bounds.upper is not None
    upper, lower = np.asarray(bounds.upper.grid[0, q]), np.asarray(bounds.lower.grid[0, q])
    assert np.all(lower <= V + 1e-13)
    assert np.min(upper - V) >= -1e-13, np.min(upper - V)


def test_the_check_refuses_the_optimum_lowered_by_the_fft_blurs_error():
    """``V*`` lowered by 2e-11 at every cell (no upper bound) is refused with the FFT blur's slack;
    without it (rounding only) it passed."""
    problem = _problem("fft")
    q, V = _optimum(problem)
    flat = LiveVector(ProductOperator(problem))
    values = Values(np.array(flat.template.grid, copy=True), None)
    values.grid[0, q] = np.maximum(V - 2e-11, 0.0)
    guess = flat.vector(values)
    image = flat.apply(guess)
    assert not guess_passes(image, guess, guess_slack(flat))
    rounding_only = np.full(guess.size, 1.5 * flat.operator.grid.rounding)
    assert guess_passes(image, guess, rounding_only)  # what the check would have accepted


def test_the_sweeps_show_a_bar_that_counts_them_and_change_nothing(capsys):
    """With progress the optimum's sweeps have their bar (they can take half the solve's time); its
    count is the bounds' own sweeps after the lower one, and the bounds are those of a quiet run."""
    problem = _problem("fft", cells=20)
    result = synthesize(problem, progress=False)
    capsys.readouterr()
    quiet = optimum_bounds(result, max_sweeps=200, progress=False)
    assert capsys.readouterr().err == ""
    shown = optimum_bounds(result, max_sweeps=200, progress=True)
    text = capsys.readouterr().err.replace("\r", "\n")
    last = [line for line in text.splitlines() if line.startswith("optimum bounds") and "/" in line][-1]
    done, total = (int(v) for v in last.split("|")[2].split()[0].split("/"))
    assert (done, total) == (shown.sweeps - 1, 200)
    assert shown.upper is not None and quiet.upper is not None
    np.testing.assert_array_equal(shown.upper.grid, quiet.upper.grid)

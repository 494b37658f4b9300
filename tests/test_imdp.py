"""Interval MDP export: bounds valid for every state of a cell, Storm's interval models."""

import numpy as np
import pytest
from scipy import stats

from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.errors import InvalidValueError, ShapeError
from stochsynth.export import ExportLimits, _files, export_imdp, export_prism, transition_intervals
from stochsynth.model import BoxRegion, LinearStochasticSystem, RegionSet
from stochsynth.spec import scltl_to_dfa
from support import car_park_regions, car_park_system, record_progress_bars


@pytest.fixture(scope="module")
def skewed():
    """Diagonal A with a negative entry, a full B, an offset and unequal noise per axis."""
    sys = LinearStochasticSystem(np.diag([-0.8, 1.05]), np.array([[0.5, 0.2], [-0.1, 0.4]]),
                                 np.diag([0.6, 0.35]), states=([-3, -2], [3, 2]), inputs=([-1, -1], [1, 1]),
                                 offset=[0.3, -0.2])
    grid = Grid(sys.states, (7, 6))
    return sys, build_abstraction(sys, grid, InputGrid.from_box(sys.inputs, 2), kernel="exact")


def _masses(system, grid, x, u):
    """Exact Gaussian masses of every cell (C order) and of leaving the grid, for states ``x (S, 2)``."""
    mean = x @ np.asarray(system.A).T + np.asarray(system.B) @ u + np.asarray(system.offset)
    sigma = np.sqrt(np.diag(np.asarray(system.Bw) @ np.asarray(system.Bw).T))
    per_axis, inside = [], np.ones(x.shape[0])
    for i in range(2):
        edges = grid.lower[i] + np.arange(grid.cells[i] + 1) * grid.h[i]
        za = (edges[None, :-1] - mean[:, i, None]) / sigma[i]
        zb = (edges[None, 1:] - mean[:, i, None]) / sigma[i]
        m = np.where(za > 0, stats.norm.sf(za) - stats.norm.sf(zb), stats.norm.cdf(zb) - stats.norm.cdf(za))
        per_axis.append(m)
        inside *= m.sum(axis=1)
    cells = (per_axis[0][:, :, None] * per_axis[1][:, None, :]).reshape(x.shape[0], -1)
    return cells, 1.0 - inside


def _cell_samples(grid, cell, rng, n=300):
    lo, hi = grid.cell_bounds(np.array(cell))
    corners = np.array([[a, b] for a in (lo[0], hi[0]) for b in (lo[1], hi[1])])
    return np.vstack([corners, lo + rng.uniform(size=(n, 2)) * (hi - lo)])


def test_every_sampled_state_lies_inside_the_intervals(skewed):
    system, ab = skewed
    g = ab.grid
    rng = np.random.default_rng(0)
    threshold = 1e-9
    checked = 0
    for cell in (0, 9, 20, 41):
        for u in range(ab.n_inputs):
            iv = transition_intervals(ab, u, cells=[cell], threshold=threshold)
            listed = iv.lower.indices
            lo, hi = iv.lower.data, iv.upper.data
            assert np.array_equal(listed, iv.upper.indices) and np.all(lo <= hi)
            x = _cell_samples(g, cell, rng)
            mass, out = _masses(system, g, x, ab.inputs.points[u])
            assert np.all(lo[None, :] <= mass[:, listed]) and np.all(mass[:, listed] <= hi[None, :])
            rest = out + mass.sum(axis=1) - mass[:, listed].sum(axis=1)  # the sink: out plus unlisted
            assert np.all(iv.sink_lower[0] <= rest) and np.all(rest <= iv.sink_upper[0])
            checked += mass.size
            # tight: the bounds are attained (within rounding) at the corners / at the best mean
            big = lo > 1e-6
            np.testing.assert_allclose(mass[:4, listed].min(axis=0)[big], lo[big], rtol=1e-9)
            assert np.all(mass[:, listed].max(axis=0) <= hi) and np.all(hi[big] <= 1.0)
    assert checked > 10_000


def test_upper_bound_attained_at_the_mean_nearest_the_midpoint(skewed):
    system, ab = skewed
    g = ab.grid
    cell, u = 20, 3
    iv = transition_intervals(ab, u, cells=[cell], threshold=1e-6)
    lo_x, hi_x = g.cell_bounds(np.array(cell))
    A, Bu = np.diag(np.asarray(system.A)), np.asarray(system.B) @ ab.inputs.points[u] + np.asarray(system.offset)
    for j, hi in zip(iv.upper.indices, iv.upper.data):
        target = g.cell_bounds(np.array(j))
        mid = 0.5 * (target[0] + target[1])
        ends = np.sort(np.stack([A * lo_x + Bu, A * hi_x + Bu]), axis=0)
        best_mean = np.clip(mid, ends[0], ends[1])
        x = ((best_mean - Bu) / A)[None, :]
        mass = _masses(system, g, x, ab.inputs.points[u])[0][0, j]
        assert mass <= hi <= mass * (1 + 1e-12) + 1e-300


def test_refuses_other_kernels():
    sys = LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), 0.5 * np.eye(2),
                                 states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
    g, U = Grid(sys.states, (5, 5)), InputGrid.from_box(sys.inputs, 2)
    regions = RegionSet([BoxRegion("p1", [3, -1], [5, 0])])
    dfa = scltl_to_dfa("F p1", atoms=regions.atoms)
    with pytest.raises(InvalidValueError, match=r"export_imdp needs kernel='exact' .* got kernel='tensor'"):
        export_imdp(build_abstraction(sys, g, U, kernel="tensor"), dfa, regions, "/nonexistent/x")
    rotated = LinearStochasticSystem([[0.9, 0.1], [0.0, 0.9]], 0.5 * np.eye(2), 0.5 * np.eye(2),
                                     states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))
    with pytest.raises(InvalidValueError, match="got a non-diagonal A or noise covariance"):
        transition_intervals(build_abstraction(rotated, g, U, kernel="exact"), 0)


@pytest.fixture(scope="module")
def car_park_exact():
    sys = car_park_system()
    regions = car_park_regions()
    dfa = scltl_to_dfa("!p2 U p1", atoms=regions.atoms)
    ab = build_abstraction(sys, Grid(sys.states, (10, 10)), InputGrid.from_box(sys.inputs, 2), kernel="exact")
    return ab, regions, dfa


def _robust_reachability(n_states, entries, accept, iterations=5000):
    """Independent robust value iteration: max over choices, min over the interval distributions.

    ``entries``: arrays ``(state, choice, dst, lo, hi)``; nature fills the lower bounds, then
    gives the rest to the successors of lowest value first (the minimising vertex).
    """
    state, choice, dst, lo, hi = entries
    key = state * 64 + choice
    groups, gid = np.unique(key, return_inverse=True)
    V = accept.astype(float)
    rest = 1.0 - np.bincount(gid, weights=lo)
    for _ in range(iterations):
        order = np.lexsort((V[dst], gid))
        cap = (hi - lo)[order]
        g = gid[order]
        before = np.cumsum(cap) - cap
        first = np.searchsorted(g, np.arange(groups.size))
        before -= before[first][g]
        extra = np.clip(rest[g] - before, 0.0, cap)
        value = np.bincount(g, weights=(lo[order] + extra) * V[dst[order]], minlength=groups.size)
        best = np.full(n_states, -np.inf)
        np.maximum.at(best, groups // 64, value)
        new = np.where(accept, 1.0, best)
        if np.max(np.abs(new - V)) < 1e-13:
            return new
        V = new
    return V


def test_storm_loads_the_interval_model(tmp_path, car_park_exact):
    stormpy = pytest.importorskip("stormpy")
    ab, regions, dfa = car_park_exact
    out = export_imdp(ab, dfa, regions, tmp_path / "i", flavour="storm", limits=ExportLimits(chunk_cells=17))
    model = stormpy.build_model_from_drn[stormpy.Interval](str(out.files[0]))
    assert (model.nr_states, model.nr_choices, model.nr_transitions) == (out.n_states, out.n_choices, out.n_transitions)
    nq = len(dfa.states)
    # one row in detail against transition_intervals
    cell, q, u = 34, dfa.initial_index, 2
    iv = transition_intervals(ab, u, cells=[cell], threshold=1e-15)
    matrix = model.transition_matrix
    row = {e.column: e.value for e in matrix.get_row(matrix.get_row_group_start(cell * nq + q) + u)}
    letters = regions.label(ab.grid.centers())
    for j, lo, hi in zip(iv.lower.indices, iv.lower.data, iv.upper.data):
        got = row.pop(int(j) * nq + int(dfa.table[q, letters[j]]))
        assert (got.lower(), got.upper()) == (lo, hi)  # 18 digits, rounded outwards: the same floats
    sink = row.pop(out.sink)
    assert not row and sink.lower() == iv.sink_lower[0] and sink.upper() == iv.sink_upper[0]
    # robust reachability: Storm against an independent robust value iteration on the same file
    prop = stormpy.parse_properties('Pmax=? [F "accept"]')[0]
    robust = np.array(stormpy.model_checking(
        model, prop, uncertainty_resolution_mode=stormpy.UncertaintyResolutionMode.ROBUST).get_value_vector())
    lines = out.files[0].read_text().splitlines()
    entries, s, a = [], -1, -1
    for ln in lines[lines.index("@model") + 1:]:
        if ln.startswith("state"):
            s = int(ln.split()[1])
        elif ln.startswith("\taction"):
            a = int(ln.split()[1])
        else:
            d, iv_text = ln.strip().split(" : ")
            lo, hi = (float(v) for v in iv_text.strip("[]").split(","))
            entries.append((s, a, int(d), lo, hi))
    e = np.array(entries)
    accept = np.zeros(out.n_states, dtype=bool)
    accept[np.asarray(dfa.accepting_mask)[np.arange(out.sink) % nq].nonzero()[0]] = True
    ours = _robust_reachability(out.n_states, (e[:, 0].astype(int), e[:, 1].astype(int), e[:, 2].astype(int),
                                               e[:, 3], e[:, 4]), accept)
    np.testing.assert_allclose(robust, ours, atol=2e-6)
    # the point MDP of the cell centres is one choice of nature: robust values are not above it
    point = export_prism(ab, dfa, regions, tmp_path / "p", flavour="storm")
    pmodel = stormpy.build_model_from_explicit(str(point.tra), str(point.lab))
    centre = np.array(stormpy.model_checking(pmodel, prop).get_value_vector())
    live = ~accept[: out.sink] & (centre[: out.sink] > 0.05)
    assert live.sum() > 20
    assert np.all(robust[: out.sink] <= centre[: out.sink] + 2e-6)
    assert np.all(robust[: out.sink][live] < centre[: out.sink][live])  # strictly pessimistic
    assert robust[: out.sink][live].max() > 0.1  # and not trivial (cells of width 1 against sigma 0.71)


def test_intervalmdp_jl_files(tmp_path, car_park_exact):
    ab, regions, dfa = car_park_exact
    out = export_imdp(ab, dfa, regions, tmp_path / "j", flavour="prism", initial=[0, 3])
    tra, lab, sta, pctl = out.files
    lines = tra.read_text().splitlines()
    assert lines[0].split() == [str(out.n_states), str(out.n_choices), str(out.n_transitions)]
    assert len(lines) == out.n_transitions + 1
    keys = []
    for ln in lines[1:]:
        s, c, d, bounds = ln.split()
        lo, hi = (float(v) for v in bounds.strip("[]").split(","))
        assert 0.0 <= lo <= hi <= 1.0
        keys.append((int(s), int(c), int(d)))
    assert keys == sorted(keys)
    labels = lab.read_text().splitlines()
    assert labels[0] == '0="init" 1="reach"'
    init = [int(ln.split(":")[0]) for ln in labels[1:] if "0" in ln.split(":")[1].split()]
    nq = len(dfa.states)
    assert [s // nq for s in init] == [0, 3]
    assert pctl.read_text().strip() == 'Pmaxmin=? [ F "reach" ]'
    assert len(sta.read_text().splitlines()) == out.n_states + 1
    assert out.n_bytes <= out.estimated_bytes


def test_interval_arguments_are_checked_as_the_abstraction_checks_them(skewed):
    _, ab = skewed
    M, N = ab.n_inputs, ab.n_cells
    with pytest.raises(InvalidValueError, match=rf"input index {M} is outside 0..{M - 1}"):
        transition_intervals(ab, M)
    with pytest.raises(InvalidValueError, match="input must be an int index, got True"):
        transition_intervals(ab, True)
    with pytest.raises(ShapeError, match="cells must be a 1-D array of int cell indices"):
        transition_intervals(ab, 0, cells=np.array([[0, 1]]))
    with pytest.raises(InvalidValueError, match=rf"cell indices must lie in 0\.\.{N - 1}"):
        transition_intervals(ab, 0, cells=np.array([N]))
    rows = transition_intervals(ab, 1, cells=np.array([3, 0]))
    assert rows.lower.shape[0] == 2


@pytest.mark.parametrize("flavour", ["storm", "prism"])
def test_the_interval_export_bar_counts_every_cell_twice_and_the_files_are_the_same(tmp_path, car_park_exact,
                                                                                     monkeypatch, flavour):
    """As export_prism's: counted once, written once, the bar's total (2 N, fixed before the work)
    met exactly over several chunks, and the files those of an export without a bar."""
    ab, regions, dfa = car_park_exact
    plain = export_imdp(ab, dfa, regions, tmp_path / "plain", flavour=flavour, limits=ExportLimits(chunk_cells=17),
                        progress=False)
    bars = record_progress_bars(monkeypatch, _files)  # the export bar of both writers
    shown = export_imdp(ab, dfa, regions, tmp_path / "shown", flavour=flavour, limits=ExportLimits(chunk_cells=17),
                        progress=True)
    assert len(bars) == 1 and bars[0].total == bars[0].n == 2 * ab.n_cells and bars[0].closed
    for a, b in zip(plain.files, shown.files, strict=True):
        assert a.read_bytes() == b.read_bytes()

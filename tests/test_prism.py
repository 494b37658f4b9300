"""Tests of the explicit PRISM / Storm export of the product MDP)."""

import math

import numpy as np
import pytest

from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.errors import InvalidValueError, SpecificationError
from stochsynth.export import ExportLimits, export_prism
from stochsynth.model import BoxRegion, RegionSet
from stochsynth.spec import scltl_to_dfa
from support import car_park_regions, car_park_system

stormpy = pytest.importorskip("stormpy")


@pytest.fixture(scope="module")
def car_park():
    sys = car_park_system()
    regions = car_park_regions()
    dfa = scltl_to_dfa("!p2 U p1", atoms=regions.atoms)
    g = Grid(sys.states, (8, 7))
    U = InputGrid.from_box(sys.inputs, 2)
    return sys, regions, dfa, g, U


def _read_tra(path, flavour):
    lines = open(path).read().splitlines()
    header = lines[0]
    rows = np.array([ln.split() for ln in lines[1:]], dtype=float)
    return header, rows


@pytest.mark.parametrize("kernel", ["tensor", "exact"])
def test_prism_counts_line_and_files(tmp_path, car_park, kernel):
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U, kernel=kernel)
    out = export_prism(ab, dfa, regions, tmp_path / "p", flavour="prism")
    header, rows = _read_tra(out.tra, "prism")
    nq = len(dfa.states)
    n_states, n_choices, n_trans = (int(v) for v in header.split())
    assert n_states == g.n_cells * nq + 1 == out.n_states
    assert n_choices == g.n_cells * nq * U.n_inputs + 1 == out.n_choices
    assert n_trans == rows.shape[0] == out.n_transitions
    assert len({(int(s), int(c)) for s, c in rows[:, :2]}) == n_choices
    # every choice sums to one (the sink takes the rest)
    keys = rows[:, 0] * (U.n_inputs + 1) + rows[:, 1]
    _, inv = np.unique(keys, return_inverse=True)
    np.testing.assert_allclose(np.bincount(inv, weights=rows[:, 3]), 1.0, atol=1e-12)
    # labels: PRISM header then "s: i j"
    lab = open(out.lab).read().splitlines()
    assert lab[0] == '0="init" 1="accept"'
    # state file
    sta = open(out.sta).read().splitlines()
    assert sta[0] == "(c0,c1,q)"
    assert sta[1] == "0:(0,0,0)"
    assert sta[-1] == f"{out.sink}:(-1,-1,-1)"
    assert len(sta) == n_states + 1


def test_storm_flavour_loads_and_rows_match(tmp_path, car_park):
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U, kernel="tensor")
    out = export_prism(ab, dfa, regions, tmp_path / "s", flavour="storm", limits=ExportLimits(threshold=1e-12))
    assert open(out.tra).readline().strip() == "mdp"
    model = stormpy.build_model_from_explicit(str(out.tra), str(out.lab))
    assert model.nr_states == out.n_states
    assert model.nr_choices == out.n_choices
    assert model.nr_transitions == out.n_transitions
    nq = len(dfa.states)
    letters = regions.label(g.centers())
    matrix = model.transition_matrix
    for state in model.states:
        for action in state.actions:
            total = math.fsum(t.value for t in action.transitions)
            assert 1.0 - 1e-12 <= total <= 1.0
    # one row in detail: (cell, q0) under input 3
    cell, qi, u = 20, dfa.initial_index, 3
    s = cell * nq + qi
    row = matrix.get_row(matrix.get_row_group_start(s) + u)
    got = {e.column: e.value for e in row}
    idx, p = ab.transition_row(cell, u)
    keep = p > 1e-12
    expect = {int(c) * nq + int(dfa.table[qi, letters[c]]): float(v) for c, v in zip(idx[keep], p[keep])}
    assert set(got) == set(expect) | {out.sink}
    for k, v in expect.items():
        assert got[k] == v  # 18 digits rounded down read back as the same float
    # the sink: the remainder rounded down (a few ulps below the float remainder, never above)
    rest = 1.0 - math.fsum(p[keep])
    assert rest - 1e-13 <= got[out.sink] <= rest
    # labels
    init = set(model.labeling.get_states("init"))
    expected_init = {c * nq + int(dfa.table[dfa.initial_index, letters[c]]) for c in range(g.n_cells)}
    assert init == expected_init
    acc = set(model.labeling.get_states("accept"))
    assert acc == {c * nq + q for c in range(g.n_cells) for q in np.flatnonzero(dfa.accepting_mask)}


def test_storm_reachability_matches_value_iteration(tmp_path, car_park):
    """Pmax F accept by Storm equals value iteration with the abstraction's expectation operator."""
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U, kernel="tensor")
    out = export_prism(ab, dfa, regions, tmp_path / "vi", flavour="storm", limits=ExportLimits(threshold=0.0))
    model = stormpy.build_model_from_explicit(str(out.tra), str(out.lab))
    prop = stormpy.parse_properties('Pmax=? [F "accept"]')[0]
    result = stormpy.model_checking(model, prop)  # Storm's default: value iteration, precision 1e-6
    storm_values = np.array(result.get_value_vector())

    nq = len(dfa.states)
    letters = regions.label(g.centers())
    table = np.asarray(dfa.table)
    acc = np.asarray(dfa.accepting_mask)
    V = np.zeros((nq, g.n_cells))
    for _ in range(2000):
        W = np.empty_like(V)
        for q in range(nq):
            nxt = table[q, letters]
            W[q] = np.where(acc[nxt], 1.0, V[nxt, np.arange(g.n_cells)])
        new = ab.max_expectation(W)
        new[acc] = 1.0
        if np.max(np.abs(new - V)) < 1e-13:
            V = new
            break
        V = new
    ours = V.T.ravel()  # state s = cell * nq + q
    np.testing.assert_allclose(storm_values[: out.sink], ours, atol=1e-5)
    assert ours.max() > 0.5  # a non-trivial comparison
    assert storm_values[out.sink] == 0.0


def test_initial_subset_threshold_and_validation(tmp_path, car_park):
    sys, regions, dfa, g, U = car_park
    ab = build_abstraction(sys, g, U, kernel="exact")
    out = export_prism(ab, dfa, regions, tmp_path / "i", flavour="storm", initial=[0, 5], limits=ExportLimits(threshold=1e-6))
    lab = open(out.lab).read().splitlines()
    init = sorted(int(ln.split()[0]) for ln in lab[3:] if "init" in ln.split())
    nq = len(dfa.states)
    letters = regions.label(g.centers())
    assert init == sorted(c * nq + int(dfa.table[dfa.initial_index, letters[c]]) for c in (0, 5))
    _, rows = _read_tra(out.tra, "storm")
    small = rows[:, 3][rows[:, 2] != out.sink]
    assert small.min() > 1e-6
    with pytest.raises(InvalidValueError, match=r"flavour must be one of \('prism', 'storm'\), got 'mdp'"):
        export_prism(ab, dfa, regions, tmp_path / "x", flavour="mdp")
    with pytest.raises(InvalidValueError, match=r"initial cell 56 is outside 0..55"):
        export_prism(ab, dfa, regions, tmp_path / "x", initial=[56])
    other = RegionSet([BoxRegion("p1", [3, -1], [5, 0])])
    with pytest.raises(SpecificationError, match=r"the DFA uses atoms \['p2'\] that have no region"):
        export_prism(ab, dfa, other, tmp_path / "x")


def test_atom_order_of_regions_may_differ(tmp_path, car_park):
    sys, regions, dfa, g, U = car_park
    swapped = RegionSet([regions["p2"], regions["p1"]])
    ab = build_abstraction(sys, g, U)
    a = export_prism(ab, dfa, regions, tmp_path / "a", flavour="storm")
    b = export_prism(ab, dfa, swapped, tmp_path / "b", flavour="storm")
    assert open(a.tra).read() == open(b.tra).read()
    assert open(a.lab).read() == open(b.lab).read()

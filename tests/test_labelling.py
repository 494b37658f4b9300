"""Labels under a precision eps: possible letters, successor sets (eq:Qplus-orig), atom checks."""

from types import SimpleNamespace

import numpy as np
import pytest

from stochsynth.errors import InvalidValueError, ShapeError, SpecificationError
from stochsynth.model import BoxRegion, RegionSet
from stochsynth.spec import (
    check_same_atoms,
    possible_letters,
    scltl_to_dfa,
    successor_sets,
    successor_sets_at,
    true_letters,
)
from support import PHI_PD as PD


@pytest.fixture
def pd_regions():
    # the paper's running example, listed in the paper's order p1, p3, p4, p2
    return RegionSet(
        [
            BoxRegion("p1", [-4, -4], [-3, -3]),
            BoxRegion("p3", [3, -2], [5, -0.5]),
            BoxRegion("p4", [0, -4], [1, 0]),
            BoxRegion("p2", [0, 0], [1, 2.5]),
        ]
    )


def unit_box():
    return RegionSet([BoxRegion("p", [0, 0], [1, 1])])


def letters_of(row):
    return set(np.flatnonzero(row).tolist())


# ----------------------------------------------------------------------------- possible letters


def test_near_a_corner_both_letters_iff_eps_exceeds_the_euclidean_distance():
    regions = unit_box()
    y = np.array([[1.1, 1.1]])  # distance sqrt(0.02) ~ 0.1414 from the corner (1, 1)
    assert letters_of(possible_letters(regions, y, 0.15)[0]) == {0, 1}
    assert letters_of(possible_letters(regions, y, 0.13)[0]) == {0}  # > 0.1 per axis, < 0.1414
    inside = np.array([[0.95, 0.95]])  # distance 0.05 to the boundary
    assert letters_of(possible_letters(regions, inside, 0.04)[0]) == {1}
    assert letters_of(possible_letters(regions, inside, 0.06)[0]) == {0, 1}


def test_eps_zero_gives_exactly_the_true_label(pd_regions):
    rng = np.random.default_rng(0)
    y = rng.uniform(-5, 5, size=(2000, 2))
    y[:4] = [[-3.5, -3.5], [0.5, -1], [0.5, 1], [4, -1]]  # one point in each region
    possible = possible_letters(pd_regions, y, 0.0)
    assert possible.shape == (2000, 16) and possible.dtype == bool
    assert (possible.sum(axis=1) == 1).all()
    labels = true_letters(pd_regions, y)
    assert np.array_equal(np.argmax(possible, axis=1), labels)
    assert labels[:4].tolist() == [0b0001, 0b0100, 0b1000, 0b0010]
    # on the shared edge y = 0 of p4 and p2 both hold
    assert true_letters(pd_regions, [[0.5, 0.0]]).tolist() == [0b1100]


def test_possible_letters_are_a_sound_over_approximation(pd_regions):
    """Every label of a point sampled in the eps-ball is marked possible."""
    rng = np.random.default_rng(1)
    eps = 0.3
    centres = rng.uniform(-5, 5, size=(400, 2))
    possible = possible_letters(pd_regions, centres, eps)
    directions = rng.normal(size=(400, 64, 2))
    radii = eps * np.sqrt(rng.uniform(size=(400, 64, 1)))
    samples = centres[:, None, :] + radii * directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    sampled_labels = true_letters(pd_regions, samples)  # (400, 64)
    assert np.take_along_axis(possible, sampled_labels, axis=1).all()
    assert (possible.sum(axis=1) > 1).any()  # some balls do straddle a boundary


def test_per_point_eps(pd_regions):
    y = np.array([[1.1, 1.1], [1.1, 1.1]])
    both = possible_letters(unit_box(), y, np.array([0.2, 0.05]))
    assert letters_of(both[0]) == {0, 1} and letters_of(both[1]) == {0}


def test_polytope_agrees_with_box_away_from_corners_and_contains_it_everywhere():
    box = BoxRegion("p", [0, 0], [1, 1])
    as_box, as_poly = RegionSet([box]), RegionSet([box.as_polytope()])
    rng = np.random.default_rng(2)
    eps = 0.2
    y = rng.uniform(-1, 2, size=(3000, 2))
    from_box = possible_letters(as_box, y, eps)
    from_poly = possible_letters(as_poly, y, eps)
    # the polytope test is an over-approximation: it never loses a letter
    assert (from_poly | ~from_box).all()
    # where some coordinate lies within the box's range the ball reaches the box through a
    # face, never a corner, and both tests are exact
    face_side = ((y >= 0) & (y <= 1)).any(axis=1)
    assert np.array_equal(from_box[face_side], from_poly[face_side])
    # diagonally off a corner the polytope test is strictly coarser
    corner = np.array([[1.17, 1.17]])  # per-axis gap 0.17 < 0.2, Euclidean 0.24 > 0.2
    assert letters_of(possible_letters(as_box, corner, eps)[0]) == {0}
    assert letters_of(possible_letters(as_poly, corner, eps)[0]) == {0, 1}


def test_empty_region_set_has_one_letter():
    regions = RegionSet([])
    y = np.zeros((5, 2))
    possible = possible_letters(regions, y, 0.5)
    assert possible.shape == (5, 1) and possible.all()
    assert true_letters(regions, y).tolist() == [0] * 5
    dfa = scltl_to_dfa("true", atoms=regions.atoms)
    assert successor_sets(dfa, possible, regions=regions).shape == (1, 5, 1)
    with pytest.raises(InvalidValueError, match="eps must be finite and >= 0"):
        possible_letters(regions, y, -1.0)


def test_possible_letters_errors(pd_regions):
    with pytest.raises(ShapeError, match=r"last dimension 2 .*got shape \(4, 3\)"):
        possible_letters(pd_regions, np.zeros((4, 3)), 0.1)
    with pytest.raises(InvalidValueError, match="eps must be finite and >= 0"):
        possible_letters(pd_regions, np.zeros((4, 2)), -0.1)


# ----------------------------------------------------------------------------- successor sets


def test_successor_sets_for_package_delivery(pd_regions):
    dfa = scltl_to_dfa(PD, atoms=pd_regions.atoms)
    q0, q1, acc, trap = (dfa.index(q) for q in ("q0", "q1", "q2", "q3"))
    y = np.array(
        [
            [-3.5, -3.5],  # deep inside p1
            [0.5, -0.05],  # inside p4, 0.05 below p2
            [2.0, 2.0],  # far from everything
            [2.95, -1.0],  # 0.05 left of p3
        ]
    )
    succ = successor_sets(dfa, possible_letters(pd_regions, y, 0.1), regions=pd_regions)
    assert succ.shape == (4, 4, 4) and succ.dtype == bool

    def successors(q, n):
        return set(np.flatnonzero(succ[q, n]).tolist())

    assert successors(q0, 0) == {q1}
    assert successors(q1, 0) == {q1}
    assert successors(q0, 1) == {q0, trap}  # p2 (back to initial) or p4 (trap)
    assert successors(q1, 1) == {q0, q1, trap}  # nothing, p2 (package lost) or p4
    assert successors(q0, 2) == {q0} and successors(q1, 2) == {q1}
    assert successors(q1, 3) == {q1, acc}  # may or may not have reached p3
    assert successors(q0, 3) == {q0}
    for n in range(4):
        assert successors(acc, n) == {acc} and successors(trap, n) == {trap}
    # eps = 0: a single successor, the true one
    exact = successor_sets_at(dfa, pd_regions, y, 0.0)
    assert (exact.sum(axis=-1) == 1).all()
    assert np.flatnonzero(exact[q1, 1]).tolist() == [trap]


def test_successor_sets_match_stepping_each_possible_letter(pd_regions):
    dfa = scltl_to_dfa(PD, atoms=pd_regions.atoms)
    rng = np.random.default_rng(3)
    y = rng.uniform(-5, 5, size=(300, 2))
    possible = possible_letters(pd_regions, y, 0.4)
    succ = successor_sets(dfa, possible)
    for n in range(0, 300, 7):
        for qi, q in enumerate(dfa.states):
            expected = {dfa.index(dfa.step(q, int(m))) for m in np.flatnonzero(possible[n])}
            assert set(np.flatnonzero(succ[qi, n]).tolist()) == expected


def test_successor_sets_reject_mismatched_atoms(pd_regions):
    dfa = scltl_to_dfa(PD)  # sorted atoms p1, p2, p3, p4: not the regions' order
    possible = possible_letters(pd_regions, np.zeros((2, 2)), 0.1)
    with pytest.raises(
        SpecificationError,
        match=r"DFA's atoms \['p1', 'p2', 'p3', 'p4'\] differ from the regions' atoms "
        r"\['p1', 'p3', 'p4', 'p2'\]",
    ):
        successor_sets(dfa, possible, regions=pd_regions)
    with pytest.raises(SpecificationError, match="differ from the regions' atoms"):
        successor_sets_at(dfa, pd_regions, np.zeros((2, 2)), 0.1)


def test_successor_sets_shape_errors(pd_regions):
    dfa = scltl_to_dfa(PD, atoms=pd_regions.atoms)
    with pytest.raises(ShapeError, match=r"last dimension 2\*\*n_atoms = 16.*got shape \(3, 8\)"):
        successor_sets(dfa, np.zeros((3, 8), dtype=bool))
    with pytest.raises(SpecificationError, match="must be a bool array"):
        successor_sets(dfa, np.zeros((3, 16)))


# ----------------------------------------------------------------------------- one atom check


def test_check_same_atoms_accepts_regions_roadmaps_and_names(pd_regions):
    dfa = scltl_to_dfa(PD, atoms=pd_regions)  # a RegionSet gives its atom order
    assert dfa.atoms == pd_regions.atoms
    roadmap = SimpleNamespace(atoms=list(pd_regions.atoms))  # anything carrying .atoms
    for other in (pd_regions, roadmap, pd_regions.atoms, list(pd_regions.atoms), dfa):
        assert check_same_atoms(dfa, other) is None


@pytest.mark.parametrize(
    "other, what, named",
    [
        ("regions", "regions", "the regions' atoms"),
        ("roadmap", "roadmap", "the roadmap's atoms"),
        ("names", "atoms", "the atoms' atoms"),
    ],
)
def test_check_same_atoms_names_both_lists_and_the_fix(pd_regions, other, what, named):
    dfa = scltl_to_dfa(PD)  # sorted atoms: p1, p2, p3, p4
    value = {
        "regions": pd_regions,
        "roadmap": SimpleNamespace(atoms=pd_regions.atoms),
        "names": pd_regions.atoms,
    }[other]
    with pytest.raises(SpecificationError) as info:
        check_same_atoms(dfa, value, what=what)
    message = str(info.value)
    assert "\n" not in message
    assert f"the DFA's atoms ['p1', 'p2', 'p3', 'p4'] differ from {named} " in message
    assert "['p1', 'p3', 'p4', 'p2']" in message
    assert "scltl_to_dfa(formula, atoms=regions.atoms)" in message


def test_check_same_atoms_order_and_content_matter():
    dfa = scltl_to_dfa("a U b", atoms=("a", "b"))
    with pytest.raises(SpecificationError, match="differ"):
        check_same_atoms(dfa, ("b", "a"))
    with pytest.raises(SpecificationError, match="differ"):
        check_same_atoms(dfa, ("a", "b", "c"))
    with pytest.raises(SpecificationError, match=r"regions must be an iterable .*the string 'ab'"):
        check_same_atoms(dfa, "ab")
    with pytest.raises(SpecificationError, match="roadmap must be an iterable .* got int"):
        check_same_atoms(dfa, 3, what="roadmap")


def test_zero_precision_gives_the_exact_label_on_a_boundary():
    """eps = 0 is the point itself: a centre on a region's face gets its exact (closed-set) label,
    while any eps > 0 makes both letters possible."""
    from stochsynth.model import BoxRegion, RegionSet
    from stochsynth.spec import possible_letters

    regions = RegionSet([BoxRegion("goal", [1.0, 1.0], [2.0, 2.0])])
    y = np.array([[1.5, 1.0]])  # on the lower face: inside (closed)
    assert possible_letters(regions, y, 0.0).tolist() == [[False, True]]
    assert possible_letters(regions, y, 1e-9).tolist() == [[True, True]]


def test_grid_outputs_of_the_axes_c_reads_equal_every_cell_centre():
    """The grid backup labels each point of the axes C reads once (BAS: y = (x1, x2) of 4-D)."""
    import numpy as np

    from stochsynth.abstraction import Grid
    from stochsynth.model import Box
    from stochsynth.synthesis._grid_backup import _distinct_outputs

    grid = Grid(Box([0, 0, 0, 0], [1, 2, 3, 4]), (5, 6, 7, 8))
    for C in ([[1.0, 0, 0, 0], [0, 1, 0, 0]], [[0, 2.0, 0, 1]], [[0, 1.0, 1, 0]], [[0, 0, 0, 1.0]], np.eye(4)):
        C = np.asarray(C)
        points, index = _distinct_outputs(grid, C)
        full = grid.centers() @ C.T
        assert (index is None) == bool(np.all(np.any(C != 0, axis=0)))
        np.testing.assert_array_equal(full if index is None else points[index], full)


# -- box margins on a product lattice (the reach relation's labels, axis by axis) ----------------

def _lattice(rng, lo, hi, n):
    values = np.sort(rng.uniform(lo, hi, n))
    values[: n // 4] = np.round(values[: n // 4] * 4) / 4  # some on the boxes' faces
    return values


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lattice_letters_equal_the_letters_of_each_point(seed):
    from stochsynth.model import BoxMargin
    from stochsynth.spec import possible_letters_on_lattice

    rng = np.random.default_rng(seed)
    boxes = [BoxRegion("a", [-1.0, -0.5, 0.0], [1.0, 0.75, 2.0]), BoxRegion("b", [0.25, -2.0, -1.0], [0.5, 2.0, 1.0])]
    regions = RegionSet(boxes)
    values = [_lattice(rng, -2.5, 2.5, n) for n in (7, 5, 6)]
    margin = BoxMargin(rng.uniform(0.0, 0.6, 3))
    points = np.stack([m.ravel() for m in np.meshgrid(*values, indexing="ij")], axis=-1)
    lattice = possible_letters_on_lattice(regions, values, margin)
    assert lattice.shape == (points.shape[0], 4)
    np.testing.assert_array_equal(lattice, possible_letters(regions, points, margin))
    # against the definition, away from the faces (where rounding decides): letter l is possible
    # iff some point of the box around y has label l; per atom the box meets / leaves the region
    r = margin.half_widths
    for box, bit in zip(boxes, (1, 2)):
        name, lo, hi = box.name, box.lower, box.upper
        gap = np.minimum.reduce([np.abs(points + s * r - f) for s in (-1, 1) for f in (lo, hi)])
        clear = np.all(gap > 1e-9, axis=1)
        meets = np.all((points + r >= lo) & (points - r <= hi), axis=1)
        inside = np.all((points - r >= lo) & (points + r <= hi), axis=1)
        with_atom = lattice[:, [m for m in range(4) if m & bit]].any(axis=1)
        without_atom = lattice[:, [m for m in range(4) if not m & bit]].any(axis=1)
        np.testing.assert_array_equal(with_atom[clear], meets[clear], err_msg=name)
        np.testing.assert_array_equal(without_atom[clear], ~inside[clear], err_msg=name)


def test_successor_sets_of_some_states_fill_only_their_rows(pd_regions):
    dfa = scltl_to_dfa(PD, atoms=pd_regions.atoms)
    y = np.random.default_rng(3).uniform(-5, 5, (50, 2))
    possible = possible_letters(pd_regions, y, 0.3)
    full = successor_sets(dfa, possible)
    some = successor_sets(dfa, possible, states=[0, 2])
    np.testing.assert_array_equal(some[[0, 2]], full[[0, 2]])
    others = [q for q in range(dfa.n_states) if q not in (0, 2)]
    assert not some[others].any() and full[others].any()


def test_lattice_values_must_match_the_region_dimension():
    from stochsynth.model import BoxMargin

    with pytest.raises(ShapeError, match="lattice values for region 'a' need 2 axes, got 1"):
        BoxRegion("a", [0, 0], [1, 1]).box_tests_per_axis([np.zeros(3)], BoxMargin([0.1, 0.1]), inside=False)

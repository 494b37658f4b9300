"""A stationary grid policy as plain tables: CSV, and a C header with a step function.

For a controller without random draws (a delta = 0 relation: the abstract state follows the
real noise), the C header holds everything the online controller needs (the model, the grid,
the inputs, the gain, the regions, the DFA, the policy table) as exact hexadecimal literals, and
``stochsynth_reset`` / ``stochsynth_step``, the same steps as :meth:`OnlineStepping.step`.
Documented in ``docs/controller_files.md``.
"""

from __future__ import annotations

import csv as csv_module
from pathlib import Path

import numpy as np

from ..abstraction import RobustAbstraction
from ..errors import InvalidValueError
from ..model import BoxRegion, LinearStochasticSystem
from ..synthesis import PointStart, StationaryPolicy, SynthesisResult
from ._controller import RefinedController
from ._coupling import noise_recovery_matrix
from ._file import load_controller
from ._grid_mode import RELATION_TOLERANCE

__all__ = ["write_policy_table"]


def _result_of(source) -> SynthesisResult:
    if isinstance(source, PointStart):
        raise InvalidValueError("a point start's first input depends on x0; export its sub-problem (sub_result) instead")
    if isinstance(source, SynthesisResult):
        return source
    controller = load_controller(source)
    if not isinstance(controller, RefinedController):
        raise InvalidValueError(f"{source}: a point start's first input depends on x0; the table holds a cell start only")
    return controller.result


def _check_exportable(result: SynthesisResult) -> None:
    p = result.problem
    if p.roadmap is not None or p.grid is None:
        raise InvalidValueError("the policy table holds grid layers only (this result has waypoints)")
    if not isinstance(result.policy, StationaryPolicy):
        raise InvalidValueError("the policy table holds a stationary policy (an unbounded specification); this one is "
                                f"time-varying over {p.horizon} steps")
    if p.grid.n_layers != 1:
        raise InvalidValueError(f"the policy table holds one grid layer, this result has {p.grid.n_layers}")


def _rows(result: SynthesisResult):
    p = result.problem
    layers = p.grid
    assert layers is not None  # checked
    decisions = result.policy.at(0)
    assert decisions.grid_input is not None and result.values.grid is not None  # a grid policy
    points = np.asarray(layers.abstraction.inputs.points)
    grid = layers.grid
    live = p.dfa.live_indices
    return grid, points, live, np.asarray(decisions.grid_input[0]), np.asarray(result.values.grid[0])


def _write_csv(result: SynthesisResult, path: Path) -> Path:
    grid, points, live, table, values = _rows(result)
    n, m = grid.dim, points.shape[1]
    centres = grid.centers()
    multi = grid.to_multi(np.arange(grid.n_cells))
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv_module.writer(fh)
        w.writerow(["dfa_state", "cell"] + [f"i{k}" for k in range(n)] + [f"x{k + 1}" for k in range(n)]
                   + ["input"] + [f"uhat{k + 1}" for k in range(m)] + ["bound"])
        for q in live:
            name = result.dfa.states[q]
            u = table[q]
            for c in range(grid.n_cells):
                w.writerow([name, c, *multi[c].tolist(), *(repr(float(v)) for v in centres[c]), int(u[c]),
                            *(repr(float(v)) for v in points[u[c]]), repr(float(values[q, c]))])
    return path


def _c_literal(v, ctype: str) -> str:
    if ctype != "double":
        return str(int(v))
    v = float(v)
    return v.hex() if np.isfinite(v) else ("INFINITY" if v > 0 else "-INFINITY")  # hex literals are exact


def _c_initializer(arr: np.ndarray, ctype: str) -> str:
    if arr.ndim <= 1:
        return "{" + ", ".join(_c_literal(v, ctype) for v in arr.ravel()) + "}"
    return "{" + ", ".join(_c_initializer(row, ctype) for row in arr) + "}"


def _c_array(name: str, ctype: str, values) -> str:
    arr = np.atleast_1d(np.asarray(values))
    if arr.size == 0:
        arr = np.zeros((1,) * max(arr.ndim, 1))
    dims = "".join(f"[{int(s)}]" for s in arr.shape)
    return f"static const {ctype} {name}{dims} = {_c_initializer(arr, ctype)};"


_C_CODE = r"""
static void ss_centre(long cell, double *c) {
    for (int i = SS_N - 1; i >= 0; --i) {
        long j = cell % ss_cells[i];
        cell /= ss_cells[i];
        c[i] = ss_lower[i] + ((double)j + 0.5) * ss_h[i];
    }
}

typedef struct {
    int q;          /* DFA state */
    long cell;      /* abstract state: flat cell index */
    int t;          /* steps made */
    int lost;       /* 1 while the error x - centre(cell) is outside its bound (the run is not related) */
    double x[SS_N]; /* the last measured state */
    double u[SS_M]; /* the last input applied */
    int u_index;    /* its abstract input */
} stochsynth_state;

/* the relation: |x - centre(cell)| within the error bound of the step, per axis (step 0: ss_bound0) */
static int ss_related(const double *x, long cell, int t) {
    double c[SS_N];
    ss_centre(cell, c);
    for (int i = 0; i < SS_N; ++i) {
        double bound = (t == 0 ? ss_bound0[i] : ss_bound[i]) * (1.0 + SS_RELATION_TOLERANCE);
        if (!(fabs(x[i] - c[i]) <= bound)) return 0;
    }
    return 1;
}

static int ss_label(const double *x) {
    double y[SS_P];
    int letter = 0;
    for (int i = 0; i < SS_P; ++i) {
        double s = 0.0;
        for (int j = 0; j < SS_N; ++j) s += ss_C[i][j] * x[j];
        y[i] = s;
    }
    for (int r = 0; r < SS_REGIONS; ++r) {
        int inside = 1;
        for (int k = ss_region_rows[r]; k < ss_region_rows[r + 1] && inside; ++k) {
            double s = 0.0;
            for (int i = 0; i < SS_P; ++i) s += ss_region_H[k][i] * y[i];
            inside = s <= ss_region_h[k];
        }
        if (inside) letter |= 1 << r;
    }
    return letter;
}

/* flat index of the cell containing y; -1 outside the grid (points on the upper face: the last cell) */
static long ss_project(const double *y) {
    long flat = 0;
    for (int i = 0; i < SS_N; ++i) {
        double j = floor((y[i] - ss_lower[i]) / ss_h[i]);
        if (y[i] == ss_upper[i] && j == (double)ss_cells[i]) j -= 1.0;
        if (j < 0.0 || j >= (double)ss_cells[i]) return -1;
        flat = flat * ss_cells[i] + (long)j;
    }
    return flat;
}

static long ss_nearest(const double *y) {
    long flat = 0;
    for (int i = 0; i < SS_N; ++i) {
        double j = floor((y[i] - ss_lower[i]) / ss_h[i]);
        if (j < 0.0) j = 0.0;
        if (j > (double)(ss_cells[i] - 1)) j = (double)(ss_cells[i] - 1);
        flat = flat * ss_cells[i] + (long)j;
    }
    return flat;
}


/* A z + B v + c, in the order of stochsynth's mean_next: (A z) + (B v) + c */
static void ss_mean(const double *z, const double *v, double *out) {
    for (int i = 0; i < SS_N; ++i) {
        double a = 0.0, b = 0.0;
        for (int j = 0; j < SS_N; ++j) a += ss_A[i][j] * z[j];
        for (int k = 0; k < SS_M; ++k) b += ss_B[i][k] * v[k];
        out[i] = a + b + ss_c[i];
    }
}

static void ss_input(stochsynth_state *s, const double *x) {
    double c[SS_N];
    int k = ss_policy[s->q][s->cell];
    ss_centre(s->cell, c);
    for (int i = 0; i < SS_M; ++i) {
        double f = 0.0;                         /* K (x - centre), then added to uhat (stochsynth's order) */
        for (int j = 0; j < SS_N; ++j) f += ss_K[i][j] * (x[j] - c[j]);
        double v = ss_uhat[k][i] + f;
        if (s->lost) v = v < ss_u_lower[i] ? ss_u_lower[i] : (v > ss_u_upper[i] ? ss_u_upper[i] : v);
        s->u[i] = v;
    }
    s->u_index = k;
}

static int ss_finite(const double *x) {
    for (int i = 0; i < SS_N; ++i) if (!isfinite(x[i])) return 0;
    return 1;
}

/* Start at the measured x0 and return the first input in u (0; -2 for a non-finite x0, nothing set). */
static int stochsynth_reset(stochsynth_state *s, const double *x0, double *u) {
    if (!ss_finite(x0)) return -2;
    s->q = ss_dfa[SS_INITIAL][ss_label(x0)];
    s->cell = ss_project(x0);
    if (s->cell >= 0) {
        s->lost = 0;                            /* the start's own cell */
    } else {
        s->cell = ss_nearest(x0);               /* outside the grid: no guarantee */
        s->lost = !ss_related(x0, s->cell, 0);
    }
    s->t = 0;
    for (int i = 0; i < SS_N; ++i) s->x[i] = x0[i];
    ss_input(s, x0);
    for (int i = 0; i < SS_M; ++i) u[i] = s->u[i];
    return 0;
}

/* The next input at the measured state x.  Returns 1 once accepted, -1 once trapped, 0 while
   running; -2 for a non-finite x (the state is left as it was). */
static int stochsynth_step(stochsynth_state *s, const double *x, double *u) {
    double mean[SS_N], r[SS_N], w[SS_NW], c[SS_N], y[SS_N];
    if (!ss_finite(x)) return -2;
    ss_mean(s->x, s->u, mean);
    for (int i = 0; i < SS_N; ++i) r[i] = x[i] - mean[i];
    for (int i = 0; i < SS_NW; ++i) {           /* the real noise of the step */
        double v = 0.0;
        for (int j = 0; j < SS_N; ++j) v += ss_Linv[i][j] * r[j];
        w[i] = v;
    }
    ss_centre(s->cell, c);                      /* the abstract step driven by the same noise */
    ss_mean(c, ss_uhat[s->u_index], mean);
    for (int i = 0; i < SS_N; ++i) {
        double m = mean[i];
        if (SS_TENSOR) {
            double step = ss_h[i] / SS_SUBLATTICE;
            m = ss_lower[i] + (floor((m - ss_lower[i]) / step) + 0.5) * step;
        }
        double v = 0.0;
        for (int k = 0; k < SS_NW; ++k) v += w[k] * ss_Bw[i][k];
        y[i] = m + v;
    }
    long next = ss_project(y);
    int holds = next >= 0 && ss_related(x, next, s->t + 1);
    if (!holds) {                               /* lost (left the grid): re-anchored at x's nearest cell */
        next = ss_nearest(x);
        holds = ss_related(x, next, s->t + 1);
    }
    s->lost = !holds;
    s->cell = next;
    s->q = ss_dfa[s->q][ss_label(x)];
    for (int i = 0; i < SS_N; ++i) s->x[i] = x[i];
    s->t += 1;
    ss_input(s, x);
    for (int i = 0; i < SS_M; ++i) u[i] = s->u[i];
    return ss_accepting[s->q] ? 1 : (ss_trap[s->q] ? -1 : 0);
}
"""


def _regions_as_halfspaces(regions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    H, h, rows = [], [], [0]
    for r in regions:
        if isinstance(r, BoxRegion):
            p = r.dim
            H += [np.eye(p)[i] for i in range(p)] + [-np.eye(p)[i] for i in range(p)]
            h += list(np.asarray(r.upper, float)) + list(-np.asarray(r.lower, float))
        else:
            H += list(np.asarray(r.H, float))
            h += list(np.asarray(r.h, float))
        rows.append(len(h))
    return np.asarray(H, float).reshape(-1, regions.regions[0].dim if len(regions) else 1), np.asarray(h, float), \
        np.asarray(rows, np.int64)


def _write_c_header(result: SynthesisResult, path: Path, source: str) -> Path:
    p = result.problem
    layers = p.grid
    assert layers is not None  # checked
    if layers.robust:
        raise InvalidValueError("the C step implements the linear model's coupling; a nonlinear system's robust "
                                "abstraction has no C table yet")
    reach = layers.reach
    if reach is None or not reach.unbounded:
        raise InvalidValueError("the C step holds a delta = 0 relation with an invariant error set (the abstract "
                                "state follows the real noise); an (eps, delta) relation's coupling draws the abstract "
                                "noise at random")
    grid, points, _, table, _ = _rows(result)
    if points.shape[0] > 65535:
        raise InvalidValueError(f"the C policy table holds at most 65535 inputs, this one has {points.shape[0]}")
    system = p.system
    ab = layers.abstraction
    assert isinstance(system, LinearStochasticSystem) and not isinstance(ab, RobustAbstraction)  # refused above
    H, h, rows = _regions_as_halfspaces(p.regions)
    K = np.zeros((system.m, system.n)) if layers.K is None else np.asarray(layers.K, float)
    dtype = "unsigned char" if points.shape[0] <= 256 else "unsigned short"
    guard = "STOCHSYNTH_POLICY_H"
    lines = [f"/* stochsynth policy table from {source}.",
             f"   Stationary grid policy ({p.dfa.n_states} DFA states x {grid.n_cells} cells, kernel {ab.kernel}) with",
             "   a delta = 0 relation: the abstract state follows the real noise; the input at x is",
             "   uhat[policy[q][cell]] + K (x - centre(cell)).  Certification: "
             + ("certified" if result.certified else "NOT certified: " + "; ".join(result.certification.reasons)) + ".",
             "   Usage: stochsynth_state s; double u[SS_M]; stochsynth_reset(&s, x0, u); then, after each",
             "   measurement x, stochsynth_step(&s, x, u) (returns 1 accepted, -1 trapped, 0 running, -2 for a",
             "   non-finite x).  The arithmetic follows stochsynth's order: with non-diagonal A, B or K the",
             "   inputs may differ from the Python controller's in the last bits. */",
             f"#ifndef {guard}", f"#define {guard}", "#include <math.h>", "",
             f"#define SS_N {system.n}", f"#define SS_M {system.m}", f"#define SS_P {system.p}",
             f"#define SS_NW {system.nw}", f"#define SS_CELLS {grid.n_cells}L", f"#define SS_STATES {p.dfa.n_states}",
             f"#define SS_INPUTS {points.shape[0]}", f"#define SS_REGIONS {len(p.regions)}",
             f"#define SS_INITIAL {p.dfa.initial_index}", f"#define SS_TENSOR {1 if ab.kernel == 'tensor' else 0}",
             f"#define SS_SUBLATTICE {int(ab.sublattice)}", f"#define SS_RELATION_TOLERANCE {float(RELATION_TOLERANCE)!r}",
             "",
             _c_array("ss_A", "double", system.A), _c_array("ss_B", "double", system.B),
             _c_array("ss_c", "double", system.offset), _c_array("ss_C", "double", system.C),
             _c_array("ss_Bw", "double", system.Bw), _c_array("ss_Linv", "double", noise_recovery_matrix(system.Bw)),
             _c_array("ss_lower", "double", grid.lower), _c_array("ss_upper", "double", grid.upper),
             _c_array("ss_h", "double", grid.h), _c_array("ss_cells", "long", grid.cells),
             _c_array("ss_uhat", "double", points), _c_array("ss_K", "double", K),
             _c_array("ss_u_lower", "double", system.inputs.lower), _c_array("ss_u_upper", "double", system.inputs.upper),
             _c_array("ss_bound0", "double", reach.state_bound(0)), _c_array("ss_bound", "double", reach.state_bound(None)),
             _c_array("ss_region_H", "double", H), _c_array("ss_region_h", "double", h),
             _c_array("ss_region_rows", "int", rows),
             _c_array("ss_dfa", "int", p.dfa.table), _c_array("ss_accepting", "unsigned char", p.dfa.accepting_mask),
             _c_array("ss_trap", "unsigned char", p.dfa.trap_mask),
             _c_array("ss_policy", dtype, table), _C_CODE, f"#endif /* {guard} */", ""]
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def write_policy_table(source, *, csv=None, c_header=None) -> list[Path]:
    """Write a stationary grid policy as a CSV table and/or a C header with a step function.

    Parameters
    ----------
    source : path-like or SynthesisResult
        A controller file, or a result.
    csv : path-like, optional
        One row per (live DFA state, cell): indices, centre, abstract input and bound.
    c_header : path-like, optional
        The tables as exact C literals, ``stochsynth_reset`` and ``stochsynth_step``.

    Returns
    -------
    list of pathlib.Path

    Raises
    ------
    InvalidValueError
        A result the tables cannot hold (waypoints, a time-varying policy, several layers, a
        point start; for the C header a coupling with random draws).
    """
    result = _result_of(source)
    _check_exportable(result)
    out = []
    if csv is not None:
        out.append(_write_csv(result, Path(csv)))
    if c_header is not None:
        out.append(_write_c_header(result, Path(c_header), str(source) if not isinstance(source, SynthesisResult)
                                   else "a SynthesisResult"))
    return out

"""A run imports only what it needs: scipy.signal, scipy.stats and cvxpy cost 0.1-0.6 s each of
every command's start-up, and the delta = 0 and waypoint stages do without them; ``import
stochsynth`` loads none of the modules imported inside functions (docs/architecture.md)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import chi2, ncx2

from stochsynth.similarity._chi2 import chi2_isf, chi2_sf, ncx2_sf

HEAVY = ("scipy.signal", "scipy.stats", "cvxpy")
#: Imported inside the functions that need them, off every command's start-up (docs/architecture.md).
LAZY = HEAVY + ("scipy.optimize", "scipy.ndimage", "matplotlib")


def _modules_after(code: str, modules=HEAVY) -> dict:
    """Run ``code`` in a fresh interpreter; which of ``modules`` it imported."""
    probe = code + f"\nimport sys; print([m for m in {tuple(modules)!r} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=300)
    return {"imported": out.stdout.strip().splitlines()[-1]}


def test_importing_stochsynth_leaves_the_lazily_imported_modules_out():
    """The start-up of every command (``import stochsynth`` loads the CLI's library)."""
    assert _modules_after("import stochsynth, stochsynth.cli.main", LAZY)["imported"] == "[]"


def test_a_heterogeneous_run_imports_neither_scipy_signal_nor_scipy_stats_nor_cvxpy():
    """The shipped heterogeneous case (a coarser grid): the reach gain tries its pole placements
    (24 candidates: none, deadbeat, 17 LQR weights, 5 pole radii) and the roadmap builds the
    covariance tube, and none of the three is imported."""
    code = ("import tomllib\n"
            "from stochsynth.workflow import parse_case, run_case, shipped_case_path\n"
            "data = tomllib.loads(shipped_case_path('package_delivery_heterogeneous').read_text())\n"
            "data.pop('simulate', None)\n"
            "data['grid']['cells'] = [64, 45]\n"
            "r = run_case(parse_case(data, source='x'), quiet=True)\n"
            "assert r.waypoints.tube == 'covariance' and r.waypoints.n_edges > 0 and '(24 tried)' in r.grid.gain_choice")
    assert _modules_after(code)["imported"] == "[]"


@pytest.mark.parametrize("df", [1, 2, 3, 5])
def test_the_chi_squared_tails_are_scipy_stats_own_values(df):
    x = np.concatenate([[-1.0, 0.0, np.inf], np.logspace(-3, 3.5, 300)])
    np.testing.assert_array_equal(chi2_sf(x, df), chi2.sf(x, df))
    for nc in (0.0, 0.3, 2.0, 50.0, 400.0):
        np.testing.assert_array_equal(ncx2_sf(x, df, nc), ncx2.sf(x, df, nc))
    nc = np.array([[0.0, 1.0, 7.5]])
    np.testing.assert_array_equal(ncx2_sf(x[:, None], df, nc), ncx2.sf(x[:, None], df, nc))
    for q in (1e-300, 1e-12, 1e-4, 0.5):
        assert chi2_isf(q, df) == chi2.isf(q, df)


def test_without_the_private_ufunc_the_non_central_tail_is_scipy_stats(monkeypatch):
    """Another scipy (no ``scipy.special._ufuncs._ncx2_sf``): the public function, the same values."""
    from stochsynth.similarity import _chi2

    monkeypatch.setattr(_chi2, "_ncx2_sf", None)
    x = np.concatenate([[-1.0, 0.0, np.inf], np.logspace(-3, 3.5, 50)])
    np.testing.assert_array_equal(ncx2_sf(x, 3, 2.0), ncx2.sf(x, 3, 2.0))

"""Memory budget (issue 9): estimates before allocating, clear errors instead of swap death."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from stochsynth import Box, LinearStochasticSystem, RegionSet
from stochsynth import _memory as memory
from stochsynth._memory import (
    MB,
    SynthesisSizes,
    available_memory_bytes,
    check_memory,
    estimate_abstraction_bytes,
    estimate_synthesis_bytes,
)
from stochsynth.abstraction import Grid, InputGrid, build_abstraction
from stochsynth.errors import MemoryBudgetError
from stochsynth.spec import scltl_to_dfa
from support import solve_grid


def _system():
    return LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), 0.5 * np.eye(2),
                                  states=Box([-5, -5], [5, 5]), inputs=Box([-1, -1], [1, 1]))


def test_available_memory_is_positive_and_below_total():
    avail = available_memory_bytes()
    assert avail > 0
    total = None
    for line in open("/proc/meminfo"):
        if line.startswith("MemTotal:"):
            total = int(line.split()[1]) * 1024
    assert total is None or avail <= total


def test_available_memory_falls_back_to_sysconf(monkeypatch):
    monkeypatch.setattr(memory, "_meminfo_available", lambda path="/proc/meminfo": None)
    monkeypatch.setattr(memory, "_cgroup_available", lambda root="/sys/fs/cgroup": None)
    assert available_memory_bytes() > 0


def test_absurd_grid_raises_before_allocating():
    system = LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), 0.5 * np.eye(2),
                                    states=Box([-5, -5], [5, 5]), inputs=Box([-1, -1], [1, 1]))
    grid = Grid(system.states, (10**6, 10**6))  # 1e12 cells: only the axes are stored
    with pytest.raises(MemoryBudgetError, match=r"needs an estimated [\d,.]+ MB, but only [\d,.]+ MB") as info:
        build_abstraction(system, grid, InputGrid.from_box(system.inputs, 3))
    message = str(info.value)
    assert "build_abstraction" in message and "1000000000000 cells" in message
    estimate = estimate_abstraction_bytes(grid.n_cells, 9, 2, kernel="tensor")
    assert f"{estimate / MB:,.1f} MB" in message
    # the synthesis estimate of the same grid is absurd too
    syn = estimate_synthesis_bytes(SynthesisSizes(grid.n_cells, 9, 1, 2), kernel="tensor",
                                   blurred_shape=(10**6 + 80,) * 2)
    with pytest.raises(MemoryBudgetError, match="synthesize"):
        check_memory(syn, what="synthesize on 1e12 cells")


def test_check_memory_message_names_both_numbers():
    with pytest.raises(MemoryBudgetError, match=r"case X needs an estimated 3.0 MB, but only 2.0 MB"):
        check_memory(3 * MB, what="case X", available=2 * MB)
    assert check_memory(MB, what="small", available=2 * MB) == 2 * MB


def test_synthesize_checks_the_budget_first(monkeypatch):
    system = _system()
    regions = RegionSet({"p": {"lower": [3, 3], "upper": [5, 5]}})
    dfa = scltl_to_dfa("F p", atoms=regions.atoms)
    ab = build_abstraction(system, Grid(system.states, (20, 20)), InputGrid.from_box(system.inputs, 3))
    monkeypatch.setattr(memory, "available_memory_bytes", lambda: 1000)
    with pytest.raises(MemoryBudgetError, match=r"synthesize on 400 cells x 2 DFA states x 1 layer\(s\)"):
        solve_grid(ab, dfa, regions, eps=0.0, delta=0.0)


def test_estimates_grow_with_the_problem():
    small = estimate_synthesis_bytes(SynthesisSizes(10**4, 9, 1, 2), kernel="tensor", blurred_shape=(150, 150))
    big = estimate_synthesis_bytes(SynthesisSizes(10**5, 9, 1, 2), kernel="tensor", blurred_shape=(400, 400))
    assert 5 * small < big
    assert estimate_synthesis_bytes(SynthesisSizes(10**4, 9, 2, 2), kernel="tensor", blurred_shape=(150, 150)) > small
    assert estimate_synthesis_bytes(SynthesisSizes(10**4, 9, 1, 2), kernel="tensor", blurred_shape=(150, 150),
                                    horizon=50) > small
    with pytest.raises(ValueError, match="kernel must be"):
        estimate_synthesis_bytes(SynthesisSizes(10, 1, 1, 1), kernel="fast", blurred_shape=(4,))


#: Read in the measuring interpreter: VmRSS (now) and VmHWM (this process's own peak; ru_maxrss
#: may carry the parent's across fork and exec).
_STATUS = textwrap.dedent("""
    def status(key):
        for line in open("/proc/self/status"):
            if line.startswith(key):
                return int(line.split()[1]) * 1024
""")


def _measure(script: str) -> dict:
    """Run ``script`` in a fresh interpreter; the JSON of its last line."""
    proc = subprocess.run([sys.executable, "-c", _STATUS + script], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


_MEASURE = textwrap.dedent("""
    import json, resource, sys
    from stochsynth.workflow import load_case
    from stochsynth.abstraction import Grid, InputGrid, build_abstraction
    from stochsynth._memory import SynthesisSizes, estimate_abstraction_bytes, estimate_synthesis_bytes
    from stochsynth.spec import scltl_to_dfa
    from stochsynth.synthesis import GridLayers, SynthesisProblem, Tolerance, synthesize

    case = load_case("package_delivery_grid_only")
    dfa = scltl_to_dfa(case.formula, atoms=case.regions.atoms)
    grid = Grid(case.grid.region, case.grid.cells)
    inputs = InputGrid.from_box(case.system.inputs, case.grid.inputs)
    base = status("VmRSS:")
    ab = build_abstraction(case.system, grid, inputs)
    layers = GridLayers(ab, eps=0.18, delta=0.0355, D=[[1.0, 0.0], [0.0, 1.0]])
    synthesize(SynthesisProblem(case.system, dfa, case.regions, grid=layers), termination=Tolerance(max_sweeps=4), progress=False)
    peak = status("VmHWM:")
    est = estimate_abstraction_bytes(grid.n_cells, inputs.n_inputs, 2, kernel="tensor") + estimate_synthesis_bytes(
        SynthesisSizes(grid.n_cells, inputs.n_inputs, 1, len(dfa.states), n_live=len(dfa.live_indices)),
        kernel="tensor", blurred_shape=ab.blurred_shape)
    print(json.dumps({"base": base, "peak": peak, "estimate": est}))
""")


@pytest.mark.slow
def test_estimate_is_within_a_factor_3_of_the_measured_peak():
    """Grid-only case (568 x 563 cells, 14 x 14 inputs), measured in a fresh interpreter."""
    r = _measure(_MEASURE)
    used = r["peak"] - r["base"]  # what the abstraction and the synthesis allocated
    assert used > 0
    assert used / 3 <= r["estimate"] <= 3 * used, (r["estimate"] / MB, used / MB)


def _correlated_case(n):
    system = LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), noise_cov=[[0.25, 0.15], [0.15, 0.36]],
                                    states=Box([-5, -5], [5, 5]), inputs=Box([-1, -1], [1, 1]))
    return system, Grid(system.states, (n, n)), InputGrid.from_box(system.inputs, 3)


_MEASURE_4D = textwrap.dedent("""
    import json
    import numpy as np
    from stochsynth import load_case
    from stochsynth.abstraction import Grid, InputGrid, build_abstraction
    from stochsynth._memory import SynthesisSizes, estimate_abstraction_bytes, estimate_synthesis_bytes
    from stochsynth.similarity import reach_relation
    from stochsynth.spec import scltl_to_dfa
    from stochsynth.synthesis import GridLayers, SynthesisProblem, synthesize

    case = load_case("bas4d")  # 4-D, coupled A: the blur of the whole lattice, then gathers
    dfa = scltl_to_dfa(case.formula, atoms=case.regions.atoms)
    grid = Grid(case.grid.region, (24, 24, 20, 20))
    inputs = InputGrid.from_box(case.system.inputs, case.grid.inputs)
    base = status("VmRSS:")
    ab = build_abstraction(case.system, grid, inputs)
    rel = reach_relation(case.system, ab.deviation, 0.5 * np.asarray(grid.h), steps=case.horizon)
    problem = SynthesisProblem(case.system, dfa, case.regions, grid=GridLayers(ab, rel), horizon=case.horizon)
    synthesize(problem, progress=False)
    peak = status("VmHWM:")
    live = int(dfa.live_indices.size)
    from stochsynth.synthesis._synthesize import estimate_problem_bytes
    from stochsynth.abstraction.kernels import TensorKernel
    cache = TensorKernel.stores_gather_cache(grid.n_cells, inputs.n_inputs, False)  # BAS: coupled A
    est = (estimate_abstraction_bytes(grid.n_cells, inputs.n_inputs, 4, kernel="tensor", gather_cache=cache)
           + estimate_problem_bytes(problem))
    generic = estimate_synthesis_bytes(SynthesisSizes(grid.n_cells, inputs.n_inputs, 1, dfa.n_states, n_live=live),
                                       kernel="tensor", blurred_shape=ab.blurred_shape, horizon=case.horizon)
    print(json.dumps({"base": base, "peak": peak, "estimate": est, "generic": generic}))
""")


@pytest.mark.slow
def test_4d_estimate_is_above_and_within_a_factor_2_of_the_measured_peak():
    """The kernel's own count (TensorKernel.max_expectation_bytes) on a reduced BAS 4-D case;
    the generic count of blurred arrays was about 4x the peak of the full case."""
    r = _measure(_MEASURE_4D)
    used = r["peak"] - r["base"]
    assert used > 0
    assert used <= r["estimate"] <= 2 * used, (r["estimate"] / MB, used / MB)
    assert r["estimate"] < r["generic"]


def test_exact_kernel_estimate_is_checked_before_allocating(monkeypatch):
    from stochsynth.abstraction._noise import NoiseModel
    from stochsynth.abstraction.kernels import SparseKernel

    system, grid, inputs = _correlated_case(24)
    noise = NoiseModel(system.noise_cov, 1e-12)
    need = SparseKernel.check_size(grid, inputs, noise)
    window = int(np.prod(SparseKernel.window(grid, noise)))
    assert need >= grid.n_cells * inputs.n_inputs * window * 12  # the stored rows (value + column)
    monkeypatch.setattr(memory, "available_memory_bytes", lambda: need - 1)
    with pytest.raises(MemoryBudgetError, match=rf"needs an estimated {need / MB:,.1f} MB"):
        build_abstraction(system, grid, inputs, kernel="exact")
    monkeypatch.setattr(memory, "available_memory_bytes", lambda: need)
    assert build_abstraction(system, grid, inputs, kernel="exact").transition_kernel.name == "sparse"


def test_streamed_rows_need_less_memory(monkeypatch):
    import stochsynth.abstraction.kernels._sparse as sparse_mod
    from stochsynth.abstraction._noise import NoiseModel

    system, grid, inputs = _correlated_case(24)
    noise = NoiseModel(system.noise_cov, 1e-12)
    stored = sparse_mod.SparseKernel.check_size(grid, inputs, noise)
    monkeypatch.setattr(sparse_mod, "EXACT_SPARSE_BUDGET", 0)
    streamed = sparse_mod.SparseKernel.check_size(grid, inputs, noise)
    assert streamed < stored / 3


_MEASURE_EXACT = textwrap.dedent("""
    import json, resource
    import numpy as np
    from stochsynth import Box, LinearStochasticSystem
    from stochsynth.abstraction import Grid, InputGrid, build_abstraction
    from stochsynth.abstraction._noise import NoiseModel
    from stochsynth.abstraction.kernels import SparseKernel

    system = LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), noise_cov=[[0.25, 0.15], [0.15, 0.36]],
                                    states=Box([-5, -5], [5, 5]), inputs=Box([-1, -1], [1, 1]))
    grid, inputs = Grid(system.states, (42, 42)), InputGrid.from_box(system.inputs, 3)
    est = SparseKernel.check_size(grid, inputs, NoiseModel(system.noise_cov, 1e-12))
    base = status("VmRSS:")
    ab = build_abstraction(system, grid, inputs, kernel="exact")
    peak = status("VmHWM:")
    print(json.dumps({"base": base, "peak": peak, "estimate": est}))
""")


@pytest.mark.slow
def test_exact_estimate_is_within_a_factor_3_of_the_measured_peak():
    """Correlated 2-D noise, 42 x 42 cells, 3 x 3 inputs (the largest stored case), fresh interpreter."""
    r = _measure(_MEASURE_EXACT)
    used = r["peak"] - r["base"]
    assert used > 0
    assert used / 3 <= r["estimate"] <= 3 * used, (r["estimate"] / MB, used / MB)

"""Helpers of the tests (not fixtures): building problems, checking bounds against the closed loop."""

import json

import numpy as np
from scipy.stats import binomtest

from stochsynth.model import BoxRegion, LinearStochasticSystem, RegionSet
from stochsynth.roadmap import UniformSampler, WaypointTube
from stochsynth.roadmap._waypoints import build_roadmap
from stochsynth.synthesis import GridLayers, SynthesisProblem, synthesize

#: The package delivery's formula (paper sec. 7.2, 7.3).
PHI_PD = "!p4 U (p1 & (!(p4 | p2) U p3))"


def car_park_system():
    """The car park (paper sec. 7.1): ``x+ = 0.9 x + 0.5 u + sqrt(0.5) w`` on [-5, 5]^2, U = [-1, 1]^2."""
    return LinearStochasticSystem(0.9 * np.eye(2), 0.5 * np.eye(2), np.sqrt(0.5) * np.eye(2),
                                  states=([-5, -5], [5, 5]), inputs=([-1, -1], [1, 1]))


def car_park_regions():
    """The car park's regions: ``p1 = [3, 5] x [-1, 0]`` (park), ``p2 = [3, 5] x [0, 1]`` (avoid)."""
    return RegionSet([BoxRegion("p1", [3, -1], [5, 0]), BoxRegion("p2", [3, 0], [5, 1])])

LEVEL = 0.99


def grid_layers(abstraction, *, eps, delta, D=None, masks=None):
    """Grid layers with a given (eps, delta): D = I unless given (the tests' C is the identity)."""
    n = abstraction.system.n
    return GridLayers(abstraction, eps=eps, delta=delta, D=np.eye(n) if D is None else D, masks=masks)


def solve_grid(abstraction, dfa, regions, *, eps, delta, D=None, masks=None, horizon=None, **options):
    """``synthesize`` on grid layers with a given (eps, delta)."""
    layers = grid_layers(abstraction, eps=eps, delta=delta, D=D, masks=masks)
    problem = SynthesisProblem(abstraction.system, dfa, regions, grid=layers, horizon=horizon)
    options.setdefault("progress", False)
    return synthesize(problem, **options)


def solve_similar(abstraction, dfa, regions, similarity, *, horizon=None, roadmap=None, **options):
    """``synthesize`` on grid layers quantified by ``similarity`` (and an optional roadmap)."""
    problem = SynthesisProblem(abstraction.system, dfa, regions, grid=GridLayers(abstraction, similarity),
                               roadmap=roadmap, horizon=horizon,
                               **({"waypoint_operator": options.pop("waypoint_operator")}
                                  if "waypoint_operator" in options else {}))
    options.setdefault("progress", False)
    return synthesize(problem, **options)


def storm_pmax(abstraction, dfa, regions, directory):
    """Storm's sound ``Pmax=? [F "accept"]`` on the exported product MDP (no mass dropped) and the export.

    The caller has ``pytest.importorskip("stormpy")``-ed first (stormpy is an extra).
    """
    import stormpy
    from stormpy import environments

    from stochsynth.export import ExportLimits, export_prism

    out = export_prism(abstraction, dfa, regions, directory, flavour="storm", limits=ExportLimits(threshold=0.0))
    model = stormpy.build_model_from_explicit(str(out.tra), str(out.lab))
    prop = stormpy.parse_properties('Pmax=? [F "accept"]')[0]
    return np.array(stormpy.model_checking(model, prop, environment=environments.sound()).get_value_vector()), out


def upper_confidence(successes: int, runs: int, level: float = LEVEL) -> float:
    """Upper end of the two-sided Clopper-Pearson interval (scipy's ``binomtest``)."""
    return float(binomtest(int(successes), int(runs)).proportion_ci(confidence_level=level, method="exact").high)


def assert_bound_below_interval(out, bound, *, steps=None, level=LEVEL):
    """``bound <= `` the upper end of the ``level`` Clopper-Pearson interval of the closed loop."""
    k = out.successes if steps is None else int(round(out.rate_within(steps) * out.runs))
    hi = upper_confidence(k, out.runs, level)
    assert bound <= hi, f"bound {bound:.4f} above the {level:.0%} interval's upper end {hi:.4f} ({k}/{out.runs})"


def car_park_toml(*, name: str, x0, grid: str, simulate: str = "") -> str:
    """A small car-park case file (paper sec. 7.1) with the given ``[grid]`` and ``[simulate]`` bodies."""
    text = f"""
name = "{name}"
x0 = [{x0[0]}, {x0[1]}]
[system]
A = [[0.9, 0.0], [0.0, 0.9]]
B = [[0.5, 0.0], [0.0, 0.5]]
Bw = [[0.7071068, 0.0], [0.0, 0.7071068]]
states = {{ lower = [-5, -5], upper = [5, 5] }}
inputs = {{ lower = [-1, -1], upper = [1, 1] }}
[regions]
p1 = {{ lower = [3, -1], upper = [5, 0] }}
p2 = {{ lower = [3, 0], upper = [5, 1] }}
[spec]
formula = "!p2 U p1"
[grid]
{grid.strip()}
"""
    return text + (f"[simulate]\n{simulate.strip()}\n" if simulate else "")


# -- small waypoint models -------------------------------------------------------------------

def integrator_1d(*, upper=30.0, u_bound=10.0):
    return LinearStochasticSystem(
        [[1.0]], [[1.0]], [[0.1]], states=([0.0], [upper]), inputs=([-u_bound], [u_bound])
    )


def free_integrator_2d():
    system = LinearStochasticSystem(
        np.eye(2), np.eye(2), 0.1 * np.eye(2), states=([0, 0], [10, 10]), inputs=([-3, -3], [3, 3])
    )
    return system, RegionSet([BoxRegion("p", [8, 8], [10, 10])])


def crossing_roadmap():
    """Waypoints 5 and 25; the 2-step path between them passes z_1 = 15 inside p = [13.5, 16.5]."""
    system = integrator_1d(upper=40.0, u_bound=12.0)
    regions = RegionSet([BoxRegion("p", [13.5], [16.5]), BoxRegion("g", [23.5], [40.0])])
    roadmap = build_roadmap(system, regions, tube=WaypointTube(K=[[-0.5]], steps=2, delta_w=0.1, eps_w=1.0),
                            rng=np.random.default_rng(0),
                            sampler=UniformSampler(samples=0, extra_waypoints=[[5.0], [25.0]]))
    return regions, roadmap


# -- progress bars --------------------------------------------------------------------------------

class RecordingBar:
    """Stands in for a progress bar: the total it was made with, the units it was advanced by, and
    whether it was closed."""

    def __init__(self, total):
        self.total, self.n, self.closed = total, 0, False

    def update(self, k):
        self.n += k

    def close(self):
        self.closed = True


def record_progress_bars(monkeypatch, module) -> list:
    r"""Replace ``module.progress_bar`` by one making :class:`RecordingBar`\ s; the list of the bars made."""
    bars: list = []

    def make(total, enabled, **_):
        bars.append(RecordingBar(total))
        return bars[-1]

    monkeypatch.setattr(module, "progress_bar", make)
    return bars


def json_dicts(tree):
    """Every dict in a JSON tree."""
    if isinstance(tree, dict):
        yield tree
        for v in tree.values():
            yield from json_dicts(v)
    elif isinstance(tree, list):
        for v in tree:
            yield from json_dicts(v)


def stored_stats(path):
    """A controller file's header (a copy to edit), the solver stats inside it, and its arrays."""
    from stochsynth.controller import read_controller_file

    file, arrays = read_controller_file(path)
    header = json.loads(json.dumps(file.header))
    return header, next(v["stats"] for v in json_dicts(header) if "stats" in v), arrays


def resealed(path, header: dict, arrays: dict):
    """A controller file with these contents and a valid checksum (what a tamperer would write)."""
    from stochsynth.controller._file_format import _checksum

    header = {k: v for k, v in header.items() if k != "checksum"}
    header["checksum"] = _checksum(header, arrays)
    members = {"header": np.frombuffer(json.dumps(header, sort_keys=True).encode(), dtype=np.uint8), **arrays}
    with open(path, "wb") as fh:
        np.savez(fh, **members)
    return path

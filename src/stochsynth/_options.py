"""Option names and their one default each (used by the library and the case files)."""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

__all__ = [
    "CONVOLUTIONS",
    "Convolution",
    "DEFAULT_CONVOLUTION",
    "DEFAULT_GAIN_METHOD",
    "DEFAULT_INFEASIBLE_SWITCH",
    "DEFAULT_INTERVAL",
    "DEFAULT_LAM_GRID",
    "DEFAULT_LMI_MARGIN",
    "DEFAULT_WEIGHTING_ROUNDS",
    "DEFAULT_LQR_WEIGHTS",
    "FLAVOURS",
    "Flavour",
    "GAIN_METHODS",
    "GainMethod",
    "INFEASIBLE_SWITCHES",
    "INTERVALS",
    "InfeasibleSwitch",
    "IntervalMethod",
    "DEFAULT_EVALUATION",
    "DEFAULT_EXPORT_THRESHOLD",
    "DEFAULT_KERNEL",
    "DEFAULT_RELATION",
    "DEFAULT_MAX_ITERATIONS",
    "DEFAULT_INPUT_RESERVE",
    "DEFAULT_MAX_ROUNDS",
    "DEFAULT_SAMPLER",
    "DEFAULT_STEP_LOSS",
    "DEFAULT_SUBLATTICE",
    "DEFAULT_SWITCHING",
    "DEFAULT_WAYPOINT_OPERATOR",
    "DEFAULT_TOLERANCE",
    "DELTA0_POLICY_DISCOUNT",
    "DEFAULT_TUBE",
    "EVALUATIONS",
    "Evaluation",
    "KERNELS",
    "Kernel",
    "RELATIONS",
    "Relation",
    "START_MODES",
    "DEFAULT_START",
    "StartMode",
    "SAMPLERS",
    "SWITCHINGS",
    "Switching",
    "Sampler",
    "TUBES",
    "Tube",
    "WAYPOINT_OPERATORS",
    "WaypointOperator",
]

Kernel = Literal["tensor", "exact"]
#: ``"auto"``: the tightest relation the tool can prove (the delta = 0 reach relation with a chosen
#: gain; the paper's relation, precisions chosen, where that is refused or its margins outgrow the
#: regions); ``"lmi"``: the paper's (eps, delta) relations of Lemma A.1; ``"reach"``: delta = 0.
Relation = Literal["auto", "lmi", "reach"]
#: Where a case's bound at x0 comes from: x0's grid cell, or an exact first step from x0
#: (:func:`stochsynth.synthesis.point_start`; reach relation only).
StartMode = Literal["cell", "point"]
Sampler = Literal["uniform", "goal"]
Tube = Literal["appendix_b", "covariance"]
Switching = Literal["optimal", "surrogate"]
WaypointOperator = Literal["multiplicative", "subtractive"]
#: How the stationary policy of an unbounded problem is evaluated: sweeps from a certified warm
#: start (an accelerated discounted fixed point, checked to lie below its image) or from 0.
Evaluation = Literal["accelerated", "sweeps"]

KERNELS: tuple[str, ...] = get_args(Kernel)
RELATIONS: tuple[str, ...] = get_args(Relation)
START_MODES: tuple[str, ...] = get_args(StartMode)
SWITCHINGS: tuple[str, ...] = get_args(Switching)
WAYPOINT_OPERATORS: tuple[str, ...] = get_args(WaypointOperator)
SAMPLERS: tuple[str, ...] = get_args(Sampler)
TUBES: tuple[str, ...] = get_args(Tube)
EVALUATIONS: tuple[str, ...] = get_args(Evaluation)
#: How the tensor kernel blurs: chosen by size, separable 1-D products, or FFT.
Convolution = Literal["auto", "separable", "fft"]
CONVOLUTIONS: tuple[str, ...] = get_args(Convolution)
#: The file formats of an export (each exporter has its own default: PRISM's or Storm's).
Flavour = Literal["prism", "storm"]
FLAVOURS: tuple[str, ...] = get_args(Flavour)
#: A switch i -> j whose LMIs are infeasible: an error, or keep one layer (no switch).
InfeasibleSwitch = Literal["raise", "one"]
INFEASIBLE_SWITCHES: tuple[str, ...] = get_args(InfeasibleSwitch)
#: How interface_gain chooses K: the LMI of Lemma A.1 or an LQR sweep.
GainMethod = Literal["lmi", "lqr"]
GAIN_METHODS: tuple[str, ...] = get_args(GainMethod)
#: Confidence intervals of a Monte-Carlo rate.
IntervalMethod = Literal["clopper-pearson", "wilson"]
INTERVALS: tuple[str, ...] = get_args(IntervalMethod)

DEFAULT_KERNEL: Kernel = "tensor"
DEFAULT_CONVOLUTION: Convolution = "auto"
DEFAULT_INFEASIBLE_SWITCH: InfeasibleSwitch = "raise"
DEFAULT_GAIN_METHOD: GainMethod = "lmi"
#: Input weights ``R = rho I`` of the LQR gains interface_gain tries (``method="lqr"``, state weight ``Q = D``).
DEFAULT_LQR_WEIGHTS: tuple[float, ...] = tuple(float(x) for x in np.logspace(-2, 3, 11))
#: Margin of the LMIs of Lemma A.1 in the solver (whitened, eps-normalised form).
DEFAULT_LMI_MARGIN: float = 1e-7
#: Fractions ``t`` of ``alpha_ij^2`` the weighting search tries for the multipliers ``lambda_ij = t alpha_ij^2``.
DEFAULT_LAM_GRID: tuple[float, ...] = (0.1, 0.3, 0.5, 0.7, 0.9)
#: Rounds of the weighting search (D for fixed multipliers, multipliers for fixed D).
DEFAULT_WEIGHTING_ROUNDS = 3
DEFAULT_INTERVAL: IntervalMethod = "clopper-pearson"
DEFAULT_RELATION: Relation = "auto"
DEFAULT_START: StartMode = "cell"
#: Sub-lattice refinement of the tensor kernel (1 = the paper's kernel).
DEFAULT_SUBLATTICE = 1
DEFAULT_SWITCHING: Switching = "optimal"
DEFAULT_WAYPOINT_OPERATOR: WaypointOperator = "multiplicative"
DEFAULT_TUBE: Tube = "appendix_b"
DEFAULT_SAMPLER: Sampler = "uniform"
DEFAULT_MAX_ROUNDS: int = 10
#: Share of each input's half range a waypoint gain chosen by the tool leaves to the nominal inputs.
DEFAULT_INPUT_RESERVE: float = 0.3
DEFAULT_TOLERANCE: float = 1e-6
#: Discount of the value iteration that *chooses* the stationary policy of an unbounded problem
#: whose grid layer pays no delta (a reach relation): nothing else in its operator prefers an
#: early success, and the undiscounted greedy policy may wander for thousands of steps.  The bound
#: is always the policy's undiscounted evaluation (docs/theory/synthesis.md).
DELTA0_POLICY_DISCOUNT: float = 0.99999
DEFAULT_MAX_ITERATIONS: int = 1000
DEFAULT_EVALUATION: Evaluation = "accelerated"
#: Interpolation loss per step of the robust abstraction of a nonlinear system: the mean
#: lattice is made fine enough that one step takes at most this off every value.
DEFAULT_STEP_LOSS: float = 1e-4
#: Transition probabilities an export does not write (at or below this; their mass goes to the sink).
DEFAULT_EXPORT_THRESHOLD: float = 1e-15

"""Explicit-format export of the product of a grid abstraction with a DFA (PRISM and Storm).

The product MDP
---------------
* States: ``(cell, q)`` for every cell and DFA state, numbered ``s = cell * n_q + qi``
  (``qi`` the index of ``q`` in ``dfa.states``), plus one sink ``s = N * n_q``.
* Choices: one per input, choice ``u`` is input ``u`` of the :class:`InputGrid` (the sink has
  the single choice 0, a self-loop: it is absorbing).
* Transitions: from ``(cell, q)`` under ``u`` to ``(cell', tau(q, L(centre(cell'))))`` with
  probability ``P(cell' | cell, u)``; the DFA reads the label of the successor's centre
  (``q_{t+1} = tau(q_t, L(y_{t+1}))``).  The rest of the row goes to the sink: mass that
  leaves the grid, mass dropped by kernel truncation, and entries ``<= threshold``
  (:class:`ExportLimits`) dropped by the export.  Accepting product states keep
  their transitions (``Pmax=? [F "accept"]`` is unaffected).
* Labels: ``init`` on the initial states (by default every ``(cell, tau(q0, L(centre(cell))))``,
  the convention ``qbar0 = tau(q0, L(y_0))``), ``accept`` on ``(cell, q)`` with ``q`` accepting.
* State file ``model.sta``: variables ``(c0,...,c{d-1},q)``, the cell's multi-index and ``qi``;
  the sink has every ``c`` and ``q`` equal to ``-1``.

Probabilities are written with 18 significant digits rounded down (the written decimal is at
most the float and reads back as the same float); the sink's remainder is rounded down so
that no row sums above 1.  Files are streamed a chunk of cells at a time.

Flavours
--------
``"prism"``: ``model.tra`` starts with ``states choices transitions`` then ``s c s' p`` lines;
``model.lab`` is PRISM's ``0="init" 1="accept"`` header and ``s: i j`` lines
(``prism -importtrans model.tra -importlabels model.lab -importstates model.sta -mdp``).
``"storm"``: ``model.tra`` starts with the model hint line ``mdp`` and has no counts line;
``model.lab`` is Storm's ``#DECLARATION ... #END`` block then ``s label ...`` lines
(``stormpy.build_model_from_explicit("model.tra", "model.lab")``).

:func:`export_imdp` writes the interval MDP whose intervals hold for every state of a cell
(Storm's DRN ``double-interval`` format, or IntervalMDP.jl's PRISM files).  Format, rounding
and what the intervals bound: ``docs/theory/export.md``.
"""

from __future__ import annotations

from ._export import FLAVOURS, PrismExport, export_prism
from ._imdp import IMDP_FLAVOURS, ImdpExport, TransitionIntervals, export_imdp, transition_intervals
from ._limits import ExportLimits, check_limits, parse_size
from ._product import cell_letters

__all__ = [
    "export_prism",
    "PrismExport",
    "FLAVOURS",
    "ExportLimits",
    "check_limits",
    "cell_letters",
    "parse_size",
    "export_imdp",
    "ImdpExport",
    "IMDP_FLAVOURS",
    "transition_intervals",
    "TransitionIntervals",
]

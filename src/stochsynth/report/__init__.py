"""stochsynth.report: publication-quality figures (PNG) of synthesis results, roadmaps and simulations.

Every ``plot_*`` function takes the data and returns a :class:`matplotlib.figure.Figure` built
with the object-oriented API on the Agg canvas: no ``pyplot`` state is created, so figures are
freed with their last reference and never leak into an interactive session.
:func:`save_all` writes the figures as PNG files.

Conventions of the figures (section 7 of the paper):

* state axes are labelled ``x1``, ``x2`` (1-based as in the paper); layers are shown 1-based
  (``layer 1`` is ``values[0]``) while the ``layer`` arguments are 0-based indices;
* probabilities use one colour scale ``0..1`` with a colour bar;
* regions are drawn as outlined rectangles / polygons with their atom names.  Regions live in
  the output space ``y = C x``; on state-space maps they are drawn in state coordinates as
  ``{x : H C x <= h}`` when ``C`` is square (otherwise they are left out);
* 2-D maps have an equal aspect ratio.
"""

from ._figure import draw_regions
from ._save import save_all
from ._trajectories import plot_trajectories
from ._values import plot_switching, plot_values
from ._waypoints import plot_waypoints

__all__ = [
    "draw_regions",
    "plot_values",
    "plot_switching",
    "plot_waypoints",
    "plot_trajectories",
    "save_all",
]

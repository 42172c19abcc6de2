"""Figure defaults shared by the library's pyplot figures (S_W projections, the region of attraction).

``subplots`` is ``matplotlib.pyplot.subplots`` with the constrained layout, which sizes the margins to
the labels, so that no axis label is clipped and no tick label overlaps another at the figure's own
size (tests/test_figures_layout.py checks every figure). SINGLE_PANEL is the size of a one-panel figure.
Importing this module does not load matplotlib.
"""

from __future__ import annotations

SINGLE_PANEL = (6.4, 5.6)  # inches
# The file formats the figures are written in (matplotlib's savefig formats).
FIGURE_FORMATS = ("png", "pdf", "svg")


def subplots(*args, figsize=SINGLE_PANEL, **kwargs):
    """``plt.subplots(*args, figsize=figsize, layout="constrained", **kwargs)``: (Figure, Axes)."""
    import matplotlib.pyplot as plt

    kwargs.setdefault("layout", "constrained")
    return plt.subplots(*args, figsize=figsize, **kwargs)

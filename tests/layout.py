"""Readability of a matplotlib Figure at its own size: no text clipped by the figure's edge, no two texts overlapping.

Text boxes are matplotlib's own window extents after a draw (``Text.get_window_extent``), compared with
the figure's bounding box in display pixels. Tick labels count only for ticks inside the axis's view
interval (the ones drawn); hidden labels (shared axes) and empty strings do not count.
"""

import itertools

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Text

# Two boxes may touch: overlaps of less than this many pixels (antialiasing) are not counted.
SLACK_PX = 0.5


def _tick_labels(ax, axis):
    """The labels of the ticks inside the Axes (in display pixels), which are the ones drawn."""
    box = ax.bbox
    x0, y0 = ax.get_xlim()[0], ax.get_ylim()[0]
    for tick in axis.get_major_ticks():
        if axis is ax.xaxis:
            at, low, high = ax.transData.transform((tick.get_loc(), y0))[0], box.x0, box.x1
        else:
            at, low, high = ax.transData.transform((x0, tick.get_loc()))[1], box.y0, box.y1
        if low - SLACK_PX <= at <= high + SLACK_PX:
            yield from (label for label in (tick.label1, tick.label2) if label.get_visible())


def drawn_texts(fig) -> list[Text]:
    """Every visible non-empty Text the figure draws: tick labels (in view), axis labels, titles, legends, notes."""
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    ticks = {id(t) for ax in fig.axes for axis in (ax.xaxis, ax.yaxis) for t in axis.get_major_ticks()
             for t in (t.label1, t.label2)}
    keep = [t for ax in fig.axes if ax.get_visible() for axis in (ax.xaxis, ax.yaxis) for t in _tick_labels(ax, axis)]
    for text in fig.findobj(Text):
        if id(text) in ticks or not text.get_visible() or not text.get_text().strip():
            continue
        keep.append(text)
    return [t for t in keep if t.get_text().strip()]


def layout_problems(fig) -> list[str]:
    """Texts outside the figure, and pairs of texts that overlap, as readable lines (empty: readable)."""
    texts = drawn_texts(fig)
    renderer = fig.canvas.get_renderer()
    frame = fig.bbox
    boxes = [(t, t.get_window_extent(renderer)) for t in texts]
    problems = []
    for text, box in boxes:
        if (box.x0 < frame.x0 - SLACK_PX or box.y0 < frame.y0 - SLACK_PX or box.x1 > frame.x1 + SLACK_PX
                or box.y1 > frame.y1 + SLACK_PX):
            problems.append(f"clipped: {text.get_text()!r} at {box.bounds} outside {frame.bounds}")
    for (a, box_a), (b, box_b) in itertools.combinations(boxes, 2):
        w = min(box_a.x1, box_b.x1) - max(box_a.x0, box_b.x0)
        h = min(box_a.y1, box_b.y1) - max(box_a.y0, box_b.y0)
        if w > SLACK_PX and h > SLACK_PX:
            problems.append(f"overlap: {a.get_text()!r} and {b.get_text()!r} ({w:.1f} x {h:.1f} px)")
    return problems

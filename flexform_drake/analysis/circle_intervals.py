"""Intervals on the circle of an angle (rad): merged, clustered across the seam, and the gaps between them.

The sweeps of ``pose_sweep`` cut the circle of theta (or phi) at enclosures [lo, hi] of critical values; these
helpers move such enclosures onto [-pi, pi), merge the overlapping ones (a cluster may hold several critical
values), and list the open gaps between clusters, over which the sweep's answer is constant.
"""

from __future__ import annotations

import math

TWO_PI = 2 * math.pi
SHIFT_PAD = 1e-14  # rad: covers the rounding of a shift by the float 2 pi


def shift_into(lo, hi, domains):
    """(lo, hi) moved by a multiple of 2 pi onto one of ``domains`` (None: the whole circle), or None."""
    if domains is None:
        return lo, hi
    for a, b in domains:
        for k in (0, -1, 1):
            pad = 0.0 if k == 0 else SHIFT_PAD
            if lo + k * TWO_PI - pad <= b and hi + k * TWO_PI + pad >= a:
                return lo + k * TWO_PI - pad, hi + k * TWO_PI + pad
    return None


def on_circle(intervals):
    """(lo, hi) intervals moved into [-pi, pi) by their midpoints, sorted."""
    out = []
    for lo, hi in intervals:
        shift = TWO_PI * math.floor((0.5 * (lo + hi) + math.pi) / TWO_PI)
        out.append((lo - shift, hi - shift))
    return sorted(out)


def merge(intervals) -> list:
    """Sorted (lo, hi) intervals with the overlapping ones merged."""
    out = []
    for lo, hi in sorted(intervals):
        if out and lo <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], hi))
        else:
            out.append((lo, hi))
    return out


def clusters(intervals):
    """Critical enclosures on the circle, overlapping ones merged into one (lo, hi): a cluster may hold
    several critical values (e.g. two crossings at the same theta); the open gaps between clusters hold none."""
    out = merge(on_circle(intervals))
    if len(out) > 1 and out[-1][1] >= out[0][0] + TWO_PI:  # the last one wraps onto the first
        first = out.pop(0)
        out[-1] = (out[-1][0], max(out[-1][1], first[1] + TWO_PI))
    return out


def gaps(critical):
    """The open intervals between consecutive critical clusters on the circle, as
    ((lo enclosure), (hi enclosure), interior value)."""
    pts = clusters(critical)
    if not pts:
        return [((-math.pi, -math.pi), (math.pi, math.pi), 0.0)]
    gaps = []
    for k, a in enumerate(pts):
        b = pts[(k + 1) % len(pts)]
        if k + 1 == len(pts):
            b = (b[0] + TWO_PI, b[1] + TWO_PI)
        if b[0] - a[1] <= 0:
            continue  # one cluster covering the whole circle: no gap
        gaps.append((a, b, 0.5 * (a[1] + b[0])))
    return gaps


def gaps_within(critical, domains):
    """The open intervals between the critical clusters inside each theta-interval of ``domains`` (whose ends
    bound S_W: outside them it is proved empty), as in ``gaps``."""
    out = []
    for a, b in domains:
        ends = [(a, a)] + merge(c for c in critical if c[1] >= a and c[0] <= b) + [(b, b)]
        for left, right in zip(ends, ends[1:]):
            if right[0] > left[1]:
                out.append((left, right, 0.5 * (left[1] + right[0])))
    return out


__all__ = ["SHIFT_PAD", "TWO_PI", "clusters", "gaps", "gaps_within", "merge", "on_circle", "shift_into"]

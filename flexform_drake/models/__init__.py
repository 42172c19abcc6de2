"""Model files shipped with flexform_drake (package data).

``PAPER_ARM``: the planar two-link arm with joint springs of Section 4 of Peng, Jayawardhana and
Xin, "Distributed end-effector formation control for mixed fully- and under-actuated manipulators
with flexible joints", as SDFormat (``Manipulator.from_sdformat(PAPER_ARM, kind)``).
"""

from pathlib import Path

PAPER_ARM = Path(__file__).resolve().parent / "two_link_flexible.sdf"

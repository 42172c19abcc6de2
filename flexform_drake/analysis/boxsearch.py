"""Interval branch-and-bound over a box of active joint angles, with Krawczyk and rank tests.

The search takes the S_W equations e(q^a) = 0 (eqs. (32)-(36)) as interval functions (the residual e
and its symbolic Jacobian de/dq^a, ``certify.IntervalEquations``) and splits the box until every piece is

- **excluded**: some e_k is provably non-zero on the box (natural interval extension, or the
  mean-value form e(c) + J(X)(X - c)), or the Krawczyk operator maps the box outside itself;
- a **root box** (m >= k equations for k unknowns): K(X) = c - Y e(c) + (I - Y J(X))(X - c) lies in
  the interior of X, with Y = pinv(J(c)). Then Y e has exactly one zero in X; for m = k that zero is
  the unique zero of e in X (existence and uniqueness); for m > k e has *at most one* zero in X,
  and the box is excluded if e is provably non-zero on a tight enclosure of the zero of Y e
  (obtained by iterating X <- K(X) ∩ X; otherwise it stays unresolved: existence of a solution of an
  over-determined system cannot be shown in floating point);
- a **regular box** (m < k): J(X) Z is provably invertible for Z = pinv(J(c)) (|| I - J(X) Z || < 1),
  so J has full row rank m on X and e = 0 is, inside X, a smooth manifold of dimension k - m;
- **unresolved**: narrower than ``min_width`` and none of the above (a singular root, a singular
  point of a curve, or a zero set the tests cannot separate), or left when the budget ran out.

Boxes are stored as float bounds (lo, hi) and turned into arb balls for each test, so that every
conclusion holds for the exact real equations (with the doubles of the expressions taken exactly).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from flexform_drake.analysis.intervals import ball, lower, matrix_norm_upper, to_arb_matrix, upper

INFLATE = 0.05  # Krawczyk runs on X widened by this fraction of its width: roots on a face are caught
CONTRACT = 0.8  # a Krawczyk contraction to below this fraction of the widest side is kept instead of a bisection
TIGHTEN_STEPS = 60
DOMAIN = math.pi + 1e-3  # > pi for sure: [-DOMAIN, DOMAIN] covers the torus


@dataclasses.dataclass
class Budget:
    """Stop after ``seconds`` of process CPU time (``time.process_time``) or ``max_boxes`` processed boxes."""

    seconds: float
    max_boxes: int


@dataclasses.dataclass
class RootBox:
    """A box with exactly one zero of Y e (``exists``: it is a zero of e, m = k).

    box: (k, 2) the uniqueness box [lo, hi]; enclosure: (k, 2) a tight box holding the zero.
    """

    box: np.ndarray
    enclosure: np.ndarray
    exists: bool


@dataclasses.dataclass
class SearchResult:
    roots: list
    unresolved: list  # (lo, hi, reason)
    explored: int = 0
    excluded: int = 0
    regular: int = 0
    exhausted: bool = False  # the budget ran out before every box was decided
    seconds: float = 0.0


class System:
    """e and de/dq on a subset ``free`` of the n variables q, the others fixed at ``fixed`` (floats).

    ``equations`` has ``residual_at(q)`` (m arb balls) and ``jacobian_at(q)`` (m x n, flat) for a list
    of n arb balls, and ``num_equations`` (``certify.IntervalEquations``)."""

    def __init__(self, equations, num_variables: int, free=None, fixed=None):
        self.equations = equations
        self.n = num_variables
        self.free = tuple(range(num_variables)) if free is None else tuple(free)
        self.fixed = dict(fixed or {})
        self.m = equations.num_equations
        self.k = len(self.free)
        self._cols = [c for c in self.free]

    def _inputs(self, values) -> list:
        full = [None] * self.n
        for i, v in self.fixed.items():
            full[i] = ball(v, v)
        for j, v in zip(self.free, values):
            full[j] = v
        return full

    def residual(self, X) -> list:
        return self.equations.residual_at(self._inputs(X))

    def jacobian(self, X):
        """de/dq on the free variables, an m x k arb_mat."""
        flat = self.equations.jacobian_at(self._inputs(X))
        return to_arb_matrix([flat[r * self.n + c] for r in range(self.m) for c in self._cols], self.m, self.k)


def _balls(lo, hi) -> list:
    return [ball(a, b) for a, b in zip(lo, hi)]


def _excludes_zero(values) -> bool:
    return any(v.is_finite() and not v.contains(0) for v in values)


def _mid_matrix(M) -> np.ndarray:
    return np.array([[float(M[r, c].mid()) for c in range(M.ncols())] for r in range(M.nrows())])


def _pinv(A: np.ndarray) -> np.ndarray | None:
    """The Moore-Penrose inverse of a full-rank A (any approximation would do: it only preconditions)."""
    if not np.all(np.isfinite(A)):
        return None
    try:
        m, k = A.shape
        if m == k:
            Y = np.linalg.inv(A)
        elif m > k:
            Y = np.linalg.solve(A.T @ A, A.T)
        else:
            Y = np.linalg.solve(A @ A.T, A).T
    except np.linalg.LinAlgError:
        return None
    return Y if np.all(np.isfinite(Y)) else None


def linearization(system: System, lo, hi):
    """(J(X), e(c), c) on the box X = [lo, hi], c its float midpoint."""
    c = 0.5 * (lo + hi)
    return system.jacobian(_balls(lo, hi)), system.residual([ball(v, v) for v in c]), c


def krawczyk(system: System, lo, hi, lin=None) -> list | None:
    """K(X) = c - Y e(c) + (I - Y J(X))(X - c), Y = pinv(mid J(X)), as arb balls; None when J(X) is not
    finite. Every zero of e in X lies in K(X) (for any Y)."""
    JX, Fc, c = lin if lin is not None else linearization(system, lo, hi)
    Y = _pinv(_mid_matrix(JX))
    if Y is None:
        return None
    Ya = to_arb_matrix([float(v) for v in Y.flat], system.k, system.m)
    YF = Ya * to_arb_matrix(Fc, system.m, 1)
    R = to_arb_matrix([1.0 if r == s else 0.0 for r in range(system.k) for s in range(system.k)], system.k,
                      system.k) - Ya * JX
    K = R * _offsets(lo, hi, c, system.k)
    return [ball(c[i], c[i]) - YF[i, 0] + K[i, 0] for i in range(system.k)]


def _offsets(lo, hi, c, k):
    """X - c as a k x 1 arb_mat."""
    return to_arb_matrix([ball(a, b) - ball(m, m) for a, b, m in zip(lo, hi, c)], k, 1)


def full_rank(system: System, JX) -> bool:
    """True when every matrix in J(X) (m x k, m < k) provably has rank m."""
    Z = _pinv(_mid_matrix(JX))
    if Z is None:
        return False
    M = JX * to_arb_matrix([float(v) for v in Z.flat], system.k, system.m)
    eye = to_arb_matrix([1.0 if r == s else 0.0 for r in range(system.m) for s in range(system.m)], system.m, system.m)
    return matrix_norm_upper(eye - M) < 1.0


def _inflate(lo, hi):
    pad = INFLATE * (hi - lo) + 1e-12 * (1.0 + np.abs(lo) + np.abs(hi))
    return lo - pad, hi + pad


def tighten(system: System, lo, hi) -> np.ndarray:
    """A tight (k, 2) enclosure of the zero of a root box, by iterating X <- K(X) ∩ X; where that stalls (a
    box too wide for the Krawczyk operator to contract) X is halved, keeping the half the other is excluded
    from (``_halve``), or, when neither half can be excluded, replaced by a small box around a Newton point
    in which Krawczyk proves the zero (``_around_newton_point``: inside X, so it is X's one zero)."""
    for _ in range(TIGHTEN_STEPS):
        K = krawczyk(system, lo, hi)
        if K is None:
            break
        new_lo = np.maximum(lo, [lower(v) for v in K])
        new_hi = np.minimum(hi, [upper(v) for v in K])
        if np.any(new_lo > new_hi):
            break  # cannot happen for a box holding a zero (K(X) holds it): keep X
        if np.max(new_hi - new_lo) >= 0.9 * np.max(hi - lo):
            lo, hi = new_lo, new_hi
            smaller = _halve(system, lo, hi) or _around_newton_point(system, lo, hi)
            if smaller is None:
                break
            lo, hi = smaller
            continue
        lo, hi = new_lo, new_hi
    return np.column_stack([lo, hi])


NEWTON_STEPS = 8
NEWTON_RADII = (1e-12, 1e-10, 1e-8, 1e-6)  # relative half-widths tried around the Newton point


def _around_newton_point(system: System, lo, hi):
    """For a square system (m = k), a box [x - r, x + r] inside [lo, hi] around a float Newton point x
    (x <- x - J(x)^-1 e(x) from the midpoint) on which K lies inside the box's interior: it holds a zero
    of e (Krawczyk), so the one zero of [lo, hi]. None when m > k (a zero of e in [lo, hi] need not be in
    such a box), when Newton leaves the box, or when no radius of NEWTON_RADII is proved."""
    if system.m != system.k:
        return None
    x = 0.5 * (lo + hi)
    for _ in range(NEWTON_STEPS):
        J, F, _ = linearization(system, x, x)
        Y = _pinv(_mid_matrix(J))
        if Y is None:
            return None
        x = x - Y @ np.array([0.5 * (lower(f) + upper(f)) for f in F])
        if not np.all((lo <= x) & (x <= hi)):
            return None
    scale = np.maximum(np.abs(x), 1.0)
    for radius in NEWTON_RADII:
        a, b = x - radius * scale, x + radius * scale
        if np.any(a < lo) or np.any(b > hi):
            return None
        K = krawczyk(system, a, b)
        if K is not None and all(lower(v) > p and upper(v) < q for v, p, q in zip(K, a, b)):
            return a, b
    return None


def _halve(system: System, lo, hi):
    """The half of [lo, hi] (split across its widest side) that holds the zero: for one unknown the half whose
    ends give e opposite signs (K(X) inside X makes e strictly monotone on X, so the one zero is where the
    sign changes); otherwise the half left when the other is provably free of zeros (natural extension or
    Krawczyk). None when it cannot be told."""
    j = int(np.argmax(hi - lo))
    mid = 0.5 * (lo[j] + hi[j])
    left_hi, right_lo = hi.copy(), lo.copy()
    left_hi[j], right_lo[j] = mid, mid
    halves = [(lo, left_hi), (right_lo, hi)]
    if system.k == 1 and system.m == 1:
        f_lo, f_mid, f_hi = (system.residual([ball(v, v)])[0] for v in (lo[0], mid, hi[0]))
        for (a, b), (fa, fb) in zip(halves, ((f_lo, f_mid), (f_mid, f_hi))):
            if (fa < 0 and fb > 0) or (fa > 0 and fb < 0):
                return a, b
        return None
    alive = [h for h in halves if not _free_of_zeros(system, *h)]
    return alive[0] if len(alive) == 1 else None


def _free_of_zeros(system: System, lo, hi) -> bool:
    if _excludes_zero(system.residual(_balls(lo, hi))):
        return True
    K = krawczyk(system, lo, hi)
    return K is not None and any(lower(v) > b or upper(v) < a for v, a, b in zip(K, lo, hi))


def _split_direction(width, JX) -> int:
    """The side to bisect: largest smear max_i |J_ij| w_j (the side that moves e most), else the widest;
    a side already narrower than a millionth of the widest is never chosen."""
    if JX is None:
        return int(np.argmax(width))
    smear = np.array([max(upper(JX[r, c].abs_upper()) for r in range(JX.nrows())) for c in range(JX.ncols())]) * width
    smear[width < 1e-6 * np.max(width)] = -1.0
    return int(np.argmax(smear))


def _all_finite(M) -> bool:
    return all(M[r, c].is_finite() for r in range(M.nrows()) for c in range(M.ncols()))


def _krawczyk_step(system, lo, hi, ilo, ihi, lin, out):
    """(decided, contracted box or None) for the Krawczyk test on the inflated box [ilo, ihi]."""
    K = krawczyk(system, ilo, ihi, lin)
    if K is None:
        return False, None
    klo, khi = np.array([lower(v) for v in K]), np.array([upper(v) for v in K])
    if np.any(klo > ihi) or np.any(khi < ilo):  # no zero of Y e, hence none of e
        out.excluded += 1
        return True, None
    if np.all(klo > ilo) and np.all(khi < ihi):
        if system.m == system.k:
            out.roots.append(RootBox(np.column_stack([ilo, ihi]), tighten(system, ilo, ihi), True))
        elif _excludes_zero(system.residual(_balls(*tighten(system, ilo, ihi).T))):
            out.excluded += 1  # the one zero of Y e in X (tightly enclosed) is not a zero of e
        else:
            out.unresolved.append((lo, hi, "at most one solution (over-determined)"))
        return True, None
    new_lo, new_hi = np.maximum(lo, klo), np.minimum(hi, khi)
    if np.any(new_lo > new_hi):
        out.excluded += 1
        return True, None
    if np.max(new_hi - new_lo) < CONTRACT * np.max(hi - lo):
        return False, (new_lo, new_hi)
    return False, None


def search(system: System, lo, hi, budget: Budget, *, min_width: float, mode: str,
           stop_at_root: bool = False, start=None) -> SearchResult:
    """Branch and bound over [lo, hi]; ``mode`` is "roots" (m >= k) or "rank" (m < k).

    ``stop_at_root``: return as soon as one root box is certified (the boxes not yet searched are
    returned as unresolved, reason "not searched"). ``start``: the boxes (lo, hi) to search instead of
    [lo, hi] (a cover of the zeros of interest), the first one searched first."""
    t0 = time.process_time()
    out = SearchResult(roots=[], unresolved=[])
    boxes = [(lo, hi)] if start is None else start
    stack = [(np.asarray(a, dtype=float), np.asarray(b, dtype=float)) for a, b in reversed(boxes)]
    while stack:
        if out.explored >= budget.max_boxes or time.process_time() - t0 > budget.seconds:
            out.exhausted = True
            out.unresolved.extend((a, b, "budget") for a, b in stack)
            break
        lo, hi = stack.pop()
        out.explored += 1
        X = _balls(lo, hi)
        if _excludes_zero(system.residual(X)):  # natural interval extension
            out.excluded += 1
            continue
        ilo, ihi = _inflate(lo, hi)
        JX, Fc, c = lin = linearization(system, ilo, ihi)
        if _all_finite(JX):
            mv = JX * _offsets(ilo, ihi, c, system.k)
            if _excludes_zero([Fc[r] + mv[r, 0] for r in range(system.m)]):  # mean-value form
                out.excluded += 1
                continue
            if mode == "rank":
                if full_rank(system, JX):
                    out.regular += 1
                    continue
            else:
                decided, contracted = _krawczyk_step(system, lo, hi, ilo, ihi, lin, out)
                if decided and stop_at_root and out.roots:
                    out.unresolved.extend((a, b, "not searched") for a, b in stack)
                    break
                if decided:
                    continue
                if contracted is not None:
                    stack.append(contracted)
                    continue
        width = hi - lo
        j = _split_direction(width, JX if _all_finite(JX) else None)
        if width[j] < min_width:
            out.unresolved.append((lo, hi, "minimum width (singular or unseparated)"))
            continue
        mid = 0.5 * (lo[j] + hi[j])
        left_hi, right_lo = hi.copy(), lo.copy()
        left_hi[j], right_lo[j] = mid, mid
        stack.append((right_lo, hi))
        stack.append((lo, left_hi))
    out.seconds = time.process_time() - t0
    return out


def same_root_on_torus(a: RootBox, b: RootBox) -> bool | None:
    """True when b's zero provably is a's zero (mod 2 pi in each angle: e is 2 pi-periodic in each),
    False when provably another, None when neither can be shown."""
    contained_all, some_apart = True, False
    for (alo, ahi), (aelo, aehi), (elo, ehi) in zip(a.box, a.enclosure, b.enclosure):
        contained = overlaps = False
        for shift in (-2 * math.pi, 0.0, 2 * math.pi):
            pad = 1e-12 * (1 + abs(elo) + abs(ehi))  # the float shift by 2 pi is not exact
            slo, shi = elo + shift - pad, ehi + shift + pad
            contained = contained or (slo > alo and shi < ahi)
            overlaps = overlaps or not (shi < aelo or slo > aehi)
        contained_all = contained_all and contained
        some_apart = some_apart or not overlaps
    if contained_all:
        return True
    return False if some_apart else None


def merge_roots(roots: list[RootBox]) -> tuple[list[RootBox], list]:
    """Distinct roots (torus seam and shared faces merged); roots that can be neither merged nor
    separated come back as unresolved boxes."""
    kept: list[RootBox] = []
    ambiguous = []
    for r in roots:
        verdicts = [same_root_on_torus(k, r) for k in kept] + [same_root_on_torus(r, k) for k in kept]
        if any(v is True for v in verdicts):
            continue
        if any(v is None for v in verdicts[:len(kept)]):
            ambiguous.append(((r.box[:, 0], r.box[:, 1]), "a root that cannot be told apart from another"))
            continue
        kept.append(r)
    return kept, ambiguous

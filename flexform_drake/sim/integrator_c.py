"""The C text of the discrete twin's period step: an embedded Dormand–Prince 5(4) integrator over
``flexform_eval`` with the Lyapunov monitor's checks at every accepted step.

``flexform_advance(params, t0, t1)`` (the buffers x, e, memory, work, dense in ``params``)
integrates ẋ = f(x, e) from t0 to t1 with ``e`` held and writes x(t1) in place of x(t0), with the
error control of Dormand and Prince's pair (max norm of the local error weighted by
atol + rtol max(|x|, |x_new|), safety 0.9, step factors in [0.2, 10], no growth right after a
rejection; first step by Hairer, Nørsett and Wanner's rule) and
steps of at most ``max_step``. Two modes:

- clip (``free`` 0, needed when e changes at the period boundaries): x is the integrator's state;
  steps are cut to end at t1.
- free running (``free`` 1, no external input): the integrator keeps its own state in ``dense``
  (``dense_size(n)`` doubles of scratch: x_s at ``memory["t_step"]``, f(x_s), the last step's dense
  output, and what it wrote, so that it carries on only from where it left off); a step that
  would pass t1 is cut to end there when that keeps at least half of it, else it goes on and x(t1)
  is read from its dense output (DOPRI5's continuous extension, order 4), so periods much shorter
  than the steps cost no extra steps; steps are always cut to end at ``t_end``.

After every accepted step (and once at the first state) it runs
the checks of ``systems/monitor.py`` on ``flexform_energy_rate`` (U of eq. (29), U̇ = ∂U/∂x · ẋ,
U̇_ideal of eq. (31), the scale of the cancelled terms, the friction power):

- divergence: a non-finite state, U or U̇, a joint speed above the speed bound, U above the
  divergence bound — ends the integration at once;
- identity: |U̇ - U̇_ideal| against the tolerance identity_rtol x scale (worst value, its time, count);
- integrated: the rise of U over its running minimum against drift_factor x the largest energy-
  balance error |U + Σ W_i + W_f - U(0) - Σ W_i(0)| so far plus a few ulps of U(0), or a fixed
  tolerance; W_f the friction work by the trapezoid rule over the accepted steps.

With ``enforce`` a failed identity or integrated check also ends it. The thresholds come from the
caller (the monitor's constants); everything the checks remember lives in ``memory`` (the layout
``MEMORY``, a part of the twin's discrete state), so a period's result depends on its inputs only.
``work`` is scratch (``work_size(n, ne)`` doubles); it also keeps f(x) of the last state reached,
reused as the first stage of the next period when x and e are those of that state (FSAL).

``flexform_advance_periods(params, k0, h, count, block)`` runs ``count`` periods [t_k, t_k + h],
t_k = (k0 + i) h, i = 0 .. count - 1, one ``flexform_advance`` each, and writes x(t_k + h) of each
into row i of ``block`` (count x n): one call for many periods, with the record of every period
boundary. It returns the first code other than ADVANCED (the rows from that period on are not
written).

Return codes: ADVANCED (reached t1), STOPPED (a check ended it; ``memory`` says which, when, by how
much), STEP_UNDERFLOW (the step size fell below 1e-14 of t: the error control cannot proceed).
"""

from __future__ import annotations

# Added to the toolchain's flags for this source: its loops over the state vector vectorise (the
# same text for every diagram, so its compile time does not grow with the team). The results are
# the same to the bit: no contraction (-ffp-contract=off) and no reassociation (no -ffast-math).
CFLAGS = ("-O3",)

# The checks' memory, in order: one double each (counts as doubles too).
MEMORY = (
    "h",  # the next step size proposed (0: none yet)
    # Free running: started (1 once the integrator's own state is set), the time it has reached and the
    # start of its last step.
    "started", "t_step", "t_previous",
    "checks", "steps", "evaluations", "rejected",
    "U_initial", "B_initial", "U_last", "U_min", "max_rise", "max_rise_time", "max_drift",
    "friction_work", "last_power", "last_time",
    "max_identity_error", "max_identity_ratio",
    "identity_value", "identity_time", "identity_tolerance", "identity_count",
    "rise_value", "rise_time", "rise_tolerance", "rise_count",
    # How a stop happened: status and check as codes (``systems.monitor.STOP_STATUS``, ``STOP_CHECK``;
    # 0: none), its time and violation; a, b: the values the message shows; the tolerance then.
    "stop_status", "stop_check", "stop_time", "stop_violation", "stop_a", "stop_b", "stop_tolerance",
)
ADVANCED, STOPPED, STEP_UNDERFLOW = 0, 1, 2

# The parameters' struct, as ctypes fields (name, C type) in order.
PARAMETERS = (
    ("n", "int"), ("ne", "int"), ("nv", "int"), ("nw", "int"), ("free", "int"), ("t_end", "double"),
    ("v_index", "const int *"), ("w_index", "const int *"),
    ("rtol", "double"), ("atol", "double"), ("max_step", "double"),
    ("monitor", "int"), ("enforce", "int"), ("identity", "int"), ("friction", "int"),
    ("identity_rtol", "double"), ("drift_factor", "double"), ("rounding", "double"),
    ("divergence_factor", "double"), ("max_speed", "double"), ("reference_energy", "double"),
    ("rise_tolerance", "double"),  # NaN: the measured tolerance
    # The buffers of a call (one ctypes argument is cheaper than five).
    ("x", "double *"), ("e", "const double *"), ("memory", "double *"), ("work", "double *"), ("dense", "double *"),
)


class Memory:
    """Named read access to a memory vector (the layout ``MEMORY``): ``memory["max_rise"]``."""

    INDEX = {name: k for k, name in enumerate(MEMORY)}

    def __init__(self, values):
        self.values = values

    def __getitem__(self, name: str) -> float:
        return float(self.values[self.INDEX[name]])


def dense_size(n: int) -> int:
    """Doubles of scratch the free-running mode needs for n states."""
    return 8 * n + 2


def work_size(n: int, ne: int) -> int:
    """Doubles of scratch ``flexform_advance`` needs for n states and ne external inputs."""
    return 11 * n + ne + 2


_BODY = r"""
#include <math.h>
#include <string.h>

void flexform_eval(const double *restrict x, const double *restrict e, double *restrict xdot,
                   double *restrict sig_out);
void flexform_energy_rate(const double *restrict x, const double *restrict xdot, double *restrict out);

static const double A21 = 1.0 / 5;
static const double A31 = 3.0 / 40, A32 = 9.0 / 40;
static const double A41 = 44.0 / 45, A42 = -56.0 / 15, A43 = 32.0 / 9;
static const double A51 = 19372.0 / 6561, A52 = -25360.0 / 2187, A53 = 64448.0 / 6561, A54 = -212.0 / 729;
static const double A61 = 9017.0 / 3168, A62 = -355.0 / 33, A63 = 46732.0 / 5247, A64 = 49.0 / 176,
                    A65 = -5103.0 / 18656;
static const double B1 = 35.0 / 384, B3 = 500.0 / 1113, B4 = 125.0 / 192, B5 = -2187.0 / 6784, B6 = 11.0 / 84;
static const double D1 = -12715105075.0 / 11282082432.0, D3 = 87487479700.0 / 32700410799.0,
                    D4 = -10690763975.0 / 1880347072.0, D5 = 701980252875.0 / 199316789632.0,
                    D6 = -1453857185.0 / 822651844.0, D7 = 69997945.0 / 29380423.0;
static const double E1 = 71.0 / 57600, E3 = -71.0 / 16695, E4 = 71.0 / 1920, E5 = -17253.0 / 339200,
                    E6 = 22.0 / 525, E7 = -1.0 / 40;

static int stop(const struct flexform_params *p, double *m, int status, int check, double t, double violation,
                double a, double b, double tolerance) {
  (void)p;
  m[M_stop_status] = status; m[M_stop_check] = check; m[M_stop_time] = t; m[M_stop_violation] = violation;
  m[M_stop_a] = a; m[M_stop_b] = b; m[M_stop_tolerance] = tolerance;
  return 1;
}

/* The monitor's checks at (t, x) with xdot = f(x, e); 1 when the integration must end. */
static int check(const struct flexform_params *p, double t, const double *x, const double *xdot, double *m) {
  const int n = p->n;
  double sum = 0.0;
  for (int k = 0; k < n; ++k) sum += x[k];
  if (!isfinite(sum)) return stop(p, m, 2, 3, t, INFINITY, 0.0, 0.0, 0.0);
  double r[5];
  flexform_energy_rate(x, xdot, r);
  const double U = r[0], U_dot = r[1], U_ideal = r[2], power = r[4];
  double scale = r[3];
  const int first = m[M_checks] == 0.0;
  if (p->friction) {
    if (!first && t > m[M_last_time]) m[M_friction_work] += 0.5 * (power + m[M_last_power]) * (t - m[M_last_time]);
    m[M_last_power] = power; m[M_last_time] = t;
  }
  double speed = 0.0;
  for (int k = 0; k < p->nv; ++k) speed = fmax(speed, fabs(x[p->v_index[k]]));
  if (speed > p->max_speed) return stop(p, m, 2, 5, t, speed, speed, 0.0, p->max_speed);
  m[M_checks] += 1.0;
  m[M_U_last] = U;
  if (first) m[M_U_initial] = U;
  if (!(isfinite(U) && isfinite(U_dot))) return stop(p, m, 2, 3, t, INFINITY, 1.0, 0.0, 0.0);
  const double bound = p->divergence_factor * fmax(m[M_U_initial], p->reference_energy);
  if (U > bound) return stop(p, m, 2, 4, t, U, U, bound, bound);
  if (p->identity) {
    if (!isfinite(scale)) scale = fabs(U_dot) + fabs(U_ideal);
    const double error = fabs(U_dot - U_ideal), tolerance = p->identity_rtol * scale;
    m[M_max_identity_error] = fmax(m[M_max_identity_error], error);
    if (scale > 0) m[M_max_identity_ratio] = fmax(m[M_max_identity_ratio], error / scale);
    if (!(error <= tolerance)) {
      m[M_identity_count] += 1.0;
      if (m[M_identity_count] == 1.0 || error > m[M_identity_value]) {
        m[M_identity_value] = error; m[M_identity_time] = t; m[M_identity_tolerance] = tolerance;
      }
      if (p->enforce) return stop(p, m, 1, 1, t, error, U_dot, U_ideal, tolerance);
    }
  }
  double B = U + m[M_friction_work];
  for (int k = 0; k < p->nw; ++k) B += x[p->w_index[k]];
  if (first) m[M_B_initial] = B;
  m[M_max_drift] = fmax(m[M_max_drift], fabs(B - m[M_B_initial]));
  const double rise = first ? 0.0 : U - m[M_U_min];
  if (rise > m[M_max_rise]) { m[M_max_rise] = rise; m[M_max_rise_time] = t; }
  if (first || U < m[M_U_min]) m[M_U_min] = U;
  const double tolerance = isnan(p->rise_tolerance)
      ? p->drift_factor * m[M_max_drift] + p->rounding * m[M_U_initial] : p->rise_tolerance;
  if (rise > tolerance) {
    m[M_rise_count] += 1.0;
    if (m[M_rise_count] == 1.0 || rise > m[M_rise_value]) {
      m[M_rise_value] = rise; m[M_rise_time] = t; m[M_rise_tolerance] = tolerance;
    }
    if (p->enforce) return stop(p, m, 1, 2, t, rise, U, 0.0, tolerance);
  }
  return 0;
}

static double norm(int n, const double *err, const double *y, const double *y_new, double rtol, double atol) {
  double s = 0.0;
  for (int k = 0; k < n; ++k) s = fmax(s, fabs(err[k]) / (atol + rtol * fmax(fabs(y[k]), fabs(y_new[k]))));
  return s;
}

/* x(t) on the last accepted step [m[t_previous], m[t_step]] from its dense output r (5 n), order 4. */
static void interpolate(int n, const double *r, double theta, double *x) {
  const double *r1 = r, *r2 = r + n, *r3 = r + 2 * n, *r4 = r + 3 * n, *r5 = r + 4 * n;
  const double eta = 1.0 - theta;
  for (int k = 0; k < n; ++k) x[k] = r1[k] + theta * (r2[k] + eta * (r3[k] + theta * (r4[k] + eta * r5[k])));
}

int flexform_advance(const struct flexform_params *restrict p, double t0, double t1) {
  double *restrict x = p->x, *restrict m = p->memory, *restrict work = p->work, *restrict dense = p->dense;
  const double *restrict e = p->e;
  const int n = p->n, ne = p->ne;
  if (m[M_stop_status] != 0.0) return 1;  /* stopped before: the state stays where the checks ended it */
  double *valid = work, *k2 = work + 2 + n, *k3 = k2 + n, *k4 = k3 + n, *k5 = k4 + n, *k6 = k5 + n,
         *k7 = k6 + n, *y = k7 + n, *tmp = y + n, *seen_x = tmp + n, *seen_e = seen_x + n;
  /* The integrator's own state: x itself, cut at t1 (clip mode), or, free running, in dense = [valid,
     m[t_step] then, the x it wrote then (n), x_s (n), f(x_s) (n), the last step's dense output (5 n)],
     x_s at m[t_step] >= t0. It carries on from there when this period starts where it left off;
     otherwise (another context, a state set by hand) it starts again from x at t0. */
  double *xs = p->free ? dense + 2 + n : x, *k1 = p->free ? xs + n : work + 2, *r = xs + 2 * n;
  double ts = t0;
  const double cut = p->free ? p->t_end : t1;
  if (p->free && m[M_started] != 0.0 && dense[0] == 1.0 && dense[1] == m[M_t_step]
      && memcmp(dense + 2, x, n * sizeof(double)) == 0) {
    ts = m[M_t_step];
  } else {
    if (p->free) { memcpy(xs, x, n * sizeof(double)); m[M_started] = 1.0; m[M_t_step] = m[M_t_previous] = t0; }
    /* FSAL in clip mode: f(x, e) of the last state reached, if this period starts there with the same input. */
    if (p->free || !(valid[0] == 1.0 && memcmp(seen_x, x, n * sizeof(double)) == 0
                     && (ne == 0 || memcmp(seen_e, e, ne * sizeof(double)) == 0))) {
      flexform_eval(xs, e, k1, 0);
      m[M_evaluations] += 1.0;
    }
  }
  if (p->monitor && m[M_checks] == 0.0 && check(p, t0, xs, k1, m)) goto stopped;
  double h = m[M_h];
  if (!(h > 0.0)) {  /* the first step */
    double d0 = 0.0, d1 = 0.0, d2 = 0.0;
    for (int k = 0; k < n; ++k) {
      const double sc = p->atol + p->rtol * fabs(xs[k]);
      d0 += (xs[k] / sc) * (xs[k] / sc);
      d1 += (k1[k] / sc) * (k1[k] / sc);
    }
    d0 = sqrt(d0 / n); d1 = sqrt(d1 / n);
    double h0 = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
    h0 = fmin(h0, t1 - t0);
    for (int k = 0; k < n; ++k) tmp[k] = xs[k] + h0 * k1[k];
    flexform_eval(tmp, e, k2, 0);
    m[M_evaluations] += 1.0;
    for (int k = 0; k < n; ++k) {
      const double w = (k2[k] - k1[k]) / (p->atol + p->rtol * fabs(xs[k]));
      d2 += w * w;
    }
    d2 = sqrt(d2 / n) / h0;
    const double h1 = (d1 <= 1e-15 && d2 <= 1e-15) ? fmax(1e-6, h0 * 1e-3) : pow(0.01 / fmax(d1, d2), 0.2);
    h = fmin(100 * h0, h1);
  }
  int rejected = 0;
  while (ts < t1) {
    double step = fmin(h, p->max_step), target = cut;
    int last = ts < cut && ts + 1.0000001 * step >= cut;
    /* Free running: a step that would end past t1 ends there if it stays at least half its size, so
       the boundaries are step ends whenever the steps are about a period long (read from the dense
       output only when the steps are much longer). */
    if (p->free && t1 < cut && ts + step > t1 && t1 - ts >= 0.5 * step) { last = 1; target = t1; }
    if (last) step = target - ts;
    if (!(step > 1e-14 * fmax(fabs(ts), 1.0))) { m[M_h] = h; return 2; }
    for (int k = 0; k < n; ++k) tmp[k] = xs[k] + step * A21 * k1[k];
    flexform_eval(tmp, e, k2, 0);
    for (int k = 0; k < n; ++k) tmp[k] = xs[k] + step * (A31 * k1[k] + A32 * k2[k]);
    flexform_eval(tmp, e, k3, 0);
    for (int k = 0; k < n; ++k) tmp[k] = xs[k] + step * (A41 * k1[k] + A42 * k2[k] + A43 * k3[k]);
    flexform_eval(tmp, e, k4, 0);
    for (int k = 0; k < n; ++k) tmp[k] = xs[k] + step * (A51 * k1[k] + A52 * k2[k] + A53 * k3[k] + A54 * k4[k]);
    flexform_eval(tmp, e, k5, 0);
    for (int k = 0; k < n; ++k)
      tmp[k] = xs[k] + step * (A61 * k1[k] + A62 * k2[k] + A63 * k3[k] + A64 * k4[k] + A65 * k5[k]);
    flexform_eval(tmp, e, k6, 0);
    for (int k = 0; k < n; ++k)
      y[k] = xs[k] + step * (B1 * k1[k] + B3 * k3[k] + B4 * k4[k] + B5 * k5[k] + B6 * k6[k]);
    flexform_eval(y, e, k7, 0);
    m[M_evaluations] += 6.0;
    for (int k = 0; k < n; ++k)
      tmp[k] = step * (E1 * k1[k] + E3 * k3[k] + E4 * k4[k] + E5 * k5[k] + E6 * k6[k] + E7 * k7[k]);
    const double err = norm(n, tmp, xs, y, p->rtol, p->atol);
    if (err < 1.0) {
      if (p->free) {  /* the step's dense output (Hairer, Norsett & Wanner's DOPRI5) */
        double *r1 = r, *r2 = r + n, *r3 = r + 2 * n, *r4 = r + 3 * n, *r5 = r + 4 * n;
        for (int k = 0; k < n; ++k) {
          r1[k] = xs[k];
          r2[k] = y[k] - xs[k];
          r3[k] = step * k1[k] - r2[k];
          r4[k] = r2[k] - step * k7[k] - r3[k];
          r5[k] = step * (D1 * k1[k] + D3 * k3[k] + D4 * k4[k] + D5 * k5[k] + D6 * k6[k] + D7 * k7[k]);
        }
        m[M_t_previous] = ts;
      }
      ts = last ? target : ts + step;
      memcpy(xs, y, n * sizeof(double));
      memcpy(k1, k7, n * sizeof(double));
      m[M_steps] += 1.0;
      double factor = err == 0.0 ? 10.0 : fmin(10.0, 0.9 * pow(err, -0.2));
      if (rejected) factor = fmin(1.0, factor);
      /* A step cut to end the period does not shrink the next one. */
      h = (last && step < h) ? fmax(h, step * factor) : step * factor;
      rejected = 0;
      if (p->free) m[M_t_step] = ts;
      if (p->monitor && check(p, ts, xs, k1, m)) goto stopped;
    } else {
      h = step * fmax(0.2, 0.9 * pow(err, -0.2));
      rejected = 1;
      m[M_rejected] += 1.0;
    }
  }
  m[M_h] = h;
  if (p->free) {  /* x(t1) on the step that reached past it */
    if (ts == t1) memcpy(x, xs, n * sizeof(double));
    else interpolate(n, r, (t1 - m[M_t_previous]) / (ts - m[M_t_previous]), x);
    dense[0] = 1.0; dense[1] = m[M_t_step];
    memcpy(dense + 2, x, n * sizeof(double));
    return 0;
  }
  valid[0] = 1.0;
  memcpy(seen_x, x, n * sizeof(double));
  if (ne) memcpy(seen_e, e, ne * sizeof(double));
  return 0;
stopped:
  if (p->free) memcpy(x, xs, n * sizeof(double));
  valid[0] = 0.0;
  if (p->free) dense[0] = 0.0;
  return 1;
}

int flexform_advance_periods(const struct flexform_params *restrict p, double k0, double h, int count,
                             double *restrict block) {
  for (int i = 0; i < count; ++i) {
    const double t0 = (k0 + i) * h;
    const int code = flexform_advance(p, t0, t0 + h);
    if (code != 0) return code;
    memcpy(block + (size_t)i * p->n, p->x, p->n * sizeof(double));
  }
  return 0;
}
"""


def advance_source() -> str:
    """The C translation unit of ``flexform_advance`` (the same text for every diagram: sizes and
    indices come in the parameters)."""
    defines = "".join(f"#define M_{name} {k}\n" for k, name in enumerate(MEMORY))
    fields = "".join(f"  {ctype} {name};\n" for name, ctype in PARAMETERS)
    return defines + "struct flexform_params {\n" + fields + "};\n" + _BODY

/* roboat: one LB-NMPC sample in native code (the common case of roboat.lbnmpc).
 *
 * rb_lb_feedback: measurement -> NMHE feedback (gating, heading unwrap) -> NMPC feedback
 * -> allocation by the pseudo-inverse; rb_lb_prepare: both horizons shifted and
 * linearised for the next sample. Each calls the two OCP libraries through rb_ocp.h.
 *
 * The Python code (LBNMPC.feedback/prepare, NMHE.feedback, NMPC.feedback, Allocator) is
 * the reference and handles every other case: feedback returns how far it got, and
 * Python continues from there with the same arithmetic (to rounding: numpy sums in
 * another order). This file repeats only the
 * decisions of the common case, in the same order.
 */
#include <math.h>
#include <string.h>
#include <time.h>

#include "rb_ocp.h"

#define RB_MAXP 16   /* learned parameters at most */
#define RB_MAXM 512  /* thrusters at most */

typedef struct rb_lb {
  rb_ocp *mhe, *mpc;
  rb_ocp_fn mhe_prepare, mhe_feedback, mhe_shift, mpc_prepare, mpc_feedback, mpc_shift;
  /* estimator settings (NMHE) */
  double w_meas[4], range[4], gates[3], Ts;
  long long resync_after, ny_meas, c_tau; /* measured rows (4), column of tau in the MHE stage data */
  /* estimator counters (NMHE): read before, written after a completed estimator stage */
  long long n_samples, rejected_run, missing_run;
  /* controller */
  double vmax;
  double q_run[6];        /* sqrt(Q) of a running stage (the old terminal stage's new weight) */
  /* allocation: f = B_pinv tau, accepted if within [lo, hi] (tolerance), clipped to
   * [f_min, f_max]; achieved = B f must reproduce tau unless B has full rank */
  long long m, full_rank;
  const double *B_pinv, *B, *f_min, *f_max, *lo, *hi;
  double w_tau[3], tau_tol_rel;
  /* in / out */
  double y[7];
  long long ny;              /* 4 or 7 */
  long long have_f_prev;     /* a previous command exists (the input-stream check applies) */
  double tau_applied[3];     /* tau achieved by the last command */
  double x_hat[6], p_hat[RB_MAXP], tau[3];
  double* forces;            /* m */
  double xref_last[6];       /* prepare: the reference at the new end of the horizon */
  long long solver_failures, mhe_failed, mpc_failed;
  double t_mhe_fb, t_mpc_fb, t_alloc, t_mhe_prep, t_mpc_prep;
} rb_lb;

static double rb_now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Python's float % for a positive modulus (result in [0, b)). */
static double rb_pymod(double a, double b) {
  double r = fmod(a, b);
  if (r != 0.0 && r < 0.0) r += b;
  return r;
}

enum {
  RB_DONE = 0,        /* forces ready */
  RB_PY_START = 1,    /* nothing done: Python runs the whole sample */
  RB_PY_ESTIMATE = 2, /* estimator done, its estimate not finite: Python from there */
  RB_PY_TAU = 3,      /* controller done, tau not finite: Python from there */
  RB_PY_ALLOC = 4     /* tau ready, allocation needs the QP: Python from there */
};

int rb_lb_feedback(rb_lb* s) {
  rb_ocp* e = s->mhe;
  rb_ocp* c = s->mpc;
  const long long nxe = e->nx, Ne = e->N, npe = e->np;
  const long long nxc = c->nx, nuc = c->nu, Nc = c->N;
  const long long npar = nxe - 6;
  double* xN = e->X + Ne * nxe;
  double vals[4], pred[4];
  long long i, j;
  double t0 = rb_now(), t1, t2, t3;
  if (npar > RB_MAXP || nxc != nxe || s->m > RB_MAXM) return RB_PY_START;
  /* 1. the input stream: was the force we sent the force applied? */
  if (s->ny >= 7 && s->have_f_prev) {
    double g2 = 0.0, n2 = 1.0;
    for (i = 0; i < 3; ++i) {
      const double d = s->tau_applied[i] - s->y[4 + i];
      g2 += fabs(d) < 1e150 ? d * d : INFINITY;
      n2 += s->tau_applied[i] * s->tau_applied[i];
    }
    if (!(g2 <= 1e-12 * n2)) return RB_PY_START;
  }
  /* 2. NMHE: every channel present, plausible and within its gate, else Python */
  pred[0] = xN[0]; pred[1] = xN[1]; pred[2] = xN[2]; pred[3] = xN[5];
  for (i = 0; i < 4; ++i) {
    vals[i] = s->y[i];
    if (!(isfinite(vals[i]) && fabs(vals[i]) <= s->range[i])) return RB_PY_START;
  }
  {
    const double two_pi = 2.0 * M_PI;
    const double d = rb_pymod(vals[2] - pred[2] + M_PI, two_pi) - M_PI;
    vals[2] = pred[2] + d;
  }
  if (s->n_samples && s->rejected_run < s->resync_after) {
    const double gate_pos = s->gates[0] + 0.5 * s->Ts * (double)s->missing_run;
    if (hypot(vals[0] - pred[0], vals[1] - pred[1]) > gate_pos) return RB_PY_START;
    if (fabs(vals[2] - pred[2]) > s->gates[1]) return RB_PY_START;
    if (fabs(vals[3] - pred[3]) > s->gates[2]) return RB_PY_START;
  }
  s->rejected_run = 0;
  s->missing_run = 0;
  {
    double* pl = e->P + Ne * npe;
    for (i = 0; i < 4; ++i) pl[i] = vals[i];
  }
  s->mhe_failed = s->mhe_feedback(e, 0, 1) < 1;
  s->n_samples += 1;
  for (i = 0; i < 6; ++i) s->x_hat[i] = xN[i];
  for (i = 0; i < npar; ++i) s->p_hat[i] = xN[6 + i];
  t1 = rb_now();
  s->t_mhe_fb = t1 - t0;
  for (i = 0; i < 6 + npar; ++i)
    if (!isfinite(i < 6 ? s->x_hat[i] : s->p_hat[i - 6])) return RB_PY_ESTIMATE;
  /* an implausible velocity estimate never reaches the NMPC */
  for (i = 3; i < 6; ++i) {
    if (s->x_hat[i] > s->vmax) s->x_hat[i] = s->vmax;
    else if (s->x_hat[i] < -s->vmax) s->x_hat[i] = -s->vmax;
  }
  /* 3. NMPC from [x_hat, p_hat] */
  for (i = 0; i < nxc; ++i) c->dx0[i] = (i < 6 ? s->x_hat[i] : s->p_hat[i - 6]) - c->X[i];
  s->mpc_failed = s->mpc_feedback(c, 1, 0) < 1;
  if (s->mpc_failed) /* the shifted previous plan, inside the bounds */
    for (i = 0; i < nuc; ++i) {
      double u = c->U[i];
      if (u < c->lbu[i]) u = c->lbu[i];
      if (u > c->ubu[i]) u = c->ubu[i];
      c->U[i] = u;
    }
  if (s->mpc_failed || s->mhe_failed) s->solver_failures += 1;
  for (i = 0; i < 3; ++i) s->tau[i] = c->U[i];
  t2 = rb_now();
  s->t_mpc_fb = t2 - t1;
  if (!(isfinite(s->tau[0]) && isfinite(s->tau[1]) && isfinite(s->tau[2]))) return RB_PY_TAU;
  (void)Nc;
  /* 4. allocation: the pseudo-inverse when it is within the limits */
  {
    const long long m = s->m;
    double* f = s->forces;
    double ach[3] = {0.0, 0.0, 0.0};
    for (j = 0; j < m; ++j) {
      const double* r = s->B_pinv + 3 * j;
      const double v = r[0] * s->tau[0] + r[1] * s->tau[1] + r[2] * s->tau[2];
      if (!(v >= s->lo[j] && v <= s->hi[j])) return RB_PY_ALLOC;
      f[j] = v < s->f_min[j] ? s->f_min[j] : (v > s->f_max[j] ? s->f_max[j] : v);
    }
    for (i = 0; i < 3; ++i) {
      double t = 0.0;
      for (j = 0; j < m; ++j) t += s->B[i * m + j] * f[j];
      ach[i] = t;
    }
    if (!s->full_rank) {
      double e2 = 0.0, w2 = 0.0;
      for (i = 0; i < 3; ++i) {
        const double ei = s->w_tau[i] * (ach[i] - s->tau[i]), wi = s->w_tau[i] * s->tau[i];
        e2 += ei * ei;
        w2 += wi * wi;
      }
      if (!(e2 <= s->tau_tol_rel * s->tau_tol_rel * (w2 > 1.0 ? w2 : 1.0))) return RB_PY_ALLOC;
    }
    for (i = 0; i < 3; ++i) s->tau_applied[i] = ach[i];
    s->have_f_prev = 1;
  }
  t3 = rb_now();
  s->t_alloc = t3 - t2;
  return RB_DONE;
}

/* Shift and linearise both problems for the next sample; the NMPC's reference moves on
 * by one step (xref_last is the new end of its horizon). Returns 0, or the failing
 * phase's code (1x: estimator, 2x: controller). */
int rb_lb_prepare(rb_lb* s) {
  rb_ocp* e = s->mhe;
  rb_ocp* c = s->mpc;
  const long long nxe = e->nx, Ne = e->N, npe = e->np;
  const long long Nc = c->N, npc = c->np, nuc = c->nu;
  long long i;
  int rc;
  double t0 = rb_now(), t1;
  /* NMHE: the interval that starts now is driven by the force just sent */
  {
    double* pl = e->P + Ne * npe;
    for (i = 0; i < 3; ++i) pl[s->c_tau + i] = s->tau_applied[i];
  }
  rc = s->mhe_shift(e, (int)s->c_tau, 0);
  if (rc) return 10 + rc;
  {
    const double* xN = e->X + Ne * nxe;
    double* pl = e->P + Ne * npe;
    pl[0] = xN[0]; pl[1] = xN[1]; pl[2] = xN[2]; pl[3] = xN[5];
    for (i = 0; i < 4; ++i) pl[4 + i] = s->w_meas[i];
  }
  rc = s->mhe_prepare(e, 0, 0);
  if (rc) return 10 + rc;
  t1 = rb_now();
  s->t_mhe_prep = t1 - t0;
  /* NMPC: advance one sample */
  for (i = 0; i < nuc && i < 3; ++i) c->UP[i] = s->tau_applied[i];
  rc = s->mpc_shift(c, 1, 1);
  if (rc) return 20 + rc;
  {
    double* pm = c->P + (Nc - 1) * npc;
    double* pn = c->P + Nc * npc;
    const double two_pi = 2.0 * M_PI;
    for (i = 0; i < 6; ++i) pm[6 + i] = s->q_run[i];
    for (i = 0; i < 6; ++i) pn[i] = s->xref_last[i];
    pn[2] += two_pi * nearbyint((pm[2] - pn[2]) / two_pi);
  }
  rc = s->mpc_prepare(c, 0, 0);
  if (rc) return 20 + rc;
  s->t_mpc_prep = rb_now() - t1;
  return 0;
}

/* A whole sample: feedback, then (when it completed) preparation. Returns the feedback's
 * code; the preparation's is in *prep_rc. */
int rb_lb_step(rb_lb* s, int* prep_rc) {
  int rc = rb_lb_feedback(s);
  *prep_rc = rc == RB_DONE ? rb_lb_prepare(s) : 0;
  return rc;
}

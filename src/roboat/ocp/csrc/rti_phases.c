/* roboat RTI kernel, part of one translation unit (roboat.codegen concatenates
 * rti_kernel.c, rti_qp.c, rti_riccati.c, rti_phases.c after the generated code):
 * the one-pointer phases (rb_ocp.h) that choose between the two QP paths. */

/* ---------------------------------------------------------------- one-pointer phases
 * (rb_ocp.h: the same buffers as the calls above, filled once by roboat.ocp.kernel). Each
 * phase keeps the context's state: prepared, pending, status, failures, phase times. */
#include <time.h>

static double rb_clock(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int rb_prepare_condensed(rb_ocp* o) {
  o->method = 0;
  return roboat_prepare_full(o->dims, o->X, o->U, o->P, o->P0, o->UP, o->Wdu, o->H, o->g,
                             o->JNG, o->rN, o->G, o->gx, o->work, o->Hd, o->gd, o->Fx,
                             o->JNTd, o->lbx0, o->ubx0, o->lbu, o->ubu, o->lb, o->ub,
                             o->act, o->Lpre, o->frpre, o->nfpre);
}

/* Condense the linearisation already in o->work (the Riccati preparation's): the
 * feedback-time fallback, without evaluating the stage functions again. */
static int rb_condense_prepared(rb_ocp* o) {
  rb_int i, j;
  int nf = 0;
  int rc = rb_condense(o->X, o->U, o->UP, o->Wdu, o->H, o->g, o->JNG, o->rN, o->G, o->gx,
                       o->work);
  if (rc) return rc;
  o->method = 0;
  roboat_decision_blocks(o->dims, o->H, o->g, o->JNG, o->Hd, o->gd, o->Fx, o->JNTd);
  for (i = 0; i < NW; ++i) {
    if (o->lb[i] == o->ub[i]) o->act[i] = -1;
    if (o->act[i] == 0) o->frpre[nf++] = (int)i;
  }
  for (i = 0; i < nf; ++i)
    for (j = 0; j < nf; ++j) o->Lpre[i * nf + j] = o->Hd[o->frpre[i] * NW + o->frpre[j]];
  *o->nfpre = rb_chol(nf, o->Lpre) ? -1 : nf;
  return 0;
}

/* Condensed preparation (H, G, ...: what the Python side reads as the QP data). Refused
 * (-20) while an update of the iterate is pending. */
int roboat_ocp_condense(rb_ocp* o, int a, int b) {
  double t0 = rb_clock();
  int rc;
  (void)a; (void)b;
  if (o->pending) return -20;
  rc = rb_prepare_condensed(o);
  o->prepared = rc == 0;
  o->t_prepare = rb_clock() - t0;
  return rc;
}

/* Preparation: Riccati when the problem allows it and no bound is active in the warm
 * start, else condensed. */
static int rb_prepare(rb_ocp* o) {
  rb_int i;
  int ric = o->rwork != 0 && (o->Wdu == 0 || NFREE == 0);
  if (ric) {
    roboat_bounds(o->dims, o->X, o->U, o->lbx0, o->ubx0, o->lbu, o->ubu, o->lb, o->ub);
    for (i = 0; i < NW && ric; ++i) {
      if (o->lb[i] == o->ub[i]) {
        o->act[i] = -1;
        if (i >= NFREE) ric = 0; /* a fixed input: condense */
      } else if (o->act[i] != 0) {
        ric = 0;
      }
    }
  }
  if (ric) {
    int rc = rb_eval(o->X, o->U, o->P, o->P0, o->work);
    if (rc) return rc;
    if (rb_riccati_factor(o) == 0) {
      o->method = 1;
      return 0;
    }
  }
  return rb_prepare_condensed(o);
}

int roboat_ocp_prepare(rb_ocp* o, int a, int b) {
  double t0 = rb_clock();
  int rc;
  (void)a; (void)b;
  rc = rb_prepare(o);
  o->prepared = rc == 0;
  o->t_prepare = rb_clock() - t0;
  return rc;
}

/* Feedback (fixed_x0: from the initial state o->x0, dx0 = x0 - X[0]): solve the QP; on success u_0 and x_N
 * are updated at once and the rest waits for the next shift (pending); on failure the
 * iterate is kept, the warm start forgotten and the failure counted. Returns the QP
 * status (>= 1 iterations, < 0 failure). */
static int rb_feedback(rb_ocp* o, int fixed_x0, int use_term) {
  rb_int i;
  int rc = 0;
  if (o->method == 1) {
    rc = rb_riccati_solve(o, fixed_x0, use_term);
    if (rc != 0) goto done;
    /* a bound is violated: the condensed active-set QP of the same linearisation decides
     * (the newest data enter through the terminal update, as on the condensed path) */
    rc = rb_condense_prepared(o) ? -11 : 0;
  }
  if (rc == 0)
    rc = roboat_feedback(o->dims, o->X, o->P, fixed_x0 ? o->dx0 : 0, use_term, o->Hd,
                         o->gd, o->Fx, o->JNTd, o->rN, o->lb, o->ub, o->G, o->gx, o->dw,
                         o->act, o->dxN, o->fwork, o->iwork, o->Lpre, o->frpre, o->nfpre);
done:
  o->status = rc;
  if (rc < 1) {
    o->n_failures += 1;
    o->pending = 0;
    for (i = 0; i < NW; ++i) o->act[i] = 0;
    return rc;
  }
  o->pending = 1;
  for (i = 0; i < NU; ++i) o->U[i] += o->dw[NFREE + i];
  for (i = 0; i < NX; ++i) o->X[N_ * NX + i] += o->dxN[i];
  return rc;
}

int roboat_ocp_feedback(rb_ocp* o, int fixed_x0, int use_term) {
  double t0 = rb_clock();
  int rc;
  rb_int i;
  if (fixed_x0)
    for (i = 0; i < NX; ++i) o->dx0[i] = o->x0[i] - o->X[i];
  rc = rb_feedback(o, fixed_x0, use_term);
  o->prepared = 0;
  o->t_feedback = rb_clock() - t0;
  return rc;
}

/* Apply a pending update (either path) without shifting. */
static void rb_apply_pending(rb_ocp* o, int fixed_x0) {
  if (!o->pending) return;
  if (o->method == 1) rb_riccati_apply(o);
  else roboat_shift(o->dims, o->X, o->U, o->P, o->G, o->gx, o->dw, fixed_x0 ? o->dx0 : 0, 1, 0,
                    o->act, 0, o->work);
  o->pending = 0;
}

/* Apply the pending update and (do_shift) move the horizon on; the new last state is
 * o->xlast if use_xlast, else predicted by the model with the last input. */
int roboat_ocp_shift(rb_ocp* o, int fixed_x0, int do_shift) {
  rb_apply_pending(o, fixed_x0);
  o->prepared = 0;
  if (!do_shift) return 0;
  return roboat_shift(o->dims, o->X, o->U, o->P, o->G, o->gx, o->dw, 0, 0, 1, o->act,
                      do_shift == 2 ? o->xlast : 0, o->work);
}

#ifdef RB_HAS_ARRIVAL
/* The filtering update of the arrival cost (the generated rb_arrival, see
 * roboat.ocp.rti_functions.arrival_function) into P0 = [m, W, q_abs, q_rel]; components
 * held by equal bounds are conditioned on. 0: updated, else P0 is unchanged. */
static int rb_arrival_update(rb_ocp* o) {
  double held[NX], m1[NX], W1[NX * NX], ok = 0.0;
  const double* arg[5] = {o->X, o->U, o->P, o->P0, held};
  double* res[3] = {m1, W1, &ok};
  double* cw = o->work + RB_PER;
  rb_int i;
  for (i = 0; i < NX; ++i) held[i] = o->lbx0[i] == o->ubx0[i];
  if (rb_arrival(arg, res, rb_iw(cw), cw, 0) || !(ok != 0.0)) return 1;
  memcpy(o->P0, m1, sizeof(double) * NX);
  memcpy(o->P0 + NX, W1, sizeof(double) * NX * NX);
  return 0;
}
#endif

/* Estimator shift (roboat_mhe_shift) clearing the new last stage's parameters from c0.
 * b = 1: the arrival prior by the filtering update (where it is not defined, the smoothed
 * x_1 with the weight kept); b = 0: the smoothed x_1. */
int roboat_ocp_mhe_shift(rb_ocp* o, int c0, int b) {
  int keep = 0;
  rb_apply_pending(o, 0);
  o->prepared = 0;
#ifdef RB_HAS_ARRIVAL
  if (b == 1) keep = rb_arrival_update(o) == 0;
#else
  (void)b;
#endif
  return roboat_mhe_shift(o->dims, o->X, o->U, o->P, o->P0, o->G, o->gx, o->dw, 0, o->act, c0,
                          o->zero_u, o->xlast, o->work, keep);
}

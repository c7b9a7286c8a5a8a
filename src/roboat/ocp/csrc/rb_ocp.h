/* roboat: the buffers of one compiled OCP, shared by the RTI kernel (rti_kernel.c, one
 * library per OCP) and the LB-NMPC sample orchestrator (lbnmpc_step.c). Filled once from
 * Python (roboat.codegen); every phase is then a call with this one pointer. */
#ifndef RB_OCP_H
#define RB_OCP_H

typedef struct rb_ocp {
  long long nx, nu, N, np, nfree, nw;
  const long long* dims;
  /* iterate and data */
  double *X, *U, *P, *P0, *UP;
  const double* Wdu;
  /* prepared QP and its by-products */
  double *H, *g, *JNG, *rN, *G, *gx, *work, *Hd, *gd, *Fx, *JNTd;
  double *lbx0, *ubx0, *lbu, *ubu, *lb, *ub;
  int* act;
  double* Lpre;
  int *frpre, *nfpre;
  /* feedback */
  double *dx0, *dw, *dxN, *fwork;
  int* iwork;
  double *xlast, *zero_u;
  /* Riccati factorisation (problems without an input-rate term; NULL: never used) */
  double* rwork;
  /* state: an update of the iterate deferred to the next shift; last QP status;
   * failed QPs so far */
  long long pending, status, n_failures;
  /* how the QP was prepared: 0 condensed (G, H), 1 Riccati (rwork) */
  long long method;
} rb_ocp;

/* every phase has this signature (unused ints are ignored) */
typedef int (*rb_ocp_fn)(rb_ocp* o, int a, int b);

#endif

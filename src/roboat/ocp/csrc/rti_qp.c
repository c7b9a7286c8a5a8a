/* roboat RTI kernel, part of one translation unit (roboat.codegen concatenates
 * rti_kernel.c, rti_qp.c, rti_riccati.c, rti_phases.c after the generated code):
 * Cholesky factors, the warm-started box-constrained QP, the condensed feedback. */

/* Cholesky of the m x m SPD matrix A (row-major, in place, lower). 0 on success.
 * Unblocked (dot-product) form: any m. */
static int rb_chol_unblocked(rb_int m, double* A) {
  rb_int i, j;
  for (j = 0; j < m; ++j) {
    double* aj = A + j * m;
    double s = aj[j] - rb_dot(j, aj, aj);
    if (!(s > 1e-300)) return 1;
    s = sqrt(s);
    aj[j] = s;
    {
      const double inv = 1.0 / s;
      for (i = j + 1; i < m; ++i) {
        double* ai = A + i * m;
        ai[j] = (ai[j] - rb_dot(j, ai, aj)) * inv;
      }
    }
  }
  return 0;
}

/* Blocked right-looking form (block columns of 4; the trailing update is a rank-4 update
 * with contiguous inner loops, a quarter of the memory traffic of rank-1 updates;
 * measured 25-30 % faster for m = 45..52). m <= NW. */
#define RB_CHB 4
static int rb_chol(rb_int m, double* A) {
  double Pt[RB_CHB * (NW > 0 ? NW : 1)];
  rb_int jb, i, l, q, r;
  if (m > NW) return rb_chol_unblocked(m, A);
  for (jb = 0; jb < m; jb += RB_CHB) {
    const rb_int b = (m - jb) < RB_CHB ? (m - jb) : RB_CHB;
    /* the block column: diagonal block and panel, unblocked */
    for (q = 0; q < b; ++q) {
      const rb_int j = jb + q;
      double* aj = A + j * m;
      double d = aj[j];
      for (r = jb; r < j; ++r) d -= aj[r] * aj[r];
      if (!(d > 1e-300)) return 1;
      d = sqrt(d);
      aj[j] = d;
      {
        const double inv = 1.0 / d;
        for (i = j + 1; i < m; ++i) {
          double* ai = A + i * m;
          double t = ai[j];
          for (r = jb; r < j; ++r) t -= ai[r] * aj[r];
          ai[j] = t * inv;
        }
      }
    }
    if (jb + b >= m) break;
    for (q = 0; q < b; ++q) /* the panel by columns, contiguous */
      for (i = jb + b; i < m; ++i) Pt[q * m + i] = A[i * m + jb + q];
    if (b == RB_CHB) {
      const double *p0 = Pt, *p1 = Pt + m, *p2 = Pt + 2 * m, *p3 = Pt + 3 * m;
      for (i = jb + RB_CHB; i < m; ++i) {
        double* ai = A + i * m;
        const double l0 = ai[jb], l1 = ai[jb + 1], l2 = ai[jb + 2], l3 = ai[jb + 3];
        for (l = jb + RB_CHB; l <= i; ++l)
          ai[l] -= l0 * p0[l] + l1 * p1[l] + l2 * p2[l] + l3 * p3[l];
      }
    } else {
      for (i = jb + b; i < m; ++i) {
        double* ai = A + i * m;
        for (q = 0; q < b; ++q) {
          const double lq = ai[jb + q];
          const double* pq = Pt + q * m;
          for (l = jb + b; l <= i; ++l) ai[l] -= lq * pq[l];
        }
      }
    }
  }
  return 0;
}

/* Solve L L' x = b in place (L lower, row-major). */
static void rb_chol_solve(rb_int m, const double* L, double* b) {
  rb_int i, k;
  for (i = 0; i < m; ++i) b[i] = (b[i] - rb_dot(i, L + i * m, b)) / L[i * m + i];
  for (i = m - 1; i >= 0; --i) {
    const double* li = L + i * m;
    const double t = b[i] / li[i];
    b[i] = t;
    for (k = 0; k < i; ++k) b[k] -= li[k] * t;
  }
}

/* Box-constrained convex QP: min 1/2 w'Hw + f'w, lb <= w <= ub (primal active set from a
 * feasible start, warm-started by act: -1 at lower, +1 at upper, 0 free). Returns the
 * number of iterations (>= 1), or -1 (iteration limit), -2 (H not positive definite),
 * -3 (infeasible bounds). work: n*n + 2n doubles, iwork: 2n ints. Lpre/frpre/nfpre: the
 * factor of the free block of the starting active set (or NULL). */
int roboat_boxqp(rb_int n, const double* H, const double* f, const double* lb, const double* ub,
                 double* w, int* act, double* work, int* iwork, const double* Lpre,
                 const int* frpre, int nfpre) {
  double* L = work;
  double* rhs = L + n * n;
  int* fr = iwork;
  int* ac = iwork + n;
  rb_int i, j, it, nf, na, maxit = 4 * n + 20;
  double scale = 1.0, tol;
  for (i = 0; i < n; ++i) {
    if (!(lb[i] <= ub[i])) return -3;
    if (lb[i] == ub[i]) act[i] = -1;
    if (act[i] < 0) w[i] = lb[i];
    else if (act[i] > 0) w[i] = ub[i];
    else w[i] = w[i] < lb[i] ? lb[i] : (w[i] > ub[i] ? ub[i] : w[i]);
    if (fabs(f[i]) > scale) scale = fabs(f[i]);
    if (fabs(H[i * n + i]) > scale) scale = fabs(H[i * n + i]);
  }
  /* multiplier sign test relative to the problem's scale (rounding noise on a bound with
   * a zero multiplier must not make the active set cycle) */
  tol = 1e-10 * scale;
  for (it = 1; it <= maxit; ++it) {
    nf = 0;
    na = 0;
    for (i = 0; i < n; ++i) {
      if (act[i] == 0) fr[nf++] = (int)i;
      else ac[na++] = (int)i;
    }
    if (nf > 0) {
      /* Newton point of the free variables with the active ones fixed; the factor of the
       * free block computed at preparation is used if the free set is that one */
      int reuse = (it == 1 && Lpre && nfpre == nf);
      for (i = 0; reuse && i < nf; ++i) if (frpre[i] != fr[i]) reuse = 0;
      for (i = 0; i < nf; ++i) {
        const double* hi = H + fr[i] * n;
        double t = -f[fr[i]];
        for (j = 0; j < na; ++j) t -= hi[ac[j]] * w[ac[j]];
        rhs[i] = t;
        if (!reuse) for (j = 0; j < nf; ++j) L[i * nf + j] = hi[fr[j]];
      }
      if (reuse) {
        rb_chol_solve(nf, Lpre, rhs);
      } else {
        if (rb_chol(nf, L)) return -2;
        rb_chol_solve(nf, L, rhs);
      }
      {
        double alpha = 1.0;
        rb_int blk = -1;
        int side = 0;
        for (i = 0; i < nf; ++i) {
          const double p = rhs[i] - w[fr[i]];
          if (p < 0.0 && w[fr[i]] + p < lb[fr[i]]) {
            const double a = (lb[fr[i]] - w[fr[i]]) / p;
            if (a < alpha) { alpha = a; blk = i; side = -1; }
          } else if (p > 0.0 && w[fr[i]] + p > ub[fr[i]]) {
            const double a = (ub[fr[i]] - w[fr[i]]) / p;
            if (a < alpha) { alpha = a; blk = i; side = 1; }
          }
        }
        if (alpha < 0.0) alpha = 0.0;
        for (i = 0; i < nf; ++i) w[fr[i]] += alpha * (rhs[i] - w[fr[i]]);
        if (blk >= 0) {
          act[fr[blk]] = side;
          w[fr[blk]] = side < 0 ? lb[fr[blk]] : ub[fr[blk]];
          continue;
        }
      }
    }
    /* optimality of the active set: release the most violated bound */
    {
      rb_int worst = -1;
      double viol = 0.0;
      for (j = 0; j < na; ++j) {
        const rb_int a = ac[j];
        double t, v;
        if (lb[a] == ub[a]) continue;
        t = f[a] + rb_dot(n, H + a * n, w);
        /* at lower: optimal if gradient >= 0; at upper: if gradient <= 0 */
        v = act[a] < 0 ? -t : t;
        if (v > tol && v > viol) { viol = v; worst = a; }
      }
      if (worst < 0) return (int)it;
      if (it == maxit) break;
      act[worst] = 0;
    }
  }
  /* iteration limit: accept a point that is optimal to a looser tolerance */
  for (i = 0; i < n; ++i) {
    double t;
    if (lb[i] == ub[i]) continue;
    t = f[i] + rb_dot(n, H + i * n, w);
    if (act[i] == 0 ? fabs(t) > 1e-6 * scale : (act[i] < 0 ? -t : t) > 1e-6 * scale) return -1;
  }
  return (int)maxit;
}

/* The feedback phase on the native path: gradient update, box QP, newest state.
 * dx0 may be NULL (free x0); use_term re-evaluates the terminal residual at x_N, p_N. */
int roboat_feedback(const rb_int* d, const double* X, const double* P, const double* dx0,
                    int use_term, const double* Hd, const double* gd, const double* Fx,
                    const double* JNTd, const double* rNold, const double* lb, const double* ub,
                    const double* G, const double* gx, double* dw, int* act, double* dxN,
                    double* work, int* iwork, const double* Lpre, const int* frpre,
                    const int* nfpre) {
  double* gv = work;
  double* rn = gv + NW;
  double* qw = rn + NRN;
  rb_int i, j;
  for (i = 0; i < NW; ++i) gv[i] = gd[i];
  if (dx0)
    for (i = 0; i < NW; ++i) gv[i] += rb_dot(NX, Fx + i * NX, dx0);
  if (use_term) {
    if (roboat_term(d, X + N_ * NX, P + N_ * NP, rn, qw)) return -10;
    for (j = 0; j < NRN; ++j) rn[j] -= rNold[j];
    for (i = 0; i < NW; ++i) gv[i] += rb_dot(NRN, JNTd + i * NRN, rn);
  }
  for (i = 0; i < NW; ++i) dw[i] = 0.0;
  {
    double x[NXP];
    int rc = roboat_boxqp(NW, Hd, gv, lb, ub, dw, act, qw, iwork, Lpre, frpre, nfpre ? *nfpre : -1);
    if (rc < 0) return rc;
    for (i = 0; i < NW; ++i) if (!(dw[i] == dw[i]) || dw[i] > 1e300 || dw[i] < -1e300) return -4;
    rb_state_step(G, gx, N_, dw, dx0, x);
    for (i = 0; i < NX; ++i) dxN[i] = x[i];
    return rc;
  }
}



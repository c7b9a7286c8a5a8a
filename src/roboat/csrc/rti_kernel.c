/* roboat RTI preparation kernel: linearise every shooting interval (CasADi-generated
 * rb_stage / rb_term / rb_init), eliminate the states (forward sensitivities G_k) and
 * form the dense Gauss-Newton QP over all blocks w = [dx0; du_0; ...; du_{N-1}] with an
 * O(N^2) backward recursion (no N^3 J'J product).
 *
 * Layout (row-major): X (N+1, nx), U (N, nu), P (N+1, np), outputs
 *   H (ncol, ncol), g (ncol), JNG (nrN, ncol), rN (nrN), G (N+1, nx, ncol), gx (N+1, nx)
 * with ncol = nx + N nu. Column-major CasADi outputs are read through macros.
 * This file is appended to the generated code of the stage functions.
 */
#include <string.h>
#include <math.h>

typedef long long rb_int;

int rb_stage(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int rb_stage_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
int rb_term(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int rb_term_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
#ifdef RB_HAS_INIT
int rb_init(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int rb_init_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
#endif

/* dims: nx, nu, N, np, nr, nrN, nr0, np0, nfree */
rb_int roboat_work_size(const rb_int* d) {
  rb_int nx = d[0], nu = d[1], N = d[2], nr = d[4], nrN = d[5], nr0 = d[6];
  rb_int ncol = nx + N * nu;
  casadi_int a, r, iw, w, tot_iw = 0, tot_w = 0;
  rb_stage_work(&a, &r, &iw, &w); if (iw > tot_iw) tot_iw = iw; if (w > tot_w) tot_w = w;
  rb_term_work(&a, &r, &iw, &w); if (iw > tot_iw) tot_iw = iw; if (w > tot_w) tot_w = w;
#ifdef RB_HAS_INIT
  rb_init_work(&a, &r, &iw, &w); if (iw > tot_iw) tot_iw = iw; if (w > tot_w) tot_w = w;
#endif
  /* per stage: xn, A, B, r, Jx, Ju ; plus Y (2 x nx x ncol), lam (2 nx), rho, W, tmp */
  rb_int per = nx + nx * nx + nx * nu + nr + nr * nx + nr * nu;
  rb_int n = N * per + (nrN + nrN * nx) + (nr0 + nr0 * nx) + 2 * nx * ncol + 2 * nx
           + N * nr + nrN + nx * nx + nu * nx + nu * nu + ncol + tot_w + tot_iw + 64;
  return n;
}

int roboat_term(const rb_int* d, const double* x, const double* p, double* r, double* work);

static casadi_int* rb_iw(double* cw) {
  casadi_int a, r, iw, w, tot_w = 0;
  rb_stage_work(&a, &r, &iw, &w); if (w > tot_w) tot_w = w;
  rb_term_work(&a, &r, &iw, &w); if (w > tot_w) tot_w = w;
#ifdef RB_HAS_INIT
  rb_init_work(&a, &r, &iw, &w); if (w > tot_w) tot_w = w;
#endif
  return (casadi_int*)(cw + tot_w);
}

#define CM(M, i, j, ld) ((M)[(i) + (j) * (ld)]) /* column-major access */

int roboat_prepare(const rb_int* d, const double* X, const double* U, const double* P,
                   const double* P0, const double* UP, const double* Wdu,
                   double* H, double* g, double* JNG, double* rNout, double* G, double* gx,
                   double* work) {
  const rb_int nx = d[0], nu = d[1], N = d[2], np = d[3], nr = d[4], nrN = d[5], nr0 = d[6];
  const rb_int ncol = nx + N * nu;
  const rb_int per = nx + nx * nx + nx * nu + nr + nr * nx + nr * nu;
  double* st = work;                       /* stage outputs */
  double* tN = st + N * per;               /* rN, JN */
  double* t0 = tN + nrN + nrN * nx;        /* r0, J0 */
  double* Y = t0 + nr0 + nr0 * nx;         /* nx x ncol (row-major) */
  double* Yn = Y + nx * ncol;
  double* lam = Yn + nx * ncol;
  double* lamn = lam + nx;
  double* rho = lamn + nx;                 /* N x nr, then nrN */
  double* rhoN = rho + N * nr;
  double* W = rhoN + nrN;                  /* nx x nx */
  double* S = W + nx * nx;                 /* nu x nx */
  double* R = S + nu * nx;                 /* nu x nu */
  double* tmp = R + nu * nu;               /* ncol */
  double* cw = tmp + ncol;                 /* casadi work */
  casadi_int* ciw = rb_iw(cw);
  rb_int k, i, j, c, m;
  /* 1. linearise each interval */
  for (k = 0; k < N; ++k) {
    double* o = st + k * per;
    const double* arg[3] = {X + k * nx, U + k * nu, P + k * np};
    double* res[6] = {o, o + nx, o + nx + nx * nx, o + nx + nx * nx + nx * nu,
                      o + nx + nx * nx + nx * nu + nr, o + nx + nx * nx + nx * nu + nr + nr * nx};
    if (rb_stage(arg, res, ciw, cw, 0)) return 1;
  }
  {
    const double* arg[2] = {X + N * nx, P + N * np};
    double* res[2] = {tN, tN + nrN};
    if (rb_term(arg, res, ciw, cw, 0)) return 2;
  }
#ifdef RB_HAS_INIT
  {
    const double* arg[2] = {X, P0};
    double* res[2] = {t0, t0 + nr0};
    if (rb_init(arg, res, ciw, cw, 0)) return 3;
  }
#endif
#define XN(k) (st + (k) * per)
#define AM(k) (st + (k) * per + nx)
#define BM(k) (st + (k) * per + nx + nx * nx)
#define RV(k) (st + (k) * per + nx + nx * nx + nx * nu)
#define JX(k) (st + (k) * per + nx + nx * nx + nx * nu + nr)
#define JU(k) (st + (k) * per + nx + nx * nx + nx * nu + nr + nr * nx)
#define GK(k) (G + (k) * nx * ncol)
  /* 2. forward sensitivities G_k (row-major nx x ncol) and offsets gx_k */
  memset(G, 0, sizeof(double) * (N + 1) * nx * ncol);
  memset(gx, 0, sizeof(double) * (N + 1) * nx);
  for (i = 0; i < nx; ++i) GK(0)[i * ncol + i] = 1.0;
  for (k = 0; k < N; ++k) {
    const double* A = AM(k);
    const double* B = BM(k);
    const rb_int cols = nx + k * nu;
    double* Gp = GK(k);
    double* Gq = GK(k + 1);
    for (i = 0; i < nx; ++i) {
      double* row = Gq + i * ncol;
      for (m = 0; m < nx; ++m) {
        const double a = CM(A, i, m, nx);
        if (a != 0.0) {
          const double* prow = Gp + m * ncol;
          for (c = 0; c < cols; ++c) row[c] += a * prow[c];
        }
      }
      for (j = 0; j < nu; ++j) row[cols + j] = CM(B, i, j, nx);
      {
        double s = XN(k)[i] - X[(k + 1) * nx + i];
        for (m = 0; m < nx; ++m) s += CM(A, i, m, nx) * gx[k * nx + m];
        gx[(k + 1) * nx + i] = s;
      }
    }
  }
  /* residual offsets rho_k = r_k + Jx_k gx_k */
  for (k = 0; k < N; ++k) {
    const double* J = JX(k);
    for (i = 0; i < nr; ++i) {
      double s = RV(k)[i];
      for (m = 0; m < nx; ++m) s += CM(J, i, m, nr) * gx[k * nx + m];
      rho[k * nr + i] = s;
    }
  }
  for (i = 0; i < nrN; ++i) {
    double s = tN[i];
    for (m = 0; m < nx; ++m) s += CM(tN + nrN, i, m, nrN) * gx[N * nx + m];
    rhoN[i] = s;
    rNout[i] = tN[i];
  }
  /* JN G_N */
  for (i = 0; i < nrN; ++i)
    for (c = 0; c < ncol; ++c) {
      double s = 0.0;
      for (m = 0; m < nx; ++m) s += CM(tN + nrN, i, m, nrN) * GK(N)[m * ncol + c];
      JNG[i * ncol + c] = s;
    }
  /* 3. backward recursion: Y_k = W_k G_k + A_k' Y_{k+1}, lam_k = Jx_k' rho_k + A_k' lam_{k+1} */
  memset(H, 0, sizeof(double) * ncol * ncol);
  memset(g, 0, sizeof(double) * ncol);
  for (k = N; k >= 0; --k) {
    const rb_int cols = nx + k * nu;
    const double* J;
    const double* rr;
    rb_int nrk;
    if (k == N) { J = tN + nrN; rr = rhoN; nrk = nrN; }
    else { J = JX(k); rr = rho + k * nr; nrk = nr; }
    /* W = J'J (+ init residual at k = 0) */
    for (i = 0; i < nx; ++i)
      for (j = 0; j < nx; ++j) {
        double s = 0.0;
        for (m = 0; m < nrk; ++m) s += CM(J, m, i, nrk) * CM(J, m, j, nrk);
        W[i * nx + j] = s;
      }
    for (i = 0; i < nx; ++i) {
      double s = 0.0;
      for (m = 0; m < nrk; ++m) s += CM(J, m, i, nrk) * rr[m];
      lamn[i] = s;
    }
#ifdef RB_HAS_INIT
    if (k == 0) {
      const double* J0 = t0 + nr0;
      for (i = 0; i < nx; ++i) {
        for (j = 0; j < nx; ++j) {
          double s = 0.0;
          for (m = 0; m < nr0; ++m) s += CM(J0, m, i, nr0) * CM(J0, m, j, nr0);
          W[i * nx + j] += s;
        }
        {
          double s = 0.0;
          for (m = 0; m < nr0; ++m) s += CM(J0, m, i, nr0) * t0[m];
          lamn[i] += s;
        }
      }
    }
#endif
    for (i = 0; i < nx; ++i) {
      double* yrow = Yn + i * ncol;
      for (c = 0; c < cols; ++c) yrow[c] = 0.0;
      for (m = 0; m < nx; ++m) {
        const double w = W[i * nx + m];
        if (w != 0.0) {
          const double* grow = GK(k) + m * ncol;
          for (c = 0; c < cols; ++c) yrow[c] += w * grow[c];
        }
      }
      if (k < N) {
        const double* A = AM(k);
        for (m = 0; m < nx; ++m) {
          const double a = CM(A, m, i, nx); /* (A')_{i m} */
          if (a != 0.0) {
            const double* yr = Y + m * ncol;
            for (c = 0; c < cols; ++c) yrow[c] += a * yr[c];
          }
          lamn[i] += a * lam[m];
        }
      }
    }
    if (k >= 1) {
      /* rows of block k (= u_{k-1}): H[blk, :cols] = B_{k-1}' Y_k ; + S G_{k-1} ; + R */
      const rb_int kk = k - 1;
      const double* B = BM(kk);
      const double* Ju = JU(kk);
      const double* Jx = JX(kk);
      const rb_int r0 = nx + kk * nu;
      for (i = 0; i < nu; ++i) {
        double* hrow = H + (r0 + i) * ncol;
        for (m = 0; m < nx; ++m) {
          const double b = CM(B, m, i, nx);
          if (b != 0.0) {
            const double* yr = Yn + m * ncol;
            for (c = 0; c < cols; ++c) hrow[c] += b * yr[c];
          }
        }
        /* S = Ju' Jx (nu x nx) */
        for (m = 0; m < nx; ++m) {
          double s = 0.0;
          for (j = 0; j < nr; ++j) s += CM(Ju, j, i, nr) * CM(Jx, j, m, nr);
          S[i * nx + m] = s;
        }
        for (m = 0; m < nx; ++m) {
          const double s = S[i * nx + m];
          if (s != 0.0) {
            const double* grow = GK(kk) + m * ncol;
            for (c = 0; c < r0; ++c) hrow[c] += s * grow[c];
          }
        }
        for (j = 0; j < nu; ++j) {
          double s = 0.0;
          for (m = 0; m < nr; ++m) s += CM(Ju, m, i, nr) * CM(Ju, m, j, nr);
          hrow[r0 + j] += s;
        }
        /* gradient of block k: B' lam_k + Ju' rho_{k-1} */
        {
          double s = 0.0;
          for (m = 0; m < nx; ++m) s += CM(B, m, i, nx) * lamn[m];
          for (m = 0; m < nr; ++m) s += CM(Ju, m, i, nr) * rho[kk * nr + m];
          g[r0 + i] = s;
        }
      }
    } else {
      for (i = 0; i < nx; ++i) {
        for (c = 0; c < nx; ++c) H[i * ncol + c] = Yn[i * ncol + c];
        g[i] = lamn[i];
      }
    }
    { double* t = Y; Y = Yn; Yn = t; }
    { double* t = lam; lam = lamn; lamn = t; }
  }
  /* input-rate residual W (u_k - u_{k-1}), u_{-1} = UP */
  if (Wdu) {
    for (k = 0; k < N; ++k) {
      const rb_int rk = nx + k * nu;
      for (i = 0; i < nu; ++i) {
        const double w2 = Wdu[i] * Wdu[i];
        const double prev = (k == 0) ? UP[i] : U[(k - 1) * nu + i];
        const double dbar = Wdu[i] * (U[k * nu + i] - prev);
        H[(rk + i) * ncol + rk + i] += w2;
        g[rk + i] += Wdu[i] * dbar;
        if (k > 0) {
          const rb_int rp = rk - nu;
          H[(rp + i) * ncol + rp + i] += w2;
          H[(rk + i) * ncol + rp + i] -= w2;
          g[rp + i] -= Wdu[i] * dbar;
        }
      }
    }
  }
  /* symmetrise from the lower triangle */
  for (i = 0; i < ncol; ++i)
    for (j = i + 1; j < ncol; ++j) H[i * ncol + j] = H[j * ncol + i];
  return 0;
}

/* Decision-space blocks: off = nx - nfree. Hd (nw, nw), gd (nw), Fx (nw, nx), JNTd (nw, nrN). */
void roboat_decision_blocks(const rb_int* d, const double* H, const double* g, const double* JNG,
                            double* Hd, double* gd, double* Fx, double* JNTd) {
  const rb_int nx = d[0], nu = d[1], N = d[2], nrN = d[5], nfree = d[8];
  const rb_int ncol = nx + N * nu, off = nx - nfree, nw = ncol - off;
  rb_int i, j;
  for (i = 0; i < nw; ++i) {
    for (j = 0; j < nw; ++j) Hd[i * nw + j] = H[(off + i) * ncol + off + j];
    gd[i] = g[off + i];
    if (off) for (j = 0; j < nx; ++j) Fx[i * nx + j] = H[(off + i) * ncol + j];
    for (j = 0; j < nrN; ++j) JNTd[i * nrN + j] = JNG[j * ncol + off + i];
  }
}

/* Cholesky of the m x m SPD matrix A (row-major, in place, lower). 0 on success. */
static int rb_chol(rb_int m, double* A) {
  rb_int i, j, k;
  for (j = 0; j < m; ++j) {
    double s = A[j * m + j];
    for (k = 0; k < j; ++k) s -= A[j * m + k] * A[j * m + k];
    if (!(s > 1e-300)) return 1;
    s = sqrt(s);
    A[j * m + j] = s;
    for (i = j + 1; i < m; ++i) {
      double t = A[i * m + j];
      for (k = 0; k < j; ++k) t -= A[i * m + k] * A[j * m + k];
      A[i * m + j] = t / s;
    }
  }
  return 0;
}

static void rb_chol_solve(rb_int m, const double* L, double* b) {
  rb_int i, k;
  for (i = 0; i < m; ++i) {
    double t = b[i];
    for (k = 0; k < i; ++k) t -= L[i * m + k] * b[k];
    b[i] = t / L[i * m + i];
  }
  for (i = m - 1; i >= 0; --i) {
    double t = b[i];
    for (k = i + 1; k < m; ++k) t -= L[k * m + i] * b[k];
    b[i] = t / L[i * m + i];
  }
}

/* Box-constrained convex QP: min 1/2 w'Hw + f'w, lb <= w <= ub (primal active set from a
 * feasible start, warm-started by act: -1 at lower, +1 at upper, 0 free). Returns the
 * number of iterations (>= 1), or -1 (iteration limit), -2 (H not positive definite),
 * -3 (infeasible bounds). work: n*n + 2n doubles, iwork: n ints. */
int roboat_boxqp(rb_int n, const double* H, const double* f, const double* lb, const double* ub,
                 double* w, int* act, double* work, int* iwork, const double* Lpre,
                 const int* frpre, int nfpre) {
  double* L = work;
  double* rhs = L + n * n;
  double* gr = rhs + n;
  int* fr = iwork;
  rb_int i, j, it, nf, maxit = 4 * n + 20;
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
    for (i = 0; i < n; ++i) if (act[i] == 0) fr[nf++] = (int)i;
    if (nf > 0) {
      /* Newton point of the free variables with the active ones fixed */
      /* the factor of the free block computed at preparation, if the free set is that one */
      int reuse = (it == 1 && Lpre && nfpre == nf);
      for (i = 0; reuse && i < nf; ++i) if (frpre[i] != fr[i]) reuse = 0;
      for (i = 0; i < nf; ++i) {
        double t = -f[fr[i]];
        for (j = 0; j < n; ++j) if (act[j] != 0) t -= H[fr[i] * n + j] * w[j];
        rhs[i] = t;
        if (!reuse) for (j = 0; j < nf; ++j) L[i * nf + j] = H[fr[i] * n + fr[j]];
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
      for (i = 0; i < n; ++i) {
        if (act[i] == 0 || lb[i] == ub[i]) continue;
        double t = f[i];
        for (j = 0; j < n; ++j) t += H[i * n + j] * w[j];
        gr[i] = t;
        /* at lower: optimal if gradient >= 0; at upper: if gradient <= 0 */
        const double v = act[i] < 0 ? -t : t;
        if (v > tol && v > viol) { viol = v; worst = i; }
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
    t = f[i];
    for (j = 0; j < n; ++j) t += H[i * n + j] * w[j];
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
  const rb_int nx = d[0], nu = d[1], N = d[2], np = d[3], nrN = d[5], nfree = d[8];
  const rb_int ncol = nx + N * nu, off = nx - nfree, nw = ncol - off;
  double* gv = work;
  double* rn = gv + nw;
  double* qw = rn + nrN;
  rb_int i, j;
  for (i = 0; i < nw; ++i) gv[i] = gd[i];
  if (dx0)
    for (i = 0; i < nw; ++i) {
      double t = 0.0;
      for (j = 0; j < nx; ++j) t += Fx[i * nx + j] * dx0[j];
      gv[i] += t;
    }
  if (use_term) {
    if (roboat_term(d, X + N * nx, P + N * np, rn, qw)) return -10;
    for (j = 0; j < nrN; ++j) rn[j] -= rNold[j];
    for (i = 0; i < nw; ++i) {
      double t = 0.0;
      for (j = 0; j < nrN; ++j) t += JNTd[i * nrN + j] * rn[j];
      gv[i] += t;
    }
  }
  for (i = 0; i < nw; ++i) dw[i] = 0.0;
  {
    int rc = roboat_boxqp(nw, Hd, gv, lb, ub, dw, act, qw, iwork, Lpre, frpre, nfpre ? *nfpre : -1);
    if (rc < 0) return rc;
    for (i = 0; i < nw; ++i) if (!(dw[i] == dw[i]) || dw[i] > 1e300 || dw[i] < -1e300) return -4;
    for (i = 0; i < nx; ++i) {
      const double* grow = G + (N * nx + i) * ncol;
      double t = gx[N * nx + i];
      for (j = 0; j < nw; ++j) t += grow[off + j] * dw[j];
      if (dx0) for (j = 0; j < nx; ++j) t += grow[j] * dx0[j];
      dxN[i] = t;
    }
    return rc;
  }
}


/* One shooting interval: xn = F(x, u, p). work: roboat_work_size doubles. */
int roboat_dyn(const rb_int* d, const double* x, const double* u, const double* p, double* xn,
               double* work) {
  const rb_int nx = d[0], nu = d[1], nr = d[4];
  double* o = work;
  double* cw = work + nx + nx * nx + nx * nu + nr + nr * nx + nr * nu;
  const double* arg[3] = {x, u, p};
  double* res[6] = {xn, o, o + nx * nx, o + nx * nx + nx * nu, o + nx * nx + nx * nu + nr,
                    o + nx * nx + nx * nu + nr + nr * nx};
  return rb_stage(arg, res, rb_iw(cw), cw, 0);
}

/* Terminal residual only: r = rN(x, p). */
int roboat_term(const rb_int* d, const double* x, const double* p, double* r, double* work) {
  const rb_int nx = d[0], nrN = d[5];
  double* cw = work + nrN * nx + 8;
  const double* arg[2] = {x, p};
  double* res[2] = {r, work};
  return rb_term(arg, res, rb_iw(cw), cw, 0);
}

/* Finish the deferred iterate update of the last feedback and shift the horizon by one
 * interval (the RTI warm start), all on the kernel's buffers:
 *   x_k += G_k[:, off:] dw + gx_k (+ G_k[:, :nx] dx0),  k < N   (x_N was updated at feedback)
 *   u_k += du_k, k >= 1                                          (u_0 likewise)
 *   then x, u, p, act move up one row; the last x is xlast (if given) else F(x_{N-1}, u_{N-1}, p_{N-1}).
 * has_pending: 0 = no update to apply. */
int roboat_shift(const rb_int* d, double* X, double* U, double* P, const double* G,
                 const double* gx, const double* dw, const double* dx0, int has_pending,
                 int do_shift, int* act, const double* xlast, double* work) {
  const rb_int nx = d[0], nu = d[1], N = d[2], np = d[3], nfree = d[8];
  const rb_int ncol = nx + N * nu, off = nx - nfree, nw = ncol - off;
  rb_int k, i, j;
  if (has_pending) {
    for (k = 0; k < N; ++k)
      for (i = 0; i < nx; ++i) {
        const double* grow = G + (k * nx + i) * ncol;
        double t = gx[k * nx + i];
        for (j = 0; j < nw; ++j) t += grow[off + j] * dw[j];
        if (dx0) for (j = 0; j < nx; ++j) t += grow[j] * dx0[j];
        X[k * nx + i] += t;
      }
    for (k = 1; k < N; ++k)
      for (i = 0; i < nu; ++i) U[k * nu + i] += dw[nfree + k * nu + i];
  }
  if (!do_shift) return 0;
  memmove(X, X + nx, sizeof(double) * N * nx);
  if (nu) memmove(U, U + nu, sizeof(double) * (N - 1) * nu);
  memmove(P, P + np, sizeof(double) * N * np);
  if (nu && act) {
    memmove(act + nfree, act + nfree + nu, sizeof(int) * (N - 1) * nu);
  }
  if (xlast) {
    for (i = 0; i < nx; ++i) X[N * nx + i] = xlast[i];
  } else {
    return roboat_dyn(d, X + (N - 1) * nx, U + (N - 1) * nu, P + (N - 1) * np, X + N * nx, work);
  }
  return 0;
}

/* QP bounds of the decision variables from the box bounds and the iterate. */
void roboat_bounds(const rb_int* d, const double* X, const double* U, const double* lbx0,
                   const double* ubx0, const double* lbu, const double* ubu, double* lb, double* ub) {
  const rb_int nx = d[0], nu = d[1], N = d[2], nfree = d[8];
  rb_int k, i;
  for (i = 0; i < nfree; ++i) { lb[i] = lbx0[i] - X[i]; ub[i] = ubx0[i] - X[i]; }
  for (k = 0; k < N; ++k)
    for (i = 0; i < nu; ++i) {
      lb[nfree + k * nu + i] = lbu[i] - U[k * nu + i];
      ub[nfree + k * nu + i] = ubu[i] - U[k * nu + i];
    }
}

/* Preparation in one call: linearise/condense, decision blocks, QP bounds. */
int roboat_prepare_full(const rb_int* d, const double* X, const double* U, const double* P,
                        const double* P0, const double* UP, const double* Wdu,
                        double* H, double* g, double* JNG, double* rNout, double* G, double* gx,
                        double* work, double* Hd, double* gd, double* Fx, double* JNTd,
                        const double* lbx0, const double* ubx0, const double* lbu,
                        const double* ubu, double* lb, double* ub, int* act, double* Lpre,
                        int* frpre, int* nfpre) {
  const rb_int nx = d[0], nu = d[1], N = d[2], nfree = d[8];
  const rb_int nw = nfree + N * nu;
  rb_int i, j;
  int nf = 0;
  int rc = roboat_prepare(d, X, U, P, P0, UP, Wdu, H, g, JNG, rNout, G, gx, work);
  if (rc) return rc;
  roboat_decision_blocks(d, H, g, JNG, Hd, gd, Fx, JNTd);
  roboat_bounds(d, X, U, lbx0, ubx0, lbu, ubu, lb, ub);
  /* factor the free block of the warm-start active set now, off the latency path */
  for (i = 0; i < nw; ++i) {
    if (lb[i] == ub[i]) act[i] = -1;
    if (act[i] == 0) frpre[nf++] = (int)i;
  }
  for (i = 0; i < nf; ++i)
    for (j = 0; j < nf; ++j) Lpre[i * nf + j] = Hd[frpre[i] * nw + frpre[j]];
  *nfpre = rb_chol(nf, Lpre) ? -1 : nf;
  (void)nx;
  return 0;
}

/* Moving-horizon shift of an estimator: apply the pending update, keep x_1 as the arrival
 * prior (P0[0:nx]), predict one interval past the window with zero disturbance, shift, and
 * clear the new last stage's parameters from column c0 on (no data yet). */
int roboat_mhe_shift(const rb_int* d, double* X, double* U, double* P, double* P0,
                     const double* G, const double* gx, const double* dw, int has_pending,
                     int* act, rb_int c0, double* zeros_u, double* xlast, double* work) {
  const rb_int nx = d[0], N = d[2], np = d[3];
  rb_int i;
  int rc = roboat_shift(d, X, U, P, G, gx, dw, 0, has_pending, 0, act, 0, work);
  if (rc) return rc;
  for (i = 0; i < nx; ++i) P0[i] = X[nx + i];
  rc = roboat_dyn(d, X + N * nx, zeros_u, P + N * np, xlast, work);
  if (rc) return rc;
  rc = roboat_shift(d, X, U, P, G, gx, dw, 0, 0, 1, act, xlast, work);
  if (rc) return rc;
  for (i = 0; i < d[1]; ++i) U[(N - 1) * d[1] + i] = 0.0;
  for (i = c0; i < np; ++i) P[N * np + i] = 0.0;
  return 0;
}

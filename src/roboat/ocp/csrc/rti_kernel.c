/* roboat RTI kernel: linearise every shooting interval (CasADi-generated rb_stage /
 * rb_term / rb_init), eliminate the states (forward sensitivities G_k), form the dense
 * Gauss-Newton QP over w = [dx0; du_0; ...; du_{N-1}] with an O(N^2) backward recursion,
 * and solve it with a warm-started box-constrained active-set method.
 *
 * The generator defines the dimensions as compile-time constants (RB_D0..RB_D8: one
 * library per OCP structure), so every small loop has a known trip count and the
 * per-column products below are fixed-size vector operations.
 *
 * Layout: X (N+1, nx), U (N, nu), P (N+1, np) row-major; outputs H (ncol, ncol) and
 * JNG (nrN, ncol) row-major, g (ncol), gx (N+1, nx), and the sensitivities G stored by
 * columns: G[k][c][0:NXP] is column c of G_k (nx entries, zero-padded to NXP), the layout
 * in which G_{k+1} = A_k G_k and Y_k = W_k G_k + A_k' Y_{k+1} are column-wise mat-vecs.
 * CasADi outputs are column-major and read through CM(). This file is appended to the
 * generated code of the stage functions.
 */
#include <string.h>
#include <math.h>
/* RB_OCP_H_TEXT */

typedef long long rb_int;

#ifndef RB_D8
#error "rti_kernel.c needs the dimensions RB_D0..RB_D8 (defined by roboat.codegen)"
#endif
#define NX ((rb_int)RB_D0)
#define NU ((rb_int)RB_D1)
#define N_ ((rb_int)RB_D2)
#define NP ((rb_int)RB_D3)
#define NR ((rb_int)RB_D4)
#define NRN ((rb_int)RB_D5)
#define NR0 ((rb_int)RB_D6)
#define NFREE ((rb_int)RB_D8)
#if RB_D8 != 0 && RB_D8 != RB_D0
#error "the initial state is either fixed (nfree = 0) or free (nfree = nx)"
#endif
#define NCOL (NX + N_ * NU)
#define NW (NCOL - (NX - NFREE))
#define OFF (NX - NFREE)
#define NXP (((RB_D0) + 3) / 4 * 4)
#define NUP ((RB_D1) > 0 ? ((RB_D1) + 3) / 4 * 4 : 4)
#define RB_PER (NX + NX * NX + NX * NU + NR + NR * NX + NR * NU)

int rb_stage(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int rb_stage_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
int rb_term(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int rb_term_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
#ifdef RB_HAS_INIT
int rb_init(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int rb_init_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
#endif
#ifdef RB_HAS_ARRIVAL /* generated from roboat.ocp.rti_functions.arrival_function */
int rb_arrival(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int rb_arrival_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);
#endif

/* Dot product; the pragma lets the compiler vectorise the sum (-fopenmp-simd). */
static inline double rb_dot(rb_int n, const double* a, const double* b) {
  double s = 0.0;
  rb_int k;
#pragma omp simd reduction(+:s)
  for (k = 0; k < n; ++k) s += a[k] * b[k];
  return s;
}

rb_int roboat_nxp(void) { return NXP; }

/* dims: nx, nu, N, np, nr, nrN, nr0, np0, nfree (compile-time: RB_D0..RB_D8) */
rb_int roboat_work_size(const rb_int* d) {
  casadi_int a, r, iw, w, tot_iw = 0, tot_w = 0;
  (void)d;
  rb_stage_work(&a, &r, &iw, &w); if (iw > tot_iw) tot_iw = iw; if (w > tot_w) tot_w = w;
  rb_term_work(&a, &r, &iw, &w); if (iw > tot_iw) tot_iw = iw; if (w > tot_w) tot_w = w;
#ifdef RB_HAS_INIT
  rb_init_work(&a, &r, &iw, &w); if (iw > tot_iw) tot_iw = iw; if (w > tot_w) tot_w = w;
#endif
#ifdef RB_HAS_ARRIVAL
  rb_arrival_work(&a, &r, &iw, &w); if (iw > tot_iw) tot_iw = iw; if (w > tot_w) tot_w = w;
#endif
  /* per stage: xn, A, B, r, Jx, Ju ; plus Y (2 x ncol x NXP), lam (2 NXP), rho, casadi work */
  return N_ * RB_PER + (NRN + NRN * NX) + (NR0 + NR0 * NX) + 2 * NCOL * NXP + 2 * NXP
         + N_ * NR + NRN + NCOL + (rb_int)tot_w + (rb_int)tot_iw + 64;
}

int roboat_term(const rb_int* d, const double* x, const double* p, double* r, double* work);

static casadi_int* rb_iw(double* cw) {
  casadi_int a, r, iw, w, tot_w = 0;
  rb_stage_work(&a, &r, &iw, &w); if (w > tot_w) tot_w = w;
  rb_term_work(&a, &r, &iw, &w); if (w > tot_w) tot_w = w;
#ifdef RB_HAS_INIT
  rb_init_work(&a, &r, &iw, &w); if (w > tot_w) tot_w = w;
#endif
#ifdef RB_HAS_ARRIVAL
  rb_arrival_work(&a, &r, &iw, &w); if (w > tot_w) tot_w = w;
#endif
  return (casadi_int*)(cw + tot_w);
}

/* defined in rti_qp.c (same translation unit) */
static int rb_chol(rb_int m, double* A);

#define CM(M, i, j, ld) ((M)[(i) + (j) * (ld)]) /* column-major access */

/* y[0:NXP] += sum_m M[m][0:NXP] * x[m]  (M: NX padded columns) */
static inline void rb_mv_acc(const double (*M)[NXP], const double* x, double* y) {
  rb_int m, i;
  for (m = 0; m < NX; ++m) {
    const double s = x[m];
    for (i = 0; i < NXP; ++i) y[i] += M[m][i] * s;
  }
}

/* Indices of the nonzero columns M[m] (m < NX, w entries each): most stages' weight,
 * cross-weight and input matrices have whole zero columns (unmeasured or unweighted
 * states, inputs that act on a few states), which the products below then skip. */
static rb_int rb_nzcols(const double* M, rb_int w, int* idx) {
  rb_int m, i, n = 0;
  for (m = 0; m < NX; ++m) {
    int nz = 0;
    for (i = 0; i < w; ++i) nz |= M[m * w + i] != 0.0;
    if (nz) idx[n++] = (int)m;
  }
  return n;
}

/* Linearise every interval, the terminal and the arrival residual into work. */
static int rb_eval(const double* X, const double* U, const double* P, const double* P0,
                   double* work) {
  double* st = work;
  double* tN = st + N_ * RB_PER;
  double* t0 = tN + NRN + NRN * NX;
  double* cw = t0 + NR0 + NR0 * NX + 2 * NCOL * NXP + 2 * NXP + N_ * NR + NRN + NCOL;
  casadi_int* ciw = rb_iw(cw);
  rb_int k;
  (void)P0; (void)t0;
  for (k = 0; k < N_; ++k) {
    double* o = st + k * RB_PER;
    const double* arg[3] = {X + k * NX, U + k * NU, P + k * NP};
    double* res[6] = {o, o + NX, o + NX + NX * NX, o + NX + NX * NX + NX * NU,
                      o + NX + NX * NX + NX * NU + NR, o + NX + NX * NX + NX * NU + NR + NR * NX};
    if (rb_stage(arg, res, ciw, cw, 0)) return 1;
  }
  {
    const double* arg[2] = {X + N_ * NX, P + N_ * NP};
    double* res[2] = {tN, tN + NRN};
    if (rb_term(arg, res, ciw, cw, 0)) return 2;
  }
#ifdef RB_HAS_INIT
  {
    const double* arg[2] = {X, P0};
    double* res[2] = {t0, t0 + NR0};
    if (rb_init(arg, res, ciw, cw, 0)) return 3;
  }
#endif
  return 0;
}

/* Condense the linearisation in work (rb_eval) into the dense QP data. */
static int rb_condense(const double* X, const double* U, const double* UP, const double* Wdu,
                       double* H, double* g, double* JNG, double* rNout, double* G, double* gx,
                       double* work) {
  double* st = work;                       /* stage outputs */
  double* tN = st + N_ * RB_PER;           /* rN, JN */
  double* t0 = tN + NRN + NRN * NX;        /* r0, J0 */
  double* Y = t0 + NR0 + NR0 * NX;         /* ncol x NXP: column c of Y_k at Y + c NXP */
  double* Yn = Y + NCOL * NXP;
  double* lam = Yn + NCOL * NXP;
  double* lamn = lam + NXP;
  double* rho = lamn + NXP;                /* N x nr, then nrN */
  double* rhoN = rho + N_ * NR;
  double Ap[NX][NXP], Wp[NX][NXP], Btp[NX][NUP], Sp[NX][NUP];
  int nzw_idx[NX], nzb_idx[NX], nzs_idx[NX];
  rb_int k, i, j, c, m, z, nzw, nzb, nzs;
  (void)t0;
#define XN(k) (st + (k) * RB_PER)
#define AM(k) (st + (k) * RB_PER + NX)
#define BM(k) (st + (k) * RB_PER + NX + NX * NX)
#define RV(k) (st + (k) * RB_PER + NX + NX * NX + NX * NU)
#define JX(k) (st + (k) * RB_PER + NX + NX * NX + NX * NU + NR)
#define JU(k) (st + (k) * RB_PER + NX + NX * NX + NX * NU + NR + NR * NX)
#define GC(k, c) (G + ((k) * NCOL + (c)) * NXP) /* column c of G_k (NXP entries) */
  /* 2. forward sensitivities G_k (column-major, padded) and offsets gx_k; columns at and
   * beyond nx + k nu of G_k are never written (zero from allocation) */
  for (c = 0; c < NX; ++c) {
    for (i = 0; i < NXP; ++i) GC(0, c)[i] = 0.0;
    GC(0, c)[c] = 1.0;
  }
  for (i = 0; i < NX; ++i) gx[i] = 0.0;
  for (k = 0; k < N_; ++k) {
    const double* A = AM(k);
    const double* B = BM(k);
    const rb_int cols = NX + k * NU;
    for (m = 0; m < NX; ++m) {
      for (i = 0; i < NX; ++i) Ap[m][i] = CM(A, i, m, NX);
      for (i = NX; i < NXP; ++i) Ap[m][i] = 0.0;
    }
    for (c = 0; c < cols; ++c) {
      double y[NXP] = {0};
      rb_mv_acc(Ap, GC(k, c), y);
      for (i = 0; i < NXP; ++i) GC(k + 1, c)[i] = y[i];
    }
    for (j = 0; j < NU; ++j) {
      double* col = GC(k + 1, cols + j);
      for (i = 0; i < NX; ++i) col[i] = CM(B, i, j, NX);
      for (i = NX; i < NXP; ++i) col[i] = 0.0;
    }
    for (i = 0; i < NX; ++i) {
      double s = XN(k)[i] - X[(k + 1) * NX + i];
      for (m = 0; m < NX; ++m) s += CM(A, i, m, NX) * gx[k * NX + m];
      gx[(k + 1) * NX + i] = s;
    }
  }
  /* residual offsets rho_k = r_k + Jx_k gx_k */
  for (k = 0; k < N_; ++k) {
    const double* J = JX(k);
    for (i = 0; i < NR; ++i) {
      double s = RV(k)[i];
      for (m = 0; m < NX; ++m) s += CM(J, i, m, NR) * gx[k * NX + m];
      rho[k * NR + i] = s;
    }
  }
  for (i = 0; i < NRN; ++i) {
    double s = tN[i];
    for (m = 0; m < NX; ++m) s += CM(tN + NRN, i, m, NRN) * gx[N_ * NX + m];
    rhoN[i] = s;
    rNout[i] = tN[i];
  }
  /* JN G_N (row-major nrN x ncol) */
  for (c = 0; c < NCOL; ++c) {
    const double* gc = GC(N_, c);
    for (i = 0; i < NRN; ++i) {
      double s = 0.0;
      for (m = 0; m < NX; ++m) s += CM(tN + NRN, i, m, NRN) * gc[m];
      JNG[i * NCOL + c] = s;
    }
  }
  /* 3. backward recursion: Y_k = W_k G_k + A_k' Y_{k+1}, lam_k = Jx_k' rho_k + A_k' lam_{k+1};
   * block row k-1 of H (u_{k-1}) = B_{k-1}' Y_k + S_{k-1} G_{k-1} + R_{k-1} */
  memset(H, 0, sizeof(double) * NCOL * NCOL);
  for (k = N_; k >= 0; --k) {
    const rb_int cols = NX + k * NU;
    const double* J;
    const double* rr;
    rb_int nrk;
    if (k == N_) { J = tN + NRN; rr = rhoN; nrk = NRN; }
    else { J = JX(k); rr = rho + k * NR; nrk = NR; }
    /* W = J'J (+ arrival residual at k = 0), symmetric: columns = rows */
    for (i = 0; i < NX; ++i) {
      for (j = 0; j <= i; ++j) {
        double s = 0.0;
        for (m = 0; m < nrk; ++m) s += CM(J, m, i, nrk) * CM(J, m, j, nrk);
        Wp[i][j] = s;
        Wp[j][i] = s;
      }
      for (j = NX; j < NXP; ++j) Wp[i][j] = 0.0;
      {
        double s = 0.0;
        for (m = 0; m < nrk; ++m) s += CM(J, m, i, nrk) * rr[m];
        lamn[i] = s;
      }
    }
#ifdef RB_HAS_INIT
    if (k == 0) {
      const double* J0 = t0 + NR0;
      for (i = 0; i < NX; ++i) {
        for (j = 0; j < NX; ++j) {
          double s = 0.0;
          for (m = 0; m < NR0; ++m) s += CM(J0, m, i, NR0) * CM(J0, m, j, NR0);
          Wp[j][i] += s;
        }
        {
          double s = 0.0;
          for (m = 0; m < NR0; ++m) s += CM(J0, m, i, NR0) * t0[m];
          lamn[i] += s;
        }
      }
    }
#endif
    nzw = rb_nzcols(&Wp[0][0], NXP, nzw_idx);
    if (k < N_) {
      const double* A = AM(k);
      /* (A')[:, m] = row m of A */
      for (m = 0; m < NX; ++m) {
        for (i = 0; i < NX; ++i) Ap[m][i] = CM(A, m, i, NX);
        for (i = NX; i < NXP; ++i) Ap[m][i] = 0.0;
      }
      for (i = 0; i < NX; ++i) {
        double s = 0.0;
        for (m = 0; m < NX; ++m) s += CM(A, m, i, NX) * lam[m];
        lamn[i] += s;
      }
      for (c = 0; c < cols; ++c) {
        double y1[NXP] = {0}, y2[NXP] = {0};
        const double* gc = GC(k, c);
        for (z = 0; z < nzw; ++z) {
          const rb_int mm = nzw_idx[z];
          const double sc = gc[mm];
          for (i = 0; i < NXP; ++i) y1[i] += Wp[mm][i] * sc;
        }
        rb_mv_acc(Ap, Y + c * NXP, y2);
        for (i = 0; i < NXP; ++i) Yn[c * NXP + i] = y1[i] + y2[i];
      }
    } else {
      for (c = 0; c < cols; ++c) {
        double y[NXP] = {0};
        const double* gc = GC(k, c);
        for (z = 0; z < nzw; ++z) {
          const rb_int mm = nzw_idx[z];
          const double sc = gc[mm];
          for (i = 0; i < NXP; ++i) y[i] += Wp[mm][i] * sc;
        }
        for (i = 0; i < NXP; ++i) Yn[c * NXP + i] = y[i];
      }
    }
    if (k >= 1) {
      const rb_int kk = k - 1;
      const double* B = BM(kk);
      const double* Ju = JU(kk);
      const double* Jx = JX(kk);
      const rb_int r0 = NX + kk * NU;
      for (m = 0; m < NX; ++m) {
        for (i = 0; i < NU; ++i) {
          double s = 0.0;
          for (j = 0; j < NR; ++j) s += CM(Ju, j, i, NR) * CM(Jx, j, m, NR);
          Btp[m][i] = CM(B, m, i, NX);
          Sp[m][i] = s; /* S = Ju' Jx (nu x nx), stored by columns */
        }
        for (i = NU; i < NUP; ++i) { Btp[m][i] = 0.0; Sp[m][i] = 0.0; }
      }
      nzb = rb_nzcols(&Btp[0][0], NUP, nzb_idx);
      nzs = rb_nzcols(&Sp[0][0], NUP, nzs_idx);
      for (c = 0; c < cols; ++c) {
        /* two independent accumulations (the sums are short and latency-bound) */
        double h1[NUP] = {0}, h2[NUP] = {0};
        const double* yc = Yn + c * NXP;
        const double* gc = GC(kk, c); /* zero from column r0 on */
        for (z = 0; z < nzb; ++z) {
          const rb_int mm = nzb_idx[z];
          const double sc = yc[mm];
          for (i = 0; i < NUP; ++i) h1[i] += Btp[mm][i] * sc;
        }
        for (z = 0; z < nzs; ++z) {
          const rb_int mm = nzs_idx[z];
          const double sc = gc[mm];
          for (i = 0; i < NUP; ++i) h2[i] += Sp[mm][i] * sc;
        }
        for (i = 0; i < NU; ++i) H[(r0 + i) * NCOL + c] = h1[i] + h2[i];
      }
      for (i = 0; i < NU; ++i) {
        double* hrow = H + (r0 + i) * NCOL;
        for (j = 0; j < NU; ++j) {
          double s = 0.0;
          for (m = 0; m < NR; ++m) s += CM(Ju, m, i, NR) * CM(Ju, m, j, NR);
          hrow[r0 + j] += s;
        }
        /* gradient of block k: B' lam_k + Ju' rho_{k-1} */
        {
          double s = 0.0;
          for (m = 0; m < NX; ++m) s += CM(B, m, i, NX) * lamn[m];
          for (m = 0; m < NR; ++m) s += CM(Ju, m, i, NR) * rho[kk * NR + m];
          g[r0 + i] = s;
        }
      }
    } else {
      for (i = 0; i < NX; ++i) {
        for (c = 0; c < NX; ++c) H[i * NCOL + c] = Yn[c * NXP + i];
        g[i] = lamn[i];
      }
    }
    { double* t = Y; Y = Yn; Yn = t; }
    { double* t = lam; lam = lamn; lamn = t; }
  }
  /* input-rate residual W (u_k - u_{k-1}), u_{-1} = UP */
  if (Wdu) {
    for (k = 0; k < N_; ++k) {
      const rb_int rk = NX + k * NU;
      for (i = 0; i < NU; ++i) {
        const double w2 = Wdu[i] * Wdu[i];
        const double prev = (k == 0) ? UP[i] : U[(k - 1) * NU + i];
        const double dbar = Wdu[i] * (U[k * NU + i] - prev);
        H[(rk + i) * NCOL + rk + i] += w2;
        g[rk + i] += Wdu[i] * dbar;
        if (k > 0) {
          const rb_int rp = rk - NU;
          H[(rp + i) * NCOL + rp + i] += w2;
          H[(rk + i) * NCOL + rp + i] -= w2;
          g[rp + i] -= Wdu[i] * dbar;
        }
      }
    }
  }
  /* symmetrise from the lower triangle */
  for (i = 0; i < NCOL; ++i)
    for (j = i + 1; j < NCOL; ++j) H[i * NCOL + j] = H[j * NCOL + i];
  return 0;
}

int roboat_prepare(const rb_int* d, const double* X, const double* U, const double* P,
                   const double* P0, const double* UP, const double* Wdu,
                   double* H, double* g, double* JNG, double* rNout, double* G, double* gx,
                   double* work) {
  int rc = rb_eval(X, U, P, P0, work);
  (void)d;
  if (rc) return rc;
  return rb_condense(X, U, UP, Wdu, H, g, JNG, rNout, G, gx, work);
}

/* Decision-space blocks: Hd (nw, nw), gd (nw), Fx (nw, nx), JNTd (nw, nrN). */
void roboat_decision_blocks(const rb_int* d, const double* H, const double* g, const double* JNG,
                            double* Hd, double* gd, double* Fx, double* JNTd) {
  rb_int i, j;
  (void)d;
  for (i = 0; i < NW; ++i) {
    memcpy(Hd + i * NW, H + (OFF + i) * NCOL + OFF, sizeof(double) * NW);
    gd[i] = g[OFF + i];
    if (OFF) for (j = 0; j < NX; ++j) Fx[i * NX + j] = H[(OFF + i) * NCOL + j];
    for (j = 0; j < NRN; ++j) JNTd[i * NRN + j] = JNG[j * NCOL + OFF + i];
  }
}

#define GCOL(G, k, c) ((G) + ((k) * NCOL + (c)) * NXP)

/* x (NXP) = gx_k + G_k[:, off:] dw (+ G_k[:, :nx] dx0): the state correction at stage k */
static void rb_state_step(const double* G, const double* gx, rb_int k, const double* dw,
                          const double* dx0, double* x) {
  rb_int c, i;
  const rb_int cols = NX + k * NU; /* later columns of G_k are zero */
  for (i = 0; i < NXP; ++i) x[i] = i < NX ? gx[k * NX + i] : 0.0;
  for (c = OFF; c < cols; ++c) {
    const double* gc = GCOL(G, k, c);
    const double s = dw[c - OFF];
    for (i = 0; i < NXP; ++i) x[i] += gc[i] * s;
  }
  if (dx0)
    for (c = 0; c < NX; ++c) {
      const double* gc = GCOL(G, k, c);
      const double s = dx0[c];
      for (i = 0; i < NXP; ++i) x[i] += gc[i] * s;
    }
}

/* One shooting interval: xn = F(x, u, p). work: roboat_work_size doubles. */
int roboat_dyn(const rb_int* d, const double* x, const double* u, const double* p, double* xn,
               double* work) {
  double* o = work;
  double* cw = work + RB_PER;
  const double* arg[3] = {x, u, p};
  double* res[6] = {xn, o, o + NX * NX, o + NX * NX + NX * NU, o + NX * NX + NX * NU + NR,
                    o + NX * NX + NX * NU + NR + NR * NX};
  (void)d;
  return rb_stage(arg, res, rb_iw(cw), cw, 0);
}

/* Terminal residual only: r = rN(x, p). */
int roboat_term(const rb_int* d, const double* x, const double* p, double* r, double* work) {
  double* cw = work + NRN * NX + 8;
  const double* arg[2] = {x, p};
  double* res[2] = {r, work};
  (void)d;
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
  rb_int k, i;
  if (has_pending) {
    double x[NXP];
    for (k = 0; k < N_; ++k) {
      rb_state_step(G, gx, k, dw, dx0, x);
      for (i = 0; i < NX; ++i) X[k * NX + i] += x[i];
    }
    for (k = 1; k < N_; ++k)
      for (i = 0; i < NU; ++i) U[k * NU + i] += dw[NFREE + k * NU + i];
  }
  if (!do_shift) return 0;
  memmove(X, X + NX, sizeof(double) * N_ * NX);
  if (NU) memmove(U, U + NU, sizeof(double) * (N_ - 1) * NU);
  memmove(P, P + NP, sizeof(double) * N_ * NP);
  if (NU && act) {
    memmove(act + NFREE, act + NFREE + NU, sizeof(int) * (N_ - 1) * NU);
  }
  if (xlast) {
    for (i = 0; i < NX; ++i) X[N_ * NX + i] = xlast[i];
  } else {
    return roboat_dyn(d, X + (N_ - 1) * NX, U + (N_ - 1) * NU, P + (N_ - 1) * NP, X + N_ * NX, work);
  }
  return 0;
}

/* QP bounds of the decision variables from the box bounds and the iterate. */
void roboat_bounds(const rb_int* d, const double* X, const double* U, const double* lbx0,
                   const double* ubx0, const double* lbu, const double* ubu, double* lb, double* ub) {
  rb_int k, i;
  (void)d;
  for (i = 0; i < NFREE; ++i) { lb[i] = lbx0[i] - X[i]; ub[i] = ubx0[i] - X[i]; }
  for (k = 0; k < N_; ++k)
    for (i = 0; i < NU; ++i) {
      lb[NFREE + k * NU + i] = lbu[i] - U[k * NU + i];
      ub[NFREE + k * NU + i] = ubu[i] - U[k * NU + i];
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
  rb_int i, j;
  int nf = 0;
  int rc = roboat_prepare(d, X, U, P, P0, UP, Wdu, H, g, JNG, rNout, G, gx, work);
  if (rc) return rc;
  roboat_decision_blocks(d, H, g, JNG, Hd, gd, Fx, JNTd);
  roboat_bounds(d, X, U, lbx0, ubx0, lbu, ubu, lb, ub);
  /* factor the free block of the warm-start active set now, off the latency path */
  for (i = 0; i < NW; ++i) {
    if (lb[i] == ub[i]) act[i] = -1;
    if (act[i] == 0) frpre[nf++] = (int)i;
  }
  if (nf == NW) {
    memcpy(Lpre, Hd, sizeof(double) * NW * NW);
  } else {
    for (i = 0; i < nf; ++i)
      for (j = 0; j < nf; ++j) Lpre[i * nf + j] = Hd[frpre[i] * NW + frpre[j]];
  }
  *nfpre = rb_chol(nf, Lpre) ? -1 : nf;
  return 0;
}

/* Moving-horizon shift of an estimator: apply the pending update, keep x_1 as the arrival
 * prior (P0[0:nx]; keep_prior: P0 already holds the new prior), predict one interval past
 * the window with zero disturbance, shift, and clear the new last stage's parameters from
 * column c0 on (no data yet). */
int roboat_mhe_shift(const rb_int* d, double* X, double* U, double* P, double* P0,
                     const double* G, const double* gx, const double* dw, int has_pending,
                     int* act, rb_int c0, double* zeros_u, double* xlast, double* work,
                     int keep_prior) {
  rb_int i;
  int rc = roboat_shift(d, X, U, P, G, gx, dw, 0, has_pending, 0, act, 0, work);
  if (rc) return rc;
  if (!keep_prior)
    for (i = 0; i < NX; ++i) P0[i] = X[NX + i];
  rc = roboat_dyn(d, X + N_ * NX, zeros_u, P + N_ * NP, xlast, work);
  if (rc) return rc;
  rc = roboat_shift(d, X, U, P, G, gx, dw, 0, 0, 1, act, xlast, work);
  if (rc) return rc;
  for (i = 0; i < NU; ++i) U[(N_ - 1) * NU + i] = 0.0;
  for (i = c0; i < NP; ++i) P[N_ * NP + i] = 0.0;
  return 0;
}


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
  return (casadi_int*)(cw + tot_w);
}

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
 * prior (P0[0:nx]), predict one interval past the window with zero disturbance, shift, and
 * clear the new last stage's parameters from column c0 on (no data yet). */
int roboat_mhe_shift(const rb_int* d, double* X, double* U, double* P, double* P0,
                     const double* G, const double* gx, const double* dw, int has_pending,
                     int* act, rb_int c0, double* zeros_u, double* xlast, double* work) {
  rb_int i;
  int rc = roboat_shift(d, X, U, P, G, gx, dw, 0, has_pending, 0, act, 0, work);
  if (rc) return rc;
  for (i = 0; i < NX; ++i) P0[i] = X[NX + i];
  rc = roboat_dyn(d, X + N_ * NX, zeros_u, P + N_ * NP, xlast, work);
  if (rc) return rc;
  rc = roboat_shift(d, X, U, P, G, gx, dw, 0, 0, 1, act, xlast, work);
  if (rc) return rc;
  for (i = 0; i < NU; ++i) U[(N_ - 1) * NU + i] = 0.0;
  for (i = c0; i < NP; ++i) P[N_ * NP + i] = 0.0;
  return 0;
}

/* ---------------------------------------------------------------- Riccati path
 * For problems without an input-rate term the same Gauss-Newton QP is solved by a
 * backward Riccati recursion, O(N nx^3) instead of condensing (O(N^2)) plus a dense
 * Cholesky factor: preparation factors it (independent of the newest data), feedback
 * runs the gradient recursion and a forward sweep. It gives the unconstrained minimiser;
 * bounds are handled by falling back to the condensed active-set QP, at preparation when
 * the warm start has active bounds, at feedback when the minimiser violates a bound (the
 * result is then that of the condensed path). */

/* rwork layout */
#define RK_K 0                                /* K_k (NU x NX) */
#define RK_LU (RK_K + N_ * NU * NX)           /* chol(Quu_k) (NU x NU) */
#define RK_QUX (RK_LU + N_ * NU * NU)         /* Qux_k (NU x NX) */
#define RK_PC (RK_QUX + N_ * NU * NX)         /* P_{k+1} c_k (NX) */
#define RK_QV (RK_PC + N_ * NX)               /* Jx_k' r_k (NX) */
#define RK_SV (RK_QV + N_ * NX)               /* Ju_k' r_k (NU) */
#define RK_KFF (RK_SV + N_ * NU)              /* feedforward (NU) */
#define RK_M0 (RK_KFF + N_ * NU)              /* P_0 + J0'J0 (NX x NX) */
#define RK_L0 (RK_M0 + NX * NX)               /* chol of its free block */
#define RK_G0 (RK_L0 + NX * NX)               /* J0' r0 (NX) */
#define RK_DX (RK_G0 + NX)                    /* dx_k, k = 0..N (NX) */
#define RK_F0 (RK_DX + (N_ + 1) * NX)         /* free x0 components (count, indices) */
#define RK_SIZE (RK_F0 + NX + 1)

rb_int roboat_riccati_size(void) { return RK_SIZE; }

/* Solve (L L') x = b for a small SPD factor (n x n, row-major), in place. */
static void rb_small_solve(rb_int n, const double* L, double* b) {
  rb_int i, k;
  for (i = 0; i < n; ++i) {
    double t = b[i];
    for (k = 0; k < i; ++k) t -= L[i * n + k] * b[k];
    b[i] = t / L[i * n + i];
  }
  for (i = n - 1; i >= 0; --i) {
    double t = b[i];
    for (k = i + 1; k < n; ++k) t -= L[k * n + i] * b[k];
    b[i] = t / L[i * n + i];
  }
}

/* Factor the QP linearised in o->work (rb_eval). lb/ub must hold the QP bounds. 0: done;
 * else the caller condenses instead. */
static int rb_riccati_factor(rb_ocp* o) {
  double* rw = o->rwork;
  const double* st = o->work;
  const double* tN = st + N_ * RB_PER;
  const double* t0 = tN + NRN + NRN * NX;
  double P[NX * NX], Pn[NX * NX], PA[NX * NX], PB[NX * (NU > 0 ? NU : 1)];
  rb_int k, i, j, m;
  (void)t0;
  for (i = 0; i < NX; ++i)
    for (j = 0; j < NX; ++j) {
      double t = 0.0;
      for (m = 0; m < NRN; ++m) t += CM(tN + NRN, m, i, NRN) * CM(tN + NRN, m, j, NRN);
      P[i * NX + j] = t;
    }
  for (k = N_ - 1; k >= 0; --k) {
    const double* A = AM(k);
    const double* B = BM(k);
    const double* Jx = JX(k);
    const double* Ju = JU(k);
    const double* r = RV(k);
    double* K = rw + RK_K + k * NU * NX;
    double* Lu = rw + RK_LU + k * NU * NU;
    double* Qux = rw + RK_QUX + k * NU * NX;
    double* Pc = rw + RK_PC + k * NX;
    double c[NX];
    for (i = 0; i < NX; ++i) c[i] = XN(k)[i] - o->X[(k + 1) * NX + i];
    for (i = 0; i < NX; ++i) {
      double t = 0.0;
      for (m = 0; m < NX; ++m) t += P[i * NX + m] * c[m];
      Pc[i] = t;
      for (j = 0; j < NX; ++j) {
        double s = 0.0;
        for (m = 0; m < NX; ++m) s += P[i * NX + m] * CM(A, m, j, NX);
        PA[i * NX + j] = s;
      }
      for (j = 0; j < NU; ++j) {
        double s = 0.0;
        for (m = 0; m < NX; ++m) s += P[i * NX + m] * CM(B, m, j, NX);
        PB[i * NU + j] = s;
      }
    }
    for (i = 0; i < NU; ++i) {
      for (j = 0; j < NU; ++j) {
        double s = 0.0;
        for (m = 0; m < NR; ++m) s += CM(Ju, m, i, NR) * CM(Ju, m, j, NR);
        for (m = 0; m < NX; ++m) s += CM(B, m, i, NX) * PB[m * NU + j];
        Lu[i * NU + j] = s;
      }
      for (j = 0; j < NX; ++j) {
        double s = 0.0;
        for (m = 0; m < NR; ++m) s += CM(Ju, m, i, NR) * CM(Jx, m, j, NR);
        for (m = 0; m < NX; ++m) s += CM(B, m, i, NX) * PA[m * NX + j];
        Qux[i * NX + j] = s;
      }
    }
    for (i = 0; i < NX; ++i) { /* Jx' r and Ju' r: the gradient recursion's data */
      double s = 0.0;
      for (m = 0; m < NR; ++m) s += CM(Jx, m, i, NR) * r[m];
      rw[RK_QV + k * NX + i] = s;
    }
    for (i = 0; i < NU; ++i) {
      double s = 0.0;
      for (m = 0; m < NR; ++m) s += CM(Ju, m, i, NR) * r[m];
      rw[RK_SV + k * NU + i] = s;
    }
    if (NU && rb_chol_unblocked(NU, Lu)) return 1;
    /* K = -Quu^-1 Qux, by columns */
    for (j = 0; j < NX; ++j) {
      double col[NU > 0 ? NU : 1];
      for (i = 0; i < NU; ++i) col[i] = Qux[i * NX + j];
      if (NU) rb_small_solve(NU, Lu, col);
      for (i = 0; i < NU; ++i) K[i * NX + j] = -col[i];
    }
    /* P_k = Jx'Jx + A' P A + Qux' K */
    for (i = 0; i < NX; ++i)
      for (j = 0; j <= i; ++j) {
        double s = 0.0;
        for (m = 0; m < NR; ++m) s += CM(Jx, m, i, NR) * CM(Jx, m, j, NR);
        for (m = 0; m < NX; ++m) s += CM(A, m, i, NX) * PA[m * NX + j];
        for (m = 0; m < NU; ++m) s += Qux[m * NX + i] * K[m * NX + j];
        Pn[i * NX + j] = s;
        Pn[j * NX + i] = s;
      }
    memcpy(P, Pn, sizeof(P));
  }
  if (NFREE) {
    /* the initial state: minimise its arrival cost + P_0 over the free components */
    double* M0 = rw + RK_M0;
    double* L0 = rw + RK_L0;
    double* f0 = rw + RK_F0;
    rb_int nf = 0;
    for (i = 0; i < NX; ++i) {
      double s = 0.0;
#ifdef RB_HAS_INIT
      for (m = 0; m < NR0; ++m) s += CM(t0 + NR0, m, i, NR0) * t0[m];
#endif
      rw[RK_G0 + i] = s;
      for (j = 0; j < NX; ++j) {
        double t = P[i * NX + j];
#ifdef RB_HAS_INIT
        for (m = 0; m < NR0; ++m) t += CM(t0 + NR0, m, i, NR0) * CM(t0 + NR0, m, j, NR0);
#endif
        M0[i * NX + j] = t;
      }
    }
    for (i = 0; i < NX; ++i)
      if (o->lb[i] < o->ub[i]) f0[1 + nf++] = (double)i;
    f0[0] = (double)nf;
    for (i = 0; i < nf; ++i)
      for (j = 0; j < nf; ++j) L0[i * nf + j] = M0[(rb_int)f0[1 + i] * NX + (rb_int)f0[1 + j]];
    if (nf && rb_chol_unblocked(nf, L0)) return 2;
  }
  memcpy(o->rN, tN, sizeof(double) * NRN);
  return 0;
}

/* Feedback on the Riccati factor: gradient recursion with the newest terminal data,
 * initial state, forward sweep. 1: done (o->dw, o->dxN set), 0: a bound is violated
 * (condense), < 0: failure. */
static int rb_riccati_solve(rb_ocp* o, int fixed_x0, int use_term) {
  const double* rw = o->rwork;
  const double* st = o->work;
  const double* tN = st + N_ * RB_PER;
  double rn[NRN], p[NX], dx[NXP];
  double* dX = o->rwork + RK_DX;
  double* kffs = o->rwork + RK_KFF;
  rb_int k, i, m;
  if (use_term) {
    if (roboat_term(o->dims, o->X + N_ * NX, o->P + N_ * NP, rn, o->fwork)) return -10;
  } else {
    for (i = 0; i < NRN; ++i) rn[i] = o->rN[i];
  }
  for (i = 0; i < NX; ++i) {
    double s = 0.0;
    for (m = 0; m < NRN; ++m) s += CM(tN + NRN, m, i, NRN) * rn[m];
    p[i] = s;
  }
  for (k = N_ - 1; k >= 0; --k) {
    const double* A = AM(k);
    const double* B = BM(k);
    const double* Qux = rw + RK_QUX + k * NU * NX;
    double v[NX], kff[NU > 0 ? NU : 1];
    for (i = 0; i < NX; ++i) v[i] = p[i] + rw[RK_PC + k * NX + i];
    for (i = 0; i < NU; ++i) {
      double s = rw[RK_SV + k * NU + i];
      for (m = 0; m < NX; ++m) s += CM(B, m, i, NX) * v[m];
      kff[i] = s;
    }
    if (NU) rb_small_solve(NU, rw + RK_LU + k * NU * NU, kff);
    for (i = 0; i < NU; ++i) kffs[k * NU + i] = kff[i] = -kff[i];
    for (i = 0; i < NX; ++i) {
      double s = rw[RK_QV + k * NX + i];
      for (m = 0; m < NX; ++m) s += CM(A, m, i, NX) * v[m];
      for (m = 0; m < NU; ++m) s += Qux[m * NX + i] * kff[m];
      p[i] = s;
    }
  }
  for (i = 0; i < NXP; ++i) dx[i] = 0.0;
  if (NFREE) {
    const double* M0 = rw + RK_M0;
    const double* f0 = rw + RK_F0;
    const rb_int nf = (rb_int)f0[0];
    double rhs[NX];
    int isfree[NX];
    for (i = 0; i < NX; ++i) isfree[i] = 0;
    for (i = 0; i < nf; ++i) isfree[(rb_int)f0[1 + i]] = 1;
    for (i = 0; i < NX; ++i) if (!isfree[i]) dx[i] = o->lb[i]; /* fixed: lb == ub */
    for (i = 0; i < nf; ++i) {
      const rb_int fi = (rb_int)f0[1 + i];
      double t = -(p[fi] + rw[RK_G0 + fi]);
      for (m = 0; m < NX; ++m) if (!isfree[m]) t -= M0[fi * NX + m] * dx[m];
      rhs[i] = t;
    }
    if (nf) rb_small_solve(nf, rw + RK_L0, rhs);
    for (i = 0; i < nf; ++i) dx[(rb_int)f0[1 + i]] = rhs[i];
    for (i = 0; i < NX; ++i) o->dw[i] = dx[i];
  } else if (fixed_x0) {
    for (i = 0; i < NX; ++i) dx[i] = o->dx0[i];
  }
  for (k = 0; k < N_; ++k) {
    const double* A = AM(k);
    const double* B = BM(k);
    const double* K = rw + RK_K + k * NU * NX;
    double du[NU > 0 ? NU : 1], xn[NX];
    for (i = 0; i < NU; ++i) {
      double s = kffs[k * NU + i];
      for (m = 0; m < NX; ++m) s += K[i * NX + m] * dx[m];
      du[i] = s;
      o->dw[NFREE + k * NU + i] = s;
    }
    for (i = 0; i < NX; ++i) {
      double s = XN(k)[i] - o->X[(k + 1) * NX + i];
      for (m = 0; m < NX; ++m) s += CM(A, i, m, NX) * dx[m];
      for (m = 0; m < NU; ++m) s += CM(B, i, m, NX) * du[m];
      xn[i] = s;
    }
    for (i = 0; i < NX; ++i) { dX[k * NX + i] = dx[i]; dx[i] = xn[i]; }
  }
  for (i = 0; i < NX; ++i) { dX[N_ * NX + i] = dx[i]; o->dxN[i] = dx[i]; }
  for (i = 0; i < NW; ++i) {
    const double w = o->dw[i];
    if (!(w == w) || w > 1e300 || w < -1e300) return -4;
    if (w < o->lb[i] || w > o->ub[i]) return 0;
  }
  return 1;
}

/* Apply a deferred Riccati update (dx_k, du_k) to the iterate (x_N, u_0 were updated at
 * feedback). */
static void rb_riccati_apply(rb_ocp* o) {
  const double* dX = o->rwork + RK_DX;
  rb_int k, i;
  for (k = 0; k < N_; ++k)
    for (i = 0; i < NX; ++i) o->X[k * NX + i] += dX[k * NX + i];
  for (k = 1; k < N_; ++k)
    for (i = 0; i < NU; ++i) o->U[k * NU + i] += o->dw[NFREE + k * NU + i];
}

/* ---------------------------------------------------------------- one-pointer phases
 * (rb_ocp.h: the same buffers as the calls above, filled once by roboat.codegen) */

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
  (void)a; (void)b;
  if (o->pending) return -20;
  return rb_prepare_condensed(o);
}

/* Preparation: Riccati when the problem allows it and no bound is active in the warm
 * start, else condensed. */
int roboat_ocp_prepare(rb_ocp* o, int a, int b) {
  rb_int i;
  int ric = o->rwork != 0 && o->Wdu == 0;
  (void)a; (void)b;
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

/* Feedback (dx0 already in o->dx0 when fixed_x0): solve the QP; on success u_0 and x_N
 * are updated at once and the rest waits for the next shift (pending); on failure the
 * iterate is kept, the warm start forgotten and the failure counted. Returns the QP
 * status (>= 1 iterations, < 0 failure). */
int roboat_ocp_feedback(rb_ocp* o, int fixed_x0, int use_term) {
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
  if (!do_shift) return 0;
  return roboat_shift(o->dims, o->X, o->U, o->P, o->G, o->gx, o->dw, 0, 0, 1, o->act,
                      do_shift == 2 ? o->xlast : 0, o->work);
}

/* Estimator shift (roboat_mhe_shift) clearing the new last stage's parameters from c0. */
int roboat_ocp_mhe_shift(rb_ocp* o, int c0, int b) {
  (void)b;
  rb_apply_pending(o, 0);
  return roboat_mhe_shift(o->dims, o->X, o->U, o->P, o->P0, o->G, o->gx, o->dw, 0, o->act, c0,
                          o->zero_u, o->xlast, o->work);
}

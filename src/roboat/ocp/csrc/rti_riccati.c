/* roboat RTI kernel, part of one translation unit (roboat.codegen concatenates
 * rti_kernel.c, rti_qp.c, rti_riccati.c, rti_phases.c after the generated code):
 * the Riccati factorisation and solve (the input-rate term by an augmented state). */

/* ---------------------------------------------------------------- Riccati path
 * The same Gauss-Newton QP solved by a backward Riccati recursion, O(N n^3) instead of
 * condensing (O(N^2)) plus a dense Cholesky factor: preparation factors it (independent of
 * the newest data), feedback runs the gradient recursion and a forward sweep. An
 * input-rate term W (u_k - u_{k-1}) (fixed initial state only) is carried by the previous
 * input as extra state, n = nx + nu: x~_{k+1} = [A x + B u + c; u]. The recursion gives the
 * unconstrained minimiser; bounds are handled by the condensed active-set QP, at
 * preparation when the warm start has active bounds, at feedback when the minimiser
 * violates a bound (the result is then that of the condensed path). */

#define NXR (NX + NU)                         /* augmented state, at most */
#define NU1 (NU > 0 ? NU : 1)
/* rwork layout */
#define RK_K 0                                /* K_k (NU x NXR) */
#define RK_LU (RK_K + N_ * NU * NXR)          /* chol(Quu_k) (NU x NU) */
#define RK_QUX (RK_LU + N_ * NU * NU)         /* Qux_k (NU x NXR) */
#define RK_PC (RK_QUX + N_ * NU * NXR)        /* P_{k+1} c_k (NXR) */
#define RK_QV (RK_PC + N_ * NXR)              /* state gradient of stage k (NXR) */
#define RK_SV (RK_QV + N_ * NXR)              /* input gradient of stage k (NU) */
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

/* The input-rate residual of stage k at the iterate, W (u_k - u_{k-1}) (u_{-1} = UP). */
static void rb_rate_residual(const rb_ocp* o, rb_int k, double* rdu) {
  rb_int i;
  for (i = 0; i < NU; ++i) {
    const double prev = k == 0 ? o->UP[i] : o->U[(k - 1) * NU + i];
    rdu[i] = o->Wdu[i] * (o->U[k * NU + i] - prev);
  }
}

/* Factor the QP linearised in o->work (rb_eval). lb/ub must hold the QP bounds. 0: done;
 * else the caller condenses instead. */
static int rb_riccati_factor(rb_ocp* o) {
  double* rw = o->rwork;
  const double* st = o->work;
  const double* tN = st + N_ * RB_PER;
  const double* t0 = tN + NRN + NRN * NX;
  const double* W = o->Wdu;
  const rb_int n = W ? NXR : NX;             /* (augmented) state dimension */
  double P[NXR * NXR], Pn[NXR * NXR], PA[NXR * NX], PB[NXR * NU1];
  rb_int k, i, j, m;
  (void)t0;
  if (W && NFREE) return 3; /* the previous input as state needs a fixed initial state */
  for (i = 0; i < n * n; ++i) P[i] = 0.0;
  for (i = 0; i < NX; ++i)
    for (j = 0; j < NX; ++j) {
      double t = 0.0;
      for (m = 0; m < NRN; ++m) t += CM(tN + NRN, m, i, NRN) * CM(tN + NRN, m, j, NRN);
      P[i * n + j] = t;
    }
  for (k = N_ - 1; k >= 0; --k) {
    const double* A = AM(k);
    const double* B = BM(k);
    const double* Jx = JX(k);
    const double* Ju = JU(k);
    const double* r = RV(k);
    double* K = rw + RK_K + k * NU * NXR;
    double* Lu = rw + RK_LU + k * NU * NU;
    double* Qux = rw + RK_QUX + k * NU * NXR;
    double* Pc = rw + RK_PC + k * NXR;
    double* qv = rw + RK_QV + k * NXR;
    double* sv = rw + RK_SV + k * NU;
    double c[NX], rdu[NU1];
    for (i = 0; i < NX; ++i) c[i] = XN(k)[i] - o->X[(k + 1) * NX + i];
    if (W) rb_rate_residual(o, k, rdu);
    /* P times the structure of A~ = [A 0; 0 0], B~ = [B; I], c~ = [c; 0] */
    for (i = 0; i < n; ++i) {
      const double* Pi = P + i * n;
      double t = 0.0;
      for (m = 0; m < NX; ++m) t += Pi[m] * c[m];
      Pc[i] = t;
      for (j = 0; j < NX; ++j) {
        double s = 0.0;
        for (m = 0; m < NX; ++m) s += Pi[m] * CM(A, m, j, NX);
        PA[i * NX + j] = s;
      }
      for (j = 0; j < NU; ++j) {
        double s = W ? Pi[NX + j] : 0.0;
        for (m = 0; m < NX; ++m) s += Pi[m] * CM(B, m, j, NX);
        PB[i * NU + j] = s;
      }
    }
    /* Quu = Ju'Ju (+ W^2) + B~' P B~; Qux = [Ju'Jx, -W^2] + B~' P A~ */
    for (i = 0; i < NU; ++i) {
      for (j = 0; j < NU; ++j) {
        double s = 0.0;
        for (m = 0; m < NR; ++m) s += CM(Ju, m, i, NR) * CM(Ju, m, j, NR);
        for (m = 0; m < NX; ++m) s += CM(B, m, i, NX) * PB[m * NU + j];
        if (W) s += PB[(NX + i) * NU + j] + (i == j ? W[i] * W[i] : 0.0);
        Lu[i * NU + j] = s;
      }
      for (j = 0; j < n; ++j) {
        double s = 0.0;
        if (j < NX) {
          for (m = 0; m < NR; ++m) s += CM(Ju, m, i, NR) * CM(Jx, m, j, NR);
          for (m = 0; m < NX; ++m) s += CM(B, m, i, NX) * PA[m * NX + j];
          if (W) s += PA[(NX + i) * NX + j];
        } else if (j - NX == i) {
          s = -W[i] * W[i];
        }
        Qux[i * NXR + j] = s;
      }
      {
        double s = 0.0;
        for (m = 0; m < NR; ++m) s += CM(Ju, m, i, NR) * r[m];
        sv[i] = s + (W ? W[i] * rdu[i] : 0.0);
      }
    }
    for (i = 0; i < n; ++i) {
      double s = 0.0;
      if (i < NX) for (m = 0; m < NR; ++m) s += CM(Jx, m, i, NR) * r[m];
      else s = -W[i - NX] * rdu[i - NX];
      qv[i] = s;
    }
    if (NU && rb_chol_unblocked(NU, Lu)) return 1;
    for (j = 0; j < n; ++j) { /* K = -Quu^-1 Qux, by columns */
      double col[NU1];
      for (i = 0; i < NU; ++i) col[i] = Qux[i * NXR + j];
      if (NU) rb_small_solve(NU, Lu, col);
      for (i = 0; i < NU; ++i) K[i * NXR + j] = -col[i];
    }
    /* P_k = Q~ + A~' P A~ + Qux' K, Q~ = [Jx'Jx 0; 0 W^2] */
    for (i = 0; i < n; ++i)
      for (j = 0; j <= i; ++j) {
        double s = 0.0;
        if (i < NX) { /* then j < NX too */
          for (m = 0; m < NR; ++m) s += CM(Jx, m, i, NR) * CM(Jx, m, j, NR);
          for (m = 0; m < NX; ++m) s += CM(A, m, i, NX) * PA[m * NX + j];
        } else if (i == j) {
          s = W[i - NX] * W[i - NX];
        }
        for (m = 0; m < NU; ++m) s += Qux[m * NXR + i] * K[m * NXR + j];
        Pn[i * n + j] = s;
        Pn[j * n + i] = s;
      }
    memcpy(P, Pn, sizeof(double) * n * n);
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
        double t = P[i * n + j];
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
  const rb_int n = o->Wdu ? NXR : NX;
  double rn[NRN], p[NXR], dx[NXR];
  double* dX = o->rwork + RK_DX;
  double* kffs = o->rwork + RK_KFF;
  rb_int k, i, m;
  if (use_term) {
    if (roboat_term(o->dims, o->X + N_ * NX, o->P + N_ * NP, rn, o->fwork)) return -10;
  } else {
    for (i = 0; i < NRN; ++i) rn[i] = o->rN[i];
  }
  for (i = 0; i < n; ++i) {
    double s = 0.0;
    if (i < NX) for (m = 0; m < NRN; ++m) s += CM(tN + NRN, m, i, NRN) * rn[m];
    p[i] = s;
  }
  for (k = N_ - 1; k >= 0; --k) {
    const double* A = AM(k);
    const double* B = BM(k);
    const double* Qux = rw + RK_QUX + k * NU * NXR;
    double v[NXR], kff[NU1];
    for (i = 0; i < n; ++i) v[i] = p[i] + rw[RK_PC + k * NXR + i];
    for (i = 0; i < NU; ++i) { /* qu = s + B~' v */
      double s = rw[RK_SV + k * NU + i] + (o->Wdu ? v[NX + i] : 0.0);
      for (m = 0; m < NX; ++m) s += CM(B, m, i, NX) * v[m];
      kff[i] = s;
    }
    if (NU) rb_small_solve(NU, rw + RK_LU + k * NU * NU, kff);
    for (i = 0; i < NU; ++i) kffs[k * NU + i] = kff[i] = -kff[i];
    for (i = 0; i < n; ++i) { /* p = q + A~' v + Qux' kff */
      double s = rw[RK_QV + k * NXR + i];
      if (i < NX) for (m = 0; m < NX; ++m) s += CM(A, m, i, NX) * v[m];
      for (m = 0; m < NU; ++m) s += Qux[m * NXR + i] * kff[m];
      p[i] = s;
    }
  }
  for (i = 0; i < NXR; ++i) dx[i] = 0.0;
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
    for (i = 0; i < NX; ++i) dx[i] = o->dx0[i]; /* (and the previous input is data) */
  }
  for (k = 0; k < N_; ++k) {
    const double* A = AM(k);
    const double* B = BM(k);
    const double* K = rw + RK_K + k * NU * NXR;
    double du[NU1], xn[NX];
    for (i = 0; i < NU; ++i) {
      double s = kffs[k * NU + i];
      for (m = 0; m < n; ++m) s += K[i * NXR + m] * dx[m];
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
    if (o->Wdu) for (i = 0; i < NU; ++i) dx[NX + i] = du[i];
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


/* Double-integrator LQR tracking and the symmetric-PSD input check, as plain C (no torch headers, so it
 * compiles in about a second; gtn_torch/control/native.py builds and loads it with ctypes).
 *
 * The recursion is the one of double_integrator._riccati_di_inplace (algorithm.md section 6):
 * A = [[I, dt I], [0, I]], B = dt [a I; I] with a = dt / 2, R = r I, value x^T P x - 2 s^T x. Products with
 * A and B are block additions; per step one d x d Cholesky of B'^T P B' + r / dt^2 I, triangular solves and
 * the symmetric Schur update P - Y^T Y (lower triangle, mirrored: P stays exactly symmetric).
 *
 * SIMD: LANES problems are processed together, one per vector lane (GCC/Clang vector extensions, so the
 * compiler emits AVX-512 / AVX2 / SSE2 / NEON as the target allows); every operation is elementwise across
 * lanes, so each lane computes exactly what a scalar loop over that problem would. The per-step gains of
 * one lane group live in a scratch buffer reused across groups (cache resident); they are copied to the
 * caller's buffer only when it asks for them.
 *
 * Layouts (C order, float64): W (N, T, d, d), mu (N, T, d), x0 (N, 2d), X (N, T, 2d), U (N, T-1, d),
 * K (N, T-1, d, 2d+1) = [Kx | k] with u_t = k_t - Kx_t x_t.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define LANES 8
/* Largest matrix dimension: the per-step work arrays live on the stack (~20 KB at this size, safe on small
 * thread stacks); larger problems take the pure-torch paths (native.MAX_DIM). */
#define KMAX 16
typedef double vd __attribute__((vector_size(LANES * sizeof(double))));

static vd splat(double v) {
    vd r;
    for (int l = 0; l < LANES; ++l) r[l] = v;
    return r;
}

/* The body is inlined into one copy per common dimension d (a compile-time constant there, so the small
 * loops unroll) and one generic copy. */
#define INLINE static inline __attribute__((always_inline))

/* One step's weight for each lane into Wt (d, d): 0.5 (W + W^T), or with cov the inverse of the covariance W
 * (lower triangle read: Cholesky L, then L^-T L^-1, exactly symmetric). Returns 0, or 2 when a covariance is
 * not positive definite (its problem in *bad). */
INLINE int load_weight(const int64_t d, int cov, const double *W, const int64_t *pl, int64_t T, int64_t t, vd *Wt,
                       int64_t *bad) {
    const int64_t dd = d * d;
    const double *Wp[LANES];
    for (int l = 0; l < LANES; ++l) Wp[l] = W + (pl[l] * T + t) * dd;
    if (!cov) {
        const vd half = splat(0.5);
        for (int64_t i = 0; i < d; ++i)
            for (int64_t j = 0; j < d; ++j) {
                vd w1, w2;
                for (int l = 0; l < LANES; ++l) {
                    w1[l] = Wp[l][i * d + j];
                    w2[l] = Wp[l][j * d + i];
                }
                Wt[i * d + j] = half * (w1 + w2);
            }
        return 0;
    }
    vd Lm[KMAX * (KMAX + 1) / 2], Li[KMAX * (KMAX + 1) / 2]; /* packed lower triangles of L and L^-1 */
    for (int64_t j = 0; j < d; ++j) {
        vd piv;
        for (int l = 0; l < LANES; ++l) piv[l] = Wp[l][j * d + j];
        vd *Lj = Lm + j * (j + 1) / 2;
        for (int64_t m = 0; m < j; ++m) piv -= Lj[m] * Lj[m];
        vd sq;
        for (int l = 0; l < LANES; ++l) {
            if (!(piv[l] > 0.0)) {
                *bad = pl[l];
                return 2;
            }
            sq[l] = sqrt(piv[l]);
        }
        Lj[j] = sq;
        const vd inv = 1.0 / sq;
        for (int64_t i = j + 1; i < d; ++i) {
            vd v;
            for (int l = 0; l < LANES; ++l) v[l] = Wp[l][i * d + j];
            vd *Lr = Lm + i * (i + 1) / 2;
            for (int64_t m = 0; m < j; ++m) v -= Lr[m] * Lj[m];
            Lr[j] = v * inv;
        }
    }
    for (int64_t j = 0; j < d; ++j) { /* L^-1 by forward substitution */
        Li[j * (j + 1) / 2 + j] = 1.0 / Lm[j * (j + 1) / 2 + j];
        for (int64_t i = j + 1; i < d; ++i) {
            const vd *Lr = Lm + i * (i + 1) / 2;
            vd v = splat(0.0);
            for (int64_t m = j; m < i; ++m) v -= Lr[m] * Li[m * (m + 1) / 2 + j];
            Li[i * (i + 1) / 2 + j] = v / Lr[i];
        }
    }
    for (int64_t i = 0; i < d; ++i) /* W = L^-T L^-1 */
        for (int64_t j = 0; j <= i; ++j) {
            vd v = splat(0.0);
            for (int64_t m = i; m < d; ++m) v += Li[m * (m + 1) / 2 + i] * Li[m * (m + 1) / 2 + j];
            Wt[i * d + j] = v;
            Wt[j * d + i] = v;
        }
    return 0;
}

INLINE int di_lqr_body(const int64_t d, int cov, int64_t N, int64_t T, const double *W, const double *mu,
                       const double *x0, double dt, double r, double vel_weight, double *X, double *U, double *K,
                       int64_t *bad) {
    const int64_t n = 2 * d, nc = n + 1, dd = d * d;
    const double a = 0.5 * dt, c = 0.5 * dt * dt;
    const vd rs = splat(r / (dt * dt)), vdt = splat(dt), vdt2 = splat(dt * dt), va = splat(a);
    const vd vinvdt = splat(1.0 / dt), vvel = splat(vel_weight);
    vd *buf = aligned_alloc(64, sizeof(vd) * (size_t)((T - 1) * d * nc + n * n + n + n * n + n + d * nc + dd +
                                                      d + d * nc + d * nc + dd + d + n + d));
    if (!buf) return -1;
    vd *Kg = buf;                  /* (T-1, d, nc) gains of the lane group */
    vd *P = Kg + (T - 1) * d * nc; /* (n, n) */
    vd *s = P + n * n;             /* (n) */
    vd *S = s + n;                 /* (n, n) Schur complement */
    vd *sS = S + n * n;            /* (n) */
    vd *G = sS + n;                /* (d, nc) = B'^T [P | s] */
    vd *H = G + d * nc;            /* (d, d) */
    vd *idg = H + dd;              /* (d) inverse Cholesky diagonal */
    vd *Y = idg + d;               /* (d, nc) = L^-1 G */
    vd *Z = Y + d * nc;            /* (d, nc) = L^-T Y */
    vd *Wt = Z + d * nc;           /* (d, d) symmetrised weight of one step */
    vd *Wm = Wt + dd;              /* (d) W mu */
    vd *x = Wm + d;                /* (n) state */
    vd *u = x + n;                 /* (d) control */
    int status = 0;
    for (int64_t p0 = 0; p0 < N && status == 0; p0 += LANES) {
        int64_t pl[LANES]; /* the problem of each lane; a short last group repeats its last problem */
        for (int l = 0; l < LANES; ++l) pl[l] = p0 + l < N ? p0 + l : N - 1;
        /* Cost of step t: P11 += W_t, s1 += W_t mu_t, P22 += vel_weight I (W symmetrised as 0.5 (W + W^T)). */
#define LOAD_COST(t)                                                                                        \
    do {                                                                                                    \
        status = load_weight(d, cov, W, pl, T, (t), Wt, bad);                                               \
        vd m[KMAX];                                                                                         \
        for (int64_t j = 0; j < d; ++j)                                                                     \
            for (int l = 0; l < LANES; ++l) m[j][l] = mu[(pl[l] * T + (t)) * d + j];                        \
        for (int64_t i = 0; i < d; ++i) {                                                                   \
            vd acc = splat(0.0);                                                                            \
            for (int64_t j = 0; j < d; ++j) acc += Wt[i * d + j] * m[j];                                    \
            Wm[i] = acc;                                                                                    \
        }                                                                                                   \
    } while (0)
        LOAD_COST(T - 1);
        if (status) break;
        for (int64_t i = 0; i < n; ++i) {
            s[i] = i < d ? Wm[i] : splat(0.0);
            for (int64_t j = 0; j < n; ++j) P[i * n + j] = (i < d && j < d) ? Wt[i * d + j] : splat(0.0);
        }
        for (int64_t i = d; i < n; ++i) P[i * n + i] += vvel;
        for (int64_t t = T - 2; t >= 0; --t) {
            for (int64_t i = 0; i < d; ++i) {
                for (int64_t j = 0; j < n; ++j) G[i * nc + j] = va * P[i * n + j] + P[(d + i) * n + j];
                G[i * nc + n] = va * s[i] + s[d + i];
            }
            for (int64_t i = 0; i < d; ++i)
                for (int64_t j = 0; j <= i; ++j) H[i * d + j] = va * G[i * nc + j] + G[i * nc + d + j];
            for (int64_t i = 0; i < d; ++i) H[i * d + i] += rs;
            /* Cholesky H = L L^T in place (lower triangle). */
            for (int64_t j = 0; j < d; ++j) {
                vd piv = H[j * d + j];
                for (int64_t k = 0; k < j; ++k) piv -= H[j * d + k] * H[j * d + k];
                vd sq;
                for (int l = 0; l < LANES; ++l) {
                    if (!(piv[l] > 0.0)) {
                        if (status == 0) *bad = pl[l];
                        status = 1;
                        sq[l] = 1.0;
                    } else {
                        sq[l] = sqrt(piv[l]);
                    }
                }
                H[j * d + j] = sq;
                idg[j] = 1.0 / sq;
                for (int64_t i = j + 1; i < d; ++i) {
                    vd v = H[i * d + j];
                    for (int64_t k = 0; k < j; ++k) v -= H[i * d + k] * H[j * d + k];
                    H[i * d + j] = v * idg[j];
                }
            }
            if (status) break;
            /* Y = L^-1 [G | g] */
            for (int64_t i = 0; i < d; ++i)
                for (int64_t cc = 0; cc < nc; ++cc) {
                    vd v = G[i * nc + cc];
                    for (int64_t k = 0; k < i; ++k) v -= H[i * d + k] * Y[k * nc + cc];
                    Y[i * nc + cc] = v * idg[i];
                }
            /* [S | sS] = [P | s] - Y_x^T Y (lower triangle of S, mirrored) */
            for (int64_t i = 0; i < n; ++i) {
                for (int64_t j = 0; j <= i; ++j) {
                    vd v = P[i * n + j];
                    for (int64_t k = 0; k < d; ++k) v -= Y[k * nc + i] * Y[k * nc + j];
                    S[i * n + j] = v;
                    S[j * n + i] = v;
                }
                vd v = s[i];
                for (int64_t k = 0; k < d; ++k) v -= Y[k * nc + i] * Y[k * nc + n];
                sS[i] = v;
            }
            /* Gains: K = H^-1 [G | g] / dt, then K A~ (columns d.. gain dt times columns ..d). */
            for (int64_t i = d - 1; i >= 0; --i)
                for (int64_t cc = 0; cc < nc; ++cc) {
                    vd v = Y[i * nc + cc];
                    for (int64_t k = i + 1; k < d; ++k) v -= H[k * d + i] * Z[k * nc + cc];
                    Z[i * nc + cc] = v * idg[i];
                }
            vd *Kt = Kg + t * d * nc;
            for (int64_t i = 0; i < d; ++i) {
                for (int64_t j = 0; j < nc; ++j) Kt[i * nc + j] = Z[i * nc + j] * vinvdt;
                for (int64_t j = 0; j < d; ++j) Kt[i * nc + d + j] += vdt * Kt[i * nc + j];
            }
            /* P_t = A^T S A + Q_t, lower blocks computed and mirrored. */
            LOAD_COST(t);
            if (status) break;
            for (int64_t i = 0; i < d; ++i) {
                for (int64_t j = 0; j <= i; ++j) {
                    vd v = S[i * n + j] + Wt[i * d + j];
                    P[i * n + j] = v;
                    P[j * n + i] = v;
                }
                for (int64_t j = 0; j < d; ++j) { /* P21[i][j] = S21[i][j] + dt S11[i][j] */
                    vd v = S[(d + i) * n + j] + vdt * S[i * n + j];
                    P[(d + i) * n + j] = v;
                    P[j * n + d + i] = v;
                }
                for (int64_t j = 0; j <= i; ++j) { /* P22 = S22 + dt (S21 + S21^T) + dt^2 S11 */
                    vd v = S[(d + i) * n + d + j] + vdt * (S[(d + i) * n + j] + S[(d + j) * n + i]) +
                           vdt2 * S[i * n + j];
                    if (i == j) v += vvel;
                    P[(d + i) * n + d + j] = v;
                    P[(d + j) * n + d + i] = v;
                }
                s[i] = sS[i] + Wm[i];
                s[d + i] = sS[d + i] + vdt * sS[i];
            }
        }
        if (status) break;
#undef LOAD_COST
        /* Roll-out: u_t = k_t - Kx_t x_t, x_{t+1} = A x_t + B u_t. */
        for (int64_t j = 0; j < n; ++j)
            for (int l = 0; l < LANES; ++l) x[j][l] = x0[pl[l] * n + j];
        const vd vc = splat(c);
        for (int64_t t = 0; t < T; ++t) {
            int nl = (int)(N - p0 < LANES ? N - p0 : LANES);
            for (int l = 0; l < nl; ++l) {
                double *Xp = X + ((p0 + l) * T + t) * n;
                for (int64_t j = 0; j < n; ++j) Xp[j] = x[j][l];
            }
            if (t == T - 1) break;
            const vd *Kt = Kg + t * d * nc;
            for (int64_t i = 0; i < d; ++i) {
                vd v = Kt[i * nc + n];
                for (int64_t j = 0; j < n; ++j) v -= Kt[i * nc + j] * x[j];
                u[i] = v;
            }
            for (int l = 0; l < nl; ++l) {
                double *Up = U + ((p0 + l) * (T - 1) + t) * d;
                for (int64_t i = 0; i < d; ++i) Up[i] = u[i][l];
            }
            for (int64_t i = 0; i < d; ++i) {
                x[i] = x[i] + vdt * x[d + i] + vc * u[i];
                x[d + i] = x[d + i] + vdt * u[i];
            }
        }
        if (K) {
            int nl = (int)(N - p0 < LANES ? N - p0 : LANES);
            for (int l = 0; l < nl; ++l) {
                double *Kp = K + (p0 + l) * (T - 1) * d * nc;
                for (int64_t e = 0; e < (T - 1) * d * nc; ++e) Kp[e] = Kg[e][l];
            }
        }
    }
    free(buf);
    return status;
}

/* Returns 0 on success, 1 when B'^T P B' + r / dt^2 I is not positive definite for some problem (its index in
 * *bad), 2 when (cov != 0: W holds covariances) a covariance is not positive definite (its problem in *bad), -1
 * when scratch memory cannot be allocated or d > KMAX. K may be NULL (gains not wanted). */
int gtn_di_lqr(int64_t N, int64_t T, int64_t d, int cov, const double *W, const double *mu, const double *x0,
               double dt, double r, double vel_weight, double *X, double *U, double *K, int64_t *bad) {
#define CASE(D) \
    case D:     \
        return di_lqr_body(D, cov, N, T, W, mu, x0, dt, r, vel_weight, X, U, K, bad);
    switch (d) {
        CASE(1)
        CASE(2)
        CASE(3)
        CASE(6)
        CASE(7)
    default:
        if (d > KMAX) return -1;
        return di_lqr_body(d, cov, N, T, W, mu, x0, dt, r, vel_weight, X, U, K, bad);
    }
#undef CASE
}

typedef int64_t vi __attribute__((vector_size(LANES * sizeof(double))));

static vd vabs(vd v) {
    vi m;
    for (int l = 0; l < LANES; ++l) m[l] = INT64_MAX; /* clears the sign bit */
    return (vd)((vi)v & m);
}

static vd vmax(vd a, vd b) {
    vi m = a > b;
    return (vd)((m & (vi)a) | (~m & (vi)b));
}

static double absmax(const double *x, int64_t len) {
    vd acc = splat(0.0), v;
    int64_t e = 0;
    for (; e + LANES <= len; e += LANES) {
        memcpy(&v, x + e, sizeof v);
        acc = vmax(acc, vabs(v));
    }
    double mx = 0.0;
    for (int l = 0; l < LANES; ++l) mx = acc[l] > mx ? acc[l] : mx;
    for (; e < len; ++e) mx = fabs(x[e]) > mx ? fabs(x[e]) : mx;
    return mx;
}

/* The symmetric / PSD check of riccati.check_symmetric on matrices M (nmat, k, k), from chunk start `c_start`
 * on, in chunks of `chunk` matrices with tolerance rtol * max(max |entry| of the chunk, 1e-300). Returns 0 when
 * all pass; 1 when a chunk holds an asymmetric matrix (its tolerance in *tol_out); 2 when a Cholesky of
 * M + shift I fails for some matrices of a chunk (flagged in bad[], the chunk's end in *stop, its tolerance in
 * *tol_out; shift = tol for definite = 1 "semi", 0 for definite = 2 "strict"); -1 for k > KMAX. definite = 0
 * checks symmetry only. Only the lower triangle enters the Cholesky, as in riccati.cholesky_fails; LANES
 * matrices are checked at once, one per vector lane. */
INLINE int check_body(const int64_t k, int64_t nmat, const double *M, int64_t c_start, int64_t chunk, double rtol,
                      int definite, uint8_t *bad, double *tol_out, int64_t *stop) {
    const int64_t kk = k * k;
    vd Lm[KMAX * (KMAX + 1) / 2]; /* packed lower triangle: row i starts at i (i + 1) / 2 */
    for (int64_t c0 = c_start; c0 < nmat; c0 += chunk) {
        int64_t c1 = c0 + chunk < nmat ? c0 + chunk : nmat;
        double tol = rtol * fmax(absmax(M + c0 * kk, (c1 - c0) * kk), 1e-300);
        const vd shift = splat(definite == 1 ? tol : 0.0);
        vd asym = splat(0.0);
        int failed = 0;
        for (int64_t q0 = c0; q0 < c1; q0 += LANES) {
            const double *A[LANES];
            for (int l = 0; l < LANES; ++l) A[l] = M + (q0 + l < c1 ? q0 + l : c1 - 1) * kk;
            for (int64_t i = 1; i < k; ++i)
                for (int64_t j = 0; j < i; ++j) {
                    vd lo, up;
                    for (int l = 0; l < LANES; ++l) {
                        lo[l] = A[l][i * k + j];
                        up[l] = A[l][j * k + i];
                    }
                    asym = vmax(asym, vabs(lo - up));
                }
            if (!definite) continue;
            vd ok = splat(1.0);
            for (int64_t j = 0; j < k; ++j) {
                vd piv;
                for (int l = 0; l < LANES; ++l) piv[l] = A[l][j * k + j];
                piv += shift;
                vd *Lj = Lm + j * (j + 1) / 2;
                for (int64_t m = 0; m < j; ++m) piv -= Lj[m] * Lj[m];
                vd sq;
                for (int l = 0; l < LANES; ++l) {
                    if (!(piv[l] > 0.0)) {
                        ok[l] = 0.0;
                        piv[l] = 1.0; /* keeps the failed lane finite; its flag is already set */
                    }
                    sq[l] = sqrt(piv[l]);
                }
                Lj[j] = sq;
                const vd inv = 1.0 / sq;
                for (int64_t i = j + 1; i < k; ++i) {
                    vd v;
                    for (int l = 0; l < LANES; ++l) v[l] = A[l][i * k + j];
                    vd *Li = Lm + i * (i + 1) / 2;
                    for (int64_t m = 0; m < j; ++m) v -= Li[m] * Lj[m];
                    Li[j] = v * inv;
                }
            }
            for (int l = 0; l < LANES && q0 + l < c1; ++l) {
                bad[q0 + l] = ok[l] == 0.0;
                failed |= ok[l] == 0.0;
            }
        }
        for (int l = 0; l < LANES; ++l)
            if (asym[l] > tol) {
                *tol_out = tol;
                return 1;
            }
        if (failed) {
            *tol_out = tol;
            *stop = c1;
            return 2;
        }
    }
    return 0;
}

int gtn_check_symmetric(int64_t nmat, int64_t k, const double *M, int64_t c_start, int64_t chunk, double rtol,
                        int definite, uint8_t *bad, double *tol_out, int64_t *stop) {
#define CASE(D) \
    case D:     \
        return check_body(D, nmat, M, c_start, chunk, rtol, definite, bad, tol_out, stop);
    switch (k) {
        CASE(1)
        CASE(2)
        CASE(3)
        CASE(6)
        CASE(7)
    default:
        if (k > KMAX) return -1;
        return check_body(k, nmat, M, c_start, chunk, rtol, definite, bad, tol_out, stop);
    }
#undef CASE
}

/* Inverses of symmetric positive definite matrices M (nmat, k, k) into out (nmat, k, k): Cholesky M = L L^T
 * (lower triangle read, as LAPACK's potrf with uplo = L), then M^-1 = L^-T L^-1, LANES matrices at once.
 * Returns 0, or 1 when some matrix is not positive definite (one of them in *bad), -1 for k > KMAX. */
INLINE int spd_inverse_body(const int64_t k, int64_t nmat, const double *M, double *out, int64_t *bad) {
    const int64_t kk = k * k;
    vd Lm[KMAX * (KMAX + 1) / 2], Li[KMAX * (KMAX + 1) / 2]; /* packed lower triangles of L and L^-1 */
    for (int64_t q0 = 0; q0 < nmat; q0 += LANES) {
        const double *A[LANES];
        for (int l = 0; l < LANES; ++l) A[l] = M + (q0 + l < nmat ? q0 + l : nmat - 1) * kk;
        for (int64_t j = 0; j < k; ++j) {
            vd piv;
            for (int l = 0; l < LANES; ++l) piv[l] = A[l][j * k + j];
            vd *Lj = Lm + j * (j + 1) / 2;
            for (int64_t m = 0; m < j; ++m) piv -= Lj[m] * Lj[m];
            vd sq;
            for (int l = 0; l < LANES; ++l) {
                if (!(piv[l] > 0.0)) {
                    *bad = q0 + l < nmat ? q0 + l : nmat - 1;
                    return 1;
                }
                sq[l] = sqrt(piv[l]);
            }
            Lj[j] = sq;
            const vd inv = 1.0 / sq;
            for (int64_t i = j + 1; i < k; ++i) {
                vd v;
                for (int l = 0; l < LANES; ++l) v[l] = A[l][i * k + j];
                vd *Lr = Lm + i * (i + 1) / 2;
                for (int64_t m = 0; m < j; ++m) v -= Lr[m] * Lj[m];
                Lr[j] = v * inv;
            }
        }
        /* L^-1 by forward substitution, column by column (lower triangular). */
        for (int64_t j = 0; j < k; ++j) {
            Li[j * (j + 1) / 2 + j] = 1.0 / Lm[j * (j + 1) / 2 + j];
            for (int64_t i = j + 1; i < k; ++i) {
                const vd *Lr = Lm + i * (i + 1) / 2;
                vd v = splat(0.0);
                for (int64_t m = j; m < i; ++m) v -= Lr[m] * Li[m * (m + 1) / 2 + j];
                Li[i * (i + 1) / 2 + j] = v / Lr[i];
            }
        }
        /* M^-1 = L^-T L^-1: entry (i, j), i >= j, is sum over m >= i of Li[m][i] Li[m][j]. */
        for (int64_t i = 0; i < k; ++i)
            for (int64_t j = 0; j <= i; ++j) {
                vd v = splat(0.0);
                for (int64_t m = i; m < k; ++m) v += Li[m * (m + 1) / 2 + i] * Li[m * (m + 1) / 2 + j];
                for (int l = 0; l < LANES && q0 + l < nmat; ++l) {
                    out[(q0 + l) * kk + i * k + j] = v[l];
                    out[(q0 + l) * kk + j * k + i] = v[l];
                }
            }
    }
    return 0;
}

int gtn_spd_inverse(int64_t nmat, int64_t k, const double *M, double *out, int64_t *bad) {
#define CASE(D) \
    case D:     \
        return spd_inverse_body(D, nmat, M, out, bad);
    switch (k) {
        CASE(1)
        CASE(2)
        CASE(3)
        CASE(6)
        CASE(7)
    default:
        if (k > KMAX) return -1;
        return spd_inverse_body(k, nmat, M, out, bad);
    }
#undef CASE
}

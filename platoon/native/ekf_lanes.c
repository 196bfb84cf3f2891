/* The small-estimator information update, LANES estimators at a time (platoon-toolkit).

   platoon/native.py compiles this file on first use and loads it with ctypes;
   platoon/kernels.py calls it for large batches and keeps its numba kernel as the fallback
   (when no C compiler is found) and as the reference the tests hold this one to.

   Per estimator (SPEC section 3, Eq. 3, information form), on its kept states (every active
   slot, and every inactive one whose block is not a unit block without correlation):

     J = C^T R^-1 C,  g = C^T R^-1 nu,  Y = P^-1 + J,  P+ = Y^-1,  dx = P+ g,
     NIS = nu^T R^-1 nu - g^T dx,  log det S = log det R + log det P + log det Y,

   P^-1 and Y^-1 from Cholesky factors (L^-T L^-1). The estimators of a group sit in the
   LANES lanes of every matrix element: M[(i * S + j) * LANES + l] = M_l[i, j], so that each
   scalar step of the factorizations is one SIMD instruction over the group. The three dense
   passes (Cholesky, triangular inverse, Gram product) are dot products over blocks of RB rows
   or columns held in registers. A group is padded to its largest member with unit blocks,
   which leave the other members' numbers exactly as they are. */
#include <math.h>
#include <string.h>

#define LANES 8
#define RB 8
#define MAX_STATES 64

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define MULTIVERSION __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define MULTIVERSION
#endif
#if defined(__GNUC__)
#define INLINE static inline __attribute__((always_inline))
#else
#define INLINE static inline
#endif

/* One lane-vector: LANES doubles (GCC/Clang vector extension), allowed to alias doubles. */
typedef double vec __attribute__((vector_size(LANES * sizeof(double)), aligned(sizeof(double)), may_alias));
#define V(p) (*(vec *)(p))

int platoon_lanes_width(void) { return LANES; }
/* Row stride the work buffers need for n states: a multiple of RB with RB rows to spare. */
long platoon_lanes_stride(long n) { return ((n + RB - 1) / RB) * RB + RB; }

/* Left-looking Cholesky of the lower triangle of A[:K, :K] (in place), pivots to piv. Rows
   K .. K + RB - 1 of the buffer are scratch (never read by rows < K). */
INLINE void cholesky(double *A, long S, long K, double *piv) {
    for (long k = 0; k < K; k++) {
        const double *lk = A + k * S * LANES;
        vec d = V(lk + k * LANES);
        for (long p = 0; p < k; p++) {
            vec x = V(lk + p * LANES);
            d -= x * x;
        }
        V(piv + k * LANES) = d;
        vec s = d;
        for (int l = 0; l < LANES; l++) s[l] = sqrt(d[l]);
        V(A + (k * S + k) * LANES) = s;
        vec r = 1.0 / s;
        for (long i0 = k + 1; i0 < K; i0 += RB) {
            vec acc[RB];
            const double *ai = A + i0 * S * LANES;
            for (int t = 0; t < RB; t++) acc[t] = V(ai + (t * S + k) * LANES);
            for (long p = 0; p < k; p++) {
                vec b = V(lk + p * LANES);
                for (int t = 0; t < RB; t++) acc[t] -= V(ai + (t * S + p) * LANES) * b;
            }
            for (int t = 0; t < RB; t++) V(A + ((i0 + t) * S + k) * LANES) = acc[t] * r;
        }
    }
}

/* Li = L^-1 by rows (L lower, Li's rows written in full: zero above the diagonal). */
INLINE void lower_inverse(const double *L, double *Li, long S, long K) {
    const vec zero = {0.0};
    for (long i = 0; i < K; i++) {
        double *ri = Li + i * S * LANES;
        const double *li = L + i * S * LANES;
        vec d = 1.0 / V(li + i * LANES);
        for (long q0 = 0; q0 < i; q0 += RB) {
            vec acc[RB];
            for (int t = 0; t < RB; t++) acc[t] = zero;
            for (long p = q0; p < i; p++) {
                vec b = V(li + p * LANES);
                const double *rp = Li + (p * S + q0) * LANES;
                for (int t = 0; t < RB; t++) acc[t] -= b * V(rp + t * LANES);
            }
            for (int t = 0; t < RB; t++) V(ri + (q0 + t) * LANES) = acc[t] * d;
        }
        for (long q = i; q < S; q++) V(ri + q * LANES) = zero;
        V(ri + i * LANES) = d;
    }
}

/* Lower triangle of G += Li^T Li: G[p, q] += sum_{i >= p} Li[i, p] Li[i, q] for q <= p. */
INLINE void gram(const double *Li, double *G, long S, long K) {
    for (long p = 0; p < K; p++) {
        double *gp = G + p * S * LANES;
        for (long q0 = 0; q0 <= p; q0 += RB) {
            vec acc[RB];
            for (int t = 0; t < RB; t++) acc[t] = V(gp + (q0 + t) * LANES);
            for (long i = p; i < K; i++) {
                const double *ri = Li + i * S * LANES;
                vec b = V(ri + p * LANES);
                for (int t = 0; t < RB; t++) acc[t] += b * V(ri + (q0 + t) * LANES);
            }
            long top = p - q0 + 1 < RB ? p - q0 + 1 : RB;
            for (long t = 0; t < top; t++) V(gp + (q0 + t) * LANES) = acc[t];
        }
    }
}

/* sum of log pivots of lane l, NaN if one is not > 0 (not positive definite). */
static double log_pivots(const double *piv, long K, int l) {
    double ld = 0.0;
    for (long j = 0; j < K; j++) {
        double s = piv[j * LANES + l];
        if (!(s > 0.0)) return NAN;
        ld += log(s);
    }
    return ld;
}

/* Estimators by_size[g * LANES + l] of groups g_lo .. g_hi - 1.
   P (B, N, N); pos (B, N / 4): compressed first state of each slot, -1 if left out; kept (B,);
   rows of estimator e: order[start[e] .. start[e + 1]); a1, a2, H1 (m, 4), H2 (m, 4), nu, var,
   valid (m,). work: 4 S S LANES + 3 S LANES doubles, 64-byte aligned (S from
   platoon_lanes_stride(N)). Outputs out (B, N, N), dx (B, N), nis, logdet (B,), status (B,):
   0, or 1 if P and 2 if P^-1 + J is not positive definite. */
MULTIVERSION
int platoon_lanes_update(long B, long N, long S, long g_lo, long g_hi, const double *P, const long *pos,
                         const long *kept, const long *by_size, const long *start, const long *order,
                         const long *a1, const long *a2, const double *H1, const double *H2,
                         const double *nu, const double *var, const unsigned char *valid, double *work,
                         double *out, double *dx, double *nis, double *logdet, long *status) {
    if (N > MAX_STATES || N % 4 != 0) return -1; /* the index table below holds MAX_STATES */
    const long M = S * S * LANES, n = N / 4;
    double *A = work, *Y = work + M, *W = work + 2 * M, *G = work + 3 * M;
    double *g = work + 4 * M, *pivA = g + S * LANES, *pivY = pivA + S * LANES;
    const vec zero = {0.0};
    for (long grp = g_lo; grp < g_hi; grp++) {
        long lo = grp * LANES, n_in = B - lo < LANES ? B - lo : LANES, Ks = 4;
        double wnn[LANES], ldR[LANES];
        long sel[LANES][MAX_STATES];
        for (int l = 0; l < n_in; l++) {
            long K = kept[by_size[lo + l]];
            if (K > Ks) Ks = K;
        }
        for (long i = 0; i < Ks; i++) {
            V(g + i * LANES) = zero;
            for (long j = 0; j <= i; j++) {
                V(A + (i * S + j) * LANES) = zero;
                V(Y + (i * S + j) * LANES) = zero;
            }
            A[(i * S + i) * LANES + 0] = 1.0;
            for (int l = 1; l < LANES; l++) A[(i * S + i) * LANES + l] = 1.0;
        }
        for (int l = 0; l < n_in; l++) {
            long e = by_size[lo + l], K = kept[e], k = 0;
            const long *pe = pos + e * n;
            const double *Pe = P + e * N * N;
            for (long s = 0; s < n; s++)
                if (pe[s] >= 0)
                    for (int c = 0; c < 4; c++) sel[l][k++] = 4 * s + c;
            for (long i = 0; i < K; i++)
                for (long j = 0; j <= i; j++) A[(i * S + j) * LANES + l] = Pe[sel[l][i] * N + sel[l][j]];
            /* The rows of one measurement (consecutive, same slots) are summed into an 8 x 8
               block first, then added to Y once: J's blocks (a1, a1), (a1, a2), (a2, a2). */
            double w_nn = 0.0, ld = 0.0, Wb[8][8], gb[8];
            long ca = -1, cb = -1;
            for (long q = start[e]; q <= start[e + 1]; q++) {
                long r = q < start[e + 1] ? order[q] : -1;
                if (r >= 0 && !valid[r]) continue;
                if (ca >= 0 && (r < 0 || a1[r] != ca || a2[r] != cb)) {
                    long col[8];
                    for (int c = 0; c < 4; c++) {
                        col[c] = pe[ca] + c;
                        col[4 + c] = pe[cb] + c;
                    }
                    for (int u = 0; u < 8; u++) {
                        long cu = col[u];
                        g[cu * LANES + l] += gb[u];
                        for (int v = 0; v < 8; v++)
                            if (col[v] <= cu) Y[(cu * S + col[v]) * LANES + l] += Wb[u][v];
                    }
                    ca = -1;
                }
                if (r < 0) break;
                if (ca < 0) {
                    ca = a1[r];
                    cb = a2[r];
                    memset(Wb, 0, sizeof Wb);
                    memset(gb, 0, sizeof gb);
                }
                double w = 1.0 / var[r], wnu = w * nu[r], h[8];
                w_nn += wnu * nu[r];
                ld += log(var[r]);
                for (int c = 0; c < 4; c++) {
                    h[c] = H1[r * 4 + c];
                    h[4 + c] = H2[r * 4 + c];
                }
                for (int u = 0; u < 8; u++) {
                    gb[u] += wnu * h[u];
                    double whu = w * h[u];
                    for (int v = 0; v < 8; v++) Wb[u][v] += whu * h[v];
                }
            }
            wnn[l] = w_nn;
            ldR[l] = ld;
        }
        cholesky(A, S, Ks, pivA);
        lower_inverse(A, W, S, Ks);
        gram(W, Y, S, Ks); /* Y = P^-1 + J */
        cholesky(Y, S, Ks, pivY);
        lower_inverse(Y, W, S, Ks);
        for (long i = 0; i < Ks; i++)
            for (long j = 0; j <= i; j++) V(G + (i * S + j) * LANES) = zero;
        gram(W, G, S, Ks); /* P+ = Y^-1 */
        for (int l = 0; l < n_in; l++) {
            long e = by_size[lo + l], K = kept[e];
            double ldP = log_pivots(pivA, Ks, l), ldY = log_pivots(pivY, Ks, l);
            if (ldP != ldP || ldY != ldY) {
                status[e] = ldP != ldP ? 1 : 2;
                nis[e] = 0.0;
                logdet[e] = 0.0;
                continue;
            }
            double *oe = out + e * N * N, *de = dx + e * N, gd = 0.0;
            const long *pe = pos + e * n;
            memset(oe, 0, sizeof(double) * N * N);
            memset(de, 0, sizeof(double) * N);
            for (long s = 0; s < n; s++)
                if (pe[s] < 0)
                    for (int c = 0; c < 4; c++) oe[(4 * s + c) * N + 4 * s + c] = 1.0;
            for (long i = 0; i < K; i++) {
                double t = 0.0;
                for (long j = 0; j < K; j++) {
                    double v = j <= i ? G[(i * S + j) * LANES + l] : G[(j * S + i) * LANES + l];
                    t += v * g[j * LANES + l];
                    oe[sel[l][i] * N + sel[l][j]] = v;
                }
                de[sel[l][i]] = t;
                gd += g[i * LANES + l] * t;
            }
            status[e] = 0;
            nis[e] = wnn[l] - gd;
            logdet[e] = ldR[l] + ldP + ldY;
        }
    }
    return 0;
}

/* The bgc C runtime (see bgc_runtime.h): each function loop for loop as the numpy runtime
   computes it, so that the generated C and Python agree. */
#ifndef BGC_RUNTIME_H
#include "bgc_runtime.h"
#endif

#define BGC_NAN_AS_ZERO(v) (isnan(v) ? 0.0 : (v))

/* 1 if v is NaN or infinite: an integer test of the exponent bits, branch-free. */
static uint64_t BGC_RT(nonfinite)(double v)
{
    uint64_t bits;
    memcpy(&bits, &v, sizeof bits);
    return (uint64_t)((~bits & UINT64_C(0x7ff0000000000000)) == 0);
}

/* 1 if the n rows of width values of a (row k at a + k*stride) are all finite; an integer
   OR over the bits vectorises (a floating-point sum would be one long chain). */
static int BGC_RT(finite_rows)(size_t n, size_t width, const double *a, ptrdiff_t stride)
{
    size_t k, j;
    uint64_t bad = 0;
    if (stride == (ptrdiff_t)width) { /* contiguous rows: one flat loop */
        for (k = 0; k < n * width; ++k) bad |= BGC_RT(nonfinite)(a[k]);
        return bad == 0;
    }
    for (k = 0; k < n; ++k)
        for (j = 0; j < width; ++j) bad |= BGC_RT(nonfinite)(a[(ptrdiff_t)k * stride + (ptrdiff_t)j]);
    return bad == 0;
}

/* alarm = J > thresholds (n rows of k values); a NaN J raises none. */
static int BGC_RT(alarms)(size_t n, size_t k, const double *J, ptrdiff_t J_stride,
                          const double *thresholds, int *alarm, ptrdiff_t alarm_stride)
{
    size_t i, c;
    if (n == 0 || k == 0 || J == NULL || thresholds == NULL || alarm == NULL) return BGC_EINVAL;
    if (J_stride < (ptrdiff_t)k || alarm_stride < (ptrdiff_t)k) return BGC_EINVAL;
    for (i = 0; i < n; ++i)
        for (c = 0; c < k; ++c)
            alarm[(ptrdiff_t)i * alarm_stride + (ptrdiff_t)c] =
                J[(ptrdiff_t)i * J_stride + (ptrdiff_t)c] > thresholds[c];
    return BGC_OK;
}

/* J_L per column of r (n rows of k) over the last samples rows, from row t0 on. */
static int BGC_RT(evaluation_function)(size_t n, size_t k, double dt, size_t samples, size_t t0,
                                       const double *r, ptrdiff_t r_stride, double *J,
                                       ptrdiff_t J_stride)
{
    size_t i, c, q;
    if (n == 0 || k == 0 || samples == 0 || r == NULL || J == NULL) return BGC_EINVAL;
    if (r_stride < (ptrdiff_t)k || J_stride < (ptrdiff_t)k || !(dt > 0.0)) return BGC_EINVAL;
    for (i = 0; i < n; ++i) {
        for (c = 0; c < k; ++c) {
            double s = 0.0;
            if (i < t0 + samples - 1) {
                J[(ptrdiff_t)i * J_stride + (ptrdiff_t)c] = NAN;
                continue;
            }
            for (q = i + 1 - samples; q <= i; ++q) {
                const double v = r[(ptrdiff_t)q * r_stride + (ptrdiff_t)c];
                s += v * v * dt;
            }
            J[(ptrdiff_t)i * J_stride + (ptrdiff_t)c] = sqrt(s);
        }
    }
    return BGC_OK;
}

#ifdef BGC_RT_WITH_WINDOW_SUMS
/* The sliding-window IEARRs over n rows: r[k, i] = sum_j (dt sum_q tau_q w_ij[q]
   e[k - window + q, j] + bound[i, j] e[k, j]), plus dt sum_q tau_q kgrid_i[q]
   difference[k - window + q, i] when kgrid is not NULL (the exact form; difference: n rows
   of nr); tau the trapezoid weights, grid: nr x ny rows of window + 1 weights; NaN for
   k < window. */
static void BGC_RT(window_sums)(size_t n, size_t nr, size_t ny, size_t window, double dt,
                                const double *grid, const double *bound, const double *e,
                                ptrdiff_t e_stride, const double *kgrid,
                                const double *difference, double *r, ptrdiff_t r_stride)
{
    size_t k, i, j, q;
    for (k = 0; k < n; ++k) {
        double *out = r + (ptrdiff_t)k * r_stride;
        for (i = 0; i < nr; ++i) {
            double total = 0.0, s = 0.0;
            if (k < window) { out[i] = NAN; continue; }
            for (j = 0; j < ny; ++j) {
                const double *w = grid + (i * ny + j) * (window + 1);
                double acc = 0.0;
                for (q = 0; q <= window; ++q) {
                    const double c = (q == 0 || q == window) ? 0.5 : 1.0;
                    acc += c * w[q] * e[((ptrdiff_t)(k - window + q)) * e_stride + (ptrdiff_t)j];
                }
                total += acc * dt + bound[i * ny + j] * e[(ptrdiff_t)k * e_stride + (ptrdiff_t)j];
            }
            for (q = 0; kgrid != NULL && q <= window; ++q) {
                const double c = (q == 0 || q == window) ? 0.5 : 1.0;
                s += c * kgrid[i * (window + 1) + q] * difference[(k - window + q) * nr + i];
            }
            out[i] = kgrid == NULL ? total : total + s * dt;
        }
    }
}
#endif

#ifdef BGC_RT_WITH_ABSOLUTE
/* The paper's IEARRs (47) over n rows from t = 0: r[k, row] = the sum over the terms of
   coefficient times the integrations-fold cumulative trapezoid integral of t^power
   e_output, kept in running accumulators; value, last: terms x levels doubles. */
static void BGC_RT(absolute_sums)(size_t n, size_t nr, size_t terms, size_t levels,
                                  const size_t *row, const size_t *output,
                                  const size_t *integrations, const size_t *power,
                                  const double *coefficient, double dt, const double *e,
                                  ptrdiff_t e_stride, double *r, ptrdiff_t r_stride,
                                  double *value, double *last)
{
    size_t k, i, a, level;
    for (i = 0; i < terms * levels; ++i) { value[i] = 0.0; last[i] = 0.0; }
    for (k = 0; k < n; ++k) {
        const double t = (double)k * dt;
        double *out = r + (ptrdiff_t)k * r_stride;
        for (i = 0; i < nr; ++i) out[i] = 0.0;
        for (a = 0; a < terms; ++a) {
            double *v = value + a * levels, *l = last + a * levels, base = 1.0;
            for (i = 0; i < power[a]; ++i) base = i == 0 ? t : base * t;
            v[0] = base * e[(ptrdiff_t)k * e_stride + (ptrdiff_t)output[a]];
            for (level = 1; level <= integrations[a]; ++level)
                v[level] = k == 0 ? 0.0 : l[level] + (v[level - 1] + l[level - 1]) * (dt / 2);
            for (i = 0; i <= integrations[a]; ++i) l[i] = v[i];
            out[row[a]] += coefficient[a] * v[integrations[a]];
        }
    }
}
#endif

#ifdef BGC_RT_WITH_STREAM
/* C = A B for n x n row-major matrices. */
static void BGC_RT(matmul)(size_t n, const double *a, const double *b, double *c)
{
    size_t i, j, q;
    for (i = 0; i < n; ++i)
        for (j = 0; j < n; ++j) {
            double s = 0.0;
            for (q = 0; q < n; ++q) s += a[i * n + q] * b[q * n + j];
            c[i * n + j] = s;
        }
}

/* Solve A X = B in place (A n x n destroyed, B n x n becomes X); 0 if singular. */
static int BGC_RT(solve)(size_t n, double *a, double *b)
{
    size_t i, j, q, best;
    for (q = 0; q < n; ++q) {
        best = q;
        for (i = q + 1; i < n; ++i)
            if (fabs(a[i * n + q]) > fabs(a[best * n + q])) best = i;
        if (a[best * n + q] == 0.0) return 0;
        if (best != q)
            for (j = 0; j < n; ++j) {
                double t = a[q * n + j]; a[q * n + j] = a[best * n + j]; a[best * n + j] = t;
                t = b[q * n + j]; b[q * n + j] = b[best * n + j]; b[best * n + j] = t;
            }
        for (i = q + 1; i < n; ++i) {
            const double f = a[i * n + q] / a[q * n + q];
            for (j = q; j < n; ++j) a[i * n + j] -= f * a[q * n + j];
            for (j = 0; j < n; ++j) b[i * n + j] -= f * b[q * n + j];
        }
    }
    for (q = n; q-- > 0;) {
        for (j = 0; j < n; ++j) {
            double s = b[q * n + j];
            for (i = q + 1; i < n; ++i) s -= a[q * n + i] * b[i * n + j];
            b[q * n + j] = s / a[q * n + q];
        }
    }
    return 1;
}

/* a <- D^-1 a D for n x n row-major a, d the diagonal of D: powers of two that bring each
   row's and column's off-diagonal 1-norms within a factor 2 of each other (Parlett & Reinsch
   1969, as LAPACK's dgebal without permutations); an exact similarity. The same loop as
   bgc.codegen.runtime.balance (at most 64 sweeps). */
static void BGC_RT(balance)(size_t n, double *a, double *d)
{
    size_t i, j;
    int sweep, converged = 0;
    for (i = 0; i < n; ++i) d[i] = 1.0;
    for (sweep = 0; sweep < 64 && !converged; ++sweep) {
        converged = 1;
        for (i = 0; i < n; ++i) {
            double c = 0.0, r = 0.0, f = 1.0, s;
            for (j = 0; j < n; ++j) {
                if (j != i) {
                    c += fabs(a[j * n + i]);
                    r += fabs(a[i * n + j]);
                }
            }
            if (c == 0.0 || r == 0.0) continue;
            s = c + r;
            while (c < r / 2.0 && f < 1e150) { f *= 2.0; c *= 4.0; }
            while (c >= r * 2.0 && f > 1e-150) { f /= 2.0; c /= 4.0; }
            if ((c + r) / f < 0.95 * s) {
                converged = 0;
                d[i] *= f;
                for (j = 0; j < n; ++j) {
                    a[i * n + j] /= f;
                    a[j * n + i] *= f;
                }
            }
        }
    }
}

/* exp(a) for n x n row-major a (destroyed), by Pade 13 with scaling and squaring (Higham
   2005) of the balanced matrix (balance: exp(a) = D exp(D^-1 a D) D^-1), as
   bgc.codegen.runtime.expm; work holds 7 n x n matrices (D's diagonal is kept in v until
   u is formed, then in a); 0 if a is not finite. */
static int BGC_RT(expm)(size_t n, double *a, double *out, double *work)
{
    static const double b[14] = {64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
        1187353796428800.0, 129060195264000.0, 10559470521600.0, 670442572800.0,
        33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0};
    double *a2 = work, *a4 = work + n * n, *a6 = work + 2 * n * n, *u = work + 3 * n * n;
    double *v = work + 4 * n * n, *t1 = work + 5 * n * n, *t2 = work + 6 * n * n;
    double norm = 0.0, scale;
    size_t i, j;
    int squarings = 0;
    for (i = 0; i < n * n; ++i)
        if (!isfinite(a[i])) return 0;
    BGC_RT(balance)(n, a, v);
    for (j = 0; j < n; ++j) {
        double col = 0.0;
        for (i = 0; i < n; ++i) col += fabs(a[i * n + j]);
        if (col > norm) norm = col;
    }
    if (!isfinite(norm)) return 0;
    if (norm > 5.371920351148152) squarings = (int)ceil(log2(norm / 5.371920351148152));
    scale = ldexp(1.0, -squarings);
    for (i = 0; i < n * n; ++i) a[i] *= scale;
    BGC_RT(matmul)(n, a, a, a2);
    BGC_RT(matmul)(n, a2, a2, a4);
    BGC_RT(matmul)(n, a4, a2, a6);
    for (i = 0; i < n * n; ++i) t1[i] = b[13] * a6[i] + b[11] * a4[i] + b[9] * a2[i];
    BGC_RT(matmul)(n, a6, t1, t2);
    for (i = 0; i < n * n; ++i)
        t2[i] += b[7] * a6[i] + b[5] * a4[i] + b[3] * a2[i] + (i % (n + 1) == 0 ? b[1] : 0.0);
    BGC_RT(matmul)(n, a, t2, u);
    for (i = 0; i < n; ++i) a[i] = v[i]; /* D's diagonal: a is free from here */
    for (i = 0; i < n * n; ++i) t1[i] = b[12] * a6[i] + b[10] * a4[i] + b[8] * a2[i];
    BGC_RT(matmul)(n, a6, t1, v);
    for (i = 0; i < n * n; ++i)
        v[i] += b[6] * a6[i] + b[4] * a4[i] + b[2] * a2[i] + (i % (n + 1) == 0 ? b[0] : 0.0);
    for (i = 0; i < n * n; ++i) { t1[i] = v[i] - u[i]; out[i] = v[i] + u[i]; }
    if (!BGC_RT(solve)(n, t1, out)) return 0;
    while (squarings-- > 0) {
        BGC_RT(matmul)(n, out, out, t1);
        for (i = 0; i < n * n; ++i) out[i] = t1[i];
    }
    for (i = 0; i < n; ++i)
        for (j = 0; j < n; ++j) out[i * n + j] = out[i * n + j] * a[i] / a[j];
    return 1;
}

/* Phi = exp((A - L C) dt), Gamma = its integral over one step and Gamma1 = the integral of
   exp((A - L C) s) (dt - s) / dt (A n x n, C p x n, L n x p): the first block row of the
   exponential of [[(A - L C) dt, I dt, 0], [0, 0, I], [0, 0, 0]]; work: 9 (3n)^2 doubles; 0
   if the exponential fails. */
static int BGC_RT(discretise)(size_t n, size_t p, const double *A, const double *C,
                              const double *L, double dt, double *Phi, double *Gamma,
                              double *Gamma1, double *work)
{
    const size_t w = 3 * n;
    double *scratch = work, *block = work + 7 * w * w, *result = work + 8 * w * w;
    size_t i, j, q;
    for (i = 0; i < w * w; ++i) block[i] = 0.0;
    for (i = 0; i < n; ++i) {
        for (j = 0; j < n; ++j) {
            double s = A[i * n + j];
            for (q = 0; q < p; ++q) s -= L[i * p + q] * C[q * n + j];
            block[i * w + j] = s * dt;
        }
        block[i * w + n + i] = dt;
        block[(n + i) * w + 2 * n + i] = 1.0;
    }
    if (!BGC_RT(expm)(w, block, result, scratch)) return 0;
    for (i = 0; i < n; ++i)
        for (j = 0; j < n; ++j) {
            Phi[i * n + j] = result[i * w + j];
            Gamma[i * n + j] = result[i * w + n + j];
            Gamma1[i * n + j] = result[i * w + 2 * n + j];
        }
    return 1;
}

/* 1 if the spectral radius of phi (n x n) is below 1, shown by a power phi^(2^q), q <= 62,
   of infinity norm below 1 (rho^N <= ||phi^N||); work: 2 n^2 doubles. */
static int BGC_RT(power_stable)(size_t n, const double *phi, double *work)
{
    double *pw = work, *tmp = work + n * n;
    size_t i, j, q;
    for (i = 0; i < n * n; ++i) pw[i] = phi[i];
    for (q = 0; q <= 62; ++q) {
        double norm = 0.0;
        for (i = 0; i < n; ++i) {
            double row = 0.0;
            for (j = 0; j < n; ++j) row += fabs(pw[i * n + j]);
            if (isnan(row) || row > norm) norm = row; /* a NaN stays */
        }
        if (!isfinite(norm)) return 0;
        if (norm < 1.0) return 1;
        BGC_RT(matmul)(n, pw, pw, tmp);
        for (i = 0; i < n * n; ++i) pw[i] = tmp[i];
    }
    return 0;
}

/* 1 if Phi' P Phi < exp(-2 beta dt) P for Phi = exp(a_cl dt), given gamma = the integral of
   exp(a_cl s) over the step: with E = Phi - I = a_cl gamma, the matrix D = expm1(-2 beta dt)
   P - (E' P + P E + E' P E), scaled by its diagonal, has a Cholesky factor (no pivot <= 0).
   work: 3 n^2 + n doubles. */
static int BGC_RT(decay_certified)(size_t n, const double *a_cl, const double *gamma,
                                   const double *P, double beta, double dt, double *work)
{
    double *e = work, *pe = work + n * n, *d = work + 2 * n * n, *scale = work + 3 * n * n;
    const double shrink = expm1(-2.0 * beta * dt);
    size_t i, j, q;
    BGC_RT(matmul)(n, a_cl, gamma, e);
    BGC_RT(matmul)(n, P, e, pe);
    for (i = 0; i < n; ++i)
        for (j = 0; j < n; ++j) {
            double s = 0.0;
            for (q = 0; q < n; ++q) s += e[q * n + i] * pe[q * n + j];
            d[i * n + j] = shrink * P[i * n + j] - (pe[i * n + j] + pe[j * n + i] + s);
        }
    for (i = 0; i < n; ++i) {
        if (!(d[i * n + i] > 0.0) || !isfinite(d[i * n + i])) return 0;
        scale[i] = 1.0 / sqrt(d[i * n + i]);
    }
    for (i = 0; i < n; ++i)
        for (j = 0; j <= i; ++j) {
            double s = 0.5 * (d[i * n + j] + d[j * n + i]) * scale[i] * scale[j];
            if (!isfinite(s)) return 0;
            d[i * n + j] = s;
        }
    for (j = 0; j < n; ++j) { /* lower Cholesky factor, in place */
        double pivot = d[j * n + j];
        for (q = 0; q < j; ++q) pivot -= d[j * n + q] * d[j * n + q];
        if (!(pivot > 0.0)) return 0;
        d[j * n + j] = sqrt(pivot);
        for (i = j + 1; i < n; ++i) {
            double s = d[i * n + j];
            for (q = 0; q < j; ++q) s -= d[i * n + q] * d[j * n + q];
            d[i * n + j] = s / d[j * n + j];
        }
    }
    return 1;
}

/* detector_init's acceptance of the sampled observer, the test of the Python Detector
   (stability_problem): the certified decay when P is not NULL, else (or when that fails)
   the power test; work: 4 n^2 + n doubles. */
static int BGC_RT(sampled_stable)(size_t n, size_t p, const double *A, const double *C,
                                  const double *L, const double *Phi, const double *Gamma,
                                  const double *P, double beta, double dt, double *work)
{
    int stable = 0;
    size_t i, j, q;
    if (P != NULL) {
        double *a_cl = work, *scratch = work + n * n;
        for (i = 0; i < n; ++i)
            for (j = 0; j < n; ++j) {
                double s = A[i * n + j];
                for (q = 0; q < p; ++q) s -= L[i * p + q] * C[q * n + j];
                a_cl[i * n + j] = s;
            }
        stable = BGC_RT(decay_certified)(n, a_cl, Gamma, P, beta, dt, scratch);
    }
    if (!stable) stable = BGC_RT(power_stable)(n, Phi, work);
    return stable;
}

/* e = y - C x_hat - D u (C p x n, D p x mi). */
static void BGC_RT(output_error)(size_t n, size_t p, size_t mi, const double *C,
                                 const double *D, const double *x_hat, const double *y,
                                 const double *u, double *e)
{
    size_t i, j;
    for (j = 0; j < p; ++j) {
        double s = y[j];
        for (i = 0; i < n; ++i) s -= C[j * n + i] * x_hat[i];
        for (i = 0; i < mi; ++i) s -= D[j * mi + i] * u[i];
        e[j] = s;
    }
}

/* The history of depth rows of e and y (p values) and u (ms values), oldest first: shift
   by one row and append this sample. */
static void BGC_RT(history_push)(size_t depth, size_t p, size_t ms, double *e_rows,
                                 double *y_rows, double *u_rows, const double *e,
                                 const double *y, const double *u)
{
    const size_t last = depth - 1;
    size_t i;
    for (i = 0; i + p < depth * p; ++i) { e_rows[i] = e_rows[i + p]; y_rows[i] = y_rows[i + p]; }
    for (i = 0; i + ms < depth * ms; ++i) u_rows[i] = u_rows[i + ms];
    for (i = 0; i < p; ++i) { e_rows[last * p + i] = e[i]; y_rows[last * p + i] = y[i]; }
    for (i = 0; i < ms; ++i) u_rows[last * ms + i] = u[i];
}

#endif

#ifdef BGC_RT_WITH_JL
/* J_L at sample k: the running sum over the last `samples` squares r^2 dt (squares: samples
   rows of nr), re-synchronised each window; NaN before a full window or with a NaN square
   in it; alarm = J > thresholds when both are not NULL. slot = (k - t0) % samples (kept by
   the caller, one counter for every family). */
BGC_RT_INLINE void BGC_RT(jl_step)(size_t nr, size_t k, size_t t0, size_t samples, size_t slot,
                                   double dt, const double *r, double *restrict squares,
                                   double *restrict sum, size_t *restrict nans, double *J,
                                   const double *thresholds, int *alarm)
{
    size_t i, j;
    if (k >= t0) {
        double *sq = squares + slot * nr;
        for (j = 0; j < nr; ++j) {
            const double v = r[j] * r[j] * dt;
            sum[j] += BGC_NAN_AS_ZERO(v) - BGC_NAN_AS_ZERO(sq[j]);
            nans[j] += (size_t)(isnan(v) != 0);
            nans[j] -= (size_t)(isnan(sq[j]) != 0);
            sq[j] = v;
        }
        if (slot == samples - 1) {
            for (j = 0; j < nr; ++j) {
                double s = 0.0;
                for (i = 0; i < samples; ++i) s += BGC_NAN_AS_ZERO(squares[i * nr + j]);
                sum[j] = s;
            }
        }
    }
    for (j = 0; j < nr; ++j) {
        const int full = k >= t0 && k - t0 + 1 >= samples && nans[j] == 0;
        J[j] = full ? sqrt(fmax(sum[j], 0.0)) : NAN;
        if (thresholds != NULL && alarm != NULL) alarm[j] = J[j] > thresholds[j];
    }
}
#endif

#ifdef BGC_RT_WITH_STREAM
/* yd = y - D u (D p x mi), the outputs the plant's state decides. */
static void BGC_RT(measured)(size_t p, size_t mi, const double *D, const double *y,
                             const double *u, double *yd)
{
    size_t j, q;
    for (j = 0; j < p; ++j) {
        yd[j] = y[j];
        for (q = 0; q < mi; ++q) yd[j] -= D[j * mi + q] * u[q];
    }
}

/* The observer's forcing at a sample, w = f - A px + L yd (A n x n, L n x p). */
static void BGC_RT(observer_forcing)(size_t n, size_t p, const double *A, const double *L,
                                     const double *f, const double *px, const double *yd,
                                     double *w)
{
    size_t i, j;
    for (i = 0; i < n; ++i) {
        double s = f[i];
        for (j = 0; j < n; ++j) s -= A[i * n + j] * px[j];
        for (j = 0; j < p; ++j) s += L[i * p + j] * yd[j];
        w[i] = s;
    }
}

#ifdef BGC_RT_WITH_PREDICTOR
/* The predictor over a sample period, phi held: xp = Phi x_hat + Gamma w + G1L (yd1 - yd0)
   (G1L = Gamma1 L, n x p); dy: p doubles. */
static void BGC_RT(observer_predict)(size_t n, size_t p, const double *Phi,
                                     const double *Gamma, const double *G1L,
                                     const double *x_hat, const double *w, const double *yd0,
                                     const double *yd1, double *dy, double *xp)
{
    size_t i, j;
    for (j = 0; j < p; ++j) dy[j] = yd1[j] - yd0[j];
    for (i = 0; i < n; ++i) {
        double s = 0.0;
        for (j = 0; j < n; ++j) s += Phi[i * n + j] * x_hat[j];
        for (j = 0; j < n; ++j) s += Gamma[i * n + j] * w[j];
        for (j = 0; j < p; ++j) s += G1L[i * p + j] * dy[j];
        xp[i] = s;
    }
}
#endif

/* The corrector, the forcing linear over the period from w to f1 - A pxp + L yd1:
   x_hat <- Phi x_hat + (Gamma - Gamma1) w + Gamma1 f1 - Gamma1 A pxp + Gamma1 L yd1 (Gdiff,
   Gamma1, G1A = -Gamma1 A: n x n, G1L: n x p); next: n doubles. */
static void BGC_RT(observer_correct)(size_t n, size_t p, const double *Phi,
                                     const double *Gdiff, const double *Gamma1,
                                     const double *G1A, const double *G1L, const double *w,
                                     const double *f1, const double *pxp, const double *yd1,
                                     double *x_hat, double *next)
{
    size_t i, j;
    for (i = 0; i < n; ++i) {
        double s = 0.0;
        for (j = 0; j < n; ++j) s += Phi[i * n + j] * x_hat[j];
        for (j = 0; j < n; ++j) s += Gdiff[i * n + j] * w[j];
        for (j = 0; j < n; ++j) s += Gamma1[i * n + j] * f1[j];
        for (j = 0; j < n; ++j) s += G1A[i * n + j] * pxp[j];
        for (j = 0; j < p; ++j) s += G1L[i * p + j] * yd1[j];
        next[i] = s;
    }
    for (i = 0; i < n; ++i) x_hat[i] = next[i];
}
#endif

#ifdef BGC_RT_WITH_REGION
/* x = the Euclidean projection of z onto the region G x >= h (Goldfarb and Idnani's dual
   active-set method, identity Hessian): 0, or 1 if it did not end within 4 (rows + 1)^2 + 8
   steps (an empty region); active: n indices, work: n^2 + 3 n doubles. */
static int BGC_RT(project)(size_t n, const BGC_RT(region) *region, const double *z, double *x,
                           size_t *active, double *work)
{
    const size_t rows = region->rows, limit = 4 * (rows + 1) * (rows + 1) + 8;
    const double *G = region->G, *h = region->h;
    double *mult = work, *gram = work + n, *r = work + n + n * n, *dir = work + 2 * n + n * n;
    size_t na = 0, i, a, b, q, steps = 0;
    for (i = 0; i < n; ++i) x[i] = z[i];
    while (steps < limit) {
        size_t p = rows;
        double worst = 0.0, scale = 0.0, added = 0.0;
        for (i = 0; i < n; ++i) scale = fmax(scale, fabs(x[i]));
        for (q = 0; q < rows; ++q) {
            double s = -h[q], norm = 0.0;
            for (i = 0; i < n; ++i) { s += G[q * n + i] * x[i]; norm += fabs(G[q * n + i]); }
            if (s < -1e-12 * (fabs(h[q]) + norm * scale + 1.0)) {
                if (p == rows || s / norm < worst) { worst = s / norm; p = q; }
            }
        }
        if (p == rows) return 0;
        for (;;) {
            const double *g = &G[p * n];
            double partial = INFINITY, full = INFINITY, step, len = 0.0, gg = 0.0, gx = 0.0;
            size_t drop = na;
            if (++steps > limit) return 1;
            /* r = (N N')^-1 N g by Cholesky, N the active rows; dir = g - N' r */
            for (a = 0; a < na; ++a) {
                const double *ga = &G[active[a] * n];
                r[a] = 0.0;
                for (i = 0; i < n; ++i) r[a] += ga[i] * g[i];
                for (b = 0; b <= a; ++b) {
                    const double *gb = &G[active[b] * n];
                    double s = 0.0;
                    for (i = 0; i < n; ++i) s += ga[i] * gb[i];
                    for (q = 0; q < b; ++q) s -= gram[a * n + q] * gram[b * n + q];
                    if (b == a) {
                        if (!(s > 0.0)) return 1;
                        gram[a * n + a] = sqrt(s);
                    } else gram[a * n + b] = s / gram[b * n + b];
                }
            }
            for (a = 0; a < na; ++a) {
                for (q = 0; q < a; ++q) r[a] -= gram[a * n + q] * r[q];
                r[a] /= gram[a * n + a];
            }
            for (a = na; a-- > 0;) {
                for (q = a + 1; q < na; ++q) r[a] -= gram[q * n + a] * r[q];
                r[a] /= gram[a * n + a];
            }
            for (i = 0; i < n; ++i) {
                dir[i] = g[i];
                for (a = 0; a < na; ++a) dir[i] -= G[active[a] * n + i] * r[a];
                len += dir[i] * dir[i];
                gg += g[i] * g[i];
                gx += g[i] * x[i];
            }
            for (a = 0; a < na; ++a) {
                if (r[a] > 0.0 && mult[a] / r[a] < partial) { partial = mult[a] / r[a]; drop = a; }
            }
            if (len > 1e-14 * gg) full = -(gx - h[p]) / len;
            if (!isfinite(partial) && !isfinite(full)) return 1;
            step = fmin(partial, full);
            if (isfinite(full)) for (i = 0; i < n; ++i) x[i] += step * dir[i];
            for (a = 0; a < na; ++a) mult[a] -= step * r[a];
            added += step;
            if (full <= partial) {
                active[na] = p;
                mult[na] = added;
                ++na;
                break;
            }
            for (a = drop; a + 1 < na; ++a) { active[a] = active[a + 1]; mult[a] = mult[a + 1]; }
            --na;
        }
    }
    return 1;
}

/* px = x_hat, projected into the region when it left it; *outside = whether the estimate or
   the measured outputs yd (p values) left it; active and work as project's; 1 if the
   projection did not end. */
static int BGC_RT(region_step)(size_t n, size_t p, const BGC_RT(region) *region,
                               const double *x_hat, const double *yd, double *px, int *outside,
                               size_t *active, double *work)
{
    double scale = 0.0, yscale = 0.0;
    size_t i, j, q;
    *outside = 0;
    for (i = 0; i < n; ++i) px[i] = x_hat[i];
    for (i = 0; i < n; ++i) scale = fmax(scale, fabs(x_hat[i]));
    for (j = 0; j < p; ++j) yscale = fmax(yscale, fabs(yd[j]));
    for (q = 0; q < region->rows; ++q) {
        double s = -region->h[q];
        for (i = 0; i < n; ++i) s += region->G[q * n + i] * x_hat[i];
        if (s < -region->tol[q] * (1.0 + scale)) *outside = 1;
    }
    if (*outside && BGC_RT(project)(n, region, x_hat, px, active, work) != 0) return 1;
    for (q = 0; q < region->measured; ++q) {
        const size_t row = region->measured_row[q];
        double s = -region->h[row];
        for (j = 0; j < p; ++j) s += region->w[q * p + j] * yd[j];
        if (s < -region->tol[row] * (1.0 + yscale)) *outside = 1;
    }
    return 0;
}
#endif

#ifdef BGC_RT_WITH_WINDOW_MOMENTS
/* detector_init's window tables: wc[(i, j), q] *= dt^q (nr x width columns, powers up to D),
   binom[i][j] = (-1)^(i - j) C(i, j) (for shifting moments by one sample); zero the moments,
   the NaN counts and the ring of window + 1 rows. */
static void BGC_RT(window_init)(size_t nr, size_t width, size_t D, size_t window, double dt,
                                double *wc, double *binom, double *moments, size_t *ring_nans,
                                double *ring)
{
    double scale = 1.0;
    size_t i, j, q;
    for (q = 0; q <= D; ++q) {
        for (i = 0; i < nr * width; ++i) wc[i * (D + 1) + q] *= scale;
        scale *= dt;
    }
    for (i = 0; i <= D; ++i)
        for (j = 0; j <= D; ++j) {
            double c = 0.0;
            if (j <= i) {
                size_t t;
                c = 1.0;
                for (t = 0; t < j; ++t) c = c * (double)(i - t) / (double)(t + 1);
                if ((i - j) % 2 == 1) c = -c;
            }
            binom[i * (D + 1) + j] = c;
        }
    for (i = 0; i < (D + 1) * width; ++i) moments[i] = 0.0;
    for (i = 0; i < width; ++i) ring_nans[i] = 0;
    for (i = 0; i < (window + 1) * width; ++i) ring[i] = 0.0;
}

/* One sample k of the sliding IEARR over W + 1 samples by running moments (as the Python
   Detector._iearr): of the width window columns z (e, then in the exact form Psi(y) - Psi(y -
   e) per row) the first cols, moments up to degree d (laid out for D), shifted by the binomial
   identity and recomputed from the ring once per window; NaN samples counted and summed as
   zeros. iearr (nr, if not NULL) = dt sum wc trap + wb e, NaN before the window is full or
   with a NaN sample in it. z is overwritten; scratch: (2 d + 3) cols doubles. */
BGC_RT_INLINE void BGC_RT(window_step)(size_t nr, size_t p, size_t width, size_t D, size_t cols,
                                       size_t d, size_t W, size_t k, double dt,
                                       double *restrict z, const double *e,
                                       double *restrict ring, size_t *restrict ring_nans,
                                       double *restrict moments, const double *restrict binom,
                                       const double *restrict wc, const double *restrict wb,
                                       double *iearr, double *restrict scratch)
{
    double *oldest = scratch, *shifted = scratch + cols, *trap = scratch + (d + 2) * cols;
    double *slot = ring + (k % (W + 1)) * width;
    const double *first = ring + ((k + 1) % (W + 1)) * width;
    size_t i, j, q, mm, t;
    for (j = 0; j < cols; ++j) {
        ring_nans[j] += (size_t)(isnan(z[j]) != 0);
        ring_nans[j] -= (size_t)(isnan(slot[j]) != 0);
        oldest[j] = BGC_NAN_AS_ZERO(slot[j]);
        slot[j] = z[j];
        z[j] = BGC_NAN_AS_ZERO(z[j]);
    }
    if (k < W) {
        if (iearr != NULL)
            for (j = 0; j < nr; ++j) iearr[j] = NAN;
        return;
    }
    if (k == W || (k - W) % W == 0) {
        for (i = 0; i < (d + 1) * cols; ++i) shifted[i] = 0.0;
        for (q = 0; q <= W; ++q) {
            const double *row = ring + ((k + 1 + q) % (W + 1)) * width;
            double power = 1.0;
            for (mm = 0; mm <= d; ++mm) {
                for (j = 0; j < cols; ++j) shifted[mm * cols + j] += power * BGC_NAN_AS_ZERO(row[j]);
                power *= (double)q;
            }
        }
        for (i = 0; i < (d + 1) * cols; ++i) moments[i] = shifted[i];
    } else {
        double top = 1.0;
        for (mm = 0; mm <= d; ++mm) {
            for (j = 0; j < cols; ++j)
                shifted[mm * cols + j] = moments[mm * cols + j] - (mm == 0 ? oldest[j] : 0.0) + top * z[j];
            top *= (double)(W + 1);
        }
        for (mm = 0; mm <= d; ++mm)
            for (j = 0; j < cols; ++j) {
                double acc = 0.0;
                for (t = 0; t <= d; ++t) acc += binom[mm * (D + 1) + t] * shifted[t * cols + j];
                moments[mm * cols + j] = acc;
            }
    }
    {
        double power = 1.0;
        for (mm = 0; mm <= d; ++mm) {
            for (j = 0; j < cols; ++j)
                trap[mm * cols + j] = moments[mm * cols + j] - 0.5 * ((mm == 0 ? BGC_NAN_AS_ZERO(first[j]) : 0.0) + power * z[j]);
            power *= (double)W;
        }
    }
    if (iearr != NULL)
        for (i = 0; i < nr; ++i) {
            double acc = 0.0, bound = 0.0;
            int missing = 0;
            for (j = 0; j < cols; ++j) {
                for (mm = 0; mm <= d; ++mm) acc += wc[(i * width + j) * (D + 1) + mm] * trap[mm * cols + j];
                if (j < p || j == p + i) missing |= ring_nans[j] > 0;
            }
            for (j = 0; j < p; ++j) bound += wb[i * p + j] * e[j];
            iearr[i] = missing ? NAN : acc * dt + bound;
        }
}
#endif

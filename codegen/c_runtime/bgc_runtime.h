/* The bgc C runtime: the numerics of the generated residual modules that do not depend on
   the model (checks, matrix helpers, the matrix exponential and the sampled observer, its
   stability tests, the projection into the operating region, the streaming J_L, the window
   moments of the sliding IEARR, the batch IEARR sums, J_L and alarms), written once with the
   sizes as arguments. The generated <name>_residuals.c pastes this header and bgc_runtime.c
   in after defining BGC_RT(name), a model-prefixed name, and the BGC_RT_WITH_* features it
   uses. Every function is static (the sources of two models link together) and called with
   constant sizes, so the compiler can inline it with constant loop bounds. C99, no malloc,
   no globals. */
#ifndef BGC_RUNTIME_H
#define BGC_RUNTIME_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#ifndef BGC_RT
#define BGC_RT(name) bgc_rt_##name
#endif

/* A per-sample function called from more than one place: inlined at each, so that its loop
   bounds are the caller's constants (where the compiler has the attribute). */
#if defined(__GNUC__)
#define BGC_RT_INLINE static inline __attribute__((always_inline))
#else
#define BGC_RT_INLINE static inline
#endif

/* Status codes (the values of the generated <NAME>_OK, _EINVAL, _ENAN, _EWORK). */
#define BGC_OK 0
#define BGC_EINVAL 1
#define BGC_ENAN 2
#define BGC_EWORK 4

/* The operating region: rows G x >= h (rows x n, row-major) with tolerances tol, and the
   rows the outputs decide: w . (y - D u) >= h[measured_row[q]] (w: measured x p). */
typedef struct BGC_RT(region) {
    size_t rows, measured;
    const double *G, *h, *tol, *w;
    const size_t *measured_row;
} BGC_RT(region);

#endif /* BGC_RUNTIME_H */

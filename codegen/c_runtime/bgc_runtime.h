/* The bgc C runtime: what the generated residual modules compute that does not depend on the
   model, written once with the sizes as arguments. <name>_residuals.c pastes this header and
   bgc_runtime.c in after defining BGC_RT(name), a model-prefixed name, and the BGC_RT_WITH_*
   parts it uses. All functions are static (two models' sources link together) and called with
   constant sizes, which the compiler inlines as constant loop bounds. C99, no malloc. */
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

/* Status codes the runtime returns (the values of the generated <NAME>_OK and _EINVAL). */
#define BGC_OK 0
#define BGC_EINVAL 1

/* The operating region: rows G x >= h (rows x n, row-major) with tolerances tol, and the
   rows the outputs decide: w . (y - D u) >= h[measured_row[q]] (w: measured x p). */
typedef struct BGC_RT(region) {
    size_t rows, measured;
    const double *G, *h, *tol, *w;
    const size_t *measured_row;
} BGC_RT(region);

#endif /* BGC_RUNTIME_H */

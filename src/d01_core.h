/* =========================================================================
   >>config
   ========================================================================= */
#ifndef PPDSBI_H
#define PPDSBI_H

#define PPD_VERSION_MAJOR 0
#define PPD_VERSION_MINOR 2
#define PPD_VERSION_PATCH 0
#define PPD_VERSION_STRING "0.2.0"

#include <stddef.h>
#include <stdint.h>
#include <stdarg.h>

#ifndef PPD_API
#ifdef PPDSBI_STATIC
#if defined(__GNUC__) || defined(__clang__)
#define PPD_API static __attribute__((unused))
#else
#define PPD_API static
#endif
#else
#define PPD_API extern
#endif
#endif

#ifdef __cplusplus
extern "C" {
#endif

/* =========================================================================
   >>core  status, error messages, allocator, RNG, logger
   ========================================================================= */

/* One list -> the enum and its strings (cannot drift apart). */
#define PPD_STATUS_LIST(X)                                              \
    X(PPD_OK,                "ok")                                      \
    X(PPD_ERR_INVALID_ARG,   "invalid argument")                        \
    X(PPD_ERR_OUT_OF_MEMORY, "out of memory")                           \
    X(PPD_ERR_ARENA_FULL,    "arena full")                              \
    X(PPD_ERR_SHAPE,         "shape mismatch")                          \
    X(PPD_ERR_NOT_FINITE,    "non-finite value")                        \
    X(PPD_ERR_OUT_OF_PRIOR,  "parameter outside the prior support")     \
    X(PPD_ERR_MAX_STEPS,     "maximum number of steps reached")         \
    X(PPD_ERR_STEP_TOO_SMALL,"step size underflow")                     \
    X(PPD_ERR_NO_CONVERGE,   "iteration did not converge")              \
    X(PPD_ERR_NO_SOLUTION,   "no physical solution")                    \
    X(PPD_ERR_IO,            "I/O error")                               \
    X(PPD_ERR_FORMAT,        "bad or corrupt file format")              \
    X(PPD_ERR_VERSION,       "unsupported file version")                \
    X(PPD_ERR_CHECKSUM,      "checksum mismatch")                       \
    X(PPD_ERR_UNSUPPORTED,   "unsupported")

#define PPD__STATUS_ENUM(name, text) name,
typedef enum ppd_status { PPD_STATUS_LIST(PPD__STATUS_ENUM) PPD_STATUS_COUNT } ppd_status;
#undef PPD__STATUS_ENUM

/* Static text for a status ("ok", "invalid argument", ...). Never NULL. */
PPD_API const char *ppd_status_str(ppd_status s);
/* "0.2.0" from the implementation (catches header/implementation mismatch). */
PPD_API const char *ppd_version_string(void);

/* Error record: the status and a message naming what was wrong. */
typedef struct ppd_err {
    ppd_status status;
    char msg[256];
} ppd_err;

/* Set *e (may be NULL) to status s with a printf-style message; returns s.
   Typical use: return ppd_err_set(err, PPD_ERR_SHAPE, "x: length %d, model wants %d", n, L); */
PPD_API ppd_status ppd_err_set(ppd_err *e, ppd_status s, const char *fmt, ...);
/* Clear *e to PPD_OK with an empty message (e may be NULL). */
PPD_API void ppd_err_clear(ppd_err *e);

/* Run-time allocator; a zeroed struct means PPD_MALLOC/PPD_FREE (malloc/free). */
typedef struct ppd_allocator {
    void *(*alloc_fn)(size_t size, void *user);
    void *(*realloc_fn)(void *ptr, size_t size, void *user);
    void  (*free_fn)(void *ptr, void *user);
    void *user;
} ppd_allocator;

/* Allocation helpers through an allocator (a may be NULL = default). */
PPD_API void *ppd_malloc(const ppd_allocator *a, size_t size);
PPD_API void *ppd_calloc(const ppd_allocator *a, size_t count, size_t size); /* zeroed; NULL on overflow */
PPD_API void *ppd_realloc(const ppd_allocator *a, void *p, size_t size);
PPD_API void  ppd_free(const ppd_allocator *a, void *p);

/* RNG: xoshiro256** (Blackman & Vigna 2018) seeded by splitmix64.
   (seed, stream) pairs give independent sequences: simulation i uses stream i,
   so a dataset does not depend on batch order or thread count. */
typedef struct ppd_rng {
    uint64_t s[4];
    double   spare;      /* cached second Box-Muller normal */
    int      has_spare;
} ppd_rng;

PPD_API void     ppd_rng_seed(ppd_rng *r, uint64_t seed, uint64_t stream);
PPD_API uint64_t ppd_rng_u64(ppd_rng *r);
PPD_API double   ppd_rng_uniform(ppd_rng *r);     /* [0, 1), 53 bits */
PPD_API float    ppd_rng_uniform_f(ppd_rng *r);   /* [0, 1), 24 bits */
PPD_API double   ppd_rng_normal(ppd_rng *r);      /* N(0, 1), Box-Muller */
PPD_API uint64_t ppd_rng_below(ppd_rng *r, uint64_t n); /* uniform in [0, n), unbiased; n > 0 */
/* Fisher-Yates shuffle of idx[0..n). */
PPD_API void     ppd_rng_shuffle(ppd_rng *r, int *idx, size_t n);

/* Logger: silent by default (zeroed struct). `fn` gets messages, `progress`
   gets (what, done, total, info) so a front end can print rate and ETA.
   The library never reads a clock (determinism); the CLI's logger does. */
typedef struct ppd_logger {
    void (*fn)(void *user, const char *msg);
    void (*progress)(void *user, const char *what, long done, long total, const char *info);
    void *user;
} ppd_logger;

PPD_API void ppd_log(const ppd_logger *lg, const char *fmt, ...);
PPD_API void ppd_log_progress(const ppd_logger *lg, const char *what, long done, long total,
                              const char *fmt, ...);
/* Ready-made logger callback: writes msg and a newline to stderr. */
PPD_API void ppd_log_stderr(void *user, const char *msg);

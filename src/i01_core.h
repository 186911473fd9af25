/* =========================================================================
   >>config (implementation)
   ========================================================================= */
#if defined(PPDSBI_IMPLEMENTATION) && !defined(PPDSBI_IMPLEMENTATION_DONE)
#define PPDSBI_IMPLEMENTATION_DONE

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <float.h>
#include <limits.h>
#include <time.h>

#ifndef PPD_ASSERT
#include <assert.h>
#define PPD_ASSERT(x) assert(x)
#endif

#if defined(PPD_MALLOC) && defined(PPD_FREE) && defined(PPD_REALLOC)
/* ok: user supplied all three */
#elif !defined(PPD_MALLOC) && !defined(PPD_FREE) && !defined(PPD_REALLOC)
#define PPD_MALLOC(sz, u)      ((void)(u), malloc(sz))
#define PPD_REALLOC(p, sz, u)  ((void)(u), realloc((p), (sz)))
#define PPD_FREE(p, u)         ((void)(u), free(p))
#else
#error "Must define all or none of PPD_MALLOC, PPD_REALLOC and PPD_FREE."
#endif

#if defined(__GNUC__) || defined(__clang__)
#define PPD__PRIVATE static __attribute__((unused))
#define PPD_RESTRICT __restrict__
#define PPD__PRINTF(a, b) __attribute__((format(printf, a, b)))
#else
#define PPD__PRIVATE static
#define PPD_RESTRICT
#define PPD__PRINTF(a, b)
#endif

#define PPD__PI 3.14159265358979323846
#define PPD__MIN(a, b) ((a) < (b) ? (a) : (b))
#define PPD__MAX(a, b) ((a) > (b) ? (a) : (b))
#define PPD__ZERO(v) memset(&(v), 0, sizeof(v))
/* Propagate a non-OK status. */
#define PPD__TRY(expr) do { ppd_status ppd__s = (expr); if (ppd__s != PPD_OK) return ppd__s; } while (0)

/* The hot loops (>>ad's Adam, >>enc's per-group passes, >>flow's masked
   layers) are compiled for several ISAs and picked at load time (GCC
   target_clones, x86-64 ELF), so a generic -O2 build still runs them with
   AVX2 / AVX-512 vectors. Results then depend on the machine's ISA, never on
   the thread count (determinism holds per machine). fp-contract=fast lets the
   v3/v4 clones fuse a*b+c into one FMA (ISO C mode turns contraction off,
   which halves the peak of these loops). PPD_NO_CLONES disables. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__ELF__) && \
    !defined(PPD_NO_CLONES) && !defined(__SANITIZE_ADDRESS__) && !defined(__AVX2__) && __GNUC__ >= 8
#define PPD__HOT __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default"), \
                                optimize("O3", "fp-contract=fast")))
#else
#define PPD__HOT
#endif

/* OpenMP pragmas compile away without -fopenmp. */
#if defined(_OPENMP)
#define PPD__OMP(x) _Pragma(#x)
#else
#define PPD__OMP(x)
#endif

/* =========================================================================
   >>core (implementation)
   ========================================================================= */
#define PPD__STATUS_TEXT(name, text) text,
static const char *const ppd__status_text[] = { PPD_STATUS_LIST(PPD__STATUS_TEXT) "?" };
#undef PPD__STATUS_TEXT

PPD_API const char *ppd_status_str(ppd_status s) {
    if ((int)s < 0 || (int)s >= (int)PPD_STATUS_COUNT) return "unknown status";
    return ppd__status_text[s];
}

PPD_API const char *ppd_version_string(void) { return PPD_VERSION_STRING; }

PPD_API ppd_status ppd_err_set(ppd_err *e, ppd_status s, const char *fmt, ...) {
    if (e) {
        va_list ap;
        e->status = s;
        va_start(ap, fmt);
        vsnprintf(e->msg, sizeof e->msg, fmt, ap);
        va_end(ap);
    }
    return s;
}

PPD_API void ppd_err_clear(ppd_err *e) {
    if (e) { e->status = PPD_OK; e->msg[0] = '\0'; }
}

PPD_API void *ppd_malloc(const ppd_allocator *a, size_t size) {
    if (size == 0) size = 1;
    if (a && a->alloc_fn) return a->alloc_fn(size, a->user);
    return PPD_MALLOC(size, a ? a->user : NULL);
}

PPD_API void *ppd_calloc(const ppd_allocator *a, size_t count, size_t size) {
    void *p;
    if (size != 0 && count > SIZE_MAX / size) return NULL;
    p = ppd_malloc(a, count * size);
    if (p && count * size > 0) memset(p, 0, count * size);
    return p;
}

PPD_API void *ppd_realloc(const ppd_allocator *a, void *p, size_t size) {
    if (size == 0) size = 1;
    if (a && a->realloc_fn) return a->realloc_fn(p, size, a->user);
    if (a && a->alloc_fn) return NULL; /* custom alloc without realloc: unsupported */
    return PPD_REALLOC(p, size, a ? a->user : NULL);
}

PPD_API void ppd_free(const ppd_allocator *a, void *p) {
    if (!p) return;
    if (a && a->free_fn) { a->free_fn(p, a->user); return; }
    PPD_FREE(p, a ? a->user : NULL);
}

/* splitmix64 (Vigna): used only to expand a seed into xoshiro state. */
static uint64_t ppd__splitmix64(uint64_t *x) {
    uint64_t z = (*x += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

PPD_API void ppd_rng_seed(ppd_rng *r, uint64_t seed, uint64_t stream) {
    /* Mix the stream through splitmix first so (seed, stream) and
       (seed + 1, stream - 1) do not collide. */
    uint64_t x = stream, i;
    uint64_t sx = seed ^ ppd__splitmix64(&x);
    for (i = 0; i < 4; i++) r->s[i] = ppd__splitmix64(&sx);
    if ((r->s[0] | r->s[1] | r->s[2] | r->s[3]) == 0) r->s[0] = 1;
    r->spare = 0.0;
    r->has_spare = 0;
}

static uint64_t ppd__rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

PPD_API uint64_t ppd_rng_u64(ppd_rng *r) {
    uint64_t *s = r->s;
    uint64_t result = ppd__rotl(s[1] * 5, 7) * 9;
    uint64_t t = s[1] << 17;
    s[2] ^= s[0]; s[3] ^= s[1]; s[1] ^= s[2]; s[0] ^= s[3];
    s[2] ^= t;
    s[3] = ppd__rotl(s[3], 45);
    return result;
}

PPD_API double ppd_rng_uniform(ppd_rng *r) {
    return (double)(ppd_rng_u64(r) >> 11) * (1.0 / 9007199254740992.0);
}

PPD_API float ppd_rng_uniform_f(ppd_rng *r) {
    return (float)(ppd_rng_u64(r) >> 40) * (1.0f / 16777216.0f);
}

PPD_API double ppd_rng_normal(ppd_rng *r) {
    double u1, u2, rad;
    if (r->has_spare) { r->has_spare = 0; return r->spare; }
    do { u1 = ppd_rng_uniform(r); } while (u1 <= 0.0);
    u2 = ppd_rng_uniform(r);
    rad = sqrt(-2.0 * log(u1));
    r->spare = rad * sin(2.0 * PPD__PI * u2);
    r->has_spare = 1;
    return rad * cos(2.0 * PPD__PI * u2);
}

PPD_API uint64_t ppd_rng_below(ppd_rng *r, uint64_t n) {
    /* Rejection on the top of the range removes modulo bias. */
    uint64_t lim, x;
    if (n <= 1) return 0;
    lim = UINT64_MAX - (UINT64_MAX % n);
    do { x = ppd_rng_u64(r); } while (x >= lim);
    return x % n;
}

PPD_API void ppd_rng_shuffle(ppd_rng *r, int *idx, size_t n) {
    size_t i;
    if (n < 2) return;
    for (i = n - 1; i > 0; i--) {
        size_t j = (size_t)ppd_rng_below(r, (uint64_t)i + 1);
        int t = idx[i]; idx[i] = idx[j]; idx[j] = t;
    }
}

PPD_API void ppd_log(const ppd_logger *lg, const char *fmt, ...) {
    char buf[512];
    va_list ap;
    if (!lg || !lg->fn) return;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    lg->fn(lg->user, buf);
}

PPD_API void ppd_log_progress(const ppd_logger *lg, const char *what, long done, long total,
                              const char *fmt, ...) {
    char buf[512];
    va_list ap;
    if (!lg || !lg->progress) return;
    buf[0] = '\0';
    if (fmt) { va_start(ap, fmt); vsnprintf(buf, sizeof buf, fmt, ap); va_end(ap); }
    lg->progress(lg->user, what, done, total, buf);
}

PPD_API void ppd_log_stderr(void *user, const char *msg) {
    (void)user;
    fprintf(stderr, "%s\n", msg);
}

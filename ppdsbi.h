/* ppdsbi.h - v0.2.0 - simulation-based inference of protoplanetary-disk winds
   from forbidden-line spectra, in one C99 header.  Licence: see end of file.

   Do this:
       #define PPDSBI_IMPLEMENTATION
       #include "ppdsbi.h"
   in *one* C or C++ file; include it without the define everywhere else.
   Link with -lm (and -lopenblas with PPD_USE_OPENBLAS).

   This file is generated from src/ by tools/amalgamate.sh (`make ppdsbi.h`);
   edit the parts in src/, never this file, when working in the repository.
   Longer derivations and the measurements behind defaults are in docs/ of
   the repository: docs/wind.md (the wind solver), docs/calibration.md (the
   emission-model constants, posterior truncation), docs/networks.md (costs
   and speed of the encoder and the flow). Changes: README.md, CHANGELOG.

   What it is: the system of Nemer, Hahn, Li, Melchior & Goodman (SBI for
   [O I] 6300 disk-wind profiles): a magnetothermal MHD wind (Bai, Ye, Goodman
   & Yuan 2016) along straight field lines, an analytic [O I] emission and
   line-profile synthesizer, a tiny reverse-mode autodiff engine, a
   Spender-style encoder and a conditional MADE/MAF flow, with simulation-based
   calibration.

   QUICK START (simulate from the prior, train, sample a posterior)
       #define PPDSBI_IMPLEMENTATION
       #include "ppdsbi.h"
       ppd_err err; ppd_model m; ppd_sim_work w; ppd_model_desc md;
       ppd_sbi_desc sd; ppd_sbi_model post; ppd_rng rng;
       memset(&md, 0, sizeof md); md.line.n_bins = 1000;      zero = paper default
       ppd_model_init(&m, &md, &err);                          the 9-parameter model
       float *theta = malloc(N * 9 * sizeof *theta), *x = malloc(N * 1000 * sizeof *x);
       ppd_simulate_dataset(&m, 42, 0, N, 2, theta, x, NULL, NULL, &err);
       ppd_dataset ds = { N, 9, 1000, theta, x };               or your own (theta, x)
       memset(&sd, 0, sizeof sd); sd.seed = 1;                 encoder + MAF defaults
       if (ppd_sbi_train(&post, &ds, &sd, NULL, &err) != PPD_OK)
           fprintf(stderr, "%s: %s\n", ppd_status_str(err.status), err.msg);
       ppd_sbi_save(&post, "model.ppd", &err);                  atomic, checksummed
       float samples[1000 * 9], map[9];
       ppd_rng_seed(&rng, 7, 0);
       ppd_sbi_posterior_sample(&post, x_obs, 1000, &rng, samples, NULL, NULL, 1, &err);
       ppd_sbi_map(&post, x_obs, 10000, 0, &rng, map, NULL, 1, &err);
       ppd_sbi_destroy(&post);
   (Check every returned ppd_status; the exact argument lists are in each
   section below. The same steps from the shell: ppdsbi simulate / train /
   posterior / map / sbc / plot; `ppdsbi help`.)

   TABLE OF CONTENTS (grep for the tag; each finds both API and implementation)
     >>config   version, linkage, options
     >>core     ppd_status, ppd_err, allocator, RNG, logger
     >>io       .npy arrays, atomic writes, CRC-32, model files
     >>wind     ODE integrator (RK45) and the magnetothermal wind
     >>line     [O I] emission and line-profile synthesis
     >>model    9-parameter prior and the forward model ppd_simulate
     >>obs      observation model (LSF, grid, noise, nuisances), reading and
                reducing an observed spectrum onto a model grid
     >>gemm     sgemm (pure C blocked kernel or OpenBLAS)
     >>ad       reverse-mode autodiff tape, ops, Adam, 1Cycle, clipping
     >>enc      Spender-style spectrum encoder
     >>flow     conditional MADE / MAF
     >>emb      embedding nets (MLP / 1-D CNN) of the user's x, trained with the flow
     >>sbi      the pipeline: dataset -> encoder -> flow -> posterior, MAP
     >>sbc      calibration (SBC ranks, coverage, TARP), the MCMC reference
                sampler and C2ST
     >>plot     SVG figures (optional: PPD_NO_PLOT)

   OPTIONS (define before including the implementation)
     PPDSBI_STATIC         every public function becomes static
     PPD_API               linkage of public functions (default extern)
     PPD_ASSERT(x)         programmer-error check (default assert)
     PPD_MALLOC(sz,u) / PPD_REALLOC(p,sz,u) / PPD_FREE(p,u)
                           define all or none; back the run-time ppd_allocator
     PPD_USE_OPENBLAS      ppd_sgemm calls cblas_sgemm
     PPD_NO_SIMD           portable C GEMM kernel only (no AVX2 / AVX-512 /
                           NEON micro-kernels; these are otherwise picked at
                           run time from the CPU, whatever -march says)
     PPD_NO_CLONES         no GCC target_clones for the encoder / flow loops
     PPD_NO_PLOT           leave out >>plot (SVG figures, about a tenth of
                           the header): nothing else calls it, so a code
                           that only simulates and infers can drop it
     (OpenMP)              compile with -fopenmp to use the n_threads fields;
                           without it every loop runs serially

   LIFECYCLE: every struct lives in the caller's memory (stack, heap or
   another struct); the verb says whether it owns heap memory:
     ppd_X_init(&x, ...)      fills x, allocates nothing, nothing to release
                              (ppd_model_init, ppd_adam_init)
     ppd_X_create(&x, ...)    fills x and allocates what it owns (through the
     ppd_X_destroy(&x)        desc's ppd_allocator); destroy releases it and
                              may be called again (or on a zeroed x)
     ppd_X_free(&r)           releases the arrays of a result that a
                              computing or reading function filled
                              (ppd_wind_sol, ppd_array, ppd_svg, ppd_mcmc, ...)
   An object made by a verb of its own (ppd_sbi_train / _split / _load)
   is released with ppd_X_destroy as well.
   ERRORS: every public function that can fail returns ppd_status (PPD_OK ==
   0) and takes a last `ppd_err *err` (may be NULL) that gets a message
   naming the field / index / file at fault. Where calls are chained, the
   object keeps the error instead, so that a sequence is checked once: the
   autodiff tape (ppd_ad_*: the first failing op is remembered and later
   ops do nothing; ppd_ad_message), the optimiser step (ppd_adam: opt.err),
   SVG axes (ppd_plot_*: the axes' svg), and the byte builder / reader
   (ppd_buf_*: b.failed, ppd_rd_*: the reader's err). ppd_sgemm* and the
   evaluators of a solved wind (ppd_wind_eval*) return a status only; their
   failures are argument errors that the status names.
   THREADS: no mutable globals; one object per thread at a time; results are
   bitwise identical for the same seed, build and thread count on the same
   CPU (the kernels are picked per CPU ISA; see >>gemm).
*/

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

/* =========================================================================
   >>io  .npy arrays, byte buffers, atomic writes, CRC-32, model-file blobs
   ========================================================================= */
/* Example (a (N, L) float32 matrix from Python: np.save("x.npy", x.astype("<f4"))):
       ppd_array x; ppd_err e;
       if (ppd_npy_load("x.npy", &x, NULL, &e) != PPD_OK) { puts(e.msg); return 1; }
       ... x.ndim == 2, x.shape[0] = N, x.shape[1] = L, x.data[i * L + j] ...
       ppd_array_free(&x, NULL);
   .npy: format versions 1.0/2.0/3.0; dtypes '<f4', '<f8' ('>' is byte-swapped,
   '|' and '=' are read as little-endian); float64 beyond the float range
   becomes +-inf (NaN stays NaN: validate before use). Saves write version
   1.0 with the data 64-byte aligned, as numpy does.
   Atomic writes: the temp file is "<path>.tmp.<pid>.<hex>" next to the
   target (same file system, so the rename is atomic on POSIX; the directory
   is fsync'ed too). A process killed mid-save leaves at most that temp file;
   the target is always the old or the new complete file. On Windows the
   replace is remove + rename (not atomic).
   Byte order: every ppd_buf / ppd_rd / blob / .npy value is little-endian
   whatever the host. All messages name the file, field and byte offset. */
/* An array loaded from .npy: always float32 in memory (float64 converted). */
#define PPD_NPY_MAX_DIM 8
typedef struct ppd_array {
    float *data;
    int    ndim;
    size_t shape[PPD_NPY_MAX_DIM];
    size_t size;                 /* product of shape (1 for ndim 0) */
} ppd_array;

/* Parse a .npy image in memory ('<f4' or '<f8', C order, any shape).
   Errors: PPD_ERR_FORMAT (bad magic/header/truncation), PPD_ERR_UNSUPPORTED
   (dtype, fortran_order), with the reason in err. out->data is allocated. */
PPD_API ppd_status ppd_npy_parse(const void *buf, size_t n, ppd_array *out,
                                 const ppd_allocator *a, ppd_err *err);
PPD_API ppd_status ppd_npy_load(const char *path, ppd_array *out,
                                const ppd_allocator *a, ppd_err *err);
PPD_API void       ppd_array_free(ppd_array *arr, const ppd_allocator *a);
/* Write float32 / float64 .npy atomically (temp + fsync + rename). */
PPD_API ppd_status ppd_npy_save(const char *path, const float *data, int ndim,
                                const size_t *shape, ppd_err *err);
PPD_API ppd_status ppd_npy_save_f64(const char *path, const double *data, int ndim,
                                    const size_t *shape, ppd_err *err);

/* Whole-file helpers. write_atomic: temp file in the same directory, fsync,
   rename; on failure the old file (if any) is untouched and no temp remains. */
PPD_API ppd_status ppd_io_write_atomic(const char *path, const void *data, size_t n, ppd_err *err);
PPD_API ppd_status ppd_io_read_file(const char *path, void **data, size_t *n,
                                    const ppd_allocator *a, ppd_err *err);
/* Fail fast before long work: can ppd_io_write_atomic(path) create its temp
   file next to path? Creates and removes that temp file; path itself is not
   touched. PPD_ERR_IO naming path and the reason (missing directory, not a
   directory, permission, path is a directory); PPD_ERR_INVALID_ARG for an
   empty path. */
PPD_API ppd_status ppd_io_check_writable(const char *path, ppd_err *err);
/* CRC-32 (IEEE 802.3, zlib's crc32): start with crc = 0. */
PPD_API uint32_t   ppd_crc32(uint32_t crc, const void *data, size_t n);

/* Growable little-endian byte buffer for serialising models. A failed
   allocation sets `failed`; later puts are no-ops and report it. */
typedef struct ppd_buf {
    unsigned char *data;
    size_t len, cap;
    int failed;
    ppd_allocator allocator;
} ppd_buf;
PPD_API ppd_status ppd_buf_put(ppd_buf *b, const void *p, size_t n);
PPD_API ppd_status ppd_buf_put_u32(ppd_buf *b, uint32_t v);
PPD_API ppd_status ppd_buf_put_i32(ppd_buf *b, int32_t v);
PPD_API ppd_status ppd_buf_put_u64(ppd_buf *b, uint64_t v);
PPD_API ppd_status ppd_buf_put_f64(ppd_buf *b, double v);
PPD_API ppd_status ppd_buf_put_f32s(ppd_buf *b, const float *v, size_t n);
PPD_API ppd_status ppd_buf_put_str(ppd_buf *b, const char *s);   /* u32 length + bytes */
/* The library's one growable text builder: append printf-formatted text
   (any length); data stays NUL-terminated after len, so (char *)b->data is
   a C string. PPD_ERR_OUT_OF_MEMORY (and b->failed) when it cannot grow. */
PPD_API ppd_status ppd_buf_printf(ppd_buf *b, const char *fmt, ...);
/* Append n bytes of text, keeping the NUL terminator after len. */
PPD_API ppd_status ppd_buf_puts(ppd_buf *b, const char *s, size_t n);
PPD_API void       ppd_buf_free(ppd_buf *b);

/* Bounds-checked reader over a byte image; every getter fails with
   PPD_ERR_FORMAT ("truncated at byte X reading Y") instead of overrunning. */
typedef struct ppd_rd {
    const unsigned char *p;
    size_t len, pos;
    ppd_err *err;                /* may be NULL */
} ppd_rd;
PPD_API ppd_status ppd_rd_get(ppd_rd *r, void *dst, size_t n, const char *what);
PPD_API ppd_status ppd_rd_u32(ppd_rd *r, uint32_t *v, const char *what);
PPD_API ppd_status ppd_rd_i32(ppd_rd *r, int32_t *v, const char *what);
PPD_API ppd_status ppd_rd_u64(ppd_rd *r, uint64_t *v, const char *what);
PPD_API ppd_status ppd_rd_f64(ppd_rd *r, double *v, const char *what);
PPD_API ppd_status ppd_rd_f32s(ppd_rd *r, float *v, size_t n, const char *what);
PPD_API ppd_status ppd_rd_str(ppd_rd *r, char *dst, size_t cap, const char *what);

/* Self-describing blob file: magic "PPDSBI\r\n", u32 kind (4 chars, e.g.
   "MODL", "CKPT"), u32 format version, u32 endianness tag 0x01020304,
   library version string, u64 payload length, payload, u32 CRC-32 over all
   preceding bytes. Written atomically. Load checks magic, kind, version
   (newer than `max_version` -> PPD_ERR_VERSION), length (truncation ->
   PPD_ERR_FORMAT) and CRC (PPD_ERR_CHECKSUM); the payload is copied out.
   Checks run in that order (the magic, kind and version prefix is the same
   in every format version, so a newer file is always reported as VERSION).
   `payload` must be a zeroed or previously used ppd_buf: it is reset to
   len 0 and filled (through its allocator); kind may be NULL on load (any). */
PPD_API ppd_status ppd_io_save_blob(const char *path, const char kind[4], uint32_t version,
                                    const ppd_buf *payload, ppd_err *err);
PPD_API ppd_status ppd_io_parse_blob(const void *img, size_t n, const char kind[4], uint32_t max_version,
                                     uint32_t *version, ppd_buf *payload, ppd_err *err);
PPD_API ppd_status ppd_io_load_blob(const char *path, const char kind[4], uint32_t max_version,
                                    uint32_t *version, ppd_buf *payload, ppd_err *err);
/* The one save/load shape of the library's objects: save = serialise into a
   buffer with `put` and write it as a blob of `kind`; load = read the blob
   (version <= max_version) and deserialise it with `get` (allocator a, may
   be NULL). ppd_enc_save/load and ppd_sbi_save/load are these calls. */
typedef ppd_status (*ppd_io_put_fn)(const void *obj, ppd_buf *b);
typedef ppd_status (*ppd_io_get_fn)(void *obj, ppd_rd *r, const ppd_allocator *a, ppd_err *err);
PPD_API ppd_status ppd_io_save_object(const char *path, const char kind[4], uint32_t version, ppd_io_put_fn put,
                                      const void *obj, const ppd_allocator *a, ppd_err *err);
PPD_API ppd_status ppd_io_load_object(const char *path, const char kind[4], uint32_t max_version, ppd_io_get_fn get,
                                      void *obj, const ppd_allocator *a, ppd_err *err);

/* The value of "key" in a JSON text: the first character after the first
   "key" that a colon follows, past the colon and white space; NULL when
   there is none or an argument is NULL. Our writers' layout (meta.json,
   sbc.json, observe reports), not a general JSON parser. */
PPD_API const char *ppd_io_json_find(const char *json, const char *key);
/* The flat number array of "key": [ ... ] in a JSON text such as a
   meta.json (the first occurrence of the quoted key; our writers' layout,
   not a general JSON parser): *n gets the count (values beyond cap are
   counted, not stored; out may be NULL with cap 0), or -1 when the key is
   absent (PPD_OK) or not an array of numbers (PPD_ERR_FORMAT naming the key). */
PPD_API ppd_status ppd_io_json_nums(const char *json, const char *key, double *out, int cap, int *n, ppd_err *err);

/* =========================================================================
   >>ode  adaptive Dormand-Prince 5(4) integrator (reusable, caller-owned work)
   ========================================================================= */
/* Integrates y' = f(t, y), y in R^n, from t0 to t1 (t1 < t0 allowed) with the
   Dormand & Prince (1980) 5(4) pair: FSAL (6 new evaluations per step), local
   extrapolation (the 5th-order solution is propagated), the error norm
   sqrt(mean((err_i / (atol + rtol max(|y_i|, |ynew_i|)))^2)) and the usual
   controller h_new = h * clamp(safety * norm^(-1/5), fac_min, fac_max)
   (fac_max is 1 right after a rejection). Refs: Hairer, Norsett & Wanner,
   "Solving ODEs I" (1993) II.4-5; the 4th-order dense output of DOPRI5.
   Example:
       double work[PPD_ODE_WORK(2)], y[2] = {1, 0};
       ppd_ode_desc d; memset(&d, 0, sizeof d);
       d.n = 2; d.f = my_rhs; d.rtol = 1e-10; d.atol = 1e-12;
       ppd_ode_stats st;
       s = ppd_ode_integrate(&d, 0.0, 10.0, y, work, PPD_ODE_WORK(2), &st, &err);
   Nothing is allocated: all scratch lives in the caller's `work` array of at
   least PPD_ODE_WORK(n) doubles. Defaults for zero fields are in brackets. */
#define PPD_ODE_WORK(n) (16 * (size_t)(n))

/* Right-hand side: write f(t, y) to dydt; return 0, or nonzero to reject the
   step (h is shrunk; if that keeps failing -> PPD_ERR_NOT_FINITE). */
typedef int (*ppd_ode_rhs)(void *user, double t, const double *y, double *dydt);
/* Event: the integration stops where g(t, y) changes sign between two
   accepted steps; the crossing is located (Illinois regula falsi on the dense
   output) to |dt| <= event_tol and y is returned there. */
typedef double (*ppd_ode_event)(void *user, double t, const double *y);

/* Handle passed to the per-step callback: gives dense output on the step just
   accepted, [t_old, t_new]. */
typedef struct ppd_ode_step {
    int n;
    double t_old, t_new, h;
    const double *y_old, *y_new;
    const double *cont;         /* 5 x n dense-output coefficients */
} ppd_ode_step;
/* Evaluate the 4th-order dense output of an accepted step at t in [t_old, t_new]. */
PPD_API void ppd_ode_dense(const ppd_ode_step *st, double t, double *y);
/* Per-accepted-step callback; return nonzero to stop (the result is then PPD_OK
   with stats->stopped = 2). */
typedef int (*ppd_ode_on_step)(void *user, const ppd_ode_step *st);

typedef struct ppd_ode_desc {
    int n;                      /* dimension (>= 1) */
    ppd_ode_rhs f;              /* required */
    void *user;                 /* passed to f, event, on_step */
    double rtol;                /* [1e-8]  relative tolerance */
    double atol;                /* [1e-10] absolute tolerance */
    double h0;                  /* [auto, Hairer's estimate] first step size (> 0) */
    double hmin;                /* [1e-14 |t1 - t0|] |h| below this -> PPD_ERR_STEP_TOO_SMALL */
    double hmax;                /* [|t1 - t0|] largest |h| */
    double safety;              /* [0.9] */
    double fac_min, fac_max;    /* [0.2], [5] bounds on h_new/h */
    long max_steps;             /* [1000000] attempted steps -> PPD_ERR_MAX_STEPS */
    double fixed_h;             /* > 0: fixed step |h| (no error control; last step
                                   shortened to land on t1) - for convergence tests */
    ppd_ode_event event;        /* optional stop condition */
    double event_tol;           /* [1e-12 (1 + |t|)] */
    ppd_ode_on_step on_step;    /* optional: called after every accepted step */
} ppd_ode_desc;

typedef struct ppd_ode_stats {
    long n_steps;               /* attempted */
    long n_accept, n_reject;
    long n_eval;                /* calls of f */
    double t;                   /* where the integration ended */
    double h_last;              /* last accepted step size (signed) */
    double err_max;             /* largest scaled error norm of an accepted step (<= 1) */
    int stopped;                /* 0 reached t1, 1 event, 2 on_step asked to stop */
} ppd_ode_stats;

/* Integrate from t0 to t1; y (length n) holds y(t0) on entry and y(t) at the
   end (t = t1, the event time or where a callback stopped). stats may be NULL.
   Errors: PPD_ERR_INVALID_ARG (bad desc, work too small), PPD_ERR_NOT_FINITE
   (f returned nonzero or produced NaN/Inf and shrinking h did not help),
   PPD_ERR_STEP_TOO_SMALL, PPD_ERR_MAX_STEPS; on error y holds the last accepted
   state and stats->t its time. */
PPD_API ppd_status ppd_ode_integrate(const ppd_ode_desc *d, double t0, double t1, double *y,
                                     double *work, size_t nwork, ppd_ode_stats *stats,
                                     ppd_err *err);

/* =========================================================================
   >>wind  magnetothermal (Blandford-Payne / Weber-Davis) wind on a straight line
   ========================================================================= */
/* Steady, axisymmetric, ideal-MHD, isothermal wind along one straight poloidal
   field line (paper section 2.1; BYGY16 = Bai, Ye, Goodman & Yuan 2016, ApJ 818,
   152). The model below is built from first principles (the integrals of
   motion of ideal MHD; docs/wind.md), and its [U] choices are marked.

   Units (everything in ppd_wind_* is dimensionless): length R0 (footpoint
   radius), velocity V_K0 = sqrt(G M / R0), density rho0 (base density), time
   R0/V_K0, field b = B / (sqrt(4 pi rho0) V_K0).  Inputs: theta' (line angle
   from the midplane), zh0 = z0/R0, q, a = V_A0/V_K0, c = c_s/V_K0, w = omega
   R0/V_K0 (field-line rotation; [U] w = 1, i.e. Omega_K(R0)).
   Geometry (s = arc length from the base, in R0):
       R = 1 + s cos(theta'),  z = zh0 + s sin(theta'),  r = sqrt(R^2 + z^2)
   Poloidal field [U, functional form chosen]:  b_p = a / (R (1 + q (R - 1)))
       (R^-1 near the base, R^-2 beyond R ~ R0/q).
   Integrals of motion (constant along the line):
       k = rho v_p / b_p                       mass loading
       w = (v_phi - k b_phi / rho) / R         field-line angular velocity
       l = R (v_phi - b_phi / k) = w lambda    lambda = R_A^2 (lever arm^2)
       e = (v_p^2 + v_phi^2)/2 + c^2 ln rho - 1/r - w R b_phi / k
   With M^2 = k^2/rho (poloidal Alfven Mach number squared):
       v_phi = w R (1 - M^2 lambda/R^2)/(1 - M^2),  b_phi = k w R (1 - lambda/R^2)/(1 - M^2)
   and the Jacobi constant eps = e - w l is, with W = v_phi - w R,
       eps(rho, s) = v_p^2/2 + W^2/2 + c^2 ln rho - 1/r - w^2 R^2/2 = eps0 = eps(1, 0)
   (evaluated as v_p^2/2 + v_phi^2/2 - w R v_phi + ..., which does not cancel at large R).
   Regularity: the slow point (saddle of eps with rho > k^2) fixes k for a
   given lambda; the fast point (saddle with rho < k^2) fixes lambda; the
   Alfven point (rho = k^2 at R = R_A) only requires eps0 > eps_A'. With w = 0
   (Parker test) lambda is unused and only the sonic/slow point remains.
   Method (docs/wind.md): ridge u*(s) = root of d eps/du
   (monotone on each side of rho = k^2); slow point = max_s of the ridge value
   (log scan + Brent on d eps/ds); k by Brent in ln k; lambda bracketed by
   geometric steps from 4 (or the warm start) and solved by Brent in ln lambda.
   Once a nearby lambda is solved, both critical points are polished by damped
   Newton (3x3 and 2x2) instead; every Newton result is checked (right branch,
   subsonic base, a ridge maximum) and the final (k, lambda) is verified by
   full scans (global maxima), else the whole search reruns bracketed-only.
   The profile is traced algebraically (eps(rho, s) = eps0 on the branch that
   applies) on a log-spaced table, exact to ~1e-13 at the table points; the
   ODE form du/ds = -(d eps/ds)/(d eps/du) gives the node slopes.
   Not modelled / assumptions [U]: the b_p law and q = 0.5; w = Omega_K(R0);
   isothermal gas with no energy equation; straight lines (no field-line
   bending/force balance across lines); the fast point is imposed (the
   regular solution, docs/wind.md); lambda_max = 1e3. Tests: tests/test_wind.c
   (Parker / Lambert W limit, integrals, RK45 cross-check, reference table).

   Scaling to physical units (self-similar: one solve serves every R0):
       V_K0 = 29.78 km/s (M/Msun)^1/2 (R0/au)^-1/2,  v = V_K0 v_hat(s/R0),
       rho = rho0 rho_hat,  B = sqrt(4 pi rho0) V_K0 b_hat,  T = mu m_H c^2 V_K0^2 / k_B,
       length = R0 s_hat; rho0 = 1.4 m_H n_ref (R0/au)^-3/2 [U] (docs/wind.md; see cli_wind.c).
   Cost: ~6e3 evaluations of eps per cold solve (~0.2-0.6 ms), ~3e3 with a warm
   start from a ppd_wind_table (~0.1-0.2 ms); see build/bench_wind.
   Example:
       ppd_wind_desc d; memset(&d, 0, sizeof d);
       d.theta_deg = 45; d.va0 = 0.3; d.cs = 0.08;        (z0 = 0.15, q = 0.5)
       ppd_wind_sol w; ppd_err e;
       if (ppd_wind_solve(&d, &w, &e) == PPD_OK) {
           double rho, vp, vphi; ppd_wind_eval(&w, 10.0, &rho, &vp, &vphi);
           ppd_wind_sol_free(&w); }                        (lambda ~ 7.51, k ~ 0.0726)
   Failures are PPD_ERR_NO_SOLUTION with a message starting with the reason:
   "no slow-point solution (NO_SLOW) ...", "... (NO_A) ...", or
   "NO_WIND: no fast-point bracket for lambda in [lo, hi] ...". Never NaN. */

/* Warm start: the eigen-data of a nearby solution (same or nearby inputs).
   It only seeds a Newton polish of the critical points; a bad warm start costs
   time, never correctness (the solver falls back to its bracketed searches). */
typedef struct ppd_wind_warm { double lambda, k, s_slow, rho_slow, s_fast, rho_fast; } ppd_wind_warm;

typedef struct ppd_wind_desc {
    double theta_deg;           /* required, in (0, 90]: field-line angle from the midplane */
    double z0;                  /* [0.15] z0/R0 of the base; must be >= 0 (0 -> default) */
    double q;                   /* [0.5, U] field-law crossover, in (0, 1] */
    double va0;                 /* required > 0: V_A0/V_K0 (base poloidal Alfven speed) */
    double cs;                  /* required > 0: c_s/V_K0 (isothermal sound speed) */
    double omega;               /* [1] field-line rotation in V_K0/R0 (0 -> default) */
    int no_rotation;            /* 1: omega = 0 exactly (Parker-type test; no lambda) */
    double lambda_max;          /* [1e3, U] lambda > lambda_max -> NO_WIND */
    double rtol;                /* [1e-10] relative tolerance of the eigenvalues */
    int n_table;                /* [240] log-spaced table points in s in [1e-5, s_max] */
    double s_max;               /* [1e4] table end (beyond: closed-form extension) */
    double lambda_guess;        /* optional lambda to start the search at (0: none); any value is safe */
    const ppd_wind_warm *warm;  /* optional warm start (NULL: none), see ppd_wind_table_warm */
    int bracketed_only;         /* 1: no hints/Newton, only the bracketed searches
                                   (~2x slower; the reference for tests) */
    ppd_allocator allocator;    /* for the solution arrays */
} ppd_wind_desc;

typedef struct ppd_wind_sol {
    int n;                      /* table points (s[0] = 0, increasing) */
    double *s, *R, *z, *rho, *vp, *vphi, *bphi;  /* n points, dimensionless (see >>wind) */
    double k, lambda, eps0;     /* eigenvalues and the Jacobi constant (lambda = 0 if no rotation) */
    double s_slow, s_alfven, s_fast; /* arc length of critical points; s_alfven/s_fast < 0 if not reached */
    double rho_slow, rho_fast;  /* density at the slow / fast point (rho_fast < 0 if none) */
    double vp0;                 /* base poloidal velocity = k a */
    double fast_residual;       /* F = max fast-ridge eps - eps0 at the solution (~0; diagnostic) */
    /* the inputs after defaults, needed by ppd_wind_eval */
    double theta_deg, z0, q, va0, cs, omega;
    double *lnrho_, *lns_, *dlnrho_; /* internal: ln rho, ln s, d ln rho / d ln s (n each) */
    double ct_, st_;            /* internal: cos, sin of theta' */
    long n_eps_evals;           /* cost diagnostic: evaluations of eps or its derivatives */
    ppd_allocator allocator;
} ppd_wind_sol;

/* Solve the wind for desc; on success sol owns arrays allocated through
   desc->allocator (free with ppd_wind_sol_free). On failure sol is zeroed
   (safe to free). Errors: PPD_ERR_INVALID_ARG, PPD_ERR_NO_SOLUTION (named
   reason), PPD_ERR_NO_CONVERGE, PPD_ERR_OUT_OF_MEMORY. */
PPD_API ppd_status ppd_wind_solve(const ppd_wind_desc *desc, ppd_wind_sol *sol, ppd_err *err);
PPD_API void ppd_wind_sol_free(ppd_wind_sol *sol);
/* Density, poloidal and toroidal velocity at arc length s >= 0. Inside the
   table ln rho is a cubic Hermite in ln s (node slopes from the ODE), v_p =
   k b_p / rho exactly and v_phi, b_phi follow from the closed forms (linear
   interpolation next to the Alfven point); beyond it v_p is frozen,
   rho = k b_p / v_p and v_phi follows from the closed forms. Any output
   pointer may be NULL. Errors: PPD_ERR_INVALID_ARG (s < 0 or NaN, empty sol). */
PPD_API ppd_status ppd_wind_eval(const ppd_wind_sol *sol, double s, double *rho, double *vp,
                                 double *vphi);
/* Same, also returning R, z and b_phi (any pointer may be NULL). */
PPD_API ppd_status ppd_wind_eval_full(const ppd_wind_sol *sol, double s, double *R, double *z,
                                      double *rho, double *vp, double *vphi, double *bphi);
/* The four integrals (k, w, l, e of >>wind) recomputed from a state (s, rho,
   vp, vphi, bphi) of the solution sol: out[0..3]. For conservation checks. */
PPD_API ppd_status ppd_wind_integrals(const ppd_wind_sol *sol, double s, double rho, double vp,
                                      double vphi, double bphi, double out[4]);
/* Warm-start record of a solution (can't fail; zeroed if sol has no fast point). */
PPD_API void ppd_wind_warm_from(const ppd_wind_sol *sol, ppd_wind_warm *w);

/* Caller-owned grid of solved eigen-data over a box of (theta', va0, cs) (va0
   axis log-spaced), for warm starts: a simulator drawing parameters from the
   prior builds it once (~0.2 s for 8 x 10 x 6) and passes
   ppd_wind_table_warm(...) to every solve, which then costs ~3x less. The
   profiles are always solved exactly; nothing is interpolated but the guess.
   Example:
       double box[6] = {20, 70, 0.03, 1.0, 0.0605, 0.0856};
       ppd_wind_table tab; ppd_wind_warm ws;
       ppd_wind_table_build(&tab, &base_desc, 8, 10, 6, box, &err);
       ...  if (ppd_wind_table_warm(&tab, th, a, c, &ws) == PPD_OK) d.warm = &ws;
       ppd_wind_table_free(&tab);                                              */
typedef struct ppd_wind_table {
    int n_theta, n_va0, n_cs;
    double box[6];              /* theta0, theta1 [deg], va0_lo, va0_hi, cs_lo, cs_hi */
    ppd_wind_warm *node;        /* [i_theta][i_va0][i_cs]; lambda = 0 where unsolved */
    int n_ok;                   /* solved nodes */
    ppd_allocator allocator;
} ppd_wind_table;
/* base supplies z0, q, omega, lambda_max, rtol and the allocator (its theta,
   va0, cs are ignored). Each axis needs >= 2 points. Runs the nodes in
   parallel with OpenMP when enabled (results do not depend on threads). */
PPD_API ppd_status ppd_wind_table_build(ppd_wind_table *t, const ppd_wind_desc *base, int n_theta, int n_va0,
                                        int n_cs, const double box[6], ppd_err *err);
PPD_API void ppd_wind_table_free(ppd_wind_table *t);
/* Warm start at (theta', va0, cs): multilinear in the logs of the eigen-data
   when the 8 surrounding nodes are solved, else the nearest solved one of
   them. PPD_ERR_NO_SOLUTION if none is, PPD_ERR_INVALID_ARG if outside the box. */
PPD_API ppd_status ppd_wind_table_warm(const ppd_wind_table *t, double theta_deg, double va0, double cs,
                                       ppd_wind_warm *w);

/* Principal (branch = 0, x >= -1/e) and lower (branch = -1, -1/e <= x < 0)
   branches of the Lambert W function, Halley iteration (|rel err| ~ 1e-15).
   Returns NaN outside the domain (a pure math helper, not a status API). */
PPD_API double ppd_lambert_w(int branch, double x);

/* =========================================================================
   >>line  [O I] 6300/5577/6363 emission from a 2-D disk wind, and profiles
   =========================================================================
   An analytic, per-cell replacement for the Cloudy post-processing of Nemer
   et al. (paper sec. 2.2): the wind of one straight field line (dimensionless
   table, self-similar in the footpoint radius R0) is mapped onto a spherical
   grid around the star, radiation is marched outward along every ray, and a
   local ionisation balance plus a 5-level O I atom give the [O I] emissivity.
   Ring cells (r, beta) then feed an exact-in-azimuth profile synthesiser.

   GEOMETRY ([P]+[D]). Each ray stands for a strip of
   solid angle 2 pi w_j of the upper hemisphere (w_j = its width in mu =
   sin(beta), beta = latitude above the midplane). Two ray sets:
   * paper_rays = 1: the paper's grid, n_rays (361) uniform in mu on [0, 1],
     trapezoid weights.
   * default: n_rays (48) rays only on the wind wedge z0 < tan b < tan t',
     with strip boundaries at field-line arc lengths s/R0 = 0, log-spaced
     1e-4..1e3, and infinity (tan b = t - (t - z0)/(1 + s cos t'), exact),
     each evaluated at its geometric-mean s. Because s is constant on a ray
     this packs rays into the dense wind base that a uniform-mu grid
     under-resolves. Accuracy over 40 prior draws against a 721-ray x
     160-cell paper grid: 48 x 96 gives |dL_6300/L| 0.7% mean (3.9% max),
     L_5577/L_6300 4%, spectrum 1.0% of the peak; the paper-style 121 x 40
     grid gives 8.6% / 13% / 9%.
   Lower hemisphere: occulted by the optically thick midplane, never summed
   [P]. Radius: n_r cells log-spaced in [r_min, r_max] = [0.04, 4] au [P]. Field lines are parallel straight lines
   from (R0, z0 R0) at angle theta' from the midplane; a point (r, beta) lies
   on the line with R0 = g(beta) r, g = (cos b tan t' - sin b)/(tan t' - z0),
   at arc length s/R0 = (cos b/g - 1)/cos t' — constant on a ray, so every
   wind field is a power law in r along a ray (n ~ r^-3/2, v ~ r^-1/2,
   T ~ r^-1 in mode SS). Rays with tan b <= z0 are inside the disk, rays with
   b >= theta' above every line: both empty. Cells with R0 outside
   [R_in, R_out] are empty and transparent; a cell cut by R0 = R_in or R_out
   keeps the covered fraction of its radial extent (path length and volume;
   state at the geometric centre of the covered part), so spectra move
   smoothly with R_in.
   Known inconsistency: exactly parallel lines conserve
   magnetic flux only for B_p ~ 1/R; with q > 0 the reconstructed 2-D wind does
   not conserve mass at R >~ R0/q. Only the per-line solution is exact.

   LOCAL STATE (sec. 3.2): n_H = n_ref (R0/au)^-3/2 rho^(s), v = V_K0 v^(s) with
   V_K0 = 29.785 km/s (M_star/M_sun)^1/2 (R0/au)^-1/2; v_R = v_p cos t',
   v_z = v_p sin t', v_phi. Temperature, two laws (src.thermal):
   * thermal = 1: the local thermal balance of every cell (THERMAL BALANCE
     below), launched from the wind's own isothermal T = T_ref (0.1 au/R0).
   * thermal = 0: a prescription, T = T_ref (0.1 au/R0)^T_slope (mode SS:
     T_slope = 1) limited to [T_floor, T_max]; with T_slope != 1 the emission
     T is decoupled from the wind's (which stays mode SS).
   The wind dynamics stays isothermal (mode SS) in both: only the emitting
   gas's T, ionisation and level populations see the balance.
   Beyond the end of the field table, velocities are frozen and ln rho is
   continued with the last log-log slope (only reached for s > 1e4 R0).

   RADIATION along each ray (sec. 3.3), cell by cell from r_min outward
   (nothing inside r_min is modelled; R_in >= 0.04 au keeps that consistent):
   * EUV: photon-conserving, grey, sigma_H = 6.30e-18 cm^2 (C2Ray threshold
     value). N_0 = Phi_EUV/(4 pi) s^-1 sr^-1; cell absorbs
     P = N (1 - exp(-sigma n_H (1-x) dr)); N -> N - P. Per-atom rate P/(n_H(1-x)V).
   * X-rays: one effective energy (1 keV), sigma_X = 2.27e-22 cm^2 per H
     (Glassgold, Najita & Igea 1997 fit), W = 37 eV per ion pair,
     zeta = L_X/(4 pi r^2) sigma_X/W exp(-sigma_X N_H(<r)), N_H to the cell
     centre. Plus a cosmic-ray floor zeta_CR = 1e-17 s^-1 (so x > 0 always).
   * FUV (6-13.6 eV): acts only by ionising carbon (the electron source of
     neutral gas): chi = L_FUV/(4 pi r^2 F_D), F_D = 2.7e-3 erg cm^-2 s^-1,
     Gamma_C = 3.5e-10 chi exp(-3.76 A_V) s^-1 (Heays et al. 2017, Table 19),
     A_V = f_dust N_H/1.87e21 cm^-2 (Bohlin et al. 1978), f_dust = 0.1.
     With the thermal balance it also heats the gas through grains (below).
     Not modelled: the non-thermal O(1D) from OH photodissociation (Gorti
     et al. 2011), H2.
   * L_stell: a ~4000 K photosphere emits no ionising or C-ionising photons
     worth counting, so it does not enter the emission; it sets the 6300 A
     continuum (ppd_line_continuum), through which the continuum-normalised
     spectrum and the equivalent width depend on it.

   IONISATION (sec. 3.4, local steady state). x = n(H+)/n_H,
   n_e = n_H x + n_H x_C f_C+ with f_C+ = Gamma_C/(Gamma_C + alpha_C n_e),
   solved exactly for n_e(x) (a quadratic). H balance:
     P(x)/V + (zeta + beta_H n_e) n_H (1-x) = alpha_B n_e n_H x,
   solved as ln(lhs/n_e) = ln(rhs/n_e) in y = logit x (monotone, unique root;
   bracketed secant/Illinois to |dy| < 1e-9). Rates: alpha_B = 2.59e-13
   (T/1e4)^-0.7 (case B, Osterbrock); beta_H = Cen (1992); alpha_C =
   4.67e-12 (300/T)^0.60, alpha_O = 3.25e-12 (300/T)^0.66 (UMIST, Woodall
   et al. 2007). Oxygen: charge exchange with H (Stancil et al. 1999 fits)
   plus O photoionisation at the H per-atom EUV rate:
     n(O+)/n(O0) = (k_f n_H x + Gamma_H)/(k_r n_H (1-x) + alpha_O n_e).
   Protons, He, molecules, dust charge: not modelled.

   THERMAL BALANCE (thermal = 1). Per cell, heat(T) = cool(T), every term in
   erg s^-1 per H nucleus; each trial T re-solves the ionisation above, so
   x, n_e, f(O0), f(C+) and the EUV absorbed are consistent with T.
   Heating:
   * X-rays: f_heat(x_e) F_X sigma_X e^-tau_X, F_X = L_X/(4 pi r^2) (the power
     the 1-keV photons deposit per H), f_heat = 0.9971 [1 - (1 - x_e^0.2663)^1.3163]
     (fraction of a fast electron's energy that heats; Shull & van Steenberg
     1985, ApJ 298, 268, fit; x_e = n_e/n_H clamped to [1e-4, 1]). Its ion
     fraction f_ion = 0.3908 (1 - x_e^0.4092)^1.7592 gives 13.6 eV/f_ion = 35 eV
     per ion pair in neutral gas, the W = 37 eV used for zeta (the X-ray
     ionisation rate keeps W: at x_e > 0.1 it overestimates zeta, where
     recombination sets x anyway).
   * EUV: (photoionisations per H) x E_euv_exc, the mean photoelectron
     excess energy (desc, default 3 eV = (3/2) k T_* for a ~2.3e4 K
     spectrum in the optically thin limit, Osterbrock & Ferland 2006 sec.
     3.2; an assumption [U]: the EUV spectrum of T Tauri stars is not
     known; it matters only in the H II skin, whose O is ionised).
   * FUV photoelectric on small grains (Bakes & Tielens 1994, ApJ 427, 822,
     eqs. 42-43): 1e-24 f_dust eps G0, eps = 4.87e-2/(1 + 4e-3 psi^0.73) +
     3.65e-2 (T/1e4)^0.7/(1 + 2e-4 psi), psi = G0 T^1/2/n_e; G0 =
     L_FUV/(4 pi r^2 1.6e-3 erg cm^-2 s^-1) (Habing) e^(-1.8 A_V) (FUV
     continuum attenuation, Tielens & Hollenbach 1985, ApJ 291, 722);
     f_dust scales the grain abundance as it does A_V.
   * compression (D ln rho/Dt > 0), the P dV term below with the other sign.
   Cooling:
   * O I, all ten lines of the 5-level atom (63, 145, 44 um; 6300, 6363,
     6392, 5577, 2972, 2958 A), optically thin: (O/H) f(O0) sum n_u A_ul h nu.
     The 63 um line is in reality optically thick at the wind base, so
     fine-structure cooling there is overestimated.
   * [C II] 158 um, two-level (g 2, 4; E/k = 91.21 K, A = 2.29e-6 s^-1):
     (C/H) f(C+) f_u A h nu with de-excitation n_e 2.8e-7 (T/100)^-1/2 +
     n_H0 8e-10 (T/100)^0.07 cm^3 s^-1 (Hollenbach & McKee 1989, ApJ 342, 306,
     Table 8); at wind densities it is in LTE, where these do not matter.
   * hydrogen, Cen 1992 (ApJS 78, 341) fits, times n_e n_H0 or n_e n_H+
     (then / n_H): Ly alpha 7.5e-19 e^(-118348/T)/(1 + (T/1e5)^1/2);
     collisional ionisation 1.27e-21 T^1/2 e^(-157809/T)/(1 + (T/1e5)^1/2);
     recombination 8.70e-27 T^1/2 (T/1e3)^-0.2/(1 + (T/1e6)^0.7); free-free
     1.42e-27 g T^1/2, g = 1.3 (Rybicki & Lightman 1979 eq. 5.15b), all erg cm^3 s^-1.
   * adiabatic expansion: (1.1 + x_e) k T (-D ln rho/Dt) (P dV work of H, He
     and electrons; He/H = 0.1), D ln rho/Dt = v_p d ln rho/ds along the
     field line (the ray's s; rho and v_p from the wind table). The
     advection of internal energy, (3/2) k DT/Dt, is neglected: the balance
     is local.
   Not modelled: metal lines of ionised gas ([O II], [N II], [S II]: the H II
   skin is too hot, ~2e4 K), gas-grain collisions, H2, cosmic-ray heating.
   Solve: f(u) = ln(heat/cool) in u = ln T on the rate table's range
   30 K - 1e5 K (30 K or 1e5 K if no root inside). The first solved cell of
   each ray starts from its launch T and steps geometrically (0.15 in ln T,
   doubling) in the direction of the net heating until f changes sign, then
   Illinois regula falsi: the first root met from the launch T, the branch a
   parcel launched at that T relaxes to where the balance has several roots
   (thermal instability). Later cells continue from the previous cell's root
   (linear extrapolation of ln T, secant steps with the last slope, bracket
   then Illinois); a root with rising f (unstable) or no bracket in 8 steps
   falls back to the launch search. |f| < 2e-3 (heat = cool to 0.2%).
   Over 40 prior draws, continuation and a launch search in every cell give
   L_6300 within 0.16% and 5577/6300 within 0.14%. Cost: ~2.1 balance
   evaluations per cell (each = an ionisation solve + the 5-level atom),
   about 2x the prescribed law per spectrum.

   O I ATOM (sec. 3.5): levels 3P2, 3P1, 3P0, 1D2, 1S0 (NIST energies via PyNeb
   o_i_levels.dat); A-values from Cloudy Stout o_1.tp (NIST 2014, M1+E2);
   electron effective collision strengths from Stout o_1.coll (Bell,
   Berrington & Thomas 1998, MNRAS 293, L83 within 3P; Barklem 2007, A&A 462,
   781 to 1D2/1S0), log-log interpolated, end values held outside the table;
   H-atom de-excitation rates (Krems, Jamieson & Dalgarno 2006, ApJ 647,
   1531 for 1D2->3P; Abrahamsson, Krems & Dalgarno 2007, ApJ 654, 1171
   within 3P, held constant above 1000 K). No H rate for 1S0. Statistical
   equilibrium solved by 5x5 Gaussian elimination (partial pivoting).
   n_crit(1D2) = A_4/sum q_4J = 1.93e6 cm^-3 at 8000 K. Emission below
   T = 400 K is set to zero (Boltzmann factor of 1D2 < e^-57).
   Rates at a cell temperature come from a table in ln T (1024 nodes,
   30 K - 1e5 K, linear; Boltzmann factors exact) built once per workspace;
   ppd_oi_populations() uses the exact rates.

   EMISSIVITY (sec. 3.6, optically thin): j = (O/H) n_H f_O0 n_u A_ul h nu_ul,
   O/H = 4.9e-4, C/H = 2.7e-4 (Asplund et al. 2009). L = sum 2 pi w_j j r^2 dr.

   PROFILE (sec. 4). Observer along (sin i, 0, cos i); v_obs = -v.n (> 0 redshift).
   A ring cell's line-of-sight velocity follows an arcsine law with centre
   -v_z cos i and half-width sqrt(v_R^2 + v_phi^2) sin i. Default: the exact
   arcsine CDF at n_phi+1 azimuth nodes (uniform in phi on a half circle), with
   the CDF linear between them, deposited as exact bin integrals in O(n_phi)
   per cell (ramp differences + one prefix sum); `exact_azimuth` deposits the
   exact arcsine CDF at every bin edge instead (O(width)). Cells are sorted into
   n_tclass temperature classes (log-spaced 30 K - 3e4 K, nearest class; the
   thermal sigma is quantised to the class centre, <= 7% error in sigma_th),
   each class convolved with its thermal Gaussian sqrt(kT/m_O), then the sum
   with the instrument Gaussian sigma_inst = 8 km/s [P]; kernels are
   bin-integrated erf differences over +-6 sigma normalised to unit sum, on an
   internal grid of spacing ~sigma_inst/16 (an integer multiple of the output
   bin) padded by 6 sigma. The output bins are then cut from the cumulative
   profile by monotone (Fritsch-Butland) cubic Hermite interpolation, which
   conserves the mass of every internal bin exactly and cannot go negative.
   Output: prof[k] in fraction of the line per km/s; sum prof dv = 1 - lost.

   DEFAULTS (ppd_line_desc; zero = default):
     n_rays 48 (361 with paper_rays), n_r 96, r_min_au 0.04, r_max_au 4,
     R_out_au 4 (= r_max)
     n_bins 4000, v_max 250 km/s (grid [-v_max, v_max], bins 0.125 km/s)
     sigma_inst 8 km/s (no_instrument = 1 switches it off), n_tclass 24,
     n_phi 16, exact_azimuth 0, o_abund 4.9e-4, c_abund 2.7e-4, f_dust 0.1,
     T_eff_star 4000 K (photosphere for the 6300 A continuum), E_euv_exc 3 eV

   EXAMPLE (see examples/line_profile.c):
     ppd_line_desc d; memset(&d, 0, sizeof d);
     ppd_line_work w; ppd_line_work_create(&w, &d, &err);
     ppd_line_field f = { n, s, rho, vp, vphi, 45.0, 0.15 };   table from >>wind
     ppd_line_src src; ppd_line_src_defaults(&src); src.R_in_au = 0.05;
     ppd_line_result res;
     ppd_line_emit(&w, &f, &src, &res, &err);             cells in w.cells
     ppd_line_profile(&w, w.cells, w.n_cells, 30.0, prof, &lost, &err);
     ppd_line_work_destroy(&w);
   THREADS: a workspace is used by one thread at a time; different workspaces
   run in parallel. No allocation after ppd_line_work_create.
*/

/* Constants (cgs unless stated). */
#define PPD_LINE_AU_CM      1.495978707e13
#define PPD_LINE_LSUN       3.828e33
#define PPD_LINE_KB         1.380649e-16
#define PPD_LINE_MH         1.6735575e-24
#define PPD_LINE_CLIGHT_KMS 299792.458
#define PPD_LINE_VK_AU_KMS  29.7847          /* sqrt(G M_sun / au) */
#define PPD_LINE_LAMBDA_6300 6300.304        /* air, Angstrom */

typedef struct ppd_line_desc {
    int    n_rays;       /* rays; 0 -> 48 (adaptive) or 361 (paper_rays) */
    int    paper_rays;   /* 1: rays uniform in sin(beta) on [0,1] as the paper; 0: log-spaced in s */
    int    n_r;          /* radial cells, log-spaced; 0 -> 96 */
    double r_min_au;     /* 0 -> 0.04 */
    double r_max_au;     /* 0 -> 4 */
    double R_out_au;     /* outermost footpoint; 0 -> 4 */
    int    n_bins;       /* output velocity bins; 0 -> 4000 */
    double v_max;        /* grid spans [-v_max, v_max] km/s; 0 -> 250 */
    double sigma_inst;   /* instrument Gaussian sigma, km/s; 0 -> 8 */
    int    no_instrument;/* 1: no instrument convolution */
    int    no_thermal;   /* 1: no thermal broadening */
    int    n_tclass;     /* temperature classes; 0 -> 24 */
    int    n_phi;        /* azimuth segments per half circle; 0 -> 16 */
    int    exact_azimuth;/* 1: exact arcsine CDF at every bin edge */
    double o_abund;      /* O/H; 0 -> 4.9e-4 */
    double c_abund;      /* C/H (gas); 0 -> 2.7e-4 */
    double f_dust;       /* FUV dust opacity / ISM; 0 -> 0.1 */
    double T_eff_star;   /* photospheric T_eff for the continuum, K; 0 -> 4000 */
    double E_euv_exc;    /* mean excess energy of EUV photoelectrons, eV (thermal balance); 0 -> 3 */
    ppd_allocator allocator;
} ppd_line_desc;

/* Fill the zero fields of *d with the defaults above; INVALID_ARG names a bad field. */
PPD_API ppd_status ppd_line_desc_defaults(ppd_line_desc *d, ppd_err *err);

/* Dimensionless wind of one field line (borrowed arrays, s ascending, s >= 0;
   rho in units of rho0, velocities in V_K0, s in R0). Filled directly from
   ppd_wind_sol, or from any analytic test flow. */
typedef struct ppd_line_field {
    int n;
    const double *s, *rho, *vp, *vphi;
    double theta_deg;    /* field-line angle from the midplane, deg */
    double z0;           /* base height z0/R0 */
} ppd_line_field;

/* Physical scales and radiation sources of one model. */
typedef struct ppd_line_src {
    double R_in_au;      /* innermost footpoint, au */
    double M_star;       /* M_sun */
    double n_ref;        /* n_H at the base of the R0 = 1 au line, cm^-3 */
    double T_ref;        /* wind temperature at R0 = 0.1 au, K */
    double T_slope;      /* T ~ R0^-T_slope (1 = mode SS) */
    double T_max, T_floor;  /* temperature limits, K */
    double L_stell;      /* L_sun */
    double L_FUV;        /* erg/s, 6-13.6 eV */
    double Phi_EUV;      /* ionising photons s^-1 */
    double L_X;          /* erg/s */
    int    thermal;      /* 1: T from the local thermal balance of every cell (see THERMAL
                            BALANCE; T_slope, T_max, T_floor unused, T_ref sets the launch T);
                            0: the prescribed law T_ref (0.1 au/R0)^T_slope in [T_floor, T_max] */
} ppd_line_src;
/* Literature defaults: R_in 0.05, M* 1, n_ref 5e8, T_ref 8000, T_slope 1,
   T_max 1e4, T_floor 30, L_stell 1, L_FUV 3e31, Phi_EUV 3e41, L_X 2e30. */
PPD_API void ppd_line_src_defaults(ppd_line_src *s);

/* ---- >>line thermal balance (see THERMAL BALANCE above) ---- */
/* Local state of one cell; rates are per H nucleus. */
typedef struct ppd_thermal_state {
    double T;            /* gas temperature, K */
    double nH;           /* H nuclei, cm^-3 */
    double x;            /* n(H+)/n_H */
    double ne;           /* electrons, cm^-3 */
    double fO0, fCp;     /* O0/O and C+/C */
    double FX;           /* X-ray power absorbed per H nucleus, erg s^-1 (F_X sigma_X e^-tau_X) */
    double euv_ion;      /* EUV photoionisations per H nucleus per s */
    double G0;           /* attenuated FUV field, Habing units (1.6e-3 erg cm^-2 s^-1) */
    double dlnrho_dt;    /* Lagrangian D ln(rho)/Dt of the flow, s^-1 (< 0: expansion) */
} ppd_thermal_state;
/* Every term, erg s^-1 per H nucleus (all >= 0). */
typedef struct ppd_thermal_rates {
    double h_xray, h_euv, h_pe, h_comp;          /* X-ray, EUV, grain photoelectric, compression */
    double c_oi, c_oi6300, c_oi63;               /* all O I lines; the 6300 line; the 63 um line */
    double c_cii, c_lya, c_rec, c_cion, c_ff;    /* [C II] 158 um, Ly alpha, recombination,
                                                    collisional ionisation, free-free */
    double c_adiab;                              /* adiabatic expansion (P dV work) */
    double heat, cool;                           /* totals */
} ppd_thermal_rates;
/* All rates at state *s with exact (untabulated) coefficients; d gives the
   abundances, f_dust and E_euv_exc (NULL: defaults). INVALID_ARG for T <= 0,
   negative or non-finite inputs, x outside [0, 1]. */
PPD_API ppd_status ppd_thermal_rates_eval(const ppd_line_desc *d, const ppd_thermal_state *s, ppd_thermal_rates *r,
                                          ppd_err *err);
/* Fractions of a fast electron's energy that go to heat / to H ionisation at
   electron fraction xe (Shull & van Steenberg 1985 fits; xe clamped to [1e-4, 1]). */
PPD_API double ppd_xray_fheat(double xe);
PPD_API double ppd_xray_fion(double xe);
/* Bakes & Tielens (1994) photoelectric efficiency at G0 (Habing), T (K), n_e (cm^-3). */
PPD_API double ppd_pe_efficiency(double G0, double T, double ne);

/* One emitting ring: luminosity (any unit), velocities km/s, T in K (<= 0: cold). */
typedef struct ppd_line_cell {
    double L, v_R, v_phi, v_z, T;
} ppd_line_cell;

typedef struct ppd_line_result {
    double L6300, L5577, L6363;   /* L_sun, upper hemisphere */
    double lum_ne, lum_T, lum_r;  /* 6300-weighted mean n_e (cm^-3), T (K), r (au) */
    int    n_cells;               /* emitting cells */
    double euv_escaped;           /* fraction of EUV photons leaving r_max (mean over rays) */
    long   n_tcell, n_teval;      /* thermal balance: cells solved, balance evaluations */
} ppd_line_result;

/* Workspace: everything a spectrum needs, allocated once. Fields are
   read-only for the caller except that cells[0..n_cells) may be read. */
typedef struct ppd_line_work {
    ppd_line_desc d;              /* filled copy */
    ppd_line_cell *cells; int n_cells, cap_cells;
    double *r_edge;               /* n_r+1, au */
    double *ray_buf;              /* per-ray scratch */
    double *tab;                  /* rate table */
    double *hist;                 /* (n_tclass+1) x (n_int+2) */
    double *acc, *tmp;            /* n_int */
    double *kern;                 /* kernel scratch */
    double *herm;                 /* Hermite sub-bin weights, 3 x m */
    int    n_int, m_sub, pad;     /* internal grid: bins, output bins per internal bin, pad bins */
    double h_int, v0_int;         /* internal spacing and first edge, km/s */
    ppd_allocator allocator;
} ppd_line_work;

/* Allocate a workspace for *desc (copied; zero fields -> defaults). */
PPD_API ppd_status ppd_line_work_create(ppd_line_work *w, const ppd_line_desc *desc, ppd_err *err);
PPD_API void       ppd_line_work_destroy(ppd_line_work *w);

/* The emission model: writes the emitting ring cells (L in L_sun, 6300) into
   w->cells and the totals into *res. Errors: INVALID_ARG (bad field/src,
   naming it), NOT_FINITE (a non-finite cell state, naming ray and cell). */
PPD_API ppd_status ppd_line_emit(ppd_line_work *w, const ppd_line_field *f, const ppd_line_src *src,
                                 ppd_line_result *res, ppd_err *err);

/* Profile of n ring cells at inclination inc_deg (0 face-on): prof[n_bins]
   in fraction of sum(L) per km/s; *lost (may be NULL) = fraction outside
   the grid. Bin centres v_k = -v_max + (k+1/2) dv. */
PPD_API ppd_status ppd_line_profile(ppd_line_work *w, const ppd_line_cell *cells, int n, double inc_deg,
                                    double *prof, double *lost, ppd_err *err);

/* Velocity of output bin centre k (km/s). */
PPD_API double ppd_line_vbin(const ppd_line_desc *d, int k);
/* Temperature (K) that the profile uses for a cell at temperature T (class centre). */
PPD_API double ppd_line_tclass(const ppd_line_work *w, double T);
/* Photospheric continuum at 6300 A: L_v in L_sun per km/s for a blackbody of
   T_eff with total luminosity L_stell (L_sun). */
PPD_API double ppd_line_continuum(double L_stell, double T_eff);

/* One ray of the radiation/ionisation march (for tests and diagnostics):
   n cells with edges r_edge[0..n] (cm), hydrogen density nH[i] (cm^-3, 0 =
   empty), temperature T[i]; *src gives the luminosities. Writes x[i] (H+),
   ne[i], fO0[i] and the EUV photon rate N[0..n] entering each cell
   (N[n] = escaping), s^-1 sr^-1. Arrays written may be NULL except x. */
PPD_API ppd_status ppd_line_ray(const ppd_line_work *w, const ppd_line_src *src, int n, const double *r_edge,
                                const double *nH, const double *T, double *x, double *ne, double *fO0,
                                double *N, ppd_err *err);

/* One ray with the thermal balance: like ppd_line_ray, but T_launch[i] (K)
   is the launch temperature that selects the branch, dlnrho_dt[i] (s^-1)
   the flow's compression rate, and T[i] is written (the equilibrium). */
PPD_API ppd_status ppd_line_ray_thermal(const ppd_line_work *w, const ppd_line_src *src, int n, const double *r_edge,
                                        const double *nH, const double *T_launch, const double *dlnrho_dt, double *T,
                                        double *x, double *ne, double *fO0, double *N, ppd_err *err);

/* >>line O I atom. Level order 0..4 = 3P2, 3P1, 3P0, 1D2, 1S0. */
/* Statistical-equilibrium populations (sum 1) at T (K), electron density
   n_e and atomic-H density n_H0 (cm^-3), exact rates; INVALID_ARG for T <= 0
   or negative densities. */
PPD_API ppd_status ppd_oi_populations(double T, double n_e, double n_H0, double pop[5], ppd_err *err);
/* Boltzmann populations at T. */
PPD_API void   ppd_oi_lte(double T, double pop[5]);
/* Electron critical density of level 3 (1D2) or 4 (1S0): A_u / sum_l q_ul. NaN for other levels. */
PPD_API double ppd_oi_ncrit(int level, double T);
/* Einstein A (s^-1, u > l) and energies (cm^-1). */
PPD_API double ppd_oi_A(int u, int l);
PPD_API double ppd_oi_energy(int level);
/* Electron collision de-excitation rate q_ul (cm^3 s^-1) and H-atom rate. */
PPD_API double ppd_oi_qe(int u, int l, double T);
PPD_API double ppd_oi_qh(int u, int l, double T);

/* =========================================================================
   >>model  the 9-parameter forward model, its prior, and batch simulation
   =========================================================================
   theta = {v_A, c_s, theta_B, R_in, L_stell, L_FUV, L_EUV, L_Xray, inc}
   (paper order). theta is always in MODEL COORDINATES: log10 of the
   parameters marked log10 below, the value itself otherwise (so every entry
   is O(1-100) and fits float32 in theta.npy; L_EUV = 1e43 would not).

   #  name     unit    scale  support (model coords)   prior (paper sec. 2)
   0  v_A      V_K0    log10  [log10 0.03, 0]          uniform (log-uniform a)
   1  c_s      km/s    linear [5.6995, 8.0603]         uniform in T_ref = mu m_H c_s^2/k_B
                                                       in [5000, 10000] K [P], p ~ c_s
   2  theta_B  deg     linear [20, 70] [P]             uniform
   3  R_in     au      log10  [log10 0.04, log10 3]    0.7 N(log10 0.06, 0.15) + 0.3 U[log10 0.5,
                                                       log10 3], truncated (bimodal [P])
   4  L_stell  L_sun   log10  [-1, 1]                  N(0, 0.3), truncated
   5  L_FUV    erg/s   log10  [29, 33]                 N(31.5, 0.5), truncated
   6  L_EUV    s^-1    log10  [39, 43]                 N(41.5, 0.5), truncated (photon rate)
   7  L_Xray   erg/s   log10  [28, 32]                 N(30.3, 0.5), truncated
   8  inc      deg     linear [0, 90]                  uniform in i [P "uniform"]
   Shapes and centres are [U] (the paper's figure is not in the source); the
   truncated normals are exactly normalised in ppd_prior_log_prob. Parameter
   sets for which the wind has no solution (NO_SLOW / NO_A / NO_WIND) or no
   [O I] emission are redrawn by the batch driver: they truncate the prior
   further, as in the paper; ppd_prior_log_prob does NOT include that cut.

   MAPPING to the physics (>>wind, >>line): a = 10^theta0 = V_A0/V_K0 on every
   line; c = c_s/V_K(0.1 au), V_K(0.1 au) = 94.19 km/s (M_star/M_sun)^1/2,
   the same on every line (mode SS: T = T_ref (0.1 au/R0), c_s "varies across
   lines" [P]); theta' = theta_B; footpoints R_in..R_out = 4 au; sources as
   named; inc = observer inclination (0 face-on).
   What each parameter does: v_A, c_s, theta_B set the wind (mass loading,
   speed, rotation, geometry); R_in removes the inner, fast, dense lines;
   inc = observer inclination. With the default temperature law (thermal
   balance, >>line THERMAL BALANCE) the four luminosities set the emitting
   gas's temperature as well as its ionisation: L_Xray heats (and ionises)
   the bulk, L_FUV heats through grains (photoelectric) and ionises carbon,
   L_EUV heats and ionises the H II skin at the dense base (whose O is
   ionised by charge exchange, so it moves L_6300 least); c_s enters only
   through the wind and the launch temperature that selects the thermal
   branch. L_stell sets the photospheric continuum at 6300 A (a T_eff =
   4000 K blackbody, [U]) and so the continuum-normalised spectrum and the
   equivalent width; with norm = PPD_NORM_LUMINOSITY or PPD_NORM_AREA it is
   inert BY CONSTRUCTION (a 4000 K photosphere has no photons that ionise
   H, O or C, and stellar heating of the wind is not modelled). With the
   prescribed law (temp_law = PPD_TEMP_PRESCRIBED) c_s sets T and the
   luminosities act only through ionisation: L_FUV / L_EUV then move
   L_6300 by <~2%, L_Xray by ~10% over +-1.5 dex.

   CALIBRATION (tools/calib_sim.c prints the tables; tools/calib_out/ holds
   the 2000-draw runs of both laws, seed 1). Observed LVC targets: Simon et
   al. 2016 (ApJ 831, 169: LVC in all 30 [O I] detections, BC/NC FWHM
   consistent with Keplerian broadening from 0.05-0.5 / 0.5-5 au, BC
   blueshifts largest near face-on); Rigliaco et al. 2013 (ApJ 772, 60: LVC
   blueshifted by a few km/s, 6300/5577 = 1..8, BC FWHM ~40-60, NC ~10
   km/s); Fang et al. 2018 (ApJ 868, 28: many LVCs blueshifted by > 1.5
   km/s, T 5000-10000 K, n_e 1e7-1e8 cm^-3); Banzatti et al. 2019 (ApJ 870,
   76, figures not retrieved here); L_6300 ~ 1e-6..1e-4 L_sun. Wind mass-loss
   rates are compared with T Tauri accretion rates, 1e-9..1e-7 M_sun/yr,
   median ~1e-8 (Hartmann et al. 1998, ApJ 495, 385).
   Thermal balance (temp_law PPD_TEMP_BALANCE; not yet the default: its
   profiles are 52% double-peaked and ~1 dex faint, and the demo SBC flags c_s,
   see Known mismatches below and docs/thermal.md): the one free constant is n_ref, chosen
   1e9 cm^-3 so that the wind's launch mass-loss rate (both hemispheres,
   sim_info.mdot) has median 4.7e-9 M_sun/yr (p05-p95 1.4e-10 - 1.9e-8),
   ~0.5 of a typical accretion rate. L_6300 hardly depends on it (the line
   re-emits a fraction of the absorbed X-ray and FUV power): its median is
   1.5e-6 / 2.2e-6 / 3.2e-6 / 2.8e-6 L_sun at n_ref 3e8 / 1e9 / 3e9 / 1e10.
   2000 prior draws, 47 redrawn (wind NO_A / NO_WIND):
     quantity        p05      p25      p50      p75      p95    observed   inside
     L_6300 [Lsun] 8.9e-8   7.0e-7   2.2e-6   5.1e-6   1.6e-5  1e-6..1e-4   69.5%
     L5577/L6300   0.051    0.165    0.30     0.50     0.93    0.125..1     76.4%
     FWHM [km/s]   21.7     41.3     72.5     140      215     10..150      78.4%
     centroid      -18.1    -6.4     -2.3     -0.54    -0.03   -30..0       98.7%
     Mdot [Msun/yr] 1.4e-10 1.7e-9   4.7e-9   9.6e-9   1.9e-8  1e-9..1e-7   82.5%
     double-peaked 52.5%
   Spearman rank correlation of log L_6300 with L_Xray 0.49, L_FUV 0.32,
   L_EUV 0.07, c_s 0.09 (R_in 0.47, theta_B 0.37, v_A -0.31). Moving one
   luminosity +1.5 / -1.5 dex from the prior centre (300 draws, median
   log10 L/L0): L_Xray +1.37 / -0.49, L_FUV +0.80 / -0.23, L_EUV +0.01 / -0.02.
   Known mismatches: L_6300 is ~1 dex fainter than typical LVCs (30% of
   draws below 1e-6 L_sun); the emission concentrates at the warm, dense
   base of the inner lines, so 52% of profiles are double-peaked (observed
   LVCs mostly single-peaked) and FWHM > 150 km/s for 22%, mostly at
   inc > 30 deg; the H II skin lacks metal-line cooling.
   Prescribed law (PPD_TEMP_PRESCRIBED, the default): T =
   clamp(T_ref (0.1 au/R0)^T_slope, T_floor T_ref/7500 K, T_max) with
   n_ref = 8e9 cm^-3, T_slope = 0.75, T_max = 1e4 K, T_floor = 3500 K at
   T_ref = 7500 K: L_6300 84.5% inside, 5577/6300 58.7% (cavity disks at
   the floor give 1e-4..1e-2), FWHM 89.7%, centroid 99.5%, 10.6%
   double-peaked; Mdot median 3.7e-8 M_sun/yr; rank correlation of
   L_6300 with c_s 0.85, with L_Xray / L_FUV / L_EUV 0.04 / 0.04 / 0.01.

   DEFAULTS (ppd_model_desc, zero = default):
     line: ppd_line_desc with n_rays 48 (adaptive rays, see >>line), n_r 96,
           n_bins 4000, v_max 250 km/s, sigma 8 km/s
     norm PPD_NORM_CONTINUUM; temp_law PPD_MODEL_TEMP_LAW (PPD_TEMP_PRESCRIBED);
     z0 0.15; q 0.5; M_star 1; mu 1.27;
     n_ref PPD_MODEL_NREF_BALANCE (1e9 cm^-3) with the balance,
           PPD_MODEL_NREF (8e9) with the prescribed law;
     T_max PPD_MODEL_TMAX (1e4 K), T_slope PPD_MODEL_TSLOPE (0.75),
     T_floor PPD_MODEL_TFLOOR (3500 K at T_ref 7500 K): prescribed law only;
     wind_n_table 0 (= the wind's default, 240 points); lambda_max 1e3;
     min_L6300 1e-10 L_sun (below: 'no emission', redrawn).
     Every one of these is written to meta.json ("physics") and read back
     by ppd_model_from_meta_json, which refuses a dataset whose constants
     or PPD_MODEL_PHYSICS_ID do not match.

   DATASETS and other simulators: downstream code (>>sbi) only sees (theta, x)
   rows. ppd_simulate_batch drives ANY ppd_simulator_fn + ppd_prior_fn with
   the same per-row RNG streams, redraw counting and threading; data made
   elsewhere (e.g. a Cloudy grid) enters as DIR/theta.npy (N x d float32),
   DIR/x.npy (N x l float32) and a meta.json with at least names, scales,
   lo, hi and the velocity grid (ppd_model_meta_json writes the full set;
   `ppdsbi simulate` writes all three).

   EXAMPLE:
     ppd_model m; ppd_model_desc md; memset(&md, 0, sizeof md);
     ppd_model_init(&m, &md, &err);
     ppd_sim_work w; ppd_sim_work_create(&w, &m, &err);
     double th[9]; ppd_rng r; ppd_rng_seed(&r, 1, 0); ppd_prior_sample(&r, th);
     float x[4000]; ppd_sim_info info;
     ppd_status s = ppd_simulate(&m, th, x, &w, &info, &err);   may fail: redraw
     ppd_sim_work_destroy(&w);
   THREADS: a ppd_model is read-only after init and may be shared; each
   thread needs its own ppd_sim_work. ppd_simulate allocates nothing: the
   wind's arrays go to an arena inside the workspace.
*/
#define PPD_NPARAM 9
#define PPD_MODEL_NREF 8e9     /* calibrated, see tools/calib_sim.c */
#define PPD_MODEL_TMAX 1.0e4
#define PPD_MODEL_TFLOOR 3500.0
#define PPD_MODEL_TSLOPE 0.75
#define PPD_MODEL_TFLOOR_TREF 7500.0 /* T_floor applies at this T_ref; it scales with T_ref */
#define PPD_MODEL_NREF_BALANCE 1e9    /* n_ref of the thermal-balance law, see CALIBRATION */

/* Emission temperature: 0 = default (see DEFAULTS). */
typedef enum ppd_temp_law {
    PPD_TEMP_DEFAULT = 0,
    PPD_TEMP_BALANCE = 1,      /* local thermal balance per cell (>>line THERMAL BALANCE) */
    PPD_TEMP_PRESCRIBED = 2    /* clamp(T_ref (0.1 au/R0)^T_slope, T_floor T_ref/7500 K, T_max) */
} ppd_temp_law;
#define PPD_MODEL_TEMP_LAW PPD_TEMP_PRESCRIBED

typedef enum ppd_norm {
    PPD_NORM_CONTINUUM = 0,    /* 1 + F_line/F_cont (photosphere at 6300 A from L_stell) */
    PPD_NORM_LUMINOSITY,       /* L_sun per km/s; sum x dv = L_6300 */
    PPD_NORM_AREA              /* per km/s; sum x dv = 1 */
} ppd_norm;

typedef struct ppd_param_info {
    const char *name, *unit, *scale;   /* scale "log10" or "linear" */
    double lo, hi;                      /* support, model coordinates */
} ppd_param_info;
/* Table row i in 0..8 (NULL otherwise). */
PPD_API const ppd_param_info *ppd_param(int i);
/* Model coordinates -> physical values (10^ for log10 parameters). */
PPD_API void ppd_param_physical(const double *theta, double *phys);

/* Draw one theta (model coordinates) from the prior. */
PPD_API ppd_status ppd_prior_sample(ppd_rng *rng, double *theta);
/* log density in model coordinates (normalised, truncation included).
   Outside the support: *lp = -inf and PPD_ERR_OUT_OF_PRIOR naming the
   parameter; NaN input -> PPD_ERR_INVALID_ARG. */
PPD_API ppd_status ppd_prior_log_prob(const double *theta, double *lp, ppd_err *err);

typedef struct ppd_model_desc {
    ppd_line_desc line;
    ppd_norm norm;
    double z0, q, M_star, mu;
    double n_ref, T_max, T_slope, T_floor;
    int    wind_n_table;
    double lambda_max;
    double min_L6300;
    ppd_temp_law temp_law;        /* 0 -> PPD_MODEL_TEMP_LAW */
} ppd_model_desc;
PPD_API ppd_status ppd_model_desc_defaults(ppd_model_desc *d, ppd_err *err);

typedef struct ppd_model {
    ppd_model_desc d;             /* filled copy */
} ppd_model;
PPD_API ppd_status ppd_model_init(ppd_model *m, const ppd_model_desc *desc, ppd_err *err);
/* Length of x (n_bins) and the velocity of bin k (km/s). */
PPD_API int    ppd_model_nx(const ppd_model *m);
PPD_API double ppd_model_vbin(const ppd_model *m, int k);

typedef struct ppd_sim_work {
    ppd_line_work line;
    double *prof;                 /* n_bins */
    unsigned char *arena; size_t arena_cap, arena_used;
    long arena_fallbacks;         /* allocations that did not fit (went to malloc) */
    ppd_allocator arena_alloc;
    const ppd_model *model;       /* set by ppd_sim_work_create / _bind */
} ppd_sim_work;
PPD_API ppd_status ppd_sim_work_create(ppd_sim_work *w, const ppd_model *m, ppd_err *err);
PPD_API void       ppd_sim_work_destroy(ppd_sim_work *w);

typedef struct ppd_sim_info {
    double L6300, L5577, L6363;   /* L_sun */
    double EW;                    /* equivalent width of 6300, Angstrom (emission > 0) */
    double lost;                  /* line fraction outside the velocity grid */
    double lambda, k;             /* wind eigenvalues */
    double lum_ne, lum_T, lum_r;  /* 6300-weighted n_e, T, r (au) */
    double mdot;                  /* wind mass-loss rate, both hemispheres, M_sun/yr (launch flux) */
    long   n_tcell, n_teval;      /* thermal balance: cells solved, evaluations (0: prescribed law) */
} ppd_sim_info;

/* Forward model: theta (9, model coordinates) -> x (n_bins floats, norm of
   the model). info may be NULL. Errors: OUT_OF_PRIOR (theta outside the
   support, naming it), NO_SOLUTION (wind: NO_SLOW/NO_A/NO_WIND; or no
   emission), NO_CONVERGE, NOT_FINITE; x is then untouched. */
PPD_API ppd_status ppd_simulate(const ppd_model *m, const double *theta, float *x, ppd_sim_work *w,
                                ppd_sim_info *info, ppd_err *err);

/* Profile statistics of a spectrum on the model grid (any norm: the
   continuum 1 is removed for PPD_NORM_CONTINUUM): FWHM of the highest peak's
   half-maximum span, line centroid, peak velocity, and the number of
   significant local maxima (>= 20% of the peak, separated by a dip below
   90% of the lower one) -> double_peaked. */
typedef struct ppd_spec_stats { double fwhm, centroid, v_peak; int n_peaks, double_peaked; } ppd_spec_stats;
PPD_API ppd_status ppd_spec_stats_compute(const ppd_model *m, const float *x, ppd_spec_stats *st, ppd_err *err);

/* ---- pluggable simulators and the batch driver ---- */
/* Any simulator: write x[0..l) for theta[0..d); may use rng for noise.
   Non-OK = failed draw (the driver redraws and counts it by status). */
typedef ppd_status (*ppd_simulator_fn)(void *user, const double *theta, int d, float *x, int l,
                                       ppd_rng *rng, ppd_err *err);
/* Any prior: draw theta[0..d). */
typedef ppd_status (*ppd_prior_fn)(void *user, ppd_rng *rng, double *theta, int d);
/* The paper prior as a ppd_prior_fn (user unused, d must be 9). */
PPD_API ppd_status ppd_prior_fn_default(void *user, ppd_rng *rng, double *theta, int d);
/* ppd_simulate as a ppd_simulator_fn: user = ppd_sim_work* whose model is
   set by ppd_sim_work_create (or ppd_sim_work_bind). */
PPD_API ppd_status ppd_model_simulator(void *user, const double *theta, int d, float *x, int l,
                                       ppd_rng *rng, ppd_err *err);

typedef struct ppd_batch_desc {
    ppd_simulator_fn sim;         /* required */
    void *user;                   /* passed to sim by every thread (sim must be thread-safe) ... */
    void *const *user_per_thread; /* ... unless this is set: thread t passes user_per_thread[t] */
    int n_threads;                /* 0 -> 1; with user_per_thread it must be <= its length */
    int d, l;                     /* theta and x lengths (required) */
    ppd_prior_fn prior;           /* NULL -> ppd_prior_fn_default (d must be 9) */
    void *prior_user;
    uint64_t seed;                /* row i draws from ppd_rng_seed(&r, seed, i) */
    long i0, i1;                  /* rows [i0, i1) of the dataset */
    int max_redraws;              /* per row; 0 -> 10000 */
    ppd_logger logger;            /* progress "simulate" (thread 0 reports) */
} ppd_batch_desc;

typedef struct ppd_batch_info {
    long n_rows, n_redraws;
    long by_status[PPD_STATUS_COUNT];  /* failed draws by status */
    long nonfinite;                    /* draws whose x had NaN/Inf (also redrawn) */
} ppd_batch_info;

/* Simulate rows [i0, i1): theta_out ((i1-i0) x d floats, model coords) and
   x_out ((i1-i0) x l floats). Each row's result depends only on (seed, i),
   so any thread count and any sharding give bitwise-identical rows. A row
   failing max_redraws times -> NO_SOLUTION naming the row. */
PPD_API ppd_status ppd_simulate_batch(const ppd_batch_desc *bd, float *theta_out, float *x_out,
                                      ppd_batch_info *info, ppd_err *err);

/* Convenience: the model over n_threads private workspaces. */
PPD_API ppd_status ppd_simulate_dataset(const ppd_model *m, uint64_t seed, long i0, long i1, int n_threads,
                                        float *theta_out, float *x_out, ppd_batch_info *info,
                                        const ppd_logger *logger, ppd_err *err);
/* Bind a workspace to a model for ppd_model_simulator. */
PPD_API void ppd_sim_work_bind(ppd_sim_work *w, const ppd_model *m);

/* meta.json text for a dataset (names, units, scales, bounds, norm, grid,
   seed, version, counts, and under "physics" every constant of the forward
   model with PPD_MODEL_PHYSICS_ID) into buf (cap bytes); INVALID_ARG if too small. */
PPD_API ppd_status ppd_model_meta_json(const ppd_model *m, uint64_t seed, long n_rows, long n_redraws,
                                       const ppd_batch_info *info, const char *extra, char *buf, size_t cap,
                                       ppd_err *err);

/* Identifies the hard-wired physics of the forward model (rates, cross
   sections, the thermal balance); changes whenever they change, so a
   dataset made by other physics is refused rather than silently re-modelled. */
#define PPD_MODEL_PHYSICS_ID "ppdsbi-oi-wind-2"
/* Rebuild the exact forward model of a dataset from its meta.json text (the
   "physics" object written by ppd_model_meta_json). Refuses with
   INVALID_ARG naming the problem when the object or any constant is missing,
   or when physics_id is not PPD_MODEL_PHYSICS_ID. */
PPD_API ppd_status ppd_model_from_meta_json(const char *meta, ppd_model *m, ppd_err *err);
/* The same, stopping at the description (for callers that add to it, e.g. >>obs). */
PPD_API ppd_status ppd_model_desc_from_meta_json(const char *meta, ppd_model_desc *md, ppd_err *err);

/* =========================================================================
   >>obs  the observation model (LSF, pixel grid, noise, nuisances) and the
          reduction of an observed spectrum onto a model's grid
   =========================================================================
   FORWARD (ppd_obs_model, ppd_obs_simulate). A ppd_obs_desc says how a
   spectrograph sees the model's line; the zero desc is the paper's
   noise-free setup (the model's own 8 km/s Gaussian and grid, no noise, no
   nuisances: ppd_obs_simulate is then ppd_simulate). With any field set:
     1. the physical model runs on its own fine grid WITHOUT its instrument
        kernel (line.no_instrument = 1), giving x_int = 1 + F_line/F_cont;
     2. x_int - 1 is convolved with a Gaussian LSF: sigma in km/s, or
        sigma = c / (2 sqrt(2 ln 2) R) for a resolving power R (FWHM = c/R),
        fixed or drawn uniformly from [lo, hi] (then a nuisance parameter);
     3. the systemic-velocity offset dv_sys shifts it (x(v - dv_sys)) and it
        is averaged flux-conservingly over the observation pixels
        [v_lo + k dv, v_lo + (k+1) dv) (ppd_obs_rebin);
     4. veiling r (an extra, featureless continuum at 6300 A in units of the
        photosphere, e.g. Hartigan et al. 1991, ApJ 382, 617) scales the line
        contrast by 1/(1+r); a continuum error multiplies by
        cont (1 + slope v/100 km/s): y = cont (1 + slope v/100) (1 + (x-1)/(1+r));
     5. Gaussian noise, per pixel, of sigma = 1/SNR (continuum units) with
        log10 SNR uniform in [log10 snr_lo, log10 snr_hi], or sigma_pix[k]
        from a user's error array (also in continuum units);
     6. shape = 1: y -> (y - 1) / (sum_k (y_k - 1) dv), the profile per km/s
        of unit integrated line flux, so that cont and veiling drop out
        (they are then not drawn).
   The noise uses the rng the batch driver hands the simulator, so every
   row is a deterministic function of (seed, row). Nuisances (those with
   lo < hi) are appended to theta after the 9 physical parameters in the
   order sigma_lsf | R_lsf, dv_sys, cont, slope, veil, each with a uniform
   prior on [lo, hi]; ppd_obs_param names them. The posterior marginalises
   them like any parameter.

   REDUCTION (ppd_obs_read_*, ppd_obs_reduce): a text/CSV file (wavelength,
   flux[, error]; '#' comments; whitespace and/or commas) or .npy (N x 2|3);
   wavelengths in Angstrom, air (default) or vacuum, in any frame;
     v = c (s^2 - 1)/(s^2 + 1), s = lambda_vac / lambda0_vac (relativistic
     Doppler), lambda0 = 6300.304 A air (NIST ASD) = 6302.046 A vacuum,
   air <-> vacuum by the IAU standard (Morton 2000, ApJS 130, 403, eq. 8,
   Edlen 1966 as refit by Birch & Downs 1994): n - 1 = 8.34254e-5 +
   2.406147e-2/(130 - s^2) + 1.5998e-4/(38.9 - s^2), s = 1e4/lambda_vac
   (um^-1), lambda_air = lambda_vac / n (inverted by fixed-point iteration
   for air -> vacuum); then v -> v - rv (the star's velocity in the file's
   frame); a linear continuum a + b v fitted by least squares in windows
   away from the line (3 passes, rejecting pixels > 3 rms off: photospheric
   and telluric lines); without an error column the pixel noise comes from
   the continuum's scatter, measured on first differences of neighbouring
   pixels (1.4826 MAD / sqrt 2, so absorption lines resolved over several
   pixels do not count as noise); pixels whose flux (or error) is NaN, and pixels in
   user masks, are left out and counted; then the normalised flux is
   averaged flux-conservingly onto the model's pixels (errors propagated as
   independent). Model pixels not fully covered by good file pixels are
   MASKED and in-painted (see ppd_obs_reduce for why and how).

   THREADS: a ppd_obs_model is read-only after init; one ppd_obs_work per
   thread. */

#define PPD_OBS_LAMBDA0_AIR 6300.304   /* [O I] 3P2-1D2, air (NIST ASD) */
#define PPD_OBS_MAX_NUIS 5
#define PPD_OBS_MAX_MASK 32

typedef struct ppd_obs_desc {
    double lsf_sigma_lo, lsf_sigma_hi; /* Gaussian LSF sigma, km/s; hi > lo: drawn (nuisance sigma_lsf) */
    double lsf_R_lo, lsf_R_hi;         /* or a resolving power (FWHM = c/R); hi > lo: drawn (R_lsf) */
    double v_lo, v_hi, dv;             /* observation grid, km/s; dv = 0: the model's own grid */
    double snr_lo, snr_hi;             /* per-pixel continuum S/N, log-uniform; 0: no noise (hi 0 -> = lo) */
    const float *sigma_pix;            /* or per-pixel sigma (continuum units), n_sigma_pix = pixels */
    int n_sigma_pix;
    double rv_lo, rv_hi;               /* systemic-velocity offset dv_sys, km/s */
    double cont_lo, cont_hi;           /* continuum level factor (0 -> 1; lo < hi: drawn) */
    double slope_lo, slope_hi;         /* continuum slope, fraction per 100 km/s */
    double veil_lo, veil_hi;           /* veiling r >= 0 */
    int shape;                         /* 1: normalise by the integrated line flux */
} ppd_obs_desc;

/* 1 when any field of d is set (0 for NULL or the zero desc). */
PPD_API int ppd_obs_active(const ppd_obs_desc *d);

typedef struct ppd_obs_model {
    ppd_model model;              /* the physical model (no_instrument when active) */
    ppd_obs_desc d;               /* filled copy; d.sigma_pix points to sigma_pix below */
    float *sigma_pix;             /* owned copy, or NULL */
    int active;
    int n_pix;                    /* observation pixels */
    double v_lo, dv;              /* pixel k spans [v_lo + k dv, v_lo + (k+1) dv) */
    int n_nuis, d_theta;          /* nuisances, 9 + n_nuis */
    int nuis_kind[PPD_OBS_MAX_NUIS];   /* PPD_OBS_NUIS_* */
    ppd_param_info nuis_info[PPD_OBS_MAX_NUIS];   /* name, unit, "linear", lo, hi */
} ppd_obs_model;
enum { PPD_OBS_NUIS_SIGMA = 0, PPD_OBS_NUIS_R, PPD_OBS_NUIS_RV, PPD_OBS_NUIS_CONT, PPD_OBS_NUIS_SLOPE, PPD_OBS_NUIS_VEIL };

/* Build the physical model from md and the observation model from od (NULL
   or zero = off). Errors (INVALID_ARG, naming the field): ranges with
   lo > hi, sigma/R/SNR <= 0 where set, veiling < 0, a grid outside the
   model's (the model must cover [v_lo - max|dv_sys|, v_hi + max|dv_sys|]
   plus 4 LSF sigma), pixels finer than the model's bins, n_sigma_pix not
   equal to the pixel count or a sigma_pix entry <= 0 / non-finite. */
PPD_API ppd_status ppd_obs_create(ppd_obs_model *om, const ppd_model_desc *md, const ppd_obs_desc *od, ppd_err *err);
PPD_API void       ppd_obs_destroy(ppd_obs_model *om);
/* Centre of observation pixel k (km/s). */
PPD_API double     ppd_obs_vpix(const ppd_obs_model *om, int k);
/* Parameter i of theta (0..d_theta-1): the physical table, then the
   nuisances {name, unit, "linear", lo, hi}. NULL outside. */
PPD_API const ppd_param_info *ppd_obs_param(const ppd_obs_model *om, int i);
/* Draw theta (d_theta entries): ppd_prior_sample, then each nuisance
   uniform on [lo, hi]. As a ppd_prior_fn: user = the ppd_obs_model. */
PPD_API ppd_status ppd_obs_prior_sample(const ppd_obs_model *om, ppd_rng *rng, double *theta);
PPD_API ppd_status ppd_obs_prior_fn(void *user, ppd_rng *rng, double *theta, int d);

typedef struct ppd_obs_work {
    ppd_sim_work sim;
    float *xint;                  /* model bins */
    double *conv, *kern, *edges_in, *edges_out, *val;
    int kcap;
    const ppd_obs_model *om;
} ppd_obs_work;
PPD_API ppd_status ppd_obs_work_create(ppd_obs_work *w, const ppd_obs_model *om, ppd_err *err);
PPD_API void       ppd_obs_work_destroy(ppd_obs_work *w);

/* theta (d_theta) -> y (n_pix): steps 1-6 above. clean (may be NULL) gets
   the same spectrum without noise (in shape mode: normalised by the clean
   line flux). rng NULL: no noise. info may be NULL. Errors as ppd_simulate,
   OUT_OF_PRIOR for a nuisance outside its range, NO_SOLUTION in shape mode
   when the line flux is not positive. */
PPD_API ppd_status ppd_obs_simulate(const ppd_obs_model *om, const double *theta, float *y, float *clean,
                                    ppd_rng *rng, ppd_obs_work *w, ppd_sim_info *info, ppd_err *err);
/* ppd_obs_simulate as a ppd_simulator_fn: user = ppd_obs_work* (bound). */
PPD_API ppd_status ppd_obs_simulator(void *user, const double *theta, int d, float *x, int l, ppd_rng *rng,
                                     ppd_err *err);
/* Rows [i0, i1) over n_threads workspaces (as ppd_simulate_dataset):
   theta_out ((i1-i0) x d_theta), x_out ((i1-i0) x n_pix). */
PPD_API ppd_status ppd_obs_simulate_dataset(const ppd_obs_model *om, uint64_t seed, long i0, long i1, int n_threads,
                                            float *theta_out, float *x_out, ppd_batch_info *info,
                                            const ppd_logger *logger, ppd_err *err);
/* meta.json for an observational dataset: ppd_model_meta_json with d, l,
   names, units, scales, lo, hi and the velocity grid extended/replaced for
   the observation model, plus an "observation": {...} block (LSF, grid,
   noise, nuisances, shape, sigma_pix). extra as in ppd_model_meta_json. */
PPD_API ppd_status ppd_obs_meta_json(const ppd_obs_model *om, uint64_t seed, long n_rows, long n_redraws,
                                     const ppd_batch_info *info, const char *extra, char *buf, size_t cap,
                                     ppd_err *err);
/* Read back what a meta.json (or a model file's stored meta) says: md gets
   n_bins, v_max, norm, n_rays, n_r (the rest default); od the observation
   block (zero when absent). od->sigma_pix, when present, is allocated
   (*sigma_pix_out, free() it; pass NULL to skip it). FORMAT on a malformed
   block. */
PPD_API ppd_status ppd_obs_desc_from_meta(const char *json, ppd_model_desc *md, ppd_obs_desc *od,
                                          float **sigma_pix_out, ppd_err *err);

/* ---- spectrum reduction ---- */
/* Flux-conserving rebinning of a piecewise-constant function: input bins
   [edges_in[i], edges_in[i+1]) with values val_in[i] (n_in; edges strictly
   increasing), variances var_in (may be NULL) and bad flags bad_in (may be
   NULL) -> output bins edges_out (n_out + 1): val_out = overlap-weighted
   mean, var_out = sum w_i^2 var_i / (sum w_i)^2 (independent inputs),
   bad_out = 1 when an output bin is not fully covered by good input bins
   (coverage < 1 - 1e-9 of its width). var_out, bad_out may be NULL.
   The integral over any union of fully covered output bins is conserved. */
PPD_API ppd_status ppd_obs_rebin(const double *edges_in, const double *val_in, const double *var_in,
                                 const unsigned char *bad_in, int n_in, const double *edges_out, int n_out,
                                 double *val_out, double *var_out, unsigned char *bad_out, ppd_err *err);
/* Air <-> vacuum wavelengths in Angstrom (Morton 2000 eq. 8; valid > 2000 A). */
PPD_API double ppd_obs_vac_to_air(double lam_vac);
PPD_API double ppd_obs_air_to_vac(double lam_air);
/* Velocity (km/s) of lam relative to lam0, both vacuum, relativistic Doppler. */
PPD_API double ppd_obs_doppler(double lam_vac, double lam0_vac);

/* A spectrum as read: n rows of wavelength (A), flux and (has_err) error. */
typedef struct ppd_obs_spectrum {
    int n, n_cols, has_err;
    double *wave, *flux, *err;
} ppd_obs_spectrum;
/* Parse text: rows of numbers separated by whitespace and/or commas; '#'
   starts a comment; blank lines skipped; "nan"/"inf" accepted as numbers
   (NaN pixels are masked later). err_col: 0 = no errors, else the 1-based
   column of the errors (>= 3). Errors (FORMAT, naming the line): a
   non-numeric field, rows with different column counts, fewer than 2
   columns, err_col beyond the columns, fewer than 8 rows, more than 1e7. */
PPD_API ppd_status ppd_obs_read_text(const char *buf, size_t len, int err_col, ppd_obs_spectrum *sp, ppd_err *err);
/* A file: .npy (N x K float, K >= 2; by the magic bytes) or text. */
PPD_API ppd_status ppd_obs_read_file(const char *path, int err_col, ppd_obs_spectrum *sp, ppd_err *err);
PPD_API void       ppd_obs_spectrum_free(ppd_obs_spectrum *sp);

typedef struct ppd_obs_reduce_desc {
    int vacuum;                   /* 1: wavelengths in vacuum (default air) */
    double rv;                    /* km/s, subtracted: v_star = v_file - rv */
    int n_mask;                   /* masks [mask_lo[i], mask_hi[i]] in star-frame km/s */
    double mask_lo[PPD_OBS_MAX_MASK], mask_hi[PPD_OBS_MAX_MASK];
    int n_cont;                   /* continuum windows; 0 -> [-400,-150] and [150,400] */
    double cont_lo[PPD_OBS_MAX_MASK], cont_hi[PPD_OBS_MAX_MASK];
    double line_lo, line_hi;      /* must be inside the file; 0, 0 -> [-100, 100] clipped to the grid */
    int shape;                    /* 1: divide by the integrated line flux (as the model's shape mode) */
    uint64_t seed;                /* in-painting noise */
    double max_upsample;          /* file pixel / model pixel allowed in the line window; 0 -> 1.1 */
} ppd_obs_reduce_desc;

typedef struct ppd_obs_reduce_info {
    int n_in, n_nan, n_user_masked, n_cont_pix;
    int n_out_masked, n_out_uncovered;     /* model pixels in-painted (all), of which outside the file */
    double file_v_lo, file_v_hi;           /* star frame, km/s */
    double file_dv_line;                   /* median file pixel width in the line window, km/s */
    double cont_level, cont_slope;         /* fit: level at v = 0 (file units), slope per 100 km/s (fraction) */
    double cont_rms;                       /* residual rms in the windows after clipping (file units) */
    double cont_noise;                     /* pixel noise: 1.4826 MAD of first differences / sqrt 2 */
    double snr_file;                       /* cont_level / cont_noise, per file pixel */
    double snr_pix;                        /* median 1/sigma on the model grid (continuum units) */
    double line_flux;                      /* sum (y - 1) dv, km/s (before shape normalisation) */
    int used_errors;
} ppd_obs_reduce_info;

/* Reduce sp onto n_pix pixels [v_lo + k dv, v_lo + (k+1) dv): x (continuum
   units, or shape-normalised), sigma (same units), mask (1 = in-painted).
   MASKED PIXELS are in-painted: linear interpolation between the nearest
   good pixels (the continuum 1 beyond the file's ends) plus Gaussian noise
   of the median sigma (seeded), so that every pixel the network sees has
   the noise statistics it was trained on. Why this choice: the model
   profiles are smooth on the LSF scale, so a mask a few LSF widths wide
   (an airglow spike, a cosmic) costs a bias of at most curvature x
   width^2 / 8, while the alternative, training with random masks, needs a
   mask channel the encoder does not have; ppc leaves masked pixels out of
   its chi-square. Errors (INVALID_ARG / FORMAT, with numbers): wavelengths
   not strictly monotonic (duplicates included, naming the row), the line
   window not inside the file's range, file pixels coarser than
   max_upsample x dv in the line window, all continuum pixels masked (< 8),
   a non-positive continuum, shape mode with line flux < 3 sigma. */
PPD_API ppd_status ppd_obs_reduce(const ppd_obs_spectrum *sp, const ppd_obs_reduce_desc *rd, int n_pix, double v_lo,
                                  double dv, float *x, float *sigma, unsigned char *mask, ppd_obs_reduce_info *info,
                                  ppd_err *err);
/* Profile numbers on a uniform grid (v_lo, dv, n), base 1 (continuum) or 0
   (shape): FWHM of the highest peak's half-maximum span (interpolated),
   peak velocity, equivalent width sum (y - base) dv lambda0/c (A; emission
   > 0; for base 0 the area itself in the units of y x km/s). mask may be
   NULL (masked pixels are skipped for the peak). */
typedef struct ppd_obs_stats { double fwhm, v_peak, ew, peak; } ppd_obs_stats;
PPD_API ppd_status ppd_obs_stats_compute(const float *y, const unsigned char *mask, int n, double v_lo, double dv,
                                         double base, ppd_obs_stats *st, ppd_err *err);

/* ---- one call: reduce, check, report (what `ppdsbi observe` does) ---- */
/* The LSF sigma range (km/s) a model was trained for: the drawn or fixed
   observation LSF (sigma, or c / (2 sqrt(2 ln 2) R)), else the model's own
   instrument kernel (0, 0 without one). */
PPD_API ppd_status ppd_obs_model_lsf(const ppd_obs_model *om, double *sigma_lo, double *sigma_hi, ppd_err *err);

typedef struct ppd_obs_observe_desc {
    ppd_obs_reduce_desc reduce;   /* the reduction; reduce.shape is taken from the model */
    double R;                     /* the instrument's resolving power (>= 100), recorded, or 0 */
    double lsf_sigma;             /* or its Gaussian LSF sigma in km/s (> 0), recorded, or 0 */
    int err_col;                  /* recorded: the file column the errors came from (0: none) */
    const char *input;            /* recorded: the input's name (NULL -> "") */
} ppd_obs_observe_desc;

/* ppd_obs_reduce of sp onto the pixels of om (x, sigma, mask: om->n_pix
   each), in the model's normalisation (shape or continuum), then a check
   that the data constrain the grid, then the report. The report (*report,
   *report_len; both may be NULL; free with ppd_free(NULL, *report)) is a
   JSON object, "format": "ppdsbi-observed": frame, RV, continuum fit, S/N
   per file pixel and per model pixel, masks, coverage, the instrument's
   LSF against the model's, the grid (grid_v_lo_kms, grid_dv_kms, n_pix),
   the in-painted-pixel mask as a string of 0/1 and the per-pixel sigma.
   Errors: those of ppd_obs_reduce; INVALID_ARG when more than half of the
   model pixels would be in-painted (masked or outside the file), for R and
   lsf_sigma both set or out of range; OUT_OF_MEMORY. Nothing is returned
   in *report on error. */
PPD_API ppd_status ppd_obs_observe(const ppd_obs_spectrum *sp, const ppd_obs_model *om, const ppd_obs_observe_desc *od,
                                   float *x, float *sigma, unsigned char *mask, ppd_obs_reduce_info *info,
                                   char **report, size_t *report_len, ppd_err *err);
/* The report's path beside X.npy: "X.npy" -> "X.json", else path + ".json". */
PPD_API ppd_status ppd_obs_report_path(const char *xpath, char *out, size_t cap, ppd_err *err);
/* Write x (n_pix floats) to xpath (.npy) and the report beside it
   (ppd_obs_report_path), both atomically; both paths are checked writable
   first, and when the report cannot be written xpath is removed again, so
   a failure leaves neither file. IO errors name the path. */
PPD_API ppd_status ppd_obs_save(const char *xpath, const float *x, int n_pix, const char *report, size_t report_len,
                                ppd_err *err);

/* =========================================================================
   >>gemm  single-precision matrix multiply
   =========================================================================
   Row-major C(M,N) = alpha * op(A) * op(B) + beta * C, op(X) = X or X^T.
   trans_a = 0: A is (M,K) with row stride lda; trans_a = 1: A is (K,M).
   trans_b = 0: B is (K,N) with row stride ldb; trans_b = 1: B is (N,K).
   Pure-C cache-blocked kernel (packed B panels) with micro-kernels for
   AVX-512F (8x32 tile), AVX2+FMA (6x16) and AArch64 NEON (8x8), chosen at
   run time from what the CPU has, so a plain `cc -O2` build of the header
   runs the vector kernel (GCC/clang `target` attributes and
   __builtin_cpu_supports on x86; NEON is base AArch64); the portable C
   kernel otherwise, or always under PPD_NO_SIMD; cblas_sgemm under
   PPD_USE_OPENBLAS. ppd_gemm_kernel_name() says which one runs.
   beta == 0 overwrites C (NaN in C is not propagated). Any M, N, K >= 0;
   bad sizes/strides/NULLs -> PPD_ERR_INVALID_ARG. ppd_sgemm allocates its
   packing workspace per call (PPD_MALLOC); use ppd_sgemm_mt_ws in loops.
   Determinism: every vector kernel computes each element as one chain of
   fused multiply-adds over k in slab order (KC = 256) followed by the same
   alpha/beta arithmetic, so avx512, avx2 and neon give bitwise the same
   result, for every thread count and split. The portable kernel fuses only
   when FMA is known at compile time (-mfma, -march=native, AArch64), so its
   bits can differ; pass PPD_GEMM_PORTABLE to ppd_sgemm_kernel_mt_ws (or
   build with PPD_NO_SIMD) to get the portable results on any machine.
   Results are thus identical per machine + kernel, at any thread count.
   Threads: only problems of >= 64 MFLOP are split (>= 32 MFLOP a thread);
   smaller ones run serially whatever n_threads says, because a fork/join
   per small GEMM loses to one core when the other is busy. Parallelise
   over independent work items (samples, batch rows) around such calls.
   Measured in tools/bench_gemm.c against OpenBLAS (see docs/perf.md).

   Example (y = x W^T, nn.Linear layout, x (N,K), W (M,K), y (N,M)):
       ppd_sgemm(0, 1, N, M, K, 1.0f, x, K, W, K, 0.0f, y, M);            */
PPD_API ppd_status ppd_sgemm(int trans_a, int trans_b, int M, int N, int K,
                             float alpha, const float *A, int lda,
                             const float *B, int ldb,
                             float beta, float *C, int ldc);
/* Same, splitting the work over n_threads (OpenMP; fixed chunks). Each C
   element is summed in the same order for any split, so the result is
   bitwise identical for every thread count. n_threads <= 1 or a problem
   below 64 MFLOP: serial. */
PPD_API ppd_status ppd_sgemm_mt(int trans_a, int trans_b, int M, int N, int K,
                                float alpha, const float *A, int lda,
                                const float *B, int ldb,
                                float beta, float *C, int ldc, int n_threads);
/* Caller-supplied packing workspace, so a training loop never allocates:
   ws holds >= ppd_sgemm_ws_floats(M, N, K, n_threads) floats (any alignment;
   ws NULL -> allocated per call through PPD_MALLOC, as ppd_sgemm does).
   ppd_sgemm_ws_max_floats(n_threads) bounds it for every shape (about
   2 MiB per thread). Both are 0 under PPD_USE_OPENBLAS. Too small a
   workspace -> PPD_ERR_INVALID_ARG. For a problem that is split over
   threads, the first floats of ws also keep how fast 1 and n threads ran
   it: pass the same ws call after call and the team follows the machine
   (1 thread when the other cores are busy, n when they are free; the
   other size is re-timed now and then). The bits never depend on it. */
PPD_API size_t ppd_sgemm_ws_floats(int M, int N, int K, int n_threads);
PPD_API size_t ppd_sgemm_ws_max_floats(int n_threads);
PPD_API ppd_status ppd_sgemm_mt_ws(int trans_a, int trans_b, int M, int N, int K,
                                   float alpha, const float *A, int lda,
                                   const float *B, int ldb,
                                   float beta, float *C, int ldc, int n_threads,
                                   float *ws, size_t ws_floats);
/* Micro-kernel families. PPD_GEMM_AUTO picks the best one the CPU runs;
   PPD_GEMM_OPENBLAS is what ppd_gemm_kernel_best() reports under
   PPD_USE_OPENBLAS. */
typedef enum ppd_gemm_kernel {
    PPD_GEMM_AUTO = 0, PPD_GEMM_PORTABLE, PPD_GEMM_AVX2, PPD_GEMM_AVX512, PPD_GEMM_NEON, PPD_GEMM_OPENBLAS
} ppd_gemm_kernel;
/* 1 if kernel k is compiled in and this CPU (and OS) runs it; AUTO and
   PORTABLE always. Cheap (cpuid flags read by the compiler runtime). */
PPD_API int ppd_gemm_kernel_supported(ppd_gemm_kernel k);
/* The kernel ppd_sgemm uses on this CPU (never AUTO). */
PPD_API ppd_gemm_kernel ppd_gemm_kernel_best(void);
/* "portable", "avx2", "avx512", "neon", "openblas" ("auto" for AUTO). */
PPD_API const char *ppd_gemm_kernel_str(ppd_gemm_kernel k);
/* Name of the kernel ppd_sgemm runs here, e.g. "avx2". */
PPD_API const char *ppd_gemm_kernel_name(void);
/* ppd_sgemm_mt_ws with an explicit kernel; one not available on this CPU
   (ppd_gemm_kernel_supported() == 0) -> PPD_ERR_UNSUPPORTED. Under
   PPD_USE_OPENBLAS only AUTO and OPENBLAS are accepted. */
PPD_API ppd_status ppd_sgemm_kernel_mt_ws(ppd_gemm_kernel kernel, int trans_a, int trans_b, int M, int N, int K,
                                          float alpha, const float *A, int lda,
                                          const float *B, int ldb,
                                          float beta, float *C, int ldc, int n_threads,
                                          float *ws, size_t ws_floats);

/* =========================================================================
   >>ad  reverse-mode autodiff over float tensors; Adam; 1Cycle; clipping
   =========================================================================
   Eager tape: each op computes its output at once and, unless the tape is in
   no-grad mode, appends a node {backward fn, out, in[]}. Nodes are appended in
   execution order, which is already topological, so ppd_ad_backward walks
   them last-to-first. Tensors, outputs, gradients and op caches come from the
   tape's arena; ppd_ad_tape_reset rewinds it (no allocation after warm-up).
   Parameters are leaves that point into the model's own parameter and
   gradient blocks, so gradients accumulate there (zero them once per step).

   Shapes are row-major, up to 4 dims. Conventions (llm.c): N batch,
   C channels, L length, K kernel / inner dim, M output features.

   Errors are sticky: the first failing op stores a message in tape->err and
   every later op returns that status without doing work, so a forward pass
   can be written straight through and checked once.

   Set-up, once: ppd_ad_tape_create(&tape, &desc) (zeroed desc: 64 MiB arena,
   4096 nodes, 1 thread; the GEMM packing workspace is allocated here too),
   ppd_adam_init(&adam, &adam_desc, np, m, v). Inference: ppd_ad_set_no_grad.

   Example: one train step of a 2-layer MLP, params = {W1 b1 W2} in one block
   `p` with the mirror gradient block `g` (Adam state m, v alike):
       ppd_tensor *x, *w1, *b1, *w2, *h, *a, *y, *loss;
       ppd_ad_tape_reset(&tape);  memset(g, 0, np * sizeof(float));
       ppd_ad_leaf(&tape, X, NULL, 2, (int[]){N, K}, &x);       // data: no grad
       ppd_ad_leaf(&tape, p, g, 2, (int[]){H, K}, &w1);
       ppd_ad_leaf(&tape, p + H*K, g + H*K, 1, (int[]){H}, &b1);
       ppd_ad_leaf(&tape, p + H*K + H, g + H*K + H, 2, (int[]){M, H}, &w2);
       ppd_ad_linear(&tape, x, w1, b1, &h);  ppd_ad_tanh(&tape, h, &a);
       ppd_ad_linear(&tape, a, w2, NULL, &y); ppd_ad_mse(&tape, y, Y, &loss);
       if (ppd_ad_backward(&tape, loss)) fprintf(stderr, "%s\n", ppd_ad_message(&tape));
       ppd_clip_grad_norm(g, np, 5.0f, NULL);
       ppd_adam_step(&adam, p, g, lr, beta1);   // lr, beta1 from ppd_onecycle_get
   Backward kernels ADD into every input gradient; intermediate gradients
   live in the arena (zeroed at creation), leaf gradients in caller memory.
   Under PPD_CHECK_FINITE each op also checks its output for NaN/Inf.      */
#define PPD_AD_MAX_DIM 4

typedef struct ppd_tensor {
    float *data;                 /* `size` floats, row-major */
    float *grad;                 /* same layout, or NULL (no gradient needed) */
    int    ndim;
    int    shape[PPD_AD_MAX_DIM];
    size_t size;
} ppd_tensor;

typedef struct ppd_ad_tape ppd_ad_tape;
typedef struct ppd_ad_node ppd_ad_node;
/* Adds d(loss)/d(in) into node->in[i]->grad (where non-NULL), given out->grad. */
typedef void (*ppd_ad_backward_fn)(ppd_ad_tape *tape, ppd_ad_node *node);

struct ppd_ad_node {
    ppd_ad_backward_fn backward;
    const char *name;            /* op name, for messages */
    ppd_tensor *out;
    ppd_tensor *in[4];
    void  *aux;                  /* op cache: softmax probs, norm stats, argmax, mask */
    int    iarg[6];
    float  farg[2];
};

typedef struct ppd_ad_desc {
    size_t arena_bytes;          /* 0 -> 64 MiB */
    int    max_nodes;            /* 0 -> 4096 */
    int    n_threads;            /* 0 -> 1; used by GEMM-backed ops */
    ppd_allocator allocator;     /* zeroed -> PPD_MALLOC/PPD_FREE */
} ppd_ad_desc;

struct ppd_ad_tape {
    unsigned char *arena;
    size_t cap, used, high_water;
    ppd_ad_node *nodes;
    int n_nodes, max_nodes;
    int no_grad;                 /* 1: forward only, nothing recorded, no grads */
    int n_threads;
    ppd_err err;                 /* sticky error */
    ppd_allocator allocator;
    float *gemm_ws;              /* GEMM packing workspace (n_threads panels) */
    size_t gemm_ws_n;            /* its size in floats */
};

PPD_API ppd_status ppd_ad_tape_create(ppd_ad_tape *t, const ppd_ad_desc *desc);
PPD_API void       ppd_ad_tape_destroy(ppd_ad_tape *t);
/* Rewind arena and node list, clear the sticky error. Keeps the memory. */
PPD_API void       ppd_ad_tape_reset(ppd_ad_tape *t);
/* 1 = inference mode (no nodes, no gradient buffers). */
PPD_API void       ppd_ad_set_no_grad(ppd_ad_tape *t, int no_grad);
/* The sticky error's message ("" when none). */
PPD_API const char *ppd_ad_message(const ppd_ad_tape *t);
/* Scratch floats from the arena (uninitialised), freed by reset. */
PPD_API ppd_status ppd_ad_alloc(ppd_ad_tape *t, size_t n, float **out);
/* Leaf over caller memory (borrowed, not copied). grad NULL = constant. */
PPD_API ppd_status ppd_ad_leaf(ppd_ad_tape *t, float *data, float *grad,
                               int ndim, const int *shape, ppd_tensor **out);
/* New arena tensor, data zeroed; gradient allocated (zeroed) if need_grad
   and the tape records. */
PPD_API ppd_status ppd_ad_new(ppd_ad_tape *t, int ndim, const int *shape,
                              int need_grad, ppd_tensor **out);
/* Seeds d(loss)=1 (loss must have size 1) and runs the nodes backward. */
PPD_API ppd_status ppd_ad_backward(ppd_ad_tape *t, ppd_tensor *loss);
/* Vector-Jacobian product: adds seed(y->size) into y->grad, then runs the
   nodes backward from y's node. y may have any shape. */
PPD_API ppd_status ppd_ad_backward_seed(ppd_ad_tape *t, ppd_tensor *y, const float *seed);

/* --- ops (out is a new tensor; shapes in comments) --- */
/* y(N,M) = x(N,K) W(M,K)^T + b(M); b may be NULL. (nn.Linear layout) */
PPD_API ppd_status ppd_ad_linear(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *W, ppd_tensor *b, ppd_tensor **y);
/* As linear with W masked elementwise by mask(M,K) (0/1 floats, borrowed,
   must outlive the backward pass): MADE's masked layer. */
PPD_API ppd_status ppd_ad_masked_linear(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *W, const float *mask,
                                        ppd_tensor *b, ppd_tensor **y);
/* c(N,M) = a(N,K) b(K,M) */
PPD_API ppd_status ppd_ad_matmul(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, ppd_tensor **c);
/* Elementwise; b has a's shape, or b's shape equals a's trailing dims (broadcast). */
PPD_API ppd_status ppd_ad_add(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, ppd_tensor **c);
PPD_API ppd_status ppd_ad_sub(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, ppd_tensor **c);
PPD_API ppd_status ppd_ad_mul(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, ppd_tensor **c);
/* y = s * x + c (scalars) */
PPD_API ppd_status ppd_ad_scale(ppd_ad_tape *t, ppd_tensor *x, float s, float c, ppd_tensor **y);
/* y(N,C,...) = x + b(C): per-channel bias on axis 1 */
PPD_API ppd_status ppd_ad_bias(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *b, ppd_tensor **y);
PPD_API ppd_status ppd_ad_tanh(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y);
PPD_API ppd_status ppd_ad_relu(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y);
PPD_API ppd_status ppd_ad_elu(ppd_ad_tape *t, ppd_tensor *x, float alpha, ppd_tensor **y);
PPD_API ppd_status ppd_ad_sigmoid(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y);
PPD_API ppd_status ppd_ad_softplus(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y);
PPD_API ppd_status ppd_ad_exp(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y);
PPD_API ppd_status ppd_ad_log(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y);  /* x <= 0 -> PPD_ERR_NOT_FINITE */
/* y = x where x > 0 else a[c] * x; a(C) per channel on axis 1 (or size 1). */
PPD_API ppd_status ppd_ad_prelu(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *a, ppd_tensor **y);
/* y(N,OC,Lo) = conv1d(x(N,C,L), w(OC,C,K)) + b(OC), Lo = (L + 2 pad - K)/stride + 1; b may be NULL. */
PPD_API ppd_status ppd_ad_conv1d(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *w, ppd_tensor *b,
                                 int stride, int pad, ppd_tensor **y);
/* y(N,C,Lo) = max over windows of k with stride, Lo = (L - k)/stride + 1 (floor, no padding). */
PPD_API ppd_status ppd_ad_maxpool1d(ppd_ad_tape *t, ppd_tensor *x, int k, int stride, ppd_tensor **y);
/* Instance norm over L per (n, c), biased variance, no affine (torch InstanceNorm1d default). */
PPD_API ppd_status ppd_ad_instnorm1d(ppd_ad_tape *t, ppd_tensor *x, float eps, ppd_tensor **y);
/* Softmax along `axis` (negative counts from the end). */
PPD_API ppd_status ppd_ad_softmax(ppd_ad_tape *t, ppd_tensor *x, int axis, ppd_tensor **y);
/* Sum along `axis` (the axis is removed); axis = PPD_AD_ALL sums everything to shape (1). */
#define PPD_AD_ALL 99
PPD_API ppd_status ppd_ad_sum(ppd_ad_tape *t, ppd_tensor *x, int axis, ppd_tensor **y);
/* Mean of all elements, shape (1). */
PPD_API ppd_status ppd_ad_mean(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y);
/* Concatenate along axis; slice [start, start+len) along axis. */
PPD_API ppd_status ppd_ad_concat(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, int axis, ppd_tensor **c);
PPD_API ppd_status ppd_ad_slice(ppd_ad_tape *t, ppd_tensor *x, int axis, int start, int len, ppd_tensor **y);
/* Same data, new shape (size must match); shares data and grad. */
PPD_API ppd_status ppd_ad_reshape(ppd_ad_tape *t, ppd_tensor *x, int ndim, const int *shape, ppd_tensor **y);
/* loss(1) = mean((pred - target)^2); target borrowed, pred's shape. */
PPD_API ppd_status ppd_ad_mse(ppd_ad_tape *t, ppd_tensor *pred, const float *target, ppd_tensor **loss);
/* lp(N) = sum_d [ -z^2/2 - log(2 pi)/2 ] for z(N,D): standard-normal log-density. */
PPD_API ppd_status ppd_ad_gauss_logpdf(ppd_ad_tape *t, ppd_tensor *z, ppd_tensor **lp);

/* --- optimisers --- */
/* Adam as torch.optim.Adam (bias-corrected; eps added to sqrt(v_hat)).
   Zero fields -> torch defaults: lr 1e-3, betas (0.9, 0.999), eps 1e-8,
   weight_decay 0 (L2 added to the gradient; decoupled = 1 gives AdamW). */
typedef struct ppd_adam_desc {
    float lr, beta1, beta2, eps, weight_decay;
    int decoupled;
} ppd_adam_desc;

typedef struct ppd_adam {
    ppd_adam_desc d;             /* filled */
    size_t n;
    float *m, *v;                /* (n) moments, caller-owned (zeroed by init) */
    long t;                      /* steps taken */
    ppd_err err;                 /* message of the last failure */
} ppd_adam;

PPD_API ppd_status ppd_adam_init(ppd_adam *opt, const ppd_adam_desc *desc, size_t n, float *m, float *v);
/* One step on param(n) with grad(n). lr and beta1 are the current values
   (from a schedule); pass opt->d.lr / opt->d.beta1 for a constant schedule.
   Non-finite gradient -> PPD_ERR_NOT_FINITE, parameters untouched. */
PPD_API ppd_status ppd_adam_step(ppd_adam *opt, float *param, const float *grad, float lr, float beta1);

/* torch.optim.lr_scheduler.OneCycleLR. Zero fields -> torch defaults:
   pct_start 0.3, div_factor 25, final_div_factor 1e4, base/max momentum
   0.85/0.95, cosine annealing, momentum cycling on, two phases. */
typedef struct ppd_onecycle_desc {
    double max_lr;
    long   total_steps;
    double pct_start, div_factor, final_div_factor, base_momentum, max_momentum;
    int    linear_anneal;        /* 1: 'linear' instead of 'cos' */
    int    no_cycle_momentum;    /* 1: momentum not cycled (returned as max_momentum) */
    int    three_phase;
} ppd_onecycle_desc;
/* lr and momentum (Adam beta1) at scheduler step `step` in [0, total_steps]
   (torch raises only beyond total_steps). Invalid desc -> PPD_ERR_INVALID_ARG. */
PPD_API ppd_status ppd_onecycle_get(const ppd_onecycle_desc *d, long step, double *lr, double *momentum);
/* torch clip_grad_norm_: total = ||grad||_2; if max_norm/(total+1e-6) < 1
   scale grad by it. total_norm may be NULL. Non-finite -> PPD_ERR_NOT_FINITE. */
PPD_API ppd_status ppd_clip_grad_norm(float *grad, size_t n, float max_norm, float *total_norm);

/* =========================================================================
   >>enc  Spender-style spectrum encoder (conv + attention + MLP)
   =========================================================================
   Purpose: compress a spectrum x (L bins) to a latent s (S = number of
   parameters it constrains), trained by L2 regression of the z-scored
   parameters (paper §2.3.2). This is the SpectrumEncoder of Spender
   (Melchior et al. 2023, AJ 166, 74; Liang et al. 2023, AJ 166, 75;
   pmelchior/spender `model.py`):
     x/norm -> [conv1d k0 -> instnorm -> PReLU -> dropout -> maxpool q0]
            -> [conv1d k1 -> instnorm -> PReLU -> dropout -> maxpool q1]
            -> [conv1d k2 -> instnorm -> PReLU -> dropout]
            -> split channels: h = first F2/2, a = last F2/2
            -> f_c = sum_l h_{c,l} softmax_l(a_{c,l})     (attention over wavelength)
            -> [f, aux] -> Linear+PReLU+dropout (x n_hidden) -> Linear -> dropout -> s
   Convs: zero padding k/2, stride 1, bias. Pools: stride = size q, padding
   q/2 with -inf (torch MaxPool1d), so the last input bins may be uncovered.
   Instance norm: biased variance, eps 1e-5, no affine (torch default).
   Init as torch: conv/linear weights and biases U(+-1/sqrt(fan_in)), PReLU 0.25.

   Input normalisation and the absolute flux. Spender's loader
   divides each spectrum by a scalar (median flux in a flat window), and the
   instance norm after conv1 makes the network blind to that scale anyway. Here
   every spectrum is divided by norm = mean_l |x_l| before conv1 (inputs become
   O(1), so eps does not swamp them; a zero or non-finite norm is an error).
   Because the scale carries the line luminosity, by default log10(norm),
   standardised with training-set mean/std, is concatenated to the attended
   features as one auxiliary MLP input. `paper_exact = 1` drops it (the exact
   Spender architecture on the normalised spectrum).

   Implementation: the encoder has its own fused forward/backward kernels
   (llm.c style) rather than tape ops (ppd_ad_maxpool1d has no -inf padding,
   and a per-op tape would keep every activation of the batch): conv1
   (one input channel) is a direct loop, conv2/conv3 are im2col +
   ppd_sgemm, instnorm+PReLU+dropout+maxpool are fused per row, and the
   reductions use fixed lane-parallel partial sums. Each thread owns a
   chunk of the batch and runs it G spectra at a time (G = ws.group, up to
   8, so conv3's short rows fill the GEMM tiles and the weights are packed
   once per group) out of one workspace sized at ws creation: memory does
   not grow with the batch, and training allocates nothing per step except
   inside ppd_sgemm. Gradients of the thread chunks are summed in chunk
   order: same seed, build and thread count -> bitwise identical results.
   A spectrum's latent does not depend on the other spectra of its batch
   (columns of a GEMM are independent) except for FMA-contraction
   differences between GEMM edge tiles in builds that allow contraction.
   Costs (docs/networks.md): paper size 0.98 GFLOP forward, ~2.95 GFLOP per training
   spectrum; activation memory ~10 MB per spectrum in flight (x G x threads).

   Example:
       ppd_enc enc; ppd_enc_ws ws; ppd_rng rng; ppd_err err;
       ppd_enc_desc d = {0}; d.n_in = 1000; d.n_latent = 9;
       d.filters[0] = 32; d.filters[1] = 64; d.filters[2] = 128;
       ppd_rng_seed(&rng, 42, 0);
       ppd_enc_create(&enc, &d, &rng, &err);
       ppd_enc_train_desc td = {0}; td.epochs = 30; td.seed = 7;
       ppd_enc_train(&enc, &td, x, theta, n, NULL, &err);   // x (n,1000), theta (n,9)
       ppd_enc_ws_create(&ws, &enc, 1, &err);
       ppd_enc_forward(&enc, &ws, x_obs, 1, s, &err);        // s (1,9): z-scored units
       ppd_enc_ws_destroy(&ws); ppd_enc_destroy(&enc);

   Shapes (llm.c names): N batch, L input bins, F0..F2 filters, K0..K2
   kernels, Q0..Q1 pools, L1 = L + 2(K0/2) - K0 + 1, P1 = (L1 + 2(Q0/2) - Q0)/Q0 + 1,
   L2 = P1 + 2(K1/2) - K1 + 1, P2 = (L2 + 2(Q1/2) - Q1)/Q1 + 1,
   L3 = P2 + 2(K2/2) - K2 + 1; features F2/2 (+1 aux); latent S.
   x (N, L) row-major floats; latent (N, S).

   Defaults (ppd_enc_desc; zero -> default):
     field        default          note
     n_in         (required)       L; the derived L3 must be >= 2 (L >= 56 at default sizes)
     n_latent     (required)       S, one output per parameter
     filters[3]   128, 256, 512    F2 must be even
     kernels[3]   5, 11, 21        conv kernel sizes (bins)
     pools[2]     kernels[0..1]    max-pool size = stride
     n_hidden     3                MLP hidden layers (<= PPD_ENC_MAX_HIDDEN)
     hidden[]     128, 64, 32      then each repeats the previous width
     dropout      0                p, inverted dropout (spender default 0)
     paper_exact  0                1: no log-norm aux input
   ppd_enc_train_desc: epochs 100, batch 128, max_lr 5e-3 (1Cycle, torch
   defaults otherwise), per-epoch scheduler steps (spender's scripts;
   sched_per_batch = 1 for torch's per-batch use), val_frac 0.2, Adam torch
   defaults (eps 1e-8), best-validation weights restored at the end.     */

#define PPD_ENC_MAX_HIDDEN 8


typedef struct ppd_enc_desc {
    int   n_in;              /* L: input bins (required) */
    int   n_latent;          /* S: outputs (required) */
    int   filters[3];        /* F0..F2 */
    int   kernels[3];        /* K0..K2 */
    int   pools[2];          /* Q0..Q1 */
    int   n_hidden;          /* hidden MLP layers */
    int   hidden[PPD_ENC_MAX_HIDDEN];
    float dropout;           /* p in [0, 1) */
    int   paper_exact;       /* 1: no aux input (Spender exactly) */
    ppd_allocator allocator; /* copied; zeroed -> PPD_MALLOC/PPD_FREE */
} ppd_enc_desc;

/* Named pointers into one parameter (or gradient) block; torch state_dict
   order: conv1 w (F0,1,K0), b (F0), prelu a (F0); conv2 (F1,F0,K1) ...;
   then per MLP layer i: w (out_i, in_i), b (out_i), prelu a (out_i) (none
   for the last layer). */
typedef struct ppd_enc_params {
    float *cw[3], *cb[3], *ca[3];
    float *mw[PPD_ENC_MAX_HIDDEN + 1], *mb[PPD_ENC_MAX_HIDDEN + 1], *ma[PPD_ENC_MAX_HIDDEN + 1];
} ppd_enc_params;

typedef struct ppd_enc {
    ppd_enc_desc d;          /* filled */
    int    len[6];           /* L1, P1, L2, P2, L3 and the MLP input width */
    int    n_layers;         /* MLP linear layers = n_hidden + 1 */
    int    width[PPD_ENC_MAX_HIDDEN + 2]; /* MLP widths: in, hidden..., S */
    size_t n_params;
    float *params;           /* (n_params) */
    float *grads;            /* (n_params), same layout */
    ppd_enc_params p, g;     /* named pointers into params / grads */
    /* Standardisation learned from the training split (identity before). */
    float  aux_mean, aux_std;     /* of log10(norm) */
    float *theta_mean, *theta_std;/* (S) */
    ppd_err err;
} ppd_enc;

/* Fill defaults into a copy of *in (validates too). */
PPD_API ppd_status ppd_enc_desc_defaults(const ppd_enc_desc *in, ppd_enc_desc *out, ppd_err *err);
/* Validate, allocate, initialise weights from rng (torch defaults; rng
   NULL leaves them zero, for loading). Errors: PPD_ERR_INVALID_ARG naming the field, PPD_ERR_OUT_OF_MEMORY. */
PPD_API ppd_status ppd_enc_create(ppd_enc *enc, const ppd_enc_desc *desc, ppd_rng *rng, ppd_err *err);
PPD_API void       ppd_enc_destroy(ppd_enc *enc);
/* Re-draw all weights (torch init) and reset the standardisation. */
PPD_API ppd_status ppd_enc_init_weights(ppd_enc *enc, ppd_rng *rng, ppd_err *err);
/* Parameter count for a desc without creating (validates). */
PPD_API ppd_status ppd_enc_count_params(const ppd_enc_desc *desc, size_t *n, ppd_err *err);

/* Workspace: one chunk per thread, each with buffers for `group` spectra,
   sized once for the encoder (independent of the batch size); one per
   thread of the caller (the encoder itself is read-only during inference).
   n_threads <= 1: serial. */
struct ppd__enc_chunk;
typedef struct ppd_enc_ws {
    int    n_threads;
    int    train;            /* 1: also holds backward buffers */
    int    group;            /* spectra per GEMM call inside a chunk */
    struct ppd__enc_chunk *chunk;   /* (n_threads) */
    float *gblk;             /* (n_threads - 1) extra gradient blocks (train) */
    size_t n_params;
    int    sig[8];           /* n_in, L1, P1, L2, P2, L3, width[0], dropout>0 of the encoder it was made for */
    ppd_allocator allocator;
    ppd_err err;
} ppd_enc_ws;
/* Inference workspace. */
PPD_API ppd_status ppd_enc_ws_create(ppd_enc_ws *ws, const ppd_enc *enc, int n_threads, ppd_err *err);
/* Workspace that can also run ppd_enc_loss_grad. */
PPD_API ppd_status ppd_enc_ws_create_train(ppd_enc_ws *ws, const ppd_enc *enc, int n_threads, ppd_err *err);
PPD_API void       ppd_enc_ws_destroy(ppd_enc_ws *ws);

/* latent(n,S) = encoder(x(n,L)), in z-scored parameter units. No
   allocation; deterministic; dropout off. Errors: PPD_ERR_INVALID_ARG
   (NULLs, n < 1, ws made for another shape), PPD_ERR_NOT_FINITE (a non-finite
   input, or a zero norm, with the spectrum index). */
PPD_API ppd_status ppd_enc_forward(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, int n,
                                   float *latent, ppd_err *err);
/* As forward, then un-z-score: theta_hat(n,S) = mean + std * latent. */
PPD_API ppd_status ppd_enc_predict(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, int n,
                                   float *theta_hat, ppd_err *err);
/* Training-mode pass: loss = mean over n and S of (latent - zt)^2 with
   zt(n,S) the z-scored targets; writes enc->grads (overwritten, not
   accumulated) and *loss. With dropout > 0, masks come from streams
   (dropout_seed, dropout_stream0 + i) of spectrum i. ws must be a train
   workspace. PPD_ERR_NOT_FINITE if the loss or a gradient is not finite.
   The message goes to err and stays in enc->err. */
PPD_API ppd_status ppd_enc_loss_grad(ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *zt, int n,
                                     uint64_t dropout_seed, uint64_t dropout_stream0, double *loss, ppd_err *err);
/* Mean squared error in z-space (no gradient): the validation loss. */
PPD_API ppd_status ppd_enc_loss(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *theta,
                                int n, double *loss, ppd_err *err);
/* Per-parameter coefficient of determination r2(S) of predictions
   pred(n,S) against truth(n,S): 1 - sum (pred-y)^2 / sum (y-mean y)^2.
   A constant truth column gives r2 = NaN for that column. */
PPD_API ppd_status ppd_enc_r2_score(const float *pred, const float *truth, int n, int S, double *r2, ppd_err *err);
/* Run the encoder on x(n,L) and score against theta(n,S) (parameter units). */
PPD_API ppd_status ppd_enc_r2(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *theta,
                              int n, double *r2, ppd_err *err);

/* Model serialisation (payload for the model file; ppd_io_save_blob adds
   the magic, version, CRC). deserialize creates *enc (it must not hold a
   live encoder): desc, weights and standardisation. */
PPD_API ppd_status ppd_enc_serialize(const ppd_enc *enc, struct ppd_buf *b);
PPD_API ppd_status ppd_enc_deserialize(ppd_enc *enc, struct ppd_rd *rd, const ppd_allocator *a, ppd_err *err);
/* Stand-alone encoder file: ppd_io_save_blob kind "ENCD", version 1 over
   ppd_enc_serialize (atomic write, CRC). load creates *enc; errors as
   ppd_io_load_blob (PPD_ERR_IO, _FORMAT, _VERSION, _CHECKSUM). */
PPD_API ppd_status ppd_enc_save(const ppd_enc *enc, const char *path, ppd_err *err);
PPD_API ppd_status ppd_enc_load(ppd_enc *enc, const char *path, const ppd_allocator *a, ppd_err *err);

/* ---- training ---- */
typedef struct ppd_enc_trainer ppd_enc_trainer;
typedef struct ppd_enc_train_desc {
    int      epochs;             /* 100 */
    int      batch;              /* 128 */
    double   max_lr;             /* 5e-3 (1Cycle peak) */
    int      sched_per_batch;    /* 0: scheduler steps once per epoch (spender's scripts) */
    float    val_frac;           /* 0.2 of the given spectra go to validation */
    uint64_t seed;               /* split, shuffles and dropout (init comes from create's rng) */
    int      n_threads;          /* 1 */
    ppd_adam_desc adam;          /* zero -> torch defaults; lr/beta1 come from 1Cycle */
    int      keep_final;         /* 1: keep last-epoch weights instead of best-validation */
    ppd_logger logger;           /* per-epoch progress: train/val loss, lr */
    /* Called after every epoch (e.g. to write a checkpoint with
       ppd_enc_trainer_serialize); nonzero return stops training cleanly. */
    int    (*on_epoch)(void *user, const ppd_enc_trainer *tr);
    void    *user;
} ppd_enc_train_desc;

/* Split of n spectra: a permutation idx(n) from stream (seed, 1); the first
   n_train = n - round(val_frac n) are training, the rest validation. */
PPD_API ppd_status ppd_enc_split(int n, float val_frac, uint64_t seed, int *idx, int *n_train, ppd_err *err);

struct ppd_enc_trainer {
    ppd_enc *enc;                /* borrowed */
    ppd_enc_train_desc d;        /* filled */
    const float *x, *theta;      /* borrowed: x(n,L), theta(n,S) */
    int    n, n_train, n_val;
    int   *idx;                  /* (n) split permutation: train then validation */
    int   *order;                /* (n_train) this epoch's shuffle of the training part */
    float *xb, *zb;              /* (batch, L), (batch, S) gathered batch, z-scored targets */
    ppd_enc_ws ws;               /* train workspace */
    ppd_adam adam;
    float *m, *v;                /* (n_params) Adam moments */
    float *best;                 /* (n_params) best-validation weights */
    double best_val;
    int    best_epoch;           /* -1 before any epoch */
    ppd_onecycle_desc sched;
    long   sched_step;           /* scheduler steps taken */
    long   step;                 /* optimiser steps taken */
    int    epoch;                /* completed epochs */
    ppd_rng rng;                 /* shuffles */
    double *train_loss, *val_loss;  /* (epochs) history: mean batch loss over the epoch (weights
                                   moving, dropout on) and the validation MSE at its end, z units */
    int    stopped;              /* 1 after NaN/Inf or an on_epoch stop */
    ppd_err err;
};

/* Validate data (finite, nonzero norms, non-constant targets), split,
   compute the standardisation (from the training part) into *enc, allocate.
   x and theta are borrowed for the trainer's lifetime. */
PPD_API ppd_status ppd_enc_trainer_create(ppd_enc_trainer *tr, ppd_enc *enc, const ppd_enc_train_desc *desc,
                                          const float *x, const float *theta, int n, ppd_err *err);
/* One epoch: shuffle, Adam steps over the training part, validation loss,
   best-weights bookkeeping, progress report, on_epoch. A non-finite loss or
   gradient stops with PPD_ERR_NOT_FINITE naming epoch and step; the weights
   are left at the last finite step. The message goes to err and stays in
   tr->err. */
PPD_API ppd_status ppd_enc_trainer_epoch(ppd_enc_trainer *tr, ppd_err *err);
/* Epochs until d.epochs are done or training stopped (on_epoch, NaN): the
   one training loop (ppd_enc_train and ppd_sbi_train_encoder use it). On
   failure the trainer's message is copied into err. */
PPD_API ppd_status ppd_enc_trainer_run(ppd_enc_trainer *tr, ppd_err *err);
/* Restore the best-validation weights (unless keep_final). */
PPD_API ppd_status ppd_enc_trainer_finish(ppd_enc_trainer *tr, ppd_err *err);
PPD_API void       ppd_enc_trainer_destroy(ppd_enc_trainer *tr);
/* Full training state for checkpoints: the encoder, Adam m/v/t, RNG,
   epoch, schedule step, best weights, loss history, split. deserialize
   needs a trainer created with the same desc and data (checked) and makes
   the continuation bitwise identical to an uninterrupted run. */
PPD_API ppd_status ppd_enc_trainer_serialize(const ppd_enc_trainer *tr, struct ppd_buf *b);
PPD_API ppd_status ppd_enc_trainer_deserialize(ppd_enc_trainer *tr, struct ppd_rd *rd);

typedef struct ppd_enc_train_result {
    int    epochs_run, best_epoch;
    double best_val, final_train, final_val;
} ppd_enc_train_result;
/* create + epochs + finish + destroy; result may be NULL. x(n,L), theta(n,S)
   are the spectra the encoder may see (the caller keeps its test split out).
   On PPD_ERR_NOT_FINITE (message names epoch, batch and step) training
   stops and the best-validation weights so far are restored (the last
   finite ones if no epoch completed); NaN never reaches the weights. */
PPD_API ppd_status ppd_enc_train(ppd_enc *enc, const ppd_enc_train_desc *desc, const float *x,
                                 const float *theta, int n, ppd_enc_train_result *result, ppd_err *err);

/* =========================================================================
   >>flow  conditional masked autoregressive flow (MAF of MADE blocks)
   =========================================================================
   q(theta | c): a density over D parameters given a C-dim context (the
   encoded spectrum, or x itself). Refs: Papamakarios, Pavlakou & Murray 2017
   (MAF); Germain, Gregor, Murray & Larochelle 2015 (MADE); the sbi
   `posterior_nn("maf")` / nflows layout (Greenberg et al. 2019, Tejero-Cantero
   et al. 2020) that the paper used.

   Data -> noise, per MADE block t = 1..T (sbi build_maf):
     u  = (T(theta) - m_y) / s_y                 prior transform T (below), z-scored
     g  = tanh(Wc c + bc)                        context through its own layer
     h0 = tanh(M0(W0) u + b0 + g)                masked input layer
     hl = tanh(Ml(Wl) h(l-1) + bl), l = 1..L     masked hidden layers
     (a_i, t_i) = Mf(Wf) hL + bf                 2 outputs per feature
     z_i = (softplus(a_i) + 1e-3) u_i + t_i,  then a fixed random permutation
   log q = log N(z; 0, I) + sum log scale - sum_j log s_y,j + log|T'(theta)|.
   Context c is z-scored by its own statistics (not part of the density).

   First-feature fix (default): nflows' hidden degrees are 1..D-1, so feature
   1 of each block gets a context-free affine map (nflows PR #85). Here hidden
   degrees are 0..D-1 ((k mod D)); degree-0 units see only the context, and
   feature 1's scale/shift depend on it. `paper_exact = 1` restores the
   nflows degrees (k mod max(1,D-1)) + min(1,D-1). Hidden units are stored
   sorted by degree (a relabelling): every mask row is then a prefix, which
   the kernels exploit (masked weights are stored as exact zeros, get zero
   gradient and stay zero under Adam).

   Sampling inverts each block degree by degree: the outputs of
   feature i need only units of degree < i, so each hidden unit is computed
   once: one masked pass per block instead of D full passes.

   Layout: all weights in one float block `params` (grads, Adam m/v alike),
   per block [Wc (H,C) | bc (H) | W0 (H,D) | b0 (H) | Wl (H,H) x L | bl (H) x L
   | Wf (2D,H) | bf (2D)]; Wf rows 0..D-1 are the raw scales, D..2D-1 shifts.
   Weight init as torch nn.Linear: U(-1/sqrt(fan_in), +1/sqrt(fan_in)).

   Example (10 lines):
     ppd_flow f; ppd_flow_desc fd; ppd_flow_train_desc td; ppd_rng r; ppd_err err;
     float ctx_o[9], smp[1000 * 9], lp[1000];
     memset(&fd, 0, sizeof fd); fd.d = 9; fd.c = 9; fd.seed = 1;   // 3 x (80, 80, 80)
     ppd_flow_create(&f, &fd, &err);
     memset(&td, 0, sizeof td);                                   // sbi's recipe
     ppd_flow_fit(&f, &td, n, theta, ctx, NULL, &err);            // theta (n,9), ctx (n,9)
     ppd_rng_seed(&r, 7, 0);
     ppd_flow_sample(&f, ctx_o, 1000, &r, NULL, smp, lp, NULL, 1, &err);
     ppd_flow_log_prob1(&f, 1000, smp, ctx_o, lp, 1, &err);       // log q(theta | ctx_o)
     ppd_flow_destroy(&f);

   Shapes: theta (n, d) row-major, contexts (n, c) (or one (c) for the
   *1 / sample variants), log-probs (n), natural log, theta's own units.

   Defaults (zero fields)               ppd_flow_desc
     field         default  note
     n_transforms  3        MADE blocks (paper)
     n_hidden      80       units per hidden layer (paper)
     n_layers      2        H->H layers after the input layer: 3 tanh layers in
                            all, as sbi/nflows num_blocks = 2 (bench finding 8)
     paper_exact   0        1: nflows degrees (feature 1 context-free)
     seed          0        weights (torch nn.Linear init) and permutations
   Defaults                             ppd_flow_train_desc
     lr 5e-4   batch 128   val_frac 0.1   patience 20   max_epochs 100000
     clip 5 (global norm, torch clip_grad_norm_; < 0: off)   n_threads 1
     Adam betas 0.9/0.999, eps 1e-8 (torch)   lr_cosine 0 (constant lr, sbi)
   Validation: the whole validation split, deterministically, every epoch
   (sbi samples it with drop_last); best weights restored at the end.
   Speed (build/bench_flow, paper flow, batch 128, 2-core AMD EPYC; docs/networks.md): training
   ~110k samples per CPU-second at 1 thread (torch 1.13 tuned: ~43k);
   sampling by degree-wise inversion ~15x torch's D-pass inversion.
   batch 128: between sbi <= 0.22's 50 and >= 0.23's 200; the bench size.   */

/* Prior support transform (Papamakarios et al. 2019 "Sequential neural
   likelihood" §4 and sbi's `process_prior`/`biject_to`, which map bounded
   priors to R before the flow): each parameter j has a family
   (ppd_prior_kind) and the flow models y_j = T_j(theta_j) in R:
     box      [lo, hi]       y = logit((theta - lo) / (hi - lo))
     logbox   [lo, hi], lo>0 y = logit((ln theta - ln lo) / (ln hi - ln lo))
     positive theta > 0      y = ln theta
     gaussian / unbounded    y = theta
   z-scoring then acts on y; log q(theta) = log q_y(y) + sum_j log|dy_j/dtheta_j|
   is an exact density on the support (zero, log q = -inf, outside it), and
   samples are mapped back by T^-1, so no mass leaks past a box and no
   rejection is needed; a posterior piled against an edge is a smooth tail in
   y. The unit fraction p of a box is clamped to [1e-7, 1 - 1e-7] (|y| <= 16.1)
   so a theta exactly on an edge stays finite.                             */


typedef enum ppd_prior_kind {
    PPD_PRIOR_UNBOUNDED = 0,   /* identity (the zero default) */
    PPD_PRIOR_BOX = 1,         /* uniform on [lo, hi]: logit of the box */
    PPD_PRIOR_LOGBOX = 2,      /* log-uniform on [lo, hi], 0 < lo: logit of the log box */
    PPD_PRIOR_POSITIVE = 3,    /* (0, inf): log */
    PPD_PRIOR_GAUSSIAN = 4     /* unbounded, declared Gaussian: identity */
} ppd_prior_kind;
#define PPD_PRIOR_NKIND 5
/* "unbounded", "box", "logbox", "positive", "gaussian" (NULL if out of range) */
PPD_API const char *ppd_prior_kind_name(int kind);

typedef struct ppd_flow_desc {
    int d;                 /* parameter dimension D >= 1 (required) */
    int c;                 /* context dimension C >= 0 */
    int n_transforms;      /* MADE blocks T; 0 -> 3 */
    int n_hidden;          /* units per hidden layer H; 0 -> 80 */
    int n_layers;          /* H->H hidden layers per MADE L; 0 -> 2; -1 -> none */
    int paper_exact;       /* 1: nflows degrees (feature 1 context-free) */
    uint64_t seed;         /* weights and permutations */
    const int *prior_kind; /* (d) ppd_prior_kind per parameter; NULL: all unbounded */
    const double *prior_lo, *prior_hi; /* (d) box/logbox bounds (others ignore them) */
    ppd_allocator allocator;
} ppd_flow_desc;

struct ppd__team;
typedef struct ppd_flow {
    int d, c, nt, h, nl, paper_exact;
    size_t n_params, block_size;     /* floats in all blocks, in one block */
    float *params, *grads;           /* (n_params) each */
    float *theta_mean, *theta_std;   /* (d) z-score statistics */
    float *ctx_mean, *ctx_std;       /* (c) */
    int   *perm;                     /* (nt, d): block output k = z[perm[k]] */
    int   *deg;                      /* (h) hidden degrees, nondecreasing */
    int   *len_in, *len_h, *len_out; /* mask prefix lengths: (h), (h), (2d) */
    int   *grp;                      /* (d + 2): units of degree g are [grp[g], grp[g+1]) */
    int   *pk;                       /* (d) ppd_prior_kind of each parameter */
    double *plo, *phi;               /* (d) prior bounds (box / logbox) */
    int   has_tf;                    /* any parameter not unbounded */
    size_t off_wc, off_bc, off_w0, off_b0, off_wh, off_bh, off_wf, off_bf;
    ppd_allocator allocator;
    struct ppd__team *team;          /* private, (2): measured speed of 1 vs n threads in
                                        log_prob / sampling (never changes a result) */
} ppd_flow;

/* Prior support for rejection (any part may be unset). Box: lo[j] <= theta_j
   <= hi[j] (NULL: unbounded); callback returns nonzero for inside.
   max_draws: total proposal budget (0 -> 1000 n + 100000); if the budget is
   spent before n samples are accepted -> PPD_ERR_OUT_OF_PRIOR. */
typedef struct ppd_flow_support {
    const double *lo, *hi;
    int (*inside)(void *user, const float *theta, int d);
    void *user;
    long max_draws;
} ppd_flow_support;

typedef struct ppd_flow_sample_info {
    long drawn, accepted;
    double acceptance;               /* accepted / drawn */
} ppd_flow_sample_info;

PPD_API ppd_status ppd_flow_create(ppd_flow *f, const ppd_flow_desc *desc, ppd_err *err);
PPD_API void       ppd_flow_destroy(ppd_flow *f);
/* Sets the z-score statistics from n rows (unbiased std, floors 1e-14 theta
   and 1e-7 context as sbi). ctx may be NULL when c == 0. Non-finite rows are
   skipped. */
PPD_API ppd_status ppd_flow_set_zscore(ppd_flow *f, int n, const float *theta, const float *ctx, ppd_err *err);
/* log q(theta_i | ctx_i) for n rows; theta (n,d), ctx (n,c), lp (n).
   Chunks of 256 rows are spread over up to n_threads: 1 or n, whichever ran
   faster in this flow's recent calls (results do not depend on it). */
PPD_API ppd_status ppd_flow_log_prob(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                     float *lp, int n_threads, ppd_err *err);
/* log q(theta_i | ctx) for n rows sharing one context ctx (c). */
PPD_API ppd_status ppd_flow_log_prob1(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                      float *lp, int n_threads, ppd_err *err);
/* Data -> noise: z (n,d) and log|det dz/dtheta| (n) (standardiser included). */
PPD_API ppd_status ppd_flow_forward(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                    float *z, float *logdet, ppd_err *err);
/* Noise -> data, degree-wise: theta (n,d), logdet = log|det dtheta/dz| (n, may be NULL). */
PPD_API ppd_status ppd_flow_inverse(const ppd_flow *f, int n, const float *z, const float *ctx,
                                    float *theta, float *logdet, ppd_err *err);
/* n samples of q(. | ctx) for one context (c floats), rejecting outside
   `sup` (NULL: no support). out (n,d); lp (n) log q of each sample (may be
   NULL; not renormalised for truncation); info may be NULL. */
PPD_API ppd_status ppd_flow_sample(const ppd_flow *f, const float *ctx, int n, ppd_rng *rng,
                                   const ppd_flow_support *sup, float *out, float *lp,
                                   ppd_flow_sample_info *info, int n_threads, ppd_err *err);
/* log q and its gradient d log q / d theta (n,d) for n rows with one context
   (the flow's own fused backward pass; used by the MAP refinement). */
PPD_API ppd_status ppd_flow_grad_theta(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                       float *lp, float *dlp, ppd_err *err);
/* Mean negative log-likelihood over n rows (per-row contexts) and its
   gradient, written (not accumulated) to f->grads. */
PPD_API ppd_status ppd_flow_loss_grad(ppd_flow *f, int n, const float *theta, const float *ctx,
                                      float *loss, int n_threads, ppd_err *err);
/* As ppd_flow_loss_grad, and dctx (n,c) gets d loss / d ctx_i (raw context
   units, through the z-score): the gradient an embedding net trained
   jointly with the flow back-propagates (>>emb). Needs c >= 1. */
PPD_API ppd_status ppd_flow_loss_grad_ctx(ppd_flow *f, int n, const float *theta, const float *ctx,
                                          float *loss, float *dctx, int n_threads, ppd_err *err);
/* Versioned binary image of the whole flow (config, stats, perms, weights). */
PPD_API ppd_status ppd_flow_serialize(const ppd_flow *f, struct ppd_buf *b);
PPD_API ppd_status ppd_flow_deserialize(ppd_flow *f, struct ppd_rd *r, const ppd_allocator *a, ppd_err *err);
/* The support of a declared prior for d parameters, checked against the data:
   kind (d) NULL -> box for all if lo/hi are given, else unbounded for all.
   Writes kind_out (d) and the support [lo_out, hi_out] (d; +-inf where
   unbounded, 0 below a positive one). Every finite row of theta (n,d) must
   lie in it: else PPD_ERR_OUT_OF_PRIOR naming the row and parameter (a box
   narrower than the simulations is a mistake, never silently accepted). */
PPD_API ppd_status ppd_prior_resolve(int d, const int *kind, const double *lo, const double *hi, int n,
                                     const float *theta, int *kind_out, double *lo_out, double *hi_out, ppd_err *err);
/* Nonzero if theta (d) lies in the support of the flow's prior transform
   (box: lo <= theta <= hi; positive: > 0; finite). */
PPD_API int        ppd_flow_in_support(const ppd_flow *f, const float *theta);
/* y = T(theta) for n rows (n,d) and, if ljac is non-NULL, sum_j log|dy_j/dtheta_j|
   per row; rows outside the support -> PPD_ERR_OUT_OF_PRIOR naming the row. */
PPD_API ppd_status ppd_flow_to_unconstrained(const ppd_flow *f, int n, const float *theta, float *y,
                                             float *ljac, ppd_err *err);
/* Nonzero (unmasked) weights of one block's input / hidden / output layers,
   for mask checks: paper_exact at D = 9, H = 80 gives 360 / 3600 / 720. */
PPD_API void       ppd_flow_mask_counts(const ppd_flow *f, long *n_in, long *n_hidden, long *n_out);

/* --- training: maximum likelihood, Adam, early stopping (sbi train()) --- */
typedef struct ppd_flow_trainer ppd_flow_trainer;
typedef struct ppd_flow_train_desc {
    float lr;              /* 0 -> 5e-4 */
    int   batch;           /* 0 -> 128 (drop_last; one batch if fewer rows) */
    float val_frac;        /* 0 -> 0.1; rows are split once by `seed` */
    int   patience;        /* epochs without val improvement; 0 -> 20 */
    int   max_epochs;      /* 0 -> 100000 */
    float clip;            /* global grad-norm clip; 0 -> 5, < 0 off */
    int   n_threads;       /* 0 -> 1; the batch is split in fixed chunks */
    uint64_t seed;         /* split + shuffles */
    int   keep_zscore;     /* 1: do not recompute f's z-score stats from the train split */
    int   lr_cosine;       /* 1: lr follows a cosine from lr to lr/100 over max_epochs
                              (not in sbi; sharpens the end of a capped run) */
    ppd_logger logger;     /* progress per epoch: "flow" done/max_epochs */
    /* Called after every epoch (e.g. to write a checkpoint with
       ppd_flow_trainer_save); nonzero return stops training cleanly
       (tr->stopped = 1). The same hook as ppd_enc_train_desc's. */
    int  (*on_epoch)(void *user, const ppd_flow_trainer *tr);
    void  *user;
} ppd_flow_train_desc;

/* The whole trainer state: serialise it (ppd_flow_trainer_save) after any
   epoch and load it into a trainer initialised on the same data to resume
   bit-for-bit. Data pointers are borrowed. */
struct ppd_flow_trainer {
    ppd_flow_train_desc d; /* filled */
    ppd_flow *flow;
    const float *theta, *ctx;
    int n, n_train, n_val;
    int *idx;              /* (n): first n_train train rows (shuffled each epoch), then val */
    float *m, *v;          /* Adam moments (n_params) */
    ppd_adam adam;         /* the optimiser over m, v (adam.t: steps taken) */
    float *best;           /* best weights (n_params) */
    double best_val;       /* best mean validation log q */
    int best_epoch, epoch, bad_epochs, done;
    int stopped;           /* 1 after on_epoch asked to stop */
    double last_train, last_val; /* mean train / val log q of the last epoch */
    ppd_rng rng;
    float *bth, *bcx;      /* batch gather buffers */
    float *vth, *vcx;      /* validation rows, gathered once */
    void  *ws;             /* private per-thread workspace */
};

/* Split n rows, set z-scores from the train split (unless keep_zscore). */
PPD_API ppd_status ppd_flow_trainer_create(ppd_flow_trainer *tr, ppd_flow *f, const ppd_flow_train_desc *desc,
                                         int n, const float *theta, const float *ctx, ppd_err *err);
/* One epoch + validation + early-stopping bookkeeping; sets tr->done when
   patience runs out or max_epochs is reached. Non-finite loss/grad ->
   PPD_ERR_NOT_FINITE naming epoch and step (weights left at the last good step). */
PPD_API ppd_status ppd_flow_trainer_epoch(ppd_flow_trainer *tr, ppd_err *err);
/* Epochs until done or stopped by on_epoch: the one training loop
   (ppd_flow_fit and ppd_sbi_train_flow use it). Errors as for _epoch. */
PPD_API ppd_status ppd_flow_trainer_run(ppd_flow_trainer *tr, ppd_err *err);
/* Copy the best weights into the flow. */
PPD_API void       ppd_flow_trainer_restore_best(ppd_flow_trainer *tr);
PPD_API ppd_status ppd_flow_trainer_save(const ppd_flow_trainer *tr, struct ppd_buf *b);
PPD_API ppd_status ppd_flow_trainer_load(ppd_flow_trainer *tr, struct ppd_rd *r, ppd_err *err);
PPD_API void       ppd_flow_trainer_destroy(ppd_flow_trainer *tr);
/* init + run + restore_best. */
PPD_API ppd_status ppd_flow_fit(ppd_flow *f, const ppd_flow_train_desc *desc, int n, const float *theta,
                                const float *ctx, ppd_flow_trainer *state_out, ppd_err *err);

/* =========================================================================
   >>emb  embedding networks for the user's own x, trained with the flow
   =========================================================================
   For data that are neither a spectrum for the encoder nor short enough to
   be the flow's context as they are: a small network e(x) whose output is
   the flow's context, q(theta | e(x)), trained jointly with the flow by
   maximum likelihood, as the sbi package's `embedding_net` (Tejero-Cantero
   et al. 2020). The flow's gradient with respect to its context
   (ppd_flow_loss_grad_ctx) is the seed of a backward pass on the >>ad tape
   through e, so one Adam step moves both networks on the same loss.

     MLP  x(N,L) -> [Linear w_l -> ELU] x n_layers -> Linear n_out
     CNN  x(N,1,L) -> [conv1d w_l channels, kernel k, zero pad k/2 -> ELU ->
          max-pool 2] x n_layers -> flatten -> Linear n_out
   x is standardised first with training-split statistics stored in the
   net: per feature for the MLP, one mean/sd over all bins for the CNN (the
   bins share a grid). The flow then takes e(x) as it is (its context
   z-score is the identity): the last linear layer sets the scale. ELU, not
   ReLU: no dead units in a small net, and a continuous derivative, so finite
   differences check the gradients. Init as torch: U(+-1/sqrt(fan_in)).
   Parameters are one float block (W then b per layer, nn.Linear/Conv1d
   layouts) with a mirror gradient block.

   Spec strings (CLI --embed): "mlp:64,64" = two hidden layers of 64,
   "cnn:8,16" = two conv layers of 8 and 16 channels; ":OUT" appended sets
   the output (context) size ("mlp:64,64:6"). Defaults (zero fields): n_out
   2 D (set by >>sbi; required here), kernel 5 (desc only), at most
   PPD_EMB_MAX_LAYERS layers of width 1..4096.

   Training (ppd_emb_flow_fit) follows ppd_flow_trainer on the same
   ppd_flow_train_desc (lr, batch, val_frac, patience, max_epochs, clip over
   both nets' gradients together, seed, n_threads, lr_cosine, logger; not
   on_epoch / keep_zscore): the same seeded split, shuffles and early stopping
   on validation log q, best weights of both nets restored. Same seed and
   thread count -> the same bits. >>sbi's checkpoint / resume cover it (the
   whole state after every epoch; a resumed run ends with the same bits).

   Example (theta (n,2), x (n,50)):
     ppd_emb e; ppd_emb_desc ed; ppd_flow f; ppd_flow_desc fd; ppd_flow_train_desc td; ppd_rng r;
     ppd_emb_parse("mlp:64,64:4", &ed, &err); ed.n_in = 50;
     ppd_rng_seed(&r, 1, 0); ppd_emb_create(&e, &ed, &r, &err);
     memset(&fd, 0, sizeof fd); fd.d = 2; fd.c = e.d.n_out; ppd_flow_create(&f, &fd, &err);
     memset(&td, 0, sizeof td);
     ppd_emb_flow_fit(&e, &f, &td, n, theta, x, NULL, &err);
     ppd_emb_forward(&e, 1, x_obs, ctx, 1, &err);            // then ppd_flow_sample(&f, ctx, ...)
   >>sbi does all of this for ppd_sbi_desc.embed.                         */

#define PPD_EMB_MAX_LAYERS 8

typedef enum ppd_emb_kind { PPD_EMB_NONE = 0, PPD_EMB_MLP = 1, PPD_EMB_CNN = 2 } ppd_emb_kind;

typedef struct ppd_emb_desc {
    int kind;                        /* ppd_emb_kind; PPD_EMB_NONE = no embedding net */
    int n_in;                        /* L, the length of x (required) */
    int n_out;                       /* context size (required here; >>sbi: 0 -> 2 D) */
    int n_layers;                    /* hidden (MLP) or conv (CNN) layers, 1..PPD_EMB_MAX_LAYERS */
    int width[PPD_EMB_MAX_LAYERS];   /* their widths (MLP units / CNN channels) */
    int kernel;                      /* CNN kernel size; 0 -> 5 */
    ppd_allocator allocator;
} ppd_emb_desc;

typedef struct ppd_emb {
    ppd_emb_desc d;                  /* filled */
    int len[PPD_EMB_MAX_LAYERS + 1]; /* CNN: the length after each conv block (len[0] = L) */
    size_t n_params;
    float *params, *grads;           /* (n_params) each */
    float *x_mean, *x_std;           /* (n_in) input standardisation (identity before set) */
} ppd_emb;

/* Parse a spec ("mlp:64,64", "cnn:8,16:6"; see above) into
   desc (zeroed first; n_in left 0). Bad spec -> PPD_ERR_INVALID_ARG saying why. */
PPD_API ppd_status ppd_emb_parse(const char *spec, ppd_emb_desc *desc, ppd_err *err);
/* Allocate and initialise the weights from rng (NULL: zero weights). */
PPD_API ppd_status ppd_emb_create(ppd_emb *e, const ppd_emb_desc *desc, ppd_rng *rng, ppd_err *err);
PPD_API void       ppd_emb_destroy(ppd_emb *e);
/* Input standardisation from n rows of x (n, n_in); unbiased sd, a constant
   feature gets sd 1. Non-finite values -> PPD_ERR_NOT_FINITE. */
PPD_API ppd_status ppd_emb_set_zscore(ppd_emb *e, int n, const float *x, ppd_err *err);
/* e(x) on the tape for n rows x (n, n_in) -> *out (n, n_out). The weights
   are leaves over e->params with gradients into e->grads (need_grad = 1 and
   a recording tape; zero e->grads before), or constants (need_grad = 0). */
PPD_API ppd_status ppd_emb_forward_tape(const ppd_emb *e, ppd_ad_tape *t, int n, const float *x, int need_grad,
                                        ppd_tensor **out);
/* Inference: e(x) for n rows -> out (n, n_out), 256 rows at a time on a
   private tape with n_threads GEMM threads (0 -> 1; same values for any). */
PPD_API ppd_status ppd_emb_forward(const ppd_emb *e, int n, const float *x, float *out, int n_threads, ppd_err *err);
/* Mean negative log-likelihood of f over (theta_i, e(x_i)), i < n, and its
   gradients: f->grads and e->grads written (not accumulated). t: a tape
   the caller made (reset here; NULL: a private one). */
PPD_API ppd_status ppd_emb_flow_loss_grad(ppd_emb *e, ppd_flow *f, ppd_ad_tape *t, int n, const float *theta,
                                          const float *x, float *loss, int n_threads, ppd_err *err);

typedef struct ppd_emb_fit_report {
    int epochs, best_epoch;
    double best_val;                 /* best mean validation log q */
    double last_train;               /* mean training log q of the last epoch */
} ppd_emb_fit_report;
/* Joint maximum-likelihood training of e and f on n rows theta (n, f->d),
   x (n, e->d.n_in); f->c must equal e->d.n_out. Sets both standardisations
   from the training split, trains, restores the best weights. rep may be
   NULL. Errors: INVALID_ARG / SHAPE for mismatched nets, NOT_FINITE for a
   non-finite row or a diverging loss (naming epoch and step), OUT_OF_PRIOR
   for theta outside the flow's prior support. */
PPD_API ppd_status ppd_emb_flow_fit(ppd_emb *e, ppd_flow *f, const ppd_flow_train_desc *desc, int n,
                                    const float *theta, const float *x, ppd_emb_fit_report *rep, ppd_err *err);
/* Versioned binary image (config, standardisation, weights). */
PPD_API ppd_status ppd_emb_serialize(const ppd_emb *e, struct ppd_buf *b);
PPD_API ppd_status ppd_emb_deserialize(ppd_emb *e, struct ppd_rd *r, const ppd_allocator *a, ppd_err *err);

/* =========================================================================
   >>sbi  the pipeline: dataset -> encoder -> flow -> posterior, MAP
   =========================================================================
   Neural posterior estimation in one round (Greenberg, Nonnenmacher & Macke
   2019; Papamakarios & Murray 2016; the `sbi` package, Tejero-Cantero et al.
   2020), as the paper ran it: simulations (theta, x) -> a Spender encoder
   s = E(x) trained by regression (>>enc) -> a conditional MAF q(theta | s)
   trained by maximum likelihood on the encoder outputs (>>flow) -> one model
   file. Works for any D (parameters) and L (spectrum length) from the data.

   Training is four steps, each a public function usable alone, which
   ppd_sbi_train runs in order:
     1. ppd_sbi_split: rows with NaN/Inf dropped (counted); a seeded
        permutation holds out test_frac (15%) as the test/SBC set (indices
        saved in the model); the rest come back as the training rows.
     2. ppd_sbi_train_encoder: the encoder on the training rows, with its own
        80/20 split (>>enc).
     3. ppd_sbi_context: the flow's contexts, one encoder pass.
     4. ppd_sbi_train_flow: the flow on (theta, context) with its own 90/10
        split (>>flow).
   Overfitting: the encoder's train and validation losses are compared and a
   warning is logged when val > 1.25 train (the context would then be
   sharper on training spectra than on new ones); flow_rows = 1 trains the
   flow only on the encoder's validation rows. no_encoder = 1: the flow's
   context is x itself (low-dimensional x).

   Your own data (embed): for x that is not a spectrum but too long or too
   redundant to be the context as it is (many noisy or uninformative
   values), desc.embed names an MLP or small 1-D CNN e (>>emb, e.g.
   ppd_emb_parse("mlp:64,64", &desc.embed, &err)); the flow is q(theta |
   e(x)), and e and the flow are trained together by maximum likelihood
   (step 4 runs ppd_emb_flow_fit on the rows' x; no encoder, no step 2),
   the sbi package's embedding_net. The net is saved in the model file
   (version 2; files without one stay version 1) and every inference call
   (context, sampling, log_prob, MAP, SBC) runs x through it.

   Prior (declared, never guessed from the data): a family per parameter
   (prior_kind, ppd_prior_kind; NULL -> box for all when lo/hi are given,
   else unbounded) with the box [lo, hi]; every training theta must lie in
   it (else PPD_ERR_OUT_OF_PRIOR). By default the flow models the parameters
   in the prior's unconstrained space (>>flow prior transform: logit of each
   box), so its samples never leave the box, log q is an exact density on
   it, and posteriors piled at an edge are representable -- no rejection.
   prior_transform = -1 trains on raw theta instead (the earlier layout);
   truncate = 1 then rejects samples outside the box (the rejection sampler
   of the sbi package; log_prob -inf outside, not renormalised).
   MAP: the best of n posterior samples by log q (the paper's
   method), optionally refined by projected gradient ascent on log q.
   SBC: ppd_sbi_sbc samples every test case, ranks the truth and feeds the
   >>sbc accumulator, the same rule for the box as the sampler.
   Threads: every inference call takes n_threads (0 -> 1); a model is
   read-only after training and can be shared between threads. The values
   one call returns do not depend on n_threads; the state it leaves the rng
   in does (the sampler draws noise in batches of 256 x n_threads), so a
   sequence of calls on one rng is reproducible at a fixed thread count.

   Example:
     ppd_dataset ds = { n, 9, 4000, theta, x };
     ppd_sbi_desc sd; ppd_sbi_model m; ppd_rng r; float smp[1000 * 9], map[9];
     memset(&sd, 0, sizeof sd); sd.seed = 1;
     sd.enc.filters[0] = 32; sd.enc.filters[1] = 64; sd.enc.filters[2] = 128;
     ppd_sbi_train(&m, &ds, &sd, NULL, &err);
     ppd_sbi_save(&m, "model.ppd", &err);
     ppd_rng_seed(&r, 2, 0);
     ppd_sbi_posterior_sample(&m, x_obs, 1000, &r, smp, NULL, NULL, 2, &err);
     ppd_sbi_map(&m, x_obs, 10000, 0, &r, map, NULL, 2, &err);
     ppd_sbi_destroy(&m);

   Defaults (ppd_sbi_desc, zero fields)
     test_frac 0.15 (< 0: none)   seed 0   n_threads 1 (training)   no_encoder 0
     enc / enc_train: >>enc defaults (n_in = L, n_latent = D set here)
     flow / flow_train: >>flow defaults (d = D, c = D, L or embed.n_out set here)
     prior_kind NULL -> box if lo/hi given, else unbounded   prior_transform 0 -> on
     truncate 0 -> no rejection (1 -> reject outside the box)   flow_rows 0 -> all non-test rows
     ctx_noise 0 -> clean contexts   embed.kind 0 -> no embedding net.     */

typedef struct ppd_dataset {
    int n, d, l;
    const float *theta;    /* (n,d) */
    const float *x;        /* (n,l) */
} ppd_dataset;

#define PPD_SBI_NAME 48

typedef struct ppd_sbi_desc {
    int   no_encoder;            /* 1: flow context = x */
    float test_frac;             /* 0 -> 0.15; < 0 -> no test split */
    uint64_t seed;
    int   n_threads;             /* 0 -> 1 (encoder and flow) */
    int   flow_rows;             /* 0 all non-test rows; 1 encoder-validation rows only */
    float ctx_noise;             /* > 0: add N(0, (ctx_noise * sd_j)^2) once to context column j of the
                                    flow's rows (sd_j over those rows) -- a regulariser against
                                    the flow's over-confidence; 0 off (the default) */
    ppd_enc_desc enc;            /* n_in, n_latent filled from the data */
    ppd_enc_train_desc enc_train;
    ppd_flow_desc flow;          /* d, c filled from the data */
    ppd_flow_train_desc flow_train;
    const char *const *names;    /* (d) optional parameter names */
    const char *const *units;    /* (d) optional units */
    const double *lo, *hi;       /* (d) prior box (box / logbox parameters) */
    const int *prior_kind;       /* (d) ppd_prior_kind; NULL: box if lo/hi given, else unbounded */
    int   prior_transform;       /* 0: flow in the prior's unconstrained space; -1: raw theta */
    int   truncate;              /* 1: reject samples outside the box; 0 / -1: never (default) */
    const float *vgrid;          /* (l) velocity grid (km/s), optional */
    const char *meta;            /* dataset description text (meta.json), optional, stored verbatim */
    ppd_logger logger;
    /* Checkpoint/resume: with `checkpoint` set, the whole training state
       (encoder trainer during stage 0; trained encoder + flow trainer during
       stage 1) is written atomically after every epoch as a "CKPT" blob.
       resume = 1 continues from it (if it exists) bit-for-bit as if never
       interrupted; it must come from the same data and desc. stop_after_epochs
       > 0 stops after that many epochs of this call (encoder + flow) with
       PPD_ERR_MAX_STEPS, leaving the checkpoint (tests; a kill does the same). */
    const char *checkpoint;
    int   resume;
    int   stop_after_epochs;
    /* kind != PPD_EMB_NONE: the flow's context is e(x), an embedding net
       (>>emb) trained jointly with the flow, instead of the encoder (n_in
       set here, n_out 0 -> 2 D; checkpoints as stage 2; no ctx_noise, flow_rows) */
    ppd_emb_desc embed;
} ppd_sbi_desc;

typedef struct ppd_sbi_report {
    int n_rows, n_dropped, n_test, n_used;
    int enc_epochs, enc_best_epoch;
    double enc_train_loss, enc_val_loss;
    int flow_epochs, flow_best_epoch;
    double flow_best_val;        /* mean validation log q */
} ppd_sbi_report;

typedef struct ppd_sbi_model {
    int d, l, c;                 /* parameters, x length, flow context */
    int has_encoder;
    int truncate;
    char (*names)[PPD_SBI_NAME], (*units)[PPD_SBI_NAME];
    double *lo, *hi;             /* (d) prior support (+-inf where unbounded); kinds in flow.pk */
    float *vgrid;                /* (l) or NULL */
    char *meta;                  /* or NULL */
    uint64_t seed;
    int n_test;
    int *test_idx;               /* (n_test) rows of the input dataset held out */
    ppd_enc enc;
    ppd_flow flow;
    ppd_allocator allocator;
    int has_embed;               /* the context is emb(x) (then c = emb.d.n_out) */
    ppd_emb emb;
} ppd_sbi_model;

PPD_API ppd_status ppd_sbi_train(ppd_sbi_model *m, const ppd_dataset *ds, const ppd_sbi_desc *desc,
                                 ppd_sbi_report *rep, ppd_err *err);
PPD_API void       ppd_sbi_destroy(ppd_sbi_model *m);
/* Model file: ppd_io_save_blob kind "MODL" over ppd_sbi_serialize. */
PPD_API ppd_status ppd_sbi_serialize(const ppd_sbi_model *m, ppd_buf *b);
PPD_API ppd_status ppd_sbi_deserialize(ppd_sbi_model *m, ppd_rd *r, const ppd_allocator *a, ppd_err *err);
PPD_API ppd_status ppd_sbi_save(const ppd_sbi_model *m, const char *path, ppd_err *err);
PPD_API ppd_status ppd_sbi_load(ppd_sbi_model *m, const char *path, const ppd_allocator *a, ppd_err *err);
/* The meta.json text (dataset description: grid, normalisation, observation
   model) behind path: a file ending in ".json", a dataset directory holding
   meta.json, or a model file (the meta stored at training). *meta gets a
   NUL-terminated copy (free with ppd_free(NULL, *meta)). Errors: IO (no such
   file, naming it), FORMAT / VERSION / CHECKSUM when path is neither of the
   three, INVALID_ARG for a model that stores no meta.json. */
PPD_API ppd_status ppd_sbi_read_meta(const char *path, char **meta, ppd_err *err);
/* --- training, step by step (ppd_sbi_train = split, train_encoder,
   context, train_flow). Each step takes the same desc; checkpoint/resume
   work per step too. --- */
/* Training rows after the split (owned; free with ppd_sbi_rows_free). */
typedef struct ppd_sbi_rows {
    int n, d, l;
    float *theta;                /* (n,d) */
    float *x;                    /* (n,l) */
    ppd_allocator allocator;
} ppd_sbi_rows;
/* Step 1: initialise m (metadata, prior box, test split; no networks yet)
   and copy the training rows into *train. On failure m and train are
   freed. rep (may be NULL) gets n_rows, n_dropped, n_test, n_used. */
PPD_API ppd_status ppd_sbi_split(ppd_sbi_model *m, const ppd_dataset *ds, const ppd_sbi_desc *desc,
                                 ppd_sbi_rows *train, ppd_sbi_report *rep, ppd_err *err);
PPD_API void       ppd_sbi_rows_free(ppd_sbi_rows *rows);
/* Step 2: create and train m's encoder on the rows (desc.enc, enc_train;
   a user on_epoch hook in enc_train is chained before the checkpoint). */
PPD_API ppd_status ppd_sbi_train_encoder(ppd_sbi_model *m, const ppd_sbi_rows *train, const ppd_sbi_desc *desc,
                                         ppd_sbi_report *rep, ppd_err *err);
/* Step 4: create and train m's flow on the rows' theta and the contexts
   ctx (train->n, m->c) from step 3 (ppd_sbi_context, or x itself). With
   desc.embed set, ctx is ignored: the embedding net and the flow are
   created and trained jointly on the rows' x. */
PPD_API ppd_status ppd_sbi_train_flow(ppd_sbi_model *m, const ppd_sbi_rows *train, const float *ctx,
                                      const ppd_sbi_desc *desc, ppd_sbi_report *rep, ppd_err *err);

/* --- inference: n_threads per call (0 -> 1) --- */
/* Step 3 / flow context for k spectra x (k,l) -> ctx (k,c) (encoder output or x). */
PPD_API ppd_status ppd_sbi_context(const ppd_sbi_model *m, int k, const float *x, float *ctx, int n_threads, ppd_err *err);
/* The encoder's point estimate of theta for k spectra -> theta_hat (k,d),
   in parameter units. PPD_ERR_INVALID_ARG for a model without encoder. */
PPD_API ppd_status ppd_sbi_predict(const ppd_sbi_model *m, int k, const float *x, float *theta_hat, int n_threads, ppd_err *err);
/* n samples of p(theta | x) for one spectrum x (l) -> out (n,d), truncated
   to the support; lp (n, may be NULL) gets log q of each sample as
   ppd_sbi_log_prob computes it (one encoder pass for both). info (may be
   NULL) gets the acceptance rate. */
PPD_API ppd_status ppd_sbi_posterior_sample(const ppd_sbi_model *m, const float *x, int n, ppd_rng *rng,
                                            float *out, float *lp, ppd_flow_sample_info *info, int n_threads, ppd_err *err);
/* log q(theta_i | x) for n rows, -inf outside the support. */
PPD_API ppd_status ppd_sbi_log_prob(const ppd_sbi_model *m, const float *x, int n, const float *theta,
                                    float *lp, int n_threads, ppd_err *err);
/* MAP: best of n_samples (0 -> 10000) posterior samples by log q, then
   `refine` (0: none) projected gradient-ascent steps on log q (Adam, step
   0.01 theta_std), keeping the best point seen. theta (d), lp may be NULL. */
PPD_API ppd_status ppd_sbi_map(const ppd_sbi_model *m, const float *x, int n_samples, int refine,
                               ppd_rng *rng, float *theta, float *lp, int n_threads, ppd_err *err);

/* --- simulation-based calibration of the model over a test set --- */
typedef struct ppd_sbi_sbc_desc {
    int      n_samples;          /* posterior samples per case; 0 -> 1000 */
    int      n_bins;             /* rank-histogram bins; 0 -> >>sbc default (20) */
    uint64_t seed;               /* case i samples from stream (seed, 0x53424300 + i); PIT/TARP jitter */
    int      n_threads;          /* 0 -> 1; cases run in parallel, results do not depend on it */
    int      max_skipped;        /* cases whose rejection budget runs out (PPD_ERR_OUT_OF_PRIOR) are
                                    skipped, up to this many; 0 -> M / 10, < 0 -> none */
    ppd_logger logger;           /* progress "sbc" (cases), one message per skipped case */
} ppd_sbi_sbc_desc;
typedef struct ppd_sbi_sbc_report {
    int    n_cases, n_skipped;   /* cases added to the accumulator / skipped */
    double mean_acceptance;      /* mean over added cases of the in-box acceptance rate */
} ppd_sbi_sbc_report;
struct ppd_sbc;
/* SBC of m on M cases: theta (M,d) true parameters, x (M,l) their spectra.
   Initialises *out (a >>sbc accumulator; TARP box = the model's prior box when finite, else
   per-case standardisation),
   adds every case (samples and log q of samples and truth, the truth's log q
   -inf outside the box as in ppd_sbi_log_prob), finishes it; read the
   summaries from *out, write them with ppd_sbc_write_json, free it with
   ppd_sbc_destroy. On failure *out is freed. */
PPD_API ppd_status ppd_sbi_sbc(const ppd_sbi_model *m, int M, const float *theta, const float *x,
                               const ppd_sbi_sbc_desc *desc, struct ppd_sbc *out, ppd_sbi_sbc_report *rep,
                               ppd_err *err);

/* =========================================================================
   >>seq  sequential inference for one observation: truncated SNPE
   =========================================================================
   Truncated sequential NPE (Deistler, Goncalves & Macke 2022, TSNPE): for
   one observed x_o, round 1 is the amortised NPE of >>sbi on prior draws;
   every later round draws its simulations from the prior truncated to the
   current posterior's highest-probability region and retrains the whole
   pipeline (ppd_sbi_train, from scratch) on ALL simulations so far with the
   ordinary NPE loss. That loss stays valid because every proposal is the
   prior times an indicator that is 1 on the posterior's support: the mixture
   of the rounds' proposals is proportional to the prior there, so the
   optimum of the loss is still p(theta | x_o) (no importance weights, no
   leakage correction as in APT/SNPE-C).

   The truncation region of a round (ppd_seq_region) is the intersection of
     - the (1 - eps) HPR of q(theta | x_o): log q >= the eps-quantile of
       log q over n_samples posterior samples (eps 1e-4 as the paper);
     - the prior's support box (desc.sbi.lo/hi);
     - a whitened box around those samples: theta = mu + L u with mu, L L^T
       their mean and covariance, |u_j| <= (1 + margin) max |u_j| over the
       samples. It removes at most ~1/n_samples of q's mass from the HPR
       and is what makes the box sampler below possible.
   Sampling the truncated prior, per row (each row its own rng stream, so
   results do not depend on threads):
     PPD_SEQ_PRIOR  rejection from the prior: draw from desc.prior, keep
                    when inside the region. Exact; acceptance = the prior
                    mass of the region, tiny when the posterior is narrow.
     PPD_SEQ_BOX    uniform draws in the whitened box, kept when inside the
                    region and then with probability exp(log p - lp_max),
                    lp_max = the largest log prior over the posterior
                    samples (draws above it are kept and counted in
                    bound_exceeded). Needs the prior's density
                    (desc.prior_log_prob). Exact for a flat prior; for a
                    smooth prior on a small region the bound's slack is tiny.
     PPD_SEQ_AUTO   (default) the one with the higher acceptance in a pilot
                    of 4096 candidates each (PRIOR when no density is given).
   A row whose candidate budget runs out is a failed draw; the batch driver
   redraws it (at most 100 times), then fails with NO_SOLUTION.

   Example (the built-in simulator with Gaussian noise folded into sim):
     ppd_seq_desc sq; ppd_sbi_model m; ppd_seq_report rep;
     memset(&sq, 0, sizeof sq);
     sq.sbi = sd;                         (the >>sbi desc of every round, with lo/hi)
     sq.sim = my_noisy_sim; sq.sim_user_per_thread = works; sq.d = 9; sq.l = 1000;
     sq.n_rounds = 3; sq.n_per_round = 1000; sq.seed = 7; sq.n_threads = 2;
     ppd_seq_train(&m, x_obs, &sq, NULL, NULL, &rep, &err);

   Defaults (ppd_seq_desc, zero fields)
     n_rounds 0 -> 3 (< 0 is an error)  n_per_round required (>= 100)  n_first 0 -> n_per_round
     init_theta / init_x NULL -> round 1 simulated from the prior
     eps 0 -> 1e-4   n_samples 0 -> 20000   margin 0 -> 0.25   sampler 0 -> AUTO
     max_candidates 0 -> 1e6 per draw   prior NULL -> the paper prior (d = 9),
     prior_log_prob NULL -> ppd_prior_log_prob with the default prior, else none
     seed 0   n_threads 0 -> 1 (simulation and region sampling; training uses sbi.n_threads). */

/* log prior density of theta[0..d) (-inf or non-OK outside the support) */
typedef ppd_status (*ppd_prior_log_prob_fn)(void *user, const double *theta, int d, double *lp);

typedef enum ppd_seq_sampler { PPD_SEQ_AUTO = 0, PPD_SEQ_PRIOR = 1, PPD_SEQ_BOX = 2 } ppd_seq_sampler;

#define PPD_SEQ_MAX_ROUNDS 32

typedef struct ppd_seq_desc {
    ppd_sbi_desc sbi;                 /* every round's training (networks, prior box lo/hi, seed) */
    ppd_simulator_fn sim;             /* required: theta -> x (noise included) */
    void *sim_user;
    void *const *sim_user_per_thread; /* as ppd_batch_desc */
    int d, l;                         /* theta and x lengths (required) */
    ppd_prior_fn prior;               /* NULL -> ppd_prior_fn_default (d = 9) */
    void *prior_user;
    ppd_prior_log_prob_fn prior_log_prob;   /* the box sampler's density (see the defaults) */
    void *prior_lp_user;
    int n_rounds;
    long n_per_round, n_first;
    const float *init_theta, *init_x; /* (n_first, d), (n_first, l): round 1 given, not simulated */
    double eps;
    int n_samples;                    /* posterior samples per region */
    double margin;
    ppd_seq_sampler sampler;
    long max_candidates;
    uint64_t seed;                    /* row i (over all rounds) simulates from stream (seed, i) */
    int n_threads;
    ppd_logger logger;                /* messages per round, progress "tsnpe" (rounds) and "simulate" */
} ppd_seq_desc;

typedef struct ppd_seq_round {
    long n_new, n_total;              /* simulations drawn this round / trained on */
    int sampler;                      /* ppd_seq_sampler used (0 for round 1: the prior) */
    double threshold;                 /* log q threshold of the region that drew this round */
    double acceptance;                /* accepted / candidates of this round's draws */
    double prior_mass;                /* pilot estimate of the region's prior mass (NaN: not measured) */
    long bound_exceeded;              /* box sampler: draws with log p above lp_max */
    double val_logq;                  /* best validation log q of the round's flow */
} ppd_seq_round;

typedef struct ppd_seq_report {
    int n_rounds;
    long n_total;
    ppd_seq_round round[PPD_SEQ_MAX_ROUNDS];
} ppd_seq_report;

/* TSNPE for one observation x_o (desc.l floats): trains *m (destroy with
   ppd_sbi_destroy). theta_out / x_out (may be NULL) get all simulations
   (n_total = n_first + (n_rounds - 1) n_per_round rows), in row order.
   Errors: INVALID_ARG (rounds, budgets, sizes, missing sim), NOT_FINITE
   (x_o), SHAPE (default prior with d != 9), the >>sbi and batch errors. */
PPD_API ppd_status ppd_seq_train(ppd_sbi_model *m, const float *x_obs, const ppd_seq_desc *desc,
                                 float *theta_out, float *x_out, ppd_seq_report *rep, ppd_err *err);

/* The truncation region of model m at x_o (see above); borrows m, which
   must outlive it. */
typedef struct ppd_seq_region {
    const ppd_sbi_model *m;
    int d;
    float *ctx;                       /* (m->c) context of x_o */
    double thr;                       /* log q threshold */
    double *mu, *L, *half;            /* whitened box: mu (d), L (d x d lower), half-widths (d) */
    double lp_max;                    /* box sampler bound (NaN without a density) */
    double box_log_vol;               /* log volume of the whitened box */
    ppd_allocator allocator;
} ppd_seq_region;
PPD_API ppd_status ppd_seq_region_init(ppd_seq_region *g, const ppd_sbi_model *m, const float *x_obs, double eps,
                                       int n_samples, double margin, ppd_prior_log_prob_fn prior_lp, void *lp_user,
                                       ppd_rng *rng, int n_threads, ppd_err *err);
/* in[i] = 1 iff theta row i lies in the region; lq (may be NULL) gets log q
   for rows inside the support and the whitened box (-inf for the others). */
PPD_API ppd_status ppd_seq_region_contains(const ppd_seq_region *g, int n, const float *theta, int *in, float *lq,
                                           int n_threads, ppd_err *err);
PPD_API void       ppd_seq_region_destroy(ppd_seq_region *g);

/* =========================================================================
   >>sbc  calibration: SBC ranks, uniformity tests, expected coverage, TARP
   =========================================================================
   Works on arrays of posterior samples only (no flow needed): feed one test
   case at a time -- the true theta* (D), N posterior samples (N, D) drawn for
   that case's data and, optionally, log q of the truth and of each sample --
   then finish and read the summaries or write them as JSON.

   Refs: Talts et al. 2018 (SBC, arXiv:1804.06788); sbi's run_sbc/check_sbc;
   Lemos et al. 2023 (TARP, arXiv:2302.03026).

   What is computed (M cases, D parameters, N samples per case):
   * rank r_ij = #{n : theta^(n)_j < theta*_ij} in 0..N (strict "<", as sbi);
     histogram with B bins (bin = r*B/(N+1); exact expected count per bin when
     B does not divide N+1) and a chi-square test, dof B-1;
   * randomised PIT u_ij = (r_ij + U(0,1))/(N+1), exactly U(0,1) under
     calibration: KS test (asymptotic Kolmogorov p-value with Stephens'
     small-sample factor), bias = mean u - 1/2, dispersion 12 var(u) (> 1 is a
     U-shape = over-confident, < 1 a hump = under-confident);
   * marginal coverage: theta*_j lies in the central alpha interval of the
     samples iff |2 r/N - 1| <= alpha, so ECP_j(alpha) comes from the ranks;
   * joint HPD coverage (needs log q): f_i = #{n : log q_n < log q*}/N; theta*
     lies in the alpha-HPD region iff f_i >= 1 - alpha (needs no normaliser);
   * TARP: theta normalised by a box (desc.box_lo/hi, e.g. the prior support;
     if NULL, by each case's sample mean/std -- then only approximately exact),
     a reference point r_i uniform in the box, f_i = fraction of samples with
     |theta^(n) - r_i| < |theta* - r_i|; ECP(alpha) = mean_i [f_i < alpha];
     area-to-curve ATC = sum over alpha > 1/2 of (ECP - alpha) on the grid
     (< 0 over-confident, > 0 under-confident) and a KS p-value of the f_i
     against U(0,1) (stronger than sbi's KS between the two ECP vectors);
   * data-averaged posterior: the first sample of each case against the
     truths (prior draws): per-parameter means, stds, a two-sample KS p and
     histograms of both on PPD_SBC_DAP_BINS (20) equal bins spanning the
     min..max of truths and samples together (the maximum goes into the last
     bin). Pooled over cases drawn from the prior, posterior draws of a
     calibrated posterior follow the prior, so the two histograms agree.

   Example:
       ppd_sbc_desc sd; ppd_sbc s; ppd_err e;
       memset(&sd, 0, sizeof sd);                 // defaults
       ppd_sbc_create(&s, &sd, D, N, &e);
       for (i = 0; i < M; i++) {
           draw_posterior(x[i], samples, logq);   // (N, D), (N)
           ppd_sbc_add(&s, theta_true + i*D, samples, &logq_true, logq, &e);
       }
       ppd_sbc_finish(&s, &e);                    // s.chi2_p[j], s.cov_marg, ...
       ppd_sbc_write_json(&s, names, "sbc.json", &e);
       ppd_sbc_destroy(&s);

   JSON (ppd_sbc_json): top-level config (n_cases, n_samples, n_params,
   n_bins, names), "params" with per parameter the tests above, "hist" (the
   rank histogram), "coverage" (per level) and the data-averaged posterior:
   dap_mean, dap_std, prior_mean, prior_std, dap_ks_p, "dap_edges" (21 bin
   edges, increasing), "prior_hist" and "dap_hist" (20 counts each, summing
   to n_cases); then hist_expect, hist_band99, levels, coverage_hpd, tarp
   and the ranks (n_cases rows of D).

   Memory: the accumulator keeps O(M*D) numbers (ranks, PIT values, one
   posterior sample per case), never the samples; it grows by doubling
   through desc.allocator. Randomness (PIT jitter, TARP references) comes
   from one ppd_rng seeded with desc.seed and consumed in add order, so the
   same inputs in the same order give bitwise identical results.

   Defaults (zero fields):
     n_bins     0 -> 20, reduced so that M/B >= 5 (at least 2)
     levels     NULL -> 0.01, 0.02, ..., 0.99 (99 levels; includes 0.68 0.95)
     n_tarp     0 -> 100 alpha grid steps (ECP reported at n_tarp+1 points)
     seed       0 is a valid seed
   The special functions are exported for reuse and tests.               */

#define PPD_SBC_DAP_BINS 20     /* bins of the data-averaged posterior histograms */

typedef struct ppd_sbc_desc {
    int            n_bins;     /* rank-histogram bins B (0 -> 20, see above) */
    const double  *levels;     /* credibility levels in (0,1), copied; NULL -> default grid */
    int            n_levels;
    int            n_tarp;     /* TARP alpha grid steps (0 -> 100) */
    const double  *box_lo;     /* (D) TARP normalisation box, copied; NULL -> per-case */
    const double  *box_hi;     /* (D) */
    uint64_t       seed;
    ppd_allocator  allocator;
} ppd_sbc_desc;

typedef struct ppd_sbc {
    /* configuration */
    int D, N, B, n_levels, n_tarp, has_box, finished;
    double *levels;            /* (n_levels) */
    double *box_lo, *box_hi;   /* (D) or NULL */
    ppd_rng rng;
    ppd_allocator allocator;
    /* accumulated per case (M cases, capacity cap) */
    int     M, cap, n_hpd;     /* n_hpd: cases that had log q */
    int    *ranks;             /* (M, D) in 0..N */
    double *pit;               /* (M, D) randomised PIT in (0,1) */
    double *truth;             /* (M, D) */
    double *dap;               /* (M, D) first posterior sample per case */
    double *hpd_f;             /* (M) HPD rank fraction, NaN when log q missing */
    double *tarp_f;            /* (M) TARP fraction */
    /* summaries (valid after ppd_sbc_finish) */
    double *hist_expect;       /* (B) expected count per bin under uniformity */
    int    *hist;              /* (D, B) */
    double *chi2, *chi2_p;     /* (D) */
    double *ks, *ks_p;         /* (D) PIT KS statistic and p-value */
    double *bias, *disp;       /* (D) mean(u) - 1/2, 12 var(u) */
    double *cov_marg;          /* (D, n_levels) central-interval ECP */
    double *cov_hpd;           /* (n_levels) joint HPD ECP (NaN if n_hpd == 0) */
    double *tarp_alpha;        /* (n_tarp + 1) */
    double *tarp_ecp;          /* (n_tarp + 1) */
    double  tarp_atc, tarp_ks, tarp_ks_p;
    double *dap_mean, *dap_std, *prior_mean, *prior_std, *dap_ks_p; /* (D) */
    double *dap_edges;         /* (D, PPD_SBC_DAP_BINS + 1) common bin edges of truths and samples */
    int    *prior_hist, *dap_hist; /* (D, PPD_SBC_DAP_BINS) counts of the truths, of the first samples */
    double  band_lo, band_hi;  /* 99% band of a bin count: Binomial(M, 1/B) 0.5% and 99.5% quantiles */
    double  min_p;             /* min over j of min(chi2_p, ks_p) */
    ppd_err err;
} ppd_sbc;

/* Set up an accumulator for D parameters and N samples per case.
   Errors: PPD_ERR_INVALID_ARG (D < 1, N < 1, level outside (0,1), box with
   hi <= lo), PPD_ERR_OUT_OF_MEMORY. On failure nothing stays allocated. */
PPD_API ppd_status ppd_sbc_create(ppd_sbc *s, const ppd_sbc_desc *desc, int D, int N, ppd_err *err);
/* Add one case. theta_true (D); samples (N, D) row-major; logq_true and
   logq_samples (N) may both be NULL (then the case has no HPD coverage).
   Borrows everything. Errors: PPD_ERR_NOT_FINITE (names the sample and
   parameter), PPD_ERR_INVALID_ARG (after finish, or only one log q given). */
PPD_API ppd_status ppd_sbc_add(ppd_sbc *s, const double *theta_true, const double *samples,
                               const double *logq_true, const double *logq_samples, ppd_err *err);
/* Compute every summary from the cases added so far (M >= 2 required).
   May be called again after more cases are added. */
PPD_API ppd_status ppd_sbc_finish(ppd_sbc *s, ppd_err *err);
/* Expected coverage at an arbitrary level from the stored ranks: parameter
   j in 0..D-1, or j = -1 for the joint HPD (NaN without log q). */
PPD_API ppd_status ppd_sbc_coverage(const ppd_sbc *s, int j, double level, double *ecp, ppd_err *err);
/* JSON with everything (config, per-parameter tests, histograms, ranks,
   coverage curves, TARP, data-averaged posterior). names (D) may be NULL
   (-> "theta0"...). *json is allocated with s->allocator (free with ppd_free);
   ppd_sbc_write_json writes it atomically. */
PPD_API ppd_status ppd_sbc_json(const ppd_sbc *s, const char *const *names, char **json, size_t *len,
                                ppd_err *err);
PPD_API ppd_status ppd_sbc_write_json(const ppd_sbc *s, const char *const *names, const char *path,
                                      ppd_err *err);
PPD_API void       ppd_sbc_destroy(ppd_sbc *s);

/* Special functions (double precision, ~1e-12 relative where not noted).
   gamma_p/q: regularised lower/upper incomplete gamma P(a,x), Q(a,x), a > 0,
   x >= 0 (series for x < a+1, Lentz continued fraction otherwise).
   chi2_sf(x, k) = Q(k/2, x/2). kolmogorov_sf(t) = P(K > t) for the limiting
   Kolmogorov distribution (two series, switched at t = 1.18). ks_pvalue(d, n):
   asymptotic one-sample p with lambda = (sqrt n + 0.12 + 0.11/sqrt n) d.
   binom_quantile: smallest k with P(Bin(n,p) <= k) >= q.
   Invalid arguments give NaN (they cannot fail otherwise). */
PPD_API double ppd_sbc_gamma_p(double a, double x);
PPD_API double ppd_sbc_gamma_q(double a, double x);
PPD_API double ppd_sbc_chi2_sf(double x, double dof);
PPD_API double ppd_sbc_kolmogorov_sf(double t);
PPD_API double ppd_sbc_ks_pvalue(double d, double n);
PPD_API int    ppd_sbc_binom_quantile(int n, double p, double q);
/* One-sample KS statistic of x[0..n) against U(0,1); x is sorted in place. */
PPD_API double ppd_sbc_ks_uniform(double *x, size_t n);
/* Two-sample KS statistic; a and b are sorted in place. p-value via
   ppd_sbc_ks_pvalue(d, na*nb/(na+nb)). */
PPD_API double ppd_sbc_ks_2samp(double *a, size_t na, double *b, size_t nb);

/* -------------------------------------------------------------------------
   >>sbc / mcmc: affine-invariant ensemble sampler (exact reference posteriors)
   -------------------------------------------------------------------------
   When the likelihood is explicit (a simulator plus Gaussian noise,
   p(x | theta) = N(x; f(theta), sigma^2)), the true posterior can be sampled
   and a neural posterior held against it (C2ST below). The sampler is the
   stretch move of Goodman & Weare 2010 (Comm. App. Math. Comp. Sci. 5, 65),
   as in emcee (Foreman-Mackey et al. 2013, PASP 125, 306), with the
   ensemble split in two halves so each half moves in parallel against the
   other (their section 3):
       walker k of half S, partner j uniform in the other half,
       z ~ g(z) = 1/sqrt(z) on [1/a, a] (a = 2),  y = x_j + z (x_k - x_j),
       accept with probability min(1, z^(D-1) p(y) / p(x_k)).
   Every walker draws from its own RNG stream (seed, walker index), so the
   chain is bitwise identical for any thread count, not only for a fixed one.

   Integrated autocorrelation time per parameter, as emcee's integrated_time:
   the normalised autocorrelation function of each walker's chain (FFT,
   zero-padded to twice the next power of two), averaged over walkers,
   tau(M) = 1 + 2 sum_{t=1..M} rho(t), with Sokal's automatic window: the
   smallest M >= c tau(M) (c = 5). The chain is called converged only when
   the kept steps n_steps >= tau_factor * max_j tau_j (50 by default: emcee's
   tolerance; with fewer, tau itself is unreliable). Monte Carlo standard error
   of a posterior mean: std_j sqrt(tau_j / (W n_steps)); n_eff = W n_steps / tau.

   Example: a standard normal in 3-D
       static ppd_status lp(void *u, const double *th, int d, double *out, ppd_err *e)
       { int j; (void)u; (void)e; *out = 0; for (j = 0; j < d; j++) *out -= 0.5 * th[j] * th[j]; return PPD_OK; }
       ppd_mcmc_desc md; ppd_mcmc ch; double init[32 * 3];   // start: a small ball
       memset(&md, 0, sizeof md); md.d = 3; md.n_walkers = 32; md.n_steps = 2000;
       md.logp = lp; md.init = init; md.seed = 1;
       if (ppd_mcmc_run(&ch, &md, &err) == PPD_OK) { ch.mean[0], ch.tau[0], ch.converged ... }
       ppd_mcmc_free(&ch);

   Defaults (zero fields): n_walkers max(2 d + 2, 32) (even; must be even and
   >= 2 d); n_steps 2000; n_burn n_steps / 2 (-1: none); thin 1; a 2;
   tau_factor 50; window_c 5; n_threads 1; p_indep 0 (stretch moves only).
   The log density may return -inf (outside the support: the move is
   rejected); NaN or a non-OK status stops the run with that error.
   Threads: the callback runs concurrently on different walkers; pass
   user_per_thread (one workspace per thread) when it is not thread-safe.

   Independence moves (optional, p_indep > 0): with probability p_indep a
   walker's step is instead an independence Metropolis-Hastings proposal
   (Tierney 1994, Ann. Stat. 22, 1701) y ~ q from a fixed normalised density
   (e.g. a normalising flow fitted to the target), accepted with
   probability min(1, p(y) q(x) / (p(x) q(y))); the stretch move keeps local
   exploration, the global proposals cut the autocorrelation where q is
   close to p (the local + flow mixture of Gabrie, Rotskoff & Vanden-Eijnden
   2022, PNAS 119, e2109420119). Each kernel leaves p invariant, so the
   chain targets p exactly whatever q is; a q that misses part of p only
   slows mixing there, which tau shows. q_sample(q_user, rng, y, d, &log_q)
   draws y and its log q from the walker's stream; q_log_prob(q_user, x, d,
   &log_q) evaluates log q at the current position. Both run concurrently
   for different walkers (q_user is shared: it must be thread-safe). The
   chain stays bitwise the same for any thread count; with p_indep = 0 it
   is the plain stretch-move chain. */
typedef ppd_status (*ppd_logdensity_fn)(void *user, const double *theta, int d, double *logp, ppd_err *err);
typedef ppd_status (*ppd_mcmc_q_sample_fn)(void *user, ppd_rng *rng, double *y, int d, double *log_q);
typedef ppd_status (*ppd_mcmc_q_log_prob_fn)(void *user, const double *x, int d, double *log_q);

typedef struct ppd_mcmc_desc {
    int    d;                  /* dimension (required) */
    int    n_walkers;          /* W, even, >= 2 d (0 -> max(2 d + 2, 32)) */
    long   n_steps;            /* steps kept after burn-in, before thinning (0 -> 2000) */
    long   n_burn;             /* burn-in steps discarded (0 -> n_steps / 2; -1 -> none) */
    int    thin;               /* keep every thin-th step (0 -> 1) */
    double a;                  /* stretch scale (0 -> 2) */
    double tau_factor;         /* converged iff n_steps >= tau_factor * max tau (0 -> 50) */
    double window_c;           /* Sokal window constant c (0 -> 5) */
    const double *init;        /* (W, d) start positions, copied (required; finite log p) */
    ppd_logdensity_fn logp;    /* required */
    void  *user;               /* passed to logp ... */
    void *const *user_per_thread; /* ... unless set: thread t passes user_per_thread[t] */
    int    n_threads;          /* 0 -> 1 (<= length of user_per_thread when set) */
    uint64_t seed;
    ppd_logger logger;         /* progress "mcmc" (per step, acceptance so far) */
    ppd_allocator allocator;
    double p_indep;            /* probability of an independence move (0: none; < 1) */
    ppd_mcmc_q_sample_fn q_sample;       /* required when p_indep > 0 */
    ppd_mcmc_q_log_prob_fn q_log_prob;   /* required when p_indep > 0 */
    void  *q_user;
} ppd_mcmc_desc;

typedef struct ppd_mcmc {
    int    d, n_walkers, thin;
    long   n_steps, n_burn, n_kept;  /* n_kept = n_steps / thin rows per walker */
    double *chain;             /* (n_kept, W, d) after burn-in and thinning */
    double *logp;              /* (n_kept, W) */
    double *acc_walker;        /* (W) acceptance fraction after burn-in */
    double  acceptance;        /* mean over walkers (0.2-0.5 is healthy) */
    double *tau;               /* (d) integrated autocorrelation time in steps */
    double  tau_max;
    double *n_eff;             /* (d) W n_steps / tau */
    double *mean, *std, *mcse; /* (d) posterior mean, std, MC standard error of the mean */
    double *cov;               /* (d, d) sample covariance */
    int     converged;         /* n_steps >= tau_factor * tau_max (and tau finite) */
    double  tau_factor;
    long    n_evals;           /* log-density calls */
    ppd_allocator allocator;
    long    n_indep;           /* independence proposals after burn-in */
    double  acceptance_indep;  /* their acceptance fraction (NaN: none) */
} ppd_mcmc;

/* Run the sampler. On success *ch owns its arrays (ppd_mcmc_free). Errors:
   INVALID_ARG (bad desc, init outside the support, naming the walker),
   NOT_FINITE (NaN log p), OUT_OF_MEMORY, or the callback's own status. A
   chain that is not converged is still returned with PPD_OK (see converged). */
PPD_API ppd_status ppd_mcmc_run(ppd_mcmc *ch, const ppd_mcmc_desc *desc, ppd_err *err);
PPD_API void       ppd_mcmc_free(ppd_mcmc *ch);
/* Integrated autocorrelation time (in rows) of column j of a chain laid out
   (n, W, d), emcee-style (see above); c = Sokal window constant (<= 0 -> 5).
   n >= 2 required. Constant chains give NOT_FINITE. */
PPD_API ppd_status ppd_mcmc_autocorr_time(const double *chain, long n, int W, int d, int j, double c,
                                          double *tau, const ppd_allocator *alloc, ppd_err *err);

/* -------------------------------------------------------------------------
   >>sbc / c2st: classifier two-sample test
   -------------------------------------------------------------------------
   C2ST (Lopez-Paz & Oquab 2017; as the sbi benchmark's metric, Lueckmann et
   al. 2021, AISTATS, PMLR 130): train a classifier to tell sample A from
   sample B; its cross-validated accuracy is 0.5 when they come from one
   distribution and 1 when they are disjoint. As the benchmark's sklearn
   recipe: both samples z-scored by A's mean and std, an MLP d -> 10 d -> 10 d
   -> 1 with ReLU, logistic loss, Adam (lr 1e-3, batch 200), K = 5 folds
   (shuffled), training until the training loss has not improved by tol 1e-4
   for 10 epochs (or max_epochs). The network runs on the library's own tape
   (>>ad). Deterministic for a seed (single-threaded GEMM by default).
   Samples are float rows (n, d), borrowed. With na != nb the accuracy of a
   constant guess is max(na, nb)/(na + nb), not 0.5: pass equal sizes.

   Defaults (zero fields): n_folds 5, n_hidden 10 d, max_epochs 1000,
   batch 200, lr 1e-3, tol 1e-4, patience 10, n_threads 1.            */
typedef struct ppd_c2st_desc {
    int    n_folds;            /* K >= 2 (0 -> 5) */
    int    n_hidden;           /* units per hidden layer (0 -> 10 d) */
    int    max_epochs;         /* 0 -> 1000 */
    int    batch;              /* 0 -> 200 */
    float  lr;                 /* 0 -> 1e-3 */
    double tol;                /* 0 -> 1e-4 */
    int    patience;           /* 0 -> 10 */
    int    no_zscore;          /* 1: feed the raw values */
    int    n_threads;          /* GEMM threads (0 -> 1) */
    uint64_t seed;
    ppd_logger logger;         /* progress "c2st" per fold */
    ppd_allocator allocator;
} ppd_c2st_desc;

/* Accuracy (mean over folds) into *acc; fold_acc (n_folds) may be NULL.
   Errors: INVALID_ARG (d < 1, fewer than n_folds rows per sample, bad
   desc), NOT_FINITE (NaN/Inf in a sample, naming the row), OUT_OF_MEMORY. */
PPD_API ppd_status ppd_c2st(const float *a, long na, const float *b, long nb, int d, const ppd_c2st_desc *desc,
                            double *acc, double *fold_acc, ppd_err *err);

/* The log posterior of a spectrum under the built-in simulator and a
   Gaussian observation model, as a ppd_logdensity_fn (user = this struct):
     log p(theta | x) = log prior(theta) - 1/2 sum_k ((x_k - f_k(theta)) / sigma_k)^2 + const,
   f = ppd_simulate. Outside the prior support, outside the optional box
   [lo, hi], or where the simulator has no solution (the batch driver's
   redraws: the same truncation of the prior) -> -inf; such failures are
   counted in n_fail. One struct per thread (work and xs are scratch). */
typedef struct ppd_spec_post {
    const ppd_model *model;    /* borrowed */
    ppd_sim_work    *work;     /* this thread's workspace */
    const float     *x;        /* (L) observed spectrum, L = ppd_model_nx */
    const double    *sigma;    /* (L) per-bin noise sd, or NULL -> sigma0 */
    double           sigma0;
    const double    *lo, *hi;  /* (9) extra box (e.g. a dataset's bounds) or NULL */
    float           *xs;       /* (L) scratch for the simulated spectrum */
    long             n_fail, n_calls;
} ppd_spec_post;
PPD_API ppd_status ppd_spec_log_post(void *user, const double *theta, int d, double *lp, ppd_err *err);

/* The built-in simulator and box of a dataset for ppd_spec_log_post, from
   its meta.json text (format "ppdsbi-dataset", d = 9: a dataset without
   observation model): the forward model rebuilt exactly from the "physics"
   object (ppd_model_from_meta_json), lo/hi (9 each, may be NULL) its box,
   and the rebuilt velocity grid checked against "velocity_kms" when given.
   Errors: INVALID_ARG / FORMAT naming the key (another format, d != 9,
   no physics, hi <= lo, a grid that does not match). */
PPD_API ppd_status ppd_spec_model_from_meta(const char *meta, ppd_model *m, double *lo, double *hi, ppd_err *err);

/* The exact posterior of one spectrum by MCMC, as `ppdsbi mcmc` runs it:
     1. start: the best (highest ppd_spec_log_post) of init_draws prior
        draws, draw i from rng stream (seed, 1e9 + i);
     2. walkers in a ball around it: each coordinate + 1e-3 x (hi - lo) x
        N(0, 1) (stream (seed, 2e9)), redrawn up to 100 times while outside
        the support, else the start itself;
     3. ppd_mcmc_run with one ppd_spec_post per thread (seed as given).
   x (L = ppd_model_nx(m)) and sigma (L, noise sd per bin) are borrowed;
   lo/hi (9) an extra box or NULL (then the prior table's range sets the
   ball). The chain (*ch, ppd_mcmc_free) is bitwise the same for any thread
   count. Defaults (zero fields): n_walkers 36 (even, >= 18), n_steps 2000,
   n_burn n_steps / 2 (-1: none), thin 1, init_draws 1000, n_threads 1.
   Errors: INVALID_ARG (bad desc), NOT_FINITE (x or sigma not finite, or
   sigma <= 0, naming the bin), NO_SOLUTION (no prior draw gives a spectrum),
   OUT_OF_MEMORY, and those of ppd_mcmc_run. A chain that is not converged
   is returned with PPD_OK (ch->converged = 0). Progress "mcmc start" (the
   draws) and "mcmc" (the steps) go to the logger. */
typedef struct ppd_spec_mcmc_desc {
    int      n_walkers;        /* 0 -> 36 */
    long     n_steps;          /* kept after burn-in, before thinning (0 -> 2000) */
    long     n_burn;           /* 0 -> n_steps / 2; -1 -> none */
    int      thin;             /* 0 -> 1 */
    long     init_draws;       /* 0 -> 1000 */
    int      n_threads;        /* 0 -> 1 */
    uint64_t seed;
    ppd_logger logger;
} ppd_spec_mcmc_desc;
typedef struct ppd_spec_mcmc_info {
    long   start_draw;         /* index of the best prior draw */
    double start_logp;         /* its log posterior (-chi^2 / 2 + log prior) */
    long   n_calls, n_fail;    /* simulator calls in the chain, of them without a solution */
} ppd_spec_mcmc_info;
PPD_API ppd_status ppd_spec_mcmc(ppd_mcmc *ch, const ppd_model *m, const float *x, const double *sigma, const double *lo,
                                 const double *hi, const ppd_spec_mcmc_desc *desc, ppd_spec_mcmc_info *info, ppd_err *err);

#ifndef PPD_NO_PLOT   /* the whole >>plot section is optional */
/* =========================================================================
   >>plot  a small SVG plotting layer (no dependency) and the paper's figures
   =========================================================================
   Builds an SVG document in memory (ppd_svg), draws axes into pixel boxes
   (ppd_plot_axes: linear or log scales, "nice" ticks and tick labels, axis
   labels with units, titles, legends, clipping), and data into axes: lines,
   step histograms, points, filled bands, reference lines, text, and 2-D
   contours of a binned histogram at given enclosed-probability levels
   (marching squares). On top of that: corner plots (any D, several sample
   sets overlaid) and the figures of Nemer et al. (2024, sect. 3):
     Fig. 1  prior (training theta) vs encoder outputs    ppd_plot_corner
     Fig. 2  one posterior with 16/84 %, 68/95/99 %, truth  ppd_plot_corner
     Fig. 3  simulated vs MAP spectra with residuals        ppd_plot_fig_spectra
     Fig. 4  SBC rank histograms + uniform 99 % band        ppd_plot_fig_sbc
     Fig. 4b data-averaged posterior vs prior               ppd_plot_fig_dap
     extra   training curves, coverage / TARP curves        ppd_plot_fig_curves,
                                                            ppd_plot_fig_coverage
   Everything takes plain arrays (row-major double), so plots do not depend
   on the encoder/flow APIs. Text is XML-escaped (UTF-8 passes through, so
   labels like "θ_B [deg]" or "v [km s⁻¹]" work); files are written atomically.

   Example (one panel):
       ppd_svg svg; ppd_plot_axes ax; ppd_plot_axes_desc ad; ppd_plot_style st;
       memset(&ad, 0, sizeof ad); memset(&st, 0, sizeof st);
       ppd_svg_begin(&svg, 480, 360, NULL, &err);
       ad.x = 70; ad.y = 30; ad.w = 380; ad.h = 270;
       ad.xmin = -200; ad.xmax = 200; ad.ymin = 0; ad.ymax = 1.1;
       ad.xlabel = "v [km/s]"; ad.ylabel = "flux [norm.]"; ad.title = "[O I] 6300";
       ppd_plot_axes_begin(&ax, &svg, &ad, &err);
       st.label = "simulated"; st.color = "#d62728";
       ppd_plot_line(&ax, v, flux, n, &st);
       ppd_plot_axes_end(&ax);                    // draws the legend
       ppd_svg_save(&svg, "fig.svg", &err);       // closes </svg>, atomic write
       ppd_svg_free(&svg);

   Units: pixels for layout (SVG user units), data units inside axes. A
   failed allocation makes the svg sticky-failed; ppd_svg_save then returns
   PPD_ERR_OUT_OF_MEMORY. Defaults are listed at each struct.            */

typedef struct ppd_svg {
    char  *buf;                 /* NUL-terminated document so far */
    size_t len, cap;
    int    failed, closed;
    int    n_panels;            /* axes begun on this document */
    int    next_id;             /* clip-path ids */
    double width, height;       /* px */
    ppd_allocator allocator;
} ppd_svg;

/* Start a document of width x height px with a white background.
   a may be NULL (default allocator; copied). */
PPD_API ppd_status ppd_svg_begin(ppd_svg *svg, double width, double height, const ppd_allocator *a, ppd_err *err);
/* Append raw SVG markup (printf-style; caller is responsible for escaping). */
PPD_API void       ppd_svg_rawf(ppd_svg *svg, const char *fmt, ...);
/* Text at (x, y) px: size px (0 -> 11), anchor "start"/"middle"/"end" (NULL
   -> start), rotation in degrees about (x, y), color (NULL -> #222). Escaped. */
PPD_API void       ppd_svg_text(ppd_svg *svg, double x, double y, const char *text, double size,
                                const char *anchor, double rotate, const char *color);
/* Close the document (idempotent). */
PPD_API ppd_status ppd_svg_end(ppd_svg *svg, ppd_err *err);
/* End and write atomically to path. */
PPD_API ppd_status ppd_svg_save(ppd_svg *svg, const char *path, ppd_err *err);
PPD_API void       ppd_svg_free(ppd_svg *svg);
/* XML-escape in into out (cap bytes, always NUL-terminated); returns the
   length the full escaped string needs (excluding the NUL). */
PPD_API size_t     ppd_svg_escape(const char *in, char *out, size_t cap);

/* Drawing style; zero = defaults. */
typedef struct ppd_plot_style {
    const char *color;          /* CSS colour; NULL -> "#1f77b4" */
    double      width;          /* stroke width px; 0 -> 1.5 */
    const char *dash;           /* SVG dash array, e.g. "5,3"; NULL -> solid */
    double      opacity;        /* 0 -> 1 for strokes and points, 0.25 for bands */
    double      marker;         /* point radius px; 0 -> 2 */
    const char *label;          /* legend entry; NULL -> none */
} ppd_plot_style;

/* Axes: a plotting box in px and the data limits. Zero = defaults. */
typedef struct ppd_plot_axes_desc {
    double x, y, w, h;          /* plot-area box in px (top-left corner, size); required */
    double xmin, xmax, ymin, ymax; /* data limits; min == max -> [min-1, min+1] (log: x1/10..x10) */
    int    xlog, ylog;          /* log10 scale (limits must be > 0) */
    const char *xlabel, *ylabel, *title; /* NULL -> none; include units, e.g. "v [km/s]" */
    int    n_xticks, n_yticks;  /* target tick counts; 0 -> 5 */
    int    no_xtick_labels, no_ytick_labels, no_yticks;
    double font;                /* tick-label font px; 0 -> 10 (labels +1, title +2) */
    int    legend;              /* 0 upper right, 1 upper left, 2 lower right, 3 lower left, -1 none */
    double tick_margin;         /* no tick labels within this fraction of either end (0 -> none;
                                   keeps labels of adjacent panels apart) */
} ppd_plot_axes_desc;

#define PPD_PLOT_MAX_LEGEND 8
typedef struct ppd_plot_axes {
    ppd_svg           *svg;     /* borrowed */
    ppd_plot_axes_desc d;       /* copy, with defaults and limits filled */
    int                clip_id;
    int                n_legend;
    ppd_plot_style     legend[PPD_PLOT_MAX_LEGEND];
    int                legend_kind[PPD_PLOT_MAX_LEGEND]; /* 0 line, 1 points, 2 band */
} ppd_plot_axes;

/* Draw the frame, ticks, tick labels, axis labels and title; later draws go
   into this box (clipped). Errors: PPD_ERR_INVALID_ARG (box w/h <= 0,
   non-finite limits, log scale with limits <= 0). Adds a <g class="panel">. */
PPD_API ppd_status ppd_plot_axes_begin(ppd_plot_axes *ax, ppd_svg *svg, const ppd_plot_axes_desc *d, ppd_err *err);
/* Draw the legend (entries with a label) and close the panel group. */
PPD_API ppd_status ppd_plot_axes_end(ppd_plot_axes *ax);
/* Data -> px (NaN for log of values <= 0). */
PPD_API double     ppd_plot_px(const ppd_plot_axes *ax, double x);
PPD_API double     ppd_plot_py(const ppd_plot_axes *ax, double y);

/* Data drawing. Non-finite points (or <= 0 on a log axis) break a line. */
PPD_API ppd_status ppd_plot_line(ppd_plot_axes *ax, const double *x, const double *y, size_t n, const ppd_plot_style *st);
/* Step histogram: edges (nbins+1), values (nbins); closed to the baseline 0 (or ymin on log). */
PPD_API ppd_status ppd_plot_step(ppd_plot_axes *ax, const double *edges, const double *values, size_t nbins,
                                 const ppd_plot_style *st);
PPD_API ppd_status ppd_plot_points(ppd_plot_axes *ax, const double *x, const double *y, size_t n, const ppd_plot_style *st);
/* Filled band between lo(x) and hi(x). */
PPD_API ppd_status ppd_plot_band(ppd_plot_axes *ax, const double *x, const double *lo, const double *hi, size_t n,
                                 const ppd_plot_style *st);
PPD_API ppd_status ppd_plot_vline(ppd_plot_axes *ax, double x, const ppd_plot_style *st);
PPD_API ppd_status ppd_plot_hline(ppd_plot_axes *ax, double y, const ppd_plot_style *st);
/* Text at data (x, y); anchor as in ppd_svg_text; st->color, size = st->width (0 -> 10 px). */
PPD_API ppd_status ppd_plot_text(ppd_plot_axes *ax, double x, double y, const char *text, const char *anchor,
                                 const ppd_plot_style *st);
/* Contour lines of z (ny rows, nx columns; z[iy*nx + ix] at the centre of
   cell ix of [xlo, xhi] and iy of [ylo, yhi]) at density thresholds thr[0..nthr). */
PPD_API ppd_status ppd_plot_contour(ppd_plot_axes *ax, const double *z, int nx, int ny, double xlo, double xhi,
                                    double ylo, double yhi, const double *thr, int nthr, const ppd_plot_style *st);

/* Helpers (pure, exported for reuse and tests). */
/* Nice ticks (1, 2, 2.5, 5 x 10^k steps) covering [lo, hi] with about
   `target` ticks: writes up to max ticks inside [lo, hi], sets *n and *step. */
PPD_API ppd_status ppd_plot_nice_ticks(double lo, double hi, int target, double *ticks, int max, int *n, double *step);
/* Format a tick value for the given step ("0.25", "1500", "1e-05"). */
PPD_API void       ppd_plot_format_tick(double v, double step, char *out, size_t cap);
/* Density thresholds: for each probability probs[k], the value t_k such that
   the cells with z >= t_k hold a fraction >= probs[k] of sum(z) (highest
   first). z >= 0, n cells. Uses a sorted copy (allocated through a). */
PPD_API ppd_status ppd_plot_hpd_thresholds(const double *z, size_t n, const double *probs, int nprob,
                                           double *thr, const ppd_allocator *a, ppd_err *err);
/* Marching squares: segments (x0,y0,x1,y1) of the iso-line z = thr on the
   grid of cell centres xc = xlo + (ix+0.5) dx, yc likewise. Writes at most
   max_seg segments; *n_seg is the total found (may exceed max_seg). Saddles
   are resolved by the cell-centre average. */
PPD_API ppd_status ppd_plot_contour_segments(const double *z, int nx, int ny, double xlo, double xhi, double ylo,
                                             double yhi, double thr, double *seg, size_t max_seg, size_t *n_seg);
/* 2-D histogram of points (x[i*stride], y[i*stride]) into z (ny, nx) over the
   box, then Gaussian smoothing with sigma `smooth` bins (0 -> none).
   Points outside the box are dropped. */
PPD_API ppd_status ppd_plot_hist2d(const double *x, const double *y, size_t n, size_t stride, double xlo, double xhi,
                                   double ylo, double yhi, int nx, int ny, double smooth, double *z,
                                   const ppd_allocator *a, ppd_err *err);
/* Quantile q in [0,1] of x[i*stride] (linear interpolation, sorted copy). */
PPD_API ppd_status ppd_plot_quantile(const double *x, size_t n, size_t stride, double q, double *out,
                                     const ppd_allocator *a, ppd_err *err);

/* Corner plot: D x D lower triangle; diagonal = 1-D marginal step histograms
   (peak-normalised) with the 16/84 % quantiles dashed and the median +-
   printed above; below = 2-D contours at `levels` enclosed probability.
   Sets are overlaid in order. Defaults: levels {0.68, 0.95, 0.99}; bins
   (1-D and 2-D) 20 below 2000 points in the smallest set, else 30; smooth
   1.0 bin (1.5 below 2000 points); panel 110 px; ranges from all sets'
   0.5-99.5 % quantiles padded by 5 % (and including the truth). */
#define PPD_PLOT_MAX_SETS 4
typedef struct ppd_plot_corner_set {
    const double *x;            /* (n, D) row-major; borrowed */
    size_t        n;
    const char   *color;        /* NULL -> palette */
    const char   *label;        /* legend; NULL -> none */
} ppd_plot_corner_set;

typedef struct ppd_plot_corner_desc {
    int                        D;
    const char *const         *labels;   /* (D) axis labels with units; NULL -> "theta_j" */
    const ppd_plot_corner_set *sets;     /* (n_sets), 1..PPD_PLOT_MAX_SETS */
    int                        n_sets;
    const double              *truth;    /* (D) or NULL: reference lines */
    const char                *truth_color; /* NULL -> "#e8710a" (orange) */
    const double              *lo, *hi;  /* (D) ranges or NULL */
    const double              *levels;   /* (n_levels) or NULL */
    int                        n_levels;
    int                        bins;
    double                     smooth;   /* in bins; < 0 -> none */
    double                     panel;    /* px */
    int                        no_quantiles; /* 1: no 16/84 % lines and no median text */
    const char                *title;
    ppd_allocator              allocator;
} ppd_plot_corner_desc;

/* Size of the corner figure in px for a desc (to size the document). */
PPD_API void       ppd_plot_corner_size(const ppd_plot_corner_desc *d, double *width, double *height);
/* Draw a corner plot with its top-left corner at (x0, y0) px. */
PPD_API ppd_status ppd_plot_corner(ppd_svg *svg, double x0, double y0, const ppd_plot_corner_desc *d, ppd_err *err);
/* A document holding one corner plot, written atomically to path. */
PPD_API ppd_status ppd_plot_corner_save(const char *path, const ppd_plot_corner_desc *d, ppd_err *err);

/* Fig. 4: rank histograms hist (D, B) of M cases with per-bin expected
   counts expect (B), the 99 % band [band_lo, band_hi] of a bin count, and
   optional p-values (D) printed in each panel title. names (D) may be NULL. */
PPD_API ppd_status ppd_plot_fig_sbc(const char *path, int D, const char *const *names, int B, const int *hist,
                                    const double *expect, double band_lo, double band_hi, const double *pvalues,
                                    int M, ppd_err *err);
/* Fig. 4b: per parameter, step histograms of the truths (prior draws)
   prior_hist (D, B) and of the data-averaged posterior dap_hist (D, B) on
   increasing bin edges (D, B+1), as ppd_sbc keeps them; optional two-sample
   KS p-values ks_p (D) in the panel titles; M cases for the heading.
   names (D) label the x axes and may be NULL. */
PPD_API ppd_status ppd_plot_fig_dap(const char *path, int D, const char *const *names, int B, const double *edges,
                                    const int *prior_hist, const int *dap_hist, const double *ks_p, int M,
                                    ppd_err *err);
/* Fig. 3: n_cases simulated spectra x_sim (n_cases, L) and MAP spectra
   x_map (n_cases, L) on the grid v (L), a panel each with a residual panel
   (sim - MAP) below. xlabel NULL -> "v [km/s]"; case_titles (n_cases) may be NULL. */
PPD_API ppd_status ppd_plot_fig_spectra(const char *path, int n_cases, int L, const double *v, const double *x_sim,
                                        const double *x_map, const char *const *case_titles, const char *xlabel,
                                        ppd_err *err);
/* Training curves: panels side by side, each with up to 4 series y (n). */
typedef struct ppd_plot_curve {
    const double *y;            /* (n) per epoch */
    int           n;
    const char   *label;
    const char   *color;        /* NULL -> palette */
} ppd_plot_curve;
typedef struct ppd_plot_curve_panel {
    const char           *title;
    const char           *ylabel; /* NULL -> "loss" */
    const ppd_plot_curve *curves;
    int                   n_curves;
    int                   ylog;
} ppd_plot_curve_panel;
PPD_API ppd_status ppd_plot_fig_curves(const char *path, const ppd_plot_curve_panel *panels, int n_panels,
                                       ppd_err *err);
/* Expected coverage vs credibility level: marginal curves cov_marg (D,
   n_levels), joint HPD cov_hpd (n_levels, may be NULL or NaN) and TARP ECP
   (n_tarp points, may be NULL), with the diagonal. */
PPD_API ppd_status ppd_plot_fig_coverage(const char *path, int D, const char *const *names, const double *levels,
                                         int n_levels, const double *cov_marg, const double *cov_hpd,
                                         const double *tarp_alpha, const double *tarp_ecp, int n_tarp,
                                         ppd_err *err);
#endif /* PPD_NO_PLOT */

/* Names of 0.2.0 pre-releases, before the lifecycle rule of the top comment
   (init: no allocation; create/destroy: owns heap memory). They expand to
   the new names and go away in 0.3.0. */
#define ppd_line_work_init    ppd_line_work_create
#define ppd_line_work_free    ppd_line_work_destroy
#define ppd_sim_work_init     ppd_sim_work_create
#define ppd_sim_work_free     ppd_sim_work_destroy
#define ppd_obs_init          ppd_obs_create
#define ppd_obs_free          ppd_obs_destroy
#define ppd_obs_work_init     ppd_obs_work_create
#define ppd_obs_work_free     ppd_obs_work_destroy
#define ppd_sbc_init          ppd_sbc_create
#define ppd_sbc_free          ppd_sbc_destroy
#define ppd_flow_trainer_init ppd_flow_trainer_create

#ifdef __cplusplus
}
#endif
#endif /* PPDSBI_H */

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

/* =========================================================================
   >>io (implementation)
   .npy (NumPy format spec, versions 1.0/2.0/3.0), whole-file helpers,
   CRC-32 (reflected polynomial 0xEDB88320, as zlib), little-endian byte
   buffers and the self-describing blob file of d12_io.h.
   ========================================================================= */
#include <errno.h>
#if defined(__unix__) || defined(__APPLE__)
#include <unistd.h>             /* getpid, fsync (declared unconditionally) */
/* fileno is POSIX-only in <stdio.h>; the implementation may be compiled as
   strict C99 without _POSIX_C_SOURCE, so declare it (a compatible
   redeclaration when <stdio.h> already did). */
int fileno(FILE *stream);
#define PPD__IO_POSIX 1
#elif defined(_WIN32)
#include <process.h>            /* _getpid */
#endif

/* ---- little-endian scalars, independent of the host byte order ---- */
static void ppd__io_le32_put(unsigned char *p, uint32_t v) {
    p[0] = (unsigned char)(v & 0xFFu);         p[1] = (unsigned char)((v >> 8) & 0xFFu);
    p[2] = (unsigned char)((v >> 16) & 0xFFu); p[3] = (unsigned char)((v >> 24) & 0xFFu);
}
static void ppd__io_le64_put(unsigned char *p, uint64_t v) {
    ppd__io_le32_put(p, (uint32_t)(v & 0xFFFFFFFFu));
    ppd__io_le32_put(p + 4, (uint32_t)(v >> 32));
}
static uint32_t ppd__io_le32(const unsigned char *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
static uint64_t ppd__io_le64(const unsigned char *p) {
    return (uint64_t)ppd__io_le32(p) | ((uint64_t)ppd__io_le32(p + 4) << 32);
}
static uint32_t ppd__io_f32_bits(float f) { uint32_t u; memcpy(&u, &f, 4); return u; }
static float    ppd__io_bits_f32(uint32_t u) { float f; memcpy(&f, &u, 4); return f; }
static uint64_t ppd__io_f64_bits(double d) { uint64_t u; memcpy(&u, &d, 8); return u; }
static double   ppd__io_bits_f64(uint64_t u) { double d; memcpy(&d, &u, 8); return d; }

/* ---- CRC-32 ---- */
static const uint32_t ppd__io_crc_table[256] = {
    0x00000000U, 0x77073096U, 0xEE0E612CU, 0x990951BAU, 0x076DC419U, 0x706AF48FU,
    0xE963A535U, 0x9E6495A3U, 0x0EDB8832U, 0x79DCB8A4U, 0xE0D5E91EU, 0x97D2D988U,
    0x09B64C2BU, 0x7EB17CBDU, 0xE7B82D07U, 0x90BF1D91U, 0x1DB71064U, 0x6AB020F2U,
    0xF3B97148U, 0x84BE41DEU, 0x1ADAD47DU, 0x6DDDE4EBU, 0xF4D4B551U, 0x83D385C7U,
    0x136C9856U, 0x646BA8C0U, 0xFD62F97AU, 0x8A65C9ECU, 0x14015C4FU, 0x63066CD9U,
    0xFA0F3D63U, 0x8D080DF5U, 0x3B6E20C8U, 0x4C69105EU, 0xD56041E4U, 0xA2677172U,
    0x3C03E4D1U, 0x4B04D447U, 0xD20D85FDU, 0xA50AB56BU, 0x35B5A8FAU, 0x42B2986CU,
    0xDBBBC9D6U, 0xACBCF940U, 0x32D86CE3U, 0x45DF5C75U, 0xDCD60DCFU, 0xABD13D59U,
    0x26D930ACU, 0x51DE003AU, 0xC8D75180U, 0xBFD06116U, 0x21B4F4B5U, 0x56B3C423U,
    0xCFBA9599U, 0xB8BDA50FU, 0x2802B89EU, 0x5F058808U, 0xC60CD9B2U, 0xB10BE924U,
    0x2F6F7C87U, 0x58684C11U, 0xC1611DABU, 0xB6662D3DU, 0x76DC4190U, 0x01DB7106U,
    0x98D220BCU, 0xEFD5102AU, 0x71B18589U, 0x06B6B51FU, 0x9FBFE4A5U, 0xE8B8D433U,
    0x7807C9A2U, 0x0F00F934U, 0x9609A88EU, 0xE10E9818U, 0x7F6A0DBBU, 0x086D3D2DU,
    0x91646C97U, 0xE6635C01U, 0x6B6B51F4U, 0x1C6C6162U, 0x856530D8U, 0xF262004EU,
    0x6C0695EDU, 0x1B01A57BU, 0x8208F4C1U, 0xF50FC457U, 0x65B0D9C6U, 0x12B7E950U,
    0x8BBEB8EAU, 0xFCB9887CU, 0x62DD1DDFU, 0x15DA2D49U, 0x8CD37CF3U, 0xFBD44C65U,
    0x4DB26158U, 0x3AB551CEU, 0xA3BC0074U, 0xD4BB30E2U, 0x4ADFA541U, 0x3DD895D7U,
    0xA4D1C46DU, 0xD3D6F4FBU, 0x4369E96AU, 0x346ED9FCU, 0xAD678846U, 0xDA60B8D0U,
    0x44042D73U, 0x33031DE5U, 0xAA0A4C5FU, 0xDD0D7CC9U, 0x5005713CU, 0x270241AAU,
    0xBE0B1010U, 0xC90C2086U, 0x5768B525U, 0x206F85B3U, 0xB966D409U, 0xCE61E49FU,
    0x5EDEF90EU, 0x29D9C998U, 0xB0D09822U, 0xC7D7A8B4U, 0x59B33D17U, 0x2EB40D81U,
    0xB7BD5C3BU, 0xC0BA6CADU, 0xEDB88320U, 0x9ABFB3B6U, 0x03B6E20CU, 0x74B1D29AU,
    0xEAD54739U, 0x9DD277AFU, 0x04DB2615U, 0x73DC1683U, 0xE3630B12U, 0x94643B84U,
    0x0D6D6A3EU, 0x7A6A5AA8U, 0xE40ECF0BU, 0x9309FF9DU, 0x0A00AE27U, 0x7D079EB1U,
    0xF00F9344U, 0x8708A3D2U, 0x1E01F268U, 0x6906C2FEU, 0xF762575DU, 0x806567CBU,
    0x196C3671U, 0x6E6B06E7U, 0xFED41B76U, 0x89D32BE0U, 0x10DA7A5AU, 0x67DD4ACCU,
    0xF9B9DF6FU, 0x8EBEEFF9U, 0x17B7BE43U, 0x60B08ED5U, 0xD6D6A3E8U, 0xA1D1937EU,
    0x38D8C2C4U, 0x4FDFF252U, 0xD1BB67F1U, 0xA6BC5767U, 0x3FB506DDU, 0x48B2364BU,
    0xD80D2BDAU, 0xAF0A1B4CU, 0x36034AF6U, 0x41047A60U, 0xDF60EFC3U, 0xA867DF55U,
    0x316E8EEFU, 0x4669BE79U, 0xCB61B38CU, 0xBC66831AU, 0x256FD2A0U, 0x5268E236U,
    0xCC0C7795U, 0xBB0B4703U, 0x220216B9U, 0x5505262FU, 0xC5BA3BBEU, 0xB2BD0B28U,
    0x2BB45A92U, 0x5CB36A04U, 0xC2D7FFA7U, 0xB5D0CF31U, 0x2CD99E8BU, 0x5BDEAE1DU,
    0x9B64C2B0U, 0xEC63F226U, 0x756AA39CU, 0x026D930AU, 0x9C0906A9U, 0xEB0E363FU,
    0x72076785U, 0x05005713U, 0x95BF4A82U, 0xE2B87A14U, 0x7BB12BAEU, 0x0CB61B38U,
    0x92D28E9BU, 0xE5D5BE0DU, 0x7CDCEFB7U, 0x0BDBDF21U, 0x86D3D2D4U, 0xF1D4E242U,
    0x68DDB3F8U, 0x1FDA836EU, 0x81BE16CDU, 0xF6B9265BU, 0x6FB077E1U, 0x18B74777U,
    0x88085AE6U, 0xFF0F6A70U, 0x66063BCAU, 0x11010B5CU, 0x8F659EFFU, 0xF862AE69U,
    0x616BFFD3U, 0x166CCF45U, 0xA00AE278U, 0xD70DD2EEU, 0x4E048354U, 0x3903B3C2U,
    0xA7672661U, 0xD06016F7U, 0x4969474DU, 0x3E6E77DBU, 0xAED16A4AU, 0xD9D65ADCU,
    0x40DF0B66U, 0x37D83BF0U, 0xA9BCAE53U, 0xDEBB9EC5U, 0x47B2CF7FU, 0x30B5FFE9U,
    0xBDBDF21CU, 0xCABAC28AU, 0x53B39330U, 0x24B4A3A6U, 0xBAD03605U, 0xCDD70693U,
    0x54DE5729U, 0x23D967BFU, 0xB3667A2EU, 0xC4614AB8U, 0x5D681B02U, 0x2A6F2B94U,
    0xB40BBE37U, 0xC30C8EA1U, 0x5A05DF1BU, 0x2D02EF8DU,
};

PPD_API uint32_t ppd_crc32(uint32_t crc, const void *data, size_t n) {
    const unsigned char *p = (const unsigned char *)data;
    size_t i;
    if (!p) return crc;
    crc = ~crc;
    for (i = 0; i < n; i++) crc = ppd__io_crc_table[(crc ^ p[i]) & 0xFFu] ^ (crc >> 8);
    return ~crc;
}

/* ---- ppd_buf: growable little-endian writer ---- */
PPD_API ppd_status ppd_buf_put(ppd_buf *b, const void *p, size_t n) {
    if (!b) return PPD_ERR_INVALID_ARG;
    if (b->failed) return PPD_ERR_OUT_OF_MEMORY;
    if (n == 0) return PPD_OK;
    if (!p) return PPD_ERR_INVALID_ARG;
    if (n > SIZE_MAX - b->len) { b->failed = 1; return PPD_ERR_OUT_OF_MEMORY; }
    if (b->len + n > b->cap) {
        /* Grow by doubling through malloc+copy, so allocators without a
           realloc hook work too. */
        size_t cap = b->cap ? b->cap : 256;
        unsigned char *nd;
        while (cap < b->len + n) {
            if (cap > SIZE_MAX / 2) { cap = b->len + n; break; }
            cap *= 2;
        }
        nd = (unsigned char *)ppd_malloc(&b->allocator, cap);
        if (!nd) { b->failed = 1; return PPD_ERR_OUT_OF_MEMORY; }
        if (b->len) memcpy(nd, b->data, b->len);
        ppd_free(&b->allocator, b->data);
        b->data = nd;
        b->cap = cap;
    }
    memcpy(b->data + b->len, p, n);
    b->len += n;
    return PPD_OK;
}

PPD_API ppd_status ppd_buf_put_u32(ppd_buf *b, uint32_t v) {
    unsigned char t[4] = {0, 0, 0, 0};
    ppd__io_le32_put(t, v);
    return ppd_buf_put(b, t, 4);
}
PPD_API ppd_status ppd_buf_put_i32(ppd_buf *b, int32_t v) {
    /* two's-complement bit pattern; the unsigned conversion is well defined */
    return ppd_buf_put_u32(b, (uint32_t)v);
}
PPD_API ppd_status ppd_buf_put_u64(ppd_buf *b, uint64_t v) {
    unsigned char t[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    ppd__io_le64_put(t, v);
    return ppd_buf_put(b, t, 8);
}
PPD_API ppd_status ppd_buf_put_f64(ppd_buf *b, double v) {
    return ppd_buf_put_u64(b, ppd__io_f64_bits(v));
}
PPD_API ppd_status ppd_buf_put_f32s(ppd_buf *b, const float *v, size_t n) {
    unsigned char t[256];
    size_t i, k = 0;
    if (n && !v) return PPD_ERR_INVALID_ARG;
    for (i = 0; i < n; i++) {
        ppd__io_le32_put(t + k, ppd__io_f32_bits(v[i]));
        k += 4;
        if (k == sizeof t) { PPD__TRY(ppd_buf_put(b, t, k)); k = 0; }
    }
    return k ? ppd_buf_put(b, t, k) : (b && b->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK);
}
PPD_API ppd_status ppd_buf_puts(ppd_buf *b, const char *s, size_t n) {
    PPD__TRY(ppd_buf_put(b, s, n));
    PPD__TRY(ppd_buf_put(b, "", 1));
    b->len--;   /* the terminator stays in the buffer, outside len */
    return PPD_OK;
}

PPD_API ppd_status ppd_buf_printf(ppd_buf *b, const char *fmt, ...) {
    char tmp[512], *big = NULL;
    const char *src = tmp;
    va_list ap;
    int n;
    ppd_status s;
    if (!b || !fmt) return PPD_ERR_INVALID_ARG;
    if (b->failed) return PPD_ERR_OUT_OF_MEMORY;
    va_start(ap, fmt);
    n = vsnprintf(tmp, sizeof tmp, fmt, ap);
    va_end(ap);
    if (n < 0) { b->failed = 1; return PPD_ERR_INVALID_ARG; }
    if ((size_t)n >= sizeof tmp) {
        big = (char *)ppd_malloc(&b->allocator, (size_t)n + 1);
        if (!big) { b->failed = 1; return PPD_ERR_OUT_OF_MEMORY; }
        va_start(ap, fmt);
        vsnprintf(big, (size_t)n + 1, fmt, ap);
        va_end(ap);
        src = big;
    }
    s = ppd_buf_puts(b, src, (size_t)n);
    ppd_free(&b->allocator, big);
    return s;
}

PPD_API ppd_status ppd_buf_put_str(ppd_buf *b, const char *s) {
    size_t n;
    if (!s) return PPD_ERR_INVALID_ARG;
    n = strlen(s);
    if ((uint64_t)n > 0xFFFFFFFFu) return PPD_ERR_INVALID_ARG;
    PPD__TRY(ppd_buf_put_u32(b, (uint32_t)n));
    return ppd_buf_put(b, s, n);
}
PPD_API void ppd_buf_free(ppd_buf *b) {
    if (!b) return;
    ppd_free(&b->allocator, b->data);
    b->data = NULL;
    b->len = b->cap = 0;
    b->failed = 0;
}

/* ---- ppd_rd: bounds-checked reader ---- */
PPD_API ppd_status ppd_rd_get(ppd_rd *r, void *dst, size_t n, const char *what) {
    if (!r) return PPD_ERR_INVALID_ARG;
    if (r->pos > r->len || n > r->len - r->pos)
        return ppd_err_set(r->err, PPD_ERR_FORMAT,
                           "truncated at byte %lu reading %s (need %lu bytes, %lu left)",
                           (unsigned long)r->pos, what ? what : "data", (unsigned long)n,
                           (unsigned long)(r->pos > r->len ? 0 : r->len - r->pos));
    if (n) { if (dst) memcpy(dst, r->p + r->pos, n); }
    r->pos += n;
    return PPD_OK;
}
/* The fixed-size readers: n (4 or 8) little-endian bytes as the unsigned
   pattern u, which conv turns into *v (nothing is stored on failure). */
#define PPD__RD_FIXED(name, type, n, conv)                                  \
    PPD_API ppd_status name(ppd_rd *r, type *v, const char *what) {         \
        unsigned char t[8] = {0, 0, 0, 0, 0, 0, 0, 0};                      \
        uint64_t u;                                                         \
        PPD__TRY(ppd_rd_get(r, t, n, what));                                \
        u = (n) == 8 ? ppd__io_le64(t) : (uint64_t)ppd__io_le32(t);         \
        if (v) *v = conv;                                                   \
        return PPD_OK;                                                      \
    }
PPD__RD_FIXED(ppd_rd_u32, uint32_t, 4, (uint32_t)u)
/* i32: the two's-complement pattern mapped back without implementation-defined casts */
PPD__RD_FIXED(ppd_rd_i32, int32_t, 4, u <= 0x7FFFFFFFu ? (int32_t)u : (int32_t)(u - 0x80000000u) - (int32_t)0x7FFFFFFF - 1)
PPD__RD_FIXED(ppd_rd_u64, uint64_t, 8, u)
PPD__RD_FIXED(ppd_rd_f64, double, 8, ppd__io_bits_f64(u))
#undef PPD__RD_FIXED
PPD_API ppd_status ppd_rd_f32s(ppd_rd *r, float *v, size_t n, const char *what) {
    size_t i;
    const unsigned char *p;
    if (!r) return PPD_ERR_INVALID_ARG;
    if (n > SIZE_MAX / 4) return ppd_err_set(r->err, PPD_ERR_FORMAT, "%s: count %lu too large",
                                             what ? what : "floats", (unsigned long)n);
    PPD__TRY(ppd_rd_get(r, NULL, n * 4, what));
    if (v && n) {
        p = r->p + (r->pos - n * 4);
        for (i = 0; i < n; i++) v[i] = ppd__io_bits_f32(ppd__io_le32(p + 4 * i));
    }
    return PPD_OK;
}
PPD_API ppd_status ppd_rd_str(ppd_rd *r, char *dst, size_t cap, const char *what) {
    uint32_t n;
    size_t pos0;
    if (!r || !dst || cap == 0) return PPD_ERR_INVALID_ARG;
    pos0 = r->pos;
    PPD__TRY(ppd_rd_u32(r, &n, what));
    if ((uint64_t)n >= (uint64_t)cap) {
        r->pos = pos0;
        return ppd_err_set(r->err, PPD_ERR_FORMAT, "%s at byte %lu: string of %lu bytes, at most %lu allowed",
                           what ? what : "string", (unsigned long)pos0, (unsigned long)n,
                           (unsigned long)(cap - 1));
    }
    if (ppd_rd_get(r, dst, n, what) != PPD_OK) { r->pos = pos0; return PPD_ERR_FORMAT; }
    dst[n] = '\0';
    return PPD_OK;
}

/* ---- whole files ---- */
static const char *ppd__io_strerror(int e) { return e ? strerror(e) : "unknown error"; }

/* Temp-file suffix unique per process and per calling thread without any
   global state: the pid and the address of a stack object of the caller. */
static void ppd__io_tmp_suffix(char *dst, size_t cap, const void *stack_addr) {
    unsigned long pid = 0;
#if defined(PPD__IO_POSIX)
    pid = (unsigned long)getpid();
#elif defined(_WIN32)
    pid = (unsigned long)_getpid();
#endif
    snprintf(dst, cap, ".tmp.%lu.%lx", pid, (unsigned long)(uintptr_t)stack_addr);
}

#if defined(PPD__IO_POSIX)
/* Best effort: make the rename itself durable by syncing the directory. */
static void ppd__io_sync_dir(const char *path) {
    const char *slash = strrchr(path, '/');
    char dir[4096];
    FILE *d;
    size_t k;
    if (!slash) { dir[0] = '.'; dir[1] = '\0'; }
    else {
        k = (size_t)(slash - path);
        if (k == 0) k = 1;                      /* "/file" -> "/" */
        if (k >= sizeof dir) return;
        memcpy(dir, path, k);
        dir[k] = '\0';
    }
    d = fopen(dir, "r");
    if (!d) return;
    (void)fsync(fileno(d));
    fclose(d);
}
#endif

/* Open a fresh temporary file next to path for writing: *tmp (allocated,
   ppd_free it) = path + a per-process, per-call suffix. */
static ppd_status ppd__io_open_tmp(const char *path, char **tmp, FILE **f, ppd_err *err) {
    char suffix[64];
    size_t pl = strlen(path), sl;
    int e;
    *f = NULL;
    ppd__io_tmp_suffix(suffix, sizeof suffix, f);
    sl = strlen(suffix);
    *tmp = (char *)ppd_malloc(NULL, pl + sl + 1);
    if (!*tmp) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "write '%s': out of memory", path);
    memcpy(*tmp, path, pl);
    memcpy(*tmp + pl, suffix, sl + 1);
    errno = 0;
    *f = fopen(*tmp, "wb");
    if (!*f) {
        e = errno;
        ppd_free(NULL, *tmp); *tmp = NULL;
        return ppd_err_set(err, PPD_ERR_IO, "cannot write '%s': %s", path, ppd__io_strerror(e));
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_io_write_atomic(const char *path, const void *data, size_t n, ppd_err *err) {
    char *tmp;
    const char *stage = NULL;
    FILE *f = NULL;
    int e = 0;
    if (!path || !path[0]) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "write: empty output path");
    if (n && !data) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "write '%s': data is NULL but n = %lu",
                                       path, (unsigned long)n);
    PPD__TRY(ppd__io_open_tmp(path, &tmp, &f, err));
    if (n && fwrite(data, 1, n, f) != n) { e = errno; stage = "write"; }
    else if (fflush(f) != 0) { e = errno; stage = "flush"; }
#if defined(PPD__IO_POSIX)
    else if (fsync(fileno(f)) != 0) { e = errno; stage = "fsync"; }
#endif
    if (fclose(f) != 0 && !stage) { e = errno; stage = "close"; }
    if (!stage) {
        errno = 0;
        if (rename(tmp, path) != 0) {
#if defined(_WIN32)
            /* Windows rename refuses to replace: fall back (not atomic there). */
            if (remove(path) != 0 || rename(tmp, path) != 0)
#endif
            { e = errno; stage = "rename"; }
        }
    }
    if (stage) {
        remove(tmp);
        ppd_free(NULL, tmp);
        return ppd_err_set(err, PPD_ERR_IO, "cannot write '%s' (%s failed): %s", path, stage,
                           ppd__io_strerror(e));
    }
    ppd_free(NULL, tmp);
#if defined(PPD__IO_POSIX)
    ppd__io_sync_dir(path);
#endif
    return PPD_OK;
}

PPD_API ppd_status ppd_io_check_writable(const char *path, ppd_err *err) {
    char *tmp;
    FILE *f = NULL;
    int e;
    if (!path || !path[0]) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "output path is empty");
    PPD__TRY(ppd__io_open_tmp(path, &tmp, &f, err));
    fclose(f); remove(tmp);
    ppd_free(NULL, tmp);
    /* an existing directory would make the final rename fail */
    f = fopen(path, "rb");
    if (f) {
        int c;
        errno = 0;
        c = fgetc(f);
        e = errno;
        fclose(f);
        if (c == EOF && e == EISDIR)
            return ppd_err_set(err, PPD_ERR_IO, "cannot write '%s': it is a directory", path);
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_io_read_file(const char *path, void **data, size_t *n,
                                    const ppd_allocator *a, ppd_err *err) {
    FILE *f;
    unsigned char *buf = NULL;
    size_t len = 0, cap = 0;
    long hint;
    int e;
    if (!path || !data || !n) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "read: NULL path or output");
    *data = NULL;
    *n = 0;
    errno = 0;
    f = fopen(path, "rb");
    if (!f) { e = errno; return ppd_err_set(err, PPD_ERR_IO, "cannot open '%s': %s", path, ppd__io_strerror(e)); }
    /* The size is only a hint (files may change; pipes have none). */
    hint = -1;
    if (fseek(f, 0, SEEK_END) == 0) { hint = ftell(f); if (fseek(f, 0, SEEK_SET) != 0) hint = -2; }
    if (hint == -2) { fclose(f); return ppd_err_set(err, PPD_ERR_IO, "cannot read '%s': seek failed", path); }
    /* Read one byte before trusting the hint: a directory opens fine on some
       systems but fails here (EISDIR) and reports a meaningless size. */
    {
        int c0;
        errno = 0;
        c0 = fgetc(f);
        if (c0 == EOF && ferror(f)) {
            e = errno;
            fclose(f);
            return ppd_err_set(err, PPD_ERR_IO, "error reading '%s': %s", path, ppd__io_strerror(e));
        }
        if (c0 != EOF && ungetc(c0, f) == EOF) {
            fclose(f);
            return ppd_err_set(err, PPD_ERR_IO, "cannot read '%s': ungetc failed", path);
        }
    }
    cap = hint > 0 ? (size_t)hint + 1 : 4096;
    for (;;) {
        size_t got;
        if (len == cap || !buf) {
            size_t ncap = buf ? (cap > SIZE_MAX / 2 ? SIZE_MAX : cap * 2) : cap;
            unsigned char *nb = ncap > len ? (unsigned char *)ppd_malloc(a, ncap) : NULL;
            if (!nb) {
                fclose(f);
                ppd_free(a, buf);
                return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "reading '%s': out of memory at %lu bytes",
                                   path, (unsigned long)ncap);
            }
            if (len) memcpy(nb, buf, len);
            ppd_free(a, buf);
            buf = nb;
            cap = ncap;
        }
        errno = 0;
        got = fread(buf + len, 1, cap - len, f);
        len += got;
        if (len < cap) {
            if (ferror(f)) {
                e = errno;
                fclose(f);
                ppd_free(a, buf);
                return ppd_err_set(err, PPD_ERR_IO, "error reading '%s': %s", path, ppd__io_strerror(e));
            }
            break;                              /* short read: end of file */
        }
    }
    fclose(f);
    *data = buf;
    *n = len;
    return PPD_OK;
}

/* ---- .npy ---- */
typedef struct ppd__npy_lex { const char *p, *end; } ppd__npy_lex;

static void ppd__npy_ws(ppd__npy_lex *l) {
    while (l->p < l->end && (*l->p == ' ' || *l->p == '\t' || *l->p == '\n' || *l->p == '\r')) l->p++;
}
/* A quoted Python string without escapes ('...' or "..."); 0 on failure. */
static int ppd__npy_str(ppd__npy_lex *l, char *dst, size_t cap) {
    char q;
    size_t k = 0;
    if (l->p >= l->end || (*l->p != '\'' && *l->p != '"')) return 0;
    q = *l->p++;
    while (l->p < l->end && *l->p != q) {
        if (*l->p == '\\' || k + 1 >= cap) return 0;
        dst[k++] = *l->p++;
    }
    if (l->p >= l->end) return 0;
    l->p++;
    dst[k] = '\0';
    return 1;
}
static int ppd__npy_word(ppd__npy_lex *l, const char *w) {
    size_t k = strlen(w);
    if ((size_t)(l->end - l->p) < k || memcmp(l->p, w, k) != 0) return 0;
    l->p += k;
    return 1;
}
/* "(d0, d1, ...)" with optional trailing comma and Python-2 'L' suffixes. */
static ppd_status ppd__npy_shape(ppd__npy_lex *l, ppd_array *out, ppd_err *err) {
    int nd = 0;
    if (l->p >= l->end || *l->p != '(') return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: 'shape' is not a tuple");
    l->p++;
    for (;;) {
        size_t v = 0;
        int digits = 0;
        ppd__npy_ws(l);
        if (l->p < l->end && *l->p == ')') { l->p++; break; }
        while (l->p < l->end && *l->p >= '0' && *l->p <= '9') {
            size_t d = (size_t)(*l->p - '0');
            if (v > (SIZE_MAX - d) / 10)
                return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: shape[%d] overflows size_t", nd);
            v = v * 10 + d;
            digits++;
            l->p++;
        }
        if (!digits) return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: shape[%d] is not a non-negative integer", nd);
        if (l->p < l->end && *l->p == 'L') l->p++;
        if (nd >= PPD_NPY_MAX_DIM)
            return ppd_err_set(err, PPD_ERR_UNSUPPORTED, "npy: more than PPD_NPY_MAX_DIM = %d dimensions",
                               PPD_NPY_MAX_DIM);
        out->shape[nd++] = v;
        ppd__npy_ws(l);
        if (l->p < l->end && *l->p == ',') { l->p++; continue; }
        if (l->p < l->end && *l->p == ')') { l->p++; break; }
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: bad character in shape tuple");
    }
    out->ndim = nd;
    return PPD_OK;
}

/* Clamp instead of relying on out-of-range double->float conversion. */
static float ppd__io_f64_to_f32(double d) {
    if (d > (double)FLT_MAX) return HUGE_VALF;
    if (d < -(double)FLT_MAX) return -HUGE_VALF;
    return (float)d;
}

PPD_API ppd_status ppd_npy_parse(const void *buf, size_t n, ppd_array *out,
                                 const ppd_allocator *a, ppd_err *err) {
    const unsigned char *b = (const unsigned char *)buf;
    ppd__npy_lex l;
    size_t hlen, hoff, esz, nbytes, i;
    char key[32], descr[32];
    int have_descr = 0, have_fortran = 0, have_shape = 0, fortran = 0, big = 0, d;
    ppd_array arr;
    if (!out) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy: output array is NULL");
    memset(out, 0, sizeof *out);
    if (!b && n) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy: buffer is NULL");
    memset(&arr, 0, sizeof arr);
    if (n < 10 || memcmp(b, "\x93NUMPY", 6) != 0)
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy: bad magic (not a .npy file, %lu bytes)", (unsigned long)n);
    if (b[6] == 1) { hlen = (size_t)b[8] | ((size_t)b[9] << 8); hoff = 10; }
    else if (b[6] == 2 || b[6] == 3) {
        if (n < 12) return ppd_err_set(err, PPD_ERR_FORMAT, "npy: truncated header (%lu bytes)", (unsigned long)n);
        hlen = (size_t)ppd__io_le32(b + 8);
        hoff = 12;
    } else
        return ppd_err_set(err, PPD_ERR_VERSION, "npy: format version %d.%d (supported: 1.0, 2.0, 3.0)", b[6], b[7]);
    if (hlen > n - hoff)
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy: truncated header: needs %lu bytes, file has %lu",
                           (unsigned long)hlen, (unsigned long)(n - hoff));
    l.p = (const char *)b + hoff;
    l.end = l.p + hlen;
    ppd__npy_ws(&l);
    if (l.p >= l.end || *l.p != '{') return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: expected '{'");
    l.p++;
    for (;;) {
        ppd__npy_ws(&l);
        if (l.p < l.end && *l.p == '}') { l.p++; break; }
        if (!ppd__npy_str(&l, key, sizeof key)) return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: expected a quoted key");
        ppd__npy_ws(&l);
        if (l.p >= l.end || *l.p != ':') return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: expected ':' after '%s'", key);
        l.p++;
        ppd__npy_ws(&l);
        if (!strcmp(key, "descr")) {
            if (l.p < l.end && *l.p == '[')
                return ppd_err_set(err, PPD_ERR_UNSUPPORTED, "npy: structured dtype (need '<f4' or '<f8')");
            if (!ppd__npy_str(&l, descr, sizeof descr)) return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: bad 'descr'");
            have_descr = 1;
        } else if (!strcmp(key, "fortran_order")) {
            if (ppd__npy_word(&l, "True")) fortran = 1;
            else if (ppd__npy_word(&l, "False")) fortran = 0;
            else return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: 'fortran_order' is not True/False");
            have_fortran = 1;
        } else if (!strcmp(key, "shape")) {
            PPD__TRY(ppd__npy_shape(&l, &arr, err));
            have_shape = 1;
        } else
            return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: unknown key '%s'", key);
        ppd__npy_ws(&l);
        if (l.p < l.end && *l.p == ',') { l.p++; continue; }
        if (l.p < l.end && *l.p == '}') { l.p++; break; }
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: expected ',' or '}' after '%s'", key);
    }
    ppd__npy_ws(&l);
    while (l.p < l.end && *l.p == '\0') l.p++;     /* tolerate NUL padding */
    if (l.p != l.end) return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: junk after the dictionary");
    if (!have_descr || !have_fortran || !have_shape)
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: missing key '%s'",
                           !have_descr ? "descr" : !have_fortran ? "fortran_order" : "shape");
    /* '<' little-endian; '|' and '=' are taken as little-endian (numpy writes
       '<' itself; '>' big-endian is byte-swapped). */
    if (strlen(descr) != 3 || descr[1] != 'f' || (descr[2] != '4' && descr[2] != '8') ||
        !strchr("<>|=", descr[0]))
        return ppd_err_set(err, PPD_ERR_UNSUPPORTED, "npy: dtype '%s' (need float32 '<f4' or float64 '<f8')", descr);
    big = descr[0] == '>';
    esz = descr[2] == '4' ? 4 : 8;
    if (fortran)
        return ppd_err_set(err, PPD_ERR_UNSUPPORTED,
                           "npy: fortran_order True (save a C-ordered array: np.ascontiguousarray)");
    arr.size = 1;
    for (d = 0; d < arr.ndim; d++) {
        if (arr.shape[d] && arr.size > SIZE_MAX / arr.shape[d])
            return ppd_err_set(err, PPD_ERR_FORMAT, "npy: shape too large (element count overflows)");
        arr.size *= arr.shape[d];
    }
    if (arr.size > SIZE_MAX / 8)
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy: shape too large (byte count overflows)");
    nbytes = arr.size * esz;
    if (nbytes > n - hoff - hlen)
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy: truncated data: expected %lu bytes, got %lu",
                           (unsigned long)nbytes, (unsigned long)(n - hoff - hlen));
    arr.data = (float *)ppd_malloc(a, arr.size ? arr.size * sizeof(float) : 1);
    if (!arr.data) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "npy: out of memory for %lu floats",
                                      (unsigned long)arr.size);
    b += hoff + hlen;
    for (i = 0; i < arr.size; i++) {
        const unsigned char *q = b + i * esz;
        unsigned char t[8];
        if (big) { size_t k; for (k = 0; k < esz; k++) t[k] = q[esz - 1 - k]; q = t; }
        arr.data[i] = esz == 4 ? ppd__io_bits_f32(ppd__io_le32(q)) : ppd__io_f64_to_f32(ppd__io_bits_f64(ppd__io_le64(q)));
    }
    *out = arr;
    return PPD_OK;
}

/* Prefix a message with the file name: "'path': reason". */
static ppd_status ppd__io_prefix(ppd_err *err, ppd_status s, const char *path) {
    char m[sizeof err->msg];
    if (!err) return s;
    memcpy(m, err->msg, sizeof m);
    m[sizeof m - 1] = '\0';
    return ppd_err_set(err, s, "'%s': %s", path, m);
}

PPD_API ppd_status ppd_npy_load(const char *path, ppd_array *out, const ppd_allocator *a, ppd_err *err) {
    void *img;
    size_t n;
    ppd_status s;
    if (!out) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy: output array is NULL");
    memset(out, 0, sizeof *out);
    PPD__TRY(ppd_io_read_file(path, &img, &n, a, err));
    s = ppd_npy_parse(img, n, out, a, err);
    ppd_free(a, img);
    return s == PPD_OK ? s : ppd__io_prefix(err, s, path);
}

PPD_API void ppd_array_free(ppd_array *arr, const ppd_allocator *a) {
    if (!arr) return;
    ppd_free(a, arr->data);
    memset(arr, 0, sizeof *arr);
}

static ppd_status ppd__npy_save(const char *path, const void *data, int f64, int ndim,
                                const size_t *shape, ppd_err *err) {
    char hdr[640];
    int k, d;
    size_t count = 1, i, total;
    ppd_buf b;
    ppd_status s;
    if (ndim < 0 || ndim > PPD_NPY_MAX_DIM)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy save '%s': ndim %d outside [0, %d]",
                           path ? path : "", ndim, PPD_NPY_MAX_DIM);
    if (ndim > 0 && !shape) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy save: shape is NULL");
    for (d = 0; d < ndim; d++) {
        if (shape[d] && count > SIZE_MAX / 8 / shape[d])
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy save: shape too large");
        count *= shape[d];
    }
    if (count && !data) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy save: data is NULL");
    k = snprintf(hdr, sizeof hdr, "{'descr': '%s', 'fortran_order': False, 'shape': (", f64 ? "<f8" : "<f4");
    for (d = 0; d < ndim; d++)
        k += snprintf(hdr + k, sizeof hdr - (size_t)k, d ? ", %lu" : "%lu", (unsigned long)shape[d]);
    k += snprintf(hdr + k, sizeof hdr - (size_t)k, ndim == 1 ? ",), }" : "), }");
    /* pad with spaces and a final '\n' so that the data starts 64-byte aligned */
    total = 10 + (size_t)k + 1;
    while (total % 64) { hdr[k++] = ' '; total++; }
    hdr[k++] = '\n';
    memset(&b, 0, sizeof b);
    ppd_buf_put(&b, "\x93NUMPY\x01\x00", 8);
    {
        unsigned char hl[2];
        hl[0] = (unsigned char)(k & 0xFF);
        hl[1] = (unsigned char)((k >> 8) & 0xFF);
        ppd_buf_put(&b, hl, 2);
    }
    ppd_buf_put(&b, hdr, (size_t)k);
    if (!f64) ppd_buf_put_f32s(&b, (const float *)data, count);
    else {
        const double *x = (const double *)data;
        unsigned char t[512];
        size_t m = 0;
        for (i = 0; i < count; i++) {
            ppd__io_le64_put(t + m, ppd__io_f64_bits(x[i]));
            m += 8;
            if (m == sizeof t) { ppd_buf_put(&b, t, m); m = 0; }
        }
        if (m) ppd_buf_put(&b, t, m);
    }
    if (b.failed) { ppd_buf_free(&b); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "npy save: out of memory"); }
    s = ppd_io_write_atomic(path, b.data, b.len, err);
    ppd_buf_free(&b);
    return s;
}

PPD_API ppd_status ppd_npy_save(const char *path, const float *data, int ndim,
                                const size_t *shape, ppd_err *err) {
    return ppd__npy_save(path, data, 0, ndim, shape, err);
}
PPD_API ppd_status ppd_npy_save_f64(const char *path, const double *data, int ndim,
                                    const size_t *shape, ppd_err *err) {
    return ppd__npy_save(path, data, 1, ndim, shape, err);
}

/* ---- blob files ---- */
#define PPD__BLOB_MAGIC "PPDSBI\r\n"
#define PPD__BLOB_ENDIAN 0x01020304u

static void ppd__io_kind_text(char dst[5], const unsigned char *k) {
    int i;
    for (i = 0; i < 4; i++) dst[i] = (k[i] >= 32 && k[i] < 127) ? (char)k[i] : '?';
    dst[4] = '\0';
}

PPD_API ppd_status ppd_io_parse_blob(const void *img, size_t n, const char kind[4], uint32_t max_version,
                                     uint32_t *version, ppd_buf *payload, ppd_err *err) {
    const unsigned char *b = (const unsigned char *)img;
    ppd_rd r;
    unsigned char k[4];
    char ks[5], want[5], lib[64];
    uint32_t ver, tag, crc_file, crc;
    uint64_t plen;
    size_t after;
    if (!payload) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "blob: payload buffer is NULL");
    if (!b && n) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "blob: image is NULL");
    if (n < 8 || memcmp(b, PPD__BLOB_MAGIC, 8) != 0) {
        if (n >= 7 && memcmp(b, "PPDSBI\n", 7) == 0)
            return ppd_err_set(err, PPD_ERR_FORMAT, "blob: bad magic (line endings were converted: copy in binary mode)");
        return ppd_err_set(err, PPD_ERR_FORMAT, "blob: bad magic (not a ppdsbi file)");
    }
    r.p = b; r.len = n; r.pos = 8; r.err = err;
    PPD__TRY(ppd_rd_get(&r, k, 4, "file kind"));
    ppd__io_kind_text(ks, k);
    if (kind && memcmp(k, kind, 4) != 0) {
        ppd__io_kind_text(want, (const unsigned char *)kind);
        return ppd_err_set(err, PPD_ERR_FORMAT, "blob: file kind '%s', expected '%s'", ks, want);
    }
    PPD__TRY(ppd_rd_u32(&r, &ver, "format version"));
    if (ver > max_version)
        return ppd_err_set(err, PPD_ERR_VERSION, "blob '%s': format version %lu is newer than supported %lu (upgrade ppdsbi)",
                           ks, (unsigned long)ver, (unsigned long)max_version);
    if (ver == 0) return ppd_err_set(err, PPD_ERR_FORMAT, "blob '%s': format version 0 is invalid", ks);
    PPD__TRY(ppd_rd_u32(&r, &tag, "endianness tag"));
    if (tag != PPD__BLOB_ENDIAN)
        return ppd_err_set(err, PPD_ERR_FORMAT, "blob '%s': endianness tag 0x%08lx, expected 0x01020304",
                           ks, (unsigned long)tag);
    PPD__TRY(ppd_rd_str(&r, lib, sizeof lib, "library version"));
    PPD__TRY(ppd_rd_u64(&r, &plen, "payload length"));
    after = n - r.pos;
    if (after < 4 || plen > (uint64_t)(after - 4))
        return ppd_err_set(err, PPD_ERR_FORMAT,
                           "blob '%s': truncated: header declares %llu payload bytes + 4 checksum bytes, %lu bytes follow",
                           ks, (unsigned long long)plen, (unsigned long)after);
    if (plen < (uint64_t)(after - 4))
        return ppd_err_set(err, PPD_ERR_FORMAT, "blob '%s': %llu unexpected bytes after the payload",
                           ks, (unsigned long long)((uint64_t)(after - 4) - plen));
    crc_file = ppd__io_le32(b + n - 4);
    crc = ppd_crc32(0, b, n - 4);
    if (crc != crc_file)
        return ppd_err_set(err, PPD_ERR_CHECKSUM, "blob '%s': CRC-32 0x%08lx, file says 0x%08lx (corrupt file)",
                           ks, (unsigned long)crc, (unsigned long)crc_file);
    payload->len = 0;
    payload->failed = 0;
    if (ppd_buf_put(payload, b + r.pos, (size_t)plen) != PPD_OK)
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "blob '%s': out of memory for %llu payload bytes",
                           ks, (unsigned long long)plen);
    if (version) *version = ver;
    return PPD_OK;
}

PPD_API ppd_status ppd_io_save_blob(const char *path, const char kind[4], uint32_t version,
                                    const ppd_buf *payload, ppd_err *err) {
    ppd_buf b;
    ppd_status s;
    if (!kind || !payload) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "save blob: kind or payload is NULL");
    if (payload->failed)
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "save blob '%s': the payload buffer had a failed allocation",
                           path ? path : "");
    if (version == 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "save blob: version must be >= 1");
    memset(&b, 0, sizeof b);
    b.allocator = payload->allocator;
    ppd_buf_put(&b, PPD__BLOB_MAGIC, 8);
    ppd_buf_put(&b, kind, 4);
    ppd_buf_put_u32(&b, version);
    ppd_buf_put_u32(&b, PPD__BLOB_ENDIAN);
    ppd_buf_put_str(&b, PPD_VERSION_STRING);
    ppd_buf_put_u64(&b, (uint64_t)payload->len);
    ppd_buf_put(&b, payload->data, payload->len);
    if (!b.failed) ppd_buf_put_u32(&b, ppd_crc32(0, b.data, b.len));
    if (b.failed) { ppd_buf_free(&b); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "save blob: out of memory"); }
    s = ppd_io_write_atomic(path, b.data, b.len, err);
    ppd_buf_free(&b);
    return s;
}

PPD_API ppd_status ppd_io_load_blob(const char *path, const char kind[4], uint32_t max_version,
                                    uint32_t *version, ppd_buf *payload, ppd_err *err) {
    void *img;
    size_t n;
    ppd_status s;
    PPD__TRY(ppd_io_read_file(path, &img, &n, payload ? &payload->allocator : NULL, err));
    s = ppd_io_parse_blob(img, n, kind, max_version, version, payload, err);
    ppd_free(payload ? &payload->allocator : NULL, img);
    return s == PPD_OK ? s : ppd__io_prefix(err, s, path);
}

PPD_API ppd_status ppd_io_save_object(const char *path, const char kind[4], uint32_t version, ppd_io_put_fn put,
                                      const void *obj, const ppd_allocator *a, ppd_err *err) {
    ppd_buf b;
    ppd_status s;
    if (!path || !put || !obj) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "save %.4s: NULL argument", kind);
    memset(&b, 0, sizeof b);
    if (a) b.allocator = *a;
    s = put(obj, &b);
    if (s == PPD_OK && b.failed) s = PPD_ERR_OUT_OF_MEMORY;
    if (s != PPD_OK) { ppd_buf_free(&b); return ppd_err_set(err, s, "save %.4s: serialising failed (%s)", kind, ppd_status_str(s)); }
    s = ppd_io_save_blob(path, kind, version, &b, err);
    ppd_buf_free(&b);
    return s;
}

PPD_API ppd_status ppd_io_load_object(const char *path, const char kind[4], uint32_t max_version, ppd_io_get_fn get,
                                      void *obj, const ppd_allocator *a, ppd_err *err) {
    ppd_buf b;
    ppd_rd r;
    ppd_status s;
    if (!path || !get || !obj) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "load %.4s: NULL argument", kind);
    memset(&b, 0, sizeof b);
    if (a) b.allocator = *a;
    s = ppd_io_load_blob(path, kind, max_version, NULL, &b, err);
    if (s != PPD_OK) { ppd_buf_free(&b); return s; }
    memset(&r, 0, sizeof r);
    r.p = b.data; r.len = b.len; r.err = err;
    s = get(obj, &r, a, err);
    ppd_buf_free(&b);
    return s;
}

/* ---- flat arrays of a JSON text ---- */
#define PPD__JSON_WS(c) ((c) == ' ' || (c) == '\n' || (c) == '\t' || (c) == '\r')
PPD_API const char *ppd_io_json_find(const char *json, const char *key) {
    size_t kl;
    const char *p;
    if (!json || !key || !*key) return NULL;
    kl = strlen(key);
    for (p = strstr(json, key); p; p = strstr(p + 1, key)) {
        const char *q = p + kl;
        if (p == json || p[-1] != '"' || *q != '"') continue;
        for (q++; PPD__JSON_WS(*q); q++) {}
        if (*q != ':') continue;
        for (q++; PPD__JSON_WS(*q); q++) {}
        return q;
    }
    return NULL;
}
#undef PPD__JSON_WS

PPD_API ppd_status ppd_io_json_nums(const char *json, const char *key, double *out, int cap, int *n, ppd_err *err) {
    const char *p;
    int k = 0;
    if (!json || !key || !n || (cap > 0 && !out)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "json_nums: NULL argument");
    *n = -1;
    if (!(p = ppd_io_json_find(json, key))) return PPD_OK;
    if (*p != '[') return ppd_err_set(err, PPD_ERR_FORMAT, "json: \"%s\" is not an array of numbers", key);
    p++;
    while (*p && *p != ']') {
        char *end;
        double v;
        while (*p == ' ' || *p == ',' || *p == '\n' || *p == '\t' || *p == '\r') p++;
        if (*p == ']') break;
        v = strtod(p, &end);
        if (end == p) return ppd_err_set(err, PPD_ERR_FORMAT, "json: \"%s\" entry %d is not a number", key, k);
        if (k < cap) out[k] = v;
        k++;
        p = end;
    }
    if (*p != ']') return ppd_err_set(err, PPD_ERR_FORMAT, "json: \"%s\" is not closed", key);
    *n = k;
    return PPD_OK;
}

/* =========================================================================
   >>ode (implementation)  Dormand-Prince 5(4), FSAL, dense output (DOPRI5)
   ========================================================================= */
/* Butcher tableau (Dormand & Prince 1980; Hairer, Norsett & Wanner 1993, Table II.5.2). */
#define PPD__DP_C2 (1.0 / 5.0)
#define PPD__DP_C3 (3.0 / 10.0)
#define PPD__DP_C4 (4.0 / 5.0)
#define PPD__DP_C5 (8.0 / 9.0)

PPD_API void ppd_ode_dense(const ppd_ode_step *st, double t, double *y) {
    int i, n = st->n;
    double th = (st->h != 0.0) ? (t - st->t_old) / st->h : 0.0, th1 = 1.0 - th;
    const double *c = st->cont;
    for (i = 0; i < n; i++)
        y[i] = c[i] + th * (c[n + i] + th1 * (c[2 * n + i] + th * (c[3 * n + i] + th1 * c[4 * n + i])));
}

/* RMS error norm of the embedded estimate, scaled by atol + rtol max(|y|, |ynew|). */
static double ppd__ode_norm(int n, const double *e, const double *y0, const double *y1,
                            double rtol, double atol) {
    double s = 0.0;
    int i;
    for (i = 0; i < n; i++) {
        double sc = atol + rtol * PPD__MAX(fabs(y0[i]), fabs(y1[i]));
        double r = e[i] / sc;
        s += r * r;
    }
    return sqrt(s / (double)n);
}

/* Illinois regula falsi, the bracket update: c (f(c) = fc) replaces b when
   c_like_b (same sign as fb), else a; an end kept twice in a row has its f
   halved (Dowell & Jarratt 1971). side: 0 before the first update. Shared
   by the ODE event locator and >>line's thermal balance. */
static void ppd__illinois_keep(double *a, double *fa, double *b, double *fb, double c, double fc, int c_like_b,
                               int *side) {
    if (c_like_b) {
        *b = c; *fb = fc;
        if (*side == -1) *fa *= 0.5;
        *side = -1;
    } else {
        *a = c; *fa = fc;
        if (*side == 1) *fb *= 0.5;
        *side = 1;
    }
}

static int ppd__ode_finite(int n, const double *v) {
    int i;
    for (i = 0; i < n; i++) if (!isfinite(v[i])) return 0;
    return 1;
}

/* Long because: one Dormand-Prince 5(4) step loop whose
   Butcher tableau, PI step-size controller, event bracketing and dense
   output share the stage vectors and the controller state; split apart they
   would pass a dozen arrays and scalars through every call, as the
   reference codes (Hairer's DOPRI5) also keep them in one routine. */
PPD_API ppd_status ppd_ode_integrate(const ppd_ode_desc *d, double t0, double t1, double *y,
                                     double *work, size_t nwork, ppd_ode_stats *stats,
                                     ppd_err *err) {
    static const double a21 = 1.0 / 5.0;
    static const double a31 = 3.0 / 40.0, a32 = 9.0 / 40.0;
    static const double a41 = 44.0 / 45.0, a42 = -56.0 / 15.0, a43 = 32.0 / 9.0;
    static const double a51 = 19372.0 / 6561.0, a52 = -25360.0 / 2187.0, a53 = 64448.0 / 6561.0,
                        a54 = -212.0 / 729.0;
    static const double a61 = 9017.0 / 3168.0, a62 = -355.0 / 33.0, a63 = 46732.0 / 5247.0,
                        a64 = 49.0 / 176.0, a65 = -5103.0 / 18656.0;
    static const double a71 = 35.0 / 384.0, a73 = 500.0 / 1113.0, a74 = 125.0 / 192.0,
                        a75 = -2187.0 / 6784.0, a76 = 11.0 / 84.0;
    static const double e1 = 71.0 / 57600.0, e3 = -71.0 / 16695.0, e4 = 71.0 / 1920.0,
                        e5 = -17253.0 / 339200.0, e6 = 22.0 / 525.0, e7 = -1.0 / 40.0;
    static const double d1 = -12715105075.0 / 11282082432.0, d3 = 87487479700.0 / 32700410799.0,
                        d4 = -10690763975.0 / 1880347072.0, d5 = 701980252875.0 / 199316789632.0,
                        d6 = -1453857185.0 / 822651844.0, d7 = 69997945.0 / 29380423.0;
    ppd_ode_stats st;
    int n, i, fixed, last_rejected = 0, bad_evals = 0;
    double rtol, atol, hmin, hmax, safety, fmin, fmax, span, dir, t, h, g_old = 0.0;
    double *k1, *k2, *k3, *k4, *k5, *k6, *k7, *yt, *yn, *cont, *ye;
    long max_steps;
    ppd_ode_step step;

    memset(&st, 0, sizeof st);
    st.t = t0;
    if (stats) *stats = st;
    if (!d || !d->f || d->n < 1 || !y)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_ode_integrate: need desc with n >= 1, f and y");
    n = d->n;
    if (!work || nwork < PPD_ODE_WORK(n))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "ppd_ode_integrate: work has %lu doubles, need PPD_ODE_WORK(%d) = %lu",
                           (unsigned long)nwork, n, (unsigned long)PPD_ODE_WORK(n));
    if (!isfinite(t0) || !isfinite(t1) || !ppd__ode_finite(n, y))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_ode_integrate: non-finite t0, t1 or y0");
    rtol = d->rtol > 0 ? d->rtol : 1e-8;
    atol = d->atol > 0 ? d->atol : 1e-10;
    span = fabs(t1 - t0);
    dir = (t1 >= t0) ? 1.0 : -1.0;
    hmin = d->hmin > 0 ? d->hmin : 1e-14 * PPD__MAX(span, fabs(t0));
    hmax = d->hmax > 0 ? d->hmax : span;
    safety = d->safety > 0 ? d->safety : 0.9;
    fmin = d->fac_min > 0 ? d->fac_min : 0.2;
    fmax = d->fac_max > 0 ? d->fac_max : 5.0;
    max_steps = d->max_steps > 0 ? d->max_steps : 1000000L;
    fixed = d->fixed_h > 0;
    k1 = work; k2 = k1 + n; k3 = k2 + n; k4 = k3 + n; k5 = k4 + n; k6 = k5 + n; k7 = k6 + n;
    yt = k7 + n; yn = yt + n; cont = yn + n; ye = cont + 5 * n;
    if (span == 0.0) { if (stats) *stats = st; return PPD_OK; }

    t = t0;
    st.n_eval++;
    if (d->f(d->user, t, y, k1) || !ppd__ode_finite(n, k1))
        return ppd_err_set(err, PPD_ERR_NOT_FINITE, "ppd_ode_integrate: f(t0, y0) failed or is not finite");
    if (d->event) g_old = d->event(d->user, t, y);

    /* first step: fixed, user, or Hairer's estimate from ||y||, ||f|| and ||f'||. */
    if (fixed) h = d->fixed_h;
    else if (d->h0 > 0) h = d->h0;
    else {
        double dn0 = 0, dn1 = 0, dn2 = 0, h0, h1;
        for (i = 0; i < n; i++) {
            double sc = atol + rtol * fabs(y[i]);
            dn0 += (y[i] / sc) * (y[i] / sc);
            dn1 += (k1[i] / sc) * (k1[i] / sc);
        }
        dn0 = sqrt(dn0 / n); dn1 = sqrt(dn1 / n);
        h0 = (dn0 < 1e-5 || dn1 < 1e-5) ? 1e-6 : 0.01 * dn0 / dn1;
        h0 = PPD__MIN(h0, hmax);
        for (i = 0; i < n; i++) yt[i] = y[i] + dir * h0 * k1[i];
        st.n_eval++;
        if (d->f(d->user, t + dir * h0, yt, k2) || !ppd__ode_finite(n, k2)) h1 = h0 * 1e-3;
        else {
            for (i = 0; i < n; i++) {
                double sc = atol + rtol * fabs(y[i]);
                double v = (k2[i] - k1[i]) / sc;
                dn2 += v * v;
            }
            dn2 = sqrt(dn2 / n) / h0;
            if (PPD__MAX(dn1, dn2) <= 1e-15) h1 = PPD__MAX(1e-6, h0 * 1e-3);
            else h1 = pow(0.01 / PPD__MAX(dn1, dn2), 0.2);
        }
        h = PPD__MIN(100.0 * h0, h1);
    }
    h = PPD__MIN(h, hmax);
    h = PPD__MAX(h, hmin);

    for (;;) {
        double tn, en, hs;
        int fail = 0, last = 0;
        if (st.n_steps >= max_steps) {
            st.t = t;
            if (stats) *stats = st;
            return ppd_err_set(err, PPD_ERR_MAX_STEPS, "ppd_ode_integrate: %ld steps reached at t = %.17g",
                               max_steps, t);
        }
        if (fabs(t1 - t) <= h * (1.0 + 1e-12)) { h = fabs(t1 - t); last = 1; }
        hs = dir * h;
        st.n_steps++;
        for (i = 0; i < n; i++) yt[i] = y[i] + hs * a21 * k1[i];
        fail |= d->f(d->user, t + PPD__DP_C2 * hs, yt, k2);
        for (i = 0; i < n; i++) yt[i] = y[i] + hs * (a31 * k1[i] + a32 * k2[i]);
        fail |= d->f(d->user, t + PPD__DP_C3 * hs, yt, k3);
        for (i = 0; i < n; i++) yt[i] = y[i] + hs * (a41 * k1[i] + a42 * k2[i] + a43 * k3[i]);
        fail |= d->f(d->user, t + PPD__DP_C4 * hs, yt, k4);
        for (i = 0; i < n; i++)
            yt[i] = y[i] + hs * (a51 * k1[i] + a52 * k2[i] + a53 * k3[i] + a54 * k4[i]);
        fail |= d->f(d->user, t + PPD__DP_C5 * hs, yt, k5);
        for (i = 0; i < n; i++)
            yt[i] = y[i] + hs * (a61 * k1[i] + a62 * k2[i] + a63 * k3[i] + a64 * k4[i] + a65 * k5[i]);
        fail |= d->f(d->user, t + hs, yt, k6);
        for (i = 0; i < n; i++)
            yn[i] = y[i] + hs * (a71 * k1[i] + a73 * k3[i] + a74 * k4[i] + a75 * k5[i] + a76 * k6[i]);
        tn = last ? t1 : t + hs;
        fail |= d->f(d->user, tn, yn, k7);
        st.n_eval += 6;
        if (!fail && !ppd__ode_finite(n, yn)) fail = 1;
        if (!fail && !ppd__ode_finite(n, k7)) fail = 1;
        if (fail) {
            /* f refused or overflowed: shrink hard; give up below hmin. */
            st.n_reject++;
            bad_evals++;
            h *= 0.25;
            last_rejected = 1;
            if (h < hmin || bad_evals > 60) {
                st.t = t;
                if (stats) *stats = st;
                return ppd_err_set(err, PPD_ERR_NOT_FINITE,
                                   "ppd_ode_integrate: f failed or not finite near t = %.17g", t);
            }
            continue;
        }
        if (fixed) en = 0.0;
        else {
            for (i = 0; i < n; i++)
                yt[i] = hs * (e1 * k1[i] + e3 * k3[i] + e4 * k4[i] + e5 * k5[i] + e6 * k6[i] + e7 * k7[i]);
            en = ppd__ode_norm(n, yt, y, yn, rtol, atol);
        }
        if (en <= 1.0) {
            int stop = 0;
            double fac;
            bad_evals = 0;
            st.n_accept++;
            if (en > st.err_max) st.err_max = en;
            /* dense output coefficients for this step */
            if (d->event || d->on_step) {
                for (i = 0; i < n; i++) {
                    double ydiff = yn[i] - y[i], bspl = hs * k1[i] - ydiff;
                    cont[i] = y[i];
                    cont[n + i] = ydiff;
                    cont[2 * n + i] = bspl;
                    cont[3 * n + i] = ydiff - hs * k7[i] - bspl;
                    cont[4 * n + i] = hs * (d1 * k1[i] + d3 * k3[i] + d4 * k4[i] + d5 * k5[i] + d6 * k6[i] +
                                            d7 * k7[i]);
                }
                step.n = n; step.t_old = t; step.t_new = tn; step.h = hs;
                step.y_old = y; step.y_new = yn; step.cont = cont;
            }
            if (d->event) {
                double g_new = d->event(d->user, tn, yn);
                if ((g_old < 0 && g_new >= 0) || (g_old > 0 && g_new <= 0)) {
                    /* Illinois regula falsi on the dense output */
                    double ta = t, tb = tn, ga = g_old, gb = g_new, tc = tn;
                    double etol = d->event_tol > 0 ? d->event_tol : 1e-12 * (1.0 + fabs(tn));
                    int side = 0, it;
                    for (it = 0; it < 200 && fabs(tb - ta) > etol; it++) {
                        double gc;
                        tc = (gb - ga) != 0.0 ? tb - gb * (tb - ta) / (gb - ga) : 0.5 * (ta + tb);
                        if (!((tc - ta) * (tc - tb) <= 0)) tc = 0.5 * (ta + tb);
                        ppd_ode_dense(&step, tc, ye);
                        gc = d->event(d->user, tc, ye);
                        if (gc == 0.0) { ta = tb = tc; break; }
                        ppd__illinois_keep(&ta, &ga, &tb, &gb, tc, gc, (gc < 0) == (gb < 0), &side);
                    }
                    tc = (ta == tb) ? ta : ((fabs(ga) < fabs(gb)) ? ta : tb);
                    ppd_ode_dense(&step, tc, y);
                    st.t = tc;
                    st.h_last = hs;
                    st.stopped = 1;
                    if (stats) *stats = st;
                    return PPD_OK;
                }
                g_old = g_new;
            }
            if (d->on_step && d->on_step(d->user, &step)) stop = 1;
            memcpy(y, yn, (size_t)n * sizeof *y);
            memcpy(k1, k7, (size_t)n * sizeof *k1);   /* FSAL */
            t = tn;
            st.h_last = hs;
            if (stop) { st.t = t; st.stopped = 2; if (stats) *stats = st; return PPD_OK; }
            if (last) { st.t = t; if (stats) *stats = st; return PPD_OK; }
            if (!fixed) {
                fac = (en > 0) ? safety * pow(en, -0.2) : fmax;
                fac = PPD__MIN(fac, last_rejected ? 1.0 : fmax);
                fac = PPD__MAX(fac, fmin);
                h = PPD__MIN(h * fac, hmax);
            }
            last_rejected = 0;
        } else {
            double fac = PPD__MAX(fmin, safety * pow(en, -0.2));
            st.n_reject++;
            last_rejected = 1;
            h *= PPD__MIN(fac, 1.0);
            if (h < hmin) {
                st.t = t;
                if (stats) *stats = st;
                return ppd_err_set(err, PPD_ERR_STEP_TOO_SMALL,
                                   "ppd_ode_integrate: step %.3g below hmin %.3g at t = %.17g", h, hmin, t);
            }
        }
    }
}

/* =========================================================================
   >>wind (implementation)
   Nested bracketed solves (docs/wind.md), with fast paths:
     ridge   u*(s): root of Q = d eps/du at fixed s (monotone in u on each side
             of u = ln k^2), safeguarded Newton;
     slow    S(k, lambda) = max_s eps(u*(s), s): log scan + Brent on P = d eps/ds
             along the ridge, or Brent in a bracket around a hint;
     k       Brent in ln k on g = eps0 - S (warm-started from the previous lambda);
     lambda  F = max_{s > s_A} eps(u_f*(s), s) - eps0; coarse log scan (or a
             bracket around desc->lambda_guess), then Brent in ln lambda;
     table   eps(u, s) = eps0 on the monotone branch for each s.
   ========================================================================= */
typedef struct ppd__wnd {
    double ct, st, z0, q, a, c2, w, w2;
    double k, k2, lk2, lam;
    long nev;
} ppd__wnd;

typedef struct ppd__wgeo { double s, R, z, r, bp, dlnbp, rp; } ppd__wgeo;

static void ppd__wind_geo(const ppd__wnd *W, double s, ppd__wgeo *g) {
    double qq;
    g->s = s;
    g->R = 1.0 + s * W->ct;
    g->z = W->z0 + s * W->st;
    g->r = sqrt(g->R * g->R + g->z * g->z);
    qq = 1.0 + W->q * (g->R - 1.0);
    g->bp = W->a / (g->R * qq);
    g->dlnbp = -(1.0 / g->R + W->q / qq) * W->ct;
    g->rp = (g->R * W->ct + g->z * W->st) / g->r;
}

/* eps, Q = d eps/du, dQ/du and P = d eps/ds at (u = ln rho, s). Any output may be NULL. */
static void ppd__wind_ev(ppd__wnd *W, const ppd__wgeo *g, double u, double *eps, double *Q,
                         double *dQ, double *P) {
    double rho = exp(u), M2 = W->k2 / rho, D = 1.0 - M2;
    double vp2 = W->k2 * g->bp * g->bp / (rho * rho);
    double A = W->w * (g->R * g->R - W->lam) / g->R;
    double Wv = (W->w != 0.0) ? A * M2 / D : 0.0;
    W->nev++;
    /* W^2/2 - w^2 R^2/2 written as v_phi^2/2 - w R v_phi: no cancellation at large R */
    if (eps) {
        /* v_phi from its closed form: w R + W cancels badly at large R */
        double vphi = (W->w != 0.0) ? W->w * (g->R * g->R - M2 * W->lam) / (g->R * D) : 0.0;
        *eps = 0.5 * vp2 + 0.5 * vphi * vphi - W->w * g->R * vphi + W->c2 * u - 1.0 / g->r;
    }
    if (Q) *Q = W->c2 - vp2 - ((W->w != 0.0) ? Wv * Wv / D : 0.0);
    if (dQ) {
        double D2 = D * D;
        *dQ = 2.0 * vp2 + ((W->w != 0.0) ? A * A * M2 * M2 * (2.0 + M2) / (D2 * D2) : 0.0);
    }
    if (P)
        *P = vp2 * g->dlnbp +
             ((W->w != 0.0) ? Wv * (M2 * W->w / D) * (1.0 + W->lam / (g->R * g->R)) * W->ct : 0.0) +
             g->rp / (g->r * g->r) - W->w2 * g->R * W->ct;
}

/* Safeguarded Newton (rtsafe) for an increasing or decreasing f on [lo, hi]
   with f(lo), f(hi) of opposite sign. mode 0: f = Q (ridge), mode 1: f = eps - eps0. */
static double ppd__wind_newton(ppd__wnd *W, const ppd__wgeo *g, int mode, double eps0, double lo,
                               double hi, double flo, double guess) {
    double x, fx, dfx, dxold, dx;
    int it;
    /* orient so that f(lo) < 0 */
    if (flo > 0) { double t = lo; lo = hi; hi = t; }
    x = (guess > PPD__MIN(lo, hi) && guess < PPD__MAX(lo, hi)) ? guess : 0.5 * (lo + hi);
    dxold = dx = fabs(hi - lo);
    for (it = 0; it < 200; it++) {
        double e, q, dq;
        if (mode == 0) { ppd__wind_ev(W, g, x, NULL, &q, &dq, NULL); fx = q; dfx = dq; }
        else { ppd__wind_ev(W, g, x, &e, &q, NULL, NULL); fx = e - eps0; dfx = q; }
        if (fx == 0.0) return x;
        if (fx < 0) lo = x; else hi = x;
        if (((x - hi) * dfx - fx) * ((x - lo) * dfx - fx) > 0.0 || fabs(2.0 * fx) > fabs(dxold * dfx) ||
            dfx == 0.0) {
            dxold = dx;
            dx = 0.5 * (hi - lo);
            x = lo + dx;
        } else {
            dxold = dx;
            dx = fx / dfx;
            x -= dx;
        }
        if (fabs(dx) < 1e-14 * (1.0 + fabs(x)) || fabs(hi - lo) < 1e-14 * (1.0 + fabs(x))) return x;
    }
    return x;
}

/* Ridge u*(s): side +1 sub-Alfvenic (u > ln k^2), -1 super-Alfvenic. Returns
   u*; *end = 1 if Q has no sign change (bracket end taken). With w = 0 the
   ridge is v_p = c: u* = ln(k b_p / c). */
static double ppd__wind_ridge(ppd__wnd *W, const ppd__wgeo *g, int side, double guess, int *end) {
    double u0, lo, hi, qlo, qhi, step;
    int it;
    if (end) *end = 0;
    u0 = log(W->k * g->bp / sqrt(W->c2));
    if (W->w == 0.0) return u0;
    if (side > 0) {
        lo = W->lk2 + 1e-12 * (1.0 + fabs(W->lk2));
        ppd__wind_ev(W, g, lo, NULL, &qlo, NULL, NULL);
        if (qlo >= 0) { if (end) *end = 1; return lo; }
        hi = PPD__MAX(u0, lo) + 0.25;
        if (guess > lo) hi = PPD__MAX(hi, guess + 0.05);
        step = 0.5;
        for (it = 0; it < 200; it++) {
            ppd__wind_ev(W, g, hi, NULL, &qhi, NULL, NULL);
            if (qhi > 0) break;
            lo = hi; qlo = qhi; hi += step; step *= 2.0;
        }
        return ppd__wind_newton(W, g, 0, 0.0, lo, hi, qlo, guess);
    }
    hi = W->lk2 - 1e-12 * (1.0 + fabs(W->lk2));
    ppd__wind_ev(W, g, hi, NULL, &qhi, NULL, NULL);
    if (qhi <= 0) { if (end) *end = 1; return hi; }
    lo = PPD__MIN(u0, hi) - 0.25;
    if (guess < hi) lo = PPD__MIN(lo, guess - 0.05);
    step = 0.5;
    for (it = 0; it < 400; it++) {
        ppd__wind_ev(W, g, lo, NULL, &qlo, NULL, NULL);
        if (qlo < 0) break;
        hi = lo; qhi = qlo; lo -= step; step *= 2.0;
    }
    return ppd__wind_newton(W, g, 0, 0.0, lo, hi, qlo, guess);
}

/* Ridge value h(s) = eps(u*(s), s) and its slope P there. */
typedef struct ppd__wrp { double s, u, h, P; } ppd__wrp;
static void ppd__wind_ridge_pt(ppd__wnd *W, double s, int side, double guess, ppd__wrp *o) {
    ppd__wgeo g;
    ppd__wind_geo(W, s, &g);
    o->s = s;
    o->u = ppd__wind_ridge(W, &g, side, guess, NULL);
    ppd__wind_ev(W, &g, o->u, &o->h, NULL, NULL, &o->P);
}

/* Brent's root finder (zeroin; Brent 1973, ch. 4) in reverse communication,
   so each caller keeps its own evaluation with its side effects (warm
   guesses, cached points): init with a bracket f(a), f(b) of opposite signs;
   then loop { if (ppd__brent_done(&z)) break; ppd__brent_step(&z); z.fb =
   f(z.b); }. z.b is the estimate at any time (after _done, the best end). */
typedef struct ppd__brent { double a, b, c, fa, fb, fc, d, e, tol, m, xtol; } ppd__brent;

static void ppd__brent_init(ppd__brent *z, double a, double fa, double b, double fb, double xtol) {
    z->a = a; z->fa = fa; z->b = b; z->fb = fb; z->c = a; z->fc = fa;
    z->d = z->e = b - a; z->xtol = xtol; z->tol = z->m = 0.0;
}

/* Keep the root bracketed by [b, c] with |f(b)| <= |f(c)|; 1 when converged. */
static int ppd__brent_done(ppd__brent *z) {
    if ((z->fb > 0 && z->fc > 0) || (z->fb < 0 && z->fc < 0)) { z->c = z->a; z->fc = z->fa; z->d = z->e = z->b - z->a; }
    if (fabs(z->fc) < fabs(z->fb)) { z->a = z->b; z->b = z->c; z->c = z->a; z->fa = z->fb; z->fb = z->fc; z->fc = z->fa; }
    z->tol = 2.0 * DBL_EPSILON * fabs(z->b) + 0.5 * z->xtol;
    z->m = 0.5 * (z->c - z->b);
    return fabs(z->m) <= z->tol || z->fb == 0.0;
}

/* Move z->b to the next point: inverse quadratic / secant step when it
   stays inside and shrinks fast enough, else bisection. */
static void ppd__brent_step(ppd__brent *z) {
    double tol = z->tol, m = z->m, p, qq, r, sx;
    if (fabs(z->e) >= tol && fabs(z->fa) > fabs(z->fb)) {
        sx = z->fb / z->fa;
        if (z->a == z->c) { p = 2.0 * m * sx; qq = 1.0 - sx; }
        else {
            double qa = z->fa / z->fc;
            r = z->fb / z->fc;
            p = sx * (2.0 * m * qa * (qa - r) - (z->b - z->a) * (r - 1.0));
            qq = (qa - 1.0) * (r - 1.0) * (sx - 1.0);
        }
        if (p > 0) qq = -qq; else p = -p;
        if (2.0 * p < PPD__MIN(3.0 * m * qq - fabs(tol * qq), fabs(z->e * qq))) { z->e = z->d; z->d = p / qq; }
        else { z->d = m; z->e = z->d; }
    } else { z->d = m; z->e = z->d; }
    z->a = z->b; z->fa = z->fb;
    z->b += (fabs(z->d) > tol) ? z->d : (m > 0 ? tol : -tol);
}

/* Brent root of P along the ridge on [a, b] (P(a) > 0 > P(b)); returns the point. */
static void ppd__wind_ridge_max(ppd__wnd *W, int side, ppd__wrp pa, ppd__wrp pb, double stol,
                                ppd__wrp *out) {
    ppd__brent z;
    double ua = pa.u, ub = pb.u;
    ppd__wrp cur = pb;
    int it;
    ppd__brent_init(&z, pa.s, pa.P, pb.s, pb.P, stol);
    for (it = 0; it < 100; it++) {
        if (ppd__brent_done(&z)) break;
        ppd__brent_step(&z);
        ppd__wind_ridge_pt(W, z.b, side, 0.5 * (ua + ub), &cur);
        z.fb = cur.P;
        ua = ub; ub = cur.u;
    }
    if (cur.s != z.b) ppd__wind_ridge_pt(W, z.b, side, ub, &cur);
    *out = cur;
}

/* Max of the ridge value over [s0, s1] (log-spaced scan in s - base, n points)
   refined where P changes sign. *interior = 0 if the max is at an end. */
static void ppd__wind_ridge_scan(ppd__wnd *W, int side, double s0, double s1, double base, int n,
                                 double stol, ppd__wrp *best, int *interior) {
    ppd__wrp prev, cur, bestp;
    int i;
    double l0 = log(s0 - base), l1 = log(s1 - base), guess = (side > 0) ? 0.0 : W->lk2 - 1.0;
    ppd__wind_ridge_pt(W, s0, side, guess, &prev);
    bestp = prev;
    for (i = 1; i < n; i++) {
        double s = (i == n - 1) ? s1 : base + exp(l0 + (l1 - l0) * i / (n - 1));
        ppd__wind_ridge_pt(W, s, side, prev.u, &cur);
        if (prev.P > 0 && cur.P <= 0) {      /* a local maximum in between: refine it */
            ppd__wrp m;
            ppd__wind_ridge_max(W, side, prev, cur, stol * (1.0 + prev.s), &m);
            if (m.h > bestp.h) bestp = m;
        }
        if (cur.h > bestp.h) bestp = cur;
        prev = cur;
    }
    *best = bestp;
    *interior = (bestp.s > s0 && bestp.s < s1 && fabs(bestp.P) < 1e-6 * (1.0 + fabs(bestp.h))) ? 1 : 0;
}

/* The base-state Jacobi constant eps0 (rho = 1 at s = 0). */
static double ppd__wind_eps0(ppd__wnd *W) {
    ppd__wgeo g;
    double e;
    ppd__wind_geo(W, 0.0, &g);
    ppd__wind_ev(W, &g, 0.0, &e, NULL, NULL, NULL);
    return e;
}

static void ppd__wind_setk(ppd__wnd *W, double k) { W->k = k; W->k2 = k * k; W->lk2 = 2.0 * log(k); }

/* Slow-point S for the current (k, lambda): hint > 0 tries a local bracket first. */
static int ppd__wind_slow(ppd__wnd *W, double s_end, double hint, int nscan, ppd__wrp *sp) {
    int interior = 0;
    if (hint > 0 && hint < s_end) {
        ppd__wrp a, b;
        double lo = hint * 0.8, hi = PPD__MIN(hint * 1.25, 0.5 * (hint + s_end));
        ppd__wind_ridge_pt(W, lo, 1, 0.0, &a);
        if (a.P > 0) {
            ppd__wind_ridge_pt(W, hi, 1, a.u, &b);
            if (b.P <= 0) { ppd__wind_ridge_max(W, 1, a, b, 1e-13 * (1.0 + hint), sp); return 1; }
        }
    }
    ppd__wind_ridge_scan(W, 1, 0.0, s_end, -1e-4, nscan, 1e-13, sp, &interior);
    return interior;
}

/* k_max: base at the slow speed, Q(u = 0, s = 0) = 0, by bisection in ln k. */
static double ppd__wind_kmax(ppd__wnd *W) {
    ppd__wgeo g;
    double lo = log(1e-12), hi = log(1.0 - 1e-12), q;
    int it;
    ppd__wind_geo(W, 0.0, &g);
    for (it = 0; it < 200 && hi - lo > 1e-14; it++) {
        double m = 0.5 * (lo + hi);
        ppd__wind_setk(W, exp(m));
        ppd__wind_ev(W, &g, 0.0, NULL, &q, NULL, NULL);
        if (q > 0) lo = m; else hi = m;
    }
    return exp(lo);
}

/* g(k) = eps0 - S(k); *interior as in ridge_scan. */
typedef struct ppd__wkst { double s_end, hint, lnk; int nscan; ppd__wrp sp; int interior; } ppd__wkst;
static double ppd__wind_gk(ppd__wnd *W, double lnk, ppd__wkst *ks) {
    ks->lnk = lnk;
    ppd__wind_setk(W, exp(lnk));
    ks->interior = ppd__wind_slow(W, ks->s_end, ks->hint, ks->nscan, &ks->sp);
    if (ks->interior) ks->hint = ks->sp.s;
    return ppd__wind_eps0(W) - ks->sp.h;
}

/* Solve g(k) = 0 for the current lambda. Returns 0 ok, 1 NO_SLOW. */
static int ppd__wind_solve_k(ppd__wnd *W, double s_end, double kguess, double sl_hint, double ktol,
                             ppd__wkst *ks, double *kout) {
    double kmax = ppd__wind_kmax(W), a, b, fa, fb;
    int it;
    ks->s_end = s_end;
    ks->nscan = 28;
    ks->hint = sl_hint;
    b = log(kmax * (1.0 - 1e-9));
    fb = ppd__wind_gk(W, b, ks);
    if (fb >= 0) { *kout = kmax; return 1; }
    /* bracket: from the guess (or kmax) downwards by factors */
    if (kguess > 0 && kguess < kmax) {
        double x = log(kguess), fx;
        fx = ppd__wind_gk(W, x, ks);
        if (fx < 0) { b = x; fb = fx; }
        else {
            a = x; fa = fx;
            /* tighten upper end near the guess */
            {
                double x2 = PPD__MIN(x + 0.05, b), f2 = ppd__wind_gk(W, x2, ks);
                if (f2 < 0) { b = x2; fb = f2; }
            }
            goto have_bracket;
        }
    }
    a = b; fa = fb;
    {
        double step = 0.1, xmin = log(1e-6 * kmax);
        for (it = 0; it < 60; it++) {
            double x = PPD__MAX(b - step, xmin);
            fa = ppd__wind_gk(W, x, ks);
            if (fa > 0) { a = x; break; }
            b = x; fb = fa;
            if (x <= xmin) { *kout = exp(x); return 1; }
            step *= 2.0;
        }
    }
    if (!(fa > 0)) { *kout = exp(b); return 1; }
have_bracket:
    /* Brent (zeroin) in ln k */
    {
        ppd__brent z;
        ppd__brent_init(&z, a, fa, b, fb, ktol);
        for (it = 0; it < 100; it++) {
            if (ppd__brent_done(&z)) break;
            ppd__brent_step(&z);
            z.fb = ppd__wind_gk(W, z.b, ks);
        }
        b = z.b;
    }
    /* final state at b; make sure ks->sp belongs to b */
    fb = ppd__wind_gk(W, b, ks);
    *kout = exp(b);
    if (!ks->interior) {
        /* the saddle must be interior: verify with a full scan */
        ks->hint = -1.0;
        fb = ppd__wind_gk(W, b, ks);
        if (!ks->interior) return 1;
    }
    return 0;
}

/* Lambda-level evaluation: k(lambda), A reachability and F(lambda).
   code: 0 ok (F valid), 1 NO_SLOW, 2 NO_A. Hints (<= 0: none) are the slow and
   fast point positions of a nearby lambda; they only shorten the searches. */
typedef struct ppd__wlam {
    double lam, k, F, eps0, epsA, s_A;
    ppd__wrp sl, fm;
    int code, fm_interior;
} ppd__wlam;

static void ppd__wind_at_lambda(ppd__wnd *W, double lam, double kguess, double sl_hint, double fm_hint,
                                double ktol, double s_far, ppd__wlam *o) {
    ppd__wkst ks;
    double k, R_A = sqrt(lam), s0;
    memset(o, 0, sizeof *o);
    W->lam = lam;
    o->lam = lam;
    o->s_A = (R_A - 1.0) / W->ct;
    if (ppd__wind_solve_k(W, 0.999 * o->s_A, kguess, sl_hint, ktol, &ks, &k)) {
        o->code = 1; o->k = k; return;
    }
    ppd__wind_setk(W, k);
    o->k = k;
    o->sl = ks.sp;
    o->eps0 = ppd__wind_eps0(W);
    {   /* eps_A' at (rho = k^2, s_A) without the W^2 term */
        ppd__wgeo g;
        double vp2;
        ppd__wind_geo(W, o->s_A, &g);
        vp2 = g.bp * g.bp / W->k2;
        o->epsA = 0.5 * vp2 + W->c2 * W->lk2 - 1.0 / g.r - 0.5 * W->w2 * g.R * g.R;
    }
    if (!(o->eps0 > o->epsA)) { o->code = 2; return; }
    s0 = o->s_A * (1.0 + 1e-6) + 1e-9;
    o->fm_interior = 0;
    if (fm_hint > 1.2 * s0 && fm_hint < s_far) {
        ppd__wrp a, b;
        ppd__wind_ridge_pt(W, PPD__MAX(s0, fm_hint / 1.5), -1, W->lk2 - 1.0, &a);
        if (a.P > 0) {
            ppd__wind_ridge_pt(W, PPD__MIN(s_far, fm_hint * 1.5), -1, a.u, &b);
            if (b.P <= 0) {
                ppd__wind_ridge_max(W, -1, a, b, 1e-10 * fm_hint, &o->fm);
                o->fm_interior = 1;
            }
        }
    }
    if (!o->fm_interior)
        ppd__wind_ridge_scan(W, -1, s0, s_far, o->s_A, 30, 1e-10, &o->fm, &o->fm_interior);
    o->F = o->fm.h - o->eps0;
}

/* Newton polish of the critical points from a nearby lambda's solution
   (the fast path of the lambda iteration; every failure falls back to the
   bracketed searches above). Forward-difference Jacobians, damped steps. */
static int ppd__wind_lsolve(int n, double *A, double *b) {
    int i, j, c;
    for (c = 0; c < n; c++) {
        int piv = c;
        double mx = fabs(A[c * n + c]);
        for (i = c + 1; i < n; i++) if (fabs(A[i * n + c]) > mx) { mx = fabs(A[i * n + c]); piv = i; }
        if (!(mx > 0.0)) return 0;
        if (piv != c) {
            for (j = 0; j < n; j++) { double t = A[c * n + j]; A[c * n + j] = A[piv * n + j]; A[piv * n + j] = t; }
            { double t = b[c]; b[c] = b[piv]; b[piv] = t; }
        }
        for (i = c + 1; i < n; i++) {
            double f = A[i * n + c] / A[c * n + c];
            for (j = c; j < n; j++) A[i * n + j] -= f * A[c * n + j];
            b[i] -= f * b[c];
        }
    }
    for (i = n - 1; i >= 0; i--) {
        double acc = b[i];
        for (j = i + 1; j < n; j++) acc -= A[i * n + j] * b[j];
        b[i] = acc / A[i * n + i];
    }
    return 1;
}

/* slow system at v = (u, ln s, ln k): (Q, s P, eps - eps0(k)) / c^2; fast
   system at v = (u, ln s): (Q, s P) / c^2 with k fixed */
static void ppd__wind_crit_res(ppd__wnd *W, int slow, const double *v, double *r, ppd__wrp *pt) {
    ppd__wgeo g;
    double e, Q, P, sx = exp(v[1]);
    if (slow) ppd__wind_setk(W, exp(v[2]));
    ppd__wind_geo(W, sx, &g);
    ppd__wind_ev(W, &g, v[0], &e, &Q, NULL, &P);
    r[0] = Q / W->c2;
    r[1] = sx * P / W->c2;
    if (slow) r[2] = (e - ppd__wind_eps0(W)) / W->c2;
    if (pt) { pt->s = sx; pt->u = v[0]; pt->h = e; pt->P = P; }
}

static int ppd__wind_crit_newton(ppd__wnd *W, int slow, double s_lo, double s_hi, double *v, ppd__wrp *pt) {
    int n = slow ? 3 : 2, it, i, j, conv = 0;
    double r[3], rn, J[9], dv[3];
    ppd__wind_crit_res(W, slow, v, r, NULL);
    rn = fabs(r[0]) + fabs(r[1]) + (slow ? fabs(r[2]) : 0.0);
    for (it = 0; it < 30; it++) {
        double mx = 0.0, sc = 1.0;
        int ls;
        for (j = 0; j < n; j++) {
            double vh[3], rh[3], h = 1e-7;
            for (i = 0; i < n; i++) vh[i] = v[i];
            vh[j] += h;
            ppd__wind_crit_res(W, slow, vh, rh, NULL);
            for (i = 0; i < n; i++) J[i * n + j] = (rh[i] - r[i]) / h;
        }
        for (i = 0; i < n; i++) dv[i] = -r[i];
        if (!ppd__wind_lsolve(n, J, dv)) return 0;
        for (i = 0; i < n; i++) if (fabs(dv[i]) > mx) mx = fabs(dv[i]);
        if (!(mx == mx)) return 0;
        if (mx > 0.3) sc = 0.3 / mx;
        for (ls = 0; ls < 8; ls++) {
            double vt[3] = { 0.0, 0.0, 0.0 }, rt[3], rnt;   /* n is 2 or 3; init quiets cppcheck */
            for (i = 0; i < n; i++) vt[i] = v[i] + sc * dv[i];
            ppd__wind_crit_res(W, slow, vt, rt, NULL);
            rnt = fabs(rt[0]) + fabs(rt[1]) + (slow ? fabs(rt[2]) : 0.0);
            if (rnt < rn || rnt < 1e-13) {
                for (i = 0; i < n; i++) { v[i] = vt[i]; r[i] = rt[i]; }
                rn = rnt;
                break;
            }
            sc *= 0.5;
        }
        if (ls == 8) {
            if (rn < 1e-10) { conv = 1; break; }   /* at the rounding floor already */
            return 0;
        }
        if (mx * sc < 1e-11 && rn < 1e-9) { conv = 1; break; }
    }
    if (!conv) return 0;
    ppd__wind_crit_res(W, slow, v, r, pt);
    /* domain: the right side of rho = k^2 and of the Alfven point */
    if (slow ? !(v[0] > W->lk2 + 1e-9) : !(v[0] < W->lk2 - 1e-9)) return 0;
    if (!(pt->s > s_lo && pt->s < s_hi)) return 0;
    {   /* a maximum of the ridge value, not a minimum */
        ppd__wrp a, b;
        double f = slow ? 1.03 : 1.1;
        ppd__wind_ridge_pt(W, pt->s / f, slow ? 1 : -1, v[0], &a);
        ppd__wind_ridge_pt(W, pt->s * f, slow ? 1 : -1, v[0], &b);
        if (!(a.P > 0 && b.P < 0 && a.h <= pt->h && b.h <= pt->h)) return 0;
    }
    return 1;
}

/* The base (rho = 1, s = 0) must lie on the subsonic side of the slow ridge. */
static int ppd__wind_base_subsonic(ppd__wnd *W) {
    ppd__wgeo g;
    double q;
    ppd__wind_geo(W, 0.0, &g);
    ppd__wind_ev(W, &g, 0.0, NULL, &q, NULL, NULL);
    return q > 0;
}

/* at_lambda via Newton from prev (feasible, lambda nearby). Returns 1 if
   o is valid, 0 to fall back to the bracketed path. */
static int ppd__wind_at_lambda_nt(ppd__wnd *W, double lam, const ppd__wlam *prev, double s_far, ppd__wlam *o) {
    double v[3], vf[2], s_A = (sqrt(lam) - 1.0) / W->ct;
    if (!prev || prev->code != 0 || !prev->fm_interior || !(prev->sl.s > 0)) return 0;
    if (!(fabs(log(lam / prev->lam)) <= 0.3)) return 0;      /* only a nearby lambda is a safe start */
    memset(o, 0, sizeof *o);
    W->lam = lam;
    o->lam = lam;
    o->s_A = s_A;
    v[0] = prev->sl.u; v[1] = log(prev->sl.s); v[2] = log(prev->k);
    if (!ppd__wind_crit_newton(W, 1, 0.0, 0.999 * s_A, v, &o->sl)) return 0;
    ppd__wind_setk(W, exp(v[2]));
    o->k = W->k;
    if (!ppd__wind_base_subsonic(W)) return 0;   /* k > k_max: a saddle the base never reaches */
    o->eps0 = ppd__wind_eps0(W);
    {
        ppd__wgeo g;
        ppd__wind_geo(W, s_A, &g);
        o->epsA = 0.5 * g.bp * g.bp / W->k2 + W->c2 * W->lk2 - 1.0 / g.r - 0.5 * W->w2 * g.R * g.R;
    }
    if (!(o->eps0 > o->epsA)) return 0;
    vf[0] = prev->fm.u + (W->lk2 - 2.0 * log(prev->k)); vf[1] = log(prev->fm.s);
    if (!ppd__wind_crit_newton(W, 0, s_A * (1.0 + 1e-6), s_far, vf, &o->fm)) return 0;
    o->fm_interior = 1;
    o->F = o->fm.h - o->eps0;
    return 1;
}

/* "low" side of the lambda search: infeasible or folding back (F > 0). */
static int ppd__wind_low(const ppd__wlam *o) { return o->code != 0 || o->F > 0; }

/* Bracket and solve F(lambda) = 0. Returns 0 ok (best filled), or a failure
   code: 1 all NO_SLOW, 2 all NO_SLOW/NO_A, 3 no bracket, 4 lost feasibility. */
static int ppd__wind_lambda_search(ppd__wnd *W, double lmax, double lguess, const ppd_wind_warm *warm,
                                   double rtol, double s_far, int use_hints, ppd__wlam *best, int counts[4]) {
    ppd__wlam lo, hi, cur, last;
    double lam, f = 1.5, fgrow = 1.5, lmin = 1.02, kprev = -1.0, slh = -1.0, fmh = -1.0;
    int it, found = 0, n = 0, have_last = 0;
    memset(&last, 0, sizeof last);
    counts[0] = counts[1] = counts[2] = counts[3] = 0;
    lam = (lguess > lmin && lguess < lmax) ? lguess : PPD__MIN(4.0, lmax);
    if (use_hints) { f = 1.3; fgrow = 1.25; }
    if (use_hints && warm && warm->lambda > lmin && warm->lambda < lmax && warm->k > 0 && warm->s_slow > 0 &&
        warm->rho_slow > 0 && warm->s_fast > 0 && warm->rho_fast > 0) {
        /* seed the Newton path; small steps keep it usable while bracketing */
        last.lam = warm->lambda; last.k = warm->k;
        last.sl.s = warm->s_slow; last.sl.u = log(warm->rho_slow);
        last.fm.s = warm->s_fast; last.fm.u = log(warm->rho_fast);
        last.code = 0; last.fm_interior = 1;
        have_last = 1;
        lam = warm->lambda;
        f = 1.06; fgrow = 1.3;
    } else if (lguess > lmin && lguess < lmax) { f = 1.06; fgrow = 1.6; }
    memset(&lo, 0, sizeof lo);
    memset(&hi, 0, sizeof hi);
#define PPD__WIND_EVAL(L)                                                                          \
    do {                                                                                           \
        if (!(use_hints && have_last && ppd__wind_at_lambda_nt(W, (L), &last, s_far, &cur)))        \
            ppd__wind_at_lambda(W, (L), kprev, use_hints ? slh : -1.0, use_hints ? fmh : -1.0, 1e-10, \
                                s_far, &cur);                                                      \
        n++;                                                                                       \
        counts[cur.code == 1 ? 0 : cur.code == 2 ? 1 : cur.F > 0 ? 2 : 3]++;                       \
        if (cur.code == 0) {                                                                       \
            kprev = cur.k; slh = cur.sl.s; fmh = cur.fm_interior ? cur.fm.s : -1.0;                \
            if (cur.fm_interior) { last = cur; have_last = 1; }                                    \
        }                                                                                          \
    } while (0)
    PPD__WIND_EVAL(lam);
    if (ppd__wind_low(&cur)) {
        /* step up with growing factors */
        lo = cur;
        for (it = 0; it < 60 && lam < lmax; it++) {
            lam = PPD__MIN(lmax, lam * f);
            f = PPD__MIN(f * fgrow, 4.0);
            PPD__WIND_EVAL(lam);
            if (!ppd__wind_low(&cur)) { hi = cur; found = 1; break; }
            lo = cur;
        }
    } else {
        hi = cur;
        for (it = 0; it < 60 && lam > lmin; it++) {
            lam = PPD__MAX(lmin, lam / f);
            f = PPD__MIN(f * fgrow, 4.0);
            PPD__WIND_EVAL(lam);
            if (ppd__wind_low(&cur)) { lo = cur; found = 1; break; }
            hi = cur;
        }
    }
    if (!found) {
        if (counts[0] == n) return 1;
        if (counts[0] + counts[1] == n) return 2;
        return 3;
    }
    {   /* Brent in ln lambda on F_eff (infeasible counts as F = +1) */
        ppd__brent z;
        *best = hi;
        ppd__brent_init(&z, log(lo.lam), (lo.code == 0) ? lo.F : 1.0, log(hi.lam), hi.F, rtol);
        for (it = 0; it < 100; it++) {
            if (ppd__brent_done(&z)) break;
            if (best->code == 0 && fabs(best->F) <= 1e-15 * (1.0 + W->w2 * best->lam)) break;   /* rounding floor */
            ppd__brent_step(&z);
            if (!(use_hints && have_last && ppd__wind_at_lambda_nt(W, exp(z.b), &last, s_far, &cur)))
                ppd__wind_at_lambda(W, exp(z.b), best->k, use_hints ? best->sl.s : -1.0,
                                    use_hints && best->fm_interior ? best->fm.s : -1.0, 0.01 * rtol, s_far, &cur);
            if (cur.code == 0 && cur.fm_interior) { last = cur; have_last = 1; }
            z.fb = (cur.code == 0) ? cur.F : 1.0;
            if (cur.code == 0 && (fabs(cur.F) <= fabs(best->F) || it == 0)) *best = cur;
        }
    }
#undef PPD__WIND_EVAL
    return (best->code == 0) ? 0 : 4;
}

/* Contour point: the root of eps(u, s) = eps0 on branch br (0: subsonic,
   1: slow..Alfven, 2: Alfven..fast, 3: beyond the fast point; without
   rotation 0/1 = below/above the sonic point). *rg carries the ridge guess. */
static int ppd__wind_contour(ppd__wnd *W, const ppd__wgeo *g, int br, double eps0, double guess,
                             double *rg, double *u, double *qp) {
    int side = (br <= 1) ? 1 : -1, it;
    double us, hs, lo, hi, flo, e, step;
    if (guess == guess) {
        /* fast path: plain Newton from the predicted value; accepted only if it
           converges on the right branch (sign of Q and side of rho = k^2 pick
           the monotone branch, so the root is then the unique one) */
        double x = guess, q = 0.0, pp = 0.0;
        int conv = 0;
        for (it = 0; it < 8; it++) {
            double dx;
            ppd__wind_ev(W, g, x, &e, &q, NULL, &pp);
            if (!(q != 0.0)) break;
            dx = (e - eps0) / q;
            if (!(fabs(dx) < 0.25)) break;
            x -= dx;
            /* |dx| tiny: q and P at the previous iterate are those of the root */
            if (fabs(dx) < 1e-13 * (1.0 + fabs(x))) { conv = 1; break; }
        }
        if (conv) {
            int okb;
            qp[0] = q; qp[1] = pp;
            if (W->w == 0.0) okb = (br == 0) ? q > 0 : q < 0;
            else if (br == 0) okb = q > 0 && x > W->lk2;
            else if (br == 1) okb = q < 0 && x > W->lk2;
            else if (br == 2) okb = q > 0 && x < W->lk2;
            else okb = q < 0 && x < W->lk2;
            if (okb && fabs(q) > 1e-6 * W->c2) { *u = x; return 0; }
        }
    }
    qp[0] = qp[1] = NAN;
    us = ppd__wind_ridge(W, g, side, *rg, NULL);
    *rg = us;
    ppd__wind_ev(W, g, us, &hs, NULL, NULL, NULL);
    if (hs >= eps0) { *u = us; return 0; }        /* at the saddle (rounding) */
    if (W->w == 0.0 || br == 0 || br == 3) {
        double dir = (br == 0) ? 1.0 : -1.0;
        lo = us; flo = hs - eps0;
        step = 0.25;
        hi = us + dir * step;
        if (guess == guess && (guess - us) * dir > 0) hi = guess + dir * 0.01;
        for (it = 0; it < 400; it++) {
            ppd__wind_ev(W, g, hi, &e, NULL, NULL, NULL);
            if (e > eps0) break;
            lo = hi; flo = e - eps0; hi += dir * step; step *= 2.0;
        }
        if (!(e > eps0)) return 1;
        *u = ppd__wind_newton(W, g, 1, eps0, lo, hi, flo, guess);
        return 0;
    }
    lo = (br == 1) ? W->lk2 + 1e-12 * (1.0 + fabs(W->lk2)) : W->lk2 - 1e-12 * (1.0 + fabs(W->lk2));
    ppd__wind_ev(W, g, lo, &e, NULL, NULL, NULL);
    if (!(e > eps0)) return 1;
    hi = us;
    *u = ppd__wind_newton(W, g, 1, eps0, hi, lo, hs - eps0, guess);
    return 0;
}

/* Fill the velocity fields at table index i from u (rho = e^u). */
static void ppd__wind_fill(ppd__wnd *W, ppd_wind_sol *sol, int i, const ppd__wgeo *g, double u,
                           double eps0) {
    double rho = exp(u), M2 = W->k2 / rho, D = 1.0 - M2, Wv;
    double vp = W->k * g->bp / rho;
    if (W->w == 0.0) Wv = 0.0;
    else if (fabs(D) > 1e-5) Wv = W->w * (g->R * g->R - W->lam) / g->R * M2 / D;
    else {
        double rest = 0.5 * vp * vp + W->c2 * u - 1.0 / g->r - 0.5 * W->w2 * g->R * g->R;
        Wv = -sqrt(PPD__MAX(0.0, 2.0 * (eps0 - rest)));
    }
    sol->s[i] = g->s; sol->R[i] = g->R; sol->z[i] = g->z;
    sol->rho[i] = rho; sol->lnrho_[i] = u;
    sol->vp[i] = vp;
    sol->vphi[i] = (W->w != 0.0 && fabs(D) > 1e-5) ? W->w * (g->R * g->R - M2 * W->lam) / (g->R * D)
                                                   : W->w * g->R + Wv;
    sol->bphi[i] = Wv * rho / W->k;
}

static int ppd__wind_cmpd(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

PPD_API void ppd_wind_sol_free(ppd_wind_sol *sol) {
    if (!sol) return;
    ppd_free(&sol->allocator, sol->s);   /* one block holds every array */
    memset(sol, 0, sizeof *sol);
}

static ppd_status ppd__wind_table(ppd__wnd *W, const ppd_wind_desc *desc, int ntab, double s_max,
                                  ppd_wind_sol *sol, ppd_err *err) {
    int n, i, j, m = 0;
    double *buf, ls0 = log(1e-5), ls1 = log(s_max), rg_s = 0.0, rg_f = W->lk2 - 1.0, ug = 0.0;
    double slopeA = 0.0, sA = sol->s_alfven;
    n = ntab + 4;
    buf = (double *)ppd_malloc(&desc->allocator, (size_t)n * 10 * sizeof(double));
    if (!buf) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "ppd_wind_solve: table of %d points", n);
    sol->allocator = desc->allocator;
    sol->s = buf; sol->R = buf + n; sol->z = buf + 2 * n; sol->rho = buf + 3 * n; sol->vp = buf + 4 * n;
    sol->vphi = buf + 5 * n; sol->bphi = buf + 6 * n; sol->lnrho_ = buf + 7 * n; sol->lns_ = buf + 8 * n;
    sol->dlnrho_ = buf + 9 * n;
    /* abscissae: 0, the log grid, the critical points (sorted, de-duplicated) */
    sol->s[m++] = 0.0;
    for (i = 0; i < ntab; i++) sol->s[m++] = exp(ls0 + (ls1 - ls0) * i / (ntab - 1));
    if (sol->s_slow > 0 && sol->s_slow < s_max) sol->s[m++] = sol->s_slow;
    if (sA > 0 && sA < s_max) sol->s[m++] = sA;
    if (sol->s_fast > 0 && sol->s_fast < s_max) sol->s[m++] = sol->s_fast;
    qsort(sol->s, (size_t)m, sizeof(double), ppd__wind_cmpd);
    for (i = 1, j = 1; i < m; i++)
        if (sol->s[i] > sol->s[j - 1] * (1.0 + 1e-12)) sol->s[j++] = sol->s[i];
    m = j;
    sol->n = m;
    if (W->w != 0.0 && sA > 0) {
        /* A-line slope d rho/ds = -sqrt(2) w cos(theta') k^2 / sqrt(eps0 - eps_A') */
        ppd__wgeo g;
        double epsA;
        ppd__wind_geo(W, sA, &g);
        epsA = 0.5 * g.bp * g.bp / W->k2 + W->c2 * W->lk2 - 1.0 / g.r - 0.5 * W->w2 * g.R * g.R;
        slopeA = -sqrt(2.0) * W->w * W->ct * W->k2 / sqrt(PPD__MAX(1e-300, sol->eps0 - epsA));
    }
    for (i = 0; i < m; i++) {
        ppd__wgeo g;
        double s = sol->s[i], u, qp[2];
        int br;
        qp[0] = qp[1] = NAN;
        ppd__wind_geo(W, s, &g);
        if (i == 0) u = 0.0;
        else if (s == sol->s_slow) u = log(sol->rho_slow);
        else if (s == sol->s_fast) u = log(sol->rho_fast);
        else if (W->w != 0.0 && fabs(s - sA) <= 1e-7 * sA) {
            double rho = W->k2 + slopeA * (s - sA);
            u = log(rho);
        } else {
            if (W->w == 0.0) br = (s < sol->s_slow) ? 0 : 1;
            else if (s < sol->s_slow) br = 0;
            else if (s < sA) br = 1;
            else if (sol->s_fast < 0 || s < sol->s_fast) br = 2;
            else br = 3;
            if (i >= 2 && sol->dlnrho_[i - 1] == sol->dlnrho_[i - 1])
                ug = sol->lnrho_[i - 1] + sol->dlnrho_[i - 1] * (log(s) - sol->lns_[i - 1]);
            if (ppd__wind_contour(W, &g, br, sol->eps0, ug, (br <= 1) ? &rg_s : &rg_f, &u, qp)) {
                ppd_wind_sol_free(sol);
                return ppd_err_set(err, PPD_ERR_NO_CONVERGE,
                                   "ppd_wind_solve: no contour point at s = %.6g (branch %d; k = %.10g, "
                                   "lambda = %.10g)", s, br, W->k, W->lam);
            }
        }
        ug = u;
        ppd__wind_fill(W, sol, i, &g, u, sol->eps0);
        {   /* node slope d u / d ln s = -s P / Q from the ODE; NaN = use differences */
            double Q = qp[0], P = qp[1], D = 1.0 - W->k2 / exp(u);
            if (!(Q == Q)) ppd__wind_ev(W, &g, u, NULL, &Q, NULL, &P);
            sol->dlnrho_[i] = NAN;
            if (W->w != 0.0 && sA > 0 && fabs(s - sA) <= 1e-7 * sA) sol->dlnrho_[i] = s * slopeA / W->k2;
            else if (fabs(Q) > 1e-6 * (W->c2 + sol->vp[i] * sol->vp[i]) && (W->w == 0.0 || fabs(D) > 1e-4))
                sol->dlnrho_[i] = -s * P / Q;
        }
        sol->lns_[i] = (s > 0) ? log(s) : -HUGE_VAL;
        if (!isfinite(sol->rho[i]) || !isfinite(sol->vp[i]) || !isfinite(sol->vphi[i])) {
            ppd_wind_sol_free(sol);
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "ppd_wind_solve: non-finite state at s = %.6g", s);
        }
    }
    for (i = 1; i < m; i++) {
        /* near-critical nodes: slope from the non-uniform 3-point difference in ln s */
        if (sol->dlnrho_[i] == sol->dlnrho_[i]) continue;
        if (i + 1 < m && i > 1) {
            double h1 = sol->lns_[i] - sol->lns_[i - 1], h2 = sol->lns_[i + 1] - sol->lns_[i];
            double d1 = (sol->lnrho_[i] - sol->lnrho_[i - 1]) / h1, d2 = (sol->lnrho_[i + 1] - sol->lnrho_[i]) / h2;
            sol->dlnrho_[i] = (h2 * d1 + h1 * d2) / (h1 + h2);
        } else if (i + 1 < m) sol->dlnrho_[i] = (sol->lnrho_[i + 1] - sol->lnrho_[i]) / (sol->lns_[i + 1] - sol->lns_[i]);
        else sol->dlnrho_[i] = (sol->lnrho_[i] - sol->lnrho_[i - 1]) / (sol->lns_[i] - sol->lns_[i - 1]);
    }
    return PPD_OK;
}

/* Long because: argument checks, the lambda search, the verification
   scans and the tabulation run in sequence on one solver state W; each
   stage is already its own function (ppd__wind_lambda_search, _ridge_scan,
   _table), what is left here is their order and the error mapping. */
PPD_API ppd_status ppd_wind_solve(const ppd_wind_desc *desc, ppd_wind_sol *sol, ppd_err *err) {
    ppd__wnd W;
    double th, z0, q, om, lmax, rtol, smax, s_far;
    int ntab;
    ppd_status st;
    if (sol) memset(sol, 0, sizeof *sol);
    if (!desc || !sol) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: desc and sol required");
    th = desc->theta_deg;
    z0 = desc->z0 != 0.0 ? desc->z0 : 0.15;
    q = desc->q != 0.0 ? desc->q : 0.5;
    om = desc->no_rotation ? 0.0 : (desc->omega != 0.0 ? desc->omega : 1.0);
    lmax = desc->lambda_max != 0.0 ? desc->lambda_max : 1e3;
    rtol = desc->rtol != 0.0 ? desc->rtol : 1e-10;
    ntab = desc->n_table != 0 ? desc->n_table : 240;
    smax = desc->s_max != 0.0 ? desc->s_max : 1e4;
    if (!(th > 0.0 && th <= 90.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: theta_deg = %g, expected in (0, 90]", th);
    if (!(z0 >= 0.0 && z0 < 10.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: z0 = %g, expected in [0, 10)", z0);
    if (!(q > 0.0 && q <= 1.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: q = %g, expected in (0, 1]", q);
    if (!(desc->va0 > 0.0 && desc->va0 < 1e3))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: va0 = %g, expected in (0, 1e3)", desc->va0);
    if (!(desc->cs > 0.0 && desc->cs < 10.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: cs = %g, expected in (0, 10)", desc->cs);
    if (!(om >= 0.0 && om < 10.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: omega = %g, expected in (0, 10)", om);
    if (!(lmax > 1.05 && lmax < 1e8))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: lambda_max = %g, expected in (1.05, 1e8)", lmax);
    if (!(rtol >= 1e-14 && rtol <= 1e-3))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: rtol = %g, expected in [1e-14, 1e-3]", rtol);
    if (!(ntab >= 16 && ntab <= 1000000))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: n_table = %d, expected >= 16", ntab);
    if (!(smax >= 1.0 && smax <= 1e8))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: s_max = %g, expected in [1, 1e8]", smax);
    memset(&W, 0, sizeof W);
    W.ct = cos(th * PPD__PI / 180.0);
    W.st = sin(th * PPD__PI / 180.0);
    if (th == 90.0) W.ct = 0.0;
    W.z0 = z0; W.q = q; W.a = desc->va0; W.c2 = desc->cs * desc->cs; W.w = om; W.w2 = om * om;
    s_far = PPD__MAX(1e5, 10.0 * smax);
    sol->ct_ = W.ct; sol->st_ = W.st;
    sol->theta_deg = th; sol->z0 = z0; sol->q = q; sol->va0 = desc->va0; sol->cs = desc->cs; sol->omega = om;

    if (om == 0.0) {
        ppd__wkst ks;
        double k;
        W.lam = 0.0;
        if (ppd__wind_solve_k(&W, s_far, -1.0, -1.0, 0.01 * rtol, &ks, &k))
            return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                               "no slow-point solution (NO_SLOW): no sonic point with a subsonic base "
                               "(theta' = %g deg, cs = %g, no rotation)", th, desc->cs);
        ppd__wind_setk(&W, k);
        sol->k = k; sol->lambda = 0.0; sol->eps0 = ppd__wind_eps0(&W);
        sol->s_slow = ks.sp.s; sol->rho_slow = exp(ks.sp.u);
        sol->s_alfven = -1.0; sol->s_fast = -1.0; sol->rho_fast = -1.0;
    } else {
        ppd__wlam best;
        int counts[4], rc, attempt;
        memset(&best, 0, sizeof best);
        if (W.ct <= 0.0)
            return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                               "NO_WIND: no fast-point bracket for lambda in [1.02, %g] (vertical line, "
                               "theta' = 90 deg, never reaches R_A)", lmax);
        for (attempt = desc->bracketed_only ? 1 : 0; attempt < 2; attempt++) {
            double Rf, S_full, F_full;
            ppd__wrp chk;
            int inter;
            rc = ppd__wind_lambda_search(&W, lmax, desc->lambda_guess, desc->warm, rtol, s_far, attempt == 0, &best,
                                         counts);
            Rf = (rc == 0) ? 1.0 + best.fm.s * W.ct : 1.0;
            if (attempt == 0 && (rc != 0 || !best.fm_interior ||
                                 !(fabs(best.F) <= 1e-5 * (1.0 + fabs(best.eps0)) + 1e-12 * W.w2 * Rf * Rf)))
                continue;   /* anything odd: redo without hints or Newton */
            if (rc == 1)
                return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                                   "no slow-point solution (NO_SLOW) for any lambda tried in [1.02, %g] "
                                   "(theta' = %g, va0 = %g, cs = %g)", lmax, th, desc->va0, desc->cs);
            if (rc == 2)
                return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                                   "Alfven point unreachable (NO_A) for every lambda tried in [1.02, %g] "
                                   "(%d NO_SLOW, %d NO_A; theta' = %g, va0 = %g, cs = %g)", lmax, counts[0],
                                   counts[1], th, desc->va0, desc->cs);
            if (rc == 3)
                return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                                   "NO_WIND: no fast-point bracket for lambda in [1.02, %g] (tried: %d NO_SLOW, "
                                   "%d NO_A, %d F>0, %d F<0; theta' = %g, va0 = %g, cs = %g)", lmax, counts[0],
                                   counts[1], counts[2], counts[3], th, desc->va0, desc->cs);
            if (rc == 4)
                return ppd_err_set(err, PPD_ERR_NO_CONVERGE, "ppd_wind_solve: lambda iteration lost feasibility "
                                   "(theta' = %g, va0 = %g, cs = %g)", th, desc->va0, desc->cs);
            if (!best.fm_interior)
                return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                                   "NO_WIND: no fast-point bracket for lambda in [1.02, %g] (fast ridge max at "
                                   "the scan end; theta' = %g, va0 = %g, cs = %g)", lmax, th, desc->va0, desc->cs);
            if (!(fabs(best.F) <= 1e-5 * (1.0 + fabs(best.eps0)) + 1e-12 * W.w2 * Rf * Rf))
                return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                                   "NO_WIND: no fast-point bracket for lambda in [1.02, %g] (F jumps from "
                                   "infeasible to %.3g at lambda = %.6g: the flow never turns super-fast; "
                                   "theta' = %g, va0 = %g, cs = %g)", lmax, best.F, best.lam, th, desc->va0, desc->cs);
            /* verify the hinted maxima are global: full scans at the final (k, lambda) */
            W.lam = best.lam;
            ppd__wind_setk(&W, best.k);
            ppd__wind_ridge_scan(&W, 1, 0.0, 0.999 * best.s_A, -1e-4, 20, 1e-13, &chk, &inter);
            S_full = chk.h;
            ppd__wind_ridge_scan(&W, -1, best.s_A * (1.0 + 1e-6) + 1e-9, s_far, best.s_A, 20, 1e-10, &chk, &inter);
            F_full = chk.h - best.eps0;
            if (ppd__wind_base_subsonic(&W) && S_full <= best.sl.h + 1e-9 * (1.0 + fabs(S_full)) &&
                F_full <= best.F + 1e-9 * (1.0 + fabs(best.eps0)) + 1e-13 * W.w2 * Rf * Rf)
                break;
            if (attempt == 1)
                return ppd_err_set(err, PPD_ERR_NO_CONVERGE,
                                   "ppd_wind_solve: critical points not global maxima (theta' = %g, va0 = %g, cs = %g)",
                                   th, desc->va0, desc->cs);
        }
        ppd__wind_setk(&W, best.k);
        W.lam = best.lam;
        sol->fast_residual = best.F;
        sol->k = best.k; sol->lambda = best.lam; sol->eps0 = best.eps0;
        sol->s_slow = best.sl.s; sol->rho_slow = exp(best.sl.u);
        sol->s_alfven = best.s_A;
        sol->s_fast = best.fm.s; sol->rho_fast = exp(best.fm.u);
    }
    sol->vp0 = sol->k * W.a;
    st = ppd__wind_table(&W, desc, ntab, smax, sol, err);
    if (st != PPD_OK) {                 /* the message names k and lambda */
        memset(sol, 0, sizeof *sol);
        return st;
    }
    sol->n_eps_evals = W.nev;
    return PPD_OK;
}

static void ppd__wind_from_sol(const ppd_wind_sol *sol, ppd__wnd *W) {
    memset(W, 0, sizeof *W);
    W->ct = sol->ct_;
    W->st = sol->st_;
    W->z0 = sol->z0; W->q = sol->q; W->a = sol->va0; W->c2 = sol->cs * sol->cs;
    W->w = sol->omega; W->w2 = sol->omega * sol->omega;
    ppd__wind_setk(W, sol->k);
    W->lam = sol->lambda;
}

PPD_API ppd_status ppd_wind_eval_full(const ppd_wind_sol *sol, double s, double *R, double *z,
                                      double *rho, double *vp, double *vphi, double *bphi) {
    ppd__wnd W;
    ppd__wgeo g;
    double r_, vp_, vphi_, bphi_;
    int n;
    if (!sol || sol->n < 2 || !sol->s)
        return PPD_ERR_INVALID_ARG;
    if (!(s >= 0.0) || !isfinite(s)) return PPD_ERR_INVALID_ARG;
    n = sol->n;
    ppd__wind_from_sol(sol, &W);
    ppd__wind_geo(&W, s, &g);
    if (s <= sol->s[n - 1]) {
        int lo = 0, hi = n - 1;
        double t, lr;
        while (hi - lo > 1) { int m = (lo + hi) / 2; if (sol->s[m] <= s) lo = m; else hi = m; }
        if (lo == 0) t = (s - sol->s[0]) / (sol->s[1] - sol->s[0]);
        else t = (log(s) - sol->lns_[lo]) / (sol->lns_[hi] - sol->lns_[lo]);
        if (s == sol->s[lo]) t = 0.0;
        if (lo == 0) lr = sol->lnrho_[0] + t * (sol->lnrho_[1] - sol->lnrho_[0]);
        else {
            /* cubic Hermite in ln s */
            double h = sol->lns_[hi] - sol->lns_[lo], t2 = t * t, t3 = t2 * t;
            lr = (2 * t3 - 3 * t2 + 1) * sol->lnrho_[lo] + (t3 - 2 * t2 + t) * h * sol->dlnrho_[lo] +
                 (-2 * t3 + 3 * t2) * sol->lnrho_[hi] + (t3 - t2) * h * sol->dlnrho_[hi];
        }
        r_ = exp(lr);
        vp_ = W.k * g.bp / r_;                     /* flux conservation, exact */
        {
            double M2 = W.k2 / r_, D = 1.0 - M2;
            int nearA = W.w != 0.0 && sol->s_alfven > 0 && sol->s[lo] <= sol->s_alfven &&
                        sol->s[hi] >= sol->s_alfven;
            if (W.w == 0.0) { vphi_ = 0.0; bphi_ = 0.0; }
            else if (nearA || fabs(D) < 1e-3) {
                vphi_ = sol->vphi[lo] + t * (sol->vphi[hi] - sol->vphi[lo]);
                bphi_ = sol->bphi[lo] + t * (sol->bphi[hi] - sol->bphi[lo]);
            } else {
                vphi_ = W.w * g.R * (1.0 - M2 * W.lam / (g.R * g.R)) / D;
                bphi_ = W.k * W.w * g.R * (1.0 - W.lam / (g.R * g.R)) / D;
            }
        }
    } else {
        /* beyond the table: v_p frozen, rho from the flux, v_phi/b_phi closed forms */
        double M2, D;
        vp_ = sol->vp[n - 1];
        r_ = W.k * g.bp / vp_;
        M2 = W.k2 / r_;
        D = 1.0 - M2;
        if (W.w == 0.0 || D == 0.0) { vphi_ = W.w * g.R; bphi_ = 0.0; }
        else {
            vphi_ = W.w * g.R * (1.0 - M2 * W.lam / (g.R * g.R)) / D;
            bphi_ = W.k * W.w * g.R * (1.0 - W.lam / (g.R * g.R)) / D;
        }
    }
    if (R) *R = g.R;
    if (z) *z = g.z;
    if (rho) *rho = r_;
    if (vp) *vp = vp_;
    if (vphi) *vphi = vphi_;
    if (bphi) *bphi = bphi_;
    return PPD_OK;
}

PPD_API ppd_status ppd_wind_eval(const ppd_wind_sol *sol, double s, double *rho, double *vp,
                                 double *vphi) {
    return ppd_wind_eval_full(sol, s, NULL, NULL, rho, vp, vphi, NULL);
}

PPD_API ppd_status ppd_wind_integrals(const ppd_wind_sol *sol, double s, double rho, double vp,
                                      double vphi, double bphi, double out[4]) {
    ppd__wnd W;
    ppd__wgeo g;
    if (!sol || !out || !(rho > 0) || !(s >= 0)) return PPD_ERR_INVALID_ARG;
    ppd__wind_from_sol(sol, &W);
    ppd__wind_geo(&W, s, &g);
    out[0] = rho * vp / g.bp;
    out[1] = (vphi - W.k * bphi / rho) / g.R;
    out[2] = g.R * (vphi - bphi / W.k);
    out[3] = 0.5 * (vp * vp + vphi * vphi) + W.c2 * log(rho) - 1.0 / g.r - W.w * g.R * bphi / W.k;
    return PPD_OK;
}

/* Lambert W by Halley's iteration from branch-appropriate starts
   (series about the branch point -1/e, log asymptotics elsewhere). */
PPD_API double ppd_lambert_w(int branch, double x) {
    const double em1 = 0.36787944117144233; /* 1/e */
    double w, p;
    int it;
    if (!(x == x)) return x;
    if (x < -em1) {
        if (x > -em1 - 1e-15) return -1.0;
        return NAN;
    }
    if (branch == 0) {
        if (x == 0.0) return 0.0;
        if (x < -0.25) { p = sqrt(2.0 * (1.0 + 2.718281828459045 * x)); w = -1.0 + p - p * p / 3.0 + 11.0 / 72.0 * p * p * p; }
        else if (x < 3.0) w = log1p(x) * (1.0 - log1p(log1p(x)) / (2.0 + log1p(x)));
        else { double l1 = log(x), l2 = log(l1); w = l1 - l2 + l2 / l1; }
    } else if (branch == -1) {
        if (x >= 0.0) return NAN;
        if (x < -0.25) { p = -sqrt(2.0 * (1.0 + 2.718281828459045 * x)); w = -1.0 + p - p * p / 3.0 + 11.0 / 72.0 * p * p * p; }
        else { double l1 = log(-x), l2 = log(-l1); w = l1 - l2 + l2 / l1; }
    } else return NAN;
    for (it = 0; it < 60; it++) {
        double ew = exp(w), f = w * ew - x, wp1 = w + 1.0, dw;
        if (wp1 == 0.0) break;
        dw = f / (ew * wp1 - (w + 2.0) * f / (2.0 * wp1));
        w -= dw;
        if (fabs(dw) <= 1e-15 * (1.0 + fabs(w))) break;
    }
    return w;
}

PPD_API void ppd_wind_warm_from(const ppd_wind_sol *sol, ppd_wind_warm *w) {
    if (!w) return;
    memset(w, 0, sizeof *w);
    if (!sol || !(sol->s_fast > 0) || !(sol->lambda > 0)) return;
    w->lambda = sol->lambda; w->k = sol->k;
    w->s_slow = sol->s_slow; w->rho_slow = sol->rho_slow;
    w->s_fast = sol->s_fast; w->rho_fast = sol->rho_fast;
}

PPD_API void ppd_wind_table_free(ppd_wind_table *t) {
    if (!t) return;
    ppd_free(&t->allocator, t->node);
    memset(t, 0, sizeof *t);
}

static double ppd__wind_tab_x(const ppd_wind_table *t, int axis, int i) {
    int n = axis == 0 ? t->n_theta : axis == 1 ? t->n_va0 : t->n_cs;
    double f = (double)i / (double)(n - 1), lo = t->box[2 * axis], hi = t->box[2 * axis + 1];
    return axis == 1 ? lo * pow(hi / lo, f) : lo + (hi - lo) * f;
}

PPD_API ppd_status ppd_wind_table_build(ppd_wind_table *t, const ppd_wind_desc *base, int n_theta, int n_va0,
                                        int n_cs, const double box[6], ppd_err *err) {
    int n, i, nok = 0;
    if (t) memset(t, 0, sizeof *t);
    if (!t || !base || !box)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_table_build: t, base and box required");
    if (n_theta < 2 || n_va0 < 2 || n_cs < 2 || n_theta * n_va0 * n_cs > 1000000)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_table_build: grid %d x %d x %d, each axis needs >= 2",
                           n_theta, n_va0, n_cs);
    if (!(box[0] > 0 && box[1] > box[0] && box[1] <= 90 && box[2] > 0 && box[3] > box[2] && box[4] > 0 &&
          box[5] > box[4]))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "ppd_wind_table_build: box = {%g, %g, %g, %g, %g, %g} must be increasing pairs, "
                           "theta in (0, 90], va0 and cs > 0", box[0], box[1], box[2], box[3], box[4], box[5]);
    n = n_theta * n_va0 * n_cs;
    t->node = (ppd_wind_warm *)ppd_calloc(&base->allocator, (size_t)n, sizeof(ppd_wind_warm));
    if (!t->node) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "ppd_wind_table_build: %d nodes", n);
    t->allocator = base->allocator;
    t->n_theta = n_theta; t->n_va0 = n_va0; t->n_cs = n_cs;
    for (i = 0; i < 6; i++) t->box[i] = box[i];
    PPD__OMP(omp parallel for schedule(static) reduction(+ : nok))
    for (i = 0; i < n; i++) {
        ppd_wind_desc d = *base;
        ppd_wind_sol w;
        int ic = i % n_cs, ia = (i / n_cs) % n_va0, it = i / (n_cs * n_va0);
        d.theta_deg = ppd__wind_tab_x(t, 0, it);
        d.va0 = ppd__wind_tab_x(t, 1, ia);
        d.cs = ppd__wind_tab_x(t, 2, ic);
        d.warm = NULL;
        d.n_table = 16;           /* only the eigen-data is kept */
        if (ppd_wind_solve(&d, &w, NULL) == PPD_OK) {
            ppd_wind_warm_from(&w, &t->node[i]);
            if (t->node[i].lambda > 0) nok++;
            ppd_wind_sol_free(&w);
        }
    }
    t->n_ok = nok;
    return PPD_OK;
}

PPD_API ppd_status ppd_wind_table_warm(const ppd_wind_table *t, double theta_deg, double va0, double cs,
                                       ppd_wind_warm *w) {
    double x[3], f[3];
    int i0[3], nn[3], c, all = 1, best = -1;
    double bestd = 1e300, acc[6] = {0, 0, 0, 0, 0, 0};
    if (w) memset(w, 0, sizeof *w);
    if (!t || !t->node || !w) return PPD_ERR_INVALID_ARG;
    nn[0] = t->n_theta; nn[1] = t->n_va0; nn[2] = t->n_cs;
    x[0] = (theta_deg - t->box[0]) / (t->box[1] - t->box[0]);
    x[1] = (va0 > 0) ? log(va0 / t->box[2]) / log(t->box[3] / t->box[2]) : -1.0;
    x[2] = (cs - t->box[4]) / (t->box[5] - t->box[4]);
    for (c = 0; c < 3; c++) {
        double g;
        if (!(x[c] >= -1e-12 && x[c] <= 1.0 + 1e-12)) return PPD_ERR_INVALID_ARG;
        g = PPD__MIN(PPD__MAX(x[c], 0.0), 1.0) * (nn[c] - 1);
        i0[c] = (int)floor(g);
        if (i0[c] >= nn[c] - 1) i0[c] = nn[c] - 2;
        f[c] = g - i0[c];
    }
    for (c = 0; c < 8; c++) {
        int a = i0[0] + (c & 1), b = i0[1] + ((c >> 1) & 1), e = i0[2] + ((c >> 2) & 1);
        const ppd_wind_warm *nd = &t->node[(a * t->n_va0 + b) * t->n_cs + e];
        double wt = ((c & 1) ? f[0] : 1 - f[0]) * (((c >> 1) & 1) ? f[1] : 1 - f[1]) *
                    (((c >> 2) & 1) ? f[2] : 1 - f[2]);
        double dd = ((c & 1) ? 1 - f[0] : f[0]) + (((c >> 1) & 1) ? 1 - f[1] : f[1]) +
                    (((c >> 2) & 1) ? 1 - f[2] : f[2]);
        if (!(nd->lambda > 0)) { all = 0; continue; }
        if (dd < bestd) { bestd = dd; best = c; }
        acc[0] += wt * log(nd->lambda); acc[1] += wt * log(nd->k);
        acc[2] += wt * log(nd->s_slow); acc[3] += wt * log(nd->rho_slow);
        acc[4] += wt * log(nd->s_fast); acc[5] += wt * log(nd->rho_fast);
    }
    if (best < 0) return PPD_ERR_NO_SOLUTION;
    if (all) {
        w->lambda = exp(acc[0]); w->k = exp(acc[1]); w->s_slow = exp(acc[2]); w->rho_slow = exp(acc[3]);
        w->s_fast = exp(acc[4]); w->rho_fast = exp(acc[5]);
    } else {
        int a = i0[0] + (best & 1), b = i0[1] + ((best >> 1) & 1), e = i0[2] + ((best >> 2) & 1);
        *w = t->node[(a * t->n_va0 + b) * t->n_cs + e];
    }
    return PPD_OK;
}

/* =========================================================================
   >>line (implementation)
   ========================================================================= */
/* ---- O I atomic data (see the >>line doc block for references) ---- */
static const double ppd__oi_E[5] = { 0.0, 158.265, 226.977, 15867.862, 33792.583 }; /* cm^-1 */
static const double ppd__oi_g[5] = { 5.0, 3.0, 1.0, 5.0, 1.0 };
#define PPD__C2 1.4387770          /* hc/k, cm K */
#define PPD__HC 1.98644586e-16     /* erg cm */
#define PPD__NPAIR 10
/* transition pairs (u, l), u > l */
static const int ppd__oi_pu[PPD__NPAIR] = { 1, 2, 2, 3, 3, 3, 4, 4, 4, 4 };
static const int ppd__oi_pl[PPD__NPAIR] = { 0, 0, 1, 0, 1, 2, 0, 1, 2, 3 };
/* A_ul, s^-1 (Stout o_1.tp, NIST 2014, M1+E2 summed); 5->3 (1S0->3P0) is J=0-0, zero */
static const double ppd__oi_Apair[PPD__NPAIR] = {
    8.91e-5, 1.34e-10, 1.75e-5, 5.651e-3, 1.823e-3, 8.60e-7, 2.42e-4, 7.54e-2, 0.0, 1.26 };
/* Bell, Berrington & Thomas 1998 (Stout o_1.coll), within 3P */
static const double ppd__ups_fs_T[10] = { 50, 100, 200, 500, 1000, 2000, 3000, 5000, 7000, 10000 };
static const double ppd__ups_fs[3][10] = {
    { 8.34e-4, 1.26e-3, 1.79e-3, 2.58e-3, 3.35e-3, 4.61e-3, 5.93e-3, 6.97e-3, 8.00e-3, 9.04e-3 },
    { 3.23e-4, 5.00e-4, 7.34e-4, 1.12e-3, 1.49e-3, 2.08e-3, 2.64e-3, 3.40e-3, 4.17e-3, 4.93e-3 },
    { 2.74e-7, 8.92e-7, 2.78e-6, 1.05e-5, 2.38e-5, 4.62e-5, 6.98e-5, 1.93e-4, 3.16e-4, 4.39e-4 } };
/* Barklem 2007 (Stout o_1.coll), to 1D2 and 1S0; pairs 3..9 in ppd__oi_pu/pl order */
static const double ppd__ups_b_T[7] = { 1000, 3000, 5000, 8000, 12000, 20000, 50000 };
static const double ppd__ups_b[7][7] = {
    { 8.61e-4, 1.91e-2, 5.44e-2, 1.12e-1, 1.83e-1, 3.03e-1, 5.54e-1 },
    { 5.16e-4, 1.14e-2, 3.26e-2, 6.69e-2, 1.10e-1, 1.82e-1, 3.33e-1 },
    { 1.72e-4, 3.82e-3, 1.09e-2, 2.23e-2, 3.67e-2, 6.06e-2, 1.11e-1 },
    { 1.22e-2, 1.48e-2, 2.10e-2, 3.03e-2, 4.01e-2, 5.44e-2, 8.05e-2 },
    { 7.35e-3, 8.90e-3, 1.26e-2, 1.82e-2, 2.41e-2, 3.26e-2, 4.83e-2 },
    { 2.45e-3, 2.97e-3, 4.20e-3, 6.05e-3, 8.03e-3, 1.09e-2, 1.61e-2 },
    { 5.55e-2, 7.16e-2, 8.83e-2, 1.07e-1, 1.26e-1, 1.53e-1, 2.28e-1 } };
/* H-atom de-excitation within 3P (Abrahamsson et al. 2007), cm^3/s */
static const double ppd__qh_fs_T[18] = { 20, 35, 50, 70, 100, 150, 200, 250, 300, 350, 400, 450, 500,
                                         600, 700, 800, 900, 1000 };
static const double ppd__qh_fs[3][18] = {
    { 2.60e-10, 2.80e-10, 3.00e-10, 3.20e-10, 3.60e-10, 4.20e-10, 4.70e-10, 5.20e-10, 5.60e-10,
      6.00e-10, 6.40e-10, 6.70e-10, 7.00e-10, 7.60e-10, 8.10e-10, 8.50e-10, 8.80e-10, 9.20e-10 },
    { 8.50e-11, 2.60e-10, 2.70e-10, 2.90e-10, 3.20e-10, 3.60e-10, 4.10e-10, 4.50e-10, 4.80e-10,
      5.10e-10, 5.40e-10, 5.70e-10, 5.90e-10, 6.40e-10, 6.80e-10, 7.10e-10, 7.40e-10, 7.60e-10 },
    { 1.80e-10, 2.10e-10, 2.40e-10, 3.30e-10, 4.40e-10, 5.80e-10, 6.80e-10, 7.60e-10, 8.20e-10,
      8.70e-10, 9.10e-10, 9.40e-10, 9.60e-10, 1.00e-09, 1.00e-09, 1.00e-09, 1.10e-09, 1.10e-09 } };
/* H-atom de-excitation 1D2 -> 3P2,1,0 (Krems, Jamieson & Dalgarno 2006), cm^3/s */
static const double ppd__qh_d_T[14] = { 100, 200, 300, 500, 700, 1000, 2000, 3000, 4000, 5000, 6000,
                                        7000, 8000, 10000 };
static const double ppd__qh_d[3][14] = {
    { 1.57e-13, 2.69e-13, 3.24e-13, 3.80e-13, 4.12e-13, 4.44e-13, 5.21e-13, 5.72e-13, 6.06e-13,
      6.22e-13, 6.28e-13, 6.22e-13, 6.11e-13, 5.83e-13 },
    { 9.43e-14, 1.62e-13, 1.95e-13, 2.28e-13, 2.47e-13, 2.67e-13, 3.13e-13, 3.43e-13, 3.63e-13,
      3.73e-13, 3.77e-13, 3.73e-13, 3.67e-13, 3.50e-13 },
    { 3.14e-14, 5.39e-14, 6.49e-14, 7.60e-14, 8.23e-14, 8.89e-14, 1.04e-13, 1.14e-13, 1.21e-13,
      1.24e-13, 1.26e-13, 1.24e-13, 1.22e-13, 1.17e-13 } };

/* log-log interpolation in a table, end values held */
static double ppd__line_loglog(const double *xt, const double *yt, int n, double x) {
    int lo = 0, hi = n - 1;
    double w;
    if (x <= xt[0]) return yt[0];
    if (x >= xt[n - 1]) return yt[n - 1];
    while (hi - lo > 1) { int mid = (lo + hi) / 2; if (xt[mid] <= x) lo = mid; else hi = mid; }
    if (yt[lo] <= 0.0 || yt[hi] <= 0.0) return yt[lo] + (yt[hi] - yt[lo]) * (x - xt[lo]) / (xt[hi] - xt[lo]);
    w = log(x / xt[lo]) / log(xt[hi] / xt[lo]);
    return exp((1.0 - w) * log(yt[lo]) + w * log(yt[hi]));
}

/* electron de-excitation q_ul for pair p: 8.629e-6 Ups/(g_u sqrt T) */
static double ppd__oi_qe_pair(int p, double T) {
    double ups;
    if (p < 3) ups = ppd__line_loglog(ppd__ups_fs_T, ppd__ups_fs[p], 10, T);
    else ups = ppd__line_loglog(ppd__ups_b_T, ppd__ups_b[p - 3], 7, T);
    return 8.629e-6 * ups / (ppd__oi_g[ppd__oi_pu[p]] * sqrt(T));
}
static double ppd__oi_qh_pair(int p, double T) {
    if (p < 3) return ppd__line_loglog(ppd__qh_fs_T, ppd__qh_fs[p], 18, T);
    if (p < 6) return ppd__line_loglog(ppd__qh_d_T, ppd__qh_d[p - 3], 14, T);
    return 0.0;
}
static int ppd__oi_pair(int u, int l) {
    int p;
    for (p = 0; p < PPD__NPAIR; p++) if (ppd__oi_pu[p] == u && ppd__oi_pl[p] == l) return p;
    return -1;
}

/* Solve statistical equilibrium given de-excitation rates qe[p], qh[p] and
   Boltzmann factors bz[i] = exp(-c2 E_i / T). */
static void ppd__oi_solve(const double *qe, const double *qh, const double *bz, double ne, double nh0,
                          double pop[5]) {
    double R[5][5], M[5][6];
    int i, j, p, k;
    memset(R, 0, sizeof R);
    for (p = 0; p < PPD__NPAIR; p++) {
        int u = ppd__oi_pu[p], l = ppd__oi_pl[p];
        double c = ne * qe[p] + nh0 * qh[p];
        R[u][l] = ppd__oi_Apair[p] + c;
        R[l][u] = c * (ppd__oi_g[u] / ppd__oi_g[l]) * (bz[u] / bz[l]);
    }
    for (i = 0; i < 5; i++) {
        double out = 0.0;
        for (j = 0; j < 5; j++) { M[i][j] = (j == i) ? 0.0 : R[j][i]; out += R[i][j]; }
        M[i][i] = -out;
        M[i][5] = 0.0;
    }
    for (j = 0; j < 5; j++) M[0][j] = 1.0;
    M[0][5] = 1.0;
    for (k = 0; k < 5; k++) {           /* Gaussian elimination, partial pivoting */
        int piv = k;
        for (i = k + 1; i < 5; i++) if (fabs(M[i][k]) > fabs(M[piv][k])) piv = i;
        if (piv != k) for (j = 0; j < 6; j++) { double t = M[k][j]; M[k][j] = M[piv][j]; M[piv][j] = t; }
        for (i = k + 1; i < 5; i++) {
            double f = M[i][k] / M[k][k];
            if (f == 0.0) continue;
            for (j = k; j < 6; j++) M[i][j] -= f * M[k][j];
        }
    }
    for (i = 4; i >= 0; i--) {
        double s = M[i][5];
        for (j = i + 1; j < 5; j++) s -= M[i][j] * pop[j];
        pop[i] = s / M[i][i];
        if (pop[i] < 0.0) pop[i] = 0.0;   /* rounding at e^-100 levels */
    }
}

static void ppd__oi_bz(double T, double bz[5]) {
    int i;
    for (i = 0; i < 5; i++) bz[i] = exp(-PPD__C2 * ppd__oi_E[i] / T);
}

PPD_API double ppd_oi_A(int u, int l) {
    int p = ppd__oi_pair(u, l);
    return p < 0 ? 0.0 : ppd__oi_Apair[p];
}
PPD_API double ppd_oi_energy(int level) { return (level >= 0 && level < 5) ? ppd__oi_E[level] : 0.0; }
PPD_API double ppd_oi_qe(int u, int l, double T) {
    int p = ppd__oi_pair(u, l);
    return (p < 0 || !(T > 0)) ? 0.0 : ppd__oi_qe_pair(p, T);
}
PPD_API double ppd_oi_qh(int u, int l, double T) {
    int p = ppd__oi_pair(u, l);
    return (p < 0 || !(T > 0)) ? 0.0 : ppd__oi_qh_pair(p, T);
}
PPD_API void ppd_oi_lte(double T, double pop[5]) {
    double z = 0.0; int i;
    for (i = 0; i < 5; i++) { pop[i] = ppd__oi_g[i] * exp(-PPD__C2 * ppd__oi_E[i] / T); z += pop[i]; }
    for (i = 0; i < 5; i++) pop[i] /= z;
}
PPD_API double ppd_oi_ncrit(int level, double T) {
    double a = 0.0, q = 0.0; int p;
    if (level != 3 && level != 4) return NAN;
    for (p = 0; p < PPD__NPAIR; p++)
        if (ppd__oi_pu[p] == level) { a += ppd__oi_Apair[p]; q += ppd__oi_qe_pair(p, T); }
    return a / q;
}
PPD_API ppd_status ppd_oi_populations(double T, double n_e, double n_H0, double pop[5], ppd_err *err) {
    double qe[PPD__NPAIR], qh[PPD__NPAIR], bz[5];
    int p;
    if (!(T > 0) || !isfinite(T)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "oi: T = %g K, want > 0", T);
    if (!(n_e >= 0) || !(n_H0 >= 0) || !isfinite(n_e) || !isfinite(n_H0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "oi: n_e = %g, n_H0 = %g, want finite >= 0", n_e, n_H0);
    for (p = 0; p < PPD__NPAIR; p++) { qe[p] = ppd__oi_qe_pair(p, T); qh[p] = ppd__oi_qh_pair(p, T); }
    ppd__oi_bz(T, bz);
    ppd__oi_solve(qe, qh, bz, n_e, n_H0, pop);
    return PPD_OK;
}

/* ---- ionisation rates (cm^3/s) ---- */
static double ppd__alpha_B(double T) { return 2.59e-13 * pow(T / 1e4, -0.7); }
static double ppd__ln_beta_H(double T) {   /* Cen 1992, ln */
    return log(5.85e-11 * sqrt(T) / (1.0 + sqrt(T / 1e5))) - 157809.1 / T;
}
static double ppd__alpha_C(double T) { return 4.67e-12 * pow(300.0 / T, 0.60); }
static double ppd__alpha_O(double T) { return 3.25e-12 * pow(300.0 / T, 0.66); }
static double ppd__k_r(double T) { double t4 = T / 1e4; return 2.08e-9 * pow(t4, 0.405) + 1.11e-11 * pow(t4, -0.458); }
static double ppd__k_f(double T) {
    double t4 = T / 1e4;
    return (1.26e-9 * pow(t4, 0.517) + 4.25e-10 * pow(t4, 0.00669)) * exp(-227.0 / T);
}

/* ---- thermal-balance coefficients (references in the >>line doc block) ---- */
#define PPD__EV 1.602176634e-12
#define PPD__CII_A 2.29e-6          /* C+ 2P3/2 -> 2P1/2, s^-1 */
#define PPD__CII_E 63.395           /* cm^-1 (91.21 K) */
/* ln of Ly alpha collisional-excitation cooling, erg cm^3 s^-1 (times n_e n_H0), Cen 1992 */
static double ppd__ln_lya(double T) { return log(7.5e-19 / (1.0 + sqrt(T / 1e5))) - 118348.0 / T; }
/* recombination cooling, erg cm^3 s^-1 (times n_e n_H+), Cen 1992 */
static double ppd__rec_cool(double T) { return 8.70e-27 * sqrt(T) * pow(T / 1e3, -0.2) / (1.0 + pow(T / 1e6, 0.7)); }
/* ln of collisional-ionisation cooling, erg cm^3 s^-1 (times n_e n_H0), Cen 1992 */
static double ppd__ln_cion(double T) { return log(1.27e-21 * sqrt(T) / (1.0 + sqrt(T / 1e5))) - 157809.1 / T; }
/* free-free, erg cm^3 s^-1 (times n_e n_H+), g_ff = 1.3 (Spitzer 1978; Cen 1992 form) */
static double ppd__ff_cool(double T) { return 1.42e-27 * 1.3 * sqrt(T); }
/* C+ de-excitation, cm^3 s^-1: electrons and H atoms (Hollenbach & McKee 1989, Table 8) */
static double ppd__cii_ge(double T) { return 2.8e-7 * pow(T / 100.0, -0.5); }
static double ppd__cii_gh(double T) { return 8.0e-10 * pow(T / 100.0, 0.07); }

/* ---- rate table in ln T ---- */
#define PPD__TAB_N 1024
#define PPD__TAB_T0 30.0
#define PPD__TAB_T1 1.0e5
enum { PPD__R_QE = 0, PPD__R_QH = 10, PPD__R_AB = 20, PPD__R_LBH, PPD__R_AC, PPD__R_AO, PPD__R_KF, PPD__R_KR,
       PPD__R_LLYA, PPD__R_REC, PPD__R_LCI, PPD__R_FF, PPD__R_T07, PPD__R_CGE, PPD__R_CGH, PPD__R_N };

/* exact rates at T (beta_H, Ly alpha and collisional ionisation as logarithms) */
static void ppd__line_rates_exact(double T, double *r) {
    int p;
    for (p = 0; p < PPD__NPAIR; p++) { r[PPD__R_QE + p] = ppd__oi_qe_pair(p, T); r[PPD__R_QH + p] = ppd__oi_qh_pair(p, T); }
    r[PPD__R_AB] = ppd__alpha_B(T);
    r[PPD__R_LBH] = ppd__ln_beta_H(T);
    r[PPD__R_AC] = ppd__alpha_C(T);
    r[PPD__R_AO] = ppd__alpha_O(T);
    r[PPD__R_KF] = ppd__k_f(T);
    r[PPD__R_KR] = ppd__k_r(T);
    r[PPD__R_LLYA] = ppd__ln_lya(T);
    r[PPD__R_REC] = ppd__rec_cool(T);
    r[PPD__R_LCI] = ppd__ln_cion(T);
    r[PPD__R_FF] = ppd__ff_cool(T);
    r[PPD__R_T07] = pow(T / 1e4, 0.7);
    r[PPD__R_CGE] = ppd__cii_ge(T);
    r[PPD__R_CGH] = ppd__cii_gh(T);
}
static void ppd__line_rates_exp(double *r) {
    r[PPD__R_LBH] = exp(r[PPD__R_LBH]);
    r[PPD__R_LLYA] = exp(r[PPD__R_LLYA]);
    r[PPD__R_LCI] = exp(r[PPD__R_LCI]);
}
static void ppd__line_tab_build(double *tab) {
    int i;
    double l0 = log(PPD__TAB_T0), dl = (log(PPD__TAB_T1) - l0) / (PPD__TAB_N - 1);
    for (i = 0; i < PPD__TAB_N; i++) ppd__line_rates_exact(exp(l0 + dl * i), tab + (size_t)i * PPD__R_N);
}
/* interpolated rates at T into out[PPD__R_N] (logarithmic entries exponentiated) */
static void ppd__line_tab_eval(const double *tab, double T, double *out) {
    double l0 = log(PPD__TAB_T0), dl = (log(PPD__TAB_T1) - l0) / (PPD__TAB_N - 1);
    double u = (log(T) - l0) / dl, f;
    int i, k;
    const double *a, *b;
    if (!(u > 0)) u = 0;   /* also NaN */
    if (u > PPD__TAB_N - 1.000001) u = PPD__TAB_N - 1.000001;
    i = (int)u; f = u - i;
    a = tab + (size_t)i * PPD__R_N; b = a + PPD__R_N;
    for (k = 0; k < PPD__R_N; k++) out[k] = a[k] + f * (b[k] - a[k]);
    ppd__line_rates_exp(out);
}

/* ---- thermal balance: every heating and cooling term of one cell ---- */
PPD_API double ppd_xray_fheat(double xe) {
    double x = xe < 1e-4 ? 1e-4 : (xe > 1.0 ? 1.0 : xe);
    return 0.9971 * (1.0 - pow(1.0 - pow(x, 0.2663), 1.3163));
}
PPD_API double ppd_xray_fion(double xe) {
    double x = xe < 1e-4 ? 1e-4 : (xe > 1.0 ? 1.0 : xe);
    return 0.3908 * pow(1.0 - pow(x, 0.4092), 1.7592);
}
static double ppd__pe_eps(double psi, double t07) {
    return 4.87e-2 / (1.0 + 4.0e-3 * pow(psi, 0.73)) + 3.65e-2 * t07 / (1.0 + 2.0e-4 * psi);
}
PPD_API double ppd_pe_efficiency(double G0, double T, double ne) {
    double psi = ne > 0 ? G0 * sqrt(T) / ne : HUGE_VAL;
    if (!(T > 0) || !(G0 >= 0)) return NAN;
    return isinf(psi) ? 0.0 : ppd__pe_eps(psi, pow(T / 1e4, 0.7));
}
/* rt: rates at s->T from ppd__line_rates_exact (+exp) or the table */
static void ppd__therm_terms(const ppd_line_desc *d, const ppd_thermal_state *s, const double *rt, ppd_thermal_rates *r) {
    double T = s->T, nH = s->nH, x = s->x, ne = s->ne, nH0 = nH * (1.0 - x), np = nH * x, bz[5], pop[5], it, o, e;
    double ncp, cul, clu, fu;
    int p;
    memset(r, 0, sizeof *r);
    /* heating */
    r->h_xray = ppd_xray_fheat(ne / nH) * s->FX;
    r->h_euv = s->euv_ion * d->E_euv_exc * PPD__EV;
    if (s->G0 > 0 && d->f_dust > 0)
        r->h_pe = 1e-24 * d->f_dust * s->G0 * (ne > 0 ? ppd__pe_eps(s->G0 * sqrt(T) / ne, rt[PPD__R_T07]) : 0.0);
    /* O I: all ten lines of the 5-level atom */
    it = PPD__C2 / T;
    /* exponents capped at 650 so that the Boltzmann ratios of ppd__oi_solve
       stay finite below ~75 K (the capped levels then hold < e^-600) */
    bz[0] = 1.0;
    for (p = 1; p < 5; p++) bz[p] = exp(-PPD__MIN(it * ppd__oi_E[p], 650.0));
    ppd__oi_solve(rt + PPD__R_QE, rt + PPD__R_QH, bz, ne, nH0, pop);
    o = d->o_abund * s->fO0;
    for (p = 0; p < PPD__NPAIR; p++) {
        e = o * pop[ppd__oi_pu[p]] * ppd__oi_Apair[p] * PPD__HC * (ppd__oi_E[ppd__oi_pu[p]] - ppd__oi_E[ppd__oi_pl[p]]);
        r->c_oi += e;
        if (p == 3) r->c_oi6300 = e;
        if (p == 0) r->c_oi63 = e;
    }
    /* [C II] 158 um: two-level atom, g = 2, 4 */
    ncp = d->c_abund * s->fCp;
    if (ncp > 0) {
        cul = ne * rt[PPD__R_CGE] + nH0 * rt[PPD__R_CGH];
        clu = 2.0 * cul * exp(-it * PPD__CII_E);
        fu = clu / (clu + cul + PPD__CII_A);
        r->c_cii = ncp * fu * PPD__CII_A * PPD__HC * PPD__CII_E;
    }
    /* hydrogen: Ly alpha, recombination, collisional ionisation, free-free (per H: / nH) */
    r->c_lya = rt[PPD__R_LLYA] * ne * (1.0 - x);
    r->c_rec = rt[PPD__R_REC] * ne * x;
    r->c_cion = rt[PPD__R_LCI] * ne * (1.0 - x);
    r->c_ff = rt[PPD__R_FF] * ne * x;
    (void)np;
    /* P dV work of the flow: particles per H = 1 + He/H (0.1) + electrons */
    e = (1.1 + ne / nH) * PPD_LINE_KB * T * s->dlnrho_dt;
    if (e < 0) r->c_adiab = -e; else r->h_comp = e;
    r->heat = r->h_xray + r->h_euv + r->h_pe + r->h_comp;
    r->cool = r->c_oi + r->c_cii + r->c_lya + r->c_rec + r->c_cion + r->c_ff + r->c_adiab;
}

PPD_API ppd_status ppd_thermal_rates_eval(const ppd_line_desc *d, const ppd_thermal_state *s, ppd_thermal_rates *r,
                                          ppd_err *err) {
    ppd_line_desc dd;
    double rt[PPD__R_N];
    if (!s || !r) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "thermal_rates: NULL argument");
    if (d) dd = *d; else memset(&dd, 0, sizeof dd);
    PPD__TRY(ppd_line_desc_defaults(&dd, err));
    if (!(s->T > 0) || !isfinite(s->T) || !(s->nH > 0) || !isfinite(s->nH) || !(s->x >= 0 && s->x <= 1) ||
        !(s->ne >= 0) || !isfinite(s->ne) || !(s->fO0 >= 0 && s->fO0 <= 1) || !(s->fCp >= 0 && s->fCp <= 1) ||
        !(s->FX >= 0) || !isfinite(s->FX) || !(s->euv_ion >= 0) || !isfinite(s->euv_ion) || !(s->G0 >= 0) ||
        !isfinite(s->G0) || !isfinite(s->dlnrho_dt))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "thermal_rates: T %g nH %g x %g ne %g fO0 %g fC+ %g FX %g euv %g G0 %g dlnrho/dt %g: want T, nH > 0, "
                           "fractions in [0, 1], the rest finite >= 0", s->T, s->nH, s->x, s->ne, s->fO0, s->fCp, s->FX,
                           s->euv_ion, s->G0, s->dlnrho_dt);
    ppd__line_rates_exact(s->T, rt);
    ppd__line_rates_exp(rt);
    ppd__therm_terms(&dd, s, rt, r);
    return PPD_OK;
}

/* ---- desc ---- */
PPD_API ppd_status ppd_line_desc_defaults(ppd_line_desc *d, ppd_err *err) {
    if (!d) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: desc is NULL");
    if (d->n_rays == 0) d->n_rays = d->paper_rays ? 361 : 48;
    if (d->n_r == 0) d->n_r = 96;
    if (d->r_min_au == 0) d->r_min_au = 0.04;
    if (d->r_max_au == 0) d->r_max_au = 4.0;
    if (d->R_out_au == 0) d->R_out_au = d->r_max_au;
    if (d->n_bins == 0) d->n_bins = 4000;
    if (d->v_max == 0) d->v_max = 250.0;
    if (d->sigma_inst == 0) d->sigma_inst = 8.0;
    if (d->n_tclass == 0) d->n_tclass = 24;
    if (d->n_phi == 0) d->n_phi = 16;
    if (d->o_abund == 0) d->o_abund = 4.9e-4;
    if (d->c_abund == 0) d->c_abund = 2.7e-4;
    if (d->f_dust == 0) d->f_dust = 0.1;
    if (d->T_eff_star == 0) d->T_eff_star = 4000.0;
    if (d->E_euv_exc == 0) d->E_euv_exc = 3.0;
    if (d->n_rays < 3) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: n_rays = %d, want >= 3", d->n_rays);
    if (d->n_r < 1 || d->n_r > 100000) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: n_r = %d, want 1..1e5", d->n_r);
    if (!(d->r_min_au > 0) || !(d->r_max_au > d->r_min_au))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: r_min_au = %g, r_max_au = %g, want 0 < r_min < r_max",
                           d->r_min_au, d->r_max_au);
    if (!(d->R_out_au > 0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: R_out_au = %g, want > 0", d->R_out_au);
    if (d->n_bins < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: n_bins = %d, want >= 2", d->n_bins);
    if (!(d->v_max > 0) || !isfinite(d->v_max))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: v_max = %g km/s, want > 0", d->v_max);
    if (!(d->sigma_inst > 0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: sigma_inst = %g, want > 0", d->sigma_inst);
    if (d->n_tclass < 1 || d->n_tclass > 256)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: n_tclass = %d, want 1..256", d->n_tclass);
    if (d->n_phi < 1 || d->n_phi > 256) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: n_phi = %d, want 1..256", d->n_phi);
    if (!(d->E_euv_exc > 0) || !isfinite(d->E_euv_exc))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: E_euv_exc = %g eV, want > 0", d->E_euv_exc);
    if (!(d->o_abund > 0) || !(d->c_abund >= 0) || !(d->f_dust >= 0) || !(d->T_eff_star > 0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: abundances / f_dust / T_eff_star must be positive");
    return PPD_OK;
}

PPD_API void ppd_line_src_defaults(ppd_line_src *s) {
    memset(s, 0, sizeof *s);
    s->R_in_au = 0.05; s->M_star = 1.0; s->n_ref = 5e8; s->T_ref = 8000.0; s->T_slope = 1.0;
    s->T_max = 1e4; s->T_floor = 30.0; s->L_stell = 1.0; s->L_FUV = 3e31; s->Phi_EUV = 3e41; s->L_X = 2e30;
}

#define PPD__TCL_LO 30.0
#define PPD__TCL_HI 3.0e4
#define PPD__SIGTH(T) (sqrt(PPD_LINE_KB * (T) / (15.999 * 1.66053907e-24)) * 1e-5)   /* km/s */
#define PPD__RAYW 12   /* per-ray scratch doubles per cell */

PPD_API void ppd_line_work_destroy(ppd_line_work *w) {
    if (!w) return;
    ppd_free(&w->allocator, w->cells); ppd_free(&w->allocator, w->r_edge); ppd_free(&w->allocator, w->ray_buf);
    ppd_free(&w->allocator, w->tab); ppd_free(&w->allocator, w->hist); ppd_free(&w->allocator, w->acc);
    ppd_free(&w->allocator, w->tmp); ppd_free(&w->allocator, w->kern); ppd_free(&w->allocator, w->herm);
    memset(w, 0, sizeof *w);
}

PPD_API ppd_status ppd_line_work_create(ppd_line_work *w, const ppd_line_desc *desc, ppd_err *err) {
    ppd_line_desc d;
    double dv, sig_max, hq;
    int i, m, kmax;
    if (!w) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: work is NULL");
    memset(w, 0, sizeof *w);
    if (desc) d = *desc; else memset(&d, 0, sizeof d);
    PPD__TRY(ppd_line_desc_defaults(&d, err));
    w->d = d;
    w->allocator = d.allocator;
    dv = 2.0 * d.v_max / d.n_bins;
    m = 1;
    if (!d.no_instrument) {
        hq = d.sigma_inst / 16.0;
        m = (int)floor(hq / dv + 1e-9);
        if (m < 1) m = 1;
        if (m > 64) m = 64;
        while (d.n_bins % m) m--;
    }
    w->m_sub = m;
    w->h_int = m * dv;
    sig_max = d.no_thermal ? 0.0 : PPD__SIGTH(PPD__TCL_HI);
    if (!d.no_instrument) sig_max = sqrt(sig_max * sig_max + d.sigma_inst * d.sigma_inst);
    kmax = (int)ceil(6.0 * sig_max / w->h_int) + 1;
    w->pad = kmax + 2;
    w->n_int = d.n_bins / m + 2 * w->pad;
    w->v0_int = -d.v_max - w->pad * w->h_int;
    w->cap_cells = d.n_rays * d.n_r;
    w->cells = (ppd_line_cell *)ppd_malloc(&w->allocator, sizeof(ppd_line_cell) * (size_t)w->cap_cells);
    w->r_edge = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)(d.n_r + 1));
    w->ray_buf = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)(PPD__RAYW * d.n_r + 8));
    w->tab = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)PPD__TAB_N * PPD__R_N);
    w->hist = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)(d.n_tclass + 1) * (size_t)(w->n_int + 2));
    w->acc = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)w->n_int);
    w->tmp = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)w->n_int);
    w->kern = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)(2 * kmax + 3));
    w->herm = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)(3 * m));
    if (!w->cells || !w->r_edge || !w->ray_buf || !w->tab || !w->hist || !w->acc || !w->tmp || !w->kern || !w->herm) {
        ppd_line_work_destroy(w);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "line: workspace allocation failed (n_rays %d, n_r %d, n_bins %d)",
                           d.n_rays, d.n_r, d.n_bins);
    }
    for (i = 0; i <= d.n_r; i++) w->r_edge[i] = d.r_min_au * pow(d.r_max_au / d.r_min_au, (double)i / d.n_r);
    ppd__line_tab_build(w->tab);
    for (i = 0; i < m; i++) {   /* Hermite basis differences over sub-bin i */
        double t0 = (double)i / m, t1 = (double)(i + 1) / m;
#define PPD__H01(t) ((3.0 - 2.0 * (t)) * (t) * (t))
#define PPD__H10(t) ((t) * ((t) - 1.0) * ((t) - 1.0))
#define PPD__H11(t) ((t) * (t) * ((t) - 1.0))
        w->herm[3 * i + 0] = PPD__H01(t1) - PPD__H01(t0);
        w->herm[3 * i + 1] = PPD__H10(t1) - PPD__H10(t0);
        w->herm[3 * i + 2] = PPD__H11(t1) - PPD__H11(t0);
#undef PPD__H01
#undef PPD__H10
#undef PPD__H11
    }
    return PPD_OK;
}

PPD_API double ppd_line_vbin(const ppd_line_desc *d, int k) {
    double dv = 2.0 * d->v_max / d->n_bins;
    return -d->v_max + (k + 0.5) * dv;
}

static int ppd__line_class(const ppd_line_work *w, double T) {
    int nt = w->d.n_tclass, c;
    double u;
    if (w->d.no_thermal || !(T > 0)) return nt;
    if (nt == 1) return 0;
    u = log(T / PPD__TCL_LO) / log(PPD__TCL_HI / PPD__TCL_LO) * (nt - 1);
    c = (int)floor(u + 0.5);
    if (c < 0) c = 0;
    if (c > nt - 1) c = nt - 1;
    return c;
}
static double ppd__line_class_T(const ppd_line_work *w, int c) {
    int nt = w->d.n_tclass;
    if (c >= nt) return 0.0;
    if (nt == 1) return sqrt(PPD__TCL_LO * PPD__TCL_HI);
    return PPD__TCL_LO * pow(PPD__TCL_HI / PPD__TCL_LO, (double)c / (nt - 1));
}
PPD_API double ppd_line_tclass(const ppd_line_work *w, double T) {
    return ppd__line_class_T(w, ppd__line_class(w, T));
}

PPD_API double ppd_line_continuum(double L_stell, double T_eff) {
    double lam = PPD_LINE_LAMBDA_6300 * 1e-8, c = 2.99792458e10, h = 6.62607015e-27, sb = 5.670374419e-5;
    double x = h * c / (lam * PPD_LINE_KB * T_eff);
    double Blam = 2.0 * h * c * c / (lam * lam * lam * lam * lam) / expm1(x);
    double frac_per_cm = PPD__PI * Blam / (sb * T_eff * T_eff * T_eff * T_eff);
    return L_stell * frac_per_cm * lam / PPD_LINE_CLIGHT_KMS;
}

/* ---- radiation march along one ray ----
   Cell arrays (n): rc [cm], dr [cm] (covered path), nH (0 = empty), T.
   Writes x, ne, fO0, N[n+1]. */
typedef struct ppd__cellpar {
    double nH, tau, pv0, zeta, gc, xc, ab, bh, ac;   /* per-cell constants of the H balance */
} ppd__cellpar;

static double ppd__line_ne(const ppd__cellpar *c, double x) {
    double a = c->nH * x, b = c->nH * c->xc, g = c->gc, ne;
    if (g > 0 && b > 0) {
        double bq = g - a * c->ac, disc = bq * bq + 4.0 * c->ac * (a + b) * g;
        ne = bq >= 0 ? 2.0 * (a + b) * g / (bq + sqrt(disc)) : (-bq + sqrt(disc)) / (2.0 * c->ac);
    } else ne = a;
    return ne > 1e-300 ? ne : 1e-300;
}
/* ln(lhs) - ln(rhs) of the H balance divided by n_e, at y = logit x */
static double ppd__line_hfun(const ppd__cellpar *c, double y, double *xo, double *neo) {
    double e = exp(-y), x = 1.0 / (1.0 + e), xm = e * x, ne, pv, lhs, rhs;
    if (y > 700) { x = 1.0; xm = e; }
    ne = ppd__line_ne(c, x);
    pv = c->tau > 0 ? c->pv0 * (-expm1(-c->tau * xm)) : 0.0;
    lhs = (pv + c->zeta * c->nH * xm) / ne + c->bh * c->nH * xm;
    rhs = c->ab * c->nH * x;
    if (xo) *xo = x;
    if (neo) *neo = ne;
    return log(lhs / rhs);
}
/* Root of the (monotone decreasing) H(y): secant from the previous cell's
   root, safeguarded by a bracket and bisection. |dy| < 1e-8 (x to 1e-8 relative). */
static double ppd__line_solve_y(const ppd__cellpar *c, double yg, double *slope) {
    double ya, fa, yb, fb, lo = -80.0, hi = 60.0, sl = *slope, y, step;
    int it, have_lo = 0, have_hi = 0;
    if (yg < -70) yg = -70;
    if (yg > 50) yg = 50;
    ya = yg; fa = ppd__line_hfun(c, ya, NULL, NULL);
    if (fa == 0) return ya;
    if (fa > 0) { lo = ya; have_lo = 1; } else { hi = ya; have_hi = 1; }
    step = -fa / (sl < -1e-3 ? sl : -1.0);
    if (step > 8) step = 8;
    if (step < -8) step = -8;
    yb = ya + step;
    for (it = 0; it < 200; it++) {
        if (!(yb > lo && yb < hi)) yb = (have_lo && have_hi) ? 0.5 * (lo + hi) : (have_lo ? PPD__MIN(lo + 16.0, 0.5 * (lo + hi)) : PPD__MAX(hi - 16.0, 0.5 * (lo + hi)));
        fb = ppd__line_hfun(c, yb, NULL, NULL);
        if (fb == 0) return yb;
        if (fb > 0) { lo = yb; have_lo = 1; } else { hi = yb; have_hi = 1; }
        if (fabs(yb - ya) < 1e-8 || (have_lo && have_hi && hi - lo < 1e-8)) break;
        if (fb != fa) {
            double s2 = (fb - fa) / (yb - ya);
            if (s2 < 0) *slope = s2;
            y = yb - fb / (s2 < 0 ? s2 : -1.0);
        } else y = 0.5 * (lo + hi);
        ya = yb; fa = fb; yb = y;
    }
    return yb;
}

static void ppd__line_march(const ppd_line_work *w, const ppd_line_src *src, int n, const double *rc,
                            const double *dr, const double *nH, const double *T, double *x, double *ne,
                            double *fO0, double *Nph) {
    const double sig_h = 6.30e-18, sig_x = 2.27e-22, w_ion = 37.0 * 1.602176634e-12, zeta_cr = 1e-17;
    const double F_D = 2.7e-3;
    double N = src->Phi_EUV / (4.0 * PPD__PI), col = 0.0, yprev = -10.0, slope = -1.5, rates[PPD__R_N];
    int i;
    for (i = 0; i < n; i++) {
        ppd__cellpar c;
        double cm, r2, V, y, xi, nei, xm, gam_h, ratio, P;
        if (Nph) Nph[i] = N;
        if (!(nH[i] > 0)) { x[i] = 0.0; if (ne) ne[i] = 0.0; if (fO0) fO0[i] = 1.0; continue; }
        cm = col + 0.5 * nH[i] * dr[i];
        r2 = rc[i] * rc[i];
        V = r2 * dr[i];
        ppd__line_tab_eval(w->tab, T[i], rates);
        c.nH = nH[i];
        c.tau = sig_h * nH[i] * dr[i];
        c.pv0 = N / V;
        c.zeta = zeta_cr + src->L_X / (4.0 * PPD__PI * r2) * sig_x / w_ion * exp(-sig_x * cm);
        c.gc = 3.5e-10 * src->L_FUV / (4.0 * PPD__PI * r2 * F_D) * exp(-3.76 * w->d.f_dust * cm / 1.87e21);
        c.xc = w->d.c_abund;
        c.ab = rates[PPD__R_AB];
        c.bh = rates[PPD__R_LBH];
        c.ac = rates[PPD__R_AC];
        y = ppd__line_solve_y(&c, yprev, &slope);
        yprev = y;
        ppd__line_hfun(&c, y, &xi, &nei);
        xm = exp(-y) * xi;
        /* EUV absorbed in the cell and the per-atom rate */
        P = c.tau > 0 ? N * (-expm1(-c.tau * xm)) : 0.0;
        {
            double z = c.tau * xm, phi = z > 1e-8 ? -expm1(-z) / z : 1.0 - 0.5 * z;
            gam_h = N * sig_h * phi / r2;
        }
        ratio = (rates[PPD__R_KF] * nH[i] * xi + gam_h) / (rates[PPD__R_KR] * nH[i] * xm + rates[PPD__R_AO] * nei);
        x[i] = xi;
        if (ne) ne[i] = nei;
        if (fO0) fO0[i] = 1.0 / (1.0 + ratio);
        N -= P;
        if (N < 0) N = 0;
        col += nH[i] * dr[i];
    }
    if (Nph) Nph[n] = N;
}

/* ---- the thermal-balance march ----
   Same radiation march as ppd__line_march, but every cell's T solves
   heat(T) = cool(T) (ln(heat/cool) = 0 in u = ln T; every evaluation
   re-solves the ionisation at that T), starting from the launch T Tl[i]:
   geometric steps in the direction of the net heating (doubling, from 0.15
   in ln T) until the sign changes, then Illinois regula falsi to |du| < 1e-4.
   The root found is the first one met from the launch T, i.e. the branch a
   parcel launched at Tl relaxes to when the balance has several roots. */
typedef struct ppd__thcell {
    const ppd_line_work *w;
    ppd__cellpar c;
    ppd_thermal_state s;
    double N, V, r2, y, slope, x, ne, xm, P, fO0;
    int nev;
} ppd__thcell;
static double ppd__line_th_eval(ppd__thcell *q, double u) {
    double T = exp(u), rt[PPD__R_N], z, phi, gam_h, ratio;
    ppd_thermal_rates r;
    ppd__line_tab_eval(q->w->tab, T, rt);
    q->c.ab = rt[PPD__R_AB];
    q->c.bh = rt[PPD__R_LBH];
    q->c.ac = rt[PPD__R_AC];
    q->y = ppd__line_solve_y(&q->c, q->y, &q->slope);
    ppd__line_hfun(&q->c, q->y, &q->x, &q->ne);
    q->xm = exp(-q->y) * q->x;
    q->P = q->c.tau > 0 ? q->N * (-expm1(-q->c.tau * q->xm)) : 0.0;
    z = q->c.tau * q->xm;
    phi = z > 1e-8 ? -expm1(-z) / z : 1.0 - 0.5 * z;
    gam_h = q->N * 6.30e-18 * phi / q->r2;
    ratio = (rt[PPD__R_KF] * q->c.nH * q->x + gam_h) / (rt[PPD__R_KR] * q->c.nH * q->xm + rt[PPD__R_AO] * q->ne);
    q->fO0 = 1.0 / (1.0 + ratio);
    q->s.T = T;
    q->s.x = q->x;
    q->s.ne = q->ne;
    q->s.fO0 = q->fO0;
    q->s.fCp = q->c.gc > 0 ? q->c.gc / (q->c.gc + q->c.ac * q->ne) : 0.0;
    q->s.euv_ion = q->P / (q->V * q->c.nH);
    ppd__therm_terms(&q->w->d, &q->s, rt, &r);
    q->nev++;
    return log((r.heat + 1e-300) / (r.cool + 1e-300));
}
#define PPD__TH_FTOL 2e-3   /* |ln(heat/cool)| accepted as balanced */
/* Illinois regula falsi on a bracket (fa, fb of opposite signs); returns the
   last evaluated point (the cell state is at it). *sl: slope estimate. */
static double ppd__line_th_illinois(ppd__thcell *q, double ua, double fa, double ub, double fb, double *sl) {
    double uc = ub;
    int it, side = 0;
    for (it = 0; it < 60; it++) {
        double fc;
        uc = (ua * fb - ub * fa) / (fb - fa);
        if (!(uc > PPD__MIN(ua, ub) && uc < PPD__MAX(ua, ub))) uc = 0.5 * (ua + ub);
        fc = ppd__line_th_eval(q, uc);
        if (ub != ua) *sl = (fb - fa) / (ub - ua);
        if (fabs(fc) < PPD__TH_FTOL || fabs(ub - ua) < 1e-4) return uc;
        ppd__illinois_keep(&ua, &fa, &ub, &fb, uc, fc, (fc > 0) == (fb > 0), &side);
    }
    return uc;
}
/* The root met first from the launch T: geometric steps (doubling from 0.15
   in ln T) in the direction of the net heating until the sign changes. */
static double ppd__line_th_launch(ppd__thcell *q, double Tl, double *sl) {
    const double ulo = log(PPD__TAB_T0), uhi = log(PPD__TAB_T1);
    double ua = log(Tl < PPD__TAB_T0 ? PPD__TAB_T0 : (Tl > PPD__TAB_T1 ? PPD__TAB_T1 : Tl)), fa, ub, fb, h = 0.15, dir;
    fa = ppd__line_th_eval(q, ua);
    if (fabs(fa) < PPD__TH_FTOL) return ua;
    dir = fa > 0 ? 1.0 : -1.0;
    for (;;) {
        ub = ua + dir * h;
        if (ub > uhi) ub = uhi;
        if (ub < ulo) ub = ulo;
        fb = ppd__line_th_eval(q, ub);
        if (fabs(fb) < PPD__TH_FTOL) return ub;
        if ((fb > 0) != (fa > 0)) break;
        if (ub == uhi || ub == ulo) return ub;   /* no root inside the table: its end */
        ua = ub; fa = fb;
        h = h * 2.0 > 1.5 ? 1.5 : h * 2.0;
    }
    return ppd__line_th_illinois(q, ua, fa, ub, fb, sl);
}
/* Continuation from the neighbouring cell's root ug (slope *sl): secant
   steps until the balance holds or a bracket is found (then Illinois). A
   root with rising net heating (thermally unstable) or no root within 8
   steps falls back to the launch search. */
static double ppd__line_th_solve(ppd__thcell *q, double Tl, double ug, double *sl) {
    const double ulo = log(PPD__TAB_T0), uhi = log(PPD__TAB_T1);
    double u0 = ug, f0, u1, f1, s = *sl < -0.05 ? *sl : -3.0, du, r;
    int it;
    f0 = ppd__line_th_eval(q, u0);
    if (fabs(f0) < PPD__TH_FTOL) return u0;
    for (it = 0; it < 8; it++) {
        du = -f0 / s;
        if (du > 1.0) du = 1.0;
        if (du < -1.0) du = -1.0;
        u1 = u0 + du;
        if (u1 > uhi) u1 = uhi;
        if (u1 < ulo) u1 = ulo;
        if (u1 == u0) break;
        f1 = ppd__line_th_eval(q, u1);
        if (fabs(f1) < PPD__TH_FTOL) { *sl = (f1 - f0) / (u1 - u0); if (*sl < 0) return u1; break; }
        if ((f1 > 0) != (f0 > 0)) {
            if ((f1 - f0) / (u1 - u0) >= 0) break;                /* unstable root */
            if (u1 > u0) r = ppd__line_th_illinois(q, u0, f0, u1, f1, sl);
            else r = ppd__line_th_illinois(q, u1, f1, u0, f0, sl);
            return r;
        }
        s = (f1 - f0) / (u1 - u0);
        if (!(s < -0.05)) s = -3.0;
        u0 = u1; f0 = f1;
    }
    *sl = -3.0;
    return ppd__line_th_launch(q, Tl, sl);
}
static int ppd__line_march_th(const ppd_line_work *w, const ppd_line_src *src, int n, const double *rc,
                              const double *dr, const double *nH, const double *Tl, const double *ad, double *T,
                              double *x, double *ne, double *fO0, double *Nph) {
    const double sig_h = 6.30e-18, sig_x = 2.27e-22, w_ion = 37.0 * 1.602176634e-12, zeta_cr = 1e-17;
    const double F_D = 2.7e-3, F_H = 1.6e-3;
    double N = src->Phi_EUV / (4.0 * PPD__PI), col = 0.0;
    ppd__thcell q;
    double uprev = 0.0, uprev2 = 0.0, sl = -3.0;
    int i, nev = 0, first = 1, nprev = 0, iprev = -2;
    memset(&q, 0, sizeof q);
    q.w = w;
    q.y = -10.0; q.slope = -1.5;
    for (i = 0; i < n; i++) {
        double cm, u, fx;
        if (Nph) Nph[i] = N;
        if (!(nH[i] > 0)) { x[i] = 0.0; T[i] = 0.0; if (ne) ne[i] = 0.0; if (fO0) fO0[i] = 1.0; continue; }
        cm = col + 0.5 * nH[i] * dr[i];
        q.r2 = rc[i] * rc[i];
        q.V = q.r2 * dr[i];
        q.N = N;
        q.c.nH = nH[i];
        q.c.tau = sig_h * nH[i] * dr[i];
        q.c.pv0 = N / q.V;
        fx = src->L_X / (4.0 * PPD__PI * q.r2) * sig_x * exp(-sig_x * cm);
        q.c.zeta = zeta_cr + fx / w_ion;
        q.c.gc = 3.5e-10 * src->L_FUV / (4.0 * PPD__PI * q.r2 * F_D) * exp(-3.76 * w->d.f_dust * cm / 1.87e21);
        q.c.xc = w->d.c_abund;
        q.s.nH = nH[i];
        q.s.FX = fx;
        q.s.G0 = src->L_FUV / (4.0 * PPD__PI * q.r2 * F_H) * exp(-1.8 * w->d.f_dust * cm / 1.87e21);
        q.s.dlnrho_dt = ad ? ad[i] : 0.0;
        if (first) u = ppd__line_th_launch(&q, Tl[i], &sl);
        else u = ppd__line_th_solve(&q, Tl[i], nprev >= 2 && iprev == i - 1 ? 2.0 * uprev - uprev2 : uprev, &sl);
        uprev2 = uprev;
        nprev = iprev == i - 1 ? nprev + 1 : 1;
        iprev = i;
        first = 0;
        uprev = u;
        T[i] = q.s.T;
        x[i] = q.x;
        if (ne) ne[i] = q.ne;
        if (fO0) fO0[i] = q.fO0;
        N -= q.P;
        if (N < 0) N = 0;
        col += nH[i] * dr[i];
    }
    if (Nph) Nph[n] = N;
    nev = q.nev;
    return nev;
}

PPD_API ppd_status ppd_line_ray_thermal(const ppd_line_work *w, const ppd_line_src *src, int n, const double *r_edge,
                                        const double *nH, const double *T_launch, const double *dlnrho_dt, double *T,
                                        double *x, double *ne, double *fO0, double *N, ppd_err *err) {
    double *rc, *dr;
    int i;
    ppd_allocator al;
    if (!w || !w->tab || !src || n < 1 || !r_edge || !nH || !T_launch || !T || !x)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_ray_thermal: NULL argument or n = %d < 1", n);
    for (i = 0; i < n; i++)
        if (!(r_edge[i + 1] > r_edge[i]) || !(r_edge[i] > 0) || !(nH[i] >= 0) || !isfinite(nH[i]) ||
            (nH[i] > 0 && !(T_launch[i] > 0)) || (dlnrho_dt && !isfinite(dlnrho_dt[i])))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                               "line_ray_thermal: cell %d: r_edge ascending > 0, nH >= 0, T_launch > 0, finite dlnrho_dt required", i);
    al = w->allocator;
    rc = (double *)ppd_malloc(&al, sizeof(double) * (size_t)n * 2);
    if (!rc) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "line_ray_thermal: %d cells", n);
    dr = rc + n;
    for (i = 0; i < n; i++) { rc[i] = sqrt(r_edge[i] * r_edge[i + 1]); dr[i] = r_edge[i + 1] - r_edge[i]; }
    (void)ppd__line_march_th(w, src, n, rc, dr, nH, T_launch, dlnrho_dt, T, x, ne, fO0, N);
    ppd_free(&al, rc);
    return PPD_OK;
}

PPD_API ppd_status ppd_line_ray(const ppd_line_work *w, const ppd_line_src *src, int n, const double *r_edge,
                                const double *nH, const double *T, double *x, double *ne, double *fO0,
                                double *N, ppd_err *err) {
    double *rc, *dr;
    int i;
    ppd_allocator al;
    if (!w || !src || n < 1 || !r_edge || !nH || !T || !x)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_ray: NULL argument or n = %d < 1", n);
    for (i = 0; i < n; i++)
        if (!(r_edge[i + 1] > r_edge[i]) || !(r_edge[i] > 0) || !(nH[i] >= 0) || (nH[i] > 0 && !(T[i] > 0)))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_ray: cell %d: r_edge ascending > 0, nH >= 0, T > 0 required", i);
    al = w->allocator;
    rc = (double *)ppd_malloc(&al, sizeof(double) * (size_t)n * 2);
    if (!rc) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "line_ray: %d cells", n);
    dr = rc + n;
    for (i = 0; i < n; i++) { rc[i] = sqrt(r_edge[i] * r_edge[i + 1]); dr[i] = r_edge[i + 1] - r_edge[i]; }
    ppd__line_march(w, src, n, rc, dr, nH, T, x, ne, fO0, N);
    ppd_free(&al, rc);
    return PPD_OK;
}

/* field interpolation at s: ln rho and v linear in ln s (linear in s below the first positive node) */
static void ppd__line_field_at(const ppd_line_field *f, double s, double *rho, double *vp, double *vphi) {
    int n = f->n, lo = 0, hi = n - 1;
    double w;
    if (s >= f->s[n - 1]) {
        double s1 = f->s[n - 2], s2 = f->s[n - 1], sl = 0.0;
        if (s1 > 0 && s2 > s1) sl = log(f->rho[n - 1] / f->rho[n - 2]) / log(s2 / s1);
        *rho = f->rho[n - 1] * (s2 > 0 ? pow(s / s2, sl) : 1.0);
        *vp = f->vp[n - 1]; *vphi = f->vphi[n - 1];
        return;
    }
    if (s <= f->s[0]) { *rho = f->rho[0]; *vp = f->vp[0]; *vphi = f->vphi[0]; return; }
    while (hi - lo > 1) { int mid = (lo + hi) / 2; if (f->s[mid] <= s) lo = mid; else hi = mid; }
    if (f->s[lo] > 0) w = log(s / f->s[lo]) / log(f->s[hi] / f->s[lo]);
    else w = (s - f->s[lo]) / (f->s[hi] - f->s[lo]);
    *rho = exp((1.0 - w) * log(f->rho[lo]) + w * log(f->rho[hi]));
    *vp = f->vp[lo] + w * (f->vp[hi] - f->vp[lo]);
    *vphi = f->vphi[lo] + w * (f->vphi[hi] - f->vphi[lo]);
}

/* adaptive rays: boundaries in s (units of R0) at 0, log-spaced 1e-4..1e3, infinity;
   ray j covers [sb0, sb1) and is evaluated at sc (geometric centre) */
#define PPD__RAY_SLO 1e-4
#define PPD__RAY_SHI 1e3
static double ppd__line_sb(int n, int k) {
    if (k <= 0) return 0.0;
    if (k >= n) return HUGE_VAL;
    if (n == 2) return sqrt(PPD__RAY_SLO * PPD__RAY_SHI);
    return PPD__RAY_SLO * pow(PPD__RAY_SHI / PPD__RAY_SLO, (double)(k - 1) / (n - 2));
}
static void ppd__line_ray_s(int n, int j, double *sb0, double *sb1, double *sc) {
    *sb0 = ppd__line_sb(n, j); *sb1 = ppd__line_sb(n, j + 1);
    if (j == 0) *sc = 0.5 * *sb1;
    else if (j == n - 1) *sc = 2.0 * *sb0;
    else *sc = sqrt(*sb0 * *sb1);
}
/* sin(beta) of the ray on which every field line is at arc length s:
   tan(beta) = t - (t - z0)/(1 + s cos theta') */
static double ppd__line_mu_of_s(double s, double t, double z0, double ct) {
    double tb = isinf(s) ? t : t - (t - z0) / (1.0 + s * ct);
    return tb / sqrt(1.0 + tb * tb);
}

/* ppd_line_emit's inputs: the field table (s ascending, rho > 0, finite
   velocities), the wedge geometry and the source terms. */
static ppd_status ppd__line_emit_check(const ppd_line_field *f, const ppd_line_src *src, ppd_err *err) {
    int i;
    if (f->n < 2 || !f->s || !f->rho || !f->vp || !f->vphi)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_emit: field table n = %d (want >= 2) or NULL arrays", f->n);
    for (i = 0; i < f->n; i++) {
        if (!(f->rho[i] > 0) || !isfinite(f->rho[i]) || !isfinite(f->vp[i]) || !isfinite(f->vphi[i]) || !(f->s[i] >= 0) ||
            (i > 0 && !(f->s[i] >= f->s[i - 1])))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                               "line_emit: field point %d (s=%g rho=%g vp=%g vphi=%g): want s >= 0 ascending, rho > 0, finite",
                               i, f->s[i], f->rho[i], f->vp[i], f->vphi[i]);
    }
    if (!(f->theta_deg > 0 && f->theta_deg < 90) || !(f->z0 >= 0) || !(tan(f->theta_deg * PPD__PI / 180) > f->z0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_emit: theta_deg = %g, z0 = %g: want 0 < theta < 90, tan(theta) > z0",
                           f->theta_deg, f->z0);
    if (!(src->R_in_au > 0) || !(src->M_star > 0) || !(src->n_ref > 0) || !(src->T_ref > 0) || !(src->T_max > 0) ||
        !(src->T_floor >= 0) || !(src->L_FUV >= 0) || !(src->Phi_EUV >= 0) || !(src->L_X >= 0) || !isfinite(src->T_slope))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "line_emit: src R_in %g M* %g n_ref %g T_ref %g T_max %g L_FUV %g Phi %g L_X %g: want positive",
                           src->R_in_au, src->M_star, src->n_ref, src->T_ref, src->T_max, src->L_FUV, src->Phi_EUV, src->L_X);
    return PPD_OK;
}

PPD_API ppd_status ppd_line_emit(ppd_line_work *w, const ppd_line_field *f, const ppd_line_src *src,
                                 ppd_line_result *res, ppd_err *err) {
    const ppd_line_desc *d;
    double th, tt, ct, st, rates[PPD__R_N], L63 = 0, L55 = 0, L636 = 0, sne = 0, sT = 0, sr = 0, esc = 0;
    double e41, e54, e42;
    int j, i, nr, nwr = 0;
    if (!w || !w->cells || !f || !src || !res) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_emit: NULL argument");
    d = &w->d;
    memset(res, 0, sizeof *res);
    w->n_cells = 0;
    PPD__TRY(ppd__line_emit_check(f, src, err));
    nr = d->n_r;
    th = f->theta_deg * PPD__PI / 180.0; tt = tan(th); ct = cos(th); st = sin(th);
    e41 = PPD__HC * (ppd__oi_E[3] - ppd__oi_E[0]);
    e42 = PPD__HC * (ppd__oi_E[3] - ppd__oi_E[1]);
    e54 = PPD__HC * (ppd__oi_E[4] - ppd__oi_E[3]);
    for (j = 0; j < d->n_rays; j++) {
        double mu, cb, wj, g, sh, rho_h, vp_h, vphi_h, rlo, rhi;
        double *rc = w->ray_buf, *dr = rc + nr, *nH = dr + nr, *T = nH + nr, *x = T + nr, *ne = x + nr, *fo = ne + nr;
        double *R0s = fo + nr, *Nph = R0s + nr, *Tl = Nph + nr + 1, *ad = Tl + nr, dlr = 0.0;
        int any = 0;
        if (d->paper_rays) {   /* uniform in mu = sin(beta), trapezoid weights (the paper's grid) */
            mu = (double)j / (d->n_rays - 1);
            wj = 1.0 / (d->n_rays - 1);
            if (j == 0 || j == d->n_rays - 1) wj *= 0.5;
        } else {               /* rays log-spaced in s on the wedge z0 < tan(beta) < tan(theta') */
            double sb0, sb1, sc;
            ppd__line_ray_s(d->n_rays, j, &sb0, &sb1, &sc);
            mu = ppd__line_mu_of_s(sc, tt, f->z0, ct);
            wj = ppd__line_mu_of_s(sb1, tt, f->z0, ct) - ppd__line_mu_of_s(sb0, tt, f->z0, ct);
        }
        cb = sqrt(1.0 - mu * mu);
        if (!(mu > f->z0 * cb) || !(cb * tt - mu > 0)) continue;
        g = (cb * tt - mu) / (tt - f->z0);
        sh = (cb / g - 1.0) / ct;
        ppd__line_field_at(f, sh, &rho_h, &vp_h, &vphi_h);
        if (src->thermal) {   /* d ln rho/ds on this ray (s in R0), for the P dV term */
            double hs = 1e-3 * PPD__MAX(sh, 1e-6), ra, rb, va, vb;
            ppd__line_field_at(f, sh + hs, &rb, &vb, &va);
            ppd__line_field_at(f, sh > hs ? sh - hs : 0.0, &ra, &va, &vb);
            dlr = log(rb / ra) / (hs + (sh > hs ? hs : sh));
        }
        rlo = src->R_in_au / g; rhi = d->R_out_au / g;
        for (i = 0; i < nr; i++) {
            double lo = PPD__MAX(w->r_edge[i], rlo), hi = PPD__MIN(w->r_edge[i + 1], rhi), R0, Tc;
            if (!(hi > lo)) { nH[i] = 0.0; T[i] = 0.0; rc[i] = w->r_edge[i] * PPD_LINE_AU_CM; dr[i] = 0; R0s[i] = 0; continue; }
            rc[i] = sqrt(lo * hi);
            R0 = g * rc[i];
            R0s[i] = R0;
            dr[i] = (hi - lo) * PPD_LINE_AU_CM;
            rc[i] *= PPD_LINE_AU_CM;
            nH[i] = src->n_ref * pow(R0, -1.5) * rho_h;
            if (src->thermal) {
                /* launch T: the wind's own (mode SS) T_ref (0.1 au/R0); Lagrangian
                   D ln rho/Dt = v_p d ln rho/ds / R0 with v_p = V_K0 vp_hat */
                Tl[i] = src->T_ref * 0.1 / R0;
                ad[i] = PPD_LINE_VK_AU_KMS * 1e5 * sqrt(src->M_star / R0) * vp_h * dlr / (R0 * PPD_LINE_AU_CM);
                T[i] = 0.0;
                any = 1;
                continue;
            }
            Tc = src->T_ref * pow(0.1 / R0, src->T_slope);
            if (Tc > src->T_max) Tc = src->T_max;
            if (Tc < src->T_floor) Tc = src->T_floor;
            if (Tc < 1.0) Tc = 1.0;
            T[i] = Tc;
            any = 1;
        }
        if (!any) continue;
        nwr++;
        if (src->thermal) {
            int k;
            res->n_teval += ppd__line_march_th(w, src, nr, rc, dr, nH, Tl, ad, T, x, ne, fo, Nph);
            for (k = 0; k < nr; k++) res->n_tcell += nH[k] > 0;
        }
        else ppd__line_march(w, src, nr, rc, dr, nH, T, x, ne, fo, Nph);
        if (Nph[0] > 0) esc += Nph[nr] / Nph[0];
        for (i = 0; i < nr; i++) {
            double qe[PPD__NPAIR], qh[PPD__NPAIR], bz[5], pop[5], nO0, V, L1, L2, vk, vp, vph;
            ppd_line_cell *cell;
            int p;
            if (!(nH[i] > 0) || T[i] < 400.0) continue;
            ppd__line_tab_eval(w->tab, T[i], rates);
            for (p = 0; p < PPD__NPAIR; p++) { qe[p] = rates[PPD__R_QE + p]; qh[p] = rates[PPD__R_QH + p]; }
            {
                double it = PPD__C2 / T[i];
                bz[0] = 1.0; bz[1] = exp(-it * ppd__oi_E[1]); bz[2] = exp(-it * ppd__oi_E[2]);
                bz[3] = exp(-it * ppd__oi_E[3]); bz[4] = exp(-it * ppd__oi_E[4]);
            }
            ppd__oi_solve(qe, qh, bz, ne[i], nH[i] * (1.0 - x[i]), pop);
            nO0 = d->o_abund * nH[i] * fo[i];
            V = 2.0 * PPD__PI * wj * rc[i] * rc[i] * dr[i];
            L1 = nO0 * pop[3] * ppd__oi_Apair[3] * e41 * V / PPD_LINE_LSUN;
            L2 = nO0 * pop[4] * ppd__oi_Apair[9] * e54 * V / PPD_LINE_LSUN;
            if (!isfinite(L1) || !isfinite(L2))
                return ppd_err_set(err, PPD_ERR_NOT_FINITE, "line_emit: ray %d cell %d: L = %g (nH %g T %g x %g ne %g)",
                                   j, i, L1, nH[i], T[i], x[i], ne[i]);
            L63 += L1; L55 += L2;
            L636 += nO0 * pop[3] * ppd__oi_Apair[4] * e42 * V / PPD_LINE_LSUN;
            sne += L1 * ne[i]; sT += L1 * T[i]; sr += L1 * rc[i] / PPD_LINE_AU_CM;
            if (!(L1 > 0)) continue;
            vk = PPD_LINE_VK_AU_KMS * sqrt(src->M_star / R0s[i]);
            vp = vk * vp_h; vph = vk * vphi_h;
            cell = &w->cells[w->n_cells++];
            cell->L = L1; cell->v_R = vp * ct; cell->v_z = vp * st; cell->v_phi = vph; cell->T = T[i];
        }
    }
    res->L6300 = L63; res->L5577 = L55; res->L6363 = L636;
    if (L63 > 0) { res->lum_ne = sne / L63; res->lum_T = sT / L63; res->lum_r = sr / L63; }
    res->n_cells = w->n_cells;
    res->euv_escaped = nwr ? esc / nwr : 1.0;
    return PPD_OK;
}

/* ---- profile synthesis ---- */
/* ramp contribution of c*max(e - p, 0) to the bin-mass difference array D */
static void ppd__line_ramp(double *D, int n, double v0, double h, double p, double c) {
    double u = (p - v0) / h, f;
    int k;
    if (u <= 0) { D[0] += c * h; return; }
    if (u >= n) return;
    k = (int)u;
    f = (u - k) * h;
    D[k] += c * (h - f);
    D[k + 1] += c * f;
}
/* a point mass at v, shared between the two bins whose centres bracket v
   (cloud-in-cell: keeps the first moment and the symmetry of the grid) */
static void ppd__line_delta(double *D, int n, double v0, double h, double v, double m) {
    double u = (v - v0) / h - 0.5, f;
    int k;
    if (!(u >= -0.5) || u >= n - 0.5) return;
    if (u < 0) { D[0] += m; D[1] -= m; return; }
    if (u >= n - 1) { D[n - 1] += m; D[n] -= m; return; }
    k = (int)u;
    f = u - k;
    D[k] += m * (1.0 - f); D[k + 1] -= m * (1.0 - f);
    D[k + 1] += m * f; D[k + 2] -= m * f;
}
/* bin-integrated Gaussian kernel of sigma/h, half-width K, unit sum; returns K */
static int ppd__line_kernel(double sig_h, double *kern, int kmax) {
    int K = (int)ceil(6.0 * sig_h), j;
    double s = 0.0, a = 1.0 / (sqrt(2.0) * sig_h);
    if (K > kmax) K = kmax;
    if (K < 1) K = 1;
    for (j = -K; j <= K; j++) { kern[j + K] = 0.5 * (erf((j + 0.5) * a) - erf((j - 0.5) * a)); s += kern[j + K]; }
    for (j = 0; j <= 2 * K; j++) kern[j] /= s;
    return K;
}
/* out[lo-K .. hi+K] += (in * kern)[.] over the support [lo, hi] of in */
static void ppd__line_conv_add(const double *in, int n, int lo, int hi, const double *kern, int K, double *out) {
    int k, j;
    for (k = lo; k <= hi; k++) {
        double v = in[k];
        int j0 = k - K < 0 ? K - k : 0, j1 = k + K > n - 1 ? K + (n - 1 - k) : 2 * K;
        if (v == 0.0) continue;
        for (j = j0; j <= j1; j++) out[k - K + j] += v * kern[j];
    }
}

PPD_API ppd_status ppd_line_profile(ppd_line_work *w, const ppd_line_cell *cells, int n, double inc_deg,
                                    double *prof, double *lost, ppd_err *err) {
    const ppd_line_desc *d;
    double ci, si, total = 0.0, cphi[257], h, v0, dv, got = 0.0;
    int nt, ni, stride, i, c, k, kmax, nphi, nb_int;
    int lo[257], hi[257];
    if (!w || !w->hist || (!cells && n > 0) || n < 0 || !prof)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_profile: NULL argument or n = %d", n);
    if (!(inc_deg >= 0 && inc_deg <= 180)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_profile: inc = %g deg, want 0..180", inc_deg);
    d = &w->d;
    nt = d->n_tclass; ni = w->n_int; stride = ni + 2; h = w->h_int; v0 = w->v0_int;
    dv = 2.0 * d->v_max / d->n_bins;
    nphi = d->n_phi;
    ci = cos(inc_deg * PPD__PI / 180.0); si = sin(inc_deg * PPD__PI / 180.0);
    if (inc_deg == 90.0) ci = 0.0;
    for (k = 0; k <= nphi; k++) cphi[k] = cos(PPD__PI * k / nphi);
    cphi[0] = 1.0; cphi[nphi] = -1.0;
    memset(w->hist, 0, sizeof(double) * (size_t)(nt + 1) * (size_t)stride);
    for (c = 0; c <= nt; c++) { lo[c] = ni; hi[c] = -1; }
    for (i = 0; i < n; i++) {
        const ppd_line_cell *q = &cells[i];
        double L = q->L, vc, A, *D;
        int klo, khi;
        if (!isfinite(L) || !isfinite(q->v_R) || !isfinite(q->v_phi) || !isfinite(q->v_z) || !isfinite(q->T))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "line_profile: cell %d not finite (L %g v_R %g v_phi %g v_z %g T %g)",
                               i, L, q->v_R, q->v_phi, q->v_z, q->T);
        if (!(L > 0)) continue;
        total += L;
        c = ppd__line_class(w, q->T);
        D = w->hist + (size_t)c * stride;
        vc = -q->v_z * ci;
        A = sqrt(q->v_R * q->v_R + q->v_phi * q->v_phi) * si;
        klo = (int)floor((vc - A - v0) / h) - 1; khi = (int)floor((vc + A - v0) / h) + 1;
        if (klo < 0) klo = 0;
        if (khi > ni - 1) khi = ni - 1;
        if (klo < lo[c]) lo[c] = klo;
        if (khi > hi[c]) hi[c] = khi;
        if (A < 1e-6 * h) { ppd__line_delta(D, ni, v0, h, vc, L); continue; }
        if (d->exact_azimuth) {
            int kk;
            double cprev = 0.0;
            for (kk = klo; kk <= khi + 1 && kk <= ni; kk++) {
                double e = v0 + kk * h, z = (e - vc) / A, cdf;
                cdf = z <= -1 ? 0.0 : (z >= 1 ? 1.0 : 0.5 + asin(z) / PPD__PI);
                if (kk > klo) { D[kk - 1] += L * (cdf - cprev); D[kk] -= L * (cdf - cprev); }
                else if (cdf > 0) { /* mass left of the first edge considered: only if klo == 0, lost */ }
                cprev = cdf;
            }
            continue;
        }
        {
            double m = L / nphi;
            for (k = 0; k < nphi; k++) {
                double vb = vc + A * cphi[k], va = vc + A * cphi[k + 1], wd = vb - va;
                if (wd < 1e-6 * h) { ppd__line_delta(D, ni, v0, h, 0.5 * (va + vb), m); continue; }
                ppd__line_ramp(D, ni, v0, h, va, m / wd);
                ppd__line_ramp(D, ni, v0, h, vb, -m / wd);
            }
        }
    }
    memset(w->acc, 0, sizeof(double) * (size_t)ni);
    kmax = (int)ceil(6.0 * (sqrt(PPD__SIGTH(PPD__TCL_HI) * PPD__SIGTH(PPD__TCL_HI) + d->sigma_inst * d->sigma_inst)) / h) + 1;
    for (c = 0; c <= nt; c++) {
        double *D = w->hist + (size_t)c * stride, s = 0.0, sig;
        if (hi[c] < lo[c]) continue;
        for (k = 0; k < ni; k++) { s += D[k]; D[k] = s; }   /* differences -> bin masses */
        sig = c < nt ? PPD__SIGTH(ppd__line_class_T(w, c)) / h : 0.0;
        if (sig < 0.05) { for (k = lo[c]; k <= hi[c]; k++) w->acc[k] += D[k]; }
        else {
            int K = ppd__line_kernel(sig, w->kern, kmax);
            ppd__line_conv_add(D, ni, lo[c], hi[c], w->kern, K, w->acc);
        }
    }
    if (!d->no_instrument) {
        int K = ppd__line_kernel(d->sigma_inst / h, w->kern, kmax);
        memset(w->tmp, 0, sizeof(double) * (size_t)ni);
        ppd__line_conv_add(w->acc, ni, 0, ni - 1, w->kern, K, w->tmp);
        memcpy(w->acc, w->tmp, sizeof(double) * (size_t)ni);
    }
    /* cut the output bins: internal bins pad .. pad + nb_int - 1 */
    nb_int = d->n_bins / w->m_sub;
    {
        int m = w->m_sub, j, q;
        double scale = total > 0 ? 1.0 / (total * dv) : 0.0;
        for (j = 0; j < nb_int; j++) {
            int jj = w->pad + j;
            double Mj = w->acc[jj];
            if (m == 1) { prof[j] = Mj; continue; }
            {
                double dl = w->acc[jj - 1] / h, dc = Mj / h, dr = w->acc[jj + 1] / h, s0, s1;
                s0 = (dl > 0 && dc > 0) ? 2.0 * dl * dc / (dl + dc) : 0.0;
                s1 = (dc > 0 && dr > 0) ? 2.0 * dc * dr / (dc + dr) : 0.0;
                for (q = 0; q < m; q++)
                    prof[j * m + q] = Mj * w->herm[3 * q] + h * (s0 * w->herm[3 * q + 1] + s1 * w->herm[3 * q + 2]);
            }
        }
        for (k = 0; k < d->n_bins; k++) {
            double p = prof[k];
            got += p;
            prof[k] = p > 0 ? p * scale : 0.0;
        }
    }
    if (lost) *lost = total > 0 ? 1.0 - got / total : 0.0;
    return PPD_OK;
}

/* =========================================================================
   >>model (implementation)
   ========================================================================= */
#if defined(_OPENMP)
#include <omp.h>
#define PPD__THREAD_ID() omp_get_thread_num()
#else
#define PPD__THREAD_ID() 0
#endif

#define PPD__MU_DEFAULT 1.27
/* c_s [km/s] at T [K] for mu = 1.27 (the prior's conversion) */
static double ppd__cs_of_T(double T) { return sqrt(PPD_LINE_KB * T / (PPD__MU_DEFAULT * PPD_LINE_MH)) * 1e-5; }

static const ppd_param_info ppd__params[PPD_NPARAM] = {
    { "v_A",     "V_K0",  "log10",  -1.5228787452803376, 0.0 },
    { "c_s",     "km/s",  "linear", 5.699076200464778, 8.059710855695016 },   /* c_s(5000 K), c_s(1e4 K), mu = 1.27 */
    { "theta_B", "deg",   "linear", 20.0,                 70.0 },
    { "R_in",    "au",    "log10",  -1.3979400086720377,  0.47712125471966244 },
    { "L_stell", "L_sun", "log10",  -1.0,                 1.0 },
    { "L_FUV",   "erg/s", "log10",  29.0,                 33.0 },
    { "L_EUV",   "s^-1",  "log10",  39.0,                 43.0 },
    { "L_Xray",  "erg/s", "log10",  28.0,                 32.0 },
    { "inc",     "deg",   "linear", 0.0,                  90.0 } };
static const int ppd__param_log[PPD_NPARAM] = { 1, 0, 0, 1, 1, 1, 1, 1, 0 };
/* The prior, one row per parameter (paper sec. 2): the kind of each
   marginal and its shape constants; the support is ppd__params[i].lo/hi.
   ppd_prior_sample and ppd_prior_log_prob both read only these two tables.
     UNIFORM    uniform on [lo, hi]
     UNIFORM_T  c_s with T = mu m_H c_s^2 / k_B uniform on [a, b] K
     TRUNCNORM  normal (a = mean, b = sd) truncated to [lo, hi]
     MIXTURE    w N(a, b^2) + (1 - w) U[c, d], truncated to [lo, hi]
                (R_in: primordial disks near 0.06 au, cavities 0.5-3 au) */
enum { PPD__PRIOR_UNIFORM, PPD__PRIOR_UNIFORM_T, PPD__PRIOR_TRUNCNORM, PPD__PRIOR_MIXTURE };
typedef struct ppd__prior_row { int kind; double a, b, w, c, d; } ppd__prior_row;
static const ppd__prior_row ppd__prior[PPD_NPARAM] = {
    { PPD__PRIOR_UNIFORM,   0, 0, 0, 0, 0 },
    { PPD__PRIOR_UNIFORM_T, 5000.0, 10000.0, 0, 0, 0 },
    { PPD__PRIOR_UNIFORM,   0, 0, 0, 0, 0 },
    { PPD__PRIOR_MIXTURE,   -1.2218487496163564 /* log10 0.06 */, 0.15, 0.7,
                            -0.3010299956639812 /* log10 0.5 */, 0.47712125471966244 /* log10 3 */ },
    { PPD__PRIOR_TRUNCNORM, 0.0, 0.3, 0, 0, 0 },
    { PPD__PRIOR_TRUNCNORM, 31.5, 0.5, 0, 0, 0 },
    { PPD__PRIOR_TRUNCNORM, 41.5, 0.5, 0, 0, 0 },
    { PPD__PRIOR_TRUNCNORM, 30.3, 0.5, 0, 0, 0 },
    { PPD__PRIOR_UNIFORM,   0, 0, 0, 0, 0 } };

PPD_API const ppd_param_info *ppd_param(int i) {
    return (i >= 0 && i < PPD_NPARAM) ? &ppd__params[i] : NULL;
}
PPD_API void ppd_param_physical(const double *theta, double *phys) {
    int i;
    for (i = 0; i < PPD_NPARAM; i++) phys[i] = ppd__param_log[i] ? pow(10.0, theta[i]) : theta[i];
}


static double ppd__Phi(double z) { return 0.5 * erfc(-z / sqrt(2.0)); }

/* One draw of parameter i (rejection for the truncated kinds). */
static double ppd__prior_draw(int i, ppd_rng *rng) {
    const ppd_param_info *p = &ppd__params[i];
    const ppd__prior_row *q = &ppd__prior[i];
    double v;
    switch (q->kind) {
    case PPD__PRIOR_UNIFORM_T:
        v = ppd__cs_of_T(q->a + (q->b - q->a) * ppd_rng_uniform(rng));
        return v < p->lo ? p->lo : (v > p->hi ? p->hi : v);
    case PPD__PRIOR_TRUNCNORM:
        for (;;) { v = q->a + q->b * ppd_rng_normal(rng); if (v >= p->lo && v <= p->hi) return v; }
    case PPD__PRIOR_MIXTURE:
        for (;;) {
            if (ppd_rng_uniform(rng) < q->w) v = q->a + q->b * ppd_rng_normal(rng);
            else v = q->c + (q->d - q->c) * ppd_rng_uniform(rng);
            if (v >= p->lo && v <= p->hi) return v;
        }
    default:
        return p->lo + (p->hi - p->lo) * ppd_rng_uniform(rng);
    }
}

/* log density of parameter i at v (inside its support). */
static double ppd__prior_logpdf(int i, double v) {
    const ppd_param_info *p = &ppd__params[i];
    const ppd__prior_row *q = &ppd__prior[i];
    switch (q->kind) {
    case PPD__PRIOR_UNIFORM_T: {   /* p(c) = dT/dc / (b - a) with T = K c^2 */
        double K = PPD__MU_DEFAULT * PPD_LINE_MH * 1e10 / PPD_LINE_KB;
        return log(2.0 * K * v / (q->b - q->a)); }
    case PPD__PRIOR_TRUNCNORM: {
        double z = (v - q->a) / q->b, Z = ppd__Phi((p->hi - q->a) / q->b) - ppd__Phi((p->lo - q->a) / q->b);
        return -0.5 * z * z - log(q->b * sqrt(2.0 * PPD__PI)) - log(Z); }
    case PPD__PRIOR_MIXTURE: {
        double z = (v - q->a) / q->b, pa, pb, Z;
        pa = exp(-0.5 * z * z) / (q->b * sqrt(2.0 * PPD__PI));
        pb = (v >= q->c) ? 1.0 / (q->d - q->c) : 0.0;
        Z = q->w * (ppd__Phi((p->hi - q->a) / q->b) - ppd__Phi((p->lo - q->a) / q->b)) + (1.0 - q->w);
        return log((q->w * pa + (1.0 - q->w) * pb) / Z); }
    default:
        return -log(p->hi - p->lo);
    }
}

PPD_API ppd_status ppd_prior_sample(ppd_rng *rng, double *theta) {
    int i;
    if (!rng || !theta) return PPD_ERR_INVALID_ARG;
    for (i = 0; i < PPD_NPARAM; i++) theta[i] = ppd__prior_draw(i, rng);
    return PPD_OK;
}

PPD_API ppd_status ppd_prior_fn_default(void *user, ppd_rng *rng, double *theta, int d) {
    (void)user;
    if (d != PPD_NPARAM) return PPD_ERR_SHAPE;
    return ppd_prior_sample(rng, theta);
}

PPD_API ppd_status ppd_prior_log_prob(const double *theta, double *lp, ppd_err *err) {
    const ppd_param_info *p = ppd__params;
    double s = 0.0;
    int i;
    if (!theta || !lp) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior_log_prob: NULL argument");
    *lp = -HUGE_VAL;
    for (i = 0; i < PPD_NPARAM; i++) {
        if (isnan(theta[i])) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior_log_prob: theta[%d] (%s) is NaN", i, p[i].name);
        if (!(theta[i] >= p[i].lo && theta[i] <= p[i].hi))
            return ppd_err_set(err, PPD_ERR_OUT_OF_PRIOR, "prior: theta[%d] (%s) = %g outside [%g, %g]", i, p[i].name,
                               theta[i], p[i].lo, p[i].hi);
    }
    for (i = 0; i < PPD_NPARAM; i++) s += ppd__prior_logpdf(i, theta[i]);
    *lp = s;
    return PPD_OK;
}

/* ---- model ---- */
PPD_API ppd_status ppd_model_desc_defaults(ppd_model_desc *d, ppd_err *err) {
    if (!d) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model: desc is NULL");
    if (d->line.n_rays == 0) d->line.n_rays = d->line.paper_rays ? 121 : 48;
    if (d->line.n_r == 0) d->line.n_r = 96;
    PPD__TRY(ppd_line_desc_defaults(&d->line, err));
    if (d->z0 == 0) d->z0 = 0.15;
    if (d->q == 0) d->q = 0.5;
    if (d->M_star == 0) d->M_star = 1.0;
    if (d->mu == 0) d->mu = PPD__MU_DEFAULT;
    if (d->temp_law == PPD_TEMP_DEFAULT) d->temp_law = PPD_MODEL_TEMP_LAW;
    if ((int)d->temp_law < 1 || (int)d->temp_law > 2)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model: temp_law = %d, want 0..2", (int)d->temp_law);
    if (d->n_ref == 0) d->n_ref = d->temp_law == PPD_TEMP_BALANCE ? PPD_MODEL_NREF_BALANCE : PPD_MODEL_NREF;
    if (d->T_max == 0) d->T_max = PPD_MODEL_TMAX;
    if (d->T_slope == 0) d->T_slope = PPD_MODEL_TSLOPE;
    if (d->T_floor == 0) d->T_floor = PPD_MODEL_TFLOOR;
    if (d->lambda_max == 0) d->lambda_max = 1e3;
    if (d->min_L6300 == 0) d->min_L6300 = 1e-10;
    if ((int)d->norm < 0 || (int)d->norm > (int)PPD_NORM_AREA)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model: norm = %d, want 0..2", (int)d->norm);
    if (!(d->z0 > 0) || !(d->q > 0 && d->q <= 1) || !(d->M_star > 0) || !(d->mu > 0) || !(d->n_ref > 0) ||
        !(d->T_max > 0) || !(d->T_floor > 0) || !(d->lambda_max > 1) || d->wind_n_table < 0)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "model: z0 %g q %g M_star %g mu %g n_ref %g T_max %g T_floor %g lambda_max %g n_table %d out of range",
                           d->z0, d->q, d->M_star, d->mu, d->n_ref, d->T_max, d->T_floor, d->lambda_max, d->wind_n_table);
    return PPD_OK;
}

PPD_API ppd_status ppd_model_init(ppd_model *m, const ppd_model_desc *desc, ppd_err *err) {
    if (!m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_init: model is NULL");
    memset(m, 0, sizeof *m);
    if (desc) m->d = *desc;
    return ppd_model_desc_defaults(&m->d, err);
}
PPD_API int ppd_model_nx(const ppd_model *m) { return m->d.line.n_bins; }
PPD_API double ppd_model_vbin(const ppd_model *m, int k) { return ppd_line_vbin(&m->d.line, k); }

/* bump arena for the wind's arrays: 16-byte header holding the size */
static void *ppd__arena_alloc(size_t sz, void *user) {
    ppd_sim_work *w = (ppd_sim_work *)user;
    size_t need = ((sz + 15) / 16) * 16 + 16;
    unsigned char *p;
    if (w->arena && w->arena_used + need <= w->arena_cap) {
        p = w->arena + w->arena_used;
        w->arena_used += need;
    } else {
        p = (unsigned char *)ppd_malloc(&w->line.allocator, need);
        if (!p) return NULL;
        w->arena_fallbacks++;
    }
    memcpy(p, &sz, sizeof sz);
    return p + 16;
}
static void ppd__arena_free(void *ptr, void *user) {
    ppd_sim_work *w = (ppd_sim_work *)user;
    unsigned char *p = (unsigned char *)ptr;
    if (!p) return;
    if (w->arena && p >= w->arena && p < w->arena + w->arena_cap) return;
    ppd_free(&w->line.allocator, p - 16);
}
static void *ppd__arena_realloc(void *ptr, size_t sz, void *user) {
    void *q;
    size_t old;
    if (!ptr) return ppd__arena_alloc(sz, user);
    memcpy(&old, (unsigned char *)ptr - 16, sizeof old);
    q = ppd__arena_alloc(sz, user);
    if (!q) return NULL;
    memcpy(q, ptr, old < sz ? old : sz);
    ppd__arena_free(ptr, user);
    return q;
}

PPD_API void ppd_sim_work_destroy(ppd_sim_work *w) {
    if (!w) return;
    ppd_free(&w->line.allocator, w->prof);
    ppd_free(&w->line.allocator, w->arena);
    ppd_line_work_destroy(&w->line);
    memset(w, 0, sizeof *w);
}
PPD_API void ppd_sim_work_bind(ppd_sim_work *w, const ppd_model *m) { w->model = m; }

PPD_API ppd_status ppd_sim_work_create(ppd_sim_work *w, const ppd_model *m, ppd_err *err) {
    ppd_allocator al;
    if (!w || !m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sim_work_create: NULL argument");
    memset(w, 0, sizeof *w);
    PPD__TRY(ppd_line_work_create(&w->line, &m->d.line, err));
    al = w->line.allocator;
    w->prof = (double *)ppd_malloc(&al, sizeof(double) * (size_t)m->d.line.n_bins);
    w->arena_cap = (size_t)1 << 20;
    w->arena = (unsigned char *)ppd_malloc(&al, w->arena_cap);
    if (!w->prof || !w->arena) {
        ppd_sim_work_destroy(w);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sim_work_create: %d bins + 1 MiB arena", m->d.line.n_bins);
    }
    w->arena_alloc.alloc_fn = ppd__arena_alloc;
    w->arena_alloc.realloc_fn = ppd__arena_realloc;
    w->arena_alloc.free_fn = ppd__arena_free;
    w->arena_alloc.user = w;
    w->model = m;
    return PPD_OK;
}

PPD_API ppd_status ppd_simulate(const ppd_model *m, const double *theta, float *x, ppd_sim_work *w,
                                ppd_sim_info *info, ppd_err *err) {
    const ppd_model_desc *md;
    double phys[PPD_NPARAM], vk01, lost = 0.0, Lc, dv;
    ppd_wind_desc wd;
    ppd_wind_sol sol;
    ppd_line_field f;
    ppd_line_src src;
    ppd_line_result res;
    ppd_status st;
    int i, nb;
    if (!m || !theta || !x || !w || !w->prof) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "simulate: NULL argument");
    md = &m->d;
    {
        const ppd_line_desc *a = &w->line.d, *b = &md->line;
        if (a->n_bins != b->n_bins || a->n_rays != b->n_rays || a->n_r != b->n_r || a->v_max != b->v_max ||
            a->paper_rays != b->paper_rays || a->sigma_inst != b->sigma_inst || a->no_instrument != b->no_instrument ||
            a->n_tclass != b->n_tclass || a->n_phi != b->n_phi || a->r_min_au != b->r_min_au || a->r_max_au != b->r_max_au)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "simulate: workspace was made for another model (n_bins %d vs %d)",
                               a->n_bins, b->n_bins);
    }
    for (i = 0; i < PPD_NPARAM; i++) {
        const ppd_param_info *p = &ppd__params[i];
        if (!(theta[i] >= p->lo && theta[i] <= p->hi))
            return ppd_err_set(err, isnan(theta[i]) ? PPD_ERR_INVALID_ARG : PPD_ERR_OUT_OF_PRIOR,
                               "simulate: theta[%d] (%s) = %g outside [%g, %g]", i, p->name, theta[i], p->lo, p->hi);
    }
    ppd_param_physical(theta, phys);
    vk01 = PPD_LINE_VK_AU_KMS * sqrt(md->M_star / 0.1);
    memset(&wd, 0, sizeof wd);
    wd.theta_deg = phys[2];
    wd.z0 = md->z0;
    wd.q = md->q;
    wd.va0 = phys[0];
    wd.cs = phys[1] / vk01;
    wd.lambda_max = md->lambda_max;
    wd.n_table = md->wind_n_table;
    wd.allocator = w->arena_alloc;
    w->arena_used = 0;
    st = ppd_wind_solve(&wd, &sol, err);
    if (st != PPD_OK) return st;
    f.n = sol.n; f.s = sol.s; f.rho = sol.rho; f.vp = sol.vp; f.vphi = sol.vphi;
    f.theta_deg = phys[2]; f.z0 = md->z0;
    memset(&src, 0, sizeof src);
    src.R_in_au = phys[3];
    src.M_star = md->M_star;
    src.n_ref = md->n_ref;
    src.T_ref = md->mu * PPD_LINE_MH * (phys[1] * 1e5) * (phys[1] * 1e5) / PPD_LINE_KB;
    src.T_slope = md->T_slope;
    src.T_max = md->T_max;
    /* the floor scales with T_ref (so with c_s^2): c_s is the temperature of
       the line-emitting region [P], cavity disks included (see >>model) */
    src.T_floor = md->T_floor * src.T_ref / PPD_MODEL_TFLOOR_TREF;
    src.L_stell = phys[4];
    src.L_FUV = phys[5];
    src.Phi_EUV = phys[6];
    src.L_X = phys[7];
    src.thermal = md->temp_law == PPD_TEMP_BALANCE;
    st = ppd_line_emit(&w->line, &f, &src, &res, err);
    if (info) {
        /* launch mass flux through the base cone z = z0 R of parallel lines,
           rho0 = 1.4 m_H n_ref (R0/au)^-3/2, v_p0 = V_K0 vp_hat(0): per unit
           ln R0 constant, so Mdot = 2 (hemispheres) 2 pi 1.4 m_H n_ref au^2
           V_K(1 au) vp_hat(0) rho_hat(0) (sin t' - z0 cos t') ln(R_out/R_in) */
        double tb = phys[2] * PPD__PI / 180.0, gs = 1.0;
        double fl = 4.0 * PPD__PI * 1.4 * PPD_LINE_MH * md->n_ref * PPD_LINE_AU_CM * PPD_LINE_AU_CM *
                    PPD_LINE_VK_AU_KMS * 1e5 * sqrt(md->M_star) * sol.vp[0] * sol.rho[0] * (sin(tb) - md->z0 * cos(tb));
        double lr = md->line.R_out_au > phys[3] ? log(md->line.R_out_au / phys[3]) : 0.0;
        info->mdot = fl * lr * 3.15576e7 / 1.98841e33 * gs;
        info->lambda = sol.lambda; info->k = sol.k;
    }
    ppd_wind_sol_free(&sol);
    if (st != PPD_OK) return st;
    if (!(res.L6300 >= md->min_L6300))
        return ppd_err_set(err, PPD_ERR_NO_SOLUTION, "simulate: no [O I] emission (L6300 = %g L_sun < %g)", res.L6300,
                           md->min_L6300);
    PPD__TRY(ppd_line_profile(&w->line, w->line.cells, w->line.n_cells, phys[8], w->prof, &lost, err));
    nb = md->line.n_bins;
    dv = 2.0 * md->line.v_max / nb;
    Lc = ppd_line_continuum(phys[4], md->line.T_eff_star);
    for (i = 0; i < nb; i++) {
        double p = w->prof[i], v;
        if (md->norm == PPD_NORM_CONTINUUM) v = 1.0 + res.L6300 * p / Lc;
        else if (md->norm == PPD_NORM_LUMINOSITY) v = res.L6300 * p;
        else v = p;
        if (!isfinite(v)) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "simulate: x[%d] = %g", i, v);
        w->prof[i] = v;
    }
    for (i = 0; i < nb; i++) x[i] = (float)w->prof[i];
    if (info) {
        info->L6300 = res.L6300; info->L5577 = res.L5577; info->L6363 = res.L6363;
        info->EW = res.L6300 / Lc * PPD_LINE_LAMBDA_6300 / PPD_LINE_CLIGHT_KMS;
        info->lost = lost;
        info->lum_ne = res.lum_ne; info->lum_T = res.lum_T; info->lum_r = res.lum_r;
        info->n_tcell = res.n_tcell; info->n_teval = res.n_teval;
    }
    (void)dv;
    return PPD_OK;
}

PPD_API ppd_status ppd_model_simulator(void *user, const double *theta, int d, float *x, int l, ppd_rng *rng,
                                       ppd_err *err) {
    ppd_sim_work *w = (ppd_sim_work *)user;
    (void)rng;
    if (!w || !w->model) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_simulator: work not bound to a model");
    if (d != PPD_NPARAM || l != w->model->d.line.n_bins)
        return ppd_err_set(err, PPD_ERR_SHAPE, "model_simulator: d = %d, l = %d, model wants 9, %d", d, l,
                           w->model->d.line.n_bins);
    return ppd_simulate(w->model, theta, x, w, NULL, err);
}

PPD_API ppd_status ppd_spec_stats_compute(const ppd_model *m, const float *x, ppd_spec_stats *st, ppd_err *err) {
    int nb, k, kp = 0, kl, kr, ncand = 0, i;
    double base, peak = 0.0, s0 = 0.0, s1 = 0.0, vl, vr, dv;
    int cand[64];
    if (!m || !x || !st) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_stats: NULL argument");
    memset(st, 0, sizeof *st);
    nb = m->d.line.n_bins;
    dv = 2.0 * m->d.line.v_max / nb;
    base = m->d.norm == PPD_NORM_CONTINUUM ? 1.0 : 0.0;
    for (k = 0; k < nb; k++) {
        double y = (double)x[k] - base, v = ppd_line_vbin(&m->d.line, k);
        s0 += y; s1 += y * v;
        if (y > peak) { peak = y; kp = k; }
    }
    if (!(peak > 0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_stats: no line above the continuum");
    st->centroid = s1 / s0;
    st->v_peak = ppd_line_vbin(&m->d.line, kp);
    for (kl = 0; kl < nb && (double)x[kl] - base < 0.5 * peak; kl++) {}
    for (kr = nb - 1; kr >= 0 && (double)x[kr] - base < 0.5 * peak; kr--) {}
    vl = ppd_line_vbin(&m->d.line, kl);
    vr = ppd_line_vbin(&m->d.line, kr);
    if (kl > 0) { double a = (double)x[kl - 1] - base, b = (double)x[kl] - base; vl -= dv * (b - 0.5 * peak) / (b - a); }
    if (kr < nb - 1) { double a = (double)x[kr + 1] - base, b = (double)x[kr] - base; vr += dv * (b - 0.5 * peak) / (b - a); }
    st->fwhm = vr - vl;
    /* significant local maxima, merged unless separated by a real dip */
    for (k = 1; k < nb - 1 && ncand < 64; k++) {
        double y = (double)x[k] - base;
        if (y >= 0.2 * peak && y >= (double)x[k - 1] - base && y > (double)x[k + 1] - base) {
            if (ncand > 0) {
                int a = cand[ncand - 1], j;
                double lo = 1e300, ya = (double)x[a] - base;
                for (j = a; j <= k; j++) if ((double)x[j] - base < lo) lo = (double)x[j] - base;
                if (lo >= 0.9 * PPD__MIN(ya, y)) { if (y > ya) cand[ncand - 1] = k; continue; }
            }
            cand[ncand++] = k;
        }
    }
    st->n_peaks = ncand;
    st->double_peaked = ncand >= 2;
    (void)i;
    return PPD_OK;
}

/* ---- batch driver ---- */
typedef struct ppd__batch_fail { long row; ppd_status status; char msg[256]; } ppd__batch_fail;
PPD_API ppd_status ppd_simulate_batch(const ppd_batch_desc *bd, float *theta_out, float *x_out,
                                      ppd_batch_info *info, ppd_err *err) {
    long n, done = 0;
    int nt, d, l, maxr, fail_flag = 0;
    long fail_row = -1;
    ppd__batch_fail *fails;
    long *counts;   /* per thread: PPD_STATUS_COUNT + 2 */
    ppd_prior_fn prior;
    ppd_status fail_status = PPD_OK;
    char fail_msg[256];
    int t, s;
    if (!bd || !bd->sim || !theta_out || !x_out) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "simulate_batch: NULL argument");
    n = bd->i1 - bd->i0;
    d = bd->d; l = bd->l;
    if (n < 0 || bd->i0 < 0 || d < 1 || l < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "simulate_batch: rows [%ld, %ld), d = %d, l = %d", bd->i0, bd->i1, d, l);
    nt = bd->n_threads > 0 ? bd->n_threads : 1;
    prior = bd->prior ? bd->prior : ppd_prior_fn_default;
    if (!bd->prior && d != PPD_NPARAM) return ppd_err_set(err, PPD_ERR_SHAPE, "simulate_batch: default prior needs d = 9, got %d", d);
    maxr = bd->max_redraws > 0 ? bd->max_redraws : 10000;
    counts = (long *)ppd_calloc(NULL, (size_t)nt * (PPD_STATUS_COUNT + 2), sizeof(long));
    fails = (ppd__batch_fail *)ppd_calloc(NULL, (size_t)nt, sizeof *fails);
    if (!counts || !fails) { ppd_free(NULL, counts); ppd_free(NULL, fails); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "simulate_batch: counters"); }
    for (t = 0; t < nt; t++) fails[t].row = -1;
    fail_msg[0] = 0;
    PPD__OMP(omp parallel num_threads(nt))
    {
        int tid = PPD__THREAD_ID();
        void *u = bd->user_per_thread ? bd->user_per_thread[tid] : bd->user;
        long *cnt = counts + (size_t)tid * (PPD_STATUS_COUNT + 2);
        double *th = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)d);
        long i;
        PPD__OMP(omp for schedule(dynamic, 4))
        for (i = 0; i < n; i++) {
            ppd_rng r;
            ppd_err e;
            float *xr = x_out + (size_t)i * (size_t)l, *tr = theta_out + (size_t)i * (size_t)d;
            int tries, ok = 0, k;
            long dn;
            if (!th) { cnt[PPD_ERR_OUT_OF_MEMORY]++; continue; }
            ppd_rng_seed(&r, bd->seed, (uint64_t)(bd->i0 + i));
            for (tries = 0; tries < maxr && !ok; tries++) {
                ppd_status ps = prior(bd->prior_user, &r, th, d), ss;
                ppd_err_clear(&e);
                if (ps != PPD_OK) { cnt[ps]++; continue; }
                ss = bd->sim(u, th, d, xr, l, &r, &e);
                if (ss != PPD_OK) { if ((int)ss > 0 && (int)ss < PPD_STATUS_COUNT) cnt[ss]++; continue; }
                for (k = 0; k < l; k++) if (!isfinite(xr[k])) break;
                if (k < l) { cnt[PPD_STATUS_COUNT]++; continue; }
                for (k = 0; k < d; k++) tr[k] = (float)th[k];
                ok = 1;
            }
            cnt[PPD_STATUS_COUNT + 1] += tries - 1;
            if (!ok) {
                for (k = 0; k < l; k++) xr[k] = 0.0f;
                for (k = 0; k < d; k++) tr[k] = 0.0f;
                if (fails[tid].row < 0 || bd->i0 + i < fails[tid].row) {   /* per thread: no locks */
                    fails[tid].row = bd->i0 + i; fails[tid].status = e.status;
                    memcpy(fails[tid].msg, e.msg, sizeof fails[tid].msg);
                }
            }
            PPD__OMP(omp atomic capture)
            dn = ++done;
            if (tid == 0 && (bd->logger.progress || bd->logger.fn) && (dn % 16 == 0 || dn == n))
                ppd_log_progress(&bd->logger, "simulate", dn, n, "rows");
        }
        ppd_free(NULL, th);
    }
    if (info) {
        memset(info, 0, sizeof *info);
        info->n_rows = n;
        for (t = 0; t < nt; t++) {
            long *cnt = counts + (size_t)t * (PPD_STATUS_COUNT + 2);
            for (s = 0; s < PPD_STATUS_COUNT; s++) info->by_status[s] += cnt[s];
            info->nonfinite += cnt[PPD_STATUS_COUNT];
            info->n_redraws += cnt[PPD_STATUS_COUNT + 1];
        }
    }
    for (t = 0; t < nt; t++)
        if (fails[t].row >= 0 && (!fail_flag || fails[t].row < fail_row)) {
            fail_flag = 1; fail_row = fails[t].row; fail_status = fails[t].status;
            memcpy(fail_msg, fails[t].msg, sizeof fail_msg);
        }
    ppd_free(NULL, counts);
    ppd_free(NULL, fails);
    if (done == n && (bd->logger.progress || bd->logger.fn)) ppd_log_progress(&bd->logger, "simulate", n, n, "rows");
    if (fail_flag)
        return ppd_err_set(err, PPD_ERR_NO_SOLUTION, "simulate_batch: row %ld failed %d draws (last: %s: %s)", fail_row, maxr,
                           ppd_status_str(fail_status), fail_msg);
    return PPD_OK;
}

/* The body of ppd_simulate_dataset and ppd_obs_simulate_dataset: n_threads
   private workspaces of ws_size bytes each, made by make(ws, src, err) and
   released by drop(ws), passed as bd's user_per_thread. */
typedef ppd_status (*ppd__ws_make_fn)(void *ws, const void *src, ppd_err *err);
typedef void (*ppd__ws_drop_fn)(void *ws);
static ppd_status ppd__simulate_per_thread(ppd_batch_desc *bd, int n_threads, size_t ws_size, ppd__ws_make_fn make,
                                           ppd__ws_drop_fn drop, const void *src, float *theta_out, float *x_out,
                                           ppd_batch_info *info, const ppd_logger *logger, const char *what, ppd_err *err) {
    int nt = n_threads > 0 ? n_threads : 1, t;
    unsigned char *ws;
    void **users;
    ppd_status st = PPD_OK;
    ws = (unsigned char *)ppd_calloc(NULL, (size_t)nt, ws_size);
    users = (void **)ppd_calloc(NULL, (size_t)nt, sizeof *users);
    if (!ws || !users) { ppd_free(NULL, ws); ppd_free(NULL, users); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "%s: %d workspaces", what, nt); }
    for (t = 0; t < nt && st == PPD_OK; t++) { users[t] = ws + (size_t)t * ws_size; st = make(users[t], src, err); }
    if (st == PPD_OK) {
        bd->user_per_thread = users;
        bd->n_threads = nt;
        if (logger) bd->logger = *logger;
        st = ppd_simulate_batch(bd, theta_out, x_out, info, err);
    }
    for (t = 0; t < nt; t++) drop(ws + (size_t)t * ws_size);   /* calloc'd: a workspace never made is zero */
    ppd_free(NULL, ws); ppd_free(NULL, users);
    return st;
}

/* The rows [i0, i1) of a dataset of sim: the batch fields every caller sets. */
static void ppd__batch_rows(ppd_batch_desc *bd, ppd_simulator_fn sim, int d, int l, uint64_t seed, long i0, long i1) {
    memset(bd, 0, sizeof *bd);
    bd->sim = sim; bd->d = d; bd->l = l;
    bd->seed = seed; bd->i0 = i0; bd->i1 = i1;
}

static ppd_status ppd__sim_ws_make(void *ws, const void *m, ppd_err *err) {
    return ppd_sim_work_create((ppd_sim_work *)ws, (const ppd_model *)m, err);
}
static void ppd__sim_ws_drop(void *ws) { ppd_sim_work_destroy((ppd_sim_work *)ws); }

PPD_API ppd_status ppd_simulate_dataset(const ppd_model *m, uint64_t seed, long i0, long i1, int n_threads,
                                        float *theta_out, float *x_out, ppd_batch_info *info,
                                        const ppd_logger *logger, ppd_err *err) {
    ppd_batch_desc bd;
    if (!m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "simulate_dataset: model is NULL");
    ppd__batch_rows(&bd, ppd_model_simulator, PPD_NPARAM, m->d.line.n_bins, seed, i0, i1);
    return ppd__simulate_per_thread(&bd, n_threads, sizeof(ppd_sim_work), ppd__sim_ws_make, ppd__sim_ws_drop, m,
                                    theta_out, x_out, info, logger, "simulate_dataset", err);
}

/* ---- meta.json ---- */
static void ppd__jput(char *buf, size_t cap, size_t *len, const char *fmt, ...) PPD__PRINTF(4, 5);
static void ppd__jput(char *buf, size_t cap, size_t *len, const char *fmt, ...) {
    va_list ap;
    int w;
    va_start(ap, fmt);
    w = *len < cap ? vsnprintf(buf + *len, cap - *len, fmt, ap) : vsnprintf(NULL, 0, fmt, ap);
    va_end(ap);
    if (w > 0) *len += (size_t)w;
}
static const char *ppd__norm_name(ppd_norm n) {
    return n == PPD_NORM_LUMINOSITY ? "luminosity" : (n == PPD_NORM_AREA ? "area" : "continuum");
}
PPD_API ppd_status ppd_model_meta_json(const ppd_model *m, uint64_t seed, long n_rows, long n_redraws,
                                       const ppd_batch_info *info, const char *extra, char *buf, size_t cap,
                                       ppd_err *err) {
    size_t len = 0;
    int i, nb;
    const ppd_model_desc *md;
    const char *xunit;
#define PPD__J(...) ppd__jput(buf, cap, &len, __VA_ARGS__)
    if (!m || !buf) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta_json: NULL argument");
    md = &m->d;
    nb = md->line.n_bins;
    xunit = md->norm == PPD_NORM_LUMINOSITY ? "L_sun per km/s" : (md->norm == PPD_NORM_AREA ? "per km/s (unit area)" :
            "continuum-normalised flux (1 = photosphere at 6300 A)");
    PPD__J("{\n  \"format\": \"ppdsbi-dataset\",\n  \"version\": \"%s\",\n  \"n\": %ld,\n  \"d\": %d,\n  \"l\": %d,\n",
           ppd_version_string(), n_rows, PPD_NPARAM, nb);
    PPD__J("  \"seed\": %llu,\n  \"theta_file\": \"theta.npy\",\n  \"x_file\": \"x.npy\",\n", (unsigned long long)seed);
    PPD__J("  \"theta_coordinates\": \"log10 of the parameters whose scale is log10, the value otherwise\",\n");
    PPD__J("  \"names\": [");
    for (i = 0; i < PPD_NPARAM; i++) PPD__J("%s\"%s\"", i ? ", " : "", ppd__params[i].name);
    PPD__J("],\n  \"units\": [");
    for (i = 0; i < PPD_NPARAM; i++) PPD__J("%s\"%s\"", i ? ", " : "", ppd__params[i].unit);
    PPD__J("],\n  \"scales\": [");
    for (i = 0; i < PPD_NPARAM; i++) PPD__J("%s\"%s\"", i ? ", " : "", ppd__params[i].scale);
    PPD__J("],\n  \"lo\": [");
    for (i = 0; i < PPD_NPARAM; i++) PPD__J("%s%.17g", i ? ", " : "", ppd__params[i].lo);
    PPD__J("],\n  \"hi\": [");
    for (i = 0; i < PPD_NPARAM; i++) PPD__J("%s%.17g", i ? ", " : "", ppd__params[i].hi);
    PPD__J("],\n  \"norm\": \"%s\",\n  \"x_unit\": \"%s\",\n", ppd__norm_name(md->norm), xunit);
    PPD__J("  \"lambda0_A\": %.3f,\n  \"v_min_kms\": %.17g,\n  \"v_max_kms\": %.17g,\n  \"dv_kms\": %.17g,\n",
           PPD_LINE_LAMBDA_6300, -md->line.v_max, md->line.v_max, 2.0 * md->line.v_max / nb);
    PPD__J("  \"sigma_inst_kms\": %g,\n", md->line.no_instrument ? 0.0 : md->line.sigma_inst);
    PPD__J("  \"model\": {\"n_ref\": %g, \"T_max\": %g, \"T_slope\": %g, \"q\": %g, \"z0\": %g, \"M_star\": %g, \"mu\": %g, "
           "\"n_rays\": %d, \"n_r\": %d, \"R_out_au\": %g, \"T_eff_star\": %g},\n",
           md->n_ref, md->T_max, md->T_slope, md->q, md->z0, md->M_star, md->mu, md->line.n_rays, md->line.n_r,
           md->line.R_out_au, md->line.T_eff_star);
    {   /* every forward-model constant, read back by ppd_model_from_meta_json */
        const ppd_line_desc *l = &md->line;
        PPD__J("  \"physics\": {\"physics_id\": \"%s\", \"temp_law\": \"%s\", \"norm\": \"%s\", ", PPD_MODEL_PHYSICS_ID,
               md->temp_law == PPD_TEMP_BALANCE ? "balance" : "prescribed", ppd__norm_name(md->norm));
        PPD__J("\"n_ref\": %.17g, \"T_max\": %.17g, \"T_slope\": %.17g, \"T_floor\": %.17g, \"T_floor_Tref\": %.17g, ",
               md->n_ref, md->T_max, md->T_slope, md->T_floor, PPD_MODEL_TFLOOR_TREF);
        PPD__J("\"q\": %.17g, \"z0\": %.17g, \"M_star\": %.17g, \"mu\": %.17g, \"lambda_max\": %.17g, \"wind_n_table\": %d, "
               "\"min_L6300\": %.17g,\n    ", md->q, md->z0, md->M_star, md->mu, md->lambda_max, md->wind_n_table, md->min_L6300);
        PPD__J("\"n_rays\": %d, \"paper_rays\": %d, \"n_r\": %d, \"r_min_au\": %.17g, \"r_max_au\": %.17g, \"R_out_au\": %.17g, "
               "\"n_bins\": %d, \"v_max\": %.17g, \"sigma_inst\": %.17g, \"no_instrument\": %d, \"no_thermal\": %d,\n    ",
               l->n_rays, l->paper_rays, l->n_r, l->r_min_au, l->r_max_au, l->R_out_au, l->n_bins, l->v_max, l->sigma_inst,
               l->no_instrument, l->no_thermal);
        PPD__J("\"n_tclass\": %d, \"n_phi\": %d, \"exact_azimuth\": %d, \"o_abund\": %.17g, \"c_abund\": %.17g, "
               "\"f_dust\": %.17g, \"T_eff_star\": %.17g, \"E_euv_exc\": %.17g},\n",
               l->n_tclass, l->n_phi, l->exact_azimuth, l->o_abund, l->c_abund, l->f_dust, l->T_eff_star, l->E_euv_exc);
    }
    PPD__J("  \"n_redraws\": %ld,\n  \"failures\": {", n_redraws);
    if (info) {
        int first = 1, s;
        for (s = 1; s < PPD_STATUS_COUNT; s++)
            if (info->by_status[s]) { PPD__J("%s\"%s\": %ld", first ? "" : ", ", ppd_status_str((ppd_status)s), info->by_status[s]); first = 0; }
        if (info->nonfinite) PPD__J("%s\"non-finite spectrum\": %ld", first ? "" : ", ", info->nonfinite);
    }
    PPD__J("},\n");
    if (extra && *extra) PPD__J("%s,\n", extra);
    PPD__J("  \"velocity_kms\": [");
    for (i = 0; i < nb; i++) PPD__J("%s%.6f", i ? (i % 10 ? ", " : ",\n    ") : "", ppd_line_vbin(&md->line, i));
    PPD__J("]\n}\n");
#undef PPD__J
    if (len >= cap) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta_json: buffer of %zu bytes too small (need %zu)", cap, len + 1);
    return PPD_OK;
}

/* ---- rebuilding the forward model from meta.json ---- */
/* value text of "key" inside [b, e) (after the colon and spaces), or NULL */
static const char *ppd__meta_find(const char *b, const char *e, const char *key) {
    size_t kl = strlen(key);
    const char *p = b;
    while (p && p < e) {
        const char *q = strstr(p, key);
        if (!q || q >= e) return NULL;
        if (q > b && q[-1] == '"' && q + kl < e && q[kl] == '"') {
            q += kl + 1;
            while (q < e && (*q == ' ' || *q == ':')) q++;
            return q;
        }
        p = q + 1;
    }
    return NULL;
}
static int ppd__meta_num(const char *b, const char *e, const char *key, double *v) {
    const char *p = ppd__meta_find(b, e, key);
    char *end;
    if (!p) return 0;
    *v = strtod(p, &end);
    return end != p && end <= e && isfinite(*v);
}
PPD_API ppd_status ppd_model_desc_from_meta_json(const char *meta, ppd_model_desc *out, ppd_err *err) {
    static const char *const dk[] = { "n_ref", "T_max", "T_slope", "T_floor", "T_floor_Tref", "q", "z0", "M_star", "mu",
                                      "lambda_max", "wind_n_table", "min_L6300", "n_rays", "paper_rays", "n_r", "r_min_au",
                                      "r_max_au", "R_out_au", "n_bins", "v_max", "sigma_inst", "no_instrument", "no_thermal",
                                      "n_tclass", "n_phi", "exact_azimuth", "o_abund", "c_abund", "f_dust", "T_eff_star",
                                      "E_euv_exc" };
    enum { NK = (int)(sizeof dk / sizeof dk[0]) };
    double v[NK];
    const char *b, *e, *p;
    ppd_model_desc md;
    int k;
    if (!meta || !out) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_from_meta: NULL argument");
    b = strstr(meta, "\"physics\"");
    if (!b || !(b = strchr(b, '{')) || !(e = strchr(b, '}')))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "model_from_meta: meta.json has no \"physics\" object (made by an older ppdsbi?): its forward model "
                           "cannot be rebuilt exactly, refusing to re-simulate");
    p = ppd__meta_find(b, e, "physics_id");
    if (!p || *p != '"' || strncmp(p + 1, PPD_MODEL_PHYSICS_ID, strlen(PPD_MODEL_PHYSICS_ID)) ||
        p[1 + strlen(PPD_MODEL_PHYSICS_ID)] != '"')
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "model_from_meta: dataset physics_id %.40s is not this build's \"%s\": refusing to re-simulate",
                           p ? p : "(missing)", PPD_MODEL_PHYSICS_ID);
    for (k = 0; k < NK; k++)
        if (!ppd__meta_num(b, e, dk[k], &v[k]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_from_meta: \"physics\" lacks a finite \"%s\": refusing to re-simulate",
                               dk[k]);
    if (v[4] != PPD_MODEL_TFLOOR_TREF)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_from_meta: T_floor_Tref %g differs from this build's %g", v[4],
                           PPD_MODEL_TFLOOR_TREF);
    memset(&md, 0, sizeof md);
    p = ppd__meta_find(b, e, "temp_law");
    if (p && !strncmp(p, "\"balance\"", 9)) md.temp_law = PPD_TEMP_BALANCE;
    else if (p && !strncmp(p, "\"prescribed\"", 12)) md.temp_law = PPD_TEMP_PRESCRIBED;
    else return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_from_meta: \"temp_law\" missing or unknown: refusing to re-simulate");
    p = ppd__meta_find(b, e, "norm");
    if (p && !strncmp(p, "\"continuum\"", 11)) md.norm = PPD_NORM_CONTINUUM;
    else if (p && !strncmp(p, "\"luminosity\"", 12)) md.norm = PPD_NORM_LUMINOSITY;
    else if (p && !strncmp(p, "\"area\"", 6)) md.norm = PPD_NORM_AREA;
    else return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_from_meta: \"norm\" missing or unknown: refusing to re-simulate");
    md.n_ref = v[0]; md.T_max = v[1]; md.T_slope = v[2]; md.T_floor = v[3];
    md.q = v[5]; md.z0 = v[6]; md.M_star = v[7]; md.mu = v[8]; md.lambda_max = v[9]; md.wind_n_table = (int)v[10];
    md.min_L6300 = v[11];
    md.line.n_rays = (int)v[12]; md.line.paper_rays = (int)v[13]; md.line.n_r = (int)v[14];
    md.line.r_min_au = v[15]; md.line.r_max_au = v[16]; md.line.R_out_au = v[17]; md.line.n_bins = (int)v[18];
    md.line.v_max = v[19]; md.line.sigma_inst = v[20]; md.line.no_instrument = (int)v[21]; md.line.no_thermal = (int)v[22];
    md.line.n_tclass = (int)v[23]; md.line.n_phi = (int)v[24]; md.line.exact_azimuth = (int)v[25];
    md.line.o_abund = v[26]; md.line.c_abund = v[27]; md.line.f_dust = v[28]; md.line.T_eff_star = v[29];
    md.line.E_euv_exc = v[30];
    *out = md;
    return PPD_OK;
}
PPD_API ppd_status ppd_model_from_meta_json(const char *meta, ppd_model *m, ppd_err *err) {
    ppd_model_desc md;
    ppd_status st;
    if (!m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_from_meta: NULL argument");
    if ((st = ppd_model_desc_from_meta_json(meta, &md, err)) != PPD_OK) return st;
    return ppd_model_init(m, &md, err);
}


/* ---- >>obs implementation ---- */
#define PPD__OBS_FWHM 2.3548200450309493   /* 2 sqrt(2 ln 2) */

PPD_API int ppd_obs_active(const ppd_obs_desc *d) {
    if (!d) return 0;
    return d->lsf_sigma_lo != 0 || d->lsf_sigma_hi != 0 || d->lsf_R_lo != 0 || d->lsf_R_hi != 0 || d->v_lo != 0 ||
           d->v_hi != 0 || d->dv != 0 || d->snr_lo != 0 || d->snr_hi != 0 || d->sigma_pix != NULL || d->n_sigma_pix != 0 ||
           d->rv_lo != 0 || d->rv_hi != 0 || d->cont_lo != 0 || d->cont_hi != 0 || d->slope_lo != 0 || d->slope_hi != 0 ||
           d->veil_lo != 0 || d->veil_hi != 0 || d->shape != 0;
}

static ppd_status ppd__obs_range(const char *what, double lo, double hi, double min_lo, ppd_err *err) {
    if (!isfinite(lo) || !isfinite(hi) || hi < lo)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: %s range [%g, %g] is not lo <= hi", what, lo, hi);
    if (lo < min_lo) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: %s = %g, want >= %g", what, lo, min_lo);
    return PPD_OK;
}

static void ppd__obs_add_nuis(ppd_obs_model *om, int kind, const char *name, const char *unit, double lo, double hi) {
    int j = om->n_nuis++;
    om->nuis_kind[j] = kind;
    om->nuis_info[j].name = name; om->nuis_info[j].unit = unit; om->nuis_info[j].scale = "linear";
    om->nuis_info[j].lo = lo; om->nuis_info[j].hi = hi;
}

PPD_API ppd_status ppd_obs_create(ppd_obs_model *om, const ppd_model_desc *md, const ppd_obs_desc *od, ppd_err *err) {
    ppd_model_desc mdd;
    ppd_obs_desc *d;
    double vmax, dvm, sig_max = 0.0, rvmax, np;
    int k;
    if (!om) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_create: model is NULL");
    memset(om, 0, sizeof *om);
    if (md) mdd = *md; else memset(&mdd, 0, sizeof mdd);
    if (od) om->d = *od;
    d = &om->d;
    om->active = ppd_obs_active(d);
    if (om->active && (d->lsf_sigma_lo != 0 || d->lsf_sigma_hi != 0 || d->lsf_R_lo != 0 || d->lsf_R_hi != 0))
        mdd.line.no_instrument = 1;
    PPD__TRY(ppd_model_init(&om->model, &mdd, err));
    vmax = om->model.d.line.v_max;
    dvm = 2.0 * vmax / om->model.d.line.n_bins;
    om->d_theta = PPD_NPARAM;
    if (!om->active) {
        om->n_pix = om->model.d.line.n_bins; om->v_lo = -vmax; om->dv = dvm;
        return PPD_OK;
    }
    if (om->model.d.norm != PPD_NORM_CONTINUUM)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: an observation model needs norm = continuum (the observed unit)");
    /* LSF */
    if (d->lsf_sigma_hi == 0) d->lsf_sigma_hi = d->lsf_sigma_lo;
    if (d->lsf_R_hi == 0) d->lsf_R_hi = d->lsf_R_lo;
    if ((d->lsf_sigma_lo != 0 || d->lsf_sigma_hi != 0) && (d->lsf_R_lo != 0 || d->lsf_R_hi != 0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: give the LSF as sigma or as R, not both");
    if (d->lsf_sigma_hi != 0) {
        PPD__TRY(ppd__obs_range("lsf_sigma (km/s)", d->lsf_sigma_lo, d->lsf_sigma_hi, 1e-3, err));
        sig_max = d->lsf_sigma_hi;
        if (d->lsf_sigma_hi > d->lsf_sigma_lo) ppd__obs_add_nuis(om, PPD_OBS_NUIS_SIGMA, "sigma_lsf", "km/s", d->lsf_sigma_lo, d->lsf_sigma_hi);
    } else if (d->lsf_R_hi != 0) {
        PPD__TRY(ppd__obs_range("lsf_R", d->lsf_R_lo, d->lsf_R_hi, 100.0, err));
        sig_max = PPD_LINE_CLIGHT_KMS / (PPD__OBS_FWHM * d->lsf_R_lo);
        if (d->lsf_R_hi > d->lsf_R_lo) ppd__obs_add_nuis(om, PPD_OBS_NUIS_R, "R_lsf", "lambda/FWHM", d->lsf_R_lo, d->lsf_R_hi);
    }
    if (mdd.line.no_instrument) {
        double sig_min = d->lsf_R_hi != 0 ? PPD_LINE_CLIGHT_KMS / (PPD__OBS_FWHM * d->lsf_R_hi) : d->lsf_sigma_lo;
        if (sig_min < 2.0 * dvm)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: LSF sigma %g km/s is under 2 model bins (%g km/s): raise the model's n_bins",
                               sig_min, dvm);
    }
    /* noise */
    if (d->snr_hi == 0) d->snr_hi = d->snr_lo;
    if (d->snr_hi != 0) PPD__TRY(ppd__obs_range("snr", d->snr_lo, d->snr_hi, 1e-3, err));
    /* nuisances */
    PPD__TRY(ppd__obs_range("rv (km/s)", d->rv_lo, d->rv_hi, -1e4, err));
    PPD__TRY(ppd__obs_range("slope", d->slope_lo, d->slope_hi, -1e3, err));
    PPD__TRY(ppd__obs_range("veil", d->veil_lo, d->veil_hi, 0.0, err));
    if (d->cont_lo == 0 && d->cont_hi == 0) d->cont_lo = d->cont_hi = 1.0;
    if (d->cont_hi == 0) d->cont_hi = d->cont_lo;
    PPD__TRY(ppd__obs_range("cont", d->cont_lo, d->cont_hi, 1e-6, err));
    if (d->shape && (d->cont_lo != 1.0 || d->cont_hi != 1.0 || d->slope_lo != 0 || d->slope_hi != 0 || d->veil_lo != 0 || d->veil_hi != 0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: shape mode removes continuum, slope and veiling: leave them 0");
    if (d->rv_hi > d->rv_lo) ppd__obs_add_nuis(om, PPD_OBS_NUIS_RV, "dv_sys", "km/s", d->rv_lo, d->rv_hi);
    if (d->cont_hi > d->cont_lo) ppd__obs_add_nuis(om, PPD_OBS_NUIS_CONT, "cont", "continuum", d->cont_lo, d->cont_hi);
    if (d->slope_hi > d->slope_lo) ppd__obs_add_nuis(om, PPD_OBS_NUIS_SLOPE, "slope", "per 100 km/s", d->slope_lo, d->slope_hi);
    if (d->veil_hi > d->veil_lo) ppd__obs_add_nuis(om, PPD_OBS_NUIS_VEIL, "veil", "r", d->veil_lo, d->veil_hi);
    om->d_theta = PPD_NPARAM + om->n_nuis;
    /* grid */
    if (d->dv == 0) {
        if (d->v_lo != 0 || d->v_hi != 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: grid v_lo/v_hi given without dv");
        om->n_pix = om->model.d.line.n_bins; om->v_lo = -vmax; om->dv = dvm;
    } else {
        if (!isfinite(d->v_lo) || !isfinite(d->v_hi) || !(d->v_hi > d->v_lo) || !(d->dv > 0) || !isfinite(d->dv))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: grid [%g, %g] step %g km/s is not lo < hi, dv > 0", d->v_lo, d->v_hi, d->dv);
        np = (d->v_hi - d->v_lo) / d->dv;
        if (fabs(np - floor(np + 0.5)) > 1e-6 || np < 2 || np > 1e6)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: grid span %g km/s is not a whole number (>= 2) of dv = %g",
                               d->v_hi - d->v_lo, d->dv);
        if (d->dv < dvm * (1.0 - 1e-9))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: pixels of %g km/s are finer than the model's bins (%g km/s)", d->dv, dvm);
        om->n_pix = (int)floor(np + 0.5); om->v_lo = d->v_lo; om->dv = d->dv;
    }
    rvmax = PPD__MAX(fabs(d->rv_lo), fabs(d->rv_hi));
    if (om->v_lo - rvmax - 4.0 * sig_max < -vmax * (1 + 1e-12) ||
        om->v_lo + om->n_pix * om->dv + rvmax + 4.0 * sig_max > vmax * (1 + 1e-12))
        if (d->dv != 0)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                               "obs: grid [%g, %g] km/s + |dv_sys| %g + 4 LSF sigma %g is outside the model's [-%g, %g]: raise v_max",
                               om->v_lo, om->v_lo + om->n_pix * om->dv, rvmax, 4.0 * sig_max, vmax, vmax);
    if (d->sigma_pix || d->n_sigma_pix) {
        if (!d->sigma_pix || d->n_sigma_pix != om->n_pix)
            return ppd_err_set(err, PPD_ERR_SHAPE, "obs: sigma_pix has %d entries, the grid %d pixels", d->n_sigma_pix, om->n_pix);
        om->sigma_pix = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)om->n_pix);
        if (!om->sigma_pix) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "obs: sigma_pix");
        for (k = 0; k < om->n_pix; k++) {
            if (!(d->sigma_pix[k] > 0) || !isfinite(d->sigma_pix[k])) {
                ppd_free(NULL, om->sigma_pix); om->sigma_pix = NULL;
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: sigma_pix[%d] = %g, want > 0 and finite", k, (double)d->sigma_pix[k]);
            }
            om->sigma_pix[k] = d->sigma_pix[k];
        }
        d->sigma_pix = om->sigma_pix;
    }
    return PPD_OK;
}

PPD_API void ppd_obs_destroy(ppd_obs_model *om) {
    if (!om) return;
    ppd_free(NULL, om->sigma_pix);
    om->sigma_pix = NULL; om->d.sigma_pix = NULL;
}

PPD_API double ppd_obs_vpix(const ppd_obs_model *om, int k) { return om->v_lo + (k + 0.5) * om->dv; }

PPD_API const ppd_param_info *ppd_obs_param(const ppd_obs_model *om, int i) {
    if (!om || i < 0 || i >= om->d_theta) return NULL;
    if (i < PPD_NPARAM) return ppd_param(i);
    return &om->nuis_info[i - PPD_NPARAM];
}

PPD_API ppd_status ppd_obs_prior_sample(const ppd_obs_model *om, ppd_rng *rng, double *theta) {
    int j;
    PPD__TRY(ppd_prior_sample(rng, theta));
    for (j = 0; j < om->n_nuis; j++)
        theta[PPD_NPARAM + j] = om->nuis_info[j].lo + (om->nuis_info[j].hi - om->nuis_info[j].lo) * ppd_rng_uniform(rng);
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_prior_fn(void *user, ppd_rng *rng, double *theta, int d) {
    const ppd_obs_model *om = (const ppd_obs_model *)user;
    if (!om || d != om->d_theta) return PPD_ERR_SHAPE;
    return ppd_obs_prior_sample(om, rng, theta);
}

PPD_API ppd_status ppd_obs_work_create(ppd_obs_work *w, const ppd_obs_model *om, ppd_err *err) {
    int nb, np;
    if (!w || !om) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_work_create: NULL argument");
    memset(w, 0, sizeof *w);
    PPD__TRY(ppd_sim_work_create(&w->sim, &om->model, err));
    nb = om->model.d.line.n_bins; np = om->n_pix;
    w->om = om;
    w->kcap = nb + 1;
    w->xint = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)nb);
    w->conv = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)nb);
    w->kern = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(2 * w->kcap + 1));
    w->edges_in = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(nb + 1));
    w->edges_out = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(np + 1));
    w->val = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)np);
    if (!w->xint || !w->conv || !w->kern || !w->edges_in || !w->edges_out || !w->val) {
        ppd_obs_work_destroy(w);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "obs_work_create: %d + %d bins", nb, np);
    }
    return PPD_OK;
}

PPD_API void ppd_obs_work_destroy(ppd_obs_work *w) {
    if (!w) return;
    ppd_sim_work_destroy(&w->sim);
    ppd_free(NULL, w->xint); ppd_free(NULL, w->conv); ppd_free(NULL, w->kern);
    ppd_free(NULL, w->edges_in); ppd_free(NULL, w->edges_out); ppd_free(NULL, w->val);
    memset(w, 0, sizeof *w);
}

PPD_API ppd_status ppd_obs_rebin(const double *edges_in, const double *val_in, const double *var_in,
                                 const unsigned char *bad_in, int n_in, const double *edges_out, int n_out,
                                 double *val_out, double *var_out, unsigned char *bad_out, ppd_err *err) {
    int i = 0, k;
    if (!edges_in || !val_in || !edges_out || !val_out || n_in < 1 || n_out < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_rebin: NULL argument or empty grid (%d -> %d)", n_in, n_out);
    for (k = 0; k < n_in; k++)
        if (!(edges_in[k + 1] > edges_in[k]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_rebin: input edges %d, %d not increasing (%g, %g)", k, k + 1,
                               edges_in[k], edges_in[k + 1]);
    for (k = 0; k < n_out; k++)
        if (!(edges_out[k + 1] > edges_out[k]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_rebin: output edges %d, %d not increasing", k, k + 1);
    for (k = 0; k < n_out; k++) {
        double a = edges_out[k], b = edges_out[k + 1], sw = 0.0, swv = 0.0, sw2v = 0.0, cover = 0.0;
        int bad = 0, j;
        while (i < n_in && edges_in[i + 1] <= a) i++;
        for (j = i; j < n_in && edges_in[j] < b; j++) {
            double lo = PPD__MAX(a, edges_in[j]), hi = PPD__MIN(b, edges_in[j + 1]), w = hi - lo;
            if (w <= 0) continue;
            if (bad_in && bad_in[j]) { bad = 1; continue; }
            cover += w;
            sw += w; swv += w * val_in[j];
            if (var_in) sw2v += w * w * var_in[j];
        }
        if (cover < (b - a) * (1.0 - 1e-9)) bad = 1;
        val_out[k] = sw > 0 ? swv / sw : 0.0;
        if (var_out) var_out[k] = sw > 0 ? sw2v / (sw * sw) : 0.0;
        if (bad_out) bad_out[k] = (unsigned char)bad;
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_simulate(const ppd_obs_model *om, const double *theta, float *y, float *clean,
                                    ppd_rng *rng, ppd_obs_work *w, ppd_sim_info *info, ppd_err *err) {
    const ppd_obs_desc *d;
    int nb, np, k, j, J;
    double vmax, h, sig = 0.0, rv = 0.0, cont = 1.0, slope = 0.0, veil = 0.0, snr = 0.0, F = 0.0, Fc = 0.0, sF = 0.0;
    if (!om || !theta || !y || !w || w->om != om) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_simulate: NULL argument or unbound work");
    d = &om->d;
    nb = om->model.d.line.n_bins; np = om->n_pix;
    PPD__TRY(ppd_simulate(&om->model, theta, w->xint, &w->sim, info, err));
    if (!om->active) {
        for (k = 0; k < np; k++) { y[k] = w->xint[k]; if (clean) clean[k] = w->xint[k]; }
        return PPD_OK;
    }
    d = &om->d;
    sig = d->lsf_sigma_lo;
    if (d->lsf_R_lo != 0) sig = PPD_LINE_CLIGHT_KMS / (PPD__OBS_FWHM * d->lsf_R_lo);
    rv = d->rv_lo; cont = d->cont_lo; slope = d->slope_lo; veil = d->veil_lo;
    for (j = 0; j < om->n_nuis; j++) {
        double t = theta[PPD_NPARAM + j];
        if (!(t >= om->nuis_info[j].lo && t <= om->nuis_info[j].hi))
            return ppd_err_set(err, isfinite(t) ? PPD_ERR_OUT_OF_PRIOR : PPD_ERR_INVALID_ARG,
                               "obs_simulate: nuisance %s = %g outside [%g, %g]", om->nuis_info[j].name, t,
                               om->nuis_info[j].lo, om->nuis_info[j].hi);
        switch (om->nuis_kind[j]) {
        case PPD_OBS_NUIS_SIGMA: sig = t; break;
        case PPD_OBS_NUIS_R: sig = PPD_LINE_CLIGHT_KMS / (PPD__OBS_FWHM * t); break;
        case PPD_OBS_NUIS_RV: rv = t; break;
        case PPD_OBS_NUIS_CONT: cont = t; break;
        case PPD_OBS_NUIS_SLOPE: slope = t; break;
        default: veil = t; break;
        }
    }
    vmax = om->model.d.line.v_max;
    h = 2.0 * vmax / nb;
    /* LSF: bin-integrated Gaussian (exact for a piecewise-constant input) */
    if (om->model.d.line.no_instrument) {
        double s2 = sig * sqrt(2.0), tot = 0.0;
        J = (int)ceil(5.0 * sig / h);
        if (J > w->kcap) J = w->kcap;
        for (j = -J; j <= J; j++) {
            double kv = 0.5 * (erf(((j + 0.5) * h) / s2) - erf(((j - 0.5) * h) / s2));
            w->kern[j + J] = kv; tot += kv;
        }
        for (j = 0; j <= 2 * J; j++) w->kern[j] /= tot;
        for (k = 0; k < nb; k++) {
            double s = 0.0;
            int lo = k - J < 0 ? 0 : k - J, hi = k + J > nb - 1 ? nb - 1 : k + J, q;
            for (q = lo; q <= hi; q++) s += w->kern[k - q + J] * ((double)w->xint[q] - 1.0);
            w->conv[k] = s;
        }
    } else {
        for (k = 0; k < nb; k++) w->conv[k] = (double)w->xint[k] - 1.0;
    }
    for (k = 0; k <= nb; k++) w->edges_in[k] = -vmax + k * h + rv;
    for (k = 0; k <= np; k++) w->edges_out[k] = om->v_lo + k * om->dv;
    {   /* the line is 0 outside the model grid: pad the output range */
        ppd_status st = ppd_obs_rebin(w->edges_in, w->conv, NULL, NULL, nb, w->edges_out, np, w->val, NULL, NULL, err);
        if (st != PPD_OK) return st;
    }
    if (d->snr_hi != 0 && !d->sigma_pix && rng) {
        double l0 = log(d->snr_lo), l1 = log(d->snr_hi);
        snr = exp(l0 + (l1 - l0) * ppd_rng_uniform(rng));
    }
    for (k = 0; k < np; k++) {
        double v = ppd_obs_vpix(om, k), c = cont * (1.0 + slope * v / 100.0);
        double yc = c * (1.0 + w->val[k] / (1.0 + veil)), s = 0.0, yy;
        if (rng) s = d->sigma_pix ? (double)d->sigma_pix[k] : (snr > 0 ? 1.0 / snr : 0.0);
        yy = yc + (s > 0 ? s * ppd_rng_normal(rng) : 0.0);
        if (!isfinite(yy)) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "obs_simulate: pixel %d = %g", k, yy);
        y[k] = (float)yy;
        if (clean) clean[k] = (float)yc;
        F += (yy - 1.0) * om->dv; Fc += (yc - 1.0) * om->dv; sF += s * s;
    }
    if (d->shape) {
        sF = sqrt(sF) * om->dv;
        if (!(F > 3.0 * sF) || !(Fc > 0))
            return ppd_err_set(err, PPD_ERR_NO_SOLUTION, "obs_simulate: shape mode: line flux %g km/s below 3 sigma (%g)", F, sF);
        for (k = 0; k < np; k++) {
            y[k] = (float)(((double)y[k] - 1.0) / F);
            if (clean) clean[k] = (float)(((double)clean[k] - 1.0) / Fc);
        }
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_simulator(void *user, const double *theta, int d, float *x, int l, ppd_rng *rng, ppd_err *err) {
    ppd_obs_work *w = (ppd_obs_work *)user;
    if (!w || !w->om) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_simulator: work not bound");
    if (d != w->om->d_theta || l != w->om->n_pix)
        return ppd_err_set(err, PPD_ERR_SHAPE, "obs_simulator: d = %d, l = %d, model wants %d, %d", d, l, w->om->d_theta, w->om->n_pix);
    return ppd_obs_simulate(w->om, theta, x, NULL, rng, w, NULL, err);
}

static ppd_status ppd__obs_ws_make(void *ws, const void *om, ppd_err *err) {
    return ppd_obs_work_create((ppd_obs_work *)ws, (const ppd_obs_model *)om, err);
}
static void ppd__obs_ws_drop(void *ws) { ppd_obs_work_destroy((ppd_obs_work *)ws); }

PPD_API ppd_status ppd_obs_simulate_dataset(const ppd_obs_model *om, uint64_t seed, long i0, long i1, int n_threads,
                                            float *theta_out, float *x_out, ppd_batch_info *info,
                                            const ppd_logger *logger, ppd_err *err) {
    ppd_batch_desc bd;
    if (!om) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_simulate_dataset: model is NULL");
    ppd__batch_rows(&bd, ppd_obs_simulator, om->d_theta, om->n_pix, seed, i0, i1);
    bd.prior = ppd_obs_prior_fn;
    memcpy(&bd.prior_user, &om, sizeof om);   /* const-correct: the prior only reads it */
    return ppd__simulate_per_thread(&bd, n_threads, sizeof(ppd_obs_work), ppd__obs_ws_make, ppd__obs_ws_drop, om,
                                    theta_out, x_out, info, logger, "obs_simulate_dataset", err);
}

/* ---- meta.json ---- */
/* Replace the value of "key" (a number, string or [array]) in src by repl;
   writes into dst (cap). Returns 0 when the key is missing. */
static int ppd__obs_jreplace(const char *src, const char *key, const char *repl, int append, char *dst, size_t cap) {
    char pat[64];
    const char *p, *v, *e;
    size_t n1, n2, nr;
    snprintf(pat, sizeof pat, "\"%s\": ", key);
    p = strstr(src, pat);
    if (!p) return 0;
    v = p + strlen(pat);
    if (*v == '[') { e = strchr(v, ']'); if (!e) return 0; e++; }
    else { e = v; while (*e && *e != ',' && *e != '\n' && *e != '}') e++; }
    n1 = (size_t)(v - src);
    nr = strlen(repl);
    if (append) {   /* insert repl before the closing ']' */
        n2 = (size_t)(e - 1 - src);
        if (n2 + nr + strlen(e - 1) + 1 > cap) return 0;
        memcpy(dst, src, n2); memcpy(dst + n2, repl, nr); strcpy(dst + n2 + nr, e - 1);
        return 1;
    }
    n2 = strlen(e);
    if (n1 + nr + n2 + 1 > cap) return 0;
    memcpy(dst, src, n1); memcpy(dst + n1, repl, nr); memcpy(dst + n1 + nr, e, n2 + 1);
    return 1;
}

PPD_API ppd_status ppd_obs_meta_json(const ppd_obs_model *om, uint64_t seed, long n_rows, long n_redraws,
                                     const ppd_batch_info *info, const char *extra, char *buf, size_t cap,
                                     ppd_err *err) {
    char *blk, *tmp, small[64];
    size_t blkcap, len = 0;
    int j, k, ok = 1;
    const ppd_obs_desc *d;
    if (!om || !buf) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_meta_json: NULL argument");
    if (!om->active) return ppd_model_meta_json(&om->model, seed, n_rows, n_redraws, info, extra, buf, cap, err);
    d = &om->d;
    blkcap = 4096 + (extra ? strlen(extra) : 0) + (size_t)om->n_pix * 40;
    blk = (char *)ppd_malloc(NULL, blkcap);
    tmp = (char *)ppd_malloc(NULL, cap);
    if (!blk || !tmp) { ppd_free(NULL, blk); ppd_free(NULL, tmp); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "obs_meta_json"); }
#define PPD__B(...) ppd__jput(blk, blkcap, &len, __VA_ARGS__)
    if (extra && *extra) PPD__B("%s,\n", extra);
    PPD__B("  \"observation\": {\"lsf\": \"%s\", \"lsf_sigma_kms\": [%.17g, %.17g], \"lsf_R\": [%.17g, %.17g],\n",
           d->lsf_R_lo != 0 ? "gaussian R" : (d->lsf_sigma_lo != 0 ? "gaussian sigma" : "model sigma_inst"),
           d->lsf_sigma_lo != 0 ? d->lsf_sigma_lo : (d->lsf_R_lo != 0 ? 0.0 : om->model.d.line.sigma_inst),
           d->lsf_sigma_lo != 0 ? d->lsf_sigma_hi : (d->lsf_R_lo != 0 ? 0.0 : om->model.d.line.sigma_inst),
           d->lsf_R_lo, d->lsf_R_hi);
    PPD__B("    \"grid_v_lo_kms\": %.17g, \"grid_dv_kms\": %.17g, \"n_pix\": %d, \"model_n_bins\": %d, \"model_v_max_kms\": %.17g,\n",
           om->v_lo, om->dv, om->n_pix, om->model.d.line.n_bins, om->model.d.line.v_max);
    PPD__B("    \"snr\": [%.17g, %.17g], \"snr_prior\": \"log-uniform, per pixel, continuum units\",\n", d->snr_lo, d->snr_hi);
    PPD__B("    \"rv_kms\": [%.17g, %.17g], \"cont\": [%.17g, %.17g], \"slope_per_100kms\": [%.17g, %.17g], \"veil\": [%.17g, %.17g],\n",
           d->rv_lo, d->rv_hi, d->cont_lo, d->cont_hi, d->slope_lo, d->slope_hi, d->veil_lo, d->veil_hi);
    PPD__B("    \"shape\": %d, \"forward\": \"y = cont (1 + slope v/100) (1 + (LSF*x - 1)(v - dv_sys)/(1 + veil)) + noise\",\n", d->shape);
    PPD__B("    \"nuisances\": [");
    for (j = 0; j < om->n_nuis; j++) PPD__B("%s\"%s\"", j ? ", " : "", om->nuis_info[j].name);
    PPD__B("],\n    \"sigma_pix\": ");
    if (d->sigma_pix) {
        PPD__B("[");
        for (k = 0; k < om->n_pix; k++) PPD__B("%s%.7g", k ? ", " : "", (double)d->sigma_pix[k]);
        PPD__B("]}");
    } else PPD__B("null}");
#undef PPD__B
    if (len >= blkcap) ok = 0;
    if (ok && ppd_model_meta_json(&om->model, seed, n_rows, n_redraws, info, blk, buf, cap, err) != PPD_OK) {
        ppd_free(NULL, blk); ppd_free(NULL, tmp); return err ? err->status : PPD_ERR_INVALID_ARG;
    }
    /* d, l, names/units/scales/lo/hi (+ nuisances), the grid */
#define PPD__R(key, repl, app) do { if (ok) { ok = ppd__obs_jreplace(buf, key, repl, app, tmp, cap); if (ok) strcpy(buf, tmp); } } while (0)
    snprintf(small, sizeof small, "%d", om->d_theta); PPD__R("d", small, 0);
    snprintf(small, sizeof small, "%d", om->n_pix); PPD__R("l", small, 0);
    {
        const char *keys[5] = { "names", "units", "scales", "lo", "hi" };
        int q;
        for (q = 0; q < 5 && ok && om->n_nuis > 0; q++) {
            len = 0;
            for (j = 0; j < om->n_nuis; j++) {
                const ppd_param_info *pi = &om->nuis_info[j];
                if (q == 0) ppd__jput(blk, blkcap, &len, ", \"%s\"", pi->name);
                else if (q == 1) ppd__jput(blk, blkcap, &len, ", \"%s\"", pi->unit);
                else if (q == 2) ppd__jput(blk, blkcap, &len, ", \"linear\"");
                else ppd__jput(blk, blkcap, &len, ", %.17g", q == 3 ? pi->lo : pi->hi);
            }
            PPD__R(keys[q], blk, 1);
        }
    }
    snprintf(small, sizeof small, "%.17g", om->v_lo); PPD__R("v_min_kms", small, 0);
    snprintf(small, sizeof small, "%.17g", om->v_lo + om->n_pix * om->dv); PPD__R("v_max_kms", small, 0);
    snprintf(small, sizeof small, "%.17g", om->dv); PPD__R("dv_kms", small, 0);
    len = 0;
    ppd__jput(blk, blkcap, &len, "[");
    for (k = 0; k < om->n_pix; k++) ppd__jput(blk, blkcap, &len, "%s%.6f", k ? (k % 10 ? ", " : ",\n    ") : "", ppd_obs_vpix(om, k));
    ppd__jput(blk, blkcap, &len, "]");
    PPD__R("velocity_kms", blk, 0);
#undef PPD__R
    ppd_free(NULL, blk); ppd_free(NULL, tmp);
    if (!ok) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_meta_json: buffer of %zu bytes too small", cap);
    return PPD_OK;
}

static int ppd__obs_jnum(const char *js, const char *key, double *v) {
    const char *p = ppd_io_json_find(js, key);
    char *e;
    double x;
    if (!p) return 0;
    x = strtod(p, &e);
    if (e == p || !isfinite(x)) return -1;
    *v = x;
    return 1;
}
static int ppd__obs_jpair(const char *js, const char *key, double *a, double *b) {
    const char *p = ppd_io_json_find(js, key);
    char *e;
    if (!p) return 0;
    if (*p != '[') return -1;
    *a = strtod(p + 1, &e);
    if (e == p + 1) return -1;
    while (*e == ' ') e++;
    if (*e != ',') return -1;
    p = e + 1;
    *b = strtod(p, &e);
    if (e == p || !isfinite(*a) || !isfinite(*b)) return -1;
    return 1;
}

PPD_API ppd_status ppd_obs_desc_from_meta(const char *json, ppd_model_desc *md, ppd_obs_desc *od,
                                          float **sigma_pix_out, ppd_err *err) {
    const char *ob, *p;
    double v, a, b;
    char *blk = NULL;
    size_t bl;
    int depth;
    if (!json || !md || !od) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_desc_from_meta: NULL argument");
    memset(md, 0, sizeof *md); memset(od, 0, sizeof *od);
    if (sigma_pix_out) *sigma_pix_out = NULL;
    /* The physical model: every constant from the "physics" object (refusing
       other physics); the observation block below adds the instrument. */
    if (strstr(json, "\"physics\"")) {
        ppd_status st = ppd_model_desc_from_meta_json(json, md, err);
        if (st != PPD_OK) return st;
    }
    /* the top-level keys come before the observation block in our writer */
    if (ppd__obs_jnum(json, "l", &v) == 1) md->line.n_bins = (int)v;
    if (ppd__obs_jnum(json, "v_max_kms", &v) == 1) md->line.v_max = v;
    if (ppd__obs_jnum(json, "sigma_inst_kms", &v) == 1 && v > 0) md->line.sigma_inst = v;
    if (ppd__obs_jnum(json, "n_rays", &v) == 1) md->line.n_rays = (int)v;
    if (ppd__obs_jnum(json, "n_r", &v) == 1) md->line.n_r = (int)v;
    p = ppd_io_json_find(json, "norm");
    if (p && !strncmp(p, "\"luminosity\"", 12)) md->norm = PPD_NORM_LUMINOSITY;
    else if (p && !strncmp(p, "\"area\"", 6)) md->norm = PPD_NORM_AREA;
    ob = ppd_io_json_find(json, "observation");
    if (!ob || *ob != '{') return PPD_OK;
    for (p = ob, depth = 0; *p; p++) {
        if (*p == '{') depth++;
        else if (*p == '}' && --depth == 0) break;
    }
    if (!*p) return ppd_err_set(err, PPD_ERR_FORMAT, "meta: observation block is not closed");
    bl = (size_t)(p - ob) + 1;
    blk = (char *)ppd_malloc(NULL, bl + 1);
    if (!blk) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "meta: observation block");
    memcpy(blk, ob, bl); blk[bl] = 0;
#define PPD__NEED(call, what) do { if ((call) != 1) { ppd_free(NULL, blk); \
        return ppd_err_set(err, PPD_ERR_FORMAT, "meta: observation block: '%s' missing or malformed", what); } } while (0)
    PPD__NEED(ppd__obs_jnum(blk, "model_n_bins", &v), "model_n_bins"); md->line.n_bins = (int)v;
    PPD__NEED(ppd__obs_jnum(blk, "model_v_max_kms", &v), "model_v_max_kms"); md->line.v_max = v;
    p = ppd_io_json_find(blk, "lsf");
    PPD__NEED(ppd__obs_jpair(blk, "lsf_sigma_kms", &a, &b), "lsf_sigma_kms");
    if (p && !strncmp(p, "\"gaussian sigma\"", 16)) { od->lsf_sigma_lo = a; od->lsf_sigma_hi = b; }
    else if (p && !strncmp(p, "\"model sigma_inst\"", 18)) md->line.sigma_inst = a;
    PPD__NEED(ppd__obs_jpair(blk, "lsf_R", &a, &b), "lsf_R"); od->lsf_R_lo = a; od->lsf_R_hi = b;
    PPD__NEED(ppd__obs_jnum(blk, "grid_v_lo_kms", &a), "grid_v_lo_kms");
    PPD__NEED(ppd__obs_jnum(blk, "grid_dv_kms", &b), "grid_dv_kms");
    PPD__NEED(ppd__obs_jnum(blk, "n_pix", &v), "n_pix");
    od->v_lo = a; od->dv = b; od->v_hi = a + v * b;
    if (fabs(od->dv - 2.0 * md->line.v_max / md->line.n_bins) < 1e-12 * od->dv && fabs(od->v_lo + md->line.v_max) < 1e-9)
        od->v_lo = od->v_hi = od->dv = 0.0;   /* the model's own grid */
    PPD__NEED(ppd__obs_jpair(blk, "snr", &a, &b), "snr"); od->snr_lo = a; od->snr_hi = b;
    PPD__NEED(ppd__obs_jpair(blk, "rv_kms", &a, &b), "rv_kms"); od->rv_lo = a; od->rv_hi = b;
    PPD__NEED(ppd__obs_jpair(blk, "cont", &a, &b), "cont"); od->cont_lo = a; od->cont_hi = b;
    PPD__NEED(ppd__obs_jpair(blk, "slope_per_100kms", &a, &b), "slope_per_100kms"); od->slope_lo = a; od->slope_hi = b;
    PPD__NEED(ppd__obs_jpair(blk, "veil", &a, &b), "veil"); od->veil_lo = a; od->veil_hi = b;
    PPD__NEED(ppd__obs_jnum(blk, "shape", &v), "shape"); od->shape = (int)v;
#undef PPD__NEED
    p = ppd_io_json_find(blk, "sigma_pix");
    if (p && *p == '[') {
        int n = (int)(od->v_hi > od->v_lo ? floor((od->v_hi - od->v_lo) / od->dv + 0.5) : md->line.n_bins), k;
        float *s = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)(n > 0 ? n : 1));
        const char *q = p + 1;
        if (!s) { ppd_free(NULL, blk); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "meta: sigma_pix"); }
        for (k = 0; k < n; k++) {
            char *e;
            s[k] = (float)strtod(q, &e);
            if (e == q) { ppd_free(NULL, s); ppd_free(NULL, blk); return ppd_err_set(err, PPD_ERR_FORMAT, "meta: sigma_pix entry %d", k); }
            q = e; while (*q == ',' || *q == ' ' || *q == '\n') q++;
        }
        od->sigma_pix = s; od->n_sigma_pix = n;
        if (sigma_pix_out) *sigma_pix_out = s; else { ppd_free(NULL, s); od->sigma_pix = NULL; od->n_sigma_pix = 0; }
    }
    ppd_free(NULL, blk);
    return PPD_OK;
}

/* ---- wavelengths ---- */
PPD_API double ppd_obs_vac_to_air(double lam_vac) {
    double s2 = 1e4 / lam_vac, n;
    s2 *= s2;
    n = 1.0 + 8.34254e-5 + 2.406147e-2 / (130.0 - s2) + 1.5998e-4 / (38.9 - s2);
    return lam_vac / n;
}
PPD_API double ppd_obs_air_to_vac(double lam_air) {
    double lv = lam_air;
    int it;
    for (it = 0; it < 8; it++) lv = lam_air * lv / ppd_obs_vac_to_air(lv);   /* lv = lam_air n(lv) */
    return lv;
}
PPD_API double ppd_obs_doppler(double lam_vac, double lam0_vac) {
    double s = lam_vac / lam0_vac;
    s *= s;
    return PPD_LINE_CLIGHT_KMS * (s - 1.0) / (s + 1.0);
}

/* ---- readers ---- */
PPD_API void ppd_obs_spectrum_free(ppd_obs_spectrum *sp) {
    if (!sp) return;
    ppd_free(NULL, sp->wave); ppd_free(NULL, sp->flux); ppd_free(NULL, sp->err);
    memset(sp, 0, sizeof *sp);
}

static ppd_status ppd__obs_push(ppd_obs_spectrum *sp, int *cap, double w, double f, double e, ppd_err *err) {
    if (sp->n == *cap) {
        int nc = *cap ? 2 * *cap : 1024;
        double *a = (double *)ppd_realloc(NULL, sp->wave, sizeof(double) * (size_t)nc);
        if (a) sp->wave = a;
        a = a ? (double *)ppd_realloc(NULL, sp->flux, sizeof(double) * (size_t)nc) : NULL;
        if (a) sp->flux = a;
        a = a ? (double *)ppd_realloc(NULL, sp->err, sizeof(double) * (size_t)nc) : NULL;
        if (a) sp->err = a;
        if (!a) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "obs_read: %d rows", nc);
        *cap = nc;
    }
    sp->wave[sp->n] = w; sp->flux[sp->n] = f; sp->err[sp->n] = e;
    sp->n++;
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_read_text(const char *buf, size_t len, int err_col, ppd_obs_spectrum *sp, ppd_err *err) {
    size_t i = 0;
    long line = 0;
    int cap = 0, ncol = -1;
    ppd_status st;
    if (!sp) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_read_text: NULL spectrum");
    memset(sp, 0, sizeof *sp);
    if (!buf && len) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_read_text: NULL buffer");
    if (err_col < 0 || err_col == 1 || err_col == 2 || err_col > 64)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_read_text: error column %d, want 0 (none) or 3..64", err_col);
    while (i < len) {
        double vals[64];
        int nv = 0;
        line++;
        while (i < len && buf[i] != '\n') {
            char tok[80];
            size_t tl = 0;
            char c = buf[i];
            if (c == '#') { while (i < len && buf[i] != '\n') i++; break; }
            if (c == ' ' || c == '\t' || c == ',' || c == '\r' || c == ';') { i++; continue; }
            while (i < len && buf[i] != '\n' && buf[i] != ' ' && buf[i] != '\t' && buf[i] != ',' && buf[i] != '\r' &&
                   buf[i] != ';' && buf[i] != '#') {
                if (tl + 1 >= sizeof tok) { ppd_obs_spectrum_free(sp); return ppd_err_set(err, PPD_ERR_FORMAT, "line %ld: field longer than %d characters", line, (int)sizeof tok - 2); }
                tok[tl++] = buf[i++];
            }
            tok[tl] = 0;
            {
                char *e;
                double x = strtod(tok, &e);
                if (e == tok || *e) {
                    char shown[24];
                    size_t q;
                    for (q = 0; q < 20 && tok[q]; q++) shown[q] = (tok[q] >= 32 && tok[q] < 127) ? tok[q] : '?';
                    shown[q] = 0;
                    ppd_obs_spectrum_free(sp);
                    return ppd_err_set(err, PPD_ERR_FORMAT, "line %ld: field %d '%s' is not a number", line, nv + 1, shown);
                }
                if (nv >= 64) { ppd_obs_spectrum_free(sp); return ppd_err_set(err, PPD_ERR_FORMAT, "line %ld: more than 64 columns", line); }
                vals[nv++] = x;
            }
        }
        if (i < len) i++;   /* the newline */
        if (nv == 0) continue;
        if (ncol < 0) {
            ncol = nv;
            if (ncol < 2) { ppd_obs_spectrum_free(sp); return ppd_err_set(err, PPD_ERR_FORMAT, "line %ld: %d column; want wavelength, flux[, error]", line, nv); }
            if (err_col > ncol) { ppd_obs_spectrum_free(sp); return ppd_err_set(err, PPD_ERR_FORMAT, "error column %d but the file has %d columns (line %ld)", err_col, ncol, line); }
        } else if (nv != ncol) {
            ppd_obs_spectrum_free(sp);
            return ppd_err_set(err, PPD_ERR_FORMAT, "line %ld: %d columns, the first data row had %d", line, nv, ncol);
        }
        if (sp->n >= 10000000) { ppd_obs_spectrum_free(sp); return ppd_err_set(err, PPD_ERR_FORMAT, "more than 1e7 rows"); }
        st = ppd__obs_push(sp, &cap, vals[0], vals[1], err_col ? vals[err_col - 1] : 0.0, err);
        if (st != PPD_OK) { ppd_obs_spectrum_free(sp); return st; }
    }
    if (sp->n < 8) {
        int n = sp->n;
        ppd_obs_spectrum_free(sp);
        return ppd_err_set(err, PPD_ERR_FORMAT, "%d data rows; want at least 8 (wavelength, flux[, error])", n);
    }
    sp->n_cols = ncol;
    sp->has_err = err_col > 0;
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_read_file(const char *path, int err_col, ppd_obs_spectrum *sp, ppd_err *err) {
    void *data = NULL;
    size_t n = 0;
    ppd_status st;
    if (!path || !sp) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_read_file: NULL argument");
    memset(sp, 0, sizeof *sp);
    PPD__TRY(ppd_io_read_file(path, &data, &n, NULL, err));
    if (n >= 6 && !memcmp(data, "\x93NUMPY", 6)) {
        ppd_array a;
        int cap = 0;
        size_t i, K;
        st = ppd_npy_parse(data, n, &a, NULL, err);
        ppd_free(NULL, data);
        if (st != PPD_OK) return st;
        if (a.ndim != 2 || a.shape[1] < 2 || a.shape[0] < 8 || a.shape[0] > 10000000) {
            ppd_array_free(&a, NULL);
            return ppd_err_set(err, PPD_ERR_FORMAT, "%s: .npy spectrum must be (N >= 8, K >= 2): wavelength, flux[, error]", path);
        }
        K = a.shape[1];
        if (err_col > (int)K) { ppd_array_free(&a, NULL); return ppd_err_set(err, PPD_ERR_FORMAT, "%s: error column %d but %d columns", path, err_col, (int)K); }
        for (i = 0; i < a.shape[0]; i++) {
            st = ppd__obs_push(sp, &cap, a.data[i * K], a.data[i * K + 1], err_col ? (double)a.data[i * K + (size_t)err_col - 1] : 0.0, err);
            if (st != PPD_OK) { ppd_array_free(&a, NULL); ppd_obs_spectrum_free(sp); return st; }
        }
        sp->n_cols = (int)K; sp->has_err = err_col > 0;
        ppd_array_free(&a, NULL);
        return PPD_OK;
    }
    st = ppd_obs_read_text((const char *)data, n, err_col, sp, err);
    ppd_free(NULL, data);
    if (st != PPD_OK && err) {
        char tmp[sizeof err->msg];
        snprintf(tmp, sizeof tmp, "%s", err->msg);
        ppd_err_set(err, st, "%s: %s", path, tmp);
    }
    return st;
}

static int ppd__obs_cmpd(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}
static double ppd__obs_median(double *v, int n) {
    qsort(v, (size_t)n, sizeof *v, ppd__obs_cmpd);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/* Long because: the reduction is one sequence over a dozen per-row arrays
   allocated together (velocities of centres and edges, values, variances,
   bad flags, the window mask, the rebinned output): checks, star-frame
   velocities, the 3-pass continuum fit, the noise estimate, rebinning onto
   the model grid and in-painting each read what the step before wrote,
   and each step's error names the rows it saw. */
PPD_API ppd_status ppd_obs_reduce(const ppd_obs_spectrum *sp, const ppd_obs_reduce_desc *rdesc, int n_pix, double v_lo,
                                  double dv, float *x, float *sigma, unsigned char *mask, ppd_obs_reduce_info *info,
                                  ppd_err *err) {
    ppd_obs_reduce_desc rd;
    ppd_obs_reduce_info inf;
    int n, i, k, rev, ng = 0, nc;
    double lam0 = ppd_obs_air_to_vac(PPD_OBS_LAMBDA0_AIR), lo_line, hi_line, maxup, v_hi = v_lo + n_pix * dv;
    double *lv = NULL, *vc = NULL, *ve = NULL, *val = NULL, *var = NULL, *ov = NULL, *ovar = NULL, *tmp = NULL;
    unsigned char *bad = NULL, *obad = NULL, *inw = NULL;
    double S0 = 0, S1 = 0, S2 = 0, Sy = 0, Svy = 0, a, b, rms = 0.0, med_sig, sdiff;
    int it;
    ppd_status st = PPD_OK;
    ppd_rng rng;
    if (!sp || !x || !sigma || !mask) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: NULL argument");
    if (n_pix < 2 || !(dv > 0) || !isfinite(v_lo) || !isfinite(dv))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: grid of %d pixels from %g step %g", n_pix, v_lo, dv);
    if (rdesc) rd = *rdesc; else memset(&rd, 0, sizeof rd);
    memset(&inf, 0, sizeof inf);
    n = sp->n;
    if (n < 8 || !sp->wave || !sp->flux) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: %d rows, want >= 8", n);
    if (!isfinite(rd.rv) || fabs(rd.rv) > 1e4) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: rv = %g km/s", rd.rv);
    if (rd.n_mask < 0 || rd.n_mask > PPD_OBS_MAX_MASK || rd.n_cont < 0 || rd.n_cont > PPD_OBS_MAX_MASK)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: %d masks / %d continuum windows (max %d)", rd.n_mask, rd.n_cont, PPD_OBS_MAX_MASK);
    if (rd.n_cont == 0) { rd.n_cont = 2; rd.cont_lo[0] = -400; rd.cont_hi[0] = -150; rd.cont_lo[1] = 150; rd.cont_hi[1] = 400; }
    for (i = 0; i < rd.n_mask; i++)
        if (!(rd.mask_hi[i] > rd.mask_lo[i])) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: mask %d [%g, %g] is empty", i, rd.mask_lo[i], rd.mask_hi[i]);
    for (i = 0; i < rd.n_cont; i++)
        if (!(rd.cont_hi[i] > rd.cont_lo[i])) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: continuum window %d [%g, %g] is empty", i, rd.cont_lo[i], rd.cont_hi[i]);
    lo_line = rd.line_lo; hi_line = rd.line_hi;
    if (lo_line == 0 && hi_line == 0) { lo_line = -100; hi_line = 100; }
    if (!(hi_line > lo_line)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: line window [%g, %g]", lo_line, hi_line);
    lo_line = PPD__MAX(lo_line, v_lo); hi_line = PPD__MIN(hi_line, v_hi);
    maxup = rd.max_upsample > 0 ? rd.max_upsample : 1.1;
    /* monotonic wavelengths */
    for (i = 0; i < n; i++)
        if (!isfinite(sp->wave[i]) || !(sp->wave[i] > 2000.0) || sp->wave[i] > 1e6)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: row %d: wavelength %g is not a wavelength in Angstrom (2000..1e6)", i + 1, sp->wave[i]);
    rev = sp->wave[1] < sp->wave[0];
    for (i = 1; i < n; i++) {
        double d0 = sp->wave[i] - sp->wave[i - 1];
        if (d0 == 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: rows %d and %d have the same wavelength %.6f", i, i + 1, sp->wave[i]);
        if ((d0 < 0) != rev)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: wavelengths not monotonic at row %d (%.6f after %.6f)", i + 1, sp->wave[i], sp->wave[i - 1]);
    }
    lv = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(n + 1));
    vc = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)n);
    ve = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(n + 1));
    val = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)n);
    var = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)n);
    tmp = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(n > n_pix ? n : n_pix));
    bad = (unsigned char *)ppd_calloc(NULL, (size_t)n, 1);
    inw = (unsigned char *)ppd_calloc(NULL, (size_t)n, 1);
    ov = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(n_pix + 1));
    ovar = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)n_pix);
    obad = (unsigned char *)ppd_calloc(NULL, (size_t)n_pix, 1);
    if (!lv || !vc || !ve || !val || !var || !tmp || !bad || !inw || !ov || !ovar || !obad) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "obs_reduce: %d rows", n); goto done; }
    /* velocities (star frame) of centres and edges, increasing */
    for (i = 0; i < n; i++) {
        int r = rev ? n - 1 - i : i;
        double l = sp->wave[r];
        lv[i] = rd.vacuum ? l : ppd_obs_air_to_vac(l);
        val[i] = sp->flux[r];
        var[i] = sp->has_err ? sp->err[r] : 0.0;
        if (!isfinite(val[i]) || (sp->has_err && (!isfinite(var[i]) || !(var[i] > 0)))) { bad[i] = 1; inf.n_nan++; }
    }
    for (i = 0; i < n; i++) vc[i] = ppd_obs_doppler(lv[i], lam0) - rd.rv;
    ve[0] = ppd_obs_doppler(lv[0] - 0.5 * (lv[1] - lv[0]), lam0) - rd.rv;
    ve[n] = ppd_obs_doppler(lv[n - 1] + 0.5 * (lv[n - 1] - lv[n - 2]), lam0) - rd.rv;
    for (i = 1; i < n; i++) ve[i] = ppd_obs_doppler(0.5 * (lv[i - 1] + lv[i]), lam0) - rd.rv;
    for (i = 0; i < n; i++) {
        int q;
        for (q = 0; q < rd.n_mask; q++)
            if (ve[i + 1] > rd.mask_lo[q] && ve[i] < rd.mask_hi[q]) { if (!bad[i]) inf.n_user_masked++; bad[i] = 1; break; }
    }
    inf.n_in = n;
    inf.file_v_lo = ve[0]; inf.file_v_hi = ve[n];
    if (!(ve[0] <= lo_line && ve[n] >= hi_line)) {
        st = ppd_err_set(err, PPD_ERR_INVALID_ARG,
                         "obs_reduce: the line window [%g, %g] km/s is not inside the file's range [%.1f, %.1f] km/s "
                         "(star frame, rv %g, %s wavelengths about %.3f A air)", lo_line, hi_line, ve[0], ve[n], rd.rv,
                         rd.vacuum ? "vacuum" : "air", PPD_OBS_LAMBDA0_AIR);
        goto done;
    }
    for (i = 0, k = 0; i < n; i++) if (vc[i] >= lo_line && vc[i] <= hi_line) tmp[k++] = ve[i + 1] - ve[i];
    if (k == 0) { st = ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: no file pixel in the line window [%g, %g] km/s", lo_line, hi_line); goto done; }
    inf.file_dv_line = ppd__obs_median(tmp, k);
    if (inf.file_dv_line > maxup * dv) {
        st = ppd_err_set(err, PPD_ERR_INVALID_ARG,
                         "obs_reduce: the file's pixels (%.3g km/s in the line window) are coarser than the model grid's "
                         "(%.3g km/s): resampling would invent structure; use a model with pixels >= %.3g km/s",
                         inf.file_dv_line, dv, inf.file_dv_line);
        goto done;
    }
    /* continuum: least squares a + b v over good pixels in the windows, 3 passes
       rejecting pixels > 3 rms from the fit (photospheric / telluric lines) */
    for (i = 0; i < n; i++) {
        int q, in = 0;
        for (q = 0; q < rd.n_cont; q++) if (vc[i] >= rd.cont_lo[q] && vc[i] <= rd.cont_hi[q]) in = 1;
        inw[i] = (unsigned char)(in && !bad[i]);
    }
    a = b = 0.0;
    for (it = 0; it < 3; it++) {
        S0 = S1 = S2 = Sy = Svy = 0.0; ng = 0;
        for (i = 0; i < n; i++) {
            double w;
            if (!inw[i] || (it > 0 && fabs(val[i] - (a + b * vc[i])) > 3.0 * rms)) continue;
            w = sp->has_err ? 1.0 / (var[i] * var[i]) : 1.0;
            S0 += w; S1 += w * vc[i]; S2 += w * vc[i] * vc[i]; Sy += w * val[i]; Svy += w * vc[i] * val[i];
            ng++;
        }
        if (ng < 8 || !(S0 * S2 - S1 * S1 > 0)) {
            st = ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: %d good pixels in the continuum windows (want >= 8 spread in velocity)", ng);
            goto done;
        }
        {
            double aa, bb, rr = 0.0;
            int rn = 0, was = it;
            bb = (S0 * Svy - S1 * Sy) / (S0 * S2 - S1 * S1);
            aa = (Sy - bb * S1) / S0;
            for (i = 0; i < n; i++) {
                double r;
                if (!inw[i] || (was > 0 && fabs(val[i] - (a + b * vc[i])) > 3.0 * rms)) continue;
                r = val[i] - (aa + bb * vc[i]); rr += r * r; rn++;
            }
            a = aa; b = bb;
            rms = sqrt(rr / (rn > 2 ? rn - 2 : 1));
        }
    }
    inf.n_cont_pix = ng;
    /* noise from first differences of neighbouring window pixels (robust MAD):
       insensitive to absorption lines resolved over several pixels */
    for (i = 1, nc = 0; i < n; i++)
        if (inw[i] && inw[i - 1]) tmp[nc++] = (val[i] - (a + b * vc[i])) - (val[i - 1] - (a + b * vc[i - 1]));
    if (nc >= 8) {
        for (i = 0; i < nc; i++) tmp[i] = fabs(tmp[i]);
        sdiff = 1.482602218505602 * ppd__obs_median(tmp, nc) / sqrt(2.0);
    } else sdiff = rms;
    inf.cont_level = a; inf.cont_slope = b * 100.0 / (a != 0 ? a : 1.0); inf.cont_rms = rms;
    inf.cont_noise = sdiff;
    inf.snr_file = sdiff > 0 ? a / sdiff : 0.0;
    inf.used_errors = sp->has_err;
    if (!(a > 0) || !(sdiff > 0 || sp->has_err)) {
        st = ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: continuum level %g (rms %g) in the windows: want > 0", a, rms);
        goto done;
    }
    for (i = 0; i < n; i++) {
        double c = a + b * vc[i];
        if (bad[i]) { val[i] = 0; var[i] = 0; continue; }
        if (!(c > 0)) { bad[i] = 1; val[i] = 0; var[i] = 0; continue; }
        {
            double s = sp->has_err ? var[i] : sdiff;
            val[i] /= c; var[i] = (s / c) * (s / c);
        }
    }
    for (k = 0; k <= n_pix; k++) ov[k] = v_lo + k * dv;
    st = ppd_obs_rebin(ve, val, var, bad, n, ov, n_pix, tmp, ovar, obad, err);
    if (st != PPD_OK) goto done;
    for (k = 0; k < n_pix; k++) {
        x[k] = (float)tmp[k];
        sigma[k] = (float)sqrt(ovar[k]);
        mask[k] = obad[k];
        if (obad[k]) { inf.n_out_masked++; if (v_lo + (k + 1) * dv <= ve[0] || v_lo + k * dv >= ve[n]) inf.n_out_uncovered++; }
    }
    for (k = 0, ng = 0; k < n_pix; k++) if (!mask[k]) tmp[ng++] = sigma[k];
    if (ng < 2) { st = ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: %d of %d model pixels have data", ng, n_pix); goto done; }
    med_sig = ppd__obs_median(tmp, ng);
    inf.snr_pix = med_sig > 0 ? 1.0 / med_sig : 0.0;
    /* in-paint masked runs: linear between the good neighbours (1 beyond the file) + noise */
    ppd_rng_seed(&rng, rd.seed, 0x0b5e);
    for (k = 0; k < n_pix;) {
        int e, q;
        double yl, yr;
        if (!mask[k]) { k++; continue; }
        for (e = k; e < n_pix && mask[e]; e++) {}
        yl = k > 0 ? (double)x[k - 1] : 1.0;
        yr = e < n_pix ? (double)x[e] : 1.0;
        for (q = k; q < e; q++) {
            double f = (q - k + 1.0) / (e - k + 1.0);
            x[q] = (float)(yl + (yr - yl) * f + med_sig * ppd_rng_normal(&rng));
            sigma[q] = (float)med_sig;
        }
        k = e;
    }
    {
        double F = 0.0, sF = 0.0;
        for (k = 0; k < n_pix; k++) { F += ((double)x[k] - 1.0) * dv; sF += (double)sigma[k] * (double)sigma[k]; }
        sF = sqrt(sF) * dv;
        inf.line_flux = F;
        if (rd.shape) {
            if (!(F > 3.0 * sF)) { st = ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: shape mode: line flux %g km/s is below 3 sigma (%g)", F, sF); goto done; }
            for (k = 0; k < n_pix; k++) { x[k] = (float)(((double)x[k] - 1.0) / F); sigma[k] = (float)((double)sigma[k] / F); }
        }
    }
    for (k = 0; k < n_pix; k++)
        if (!isfinite(x[k]) || !isfinite(sigma[k])) { st = ppd_err_set(err, PPD_ERR_NOT_FINITE, "obs_reduce: pixel %d = %g", k, (double)x[k]); goto done; }
done:
    if (info) *info = inf;
    ppd_free(NULL, lv); ppd_free(NULL, vc); ppd_free(NULL, ve); ppd_free(NULL, val); ppd_free(NULL, var);
    ppd_free(NULL, tmp); ppd_free(NULL, bad); ppd_free(NULL, inw); ppd_free(NULL, ov); ppd_free(NULL, ovar); ppd_free(NULL, obad);
    return st;
}

PPD_API ppd_status ppd_obs_stats_compute(const float *y, const unsigned char *mask, int n, double v_lo, double dv,
                                         double base, ppd_obs_stats *st, ppd_err *err) {
    int k, kp = -1, kl, kr;
    double peak = 0.0, s = 0.0, vl, vr;
    if (!y || !st || n < 2 || !(dv > 0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_stats: NULL argument or n = %d", n);
    memset(st, 0, sizeof *st);
    for (k = 0; k < n; k++) {
        double v = (double)y[k] - base;
        s += v;
        if ((!mask || !mask[k]) && (kp < 0 || v > peak)) { peak = v; kp = k; }
    }
    st->ew = s * dv * (base == 1.0 ? PPD_LINE_LAMBDA_6300 / PPD_LINE_CLIGHT_KMS : 1.0);
    if (kp < 0 || !(peak > 0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_stats: no line above the base %g", base);
    st->peak = peak;
    st->v_peak = v_lo + (kp + 0.5) * dv;
    for (kl = kp; kl > 0 && (double)y[kl - 1] - base >= 0.5 * peak; kl--) {}
    for (kr = kp; kr < n - 1 && (double)y[kr + 1] - base >= 0.5 * peak; kr++) {}
    vl = v_lo + (kl + 0.5) * dv; vr = v_lo + (kr + 0.5) * dv;
    if (kl > 0) { double a0 = (double)y[kl - 1] - base, b0 = (double)y[kl] - base; vl -= dv * (b0 - 0.5 * peak) / (b0 - a0); }
    if (kr < n - 1) { double a0 = (double)y[kr + 1] - base, b0 = (double)y[kr] - base; vr += dv * (b0 - 0.5 * peak) / (b0 - a0); }
    st->fwhm = vr - vl;
    return PPD_OK;
}

/* ---- one call: reduce, check, report ---- */
PPD_API ppd_status ppd_obs_model_lsf(const ppd_obs_model *om, double *sigma_lo, double *sigma_hi, ppd_err *err) {
    const double f = 2.3548200450309493;   /* FWHM / sigma = 2 sqrt(2 ln 2) */
    if (!om || !sigma_lo || !sigma_hi) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_model_lsf: NULL argument");
    if (om->active && om->d.lsf_R_lo != 0) {
        *sigma_lo = PPD_LINE_CLIGHT_KMS / (f * om->d.lsf_R_hi);
        *sigma_hi = PPD_LINE_CLIGHT_KMS / (f * om->d.lsf_R_lo);
    } else if (om->active && om->d.lsf_sigma_lo != 0) {
        *sigma_lo = om->d.lsf_sigma_lo;
        *sigma_hi = om->d.lsf_sigma_hi;
    } else *sigma_lo = *sigma_hi = om->model.d.line.no_instrument ? 0.0 : om->model.d.line.sigma_inst;
    return PPD_OK;
}

/* The report text into buf (cap bytes; buf NULL, cap 0: only measure); returns its length. */
static size_t ppd__obs_report(char *buf, size_t cap, const ppd_obs_model *om, const ppd_obs_observe_desc *od,
                              const ppd_obs_reduce_desc *rd, const ppd_obs_reduce_info *inf, const float *sigma,
                              const unsigned char *mask) {
    const double f = 2.3548200450309493;
    const char *in = od->input ? od->input : "", *q;
    double slo = 0.0, shi = 0.0, xs = od->lsf_sigma > 0 ? od->lsf_sigma : (od->R > 0 ? PPD_LINE_CLIGHT_KMS / (f * od->R) : 0.0);
    size_t len = 0;
    int k;
#define PPD__J(...) ppd__jput(buf, cap, &len, __VA_ARGS__)
    (void)ppd_obs_model_lsf(om, &slo, &shi, NULL);
    PPD__J("{\n  \"format\": \"ppdsbi-observed\",\n  \"version\": \"%s\",\n  \"input\": \"", ppd_version_string());
    for (q = in; *q && q - in < 2000; q++) {   /* a JSON string: quotes and backslashes escaped, controls replaced */
        if (*q == '"' || *q == '\\') PPD__J("\\");
        PPD__J("%c", (unsigned char)*q < 32 ? '?' : *q);
    }
    PPD__J("\",\n  \"rows\": %d,\n", inf->n_in);
    PPD__J("  \"wavelengths\": \"%s\",\n  \"lambda0_air_A\": %.3f,\n  \"lambda0_vacuum_A\": %.4f,\n", rd->vacuum ? "vacuum" : "air",
           PPD_OBS_LAMBDA0_AIR, ppd_obs_air_to_vac(PPD_OBS_LAMBDA0_AIR));
    PPD__J("  \"conversion\": \"air -> vacuum by Morton (2000) eq. 8; v = c (s^2-1)/(s^2+1), s = lambda_vac/lambda0_vac; v_star = v - rv\",\n");
    PPD__J("  \"rv_kms\": %.6g,\n  \"file_range_kms\": [%.3f, %.3f],\n  \"file_pixel_kms_in_line\": %.5g,\n", rd->rv, inf->file_v_lo,
           inf->file_v_hi, inf->file_dv_line);
    PPD__J("  \"continuum_windows_kms\": [");
    if (rd->n_cont == 0) PPD__J("[-400, -150], [150, 400]");
    for (k = 0; k < rd->n_cont; k++) PPD__J("%s[%g, %g]", k ? ", " : "", rd->cont_lo[k], rd->cont_hi[k]);
    PPD__J("],\n  \"continuum_fit\": {\"level_at_v0\": %.8g, \"slope_per_100kms\": %.6g, \"rms\": %.6g, \"pixels\": %d},\n",
           inf->cont_level, inf->cont_slope, inf->cont_rms, inf->n_cont_pix);
    PPD__J("  \"errors\": \"%s\",\n  \"err_col\": %d,\n  \"snr_file_pixel\": %.5g,\n  \"snr_pix\": %.5g,\n",
           inf->used_errors ? "from the error column" : "from the continuum scatter (constant per file pixel)", od->err_col,
           inf->snr_file, inf->snr_pix);
    PPD__J("  \"nan_pixels_masked\": %d,\n  \"user_masked_pixels\": %d,\n  \"masks_kms\": [", inf->n_nan, inf->n_user_masked);
    for (k = 0; k < rd->n_mask; k++) PPD__J("%s[%g, %g]", k ? ", " : "", rd->mask_lo[k], rd->mask_hi[k]);
    PPD__J("],\n  \"grid_v_lo_kms\": %.17g,\n  \"grid_dv_kms\": %.17g,\n  \"n_pix\": %d,\n", om->v_lo, om->dv, om->n_pix);
    PPD__J("  \"grid_coverage\": {\"inpainted_pixels\": %d, \"outside_file\": %d, \"inpainting\": \"linear between good neighbours "
           "(continuum 1 beyond the file) + Gaussian noise of the median sigma\"},\n", inf->n_out_masked, inf->n_out_uncovered);
    PPD__J("  \"instrument_lsf_sigma_kms\": %.6g,\n  \"instrument_R\": %.6g,\n  \"model_lsf_sigma_kms\": [%.6g, %.6g],\n", xs,
           xs > 0 ? PPD_LINE_CLIGHT_KMS / (f * xs) : 0.0, slo, shi);
    PPD__J("  \"shape\": %d,\n  \"line_flux_kms\": %.6g,\n  \"seed\": %llu,\n  \"mask\": \"", rd->shape, inf->line_flux,
           (unsigned long long)rd->seed);
    for (k = 0; k < om->n_pix; k++) PPD__J("%c", mask[k] ? '1' : '0');
    PPD__J("\",\n  \"sigma\": [");
    for (k = 0; k < om->n_pix; k++) PPD__J("%s%.6g", k ? (k % 10 ? ", " : ",\n    ") : "", (double)sigma[k]);
    PPD__J("]\n}\n");
#undef PPD__J
    return len;
}

PPD_API ppd_status ppd_obs_observe(const ppd_obs_spectrum *sp, const ppd_obs_model *om, const ppd_obs_observe_desc *od,
                                   float *x, float *sigma, unsigned char *mask, ppd_obs_reduce_info *info,
                                   char **report, size_t *report_len, ppd_err *err) {
    ppd_obs_reduce_desc rd;
    ppd_obs_reduce_info inf;
    ppd_status st;
    size_t len;
    char *js;
    if (report) *report = NULL;
    if (report_len) *report_len = 0;
    if (!sp || !om || !od || !x || !sigma || !mask) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_observe: NULL argument");
    if (!(od->R >= 0) || !(od->lsf_sigma >= 0) || !isfinite(od->R) || !isfinite(od->lsf_sigma) || (od->R > 0 && od->lsf_sigma > 0) ||
        (od->R > 0 && od->R < 100) || od->err_col < 0)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_observe: R = %g, lsf_sigma = %g, err_col = %d: want R >= 100 or lsf_sigma > 0 "
                           "(one of them, or neither) and err_col >= 0", od->R, od->lsf_sigma, od->err_col);
    rd = od->reduce;
    rd.shape = om->active ? om->d.shape : 0;
    if ((st = ppd_obs_reduce(sp, &rd, om->n_pix, om->v_lo, om->dv, x, sigma, mask, &inf, err)) != PPD_OK) return st;
    if (info) *info = inf;
    if (inf.n_out_masked > om->n_pix / 2)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_observe: %d of %d model pixels would be in-painted (masked or outside the "
                           "file): the data do not constrain the model's grid", inf.n_out_masked, om->n_pix);
    if (!report) return PPD_OK;
    len = ppd__obs_report(NULL, 0, om, od, &rd, &inf, sigma, mask);
    js = (char *)ppd_malloc(NULL, len + 1);
    if (!js) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "obs_observe: report of %zu bytes", len + 1);
    (void)ppd__obs_report(js, len + 1, om, od, &rd, &inf, sigma, mask);
    *report = js;
    if (report_len) *report_len = len;
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_report_path(const char *xpath, char *out, size_t cap, ppd_err *err) {
    size_t n;
    int w;
    if (!xpath || !out || !cap) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_report_path: NULL argument");
    n = strlen(xpath);
    if (n > 4 && !strcmp(xpath + n - 4, ".npy")) w = snprintf(out, cap, "%.*s.json", (int)(n - 4), xpath);
    else w = snprintf(out, cap, "%s.json", xpath);
    if (w < 0 || (size_t)w >= cap) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_report_path: %s: path too long", xpath);
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_save(const char *xpath, const float *x, int n_pix, const char *report, size_t report_len,
                                ppd_err *err) {
    char jp[4200];
    size_t shp[1];
    ppd_status st;
    if (!xpath || !x || !report || n_pix < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_save: NULL argument or n_pix < 1");
    if ((st = ppd_obs_report_path(xpath, jp, sizeof jp, err)) != PPD_OK) return st;
    if ((st = ppd_io_check_writable(xpath, err)) != PPD_OK || (st = ppd_io_check_writable(jp, err)) != PPD_OK) return st;
    shp[0] = (size_t)n_pix;
    if ((st = ppd_npy_save(xpath, x, 1, shp, err)) != PPD_OK) return st;
    if ((st = ppd_io_write_atomic(jp, report, report_len, err)) != PPD_OK) { remove(xpath); return st; }
    return PPD_OK;
}

/* =========================================================================
   >>gemm (implementation)
   =========================================================================
   Goto/BLIS-style blocking: C is cut into NC-wide column blocks, K into KC
   slabs and M into MC row blocks. Each (KC x NC) slab of op(B) is packed into
   nr-wide slivers (zero padded at the edge; nr is the kernel's tile width),
   so the micro-kernel always runs a full mr x nr tile with unit-stride vector
   loads; only the write-back is clipped. op(A) is only ever broadcast one
   element at a time, so full mr-row slivers are read in place (packing them
   cost ~25% at 128x80x80); a ragged last sliver is packed with zero padding.
   Packing a transposed B (x W^T, the nn.Linear layout) uses 8x8 AVX register
   transposes on x86.

   Micro-kernels, picked per call from what the running CPU has (GCC/clang
   function `target` attributes + __builtin_cpu_supports, so a plain -O2
   build of the header runs the vector kernels; see ppd__gemm_kern_pick):
     avx512  8 x 32 tile, 16 zmm accumulators (FMA latency 4 x 2 pipes: >= 8
             independent chains), AVX-512F intrinsics;
     avx2    6 x 16 tile, 12 ymm accumulators + 2 B vectors + 1 broadcast of
             the 16 ymm registers (the classic Haswell-class shape; 8 x 16
             would spill), AVX2 + FMA intrinsics;
     neon    8 x 8 tile (16 q accumulators), AArch64 (NEON is part of the
             base ISA there, so it is chosen at compile time);
     portable plain loops over a fixed 8 x 32 accumulator.
   Intrinsics rather than loops because ISO C mode (-std=c99) disables FP
   contraction: the compiler would emit a separate multiply and add.
   The vector kernels compute every element the same way: acc = fma(a_p, b_p,
   acc) for p in slab order, then alpha * acc (+ C, or fma(beta, C, .)), the
   edge tiles through a staging buffer with the same vector instructions. So
   avx512, avx2 and neon give bitwise the same C, and the split of the problem
   over threads (which moves tile boundaries) changes no bit. The portable
   kernel uses fmaf only where FMA is known at compile time (a libm fmaf
   would be a slow software emulation), so its bits may differ.         */
#ifdef PPD_USE_OPENBLAS
#include <cblas.h>
#endif
#if defined(_OPENMP)
#include <omp.h>
#define PPD__GEMM_TID() omp_get_thread_num()
#else
#define PPD__GEMM_TID() 0
#endif

/* ISO C mode (-std=c99) turns off FP contraction, so a*b+c stays two
   instructions; with FMA hardware known at compile time use fmaf, which gcc
   and clang emit as one vfmadd (without it fmaf would be a slow libm call). */
#if defined(__FMA__) || defined(__AVX512F__) || defined(__aarch64__)
#define PPD__GEMM_FMA(a, b, c) fmaf((a), (b), (c))
#else
#define PPD__GEMM_FMA(a, b, c) ((a) * (b) + (c))
#endif

/* Largest tile over all kernels: workspace sizes and the thread split use
   these, so they do not depend on the kernel picked. */
#define PPD__GEMM_MR 8
#define PPD__GEMM_NR 32
#ifndef PPD__GEMM_KC        /* (overridable only for tuning experiments) */
#define PPD__GEMM_KC 256
#endif
#ifndef PPD__GEMM_MC
#define PPD__GEMM_MC 128    /* rounded down to the kernel's mr; the A rows reused across a B slab stay in L2 */
#endif
#ifndef PPD__GEMM_NC
#define PPD__GEMM_NC 2048   /* multiple of every nr; B slab 2 MiB (L3) */
#endif

/* x86-64 / i386 with GCC or clang: vector kernels behind target attributes. */
#if !defined(PPD_NO_SIMD) && !defined(PPD_USE_OPENBLAS) && (defined(__x86_64__) || defined(__i386__)) && \
    (defined(__GNUC__) || defined(__clang__)) && (defined(__clang__) || __GNUC__ >= 6)
#define PPD__GEMM_X86 1
#include <immintrin.h>
#define PPD__TGT_AVX2 __attribute__((target("avx2,fma")))
#define PPD__TGT_AVX512 __attribute__((target("avx512f")))
#endif
#if !defined(PPD_NO_SIMD) && !defined(PPD_USE_OPENBLAS) && defined(__aarch64__) && defined(__ARM_NEON)
#define PPD__GEMM_NEON 1
#include <arm_neon.h>
#endif

/* Every micro-kernel's parameters: kc steps of an A sliver (element (r, p) at
   a[r*rs + p*cs]) times a packed B sliver Bp into the mr x nr tile of C
   (row stride ldc) as C = alpha A B + bw C. */
#define PPD__MICRO_ARGS int kc, const float *PPD_RESTRICT a, size_t rs, size_t cs, const float *PPD_RESTRICT Bp, \
                        float alpha, float bw, float *PPD_RESTRICT C, int ldc, int mr, int nr
typedef void (*ppd__gemm_micro_fn)(PPD__MICRO_ARGS);
/* One micro-kernel: tile mr x nr (B slivers are nr wide), `full` for a
   sliver with more than nr/2 live columns, `half` for at most nr/2;
   `half2` (may be NULL) runs two in-place mr-row slivers of A against one
   such narrow B sliver at once (2 mr rows: enough independent FMA chains). */
typedef struct ppd__gemm_kern {
    ppd_gemm_kernel id;
    int mr, nr, avx;          /* avx: transposed-B packing may use AVX */
    ppd__gemm_micro_fn full, half, half2;
} ppd__gemm_kern;

static ppd_status ppd__sgemm_check(int trans_a, int trans_b, int M, int N, int K,
                                   const float *A, int lda, const float *B, int ldb,
                                   const float *C, int ldc) {
    if (M < 0 || N < 0 || K < 0) return PPD_ERR_INVALID_ARG;
    if (M == 0 || N == 0) return PPD_OK;
    if (!C || ldc < N) return PPD_ERR_INVALID_ARG;
    if (K > 0) {
        if (!A || !B) return PPD_ERR_INVALID_ARG;
        if (lda < (trans_a ? M : K) || ldb < (trans_b ? K : N)) return PPD_ERR_INVALID_ARG;
    }
    return PPD_OK;
}

/* C(M,N) = beta * C (beta == 0 overwrites). */
static void ppd__sgemm_scale_c(int M, int N, float beta, float *C, int ldc) {
    int i, j;
    for (i = 0; i < M; i++) {
        float *c = C + (size_t)i * ldc;
        if (beta == 0.0f) for (j = 0; j < N; j++) c[j] = 0.0f;
        else if (beta != 1.0f) for (j = 0; j < N; j++) c[j] *= beta;
    }
}

/* Pack op(A)[i0:i0+mc, p0:p0+kc] into MR-row slivers: Ap[s][p][r]. */
static void ppd__sgemm_pack_a(int trans_a, const float *A, int lda, int i0, int mc,
                              int p0, int kc, int MR, float *PPD_RESTRICT Ap) {
    int s, p, r;
    for (s = 0; s < mc; s += MR) {
        int mr = PPD__MIN(MR, mc - s);
        float *dst = Ap + (size_t)s * kc;
        if (!trans_a) {
            for (p = 0; p < kc; p++) {
                const float *src = A + (size_t)(i0 + s) * lda + (p0 + p);
                for (r = 0; r < mr; r++) dst[p * MR + r] = src[(size_t)r * lda];
                for (; r < MR; r++) dst[p * MR + r] = 0.0f;
            }
        } else {
            for (p = 0; p < kc; p++) {
                const float *src = A + (size_t)(p0 + p) * lda + (i0 + s);
                for (r = 0; r < mr; r++) dst[p * MR + r] = src[r];
                for (; r < MR; r++) dst[p * MR + r] = 0.0f;
            }
        }
    }
}

#ifdef PPD__GEMM_X86
/* dst[k * dstride + i] = src[i][k] for an 8 x 8 block (i rows of B^T):
   the classic unpack / shuffle / permute transpose, 24 shuffles per block. */
__attribute__((target("avx"))) static void ppd__sgemm_tr8(const float *const *src, size_t p, float *dst,
                                                          size_t dstride) {
    __m256 r0 = _mm256_loadu_ps(src[0] + p), r1 = _mm256_loadu_ps(src[1] + p);
    __m256 r2 = _mm256_loadu_ps(src[2] + p), r3 = _mm256_loadu_ps(src[3] + p);
    __m256 r4 = _mm256_loadu_ps(src[4] + p), r5 = _mm256_loadu_ps(src[5] + p);
    __m256 r6 = _mm256_loadu_ps(src[6] + p), r7 = _mm256_loadu_ps(src[7] + p);
    __m256 t0 = _mm256_unpacklo_ps(r0, r1), t1 = _mm256_unpackhi_ps(r0, r1);
    __m256 t2 = _mm256_unpacklo_ps(r2, r3), t3 = _mm256_unpackhi_ps(r2, r3);
    __m256 t4 = _mm256_unpacklo_ps(r4, r5), t5 = _mm256_unpackhi_ps(r4, r5);
    __m256 t6 = _mm256_unpacklo_ps(r6, r7), t7 = _mm256_unpackhi_ps(r6, r7);
    __m256 u0 = _mm256_shuffle_ps(t0, t2, 0x44), u1 = _mm256_shuffle_ps(t0, t2, 0xEE);
    __m256 u2 = _mm256_shuffle_ps(t1, t3, 0x44), u3 = _mm256_shuffle_ps(t1, t3, 0xEE);
    __m256 u4 = _mm256_shuffle_ps(t4, t6, 0x44), u5 = _mm256_shuffle_ps(t4, t6, 0xEE);
    __m256 u6 = _mm256_shuffle_ps(t5, t7, 0x44), u7 = _mm256_shuffle_ps(t5, t7, 0xEE);
    _mm256_storeu_ps(dst + 0 * dstride, _mm256_permute2f128_ps(u0, u4, 0x20));
    _mm256_storeu_ps(dst + 1 * dstride, _mm256_permute2f128_ps(u1, u5, 0x20));
    _mm256_storeu_ps(dst + 2 * dstride, _mm256_permute2f128_ps(u2, u6, 0x20));
    _mm256_storeu_ps(dst + 3 * dstride, _mm256_permute2f128_ps(u3, u7, 0x20));
    _mm256_storeu_ps(dst + 4 * dstride, _mm256_permute2f128_ps(u0, u4, 0x31));
    _mm256_storeu_ps(dst + 5 * dstride, _mm256_permute2f128_ps(u1, u5, 0x31));
    _mm256_storeu_ps(dst + 6 * dstride, _mm256_permute2f128_ps(u2, u6, 0x31));
    _mm256_storeu_ps(dst + 7 * dstride, _mm256_permute2f128_ps(u3, u7, 0x31));
}
#endif

/* Pack op(B)[p0:p0+kc, j0:j0+nc] into NR-column slivers: Bp[s][p][c].
   Column j of op(B) is row j of op(B)^T, so this is pack_a of op(B)^T,
   except that a transposed B on a CPU with AVX (avx) gathers with 8x8
   register transposes (4x faster). */
static void ppd__sgemm_pack_b(int trans_b, const float *B, int ldb, int p0, int kc,
                              int j0, int nc, int NR, int avx, float *PPD_RESTRICT Bp) {
#ifdef PPD__GEMM_X86
    if (trans_b && avx) {
        int s, p, c;
        for (s = 0; s < nc; s += NR) {
            /* Row p of the sliver gathers column p of nr rows of B: the nr source
               lines stay in L1 across consecutive p, and the writes are contiguous
               (writing column-wise instead would touch a new line per element). */
            int nr = PPD__MIN(NR, nc - s), p8 = kc & ~7, c8 = nr & ~7;
            float *dst = Bp + (size_t)s * kc;
            const float *src[PPD__GEMM_NR] = { 0 };   /* rows >= nr unused; init quiets cppcheck */
            for (c = 0; c < nr; c++) src[c] = B + (size_t)(j0 + s + c) * ldb + p0;
            for (c = 0; c < c8; c += 8)
                for (p = 0; p < p8; p += 8) ppd__sgemm_tr8(src + c, (size_t)p, dst + (size_t)p * NR + c, (size_t)NR);
            for (p = 0; p < kc; p++) {
                float *d = dst + (size_t)p * NR;
                for (c = p < p8 ? c8 : 0; c < nr; c++) d[c] = src[c][p];
                for (; c < NR; c++) d[c] = 0.0f;
            }
        }
        return;
    }
#else
    (void)avx;
#endif
    ppd__sgemm_pack_a(!trans_b, B, ldb, j0, nc, p0, kc, NR, Bp);
}

/* ---- portable kernel: plain loops over a fixed-size accumulator; A sliver
   element (r, p) at a[r*rs + p*cs] (packed: rs 1, cs MR; in place NN: rs
   lda, cs 1; TN: rs 1, cs lda). ---- */
static void ppd__sgemm_micro_w(int kc, const float *PPD_RESTRICT a, size_t rs, size_t cs,
                               const float *PPD_RESTRICT Bp, float alpha, float bw, float *PPD_RESTRICT C, int ldc,
                               int mr, int nr, int w) {
    float acc[PPD__GEMM_MR][PPD__GEMM_NR];
    int p, i, j;
    for (i = 0; i < PPD__GEMM_MR; i++)
        for (j = 0; j < PPD__GEMM_NR; j++) acc[i][j] = 0.0f;
    for (p = 0; p < kc; p++) {
        const float *b = Bp + (size_t)p * PPD__GEMM_NR;
        for (i = 0; i < PPD__GEMM_MR; i++) {
            float ai = a[(size_t)i * rs + (size_t)p * cs];
            for (j = 0; j < w; j++) acc[i][j] = PPD__GEMM_FMA(ai, b[j], acc[i][j]);
        }
    }
    for (i = 0; i < mr; i++) {
        float *c = C + (size_t)i * ldc;
        if (bw == 0.0f) for (j = 0; j < nr; j++) c[j] = alpha * acc[i][j];
        else if (bw == 1.0f) for (j = 0; j < nr; j++) c[j] = alpha * acc[i][j] + c[j];
        else for (j = 0; j < nr; j++) c[j] = PPD__GEMM_FMA(bw, c[j], alpha * acc[i][j]);
    }
}
static void ppd__sgemm_micro_c(PPD__MICRO_ARGS) {
    ppd__sgemm_micro_w(kc, a, rs, cs, Bp, alpha, bw, C, ldc, mr, nr, PPD__GEMM_NR);
}
static void ppd__sgemm_micro_c_half(PPD__MICRO_ARGS) {
    ppd__sgemm_micro_w(kc, a, rs, cs, Bp, alpha, bw, C, ldc, mr, nr, PPD__GEMM_NR / 2);
}

/* Write-back of one C row from a vector kernel's accumulators, the same for
   every ISA (VT: its vector type of W floats, and its set1 / mul / add /
   fused multiply-add / unaligned load / store): C row (nr <= W nv live
   columns) = alpha * acc + bw * C. bw == 0 never reads C (NaN there is
   overwritten), bw == 1 adds, else fma(bw, C, .). A ragged row goes through
   tmp with the same instructions (same bits). */
#define PPD__SGEMM_ROW_BODY(VT, W, SET1, MUL, ADD, FMADD, LOADU, STOREU)              \
    VT va = SET1(alpha), vb = SET1(bw);                                               \
    float tmp[2 * (W)];                                                               \
    float *d = nr == (W) * nv ? c : tmp;                                              \
    int j;                                                                            \
    if (d == tmp && bw != 0.0f) for (j = 0; j < nr; j++) tmp[j] = c[j];               \
    for (j = 0; j < nv; j++) {                                                        \
        VT x = MUL(va, acc[j]);                                                       \
        if (bw == 1.0f) x = ADD(x, LOADU(d + (W) * j));                               \
        else if (bw != 0.0f) x = FMADD(vb, LOADU(d + (W) * j), x);                    \
        STOREU(d + (W) * j, x);                                                       \
    }                                                                                 \
    if (d == tmp) for (j = 0; j < nr; j++) c[j] = tmp[j];

#ifdef PPD__GEMM_X86
/* ---- AVX2 + FMA: 6 x 16 ---- */
/* The x86 row functions: P the intrinsic prefix (_mm256 / _mm512), V its vector type. */
#define PPD__SGEMM_ROW_X86(name, TGT, V, P, W)                                                        \
    TGT static inline void name(const V *acc, int nv, float alpha, float bw, float *PPD_RESTRICT c, int nr) { \
        PPD__SGEMM_ROW_BODY(V, W, P##_set1_ps, P##_mul_ps, P##_add_ps, P##_fmadd_ps, P##_loadu_ps, P##_storeu_ps) \
    }
PPD__SGEMM_ROW_X86(ppd__sgemm_row_avx2, PPD__TGT_AVX2, __m256, _mm256, 8)

PPD__TGT_AVX2 static void ppd__sgemm_micro_avx2(PPD__MICRO_ARGS) {
    __m256 acc[12];
    __m256 c00 = _mm256_setzero_ps(), c01 = c00, c10 = c00, c11 = c00, c20 = c00, c21 = c00;
    __m256 c30 = c00, c31 = c00, c40 = c00, c41 = c00, c50 = c00, c51 = c00;
    const float *a0 = a, *a1 = a + rs, *a2 = a + 2 * rs, *a3 = a + 3 * rs, *a4 = a + 4 * rs, *a5 = a + 5 * rs;
    const float *b = Bp;
    size_t o = 0;
    int p, i;
    for (p = 0; p < kc; p++, o += cs, b += 16) {
        __m256 b0 = _mm256_loadu_ps(b), b1 = _mm256_loadu_ps(b + 8), x;
        x = _mm256_broadcast_ss(a0 + o); c00 = _mm256_fmadd_ps(x, b0, c00); c01 = _mm256_fmadd_ps(x, b1, c01);
        x = _mm256_broadcast_ss(a1 + o); c10 = _mm256_fmadd_ps(x, b0, c10); c11 = _mm256_fmadd_ps(x, b1, c11);
        x = _mm256_broadcast_ss(a2 + o); c20 = _mm256_fmadd_ps(x, b0, c20); c21 = _mm256_fmadd_ps(x, b1, c21);
        x = _mm256_broadcast_ss(a3 + o); c30 = _mm256_fmadd_ps(x, b0, c30); c31 = _mm256_fmadd_ps(x, b1, c31);
        x = _mm256_broadcast_ss(a4 + o); c40 = _mm256_fmadd_ps(x, b0, c40); c41 = _mm256_fmadd_ps(x, b1, c41);
        x = _mm256_broadcast_ss(a5 + o); c50 = _mm256_fmadd_ps(x, b0, c50); c51 = _mm256_fmadd_ps(x, b1, c51);
    }
    acc[0] = c00; acc[1] = c01; acc[2] = c10; acc[3] = c11; acc[4] = c20; acc[5] = c21;
    acc[6] = c30; acc[7] = c31; acc[8] = c40; acc[9] = c41; acc[10] = c50; acc[11] = c51;
    for (i = 0; i < mr; i++) ppd__sgemm_row_avx2(acc + 2 * i, 2, alpha, bw, C + (size_t)i * ldc, nr);
}

/* nr <= 8 live columns (N = 9 or 18 edges): 6 x 8. */
PPD__TGT_AVX2 static void ppd__sgemm_micro_avx2_half(PPD__MICRO_ARGS) {
    __m256 acc[6];
    __m256 c0 = _mm256_setzero_ps(), c1 = c0, c2 = c0, c3 = c0, c4 = c0, c5 = c0;
    const float *a0 = a, *a1 = a + rs, *a2 = a + 2 * rs, *a3 = a + 3 * rs, *a4 = a + 4 * rs, *a5 = a + 5 * rs;
    const float *b = Bp;
    size_t o = 0;
    int p, i;
    for (p = 0; p < kc; p++, o += cs, b += 16) {
        __m256 b0 = _mm256_loadu_ps(b);
        c0 = _mm256_fmadd_ps(_mm256_broadcast_ss(a0 + o), b0, c0);
        c1 = _mm256_fmadd_ps(_mm256_broadcast_ss(a1 + o), b0, c1);
        c2 = _mm256_fmadd_ps(_mm256_broadcast_ss(a2 + o), b0, c2);
        c3 = _mm256_fmadd_ps(_mm256_broadcast_ss(a3 + o), b0, c3);
        c4 = _mm256_fmadd_ps(_mm256_broadcast_ss(a4 + o), b0, c4);
        c5 = _mm256_fmadd_ps(_mm256_broadcast_ss(a5 + o), b0, c5);
    }
    acc[0] = c0; acc[1] = c1; acc[2] = c2; acc[3] = c3; acc[4] = c4; acc[5] = c5;
    for (i = 0; i < mr; i++) ppd__sgemm_row_avx2(acc + i, 1, alpha, bw, C + (size_t)i * ldc, nr);
}

/* nr <= 8 live columns, 12 rows (two 6-row slivers read in place): a 6 x 8
   tile has 6 FMA chains, fewer than the FMA latency x pipes (8) needs, so
   the narrow edge of N = 18 (16 + 2) ran at half rate; 12 chains do not. */
PPD__TGT_AVX2 static void ppd__sgemm_micro_avx2_half12(PPD__MICRO_ARGS) {
    __m256 acc[12];
    __m256 c0 = _mm256_setzero_ps(), c1 = c0, c2 = c0, c3 = c0, c4 = c0, c5 = c0;
    __m256 c6 = c0, c7 = c0, c8 = c0, c9 = c0, c10 = c0, c11 = c0;
    const float *a0 = a, *a3 = a + 3 * rs, *a6 = a + 6 * rs, *a9 = a + 9 * rs;
    const float *b = Bp;
    size_t o = 0;
    int p, i;
    for (p = 0; p < kc; p++, o += cs, b += 16) {
        __m256 b0 = _mm256_loadu_ps(b);
        c0 = _mm256_fmadd_ps(_mm256_broadcast_ss(a0 + o), b0, c0);
        c1 = _mm256_fmadd_ps(_mm256_broadcast_ss(a0 + rs + o), b0, c1);
        c2 = _mm256_fmadd_ps(_mm256_broadcast_ss(a0 + 2 * rs + o), b0, c2);
        c3 = _mm256_fmadd_ps(_mm256_broadcast_ss(a3 + o), b0, c3);
        c4 = _mm256_fmadd_ps(_mm256_broadcast_ss(a3 + rs + o), b0, c4);
        c5 = _mm256_fmadd_ps(_mm256_broadcast_ss(a3 + 2 * rs + o), b0, c5);
        c6 = _mm256_fmadd_ps(_mm256_broadcast_ss(a6 + o), b0, c6);
        c7 = _mm256_fmadd_ps(_mm256_broadcast_ss(a6 + rs + o), b0, c7);
        c8 = _mm256_fmadd_ps(_mm256_broadcast_ss(a6 + 2 * rs + o), b0, c8);
        c9 = _mm256_fmadd_ps(_mm256_broadcast_ss(a9 + o), b0, c9);
        c10 = _mm256_fmadd_ps(_mm256_broadcast_ss(a9 + rs + o), b0, c10);
        c11 = _mm256_fmadd_ps(_mm256_broadcast_ss(a9 + 2 * rs + o), b0, c11);
    }
    acc[0] = c0; acc[1] = c1; acc[2] = c2; acc[3] = c3; acc[4] = c4; acc[5] = c5;
    acc[6] = c6; acc[7] = c7; acc[8] = c8; acc[9] = c9; acc[10] = c10; acc[11] = c11;
    for (i = 0; i < mr; i++) ppd__sgemm_row_avx2(acc + i, 1, alpha, bw, C + (size_t)i * ldc, nr);
}

/* ---- AVX-512F: 8 x 32 ---- */
/* the 8 rows of an A sliver (element (r, p) at a[r*rs + p*cs]) */
#define PPD__SGEMM_A8_ROWS                                                     \
    const float *a0 = a, *a1 = a + rs, *a2 = a + 2 * rs, *a3 = a + 3 * rs,     \
                *a4 = a + 4 * rs, *a5 = a + 5 * rs, *a6 = a + 6 * rs, *a7 = a + 7 * rs
PPD__SGEMM_ROW_X86(ppd__sgemm_row_avx512, PPD__TGT_AVX512, __m512, _mm512, 16)

PPD__TGT_AVX512 static void ppd__sgemm_micro_avx512(PPD__MICRO_ARGS) {
    __m512 acc[16];
    __m512 c00 = _mm512_setzero_ps(), c01 = c00, c10 = c00, c11 = c00, c20 = c00, c21 = c00, c30 = c00, c31 = c00;
    __m512 c40 = c00, c41 = c00, c50 = c00, c51 = c00, c60 = c00, c61 = c00, c70 = c00, c71 = c00;
    PPD__SGEMM_A8_ROWS;
    size_t o = 0;
    int p, i;
    for (p = 0; p < kc; p++, o += cs) {
        __m512 b0 = _mm512_loadu_ps(Bp + (size_t)p * 32);
        __m512 b1 = _mm512_loadu_ps(Bp + (size_t)p * 32 + 16);
        __m512 x;
        x = _mm512_set1_ps(a0[o]); c00 = _mm512_fmadd_ps(x, b0, c00); c01 = _mm512_fmadd_ps(x, b1, c01);
        x = _mm512_set1_ps(a1[o]); c10 = _mm512_fmadd_ps(x, b0, c10); c11 = _mm512_fmadd_ps(x, b1, c11);
        x = _mm512_set1_ps(a2[o]); c20 = _mm512_fmadd_ps(x, b0, c20); c21 = _mm512_fmadd_ps(x, b1, c21);
        x = _mm512_set1_ps(a3[o]); c30 = _mm512_fmadd_ps(x, b0, c30); c31 = _mm512_fmadd_ps(x, b1, c31);
        x = _mm512_set1_ps(a4[o]); c40 = _mm512_fmadd_ps(x, b0, c40); c41 = _mm512_fmadd_ps(x, b1, c41);
        x = _mm512_set1_ps(a5[o]); c50 = _mm512_fmadd_ps(x, b0, c50); c51 = _mm512_fmadd_ps(x, b1, c51);
        x = _mm512_set1_ps(a6[o]); c60 = _mm512_fmadd_ps(x, b0, c60); c61 = _mm512_fmadd_ps(x, b1, c61);
        x = _mm512_set1_ps(a7[o]); c70 = _mm512_fmadd_ps(x, b0, c70); c71 = _mm512_fmadd_ps(x, b1, c71);
    }
    acc[0] = c00; acc[1] = c01; acc[2] = c10; acc[3] = c11; acc[4] = c20; acc[5] = c21; acc[6] = c30; acc[7] = c31;
    acc[8] = c40; acc[9] = c41; acc[10] = c50; acc[11] = c51; acc[12] = c60; acc[13] = c61; acc[14] = c70; acc[15] = c71;
    for (i = 0; i < mr; i++) ppd__sgemm_row_avx512(acc + 2 * i, 2, alpha, bw, C + (size_t)i * ldc, nr);
}

/* nr <= 16 live columns (N = 80 is 2.5 slivers; N = 18 or 9 fit in one half). */
PPD__TGT_AVX512 static void ppd__sgemm_micro_avx512_half(PPD__MICRO_ARGS) {
    __m512 acc[8];
    __m512 c0 = _mm512_setzero_ps(), c1 = c0, c2 = c0, c3 = c0, c4 = c0, c5 = c0, c6 = c0, c7 = c0;
    PPD__SGEMM_A8_ROWS;
    size_t o = 0;
    int p, i;
    for (p = 0; p < kc; p++, o += cs) {
        __m512 b0 = _mm512_loadu_ps(Bp + (size_t)p * 32);
        c0 = _mm512_fmadd_ps(_mm512_set1_ps(a0[o]), b0, c0); c1 = _mm512_fmadd_ps(_mm512_set1_ps(a1[o]), b0, c1);
        c2 = _mm512_fmadd_ps(_mm512_set1_ps(a2[o]), b0, c2); c3 = _mm512_fmadd_ps(_mm512_set1_ps(a3[o]), b0, c3);
        c4 = _mm512_fmadd_ps(_mm512_set1_ps(a4[o]), b0, c4); c5 = _mm512_fmadd_ps(_mm512_set1_ps(a5[o]), b0, c5);
        c6 = _mm512_fmadd_ps(_mm512_set1_ps(a6[o]), b0, c6); c7 = _mm512_fmadd_ps(_mm512_set1_ps(a7[o]), b0, c7);
    }
    acc[0] = c0; acc[1] = c1; acc[2] = c2; acc[3] = c3; acc[4] = c4; acc[5] = c5; acc[6] = c6; acc[7] = c7;
    for (i = 0; i < mr; i++) ppd__sgemm_row_avx512(acc + i, 1, alpha, bw, C + (size_t)i * ldc, nr);
}
#undef PPD__SGEMM_ROW_X86
#undef PPD__SGEMM_A8_ROWS
#endif /* PPD__GEMM_X86 */

#ifdef PPD__GEMM_NEON
/* ---- AArch64 NEON: 8 x 8 ---- */
#define PPD__NEON_FMADD(a, b, c) vfmaq_f32((c), (a), (b))   /* a * b + c, one rounding */
static inline void ppd__sgemm_row_neon(const float32x4_t *acc, int nv, float alpha, float bw,
                                       float *PPD_RESTRICT c, int nr) {
    PPD__SGEMM_ROW_BODY(float32x4_t, 4, vdupq_n_f32, vmulq_f32, vaddq_f32, PPD__NEON_FMADD, vld1q_f32, vst1q_f32)
}
static void ppd__sgemm_micro_neon_w(int kc, const float *PPD_RESTRICT a, size_t rs, size_t cs,
                                    const float *PPD_RESTRICT Bp, float alpha, float bw, float *PPD_RESTRICT C,
                                    int ldc, int mr, int nr, int nv) {
    float32x4_t acc[16];
    int p, i;
    size_t o = 0;
    for (i = 0; i < 16; i++) acc[i] = vdupq_n_f32(0.0f);
    for (p = 0; p < kc; p++, o += cs) {
        float32x4_t b0 = vld1q_f32(Bp + (size_t)p * 8), b1 = vld1q_f32(Bp + (size_t)p * 8 + 4);
        for (i = 0; i < 8; i++) {
            float32x4_t x = vdupq_n_f32(a[(size_t)i * rs + o]);
            acc[2 * i] = vfmaq_f32(acc[2 * i], x, b0);
            if (nv == 2) acc[2 * i + 1] = vfmaq_f32(acc[2 * i + 1], x, b1);
        }
    }
    for (i = 0; i < mr; i++) {
        float32x4_t t[2];
        t[0] = acc[2 * i]; t[1] = acc[2 * i + 1];
        ppd__sgemm_row_neon(t, nv, alpha, bw, C + (size_t)i * ldc, nr);
    }
}
static void ppd__sgemm_micro_neon(PPD__MICRO_ARGS) {
    ppd__sgemm_micro_neon_w(kc, a, rs, cs, Bp, alpha, bw, C, ldc, mr, nr, 2);
}
static void ppd__sgemm_micro_neon_half(PPD__MICRO_ARGS) {
    ppd__sgemm_micro_neon_w(kc, a, rs, cs, Bp, alpha, bw, C, ldc, mr, nr, 1);
}
#endif /* PPD__GEMM_NEON */

/* ---- dispatch ---- */
PPD_API int ppd_gemm_kernel_supported(ppd_gemm_kernel k) {
    switch (k) {
    case PPD_GEMM_AUTO: case PPD_GEMM_PORTABLE: return 1;
#ifdef PPD__GEMM_X86
    case PPD_GEMM_AVX2: return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
    case PPD_GEMM_AVX512: return __builtin_cpu_supports("avx512f") != 0;   /* a flag mask, not 0/1 */
#endif
#ifdef PPD__GEMM_NEON
    case PPD_GEMM_NEON: return 1;
#endif
    default: return 0;
    }
}

/* The best kernel this CPU runs (a few cpuid-derived flag tests, cheap
   enough to repeat per call; nothing is cached, so no global state). */
PPD_API ppd_gemm_kernel ppd_gemm_kernel_best(void) {
#ifdef PPD_USE_OPENBLAS
    return PPD_GEMM_OPENBLAS;
#else
    if (ppd_gemm_kernel_supported(PPD_GEMM_AVX512)) return PPD_GEMM_AVX512;
    if (ppd_gemm_kernel_supported(PPD_GEMM_AVX2)) return PPD_GEMM_AVX2;
    if (ppd_gemm_kernel_supported(PPD_GEMM_NEON)) return PPD_GEMM_NEON;
    return PPD_GEMM_PORTABLE;
#endif
}

PPD_API const char *ppd_gemm_kernel_str(ppd_gemm_kernel k) {
    switch (k) {
    case PPD_GEMM_AUTO: return "auto";
    case PPD_GEMM_PORTABLE: return "portable";
    case PPD_GEMM_AVX2: return "avx2";
    case PPD_GEMM_AVX512: return "avx512";
    case PPD_GEMM_NEON: return "neon";
    case PPD_GEMM_OPENBLAS: return "openblas";
    default: return "?";
    }
}

PPD_API const char *ppd_gemm_kernel_name(void) { return ppd_gemm_kernel_str(ppd_gemm_kernel_best()); }

/* Fill *kern for k (AUTO = best); 0 when k is not available here. */
PPD__PRIVATE int ppd__gemm_kern_get(ppd_gemm_kernel k, ppd__gemm_kern *kern) {
    if (k == PPD_GEMM_AUTO) k = ppd_gemm_kernel_best();
    if (k == PPD_GEMM_OPENBLAS || !ppd_gemm_kernel_supported(k)) return 0;
    kern->id = PPD_GEMM_PORTABLE; kern->mr = PPD__GEMM_MR; kern->nr = PPD__GEMM_NR; kern->avx = 0;
    kern->full = ppd__sgemm_micro_c; kern->half = ppd__sgemm_micro_c_half; kern->half2 = NULL;
#ifdef PPD__GEMM_X86
    kern->avx = __builtin_cpu_supports("avx");
    if (k == PPD_GEMM_AVX2) {
        kern->id = k; kern->mr = 6; kern->nr = 16;
        kern->full = ppd__sgemm_micro_avx2; kern->half = ppd__sgemm_micro_avx2_half;
        kern->half2 = ppd__sgemm_micro_avx2_half12;
    } else if (k == PPD_GEMM_AVX512) {
        kern->id = k; kern->mr = 8; kern->nr = 32;
        kern->full = ppd__sgemm_micro_avx512; kern->half = ppd__sgemm_micro_avx512_half;
    }
#endif
#ifdef PPD__GEMM_NEON
    if (k == PPD_GEMM_NEON) {
        kern->id = k; kern->mr = 8; kern->nr = 8;
        kern->full = ppd__sgemm_micro_neon; kern->half = ppd__sgemm_micro_neon_half;
    }
#endif
    return 1;
}

/* Serial blocked kernel (K > 0); beta is applied by the first K slab's store. */
static void ppd__sgemm_blocked(const ppd__gemm_kern *kn, int trans_a, int trans_b, int M, int N, int K, float alpha,
                               const float *A, int lda, const float *B, int ldb, float beta,
                               float *C, int ldc, float *Bp, float *Ap) {
    int jc, pc, ic, jr, ir, MR = kn->mr, NR = kn->nr, MC = PPD__GEMM_MC / kn->mr * kn->mr;
    for (jc = 0; jc < N; jc += PPD__GEMM_NC) {
        int nc = PPD__MIN(PPD__GEMM_NC, N - jc);
        for (pc = 0; pc < K; pc += PPD__GEMM_KC) {
            int kc = PPD__MIN(PPD__GEMM_KC, K - pc);
            float bw = pc == 0 ? beta : 1.0f;   /* beta folded into the first slab's store */
            ppd__sgemm_pack_b(trans_b, B, ldb, pc, kc, jc, nc, NR, kn->avx, Bp);
            for (ic = 0; ic < M; ic += MC) {
                int mc = PPD__MIN(MC, M - ic);
                int full = mc / MR * MR;
                /* Full A slivers are read in place; only a ragged last one is
                   packed (zero padded) so the kernel never reads past A. */
                if (full < mc) ppd__sgemm_pack_a(trans_a, A, lda, ic + full, mc - full, pc, kc, MR, Ap);
                for (jr = 0; jr < nc; jr += NR) {
                    int nr = PPD__MIN(NR, nc - jr);
                    const float *bp = Bp + (size_t)jr * kc;
                    for (ir = 0; ir < mc; ir += MR) {
                        int mr = PPD__MIN(MR, mc - ir), two = nr <= NR / 2 && kn->half2 && ir + 2 * MR <= full;
                        float *c = C + (size_t)(ic + ir) * ldc + (jc + jr);
                        const float *a;
                        size_t rs, cs;
                        if (ir < full) {
                            a = trans_a ? A + (size_t)pc * lda + (ic + ir) : A + (size_t)(ic + ir) * lda + pc;
                            rs = trans_a ? 1 : (size_t)lda;
                            cs = trans_a ? (size_t)lda : 1;
                        } else {
                            a = Ap; rs = 1; cs = (size_t)MR;
                        }
                        if (two) { kn->half2(kc, a, rs, cs, bp, alpha, bw, c, ldc, 2 * MR, nr); ir += MR; }
                        else if (nr <= NR / 2) kn->half(kc, a, rs, cs, bp, alpha, bw, c, ldc, mr, nr);
                        else kn->full(kc, a, rs, cs, bp, alpha, bw, c, ldc, mr, nr);
                    }
                }
            }
        }
    }
}

/* Workspace for an (M, N, K) problem: packed B slab, then one packed A
   sliver, plus 16 floats of slack for 64-byte alignment (sized for the
   largest tile, so it fits every kernel). */
static size_t ppd__sgemm_ws_one(int M, int N, int K, size_t *nb) {
    size_t kc = (size_t)PPD__MIN(PPD__GEMM_KC, K);
    size_t nc = (size_t)PPD__MIN(PPD__GEMM_NC, ((N + PPD__GEMM_NR - 1) / PPD__GEMM_NR) * PPD__GEMM_NR);
    size_t b = (kc * nc + 15) & ~(size_t)15;   /* keeps Ap 64-byte aligned after Bp */
    if (nb) *nb = b;
    if (K == 0 || (size_t)M * N * K <= 512) return 0;   /* direct loop, no packing */
    return b + kc * PPD__GEMM_MR + 16;                  /* + one ragged A sliver */
}

PPD__PRIVATE ppd_status ppd__sgemm_serial(const ppd__gemm_kern *kn, int trans_a, int trans_b, int M, int N, int K,
                                    float alpha, const float *A, int lda, const float *B, int ldb, float beta,
                                    float *C, int ldc, float *ws) {
    float *own = NULL, *Bp;
    size_t nb, need;
    if (K == 0 || alpha == 0.0f || (size_t)M * N * K <= 512) ppd__sgemm_scale_c(M, N, beta, C, ldc);
    if (K == 0 || alpha == 0.0f) return PPD_OK;
    if ((size_t)M * N * K <= 512) {
        /* Tiny: a direct loop beats packing. */
        int i, j, p;
        for (i = 0; i < M; i++)
            for (j = 0; j < N; j++) {
                float s = 0.0f;
                for (p = 0; p < K; p++) {
                    float a = trans_a ? A[(size_t)p * lda + i] : A[(size_t)i * lda + p];
                    float b = trans_b ? B[(size_t)j * ldb + p] : B[(size_t)p * ldb + j];
                    s += a * b;
                }
                C[(size_t)i * ldc + j] += alpha * s;
            }
        return PPD_OK;
    }
    need = ppd__sgemm_ws_one(M, N, K, &nb);
    if (!ws) {
        own = (float *)PPD_MALLOC(need * sizeof(float), NULL);
        if (!own) return PPD_ERR_OUT_OF_MEMORY;
        ws = own;
    }
    Bp = (float *)(((uintptr_t)ws + 63) & ~(uintptr_t)63);   /* 64-byte align the panels */
    ppd__sgemm_blocked(kn, trans_a, trans_b, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc, Bp, Bp + nb);
    if (own) PPD_FREE(own, NULL);
    return PPD_OK;
}

/* ---- adaptive team size for loops over fixed chunks ----
   The encoder, the flow and a split GEMM cut their work into chunks fixed by the requested
   thread count (that fixes every summation order) and run the chunks in an
   OpenMP loop. On a machine whose other core is busy, the barrier at the end
   of each region waits for a thread that may not get a core for a scheduler
   tick, and 2 threads become slower than 1. Running the same chunks with a
   team of 1 gives the same bits, so the team size can follow the measured
   speed: the region's wall time per unit of work is tracked for 1 and for n
   threads (exponential average), n is used when it is 1.25x faster, and the other is
   re-measured every 16th call (every 64th / 256th when it was over 1.5x /
   3x slower).
   The state lives in the caller's workspace (a GEMM's: its first floats),
   or in an object several
   threads may use at once (a flow's log_prob and sampling): it is read and
   written with OpenMP atomics, so concurrent callers never race; a lost
   update only changes which team runs next. */
typedef struct ppd__team { long calls; double per[2]; } ppd__team;   /* per: s/unit, team 1 | n; 0 unmeasured */

PPD__PRIVATE int ppd__team_size(ppd__team *t, int nth) {
#if defined(_OPENMP)
    int best;
    long c;
    double p0, p1;
    if (nth <= 1) return 1;
    PPD__OMP(omp atomic capture)
    c = ++t->calls;
    PPD__OMP(omp atomic read)
    p0 = t->per[0];
    PPD__OMP(omp atomic read)
    p1 = t->per[1];
    if (!(p1 > 0.0)) return nth;   /* unmeasured (0), or not a time at all */
    if (!(p0 > 0.0)) return 1;
    /* n must be 1.25x faster: when other sessions cap this process's CPU
       share (Linux autogroups), 1 and n threads get the same CPU, their
       times differ by noise, and a team of n only adds barrier waits and
       the CPU its spinning workers burn */
    best = p1 < 0.8 * p0 ? nth : 1;
    /* a probe of the loser costs (its slowdown - 1) calls' time, so a big
       loser is re-measured less often: every 16th call, every 64th beyond
       1.5x, every 256th beyond 3x (a team of n woken on a busy machine ran
       a flow step 3-7x slower than 1 thread). Each keeps the probes to a
       few per cent of the time. */
    {
        double r = best == 1 ? p1 / p0 : p0 / p1;
        long every = r > 3.0 ? 256 : r > 1.5 ? 64 : 16;
        if (c % every == 0) return best == 1 ? nth : 1;
    }
    return best;
#else
    (void)t; (void)nth;
    return 1;
#endif
}

PPD__PRIVATE double ppd__team_clock(void) {
#if defined(_OPENMP)
    return omp_get_wtime();
#else
    return 0.0;
#endif
}

/* Record a region run by `team` threads over `work` units in `seconds`. */
PPD__PRIVATE void ppd__team_record(ppd__team *t, int team, double seconds, double work) {
    double x, old;
    int i = team > 1;
    if (!(work > 0.0) || !(seconds >= 0.0)) return;
    x = seconds / work;
    PPD__OMP(omp atomic read)
    old = t->per[i];
    x = old > 0.0 ? 0.75 * old + 0.25 * x : x;
    if (x == 0.0) x = 1e-300;   /* measured, if below the clock resolution */
    PPD__OMP(omp atomic write)
    t->per[i] = x;
}

/* How ppd_sgemm_mt_ws cuts the problem: `chunks` pieces of `step` rows
   (split over M) or columns (split over N), taken dynamically by `team`
   threads; chunks == 1 means serial. Only big problems are split (>= 64
   MFLOP, pieces of >= 16 MFLOP, ~0.2 ms of a core): a fork/join per small
   GEMM costs more than it gains, and on a loaded machine the worker's
   wake-up can take a scheduler tick. Pieces are handed out dynamically, so
   when the other core is busy the calling thread does most of the work
   instead of waiting for a slow half (the split never changes a bit).
   That is not enough on a loaded machine: the region's closing barrier
   still waits for the worker to be scheduled once, a few ms when other
   processes hold the cores (a 10000 x 80 x 80 product went from 1.3 to
   15 ms at load 9). So with a caller workspace the team is 1 or n by
   measurement (ppd__team, kept in the workspace's first floats behind a
   tag; a fresh or foreign workspace starts unmeasured). */
typedef struct ppd__gemm_hdr { uint64_t tag; ppd__team team; } ppd__gemm_hdr;
#define PPD__GEMM_HDR_TAG 0x7070645f67656d6dULL   /* "ppd_gemm" */
#define PPD__GEMM_HDR_FLOATS ((sizeof(ppd__gemm_hdr) + sizeof(float) - 1) / sizeof(float))

PPD__PRIVATE void ppd__sgemm_plan(int M, int N, int K, int n_threads, int *split_n, int *step, int *chunks, int *team) {
    int total, unit, want;
    double flop = 2.0 * M * (double)N * K;
    *split_n = N >= M;
    total = *split_n ? N : M;
    *step = total; *chunks = 1; *team = 1;
#if defined(_OPENMP) && !defined(PPD_USE_OPENBLAS)
    if (n_threads <= 1 || flop < 64.0e6) return;
    want = PPD__MIN(4 * n_threads, (int)(flop / 16.0e6));
    unit = *split_n ? PPD__GEMM_NR : 24;   /* 24: whole tiles of every kernel (mr 6 and 8) */
    *step = ((total + want - 1) / want + unit - 1) / unit * unit;
    *chunks = (total + *step - 1) / *step;
    *team = PPD__MIN(n_threads, *chunks);
#else
    (void)flop; (void)n_threads; (void)unit; (void)want;
#endif
}

PPD_API size_t ppd_sgemm_ws_floats(int M, int N, int K, int n_threads) {
    int split_n, step, chunks, team;
    if (M <= 0 || N <= 0 || K <= 0) return 0;
#ifdef PPD_USE_OPENBLAS
    (void)n_threads; (void)split_n; (void)step; (void)chunks; (void)team;
    return 0;
#else
    ppd__sgemm_plan(M, N, K, n_threads, &split_n, &step, &chunks, &team);
    if (chunks == 1) return ppd__sgemm_ws_one(M, N, K, NULL);
    return PPD__GEMM_HDR_FLOATS +
           (size_t)team * (split_n ? ppd__sgemm_ws_one(M, step, K, NULL) : ppd__sgemm_ws_one(step, N, K, NULL));
#endif
}

PPD_API size_t ppd_sgemm_ws_max_floats(int n_threads) {
    size_t one = (size_t)PPD__GEMM_KC * PPD__GEMM_NC + (size_t)PPD__GEMM_KC * PPD__GEMM_MR + 32;
#ifdef PPD_USE_OPENBLAS
    (void)n_threads; (void)one;
    return 0;
#else
    return n_threads > 1 ? PPD__GEMM_HDR_FLOATS + one * (size_t)n_threads : one;
#endif
}

PPD_API ppd_status ppd_sgemm_kernel_mt_ws(ppd_gemm_kernel kernel, int trans_a, int trans_b, int M, int N, int K,
                                          float alpha, const float *A, int lda,
                                          const float *B, int ldb,
                                          float beta, float *C, int ldc, int n_threads,
                                          float *ws, size_t ws_floats) {
    ppd_status s = ppd__sgemm_check(trans_a, trans_b, M, N, K, A, lda, B, ldb, C, ldc);
    int chunks, split_n, c, step, total, team, bad = 0;
    size_t per;
    float *own = NULL;
    ppd__gemm_kern kn;
    ppd__gemm_hdr hdr;
    double t0 = 0.0;
    int adapt = ws != NULL;
    memset(&hdr, 0, sizeof hdr);
    if (s != PPD_OK) return s;
#ifdef PPD_USE_OPENBLAS
    (void)n_threads; (void)ws; (void)ws_floats; (void)chunks; (void)split_n; (void)c; (void)step;
    (void)total; (void)team; (void)bad; (void)per; (void)own; (void)kn; (void)hdr; (void)t0; (void)adapt;
    if (kernel != PPD_GEMM_AUTO && kernel != PPD_GEMM_OPENBLAS) return PPD_ERR_UNSUPPORTED;
    if (M == 0 || N == 0) return PPD_OK;
    if (K == 0) { ppd__sgemm_scale_c(M, N, beta, C, ldc); return PPD_OK; }
    if (beta == 0.0f) ppd__sgemm_scale_c(M, N, 0.0f, C, ldc); /* beta 0 overwrites NaN */
    cblas_sgemm(CblasRowMajor, trans_a ? CblasTrans : CblasNoTrans,
                trans_b ? CblasTrans : CblasNoTrans, M, N, K, alpha, A, lda, B, ldb,
                beta, C, ldc);
    return PPD_OK;
#else
    if (!ppd__gemm_kern_get(kernel, &kn)) return PPD_ERR_UNSUPPORTED;
    if (M == 0 || N == 0) return PPD_OK;
    if (ws && ws_floats < ppd_sgemm_ws_floats(M, N, K, n_threads)) return PPD_ERR_INVALID_ARG;
    ppd__sgemm_plan(M, N, K, n_threads, &split_n, &step, &chunks, &team);
    if (chunks == 1) return ppd__sgemm_serial(&kn, trans_a, trans_b, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc, ws);
    total = split_n ? N : M;
    per = split_n ? ppd__sgemm_ws_one(M, step, K, NULL) : ppd__sgemm_ws_one(step, N, K, NULL);
    if (!ws && per) {
        /* One block for all chunks, taken by the calling thread: malloc in the
           workers would come from per-thread arenas that glibc trims (fresh
           page faults and TLB shootdowns on every call). */
        own = (float *)PPD_MALLOC((size_t)team * per * sizeof(float), NULL);
        if (!own) return PPD_ERR_OUT_OF_MEMORY;
    }
    if (adapt) {   /* the measured team (memcpy: ws need not be 8-byte aligned) */
        memcpy(&hdr, ws, sizeof hdr);
        if (hdr.tag != PPD__GEMM_HDR_TAG) { memset(&hdr, 0, sizeof hdr); hdr.tag = PPD__GEMM_HDR_TAG; }
        team = ppd__team_size(&hdr.team, team);
        ws += PPD__GEMM_HDR_FLOATS;
    } else ws = own;
    t0 = ppd__team_clock();
    /* Each C element is summed in the same order whatever the split or the
       thread that takes a piece, so any thread count gives the same bits. */
    PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1) reduction(max:bad))
    for (c = 0; c < chunks; c++) {
        int lo = c * step, len = PPD__MIN(step, total - lo), r;
        float *w = ws ? ws + (size_t)PPD__GEMM_TID() * per : NULL;   /* one panel per thread */
        if (split_n)
            r = (int)ppd__sgemm_serial(&kn, trans_a, trans_b, M, len, K, alpha, A, lda,
                                       trans_b ? B + (size_t)lo * ldb : B + lo, ldb, beta, C + lo, ldc, w);
        else
            r = (int)ppd__sgemm_serial(&kn, trans_a, trans_b, len, N, K, alpha,
                                       trans_a ? A + lo : A + (size_t)lo * lda, lda, B, ldb, beta,
                                       C + (size_t)lo * ldc, ldc, w);
        if (r > bad) bad = r;
    }
    if (adapt) {
        ppd__team_record(&hdr.team, team, ppd__team_clock() - t0, 2.0 * M * (double)N * K);
        memcpy(ws - PPD__GEMM_HDR_FLOATS, &hdr, sizeof hdr);
    }
    if (own) PPD_FREE(own, NULL);
    return (ppd_status)bad;
#endif
}

PPD_API ppd_status ppd_sgemm_mt_ws(int trans_a, int trans_b, int M, int N, int K,
                                   float alpha, const float *A, int lda,
                                   const float *B, int ldb,
                                   float beta, float *C, int ldc, int n_threads,
                                   float *ws, size_t ws_floats) {
    return ppd_sgemm_kernel_mt_ws(PPD_GEMM_AUTO, trans_a, trans_b, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc,
                                  n_threads, ws, ws_floats);
}

PPD_API ppd_status ppd_sgemm(int trans_a, int trans_b, int M, int N, int K,
                             float alpha, const float *A, int lda,
                             const float *B, int ldb,
                             float beta, float *C, int ldc) {
    return ppd_sgemm_mt_ws(trans_a, trans_b, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc, 1, NULL, 0);
}

PPD_API ppd_status ppd_sgemm_mt(int trans_a, int trans_b, int M, int N, int K,
                                float alpha, const float *A, int lda,
                                const float *B, int ldb,
                                float beta, float *C, int ldc, int n_threads) {
    return ppd_sgemm_mt_ws(trans_a, trans_b, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc, n_threads, NULL, 0);
}


/* =========================================================================
   >>ad (implementation)
   =========================================================================
   Arena: one malloc'd block, bump-allocated in 64-byte aligned pieces.
   Every op: check the sticky error, validate shapes, allocate the output
   (and its gradient when an input has one and the tape records), compute,
   and push a node whose backward kernel ADDS into the inputs' gradients.
   Op caches (argmax, norm stats, im2col scratch) are taken in the forward
   pass, so backward never allocates.                                      */

#define PPD__AD_ALIGN 64

static ppd_status ppd__ad_fail(ppd_ad_tape *t, ppd_status s, const char *fmt, ...) PPD__PRINTF(3, 4);
static ppd_status ppd__ad_fail(ppd_ad_tape *t, ppd_status s, const char *fmt, ...) {
    if (t->err.status == PPD_OK) {
        va_list ap;
        t->err.status = s;
        va_start(ap, fmt);
        vsnprintf(t->err.msg, sizeof t->err.msg, fmt, ap);
        va_end(ap);
    }
    return t->err.status;
}

static void *ppd__ad_bump(ppd_ad_tape *t, size_t bytes, const char *what) {
    uintptr_t base = (uintptr_t)t->arena;
    uintptr_t cur = base + t->used;
    size_t off = (size_t)(((cur + (PPD__AD_ALIGN - 1)) & ~(uintptr_t)(PPD__AD_ALIGN - 1)) - base);
    if (t->err.status != PPD_OK) return NULL;
    if (off > t->cap || bytes > t->cap - off) {
        ppd__ad_fail(t, PPD_ERR_ARENA_FULL,
                     "ad: arena full in %s: need %lu bytes, %lu of %lu used (raise ppd_ad_desc.arena_bytes)",
                     what, (unsigned long)bytes, (unsigned long)t->used, (unsigned long)t->cap);
        return NULL;
    }
    t->used = off + bytes;
    if (t->used > t->high_water) t->high_water = t->used;
    return t->arena + off;
}

static float *ppd__ad_floats(ppd_ad_tape *t, size_t n, int zero, const char *what) {
    float *p = (float *)ppd__ad_bump(t, n * sizeof(float), what);
    if (p && zero) memset(p, 0, n * sizeof(float));
    return p;
}

PPD_API ppd_status ppd_ad_tape_create(ppd_ad_tape *t, const ppd_ad_desc *desc) {
    ppd_ad_desc d;
    if (!t) return PPD_ERR_INVALID_ARG;
    memset(t, 0, sizeof *t);
    if (desc) d = *desc; else memset(&d, 0, sizeof d);
    if (d.arena_bytes == 0) d.arena_bytes = (size_t)64 << 20;
    if (d.max_nodes == 0) d.max_nodes = 4096;
    if (d.n_threads <= 0) d.n_threads = 1;
    if (d.max_nodes < 0)
        return ppd_err_set(&t->err, PPD_ERR_INVALID_ARG, "ad: max_nodes=%d must be >= 0", d.max_nodes);
    t->allocator = d.allocator;
    t->arena = (unsigned char *)ppd_malloc(&t->allocator, d.arena_bytes);
    t->nodes = (ppd_ad_node *)ppd_malloc(&t->allocator, (size_t)d.max_nodes * sizeof(ppd_ad_node));
    /* one packing panel per thread, so GEMM-backed ops never allocate */
    t->gemm_ws_n = ppd_sgemm_ws_max_floats(d.n_threads);
    t->gemm_ws = t->gemm_ws_n ? (float *)ppd_malloc(&t->allocator, t->gemm_ws_n * sizeof(float)) : NULL;
    if (!t->arena || !t->nodes || (t->gemm_ws_n && !t->gemm_ws)) {
        ppd_free(&t->allocator, t->arena);
        ppd_free(&t->allocator, t->nodes);
        ppd_free(&t->allocator, t->gemm_ws);
        t->arena = NULL; t->nodes = NULL; t->gemm_ws = NULL; t->gemm_ws_n = 0;
        return ppd_err_set(&t->err, PPD_ERR_OUT_OF_MEMORY, "ad: cannot allocate a %lu-byte arena",
                           (unsigned long)d.arena_bytes);
    }
    t->cap = d.arena_bytes;
    t->max_nodes = d.max_nodes;
    t->n_threads = d.n_threads;
    ppd_err_clear(&t->err);
    return PPD_OK;
}

PPD_API void ppd_ad_tape_destroy(ppd_ad_tape *t) {
    if (!t) return;
    ppd_free(&t->allocator, t->arena);
    ppd_free(&t->allocator, t->nodes);
    ppd_free(&t->allocator, t->gemm_ws);
    t->arena = NULL; t->nodes = NULL; t->gemm_ws = NULL; t->gemm_ws_n = 0;
    t->cap = t->used = 0;
    t->n_nodes = t->max_nodes = 0;
}

PPD_API void ppd_ad_tape_reset(ppd_ad_tape *t) {
    if (!t) return;
    t->used = 0;
    t->n_nodes = 0;
    ppd_err_clear(&t->err);
}

PPD_API void ppd_ad_set_no_grad(ppd_ad_tape *t, int no_grad) { if (t) t->no_grad = no_grad != 0; }

PPD_API const char *ppd_ad_message(const ppd_ad_tape *t) { return t ? t->err.msg : ""; }

PPD_API ppd_status ppd_ad_alloc(ppd_ad_tape *t, size_t n, float **out) {
    if (!t || !out) return PPD_ERR_INVALID_ARG;
    *out = NULL;
    if (t->err.status) return t->err.status;
    *out = ppd__ad_floats(t, n ? n : 1, 0, "ppd_ad_alloc");
    return t->err.status;
}

/* Validated shape -> element count; 0 on a bad shape (message set). */
static size_t ppd__ad_shape_size(ppd_ad_tape *t, int ndim, const int *shape, const char *what) {
    size_t n = 1;
    int i;
    if (ndim < 1 || ndim > PPD_AD_MAX_DIM || !shape) {
        ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: %s: ndim=%d, expected 1..%d", what, ndim, PPD_AD_MAX_DIM);
        return 0;
    }
    for (i = 0; i < ndim; i++) {
        if (shape[i] < 1) {
            ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: %s: shape[%d]=%d, expected >= 1", what, i, shape[i]);
            return 0;
        }
        n *= (size_t)shape[i];
    }
    return n;
}

/* Output tensor: data uninitialised (ops overwrite it), grad zeroed if asked. */
static ppd_tensor *ppd__ad_tensor(ppd_ad_tape *t, int ndim, const int *shape, int need_grad,
                                  const char *what) {
    ppd_tensor *x;
    size_t n = ppd__ad_shape_size(t, ndim, shape, what);
    int i;
    if (!n) return NULL;
    x = (ppd_tensor *)ppd__ad_bump(t, sizeof(ppd_tensor), what);
    if (!x) return NULL;
    x->data = ppd__ad_floats(t, n, 0, what);
    x->grad = NULL;
    if (need_grad && !t->no_grad) x->grad = ppd__ad_floats(t, n, 1, what);
    if (!x->data || (need_grad && !t->no_grad && !x->grad)) return NULL;
    x->ndim = ndim;
    for (i = 0; i < PPD_AD_MAX_DIM; i++) x->shape[i] = i < ndim ? shape[i] : 1;
    x->size = n;
    return x;
}

PPD_API ppd_status ppd_ad_leaf(ppd_ad_tape *t, float *data, float *grad, int ndim, const int *shape,
                               ppd_tensor **out) {
    ppd_tensor *x;
    size_t n;
    int i;
    if (!t || !out) return PPD_ERR_INVALID_ARG;
    *out = NULL;
    if (t->err.status) return t->err.status;
    if (!data) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: leaf: data is NULL");
    n = ppd__ad_shape_size(t, ndim, shape, "leaf");
    if (!n) return t->err.status;
    x = (ppd_tensor *)ppd__ad_bump(t, sizeof(ppd_tensor), "leaf");
    if (!x) return t->err.status;
    x->data = data;
    x->grad = t->no_grad ? NULL : grad;
    x->ndim = ndim;
    for (i = 0; i < PPD_AD_MAX_DIM; i++) x->shape[i] = i < ndim ? shape[i] : 1;
    x->size = n;
    *out = x;
    return PPD_OK;
}

PPD_API ppd_status ppd_ad_new(ppd_ad_tape *t, int ndim, const int *shape, int need_grad, ppd_tensor **out) {
    ppd_tensor *x;
    if (!t || !out) return PPD_ERR_INVALID_ARG;
    *out = NULL;
    if (t->err.status) return t->err.status;
    x = ppd__ad_tensor(t, ndim, shape, need_grad, "new");
    if (!x) return t->err.status;
    memset(x->data, 0, x->size * sizeof(float));
    *out = x;
    return PPD_OK;
}

/* Record a node for `out` (only when it carries a gradient). */
static ppd_ad_node *ppd__ad_push(ppd_ad_tape *t, const char *name, ppd_ad_backward_fn fn, ppd_tensor *out,
                                 ppd_tensor *a, ppd_tensor *b, ppd_tensor *c) {
    ppd_ad_node *nd;
    if (!out->grad) return NULL;
    if (t->n_nodes >= t->max_nodes) {
        ppd__ad_fail(t, PPD_ERR_ARENA_FULL, "ad: %s: tape full (%d nodes; raise ppd_ad_desc.max_nodes)",
                     name, t->max_nodes);
        return NULL;
    }
    nd = &t->nodes[t->n_nodes++];
    memset(nd, 0, sizeof *nd);
    nd->backward = fn;
    nd->name = name;
    nd->out = out;
    nd->in[0] = a; nd->in[1] = b; nd->in[2] = c;
    return nd;
}

/* Finish an op: optional finite check (PPD_CHECK_FINITE), publish output. */
static ppd_status ppd__ad_done(ppd_ad_tape *t, ppd_tensor *y, const char *name, ppd_tensor **out) {
#ifdef PPD_CHECK_FINITE
    size_t i;
    if (t->err.status == PPD_OK)
        for (i = 0; i < y->size; i++)
            if (!isfinite(y->data[i]))
                return ppd__ad_fail(t, PPD_ERR_NOT_FINITE, "ad: %s (node %d): output[%lu] = %g",
                                    name, t->n_nodes, (unsigned long)i, (double)y->data[i]);
#else
    (void)name;
#endif
    if (t->err.status) return t->err.status;
    *out = y;
    return PPD_OK;
}

#define PPD__AD_ENTER(t, out)                             \
    do {                                                  \
        if (!(t) || !(out)) return PPD_ERR_INVALID_ARG;   \
        *(out) = NULL;                                    \
        if ((t)->err.status) return (t)->err.status;      \
    } while (0)
#define PPD__AD_NEED(t, x) \
    do { if (!(x)) return ppd__ad_fail((t), PPD_ERR_INVALID_ARG, "ad: %s: input `%s` is NULL", op, #x); } while (0)
#define PPD__AD_GRAD(t, x) (!(t)->no_grad && (x) && (x)->grad)

static void ppd__ad_shape_str(const ppd_tensor *x, char *buf, size_t n) {
    int i;
    size_t k = 0;
    buf[0] = '\0';
    if (!x) { snprintf(buf, n, "(null)"); return; }
    k += (size_t)snprintf(buf + k, n - k, "(");
    for (i = 0; i < x->ndim && k < n; i++)
        k += (size_t)snprintf(buf + k, n - k, i ? ",%d" : "%d", x->shape[i]);
    if (k < n) snprintf(buf + k, n - k, ")");
}

static ppd_status ppd__ad_shape_fail(ppd_ad_tape *t, const char *op, const char *what,
                                     const ppd_tensor *a, const ppd_tensor *b) {
    char sa[64], sb[64];
    ppd__ad_shape_str(a, sa, sizeof sa);
    ppd__ad_shape_str(b, sb, sizeof sb);
    return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: %s: %s (got %s and %s)", op, what, sa, sb);
}

static void ppd__ad_gemm(ppd_ad_tape *t, int ta, int tb, int M, int N, int K, const float *A, int lda,
                         const float *B, int ldb, float beta, float *C, int ldc) {
    ppd_status s = ppd_sgemm_mt_ws(ta, tb, M, N, K, 1.0f, A, lda, B, ldb, beta, C, ldc, t->n_threads,
                                   t->gemm_ws, t->gemm_ws_n);
    if (s != PPD_OK) ppd__ad_fail(t, s, "ad: sgemm %dx%dx%d failed: %s", M, N, K, ppd_status_str(s));
}

/* ---- linear / masked_linear / matmul ---------------------------------- */
typedef struct ppd__ad_lin_aux { const float *mask; float *wm; float *tmp; } ppd__ad_lin_aux;

static void ppd__ad_linear_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *W = nd->in[1], *b = nd->in[2], *y = nd->out;
    int M = W->shape[0], K = W->shape[1], N = (int)(x->size / (size_t)K);
    ppd__ad_lin_aux *aux = (ppd__ad_lin_aux *)nd->aux;
    const float *w = aux ? aux->wm : W->data;
    if (x->grad) ppd__ad_gemm(t, 0, 0, N, K, M, y->grad, M, w, K, 1.0f, x->grad, K);
    if (W->grad) {
        if (!aux) ppd__ad_gemm(t, 1, 0, M, K, N, y->grad, M, x->data, K, 1.0f, W->grad, K);
        else {
            size_t i, n = (size_t)M * K;
            ppd__ad_gemm(t, 1, 0, M, K, N, y->grad, M, x->data, K, 0.0f, aux->tmp, K);
            for (i = 0; i < n; i++) W->grad[i] += aux->tmp[i] * aux->mask[i];
        }
    }
    if (b && b->grad) {
        int i, j;
        for (i = 0; i < N; i++) {
            const float *g = y->grad + (size_t)i * M;
            for (j = 0; j < M; j++) b->grad[j] += g[j];
        }
    }
}

static ppd_status ppd__ad_linear(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *W, const float *mask,
                                 ppd_tensor *b, ppd_tensor **yo, const char *op) {
    ppd_tensor *y;
    ppd_ad_node *nd;
    int M, K, N, i, j, shape[PPD_AD_MAX_DIM];
    int need;
    const float *w;
    ppd__ad_lin_aux *aux = NULL;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x); PPD__AD_NEED(t, W);
    if (W->ndim != 2) return ppd__ad_shape_fail(t, op, "W must be (M,K)", x, W);
    M = W->shape[0]; K = W->shape[1];
    if (x->shape[x->ndim - 1] != K) return ppd__ad_shape_fail(t, op, "x's last dim must equal W's K", x, W);
    if (b && b->size != (size_t)M) return ppd__ad_shape_fail(t, op, "b must have M elements", b, W);
    N = (int)(x->size / (size_t)K);
    for (i = 0; i < x->ndim; i++) shape[i] = x->shape[i];
    shape[x->ndim - 1] = M;
    need = PPD__AD_GRAD(t, x) || PPD__AD_GRAD(t, W) || PPD__AD_GRAD(t, b);
    y = ppd__ad_tensor(t, x->ndim, shape, need, op);
    if (!y) return t->err.status;
    w = W->data;
    if (mask) {
        size_t n = (size_t)M * K, q;
        aux = (ppd__ad_lin_aux *)ppd__ad_bump(t, sizeof *aux, op);
        if (!aux) return t->err.status;
        aux->mask = mask;
        aux->wm = ppd__ad_floats(t, n, 0, op);
        aux->tmp = (need && W->grad) ? ppd__ad_floats(t, n, 0, op) : NULL;
        if (!aux->wm) return t->err.status;
        for (q = 0; q < n; q++) aux->wm[q] = W->data[q] * mask[q];
        w = aux->wm;
    }
    ppd__ad_gemm(t, 0, 1, N, M, K, x->data, K, w, K, 0.0f, y->data, M);
    if (b)
        for (i = 0; i < N; i++) {
            float *r = y->data + (size_t)i * M;
            for (j = 0; j < M; j++) r[j] += b->data[j];
        }
    if (need) {
        nd = ppd__ad_push(t, op, ppd__ad_linear_bw, y, x, W, b);
        if (nd) nd->aux = aux;
    }
    return ppd__ad_done(t, y, op, yo);
}

PPD_API ppd_status ppd_ad_linear(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *W, ppd_tensor *b, ppd_tensor **y) {
    return ppd__ad_linear(t, x, W, NULL, b, y, "linear");
}

PPD_API ppd_status ppd_ad_masked_linear(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *W, const float *mask,
                                        ppd_tensor *b, ppd_tensor **y) {
    if (t && !t->err.status && !mask)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: masked_linear: mask is NULL");
    return ppd__ad_linear(t, x, W, mask, b, y, "masked_linear");
}

static void ppd__ad_matmul_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *a = nd->in[0], *b = nd->in[1], *c = nd->out;
    int N = a->shape[0], K = a->shape[1], M = b->shape[1];
    if (a->grad) ppd__ad_gemm(t, 0, 1, N, K, M, c->grad, M, b->data, M, 1.0f, a->grad, K);
    if (b->grad) ppd__ad_gemm(t, 1, 0, K, M, N, a->data, K, c->grad, M, 1.0f, b->grad, M);
}

PPD_API ppd_status ppd_ad_matmul(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, ppd_tensor **co) {
    const char *op = "matmul";
    ppd_tensor *c;
    int shape[2], need;
    PPD__AD_ENTER(t, co);
    PPD__AD_NEED(t, a); PPD__AD_NEED(t, b);
    if (a->ndim != 2 || b->ndim != 2 || a->shape[1] != b->shape[0])
        return ppd__ad_shape_fail(t, op, "need a(N,K) b(K,M)", a, b);
    shape[0] = a->shape[0]; shape[1] = b->shape[1];
    need = PPD__AD_GRAD(t, a) || PPD__AD_GRAD(t, b);
    c = ppd__ad_tensor(t, 2, shape, need, op);
    if (!c) return t->err.status;
    ppd__ad_gemm(t, 0, 0, shape[0], shape[1], a->shape[1], a->data, a->shape[1], b->data, shape[1], 0.0f,
                 c->data, shape[1]);
    if (need) ppd__ad_push(t, op, ppd__ad_matmul_bw, c, a, b, NULL);
    return ppd__ad_done(t, c, op, co);
}

/* ---- elementwise binary with trailing-dim broadcast -------------------- */
enum { PPD__AD_ADD, PPD__AD_SUB, PPD__AD_MUL };

static void ppd__ad_binary_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *a = nd->in[0], *b = nd->in[1], *c = nd->out;
    size_t inner = b->size, outer = a->size / inner, o, i;
    int kind = nd->iarg[0];
    (void)t;
    for (o = 0; o < outer; o++) {
        const float *g = c->grad + o * inner;
        if (a->grad) {
            float *ga = a->grad + o * inner;
            if (kind == PPD__AD_MUL) for (i = 0; i < inner; i++) ga[i] += g[i] * b->data[i];
            else for (i = 0; i < inner; i++) ga[i] += g[i];
        }
        if (b->grad) {
            if (kind == PPD__AD_ADD) for (i = 0; i < inner; i++) b->grad[i] += g[i];
            else if (kind == PPD__AD_SUB) for (i = 0; i < inner; i++) b->grad[i] -= g[i];
            else {
                const float *xa = a->data + o * inner;
                for (i = 0; i < inner; i++) b->grad[i] += g[i] * xa[i];
            }
        }
    }
}

static ppd_status ppd__ad_binary(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, int kind, const char *op,
                                 ppd_tensor **co) {
    ppd_tensor *c;
    size_t inner, outer, o, i;
    int need, k, ok = 1;
    ppd_ad_node *nd;
    PPD__AD_ENTER(t, co);
    PPD__AD_NEED(t, a); PPD__AD_NEED(t, b);
    if (b->ndim > a->ndim) ok = 0;
    else if (b->size != 1)
        for (k = 0; k < b->ndim; k++)
            if (b->shape[k] != a->shape[a->ndim - b->ndim + k]) ok = 0;
    if (!ok) return ppd__ad_shape_fail(t, op, "b must have a's shape or a's trailing dims", a, b);
    need = PPD__AD_GRAD(t, a) || PPD__AD_GRAD(t, b);
    c = ppd__ad_tensor(t, a->ndim, a->shape, need, op);
    if (!c) return t->err.status;
    inner = b->size; outer = a->size / inner;
    for (o = 0; o < outer; o++) {
        const float *x = a->data + o * inner, *y = b->data;
        float *z = c->data + o * inner;
        if (kind == PPD__AD_ADD) for (i = 0; i < inner; i++) z[i] = x[i] + y[i];
        else if (kind == PPD__AD_SUB) for (i = 0; i < inner; i++) z[i] = x[i] - y[i];
        else for (i = 0; i < inner; i++) z[i] = x[i] * y[i];
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_binary_bw, c, a, b, NULL)) != NULL) nd->iarg[0] = kind;
    return ppd__ad_done(t, c, op, co);
}

PPD_API ppd_status ppd_ad_add(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, ppd_tensor **c) {
    return ppd__ad_binary(t, a, b, PPD__AD_ADD, "add", c);
}
PPD_API ppd_status ppd_ad_sub(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, ppd_tensor **c) {
    return ppd__ad_binary(t, a, b, PPD__AD_SUB, "sub", c);
}
PPD_API ppd_status ppd_ad_mul(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, ppd_tensor **c) {
    return ppd__ad_binary(t, a, b, PPD__AD_MUL, "mul", c);
}

/* ---- bias (axis 1) and prelu (axis 1) --------------------------------- */
static void ppd__ad_bias_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *b = nd->in[1], *y = nd->out;
    size_t C = (size_t)x->shape[1], inner = x->size / ((size_t)x->shape[0] * C), n, c, i;
    (void)t;
    if (x->grad) for (i = 0; i < x->size; i++) x->grad[i] += y->grad[i];
    if (b->grad)
        for (n = 0; n < (size_t)x->shape[0]; n++)
            for (c = 0; c < C; c++) {
                const float *g = y->grad + (n * C + c) * inner;
                float s = 0.0f;
                for (i = 0; i < inner; i++) s += g[i];
                b->grad[c] += s;
            }
}

/* Output of a per-channel op on x(N, C, ...) with parameter p: y shaped as
   x (gradient if x or p needs one: *need), C channels of `inner` values. */
static ppd_tensor *ppd__ad_chan_out(ppd_ad_tape *t, const char *op, ppd_tensor *x, ppd_tensor *p, int *need, size_t *C,
                                    size_t *inner) {
    ppd_tensor *y;
    *need = PPD__AD_GRAD(t, x) || PPD__AD_GRAD(t, p);
    y = ppd__ad_tensor(t, x->ndim, x->shape, *need, op);
    *C = (size_t)x->shape[1];
    *inner = x->size / ((size_t)x->shape[0] * *C);
    return y;
}

static void ppd__ad_prelu_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *a = nd->in[1], *y = nd->out;
    size_t C = (size_t)x->shape[1], inner = x->size / ((size_t)x->shape[0] * C), n, c, i;
    (void)t;
    for (n = 0; n < (size_t)x->shape[0]; n++)
        for (c = 0; c < C; c++) {
            size_t off = (n * C + c) * inner;
            const float *xv = x->data + off, *g = y->grad + off;
            float ac = a->data[a->size == 1 ? 0 : c], s = 0.0f;
            if (x->grad) {
                float *gx = x->grad + off;
                for (i = 0; i < inner; i++) gx[i] += xv[i] > 0.0f ? g[i] : ac * g[i];
            }
            if (a->grad) {
                for (i = 0; i < inner; i++) s += xv[i] > 0.0f ? 0.0f : g[i] * xv[i];
                a->grad[a->size == 1 ? 0 : c] += s;
            }
        }
}

/* The per-channel ops: y = x + p_c (bias) or y = x > 0 ? x : p_c x (PReLU,
   p of C values or one shared). */
static ppd_status ppd__ad_chan_op(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *p, ppd_tensor **yo, int prelu) {
    const char *op = prelu ? "prelu" : "bias";
    ppd_tensor *y;
    size_t C, inner, n, c, i;
    int need;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    if (!p) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: %s: input `%s` is NULL", op, prelu ? "a" : "b");
    if (x->ndim < 2 || (p->size != (size_t)x->shape[1] && !(prelu && p->size == 1)))
        return ppd__ad_shape_fail(t, op, prelu ? "need x(N,C,...) and a(C) or a(1)" : "need x(N,C,...) and b(C)", x, p);
    if (!(y = ppd__ad_chan_out(t, op, x, p, &need, &C, &inner))) return t->err.status;
    for (n = 0; n < (size_t)x->shape[0]; n++)
        for (c = 0; c < C; c++) {
            size_t off = (n * C + c) * inner;
            float pc = p->data[p->size == 1 ? 0 : c];
            if (!prelu)
                for (i = 0; i < inner; i++) y->data[off + i] = x->data[off + i] + pc;
            else
                for (i = 0; i < inner; i++) {
                    float v = x->data[off + i];
                    y->data[off + i] = v > 0.0f ? v : pc * v;
                }
        }
    if (need) ppd__ad_push(t, op, prelu ? ppd__ad_prelu_bw : ppd__ad_bias_bw, y, x, p, NULL);
    return ppd__ad_done(t, y, op, yo);
}
PPD_API ppd_status ppd_ad_bias(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *b, ppd_tensor **yo) {
    return ppd__ad_chan_op(t, x, b, yo, 0);
}
PPD_API ppd_status ppd_ad_prelu(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *a, ppd_tensor **yo) {
    return ppd__ad_chan_op(t, x, a, yo, 1);
}

/* ---- elementwise unary ------------------------------------------------- */
enum { PPD__AD_SCALE, PPD__AD_TANH, PPD__AD_RELU, PPD__AD_ELU, PPD__AD_SIGMOID, PPD__AD_SOFTPLUS,
       PPD__AD_EXP, PPD__AD_LOG };

static float ppd__ad_sigmoidf(float v) {
    /* Branches keep exp's argument <= 0: no overflow for any input. */
    if (v >= 0.0f) return 1.0f / (1.0f + expf(-v));
    else { float e = expf(v); return e / (1.0f + e); }
}

static void ppd__ad_unary_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *y = nd->out;
    const float *xv = x->data, *yv = y->data, *g = y->grad;
    float *gx = x->grad, s = nd->farg[0];
    size_t i, n = x->size;
    (void)t;
    switch (nd->iarg[0]) {
    case PPD__AD_SCALE: for (i = 0; i < n; i++) gx[i] += s * g[i]; break;
    case PPD__AD_TANH: for (i = 0; i < n; i++) gx[i] += g[i] * (1.0f - yv[i] * yv[i]); break;
    case PPD__AD_RELU: for (i = 0; i < n; i++) gx[i] += xv[i] > 0.0f ? g[i] : 0.0f; break;
    case PPD__AD_ELU: for (i = 0; i < n; i++) gx[i] += xv[i] > 0.0f ? g[i] : g[i] * (yv[i] + s); break;
    case PPD__AD_SIGMOID: for (i = 0; i < n; i++) gx[i] += g[i] * yv[i] * (1.0f - yv[i]); break;
    case PPD__AD_SOFTPLUS: for (i = 0; i < n; i++) gx[i] += g[i] * ppd__ad_sigmoidf(xv[i]); break;
    case PPD__AD_EXP: for (i = 0; i < n; i++) gx[i] += g[i] * yv[i]; break;
    default: /* LOG */ for (i = 0; i < n; i++) gx[i] += g[i] / xv[i]; break;
    }
}

static ppd_status ppd__ad_unary(ppd_ad_tape *t, ppd_tensor *x, int kind, float s, float c, const char *op,
                                ppd_tensor **yo) {
    ppd_tensor *y;
    ppd_ad_node *nd;
    const float *xv;
    float *yv;
    size_t i, n;
    int need;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    n = x->size; xv = x->data;
    if (kind == PPD__AD_LOG)
        for (i = 0; i < n; i++)
            if (!(xv[i] > 0.0f) || !isfinite(xv[i]))
                return ppd__ad_fail(t, PPD_ERR_NOT_FINITE, "ad: log: input[%lu] = %g is not positive and finite",
                                    (unsigned long)i, (double)xv[i]);
    need = PPD__AD_GRAD(t, x);
    y = ppd__ad_tensor(t, x->ndim, x->shape, need, op);
    if (!y) return t->err.status;
    yv = y->data;
    switch (kind) {
    case PPD__AD_SCALE: for (i = 0; i < n; i++) yv[i] = s * xv[i] + c; break;
    case PPD__AD_TANH: for (i = 0; i < n; i++) yv[i] = tanhf(xv[i]); break;
    case PPD__AD_RELU: for (i = 0; i < n; i++) yv[i] = xv[i] > 0.0f ? xv[i] : 0.0f; break;
    case PPD__AD_ELU: for (i = 0; i < n; i++) yv[i] = xv[i] > 0.0f ? xv[i] : s * expm1f(xv[i]); break;
    case PPD__AD_SIGMOID: for (i = 0; i < n; i++) yv[i] = ppd__ad_sigmoidf(xv[i]); break;
    case PPD__AD_SOFTPLUS:
        /* log(1+e^x) = max(x,0) + log1p(e^-|x|): exact for large |x|, no overflow. */
        for (i = 0; i < n; i++) yv[i] = (xv[i] > 0.0f ? xv[i] : 0.0f) + log1pf(expf(-fabsf(xv[i])));
        break;
    case PPD__AD_EXP: for (i = 0; i < n; i++) yv[i] = expf(xv[i]); break;
    default: for (i = 0; i < n; i++) yv[i] = logf(xv[i]); break;
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_unary_bw, y, x, NULL, NULL)) != NULL) {
        nd->iarg[0] = kind;
        nd->farg[0] = s;
    }
    return ppd__ad_done(t, y, op, yo);
}

PPD_API ppd_status ppd_ad_scale(ppd_ad_tape *t, ppd_tensor *x, float s, float c, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_SCALE, s, c, "scale", y);
}
PPD_API ppd_status ppd_ad_tanh(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_TANH, 0.0f, 0.0f, "tanh", y);
}
PPD_API ppd_status ppd_ad_relu(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_RELU, 0.0f, 0.0f, "relu", y);
}
PPD_API ppd_status ppd_ad_elu(ppd_ad_tape *t, ppd_tensor *x, float alpha, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_ELU, alpha, 0.0f, "elu", y);
}
PPD_API ppd_status ppd_ad_sigmoid(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_SIGMOID, 0.0f, 0.0f, "sigmoid", y);
}
PPD_API ppd_status ppd_ad_softplus(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_SOFTPLUS, 0.0f, 0.0f, "softplus", y);
}
PPD_API ppd_status ppd_ad_exp(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_EXP, 0.0f, 0.0f, "exp", y);
}
PPD_API ppd_status ppd_ad_log(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_LOG, 0.0f, 0.0f, "log", y);
}

/* ---- axis helpers ------------------------------------------------------ */
/* Split x's shape around `axis`: outer * n * inner = size. */
static int ppd__ad_axis(const ppd_tensor *x, int axis, size_t *outer, size_t *n, size_t *inner) {
    int k;
    if (axis < 0) axis += x->ndim;
    if (axis < 0 || axis >= x->ndim) return -1;
    *outer = 1; *inner = 1;
    for (k = 0; k < axis; k++) *outer *= (size_t)x->shape[k];
    for (k = axis + 1; k < x->ndim; k++) *inner *= (size_t)x->shape[k];
    *n = (size_t)x->shape[axis];
    return axis;
}

/* ---- sum / mean ------------------------------------------------------- */
static void ppd__ad_sum_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *y = nd->out;
    size_t outer = (size_t)nd->iarg[1], n = (size_t)nd->iarg[2], inner = (size_t)nd->iarg[3], o, k, i;
    float s = nd->farg[0];
    (void)t;
    for (o = 0; o < outer; o++)
        for (k = 0; k < n; k++) {
            float *gx = x->grad + (o * n + k) * inner;
            const float *g = y->grad + o * inner;
            for (i = 0; i < inner; i++) gx[i] += s * g[i];
        }
}

static ppd_status ppd__ad_sum(ppd_ad_tape *t, ppd_tensor *x, int axis, float s, const char *op, ppd_tensor **yo) {
    ppd_tensor *y;
    ppd_ad_node *nd;
    size_t outer, n, inner, o, k, i;
    int shape[PPD_AD_MAX_DIM], nd_out = 0, need, a;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    if (axis == PPD_AD_ALL) {
        outer = 1; n = x->size; inner = 1;
        shape[0] = 1; nd_out = 1;
    } else {
        a = ppd__ad_axis(x, axis, &outer, &n, &inner);
        if (a < 0) return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: %s: axis %d out of range for ndim %d", op, axis, x->ndim);
        for (k = 0; k < (size_t)x->ndim; k++) if ((int)k != a) shape[nd_out++] = x->shape[k];
        if (nd_out == 0) shape[nd_out++] = 1;
    }
    if (outer * n * inner > (size_t)INT_MAX)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: %s: tensor too large", op);
    need = PPD__AD_GRAD(t, x);
    y = ppd__ad_tensor(t, nd_out, shape, need, op);
    if (!y) return t->err.status;
    for (o = 0; o < outer; o++) {
        float *r = y->data + o * inner;
        if (inner == 1) {
            /* contiguous reduction in double: sums over L or over everything stay accurate */
            const float *xv = x->data + o * n;
            double acc = 0.0;
            for (k = 0; k < n; k++) acc += (double)xv[k];
            r[0] = (float)(acc * (double)s);
        } else {
            for (i = 0; i < inner; i++) r[i] = 0.0f;
            for (k = 0; k < n; k++) {
                const float *xv = x->data + (o * n + k) * inner;
                for (i = 0; i < inner; i++) r[i] += xv[i];
            }
            if (s != 1.0f) for (i = 0; i < inner; i++) r[i] *= s;
        }
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_sum_bw, y, x, NULL, NULL)) != NULL) {
        nd->iarg[1] = (int)outer; nd->iarg[2] = (int)n; nd->iarg[3] = (int)inner;
        nd->farg[0] = s;
    }
    return ppd__ad_done(t, y, op, yo);
}

PPD_API ppd_status ppd_ad_sum(ppd_ad_tape *t, ppd_tensor *x, int axis, ppd_tensor **y) {
    return ppd__ad_sum(t, x, axis, 1.0f, "sum", y);
}
PPD_API ppd_status ppd_ad_mean(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    float s = (x && x->size) ? (float)(1.0 / (double)x->size) : 1.0f;
    return ppd__ad_sum(t, x, PPD_AD_ALL, s, "mean", y);
}

/* ---- reshape / concat / slice ----------------------------------------- */
PPD_API ppd_status ppd_ad_reshape(ppd_ad_tape *t, ppd_tensor *x, int ndim, const int *shape, ppd_tensor **yo) {
    const char *op = "reshape";
    ppd_tensor *y;
    size_t n;
    int i;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    n = ppd__ad_shape_size(t, ndim, shape, op);
    if (!n) return t->err.status;
    if (n != x->size)
        return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: reshape: %lu elements into a shape of %lu",
                            (unsigned long)x->size, (unsigned long)n);
    y = (ppd_tensor *)ppd__ad_bump(t, sizeof(ppd_tensor), op);
    if (!y) return t->err.status;
    *y = *x;
    y->ndim = ndim;
    for (i = 0; i < PPD_AD_MAX_DIM; i++) y->shape[i] = i < ndim ? shape[i] : 1;
    *yo = y;
    return PPD_OK;
}

static void ppd__ad_concat_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *a = nd->in[0], *b = nd->in[1], *c = nd->out;
    size_t outer = (size_t)nd->iarg[0], ia = (size_t)nd->iarg[1], ib = (size_t)nd->iarg[2], o, i;
    (void)t;
    for (o = 0; o < outer; o++) {
        const float *g = c->grad + o * (ia + ib);
        if (a->grad) { float *d = a->grad + o * ia; for (i = 0; i < ia; i++) d[i] += g[i]; }
        if (b->grad) { float *d = b->grad + o * ib; for (i = 0; i < ib; i++) d[i] += g[ia + i]; }
    }
}

PPD_API ppd_status ppd_ad_concat(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, int axis, ppd_tensor **co) {
    const char *op = "concat";
    ppd_tensor *c;
    ppd_ad_node *nd;
    size_t outer, na, nb, inner, o, ia, ib;
    int shape[PPD_AD_MAX_DIM], k, ax, need;
    PPD__AD_ENTER(t, co);
    PPD__AD_NEED(t, a); PPD__AD_NEED(t, b);
    ax = ppd__ad_axis(a, axis, &outer, &na, &inner);
    if (ax < 0 || a->ndim != b->ndim) return ppd__ad_shape_fail(t, op, "bad axis or ndim differs", a, b);
    for (k = 0; k < a->ndim; k++)
        if (k != ax && a->shape[k] != b->shape[k])
            return ppd__ad_shape_fail(t, op, "shapes must agree off the concat axis", a, b);
    nb = (size_t)b->shape[ax];
    if (a->size + b->size > (size_t)INT_MAX) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: concat: tensors too large");
    for (k = 0; k < a->ndim; k++) shape[k] = a->shape[k];
    shape[ax] = (int)(na + nb);
    need = PPD__AD_GRAD(t, a) || PPD__AD_GRAD(t, b);
    c = ppd__ad_tensor(t, a->ndim, shape, need, op);
    if (!c) return t->err.status;
    ia = na * inner; ib = nb * inner;
    for (o = 0; o < outer; o++) {
        memcpy(c->data + o * (ia + ib), a->data + o * ia, ia * sizeof(float));
        memcpy(c->data + o * (ia + ib) + ia, b->data + o * ib, ib * sizeof(float));
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_concat_bw, c, a, b, NULL)) != NULL) {
        nd->iarg[0] = (int)outer; nd->iarg[1] = (int)ia; nd->iarg[2] = (int)ib;
    }
    return ppd__ad_done(t, c, op, co);
}

static void ppd__ad_slice_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *y = nd->out;
    size_t outer = (size_t)nd->iarg[0], n = (size_t)nd->iarg[1], inner = (size_t)nd->iarg[2];
    size_t start = (size_t)nd->iarg[3], len = (size_t)nd->iarg[4], o, i;
    (void)t;
    for (o = 0; o < outer; o++) {
        float *d = x->grad + (o * n + start) * inner;
        const float *g = y->grad + o * len * inner;
        for (i = 0; i < len * inner; i++) d[i] += g[i];
    }
}

PPD_API ppd_status ppd_ad_slice(ppd_ad_tape *t, ppd_tensor *x, int axis, int start, int len, ppd_tensor **yo) {
    const char *op = "slice";
    ppd_tensor *y;
    ppd_ad_node *nd;
    size_t outer, n, inner, o;
    int shape[PPD_AD_MAX_DIM], k, ax, need;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    ax = ppd__ad_axis(x, axis, &outer, &n, &inner);
    if (ax < 0) return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: slice: axis %d out of range for ndim %d", axis, x->ndim);
    if (start < 0 || len < 1 || (size_t)start + (size_t)len > n)
        return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: slice: [%d, %d) outside axis %d of length %lu", start,
                            start + len, axis, (unsigned long)n);
    if (x->size > (size_t)INT_MAX) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: slice: tensor too large");
    for (k = 0; k < x->ndim; k++) shape[k] = x->shape[k];
    shape[ax] = len;
    need = PPD__AD_GRAD(t, x);
    y = ppd__ad_tensor(t, x->ndim, shape, need, op);
    if (!y) return t->err.status;
    for (o = 0; o < outer; o++)
        memcpy(y->data + o * (size_t)len * inner, x->data + (o * n + (size_t)start) * inner,
               (size_t)len * inner * sizeof(float));
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_slice_bw, y, x, NULL, NULL)) != NULL) {
        nd->iarg[0] = (int)outer; nd->iarg[1] = (int)n; nd->iarg[2] = (int)inner;
        nd->iarg[3] = start; nd->iarg[4] = len;
    }
    return ppd__ad_done(t, y, op, yo);
}

/* ---- conv1d (im2col + GEMM), maxpool1d, instnorm1d, softmax ------------ */
typedef struct ppd__ad_conv_aux { float *col, *dcol; } ppd__ad_conv_aux;

/* col(C*K, Lo)[c*K + k][l] = x(C, L)[c][l*stride + k - pad] (0 outside). */
static void ppd__ad_im2col(const float *PPD_RESTRICT x, int C, int L, int K, int stride, int pad, int Lo,
                           float *PPD_RESTRICT col) {
    int c, k, l;
    for (c = 0; c < C; c++)
        for (k = 0; k < K; k++) {
            float *row = col + ((size_t)c * K + k) * Lo;
            const float *xc = x + (size_t)c * L;
            int off = k - pad;
            /* valid l: 0 <= l*stride + off < L */
            int lo = off >= 0 ? 0 : (-off + stride - 1) / stride;
            int hi = (L - 1 - off) < 0 ? 0 : (L - 1 - off) / stride + 1;
            if (hi > Lo) hi = Lo;
            if (lo > hi) lo = hi;
            for (l = 0; l < lo; l++) row[l] = 0.0f;
            if (stride == 1) memcpy(row + lo, xc + lo + off, (size_t)(hi - lo) * sizeof(float));
            else for (l = lo; l < hi; l++) row[l] = xc[l * stride + off];
            for (l = hi; l < Lo; l++) row[l] = 0.0f;
        }
}

static void ppd__ad_col2im_add(const float *PPD_RESTRICT col, int C, int L, int K, int stride, int pad, int Lo,
                               float *PPD_RESTRICT dx) {
    int c, k, l;
    for (c = 0; c < C; c++)
        for (k = 0; k < K; k++) {
            const float *row = col + ((size_t)c * K + k) * Lo;
            float *xc = dx + (size_t)c * L;
            int off = k - pad;
            int lo = off >= 0 ? 0 : (-off + stride - 1) / stride;
            int hi = (L - 1 - off) < 0 ? 0 : (L - 1 - off) / stride + 1;
            if (hi > Lo) hi = Lo;
            for (l = lo; l < hi; l++) xc[l * stride + off] += row[l];
        }
}

static void ppd__ad_conv_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *w = nd->in[1], *b = nd->in[2], *y = nd->out;
    ppd__ad_conv_aux *aux = (ppd__ad_conv_aux *)nd->aux;
    int N = x->shape[0], C = x->shape[1], L = x->shape[2], OC = w->shape[0], K = w->shape[2];
    int stride = nd->iarg[0], pad = nd->iarg[1], Lo = y->shape[2], CK = C * K, n, o, l;
    int direct = K == 1 && stride == 1 && pad == 0;
    for (n = 0; n < N && t->err.status == PPD_OK; n++) {
        const float *xn = x->data + (size_t)n * C * L;
        const float *gy = y->grad + (size_t)n * OC * Lo;
        if (w->grad) {
            const float *col = xn;
            if (!direct) { ppd__ad_im2col(xn, C, L, K, stride, pad, Lo, aux->col); col = aux->col; }
            ppd__ad_gemm(t, 0, 1, OC, CK, Lo, gy, Lo, col, Lo, 1.0f, w->grad, CK);
        }
        if (b && b->grad)
            for (o = 0; o < OC; o++) {
                float s = 0.0f;
                for (l = 0; l < Lo; l++) s += gy[(size_t)o * Lo + l];
                b->grad[o] += s;
            }
        if (x->grad) {
            float *gx = x->grad + (size_t)n * C * L;
            if (direct) ppd__ad_gemm(t, 1, 0, CK, Lo, OC, w->data, CK, gy, Lo, 1.0f, gx, Lo);
            else {
                ppd__ad_gemm(t, 1, 0, CK, Lo, OC, w->data, CK, gy, Lo, 0.0f, aux->dcol, Lo);
                ppd__ad_col2im_add(aux->dcol, C, L, K, stride, pad, Lo, gx);
            }
        }
    }
}

PPD_API ppd_status ppd_ad_conv1d(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *w, ppd_tensor *b,
                                 int stride, int pad, ppd_tensor **yo) {
    const char *op = "conv1d";
    ppd_tensor *y;
    ppd_ad_node *nd;
    ppd__ad_conv_aux *aux;
    int N, C, L, OC, K, Lo, CK, n, o, l, need, direct, shape[3];
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x); PPD__AD_NEED(t, w);
    if (stride < 1 || pad < 0)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: conv1d: stride=%d (>= 1), pad=%d (>= 0)", stride, pad);
    if (x->ndim != 3 || w->ndim != 3 || x->shape[1] != w->shape[1])
        return ppd__ad_shape_fail(t, op, "need x(N,C,L) and w(OC,C,K)", x, w);
    N = x->shape[0]; C = x->shape[1]; L = x->shape[2]; OC = w->shape[0]; K = w->shape[2];
    if (b && b->size != (size_t)OC) return ppd__ad_shape_fail(t, op, "b must have OC elements", b, w);
    if (L + 2 * pad < K)
        return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: conv1d: L=%d + 2*pad=%d shorter than kernel K=%d", L, pad, K);
    Lo = (L + 2 * pad - K) / stride + 1;
    CK = C * K;
    direct = K == 1 && stride == 1 && pad == 0;
    need = PPD__AD_GRAD(t, x) || PPD__AD_GRAD(t, w) || PPD__AD_GRAD(t, b);
    shape[0] = N; shape[1] = OC; shape[2] = Lo;
    y = ppd__ad_tensor(t, 3, shape, need, op);
    if (!y) return t->err.status;
    aux = (ppd__ad_conv_aux *)ppd__ad_bump(t, sizeof *aux, op);
    if (!aux) return t->err.status;
    aux->col = aux->dcol = NULL;
    if (!direct) {
        aux->col = ppd__ad_floats(t, (size_t)CK * Lo, 0, op);
        if (need && PPD__AD_GRAD(t, x)) aux->dcol = ppd__ad_floats(t, (size_t)CK * Lo, 0, op);
        if (t->err.status) return t->err.status;
    }
    for (n = 0; n < N && t->err.status == PPD_OK; n++) {
        const float *xn = x->data + (size_t)n * C * L, *col = xn;
        float *yn = y->data + (size_t)n * OC * Lo;
        if (!direct) { ppd__ad_im2col(xn, C, L, K, stride, pad, Lo, aux->col); col = aux->col; }
        ppd__ad_gemm(t, 0, 0, OC, Lo, CK, w->data, CK, col, Lo, 0.0f, yn, Lo);
        if (b)
            for (o = 0; o < OC; o++) {
                float bo = b->data[o];
                for (l = 0; l < Lo; l++) yn[(size_t)o * Lo + l] += bo;
            }
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_conv_bw, y, x, w, b)) != NULL) {
        nd->aux = aux;
        nd->iarg[0] = stride; nd->iarg[1] = pad;
    }
    return ppd__ad_done(t, y, op, yo);
}

static void ppd__ad_maxpool_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *y = nd->out;
    const int *idx = (const int *)nd->aux;
    size_t i;
    (void)t;
    for (i = 0; i < y->size; i++) x->grad[idx[i]] += y->grad[i];
}

PPD_API ppd_status ppd_ad_maxpool1d(ppd_ad_tape *t, ppd_tensor *x, int k, int stride, ppd_tensor **yo) {
    const char *op = "maxpool1d";
    ppd_tensor *y;
    ppd_ad_node *nd;
    int *idx = NULL, L, Lo, shape[3], need, l, j;
    size_t rows, r;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    if (x->ndim != 3) return ppd__ad_shape_fail(t, op, "need x(N,C,L)", x, NULL);
    if (k < 1 || stride < 1 || x->shape[2] < k)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: maxpool1d: k=%d, stride=%d for L=%d (need 1 <= k <= L)",
                            k, stride, x->shape[2]);
    if (x->size > (size_t)INT_MAX) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: maxpool1d: input too large");
    L = x->shape[2];
    Lo = (L - k) / stride + 1;
    shape[0] = x->shape[0]; shape[1] = x->shape[1]; shape[2] = Lo;
    need = PPD__AD_GRAD(t, x);
    y = ppd__ad_tensor(t, 3, shape, need, op);
    if (!y) return t->err.status;
    if (need) {
        idx = (int *)ppd__ad_bump(t, y->size * sizeof(int), op);
        if (!idx) return t->err.status;
    }
    rows = (size_t)shape[0] * shape[1];
    for (r = 0; r < rows; r++) {
        const float *xr = x->data + r * L;
        float *yr = y->data + r * Lo;
        for (l = 0; l < Lo; l++) {
            const float *win = xr + (size_t)l * stride;
            float m = win[0];
            int am = 0;
            for (j = 1; j < k; j++) if (win[j] > m) { m = win[j]; am = j; }
            yr[l] = m;
            if (idx) idx[r * Lo + l] = (int)(r * L) + l * stride + am;
        }
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_maxpool_bw, y, x, NULL, NULL)) != NULL) nd->aux = idx;
    return ppd__ad_done(t, y, op, yo);
}

static void ppd__ad_instnorm_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *y = nd->out;
    const float *rstd = (const float *)nd->aux;
    size_t L = (size_t)x->shape[2], rows = x->size / L, r, l;
    (void)t;
    for (r = 0; r < rows; r++) {
        const float *g = y->grad + r * L, *yr = y->data + r * L;
        float *gx = x->grad + r * L;
        double sg = 0.0, sgy = 0.0;
        float mg, mgy, rs = rstd[r];
        for (l = 0; l < L; l++) { sg += (double)g[l]; sgy += (double)g[l] * (double)yr[l]; }
        mg = (float)(sg / (double)L); mgy = (float)(sgy / (double)L);
        for (l = 0; l < L; l++) gx[l] += rs * (g[l] - mg - yr[l] * mgy);
    }
}

PPD_API ppd_status ppd_ad_instnorm1d(ppd_ad_tape *t, ppd_tensor *x, float eps, ppd_tensor **yo) {
    const char *op = "instnorm1d";
    ppd_tensor *y;
    ppd_ad_node *nd;
    float *rstd = NULL;
    size_t L, rows, r, l;
    int need;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    if (x->ndim != 3) return ppd__ad_shape_fail(t, op, "need x(N,C,L)", x, NULL);
    if (!(eps >= 0.0f)) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: instnorm1d: eps=%g must be >= 0", (double)eps);
    need = PPD__AD_GRAD(t, x);
    y = ppd__ad_tensor(t, 3, x->shape, need, op);
    if (!y) return t->err.status;
    L = (size_t)x->shape[2]; rows = x->size / L;
    if (need) { rstd = ppd__ad_floats(t, rows, 0, op); if (!rstd) return t->err.status; }
    for (r = 0; r < rows; r++) {
        const float *xr = x->data + r * L;
        float *yr = y->data + r * L;
        double mu = 0.0, var = 0.0;
        float m, rs;
        for (l = 0; l < L; l++) mu += (double)xr[l];
        mu /= (double)L;
        for (l = 0; l < L; l++) { double d = (double)xr[l] - mu; var += d * d; }
        var /= (double)L;                     /* biased, as torch's InstanceNorm */
        m = (float)mu;
        rs = (float)(1.0 / sqrt(var + (double)eps));
        for (l = 0; l < L; l++) yr[l] = (xr[l] - m) * rs;
        if (rstd) rstd[r] = rs;
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_instnorm_bw, y, x, NULL, NULL)) != NULL) nd->aux = rstd;
    return ppd__ad_done(t, y, op, yo);
}

static void ppd__ad_softmax_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *y = nd->out;
    size_t outer = (size_t)nd->iarg[1], n = (size_t)nd->iarg[2], inner = (size_t)nd->iarg[3], o, k, i;
    (void)t;
    for (o = 0; o < outer; o++)
        for (i = 0; i < inner; i++) {
            const float *yv = y->data + o * n * inner + i, *g = y->grad + o * n * inner + i;
            float *gx = x->grad + o * n * inner + i;
            float dot = 0.0f;
            for (k = 0; k < n; k++) dot += g[k * inner] * yv[k * inner];
            for (k = 0; k < n; k++) gx[k * inner] += yv[k * inner] * (g[k * inner] - dot);
        }
}

PPD_API ppd_status ppd_ad_softmax(ppd_ad_tape *t, ppd_tensor *x, int axis, ppd_tensor **yo) {
    const char *op = "softmax";
    ppd_tensor *y;
    ppd_ad_node *nd;
    size_t outer, n, inner, o, k, i;
    int need;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    if (ppd__ad_axis(x, axis, &outer, &n, &inner) < 0)
        return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: softmax: axis %d out of range for ndim %d", axis, x->ndim);
    if (x->size > (size_t)INT_MAX) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: softmax: input too large");
    need = PPD__AD_GRAD(t, x);
    y = ppd__ad_tensor(t, x->ndim, x->shape, need, op);
    if (!y) return t->err.status;
    for (o = 0; o < outer; o++)
        for (i = 0; i < inner; i++) {
            const float *xv = x->data + o * n * inner + i;
            float *yv = y->data + o * n * inner + i;
            float m = xv[0], s = 0.0f, inv;
            for (k = 1; k < n; k++) if (xv[k * inner] > m) m = xv[k * inner];
            for (k = 0; k < n; k++) { float e = expf(xv[k * inner] - m); yv[k * inner] = e; s += e; }
            inv = 1.0f / s;
            for (k = 0; k < n; k++) yv[k * inner] *= inv;
        }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_softmax_bw, y, x, NULL, NULL)) != NULL) {
        nd->iarg[1] = (int)outer; nd->iarg[2] = (int)n; nd->iarg[3] = (int)inner;
    }
    return ppd__ad_done(t, y, op, yo);
}

/* ---- losses / densities ----------------------------------------------- */
static void ppd__ad_mse_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *p = nd->in[0], *l = nd->out;
    const float *tg = (const float *)nd->aux;
    float s = 2.0f * l->grad[0] / (float)p->size;
    size_t i;
    (void)t;
    for (i = 0; i < p->size; i++) p->grad[i] += s * (p->data[i] - tg[i]);
}

PPD_API ppd_status ppd_ad_mse(ppd_ad_tape *t, ppd_tensor *pred, const float *target, ppd_tensor **lo) {
    const char *op = "mse";
    ppd_tensor *l;
    ppd_ad_node *nd;
    double acc = 0.0;
    size_t i;
    int one = 1, need;
    PPD__AD_ENTER(t, lo);
    PPD__AD_NEED(t, pred); PPD__AD_NEED(t, target);
    need = PPD__AD_GRAD(t, pred);
    l = ppd__ad_tensor(t, 1, &one, need, op);
    if (!l) return t->err.status;
    for (i = 0; i < pred->size; i++) { double d = (double)pred->data[i] - (double)target[i]; acc += d * d; }
    l->data[0] = (float)(acc / (double)pred->size);
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_mse_bw, l, pred, NULL, NULL)) != NULL)
        nd->aux = (void *)(uintptr_t)target; /* borrowed, read-only */
    return ppd__ad_done(t, l, op, lo);
}

static void ppd__ad_gauss_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *z = nd->in[0], *lp = nd->out;
    size_t D = (size_t)z->shape[z->ndim - 1], rows = z->size / D, r, d;
    (void)t;
    for (r = 0; r < rows; r++) {
        float g = lp->grad[r];
        for (d = 0; d < D; d++) z->grad[r * D + d] -= g * z->data[r * D + d];
    }
}

PPD_API ppd_status ppd_ad_gauss_logpdf(ppd_ad_tape *t, ppd_tensor *z, ppd_tensor **lo) {
    const char *op = "gauss_logpdf";
    ppd_tensor *lp;
    size_t D, rows, r, d;
    int shape[PPD_AD_MAX_DIM], k, nd_out, need;
    double c;
    PPD__AD_ENTER(t, lo);
    PPD__AD_NEED(t, z);
    D = (size_t)z->shape[z->ndim - 1]; rows = z->size / D;
    if (z->ndim == 1) { shape[0] = 1; nd_out = 1; }
    else { for (k = 0; k < z->ndim - 1; k++) shape[k] = z->shape[k]; nd_out = z->ndim - 1; }
    need = PPD__AD_GRAD(t, z);
    lp = ppd__ad_tensor(t, nd_out, shape, need, op);
    if (!lp) return t->err.status;
    c = -0.5 * (double)D * log(2.0 * PPD__PI);
    for (r = 0; r < rows; r++) {
        double s = 0.0;
        for (d = 0; d < D; d++) { double v = z->data[r * D + d]; s += v * v; }
        lp->data[r] = (float)(c - 0.5 * s);
    }
    if (need) ppd__ad_push(t, op, ppd__ad_gauss_bw, lp, z, NULL, NULL);
    return ppd__ad_done(t, lp, op, lo);
}

/* ---- backward driver ---------------------------------------------------- */
static ppd_status ppd__ad_run_backward(ppd_ad_tape *t, const ppd_tensor *y) {
    int i, last = t->n_nodes - 1;
    /* Nodes recorded after y cannot feed it: start at y's own node. */
    for (i = t->n_nodes - 1; i >= 0; i--)
        if (t->nodes[i].out->grad == y->grad) { last = i; break; }
    for (i = last; i >= 0 && t->err.status == PPD_OK; i--) {
        ppd_ad_node *nd = &t->nodes[i];
        nd->backward(t, nd);
    }
    return t->err.status;
}

PPD_API ppd_status ppd_ad_backward(ppd_ad_tape *t, ppd_tensor *loss) {
    if (!t) return PPD_ERR_INVALID_ARG;
    if (t->err.status) return t->err.status;
    if (!loss) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: backward: loss is NULL");
    if (loss->size != 1)
        return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: backward: loss has %lu elements, expected 1",
                            (unsigned long)loss->size);
    if (!loss->grad)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG,
                            "ad: backward: loss has no gradient (no_grad mode, or no parameter reaches it)");
    loss->grad[0] = 1.0f;
    return ppd__ad_run_backward(t, loss);
}

PPD_API ppd_status ppd_ad_backward_seed(ppd_ad_tape *t, ppd_tensor *y, const float *seed) {
    size_t i;
    if (!t) return PPD_ERR_INVALID_ARG;
    if (t->err.status) return t->err.status;
    if (!y || !seed) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: backward_seed: y or seed is NULL");
    if (!y->grad)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG,
                            "ad: backward_seed: y has no gradient (no_grad mode, or no parameter reaches it)");
    for (i = 0; i < y->size; i++) y->grad[i] += seed[i];
    return ppd__ad_run_backward(t, y);
}

/* ---- optimisers ---------------------------------------------------------- */
PPD_API ppd_status ppd_adam_init(ppd_adam *opt, const ppd_adam_desc *desc, size_t n, float *m, float *v) {
    ppd_adam_desc d;
    if (!opt) return PPD_ERR_INVALID_ARG;
    memset(opt, 0, sizeof *opt);
    if (desc) d = *desc; else memset(&d, 0, sizeof d);
    if (d.lr == 0.0f) d.lr = 1e-3f;
    if (d.beta1 == 0.0f) d.beta1 = 0.9f;
    if (d.beta2 == 0.0f) d.beta2 = 0.999f;
    if (d.eps == 0.0f) d.eps = 1e-8f;
    if (!(d.lr > 0.0f) || !(d.beta1 >= 0.0f && d.beta1 < 1.0f) || !(d.beta2 >= 0.0f && d.beta2 < 1.0f) ||
        !(d.eps > 0.0f) || !(d.weight_decay >= 0.0f))
        return ppd_err_set(&opt->err, PPD_ERR_INVALID_ARG,
                           "adam: lr=%g beta1=%g beta2=%g eps=%g weight_decay=%g (need lr>0, 0<=betas<1, eps>0, wd>=0)",
                           (double)d.lr, (double)d.beta1, (double)d.beta2, (double)d.eps, (double)d.weight_decay);
    if (n > 0 && (!m || !v)) return ppd_err_set(&opt->err, PPD_ERR_INVALID_ARG, "adam: m or v is NULL");
    opt->d = d;
    opt->n = n;
    opt->m = m; opt->v = v;
    if (n) { memset(m, 0, n * sizeof(float)); memset(v, 0, n * sizeof(float)); }
    opt->t = 0;
    return PPD_OK;
}

/* sqrt of v >= 0 by three Newton steps from a bit-level guess (~1 ulp):
   unlike libm's sqrtf (errno on v < 0) it lets the Adam loop vectorise. */
static float ppd__ad_sqrt_pos(float v) {
    uint32_t b;
    float y;
    memcpy(&b, &v, sizeof b);
    b = 0x1fbd1df5u + (b >> 1);
    memcpy(&y, &b, sizeof y);
    y = 0.5f * (y + v / y);
    y = 0.5f * (y + v / y);
    y = 0.5f * (y + v / y);
    return y;
}

/* The Adam update over n parameters (vectorised, PPD__HOT): m, v moments
   with betas b1, b2; step = lr / bias_correction1, ibc2 = 1 /
   sqrt(bias_correction2); l2 adds l2 * p to the gradient (torch's
   weight_decay), decay multiplies p first (AdamW's 1 - lr wd). */
PPD__HOT static void ppd__adam_kernel(size_t n, float *PPD_RESTRICT p, const float *PPD_RESTRICT g,
                                      float *PPD_RESTRICT m, float *PPD_RESTRICT v, float b1, float b2,
                                      float eps, float step, float ibc2, float l2, float decay) {
    size_t i;
    if (l2 == 0.0f && decay == 1.0f) {
        for (i = 0; i < n; i++) {
            float gi = g[i];
            float mi = b1 * m[i] + (1.0f - b1) * gi;
            float vi = b2 * v[i] + (1.0f - b2) * gi * gi;
            m[i] = mi; v[i] = vi;
            p[i] -= step * mi / (ppd__ad_sqrt_pos(vi) * ibc2 + eps);   /* eps on sqrt(v_hat), as torch */
        }
        return;
    }
    for (i = 0; i < n; i++) {
        float pi = p[i], gi = g[i] + l2 * pi;
        float mi = b1 * m[i] + (1.0f - b1) * gi;
        float vi = b2 * v[i] + (1.0f - b2) * gi * gi;
        m[i] = mi; v[i] = vi;
        p[i] = pi * decay - step * mi / (ppd__ad_sqrt_pos(vi) * ibc2 + eps);
    }
}

PPD_API ppd_status ppd_adam_step(ppd_adam *opt, float *param, const float *grad, float lr, float beta1) {
    size_t i, n;
    float wd;
    double bc1, bc2;
    if (!opt || (opt->n && (!param || !grad))) return PPD_ERR_INVALID_ARG;
    n = opt->n;
    if (!(lr >= 0.0f) || !(beta1 >= 0.0f && beta1 < 1.0f))
        return ppd_err_set(&opt->err, PPD_ERR_INVALID_ARG, "adam: step lr=%g beta1=%g (need lr>=0, 0<=beta1<1)",
                           (double)lr, (double)beta1);
    for (i = 0; i < n; i++)
        if (!isfinite(grad[i]))
            return ppd_err_set(&opt->err, PPD_ERR_NOT_FINITE, "adam: grad[%lu] = %g at step %ld; parameters untouched",
                               (unsigned long)i, (double)grad[i], opt->t + 1);
    opt->t++;
    wd = opt->d.weight_decay;
    /* torch: bias corrections with the *current* beta1 and the global step */
    bc1 = 1.0 - pow((double)beta1, (double)opt->t);
    bc2 = 1.0 - pow((double)opt->d.beta2, (double)opt->t);
    ppd__adam_kernel(n, param, grad, opt->m, opt->v, beta1, opt->d.beta2, opt->d.eps, (float)((double)lr / bc1),
                     (float)(1.0 / sqrt(bc2)), opt->d.decoupled ? 0.0f : wd, opt->d.decoupled ? 1.0f - lr * wd : 1.0f);
    return PPD_OK;
}

static double ppd__onecycle_anneal(int linear, double a, double b, double p) {
    if (linear) return (b - a) * p + a;
    return b + (a - b) / 2.0 * (cos(PPD__PI * p) + 1.0);
}

PPD_API ppd_status ppd_onecycle_get(const ppd_onecycle_desc *desc, long step, double *lr, double *momentum) {
    ppd_onecycle_desc d;
    double lr0, lr_min, T, ends[3], lr_a[3], lr_b[3], m_a[3], m_b[3], start = 0.0, p;
    int nph, i;
    if (!desc) return PPD_ERR_INVALID_ARG;
    d = *desc;
    if (d.pct_start == 0.0) d.pct_start = 0.3;
    if (d.div_factor == 0.0) d.div_factor = 25.0;
    if (d.final_div_factor == 0.0) d.final_div_factor = 1e4;
    if (d.base_momentum == 0.0) d.base_momentum = 0.85;
    if (d.max_momentum == 0.0) d.max_momentum = 0.95;
    if (!(d.max_lr > 0.0) || d.total_steps < 1 || !(d.pct_start > 0.0 && d.pct_start <= 1.0) ||
        !(d.div_factor > 0.0) || !(d.final_div_factor > 0.0) || step < 0 || step > d.total_steps)
        return PPD_ERR_INVALID_ARG;
    lr0 = d.max_lr / d.div_factor;
    lr_min = lr0 / d.final_div_factor;
    T = (double)d.total_steps;
    if (d.three_phase) {
        nph = 3;
        ends[0] = d.pct_start * T - 1.0; lr_a[0] = lr0; lr_b[0] = d.max_lr; m_a[0] = d.max_momentum; m_b[0] = d.base_momentum;
        ends[1] = 2.0 * d.pct_start * T - 2.0; lr_a[1] = d.max_lr; lr_b[1] = lr0; m_a[1] = d.base_momentum; m_b[1] = d.max_momentum;
        ends[2] = T - 1.0; lr_a[2] = lr0; lr_b[2] = lr_min; m_a[2] = d.max_momentum; m_b[2] = d.max_momentum;
    } else {
        nph = 2;
        ends[0] = d.pct_start * T - 1.0; lr_a[0] = lr0; lr_b[0] = d.max_lr; m_a[0] = d.max_momentum; m_b[0] = d.base_momentum;
        ends[1] = T - 1.0; lr_a[1] = d.max_lr; lr_b[1] = lr_min; m_a[1] = d.base_momentum; m_b[1] = d.max_momentum;
    }
    for (i = 0; i < nph; i++) {
        if ((double)step <= ends[i] || i == nph - 1) {
            double span = ends[i] - start;
            /* torch divides by zero here for degenerate phases; take the phase end */
            p = span > 0.0 ? ((double)step - start) / span : 1.0;
            if (lr) *lr = ppd__onecycle_anneal(d.linear_anneal, lr_a[i], lr_b[i], p);
            if (momentum)
                *momentum = d.no_cycle_momentum ? d.max_momentum
                                                : ppd__onecycle_anneal(d.linear_anneal, m_a[i], m_b[i], p);
            break;
        }
        start = ends[i];
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_clip_grad_norm(float *grad, size_t n, float max_norm, float *total_norm) {
    double ss = 0.0, total, coef;
    size_t i;
    if ((n && !grad) || !(max_norm > 0.0f)) return PPD_ERR_INVALID_ARG;
    for (i = 0; i < n; i++) ss += (double)grad[i] * (double)grad[i];
    total = sqrt(ss);
    if (total_norm) *total_norm = (float)total;
    if (!isfinite(total)) return PPD_ERR_NOT_FINITE;
    coef = (double)max_norm / (total + 1e-6);
    if (coef < 1.0) {
        float c = (float)coef;
        for (i = 0; i < n; i++) grad[i] *= c;
    }
    return PPD_OK;
}

/* =========================================================================
   >>enc (implementation)
   =========================================================================
   Per spectrum, everything runs out of one chunk workspace (see the
   header). Layout of a chunk: the forward activations kept for backward
   (instance-norm outputs xh*, their rstd r*, pooled outputs pl*, argmax am*,
   im2col matrices col*, the attention inputs z3 and softmax sm, the MLP
   activations) and, in a train workspace, three reusable gradient scratch
   buffers (dz, dcol, dpl) and two MLP gradient vectors.                   */

typedef struct ppd__enc_chunk {
    unsigned char *mem;
    /* A chunk runs G spectra at a time ("group"): block 1 per spectrum,
       blocks 2-3 as one GEMM over the group's columns side by side, so the
       weights are packed once per group and conv3's short rows (L3 = 19 or
       73) fill the GEMM tiles. Per-spectrum buffers hold G copies; grouped
       ones are (rows, gn*Lk) with spectrum g in columns [g Lk, (g+1) Lk). */
    float *xp;                   /* G x (L + 2 pad0) normalised, zero-padded input */
    double *nrm;                 /* G: mean |x| */
    float *xh[3];                /* G x (F0,L1); grouped (F1, G L2); grouped (F2, G L3): instnorm outputs */
    float *rs[3];                /* G x (F0) (F1) (F2): 1/sqrt(var+eps) */
    float *pl[2];                /* G x (F0,P1), G x (F1,P2): pooled */
    int   *am[2];                /* same shapes: argmax position in the conv output row */
    float *col[2];               /* grouped (F0 K1, G L2), (F1 K2, G L3): im2col of conv2, conv3 */
    float *z3;                   /* grouped (F2, G L3) after PReLU/dropout: values h, logits a */
    float *sm;                   /* grouped (F2/2, G L3) softmax of a */
    float *act[PPD_ENC_MAX_HIDDEN + 2];  /* G x width[i]: MLP input (features+aux), layer outputs */
    float *pre[PPD_ENC_MAX_HIDDEN + 1];  /* G x width[i+1]: MLP pre-activations */
    float *dm[3];                /* G x (F0 L1) (F1 L2) (F2 L3) dropout masks, 0 or 1/(1-p) (NULL if p == 0) */
    float *dmm[PPD_ENC_MAX_HIDDEN + 1];  /* G x width[i+1] MLP dropout masks */
    float *row;                  /* (max(L1, L2)) PReLU output before pooling */
    float *dlat;                 /* G x S: d loss / d latent */
    float *dz, *dcol, *dpl;      /* backward scratch */
    float *dv[2];                /* MLP gradient vectors (max width) */
    float *dfeat;                /* G x width[0] */
    int    bad;                  /* first failing sample (-1 none) */
    ppd_status st;
    double loss;                 /* chunk's summed squared error */
    ppd__team team[2];           /* chunk[0] only: threads that run the chunks (same bits for any): forward, loss_grad */
} ppd__enc_chunk;

/* ---- shapes and parameter layout ---- */

static int ppd__enc_conv_len(int Lin, int K) { return Lin + 2 * (K / 2) - K + 1; }
static int ppd__enc_pool_len(int Lin, int Q) { return (Lin + 2 * (Q / 2) - Q) / Q + 1; }

PPD_API ppd_status ppd_enc_desc_defaults(const ppd_enc_desc *in, ppd_enc_desc *out, ppd_err *err) {
    static const int def_f[3] = { 128, 256, 512 }, def_k[3] = { 5, 11, 21 };
    static const int def_h[3] = { 128, 64, 32 };
    ppd_enc_desc d;
    int i, len[5];
    if (!in || !out) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: desc is NULL");
    d = *in;
    for (i = 0; i < 3; i++) {
        if (d.filters[i] == 0) d.filters[i] = def_f[i];
        if (d.kernels[i] == 0) d.kernels[i] = def_k[i];
    }
    for (i = 0; i < 2; i++) if (d.pools[i] == 0) d.pools[i] = d.kernels[i];
    if (d.n_hidden == 0) d.n_hidden = 3;
    if (d.n_hidden < 1 || d.n_hidden > PPD_ENC_MAX_HIDDEN)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: n_hidden = %d, expected 1..%d",
                           d.n_hidden, PPD_ENC_MAX_HIDDEN);
    for (i = 0; i < d.n_hidden; i++)
        if (d.hidden[i] == 0) d.hidden[i] = i < 3 ? def_h[i] : d.hidden[i - 1];
    for (i = d.n_hidden; i < PPD_ENC_MAX_HIDDEN; i++) d.hidden[i] = 0;
    /* validation */
    if (d.n_in < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: n_in = %d (input bins) is required, >= 1", d.n_in);
    if (d.n_latent < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: n_latent = %d is required, >= 1", d.n_latent);
    for (i = 0; i < 3; i++) {
        if (d.filters[i] < 1 || d.filters[i] > 65536)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: filters[%d] = %d, expected 1..65536", i, d.filters[i]);
        if (d.kernels[i] < 1 || d.kernels[i] > 4096)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: kernels[%d] = %d, expected 1..4096", i, d.kernels[i]);
    }
    if (d.filters[2] % 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                                             "enc: filters[2] = %d must be even (split into values and attention)", d.filters[2]);
    for (i = 0; i < 2; i++)
        if (d.pools[i] < 1 || d.pools[i] > 4096)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: pools[%d] = %d, expected 1..4096", i, d.pools[i]);
    for (i = 0; i < d.n_hidden; i++)
        if (d.hidden[i] < 1 || d.hidden[i] > 65536)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: hidden[%d] = %d, expected 1..65536", i, d.hidden[i]);
    if (!(d.dropout >= 0.0f && d.dropout < 1.0f))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: dropout = %g, expected [0, 1)", (double)d.dropout);
    if (d.n_in > (1 << 24)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: n_in = %d too large", d.n_in);
    len[0] = ppd__enc_conv_len(d.n_in, d.kernels[0]);
    len[1] = len[0] >= 1 ? ppd__enc_pool_len(len[0], d.pools[0]) : 0;
    len[2] = len[1] >= 1 ? ppd__enc_conv_len(len[1], d.kernels[1]) : 0;
    len[3] = len[2] >= 1 ? ppd__enc_pool_len(len[2], d.pools[1]) : 0;
    len[4] = len[3] >= 1 ? ppd__enc_conv_len(len[3], d.kernels[2]) : 0;
    if (len[0] < 1 || len[1] < 1 || len[2] < 1 || len[3] < 1 || len[4] < 2)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "enc: n_in = %d too short for kernels (%d,%d,%d) and pools (%d,%d): lengths %d,%d,%d,%d,%d; "
                           "the attention needs >= 2 positions (L3 = 1 encodes every spectrum to the same vector)",
                           d.n_in, d.kernels[0], d.kernels[1], d.kernels[2], d.pools[0], d.pools[1],
                           len[0], len[1], len[2], len[3], len[4]);
    if ((double)d.filters[0] * d.kernels[1] * len[2] > 1.5e9 || (double)d.filters[1] * d.kernels[2] * len[4] > 1.5e9 ||
        (double)d.filters[0] * len[0] > 1.5e9)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: layer sizes too large");
    *out = d;
    return PPD_OK;
}

/* Lay the parameters out from base (NULL: count only); returns the count. */
static size_t ppd__enc_layout(const ppd_enc_desc *d, const int *width, int n_layers, float *base, ppd_enc_params *p) {
    size_t off = 0;
    int i, cin = 1;
    ppd_enc_params q;
    memset(&q, 0, sizeof q);
#define PPD__ENC_TAKE(ptr, cnt) do { (ptr) = base ? base + off : NULL; off += (size_t)(cnt); } while (0)
    for (i = 0; i < 3; i++) {
        PPD__ENC_TAKE(q.cw[i], (size_t)d->filters[i] * cin * d->kernels[i]);
        PPD__ENC_TAKE(q.cb[i], d->filters[i]);
        PPD__ENC_TAKE(q.ca[i], d->filters[i]);
        cin = d->filters[i];
    }
    for (i = 0; i < n_layers; i++) {
        PPD__ENC_TAKE(q.mw[i], (size_t)width[i + 1] * width[i]);
        PPD__ENC_TAKE(q.mb[i], width[i + 1]);
        if (i < n_layers - 1) PPD__ENC_TAKE(q.ma[i], width[i + 1]);
    }
#undef PPD__ENC_TAKE
    if (p) *p = q;
    return off;
}

static void ppd__enc_widths(const ppd_enc_desc *d, int *width, int *n_layers) {
    int i;
    width[0] = d->filters[2] / 2 + (d->paper_exact ? 0 : 1);
    for (i = 0; i < d->n_hidden; i++) width[i + 1] = d->hidden[i];
    width[d->n_hidden + 1] = d->n_latent;
    *n_layers = d->n_hidden + 1;
}

PPD_API ppd_status ppd_enc_count_params(const ppd_enc_desc *desc, size_t *n, ppd_err *err) {
    ppd_enc_desc d;
    int width[PPD_ENC_MAX_HIDDEN + 2], nl;
    if (!n) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_count_params: n is NULL");
    PPD__TRY(ppd_enc_desc_defaults(desc, &d, err));
    ppd__enc_widths(&d, width, &nl);
    *n = ppd__enc_layout(&d, width, nl, NULL, NULL);
    return PPD_OK;
}

/* torch default init: U(+-1/sqrt(fan_in)) for weights and biases, PReLU 0.25. */
static void ppd__enc_uniform(ppd_rng *rng, float *w, size_t n, double bound) {
    size_t i;
    for (i = 0; i < n; i++) w[i] = (float)((2.0 * ppd_rng_uniform(rng) - 1.0) * bound);
}

static ppd_status ppd__enc_init_weights(ppd_enc *enc, ppd_rng *rng) {
    const ppd_enc_desc *d;
    int i, cin = 1;
    if (!enc || !enc->params || !rng) return ppd_err_set(enc ? &enc->err : NULL, PPD_ERR_INVALID_ARG, "enc_init_weights: NULL argument");
    d = &enc->d;
    for (i = 0; i < 3; i++) {
        size_t fan = (size_t)cin * d->kernels[i], j;
        double bnd = 1.0 / sqrt((double)fan);
        ppd__enc_uniform(rng, enc->p.cw[i], (size_t)d->filters[i] * fan, bnd);
        ppd__enc_uniform(rng, enc->p.cb[i], (size_t)d->filters[i], bnd);
        for (j = 0; j < (size_t)d->filters[i]; j++) enc->p.ca[i][j] = 0.25f;
        cin = d->filters[i];
    }
    for (i = 0; i < enc->n_layers; i++) {
        double bnd = 1.0 / sqrt((double)enc->width[i]);
        int j;
        ppd__enc_uniform(rng, enc->p.mw[i], (size_t)enc->width[i + 1] * enc->width[i], bnd);
        ppd__enc_uniform(rng, enc->p.mb[i], (size_t)enc->width[i + 1], bnd);
        if (i < enc->n_layers - 1) for (j = 0; j < enc->width[i + 1]; j++) enc->p.ma[i][j] = 0.25f;
    }
    enc->aux_mean = 0.0f; enc->aux_std = 1.0f;
    for (i = 0; i < d->n_latent; i++) { enc->theta_mean[i] = 0.0f; enc->theta_std[i] = 1.0f; }
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_create(ppd_enc *enc, const ppd_enc_desc *desc, ppd_rng *rng, ppd_err *err) {
    ppd_enc_desc d;
    size_t np;
    int i;
    if (!enc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_create: enc is NULL");
    memset(enc, 0, sizeof *enc);
    PPD__TRY(ppd_enc_desc_defaults(desc, &d, err));
    enc->d = d;
    ppd__enc_widths(&d, enc->width, &enc->n_layers);
    enc->len[0] = ppd__enc_conv_len(d.n_in, d.kernels[0]);
    enc->len[1] = ppd__enc_pool_len(enc->len[0], d.pools[0]);
    enc->len[2] = ppd__enc_conv_len(enc->len[1], d.kernels[1]);
    enc->len[3] = ppd__enc_pool_len(enc->len[2], d.pools[1]);
    enc->len[4] = ppd__enc_conv_len(enc->len[3], d.kernels[2]);
    enc->len[5] = enc->width[0];
    np = ppd__enc_layout(&d, enc->width, enc->n_layers, NULL, NULL);
    enc->n_params = np;
    enc->params = (float *)ppd_calloc(&d.allocator, np, sizeof(float));
    enc->grads = (float *)ppd_calloc(&d.allocator, np, sizeof(float));
    enc->theta_mean = (float *)ppd_calloc(&d.allocator, (size_t)d.n_latent, sizeof(float));
    enc->theta_std = (float *)ppd_calloc(&d.allocator, (size_t)d.n_latent, sizeof(float));
    if (!enc->params || !enc->grads || !enc->theta_mean || !enc->theta_std) {
        ppd_enc_destroy(enc);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "enc_create: %lu parameters", (unsigned long)np);
    }
    ppd__enc_layout(&d, enc->width, enc->n_layers, enc->params, &enc->p);
    ppd__enc_layout(&d, enc->width, enc->n_layers, enc->grads, &enc->g);
    enc->aux_mean = 0.0f; enc->aux_std = 1.0f;
    for (i = 0; i < d.n_latent; i++) enc->theta_std[i] = 1.0f;
    if (rng) PPD__TRY(ppd_enc_init_weights(enc, rng, err));
    return PPD_OK;
}

PPD_API void ppd_enc_destroy(ppd_enc *enc) {
    if (!enc) return;
    ppd_free(&enc->d.allocator, enc->params);
    ppd_free(&enc->d.allocator, enc->grads);
    ppd_free(&enc->d.allocator, enc->theta_mean);
    ppd_free(&enc->d.allocator, enc->theta_std);
    enc->params = enc->grads = enc->theta_mean = enc->theta_std = NULL;
}

/* ---- workspace ---- */

/* Carve n elements of size sz from *cur (64-byte aligned). base NULL: count. */
static void *ppd__enc_carve(unsigned char *base, size_t *cur, size_t n, size_t sz) {
    size_t at = (*cur + 63) & ~(size_t)63;
    *cur = at + n * sz;
    return base ? (void *)(base + at) : NULL;
}

static size_t ppd__enc_chunk_layout(const ppd_enc *e, int train, int G, unsigned char *base, ppd__enc_chunk *c) {
    const ppd_enc_desc *d = &e->d;
    size_t cur = 0, fs = sizeof(float), g = (size_t)G;
    const int *len = e->len;
    int F0 = d->filters[0], F1 = d->filters[1], F2 = d->filters[2], i, drop = d->dropout > 0.0f, wmax = 0;
    size_t n1 = (size_t)F0 * len[0], n2 = (size_t)F1 * len[2], n3 = (size_t)F2 * len[4];
    size_t c2 = (size_t)F0 * d->kernels[1] * len[2], c3 = (size_t)F1 * d->kernels[2] * len[4];
    c->xp = (float *)ppd__enc_carve(base, &cur, g * ((size_t)d->n_in + 2 * (size_t)(d->kernels[0] / 2)), fs);
    c->nrm = (double *)ppd__enc_carve(base, &cur, g, sizeof(double));
    c->xh[0] = (float *)ppd__enc_carve(base, &cur, g * n1, fs);
    c->xh[1] = (float *)ppd__enc_carve(base, &cur, g * n2, fs);
    c->xh[2] = (float *)ppd__enc_carve(base, &cur, g * n3, fs);
    c->rs[0] = (float *)ppd__enc_carve(base, &cur, g * F0, fs);
    c->rs[1] = (float *)ppd__enc_carve(base, &cur, g * F1, fs);
    c->rs[2] = (float *)ppd__enc_carve(base, &cur, g * F2, fs);
    c->pl[0] = (float *)ppd__enc_carve(base, &cur, g * F0 * len[1], fs);
    c->pl[1] = (float *)ppd__enc_carve(base, &cur, g * F1 * len[3], fs);
    c->am[0] = (int *)ppd__enc_carve(base, &cur, g * F0 * len[1], sizeof(int));
    c->am[1] = (int *)ppd__enc_carve(base, &cur, g * F1 * len[3], sizeof(int));
    c->col[0] = (float *)ppd__enc_carve(base, &cur, g * c2, fs);
    c->col[1] = (float *)ppd__enc_carve(base, &cur, g * c3, fs);
    c->z3 = (float *)ppd__enc_carve(base, &cur, g * n3, fs);
    c->row = (float *)ppd__enc_carve(base, &cur, (size_t)PPD__MAX(len[0], len[2]), fs);
    c->sm = (float *)ppd__enc_carve(base, &cur, g * (F2 / 2) * len[4], fs);
    for (i = 0; i <= e->n_layers; i++) {
        c->act[i] = (float *)ppd__enc_carve(base, &cur, g * e->width[i], fs);
        if (e->width[i] > wmax) wmax = e->width[i];
    }
    for (i = 0; i < e->n_layers; i++) c->pre[i] = (float *)ppd__enc_carve(base, &cur, g * e->width[i + 1], fs);
    for (i = 0; i < 3; i++) c->dm[i] = NULL;
    for (i = 0; i <= PPD_ENC_MAX_HIDDEN; i++) c->dmm[i] = NULL;
    c->dz = c->dcol = c->dpl = c->dlat = c->dfeat = NULL; c->dv[0] = c->dv[1] = NULL;
    if (train) {
        size_t mz = PPD__MAX(n1, g * PPD__MAX(n2, n3)), mc = g * PPD__MAX(c2, c3);
        size_t mp = PPD__MAX((size_t)F0 * len[1], (size_t)F1 * len[3]);
        if (drop) {
            c->dm[0] = (float *)ppd__enc_carve(base, &cur, g * n1, fs);
            c->dm[1] = (float *)ppd__enc_carve(base, &cur, g * n2, fs);
            c->dm[2] = (float *)ppd__enc_carve(base, &cur, g * n3, fs);
            for (i = 0; i < e->n_layers; i++) c->dmm[i] = (float *)ppd__enc_carve(base, &cur, g * e->width[i + 1], fs);
        }
        c->dz = (float *)ppd__enc_carve(base, &cur, mz, fs);
        c->dcol = (float *)ppd__enc_carve(base, &cur, mc, fs);
        c->dpl = (float *)ppd__enc_carve(base, &cur, mp, fs);
        c->dlat = (float *)ppd__enc_carve(base, &cur, g * d->n_latent, fs);
        c->dfeat = (float *)ppd__enc_carve(base, &cur, g * e->width[0], fs);
        c->dv[0] = (float *)ppd__enc_carve(base, &cur, (size_t)wmax, fs);
        c->dv[1] = (float *)ppd__enc_carve(base, &cur, (size_t)wmax, fs);
    }
    return cur + 64;
}

/* Spectra per GEMM group: enough columns for conv3 to fill the GEMM's
   32-wide tiles (G L3 >= ~256), at most 8, and <= ~64 MB of activations. */
static int ppd__enc_group(const ppd_enc *e) {
    const ppd_enc_desc *d = &e->d;
    double per = (double)d->filters[0] * e->len[0] * 3 + (double)d->filters[0] * d->kernels[1] * e->len[2] * 2 +
                 (double)d->filters[1] * e->len[2] * 3 + (double)d->filters[1] * d->kernels[2] * e->len[4] * 2;
    int G = (256 + e->len[4] - 1) / e->len[4];
    if (G > 8) G = 8;
    while (G > 1 && per * 4.0 * G > 64e6) G--;
    return G < 1 ? 1 : G;
}

static void ppd__enc_sig(const ppd_enc *e, int *sig) {
    int i;
    sig[0] = e->d.n_in;
    for (i = 0; i < 5; i++) sig[i + 1] = e->len[i];
    sig[6] = e->width[0];
    sig[7] = e->d.dropout > 0.0f;
}

static ppd_status ppd__enc_ws_make(ppd_enc_ws *ws, const ppd_enc *enc, int n_threads, int train, ppd_err *err) {
    int i;
    if (!ws) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_ws_create: ws is NULL");
    memset(ws, 0, sizeof *ws);
    if (!enc || !enc->params) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_ws_create: encoder not created");
    if (n_threads < 1) n_threads = 1;
    if (n_threads > 256) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_ws_create: n_threads = %d > 256", n_threads);
    ws->n_threads = n_threads;
    ws->train = train;
    ws->n_params = enc->n_params;
    ws->group = ppd__enc_group(enc);
    ppd__enc_sig(enc, ws->sig);
    ws->allocator = enc->d.allocator;
    ws->chunk = (ppd__enc_chunk *)ppd_calloc(&ws->allocator, (size_t)n_threads, sizeof(ppd__enc_chunk));
    if (!ws->chunk) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "enc_ws_create: chunks");
    for (i = 0; i < n_threads; i++) {
        ppd__enc_chunk *c = &ws->chunk[i];
        size_t nb = ppd__enc_chunk_layout(enc, train, ws->group, NULL, c);
        c->mem = (unsigned char *)ppd_malloc(&ws->allocator, nb);
        if (!c->mem) { ppd_enc_ws_destroy(ws); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "enc_ws_create: %lu bytes", (unsigned long)nb); }
        {   /* align the carve base to 64 bytes */
            unsigned char *b = (unsigned char *)(((uintptr_t)c->mem + 63) & ~(uintptr_t)63);
            ppd__enc_chunk_layout(enc, train, ws->group, b, c);
        }
    }
    if (train && n_threads > 1) {
        ws->gblk = (float *)ppd_calloc(&ws->allocator, (size_t)(n_threads - 1) * enc->n_params, sizeof(float));
        if (!ws->gblk) { ppd_enc_ws_destroy(ws); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "enc_ws_create: gradient blocks"); }
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_ws_create(ppd_enc_ws *ws, const ppd_enc *enc, int n_threads, ppd_err *err) {
    return ppd__enc_ws_make(ws, enc, n_threads, 0, err);
}
PPD_API ppd_status ppd_enc_ws_create_train(ppd_enc_ws *ws, const ppd_enc *enc, int n_threads, ppd_err *err) {
    return ppd__enc_ws_make(ws, enc, n_threads, 1, err);
}
PPD_API void ppd_enc_ws_destroy(ppd_enc_ws *ws) {
    int i;
    if (!ws) return;
    if (ws->chunk) for (i = 0; i < ws->n_threads; i++) ppd_free(&ws->allocator, ws->chunk[i].mem);
    ppd_free(&ws->allocator, ws->chunk);
    ppd_free(&ws->allocator, ws->gblk);
    ws->chunk = NULL; ws->gblk = NULL;
}

/* ---- kernels (one spectrum) ---- */

/* The per-group forward and backward passes (block 1's direct convolution,
   instance norm, PReLU, pooling, im2col, and the reductions below, inlined
   into them) are compiled for several ISAs (PPD__HOT, >>core); the GEMMs
   inside dispatch on their own (>>gemm). */
#define PPD__ENC_HOT PPD__HOT

/* Reductions with PPD__ENC_LANES independent partial sums, so the compiler
   vectorises them without reassociating (no -ffast-math); the order is
   fixed, so results stay deterministic. */
#define PPD__ENC_LANES 16
static double ppd__enc_sum(const float *PPD_RESTRICT a, int n) {
    float acc[PPD__ENC_LANES];
    double s = 0.0;
    int l, k;
    for (k = 0; k < PPD__ENC_LANES; k++) acc[k] = 0.0f;
    for (l = 0; l + PPD__ENC_LANES <= n; l += PPD__ENC_LANES)
        for (k = 0; k < PPD__ENC_LANES; k++) acc[k] += a[l + k];
    for (k = 0; k < PPD__ENC_LANES; k++) s += (double)acc[k];
    for (; l < n; l++) s += (double)a[l];
    return s;
}
static double ppd__enc_dot(const float *PPD_RESTRICT a, const float *PPD_RESTRICT b, int n) {
    float acc[PPD__ENC_LANES];
    double s = 0.0;
    int l, k;
    for (k = 0; k < PPD__ENC_LANES; k++) acc[k] = 0.0f;
    for (l = 0; l + PPD__ENC_LANES <= n; l += PPD__ENC_LANES)
        for (k = 0; k < PPD__ENC_LANES; k++) acc[k] += a[l + k] * b[l + k];
    for (k = 0; k < PPD__ENC_LANES; k++) s += (double)acc[k];
    for (; l < n; l++) s += (double)a[l] * (double)b[l];
    return s;
}
/* sum (a - m)^2 */
static double ppd__enc_sqdev(const float *PPD_RESTRICT a, float m, int n) {
    float acc[PPD__ENC_LANES];
    double s = 0.0;
    int l, k;
    for (k = 0; k < PPD__ENC_LANES; k++) acc[k] = 0.0f;
    for (l = 0; l + PPD__ENC_LANES <= n; l += PPD__ENC_LANES)
        for (k = 0; k < PPD__ENC_LANES; k++) { float t = a[l + k] - m; acc[k] += t * t; }
    for (k = 0; k < PPD__ENC_LANES; k++) s += (double)acc[k];
    for (; l < n; l++) { double t = a[l] - m; s += t * t; }
    return s;
}

/* y(L) row <- (y + b - mean) * rstd (two-pass, biased variance, eps 1e-5);
   returns rstd. The bias cancels mathematically; it is added anyway so the
   forward is the torch one bit for bit in exact arithmetic. */
static float ppd__enc_instnorm_row(float *PPD_RESTRICT y, float b, int L) {
    float m, r;
    int l;
    if (b != 0.0f) for (l = 0; l < L; l++) y[l] += b;
    m = (float)(ppd__enc_sum(y, L) / L);
    r = (float)(1.0 / sqrt(ppd__enc_sqdev(y, m, L) / L + 1e-5));
    for (l = 0; l < L; l++) y[l] = (y[l] - m) * r;
    return r;
}

/* dx = rstd (dy - mean(dy) - xh mean(dy xh)), in place on dy. */
static void ppd__enc_instnorm_back_row(float *PPD_RESTRICT dy, const float *PPD_RESTRICT xh, float r, int L) {
    float a = (float)(ppd__enc_sum(dy, L) / L), b = (float)(ppd__enc_dot(dy, xh, L) / L);
    int l;
    for (l = 0; l < L; l++) dy[l] = r * (dy[l] - a - xh[l] * b);
}

/* v(L) = PReLU(x; slope a) * mask (mask may be NULL). */
static void ppd__enc_prelu_row(const float *PPD_RESTRICT x, const float *PPD_RESTRICT mask, float a, int L,
                               float *PPD_RESTRICT v) {
    int l;
    for (l = 0; l < L; l++) v[l] = x[l] > 0.0f ? x[l] : a * x[l];
    if (mask) for (l = 0; l < L; l++) v[l] *= mask[l];
}

/* Max-pool of one row v(L) (size = stride = Q, pad Q/2 with -inf) ->
   out(P), first argmax positions am(P). */
static void ppd__enc_pool_row(const float *PPD_RESTRICT v, int L, int Q, int P, float *PPD_RESTRICT out, int *PPD_RESTRICT am) {
    int j, l, pad = Q / 2;
    for (j = 0; j < P; j++) {
        int lo = j * Q - pad, hi = lo + Q, arg;
        float best;
        if (lo < 0) lo = 0;
        if (hi > L) hi = L;
        best = v[lo]; arg = lo;
        for (l = lo + 1; l < hi; l++) {
            int take = v[l] > best;
            best = take ? v[l] : best;
            arg = take ? l : arg;
        }
        out[j] = best;
        am[j] = arg;
    }
}

/* col(C K, Lo) with row stride ldc from x(C, Lin), zero padding pad, stride 1. */
static void ppd__enc_im2col(const float *x, int C, int Lin, int K, int pad, int Lo, float *col, int ldc) {
    int c, t, l;
    for (c = 0; c < C; c++)
        for (t = 0; t < K; t++) {
            float *PPD_RESTRICT dst = col + ((size_t)c * K + t) * ldc;
            const float *PPD_RESTRICT src = x + (size_t)c * Lin;
            int off = t - pad, lo = off < 0 ? -off : 0, hi = Lin - off < Lo ? Lin - off : Lo;
            if (hi < lo) hi = lo;
            for (l = 0; l < lo; l++) dst[l] = 0.0f;
            for (l = lo; l < hi; l++) dst[l] = src[l + off];
            for (l = hi; l < Lo; l++) dst[l] = 0.0f;
        }
}

/* dx(C, Lin) = col2im(dcol(C K, Lo), row stride ldc) (overwrites dx). */
static void ppd__enc_col2im(const float *dcol, int C, int Lin, int K, int pad, int Lo, int ldc, float *dx) {
    int c, t, l;
    memset(dx, 0, (size_t)C * Lin * sizeof(float));
    for (c = 0; c < C; c++)
        for (t = 0; t < K; t++) {
            const float *PPD_RESTRICT src = dcol + ((size_t)c * K + t) * ldc;
            float *PPD_RESTRICT dst = dx + (size_t)c * Lin;
            int off = t - pad, lo = off < 0 ? -off : 0, hi = Lin - off < Lo ? Lin - off : Lo;
            for (l = lo; l < hi; l++) dst[l + off] += src[l];
        }
}

/* Dropout masks of group member g from r, in a fixed order. */
static void ppd__enc_fill_masks(const ppd_enc *e, ppd__enc_chunk *c, int g, ppd_rng *r) {
    float p = e->d.dropout, keep = 1.0f / (1.0f - p);
    size_t n[3], i;
    int b, k;
    n[0] = (size_t)e->d.filters[0] * e->len[0];
    n[1] = (size_t)e->d.filters[1] * e->len[2];
    n[2] = (size_t)e->d.filters[2] * e->len[4];
    for (b = 0; b < 3; b++) {
        float *m = c->dm[b] + (size_t)g * n[b];
        for (i = 0; i < n[b]; i++) m[i] = ppd_rng_uniform_f(r) < p ? 0.0f : keep;
    }
    for (k = 0; k < e->n_layers; k++) {
        float *m = c->dmm[k] + (size_t)g * e->width[k + 1];
        for (i = 0; i < (size_t)e->width[k + 1]; i++) m[i] = ppd_rng_uniform_f(r) < p ? 0.0f : keep;
    }
}

/* Forward of gn <= G spectra x(gn, L); latents land in act[n_layers]
   (gn x S). masks: use the dropout masks. A bad input returns
   PPD_ERR_NOT_FINITE with its group index in *bad. */
PPD__ENC_HOT static ppd_status ppd__enc_fwdG(const ppd_enc *e, ppd__enc_chunk *c, const float *x, int gn, int masks, int *bad) {
    const ppd_enc_desc *d = &e->d;
    const ppd_enc_params *P = &e->p;
    const int *len = e->len;
    int L = d->n_in, F0 = d->filters[0], F1 = d->filters[1], F2 = d->filters[2], nf = F2 / 2;
    int K0 = d->kernels[0], K1 = d->kernels[1], K2 = d->kernels[2], p0 = K0 / 2;
    int ld2 = gn * len[2], ld3 = gn * len[4], sxp = L + 2 * p0, o, l, t, k, i, g;
    size_t n1 = (size_t)F0 * len[0], n2 = (size_t)F1 * len[2], n3 = (size_t)F2 * len[4];
    /* block 1 per spectrum, then its im2col into the group's conv2 matrix */
    for (g = 0; g < gn; g++) {
        const float *xg = x + (size_t)g * L;
        float *xp = c->xp + (size_t)g * sxp, *xh = c->xh[0] + (size_t)g * n1, inv;
        double s = 0.0, norm;
        for (l = 0; l < L; l++) {
            if (!isfinite(xg[l])) { *bad = g; return PPD_ERR_NOT_FINITE; }
            s += fabs((double)xg[l]);
        }
        norm = s / L;
        if (!(norm > 0.0) || !isfinite(norm) || !isfinite(1.0 / norm)) { *bad = g; return PPD_ERR_NOT_FINITE; }
        c->nrm[g] = norm;
        inv = (float)(1.0 / norm);
        for (l = 0; l < p0; l++) xp[l] = 0.0f;
        for (l = 0; l < L; l++) xp[p0 + l] = xg[l] * inv;
        for (l = p0 + L; l < sxp; l++) xp[l] = 0.0f;
        for (o = 0; o < F0; o++) {   /* direct conv: one input channel */
            float *y = xh + (size_t)o * len[0];
            const float *w = P->cw[0] + (size_t)o * K0;
            for (l = 0; l < len[0]; l++) y[l] = 0.0f;
            for (t = 0; t < K0; t++) {
                float wt = w[t];
                const float *xs = xp + t;
                for (l = 0; l < len[0]; l++) y[l] += wt * xs[l];
            }
            c->rs[0][(size_t)g * F0 + o] = ppd__enc_instnorm_row(y, P->cb[0][o], len[0]);
            ppd__enc_prelu_row(y, masks ? c->dm[0] + (size_t)g * n1 + (size_t)o * len[0] : NULL, P->ca[0][o], len[0], c->row);
            ppd__enc_pool_row(c->row, len[0], d->pools[0], len[1], c->pl[0] + ((size_t)g * F0 + o) * len[1],
                              c->am[0] + ((size_t)g * F0 + o) * len[1]);
        }
        ppd__enc_im2col(c->pl[0] + (size_t)g * F0 * len[1], F0, len[1], K1, K1 / 2, len[2], c->col[0] + (size_t)g * len[2], ld2);
    }
    /* block 2: one GEMM for the group */
    PPD__TRY(ppd_sgemm(0, 0, F1, ld2, F0 * K1, 1.0f, P->cw[1], F0 * K1, c->col[0], ld2, 0.0f, c->xh[1], ld2));
    for (g = 0; g < gn; g++) {
        for (o = 0; o < F1; o++) {
            float *y = c->xh[1] + (size_t)o * ld2 + (size_t)g * len[2];
            c->rs[1][(size_t)g * F1 + o] = ppd__enc_instnorm_row(y, P->cb[1][o], len[2]);
            ppd__enc_prelu_row(y, masks ? c->dm[1] + (size_t)g * n2 + (size_t)o * len[2] : NULL, P->ca[1][o], len[2], c->row);
            ppd__enc_pool_row(c->row, len[2], d->pools[1], len[3], c->pl[1] + ((size_t)g * F1 + o) * len[3],
                              c->am[1] + ((size_t)g * F1 + o) * len[3]);
        }
        ppd__enc_im2col(c->pl[1] + (size_t)g * F1 * len[3], F1, len[3], K2, K2 / 2, len[4], c->col[1] + (size_t)g * len[4], ld3);
    }
    /* block 3 */
    PPD__TRY(ppd_sgemm(0, 0, F2, ld3, F1 * K2, 1.0f, P->cw[2], F1 * K2, c->col[1], ld3, 0.0f, c->xh[2], ld3));
    for (g = 0; g < gn; g++) {
        float *feat = c->act[0] + (size_t)g * e->width[0];
        for (o = 0; o < F2; o++) {
            size_t at = (size_t)o * ld3 + (size_t)g * len[4];
            c->rs[2][(size_t)g * F2 + o] = ppd__enc_instnorm_row(c->xh[2] + at, P->cb[2][o], len[4]);
            ppd__enc_prelu_row(c->xh[2] + at, masks ? c->dm[2] + (size_t)g * n3 + (size_t)o * len[4] : NULL, P->ca[2][o], len[4],
                               c->z3 + at);
        }
        /* attention: f_k = sum_l h_{k,l} softmax_l(a_{k,l}) */
        for (k = 0; k < nf; k++) {
            size_t at = (size_t)k * ld3 + (size_t)g * len[4];
            const float *h = c->z3 + at, *a = c->z3 + at + (size_t)nf * ld3;
            float *sm = c->sm + at, mx = a[0];
            double se = 0.0, f = 0.0;
            for (l = 1; l < len[4]; l++) if (a[l] > mx) mx = a[l];
            for (l = 0; l < len[4]; l++) { sm[l] = expf(a[l] - mx); se += (double)sm[l]; }
            for (l = 0; l < len[4]; l++) { sm[l] = (float)((double)sm[l] / se); f += (double)h[l] * (double)sm[l]; }
            feat[k] = (float)f;
        }
        if (!d->paper_exact) feat[nf] = (float)((log10(c->nrm[g]) - (double)e->aux_mean) / (double)e->aux_std);
        /* MLP */
        for (i = 0; i < e->n_layers; i++) {
            int ni = e->width[i], no = e->width[i + 1], last = i == e->n_layers - 1;
            const float *in = c->act[i] + (size_t)g * ni;
            float *pre = c->pre[i] + (size_t)g * no, *out = c->act[i + 1] + (size_t)g * no;
            for (o = 0; o < no; o++) pre[o] = (float)ppd__enc_dot(P->mw[i] + (size_t)o * ni, in, ni) + P->mb[i][o];
            if (last) for (o = 0; o < no; o++) out[o] = pre[o];
            else for (o = 0; o < no; o++) out[o] = pre[o] > 0.0f ? pre[o] : P->ma[i][o] * pre[o];
            if (masks) { const float *m = c->dmm[i] + (size_t)g * no; for (o = 0; o < no; o++) out[o] *= m[o]; }
        }
    }
    return PPD_OK;
}

/* PReLU(+mask) backward over n values: dz holds d(out); becomes d(in).
   Adds the slope gradient into *da. */
static void ppd__enc_prelu_back(float *PPD_RESTRICT dz, const float *PPD_RESTRICT x, const float *mask, float a, int n, float *da) {
    float acc[PPD__ENC_LANES];
    double ga = 0.0;
    int l, k;
    if (mask) for (l = 0; l < n; l++) dz[l] *= mask[l];
    for (k = 0; k < PPD__ENC_LANES; k++) acc[k] = 0.0f;
    for (l = 0; l + PPD__ENC_LANES <= n; l += PPD__ENC_LANES)
        for (k = 0; k < PPD__ENC_LANES; k++) acc[k] += x[l + k] > 0.0f ? 0.0f : dz[l + k] * x[l + k];
    for (k = 0; k < PPD__ENC_LANES; k++) ga += (double)acc[k];
    for (; l < n; l++) ga += (double)(x[l] > 0.0f ? 0.0f : dz[l] * x[l]);
    for (l = 0; l < n; l++) dz[l] = x[l] > 0.0f ? dz[l] : a * dz[l];
    *da += (float)ga;
}

/* Backward of the group after ppd__enc_fwdG (same chunk), given
   c->dlat (gn x S); adds into the gradient block G. */
PPD__ENC_HOT static ppd_status ppd__enc_bwdG(const ppd_enc *e, ppd__enc_chunk *c, int gn, int masks, const ppd_enc_params *G) {
    const ppd_enc_desc *d = &e->d;
    const ppd_enc_params *P = &e->p;
    const int *len = e->len;
    int F0 = d->filters[0], F1 = d->filters[1], F2 = d->filters[2], nf = F2 / 2, S = d->n_latent;
    int K0 = d->kernels[0], K1 = d->kernels[1], K2 = d->kernels[2], sxp = d->n_in + 2 * (K0 / 2);
    int ld2 = gn * len[2], ld3 = gn * len[4], i, o, k, l, t, j, g;
    size_t n1 = (size_t)F0 * len[0], n2 = (size_t)F1 * len[2], n3 = (size_t)F2 * len[4];
    float *dz = c->dz;
    for (g = 0; g < gn; g++) {
        float *dout = c->dv[0], *din = c->dv[1];
        /* MLP */
        for (o = 0; o < S; o++) dout[o] = c->dlat[(size_t)g * S + o];
        for (i = e->n_layers - 1; i >= 0; i--) {
            int ni = e->width[i], no = e->width[i + 1], last = i == e->n_layers - 1;
            const float *in = c->act[i] + (size_t)g * ni, *pre = c->pre[i] + (size_t)g * no;
            if (masks) { const float *m = c->dmm[i] + (size_t)g * no; for (o = 0; o < no; o++) dout[o] *= m[o]; }
            if (!last)
                for (o = 0; o < no; o++)
                    if (!(pre[o] > 0.0f)) { G->ma[i][o] += dout[o] * pre[o]; dout[o] *= P->ma[i][o]; }
            for (k = 0; k < ni; k++) din[k] = 0.0f;
            for (o = 0; o < no; o++) {
                const float *w = P->mw[i] + (size_t)o * ni;
                float *gw = G->mw[i] + (size_t)o * ni, go = dout[o];
                G->mb[i][o] += go;
                for (k = 0; k < ni; k++) { gw[k] += go * in[k]; din[k] += go * w[k]; }
            }
            { float *tmp = dout; dout = din; din = tmp; }
        }
        /* attention: dout holds d(features); the aux input has no upstream */
        for (k = 0; k < nf; k++) {
            size_t at = (size_t)k * ld3 + (size_t)g * len[4];
            const float *h = c->z3 + at, *sm = c->sm + at;
            float *dh = dz + at, *da = dz + at + (size_t)nf * ld3;
            float df = dout[k], f = c->act[0][(size_t)g * e->width[0] + k];
            for (l = 0; l < len[4]; l++) { dh[l] = df * sm[l]; da[l] = sm[l] * df * (h[l] - f); }
        }
        /* block 3: PReLU, instnorm */
        for (o = 0; o < F2; o++) {
            size_t at = (size_t)o * ld3 + (size_t)g * len[4];
            ppd__enc_prelu_back(dz + at, c->xh[2] + at, masks ? c->dm[2] + (size_t)g * n3 + (size_t)o * len[4] : NULL,
                                P->ca[2][o], len[4], &G->ca[2][o]);
            ppd__enc_instnorm_back_row(dz + at, c->xh[2] + at, c->rs[2][(size_t)g * F2 + o], len[4]);
            G->cb[2][o] += (float)ppd__enc_sum(dz + at, len[4]);
        }
    }
    /* conv3 for the group */
    PPD__TRY(ppd_sgemm(0, 1, F2, F1 * K2, ld3, 1.0f, dz, ld3, c->col[1], ld3, 1.0f, G->cw[2], F1 * K2));
    PPD__TRY(ppd_sgemm(1, 0, F1 * K2, ld3, F2, 1.0f, P->cw[2], F1 * K2, dz, ld3, 0.0f, c->dcol, ld3));
    /* pool 2 -> block 2 */
    memset(dz, 0, (size_t)F1 * ld2 * sizeof(float));
    for (g = 0; g < gn; g++) {
        const int *am = c->am[1] + (size_t)g * F1 * len[3];
        ppd__enc_col2im(c->dcol + (size_t)g * len[4], F1, len[3], K2, K2 / 2, len[4], ld3, c->dpl);
        for (o = 0; o < F1; o++) {
            float *dr = dz + (size_t)o * ld2 + (size_t)g * len[2];
            for (j = 0; j < len[3]; j++) dr[am[(size_t)o * len[3] + j]] += c->dpl[(size_t)o * len[3] + j];
        }
        for (o = 0; o < F1; o++) {
            size_t at = (size_t)o * ld2 + (size_t)g * len[2];
            ppd__enc_prelu_back(dz + at, c->xh[1] + at, masks ? c->dm[1] + (size_t)g * n2 + (size_t)o * len[2] : NULL,
                                P->ca[1][o], len[2], &G->ca[1][o]);
            ppd__enc_instnorm_back_row(dz + at, c->xh[1] + at, c->rs[1][(size_t)g * F1 + o], len[2]);
            G->cb[1][o] += (float)ppd__enc_sum(dz + at, len[2]);
        }
    }
    PPD__TRY(ppd_sgemm(0, 1, F1, F0 * K1, ld2, 1.0f, dz, ld2, c->col[0], ld2, 1.0f, G->cw[1], F0 * K1));
    PPD__TRY(ppd_sgemm(1, 0, F0 * K1, ld2, F1, 1.0f, P->cw[1], F0 * K1, dz, ld2, 0.0f, c->dcol, ld2));
    /* pool 1 -> block 1, per spectrum (dz is free again) */
    for (g = 0; g < gn; g++) {
        const int *am = c->am[0] + (size_t)g * F0 * len[1];
        const float *xh = c->xh[0] + (size_t)g * n1, *xp = c->xp + (size_t)g * sxp;
        ppd__enc_col2im(c->dcol + (size_t)g * len[2], F0, len[1], K1, K1 / 2, len[2], ld2, c->dpl);
        memset(dz, 0, n1 * sizeof(float));
        for (o = 0; o < F0; o++)
            for (j = 0; j < len[1]; j++) dz[(size_t)o * len[0] + am[(size_t)o * len[1] + j]] += c->dpl[(size_t)o * len[1] + j];
        for (o = 0; o < F0; o++) {
            float *gr = dz + (size_t)o * len[0], *gw = G->cw[0] + (size_t)o * K0;
            ppd__enc_prelu_back(gr, xh + (size_t)o * len[0], masks ? c->dm[0] + (size_t)g * n1 + (size_t)o * len[0] : NULL,
                                P->ca[0][o], len[0], &G->ca[0][o]);
            ppd__enc_instnorm_back_row(gr, xh + (size_t)o * len[0], c->rs[0][(size_t)g * F0 + o], len[0]);
            G->cb[0][o] += (float)ppd__enc_sum(gr, len[0]);
            for (t = 0; t < K0; t++) gw[t] += (float)ppd__enc_dot(gr, xp + t, len[0]);
        }
    }
    return PPD_OK;
}

/* ---- batch drivers ---- */

static ppd_status ppd__enc_check_ws(const ppd_enc *enc, const ppd_enc_ws *ws, int need_train, ppd_err *err) {
    if (!enc || !enc->params) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: encoder not created");
    if (!ws || !ws->chunk) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: workspace not created");
    {
        int sig[8], i, same = ws->n_params == enc->n_params;
        ppd__enc_sig(enc, sig);
        for (i = 0; i < 8; i++) same &= sig[i] == ws->sig[i];
        if (!same)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: workspace made for another encoder (n_in %d, %lu parameters; "
                               "this one n_in %d, %lu)", ws->sig[0], (unsigned long)ws->n_params, enc->d.n_in,
                               (unsigned long)enc->n_params);
    }
    if (need_train && !ws->train)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: loss_grad needs a workspace from ppd_enc_ws_create_train");
    return PPD_OK;
}

static ppd_status ppd__enc_chunk_err(const ppd_enc_ws *ws, ppd_err *err) {
    int c;
    for (c = 0; c < ws->n_threads; c++) {
        const ppd__enc_chunk *ch = &ws->chunk[c];
        if (ch->st == PPD_ERR_NOT_FINITE)
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "enc: spectrum %d has a non-finite value or a zero norm", ch->bad);
        if (ch->st != PPD_OK)
            return ppd_err_set(err, ch->st, "enc: %s in spectrum %d", ppd_status_str(ch->st), ch->bad);
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_forward(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, int n,
                                   float *latent, ppd_err *err) {
    int T, c, team;
    double t0;
    PPD__TRY(ppd__enc_check_ws(enc, ws, 0, err));
    if (!x || !latent || n < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_forward: x, latent must be non-NULL and n = %d >= 1", n);
    T = ws->n_threads;
    team = ppd__team_size(&ws->chunk[0].team[0], PPD__MIN(T, n));
    t0 = ppd__team_clock();
    /* Chunks are fixed by T and own their buffers, so the team size (1 or
       T, whichever runs faster here: ppd__team_size) and a dynamic schedule
       (a thread on a busy core takes fewer) change no bit. */
    PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1))
    for (c = 0; c < T; c++) {
        ppd__enc_chunk *ch = &ws->chunk[c];
        int lo = (int)((long)n * c / T), hi = (int)((long)n * (c + 1) / T), i, S = enc->d.n_latent;
        ch->st = PPD_OK; ch->bad = -1;
        for (i = lo; i < hi; i += ws->group) {
            int gn = PPD__MIN(ws->group, hi - i), bad = 0;
            ppd_status s = ppd__enc_fwdG(enc, ch, x + (size_t)i * enc->d.n_in, gn, 0, &bad);
            if (s != PPD_OK) { ch->st = s; ch->bad = i + bad; break; }
            memcpy(latent + (size_t)i * S, ch->act[enc->n_layers], (size_t)gn * S * sizeof(float));
        }
    }
    ppd__team_record(&ws->chunk[0].team[0], team, ppd__team_clock() - t0, (double)n);
    return ppd__enc_chunk_err(ws, err);
}

PPD_API ppd_status ppd_enc_predict(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, int n,
                                   float *theta_hat, ppd_err *err) {
    int i, j, S;
    PPD__TRY(ppd_enc_forward(enc, ws, x, n, theta_hat, err));
    S = enc->d.n_latent;
    for (i = 0; i < n; i++)
        for (j = 0; j < S; j++) {
            float *v = theta_hat + (size_t)i * S + j;
            *v = enc->theta_mean[j] + enc->theta_std[j] * *v;
        }
    return PPD_OK;
}

static ppd_status ppd__enc_loss_grad(ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *zt, int n,
                                     uint64_t dropout_seed, uint64_t dropout_stream0, double *loss) {
    int T, c, masks, team;
    size_t np, k;
    double tot = 0.0, t0;
    ppd_err *err = enc ? &enc->err : NULL;
    PPD__TRY(ppd__enc_check_ws(enc, ws, 1, err));
    if (!x || !zt || n < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_loss_grad: x, zt must be non-NULL and n = %d >= 1", n);
    T = ws->n_threads;
    np = enc->n_params;
    masks = enc->d.dropout > 0.0f;
    team = ppd__team_size(&ws->chunk[0].team[1], PPD__MIN(T, n));   /* see ppd_enc_forward */
    t0 = ppd__team_clock();
    PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1))
    for (c = 0; c < T; c++) {
        ppd__enc_chunk *ch = &ws->chunk[c];
        int lo = (int)((long)n * c / T), hi = (int)((long)n * (c + 1) / T), i, j, g, S = enc->d.n_latent;
        float *gb = c == 0 ? enc->grads : ws->gblk + (size_t)(c - 1) * np;
        ppd_enc_params G;
        double scale = 2.0 / ((double)n * S);
        ch->st = PPD_OK; ch->bad = -1; ch->loss = 0.0;
        memset(gb, 0, np * sizeof(float));
        ppd__enc_layout(&enc->d, enc->width, enc->n_layers, gb, &G);
        for (i = lo; i < hi; i += ws->group) {
            int gn = PPD__MIN(ws->group, hi - i), bad = 0;
            const float *lat = ch->act[enc->n_layers];
            ppd_status s;
            if (masks)
                for (g = 0; g < gn; g++) {
                    ppd_rng r;
                    ppd_rng_seed(&r, dropout_seed, dropout_stream0 + (uint64_t)(i + g));
                    ppd__enc_fill_masks(enc, ch, g, &r);
                }
            s = ppd__enc_fwdG(enc, ch, x + (size_t)i * enc->d.n_in, gn, masks, &bad);
            if (s == PPD_OK) {
                for (j = 0; j < gn * S; j++) {
                    double r = (double)lat[j] - (double)zt[(size_t)i * S + j];
                    ch->loss += r * r;
                    ch->dlat[j] = (float)(scale * r);
                }
                s = ppd__enc_bwdG(enc, ch, gn, masks, &G);
            }
            if (s != PPD_OK) { ch->st = s; ch->bad = i + bad; break; }
        }
    }
    ppd__team_record(&ws->chunk[0].team[1], team, ppd__team_clock() - t0, (double)n);
    PPD__TRY(ppd__enc_chunk_err(ws, err));
    for (c = 0; c < T; c++) tot += ws->chunk[c].loss;
    for (c = 1; c < T; c++) {
        const float *gb = ws->gblk + (size_t)(c - 1) * np;
        for (k = 0; k < np; k++) enc->grads[k] += gb[k];
    }
    tot /= (double)n * enc->d.n_latent;
    if (loss) *loss = tot;
    if (!isfinite(tot)) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "enc_loss_grad: loss is %g", tot);
    for (k = 0; k < np; k++)
        if (!isfinite(enc->grads[k]))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "enc_loss_grad: gradient of parameter %lu is not finite", (unsigned long)k);
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_loss(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *theta,
                                int n, double *loss, ppd_err *err) {
    int T, c, S, team;
    double tot = 0.0, t0;
    PPD__TRY(ppd__enc_check_ws(enc, ws, 0, err));
    if (!x || !theta || !loss || n < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_loss: x, theta, loss must be non-NULL and n = %d >= 1", n);
    T = ws->n_threads; S = enc->d.n_latent;
    team = ppd__team_size(&ws->chunk[0].team[0], PPD__MIN(T, n));   /* see ppd_enc_forward */
    t0 = ppd__team_clock();
    PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1))
    for (c = 0; c < T; c++) {
        ppd__enc_chunk *ch = &ws->chunk[c];
        int lo = (int)((long)n * c / T), hi = (int)((long)n * (c + 1) / T), i, j, g;
        const float *lat = ch->act[enc->n_layers];
        ch->st = PPD_OK; ch->bad = -1; ch->loss = 0.0;
        for (i = lo; i < hi; i += ws->group) {
            int gn = PPD__MIN(ws->group, hi - i), bad = 0;
            ppd_status s = ppd__enc_fwdG(enc, ch, x + (size_t)i * enc->d.n_in, gn, 0, &bad);
            if (s != PPD_OK) { ch->st = s; ch->bad = i + bad; break; }
            for (g = 0; g < gn; g++)
                for (j = 0; j < S; j++) {
                    double z = ((double)theta[(size_t)(i + g) * S + j] - (double)enc->theta_mean[j]) / (double)enc->theta_std[j];
                    double r = (double)lat[(size_t)g * S + j] - z;
                    ch->loss += r * r;
                }
        }
    }
    ppd__team_record(&ws->chunk[0].team[0], team, ppd__team_clock() - t0, (double)n);
    PPD__TRY(ppd__enc_chunk_err(ws, err));
    for (c = 0; c < T; c++) tot += ws->chunk[c].loss;
    *loss = tot / ((double)n * S);
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_r2_score(const float *pred, const float *truth, int n, int S, double *r2, ppd_err *err) {
    int i, j;
    if (!pred || !truth || !r2 || n < 2 || S < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_r2_score: NULL argument or n = %d < 2, S = %d", n, S);
    for (j = 0; j < S; j++) {
        double m = 0.0, ss = 0.0, sr = 0.0;
        for (i = 0; i < n; i++) m += (double)truth[(size_t)i * S + j];
        m /= n;
        for (i = 0; i < n; i++) {
            double y = (double)truth[(size_t)i * S + j], r = (double)pred[(size_t)i * S + j] - y;
            ss += (y - m) * (y - m);
            sr += r * r;
        }
        r2[j] = ss > 0.0 ? 1.0 - sr / ss : (double)NAN;
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_r2(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *theta,
                              int n, double *r2, ppd_err *err) {
    float *pred;
    ppd_status s;
    PPD__TRY(ppd__enc_check_ws(enc, ws, 0, err));
    if (!x || !theta || !r2 || n < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_r2: NULL argument or n = %d < 2", n);
    pred = (float *)ppd_malloc(&enc->d.allocator, (size_t)n * enc->d.n_latent * sizeof(float));
    if (!pred) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "enc_r2: predictions");
    s = ppd_enc_predict(enc, ws, x, n, pred, err);
    if (s == PPD_OK) s = ppd_enc_r2_score(pred, theta, n, enc->d.n_latent, r2, err);
    ppd_free(&enc->d.allocator, pred);
    return s;
}

/* ---- serialisation ---- */

#define PPD__ENC_TAG 0x31434E45u   /* "ENC1" */
#define PPD__ENC_VERSION 1u
#define PPD__ENCT_TAG 0x54434E45u  /* "ENCT" */

PPD_API ppd_status ppd_enc_serialize(const ppd_enc *enc, ppd_buf *b) {
    const ppd_enc_desc *d;
    int i;
    if (!enc || !enc->params || !b) return PPD_ERR_INVALID_ARG;
    d = &enc->d;
    ppd_buf_put_u32(b, PPD__ENC_TAG);
    ppd_buf_put_u32(b, PPD__ENC_VERSION);
    ppd_buf_put_i32(b, d->n_in);
    ppd_buf_put_i32(b, d->n_latent);
    for (i = 0; i < 3; i++) ppd_buf_put_i32(b, d->filters[i]);
    for (i = 0; i < 3; i++) ppd_buf_put_i32(b, d->kernels[i]);
    for (i = 0; i < 2; i++) ppd_buf_put_i32(b, d->pools[i]);
    ppd_buf_put_i32(b, d->n_hidden);
    for (i = 0; i < d->n_hidden; i++) ppd_buf_put_i32(b, d->hidden[i]);
    ppd_buf_put_f64(b, (double)d->dropout);
    ppd_buf_put_i32(b, d->paper_exact);
    ppd_buf_put_u64(b, (uint64_t)enc->n_params);
    ppd_buf_put_f32s(b, enc->params, enc->n_params);
    ppd_buf_put_f64(b, (double)enc->aux_mean);
    ppd_buf_put_f64(b, (double)enc->aux_std);
    ppd_buf_put_f32s(b, enc->theta_mean, (size_t)d->n_latent);
    return ppd_buf_put_f32s(b, enc->theta_std, (size_t)d->n_latent);
}

PPD_API ppd_status ppd_enc_deserialize(ppd_enc *enc, ppd_rd *rd, const ppd_allocator *a, ppd_err *err) {
    ppd_enc_desc d;
    uint32_t tag, ver;
    int32_t v;
    uint64_t np;
    double f;
    int i;
    if (!enc || !rd) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_deserialize: NULL argument");
    memset(&d, 0, sizeof d);
    if (a) d.allocator = *a;
    PPD__TRY(ppd_rd_u32(rd, &tag, "encoder tag"));
    if (tag != PPD__ENC_TAG) return ppd_err_set(err, PPD_ERR_FORMAT, "enc_deserialize: not an encoder record (tag 0x%08x)", (unsigned)tag);
    PPD__TRY(ppd_rd_u32(rd, &ver, "encoder version"));
    if (ver > PPD__ENC_VERSION) return ppd_err_set(err, PPD_ERR_VERSION, "enc_deserialize: encoder record version %u > %u", (unsigned)ver, PPD__ENC_VERSION);
#define PPD__ENC_RDI(dst, what) do { PPD__TRY(ppd_rd_i32(rd, &v, what)); (dst) = (int)v; } while (0)
    PPD__ENC_RDI(d.n_in, "n_in");
    PPD__ENC_RDI(d.n_latent, "n_latent");
    for (i = 0; i < 3; i++) PPD__ENC_RDI(d.filters[i], "filters");
    for (i = 0; i < 3; i++) PPD__ENC_RDI(d.kernels[i], "kernels");
    for (i = 0; i < 2; i++) PPD__ENC_RDI(d.pools[i], "pools");
    PPD__ENC_RDI(d.n_hidden, "n_hidden");
    if (d.n_hidden < 1 || d.n_hidden > PPD_ENC_MAX_HIDDEN)
        return ppd_err_set(err, PPD_ERR_FORMAT, "enc_deserialize: n_hidden = %d", d.n_hidden);
    for (i = 0; i < d.n_hidden; i++) PPD__ENC_RDI(d.hidden[i], "hidden");
    PPD__TRY(ppd_rd_f64(rd, &f, "dropout"));
    d.dropout = (float)f;
    PPD__ENC_RDI(d.paper_exact, "paper_exact");
#undef PPD__ENC_RDI
    for (i = 0; i < 3; i++) if (d.filters[i] <= 0 || d.kernels[i] <= 0) return ppd_err_set(err, PPD_ERR_FORMAT, "enc_deserialize: bad layer sizes");
    {   /* The sizes come from the file: check the weights are really there
           before allocating, or a few corrupt bytes could ask for gigabytes
           (found by the model-file fuzzer). */
        size_t need = 0;
        if (ppd_enc_count_params(&d, &need, err) != PPD_OK) {
            if (err) err->status = PPD_ERR_FORMAT;
            return PPD_ERR_FORMAT;
        }
        if (need > (rd->len - rd->pos) / sizeof(float))
            return ppd_err_set(err, PPD_ERR_FORMAT, "enc_deserialize: the header asks for %lu weights, only %lu bytes remain",
                               (unsigned long)need, (unsigned long)(rd->len - rd->pos));
    }
    if (ppd_enc_create(enc, &d, NULL, err) != PPD_OK) {
        if (err && err->status == PPD_ERR_INVALID_ARG) err->status = PPD_ERR_FORMAT;
        return err ? err->status : PPD_ERR_FORMAT;
    }
    if (ppd_rd_u64(rd, &np, "n_params") != PPD_OK) goto fail;
    if (np != (uint64_t)enc->n_params) {
        ppd_enc_destroy(enc);
        return ppd_err_set(err, PPD_ERR_FORMAT, "enc_deserialize: %lu parameters stored, the desc gives %lu",
                           (unsigned long)np, (unsigned long)enc->n_params);
    }
    if (ppd_rd_f32s(rd, enc->params, enc->n_params, "encoder weights") != PPD_OK) goto fail;
    if (ppd_rd_f64(rd, &f, "aux_mean") != PPD_OK) goto fail;
    enc->aux_mean = (float)f;
    if (ppd_rd_f64(rd, &f, "aux_std") != PPD_OK) goto fail;
    enc->aux_std = (float)f;
    if (ppd_rd_f32s(rd, enc->theta_mean, (size_t)d.n_latent, "theta_mean") != PPD_OK) goto fail;
    if (ppd_rd_f32s(rd, enc->theta_std, (size_t)d.n_latent, "theta_std") != PPD_OK) goto fail;
    return PPD_OK;
fail:
    ppd_enc_destroy(enc);
    if (err && rd->err && rd->err != err) *err = *rd->err;
    if (err && err->status == PPD_OK) ppd_err_set(err, PPD_ERR_FORMAT, "enc_deserialize: truncated record");
    return PPD_ERR_FORMAT;
}

static ppd_status ppd__enc_put(const void *o, ppd_buf *b) { return ppd_enc_serialize((const ppd_enc *)o, b); }
static ppd_status ppd__enc_get(void *o, ppd_rd *r, const ppd_allocator *a, ppd_err *err) {
    return ppd_enc_deserialize((ppd_enc *)o, r, a, err);
}

PPD_API ppd_status ppd_enc_save(const ppd_enc *enc, const char *path, ppd_err *err) {
    if (!enc || !enc->params || !path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_save: NULL argument");
    return ppd_io_save_object(path, "ENCD", PPD__ENC_VERSION, ppd__enc_put, enc, &enc->d.allocator, err);
}

PPD_API ppd_status ppd_enc_load(ppd_enc *enc, const char *path, const ppd_allocator *a, ppd_err *err) {
    if (!enc || !path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_load: NULL argument");
    return ppd_io_load_object(path, "ENCD", PPD__ENC_VERSION, ppd__enc_get, enc, a, err);
}

/* ---- training ---- */

PPD_API ppd_status ppd_enc_split(int n, float val_frac, uint64_t seed, int *idx, int *n_train, ppd_err *err) {
    ppd_rng r;
    int i, nv;
    if (!idx || !n_train || n < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_split: NULL argument or n = %d < 2", n);
    if (!(val_frac > 0.0f && val_frac < 1.0f)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_split: val_frac = %g, expected (0, 1)", (double)val_frac);
    nv = (int)floor((double)val_frac * n + 0.5);
    if (nv < 1) nv = 1;
    if (nv > n - 1) nv = n - 1;
    for (i = 0; i < n; i++) idx[i] = i;
    ppd_rng_seed(&r, seed, 1);
    ppd_rng_shuffle(&r, idx, (size_t)n);
    *n_train = n - nv;
    return PPD_OK;
}

static ppd_status ppd__enc_train_fill(const ppd_enc_train_desc *in, ppd_enc_train_desc *d, ppd_err *err) {
    *d = *in;
    if (d->epochs == 0) d->epochs = 100;
    if (d->batch == 0) d->batch = 128;
    if (d->max_lr == 0.0) d->max_lr = 5e-3;
    if (d->val_frac == 0.0f) d->val_frac = 0.2f;
    if (d->n_threads == 0) d->n_threads = 1;
    if (d->epochs < 1 || d->epochs > 1000000) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: epochs = %d", d->epochs);
    if (d->batch < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: batch = %d < 1", d->batch);
    if (!(d->max_lr > 0.0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: max_lr = %g <= 0", d->max_lr);
    if (!(d->val_frac > 0.0f && d->val_frac < 1.0f)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: val_frac = %g, expected (0, 1)", (double)d->val_frac);
    if (d->n_threads < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: n_threads = %d", d->n_threads);
    return PPD_OK;
}

PPD_API void ppd_enc_trainer_destroy(ppd_enc_trainer *tr) {
    const ppd_allocator *a;
    if (!tr || !tr->enc) return;
    a = &tr->enc->d.allocator;
    ppd_enc_ws_destroy(&tr->ws);
    ppd_free(a, tr->idx); ppd_free(a, tr->order); ppd_free(a, tr->xb); ppd_free(a, tr->zb);
    ppd_free(a, tr->m); ppd_free(a, tr->v); ppd_free(a, tr->best);
    ppd_free(a, tr->train_loss); ppd_free(a, tr->val_loss);
    tr->idx = tr->order = NULL; tr->xb = tr->zb = tr->m = tr->v = tr->best = NULL;
    tr->train_loss = tr->val_loss = NULL;
    tr->enc = NULL;
}

PPD_API ppd_status ppd_enc_trainer_create(ppd_enc_trainer *tr, ppd_enc *enc, const ppd_enc_train_desc *desc,
                                          const float *x, const float *theta, int n, ppd_err *err) {
    const ppd_allocator *a;
    ppd_enc_train_desc zero;
    int L, S, i, j, B;
    size_t np;
    double am = 0.0, as = 0.0;
    if (!tr) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_create: tr is NULL");
    memset(tr, 0, sizeof *tr);
    if (!enc || !enc->params) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_create: encoder not created");
    if (!x || !theta) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_create: x or theta is NULL");
    if (!desc) { memset(&zero, 0, sizeof zero); desc = &zero; }
    PPD__TRY(ppd__enc_train_fill(desc, &tr->d, err));
    if (n < 4) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_create: n = %d spectra, need >= 4", n);
    L = enc->d.n_in; S = enc->d.n_latent; np = enc->n_params; B = tr->d.batch;
    /* data validation: finite, nonzero norm */
    for (i = 0; i < n; i++) {
        const float *xi = x + (size_t)i * L;
        double s = 0.0;
        for (j = 0; j < L; j++) {
            if (!isfinite(xi[j])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "enc_train: x[%d][%d] = %g is not finite", i, j, (double)xi[j]);
            s += fabs((double)xi[j]);
        }
        if (!(s > 0.0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: spectrum %d is all zeros (norm 0)", i);
        for (j = 0; j < S; j++)
            if (!isfinite(theta[(size_t)i * S + j]))
                return ppd_err_set(err, PPD_ERR_NOT_FINITE, "enc_train: theta[%d][%d] is not finite", i, j);
    }
    tr->enc = enc; tr->x = x; tr->theta = theta; tr->n = n;
    a = &enc->d.allocator;
    tr->idx = (int *)ppd_malloc(a, (size_t)n * sizeof(int));
    tr->order = (int *)ppd_malloc(a, (size_t)n * sizeof(int));
    tr->xb = (float *)ppd_malloc(a, (size_t)B * L * sizeof(float));
    tr->zb = (float *)ppd_malloc(a, (size_t)B * S * sizeof(float));
    tr->m = (float *)ppd_calloc(a, np, sizeof(float));
    tr->v = (float *)ppd_calloc(a, np, sizeof(float));
    tr->best = (float *)ppd_malloc(a, np * sizeof(float));
    tr->train_loss = (double *)ppd_calloc(a, (size_t)tr->d.epochs, sizeof(double));
    tr->val_loss = (double *)ppd_calloc(a, (size_t)tr->d.epochs, sizeof(double));
    if (!tr->idx || !tr->order || !tr->xb || !tr->zb || !tr->m || !tr->v || !tr->best || !tr->train_loss || !tr->val_loss) {
        ppd_enc_trainer_destroy(tr);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "enc_trainer_create: buffers");
    }
    if (ppd_enc_ws_create_train(&tr->ws, enc, tr->d.n_threads, err) != PPD_OK) { ppd_enc_trainer_destroy(tr); return err ? err->status : PPD_ERR_OUT_OF_MEMORY; }
    if (ppd_enc_split(n, tr->d.val_frac, tr->d.seed, tr->idx, &tr->n_train, err) != PPD_OK) { ppd_enc_trainer_destroy(tr); return PPD_ERR_INVALID_ARG; }
    tr->n_val = n - tr->n_train;
    /* standardisation from the training part */
    for (j = 0; j < S; j++) {
        double m = 0.0, ss = 0.0;
        for (i = 0; i < tr->n_train; i++) m += (double)theta[(size_t)tr->idx[i] * S + j];
        m /= tr->n_train;
        for (i = 0; i < tr->n_train; i++) { double t = (double)theta[(size_t)tr->idx[i] * S + j] - m; ss += t * t; }
        ss = sqrt(ss / tr->n_train);
        if (!(ss > 0.0)) {
            ppd_enc_trainer_destroy(tr);
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: theta column %d is constant in the training split", j);
        }
        enc->theta_mean[j] = (float)m; enc->theta_std[j] = (float)ss;
    }
    for (i = 0; i < tr->n_train; i++) {
        const float *xi = x + (size_t)tr->idx[i] * L;
        double s = 0.0, lg;
        for (j = 0; j < L; j++) s += fabs((double)xi[j]);
        lg = log10(s / L);
        am += lg; as += lg * lg;
    }
    am /= tr->n_train;
    as = as / tr->n_train - am * am;
    as = as > 0.0 ? sqrt(as) : 0.0;
    enc->aux_mean = (float)am;
    enc->aux_std = as > 1e-6 * (fabs(am) + 1.0) ? (float)as : 1.0f;   /* pre-normalised data: aux is constant */
    /* optimiser and schedule */
    if (ppd_adam_init(&tr->adam, &tr->d.adam, np, tr->m, tr->v) != PPD_OK) {
        ppd_enc_trainer_destroy(tr);
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: bad Adam settings");
    }
    memset(&tr->sched, 0, sizeof tr->sched);
    tr->sched.max_lr = tr->d.max_lr;
    tr->sched.total_steps = tr->d.sched_per_batch
        ? (long)tr->d.epochs * ((tr->n_train + B - 1) / B) : (long)tr->d.epochs;
    memcpy(tr->best, enc->params, np * sizeof(float));
    tr->best_val = HUGE_VAL;
    tr->best_epoch = -1;
    ppd_rng_seed(&tr->rng, tr->d.seed, 2);
    ppd_err_clear(&tr->err);
    return PPD_OK;
}

/* Gather rows idx[0..b) into tr->xb and z-scored targets into tr->zb. */
static void ppd__enc_gather(ppd_enc_trainer *tr, const int *idx, int b) {
    const ppd_enc *e = tr->enc;
    int L = e->d.n_in, S = e->d.n_latent, i, j;
    for (i = 0; i < b; i++) {
        memcpy(tr->xb + (size_t)i * L, tr->x + (size_t)idx[i] * L, (size_t)L * sizeof(float));
        for (j = 0; j < S; j++)
            tr->zb[(size_t)i * S + j] = (tr->theta[(size_t)idx[i] * S + j] - e->theta_mean[j]) / e->theta_std[j];
    }
}

static ppd_status ppd__enc_trainer_epoch(ppd_enc_trainer *tr) {
    ppd_enc *e;
    int B, nb, b, S, i;
    double lr = 0.0, mom = 0.0, sum = 0.0, vsum = 0.0, vl;
    if (!tr || !tr->enc) return PPD_ERR_INVALID_ARG;
    e = tr->enc;
    if (tr->stopped) return ppd_err_set(&tr->err, PPD_ERR_INVALID_ARG, "enc_train: training was stopped");
    if (tr->epoch >= tr->d.epochs) return ppd_err_set(&tr->err, PPD_ERR_INVALID_ARG, "enc_train: all %d epochs done", tr->d.epochs);
    B = tr->d.batch; S = e->d.n_latent;
    nb = (tr->n_train + B - 1) / B;
    for (i = 0; i < tr->n_train; i++) tr->order[i] = tr->idx[i];
    ppd_rng_shuffle(&tr->rng, tr->order, (size_t)tr->n_train);
    if (!tr->d.sched_per_batch && ppd_onecycle_get(&tr->sched, tr->sched_step, &lr, &mom) != PPD_OK)
        return ppd_err_set(&tr->err, PPD_ERR_INVALID_ARG, "enc_train: schedule step %ld out of range", tr->sched_step);
    for (b = 0; b < nb; b++) {
        int lo = b * B, bn = PPD__MIN(B, tr->n_train - lo);
        double loss = 0.0;
        ppd_status s;
        if (tr->d.sched_per_batch && ppd_onecycle_get(&tr->sched, tr->sched_step, &lr, &mom) != PPD_OK)
            return ppd_err_set(&tr->err, PPD_ERR_INVALID_ARG, "enc_train: schedule step %ld out of range", tr->sched_step);
        ppd__enc_gather(tr, tr->order + lo, bn);
        s = ppd__enc_loss_grad(e, &tr->ws, tr->xb, tr->zb, bn, tr->d.seed ^ 0x5DEECE66DULL, (uint64_t)tr->step * (uint64_t)B, &loss);
        if (s == PPD_OK && !isfinite(loss)) s = PPD_ERR_NOT_FINITE;
        if (s != PPD_OK) {
            tr->stopped = 1;
            if (s == PPD_ERR_NOT_FINITE)
                return ppd_err_set(&tr->err, s, "enc_train: non-finite loss or gradient at epoch %d, batch %d (step %ld): %s; "
                                   "weights left at the last finite step", tr->epoch, b, tr->step, e->err.msg);
            return ppd_err_set(&tr->err, s, "enc_train: epoch %d batch %d: %s", tr->epoch, b, e->err.msg);
        }
        s = ppd_adam_step(&tr->adam, e->params, e->grads, (float)lr, (float)mom);
        if (s != PPD_OK) {
            tr->stopped = 1;
            return ppd_err_set(&tr->err, s, "enc_train: Adam step failed at epoch %d, batch %d (step %ld)", tr->epoch, b, tr->step);
        }
        tr->step++;
        if (tr->d.sched_per_batch) tr->sched_step++;
        sum += loss * bn;
        /* within-epoch progress (~20 lines an epoch): a paper-size epoch takes minutes */
        if (nb >= 20 && (b + 1) % (nb / 20) == 0 && b + 1 < nb)
            ppd_log_progress(&tr->d.logger, "enc batch", b + 1, nb, "epoch %d/%d  train %.5f", tr->epoch + 1,
                             tr->d.epochs, sum / (lo + bn));
    }
    if (!tr->d.sched_per_batch) tr->sched_step++;
    /* validation loss, batch by batch */
    for (b = 0; b * B < tr->n_val; b++) {
        int lo = b * B, bn = PPD__MIN(B, tr->n_val - lo), j;
        const int *vi = tr->idx + tr->n_train + lo;
        float *lat = tr->zb;   /* reuse: targets are gathered into a scratch copy below */
        double bl = 0.0;
        for (i = 0; i < bn; i++) memcpy(tr->xb + (size_t)i * e->d.n_in, tr->x + (size_t)vi[i] * e->d.n_in, (size_t)e->d.n_in * sizeof(float));
        if (ppd_enc_forward(e, &tr->ws, tr->xb, bn, lat, &tr->err) != PPD_OK) { tr->stopped = 1; return tr->err.status; }
        for (i = 0; i < bn; i++)
            for (j = 0; j < S; j++) {
                double z = ((double)tr->theta[(size_t)vi[i] * S + j] - (double)e->theta_mean[j]) / (double)e->theta_std[j];
                double r = (double)lat[(size_t)i * S + j] - z;
                bl += r * r;
            }
        vsum += bl;
    }
    vl = vsum / ((double)tr->n_val * S);
    tr->train_loss[tr->epoch] = sum / tr->n_train;
    tr->val_loss[tr->epoch] = vl;
    if (!isfinite(vl)) {
        tr->stopped = 1;
        return ppd_err_set(&tr->err, PPD_ERR_NOT_FINITE, "enc_train: validation loss is %g at epoch %d", vl, tr->epoch);
    }
    if (vl < tr->best_val) {
        tr->best_val = vl;
        tr->best_epoch = tr->epoch;
        memcpy(tr->best, e->params, e->n_params * sizeof(float));
    }
    tr->epoch++;
    ppd_log_progress(&tr->d.logger, "enc train", tr->epoch, tr->d.epochs, "train %.5f val %.5f lr %.3g%s",
                     tr->train_loss[tr->epoch - 1], vl, lr, tr->best_epoch == tr->epoch - 1 ? " *" : "");
    if (tr->d.on_epoch && tr->d.on_epoch(tr->d.user, tr)) tr->stopped = 1;
    return PPD_OK;
}

/* The public entry points below keep the message on the object (enc->err,
   tr->err) as the implementation writes it and copy it into err. */
static ppd_status ppd__enc_copy_err(ppd_status s, const ppd_err *on_obj, ppd_err *err) {
    if (s != PPD_OK && err && on_obj && err != on_obj) *err = *on_obj;
    return s;
}

PPD_API ppd_status ppd_enc_init_weights(ppd_enc *enc, ppd_rng *rng, ppd_err *err) {
    if (!enc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_init_weights: enc is NULL");
    return ppd__enc_copy_err(ppd__enc_init_weights(enc, rng), &enc->err, err);
}

PPD_API ppd_status ppd_enc_loss_grad(ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *zt, int n,
                                     uint64_t dropout_seed, uint64_t dropout_stream0, double *loss, ppd_err *err) {
    if (!enc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_loss_grad: enc is NULL");
    return ppd__enc_copy_err(ppd__enc_loss_grad(enc, ws, x, zt, n, dropout_seed, dropout_stream0, loss), &enc->err, err);
}

PPD_API ppd_status ppd_enc_trainer_epoch(ppd_enc_trainer *tr, ppd_err *err) {
    if (!tr || !tr->enc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_epoch: trainer not created");
    return ppd__enc_copy_err(ppd__enc_trainer_epoch(tr), &tr->err, err);
}

PPD_API ppd_status ppd_enc_trainer_run(ppd_enc_trainer *tr, ppd_err *err) {
    if (!tr || !tr->enc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_run: trainer not created");
    while (tr->epoch < tr->d.epochs && !tr->stopped)
        PPD__TRY(ppd_enc_trainer_epoch(tr, err));
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_trainer_finish(ppd_enc_trainer *tr, ppd_err *err) {
    if (!tr || !tr->enc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_finish: trainer not created");
    if (!tr->d.keep_final && tr->best_epoch >= 0)
        memcpy(tr->enc->params, tr->best, tr->enc->n_params * sizeof(float));
    return PPD_OK;
}

static uint32_t ppd__enc_data_crc(const ppd_enc_trainer *tr) {
    uint32_t c = ppd_crc32(0, tr->x, (size_t)tr->n * tr->enc->d.n_in * sizeof(float));
    c = ppd_crc32(c, tr->theta, (size_t)tr->n * tr->enc->d.n_latent * sizeof(float));
    return ppd_crc32(c, tr->idx, (size_t)tr->n * sizeof(int));
}

PPD_API ppd_status ppd_enc_trainer_serialize(const ppd_enc_trainer *tr, ppd_buf *b) {
    const ppd_enc *e;
    int i;
    if (!tr || !tr->enc || !b) return PPD_ERR_INVALID_ARG;
    e = tr->enc;
    ppd_buf_put_u32(b, PPD__ENCT_TAG);
    ppd_buf_put_u32(b, PPD__ENC_VERSION);
    ppd_buf_put_i32(b, tr->n);
    ppd_buf_put_i32(b, tr->n_train);
    ppd_buf_put_i32(b, tr->d.epochs);
    ppd_buf_put_i32(b, tr->d.batch);
    ppd_buf_put_i32(b, tr->d.sched_per_batch);
    ppd_buf_put_u64(b, tr->d.seed);
    ppd_buf_put_f64(b, tr->d.max_lr);
    ppd_buf_put_u32(b, ppd__enc_data_crc(tr));
    PPD__TRY(ppd_enc_serialize(e, b));
    ppd_buf_put_u64(b, (uint64_t)tr->adam.t);
    ppd_buf_put_f32s(b, tr->m, e->n_params);
    ppd_buf_put_f32s(b, tr->v, e->n_params);
    ppd_buf_put_f32s(b, tr->best, e->n_params);
    ppd_buf_put_f64(b, tr->best_val);
    ppd_buf_put_i32(b, tr->best_epoch);
    ppd_buf_put_u64(b, (uint64_t)tr->sched_step);
    ppd_buf_put_u64(b, (uint64_t)tr->step);
    ppd_buf_put_i32(b, tr->epoch);
    ppd_buf_put_i32(b, tr->stopped);
    for (i = 0; i < 4; i++) ppd_buf_put_u64(b, tr->rng.s[i]);
    ppd_buf_put_f64(b, tr->rng.spare);
    ppd_buf_put_i32(b, tr->rng.has_spare);
    for (i = 0; i < tr->d.epochs; i++) ppd_buf_put_f64(b, tr->train_loss[i]);
    for (i = 0; i < tr->d.epochs; i++) ppd_buf_put_f64(b, tr->val_loss[i]);
    return b->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_enc_trainer_deserialize(ppd_enc_trainer *tr, ppd_rd *rd) {
    ppd_enc tmp;
    ppd_enc *e;
    uint32_t tag, ver, crc;
    int32_t iv[5];
    uint64_t u, seed;
    double f, lr;
    int i;
    ppd_err *err;
    ppd_status s;
    if (!tr || !tr->enc || !rd) return PPD_ERR_INVALID_ARG;
    e = tr->enc; err = &tr->err;
#define PPD__ENC_R(expr) do { if ((expr) != PPD_OK) { if (rd->err) *err = *rd->err; else ppd_err_set(err, PPD_ERR_FORMAT, "enc_trainer: truncated checkpoint"); return PPD_ERR_FORMAT; } } while (0)
    PPD__ENC_R(ppd_rd_u32(rd, &tag, "trainer tag"));
    if (tag != PPD__ENCT_TAG) return ppd_err_set(err, PPD_ERR_FORMAT, "enc_trainer: not a trainer record");
    PPD__ENC_R(ppd_rd_u32(rd, &ver, "trainer version"));
    if (ver > PPD__ENC_VERSION) return ppd_err_set(err, PPD_ERR_VERSION, "enc_trainer: record version %u", (unsigned)ver);
    for (i = 0; i < 5; i++) PPD__ENC_R(ppd_rd_i32(rd, &iv[i], "trainer settings"));
    PPD__ENC_R(ppd_rd_u64(rd, &seed, "seed"));
    PPD__ENC_R(ppd_rd_f64(rd, &lr, "max_lr"));
    PPD__ENC_R(ppd_rd_u32(rd, &crc, "data checksum"));
    if (iv[0] != tr->n || iv[1] != tr->n_train || iv[2] != tr->d.epochs || iv[3] != tr->d.batch ||
        iv[4] != tr->d.sched_per_batch || seed != tr->d.seed || lr != tr->d.max_lr)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer: checkpoint made with other settings "
                           "(n %d/%d, epochs %d/%d, batch %d/%d, seed %llu/%llu)", (int)iv[0], tr->n, (int)iv[2], tr->d.epochs,
                           (int)iv[3], tr->d.batch, (unsigned long long)seed, (unsigned long long)tr->d.seed);
    if (crc != ppd__enc_data_crc(tr)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer: checkpoint made on other data (checksum)");
    memset(&tmp, 0, sizeof tmp);
    s = ppd_enc_deserialize(&tmp, rd, &e->d.allocator, err);
    if (s != PPD_OK) return s;
    if (tmp.n_params != e->n_params || tmp.d.n_in != e->d.n_in || tmp.d.n_latent != e->d.n_latent || tmp.d.paper_exact != e->d.paper_exact) {
        ppd_enc_destroy(&tmp);
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer: checkpoint holds another encoder architecture");
    }
    memcpy(e->params, tmp.params, e->n_params * sizeof(float));
    memcpy(e->theta_mean, tmp.theta_mean, (size_t)e->d.n_latent * sizeof(float));
    memcpy(e->theta_std, tmp.theta_std, (size_t)e->d.n_latent * sizeof(float));
    e->aux_mean = tmp.aux_mean; e->aux_std = tmp.aux_std;
    ppd_enc_destroy(&tmp);
    PPD__ENC_R(ppd_rd_u64(rd, &u, "adam t")); tr->adam.t = (long)u;
    PPD__ENC_R(ppd_rd_f32s(rd, tr->m, e->n_params, "adam m"));
    PPD__ENC_R(ppd_rd_f32s(rd, tr->v, e->n_params, "adam v"));
    PPD__ENC_R(ppd_rd_f32s(rd, tr->best, e->n_params, "best weights"));
    PPD__ENC_R(ppd_rd_f64(rd, &tr->best_val, "best_val"));
    PPD__ENC_R(ppd_rd_i32(rd, &iv[0], "best_epoch")); tr->best_epoch = iv[0];
    PPD__ENC_R(ppd_rd_u64(rd, &u, "sched_step")); tr->sched_step = (long)u;
    PPD__ENC_R(ppd_rd_u64(rd, &u, "step")); tr->step = (long)u;
    PPD__ENC_R(ppd_rd_i32(rd, &iv[0], "epoch")); tr->epoch = iv[0];
    PPD__ENC_R(ppd_rd_i32(rd, &iv[0], "stopped")); tr->stopped = iv[0];
    for (i = 0; i < 4; i++) PPD__ENC_R(ppd_rd_u64(rd, &tr->rng.s[i], "rng"));
    PPD__ENC_R(ppd_rd_f64(rd, &f, "rng spare")); tr->rng.spare = f;
    PPD__ENC_R(ppd_rd_i32(rd, &iv[0], "rng spare flag")); tr->rng.has_spare = iv[0];
    for (i = 0; i < tr->d.epochs; i++) PPD__ENC_R(ppd_rd_f64(rd, &tr->train_loss[i], "train loss"));
    for (i = 0; i < tr->d.epochs; i++) PPD__ENC_R(ppd_rd_f64(rd, &tr->val_loss[i], "val loss"));
#undef PPD__ENC_R
    if (tr->epoch < 0 || tr->epoch > tr->d.epochs) return ppd_err_set(err, PPD_ERR_FORMAT, "enc_trainer: epoch %d out of range", tr->epoch);
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_train(ppd_enc *enc, const ppd_enc_train_desc *desc, const float *x,
                                 const float *theta, int n, ppd_enc_train_result *result, ppd_err *err) {
    ppd_enc_trainer tr;
    ppd_status s = PPD_OK;
    PPD__TRY(ppd_enc_trainer_create(&tr, enc, desc, x, theta, n, err));
    s = ppd_enc_trainer_run(&tr, err);
    if (s == PPD_OK || s == PPD_ERR_NOT_FINITE) ppd_enc_trainer_finish(&tr, NULL);
    if (result) {
        result->epochs_run = tr.epoch;
        result->best_epoch = tr.best_epoch;
        result->best_val = tr.best_val;
        result->final_train = tr.epoch > 0 ? tr.train_loss[tr.epoch - 1] : (double)NAN;
        result->final_val = tr.epoch > 0 ? tr.val_loss[tr.epoch - 1] : (double)NAN;
    }
    ppd_enc_trainer_destroy(&tr);
    return s;
}

/* =========================================================================
   >>flow (implementation)
   =========================================================================
   Activations are feature-major (features, batch): a masked layer is then
   "for each output row m, y[m][:] += W[m][k] x[k][:] over its prefix k <
   len[m]", and the backward data pass has the same axpy form; both vectorise
   over the batch with no wasted masked work. Weight gradients are dot products
   over the batch, summed in 16 fixed lanes (vectorisable without reassociation,
   so results do not depend on the compiler's choices).                      */

#define PPD__FLOW_LANES 16
#ifndef PPD__FLOW_CHUNK
#define PPD__FLOW_CHUNK 256      /* rows per workspace chunk in inference */
#endif
#define PPD__FLOW_VERSION 2u      /* 2: prior transform per parameter */

/* The hot loops are compiled for several ISAs and picked at load time
   (GCC target_clones, x86-64 ELF): a generic -O2 build still runs them with
   AVX2/AVX-512 vectors. Results depend on the machine's ISA then, not on the
   thread count (determinism holds per machine). PPD_NO_CLONES disables.
   fp-contract=fast lets the v3/v4 clones fuse a*b+c into one FMA (ISO C
   mode turns contraction off, which halves the peak of these loops), and O3
   turns the vectoriser on at -O2. A build that already targets AVX2
   (-march=...) gets no clones but the same O3 / contraction, and 256-bit
   vectors even where -march's tuning prefers 128 (GCC tunes the first Zen
   cores, and CPUs it does not know, that way). */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__ELF__) && \
    !defined(PPD_NO_CLONES) && !defined(__SANITIZE_ADDRESS__) && __GNUC__ >= 8
#if !defined(__AVX2__)
#define PPD__FLOW_HOT __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default"), \
                                     optimize("O3", "fp-contract=fast")))
#else
#define PPD__FLOW_HOT __attribute__((target("prefer-vector-width=256"), optimize("O3", "fp-contract=fast")))
#endif
#else
#define PPD__FLOW_HOT
#endif

/* y <- tanh(y) in place, via (1 - e^{-2|x|}) / (1 + e^{-2|x|}) with |x|
   clamped to 9 (tanh(9) rounds to 1 - 3e-8): e^{-2a} by Cody-Waite
   reduction + a degree-7 polynomial (relative error ~2e-7), absolute error
   of tanh ~1e-7; NaN propagates (training stops on it). Every select is an
   integer operation on the bits, so the loop has no branches and
   vectorises (a floating-point compare in a select keeps GCC from
   if-converting it under the default -ftrapping-math). */
PPD__FLOW_HOT static void ppd__flow_tanh_v(float *PPD_RESTRICT y, size_t n) {
    size_t i;
    for (i = 0; i < n; i++) {
        float x = y[i], a, k, r, p, t, q, sc;
        uint32_t ux, ua, uq, e, nan;
        memcpy(&ux, &x, sizeof ux);
        ua = ux & 0x7fffffffu;
        ua = ua < 0x41100000u ? ua : 0x41100000u;   /* min(|x|, 9) on the bits; NaN -> 9 */
        memcpy(&a, &ua, sizeof a);
        a = -2.0f * a;
        k = a * 1.44269504088896341f + 12582912.0f;   /* round(a / ln 2) */
        k = k - 12582912.0f;
        r = a - k * 0.693145751953125f;
        r = r - k * 1.428606765330187e-06f;
        p = 1.0f / 5040.0f;
        p = p * r + 1.0f / 720.0f;
        p = p * r + 1.0f / 120.0f;
        p = p * r + 1.0f / 24.0f;
        p = p * r + 1.0f / 6.0f;
        p = p * r + 0.5f;
        p = p * r + 1.0f;
        p = p * r + 1.0f;
        e = (uint32_t)((int32_t)k + 127) << 23;      /* 2^k, k in [-26, 0] */
        memcpy(&sc, &e, sizeof sc);
        t = p * sc;
        q = (1.0f - t) / (1.0f + t);                 /* >= 0 */
        memcpy(&uq, &q, sizeof uq);
        uq |= ux & 0x80000000u;                      /* odd: the sign of x */
        nan = 0u - (uint32_t)((ux & 0x7fffffffu) > 0x7f800000u);
        uq = (ux & nan) | (uq & ~nan);               /* NaN in, the same NaN out */
        memcpy(&y[i], &uq, sizeof uq);
    }
}
#undef PPD__FLOW_EXPNEG_POLY

/* tanh of one value: the vector loop on a single element, so a context
   column shared by all rows gets the same tanh as the per-row path. */
static float ppd__flow_tanh1(float x) {
    ppd__flow_tanh_v(&x, 1);
    return x;
}

/* softplus as torch (x for x > 20) */
static float ppd__flow_softplus(float x) {
    return x > 20.0f ? x : log1pf(expf(x));
}

/* a*b + c: a fused multiply-add where the target has one (the vectoriser
   turns it into vfmadd), plain otherwise (never a slow libm fmaf call). */
#if defined(__FMA__)
#define PPD__FMA(a, b, c) fmaf((a), (b), (c))
#else
#define PPD__FMA(a, b, c) ((a) * (b) + (c))
#endif

/* Y[m][0..B) = bias[m] (+ add[m][..]) + sum_{k < len[m]} W[m][k] X[k][..], rows r0..r1.
   X, Y, add: row stride B. Four inputs per sweep over y (vectorised over b). */
PPD__FLOW_HOT static void ppd__flow_rows(const float *PPD_RESTRICT W, int K, const float *PPD_RESTRICT bias,
                           const int *len, int r0, int r1, const float *PPD_RESTRICT X,
                           const float *PPD_RESTRICT add, float *PPD_RESTRICT Y, int B) {
    int m, k, b;
    for (m = r0; m < r1; m++) {
        float *PPD_RESTRICT y = Y + (size_t)m * B;
        const float *w = W + (size_t)m * K;
        const float bm = bias[m];
        int lm = len[m];
        if (add) { const float *a = add + (size_t)m * B; for (b = 0; b < B; b++) y[b] = bm + a[b]; }
        else for (b = 0; b < B; b++) y[b] = bm;
        for (k = 0; k + 3 < lm; k += 4) {
            const float w0 = w[k], w1 = w[k + 1], w2 = w[k + 2], w3 = w[k + 3];
            const float *x0 = X + (size_t)k * B, *x1 = x0 + B, *x2 = x1 + B, *x3 = x2 + B;
            for (b = 0; b < B; b++)
                y[b] = PPD__FMA(w3, x3[b], PPD__FMA(w2, x2[b], PPD__FMA(w1, x1[b], PPD__FMA(w0, x0[b], y[b]))));
        }
        for (; k < lm; k++) {
            const float w0 = w[k];
            const float *x0 = X + (size_t)k * B;
            for (b = 0; b < B; b++) y[b] = PPD__FMA(w0, x0[b], y[b]);
        }
    }
}

/* dX[k][..] += sum_m W[m][k] dY[m][..] over unmasked (m, k). */
PPD__FLOW_HOT static void ppd__flow_rows_bwd_x(const float *PPD_RESTRICT W, int K, const int *len, int M,
                                 const float *PPD_RESTRICT dY, float *PPD_RESTRICT dX, int B) {
    int m, k, b;
    for (m = 0; m + 1 < M; m += 2) {
        const float *w0 = W + (size_t)m * K, *w1 = w0 + K;
        const float *d0 = dY + (size_t)m * B, *d1 = d0 + B;
        int l0 = len[m], l1 = len[m + 1], lmin = l0 < l1 ? l0 : l1;
        for (k = 0; k < lmin; k++) {
            float *PPD_RESTRICT x = dX + (size_t)k * B;
            const float a0 = w0[k], a1 = w1[k];
            for (b = 0; b < B; b++) x[b] = PPD__FMA(a1, d1[b], PPD__FMA(a0, d0[b], x[b]));
        }
        for (k = lmin; k < l0; k++) { float *x = dX + (size_t)k * B; for (b = 0; b < B; b++) x[b] += w0[k] * d0[b]; }
        for (k = lmin; k < l1; k++) { float *x = dX + (size_t)k * B; for (b = 0; b < B; b++) x[b] += w1[k] * d1[b]; }
    }
    for (; m < M; m++) {
        const float *w0 = W + (size_t)m * K, *d0 = dY + (size_t)m * B;
        for (k = 0; k < len[m]; k++) { float *x = dX + (size_t)k * B; for (b = 0; b < B; b++) x[b] += w0[k] * d0[b]; }
    }
}

/* sum_b a[b] c[b] in fixed lanes */
PPD__FLOW_HOT static float ppd__flow_dot(const float *PPD_RESTRICT a, const float *PPD_RESTRICT c, int B) {
    float acc[PPD__FLOW_LANES];
    int b, j;
    float s = 0.0f;
    for (j = 0; j < PPD__FLOW_LANES; j++) acc[j] = 0.0f;
    for (b = 0; b + PPD__FLOW_LANES <= B; b += PPD__FLOW_LANES)
        for (j = 0; j < PPD__FLOW_LANES; j++) acc[j] += a[b + j] * c[b + j];
    for (j = 0; b < B; b++, j++) acc[j] += a[b] * c[b];
    for (j = 0; j < PPD__FLOW_LANES; j++) s += acc[j];
    return s;
}

/* dW[m][k] += dY[m] . X[k] (unmasked), db[m] += sum dY[m]. */
PPD__FLOW_HOT static void ppd__flow_rows_bwd_w(int K, const int *len, int M, const float *PPD_RESTRICT dY,
                                 const float *PPD_RESTRICT X, float *PPD_RESTRICT dW,
                                 float *PPD_RESTRICT db, int B) {
    int m, k, b, j;
    for (m = 0; m < M; m++) {
        const float *d = dY + (size_t)m * B;
        float *g = dW + (size_t)m * K;
        float acc[4][PPD__FLOW_LANES];
        int lm = len[m];
        float s = 0.0f;
        for (b = 0; b < B; b++) s += d[b];
        db[m] += s;
        for (k = 0; k + 4 <= lm; k += 4) {
            const float *x0 = X + (size_t)k * B, *x1 = x0 + B, *x2 = x1 + B, *x3 = x2 + B;
            int q;
            for (j = 0; j < PPD__FLOW_LANES; j++) acc[0][j] = acc[1][j] = acc[2][j] = acc[3][j] = 0.0f;
            for (b = 0; b + PPD__FLOW_LANES <= B; b += PPD__FLOW_LANES)
                for (j = 0; j < PPD__FLOW_LANES; j++) {
                    float dv = d[b + j];
                    acc[0][j] = PPD__FMA(dv, x0[b + j], acc[0][j]);
                    acc[1][j] = PPD__FMA(dv, x1[b + j], acc[1][j]);
                    acc[2][j] = PPD__FMA(dv, x2[b + j], acc[2][j]);
                    acc[3][j] = PPD__FMA(dv, x3[b + j], acc[3][j]);
                }
            for (j = 0; b < B; b++, j++) {
                acc[0][j] += d[b] * x0[b]; acc[1][j] += d[b] * x1[b];
                acc[2][j] += d[b] * x2[b]; acc[3][j] += d[b] * x3[b];
            }
            for (q = 0; q < 4; q++) {
                float t = 0.0f;
                for (j = 0; j < PPD__FLOW_LANES; j++) t += acc[q][j];
                g[k + q] += t;
            }
        }
        for (; k < lm; k++) g[k] += ppd__flow_dot(d, X + (size_t)k * B, B);
    }
}

/* ---- prior support transform ---- */

#define PPD__FLOW_PEPS 1e-7

PPD_API const char *ppd_prior_kind_name(int kind) {
    static const char *const nm[PPD_PRIOR_NKIND] = { "unbounded", "box", "logbox", "positive", "gaussian" };
    return kind >= 0 && kind < PPD_PRIOR_NKIND ? nm[kind] : NULL;
}

/* theta in the support of family k on [lo, hi]? A float theta that rounds to
   the float nearest an edge counts as on it (data stored as float32 from a
   prior drawn in double) and is moved onto it. */
static int ppd__prior_in(int k, double lo, double hi, double *th) {
    if (!isfinite(*th)) return 0;
    if (k == PPD_PRIOR_BOX || k == PPD_PRIOR_LOGBOX) {
        if (*th < lo) { if ((float)*th >= (float)lo) *th = lo; else return 0; }
        if (*th > hi) { if ((float)*th <= (float)hi) *th = hi; else return 0; }
    } else if (k == PPD_PRIOR_POSITIVE && !(*th > 0.0)) return 0;
    return 1;
}

/* y = T_j(theta), lj = log|dy/dtheta|, dy = dy/dtheta, dlj = d lj / d theta
   (any output pointer but y may be NULL). Returns 0 outside the support. */
static int ppd__flow_tf(const ppd_flow *f, int j, double th, double *y, double *lj, double *dy, double *dlj) {
    int k = f->pk ? f->pk[j] : PPD_PRIOR_UNBOUNDED;
    double p, w, l, dp, yy;
    if (!ppd__prior_in(k, f->plo ? f->plo[j] : 0.0, f->phi ? f->phi[j] : 0.0, &th)) return 0;
    switch (k) {
    case PPD_PRIOR_BOX:
    case PPD_PRIOR_LOGBOX:
        if (k == PPD_PRIOR_BOX) { w = f->phi[j] - f->plo[j]; p = (th - f->plo[j]) / w; dp = 1.0 / w; }
        else {
            w = log(f->phi[j]) - log(f->plo[j]);
            p = (log(th) - log(f->plo[j])) / w;
            dp = 1.0 / (w * th);
        }
        if (p < PPD__FLOW_PEPS) p = PPD__FLOW_PEPS;
        if (p > 1.0 - PPD__FLOW_PEPS) p = 1.0 - PPD__FLOW_PEPS;
        yy = log(p) - log1p(-p);
        l = log(dp) - log(p) - log1p(-p);
        *y = yy;
        if (lj) *lj = l;
        if (dy) *dy = dp / (p * (1.0 - p));
        if (dlj) *dlj = dp * (2.0 * p - 1.0) / (p * (1.0 - p)) - (k == PPD_PRIOR_LOGBOX ? 1.0 / th : 0.0);
        return 1;
    case PPD_PRIOR_POSITIVE:
        if (!(th > 0.0)) return 0;
        *y = log(th);
        if (lj) *lj = -log(th);
        if (dy) *dy = 1.0 / th;
        if (dlj) *dlj = -1.0 / th;
        return 1;
    default:
        *y = th;
        if (lj) *lj = 0.0;
        if (dy) *dy = 1.0;
        if (dlj) *dlj = 0.0;
        return 1;
    }
}

/* theta = T_j^-1(y) as a float inside the support, and lj = log|dy/dtheta|
   there (from y, consistent with the forward map up to rounding). */
static float ppd__flow_tf_inv(const ppd_flow *f, int j, double y, double *lj) {
    int k = f->pk ? f->pk[j] : PPD_PRIOR_UNBOUNDED;
    double lp, l1p, w, th;
    float t;
    switch (k) {
    case PPD_PRIOR_BOX:
    case PPD_PRIOR_LOGBOX:
        /* log p = -softplus(-y), log(1-p) = -softplus(y), both stable */
        lp = -(y > 0 ? log1p(exp(-y)) : -y + log1p(exp(y)));
        l1p = -(y > 0 ? y + log1p(exp(-y)) : log1p(exp(y)));
        if (k == PPD_PRIOR_BOX) {
            w = f->phi[j] - f->plo[j];
            th = y > 0 ? f->phi[j] - w * exp(l1p) : f->plo[j] + w * exp(lp);
            if (lj) *lj = -log(w) - lp - l1p;
        } else {
            double a = log(f->plo[j]), b = log(f->phi[j]);
            w = b - a;
            th = exp(y > 0 ? b - w * exp(l1p) : a + w * exp(lp));
            if (lj) *lj = -log(w) - lp - l1p - log(th);
        }
        t = (float)th;
        /* float rounding must not step past the box */
        while ((double)t > f->phi[j]) t = nextafterf(t, -HUGE_VALF);
        while ((double)t < f->plo[j]) t = nextafterf(t, HUGE_VALF);
        return t;
    case PPD_PRIOR_POSITIVE:
        th = y > 88.0 ? 88.0 : y;
        t = (float)exp(th);
        if (!(t > 0.0f)) t = FLT_MIN;
        if (lj) *lj = -log((double)t);
        return t;
    default:
        if (lj) *lj = 0.0;
        return (float)y;
    }
}

/* PPD_ERR_OUT_OF_PRIOR naming the first parameter of row `row` outside the support */
static ppd_status ppd__flow_support_err(const ppd_flow *f, const float *th, int row, ppd_err *err, const char *fn) {
    int j;
    double y;
    for (j = 0; j < f->d; j++)
        if (!ppd__flow_tf(f, j, (double)th[j], &y, NULL, NULL, NULL)) break;
    if (j == f->d) j = 0;
    return ppd_err_set(err, PPD_ERR_OUT_OF_PRIOR, "%s: row %d: theta[%d] = %.9g is outside its %s prior support [%g, %g]",
                       fn, row, j, (double)th[j], ppd_prior_kind_name(f->pk[j]), f->plo[j], f->phi[j]);
}

PPD_API int ppd_flow_in_support(const ppd_flow *f, const float *theta) {
    int j;
    double y;
    if (!f || !theta) return 0;
    for (j = 0; j < f->d; j++) if (!ppd__flow_tf(f, j, (double)theta[j], &y, NULL, NULL, NULL)) return 0;
    return 1;
}

PPD_API ppd_status ppd_flow_to_unconstrained(const ppd_flow *f, int n, const float *theta, float *y,
                                             float *ljac, ppd_err *err) {
    int i, j;
    if (!f || !f->params || n < 0 || (n > 0 && (!theta || !y)))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_to_unconstrained: NULL argument or n = %d", n);
    for (i = 0; i < n; i++) {
        double s = 0.0;
        for (j = 0; j < f->d; j++) {
            double yy, l;
            if (!ppd__flow_tf(f, j, (double)theta[(size_t)i * f->d + j], &yy, &l, NULL, NULL))
                return ppd__flow_support_err(f, theta + (size_t)i * f->d, i, err, "flow");
            y[(size_t)i * f->d + j] = (float)yy;
            s += l;
        }
        if (ljac) ljac[i] = (float)s;
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_prior_resolve(int d, const int *kind, const double *lo, const double *hi, int n,
                                     const float *theta, int *kind_out, double *lo_out, double *hi_out, ppd_err *err) {
    int i, j;
    if (d < 1 || !kind_out || !lo_out || !hi_out || n < 0 || (n > 0 && !theta))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior: d = %d, n = %d, NULL output or theta", d, n);
    if ((lo == NULL) != (hi == NULL))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior: give both lo and hi or neither");
    for (j = 0; j < d; j++) {
        int k = kind ? kind[j] : (lo ? PPD_PRIOR_BOX : PPD_PRIOR_UNBOUNDED);
        double a = -HUGE_VAL, b = HUGE_VAL;
        if (k < 0 || k >= PPD_PRIOR_NKIND)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior: kind[%d] = %d, want 0..%d", j, k, PPD_PRIOR_NKIND - 1);
        if (k == PPD_PRIOR_BOX || k == PPD_PRIOR_LOGBOX) {
            if (!lo) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior: parameter %d is %s but no lo/hi are given", j, ppd_prior_kind_name(k));
            a = lo[j]; b = hi[j];
            if (!(isfinite(a) && isfinite(b) && a < b) || (k == PPD_PRIOR_LOGBOX && !(a > 0.0)))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior: parameter %d: %s [%g, %g] needs finite lo < hi%s", j,
                                   ppd_prior_kind_name(k), a, b, k == PPD_PRIOR_LOGBOX ? " and lo > 0" : "");
        } else if (k == PPD_PRIOR_POSITIVE) a = 0.0;
        kind_out[j] = k; lo_out[j] = a; hi_out[j] = b;
    }
    for (i = 0; i < n; i++) {
        const float *row = theta + (size_t)i * d;
        int fin = 1;
        for (j = 0; j < d; j++) fin &= isfinite(row[j]) != 0;
        if (!fin) continue;
        for (j = 0; j < d; j++) {
            double v = row[j];
            if (!ppd__prior_in(kind_out[j], lo_out[j], hi_out[j], &v))
                return ppd_err_set(err, PPD_ERR_OUT_OF_PRIOR,
                                   "prior: row %d: theta[%d] = %.9g lies outside the declared %s prior [%g, %g] "
                                   "(the prior must contain every simulated theta)", i, j, (double)row[j],
                                   ppd_prior_kind_name(kind_out[j]), lo_out[j], hi_out[j]);
        }
    }
    return PPD_OK;
}

static ppd_status ppd__flow_set_prior(ppd_flow *f, const ppd_flow_desc *desc, ppd_err *err) {
    int j;
    f->pk = (int *)ppd_calloc(&f->allocator, (size_t)f->d, sizeof(int));
    f->plo = (double *)ppd_calloc(&f->allocator, (size_t)f->d, sizeof(double));
    f->phi = (double *)ppd_calloc(&f->allocator, (size_t)f->d, sizeof(double));
    if (!f->pk || !f->plo || !f->phi) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: prior arrays");
    f->has_tf = 0;
    for (j = 0; j < f->d; j++) {
        int k = desc->prior_kind ? desc->prior_kind[j] : PPD_PRIOR_UNBOUNDED;
        double lo = -HUGE_VAL, hi = HUGE_VAL;
        if (k < 0 || k >= PPD_PRIOR_NKIND)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: prior_kind[%d] = %d, want 0..%d", j, k, PPD_PRIOR_NKIND - 1);
        if (k == PPD_PRIOR_BOX || k == PPD_PRIOR_LOGBOX) {
            if (!desc->prior_lo || !desc->prior_hi)
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: parameter %d has a %s prior but prior_lo/prior_hi are NULL", j, ppd_prior_kind_name(k));
            lo = desc->prior_lo[j]; hi = desc->prior_hi[j];
            if (!(isfinite(lo) && isfinite(hi) && lo < hi) || (k == PPD_PRIOR_LOGBOX && !(lo > 0.0)))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: parameter %d: %s prior [%g, %g] needs finite lo < hi%s", j,
                                   ppd_prior_kind_name(k), lo, hi, k == PPD_PRIOR_LOGBOX ? " and lo > 0" : "");
        } else if (k == PPD_PRIOR_POSITIVE) lo = 0.0;
        f->pk[j] = k; f->plo[j] = lo; f->phi[j] = hi;
        if (k != PPD_PRIOR_UNBOUNDED && k != PPD_PRIOR_GAUSSIAN) f->has_tf = 1;
    }
    return PPD_OK;
}

/* ---- construction ---- */

static int ppd__flow_degree(const ppd_flow *f, int k) {
    int D = f->d;
    if (f->paper_exact) {
        int mx = D - 1 > 1 ? D - 1 : 1, mn = D - 1 < 1 ? D - 1 : 1;
        return (k % mx) + mn;
    }
    return k % D;
}

static int ppd__flow_cmp_int(const void *a, const void *b) {
    int x = *(const int *)a, y = *(const int *)b;
    return (x > y) - (x < y);
}

/* Degrees, prefix lengths and offsets from (d, c, nt, h, nl, paper_exact). */
static ppd_status ppd__flow_layout(ppd_flow *f, ppd_err *err) {
    int D = f->d, H = f->h, k, g;
    size_t o = 0;
    f->deg = (int *)ppd_calloc(&f->allocator, (size_t)H, sizeof(int));
    f->len_in = (int *)ppd_calloc(&f->allocator, (size_t)H, sizeof(int));
    f->len_h = (int *)ppd_calloc(&f->allocator, (size_t)H, sizeof(int));
    f->len_out = (int *)ppd_calloc(&f->allocator, (size_t)(2 * D), sizeof(int));
    f->grp = (int *)ppd_calloc(&f->allocator, (size_t)(D + 2), sizeof(int));
    if (!f->deg || !f->len_in || !f->len_h || !f->len_out || !f->grp)
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: layout arrays");
    for (k = 0; k < H; k++) f->deg[k] = ppd__flow_degree(f, k);
    qsort(f->deg, (size_t)H, sizeof(int), ppd__flow_cmp_int);
    /* grp[g] = first unit with degree >= g, g = 0..D+1 */
    for (g = 0; g <= D + 1; g++) {
        int c = 0;
        for (k = 0; k < H; k++) if (f->deg[k] < g) c++;
        f->grp[g] = c;
    }
    for (k = 0; k < H; k++) {
        f->len_in[k] = f->deg[k] < D ? f->deg[k] : D;   /* inputs j (degree j+1) with j+1 <= deg */
        f->len_h[k] = f->grp[f->deg[k] + 1];             /* units with degree <= deg */
    }
    for (k = 0; k < D; k++) f->len_out[k] = f->len_out[D + k] = f->grp[k + 1]; /* degree < k+1 */
    f->off_wc = o; o += (size_t)H * f->c;
    f->off_bc = o; o += (size_t)H;
    f->off_w0 = o; o += (size_t)H * D;
    f->off_b0 = o; o += (size_t)H;
    f->off_wh = o; o += (size_t)f->nl * H * H;
    f->off_bh = o; o += (size_t)f->nl * H;
    f->off_wf = o; o += (size_t)2 * D * H;
    f->off_bf = o; o += (size_t)2 * D;
    f->block_size = o;
    f->n_params = o * (size_t)f->nt;
    return PPD_OK;
}

static ppd_status ppd__flow_alloc(ppd_flow *f, ppd_err *err) {
    f->params = (float *)ppd_calloc(&f->allocator, f->n_params, sizeof(float));
    f->grads = (float *)ppd_calloc(&f->allocator, f->n_params, sizeof(float));
    f->theta_mean = (float *)ppd_calloc(&f->allocator, (size_t)f->d, sizeof(float));
    f->theta_std = (float *)ppd_calloc(&f->allocator, (size_t)f->d, sizeof(float));
    f->ctx_mean = (float *)ppd_calloc(&f->allocator, (size_t)(f->c > 0 ? f->c : 1), sizeof(float));
    f->ctx_std = (float *)ppd_calloc(&f->allocator, (size_t)(f->c > 0 ? f->c : 1), sizeof(float));
    f->perm = (int *)ppd_calloc(&f->allocator, (size_t)f->nt * f->d, sizeof(int));
    f->team = (ppd__team *)ppd_calloc(&f->allocator, 2, sizeof(ppd__team));
    if (!f->params || !f->grads || !f->theta_mean || !f->theta_std || !f->ctx_mean || !f->ctx_std || !f->perm ||
        !f->team)
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: %lu parameters", (unsigned long)f->n_params);
    return PPD_OK;
}

static ppd_status ppd__flow_check_desc(const ppd_flow_desc *desc, ppd_err *err) {
    if (!desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: desc is NULL");
    if (desc->d < 1 || desc->d > 4096) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: d = %d, want 1..4096", desc->d);
    if (desc->c < 0 || desc->c > 1000000) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: c = %d, want >= 0", desc->c);
    if (desc->n_transforms < 0 || desc->n_transforms > 64)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: n_transforms = %d, want 0..64", desc->n_transforms);
    if (desc->n_hidden < 0 || desc->n_hidden > 65536)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: n_hidden = %d, want 0..65536", desc->n_hidden);
    if (desc->n_layers < -1 || desc->n_layers > 64)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: n_layers = %d, want -1..64", desc->n_layers);
    return PPD_OK;
}

static void ppd__flow_init_linear(float *w, float *bias, int M, int K, int fan_in, const int *len, ppd_rng *r) {
    float bound = fan_in > 0 ? 1.0f / sqrtf((float)fan_in) : 0.0f;
    int m, k;
    for (m = 0; m < M; m++)
        for (k = 0; k < K; k++) {
            float u = (2.0f * ppd_rng_uniform_f(r) - 1.0f) * bound;
            w[(size_t)m * K + k] = (len && k >= len[m]) ? 0.0f : u;
        }
    for (m = 0; m < M; m++) bias[m] = (2.0f * ppd_rng_uniform_f(r) - 1.0f) * bound;
}

PPD_API ppd_status ppd_flow_create(ppd_flow *f, const ppd_flow_desc *desc, ppd_err *err) {
    ppd_rng r;
    int t, l, j;
    ppd_status s;
    if (!f) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: f is NULL");
    memset(f, 0, sizeof *f);
    PPD__TRY(ppd__flow_check_desc(desc, err));
    f->allocator = desc->allocator;
    f->d = desc->d; f->c = desc->c;
    f->nt = desc->n_transforms ? desc->n_transforms : 3;
    f->h = desc->n_hidden ? desc->n_hidden : 80;
    f->nl = desc->n_layers == 0 ? 2 : (desc->n_layers < 0 ? 0 : desc->n_layers);
    f->paper_exact = desc->paper_exact ? 1 : 0;
    if ((s = ppd__flow_layout(f, err)) != PPD_OK || (s = ppd__flow_alloc(f, err)) != PPD_OK ||
        (s = ppd__flow_set_prior(f, desc, err)) != PPD_OK) {
        ppd_flow_destroy(f);
        return s;
    }
    ppd_rng_seed(&r, desc->seed, 0x464c4f57u /* "FLOW" */);
    for (t = 0; t < f->nt; t++) {
        float *p = f->params + (size_t)t * f->block_size;
        int H = f->h, D = f->d;
        ppd__flow_init_linear(p + f->off_wc, p + f->off_bc, H, f->c, f->c, NULL, &r);
        ppd__flow_init_linear(p + f->off_w0, p + f->off_b0, H, D, D, f->len_in, &r);
        for (l = 0; l < f->nl; l++)
            ppd__flow_init_linear(p + f->off_wh + (size_t)l * H * H, p + f->off_bh + (size_t)l * H, H, H, H, f->len_h, &r);
        ppd__flow_init_linear(p + f->off_wf, p + f->off_bf, 2 * D, H, H, f->len_out, &r);
        for (j = 0; j < D; j++) f->perm[t * D + j] = j;
        ppd_rng_shuffle(&r, f->perm + (size_t)t * D, (size_t)D);
    }
    for (j = 0; j < f->d; j++) { f->theta_mean[j] = 0.0f; f->theta_std[j] = 1.0f; }
    for (j = 0; j < f->c; j++) { f->ctx_mean[j] = 0.0f; f->ctx_std[j] = 1.0f; }
    return PPD_OK;
}

PPD_API void ppd_flow_destroy(ppd_flow *f) {
    ppd_allocator a;
    if (!f) return;
    a = f->allocator;
    ppd_free(&a, f->params); ppd_free(&a, f->grads);
    ppd_free(&a, f->theta_mean); ppd_free(&a, f->theta_std);
    ppd_free(&a, f->ctx_mean); ppd_free(&a, f->ctx_std);
    ppd_free(&a, f->perm); ppd_free(&a, f->deg);
    ppd_free(&a, f->len_in); ppd_free(&a, f->len_h); ppd_free(&a, f->len_out); ppd_free(&a, f->grp);
    ppd_free(&a, f->pk); ppd_free(&a, f->plo); ppd_free(&a, f->phi);
    ppd_free(&a, f->team);
    memset(f, 0, sizeof *f);
}

PPD_API void ppd_flow_mask_counts(const ppd_flow *f, long *n_in, long *n_hidden, long *n_out) {
    long a = 0, b = 0, c = 0;
    int k;
    for (k = 0; k < f->h; k++) { a += f->len_in[k]; b += f->len_h[k]; }
    for (k = 0; k < 2 * f->d; k++) c += f->len_out[k];
    if (n_in) *n_in = a;
    if (n_hidden) *n_hidden = b;
    if (n_out) *n_out = c;
}

static int ppd__flow_row_finite(const float *v, int n) {
    int j;
    for (j = 0; j < n; j++) if (!isfinite(v[j])) return 0;
    return 1;
}

static ppd_status ppd__flow_zstats(int n, int dim, const float *x, const float *x2, int dim2,
                                   float *mean, float *sd, double floor_sd, ppd_err *err, const char *what) {
    int i, j;
    long cnt = 0;
    double *acc = (double *)calloc((size_t)(2 * dim + 1), sizeof(double));
    if (!acc) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: z-score");
    for (i = 0; i < n; i++) {
        const float *row = x + (size_t)i * dim;
        if (!ppd__flow_row_finite(row, dim) || (x2 && !ppd__flow_row_finite(x2 + (size_t)i * dim2, dim2))) continue;
        cnt++;
        for (j = 0; j < dim; j++) acc[j] += (double)row[j];
    }
    if (cnt < 2) { free(acc); return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: z-score of %s needs >= 2 finite rows, got %ld", what, cnt); }
    for (j = 0; j < dim; j++) acc[j] /= (double)cnt;
    for (i = 0; i < n; i++) {
        const float *row = x + (size_t)i * dim;
        if (!ppd__flow_row_finite(row, dim) || (x2 && !ppd__flow_row_finite(x2 + (size_t)i * dim2, dim2))) continue;
        for (j = 0; j < dim; j++) { double dv = (double)row[j] - acc[j]; acc[dim + j] += dv * dv; }
    }
    for (j = 0; j < dim; j++) {
        double s = sqrt(acc[dim + j] / (double)(cnt - 1));
        mean[j] = (float)acc[j];
        sd[j] = (float)(s < floor_sd ? floor_sd : s);
        if (sd[j] <= 0.0f) sd[j] = (float)floor_sd > 0.0f ? (float)floor_sd : 1e-30f;
    }
    free(acc);
    return PPD_OK;
}

PPD_API ppd_status ppd_flow_set_zscore(ppd_flow *f, int n, const float *theta, const float *ctx, ppd_err *err) {
    if (!f || !theta || n < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_set_zscore: need f, theta and n >= 2 (n = %d)", n);
    if (f->c > 0 && !ctx) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_set_zscore: ctx is NULL but c = %d", f->c);
    if (f->has_tf) {
        /* statistics of y = T(theta); non-finite rows stay non-finite (skipped) */
        float *y = (float *)ppd_malloc(&f->allocator, sizeof(float) * (size_t)n * f->d);
        int i, j;
        ppd_status s = PPD_OK;
        if (!y) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow_set_zscore: %d rows", n);
        for (i = 0; i < n && s == PPD_OK; i++) {
            const float *row = theta + (size_t)i * f->d;
            if (!ppd__flow_row_finite(row, f->d)) { for (j = 0; j < f->d; j++) y[(size_t)i * f->d + j] = row[j]; continue; }
            if (!ppd_flow_in_support(f, row)) s = ppd__flow_support_err(f, row, i, err, "flow_set_zscore");
            else s = ppd_flow_to_unconstrained(f, 1, row, y + (size_t)i * f->d, NULL, err);
        }
        if (s == PPD_OK) s = ppd__flow_zstats(n, f->d, y, f->c > 0 ? ctx : NULL, f->c, f->theta_mean, f->theta_std, 1e-14, err, "theta");
        ppd_free(&f->allocator, y);
        if (s != PPD_OK) return s;
    } else
    PPD__TRY(ppd__flow_zstats(n, f->d, theta, f->c > 0 ? ctx : NULL, f->c, f->theta_mean, f->theta_std, 1e-14, err, "theta"));
    if (f->c > 0) PPD__TRY(ppd__flow_zstats(n, f->c, ctx, theta, f->d, f->ctx_mean, f->ctx_std, 1e-7, err, "context"));
    return PPD_OK;
}

/* ---- workspace and passes ---- */

typedef struct ppd__flow_ws {
    int B;
    float *mem;
    float *c;        /* (C,B) standardised context */
    float *u;        /* (nt+1, D, B): u[t] is block t's input, u[nt] = z */
    float *g;        /* (nt, H, B) context tanh */
    float *h;        /* (nt, nl+1, H, B) */
    float *o;        /* (nt, 2D, B) */
    float *s;        /* (nt, D, B) scales */
    float *ld;       /* (B) sum log scale */
    float *lj;       /* (B) log|dT/dtheta| of the prior transform (-inf outside) */
    float *du, *du2, *dh, *dh2, *dout, *dg;  /* backward scratch */
    float *dcm;      /* (C,B) room for dc */
    float *dc;       /* NULL, or dcm: the backward pass then adds d loss / d c (standardised) */
} ppd__flow_ws;

static ppd_status ppd__flow_ws_alloc(const ppd_flow *f, int B, ppd__flow_ws *w, ppd_err *err) {
    size_t D = (size_t)f->d, H = (size_t)f->h, C = (size_t)(f->c > 0 ? f->c : 1), T = (size_t)f->nt;
    size_t L1 = (size_t)f->nl + 1, n, o = 0;
    n = (C + (T + 1) * D + T * H + T * L1 * H + T * 2 * D + T * D + 2 + 2 * D + 2 * H + 2 * D + H + C) * (size_t)B;
    memset(w, 0, sizeof *w);
    w->B = B;
    w->mem = (float *)ppd_calloc(&f->allocator, n, sizeof(float));
    if (!w->mem) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: workspace of %lu floats", (unsigned long)n);
    w->c = w->mem + o; o += C * B;
    w->u = w->mem + o; o += (T + 1) * D * B;
    w->g = w->mem + o; o += T * H * B;
    w->h = w->mem + o; o += T * L1 * H * B;
    w->o = w->mem + o; o += T * 2 * D * B;
    w->s = w->mem + o; o += T * D * B;
    w->ld = w->mem + o; o += (size_t)B;
    w->lj = w->mem + o; o += (size_t)B;
    w->du = w->mem + o; o += D * B;
    w->du2 = w->mem + o; o += D * B;
    w->dh = w->mem + o; o += H * B;
    w->dh2 = w->mem + o; o += H * B;
    w->dout = w->mem + o; o += 2 * D * B;
    w->dg = w->mem + o; o += H * B;
    w->dcm = w->mem + o; o += C * B;
    (void)o;
    return PPD_OK;
}

static void ppd__flow_ws_free(const ppd_flow *f, ppd__flow_ws *w) {
    ppd_free(&f->allocator, w->mem);
    w->mem = NULL;
}

/* Load rows [0,nb) of theta (row-major, stride d) z-scored into u[0] and the
   context into c (ctx_stride 0: one context for all rows). */
static void ppd__flow_load(const ppd_flow *f, ppd__flow_ws *w, int nb, const float *theta,
                           const float *ctx, int ctx_stride) {
    int D = f->d, C = f->c, B = w->B, i, j;
    for (i = 0; i < B; i++) w->lj[i] = 0.0f;
    for (j = 0; j < D; j++) {
        float mu = f->theta_mean[j], is = 1.0f / f->theta_std[j];
        float *u = w->u + (size_t)j * B;
        if (theta && f->has_tf) {
            /* y = T(theta); outside the support: lj = -inf, u = 0 (finite passes) */
            for (i = 0; i < nb; i++) {
                double y, l;
                if (ppd__flow_tf(f, j, (double)theta[(size_t)i * D + j], &y, &l, NULL, NULL)) {
                    u[i] = ((float)y - mu) * is;
                    w->lj[i] += (float)l;
                } else { u[i] = 0.0f; w->lj[i] = -HUGE_VALF; }
            }
        } else if (theta) for (i = 0; i < nb; i++) u[i] = (theta[(size_t)i * D + j] - mu) * is;
        for (i = nb; i < B; i++) u[i] = 0.0f;
    }
    for (j = 0; j < C; j++) {
        float mu = f->ctx_mean[j], is = 1.0f / f->ctx_std[j];
        float *c = w->c + (size_t)j * B;
        for (i = 0; i < nb; i++) c[i] = (ctx[(size_t)i * ctx_stride + j] - mu) * is;
        for (i = nb; i < B; i++) c[i] = 0.0f;
    }
}

/* Context layer of block t into w->g (all rows; B columns). */
static void ppd__flow_ctx_layer(const ppd_flow *f, ppd__flow_ws *w, int t, int shared) {
    const float *p = f->params + (size_t)t * f->block_size;
    int H = f->h, C = f->c, B = w->B, k, j, b;
    float *g = w->g + (size_t)t * H * B;
    if (shared) {   /* one context: compute a column, broadcast */
        for (k = 0; k < H; k++) {
            float a = p[f->off_bc + k];
            for (j = 0; j < C; j++) a += p[f->off_wc + (size_t)k * C + j] * w->c[(size_t)j * B];
            a = ppd__flow_tanh1(a);
            for (b = 0; b < B; b++) g[(size_t)k * B + b] = a;
        }
        return;
    }
    /* dense: every row uses all C inputs */
    for (k = 0; k < H; k++) {
        float *y = g + (size_t)k * B;
        const float *wr = p + f->off_wc + (size_t)k * C;
        float bk = p[f->off_bc + k];
        for (b = 0; b < B; b++) y[b] = bk;
        for (j = 0; j < C; j++) {
            const float wv = wr[j], *x = w->c + (size_t)j * B;
            for (b = 0; b < B; b++) y[b] += wv * x[b];
        }
    }
    ppd__flow_tanh_v(g, (size_t)H * B);
}

/* Forward (data -> noise) over the whole workspace; fills u, g, h, o, s, ld. */
static void ppd__flow_fwd(const ppd_flow *f, ppd__flow_ws *w, int shared_ctx) {
    int D = f->d, H = f->h, B = w->B, L1 = f->nl + 1, t, l, i, b;
    for (b = 0; b < B; b++) w->ld[b] = 0.0f;
    for (t = 0; t < f->nt; t++) {
        const float *p = f->params + (size_t)t * f->block_size;
        float *u = w->u + (size_t)t * D * B, *un = u + (size_t)D * B;
        float *g = w->g + (size_t)t * H * B;
        float *h = w->h + (size_t)t * L1 * H * B;
        float *o = w->o + (size_t)t * 2 * D * B, *s = w->s + (size_t)t * D * B;
        const int *perm = f->perm + (size_t)t * D;
        ppd__flow_ctx_layer(f, w, t, shared_ctx);
        ppd__flow_rows(p + f->off_w0, D, p + f->off_b0, f->len_in, 0, H, u, f->c > 0 ? g : NULL, h, B);
        ppd__flow_tanh_v(h, (size_t)H * B);
        for (l = 0; l < f->nl; l++) {
            float *hi = h + (size_t)l * H * B, *ho = hi + (size_t)H * B;
            ppd__flow_rows(p + f->off_wh + (size_t)l * H * H, H, p + f->off_bh + (size_t)l * H, f->len_h, 0, H, hi, NULL, ho, B);
            ppd__flow_tanh_v(ho, (size_t)H * B);
        }
        ppd__flow_rows(p + f->off_wf, H, p + f->off_bf, f->len_out, 0, 2 * D, h + (size_t)f->nl * H * B, NULL, o, B);
        for (i = 0; i < D; i++) {
            const float *raw = o + (size_t)i * B;
            float *si = s + (size_t)i * B;
            for (b = 0; b < B; b++) {
                float sc = ppd__flow_softplus(raw[b]) + 1e-3f;
                si[b] = sc;
                w->ld[b] += logf(sc);
            }
        }
        /* z_i = s_i u_i + t_i, then output k = z[perm[k]] */
        for (i = 0; i < D; i++) {
            int src = perm[i];
            const float *si = s + (size_t)src * B, *ui = u + (size_t)src * B, *sh = o + (size_t)(D + src) * B;
            float *dst = un + (size_t)i * B;
            for (b = 0; b < B; b++) dst[b] = si[b] * ui[b] + sh[b];
        }
    }
}

static double ppd__flow_logstd_sum(const ppd_flow *f) {
    double s = 0.0;
    int j;
    for (j = 0; j < f->d; j++) s += log((double)f->theta_std[j]);
    return s;
}

/* log q per row from a completed forward pass. */
static void ppd__flow_lp(const ppd_flow *f, const ppd__flow_ws *w, int nb, float *lp) {
    int D = f->d, B = w->B, i, j;
    const float *z = w->u + (size_t)f->nt * D * B;
    double c0 = -0.5 * D * log(2.0 * PPD__PI) - ppd__flow_logstd_sum(f);
    for (i = 0; i < nb; i++) {
        double q = 0.0;
        for (j = 0; j < D; j++) { double zz = z[(size_t)j * B + i]; q += zz * zz; }
        lp[i] = (float)(c0 - 0.5 * q + (double)w->ld[i] + (double)w->lj[i]);
    }
}

/* d c(C,B) += Wc^T dg(H,B) for block params p: the context's gradient
   through the block's context layer (joint training of an embedding net). */
static void ppd__flow_ctx_bwd(const ppd_flow *f, const float *p, const float *dg, float *dc, int B) {
    int H = f->h, C = f->c, k, j, b;
    for (k = 0; k < H; k++) {
        const float *wr = p + f->off_wc + (size_t)k * C, *dgk = dg + (size_t)k * B;
        for (j = 0; j < C; j++) {
            const float wv = wr[j];
            float *dcj = dc + (size_t)j * B;
            for (b = 0; b < B; b++) dcj[b] += wv * dgk[b];
        }
    }
}

/* Backward of loss = -sum_b wt[b] * log q_b. Accumulates parameter grads into
   g (if non-NULL) and leaves d loss / d u0 in w->du (feature-major). */
static void ppd__flow_bwd(const ppd_flow *f, ppd__flow_ws *w, const float *wt, float *grad, int shared_ctx) {
    int D = f->d, H = f->h, C = f->c, B = w->B, L1 = f->nl + 1, t, l, i, b;
    float *du = w->du, *dz = w->du2;
    const float *zf = w->u + (size_t)f->nt * D * B;
    for (i = 0; i < D; i++) for (b = 0; b < B; b++) du[(size_t)i * B + b] = wt[b] * zf[(size_t)i * B + b];
    for (t = f->nt - 1; t >= 0; t--) {
        const float *p = f->params + (size_t)t * f->block_size;
        float *gp = grad ? grad + (size_t)t * f->block_size : NULL;
        const float *u = w->u + (size_t)t * D * B;
        const float *g = w->g + (size_t)t * H * B;
        const float *h = w->h + (size_t)t * L1 * H * B;
        const float *o = w->o + (size_t)t * 2 * D * B, *s = w->s + (size_t)t * D * B;
        const int *perm = f->perm + (size_t)t * D;
        float *dout = w->dout, *dh = w->dh, *dh2 = w->dh2;
        /* un-permute: d z[perm[k]] = d out[k] */
        for (i = 0; i < D; i++) memcpy(dz + (size_t)perm[i] * B, du + (size_t)i * B, sizeof(float) * (size_t)B);
        for (i = 0; i < D; i++) {
            const float *ui = u + (size_t)i * B, *si = s + (size_t)i * B, *raw = o + (size_t)i * B;
            float *dzi = dz + (size_t)i * B, *dsc = dout + (size_t)i * B, *dsh = dout + (size_t)(D + i) * B;
            float *dui = du + (size_t)i * B;
            for (b = 0; b < B; b++) {
                float dzb = dzi[b];
                float ds = dzb * ui[b] - wt[b] / si[b];
                float sg = 1.0f / (1.0f + expf(-raw[b]));
                dsh[b] = dzb;
                dsc[b] = ds * sg;
                dui[b] = dzb * si[b];   /* direct path; the MADE path is added below */
            }
        }
        /* output layer */
        memset(dh, 0, sizeof(float) * (size_t)H * B);
        if (gp) ppd__flow_rows_bwd_w(H, f->len_out, 2 * D, dout, h + (size_t)f->nl * H * B, gp + f->off_wf, gp + f->off_bf, B);
        ppd__flow_rows_bwd_x(p + f->off_wf, H, f->len_out, 2 * D, dout, dh, B);
        for (l = f->nl - 1; l >= 0; l--) {
            const float *hi = h + (size_t)l * H * B, *ho = hi + (size_t)H * B;
            size_t q, n = (size_t)H * B;
            for (q = 0; q < n; q++) dh[q] *= 1.0f - ho[q] * ho[q];
            memset(dh2, 0, sizeof(float) * n);
            if (gp) ppd__flow_rows_bwd_w(H, f->len_h, H, dh, hi, gp + f->off_wh + (size_t)l * H * H, gp + f->off_bh + (size_t)l * H, B);
            ppd__flow_rows_bwd_x(p + f->off_wh + (size_t)l * H * H, H, f->len_h, H, dh, dh2, B);
            { float *tmp = dh; dh = dh2; dh2 = tmp; }
        }
        {
            size_t q, n = (size_t)H * B;
            for (q = 0; q < n; q++) dh[q] *= 1.0f - h[q] * h[q];   /* d a0 */
            if (gp) ppd__flow_rows_bwd_w(D, f->len_in, H, dh, u, gp + f->off_w0, gp + f->off_b0, B);
            ppd__flow_rows_bwd_x(p + f->off_w0, D, f->len_in, H, dh, du, B);
            if ((gp || w->dc) && C > 0) {
                float *dg = w->dg;
                for (q = 0; q < n; q++) dg[q] = dh[q] * (1.0f - g[q] * g[q]);
                if (w->dc) ppd__flow_ctx_bwd(f, p, dg, w->dc, B);
                if (gp && shared_ctx) {
                    /* all columns of c equal: dW = (sum_b dg) c^T */
                    int k, j;
                    for (k = 0; k < H; k++) {
                        float sdg = 0.0f;
                        for (b = 0; b < B; b++) sdg += dg[(size_t)k * B + b];
                        gp[f->off_bc + k] += sdg;
                        for (j = 0; j < C; j++) gp[f->off_wc + (size_t)k * C + j] += sdg * w->c[(size_t)j * B];
                    }
                } else if (gp) {
                    int k;
                    for (k = 0; k < H; k++) {
                        int j;
                        const float *dgk = dg + (size_t)k * B;
                        float sdg = 0.0f;
                        for (b = 0; b < B; b++) sdg += dgk[b];
                        gp[f->off_bc + k] += sdg;
                        for (j = 0; j < C; j++) gp[f->off_wc + (size_t)k * C + j] += ppd__flow_dot(dgk, w->c + (size_t)j * B, B);
                    }
                }
            }
        }
    }
}

/* Degree-wise inverse of all blocks: w->u[nt] holds z; fills u[0..nt) and
   ld = sum log scale (the forward log-det), leaving h/g consistent. */
static void ppd__flow_inv(const ppd_flow *f, ppd__flow_ws *w, int shared_ctx) {
    int D = f->d, H = f->h, B = w->B, L1 = f->nl + 1, t, l, i, b, dg;
    int dmax = f->deg[H > 0 ? H - 1 : 0];
    for (b = 0; b < B; b++) w->ld[b] = 0.0f;
    for (t = f->nt - 1; t >= 0; t--) {
        const float *p = f->params + (size_t)t * f->block_size;
        float *u = w->u + (size_t)t * D * B, *un = u + (size_t)D * B;
        float *g = w->g + (size_t)t * H * B;
        float *h = w->h + (size_t)t * L1 * H * B;
        float *o = w->o + (size_t)t * 2 * D * B, *s = w->s + (size_t)t * D * B;
        float *zb = w->du2;   /* z before the permutation */
        const int *perm = f->perm + (size_t)t * D;
        for (i = 0; i < D; i++) memcpy(zb + (size_t)perm[i] * B, un + (size_t)i * B, sizeof(float) * (size_t)B);
        ppd__flow_ctx_layer(f, w, t, shared_ctx);
        for (dg = 0; dg <= D; dg++) {
            /* 1. feature i = dg - 1 from units of degree < dg */
            if (dg >= 1) {
                int fi = dg - 1;
                const float *hl = h + (size_t)f->nl * H * B;
                float *raw = o + (size_t)fi * B, *sh = o + (size_t)(D + fi) * B;
                float *ui = u + (size_t)fi * B, *si = s + (size_t)fi * B, *zi = zb + (size_t)fi * B;
                ppd__flow_rows(p + f->off_wf, H, p + f->off_bf, f->len_out, fi, fi + 1, hl, NULL, o, B);
                ppd__flow_rows(p + f->off_wf, H, p + f->off_bf, f->len_out, D + fi, D + fi + 1, hl, NULL, o, B);
                for (b = 0; b < B; b++) {
                    float sc = ppd__flow_softplus(raw[b]) + 1e-3f;
                    si[b] = sc;
                    ui[b] = (zi[b] - sh[b]) / sc;
                    w->ld[b] += logf(sc);
                }
            }
            /* 2. units of degree dg in every layer (they need inputs < dg+1... i.e. u_0..u_{dg-1}) */
            if (dg <= dmax && f->grp[dg + 1] > f->grp[dg]) {
                int r0 = f->grp[dg], r1 = f->grp[dg + 1];
                ppd__flow_rows(p + f->off_w0, D, p + f->off_b0, f->len_in, r0, r1, u, f->c > 0 ? g : NULL, h, B);
                ppd__flow_tanh_v(h + (size_t)r0 * B, (size_t)(r1 - r0) * B);
                for (l = 0; l < f->nl; l++) {
                    float *hi = h + (size_t)l * H * B, *ho = hi + (size_t)H * B;
                    ppd__flow_rows(p + f->off_wh + (size_t)l * H * H, H, p + f->off_bh + (size_t)l * H, f->len_h, r0, r1, hi, NULL, ho, B);
                    ppd__flow_tanh_v(ho + (size_t)r0 * B, (size_t)(r1 - r0) * B);
                }
            }
        }
    }
}

/* u[blk] -> theta rows out (nb, d) through T^-1; w->lj gets log|dT/dtheta|
   at each row (0 without a transform). */
static void ppd__flow_store(const ppd_flow *f, ppd__flow_ws *w, int nb, int blk, float *out) {
    int D = f->d, B = w->B, i, j;
    const float *u = w->u + (size_t)blk * D * B;
    for (i = 0; i < B; i++) w->lj[i] = 0.0f;
    for (j = 0; j < D; j++) {
        float mu = f->theta_mean[j], sd = f->theta_std[j];
        if (f->has_tf)
            for (i = 0; i < nb; i++) {
                double l;
                out[(size_t)i * D + j] = ppd__flow_tf_inv(f, j, (double)(u[(size_t)j * B + i] * sd + mu), &l);
                w->lj[i] += (float)l;
            }
        else for (i = 0; i < nb; i++) out[(size_t)i * D + j] = u[(size_t)j * B + i] * sd + mu;
    }
}

static ppd_status ppd__flow_check(const ppd_flow *f, int n, const void *a, const float *ctx, ppd_err *err, const char *fn) {
    if (!f || !f->params) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: flow is NULL or not created", fn);
    if (n < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: n = %d < 0", fn, n);
    if (n > 0 && !a) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: input array is NULL", fn);
    if (n > 0 && f->c > 0 && !ctx) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: ctx is NULL but the flow has c = %d", fn, f->c);
    return PPD_OK;
}

/* NaN/Inf in an input would propagate silently into log q or samples. */
static ppd_status ppd__flow_check_finite(const float *p, size_t count, ppd_err *err, const char *fn, const char *what) {
    size_t i;
    if (!p) return PPD_OK;
    for (i = 0; i < count; i++)
        if (!isfinite(p[i]))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "%s: %s[%lu] = %g is not finite", fn, what,
                               (unsigned long)i, (double)p[i]);
    return PPD_OK;
}

/* nw workspaces of B rows, all allocated by the calling thread: a worker's
   malloc would come from a per-thread arena that glibc trims, i.e. fresh
   page faults on every call. */
static ppd_status ppd__flow_ws_many(const ppd_flow *f, int nw, int B, ppd__flow_ws **out, ppd_err *err) {
    int i;
    ppd__flow_ws *ws = (ppd__flow_ws *)ppd_calloc(&f->allocator, (size_t)nw, sizeof *ws);
    *out = ws;
    if (!ws) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: %d workspaces", nw);
    for (i = 0; i < nw; i++) PPD__TRY(ppd__flow_ws_alloc(f, B, &ws[i], err));
    return PPD_OK;
}

static void ppd__flow_ws_many_free(const ppd_flow *f, int nw, ppd__flow_ws *ws) {
    int i;
    if (!ws) return;
    for (i = 0; i < nw; i++) if (ws[i].mem) ppd__flow_ws_free(f, &ws[i]);
    ppd_free(&f->allocator, ws);
}

/* Threads for an inference call of nchunk chunks: up to nth, 1 or nth by
   the flow's measurements (slot: 0 log_prob, 1 sampling; ppd__team_size).
   An inference call is short (1,000 rows of log_prob are ~2 ms of one core),
   so when the other core is busy a team of 2 waits at the closing barrier
   for a thread that has not been scheduled, and is slower than 1; the team
   that runs faster here is used, the other re-measured now and then. */
static int ppd__flow_team(const ppd_flow *f, int slot, int nth, int nchunk) {
    if (nth > nchunk) nth = nchunk;
    if (nth <= 1 || !f->team) return 1;
    return ppd__team_size(&f->team[slot], nth);
}

static void ppd__flow_team_done(const ppd_flow *f, int slot, int team, int nchunk, double t0, double rows) {
    if (f->team && nchunk > 1) ppd__team_record(&f->team[slot], team, ppd__team_clock() - t0, rows);
}

/* log q of rows [r0, r0 + nb) (nb <= w->B) through workspace w. */
static void ppd__flow_lp_chunk(const ppd_flow *f, ppd__flow_ws *w, int r0, int nb, const float *theta,
                               const float *ctx, int cstride, float *lp) {
    ppd__flow_load(f, w, nb, theta + (size_t)r0 * f->d, f->c > 0 ? ctx + (size_t)r0 * cstride : NULL, cstride);
    ppd__flow_fwd(f, w, cstride == 0);
    ppd__flow_lp(f, w, nb, lp + r0);
}

/* Every row is computed alone (the layers are element-wise over the rows of
   a chunk), so lp does not depend on the chunking or on the thread count. */
static ppd_status ppd__flow_lp_impl(const ppd_flow *f, int n, const float *theta, const float *ctx, int cstride,
                                    float *lp, int n_threads, ppd_err *err) {
    int nchunk = (n + PPD__FLOW_CHUNK - 1) / PPD__FLOW_CHUNK, ci, team;
    ppd__flow_ws *ws = NULL;
    ppd_status st;
    double t0;
    if (n == 0) return PPD_OK;
    team = ppd__flow_team(f, 0, n_threads, nchunk);
    st = ppd__flow_ws_many(f, team, PPD__FLOW_CHUNK, &ws, err);
    if (st == PPD_OK) {
        t0 = ppd__team_clock();
        /* dynamic: a thread on a busy core takes fewer chunks */
        PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1))
        for (ci = 0; ci < nchunk; ci++) {
            int r0 = ci * PPD__FLOW_CHUNK;
            ppd__flow_lp_chunk(f, &ws[PPD__GEMM_TID()], r0, PPD__MIN(PPD__FLOW_CHUNK, n - r0), theta, ctx, cstride, lp);
        }
        ppd__flow_team_done(f, 0, team, nchunk, t0, (double)n);
    }
    ppd__flow_ws_many_free(f, team, ws);
    return st;
}

PPD_API ppd_status ppd_flow_log_prob(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                     float *lp, int n_threads, ppd_err *err) {
    PPD__TRY(ppd__flow_check(f, n, theta, ctx, err, "flow_log_prob"));
    PPD__TRY(ppd__flow_check_finite(theta, (size_t)n * f->d, err, "flow_log_prob", "theta"));
    PPD__TRY(ppd__flow_check_finite(ctx, (size_t)n * f->c, err, "flow_log_prob", "ctx"));
    if (n > 0 && !lp) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_log_prob: lp is NULL");
    return ppd__flow_lp_impl(f, n, theta, ctx, f->c, lp, n_threads, err);
}

PPD_API ppd_status ppd_flow_log_prob1(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                      float *lp, int n_threads, ppd_err *err) {
    PPD__TRY(ppd__flow_check(f, n, theta, ctx, err, "flow_log_prob1"));
    PPD__TRY(ppd__flow_check_finite(theta, (size_t)n * f->d, err, "flow_log_prob1", "theta"));
    PPD__TRY(ppd__flow_check_finite(ctx, (size_t)f->c, err, "flow_log_prob1", "ctx"));
    if (n > 0 && !lp) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_log_prob1: lp is NULL");
    return ppd__flow_lp_impl(f, n, theta, ctx, 0, lp, n_threads, err);
}

/* theta -> z (inverse = 0) or z -> theta (inverse = 1), chunk by chunk, with
   log |det| of the direction taken. */
static ppd_status ppd__flow_map(const ppd_flow *f, int n, const float *in, const float *ctx, float *out,
                                float *logdet, int inverse, ppd_err *err) {
    const char *fn = inverse ? "flow_inverse" : "flow_forward";
    ppd__flow_ws w;
    int r0, i, j;
    double ls;
    PPD__TRY(ppd__flow_check(f, n, in, ctx, err, fn));
    PPD__TRY(ppd__flow_check_finite(in, (size_t)n * f->d, err, fn, inverse ? "z" : "theta"));
    if (inverse && n > 0 && !out) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_inverse: theta is NULL");
    PPD__TRY(ppd__flow_ws_alloc(f, PPD__FLOW_CHUNK, &w, err));
    ls = ppd__flow_logstd_sum(f);
    for (r0 = 0; r0 < n; r0 += PPD__FLOW_CHUNK) {
        int nb = PPD__MIN(PPD__FLOW_CHUNK, n - r0), D = f->d;
        float *zz = w.u + (size_t)f->nt * D * w.B;
        const float *cx = f->c > 0 ? ctx + (size_t)r0 * f->c : NULL;
        if (!inverse) {
            ppd__flow_load(f, &w, nb, in + (size_t)r0 * D, cx, f->c);
            ppd__flow_fwd(f, &w, 0);
            for (i = 0; i < nb; i++) {
                for (j = 0; j < D; j++) if (out) out[(size_t)(r0 + i) * D + j] = zz[(size_t)j * w.B + i];
                if (logdet) logdet[r0 + i] = (float)((double)w.ld[i] - ls + (double)w.lj[i]);
            }
            continue;
        }
        ppd__flow_load(f, &w, nb, NULL, cx, f->c);
        for (j = 0; j < D; j++) {
            for (i = 0; i < nb; i++) zz[(size_t)j * w.B + i] = in[(size_t)(r0 + i) * D + j];
            for (; i < w.B; i++) zz[(size_t)j * w.B + i] = 0.0f;
        }
        ppd__flow_inv(f, &w, 0);
        ppd__flow_store(f, &w, nb, 0, out + (size_t)r0 * D);
        if (logdet) for (i = 0; i < nb; i++) logdet[r0 + i] = (float)(ls - (double)w.ld[i] - (double)w.lj[i]);
    }
    ppd__flow_ws_free(f, &w);
    return PPD_OK;
}
PPD_API ppd_status ppd_flow_forward(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                    float *z, float *logdet, ppd_err *err) {
    return ppd__flow_map(f, n, theta, ctx, z, logdet, 0, err);
}
PPD_API ppd_status ppd_flow_inverse(const ppd_flow *f, int n, const float *z, const float *ctx,
                                    float *theta, float *logdet, ppd_err *err) {
    return ppd__flow_map(f, n, z, ctx, theta, logdet, 1, err);
}

static int ppd__flow_inside(const ppd_flow_support *sup, const float *th, int d) {
    int j;
    if (!sup) return 1;
    for (j = 0; j < d; j++) {
        if (!isfinite(th[j])) return 0;
        if (sup->lo && (double)th[j] < sup->lo[j]) return 0;
        if (sup->hi && (double)th[j] > sup->hi[j]) return 0;
    }
    if (sup->inside && !sup->inside(sup->user, th, d)) return 0;
    return 1;
}

#define PPD__FLOW_SROUND 64   /* at most 64 chunks (16,384 rows) per sampling round */

/* Rows of one sampling round: the rows still wanted over the acceptance seen
   so far (+5%, whole chunks, at most PPD__FLOW_SROUND chunks, and at most
   the first round's, which sizes the buffers). It depends on the counts only, never on the thread count, so neither do the samples nor
   the generator's state afterwards. */
static int ppd__flow_round_rows(int n, long acc, long drawn) {
    double want = (double)(n - acc), rows;
    int B = PPD__FLOW_CHUNK, ck;
    if (drawn > 0) want *= acc > 0 ? 1.05 * (double)drawn / (double)acc : 8.0;
    rows = want < (double)B * PPD__FLOW_SROUND ? want : (double)B * PPD__FLOW_SROUND;
    ck = (int)((rows + B - 1) / B);
    return (ck < 1 ? 1 : ck) * B;
}

/* Chunk k of a sampling round: z rows [kB, kB + B) -> theta rows and log q. */
static void ppd__flow_sample_chunk(const ppd_flow *f, ppd__flow_ws *w, const float *ctx, int k, const float *zbuf,
                                   float *tbuf, float *lbuf, double c0) {
    const int B = PPD__FLOW_CHUNK, D = f->d;
    float *zz = w->u + (size_t)f->nt * D * w->B;
    int i, q;
    ppd__flow_load(f, w, B, NULL, ctx, 0);
    for (q = 0; q < D; q++)
        for (i = 0; i < B; i++) zz[(size_t)q * B + i] = zbuf[((size_t)k * B + i) * D + q];
    ppd__flow_inv(f, w, 1);
    ppd__flow_store(f, w, B, 0, tbuf + (size_t)k * B * D);
    for (i = 0; i < B; i++) {
        double qq = 0.0;
        for (q = 0; q < D; q++) { double zv = zz[(size_t)q * B + i]; qq += zv * zv; }
        lbuf[(size_t)k * B + i] = (float)(c0 - 0.5 * qq + (double)w->ld[i] + (double)w->lj[i]);
    }
}

/* Rounds of many chunks, one parallel region each: the noise is drawn
   serially (the stream does not depend on the thread count), the chunks are
   inverted in parallel (each row alone, so the bits do not depend on the
   chunk or the thread), then accepted in draw order. */
PPD_API ppd_status ppd_flow_sample(const ppd_flow *f, const float *ctx, int n, ppd_rng *rng,
                                   const ppd_flow_support *sup, float *out, float *lp,
                                   ppd_flow_sample_info *info, int n_threads, ppd_err *err) {
    int D, nth, cap;
    long drawn = 0, acc = 0, budget;
    const int B = PPD__FLOW_CHUNK;
    float *zbuf = NULL, *tbuf = NULL, *lbuf = NULL;
    ppd__flow_ws *ws = NULL;
    double c0;
    ppd_status st = PPD_OK;
    PPD__TRY(ppd__flow_check(f, n, out, ctx, err, "flow_sample"));
    PPD__TRY(ppd__flow_check_finite(ctx, (size_t)f->c, err, "flow_sample", "ctx"));
    if (!rng) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_sample: rng is NULL");
    if (info) memset(info, 0, sizeof *info);
    if (n == 0) return PPD_OK;
    D = f->d;
    budget = sup && sup->max_draws > 0 ? sup->max_draws : 1000L * n + 100000L;
    cap = ppd__flow_round_rows(n, 0, 0);   /* the first round is the largest any round gets */
    nth = n_threads < 1 ? 1 : PPD__MIN(n_threads, cap / B);
    zbuf = (float *)ppd_malloc(&f->allocator, sizeof(float) * (size_t)cap * D);
    tbuf = (float *)ppd_malloc(&f->allocator, sizeof(float) * (size_t)cap * D);
    lbuf = (float *)ppd_malloc(&f->allocator, sizeof(float) * (size_t)cap);
    if (!zbuf || !tbuf || !lbuf) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow_sample: buffers"); goto done; }
    if ((st = ppd__flow_ws_many(f, nth, B, &ws, err)) != PPD_OK) goto done;
    c0 = -0.5 * D * log(2.0 * PPD__PI) - ppd__flow_logstd_sum(f);
    while (acc < n) {
        int rows, nck, team, i, j, k;
        double t0;
        if (drawn >= budget) {
            st = ppd_err_set(err, PPD_ERR_OUT_OF_PRIOR,
                             "flow_sample: %ld of %d samples accepted after %ld draws (acceptance %.3g): the posterior is mostly outside the prior support",
                             acc, n, drawn, drawn > 0 ? (double)acc / (double)drawn : 0.0);
            goto done;
        }
        rows = PPD__MIN(ppd__flow_round_rows(n, acc, drawn), cap);
        nck = rows / B;
        for (i = 0; i < rows * D; i++) zbuf[i] = (float)ppd_rng_normal(rng);
        team = ppd__flow_team(f, 1, nth, nck);
        t0 = ppd__team_clock();
        PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1))
        for (k = 0; k < nck; k++) ppd__flow_sample_chunk(f, &ws[PPD__GEMM_TID()], ctx, k, zbuf, tbuf, lbuf, c0);
        ppd__flow_team_done(f, 1, team, nck, t0, (double)rows);
        for (i = 0; i < rows && acc < n; i++) {
            const float *th = tbuf + (size_t)i * D;
            drawn++;
            if (!ppd__flow_inside(sup, th, D)) continue;
            for (j = 0; j < D; j++) out[(size_t)acc * D + j] = th[j];
            if (lp) lp[acc] = lbuf[i];
            acc++;
        }
    }
done:
    if (info) { info->drawn = drawn; info->accepted = acc; info->acceptance = drawn > 0 ? (double)acc / (double)drawn : 0.0; }
    ppd__flow_ws_many_free(f, nth, ws);
    ppd_free(&f->allocator, zbuf); ppd_free(&f->allocator, tbuf); ppd_free(&f->allocator, lbuf);
    return st;
}

PPD_API ppd_status ppd_flow_grad_theta(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                       float *lp, float *dlp, ppd_err *err) {
    ppd__flow_ws w;
    float *wt;
    int r0, i, j;
    PPD__TRY(ppd__flow_check(f, n, theta, ctx, err, "flow_grad_theta"));
    PPD__TRY(ppd__flow_ws_alloc(f, PPD__FLOW_CHUNK, &w, err));
    wt = (float *)ppd_malloc(&f->allocator, sizeof(float) * PPD__FLOW_CHUNK);
    if (!wt) { ppd__flow_ws_free(f, &w); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow_grad_theta"); }
    for (i = 0; i < PPD__FLOW_CHUNK; i++) wt[i] = 1.0f;
    for (r0 = 0; r0 < n; r0 += PPD__FLOW_CHUNK) {
        int nb = PPD__MIN(PPD__FLOW_CHUNK, n - r0), D = f->d;
        ppd__flow_load(f, &w, nb, theta + (size_t)r0 * D, ctx, 0);
        ppd__flow_fwd(f, &w, 1);
        if (lp) ppd__flow_lp(f, &w, nb, lp + r0);
        ppd__flow_bwd(f, &w, wt, NULL, 1);
        if (dlp)
            for (j = 0; j < D; j++) {
                float is = 1.0f / f->theta_std[j];
                for (i = 0; i < nb; i++) {
                    float gy = -w.du[(size_t)j * w.B + i] * is;
                    double y, dy, dlj;
                    /* chain rule through T: d/dtheta = dy/dtheta d/dy + d log|T'| / dtheta */
                    if (f->has_tf) {
                        if (ppd__flow_tf(f, j, (double)theta[(size_t)(r0 + i) * D + j], &y, NULL, &dy, &dlj))
                            gy = (float)((double)gy * dy + dlj);
                        else gy = 0.0f;
                    }
                    dlp[(size_t)(r0 + i) * D + j] = gy;
                }
            }
    }
    ppd_free(&f->allocator, wt);
    ppd__flow_ws_free(f, &w);
    return PPD_OK;
}

/* Loss + grads for rows [0,n) (theta (n,d), ctx (n,c)) with per-thread
   workspaces; grads written to out_grad (zeroed here); partial sums over
   threads are added in thread order. */
typedef struct ppd__flow_tws {
    int nth, B;
    ppd__flow_ws *w;
    float *g;        /* (nth-1, n_params) extra grad buffers */
    float *wt;       /* (nth, B) */
    float *lp;       /* (nth, B) */
    ppd__team team;  /* threads that run the nth chunks (same bits for any) */
    float *dctx;     /* NULL, or (n,c): step_grad writes d loss / d ctx (raw units) */
} ppd__flow_tws;

static void ppd__flow_tws_free(const ppd_flow *f, ppd__flow_tws *tw) {
    int i;
    if (tw->w) for (i = 0; i < tw->nth; i++) if (tw->w[i].mem) ppd__flow_ws_free(f, &tw->w[i]);
    ppd_free(&f->allocator, tw->w); ppd_free(&f->allocator, tw->g);
    ppd_free(&f->allocator, tw->wt); ppd_free(&f->allocator, tw->lp);
    memset(tw, 0, sizeof *tw);
}

static ppd_status ppd__flow_tws_alloc(const ppd_flow *f, int nth, int B, ppd__flow_tws *tw, ppd_err *err) {
    int i;
    memset(tw, 0, sizeof *tw);
    tw->nth = nth; tw->B = B;
    tw->w = (ppd__flow_ws *)ppd_calloc(&f->allocator, (size_t)nth, sizeof(ppd__flow_ws));
    tw->g = nth > 1 ? (float *)ppd_calloc(&f->allocator, (size_t)(nth - 1) * f->n_params, sizeof(float)) : NULL;
    tw->wt = (float *)ppd_calloc(&f->allocator, (size_t)nth * B, sizeof(float));
    tw->lp = (float *)ppd_calloc(&f->allocator, (size_t)nth * B, sizeof(float));
    if (!tw->w || (nth > 1 && !tw->g) || !tw->wt || !tw->lp) { ppd__flow_tws_free(f, tw); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: training workspace"); }
    for (i = 0; i < nth; i++)
        if (ppd__flow_ws_alloc(f, B, &tw->w[i], err) != PPD_OK) { ppd__flow_tws_free(f, tw); return PPD_ERR_OUT_OF_MEMORY; }
    return PPD_OK;
}

/* d loss / d ctx of rows [0,nb) from w->dc: undo the context z-score. */
static void ppd__flow_dctx_store(const ppd_flow *f, const ppd__flow_ws *w, int nb, float *dctx) {
    int C = f->c, i, j;
    for (j = 0; j < C; j++) {
        float is = 1.0f / f->ctx_std[j];
        for (i = 0; i < nb; i++) dctx[(size_t)i * C + j] = w->dc[(size_t)j * w->B + i] * is;
    }
}

/* rows split in nth contiguous chunks of ceil(n/nth); n <= nth * B. Returns sum of log q. */
static double ppd__flow_step_grad(const ppd_flow *f, ppd__flow_tws *tw, int n, const float *theta, const float *ctx,
                                  float *grad, int need_grad) {
    int nth = tw->nth, per = (n + nth - 1) / nth, ti, team = ppd__team_size(&tw->team, nth);
    double tot = 0.0, t0 = ppd__team_clock();
    size_t P = f->n_params, q;
    if (need_grad) memset(grad, 0, sizeof(float) * P);
    /* Each chunk has its own workspace and gradient block, so the bits do
       not depend on which thread ran it: the team (1 or nth, whichever runs
       faster here, see ppd__team_size) and a dynamic schedule let a busy
       core hold nothing up. */
    PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1))
    for (ti = 0; ti < nth; ti++) {
        int r0 = ti * per, nb = PPD__MIN(per, n - r0), b;
        ppd__flow_ws *w = &tw->w[ti];
        float *wt = tw->wt + (size_t)ti * tw->B, *lp = tw->lp + (size_t)ti * tw->B;
        float *g = ti == 0 ? grad : tw->g + (size_t)(ti - 1) * P;
        if (nb <= 0) { for (b = 0; b < tw->B; b++) lp[b] = 0.0f; continue; }
        if (need_grad && ti > 0) memset(g, 0, sizeof(float) * P);
        /* workspace width B >= nb; unused columns get zero weight */
        ppd__flow_load(f, w, nb, theta + (size_t)r0 * f->d, f->c > 0 ? ctx + (size_t)r0 * f->c : NULL, f->c);
        ppd__flow_fwd(f, w, 0);
        for (b = 0; b < tw->B; b++) { wt[b] = b < nb ? 1.0f / (float)n : 0.0f; lp[b] = 0.0f; }
        ppd__flow_lp(f, w, nb, lp);
        w->dc = tw->dctx && f->c > 0 ? w->dcm : NULL;
        if (w->dc) memset(w->dc, 0, sizeof(float) * (size_t)f->c * tw->B);
        if (need_grad) ppd__flow_bwd(f, w, wt, g, 0);
        if (w->dc) ppd__flow_dctx_store(f, w, nb, tw->dctx + (size_t)r0 * f->c);
        w->dc = NULL;
    }
    ppd__team_record(&tw->team, team, ppd__team_clock() - t0, (double)n);
    for (ti = 0; ti < nth; ti++) {
        int b;
        for (b = 0; b < tw->B; b++) tot += (double)tw->lp[(size_t)ti * tw->B + b];
        if (need_grad && ti > 0) {
            const float *g = tw->g + (size_t)(ti - 1) * P;
            for (q = 0; q < P; q++) grad[q] += g[q];
        }
    }
    return tot;
}

PPD_API ppd_status ppd_flow_loss_grad(ppd_flow *f, int n, const float *theta, const float *ctx,
                                      float *loss, int n_threads, ppd_err *err) {
    ppd__flow_tws tw;
    int nth = n_threads < 1 ? 1 : n_threads, per;
    double tot;
    PPD__TRY(ppd__flow_check(f, n, theta, ctx, err, "flow_loss_grad"));
    if (n < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_loss_grad: n = %d, want >= 1", n);
    if (nth > n) nth = n;
    per = (n + nth - 1) / nth;
    PPD__TRY(ppd__flow_tws_alloc(f, nth, per, &tw, err));
    tot = ppd__flow_step_grad(f, &tw, n, theta, ctx, f->grads, 1);
    ppd__flow_tws_free(f, &tw);
    if (loss) *loss = (float)(-tot / n);
    return PPD_OK;
}

PPD_API ppd_status ppd_flow_loss_grad_ctx(ppd_flow *f, int n, const float *theta, const float *ctx,
                                          float *loss, float *dctx, int n_threads, ppd_err *err) {
    ppd__flow_tws tw;
    int nth = n_threads < 1 ? 1 : n_threads, per;
    double tot;
    PPD__TRY(ppd__flow_check(f, n, theta, ctx, err, "flow_loss_grad_ctx"));
    if (n < 1 || !dctx || f->c < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_loss_grad_ctx: n = %d (want >= 1), dctx NULL or a context-free flow", n);
    if (nth > n) nth = n;
    per = (n + nth - 1) / nth;
    PPD__TRY(ppd__flow_tws_alloc(f, nth, per, &tw, err));
    tw.dctx = dctx;
    tot = ppd__flow_step_grad(f, &tw, n, theta, ctx, f->grads, 1);
    ppd__flow_tws_free(f, &tw);
    if (loss) *loss = (float)(-tot / n);
    return PPD_OK;
}

/* ---- serialisation ---- */

PPD_API ppd_status ppd_flow_serialize(const ppd_flow *f, ppd_buf *b) {
    int32_t hdr[8];
    int i;
    if (!f || !b) return PPD_ERR_INVALID_ARG;
    hdr[0] = f->d; hdr[1] = f->c; hdr[2] = f->nt; hdr[3] = f->h; hdr[4] = f->nl; hdr[5] = f->paper_exact;
    hdr[6] = 0; hdr[7] = 0;
    ppd_buf_put(b, "FLOW", 4);
    ppd_buf_put_u32(b, PPD__FLOW_VERSION);
    for (i = 0; i < 8; i++) ppd_buf_put_i32(b, hdr[i]);
    for (i = 0; i < f->d; i++) {   /* v2: prior transform */
        ppd_buf_put_i32(b, f->pk[i]); ppd_buf_put_f64(b, f->plo[i]); ppd_buf_put_f64(b, f->phi[i]);
    }
    ppd_buf_put_f32s(b, f->theta_mean, (size_t)f->d);
    ppd_buf_put_f32s(b, f->theta_std, (size_t)f->d);
    ppd_buf_put_f32s(b, f->ctx_mean, (size_t)f->c);
    ppd_buf_put_f32s(b, f->ctx_std, (size_t)f->c);
    for (i = 0; i < f->nt * f->d; i++) ppd_buf_put_i32(b, f->perm[i]);
    ppd_buf_put_u64(b, (uint64_t)f->n_params);
    return ppd_buf_put_f32s(b, f->params, f->n_params);
}

PPD_API ppd_status ppd_flow_deserialize(ppd_flow *f, ppd_rd *r, const ppd_allocator *a, ppd_err *err) {
    char tag[4];
    uint32_t ver;
    int32_t hdr[8];
    uint64_t np;
    int i;
    ppd_flow_desc d;
    ppd_status s;
    if (!f || !r) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_deserialize: NULL argument");
    memset(f, 0, sizeof *f);
    PPD__TRY(ppd_rd_get(r, tag, 4, "flow tag"));
    if (memcmp(tag, "FLOW", 4)) return ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: tag is not FLOW");
    PPD__TRY(ppd_rd_u32(r, &ver, "flow version"));
    if (ver > PPD__FLOW_VERSION) return ppd_err_set(err, PPD_ERR_VERSION, "flow_deserialize: version %u, this build reads <= %u", ver, PPD__FLOW_VERSION);
    for (i = 0; i < 8; i++) PPD__TRY(ppd_rd_i32(r, &hdr[i], "flow header"));
    memset(&d, 0, sizeof d);
    d.d = hdr[0]; d.c = hdr[1]; d.n_transforms = hdr[2]; d.n_hidden = hdr[3];
    d.n_layers = hdr[4] == 0 ? -1 : hdr[4]; d.paper_exact = hdr[5];
    if (a) d.allocator = *a;
    if (d.n_transforms < 1 || d.n_hidden < 1) return ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: bad header");
    if ((s = ppd__flow_check_desc(&d, err)) != PPD_OK) return PPD_ERR_FORMAT;
    {   /* The sizes come from the file: check that the z-scores, permutations
           and weights they imply are really there before allocating, or a few
           corrupt bytes could ask for gigabytes (found by the model fuzzer). */
        double H = d.n_hidden, D = d.d, C = d.c, nl = hdr[4] > 0 ? hdr[4] : 0, nt = d.n_transforms;
        double need = 4.0 * (2.0 * D + 2.0 * C + nt * D
                             + nt * (H * C + 2.0 * H + H * D + nl * H * H + nl * H + 2.0 * D * H + 2.0 * D));
        if (ver >= 2u) need += 20.0 * D;
        if (need > (double)(r->len - r->pos))
            return ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: the header implies %.0f bytes of weights, only %lu remain",
                               need, (unsigned long)(r->len - r->pos));
    }
    if (ver >= 2u) {
        /* prior transform; version-1 files have none (identity, as they were trained) */
        int *pk = (int *)ppd_calloc(&d.allocator, (size_t)d.d, sizeof(int));
        double *lo = (double *)ppd_calloc(&d.allocator, (size_t)d.d, sizeof(double));
        double *hi = (double *)ppd_calloc(&d.allocator, (size_t)d.d, sizeof(double));
        s = pk && lo && hi ? PPD_OK : ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow_deserialize: prior");
        for (i = 0; s == PPD_OK && i < d.d; i++) {
            int32_t k = 0;
            s = ppd_rd_i32(r, &k, "prior kind");
            if (s == PPD_OK) s = ppd_rd_f64(r, &lo[i], "prior lo");
            if (s == PPD_OK) s = ppd_rd_f64(r, &hi[i], "prior hi");
            pk[i] = k;
        }
        d.prior_kind = pk; d.prior_lo = lo; d.prior_hi = hi;
        if (s == PPD_OK && (s = ppd_flow_create(f, &d, err)) != PPD_OK)
            s = ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: bad prior transform (%s)", err ? err->msg : "");
        ppd_free(&d.allocator, pk); ppd_free(&d.allocator, lo); ppd_free(&d.allocator, hi);
        if (s != PPD_OK) return s;
    } else PPD__TRY(ppd_flow_create(f, &d, err));
    s = ppd_rd_f32s(r, f->theta_mean, (size_t)f->d, "theta mean");
    if (s == PPD_OK) s = ppd_rd_f32s(r, f->theta_std, (size_t)f->d, "theta std");
    if (s == PPD_OK) s = ppd_rd_f32s(r, f->ctx_mean, (size_t)f->c, "context mean");
    if (s == PPD_OK) s = ppd_rd_f32s(r, f->ctx_std, (size_t)f->c, "context std");
    for (i = 0; s == PPD_OK && i < f->nt * f->d; i++) {
        int32_t v;
        s = ppd_rd_i32(r, &v, "permutation");
        if (s == PPD_OK && (v < 0 || v >= f->d)) s = ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: permutation entry %d = %d out of range", i, (int)v);
        if (s == PPD_OK) f->perm[i] = v;
    }
    if (s == PPD_OK) s = ppd_rd_u64(r, &np, "parameter count");
    if (s == PPD_OK && np != (uint64_t)f->n_params)
        s = ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: %lu parameters, config implies %lu", (unsigned long)np, (unsigned long)f->n_params);
    if (s == PPD_OK) s = ppd_rd_f32s(r, f->params, f->n_params, "flow weights");
    for (i = 0; s == PPD_OK && i < f->d; i++)
        if (!(f->theta_std[i] > 0.0f)) s = ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: theta std[%d] not positive", i);
    for (i = 0; s == PPD_OK && i < f->c; i++)
        if (!(f->ctx_std[i] > 0.0f)) s = ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: context std[%d] not positive", i);
    if (s != PPD_OK) {
        if (err && err->status == PPD_OK) ppd_err_set(err, s, "flow_deserialize: truncated");
        ppd_flow_destroy(f);
    }
    return s;
}

/* ---- training ---- */

static void ppd__flow_train_defaults(ppd_flow_train_desc *d) {
    if (d->lr == 0.0f) d->lr = 5e-4f;
    if (d->batch <= 0) d->batch = 128;
    if (d->val_frac == 0.0f) d->val_frac = 0.1f;
    if (d->patience <= 0) d->patience = 20;
    if (d->max_epochs <= 0) d->max_epochs = 100000;
    if (d->clip == 0.0f) d->clip = 5.0f;
    if (d->n_threads <= 0) d->n_threads = 1;
}

PPD_API void ppd_flow_trainer_destroy(ppd_flow_trainer *tr) {
    ppd_allocator a;
    if (!tr || !tr->flow) { if (tr) memset(tr, 0, sizeof *tr); return; }
    a = tr->flow->allocator;
    if (tr->ws) { ppd__flow_tws_free(tr->flow, (ppd__flow_tws *)tr->ws); ppd_free(&a, tr->ws); }
    ppd_free(&a, tr->idx); ppd_free(&a, tr->m); ppd_free(&a, tr->v); ppd_free(&a, tr->best);
    ppd_free(&a, tr->bth); ppd_free(&a, tr->bcx); ppd_free(&a, tr->vth); ppd_free(&a, tr->vcx);
    memset(tr, 0, sizeof *tr);
}

static void ppd__flow_gather(const ppd_flow_trainer *tr, const int *rows, int n, float *th, float *cx) {
    int i, D = tr->flow->d, C = tr->flow->c;
    for (i = 0; i < n; i++) {
        memcpy(th + (size_t)i * D, tr->theta + (size_t)rows[i] * D, sizeof(float) * (size_t)D);
        if (C > 0) memcpy(cx + (size_t)i * C, tr->ctx + (size_t)rows[i] * C, sizeof(float) * (size_t)C);
    }
}

PPD_API ppd_status ppd_flow_trainer_create(ppd_flow_trainer *tr, ppd_flow *f, const ppd_flow_train_desc *desc,
                                         int n, const float *theta, const float *ctx, ppd_err *err) {
    ppd_flow_train_desc d;
    const ppd_allocator *a;
    int i, bsz, nth, per;
    ppd_status s;
    if (!tr) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_trainer_create: tr is NULL");
    memset(tr, 0, sizeof *tr);
    PPD__TRY(ppd__flow_check(f, n, theta, ctx, err, "flow_trainer_create"));
    if (n < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_trainer_create: n = %d rows, need >= 2", n);
    for (i = 0; f->has_tf && i < n; i++)
        if (ppd__flow_row_finite(theta + (size_t)i * f->d, f->d) && !ppd_flow_in_support(f, theta + (size_t)i * f->d))
            return ppd__flow_support_err(f, theta + (size_t)i * f->d, i, err, "flow_trainer_create");
    memset(&d, 0, sizeof d);
    if (desc) d = *desc;
    ppd__flow_train_defaults(&d);
    if (!(d.lr > 0.0f) || !(d.val_frac >= 0.0f && d.val_frac < 1.0f))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_trainer_create: lr = %g (want > 0), val_frac = %g (want [0,1))", (double)d.lr, (double)d.val_frac);
    for (i = 0; i < n; i++)
        if (!ppd__flow_row_finite(theta + (size_t)i * f->d, f->d) || (f->c > 0 && !ppd__flow_row_finite(ctx + (size_t)i * f->c, f->c)))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "flow_trainer_create: row %d has a non-finite value (drop such rows first)", i);
    a = &f->allocator;
    tr->d = d; tr->flow = f; tr->theta = theta; tr->ctx = ctx; tr->n = n;
    tr->n_val = (int)((double)n * (double)d.val_frac);
    if (tr->n_val >= n) tr->n_val = n - 1;
    tr->n_train = n - tr->n_val;
    bsz = d.batch < tr->n_train ? d.batch : tr->n_train;
    tr->d.batch = bsz;
    nth = d.n_threads > bsz ? bsz : d.n_threads;
    tr->d.n_threads = nth;
    per = (bsz + nth - 1) / nth;
    tr->idx = (int *)ppd_malloc(a, sizeof(int) * (size_t)n);
    tr->m = (float *)ppd_calloc(a, f->n_params, sizeof(float));
    tr->v = (float *)ppd_calloc(a, f->n_params, sizeof(float));
    tr->best = (float *)ppd_malloc(a, sizeof(float) * f->n_params);
    tr->bth = (float *)ppd_malloc(a, sizeof(float) * (size_t)bsz * f->d);
    tr->bcx = (float *)ppd_malloc(a, sizeof(float) * (size_t)bsz * (f->c > 0 ? f->c : 1));
    tr->vth = (float *)ppd_malloc(a, sizeof(float) * (size_t)(tr->n_val > 0 ? tr->n_val : 1) * f->d);
    tr->vcx = (float *)ppd_malloc(a, sizeof(float) * (size_t)(tr->n_val > 0 ? tr->n_val : 1) * (f->c > 0 ? f->c : 1));
    tr->ws = ppd_calloc(a, 1, sizeof(ppd__flow_tws));
    if (!tr->idx || !tr->m || !tr->v || !tr->best || !tr->bth || !tr->bcx || !tr->vth || !tr->vcx || !tr->ws) {
        ppd_flow_trainer_destroy(tr);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow_trainer_create: buffers for %d rows", n);
    }
    if ((s = ppd__flow_tws_alloc(f, nth, per, (ppd__flow_tws *)tr->ws, err)) != PPD_OK) {
        ppd_free(a, tr->ws); tr->ws = NULL; ppd_flow_trainer_destroy(tr); return s;
    }
    {   /* torch's Adam (betas 0.9 / 0.999, eps 1e-8), lr per epoch */
        ppd_adam_desc ad;
        memset(&ad, 0, sizeof ad);
        ad.lr = d.lr;
        if ((s = ppd_adam_init(&tr->adam, &ad, f->n_params, tr->m, tr->v)) != PPD_OK) {
            s = ppd_err_set(err, s, "flow_trainer_create: %s", tr->adam.err.msg);
            ppd_flow_trainer_destroy(tr);
            return s;
        }
    }
    ppd_rng_seed(&tr->rng, d.seed, 0x5452u /* "TR" */);
    for (i = 0; i < n; i++) tr->idx[i] = i;
    ppd_rng_shuffle(&tr->rng, tr->idx, (size_t)n);   /* split: sbi's permutation rule */
    ppd__flow_gather(tr, tr->idx + tr->n_train, tr->n_val, tr->vth, tr->vcx);
    if (!d.keep_zscore) {
        /* statistics from the training split only */
        float *th = (float *)ppd_malloc(a, sizeof(float) * (size_t)tr->n_train * f->d);
        float *cx = (float *)ppd_malloc(a, sizeof(float) * (size_t)tr->n_train * (f->c > 0 ? f->c : 1));
        if (!th || !cx) { ppd_free(a, th); ppd_free(a, cx); ppd_flow_trainer_destroy(tr); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow_trainer_create: z-score"); }
        ppd__flow_gather(tr, tr->idx, tr->n_train, th, cx);
        s = tr->n_train >= 2 ? ppd_flow_set_zscore(f, tr->n_train, th, f->c > 0 ? cx : NULL, err) : PPD_OK;
        ppd_free(a, th); ppd_free(a, cx);
        if (s != PPD_OK) { ppd_flow_trainer_destroy(tr); return s; }
    }
    memcpy(tr->best, f->params, sizeof(float) * f->n_params);
    tr->best_val = -HUGE_VAL;
    tr->best_epoch = -1;
    return PPD_OK;
}

/* sum of squares in 8 fixed double lanes (vectorisable, order fixed) */
PPD__FLOW_HOT static double ppd__flow_sumsq(const float *PPD_RESTRICT g, size_t P) {
    double acc[8] = { 0, 0, 0, 0, 0, 0, 0, 0 }, s = 0.0;
    size_t i, j;
    for (i = 0; i + 8 <= P; i += 8)
        for (j = 0; j < 8; j++) acc[j] += (double)g[i + j] * (double)g[i + j];
    for (j = 0; i < P; i++, j++) acc[j] += (double)g[i] * (double)g[i];
    for (j = 0; j < 8; j++) s += acc[j];
    return s;
}

static double ppd__flow_val(ppd_flow_trainer *tr, ppd_err *err, ppd_status *st) {
    ppd_flow *f = tr->flow;
    float *lp;
    double s = 0.0;
    int i;
    *st = PPD_OK;
    if (tr->n_val == 0) return tr->last_train;
    lp = (float *)ppd_malloc(&f->allocator, sizeof(float) * (size_t)tr->n_val);
    if (!lp) { *st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: validation buffer"); return 0.0; }
    *st = ppd_flow_log_prob(f, tr->n_val, tr->vth, f->c > 0 ? tr->vcx : NULL, lp, tr->d.n_threads, err);
    for (i = 0; i < tr->n_val; i++) s += (double)lp[i];
    ppd_free(&f->allocator, lp);
    return s / tr->n_val;
}

PPD_API ppd_status ppd_flow_trainer_epoch(ppd_flow_trainer *tr, ppd_err *err) {
    ppd_flow *f;
    int steps, st, bsz;
    float lr;
    double tot = 0.0, val;
    ppd_status s;
    if (!tr || !tr->flow || !tr->ws) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_trainer_epoch: trainer not initialised");
    if (tr->done) return PPD_OK;
    f = tr->flow;
    bsz = tr->d.batch;
    ppd_rng_shuffle(&tr->rng, tr->idx, (size_t)tr->n_train);
    steps = tr->n_train / bsz;
    lr = tr->d.lr;
    if (tr->d.lr_cosine)
        lr = (float)((double)tr->d.lr * (0.01 + 0.99 * 0.5 * (1.0 + cos(PPD__PI * (double)tr->epoch / (double)tr->d.max_epochs))));
    for (st = 0; st < steps; st++) {
        double sum;
        float norm = 0.0f;
        size_t q;
        double nn = 0.0;
        ppd__flow_gather(tr, tr->idx + (size_t)st * bsz, bsz, tr->bth, tr->bcx);
        sum = ppd__flow_step_grad(f, (ppd__flow_tws *)tr->ws, bsz, tr->bth, f->c > 0 ? tr->bcx : NULL, f->grads, 1);
        if (!isfinite(sum))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "flow training: non-finite loss at epoch %d step %d (lr %g)", tr->epoch + 1, st + 1, (double)tr->d.lr);
        nn = ppd__flow_sumsq(f->grads, f->n_params);
        norm = (float)sqrt(nn);
        if (!isfinite(norm))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "flow training: non-finite gradient at epoch %d step %d", tr->epoch + 1, st + 1);
        if (tr->d.clip > 0.0f) {
            float c = tr->d.clip / (norm + 1e-6f);
            if (c < 1.0f) for (q = 0; q < f->n_params; q++) f->grads[q] *= c;
        }
        if ((s = ppd_adam_step(&tr->adam, f->params, f->grads, lr, tr->adam.d.beta1)) != PPD_OK)
            return ppd_err_set(err, s, "flow training: epoch %d step %d: %s", tr->epoch + 1, st + 1, tr->adam.err.msg);
        tot += sum;
    }
    tr->last_train = tot / ((double)steps * bsz);
    val = ppd__flow_val(tr, err, &s);
    if (s != PPD_OK) return s;
    if (!isfinite(val))
        return ppd_err_set(err, PPD_ERR_NOT_FINITE, "flow training: non-finite validation log-prob after epoch %d", tr->epoch + 1);
    tr->last_val = val;
    tr->epoch++;
    if (val > tr->best_val) {
        tr->best_val = val; tr->best_epoch = tr->epoch; tr->bad_epochs = 0;
        memcpy(tr->best, f->params, sizeof(float) * f->n_params);
    } else tr->bad_epochs++;
    if (tr->bad_epochs >= tr->d.patience || tr->epoch >= tr->d.max_epochs) tr->done = 1;
    /* total = the epoch at which early stopping ends training unless val
       improves (not max_epochs, 1e5 by default): an ETA that means something */
    ppd_log_progress(&tr->d.logger, "flow", tr->epoch,
                     tr->done ? tr->epoch : PPD__MIN(tr->d.max_epochs, tr->epoch + tr->d.patience - tr->bad_epochs),
                     "train %.4f val %.4f best %.4f (epoch %d; stops by the total unless val improves)",
                     tr->last_train, val, tr->best_val, tr->best_epoch);
    if (tr->d.on_epoch && tr->d.on_epoch(tr->d.user, tr)) tr->stopped = 1;
    return PPD_OK;
}

PPD_API ppd_status ppd_flow_trainer_run(ppd_flow_trainer *tr, ppd_err *err) {
    if (!tr || !tr->flow) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_trainer_run: trainer not initialised");
    while (!tr->done && !tr->stopped) PPD__TRY(ppd_flow_trainer_epoch(tr, err));
    return PPD_OK;
}

PPD_API void ppd_flow_trainer_restore_best(ppd_flow_trainer *tr) {
    if (tr && tr->flow && tr->best && tr->best_epoch >= 0)
        memcpy(tr->flow->params, tr->best, sizeof(float) * tr->flow->n_params);
}

PPD_API ppd_status ppd_flow_trainer_save(const ppd_flow_trainer *tr, ppd_buf *b) {
    const ppd_flow *f;
    int i;
    if (!tr || !tr->flow || !b) return PPD_ERR_INVALID_ARG;
    f = tr->flow;
    ppd_buf_put(b, "FTRN", 4);
    ppd_buf_put_u32(b, 1u);
    ppd_buf_put_i32(b, tr->n); ppd_buf_put_i32(b, tr->n_train);
    ppd_buf_put_u64(b, (uint64_t)f->n_params);
    ppd_flow_serialize(f, b);
    ppd_buf_put_f32s(b, tr->m, f->n_params);
    ppd_buf_put_f32s(b, tr->v, f->n_params);
    ppd_buf_put_f32s(b, tr->best, f->n_params);
    ppd_buf_put_u64(b, (uint64_t)tr->adam.t);
    ppd_buf_put_f64(b, tr->best_val);
    ppd_buf_put_i32(b, tr->best_epoch); ppd_buf_put_i32(b, tr->epoch);
    ppd_buf_put_i32(b, tr->bad_epochs); ppd_buf_put_i32(b, tr->done);
    ppd_buf_put_f64(b, tr->last_train); ppd_buf_put_f64(b, tr->last_val);
    for (i = 0; i < 4; i++) ppd_buf_put_u64(b, tr->rng.s[i]);
    ppd_buf_put_f64(b, tr->rng.spare); ppd_buf_put_i32(b, tr->rng.has_spare);
    for (i = 0; i < tr->n; i++) ppd_buf_put_i32(b, tr->idx[i]);
    return ppd_buf_put_u32(b, 0x454e4421u);
}

PPD_API ppd_status ppd_flow_trainer_load(ppd_flow_trainer *tr, ppd_rd *r, ppd_err *err) {
    char tag[4];
    uint32_t ver, endm;
    int32_t n, ntr, iv;
    uint64_t np, u;
    ppd_flow tmp;
    int i;
    ppd_flow *f;
    if (!tr || !tr->flow || !r) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_trainer_load: trainer not initialised");
    f = tr->flow;
    PPD__TRY(ppd_rd_get(r, tag, 4, "trainer tag"));
    if (memcmp(tag, "FTRN", 4)) return ppd_err_set(err, PPD_ERR_FORMAT, "flow_trainer_load: not a flow trainer state");
    PPD__TRY(ppd_rd_u32(r, &ver, "trainer version"));
    if (ver > 1u) return ppd_err_set(err, PPD_ERR_VERSION, "flow_trainer_load: version %u > 1", ver);
    PPD__TRY(ppd_rd_i32(r, &n, "n")); PPD__TRY(ppd_rd_i32(r, &ntr, "n_train"));
    PPD__TRY(ppd_rd_u64(r, &np, "n_params"));
    if (n != tr->n || ntr != tr->n_train || np != (uint64_t)f->n_params)
        return ppd_err_set(err, PPD_ERR_SHAPE, "flow_trainer_load: state for n = %d / n_train = %d / %lu params, trainer has %d / %d / %lu",
                           (int)n, (int)ntr, (unsigned long)np, tr->n, tr->n_train, (unsigned long)f->n_params);
    PPD__TRY(ppd_flow_deserialize(&tmp, r, &f->allocator, err));
    if (tmp.n_params != f->n_params || tmp.d != f->d || tmp.c != f->c) {
        ppd_flow_destroy(&tmp);
        return ppd_err_set(err, PPD_ERR_SHAPE, "flow_trainer_load: saved flow has a different configuration");
    }
    memcpy(f->params, tmp.params, sizeof(float) * f->n_params);
    memcpy(f->theta_mean, tmp.theta_mean, sizeof(float) * (size_t)f->d);
    memcpy(f->theta_std, tmp.theta_std, sizeof(float) * (size_t)f->d);
    memcpy(f->ctx_mean, tmp.ctx_mean, sizeof(float) * (size_t)f->c);
    memcpy(f->ctx_std, tmp.ctx_std, sizeof(float) * (size_t)f->c);
    memcpy(f->perm, tmp.perm, sizeof(int) * (size_t)f->nt * f->d);
    ppd_flow_destroy(&tmp);
    PPD__TRY(ppd_rd_f32s(r, tr->m, f->n_params, "adam m"));
    PPD__TRY(ppd_rd_f32s(r, tr->v, f->n_params, "adam v"));
    PPD__TRY(ppd_rd_f32s(r, tr->best, f->n_params, "best weights"));
    PPD__TRY(ppd_rd_u64(r, &u, "adam t")); tr->adam.t = (long)u;
    PPD__TRY(ppd_rd_f64(r, &tr->best_val, "best val"));
    PPD__TRY(ppd_rd_i32(r, &iv, "best epoch")); tr->best_epoch = iv;
    PPD__TRY(ppd_rd_i32(r, &iv, "epoch")); tr->epoch = iv;
    PPD__TRY(ppd_rd_i32(r, &iv, "bad epochs")); tr->bad_epochs = iv;
    PPD__TRY(ppd_rd_i32(r, &iv, "done")); tr->done = iv;
    PPD__TRY(ppd_rd_f64(r, &tr->last_train, "last train"));
    PPD__TRY(ppd_rd_f64(r, &tr->last_val, "last val"));
    for (i = 0; i < 4; i++) PPD__TRY(ppd_rd_u64(r, &tr->rng.s[i], "rng"));
    PPD__TRY(ppd_rd_f64(r, &tr->rng.spare, "rng spare"));
    PPD__TRY(ppd_rd_i32(r, &iv, "rng has_spare")); tr->rng.has_spare = iv;
    for (i = 0; i < tr->n; i++) {
        PPD__TRY(ppd_rd_i32(r, &iv, "row index"));
        if (iv < 0 || iv >= tr->n) return ppd_err_set(err, PPD_ERR_FORMAT, "flow_trainer_load: row index %d out of range", (int)iv);
        tr->idx[i] = iv;
    }
    PPD__TRY(ppd_rd_u32(r, &endm, "end marker"));
    if (endm != 0x454e4421u) return ppd_err_set(err, PPD_ERR_FORMAT, "flow_trainer_load: bad end marker");
    ppd__flow_gather(tr, tr->idx + tr->n_train, tr->n_val, tr->vth, tr->vcx);
    return PPD_OK;
}

PPD_API ppd_status ppd_flow_fit(ppd_flow *f, const ppd_flow_train_desc *desc, int n, const float *theta,
                                const float *ctx, ppd_flow_trainer *state_out, ppd_err *err) {
    ppd_flow_trainer tr;
    ppd_status s;
    PPD__TRY(ppd_flow_trainer_create(&tr, f, desc, n, theta, ctx, err));
    s = ppd_flow_trainer_run(&tr, err);
    ppd_flow_trainer_restore_best(&tr);
    if (s != PPD_OK) { ppd_flow_trainer_destroy(&tr); return s; }
    if (state_out) *state_out = tr; else ppd_flow_trainer_destroy(&tr);
    return PPD_OK;
}

/* =========================================================================
   >>emb (implementation)
   ========================================================================= */
#define PPD__EMB_VERSION 1u
#define PPD__EMB_CHUNK 256      /* rows per tape pass in inference */
#define PPD__EMB_MAXW 4096

static ppd_status ppd__emb_check_desc(const ppd_emb_desc *d, ppd_err *err) {
    int l;
    if (d->kind != PPD_EMB_MLP && d->kind != PPD_EMB_CNN)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb: kind %d (want PPD_EMB_MLP or PPD_EMB_CNN)", d->kind);
    if (d->n_in < 1 || d->n_out < 1 || d->n_out > PPD__EMB_MAXW)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb: n_in = %d (want >= 1), n_out = %d (want 1..%d)", d->n_in, d->n_out, PPD__EMB_MAXW);
    if (d->n_layers < 1 || d->n_layers > PPD_EMB_MAX_LAYERS)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb: %d layers (want 1..%d)", d->n_layers, PPD_EMB_MAX_LAYERS);
    for (l = 0; l < d->n_layers; l++)
        if (d->width[l] < 1 || d->width[l] > PPD__EMB_MAXW)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb: layer %d has width %d (want 1..%d)", l + 1, d->width[l], PPD__EMB_MAXW);
    if (d->kernel < 0 || d->kernel > 255) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb: kernel %d (want 1..255, 0 -> 5)", d->kernel);
    return PPD_OK;
}

PPD_API ppd_status ppd_emb_parse(const char *spec, ppd_emb_desc *desc, ppd_err *err) {
    const char *p;
    char *e;
    long v;
    if (!desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_parse: desc is NULL");
    memset(desc, 0, sizeof *desc);
    if (!spec) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_parse: spec is NULL");
    if (!strncmp(spec, "mlp:", 4)) desc->kind = PPD_EMB_MLP;
    else if (!strncmp(spec, "cnn:", 4)) desc->kind = PPD_EMB_CNN;
    else return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': want mlp:W1,W2,... or cnn:C1,C2,... (optionally :OUT)", spec);
    p = spec + 4;
    for (;;) {
        if (desc->n_layers == PPD_EMB_MAX_LAYERS)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': more than %d layers", spec, PPD_EMB_MAX_LAYERS);
        if (*p < '0' || *p > '9') return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': a layer width must be a positive integer", spec);
        v = strtol(p, &e, 10);
        if (v < 1 || v > PPD__EMB_MAXW) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': width %ld out of 1..%d", spec, v, PPD__EMB_MAXW);
        desc->width[desc->n_layers++] = (int)v;
        p = e;
        if (*p != ',') break;
        p++;
    }
    if (*p == ':') {
        p++;
        if (*p < '0' || *p > '9') return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': the output size after ':' must be a positive integer", spec);
        v = strtol(p, &e, 10);
        if (v < 1 || v > PPD__EMB_MAXW) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': output size %ld out of 1..%d", spec, v, PPD__EMB_MAXW);
        desc->n_out = (int)v;
        p = e;
    }
    if (*p) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': unexpected '%s'", spec, p);
    return PPD_OK;
}

/* CNN lengths after each conv block; 0 if a block would get < 2 bins to pool. */
static int ppd__emb_lengths(ppd_emb *e) {
    int l, k = e->d.kernel;
    e->len[0] = e->d.n_in;
    for (l = 0; l < e->d.n_layers; l++) {
        int lc = e->len[l] + 2 * (k / 2) - k + 1;
        if (lc < 2) return 0;
        e->len[l + 1] = (lc - 2) / 2 + 1;
    }
    return 1;
}

/* floats of layer l's weight and bias (l = n_layers: the output layer) */
static void ppd__emb_layer_size(const ppd_emb *e, int l, size_t *nw, size_t *nb) {
    const ppd_emb_desc *d = &e->d;
    int last = d->n_layers - 1;
    if (l == d->n_layers) {
        size_t in = d->kind == PPD_EMB_MLP ? (size_t)d->width[last] : (size_t)d->width[last] * (size_t)e->len[d->n_layers];
        *nw = (size_t)d->n_out * in; *nb = (size_t)d->n_out;
    } else if (d->kind == PPD_EMB_MLP) {
        *nw = (size_t)d->width[l] * (size_t)(l == 0 ? d->n_in : d->width[l - 1]); *nb = (size_t)d->width[l];
    } else {
        *nw = (size_t)d->width[l] * (size_t)(l == 0 ? 1 : d->width[l - 1]) * (size_t)d->kernel; *nb = (size_t)d->width[l];
    }
}

PPD_API void ppd_emb_destroy(ppd_emb *e) {
    ppd_allocator a;
    if (!e) return;
    a = e->d.allocator;
    ppd_free(&a, e->params); ppd_free(&a, e->grads); ppd_free(&a, e->x_mean); ppd_free(&a, e->x_std);
    memset(e, 0, sizeof *e);
}

PPD_API ppd_status ppd_emb_create(ppd_emb *e, const ppd_emb_desc *desc, ppd_rng *rng, ppd_err *err) {
    int l, j;
    size_t off = 0, nw, nb, q;
    if (!e || !desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_create: NULL argument");
    memset(e, 0, sizeof *e);
    e->d = *desc;
    if (e->d.kernel == 0) e->d.kernel = 5;
    PPD__TRY(ppd__emb_check_desc(&e->d, err));
    if (e->d.kind == PPD_EMB_CNN && !ppd__emb_lengths(e))
        return ppd_err_set(err, PPD_ERR_SHAPE, "emb: x of %d bins is too short for %d conv+pool blocks (kernel %d)", e->d.n_in, e->d.n_layers, e->d.kernel);
    for (l = 0; l <= e->d.n_layers; l++) { ppd__emb_layer_size(e, l, &nw, &nb); e->n_params += nw + nb; }
    e->params = (float *)ppd_calloc(&e->d.allocator, e->n_params, sizeof(float));
    e->grads = (float *)ppd_calloc(&e->d.allocator, e->n_params, sizeof(float));
    e->x_mean = (float *)ppd_calloc(&e->d.allocator, (size_t)e->d.n_in, sizeof(float));
    e->x_std = (float *)ppd_malloc(&e->d.allocator, sizeof(float) * (size_t)e->d.n_in);
    if (!e->params || !e->grads || !e->x_mean || !e->x_std) {
        ppd_emb_destroy(e);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "emb_create: %lu parameters", (unsigned long)e->n_params);
    }
    for (j = 0; j < e->d.n_in; j++) e->x_std[j] = 1.0f;
    for (l = 0; rng && l <= e->d.n_layers; l++) {
        /* torch nn.Linear / nn.Conv1d: U(+-1/sqrt(fan_in)) for weight and bias */
        float bound;
        ppd__emb_layer_size(e, l, &nw, &nb);
        bound = 1.0f / sqrtf((float)(nw / nb));
        for (q = 0; q < nw + nb; q++) e->params[off + q] = (2.0f * ppd_rng_uniform_f(rng) - 1.0f) * bound;
        off += nw + nb;
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_emb_set_zscore(ppd_emb *e, int n, const float *x, ppd_err *err) {
    int L, i, j, cols;
    if (!e || !e->params || !x || n < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_set_zscore: NULL argument or n = %d < 2", n);
    L = e->d.n_in;
    for (i = 0; i < n * L; i++)
        if (!isfinite(x[i])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "emb_set_zscore: x[%d][%d] is not finite", i / L, i % L);
    /* MLP: one (mean, sd) per feature; CNN: one for all bins */
    cols = e->d.kind == PPD_EMB_MLP ? L : 1;
    for (j = 0; j < cols; j++) {
        double mu = 0.0, var = 0.0, sd;
        int k0 = cols == 1 ? 0 : j, k1 = cols == 1 ? L : j + 1, k;
        for (i = 0; i < n; i++) for (k = k0; k < k1; k++) mu += (double)x[(size_t)i * L + k];
        mu /= (double)n * (k1 - k0);
        for (i = 0; i < n; i++) for (k = k0; k < k1; k++) { double d = (double)x[(size_t)i * L + k] - mu; var += d * d; }
        sd = sqrt(var / ((double)n * (k1 - k0) - 1.0));
        if (!(sd > 1e-12 * (fabs(mu) + 1e-30))) sd = 1.0;   /* a constant feature carries nothing */
        for (k = k0; k < k1; k++) { e->x_mean[k] = (float)mu; e->x_std[k] = (float)sd; }
    }
    return PPD_OK;
}

/* a parameter leaf at *off (shape from dims), gradient into e->grads if need */
static ppd_status ppd__emb_leaf(ppd_ad_tape *t, const ppd_emb *e, size_t *off, int need, int ndim, const int *shape,
                                ppd_tensor **out) {
    size_t n = 1;
    int i;
    ppd_status s;
    for (i = 0; i < ndim; i++) n *= (size_t)shape[i];
    s = ppd_ad_leaf(t, e->params + *off, need ? e->grads + *off : NULL, ndim, shape, out);
    *off += n;
    return s;
}

PPD_API ppd_status ppd_emb_forward_tape(const ppd_emb *e, ppd_ad_tape *t, int n, const float *x, int need_grad,
                                        ppd_tensor **out) {
    const ppd_emb_desc *d;
    ppd_tensor *h = NULL, *w = NULL, *b = NULL, *y = NULL;
    float *xs;
    size_t off = 0, i;
    int l, L, j, shp[3];
    if (!t) return PPD_ERR_INVALID_ARG;
    if (t->err.status) return t->err.status;
    if (!e || !e->params || !x || !out || n < 1)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "emb_forward: NULL argument, net not created, or n = %d < 1", n);
    d = &e->d;
    L = d->n_in;
    need_grad = need_grad && !t->no_grad;
    PPD__TRY(ppd_ad_alloc(t, (size_t)n * L, &xs));
    for (i = 0; i < (size_t)n; i++)
        for (j = 0; j < L; j++) xs[i * L + j] = (x[i * L + j] - e->x_mean[j]) / e->x_std[j];
    shp[0] = n; shp[1] = d->kind == PPD_EMB_MLP ? L : 1; shp[2] = L;
    PPD__TRY(ppd_ad_leaf(t, xs, NULL, d->kind == PPD_EMB_MLP ? 2 : 3, shp, &h));
    for (l = 0; l < d->n_layers; l++) {
        int cin = l == 0 ? (d->kind == PPD_EMB_MLP ? L : 1) : d->width[l - 1];
        if (d->kind == PPD_EMB_MLP) {
            shp[0] = d->width[l]; shp[1] = cin;
            ppd__emb_leaf(t, e, &off, need_grad, 2, shp, &w);
            ppd__emb_leaf(t, e, &off, need_grad, 1, shp, &b);
            ppd_ad_linear(t, h, w, b, &y);
            ppd_ad_elu(t, y, 1.0f, &h);
        } else {
            shp[0] = d->width[l]; shp[1] = cin; shp[2] = d->kernel;
            ppd__emb_leaf(t, e, &off, need_grad, 3, shp, &w);
            ppd__emb_leaf(t, e, &off, need_grad, 1, shp, &b);
            ppd_ad_conv1d(t, h, w, b, 1, d->kernel / 2, &y);
            ppd_ad_elu(t, y, 1.0f, &h);
            ppd_ad_maxpool1d(t, h, 2, 2, &y);
            h = y;
        }
        if (t->err.status) return t->err.status;
    }
    if (d->kind == PPD_EMB_CNN) {
        shp[0] = n; shp[1] = d->width[d->n_layers - 1] * e->len[d->n_layers];
        PPD__TRY(ppd_ad_reshape(t, h, 2, shp, &y));
        h = y;
    }
    shp[0] = d->n_out; shp[1] = h->shape[1];
    ppd__emb_leaf(t, e, &off, need_grad, 2, shp, &w);
    ppd__emb_leaf(t, e, &off, need_grad, 1, shp, &b);
    return ppd_ad_linear(t, h, w, b, out);
}

/* arena bytes for a pass over `rows` rows: activations and their gradients,
   op caches, plus slack for tensor headers and alignment */
static size_t ppd__emb_arena_bytes(const ppd_emb *e, int rows) {
    const ppd_emb_desc *d = &e->d;
    size_t per = (size_t)d->n_in * 2 + (size_t)d->n_out * 2, extra = 0;
    int l;
    for (l = 0; l < d->n_layers; l++) {
        if (d->kind == PPD_EMB_MLP) per += (size_t)d->width[l] * 4;
        else {
            size_t lc = (size_t)e->len[l] + 2 * (size_t)(d->kernel / 2) - (size_t)d->kernel + 1;
            size_t cin = l == 0 ? 1 : (size_t)d->width[l - 1];
            per += (size_t)d->width[l] * (lc * 4 + (size_t)e->len[l + 1] * 3);
            extra += cin * (size_t)d->kernel * lc * 2;
        }
    }
    return (per * (size_t)rows + extra) * sizeof(float) * 3 / 2 + ((size_t)1 << 20);
}

static ppd_status ppd__emb_tape(const ppd_emb *e, int rows, int n_threads, ppd_ad_tape *t, ppd_err *err) {
    ppd_ad_desc ad;
    memset(&ad, 0, sizeof ad);
    ad.arena_bytes = ppd__emb_arena_bytes(e, rows);
    ad.max_nodes = 8 * PPD_EMB_MAX_LAYERS + 16;
    ad.n_threads = n_threads > 0 ? n_threads : 1;
    ad.allocator = e->d.allocator;
    if (ppd_ad_tape_create(t, &ad) != PPD_OK) return ppd_err_set(err, t->err.status, "emb: %s", t->err.msg);
    return PPD_OK;
}

/* e(x) for n rows on tape t in no-grad mode, PPD__EMB_CHUNK rows per pass */
static ppd_status ppd__emb_infer(const ppd_emb *e, ppd_ad_tape *t, int n, const float *x, float *out, ppd_err *err) {
    int r0, was = t->no_grad;
    ppd_status s = PPD_OK;
    ppd_ad_set_no_grad(t, 1);
    for (r0 = 0; r0 < n && s == PPD_OK; r0 += PPD__EMB_CHUNK) {
        int nb = PPD__MIN(PPD__EMB_CHUNK, n - r0);
        ppd_tensor *y;
        ppd_ad_tape_reset(t);
        if ((s = ppd_emb_forward_tape(e, t, nb, x + (size_t)r0 * e->d.n_in, 0, &y)) != PPD_OK)
            s = ppd_err_set(err, s, "emb_forward: %s", t->err.msg);
        else memcpy(out + (size_t)r0 * e->d.n_out, y->data, sizeof(float) * (size_t)nb * e->d.n_out);
    }
    ppd_ad_tape_reset(t);
    ppd_ad_set_no_grad(t, was);
    return s;
}

PPD_API ppd_status ppd_emb_forward(const ppd_emb *e, int n, const float *x, float *out, int n_threads, ppd_err *err) {
    ppd_ad_tape t;
    ppd_status s;
    if (!e || !e->params || !x || !out || n < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_forward: NULL argument, net not created, or n = %d < 1", n);
    PPD__TRY(ppd__emb_tape(e, PPD__MIN(n, PPD__EMB_CHUNK), n_threads, &t, err));
    s = ppd__emb_infer(e, &t, n, x, out, err);
    ppd_ad_tape_destroy(&t);
    return s;
}

/* One joint step on n rows: tape forward through e, the flow's loss with
   d loss / d context, that gradient back through the tape. Gradients
   written to f->grads and e->grads; *sum_lp = sum of log q. */
static ppd_status ppd__emb_joint_step(ppd_emb *e, ppd_flow *f, ppd_ad_tape *t, ppd__flow_tws *tw, int n,
                                      const float *theta, const float *x, double *sum_lp, ppd_err *err) {
    ppd_tensor *ctx;
    float *dctx;
    ppd_ad_tape_reset(t);
    memset(e->grads, 0, sizeof(float) * e->n_params);
    if (ppd_emb_forward_tape(e, t, n, x, 1, &ctx) != PPD_OK || ppd_ad_alloc(t, (size_t)n * f->c, &dctx) != PPD_OK)
        return ppd_err_set(err, t->err.status, "emb: %s", t->err.msg);
    tw->dctx = dctx;
    *sum_lp = ppd__flow_step_grad(f, tw, n, theta, ctx->data, f->grads, 1);
    tw->dctx = NULL;
    if (!isfinite(*sum_lp)) return PPD_ERR_NOT_FINITE;   /* the caller names the step */
    if (ppd_ad_backward_seed(t, ctx, dctx) != PPD_OK) return ppd_err_set(err, t->err.status, "emb: %s", t->err.msg);
    return PPD_OK;
}

static ppd_status ppd__emb_flow_check(const ppd_emb *e, const ppd_flow *f, int n, const float *theta, const float *x,
                                      ppd_err *err, const char *fn) {
    if (!e || !e->params || !f || !f->params || !theta || !x)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: NULL argument or a net not created", fn);
    if (n < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: n = %d, want >= 1", fn, n);
    if (f->c != e->d.n_out)
        return ppd_err_set(err, PPD_ERR_SHAPE, "%s: the flow's context has %d values, the embedding gives %d", fn, f->c, e->d.n_out);
    return PPD_OK;
}

PPD_API ppd_status ppd_emb_flow_loss_grad(ppd_emb *e, ppd_flow *f, ppd_ad_tape *t, int n, const float *theta,
                                          const float *x, float *loss, int n_threads, ppd_err *err) {
    ppd__flow_tws tw;
    ppd_ad_tape own;
    int nth = n_threads < 1 ? 1 : n_threads;
    double sum = 0.0;
    ppd_status s;
    PPD__TRY(ppd__emb_flow_check(e, f, n, theta, x, err, "emb_flow_loss_grad"));
    if (nth > n) nth = n;
    if (!t) { PPD__TRY(ppd__emb_tape(e, n, nth, &own, err)); }
    if ((s = ppd__flow_tws_alloc(f, nth, (n + nth - 1) / nth, &tw, err)) == PPD_OK) {
        s = ppd__emb_joint_step(e, f, t ? t : &own, &tw, n, theta, x, &sum, err);
        if (s == PPD_ERR_NOT_FINITE) s = ppd_err_set(err, s, "emb_flow_loss_grad: non-finite log q");
        ppd__flow_tws_free(f, &tw);
    }
    if (!t) ppd_ad_tape_destroy(&own);
    if (s == PPD_OK && loss) *loss = (float)(-sum / n);
    return s;
}

/* ---- joint training ---- */

typedef struct ppd__emb_fit {
    ppd_flow_train_desc d;
    int n, n_train, n_val, bsz, nth;
    int *idx;
    float *mf, *vf, *me, *ve, *bestf, *beste;   /* Adam moments and best weights of both nets */
    float *bth, *bx, *vth, *vx, *vcx, *vlp;
    ppd_adam af, ae;
    ppd_ad_tape tape;
    ppd__flow_tws tw;
    ppd_rng rng;
    int epochs, best_epoch, bad;           /* epochs run, best one (-1 none), epochs since */
    double best_val, last_train;           /* mean validation / training log q */
} ppd__emb_fit;

static void ppd__emb_fit_free(ppd__emb_fit *F, const ppd_allocator *a, const ppd_flow *f) {
    ppd_free(a, F->idx); ppd_free(a, F->mf); ppd_free(a, F->vf); ppd_free(a, F->me); ppd_free(a, F->ve);
    ppd_free(a, F->bestf); ppd_free(a, F->beste); ppd_free(a, F->bth); ppd_free(a, F->bx);
    ppd_free(a, F->vth); ppd_free(a, F->vx); ppd_free(a, F->vcx); ppd_free(a, F->vlp);
    if (F->tape.arena) ppd_ad_tape_destroy(&F->tape);
    if (F->tw.w) ppd__flow_tws_free(f, &F->tw);
}

static void ppd__emb_gather(const int *rows, int n, int w, const float *src, float *dst) {
    int i;
    for (i = 0; i < n; i++) memcpy(dst + (size_t)i * w, src + (size_t)rows[i] * w, sizeof(float) * (size_t)w);
}

/* Buffers, split (the flow trainer's rule), both standardisations from the
   training split (the flow's context z-score is the identity), optimisers. */
static ppd_status ppd__emb_fit_setup(ppd__emb_fit *F, ppd_emb *e, ppd_flow *f, int n, const float *theta,
                                     const float *x, ppd_err *err) {
    const ppd_allocator *a = &f->allocator;
    int D = f->d, L = e->d.n_in, C = f->c, i, nv1;
    float *th = NULL, *xt = NULL, *cx = NULL;
    ppd_adam_desc ad;
    ppd_status s;
    F->n = n;
    F->n_val = (int)((double)n * (double)F->d.val_frac);
    if (F->n_val >= n) F->n_val = n - 1;
    F->n_train = n - F->n_val;
    F->bsz = PPD__MIN(F->d.batch, F->n_train);
    F->nth = PPD__MIN(F->d.n_threads, F->bsz);
    nv1 = F->n_val > 0 ? F->n_val : 1;
    F->idx = (int *)ppd_malloc(a, sizeof(int) * (size_t)n);
    F->mf = (float *)ppd_calloc(a, f->n_params, sizeof(float)); F->vf = (float *)ppd_calloc(a, f->n_params, sizeof(float));
    F->me = (float *)ppd_calloc(a, e->n_params, sizeof(float)); F->ve = (float *)ppd_calloc(a, e->n_params, sizeof(float));
    F->bestf = (float *)ppd_malloc(a, sizeof(float) * f->n_params); F->beste = (float *)ppd_malloc(a, sizeof(float) * e->n_params);
    F->bth = (float *)ppd_malloc(a, sizeof(float) * (size_t)F->bsz * D); F->bx = (float *)ppd_malloc(a, sizeof(float) * (size_t)F->bsz * L);
    F->vth = (float *)ppd_malloc(a, sizeof(float) * (size_t)nv1 * D); F->vx = (float *)ppd_malloc(a, sizeof(float) * (size_t)nv1 * L);
    F->vcx = (float *)ppd_malloc(a, sizeof(float) * (size_t)nv1 * C); F->vlp = (float *)ppd_malloc(a, sizeof(float) * (size_t)nv1);
    th = (float *)ppd_malloc(a, sizeof(float) * (size_t)F->n_train * D);
    xt = (float *)ppd_malloc(a, sizeof(float) * (size_t)F->n_train * L);
    cx = (float *)ppd_malloc(a, sizeof(float) * (size_t)F->n_train * C);
    if (!F->idx || !F->mf || !F->vf || !F->me || !F->ve || !F->bestf || !F->beste || !F->bth || !F->bx ||
        !F->vth || !F->vx || !F->vcx || !F->vlp || !th || !xt || !cx) {
        s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "emb_flow_fit: buffers for %d rows", n); goto done;
    }
    /* one tape for the steps (bsz rows with gradients) and the inference
       passes (PPD__EMB_CHUNK rows at a time) */
    if ((s = ppd__emb_tape(e, PPD__MAX(F->bsz, PPD__EMB_CHUNK), F->nth, &F->tape, err)) != PPD_OK) goto done;
    if ((s = ppd__flow_tws_alloc(f, F->nth, (F->bsz + F->nth - 1) / F->nth, &F->tw, err)) != PPD_OK) goto done;
    ppd_rng_seed(&F->rng, F->d.seed, 0x5452u /* "TR", as the flow trainer */);
    for (i = 0; i < n; i++) F->idx[i] = i;
    ppd_rng_shuffle(&F->rng, F->idx, (size_t)n);
    ppd__emb_gather(F->idx + F->n_train, F->n_val, D, theta, F->vth);
    ppd__emb_gather(F->idx + F->n_train, F->n_val, L, x, F->vx);
    ppd__emb_gather(F->idx, F->n_train, D, theta, th);
    ppd__emb_gather(F->idx, F->n_train, L, x, xt);
    if (F->n_train >= 2) {
        if ((s = ppd_emb_set_zscore(e, F->n_train, xt, err)) != PPD_OK) goto done;
        if ((s = ppd__emb_infer(e, &F->tape, F->n_train, xt, cx, err)) != PPD_OK) goto done;
        if ((s = ppd_flow_set_zscore(f, F->n_train, th, cx, err)) != PPD_OK) goto done;
    }
    for (i = 0; i < C; i++) { f->ctx_mean[i] = 0.0f; f->ctx_std[i] = 1.0f; }
    memset(&ad, 0, sizeof ad);
    ad.lr = F->d.lr;
    if ((s = ppd_adam_init(&F->af, &ad, f->n_params, F->mf, F->vf)) != PPD_OK ||
        (s = ppd_adam_init(&F->ae, &ad, e->n_params, F->me, F->ve)) != PPD_OK) {
        s = ppd_err_set(err, s, "emb_flow_fit: %s", F->af.err.status ? F->af.err.msg : F->ae.err.msg); goto done;
    }
    memcpy(F->bestf, f->params, sizeof(float) * f->n_params);
    memcpy(F->beste, e->params, sizeof(float) * e->n_params);
done:
    ppd_free(a, th); ppd_free(a, xt); ppd_free(a, cx);
    return s;
}

/* One epoch of joint steps; *mean_lp = mean training log q. */
static ppd_status ppd__emb_fit_epoch(ppd__emb_fit *F, ppd_emb *e, ppd_flow *f, const float *theta, const float *x,
                                     int epoch, double *mean_lp, ppd_err *err) {
    int steps = F->n_train / F->bsz, st;
    float lr = F->d.lr;
    double tot = 0.0;
    ppd_status s;
    if (F->d.lr_cosine)
        lr = (float)((double)F->d.lr * (0.01 + 0.99 * 0.5 * (1.0 + cos(PPD__PI * (double)epoch / (double)F->d.max_epochs))));
    ppd_rng_shuffle(&F->rng, F->idx, (size_t)F->n_train);
    for (st = 0; st < steps; st++) {
        double sum, nn;
        float norm;
        size_t q;
        ppd__emb_gather(F->idx + (size_t)st * F->bsz, F->bsz, f->d, theta, F->bth);
        ppd__emb_gather(F->idx + (size_t)st * F->bsz, F->bsz, e->d.n_in, x, F->bx);
        s = ppd__emb_joint_step(e, f, &F->tape, &F->tw, F->bsz, F->bth, F->bx, &sum, err);
        if (s == PPD_ERR_NOT_FINITE)
            return ppd_err_set(err, s, "flow+embedding training: non-finite loss at epoch %d step %d (lr %g)", epoch + 1, st + 1, (double)F->d.lr);
        if (s != PPD_OK) return s;
        /* one clip over both nets: they descend one loss */
        nn = ppd__flow_sumsq(f->grads, f->n_params) + ppd__flow_sumsq(e->grads, e->n_params);
        norm = (float)sqrt(nn);
        if (!isfinite(norm))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "flow+embedding training: non-finite gradient at epoch %d step %d", epoch + 1, st + 1);
        if (F->d.clip > 0.0f) {
            float c = F->d.clip / (norm + 1e-6f);
            if (c < 1.0f) {
                for (q = 0; q < f->n_params; q++) f->grads[q] *= c;
                for (q = 0; q < e->n_params; q++) e->grads[q] *= c;
            }
        }
        if ((s = ppd_adam_step(&F->af, f->params, f->grads, lr, F->af.d.beta1)) != PPD_OK ||
            (s = ppd_adam_step(&F->ae, e->params, e->grads, lr, F->ae.d.beta1)) != PPD_OK)
            return ppd_err_set(err, s, "flow+embedding training: epoch %d step %d: %s", epoch + 1, st + 1,
                               F->af.err.status ? F->af.err.msg : F->ae.err.msg);
        tot += sum;
    }
    *mean_lp = tot / ((double)steps * F->bsz);
    return PPD_OK;
}

static ppd_status ppd__emb_fit_val(ppd__emb_fit *F, ppd_emb *e, ppd_flow *f, double *val, ppd_err *err) {
    double s = 0.0;
    int i;
    PPD__TRY(ppd__emb_infer(e, &F->tape, F->n_val, F->vx, F->vcx, err));
    PPD__TRY(ppd_flow_log_prob(f, F->n_val, F->vth, F->vcx, F->vlp, F->nth, err));
    for (i = 0; i < F->n_val; i++) s += (double)F->vlp[i];
    *val = s / F->n_val;
    return PPD_OK;
}

/* The whole state of a joint fit after an epoch (both nets, Adam, best
   weights, counters, rng, row order): a checkpoint resumes bit for bit. */
static ppd_status ppd__emb_fit_save(const ppd__emb_fit *F, const ppd_emb *e, const ppd_flow *f, ppd_buf *b) {
    int i;
    ppd_buf_put(b, "EFIT", 4);
    ppd_buf_put_u32(b, 1u);
    ppd_buf_put_i32(b, F->n); ppd_buf_put_i32(b, F->n_train);
    ppd_emb_serialize(e, b);
    ppd_flow_serialize(f, b);
    ppd_buf_put_f32s(b, F->mf, f->n_params); ppd_buf_put_f32s(b, F->vf, f->n_params);
    ppd_buf_put_f32s(b, F->me, e->n_params); ppd_buf_put_f32s(b, F->ve, e->n_params);
    ppd_buf_put_f32s(b, F->bestf, f->n_params); ppd_buf_put_f32s(b, F->beste, e->n_params);
    ppd_buf_put_u64(b, (uint64_t)F->af.t); ppd_buf_put_u64(b, (uint64_t)F->ae.t);
    ppd_buf_put_f64(b, F->best_val); ppd_buf_put_f64(b, F->last_train);
    ppd_buf_put_i32(b, F->best_epoch); ppd_buf_put_i32(b, F->epochs); ppd_buf_put_i32(b, F->bad);
    for (i = 0; i < 4; i++) ppd_buf_put_u64(b, F->rng.s[i]);
    ppd_buf_put_f64(b, F->rng.spare); ppd_buf_put_i32(b, F->rng.has_spare);
    for (i = 0; i < F->n; i++) ppd_buf_put_i32(b, F->idx[i]);
    return ppd_buf_put_u32(b, 0x45464954u);
}

/* Load a state saved by ppd__emb_fit_save into a fit set up on the same data. */
static ppd_status ppd__emb_fit_load(ppd__emb_fit *F, ppd_emb *e, ppd_flow *f, ppd_rd *r, ppd_err *err) {
    char tag[4];
    uint32_t ver, endm;
    int32_t n, ntr, iv;
    uint64_t u;
    ppd_emb te;
    ppd_flow tf;
    ppd_status s;
    int i;
    PPD__TRY(ppd_rd_get(r, tag, 4, "embedding fit tag"));
    PPD__TRY(ppd_rd_u32(r, &ver, "embedding fit version"));
    if (memcmp(tag, "EFIT", 4) || ver != 1u) return ppd_err_set(err, PPD_ERR_FORMAT, "checkpoint: not a flow + embedding training state");
    PPD__TRY(ppd_rd_i32(r, &n, "n")); PPD__TRY(ppd_rd_i32(r, &ntr, "n_train"));
    if (n != F->n || ntr != F->n_train)
        return ppd_err_set(err, PPD_ERR_SHAPE, "checkpoint: state for %d rows (%d training), this run has %d (%d)", (int)n, (int)ntr, F->n, F->n_train);
    PPD__TRY(ppd_emb_deserialize(&te, r, &e->d.allocator, err));
    s = te.n_params == e->n_params && te.d.n_in == e->d.n_in && te.d.n_out == e->d.n_out ? PPD_OK
        : ppd_err_set(err, PPD_ERR_SHAPE, "checkpoint: its embedding net has another configuration");
    if (s == PPD_OK) {
        memcpy(e->params, te.params, sizeof(float) * e->n_params);
        memcpy(e->x_mean, te.x_mean, sizeof(float) * (size_t)e->d.n_in);
        memcpy(e->x_std, te.x_std, sizeof(float) * (size_t)e->d.n_in);
    }
    ppd_emb_destroy(&te);
    if (s != PPD_OK) return s;
    PPD__TRY(ppd_flow_deserialize(&tf, r, &f->allocator, err));
    s = tf.n_params == f->n_params && tf.d == f->d && tf.c == f->c ? PPD_OK
        : ppd_err_set(err, PPD_ERR_SHAPE, "checkpoint: its flow has another configuration");
    if (s == PPD_OK) {
        memcpy(f->params, tf.params, sizeof(float) * f->n_params);
        memcpy(f->theta_mean, tf.theta_mean, sizeof(float) * (size_t)f->d);
        memcpy(f->theta_std, tf.theta_std, sizeof(float) * (size_t)f->d);
        memcpy(f->ctx_mean, tf.ctx_mean, sizeof(float) * (size_t)f->c);
        memcpy(f->ctx_std, tf.ctx_std, sizeof(float) * (size_t)f->c);
        memcpy(f->perm, tf.perm, sizeof(int) * (size_t)f->nt * f->d);
    }
    ppd_flow_destroy(&tf);
    if (s != PPD_OK) return s;
    PPD__TRY(ppd_rd_f32s(r, F->mf, f->n_params, "adam m")); PPD__TRY(ppd_rd_f32s(r, F->vf, f->n_params, "adam v"));
    PPD__TRY(ppd_rd_f32s(r, F->me, e->n_params, "adam m")); PPD__TRY(ppd_rd_f32s(r, F->ve, e->n_params, "adam v"));
    PPD__TRY(ppd_rd_f32s(r, F->bestf, f->n_params, "best weights")); PPD__TRY(ppd_rd_f32s(r, F->beste, e->n_params, "best weights"));
    PPD__TRY(ppd_rd_u64(r, &u, "adam t")); F->af.t = (long)u;
    PPD__TRY(ppd_rd_u64(r, &u, "adam t")); F->ae.t = (long)u;
    PPD__TRY(ppd_rd_f64(r, &F->best_val, "best val")); PPD__TRY(ppd_rd_f64(r, &F->last_train, "last train"));
    PPD__TRY(ppd_rd_i32(r, &iv, "best epoch")); F->best_epoch = iv;
    PPD__TRY(ppd_rd_i32(r, &iv, "epochs")); F->epochs = iv;
    PPD__TRY(ppd_rd_i32(r, &iv, "bad epochs")); F->bad = iv;
    for (i = 0; i < 4; i++) PPD__TRY(ppd_rd_u64(r, &F->rng.s[i], "rng"));
    PPD__TRY(ppd_rd_f64(r, &F->rng.spare, "rng spare"));
    PPD__TRY(ppd_rd_i32(r, &iv, "rng has_spare")); F->rng.has_spare = iv;
    for (i = 0; i < F->n; i++) {
        PPD__TRY(ppd_rd_i32(r, &iv, "row index"));
        if (iv < 0 || iv >= F->n) return ppd_err_set(err, PPD_ERR_FORMAT, "checkpoint: row index %d out of range", (int)iv);
        F->idx[i] = iv;
    }
    PPD__TRY(ppd_rd_u32(r, &endm, "end marker"));
    if (endm != 0x45464954u) return ppd_err_set(err, PPD_ERR_FORMAT, "checkpoint: bad end marker");
    return PPD_OK;
}

/* Checkpoint of a joint fit: a "CKPT" blob, stage 2 (>>sbi's stages 0 and 1
   are the encoder and the flow trainers), no encoder, then the state. */
#define PPD__EMB_CK_STAGE 2u
static ppd_status ppd__emb_ck_write(const char *path, const ppd__emb_fit *F, const ppd_emb *e, const ppd_flow *f, ppd_err *err) {
    ppd_buf b;
    ppd_status s;
    memset(&b, 0, sizeof b);
    b.allocator = f->allocator;
    ppd_buf_put_u32(&b, PPD__EMB_CK_STAGE);
    ppd_buf_put_u32(&b, 0u);
    s = ppd__emb_fit_save(F, e, f, &b);
    if (s != PPD_OK || b.failed) { ppd_buf_free(&b); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "checkpoint %s: building it", path); }
    s = ppd_io_save_blob(path, "CKPT", 1, &b, err);
    ppd_buf_free(&b);
    return s;
}

static ppd_status ppd__emb_ck_read(const char *path, ppd__emb_fit *F, ppd_emb *e, ppd_flow *f, ppd_err *err) {
    ppd_buf b;
    ppd_rd r;
    uint32_t stage = 0, enc = 0;
    ppd_status s;
    memset(&b, 0, sizeof b);
    b.allocator = f->allocator;
    PPD__TRY(ppd_io_load_blob(path, "CKPT", 1, NULL, &b, err));
    memset(&r, 0, sizeof r);
    r.p = b.data; r.len = b.len; r.err = err;
    if ((s = ppd_rd_u32(&r, &stage, "checkpoint stage")) == PPD_OK && (s = ppd_rd_u32(&r, &enc, "checkpoint encoder flag")) == PPD_OK) {
        if (stage != PPD__EMB_CK_STAGE || enc != 0u)
            s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "checkpoint %s (stage %u, encoder %u) is not from a flow + embedding run",
                            path, (unsigned)stage, (unsigned)enc);
        else s = ppd__emb_fit_load(F, e, f, &r, err);
    }
    ppd_buf_free(&b);
    return s;
}

/* The fit with checkpoint/resume (NULL path: none): ppd_emb_flow_fit and
   >>sbi's desc.checkpoint / resume / stop_after_epochs (> 0: stop after that
   many epochs of this call with PPD_ERR_MAX_STEPS, the checkpoint left). */
static ppd_status ppd__emb_flow_fit_ck(ppd_emb *e, ppd_flow *f, const ppd_flow_train_desc *desc, int n,
                                       const float *theta, const float *x, ppd_emb_fit_report *rep,
                                       const char *ckpt, int resume, int stop_after, ppd_err *err) {
    ppd__emb_fit F;
    int i, run = 0;
    ppd_status s;
    PPD__TRY(ppd__emb_flow_check(e, f, n, theta, x, err, "emb_flow_fit"));
    if (n < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_flow_fit: n = %d rows, need >= 2", n);
    for (i = 0; i < n; i++) {
        if (!ppd__flow_row_finite(theta + (size_t)i * f->d, f->d) || !ppd__flow_row_finite(x + (size_t)i * e->d.n_in, e->d.n_in))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "emb_flow_fit: row %d has a non-finite value (drop such rows first)", i);
        if (f->has_tf && !ppd_flow_in_support(f, theta + (size_t)i * f->d))
            return ppd__flow_support_err(f, theta + (size_t)i * f->d, i, err, "emb_flow_fit");
    }
    memset(&F, 0, sizeof F);
    if (desc) F.d = *desc;
    ppd__flow_train_defaults(&F.d);
    if (!(F.d.lr > 0.0f) || !(F.d.val_frac >= 0.0f && F.d.val_frac < 1.0f))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_flow_fit: lr = %g (want > 0), val_frac = %g (want [0,1))", (double)F.d.lr, (double)F.d.val_frac);
    F.best_val = -HUGE_VAL; F.best_epoch = -1;
    s = ppd__emb_fit_setup(&F, e, f, n, theta, x, err);
    if (s == PPD_OK && ckpt && resume) {
        FILE *fp = fopen(ckpt, "rb");
        if (fp) {   /* nothing there: start fresh */
            fclose(fp);
            if ((s = ppd__emb_ck_read(ckpt, &F, e, f, err)) == PPD_OK)
                ppd_log(&F.d.logger, "sbi: resuming the flow + embedding training from %s (epoch %d)", ckpt, F.epochs);
        }
    }
    while (s == PPD_OK && F.epochs < F.d.max_epochs && F.bad < F.d.patience) {
        double val;
        int done;
        if ((s = ppd__emb_fit_epoch(&F, e, f, theta, x, F.epochs, &F.last_train, err)) != PPD_OK) break;
        val = F.last_train;
        if (F.n_val > 0 && (s = ppd__emb_fit_val(&F, e, f, &val, err)) != PPD_OK) break;
        if (!isfinite(val)) { s = ppd_err_set(err, PPD_ERR_NOT_FINITE, "flow+embedding training: non-finite validation log-prob after epoch %d", F.epochs + 1); break; }
        F.epochs++;
        if (val > F.best_val) {
            F.best_val = val; F.best_epoch = F.epochs; F.bad = 0;
            memcpy(F.bestf, f->params, sizeof(float) * f->n_params);
            memcpy(F.beste, e->params, sizeof(float) * e->n_params);
        } else F.bad++;
        done = F.bad >= F.d.patience || F.epochs >= F.d.max_epochs;
        ppd_log_progress(&F.d.logger, "flow", F.epochs, done ? F.epochs : PPD__MIN(F.d.max_epochs, F.epochs + F.d.patience - F.bad),
                         "train %.4f val %.4f best %.4f (epoch %d; flow + embedding)", F.last_train, val, F.best_val, F.best_epoch);
        if (ckpt && (s = ppd__emb_ck_write(ckpt, &F, e, f, err)) != PPD_OK) break;
        if (stop_after > 0 && ++run >= stop_after && !done) {
            s = ppd_err_set(err, PPD_ERR_MAX_STEPS, "sbi_train: stopped after %d epochs as asked (stop_after_epochs); resume from the checkpoint", run);
            break;
        }
    }
    if (F.best_epoch >= 0) {
        memcpy(f->params, F.bestf, sizeof(float) * f->n_params);
        memcpy(e->params, F.beste, sizeof(float) * e->n_params);
    }
    if (rep) { rep->epochs = F.epochs; rep->best_epoch = F.best_epoch; rep->best_val = F.best_val; rep->last_train = F.last_train; }
    ppd__emb_fit_free(&F, &f->allocator, f);
    return s;
}

PPD_API ppd_status ppd_emb_flow_fit(ppd_emb *e, ppd_flow *f, const ppd_flow_train_desc *desc, int n,
                                    const float *theta, const float *x, ppd_emb_fit_report *rep, ppd_err *err) {
    return ppd__emb_flow_fit_ck(e, f, desc, n, theta, x, rep, NULL, 0, 0, err);
}

/* ---- serialisation ---- */

PPD_API ppd_status ppd_emb_serialize(const ppd_emb *e, ppd_buf *b) {
    int l;
    if (!e || !e->params || !b) return PPD_ERR_INVALID_ARG;
    ppd_buf_put(b, "EMBN", 4);
    ppd_buf_put_u32(b, PPD__EMB_VERSION);
    ppd_buf_put_i32(b, e->d.kind); ppd_buf_put_i32(b, e->d.n_in); ppd_buf_put_i32(b, e->d.n_out);
    ppd_buf_put_i32(b, e->d.n_layers); ppd_buf_put_i32(b, e->d.kernel);
    for (l = 0; l < e->d.n_layers; l++) ppd_buf_put_i32(b, e->d.width[l]);
    ppd_buf_put_u64(b, (uint64_t)e->n_params);
    ppd_buf_put_f32s(b, e->x_mean, (size_t)e->d.n_in);
    ppd_buf_put_f32s(b, e->x_std, (size_t)e->d.n_in);
    ppd_buf_put_f32s(b, e->params, e->n_params);
    return ppd_buf_put_u32(b, 0x454d4221u);
}

PPD_API ppd_status ppd_emb_deserialize(ppd_emb *e, ppd_rd *r, const ppd_allocator *a, ppd_err *err) {
    char tag[4];
    uint32_t ver, endm;
    int32_t v[5];
    uint64_t np;
    ppd_emb_desc d;
    ppd_status s;
    int l;
    if (!e || !r) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_deserialize: NULL argument");
    memset(e, 0, sizeof *e);
    PPD__TRY(ppd_rd_get(r, tag, 4, "embedding tag"));
    if (memcmp(tag, "EMBN", 4)) return ppd_err_set(err, PPD_ERR_FORMAT, "embedding: not an embedding net");
    PPD__TRY(ppd_rd_u32(r, &ver, "embedding version"));
    if (ver > PPD__EMB_VERSION) return ppd_err_set(err, PPD_ERR_VERSION, "embedding: version %u, this build reads <= %u", ver, PPD__EMB_VERSION);
    for (l = 0; l < 5; l++) PPD__TRY(ppd_rd_i32(r, &v[l], "embedding header"));
    memset(&d, 0, sizeof d);
    d.kind = v[0]; d.n_in = v[1]; d.n_out = v[2]; d.n_layers = v[3]; d.kernel = v[4];
    if (a) d.allocator = *a;
    if (d.n_layers < 1 || d.n_layers > PPD_EMB_MAX_LAYERS || d.kernel < 1)
        return ppd_err_set(err, PPD_ERR_FORMAT, "embedding: bad header (%d layers, kernel %d)", d.n_layers, d.kernel);
    for (l = 0; l < d.n_layers; l++) { int32_t w; PPD__TRY(ppd_rd_i32(r, &w, "embedding width")); d.width[l] = w; }
    PPD__TRY(ppd_rd_u64(r, &np, "embedding parameter count"));
    /* sizes the bytes left cannot hold are corrupt: refuse before allocating */
    if (d.n_in < 1 || (uint64_t)d.n_in > (r->len - r->pos) / 8 || np > (r->len - r->pos) / 4)
        return ppd_err_set(err, PPD_ERR_FORMAT, "embedding: n_in = %d, %lu parameters do not fit the %lu bytes left",
                           d.n_in, (unsigned long)np, (unsigned long)(r->len - r->pos));
    if ((s = ppd_emb_create(e, &d, NULL, err)) != PPD_OK) {
        char why[sizeof err->msg];
        snprintf(why, sizeof why, "%s", err ? err->msg : "bad configuration");
        return s == PPD_ERR_OUT_OF_MEMORY ? s : ppd_err_set(err, PPD_ERR_FORMAT, "embedding: %s", why);
    }
    if (np != (uint64_t)e->n_params)
        s = ppd_err_set(err, PPD_ERR_FORMAT, "embedding: %lu parameters stored, the configuration has %lu", (unsigned long)np, (unsigned long)e->n_params);
    if (s == PPD_OK) s = ppd_rd_f32s(r, e->x_mean, (size_t)d.n_in, "embedding input mean");
    if (s == PPD_OK) s = ppd_rd_f32s(r, e->x_std, (size_t)d.n_in, "embedding input sd");
    if (s == PPD_OK) s = ppd_rd_f32s(r, e->params, e->n_params, "embedding weights");
    if (s == PPD_OK && (s = ppd_rd_u32(r, &endm, "embedding end marker")) == PPD_OK && endm != 0x454d4221u)
        s = ppd_err_set(err, PPD_ERR_FORMAT, "embedding: bad end marker");
    if (s != PPD_OK) ppd_emb_destroy(e);
    return s;
}

/* =========================================================================
   >>sbi (implementation)
   ========================================================================= */
#define PPD__SBI_VERSION 2u        /* 2: an embedding net (files without one are written as 1) */

PPD_API void ppd_sbi_destroy(ppd_sbi_model *m) {
    ppd_allocator a;
    if (!m) return;
    a = m->allocator;
    if (m->has_encoder) ppd_enc_destroy(&m->enc);
    if (m->has_embed) ppd_emb_destroy(&m->emb);
    ppd_flow_destroy(&m->flow);
    ppd_free(&a, m->names); ppd_free(&a, m->units);
    ppd_free(&a, m->lo); ppd_free(&a, m->hi);
    ppd_free(&a, m->vgrid); ppd_free(&a, m->meta); ppd_free(&a, m->test_idx);
    memset(m, 0, sizeof *m);
}

static ppd_status ppd__sbi_alloc_meta(ppd_sbi_model *m, ppd_err *err) {
    m->names = (char (*)[PPD_SBI_NAME])ppd_calloc(&m->allocator, (size_t)m->d, PPD_SBI_NAME);
    m->units = (char (*)[PPD_SBI_NAME])ppd_calloc(&m->allocator, (size_t)m->d, PPD_SBI_NAME);
    m->lo = (double *)ppd_calloc(&m->allocator, (size_t)m->d, sizeof(double));
    m->hi = (double *)ppd_calloc(&m->allocator, (size_t)m->d, sizeof(double));
    if (!m->names || !m->units || !m->lo || !m->hi) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi: model metadata");
    return PPD_OK;
}

static char *ppd__sbi_strdup(const ppd_allocator *a, const char *s) {
    size_t n = strlen(s) + 1;
    char *p = (char *)ppd_malloc(a, n);
    if (p) memcpy(p, s, n);
    return p;
}

static ppd_status ppd__sbi_encoder_pass(const ppd_sbi_model *m, int k, const float *x, float *out, int predict,
                                        int n_threads, ppd_err *err) {
    ppd_enc_ws ws;
    ppd_status s;
    PPD__TRY(ppd_enc_ws_create(&ws, &m->enc, n_threads > 1 ? n_threads : 1, err));
    s = predict ? ppd_enc_predict(&m->enc, &ws, x, k, out, err) : ppd_enc_forward(&m->enc, &ws, x, k, out, err);
    ppd_enc_ws_destroy(&ws);
    return s;
}

PPD_API ppd_status ppd_sbi_context(const ppd_sbi_model *m, int k, const float *x, float *ctx, int n_threads, ppd_err *err) {
    if (!m || !x || !ctx || k < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_context: NULL argument or k = %d < 1", k);
    if (m->has_encoder) return ppd__sbi_encoder_pass(m, k, x, ctx, 0, n_threads, err);
    if (m->has_embed) return ppd_emb_forward(&m->emb, k, x, ctx, n_threads, err);
    memcpy(ctx, x, sizeof(float) * (size_t)k * m->l);
    return PPD_OK;
}

PPD_API ppd_status ppd_sbi_predict(const ppd_sbi_model *m, int k, const float *x, float *theta_hat, int n_threads, ppd_err *err) {
    if (!m || !x || !theta_hat || k < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_predict: NULL argument or k = %d < 1", k);
    if (!m->has_encoder) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_predict: the model has no encoder (trained with no_encoder)");
    return ppd__sbi_encoder_pass(m, k, x, theta_hat, 1, n_threads, err);
}

static int ppd__sbi_row_ok(const float *v, int n) {
    int j;
    for (j = 0; j < n; j++) if (!isfinite(v[j])) return 0;
    return 1;
}

/* One checkpoint: u32 stage (0 encoder training, 1 flow training), then the
   encoder trainer, or the trained encoder (if any) and the flow trainer. */
static ppd_status ppd__sbi_ckpt_write(const char *path, uint32_t stage, const ppd_enc_trainer *etr,
                                      const ppd_sbi_model *m, const ppd_flow_trainer *ftr, ppd_err *err) {
    ppd_buf b;
    ppd_status s;
    memset(&b, 0, sizeof b);
    b.allocator = m->allocator;
    s = ppd_buf_put_u32(&b, stage);
    if (s == PPD_OK) s = ppd_buf_put_u32(&b, (uint32_t)m->has_encoder);
    if (s == PPD_OK && stage == 0) s = ppd_enc_trainer_serialize(etr, &b);
    if (s == PPD_OK && stage == 1 && m->has_encoder) s = ppd_enc_serialize(&m->enc, &b);
    if (s == PPD_OK && stage == 1) s = ppd_flow_trainer_save(ftr, &b);
    if (s != PPD_OK) { ppd_buf_free(&b); return ppd_err_set(err, s, "sbi_train: building checkpoint %s", path); }
    s = ppd_io_save_blob(path, "CKPT", 1, &b, err);
    ppd_buf_free(&b);
    return s;
}

/* Resume state shared by the training steps: the checkpoint being resumed
   from (read once; stage 1 holds the trained encoder, then the flow
   trainer), the epochs run by this call (for stop_after_epochs) and the
   status a per-epoch hook hit. */
typedef struct ppd__sbi_ck {
    const ppd_sbi_desc *sd;
    ppd_sbi_model *m;
    ppd_buf buf;
    ppd_rd rd;
    uint32_t stage;
    int have, epochs_done;
    ppd_status st;
    ppd_err *err;
    int (*enc_user)(void *user, const ppd_enc_trainer *tr);
    int (*flow_user)(void *user, const ppd_flow_trainer *tr);
    void *enc_user_data, *flow_user_data;
} ppd__sbi_ck;

static ppd_status ppd__sbi_ck_open(ppd__sbi_ck *ck, ppd_sbi_model *m, const ppd_sbi_desc *sd, ppd_err *err) {
    FILE *fp;
    uint32_t enc_flag = 0;
    ppd_status s;
    memset(ck, 0, sizeof *ck);
    ck->sd = sd; ck->m = m; ck->err = err;
    if (!sd->resume || !sd->checkpoint) return PPD_OK;
    if (!(fp = fopen(sd->checkpoint, "rb"))) return PPD_OK;   /* nothing to resume: start fresh */
    fclose(fp);
    ck->buf.allocator = m->allocator;
    PPD__TRY(ppd_io_load_blob(sd->checkpoint, "CKPT", 1, NULL, &ck->buf, err));
    ck->rd.p = ck->buf.data; ck->rd.len = ck->buf.len; ck->rd.pos = 0; ck->rd.err = err;
    if ((s = ppd_rd_u32(&ck->rd, &ck->stage, "checkpoint stage")) != PPD_OK ||
        (s = ppd_rd_u32(&ck->rd, &enc_flag, "checkpoint encoder flag")) != PPD_OK) return s;
    if (ck->stage > 1 || (int)enc_flag != !sd->no_encoder)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: checkpoint %s (stage %u, encoder %u) does not match this run",
                           sd->checkpoint, (unsigned)ck->stage, (unsigned)enc_flag);
    ck->have = 1;
    ppd_log(&sd->logger, "sbi: resuming from %s (stage %s)", sd->checkpoint, ck->stage ? "flow" : "encoder");
    return PPD_OK;
}

static void ppd__sbi_ck_close(ppd__sbi_ck *ck) { ppd_buf_free(&ck->buf); }

/* After one epoch of either stage: count it, write the checkpoint, stop as
   asked. `last` = the trainer just finished its final epoch. Nonzero = stop. */
static int ppd__sbi_ck_epoch(ppd__sbi_ck *ck, uint32_t stage, const ppd_enc_trainer *etr,
                             const ppd_flow_trainer *ftr, int last) {
    const ppd_sbi_desc *sd = ck->sd;
    ck->epochs_done++;
    if (sd->checkpoint && (ck->st = ppd__sbi_ckpt_write(sd->checkpoint, stage, etr, ck->m, ftr, ck->err)) != PPD_OK) return 1;
    if (sd->stop_after_epochs > 0 && ck->epochs_done >= sd->stop_after_epochs && !last) {
        ck->st = ppd_err_set(ck->err, PPD_ERR_MAX_STEPS, "sbi_train: stopped after %d epochs as asked (stop_after_epochs); "
                             "resume from the checkpoint", ck->epochs_done);
        return 1;
    }
    return 0;
}

static int ppd__sbi_enc_hook(void *user, const ppd_enc_trainer *tr) {
    ppd__sbi_ck *ck = (ppd__sbi_ck *)user;
    if (ck->enc_user && ck->enc_user(ck->enc_user_data, tr)) return 1;
    return ppd__sbi_ck_epoch(ck, 0, tr, NULL, 0);
}

static int ppd__sbi_flow_hook(void *user, const ppd_flow_trainer *tr) {
    ppd__sbi_ck *ck = (ppd__sbi_ck *)user;
    if (ck->flow_user && ck->flow_user(ck->flow_user_data, tr)) return 1;
    return ppd__sbi_ck_epoch(ck, 1, NULL, tr, tr->done);
}

PPD_API void ppd_sbi_rows_free(ppd_sbi_rows *rows) {
    ppd_allocator a;
    if (!rows) return;
    a = rows->allocator;
    ppd_free(&a, rows->theta); ppd_free(&a, rows->x);
    memset(rows, 0, sizeof *rows);
}

/* Model metadata from the desc: shapes, names, units, grid, meta text. */
static ppd_status ppd__sbi_model_meta(ppd_sbi_model *m, const ppd_dataset *ds, const ppd_sbi_desc *sd, ppd_err *err) {
    int j, D = ds->d, L = ds->l;
    m->allocator = sd->flow.allocator;
    m->d = D; m->l = L; m->seed = sd->seed;
    m->has_encoder = 0;   /* set once the encoder exists */
    m->truncate = sd->truncate > 0 ? 1 : 0;
    m->c = sd->no_encoder ? L : D;
    if (sd->embed.kind != PPD_EMB_NONE) m->c = sd->embed.n_out > 0 ? sd->embed.n_out : 2 * D;
    PPD__TRY(ppd__sbi_alloc_meta(m, err));
    for (j = 0; j < D; j++) {
        if (sd->names && sd->names[j]) snprintf(m->names[j], PPD_SBI_NAME, "%s", sd->names[j]);
        else snprintf(m->names[j], PPD_SBI_NAME, "theta%d", j);
        if (sd->units && sd->units[j]) snprintf(m->units[j], PPD_SBI_NAME, "%s", sd->units[j]);
    }
    if (sd->vgrid) {
        m->vgrid = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)L);
        if (!m->vgrid) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_split: grid");
        memcpy(m->vgrid, sd->vgrid, sizeof(float) * (size_t)L);
    }
    if (sd->meta && !(m->meta = ppd__sbi_strdup(&m->allocator, sd->meta)))
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_split: meta");
    return PPD_OK;
}

/* Prior: as declared (never the data range), a family per parameter, the
   box containing every row (ppd_prior_resolve); kind_out (D) or NULL. */
static ppd_status ppd__sbi_prior(ppd_sbi_model *m, const ppd_sbi_desc *sd, int n, const float *theta,
                                 int *kind_out, ppd_err *err) {
    int *pk = kind_out;
    ppd_status s;
    if (!pk && !(pk = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)m->d)))
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: prior");
    s = ppd_prior_resolve(m->d, sd->prior_kind, sd->lo, sd->hi, n, theta, pk, m->lo, m->hi, err);
    if (pk != kind_out) ppd_free(&m->allocator, pk);
    if (s == PPD_OK && m->truncate && !sd->lo)
        s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: truncate = 1 needs a prior box (lo/hi)");
    return s;
}

PPD_API ppd_status ppd_sbi_split(ppd_sbi_model *m, const ppd_dataset *ds, const ppd_sbi_desc *desc,
                                 ppd_sbi_rows *train, ppd_sbi_report *rep, ppd_err *err) {
    ppd_sbi_desc sd;
    int D, L, i, n_ok = 0, n_test, n_use, *keep = NULL;
    float tf;
    ppd_status s = PPD_OK;
    ppd_rng r;
    if (!m || !train) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_split: model or rows is NULL");
    memset(m, 0, sizeof *m);
    memset(train, 0, sizeof *train);
    if (!ds || !ds->theta || !ds->x) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: dataset or its arrays are NULL");
    if (ds->d < 1 || ds->l < 1 || ds->n < 1)
        return ppd_err_set(err, PPD_ERR_SHAPE, "sbi_train: dataset n = %d, d = %d, l = %d (all must be >= 1)", ds->n, ds->d, ds->l);
    memset(&sd, 0, sizeof sd);
    if (desc) sd = *desc;
    D = ds->d; L = ds->l;
    if ((s = ppd__sbi_model_meta(m, ds, &sd, err)) != PPD_OK) goto fail;
    train->allocator = m->allocator;
    /* drop non-finite rows */
    keep = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)ds->n);
    if (!keep) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: %d rows", ds->n); goto fail; }
    for (i = 0; i < ds->n; i++)
        if (ppd__sbi_row_ok(ds->theta + (size_t)i * D, D) && ppd__sbi_row_ok(ds->x + (size_t)i * L, L)) keep[n_ok++] = i;
    if (rep) { rep->n_rows = ds->n; rep->n_dropped = ds->n - n_ok; }
    if (ds->n - n_ok) ppd_log(&sd.logger, "sbi: dropped %d of %d rows with NaN/Inf", ds->n - n_ok, ds->n);
    /* test split: a seeded permutation of the finite rows (keep, shuffled
       after the box is taken from it) */
    tf = sd.test_frac == 0.0f ? 0.15f : (sd.test_frac < 0.0f ? 0.0f : sd.test_frac);
    if (tf >= 0.9f) { s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: test_frac = %g, want < 0.9", (double)tf); goto fail; }
    if ((s = ppd__sbi_prior(m, &sd, ds->n, ds->theta, NULL, err)) != PPD_OK) goto fail;
    ppd_rng_seed(&r, sd.seed, 0x53504c54u /* "SPLT" */);
    ppd_rng_shuffle(&r, keep, (size_t)n_ok);
    n_test = (int)((double)tf * n_ok);
    n_use = n_ok - n_test;
    if (rep) { rep->n_test = n_test; rep->n_used = n_use; }
    if (n_use < 10) { s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: %d usable rows after dropping %d and holding out %d, need >= 10", n_use, ds->n - n_ok, n_test); goto fail; }
    m->n_test = n_test;
    m->test_idx = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)(n_test > 0 ? n_test : 1));
    if (!m->test_idx) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: test index"); goto fail; }
    for (i = 0; i < n_test; i++) m->test_idx[i] = keep[i];
    train->n = n_use; train->d = D; train->l = L;
    train->theta = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n_use * D);
    train->x = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n_use * L);
    if (!train->theta || !train->x) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: %d x %d floats", n_use, L); goto fail; }
    for (i = 0; i < n_use; i++) {
        int row = keep[n_test + i];
        memcpy(train->theta + (size_t)i * D, ds->theta + (size_t)row * D, sizeof(float) * (size_t)D);
        memcpy(train->x + (size_t)i * L, ds->x + (size_t)row * L, sizeof(float) * (size_t)L);
    }
    ppd_free(&m->allocator, keep);
    return PPD_OK;
fail:
    ppd_free(&m->allocator, keep);
    ppd_sbi_rows_free(train);
    ppd_sbi_destroy(m);
    return s;
}

static void ppd__sbi_enc_descs(const ppd_sbi_model *m, const ppd_sbi_desc *sd, ppd_enc_desc *ed, ppd_enc_train_desc *et) {
    *ed = sd->enc;
    *et = sd->enc_train;
    ed->n_in = m->l; ed->n_latent = m->d;
    if (!ed->allocator.alloc_fn) ed->allocator = m->allocator;
    if (et->seed == 0) et->seed = sd->seed ^ 0x9e3779b97f4a7c15ull;
    if (et->n_threads == 0) et->n_threads = sd->n_threads > 0 ? sd->n_threads : 1;
    if (!et->logger.fn && !et->logger.progress) et->logger = sd->logger;
}

static ppd_status ppd__sbi_train_encoder(ppd_sbi_model *m, const ppd_sbi_rows *tr, const ppd_sbi_desc *sd,
                                         ppd__sbi_ck *ck, ppd_sbi_report *rep, ppd_err *err) {
    ppd_enc_desc ed;
    ppd_enc_train_desc et;
    ppd_enc_trainer etr;
    ppd_rng er_rng;
    ppd_status s;
    double best_val, final_train;
    ppd__sbi_enc_descs(m, sd, &ed, &et);
    ppd_rng_seed(&er_rng, sd->seed, 0x454e43u /* "ENC" */);
    if ((s = ppd_enc_create(&m->enc, &ed, &er_rng, err)) != PPD_OK) {
        if (err) { char tmp[256]; snprintf(tmp, sizeof tmp, "%s", err->msg);
            ppd_err_set(err, s, "sbi_train: encoder for L = %d: %s (for short x use no_encoder / --no-encoder)", m->l, tmp); }
        return s;
    }
    m->has_encoder = 1;
    ppd_log(&sd->logger, "sbi: training the encoder on %d spectra (L = %d, %lu parameters)", tr->n, m->l, (unsigned long)m->enc.n_params);
    if (ck->have && ck->stage == 1) {
        /* encoder finished before the interruption: take it as trained */
        ppd_enc_destroy(&m->enc);
        m->has_encoder = 0;
        PPD__TRY(ppd_enc_deserialize(&m->enc, &ck->rd, &m->allocator, err));
        m->has_encoder = 1;
        if (rep) { rep->enc_epochs = -1; rep->enc_best_epoch = -1; rep->enc_train_loss = NAN; rep->enc_val_loss = NAN; }
        return PPD_OK;
    }
    ck->enc_user = et.on_epoch; ck->enc_user_data = et.user;
    et.on_epoch = ppd__sbi_enc_hook; et.user = ck;
    PPD__TRY(ppd_enc_trainer_create(&etr, &m->enc, &et, tr->x, tr->theta, tr->n, err));
    s = PPD_OK;
    if (ck->have && (s = ppd_enc_trainer_deserialize(&etr, &ck->rd)) != PPD_OK && err) *err = etr.err;
    if (s == PPD_OK) s = ppd_enc_trainer_run(&etr, err);
    if (s == PPD_OK) s = ck->st;
    if (s == PPD_OK) s = ppd_enc_trainer_finish(&etr, err);
    best_val = etr.best_val;
    final_train = etr.epoch > 0 ? etr.train_loss[etr.epoch - 1] : (double)NAN;
    if (rep) { rep->enc_epochs = etr.epoch; rep->enc_best_epoch = etr.best_epoch; rep->enc_train_loss = final_train; rep->enc_val_loss = best_val; }
    ppd_enc_trainer_destroy(&etr);
    if (s == PPD_OK && best_val > 1.25 * final_train)
        ppd_log(&sd->logger, "sbi: warning: encoder validation loss %.4g > 1.25 x training loss %.4g: the encoder overfits, "
                "so the flow's context is sharper on training spectra than on new ones (consider flow_rows = 1 or more data)",
                best_val, final_train);
    return s;
}

/* The flow's training rows: all of `tr`, or (flow_rows = 1) only the
   encoder's validation rows; contexts jittered when ctx_noise > 0. *fth /
   *fcx are tr->theta / ctx or fresh copies the caller frees. */
static ppd_status ppd__sbi_flow_rows(const ppd_sbi_model *m, const ppd_sbi_rows *tr, const float *ctx, const ppd_sbi_desc *sd,
                                     int *nf, const float **fth, const float **fcx, float **own_th, float **own_cx, ppd_err *err) {
    int D = m->d, C = m->c, k;
    *nf = tr->n; *fth = tr->theta; *fcx = ctx; *own_th = NULL; *own_cx = NULL;
    if (m->has_encoder && sd->flow_rows == 1) {
        /* only the rows the encoder did not fit */
        ppd_enc_desc ed;
        ppd_enc_train_desc et;
        int *eidx = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)tr->n), ntr = 0;
        ppd_status s;
        ppd__sbi_enc_descs(m, sd, &ed, &et);
        if (!eidx) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: encoder split");
        s = ppd_enc_split(tr->n, et.val_frac == 0.0f ? 0.2f : et.val_frac, et.seed, eidx, &ntr, err);
        if (s == PPD_OK) {
            *nf = tr->n - ntr;
            *own_th = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)*nf * D);
            *own_cx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)*nf * C);
            if (!*own_th || !*own_cx) s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: flow rows");
            for (k = 0; s == PPD_OK && k < *nf; k++) {
                memcpy(*own_th + (size_t)k * D, tr->theta + (size_t)eidx[ntr + k] * D, sizeof(float) * (size_t)D);
                memcpy(*own_cx + (size_t)k * C, ctx + (size_t)eidx[ntr + k] * C, sizeof(float) * (size_t)C);
            }
            *fth = *own_th; *fcx = *own_cx;
        }
        ppd_free(&m->allocator, eidx);
        if (s != PPD_OK) return s;
    }
    if (sd->ctx_noise > 0.0f && *nf > 1) {
        /* jitter a private copy of the contexts: sharper-than-real contexts
           (or a memorising flow) give over-confident posteriors */
        ppd_rng nr;
        int q, n = *nf;
        float *nc = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n * C);
        if (!nc) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: noisy contexts");
        memcpy(nc, *fcx, sizeof(float) * (size_t)n * C);
        ppd_rng_seed(&nr, sd->seed, 0x4e4f4953u /* "NOIS" */);
        for (q = 0; q < C; q++) {
            double mu = 0.0, var = 0.0, sdq;
            for (k = 0; k < n; k++) mu += (double)nc[(size_t)k * C + q];
            mu /= n;
            for (k = 0; k < n; k++) { double e = (double)nc[(size_t)k * C + q] - mu; var += e * e; }
            sdq = sqrt(var / (n - 1));
            for (k = 0; k < n; k++) nc[(size_t)k * C + q] += (float)((double)sd->ctx_noise * sdq * ppd_rng_normal(&nr));
        }
        ppd_free(&m->allocator, *own_cx);
        *own_cx = nc; *fcx = nc;
    }
    return PPD_OK;
}

/* The flow of step 4 (with or without an embedding net): sd->flow with the
   model's sizes, seeds and allocator, in the prior's unconstrained space
   unless sd asks for raw theta (>>flow prior transform). */
static ppd_status ppd__sbi_flow_create(ppd_sbi_model *m, const ppd_sbi_rows *tr, const ppd_sbi_desc *sd, ppd_err *err) {
    ppd_flow_desc fd = sd->flow;
    int *pk;
    ppd_status s;
    fd.d = m->d; fd.c = m->c;
    if (fd.seed == 0) fd.seed = sd->seed ^ 0x464c4f57ull;
    if (!fd.allocator.alloc_fn) fd.allocator = m->allocator;
    if (fd.prior_kind || sd->prior_transform < 0) return ppd_flow_create(&m->flow, &fd, err);
    if (!(pk = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)m->d)))
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: prior");
    s = ppd__sbi_prior(m, sd, tr->n, tr->theta, pk, err);
    fd.prior_kind = pk; fd.prior_lo = m->lo; fd.prior_hi = m->hi;
    if (s == PPD_OK) s = ppd_flow_create(&m->flow, &fd, err);
    ppd_free(&m->allocator, pk);
    return s;
}
static void ppd__sbi_flow_train_defaults(ppd_flow_train_desc *ft, const ppd_sbi_desc *sd) {
    if (ft->seed == 0) ft->seed = sd->seed ^ 0x5452ull;
    if (ft->n_threads == 0) ft->n_threads = sd->n_threads > 0 ? sd->n_threads : 1;
    if (!ft->logger.fn && !ft->logger.progress) ft->logger = sd->logger;
}

static ppd_status ppd__sbi_train_flow(ppd_sbi_model *m, const ppd_sbi_rows *tr, const float *ctx, const ppd_sbi_desc *sd,
                                      ppd__sbi_ck *ck, ppd_sbi_report *rep, ppd_err *err) {
    ppd_flow_train_desc ft = sd->flow_train;
    ppd_flow_trainer ftr;
    const float *fth, *fcx;
    float *own_th = NULL, *own_cx = NULL;
    int nf;
    ppd_status s;
    PPD__TRY(ppd__sbi_flow_create(m, tr, sd, err));
    ppd__sbi_flow_train_defaults(&ft, sd);
    ck->flow_user = ft.on_epoch; ck->flow_user_data = ft.user;
    ft.on_epoch = ppd__sbi_flow_hook; ft.user = ck;
    s = ppd__sbi_flow_rows(m, tr, ctx, sd, &nf, &fth, &fcx, &own_th, &own_cx, err);
    if (s == PPD_OK) {
        ppd_log(&sd->logger, "sbi: training the flow on %d rows (D = %d, context %d, %lu parameters)", nf, m->d, m->c, (unsigned long)m->flow.n_params);
        s = ppd_flow_trainer_create(&ftr, &m->flow, &ft, nf, fth, fcx, err);
        if (s == PPD_OK) {
            if (ck->have && ck->stage == 1) s = ppd_flow_trainer_load(&ftr, &ck->rd, err);
            if (s == PPD_OK) s = ppd_flow_trainer_run(&ftr, err);
            if (s == PPD_OK) s = ck->st;
            ppd_flow_trainer_restore_best(&ftr);
            if (s == PPD_OK && rep) { rep->flow_epochs = ftr.epoch; rep->flow_best_epoch = ftr.best_epoch; rep->flow_best_val = ftr.best_val; }
            ppd_flow_trainer_destroy(&ftr);
        }
    }
    ppd_free(&m->allocator, own_th); ppd_free(&m->allocator, own_cx);
    return s;
}

/* Step 4 with an embedding net: e and the flow created here (the flow as
   in ppd__sbi_train_flow: prior transform, seeds, threads, logger) and
   trained jointly on the rows' x (>>emb). */
static ppd_status ppd__sbi_train_embed(ppd_sbi_model *m, const ppd_sbi_rows *tr, const ppd_sbi_desc *sd,
                                       ppd_sbi_report *rep, ppd_err *err) {
    ppd_emb_desc ed;
    ppd_flow_train_desc ft;
    ppd_emb_fit_report fr;
    ppd_rng er;
    ppd_status s;
    if (!m || !m->names || !tr || !tr->theta || !tr->x)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train_flow: model (from ppd_sbi_split) or rows missing");
    if (m->flow.params || m->has_encoder || m->has_embed || tr->d != m->d || tr->l != m->l)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train_flow: the model already has a flow, an encoder or an embedding net, or the rows do not match it");
    if (sd->ctx_noise > 0.0f || sd->flow_rows)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: an embedding net trains without ctx_noise or flow_rows (they act on fixed contexts)");
    ed = sd->embed;
    ed.n_in = m->l; ed.n_out = m->c;
    if (!ed.allocator.alloc_fn) ed.allocator = m->allocator;
    ppd_rng_seed(&er, sd->seed, 0x454d42u /* "EMB" */);
    PPD__TRY(ppd_emb_create(&m->emb, &ed, &er, err));
    m->has_embed = 1;
    PPD__TRY(ppd__sbi_flow_create(m, tr, sd, err));
    ft = sd->flow_train;
    ppd__sbi_flow_train_defaults(&ft, sd);
    ppd_log(&sd->logger, "sbi: training the flow (%lu parameters) and the embedding net (%s, %lu parameters, x of %d -> context %d) on %d rows",
            (unsigned long)m->flow.n_params, ed.kind == PPD_EMB_MLP ? "MLP" : "CNN", (unsigned long)m->emb.n_params, m->l, m->c, tr->n);
    s = ppd__emb_flow_fit_ck(&m->emb, &m->flow, &ft, tr->n, tr->theta, tr->x, &fr, sd->checkpoint, sd->resume,
                             sd->stop_after_epochs, err);
    if (s == PPD_OK && rep) { rep->flow_epochs = fr.epochs; rep->flow_best_epoch = fr.best_epoch; rep->flow_best_val = fr.best_val; }
    return s;
}

PPD_API ppd_status ppd_sbi_train_encoder(ppd_sbi_model *m, const ppd_sbi_rows *train, const ppd_sbi_desc *desc,
                                         ppd_sbi_report *rep, ppd_err *err) {
    ppd_sbi_desc sd;
    ppd__sbi_ck ck;
    ppd_status s;
    if (!m || !m->names || !train || !train->theta || !train->x)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train_encoder: model (from ppd_sbi_split) or rows missing");
    if (m->has_encoder || m->c != m->d || train->d != m->d || train->l != m->l)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train_encoder: the model already has an encoder, has no_encoder set, or the rows do not match it");
    memset(&sd, 0, sizeof sd);
    if (desc) sd = *desc;
    PPD__TRY(ppd__sbi_ck_open(&ck, m, &sd, err));
    s = ppd__sbi_train_encoder(m, train, &sd, &ck, rep, err);
    ppd__sbi_ck_close(&ck);
    return s;
}

PPD_API ppd_status ppd_sbi_train_flow(ppd_sbi_model *m, const ppd_sbi_rows *train, const float *ctx,
                                      const ppd_sbi_desc *desc, ppd_sbi_report *rep, ppd_err *err) {
    ppd_sbi_desc sd;
    ppd__sbi_ck ck;
    ppd_status s = PPD_OK;
    if (desc && desc->embed.kind != PPD_EMB_NONE) return ppd__sbi_train_embed(m, train, desc, rep, err);
    if (!m || !m->names || !train || !train->theta || !ctx)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train_flow: model (from ppd_sbi_split), rows or contexts missing");
    if (m->flow.params || train->d != m->d || (m->c != m->l && !m->has_encoder))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train_flow: the model already has a flow, or its encoder is not trained, or the rows do not match it");
    memset(&sd, 0, sizeof sd);
    if (desc) sd = *desc;
    PPD__TRY(ppd__sbi_ck_open(&ck, m, &sd, err));
    if (ck.have && ck.stage == 1 && m->has_encoder) {
        /* skip the checkpoint's copy of the encoder: this model has its own */
        ppd_enc tmp;
        s = ppd_enc_deserialize(&tmp, &ck.rd, &m->allocator, err);
        if (s == PPD_OK) ppd_enc_destroy(&tmp);
    }
    if (s == PPD_OK) s = ppd__sbi_train_flow(m, train, ctx, &sd, &ck, rep, err);
    ppd__sbi_ck_close(&ck);
    return s;
}

/* split -> train_encoder -> context (encode) -> train_flow, sharing one
   checkpoint: the steps above, in order, with the epochs of this call
   counted across both trainers. */
PPD_API ppd_status ppd_sbi_train(ppd_sbi_model *m, const ppd_dataset *ds, const ppd_sbi_desc *desc,
                                 ppd_sbi_report *rep, ppd_err *err) {
    ppd_sbi_desc sd;
    ppd_sbi_report rp;
    ppd_sbi_rows tr;
    ppd__sbi_ck ck;
    float *ctx = NULL;
    ppd_status s;
    memset(&sd, 0, sizeof sd);
    if (desc) sd = *desc;
    memset(&rp, 0, sizeof rp);
    memset(&ck, 0, sizeof ck);
    if (!m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: model is NULL");
    s = ppd_sbi_split(m, ds, &sd, &tr, &rp, err);
    if (s != PPD_OK) { if (rep) *rep = rp; return s; }
    if (sd.embed.kind != PPD_EMB_NONE) s = ppd__sbi_train_embed(m, &tr, &sd, &rp, err);
    else {
        s = ppd__sbi_ck_open(&ck, m, &sd, err);
        if (s == PPD_OK) {
            ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)tr.n * m->c);
            if (!ctx) s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: context");
        }
        if (s == PPD_OK && !sd.no_encoder) {
            s = ppd__sbi_train_encoder(m, &tr, &sd, &ck, &rp, err);
            if (s == PPD_OK) s = ppd_sbi_context(m, tr.n, tr.x, ctx, sd.n_threads, err);
        } else if (s == PPD_OK) memcpy(ctx, tr.x, sizeof(float) * (size_t)tr.n * m->l);
        if (s == PPD_OK) s = ppd__sbi_train_flow(m, &tr, ctx, &sd, &ck, &rp, err);
        ppd_free(&m->allocator, ctx);
        ppd__sbi_ck_close(&ck);
    }
    ppd_sbi_rows_free(&tr);
    if (s != PPD_OK) {
        if (m->flow.params == NULL) memset(&m->flow, 0, sizeof m->flow);
        ppd_sbi_destroy(m);
    }
    if (rep) *rep = rp;
    return s;
}

/* ---- file ---- */

PPD_API ppd_status ppd_sbi_serialize(const ppd_sbi_model *m, ppd_buf *b) {
    int j;
    if (!m || !b) return PPD_ERR_INVALID_ARG;
    ppd_buf_put(b, "SBIM", 4);
    ppd_buf_put_u32(b, m->has_embed ? 2u : 1u);
    ppd_buf_put_i32(b, m->d); ppd_buf_put_i32(b, m->l); ppd_buf_put_i32(b, m->c);
    ppd_buf_put_i32(b, m->has_encoder); ppd_buf_put_i32(b, m->truncate);
    ppd_buf_put_u64(b, m->seed);
    for (j = 0; j < m->d; j++) { ppd_buf_put_str(b, m->names[j]); ppd_buf_put_str(b, m->units[j]); }
    for (j = 0; j < m->d; j++) { ppd_buf_put_f64(b, m->lo[j]); ppd_buf_put_f64(b, m->hi[j]); }
    ppd_buf_put_i32(b, m->vgrid ? 1 : 0);
    if (m->vgrid) ppd_buf_put_f32s(b, m->vgrid, (size_t)m->l);
    ppd_buf_put_i32(b, m->meta ? 1 : 0);
    if (m->meta) { ppd_buf_put_u64(b, (uint64_t)strlen(m->meta)); ppd_buf_put(b, m->meta, strlen(m->meta)); }
    ppd_buf_put_i32(b, m->n_test);
    for (j = 0; j < m->n_test; j++) ppd_buf_put_i32(b, m->test_idx[j]);
    if (m->has_encoder) ppd_enc_serialize(&m->enc, b);
    if (m->has_embed) { ppd_buf_put_i32(b, 1); ppd_emb_serialize(&m->emb, b); }
    ppd_flow_serialize(&m->flow, b);
    return ppd_buf_put_u32(b, 0x53424945u);
}

PPD_API ppd_status ppd_sbi_deserialize(ppd_sbi_model *m, ppd_rd *r, const ppd_allocator *a, ppd_err *err) {
    char tag[4];
    uint32_t ver, endm;
    int32_t v[5], has, nt;
    int j;
    ppd_status s;
    if (!m || !r) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_deserialize: NULL argument");
    memset(m, 0, sizeof *m);
    if (a) m->allocator = *a;
    if (!r->err) r->err = err;
#define PPD__SBI_RD(x) do { if ((s = (x)) != PPD_OK) goto fail; } while (0)
    PPD__SBI_RD(ppd_rd_get(r, tag, 4, "model tag"));
    if (memcmp(tag, "SBIM", 4)) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: payload is not an SBI model"); goto fail; }
    PPD__SBI_RD(ppd_rd_u32(r, &ver, "model version"));
    if (ver > PPD__SBI_VERSION) { s = ppd_err_set(err, PPD_ERR_VERSION, "sbi model: version %u, this build reads <= %u", ver, PPD__SBI_VERSION); goto fail; }
    for (j = 0; j < 5; j++) PPD__SBI_RD(ppd_rd_i32(r, &v[j], "model header"));
    m->d = v[0]; m->l = v[1]; m->c = v[2]; m->has_encoder = 0; m->truncate = v[4];
    if (m->d < 1 || m->d > 4096 || m->l < 1 || m->c < 1 || (v[3] != 0 && v[3] != 1)) {
        s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: bad header d = %d, l = %d, c = %d", m->d, m->l, m->c); goto fail;
    }
    PPD__SBI_RD(ppd_rd_u64(r, &m->seed, "seed"));
    PPD__SBI_RD(ppd__sbi_alloc_meta(m, err));
    for (j = 0; j < m->d; j++) {
        PPD__SBI_RD(ppd_rd_str(r, m->names[j], PPD_SBI_NAME, "parameter name"));
        PPD__SBI_RD(ppd_rd_str(r, m->units[j], PPD_SBI_NAME, "parameter unit"));
    }
    for (j = 0; j < m->d; j++) { PPD__SBI_RD(ppd_rd_f64(r, &m->lo[j], "prior lo")); PPD__SBI_RD(ppd_rd_f64(r, &m->hi[j], "prior hi")); }
    PPD__SBI_RD(ppd_rd_i32(r, &has, "grid flag"));
    if (has) {
        if ((size_t)m->l * 4 > r->len - r->pos) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: truncated grid"); goto fail; }
        m->vgrid = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)m->l);
        if (!m->vgrid) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi model: grid"); goto fail; }
        PPD__SBI_RD(ppd_rd_f32s(r, m->vgrid, (size_t)m->l, "velocity grid"));
    }
    PPD__SBI_RD(ppd_rd_i32(r, &has, "meta flag"));
    if (has) {
        uint64_t len;
        PPD__SBI_RD(ppd_rd_u64(r, &len, "meta length"));
        if (len > r->len - r->pos) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: truncated meta text"); goto fail; }
        m->meta = (char *)ppd_malloc(&m->allocator, (size_t)len + 1);
        if (!m->meta) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi model: meta"); goto fail; }
        PPD__SBI_RD(ppd_rd_get(r, m->meta, (size_t)len, "meta text"));
        m->meta[len] = '\0';
    }
    PPD__SBI_RD(ppd_rd_i32(r, &nt, "test count"));
    if (nt < 0 || (size_t)nt * 4 > r->len - r->pos) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: bad test count %d", (int)nt); goto fail; }
    m->n_test = nt;
    m->test_idx = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)(nt > 0 ? nt : 1));
    if (!m->test_idx) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi model: test index"); goto fail; }
    for (j = 0; j < nt; j++) { int32_t t; PPD__SBI_RD(ppd_rd_i32(r, &t, "test index")); m->test_idx[j] = t; }
    if (v[3]) {
        PPD__SBI_RD(ppd_enc_deserialize(&m->enc, r, &m->allocator, err));
        m->has_encoder = 1;
        if (m->enc.d.n_in != m->l || m->enc.d.n_latent != m->c) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: encoder shape does not match"); goto fail; }
    }
    if (ver >= 2) {   /* an embedding net */
        PPD__SBI_RD(ppd_rd_i32(r, &has, "embedding flag"));
        if (has != 1 || v[3]) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: bad embedding flag %d", (int)has); goto fail; }
        PPD__SBI_RD(ppd_emb_deserialize(&m->emb, r, &m->allocator, err));
        m->has_embed = 1;
        if (m->emb.d.n_in != m->l || m->emb.d.n_out != m->c) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: embedding shape does not match"); goto fail; }
    } else if (!v[3] && m->c != m->l) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: context %d != l %d without an encoder", m->c, m->l); goto fail; }
    PPD__SBI_RD(ppd_flow_deserialize(&m->flow, r, &m->allocator, err));
    if (m->flow.d != m->d || m->flow.c != m->c) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: flow shape (%d, %d) does not match (%d, %d)", m->flow.d, m->flow.c, m->d, m->c); goto fail; }
    PPD__SBI_RD(ppd_rd_u32(r, &endm, "end marker"));
    if (endm != 0x53424945u) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: bad end marker"); goto fail; }
#undef PPD__SBI_RD
    return PPD_OK;
fail:
    if (err && err->status == PPD_OK) ppd_err_set(err, s, "sbi model: %s", ppd_status_str(s));
    ppd_sbi_destroy(m);
    return s;
}

static ppd_status ppd__sbi_put(const void *o, ppd_buf *b) { return ppd_sbi_serialize((const ppd_sbi_model *)o, b); }
static ppd_status ppd__sbi_get(void *o, ppd_rd *r, const ppd_allocator *a, ppd_err *err) {
    return ppd_sbi_deserialize((ppd_sbi_model *)o, r, a, err);
}

PPD_API ppd_status ppd_sbi_save(const ppd_sbi_model *m, const char *path, ppd_err *err) {
    if (!m || !path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_save: NULL argument");
    return ppd_io_save_object(path, "MODL", m->has_embed ? 2u : 1u, ppd__sbi_put, m, &m->allocator, err);
}

PPD_API ppd_status ppd_sbi_load(ppd_sbi_model *m, const char *path, const ppd_allocator *a, ppd_err *err) {
    if (!m || !path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_load: NULL argument");
    memset(m, 0, sizeof *m);
    return ppd_io_load_object(path, "MODL", PPD__SBI_VERSION, ppd__sbi_get, m, a, err);
}

/* ---- inference ---- */

static ppd_status ppd__sbi_check_x(const ppd_sbi_model *m, const float *x, ppd_err *err, const char *fn) {
    int j;
    if (!m || !m->flow.params) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: model not trained or loaded", fn);
    if (!x) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: x is NULL", fn);
    for (j = 0; j < m->l; j++)
        if (!isfinite(x[j])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "%s: x[%d] = %g is not finite", fn, j, (double)x[j]);
    return PPD_OK;
}

static int ppd__sbi_in_box(const ppd_sbi_model *m, const float *th) {
    int j;
    for (j = 0; j < m->d; j++) if (!((double)th[j] >= m->lo[j] && (double)th[j] <= m->hi[j])) return 0;
    return 1;
}

/* n samples for one context, rejected outside the box when the model
   truncates; lp (may be NULL) gets the forward-pass log q of each sample,
   the value ppd_sbi_log_prob returns (the sampler's inverse-pass value
   agrees to rounding; ranking and MAP use the forward one). */
static ppd_status ppd__sbi_sample_ctx(const ppd_sbi_model *m, const float *ctx, int n, ppd_rng *rng, float *out,
                                      float *lp, ppd_flow_sample_info *info, int n_threads, ppd_err *err) {
    ppd_flow_support sup;
    memset(&sup, 0, sizeof sup);
    sup.lo = m->lo; sup.hi = m->hi;
    PPD__TRY(ppd_flow_sample(&m->flow, ctx, n, rng, m->truncate ? &sup : NULL, out, NULL, info, n_threads, err));
    if (lp && n > 0) PPD__TRY(ppd_flow_log_prob1(&m->flow, n, out, ctx, lp, n_threads, err));
    return PPD_OK;
}

PPD_API ppd_status ppd_sbi_posterior_sample(const ppd_sbi_model *m, const float *x, int n, ppd_rng *rng,
                                            float *out, float *lp, ppd_flow_sample_info *info, int n_threads, ppd_err *err) {
    float *ctx;
    ppd_status s;
    PPD__TRY(ppd__sbi_check_x(m, x, err, "sbi_posterior_sample"));
    if (n < 0 || (n > 0 && !out) || !rng) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_posterior_sample: n = %d, out/rng must be set", n);
    ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)m->c);
    if (!ctx) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_posterior_sample");
    s = ppd_sbi_context(m, 1, x, ctx, n_threads, err);
    if (s == PPD_OK) s = ppd__sbi_sample_ctx(m, ctx, n, rng, out, lp, info, n_threads, err);
    ppd_free(&m->allocator, ctx);
    return s;
}

PPD_API ppd_status ppd_sbi_log_prob(const ppd_sbi_model *m, const float *x, int n, const float *theta,
                                    float *lp, int n_threads, ppd_err *err) {
    float *ctx;
    ppd_status s;
    int i;
    PPD__TRY(ppd__sbi_check_x(m, x, err, "sbi_log_prob"));
    if (n < 0 || (n > 0 && (!theta || !lp))) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_log_prob: n = %d, theta/lp must be set", n);
    ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)m->c);
    if (!ctx) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_log_prob");
    s = ppd_sbi_context(m, 1, x, ctx, n_threads, err);
    if (s == PPD_OK) s = ppd_flow_log_prob1(&m->flow, n, theta, ctx, lp, n_threads, err);
    for (i = 0; s == PPD_OK && i < n; i++)
        if (m->truncate && !ppd__sbi_in_box(m, theta + (size_t)i * m->d)) lp[i] = -INFINITY;
    ppd_free(&m->allocator, ctx);
    return s;
}

PPD_API ppd_status ppd_sbi_map(const ppd_sbi_model *m, const float *x, int n_samples, int refine,
                               ppd_rng *rng, float *theta, float *lp, int n_threads, ppd_err *err) {
    int D, n, i, j, best = 0, it;
    float *smp = NULL, *lps = NULL, *ctx = NULL, *cur = NULL, *g = NULL, *mm = NULL, *vv = NULL, *psd = NULL, *u = NULL;
    float bestlp;
    ppd_adam opt;
    ppd_status s;
    PPD__TRY(ppd__sbi_check_x(m, x, err, "sbi_map"));
    if (!rng || !theta || refine < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_map: rng/theta NULL or refine = %d < 0", refine);
    D = m->d;
    n = n_samples > 0 ? n_samples : 10000;
    smp = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n * D);
    lps = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n);
    ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)m->c);
    cur = (float *)ppd_calloc(&m->allocator, (size_t)D * 6, sizeof(float));
    if (!smp || !lps || !ctx || !cur) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_map: %d samples", n); goto done; }
    g = cur + D; mm = g + D; vv = mm + D; psd = vv + D; u = psd + D;
    if ((s = ppd_sbi_context(m, 1, x, ctx, n_threads, err)) != PPD_OK) goto done;
    if ((s = ppd__sbi_sample_ctx(m, ctx, n, rng, smp, lps, NULL, n_threads, err)) != PPD_OK) goto done;
    for (i = 1; i < n; i++) if (lps[i] > lps[best]) best = i;
    memcpy(theta, smp + (size_t)best * D, sizeof(float) * (size_t)D);
    bestlp = lps[best];
    /* projected Adam ascent on log q, step 0.01 x the posterior sd: Adam
       (torch defaults, lr 0.01) on u = theta / sd, whose gradient is -g sd */
    for (j = 0; j < D; j++) {
        double a = 0.0, q = 0.0;
        for (i = 0; i < n; i++) a += (double)smp[(size_t)i * D + j];
        a /= n;
        for (i = 0; i < n; i++) { double e = (double)smp[(size_t)i * D + j] - a; q += e * e; }
        psd[j] = (float)(n > 1 ? sqrt(q / (n - 1)) : 1.0);
        if (!(psd[j] > 0.0f)) psd[j] = 1e-6f;
    }
    memcpy(cur, theta, sizeof(float) * (size_t)D);
    {
        ppd_adam_desc od;
        memset(&od, 0, sizeof od);
        od.lr = 0.01f;
        if ((s = ppd_adam_init(&opt, &od, (size_t)D, mm, vv)) != PPD_OK) { s = ppd_err_set(err, s, "sbi_map: %s", opt.err.msg); goto done; }
    }
    for (it = 1; it <= refine; it++) {
        float l;
        if ((s = ppd_flow_grad_theta(&m->flow, 1, cur, ctx, &l, g, err)) != PPD_OK) goto done;
        if (l > bestlp && (!m->truncate || ppd__sbi_in_box(m, cur))) { bestlp = l; memcpy(theta, cur, sizeof(float) * (size_t)D); }
        for (j = 0; j < D; j++) { u[j] = cur[j] / psd[j]; g[j] = isfinite(g[j]) ? -g[j] * psd[j] : 0.0f; }
        if ((s = ppd_adam_step(&opt, u, g, opt.d.lr, opt.d.beta1)) != PPD_OK) { s = ppd_err_set(err, s, "sbi_map: %s", opt.err.msg); goto done; }
        for (j = 0; j < D; j++) {
            cur[j] = u[j] * psd[j];
            if (m->truncate || m->flow.has_tf) { if ((double)cur[j] < m->lo[j]) cur[j] = (float)m->lo[j]; if ((double)cur[j] > m->hi[j]) cur[j] = (float)m->hi[j]; }
        }
    }
    if (refine > 0) {
        float l;
        if ((s = ppd_flow_log_prob1(&m->flow, 1, cur, ctx, &l, 1, err)) != PPD_OK) goto done;
        if (l > bestlp && (!m->truncate || ppd__sbi_in_box(m, cur))) { bestlp = l; memcpy(theta, cur, sizeof(float) * (size_t)D); }
    }
    if (lp) *lp = bestlp;
done:
    ppd_free(&m->allocator, smp); ppd_free(&m->allocator, lps); ppd_free(&m->allocator, ctx); ppd_free(&m->allocator, cur);
    return s;
}

/* ---- calibration over a test set ---- */

/* One case of ppd_sbi_sbc: samples from stream (seed, 0x53424300 + i), then
   the forward log q of the samples and of the truth (ranked together; the
   truth's is -inf outside the box when the model truncates). */
static ppd_status ppd__sbi_sbc_case(const ppd_sbi_model *m, const float *ctx, const float *truth, int N, uint64_t seed,
                                    int i, float *smp, float *lp, double *acceptance, ppd_err *err) {
    ppd_rng r;
    ppd_flow_sample_info info;
    ppd_rng_seed(&r, seed, 0x53424300u + (uint64_t)i);
    memset(&info, 0, sizeof info);
    ppd_err_clear(err);
    PPD__TRY(ppd__sbi_sample_ctx(m, ctx, N, &r, smp, lp, &info, 1, err));
    *acceptance = info.acceptance;
    PPD__TRY(ppd_flow_log_prob1(&m->flow, 1, truth, ctx, lp + N, 1, err));
    if (m->truncate && !ppd__sbi_in_box(m, truth)) lp[N] = -INFINITY;
    return PPD_OK;
}

/* Feed chunk [i0, i0 + nc) of finished cases to the accumulator in case order. */
static ppd_status ppd__sbi_sbc_feed(const ppd_sbi_model *m, const ppd_sbi_sbc_desc *d, int M, const float *theta,
                                    int i0, int nc, int N, const float *smp, const float *lps, const ppd_status *st,
                                    ppd_err *ec, const double *acc, double *dbuf, ppd_sbc *out,
                                    ppd_sbi_sbc_report *rp, ppd_err *err) {
    int c, k, D = m->d, max_skip = d->max_skipped == 0 ? M / 10 : (d->max_skipped < 0 ? 0 : d->max_skipped);
    double *dsmp = dbuf, *dlp = dbuf + (size_t)N * D, *dtru = dlp + N + 1;
    for (c = 0; c < nc; c++) {
        const float *tt = theta + (size_t)(i0 + c) * D;
        if (st[c] != PPD_OK) {
            if (st[c] != PPD_ERR_OUT_OF_PRIOR || rp->n_skipped + 1 > max_skip) {
                ppd_err_set(err, st[c], "sbi_sbc: test case %d: %s", i0 + c, ec[c].msg);
                return st[c];
            }
            rp->n_skipped++;   /* rejection budget spent for one case: skip it, counted */
            ppd_log(&d->logger, "sbi_sbc: test case %d skipped: %s", i0 + c, ec[c].msg);
            continue;
        }
        rp->mean_acceptance += acc[c];
        for (k = 0; k < N * D; k++) dsmp[k] = smp[(size_t)c * N * D + (size_t)k];
        for (k = 0; k <= N; k++) dlp[k] = lps[(size_t)c * (N + 1) + (size_t)k];
        for (k = 0; k < D; k++) dtru[k] = tt[k];
        PPD__TRY(ppd_sbc_add(out, dtru, dsmp, dlp + N, dlp, err));
        rp->n_cases++;
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_sbi_sbc(const ppd_sbi_model *m, int M, const float *theta, const float *x,
                               const ppd_sbi_sbc_desc *desc, ppd_sbc *out, ppd_sbi_sbc_report *rep, ppd_err *err) {
    ppd_sbi_sbc_desc d;
    ppd_sbi_sbc_report rp;
    ppd_sbc_desc sd;
    int N, D, T, chunk, i;
    float *ctx = NULL, *smp = NULL, *lps = NULL;
    double *acc = NULL, *dbuf = NULL;
    ppd_status *st = NULL, s;
    ppd_err *ec = NULL;
    if (!m || !m->flow.params || !theta || !x || !out || M < 2)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_sbc: untrained model, NULL argument or M = %d < 2 cases", M);
    memset(&d, 0, sizeof d);
    if (desc) d = *desc;
    memset(&rp, 0, sizeof rp);
    N = d.n_samples > 0 ? d.n_samples : 1000;
    D = m->d;
    T = d.n_threads > 0 ? d.n_threads : 1;
    if (N < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_sbc: n_samples = %d, need >= 2", N);
    for (i = 0; i < M * D; i++)
        if (!isfinite(theta[i])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "sbi_sbc: theta of case %d is not finite", i / D);
    memset(&sd, 0, sizeof sd);
    sd.n_bins = d.n_bins; sd.seed = d.seed;
    /* TARP's box is the prior's support when it is finite in every
       parameter; an unbounded (e.g. Gaussian) parameter leaves it to the
       per-case standardisation of >>sbc */
    sd.box_lo = m->lo; sd.box_hi = m->hi;
    for (i = 0; i < D; i++)
        if (!isfinite(m->lo[i]) || !isfinite(m->hi[i])) { sd.box_lo = sd.box_hi = NULL; break; }
    sd.allocator = m->allocator;
    PPD__TRY(ppd_sbc_create(out, &sd, D, N, err));
    chunk = 8 * T;
    ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)M * m->c);
    smp = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)chunk * N * D);
    lps = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)chunk * (N + 1));
    acc = (double *)ppd_malloc(&m->allocator, sizeof(double) * (size_t)chunk);
    dbuf = (double *)ppd_malloc(&m->allocator, sizeof(double) * ((size_t)N * D + N + 1 + D));
    st = (ppd_status *)ppd_malloc(&m->allocator, sizeof(ppd_status) * (size_t)chunk);
    ec = (ppd_err *)ppd_malloc(&m->allocator, sizeof(ppd_err) * (size_t)chunk);
    if (!ctx || !smp || !lps || !acc || !dbuf || !st || !ec) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_sbc: %d cases x %d samples", M, N); goto done; }
    /* all contexts in one encoder pass, threads over spectra; then threads over cases */
    if ((s = ppd_sbi_context(m, M, x, ctx, T, err)) != PPD_OK) goto done;
    for (i = 0; i < M; i += chunk) {
        int nc = M - i < chunk ? M - i : chunk, c;
        PPD__OMP(omp parallel for schedule(static) num_threads(T))
        for (c = 0; c < nc; c++)
            st[c] = ppd__sbi_sbc_case(m, ctx + (size_t)(i + c) * m->c, theta + (size_t)(i + c) * D, N, d.seed, i + c,
                                      smp + (size_t)c * N * D, lps + (size_t)c * (N + 1), &acc[c], &ec[c]);
        if ((s = ppd__sbi_sbc_feed(m, &d, M, theta, i, nc, N, smp, lps, st, ec, acc, dbuf, out, &rp, err)) != PPD_OK) goto done;
        ppd_log_progress(&d.logger, "sbc", (long)(i + nc), (long)M, "cases");
    }
    if (rp.n_cases > 0) rp.mean_acceptance /= rp.n_cases;
    s = ppd_sbc_finish(out, err);
done:
    ppd_free(&m->allocator, ctx); ppd_free(&m->allocator, smp); ppd_free(&m->allocator, lps);
    ppd_free(&m->allocator, acc); ppd_free(&m->allocator, dbuf); ppd_free(&m->allocator, st); ppd_free(&m->allocator, ec);
    if (s != PPD_OK) ppd_sbc_destroy(out);
    if (rep) *rep = rp;
    return s;
}

/* ---- the meta.json behind a path ---- */
static ppd_status ppd__sbi_slurp(const char *path, char **meta, ppd_err *err) {
    void *d = NULL;
    size_t n = 0;
    char *s;
    ppd_status st = ppd_io_read_file(path, &d, &n, NULL, err);
    if (st != PPD_OK) return st;
    s = (char *)ppd_malloc(NULL, n + 1);
    if (!s) { ppd_free(NULL, d); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "read_meta: %s", path); }
    if (n) memcpy(s, d, n);
    s[n] = '\0';
    ppd_free(NULL, d);
    if (strlen(s) != n) { ppd_free(NULL, s); return ppd_err_set(err, PPD_ERR_FORMAT, "read_meta: %s holds a NUL byte: not a meta.json", path); }
    *meta = s;
    return PPD_OK;
}
PPD_API ppd_status ppd_sbi_read_meta(const char *path, char **meta, ppd_err *err) {
    char buf[4200];
    size_t n;
    FILE *f;
    ppd_sbi_model m;
    ppd_status st;
    ppd_err e2;
    if (!path || !meta || !*path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "read_meta: NULL or empty path");
    *meta = NULL;
    n = strlen(path);
    if (n > 5 && !strcmp(path + n - 5, ".json")) return ppd__sbi_slurp(path, meta, err);
    if (n + 11 < sizeof buf) {   /* a dataset directory */
        snprintf(buf, sizeof buf, "%s/meta.json", path);
        if ((f = fopen(buf, "rb")) != NULL) { fclose(f); return ppd__sbi_slurp(buf, meta, err); }
    }
    if ((st = ppd_sbi_load(&m, path, NULL, &e2)) != PPD_OK) {
        if (st == PPD_ERR_IO) return ppd_err_set(err, st, "%s", e2.msg);
        return ppd_err_set(err, st, "%s is neither a model file, a meta.json nor a dataset directory: %s", path, e2.msg);
    }
    if (!m.meta) {
        ppd_sbi_destroy(&m);
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model %s stores no meta.json (no grid): train it on `ppdsbi simulate` data", path);
    }
    n = strlen(m.meta);
    *meta = (char *)ppd_malloc(NULL, n + 1);
    if (*meta) memcpy(*meta, m.meta, n + 1);
    ppd_sbi_destroy(&m);
    return *meta ? PPD_OK : ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "read_meta: %s", path);
}

/* =========================================================================
   >>seq (implementation)
   ========================================================================= */

static ppd_status ppd__seq_default_lp(void *user, const double *theta, int d, double *lp) {
    (void)user;
    if (d != PPD_NPARAM) return PPD_ERR_SHAPE;
    return ppd_prior_log_prob(theta, lp, NULL);
}

static int ppd__seq_cmp_float(const void *a, const void *b) {
    float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}

/* lower Cholesky factor of the symmetric (d x d) a in place; 0 if not
   positive definite */
static int ppd__seq_chol(double *a, int d) {
    int i, j, k;
    for (j = 0; j < d; j++) {
        double s = a[j * d + j];
        for (k = 0; k < j; k++) s -= a[j * d + k] * a[j * d + k];
        if (!(s > 0.0)) return 0;
        a[j * d + j] = sqrt(s);
        for (i = j + 1; i < d; i++) {
            double t = a[i * d + j];
            for (k = 0; k < j; k++) t -= a[i * d + k] * a[j * d + k];
            a[i * d + j] = t / a[j * d + j];
        }
        for (k = j + 1; k < d; k++) a[j * d + k] = 0.0;
    }
    return 1;
}

/* u = L^{-1} (theta - mu) */
static void ppd__seq_whiten(const ppd_seq_region *g, const float *th, double *u) {
    int i, k, d = g->d;
    for (i = 0; i < d; i++) {
        double t = (double)th[i] - g->mu[i];
        for (k = 0; k < i; k++) t -= g->L[i * d + k] * u[k];
        u[i] = t / g->L[i * d + i];
    }
}

PPD_API void ppd_seq_region_destroy(ppd_seq_region *g) {
    if (!g) return;
    ppd_free(&g->allocator, g->ctx);
    ppd_free(&g->allocator, g->mu);
    memset(g, 0, sizeof *g);
}

PPD_API ppd_status ppd_seq_region_init(ppd_seq_region *g, const ppd_sbi_model *m, const float *x_obs, double eps,
                                       int n_samples, double margin, ppd_prior_log_prob_fn prior_lp, void *lp_user,
                                       ppd_rng *rng, int n_threads, ppd_err *err) {
    float *smp = NULL, *lp = NULL, *srt = NULL;
    double *u;
    int d, n, i, j, k, n_in = 0, cut;
    ppd_status s = PPD_OK;
    if (!g) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_init: g is NULL");
    memset(g, 0, sizeof *g);
    if (!m || !m->flow.params || !x_obs || !rng)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_init: model (trained), x_obs and rng must be set");
    if (eps < 0.0 || !(eps < 0.5)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_init: eps = %g not in [0, 0.5)", eps);
    if (margin < 0.0 || !isfinite(margin)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_init: margin = %g < 0", margin);
    d = m->d;
    n = n_samples > 0 ? n_samples : 20000;
    if (n < 10 * d + 10) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_init: %d samples, need >= %d for d = %d", n, 10 * d + 10, d);
    g->m = m; g->d = d; g->allocator = m->allocator; g->lp_max = (double)NAN;
    g->ctx = (float *)ppd_malloc(&g->allocator, sizeof(float) * (size_t)m->c);
    g->mu = (double *)ppd_calloc(&g->allocator, (size_t)d * (d + 3), sizeof(double));
    smp = (float *)ppd_malloc(&g->allocator, sizeof(float) * (size_t)n * d);
    lp = (float *)ppd_malloc(&g->allocator, sizeof(float) * (size_t)n * 2);
    if (!g->ctx || !g->mu || !smp || !lp) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "seq_region_init: %d samples", n); goto done; }
    g->L = g->mu + d; g->half = g->L + (size_t)d * d;
    u = g->half + d;
    srt = lp + n;
    if ((s = ppd_sbi_posterior_sample(m, x_obs, n, rng, smp, lp, NULL, n_threads, err)) != PPD_OK) goto done;
    if ((s = ppd_sbi_context(m, 1, x_obs, g->ctx, n_threads, err)) != PPD_OK) goto done;
    /* the eps-quantile of log q: ties and -inf (outside a truncating model's
       box) sort first, so the threshold is the value of sorted row cut */
    memcpy(srt, lp, sizeof(float) * (size_t)n);
    qsort(srt, (size_t)n, sizeof(float), ppd__seq_cmp_float);
    cut = (int)floor(eps * n);
    g->thr = (double)srt[cut];
    if (!isfinite(g->thr)) { s = ppd_err_set(err, PPD_ERR_NOT_FINITE, "seq_region_init: log q threshold %g is not finite", g->thr); goto done; }
    /* mean and covariance of the samples inside the HPR */
    for (i = 0; i < n; i++) {
        if (!((double)lp[i] >= g->thr)) continue;
        for (j = 0; j < d; j++) g->mu[j] += (double)smp[(size_t)i * d + j];
        n_in++;
    }
    for (j = 0; j < d; j++) g->mu[j] /= n_in;
    for (i = 0; i < n; i++) {
        if (!((double)lp[i] >= g->thr)) continue;
        for (j = 0; j < d; j++)
            for (k = 0; k <= j; k++)
                g->L[j * d + k] += ((double)smp[(size_t)i * d + j] - g->mu[j]) * ((double)smp[(size_t)i * d + k] - g->mu[k]);
    }
    for (j = 0; j < d; j++) for (k = 0; k <= j; k++) { g->L[j * d + k] /= n_in - 1; g->L[k * d + j] = g->L[j * d + k]; }
    if (!ppd__seq_chol(g->L, d)) { s = ppd_err_set(err, PPD_ERR_NO_CONVERGE, "seq_region_init: the posterior samples' covariance is singular"); goto done; }
    for (i = 0; i < n; i++) {
        if (!((double)lp[i] >= g->thr)) continue;
        ppd__seq_whiten(g, smp + (size_t)i * d, u);
        for (j = 0; j < d; j++) if (fabs(u[j]) > g->half[j]) g->half[j] = fabs(u[j]);
    }
    g->box_log_vol = 0.0;
    for (j = 0; j < d; j++) { g->half[j] *= 1.0 + margin; g->box_log_vol += log(2.0 * g->half[j]) + log(g->L[j * d + j]); }
    if (prior_lp) {
        double th[64], l, best = -INFINITY;
        if (d > 64) { s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_init: a prior density needs d <= 64, got %d", d); goto done; }
        for (i = 0; i < n; i++) {
            if (!((double)lp[i] >= g->thr)) continue;
            for (j = 0; j < d; j++) th[j] = (double)smp[(size_t)i * d + j];
            if (prior_lp(lp_user, th, d, &l) == PPD_OK && l > best) best = l;
        }
        if (!isfinite(best)) { s = ppd_err_set(err, PPD_ERR_OUT_OF_PRIOR, "seq_region_init: the prior density is zero at every posterior sample"); goto done; }
        g->lp_max = best;
    }
done:
    ppd_free(&g->allocator, smp);
    ppd_free(&g->allocator, lp);
    if (s != PPD_OK) ppd_seq_region_destroy(g);
    return s;
}

PPD_API ppd_status ppd_seq_region_contains(const ppd_seq_region *g, int n, const float *theta, int *in, float *lq,
                                           int n_threads, ppd_err *err) {
    const ppd_sbi_model *m;
    float *buf, *lv;
    int *idx, i, j, k = 0, d;
    double u[64];
    ppd_status s = PPD_OK;
    if (!g || !g->m || !g->ctx) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_contains: region not initialised");
    if (n < 0 || (n > 0 && (!theta || !in))) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_contains: n = %d, theta/in must be set", n);
    if (n == 0) return PPD_OK;
    m = g->m; d = g->d;
    if (d > 64) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_contains: d = %d > 64", d);
    buf = (float *)ppd_malloc(&g->allocator, sizeof(float) * (size_t)n * (d + 1));
    idx = (int *)ppd_malloc(&g->allocator, sizeof(int) * (size_t)n);
    if (!buf || !idx) { ppd_free(&g->allocator, buf); ppd_free(&g->allocator, idx); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "seq_region_contains: %d rows", n); }
    lv = buf + (size_t)n * d;
    /* rows inside the support and the whitened box go to the flow */
    for (i = 0; i < n; i++) {
        const float *t = theta + (size_t)i * d;
        int ok = 1;
        in[i] = 0;
        if (lq) lq[i] = -INFINITY;
        for (j = 0; j < d && ok; j++) ok = isfinite(t[j]) && (double)t[j] >= m->lo[j] && (double)t[j] <= m->hi[j];
        if (ok) { ppd__seq_whiten(g, t, u); for (j = 0; j < d && ok; j++) ok = fabs(u[j]) <= g->half[j]; }
        if (!ok) continue;
        memcpy(buf + (size_t)k * d, t, sizeof(float) * (size_t)d);
        idx[k++] = i;
    }
    if (k > 0) s = ppd_flow_log_prob1(&m->flow, k, buf, g->ctx, lv, n_threads, err);
    for (i = 0; s == PPD_OK && i < k; i++) {
        in[idx[i]] = (double)lv[i] >= g->thr;
        if (lq) lq[idx[i]] = lv[i];
    }
    ppd_free(&g->allocator, buf);
    ppd_free(&g->allocator, idx);
    return s;
}

/* ---- the truncated prior as a ppd_prior_fn for the batch driver ---- */
#define PPD__SEQ_BATCH 128
typedef struct ppd__seq_tp {
    const ppd_seq_region *g;
    int mode;                          /* PPD_SEQ_PRIOR / PPD_SEQ_BOX */
    ppd_prior_fn prior; void *prior_user;
    ppd_prior_log_prob_fn lpf; void *lp_user;
    long max_cand;
    long n_cand, n_acc, n_exceed;      /* summed over rows (atomic) */
} ppd__seq_tp;

/* one candidate into th (d doubles, float-rounded: the stored theta is
   what was tested); 0 if the prior draw failed */
static int ppd__seq_candidate(const ppd__seq_tp *tp, ppd_rng *rng, double *th, int d) {
    const ppd_seq_region *g = tp->g;
    int j, k;
    if (tp->mode == PPD_SEQ_PRIOR) {
        if (tp->prior(tp->prior_user, rng, th, d) != PPD_OK) return 0;
    } else {
        double u[64];
        for (j = 0; j < d; j++) u[j] = (2.0 * ppd_rng_uniform(rng) - 1.0) * g->half[j];
        for (j = 0; j < d; j++) {
            double t = g->mu[j];
            for (k = 0; k <= j; k++) t += g->L[j * d + k] * u[k];
            th[j] = t;
        }
    }
    for (j = 0; j < d; j++) th[j] = (double)(float)th[j];
    return 1;
}

static ppd_status ppd__seq_trunc_prior(void *user, ppd_rng *rng, double *theta, int d) {
    ppd__seq_tp *tp = (ppd__seq_tp *)user;
    float cand[PPD__SEQ_BATCH * 64];
    int in[PPD__SEQ_BATCH], ok[PPD__SEQ_BATCH], b, j;
    double th[64];
    long used = 0, exceed = 0;
    ppd_status s = PPD_ERR_MAX_STEPS;
    if (d != tp->g->d || d > 64) return PPD_ERR_SHAPE;
    while (used < tp->max_cand && s == PPD_ERR_MAX_STEPS) {
        for (b = 0; b < PPD__SEQ_BATCH; b++) {
            ok[b] = ppd__seq_candidate(tp, rng, th, d);
            for (j = 0; j < d; j++) cand[b * d + j] = ok[b] ? (float)th[j] : NAN;
        }
        if (ppd_seq_region_contains(tp->g, PPD__SEQ_BATCH, cand, in, NULL, 1, NULL) != PPD_OK) { s = PPD_ERR_NO_CONVERGE; break; }
        for (b = 0; b < PPD__SEQ_BATCH; b++) {
            used++;
            if (!ok[b] || !in[b]) continue;
            for (j = 0; j < d; j++) theta[j] = (double)cand[b * d + j];
            if (tp->mode == PPD_SEQ_BOX) {   /* flat proposal: keep with p(theta) / p_max */
                double l, a;
                if (tp->lpf(tp->lp_user, theta, d, &l) != PPD_OK || !(l > -(double)INFINITY)) continue;
                a = l - tp->g->lp_max;
                if (a > 0.0) exceed++;
                else if (!(ppd_rng_uniform(rng) < exp(a))) continue;
            }
            s = PPD_OK;
            break;
        }
    }
    PPD__OMP(omp atomic)
    tp->n_cand += used;
    PPD__OMP(omp atomic)
    tp->n_exceed += exceed;
    if (s == PPD_OK) {
        PPD__OMP(omp atomic)
        tp->n_acc += 1;
    }
    return s;
}

/* acceptance of n pilot candidates of one mode */
static ppd_status ppd__seq_pilot(ppd__seq_tp *tp, int n, uint64_t seed, double *acc, ppd_err *err) {
    float *cand;
    int *in, i, j, d = tp->g->d, *ok;
    double th[64], sum = 0.0;
    ppd_rng r;
    ppd_status s;
    cand = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)n * d);
    in = (int *)ppd_malloc(NULL, sizeof(int) * (size_t)n * 2);
    if (!cand || !in) { ppd_free(NULL, cand); ppd_free(NULL, in); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "seq: pilot"); }
    ok = in + n;
    ppd_rng_seed(&r, seed, 0x50494c4fu + (uint64_t)tp->mode);
    for (i = 0; i < n; i++) {
        ok[i] = ppd__seq_candidate(tp, &r, th, d);
        for (j = 0; j < d; j++) cand[(size_t)i * d + j] = ok[i] ? (float)th[j] : NAN;
    }
    s = ppd_seq_region_contains(tp->g, n, cand, in, NULL, 1, err);
    for (i = 0; s == PPD_OK && i < n; i++) {
        double l;
        if (!ok[i] || !in[i]) continue;
        if (tp->mode == PPD_SEQ_PRIOR) { sum += 1.0; continue; }
        for (j = 0; j < d; j++) th[j] = (double)cand[(size_t)i * d + j];
        if (tp->lpf(tp->lp_user, th, d, &l) == PPD_OK && l > -(double)INFINITY) sum += l >= tp->g->lp_max ? 1.0 : exp(l - tp->g->lp_max);
    }
    *acc = sum / n;
    ppd_free(NULL, cand);
    ppd_free(NULL, in);
    return s;
}

static ppd_status ppd__seq_check(const float *x_obs, const ppd_seq_desc *q, ppd_err *err) {
    long n1;
    int j, R = q->n_rounds ? q->n_rounds : 3;
    if (!q->sim) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: desc.sim (the simulator) is NULL");
    if (q->d < 1 || q->l < 1 || q->d > 64) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: d = %d (1..64), l = %d (>= 1)", q->d, q->l);
    if (!q->prior && q->d != PPD_NPARAM) return ppd_err_set(err, PPD_ERR_SHAPE, "seq_train: the default prior needs d = 9, got %d", q->d);
    if (R < 1 || R > PPD_SEQ_MAX_ROUNDS) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: n_rounds = %d, need 1..%d", q->n_rounds, PPD_SEQ_MAX_ROUNDS);
    n1 = q->n_first ? q->n_first : q->n_per_round;
    if (q->n_per_round < 100 || n1 < 100)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: budget too small: %ld first-round and %ld per-round simulations, need >= 100 each", n1, q->n_per_round);
    if (n1 + (long)(R - 1) * q->n_per_round > 2147483647L / (q->l > q->d ? q->l : q->d))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: %ld simulations of length %d do not fit", n1 + (long)(R - 1) * q->n_per_round, q->l);
    if ((q->init_theta == NULL) != (q->init_x == NULL)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: init_theta and init_x go together");
    if (q->eps < 0.0 || !(q->eps < 0.5)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: eps = %g not in [0, 0.5)", q->eps);
    if (q->margin < 0.0 || !isfinite(q->margin)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: margin = %g < 0", q->margin);
    if ((int)q->sampler < 0 || (int)q->sampler > 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: sampler = %d", (int)q->sampler);
    if (q->sampler == PPD_SEQ_BOX && !q->prior_log_prob && q->prior)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: the box sampler needs prior_log_prob for a custom prior");
    if (q->n_samples < 0 || q->max_candidates < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: n_samples = %d, max_candidates = %ld", q->n_samples, q->max_candidates);
    if (!x_obs) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: x_obs is NULL");
    for (j = 0; j < q->l; j++)
        if (!isfinite(x_obs[j])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "seq_train: x_obs[%d] = %g is not finite", j, (double)x_obs[j]);
    if (q->init_x) {
        for (j = 0; j < (int)(n1 * q->d); j++) if (!isfinite(q->init_theta[j])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "seq_train: init_theta[%d] is not finite", j);
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_seq_train(ppd_sbi_model *m, const float *x_obs, const ppd_seq_desc *desc,
                                 float *theta_out, float *x_out, ppd_seq_report *rep, ppd_err *err) {
    ppd_seq_desc q;
    ppd_seq_report rp;
    ppd_batch_desc bd;
    ppd_sbi_report srep;
    ppd_dataset ds;
    float *th = NULL, *xs = NULL;
    long n1, ntot, done;
    int R, r, d, l;
    ppd_status s = PPD_OK;
    if (!m || !desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: NULL argument");
    memset(m, 0, sizeof *m);
    q = *desc;
    PPD__TRY(ppd__seq_check(x_obs, &q, err));
    R = q.n_rounds ? q.n_rounds : 3;
    d = q.d; l = q.l;
    n1 = q.n_first ? q.n_first : q.n_per_round;
    ntot = n1 + (long)(R - 1) * q.n_per_round;
    if (!q.prior) { q.prior = ppd_prior_fn_default; if (!q.prior_log_prob) q.prior_log_prob = ppd__seq_default_lp; }
    if (!q.eps) q.eps = 1e-4;
    if (!q.margin) q.margin = 0.25;
    if (!q.max_candidates) q.max_candidates = 1000000;
    memset(&rp, 0, sizeof rp);
    th = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)ntot * d);
    xs = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)ntot * l);
    if (!th || !xs) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "seq_train: %ld simulations of length %d", ntot, l); goto done; }
    memset(&bd, 0, sizeof bd);
    bd.sim = q.sim; bd.user = q.sim_user; bd.user_per_thread = q.sim_user_per_thread; bd.n_threads = q.n_threads;
    bd.d = d; bd.l = l; bd.seed = q.seed; bd.logger = q.logger;
    for (r = 0, done = 0; r < R; r++) {
        ppd_seq_round *rr = &rp.round[r];
        long nr = r ? q.n_per_round : n1;
        ppd_batch_info bi;
        rr->n_new = nr; rr->prior_mass = (double)NAN; rr->threshold = (double)NAN;
        ppd_log_progress(&q.logger, "tsnpe", r, R, "round %d of %d: %ld simulations", r + 1, R, nr);
        if (r == 0 && q.init_x) {
            memcpy(th, q.init_theta, sizeof(float) * (size_t)nr * d);
            memcpy(xs, q.init_x, sizeof(float) * (size_t)nr * l);
            rr->acceptance = 1.0;
        } else if (r == 0) {
            bd.prior = q.prior; bd.prior_user = q.prior_user; bd.i0 = 0; bd.i1 = nr;
            if ((s = ppd_simulate_batch(&bd, th, xs, &bi, err)) != PPD_OK) goto done;
            rr->acceptance = 1.0;
        } else {
            ppd_seq_region g;
            ppd__seq_tp tp;
            ppd_rng rg;
            double a_prior = 0.0, a_box = 0.0;
            ppd_rng_seed(&rg, q.seed, 0x53455100u + (uint64_t)r);
            if ((s = ppd_seq_region_init(&g, m, x_obs, q.eps, q.n_samples, q.margin, q.prior_log_prob, q.prior_lp_user,
                                         &rg, q.n_threads, err)) != PPD_OK)
                goto done;
            memset(&tp, 0, sizeof tp);
            tp.g = &g; tp.prior = q.prior; tp.prior_user = q.prior_user; tp.lpf = q.prior_log_prob; tp.lp_user = q.prior_lp_user;
            tp.max_cand = q.max_candidates;
            tp.mode = PPD_SEQ_PRIOR;
            s = ppd__seq_pilot(&tp, 4096, q.seed + (uint64_t)r, &a_prior, err);
            rr->prior_mass = a_prior;
            if (s == PPD_OK && q.prior_log_prob && q.sampler != PPD_SEQ_PRIOR) { tp.mode = PPD_SEQ_BOX; s = ppd__seq_pilot(&tp, 4096, q.seed + (uint64_t)r, &a_box, err); }
            tp.mode = q.sampler == PPD_SEQ_AUTO ? (a_box > a_prior ? PPD_SEQ_BOX : PPD_SEQ_PRIOR) : (int)q.sampler;
            if (s == PPD_OK && !(a_prior > 0.0 || a_box > 0.0))
                s = ppd_err_set(err, PPD_ERR_NO_SOLUTION, "seq_train: round %d: no pilot candidate (of 4096 from the prior%s) fell in the truncation region",
                                r + 1, q.prior_log_prob ? " and 4096 from its box" : "");
            if (s == PPD_OK) {
                ppd_log(&q.logger, "tsnpe round %d: region log q >= %.3f, prior mass %.3g, %s sampler (pilot acceptance prior %.3g, box %.3g)",
                        r + 1, g.thr, a_prior, tp.mode == PPD_SEQ_BOX ? "box" : "prior", a_prior, a_box);
                bd.prior = ppd__seq_trunc_prior; bd.prior_user = &tp; bd.i0 = done; bd.i1 = done + nr; bd.max_redraws = 100;
                s = ppd_simulate_batch(&bd, th + (size_t)done * d, xs + (size_t)done * l, &bi, err);
            }
            rr->sampler = tp.mode; rr->threshold = g.thr;
            rr->acceptance = tp.n_cand > 0 ? (double)tp.n_acc / (double)tp.n_cand : (double)NAN;
            rr->bound_exceeded = tp.n_exceed;
            ppd_seq_region_destroy(&g);
            if (s != PPD_OK) goto done;
            ppd_sbi_destroy(m);
        }
        done += nr;
        rr->n_total = done;
        ds.n = (int)done; ds.d = d; ds.l = l; ds.theta = th; ds.x = xs;
        if ((s = ppd_sbi_train(m, &ds, &q.sbi, &srep, err)) != PPD_OK) goto done;
        rr->val_logq = srep.flow_best_val;
        rp.n_rounds = r + 1; rp.n_total = done;
        ppd_log(&q.logger, "tsnpe round %d: %ld simulations (acceptance %.3g), trained on %ld, val log q %.3f", r + 1, nr,
                rr->acceptance, done, rr->val_logq);
    }
    ppd_log_progress(&q.logger, "tsnpe", R, R, "done");
    if (theta_out) memcpy(theta_out, th, sizeof(float) * (size_t)ntot * d);
    if (x_out) memcpy(x_out, xs, sizeof(float) * (size_t)ntot * l);
done:
    if (rep) *rep = rp;
    ppd_free(NULL, th);
    ppd_free(NULL, xs);
    if (s != PPD_OK) ppd_sbi_destroy(m);
    return s;
}

/* =========================================================================
   >>sbc (implementation)
   ========================================================================= */

/* ---- special functions ------------------------------------------------ */

/* Series for P(a,x): x^a e^-x / Gamma(a+1) * sum_n x^n / ((a+1)...(a+n)). */
static double ppd__sbc_gamma_series(double a, double x) {
    double term = 1.0 / a, sum = term, ap = a;
    int n;
    for (n = 0; n < 100000; n++) {
        ap += 1.0;
        term *= x / ap;
        sum += term;
        if (fabs(term) < fabs(sum) * 1e-16) break;
    }
    return sum * exp(-x + a * log(x) - lgamma(a));
}

/* Continued fraction for Q(a,x) (modified Lentz), valid for x > a+1:
   Q = e^-x x^a / Gamma(a) * 1/(x+1-a- 1(1-a)/(x+3-a- 2(2-a)/(x+5-a- ...))). */
static double ppd__sbc_gamma_cf(double a, double x) {
    const double tiny = 1e-300;
    double b = x + 1.0 - a, c = 1.0 / tiny, d = 1.0 / b, h = d;
    int i;
    for (i = 1; i < 100000; i++) {
        double an = -(double)i * ((double)i - a), del;
        b += 2.0;
        d = an * d + b; if (fabs(d) < tiny) d = tiny;
        c = b + an / c; if (fabs(c) < tiny) c = tiny;
        d = 1.0 / d;
        del = d * c;
        h *= del;
        if (fabs(del - 1.0) < 1e-16) break;
    }
    return exp(-x + a * log(x) - lgamma(a)) * h;
}

PPD_API double ppd_sbc_gamma_p(double a, double x) {
    if (!(a > 0.0) || !(x >= 0.0) || !isfinite(a)) return NAN;
    if (x == 0.0) return 0.0;
    if (!isfinite(x)) return 1.0;
    if (x < a + 1.0) return ppd__sbc_gamma_series(a, x);
    return 1.0 - ppd__sbc_gamma_cf(a, x);
}

PPD_API double ppd_sbc_gamma_q(double a, double x) {
    if (!(a > 0.0) || !(x >= 0.0) || !isfinite(a)) return NAN;
    if (x == 0.0) return 1.0;
    if (!isfinite(x)) return 0.0;
    if (x < a + 1.0) return 1.0 - ppd__sbc_gamma_series(a, x);
    return ppd__sbc_gamma_cf(a, x);
}

PPD_API double ppd_sbc_chi2_sf(double x, double dof) {
    if (!(dof > 0.0)) return NAN;
    if (x <= 0.0) return x == 0.0 ? 1.0 : (double)NAN;
    return ppd_sbc_gamma_q(0.5 * dof, 0.5 * x);
}

PPD_API double ppd_sbc_kolmogorov_sf(double t) {
    int k;
    if (t != t) return NAN;
    if (t <= 0.0) return 1.0;
    if (t < 1.18) {
        /* P(K <= t) = sqrt(2 pi)/t sum_k exp(-(2k-1)^2 pi^2 / (8 t^2)) */
        double s = 0.0, w = PPD__PI * PPD__PI / (8.0 * t * t);
        for (k = 1; k < 50; k++) {
            double term = exp(-(double)((2 * k - 1) * (2 * k - 1)) * w);
            s += term;
            if (term < 1e-18 * s) break;
        }
        return 1.0 - sqrt(2.0 * PPD__PI) / t * s;
    } else {
        /* P(K > t) = 2 sum_k (-1)^(k-1) exp(-2 k^2 t^2) */
        double s = 0.0, sign = 1.0;
        for (k = 1; k < 100; k++) {
            double term = exp(-2.0 * (double)k * (double)k * t * t);
            s += sign * term;
            sign = -sign;
            if (term < 1e-18) break;
        }
        s *= 2.0;
        return s < 0.0 ? 0.0 : (s > 1.0 ? 1.0 : s);
    }
}

PPD_API double ppd_sbc_ks_pvalue(double d, double n) {
    double sn;
    if (!(n > 0.0) || !(d >= 0.0)) return NAN;
    sn = sqrt(n);
    return ppd_sbc_kolmogorov_sf((sn + 0.12 + 0.11 / sn) * d);
}

PPD_API int ppd_sbc_binom_quantile(int n, double p, double q) {
    double lp, lq, cdf = 0.0, lgn;
    int k;
    if (n < 0 || !(p >= 0.0 && p <= 1.0) || !(q >= 0.0 && q <= 1.0)) return -1;
    if (p == 0.0 || n == 0) return 0;
    if (p == 1.0) return n;
    lp = log(p); lq = log1p(-p); lgn = lgamma((double)n + 1.0);
    for (k = 0; k <= n; k++) {
        cdf += exp(lgn - lgamma((double)k + 1.0) - lgamma((double)(n - k) + 1.0)
                   + (double)k * lp + (double)(n - k) * lq);
        if (cdf >= q * (1.0 - 1e-12)) return k;
    }
    return n;
}

static int ppd__sbc_cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : (x > y ? 1 : 0);
}

PPD_API double ppd_sbc_ks_uniform(double *x, size_t n) {
    size_t i;
    double d = 0.0;
    if (n == 0 || !x) return NAN;
    qsort(x, n, sizeof *x, ppd__sbc_cmp_double);
    for (i = 0; i < n; i++) {
        double f = x[i] < 0.0 ? 0.0 : (x[i] > 1.0 ? 1.0 : x[i]);
        double lo = f - (double)i / (double)n, hi = (double)(i + 1) / (double)n - f;
        if (lo > d) d = lo;
        if (hi > d) d = hi;
    }
    return d;
}

PPD_API double ppd_sbc_ks_2samp(double *a, size_t na, double *b, size_t nb) {
    size_t i = 0, j = 0;
    double d = 0.0;
    if (!a || !b || na == 0 || nb == 0) return NAN;
    qsort(a, na, sizeof *a, ppd__sbc_cmp_double);
    qsort(b, nb, sizeof *b, ppd__sbc_cmp_double);
    while (i < na && j < nb) {
        double v = a[i] <= b[j] ? a[i] : b[j], diff;
        while (i < na && a[i] <= v) i++;       /* ties: step both ECDFs past v */
        while (j < nb && b[j] <= v) j++;
        diff = fabs((double)i / (double)na - (double)j / (double)nb);
        if (diff > d) d = diff;
    }
    return d;
}

/* ---- accumulator -------------------------------------------------------- */

static void ppd__sbc_free_summaries(ppd_sbc *s) {
    const ppd_allocator *a = &s->allocator;
    ppd_free(a, s->hist_expect); ppd_free(a, s->hist);
    ppd_free(a, s->chi2); ppd_free(a, s->chi2_p); ppd_free(a, s->ks); ppd_free(a, s->ks_p);
    ppd_free(a, s->bias); ppd_free(a, s->disp); ppd_free(a, s->cov_marg); ppd_free(a, s->cov_hpd);
    ppd_free(a, s->tarp_alpha); ppd_free(a, s->tarp_ecp);
    ppd_free(a, s->dap_mean); ppd_free(a, s->dap_std); ppd_free(a, s->prior_mean);
    ppd_free(a, s->prior_std); ppd_free(a, s->dap_ks_p);
    ppd_free(a, s->dap_edges); ppd_free(a, s->prior_hist); ppd_free(a, s->dap_hist);
    s->dap_edges = NULL; s->prior_hist = s->dap_hist = NULL;
    s->hist_expect = NULL; s->hist = NULL; s->chi2 = s->chi2_p = s->ks = s->ks_p = NULL;
    s->bias = s->disp = s->cov_marg = s->cov_hpd = s->tarp_alpha = s->tarp_ecp = NULL;
    s->dap_mean = s->dap_std = s->prior_mean = s->prior_std = s->dap_ks_p = NULL;
}

PPD_API void ppd_sbc_destroy(ppd_sbc *s) {
    const ppd_allocator *a;
    if (!s) return;
    a = &s->allocator;
    ppd__sbc_free_summaries(s);
    ppd_free(a, s->levels); ppd_free(a, s->box_lo); ppd_free(a, s->box_hi);
    ppd_free(a, s->ranks); ppd_free(a, s->pit); ppd_free(a, s->truth); ppd_free(a, s->dap);
    ppd_free(a, s->hpd_f); ppd_free(a, s->tarp_f);
    memset(s, 0, sizeof *s);
}

PPD_API ppd_status ppd_sbc_create(ppd_sbc *s, const ppd_sbc_desc *desc, int D, int N, ppd_err *err) {
    ppd_sbc_desc d;
    int i;
    if (!s) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: s is NULL");
    memset(s, 0, sizeof *s);
    if (desc) d = *desc; else memset(&d, 0, sizeof d);
    if (D < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: D=%d, want >= 1", D);
    if (N < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: N=%d samples, want >= 1", N);
    if (d.n_bins < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: n_bins=%d, want >= 0", d.n_bins);
    if (d.n_tarp < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: n_tarp=%d, want >= 0", d.n_tarp);
    if (d.levels && d.n_levels < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: levels given with n_levels=%d", d.n_levels);
    if (d.levels)
        for (i = 0; i < d.n_levels; i++)
            if (!(d.levels[i] > 0.0 && d.levels[i] < 1.0))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: levels[%d]=%g, want in (0,1)",
                                   i, d.levels[i]);
    if ((d.box_lo == NULL) != (d.box_hi == NULL))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: give both box_lo and box_hi or neither");
    if (d.box_lo)
        for (i = 0; i < D; i++)
            if (!(d.box_hi[i] > d.box_lo[i]) || !isfinite(d.box_lo[i]) || !isfinite(d.box_hi[i]))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: box[%d] = [%g, %g], want lo < hi",
                                   i, d.box_lo[i], d.box_hi[i]);
    s->allocator = d.allocator;
    s->D = D; s->N = N;
    s->B = d.n_bins;
    s->n_tarp = d.n_tarp ? d.n_tarp : 100;
    s->n_levels = d.levels ? d.n_levels : 99;
    s->levels = (double *)ppd_malloc(&s->allocator, sizeof(double) * (size_t)s->n_levels);
    if (!s->levels) goto oom;
    for (i = 0; i < s->n_levels; i++) s->levels[i] = d.levels ? d.levels[i] : (double)(i + 1) / 100.0;
    if (d.box_lo) {
        s->has_box = 1;
        s->box_lo = (double *)ppd_malloc(&s->allocator, sizeof(double) * (size_t)D);
        s->box_hi = (double *)ppd_malloc(&s->allocator, sizeof(double) * (size_t)D);
        if (!s->box_lo || !s->box_hi) goto oom;
        memcpy(s->box_lo, d.box_lo, sizeof(double) * (size_t)D);
        memcpy(s->box_hi, d.box_hi, sizeof(double) * (size_t)D);
    }
    ppd_rng_seed(&s->rng, d.seed, 0x5bc5bc);
    return PPD_OK;
oom:
    ppd_sbc_destroy(s);
    return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbc_create: out of memory");
}

static ppd_status ppd__sbc_grow(ppd_sbc *s) {
    int ncap = s->cap ? 2 * s->cap : 64;
    size_t nd = (size_t)ncap * (size_t)s->D;
    void *p;
#define PPD__SBC_GROW(field, T, count)                                            \
    p = ppd_realloc(&s->allocator, s->field, sizeof(T) * (count));                \
    if (!p) return PPD_ERR_OUT_OF_MEMORY;                                         \
    s->field = (T *)p;
    PPD__SBC_GROW(ranks, int, nd)
    PPD__SBC_GROW(pit, double, nd)
    PPD__SBC_GROW(truth, double, nd)
    PPD__SBC_GROW(dap, double, nd)
    PPD__SBC_GROW(hpd_f, double, (size_t)ncap)
    PPD__SBC_GROW(tarp_f, double, (size_t)ncap)
#undef PPD__SBC_GROW
    s->cap = ncap;
    return PPD_OK;
}

PPD_API ppd_status ppd_sbc_add(ppd_sbc *s, const double *theta_true, const double *samples,
                               const double *logq_true, const double *logq_samples, ppd_err *err) {
    int D, N, j, n, i;
    double *ref, *scale, *shift, dstar = 0.0;
    size_t closer = 0;
    if (!s || !s->levels) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_add: not initialised");
    if (!theta_true || !samples) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_add: theta_true or samples is NULL");
    if ((logq_true == NULL) != (logq_samples == NULL))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_add: give both logq_true and logq_samples or neither");
    D = s->D; N = s->N; i = s->M;
    for (j = 0; j < D; j++)
        if (!isfinite(theta_true[j]))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "sbc_add: case %d theta_true[%d] = %g", i, j, theta_true[j]);
    for (n = 0; n < N; n++)
        for (j = 0; j < D; j++)
            if (!isfinite(samples[(size_t)n * (size_t)D + (size_t)j]))
                return ppd_err_set(err, PPD_ERR_NOT_FINITE, "sbc_add: case %d sample %d parameter %d is %g",
                                   i, n, j, samples[(size_t)n * (size_t)D + (size_t)j]);
    if (logq_true && !(logq_true[0] == logq_true[0]))
        return ppd_err_set(err, PPD_ERR_NOT_FINITE, "sbc_add: case %d logq_true is NaN", i);
    if (s->M == s->cap && ppd__sbc_grow(s) != PPD_OK)
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbc_add: out of memory at case %d", i);

    /* ranks and randomised PIT */
    for (j = 0; j < D; j++) {
        int r = 0;
        double t = theta_true[j];
        for (n = 0; n < N; n++) r += samples[(size_t)n * (size_t)D + (size_t)j] < t;
        s->ranks[(size_t)i * (size_t)D + (size_t)j] = r;
        s->pit[(size_t)i * (size_t)D + (size_t)j] = ((double)r + ppd_rng_uniform(&s->rng)) / (double)(N + 1);
        s->truth[(size_t)i * (size_t)D + (size_t)j] = t;
        s->dap[(size_t)i * (size_t)D + (size_t)j] = samples[j];
    }
    /* joint HPD rank */
    if (logq_true) {
        size_t below = 0;
        for (n = 0; n < N; n++) below += logq_samples[n] < logq_true[0];
        s->hpd_f[i] = (double)below / (double)N;
        s->n_hpd++;
    } else {
        s->hpd_f[i] = NAN;
    }
    /* TARP: normalise, draw a reference, count samples closer than the truth */
    ref = (double *)ppd_malloc(&s->allocator, sizeof(double) * 3 * (size_t)D);
    if (!ref) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbc_add: out of memory at case %d", i);
    scale = ref + D; shift = ref + 2 * D;
    for (j = 0; j < D; j++) {
        if (s->has_box) {
            shift[j] = s->box_lo[j];
            scale[j] = 1.0 / (s->box_hi[j] - s->box_lo[j]);
            ref[j] = ppd_rng_uniform(&s->rng);
        } else {
            /* per-case standardisation by the samples; reference uniform in +-3 sd */
            double m = 0.0, v = 0.0;
            for (n = 0; n < N; n++) m += samples[(size_t)n * (size_t)D + (size_t)j];
            m /= (double)N;
            for (n = 0; n < N; n++) {
                double dd = samples[(size_t)n * (size_t)D + (size_t)j] - m;
                v += dd * dd;
            }
            v = N > 1 ? v / (double)(N - 1) : 0.0;
            shift[j] = m;
            scale[j] = v > 0.0 ? 1.0 / sqrt(v) : 1.0;
            ref[j] = -3.0 + 6.0 * ppd_rng_uniform(&s->rng);
        }
        {
            double dd = (theta_true[j] - shift[j]) * scale[j] - ref[j];
            dstar += dd * dd;
        }
    }
    for (n = 0; n < N; n++) {
        double dist = 0.0;
        for (j = 0; j < D; j++) {
            double dd = (samples[(size_t)n * (size_t)D + (size_t)j] - shift[j]) * scale[j] - ref[j];
            dist += dd * dd;
        }
        closer += dist < dstar;
    }
    s->tarp_f[i] = (double)closer / (double)N;
    ppd_free(&s->allocator, ref);
    s->M++;
    return PPD_OK;
}

PPD_API ppd_status ppd_sbc_coverage(const ppd_sbc *s, int j, double level, double *ecp, ppd_err *err) {
    int i, c = 0, m = 0;
    if (!s || !ecp) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_coverage: NULL argument");
    if (j < -1 || j >= s->D) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_coverage: j=%d, want -1..%d", j, s->D - 1);
    if (!(level >= 0.0 && level <= 1.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_coverage: level=%g, want in [0,1]", level);
    if (s->M < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_coverage: no cases added");
    for (i = 0; i < s->M; i++) {
        if (j >= 0) {
            /* inside the central interval iff |2 r/N - 1| <= level */
            double f = (double)s->ranks[(size_t)i * (size_t)s->D + (size_t)j] / (double)s->N;
            c += fabs(2.0 * f - 1.0) <= level + 1e-12;
            m++;
        } else if (s->hpd_f[i] == s->hpd_f[i]) {
            c += s->hpd_f[i] >= 1.0 - level - 1e-12;
            m++;
        }
    }
    *ecp = m ? (double)c / (double)m : (double)NAN;
    return PPD_OK;
}

static int ppd__sbc_bin(double x, double lo, double w, int B) {
    int b = (int)((x - lo) / w * (double)B);
    return b < 0 ? 0 : (b >= B ? B - 1 : b);   /* the maximum sits on the last edge */
}

/* Histograms of parameter j of the truths and of the first samples on common
   equal bins over both, so that the two can be overlaid and compared. */
static void ppd__sbc_dap_hist(ppd_sbc *s, int j) {
    const int B = PPD_SBC_DAP_BINS;
    size_t D = (size_t)s->D;
    double lo = INFINITY, hi = -INFINITY, w, *e = s->dap_edges + (size_t)j * (size_t)(B + 1);
    int *hp = s->prior_hist + (size_t)j * (size_t)B, *hd = s->dap_hist + (size_t)j * (size_t)B, i, k;
    for (i = 0; i < s->M; i++) {
        double t = s->truth[(size_t)i * D + (size_t)j], d = s->dap[(size_t)i * D + (size_t)j];
        lo = PPD__MIN(lo, PPD__MIN(t, d));
        hi = PPD__MAX(hi, PPD__MAX(t, d));
    }
    /* (nearly) one value: widen so that the edges stay distinct when printed */
    if (!(hi - lo > 1e-6 * (fabs(lo) + fabs(hi)))) {
        double pad = PPD__MAX(fabs(lo), fabs(hi));
        pad = pad > 0.0 ? 1e-3 * pad : 0.5;
        lo -= pad; hi += pad;
    }
    w = hi - lo;
    for (k = 0; k < B; k++) e[k] = lo + w * (double)k / (double)B;
    e[B] = hi;
    for (i = 0; i < s->M; i++) {
        hp[ppd__sbc_bin(s->truth[(size_t)i * D + (size_t)j], lo, w, B)]++;
        hd[ppd__sbc_bin(s->dap[(size_t)i * D + (size_t)j], lo, w, B)]++;
    }
}

PPD_API ppd_status ppd_sbc_finish(ppd_sbc *s, ppd_err *err) {
    int D, M, B, j, i, b, k;
    size_t nb;
    double *tmp = NULL, *tmp2 = NULL;
    const ppd_allocator *a;
    if (!s || !s->levels) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_finish: not initialised");
    if (s->M < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_finish: %d cases, want >= 2", s->M);
    ppd__sbc_free_summaries(s);
    a = &s->allocator;
    D = s->D; M = s->M;
    B = s->B;
    if (B == 0) { B = 20; while (B > 2 && M / B < 5) B--; }
    if (B > s->N + 1) B = s->N + 1;
    if (B < 2) B = 2;
    s->B = B;
    nb = (size_t)D * (size_t)B;
    s->hist_expect = (double *)ppd_calloc(a, (size_t)B, sizeof(double));
    s->hist = (int *)ppd_calloc(a, nb, sizeof(int));
#define PPD__SBC_ALLOC(field, count) s->field = (double *)ppd_calloc(a, (count), sizeof(double));
    PPD__SBC_ALLOC(chi2, (size_t)D) PPD__SBC_ALLOC(chi2_p, (size_t)D) PPD__SBC_ALLOC(ks, (size_t)D)
    PPD__SBC_ALLOC(ks_p, (size_t)D) PPD__SBC_ALLOC(bias, (size_t)D) PPD__SBC_ALLOC(disp, (size_t)D)
    PPD__SBC_ALLOC(cov_marg, (size_t)D * (size_t)s->n_levels) PPD__SBC_ALLOC(cov_hpd, (size_t)s->n_levels)
    PPD__SBC_ALLOC(tarp_alpha, (size_t)s->n_tarp + 1) PPD__SBC_ALLOC(tarp_ecp, (size_t)s->n_tarp + 1)
    PPD__SBC_ALLOC(dap_mean, (size_t)D) PPD__SBC_ALLOC(dap_std, (size_t)D)
    PPD__SBC_ALLOC(prior_mean, (size_t)D) PPD__SBC_ALLOC(prior_std, (size_t)D) PPD__SBC_ALLOC(dap_ks_p, (size_t)D)
#undef PPD__SBC_ALLOC
    s->dap_edges = (double *)ppd_calloc(a, (size_t)D * (PPD_SBC_DAP_BINS + 1), sizeof(double));
    s->prior_hist = (int *)ppd_calloc(a, (size_t)D * PPD_SBC_DAP_BINS, sizeof(int));
    s->dap_hist = (int *)ppd_calloc(a, (size_t)D * PPD_SBC_DAP_BINS, sizeof(int));
    tmp = (double *)ppd_malloc(a, sizeof(double) * (size_t)M);
    tmp2 = (double *)ppd_malloc(a, sizeof(double) * (size_t)M);
    if (!s->hist_expect || !s->hist || !s->chi2 || !s->chi2_p || !s->ks || !s->ks_p || !s->bias || !s->disp ||
        !s->cov_marg || !s->cov_hpd || !s->tarp_alpha || !s->tarp_ecp || !s->dap_mean || !s->dap_std ||
        !s->prior_mean || !s->prior_std || !s->dap_ks_p || !s->dap_edges || !s->prior_hist || !s->dap_hist ||
        !tmp || !tmp2) {
        ppd_free(a, tmp); ppd_free(a, tmp2);
        ppd__sbc_free_summaries(s);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbc_finish: out of memory");
    }
    /* expected count per bin: rank values r in 0..N land in bin r*B/(N+1) */
    for (k = 0; k <= s->N; k++) s->hist_expect[(size_t)k * (size_t)B / (size_t)(s->N + 1)] += 1.0;
    for (b = 0; b < B; b++) s->hist_expect[b] *= (double)M / (double)(s->N + 1);
    s->band_lo = ppd_sbc_binom_quantile(M, 1.0 / (double)B, 0.005);
    s->band_hi = ppd_sbc_binom_quantile(M, 1.0 / (double)B, 0.995);
    s->min_p = 1.0;
    for (j = 0; j < D; j++) {
        double c2 = 0.0, mu = 0.0, var = 0.0, pm = 0.0, pv = 0.0, dm = 0.0, dv = 0.0, dks;
        int *h = s->hist + (size_t)j * (size_t)B;
        for (i = 0; i < M; i++) {
            int r = s->ranks[(size_t)i * (size_t)D + (size_t)j];
            h[(size_t)r * (size_t)B / (size_t)(s->N + 1)]++;
        }
        for (b = 0; b < B; b++) {
            double dd = (double)h[b] - s->hist_expect[b];
            c2 += dd * dd / s->hist_expect[b];
        }
        s->chi2[j] = c2;
        s->chi2_p[j] = ppd_sbc_chi2_sf(c2, (double)(B - 1));
        for (i = 0; i < M; i++) tmp[i] = s->pit[(size_t)i * (size_t)D + (size_t)j];
        for (i = 0; i < M; i++) mu += tmp[i];
        mu /= (double)M;
        for (i = 0; i < M; i++) var += (tmp[i] - mu) * (tmp[i] - mu);
        var /= (double)(M - 1);
        s->bias[j] = mu - 0.5;
        s->disp[j] = 12.0 * var;
        s->ks[j] = ppd_sbc_ks_uniform(tmp, (size_t)M);
        s->ks_p[j] = ppd_sbc_ks_pvalue(s->ks[j], (double)M);
        if (s->chi2_p[j] < s->min_p) s->min_p = s->chi2_p[j];
        if (s->ks_p[j] < s->min_p) s->min_p = s->ks_p[j];
        for (k = 0; k < s->n_levels; k++) {
            double e;
            ppd_sbc_coverage(s, j, s->levels[k], &e, NULL);
            s->cov_marg[(size_t)j * (size_t)s->n_levels + (size_t)k] = e;
        }
        /* data-averaged posterior vs prior (the truths) */
        for (i = 0; i < M; i++) {
            tmp[i] = s->dap[(size_t)i * (size_t)D + (size_t)j];
            tmp2[i] = s->truth[(size_t)i * (size_t)D + (size_t)j];
            dm += tmp[i]; pm += tmp2[i];
        }
        dm /= (double)M; pm /= (double)M;
        for (i = 0; i < M; i++) { dv += (tmp[i] - dm) * (tmp[i] - dm); pv += (tmp2[i] - pm) * (tmp2[i] - pm); }
        s->dap_mean[j] = dm; s->prior_mean[j] = pm;
        s->dap_std[j] = sqrt(dv / (double)(M - 1)); s->prior_std[j] = sqrt(pv / (double)(M - 1));
        dks = ppd_sbc_ks_2samp(tmp, (size_t)M, tmp2, (size_t)M);
        s->dap_ks_p[j] = ppd_sbc_ks_pvalue(dks, 0.5 * (double)M);
        ppd__sbc_dap_hist(s, j);
    }
    for (k = 0; k < s->n_levels; k++) {
        double e = NAN;
        if (s->n_hpd > 0) ppd_sbc_coverage(s, -1, s->levels[k], &e, NULL);
        s->cov_hpd[k] = e;
    }
    /* TARP ECP on alpha = k / n_tarp; ATC over alpha > 1/2 */
    s->tarp_atc = 0.0;
    for (k = 0; k <= s->n_tarp; k++) {
        double al = (double)k / (double)s->n_tarp;
        int c = 0;
        for (i = 0; i < M; i++) c += s->tarp_f[i] < al;
        s->tarp_alpha[k] = al;
        s->tarp_ecp[k] = k == s->n_tarp ? 1.0 : (double)c / (double)M;
        if (al > 0.5) s->tarp_atc += (s->tarp_ecp[k] - al) / (double)s->n_tarp;
    }
    for (i = 0; i < M; i++) tmp[i] = s->tarp_f[i];
    /* f takes values on the 1/N grid: jitter inside the cell so KS has exact size */
    {
        ppd_rng r2;
        ppd_rng_seed(&r2, s->rng.s[0], 0x7a49);
        for (i = 0; i < M; i++) tmp[i] = (tmp[i] * (double)s->N + ppd_rng_uniform(&r2)) / (double)(s->N + 1);
    }
    s->tarp_ks = ppd_sbc_ks_uniform(tmp, (size_t)M);
    s->tarp_ks_p = ppd_sbc_ks_pvalue(s->tarp_ks, (double)M);
    ppd_free(a, tmp); ppd_free(a, tmp2);
    s->finished = 1;
    return PPD_OK;
}

/* ---- JSON --------------------------------------------------------------- */



/* The JSON text goes into a ppd_buf (>>io's text builder). */
typedef ppd_buf ppd__sbc_sb;
#define ppd__sbc_puts(b, str, n) ((void)ppd_buf_puts((b), (str), (n)))
#define ppd__sbc_printf (void)ppd_buf_printf

/* JSON number: NaN/Inf become null. */
static void ppd__sbc_num(ppd__sbc_sb *b, double v) {
    if (isfinite(v)) ppd__sbc_printf(b, "%.10g", v);
    else ppd__sbc_puts(b, "null", 4);
}

static void ppd__sbc_str(ppd__sbc_sb *b, const char *str) {
    const char *c;
    ppd__sbc_puts(b, "\"", 1);
    for (c = str; *c; c++) {
        unsigned char u = (unsigned char)*c;
        if (u == '"' || u == '\\') { char e[2]; e[0] = '\\'; e[1] = (char)u; ppd__sbc_puts(b, e, 2); }
        else if (u < 0x20) ppd__sbc_printf(b, "\\u%04x", (unsigned)u);
        else ppd__sbc_puts(b, c, 1);
    }
    ppd__sbc_puts(b, "\"", 1);
}

static void ppd__sbc_arr(ppd__sbc_sb *b, const double *v, size_t n, size_t stride) {
    size_t i;
    ppd__sbc_puts(b, "[", 1);
    for (i = 0; i < n; i++) {
        if (i) ppd__sbc_puts(b, ",", 1);
        ppd__sbc_num(b, v[i * stride]);
    }
    ppd__sbc_puts(b, "]", 1);
}

static void ppd__sbc_iarr(ppd__sbc_sb *b, const int *v, size_t n, size_t stride) {
    size_t i;
    ppd__sbc_puts(b, "[", 1);
    for (i = 0; i < n; i++) ppd__sbc_printf(b, i ? ",%d" : "%d", v[i * stride]);
    ppd__sbc_puts(b, "]", 1);
}

PPD_API ppd_status ppd_sbc_json(const ppd_sbc *s, const char *const *names, char **json, size_t *len,
                                ppd_err *err) {
    ppd__sbc_sb b;
    int j, k, D;
    if (!s || !json) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_json: NULL argument");
    if (!s->finished) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_json: call ppd_sbc_finish first");
    memset(&b, 0, sizeof b);
    b.allocator = s->allocator;
    D = s->D;
    ppd__sbc_printf(&b, "{\n  \"format\": \"ppdsbi-sbc\", \"version\": 1, \"library\": \"%s\",\n",
                    ppd_version_string());
    ppd__sbc_printf(&b, "  \"n_cases\": %d, \"n_samples\": %d, \"n_params\": %d, \"n_bins\": %d, \"n_hpd\": %d,\n",
                    s->M, s->N, D, s->B, s->n_hpd);
    ppd__sbc_puts(&b, "  \"names\": [", 12);
    for (j = 0; j < D; j++) {
        char tmp[32];
        if (j) ppd__sbc_puts(&b, ",", 1);
        if (names && names[j]) ppd__sbc_str(&b, names[j]);
        else { snprintf(tmp, sizeof tmp, "theta%d", j); ppd__sbc_str(&b, tmp); }
    }
    ppd__sbc_puts(&b, "],\n  \"min_p\": ", 14);
    ppd__sbc_num(&b, s->min_p);
    ppd__sbc_puts(&b, ",\n  \"params\": [\n", 15);
    for (j = 0; j < D; j++) {
        double c68 = NAN, c95 = NAN;
        ppd_sbc_coverage(s, j, 0.68, &c68, NULL);
        ppd_sbc_coverage(s, j, 0.95, &c95, NULL);
        ppd__sbc_puts(&b, "    {\"name\": ", 13);
        if (names && names[j]) ppd__sbc_str(&b, names[j]); else ppd__sbc_printf(&b, "\"theta%d\"", j);
        ppd__sbc_puts(&b, ", \"chi2\": ", 10); ppd__sbc_num(&b, s->chi2[j]);
        ppd__sbc_puts(&b, ", \"chi2_p\": ", 12); ppd__sbc_num(&b, s->chi2_p[j]);
        ppd__sbc_puts(&b, ", \"ks\": ", 8); ppd__sbc_num(&b, s->ks[j]);
        ppd__sbc_puts(&b, ", \"ks_p\": ", 10); ppd__sbc_num(&b, s->ks_p[j]);
        ppd__sbc_puts(&b, ", \"bias\": ", 10); ppd__sbc_num(&b, s->bias[j]);
        ppd__sbc_puts(&b, ", \"dispersion\": ", 16); ppd__sbc_num(&b, s->disp[j]);
        ppd__sbc_puts(&b, ", \"coverage_68\": ", 17); ppd__sbc_num(&b, c68);
        ppd__sbc_puts(&b, ", \"coverage_95\": ", 17); ppd__sbc_num(&b, c95);
        ppd__sbc_puts(&b, ",\n     \"dap_mean\": ", 19); ppd__sbc_num(&b, s->dap_mean[j]);
        ppd__sbc_puts(&b, ", \"dap_std\": ", 13); ppd__sbc_num(&b, s->dap_std[j]);
        ppd__sbc_puts(&b, ", \"prior_mean\": ", 16); ppd__sbc_num(&b, s->prior_mean[j]);
        ppd__sbc_puts(&b, ", \"prior_std\": ", 15); ppd__sbc_num(&b, s->prior_std[j]);
        ppd__sbc_puts(&b, ", \"dap_ks_p\": ", 14); ppd__sbc_num(&b, s->dap_ks_p[j]);
        ppd__sbc_puts(&b, ",\n     \"dap_edges\": ", 20);
        ppd__sbc_arr(&b, s->dap_edges + (size_t)j * (PPD_SBC_DAP_BINS + 1), PPD_SBC_DAP_BINS + 1, 1);
        ppd__sbc_puts(&b, ",\n     \"prior_hist\": ", 21);
        ppd__sbc_iarr(&b, s->prior_hist + (size_t)j * PPD_SBC_DAP_BINS, PPD_SBC_DAP_BINS, 1);
        ppd__sbc_puts(&b, ", \"dap_hist\": ", 14);
        ppd__sbc_iarr(&b, s->dap_hist + (size_t)j * PPD_SBC_DAP_BINS, PPD_SBC_DAP_BINS, 1);
        ppd__sbc_puts(&b, ",\n     \"hist\": ", 15);
        ppd__sbc_iarr(&b, s->hist + (size_t)j * (size_t)s->B, (size_t)s->B, 1);
        ppd__sbc_puts(&b, ",\n     \"coverage\": ", 19);
        ppd__sbc_arr(&b, s->cov_marg + (size_t)j * (size_t)s->n_levels, (size_t)s->n_levels, 1);
        ppd__sbc_puts(&b, j + 1 < D ? "},\n" : "}\n", j + 1 < D ? 3 : 2);
    }
    ppd__sbc_puts(&b, "  ],\n  \"hist_expect\": ", 22);
    ppd__sbc_arr(&b, s->hist_expect, (size_t)s->B, 1);
    ppd__sbc_puts(&b, ",\n  \"hist_band99\": [", 20);
    ppd__sbc_num(&b, s->band_lo); ppd__sbc_puts(&b, ",", 1); ppd__sbc_num(&b, s->band_hi);
    ppd__sbc_puts(&b, "],\n  \"levels\": ", 15);
    ppd__sbc_arr(&b, s->levels, (size_t)s->n_levels, 1);
    ppd__sbc_puts(&b, ",\n  \"coverage_hpd\": ", 20);
    ppd__sbc_arr(&b, s->cov_hpd, (size_t)s->n_levels, 1);
    ppd__sbc_puts(&b, ",\n  \"tarp\": {\"atc\": ", 20); ppd__sbc_num(&b, s->tarp_atc);
    ppd__sbc_puts(&b, ", \"ks\": ", 8); ppd__sbc_num(&b, s->tarp_ks);
    ppd__sbc_puts(&b, ", \"ks_p\": ", 10); ppd__sbc_num(&b, s->tarp_ks_p);
    ppd__sbc_printf(&b, ", \"box\": \"%s\",\n    \"alpha\": ", s->has_box ? "given" : "per-case");
    ppd__sbc_arr(&b, s->tarp_alpha, (size_t)s->n_tarp + 1, 1);
    ppd__sbc_puts(&b, ",\n    \"ecp\": ", 13);
    ppd__sbc_arr(&b, s->tarp_ecp, (size_t)s->n_tarp + 1, 1);
    ppd__sbc_puts(&b, "},\n  \"ranks\": [\n", 16);
    for (k = 0; k < s->M; k++) {
        ppd__sbc_puts(&b, "    ", 4);
        ppd__sbc_iarr(&b, s->ranks + (size_t)k * (size_t)D, (size_t)D, 1);
        ppd__sbc_puts(&b, k + 1 < s->M ? ",\n" : "\n", k + 1 < s->M ? 2 : 1);
    }
    ppd__sbc_puts(&b, "  ]\n}\n", 6);
    if (b.failed) {
        ppd_buf_free(&b);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbc_json: out of memory");
    }
    *json = (char *)b.data;
    if (len) *len = b.len;
    return PPD_OK;
}

PPD_API ppd_status ppd_sbc_write_json(const ppd_sbc *s, const char *const *names, const char *path,
                                      ppd_err *err) {
    char *json = NULL;
    size_t n = 0;
    ppd_status st;
    if (!path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_write_json: path is NULL");
    PPD__TRY(ppd_sbc_json(s, names, &json, &n, err));
    st = ppd_io_write_atomic(path, json, n, err);
    ppd_free(&s->allocator, json);
    return st;
}

/* ---- >>sbc / mcmc: affine-invariant ensemble sampler -------------------- */

/* In-place iterative radix-2 FFT of (re, im), n a power of two; inverse
   without the 1/n factor. twc/tws (n/2): cos/sin(2 pi k / n). */
static void ppd__fft(double *re, double *im, size_t n, int inverse, const double *twc, const double *tws) {
    size_t i, j, len;
    for (i = 1, j = 0; i < n; i++) {
        size_t bit = n >> 1;
        for (; j & bit; bit >>= 1) j ^= bit;
        j ^= bit;
        if (i < j) { double t = re[i]; re[i] = re[j]; re[j] = t; t = im[i]; im[i] = im[j]; im[j] = t; }
    }
    for (len = 2; len <= n; len <<= 1) {
        size_t half = len >> 1, k, stride = n / len;
        for (i = 0; i < n; i += len)
            for (k = 0; k < half; k++) {
                double wr = twc[k * stride], wi = inverse ? tws[k * stride] : -tws[k * stride];
                double ur = re[i + k], ui = im[i + k];
                double vr = re[i + k + half] * wr - im[i + k + half] * wi;
                double vi = re[i + k + half] * wi + im[i + k + half] * wr;
                re[i + k] = ur + vr; im[i + k] = ui + vi;
                re[i + k + half] = ur - vr; im[i + k + half] = ui - vi;
            }
    }
}

PPD_API ppd_status ppd_mcmc_autocorr_time(const double *chain, long n, int W, int d, int j, double c,
                                          double *tau, const ppd_allocator *alloc, ppd_err *err) {
    size_t nf = 1, t, k;
    double *re, *im, *f, *tw, sum;
    long m, win;
    if (!chain || !tau || n < 2 || W < 1 || d < 1 || j < 0 || j >= d)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc autocorr: need chain, n >= 2 (got %ld), W >= 1, 0 <= j < d",
                           n);
    if (c <= 0.0) c = 5.0;
    while (nf < (size_t)n) nf <<= 1;
    nf <<= 1;
    re = (double *)ppd_malloc(alloc, sizeof(double) * nf);
    im = (double *)ppd_malloc(alloc, sizeof(double) * nf);
    f = (double *)ppd_calloc(alloc, (size_t)n, sizeof(double));
    tw = (double *)ppd_malloc(alloc, sizeof(double) * nf);
    if (!re || !im || !f || !tw) {
        ppd_free(alloc, re); ppd_free(alloc, im); ppd_free(alloc, f); ppd_free(alloc, tw);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "mcmc autocorr: %lu-point FFT", (unsigned long)nf);
    }
    for (t = 0; t < nf / 2; t++) {
        tw[t] = cos(2.0 * PPD__PI * (double)t / (double)nf);
        tw[nf / 2 + t] = sin(2.0 * PPD__PI * (double)t / (double)nf);
    }
    for (k = 0; k < (size_t)W; k++) {
        double mu = 0.0, a0;
        for (t = 0; t < (size_t)n; t++) mu += chain[(t * (size_t)W + k) * (size_t)d + (size_t)j];
        mu /= (double)n;
        for (t = 0; t < nf; t++) {
            re[t] = t < (size_t)n ? chain[(t * (size_t)W + k) * (size_t)d + (size_t)j] - mu : 0.0;
            im[t] = 0.0;
        }
        ppd__fft(re, im, nf, 0, tw, tw + nf / 2);
        for (t = 0; t < nf; t++) { re[t] = re[t] * re[t] + im[t] * im[t]; im[t] = 0.0; }
        ppd__fft(re, im, nf, 1, tw, tw + nf / 2);
        a0 = re[0];
        if (!(a0 > 0.0) || !isfinite(a0)) {
            ppd_free(alloc, re); ppd_free(alloc, im); ppd_free(alloc, f); ppd_free(alloc, tw);
            *tau = NAN;
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "mcmc autocorr: walker %lu is constant in parameter %d",
                               (unsigned long)k, j);
        }
        for (t = 0; t < (size_t)n; t++) f[t] += re[t] / a0 / (double)W;
    }
    /* tau(M) = 2 sum_{t=0..M} f(t) - 1; window: smallest M with M >= c tau(M) */
    sum = 0.0; win = n - 1;
    *tau = 0.0;
    for (m = 0; m < n; m++) {
        sum += f[m];
        *tau = 2.0 * sum - 1.0;
        if ((double)m >= c * *tau) { win = m; break; }
    }
    (void)win;
    ppd_free(alloc, re); ppd_free(alloc, im); ppd_free(alloc, f); ppd_free(alloc, tw);
    return PPD_OK;
}

PPD_API void ppd_mcmc_free(ppd_mcmc *ch) {
    if (!ch) return;
    ppd_free(&ch->allocator, ch->chain); ppd_free(&ch->allocator, ch->logp);
    ppd_free(&ch->allocator, ch->acc_walker); ppd_free(&ch->allocator, ch->tau);
    ppd_free(&ch->allocator, ch->n_eff); ppd_free(&ch->allocator, ch->mean);
    ppd_free(&ch->allocator, ch->std); ppd_free(&ch->allocator, ch->mcse);
    ppd_free(&ch->allocator, ch->cov);
    memset(ch, 0, sizeof *ch);
}

static ppd_status ppd__mcmc_eval(const ppd_mcmc_desc *md, void *user, const double *th, double *lp, ppd_err *e) {
    ppd_status s = md->logp(user, th, md->d, lp, e);
    if (s != PPD_OK) { if (e->status == PPD_OK) ppd_err_set(e, s, "mcmc: log density returned %s", ppd_status_str(s)); return s; }
    if (isnan(*lp) || *lp == (double)INFINITY) return ppd_err_set(e, PPD_ERR_NOT_FINITE, "mcmc: log density is %g", *lp);
    return PPD_OK;
}

/* Long because: the affine-invariant stretch move (Goodman & Weare 2010)
   updates the two half-ensembles in turn, each half in one parallel loop
   over walkers that share positions, log densities, per-walker RNG streams
   and per-walker errors; the checks before it and the autocorrelation
   summaries after it (tau, n_eff, MCSE) use the same arrays. */
PPD_API ppd_status ppd_mcmc_run(ppd_mcmc *ch, const ppd_mcmc_desc *desc, ppd_err *err) {
    ppd_mcmc_desc md;
    ppd_allocator *al;
    int W, D, nt, k, j, half, t;
    long step, total, kept = 0;
    double *pos = NULL, *lp = NULL, *prop = NULL;
    long *nacc = NULL, *nind = NULL;   /* nind: independence proposals, accepted (2 W) */
    ppd_rng *rngs = NULL;
    ppd_err *terr = NULL;
    ppd_status st = PPD_OK;
    if (!ch || !desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: NULL argument");
    memset(ch, 0, sizeof *ch);
    md = *desc;
    ch->allocator = md.allocator;
    al = &ch->allocator;
    D = md.d;
    if (D < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: d = %d must be >= 1", D);
    if (!md.logp || !md.init) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: logp and init are required");
    if (md.n_walkers == 0) { md.n_walkers = 2 * D + 2 > 32 ? 2 * D + 2 : 32; }
    W = md.n_walkers;
    if (W < 2 * D || W % 2 || W < 4)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: n_walkers = %d must be even, >= 4 and >= 2 d = %d", W, 2 * D);
    if (md.n_steps == 0) md.n_steps = 2000;
    if (md.n_burn == 0) md.n_burn = md.n_steps / 2;
    if (md.n_burn < 0) md.n_burn = 0;
    if (md.thin == 0) md.thin = 1;
    if (md.a == 0) md.a = 2.0;
    if (md.tau_factor == 0) md.tau_factor = 50.0;
    if (md.window_c == 0) md.window_c = 5.0;
    if (md.n_threads == 0) md.n_threads = 1;
    if (md.n_steps < 2 || md.thin < 1 || md.n_steps / md.thin < 2 || !(md.a > 1.0) || !isfinite(md.a) ||
        !(md.tau_factor > 0) || !(md.window_c > 0) || md.n_threads < 1 || md.n_threads > 1024)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "mcmc: want n_steps >= 2 thin (%ld, thin %d), a > 1 (%g), tau_factor > 0, window_c > 0, "
                           "1..1024 threads (%d)", md.n_steps, md.thin, md.a, md.n_threads);
    if (md.p_indep < 0.0 || !(md.p_indep < 1.0) || (md.p_indep > 0.0 && (!md.q_sample || !md.q_log_prob)))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: p_indep = %g must be in [0, 1), and > 0 needs q_sample and q_log_prob",
                           md.p_indep);
    if (md.n_steps > 100000000L || md.n_burn > 100000000L ||
        (double)(md.n_steps / md.thin) * W * D > 1e9)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: chain of %ld x %d x %d too large", md.n_steps / md.thin, W, D);
    for (k = 0; k < W * D; k++)
        if (!isfinite(md.init[k]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: init of walker %d parameter %d is %g", k / D, k % D,
                               md.init[k]);
    nt = md.n_threads;
    (void)nt;   /* only the OpenMP pragmas read it */
    ch->d = D; ch->n_walkers = W; ch->thin = md.thin; ch->n_steps = md.n_steps; ch->n_burn = md.n_burn;
    ch->n_kept = md.n_steps / md.thin; ch->tau_factor = md.tau_factor;
    pos = (double *)ppd_malloc(al, sizeof(double) * (size_t)W * D);
    prop = (double *)ppd_malloc(al, sizeof(double) * (size_t)W * D);
    lp = (double *)ppd_malloc(al, sizeof(double) * (size_t)W);
    nacc = (long *)ppd_calloc(al, (size_t)W, sizeof(long));
    nind = (long *)ppd_calloc(al, (size_t)W * 2, sizeof(long));
    rngs = (ppd_rng *)ppd_malloc(al, sizeof(ppd_rng) * (size_t)W);
    terr = (ppd_err *)ppd_calloc(al, (size_t)W, sizeof(ppd_err));
    ch->chain = (double *)ppd_malloc(al, sizeof(double) * (size_t)ch->n_kept * W * D);
    ch->logp = (double *)ppd_malloc(al, sizeof(double) * (size_t)ch->n_kept * W);
    ch->acc_walker = (double *)ppd_calloc(al, (size_t)W, sizeof(double));
    ch->tau = (double *)ppd_calloc(al, (size_t)D, sizeof(double));
    ch->n_eff = (double *)ppd_calloc(al, (size_t)D, sizeof(double));
    ch->mean = (double *)ppd_calloc(al, (size_t)D, sizeof(double));
    ch->std = (double *)ppd_calloc(al, (size_t)D, sizeof(double));
    ch->mcse = (double *)ppd_calloc(al, (size_t)D, sizeof(double));
    ch->cov = (double *)ppd_calloc(al, (size_t)D * D, sizeof(double));
    if (!pos || !prop || !lp || !nacc || !nind || !rngs || !terr || !ch->chain || !ch->logp || !ch->acc_walker || !ch->tau ||
        !ch->n_eff || !ch->mean || !ch->std || !ch->mcse || !ch->cov) {
        st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "mcmc: cannot allocate a %ld x %d x %d chain", ch->n_kept, W, D);
        goto fail;
    }
    memcpy(pos, md.init, sizeof(double) * (size_t)W * D);
    for (k = 0; k < W; k++) ppd_rng_seed(&rngs[k], md.seed, (uint64_t)k);
    /* initial log densities */
    PPD__OMP(omp parallel for num_threads(nt) schedule(dynamic, 1) if (nt > 1))
    for (k = 0; k < W; k++) {
        int tid = PPD__THREAD_ID();
        void *u = md.user_per_thread ? md.user_per_thread[tid] : md.user;
        ppd__mcmc_eval(&md, u, pos + (size_t)k * D, &lp[k], &terr[k]);
    }
    for (k = 0; k < W; k++) {
        if (terr[k].status != PPD_OK) { st = ppd_err_set(err, terr[k].status, "mcmc: walker %d start: %s", k, terr[k].msg); goto fail; }
        if (!(lp[k] > -(double)INFINITY)) {
            st = ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: walker %d starts where log p = -inf (outside the support)", k);
            goto fail;
        }
    }
    ch->n_evals = W;
    total = md.n_burn + md.n_steps;
    half = W / 2;
    for (step = 0; step < total; step++) {
        for (t = 0; t < 2; t++) {
            int lo = t * half, other = (1 - t) * half;
            /* proposals first (serial per walker stream; cheap) */
            PPD__OMP(omp parallel for num_threads(nt) schedule(dynamic, 1) if (nt > 1))
            for (k = lo; k < lo + half; k++) {
                int tid = PPD__THREAD_ID(), jj;
                void *u = md.user_per_thread ? md.user_per_thread[tid] : md.user;
                ppd_rng *r = &rngs[k];
                double *y = prop + (size_t)k * D, lnew = -INFINITY, lacc, lhast = 0.0;
                int indep = md.p_indep > 0.0 && ppd_rng_uniform(r) < md.p_indep;
                if (indep) {   /* y ~ q; log Hastings ratio log q(x) - log q(y) */
                    double lqy = 0.0, lqx = 0.0;
                    ppd_status qs = md.q_sample(md.q_user, r, y, D, &lqy);
                    if (qs == PPD_OK) qs = md.q_log_prob(md.q_user, pos + (size_t)k * D, D, &lqx);
                    if (qs != PPD_OK && terr[k].status == PPD_OK) ppd_err_set(&terr[k], qs, "mcmc: the independence proposal returned %s", ppd_status_str(qs));
                    else if (!(lqy > -(double)INFINITY) || !isfinite(lqy) || isnan(lqx))
                        ppd_err_set(&terr[k], PPD_ERR_NOT_FINITE, "mcmc: log q = %g at the proposal, %g at the walker", lqy, lqx);
                    lhast = lqx - lqy;   /* lqx = -inf: the walker sits where q = 0, never left by this kernel */
                    if (step >= md.n_burn) nind[2 * k]++;
                } else {
                    int pj = other + (int)ppd_rng_below(r, (uint64_t)half);
                    double uu = ppd_rng_uniform(r), zz = ((md.a - 1.0) * uu + 1.0);
                    zz = zz * zz / md.a;
                    for (jj = 0; jj < D; jj++)
                        y[jj] = pos[(size_t)pj * D + jj] + zz * (pos[(size_t)k * D + jj] - pos[(size_t)pj * D + jj]);
                    lhast = (double)(D - 1) * log(zz);
                }
                lacc = log(ppd_rng_uniform(r));
                if (terr[k].status == PPD_OK && ppd__mcmc_eval(&md, u, y, &lnew, &terr[k]) == PPD_OK &&
                    lnew > -(double)INFINITY && lhast + lnew - lp[k] > lacc) {
                    memcpy(pos + (size_t)k * D, y, sizeof(double) * (size_t)D);
                    lp[k] = lnew;
                    if (step >= md.n_burn) { nacc[k]++; if (indep) nind[2 * k + 1]++; }
                }
            }
            for (k = lo; k < lo + half; k++)
                if (terr[k].status != PPD_OK) {
                    st = ppd_err_set(err, terr[k].status, "mcmc: step %ld walker %d: %s", step, k, terr[k].msg);
                    goto fail;
                }
        }
        ch->n_evals += W;
        if (step >= md.n_burn && (step - md.n_burn) % md.thin == md.thin - 1 && kept < ch->n_kept) {
            memcpy(ch->chain + (size_t)kept * W * D, pos, sizeof(double) * (size_t)W * D);
            memcpy(ch->logp + (size_t)kept * W, lp, sizeof(double) * (size_t)W);
            kept++;
        }
        if (md.logger.progress && ((step + 1) % 10 == 0 || step + 1 == total)) {
            long a = 0, done = step + 1 - md.n_burn;
            for (k = 0; k < W; k++) a += nacc[k];
            ppd_log_progress(&md.logger, "mcmc", step + 1, total, "%s acceptance %.3f",
                             step < md.n_burn ? "burn-in" : "sampling",
                             done > 0 ? (double)a / ((double)done * W) : 0.0);
        }
    }
    /* summaries */
    {
        double acc = 0.0, n = (double)ch->n_kept * W;
        size_t r, nrow = (size_t)ch->n_kept * W;
        int i2;
        long ni = 0, na = 0;
        for (k = 0; k < W; k++) { ch->acc_walker[k] = (double)nacc[k] / (double)md.n_steps; acc += ch->acc_walker[k]; }
        ch->acceptance = acc / W;
        for (k = 0; k < W; k++) { ni += nind[2 * k]; na += nind[2 * k + 1]; }
        ch->n_indep = ni;
        ch->acceptance_indep = ni > 0 ? (double)na / (double)ni : (double)NAN;
        for (r = 0; r < nrow; r++) for (j = 0; j < D; j++) ch->mean[j] += ch->chain[r * D + j];
        for (j = 0; j < D; j++) ch->mean[j] /= n;
        for (r = 0; r < nrow; r++)
            for (j = 0; j < D; j++)
                for (i2 = 0; i2 <= j; i2++)
                    ch->cov[j * D + i2] += (ch->chain[r * D + j] - ch->mean[j]) * (ch->chain[r * D + i2] - ch->mean[i2]);
        for (j = 0; j < D; j++)
            for (i2 = 0; i2 <= j; i2++) { ch->cov[j * D + i2] /= (n - 1.0); ch->cov[i2 * D + j] = ch->cov[j * D + i2]; }
        ch->tau_max = 0.0;
        ch->converged = 1;
        for (j = 0; j < D; j++) {
            ppd_err e2;
            double tj;
            ch->std[j] = sqrt(ch->cov[j * D + j]);
            if (ppd_mcmc_autocorr_time(ch->chain, ch->n_kept, W, D, j, md.window_c, &tj, al, &e2) != PPD_OK) {
                if (e2.status == PPD_ERR_OUT_OF_MEMORY) { st = ppd_err_set(err, e2.status, "%s", e2.msg); goto fail; }
                tj = NAN;       /* a stuck (constant) walker: infinite tau */
            }
            ch->tau[j] = tj * md.thin;
            if (!(tj > 0.0) || !isfinite(tj)) { ch->converged = 0; ch->n_eff[j] = 0; ch->mcse[j] = NAN; ch->tau_max = INFINITY; continue; }
            if (ch->tau[j] < (double)md.thin) ch->tau[j] = (double)md.thin;   /* thinned: no finer than one row */
            ch->n_eff[j] = (double)W * (double)md.n_steps / ch->tau[j];
            ch->mcse[j] = ch->std[j] / sqrt(ch->n_eff[j]);
            if (ch->tau[j] > ch->tau_max) ch->tau_max = ch->tau[j];
        }
        if (!((double)md.n_steps >= md.tau_factor * ch->tau_max)) ch->converged = 0;
    }
    ppd_free(al, pos); ppd_free(al, prop); ppd_free(al, lp); ppd_free(al, nacc); ppd_free(al, nind); ppd_free(al, rngs); ppd_free(al, terr);
    ppd_err_clear(err);
    return PPD_OK;
fail:
    ppd_free(al, pos); ppd_free(al, prop); ppd_free(al, lp); ppd_free(al, nacc); ppd_free(al, nind); ppd_free(al, rngs); ppd_free(al, terr);
    ppd_mcmc_free(ch);
    return st;
}

/* ---- >>sbc / c2st: classifier two-sample test ---------------------------- */

/* Forward pass of the C2ST MLP on rows X (n, d): logits (n) in *z.
   params [W1 (H,d) | b1 (H) | W2 (H,H) | b2 (H) | W3 (1,H) | b3 (1)]. */
static ppd_status ppd__c2st_forward(ppd_ad_tape *tp, float *p, float *g, float *X, int n, int d, int H,
                                    ppd_tensor **z) {
    ppd_tensor *x, *w1, *b1, *w2, *b2, *w3, *b3, *h1, *a1, *h2, *a2;
    int sx[2], sw1[2], sh[1], sw2[2], sw3[2], s1[1];
    float *o = p;
    sx[0] = n; sx[1] = d; sw1[0] = H; sw1[1] = d; sh[0] = H; sw2[0] = H; sw2[1] = H; sw3[0] = 1; sw3[1] = H; s1[0] = 1;
#define PPD__C2ST_G(off) (g ? g + (off) : NULL)
    ppd_ad_leaf(tp, X, NULL, 2, sx, &x);
    ppd_ad_leaf(tp, o, PPD__C2ST_G(0), 2, sw1, &w1);
    ppd_ad_leaf(tp, o + H * d, PPD__C2ST_G(H * d), 1, sh, &b1);
    ppd_ad_leaf(tp, o + H * d + H, PPD__C2ST_G(H * d + H), 2, sw2, &w2);
    ppd_ad_leaf(tp, o + H * d + H + H * H, PPD__C2ST_G(H * d + H + H * H), 1, sh, &b2);
    ppd_ad_leaf(tp, o + H * d + 2 * H + H * H, PPD__C2ST_G(H * d + 2 * H + H * H), 2, sw3, &w3);
    ppd_ad_leaf(tp, o + H * d + 3 * H + H * H, PPD__C2ST_G(H * d + 3 * H + H * H), 1, s1, &b3);
#undef PPD__C2ST_G
    ppd_ad_linear(tp, x, w1, b1, &h1);
    ppd_ad_relu(tp, h1, &a1);
    ppd_ad_linear(tp, a1, w2, b2, &h2);
    ppd_ad_relu(tp, h2, &a2);
    return ppd_ad_linear(tp, a2, w3, b3, z);
}

/* Long because: k-fold cross-validation of one small MLP classifier on the
   tape, with sklearn's defaults spelled out in place (z-scoring by the
   reference set, Glorot init, Adam, the tol/patience stopping rule, chunked
   no-grad evaluation of the test fold); the fold loop shares the tape, the
   weights and the Adam moments across folds so nothing is reallocated. */
PPD_API ppd_status ppd_c2st(const float *a, long na, const float *b, long nb, int d, const ppd_c2st_desc *desc,
                            double *acc, double *fold_acc, ppd_err *err) {
    ppd_c2st_desc cd;
    const ppd_allocator *al;
    long n, i;
    int H, K, f, j, np;
    float *X = NULL, *Y = NULL, *p = NULL, *g = NULL, *m = NULL, *v = NULL, *bx = NULL, *by = NULL;
    int *perm = NULL, *tr = NULL;
    double *mu = NULL, *sd = NULL, total = 0.0;
    ppd_ad_tape tp;
    ppd_ad_desc ad;
    ppd_rng rng;
    ppd_status st = PPD_OK;
    memset(&tp, 0, sizeof tp);
    if (!a || !b || !acc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "c2st: NULL argument");
    if (desc) cd = *desc; else memset(&cd, 0, sizeof cd);
    al = &cd.allocator;
    if (cd.n_folds == 0) cd.n_folds = 5;
    if (cd.n_hidden == 0) cd.n_hidden = 10 * d;
    if (cd.max_epochs == 0) cd.max_epochs = 1000;
    if (cd.batch == 0) cd.batch = 200;
    if (cd.lr == 0.0f) cd.lr = 1e-3f;
    if (cd.tol == 0.0) cd.tol = 1e-4;
    if (cd.patience == 0) cd.patience = 10;
    if (cd.n_threads == 0) cd.n_threads = 1;
    K = cd.n_folds; H = cd.n_hidden;
    if (d < 1 || d > 10000 || K < 2 || K > 100 || H < 1 || H > 4096 || cd.max_epochs < 1 || cd.batch < 1 ||
        !(cd.lr > 0.0f) || !(cd.tol >= 0.0) || cd.patience < 1 || cd.n_threads < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "c2st: want d >= 1 (%d), 2 <= n_folds <= 100 (%d), n_hidden 1..4096 (%d), max_epochs, batch, "
                           "patience >= 1, lr > 0", d, K, H);
    if (na < K || nb < K || na > 100000000L || nb > 100000000L)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "c2st: samples of %ld and %ld rows; want at least n_folds = %d each",
                           na, nb, K);
    for (i = 0; i < na * d; i++)
        if (!isfinite(a[i])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "c2st: sample a row %ld column %d is %g",
                                                i / d, (int)(i % d), (double)a[i]);
    for (i = 0; i < nb * d; i++)
        if (!isfinite(b[i])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "c2st: sample b row %ld column %d is %g",
                                                i / d, (int)(i % d), (double)b[i]);
    n = na + nb;
    np = H * d + H + H * H + H + H + 1;
    X = (float *)ppd_malloc(al, sizeof(float) * (size_t)n * d);
    Y = (float *)ppd_malloc(al, sizeof(float) * (size_t)n);
    perm = (int *)ppd_malloc(al, sizeof(int) * (size_t)n);
    tr = (int *)ppd_malloc(al, sizeof(int) * (size_t)n);
    p = (float *)ppd_malloc(al, sizeof(float) * (size_t)np);
    g = (float *)ppd_malloc(al, sizeof(float) * (size_t)np);
    m = (float *)ppd_malloc(al, sizeof(float) * (size_t)np);
    v = (float *)ppd_malloc(al, sizeof(float) * (size_t)np);
    bx = (float *)ppd_malloc(al, sizeof(float) * (size_t)(cd.batch > 1024 ? cd.batch : 1024) * d);
    by = (float *)ppd_malloc(al, sizeof(float) * (size_t)cd.batch);
    mu = (double *)ppd_calloc(al, (size_t)d, sizeof(double));
    sd = (double *)ppd_calloc(al, (size_t)d, sizeof(double));
    if (!X || !Y || !perm || !tr || !p || !g || !m || !v || !bx || !by || !mu || !sd) {
        st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "c2st: %ld rows x %d", n, d);
        goto done;
    }
    /* z-score by sample a (the reference), as the sbi benchmark does */
    for (j = 0; j < d; j++) {
        double s = 0.0, s2 = 0.0;
        for (i = 0; i < na; i++) s += (double)a[i * d + j];
        s /= (double)na;
        for (i = 0; i < na; i++) s2 += ((double)a[i * d + j] - s) * ((double)a[i * d + j] - s);
        mu[j] = cd.no_zscore ? 0.0 : s;
        sd[j] = cd.no_zscore ? 1.0 : sqrt(s2 / (double)(na > 1 ? na - 1 : 1));
        if (!(sd[j] > 0.0)) sd[j] = 1.0;    /* a constant column: centred only */
    }
    for (i = 0; i < n; i++) {
        const float *src = i < na ? a + i * d : b + (i - na) * d;
        for (j = 0; j < d; j++) X[i * d + j] = (float)(((double)src[j] - mu[j]) / sd[j]);
        Y[i] = i < na ? 0.0f : 1.0f;
        perm[i] = (int)i;
    }
    ppd_rng_seed(&rng, cd.seed, 0);
    ppd_rng_shuffle(&rng, perm, (size_t)n);
    memset(&ad, 0, sizeof ad);
    ad.n_threads = cd.n_threads;
    ad.arena_bytes = (size_t)(cd.batch > 1024 ? cd.batch : 1024) * (size_t)(d + 4 * H + 8) * sizeof(float) * 6 +
                     ((size_t)np * sizeof(float)) * 2 + ((size_t)1 << 20);
    ad.allocator = cd.allocator;
    if (ppd_ad_tape_create(&tp, &ad) != PPD_OK) { st = ppd_err_set(err, tp.err.status, "c2st: %s", tp.err.msg); goto done; }
    for (f = 0; f < K; f++) {
        long t0 = n * f / K, t1 = n * (f + 1) / K, ntr = 0, correct = 0, bstart;
        int epoch, stall = 0;
        double best = INFINITY;
        ppd_adam opt;
        ppd_adam_desc od;
        ppd_rng fr;
        ppd_rng_seed(&fr, cd.seed, 1000 + (uint64_t)f);
        for (i = 0; i < n; i++) if (i < t0 || i >= t1) tr[ntr++] = perm[i];
        /* Glorot-uniform weights, zero biases (sklearn's MLP initialisation) */
        {
            int off = 0, L, fan[3][2];
            fan[0][0] = d; fan[0][1] = H; fan[1][0] = H; fan[1][1] = H; fan[2][0] = H; fan[2][1] = 1;
            for (L = 0; L < 3; L++) {
                int nw = fan[L][0] * fan[L][1], q;
                double bound = sqrt(6.0 / (double)(fan[L][0] + fan[L][1]));
                for (q = 0; q < nw; q++) p[off + q] = (float)((2.0 * ppd_rng_uniform(&fr) - 1.0) * bound);
                off += nw;
                for (q = 0; q < fan[L][1]; q++) p[off + q] = 0.0f;
                off += fan[L][1];
            }
        }
        memset(&od, 0, sizeof od);
        od.lr = cd.lr;
        if (ppd_adam_init(&opt, &od, (size_t)np, m, v) != PPD_OK) { st = ppd_err_set(err, opt.err.status, "c2st: %s", opt.err.msg); goto done; }
        for (epoch = 0; epoch < cd.max_epochs; epoch++) {
            double loss_sum = 0.0;
            ppd_rng_shuffle(&fr, tr, (size_t)ntr);
            for (bstart = 0; bstart < ntr; bstart += cd.batch) {
                int bn = (int)(ntr - bstart < cd.batch ? ntr - bstart : cd.batch), q, sb[2];
                ppd_tensor *z, *sp, *yt, *zy, *l, *loss;
                for (q = 0; q < bn; q++) {
                    memcpy(bx + (size_t)q * d, X + (size_t)tr[bstart + q] * d, sizeof(float) * (size_t)d);
                    by[q] = Y[tr[bstart + q]];
                }
                ppd_ad_tape_reset(&tp);
                memset(g, 0, sizeof(float) * (size_t)np);
                sb[0] = bn; sb[1] = 1;
                ppd__c2st_forward(&tp, p, g, bx, bn, d, H, &z);
                /* logistic loss with logits: softplus(z) - y z */
                ppd_ad_softplus(&tp, z, &sp);
                ppd_ad_leaf(&tp, by, NULL, 2, sb, &yt);
                ppd_ad_mul(&tp, z, yt, &zy);
                ppd_ad_sub(&tp, sp, zy, &l);
                ppd_ad_mean(&tp, l, &loss);
                if (ppd_ad_backward(&tp, loss) != PPD_OK) {
                    st = ppd_err_set(err, tp.err.status, "c2st: fold %d epoch %d: %s", f, epoch, tp.err.msg); goto done;
                }
                loss_sum += (double)loss->data[0] * bn;
                if (ppd_adam_step(&opt, p, g, cd.lr, opt.d.beta1) != PPD_OK) {
                    st = ppd_err_set(err, opt.err.status, "c2st: fold %d epoch %d: %s", f, epoch, opt.err.msg); goto done;
                }
            }
            loss_sum /= (double)ntr;
            /* sklearn's stopping rule: no improvement by tol for patience epochs */
            if (loss_sum > best - cd.tol) { if (++stall >= cd.patience) break; }
            else stall = 0;
            if (loss_sum < best) best = loss_sum;
        }
        /* test fold, no grad, in chunks */
        ppd_ad_set_no_grad(&tp, 1);
        for (bstart = t0; bstart < t1; bstart += 1024) {
            int bn = (int)(t1 - bstart < 1024 ? t1 - bstart : 1024), q;
            ppd_tensor *z;
            for (q = 0; q < bn; q++) memcpy(bx + (size_t)q * d, X + (size_t)perm[bstart + q] * d, sizeof(float) * (size_t)d);
            ppd_ad_tape_reset(&tp);
            if (ppd__c2st_forward(&tp, p, NULL, bx, bn, d, H, &z) != PPD_OK) {
                st = ppd_err_set(err, tp.err.status, "c2st: fold %d predict: %s", f, tp.err.msg); goto done;
            }
            for (q = 0; q < bn; q++) correct += ((z->data[q] > 0.0f) == (Y[perm[bstart + q]] > 0.5f));
        }
        ppd_ad_set_no_grad(&tp, 0);
        if (fold_acc) fold_acc[f] = (double)correct / (double)(t1 - t0);
        total += (double)correct / (double)(t1 - t0);
        ppd_log_progress(&cd.logger, "c2st", f + 1, K, "fold %d: %d epochs, accuracy %.4f", f, epoch,
                         (double)correct / (double)(t1 - t0));
    }
    *acc = total / K;
    ppd_err_clear(err);
done:
    ppd_ad_tape_destroy(&tp);
    ppd_free(al, X); ppd_free(al, Y); ppd_free(al, perm); ppd_free(al, tr); ppd_free(al, p); ppd_free(al, g);
    ppd_free(al, m); ppd_free(al, v); ppd_free(al, bx); ppd_free(al, by); ppd_free(al, mu); ppd_free(al, sd);
    return st;
}

PPD_API ppd_status ppd_spec_log_post(void *user, const double *theta, int d, double *lp, ppd_err *err) {
    ppd_spec_post *sp = (ppd_spec_post *)user;
    double lpr, chi2 = 0.0;
    ppd_err e2;
    int L, k;
    if (!sp || !sp->model || !sp->work || !sp->x || !sp->xs || !lp || d != PPD_NPARAM)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_log_post: NULL field or d = %d != %d", d, PPD_NPARAM);
    if (!sp->sigma && !(sp->sigma0 > 0.0 && isfinite(sp->sigma0)))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_log_post: sigma0 = %g must be > 0", sp->sigma0);
    sp->n_calls++;
    *lp = -INFINITY;
    for (k = 0; k < d; k++) {
        if (isnan(theta[k])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "spec_log_post: theta[%d] is NaN", k);
        if ((sp->lo && theta[k] < sp->lo[k]) || (sp->hi && theta[k] > sp->hi[k])) return PPD_OK;
    }
    if (ppd_prior_log_prob(theta, &lpr, &e2) != PPD_OK || !(lpr > -(double)INFINITY)) return PPD_OK;
    if (ppd_simulate(sp->model, theta, sp->xs, sp->work, NULL, &e2) != PPD_OK) { sp->n_fail++; return PPD_OK; }
    L = ppd_model_nx(sp->model);
    for (k = 0; k < L; k++) {
        double s = sp->sigma ? sp->sigma[k] : sp->sigma0, r = ((double)sp->x[k] - (double)sp->xs[k]) / s;
        chi2 += r * r;
    }
    if (!isfinite(chi2)) { sp->n_fail++; return PPD_OK; }
    *lp = lpr - 0.5 * chi2;
    return PPD_OK;
}

PPD_API ppd_status ppd_spec_model_from_meta(const char *meta, ppd_model *m, double *lo, double *hi, ppd_err *err) {
    double b[2][PPD_NPARAM], vg[2];
    const char *key[2] = { "lo", "hi" };
    int n, j, q, nv;
    ppd_status st;
    if (!meta || !m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_model_from_meta: NULL argument");
    if (!strstr(meta, "\"ppdsbi-dataset\"")) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta: not a ppdsbi dataset meta.json");
    if (strstr(meta, "\"observation\":"))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta: the dataset has an observation model (LSF, pixel grid, nuisances): "
                           "the exact posterior here covers the built-in simulator on its own grid (d = %d)", PPD_NPARAM);
    if ((st = ppd_model_from_meta_json(meta, m, err)) != PPD_OK) return st;
    for (q = 0; q < 2; q++) {
        if ((st = ppd_io_json_nums(meta, key[q], b[q], PPD_NPARAM, &n, err)) != PPD_OK) return st;
        if (n != PPD_NPARAM) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta: needs %d \"%s\" bounds, has %d", PPD_NPARAM, key[q], n);
    }
    for (j = 0; j < PPD_NPARAM; j++)
        if (!(b[1][j] > b[0][j]) || !isfinite(b[0][j]) || !isfinite(b[1][j]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta: bound %d (%s) has hi %g <= lo %g", j, ppd_param(j)->name, b[1][j], b[0][j]);
    if ((st = ppd_io_json_nums(meta, "velocity_kms", vg, 2, &nv, err)) != PPD_OK) return st;
    if (nv >= 0) {   /* the rebuilt grid must be the dataset's */
        int L = ppd_model_nx(m);
        if (nv != L || nv < 2 || fabs(vg[0] - ppd_model_vbin(m, 0)) > 1e-4 || fabs(vg[1] - ppd_model_vbin(m, 1)) > 1e-4)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta: velocity grid (%d bins from %g) does not match the rebuilt model "
                               "(%d from %g)", nv, nv > 0 ? vg[0] : 0.0, L, ppd_model_vbin(m, 0));
    }
    if (lo) memcpy(lo, b[0], sizeof b[0]);
    if (hi) memcpy(hi, b[1], sizeof b[1]);
    return PPD_OK;
}

PPD_API ppd_status ppd_spec_mcmc(ppd_mcmc *ch, const ppd_model *m, const float *x, const double *sigma, const double *lo,
                                 const double *hi, const ppd_spec_mcmc_desc *desc, ppd_spec_mcmc_info *info, ppd_err *err) {
    ppd_spec_mcmc_desc d;
    ppd_spec_mcmc_info inf;
    ppd_mcmc_desc md;
    ppd_sim_work *works = NULL;
    ppd_spec_post *sps = NULL;
    void **users = NULL;
    double *init = NULL, *cand = NULL, *cand_lp = NULL, width[PPD_NPARAM];
    float *xs = NULL;
    int L, k, j, nt, nw = 0;
    long i, best = -1;
    ppd_status st = PPD_OK;
    if (!ch || !m || !x || !sigma || !desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_mcmc: NULL argument");
    memset(ch, 0, sizeof *ch);
    memset(&inf, 0, sizeof inf);
    inf.start_draw = -1;
    d = *desc;
    if (d.n_walkers == 0) d.n_walkers = 36;
    if (d.n_steps == 0) d.n_steps = 2000;
    if (d.n_burn == 0) d.n_burn = d.n_steps / 2;
    if (d.thin == 0) d.thin = 1;
    if (d.init_draws == 0) d.init_draws = 1000;
    if (d.n_threads == 0) d.n_threads = 1;
    if (d.n_walkers < 2 * PPD_NPARAM || d.n_walkers % 2 || d.n_walkers > 10000 || d.n_steps < 2 || d.n_steps > 10000000L ||
        d.n_burn < -1 || d.n_burn > 10000000L || d.thin < 1 || d.n_steps / d.thin < 2 || d.init_draws < 1 ||
        d.init_draws > 10000000L || d.n_threads < 1 || d.n_threads > 256)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_mcmc: want walkers even 18..10000 (%d), n_steps 2..1e7 (%ld), n_burn "
                           "-1..1e7 (%ld), thin >= 1 with n_steps/thin >= 2 (%d), init_draws 1..1e7 (%ld), threads 1..256 (%d)",
                           d.n_walkers, d.n_steps, d.n_burn, d.thin, d.init_draws, d.n_threads);
    L = ppd_model_nx(m);
    for (k = 0; k < L; k++) {
        if (!isfinite(x[k])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "spec_mcmc: x bin %d is %g, not finite", k, (double)x[k]);
        if (!(sigma[k] > 0) || !isfinite(sigma[k]))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "spec_mcmc: bin %d has noise sd %g; want finite > 0", k, sigma[k]);
    }
    for (j = 0; j < PPD_NPARAM; j++) {
        width[j] = lo && hi ? hi[j] - lo[j] : ppd_param(j)->hi - ppd_param(j)->lo;
        if (!(width[j] > 0) || !isfinite(width[j]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_mcmc: box %d (%s) has hi <= lo", j, ppd_param(j)->name);
    }
    nt = d.n_threads;
    works = (ppd_sim_work *)ppd_calloc(NULL, (size_t)nt, sizeof *works);
    sps = (ppd_spec_post *)ppd_calloc(NULL, (size_t)nt, sizeof *sps);
    users = (void **)ppd_calloc(NULL, (size_t)nt, sizeof *users);
    xs = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)L * nt);
    init = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)d.n_walkers * PPD_NPARAM);
    cand = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)d.init_draws * PPD_NPARAM);
    cand_lp = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)d.init_draws);
    if (!works || !sps || !users || !xs || !init || !cand || !cand_lp) {
        st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "spec_mcmc: %ld start draws, %d walkers", d.init_draws, d.n_walkers);
        goto done;
    }
    for (nw = 0; nw < nt; nw++) {
        if ((st = ppd_sim_work_create(&works[nw], m, err)) != PPD_OK) goto done;
        sps[nw].model = m; sps[nw].work = &works[nw]; sps[nw].x = x; sps[nw].sigma = sigma;
        sps[nw].lo = lo; sps[nw].hi = hi; sps[nw].xs = xs + (size_t)nw * L;
        users[nw] = &sps[nw];
    }
    /* 1. the start: the best of init_draws prior draws (one stream per draw) */
    PPD__OMP(omp parallel for num_threads(nt) schedule(dynamic, 4) if (nt > 1))
    for (i = 0; i < d.init_draws; i++) {
        int tid = PPD__THREAD_ID();
        ppd_rng r;
        ppd_err e2;
        ppd_rng_seed(&r, d.seed, 1000000000ULL + (uint64_t)i);
        ppd_prior_sample(&r, cand + i * PPD_NPARAM);
        if (ppd_spec_log_post(&sps[tid], cand + i * PPD_NPARAM, PPD_NPARAM, &cand_lp[i], &e2) != PPD_OK) cand_lp[i] = -INFINITY;
        if (tid == 0 && i % 16 == 0) ppd_log_progress(&d.logger, "mcmc start", i, d.init_draws, "");
    }
    ppd_log_progress(&d.logger, "mcmc start", d.init_draws, d.init_draws, "");
    for (i = 0; i < d.init_draws; i++) if (cand_lp[i] > -(double)INFINITY && (best < 0 || cand_lp[i] > cand_lp[best])) best = i;
    if (best < 0) {
        st = ppd_err_set(err, PPD_ERR_NO_SOLUTION, "spec_mcmc: none of %ld prior draws gives a spectrum (all outside the box or no "
                         "solution)", d.init_draws);
        goto done;
    }
    inf.start_draw = best;
    inf.start_logp = cand_lp[best];
    {   /* 2. the walkers: a small ball around it */
        ppd_rng r;
        ppd_rng_seed(&r, d.seed, 2000000000ULL);
        for (k = 0; k < d.n_walkers; k++) {
            int tries = 0;
            double lpk = -INFINITY;
            ppd_err e2;
            double *w = init + (size_t)k * PPD_NPARAM;
            do {
                for (j = 0; j < PPD_NPARAM; j++) w[j] = cand[best * PPD_NPARAM + j] + 1e-3 * width[j] * ppd_rng_normal(&r);
                if (ppd_spec_log_post(&sps[0], w, PPD_NPARAM, &lpk, &e2) != PPD_OK) lpk = -INFINITY;
            } while (!(lpk > -(double)INFINITY) && ++tries < 100);
            if (!(lpk > -(double)INFINITY)) memcpy(w, cand + best * PPD_NPARAM, sizeof(double) * PPD_NPARAM);
        }
    }
    /* 3. the chain */
    memset(&md, 0, sizeof md);
    md.d = PPD_NPARAM; md.n_walkers = d.n_walkers; md.n_steps = d.n_steps; md.n_burn = d.n_burn; md.thin = d.thin;
    md.init = init; md.logp = ppd_spec_log_post; md.user_per_thread = users; md.n_threads = nt;
    md.seed = d.seed; md.logger = d.logger;
    st = ppd_mcmc_run(ch, &md, err);
done:
    for (k = 0; k < nw; k++) { inf.n_calls += sps[k].n_calls; inf.n_fail += sps[k].n_fail; ppd_sim_work_destroy(&works[k]); }
    if (info) *info = inf;
    ppd_free(NULL, works); ppd_free(NULL, sps); ppd_free(NULL, users); ppd_free(NULL, xs);
    ppd_free(NULL, init); ppd_free(NULL, cand); ppd_free(NULL, cand_lp);
    return st;
}

#ifndef PPD_NO_PLOT   /* the whole >>plot section is optional */
/* =========================================================================
   >>plot (implementation)
   ========================================================================= */

static const char *const ppd__plot_palette[] = {
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"
};
/* A colour goes into an attribute unescaped, so anything that could break
   the markup falls back to the palette. */
static const char *ppd__plot_color(const char *c, int k) {
    const char *q;
    if (!c || !*c || strlen(c) > 40) return ppd__plot_palette[k & 7];
    for (q = c; *q; q++)
        if (*q == '<' || *q == '>' || *q == '&' || *q == '"' || *q == '\'' || (unsigned char)*q < 0x20)
            return ppd__plot_palette[k & 7];
    return c;
}
#define PPD__PLOT_COLOR(st, k) ppd__plot_color((st) ? (st)->color : NULL, (k))

/* ---- document ------------------------------------------------------------ */

static void ppd__svg_put(ppd_svg *svg, const char *s, size_t n) {
    if (!svg || svg->failed) return;
    if (svg->len + n + 1 > svg->cap) {
        size_t nc = svg->cap ? svg->cap : 16384;
        char *q;
        while (nc < svg->len + n + 1) nc *= 2;
        q = (char *)ppd_realloc(&svg->allocator, svg->buf, nc);
        if (!q) { svg->failed = 1; return; }
        svg->buf = q; svg->cap = nc;
    }
    memcpy(svg->buf + svg->len, s, n);
    svg->len += n;
    svg->buf[svg->len] = '\0';
}

static void ppd__svg_vprintf(ppd_svg *svg, const char *fmt, va_list ap) {
    char tmp[1024];
    int n;
    va_list ap2;
    va_copy(ap2, ap);
    n = vsnprintf(tmp, sizeof tmp, fmt, ap2);
    va_end(ap2);
    if (n < 0) { svg->failed = 1; return; }
    if ((size_t)n < sizeof tmp) { ppd__svg_put(svg, tmp, (size_t)n); return; }
    {
        char *big = (char *)ppd_malloc(&svg->allocator, (size_t)n + 1);
        if (!big) { svg->failed = 1; return; }
        vsnprintf(big, (size_t)n + 1, fmt, ap);
        ppd__svg_put(svg, big, (size_t)n);
        ppd_free(&svg->allocator, big);
    }
}

PPD_API void ppd_svg_rawf(ppd_svg *svg, const char *fmt, ...) {
    va_list ap;
    if (!svg || svg->failed) return;
    va_start(ap, fmt);
    ppd__svg_vprintf(svg, fmt, ap);
    va_end(ap);
}

PPD_API size_t ppd_svg_escape(const char *in, char *out, size_t cap) {
    size_t need = 0, w = 0;
    int full = 0;
    const char *c;
    if (!in) in = "";
    for (c = in; *c; c++) {
        const char *rep = NULL;
        char one[2];
        size_t rl;
        switch (*c) {
        case '&': rep = "&amp;"; break;
        case '<': rep = "&lt;"; break;
        case '>': rep = "&gt;"; break;
        case '"': rep = "&quot;"; break;
        case '\'': rep = "&apos;"; break;
        default:
            /* control characters other than tab/newline are not allowed in XML 1.0 */
            if ((unsigned char)*c < 0x20 && *c != '\t' && *c != '\n') rep = " ";
            break;
        }
        if (!rep) { one[0] = *c; one[1] = '\0'; rep = one; }
        rl = strlen(rep);
        /* stop writing once something does not fit: never a partial entity */
        if (out && !full && w + rl < cap) { memcpy(out + w, rep, rl); w += rl; }
        else full = 1;
        need += rl;
    }
    if (out && cap > 0) out[w] = '\0';
    return need;
}

static void ppd__svg_put_escaped(ppd_svg *svg, const char *text) {
    char small[512];
    size_t need = ppd_svg_escape(text, small, sizeof small);
    if (need < sizeof small) { ppd__svg_put(svg, small, need); return; }
    {
        char *big = (char *)ppd_malloc(&svg->allocator, need + 1);
        if (!big) { svg->failed = 1; return; }
        ppd_svg_escape(text, big, need + 1);
        ppd__svg_put(svg, big, need);
        ppd_free(&svg->allocator, big);
    }
}

PPD_API ppd_status ppd_svg_begin(ppd_svg *svg, double width, double height, const ppd_allocator *a, ppd_err *err) {
    if (!svg) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "svg_begin: svg is NULL");
    memset(svg, 0, sizeof *svg);
    if (!(width > 0 && height > 0 && width < 1e6 && height < 1e6))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "svg_begin: size %g x %g px, want positive", width, height);
    if (a) svg->allocator = *a;
    svg->width = width; svg->height = height;
    ppd_svg_rawf(svg, "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
                 "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%.0f\" height=\"%.0f\" "
                 "viewBox=\"0 0 %.0f %.0f\" font-family=\"DejaVu Sans, Helvetica, Arial, sans-serif\">\n"
                 "<rect x=\"0\" y=\"0\" width=\"%.0f\" height=\"%.0f\" fill=\"white\"/>\n",
                 width, height, width, height, width, height);
    if (svg->failed) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "svg_begin: out of memory");
    return PPD_OK;
}

PPD_API void ppd_svg_text(ppd_svg *svg, double x, double y, const char *text, double size, const char *anchor,
                          double rotate, const char *color) {
    if (!svg || !text || svg->failed) return;
    if (size <= 0) size = 11;
    ppd_svg_rawf(svg, "<text x=\"%.2f\" y=\"%.2f\" font-size=\"%.1f\" fill=\"%s\"", x, y, size,
                 color ? ppd__plot_color(color, 0) : "#222");
    if (anchor && (!strcmp(anchor, "start") || !strcmp(anchor, "middle") || !strcmp(anchor, "end")))
        ppd_svg_rawf(svg, " text-anchor=\"%s\"", anchor);
    if (rotate != 0.0) ppd_svg_rawf(svg, " transform=\"rotate(%.1f %.2f %.2f)\"", rotate, x, y);
    ppd__svg_put(svg, ">", 1);
    ppd__svg_put_escaped(svg, text);
    ppd__svg_put(svg, "</text>\n", 8);
}

PPD_API ppd_status ppd_svg_end(ppd_svg *svg, ppd_err *err) {
    if (!svg) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "svg_end: svg is NULL");
    if (!svg->closed) { ppd__svg_put(svg, "</svg>\n", 7); svg->closed = 1; }
    if (svg->failed) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "svg: out of memory while building the document");
    return PPD_OK;
}

PPD_API ppd_status ppd_svg_save(ppd_svg *svg, const char *path, ppd_err *err) {
    if (!path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "svg_save: path is NULL");
    PPD__TRY(ppd_svg_end(svg, err));
    return ppd_io_write_atomic(path, svg->buf, svg->len, err);
}

PPD_API void ppd_svg_free(ppd_svg *svg) {
    if (!svg) return;
    ppd_free(&svg->allocator, svg->buf);
    memset(svg, 0, sizeof *svg);
}

/* ---- ticks ------------------------------------------------------------- */

PPD_API ppd_status ppd_plot_nice_ticks(double lo, double hi, int target, double *ticks, int max, int *n, double *step) {
    double span, raw, mag, f, st, t0;
    int k, cnt = 0;
    if (!n || !isfinite(lo) || !isfinite(hi) || !(hi > lo) || max < 1) {
        if (n) *n = 0;
        return PPD_ERR_INVALID_ARG;
    }
    if (target < 2) target = 2;
    span = hi - lo;
    raw = span / (double)target;
    mag = pow(10.0, floor(log10(raw)));
    f = raw / mag;
    /* the smallest nice step >= raw * 0.8 (keeps roughly `target` ticks) */
    if (f <= 1.2) st = 1.0;
    else if (f <= 2.2) st = 2.0;
    else if (f <= 3.0) st = 2.5;
    else if (f <= 6.0) st = 5.0;
    else st = 10.0;
    st *= mag;
    t0 = ceil(lo / st - 1e-9) * st;
    for (k = 0; cnt < max; k++) {
        double v = t0 + (double)k * st;
        if (v > hi + 1e-9 * st) break;
        if (fabs(v) < 1e-12 * st) v = 0.0;
        if (ticks) ticks[cnt] = v;
        cnt++;
        if (k > 1000) break;
    }
    *n = cnt;
    if (step) *step = st;
    return PPD_OK;
}

PPD_API void ppd_plot_format_tick(double v, double step, char *out, size_t cap) {
    double av = fabs(v);
    if (!out || cap == 0) return;
    if (v == 0.0) { snprintf(out, cap, "0"); return; }
    if (av >= 1e5 || av < 1e-3 || step < 1e-4) {
        /* scientific with enough significant digits to resolve the step */
        int sig = (int)floor(log10(av) + 1e-9) - (int)floor(log10(step) + 1e-9) + 1;
        double sm = step / pow(10.0, floor(log10(step) + 1e-9));
        char tmp[64], *e;
        if (fabs(sm - 2.5) < 1e-6) sig++;
        if (sig < 1) sig = 1;
        if (sig > 6) sig = 6;
        snprintf(tmp, sizeof tmp, "%.*e", sig - 1, v);
        /* drop "+" and leading zeros of the exponent: 1.5e+05 -> 1.5e5 */
        e = strchr(tmp, 'e');
        if (e) {
            char mant[64], *p = e + 1;
            int neg = 0, ex;
            memcpy(mant, tmp, (size_t)(e - tmp));
            mant[e - tmp] = '\0';
            if (*p == '+') p++; else if (*p == '-') { neg = 1; p++; }
            ex = atoi(p);
            snprintf(out, cap, "%se%s%d", mant, neg ? "-" : "", ex);
        } else {
            snprintf(out, cap, "%s", tmp);
        }
        return;
    }
    {
        double m = step / pow(10.0, floor(log10(step) + 1e-9));
        int dec = (int)PPD__MAX(0.0, -floor(log10(step) + 1e-9));
        if (fabs(m - 2.5) < 1e-6 && step < 10.0) dec += 1;
        if (dec > 8) dec = 8;
        snprintf(out, cap, "%.*f", dec, v);
    }
}

/* ---- axes ------------------------------------------------------------ */

static double ppd__plot_tx(const ppd_plot_axes_desc *d, double v, int isx) {
    double lo = isx ? d->xmin : d->ymin, hi = isx ? d->xmax : d->ymax, f;
    int lg = isx ? d->xlog : d->ylog;
    if (lg) {
        if (!(v > 0)) return NAN;
        f = (log10(v) - log10(lo)) / (log10(hi) - log10(lo));
    } else {
        f = (v - lo) / (hi - lo);
    }
    return isx ? d->x + f * d->w : d->y + d->h - f * d->h;
}

PPD_API double ppd_plot_px(const ppd_plot_axes *ax, double x) { return ppd__plot_tx(&ax->d, x, 1); }
PPD_API double ppd_plot_py(const ppd_plot_axes *ax, double y) { return ppd__plot_tx(&ax->d, y, 0); }

/* Minor ticks at 2..9 x 10^e inside [lo, hi] on a log axis. */
static void ppd__plot_minor_ticks(ppd_svg *svg, const ppd_plot_axes_desc *d, double lo, double hi, int e, int isx) {
    int m;
    for (m = 2; m <= 9; m++) {
        double v = (double)m * pow(10.0, (double)e), pos;
        if (v < lo || v > hi) continue;
        pos = ppd__plot_tx(d, v, isx);
        if (isx) ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"#222\" stroke-width=\"0.6\"/>\n",
                              pos, d->y + d->h, pos, d->y + d->h + 2.5);
        else ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"#222\" stroke-width=\"0.6\"/>\n",
                          d->x - 2.5, pos, d->x, pos);
    }
}

/* Tick marks and labels along one axis. */
static void ppd__plot_axis_ticks(ppd_plot_axes *ax, int isx) {
    ppd_plot_axes_desc *d = &ax->d;
    ppd_svg *svg = ax->svg;
    double lo = isx ? d->xmin : d->ymin, hi = isx ? d->xmax : d->ymax;
    int lg = isx ? d->xlog : d->ylog, target = isx ? d->n_xticks : d->n_yticks;
    int labels = isx ? !d->no_xtick_labels : !d->no_ytick_labels;
    double ticks[64], step = 1.0;
    int n = 0, k, decade_mode = 0;
    char buf[64];
    if (!isx && d->no_yticks) return;
    if (lg) {
        double l0 = log10(lo), l1 = log10(hi);
        if (l1 - l0 >= 1.0 - 1e-9) {
            int e0 = (int)ceil(l0 - 1e-9), e1 = (int)floor(l1 + 1e-9), every = 1, e;
            while ((e1 - e0) / every + 1 > 8) every++;
            decade_mode = 1;
            for (e = e0; e <= e1 && n < 64; e++) {
                if ((e - e0) % every == 0) ticks[n++] = pow(10.0, (double)e);
                if (every == 1) ppd__plot_minor_ticks(svg, d, lo, hi, e, isx);
            }
            /* the decade below the range contributes minor ticks too */
            if (every == 1) ppd__plot_minor_ticks(svg, d, lo, hi, e0 - 1, isx);
        } else {
            ppd_plot_nice_ticks(lo, hi, target, ticks, 64, &n, &step);
        }
    } else {
        ppd_plot_nice_ticks(lo, hi, target, ticks, 64, &n, &step);
    }
    for (k = 0; k < n; k++) {
        double pos = ppd__plot_tx(d, ticks[k], isx);
        if (!isfinite(pos)) continue;
        if (isx) ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"#222\" stroke-width=\"0.8\"/>\n",
                              pos, d->y + d->h, pos, d->y + d->h + 4.5);
        else ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"#222\" stroke-width=\"0.8\"/>\n",
                          d->x - 4.5, pos, d->x, pos);
        if (!labels) continue;
        if (d->tick_margin > 0) {
            double f = isx ? (pos - d->x) / d->w : (d->y + d->h - pos) / d->h;
            if (f < d->tick_margin || f > 1.0 - d->tick_margin) continue;
        }
        if (decade_mode) {
            int e = (int)floor(log10(ticks[k]) + 0.5);
            if (isx)
                ppd_svg_rawf(svg, "<text x=\"%.2f\" y=\"%.2f\" font-size=\"%.1f\" text-anchor=\"middle\" fill=\"#222\">10"
                             "<tspan dy=\"-0.45em\" font-size=\"%.1f\">%d</tspan></text>\n",
                             pos, d->y + d->h + 6.0 + d->font, d->font, 0.75 * d->font, e);
            else
                ppd_svg_rawf(svg, "<text x=\"%.2f\" y=\"%.2f\" font-size=\"%.1f\" text-anchor=\"end\" fill=\"#222\">10"
                             "<tspan dy=\"-0.45em\" font-size=\"%.1f\">%d</tspan></text>\n",
                             d->x - 6.0, pos + 0.35 * d->font, d->font, 0.75 * d->font, e);
        } else {
            ppd_plot_format_tick(ticks[k], step, buf, sizeof buf);
            if (isx) ppd_svg_text(svg, pos, d->y + d->h + 6.0 + d->font, buf, d->font, "middle", 0.0, NULL);
            else ppd_svg_text(svg, d->x - 6.0, pos + 0.35 * d->font, buf, d->font, "end", 0.0, NULL);
        }
    }
}

PPD_API ppd_status ppd_plot_axes_begin(ppd_plot_axes *ax, ppd_svg *svg, const ppd_plot_axes_desc *desc, ppd_err *err) {
    ppd_plot_axes_desc *d;
    if (!ax || !svg || !desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_axes_begin: NULL argument");
    memset(ax, 0, sizeof *ax);
    ax->svg = svg;
    ax->d = *desc;
    d = &ax->d;
    if (!(d->w > 0 && d->h > 0) || !isfinite(d->x) || !isfinite(d->y))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_axes_begin: box %g x %g px, want positive", d->w, d->h);
    if (!isfinite(d->xmin) || !isfinite(d->xmax) || !isfinite(d->ymin) || !isfinite(d->ymax))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_axes_begin: non-finite limits [%g,%g] x [%g,%g]",
                           d->xmin, d->xmax, d->ymin, d->ymax);
    if ((d->xlog && !(d->xmin > 0 && d->xmax > 0)) || (d->ylog && !(d->ymin > 0 && d->ymax > 0)))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_axes_begin: log scale needs positive limits");
    if (d->xmin > d->xmax) { double t = d->xmin; d->xmin = d->xmax; d->xmax = t; }
    if (d->ymin > d->ymax) { double t = d->ymin; d->ymin = d->ymax; d->ymax = t; }
    if (d->xmin == d->xmax) { if (d->xlog) { d->xmin /= 10; d->xmax *= 10; } else { d->xmin -= 1; d->xmax += 1; } }
    if (d->ymin == d->ymax) { if (d->ylog) { d->ymin /= 10; d->ymax *= 10; } else { d->ymin -= 1; d->ymax += 1; } }
    if (d->n_xticks <= 0) d->n_xticks = 5;
    if (d->n_yticks <= 0) d->n_yticks = 5;
    if (d->font <= 0) d->font = 10;
    ax->clip_id = ++svg->next_id;
    svg->n_panels++;
    ppd_svg_rawf(svg, "<g class=\"panel\">\n<clipPath id=\"c%d\"><rect x=\"%.2f\" y=\"%.2f\" width=\"%.2f\" height=\"%.2f\"/></clipPath>\n",
                 ax->clip_id, d->x, d->y, d->w, d->h);
    ppd__plot_axis_ticks(ax, 1);
    ppd__plot_axis_ticks(ax, 0);
    ppd_svg_rawf(svg, "<rect x=\"%.2f\" y=\"%.2f\" width=\"%.2f\" height=\"%.2f\" fill=\"none\" stroke=\"#222\" stroke-width=\"0.9\"/>\n",
                 d->x, d->y, d->w, d->h);
    if (d->xlabel)
        ppd_svg_text(svg, d->x + 0.5 * d->w, d->y + d->h + (d->no_xtick_labels ? 8.0 : 10.0) + 2.2 * d->font,
                     d->xlabel, d->font + 1, "middle", 0.0, NULL);
    if (d->ylabel) {
        /* leave room for the longest tick label (about 4.5 characters) */
        double off = d->no_ytick_labels ? 10.0 + d->font : 12.0 + 3.4 * d->font;
        ppd_svg_text(svg, d->x - off, d->y + 0.5 * d->h, d->ylabel, d->font + 1, "middle", -90.0, NULL);
    }
    if (d->title) ppd_svg_text(svg, d->x + 0.5 * d->w, d->y - 6.0, d->title, d->font + 2, "middle", 0.0, NULL);
    if (svg->failed) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_axes_begin: out of memory");
    return PPD_OK;
}

PPD_API ppd_status ppd_plot_axes_end(ppd_plot_axes *ax) {
    ppd_plot_axes_desc *d;
    ppd_svg *svg;
    int k, nl = 0;
    double bw = 0, bh, x0, y0, fs;
    if (!ax || !ax->svg) return PPD_ERR_INVALID_ARG;
    d = &ax->d; svg = ax->svg;
    fs = d->font;
    for (k = 0; k < ax->n_legend; k++) {
        double wl = 0.56 * fs * (double)strlen(ax->legend[k].label);
        if (wl > bw) bw = wl;
        nl++;
    }
    if (nl && d->legend >= 0) {
        bw += 34; bh = (double)nl * (fs + 5) + 6;
        x0 = (d->legend == 1 || d->legend == 3) ? d->x + 6 : d->x + d->w - bw - 6;
        y0 = (d->legend >= 2) ? d->y + d->h - bh - 6 : d->y + 6;
        ppd_svg_rawf(svg, "<g class=\"legend\"><rect x=\"%.2f\" y=\"%.2f\" width=\"%.2f\" height=\"%.2f\" fill=\"white\" "
                     "fill-opacity=\"0.85\" stroke=\"#999\" stroke-width=\"0.6\"/>\n", x0, y0, bw, bh);
        for (k = 0; k < ax->n_legend; k++) {
            const ppd_plot_style *st = &ax->legend[k];
            double yy = y0 + 3 + ((double)k + 0.5) * (fs + 5);
            const char *col = PPD__PLOT_COLOR(st, k);
            if (ax->legend_kind[k] == 1)
                ppd_svg_rawf(svg, "<circle cx=\"%.2f\" cy=\"%.2f\" r=\"%.1f\" fill=\"%s\"/>\n", x0 + 16, yy,
                             st->marker > 0 ? st->marker + 0.5 : 2.5, col);
            else if (ax->legend_kind[k] == 2)
                ppd_svg_rawf(svg, "<rect x=\"%.2f\" y=\"%.2f\" width=\"20\" height=\"%.1f\" fill=\"%s\" fill-opacity=\"%.2f\"/>\n",
                             x0 + 6, yy - 0.35 * fs, 0.7 * fs, col, st->opacity > 0 ? st->opacity : 0.25);
            else {
                ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"%s\" stroke-width=\"%.2f\"",
                             x0 + 6, yy, x0 + 26, yy, col, st->width > 0 ? st->width : 1.5);
                if (st->dash) {
                    ppd__svg_put(svg, " stroke-dasharray=\"", 19);
                    ppd__svg_put_escaped(svg, st->dash);
                    ppd__svg_put(svg, "\"", 1);
                }
                ppd__svg_put(svg, "/>\n", 3);
            }
            ppd_svg_text(svg, x0 + 30, yy + 0.35 * fs, st->label, fs, "start", 0.0, NULL);
        }
        ppd__svg_put(svg, "</g>\n", 5);
    }
    ppd__svg_put(svg, "</g>\n", 5);
    ax->svg = NULL;  /* the axes are finished */
    return svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

static void ppd__plot_add_legend(ppd_plot_axes *ax, const ppd_plot_style *st, int kind) {
    if (!st || !st->label || ax->n_legend >= PPD_PLOT_MAX_LEGEND) return;
    ax->legend[ax->n_legend] = *st;
    if (!st->color) ax->legend[ax->n_legend].color = ppd__plot_palette[ax->n_legend & 7];
    ax->legend_kind[ax->n_legend] = kind;
    ax->n_legend++;
}

/* Stroke attributes for a style. */
static void ppd__plot_stroke(ppd_svg *svg, const ppd_plot_style *st, const char *col) {
    ppd_svg_rawf(svg, " fill=\"none\" stroke=\"%s\" stroke-width=\"%.2f\" stroke-linejoin=\"round\" stroke-linecap=\"round\"",
                 col, st && st->width > 0 ? st->width : 1.5);
    if (st && st->opacity > 0 && st->opacity < 1) ppd_svg_rawf(svg, " stroke-opacity=\"%.2f\"", st->opacity);
    if (st && st->dash) {
        ppd__svg_put(svg, " stroke-dasharray=\"", 19);
        ppd__svg_put_escaped(svg, st->dash);
        ppd__svg_put(svg, "\"", 1);
    }
}

static ppd_status ppd__plot_check(const ppd_plot_axes *ax) {
    return ax && ax->svg ? PPD_OK : PPD_ERR_INVALID_ARG;
}

PPD_API ppd_status ppd_plot_line(ppd_plot_axes *ax, const double *x, const double *y, size_t n, const ppd_plot_style *st) {
    size_t i;
    int pen = 0;
    ppd_svg *svg;
    const char *col;
    PPD__TRY(ppd__plot_check(ax));
    if (!x || !y) return PPD_ERR_INVALID_ARG;
    svg = ax->svg;
    col = PPD__PLOT_COLOR(st, ax->n_legend);
    ppd_svg_rawf(svg, "<path clip-path=\"url(#c%d)\" d=\"", ax->clip_id);
    for (i = 0; i < n; i++) {
        double px = ppd_plot_px(ax, x[i]), py = ppd_plot_py(ax, y[i]);
        if (!isfinite(px) || !isfinite(py)) { pen = 0; continue; }
        /* keep coordinates bounded so renderers do not choke on huge values */
        px = PPD__MAX(-1e5, PPD__MIN(1e5, px)); py = PPD__MAX(-1e5, PPD__MIN(1e5, py));
        ppd_svg_rawf(svg, pen ? "L%.2f %.2f" : "M%.2f %.2f", px, py);
        pen = 1;
    }
    ppd__svg_put(svg, "\"", 1);
    ppd__plot_stroke(svg, st, col);
    ppd__svg_put(svg, "/>\n", 3);
    ppd__plot_add_legend(ax, st, 0);
    return svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_plot_step(ppd_plot_axes *ax, const double *edges, const double *values, size_t nbins,
                                 const ppd_plot_style *st) {
    size_t i;
    double base;
    ppd_svg *svg;
    const char *col;
    PPD__TRY(ppd__plot_check(ax));
    if (!edges || !values || nbins == 0) return PPD_ERR_INVALID_ARG;
    svg = ax->svg;
    col = PPD__PLOT_COLOR(st, ax->n_legend);
    base = ppd_plot_py(ax, ax->d.ylog ? ax->d.ymin : (ax->d.ymin > 0 ? ax->d.ymin : 0.0));
    base = PPD__MIN(base, ax->d.y + ax->d.h);
    ppd_svg_rawf(svg, "<path clip-path=\"url(#c%d)\" d=\"M%.2f %.2f", ax->clip_id, ppd_plot_px(ax, edges[0]), base);
    for (i = 0; i < nbins; i++) {
        double py = ppd_plot_py(ax, values[i]);
        if (!isfinite(py)) py = base;
        py = PPD__MAX(-1e5, PPD__MIN(1e5, py));
        ppd_svg_rawf(svg, "L%.2f %.2fL%.2f %.2f", ppd_plot_px(ax, edges[i]), py, ppd_plot_px(ax, edges[i + 1]), py);
    }
    ppd_svg_rawf(svg, "L%.2f %.2f\"", ppd_plot_px(ax, edges[nbins]), base);
    ppd__plot_stroke(svg, st, col);
    ppd__svg_put(svg, "/>\n", 3);
    ppd__plot_add_legend(ax, st, 0);
    return svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_plot_points(ppd_plot_axes *ax, const double *x, const double *y, size_t n, const ppd_plot_style *st) {
    size_t i;
    ppd_svg *svg;
    const char *col;
    double r;
    PPD__TRY(ppd__plot_check(ax));
    if (!x || !y) return PPD_ERR_INVALID_ARG;
    svg = ax->svg;
    col = PPD__PLOT_COLOR(st, ax->n_legend);
    r = st && st->marker > 0 ? st->marker : 2.0;
    ppd_svg_rawf(svg, "<g clip-path=\"url(#c%d)\" fill=\"%s\"", ax->clip_id, col);
    if (st && st->opacity > 0 && st->opacity < 1) ppd_svg_rawf(svg, " fill-opacity=\"%.2f\"", st->opacity);
    ppd__svg_put(svg, ">\n", 2);
    for (i = 0; i < n; i++) {
        double px = ppd_plot_px(ax, x[i]), py = ppd_plot_py(ax, y[i]);
        if (!isfinite(px) || !isfinite(py)) continue;
        if (px < ax->d.x - r || px > ax->d.x + ax->d.w + r || py < ax->d.y - r || py > ax->d.y + ax->d.h + r) continue;
        ppd_svg_rawf(svg, "<circle cx=\"%.2f\" cy=\"%.2f\" r=\"%.2f\"/>\n", px, py, r);
    }
    ppd__svg_put(svg, "</g>\n", 5);
    ppd__plot_add_legend(ax, st, 1);
    return svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_plot_band(ppd_plot_axes *ax, const double *x, const double *lo, const double *hi, size_t n,
                                 const ppd_plot_style *st) {
    size_t i;
    ppd_svg *svg;
    const char *col;
    int started = 0;
    PPD__TRY(ppd__plot_check(ax));
    if (!x || !lo || !hi || n < 2) return PPD_ERR_INVALID_ARG;
    svg = ax->svg;
    col = PPD__PLOT_COLOR(st, ax->n_legend);
    ppd_svg_rawf(svg, "<path clip-path=\"url(#c%d)\" d=\"", ax->clip_id);
    for (i = 0; i < n; i++) {
        double px = ppd_plot_px(ax, x[i]), py = ppd_plot_py(ax, hi[i]);
        if (!isfinite(px) || !isfinite(py)) continue;
        ppd_svg_rawf(svg, started ? "L%.2f %.2f" : "M%.2f %.2f", px, PPD__MAX(-1e5, PPD__MIN(1e5, py)));
        started = 1;
    }
    for (i = n; i-- > 0;) {
        double px = ppd_plot_px(ax, x[i]), py = ppd_plot_py(ax, lo[i]);
        if (!isfinite(px) || !isfinite(py)) continue;
        ppd_svg_rawf(svg, started ? "L%.2f %.2f" : "M%.2f %.2f", px, PPD__MAX(-1e5, PPD__MIN(1e5, py)));
        started = 1;
    }
    ppd_svg_rawf(svg, "Z\" fill=\"%s\" fill-opacity=\"%.2f\" stroke=\"none\"/>\n", col,
                 st && st->opacity > 0 ? st->opacity : 0.25);
    ppd__plot_add_legend(ax, st, 2);
    return svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_plot_vline(ppd_plot_axes *ax, double x, const ppd_plot_style *st) {
    double px;
    PPD__TRY(ppd__plot_check(ax));
    px = ppd_plot_px(ax, x);
    if (!isfinite(px)) return PPD_ERR_INVALID_ARG;
    ppd_svg_rawf(ax->svg, "<path clip-path=\"url(#c%d)\" d=\"M%.2f %.2fL%.2f %.2f\"", ax->clip_id, px, ax->d.y, px,
                 ax->d.y + ax->d.h);
    ppd__plot_stroke(ax->svg, st, PPD__PLOT_COLOR(st, ax->n_legend));
    ppd__svg_put(ax->svg, "/>\n", 3);
    ppd__plot_add_legend(ax, st, 0);
    return ax->svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_plot_hline(ppd_plot_axes *ax, double y, const ppd_plot_style *st) {
    double py;
    PPD__TRY(ppd__plot_check(ax));
    py = ppd_plot_py(ax, y);
    if (!isfinite(py)) return PPD_ERR_INVALID_ARG;
    ppd_svg_rawf(ax->svg, "<path clip-path=\"url(#c%d)\" d=\"M%.2f %.2fL%.2f %.2f\"", ax->clip_id, ax->d.x, py,
                 ax->d.x + ax->d.w, py);
    ppd__plot_stroke(ax->svg, st, PPD__PLOT_COLOR(st, ax->n_legend));
    ppd__svg_put(ax->svg, "/>\n", 3);
    ppd__plot_add_legend(ax, st, 0);
    return ax->svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_plot_text(ppd_plot_axes *ax, double x, double y, const char *text, const char *anchor,
                                 const ppd_plot_style *st) {
    double px, py;
    PPD__TRY(ppd__plot_check(ax));
    if (!text) return PPD_ERR_INVALID_ARG;
    px = ppd_plot_px(ax, x); py = ppd_plot_py(ax, y);
    if (!isfinite(px) || !isfinite(py)) return PPD_ERR_INVALID_ARG;
    ppd_svg_text(ax->svg, px, py, text, st && st->width > 0 ? st->width : 10.0, anchor, 0.0,
                 st && st->color ? st->color : NULL);
    return ax->svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

/* ---- binning, thresholds, marching squares ------------------------------ */

PPD_API ppd_status ppd_plot_quantile(const double *x, size_t n, size_t stride, double q, double *out,
                                     const ppd_allocator *a, ppd_err *err) {
    double *tmp, pos;
    size_t i, m = 0, k;
    if (!x || !out || n == 0 || stride == 0 || !(q >= 0.0 && q <= 1.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_quantile: bad arguments (n=%lu, q=%g)", (unsigned long)n, q);
    tmp = (double *)ppd_malloc(a, sizeof(double) * n);
    if (!tmp) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_quantile: out of memory");
    for (i = 0; i < n; i++) if (isfinite(x[i * stride])) tmp[m++] = x[i * stride];
    if (m == 0) { ppd_free(a, tmp); return ppd_err_set(err, PPD_ERR_NOT_FINITE, "plot_quantile: no finite values"); }
    qsort(tmp, m, sizeof *tmp, ppd__sbc_cmp_double);
    pos = q * (double)(m - 1);
    k = (size_t)floor(pos);
    *out = k + 1 < m ? tmp[k] + (pos - (double)k) * (tmp[k + 1] - tmp[k]) : tmp[m - 1];
    ppd_free(a, tmp);
    return PPD_OK;
}

/* One pass of a separable blur: n_lines lines of n cells (cell j of line i
   at i line_step + j step), each convolved with ker(2R+1), zero outside. */
static void ppd__plot_blur_pass(const double *src, double *dst, int n_lines, int n, size_t line_step, size_t step,
                                const double *ker, int R) {
    int i, j, k;
    for (i = 0; i < n_lines; i++)
        for (j = 0; j < n; j++) {
            double s = 0;
            for (k = -R; k <= R; k++) {
                int jj = j + k;
                if (jj >= 0 && jj < n) s += ker[k + R] * src[(size_t)i * line_step + (size_t)jj * step];
            }
            dst[(size_t)i * line_step + (size_t)j * step] = s;
        }
}

PPD_API ppd_status ppd_plot_hist2d(const double *x, const double *y, size_t n, size_t stride, double xlo, double xhi,
                                   double ylo, double yhi, int nx, int ny, double smooth, double *z,
                                   const ppd_allocator *a, ppd_err *err) {
    size_t i, cells;
    int k;
    if (!x || !y || !z || nx < 2 || ny < 2 || !(xhi > xlo) || !(yhi > ylo) || stride == 0)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_hist2d: bad arguments (nx=%d ny=%d box [%g,%g]x[%g,%g])",
                           nx, ny, xlo, xhi, ylo, yhi);
    cells = (size_t)nx * (size_t)ny;
    memset(z, 0, sizeof(double) * cells);
    for (i = 0; i < n; i++) {
        double u = (x[i * stride] - xlo) / (xhi - xlo) * nx, v = (y[i * stride] - ylo) / (yhi - ylo) * ny;
        if (!(u >= 0 && u < nx && v >= 0 && v < ny)) continue;
        z[(size_t)(int)v * (size_t)nx + (size_t)(int)u] += 1.0;
    }
    if (smooth > 0) {
        /* separable Gaussian, kernel truncated at 3 sigma, zero outside the box */
        int R = (int)ceil(3.0 * smooth);
        double *ker, *tmp, ks = 0;
        ker = (double *)ppd_malloc(a, sizeof(double) * (size_t)(2 * R + 1));
        tmp = (double *)ppd_malloc(a, sizeof(double) * cells);
        if (!ker || !tmp) {
            ppd_free(a, ker); ppd_free(a, tmp);
            return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_hist2d: out of memory");
        }
        for (k = -R; k <= R; k++) { ker[k + R] = exp(-0.5 * (double)(k * k) / (smooth * smooth)); ks += ker[k + R]; }
        for (k = 0; k <= 2 * R; k++) ker[k] /= ks;
        ppd__plot_blur_pass(z, tmp, ny, nx, (size_t)nx, 1, ker, R);    /* along x */
        ppd__plot_blur_pass(tmp, z, nx, ny, 1, (size_t)nx, ker, R);    /* along y */
        ppd_free(a, ker); ppd_free(a, tmp);
    }
    return PPD_OK;
}

static int ppd__plot_cmp_desc(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return x > y ? -1 : (x < y ? 1 : 0);
}

PPD_API ppd_status ppd_plot_hpd_thresholds(const double *z, size_t n, const double *probs, int nprob,
                                           double *thr, const ppd_allocator *a, ppd_err *err) {
    double *s, tot = 0, cum = 0;
    size_t i;
    int k;
    if (!z || !probs || !thr || n == 0 || nprob < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_hpd_thresholds: bad arguments");
    for (k = 0; k < nprob; k++)
        if (!(probs[k] > 0 && probs[k] <= 1))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_hpd_thresholds: probs[%d]=%g, want in (0,1]", k, probs[k]);
    s = (double *)ppd_malloc(a, sizeof(double) * n);
    if (!s) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_hpd_thresholds: out of memory");
    for (i = 0; i < n; i++) { s[i] = z[i] > 0 && isfinite(z[i]) ? z[i] : 0.0; tot += s[i]; }
    qsort(s, n, sizeof *s, ppd__plot_cmp_desc);
    for (k = 0; k < nprob; k++) thr[k] = s[0] > 0 ? s[0] : 1.0;
    if (tot > 0) {
        int done = 0;
        for (k = 0; k < nprob; k++) thr[k] = NAN;
        for (i = 0; i < n && done < nprob; i++) {
            cum += s[i];
            for (k = 0; k < nprob; k++)
                if (thr[k] != thr[k] && cum >= probs[k] * tot * (1.0 - 1e-12)) { thr[k] = s[i]; done++; }
        }
        for (k = 0; k < nprob; k++) if (thr[k] != thr[k]) thr[k] = s[n - 1];
    }
    ppd_free(a, s);
    return PPD_OK;
}

PPD_API ppd_status ppd_plot_contour_segments(const double *z, int nx, int ny, double xlo, double xhi, double ylo,
                                             double yhi, double thr, double *seg, size_t max_seg, size_t *n_seg) {
    int ix, iy;
    size_t cnt = 0;
    double dx, dy;
    if (!z || nx < 2 || ny < 2 || !n_seg || !(xhi > xlo) || !(yhi > ylo)) return PPD_ERR_INVALID_ARG;
    dx = (xhi - xlo) / nx; dy = (yhi - ylo) / ny;
    for (iy = 0; iy + 1 < ny; iy++)
        for (ix = 0; ix + 1 < nx; ix++) {
            /* corners: 0 (ix,iy) 1 (ix+1,iy) 2 (ix+1,iy+1) 3 (ix,iy+1) */
            double v[4], cx[4], cy[4], ex[4], ey[4];
            int c = 0, e, k, pairs[4], np = 0;
            v[0] = z[(size_t)iy * nx + ix]; v[1] = z[(size_t)iy * nx + ix + 1];
            v[2] = z[(size_t)(iy + 1) * nx + ix + 1]; v[3] = z[(size_t)(iy + 1) * nx + ix];
            for (k = 0; k < 4; k++) if (v[k] >= thr) c |= 1 << k;
            if (c == 0 || c == 15) continue;
            cx[0] = xlo + (ix + 0.5) * dx; cy[0] = ylo + (iy + 0.5) * dy;
            cx[1] = cx[0] + dx; cy[1] = cy[0];
            cx[2] = cx[0] + dx; cy[2] = cy[0] + dy;
            cx[3] = cx[0];      cy[3] = cy[0] + dy;
            /* crossing point on each edge e = (k, k+1 mod 4) */
            for (e = 0; e < 4; e++) {
                int k2 = (e + 1) & 3;
                double den = v[k2] - v[e], f = den != 0 ? (thr - v[e]) / den : 0.5;
                if (f < 0) f = 0;
                if (f > 1) f = 1;
                ex[e] = cx[e] + f * (cx[k2] - cx[e]);
                ey[e] = cy[e] + f * (cy[k2] - cy[e]);
            }
            /* edges crossed: those whose endpoints differ; pair them */
            {
                int crossed[4], nc = 0;
                for (e = 0; e < 4; e++) if (((c >> e) & 1) != ((c >> ((e + 1) & 3)) & 1)) crossed[nc++] = e;
                if (nc == 2) { pairs[0] = crossed[0]; pairs[1] = crossed[1]; np = 2; }
                else if (nc == 4) {
                    /* saddle (c = 5 or 10): centre above thr joins the regions of the "above" corners */
                    double ctr = 0.25 * (v[0] + v[1] + v[2] + v[3]);
                    int centre_above = ctr >= thr, corner0_above = c & 1;
                    if (centre_above == corner0_above) {
                        /* corner 0 region connects through centre: cut off corners 1 and 3 */
                        pairs[0] = 0; pairs[1] = 1; pairs[2] = 2; pairs[3] = 3;
                    } else {
                        pairs[0] = 3; pairs[1] = 0; pairs[2] = 1; pairs[3] = 2;
                    }
                    np = 4;
                }
            }
            for (k = 0; k < np; k += 2) {
                if (seg && cnt < max_seg) {
                    seg[4 * cnt + 0] = ex[pairs[k]]; seg[4 * cnt + 1] = ey[pairs[k]];
                    seg[4 * cnt + 2] = ex[pairs[k + 1]]; seg[4 * cnt + 3] = ey[pairs[k + 1]];
                }
                cnt++;
            }
        }
    *n_seg = cnt;
    return PPD_OK;
}

PPD_API ppd_status ppd_plot_contour(ppd_plot_axes *ax, const double *z, int nx, int ny, double xlo, double xhi,
                                    double ylo, double yhi, const double *thr, int nthr, const ppd_plot_style *st) {
    int k;
    size_t i, nseg = 0, cap;
    double *seg;
    ppd_svg *svg;
    const char *col;
    PPD__TRY(ppd__plot_check(ax));
    if (!z || !thr || nthr < 1) return PPD_ERR_INVALID_ARG;
    svg = ax->svg;
    col = PPD__PLOT_COLOR(st, ax->n_legend);
    cap = 2 * (size_t)nx * (size_t)ny;
    seg = (double *)ppd_malloc(&svg->allocator, sizeof(double) * 4 * cap);
    if (!seg) { svg->failed = 1; return PPD_ERR_OUT_OF_MEMORY; }
    for (k = 0; k < nthr; k++) {
        if (ppd_plot_contour_segments(z, nx, ny, xlo, xhi, ylo, yhi, thr[k], seg, cap, &nseg) != PPD_OK) {
            ppd_free(&svg->allocator, seg);
            return PPD_ERR_INVALID_ARG;
        }
        if (nseg > cap) nseg = cap;
        ppd_svg_rawf(svg, "<path class=\"contour\" clip-path=\"url(#c%d)\" d=\"", ax->clip_id);
        for (i = 0; i < nseg; i++)
            ppd_svg_rawf(svg, "M%.2f %.2fL%.2f %.2f", ppd_plot_px(ax, seg[4 * i]), ppd_plot_py(ax, seg[4 * i + 1]),
                         ppd_plot_px(ax, seg[4 * i + 2]), ppd_plot_py(ax, seg[4 * i + 3]));
        ppd__svg_put(svg, "\"", 1);
        ppd__plot_stroke(svg, st, col);
        ppd__svg_put(svg, "/>\n", 3);
    }
    ppd_free(&svg->allocator, seg);
    ppd__plot_add_legend(ax, st, 0);
    return svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

/* ---- corner plot --------------------------------------------------------- */

#define PPD__CORNER_LEFT 62.0
#define PPD__CORNER_BOTTOM 58.0
#define PPD__CORNER_TOP 34.0
#define PPD__CORNER_GAP 8.0

static double ppd__corner_panel(const ppd_plot_corner_desc *d) { return d->panel > 0 ? d->panel : 110.0; }

PPD_API void ppd_plot_corner_size(const ppd_plot_corner_desc *d, double *width, double *height) {
    double P = ppd__corner_panel(d), D = d ? (double)d->D : 1.0;
    double side = D * P + (D - 1) * PPD__CORNER_GAP;
    if (width) *width = PPD__CORNER_LEFT + side + (D > 2 ? 20.0 : 190.0);   /* D <= 2: legend on the right */
    if (height) *height = PPD__CORNER_TOP + side + PPD__CORNER_BOTTOM;
}

/* Axis range of each parameter: the given box, else the 0.5%..99.5%
   quantiles over all sets (and the truth), padded by 5%. */
static ppd_status ppd__corner_ranges(const ppd_plot_corner_desc *d, double *lo, double *hi, const ppd_allocator *a,
                                     ppd_err *err) {
    int D = d->D, j, s;
    for (j = 0; j < D; j++) {
        if (d->lo && d->hi) { lo[j] = d->lo[j]; hi[j] = d->hi[j]; }
        else {
            lo[j] = INFINITY; hi[j] = -INFINITY;
            for (s = 0; s < d->n_sets; s++) {
                double q0, q1;
                PPD__TRY(ppd_plot_quantile(d->sets[s].x + j, d->sets[s].n, (size_t)D, 0.005, &q0, a, err));
                PPD__TRY(ppd_plot_quantile(d->sets[s].x + j, d->sets[s].n, (size_t)D, 0.995, &q1, a, err));
                if (q0 < lo[j]) lo[j] = q0;
                if (q1 > hi[j]) hi[j] = q1;
            }
            if (d->truth && isfinite(d->truth[j])) {
                if (d->truth[j] < lo[j]) lo[j] = d->truth[j];
                if (d->truth[j] > hi[j]) hi[j] = d->truth[j];
            }
            {
                double pad = 0.05 * (hi[j] - lo[j]);
                if (!(pad > 0)) pad = fabs(lo[j]) > 0 ? 0.05 * fabs(lo[j]) : 0.5;
                lo[j] -= pad; hi[j] += pad;
            }
        }
        if (!(hi[j] > lo[j]) || !isfinite(lo[j]) || !isfinite(hi[j]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner: range of parameter %d is [%g, %g]", j, lo[j], hi[j]);
    }
    return PPD_OK;
}

/* Diagonal panel j for one set: the histogram (peak 1) and, unless
   no_quantiles, the 16/84% lines with "median +up/-down" above the first
   set's panel. edges (bins + 1) and h1 (bins) are scratch. */
static void ppd__corner_diag(ppd_plot_axes *ax, ppd_svg *svg, const ppd_plot_corner_desc *d, const ppd_plot_axes_desc *ad,
                             const ppd_plot_corner_set *set, int s, int j, double lo_j, double hi_j, int bins,
                             double *edges, double *h1, ppd_plot_style *ls, const ppd_allocator *a) {
    int D = d->D, b;
    double P = ad->w;
    double mx = 0, q16, q50, q84;
    size_t n;
    for (b = 0; b <= bins; b++) edges[b] = lo_j + (hi_j - lo_j) * b / bins;
    for (b = 0; b < bins; b++) h1[b] = 0;
    for (n = 0; n < set->n; n++) {
        double u = (set->x[n * (size_t)D + (size_t)j] - lo_j) / (hi_j - lo_j) * bins;
        if (u >= 0 && u < bins) h1[(int)u] += 1;
    }
    for (b = 0; b < bins; b++) if (h1[b] > mx) mx = h1[b];
    if (mx > 0) for (b = 0; b < bins; b++) h1[b] /= mx;
    ppd_plot_step(ax, edges, h1, (size_t)bins, ls);
    if (!d->no_quantiles) {
        char txt[128], f50[32], fp[32], fm[32];
        double stp;
        ppd_plot_quantile(set->x + j, set->n, (size_t)D, 0.16, &q16, a, NULL);
        ppd_plot_quantile(set->x + j, set->n, (size_t)D, 0.50, &q50, a, NULL);
        ppd_plot_quantile(set->x + j, set->n, (size_t)D, 0.84, &q84, a, NULL);
        ls->dash = "4,3"; ls->width = 0.9;
        ppd_plot_vline(ax, q16, ls);
        ppd_plot_vline(ax, q84, ls);
        if (s == 0) {
            /* "median +up/-down", rounded to the uncertainty */
            stp = pow(10.0, floor(log10(PPD__MAX(1e-300, 0.5 * (q84 - q16)))) - 1.0);
            ppd_plot_format_tick(q50, stp, f50, sizeof f50);
            ppd_plot_format_tick(q84 - q50, stp, fp, sizeof fp);
            ppd_plot_format_tick(q50 - q16, stp, fm, sizeof fm);
            snprintf(txt, sizeof txt, "%s +%s/-%s", f50, fp, fm);
            ppd_svg_text(svg, ad->x + 0.5 * P, ad->y - 4, txt, 8.5, "middle", 0.0, ls->color);
        }
    }
}

/* The legend in the empty upper-right triangle: one line per labelled
   set, the truth, the contour levels. */
static void ppd__corner_legend(ppd_svg *svg, const ppd_plot_corner_desc *d, double x0, double y0, double P,
                               const double *levels, int nlev) {
    int D = d->D, s;
    double lx = x0 + PPD__CORNER_LEFT + (D > 2 ? (D / 2 + 1) * (P + PPD__CORNER_GAP) : D * (P + PPD__CORNER_GAP) + 10);
    double ly = y0 + PPD__CORNER_TOP + 12;
    for (s = 0; s < d->n_sets; s++) {
        const char *col = ppd__plot_color(d->sets[s].color, s);
        if (!d->sets[s].label) continue;
        ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"%s\" stroke-width=\"2\"/>\n",
                     lx, ly - 4, lx + 22, ly - 4, col);
        ppd_svg_text(svg, lx + 28, ly, d->sets[s].label, 11, "start", 0.0, NULL);
        ly += 16;
    }
    if (d->truth) {
        ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"%s\" stroke-width=\"1.2\"/>\n",
                     lx, ly - 4, lx + 22, ly - 4, d->truth_color ? ppd__plot_color(d->truth_color, 3) : "#e8710a");
        ppd_svg_text(svg, lx + 28, ly, "truth", 11, "start", 0.0, NULL);
        ly += 16;
    }
    if (D > 1) {
        char txt[96];
        int k, w = 0;
        w += snprintf(txt, sizeof txt, "contours:");
        for (k = 0; k < nlev && w < (int)sizeof txt - 8; k++)
            w += snprintf(txt + w, sizeof txt - (size_t)w, " %g%%", 100.0 * levels[k]);
        ppd_svg_text(svg, lx, ly, txt, 10, "start", 0.0, "#555");
    }
}

/* The D x D panel grid: lower triangle and diagonal, one axes per panel,
   every set drawn into it, then the truth lines. */
PPD_API ppd_status ppd_plot_corner(ppd_svg *svg, double x0, double y0, const ppd_plot_corner_desc *d, ppd_err *err) {
    static const double def_levels[3] = { 0.68, 0.95, 0.99 };
    const double *levels;
    int D, nlev, bins, i, j, s;
    double P, smooth, *lo = NULL, *hi = NULL, *z = NULL, *h1 = NULL, *edges = NULL, thr[8];
    const ppd_allocator *a;
    ppd_status st = PPD_OK;
    char name_buf[32], ybuf[32];
    if (!svg || !d) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner: NULL argument");
    D = d->D;
    if (D < 1 || D > 64) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner: D=%d, want 1..64", D);
    if (!d->sets || d->n_sets < 1 || d->n_sets > PPD_PLOT_MAX_SETS)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner: n_sets=%d, want 1..%d", d->n_sets, PPD_PLOT_MAX_SETS);
    for (s = 0; s < d->n_sets; s++)
        if (!d->sets[s].x || d->sets[s].n < 2)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner: set %d has %lu points, want >= 2", s,
                               (unsigned long)d->sets[s].n);
    levels = d->levels ? d->levels : def_levels;
    nlev = d->levels ? d->n_levels : 3;
    if (nlev < 1 || nlev > 8) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner: n_levels=%d, want 1..8", nlev);
    {
        size_t nmin = d->sets[0].n;
        for (s = 1; s < d->n_sets; s++) if (d->sets[s].n < nmin) nmin = d->sets[s].n;
        bins = d->bins > 1 ? d->bins : (nmin < 2000 ? 20 : 30);
        smooth = d->smooth < 0 ? 0.0 : (d->smooth > 0 ? d->smooth : (nmin < 2000 ? 1.5 : 1.0));
    }
    P = ppd__corner_panel(d);
    a = &d->allocator;
    lo = (double *)ppd_malloc(a, sizeof(double) * (size_t)D);
    hi = (double *)ppd_malloc(a, sizeof(double) * (size_t)D);
    z = (double *)ppd_malloc(a, sizeof(double) * (size_t)bins * (size_t)bins);
    h1 = (double *)ppd_malloc(a, sizeof(double) * (size_t)bins);
    edges = (double *)ppd_malloc(a, sizeof(double) * (size_t)(bins + 1));
    if (!lo || !hi || !z || !h1 || !edges) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_corner: out of memory"); goto done; }
    st = ppd__corner_ranges(d, lo, hi, a, err);
    if (st) goto done;
    if (d->title) ppd_svg_text(svg, x0 + PPD__CORNER_LEFT, y0 + 16, d->title, 14, "start", 0.0, NULL);
    for (i = 0; i < D; i++)
        for (j = 0; j <= i; j++) {
            ppd_plot_axes ax;
            ppd_plot_axes_desc ad;
            ppd_plot_style ls;
            const char *xl = d->labels ? d->labels[j] : NULL, *yl = d->labels ? d->labels[i] : NULL;
            memset(&ad, 0, sizeof ad);
            ad.x = x0 + PPD__CORNER_LEFT + j * (P + PPD__CORNER_GAP);
            ad.y = y0 + PPD__CORNER_TOP + i * (P + PPD__CORNER_GAP);
            ad.w = P; ad.h = P;
            ad.xmin = lo[j]; ad.xmax = hi[j];
            ad.n_xticks = 3; ad.n_yticks = 3; ad.font = 8.5; ad.tick_margin = 0.07;
            ad.legend = -1;
            if (!xl) { snprintf(name_buf, sizeof name_buf, "theta_%d", j); xl = name_buf; }
            ad.no_xtick_labels = i != D - 1;
            if (i == D - 1) ad.xlabel = xl;
            if (i == j) {
                ad.ymin = 0; ad.ymax = 1.12; ad.no_yticks = 1; ad.no_ytick_labels = 1;
            } else {
                ad.ymin = lo[i]; ad.ymax = hi[i];
                ad.no_ytick_labels = j != 0;
                if (j == 0) {
                    if (!yl) { snprintf(ybuf, sizeof ybuf, "theta_%d", i); yl = ybuf; }
                    ad.ylabel = yl;
                }
            }
            if (i == j && i == 0 && D > 1) ad.ylabel = NULL;
            st = ppd_plot_axes_begin(&ax, svg, &ad, err);
            if (st) goto done;
            for (s = 0; s < d->n_sets; s++) {
                const ppd_plot_corner_set *set = &d->sets[s];
                memset(&ls, 0, sizeof ls);
                ls.color = ppd__plot_color(set->color, s);
                ls.width = 1.2;
                if (i == j) ppd__corner_diag(&ax, svg, d, &ad, set, s, j, lo[j], hi[j], bins, edges, h1, &ls, a);
                else {
                    double thr_ok[8];
                    int k, nk = 0;
                    st = ppd_plot_hist2d(set->x + j, set->x + i, set->n, (size_t)D, lo[j], hi[j], lo[i], hi[i], bins, bins,
                                         smooth, z, a, err);
                    if (st) goto done;
                    st = ppd_plot_hpd_thresholds(z, (size_t)bins * (size_t)bins, levels, nlev, thr, a, err);
                    if (st) goto done;
                    for (k = 0; k < nlev; k++) if (thr[k] > 0) thr_ok[nk++] = thr[k];
                    if (nk) ppd_plot_contour(&ax, z, bins, bins, lo[j], hi[j], lo[i], hi[i], thr_ok, nk, &ls);
                }
            }
            if (d->truth) {
                memset(&ls, 0, sizeof ls);
                ls.color = d->truth_color ? ppd__plot_color(d->truth_color, 3) : "#e8710a"; ls.width = 1.1; ls.opacity = 0.9;
                if (isfinite(d->truth[j])) ppd_plot_vline(&ax, d->truth[j], &ls);
                if (i != j && isfinite(d->truth[i])) ppd_plot_hline(&ax, d->truth[i], &ls);
                if (i != j && isfinite(d->truth[i]) && isfinite(d->truth[j])) {
                    double px = ppd_plot_px(&ax, d->truth[j]), py = ppd_plot_py(&ax, d->truth[i]);
                    ppd_svg_rawf(svg, "<rect x=\"%.2f\" y=\"%.2f\" width=\"4\" height=\"4\" fill=\"%s\"/>\n", px - 2, py - 2,
                                 ls.color);
                }
            }
            st = ppd_plot_axes_end(&ax);
            if (st) { ppd_err_set(err, st, "plot_corner: out of memory"); goto done; }
        }
    ppd__corner_legend(svg, d, x0, y0, P, levels, nlev);
    if (svg->failed) st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_corner: out of memory");
done:
    ppd_free(a, lo); ppd_free(a, hi); ppd_free(a, z); ppd_free(a, h1); ppd_free(a, edges);
    return st;
}

PPD_API ppd_status ppd_plot_corner_save(const char *path, const ppd_plot_corner_desc *d, ppd_err *err) {
    ppd_svg svg;
    double w, h;
    ppd_status st;
    if (!d) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner_save: desc is NULL");
    ppd_plot_corner_size(d, &w, &h);
    PPD__TRY(ppd_svg_begin(&svg, w, h, &d->allocator, err));
    st = ppd_plot_corner(&svg, 0, 0, d, err);
    if (st == PPD_OK) st = ppd_svg_save(&svg, path, err);
    ppd_svg_free(&svg);
    return st;
}

/* ---- figures --------------------------------------------------------------- */

PPD_API ppd_status ppd_plot_fig_sbc(const char *path, int D, const char *const *names, int B, const int *hist,
                                    const double *expect, double band_lo, double band_hi, const double *pvalues,
                                    int M, ppd_err *err) {
    ppd_svg svg;
    int ncol, nrow, j, b;
    double pw = 210, ph = 150, gx = 70, gy = 78, W, H, *edges = NULL, *vals = NULL, *ex = NULL;
    ppd_status st = PPD_OK;
    if (!path || D < 1 || B < 1 || !hist || !expect)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_fig_sbc: bad arguments (D=%d, B=%d)", D, B);
    ncol = D < 3 ? D : 3;
    nrow = (D + ncol - 1) / ncol;
    W = 50 + ncol * (pw + gx); H = 50 + nrow * (ph + gy);
    PPD__TRY(ppd_svg_begin(&svg, W, H, NULL, err));
    edges = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(B + 1));
    vals = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)B);
    ex = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(B + 1));
    if (!edges || !vals || !ex) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_fig_sbc: out of memory"); goto done; }
    {
        char t[128];
        snprintf(t, sizeof t, "SBC rank histograms (%d test spectra); dashed: uniform, grey: 99%% band", M);
        ppd_svg_text(&svg, 20, 24, t, 14, "start", 0.0, NULL);
    }
    for (b = 0; b <= B; b++) edges[b] = (double)b / (double)B;
    for (j = 0; j < D; j++) {
        ppd_plot_axes ax;
        ppd_plot_axes_desc ad;
        ppd_plot_style ls;
        double mx = band_hi, bx[2], blo[2], bhi[2];
        char title[128];
        for (b = 0; b < B; b++) { vals[b] = hist[(size_t)j * (size_t)B + (size_t)b]; if (vals[b] > mx) mx = vals[b]; }
        memset(&ad, 0, sizeof ad);
        ad.x = 20 + gx + (j % ncol) * (pw + gx); ad.y = 50 + (j / ncol) * (ph + gy);
        ad.w = pw; ad.h = ph;
        ad.xmin = 0; ad.xmax = 1; ad.ymin = 0; ad.ymax = 1.15 * mx;
        ad.xlabel = "normalised rank r/(N+1)"; ad.ylabel = "count";
        if (names && names[j]) {
            if (pvalues) snprintf(title, sizeof title, "%s  (p = %.2g)", names[j], pvalues[j]);
            else snprintf(title, sizeof title, "%s", names[j]);
        } else {
            if (pvalues) snprintf(title, sizeof title, "theta_%d  (p = %.2g)", j, pvalues[j]);
            else snprintf(title, sizeof title, "theta_%d", j);
        }
        ad.title = title;
        ad.n_xticks = 4; ad.legend = -1;
        st = ppd_plot_axes_begin(&ax, &svg, &ad, err);
        if (st) goto done;
        memset(&ls, 0, sizeof ls);
        bx[0] = 0; bx[1] = 1; blo[0] = blo[1] = band_lo; bhi[0] = bhi[1] = band_hi;
        ls.color = "#888888"; ls.opacity = 0.3;
        ppd_plot_band(&ax, bx, blo, bhi, 2, &ls);
        memset(&ls, 0, sizeof ls);
        ls.color = "#1f77b4"; ls.width = 1.6;
        ppd_plot_step(&ax, edges, vals, (size_t)B, &ls);
        /* expectation per bin (constant when B divides N+1) */
        memset(&ls, 0, sizeof ls);
        ls.color = "#000000"; ls.dash = "5,3"; ls.width = 1.2;
        {
            double xs[2 * 64 + 2], ys[2 * 64 + 2];
            int n = 0;
            if (B <= 64) {
                for (b = 0; b < B; b++) { xs[n] = edges[b]; ys[n++] = expect[b]; xs[n] = edges[b + 1]; ys[n++] = expect[b]; }
                ppd_plot_line(&ax, xs, ys, (size_t)n, &ls);
            } else {
                ppd_plot_hline(&ax, expect[0], &ls);
            }
        }
        st = ppd_plot_axes_end(&ax);
        if (st) goto done;
    }
    st = ppd_svg_save(&svg, path, err);
done:
    ppd_free(NULL, edges); ppd_free(NULL, vals); ppd_free(NULL, ex);
    ppd_svg_free(&svg);
    return st;
}

PPD_API ppd_status ppd_plot_fig_dap(const char *path, int D, const char *const *names, int B, const double *edges,
                                    const int *prior_hist, const int *dap_hist, const double *ks_p, int M,
                                    ppd_err *err) {
    const char *col_prior = "#7f7f7f", *col_dap = "#d62728";
    ppd_svg svg;
    int ncol, nrow, j, b;
    double pw = 210, ph = 150, gx = 70, gy = 78, W, H, *hp = NULL, *hd = NULL;
    ppd_status st = PPD_OK;
    if (!path || D < 1 || B < 1 || !edges || !prior_hist || !dap_hist)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_fig_dap: bad arguments (D=%d, B=%d)", D, B);
    for (j = 0; j < D; j++)
        for (b = 0; b < B; b++) {
            const double *e = edges + (size_t)j * (size_t)(B + 1);
            if (!(e[b + 1] > e[b]) || !isfinite(e[b]) || !isfinite(e[b + 1]))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_fig_dap: edges of parameter %d not increasing at %d", j, b);
        }
    ncol = D < 3 ? D : 3;
    nrow = (D + ncol - 1) / ncol;
    W = 50 + ncol * (pw + gx); H = 70 + nrow * (ph + gy);
    PPD__TRY(ppd_svg_begin(&svg, PPD__MAX(W, 560.0), H, NULL, err));
    hp = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)B);
    hd = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)B);
    if (!hp || !hd) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_fig_dap: out of memory"); goto done; }
    {
        char t[160];
        snprintf(t, sizeof t, "Data-averaged posterior vs prior (%d test spectra): equal if calibrated", M);
        ppd_svg_text(&svg, 20, 24, t, 14, "start", 0.0, NULL);
        /* one legend for all panels */
        ppd_svg_rawf(&svg, "<line x1=\"20\" y1=\"42\" x2=\"44\" y2=\"42\" stroke=\"%s\" stroke-width=\"2.4\"/>\n", col_prior);
        ppd_svg_text(&svg, 50, 46, "prior (true \xce\xb8 of the test cases)", 11, "start", 0.0, NULL);
        ppd_svg_rawf(&svg, "<line x1=\"250\" y1=\"42\" x2=\"274\" y2=\"42\" stroke=\"%s\" stroke-width=\"1.5\"/>\n", col_dap);
        ppd_svg_text(&svg, 280, 46, "data-averaged posterior (one draw per case)", 11, "start", 0.0, NULL);
    }
    for (j = 0; j < D; j++) {
        ppd_plot_axes ax;
        ppd_plot_axes_desc ad;
        ppd_plot_style ls;
        const double *e = edges + (size_t)j * (size_t)(B + 1);
        double mx = 1.0;
        char title[128], xl[64];
        for (b = 0; b < B; b++) {
            hp[b] = prior_hist[(size_t)j * (size_t)B + (size_t)b];
            hd[b] = dap_hist[(size_t)j * (size_t)B + (size_t)b];
            mx = PPD__MAX(mx, PPD__MAX(hp[b], hd[b]));
        }
        if (names && names[j]) snprintf(xl, sizeof xl, "%s", names[j]);
        else snprintf(xl, sizeof xl, "theta_%d", j);
        memset(&ad, 0, sizeof ad);
        ad.x = 20 + gx + (j % ncol) * (pw + gx); ad.y = 70 + (j / ncol) * (ph + gy);
        ad.w = pw; ad.h = ph;
        ad.xmin = e[0]; ad.xmax = e[B]; ad.ymin = 0; ad.ymax = 1.15 * mx;
        ad.xlabel = xl; ad.ylabel = "count";
        if (ks_p && isfinite(ks_p[j])) { snprintf(title, sizeof title, "KS p = %.2g", ks_p[j]); ad.title = title; }
        ad.n_xticks = 4; ad.legend = -1;
        st = ppd_plot_axes_begin(&ax, &svg, &ad, err);
        if (st) goto done;
        memset(&ls, 0, sizeof ls);
        ls.color = col_prior; ls.width = 2.4;
        ppd_plot_step(&ax, e, hp, (size_t)B, &ls);
        ls.color = col_dap; ls.width = 1.5;
        ppd_plot_step(&ax, e, hd, (size_t)B, &ls);
        st = ppd_plot_axes_end(&ax);
        if (st) goto done;
    }
    st = ppd_svg_save(&svg, path, err);
done:
    ppd_free(NULL, hp); ppd_free(NULL, hd);
    ppd_svg_free(&svg);
    return st;
}

PPD_API ppd_status ppd_plot_fig_spectra(const char *path, int n_cases, int L, const double *v, const double *x_sim,
                                        const double *x_map, const char *const *case_titles, const char *xlabel,
                                        ppd_err *err) {
    ppd_svg svg;
    int ncol, nrow, c, l;
    double pw = 300, ph = 170, rh = 70, gx = 80, gy = 90, W, H, *res = NULL;
    ppd_status st = PPD_OK;
    if (!path || n_cases < 1 || L < 2 || !v || !x_sim || !x_map)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_fig_spectra: bad arguments (n_cases=%d, L=%d)", n_cases, L);
    ncol = n_cases < 2 ? 1 : 2;
    nrow = (n_cases + ncol - 1) / ncol;
    W = 50 + ncol * (pw + gx); H = 60 + nrow * (ph + rh + 8 + gy);
    PPD__TRY(ppd_svg_begin(&svg, W, H, NULL, err));
    res = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)L);
    if (!res) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_fig_spectra: out of memory"); goto done; }
    ppd_svg_text(&svg, 20, 26, "Simulated spectra (red) and forward-modelled spectra of the MAP (green)", 14, "start", 0.0, NULL);
    for (c = 0; c < n_cases; c++) {
        ppd_plot_axes ax;
        ppd_plot_axes_desc ad;
        ppd_plot_style ls;
        const double *xs = x_sim + (size_t)c * (size_t)L, *xm = x_map + (size_t)c * (size_t)L;
        double ymax = -INFINITY, ymin = INFINITY, rmax = 0, x0, y0;
        char title[96];
        for (l = 0; l < L; l++) {
            if (isfinite(xs[l])) { ymax = PPD__MAX(ymax, xs[l]); ymin = PPD__MIN(ymin, xs[l]); }
            if (isfinite(xm[l])) { ymax = PPD__MAX(ymax, xm[l]); ymin = PPD__MIN(ymin, xm[l]); }
            res[l] = xs[l] - xm[l];
            if (isfinite(res[l])) rmax = PPD__MAX(rmax, fabs(res[l]));
        }
        if (!isfinite(ymax)) { ymax = 1; ymin = 0; }
        /* start at 0 for line-only spectra; zoom in on continuum-normalised ones */
        if (ymin >= 0 && ymin < 0.3 * ymax) ymin = 0;
        else { double span = ymax - ymin; ymin -= 0.05 * (span > 0 ? span : 1.0); }
        if (!(rmax > 0)) rmax = 1e-3 * (ymax - ymin + 1e-300);
        x0 = 20 + gx + (c % ncol) * (pw + gx); y0 = 60 + (c / ncol) * (ph + rh + 8 + gy);
        memset(&ad, 0, sizeof ad);
        ad.x = x0; ad.y = y0; ad.w = pw; ad.h = ph;
        ad.xmin = v[0]; ad.xmax = v[L - 1]; ad.ymin = ymin; ad.ymax = ymax + 0.25 * (ymax - ymin);
        ad.no_xtick_labels = 1; ad.ylabel = "flux [norm.]";
        if (case_titles && case_titles[c]) ad.title = case_titles[c];
        else { snprintf(title, sizeof title, "test case %d", c); ad.title = title; }
        st = ppd_plot_axes_begin(&ax, &svg, &ad, err);
        if (st) goto done;
        memset(&ls, 0, sizeof ls);
        ls.color = "#d62728"; ls.width = 1.8; ls.label = "simulated";
        ppd_plot_line(&ax, v, xs, (size_t)L, &ls);
        ls.color = "#2ca02c"; ls.width = 1.4; ls.dash = "6,3"; ls.label = "MAP model";
        ppd_plot_line(&ax, v, xm, (size_t)L, &ls);
        st = ppd_plot_axes_end(&ax);
        if (st) goto done;
        memset(&ad, 0, sizeof ad);
        ad.x = x0; ad.y = y0 + ph + 8; ad.w = pw; ad.h = rh;
        ad.xmin = v[0]; ad.xmax = v[L - 1]; ad.ymin = -1.15 * rmax; ad.ymax = 1.15 * rmax;
        ad.n_yticks = 3; ad.ylabel = "resid.";
        ad.xlabel = xlabel ? xlabel : "v [km/s]";
        ad.legend = -1;
        st = ppd_plot_axes_begin(&ax, &svg, &ad, err);
        if (st) goto done;
        memset(&ls, 0, sizeof ls);
        ls.color = "#888888"; ls.width = 0.8; ls.dash = "3,3";
        ppd_plot_hline(&ax, 0.0, &ls);
        ls.color = "#444444"; ls.width = 1.0; ls.dash = NULL;
        ppd_plot_line(&ax, v, res, (size_t)L, &ls);
        st = ppd_plot_axes_end(&ax);
        if (st) goto done;
    }
    st = ppd_svg_save(&svg, path, err);
done:
    ppd_free(NULL, res);
    ppd_svg_free(&svg);
    return st;
}

PPD_API ppd_status ppd_plot_fig_curves(const char *path, const ppd_plot_curve_panel *panels, int n_panels, ppd_err *err) {
    ppd_svg svg;
    int p, c, e;
    double pw = 330, ph = 230, gx = 90, W, H;
    ppd_status st = PPD_OK;
    if (!path || !panels || n_panels < 1 || n_panels > 8)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_fig_curves: n_panels=%d, want 1..8", n_panels);
    W = 50 + n_panels * (pw + gx); H = ph + 120;
    PPD__TRY(ppd_svg_begin(&svg, W, H, NULL, err));
    for (p = 0; p < n_panels; p++) {
        const ppd_plot_curve_panel *pp = &panels[p];
        ppd_plot_axes ax;
        ppd_plot_axes_desc ad;
        double ymin = INFINITY, ymax = -INFINITY, *xs = NULL;
        int nmax = 1;
        for (c = 0; c < pp->n_curves; c++) {
            if (pp->curves[c].n > nmax) nmax = pp->curves[c].n;
            for (e = 0; e < pp->curves[c].n; e++) {
                double y = pp->curves[c].y[e];
                if (!isfinite(y) || (pp->ylog && !(y > 0))) continue;
                ymin = PPD__MIN(ymin, y); ymax = PPD__MAX(ymax, y);
            }
        }
        if (!isfinite(ymin)) { ymin = pp->ylog ? 0.1 : 0; ymax = 1; }
        memset(&ad, 0, sizeof ad);
        ad.x = 20 + gx + p * (pw + gx); ad.y = 50; ad.w = pw; ad.h = ph;
        ad.xmin = 1; ad.xmax = nmax > 1 ? nmax : 2;
        ad.ylog = pp->ylog;
        if (pp->ylog) { ad.ymin = ymin / 1.3; ad.ymax = ymax * 1.3; }
        else { double pad = 0.06 * (ymax - ymin); if (!(pad > 0)) pad = 0.5; ad.ymin = ymin - pad; ad.ymax = ymax + pad; }
        ad.xlabel = "epoch"; ad.ylabel = pp->ylabel ? pp->ylabel : "loss"; ad.title = pp->title;
        st = ppd_plot_axes_begin(&ax, &svg, &ad, err);
        if (st) goto done;
        xs = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)nmax);
        if (!xs) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_fig_curves: out of memory"); goto done; }
        for (e = 0; e < nmax; e++) xs[e] = e + 1;
        for (c = 0; c < pp->n_curves; c++) {
            ppd_plot_style ls;
            memset(&ls, 0, sizeof ls);
            ls.color = ppd__plot_color(pp->curves[c].color, c);
            ls.label = pp->curves[c].label;
            ls.width = 1.6;
            if (c == 1) ls.dash = "6,3";
            ppd_plot_line(&ax, xs, pp->curves[c].y, (size_t)pp->curves[c].n, &ls);
            if (pp->curves[c].n == 1) { ls.marker = 3; ppd_plot_points(&ax, xs, pp->curves[c].y, 1, &ls); }
        }
        ppd_free(NULL, xs);
        st = ppd_plot_axes_end(&ax);
        if (st) goto done;
    }
    st = ppd_svg_save(&svg, path, err);
done:
    ppd_svg_free(&svg);
    return st;
}

PPD_API ppd_status ppd_plot_fig_coverage(const char *path, int D, const char *const *names, const double *levels,
                                         int n_levels, const double *cov_marg, const double *cov_hpd,
                                         const double *tarp_alpha, const double *tarp_ecp, int n_tarp, ppd_err *err) {
    ppd_svg svg;
    ppd_plot_axes ax;
    ppd_plot_axes_desc ad;
    ppd_plot_style ls;
    double diag[2] = { 0, 1 };
    int j;
    ppd_status st;
    char nm[64];
    if (!path || D < 1 || !levels || n_levels < 1 || !cov_marg)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_fig_coverage: bad arguments");
    PPD__TRY(ppd_svg_begin(&svg, 620, PPD__MAX(470.0, 60.0 + 15.0 * D + 110.0), NULL, err));
    memset(&ad, 0, sizeof ad);
    ad.x = 80; ad.y = 40; ad.w = 380; ad.h = 380;
    ad.xmin = 0; ad.xmax = 1; ad.ymin = 0; ad.ymax = 1;
    ad.xlabel = "credibility level"; ad.ylabel = "expected coverage"; ad.title = "Coverage: marginal, joint HPD, TARP";
    ad.legend = -1;   /* keys are drawn in the right-hand column */
    st = ppd_plot_axes_begin(&ax, &svg, &ad, err);
    if (st) { ppd_svg_free(&svg); return st; }
    memset(&ls, 0, sizeof ls);
    ls.color = "#000000"; ls.dash = "4,4"; ls.width = 1.0;
    ppd_plot_line(&ax, diag, diag, 2, &ls);
    for (j = 0; j < D; j++) {
        memset(&ls, 0, sizeof ls);
        ls.color = ppd__plot_palette[j & 7]; ls.width = 1.0; ls.opacity = 0.8;
        ppd_plot_line(&ax, levels, cov_marg + (size_t)j * (size_t)n_levels, (size_t)n_levels, &ls);
        /* right-hand side labels instead of a long legend */
        snprintf(nm, sizeof nm, "%s", names && names[j] ? names[j] : "theta");
        ppd_svg_text(&svg, 470, 66 + 15.0 * j, nm, 10, "start", 0.0, ppd__plot_palette[j & 7]);
    }
    if (cov_hpd && isfinite(cov_hpd[0])) {
        memset(&ls, 0, sizeof ls);
        ls.color = "#000000"; ls.width = 2.4; ls.label = "joint HPD";
        ppd_plot_line(&ax, levels, cov_hpd, (size_t)n_levels, &ls);
    }
    if (tarp_alpha && tarp_ecp && n_tarp > 1) {
        memset(&ls, 0, sizeof ls);
        ls.color = "#d62728"; ls.width = 2.0; ls.dash = "7,3"; ls.label = "TARP";
        ppd_plot_line(&ax, tarp_alpha, tarp_ecp, (size_t)n_tarp, &ls);
    }
    ppd_svg_text(&svg, 470, 50, "marginal (central):", 10, "start", 0.0, "#555");
    {
        double yk = 66 + 15.0 * D + 14;
        if (cov_hpd && isfinite(cov_hpd[0])) {
            ppd_svg_rawf(&svg, "<line x1=\"470\" y1=\"%.1f\" x2=\"492\" y2=\"%.1f\" stroke=\"#000\" stroke-width=\"2.4\"/>\n", yk - 4, yk - 4);
            ppd_svg_text(&svg, 497, yk, "joint HPD", 10, "start", 0.0, NULL);
            yk += 15;
        }
        if (tarp_alpha && tarp_ecp && n_tarp > 1) {
            ppd_svg_rawf(&svg, "<line x1=\"470\" y1=\"%.1f\" x2=\"492\" y2=\"%.1f\" stroke=\"#d62728\" stroke-width=\"2\" "
                         "stroke-dasharray=\"7,3\"/>\n", yk - 4, yk - 4);
            ppd_svg_text(&svg, 497, yk, "TARP", 10, "start", 0.0, NULL);
            yk += 15;
        }
        ppd_svg_rawf(&svg, "<line x1=\"470\" y1=\"%.1f\" x2=\"492\" y2=\"%.1f\" stroke=\"#000\" stroke-width=\"1\" "
                     "stroke-dasharray=\"4,4\"/>\n", yk - 4, yk - 4);
        ppd_svg_text(&svg, 497, yk, "calibrated", 10, "start", 0.0, NULL);
        ppd_svg_text(&svg, 470, yk + 22, "below diagonal:", 9, "start", 0.0, "#555");
        ppd_svg_text(&svg, 470, yk + 34, "over-confident", 9, "start", 0.0, "#555");
    }
    st = ppd_plot_axes_end(&ax);
    if (st == PPD_OK) st = ppd_svg_save(&svg, path, err);
    ppd_svg_free(&svg);
    return st;
}
#endif /* PPD_NO_PLOT */

#endif /* PPDSBI_IMPLEMENTATION */

/* >>license
   ---------------------------------------------------------------------------
   This software is available under either of these licences, at your choice.
   A) MIT License. Copyright (c) 2026 the ppdsbi authors. Permission is hereby
   granted, free of charge, to any person obtaining a copy of this software
   and associated documentation files (the "Software"), to deal in the Software
   without restriction, including without limitation the rights to use, copy,
   modify, merge, publish, distribute, sublicense, and/or sell copies of the
   Software, and to permit persons to whom the Software is furnished to do so,
   subject to the following conditions: The above copyright notice and this
   permission notice shall be included in all copies or substantial portions
   of the Software. THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY
   KIND, EXPRESS OR IMPLIED.
   B) Public domain (www.unlicense.org): anyone is free to copy, modify,
   publish, use, compile, sell, or distribute this software, for any purpose,
   commercial or non-commercial, and by any means.
   --------------------------------------------------------------------------- */

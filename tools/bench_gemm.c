/* bench_gemm: GFLOP/s of ppd_sgemm / ppd_sgemm_mt at the shapes the networks
   use (see ../shared/bench/README.md for the OpenBLAS peer table), 1 and 2
   threads, median of 7 repeats of >= 30 ms each after a warm-up.
   One JSON line per figure. If libopenblas.so can be loaded at run time
   (apt-get install libopenblas-dev), cblas_sgemm is timed in the same run
   with OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE unset (the README's "tuned"
   peer) and each ppd line carries "vs_openblas" = ppd / openblas (median of
   interleaved pairs). 1-thread lines also give thread-CPU-time figures
   ("gflops_cpu", "vs_openblas_cpu"), which other processes on the shared
   cores barely disturb; "load1" is the 1-minute load average at the start.
   Nothing extra is linked: the peer is found with dlopen. ppd runs through
   ppd_sgemm_mt_ws with a workspace allocated once (the training-loop use).
   The first line names the micro-kernel the run-time dispatch picked (and
   the CPU's SIMD flags); every ppd line carries it as "kernel".
   Options: --quick (fewer shapes, 3 repeats), --no-blas, --kernel-only
   (print that first line and exit), --kernel NAME
   (portable, avx2, avx512, neon: force one, e.g. to compare it with the
   dispatched one in the same sitting), --blas-asis (leave OPENBLAS_CORETYPE
   as the environment has it, e.g. Haswell: with --kernel avx2, an AVX2 vs
   AVX2 comparison on an AVX-512 machine), --shapes LIST (only the shapes
   of these 0-based indices into the table below, e.g. 5,6,12; for a quick
   interleaved look at a few), --threads N (only that thread count).
   2-thread ppd lines give the team the measured split settled on
   ("team": 1 or 2, 0 when the product is not split) and its measured
   1-thread / 2-thread time ratio ("team_speedup").                        */
#define _POSIX_C_SOURCE 200809L
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "bench.h"
#include <dlfcn.h>

typedef void (*cblas_sgemm_fn)(int, int, int, int, int, int, float, const float *, int, const float *, int,
                               float, float *, int);
typedef void (*blas_threads_fn)(int);

/* CPU time of the calling thread: with 1 thread both libraries compute in
   it, so this figure is insensitive to other processes sharing the cores. */
static double cpu_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static double load1(void) {
    double l = -1.0;
    FILE *f = fopen("/proc/loadavg", "r");
    if (f) { if (fscanf(f, "%lf", &l) != 1) l = -1.0; fclose(f); }
    return l;
}

typedef struct shape { const char *tag; int M, N, K, ta, tb; } shape;

static const shape shapes[] = {
    { "mlp", 128, 80, 80, 0, 0 },       { "mlp", 128, 80, 80, 0, 1 },
    { "mlp", 128, 256, 256, 0, 0 },     { "mlp", 128, 256, 256, 0, 1 },
    { "square", 512, 512, 512, 0, 0 },
    { "maf", 128, 80, 9, 0, 1 },        { "maf", 128, 18, 80, 0, 1 },
    { "maf_dW", 80, 80, 128, 1, 0 },    { "maf", 10000, 80, 80, 0, 1 },
    { "spender_mlp", 128, 128, 256, 0, 1 },
    { "spender_im2col", 256, 800, 1408, 0, 0 }, { "spender_im2col", 512, 73, 5376, 0, 0 },
    { "spender_im2col", 128, 4000, 5, 0, 0 },
};

typedef struct runner {
    cblas_sgemm_fn blas;
    blas_threads_fn blas_threads;
    const float *A, *B;
    float *C, *ws;
    size_t ws_n;
    ppd_gemm_kernel kernel;
} runner;

static void run_once(const runner *r, int use_blas, const shape *s, int threads) {
    int lda = s->ta ? s->M : s->K, ldb = s->tb ? s->K : s->N;
    if (use_blas)
        r->blas(101 /* RowMajor */, s->ta ? 112 : 111, s->tb ? 112 : 111, s->M, s->N, s->K, 1.0f, r->A, lda, r->B,
                ldb, 0.0f, r->C, s->N);
    else   /* the training-loop usage: a workspace allocated once */
        ppd_sgemm_kernel_mt_ws(r->kernel, s->ta, s->tb, s->M, s->N, s->K, 1.0f, r->A, lda, r->B, ldb, 0.0f, r->C, s->N,
                               threads, r->ws, r->ws_n);
}

/* Iterations that take about min_s seconds. */
static long calibrate(const runner *r, int use_blas, const shape *s, int threads, double min_s) {
    long iters = 1, i;
    double t0, dt;
    if (use_blas && r->blas_threads) r->blas_threads(threads);
    run_once(r, use_blas, s, threads);                 /* warm-up (thread pool, pages) */
    for (;;) {
        t0 = bench_now();
        for (i = 0; i < iters; i++) run_once(r, use_blas, s, threads);
        dt = bench_now() - t0;
        if (dt >= min_s / 4) break;
        iters *= 2;
    }
    return (long)((double)iters * min_s / dt) + 1;
}

/* Before a multi-threaded repeat that follows the other library's: a pause
   long enough for that library's idle workers to stop spinning (OpenBLAS
   spins ~2^28 cycles, ~0.1 s, after a call; OpenMP workers a few ms), so
   neither times its team against the other's busy-waiting threads. */
static void pause_for_pools(int threads) {
    struct timespec ts;
    if (threads < 2) return;
    ts.tv_sec = 0; ts.tv_nsec = 200000000L;
    nanosleep(&ts, NULL);
}

static double time_rep(const runner *r, int use_blas, const shape *s, int threads, long iters, double *cpu) {
    double t0, c0;
    long i;
    if (r->blas) pause_for_pools(threads);
    if (use_blas && r->blas_threads) r->blas_threads(threads);
    t0 = bench_now(); c0 = cpu_s();
    for (i = 0; i < iters; i++) run_once(r, use_blas, s, threads);
    *cpu = (cpu_s() - c0) / (double)iters;
    return (bench_now() - t0) / (double)iters;
}

/* The team the adaptive split settled on for this shape (the workspace
   header's slot; a 2-thread line prints it): the last choice (0 none yet:
   the product is not split, or not measured) and the measured 1-thread /
   n-thread time ratio. */
static void team_of(const runner *r, const shape *s, int threads, long *choice, double *speedup) {
    ppd__gemm_hdr h;
    ppd__gemm_kern kn;
    ppd__gemm_slot *sl;
    double p0, p1;
    *choice = 0; *speedup = 0.0;
    if (!r->ws) return;
    memcpy(&h, r->ws, sizeof h);
    if (h.tag != PPD__GEMM_HDR_TAG || !ppd__gemm_kern_get(r->kernel, &kn)) return;
    sl = ppd__gemm_slot_of(&h, s->ta, s->tb, s->M, s->N, s->K, threads, (int)kn.id);
    if (!sl->team.calls) return;   /* a fresh slot: this shape is not split */
    p0 = ppd__team_per(&sl->team, 0); p1 = ppd__team_per(&sl->team, 1);
    *choice = sl->team.choice;
    *speedup = p0 > 0.0 && p1 > 0.0 ? p0 / p1 : 0.0;
}

/* Median GFLOP/s over `reps` repeats of >= min_s seconds; when the peer is
   present its repeats are interleaved with ours so both see the same load
   (the machine is shared), and the ratio is the median of per-pair ratios.
   g[0..3] = ppd wall, blas wall, ppd thread-CPU, blas thread-CPU;
   ratio[0..1] = wall, thread-CPU. */
static void measure(const runner *r, const shape *s, int threads, int reps, double min_s, double *g, double *ratio) {
    double flop = 2.0 * s->M * s->N * (double)s->K, t[4][16], rr[2][16];
    long ip = calibrate(r, 0, s, threads, min_s), ib = r->blas ? calibrate(r, 1, s, threads, min_s) : 0;
    int k, j;
    for (k = 0; k < reps; k++) {
        t[0][k] = time_rep(r, 0, s, threads, ip, &t[2][k]);
        if (r->blas) {
            t[1][k] = time_rep(r, 1, s, threads, ib, &t[3][k]);
            rr[0][k] = t[1][k] / t[0][k];
            rr[1][k] = t[3][k] / t[2][k];
        }
    }
    for (j = 0; j < 4; j++) {
        g[j] = 0.0;
        if ((j & 1) && !r->blas) continue;
        qsort(t[j], (size_t)reps, sizeof t[j][0], bench_cmp_double);
        g[j] = flop / t[j][reps / 2] * 1e-9;
    }
    for (j = 0; j < 2; j++) {
        ratio[j] = 0.0;
        if (!r->blas) continue;
        qsort(rr[j], (size_t)reps, sizeof rr[j][0], bench_cmp_double);
        ratio[j] = rr[j][reps / 2];
    }
}

int main(int argc, char **argv) {
    runner r;
    void *lib = NULL;
    int quick = 0, no_blas = 0, i, th, reps;
    size_t q, nq = sizeof shapes / sizeof shapes[0], maxa = 0, maxb = 0, maxc = 0;
    float *A, *B, *C;
    ppd_rng rng;
    const char *kname = NULL;
    int kernel_only = 0, blas_asis = 0, only_th = 0;
    const char *only = NULL;
    const char *blas_env = "CORETYPE/L2 unset";
    memset(&r, 0, sizeof r);
    for (i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--quick")) quick = 1;
        else if (!strcmp(argv[i], "--no-blas")) no_blas = 1;
        else if (!strcmp(argv[i], "--kernel") && i + 1 < argc) kname = argv[++i];
        else if (!strcmp(argv[i], "--kernel-only")) kernel_only = 1;
        else if (!strcmp(argv[i], "--blas-asis")) blas_asis = 1;
        else if (!strcmp(argv[i], "--shapes") && i + 1 < argc) only = argv[++i];
        else if (!strcmp(argv[i], "--threads") && i + 1 < argc) only_th = atoi(argv[++i]);
    }
    if (kname) {
        int k;
        for (k = PPD_GEMM_PORTABLE; k <= PPD_GEMM_NEON; k++)
            if (!strcmp(kname, ppd_gemm_kernel_str((ppd_gemm_kernel)k))) r.kernel = (ppd_gemm_kernel)k;
        if (r.kernel == PPD_GEMM_AUTO || !ppd_gemm_kernel_supported(r.kernel)) {
            fprintf(stderr, "bench_gemm: kernel '%s' is not available on this CPU (dispatch picks %s)\n", kname,
                    ppd_gemm_kernel_name());
            return 2;
        }
    }
    reps = quick ? 3 : 7;
    printf("{\"bench\":\"sgemm_kernel\",\"dispatched\":\"%s\",\"used\":\"%s\"", ppd_gemm_kernel_name(),
           ppd_gemm_kernel_str(r.kernel == PPD_GEMM_AUTO ? ppd_gemm_kernel_best() : r.kernel));
#if (defined(__x86_64__) || defined(__i386__)) && (defined(__GNUC__) || defined(__clang__))
    printf(",\"cpu_avx2\":%d,\"cpu_fma\":%d,\"cpu_avx512f\":%d", __builtin_cpu_supports("avx2") != 0,
           __builtin_cpu_supports("fma") != 0, __builtin_cpu_supports("avx512f") != 0);
#endif
    printf(",\"load1\":%.2f}\n", load1());
    if (kernel_only) return 0;
    if (!no_blas) {
        /* the README's tuned peer: let OpenBLAS pick its AVX-512 kernel */
        if (blas_asis) blas_env = getenv("OPENBLAS_CORETYPE") ? getenv("OPENBLAS_CORETYPE") : "as is";
        else {
            unsetenv("OPENBLAS_CORETYPE");
            unsetenv("OPENBLAS_L2_SIZE");
        }
        lib = dlopen("libopenblas.so.0", RTLD_NOW | RTLD_LOCAL);
        if (!lib) lib = dlopen("libopenblas.so", RTLD_NOW | RTLD_LOCAL);
        if (lib) {
            void *f = dlsym(lib, "cblas_sgemm"), *g = dlsym(lib, "openblas_set_num_threads");
            /* object -> function pointer via memcpy (ISO C forbids the cast) */
            if (f) memcpy(&r.blas, &f, sizeof f);
            if (g) memcpy(&r.blas_threads, &g, sizeof g);
        }
    }
    for (q = 0; q < nq; q++) {
        const shape *s = &shapes[q];
        size_t a = (size_t)s->M * s->K, b = (size_t)s->K * s->N, c = (size_t)s->M * s->N;
        if (a > maxa) maxa = a;
        if (b > maxb) maxb = b;
        if (c > maxc) maxc = c;
    }
    A = (float *)malloc(maxa * sizeof(float));
    B = (float *)malloc(maxb * sizeof(float));
    C = (float *)malloc(maxc * sizeof(float));
    if (!A || !B || !C) { fprintf(stderr, "bench_gemm: out of memory\n"); return 3; }
    ppd_rng_seed(&rng, 1, 0);
    for (q = 0; q < maxa; q++) A[q] = ppd_rng_uniform_f(&rng) - 0.5f;
    for (q = 0; q < maxb; q++) B[q] = ppd_rng_uniform_f(&rng) - 0.5f;
    r.A = A; r.B = B; r.C = C;
    r.ws_n = ppd_sgemm_ws_max_floats(2);
    r.ws = (float *)malloc((r.ws_n ? r.ws_n : 1) * sizeof(float));
    if (!r.ws) { fprintf(stderr, "bench_gemm: out of memory\n"); return 3; }
    for (q = 0; q < nq; q++) {
        const shape *s = &shapes[q];
        char op[3];
        if (quick && q >= 5) break;
        if (only) {
            const char *o = only;
            int hit = 0;
            while (*o) {
                char *e;
                long v = strtol(o, &e, 10);
                if (e == o) break;
                hit |= v == (long)q;
                o = *e == ',' ? e + 1 : e;
            }
            if (!hit) continue;
        }
        op[0] = s->ta ? 'T' : 'N'; op[1] = s->tb ? 'T' : 'N'; op[2] = '\0';
        for (th = 1; th <= 2; th++) {
            double g[4], ratio[2], l0 = load1();
            if (only_th && th != only_th) continue;
            measure(&r, s, th, reps, 0.03, g, ratio);
            if (r.blas) {
                printf("{\"bench\":\"sgemm\",\"impl\":\"openblas\",\"shape\":\"%s\",\"op\":\"%s\",\"M\":%d,\"N\":%d,\"K\":%d,"
                       "\"threads\":%d,\"gflops\":%.2f", s->tag, op, s->M, s->N, s->K, th, g[1]);
                if (th == 1) printf(",\"gflops_cpu\":%.2f", g[3]);
                printf(",\"env\":\"%s\",\"load1\":%.2f}\n", blas_env, l0);
            }
            printf("{\"bench\":\"sgemm\",\"impl\":\"ppd\",\"shape\":\"%s\",\"op\":\"%s\",\"M\":%d,\"N\":%d,\"K\":%d,"
                   "\"threads\":%d,\"gflops\":%.2f", s->tag, op, s->M, s->N, s->K, th, g[0]);
            if (th == 1) printf(",\"gflops_cpu\":%.2f", g[2]);
            if (r.blas) {
                printf(",\"vs_openblas\":%.3f", ratio[0]);
                if (th == 1) printf(",\"vs_openblas_cpu\":%.3f", ratio[1]);
            }
            if (th > 1) {
                long choice;
                double sp;
                team_of(&r, s, th, &choice, &sp);
                printf(",\"team\":%ld,\"team_speedup\":%.2f", choice, sp);
            }
            printf(",\"kernel\":\"%s\",\"load1\":%.2f}\n",
                   ppd_gemm_kernel_str(r.kernel == PPD_GEMM_AUTO ? ppd_gemm_kernel_best() : r.kernel), l0);
            fflush(stdout);
        }
    }
    free(A); free(B); free(C); free(r.ws);
    if (lib) dlclose(lib);
    return 0;
}

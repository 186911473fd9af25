/* >>gemm tests: ppd_sgemm / ppd_sgemm_mt against a naive triple loop
   accumulated in double, for odd shapes, all four transpose combinations,
   padded leading dimensions and alpha/beta cases.
   Criterion per element: |C - C_ref| <= 1e-5 * (|alpha| sum_k |a_ik b_kj|
   + |beta c_ij|) -- the classical dot-product error bound (K eps_f |a||b|,
   and K <= 129 gives <= 8e-6) made scale-aware, so cancellation in C_ref
   cannot make a correct result fail; a wrong index or a missed tile is off
   by O(|a||b|) and fails. */
#include "pt.h"
#include "../ppdsbi.h"
#include <stdlib.h>

static void fill(ppd_rng *r, float *x, size_t n) {
    size_t i;
    for (i = 0; i < n; i++) x[i] = 2.0f * ppd_rng_uniform_f(r) - 1.0f;
}

/* Returns 1 when every element is within the bound. kernel AUTO with
   threads 0 goes through ppd_sgemm, else ppd_sgemm_kernel_mt_ws. */
static int gemm_case_k(pt *T, ppd_gemm_kernel kernel, int ta, int tb, int M, int N, int K, float alpha, float beta,
                       int pad, int threads) {
    ppd_rng r;
    int lda = (ta ? M : K) + pad, ldb = (tb ? K : N) + pad, ldc = N + pad;
    size_t na = (size_t)(ta ? K : M) * lda, nb = (size_t)(tb ? N : K) * ldb, nc = (size_t)M * ldc;
    float *A = (float *)malloc((na ? na : 1) * sizeof(float));
    float *B = (float *)malloc((nb ? nb : 1) * sizeof(float));
    float *C = (float *)malloc(nc * sizeof(float));
    float *C0 = (float *)malloc(nc * sizeof(float));
    int i, j, p, ok = 1;
    double worst = 0.0;
    ppd_status st;
    ppd_rng_seed(&r, (uint64_t)(M * 131 + N * 17 + K), (uint64_t)(ta * 2 + tb));
    fill(&r, A, na); fill(&r, B, nb); fill(&r, C0, nc);
    if (beta == 0.0f) for (i = 0; i < M; i++) C0[(size_t)i * ldc] = NAN;  /* beta 0 must overwrite NaN */
    memcpy(C, C0, nc * sizeof(float));
    if (kernel != PPD_GEMM_AUTO)
        st = ppd_sgemm_kernel_mt_ws(kernel, ta, tb, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc, threads, NULL, 0);
    else
        st = threads > 0 ? ppd_sgemm_mt(ta, tb, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc, threads)
                         : ppd_sgemm(ta, tb, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc);
    if (!PT_OK(T, st)) ok = 0;
    for (i = 0; i < M && ok; i++) {
        for (j = 0; j < N; j++) {
            double s = 0.0, sa = 0.0, ref, bound, c0 = C0[(size_t)i * ldc + j];
            for (p = 0; p < K; p++) {
                double a = ta ? A[(size_t)p * lda + i] : A[(size_t)i * lda + p];
                double b = tb ? B[(size_t)j * ldb + p] : B[(size_t)p * ldb + j];
                s += a * b; sa += fabs(a * b);
            }
            ref = (double)alpha * s + (beta == 0.0f ? 0.0 : (double)beta * c0);
            bound = 1e-5 * (fabs(alpha) * sa + (beta == 0.0f ? 0.0 : fabs((double)beta * c0))) + 1e-30;
            if (!(fabs((double)C[(size_t)i * ldc + j] - ref) <= bound)) {
                if (ok) PT_MSG(T, "%s ta=%d tb=%d %dx%dx%d alpha=%g beta=%g: C[%d,%d]=%.9g want %.9g", ppd_gemm_kernel_str(kernel), ta, tb, M, N, K,
                               (double)alpha, (double)beta, i, j, (double)C[(size_t)i * ldc + j], ref);
                ok = 0;
                break;
            }
            if (fabs((double)C[(size_t)i * ldc + j] - ref) / bound * 1e-5 > worst) worst = fabs((double)C[(size_t)i * ldc + j] - ref) / bound * 1e-5;
        }
        /* padding columns are never written */
        for (j = N; j < ldc && ok; j++)
            if (memcmp(&C[(size_t)i * ldc + j], &C0[(size_t)i * ldc + j], sizeof(float))) { ok = 0; PT_MSG(T, "padding written"); }
    }
    PT_CHECK(T, ok);
    free(A); free(B); free(C); free(C0);
    return ok;
}

static int gemm_case(pt *T, int ta, int tb, int M, int N, int K, float alpha, float beta, int pad, int threads) {
    return gemm_case_k(T, PPD_GEMM_AUTO, ta, tb, M, N, K, alpha, beta, pad, threads);
}

static void test_shapes_transposes(pt *T) {
    static const int shapes[][3] = { { 1, 1, 1 }, { 7, 13, 5 }, { 128, 80, 9 }, { 513, 257, 129 },
                                     { 6, 32, 256 }, { 97, 65, 300 }, { 2, 3, 1000 } };
    int q, ta, tb, nq = (int)(sizeof shapes / sizeof shapes[0]);
    for (q = 0; q < nq; q++) {
        if (pt_quick && shapes[q][0] > 500) continue;
        for (ta = 0; ta < 2; ta++)
            for (tb = 0; tb < 2; tb++)
                gemm_case(T, ta, tb, shapes[q][0], shapes[q][1], shapes[q][2], 1.0f, 0.0f, 0, 0);
    }
    if (pt_quick) gemm_case(T, 1, 1, 513, 257, 129, 1.0f, 0.0f, 0, 0);
}

static void test_alpha_beta_ld(pt *T) {
    static const float ab[][2] = { { 1.0f, 1.0f }, { 0.5f, 2.0f }, { -1.5f, 0.0f }, { 0.0f, 0.5f }, { 2.0f, -1.0f } };
    int q, ta, tb;
    for (q = 0; q < 5; q++)
        for (ta = 0; ta < 2; ta++)
            for (tb = 0; tb < 2; tb++) {
                gemm_case(T, ta, tb, 7, 13, 5, ab[q][0], ab[q][1], 3, 0);
                gemm_case(T, ta, tb, 37, 41, 300, ab[q][0], ab[q][1], 5, 0);
            }
    /* big one with padded strides, both transposed */
    gemm_case(T, 1, 0, 130, 70, 260, 0.75f, -0.5f, 7, 0);
}

static void test_threads_bitwise(pt *T) {
    /* Same summation order for any split: results are bitwise identical.
       410 x 171 x 470 = 66 MFLOP is above the split threshold (64). */
    int M = 410, N = 171, K = 470, th, ta, tb;
    size_t nc = (size_t)M * N;
    size_t nab = (size_t)(M > N ? M : N) * K;
    float *A = (float *)malloc(nab * sizeof(float)), *B = (float *)malloc(nab * sizeof(float));
    float *C1 = (float *)malloc(nc * sizeof(float)), *C2 = (float *)malloc(nc * sizeof(float));
    ppd_rng r;
    ppd_rng_seed(&r, 5, 5);
    fill(&r, A, nab); fill(&r, B, nab);
    for (ta = 0; ta < 2; ta++)
        for (tb = 0; tb < 2; tb++) {
            int sw;
            for (sw = 0; sw < 2; sw++) {   /* split over M, then (M and N swapped) over N */
                int m = sw ? N : M, n = sw ? M : N;
                PT_OK(T, ppd_sgemm(ta, tb, m, n, K, 1.0f, A, ta ? m : K, B, tb ? K : n, 0.0f, C1, n));
                for (th = 1; th <= 3; th++) {
                    PT_OK(T, ppd_sgemm_mt(ta, tb, m, n, K, 1.0f, A, ta ? m : K, B, tb ? K : n, 0.0f, C2, n, th));
                    PT_CHECK(T, memcmp(C1, C2, nc * sizeof(float)) == 0);
                }
            }
            gemm_case(T, ta, tb, M, N, K, 1.0f, 1.0f, 1, 2);
            gemm_case(T, ta, tb, 1100, 30, 1000, 1.0f, 0.0f, 0, 2);   /* split over M */
        }
    free(A); free(B); free(C1); free(C2);
}

static void test_degenerate_and_errors(pt *T) {
    float A[4] = { 1, 2, 3, 4 }, B[4] = { 1, 0, 0, 1 }, C[4] = { 1, 1, 1, 1 };
    /* K = 0: C = beta C */
    PT_OK(T, ppd_sgemm(0, 0, 2, 2, 0, 1.0f, A, 1, B, 2, 3.0f, C, 2));
    PT_CHECK(T, C[0] == 3.0f && C[3] == 3.0f);
    /* M = 0 or N = 0: nothing to do, OK even with NULL C */
    PT_OK(T, ppd_sgemm(0, 0, 0, 2, 2, 1.0f, A, 2, B, 2, 0.0f, NULL, 2));
    PT_EQ_STATUS(T, ppd_sgemm(0, 0, -1, 2, 2, 1.0f, A, 2, B, 2, 0.0f, C, 2), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(T, ppd_sgemm(0, 0, 2, 2, 2, 1.0f, A, 1, B, 2, 0.0f, C, 2), PPD_ERR_INVALID_ARG); /* lda < K */
    PT_EQ_STATUS(T, ppd_sgemm(0, 1, 2, 2, 2, 1.0f, A, 2, B, 1, 0.0f, C, 2), PPD_ERR_INVALID_ARG); /* ldb < K */
    PT_EQ_STATUS(T, ppd_sgemm(0, 0, 2, 2, 2, 1.0f, A, 2, B, 2, 0.0f, C, 1), PPD_ERR_INVALID_ARG); /* ldc < N */
    PT_EQ_STATUS(T, ppd_sgemm_mt(0, 0, 2, 2, 2, 1.0f, NULL, 2, B, 2, 0.0f, C, 2, 2), PPD_ERR_INVALID_ARG);
    /* identity product, exact */
    PT_OK(T, ppd_sgemm(0, 0, 2, 2, 2, 1.0f, A, 2, B, 2, 0.0f, C, 2));
    PT_CHECK(T, C[0] == 1.0f && C[1] == 2.0f && C[2] == 3.0f && C[3] == 4.0f);
}

/* A problem split over threads keeps its 1-vs-n timing in the workspace:
   whatever the workspace held before (garbage, NaN bytes, an odd address)
   and whichever team the timing picks on each of many calls, the result is
   the serial one, bit for bit. */
static void test_workspace_split(pt *T) {
    int M = 256, N = 128, K = 1024, call, v, same = 1;   /* 67 MFLOP: split at 2 threads */
    size_t n = ppd_sgemm_ws_floats(M, N, K, 2), i;
    float *A = (float *)malloc((size_t)M * K * sizeof(float)), *B = (float *)malloc((size_t)K * N * sizeof(float));
    float *C1 = (float *)malloc((size_t)M * N * sizeof(float)), *C2 = (float *)malloc((size_t)M * N * sizeof(float));
    float *ws = (float *)malloc((n + 1) * sizeof(float));
    ppd_rng r;
    ppd_rng_seed(&r, 7, 7);
    fill(&r, A, (size_t)M * K); fill(&r, B, (size_t)K * N);
    PT_CHECK(T, n > ppd_sgemm_ws_floats(M, N, K, 1) && n <= ppd_sgemm_ws_max_floats(2));
    PT_OK(T, ppd_sgemm(0, 1, M, N, K, 1.0f, A, K, B, K, 0.0f, C1, N));
    for (v = 0; v < 3; v++) {
        float *w = v == 2 ? ws + 1 : ws;   /* v 2: not 8-byte aligned */
        if (v == 0) memset(ws, 0xff, (n + 1) * sizeof(float));
        else for (i = 0; i <= n; i++) ws[i] = (float)ppd_rng_uniform_f(&r) * 1e30f;
        for (call = 0; call < 40; call++) {
            PT_OK(T, ppd_sgemm_mt_ws(0, 1, M, N, K, 1.0f, A, K, B, K, 0.0f, C2, N, 2, w, n));
            same &= memcmp(C1, C2, (size_t)M * N * sizeof(float)) == 0;
        }
    }
    PT_CHECK(T, same);
    free(A); free(B); free(C1); free(C2); free(ws);
}

static void test_workspace(pt *T) {
    /* caller workspace: same bits as the allocating path; too small rejected */
    int M = 150, N = 90, K = 300, th;
    float *A = (float *)malloc((size_t)M * K * sizeof(float)), *B = (float *)malloc((size_t)K * N * sizeof(float));
    float *C1 = (float *)malloc((size_t)M * N * sizeof(float)), *C2 = (float *)malloc((size_t)M * N * sizeof(float));
    ppd_rng r;
    ppd_rng_seed(&r, 6, 6);
    fill(&r, A, (size_t)M * K); fill(&r, B, (size_t)K * N);
    for (th = 1; th <= 2; th++) {
        size_t n = ppd_sgemm_ws_floats(M, N, K, th);
        float *ws = (float *)malloc((n ? n : 1) * sizeof(float));
        PT_CHECK(T, n <= ppd_sgemm_ws_max_floats(th));
        PT_OK(T, ppd_sgemm_mt(0, 1, M, N, K, 1.0f, A, K, B, K, 0.0f, C1, N, th));
        PT_CHECK(T, n > 0);
        PT_EQ_STATUS(T, ppd_sgemm_mt_ws(0, 1, M, N, K, 1.0f, A, K, B, K, 0.0f, C2, N, th, ws, n - 1),
                     PPD_ERR_INVALID_ARG);   /* one float short is refused */
        PT_OK(T, ppd_sgemm_mt_ws(0, 1, M, N, K, 1.0f, A, K, B, K, 0.0f, C2, N, th, ws, n));
        PT_CHECK(T, memcmp(C1, C2, (size_t)M * N * sizeof(float)) == 0);
        free(ws);
    }
    gemm_case(T, 0, 1, M, N, K, 1.0f, 0.0f, 0, 1);
    PT_CHECK(T, ppd_sgemm_ws_floats(2, 2, 2, 1) == 0);   /* tiny: direct loop, no workspace */
    free(A); free(B); free(C1); free(C2);
    test_workspace_split(T);
}

/* The kernel picked at run time is the best one cpuid reports, and the
   kernels a CPU lacks are refused. */
static void test_kernel_dispatch(pt *T) {
    ppd_gemm_kernel best = ppd_gemm_kernel_best(), want = PPD_GEMM_PORTABLE;
    float a = 1.0f, b = 2.0f, c = 0.0f;
#if defined(PPD_USE_OPENBLAS)
    want = PPD_GEMM_OPENBLAS;
#elif defined(PPD_NO_SIMD)
    want = PPD_GEMM_PORTABLE;
#elif (defined(__x86_64__) || defined(__i386__)) && (defined(__GNUC__) || defined(__clang__))
    if (__builtin_cpu_supports("avx512f")) want = PPD_GEMM_AVX512;
    else if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) want = PPD_GEMM_AVX2;
#elif defined(__aarch64__) && defined(__ARM_NEON)
    want = PPD_GEMM_NEON;
#endif
    fprintf(stderr, "    gemm kernel: %s (cpuid says %s)\n", ppd_gemm_kernel_name(), ppd_gemm_kernel_str(want));
    PT_CHECK(T, best == want);
    PT_CHECK(T, strcmp(ppd_gemm_kernel_name(), ppd_gemm_kernel_str(want)) == 0);
    PT_CHECK(T, ppd_gemm_kernel_supported(PPD_GEMM_PORTABLE) && ppd_gemm_kernel_supported(PPD_GEMM_AUTO));
    PT_CHECK(T, !ppd_gemm_kernel_supported((ppd_gemm_kernel)99));
    PT_EQ_STATUS(T, ppd_sgemm_kernel_mt_ws((ppd_gemm_kernel)99, 0, 0, 1, 1, 1, 1.0f, &a, 1, &b, 1, 0.0f, &c, 1, 1, NULL, 0),
                 PPD_ERR_UNSUPPORTED);
#if (defined(__x86_64__) || defined(__i386__)) && (defined(__GNUC__) || defined(__clang__)) && !defined(PPD_NO_SIMD) && \
    !defined(PPD_USE_OPENBLAS)
    PT_CHECK(T, ppd_gemm_kernel_supported(PPD_GEMM_AVX512) == (__builtin_cpu_supports("avx512f") != 0));
    if (!__builtin_cpu_supports("avx512f"))   /* refused, not run (it would fault) */
        PT_EQ_STATUS(T, ppd_sgemm_kernel_mt_ws(PPD_GEMM_AVX512, 0, 0, 1, 1, 1, 1.0f, &a, 1, &b, 1, 0.0f, &c, 1, 1, NULL, 0),
                     PPD_ERR_UNSUPPORTED);
    PT_CHECK(T, !ppd_gemm_kernel_supported(PPD_GEMM_NEON));
#endif
}

/* Every kernel this CPU runs, against the double reference, on shapes that
   exercise the edge tiles of each (mr 6 / 8, nr 8 / 16 / 32, K across a
   slab boundary), all transposes, alpha/beta and padded strides; and the
   vector kernels against each other bitwise (the same fused chain per
   element, as the >>gemm doc says). */
static void test_every_kernel(pt *T) {
    static const int shapes[][3] = { { 1, 1, 600 }, { 5, 7, 3 }, { 6, 16, 9 }, { 7, 17, 33 }, { 13, 31, 257 },
                                     { 25, 9, 80 }, { 49, 50, 130 }, { 131, 81, 19 }, { 128, 18, 80 } };
    static const ppd_gemm_kernel ks[] = { PPD_GEMM_PORTABLE, PPD_GEMM_AVX2, PPD_GEMM_AVX512, PPD_GEMM_NEON };
    int q, ta, tb, k, nq = (int)(sizeof shapes / sizeof shapes[0]), nrun = 0;
    for (k = 0; k < 4; k++) {
        if (!ppd_gemm_kernel_supported(ks[k])) continue;
        nrun++;
        for (q = 0; q < nq; q++)
            for (ta = 0; ta < 2; ta++)
                for (tb = 0; tb < 2; tb++) {
                    gemm_case_k(T, ks[k], ta, tb, shapes[q][0], shapes[q][1], shapes[q][2], 1.0f, 0.0f, 0, 1);
                    gemm_case_k(T, ks[k], ta, tb, shapes[q][0], shapes[q][1], shapes[q][2], -0.75f, 1.0f, 3, 1);
                    gemm_case_k(T, ks[k], ta, tb, shapes[q][0], shapes[q][1], shapes[q][2], 1.5f, 0.5f, 1, 1);
                }
        /* >= 64 MFLOP: split over threads (over N, then over M) */
        gemm_case_k(T, ks[k], 0, 1, 260, 401, 330, 1.0f, 0.0f, 0, 2);
        gemm_case_k(T, ks[k], 1, 0, 521, 70, 900, 1.0f, -1.0f, 2, 2);
    }
    PT_CHECK(T, nrun >= 1);
    {
        int M = 67, N = 83, K = 301, first = -1;
        size_t nc = (size_t)M * N;
        float *A = (float *)malloc((size_t)M * K * sizeof(float)), *B = (float *)malloc((size_t)K * N * sizeof(float));
        float *C0 = (float *)malloc(nc * sizeof(float)), *C1 = (float *)malloc(nc * sizeof(float));
        ppd_rng r;
        ppd_rng_seed(&r, 9, 9);
        fill(&r, A, (size_t)M * K); fill(&r, B, (size_t)K * N);
        for (k = 1; k < 4; k++) {
            if (!ppd_gemm_kernel_supported(ks[k])) continue;
            fill(&r, C1, nc);
            PT_OK(T, ppd_sgemm_kernel_mt_ws(ks[k], 0, 1, M, N, K, 0.5f, A, K, B, K, 0.0f, C1, N, 1, NULL, 0));
            if (first < 0) { first = k; memcpy(C0, C1, nc * sizeof(float)); }
            else PT_CHECK(T, memcmp(C0, C1, nc * sizeof(float)) == 0);
        }
        free(A); free(B); free(C0); free(C1);
    }
}

/* A narrow last sliver of B (N = 16 + 2, the MAF output layer) runs with
   two A slivers at once where two full ones remain: C rows computed in one
   M = 30 call (that path) equal the same rows from M = 6 calls (one sliver
   each, never that path) bitwise, for every kernel, transpose and beta. */
static void test_edge_paths_bitwise(pt *T) {
    enum { M = 30, N = 18, K = 80 };
    static const ppd_gemm_kernel ks[] = { PPD_GEMM_PORTABLE, PPD_GEMM_AVX2, PPD_GEMM_AVX512, PPD_GEMM_NEON };
    float A[M * K], B[K * N], C0[M * N], C1[M * N], Cb[M * N];
    ppd_rng r;
    int k, ta, tb, i0, same = 1;
    ppd_rng_seed(&r, 21, 0);
    fill(&r, A, (size_t)M * K); fill(&r, B, (size_t)K * N); fill(&r, Cb, (size_t)M * N);
    for (k = 0; k < 4; k++) {
        if (!ppd_gemm_kernel_supported(ks[k])) continue;
        for (ta = 0; ta < 2; ta++)
            for (tb = 0; tb < 2; tb++) {
                int lda = ta ? M : K, ldb = tb ? K : N;
                memcpy(C0, Cb, sizeof C0); memcpy(C1, Cb, sizeof C1);
                PT_OK(T, ppd_sgemm_kernel_mt_ws(ks[k], ta, tb, M, N, K, 0.5f, A, lda, B, ldb, 0.25f, C0, N, 1, NULL, 0));
                for (i0 = 0; i0 < M; i0 += 6)
                    PT_OK(T, ppd_sgemm_kernel_mt_ws(ks[k], ta, tb, 6, N, K, 0.5f, ta ? A + i0 : A + (size_t)i0 * K, lda,
                                                    B, ldb, 0.25f, C1 + (size_t)i0 * N, N, 1, NULL, 0));
                same &= memcmp(C0, C1, sizeof C0) == 0;
            }
    }
    PT_CHECK(T, same);
}

/* The encoder runs its fixed chunks with a team of 1 or n threads,
   whichever is measured faster (the first calls run n, calls 16-17 try 1,
   later probes the loser): the gradient must be bitwise the same on every
   call whichever team ran it. */
static void test_team_bits(pt *T) {
    ppd_enc e; ppd_enc_ws ws; ppd_enc_desc d; ppd_rng r; ppd_err err;
    int n = 6, L = 160, S = 3, call, i, same = 1;
    float *x = (float *)malloc((size_t)n * L * sizeof(float)), zt[6 * 3], *g0 = NULL;
    double loss, loss0 = 0.0;
    memset(&d, 0, sizeof d);
    d.n_in = L; d.n_latent = S;
    d.filters[0] = 4; d.filters[1] = 8; d.filters[2] = 8;
    ppd_rng_seed(&r, 11, 0);
    for (i = 0; i < n * L; i++) x[i] = 1.0f + ppd_rng_uniform_f(&r);
    for (i = 0; i < n * S; i++) zt[i] = (float)ppd_rng_normal(&r);
    if (!PT_OK(T, ppd_enc_create(&e, &d, &r, &err))) { free(x); return; }
    if (PT_OK(T, ppd_enc_ws_create_train(&ws, &e, 2, &err))) {
        g0 = (float *)malloc(e.n_params * sizeof(float));
        for (call = 0; call < 20; call++) {
            if (!PT_OK(T, ppd_enc_loss_grad(&e, &ws, x, zt, n, 5, 0, &loss, NULL))) break;
            if (call == 0) { memcpy(g0, e.grads, e.n_params * sizeof(float)); loss0 = loss; }
            else if (loss != loss0 || memcmp(g0, e.grads, e.n_params * sizeof(float))) same = 0;
        }
        PT_CHECK(T, same);
        free(g0);
        ppd_enc_ws_destroy(&ws);
    }
    ppd_enc_destroy(&e);
    free(x);
}

void test_gemm_team_choice(pt *T);   /* in test_impl.c, next to the implementation */
void test_gemm_team_header(pt *T);

const pt_case pt_suite_gemm[] = {
    { "team_bits", test_team_bits },
    { "team_choice", test_gemm_team_choice },
    { "team_header", test_gemm_team_header },
    { "kernel_dispatch", test_kernel_dispatch },
    { "every_kernel", test_every_kernel },
    { "edge_paths_bitwise", test_edge_paths_bitwise },
    { "workspace", test_workspace },
    { "shapes_transposes", test_shapes_transposes },
    { "alpha_beta_ld", test_alpha_beta_ld },
    { "threads_bitwise", test_threads_bitwise },
    { "degenerate_and_errors", test_degenerate_and_errors },
    { 0, 0 }
};

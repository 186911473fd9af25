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
   Threads: without a workspace only problems of >= 64 MFLOP are split
   (>= 32 MFLOP a thread); smaller ones run serially whatever n_threads
   says, because a fork/join per small GEMM loses to one core when the
   other is busy. With a workspace (ppd_sgemm_mt_ws) problems from 8 MFLOP
   on are split, and the team (1 or n) is the one measured faster for that
   shape. Parallelise over independent work items (samples, batch rows)
   around smaller calls.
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
   below 64 MFLOP (8 MFLOP with a workspace): serial. */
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
   it (for each of the last 8 shapes split; a team's first run, which pays
   the thread pool's start-up, is not counted): pass the same ws call after
   call and the team follows the machine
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

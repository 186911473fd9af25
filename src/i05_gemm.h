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
/* Bp[s][p][0:NR] = src[p * ld + s NR + 0:NR] for the n / NR whole slivers of
   an untransposed B (NR a multiple of 8): 8-float moves instead of the
   scalar gather, which cost a tenth of a K = 5 product (im2col). */
__attribute__((target("avx"))) static void ppd__sgemm_copy_slivers(const float *src, size_t ld, int kc, int n, int NR,
                                                                  float *PPD_RESTRICT dst) {
    int s, p, v;
    for (s = 0; s < n; s += NR)
        for (p = 0; p < kc; p++) {
            const float *a = src + (size_t)p * ld + s;
            float *d = dst + (size_t)s * kc + (size_t)p * NR;
            for (v = 0; v < NR; v += 8) _mm256_storeu_ps(d + v, _mm256_loadu_ps(a + v));
        }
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
    if (!trans_b && avx) {   /* rows of B are the slivers' rows: whole slivers as vector copies */
        int full = nc / NR * NR;
        ppd__sgemm_copy_slivers(B + (size_t)p0 * ldb + j0, (size_t)ldb, kc, full, NR, Bp);
        if (full < nc) ppd__sgemm_pack_a(1, B, ldb, j0 + full, nc - full, p0, kc, NR, Bp + (size_t)full * kc);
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

/* The common tile of a training step (all mr x nr live, alpha 1, C
   overwritten or accumulated) stored straight from the registers: the
   general row path above costs a spill of the accumulators and per-row
   tests, a third of a K = 9 tile's time. Same operations (acc * 1 is acc,
   acc + C is C + acc), so the same bits. */
#define PPD__SGEMM_STORE_FAST(P, W, NV, MRF)                                                   \
    if (mr == (MRF) && nr == (W) * (NV) && alpha == 1.0f && (bw == 0.0f || bw == 1.0f)) {      \
        int r_, v_;                                                                           \
        if (bw == 0.0f)                                                                       \
            for (r_ = 0; r_ < (MRF); r_++)                                                    \
                for (v_ = 0; v_ < (NV); v_++) P##_storeu_ps(C + (size_t)r_ * ldc + (W) * v_, acc[(NV) * r_ + v_]); \
        else                                                                                  \
            for (r_ = 0; r_ < (MRF); r_++)                                                    \
                for (v_ = 0; v_ < (NV); v_++) {                                               \
                    float *d_ = C + (size_t)r_ * ldc + (W) * v_;                              \
                    P##_storeu_ps(d_, P##_add_ps(acc[(NV) * r_ + v_], P##_loadu_ps(d_)));    \
                }                                                                             \
        return;                                                                               \
    }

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
    PPD__SGEMM_STORE_FAST(_mm256, 8, 2, 6)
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
    PPD__SGEMM_STORE_FAST(_mm256, 8, 1, 6)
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
    PPD__SGEMM_STORE_FAST(_mm256, 8, 1, 12)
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
    PPD__SGEMM_STORE_FAST(_mm512, 16, 2, 8)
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
    PPD__SGEMM_STORE_FAST(_mm512, 16, 1, 8)
    for (i = 0; i < mr; i++) ppd__sgemm_row_avx512(acc + i, 1, alpha, bw, C + (size_t)i * ldc, nr);
}
#undef PPD__SGEMM_ROW_X86
#undef PPD__SGEMM_STORE_FAST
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
   speed: the region's wall time per unit of work is kept for 1 and for n
   threads, each as the minimum of its last PPD__TEAM_WIN runs (noise from
   other processes only ever slows a run down, so one unlucky run does not
   count against a team), n is chosen when it is 1.25x faster and then kept
   while it stays 1.11x faster (hysteresis: between the two margins the
   choice does not flip), and the other team is re-measured in a burst of
   two calls every 16th call (every 64th when it was over 1.5x slower,
   beyond 3x about every 64 r-th, r the slowdown; the first call of a burst may pay for waking a sleeping worker).
   Before any 1-thread run, the process CPU time of a run of n threads
   (ISO C clock()) estimates the 1-thread time, so a long region (an encoder
   training step is seconds) is not run on 1 thread just to be measured; the
   first real 1-thread probe (the 4th call) replaces the estimate: when
   other sessions share the cores, the CPU share of the first run says
   little about the next ones (and n threads' spinning at the barriers
   counts against the share), so the estimate is not trusted for long. CPU
   time, not the chunks' wall times: when other sessions cap this process's
   CPU share, n threads each run at 1/n speed and their chunks' wall times
   would make n look n times faster than the 1 thread that gets the same
   share. Where clock() counts wall time instead (MSVC), the estimate equals
   n's own time, so 1 thread is measured at the next call, as before.
   The state lives in the caller's workspace (a GEMM's: its first floats),
   or in an object several
   threads may use at once (a flow's log_prob and sampling): it is read and
   written with OpenMP atomics, so concurrent callers never race; a lost
   update only changes which team runs next. */
#define PPD__TEAM_WIN 3
typedef struct ppd__team {
    long calls;
    long seen[2];     /* call count at the last record of team 1 | n; 0 never run */
    long nrec[2];     /* runs recorded into win (ring position) */
    long choice;      /* team of the last decision (0 none): the hysteresis */
    long est;         /* 1: win[0] holds estimates from team-n runs, no 1-thread run yet */
    double win[2][PPD__TEAM_WIN];   /* s/unit of recent runs, team 1 | n; 0 empty */
} ppd__team;

/* The estimate of team i (0: 1 thread, 1: n): min over its window, 0 unmeasured. */
PPD__PRIVATE double ppd__team_per(ppd__team *t, int i) {
    double best = 0.0, x;
    int k;
    for (k = 0; k < PPD__TEAM_WIN; k++) {
        PPD__OMP(omp atomic read)
        x = t->win[i][k];
        if (x > 0.0 && (best == 0.0 || x < best)) best = x;
    }
    return best;
}

PPD__PRIVATE int ppd__team_size(ppd__team *t, int nth) {
#if defined(_OPENMP)
    int best;
    long c, prev, est;
    double p0, p1;
    if (nth <= 1) return 1;
    PPD__OMP(omp atomic capture)
    c = ++t->calls;
    p0 = ppd__team_per(t, 0);
    p1 = ppd__team_per(t, 1);
    if (!(p1 > 0.0)) return nth;   /* unmeasured (0), or not a time at all */
    if (!(p0 > 0.0)) return 1;
    /* n must be 1.25x faster to be chosen: when other sessions cap this
       process's CPU share (Linux autogroups), 1 and n threads get the same
       CPU, their times differ by noise, and a team of n only adds barrier
       waits and the CPU its spinning workers burn. Once chosen it is kept
       while it is 1.11x faster, so noise around one margin cannot make the
       choice flip from call to call. */
    PPD__OMP(omp atomic read)
    prev = t->choice;
    PPD__OMP(omp atomic read)
    est = t->est;
    best = p1 < (prev == nth ? 0.9 : 0.8) * p0 ? nth : 1;
    if (prev != best) {
        PPD__OMP(omp atomic write)
        t->choice = best;
    }
    /* a probe of the loser costs (its slowdown - 1) calls' time, so a big
       loser is re-measured less often: every 16th call, every 64th beyond
       1.5x, beyond 3x every (power of 2 >= 64 r)th: 256th at 4x (a team of
       n woken on a busy machine ran a flow step 3-7x slower than 1 thread;
       a 0.15 ms GEMM whose worker waits for a core, 100x). Each keeps the
       probes to a few per cent of the time. A probe is two consecutive
       calls. While the 1-thread time is only an estimate, 1 thread runs at
       the 4th call (a 1-thread run that counts ends the estimate). */
    {
        double r = best == 1 ? p1 / p0 : p0 / p1;
        long every = est ? 4 : r > 3.0 ? 256 : r > 1.5 ? 64 : 16, ph;
        while (!est && r > 3.0 && every < 64.0 * r && every < (1L << 20)) every *= 2;
        ph = c % every;
        if (ph == 0 || ph == 1) return best == 1 ? nth : 1;
    }
    return best;
#else
    (void)t; (void)nth;
    return 1;
#endif
}

/* Process CPU seconds, for the 1-thread estimate: < 0 when not wanted (1
   thread already measured, or a team of 1) or not available. */
PPD__PRIVATE double ppd__team_cpu(void) {
    clock_t c = clock();
    return c == (clock_t)-1 ? -1.0 : (double)c / (double)CLOCKS_PER_SEC;
}
PPD__PRIVATE double ppd__team_cpu_start(ppd__team *t, int team) {
    long seen0;
    if (team <= 1) return -1.0;
    PPD__OMP(omp atomic read)
    seen0 = t->seen[0];
    return seen0 == 0 ? ppd__team_cpu() : -1.0;
}

PPD__PRIVATE double ppd__team_clock(void) {
#if defined(_OPENMP)
    return omp_get_wtime();
#else
    return 0.0;
#endif
}

static void ppd__team_push(ppd__team *t, int i, double x, int fresh) {
    long r;
    int k;
    if (x == 0.0) x = 1e-300;   /* measured, if below the clock resolution */
    if (fresh) {
        for (k = 0; k < PPD__TEAM_WIN; k++) {
            PPD__OMP(omp atomic write)
            t->win[i][k] = 0.0;
        }
    }
    PPD__OMP(omp atomic capture)
    r = t->nrec[i]++;
    if (r < 0) r = -r;
    PPD__OMP(omp atomic write)
    t->win[i][r % PPD__TEAM_WIN] = x;
}

/* Record a region run by `team` threads over `work` units in `seconds`;
   `busy` (0 if not known) is the process CPU time of a team of n's run,
   which estimates what 1 thread would take (used only until 1 thread has
   run; the spinning of a worker that waits at the barrier counts too, so
   it errs towards 1).
   The first run of a team shorter than 20 ms is not recorded: it pays for
   the thread pool's start-up (or the first page faults of a workspace),
   which made a team of 2 look over 3x slower than it was, so that it was
   re-tried only every 256th call. A run after a pause (over 4 calls: a probe
   of the losing team) starts the team's window afresh, so one probe burst
   that finds the loser now faster is enough to switch. */
#define PPD__TEAM_LONG_S 0.02
PPD__PRIVATE void ppd__team_record(ppd__team *t, int team, double seconds, double work, double busy) {
    long c, seen, est, seen0;
    int i = team > 1;
    if (!(work > 0.0) || !(seconds >= 0.0)) return;
    PPD__OMP(omp atomic read)
    c = t->calls;
    PPD__OMP(omp atomic read)
    seen = t->seen[i];
    PPD__OMP(omp atomic write)
    t->seen[i] = c > 0 ? c : 1;
    if (seen == 0 && seconds < PPD__TEAM_LONG_S) return;   /* the team's first run: start-up costs */
    PPD__OMP(omp atomic read)
    est = t->est;
    if (i == 1 && busy > 0.0) {
        PPD__OMP(omp atomic read)
        seen0 = t->seen[0];
        if (seen0 == 0) {   /* 1 thread never ran: its estimate */
            ppd__team_push(t, 0, busy / work, !est);
            PPD__OMP(omp atomic write)
            t->est = 1;
        }
    }
    if (i == 0 && est) {
        PPD__OMP(omp atomic write)
        t->est = 0;
    }
    ppd__team_push(t, i, seconds / work, seen == 0 || c - seen > 4 || (i == 0 && est));
}

/* How ppd_sgemm_mt_ws cuts the problem: `chunks` pieces of `step` rows
   (split over M) or columns (split over N), taken dynamically by `team`
   threads; chunks == 1 means serial. Without a caller workspace only big
   problems are split (>= 64 MFLOP, pieces of >= 16 MFLOP, ~0.2 ms of a
   core): a fork/join per small GEMM costs more than it gains when the
   other core is busy, and on a loaded machine the worker's wake-up can take
   a scheduler tick. With one, whose measured team falls back to 1 thread
   when splitting does not pay, problems from 8 MFLOP on are split (pieces
   >= 4 MFLOP): on free cores a 128 x 256 x 256 product (17 MFLOP, ~0.15
   ms) runs faster on 2. Pieces are handed out dynamically, so
   when the other core is busy the calling thread does most of the work
   instead of waiting for a slow half (the split never changes a bit).
   That is not enough on a loaded machine: the region's closing barrier
   still waits for the worker to be scheduled once, a few ms when other
   processes hold the cores (a 10000 x 80 x 80 product went from 1.3 to
   15 ms at load 9). So with a caller workspace the team is 1 or n by
   measurement (ppd__team, kept in the workspace's first floats behind a
   tag; a fresh or foreign workspace starts unmeasured). One workspace
   serves many shapes (the ad tape's serves every product of a training
   step), and a team's speed-up depends on the shape, so the header keeps
   one measurement per shape (and thread count, kernel) for the last
   PPD__GEMM_SLOTS shapes split (with one for all, a shape where 2 threads
   lose would keep a bigger one on 1 thread). */
#define PPD__GEMM_SLOTS 8
typedef struct ppd__gemm_slot { uint64_t key; ppd__team team; } ppd__gemm_slot;
typedef struct ppd__gemm_hdr { uint64_t tag, next; ppd__gemm_slot slot[PPD__GEMM_SLOTS]; } ppd__gemm_hdr;
#define PPD__GEMM_HDR_TAG 0x7070645f67656d6fULL   /* "ppd_gemo" (v3: per-shape slots, windowed teams) */

#ifndef PPD_USE_OPENBLAS
/* The header's slot for a problem (a new one replaces the oldest). */
static ppd__gemm_slot *ppd__gemm_slot_of(ppd__gemm_hdr *h, int ta, int tb, int M, int N, int K, int nth, int kern) {
    uint64_t key = 1469598103934665603ULL;
    int i, v[7];
    v[0] = ta; v[1] = tb; v[2] = M; v[3] = N; v[4] = K; v[5] = nth; v[6] = kern;
    for (i = 0; i < 7; i++) key = (key ^ (uint64_t)(unsigned)v[i]) * 1099511628211ULL;   /* FNV-1a */
    if (key == 0) key = 1;   /* 0 marks a free slot */
    for (i = 0; i < PPD__GEMM_SLOTS; i++)
        if (h->slot[i].key == key) return &h->slot[i];
    i = (int)(h->next++ % PPD__GEMM_SLOTS);
    memset(&h->slot[i], 0, sizeof h->slot[i]);
    h->slot[i].key = key;
    return &h->slot[i];
}
#endif
#define PPD__GEMM_HDR_FLOATS ((sizeof(ppd__gemm_hdr) + sizeof(float) - 1) / sizeof(float))

PPD__PRIVATE void ppd__sgemm_plan(int M, int N, int K, int n_threads, int measured, int *split_n, int *step,
                                  int *chunks, int *team) {
    int total, unit, want;
    double flop = 2.0 * M * (double)N * K;
    *split_n = N >= M;
    total = *split_n ? N : M;
    *step = total; *chunks = 1; *team = 1;
#if defined(_OPENMP) && !defined(PPD_USE_OPENBLAS)
    if (n_threads <= 1 || flop < (measured ? 8.0e6 : 64.0e6)) return;
    want = PPD__MIN(4 * n_threads, (int)(flop / (measured ? 4.0e6 : 16.0e6)));
    unit = *split_n ? PPD__GEMM_NR : 24;   /* 24: whole tiles of every kernel (mr 6 and 8) */
    *step = ((total + want - 1) / want + unit - 1) / unit * unit;
    *chunks = (total + *step - 1) / *step;
    *team = PPD__MIN(n_threads, *chunks);
#else
    (void)flop; (void)n_threads; (void)measured; (void)unit; (void)want;
#endif
}

PPD_API size_t ppd_sgemm_ws_floats(int M, int N, int K, int n_threads) {
    int split_n, step, chunks, team;
    if (M <= 0 || N <= 0 || K <= 0) return 0;
#ifdef PPD_USE_OPENBLAS
    (void)n_threads; (void)split_n; (void)step; (void)chunks; (void)team;
    return 0;
#else
    ppd__sgemm_plan(M, N, K, n_threads, 1, &split_n, &step, &chunks, &team);
    if (chunks == 1) return ppd__sgemm_ws_one(M, N, K, NULL) + (n_threads > 1 ? PPD__GEMM_HDR_FLOATS : 0);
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
    ppd__gemm_slot *slot = NULL;
    double t0 = 0.0, c0 = -1.0;
    int adapt = ws != NULL;
    memset(&hdr, 0, sizeof hdr);
    if (s != PPD_OK) return s;
#ifdef PPD_USE_OPENBLAS
    (void)n_threads; (void)ws; (void)ws_floats; (void)chunks; (void)split_n; (void)c; (void)step;
    (void)total; (void)team; (void)bad; (void)per; (void)own; (void)kn; (void)hdr; (void)slot; (void)t0; (void)c0;
    (void)adapt;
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
    ppd__sgemm_plan(M, N, K, n_threads, adapt, &split_n, &step, &chunks, &team);
    /* a serial product leaves the header alone: one workspace serves every
       product of an ad tape, and the split ones' measurements must survive */
    if (chunks == 1)
        return ppd__sgemm_serial(&kn, trans_a, trans_b, M, N, K, alpha, A, lda, B, ldb, beta, C, ldc,
                                 ws && n_threads > 1 ? ws + PPD__GEMM_HDR_FLOATS : ws);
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
        slot = ppd__gemm_slot_of(&hdr, trans_a, trans_b, M, N, K, n_threads, (int)kn.id);
        team = ppd__team_size(&slot->team, team);
        /* one thread over row pieces would pack all of B once per piece
           (a 512 x 73 x 5376 product ran at 0.8x its serial speed); its
           panel size does not depend on the rows, so it runs whole */
        if (team == 1 && !split_n) { chunks = 1; step = total; }
        ws += PPD__GEMM_HDR_FLOATS;
        c0 = ppd__team_cpu_start(&slot->team, team);   /* the CPU clock at the start, or < 0 */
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
        double w = ppd__team_clock() - t0;
        ppd__team_record(&slot->team, team, w, 2.0 * M * (double)N * K, c0 >= 0.0 ? ppd__team_cpu() - c0 : 0.0);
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


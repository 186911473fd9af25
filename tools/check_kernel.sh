#!/bin/sh
# The header compiled with plain `cc -O2 -std=c99` (no -march, no -fopenmp)
# must pick the best GEMM micro-kernel the CPU has: a tiny program prints the
# kernel ppd_sgemm selected and checks it against cpuid (x86:
# __builtin_cpu_supports; AArch64: neon; else portable), then checks one
# product against exact integers. Also built with PPD_NO_SIMD (must say
# portable). Usage: tools/check_kernel.sh   (run by tools/run_tests.sh)
set -u
cd "$(dirname "$0")/.."
CC=${CC:-cc}
dir=build/kernelcheck
mkdir -p "$dir"
cat > "$dir/k.c" <<'EOC'
#define PPDSBI_IMPLEMENTATION
#include "../../ppdsbi.h"
#include <stdio.h>
int main(void) {
    const char *want = "portable";
    float a[64 * 40], b[40 * 50], c[64 * 50];
    int i, j, p, bad = 0;
#if defined(PPD_NO_SIMD)
    want = "portable";
#elif (defined(__x86_64__) || defined(__i386__)) && (defined(__GNUC__) || defined(__clang__))
    if (__builtin_cpu_supports("avx512f")) want = "avx512";
    else if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) want = "avx2";
#elif defined(__aarch64__) && defined(__ARM_NEON)
    want = "neon";
#endif
    for (i = 0; i < 64 * 40; i++) a[i] = (float)(i % 7 - 3);
    for (i = 0; i < 40 * 50; i++) b[i] = (float)(i % 5 - 2);
    if (ppd_sgemm(0, 0, 64, 50, 40, 1.0f, a, 40, b, 50, 0.0f, c, 50) != PPD_OK) bad = 1;
    for (i = 0; i < 64; i++)
        for (j = 0; j < 50; j++) {
            float s = 0.0f;   /* small integers: exact in float in any order */
            for (p = 0; p < 40; p++) s += a[i * 40 + p] * b[p * 50 + j];
            if (c[i * 50 + j] != s) bad = 1;
        }
    printf("check-kernel: %s build picks %s, cpuid says %s%s\n", KC_LABEL, ppd_gemm_kernel_name(), want,
           bad ? ", WRONG PRODUCT" : "");
    return bad || strcmp(ppd_gemm_kernel_name(), want) != 0;
}
EOC
rc=0
$CC -O2 -std=c99 -DKC_LABEL='"cc -O2 -std=c99"' "$dir/k.c" -o "$dir/k" -lm && "$dir/k" || rc=1
$CC -O2 -std=c99 -DPPD_NO_SIMD -DKC_LABEL='"PPD_NO_SIMD"' "$dir/k.c" -o "$dir/k_nosimd" -lm && "$dir/k_nosimd" || rc=1
[ $rc = 0 ] && echo "check-kernel: ok" || echo "check-kernel: FAILED"
exit $rc

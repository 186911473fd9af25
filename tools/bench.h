/* bench.h: what the tools/bench_*.c programs (and tools/degeneracy.c) share:
   the wall and CPU clocks and the median of repeated timings. Include it
   after ppdsbi.h, with _POSIX_C_SOURCE defined first (clock_gettime). */
#ifndef PPD_BENCH_H
#define PPD_BENCH_H
#include <stdlib.h>
#include <time.h>

#if defined(__GNUC__) || defined(__clang__)
#define BENCH_UNUSED __attribute__((unused))
#else
#define BENCH_UNUSED
#endif

/* seconds on the monotonic clock */
BENCH_UNUSED static double bench_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* CPU seconds of this process, all threads */
BENCH_UNUSED static double bench_cpu(void) {
    struct timespec ts;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* qsort order of doubles, ascending */
BENCH_UNUSED static int bench_cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* median of n >= 1 values (sorts v) */
BENCH_UNUSED static double bench_median(double *v, int n) {
    qsort(v, (size_t)n, sizeof *v, bench_cmp_double);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}
#endif

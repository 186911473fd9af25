/* The one translation unit holding the implementation for the tests. */
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"

/* >>gemm: the 1-vs-n team choice (private, so tested here, where the
   implementation is) on synthetic timings; no clock involved. */
#include "pt.h"
#ifdef __cplusplus
extern "C" {   /* test_gemm.c (C) calls it; make cxx compiles this file as C++ */
#endif
void test_gemm_team_choice(pt *T);
void test_gemm_team_header(pt *T);
#ifdef __cplusplus
}
#endif
static int team_run(ppd__team *t, double s1, double sn) {
    int team = ppd__team_size(t, 2);
    ppd__team_record(t, team, team > 1 ? sn : s1, 1.0, 0.0);
    return team;
}
/* a team of 2 whose run also reports the process CPU time cpu */
static int team_run_cpu(ppd__team *t, double s1, double sn, double cpu) {
    int team = ppd__team_size(t, 2);
    ppd__team_record(t, team, team > 1 ? sn : s1, 1.0, team > 1 ? cpu : 0.0);
    return team;
}
void test_gemm_team_choice(pt *T) {
#if defined(_OPENMP)
    ppd__team t;
    int c, n2 = 0, flips = 0, last = 0, team;
    const double ms = 1e-3;
    memset(&t, 0, sizeof t);
    /* the team's first run pays the pool's start-up (10x, 10 ms: short
       runs' first is not recorded); 2 threads are then 1.9x faster: after
       the warm-up calls the team of 2 runs, apart from the 1-thread probe
       bursts (2 calls every 16th / 64th) */
    PT_CHECK(T, ppd__team_size(&t, 2) == 2);
    ppd__team_record(&t, 2, 10.0 * ms, 1.0, 0.0);
    for (c = 0; c < 100; c++) n2 += team_run(&t, ms, ms / 1.9) == 2 && c >= 4;
    PT_CHECK(T, n2 >= 88);
    /* the other core gets busy: the team of 2 becomes 4x slower, and it
       is soon left */
    for (c = 0, n2 = 0; c < 300; c++) n2 += team_run(&t, ms, 4.0 * ms) == 2 && c >= 20;
    PT_CHECK(T, n2 <= 3);
    /* the core is free again: one probe (every 256th call at a 4x loss)
       that finds 2 threads faster is enough to switch back */
    for (c = 0, n2 = 0; c < 600; c++) n2 += team_run(&t, ms, 0.5 * ms) == 2 && c >= 300;
    PT_CHECK(T, n2 >= 270);
    /* equal speed (a capped CPU share): 1 thread, probe bursts apart (2 of 16) */
    memset(&t, 0, sizeof t);
    for (c = 0, n2 = 0; c < 200; c++) n2 += team_run(&t, ms, ms) == 2 && c >= 10;
    PT_MSG(T, "equal speeds: %d of 190 calls on 2 threads", n2);
    PT_CHECK(T, n2 <= 26);
    PT_CHECK(T, ppd__team_size(&t, 1) == 1);
    /* a worker that waits for a busy core: 2 threads 100x slower (a 0.15 ms
       GEMM waiting for a scheduler tick). A probe burst costs 200 calls'
       time, so it comes about every 64 x 100th call (8192), not every 256th
       (which cost 78% of the time) */
    memset(&t, 0, sizeof t);
    for (c = 0, n2 = 0; c < 8000; c++) n2 += team_run(&t, ms, 100.0 * ms) == 2 && c >= 4;
    PT_MSG(T, "2 threads 100x slower: %d of 7996 calls on 2 threads", n2);
    PT_CHECK(T, n2 <= 2);

    /* noise: 2 threads are 1.6x faster, but every 5th 2-thread run and every
       7th 1-thread run is hit by another process (3x slower). The window's
       minimum ignores the outliers: 2 threads run all but the probes, and
       the choice never flips */
    memset(&t, 0, sizeof t);
    for (c = 0, n2 = 0; c < 400; c++) {
        double s1 = c % 7 == 3 ? 3.0 * ms : ms, sn = c % 5 == 2 ? 3.0 * ms / 1.6 : ms / 1.6;
        team = team_run(&t, s1, sn);
        n2 += team == 2;
        if (c >= 5 && t.choice != last) flips++;
        last = (int)t.choice;
    }
    PT_MSG(T, "noisy timings: %d of 400 calls on 2 threads, %d flips of the choice", n2, flips);
    PT_CHECK(T, n2 >= 360 && flips == 0 && t.choice == 2);
    /* hysteresis: once 2 threads are chosen (2x faster), a speed-up that
       wanders between 1.14x and 1.22x (inside the 1.11x-1.25x band) keeps
       them; started from scratch with the same timings, 1 thread is kept */
    memset(&t, 0, sizeof t);
    for (c = 0; c < 50; c++) team_run(&t, ms, 0.5 * ms);
    PT_CHECK(T, t.choice == 2);
    for (c = 0, flips = 0, last = 2; c < 400; c++) {
        team_run(&t, ms, (c / 8 % 2 ? 0.82 : 0.88) * ms);
        if (t.choice != last) flips++;
        last = (int)t.choice;
    }
    PT_MSG(T, "inside the band from 2 threads: %d flips, choice %ld", flips, t.choice);
    PT_CHECK(T, flips == 0 && t.choice == 2);
    memset(&t, 0, sizeof t);
    for (c = 0, flips = 0, last = 0; c < 400; c++) {
        team_run(&t, ms, (c / 8 % 2 ? 0.82 : 0.88) * ms);
        if (c >= 5 && t.choice != last) flips++;
        last = (int)t.choice;
    }
    PT_MSG(T, "inside the band from scratch: %d flips, choice %ld", flips, t.choice);
    PT_CHECK(T, flips == 0 && t.choice == 1);

    /* long regions (an encoder step: 2 s on 1 thread, 1.05 s on 2, which
       use 2.1 CPU-s): the first runs count, and the CPU time stands in for
       the 1-thread time, so the first 3 calls run on 2 threads (a
       benchmark's warm-up and 3 timed steps: the median is 2 threads'), the
       4th on 1 thread for real, which ends the estimate; 2 threads stay */
    memset(&t, 0, sizeof t);
    for (c = 0, n2 = 0; c < 3; c++) n2 += team_run_cpu(&t, 2.0, 1.05, 2.1) == 2;
    PT_CHECK(T, n2 == 3);
    PT_CHECK(T, team_run_cpu(&t, 2.0, 1.05, 2.1) == 1 && t.est == 0);
    for (c = 0, n2 = 0; c < 20; c++) n2 += team_run_cpu(&t, 2.0, 1.05, 2.1) == 2;
    PT_CHECK(T, n2 == 20 && t.choice == 2);
    /* the same start, but the real 1-thread run (the 4th call) is faster
       (0.9 s): 1 thread is kept, 2 threads run only in the probe bursts
       at calls 16-17, 32-33, 48-49, 64-65 */
    memset(&t, 0, sizeof t);
    for (c = 0, n2 = 0; c < 3; c++) n2 += team_run_cpu(&t, 0.9, 1.05, 2.1) == 2;
    for (c = 0, n2 = 0; c < 66; c++) n2 += team_run_cpu(&t, 0.9, 1.05, 2.1) == 2;   /* calls 4-69 */
    PT_MSG(T, "after the real 1-thread run: %d of 66 calls on 2 threads", n2);
    PT_CHECK(T, n2 == 8 && t.est == 0 && t.choice == 1);
    /* a capped CPU share: 2 threads take as long as 1 and use as much CPU
       time as the wall time, so the estimate already says 1 thread */
    memset(&t, 0, sizeof t);
    PT_CHECK(T, team_run_cpu(&t, 2.0, 2.0, 2.0) == 2);
    for (c = 0, n2 = 0; c < 14; c++) n2 += team_run_cpu(&t, 2.0, 2.0, 2.0) == 2;   /* calls 2-15 */
    PT_CHECK(T, n2 == 0 && t.est == 0 && t.choice == 1);
#else
    ppd__team t;   /* without OpenMP always 1 thread */
    memset(&t, 0, sizeof t);
    PT_CHECK(T, team_run(&t, 1.0, 0.1) == 1 && team_run(&t, 1.0, 0.1) == 1);
#endif
}

/* One workspace for all products (the ad tape's): a serial product between
   two split ones must not overwrite the split shape's measurements. */
void test_gemm_team_header(pt *T) {
#if defined(_OPENMP) && !defined(PPD_USE_OPENBLAS)
    enum { BIG = 192, SM = 24 };
    size_t n = ppd_sgemm_ws_max_floats(2), i;
    float *ws = (float *)malloc(n * sizeof(float));
    float *A = (float *)malloc(sizeof(float) * BIG * BIG), *B = (float *)malloc(sizeof(float) * BIG * BIG);
    float *C = (float *)malloc(sizeof(float) * BIG * BIG);
    ppd__gemm_hdr h;
    int k, seen = 0;
    if (!ws || !A || !B || !C) { PT_CHECK(T, 0); free(ws); free(A); free(B); free(C); return; }
    for (i = 0; i < (size_t)BIG * BIG; i++) { A[i] = (float)(i % 7) - 3.0f; B[i] = (float)(i % 5) - 2.0f; }
    memset(ws, 0, n * sizeof(float));
    for (k = 0; k < 6; k++) {
        /* 192^3 x 2 = 14 MFLOP: split with a measured workspace; 24^3: serial, packed */
        PT_OK(T, ppd_sgemm_mt_ws(0, 0, BIG, BIG, BIG, 1.0f, A, BIG, B, BIG, 0.0f, C, BIG, 2, ws, n));
        PT_OK(T, ppd_sgemm_mt_ws(0, 1, SM, SM, SM, 1.0f, A, SM, B, SM, 0.0f, C, SM, 2, ws, n));
    }
    memcpy(&h, ws, sizeof h);
    PT_CHECK(T, h.tag == PPD__GEMM_HDR_TAG);
    for (k = 0; k < PPD__GEMM_SLOTS; k++)
        if (h.slot[k].key) seen += (int)h.slot[k].team.calls;
    PT_MSG(T, "header tag %s, split calls recorded %d of 6", h.tag == PPD__GEMM_HDR_TAG ? "kept" : "lost", seen);
    PT_CHECK(T, seen == 6);
    PT_CHECK(T, ppd_sgemm_ws_floats(SM, SM, SM, 2) >= PPD__GEMM_HDR_FLOATS + ppd_sgemm_ws_floats(SM, SM, SM, 1));
    free(ws); free(A); free(B); free(C);
#else
    (void)T;
#endif
}

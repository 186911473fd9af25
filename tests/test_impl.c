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
    ppd__team_record(t, team, team > 1 ? sn : s1, 1.0);
    return team;
}
void test_gemm_team_choice(pt *T) {
#if defined(_OPENMP)
    ppd__team t;
    int c, n2 = 0;
    memset(&t, 0, sizeof t);
    /* the team's first run pays the pool's start-up (10x); 2 threads are
       then 1.9x faster: after the warm-up calls the team of 2 runs, apart
       from the 1-thread probe every 16th call */
    PT_CHECK(T, ppd__team_size(&t, 2) == 2);
    ppd__team_record(&t, 2, 10.0, 1.0);
    for (c = 0; c < 100; c++) n2 += team_run(&t, 1.0, 1.0 / 1.9) == 2 && c >= 4;
    PT_CHECK(T, n2 >= 90);
    /* the other core gets busy: the team of 2 becomes 4x slower, and it
       is soon left */
    for (c = 0, n2 = 0; c < 300; c++) n2 += team_run(&t, 1.0, 4.0) == 2 && c >= 20;
    PT_CHECK(T, n2 <= 3);
    /* the core is free again: one probe (every 256th call at a 4x loss)
       that finds 2 threads faster is enough to switch back */
    for (c = 0, n2 = 0; c < 600; c++) n2 += team_run(&t, 1.0, 0.5) == 2 && c >= 300;
    PT_CHECK(T, n2 >= 270);
    /* equal speed (a capped CPU share): 1 thread, probes apart */
    memset(&t, 0, sizeof t);
    for (c = 0, n2 = 0; c < 200; c++) n2 += team_run(&t, 1.0, 1.0) == 2 && c >= 10;
    PT_CHECK(T, n2 <= 15);
    PT_CHECK(T, ppd__team_size(&t, 1) == 1);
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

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

/* bench_wind: wind solutions per second over draws from the prior box
   (theta' uniform in [20, 70] deg, V_A0/V_K0 log-uniform in [0.03, 1],
   c_s/V_K0 uniform in [0.0605, 0.0856]; the prior of >>model), on 1 and 2
   threads, median of 3 repeats. Failed draws (named NO_SLOW/NO_A/NO_WIND)
   count as solves: the simulator pays for them too. There is no external
   peer (no public BYGY16 solver); the in-run comparisons are the same
   solver warm-started from a ppd_wind_table, the bracketed-only reference
   path, and an estimate of 0.1 s for a brute-force solve (docs/wind.md).
   One JSON line per figure. Option: --quick.                             */
#define _POSIX_C_SOURCE 200809L
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "bench.h"
#ifdef _OPENMP
#include <omp.h>
#endif

typedef struct draw { double th, a, c; } draw;

/* the solver input of one prior draw */
static void desc_of(ppd_wind_desc *d, const draw *dr) {
    memset(d, 0, sizeof *d);
    d->theta_deg = dr->th; d->va0 = dr->a; d->cs = dr->c;
}

/* solve all draws with nthreads; returns seconds; counts successes */
static double run(const draw *dr, int n, int nthreads, const double *guess, int *nok, double *evals) {
    double t0, t1;
    int ok = 0, i;
    double ev = 0.0;
    (void)nthreads;
    t0 = bench_now();
#ifdef _OPENMP
#pragma omp parallel for num_threads(nthreads) schedule(dynamic, 8) reduction(+ : ok, ev)
#endif
    for (i = 0; i < n; i++) {
        ppd_wind_desc d;
        ppd_wind_sol w;
        ppd_err err;
        desc_of(&d, &dr[i]);
        if (guess) d.lambda_guess = guess[i];
        if (ppd_wind_solve(&d, &w, &err) == PPD_OK) {
            ok++;
            ev += (double)w.n_eps_evals;
            ppd_wind_sol_free(&w);
        }
    }
    t1 = bench_now();
    *nok = ok;
    *evals = ev;
    return t1 - t0;
}

int main(int argc, char **argv) {
    int quick = argc > 1 && !strcmp(argv[1], "--quick");
    int n = quick ? 100 : 600, i, rep, th, nok = 0;
    draw *dr = (draw *)malloc((size_t)n * sizeof *dr);
    double *guess = (double *)malloc((size_t)n * sizeof *guess);
    ppd_rng rng;
    double evals = 0.0, cold1 = 1.0;
    if (!dr || !guess) return 3;
    ppd_rng_seed(&rng, 12345u, 0u);
    for (i = 0; i < n; i++) {
        dr[i].th = 20.0 + 50.0 * ppd_rng_uniform(&rng);
        dr[i].a = 0.03 * pow(1.0 / 0.03, ppd_rng_uniform(&rng));
        dr[i].c = 0.0605 + (0.0856 - 0.0605) * ppd_rng_uniform(&rng);
    }
    for (th = 1; th <= 2; th++) {
        double t[3];
        for (rep = 0; rep < 3; rep++) t[rep] = run(dr, n, th, NULL, &nok, &evals);
        qsort(t, 3, sizeof t[0], bench_cmp_double);
        if (th == 1) cold1 = t[1];
        printf("{\"bench\":\"wind\",\"threads\":%d,\"n\":%d,\"solves_per_s\":%.1f,\"ms_per_solve\":%.4f,"
               "\"feasible\":%.3f,\"eps_evals_per_solve\":%.0f,\"vs_spec_bruteforce_100ms\":%.1f}\n",
               th, n, n / t[1], 1e3 * t[1] / n, (double)nok / n, nok ? evals / nok : 0.0, 0.1 / (t[1] / n));
        fflush(stdout);
    }
    {   /* warm starts from a caller-owned table over the prior box (built once, timed too) */
        ppd_wind_desc base;
        ppd_wind_table tab;
        ppd_err err;
        double t[3], tb0, tb, box[6] = {20.0, 70.0, 0.03, 1.0, 0.0605, 0.0856};
        int nok2 = 0;
        memset(&base, 0, sizeof base);
        tb0 = bench_now();
        if (ppd_wind_table_build(&tab, &base, 8, 10, 6, box, &err) != PPD_OK) return 4;
        tb = bench_now() - tb0;
        for (rep = 0; rep < 3; rep++) {
            double t0 = bench_now();
            nok2 = 0;
            for (i = 0; i < n; i++) {
                ppd_wind_desc d;
                ppd_wind_sol w;
                ppd_wind_warm ws;
                desc_of(&d, &dr[i]);
                if (ppd_wind_table_warm(&tab, d.theta_deg, d.va0, d.cs, &ws) == PPD_OK) d.warm = &ws;
                if (ppd_wind_solve(&d, &w, &err) == PPD_OK) { nok2++; ppd_wind_sol_free(&w); }
            }
            t[rep] = bench_now() - t0;
        }
        qsort(t, 3, sizeof t[0], bench_cmp_double);
        printf("{\"bench\":\"wind_warm_table\",\"threads\":1,\"n\":%d,\"solves_per_s\":%.1f,\"ms_per_solve\":%.4f,"
               "\"feasible\":%.3f,\"table_nodes\":480,\"table_build_s\":%.3f,\"vs_cold\":%.2f}\n", n, n / t[1],
               1e3 * t[1] / n, (double)nok2 / n, tb, cold1 / t[1]);
        fflush(stdout);
        ppd_wind_table_free(&tab);
    }
    {   /* the bracketed-only reference path (docs/wind.md; no Newton) */
        double t0 = bench_now();
        int nok3 = 0;
        for (i = 0; i < n; i++) {
            ppd_wind_desc d;
            ppd_wind_sol w;
            ppd_err err;
            desc_of(&d, &dr[i]); d.bracketed_only = 1;
            if (ppd_wind_solve(&d, &w, &err) == PPD_OK) { nok3++; ppd_wind_sol_free(&w); }
        }
        t0 = bench_now() - t0;
        printf("{\"bench\":\"wind_bracketed_only\",\"threads\":1,\"n\":%d,\"solves_per_s\":%.1f,\"ms_per_solve\":%.4f,"
               "\"default_vs_this\":%.2f}\n", n, n / t0, 1e3 * t0 / n, t0 / cold1);
        fflush(stdout);
    }
    {   /* profile lookups: ppd_wind_eval per second */
        ppd_wind_desc d;
        ppd_wind_sol w;
        ppd_err err;
        memset(&d, 0, sizeof d);
        d.theta_deg = 45.0; d.va0 = 0.3; d.cs = 0.08;
        if (ppd_wind_solve(&d, &w, &err) == PPD_OK) {
            int m = quick ? 200000 : 2000000;
            double acc = 0.0, t0 = bench_now(), t1;
            for (i = 0; i < m; i++) {
                double rho, vp, vphi, s = 1e-3 * pow(1e6, (double)(i % 1000) / 1000.0);
                ppd_wind_eval(&w, s, &rho, &vp, &vphi);
                acc += rho + vp + vphi;
            }
            t1 = bench_now();
            printf("{\"bench\":\"wind_eval\",\"threads\":1,\"evals_per_s\":%.3g,\"ns_per_eval\":%.1f,\"check\":%.6g}\n",
                   m / (t1 - t0), 1e9 * (t1 - t0) / m, acc / m);
            ppd_wind_sol_free(&w);
        }
    }
    free(dr);
    free(guess);
    return 0;
}

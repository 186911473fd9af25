/* bench_sim: forward-model throughput (prior draw -> wind solve -> emission ->
   4000-bin profile), the paper's training-set workload, on 1 and 2 threads;
   median of 3 repeats of a fixed dataset (seed 1) through ppd_simulate_dataset
   (failed draws are redrawn and included in the time, as in a real run).
   Also the per-stage CPU split on one thread, and the projected wall time for
   the paper's 27,860 spectra (target <= 60 s on 2 cores). Peer: the paper's
   Cloudy post-processing, 400-500 CPU hours per spectrum (quoted, not run).
   "cores_used" is process CPU / wall time: a 2-thread figure with it well
   below 2 ran without two free cores (other processes, or on Linux other
   sessions' autogroups, held them), so compare cpu_ms_per_spectrum there.
   One JSON line per figure. Option: --quick.                              */
#define _POSIX_C_SOURCE 200809L
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "bench.h"
static double load1(void) {
    double l = -1.0;
    FILE *f = fopen("/proc/loadavg", "r");
    if (f) { if (fscanf(f, "%lf", &l) != 1) l = -1.0; fclose(f); }
    return l;
}

int main(int argc, char **argv) {
    int quick = argc > 1 && !strcmp(argv[1], "--quick");
    long n = quick ? 60 : 400;
    int nt, rep, nb;
    ppd_model m;
    ppd_err e;
    float *th, *x;
    double best[3] = { 0, 0, 0 }, cpu1 = 0;
    if (ppd_model_init(&m, NULL, &e)) { fprintf(stderr, "%s\n", e.msg); return 1; }
    nb = ppd_model_nx(&m);
    th = (float *)malloc(sizeof(float) * (size_t)n * 9);
    x = (float *)malloc(sizeof(float) * (size_t)n * (size_t)nb);
    if (!th || !x) return 1;
    for (nt = 1; nt <= 2; nt++) {
        double tt[3], cc[3];
        ppd_batch_info info;
        for (rep = 0; rep < 3; rep++) {
            double t0 = bench_now(), c0 = bench_cpu();
            if (ppd_simulate_dataset(&m, 1, 0, n, nt, th, x, &info, NULL, &e)) { fprintf(stderr, "%s\n", e.msg); return 1; }
            tt[rep] = bench_now() - t0;
            cc[rep] = bench_cpu() - c0;
        }
        qsort(tt, 3, sizeof tt[0], bench_cmp_double);
        qsort(cc, 3, sizeof cc[0], bench_cmp_double);
        best[nt] = n / tt[1];
        if (nt == 1) cpu1 = cc[1] / n;
        printf("{\"bench\": \"sim\", \"figure\": \"spectra_per_s\", \"threads\": %d, \"bins\": %d, \"n\": %ld, "
               "\"redraws\": %ld, \"value\": %.1f, \"wall_ms_per_spectrum_per_thread\": %.3f, \"cpu_ms_per_spectrum\": %.3f, "
               "\"cores_used\": %.2f, \"load1\": %.2f}\n",
               nt, nb, n, info.n_redraws, best[nt], 1e3 * tt[1] * nt / n, 1e3 * cc[1] / n, cc[1] / tt[1], load1());
        fflush(stdout);
    }
    printf("{\"bench\": \"sim\", \"figure\": \"paper_set_27860_projected_s\", \"threads\": 2, \"value\": %.1f, "
           "\"from_cpu_time_2_free_cores\": %.1f, \"target\": 60, "
           "\"peer\": \"Cloudy post-processing (paper): 400-500 CPU h per spectrum\"}\n", 27860.0 / best[2], 27860.0 * cpu1 / 2.0);
    {   /* per-stage CPU split on one thread: wind solve vs emission+profile */
        ppd_sim_work w;
        ppd_rng r;
        double thd[9], t_all = 0, t_wind = 0, c0;
        int i, ok = 0, nw = 0;
        if (ppd_sim_work_create(&w, &m, &e)) return 1;
        for (i = 0; i < n; i++) {
            ppd_wind_desc wd;
            ppd_wind_sol sol;
            double ph[9];
            ppd_rng_seed(&r, 1, (uint64_t)i);
            ppd_prior_sample(&r, thd);
            c0 = bench_cpu();
            if (ppd_simulate(&m, thd, x, &w, NULL, &e) == PPD_OK) ok++;
            t_all += bench_cpu() - c0;
            ppd_param_physical(thd, ph);
            memset(&wd, 0, sizeof wd);
            wd.theta_deg = ph[2]; wd.va0 = ph[0]; wd.cs = ph[1] / (PPD_LINE_VK_AU_KMS * sqrt(10.0));
            c0 = bench_cpu();
            if (ppd_wind_solve(&wd, &sol, &e) == PPD_OK) { nw++; ppd_wind_sol_free(&sol); }
            t_wind += bench_cpu() - c0;
        }
        printf("{\"bench\": \"sim\", \"figure\": \"cpu_ms_per_call\", \"threads\": 1, \"value\": %.3f, \"wind_ms\": %.3f, "
               "\"emission_profile_ms\": %.3f, \"ok\": %d, \"calls\": %ld}\n",
               1e3 * t_all / n, 1e3 * t_wind / n, 1e3 * (t_all - t_wind) / n, ok, n);
        ppd_sim_work_destroy(&w);
    }
    free(th); free(x);
    return 0;
}

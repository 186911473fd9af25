/* degeneracy - is a parameter degenerate in the noise-free [O I] 6300 profile?
   For K prior draws theta, shift one parameter p by Delta, hold it there and
   refit the other 8 (Nelder-Mead inside the prior box) to minimise
     D(theta') = rms_bins (x(theta') - x(theta)) / peak(x(theta) - 1)
   (continuum-normalised profile, 1000 bins). D0 = shift alone, Dmin = after
   refit. Dmin is an upper bound (finite budget). Scales to compare with: the
   controls, and the "nudge" D of theta against theta with every parameter
   moved by 1% of its range (dominated by c_s and L_stell) or one at a time.
   Shifts: v_A +-0.3 dex, c_s +-0.5 km/s, controls inc +-10 deg, R_in +-0.15 dex;
   classes primordial (R_in < 0.3 au) / cavity (R_in >= 0.3 au).
   Build: gcc -std=c99 -O2 -march=native -fopenmp -I. -o build/degeneracy tools/degeneracy.c -lm
   Usage: build/degeneracy [-K 40] [--seed 1] [--budget 1000] [--threads 2] [--quiet]
   (--budget 0: skip the refits, only the nudge scales and the Fisher check)
   Prints one line per case, a summary table, one JSON line per (parameter,
   class), and a Fisher check: the Bayes R^2 the local linearised model
   predicts at a per-bin noise, including the noise at which inc gets 0.98.
   Deterministic for a given seed and budget (each case has its own RNG stream). */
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

#define NB 1000              /* velocity bins */
#define NP PPD_NPARAM
#define NF (NP - 1)          /* free parameters in a refit */
#define N_NUDGE 4            /* nudged copies per test theta */
#define R_CAVITY 0.3         /* au: class boundary */

static const int SH_PAR[4] = { 0, 1, 8, 3 };          /* v_A, c_s, inc, R_in */
static const double SH_DELTA[4] = { 0.3, 0.5, 10.0, 0.15 };

typedef struct ctx {
    const ppd_model *m;
    ppd_sim_work *w;
    const float *xref;       /* x(theta) */
    double peak;             /* max(x(theta) - 1) */
    double theta[NP];        /* current full theta; [fixed] is held */
    int fixed;
    long n_eval, budget;
    float x[NB];
} ctx;

/* quantile of n values (sorts v) */
static double quant(double *v, int n, double p) {
    double u;
    int i;
    if (n <= 0) return NAN;
    qsort(v, (size_t)n, sizeof *v, bench_cmp_double);
    u = p * (n - 1);
    i = (int)u;
    if (i >= n - 1) return v[n - 1];
    return v[i] + (u - i) * (v[i + 1] - v[i]);
}

static double dist(const float *x, const float *xref, double peak) {
    double s = 0;
    int k;
    for (k = 0; k < NB; k++) {
        double d = (double)x[k] - (double)xref[k];
        s += d * d;
    }
    return sqrt(s / NB) / peak;
}

/* Triangle-wave fold of R onto [0, 1]: continuous, so the simplex never sees
   a wall at the prior boundary. */
static double fold01(double u) {
    u = fmod(fabs(u), 2.0);
    return u > 1.0 ? 2.0 - u : u;
}
/* u (NF unit coordinates of the free parameters) -> full theta */
static void u_to_theta(const ctx *c, const double *u, double *th) {
    int i, j = 0;
    for (i = 0; i < NP; i++) {
        const ppd_param_info *p = ppd_param(i);
        th[i] = i == c->fixed ? c->theta[i] : p->lo + fold01(u[j++]) * (p->hi - p->lo);
    }
}
static void theta_to_u(const ctx *c, const double *th, double *u) {
    int i, j = 0;
    for (i = 0; i < NP; i++) {
        const ppd_param_info *p = ppd_param(i);
        if (i != c->fixed) u[j++] = (th[i] - p->lo) / (p->hi - p->lo);
    }
}
/* D at full theta; failed simulate = +inf (the draw would be redrawn) */
static double eval_theta(ctx *c, const double *th) {
    ppd_err e;
    c->n_eval++;
    if (ppd_simulate(c->m, th, c->x, c->w, NULL, &e) != PPD_OK) return INFINITY;
    return dist(c->x, c->xref, c->peak);
}
static double eval_u(ctx *c, const double *u) {
    double th[NP];
    u_to_theta(c, u, th);
    return eval_theta(c, th);
}

/* Nelder-Mead with the dimension-adaptive coefficients of Gao & Han (2012),
   which keep the simplex from collapsing early in 8 dimensions. Starts at u0
   with axis steps `step`, stops after max_eval evaluations or when the
   simplex has shrunk; best point -> u0, returns its value. */
static double nelder_mead(ctx *c, double *u0, double f0, double step, long max_eval) {
    const double a = 1.0, g = 1.0 + 2.0 / NF, r = 0.75 - 1.0 / (2.0 * NF), s = 1.0 - 1.0 / NF;
    double P[NF + 1][NF], F[NF + 1], cen[NF], xr[NF], xe[NF], xc[NF], fr, fe, fc;
    long stop = c->n_eval + max_eval;
    int i, j, k;
    for (i = 0; i <= NF; i++) {
        memcpy(P[i], u0, sizeof P[i]);
        if (i > 0) {
            /* step inward so the first vertices sit inside the box */
            P[i][i - 1] += u0[i - 1] + step > 1.0 ? -step : step;
            F[i] = eval_u(c, P[i]);
        } else F[i] = f0;
    }
    while (c->n_eval < stop) {
        int hi = 0, lo = 0, nh = 0;
        double size = 0;
        for (i = 1; i <= NF; i++) {
            if (F[i] > F[hi]) hi = i;
            if (F[i] < F[lo]) lo = i;
        }
        nh = lo;
        for (i = 0; i <= NF; i++) if (i != hi && F[i] > F[nh]) nh = i;
        for (i = 0; i <= NF; i++)
            for (j = 0; j < NF; j++) size = PPD__MAX(size, fabs(P[i][j] - P[lo][j]));
        if (size < 1e-5 || (isfinite(F[hi]) && F[hi] - F[lo] <= 1e-4 * F[lo] && size < 1e-3)) break;
        for (j = 0; j < NF; j++) {
            cen[j] = 0;
            for (i = 0; i <= NF; i++) if (i != hi) cen[j] += P[i][j];
            cen[j] /= NF;
            xr[j] = cen[j] + a * (cen[j] - P[hi][j]);
        }
        fr = eval_u(c, xr);
        if (fr < F[lo]) {
            for (j = 0; j < NF; j++) xe[j] = cen[j] + g * (xr[j] - cen[j]);
            fe = eval_u(c, xe);
            if (fe < fr) { memcpy(P[hi], xe, sizeof xe); F[hi] = fe; }
            else { memcpy(P[hi], xr, sizeof xr); F[hi] = fr; }
            continue;
        }
        if (fr < F[nh]) { memcpy(P[hi], xr, sizeof xr); F[hi] = fr; continue; }
        /* contraction: outside if the reflection improved on the worst */
        for (j = 0; j < NF; j++)
            xc[j] = fr < F[hi] ? cen[j] + r * (xr[j] - cen[j]) : cen[j] - r * (cen[j] - P[hi][j]);
        fc = eval_u(c, xc);
        if (fc < PPD__MIN(fr, F[hi])) { memcpy(P[hi], xc, sizeof xc); F[hi] = fc; continue; }
        for (i = 0; i <= NF; i++) {
            if (i == lo) continue;
            for (k = 0; k < NF; k++) P[i][k] = P[lo][k] + s * (P[i][k] - P[lo][k]);
            F[i] = eval_u(c, P[i]);
        }
    }
    {
        int lo = 0;
        for (i = 1; i <= NF; i++) if (F[i] < F[lo]) lo = i;
        memcpy(u0, P[lo], sizeof P[lo]);
        return F[lo];
    }
}

/* Fisher matrix F = J^T J of x/peak at theta (central differences, +-1% of
   each range, one-sided at an edge or where a side fails). The local, linear
   view of the same question: with per-bin noise sigma (units of the peak)
   the posterior covariance is (F/sigma^2 + prior precision)^-1. */
static int fisher_theta(const ppd_model *m, ppd_sim_work *w, const double *th0, const float *xref, double peak,
                        double *F) {
    double *J = (double *)malloc(sizeof(double) * NB * NP);
    float xp[NB], xm[NB];
    int i, j, k;
    ppd_err e;
    if (!J) return -1;
    for (j = 0; j < NP; j++) {
        const ppd_param_info *p = ppd_param(j);
        double th[NP], h = 0.01 * (p->hi - p->lo), hp = h, hm = h;
        int okp, okm;
        memcpy(th, th0, sizeof th);
        th[j] = th0[j] + h;
        okp = th[j] <= p->hi && ppd_simulate(m, th, xp, w, NULL, &e) == PPD_OK;
        th[j] = th0[j] - h;
        okm = th[j] >= p->lo && ppd_simulate(m, th, xm, w, NULL, &e) == PPD_OK;
        if (!okp) { memcpy(xp, xref, sizeof xp); hp = 0; }
        if (!okm) { memcpy(xm, xref, sizeof xm); hm = 0; }
        if (!okp && !okm) { free(J); return -1; }
        for (k = 0; k < NB; k++) J[(size_t)k * NP + j] = ((double)xp[k] - (double)xm[k]) / ((hp + hm) * peak);
    }
    for (i = 0; i < NP; i++)
        for (j = 0; j < NP; j++) {
            double a = 0;
            for (k = 0; k < NB; k++) a += J[(size_t)k * NP + i] * J[(size_t)k * NP + j];
            F[i * NP + j] = a;
        }
    free(J);
    return 0;
}
/* diagonal of (F/sigma^2 + diag(1/pvar))^-1 by Cholesky; -1 if not SPD */
static int post_var(const double *F, const double *pvar, double sigma, double *var) {
    double A[NP][NP], Li[NP][NP];
    int i, j, k;
    for (i = 0; i < NP; i++)
        for (j = 0; j < NP; j++) A[i][j] = F[i * NP + j] / (sigma * sigma) + (i == j ? 1.0 / pvar[i] : 0.0);
    for (j = 0; j < NP; j++) {
        double d = A[j][j];
        for (k = 0; k < j; k++) d -= A[j][k] * A[j][k];
        if (!(d > 0)) return -1;
        A[j][j] = sqrt(d);
        for (i = j + 1; i < NP; i++) {
            double a = A[i][j];
            for (k = 0; k < j; k++) a -= A[i][k] * A[j][k];
            A[i][j] = a / A[j][j];
        }
    }
    /* L^-1 (lower), then var_i = sum_k (L^-1)_ki^2 */
    for (j = 0; j < NP; j++)
        for (i = 0; i < NP; i++) {
            double a = i == j ? 1.0 : 0.0;
            if (i < j) { Li[i][j] = 0; continue; }
            for (k = j; k < i; k++) a -= A[i][k] * Li[k][j];
            Li[i][j] = a / A[i][i];
        }
    for (i = 0; i < NP; i++) {
        var[i] = 0;
        for (k = i; k < NP; k++) var[i] += Li[k][i] * Li[k][i];
    }
    return 0;
}

typedef struct tcase {
    int t, sh, sign, cls;       /* test theta, shift kind, +-1, 0 primordial / 1 cavity */
    double D0, Dmin;
    double best[NP];
    int src;                    /* start that led to the best: 0 truth, 1-2 random */
    long n_eval;
} tcase;

/* One case: D0, then Nelder-Mead from the shifted truth, from two random
   prior draws, and restarts from the best until the budget is spent. */
static void run_case(tcase *tc, const ppd_model *m, ppd_sim_work *w, const double *th0, const float *xref,
                     double peak, uint64_t seed, long budget, int case_id) {
    ctx c;
    ppd_rng rng;
    double u[NF], ub[NF], fb, f, step;
    int s, i, tries;
    memset(&c, 0, sizeof c);
    c.m = m; c.w = w; c.xref = xref; c.peak = peak; c.budget = budget;
    c.fixed = SH_PAR[tc->sh];
    memcpy(c.theta, th0, sizeof c.theta);
    c.theta[c.fixed] += tc->sign * SH_DELTA[tc->sh];
    ppd_rng_seed(&rng, seed, 1000 + (uint64_t)case_id);
    tc->D0 = fb = eval_theta(&c, c.theta);
    theta_to_u(&c, c.theta, ub);
    /* the truth start gets the largest share: the refit is usually local */
    memcpy(u, ub, sizeof u);
    f = nelder_mead(&c, u, fb, 0.15, budget * 35 / 100);
    if (f < fb) { fb = f; memcpy(ub, u, sizeof u); }
    tc->src = 0;
    for (s = 0; s < 2; s++) {
        double thr[NP], f0 = INFINITY;
        for (tries = 0; tries < 5 && !isfinite(f0); tries++) {
            ppd_prior_sample(&rng, thr);
            thr[c.fixed] = c.theta[c.fixed];
            f0 = eval_theta(&c, thr);
        }
        if (!isfinite(f0)) continue;
        theta_to_u(&c, thr, u);
        f = nelder_mead(&c, u, f0, 0.25, budget * 15 / 100);
        if (f < fb) { fb = f; memcpy(ub, u, sizeof u); tc->src = 1 + s; }
    }
    /* polish: restart from the best with a shrinking simplex (NM stalls on
       ridges; a fresh simplex unsticks it) */
    for (step = 0.08; c.n_eval < budget; step = PPD__MAX(step * 0.5, 0.005)) {
        memcpy(u, ub, sizeof u);
        f = nelder_mead(&c, u, fb, step, budget - c.n_eval);
        if (f < fb) { fb = f; memcpy(ub, u, sizeof u); }
    }
    tc->Dmin = fb;
    u_to_theta(&c, ub, tc->best);
    tc->n_eval = c.n_eval;
    for (i = 0; i < NP; i++) if (!isfinite(tc->best[i])) tc->best[i] = NAN;
}

int main(int argc, char **argv) {
    int K = 40, n_threads = 2, quiet = 0, i, j, t, n_cases = 0, ok;
    long budget = 1000;
    unsigned long long seed = 1;
    ppd_model_desc md;
    ppd_model m;
    ppd_err e;
    ppd_rng rng;
    double *theta, *peak, *nudge, *nudge1, *fish, t_start;
    int *fish_ok;
    float *xref;
    int *cls;
    tcase *cases;
    ppd_sim_work *ws;
    static const char *CLS[2] = { "primordial", "cavity" };
    for (i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "-K") && i + 1 < argc) K = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--seed") && i + 1 < argc) seed = strtoull(argv[++i], NULL, 10);
        else if (!strcmp(argv[i], "--budget") && i + 1 < argc) budget = atol(argv[++i]);
        else if (!strcmp(argv[i], "--threads") && i + 1 < argc) n_threads = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--quiet")) quiet = 1;
        else {
            fprintf(stderr, "usage: %s [-K 40] [--seed 1] [--budget 1000] [--threads 2] [--quiet]\n", argv[0]);
            return 2;
        }
    }
    if (K < 1 || (budget < 50 && budget != 0) || n_threads < 1) { fprintf(stderr, "bad arguments\n"); return 2; }
    memset(&md, 0, sizeof md);
    md.line.n_bins = NB;
    if (ppd_model_init(&m, &md, &e)) { fprintf(stderr, "%s\n", e.msg); return 1; }
    t_start = bench_now();
    theta = (double *)malloc(sizeof(double) * (size_t)K * NP);
    peak = (double *)malloc(sizeof(double) * (size_t)K);
    nudge = (double *)malloc(sizeof(double) * (size_t)K * N_NUDGE);
    nudge1 = (double *)malloc(sizeof(double) * (size_t)K * NP);
    fish = (double *)malloc(sizeof(double) * (size_t)K * NP * NP);
    fish_ok = (int *)malloc(sizeof(int) * (size_t)K);
    xref = (float *)malloc(sizeof(float) * (size_t)K * NB);
    cls = (int *)malloc(sizeof(int) * (size_t)K);
    cases = (tcase *)calloc((size_t)K * 8, sizeof *cases);
    ws = (ppd_sim_work *)calloc((size_t)n_threads, sizeof *ws);
    if (!theta || !peak || !nudge || !nudge1 || !fish || !fish_ok || !xref || !cls || !cases || !ws) { fprintf(stderr, "out of memory\n"); return 1; }
    for (i = 0; i < n_threads; i++)
        if (ppd_sim_work_create(&ws[i], &m, &e)) { fprintf(stderr, "%s\n", e.msg); return 1; }

    /* test set: sequential draws, failures skipped (as the batch driver redraws) */
    ppd_rng_seed(&rng, seed, 0);
    for (t = 0; t < K;) {
        double *th = theta + (size_t)t * NP;
        float *x = xref + (size_t)t * NB;
        double pk = 0;
        ppd_prior_sample(&rng, th);
        if (ppd_simulate(&m, th, x, &ws[0], NULL, &e) != PPD_OK) continue;
        for (j = 0; j < NB; j++) pk = PPD__MAX(pk, (double)x[j] - 1.0);
        if (!(pk > 0)) continue;
        peak[t] = pk;
        cls[t] = pow(10.0, th[3]) >= R_CAVITY;
        t++;
    }
    /* case list: skip shifts that leave the support; --budget 0: Fisher and nudges only */
    for (t = 0; t < K && budget > 0; t++)
        for (i = 0; i < 4; i++)
            for (j = -1; j <= 1; j += 2) {
                const ppd_param_info *p = ppd_param(SH_PAR[i]);
                double v = theta[(size_t)t * NP + SH_PAR[i]] + j * SH_DELTA[i];
                if (v < p->lo || v > p->hi) continue;
                cases[n_cases].t = t; cases[n_cases].sh = i; cases[n_cases].sign = j; cases[n_cases].cls = cls[t];
                n_cases++;
            }

#ifdef _OPENMP
    omp_set_num_threads(n_threads);
#endif
    /* noise scale: every parameter +-1% of its range, random signs */
#pragma omp parallel for schedule(dynamic, 1) private(i, j)
    for (t = 0; t < K; t++) {
        int tid = 0;
        ppd_rng r;
        float xn[NB];
        ppd_err e2;
#ifdef _OPENMP
        tid = omp_get_thread_num();
#endif
        ppd_rng_seed(&r, seed, 500000 + (uint64_t)t);
        for (i = 0; i < N_NUDGE; i++) {
            double th[NP];
            for (j = 0; j < NP; j++) {
                const ppd_param_info *p = ppd_param(j);
                double v = theta[(size_t)t * NP + j] + (ppd_rng_uniform(&r) < 0.5 ? -0.01 : 0.01) * (p->hi - p->lo);
                th[j] = PPD__MIN(PPD__MAX(v, p->lo), p->hi);
            }
            nudge[(size_t)t * N_NUDGE + i] = ppd_simulate(&m, th, xn, &ws[tid], NULL, &e2) == PPD_OK
                                                 ? dist(xn, xref + (size_t)t * NB, peak[t]) : INFINITY;
        }
        /* one parameter at a time, +1% of its range (-1% at the upper edge):
           the per-parameter sensitivity behind the joint scale */
        for (j = 0; j < NP; j++) {
            const ppd_param_info *p = ppd_param(j);
            double th[NP];
            memcpy(th, theta + (size_t)t * NP, sizeof th);
            th[j] += (th[j] + 0.01 * (p->hi - p->lo) > p->hi ? -0.01 : 0.01) * (p->hi - p->lo);
            nudge1[(size_t)t * NP + j] = ppd_simulate(&m, th, xn, &ws[tid], NULL, &e2) == PPD_OK
                                             ? dist(xn, xref + (size_t)t * NB, peak[t]) : INFINITY;
        }
        fish_ok[t] = fisher_theta(&m, &ws[tid], theta + (size_t)t * NP, xref + (size_t)t * NB, peak[t],
                                  fish + (size_t)t * NP * NP) == 0;
    }
    /* the cases: the costly part */
#pragma omp parallel for schedule(dynamic, 1)
    for (i = 0; i < n_cases; i++) {
        int tid = 0;
#ifdef _OPENMP
        tid = omp_get_thread_num();
#endif
        run_case(&cases[i], &m, &ws[tid], theta + (size_t)cases[i].t * NP, xref + (size_t)cases[i].t * NB,
                 peak[cases[i].t], seed, budget, i);
    }

    if (!quiet) {
        printf("# test theta (model coordinates): t class v_A c_s theta_B R_in L_stell L_FUV L_EUV L_Xray inc\n");
        for (t = 0; t < K; t++) {
            printf("theta %-3d %-10s", t, CLS[cls[t]]);
            for (j = 0; j < NP; j++) printf(" %8.4f", theta[(size_t)t * NP + j]);
            printf("\n");
        }
        printf("# per case: moves of the refitted parameters in %% of their prior range (fixed one = '*'); src = start that led (0 truth, 1-2 random)\n");
        printf("%-4s %-10s %-5s %-6s %9s %9s %3s  %5s %5s %5s %5s %5s %5s %5s %5s %5s\n", "t", "class", "par", "delta",
               "D0", "Dmin", "src", "v_A", "c_s", "thB", "R_in", "Lst", "FUV", "EUV", "LX", "inc");
        for (i = 0; i < n_cases; i++) {
            const tcase *c = &cases[i];
            const ppd_param_info *p = ppd_param(SH_PAR[c->sh]);
            printf("%-4d %-10s %-5s %+6.2f %9.2e %9.2e %3d ", c->t, CLS[c->cls], p->name, c->sign * SH_DELTA[c->sh],
                   c->D0, c->Dmin, c->src);
            for (j = 0; j < NP; j++) {
                const ppd_param_info *q = ppd_param(j);
                if (j == SH_PAR[c->sh]) printf(" %5s", "*");
                else printf(" %+5.0f", 100.0 * (c->best[j] - theta[(size_t)c->t * NP + j]) / (q->hi - q->lo));
            }
            printf("\n");
        }
    }

    {
        double *v = (double *)malloc(sizeof(double) * (size_t)(n_cases + K * N_NUDGE + 1));
        double *v2 = (double *)malloc(sizeof(double) * (size_t)(n_cases + 1));
        double nz[2];
        int k, n, ncl[2] = { 0, 0 };
        long evals = 0;
        if (!v || !v2) { fprintf(stderr, "out of memory\n"); return 1; }
        for (t = 0; t < K; t++) ncl[cls[t]]++;
        for (k = 0; k < 2; k++) {
            n = 0;
            for (t = 0; t < K; t++)
                if (cls[t] == k) for (i = 0; i < N_NUDGE; i++) v[n++] = nudge[(size_t)t * N_NUDGE + i];
            nz[k] = quant(v, n, 0.5);
        }
        for (i = 0; i < n_cases; i++) evals += cases[i].n_eval;
        printf("\n# K = %d test theta (%d primordial, %d cavity), %d cases, budget %ld simulate calls/case, "
               "%ld calls, %.1f s\n", K, ncl[0], ncl[1], n_cases, budget, evals, bench_now() - t_start);
        printf("# nudge scale (median D, every parameter +-1%% of range): primordial %.2e, cavity %.2e\n", nz[0], nz[1]);
        for (k = 0; k < 2; k++) {
            printf("# single 1%% nudges, median D, %-10s:", CLS[k]);
            for (j = 0; j < NP; j++) {
                n = 0;
                for (t = 0; t < K; t++) if (cls[t] == k) v[n++] = nudge1[(size_t)t * NP + j];
                printf(" %s %.1e", ppd_param(j)->name, quant(v, n, 0.5));
            }
            printf("\n");
        }
        if (n_cases > 0) {
            printf("| param | delta | class | n | med D0 | med Dmin | p10 Dmin | p90 Dmin | max Dmin | med Dmin/nudge | med Dmin/D0 |\n");
            printf("|---|---|---|---|---|---|---|---|---|---|---|\n");
        }
        for (j = 0; j < 4 && n_cases > 0; j++)
            for (k = 0; k < 2; k++) {
                double mD0, mD, p10, p90, pmax, mr;
                n = 0;
                for (i = 0; i < n_cases; i++)
                    if (cases[i].sh == j && cases[i].cls == k) {
                        v[n] = cases[i].D0;
                        v2[n] = cases[i].Dmin / cases[i].D0;
                        n++;
                    }
                mD0 = quant(v, n, 0.5);
                mr = quant(v2, n, 0.5);
                n = 0;
                for (i = 0; i < n_cases; i++) if (cases[i].sh == j && cases[i].cls == k) v[n++] = cases[i].Dmin;
                mD = quant(v, n, 0.5); p10 = quant(v, n, 0.1); p90 = quant(v, n, 0.9); pmax = quant(v, n, 1.0);
                printf("| %s | +-%g | %s | %d | %.2e | %.2e | %.2e | %.2e | %.2e | %.2f | %.3f |\n",
                       ppd_param(SH_PAR[j])->name, SH_DELTA[j], CLS[k], n, mD0, mD, p10, p90, pmax, mD / nz[k], mr);
                ok = n > 0;
                printf("JSON {\"tool\":\"degeneracy\",\"param\":\"%s\",\"delta\":%g,\"class\":\"%s\",\"n\":%d,"
                       "\"med_D0\":%.4g,\"med_Dmin\":%.4g,\"p90_Dmin\":%.4g,\"nudge\":%.4g,\"seed\":%llu,"
                       "\"budget\":%ld}\n",
                       ppd_param(SH_PAR[j])->name, SH_DELTA[j], CLS[k], n, ok ? mD0 : 0, ok ? mD : 0, ok ? p90 : 0,
                       nz[k], seed, budget);
            }
        /* Fisher check: Bayes R^2 = 1 - mean(posterior var)/prior var at a given
           per-bin noise; sigma* is where inc reaches 0.98 (about the encoder's
           inc), i.e. the encoder read as an effective noise level. Prior
           variances per class from prior draws (R_in differs by class). */
        {
            double pv[3][NP], mu[3][NP], sig[6] = { 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 0 }, lo_s = -6, hi_s = 0;
            long cnt[3] = { 0, 0, 0 };
            int it, q, nf = 0;
            ppd_rng pr;
            memset(pv, 0, sizeof pv);
            memset(mu, 0, sizeof mu);
            ppd_rng_seed(&pr, seed, 900000);
            for (it = 0; it < 200000; it++) {
                double th[NP];
                int c2;
                ppd_prior_sample(&pr, th);
                c2 = pow(10.0, th[3]) >= R_CAVITY;
                for (q = 0; q < 3; q++) {
                    if (q < 2 && q != c2) continue;
                    cnt[q]++;
                    for (j = 0; j < NP; j++) {
                        double d = th[j] - mu[q][j];
                        mu[q][j] += d / cnt[q];
                        pv[q][j] += d * (th[j] - mu[q][j]);
                    }
                }
            }
            for (q = 0; q < 3; q++) for (j = 0; j < NP; j++) pv[q][j] /= cnt[q] - 1;
            for (t = 0; t < K; t++) nf += fish_ok[t];
            /* bisection in log10 sigma for R^2(inc) = 0.98 over all test theta */
            for (it = 0; it < 50; it++) {
                double mid = 0.5 * (lo_s + hi_s), sv = 0, var[NP];
                for (t = 0; t < K; t++)
                    if (fish_ok[t] && post_var(fish + (size_t)t * NP * NP, pv[2], pow(10.0, mid), var) == 0) sv += var[8];
                if (1.0 - sv / nf / pv[2][8] > 0.98) lo_s = mid; else hi_s = mid;
            }
            sig[5] = pow(10.0, 0.5 * (lo_s + hi_s));
            printf("\n# Fisher check (local, linear; %d/%d theta): predicted Bayes R^2 at per-bin noise sigma (units of the peak)\n",
                   nf, K);
            printf("| sigma | set |");
            for (j = 0; j < NP; j++) printf(" %s |", ppd_param(j)->name);
            printf("\n|---|---|");
            for (j = 0; j < NP; j++) printf("---|");
            printf("\n");
            for (i = 0; i < 6; i++)
                for (q = 2; q >= 0; q--) {
                    double r2[NP], sv[NP], var[NP];
                    int nn = 0;
                    memset(sv, 0, sizeof sv);
                    for (t = 0; t < K; t++) {
                        if (!fish_ok[t] || (q < 2 && cls[t] != q)) continue;
                        if (post_var(fish + (size_t)t * NP * NP, pv[q], sig[i], var)) continue;
                        for (j = 0; j < NP; j++) sv[j] += var[j];
                        nn++;
                    }
                    printf("| %.2e%s | %s |", sig[i], i == 5 ? " (inc=0.98)" : "", q == 2 ? "all" : CLS[q]);
                    for (j = 0; j < NP; j++) {
                        r2[j] = nn ? 1.0 - sv[j] / nn / pv[q][j] : NAN;
                        printf(" %.2f |", r2[j]);
                    }
                    printf("\n");
                    if (i == 5)
                        printf("JSON {\"tool\":\"degeneracy\",\"fisher\":1,\"class\":\"%s\",\"sigma\":%.4g,\"n\":%d,"
                               "\"r2_v_A\":%.3f,\"r2_c_s\":%.3f,\"r2_theta_B\":%.3f,\"r2_R_in\":%.3f,\"r2_L_stell\":%.3f,"
                               "\"r2_inc\":%.3f,\"seed\":%llu}\n",
                               q == 2 ? "all" : CLS[q], sig[i], nn, r2[0], r2[1], r2[2], r2[3], r2[4], r2[8], seed);
                }
        }
        free(v);
        free(v2);
    }
    for (i = 0; i < n_threads; i++) ppd_sim_work_destroy(&ws[i]);
    free(theta); free(peak); free(nudge); free(nudge1); free(fish); free(fish_ok); free(xref); free(cls); free(cases); free(ws);
    return 0;
}

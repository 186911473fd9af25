/* calib_defaults - held-out SBC of flow options on one trained encoder, for
   choosing the library's defaults (docs/calibration.md).
   Build: make build/calib_defaults
   Usage: build/calib_defaults --train DIR --test DIR [--encoder FILE] [--seed 3]
          [--threads 2] [--epochs-encoder 25] [--filters 16,32,64] [--cases 1000]
          [--samples 1000] [--sharp 100] OPTION...
   DIR holds theta.npy and x.npy (`ppdsbi simulate`). The training set is
   split as `ppdsbi train` splits it (seed, 15% held out); the encoder is
   trained once on it (or loaded from --encoder when that file exists, and
   saved there otherwise), then every OPTION trains only the flow on the
   same contexts and runs ppd_sbi_sbc on the first --cases spectra of the
   test set (fresh simulations). OPTION is a comma list of
   K=<flows> rows=<flow_rows 0|1> noise=<ctx_noise> pat=<patience>
   hid=<n_hidden> nt=<n_transforms> layers=<n_layers> lr=<lr> batch=<batch>
   raw=1 (flow on raw theta) nsf=<1 spline flow | 0 MAF> bins=<NSF spline
   bins, 2..64> probit=1 (an
   experiment outside the library: theta mapped by Phi^-1 of its box
   position, the flow trained on that unbounded; cdf=1 the same with
   Phi^-1 of the built-in prior's CDF instead of the box position; ranks and marginal
   coverage are invariant under the map, HPD and TARP are computed in the
   mapped space); unset keys keep the library defaults. One tab-separated line per option:
   option, flow training wall s and CPU s, marginal 68% / 95% coverage
   (min, max over the parameters), parameters with rank KS p < 0.01, the
   smallest KS p, joint HPD 68% / 95%, TARP ATC, sharpness (mean over the
   first --sharp test spectra and the parameters of posterior sd / prior sd,
   the prior sd of a box being its width / sqrt 12), SBC wall s. */
#define _POSIX_C_SOURCE 200809L
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>
#include <time.h>
#include <sys/stat.h>

static double wall_now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}
static double cpu_now(void) {
    struct timespec t;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static int load_set(const char *dir, ppd_array *th, ppd_array *x) {
    char p[4096];
    ppd_err e;
    snprintf(p, sizeof p, "%s/theta.npy", dir);
    if (ppd_npy_load(p, th, NULL, &e) != PPD_OK) { fprintf(stderr, "calib_defaults: %s\n", e.msg); return 1; }
    snprintf(p, sizeof p, "%s/x.npy", dir);
    if (ppd_npy_load(p, x, NULL, &e) != PPD_OK) { fprintf(stderr, "calib_defaults: %s\n", e.msg); return 1; }
    if (th->ndim != 2 || x->ndim != 2 || th->shape[0] != x->shape[0] || (int)th->shape[1] != PPD_NPARAM) {
        fprintf(stderr, "calib_defaults: %s: theta (n, %d) and x (n, L) expected\n", dir, PPD_NPARAM);
        return 1;
    }
    return 0;
}

/* Standard normal quantile: Acklam's rational approximation, one Halley
   step on erfc (|error| ~ 1e-15). */
static double norm_ppf(double p) {
    static const double a[6] = { -3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02, 1.383577518672690e+02, -3.066479806614716e+01, 2.506628277459239e+00 };
    static const double b[5] = { -5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02, 6.680131188771972e+01, -1.328068155288572e+01 };
    static const double c[6] = { -7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00, -2.549732539343734e+00, 4.374664141464968e+00, 2.938163982698783e+00 };
    static const double d[4] = { 7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00, 3.754408661907416e+00 };
    double q, r, x, e, u;
    if (p < 0.02425) { q = sqrt(-2 * log(p)); x = (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) / ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1); }
    else if (p > 1 - 0.02425) { q = sqrt(-2 * log(1 - p)); x = -(((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) / ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1); }
    else { q = p - 0.5; r = q * q; x = (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5]) * q / (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1); }
    e = 0.5 * erfc(-x / sqrt(2.0)) - p;
    u = e * sqrt(2 * 3.14159265358979323846) * exp(x * x / 2);
    return x - u / (1 + x * u / 2);
}
/* experiment cdf=1: theta -> Phi^-1(F(theta)) with F the built-in prior's
   CDF, tabulated (trapezoid on CDF_N intervals of ppd__prior_logpdf). */
#define CDF_N 20000
static double g_cdf[PPD_NPARAM][CDF_N + 1];
static void cdf_build(const double *lo, const double *hi) {
    int j, k;
    for (j = 0; j < PPD_NPARAM; j++) {
        double h = (hi[j] - lo[j]) / CDF_N, prev = exp(ppd__prior_logpdf(j, lo[j])), s = 0;
        g_cdf[j][0] = 0;
        for (k = 1; k <= CDF_N; k++) {
            double cur = exp(ppd__prior_logpdf(j, lo[j] + h * k));
            s += 0.5 * h * (prev + cur) + 1e-12 * h;   /* strictly increasing */
            g_cdf[j][k] = s; prev = cur;
        }
        for (k = 1; k <= CDF_N; k++) g_cdf[j][k] /= s;
    }
}
static double cdf_eval(int j, double v, const double *lo, const double *hi) {
    double t = (v - lo[j]) / (hi[j] - lo[j]) * CDF_N, f;
    int k = (int)floor(t);
    if (k < 0) return 0;
    if (k >= CDF_N) return 1;
    f = t - k;
    return g_cdf[j][k] + f * (g_cdf[j][k + 1] - g_cdf[j][k]);
}
static double cdf_inv(int j, double u, const double *lo, const double *hi) {
    int a = 0, b = CDF_N;
    while (b - a > 1) { int c = (a + b) / 2; if (g_cdf[j][c] <= u) a = c; else b = c; }
    return lo[j] + (hi[j] - lo[j]) / CDF_N * (a + (u - g_cdf[j][a]) / (g_cdf[j][b] - g_cdf[j][a]));
}
static int g_cdfmap;
static void probit_rows(float *th, int n, const double *lo, const double *hi) {
    int i, j;
    for (i = 0; i < n; i++) for (j = 0; j < PPD_NPARAM; j++) {
        double u = g_cdfmap ? cdf_eval(j, (double)th[(size_t)i * PPD_NPARAM + j], lo, hi)
                            : ((double)th[(size_t)i * PPD_NPARAM + j] - lo[j]) / (hi[j] - lo[j]);
        if (u < 1e-9) u = 1e-9;
        if (u > 1 - 1e-9) u = 1 - 1e-9;
        th[(size_t)i * PPD_NPARAM + j] = (float)norm_ppf(u);
    }
}
static int g_probit;

/* K=3,rows=1,noise=0.1,pat=20 -> desc fields; 0 ok */
static int parse_option(const char *opt, ppd_sbi_desc *sd) {
    char buf[256], *tok, *save = NULL;
    snprintf(buf, sizeof buf, "%s", opt);
    for (tok = strtok_r(buf, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
        char *eq = strchr(tok, '=');
        double v;
        if (!eq) return 1;
        *eq = '\0';
        v = atof(eq + 1);
        if (!strcmp(tok, "K")) sd->n_flows = (int)v;
        else if (!strcmp(tok, "rows")) sd->flow_rows = (int)v;
        else if (!strcmp(tok, "noise")) sd->ctx_noise = (float)v;
        else if (!strcmp(tok, "pat")) sd->flow_train.patience = (int)v;
        else if (!strcmp(tok, "hid")) sd->flow.n_hidden = (int)v;
        else if (!strcmp(tok, "nt")) sd->flow.n_transforms = (int)v;
        else if (!strcmp(tok, "layers")) sd->flow.n_layers = (int)v;
        else if (!strcmp(tok, "lr")) sd->flow_train.lr = (float)v;
        else if (!strcmp(tok, "batch")) sd->flow_train.batch = (int)v;
        else if (!strcmp(tok, "raw")) sd->prior_transform = v != 0.0 ? -1 : 0;
        else if (!strcmp(tok, "probit")) g_probit = v != 0.0;
        else if (!strcmp(tok, "cdf")) g_probit = g_cdfmap = v != 0.0;
        else if (!strcmp(tok, "bins")) sd->flow.n_bins = (int)v;
        else if (!strcmp(tok, "nsf")) sd->flow_kind = v != 0.0 ? PPD_SBI_FLOW_NSF : PPD_SBI_FLOW_MAF;
        else return 1;
    }
    return 0;
}

int main(int argc, char **argv) {
    const char *train_dir = NULL, *test_dir = NULL, *enc_path = NULL;
    long seed = 3;
    int threads = 2, epochs = 25, f[3] = { 16, 32, 64 }, cases = 1000, samples = 1000, n_sharp = 100, a, j, i;
    ppd_array th, xx, tth, txx;
    ppd_sbi_desc base;
    ppd_sbi_model m0;
    ppd_sbi_rows rows;
    ppd_err e;
    float *ctx = NULL;
    double lo[PPD_NPARAM], hi[PPD_NPARAM];
    const char *names[PPD_NPARAM];
    ppd_dataset ds;
    struct stat stt;
    memset(&th, 0, sizeof th); memset(&xx, 0, sizeof xx); memset(&tth, 0, sizeof tth); memset(&txx, 0, sizeof txx);
    for (a = 1; a < argc && argv[a][0] == '-' && argv[a][1] == '-'; a += 2) {
        if (a + 1 >= argc) { fprintf(stderr, "calib_defaults: %s needs a value\n", argv[a]); return 2; }
        if (!strcmp(argv[a], "--train")) train_dir = argv[a + 1];
        else if (!strcmp(argv[a], "--test")) test_dir = argv[a + 1];
        else if (!strcmp(argv[a], "--encoder")) enc_path = argv[a + 1];
        else if (!strcmp(argv[a], "--seed")) seed = atol(argv[a + 1]);
        else if (!strcmp(argv[a], "--threads")) threads = atoi(argv[a + 1]);
        else if (!strcmp(argv[a], "--epochs-encoder")) epochs = atoi(argv[a + 1]);
        else if (!strcmp(argv[a], "--cases")) cases = atoi(argv[a + 1]);
        else if (!strcmp(argv[a], "--samples")) samples = atoi(argv[a + 1]);
        else if (!strcmp(argv[a], "--sharp")) n_sharp = atoi(argv[a + 1]);
        else if (!strcmp(argv[a], "--filters")) {
            if (sscanf(argv[a + 1], "%d,%d,%d", &f[0], &f[1], &f[2]) != 3) { fprintf(stderr, "calib_defaults: --filters a,b,c\n"); return 2; }
        } else { fprintf(stderr, "calib_defaults: unknown option %s\n", argv[a]); return 2; }
    }
    if (!train_dir || !test_dir || a >= argc || threads < 1 || cases < 2 || samples < 10) {
        fprintf(stderr, "usage: calib_defaults --train DIR --test DIR [--encoder FILE] [--seed S] [--threads T] "
                        "[--epochs-encoder E] [--filters a,b,c] [--cases M] [--samples N] [--sharp S] OPTION...\n");
        return 2;
    }
    if (load_set(train_dir, &th, &xx) || load_set(test_dir, &tth, &txx)) return 1;
    if ((int)txx.shape[1] != (int)xx.shape[1]) { fprintf(stderr, "calib_defaults: train and test spectra differ in length\n"); return 1; }
    if (cases > (int)tth.shape[0]) cases = (int)tth.shape[0];
    if (n_sharp > cases) n_sharp = cases;
    for (j = 0; j < PPD_NPARAM; j++) { lo[j] = ppd_param(j)->lo; hi[j] = ppd_param(j)->hi; names[j] = ppd_param(j)->name; }
    memset(&base, 0, sizeof base);
    base.seed = (uint64_t)seed;
    base.n_threads = threads;
    base.enc.filters[0] = f[0]; base.enc.filters[1] = f[1]; base.enc.filters[2] = f[2];
    base.enc_train.epochs = epochs;
    base.lo = lo; base.hi = hi; base.names = names;
    ds.n = (int)th.shape[0]; ds.d = PPD_NPARAM; ds.l = (int)xx.shape[1]; ds.theta = th.data; ds.x = xx.data;
    /* the encoder, once */
    if (ppd_sbi_split(&m0, &ds, &base, &rows, NULL, &e) != PPD_OK) { fprintf(stderr, "calib_defaults: %s\n", e.msg); return 1; }
    if (enc_path && stat(enc_path, &stt) == 0) {
        if (ppd_enc_load(&m0.enc, enc_path, NULL, &e) != PPD_OK) { fprintf(stderr, "calib_defaults: %s\n", e.msg); return 1; }
        if (m0.enc.d.n_in != ds.l || m0.enc.d.n_latent != m0.c) {
            fprintf(stderr, "calib_defaults: %s: an encoder of %d bins and %d outputs, the data need %d and %d\n", enc_path,
                    m0.enc.d.n_in, m0.enc.d.n_latent, ds.l, m0.c);
            return 1;
        }
        m0.has_encoder = 1;
        fprintf(stderr, "calib_defaults: encoder from %s\n", enc_path);
    } else {
        double t0 = wall_now(), c0 = cpu_now();
        if (ppd_sbi_train_encoder(&m0, &rows, &base, NULL, &e) != PPD_OK) { fprintf(stderr, "calib_defaults: %s\n", e.msg); return 1; }
        fprintf(stderr, "calib_defaults: encoder trained in %.1f s wall, %.1f s CPU\n", wall_now() - t0, cpu_now() - c0);
        printf("# encoder %s: %.1f s wall %.1f s CPU\n", train_dir, wall_now() - t0, cpu_now() - c0);
        if (enc_path && ppd_enc_save(&m0.enc, enc_path, &e) != PPD_OK) { fprintf(stderr, "calib_defaults: %s\n", e.msg); return 1; }
    }
    ctx = (float *)malloc(sizeof(float) * (size_t)rows.n * m0.c);
    if (!ctx || ppd_sbi_context(&m0, rows.n, rows.x, ctx, threads, &e) != PPD_OK) { fprintf(stderr, "calib_defaults: context\n"); return 1; }
    printf("# train %s (%d rows used), test %s (%d cases, %d samples), seed %ld, threads %d\n",
           train_dir, rows.n, test_dir, cases, samples, seed, threads);
    printf("option\tflow_wall_s\tflow_cpu_s\tcov68_min\tcov68_max\tcov95_min\tcov95_max\tks_fail\tks_pmin\thpd68\thpd95\ttarp_atc\tsharp\tsbc_wall_s\n");
    fflush(stdout);
    for (; a < argc; a++) {
        ppd_sbi_desc sd = base;
        ppd_sbi_model m;
        ppd_sbi_rows r2;
        ppd_sbc sbc;
        ppd_sbi_sbc_desc cd;
        ppd_sbi_report rep;
        double t0, c0, tw, tc, c68l = 1, c68h = 0, c95l = 1, c95h = 0, pmin = 1, sharp = 0, ts, h68 = NAN, h95 = NAN;
        int nfail = 0;
        size_t k2;
        float *smp;
        ppd_rng rng;
        ppd_dataset ds2 = ds;
        ppd_sbi_rows rows2 = rows;
        float *pth = NULL, *prt = NULL, *ptt = NULL;
        const float *test_th = tth.data;
        g_probit = 0; g_cdfmap = 0;
        if (parse_option(argv[a], &sd)) { fprintf(stderr, "calib_defaults: bad option %s\n", argv[a]); return 2; }
        if (g_cdfmap) cdf_build(lo, hi);
        if (g_probit) {   /* experiment: theta -> Phi^-1 of its box position, flow on that (unbounded) */
            pth = (float *)malloc(sizeof(float) * (size_t)ds.n * PPD_NPARAM);
            prt = (float *)malloc(sizeof(float) * (size_t)rows.n * PPD_NPARAM);
            ptt = (float *)malloc(sizeof(float) * (size_t)tth.shape[0] * PPD_NPARAM);
            memcpy(pth, ds.theta, sizeof(float) * (size_t)ds.n * PPD_NPARAM); probit_rows(pth, ds.n, lo, hi);
            memcpy(prt, rows.theta, sizeof(float) * (size_t)rows.n * PPD_NPARAM); probit_rows(prt, rows.n, lo, hi);
            memcpy(ptt, tth.data, sizeof(float) * (size_t)tth.shape[0] * PPD_NPARAM); probit_rows(ptt, (int)tth.shape[0], lo, hi);
            ds2.theta = pth; rows2.theta = prt; test_th = ptt;
            sd.lo = NULL; sd.hi = NULL;
        }
        if (ppd_sbi_split(&m, &ds2, &sd, &r2, NULL, &e) != PPD_OK) { fprintf(stderr, "calib_defaults: %s\n", e.msg); return 1; }
        ppd_sbi_rows_free(&r2);
        {   /* the same encoder: a copy through its serialisation */
            ppd_buf b;
            ppd_rd rd;
            memset(&b, 0, sizeof b);
            if (ppd_enc_serialize(&m0.enc, &b) != PPD_OK) { fprintf(stderr, "calib_defaults: encoder copy\n"); return 1; }
            rd.p = b.data; rd.len = b.len; rd.pos = 0; rd.err = &e;
            if (ppd_enc_deserialize(&m.enc, &rd, NULL, &e) != PPD_OK) { fprintf(stderr, "calib_defaults: %s\n", e.msg); return 1; }
            ppd_buf_free(&b);
            m.has_encoder = 1;
        }
        t0 = wall_now(); c0 = cpu_now();
        if (ppd_sbi_train_flow(&m, &rows2, ctx, &sd, &rep, &e) != PPD_OK) { fprintf(stderr, "calib_defaults: %s: %s\n", argv[a], e.msg); return 1; }
        tw = wall_now() - t0; tc = cpu_now() - c0;
        memset(&cd, 0, sizeof cd);
        cd.n_samples = samples; cd.seed = 7; cd.n_threads = threads;
        ts = wall_now();
        if (ppd_sbi_sbc(&m, cases, test_th, txx.data, &cd, &sbc, NULL, &e) != PPD_OK) { fprintf(stderr, "calib_defaults: %s\n", e.msg); return 1; }
        for (j = 0; j < PPD_NPARAM; j++) {
            double c68, c95;
            ppd_sbc_coverage(&sbc, j, 0.68, &c68, NULL);
            ppd_sbc_coverage(&sbc, j, 0.95, &c95, NULL);
            if (c68 < c68l) c68l = c68;
            if (c68 > c68h) c68h = c68;
            if (c95 < c95l) c95l = c95;
            if (c95 > c95h) c95h = c95;
            if (sbc.ks_p[j] < 0.01) nfail++;
            if (sbc.ks_p[j] < pmin) pmin = sbc.ks_p[j];
        }
        smp = (float *)malloc(sizeof(float) * (size_t)samples * PPD_NPARAM);
        ppd_rng_seed(&rng, 11, 0);
        for (i = 0; smp && i < n_sharp; i++) {
            if (ppd_sbi_posterior_sample(&m, txx.data + (size_t)i * ds.l, samples, &rng, smp, NULL, NULL, threads, &e) != PPD_OK) {
                fprintf(stderr, "calib_defaults: %s\n", e.msg); return 1;
            }
            if (g_probit)   /* back to theta for the sharpness */
                for (k2 = 0; k2 < (size_t)samples * PPD_NPARAM; k2++) {
                    int jj = (int)(k2 % PPD_NPARAM);
                    double u = 0.5 * erfc(-(double)smp[k2] / sqrt(2.0));
                    smp[k2] = (float)(g_cdfmap ? cdf_inv(jj, u, lo, hi) : lo[jj] + (hi[jj] - lo[jj]) * u);
                }
            for (j = 0; j < PPD_NPARAM; j++) {
                double mu = 0, v = 0;
                int k;
                for (k = 0; k < samples; k++) mu += (double)smp[(size_t)k * PPD_NPARAM + j];
                mu /= samples;
                for (k = 0; k < samples; k++) { double d = (double)smp[(size_t)k * PPD_NPARAM + j] - mu; v += d * d; }
                sharp += sqrt(v / (samples - 1)) / ((hi[j] - lo[j]) / sqrt(12.0));
            }
        }
        free(smp);
        sharp /= (double)n_sharp * PPD_NPARAM;
        for (i = 0; i < sbc.n_levels; i++) {
            if (fabs(sbc.levels[i] - 0.68) < 1e-9) h68 = sbc.cov_hpd[i];
            if (fabs(sbc.levels[i] - 0.95) < 1e-9) h95 = sbc.cov_hpd[i];
        }
        printf("# %s per parameter (cov68 cov95 ks_p):", argv[a]);
        for (j = 0; j < PPD_NPARAM; j++) {
            double c68, c95;
            ppd_sbc_coverage(&sbc, j, 0.68, &c68, NULL);
            ppd_sbc_coverage(&sbc, j, 0.95, &c95, NULL);
            printf(" %s %.3f %.3f %.2g;", names[j], c68, c95, sbc.ks_p[j]);
        }
        printf(" flow epochs %d best %d\n", rep.flow_epochs, rep.flow_best_epoch);
        printf("%s\t%.1f\t%.1f\t%.3f\t%.3f\t%.3f\t%.3f\t%d\t%.2g\t%.3f\t%.3f\t%+.4f\t%.3f\t%.1f\n", argv[a], tw, tc, c68l, c68h, c95l,
               c95h, nfail, pmin, h68, h95, sbc.tarp_atc, sharp, wall_now() - ts);
        fflush(stdout);
        ppd_sbc_destroy(&sbc);
        ppd_sbi_destroy(&m);
        free(pth); free(prt); free(ptt);
    }
    free(ctx);
    ppd_sbi_rows_free(&rows);
    ppd_sbi_destroy(&m0);
    ppd_array_free(&th, NULL); ppd_array_free(&xx, NULL); ppd_array_free(&tth, NULL); ppd_array_free(&txx, NULL);
    return 0;
}

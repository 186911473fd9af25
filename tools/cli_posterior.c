#include "cli.h"
#include <math.h>
/* ppdsbi posterior --model MODEL --x SPEC.npy -n 10000 --out SAMPLES.npy:
   SPEC one spectrum (L) or a batch (M x L) -> n x D or M x n x D samples;
   prints per-parameter median, 16/84 percentiles and the MAP (best sample
   by log q) for each spectrum. */

static int cli__cmpf(const void *a, const void *b) {
    float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}

/* Percentile by linear interpolation of the sorted column (numpy default). */
static double cli__pct(const float *sorted, int n, double p) {
    double pos = p / 100.0 * (n - 1);
    int i = (int)floor(pos);
    double f = pos - i;
    if (i >= n - 1) return sorted[n - 1];
    return (double)sorted[i] * (1.0 - f) + (double)sorted[i + 1] * f;
}

int cli_posterior(int argc, char **argv) {
    const char *model = NULL, *xpath = NULL, *out = NULL;
    long n = 10000, seed = 0;
    int threads = 1, rc, M, L, k, j, i;
    ppd_sbi_model m;
    ppd_array x;
    ppd_err e;
    float *smp = NULL, *col = NULL, *lp = NULL;
    ppd_rng r;
    const cli_opt opts[] = {
        { "--model", CLI_STR, &model, "model file from ppdsbi train [required]" },
        { "--x", CLI_STR, &xpath, "SPEC.npy: one spectrum (L) or a batch (M x L) [required]" },
        { "-n", CLI_LONG, &n, "samples per spectrum (default 10000)" },
        { "--out", CLI_STR, &out, "SAMPLES.npy to write (n x D or M x n x D) [required]" },
        { "--seed", CLI_LONG, &seed, "seed (default 0)" },
        { "--threads", CLI_INT, &threads, "threads (default 1)" },
        { NULL, CLI_STR, NULL, NULL }
    };
    if ((rc = cli_args("posterior", "sample the posterior for one or more spectra", argc, argv, opts)) != CLI_CONTINUE) return rc;
    rc = CLI_OK;
    if (!model || !xpath || !out) {
        fprintf(stderr, "ppdsbi posterior: --model, --x and --out are required\n");
        cli_usage("posterior", "sample the posterior for one or more spectra", opts);
        return CLI_USAGE;
    }
    if (n < 1 || n > 100000000L || threads < 1 || threads > 256) { fprintf(stderr, "ppdsbi posterior: -n must be 1..1e8, --threads 1..256\n"); return CLI_USAGE; }
    if (ppd_sbi_load(&m, model, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi posterior: %s: %s\n", model, e.msg); return cli_exit_for(e.status); }
    if (ppd_npy_load(xpath, &x, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi posterior: %s: %s\n", xpath, e.msg); ppd_sbi_destroy(&m); return cli_exit_for(e.status); }
    if (x.ndim == 1) { M = 1; L = (int)x.shape[0]; }
    else if (x.ndim == 2) { M = (int)x.shape[0]; L = (int)x.shape[1]; }
    else { fprintf(stderr, "ppdsbi posterior: %s is %d-d; want (L) or (M, L)\n", xpath, x.ndim); rc = CLI_BAD_INPUT; goto done; }
    if (L != m.l) { fprintf(stderr, "ppdsbi posterior: %s has spectra of length %d, the model wants %d\n", xpath, L, m.l); rc = CLI_BAD_INPUT; goto done; }
    if ((rc = cli_check_spectra("posterior", xpath, &x, M, L)) != CLI_OK) goto done;
    if ((rc = cli_obs_check("posterior", m.meta, xpath)) != CLI_OK) goto done;   /* grid / LSF of an observed X */
    if ((double)M * n * m.d > 2e9) { fprintf(stderr, "ppdsbi posterior: %d x %ld x %d samples is too many\n", M, n, m.d); rc = CLI_BAD_INPUT; goto done; }
    smp = (float *)malloc(sizeof(float) * (size_t)M * n * m.d);
    col = (float *)malloc(sizeof(float) * (size_t)n);
    lp = (float *)malloc(sizeof(float) * (size_t)n);
    if (!smp || !col || !lp) { fprintf(stderr, "ppdsbi posterior: out of memory\n"); rc = CLI_IO; goto done; }
    ppd_rng_seed(&r, (uint64_t)seed, 0);
    for (k = 0; k < M; k++) {
        ppd_flow_sample_info info;
        float *s = smp + (size_t)k * n * m.d;
        const float *xk = x.data + (size_t)k * L;
        int best = 0;
        if (ppd_sbi_posterior_sample(&m, xk, (int)n, &r, s, lp, &info, threads, &e) != PPD_OK) {
            fprintf(stderr, "ppdsbi posterior: spectrum %d: %s\n", k, e.msg); rc = cli_exit_for(e.status); goto done;
        }
        for (i = 1; i < n; i++) if (lp[i] > lp[best]) best = i;
        printf("spectrum %d: %ld samples, prior-support acceptance %.4f%s\n", k, n, info.acceptance,
               info.acceptance < 0.01 ? " (LOW: the posterior leaks out of the prior box)" : "");
        printf("  %-12s %12s %12s %12s %12s  %s\n", "parameter", "median", "p16", "p84", "MAP", "unit");
        for (j = 0; j < m.d; j++) {
            for (i = 0; i < n; i++) col[i] = s[(size_t)i * m.d + j];
            qsort(col, (size_t)n, sizeof(float), cli__cmpf);
            printf("  %-12s %12.5g %12.5g %12.5g %12.5g  %s\n", m.names[j], cli__pct(col, (int)n, 50), cli__pct(col, (int)n, 16),
                   cli__pct(col, (int)n, 84), (double)s[(size_t)best * m.d + j], m.units[j]);
        }
    }
    {
        size_t shp[3];
        ppd_status st;
        if (M == 1 && x.ndim == 1) { shp[0] = (size_t)n; shp[1] = (size_t)m.d; st = ppd_npy_save(out, smp, 2, shp, &e); }
        else { shp[0] = (size_t)M; shp[1] = (size_t)n; shp[2] = (size_t)m.d; st = ppd_npy_save(out, smp, 3, shp, &e); }
        if (st != PPD_OK) { fprintf(stderr, "ppdsbi posterior: %s: %s\n", out, e.msg); rc = cli_exit_for(st); goto done; }
        printf("wrote %s\n", out);
    }
done:
    free(smp); free(col); free(lp);
    ppd_array_free(&x, NULL);
    ppd_sbi_destroy(&m);
    return rc;
}

/* ppdsbi sbc - simulation-based calibration (>>sbc) of a trained model on a
   test set, or of any posterior given as arrays of samples.

     ppdsbi sbc --model MODEL --data TESTDIR [--samples 1000] [--n-test K] [--all] [--threads T] --out sbc.json
     ppdsbi sbc --theta THETA.npy --post SAMPLES.npy [--logq-true LT.npy --logq LQ.npy]
                [--box BOX.npy] [--names a,b,c] --out sbc.json

   Model mode: the test spectra are the model's held-out test rows of
   TESTDIR (the 15% split made by `ppdsbi train`, as the paper's SBC set), or
   every row with --all (or when TESTDIR is another dataset); TARP uses the
   model's prior box. Each case samples from its own RNG stream, so the
   output does not depend on --threads.
   Array mode: THETA (M, D) true parameters, SAMPLES (M, N, D) posterior
   samples for each case, LT (M) / LQ (M, N) log q of truth / samples (joint
   HPD coverage), BOX (2, D) lower/upper bounds for TARP (default per-case).
   Prints a table (per-parameter chi-square and KS p-values, bias,
   dispersion, coverage at 68/95 %; joint HPD coverage and TARP) and writes
   everything to the JSON file (ppd_sbc_write_json). */
#include "cli.h"
#include <math.h>

/* Print the summary table of a finished accumulator. */
void cli_sbc_print_table(const ppd_sbc *s, const char *const *names);
void cli_sbc_print_table(const ppd_sbc *s, const char *const *names) {
    int j;
    double c68, c95, h68 = NAN, h95 = NAN;
    printf("SBC on %d test cases, %d posterior samples each, %d rank bins\n", s->M, s->N, s->B);
    printf("%-12s %9s %9s %8s %8s %7s %7s\n", "parameter", "chi2_p", "ks_p", "bias", "disp", "cov68", "cov95");
    for (j = 0; j < s->D; j++) {
        char nm[32];
        if (names && names[j]) snprintf(nm, sizeof nm, "%s", names[j]); else snprintf(nm, sizeof nm, "theta%d", j);
        ppd_sbc_coverage(s, j, 0.68, &c68, NULL);
        ppd_sbc_coverage(s, j, 0.95, &c95, NULL);
        printf("%-12s %9.3g %9.3g %+8.3f %8.3f %7.3f %7.3f%s\n", nm, s->chi2_p[j], s->ks_p[j], s->bias[j], s->disp[j],
               c68, c95, (s->chi2_p[j] < 0.01 || s->ks_p[j] < 0.01) ? "  <- p < 0.01" : "");
    }
    if (s->n_hpd > 0) { ppd_sbc_coverage(s, -1, 0.68, &h68, NULL); ppd_sbc_coverage(s, -1, 0.95, &h95, NULL); }
    printf("joint HPD coverage: 68%% -> %.3f, 95%% -> %.3f%s\n", h68, h95, s->n_hpd ? "" : " (no log q given)");
    printf("TARP: ATC %+.4f (<0 over-confident, >0 under-confident), KS p %.3g\n", s->tarp_atc, s->tarp_ks_p);
    printf("(dispersion = 12 var(PIT): 1 calibrated, >1 over-confident, <1 under-confident;"
           " bias = mean PIT - 1/2)\n");
}

static int cli__sbc_arrays(const char *theta_p, const char *post_p, const char *lt_p, const char *lq_p,
                           const char *box_p, const char *names_s, int bins, long seed, const char *out) {
    ppd_array th, po, lt, lq, bx;
    ppd_sbc s;
    ppd_sbc_desc sd;
    ppd_err e;
    int M, N, D, i, n, j, rc = CLI_OK, have_lq = lt_p && lq_p;
    double *samp = NULL, *lqs = NULL, *lo = NULL, *hi = NULL, tt[64];
    const char *names[64];
    char nbuf[1024];
    memset(&th, 0, sizeof th); memset(&po, 0, sizeof po); memset(&lt, 0, sizeof lt);
    memset(&lq, 0, sizeof lq); memset(&bx, 0, sizeof bx); memset(&s, 0, sizeof s);
    if (ppd_npy_load(theta_p, &th, NULL, &e) || ppd_npy_load(post_p, &po, NULL, &e)) {
        fprintf(stderr, "ppdsbi sbc: %s\n", e.msg); rc = CLI_BAD_INPUT; goto done;
    }
    if (th.ndim != 2 || po.ndim != 3 || po.shape[0] != th.shape[0] || po.shape[2] != th.shape[1] || th.shape[1] > 64) {
        fprintf(stderr, "ppdsbi sbc: want theta (M, D) and samples (M, N, D) with D <= 64; got %d-d and %d-d arrays\n",
                th.ndim, po.ndim);
        rc = CLI_BAD_INPUT; goto done;
    }
    M = (int)th.shape[0]; D = (int)th.shape[1]; N = (int)po.shape[1];
    if (have_lq) {
        if (ppd_npy_load(lt_p, &lt, NULL, &e) || ppd_npy_load(lq_p, &lq, NULL, &e)) {
            fprintf(stderr, "ppdsbi sbc: %s\n", e.msg); rc = CLI_BAD_INPUT; goto done;
        }
        if (lt.size != (size_t)M || lq.size != (size_t)M * (size_t)N) {
            fprintf(stderr, "ppdsbi sbc: --logq-true must have M=%d values and --logq M*N=%d\n", M, M * N);
            rc = CLI_BAD_INPUT; goto done;
        }
    }
    memset(&sd, 0, sizeof sd);
    if (box_p) {
        if (ppd_npy_load(box_p, &bx, NULL, &e)) { fprintf(stderr, "ppdsbi sbc: %s\n", e.msg); rc = CLI_BAD_INPUT; goto done; }
        if (bx.size != 2 * (size_t)D) { fprintf(stderr, "ppdsbi sbc: --box must be (2, %d)\n", D); rc = CLI_BAD_INPUT; goto done; }
        lo = (double *)malloc(sizeof(double) * (size_t)D); hi = (double *)malloc(sizeof(double) * (size_t)D);
        if (!lo || !hi) { rc = CLI_IO; goto done; }
        for (j = 0; j < D; j++) { lo[j] = bx.data[j]; hi[j] = bx.data[D + j]; }
        sd.box_lo = lo; sd.box_hi = hi;
    }
    sd.n_bins = bins; sd.seed = (uint64_t)seed;
    memset(names, 0, sizeof names);
    cli_split_list(names_s, nbuf, sizeof nbuf, names, 64);
    if (ppd_sbc_create(&s, &sd, D, N, &e)) { fprintf(stderr, "ppdsbi sbc: %s\n", e.msg); rc = cli_exit_for(e.status); goto done; }
    samp = (double *)malloc(sizeof(double) * (size_t)N * (size_t)D);
    lqs = (double *)malloc(sizeof(double) * (size_t)N);
    if (!samp || !lqs) { rc = CLI_IO; goto done; }
    for (i = 0; i < M; i++) {
        double ltv = 0;
        for (j = 0; j < D; j++) tt[j] = th.data[(size_t)i * (size_t)D + (size_t)j];
        for (n = 0; n < N * D; n++) samp[n] = po.data[(size_t)i * (size_t)N * (size_t)D + (size_t)n];
        if (have_lq) { ltv = lt.data[i]; for (n = 0; n < N; n++) lqs[n] = lq.data[(size_t)i * (size_t)N + (size_t)n]; }
        if (ppd_sbc_add(&s, tt, samp, have_lq ? &ltv : NULL, have_lq ? lqs : NULL, &e)) {
            fprintf(stderr, "ppdsbi sbc: %s\n", e.msg); rc = cli_exit_for(e.status); goto done;
        }
    }
    if (ppd_sbc_finish(&s, &e) || ppd_sbc_write_json(&s, names, out, &e)) {
        fprintf(stderr, "ppdsbi sbc: %s\n", e.msg); rc = cli_exit_for(e.status); goto done;
    }
    cli_sbc_print_table(&s, names);
    printf("wrote %s\n", out);
done:
    ppd_sbc_destroy(&s);
    ppd_array_free(&th, NULL); ppd_array_free(&po, NULL); ppd_array_free(&lt, NULL);
    ppd_array_free(&lq, NULL); ppd_array_free(&bx, NULL);
    free(samp); free(lqs); free(lo); free(hi);
    return rc;
}

int cli_sbc_model(const char *model, const char *data, int n_samples, long n_test, int bins, long seed,
                  const char *out, int all_rows, int threads);

int cli_sbc(int argc, char **argv) {
    const char *model = NULL, *data = NULL, *out = NULL, *theta = NULL, *post = NULL, *lt = NULL, *lq = NULL;
    const char *box = NULL, *names = NULL;
    int samples = 1000, bins = 0, all_rows = 0, threads = 1;
    long seed = 0, n_test = 0;
    const cli_opt opts[] = {
        { "--model", CLI_STR, &model, "trained model file (from ppdsbi train)" },
        { "--data", CLI_STR, &data, "test-set directory (theta.npy, x.npy)" },
        { "--samples", CLI_INT, &samples, "posterior samples per test spectrum (default 1000)" },
        { "--n-test", CLI_LONG, &n_test, "use only the first K test spectra (default all)" },
        { "--all", CLI_FLAG, &all_rows, "use every row of --data, not the model's held-out test split" },
        { "--threads", CLI_INT, &threads, "threads (default 1; results do not depend on it)" },
        { "--theta", CLI_STR, &theta, "array mode: true parameters (M, D) .npy" },
        { "--post", CLI_STR, &post, "array mode: posterior samples (M, N, D) .npy" },
        { "--logq-true", CLI_STR, &lt, "array mode: log q of the truths (M) .npy" },
        { "--logq", CLI_STR, &lq, "array mode: log q of the samples (M, N) .npy" },
        { "--box", CLI_STR, &box, "array mode: TARP box (2, D) .npy (default per-case)" },
        { "--names", CLI_STR, &names, "array mode: comma-separated parameter names" },
        { "--bins", CLI_INT, &bins, "rank-histogram bins (default 20)" },
        { "--seed", CLI_LONG, &seed, "seed for PIT jitter, TARP references, sampling (default 0)" },
        { "--out", CLI_STR, &out, "output JSON (required)" },
        { NULL, CLI_STR, NULL, NULL }
    };
    int rc;
    if ((rc = cli_args("sbc", "simulation-based calibration: SBC ranks, coverage, TARP -> JSON", argc, argv, opts)) != CLI_CONTINUE) return rc;
    rc = CLI_OK;
    if (!out) { fprintf(stderr, "ppdsbi sbc: --out is required\n"); return CLI_USAGE; }
    if (threads > 32) threads = 32;
    if (bins < 0 || samples < 2) { fprintf(stderr, "ppdsbi sbc: --bins must be >= 0 and --samples >= 2\n"); return CLI_USAGE; }
    if (theta || post) {
        if (!theta || !post) { fprintf(stderr, "ppdsbi sbc: array mode needs both --theta and --post\n"); return CLI_USAGE; }
        if ((lt == NULL) != (lq == NULL)) { fprintf(stderr, "ppdsbi sbc: give both --logq-true and --logq\n"); return CLI_USAGE; }
        return cli__sbc_arrays(theta, post, lt, lq, box, names, bins, seed, out);
    }
    if (!model || !data) {
        fprintf(stderr, "ppdsbi sbc: need --model and --data (or --theta and --post)\n");
        return CLI_USAGE;
    }
    return cli_sbc_model(model, data, samples, n_test, bins, seed, out, all_rows, threads);
}

/* Model mode: the model's held-out test rows of DATA (or all rows with
   --all, or when the model has no test split matching DATA), calibrated by
   ppd_sbi_sbc (each case samples from its own RNG stream, so the result
   does not depend on the thread count). */
int cli_sbc_model(const char *model, const char *data, int n_samples, long n_test, int bins, long seed,
                  const char *out, int all_rows, int threads);
int cli_sbc_model(const char *model, const char *data, int n_samples, long n_test, int bins, long seed,
                  const char *out, int all_rows, int threads) {
    ppd_sbi_model m;
    ppd_array th, xx;
    ppd_sbc s;
    ppd_sbi_sbc_desc sd;
    ppd_sbi_sbc_report rp;
    ppd_err e;
    char path[4096];
    int D, L, M, i, j, rc = CLI_OK, use_test;
    float *xsel = NULL, *tsel = NULL;
    const char *names[64];
    cli_progress prog;
    double t0 = cli_now();
    memset(&th, 0, sizeof th); memset(&xx, 0, sizeof xx); memset(&s, 0, sizeof s);
    if (ppd_sbi_load(&m, model, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi sbc: %s\n", e.msg); return cli_exit_for(e.status); }
    snprintf(path, sizeof path, "%s/theta.npy", data);
    if (ppd_npy_load(path, &th, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi sbc: %s\n", e.msg); rc = cli_exit_for(e.status); goto done; }
    snprintf(path, sizeof path, "%s/x.npy", data);
    if (ppd_npy_load(path, &xx, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi sbc: %s\n", e.msg); rc = cli_exit_for(e.status); goto done; }
    D = m.d; L = m.l;
    if (th.ndim != 2 || xx.ndim != 2 || (int)th.shape[1] != D || (int)xx.shape[1] != L || th.shape[0] != xx.shape[0]) {
        fprintf(stderr, "ppdsbi sbc: %s holds theta %dx%d and x %dx%d; the model wants D=%d, L=%d\n", data,
                (int)th.shape[0], th.ndim > 1 ? (int)th.shape[1] : 0, (int)xx.shape[0], xx.ndim > 1 ? (int)xx.shape[1] : 0, D, L);
        rc = CLI_BAD_INPUT; goto done;
    }
    if (D > 64) { fprintf(stderr, "ppdsbi sbc: D=%d > 64\n", D); rc = CLI_BAD_INPUT; goto done; }
    use_test = !all_rows && m.n_test > 0;
    for (i = 0; use_test && i < m.n_test; i++) if (m.test_idx[i] >= (int)th.shape[0]) use_test = 0;
    M = use_test ? m.n_test : (int)th.shape[0];
    if (n_test > 0 && n_test < M) M = (int)n_test;
    if (M < 2) { fprintf(stderr, "ppdsbi sbc: %d test spectra, need >= 2\n", M); rc = CLI_BAD_INPUT; goto done; }
    printf("SBC: %d %s spectra of %s, %d posterior samples each\n", M,
           use_test ? "held-out test" : "(all rows)", data, n_samples);
    xsel = (float *)malloc(sizeof(float) * (size_t)M * (size_t)L);
    tsel = (float *)malloc(sizeof(float) * (size_t)M * (size_t)D);
    if (!xsel || !tsel) { rc = CLI_IO; goto done; }
    for (i = 0; i < M; i++) {
        int row = use_test ? m.test_idx[i] : i;
        memcpy(xsel + (size_t)i * L, xx.data + (size_t)row * L, sizeof(float) * (size_t)L);
        memcpy(tsel + (size_t)i * D, th.data + (size_t)row * D, sizeof(float) * (size_t)D);
    }
    memset(&sd, 0, sizeof sd);
    sd.n_samples = n_samples; sd.n_bins = bins; sd.seed = (uint64_t)seed;
    sd.n_threads = threads > 0 ? threads : 1;
    sd.logger = cli_logger(&prog);
    for (j = 0; j < D; j++) names[j] = m.names[j];
    if (ppd_sbi_sbc(&m, M, tsel, xsel, &sd, &s, &rp, &e) != PPD_OK ||
        ppd_sbc_write_json(&s, names, out, &e) != PPD_OK) {
        fprintf(stderr, "\nppdsbi sbc: %s\n", e.msg); rc = cli_exit_for(e.status); goto done;
    }
    cli_sbc_print_table(&s, names);
    printf("mean acceptance inside the prior box: %.3f%s; %.1f s\n", rp.mean_acceptance,
           rp.n_skipped ? " (some cases skipped: sampling budget spent)" : "", cli_now() - t0);
    if (rp.n_skipped) printf("skipped %d of %d cases whose rejection budget ran out\n", rp.n_skipped, M);
    printf("wrote %s\n", out);
done:
    ppd_sbc_destroy(&s);
    ppd_sbi_destroy(&m);
    ppd_array_free(&th, NULL); ppd_array_free(&xx, NULL);
    free(xsel); free(tsel);
    return rc;
}

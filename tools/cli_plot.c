/* ppdsbi plot FIG ... - draw the paper's figures (>>plot) as SVG from .npy
   arrays and from the JSON written by `ppdsbi sbc`.

     ppdsbi plot corner        --samples A.npy [--samples2 B.npy] [--truth T.npy] --out f.svg
     ppdsbi plot prior-encoded --theta TRAIN_THETA.npy --enc ENC_TEST.npy --out fig1.svg   (Fig. 1)
     ppdsbi plot posterior     --samples POST.npy [--truth T.npy] --out fig2.svg           (Fig. 2)
     ppdsbi plot spectra       --x SIM.npy --xmap MAP.npy [--v V.npy] [--cases 4] --out fig3.svg (Fig. 3)
     ppdsbi plot sbc           --sbc sbc.json --out fig4.svg                               (Fig. 4)
     ppdsbi plot dap           --sbc sbc.json --out fig4b.svg   (data-averaged posterior vs prior)
     ppdsbi plot coverage      --sbc sbc.json --out coverage.svg
     ppdsbi plot curves        --log ENC.csv [--log2 FLOW.csv] --out curves.svg
   Common: --names a,b,c (parameter labels, with units), --title T.
   Arrays of shape (..., D) are read as rows of D; --truth takes a (D) array
   or one row (--truth-row K) of an (M, D) array. Loss CSV files have a
   header line and rows "epoch,train,val". */
#include "cli.h"
#include <math.h>

#define CLI__PLOT_MAXD 64

/* The nine parameters of the paper (sect. 2.3), used when --names is absent and D == 9. */
static const char *const cli__plot_paper_names[9] = {
    "v_A", "c_s", "\xce\xb8_B", "R_in", "L_stell", "L_FUV", "L_EUV", "L_X", "inc"
};

/* Load an .npy as doubles, rows of its last dimension. */
static int cli__plot_load(const char *path, double **x, size_t *rows, int *cols) {
    ppd_array a;
    ppd_err e;
    size_t i;
    memset(&a, 0, sizeof a);
    if (ppd_npy_load(path, &a, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi plot: %s\n", e.msg); return CLI_BAD_INPUT; }
    if (a.ndim < 1 || a.size == 0) { fprintf(stderr, "ppdsbi plot: %s is empty\n", path); ppd_array_free(&a, NULL); return CLI_BAD_INPUT; }
    *cols = a.ndim >= 2 ? (int)a.shape[a.ndim - 1] : (int)a.size;
    *rows = a.size / (size_t)*cols;
    *x = (double *)malloc(sizeof(double) * a.size);
    if (!*x) { ppd_array_free(&a, NULL); return CLI_IO; }
    for (i = 0; i < a.size; i++) (*x)[i] = a.data[i];
    ppd_array_free(&a, NULL);
    return CLI_OK;
}

/* ---- minimal reader for the sbc.json this library writes (keys found by
   ppd_io_json_find) ---- */
/* Parse a JSON array of numbers (null -> NaN) at p; returns count. */
static int cli__json_nums(const char *p, double *out, int max) {
    int n = 0;
    char *end;
    if (!p || *p != '[') return -1;
    p++;
    while (*p && *p != ']') {
        while (*p == ' ' || *p == ',' || *p == '\n') p++;
        if (*p == ']') break;
        if (!strncmp(p, "null", 4)) { if (n < max) out[n] = NAN; n++; p += 4; continue; }
        {
            double v = strtod(p, &end);
            if (end == p) return -1;
            if (n < max) out[n] = v;
            n++;
            p = end;
        }
    }
    return n;
}

typedef struct cli__sbcj {
    int D, M, N, B, n_levels, n_tarp;
    char names_buf[2048];
    const char *names[CLI__PLOT_MAXD];
    int *hist;                       /* (D, B) */
    double *expect, band[2], chi2_p[CLI__PLOT_MAXD], ks_p[CLI__PLOT_MAXD];
    double *levels, *cov, *hpd, *alpha, *ecp;
    int dap_B, *prior_hist, *dap_hist;  /* (D, dap_B), only after cli__sbcj_load_dap */
    double *dap_edges, dap_ks_p[CLI__PLOT_MAXD];
    char *doc;
} cli__sbcj;

static void cli__sbcj_free(cli__sbcj *j) {
    free(j->hist); free(j->expect); free(j->levels); free(j->cov); free(j->hpd); free(j->alpha); free(j->ecp); free(j->doc);
    free(j->prior_hist); free(j->dap_hist); free(j->dap_edges);
}

static int cli__sbcj_load(const char *path, cli__sbcj *J) {
    void *data = NULL;
    size_t n = 0;
    ppd_err e;
    const char *p;
    int j, k;
    double tmp[1024];
    memset(J, 0, sizeof *J);
    if (ppd_io_read_file(path, &data, &n, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi plot: %s\n", e.msg); return CLI_IO; }
    J->doc = (char *)malloc(n + 1);
    if (!J->doc) { ppd_free(NULL, data); return CLI_IO; }
    memcpy(J->doc, data, n); J->doc[n] = '\0';
    ppd_free(NULL, data);
    if (!strstr(J->doc, "\"ppdsbi-sbc\"")) { fprintf(stderr, "ppdsbi plot: %s is not a ppdsbi sbc JSON file\n", path); return CLI_BAD_INPUT; }
#define CLI__INT(key, dst) do { p = ppd_io_json_find(J->doc, key); if (!p) goto bad; dst = atoi(p); } while (0)
    CLI__INT("n_cases", J->M); CLI__INT("n_samples", J->N); CLI__INT("n_params", J->D); CLI__INT("n_bins", J->B);
#undef CLI__INT
    if (J->D < 1 || J->D > CLI__PLOT_MAXD || J->B < 1 || J->B > 1024) goto bad;
    /* names: ["a","b",...] (no escapes other than \" expected) */
    p = ppd_io_json_find(J->doc, "names");
    if (!p || *p != '[') goto bad;
    {
        size_t w = 0;
        p++;
        for (j = 0; j < J->D; j++) {
            while (*p && *p != '"') p++;
            if (!*p) goto bad;
            p++;
            J->names[j] = J->names_buf + w;
            while (*p && *p != '"' && w + 1 < sizeof J->names_buf) {
                if (*p == '\\' && p[1]) p++;
                J->names_buf[w++] = *p++;
            }
            J->names_buf[w++] = '\0';
            if (*p) p++;
        }
    }
    J->hist = (int *)malloc(sizeof(int) * (size_t)J->D * (size_t)J->B);
    J->expect = (double *)malloc(sizeof(double) * (size_t)J->B);
    if (!J->hist || !J->expect) return CLI_IO;
    p = ppd_io_json_find(J->doc, "params");
    for (j = 0; j < J->D; j++) {
        p = ppd_io_json_find(p, "chi2_p"); if (!p) goto bad;
        J->chi2_p[j] = !strncmp(p, "null", 4) ? (double)NAN : strtod(p, NULL);
        p = ppd_io_json_find(p, "ks_p"); if (!p) goto bad;
        J->ks_p[j] = !strncmp(p, "null", 4) ? (double)NAN : strtod(p, NULL);
        p = ppd_io_json_find(p, "hist"); if (!p) goto bad;
        if (cli__json_nums(p, tmp, 1024) != J->B) goto bad;
        for (k = 0; k < J->B; k++) J->hist[j * J->B + k] = (int)tmp[k];
    }
    p = ppd_io_json_find(J->doc, "hist_expect");
    if (cli__json_nums(p, J->expect, J->B) != J->B) goto bad;
    p = ppd_io_json_find(J->doc, "hist_band99");
    if (cli__json_nums(p, J->band, 2) != 2) goto bad;
    p = ppd_io_json_find(J->doc, "levels");
    J->n_levels = cli__json_nums(p, tmp, 1024);
    if (J->n_levels < 1 || J->n_levels > 1024) goto bad;
    J->levels = (double *)malloc(sizeof(double) * (size_t)J->n_levels);
    J->cov = (double *)malloc(sizeof(double) * (size_t)J->n_levels * (size_t)J->D);
    J->hpd = (double *)malloc(sizeof(double) * (size_t)J->n_levels);
    if (!J->levels || !J->cov || !J->hpd) return CLI_IO;
    memcpy(J->levels, tmp, sizeof(double) * (size_t)J->n_levels);
    p = ppd_io_json_find(J->doc, "params");
    for (j = 0; j < J->D; j++) {
        p = ppd_io_json_find(p, "coverage");
        if (cli__json_nums(p, J->cov + (size_t)j * (size_t)J->n_levels, J->n_levels) != J->n_levels) goto bad;
        p++;
    }
    p = ppd_io_json_find(J->doc, "coverage_hpd");
    if (cli__json_nums(p, J->hpd, J->n_levels) != J->n_levels) goto bad;
    p = ppd_io_json_find(J->doc, "tarp");
    p = ppd_io_json_find(p, "alpha");
    J->n_tarp = cli__json_nums(p, tmp, 1024);
    if (J->n_tarp < 2 || J->n_tarp > 1024) goto bad;
    J->alpha = (double *)malloc(sizeof(double) * (size_t)J->n_tarp);
    J->ecp = (double *)malloc(sizeof(double) * (size_t)J->n_tarp);
    if (!J->alpha || !J->ecp) return CLI_IO;
    memcpy(J->alpha, tmp, sizeof(double) * (size_t)J->n_tarp);
    p = ppd_io_json_find(p, "ecp");
    if (cli__json_nums(p, J->ecp, J->n_tarp) != J->n_tarp) goto bad;
    return CLI_OK;
bad:
    fprintf(stderr, "ppdsbi plot: %s: malformed or unexpected sbc JSON\n", path);
    return CLI_BAD_INPUT;
}

/* The data-averaged posterior of each parameter: dap_ks_p, dap_edges (B+1),
   prior_hist and dap_hist (B). Separate from cli__sbcj_load so that files
   written before these keys existed still plot the other figures. */
static int cli__sbcj_load_dap(const char *path, cli__sbcj *J) {
    const char *p = ppd_io_json_find(J->doc, "params");
    double tmp[1025];
    int j, k, B = 0;
    for (j = 0; j < J->D; j++) {
        p = ppd_io_json_find(p, "dap_ks_p");
        J->dap_ks_p[j] = !p || !strncmp(p, "null", 4) ? (double)NAN : strtod(p, NULL);
        p = ppd_io_json_find(p, "dap_edges");
        if (!p) {
            fprintf(stderr, "ppdsbi plot: %s has no data-averaged posterior histograms (\"dap_edges\"): "
                            "it was written by an older ppdsbi sbc; run ppdsbi sbc again\n", path);
            return CLI_BAD_INPUT;
        }
        k = cli__json_nums(p, tmp, 1025);
        if (k < 2 || k > 1025 || (j > 0 && k != B + 1)) goto bad;
        if (j == 0) {
            B = J->dap_B = k - 1;
            J->dap_edges = (double *)malloc(sizeof(double) * (size_t)J->D * (size_t)(B + 1));
            J->prior_hist = (int *)malloc(sizeof(int) * (size_t)J->D * (size_t)B);
            J->dap_hist = (int *)malloc(sizeof(int) * (size_t)J->D * (size_t)B);
            if (!J->dap_edges || !J->prior_hist || !J->dap_hist) return CLI_IO;
        }
        memcpy(J->dap_edges + (size_t)j * (size_t)(B + 1), tmp, sizeof(double) * (size_t)(B + 1));
        p = ppd_io_json_find(p, "prior_hist");
        if (cli__json_nums(p, tmp, 1025) != B) goto bad;
        for (k = 0; k < B; k++) J->prior_hist[j * B + k] = (int)tmp[k];
        p = ppd_io_json_find(p, "dap_hist");
        if (cli__json_nums(p, tmp, 1025) != B) goto bad;
        for (k = 0; k < B; k++) J->dap_hist[j * B + k] = (int)tmp[k];
    }
    return CLI_OK;
bad:
    fprintf(stderr, "ppdsbi plot: %s: malformed data-averaged posterior histograms\n", path);
    return CLI_BAD_INPUT;
}

/* ---- loss CSV --------------------------------------------------------------- */
static int cli__plot_csv(const char *path, double **train, double **val, int *n) {
    FILE *f = fopen(path, "r");
    char line[512];
    int cap = 256;
    if (!f) { fprintf(stderr, "ppdsbi plot: cannot open %s\n", path); return CLI_IO; }
    *n = 0;
    *train = (double *)malloc(sizeof(double) * (size_t)cap);
    *val = (double *)malloc(sizeof(double) * (size_t)cap);
    if (!*train || !*val) { fclose(f); return CLI_IO; }
    while (fgets(line, sizeof line, f)) {
        double ep, tr, va = NAN;
        int got = sscanf(line, "%lf,%lf,%lf", &ep, &tr, &va);
        if (got < 2) continue;   /* header or blank */
        if (*n == cap) {
            double *a, *b;
            cap *= 2;
            a = (double *)realloc(*train, sizeof(double) * (size_t)cap);
            if (a) *train = a;
            b = (double *)realloc(*val, sizeof(double) * (size_t)cap);
            if (b) *val = b;
            if (!a || !b) { fclose(f); return CLI_IO; }
        }
        (*train)[*n] = tr; (*val)[*n] = got == 3 ? va : (double)NAN;
        (*n)++;
    }
    fclose(f);
    if (*n == 0) { fprintf(stderr, "ppdsbi plot: %s has no rows \"epoch,train,val\"\n", path); return CLI_BAD_INPUT; }
    return CLI_OK;
}

#define CLI__PLOT_SUMMARY "FIG = corner | prior-encoded | posterior | spectra | sbc | dap | coverage | curves"
static void cli__plot_usage(const cli_opt *opts) { cli_usage("plot FIG", CLI__PLOT_SUMMARY, opts); }

/* Long: a command's main reads as a script (options, checks, then the
   steps in order, each a library or helper call); the option table alone
   is a third of it. */
int cli_plot(int argc, char **argv) {
    const char *fig, *out = NULL, *samples = NULL, *samples2 = NULL, *truth = NULL, *names_s = NULL, *title = NULL;
    const char *theta = NULL, *enc = NULL, *xs = NULL, *xmap = NULL, *vpath = NULL, *sbc = NULL, *log1 = NULL, *log2 = NULL;
    const char *label = NULL, *label2 = NULL;
    int truth_row = -1, cases = 4, rc;
    double vmin = -300, vmax = 300;
    char nbuf[1024];
    const char *names[CLI__PLOT_MAXD];
    ppd_err e;
    const cli_opt opts[] = {
        { "--out", CLI_STR, &out, "output SVG (required)" },
        { "--samples", CLI_STR, &samples, "corner/posterior: samples (n, D) .npy" },
        { "--samples2", CLI_STR, &samples2, "corner: second sample set (n, D) .npy" },
        { "--label", CLI_STR, &label, "corner: legend of the first set" },
        { "--label2", CLI_STR, &label2, "corner: legend of the second set" },
        { "--truth", CLI_STR, &truth, "true parameters (D) or (M, D) .npy" },
        { "--truth-row", CLI_INT, &truth_row, "row of an (M, D) --truth array (default 0)" },
        { "--theta", CLI_STR, &theta, "prior-encoded: training theta (n, D) .npy" },
        { "--enc", CLI_STR, &enc, "prior-encoded: encoder outputs on the test split (n, D) .npy" },
        { "--x", CLI_STR, &xs, "spectra: simulated spectra (n, L) .npy" },
        { "--xmap", CLI_STR, &xmap, "spectra: MAP forward-modelled spectra (n, L) .npy" },
        { "--v", CLI_STR, &vpath, "spectra: velocity grid (L) .npy [km/s]" },
        { "--vmin", CLI_DBL, &vmin, "spectra: grid start if no --v (default -300)" },
        { "--vmax", CLI_DBL, &vmax, "spectra: grid end if no --v (default 300)" },
        { "--cases", CLI_INT, &cases, "spectra: number of cases (default 4)" },
        { "--sbc", CLI_STR, &sbc, "sbc/dap/coverage: JSON from ppdsbi sbc" },
        { "--log", CLI_STR, &log1, "curves: encoder loss CSV (epoch,train,val)" },
        { "--log2", CLI_STR, &log2, "curves: flow loss CSV (epoch,train,val)" },
        { "--names", CLI_STR, &names_s, "comma-separated parameter labels (with units)" },
        { "--title", CLI_STR, &title, "figure title" },
        { NULL, CLI_STR, NULL, NULL }
    };
    if (argc < 1 || argv[0][0] == '-') {
        if (argc >= 1 && (!strcmp(argv[0], "--help") || !strcmp(argv[0], "-h"))) return cli_args("plot FIG", CLI__PLOT_SUMMARY, argc, argv, opts);
        fprintf(stderr, "ppdsbi plot: name the figure first\n");
        cli__plot_usage(opts);
        return CLI_USAGE;
    }
    fig = argv[0];
    if ((rc = cli_args("plot FIG", CLI__PLOT_SUMMARY, argc - 1, argv + 1, opts)) != CLI_CONTINUE) return rc;
    rc = CLI_OK;
    if (!out) { fprintf(stderr, "ppdsbi plot: --out is required\n"); return CLI_USAGE; }
    memset(names, 0, sizeof names);
    cli_split_list(names_s, nbuf, sizeof nbuf, names, CLI__PLOT_MAXD);

    if (!strcmp(fig, "corner") || !strcmp(fig, "posterior") || !strcmp(fig, "prior-encoded")) {
        int is_fig1 = !strcmp(fig, "prior-encoded");
        const char *pa = is_fig1 ? theta : samples, *pb = is_fig1 ? enc : samples2;
        double *a = NULL, *b = NULL, *tr = NULL;
        size_t na = 0, nb = 0, nt = 0;
        int da = 0, db = 0, dt = 0;
        ppd_plot_corner_desc cd;
        ppd_plot_corner_set sets[2];
        if (!pa || (is_fig1 && !pb)) {
            fprintf(stderr, "ppdsbi plot %s: need %s\n", fig, is_fig1 ? "--theta and --enc" : "--samples");
            return CLI_USAGE;
        }
        if ((rc = cli__plot_load(pa, &a, &na, &da)) != CLI_OK) return rc;
        if (pb && (rc = cli__plot_load(pb, &b, &nb, &db)) != CLI_OK) { free(a); return rc; }
        if (pb && db != da) { fprintf(stderr, "ppdsbi plot: the two sets have D=%d and D=%d\n", da, db); rc = CLI_BAD_INPUT; goto corner_done; }
        if (da > CLI__PLOT_MAXD) { fprintf(stderr, "ppdsbi plot: D=%d > %d\n", da, CLI__PLOT_MAXD); rc = CLI_BAD_INPUT; goto corner_done; }
        if (truth) {
            if ((rc = cli__plot_load(truth, &tr, &nt, &dt)) != CLI_OK) goto corner_done;
            if (dt != da || (truth_row >= 0 && (size_t)truth_row >= nt)) {
                fprintf(stderr, "ppdsbi plot: --truth has %lu rows of %d, want rows of D=%d (row %d)\n",
                        (unsigned long)nt, dt, da, truth_row);
                rc = CLI_BAD_INPUT; goto corner_done;
            }
        }
        memset(&cd, 0, sizeof cd); memset(sets, 0, sizeof sets);
        sets[0].x = a; sets[0].n = na;
        sets[0].label = label ? label : (is_fig1 ? "prior (training \xce\xb8)" : (pb ? "set 1" : "posterior"));
        if (pb) {
            sets[1].x = b; sets[1].n = nb; sets[1].color = "#d62728";
            sets[1].label = label2 ? label2 : (is_fig1 ? "encoder output (test)" : "set 2");
        }
        cd.D = da; cd.sets = sets; cd.n_sets = pb ? 2 : 1;
        cd.labels = names[0] ? names : (da == 9 ? cli__plot_paper_names : NULL);
        cd.truth = tr ? tr + (size_t)(truth_row > 0 ? truth_row : 0) * (size_t)da : NULL;
        cd.title = title ? title : (is_fig1 ? "Fig. 1: prior vs encoder outputs" :
                                    (!strcmp(fig, "posterior") ? "Fig. 2: posterior of one test spectrum" : NULL));
        cd.no_quantiles = is_fig1;
        if (!strcmp(fig, "posterior")) { sets[0].color = "#333333"; cd.truth_color = "#1f77b4"; }  /* as the paper */
        cd.panel = da > 6 ? 95 : 120;
        if (ppd_plot_corner_save(out, &cd, &e) != PPD_OK) { fprintf(stderr, "ppdsbi plot: %s\n", e.msg); rc = cli_exit_for(e.status); }
        else printf("wrote %s\n", out);
    corner_done:
        free(a); free(b); free(tr);
        return rc;
    }
    if (!strcmp(fig, "spectra")) {
        double *s = NULL, *m = NULL, *v = NULL;
        size_t ns = 0, nm = 0, nv = 0;
        int ls = 0, lm = 0, lv = 0, l;
        if (!xs || !xmap) { fprintf(stderr, "ppdsbi plot spectra: need --x and --xmap\n"); return CLI_USAGE; }
        if ((rc = cli__plot_load(xs, &s, &ns, &ls)) != CLI_OK) return rc;
        if ((rc = cli__plot_load(xmap, &m, &nm, &lm)) != CLI_OK) { free(s); return rc; }
        if (ls != lm || nm < 1 || ns < 1) { fprintf(stderr, "ppdsbi plot spectra: --x has L=%d, --xmap L=%d\n", ls, lm); rc = CLI_BAD_INPUT; goto spec_done; }
        if (vpath) {
            if ((rc = cli__plot_load(vpath, &v, &nv, &lv)) != CLI_OK) goto spec_done;
            if ((size_t)lv * nv != (size_t)ls) { fprintf(stderr, "ppdsbi plot spectra: --v has %lu values, want %d\n", (unsigned long)(lv * nv), ls); rc = CLI_BAD_INPUT; goto spec_done; }
        } else {
            v = (double *)malloc(sizeof(double) * (size_t)ls);
            if (!v) { rc = CLI_IO; goto spec_done; }
            for (l = 0; l < ls; l++) v[l] = vmin + (vmax - vmin) * (l + 0.5) / ls;
        }
        if (cases < 1) cases = 1;
        if ((size_t)cases > ns) cases = (int)ns;
        if ((size_t)cases > nm) cases = (int)nm;
        if (ppd_plot_fig_spectra(out, cases, ls, v, s, m, NULL, "v [km/s]", &e) != PPD_OK) {
            fprintf(stderr, "ppdsbi plot: %s\n", e.msg); rc = cli_exit_for(e.status);
        } else printf("wrote %s\n", out);
    spec_done:
        free(s); free(m); free(v);
        return rc;
    }
    if (!strcmp(fig, "sbc") || !strcmp(fig, "dap") || !strcmp(fig, "coverage")) {
        cli__sbcj J;
        if (!sbc) { fprintf(stderr, "ppdsbi plot %s: need --sbc sbc.json\n", fig); return CLI_USAGE; }
        rc = cli__sbcj_load(sbc, &J);
        if (rc == CLI_OK) {
            const char *const *nm = names[0] ? names : J.names;
            ppd_status st;
            if (!strcmp(fig, "sbc")) {
                double pmin[CLI__PLOT_MAXD];
                int j;
                for (j = 0; j < J.D; j++) pmin[j] = J.chi2_p[j] < J.ks_p[j] ? J.chi2_p[j] : J.ks_p[j];
                st = ppd_plot_fig_sbc(out, J.D, nm, J.B, J.hist, J.expect, J.band[0], J.band[1], pmin, J.M, &e);
            } else if (!strcmp(fig, "dap")) {
                if ((rc = cli__sbcj_load_dap(sbc, &J)) != CLI_OK) { cli__sbcj_free(&J); return rc; }
                st = ppd_plot_fig_dap(out, J.D, nm, J.dap_B, J.dap_edges, J.prior_hist, J.dap_hist, J.dap_ks_p, J.M, &e);
            } else {
                st = ppd_plot_fig_coverage(out, J.D, nm, J.levels, J.n_levels, J.cov, J.hpd, J.alpha, J.ecp, J.n_tarp, &e);
            }
            if (st != PPD_OK) { fprintf(stderr, "ppdsbi plot: %s\n", e.msg); rc = cli_exit_for(st); }
            else printf("wrote %s\n", out);
        }
        cli__sbcj_free(&J);
        return rc;
    }
    if (!strcmp(fig, "curves")) {
        double *tr[2] = { NULL, NULL }, *va[2] = { NULL, NULL };
        int n[2] = { 0, 0 }, np = 0, i;
        ppd_plot_curve cur[4];
        ppd_plot_curve_panel pan[2];
        if (!log1) { fprintf(stderr, "ppdsbi plot curves: need --log (and optionally --log2)\n"); return CLI_USAGE; }
        memset(cur, 0, sizeof cur); memset(pan, 0, sizeof pan);
        for (i = 0; i < 2; i++) {
            const char *pth = i == 0 ? log1 : log2;
            if (!pth) continue;
            if ((rc = cli__plot_csv(pth, &tr[i], &va[i], &n[i])) != CLI_OK) goto curves_done;
            cur[2 * np].y = tr[i]; cur[2 * np].n = n[i]; cur[2 * np].label = "train";
            cur[2 * np + 1].y = va[i]; cur[2 * np + 1].n = n[i]; cur[2 * np + 1].label = "validation";
            pan[np].curves = cur + 2 * np; pan[np].n_curves = 2;
            pan[np].title = i == 0 ? "encoder" : "flow";
            pan[np].ylabel = i == 0 ? "MSE (standardised \xce\xb8)" : "-log q(\xce\xb8|s)";
            pan[np].ylog = i == 0;
            np++;
        }
        if (ppd_plot_fig_curves(out, pan, np, &e) != PPD_OK) { fprintf(stderr, "ppdsbi plot: %s\n", e.msg); rc = cli_exit_for(e.status); }
        else printf("wrote %s\n", out);
    curves_done:
        for (i = 0; i < 2; i++) { free(tr[i]); free(va[i]); }
        return rc;
    }
    fprintf(stderr, "ppdsbi plot: unknown figure '%s'\n", fig);
    cli__plot_usage(opts);
    return CLI_USAGE;
}

/* Short SBC summary from an sbc.json (used by `ppdsbi demo`). */
int cli_sbc_summary(const char *json_path);
int cli_sbc_summary(const char *json_path) {
    cli__sbcj J;
    const char *p;
    int j, rc = cli__sbcj_load(json_path, &J);
    double h68 = NAN, h95 = NAN, atc = NAN, tp = NAN;
    if (rc != CLI_OK) { cli__sbcj_free(&J); return rc; }
    printf("SBC on %d held-out test spectra (%d posterior samples each): per-parameter p-values and coverage\n", J.M, J.N);
    printf("  %-10s %9s %9s %7s %7s\n", "parameter", "chi2_p", "KS_p", "cov68", "cov95");
    p = ppd_io_json_find(J.doc, "params");
    for (j = 0; j < J.D; j++) {
        double c68 = NAN, c95 = NAN;
        p = ppd_io_json_find(p, "coverage_68");
        if (p && strncmp(p, "null", 4)) c68 = strtod(p, NULL);
        p = ppd_io_json_find(p, "coverage_95");
        if (p && strncmp(p, "null", 4)) c95 = strtod(p, NULL);
        printf("  %-10s %9.3g %9.3g %7.3f %7.3f%s\n", J.names[j], J.chi2_p[j], J.ks_p[j], c68, c95,
               (J.chi2_p[j] < 0.01 || J.ks_p[j] < 0.01) ? "  <- miscalibrated at 1%" : "");
    }
    for (j = 0; j < J.n_levels; j++) {
        if (fabs(J.levels[j] - 0.68) < 1e-9) h68 = J.hpd[j];
        if (fabs(J.levels[j] - 0.95) < 1e-9) h95 = J.hpd[j];
    }
    p = ppd_io_json_find(J.doc, "tarp");
    if (p) { const char *q = ppd_io_json_find(p, "atc"); if (q) atc = strtod(q, NULL); q = ppd_io_json_find(p, "ks_p"); if (q) tp = strtod(q, NULL); }
    printf("  joint HPD coverage 68%% -> %.3f, 95%% -> %.3f; TARP ATC %+.4f, KS p %.3g\n", h68, h95, atc, tp);
    cli__sbcj_free(&J);
    return CLI_OK;
}

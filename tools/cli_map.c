#include "cli.h"
#include <math.h>
/* ppdsbi map --model MODEL --x SPEC.npy: the MAP (best of n posterior
   samples by log q, then --refine gradient-ascent steps on log q). When the
   model was trained on `ppdsbi simulate` data (meta.json stored in the
   model), the MAP is also forward-modelled with the built-in simulator and
   written beside the input as SPEC_map.npy (or --out). */

static double cli__meta_num(const char *js, const char *key, double def) {
    char pat[64];
    const char *p;
    char *end;
    double v;
    snprintf(pat, sizeof pat, "\"%s\"", key);
    p = strstr(js, pat);
    if (!p) return def;
    p += strlen(pat);
    while (*p == ' ' || *p == ':') p++;
    v = strtod(p, &end);
    return end == p ? def : v;
}

/* Rebuild the simulator configuration the dataset was made with. */
static int cli__meta_model(const char *meta, int l, ppd_model *pm, ppd_err *e) {
    ppd_model_desc md;
    const char *nrm;
    memset(&md, 0, sizeof md);
    md.line.n_bins = l;
    md.line.v_max = cli__meta_num(meta, "v_max_kms", 0.0);
    md.line.sigma_inst = cli__meta_num(meta, "sigma_inst_kms", 0.0);
    if (strstr(meta, "\"sigma_inst_kms\": 0,") || strstr(meta, "\"sigma_inst_kms\": 0\n")) md.line.no_instrument = 1;
    md.line.n_rays = (int)cli__meta_num(meta, "n_rays", 0.0);
    md.line.n_r = (int)cli__meta_num(meta, "n_r", 0.0);
    md.line.R_out_au = cli__meta_num(meta, "R_out_au", 0.0);
    md.line.T_eff_star = cli__meta_num(meta, "T_eff_star", 0.0);
    md.n_ref = cli__meta_num(meta, "n_ref", 0.0);
    md.T_max = cli__meta_num(meta, "T_max", 0.0);
    md.T_slope = cli__meta_num(meta, "T_slope", 0.0);
    md.q = cli__meta_num(meta, "q", 0.0);
    md.z0 = cli__meta_num(meta, "z0", 0.0);
    md.M_star = cli__meta_num(meta, "M_star", 0.0);
    md.mu = cli__meta_num(meta, "mu", 0.0);
    nrm = strstr(meta, "\"norm\"");
    if (nrm && strstr(nrm, "\"luminosity\"") && strstr(nrm, "\"luminosity\"") < nrm + 30) md.norm = PPD_NORM_LUMINOSITY;
    else if (nrm && strstr(nrm, "\"area\"") && strstr(nrm, "\"area\"") < nrm + 30) md.norm = PPD_NORM_AREA;
    return ppd_model_init(pm, &md, e) == PPD_OK && ppd_model_nx(pm) == l ? 0 : -1;
}

int cli_map(int argc, char **argv) {
    const char *model = NULL, *xpath = NULL, *out = NULL;
    long seed = 0, n = 10000;
    int refine = 200, threads = 1, rc, j, M, L, k;
    char outp[4096];
    ppd_sbi_model m;
    ppd_array x;
    ppd_err e;
    ppd_rng r;
    float *maps = NULL, *spec = NULL;
    int sim_ok = 0;
    ppd_model pm;
    const cli_opt opts[] = {
        { "--model", CLI_STR, &model, "model file from ppdsbi train [required]" },
        { "--x", CLI_STR, &xpath, "SPEC.npy: one spectrum (L) or a batch (M x L) [required]" },
        { "-n", CLI_LONG, &n, "posterior samples ranked by log q (default 10000)" },
        { "--refine", CLI_INT, &refine, "gradient-ascent steps on log q after ranking (default 200; 0 = paper's ranking only)" },
        { "--seed", CLI_LONG, &seed, "seed (default 0)" },
        { "--out", CLI_STR, &out, "forward-modelled MAP spectrum (default SPEC_map.npy beside the input)" },
        { "--threads", CLI_INT, &threads, "threads (default 1)" },
        { NULL, CLI_STR, NULL, NULL }
    };
    if ((rc = cli_args("map", "maximum a posteriori parameters for a spectrum", argc, argv, opts)) != CLI_CONTINUE) return rc;
    rc = CLI_OK;
    if (!model || !xpath) {
        fprintf(stderr, "ppdsbi map: --model and --x are required\n");
        cli_usage("map", "maximum a posteriori parameters for a spectrum", opts);
        return CLI_USAGE;
    }
    if (n < 1 || n > 10000000L || refine < 0 || threads < 1 || threads > 256) { fprintf(stderr, "ppdsbi map: -n 1..1e7, --refine >= 0, --threads 1..256\n"); return CLI_USAGE; }
    if (ppd_sbi_load(&m, model, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi map: %s: %s\n", model, e.msg); return cli_exit_for(e.status); }
    if (ppd_npy_load(xpath, &x, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi map: %s: %s\n", xpath, e.msg); ppd_sbi_destroy(&m); return cli_exit_for(e.status); }
    if (x.ndim == 1) { M = 1; L = (int)x.shape[0]; }
    else if (x.ndim == 2) { M = (int)x.shape[0]; L = (int)x.shape[1]; }
    else { fprintf(stderr, "ppdsbi map: %s is %d-d; want (L) or (M, L)\n", xpath, x.ndim); rc = CLI_BAD_INPUT; goto done; }
    if (L != m.l) { fprintf(stderr, "ppdsbi map: %s has spectra of length %d, the model wants %d\n", xpath, L, m.l); rc = CLI_BAD_INPUT; goto done; }
    if ((rc = cli_check_spectra("map", xpath, &x, M, L)) != CLI_OK) goto done;
    maps = (float *)malloc(sizeof(float) * (size_t)M * m.d);
    spec = (float *)calloc((size_t)M * L, sizeof(float));
    if (!maps || !spec) { fprintf(stderr, "ppdsbi map: out of memory\n"); rc = CLI_IO; goto done; }
    if (m.meta && strstr(m.meta, "ppdsbi-dataset") && m.d == PPD_NPARAM) sim_ok = cli__meta_model(m.meta, L, &pm, &e) == 0;
    ppd_rng_seed(&r, (uint64_t)seed, 1);
    for (k = 0; k < M; k++) {
        float lpv;
        if (ppd_sbi_map(&m, x.data + (size_t)k * L, (int)n, refine, &r, maps + (size_t)k * m.d, &lpv, threads, &e) != PPD_OK) {
            fprintf(stderr, "ppdsbi map: spectrum %d: %s\n", k, e.msg); rc = cli_exit_for(e.status); goto done;
        }
        printf("spectrum %d: MAP (log q = %.4f, best of %ld samples%s)\n", k, lpv, n, refine ? ", refined" : "");
        for (j = 0; j < m.d; j++) printf("  %-12s %14.6g  %s\n", m.names[j], (double)maps[(size_t)k * m.d + j], m.units[j]);
        if (sim_ok) {
            double th[PPD_NPARAM];
            ppd_sim_work w;
            ppd_status st;
            for (j = 0; j < PPD_NPARAM; j++) th[j] = maps[(size_t)k * m.d + j];
            if (ppd_sim_work_init(&w, &pm, &e) != PPD_OK) { fprintf(stderr, "ppdsbi map: simulator: %s\n", e.msg); rc = cli_exit_for(e.status); goto done; }
            st = ppd_simulate(&pm, th, spec + (size_t)k * L, &w, NULL, &e);
            ppd_sim_work_free(&w);
            if (st != PPD_OK) fprintf(stderr, "ppdsbi map: spectrum %d: forward model of the MAP failed: %s (row left zero)\n", k, e.msg);
        }
    }
    if (sim_ok) {
        size_t shp[2];
        ppd_status st;
        if (out) snprintf(outp, sizeof outp, "%s", out);
        else {
            size_t len = strlen(xpath);
            if (len > 4 && !strcmp(xpath + len - 4, ".npy")) snprintf(outp, sizeof outp, "%.*s_map.npy", (int)(len - 4), xpath);
            else snprintf(outp, sizeof outp, "%s_map.npy", xpath);
        }
        if (x.ndim == 1) { shp[0] = (size_t)L; st = ppd_npy_save(outp, spec, 1, shp, &e); }
        else { shp[0] = (size_t)M; shp[1] = (size_t)L; st = ppd_npy_save(outp, spec, 2, shp, &e); }
        if (st != PPD_OK) { fprintf(stderr, "ppdsbi map: %s: %s\n", outp, e.msg); rc = cli_exit_for(st); goto done; }
        printf("wrote the forward-modelled MAP spectrum to %s\n", outp);
    } else if (out) {
        fprintf(stderr, "ppdsbi map: --out ignored: the model was not trained on `ppdsbi simulate` data (no built-in simulator for it)\n");
    }
done:
    free(maps); free(spec);
    ppd_array_free(&x, NULL);
    ppd_sbi_destroy(&m);
    return rc;
}

#include "cli.h"
#include <math.h>
/* ppdsbi map --model MODEL --x SPEC.npy: the MAP (best of n posterior
   samples by log q, then --refine gradient-ascent steps on log q). When the
   model was trained on `ppdsbi simulate` data (meta.json stored in the
   model), the MAP is also forward-modelled with the built-in simulator and
   the dataset's observation model (grid, LSF, nuisances; without noise) and
   written beside the input as SPEC_map.npy (or --out). */

/* The forward model the dataset was made with: the simulator with every
   constant of its meta.json "physics" object, and its observation model
   (grid, LSF, nuisances; noise-free here), or say why not. */
static int cli__meta_obs_model(const char *meta, int d, int l, ppd_obs_model *om) {
    if (cli_obs_model_from_meta("map", meta, om) != CLI_OK) return -1;
    if (om->n_pix != l || om->d_theta != d) {
        fprintf(stderr, "ppdsbi map: not forward-modelling the MAP: the dataset's model has %d pixels and %d parameters, "
                "the spectra %d and the posterior %d\n", om->n_pix, om->d_theta, l, d);
        ppd_obs_destroy(om);
        return -1;
    }
    return 0;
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
    ppd_obs_model om;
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
    if ((rc = cli_obs_check("map", m.meta, xpath)) != CLI_OK) goto done;   /* grid / LSF of an observed X */
    maps = (float *)malloc(sizeof(float) * (size_t)M * m.d);
    spec = (float *)calloc((size_t)M * L, sizeof(float));
    if (!maps || !spec) { fprintf(stderr, "ppdsbi map: out of memory\n"); rc = CLI_IO; goto done; }
    if (m.meta && strstr(m.meta, "ppdsbi-dataset")) sim_ok = cli__meta_obs_model(m.meta, m.d, L, &om) == 0;
    ppd_rng_seed(&r, (uint64_t)seed, 1);
    for (k = 0; k < M; k++) {
        float lpv;
        if (ppd_sbi_map(&m, x.data + (size_t)k * L, (int)n, refine, &r, maps + (size_t)k * m.d, &lpv, threads, &e) != PPD_OK) {
            fprintf(stderr, "ppdsbi map: spectrum %d: %s\n", k, e.msg); rc = cli_exit_for(e.status); goto done;
        }
        printf("spectrum %d: MAP (log q = %.4f, best of %ld samples%s)\n", k, (double)lpv, n, refine ? ", refined" : "");
        for (j = 0; j < m.d; j++) printf("  %-12s %14.6g  %s\n", m.names[j], (double)maps[(size_t)k * m.d + j], m.units[j]);
        if (sim_ok) {
            double th[PPD_NPARAM + PPD_OBS_MAX_NUIS];
            ppd_obs_work w;
            ppd_status st;
            for (j = 0; j < m.d; j++) th[j] = maps[(size_t)k * m.d + j];
            if (ppd_obs_work_create(&w, &om, &e) != PPD_OK) { fprintf(stderr, "ppdsbi map: simulator: %s\n", e.msg); rc = cli_exit_for(e.status); goto done; }
            st = ppd_obs_simulate(&om, th, spec + (size_t)k * L, NULL, NULL, &w, NULL, &e);   /* noise-free */
            ppd_obs_work_destroy(&w);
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
    if (sim_ok) ppd_obs_destroy(&om);
    free(maps); free(spec);
    ppd_array_free(&x, NULL);
    ppd_sbi_destroy(&m);
    return rc;
}

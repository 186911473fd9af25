#include "cli.h"
#include <math.h>
#include <unistd.h>
/* ppdsbi observe --in FILE --grid MODEL|META|DIR --out X.npy: an observed
   spectrum (text/CSV or .npy: wavelength [A], flux[, error]) -> X.npy on the
   model's velocity grid (continuum units, or shape-normalised when the model
   is) and X.json: what was done (frames, RV, continuum fit, S/N, masks,
   coverage, the per-pixel sigma and the in-painted-pixel mask). Also the
   check that posterior / map / ppc run on an X of the model's grid, LSF and
   normalisation (its X.json, or the meta.json of the dataset it was
   simulated in). */

/* ---- a number of our own writers' JSON (ppd_io_json_find) ---- */
static int cli__ojnum(const char *js, const char *key, double *v) {
    const char *p = ppd_io_json_find(js, key);
    char *e;
    if (!p) return 0;
    *v = strtod(p, &e);
    return e != p && isfinite(*v);
}

char *cli_obs_slurp(const char *path) {
    void *d = NULL;
    size_t n = 0;
    char *s;
    ppd_err e;
    if (ppd_io_read_file(path, &d, &n, NULL, &e) != PPD_OK) return NULL;
    s = (char *)realloc(d, n + 1);
    if (!s) { free(d); return NULL; }
    s[n] = 0;
    return s;
}

/* X.json next to X.npy: strip ".npy", add ".json" */
void cli_obs_json_path(const char *xpath, char *out, size_t cap) {
    if (ppd_obs_report_path(xpath, out, cap, NULL) != PPD_OK && cap) out[0] = '\0';
}

/* The grid description of a model file, a meta.json or a dataset directory:
   returns the library-allocated meta text (ppd_free) or NULL (message printed, *rc set). */
static char *cli__grid_meta(const char *cmd, const char *path, int *rc) {
    char *meta = NULL;
    ppd_err e;
    if (ppd_sbi_read_meta(path, &meta, &e) != PPD_OK) {
        fprintf(stderr, "ppdsbi %s: --grid %s: %s\n", cmd, path, e.msg);
        *rc = cli_exit_for(e.status);
        return NULL;
    }
    return meta;
}

/* The observation model a meta describes. */
static int cli__meta_obs(const char *cmd, const char *meta, ppd_obs_model *om, ppd_obs_desc *od, float **sp) {
    float *own = NULL;
    int rc;
    ppd_model_desc md;
    ppd_err e;
    if (!sp) sp = &own;
    if (ppd_obs_desc_from_meta(meta, &md, od, sp, &e) != PPD_OK || ppd_obs_create(om, &md, od, &e) != PPD_OK) {
        fprintf(stderr, "ppdsbi %s: the model's meta.json: %s\n", cmd, e.msg);
        rc = CLI_BAD_INPUT;
    } else rc = CLI_OK;
    free(own);   /* ppd_obs_create copied it */
    return rc;
}
int cli_obs_model_from_meta(const char *cmd, const char *meta, ppd_obs_model *om) {
    ppd_obs_desc od;
    return cli__meta_obs(cmd, meta, om, &od, NULL);
}

/* One line naming an observation model's grid, LSF and normalisation. */
static void cli__obs_describe(const ppd_obs_model *om, char *buf, size_t cap) {
    double slo = 0, shi = 0;
    char cf[64] = "";
    (void)ppd_obs_model_lsf(om, &slo, &shi, NULL);
    if (om->active && om->d.cont_fit) snprintf(cf, sizeof cf, ", continuum fitted where |v| >= %g km/s", om->d.cont_fit_v);
    snprintf(buf, cap, "grid [%g, %g] km/s step %g (%d pixels), LSF sigma %.4g..%.4g km/s, %s%s", om->v_lo,
             om->v_lo + om->n_pix * om->dv, om->dv, om->n_pix, slo, shi,
             om->active && om->d.shape ? "shape-normalised" : "continuum-normalised", cf);
}

/* Spectra simulated for another observation model (x.npy of a dataset
   directory with a meta.json) against the model's: the grid must be the
   same, the dataset's LSF range inside the model's (10%), the same
   normalisation (shape, cont_fit and its velocity). */
static int cli__obs_check_dataset_x(const char *cmd, const char *model_meta, const char *xpath) {
    char mp[4200], a[400], b[400];
    const char *sl = strrchr(xpath, '/');
    char *dm;
    ppd_obs_model om, ox;
    double slo, shi, xlo, xhi;
    int rc = CLI_OK, bad;
    if (sl) snprintf(mp, sizeof mp, "%.*s/meta.json", (int)(sl - xpath), xpath);
    else snprintf(mp, sizeof mp, "meta.json");
    if (!model_meta || !strstr(model_meta, "\"ppdsbi-dataset\"") || access(mp, R_OK) != 0) return CLI_OK;
    if (!(dm = cli_obs_slurp(mp))) return CLI_OK;
    if (!strstr(dm, "\"ppdsbi-dataset\"")) { free(dm); return CLI_OK; }   /* someone else's meta.json */
    if (cli_obs_model_from_meta(cmd, model_meta, &om) != CLI_OK) { free(dm); return CLI_BAD_INPUT; }
    if (cli_obs_model_from_meta(cmd, dm, &ox) != CLI_OK) {
        fprintf(stderr, "ppdsbi %s: (that is %s, beside %s)\n", cmd, mp, xpath);
        ppd_obs_destroy(&om); free(dm); return CLI_BAD_INPUT;
    }
    ppd_obs_model_lsf(&om, &slo, &shi, NULL);
    ppd_obs_model_lsf(&ox, &xlo, &xhi, NULL);
    bad = ox.n_pix != om.n_pix || fabs(ox.v_lo - om.v_lo) > 1e-6 * om.dv || fabs(ox.dv - om.dv) > 1e-9 * om.dv ||
          xlo < slo / 1.1 || xhi > shi * 1.1 || (ox.active && ox.d.shape) != (om.active && om.d.shape) ||
          (ox.active && ox.d.cont_fit) != (om.active && om.d.cont_fit) ||
          (om.active && om.d.cont_fit && ox.d.cont_fit_v != om.d.cont_fit_v);
    if (bad) {
        cli__obs_describe(&om, a, sizeof a);
        cli__obs_describe(&ox, b, sizeof b);
        fprintf(stderr, "ppdsbi %s: %s was simulated for %s (%s) but the model was trained for %s\n", cmd, xpath, b, mp, a);
        rc = CLI_BAD_INPUT;
    }
    ppd_obs_destroy(&om); ppd_obs_destroy(&ox);
    free(dm);
    return rc;
}

/* X.json's "continuum_windows_kms": [[lo, hi], ...] -> up to cap pairs; count or -1 */
static int cli__obs_windows(const char *xj, double *lo, double *hi, int cap) {
    const char *p = ppd_io_json_find(xj, "continuum_windows_kms");
    int n = 0;
    if (!p || *p != '[') return -1;
    for (p++;;) {
        char *q;
        while (*p == ' ' || *p == ',' || *p == '\n') p++;
        if (*p == ']') return n;
        if (*p != '[' || n >= cap) return -1;
        lo[n] = strtod(p + 1, &q);
        if (q == p + 1) return -1;
        p = q; while (*p == ' ' || *p == ',') p++;
        hi[n] = strtod(p, &q);
        if (q == p) return -1;
        p = q; while (*p == ' ') p++;
        if (*p++ != ']') return -1;
        n++;
    }
}

int cli_obs_check(const char *cmd, const char *model_meta, const char *xpath) {
    char jp[4200];
    char *xj;
    double xv, xdv, xn, xs, xsnr, xshape = 0, slo, shi;
    ppd_obs_model om;
    ppd_obs_desc od;
    int rc = CLI_OK;
    cli_obs_json_path(xpath, jp, sizeof jp);
    if (access(jp, R_OK) != 0) return cli__obs_check_dataset_x(cmd, model_meta, xpath);   /* simulated, or a plain spectrum */
    if (!(xj = cli_obs_slurp(jp))) return CLI_OK;
    if (!strstr(xj, "\"ppdsbi-observed\"")) { free(xj); return CLI_OK; }
    if (!model_meta) {
        fprintf(stderr, "ppdsbi %s: warning: %s comes from `ppdsbi observe` but the model stores no meta.json: grid and LSF unchecked\n", cmd, xpath);
        free(xj); return CLI_OK;
    }
    if (cli__meta_obs(cmd, model_meta, &om, &od, NULL) != CLI_OK) { free(xj); return CLI_BAD_INPUT; }
    if (!cli__ojnum(xj, "grid_v_lo_kms", &xv) || !cli__ojnum(xj, "grid_dv_kms", &xdv) || !cli__ojnum(xj, "n_pix", &xn)) {
        fprintf(stderr, "ppdsbi %s: %s: no grid (grid_v_lo_kms, grid_dv_kms, n_pix)\n", cmd, jp); rc = CLI_BAD_INPUT; goto done;
    }
    if ((int)xn != om.n_pix || fabs(xv - om.v_lo) > 1e-6 * fabs(om.dv) || fabs(xdv - om.dv) > 1e-9 * om.dv) {
        fprintf(stderr, "ppdsbi %s: %s was reduced onto the grid [%g, %g] km/s step %g (%d pixels) but the model was trained "
                "on [%g, %g] step %g (%d pixels): run ppdsbi observe --grid <this model>\n", cmd, xpath, xv, xv + xn * xdv, xdv,
                (int)xn, om.v_lo, om.v_lo + om.n_pix * om.dv, om.dv, om.n_pix);
        rc = CLI_BAD_INPUT; goto done;
    }
    cli__ojnum(xj, "shape", &xshape);
    if ((int)xshape != (om.active ? om.d.shape : 0)) {
        fprintf(stderr, "ppdsbi %s: %s is %s but the model was trained on %s spectra\n", cmd, xpath,
                xshape ? "shape-normalised" : "continuum-normalised", om.d.shape ? "shape-normalised" : "continuum-normalised");
        rc = CLI_BAD_INPUT; goto done;
    }
    if (om.active && om.d.cont_fit) {   /* observe must have fitted the continuum where the training spectra were */
        ppd_obs_reduce_desc rd;
        double wl[8], wh[8];
        int nw = cli__obs_windows(xj, wl, wh, 8);
        memset(&rd, 0, sizeof rd);
        (void)ppd_obs_model_cont_windows(&om, &rd);
        if (nw != 2 || fabs(wl[0] - rd.cont_lo[0]) > 1e-6 || fabs(wh[0] - rd.cont_hi[0]) > 1e-6 || fabs(wl[1] - rd.cont_lo[1]) > 1e-6 ||
            fabs(wh[1] - rd.cont_hi[1]) > 1e-6) {
            fprintf(stderr, "ppdsbi %s: %s's continuum was fitted in %s windows but the model's training spectra were normalised "
                    "in [%g, %g] and [%g, %g] km/s: run ppdsbi observe --grid <this model> without --continuum\n", cmd, xpath,
                    nw < 0 ? "unreadable" : (nw == 2 ? "other" : "a different number of"), rd.cont_lo[0], rd.cont_hi[0],
                    rd.cont_lo[1], rd.cont_hi[1]);
            rc = CLI_BAD_INPUT; goto done;
        }
    }
    ppd_obs_model_lsf(&om, &slo, &shi, NULL);
    if (cli__ojnum(xj, "instrument_lsf_sigma_kms", &xs) && xs > 0) {
        if (xs < slo / 1.1 || xs > shi * 1.1) {
            fprintf(stderr, "ppdsbi %s: %s was taken with an LSF of sigma %.3g km/s (R %.0f) but the model was trained for "
                    "sigma %.3g..%.3g km/s: simulate with --lsf-R / --lsf-sigma covering it\n", cmd, xpath, xs,
                    PPD_LINE_CLIGHT_KMS / (2.3548200450309493 * xs), slo, shi);
            rc = CLI_BAD_INPUT; goto done;
        }
    } else fprintf(stderr, "ppdsbi %s: warning: %s does not say its instrument's resolution (observe --R / --lsf-sigma); "
                   "the model assumes LSF sigma %.3g..%.3g km/s\n", cmd, xpath, slo, shi);
    if (cli__ojnum(xj, "snr_pix", &xsnr)) {
        if (!om.active || (om.d.snr_hi == 0 && !om.d.sigma_pix))
            fprintf(stderr, "ppdsbi %s: warning: the model was trained on noise-free spectra; %s has S/N %.0f per pixel\n", cmd, xpath, xsnr);
        else if (!om.d.sigma_pix && (xsnr < om.d.snr_lo / 1.2 || xsnr > om.d.snr_hi * 1.2))
            fprintf(stderr, "ppdsbi %s: warning: %s has S/N %.0f per pixel, outside the training range %g..%g\n", cmd, xpath, xsnr,
                    om.d.snr_lo, om.d.snr_hi);
    }
done:
    ppd_obs_destroy(&om);
    free(xj);
    return rc;
}

/* train: a dataset whose meta.json has an "observation" block must be what
   that block describes: x.npy's length its pixel count, theta's width 9 +
   its nuisances (named in order), "velocity_kms" its pixel centres, and the
   model's own instrument kernel (top-level sigma_inst_kms) the block's LSF. */
int cli_obs_check_dataset(const char *cmd, const char *meta, const char *metapath, int D, int L, const char *const *names) {
    ppd_obs_model om;
    ppd_obs_desc od;
    ppd_model_desc md;
    ppd_err e;
    const char *p, *ob;
    double si = 0.0, slo, shi;
    int rc = CLI_OK, k;
    if (!meta || !(ob = ppd_io_json_find(meta, "observation")) || *ob != '{') return CLI_OK;
    if (ppd_obs_desc_from_meta(meta, &md, &od, NULL, &e) != PPD_OK || ppd_obs_create(&om, &md, &od, &e) != PPD_OK) {
        fprintf(stderr, "ppdsbi %s: %s: \"observation\": %s\n", cmd, metapath, e.msg); return CLI_BAD_INPUT;
    }
    if (om.n_pix != L) {
        fprintf(stderr, "ppdsbi %s: x.npy has spectra of %d pixels but %s's observation grid [%g, %g] km/s step %g has %d pixels\n",
                cmd, L, metapath, om.v_lo, om.v_lo + om.n_pix * om.dv, om.dv, om.n_pix);
        rc = CLI_BAD_INPUT; goto done;
    }
    if (om.d_theta != D) {
        fprintf(stderr, "ppdsbi %s: theta.npy has %d parameters but %s's observation model has %d (9 physical + %d nuisances)\n",
                cmd, D, metapath, om.d_theta, om.n_nuis);
        rc = CLI_BAD_INPUT; goto done;
    }
    for (k = 0; names && k < om.n_nuis; k++)
        if (strcmp(names[PPD_NPARAM + k], om.nuis_info[k].name)) {
            fprintf(stderr, "ppdsbi %s: %s: parameter %d is named \"%s\" but the observation block's nuisance %d is \"%s\"\n", cmd,
                    metapath, PPD_NPARAM + k, names[PPD_NPARAM + k], k, om.nuis_info[k].name);
            rc = CLI_BAD_INPUT; goto done;
        }
    if ((p = ppd_io_json_find(meta, "velocity_kms")) && *p == '[') {
        for (k = 0, p++; k < L; k++) {
            char *q;
            double v = strtod(p, &q), want = ppd_obs_vpix(&om, k);
            if (q == p) break;
            if (fabs(v - want) > 1e-3 * om.dv) {
                fprintf(stderr, "ppdsbi %s: %s: velocity_kms[%d] = %g km/s but the observation grid's pixel %d is centred at %g km/s "
                        "(grid [%g, %g] step %g)\n", cmd, metapath, k, v, k, want, om.v_lo, om.v_lo + om.n_pix * om.dv, om.dv);
                rc = CLI_BAD_INPUT; goto done;
            }
            p = q; while (*p == ',' || *p == ' ' || *p == '\n') p++;
        }
    }
    ppd_obs_model_lsf(&om, &slo, &shi, NULL);
    if (cli__ojnum(meta, "sigma_inst_kms", &si) &&
        (om.model.d.line.no_instrument ? si != 0 : fabs(si - slo) > 1e-9 * (slo > 0 ? slo : 1.0))) {
        fprintf(stderr, "ppdsbi %s: %s: the model's instrument kernel sigma_inst_kms = %g but the observation block's LSF is "
                "sigma %g..%g km/s%s\n", cmd, metapath, si, slo, shi,
                om.model.d.line.no_instrument ? " (applied instead of the model's kernel, which must then be 0)" : "");
        rc = CLI_BAD_INPUT; goto done;
    }
done:
    ppd_obs_destroy(&om);
    return rc;
}

/* "a:b,c:d" -> pairs; returns count or -1 */
static int cli__pairs(const char *s, double *lo, double *hi, int max) {
    int n = 0;
    const char *p = s;
    while (p && *p) {
        char *e;
        if (n >= max) return -1;
        lo[n] = strtod(p, &e);
        if (e == p || *e != ':' || !isfinite(lo[n])) return -1;
        p = e + 1;
        hi[n] = strtod(p, &e);
        if (e == p || !isfinite(hi[n]) || !(hi[n] > lo[n])) return -1;
        n++;
        p = e;
        if (*p == ',') p++;
        else if (*p) return -1;
    }
    return n;
}

int cli_observe(int argc, char **argv) {
    const char *in = NULL, *grid = NULL, *out = NULL, *mask_s = NULL, *cont_s = NULL, *line_s = NULL;
    double rv = 0.0, R = 0.0, lsf_sigma = 0.0, maxup = 0.0;
    long seed = 0;
    int vacuum = 0, err_col = 0, rc = CLI_OK;
    char jpath[4200], *meta = NULL, *js = NULL;
    ppd_obs_model om;
    ppd_obs_desc od;
    ppd_obs_spectrum sp;
    ppd_obs_observe_desc obd;
    ppd_obs_reduce_desc *rdp = &obd.reduce;
    ppd_obs_reduce_info inf;
    float *x = NULL, *sg = NULL;
    unsigned char *mk = NULL;
    ppd_err e;
    ppd_status st;
    size_t jl = 0;
    const cli_opt opts[] = {
        { "--in", CLI_STR, &in, "observed spectrum: text/CSV (wavelength A, flux[, error]; # comments) or .npy (N x 2|3) [required]" },
        { "--grid", CLI_STR, &grid, "the model's grid: MODEL file, its meta.json, or a dataset DIR [required]" },
        { "--out", CLI_STR, &out, "X.npy to write (and X.json next to it) [required]" },
        { "--rv", CLI_DBL, &rv, "km/s: the star's velocity in the file's frame, subtracted (e.g. RV_star - BARYCORR, topocentric) [0]" },
        { "--vacuum", CLI_FLAG, &vacuum, "wavelengths are in vacuum [air]" },
        { "--err-col", CLI_INT, &err_col, "1-based column of the flux errors (>= 3) [none: S/N from the continuum scatter]" },
        { "--mask", CLI_STR, &mask_s, "V1:V2[,V3:V4...] star-frame km/s to mask (in-painted, left out of ppc's chi^2)" },
        { "--continuum", CLI_STR, &cont_s, "V1:V2,... continuum windows km/s [-400:-150,150:400]" },
        { "--line", CLI_STR, &line_s, "V1:V2 window that must be inside the file [-100:100]" },
        { "--R", CLI_DBL, &R, "instrument resolving power (recorded; posterior checks it against the model's LSF)" },
        { "--lsf-sigma", CLI_DBL, &lsf_sigma, "or the instrument's Gaussian LSF sigma in km/s" },
        { "--max-upsample", CLI_DBL, &maxup, "largest file pixel / model pixel in the line window [1.1]" },
        { "--seed", CLI_LONG, &seed, "seed of the in-painting noise [0]" },
        { NULL, CLI_STR, NULL, NULL } };
    const char *summary = "reduce an observed spectrum onto a model's velocity grid (X.npy + X.json)";
    memset(&om, 0, sizeof om);
    memset(&sp, 0, sizeof sp);
    if ((rc = cli_args("observe", summary, argc, argv, opts)) != CLI_CONTINUE) return rc;
    rc = CLI_OK;
    if (!in || !grid || !out) { fprintf(stderr, "ppdsbi observe: --in, --grid and --out are required\n"); cli_usage("observe", summary, opts); return CLI_USAGE; }
    if (strlen(out) < 5 || strcmp(out + strlen(out) - 4, ".npy")) { fprintf(stderr, "ppdsbi observe: --out '%s' must end in .npy\n", out); return CLI_USAGE; }
    if (err_col != 0 && (err_col < 3 || err_col > 64)) { fprintf(stderr, "ppdsbi observe: --err-col %d: want 3..64 (columns 1, 2 are wavelength, flux)\n", err_col); return CLI_USAGE; }
    if (R < 0 || lsf_sigma < 0 || (R > 0 && lsf_sigma > 0) || (R > 0 && R < 100) || maxup < 0 || seed < 0) {
        fprintf(stderr, "ppdsbi observe: --R >= 100 or --lsf-sigma > 0 (one of them), --max-upsample >= 0, --seed >= 0\n"); return CLI_USAGE;
    }
    memset(&obd, 0, sizeof obd);
    rdp->vacuum = vacuum; rdp->rv = rv; rdp->seed = (uint64_t)seed; rdp->max_upsample = maxup;
    if (mask_s && (rdp->n_mask = cli__pairs(mask_s, rdp->mask_lo, rdp->mask_hi, PPD_OBS_MAX_MASK)) < 1) {
        fprintf(stderr, "ppdsbi observe: --mask '%s': want V1:V2[,V3:V4...] with V1 < V2 (at most %d)\n", mask_s, PPD_OBS_MAX_MASK); return CLI_USAGE;
    }
    if (cont_s && (rdp->n_cont = cli__pairs(cont_s, rdp->cont_lo, rdp->cont_hi, PPD_OBS_MAX_MASK)) < 1) {
        fprintf(stderr, "ppdsbi observe: --continuum '%s': want V1:V2[,V3:V4...] with V1 < V2\n", cont_s); return CLI_USAGE;
    }
    if (line_s && cli__pairs(line_s, &rdp->line_lo, &rdp->line_hi, 1) != 1) { fprintf(stderr, "ppdsbi observe: --line '%s': want V1:V2\n", line_s); return CLI_USAGE; }
    cli_obs_json_path(out, jpath, sizeof jpath);
    if ((st = ppd_io_check_writable(out, &e)) != PPD_OK || (st = ppd_io_check_writable(jpath, &e)) != PPD_OK) {
        fprintf(stderr, "ppdsbi observe: %s\n", e.msg); return cli_exit_for(st);
    }
    if (!(meta = cli__grid_meta("observe", grid, &rc))) return rc;
    if ((rc = cli__meta_obs("observe", meta, &om, &od, NULL)) != CLI_OK) goto done;
    obd.R = R; obd.lsf_sigma = lsf_sigma; obd.err_col = err_col; obd.input = in;
    if ((st = ppd_obs_read_file(in, err_col, &sp, &e)) != PPD_OK) { fprintf(stderr, "ppdsbi observe: %s\n", e.msg); rc = cli_exit_for(st); goto done; }
    x = (float *)malloc(sizeof(float) * (size_t)om.n_pix);
    sg = (float *)malloc(sizeof(float) * (size_t)om.n_pix);
    mk = (unsigned char *)malloc((size_t)om.n_pix);
    if (!x || !sg || !mk) { fprintf(stderr, "ppdsbi observe: out of memory\n"); rc = CLI_IO; goto done; }
    if ((st = ppd_obs_observe(&sp, &om, &obd, x, sg, mk, &inf, &js, &jl, &e)) != PPD_OK) {
        fprintf(stderr, "ppdsbi observe: %s: %s\n", in, e.msg); rc = cli_exit_for(st); goto done;
    }
    if ((st = ppd_obs_save(out, x, om.n_pix, js, jl, &e)) != PPD_OK) { fprintf(stderr, "ppdsbi observe: %s\n", e.msg); rc = cli_exit_for(st); goto done; }
    printf("observe %s: %d rows, star frame %.1f..%.1f km/s (rv %g, %s), file pixel %.3g km/s\n", in, inf.n_in, inf.file_v_lo,
           inf.file_v_hi, rv, vacuum ? "vacuum" : "air", inf.file_dv_line);
    printf("  continuum %.5g at v = 0, slope %.4g per 100 km/s, rms %.3g (%d pixels); S/N %.1f per file pixel, %.1f per model pixel (%s)\n",
           inf.cont_level, inf.cont_slope, inf.cont_rms, inf.n_cont_pix, inf.snr_file, inf.snr_pix,
           inf.used_errors ? "errors from the file" : "from the continuum scatter");
    printf("  NaN pixels %d, user-masked %d; model grid %g..%g step %g: %d pixels, %d in-painted (%d outside the file)%s\n", inf.n_nan,
           inf.n_user_masked, om.v_lo, om.v_lo + om.n_pix * om.dv, om.dv, om.n_pix, inf.n_out_masked, inf.n_out_uncovered,
           om.active && om.d.shape ? "; shape-normalised" : "");
    printf("wrote %s and %s\n", out, jpath);
done:
    ppd_free(NULL, meta); ppd_free(NULL, js); free(x); free(sg); free(mk);
    ppd_obs_spectrum_free(&sp);
    ppd_obs_destroy(&om);
    return rc;
}

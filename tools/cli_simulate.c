#include "cli.h"
/* ppdsbi simulate: draw theta from the prior and simulate [O I] 6300 spectra.
   Writes DIR/theta.npy (N x 9 float32, model coordinates: log10 for the
   log-scale parameters), DIR/x.npy (N x bins float32) and DIR/meta.json.
   --shard i/K simulates rows [i N/K, (i+1) N/K) of the same N-row dataset,
   so shards 0..K-1 concatenated in order equal the unsharded files. */
#include <sys/stat.h>
#include <sys/types.h>
#include <errno.h>
#include <math.h>

/* "LO" or "LO:HI" -> lo, hi (hi = lo for one number); 0 ok, -1 malformed. */
static int cli__range(const char *s, double *lo, double *hi) {
    char *e;
    if (!s) return 0;
    *lo = strtod(s, &e);
    if (e == s || !isfinite(*lo)) return -1;
    if (*e == 0) { *hi = *lo; return 0; }
    if (*e != ':') return -1;
    s = e + 1;
    *hi = strtod(s, &e);
    if (e == s || *e || !isfinite(*hi)) return -1;
    return 0;
}

static int cli__mkdir_p(const char *dir) {
    char buf[4096];
    size_t i, n = strlen(dir);
    if (n == 0 || n >= sizeof buf) return -1;
    memcpy(buf, dir, n + 1);
    for (i = 1; i <= n; i++) {
        if (buf[i] == '/' || buf[i] == 0) {
            char c = buf[i];
            buf[i] = 0;
            if (mkdir(buf, 0777) != 0 && errno != EEXIST) return -1;
            buf[i] = c;
        }
    }
    return 0;
}

int cli_simulate(int argc, char **argv) {
    long n = 0, seed = 0;
    int bins = 4000, threads = 1, rays = 0, nr = 0, paper_rays = 0, rc, k;
    double vmax = 0.0;
    const char *out = NULL, *shard = NULL, *norm = "continuum", *tlaw = NULL;
    char path[4200], extra[512];
    long shard_i = 0, shard_k = 1, i0, i1, nrows;
    ppd_model_desc md;

    ppd_err e;
    ppd_batch_info info;
    float *theta = NULL, *x = NULL;
    char *meta = NULL;
    size_t shape[2], metacap;
    cli_progress prog;
    ppd_logger lg;
    ppd_status st;
    double t0;
    /* observation model (ppd_obs_desc; all off = the paper's noise-free spectra) */
    const char *o_sig = NULL, *o_R = NULL, *o_grid = NULL, *o_snr = NULL, *o_err = NULL, *o_rv = NULL, *o_cont = NULL,
               *o_slope = NULL, *o_veil = NULL;
    int o_shape = 0, D = PPD_NPARAM, L;
    double o_cfit = 0.0;
    ppd_obs_desc od;
    ppd_obs_model om;
    ppd_array errarr;
    const cli_opt opts[] = {
        { "-n", CLI_LONG, &n, "number of spectra in the (whole) dataset (required)" },
        { "--seed", CLI_LONG, &seed, "RNG seed [0]; row i uses stream i" },
        { "--out", CLI_STR, &out, "output directory (created if missing; required)" },
        { "--bins", CLI_INT, &bins, "velocity bins [4000]" },
        { "--vmax", CLI_DBL, &vmax, "grid half-span in km/s [250]" },
        { "--threads", CLI_INT, &threads, "OpenMP threads [1]; results do not depend on it" },
        { "--shard", CLI_STR, &shard, "i/K: write only shard i of K (0 <= i < K)" },
        { "--norm", CLI_STR, &norm, "continuum | luminosity | area [continuum]" },
        { "--rays", CLI_INT, &rays, "rays [48 adaptive; 361 with --paper-rays]" },
        { "--paper-rays", CLI_FLAG, &paper_rays, "rays uniform in sin(beta) as the paper (slower, less accurate per ray)" },
        { "--nr", CLI_INT, &nr, "radial cells [96]" },
        { "--temp-law", CLI_STR, &tlaw, "prescribed (T from c_s, the default) | balance (local thermal balance, docs/thermal.md)" },
        { "--lsf-sigma", CLI_STR, &o_sig, "observation: Gaussian LSF sigma km/s, S or LO:HI (drawn; nuisance sigma_lsf)" },
        { "--lsf-R", CLI_STR, &o_R, "observation: LSF by resolving power R or LO:HI (nuisance R_lsf)" },
        { "--grid", CLI_STR, &o_grid, "observation: pixel grid VLO:VHI:DV km/s [the model grid]" },
        { "--snr", CLI_STR, &o_snr, "observation: per-pixel continuum S/N, S or LO:HI (log-uniform) [no noise]" },
        { "--err-npy", CLI_STR, &o_err, "observation: per-pixel sigma (continuum units) .npy of the grid's length" },
        { "--rv", CLI_STR, &o_rv, "observation: systemic-velocity offset LO:HI km/s (nuisance dv_sys)" },
        { "--cont", CLI_STR, &o_cont, "observation: continuum level factor LO:HI (nuisance cont)" },
        { "--slope", CLI_STR, &o_slope, "observation: continuum slope per 100 km/s LO:HI (nuisance slope)" },
        { "--veil", CLI_STR, &o_veil, "observation: veiling r LO:HI, contrast / (1+r) (nuisance veil)" },
        { "--shape", CLI_FLAG, &o_shape, "observation: normalise each spectrum by its integrated line flux" },
        { "--cont-fit", CLI_DBL, &o_cfit, "observation: V km/s: divide each spectrum by a linear continuum fitted where |v| >= V, as observe does (no --cont/--slope then)" },
        { NULL, CLI_STR, NULL, NULL } };
    const char *summary = "draw parameters from the prior and simulate spectra (theta.npy, x.npy, meta.json)";
    if ((rc = cli_args("simulate", summary, argc, argv, opts)) != CLI_CONTINUE) return rc;
    rc = CLI_OK;
    if (n <= 0 || !out || bins < 2 || threads < 1 || seed < 0) {
        fprintf(stderr, "ppdsbi simulate: need -n N > 0, --out DIR, --bins >= 2, --threads >= 1, --seed >= 0\n");
        cli_usage("simulate", summary, opts);
        return CLI_USAGE;
    }
    if (shard) {
        char *end;
        shard_i = strtol(shard, &end, 10);
        if (end == shard || *end != '/' || (shard_k = strtol(end + 1, &end, 10), *end) || shard_k < 1 || shard_i < 0 ||
            shard_i >= shard_k) {
            fprintf(stderr, "ppdsbi simulate: --shard '%s' is not i/K with 0 <= i < K\n", shard);
            return CLI_USAGE;
        }
    }
    memset(&md, 0, sizeof md);
    md.line.n_bins = bins;
    md.line.v_max = vmax;
    md.line.n_rays = rays;
    md.line.n_r = nr;
    md.line.paper_rays = paper_rays;
    if (!strcmp(norm, "continuum")) md.norm = PPD_NORM_CONTINUUM;
    else if (!strcmp(norm, "luminosity")) md.norm = PPD_NORM_LUMINOSITY;
    else if (!strcmp(norm, "area")) md.norm = PPD_NORM_AREA;
    else { fprintf(stderr, "ppdsbi simulate: --norm '%s': want continuum, luminosity or area\n", norm); return CLI_USAGE; }
    if (!tlaw) md.temp_law = PPD_TEMP_DEFAULT;
    else if (!strcmp(tlaw, "balance")) md.temp_law = PPD_TEMP_BALANCE;
    else if (!strcmp(tlaw, "prescribed")) md.temp_law = PPD_TEMP_PRESCRIBED;
    else { fprintf(stderr, "ppdsbi simulate: --temp-law '%s': want balance or prescribed\n", tlaw); return CLI_USAGE; }
    memset(&od, 0, sizeof od);
    memset(&errarr, 0, sizeof errarr);
    if (cli__range(o_sig, &od.lsf_sigma_lo, &od.lsf_sigma_hi) || cli__range(o_R, &od.lsf_R_lo, &od.lsf_R_hi) ||
        cli__range(o_snr, &od.snr_lo, &od.snr_hi) || cli__range(o_rv, &od.rv_lo, &od.rv_hi) ||
        cli__range(o_cont, &od.cont_lo, &od.cont_hi) || cli__range(o_slope, &od.slope_lo, &od.slope_hi) ||
        cli__range(o_veil, &od.veil_lo, &od.veil_hi) ||
        (o_grid && sscanf(o_grid, "%lf:%lf:%lf", &od.v_lo, &od.v_hi, &od.dv) != 3)) {
        fprintf(stderr, "ppdsbi simulate: observation options take numbers: S, LO:HI, or VLO:VHI:DV for --grid\n");
        return CLI_USAGE;
    }
    od.shape = o_shape;
    if (o_cfit != 0) { od.cont_fit = 1; od.cont_fit_v = o_cfit; }
    if (o_err) {
        if ((st = ppd_npy_load(o_err, &errarr, NULL, &e)) != PPD_OK) { fprintf(stderr, "ppdsbi simulate: %s: %s\n", o_err, e.msg); return cli_exit_for(st); }
        od.sigma_pix = errarr.data; od.n_sigma_pix = (int)errarr.size;
    }
    st = ppd_obs_create(&om, &md, &od, &e);
    ppd_array_free(&errarr, NULL);
    if (st != PPD_OK) { fprintf(stderr, "ppdsbi simulate: %s\n", e.msg); return cli_exit_for(st); }

    D = om.d_theta; L = om.n_pix;
    i0 = (long)((double)n * shard_i / shard_k);
    i1 = (long)((double)n * (shard_i + 1) / shard_k);
    nrows = i1 - i0;
    if (cli__mkdir_p(out) != 0) { fprintf(stderr, "ppdsbi simulate: cannot create directory '%s': %s\n", out, strerror(errno)); ppd_obs_destroy(&om); return CLI_IO; }
    theta = (float *)malloc(sizeof(float) * (size_t)(nrows > 0 ? nrows : 1) * (size_t)D);
    x = (float *)malloc(sizeof(float) * (size_t)(nrows > 0 ? nrows : 1) * (size_t)L);
    metacap = 64 * 1024 + (size_t)(bins + 2 * L) * 16;
    meta = (char *)malloc(metacap);
    if (!theta || !x || !meta) { fprintf(stderr, "ppdsbi simulate: out of memory for %ld x %d floats\n", nrows, bins); rc = CLI_IO; goto done; }
    lg = cli_logger(&prog);
    t0 = cli_now();
    st = ppd_obs_simulate_dataset(&om, (uint64_t)seed, i0, i1, threads, theta, x, &info, &lg, &e);
    if (st != PPD_OK) { fprintf(stderr, "ppdsbi simulate: %s\n", e.msg); rc = cli_exit_for(st); goto done; }
    for (k = 0; k < (int)PPD_STATUS_COUNT; k++)
        if (info.by_status[k]) fprintf(stderr, "ppdsbi simulate: redrawn after '%s': %ld\n", ppd_status_str((ppd_status)k), info.by_status[k]);
    fprintf(stderr, "ppdsbi simulate: %ld spectra (rows %ld..%ld of %ld) in %.2f s, %ld redraws\n", nrows, i0, i1, n,
            cli_now() - t0, info.n_redraws);
    shape[0] = (size_t)nrows; shape[1] = (size_t)D;
    snprintf(path, sizeof path, "%s/theta.npy", out);
    if ((st = ppd_npy_save(path, theta, 2, shape, &e)) != PPD_OK) { fprintf(stderr, "ppdsbi simulate: %s\n", e.msg); rc = cli_exit_for(st); goto done; }
    shape[1] = (size_t)L;
    snprintf(path, sizeof path, "%s/x.npy", out);
    if ((st = ppd_npy_save(path, x, 2, shape, &e)) != PPD_OK) { fprintf(stderr, "ppdsbi simulate: %s\n", e.msg); rc = cli_exit_for(st); goto done; }
    snprintf(extra, sizeof extra, "  \"shard\": {\"index\": %ld, \"count\": %ld, \"row_begin\": %ld, \"row_end\": %ld, \"n_total\": %ld}",
             shard_i, shard_k, i0, i1, n);
    if ((st = ppd_obs_meta_json(&om, (uint64_t)seed, nrows, info.n_redraws, &info, extra, meta, metacap, &e)) != PPD_OK) {
        fprintf(stderr, "ppdsbi simulate: %s\n", e.msg); rc = cli_exit_for(st); goto done;
    }
    snprintf(path, sizeof path, "%s/meta.json", out);
    if ((st = ppd_io_write_atomic(path, meta, strlen(meta), &e)) != PPD_OK) { fprintf(stderr, "ppdsbi simulate: %s\n", e.msg); rc = cli_exit_for(st); goto done; }
    rc = CLI_OK;
done:
    free(theta); free(x); free(meta);
    ppd_obs_destroy(&om);
    return rc;
}

#include "cli.h"
#include <math.h>
#if defined(_OPENMP)
#include <omp.h>
#define CLI__OMP(x) _Pragma(#x)
#define CLI__TID() omp_get_thread_num()
#else
#define CLI__OMP(x)
#define CLI__TID() 0
#endif
/* ppdsbi mcmc --x X.npy --sigma S | --err E.npy --meta META --out S.npy:
   the exact posterior of one spectrum under the built-in simulator (the
   model rebuilt from the dataset's meta.json) and a Gaussian observation
   model, by the affine-invariant ensemble sampler (>>sbc ppd_mcmc_run).
   Start: the best of --init-draws prior draws, walkers in a small ball around
   it (1e-3 of each prior range), then --burn steps discarded. Prints the
   posterior mean/sd, the integrated autocorrelation time and the number of
   independent samples per parameter; the chain is called converged only when
   the kept steps n >= 50 max tau (emcee's advice), else exit 4 (the samples
   are written anyway, flagged). */

static const char *cli__mj_key(const char *js, const char *key) {
    char pat[64];
    const char *p;
    snprintf(pat, sizeof pat, "\"%s\"", key);
    p = strstr(js, pat);
    if (!p) return NULL;
    p += strlen(pat);
    while (*p == ' ' || *p == ':' || *p == '\n' || *p == '\t' || *p == '\r') p++;
    return p;
}
/* scalar number after "key": ; 0 if found */
static int cli__mj_num(const char *js, const char *key, double *v) {
    const char *p = cli__mj_key(js, key);
    char *end;
    if (!p) return -1;
    *v = strtod(p, &end);
    return end == p || !isfinite(*v) ? -1 : 0;
}
static int cli__mj_nums(const char *js, const char *key, double *out, int cap) {
    const char *p = cli__mj_key(js, key);
    int n = 0;
    if (!p || *p != '[') return -1;
    p++;
    while (*p && *p != ']') {
        char *end;
        double v;
        while (*p == ' ' || *p == ',' || *p == '\n' || *p == '\t' || *p == '\r') p++;
        if (*p == ']') break;
        v = strtod(p, &end);
        if (end == p) return -1;
        if (n < cap) out[n] = v;
        n++;
        p = end;
    }
    return n;
}

/* Rebuild the simulator of a dataset from its meta.json text: grid, norm,
   instrument and the model constants. Returns CLI_OK or CLI_BAD_INPUT
   (message printed). */
static int cli__model_from_meta(const char *path, const char *js, ppd_model *m, double *lo, double *hi) {
    ppd_model_desc md;
    ppd_err e;
    double v, l, vmax, sig, vg0 = 0, vg1 = 0, vgl[2];
    const char *p;
    int j, n;
    memset(&md, 0, sizeof md);
    if (!strstr(js, "\"ppdsbi-dataset\"")) { fprintf(stderr, "ppdsbi mcmc: %s is not a ppdsbi dataset meta.json\n", path); return CLI_BAD_INPUT; }
    if (cli__mj_num(js, "d", &v) || v != PPD_NPARAM || cli__mj_num(js, "l", &l) || l < 2 || l > 1e6 ||
        cli__mj_num(js, "v_max_kms", &vmax) || !(vmax > 0) || cli__mj_num(js, "sigma_inst_kms", &sig) || sig < 0) {
        fprintf(stderr, "ppdsbi mcmc: %s: needs d = 9, l, v_max_kms and sigma_inst_kms (from ppdsbi simulate)\n", path);
        return CLI_BAD_INPUT;
    }
    md.line.n_bins = (int)l; md.line.v_max = vmax;
    if (sig == 0) md.line.no_instrument = 1; else md.line.sigma_inst = sig;
    p = cli__mj_key(js, "norm");
    if (!p) { fprintf(stderr, "ppdsbi mcmc: %s: no \"norm\"\n", path); return CLI_BAD_INPUT; }
    if (!strncmp(p, "\"continuum\"", 11)) md.norm = PPD_NORM_CONTINUUM;
    else if (!strncmp(p, "\"luminosity\"", 12)) md.norm = PPD_NORM_LUMINOSITY;
    else if (!strncmp(p, "\"area\"", 6)) md.norm = PPD_NORM_AREA;
    else { fprintf(stderr, "ppdsbi mcmc: %s: unknown norm\n", path); return CLI_BAD_INPUT; }
    if (!cli__mj_num(js, "n_ref", &v)) md.n_ref = v;
    if (!cli__mj_num(js, "T_max", &v)) md.T_max = v;
    if (!cli__mj_num(js, "T_slope", &v)) md.T_slope = v;
    if (!cli__mj_num(js, "q", &v)) md.q = v;
    if (!cli__mj_num(js, "z0", &v)) md.z0 = v;
    if (!cli__mj_num(js, "M_star", &v)) md.M_star = v;
    if (!cli__mj_num(js, "mu", &v)) md.mu = v;
    if (!cli__mj_num(js, "n_rays", &v)) md.line.n_rays = (int)v;
    if (!cli__mj_num(js, "n_r", &v)) md.line.n_r = (int)v;
    if (!cli__mj_num(js, "R_out_au", &v)) md.line.R_out_au = v;
    if (!cli__mj_num(js, "T_eff_star", &v)) md.line.T_eff_star = v;
    if (ppd_model_init(m, &md, &e) != PPD_OK) { fprintf(stderr, "ppdsbi mcmc: %s: %s\n", path, e.msg); return CLI_BAD_INPUT; }
    if (cli__mj_nums(js, "lo", lo, PPD_NPARAM) != PPD_NPARAM || cli__mj_nums(js, "hi", hi, PPD_NPARAM) != PPD_NPARAM) {
        fprintf(stderr, "ppdsbi mcmc: %s: needs 9 \"lo\" and \"hi\" bounds\n", path); return CLI_BAD_INPUT;
    }
    for (j = 0; j < PPD_NPARAM; j++)
        if (!(hi[j] > lo[j])) { fprintf(stderr, "ppdsbi mcmc: %s: bound %d has hi <= lo\n", path, j); return CLI_BAD_INPUT; }
    /* the rebuilt grid must be the dataset's */
    n = cli__mj_nums(js, "velocity_kms", vgl, 2);
    if (n >= 2) {
        vg0 = ppd_model_vbin(m, 0); vg1 = ppd_model_vbin(m, 1);
        if (n != (int)l || fabs(vgl[0] - vg0) > 1e-4 || fabs(vgl[1] - vg1) > 1e-4) {
            fprintf(stderr, "ppdsbi mcmc: %s: velocity grid (%d bins from %g) does not match the rebuilt model (%d from %g)\n",
                    path, n, vgl[0], (int)l, vg0);
            return CLI_BAD_INPUT;
        }
    }
    return CLI_OK;
}

int cli_mcmc(int argc, char **argv) {
    const char *xpath = NULL, *epath = NULL, *meta = NULL, *out = NULL;
    double sigma = 0, lo[PPD_NPARAM], hi[PPD_NPARAM], sig_min = 0;
    long n = 2000, burn = 0, seed = 0, init_draws = 1000;
    int walkers = 36, thin = 1, threads = 1, rc = CLI_OK, L, k, j, nt;
    char *js = NULL;
    size_t js_n = 0;
    ppd_array x, ea;
    ppd_model m;
    ppd_err e;
    ppd_sim_work *works = NULL;
    ppd_spec_post *sps = NULL;
    void **users = NULL;
    double *sig = NULL, *init = NULL, *cand = NULL, *cand_lp = NULL;
    float *xs = NULL, *outf = NULL;
    ppd_mcmc ch;
    ppd_mcmc_desc mdsc;
    cli_progress prog;
    double t0;
    const cli_opt opts[] = {
        { "--x", CLI_STR, &xpath, "X.npy: the observed spectrum (L) [required]" },
        { "--sigma", CLI_DBL, &sigma, "noise sd per bin, in x's units (or --err)" },
        { "--err", CLI_STR, &epath, "E.npy: noise sd per bin (L)" },
        { "--meta", CLI_STR, &meta, "META: meta.json of the dataset (simulator and prior box) [required]" },
        { "--out", CLI_STR, &out, "S.npy: samples (n/thin * walkers, 9) [required]" },
        { "-n", CLI_LONG, &n, "steps per walker kept after burn-in (default 2000)" },
        { "--walkers", CLI_INT, &walkers, "walkers, even, >= 18 (default 36)" },
        { "--burn", CLI_LONG, &burn, "burn-in steps (default n/2)" },
        { "--thin", CLI_INT, &thin, "keep every k-th step (default 1)" },
        { "--seed", CLI_LONG, &seed, "seed (default 0)" },
        { "--threads", CLI_INT, &threads, "threads (default 1; the chain does not depend on it)" },
        { "--init-draws", CLI_LONG, &init_draws, "prior draws to pick the start from (default 1000)" },
        { NULL, CLI_STR, NULL, NULL } };
    memset(&x, 0, sizeof x); memset(&ea, 0, sizeof ea); memset(&ch, 0, sizeof ch);
    if ((rc = cli_args("mcmc", "exact posterior of a spectrum by MCMC (built-in simulator + Gaussian noise)", argc, argv, opts)) != CLI_CONTINUE) return rc;
    rc = CLI_OK;
    if (!xpath || !meta || !out || (sigma == 0) == (epath == NULL)) {
        fprintf(stderr, "ppdsbi mcmc: --x, --meta, --out and exactly one of --sigma / --err are required\n");
        return CLI_USAGE;
    }
    if (n < 2 || n > 10000000L || burn < 0 || burn > 10000000L || thin < 1 || n / thin < 2 || walkers < 18 || walkers % 2 ||
        walkers > 10000 || threads < 1 || threads > 256 || init_draws < 1 || init_draws > 10000000L || (epath == NULL && !(sigma > 0))) {
        fprintf(stderr, "ppdsbi mcmc: want -n 2..1e7, --burn >= 0, --thin >= 1 with n/thin >= 2, --walkers even 18..10000, "
                        "--threads 1..256, --init-draws >= 1, --sigma > 0\n");
        return CLI_USAGE;
    }
    if (burn == 0) burn = n / 2;
    if (ppd_io_read_file(meta, (void **)&js, &js_n, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi mcmc: %s: %s\n", meta, e.msg); return cli_exit_for(e.status); }
    { char *jj = (char *)realloc(js, js_n + 1); if (!jj) { free(js); fprintf(stderr, "ppdsbi mcmc: out of memory\n"); return CLI_IO; } js = jj; js[js_n] = '\0'; }
    if ((rc = cli__model_from_meta(meta, js, &m, lo, hi)) != CLI_OK) goto done;
    L = ppd_model_nx(&m);
    if (ppd_npy_load(xpath, &x, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi mcmc: %s: %s\n", xpath, e.msg); rc = cli_exit_for(e.status); goto done; }
    if (!((x.ndim == 1 && (int)x.shape[0] == L) || (x.ndim == 2 && x.shape[0] == 1 && (int)x.shape[1] == L))) {
        fprintf(stderr, "ppdsbi mcmc: %s must be one spectrum of %d bins (the dataset's length)\n", xpath, L); rc = CLI_BAD_INPUT; goto done;
    }
    if ((rc = cli_check_spectra("mcmc", xpath, &x, 1, L)) != CLI_OK) goto done;
    sig = (double *)malloc(sizeof(double) * (size_t)L);
    if (!sig) { rc = CLI_IO; goto done; }
    if (epath) {
        if (ppd_npy_load(epath, &ea, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi mcmc: %s: %s\n", epath, e.msg); rc = cli_exit_for(e.status); goto done; }
        if (!((ea.ndim == 1 && (int)ea.shape[0] == L) || (ea.ndim == 2 && ea.shape[0] == 1 && (int)ea.shape[1] == L))) {
            fprintf(stderr, "ppdsbi mcmc: %s must hold %d noise sd values (one per bin)\n", epath, L); rc = CLI_BAD_INPUT; goto done;
        }
        for (k = 0; k < L; k++) {
            if (!(ea.data[k] > 0) || !isfinite(ea.data[k])) {
                fprintf(stderr, "ppdsbi mcmc: %s: bin %d has noise sd %g; want finite > 0\n", epath, k, (double)ea.data[k]); rc = CLI_BAD_INPUT; goto done;
            }
            sig[k] = ea.data[k];
        }
    } else for (k = 0; k < L; k++) sig[k] = sigma;
    sig_min = sig[0];
    for (k = 1; k < L; k++) if (sig[k] < sig_min) sig_min = sig[k];
    nt = threads;
    works = (ppd_sim_work *)calloc((size_t)nt, sizeof *works);
    sps = (ppd_spec_post *)calloc((size_t)nt, sizeof *sps);
    users = (void **)calloc((size_t)nt, sizeof *users);
    xs = (float *)malloc(sizeof(float) * (size_t)L * nt);
    init = (double *)malloc(sizeof(double) * (size_t)walkers * PPD_NPARAM);
    cand = (double *)malloc(sizeof(double) * (size_t)init_draws * PPD_NPARAM);
    cand_lp = (double *)malloc(sizeof(double) * (size_t)init_draws);
    if (!works || !sps || !users || !xs || !init || !cand || !cand_lp) { fprintf(stderr, "ppdsbi mcmc: out of memory\n"); rc = CLI_IO; goto done; }
    for (k = 0; k < nt; k++) {
        if (ppd_sim_work_init(&works[k], &m, &e) != PPD_OK) { fprintf(stderr, "ppdsbi mcmc: %s\n", e.msg); rc = CLI_IO; nt = k; goto done; }
        sps[k].model = &m; sps[k].work = &works[k]; sps[k].x = x.data; sps[k].sigma = sig;
        sps[k].lo = lo; sps[k].hi = hi; sps[k].xs = xs + (size_t)k * L;
        users[k] = &sps[k];
    }
    if (ppd_io_check_writable(out, &e) != PPD_OK) { fprintf(stderr, "ppdsbi mcmc: %s: %s\n", out, e.msg); rc = cli_exit_for(e.status); goto done; }
    /* 1. start: the best of init_draws prior draws (stream per draw) */
    t0 = cli_now();
    {
        long i, best = -1;
        ppd_logger lg = cli_logger(&prog);
        long done_n = 0;
        CLI__OMP(omp parallel for num_threads(nt) schedule(dynamic, 4))
        for (i = 0; i < init_draws; i++) {
            int tid = CLI__TID();
            ppd_rng r;
            ppd_err e2;
            ppd_rng_seed(&r, (uint64_t)seed, 1000000000ULL + (uint64_t)i);
            ppd_prior_sample(&r, cand + i * PPD_NPARAM);
            if (ppd_spec_log_post(&sps[tid], cand + i * PPD_NPARAM, PPD_NPARAM, &cand_lp[i], &e2) != PPD_OK) cand_lp[i] = -INFINITY;
            if (tid == 0 && i % 16 == 0) { done_n = i; ppd_log_progress(&lg, "mcmc start", done_n, init_draws, ""); }
        }
        ppd_log_progress(&lg, "mcmc start", init_draws, init_draws, "");
        for (i = 0; i < init_draws; i++) if (cand_lp[i] > -INFINITY && (best < 0 || cand_lp[i] > cand_lp[best])) best = i;
        if (best < 0) { fprintf(stderr, "ppdsbi mcmc: none of %ld prior draws gives a spectrum (all outside the box or no solution)\n", init_draws); rc = CLI_NUMERIC; goto done; }
        printf("start: best of %ld prior draws, log posterior %.2f (chi2 %.1f for %d bins)\n", init_draws, cand_lp[best],
               -2.0 * cand_lp[best], L);
        {
            ppd_rng r;
            ppd_rng_seed(&r, (uint64_t)seed, 2000000000ULL);
            for (k = 0; k < walkers; k++) {
                int tries = 0;
                double lpk = -INFINITY;
                ppd_err e2;
                do {
                    for (j = 0; j < PPD_NPARAM; j++) {
                        double c = cand[best * PPD_NPARAM + j] + 1e-3 * (hi[j] - lo[j]) * ppd_rng_normal(&r);
                        init[k * PPD_NPARAM + j] = c;
                    }
                    if (ppd_spec_log_post(&sps[0], init + k * PPD_NPARAM, PPD_NPARAM, &lpk, &e2) != PPD_OK) lpk = -INFINITY;
                } while (!(lpk > -INFINITY) && ++tries < 100);
                if (!(lpk > -INFINITY)) memcpy(init + k * PPD_NPARAM, cand + best * PPD_NPARAM, sizeof(double) * PPD_NPARAM);
            }
        }
    }
    /* 2. the chain */
    memset(&mdsc, 0, sizeof mdsc);
    mdsc.d = PPD_NPARAM; mdsc.n_walkers = walkers; mdsc.n_steps = n; mdsc.n_burn = burn; mdsc.thin = thin;
    mdsc.init = init; mdsc.logp = ppd_spec_log_post; mdsc.user_per_thread = users; mdsc.n_threads = nt;
    mdsc.seed = (uint64_t)seed;
    mdsc.logger = cli_logger(&prog);
    if (ppd_mcmc_run(&ch, &mdsc, &e) != PPD_OK) { fprintf(stderr, "ppdsbi mcmc: %s\n", e.msg); rc = cli_exit_for(e.status); goto done; }
    {
        long fails = 0, calls = 0;
        size_t i, nr = (size_t)ch.n_kept * walkers, shp[2];
        for (k = 0; k < nt; k++) { fails += sps[k].n_fail; calls += sps[k].n_calls; }
        printf("%ld steps x %d walkers after %ld burn-in (%.0f s, %ld simulator calls, %ld without a solution); acceptance %.3f\n",
               n, walkers, burn, cli_now() - t0, calls, fails, ch.acceptance);
        printf("  %-10s %12s %12s %10s %10s\n", "parameter", "mean", "sd", "tau", "n_eff");
        for (j = 0; j < PPD_NPARAM; j++)
            printf("  %-10s %12.5g %12.5g %10.1f %10.0f\n", ppd_param(j)->name, ch.mean[j], ch.std[j], ch.tau[j], ch.n_eff[j]);
        printf("n / max tau = %.1f (converged needs >= %.0f: emcee's advice; with fewer, tau itself is unreliable)\n",
               (double)n / ch.tau_max, ch.tau_factor);
        outf = (float *)malloc(sizeof(float) * nr * PPD_NPARAM);
        if (!outf) { rc = CLI_IO; goto done; }
        for (i = 0; i < nr * PPD_NPARAM; i++) outf[i] = (float)ch.chain[i];
        shp[0] = nr; shp[1] = PPD_NPARAM;
        if (ppd_npy_save(out, outf, 2, shp, &e) != PPD_OK) { fprintf(stderr, "ppdsbi mcmc: %s: %s\n", out, e.msg); rc = cli_exit_for(e.status); goto done; }
        {
            double ne = ch.n_eff[0];
            for (j = 1; j < PPD_NPARAM; j++) if (ch.n_eff[j] < ne) ne = ch.n_eff[j];
            printf("wrote %s (%lu samples, %.0f independent: the smallest n_eff)\n", out, (unsigned long)nr, ne);
        }
        if (!ch.converged) {
            fprintf(stderr, "ppdsbi mcmc: NOT CONVERGED: n / max tau = %.1f < %.0f; run longer (-n) before using these samples\n",
                    (double)n / ch.tau_max, ch.tau_factor);
            rc = CLI_NUMERIC;
        } else printf("converged (n >= %.0f tau for every parameter)\n", ch.tau_factor);
    }
    (void)sig_min;
done:
    if (works) for (k = 0; k < nt; k++) ppd_sim_work_free(&works[k]);
    free(works); free(sps); free(users); free(xs); free(init); free(cand); free(cand_lp); free(sig); free(outf); free(js);
    ppd_mcmc_free(&ch);
    ppd_array_free(&x, NULL); ppd_array_free(&ea, NULL);
    return rc;
}

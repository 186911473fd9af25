#include "cli.h"
#include <math.h>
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

int cli_mcmc(int argc, char **argv) {
    const char *xpath = NULL, *epath = NULL, *meta = NULL, *out = NULL;
    double sigma = 0, lo[PPD_NPARAM], hi[PPD_NPARAM];
    long n = 2000, burn = 0, seed = 0, init_draws = 1000;
    int walkers = 36, thin = 1, threads = 1, rc = CLI_OK, L, k, j;
    char *js = NULL;
    ppd_array x, ea;
    ppd_model m;
    ppd_err e;
    double *sig = NULL;
    float *outf = NULL;
    ppd_mcmc ch;
    ppd_spec_mcmc_desc sd;
    ppd_spec_mcmc_info si;
    cli_progress prog;
    double t0;
    const cli_opt opts[] = {
        { "--x", CLI_STR, &xpath, "X.npy: the observed spectrum (L) [required]" },
        { "--sigma", CLI_DBL, &sigma, "noise sd per bin, in x's units (or --err)" },
        { "--err", CLI_STR, &epath, "E.npy: noise sd per bin (L)" },
        { "--meta", CLI_STR, &meta, "META: the dataset's meta.json (simulator and prior box), its DIR or a model file trained on it [required]" },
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
    if (ppd_sbi_read_meta(meta, &js, &e) != PPD_OK) { fprintf(stderr, "ppdsbi mcmc: %s: %s\n", meta, e.msg); return cli_exit_for(e.status); }
    if (ppd_spec_model_from_meta(js, &m, lo, hi, &e) != PPD_OK) { fprintf(stderr, "ppdsbi mcmc: %s: %s\n", meta, e.msg); rc = cli_exit_for(e.status); goto done; }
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
        for (k = 0; k < L; k++) sig[k] = ea.data[k];
    } else for (k = 0; k < L; k++) sig[k] = sigma;
    if (ppd_io_check_writable(out, &e) != PPD_OK) { fprintf(stderr, "ppdsbi mcmc: %s: %s\n", out, e.msg); rc = cli_exit_for(e.status); goto done; }
    t0 = cli_now();
    memset(&sd, 0, sizeof sd);
    sd.n_walkers = walkers; sd.n_steps = n; sd.n_burn = burn; sd.thin = thin; sd.init_draws = init_draws;
    sd.n_threads = threads; sd.seed = (uint64_t)seed;
    sd.logger = cli_logger(&prog);
    if (ppd_spec_mcmc(&ch, &m, x.data, sig, lo, hi, &sd, &si, &e) != PPD_OK) {
        fprintf(stderr, "ppdsbi mcmc: %s\n", e.msg);   /* a zero or non-finite noise sd is bad input (exit 2) */
        rc = cli_exit_for(e.status == PPD_ERR_NOT_FINITE ? PPD_ERR_INVALID_ARG : e.status);
        goto done;
    }
    printf("start: best of %ld prior draws, log posterior %.2f (chi2 %.1f for %d bins)\n", init_draws, si.start_logp,
           -2.0 * si.start_logp, L);
    {
        size_t i, nr = (size_t)ch.n_kept * walkers, shp[2];
        printf("%ld steps x %d walkers after %ld burn-in (%.0f s, %ld simulator calls, %ld without a solution); acceptance %.3f\n",
               n, walkers, burn, cli_now() - t0, si.n_calls, si.n_fail, ch.acceptance);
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
done:
    free(sig); free(outf); ppd_free(NULL, js);
    ppd_mcmc_free(&ch);
    ppd_array_free(&x, NULL); ppd_array_free(&ea, NULL);
    return rc;
}

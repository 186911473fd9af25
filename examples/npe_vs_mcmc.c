/* npe_vs_mcmc: the neural posterior against the exact one on noisy spectra.
   Observation model: x = f(theta) + N(0, sigma^2) per bin, sigma fixed (in
   continuum units), f = the built-in simulator. Then the likelihood is
   explicit and the affine-invariant sampler (ppd_mcmc_run on
   ppd_spec_log_post) gives the true posterior of each test spectrum; the NPE
   (encoder + MAF trained on noisy simulations, the demo's recipe) is scored
   against it by C2ST (0.5 = indistinguishable).
     1. simulate N_train spectra (prior, seed 1), add noise;
     2. train as `ppdsbi demo` does (encoder 16/32/64, 25 epochs, flow patience 5);
     3. test spectra: fresh prior draws whose S/N = peak(f - 1)/sigma lies in
        [30, 100], noise added; per spectrum: NPE samples (truncated to the
        prior box), MCMC started from NPE samples, C2ST(MCMC, NPE);
     4. one table row per spectrum on stdout (and OUT/npe_vs_mcmc.md).
   Usage: build/npe_vs_mcmc [--quick] [N_train] [n_spec] [mcmc_steps] [walkers] [threads] [sigma]
   (defaults 3000 10 3000 36 2 0.01; --quick: 300 2 200 20 1 for a smoke run). */
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdlib.h>
#include <time.h>

enum { D = PPD_NPARAM, BINS = 1000 };

static double now_s(void) { return (double)clock() / CLOCKS_PER_SEC; }

int main(int argc, char **argv) {
    int quick = argc > 1 && !strcmp(argv[1], "--quick"), a0 = quick ? 2 : 1;
    long ntrain = quick ? 300 : 3000;
    int nspec = quick ? 2 : 10, walkers = quick ? 20 : 36, threads = quick ? 1 : 2, k, j, i;
    long steps = quick ? 200 : 3000;
    double sigma = 0.01;
    float *theta, *x, *th_t, *x_t, *smp, *ref;
    ppd_model m;
    ppd_model_desc md;
    ppd_dataset ds;
    ppd_sbi_desc sd;
    ppd_sbi_model post;
    ppd_sbi_report rep;
    ppd_rng rng;
    ppd_err err;
    ppd_sim_work *works;
    ppd_spec_post *sps;
    void **users;
    float *xs;
    double c2_sum = 0, t0;
    int n_done = 0, n_conv = 0, ntest = 4000;
    FILE *md_out;
    if (argc > a0) ntrain = atol(argv[a0]);
    if (argc > a0 + 1) nspec = atoi(argv[a0 + 1]);
    if (argc > a0 + 2) steps = atol(argv[a0 + 2]);
    if (argc > a0 + 3) walkers = atoi(argv[a0 + 3]);
    if (argc > a0 + 4) threads = atoi(argv[a0 + 4]);
    if (argc > a0 + 5) sigma = atof(argv[a0 + 5]);
    if (ntrain < 100 || nspec < 1 || steps < 20 || walkers < 18 || walkers % 2 || threads < 1 || !(sigma > 0)) {
        fprintf(stderr, "npe_vs_mcmc: bad arguments\n"); return 1;
    }
    memset(&md, 0, sizeof md);
    md.line.n_bins = BINS;
    if (ppd_model_init(&m, &md, &err)) { fprintf(stderr, "%s\n", err.msg); return 1; }
    theta = (float *)malloc(sizeof(float) * (size_t)ntrain * D);
    x = (float *)malloc(sizeof(float) * (size_t)ntrain * BINS);
    th_t = (float *)malloc(sizeof(float) * (size_t)ntest * D);
    x_t = (float *)malloc(sizeof(float) * (size_t)ntest * BINS);
    smp = (float *)malloc(sizeof(float) * 10000 * D);
    ref = (float *)malloc(sizeof(float) * 10000 * D);
    works = (ppd_sim_work *)calloc((size_t)threads, sizeof *works);
    sps = (ppd_spec_post *)calloc((size_t)threads, sizeof *sps);
    users = (void **)calloc((size_t)threads, sizeof *users);
    xs = (float *)malloc(sizeof(float) * BINS * (size_t)threads);
    if (!theta || !x || !th_t || !x_t || !smp || !ref || !works || !sps || !users || !xs) { fprintf(stderr, "out of memory\n"); return 1; }
    /* 1. training set with noise */
    t0 = now_s();
    if (ppd_simulate_dataset(&m, 1, 0, ntrain, threads, theta, x, NULL, NULL, &err)) { fprintf(stderr, "%s\n", err.msg); return 1; }
    ppd_rng_seed(&rng, 2, 0);
    for (i = 0; i < (int)(ntrain * BINS); i++) x[i] += (float)(sigma * ppd_rng_normal(&rng));
    fprintf(stderr, "simulated %ld training spectra (%.0f CPU-s)\n", ntrain, now_s() - t0);
    /* 2. NPE, the demo's recipe */
    ds.n = ntrain; ds.d = D; ds.l = BINS; ds.theta = theta; ds.x = x;
    memset(&sd, 0, sizeof sd);
    sd.seed = 1; sd.n_threads = threads;
    sd.enc.filters[0] = 16; sd.enc.filters[1] = 32; sd.enc.filters[2] = 64;
    sd.enc_train.epochs = quick ? 2 : 25;
    sd.flow_train.patience = 5;
    {
        double lo[D], hi[D];
        for (j = 0; j < D; j++) { lo[j] = ppd_param(j)->lo; hi[j] = ppd_param(j)->hi; }
        sd.lo = lo; sd.hi = hi;
        if (ppd_sbi_train(&post, &ds, &sd, &rep, &err)) { fprintf(stderr, "train: %s\n", err.msg); return 1; }
    }
    fprintf(stderr, "trained: encoder %d epochs, flow %d epochs, val log q %.3f (%.0f CPU-s)\n", rep.enc_epochs, rep.flow_epochs,
            rep.flow_best_val, now_s() - t0);
    /* 3. test spectra */
    if (ppd_simulate_dataset(&m, 777, 0, ntest, threads, th_t, x_t, NULL, NULL, &err)) { fprintf(stderr, "%s\n", err.msg); return 1; }
    for (k = 0; k < threads; k++) {
        if (ppd_sim_work_create(&works[k], &m, &err)) { fprintf(stderr, "%s\n", err.msg); return 1; }
        sps[k].model = &m; sps[k].work = &works[k]; sps[k].sigma0 = sigma; sps[k].xs = xs + (size_t)k * BINS;
        users[k] = &sps[k];
    }
    md_out = fopen("npe_vs_mcmc.md", "w");
    printf("| # | S/N | NPE acceptance | MCMC acceptance | n/tau_max | converged | C2ST |\n|---|---|---|---|---|---|---|\n");
    if (md_out) fprintf(md_out, "N_train %ld, sigma %g, %d walkers x %ld steps (+%ld burn-in)\n\n| # | S/N | C2ST | n/tau | converged |\n|---|---|---|---|---|\n",
                        ntrain, sigma, walkers, steps, steps / 2);
    ppd_rng_seed(&rng, 3, 0);
    for (i = 0; i < ntest && n_done < nspec; i++) {
        float *xo = x_t + (size_t)i * BINS, pk = 0;
        double snr, init[D * 200], acc, c2;
        ppd_mcmc_desc mc;
        ppd_mcmc ch;
        ppd_flow_sample_info info;
        int w, s, nref;
        for (j = 0; j < BINS; j++) if (xo[j] - 1.0f > pk) pk = xo[j] - 1.0f;
        snr = pk / sigma;
        if (snr < 30 || snr > 100) continue;
        for (j = 0; j < BINS; j++) xo[j] += (float)(sigma * ppd_rng_normal(&rng));
        for (k = 0; k < threads; k++) sps[k].x = xo;
        post.truncate = 0;
        if (ppd_sbi_posterior_sample(&post, xo, 10000, &rng, smp, NULL, &info, 1, &err)) { fprintf(stderr, "sample: %s\n", err.msg); return 1; }
        /* walkers start at NPE samples with a finite log posterior */
        for (w = 0, s = 0; w < walkers && s < 10000; s++) {
            double th[D], lp;
            for (j = 0; j < D; j++) th[j] = smp[s * D + j];
            if (ppd_spec_log_post(&sps[0], th, D, &lp, &err) == PPD_OK && lp > -INFINITY) { memcpy(init + w * D, th, sizeof th); w++; }
        }
        if (w < walkers) { fprintf(stderr, "spectrum %d: only %d NPE samples with a finite likelihood; skipped\n", i, w); continue; }
        memset(&mc, 0, sizeof mc);
        mc.d = D; mc.n_walkers = walkers; mc.n_steps = steps; mc.init = init; mc.logp = ppd_spec_log_post;
        mc.user_per_thread = users; mc.n_threads = threads; mc.seed = 100 + (uint64_t)i;
        mc.thin = steps * walkers > 2000 ? (int)((steps * walkers + 1999) / 2000) : 1;
        mc.logger.progress = NULL;
        t0 = now_s();
        if (ppd_mcmc_run(&ch, &mc, &err)) { fprintf(stderr, "mcmc: %s\n", err.msg); return 1; }
        nref = (int)(ch.n_kept * walkers);
        if (nref > 2000) nref = 2000;     /* the last 2000 kept rows; C2ST 2000 vs 2000 */
        for (s = 0; s < nref * D; s++) ref[s] = (float)ch.chain[s + (size_t)(ch.n_kept * walkers - nref) * D];
        {
            ppd_c2st_desc cd;
            memset(&cd, 0, sizeof cd);
            cd.seed = 1;
            cd.max_epochs = quick ? 20 : 100;
            if (ppd_c2st(ref, nref, smp, nref, D, &cd, &c2, NULL, &err)) { fprintf(stderr, "c2st: %s\n", err.msg); return 1; }
        }
        acc = ch.acceptance;
        printf("| %d | %.0f | %.3f | %.3f | %.1f | %s | %.3f |\n", n_done + 1, snr, info.acceptance, acc, (double)steps / ch.tau_max,
               ch.converged ? "yes" : "no", c2);
        fflush(stdout);
        if (md_out) { fprintf(md_out, "| %d | %.0f | %.3f | %.1f | %s |\n", n_done + 1, snr, c2, (double)steps / ch.tau_max, ch.converged ? "yes" : "no"); fflush(md_out); }
        fprintf(stderr, "spectrum %d (row %d): MCMC %.0f CPU-s, tau_max %.0f steps, %ld evals; C2ST %.3f\n", n_done + 1, i,
                now_s() - t0, ch.tau_max, ch.n_evals, c2);
        c2_sum += c2; n_done++; n_conv += ch.converged;
        ppd_mcmc_free(&ch);
    }
    printf("mean C2ST %.3f over %d spectra (%d chains converged by n >= 50 tau), N_train %ld\n", n_done ? c2_sum / n_done : NAN,
           n_done, n_conv, ntrain);
    if (md_out) { fprintf(md_out, "\nmean C2ST %.3f over %d spectra\n", n_done ? c2_sum / n_done : NAN, n_done); fclose(md_out); }
    for (k = 0; k < threads; k++) ppd_sim_work_destroy(&works[k]);
    ppd_sbi_destroy(&post);
    free(theta); free(x); free(th_t); free(x_t); free(smp); free(ref); free(works); free(sps); free(users); free(xs);
    return 0;
}

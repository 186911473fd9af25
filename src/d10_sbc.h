/* =========================================================================
   >>sbc  calibration: SBC ranks, uniformity tests, expected coverage, TARP
   =========================================================================
   Works on arrays of posterior samples only (no flow needed): feed one test
   case at a time -- the true theta* (D), N posterior samples (N, D) drawn for
   that case's data and, optionally, log q of the truth and of each sample --
   then finish and read the summaries or write them as JSON.

   Refs: Talts et al. 2018 (SBC, arXiv:1804.06788); sbi's run_sbc/check_sbc;
   Lemos et al. 2023 (TARP, arXiv:2302.03026).

   What is computed (M cases, D parameters, N samples per case):
   * rank r_ij = #{n : theta^(n)_j < theta*_ij} in 0..N (strict "<", as sbi);
     histogram with B bins (bin = r*B/(N+1); exact expected count per bin when
     B does not divide N+1) and a chi-square test, dof B-1;
   * randomised PIT u_ij = (r_ij + U(0,1))/(N+1), exactly U(0,1) under
     calibration: KS test (asymptotic Kolmogorov p-value with Stephens'
     small-sample factor), bias = mean u - 1/2, dispersion 12 var(u) (> 1 is a
     U-shape = over-confident, < 1 a hump = under-confident);
   * marginal coverage: theta*_j lies in the central alpha interval of the
     samples iff |2 r/N - 1| <= alpha, so ECP_j(alpha) comes from the ranks;
   * joint HPD coverage (needs log q): f_i = #{n : log q_n < log q*}/N; theta*
     lies in the alpha-HPD region iff f_i >= 1 - alpha (needs no normaliser);
   * TARP: theta normalised by a box (desc.box_lo/hi, e.g. the prior support;
     if NULL, by each case's sample mean/std -- then only approximately exact),
     a reference point r_i uniform in the box, f_i = fraction of samples with
     |theta^(n) - r_i| < |theta* - r_i|; ECP(alpha) = mean_i [f_i < alpha];
     area-to-curve ATC = sum over alpha > 1/2 of (ECP - alpha) on the grid
     (< 0 over-confident, > 0 under-confident) and a KS p-value of the f_i
     against U(0,1) (stronger than sbi's KS between the two ECP vectors);
   * data-averaged posterior: the first sample of each case against the
     truths (prior draws): per-parameter means, stds, a two-sample KS p and
     histograms of both on PPD_SBC_DAP_BINS (20) equal bins spanning the
     min..max of truths and samples together (the maximum goes into the last
     bin). Pooled over cases drawn from the prior, posterior draws of a
     calibrated posterior follow the prior, so the two histograms agree.

   Example:
       ppd_sbc_desc sd; ppd_sbc s; ppd_err e;
       memset(&sd, 0, sizeof sd);                 // defaults
       ppd_sbc_create(&s, &sd, D, N, &e);
       for (i = 0; i < M; i++) {
           draw_posterior(x[i], samples, logq);   // (N, D), (N)
           ppd_sbc_add(&s, theta_true + i*D, samples, &logq_true, logq, &e);
       }
       ppd_sbc_finish(&s, &e);                    // s.chi2_p[j], s.cov_marg, ...
       ppd_sbc_write_json(&s, names, "sbc.json", &e);
       ppd_sbc_destroy(&s);

   JSON (ppd_sbc_json): top-level config (n_cases, n_samples, n_params,
   n_bins, names), "params" with per parameter the tests above, "hist" (the
   rank histogram), "coverage" (per level) and the data-averaged posterior:
   dap_mean, dap_std, prior_mean, prior_std, dap_ks_p, "dap_edges" (21 bin
   edges, increasing), "prior_hist" and "dap_hist" (20 counts each, summing
   to n_cases); then hist_expect, hist_band99, levels, coverage_hpd, tarp
   and the ranks (n_cases rows of D).

   Memory: the accumulator keeps O(M*D) numbers (ranks, PIT values, one
   posterior sample per case), never the samples; it grows by doubling
   through desc.allocator. Randomness (PIT jitter, TARP references) comes
   from one ppd_rng seeded with desc.seed and consumed in add order, so the
   same inputs in the same order give bitwise identical results.

   Defaults (zero fields):
     n_bins     0 -> 20, reduced so that M/B >= 5 (at least 2)
     levels     NULL -> 0.01, 0.02, ..., 0.99 (99 levels; includes 0.68 0.95)
     n_tarp     0 -> 100 alpha grid steps (ECP reported at n_tarp+1 points)
     seed       0 is a valid seed
   The special functions are exported for reuse and tests.               */

#define PPD_SBC_DAP_BINS 20     /* bins of the data-averaged posterior histograms */

typedef struct ppd_sbc_desc {
    int            n_bins;     /* rank-histogram bins B (0 -> 20, see above) */
    const double  *levels;     /* credibility levels in (0,1), copied; NULL -> default grid */
    int            n_levels;
    int            n_tarp;     /* TARP alpha grid steps (0 -> 100) */
    const double  *box_lo;     /* (D) TARP normalisation box, copied; NULL -> per-case */
    const double  *box_hi;     /* (D) */
    uint64_t       seed;
    ppd_allocator  allocator;
} ppd_sbc_desc;

typedef struct ppd_sbc {
    /* configuration */
    int D, N, B, n_levels, n_tarp, has_box, finished;
    double *levels;            /* (n_levels) */
    double *box_lo, *box_hi;   /* (D) or NULL */
    ppd_rng rng;
    ppd_allocator allocator;
    /* accumulated per case (M cases, capacity cap) */
    int     M, cap, n_hpd;     /* n_hpd: cases that had log q */
    int    *ranks;             /* (M, D) in 0..N */
    double *pit;               /* (M, D) randomised PIT in (0,1) */
    double *truth;             /* (M, D) */
    double *dap;               /* (M, D) first posterior sample per case */
    double *hpd_f;             /* (M) HPD rank fraction, NaN when log q missing */
    double *tarp_f;            /* (M) TARP fraction */
    /* summaries (valid after ppd_sbc_finish) */
    double *hist_expect;       /* (B) expected count per bin under uniformity */
    int    *hist;              /* (D, B) */
    double *chi2, *chi2_p;     /* (D) */
    double *ks, *ks_p;         /* (D) PIT KS statistic and p-value */
    double *bias, *disp;       /* (D) mean(u) - 1/2, 12 var(u) */
    double *cov_marg;          /* (D, n_levels) central-interval ECP */
    double *cov_hpd;           /* (n_levels) joint HPD ECP (NaN if n_hpd == 0) */
    double *tarp_alpha;        /* (n_tarp + 1) */
    double *tarp_ecp;          /* (n_tarp + 1) */
    double  tarp_atc, tarp_ks, tarp_ks_p;
    double *dap_mean, *dap_std, *prior_mean, *prior_std, *dap_ks_p; /* (D) */
    double *dap_edges;         /* (D, PPD_SBC_DAP_BINS + 1) common bin edges of truths and samples */
    int    *prior_hist, *dap_hist; /* (D, PPD_SBC_DAP_BINS) counts of the truths, of the first samples */
    double  band_lo, band_hi;  /* 99% band of a bin count: Binomial(M, 1/B) 0.5% and 99.5% quantiles */
    double  min_p;             /* min over j of min(chi2_p, ks_p) */
    ppd_err err;
} ppd_sbc;

/* Set up an accumulator for D parameters and N samples per case.
   Errors: PPD_ERR_INVALID_ARG (D < 1, N < 1, level outside (0,1), box with
   hi <= lo), PPD_ERR_OUT_OF_MEMORY. On failure nothing stays allocated. */
PPD_API ppd_status ppd_sbc_create(ppd_sbc *s, const ppd_sbc_desc *desc, int D, int N, ppd_err *err);
/* Add one case. theta_true (D); samples (N, D) row-major; logq_true and
   logq_samples (N) may both be NULL (then the case has no HPD coverage).
   Borrows everything. Errors: PPD_ERR_NOT_FINITE (names the sample and
   parameter), PPD_ERR_INVALID_ARG (after finish, or only one log q given). */
PPD_API ppd_status ppd_sbc_add(ppd_sbc *s, const double *theta_true, const double *samples,
                               const double *logq_true, const double *logq_samples, ppd_err *err);
/* Compute every summary from the cases added so far (M >= 2 required).
   May be called again after more cases are added. */
PPD_API ppd_status ppd_sbc_finish(ppd_sbc *s, ppd_err *err);
/* Expected coverage at an arbitrary level from the stored ranks: parameter
   j in 0..D-1, or j = -1 for the joint HPD (NaN without log q). */
PPD_API ppd_status ppd_sbc_coverage(const ppd_sbc *s, int j, double level, double *ecp, ppd_err *err);
/* JSON with everything (config, per-parameter tests, histograms, ranks,
   coverage curves, TARP, data-averaged posterior). names (D) may be NULL
   (-> "theta0"...). *json is allocated with s->allocator (free with ppd_free);
   ppd_sbc_write_json writes it atomically. */
PPD_API ppd_status ppd_sbc_json(const ppd_sbc *s, const char *const *names, char **json, size_t *len,
                                ppd_err *err);
PPD_API ppd_status ppd_sbc_write_json(const ppd_sbc *s, const char *const *names, const char *path,
                                      ppd_err *err);
PPD_API void       ppd_sbc_destroy(ppd_sbc *s);

/* Special functions (double precision, ~1e-12 relative where not noted).
   gamma_p/q: regularised lower/upper incomplete gamma P(a,x), Q(a,x), a > 0,
   x >= 0 (series for x < a+1, Lentz continued fraction otherwise).
   chi2_sf(x, k) = Q(k/2, x/2). kolmogorov_sf(t) = P(K > t) for the limiting
   Kolmogorov distribution (two series, switched at t = 1.18). ks_pvalue(d, n):
   asymptotic one-sample p with lambda = (sqrt n + 0.12 + 0.11/sqrt n) d.
   binom_quantile: smallest k with P(Bin(n,p) <= k) >= q.
   Invalid arguments give NaN (they cannot fail otherwise). */
PPD_API double ppd_sbc_gamma_p(double a, double x);
PPD_API double ppd_sbc_gamma_q(double a, double x);
PPD_API double ppd_sbc_chi2_sf(double x, double dof);
PPD_API double ppd_sbc_kolmogorov_sf(double t);
PPD_API double ppd_sbc_ks_pvalue(double d, double n);
PPD_API int    ppd_sbc_binom_quantile(int n, double p, double q);
/* One-sample KS statistic of x[0..n) against U(0,1); x is sorted in place. */
PPD_API double ppd_sbc_ks_uniform(double *x, size_t n);
/* Two-sample KS statistic; a and b are sorted in place. p-value via
   ppd_sbc_ks_pvalue(d, na*nb/(na+nb)). */
PPD_API double ppd_sbc_ks_2samp(double *a, size_t na, double *b, size_t nb);

/* -------------------------------------------------------------------------
   >>sbc / mcmc: affine-invariant ensemble sampler (exact reference posteriors)
   -------------------------------------------------------------------------
   When the likelihood is explicit (a simulator plus Gaussian noise,
   p(x | theta) = N(x; f(theta), sigma^2)), the true posterior can be sampled
   and a neural posterior held against it (C2ST below). The sampler is the
   stretch move of Goodman & Weare 2010 (Comm. App. Math. Comp. Sci. 5, 65),
   as in emcee (Foreman-Mackey et al. 2013, PASP 125, 306), with the
   ensemble split in two halves so each half moves in parallel against the
   other (their section 3):
       walker k of half S, partner j uniform in the other half,
       z ~ g(z) = 1/sqrt(z) on [1/a, a] (a = 2),  y = x_j + z (x_k - x_j),
       accept with probability min(1, z^(D-1) p(y) / p(x_k)).
   Every walker draws from its own RNG stream (seed, walker index), so the
   chain is bitwise identical for any thread count, not only for a fixed one.

   Integrated autocorrelation time per parameter, as emcee's integrated_time:
   the normalised autocorrelation function of each walker's chain (FFT,
   zero-padded to twice the next power of two), averaged over walkers,
   tau(M) = 1 + 2 sum_{t=1..M} rho(t), with Sokal's automatic window: the
   smallest M >= c tau(M) (c = 5). The chain is called converged only when
   the kept steps n_steps >= tau_factor * max_j tau_j (50 by default: emcee's
   tolerance; with fewer, tau itself is unreliable). Monte Carlo standard error
   of a posterior mean: std_j sqrt(tau_j / (W n_steps)); n_eff = W n_steps / tau.

   Example: a standard normal in 3-D
       static ppd_status lp(void *u, const double *th, int d, double *out, ppd_err *e)
       { int j; (void)u; (void)e; *out = 0; for (j = 0; j < d; j++) *out -= 0.5 * th[j] * th[j]; return PPD_OK; }
       ppd_mcmc_desc md; ppd_mcmc ch; double init[32 * 3];   // start: a small ball
       memset(&md, 0, sizeof md); md.d = 3; md.n_walkers = 32; md.n_steps = 2000;
       md.logp = lp; md.init = init; md.seed = 1;
       if (ppd_mcmc_run(&ch, &md, &err) == PPD_OK) { ch.mean[0], ch.tau[0], ch.converged ... }
       ppd_mcmc_free(&ch);

   Defaults (zero fields): n_walkers max(2 d + 2, 32) (even; must be even and
   >= 2 d); n_steps 2000; n_burn n_steps / 2 (-1: none); thin 1; a 2;
   tau_factor 50; window_c 5; n_threads 1; p_indep 0 (stretch moves only).
   The log density may return -inf (outside the support: the move is
   rejected); NaN or a non-OK status stops the run with that error.
   Threads: the callback runs concurrently on different walkers; pass
   user_per_thread (one workspace per thread) when it is not thread-safe.

   Independence moves (optional, p_indep > 0): with probability p_indep a
   walker's step is instead an independence Metropolis-Hastings proposal
   (Tierney 1994, Ann. Stat. 22, 1701) y ~ q from a fixed normalised density
   (e.g. a normalising flow fitted to the target), accepted with
   probability min(1, p(y) q(x) / (p(x) q(y))); the stretch move keeps local
   exploration, the global proposals cut the autocorrelation where q is
   close to p (the local + flow mixture of Gabrie, Rotskoff & Vanden-Eijnden
   2022, PNAS 119, e2109420119). Each kernel leaves p invariant, so the
   chain targets p exactly whatever q is; a q that misses part of p only
   slows mixing there, which tau shows. q_sample(q_user, rng, y, d, &log_q)
   draws y and its log q from the walker's stream; q_log_prob(q_user, x, d,
   &log_q) evaluates log q at the current position. Both run concurrently
   for different walkers (q_user is shared: it must be thread-safe). The
   chain stays bitwise the same for any thread count; with p_indep = 0 it
   is the plain stretch-move chain. */
typedef ppd_status (*ppd_logdensity_fn)(void *user, const double *theta, int d, double *logp, ppd_err *err);
typedef ppd_status (*ppd_mcmc_q_sample_fn)(void *user, ppd_rng *rng, double *y, int d, double *log_q);
typedef ppd_status (*ppd_mcmc_q_log_prob_fn)(void *user, const double *x, int d, double *log_q);

typedef struct ppd_mcmc_desc {
    int    d;                  /* dimension (required) */
    int    n_walkers;          /* W, even, >= 2 d (0 -> max(2 d + 2, 32)) */
    long   n_steps;            /* steps kept after burn-in, before thinning (0 -> 2000) */
    long   n_burn;             /* burn-in steps discarded (0 -> n_steps / 2; -1 -> none) */
    int    thin;               /* keep every thin-th step (0 -> 1) */
    double a;                  /* stretch scale (0 -> 2) */
    double tau_factor;         /* converged iff n_steps >= tau_factor * max tau (0 -> 50) */
    double window_c;           /* Sokal window constant c (0 -> 5) */
    const double *init;        /* (W, d) start positions, copied (required; finite log p) */
    ppd_logdensity_fn logp;    /* required */
    void  *user;               /* passed to logp ... */
    void *const *user_per_thread; /* ... unless set: thread t passes user_per_thread[t] */
    int    n_threads;          /* 0 -> 1 (<= length of user_per_thread when set) */
    uint64_t seed;
    ppd_logger logger;         /* progress "mcmc" (per step, acceptance so far) */
    ppd_allocator allocator;
    double p_indep;            /* probability of an independence move (0: none; < 1) */
    ppd_mcmc_q_sample_fn q_sample;       /* required when p_indep > 0 */
    ppd_mcmc_q_log_prob_fn q_log_prob;   /* required when p_indep > 0 */
    void  *q_user;
} ppd_mcmc_desc;

typedef struct ppd_mcmc {
    int    d, n_walkers, thin;
    long   n_steps, n_burn, n_kept;  /* n_kept = n_steps / thin rows per walker */
    double *chain;             /* (n_kept, W, d) after burn-in and thinning */
    double *logp;              /* (n_kept, W) */
    double *acc_walker;        /* (W) acceptance fraction after burn-in */
    double  acceptance;        /* mean over walkers (0.2-0.5 is healthy) */
    double *tau;               /* (d) integrated autocorrelation time in steps */
    double  tau_max;
    double *n_eff;             /* (d) W n_steps / tau */
    double *mean, *std, *mcse; /* (d) posterior mean, std, MC standard error of the mean */
    double *cov;               /* (d, d) sample covariance */
    int     converged;         /* n_steps >= tau_factor * tau_max (and tau finite) */
    double  tau_factor;
    long    n_evals;           /* log-density calls */
    ppd_allocator allocator;
    long    n_indep;           /* independence proposals after burn-in */
    double  acceptance_indep;  /* their acceptance fraction (NaN: none) */
} ppd_mcmc;

/* Run the sampler. On success *ch owns its arrays (ppd_mcmc_free). Errors:
   INVALID_ARG (bad desc, init outside the support, naming the walker),
   NOT_FINITE (NaN log p), OUT_OF_MEMORY, or the callback's own status. A
   chain that is not converged is still returned with PPD_OK (see converged). */
PPD_API ppd_status ppd_mcmc_run(ppd_mcmc *ch, const ppd_mcmc_desc *desc, ppd_err *err);
PPD_API void       ppd_mcmc_free(ppd_mcmc *ch);
/* Integrated autocorrelation time (in rows) of column j of a chain laid out
   (n, W, d), emcee-style (see above); c = Sokal window constant (<= 0 -> 5).
   n >= 2 required. Constant chains give NOT_FINITE. */
PPD_API ppd_status ppd_mcmc_autocorr_time(const double *chain, long n, int W, int d, int j, double c,
                                          double *tau, const ppd_allocator *alloc, ppd_err *err);

/* -------------------------------------------------------------------------
   >>sbc / c2st: classifier two-sample test
   -------------------------------------------------------------------------
   C2ST (Lopez-Paz & Oquab 2017; as the sbi benchmark's metric, Lueckmann et
   al. 2021, AISTATS, PMLR 130): train a classifier to tell sample A from
   sample B; its cross-validated accuracy is 0.5 when they come from one
   distribution and 1 when they are disjoint. As the benchmark's sklearn
   recipe: both samples z-scored by A's mean and std, an MLP d -> 10 d -> 10 d
   -> 1 with ReLU, logistic loss, Adam (lr 1e-3, batch 200), K = 5 folds
   (shuffled), training until the training loss has not improved by tol 1e-4
   for 10 epochs (or max_epochs). The network runs on the library's own tape
   (>>ad). Deterministic for a seed (single-threaded GEMM by default).
   Samples are float rows (n, d), borrowed. With na != nb the accuracy of a
   constant guess is max(na, nb)/(na + nb), not 0.5: pass equal sizes.

   Defaults (zero fields): n_folds 5, n_hidden 10 d, max_epochs 1000,
   batch 200, lr 1e-3, tol 1e-4, patience 10, n_threads 1.            */
typedef struct ppd_c2st_desc {
    int    n_folds;            /* K >= 2 (0 -> 5) */
    int    n_hidden;           /* units per hidden layer (0 -> 10 d) */
    int    max_epochs;         /* 0 -> 1000 */
    int    batch;              /* 0 -> 200 */
    float  lr;                 /* 0 -> 1e-3 */
    double tol;                /* 0 -> 1e-4 */
    int    patience;           /* 0 -> 10 */
    int    no_zscore;          /* 1: feed the raw values */
    int    n_threads;          /* GEMM threads (0 -> 1) */
    uint64_t seed;
    ppd_logger logger;         /* progress "c2st" per fold */
    ppd_allocator allocator;
} ppd_c2st_desc;

/* Accuracy (mean over folds) into *acc; fold_acc (n_folds) may be NULL.
   Errors: INVALID_ARG (d < 1, fewer than n_folds rows per sample, bad
   desc), NOT_FINITE (NaN/Inf in a sample, naming the row), OUT_OF_MEMORY. */
PPD_API ppd_status ppd_c2st(const float *a, long na, const float *b, long nb, int d, const ppd_c2st_desc *desc,
                            double *acc, double *fold_acc, ppd_err *err);

/* The log posterior of a spectrum under the built-in simulator and a
   Gaussian observation model, as a ppd_logdensity_fn (user = this struct):
     log p(theta | x) = log prior(theta) - 1/2 sum_k ((x_k - f_k(theta)) / sigma_k)^2 + const,
   f = ppd_simulate. Outside the prior support, outside the optional box
   [lo, hi], or where the simulator has no solution (the batch driver's
   redraws: the same truncation of the prior) -> -inf; such failures are
   counted in n_fail. One struct per thread (work and xs are scratch). */
typedef struct ppd_spec_post {
    const ppd_model *model;    /* borrowed */
    ppd_sim_work    *work;     /* this thread's workspace */
    const float     *x;        /* (L) observed spectrum, L = ppd_model_nx */
    const double    *sigma;    /* (L) per-bin noise sd, or NULL -> sigma0 */
    double           sigma0;
    const double    *lo, *hi;  /* (9) extra box (e.g. a dataset's bounds) or NULL */
    float           *xs;       /* (L) scratch for the simulated spectrum */
    long             n_fail, n_calls;
} ppd_spec_post;
PPD_API ppd_status ppd_spec_log_post(void *user, const double *theta, int d, double *lp, ppd_err *err);

/* The built-in simulator and box of a dataset for ppd_spec_log_post, from
   its meta.json text (format "ppdsbi-dataset", d = 9: a dataset without
   observation model): the forward model rebuilt exactly from the "physics"
   object (ppd_model_from_meta_json), lo/hi (9 each, may be NULL) its box,
   and the rebuilt velocity grid checked against "velocity_kms" when given.
   Errors: INVALID_ARG / FORMAT naming the key (another format, d != 9,
   no physics, hi <= lo, a grid that does not match). */
PPD_API ppd_status ppd_spec_model_from_meta(const char *meta, ppd_model *m, double *lo, double *hi, ppd_err *err);

/* The exact posterior of one spectrum by MCMC, as `ppdsbi mcmc` runs it:
     1. start: the best (highest ppd_spec_log_post) of init_draws prior
        draws, draw i from rng stream (seed, 1e9 + i);
     2. walkers in a ball around it: each coordinate + 1e-3 x (hi - lo) x
        N(0, 1) (stream (seed, 2e9)), redrawn up to 100 times while outside
        the support, else the start itself;
     3. ppd_mcmc_run with one ppd_spec_post per thread (seed as given).
   x (L = ppd_model_nx(m)) and sigma (L, noise sd per bin) are borrowed;
   lo/hi (9) an extra box or NULL (then the prior table's range sets the
   ball). The chain (*ch, ppd_mcmc_free) is bitwise the same for any thread
   count. Defaults (zero fields): n_walkers 36 (even, >= 18), n_steps 2000,
   n_burn n_steps / 2 (-1: none), thin 1, init_draws 1000, n_threads 1.
   Errors: INVALID_ARG (bad desc), NOT_FINITE (x or sigma not finite, or
   sigma <= 0, naming the bin), NO_SOLUTION (no prior draw gives a spectrum),
   OUT_OF_MEMORY, and those of ppd_mcmc_run. A chain that is not converged
   is returned with PPD_OK (ch->converged = 0). Progress "mcmc start" (the
   draws) and "mcmc" (the steps) go to the logger. */
typedef struct ppd_spec_mcmc_desc {
    int      n_walkers;        /* 0 -> 36 */
    long     n_steps;          /* kept after burn-in, before thinning (0 -> 2000) */
    long     n_burn;           /* 0 -> n_steps / 2; -1 -> none */
    int      thin;             /* 0 -> 1 */
    long     init_draws;       /* 0 -> 1000 */
    int      n_threads;        /* 0 -> 1 */
    uint64_t seed;
    ppd_logger logger;
} ppd_spec_mcmc_desc;
typedef struct ppd_spec_mcmc_info {
    long   start_draw;         /* index of the best prior draw */
    double start_logp;         /* its log posterior (-chi^2 / 2 + log prior) */
    long   n_calls, n_fail;    /* simulator calls in the chain, of them without a solution */
} ppd_spec_mcmc_info;
PPD_API ppd_status ppd_spec_mcmc(ppd_mcmc *ch, const ppd_model *m, const float *x, const double *sigma, const double *lo,
                                 const double *hi, const ppd_spec_mcmc_desc *desc, ppd_spec_mcmc_info *info, ppd_err *err);

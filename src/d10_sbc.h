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
       ppd_sbc_init(&s, &sd, D, N, &e);
       for (i = 0; i < M; i++) {
           draw_posterior(x[i], samples, logq);   // (N, D), (N)
           ppd_sbc_add(&s, theta_true + i*D, samples, &logq_true, logq, &e);
       }
       ppd_sbc_finish(&s, &e);                    // s.chi2_p[j], s.cov_marg, ...
       ppd_sbc_write_json(&s, names, "sbc.json", &e);
       ppd_sbc_free(&s);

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
PPD_API ppd_status ppd_sbc_init(ppd_sbc *s, const ppd_sbc_desc *desc, int D, int N, ppd_err *err);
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
PPD_API void       ppd_sbc_free(ppd_sbc *s);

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

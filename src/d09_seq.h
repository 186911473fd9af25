/* =========================================================================
   >>seq  sequential inference for one observation: truncated SNPE
   =========================================================================
   Truncated sequential NPE (Deistler, Goncalves & Macke 2022, TSNPE): for
   one observed x_o, round 1 is the amortised NPE of >>sbi on prior draws;
   every later round draws its simulations from the prior truncated to the
   current posterior's highest-probability region and retrains the whole
   pipeline (ppd_sbi_train, from scratch) on ALL simulations so far with the
   ordinary NPE loss. That loss stays valid because every proposal is the
   prior times an indicator that is 1 on the posterior's support: the mixture
   of the rounds' proposals is proportional to the prior there, so the
   optimum of the loss is still p(theta | x_o) (no importance weights, no
   leakage correction as in APT/SNPE-C).

   The truncation region of a round (ppd_seq_region) is the intersection of
     - the (1 - eps) HPR of q(theta | x_o): log q >= the eps-quantile of
       log q over n_samples posterior samples (eps 1e-4 as the paper);
     - the prior's support box (desc.sbi.lo/hi);
     - a whitened box around those samples: theta = mu + L u with mu, L L^T
       their mean and covariance, |u_j| <= (1 + margin) max |u_j| over the
       samples. It removes at most ~1/n_samples of q's mass from the HPR
       and is what makes the box sampler below possible.
   Sampling the truncated prior, per row (each row its own rng stream, so
   results do not depend on threads):
     PPD_SEQ_PRIOR  rejection from the prior: draw from desc.prior, keep
                    when inside the region. Exact; acceptance = the prior
                    mass of the region, tiny when the posterior is narrow.
     PPD_SEQ_BOX    uniform draws in the whitened box, kept when inside the
                    region and then with probability exp(log p - lp_max),
                    lp_max = the largest log prior over the posterior
                    samples (draws above it are kept and counted in
                    bound_exceeded). Needs the prior's density
                    (desc.prior_log_prob). Exact for a flat prior; for a
                    smooth prior on a small region the bound's slack is tiny.
     PPD_SEQ_AUTO   (default) the one with the higher acceptance in a pilot
                    of 4096 candidates each (PRIOR when no density is given).
   A row whose candidate budget runs out is a failed draw; the batch driver
   redraws it (at most 100 times), then fails with NO_SOLUTION.

   Example (the built-in simulator with Gaussian noise folded into sim):
     ppd_seq_desc sq; ppd_sbi_model m; ppd_seq_report rep;
     memset(&sq, 0, sizeof sq);
     sq.sbi = sd;                         (the >>sbi desc of every round, with lo/hi)
     sq.sim = my_noisy_sim; sq.sim_user_per_thread = works; sq.d = 9; sq.l = 1000;
     sq.n_rounds = 3; sq.n_per_round = 1000; sq.seed = 7; sq.n_threads = 2;
     ppd_seq_train(&m, x_obs, &sq, NULL, NULL, &rep, &err);

   Defaults (ppd_seq_desc, zero fields)
     n_rounds 0 -> 3 (< 0 is an error)  n_per_round required (>= 100)  n_first 0 -> n_per_round
     init_theta / init_x NULL -> round 1 simulated from the prior
     eps 0 -> 1e-4   n_samples 0 -> 20000   margin 0 -> 0.25   sampler 0 -> AUTO
     max_candidates 0 -> 1e6 per draw   prior NULL -> the paper prior (d = 9),
     prior_log_prob NULL -> ppd_prior_log_prob with the default prior, else none
     seed 0   n_threads 0 -> 1 (simulation and region sampling; training uses sbi.n_threads)
     sbi.flow_kind 0 (and sbi.flow.kind 0) -> PPD_SBI_FLOW_MAF: the spline
     flow's fixed tail box did not narrow to the test's posterior (~1e-6 of
     the prior's mass); sbi.checkpoint / resume are refused (a new model per round). */

/* log prior density of theta[0..d) (-inf or non-OK outside the support) */
typedef ppd_status (*ppd_prior_log_prob_fn)(void *user, const double *theta, int d, double *lp);

typedef enum ppd_seq_sampler { PPD_SEQ_AUTO = 0, PPD_SEQ_PRIOR = 1, PPD_SEQ_BOX = 2 } ppd_seq_sampler;

#define PPD_SEQ_MAX_ROUNDS 32

typedef struct ppd_seq_desc {
    ppd_sbi_desc sbi;                 /* every round's training (networks, prior box lo/hi, seed) */
    ppd_simulator_fn sim;             /* required: theta -> x (noise included) */
    void *sim_user;
    void *const *sim_user_per_thread; /* as ppd_batch_desc */
    int d, l;                         /* theta and x lengths (required) */
    ppd_prior_fn prior;               /* NULL -> ppd_prior_fn_default (d = 9) */
    void *prior_user;
    ppd_prior_log_prob_fn prior_log_prob;   /* the box sampler's density (see the defaults) */
    void *prior_lp_user;
    int n_rounds;
    long n_per_round, n_first;
    const float *init_theta, *init_x; /* (n_first, d), (n_first, l): round 1 given, not simulated */
    double eps;
    int n_samples;                    /* posterior samples per region */
    double margin;
    ppd_seq_sampler sampler;
    long max_candidates;
    uint64_t seed;                    /* row i (over all rounds) simulates from stream (seed, i) */
    int n_threads;
    ppd_logger logger;                /* messages per round, progress "tsnpe" (rounds) and "simulate" */
} ppd_seq_desc;

typedef struct ppd_seq_round {
    long n_new, n_total;              /* simulations drawn this round / trained on */
    int sampler;                      /* ppd_seq_sampler used (0 for round 1: the prior) */
    double threshold;                 /* log q threshold of the region that drew this round */
    double acceptance;                /* accepted / candidates of this round's draws */
    double prior_mass;                /* pilot estimate of the region's prior mass (NaN: not measured) */
    long bound_exceeded;              /* box sampler: draws with log p above lp_max */
    double val_logq;                  /* best validation log q of the round's flow */
} ppd_seq_round;

typedef struct ppd_seq_report {
    int n_rounds;
    long n_total;
    ppd_seq_round round[PPD_SEQ_MAX_ROUNDS];
} ppd_seq_report;

/* TSNPE for one observation x_o (desc.l floats): trains *m (destroy with
   ppd_sbi_destroy). theta_out / x_out (may be NULL) get all simulations
   (n_total = n_first + (n_rounds - 1) n_per_round rows), in row order.
   Errors: INVALID_ARG (rounds, budgets, sizes, missing sim), NOT_FINITE
   (x_o), SHAPE (default prior with d != 9), the >>sbi and batch errors. */
PPD_API ppd_status ppd_seq_train(ppd_sbi_model *m, const float *x_obs, const ppd_seq_desc *desc,
                                 float *theta_out, float *x_out, ppd_seq_report *rep, ppd_err *err);

/* The truncation region of model m at x_o (see above; log q is the mixture
   of an ensemble's flows, as sampled); borrows m, which
   must outlive it. */
typedef struct ppd_seq_region {
    const ppd_sbi_model *m;
    int d;
    float *ctx;                       /* (m->c) context of x_o */
    double thr;                       /* log q threshold */
    double *mu, *L, *half;            /* whitened box: mu (d), L (d x d lower), half-widths (d) */
    double lp_max;                    /* box sampler bound (NaN without a density) */
    double box_log_vol;               /* log volume of the whitened box */
    ppd_allocator allocator;
} ppd_seq_region;
PPD_API ppd_status ppd_seq_region_init(ppd_seq_region *g, const ppd_sbi_model *m, const float *x_obs, double eps,
                                       int n_samples, double margin, ppd_prior_log_prob_fn prior_lp, void *lp_user,
                                       ppd_rng *rng, int n_threads, ppd_err *err);
/* in[i] = 1 iff theta row i lies in the region; lq (may be NULL) gets log q
   for rows inside the support and the whitened box (-inf for the others). */
PPD_API ppd_status ppd_seq_region_contains(const ppd_seq_region *g, int n, const float *theta, int *in, float *lq,
                                           int n_threads, ppd_err *err);
PPD_API void       ppd_seq_region_destroy(ppd_seq_region *g);

/* =========================================================================
   >>flow  conditional masked autoregressive flow (MAF of MADE blocks)
   =========================================================================
   q(theta | c): a density over D parameters given a C-dim context (the
   encoded spectrum, or x itself). Refs: Papamakarios, Pavlakou & Murray 2017
   (MAF); Germain, Gregor, Murray & Larochelle 2015 (MADE); the sbi
   `posterior_nn("maf")` / nflows layout (Greenberg et al. 2019, Tejero-Cantero
   et al. 2020) that the paper used.

   Data -> noise, per MADE block t = 1..T (sbi build_maf):
     u  = (T(theta) - m_y) / s_y                 prior transform T (below), z-scored
     g  = tanh(Wc c + bc)                        context through its own layer
     h0 = tanh(M0(W0) u + b0 + g)                masked input layer
     hl = tanh(Ml(Wl) h(l-1) + bl), l = 1..L     masked hidden layers
     (a_i, t_i) = Mf(Wf) hL + bf                 2 outputs per feature
     z_i = (softplus(a_i) + 1e-3) u_i + t_i,  then a fixed random permutation
   log q = log N(z; 0, I) + sum log scale - sum_j log s_y,j + log|T'(theta)|.
   Context c is z-scored by its own statistics (not part of the density).

   kind = PPD_FLOW_NSF (Durkan, Bekasov, Murray & Papamakarios 2019, "Neural
   spline flows"; the autoregressive `nsf` of sbi/nflows): the same MADE
   blocks emit P = 3K - 1 outputs per feature (K widths, K heights, K - 1
   interior knot derivatives; Wf rows i P .. i P + P - 1 for feature i) and
   z_i = g_i(u_i) is a monotone rational-quadratic spline (Gregory &
   Delbourgo 1982) on [-B, B], the identity outside (linear tails, slope 1
   at +-B so g is C1). u beyond +-B can only be shifted, not reshaped, and
   the noise beyond +-B maps to u on the marginal z-score scale. B = 5, not
   sbi's 3: in the prior's logit space a posterior piled against a box edge
   sits at |u| ~ 2.5-4, outside [-3, 3] (sbi/toy_edge's observation B:
   W1/sd 0.39-0.66 at B = 3, 0.10-0.20 at B = 5, 3 seeds), and beyond 5
   lies 6e-7 of the noise (0.27% beyond 3).

   First-feature fix (default): nflows' hidden degrees are 1..D-1, so feature
   1 of each block gets a context-free affine map (nflows PR #85). Here hidden
   degrees are 0..D-1 ((k mod D)); degree-0 units see only the context, and
   feature 1's scale/shift depend on it. `paper_exact = 1` restores the
   nflows degrees (k mod max(1,D-1)) + min(1,D-1). Hidden units are stored
   sorted by degree (a relabelling): every mask row is then a prefix, which
   the kernels exploit (masked weights are stored as exact zeros, get zero
   gradient and stay zero under Adam).

   Sampling inverts each block degree by degree: the outputs of
   feature i need only units of degree < i, so each hidden unit is computed
   once: one masked pass per block instead of D full passes.

   Layout: all weights in one float block `params` (grads, Adam m/v alike),
   per block [Wc (H,C) | bc (H) | W0 (H,D) | b0 (H) | Wl (H,H) x L | bl (H) x L
   | Wf (2D,H) | bf (2D)]; Wf rows 0..D-1 are the raw scales, D..2D-1 shifts.
   Weight init as torch nn.Linear: U(-1/sqrt(fan_in), +1/sqrt(fan_in)).

   Example (10 lines):
     ppd_flow f; ppd_flow_desc fd; ppd_flow_train_desc td; ppd_rng r; ppd_err err;
     float ctx_o[9], smp[1000 * 9], lp[1000];
     memset(&fd, 0, sizeof fd); fd.d = 9; fd.c = 9; fd.seed = 1;   // 3 x (80, 80, 80)
     ppd_flow_create(&f, &fd, &err);
     memset(&td, 0, sizeof td);                                   // sbi's recipe
     ppd_flow_fit(&f, &td, n, theta, ctx, NULL, &err);            // theta (n,9), ctx (n,9)
     ppd_rng_seed(&r, 7, 0);
     ppd_flow_sample(&f, ctx_o, 1000, &r, NULL, smp, lp, NULL, 1, &err);
     ppd_flow_log_prob1(&f, 1000, smp, ctx_o, lp, 1, &err);       // log q(theta | ctx_o)
     ppd_flow_destroy(&f);

   Shapes: theta (n, d) row-major, contexts (n, c) (or one (c) for the
   *1 / sample variants), log-probs (n), natural log, theta's own units.

   Defaults (zero fields)               ppd_flow_desc
     field         default  note
     n_transforms  3        MADE blocks (paper)
     n_hidden      80       units per hidden layer (paper)
     n_layers      2        H->H layers after the input layer: 3 tanh layers in
                            all, as sbi/nflows num_blocks = 2 (bench finding 8)
     paper_exact   0        1: nflows degrees (feature 1 context-free)
     seed          0        weights (torch nn.Linear init) and permutations
     kind          0        PPD_FLOW_MAF; PPD_FLOW_NSF: spline blocks
     n_bins        10       NSF bins K (sbi's num_bins)
     tail_bound    5        NSF spline interval [-B, B] (sbi: 3; see above)
   Defaults                             ppd_flow_train_desc
     lr 5e-4   batch 128   val_frac 0.1   patience 20   max_epochs 100000
     clip 5 (global norm, torch clip_grad_norm_; < 0: off)   n_threads 1
     Adam betas 0.9/0.999, eps 1e-8 (torch)   lr_cosine 0 (constant lr, sbi)
   Validation: the whole validation split, deterministically, every epoch
   (sbi samples it with drop_last); best weights restored at the end.
   Speed (build/bench_flow, paper flow, batch 128, 2-core AMD EPYC; docs/networks.md): training
   ~110k samples per CPU-second at 1 thread (torch 1.13 tuned: ~43k);
   sampling by degree-wise inversion ~15x torch's D-pass inversion.
   The NSF at the same sizes: ~0.25x the MAF's training, log_prob and
   sampling rates (its output layer is 14.5x wider; docs/networks.md).
   batch 128: between sbi <= 0.22's 50 and >= 0.23's 200; the bench size.   */

/* Prior support transform (Papamakarios et al. 2019 "Sequential neural
   likelihood" §4 and sbi's `process_prior`/`biject_to`, which map bounded
   priors to R before the flow): each parameter j has a family
   (ppd_prior_kind) and the flow models y_j = T_j(theta_j) in R:
     box      [lo, hi]       y = logit((theta - lo) / (hi - lo))
     logbox   [lo, hi], lo>0 y = logit((ln theta - ln lo) / (ln hi - ln lo))
     positive theta > 0      y = ln theta
     gaussian / unbounded    y = theta
   z-scoring then acts on y; log q(theta) = log q_y(y) + sum_j log|dy_j/dtheta_j|
   is an exact density on the support (zero, log q = -inf, outside it), and
   samples are mapped back by T^-1, so no mass leaks past a box and no
   rejection is needed; a posterior piled against an edge is a smooth tail in
   y. The unit fraction p of a box is clamped to [1e-7, 1 - 1e-7] (|y| <= 16.1)
   so a theta exactly on an edge stays finite.                             */


typedef enum ppd_prior_kind {
    PPD_PRIOR_UNBOUNDED = 0,   /* identity (the zero default) */
    PPD_PRIOR_BOX = 1,         /* uniform on [lo, hi]: logit of the box */
    PPD_PRIOR_LOGBOX = 2,      /* log-uniform on [lo, hi], 0 < lo: logit of the log box */
    PPD_PRIOR_POSITIVE = 3,    /* (0, inf): log */
    PPD_PRIOR_GAUSSIAN = 4     /* unbounded, declared Gaussian: identity */
} ppd_prior_kind;
#define PPD_PRIOR_NKIND 5
/* "unbounded", "box", "logbox", "positive", "gaussian" (NULL if out of range) */
PPD_API const char *ppd_prior_kind_name(int kind);

/* The transform of each MADE block (ppd_flow_desc.kind). */
typedef enum ppd_flow_kind {
    PPD_FLOW_MAF = 0,   /* affine z_i = s_i u_i + t_i (the zero default; the paper's flow) */
    PPD_FLOW_NSF = 1    /* monotone rational-quadratic spline per feature, linear tails */
} ppd_flow_kind;
#define PPD_FLOW_NKIND 2
/* "maf", "nsf" (NULL if out of range) */
PPD_API const char *ppd_flow_kind_name(int kind);

typedef struct ppd_flow_desc {
    int d;                 /* parameter dimension D >= 1 (required) */
    int c;                 /* context dimension C >= 0 */
    int n_transforms;      /* MADE blocks T; 0 -> 3 */
    int n_hidden;          /* units per hidden layer H; 0 -> 80 */
    int n_layers;          /* H->H hidden layers per MADE L; 0 -> 2; -1 -> none */
    int paper_exact;       /* 1: nflows degrees (feature 1 context-free) */
    uint64_t seed;         /* weights and permutations */
    const int *prior_kind; /* (d) ppd_prior_kind per parameter; NULL: all unbounded */
    const double *prior_lo, *prior_hi; /* (d) box/logbox bounds (others ignore them) */
    ppd_allocator allocator;
    int kind;              /* ppd_flow_kind; 0 = MAF */
    int n_bins;            /* NSF: spline bins K, 2..64; 0 -> 10 */
    double tail_bound;     /* NSF: the spline lives on [-B, B] of the z-scored
                              input, identity outside; 0 -> 5 */
} ppd_flow_desc;

struct ppd__team;
typedef struct ppd_flow {
    int d, c, nt, h, nl, paper_exact;
    int kind, nb;                    /* ppd_flow_kind; NSF bins K */
    int npf;                         /* MADE outputs per feature: 2 (MAF), 3K - 1 (NSF) */
    double tb;                       /* NSF tail bound B */
    size_t n_params, block_size;     /* floats in all blocks, in one block */
    float *params, *grads;           /* (n_params) each */
    float *theta_mean, *theta_std;   /* (d) z-score statistics */
    float *ctx_mean, *ctx_std;       /* (c) */
    int   *perm;                     /* (nt, d): block output k = z[perm[k]] */
    int   *deg;                      /* (h) hidden degrees, nondecreasing */
    int   *len_in, *len_h, *len_out; /* mask prefix lengths: (h), (h), (npf d) */
    int   *grp;                      /* (d + 2): units of degree g are [grp[g], grp[g+1]) */
    int   *pk;                       /* (d) ppd_prior_kind of each parameter */
    double *plo, *phi;               /* (d) prior bounds (box / logbox) */
    int   has_tf;                    /* any parameter not unbounded */
    size_t off_wc, off_bc, off_w0, off_b0, off_wh, off_bh, off_wf, off_bf;
    ppd_allocator allocator;
    struct ppd__team *team;          /* private, (2): measured speed of 1 vs n threads in
                                        log_prob / sampling (never changes a result) */
} ppd_flow;

/* Prior support for rejection (any part may be unset). Box: lo[j] <= theta_j
   <= hi[j] (NULL: unbounded); callback returns nonzero for inside.
   max_draws: total proposal budget (0 -> 1000 n + 100000); if the budget is
   spent before n samples are accepted -> PPD_ERR_OUT_OF_PRIOR. */
typedef struct ppd_flow_support {
    const double *lo, *hi;
    int (*inside)(void *user, const float *theta, int d);
    void *user;
    long max_draws;
} ppd_flow_support;

typedef struct ppd_flow_sample_info {
    long drawn, accepted;
    double acceptance;               /* accepted / drawn */
} ppd_flow_sample_info;

PPD_API ppd_status ppd_flow_create(ppd_flow *f, const ppd_flow_desc *desc, ppd_err *err);
PPD_API void       ppd_flow_destroy(ppd_flow *f);
/* Sets the z-score statistics from n rows (unbiased std, floors 1e-14 theta
   and 1e-7 context as sbi). ctx may be NULL when c == 0. Non-finite rows are
   skipped. */
PPD_API ppd_status ppd_flow_set_zscore(ppd_flow *f, int n, const float *theta, const float *ctx, ppd_err *err);
/* log q(theta_i | ctx_i) for n rows; theta (n,d), ctx (n,c), lp (n).
   Chunks of 256 rows are spread over up to n_threads: 1 or n, whichever ran
   faster in this flow's recent calls (results do not depend on it). */
PPD_API ppd_status ppd_flow_log_prob(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                     float *lp, int n_threads, ppd_err *err);
/* log q(theta_i | ctx) for n rows sharing one context ctx (c). */
PPD_API ppd_status ppd_flow_log_prob1(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                      float *lp, int n_threads, ppd_err *err);
/* Data -> noise: z (n,d) and log|det dz/dtheta| (n) (standardiser included). */
PPD_API ppd_status ppd_flow_forward(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                    float *z, float *logdet, ppd_err *err);
/* Noise -> data, degree-wise: theta (n,d), logdet = log|det dtheta/dz| (n, may be NULL). */
PPD_API ppd_status ppd_flow_inverse(const ppd_flow *f, int n, const float *z, const float *ctx,
                                    float *theta, float *logdet, ppd_err *err);
/* n samples of q(. | ctx) for one context (c floats), rejecting outside
   `sup` (NULL: no support). out (n,d); lp (n) log q of each sample (may be
   NULL; not renormalised for truncation); info may be NULL. */
PPD_API ppd_status ppd_flow_sample(const ppd_flow *f, const float *ctx, int n, ppd_rng *rng,
                                   const ppd_flow_support *sup, float *out, float *lp,
                                   ppd_flow_sample_info *info, int n_threads, ppd_err *err);
/* log q and its gradient d log q / d theta (n,d) for n rows with one context
   (the flow's own fused backward pass; used by the MAP refinement). */
PPD_API ppd_status ppd_flow_grad_theta(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                       float *lp, float *dlp, ppd_err *err);
/* Mean negative log-likelihood over n rows (per-row contexts) and its
   gradient, written (not accumulated) to f->grads. */
PPD_API ppd_status ppd_flow_loss_grad(ppd_flow *f, int n, const float *theta, const float *ctx,
                                      float *loss, int n_threads, ppd_err *err);
/* As ppd_flow_loss_grad, and dctx (n,c) gets d loss / d ctx_i (raw context
   units, through the z-score): the gradient an embedding net trained
   jointly with the flow back-propagates (>>emb). Needs c >= 1. */
PPD_API ppd_status ppd_flow_loss_grad_ctx(ppd_flow *f, int n, const float *theta, const float *ctx,
                                          float *loss, float *dctx, int n_threads, ppd_err *err);
/* Versioned binary image of the whole flow (config, stats, perms, weights). */
PPD_API ppd_status ppd_flow_serialize(const ppd_flow *f, struct ppd_buf *b);
PPD_API ppd_status ppd_flow_deserialize(ppd_flow *f, struct ppd_rd *r, const ppd_allocator *a, ppd_err *err);
/* The support of a declared prior for d parameters, checked against the data:
   kind (d) NULL -> box for all if lo/hi are given, else unbounded for all.
   Writes kind_out (d) and the support [lo_out, hi_out] (d; +-inf where
   unbounded, 0 below a positive one). Every finite row of theta (n,d) must
   lie in it: else PPD_ERR_OUT_OF_PRIOR naming the row and parameter (a box
   narrower than the simulations is a mistake, never silently accepted). */
PPD_API ppd_status ppd_prior_resolve(int d, const int *kind, const double *lo, const double *hi, int n,
                                     const float *theta, int *kind_out, double *lo_out, double *hi_out, ppd_err *err);
/* Nonzero if theta (d) lies in the support of the flow's prior transform
   (box: lo <= theta <= hi; positive: > 0; finite). */
PPD_API int        ppd_flow_in_support(const ppd_flow *f, const float *theta);
/* y = T(theta) for n rows (n,d) and, if ljac is non-NULL, sum_j log|dy_j/dtheta_j|
   per row; rows outside the support -> PPD_ERR_OUT_OF_PRIOR naming the row. */
PPD_API ppd_status ppd_flow_to_unconstrained(const ppd_flow *f, int n, const float *theta, float *y,
                                             float *ljac, ppd_err *err);
/* Nonzero (unmasked) weights of one block's input / hidden / output layers,
   for mask checks: paper_exact at D = 9, H = 80 gives 360 / 3600 / 720. */
PPD_API void       ppd_flow_mask_counts(const ppd_flow *f, long *n_in, long *n_hidden, long *n_out);

/* --- training: maximum likelihood, Adam, early stopping (sbi train()) --- */
typedef struct ppd_flow_trainer ppd_flow_trainer;
typedef struct ppd_flow_train_desc {
    float lr;              /* 0 -> 5e-4 */
    int   batch;           /* 0 -> 128 (drop_last; one batch if fewer rows) */
    float val_frac;        /* 0 -> 0.1; rows are split once by `seed` */
    int   patience;        /* epochs without val improvement; 0 -> 20 */
    int   max_epochs;      /* 0 -> 100000 */
    float clip;            /* global grad-norm clip; 0 -> 5, < 0 off */
    int   n_threads;       /* 0 -> 1; the batch is split in fixed chunks */
    uint64_t seed;         /* split + shuffles */
    int   keep_zscore;     /* 1: do not recompute f's z-score stats from the train split */
    int   lr_cosine;       /* 1: lr follows a cosine from lr to lr/100 over max_epochs
                              (not in sbi; sharpens the end of a capped run) */
    ppd_logger logger;     /* progress per epoch: "flow" done/max_epochs */
    /* Called after every epoch (e.g. to write a checkpoint with
       ppd_flow_trainer_save); nonzero return stops training cleanly
       (tr->stopped = 1). The same hook as ppd_enc_train_desc's. */
    int  (*on_epoch)(void *user, const ppd_flow_trainer *tr);
    void  *user;
} ppd_flow_train_desc;

/* The whole trainer state: serialise it (ppd_flow_trainer_save) after any
   epoch and load it into a trainer initialised on the same data to resume
   bit-for-bit. Data pointers are borrowed. */
struct ppd_flow_trainer {
    ppd_flow_train_desc d; /* filled */
    ppd_flow *flow;
    const float *theta, *ctx;
    int n, n_train, n_val;
    int *idx;              /* (n): first n_train train rows (shuffled each epoch), then val */
    float *m, *v;          /* Adam moments (n_params) */
    ppd_adam adam;         /* the optimiser over m, v (adam.t: steps taken) */
    float *best;           /* best weights (n_params) */
    double best_val;       /* best mean validation log q */
    int best_epoch, epoch, bad_epochs, done;
    int stopped;           /* 1 after on_epoch asked to stop */
    double last_train, last_val; /* mean train / val log q of the last epoch */
    ppd_rng rng;
    float *bth, *bcx;      /* batch gather buffers */
    float *vth, *vcx;      /* validation rows, gathered once */
    void  *ws;             /* private per-thread workspace */
};

/* Split n rows, set z-scores from the train split (unless keep_zscore). */
PPD_API ppd_status ppd_flow_trainer_create(ppd_flow_trainer *tr, ppd_flow *f, const ppd_flow_train_desc *desc,
                                         int n, const float *theta, const float *ctx, ppd_err *err);
/* One epoch + validation + early-stopping bookkeeping; sets tr->done when
   patience runs out or max_epochs is reached. Non-finite loss/grad ->
   PPD_ERR_NOT_FINITE naming epoch and step (weights left at the last good step). */
PPD_API ppd_status ppd_flow_trainer_epoch(ppd_flow_trainer *tr, ppd_err *err);
/* Epochs until done or stopped by on_epoch: the one training loop
   (ppd_flow_fit and ppd_sbi_train_flow use it). Errors as for _epoch. */
PPD_API ppd_status ppd_flow_trainer_run(ppd_flow_trainer *tr, ppd_err *err);
/* Copy the best weights into the flow. */
PPD_API void       ppd_flow_trainer_restore_best(ppd_flow_trainer *tr);
PPD_API ppd_status ppd_flow_trainer_save(const ppd_flow_trainer *tr, struct ppd_buf *b);
PPD_API ppd_status ppd_flow_trainer_load(ppd_flow_trainer *tr, struct ppd_rd *r, ppd_err *err);
PPD_API void       ppd_flow_trainer_destroy(ppd_flow_trainer *tr);
/* init + run + restore_best. */
PPD_API ppd_status ppd_flow_fit(ppd_flow *f, const ppd_flow_train_desc *desc, int n, const float *theta,
                                const float *ctx, ppd_flow_trainer *state_out, ppd_err *err);

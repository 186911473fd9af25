/* =========================================================================
   >>sbi  the pipeline: dataset -> encoder -> flow -> posterior, MAP
   =========================================================================
   Neural posterior estimation in one round (Greenberg, Nonnenmacher & Macke
   2019; Papamakarios & Murray 2016; the `sbi` package, Tejero-Cantero et al.
   2020), as the paper ran it: simulations (theta, x) -> a Spender encoder
   s = E(x) trained by regression (>>enc) -> a conditional flow q(theta | s)
   trained by maximum likelihood on the encoder outputs (>>flow; the paper's
   MAF, or by default an ensemble of spline flows, PPD_SBI_DEFAULT_*) -> one
   model file. Works for any D (parameters) and L (spectrum length) from the data.

   Training is four steps, each a public function usable alone, which
   ppd_sbi_train runs in order:
     1. ppd_sbi_split: rows with NaN/Inf dropped (counted); a seeded
        permutation holds out test_frac (15%) as the test/SBC set (indices
        saved in the model); the rest come back as the training rows.
     2. ppd_sbi_train_encoder: the encoder on the training rows, with its own
        80/20 split (>>enc).
     3. ppd_sbi_context: the flow's contexts, one encoder pass.
     4. ppd_sbi_train_flow: the flow on (theta, context) with its own 90/10
        split (>>flow).
   Overfitting: the encoder's train and validation losses are compared and a
   warning is logged when val > 1.25 train (the context would then be
   sharper on training spectra than on new ones); flow_rows = 1 trains the
   flow only on the encoder's validation rows. no_encoder = 1: the flow's
   context is x itself (low-dimensional x).

   Your own data (embed): for x that is not a spectrum but too long or too
   redundant to be the context as it is (many noisy or uninformative
   values), desc.embed names an MLP or small 1-D CNN e (>>emb, e.g.
   ppd_emb_parse("mlp:64,64", &desc.embed, &err)); the flow is q(theta |
   e(x)), and e and the flow are trained together by maximum likelihood
   (step 4 runs ppd_emb_flow_fit on the rows' x; no encoder, no step 2),
   the sbi package's embedding_net. The net is saved in the model file
   (version 2; files without one stay version 1) and every inference call
   (context, sampling, log_prob, MAP, SBC) runs x through it.

   Prior (declared, never guessed from the data): a family per parameter
   (prior_kind, ppd_prior_kind; NULL -> box for all when lo/hi are given,
   else unbounded) with the box [lo, hi]; every training theta must lie in
   it (else PPD_ERR_OUT_OF_PRIOR). By default the flow models the parameters
   in the prior's unconstrained space (>>flow prior transform: logit of each
   box), so its samples never leave the box, log q is an exact density on
   it, and posteriors piled at an edge are representable -- no rejection.
   prior_transform = -1 trains on raw theta instead (the earlier layout);
   truncate = 1 then rejects samples outside the box (the rejection sampler
   of the sbi package; log_prob -inf outside, not renormalised).
   Ensembles (n_flows = K > 1): K flows, each initialised and split into
   train/validation rows by its own seed (derived from desc.seed; member 0
   is the single flow of K = 1), trained on the same contexts, and mixed with
   equal weights (Lakshminarayanan et al. 2017; Hermans et al. 2022 on
   ensembles against NPE over-confidence): q = (1/K) sum_k q_k. Sampling
   draws each sample's member from the rng; log_prob, MAP, SBC use the
   mixture. The members train in parallel, one per thread, each
   single-threaded, in lockstep epochs (the checkpoint holds all K
   trainers), so the result does not depend on n_threads. With truncate = 1
   each member is truncated by itself. Not with an embedding net.
   MAP: the best of n posterior samples by log q (the paper's
   method), optionally refined by projected gradient ascent on log q.
   SBC: ppd_sbi_sbc samples every test case, ranks the truth and feeds the
   >>sbc accumulator, the same rule for the box as the sampler.
   Threads: every inference call takes n_threads (0 -> 1); a model is
   read-only after training and can be shared between threads. The values
   one call returns do not depend on n_threads; the state it leaves the rng
   in does (the sampler draws noise in batches of 256 x n_threads), so a
   sequence of calls on one rng is reproducible at a fixed thread count.

   Example:
     ppd_dataset ds = { n, 9, 4000, theta, x };
     ppd_sbi_desc sd; ppd_sbi_model m; ppd_rng r; float smp[1000 * 9], map[9];
     memset(&sd, 0, sizeof sd); sd.seed = 1;
     sd.enc.filters[0] = 32; sd.enc.filters[1] = 64; sd.enc.filters[2] = 128;
     ppd_sbi_train(&m, &ds, &sd, NULL, &err);
     ppd_sbi_save(&m, "model.ppd", &err);
     ppd_rng_seed(&r, 2, 0);
     ppd_sbi_posterior_sample(&m, x_obs, 1000, &r, smp, NULL, NULL, 2, &err);
     ppd_sbi_map(&m, x_obs, 10000, 0, &r, map, NULL, 2, &err);
     ppd_sbi_destroy(&m);

   Defaults (ppd_sbi_desc, zero fields)
     test_frac 0.15 (< 0: none)   seed 0   n_threads 1 (training)   no_encoder 0
     enc / enc_train: >>enc defaults (n_in = L, n_latent = D set here)
     flow / flow_train: >>flow defaults (d = D, c = D, L or embed.n_out set here),
       except n_transforms 0 -> PPD_SBI_DEFAULT_TRANSFORMS and kind from flow_kind
     flow_kind 0 -> PPD_SBI_DEFAULT_FLOW_KIND (nsf)
     prior_kind NULL -> box if lo/hi given, else unbounded   prior_transform 0 -> on
     truncate 0 -> no rejection (1 -> reject outside the box)   flow_rows 0 -> all non-test rows
     ctx_noise 0 -> clean contexts   embed.kind 0 -> no embedding net
     n_flows 0 -> PPD_SBI_DEFAULT_FLOWS (1 with an embedding net), at most PPD_SBI_MAX_FLOWS.     */

typedef struct ppd_dataset {
    int n, d, l;
    const float *theta;    /* (n,d) */
    const float *x;        /* (n,l) */
} ppd_dataset;

#define PPD_SBI_NAME 48
/* Defaults chosen by held-out SBC on the built-in simulator (docs/calibration.md):
   an ensemble of 3 rational-quadratic spline flows (>>flow PPD_FLOW_NSF) of
   3 blocks each. flow_kind picks the family: */
#define PPD_SBI_DEFAULT_FLOWS 3      /* ensemble size when n_flows = 0 */
#define PPD_SBI_DEFAULT_TRANSFORMS 3 /* flow.n_transforms when 0 */
#define PPD_SBI_DEFAULT_FLOW_KIND PPD_FLOW_NSF   /* the flow family when flow_kind = 0 */
#define PPD_SBI_FLOW_MAF 1           /* flow_kind: affine MADE blocks (the paper's MAF) */
#define PPD_SBI_FLOW_NSF 2           /* flow_kind: spline blocks */
#define PPD_SBI_MAX_FLOWS 64

typedef struct ppd_sbi_desc {
    int   no_encoder;            /* 1: flow context = x */
    float test_frac;             /* 0 -> 0.15; < 0 -> no test split */
    uint64_t seed;
    int   n_threads;             /* 0 -> 1 (encoder and flow) */
    int   flow_rows;             /* 0 all non-test rows; 1 encoder-validation rows only */
    float ctx_noise;             /* > 0: add N(0, (ctx_noise * sd_j)^2) once to context column j of the
                                    flow's rows (sd_j over those rows) -- a regulariser against
                                    the flow's over-confidence; 0 off (the default) */
    ppd_enc_desc enc;            /* n_in, n_latent filled from the data */
    ppd_enc_train_desc enc_train;
    ppd_flow_desc flow;          /* d, c filled from the data */
    ppd_flow_train_desc flow_train;
    const char *const *names;    /* (d) optional parameter names */
    const char *const *units;    /* (d) optional units */
    const double *lo, *hi;       /* (d) prior box (box / logbox parameters) */
    const int *prior_kind;       /* (d) ppd_prior_kind; NULL: box if lo/hi given, else unbounded */
    int   prior_transform;       /* 0: flow in the prior's unconstrained space; -1: raw theta */
    int   truncate;              /* 1: reject samples outside the box; 0 / -1: never (default) */
    const float *vgrid;          /* (l) velocity grid (km/s), optional */
    const char *meta;            /* dataset description text (meta.json), optional, stored verbatim */
    ppd_logger logger;
    /* Checkpoint/resume: with `checkpoint` set, the whole training state
       (encoder trainer during stage 0; trained encoder + flow trainer during
       stage 1; all K flow trainers of an ensemble) is written atomically
       after every epoch as a "CKPT" blob. resume = 1 continues from it (if
       it exists) bit-for-bit as if never interrupted; it must come from the
       same data and desc (a different encoder flag or K is refused). stop_after_epochs
       > 0 stops after that many epochs of this call (encoder + flow) with
       PPD_ERR_MAX_STEPS, leaving the checkpoint (tests; a kill does the same). */
    const char *checkpoint;
    int   resume;
    int   stop_after_epochs;
    /* kind != PPD_EMB_NONE: the flow's context is e(x), an embedding net
       (>>emb) trained jointly with the flow, instead of the encoder (n_in
       set here, n_out 0 -> 2 D; checkpoints as stage 2; no ctx_noise, flow_rows) */
    ppd_emb_desc embed;
    int   n_flows;               /* ensemble size K; 0 -> PPD_SBI_DEFAULT_FLOWS */
    int   flow_kind;             /* 0 -> PPD_SBI_DEFAULT_FLOW_KIND; PPD_SBI_FLOW_MAF / _NSF; a nonzero flow.kind wins */
} ppd_sbi_desc;

typedef struct ppd_sbi_report {
    int n_rows, n_dropped, n_test, n_used;
    int enc_epochs, enc_best_epoch;
    double enc_train_loss, enc_val_loss;
    int flow_epochs, flow_best_epoch;
    double flow_best_val;        /* mean validation log q */
} ppd_sbi_report;

typedef struct ppd_sbi_model {
    int d, l, c;                 /* parameters, x length, flow context */
    int has_encoder;
    int truncate;
    char (*names)[PPD_SBI_NAME], (*units)[PPD_SBI_NAME];
    double *lo, *hi;             /* (d) prior support (+-inf where unbounded); kinds in flow.pk */
    float *vgrid;                /* (l) or NULL */
    char *meta;                  /* or NULL */
    uint64_t seed;
    int n_test;
    int *test_idx;               /* (n_test) rows of the input dataset held out */
    ppd_enc enc;
    ppd_flow flow;
    ppd_allocator allocator;
    int has_embed;               /* the context is emb(x) (then c = emb.d.n_out) */
    ppd_emb emb;
    int n_flows;                 /* ensemble size K (0 read as 1): flow, then ens[0 .. K-2] */
    ppd_flow *ens;               /* (n_flows - 1) further members, or NULL */
} ppd_sbi_model;

PPD_API ppd_status ppd_sbi_train(ppd_sbi_model *m, const ppd_dataset *ds, const ppd_sbi_desc *desc,
                                 ppd_sbi_report *rep, ppd_err *err);
PPD_API void       ppd_sbi_destroy(ppd_sbi_model *m);
/* Model file: ppd_io_save_blob kind "MODL" over ppd_sbi_serialize, written
   as the oldest format version that holds the model: 1 (one flow), 2 (an
   embedding net), 3 (an ensemble of K > 1 flows, all K stored); every
   version up to 3 loads, a newer one is refused with PPD_ERR_VERSION. */
PPD_API ppd_status ppd_sbi_serialize(const ppd_sbi_model *m, ppd_buf *b);
PPD_API ppd_status ppd_sbi_deserialize(ppd_sbi_model *m, ppd_rd *r, const ppd_allocator *a, ppd_err *err);
PPD_API ppd_status ppd_sbi_save(const ppd_sbi_model *m, const char *path, ppd_err *err);
PPD_API ppd_status ppd_sbi_load(ppd_sbi_model *m, const char *path, const ppd_allocator *a, ppd_err *err);
/* The meta.json text (dataset description: grid, normalisation, observation
   model) behind path: a file ending in ".json", a dataset directory holding
   meta.json, or a model file (the meta stored at training). *meta gets a
   NUL-terminated copy (free with ppd_free(NULL, *meta)). Errors: IO (no such
   file, naming it), FORMAT / VERSION / CHECKSUM when path is neither of the
   three, INVALID_ARG for a model that stores no meta.json. */
PPD_API ppd_status ppd_sbi_read_meta(const char *path, char **meta, ppd_err *err);
/* --- training, step by step (ppd_sbi_train = split, train_encoder,
   context, train_flow). Each step takes the same desc; checkpoint/resume
   work per step too. --- */
/* Training rows after the split (owned; free with ppd_sbi_rows_free). */
typedef struct ppd_sbi_rows {
    int n, d, l;
    float *theta;                /* (n,d) */
    float *x;                    /* (n,l) */
    ppd_allocator allocator;
} ppd_sbi_rows;
/* Step 1: initialise m (metadata, prior box, test split; no networks yet)
   and copy the training rows into *train. On failure m and train are
   freed. rep (may be NULL) gets n_rows, n_dropped, n_test, n_used. */
PPD_API ppd_status ppd_sbi_split(ppd_sbi_model *m, const ppd_dataset *ds, const ppd_sbi_desc *desc,
                                 ppd_sbi_rows *train, ppd_sbi_report *rep, ppd_err *err);
PPD_API void       ppd_sbi_rows_free(ppd_sbi_rows *rows);
/* Step 2: create and train m's encoder on the rows (desc.enc, enc_train;
   a user on_epoch hook in enc_train is chained before the checkpoint). */
PPD_API ppd_status ppd_sbi_train_encoder(ppd_sbi_model *m, const ppd_sbi_rows *train, const ppd_sbi_desc *desc,
                                         ppd_sbi_report *rep, ppd_err *err);
/* Step 4: create and train m's flow on the rows' theta and the contexts
   ctx (train->n, m->c) from step 3 (ppd_sbi_context, or x itself). With
   desc.embed set, ctx is ignored: the embedding net and the flow are
   created and trained jointly on the rows' x. */
PPD_API ppd_status ppd_sbi_train_flow(ppd_sbi_model *m, const ppd_sbi_rows *train, const float *ctx,
                                      const ppd_sbi_desc *desc, ppd_sbi_report *rep, ppd_err *err);

/* --- inference: n_threads per call (0 -> 1) --- */
/* Step 3 / flow context for k spectra x (k,l) -> ctx (k,c) (encoder output or x). */
PPD_API ppd_status ppd_sbi_context(const ppd_sbi_model *m, int k, const float *x, float *ctx, int n_threads, ppd_err *err);
/* The encoder's point estimate of theta for k spectra -> theta_hat (k,d),
   in parameter units. PPD_ERR_INVALID_ARG for a model without encoder. */
PPD_API ppd_status ppd_sbi_predict(const ppd_sbi_model *m, int k, const float *x, float *theta_hat, int n_threads, ppd_err *err);
/* n samples of p(theta | x) for one spectrum x (l) -> out (n,d), truncated
   to the support; lp (n, may be NULL) gets log q of each sample as
   ppd_sbi_log_prob computes it (one encoder pass for both). info (may be
   NULL) gets the acceptance rate. */
PPD_API ppd_status ppd_sbi_posterior_sample(const ppd_sbi_model *m, const float *x, int n, ppd_rng *rng,
                                            float *out, float *lp, ppd_flow_sample_info *info, int n_threads, ppd_err *err);
/* log q(theta_i | x) for n rows, -inf outside the support. */
PPD_API ppd_status ppd_sbi_log_prob(const ppd_sbi_model *m, const float *x, int n, const float *theta,
                                    float *lp, int n_threads, ppd_err *err);
/* MAP: best of n_samples (0 -> 10000) posterior samples by log q, then
   `refine` (0: none) projected gradient-ascent steps on log q (Adam, step
   0.01 theta_std), keeping the best point seen. theta (d), lp may be NULL. */
PPD_API ppd_status ppd_sbi_map(const ppd_sbi_model *m, const float *x, int n_samples, int refine,
                               ppd_rng *rng, float *theta, float *lp, int n_threads, ppd_err *err);

/* --- simulation-based calibration of the model over a test set --- */
typedef struct ppd_sbi_sbc_desc {
    int      n_samples;          /* posterior samples per case; 0 -> 1000 */
    int      n_bins;             /* rank-histogram bins; 0 -> >>sbc default (20) */
    uint64_t seed;               /* case i samples from stream (seed, 0x53424300 + i); PIT/TARP jitter */
    int      n_threads;          /* 0 -> 1; cases run in parallel, results do not depend on it */
    int      max_skipped;        /* cases whose rejection budget runs out (PPD_ERR_OUT_OF_PRIOR) are
                                    skipped, up to this many; 0 -> M / 10, < 0 -> none */
    ppd_logger logger;           /* progress "sbc" (cases), one message per skipped case */
} ppd_sbi_sbc_desc;
typedef struct ppd_sbi_sbc_report {
    int    n_cases, n_skipped;   /* cases added to the accumulator / skipped */
    double mean_acceptance;      /* mean over added cases of the in-box acceptance rate */
} ppd_sbi_sbc_report;
struct ppd_sbc;
/* SBC of m on M cases: theta (M,d) true parameters, x (M,l) their spectra.
   Initialises *out (a >>sbc accumulator; TARP box = the model's prior box when finite, else
   per-case standardisation),
   adds every case (samples and log q of samples and truth, the truth's log q
   -inf outside the box as in ppd_sbi_log_prob), finishes it; read the
   summaries from *out, write them with ppd_sbc_write_json, free it with
   ppd_sbc_destroy. On failure *out is freed. */
PPD_API ppd_status ppd_sbi_sbc(const ppd_sbi_model *m, int M, const float *theta, const float *x,
                               const ppd_sbi_sbc_desc *desc, struct ppd_sbc *out, ppd_sbi_sbc_report *rep,
                               ppd_err *err);

/* =========================================================================
   >>sbi  the pipeline: dataset -> encoder -> flow -> posterior, MAP
   =========================================================================
   Neural posterior estimation in one round (Greenberg, Nonnenmacher & Macke
   2019; Papamakarios & Murray 2016; the `sbi` package, Tejero-Cantero et al.
   2020), as the paper ran it: simulations (theta, x) -> a Spender encoder
   s = E(x) trained by regression (>>enc) -> a conditional MAF q(theta | s)
   trained by maximum likelihood on the encoder outputs (>>flow) -> one model
   file. Works for any D (parameters) and L (spectrum length) from the data.

   Splits: rows with NaN/Inf dropped (counted); a seeded
   permutation holds out test_frac (15%) as the test/SBC set (indices saved in
   the model); the encoder trains on the rest with its own 80/20 split; the
   flow trains on the encoder outputs of the rest with its own 90/10 split.
   Overfitting caveat: the encoder's train and validation
   losses are compared and a warning is logged when val > 1.25 train (the
   context would then be sharper on training spectra than on new ones);
   flow_rows = 1 trains the flow only on the encoder's validation rows.
   no_encoder = 1: the flow's context is x itself (low-dimensional x).

   Prior (declared, never guessed from the data): a family per parameter
   (prior_kind, ppd_prior_kind; NULL -> box for all when lo/hi are given,
   else unbounded) with the box [lo, hi]; every training theta must lie in
   it (else PPD_ERR_OUT_OF_PRIOR). By default the flow models the parameters
   in the prior's unconstrained space (>>flow prior transform: logit of each
   box), so its samples never leave the box, log q is an exact density on
   it, and posteriors piled at an edge are representable -- no rejection.
   prior_transform = -1 trains on raw theta instead (the earlier layout);
   truncate = 1 then rejects samples outside the box (sbi's rejection
   sampler; log_prob -inf outside, not renormalised).
   MAP: the best of n posterior samples by log q (the paper's
   method), optionally refined by projected gradient ascent on log q.

   Example:
     ppd_dataset ds = { n, 9, 4000, theta, x };
     ppd_sbi_desc sd; ppd_sbi_model m; ppd_rng r; float smp[1000 * 9], map[9];
     memset(&sd, 0, sizeof sd); sd.seed = 1;
     sd.enc.filters[0] = 32; sd.enc.filters[1] = 64; sd.enc.filters[2] = 128;
     ppd_sbi_train(&m, &ds, &sd, NULL, &err);
     ppd_sbi_save(&m, "model.ppd", &err);
     ppd_rng_seed(&r, 2, 0);
     ppd_sbi_posterior_sample(&m, x_obs, 1000, &r, smp, NULL, &err);
     ppd_sbi_map(&m, x_obs, 10000, 0, &r, map, NULL, &err);
     ppd_sbi_destroy(&m);

   Defaults (ppd_sbi_desc, zero fields)
     test_frac 0.15 (< 0: none)   seed 0   n_threads 1   no_encoder 0
     enc / enc_train: >>enc defaults (n_in = L, n_latent = D set here)
     flow / flow_train: >>flow defaults (d = D, c = D or L set here)
     prior_kind NULL -> box if lo/hi given, else unbounded   prior_transform 0 -> on
     truncate 0 -> no rejection (1 -> reject outside the box)   flow_rows 0 -> all non-test rows
     ctx_noise 0 -> clean contexts.                                       */

typedef struct ppd_dataset {
    int n, d, l;
    const float *theta;    /* (n,d) */
    const float *x;        /* (n,l) */
} ppd_dataset;

#define PPD_SBI_NAME 48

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
       stage 1) is written atomically after every epoch as a "CKPT" blob.
       resume = 1 continues from it (if it exists) bit-for-bit as if never
       interrupted; it must come from the same data and desc. stop_after_epochs
       > 0 stops after that many epochs of this call (encoder + flow) with
       PPD_ERR_MAX_STEPS, leaving the checkpoint (tests; a kill does the same). */
    const char *checkpoint;
    int   resume;
    int   stop_after_epochs;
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
    int n_threads;               /* used by inference (0/1 serial) */
    ppd_allocator allocator;
} ppd_sbi_model;

PPD_API ppd_status ppd_sbi_train(ppd_sbi_model *m, const ppd_dataset *ds, const ppd_sbi_desc *desc,
                                 ppd_sbi_report *rep, ppd_err *err);
PPD_API void       ppd_sbi_destroy(ppd_sbi_model *m);
/* Model file: ppd_io_save_blob kind "MODL" over ppd_sbi_serialize. */
PPD_API ppd_status ppd_sbi_serialize(const ppd_sbi_model *m, struct ppd_buf *b);
PPD_API ppd_status ppd_sbi_deserialize(ppd_sbi_model *m, struct ppd_rd *r, const ppd_allocator *a, ppd_err *err);
PPD_API ppd_status ppd_sbi_save(const ppd_sbi_model *m, const char *path, ppd_err *err);
PPD_API ppd_status ppd_sbi_load(ppd_sbi_model *m, const char *path, const ppd_allocator *a, ppd_err *err);
/* Flow context for k spectra x (k,l) -> ctx (k,c) (encoder output or x). */
PPD_API ppd_status ppd_sbi_context(const ppd_sbi_model *m, int k, const float *x, float *ctx, ppd_err *err);
/* n samples of p(theta | x) for one spectrum x (l) -> out (n,d), truncated
   to the support. info (may be NULL) gets the acceptance rate. */
PPD_API ppd_status ppd_sbi_posterior_sample(const ppd_sbi_model *m, const float *x, int n, ppd_rng *rng,
                                            float *out, ppd_flow_sample_info *info, ppd_err *err);
/* log q(theta_i | x) for n rows, -inf outside the support. */
PPD_API ppd_status ppd_sbi_log_prob(const ppd_sbi_model *m, const float *x, int n, const float *theta,
                                    float *lp, ppd_err *err);
/* MAP: best of n_samples (0 -> 10000) posterior samples by log q, then
   `refine` (0: none) projected gradient-ascent steps on log q (Adam, step
   0.01 theta_std), keeping the best point seen. theta (d), lp may be NULL. */
PPD_API ppd_status ppd_sbi_map(const ppd_sbi_model *m, const float *x, int n_samples, int refine,
                               ppd_rng *rng, float *theta, float *lp, ppd_err *err);

/* =========================================================================
   >>enc  Spender-style spectrum encoder (conv + attention + MLP)
   =========================================================================
   Purpose: compress a spectrum x (L bins) to a latent s (S = number of
   parameters it constrains), trained by L2 regression of the z-scored
   parameters (paper §2.3.2). This is the SpectrumEncoder of Spender
   (Melchior et al. 2023, AJ 166, 74; Liang et al. 2023, AJ 166, 75;
   pmelchior/spender `model.py`):
     x/norm -> [conv1d k0 -> instnorm -> PReLU -> dropout -> maxpool q0]
            -> [conv1d k1 -> instnorm -> PReLU -> dropout -> maxpool q1]
            -> [conv1d k2 -> instnorm -> PReLU -> dropout]
            -> split channels: h = first F2/2, a = last F2/2
            -> f_c = sum_l h_{c,l} softmax_l(a_{c,l})     (attention over wavelength)
            -> [f, aux] -> Linear+PReLU+dropout (x n_hidden) -> Linear -> dropout -> s
   Convs: zero padding k/2, stride 1, bias. Pools: stride = size q, padding
   q/2 with -inf (torch MaxPool1d), so the last input bins may be uncovered.
   Instance norm: biased variance, eps 1e-5, no affine (torch default).
   Init as torch: conv/linear weights and biases U(+-1/sqrt(fan_in)), PReLU 0.25.

   Input normalisation and the absolute flux. Spender's loader
   divides each spectrum by a scalar (median flux in a flat window), and the
   instance norm after conv1 makes the network blind to that scale anyway. Here
   every spectrum is divided by norm = mean_l |x_l| before conv1 (inputs become
   O(1), so eps does not swamp them; a zero or non-finite norm is an error).
   Because the scale carries the line luminosity, by default log10(norm),
   standardised with training-set mean/std, is concatenated to the attended
   features as one auxiliary MLP input. `paper_exact = 1` drops it (the exact
   Spender architecture on the normalised spectrum).

   Implementation: the encoder has its own fused forward/backward kernels
   (llm.c style) rather than tape ops (ppd_ad_maxpool1d has no -inf padding,
   and a per-op tape would keep every activation of the batch): conv1
   (one input channel) is a direct loop, conv2/conv3 are im2col +
   ppd_sgemm, instnorm+PReLU+dropout+maxpool are fused per row, and the
   reductions use fixed lane-parallel partial sums. Each thread owns a
   chunk of the batch and runs it G spectra at a time (G = ws.group, up to
   8, so conv3's short rows fill the GEMM tiles and the weights are packed
   once per group) out of one workspace sized at ws creation: memory does
   not grow with the batch, and training allocates nothing per step except
   inside ppd_sgemm. Gradients of the thread chunks are summed in chunk
   order: same seed, build and thread count -> bitwise identical results.
   A spectrum's latent does not depend on the other spectra of its batch
   (columns of a GEMM are independent) except for FMA-contraction
   differences between GEMM edge tiles in builds that allow contraction.
   Costs (docs/networks.md): paper size 0.98 GFLOP forward, ~2.95 GFLOP per training
   spectrum; activation memory ~10 MB per spectrum in flight (x G x threads).

   Example:
       ppd_enc enc; ppd_enc_ws ws; ppd_rng rng; ppd_err err;
       ppd_enc_desc d = {0}; d.n_in = 1000; d.n_latent = 9;
       d.filters[0] = 32; d.filters[1] = 64; d.filters[2] = 128;
       ppd_rng_seed(&rng, 42, 0);
       ppd_enc_create(&enc, &d, &rng, &err);
       ppd_enc_train_desc td = {0}; td.epochs = 30; td.seed = 7;
       ppd_enc_train(&enc, &td, x, theta, n, NULL, &err);   // x (n,1000), theta (n,9)
       ppd_enc_ws_create(&ws, &enc, 1, &err);
       ppd_enc_forward(&enc, &ws, x_obs, 1, s, &err);        // s (1,9): z-scored units
       ppd_enc_ws_destroy(&ws); ppd_enc_destroy(&enc);

   Shapes (llm.c names): N batch, L input bins, F0..F2 filters, K0..K2
   kernels, Q0..Q1 pools, L1 = L + 2(K0/2) - K0 + 1, P1 = (L1 + 2(Q0/2) - Q0)/Q0 + 1,
   L2 = P1 + 2(K1/2) - K1 + 1, P2 = (L2 + 2(Q1/2) - Q1)/Q1 + 1,
   L3 = P2 + 2(K2/2) - K2 + 1; features F2/2 (+1 aux); latent S.
   x (N, L) row-major floats; latent (N, S).

   Defaults (ppd_enc_desc; zero -> default):
     field        default          note
     n_in         (required)       L; the derived L3 must be >= 2 (L >= 56 at default sizes)
     n_latent     (required)       S, one output per parameter
     filters[3]   128, 256, 512    F2 must be even
     kernels[3]   5, 11, 21        conv kernel sizes (bins)
     pools[2]     kernels[0..1]    max-pool size = stride
     n_hidden     3                MLP hidden layers (<= PPD_ENC_MAX_HIDDEN)
     hidden[]     128, 64, 32      then each repeats the previous width
     dropout      0                p, inverted dropout (spender default 0)
     paper_exact  0                1: no log-norm aux input
   ppd_enc_train_desc: epochs 100, batch 128, max_lr 5e-3 (1Cycle, torch
   defaults otherwise), per-epoch scheduler steps (spender's scripts;
   sched_per_batch = 1 for torch's per-batch use), val_frac 0.2, Adam torch
   defaults (eps 1e-8), best-validation weights restored at the end.     */

#define PPD_ENC_MAX_HIDDEN 8


typedef struct ppd_enc_desc {
    int   n_in;              /* L: input bins (required) */
    int   n_latent;          /* S: outputs (required) */
    int   filters[3];        /* F0..F2 */
    int   kernels[3];        /* K0..K2 */
    int   pools[2];          /* Q0..Q1 */
    int   n_hidden;          /* hidden MLP layers */
    int   hidden[PPD_ENC_MAX_HIDDEN];
    float dropout;           /* p in [0, 1) */
    int   paper_exact;       /* 1: no aux input (Spender exactly) */
    ppd_allocator allocator; /* copied; zeroed -> PPD_MALLOC/PPD_FREE */
} ppd_enc_desc;

/* Named pointers into one parameter (or gradient) block; torch state_dict
   order: conv1 w (F0,1,K0), b (F0), prelu a (F0); conv2 (F1,F0,K1) ...;
   then per MLP layer i: w (out_i, in_i), b (out_i), prelu a (out_i) (none
   for the last layer). */
typedef struct ppd_enc_params {
    float *cw[3], *cb[3], *ca[3];
    float *mw[PPD_ENC_MAX_HIDDEN + 1], *mb[PPD_ENC_MAX_HIDDEN + 1], *ma[PPD_ENC_MAX_HIDDEN + 1];
} ppd_enc_params;

typedef struct ppd_enc {
    ppd_enc_desc d;          /* filled */
    int    len[6];           /* L1, P1, L2, P2, L3 and the MLP input width */
    int    n_layers;         /* MLP linear layers = n_hidden + 1 */
    int    width[PPD_ENC_MAX_HIDDEN + 2]; /* MLP widths: in, hidden..., S */
    size_t n_params;
    float *params;           /* (n_params) */
    float *grads;            /* (n_params), same layout */
    ppd_enc_params p, g;     /* named pointers into params / grads */
    /* Standardisation learned from the training split (identity before). */
    float  aux_mean, aux_std;     /* of log10(norm) */
    float *theta_mean, *theta_std;/* (S) */
    ppd_err err;
} ppd_enc;

/* Fill defaults into a copy of *in (validates too). */
PPD_API ppd_status ppd_enc_desc_defaults(const ppd_enc_desc *in, ppd_enc_desc *out, ppd_err *err);
/* Validate, allocate, initialise weights from rng (torch defaults; rng
   NULL leaves them zero, for loading). Errors: PPD_ERR_INVALID_ARG naming the field, PPD_ERR_OUT_OF_MEMORY. */
PPD_API ppd_status ppd_enc_create(ppd_enc *enc, const ppd_enc_desc *desc, ppd_rng *rng, ppd_err *err);
PPD_API void       ppd_enc_destroy(ppd_enc *enc);
/* Re-draw all weights (torch init) and reset the standardisation. */
PPD_API ppd_status ppd_enc_init_weights(ppd_enc *enc, ppd_rng *rng, ppd_err *err);
/* Parameter count for a desc without creating (validates). */
PPD_API ppd_status ppd_enc_count_params(const ppd_enc_desc *desc, size_t *n, ppd_err *err);

/* Workspace: buffers for `group` spectra per thread, sized once for the
   encoder (independent of the batch size); one per thread of the caller
   (the encoder itself is read-only during inference). A batch is cut into
   n_chunks pieces fixed by n_threads (1, or 4 per thread: a thread on a
   busy core takes fewer), each with its own gradient block, summed in
   chunk order. n_threads <= 1: serial. */
struct ppd__enc_chunk;
struct ppd__enc_res;
typedef struct ppd_enc_ws {
    int    n_threads;
    int    train;            /* 1: also holds backward buffers */
    int    group;            /* spectra per GEMM call inside a chunk */
    int    n_chunks;         /* pieces of a batch: 1, or 4 n_threads */
    struct ppd__enc_chunk *chunk;   /* (n_threads) per-thread buffers */
    struct ppd__enc_res *res;       /* (n_chunks) per-chunk status and loss */
    float *gblk;             /* (n_chunks - 1) extra gradient blocks (train) */
    size_t n_params;
    int    sig[8];           /* n_in, L1, P1, L2, P2, L3, width[0], dropout>0 of the encoder it was made for */
    ppd_allocator allocator;
    ppd_err err;
} ppd_enc_ws;
/* Inference workspace. */
PPD_API ppd_status ppd_enc_ws_create(ppd_enc_ws *ws, const ppd_enc *enc, int n_threads, ppd_err *err);
/* Workspace that can also run ppd_enc_loss_grad. */
PPD_API ppd_status ppd_enc_ws_create_train(ppd_enc_ws *ws, const ppd_enc *enc, int n_threads, ppd_err *err);
PPD_API void       ppd_enc_ws_destroy(ppd_enc_ws *ws);

/* latent(n,S) = encoder(x(n,L)), in z-scored parameter units. No
   allocation; deterministic; dropout off. Errors: PPD_ERR_INVALID_ARG
   (NULLs, n < 1, ws made for another shape), PPD_ERR_NOT_FINITE (a non-finite
   input, or a zero norm, with the spectrum index). */
PPD_API ppd_status ppd_enc_forward(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, int n,
                                   float *latent, ppd_err *err);
/* As forward, then un-z-score: theta_hat(n,S) = mean + std * latent. */
PPD_API ppd_status ppd_enc_predict(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, int n,
                                   float *theta_hat, ppd_err *err);
/* Training-mode pass: loss = mean over n and S of (latent - zt)^2 with
   zt(n,S) the z-scored targets; writes enc->grads (overwritten, not
   accumulated) and *loss. With dropout > 0, masks come from streams
   (dropout_seed, dropout_stream0 + i) of spectrum i. ws must be a train
   workspace. PPD_ERR_NOT_FINITE if the loss or a gradient is not finite.
   The message goes to err and stays in enc->err. */
PPD_API ppd_status ppd_enc_loss_grad(ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *zt, int n,
                                     uint64_t dropout_seed, uint64_t dropout_stream0, double *loss, ppd_err *err);
/* Mean squared error in z-space (no gradient): the validation loss. */
PPD_API ppd_status ppd_enc_loss(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *theta,
                                int n, double *loss, ppd_err *err);
/* Per-parameter coefficient of determination r2(S) of predictions
   pred(n,S) against truth(n,S): 1 - sum (pred-y)^2 / sum (y-mean y)^2.
   A constant truth column gives r2 = NaN for that column. */
PPD_API ppd_status ppd_enc_r2_score(const float *pred, const float *truth, int n, int S, double *r2, ppd_err *err);
/* Run the encoder on x(n,L) and score against theta(n,S) (parameter units). */
PPD_API ppd_status ppd_enc_r2(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *theta,
                              int n, double *r2, ppd_err *err);

/* Model serialisation (payload for the model file; ppd_io_save_blob adds
   the magic, version, CRC). deserialize creates *enc (it must not hold a
   live encoder): desc, weights and standardisation. */
PPD_API ppd_status ppd_enc_serialize(const ppd_enc *enc, struct ppd_buf *b);
PPD_API ppd_status ppd_enc_deserialize(ppd_enc *enc, struct ppd_rd *rd, const ppd_allocator *a, ppd_err *err);
/* Stand-alone encoder file: ppd_io_save_blob kind "ENCD", version 1 over
   ppd_enc_serialize (atomic write, CRC). load creates *enc; errors as
   ppd_io_load_blob (PPD_ERR_IO, _FORMAT, _VERSION, _CHECKSUM). */
PPD_API ppd_status ppd_enc_save(const ppd_enc *enc, const char *path, ppd_err *err);
PPD_API ppd_status ppd_enc_load(ppd_enc *enc, const char *path, const ppd_allocator *a, ppd_err *err);

/* ---- training ---- */
typedef struct ppd_enc_trainer ppd_enc_trainer;
typedef struct ppd_enc_train_desc {
    int      epochs;             /* 100 */
    int      batch;              /* 128 */
    double   max_lr;             /* 5e-3 (1Cycle peak) */
    int      sched_per_batch;    /* 0: scheduler steps once per epoch (spender's scripts) */
    float    val_frac;           /* 0.2 of the given spectra go to validation */
    uint64_t seed;               /* split, shuffles and dropout (init comes from create's rng) */
    int      n_threads;          /* 1 */
    ppd_adam_desc adam;          /* zero -> torch defaults; lr/beta1 come from 1Cycle */
    int      keep_final;         /* 1: keep last-epoch weights instead of best-validation */
    ppd_logger logger;           /* per-epoch progress: train/val loss, lr */
    /* Called after every epoch (e.g. to write a checkpoint with
       ppd_enc_trainer_serialize); nonzero return stops training cleanly. */
    int    (*on_epoch)(void *user, const ppd_enc_trainer *tr);
    void    *user;
} ppd_enc_train_desc;

/* Split of n spectra: a permutation idx(n) from stream (seed, 1); the first
   n_train = n - round(val_frac n) are training, the rest validation. */
PPD_API ppd_status ppd_enc_split(int n, float val_frac, uint64_t seed, int *idx, int *n_train, ppd_err *err);

struct ppd_enc_trainer {
    ppd_enc *enc;                /* borrowed */
    ppd_enc_train_desc d;        /* filled */
    const float *x, *theta;      /* borrowed: x(n,L), theta(n,S) */
    int    n, n_train, n_val;
    int   *idx;                  /* (n) split permutation: train then validation */
    int   *order;                /* (n_train) this epoch's shuffle of the training part */
    float *xb, *zb;              /* (batch, L), (batch, S) gathered batch, z-scored targets */
    ppd_enc_ws ws;               /* train workspace */
    ppd_adam adam;
    float *m, *v;                /* (n_params) Adam moments */
    float *best;                 /* (n_params) best-validation weights */
    double best_val;
    int    best_epoch;           /* -1 before any epoch */
    ppd_onecycle_desc sched;
    long   sched_step;           /* scheduler steps taken */
    long   step;                 /* optimiser steps taken */
    int    epoch;                /* completed epochs */
    ppd_rng rng;                 /* shuffles */
    double *train_loss, *val_loss;  /* (epochs) history: mean batch loss over the epoch (weights
                                   moving, dropout on) and the validation MSE at its end, z units */
    int    stopped;              /* 1 after NaN/Inf or an on_epoch stop */
    ppd_err err;
};

/* Validate data (finite, nonzero norms, non-constant targets), split,
   compute the standardisation (from the training part) into *enc, allocate.
   x and theta are borrowed for the trainer's lifetime. */
PPD_API ppd_status ppd_enc_trainer_create(ppd_enc_trainer *tr, ppd_enc *enc, const ppd_enc_train_desc *desc,
                                          const float *x, const float *theta, int n, ppd_err *err);
/* One epoch: shuffle, Adam steps over the training part, validation loss,
   best-weights bookkeeping, progress report, on_epoch. A non-finite loss or
   gradient stops with PPD_ERR_NOT_FINITE naming epoch and step; the weights
   are left at the last finite step. The message goes to err and stays in
   tr->err. */
PPD_API ppd_status ppd_enc_trainer_epoch(ppd_enc_trainer *tr, ppd_err *err);
/* Epochs until d.epochs are done or training stopped (on_epoch, NaN): the
   one training loop (ppd_enc_train and ppd_sbi_train_encoder use it). On
   failure the trainer's message is copied into err. */
PPD_API ppd_status ppd_enc_trainer_run(ppd_enc_trainer *tr, ppd_err *err);
/* Restore the best-validation weights (unless keep_final). */
PPD_API ppd_status ppd_enc_trainer_finish(ppd_enc_trainer *tr, ppd_err *err);
PPD_API void       ppd_enc_trainer_destroy(ppd_enc_trainer *tr);
/* Full training state for checkpoints: the encoder, Adam m/v/t, RNG,
   epoch, schedule step, best weights, loss history, split. deserialize
   needs a trainer created with the same desc and data (checked) and makes
   the continuation bitwise identical to an uninterrupted run. */
PPD_API ppd_status ppd_enc_trainer_serialize(const ppd_enc_trainer *tr, struct ppd_buf *b);
PPD_API ppd_status ppd_enc_trainer_deserialize(ppd_enc_trainer *tr, struct ppd_rd *rd);

typedef struct ppd_enc_train_result {
    int    epochs_run, best_epoch;
    double best_val, final_train, final_val;
} ppd_enc_train_result;
/* create + epochs + finish + destroy; result may be NULL. x(n,L), theta(n,S)
   are the spectra the encoder may see (the caller keeps its test split out).
   On PPD_ERR_NOT_FINITE (message names epoch, batch and step) training
   stops and the best-validation weights so far are restored (the last
   finite ones if no epoch completed); NaN never reaches the weights. */
PPD_API ppd_status ppd_enc_train(ppd_enc *enc, const ppd_enc_train_desc *desc, const float *x,
                                 const float *theta, int n, ppd_enc_train_result *result, ppd_err *err);

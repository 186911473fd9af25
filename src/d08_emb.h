/* =========================================================================
   >>emb  embedding networks for the user's own x, trained with the flow
   =========================================================================
   For data that are neither a spectrum for the encoder nor short enough to
   be the flow's context as they are: a small network e(x) whose output is
   the flow's context, q(theta | e(x)), trained jointly with the flow by
   maximum likelihood, as the sbi package's `embedding_net` (Tejero-Cantero
   et al. 2020). The flow's gradient with respect to its context
   (ppd_flow_loss_grad_ctx) is the seed of a backward pass on the >>ad tape
   through e, so one Adam step moves both networks on the same loss.

     MLP  x(N,L) -> [Linear w_l -> ELU] x n_layers -> Linear n_out
     CNN  x(N,1,L) -> [conv1d w_l channels, kernel k, zero pad k/2 -> ELU ->
          max-pool 2] x n_layers -> flatten -> Linear n_out
   x is standardised first with training-split statistics stored in the
   net: per feature for the MLP, one mean/sd over all bins for the CNN (the
   bins share a grid). The flow then takes e(x) as it is (its context
   z-score is the identity): the last linear layer sets the scale. ELU, not
   ReLU: no dead units in a small net, and a continuous derivative, so finite
   differences check the gradients. Init as torch: U(+-1/sqrt(fan_in)).
   Parameters are one float block (W then b per layer, nn.Linear/Conv1d
   layouts) with a mirror gradient block.

   Spec strings (CLI --embed): "mlp:64,64" = two hidden layers of 64,
   "cnn:8,16" = two conv layers of 8 and 16 channels; ":OUT" appended sets
   the output (context) size ("mlp:64,64:6"). Defaults (zero fields): n_out
   2 D (set by >>sbi; required here), kernel 5 (desc only), at most
   PPD_EMB_MAX_LAYERS layers of width 1..4096.

   Training (ppd_emb_flow_fit) follows ppd_flow_trainer on the same
   ppd_flow_train_desc (lr, batch, val_frac, patience, max_epochs, clip over
   both nets' gradients together, seed, n_threads, lr_cosine, logger; not
   on_epoch / keep_zscore): the same seeded split, shuffles and early stopping
   on validation log q, best weights of both nets restored. Same seed and
   thread count -> the same bits. >>sbi's checkpoint / resume cover it (the
   whole state after every epoch; a resumed run ends with the same bits).

   Example (theta (n,2), x (n,50)):
     ppd_emb e; ppd_emb_desc ed; ppd_flow f; ppd_flow_desc fd; ppd_flow_train_desc td; ppd_rng r;
     ppd_emb_parse("mlp:64,64:4", &ed, &err); ed.n_in = 50;
     ppd_rng_seed(&r, 1, 0); ppd_emb_create(&e, &ed, &r, &err);
     memset(&fd, 0, sizeof fd); fd.d = 2; fd.c = e.d.n_out; ppd_flow_create(&f, &fd, &err);
     memset(&td, 0, sizeof td);
     ppd_emb_flow_fit(&e, &f, &td, n, theta, x, NULL, &err);
     ppd_emb_forward(&e, 1, x_obs, ctx, 1, &err);            // then ppd_flow_sample(&f, ctx, ...)
   >>sbi does all of this for ppd_sbi_desc.embed.                         */

#define PPD_EMB_MAX_LAYERS 8

typedef enum ppd_emb_kind { PPD_EMB_NONE = 0, PPD_EMB_MLP = 1, PPD_EMB_CNN = 2 } ppd_emb_kind;

typedef struct ppd_emb_desc {
    int kind;                        /* ppd_emb_kind; PPD_EMB_NONE = no embedding net */
    int n_in;                        /* L, the length of x (required) */
    int n_out;                       /* context size (required here; >>sbi: 0 -> 2 D) */
    int n_layers;                    /* hidden (MLP) or conv (CNN) layers, 1..PPD_EMB_MAX_LAYERS */
    int width[PPD_EMB_MAX_LAYERS];   /* their widths (MLP units / CNN channels) */
    int kernel;                      /* CNN kernel size; 0 -> 5 */
    ppd_allocator allocator;
} ppd_emb_desc;

typedef struct ppd_emb {
    ppd_emb_desc d;                  /* filled */
    int len[PPD_EMB_MAX_LAYERS + 1]; /* CNN: the length after each conv block (len[0] = L) */
    size_t n_params;
    float *params, *grads;           /* (n_params) each */
    float *x_mean, *x_std;           /* (n_in) input standardisation (identity before set) */
} ppd_emb;

/* Parse a spec ("mlp:64,64", "cnn:8,16:6"; see above) into
   desc (zeroed first; n_in left 0). Bad spec -> PPD_ERR_INVALID_ARG saying why. */
PPD_API ppd_status ppd_emb_parse(const char *spec, ppd_emb_desc *desc, ppd_err *err);
/* Allocate and initialise the weights from rng (NULL: zero weights). */
PPD_API ppd_status ppd_emb_create(ppd_emb *e, const ppd_emb_desc *desc, ppd_rng *rng, ppd_err *err);
PPD_API void       ppd_emb_destroy(ppd_emb *e);
/* Input standardisation from n rows of x (n, n_in); unbiased sd, a constant
   feature gets sd 1. Non-finite values -> PPD_ERR_NOT_FINITE. */
PPD_API ppd_status ppd_emb_set_zscore(ppd_emb *e, int n, const float *x, ppd_err *err);
/* e(x) on the tape for n rows x (n, n_in) -> *out (n, n_out). The weights
   are leaves over e->params with gradients into e->grads (need_grad = 1 and
   a recording tape; zero e->grads before), or constants (need_grad = 0). */
PPD_API ppd_status ppd_emb_forward_tape(const ppd_emb *e, ppd_ad_tape *t, int n, const float *x, int need_grad,
                                        ppd_tensor **out);
/* Inference: e(x) for n rows -> out (n, n_out), 256 rows at a time on a
   private tape with n_threads GEMM threads (0 -> 1; same values for any). */
PPD_API ppd_status ppd_emb_forward(const ppd_emb *e, int n, const float *x, float *out, int n_threads, ppd_err *err);
/* Mean negative log-likelihood of f over (theta_i, e(x_i)), i < n, and its
   gradients: f->grads and e->grads written (not accumulated). t: a tape
   the caller made (reset here; NULL: a private one). */
PPD_API ppd_status ppd_emb_flow_loss_grad(ppd_emb *e, ppd_flow *f, ppd_ad_tape *t, int n, const float *theta,
                                          const float *x, float *loss, int n_threads, ppd_err *err);

typedef struct ppd_emb_fit_report {
    int epochs, best_epoch;
    double best_val;                 /* best mean validation log q */
    double last_train;               /* mean training log q of the last epoch */
} ppd_emb_fit_report;
/* Joint maximum-likelihood training of e and f on n rows theta (n, f->d),
   x (n, e->d.n_in); f->c must equal e->d.n_out. Sets both standardisations
   from the training split, trains, restores the best weights. rep may be
   NULL. Errors: INVALID_ARG / SHAPE for mismatched nets, NOT_FINITE for a
   non-finite row or a diverging loss (naming epoch and step), OUT_OF_PRIOR
   for theta outside the flow's prior support. */
PPD_API ppd_status ppd_emb_flow_fit(ppd_emb *e, ppd_flow *f, const ppd_flow_train_desc *desc, int n,
                                    const float *theta, const float *x, ppd_emb_fit_report *rep, ppd_err *err);
/* Versioned binary image (config, standardisation, weights). */
PPD_API ppd_status ppd_emb_serialize(const ppd_emb *e, struct ppd_buf *b);
PPD_API ppd_status ppd_emb_deserialize(ppd_emb *e, struct ppd_rd *r, const ppd_allocator *a, ppd_err *err);

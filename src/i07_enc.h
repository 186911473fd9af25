/* =========================================================================
   >>enc (implementation)
   =========================================================================
   Per spectrum, everything runs out of one chunk workspace (one per
   thread, whichever chunk of the batch it runs; see the header). Layout of a chunk: the forward activations kept for backward
   (instance-norm outputs xh*, their rstd r*, pooled outputs pl*, argmax am*,
   im2col matrices col*, the attention inputs z3 and softmax sm, the MLP
   activations) and, in a train workspace, three reusable gradient scratch
   buffers (dz, dcol, dpl) and two MLP gradient vectors.                   */

typedef struct ppd__enc_chunk {
    unsigned char *mem;
    /* A chunk runs G spectra at a time ("group"): block 1 per spectrum,
       blocks 2-3 as one GEMM over the group's columns side by side, so the
       weights are packed once per group and conv3's short rows (L3 = 19 or
       73) fill the GEMM tiles. Per-spectrum buffers hold G copies; grouped
       ones are (rows, gn*Lk) with spectrum g in columns [g Lk, (g+1) Lk). */
    float *xp;                   /* G x (L + 2 pad0) normalised, zero-padded input */
    double *nrm;                 /* G: mean |x| */
    float *xh[3];                /* G x (F0,L1); grouped (F1, G L2); grouped (F2, G L3): instnorm outputs */
    float *rs[3];                /* G x (F0) (F1) (F2): 1/sqrt(var+eps) */
    float *pl[2];                /* G x (F0,P1), G x (F1,P2): pooled */
    int   *am[2];                /* same shapes: argmax position in the conv output row */
    float *col[2];               /* grouped (F0 K1, G L2), (F1 K2, G L3): im2col of conv2, conv3 */
    float *z3;                   /* grouped (F2, G L3) after PReLU/dropout: values h, logits a */
    float *sm;                   /* grouped (F2/2, G L3) softmax of a */
    float *act[PPD_ENC_MAX_HIDDEN + 2];  /* G x width[i]: MLP input (features+aux), layer outputs */
    float *pre[PPD_ENC_MAX_HIDDEN + 1];  /* G x width[i+1]: MLP pre-activations */
    float *dm[3];                /* G x (F0 L1) (F1 L2) (F2 L3) dropout masks, 0 or 1/(1-p) (NULL if p == 0) */
    float *dmm[PPD_ENC_MAX_HIDDEN + 1];  /* G x width[i+1] MLP dropout masks */
    float *row;                  /* (max(L1, L2)) PReLU output before pooling */
    float *dlat;                 /* G x S: d loss / d latent */
    float *dz, *dcol, *dpl;      /* backward scratch */
    float *dv[2];                /* MLP gradient vectors (max width) */
    float *dfeat;                /* G x width[0] */
    ppd__team team[2];           /* chunk[0] only: threads that run the chunks (same bits for any): forward, loss_grad */
} ppd__enc_chunk;

/* What one chunk of a batch (rows fixed by n_chunks) returns. */
typedef struct ppd__enc_res {
    int    bad;                  /* first failing sample (-1 none) */
    ppd_status st;
    double loss;                 /* chunk's summed squared error */
} ppd__enc_res;

/* Chunks of a batch for n_threads: 1 thread 1; else 4 per thread, so that
   when one core is busy the other thread takes most of them (with one
   chunk per thread the batch waited for the slow half). */
static int ppd__enc_n_chunks(int n_threads) { return n_threads > 1 ? 4 * n_threads : 1; }

/* ---- shapes and parameter layout ---- */

static int ppd__enc_conv_len(int Lin, int K) { return Lin + 2 * (K / 2) - K + 1; }
static int ppd__enc_pool_len(int Lin, int Q) { return (Lin + 2 * (Q / 2) - Q) / Q + 1; }

PPD_API ppd_status ppd_enc_desc_defaults(const ppd_enc_desc *in, ppd_enc_desc *out, ppd_err *err) {
    static const int def_f[3] = { 128, 256, 512 }, def_k[3] = { 5, 11, 21 };
    static const int def_h[3] = { 128, 64, 32 };
    ppd_enc_desc d;
    int i, len[5];
    if (!in || !out) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: desc is NULL");
    d = *in;
    for (i = 0; i < 3; i++) {
        if (d.filters[i] == 0) d.filters[i] = def_f[i];
        if (d.kernels[i] == 0) d.kernels[i] = def_k[i];
    }
    for (i = 0; i < 2; i++) if (d.pools[i] == 0) d.pools[i] = d.kernels[i];
    if (d.n_hidden == 0) d.n_hidden = 3;
    if (d.n_hidden < 1 || d.n_hidden > PPD_ENC_MAX_HIDDEN)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: n_hidden = %d, expected 1..%d",
                           d.n_hidden, PPD_ENC_MAX_HIDDEN);
    for (i = 0; i < d.n_hidden; i++)
        if (d.hidden[i] == 0) d.hidden[i] = i < 3 ? def_h[i] : d.hidden[i - 1];
    for (i = d.n_hidden; i < PPD_ENC_MAX_HIDDEN; i++) d.hidden[i] = 0;
    /* validation */
    if (d.n_in < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: n_in = %d (input bins) is required, >= 1", d.n_in);
    if (d.n_latent < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: n_latent = %d is required, >= 1", d.n_latent);
    for (i = 0; i < 3; i++) {
        if (d.filters[i] < 1 || d.filters[i] > 65536)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: filters[%d] = %d, expected 1..65536", i, d.filters[i]);
        if (d.kernels[i] < 1 || d.kernels[i] > 4096)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: kernels[%d] = %d, expected 1..4096", i, d.kernels[i]);
    }
    if (d.filters[2] % 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                                             "enc: filters[2] = %d must be even (split into values and attention)", d.filters[2]);
    for (i = 0; i < 2; i++)
        if (d.pools[i] < 1 || d.pools[i] > 4096)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: pools[%d] = %d, expected 1..4096", i, d.pools[i]);
    for (i = 0; i < d.n_hidden; i++)
        if (d.hidden[i] < 1 || d.hidden[i] > 65536)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: hidden[%d] = %d, expected 1..65536", i, d.hidden[i]);
    if (!(d.dropout >= 0.0f && d.dropout < 1.0f))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: dropout = %g, expected [0, 1)", (double)d.dropout);
    if (d.n_in > (1 << 24)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: n_in = %d too large", d.n_in);
    len[0] = ppd__enc_conv_len(d.n_in, d.kernels[0]);
    len[1] = len[0] >= 1 ? ppd__enc_pool_len(len[0], d.pools[0]) : 0;
    len[2] = len[1] >= 1 ? ppd__enc_conv_len(len[1], d.kernels[1]) : 0;
    len[3] = len[2] >= 1 ? ppd__enc_pool_len(len[2], d.pools[1]) : 0;
    len[4] = len[3] >= 1 ? ppd__enc_conv_len(len[3], d.kernels[2]) : 0;
    if (len[0] < 1 || len[1] < 1 || len[2] < 1 || len[3] < 1 || len[4] < 2)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "enc: n_in = %d too short for kernels (%d,%d,%d) and pools (%d,%d): lengths %d,%d,%d,%d,%d; "
                           "the attention needs >= 2 positions (L3 = 1 encodes every spectrum to the same vector)",
                           d.n_in, d.kernels[0], d.kernels[1], d.kernels[2], d.pools[0], d.pools[1],
                           len[0], len[1], len[2], len[3], len[4]);
    if ((double)d.filters[0] * d.kernels[1] * len[2] > 1.5e9 || (double)d.filters[1] * d.kernels[2] * len[4] > 1.5e9 ||
        (double)d.filters[0] * len[0] > 1.5e9)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: layer sizes too large");
    *out = d;
    return PPD_OK;
}

/* Lay the parameters out from base (NULL: count only); returns the count. */
static size_t ppd__enc_layout(const ppd_enc_desc *d, const int *width, int n_layers, float *base, ppd_enc_params *p) {
    size_t off = 0;
    int i, cin = 1;
    ppd_enc_params q;
    memset(&q, 0, sizeof q);
#define PPD__ENC_TAKE(ptr, cnt) do { (ptr) = base ? base + off : NULL; off += (size_t)(cnt); } while (0)
    for (i = 0; i < 3; i++) {
        PPD__ENC_TAKE(q.cw[i], (size_t)d->filters[i] * cin * d->kernels[i]);
        PPD__ENC_TAKE(q.cb[i], d->filters[i]);
        PPD__ENC_TAKE(q.ca[i], d->filters[i]);
        cin = d->filters[i];
    }
    for (i = 0; i < n_layers; i++) {
        PPD__ENC_TAKE(q.mw[i], (size_t)width[i + 1] * width[i]);
        PPD__ENC_TAKE(q.mb[i], width[i + 1]);
        if (i < n_layers - 1) PPD__ENC_TAKE(q.ma[i], width[i + 1]);
    }
#undef PPD__ENC_TAKE
    if (p) *p = q;
    return off;
}

static void ppd__enc_widths(const ppd_enc_desc *d, int *width, int *n_layers) {
    int i;
    width[0] = d->filters[2] / 2 + (d->paper_exact ? 0 : 1);
    for (i = 0; i < d->n_hidden; i++) width[i + 1] = d->hidden[i];
    width[d->n_hidden + 1] = d->n_latent;
    *n_layers = d->n_hidden + 1;
}

PPD_API ppd_status ppd_enc_count_params(const ppd_enc_desc *desc, size_t *n, ppd_err *err) {
    ppd_enc_desc d;
    int width[PPD_ENC_MAX_HIDDEN + 2], nl;
    if (!n) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_count_params: n is NULL");
    PPD__TRY(ppd_enc_desc_defaults(desc, &d, err));
    ppd__enc_widths(&d, width, &nl);
    *n = ppd__enc_layout(&d, width, nl, NULL, NULL);
    return PPD_OK;
}

/* torch default init: U(+-1/sqrt(fan_in)) for weights and biases, PReLU 0.25. */
static void ppd__enc_uniform(ppd_rng *rng, float *w, size_t n, double bound) {
    size_t i;
    for (i = 0; i < n; i++) w[i] = (float)((2.0 * ppd_rng_uniform(rng) - 1.0) * bound);
}

static ppd_status ppd__enc_init_weights(ppd_enc *enc, ppd_rng *rng) {
    const ppd_enc_desc *d;
    int i, cin = 1;
    if (!enc || !enc->params || !rng) return ppd_err_set(enc ? &enc->err : NULL, PPD_ERR_INVALID_ARG, "enc_init_weights: NULL argument");
    d = &enc->d;
    for (i = 0; i < 3; i++) {
        size_t fan = (size_t)cin * d->kernels[i], j;
        double bnd = 1.0 / sqrt((double)fan);
        ppd__enc_uniform(rng, enc->p.cw[i], (size_t)d->filters[i] * fan, bnd);
        ppd__enc_uniform(rng, enc->p.cb[i], (size_t)d->filters[i], bnd);
        for (j = 0; j < (size_t)d->filters[i]; j++) enc->p.ca[i][j] = 0.25f;
        cin = d->filters[i];
    }
    for (i = 0; i < enc->n_layers; i++) {
        double bnd = 1.0 / sqrt((double)enc->width[i]);
        int j;
        ppd__enc_uniform(rng, enc->p.mw[i], (size_t)enc->width[i + 1] * enc->width[i], bnd);
        ppd__enc_uniform(rng, enc->p.mb[i], (size_t)enc->width[i + 1], bnd);
        if (i < enc->n_layers - 1) for (j = 0; j < enc->width[i + 1]; j++) enc->p.ma[i][j] = 0.25f;
    }
    enc->aux_mean = 0.0f; enc->aux_std = 1.0f;
    for (i = 0; i < d->n_latent; i++) { enc->theta_mean[i] = 0.0f; enc->theta_std[i] = 1.0f; }
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_create(ppd_enc *enc, const ppd_enc_desc *desc, ppd_rng *rng, ppd_err *err) {
    ppd_enc_desc d;
    size_t np;
    int i;
    if (!enc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_create: enc is NULL");
    memset(enc, 0, sizeof *enc);
    PPD__TRY(ppd_enc_desc_defaults(desc, &d, err));
    enc->d = d;
    ppd__enc_widths(&d, enc->width, &enc->n_layers);
    enc->len[0] = ppd__enc_conv_len(d.n_in, d.kernels[0]);
    enc->len[1] = ppd__enc_pool_len(enc->len[0], d.pools[0]);
    enc->len[2] = ppd__enc_conv_len(enc->len[1], d.kernels[1]);
    enc->len[3] = ppd__enc_pool_len(enc->len[2], d.pools[1]);
    enc->len[4] = ppd__enc_conv_len(enc->len[3], d.kernels[2]);
    enc->len[5] = enc->width[0];
    np = ppd__enc_layout(&d, enc->width, enc->n_layers, NULL, NULL);
    enc->n_params = np;
    enc->params = (float *)ppd_calloc(&d.allocator, np, sizeof(float));
    enc->grads = (float *)ppd_calloc(&d.allocator, np, sizeof(float));
    enc->theta_mean = (float *)ppd_calloc(&d.allocator, (size_t)d.n_latent, sizeof(float));
    enc->theta_std = (float *)ppd_calloc(&d.allocator, (size_t)d.n_latent, sizeof(float));
    if (!enc->params || !enc->grads || !enc->theta_mean || !enc->theta_std) {
        ppd_enc_destroy(enc);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "enc_create: %lu parameters", (unsigned long)np);
    }
    ppd__enc_layout(&d, enc->width, enc->n_layers, enc->params, &enc->p);
    ppd__enc_layout(&d, enc->width, enc->n_layers, enc->grads, &enc->g);
    enc->aux_mean = 0.0f; enc->aux_std = 1.0f;
    for (i = 0; i < d.n_latent; i++) enc->theta_std[i] = 1.0f;
    if (rng) PPD__TRY(ppd_enc_init_weights(enc, rng, err));
    return PPD_OK;
}

PPD_API void ppd_enc_destroy(ppd_enc *enc) {
    if (!enc) return;
    ppd_free(&enc->d.allocator, enc->params);
    ppd_free(&enc->d.allocator, enc->grads);
    ppd_free(&enc->d.allocator, enc->theta_mean);
    ppd_free(&enc->d.allocator, enc->theta_std);
    enc->params = enc->grads = enc->theta_mean = enc->theta_std = NULL;
}

/* ---- workspace ---- */

/* Carve n elements of size sz from *cur (64-byte aligned). base NULL: count. */
static void *ppd__enc_carve(unsigned char *base, size_t *cur, size_t n, size_t sz) {
    size_t at = (*cur + 63) & ~(size_t)63;
    *cur = at + n * sz;
    return base ? (void *)(base + at) : NULL;
}

static size_t ppd__enc_chunk_layout(const ppd_enc *e, int train, int G, unsigned char *base, ppd__enc_chunk *c) {
    const ppd_enc_desc *d = &e->d;
    size_t cur = 0, fs = sizeof(float), g = (size_t)G;
    const int *len = e->len;
    int F0 = d->filters[0], F1 = d->filters[1], F2 = d->filters[2], i, drop = d->dropout > 0.0f, wmax = 0;
    size_t n1 = (size_t)F0 * len[0], n2 = (size_t)F1 * len[2], n3 = (size_t)F2 * len[4];
    size_t c2 = (size_t)F0 * d->kernels[1] * len[2], c3 = (size_t)F1 * d->kernels[2] * len[4];
    c->xp = (float *)ppd__enc_carve(base, &cur, g * ((size_t)d->n_in + 2 * (size_t)(d->kernels[0] / 2)), fs);
    c->nrm = (double *)ppd__enc_carve(base, &cur, g, sizeof(double));
    c->xh[0] = (float *)ppd__enc_carve(base, &cur, g * n1, fs);
    c->xh[1] = (float *)ppd__enc_carve(base, &cur, g * n2, fs);
    c->xh[2] = (float *)ppd__enc_carve(base, &cur, g * n3, fs);
    c->rs[0] = (float *)ppd__enc_carve(base, &cur, g * F0, fs);
    c->rs[1] = (float *)ppd__enc_carve(base, &cur, g * F1, fs);
    c->rs[2] = (float *)ppd__enc_carve(base, &cur, g * F2, fs);
    c->pl[0] = (float *)ppd__enc_carve(base, &cur, g * F0 * len[1], fs);
    c->pl[1] = (float *)ppd__enc_carve(base, &cur, g * F1 * len[3], fs);
    c->am[0] = (int *)ppd__enc_carve(base, &cur, g * F0 * len[1], sizeof(int));
    c->am[1] = (int *)ppd__enc_carve(base, &cur, g * F1 * len[3], sizeof(int));
    c->col[0] = (float *)ppd__enc_carve(base, &cur, g * c2, fs);
    c->col[1] = (float *)ppd__enc_carve(base, &cur, g * c3, fs);
    c->z3 = (float *)ppd__enc_carve(base, &cur, g * n3, fs);
    c->row = (float *)ppd__enc_carve(base, &cur, (size_t)PPD__MAX(len[0], len[2]), fs);
    c->sm = (float *)ppd__enc_carve(base, &cur, g * (F2 / 2) * len[4], fs);
    for (i = 0; i <= e->n_layers; i++) {
        c->act[i] = (float *)ppd__enc_carve(base, &cur, g * e->width[i], fs);
        if (e->width[i] > wmax) wmax = e->width[i];
    }
    for (i = 0; i < e->n_layers; i++) c->pre[i] = (float *)ppd__enc_carve(base, &cur, g * e->width[i + 1], fs);
    for (i = 0; i < 3; i++) c->dm[i] = NULL;
    for (i = 0; i <= PPD_ENC_MAX_HIDDEN; i++) c->dmm[i] = NULL;
    c->dz = c->dcol = c->dpl = c->dlat = c->dfeat = NULL; c->dv[0] = c->dv[1] = NULL;
    if (train) {
        size_t mz = PPD__MAX(n1, g * PPD__MAX(n2, n3)), mc = g * PPD__MAX(c2, c3);
        size_t mp = PPD__MAX((size_t)F0 * len[1], (size_t)F1 * len[3]);
        if (drop) {
            c->dm[0] = (float *)ppd__enc_carve(base, &cur, g * n1, fs);
            c->dm[1] = (float *)ppd__enc_carve(base, &cur, g * n2, fs);
            c->dm[2] = (float *)ppd__enc_carve(base, &cur, g * n3, fs);
            for (i = 0; i < e->n_layers; i++) c->dmm[i] = (float *)ppd__enc_carve(base, &cur, g * e->width[i + 1], fs);
        }
        c->dz = (float *)ppd__enc_carve(base, &cur, mz, fs);
        c->dcol = (float *)ppd__enc_carve(base, &cur, mc, fs);
        c->dpl = (float *)ppd__enc_carve(base, &cur, mp, fs);
        c->dlat = (float *)ppd__enc_carve(base, &cur, g * d->n_latent, fs);
        c->dfeat = (float *)ppd__enc_carve(base, &cur, g * e->width[0], fs);
        c->dv[0] = (float *)ppd__enc_carve(base, &cur, (size_t)wmax, fs);
        c->dv[1] = (float *)ppd__enc_carve(base, &cur, (size_t)wmax, fs);
    }
    return cur + 64;
}

/* Spectra per GEMM group: enough columns for conv3 to fill the GEMM's
   32-wide tiles (G L3 >= ~256), at most 8, and <= ~64 MB of activations. */
static int ppd__enc_group(const ppd_enc *e) {
    const ppd_enc_desc *d = &e->d;
    double per = (double)d->filters[0] * e->len[0] * 3 + (double)d->filters[0] * d->kernels[1] * e->len[2] * 2 +
                 (double)d->filters[1] * e->len[2] * 3 + (double)d->filters[1] * d->kernels[2] * e->len[4] * 2;
    int G = (256 + e->len[4] - 1) / e->len[4];
    if (G > 8) G = 8;
    while (G > 1 && per * 4.0 * G > 64e6) G--;
    return G < 1 ? 1 : G;
}

static void ppd__enc_sig(const ppd_enc *e, int *sig) {
    int i;
    sig[0] = e->d.n_in;
    for (i = 0; i < 5; i++) sig[i + 1] = e->len[i];
    sig[6] = e->width[0];
    sig[7] = e->d.dropout > 0.0f;
}

static ppd_status ppd__enc_ws_make(ppd_enc_ws *ws, const ppd_enc *enc, int n_threads, int train, ppd_err *err) {
    int i;
    if (!ws) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_ws_create: ws is NULL");
    memset(ws, 0, sizeof *ws);
    if (!enc || !enc->params) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_ws_create: encoder not created");
    if (n_threads < 1) n_threads = 1;
    if (n_threads > 256) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_ws_create: n_threads = %d > 256", n_threads);
    ws->n_threads = n_threads;
    ws->n_chunks = ppd__enc_n_chunks(n_threads);
    ws->train = train;
    ws->n_params = enc->n_params;
    ws->group = ppd__enc_group(enc);
    ppd__enc_sig(enc, ws->sig);
    ws->allocator = enc->d.allocator;
    ws->chunk = (ppd__enc_chunk *)ppd_calloc(&ws->allocator, (size_t)n_threads, sizeof(ppd__enc_chunk));
    ws->res = (ppd__enc_res *)ppd_calloc(&ws->allocator, (size_t)ws->n_chunks, sizeof(ppd__enc_res));
    if (!ws->chunk || !ws->res) { ppd_enc_ws_destroy(ws); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "enc_ws_create: chunks"); }
    for (i = 0; i < n_threads; i++) {
        ppd__enc_chunk *c = &ws->chunk[i];
        size_t nb = ppd__enc_chunk_layout(enc, train, ws->group, NULL, c);
        c->mem = (unsigned char *)ppd_malloc(&ws->allocator, nb);
        if (!c->mem) { ppd_enc_ws_destroy(ws); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "enc_ws_create: %lu bytes", (unsigned long)nb); }
        {   /* align the carve base to 64 bytes */
            unsigned char *b = (unsigned char *)(((uintptr_t)c->mem + 63) & ~(uintptr_t)63);
            ppd__enc_chunk_layout(enc, train, ws->group, b, c);
        }
    }
    if (train && ws->n_chunks > 1) {
        ws->gblk = (float *)ppd_calloc(&ws->allocator, (size_t)(ws->n_chunks - 1) * enc->n_params, sizeof(float));
        if (!ws->gblk) { ppd_enc_ws_destroy(ws); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "enc_ws_create: gradient blocks"); }
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_ws_create(ppd_enc_ws *ws, const ppd_enc *enc, int n_threads, ppd_err *err) {
    return ppd__enc_ws_make(ws, enc, n_threads, 0, err);
}
PPD_API ppd_status ppd_enc_ws_create_train(ppd_enc_ws *ws, const ppd_enc *enc, int n_threads, ppd_err *err) {
    return ppd__enc_ws_make(ws, enc, n_threads, 1, err);
}
PPD_API void ppd_enc_ws_destroy(ppd_enc_ws *ws) {
    int i;
    if (!ws) return;
    if (ws->chunk) for (i = 0; i < ws->n_threads; i++) ppd_free(&ws->allocator, ws->chunk[i].mem);
    ppd_free(&ws->allocator, ws->chunk);
    ppd_free(&ws->allocator, ws->res);
    ppd_free(&ws->allocator, ws->gblk);
    ws->chunk = NULL; ws->res = NULL; ws->gblk = NULL;
}

/* ---- kernels (one spectrum) ---- */

/* The per-group forward and backward passes (block 1's direct convolution,
   instance norm, PReLU, pooling, im2col, and the reductions below, inlined
   into them) are compiled for several ISAs (PPD__HOT, >>core); the GEMMs
   inside dispatch on their own (>>gemm). */
#define PPD__ENC_HOT PPD__HOT

/* Reductions with PPD__ENC_LANES independent partial sums, so the compiler
   vectorises them without reassociating (no -ffast-math); the order is
   fixed, so results stay deterministic. */
#define PPD__ENC_LANES 16
static double ppd__enc_sum(const float *PPD_RESTRICT a, int n) {
    float acc[PPD__ENC_LANES];
    double s = 0.0;
    int l, k;
    for (k = 0; k < PPD__ENC_LANES; k++) acc[k] = 0.0f;
    for (l = 0; l + PPD__ENC_LANES <= n; l += PPD__ENC_LANES)
        for (k = 0; k < PPD__ENC_LANES; k++) acc[k] += a[l + k];
    for (k = 0; k < PPD__ENC_LANES; k++) s += (double)acc[k];
    for (; l < n; l++) s += (double)a[l];
    return s;
}
static double ppd__enc_dot(const float *PPD_RESTRICT a, const float *PPD_RESTRICT b, int n) {
    float acc[PPD__ENC_LANES];
    double s = 0.0;
    int l, k;
    for (k = 0; k < PPD__ENC_LANES; k++) acc[k] = 0.0f;
    for (l = 0; l + PPD__ENC_LANES <= n; l += PPD__ENC_LANES)
        for (k = 0; k < PPD__ENC_LANES; k++) acc[k] += a[l + k] * b[l + k];
    for (k = 0; k < PPD__ENC_LANES; k++) s += (double)acc[k];
    for (; l < n; l++) s += (double)a[l] * (double)b[l];
    return s;
}
/* sum (a - m)^2 */
static double ppd__enc_sqdev(const float *PPD_RESTRICT a, float m, int n) {
    float acc[PPD__ENC_LANES];
    double s = 0.0;
    int l, k;
    for (k = 0; k < PPD__ENC_LANES; k++) acc[k] = 0.0f;
    for (l = 0; l + PPD__ENC_LANES <= n; l += PPD__ENC_LANES)
        for (k = 0; k < PPD__ENC_LANES; k++) { float t = a[l + k] - m; acc[k] += t * t; }
    for (k = 0; k < PPD__ENC_LANES; k++) s += (double)acc[k];
    for (; l < n; l++) { double t = a[l] - m; s += t * t; }
    return s;
}

/* y(L) row <- (y + b - mean) * rstd (two-pass, biased variance, eps 1e-5);
   returns rstd. The bias cancels mathematically; it is added anyway so the
   forward is the torch one bit for bit in exact arithmetic. */
static float ppd__enc_instnorm_row(float *PPD_RESTRICT y, float b, int L) {
    float m, r;
    int l;
    if (b != 0.0f) for (l = 0; l < L; l++) y[l] += b;
    m = (float)(ppd__enc_sum(y, L) / L);
    r = (float)(1.0 / sqrt(ppd__enc_sqdev(y, m, L) / L + 1e-5));
    for (l = 0; l < L; l++) y[l] = (y[l] - m) * r;
    return r;
}

/* dx = rstd (dy - mean(dy) - xh mean(dy xh)), in place on dy. */
static void ppd__enc_instnorm_back_row(float *PPD_RESTRICT dy, const float *PPD_RESTRICT xh, float r, int L) {
    float a = (float)(ppd__enc_sum(dy, L) / L), b = (float)(ppd__enc_dot(dy, xh, L) / L);
    int l;
    for (l = 0; l < L; l++) dy[l] = r * (dy[l] - a - xh[l] * b);
}

/* v(L) = PReLU(x; slope a) * mask (mask may be NULL). */
static void ppd__enc_prelu_row(const float *PPD_RESTRICT x, const float *PPD_RESTRICT mask, float a, int L,
                               float *PPD_RESTRICT v) {
    int l;
    for (l = 0; l < L; l++) v[l] = x[l] > 0.0f ? x[l] : a * x[l];
    if (mask) for (l = 0; l < L; l++) v[l] *= mask[l];
}

/* Max-pool of one row v(L) (size = stride = Q, pad Q/2 with -inf) ->
   out(P), first argmax positions am(P). */
static void ppd__enc_pool_row(const float *PPD_RESTRICT v, int L, int Q, int P, float *PPD_RESTRICT out, int *PPD_RESTRICT am) {
    int j, l, pad = Q / 2;
    for (j = 0; j < P; j++) {
        int lo = j * Q - pad, hi = lo + Q, arg;
        float best;
        if (lo < 0) lo = 0;
        if (hi > L) hi = L;
        best = v[lo]; arg = lo;
        for (l = lo + 1; l < hi; l++) {
            int take = v[l] > best;
            best = take ? v[l] : best;
            arg = take ? l : arg;
        }
        out[j] = best;
        am[j] = arg;
    }
}

/* col(C K, Lo) with row stride ldc from x(C, Lin), zero padding pad, stride 1. */
static void ppd__enc_im2col(const float *x, int C, int Lin, int K, int pad, int Lo, float *col, int ldc) {
    int c, t, l;
    for (c = 0; c < C; c++)
        for (t = 0; t < K; t++) {
            float *PPD_RESTRICT dst = col + ((size_t)c * K + t) * ldc;
            const float *PPD_RESTRICT src = x + (size_t)c * Lin;
            int off = t - pad, lo = off < 0 ? -off : 0, hi = Lin - off < Lo ? Lin - off : Lo;
            if (hi < lo) hi = lo;
            for (l = 0; l < lo; l++) dst[l] = 0.0f;
            for (l = lo; l < hi; l++) dst[l] = src[l + off];
            for (l = hi; l < Lo; l++) dst[l] = 0.0f;
        }
}

/* dx(C, Lin) = col2im(dcol(C K, Lo), row stride ldc) (overwrites dx). */
static void ppd__enc_col2im(const float *dcol, int C, int Lin, int K, int pad, int Lo, int ldc, float *dx) {
    int c, t, l;
    memset(dx, 0, (size_t)C * Lin * sizeof(float));
    for (c = 0; c < C; c++)
        for (t = 0; t < K; t++) {
            const float *PPD_RESTRICT src = dcol + ((size_t)c * K + t) * ldc;
            float *PPD_RESTRICT dst = dx + (size_t)c * Lin;
            int off = t - pad, lo = off < 0 ? -off : 0, hi = Lin - off < Lo ? Lin - off : Lo;
            for (l = lo; l < hi; l++) dst[l + off] += src[l];
        }
}

/* Dropout masks of group member g from r, in a fixed order. */
static void ppd__enc_fill_masks(const ppd_enc *e, ppd__enc_chunk *c, int g, ppd_rng *r) {
    float p = e->d.dropout, keep = 1.0f / (1.0f - p);
    size_t n[3], i;
    int b, k;
    n[0] = (size_t)e->d.filters[0] * e->len[0];
    n[1] = (size_t)e->d.filters[1] * e->len[2];
    n[2] = (size_t)e->d.filters[2] * e->len[4];
    for (b = 0; b < 3; b++) {
        float *m = c->dm[b] + (size_t)g * n[b];
        for (i = 0; i < n[b]; i++) m[i] = ppd_rng_uniform_f(r) < p ? 0.0f : keep;
    }
    for (k = 0; k < e->n_layers; k++) {
        float *m = c->dmm[k] + (size_t)g * e->width[k + 1];
        for (i = 0; i < (size_t)e->width[k + 1]; i++) m[i] = ppd_rng_uniform_f(r) < p ? 0.0f : keep;
    }
}

/* Forward of gn <= G spectra x(gn, L); latents land in act[n_layers]
   (gn x S). masks: use the dropout masks. A bad input returns
   PPD_ERR_NOT_FINITE with its group index in *bad. */
PPD__ENC_HOT static ppd_status ppd__enc_fwdG(const ppd_enc *e, ppd__enc_chunk *c, const float *x, int gn, int masks, int *bad) {
    const ppd_enc_desc *d = &e->d;
    const ppd_enc_params *P = &e->p;
    const int *len = e->len;
    int L = d->n_in, F0 = d->filters[0], F1 = d->filters[1], F2 = d->filters[2], nf = F2 / 2;
    int K0 = d->kernels[0], K1 = d->kernels[1], K2 = d->kernels[2], p0 = K0 / 2;
    int ld2 = gn * len[2], ld3 = gn * len[4], sxp = L + 2 * p0, o, l, t, k, i, g;
    size_t n1 = (size_t)F0 * len[0], n2 = (size_t)F1 * len[2], n3 = (size_t)F2 * len[4];
    /* block 1 per spectrum, then its im2col into the group's conv2 matrix */
    for (g = 0; g < gn; g++) {
        const float *xg = x + (size_t)g * L;
        float *xp = c->xp + (size_t)g * sxp, *xh = c->xh[0] + (size_t)g * n1, inv;
        double s = 0.0, norm;
        for (l = 0; l < L; l++) {
            if (!isfinite(xg[l])) { *bad = g; return PPD_ERR_NOT_FINITE; }
            s += fabs((double)xg[l]);
        }
        norm = s / L;
        if (!(norm > 0.0) || !isfinite(norm) || !isfinite(1.0 / norm)) { *bad = g; return PPD_ERR_NOT_FINITE; }
        c->nrm[g] = norm;
        inv = (float)(1.0 / norm);
        for (l = 0; l < p0; l++) xp[l] = 0.0f;
        for (l = 0; l < L; l++) xp[p0 + l] = xg[l] * inv;
        for (l = p0 + L; l < sxp; l++) xp[l] = 0.0f;
        for (o = 0; o < F0; o++) {   /* direct conv: one input channel */
            float *y = xh + (size_t)o * len[0];
            const float *w = P->cw[0] + (size_t)o * K0;
            for (l = 0; l < len[0]; l++) y[l] = 0.0f;
            for (t = 0; t < K0; t++) {
                float wt = w[t];
                const float *xs = xp + t;
                for (l = 0; l < len[0]; l++) y[l] += wt * xs[l];
            }
            c->rs[0][(size_t)g * F0 + o] = ppd__enc_instnorm_row(y, P->cb[0][o], len[0]);
            ppd__enc_prelu_row(y, masks ? c->dm[0] + (size_t)g * n1 + (size_t)o * len[0] : NULL, P->ca[0][o], len[0], c->row);
            ppd__enc_pool_row(c->row, len[0], d->pools[0], len[1], c->pl[0] + ((size_t)g * F0 + o) * len[1],
                              c->am[0] + ((size_t)g * F0 + o) * len[1]);
        }
        ppd__enc_im2col(c->pl[0] + (size_t)g * F0 * len[1], F0, len[1], K1, K1 / 2, len[2], c->col[0] + (size_t)g * len[2], ld2);
    }
    /* block 2: one GEMM for the group */
    PPD__TRY(ppd_sgemm(0, 0, F1, ld2, F0 * K1, 1.0f, P->cw[1], F0 * K1, c->col[0], ld2, 0.0f, c->xh[1], ld2));
    for (g = 0; g < gn; g++) {
        for (o = 0; o < F1; o++) {
            float *y = c->xh[1] + (size_t)o * ld2 + (size_t)g * len[2];
            c->rs[1][(size_t)g * F1 + o] = ppd__enc_instnorm_row(y, P->cb[1][o], len[2]);
            ppd__enc_prelu_row(y, masks ? c->dm[1] + (size_t)g * n2 + (size_t)o * len[2] : NULL, P->ca[1][o], len[2], c->row);
            ppd__enc_pool_row(c->row, len[2], d->pools[1], len[3], c->pl[1] + ((size_t)g * F1 + o) * len[3],
                              c->am[1] + ((size_t)g * F1 + o) * len[3]);
        }
        ppd__enc_im2col(c->pl[1] + (size_t)g * F1 * len[3], F1, len[3], K2, K2 / 2, len[4], c->col[1] + (size_t)g * len[4], ld3);
    }
    /* block 3 */
    PPD__TRY(ppd_sgemm(0, 0, F2, ld3, F1 * K2, 1.0f, P->cw[2], F1 * K2, c->col[1], ld3, 0.0f, c->xh[2], ld3));
    for (g = 0; g < gn; g++) {
        float *feat = c->act[0] + (size_t)g * e->width[0];
        for (o = 0; o < F2; o++) {
            size_t at = (size_t)o * ld3 + (size_t)g * len[4];
            c->rs[2][(size_t)g * F2 + o] = ppd__enc_instnorm_row(c->xh[2] + at, P->cb[2][o], len[4]);
            ppd__enc_prelu_row(c->xh[2] + at, masks ? c->dm[2] + (size_t)g * n3 + (size_t)o * len[4] : NULL, P->ca[2][o], len[4],
                               c->z3 + at);
        }
        /* attention: f_k = sum_l h_{k,l} softmax_l(a_{k,l}) */
        for (k = 0; k < nf; k++) {
            size_t at = (size_t)k * ld3 + (size_t)g * len[4];
            const float *h = c->z3 + at, *a = c->z3 + at + (size_t)nf * ld3;
            float *sm = c->sm + at, mx = a[0];
            double se = 0.0, f = 0.0;
            for (l = 1; l < len[4]; l++) if (a[l] > mx) mx = a[l];
            for (l = 0; l < len[4]; l++) { sm[l] = expf(a[l] - mx); se += (double)sm[l]; }
            for (l = 0; l < len[4]; l++) { sm[l] = (float)((double)sm[l] / se); f += (double)h[l] * (double)sm[l]; }
            feat[k] = (float)f;
        }
        if (!d->paper_exact) feat[nf] = (float)((log10(c->nrm[g]) - (double)e->aux_mean) / (double)e->aux_std);
        /* MLP */
        for (i = 0; i < e->n_layers; i++) {
            int ni = e->width[i], no = e->width[i + 1], last = i == e->n_layers - 1;
            const float *in = c->act[i] + (size_t)g * ni;
            float *pre = c->pre[i] + (size_t)g * no, *out = c->act[i + 1] + (size_t)g * no;
            for (o = 0; o < no; o++) pre[o] = (float)ppd__enc_dot(P->mw[i] + (size_t)o * ni, in, ni) + P->mb[i][o];
            if (last) for (o = 0; o < no; o++) out[o] = pre[o];
            else for (o = 0; o < no; o++) out[o] = pre[o] > 0.0f ? pre[o] : P->ma[i][o] * pre[o];
            if (masks) { const float *m = c->dmm[i] + (size_t)g * no; for (o = 0; o < no; o++) out[o] *= m[o]; }
        }
    }
    return PPD_OK;
}

/* PReLU(+mask) backward over n values: dz holds d(out); becomes d(in).
   Adds the slope gradient into *da. */
static void ppd__enc_prelu_back(float *PPD_RESTRICT dz, const float *PPD_RESTRICT x, const float *mask, float a, int n, float *da) {
    float acc[PPD__ENC_LANES];
    double ga = 0.0;
    int l, k;
    if (mask) for (l = 0; l < n; l++) dz[l] *= mask[l];
    for (k = 0; k < PPD__ENC_LANES; k++) acc[k] = 0.0f;
    for (l = 0; l + PPD__ENC_LANES <= n; l += PPD__ENC_LANES)
        for (k = 0; k < PPD__ENC_LANES; k++) acc[k] += x[l + k] > 0.0f ? 0.0f : dz[l + k] * x[l + k];
    for (k = 0; k < PPD__ENC_LANES; k++) ga += (double)acc[k];
    for (; l < n; l++) ga += (double)(x[l] > 0.0f ? 0.0f : dz[l] * x[l]);
    for (l = 0; l < n; l++) dz[l] = x[l] > 0.0f ? dz[l] : a * dz[l];
    *da += (float)ga;
}

/* Backward of the group after ppd__enc_fwdG (same chunk), given
   c->dlat (gn x S); adds into the gradient block G. */
PPD__ENC_HOT static ppd_status ppd__enc_bwdG(const ppd_enc *e, ppd__enc_chunk *c, int gn, int masks, const ppd_enc_params *G) {
    const ppd_enc_desc *d = &e->d;
    const ppd_enc_params *P = &e->p;
    const int *len = e->len;
    int F0 = d->filters[0], F1 = d->filters[1], F2 = d->filters[2], nf = F2 / 2, S = d->n_latent;
    int K0 = d->kernels[0], K1 = d->kernels[1], K2 = d->kernels[2], sxp = d->n_in + 2 * (K0 / 2);
    int ld2 = gn * len[2], ld3 = gn * len[4], i, o, k, l, t, j, g;
    size_t n1 = (size_t)F0 * len[0], n2 = (size_t)F1 * len[2], n3 = (size_t)F2 * len[4];
    float *dz = c->dz;
    for (g = 0; g < gn; g++) {
        float *dout = c->dv[0], *din = c->dv[1];
        /* MLP */
        for (o = 0; o < S; o++) dout[o] = c->dlat[(size_t)g * S + o];
        for (i = e->n_layers - 1; i >= 0; i--) {
            int ni = e->width[i], no = e->width[i + 1], last = i == e->n_layers - 1;
            const float *in = c->act[i] + (size_t)g * ni, *pre = c->pre[i] + (size_t)g * no;
            if (masks) { const float *m = c->dmm[i] + (size_t)g * no; for (o = 0; o < no; o++) dout[o] *= m[o]; }
            if (!last)
                for (o = 0; o < no; o++)
                    if (!(pre[o] > 0.0f)) { G->ma[i][o] += dout[o] * pre[o]; dout[o] *= P->ma[i][o]; }
            for (k = 0; k < ni; k++) din[k] = 0.0f;
            for (o = 0; o < no; o++) {
                const float *w = P->mw[i] + (size_t)o * ni;
                float *gw = G->mw[i] + (size_t)o * ni, go = dout[o];
                G->mb[i][o] += go;
                for (k = 0; k < ni; k++) { gw[k] += go * in[k]; din[k] += go * w[k]; }
            }
            { float *tmp = dout; dout = din; din = tmp; }
        }
        /* attention: dout holds d(features); the aux input has no upstream */
        for (k = 0; k < nf; k++) {
            size_t at = (size_t)k * ld3 + (size_t)g * len[4];
            const float *h = c->z3 + at, *sm = c->sm + at;
            float *dh = dz + at, *da = dz + at + (size_t)nf * ld3;
            float df = dout[k], f = c->act[0][(size_t)g * e->width[0] + k];
            for (l = 0; l < len[4]; l++) { dh[l] = df * sm[l]; da[l] = sm[l] * df * (h[l] - f); }
        }
        /* block 3: PReLU, instnorm */
        for (o = 0; o < F2; o++) {
            size_t at = (size_t)o * ld3 + (size_t)g * len[4];
            ppd__enc_prelu_back(dz + at, c->xh[2] + at, masks ? c->dm[2] + (size_t)g * n3 + (size_t)o * len[4] : NULL,
                                P->ca[2][o], len[4], &G->ca[2][o]);
            ppd__enc_instnorm_back_row(dz + at, c->xh[2] + at, c->rs[2][(size_t)g * F2 + o], len[4]);
            G->cb[2][o] += (float)ppd__enc_sum(dz + at, len[4]);
        }
    }
    /* conv3 for the group */
    PPD__TRY(ppd_sgemm(0, 1, F2, F1 * K2, ld3, 1.0f, dz, ld3, c->col[1], ld3, 1.0f, G->cw[2], F1 * K2));
    PPD__TRY(ppd_sgemm(1, 0, F1 * K2, ld3, F2, 1.0f, P->cw[2], F1 * K2, dz, ld3, 0.0f, c->dcol, ld3));
    /* pool 2 -> block 2 */
    memset(dz, 0, (size_t)F1 * ld2 * sizeof(float));
    for (g = 0; g < gn; g++) {
        const int *am = c->am[1] + (size_t)g * F1 * len[3];
        ppd__enc_col2im(c->dcol + (size_t)g * len[4], F1, len[3], K2, K2 / 2, len[4], ld3, c->dpl);
        for (o = 0; o < F1; o++) {
            float *dr = dz + (size_t)o * ld2 + (size_t)g * len[2];
            for (j = 0; j < len[3]; j++) dr[am[(size_t)o * len[3] + j]] += c->dpl[(size_t)o * len[3] + j];
        }
        for (o = 0; o < F1; o++) {
            size_t at = (size_t)o * ld2 + (size_t)g * len[2];
            ppd__enc_prelu_back(dz + at, c->xh[1] + at, masks ? c->dm[1] + (size_t)g * n2 + (size_t)o * len[2] : NULL,
                                P->ca[1][o], len[2], &G->ca[1][o]);
            ppd__enc_instnorm_back_row(dz + at, c->xh[1] + at, c->rs[1][(size_t)g * F1 + o], len[2]);
            G->cb[1][o] += (float)ppd__enc_sum(dz + at, len[2]);
        }
    }
    PPD__TRY(ppd_sgemm(0, 1, F1, F0 * K1, ld2, 1.0f, dz, ld2, c->col[0], ld2, 1.0f, G->cw[1], F0 * K1));
    PPD__TRY(ppd_sgemm(1, 0, F0 * K1, ld2, F1, 1.0f, P->cw[1], F0 * K1, dz, ld2, 0.0f, c->dcol, ld2));
    /* pool 1 -> block 1, per spectrum (dz is free again) */
    for (g = 0; g < gn; g++) {
        const int *am = c->am[0] + (size_t)g * F0 * len[1];
        const float *xh = c->xh[0] + (size_t)g * n1, *xp = c->xp + (size_t)g * sxp;
        ppd__enc_col2im(c->dcol + (size_t)g * len[2], F0, len[1], K1, K1 / 2, len[2], ld2, c->dpl);
        memset(dz, 0, n1 * sizeof(float));
        for (o = 0; o < F0; o++)
            for (j = 0; j < len[1]; j++) dz[(size_t)o * len[0] + am[(size_t)o * len[1] + j]] += c->dpl[(size_t)o * len[1] + j];
        for (o = 0; o < F0; o++) {
            float *gr = dz + (size_t)o * len[0], *gw = G->cw[0] + (size_t)o * K0;
            ppd__enc_prelu_back(gr, xh + (size_t)o * len[0], masks ? c->dm[0] + (size_t)g * n1 + (size_t)o * len[0] : NULL,
                                P->ca[0][o], len[0], &G->ca[0][o]);
            ppd__enc_instnorm_back_row(gr, xh + (size_t)o * len[0], c->rs[0][(size_t)g * F0 + o], len[0]);
            G->cb[0][o] += (float)ppd__enc_sum(gr, len[0]);
            for (t = 0; t < K0; t++) gw[t] += (float)ppd__enc_dot(gr, xp + t, len[0]);
        }
    }
    return PPD_OK;
}

/* ---- batch drivers ---- */

static ppd_status ppd__enc_check_ws(const ppd_enc *enc, const ppd_enc_ws *ws, int need_train, ppd_err *err) {
    if (!enc || !enc->params) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: encoder not created");
    if (!ws || !ws->chunk) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: workspace not created");
    {
        int sig[8], i, same = ws->n_params == enc->n_params;
        ppd__enc_sig(enc, sig);
        for (i = 0; i < 8; i++) same &= sig[i] == ws->sig[i];
        if (!same)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: workspace made for another encoder (n_in %d, %lu parameters; "
                               "this one n_in %d, %lu)", ws->sig[0], (unsigned long)ws->n_params, enc->d.n_in,
                               (unsigned long)enc->n_params);
    }
    if (need_train && !ws->train)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc: loss_grad needs a workspace from ppd_enc_ws_create_train");
    return PPD_OK;
}

static ppd_status ppd__enc_chunk_err(const ppd_enc_ws *ws, ppd_err *err) {
    int c;
    for (c = 0; c < ws->n_chunks; c++) {
        const ppd__enc_res *ch = &ws->res[c];
        if (ch->st == PPD_ERR_NOT_FINITE)
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "enc: spectrum %d has a non-finite value or a zero norm", ch->bad);
        if (ch->st != PPD_OK)
            return ppd_err_set(err, ch->st, "enc: %s in spectrum %d", ppd_status_str(ch->st), ch->bad);
    }
    return PPD_OK;
}

/* After a region over the T chunks run by `team` threads since t0: the
   measurement for the team choice (slot 0 inference, 1 training). A call
   with fewer than 2 chunks of work made no choice (and a batch-1 call's
   time per spectrum is not that of a batch), so it records nothing. c0:
   the process CPU clock at the start when ppd__team_cpu_start asked for it
   (a team of n's CPU time estimates 1 thread's wall time), else < 0. */
static void ppd__enc_team_done(ppd_enc_ws *ws, int slot, int T, int n, int team, double t0, double c0) {
    double w = ppd__team_clock() - t0;
    if (PPD__MIN(T, n) < 2) return;
    ppd__team_record(&ws->chunk[0].team[slot], team, w, (double)n, c0 >= 0.0 ? ppd__team_cpu() - c0 : 0.0);
}

PPD_API ppd_status ppd_enc_forward(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, int n,
                                   float *latent, ppd_err *err) {
    int T, C, c, team;
    double t0, c0;
    PPD__TRY(ppd__enc_check_ws(enc, ws, 0, err));
    if (!x || !latent || n < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_forward: x, latent must be non-NULL and n = %d >= 1", n);
    T = ws->n_threads; C = ws->n_chunks;
    team = ppd__team_size(&ws->chunk[0].team[0], PPD__MIN(T, n));
    c0 = ppd__team_cpu_start(&ws->chunk[0].team[0], team);
    t0 = ppd__team_clock();
    /* Chunks are fixed by T, and a spectrum's result does not depend on
       which thread's buffers computed it, so the team size (1 or T,
       whichever runs faster here: ppd__team_size) and a dynamic schedule
       (a thread on a busy core takes fewer chunks) change no bit. */
    PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1))
    for (c = 0; c < C; c++) {
        ppd__enc_chunk *ch = &ws->chunk[PPD__GEMM_TID()];
        ppd__enc_res *rs = &ws->res[c];
        int lo = (int)((long)n * c / C), hi = (int)((long)n * (c + 1) / C), i, S = enc->d.n_latent;
        rs->st = PPD_OK; rs->bad = -1;
        for (i = lo; i < hi; i += ws->group) {
            int gn = PPD__MIN(ws->group, hi - i), bad = 0;
            ppd_status s = ppd__enc_fwdG(enc, ch, x + (size_t)i * enc->d.n_in, gn, 0, &bad);
            if (s != PPD_OK) { rs->st = s; rs->bad = i + bad; break; }
            memcpy(latent + (size_t)i * S, ch->act[enc->n_layers], (size_t)gn * S * sizeof(float));
        }
    }
    ppd__enc_team_done(ws, 0, T, n, team, t0, c0);
    return ppd__enc_chunk_err(ws, err);
}

PPD_API ppd_status ppd_enc_predict(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, int n,
                                   float *theta_hat, ppd_err *err) {
    int i, j, S;
    PPD__TRY(ppd_enc_forward(enc, ws, x, n, theta_hat, err));
    S = enc->d.n_latent;
    for (i = 0; i < n; i++)
        for (j = 0; j < S; j++) {
            float *v = theta_hat + (size_t)i * S + j;
            *v = enc->theta_mean[j] + enc->theta_std[j] * *v;
        }
    return PPD_OK;
}

static ppd_status ppd__enc_loss_grad(ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *zt, int n,
                                     uint64_t dropout_seed, uint64_t dropout_stream0, double *loss) {
    int T, C, c, masks, team;
    size_t np, k;
    double tot = 0.0, t0, c0;
    ppd_err *err = enc ? &enc->err : NULL;
    PPD__TRY(ppd__enc_check_ws(enc, ws, 1, err));
    if (!x || !zt || n < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_loss_grad: x, zt must be non-NULL and n = %d >= 1", n);
    T = ws->n_threads; C = ws->n_chunks;
    np = enc->n_params;
    masks = enc->d.dropout > 0.0f;
    team = ppd__team_size(&ws->chunk[0].team[1], PPD__MIN(T, n));   /* see ppd_enc_forward */
    c0 = ppd__team_cpu_start(&ws->chunk[0].team[1], team);
    t0 = ppd__team_clock();
    PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1))
    for (c = 0; c < C; c++) {
        ppd__enc_chunk *ch = &ws->chunk[PPD__GEMM_TID()];   /* buffers: any thread's give the same bits */
        ppd__enc_res *rs = &ws->res[c];
        int lo = (int)((long)n * c / C), hi = (int)((long)n * (c + 1) / C), i, j, g, S = enc->d.n_latent;
        float *gb = c == 0 ? enc->grads : ws->gblk + (size_t)(c - 1) * np;   /* the chunk's own */
        ppd_enc_params G;
        double scale = 2.0 / ((double)n * S);
        rs->st = PPD_OK; rs->bad = -1; rs->loss = 0.0;
        memset(gb, 0, np * sizeof(float));
        ppd__enc_layout(&enc->d, enc->width, enc->n_layers, gb, &G);
        for (i = lo; i < hi; i += ws->group) {
            int gn = PPD__MIN(ws->group, hi - i), bad = 0;
            const float *lat = ch->act[enc->n_layers];
            ppd_status s;
            if (masks)
                for (g = 0; g < gn; g++) {
                    ppd_rng r;
                    ppd_rng_seed(&r, dropout_seed, dropout_stream0 + (uint64_t)(i + g));
                    ppd__enc_fill_masks(enc, ch, g, &r);
                }
            s = ppd__enc_fwdG(enc, ch, x + (size_t)i * enc->d.n_in, gn, masks, &bad);
            if (s == PPD_OK) {
                for (j = 0; j < gn * S; j++) {
                    double r = (double)lat[j] - (double)zt[(size_t)i * S + j];
                    rs->loss += r * r;
                    ch->dlat[j] = (float)(scale * r);
                }
                s = ppd__enc_bwdG(enc, ch, gn, masks, &G);
            }
            if (s != PPD_OK) { rs->st = s; rs->bad = i + bad; break; }
        }
    }
    ppd__enc_team_done(ws, 1, T, n, team, t0, c0);
    PPD__TRY(ppd__enc_chunk_err(ws, err));
    for (c = 0; c < C; c++) tot += ws->res[c].loss;
    if (C > 1) {   /* each gradient summed in chunk order, whichever thread takes a block of them */
        long kb, nkb = (long)((np + 16383) / 16384);
        PPD__OMP(omp parallel for num_threads(team) schedule(static))
        for (kb = 0; kb < nkb; kb++) {
            size_t k0 = (size_t)kb * 16384, k1 = PPD__MIN(np, k0 + 16384), q;
            int cc;
            for (cc = 1; cc < C; cc++) {
                const float *gb = ws->gblk + (size_t)(cc - 1) * np;
                for (q = k0; q < k1; q++) enc->grads[q] += gb[q];
            }
        }
    }
    tot /= (double)n * enc->d.n_latent;
    if (loss) *loss = tot;
    if (!isfinite(tot)) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "enc_loss_grad: loss is %g", tot);
    for (k = 0; k < np; k++)
        if (!isfinite(enc->grads[k]))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "enc_loss_grad: gradient of parameter %lu is not finite", (unsigned long)k);
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_loss(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *theta,
                                int n, double *loss, ppd_err *err) {
    int T, C, c, S, team;
    double tot = 0.0, t0, c0;
    PPD__TRY(ppd__enc_check_ws(enc, ws, 0, err));
    if (!x || !theta || !loss || n < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_loss: x, theta, loss must be non-NULL and n = %d >= 1", n);
    T = ws->n_threads; C = ws->n_chunks; S = enc->d.n_latent;
    team = ppd__team_size(&ws->chunk[0].team[0], PPD__MIN(T, n));   /* see ppd_enc_forward */
    c0 = ppd__team_cpu_start(&ws->chunk[0].team[0], team);
    t0 = ppd__team_clock();
    PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1))
    for (c = 0; c < C; c++) {
        ppd__enc_chunk *ch = &ws->chunk[PPD__GEMM_TID()];
        ppd__enc_res *rs = &ws->res[c];
        int lo = (int)((long)n * c / C), hi = (int)((long)n * (c + 1) / C), i, j, g;
        const float *lat = ch->act[enc->n_layers];
        rs->st = PPD_OK; rs->bad = -1; rs->loss = 0.0;
        for (i = lo; i < hi; i += ws->group) {
            int gn = PPD__MIN(ws->group, hi - i), bad = 0;
            ppd_status s = ppd__enc_fwdG(enc, ch, x + (size_t)i * enc->d.n_in, gn, 0, &bad);
            if (s != PPD_OK) { rs->st = s; rs->bad = i + bad; break; }
            for (g = 0; g < gn; g++)
                for (j = 0; j < S; j++) {
                    double z = ((double)theta[(size_t)(i + g) * S + j] - (double)enc->theta_mean[j]) / (double)enc->theta_std[j];
                    double r = (double)lat[(size_t)g * S + j] - z;
                    rs->loss += r * r;
                }
        }
    }
    ppd__enc_team_done(ws, 0, T, n, team, t0, c0);
    PPD__TRY(ppd__enc_chunk_err(ws, err));
    for (c = 0; c < C; c++) tot += ws->res[c].loss;
    *loss = tot / ((double)n * S);
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_r2_score(const float *pred, const float *truth, int n, int S, double *r2, ppd_err *err) {
    int i, j;
    if (!pred || !truth || !r2 || n < 2 || S < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_r2_score: NULL argument or n = %d < 2, S = %d", n, S);
    for (j = 0; j < S; j++) {
        double m = 0.0, ss = 0.0, sr = 0.0;
        for (i = 0; i < n; i++) m += (double)truth[(size_t)i * S + j];
        m /= n;
        for (i = 0; i < n; i++) {
            double y = (double)truth[(size_t)i * S + j], r = (double)pred[(size_t)i * S + j] - y;
            ss += (y - m) * (y - m);
            sr += r * r;
        }
        r2[j] = ss > 0.0 ? 1.0 - sr / ss : (double)NAN;
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_r2(const ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *theta,
                              int n, double *r2, ppd_err *err) {
    float *pred;
    ppd_status s;
    PPD__TRY(ppd__enc_check_ws(enc, ws, 0, err));
    if (!x || !theta || !r2 || n < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_r2: NULL argument or n = %d < 2", n);
    pred = (float *)ppd_malloc(&enc->d.allocator, (size_t)n * enc->d.n_latent * sizeof(float));
    if (!pred) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "enc_r2: predictions");
    s = ppd_enc_predict(enc, ws, x, n, pred, err);
    if (s == PPD_OK) s = ppd_enc_r2_score(pred, theta, n, enc->d.n_latent, r2, err);
    ppd_free(&enc->d.allocator, pred);
    return s;
}

/* ---- serialisation ---- */

#define PPD__ENC_TAG 0x31434E45u   /* "ENC1" */
#define PPD__ENC_VERSION 1u
#define PPD__ENCT_TAG 0x54434E45u  /* "ENCT" */

PPD_API ppd_status ppd_enc_serialize(const ppd_enc *enc, ppd_buf *b) {
    const ppd_enc_desc *d;
    int i;
    if (!enc || !enc->params || !b) return PPD_ERR_INVALID_ARG;
    d = &enc->d;
    ppd_buf_put_u32(b, PPD__ENC_TAG);
    ppd_buf_put_u32(b, PPD__ENC_VERSION);
    ppd_buf_put_i32(b, d->n_in);
    ppd_buf_put_i32(b, d->n_latent);
    for (i = 0; i < 3; i++) ppd_buf_put_i32(b, d->filters[i]);
    for (i = 0; i < 3; i++) ppd_buf_put_i32(b, d->kernels[i]);
    for (i = 0; i < 2; i++) ppd_buf_put_i32(b, d->pools[i]);
    ppd_buf_put_i32(b, d->n_hidden);
    for (i = 0; i < d->n_hidden; i++) ppd_buf_put_i32(b, d->hidden[i]);
    ppd_buf_put_f64(b, (double)d->dropout);
    ppd_buf_put_i32(b, d->paper_exact);
    ppd_buf_put_u64(b, (uint64_t)enc->n_params);
    ppd_buf_put_f32s(b, enc->params, enc->n_params);
    ppd_buf_put_f64(b, (double)enc->aux_mean);
    ppd_buf_put_f64(b, (double)enc->aux_std);
    ppd_buf_put_f32s(b, enc->theta_mean, (size_t)d->n_latent);
    return ppd_buf_put_f32s(b, enc->theta_std, (size_t)d->n_latent);
}

PPD_API ppd_status ppd_enc_deserialize(ppd_enc *enc, ppd_rd *rd, const ppd_allocator *a, ppd_err *err) {
    ppd_enc_desc d;
    uint32_t tag, ver;
    int32_t v;
    uint64_t np;
    double f;
    int i;
    if (!enc || !rd) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_deserialize: NULL argument");
    memset(&d, 0, sizeof d);
    if (a) d.allocator = *a;
    PPD__TRY(ppd_rd_u32(rd, &tag, "encoder tag"));
    if (tag != PPD__ENC_TAG) return ppd_err_set(err, PPD_ERR_FORMAT, "enc_deserialize: not an encoder record (tag 0x%08x)", (unsigned)tag);
    PPD__TRY(ppd_rd_u32(rd, &ver, "encoder version"));
    if (ver > PPD__ENC_VERSION) return ppd_err_set(err, PPD_ERR_VERSION, "enc_deserialize: encoder record version %u > %u", (unsigned)ver, PPD__ENC_VERSION);
#define PPD__ENC_RDI(dst, what) do { PPD__TRY(ppd_rd_i32(rd, &v, what)); (dst) = (int)v; } while (0)
    PPD__ENC_RDI(d.n_in, "n_in");
    PPD__ENC_RDI(d.n_latent, "n_latent");
    for (i = 0; i < 3; i++) PPD__ENC_RDI(d.filters[i], "filters");
    for (i = 0; i < 3; i++) PPD__ENC_RDI(d.kernels[i], "kernels");
    for (i = 0; i < 2; i++) PPD__ENC_RDI(d.pools[i], "pools");
    PPD__ENC_RDI(d.n_hidden, "n_hidden");
    if (d.n_hidden < 1 || d.n_hidden > PPD_ENC_MAX_HIDDEN)
        return ppd_err_set(err, PPD_ERR_FORMAT, "enc_deserialize: n_hidden = %d", d.n_hidden);
    for (i = 0; i < d.n_hidden; i++) PPD__ENC_RDI(d.hidden[i], "hidden");
    PPD__TRY(ppd_rd_f64(rd, &f, "dropout"));
    d.dropout = (float)f;
    PPD__ENC_RDI(d.paper_exact, "paper_exact");
#undef PPD__ENC_RDI
    for (i = 0; i < 3; i++) if (d.filters[i] <= 0 || d.kernels[i] <= 0) return ppd_err_set(err, PPD_ERR_FORMAT, "enc_deserialize: bad layer sizes");
    {   /* The sizes come from the file: check the weights are really there
           before allocating, or a few corrupt bytes could ask for gigabytes
           (found by the model-file fuzzer). */
        size_t need = 0;
        if (ppd_enc_count_params(&d, &need, err) != PPD_OK) {
            if (err) err->status = PPD_ERR_FORMAT;
            return PPD_ERR_FORMAT;
        }
        if (need > (rd->len - rd->pos) / sizeof(float))
            return ppd_err_set(err, PPD_ERR_FORMAT, "enc_deserialize: the header asks for %lu weights, only %lu bytes remain",
                               (unsigned long)need, (unsigned long)(rd->len - rd->pos));
    }
    if (ppd_enc_create(enc, &d, NULL, err) != PPD_OK) {
        if (err && err->status == PPD_ERR_INVALID_ARG) err->status = PPD_ERR_FORMAT;
        return err ? err->status : PPD_ERR_FORMAT;
    }
    if (ppd_rd_u64(rd, &np, "n_params") != PPD_OK) goto fail;
    if (np != (uint64_t)enc->n_params) {
        ppd_enc_destroy(enc);
        return ppd_err_set(err, PPD_ERR_FORMAT, "enc_deserialize: %lu parameters stored, the desc gives %lu",
                           (unsigned long)np, (unsigned long)enc->n_params);
    }
    if (ppd_rd_f32s(rd, enc->params, enc->n_params, "encoder weights") != PPD_OK) goto fail;
    if (ppd_rd_f64(rd, &f, "aux_mean") != PPD_OK) goto fail;
    enc->aux_mean = (float)f;
    if (ppd_rd_f64(rd, &f, "aux_std") != PPD_OK) goto fail;
    enc->aux_std = (float)f;
    if (ppd_rd_f32s(rd, enc->theta_mean, (size_t)d.n_latent, "theta_mean") != PPD_OK) goto fail;
    if (ppd_rd_f32s(rd, enc->theta_std, (size_t)d.n_latent, "theta_std") != PPD_OK) goto fail;
    return PPD_OK;
fail:
    ppd_enc_destroy(enc);
    if (err && rd->err && rd->err != err) *err = *rd->err;
    if (err && err->status == PPD_OK) ppd_err_set(err, PPD_ERR_FORMAT, "enc_deserialize: truncated record");
    return PPD_ERR_FORMAT;
}

static ppd_status ppd__enc_put(const void *o, ppd_buf *b) { return ppd_enc_serialize((const ppd_enc *)o, b); }
static ppd_status ppd__enc_get(void *o, ppd_rd *r, const ppd_allocator *a, ppd_err *err) {
    return ppd_enc_deserialize((ppd_enc *)o, r, a, err);
}

PPD_API ppd_status ppd_enc_save(const ppd_enc *enc, const char *path, ppd_err *err) {
    if (!enc || !enc->params || !path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_save: NULL argument");
    return ppd_io_save_object(path, "ENCD", PPD__ENC_VERSION, ppd__enc_put, enc, &enc->d.allocator, err);
}

PPD_API ppd_status ppd_enc_load(ppd_enc *enc, const char *path, const ppd_allocator *a, ppd_err *err) {
    if (!enc || !path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_load: NULL argument");
    return ppd_io_load_object(path, "ENCD", PPD__ENC_VERSION, ppd__enc_get, enc, a, err);
}

/* ---- training ---- */

PPD_API ppd_status ppd_enc_split(int n, float val_frac, uint64_t seed, int *idx, int *n_train, ppd_err *err) {
    ppd_rng r;
    int i, nv;
    if (!idx || !n_train || n < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_split: NULL argument or n = %d < 2", n);
    if (!(val_frac > 0.0f && val_frac < 1.0f)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_split: val_frac = %g, expected (0, 1)", (double)val_frac);
    nv = (int)floor((double)val_frac * n + 0.5);
    if (nv < 1) nv = 1;
    if (nv > n - 1) nv = n - 1;
    for (i = 0; i < n; i++) idx[i] = i;
    ppd_rng_seed(&r, seed, 1);
    ppd_rng_shuffle(&r, idx, (size_t)n);
    *n_train = n - nv;
    return PPD_OK;
}

static ppd_status ppd__enc_train_fill(const ppd_enc_train_desc *in, ppd_enc_train_desc *d, ppd_err *err) {
    *d = *in;
    if (d->epochs == 0) d->epochs = 100;
    if (d->batch == 0) d->batch = 128;
    if (d->max_lr == 0.0) d->max_lr = 5e-3;
    if (d->val_frac == 0.0f) d->val_frac = 0.2f;
    if (d->n_threads == 0) d->n_threads = 1;
    if (d->epochs < 1 || d->epochs > 1000000) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: epochs = %d", d->epochs);
    if (d->batch < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: batch = %d < 1", d->batch);
    if (!(d->max_lr > 0.0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: max_lr = %g <= 0", d->max_lr);
    if (!(d->val_frac > 0.0f && d->val_frac < 1.0f)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: val_frac = %g, expected (0, 1)", (double)d->val_frac);
    if (d->n_threads < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: n_threads = %d", d->n_threads);
    return PPD_OK;
}

PPD_API void ppd_enc_trainer_destroy(ppd_enc_trainer *tr) {
    const ppd_allocator *a;
    if (!tr || !tr->enc) return;
    a = &tr->enc->d.allocator;
    ppd_enc_ws_destroy(&tr->ws);
    ppd_free(a, tr->idx); ppd_free(a, tr->order); ppd_free(a, tr->xb); ppd_free(a, tr->zb);
    ppd_free(a, tr->m); ppd_free(a, tr->v); ppd_free(a, tr->best);
    ppd_free(a, tr->train_loss); ppd_free(a, tr->val_loss);
    tr->idx = tr->order = NULL; tr->xb = tr->zb = tr->m = tr->v = tr->best = NULL;
    tr->train_loss = tr->val_loss = NULL;
    tr->enc = NULL;
}

PPD_API ppd_status ppd_enc_trainer_create(ppd_enc_trainer *tr, ppd_enc *enc, const ppd_enc_train_desc *desc,
                                          const float *x, const float *theta, int n, ppd_err *err) {
    const ppd_allocator *a;
    ppd_enc_train_desc zero;
    int L, S, i, j, B;
    size_t np;
    double am = 0.0, as = 0.0;
    if (!tr) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_create: tr is NULL");
    memset(tr, 0, sizeof *tr);
    if (!enc || !enc->params) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_create: encoder not created");
    if (!x || !theta) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_create: x or theta is NULL");
    if (!desc) { memset(&zero, 0, sizeof zero); desc = &zero; }
    PPD__TRY(ppd__enc_train_fill(desc, &tr->d, err));
    if (n < 4) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_create: n = %d spectra, need >= 4", n);
    L = enc->d.n_in; S = enc->d.n_latent; np = enc->n_params; B = tr->d.batch;
    /* data validation: finite, nonzero norm */
    for (i = 0; i < n; i++) {
        const float *xi = x + (size_t)i * L;
        double s = 0.0;
        for (j = 0; j < L; j++) {
            if (!isfinite(xi[j])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "enc_train: x[%d][%d] = %g is not finite", i, j, (double)xi[j]);
            s += fabs((double)xi[j]);
        }
        if (!(s > 0.0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: spectrum %d is all zeros (norm 0)", i);
        for (j = 0; j < S; j++)
            if (!isfinite(theta[(size_t)i * S + j]))
                return ppd_err_set(err, PPD_ERR_NOT_FINITE, "enc_train: theta[%d][%d] is not finite", i, j);
    }
    tr->enc = enc; tr->x = x; tr->theta = theta; tr->n = n;
    a = &enc->d.allocator;
    tr->idx = (int *)ppd_malloc(a, (size_t)n * sizeof(int));
    tr->order = (int *)ppd_malloc(a, (size_t)n * sizeof(int));
    tr->xb = (float *)ppd_malloc(a, (size_t)B * L * sizeof(float));
    tr->zb = (float *)ppd_malloc(a, (size_t)B * S * sizeof(float));
    tr->m = (float *)ppd_calloc(a, np, sizeof(float));
    tr->v = (float *)ppd_calloc(a, np, sizeof(float));
    tr->best = (float *)ppd_malloc(a, np * sizeof(float));
    tr->train_loss = (double *)ppd_calloc(a, (size_t)tr->d.epochs, sizeof(double));
    tr->val_loss = (double *)ppd_calloc(a, (size_t)tr->d.epochs, sizeof(double));
    if (!tr->idx || !tr->order || !tr->xb || !tr->zb || !tr->m || !tr->v || !tr->best || !tr->train_loss || !tr->val_loss) {
        ppd_enc_trainer_destroy(tr);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "enc_trainer_create: buffers");
    }
    if (ppd_enc_ws_create_train(&tr->ws, enc, tr->d.n_threads, err) != PPD_OK) { ppd_enc_trainer_destroy(tr); return err ? err->status : PPD_ERR_OUT_OF_MEMORY; }
    if (ppd_enc_split(n, tr->d.val_frac, tr->d.seed, tr->idx, &tr->n_train, err) != PPD_OK) { ppd_enc_trainer_destroy(tr); return PPD_ERR_INVALID_ARG; }
    tr->n_val = n - tr->n_train;
    /* standardisation from the training part */
    for (j = 0; j < S; j++) {
        double m = 0.0, ss = 0.0;
        for (i = 0; i < tr->n_train; i++) m += (double)theta[(size_t)tr->idx[i] * S + j];
        m /= tr->n_train;
        for (i = 0; i < tr->n_train; i++) { double t = (double)theta[(size_t)tr->idx[i] * S + j] - m; ss += t * t; }
        ss = sqrt(ss / tr->n_train);
        if (!(ss > 0.0)) {
            ppd_enc_trainer_destroy(tr);
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: theta column %d is constant in the training split", j);
        }
        enc->theta_mean[j] = (float)m; enc->theta_std[j] = (float)ss;
    }
    for (i = 0; i < tr->n_train; i++) {
        const float *xi = x + (size_t)tr->idx[i] * L;
        double s = 0.0, lg;
        for (j = 0; j < L; j++) s += fabs((double)xi[j]);
        lg = log10(s / L);
        am += lg; as += lg * lg;
    }
    am /= tr->n_train;
    as = as / tr->n_train - am * am;
    as = as > 0.0 ? sqrt(as) : 0.0;
    enc->aux_mean = (float)am;
    enc->aux_std = as > 1e-6 * (fabs(am) + 1.0) ? (float)as : 1.0f;   /* pre-normalised data: aux is constant */
    /* optimiser and schedule */
    if (ppd_adam_init(&tr->adam, &tr->d.adam, np, tr->m, tr->v) != PPD_OK) {
        ppd_enc_trainer_destroy(tr);
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_train: bad Adam settings");
    }
    memset(&tr->sched, 0, sizeof tr->sched);
    tr->sched.max_lr = tr->d.max_lr;
    tr->sched.total_steps = tr->d.sched_per_batch
        ? (long)tr->d.epochs * ((tr->n_train + B - 1) / B) : (long)tr->d.epochs;
    memcpy(tr->best, enc->params, np * sizeof(float));
    tr->best_val = HUGE_VAL;
    tr->best_epoch = -1;
    ppd_rng_seed(&tr->rng, tr->d.seed, 2);
    ppd_err_clear(&tr->err);
    return PPD_OK;
}

/* Gather rows idx[0..b) into tr->xb and z-scored targets into tr->zb. */
static void ppd__enc_gather(ppd_enc_trainer *tr, const int *idx, int b) {
    const ppd_enc *e = tr->enc;
    int L = e->d.n_in, S = e->d.n_latent, i, j;
    for (i = 0; i < b; i++) {
        memcpy(tr->xb + (size_t)i * L, tr->x + (size_t)idx[i] * L, (size_t)L * sizeof(float));
        for (j = 0; j < S; j++)
            tr->zb[(size_t)i * S + j] = (tr->theta[(size_t)idx[i] * S + j] - e->theta_mean[j]) / e->theta_std[j];
    }
}

static ppd_status ppd__enc_trainer_epoch(ppd_enc_trainer *tr) {
    ppd_enc *e;
    int B, nb, b, S, i;
    double lr = 0.0, mom = 0.0, sum = 0.0, vsum = 0.0, vl;
    if (!tr || !tr->enc) return PPD_ERR_INVALID_ARG;
    e = tr->enc;
    if (tr->stopped) return ppd_err_set(&tr->err, PPD_ERR_INVALID_ARG, "enc_train: training was stopped");
    if (tr->epoch >= tr->d.epochs) return ppd_err_set(&tr->err, PPD_ERR_INVALID_ARG, "enc_train: all %d epochs done", tr->d.epochs);
    B = tr->d.batch; S = e->d.n_latent;
    nb = (tr->n_train + B - 1) / B;
    for (i = 0; i < tr->n_train; i++) tr->order[i] = tr->idx[i];
    ppd_rng_shuffle(&tr->rng, tr->order, (size_t)tr->n_train);
    if (!tr->d.sched_per_batch && ppd_onecycle_get(&tr->sched, tr->sched_step, &lr, &mom) != PPD_OK)
        return ppd_err_set(&tr->err, PPD_ERR_INVALID_ARG, "enc_train: schedule step %ld out of range", tr->sched_step);
    for (b = 0; b < nb; b++) {
        int lo = b * B, bn = PPD__MIN(B, tr->n_train - lo);
        double loss = 0.0;
        ppd_status s;
        if (tr->d.sched_per_batch && ppd_onecycle_get(&tr->sched, tr->sched_step, &lr, &mom) != PPD_OK)
            return ppd_err_set(&tr->err, PPD_ERR_INVALID_ARG, "enc_train: schedule step %ld out of range", tr->sched_step);
        ppd__enc_gather(tr, tr->order + lo, bn);
        s = ppd__enc_loss_grad(e, &tr->ws, tr->xb, tr->zb, bn, tr->d.seed ^ 0x5DEECE66DULL, (uint64_t)tr->step * (uint64_t)B, &loss);
        if (s == PPD_OK && !isfinite(loss)) s = PPD_ERR_NOT_FINITE;
        if (s != PPD_OK) {
            tr->stopped = 1;
            if (s == PPD_ERR_NOT_FINITE)
                return ppd_err_set(&tr->err, s, "enc_train: non-finite loss or gradient at epoch %d, batch %d (step %ld): %s; "
                                   "weights left at the last finite step", tr->epoch, b, tr->step, e->err.msg);
            return ppd_err_set(&tr->err, s, "enc_train: epoch %d batch %d: %s", tr->epoch, b, e->err.msg);
        }
        s = ppd_adam_step(&tr->adam, e->params, e->grads, (float)lr, (float)mom);
        if (s != PPD_OK) {
            tr->stopped = 1;
            return ppd_err_set(&tr->err, s, "enc_train: Adam step failed at epoch %d, batch %d (step %ld)", tr->epoch, b, tr->step);
        }
        tr->step++;
        if (tr->d.sched_per_batch) tr->sched_step++;
        sum += loss * bn;
        /* within-epoch progress (~20 lines an epoch): a paper-size epoch takes minutes */
        if (nb >= 20 && (b + 1) % (nb / 20) == 0 && b + 1 < nb)
            ppd_log_progress(&tr->d.logger, "enc batch", b + 1, nb, "epoch %d/%d  train %.5f", tr->epoch + 1,
                             tr->d.epochs, sum / (lo + bn));
    }
    if (!tr->d.sched_per_batch) tr->sched_step++;
    /* validation loss, batch by batch */
    for (b = 0; b * B < tr->n_val; b++) {
        int lo = b * B, bn = PPD__MIN(B, tr->n_val - lo), j;
        const int *vi = tr->idx + tr->n_train + lo;
        float *lat = tr->zb;   /* reuse: targets are gathered into a scratch copy below */
        double bl = 0.0;
        for (i = 0; i < bn; i++) memcpy(tr->xb + (size_t)i * e->d.n_in, tr->x + (size_t)vi[i] * e->d.n_in, (size_t)e->d.n_in * sizeof(float));
        if (ppd_enc_forward(e, &tr->ws, tr->xb, bn, lat, &tr->err) != PPD_OK) { tr->stopped = 1; return tr->err.status; }
        for (i = 0; i < bn; i++)
            for (j = 0; j < S; j++) {
                double z = ((double)tr->theta[(size_t)vi[i] * S + j] - (double)e->theta_mean[j]) / (double)e->theta_std[j];
                double r = (double)lat[(size_t)i * S + j] - z;
                bl += r * r;
            }
        vsum += bl;
    }
    vl = vsum / ((double)tr->n_val * S);
    tr->train_loss[tr->epoch] = sum / tr->n_train;
    tr->val_loss[tr->epoch] = vl;
    if (!isfinite(vl)) {
        tr->stopped = 1;
        return ppd_err_set(&tr->err, PPD_ERR_NOT_FINITE, "enc_train: validation loss is %g at epoch %d", vl, tr->epoch);
    }
    if (vl < tr->best_val) {
        tr->best_val = vl;
        tr->best_epoch = tr->epoch;
        memcpy(tr->best, e->params, e->n_params * sizeof(float));
    }
    tr->epoch++;
    ppd_log_progress(&tr->d.logger, "enc train", tr->epoch, tr->d.epochs, "train %.5f val %.5f lr %.3g%s",
                     tr->train_loss[tr->epoch - 1], vl, lr, tr->best_epoch == tr->epoch - 1 ? " *" : "");
    if (tr->d.on_epoch && tr->d.on_epoch(tr->d.user, tr)) tr->stopped = 1;
    return PPD_OK;
}

/* The public entry points below keep the message on the object (enc->err,
   tr->err) as the implementation writes it and copy it into err. */
static ppd_status ppd__enc_copy_err(ppd_status s, const ppd_err *on_obj, ppd_err *err) {
    if (s != PPD_OK && err && on_obj && err != on_obj) *err = *on_obj;
    return s;
}

PPD_API ppd_status ppd_enc_init_weights(ppd_enc *enc, ppd_rng *rng, ppd_err *err) {
    if (!enc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_init_weights: enc is NULL");
    return ppd__enc_copy_err(ppd__enc_init_weights(enc, rng), &enc->err, err);
}

PPD_API ppd_status ppd_enc_loss_grad(ppd_enc *enc, ppd_enc_ws *ws, const float *x, const float *zt, int n,
                                     uint64_t dropout_seed, uint64_t dropout_stream0, double *loss, ppd_err *err) {
    if (!enc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_loss_grad: enc is NULL");
    return ppd__enc_copy_err(ppd__enc_loss_grad(enc, ws, x, zt, n, dropout_seed, dropout_stream0, loss), &enc->err, err);
}

PPD_API ppd_status ppd_enc_trainer_epoch(ppd_enc_trainer *tr, ppd_err *err) {
    if (!tr || !tr->enc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_epoch: trainer not created");
    return ppd__enc_copy_err(ppd__enc_trainer_epoch(tr), &tr->err, err);
}

PPD_API ppd_status ppd_enc_trainer_run(ppd_enc_trainer *tr, ppd_err *err) {
    if (!tr || !tr->enc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_run: trainer not created");
    while (tr->epoch < tr->d.epochs && !tr->stopped)
        PPD__TRY(ppd_enc_trainer_epoch(tr, err));
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_trainer_finish(ppd_enc_trainer *tr, ppd_err *err) {
    if (!tr || !tr->enc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer_finish: trainer not created");
    if (!tr->d.keep_final && tr->best_epoch >= 0)
        memcpy(tr->enc->params, tr->best, tr->enc->n_params * sizeof(float));
    return PPD_OK;
}

static uint32_t ppd__enc_data_crc(const ppd_enc_trainer *tr) {
    uint32_t c = ppd_crc32(0, tr->x, (size_t)tr->n * tr->enc->d.n_in * sizeof(float));
    c = ppd_crc32(c, tr->theta, (size_t)tr->n * tr->enc->d.n_latent * sizeof(float));
    return ppd_crc32(c, tr->idx, (size_t)tr->n * sizeof(int));
}

PPD_API ppd_status ppd_enc_trainer_serialize(const ppd_enc_trainer *tr, ppd_buf *b) {
    const ppd_enc *e;
    int i;
    if (!tr || !tr->enc || !b) return PPD_ERR_INVALID_ARG;
    e = tr->enc;
    ppd_buf_put_u32(b, PPD__ENCT_TAG);
    ppd_buf_put_u32(b, PPD__ENC_VERSION);
    ppd_buf_put_i32(b, tr->n);
    ppd_buf_put_i32(b, tr->n_train);
    ppd_buf_put_i32(b, tr->d.epochs);
    ppd_buf_put_i32(b, tr->d.batch);
    ppd_buf_put_i32(b, tr->d.sched_per_batch);
    ppd_buf_put_u64(b, tr->d.seed);
    ppd_buf_put_f64(b, tr->d.max_lr);
    ppd_buf_put_u32(b, ppd__enc_data_crc(tr));
    PPD__TRY(ppd_enc_serialize(e, b));
    ppd_buf_put_u64(b, (uint64_t)tr->adam.t);
    ppd_buf_put_f32s(b, tr->m, e->n_params);
    ppd_buf_put_f32s(b, tr->v, e->n_params);
    ppd_buf_put_f32s(b, tr->best, e->n_params);
    ppd_buf_put_f64(b, tr->best_val);
    ppd_buf_put_i32(b, tr->best_epoch);
    ppd_buf_put_u64(b, (uint64_t)tr->sched_step);
    ppd_buf_put_u64(b, (uint64_t)tr->step);
    ppd_buf_put_i32(b, tr->epoch);
    ppd_buf_put_i32(b, tr->stopped);
    for (i = 0; i < 4; i++) ppd_buf_put_u64(b, tr->rng.s[i]);
    ppd_buf_put_f64(b, tr->rng.spare);
    ppd_buf_put_i32(b, tr->rng.has_spare);
    for (i = 0; i < tr->d.epochs; i++) ppd_buf_put_f64(b, tr->train_loss[i]);
    for (i = 0; i < tr->d.epochs; i++) ppd_buf_put_f64(b, tr->val_loss[i]);
    return b->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_enc_trainer_deserialize(ppd_enc_trainer *tr, ppd_rd *rd) {
    ppd_enc tmp;
    ppd_enc *e;
    uint32_t tag, ver, crc;
    int32_t iv[5];
    uint64_t u, seed;
    double f, lr;
    int i;
    ppd_err *err;
    ppd_status s;
    if (!tr || !tr->enc || !rd) return PPD_ERR_INVALID_ARG;
    e = tr->enc; err = &tr->err;
#define PPD__ENC_R(expr) do { if ((expr) != PPD_OK) { if (rd->err) *err = *rd->err; else ppd_err_set(err, PPD_ERR_FORMAT, "enc_trainer: truncated checkpoint"); return PPD_ERR_FORMAT; } } while (0)
    PPD__ENC_R(ppd_rd_u32(rd, &tag, "trainer tag"));
    if (tag != PPD__ENCT_TAG) return ppd_err_set(err, PPD_ERR_FORMAT, "enc_trainer: not a trainer record");
    PPD__ENC_R(ppd_rd_u32(rd, &ver, "trainer version"));
    if (ver > PPD__ENC_VERSION) return ppd_err_set(err, PPD_ERR_VERSION, "enc_trainer: record version %u", (unsigned)ver);
    for (i = 0; i < 5; i++) PPD__ENC_R(ppd_rd_i32(rd, &iv[i], "trainer settings"));
    PPD__ENC_R(ppd_rd_u64(rd, &seed, "seed"));
    PPD__ENC_R(ppd_rd_f64(rd, &lr, "max_lr"));
    PPD__ENC_R(ppd_rd_u32(rd, &crc, "data checksum"));
    if (iv[0] != tr->n || iv[1] != tr->n_train || iv[2] != tr->d.epochs || iv[3] != tr->d.batch ||
        iv[4] != tr->d.sched_per_batch || seed != tr->d.seed || lr != tr->d.max_lr)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer: checkpoint made with other settings "
                           "(n %d/%d, epochs %d/%d, batch %d/%d, seed %llu/%llu)", (int)iv[0], tr->n, (int)iv[2], tr->d.epochs,
                           (int)iv[3], tr->d.batch, (unsigned long long)seed, (unsigned long long)tr->d.seed);
    if (crc != ppd__enc_data_crc(tr)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer: checkpoint made on other data (checksum)");
    memset(&tmp, 0, sizeof tmp);
    s = ppd_enc_deserialize(&tmp, rd, &e->d.allocator, err);
    if (s != PPD_OK) return s;
    if (tmp.n_params != e->n_params || tmp.d.n_in != e->d.n_in || tmp.d.n_latent != e->d.n_latent || tmp.d.paper_exact != e->d.paper_exact) {
        ppd_enc_destroy(&tmp);
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "enc_trainer: checkpoint holds another encoder architecture");
    }
    memcpy(e->params, tmp.params, e->n_params * sizeof(float));
    memcpy(e->theta_mean, tmp.theta_mean, (size_t)e->d.n_latent * sizeof(float));
    memcpy(e->theta_std, tmp.theta_std, (size_t)e->d.n_latent * sizeof(float));
    e->aux_mean = tmp.aux_mean; e->aux_std = tmp.aux_std;
    ppd_enc_destroy(&tmp);
    PPD__ENC_R(ppd_rd_u64(rd, &u, "adam t")); tr->adam.t = (long)u;
    PPD__ENC_R(ppd_rd_f32s(rd, tr->m, e->n_params, "adam m"));
    PPD__ENC_R(ppd_rd_f32s(rd, tr->v, e->n_params, "adam v"));
    PPD__ENC_R(ppd_rd_f32s(rd, tr->best, e->n_params, "best weights"));
    PPD__ENC_R(ppd_rd_f64(rd, &tr->best_val, "best_val"));
    PPD__ENC_R(ppd_rd_i32(rd, &iv[0], "best_epoch")); tr->best_epoch = iv[0];
    PPD__ENC_R(ppd_rd_u64(rd, &u, "sched_step")); tr->sched_step = (long)u;
    PPD__ENC_R(ppd_rd_u64(rd, &u, "step")); tr->step = (long)u;
    PPD__ENC_R(ppd_rd_i32(rd, &iv[0], "epoch")); tr->epoch = iv[0];
    PPD__ENC_R(ppd_rd_i32(rd, &iv[0], "stopped")); tr->stopped = iv[0];
    for (i = 0; i < 4; i++) PPD__ENC_R(ppd_rd_u64(rd, &tr->rng.s[i], "rng"));
    PPD__ENC_R(ppd_rd_f64(rd, &f, "rng spare")); tr->rng.spare = f;
    PPD__ENC_R(ppd_rd_i32(rd, &iv[0], "rng spare flag")); tr->rng.has_spare = iv[0];
    for (i = 0; i < tr->d.epochs; i++) PPD__ENC_R(ppd_rd_f64(rd, &tr->train_loss[i], "train loss"));
    for (i = 0; i < tr->d.epochs; i++) PPD__ENC_R(ppd_rd_f64(rd, &tr->val_loss[i], "val loss"));
#undef PPD__ENC_R
    if (tr->epoch < 0 || tr->epoch > tr->d.epochs) return ppd_err_set(err, PPD_ERR_FORMAT, "enc_trainer: epoch %d out of range", tr->epoch);
    return PPD_OK;
}

PPD_API ppd_status ppd_enc_train(ppd_enc *enc, const ppd_enc_train_desc *desc, const float *x,
                                 const float *theta, int n, ppd_enc_train_result *result, ppd_err *err) {
    ppd_enc_trainer tr;
    ppd_status s = PPD_OK;
    PPD__TRY(ppd_enc_trainer_create(&tr, enc, desc, x, theta, n, err));
    s = ppd_enc_trainer_run(&tr, err);
    if (s == PPD_OK || s == PPD_ERR_NOT_FINITE) ppd_enc_trainer_finish(&tr, NULL);
    if (result) {
        result->epochs_run = tr.epoch;
        result->best_epoch = tr.best_epoch;
        result->best_val = tr.best_val;
        result->final_train = tr.epoch > 0 ? tr.train_loss[tr.epoch - 1] : (double)NAN;
        result->final_val = tr.epoch > 0 ? tr.val_loss[tr.epoch - 1] : (double)NAN;
    }
    ppd_enc_trainer_destroy(&tr);
    return s;
}

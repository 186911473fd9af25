/* =========================================================================
   >>emb (implementation)
   ========================================================================= */
#define PPD__EMB_VERSION 1u
#define PPD__EMB_CHUNK 256      /* rows per tape pass in inference */
#define PPD__EMB_MAXW 4096

static ppd_status ppd__emb_check_desc(const ppd_emb_desc *d, ppd_err *err) {
    int l;
    if (d->kind != PPD_EMB_MLP && d->kind != PPD_EMB_CNN)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb: kind %d (want PPD_EMB_MLP or PPD_EMB_CNN)", d->kind);
    if (d->n_in < 1 || d->n_out < 1 || d->n_out > PPD__EMB_MAXW)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb: n_in = %d (want >= 1), n_out = %d (want 1..%d)", d->n_in, d->n_out, PPD__EMB_MAXW);
    if (d->n_layers < 1 || d->n_layers > PPD_EMB_MAX_LAYERS)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb: %d layers (want 1..%d)", d->n_layers, PPD_EMB_MAX_LAYERS);
    for (l = 0; l < d->n_layers; l++)
        if (d->width[l] < 1 || d->width[l] > PPD__EMB_MAXW)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb: layer %d has width %d (want 1..%d)", l + 1, d->width[l], PPD__EMB_MAXW);
    if (d->kernel < 0 || d->kernel > 255) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb: kernel %d (want 1..255, 0 -> 5)", d->kernel);
    return PPD_OK;
}

PPD_API ppd_status ppd_emb_parse(const char *spec, ppd_emb_desc *desc, ppd_err *err) {
    const char *p;
    char *e;
    long v;
    if (!desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_parse: desc is NULL");
    memset(desc, 0, sizeof *desc);
    if (!spec) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_parse: spec is NULL");
    if (!strncmp(spec, "mlp:", 4)) desc->kind = PPD_EMB_MLP;
    else if (!strncmp(spec, "cnn:", 4)) desc->kind = PPD_EMB_CNN;
    else return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': want mlp:W1,W2,... or cnn:C1,C2,... (optionally :OUT)", spec);
    p = spec + 4;
    for (;;) {
        if (desc->n_layers == PPD_EMB_MAX_LAYERS)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': more than %d layers", spec, PPD_EMB_MAX_LAYERS);
        if (*p < '0' || *p > '9') return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': a layer width must be a positive integer", spec);
        v = strtol(p, &e, 10);
        if (v < 1 || v > PPD__EMB_MAXW) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': width %ld out of 1..%d", spec, v, PPD__EMB_MAXW);
        desc->width[desc->n_layers++] = (int)v;
        p = e;
        if (*p != ',') break;
        p++;
    }
    if (*p == ':') {
        p++;
        if (*p < '0' || *p > '9') return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': the output size after ':' must be a positive integer", spec);
        v = strtol(p, &e, 10);
        if (v < 1 || v > PPD__EMB_MAXW) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': output size %ld out of 1..%d", spec, v, PPD__EMB_MAXW);
        desc->n_out = (int)v;
        p = e;
    }
    if (*p) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "embedding '%s': unexpected '%s'", spec, p);
    return PPD_OK;
}

/* CNN lengths after each conv block; 0 if a block would get < 2 bins to pool. */
static int ppd__emb_lengths(ppd_emb *e) {
    int l, k = e->d.kernel;
    e->len[0] = e->d.n_in;
    for (l = 0; l < e->d.n_layers; l++) {
        int lc = e->len[l] + 2 * (k / 2) - k + 1;
        if (lc < 2) return 0;
        e->len[l + 1] = (lc - 2) / 2 + 1;
    }
    return 1;
}

/* floats of layer l's weight and bias (l = n_layers: the output layer) */
static void ppd__emb_layer_size(const ppd_emb *e, int l, size_t *nw, size_t *nb) {
    const ppd_emb_desc *d = &e->d;
    int last = d->n_layers - 1;
    if (l == d->n_layers) {
        size_t in = d->kind == PPD_EMB_MLP ? (size_t)d->width[last] : (size_t)d->width[last] * (size_t)e->len[d->n_layers];
        *nw = (size_t)d->n_out * in; *nb = (size_t)d->n_out;
    } else if (d->kind == PPD_EMB_MLP) {
        *nw = (size_t)d->width[l] * (size_t)(l == 0 ? d->n_in : d->width[l - 1]); *nb = (size_t)d->width[l];
    } else {
        *nw = (size_t)d->width[l] * (size_t)(l == 0 ? 1 : d->width[l - 1]) * (size_t)d->kernel; *nb = (size_t)d->width[l];
    }
}

PPD_API void ppd_emb_destroy(ppd_emb *e) {
    ppd_allocator a;
    if (!e) return;
    a = e->d.allocator;
    ppd_free(&a, e->params); ppd_free(&a, e->grads); ppd_free(&a, e->x_mean); ppd_free(&a, e->x_std);
    memset(e, 0, sizeof *e);
}

PPD_API ppd_status ppd_emb_create(ppd_emb *e, const ppd_emb_desc *desc, ppd_rng *rng, ppd_err *err) {
    int l, j;
    size_t off = 0, nw, nb, q;
    if (!e || !desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_create: NULL argument");
    memset(e, 0, sizeof *e);
    e->d = *desc;
    if (e->d.kernel == 0) e->d.kernel = 5;
    PPD__TRY(ppd__emb_check_desc(&e->d, err));
    if (e->d.kind == PPD_EMB_CNN && !ppd__emb_lengths(e))
        return ppd_err_set(err, PPD_ERR_SHAPE, "emb: x of %d bins is too short for %d conv+pool blocks (kernel %d)", e->d.n_in, e->d.n_layers, e->d.kernel);
    for (l = 0; l <= e->d.n_layers; l++) { ppd__emb_layer_size(e, l, &nw, &nb); e->n_params += nw + nb; }
    e->params = (float *)ppd_calloc(&e->d.allocator, e->n_params, sizeof(float));
    e->grads = (float *)ppd_calloc(&e->d.allocator, e->n_params, sizeof(float));
    e->x_mean = (float *)ppd_calloc(&e->d.allocator, (size_t)e->d.n_in, sizeof(float));
    e->x_std = (float *)ppd_malloc(&e->d.allocator, sizeof(float) * (size_t)e->d.n_in);
    if (!e->params || !e->grads || !e->x_mean || !e->x_std) {
        ppd_emb_destroy(e);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "emb_create: %lu parameters", (unsigned long)e->n_params);
    }
    for (j = 0; j < e->d.n_in; j++) e->x_std[j] = 1.0f;
    for (l = 0; rng && l <= e->d.n_layers; l++) {
        /* torch nn.Linear / nn.Conv1d: U(+-1/sqrt(fan_in)) for weight and bias */
        float bound;
        ppd__emb_layer_size(e, l, &nw, &nb);
        bound = 1.0f / sqrtf((float)(nw / nb));
        for (q = 0; q < nw + nb; q++) e->params[off + q] = (2.0f * ppd_rng_uniform_f(rng) - 1.0f) * bound;
        off += nw + nb;
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_emb_set_zscore(ppd_emb *e, int n, const float *x, ppd_err *err) {
    int L, i, j, cols;
    if (!e || !e->params || !x || n < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_set_zscore: NULL argument or n = %d < 2", n);
    L = e->d.n_in;
    for (i = 0; i < n * L; i++)
        if (!isfinite(x[i])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "emb_set_zscore: x[%d][%d] is not finite", i / L, i % L);
    /* MLP: one (mean, sd) per feature; CNN: one for all bins */
    cols = e->d.kind == PPD_EMB_MLP ? L : 1;
    for (j = 0; j < cols; j++) {
        double mu = 0.0, var = 0.0, sd;
        int k0 = cols == 1 ? 0 : j, k1 = cols == 1 ? L : j + 1, k;
        for (i = 0; i < n; i++) for (k = k0; k < k1; k++) mu += (double)x[(size_t)i * L + k];
        mu /= (double)n * (k1 - k0);
        for (i = 0; i < n; i++) for (k = k0; k < k1; k++) { double d = (double)x[(size_t)i * L + k] - mu; var += d * d; }
        sd = sqrt(var / ((double)n * (k1 - k0) - 1.0));
        if (!(sd > 1e-12 * (fabs(mu) + 1e-30))) sd = 1.0;   /* a constant feature carries nothing */
        for (k = k0; k < k1; k++) { e->x_mean[k] = (float)mu; e->x_std[k] = (float)sd; }
    }
    return PPD_OK;
}

/* a parameter leaf at *off (shape from dims), gradient into e->grads if need */
static ppd_status ppd__emb_leaf(ppd_ad_tape *t, const ppd_emb *e, size_t *off, int need, int ndim, const int *shape,
                                ppd_tensor **out) {
    size_t n = 1;
    int i;
    ppd_status s;
    for (i = 0; i < ndim; i++) n *= (size_t)shape[i];
    s = ppd_ad_leaf(t, e->params + *off, need ? e->grads + *off : NULL, ndim, shape, out);
    *off += n;
    return s;
}

PPD_API ppd_status ppd_emb_forward_tape(const ppd_emb *e, ppd_ad_tape *t, int n, const float *x, int need_grad,
                                        ppd_tensor **out) {
    const ppd_emb_desc *d;
    ppd_tensor *h = NULL, *w = NULL, *b = NULL, *y = NULL;
    float *xs;
    size_t off = 0, i;
    int l, L, j, shp[3];
    if (!t) return PPD_ERR_INVALID_ARG;
    if (t->err.status) return t->err.status;
    if (!e || !e->params || !x || !out || n < 1)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "emb_forward: NULL argument, net not created, or n = %d < 1", n);
    d = &e->d;
    L = d->n_in;
    need_grad = need_grad && !t->no_grad;
    PPD__TRY(ppd_ad_alloc(t, (size_t)n * L, &xs));
    for (i = 0; i < (size_t)n; i++)
        for (j = 0; j < L; j++) xs[i * L + j] = (x[i * L + j] - e->x_mean[j]) / e->x_std[j];
    shp[0] = n; shp[1] = d->kind == PPD_EMB_MLP ? L : 1; shp[2] = L;
    PPD__TRY(ppd_ad_leaf(t, xs, NULL, d->kind == PPD_EMB_MLP ? 2 : 3, shp, &h));
    for (l = 0; l < d->n_layers; l++) {
        int cin = l == 0 ? (d->kind == PPD_EMB_MLP ? L : 1) : d->width[l - 1];
        if (d->kind == PPD_EMB_MLP) {
            shp[0] = d->width[l]; shp[1] = cin;
            ppd__emb_leaf(t, e, &off, need_grad, 2, shp, &w);
            ppd__emb_leaf(t, e, &off, need_grad, 1, shp, &b);
            ppd_ad_linear(t, h, w, b, &y);
            ppd_ad_elu(t, y, 1.0f, &h);
        } else {
            shp[0] = d->width[l]; shp[1] = cin; shp[2] = d->kernel;
            ppd__emb_leaf(t, e, &off, need_grad, 3, shp, &w);
            ppd__emb_leaf(t, e, &off, need_grad, 1, shp, &b);
            ppd_ad_conv1d(t, h, w, b, 1, d->kernel / 2, &y);
            ppd_ad_elu(t, y, 1.0f, &h);
            ppd_ad_maxpool1d(t, h, 2, 2, &y);
            h = y;
        }
        if (t->err.status) return t->err.status;
    }
    if (d->kind == PPD_EMB_CNN) {
        shp[0] = n; shp[1] = d->width[d->n_layers - 1] * e->len[d->n_layers];
        PPD__TRY(ppd_ad_reshape(t, h, 2, shp, &y));
        h = y;
    }
    shp[0] = d->n_out; shp[1] = h->shape[1];
    ppd__emb_leaf(t, e, &off, need_grad, 2, shp, &w);
    ppd__emb_leaf(t, e, &off, need_grad, 1, shp, &b);
    return ppd_ad_linear(t, h, w, b, out);
}

/* arena bytes for a pass over `rows` rows: activations and their gradients,
   op caches, plus slack for tensor headers and alignment */
static size_t ppd__emb_arena_bytes(const ppd_emb *e, int rows) {
    const ppd_emb_desc *d = &e->d;
    size_t per = (size_t)d->n_in * 2 + (size_t)d->n_out * 2, extra = 0;
    int l;
    for (l = 0; l < d->n_layers; l++) {
        if (d->kind == PPD_EMB_MLP) per += (size_t)d->width[l] * 4;
        else {
            size_t lc = (size_t)e->len[l] + 2 * (size_t)(d->kernel / 2) - (size_t)d->kernel + 1;
            size_t cin = l == 0 ? 1 : (size_t)d->width[l - 1];
            per += (size_t)d->width[l] * (lc * 4 + (size_t)e->len[l + 1] * 3);
            extra += cin * (size_t)d->kernel * lc * 2;
        }
    }
    return (per * (size_t)rows + extra) * sizeof(float) * 3 / 2 + ((size_t)1 << 20);
}

static ppd_status ppd__emb_tape(const ppd_emb *e, int rows, int n_threads, ppd_ad_tape *t, ppd_err *err) {
    ppd_ad_desc ad;
    memset(&ad, 0, sizeof ad);
    ad.arena_bytes = ppd__emb_arena_bytes(e, rows);
    ad.max_nodes = 8 * PPD_EMB_MAX_LAYERS + 16;
    ad.n_threads = n_threads > 0 ? n_threads : 1;
    ad.allocator = e->d.allocator;
    if (ppd_ad_tape_create(t, &ad) != PPD_OK) return ppd_err_set(err, t->err.status, "emb: %s", t->err.msg);
    return PPD_OK;
}

/* e(x) for n rows on tape t in no-grad mode, PPD__EMB_CHUNK rows per pass */
static ppd_status ppd__emb_infer(const ppd_emb *e, ppd_ad_tape *t, int n, const float *x, float *out, ppd_err *err) {
    int r0, was = t->no_grad;
    ppd_status s = PPD_OK;
    ppd_ad_set_no_grad(t, 1);
    for (r0 = 0; r0 < n && s == PPD_OK; r0 += PPD__EMB_CHUNK) {
        int nb = PPD__MIN(PPD__EMB_CHUNK, n - r0);
        ppd_tensor *y;
        ppd_ad_tape_reset(t);
        if ((s = ppd_emb_forward_tape(e, t, nb, x + (size_t)r0 * e->d.n_in, 0, &y)) != PPD_OK)
            s = ppd_err_set(err, s, "emb_forward: %s", t->err.msg);
        else memcpy(out + (size_t)r0 * e->d.n_out, y->data, sizeof(float) * (size_t)nb * e->d.n_out);
    }
    ppd_ad_tape_reset(t);
    ppd_ad_set_no_grad(t, was);
    return s;
}

PPD_API ppd_status ppd_emb_forward(const ppd_emb *e, int n, const float *x, float *out, int n_threads, ppd_err *err) {
    ppd_ad_tape t;
    ppd_status s;
    if (!e || !e->params || !x || !out || n < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_forward: NULL argument, net not created, or n = %d < 1", n);
    PPD__TRY(ppd__emb_tape(e, PPD__MIN(n, PPD__EMB_CHUNK), n_threads, &t, err));
    s = ppd__emb_infer(e, &t, n, x, out, err);
    ppd_ad_tape_destroy(&t);
    return s;
}

/* One joint step on n rows: tape forward through e, the flow's loss with
   d loss / d context, that gradient back through the tape. Gradients
   written to f->grads and e->grads; *sum_lp = sum of log q. */
static ppd_status ppd__emb_joint_step(ppd_emb *e, ppd_flow *f, ppd_ad_tape *t, ppd__flow_tws *tw, int n,
                                      const float *theta, const float *x, double *sum_lp, ppd_err *err) {
    ppd_tensor *ctx;
    float *dctx;
    ppd_ad_tape_reset(t);
    memset(e->grads, 0, sizeof(float) * e->n_params);
    if (ppd_emb_forward_tape(e, t, n, x, 1, &ctx) != PPD_OK || ppd_ad_alloc(t, (size_t)n * f->c, &dctx) != PPD_OK)
        return ppd_err_set(err, t->err.status, "emb: %s", t->err.msg);
    tw->dctx = dctx;
    *sum_lp = ppd__flow_step_grad(f, tw, n, theta, ctx->data, f->grads, 1);
    tw->dctx = NULL;
    if (!isfinite(*sum_lp)) return PPD_ERR_NOT_FINITE;   /* the caller names the step */
    if (ppd_ad_backward_seed(t, ctx, dctx) != PPD_OK) return ppd_err_set(err, t->err.status, "emb: %s", t->err.msg);
    return PPD_OK;
}

static ppd_status ppd__emb_flow_check(const ppd_emb *e, const ppd_flow *f, int n, const float *theta, const float *x,
                                      ppd_err *err, const char *fn) {
    if (!e || !e->params || !f || !f->params || !theta || !x)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: NULL argument or a net not created", fn);
    if (n < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: n = %d, want >= 1", fn, n);
    if (f->c != e->d.n_out)
        return ppd_err_set(err, PPD_ERR_SHAPE, "%s: the flow's context has %d values, the embedding gives %d", fn, f->c, e->d.n_out);
    return PPD_OK;
}

PPD_API ppd_status ppd_emb_flow_loss_grad(ppd_emb *e, ppd_flow *f, ppd_ad_tape *t, int n, const float *theta,
                                          const float *x, float *loss, int n_threads, ppd_err *err) {
    ppd__flow_tws tw;
    ppd_ad_tape own;
    int nth = n_threads < 1 ? 1 : n_threads;
    double sum = 0.0;
    ppd_status s;
    PPD__TRY(ppd__emb_flow_check(e, f, n, theta, x, err, "emb_flow_loss_grad"));
    if (nth > n) nth = n;
    if (!t) { PPD__TRY(ppd__emb_tape(e, n, nth, &own, err)); }
    if ((s = ppd__flow_tws_alloc(f, nth, (n + nth - 1) / nth, &tw, err)) == PPD_OK) {
        s = ppd__emb_joint_step(e, f, t ? t : &own, &tw, n, theta, x, &sum, err);
        if (s == PPD_ERR_NOT_FINITE) s = ppd_err_set(err, s, "emb_flow_loss_grad: non-finite log q");
        ppd__flow_tws_free(f, &tw);
    }
    if (!t) ppd_ad_tape_destroy(&own);
    if (s == PPD_OK && loss) *loss = (float)(-sum / n);
    return s;
}

/* ---- joint training ---- */

typedef struct ppd__emb_fit {
    ppd_flow_train_desc d;
    int n, n_train, n_val, bsz, nth;
    int *idx;
    float *mf, *vf, *me, *ve, *bestf, *beste;   /* Adam moments and best weights of both nets */
    float *bth, *bx, *vth, *vx, *vcx, *vlp;
    ppd_adam af, ae;
    ppd_ad_tape tape;
    ppd__flow_tws tw;
    ppd_rng rng;
    int epochs, best_epoch, bad;           /* epochs run, best one (-1 none), epochs since */
    double best_val, last_train;           /* mean validation / training log q */
} ppd__emb_fit;

static void ppd__emb_fit_free(ppd__emb_fit *F, const ppd_allocator *a, const ppd_flow *f) {
    ppd_free(a, F->idx); ppd_free(a, F->mf); ppd_free(a, F->vf); ppd_free(a, F->me); ppd_free(a, F->ve);
    ppd_free(a, F->bestf); ppd_free(a, F->beste); ppd_free(a, F->bth); ppd_free(a, F->bx);
    ppd_free(a, F->vth); ppd_free(a, F->vx); ppd_free(a, F->vcx); ppd_free(a, F->vlp);
    if (F->tape.arena) ppd_ad_tape_destroy(&F->tape);
    if (F->tw.w) ppd__flow_tws_free(f, &F->tw);
}

static void ppd__emb_gather(const int *rows, int n, int w, const float *src, float *dst) {
    int i;
    for (i = 0; i < n; i++) memcpy(dst + (size_t)i * w, src + (size_t)rows[i] * w, sizeof(float) * (size_t)w);
}

/* Buffers, split (the flow trainer's rule), both standardisations from the
   training split (the flow's context z-score is the identity), optimisers. */
static ppd_status ppd__emb_fit_setup(ppd__emb_fit *F, ppd_emb *e, ppd_flow *f, int n, const float *theta,
                                     const float *x, ppd_err *err) {
    const ppd_allocator *a = &f->allocator;
    int D = f->d, L = e->d.n_in, C = f->c, i, nv1;
    float *th = NULL, *xt = NULL, *cx = NULL;
    ppd_adam_desc ad;
    ppd_status s;
    F->n = n;
    F->n_val = (int)((double)n * (double)F->d.val_frac);
    if (F->n_val >= n) F->n_val = n - 1;
    F->n_train = n - F->n_val;
    F->bsz = PPD__MIN(F->d.batch, F->n_train);
    F->nth = PPD__MIN(F->d.n_threads, F->bsz);
    nv1 = F->n_val > 0 ? F->n_val : 1;
    F->idx = (int *)ppd_malloc(a, sizeof(int) * (size_t)n);
    F->mf = (float *)ppd_calloc(a, f->n_params, sizeof(float)); F->vf = (float *)ppd_calloc(a, f->n_params, sizeof(float));
    F->me = (float *)ppd_calloc(a, e->n_params, sizeof(float)); F->ve = (float *)ppd_calloc(a, e->n_params, sizeof(float));
    F->bestf = (float *)ppd_malloc(a, sizeof(float) * f->n_params); F->beste = (float *)ppd_malloc(a, sizeof(float) * e->n_params);
    F->bth = (float *)ppd_malloc(a, sizeof(float) * (size_t)F->bsz * D); F->bx = (float *)ppd_malloc(a, sizeof(float) * (size_t)F->bsz * L);
    F->vth = (float *)ppd_malloc(a, sizeof(float) * (size_t)nv1 * D); F->vx = (float *)ppd_malloc(a, sizeof(float) * (size_t)nv1 * L);
    F->vcx = (float *)ppd_malloc(a, sizeof(float) * (size_t)nv1 * C); F->vlp = (float *)ppd_malloc(a, sizeof(float) * (size_t)nv1);
    th = (float *)ppd_malloc(a, sizeof(float) * (size_t)F->n_train * D);
    xt = (float *)ppd_malloc(a, sizeof(float) * (size_t)F->n_train * L);
    cx = (float *)ppd_malloc(a, sizeof(float) * (size_t)F->n_train * C);
    if (!F->idx || !F->mf || !F->vf || !F->me || !F->ve || !F->bestf || !F->beste || !F->bth || !F->bx ||
        !F->vth || !F->vx || !F->vcx || !F->vlp || !th || !xt || !cx) {
        s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "emb_flow_fit: buffers for %d rows", n); goto done;
    }
    /* one tape for the steps (bsz rows with gradients) and the inference
       passes (PPD__EMB_CHUNK rows at a time) */
    if ((s = ppd__emb_tape(e, PPD__MAX(F->bsz, PPD__EMB_CHUNK), F->nth, &F->tape, err)) != PPD_OK) goto done;
    if ((s = ppd__flow_tws_alloc(f, F->nth, (F->bsz + F->nth - 1) / F->nth, &F->tw, err)) != PPD_OK) goto done;
    ppd_rng_seed(&F->rng, F->d.seed, 0x5452u /* "TR", as the flow trainer */);
    for (i = 0; i < n; i++) F->idx[i] = i;
    ppd_rng_shuffle(&F->rng, F->idx, (size_t)n);
    ppd__emb_gather(F->idx + F->n_train, F->n_val, D, theta, F->vth);
    ppd__emb_gather(F->idx + F->n_train, F->n_val, L, x, F->vx);
    ppd__emb_gather(F->idx, F->n_train, D, theta, th);
    ppd__emb_gather(F->idx, F->n_train, L, x, xt);
    if (F->n_train >= 2) {
        if ((s = ppd_emb_set_zscore(e, F->n_train, xt, err)) != PPD_OK) goto done;
        if ((s = ppd__emb_infer(e, &F->tape, F->n_train, xt, cx, err)) != PPD_OK) goto done;
        if ((s = ppd_flow_set_zscore(f, F->n_train, th, cx, err)) != PPD_OK) goto done;
    }
    for (i = 0; i < C; i++) { f->ctx_mean[i] = 0.0f; f->ctx_std[i] = 1.0f; }
    memset(&ad, 0, sizeof ad);
    ad.lr = F->d.lr;
    if ((s = ppd_adam_init(&F->af, &ad, f->n_params, F->mf, F->vf)) != PPD_OK ||
        (s = ppd_adam_init(&F->ae, &ad, e->n_params, F->me, F->ve)) != PPD_OK) {
        s = ppd_err_set(err, s, "emb_flow_fit: %s", F->af.err.status ? F->af.err.msg : F->ae.err.msg); goto done;
    }
    memcpy(F->bestf, f->params, sizeof(float) * f->n_params);
    memcpy(F->beste, e->params, sizeof(float) * e->n_params);
done:
    ppd_free(a, th); ppd_free(a, xt); ppd_free(a, cx);
    return s;
}

/* One epoch of joint steps; *mean_lp = mean training log q. */
static ppd_status ppd__emb_fit_epoch(ppd__emb_fit *F, ppd_emb *e, ppd_flow *f, const float *theta, const float *x,
                                     int epoch, double *mean_lp, ppd_err *err) {
    int steps = F->n_train / F->bsz, st;
    float lr = F->d.lr;
    double tot = 0.0;
    ppd_status s;
    if (F->d.lr_cosine)
        lr = (float)((double)F->d.lr * (0.01 + 0.99 * 0.5 * (1.0 + cos(PPD__PI * (double)epoch / (double)F->d.max_epochs))));
    ppd_rng_shuffle(&F->rng, F->idx, (size_t)F->n_train);
    for (st = 0; st < steps; st++) {
        double sum, nn;
        float norm;
        size_t q;
        ppd__emb_gather(F->idx + (size_t)st * F->bsz, F->bsz, f->d, theta, F->bth);
        ppd__emb_gather(F->idx + (size_t)st * F->bsz, F->bsz, e->d.n_in, x, F->bx);
        s = ppd__emb_joint_step(e, f, &F->tape, &F->tw, F->bsz, F->bth, F->bx, &sum, err);
        if (s == PPD_ERR_NOT_FINITE)
            return ppd_err_set(err, s, "flow+embedding training: non-finite loss at epoch %d step %d (lr %g)", epoch + 1, st + 1, (double)F->d.lr);
        if (s != PPD_OK) return s;
        /* one clip over both nets: they descend one loss */
        nn = ppd__flow_sumsq(f->grads, f->n_params) + ppd__flow_sumsq(e->grads, e->n_params);
        norm = (float)sqrt(nn);
        if (!isfinite(norm))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "flow+embedding training: non-finite gradient at epoch %d step %d", epoch + 1, st + 1);
        if (F->d.clip > 0.0f) {
            float c = F->d.clip / (norm + 1e-6f);
            if (c < 1.0f) {
                for (q = 0; q < f->n_params; q++) f->grads[q] *= c;
                for (q = 0; q < e->n_params; q++) e->grads[q] *= c;
            }
        }
        if ((s = ppd_adam_step(&F->af, f->params, f->grads, lr, F->af.d.beta1)) != PPD_OK ||
            (s = ppd_adam_step(&F->ae, e->params, e->grads, lr, F->ae.d.beta1)) != PPD_OK)
            return ppd_err_set(err, s, "flow+embedding training: epoch %d step %d: %s", epoch + 1, st + 1,
                               F->af.err.status ? F->af.err.msg : F->ae.err.msg);
        tot += sum;
    }
    *mean_lp = tot / ((double)steps * F->bsz);
    return PPD_OK;
}

static ppd_status ppd__emb_fit_val(ppd__emb_fit *F, ppd_emb *e, ppd_flow *f, double *val, ppd_err *err) {
    double s = 0.0;
    int i;
    PPD__TRY(ppd__emb_infer(e, &F->tape, F->n_val, F->vx, F->vcx, err));
    PPD__TRY(ppd_flow_log_prob(f, F->n_val, F->vth, F->vcx, F->vlp, F->nth, err));
    for (i = 0; i < F->n_val; i++) s += (double)F->vlp[i];
    *val = s / F->n_val;
    return PPD_OK;
}

/* The whole state of a joint fit after an epoch (both nets, Adam, best
   weights, counters, rng, row order): a checkpoint resumes bit for bit. */
static ppd_status ppd__emb_fit_save(const ppd__emb_fit *F, const ppd_emb *e, const ppd_flow *f, ppd_buf *b) {
    int i;
    ppd_buf_put(b, "EFIT", 4);
    ppd_buf_put_u32(b, 1u);
    ppd_buf_put_i32(b, F->n); ppd_buf_put_i32(b, F->n_train);
    ppd_emb_serialize(e, b);
    ppd_flow_serialize(f, b);
    ppd_buf_put_f32s(b, F->mf, f->n_params); ppd_buf_put_f32s(b, F->vf, f->n_params);
    ppd_buf_put_f32s(b, F->me, e->n_params); ppd_buf_put_f32s(b, F->ve, e->n_params);
    ppd_buf_put_f32s(b, F->bestf, f->n_params); ppd_buf_put_f32s(b, F->beste, e->n_params);
    ppd_buf_put_u64(b, (uint64_t)F->af.t); ppd_buf_put_u64(b, (uint64_t)F->ae.t);
    ppd_buf_put_f64(b, F->best_val); ppd_buf_put_f64(b, F->last_train);
    ppd_buf_put_i32(b, F->best_epoch); ppd_buf_put_i32(b, F->epochs); ppd_buf_put_i32(b, F->bad);
    for (i = 0; i < 4; i++) ppd_buf_put_u64(b, F->rng.s[i]);
    ppd_buf_put_f64(b, F->rng.spare); ppd_buf_put_i32(b, F->rng.has_spare);
    for (i = 0; i < F->n; i++) ppd_buf_put_i32(b, F->idx[i]);
    return ppd_buf_put_u32(b, 0x45464954u);
}

/* Load a state saved by ppd__emb_fit_save into a fit set up on the same data. */
static ppd_status ppd__emb_fit_load(ppd__emb_fit *F, ppd_emb *e, ppd_flow *f, ppd_rd *r, ppd_err *err) {
    char tag[4];
    uint32_t ver, endm;
    int32_t n, ntr, iv;
    uint64_t u;
    ppd_emb te;
    ppd_flow tf;
    ppd_status s;
    int i;
    PPD__TRY(ppd_rd_get(r, tag, 4, "embedding fit tag"));
    PPD__TRY(ppd_rd_u32(r, &ver, "embedding fit version"));
    if (memcmp(tag, "EFIT", 4) || ver != 1u) return ppd_err_set(err, PPD_ERR_FORMAT, "checkpoint: not a flow + embedding training state");
    PPD__TRY(ppd_rd_i32(r, &n, "n")); PPD__TRY(ppd_rd_i32(r, &ntr, "n_train"));
    if (n != F->n || ntr != F->n_train)
        return ppd_err_set(err, PPD_ERR_SHAPE, "checkpoint: state for %d rows (%d training), this run has %d (%d)", (int)n, (int)ntr, F->n, F->n_train);
    PPD__TRY(ppd_emb_deserialize(&te, r, &e->d.allocator, err));
    s = te.n_params == e->n_params && te.d.n_in == e->d.n_in && te.d.n_out == e->d.n_out ? PPD_OK
        : ppd_err_set(err, PPD_ERR_SHAPE, "checkpoint: its embedding net has another configuration");
    if (s == PPD_OK) {
        memcpy(e->params, te.params, sizeof(float) * e->n_params);
        memcpy(e->x_mean, te.x_mean, sizeof(float) * (size_t)e->d.n_in);
        memcpy(e->x_std, te.x_std, sizeof(float) * (size_t)e->d.n_in);
    }
    ppd_emb_destroy(&te);
    if (s != PPD_OK) return s;
    PPD__TRY(ppd_flow_deserialize(&tf, r, &f->allocator, err));
    s = tf.n_params == f->n_params && tf.d == f->d && tf.c == f->c ? PPD_OK
        : ppd_err_set(err, PPD_ERR_SHAPE, "checkpoint: its flow has another configuration");
    if (s == PPD_OK) {
        memcpy(f->params, tf.params, sizeof(float) * f->n_params);
        memcpy(f->theta_mean, tf.theta_mean, sizeof(float) * (size_t)f->d);
        memcpy(f->theta_std, tf.theta_std, sizeof(float) * (size_t)f->d);
        memcpy(f->ctx_mean, tf.ctx_mean, sizeof(float) * (size_t)f->c);
        memcpy(f->ctx_std, tf.ctx_std, sizeof(float) * (size_t)f->c);
        memcpy(f->perm, tf.perm, sizeof(int) * (size_t)f->nt * f->d);
    }
    ppd_flow_destroy(&tf);
    if (s != PPD_OK) return s;
    PPD__TRY(ppd_rd_f32s(r, F->mf, f->n_params, "adam m")); PPD__TRY(ppd_rd_f32s(r, F->vf, f->n_params, "adam v"));
    PPD__TRY(ppd_rd_f32s(r, F->me, e->n_params, "adam m")); PPD__TRY(ppd_rd_f32s(r, F->ve, e->n_params, "adam v"));
    PPD__TRY(ppd_rd_f32s(r, F->bestf, f->n_params, "best weights")); PPD__TRY(ppd_rd_f32s(r, F->beste, e->n_params, "best weights"));
    PPD__TRY(ppd_rd_u64(r, &u, "adam t")); F->af.t = (long)u;
    PPD__TRY(ppd_rd_u64(r, &u, "adam t")); F->ae.t = (long)u;
    PPD__TRY(ppd_rd_f64(r, &F->best_val, "best val")); PPD__TRY(ppd_rd_f64(r, &F->last_train, "last train"));
    PPD__TRY(ppd_rd_i32(r, &iv, "best epoch")); F->best_epoch = iv;
    PPD__TRY(ppd_rd_i32(r, &iv, "epochs")); F->epochs = iv;
    PPD__TRY(ppd_rd_i32(r, &iv, "bad epochs")); F->bad = iv;
    for (i = 0; i < 4; i++) PPD__TRY(ppd_rd_u64(r, &F->rng.s[i], "rng"));
    PPD__TRY(ppd_rd_f64(r, &F->rng.spare, "rng spare"));
    PPD__TRY(ppd_rd_i32(r, &iv, "rng has_spare")); F->rng.has_spare = iv;
    for (i = 0; i < F->n; i++) {
        PPD__TRY(ppd_rd_i32(r, &iv, "row index"));
        if (iv < 0 || iv >= F->n) return ppd_err_set(err, PPD_ERR_FORMAT, "checkpoint: row index %d out of range", (int)iv);
        F->idx[i] = iv;
    }
    PPD__TRY(ppd_rd_u32(r, &endm, "end marker"));
    if (endm != 0x45464954u) return ppd_err_set(err, PPD_ERR_FORMAT, "checkpoint: bad end marker");
    return PPD_OK;
}

/* Checkpoint of a joint fit: a "CKPT" blob, stage 2 (>>sbi's stages 0 and 1
   are the encoder and the flow trainers), no encoder, then the state. */
#define PPD__EMB_CK_STAGE 2u
static ppd_status ppd__emb_ck_write(const char *path, const ppd__emb_fit *F, const ppd_emb *e, const ppd_flow *f, ppd_err *err) {
    ppd_buf b;
    ppd_status s;
    memset(&b, 0, sizeof b);
    b.allocator = f->allocator;
    ppd_buf_put_u32(&b, PPD__EMB_CK_STAGE);
    ppd_buf_put_u32(&b, 0u);
    s = ppd__emb_fit_save(F, e, f, &b);
    if (s != PPD_OK || b.failed) { ppd_buf_free(&b); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "checkpoint %s: building it", path); }
    s = ppd_io_save_blob(path, "CKPT", 1, &b, err);
    ppd_buf_free(&b);
    return s;
}

static ppd_status ppd__emb_ck_read(const char *path, ppd__emb_fit *F, ppd_emb *e, ppd_flow *f, ppd_err *err) {
    ppd_buf b;
    ppd_rd r;
    uint32_t stage = 0, enc = 0, ver = 0;
    ppd_status s;
    memset(&b, 0, sizeof b);
    b.allocator = f->allocator;
    /* up to >>sbi's version (2: an ensemble size follows), so that its
       checkpoints are named as not ours rather than as too new */
    PPD__TRY(ppd_io_load_blob(path, "CKPT", 2, &ver, &b, err));
    memset(&r, 0, sizeof r);
    r.p = b.data; r.len = b.len; r.err = err;
    if ((s = ppd_rd_u32(&r, &stage, "checkpoint stage")) == PPD_OK && (s = ppd_rd_u32(&r, &enc, "checkpoint encoder flag")) == PPD_OK) {
        if (stage != PPD__EMB_CK_STAGE || enc != 0u || ver != 1u)
            s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "checkpoint %s (stage %u, encoder %u) is not from a flow + embedding run",
                            path, (unsigned)stage, (unsigned)enc);
        else s = ppd__emb_fit_load(F, e, f, &r, err);
    }
    ppd_buf_free(&b);
    return s;
}

/* The fit with checkpoint/resume (NULL path: none): ppd_emb_flow_fit and
   >>sbi's desc.checkpoint / resume / stop_after_epochs (> 0: stop after that
   many epochs of this call with PPD_ERR_MAX_STEPS, the checkpoint left). */
static ppd_status ppd__emb_flow_fit_ck(ppd_emb *e, ppd_flow *f, const ppd_flow_train_desc *desc, int n,
                                       const float *theta, const float *x, ppd_emb_fit_report *rep,
                                       const char *ckpt, int resume, int stop_after, ppd_err *err) {
    ppd__emb_fit F;
    int i, run = 0;
    ppd_status s;
    PPD__TRY(ppd__emb_flow_check(e, f, n, theta, x, err, "emb_flow_fit"));
    if (n < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_flow_fit: n = %d rows, need >= 2", n);
    for (i = 0; i < n; i++) {
        if (!ppd__flow_row_finite(theta + (size_t)i * f->d, f->d) || !ppd__flow_row_finite(x + (size_t)i * e->d.n_in, e->d.n_in))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "emb_flow_fit: row %d has a non-finite value (drop such rows first)", i);
        if (f->has_tf && !ppd_flow_in_support(f, theta + (size_t)i * f->d))
            return ppd__flow_support_err(f, theta + (size_t)i * f->d, i, err, "emb_flow_fit");
    }
    memset(&F, 0, sizeof F);
    if (desc) F.d = *desc;
    ppd__flow_train_defaults(&F.d);
    if (!(F.d.lr > 0.0f) || !(F.d.val_frac >= 0.0f && F.d.val_frac < 1.0f))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_flow_fit: lr = %g (want > 0), val_frac = %g (want [0,1))", (double)F.d.lr, (double)F.d.val_frac);
    F.best_val = -HUGE_VAL; F.best_epoch = -1;
    s = ppd__emb_fit_setup(&F, e, f, n, theta, x, err);
    if (s == PPD_OK && ckpt && resume) {
        FILE *fp = fopen(ckpt, "rb");
        if (fp) {   /* nothing there: start fresh */
            fclose(fp);
            if ((s = ppd__emb_ck_read(ckpt, &F, e, f, err)) == PPD_OK)
                ppd_log(&F.d.logger, "sbi: resuming the flow + embedding training from %s (epoch %d)", ckpt, F.epochs);
        }
    }
    while (s == PPD_OK && F.epochs < F.d.max_epochs && F.bad < F.d.patience) {
        double val;
        int done;
        if ((s = ppd__emb_fit_epoch(&F, e, f, theta, x, F.epochs, &F.last_train, err)) != PPD_OK) break;
        val = F.last_train;
        if (F.n_val > 0 && (s = ppd__emb_fit_val(&F, e, f, &val, err)) != PPD_OK) break;
        if (!isfinite(val)) { s = ppd_err_set(err, PPD_ERR_NOT_FINITE, "flow+embedding training: non-finite validation log-prob after epoch %d", F.epochs + 1); break; }
        F.epochs++;
        if (val > F.best_val) {
            F.best_val = val; F.best_epoch = F.epochs; F.bad = 0;
            memcpy(F.bestf, f->params, sizeof(float) * f->n_params);
            memcpy(F.beste, e->params, sizeof(float) * e->n_params);
        } else F.bad++;
        done = F.bad >= F.d.patience || F.epochs >= F.d.max_epochs;
        ppd_log_progress(&F.d.logger, "flow", F.epochs, done ? F.epochs : PPD__MIN(F.d.max_epochs, F.epochs + F.d.patience - F.bad),
                         "train %.4f val %.4f best %.4f (epoch %d; flow + embedding)", F.last_train, val, F.best_val, F.best_epoch);
        if (ckpt && (s = ppd__emb_ck_write(ckpt, &F, e, f, err)) != PPD_OK) break;
        if (stop_after > 0 && ++run >= stop_after && !done) {
            s = ppd_err_set(err, PPD_ERR_MAX_STEPS, "sbi_train: stopped after %d epochs as asked (stop_after_epochs); resume from the checkpoint", run);
            break;
        }
    }
    if (F.best_epoch >= 0) {
        memcpy(f->params, F.bestf, sizeof(float) * f->n_params);
        memcpy(e->params, F.beste, sizeof(float) * e->n_params);
    }
    if (rep) { rep->epochs = F.epochs; rep->best_epoch = F.best_epoch; rep->best_val = F.best_val; rep->last_train = F.last_train; }
    ppd__emb_fit_free(&F, &f->allocator, f);
    return s;
}

PPD_API ppd_status ppd_emb_flow_fit(ppd_emb *e, ppd_flow *f, const ppd_flow_train_desc *desc, int n,
                                    const float *theta, const float *x, ppd_emb_fit_report *rep, ppd_err *err) {
    return ppd__emb_flow_fit_ck(e, f, desc, n, theta, x, rep, NULL, 0, 0, err);
}

/* ---- serialisation ---- */

PPD_API ppd_status ppd_emb_serialize(const ppd_emb *e, ppd_buf *b) {
    int l;
    if (!e || !e->params || !b) return PPD_ERR_INVALID_ARG;
    ppd_buf_put(b, "EMBN", 4);
    ppd_buf_put_u32(b, PPD__EMB_VERSION);
    ppd_buf_put_i32(b, e->d.kind); ppd_buf_put_i32(b, e->d.n_in); ppd_buf_put_i32(b, e->d.n_out);
    ppd_buf_put_i32(b, e->d.n_layers); ppd_buf_put_i32(b, e->d.kernel);
    for (l = 0; l < e->d.n_layers; l++) ppd_buf_put_i32(b, e->d.width[l]);
    ppd_buf_put_u64(b, (uint64_t)e->n_params);
    ppd_buf_put_f32s(b, e->x_mean, (size_t)e->d.n_in);
    ppd_buf_put_f32s(b, e->x_std, (size_t)e->d.n_in);
    ppd_buf_put_f32s(b, e->params, e->n_params);
    return ppd_buf_put_u32(b, 0x454d4221u);
}

PPD_API ppd_status ppd_emb_deserialize(ppd_emb *e, ppd_rd *r, const ppd_allocator *a, ppd_err *err) {
    char tag[4];
    uint32_t ver, endm;
    int32_t v[5];
    uint64_t np;
    ppd_emb_desc d;
    ppd_status s;
    int l;
    if (!e || !r) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "emb_deserialize: NULL argument");
    memset(e, 0, sizeof *e);
    PPD__TRY(ppd_rd_get(r, tag, 4, "embedding tag"));
    if (memcmp(tag, "EMBN", 4)) return ppd_err_set(err, PPD_ERR_FORMAT, "embedding: not an embedding net");
    PPD__TRY(ppd_rd_u32(r, &ver, "embedding version"));
    if (ver > PPD__EMB_VERSION) return ppd_err_set(err, PPD_ERR_VERSION, "embedding: version %u, this build reads <= %u", ver, PPD__EMB_VERSION);
    for (l = 0; l < 5; l++) PPD__TRY(ppd_rd_i32(r, &v[l], "embedding header"));
    memset(&d, 0, sizeof d);
    d.kind = v[0]; d.n_in = v[1]; d.n_out = v[2]; d.n_layers = v[3]; d.kernel = v[4];
    if (a) d.allocator = *a;
    if (d.n_layers < 1 || d.n_layers > PPD_EMB_MAX_LAYERS || d.kernel < 1)
        return ppd_err_set(err, PPD_ERR_FORMAT, "embedding: bad header (%d layers, kernel %d)", d.n_layers, d.kernel);
    for (l = 0; l < d.n_layers; l++) { int32_t w; PPD__TRY(ppd_rd_i32(r, &w, "embedding width")); d.width[l] = w; }
    PPD__TRY(ppd_rd_u64(r, &np, "embedding parameter count"));
    /* sizes the bytes left cannot hold are corrupt: refuse before allocating */
    if (d.n_in < 1 || (uint64_t)d.n_in > (r->len - r->pos) / 8 || np > (r->len - r->pos) / 4)
        return ppd_err_set(err, PPD_ERR_FORMAT, "embedding: n_in = %d, %lu parameters do not fit the %lu bytes left",
                           d.n_in, (unsigned long)np, (unsigned long)(r->len - r->pos));
    if ((s = ppd_emb_create(e, &d, NULL, err)) != PPD_OK) {
        char why[sizeof err->msg];
        snprintf(why, sizeof why, "%s", err ? err->msg : "bad configuration");
        return s == PPD_ERR_OUT_OF_MEMORY ? s : ppd_err_set(err, PPD_ERR_FORMAT, "embedding: %s", why);
    }
    if (np != (uint64_t)e->n_params)
        s = ppd_err_set(err, PPD_ERR_FORMAT, "embedding: %lu parameters stored, the configuration has %lu", (unsigned long)np, (unsigned long)e->n_params);
    if (s == PPD_OK) s = ppd_rd_f32s(r, e->x_mean, (size_t)d.n_in, "embedding input mean");
    if (s == PPD_OK) s = ppd_rd_f32s(r, e->x_std, (size_t)d.n_in, "embedding input sd");
    if (s == PPD_OK) s = ppd_rd_f32s(r, e->params, e->n_params, "embedding weights");
    if (s == PPD_OK && (s = ppd_rd_u32(r, &endm, "embedding end marker")) == PPD_OK && endm != 0x454d4221u)
        s = ppd_err_set(err, PPD_ERR_FORMAT, "embedding: bad end marker");
    if (s != PPD_OK) ppd_emb_destroy(e);
    return s;
}

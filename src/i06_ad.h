/* =========================================================================
   >>ad (implementation)
   =========================================================================
   Arena: one malloc'd block, bump-allocated in 64-byte aligned pieces.
   Every op: check the sticky error, validate shapes, allocate the output
   (and its gradient when an input has one and the tape records), compute,
   and push a node whose backward kernel ADDS into the inputs' gradients.
   Op caches (argmax, norm stats, im2col scratch) are taken in the forward
   pass, so backward never allocates.                                      */

#define PPD__AD_ALIGN 64

static ppd_status ppd__ad_fail(ppd_ad_tape *t, ppd_status s, const char *fmt, ...) PPD__PRINTF(3, 4);
static ppd_status ppd__ad_fail(ppd_ad_tape *t, ppd_status s, const char *fmt, ...) {
    if (t->err.status == PPD_OK) {
        va_list ap;
        t->err.status = s;
        va_start(ap, fmt);
        vsnprintf(t->err.msg, sizeof t->err.msg, fmt, ap);
        va_end(ap);
    }
    return t->err.status;
}

static void *ppd__ad_bump(ppd_ad_tape *t, size_t bytes, const char *what) {
    uintptr_t base = (uintptr_t)t->arena;
    uintptr_t cur = base + t->used;
    size_t off = (size_t)(((cur + (PPD__AD_ALIGN - 1)) & ~(uintptr_t)(PPD__AD_ALIGN - 1)) - base);
    if (t->err.status != PPD_OK) return NULL;
    if (off > t->cap || bytes > t->cap - off) {
        ppd__ad_fail(t, PPD_ERR_ARENA_FULL,
                     "ad: arena full in %s: need %lu bytes, %lu of %lu used (raise ppd_ad_desc.arena_bytes)",
                     what, (unsigned long)bytes, (unsigned long)t->used, (unsigned long)t->cap);
        return NULL;
    }
    t->used = off + bytes;
    if (t->used > t->high_water) t->high_water = t->used;
    return t->arena + off;
}

static float *ppd__ad_floats(ppd_ad_tape *t, size_t n, int zero, const char *what) {
    float *p = (float *)ppd__ad_bump(t, n * sizeof(float), what);
    if (p && zero) memset(p, 0, n * sizeof(float));
    return p;
}

PPD_API ppd_status ppd_ad_tape_create(ppd_ad_tape *t, const ppd_ad_desc *desc) {
    ppd_ad_desc d;
    if (!t) return PPD_ERR_INVALID_ARG;
    memset(t, 0, sizeof *t);
    if (desc) d = *desc; else memset(&d, 0, sizeof d);
    if (d.arena_bytes == 0) d.arena_bytes = (size_t)64 << 20;
    if (d.max_nodes == 0) d.max_nodes = 4096;
    if (d.n_threads <= 0) d.n_threads = 1;
    if (d.max_nodes < 0)
        return ppd_err_set(&t->err, PPD_ERR_INVALID_ARG, "ad: max_nodes=%d must be >= 0", d.max_nodes);
    t->allocator = d.allocator;
    t->arena = (unsigned char *)ppd_malloc(&t->allocator, d.arena_bytes);
    t->nodes = (ppd_ad_node *)ppd_malloc(&t->allocator, (size_t)d.max_nodes * sizeof(ppd_ad_node));
    /* one packing panel per thread, so GEMM-backed ops never allocate */
    t->gemm_ws_n = ppd_sgemm_ws_max_floats(d.n_threads);
    t->gemm_ws = t->gemm_ws_n ? (float *)ppd_malloc(&t->allocator, t->gemm_ws_n * sizeof(float)) : NULL;
    if (!t->arena || !t->nodes || (t->gemm_ws_n && !t->gemm_ws)) {
        ppd_free(&t->allocator, t->arena);
        ppd_free(&t->allocator, t->nodes);
        ppd_free(&t->allocator, t->gemm_ws);
        t->arena = NULL; t->nodes = NULL; t->gemm_ws = NULL; t->gemm_ws_n = 0;
        return ppd_err_set(&t->err, PPD_ERR_OUT_OF_MEMORY, "ad: cannot allocate a %lu-byte arena",
                           (unsigned long)d.arena_bytes);
    }
    t->cap = d.arena_bytes;
    t->max_nodes = d.max_nodes;
    t->n_threads = d.n_threads;
    ppd_err_clear(&t->err);
    return PPD_OK;
}

PPD_API void ppd_ad_tape_destroy(ppd_ad_tape *t) {
    if (!t) return;
    ppd_free(&t->allocator, t->arena);
    ppd_free(&t->allocator, t->nodes);
    ppd_free(&t->allocator, t->gemm_ws);
    t->arena = NULL; t->nodes = NULL; t->gemm_ws = NULL; t->gemm_ws_n = 0;
    t->cap = t->used = 0;
    t->n_nodes = t->max_nodes = 0;
}

PPD_API void ppd_ad_tape_reset(ppd_ad_tape *t) {
    if (!t) return;
    t->used = 0;
    t->n_nodes = 0;
    ppd_err_clear(&t->err);
}

PPD_API void ppd_ad_set_no_grad(ppd_ad_tape *t, int no_grad) { if (t) t->no_grad = no_grad != 0; }

PPD_API const char *ppd_ad_message(const ppd_ad_tape *t) { return t ? t->err.msg : ""; }

PPD_API ppd_status ppd_ad_alloc(ppd_ad_tape *t, size_t n, float **out) {
    if (!t || !out) return PPD_ERR_INVALID_ARG;
    *out = NULL;
    if (t->err.status) return t->err.status;
    *out = ppd__ad_floats(t, n ? n : 1, 0, "ppd_ad_alloc");
    return t->err.status;
}

/* Validated shape -> element count; 0 on a bad shape (message set). */
static size_t ppd__ad_shape_size(ppd_ad_tape *t, int ndim, const int *shape, const char *what) {
    size_t n = 1;
    int i;
    if (ndim < 1 || ndim > PPD_AD_MAX_DIM || !shape) {
        ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: %s: ndim=%d, expected 1..%d", what, ndim, PPD_AD_MAX_DIM);
        return 0;
    }
    for (i = 0; i < ndim; i++) {
        if (shape[i] < 1) {
            ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: %s: shape[%d]=%d, expected >= 1", what, i, shape[i]);
            return 0;
        }
        n *= (size_t)shape[i];
    }
    return n;
}

/* Output tensor: data uninitialised (ops overwrite it), grad zeroed if asked. */
static ppd_tensor *ppd__ad_tensor(ppd_ad_tape *t, int ndim, const int *shape, int need_grad,
                                  const char *what) {
    ppd_tensor *x;
    size_t n = ppd__ad_shape_size(t, ndim, shape, what);
    int i;
    if (!n) return NULL;
    x = (ppd_tensor *)ppd__ad_bump(t, sizeof(ppd_tensor), what);
    if (!x) return NULL;
    x->data = ppd__ad_floats(t, n, 0, what);
    x->grad = NULL;
    if (need_grad && !t->no_grad) x->grad = ppd__ad_floats(t, n, 1, what);
    if (!x->data || (need_grad && !t->no_grad && !x->grad)) return NULL;
    x->ndim = ndim;
    for (i = 0; i < PPD_AD_MAX_DIM; i++) x->shape[i] = i < ndim ? shape[i] : 1;
    x->size = n;
    return x;
}

PPD_API ppd_status ppd_ad_leaf(ppd_ad_tape *t, float *data, float *grad, int ndim, const int *shape,
                               ppd_tensor **out) {
    ppd_tensor *x;
    size_t n;
    int i;
    if (!t || !out) return PPD_ERR_INVALID_ARG;
    *out = NULL;
    if (t->err.status) return t->err.status;
    if (!data) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: leaf: data is NULL");
    n = ppd__ad_shape_size(t, ndim, shape, "leaf");
    if (!n) return t->err.status;
    x = (ppd_tensor *)ppd__ad_bump(t, sizeof(ppd_tensor), "leaf");
    if (!x) return t->err.status;
    x->data = data;
    x->grad = t->no_grad ? NULL : grad;
    x->ndim = ndim;
    for (i = 0; i < PPD_AD_MAX_DIM; i++) x->shape[i] = i < ndim ? shape[i] : 1;
    x->size = n;
    *out = x;
    return PPD_OK;
}

PPD_API ppd_status ppd_ad_new(ppd_ad_tape *t, int ndim, const int *shape, int need_grad, ppd_tensor **out) {
    ppd_tensor *x;
    if (!t || !out) return PPD_ERR_INVALID_ARG;
    *out = NULL;
    if (t->err.status) return t->err.status;
    x = ppd__ad_tensor(t, ndim, shape, need_grad, "new");
    if (!x) return t->err.status;
    memset(x->data, 0, x->size * sizeof(float));
    *out = x;
    return PPD_OK;
}

/* Record a node for `out` (only when it carries a gradient). */
static ppd_ad_node *ppd__ad_push(ppd_ad_tape *t, const char *name, ppd_ad_backward_fn fn, ppd_tensor *out,
                                 ppd_tensor *a, ppd_tensor *b, ppd_tensor *c) {
    ppd_ad_node *nd;
    if (!out->grad) return NULL;
    if (t->n_nodes >= t->max_nodes) {
        ppd__ad_fail(t, PPD_ERR_ARENA_FULL, "ad: %s: tape full (%d nodes; raise ppd_ad_desc.max_nodes)",
                     name, t->max_nodes);
        return NULL;
    }
    nd = &t->nodes[t->n_nodes++];
    memset(nd, 0, sizeof *nd);
    nd->backward = fn;
    nd->name = name;
    nd->out = out;
    nd->in[0] = a; nd->in[1] = b; nd->in[2] = c;
    return nd;
}

/* Finish an op: optional finite check (PPD_CHECK_FINITE), publish output. */
static ppd_status ppd__ad_done(ppd_ad_tape *t, ppd_tensor *y, const char *name, ppd_tensor **out) {
#ifdef PPD_CHECK_FINITE
    size_t i;
    if (t->err.status == PPD_OK)
        for (i = 0; i < y->size; i++)
            if (!isfinite(y->data[i]))
                return ppd__ad_fail(t, PPD_ERR_NOT_FINITE, "ad: %s (node %d): output[%lu] = %g",
                                    name, t->n_nodes, (unsigned long)i, (double)y->data[i]);
#else
    (void)name;
#endif
    if (t->err.status) return t->err.status;
    *out = y;
    return PPD_OK;
}

#define PPD__AD_ENTER(t, out)                             \
    do {                                                  \
        if (!(t) || !(out)) return PPD_ERR_INVALID_ARG;   \
        *(out) = NULL;                                    \
        if ((t)->err.status) return (t)->err.status;      \
    } while (0)
#define PPD__AD_NEED(t, x) \
    do { if (!(x)) return ppd__ad_fail((t), PPD_ERR_INVALID_ARG, "ad: %s: input `%s` is NULL", op, #x); } while (0)
#define PPD__AD_GRAD(t, x) (!(t)->no_grad && (x) && (x)->grad)

static void ppd__ad_shape_str(const ppd_tensor *x, char *buf, size_t n) {
    int i;
    size_t k = 0;
    buf[0] = '\0';
    if (!x) { snprintf(buf, n, "(null)"); return; }
    k += (size_t)snprintf(buf + k, n - k, "(");
    for (i = 0; i < x->ndim && k < n; i++)
        k += (size_t)snprintf(buf + k, n - k, i ? ",%d" : "%d", x->shape[i]);
    if (k < n) snprintf(buf + k, n - k, ")");
}

static ppd_status ppd__ad_shape_fail(ppd_ad_tape *t, const char *op, const char *what,
                                     const ppd_tensor *a, const ppd_tensor *b) {
    char sa[64], sb[64];
    ppd__ad_shape_str(a, sa, sizeof sa);
    ppd__ad_shape_str(b, sb, sizeof sb);
    return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: %s: %s (got %s and %s)", op, what, sa, sb);
}

static void ppd__ad_gemm(ppd_ad_tape *t, int ta, int tb, int M, int N, int K, const float *A, int lda,
                         const float *B, int ldb, float beta, float *C, int ldc) {
    ppd_status s = ppd_sgemm_mt_ws(ta, tb, M, N, K, 1.0f, A, lda, B, ldb, beta, C, ldc, t->n_threads,
                                   t->gemm_ws, t->gemm_ws_n);
    if (s != PPD_OK) ppd__ad_fail(t, s, "ad: sgemm %dx%dx%d failed: %s", M, N, K, ppd_status_str(s));
}

/* ---- linear / masked_linear / matmul ---------------------------------- */
typedef struct ppd__ad_lin_aux { const float *mask; float *wm; float *tmp; } ppd__ad_lin_aux;

static void ppd__ad_linear_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *W = nd->in[1], *b = nd->in[2], *y = nd->out;
    int M = W->shape[0], K = W->shape[1], N = (int)(x->size / (size_t)K);
    ppd__ad_lin_aux *aux = (ppd__ad_lin_aux *)nd->aux;
    const float *w = aux ? aux->wm : W->data;
    if (x->grad) ppd__ad_gemm(t, 0, 0, N, K, M, y->grad, M, w, K, 1.0f, x->grad, K);
    if (W->grad) {
        if (!aux) ppd__ad_gemm(t, 1, 0, M, K, N, y->grad, M, x->data, K, 1.0f, W->grad, K);
        else {
            size_t i, n = (size_t)M * K;
            ppd__ad_gemm(t, 1, 0, M, K, N, y->grad, M, x->data, K, 0.0f, aux->tmp, K);
            for (i = 0; i < n; i++) W->grad[i] += aux->tmp[i] * aux->mask[i];
        }
    }
    if (b && b->grad) {
        int i, j;
        for (i = 0; i < N; i++) {
            const float *g = y->grad + (size_t)i * M;
            for (j = 0; j < M; j++) b->grad[j] += g[j];
        }
    }
}

static ppd_status ppd__ad_linear(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *W, const float *mask,
                                 ppd_tensor *b, ppd_tensor **yo, const char *op) {
    ppd_tensor *y;
    ppd_ad_node *nd;
    int M, K, N, i, j, shape[PPD_AD_MAX_DIM];
    int need;
    const float *w;
    ppd__ad_lin_aux *aux = NULL;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x); PPD__AD_NEED(t, W);
    if (W->ndim != 2) return ppd__ad_shape_fail(t, op, "W must be (M,K)", x, W);
    M = W->shape[0]; K = W->shape[1];
    if (x->shape[x->ndim - 1] != K) return ppd__ad_shape_fail(t, op, "x's last dim must equal W's K", x, W);
    if (b && b->size != (size_t)M) return ppd__ad_shape_fail(t, op, "b must have M elements", b, W);
    N = (int)(x->size / (size_t)K);
    for (i = 0; i < x->ndim; i++) shape[i] = x->shape[i];
    shape[x->ndim - 1] = M;
    need = PPD__AD_GRAD(t, x) || PPD__AD_GRAD(t, W) || PPD__AD_GRAD(t, b);
    y = ppd__ad_tensor(t, x->ndim, shape, need, op);
    if (!y) return t->err.status;
    w = W->data;
    if (mask) {
        size_t n = (size_t)M * K, q;
        aux = (ppd__ad_lin_aux *)ppd__ad_bump(t, sizeof *aux, op);
        if (!aux) return t->err.status;
        aux->mask = mask;
        aux->wm = ppd__ad_floats(t, n, 0, op);
        aux->tmp = (need && W->grad) ? ppd__ad_floats(t, n, 0, op) : NULL;
        if (!aux->wm) return t->err.status;
        for (q = 0; q < n; q++) aux->wm[q] = W->data[q] * mask[q];
        w = aux->wm;
    }
    ppd__ad_gemm(t, 0, 1, N, M, K, x->data, K, w, K, 0.0f, y->data, M);
    if (b)
        for (i = 0; i < N; i++) {
            float *r = y->data + (size_t)i * M;
            for (j = 0; j < M; j++) r[j] += b->data[j];
        }
    if (need) {
        nd = ppd__ad_push(t, op, ppd__ad_linear_bw, y, x, W, b);
        if (nd) nd->aux = aux;
    }
    return ppd__ad_done(t, y, op, yo);
}

PPD_API ppd_status ppd_ad_linear(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *W, ppd_tensor *b, ppd_tensor **y) {
    return ppd__ad_linear(t, x, W, NULL, b, y, "linear");
}

PPD_API ppd_status ppd_ad_masked_linear(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *W, const float *mask,
                                        ppd_tensor *b, ppd_tensor **y) {
    if (t && !t->err.status && !mask)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: masked_linear: mask is NULL");
    return ppd__ad_linear(t, x, W, mask, b, y, "masked_linear");
}

static void ppd__ad_matmul_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *a = nd->in[0], *b = nd->in[1], *c = nd->out;
    int N = a->shape[0], K = a->shape[1], M = b->shape[1];
    if (a->grad) ppd__ad_gemm(t, 0, 1, N, K, M, c->grad, M, b->data, M, 1.0f, a->grad, K);
    if (b->grad) ppd__ad_gemm(t, 1, 0, K, M, N, a->data, K, c->grad, M, 1.0f, b->grad, M);
}

PPD_API ppd_status ppd_ad_matmul(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, ppd_tensor **co) {
    const char *op = "matmul";
    ppd_tensor *c;
    int shape[2], need;
    PPD__AD_ENTER(t, co);
    PPD__AD_NEED(t, a); PPD__AD_NEED(t, b);
    if (a->ndim != 2 || b->ndim != 2 || a->shape[1] != b->shape[0])
        return ppd__ad_shape_fail(t, op, "need a(N,K) b(K,M)", a, b);
    shape[0] = a->shape[0]; shape[1] = b->shape[1];
    need = PPD__AD_GRAD(t, a) || PPD__AD_GRAD(t, b);
    c = ppd__ad_tensor(t, 2, shape, need, op);
    if (!c) return t->err.status;
    ppd__ad_gemm(t, 0, 0, shape[0], shape[1], a->shape[1], a->data, a->shape[1], b->data, shape[1], 0.0f,
                 c->data, shape[1]);
    if (need) ppd__ad_push(t, op, ppd__ad_matmul_bw, c, a, b, NULL);
    return ppd__ad_done(t, c, op, co);
}

/* ---- elementwise binary with trailing-dim broadcast -------------------- */
enum { PPD__AD_ADD, PPD__AD_SUB, PPD__AD_MUL };

static void ppd__ad_binary_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *a = nd->in[0], *b = nd->in[1], *c = nd->out;
    size_t inner = b->size, outer = a->size / inner, o, i;
    int kind = nd->iarg[0];
    (void)t;
    for (o = 0; o < outer; o++) {
        const float *g = c->grad + o * inner;
        if (a->grad) {
            float *ga = a->grad + o * inner;
            if (kind == PPD__AD_MUL) for (i = 0; i < inner; i++) ga[i] += g[i] * b->data[i];
            else for (i = 0; i < inner; i++) ga[i] += g[i];
        }
        if (b->grad) {
            if (kind == PPD__AD_ADD) for (i = 0; i < inner; i++) b->grad[i] += g[i];
            else if (kind == PPD__AD_SUB) for (i = 0; i < inner; i++) b->grad[i] -= g[i];
            else {
                const float *xa = a->data + o * inner;
                for (i = 0; i < inner; i++) b->grad[i] += g[i] * xa[i];
            }
        }
    }
}

static ppd_status ppd__ad_binary(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, int kind, const char *op,
                                 ppd_tensor **co) {
    ppd_tensor *c;
    size_t inner, outer, o, i;
    int need, k, ok = 1;
    ppd_ad_node *nd;
    PPD__AD_ENTER(t, co);
    PPD__AD_NEED(t, a); PPD__AD_NEED(t, b);
    if (b->ndim > a->ndim) ok = 0;
    else if (b->size != 1)
        for (k = 0; k < b->ndim; k++)
            if (b->shape[k] != a->shape[a->ndim - b->ndim + k]) ok = 0;
    if (!ok) return ppd__ad_shape_fail(t, op, "b must have a's shape or a's trailing dims", a, b);
    need = PPD__AD_GRAD(t, a) || PPD__AD_GRAD(t, b);
    c = ppd__ad_tensor(t, a->ndim, a->shape, need, op);
    if (!c) return t->err.status;
    inner = b->size; outer = a->size / inner;
    for (o = 0; o < outer; o++) {
        const float *x = a->data + o * inner, *y = b->data;
        float *z = c->data + o * inner;
        if (kind == PPD__AD_ADD) for (i = 0; i < inner; i++) z[i] = x[i] + y[i];
        else if (kind == PPD__AD_SUB) for (i = 0; i < inner; i++) z[i] = x[i] - y[i];
        else for (i = 0; i < inner; i++) z[i] = x[i] * y[i];
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_binary_bw, c, a, b, NULL)) != NULL) nd->iarg[0] = kind;
    return ppd__ad_done(t, c, op, co);
}

PPD_API ppd_status ppd_ad_add(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, ppd_tensor **c) {
    return ppd__ad_binary(t, a, b, PPD__AD_ADD, "add", c);
}
PPD_API ppd_status ppd_ad_sub(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, ppd_tensor **c) {
    return ppd__ad_binary(t, a, b, PPD__AD_SUB, "sub", c);
}
PPD_API ppd_status ppd_ad_mul(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, ppd_tensor **c) {
    return ppd__ad_binary(t, a, b, PPD__AD_MUL, "mul", c);
}

/* ---- bias (axis 1) and prelu (axis 1) --------------------------------- */
static void ppd__ad_bias_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *b = nd->in[1], *y = nd->out;
    size_t C = (size_t)x->shape[1], inner = x->size / ((size_t)x->shape[0] * C), n, c, i;
    (void)t;
    if (x->grad) for (i = 0; i < x->size; i++) x->grad[i] += y->grad[i];
    if (b->grad)
        for (n = 0; n < (size_t)x->shape[0]; n++)
            for (c = 0; c < C; c++) {
                const float *g = y->grad + (n * C + c) * inner;
                float s = 0.0f;
                for (i = 0; i < inner; i++) s += g[i];
                b->grad[c] += s;
            }
}

/* Output of a per-channel op on x(N, C, ...) with parameter p: y shaped as
   x (gradient if x or p needs one: *need), C channels of `inner` values. */
static ppd_tensor *ppd__ad_chan_out(ppd_ad_tape *t, const char *op, ppd_tensor *x, ppd_tensor *p, int *need, size_t *C,
                                    size_t *inner) {
    ppd_tensor *y;
    *need = PPD__AD_GRAD(t, x) || PPD__AD_GRAD(t, p);
    y = ppd__ad_tensor(t, x->ndim, x->shape, *need, op);
    *C = (size_t)x->shape[1];
    *inner = x->size / ((size_t)x->shape[0] * *C);
    return y;
}

static void ppd__ad_prelu_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *a = nd->in[1], *y = nd->out;
    size_t C = (size_t)x->shape[1], inner = x->size / ((size_t)x->shape[0] * C), n, c, i;
    (void)t;
    for (n = 0; n < (size_t)x->shape[0]; n++)
        for (c = 0; c < C; c++) {
            size_t off = (n * C + c) * inner;
            const float *xv = x->data + off, *g = y->grad + off;
            float ac = a->data[a->size == 1 ? 0 : c], s = 0.0f;
            if (x->grad) {
                float *gx = x->grad + off;
                for (i = 0; i < inner; i++) gx[i] += xv[i] > 0.0f ? g[i] : ac * g[i];
            }
            if (a->grad) {
                for (i = 0; i < inner; i++) s += xv[i] > 0.0f ? 0.0f : g[i] * xv[i];
                a->grad[a->size == 1 ? 0 : c] += s;
            }
        }
}

/* The per-channel ops: y = x + p_c (bias) or y = x > 0 ? x : p_c x (PReLU,
   p of C values or one shared). */
static ppd_status ppd__ad_chan_op(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *p, ppd_tensor **yo, int prelu) {
    const char *op = prelu ? "prelu" : "bias";
    ppd_tensor *y;
    size_t C, inner, n, c, i;
    int need;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    if (!p) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: %s: input `%s` is NULL", op, prelu ? "a" : "b");
    if (x->ndim < 2 || (p->size != (size_t)x->shape[1] && !(prelu && p->size == 1)))
        return ppd__ad_shape_fail(t, op, prelu ? "need x(N,C,...) and a(C) or a(1)" : "need x(N,C,...) and b(C)", x, p);
    if (!(y = ppd__ad_chan_out(t, op, x, p, &need, &C, &inner))) return t->err.status;
    for (n = 0; n < (size_t)x->shape[0]; n++)
        for (c = 0; c < C; c++) {
            size_t off = (n * C + c) * inner;
            float pc = p->data[p->size == 1 ? 0 : c];
            if (!prelu)
                for (i = 0; i < inner; i++) y->data[off + i] = x->data[off + i] + pc;
            else
                for (i = 0; i < inner; i++) {
                    float v = x->data[off + i];
                    y->data[off + i] = v > 0.0f ? v : pc * v;
                }
        }
    if (need) ppd__ad_push(t, op, prelu ? ppd__ad_prelu_bw : ppd__ad_bias_bw, y, x, p, NULL);
    return ppd__ad_done(t, y, op, yo);
}
PPD_API ppd_status ppd_ad_bias(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *b, ppd_tensor **yo) {
    return ppd__ad_chan_op(t, x, b, yo, 0);
}
PPD_API ppd_status ppd_ad_prelu(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *a, ppd_tensor **yo) {
    return ppd__ad_chan_op(t, x, a, yo, 1);
}

/* ---- elementwise unary ------------------------------------------------- */
enum { PPD__AD_SCALE, PPD__AD_TANH, PPD__AD_RELU, PPD__AD_ELU, PPD__AD_SIGMOID, PPD__AD_SOFTPLUS,
       PPD__AD_EXP, PPD__AD_LOG };

static float ppd__ad_sigmoidf(float v) {
    /* Branches keep exp's argument <= 0: no overflow for any input. */
    if (v >= 0.0f) return 1.0f / (1.0f + expf(-v));
    else { float e = expf(v); return e / (1.0f + e); }
}

static void ppd__ad_unary_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *y = nd->out;
    const float *xv = x->data, *yv = y->data, *g = y->grad;
    float *gx = x->grad, s = nd->farg[0];
    size_t i, n = x->size;
    (void)t;
    switch (nd->iarg[0]) {
    case PPD__AD_SCALE: for (i = 0; i < n; i++) gx[i] += s * g[i]; break;
    case PPD__AD_TANH: for (i = 0; i < n; i++) gx[i] += g[i] * (1.0f - yv[i] * yv[i]); break;
    case PPD__AD_RELU: for (i = 0; i < n; i++) gx[i] += xv[i] > 0.0f ? g[i] : 0.0f; break;
    case PPD__AD_ELU: for (i = 0; i < n; i++) gx[i] += xv[i] > 0.0f ? g[i] : g[i] * (yv[i] + s); break;
    case PPD__AD_SIGMOID: for (i = 0; i < n; i++) gx[i] += g[i] * yv[i] * (1.0f - yv[i]); break;
    case PPD__AD_SOFTPLUS: for (i = 0; i < n; i++) gx[i] += g[i] * ppd__ad_sigmoidf(xv[i]); break;
    case PPD__AD_EXP: for (i = 0; i < n; i++) gx[i] += g[i] * yv[i]; break;
    default: /* LOG */ for (i = 0; i < n; i++) gx[i] += g[i] / xv[i]; break;
    }
}

static ppd_status ppd__ad_unary(ppd_ad_tape *t, ppd_tensor *x, int kind, float s, float c, const char *op,
                                ppd_tensor **yo) {
    ppd_tensor *y;
    ppd_ad_node *nd;
    const float *xv;
    float *yv;
    size_t i, n;
    int need;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    n = x->size; xv = x->data;
    if (kind == PPD__AD_LOG)
        for (i = 0; i < n; i++)
            if (!(xv[i] > 0.0f) || !isfinite(xv[i]))
                return ppd__ad_fail(t, PPD_ERR_NOT_FINITE, "ad: log: input[%lu] = %g is not positive and finite",
                                    (unsigned long)i, (double)xv[i]);
    need = PPD__AD_GRAD(t, x);
    y = ppd__ad_tensor(t, x->ndim, x->shape, need, op);
    if (!y) return t->err.status;
    yv = y->data;
    switch (kind) {
    case PPD__AD_SCALE: for (i = 0; i < n; i++) yv[i] = s * xv[i] + c; break;
    case PPD__AD_TANH: for (i = 0; i < n; i++) yv[i] = tanhf(xv[i]); break;
    case PPD__AD_RELU: for (i = 0; i < n; i++) yv[i] = xv[i] > 0.0f ? xv[i] : 0.0f; break;
    case PPD__AD_ELU: for (i = 0; i < n; i++) yv[i] = xv[i] > 0.0f ? xv[i] : s * expm1f(xv[i]); break;
    case PPD__AD_SIGMOID: for (i = 0; i < n; i++) yv[i] = ppd__ad_sigmoidf(xv[i]); break;
    case PPD__AD_SOFTPLUS:
        /* log(1+e^x) = max(x,0) + log1p(e^-|x|): exact for large |x|, no overflow. */
        for (i = 0; i < n; i++) yv[i] = (xv[i] > 0.0f ? xv[i] : 0.0f) + log1pf(expf(-fabsf(xv[i])));
        break;
    case PPD__AD_EXP: for (i = 0; i < n; i++) yv[i] = expf(xv[i]); break;
    default: for (i = 0; i < n; i++) yv[i] = logf(xv[i]); break;
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_unary_bw, y, x, NULL, NULL)) != NULL) {
        nd->iarg[0] = kind;
        nd->farg[0] = s;
    }
    return ppd__ad_done(t, y, op, yo);
}

PPD_API ppd_status ppd_ad_scale(ppd_ad_tape *t, ppd_tensor *x, float s, float c, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_SCALE, s, c, "scale", y);
}
PPD_API ppd_status ppd_ad_tanh(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_TANH, 0.0f, 0.0f, "tanh", y);
}
PPD_API ppd_status ppd_ad_relu(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_RELU, 0.0f, 0.0f, "relu", y);
}
PPD_API ppd_status ppd_ad_elu(ppd_ad_tape *t, ppd_tensor *x, float alpha, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_ELU, alpha, 0.0f, "elu", y);
}
PPD_API ppd_status ppd_ad_sigmoid(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_SIGMOID, 0.0f, 0.0f, "sigmoid", y);
}
PPD_API ppd_status ppd_ad_softplus(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_SOFTPLUS, 0.0f, 0.0f, "softplus", y);
}
PPD_API ppd_status ppd_ad_exp(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_EXP, 0.0f, 0.0f, "exp", y);
}
PPD_API ppd_status ppd_ad_log(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    return ppd__ad_unary(t, x, PPD__AD_LOG, 0.0f, 0.0f, "log", y);
}

/* ---- axis helpers ------------------------------------------------------ */
/* Split x's shape around `axis`: outer * n * inner = size. */
static int ppd__ad_axis(const ppd_tensor *x, int axis, size_t *outer, size_t *n, size_t *inner) {
    int k;
    if (axis < 0) axis += x->ndim;
    if (axis < 0 || axis >= x->ndim) return -1;
    *outer = 1; *inner = 1;
    for (k = 0; k < axis; k++) *outer *= (size_t)x->shape[k];
    for (k = axis + 1; k < x->ndim; k++) *inner *= (size_t)x->shape[k];
    *n = (size_t)x->shape[axis];
    return axis;
}

/* ---- sum / mean ------------------------------------------------------- */
static void ppd__ad_sum_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *y = nd->out;
    size_t outer = (size_t)nd->iarg[1], n = (size_t)nd->iarg[2], inner = (size_t)nd->iarg[3], o, k, i;
    float s = nd->farg[0];
    (void)t;
    for (o = 0; o < outer; o++)
        for (k = 0; k < n; k++) {
            float *gx = x->grad + (o * n + k) * inner;
            const float *g = y->grad + o * inner;
            for (i = 0; i < inner; i++) gx[i] += s * g[i];
        }
}

static ppd_status ppd__ad_sum(ppd_ad_tape *t, ppd_tensor *x, int axis, float s, const char *op, ppd_tensor **yo) {
    ppd_tensor *y;
    ppd_ad_node *nd;
    size_t outer, n, inner, o, k, i;
    int shape[PPD_AD_MAX_DIM], nd_out = 0, need, a;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    if (axis == PPD_AD_ALL) {
        outer = 1; n = x->size; inner = 1;
        shape[0] = 1; nd_out = 1;
    } else {
        a = ppd__ad_axis(x, axis, &outer, &n, &inner);
        if (a < 0) return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: %s: axis %d out of range for ndim %d", op, axis, x->ndim);
        for (k = 0; k < (size_t)x->ndim; k++) if ((int)k != a) shape[nd_out++] = x->shape[k];
        if (nd_out == 0) shape[nd_out++] = 1;
    }
    if (outer * n * inner > (size_t)INT_MAX)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: %s: tensor too large", op);
    need = PPD__AD_GRAD(t, x);
    y = ppd__ad_tensor(t, nd_out, shape, need, op);
    if (!y) return t->err.status;
    for (o = 0; o < outer; o++) {
        float *r = y->data + o * inner;
        if (inner == 1) {
            /* contiguous reduction in double: sums over L or over everything stay accurate */
            const float *xv = x->data + o * n;
            double acc = 0.0;
            for (k = 0; k < n; k++) acc += (double)xv[k];
            r[0] = (float)(acc * (double)s);
        } else {
            for (i = 0; i < inner; i++) r[i] = 0.0f;
            for (k = 0; k < n; k++) {
                const float *xv = x->data + (o * n + k) * inner;
                for (i = 0; i < inner; i++) r[i] += xv[i];
            }
            if (s != 1.0f) for (i = 0; i < inner; i++) r[i] *= s;
        }
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_sum_bw, y, x, NULL, NULL)) != NULL) {
        nd->iarg[1] = (int)outer; nd->iarg[2] = (int)n; nd->iarg[3] = (int)inner;
        nd->farg[0] = s;
    }
    return ppd__ad_done(t, y, op, yo);
}

PPD_API ppd_status ppd_ad_sum(ppd_ad_tape *t, ppd_tensor *x, int axis, ppd_tensor **y) {
    return ppd__ad_sum(t, x, axis, 1.0f, "sum", y);
}
PPD_API ppd_status ppd_ad_mean(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor **y) {
    float s = (x && x->size) ? (float)(1.0 / (double)x->size) : 1.0f;
    return ppd__ad_sum(t, x, PPD_AD_ALL, s, "mean", y);
}

/* ---- reshape / concat / slice ----------------------------------------- */
PPD_API ppd_status ppd_ad_reshape(ppd_ad_tape *t, ppd_tensor *x, int ndim, const int *shape, ppd_tensor **yo) {
    const char *op = "reshape";
    ppd_tensor *y;
    size_t n;
    int i;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    n = ppd__ad_shape_size(t, ndim, shape, op);
    if (!n) return t->err.status;
    if (n != x->size)
        return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: reshape: %lu elements into a shape of %lu",
                            (unsigned long)x->size, (unsigned long)n);
    y = (ppd_tensor *)ppd__ad_bump(t, sizeof(ppd_tensor), op);
    if (!y) return t->err.status;
    *y = *x;
    y->ndim = ndim;
    for (i = 0; i < PPD_AD_MAX_DIM; i++) y->shape[i] = i < ndim ? shape[i] : 1;
    *yo = y;
    return PPD_OK;
}

static void ppd__ad_concat_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *a = nd->in[0], *b = nd->in[1], *c = nd->out;
    size_t outer = (size_t)nd->iarg[0], ia = (size_t)nd->iarg[1], ib = (size_t)nd->iarg[2], o, i;
    (void)t;
    for (o = 0; o < outer; o++) {
        const float *g = c->grad + o * (ia + ib);
        if (a->grad) { float *d = a->grad + o * ia; for (i = 0; i < ia; i++) d[i] += g[i]; }
        if (b->grad) { float *d = b->grad + o * ib; for (i = 0; i < ib; i++) d[i] += g[ia + i]; }
    }
}

PPD_API ppd_status ppd_ad_concat(ppd_ad_tape *t, ppd_tensor *a, ppd_tensor *b, int axis, ppd_tensor **co) {
    const char *op = "concat";
    ppd_tensor *c;
    ppd_ad_node *nd;
    size_t outer, na, nb, inner, o, ia, ib;
    int shape[PPD_AD_MAX_DIM], k, ax, need;
    PPD__AD_ENTER(t, co);
    PPD__AD_NEED(t, a); PPD__AD_NEED(t, b);
    ax = ppd__ad_axis(a, axis, &outer, &na, &inner);
    if (ax < 0 || a->ndim != b->ndim) return ppd__ad_shape_fail(t, op, "bad axis or ndim differs", a, b);
    for (k = 0; k < a->ndim; k++)
        if (k != ax && a->shape[k] != b->shape[k])
            return ppd__ad_shape_fail(t, op, "shapes must agree off the concat axis", a, b);
    nb = (size_t)b->shape[ax];
    if (a->size + b->size > (size_t)INT_MAX) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: concat: tensors too large");
    for (k = 0; k < a->ndim; k++) shape[k] = a->shape[k];
    shape[ax] = (int)(na + nb);
    need = PPD__AD_GRAD(t, a) || PPD__AD_GRAD(t, b);
    c = ppd__ad_tensor(t, a->ndim, shape, need, op);
    if (!c) return t->err.status;
    ia = na * inner; ib = nb * inner;
    for (o = 0; o < outer; o++) {
        memcpy(c->data + o * (ia + ib), a->data + o * ia, ia * sizeof(float));
        memcpy(c->data + o * (ia + ib) + ia, b->data + o * ib, ib * sizeof(float));
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_concat_bw, c, a, b, NULL)) != NULL) {
        nd->iarg[0] = (int)outer; nd->iarg[1] = (int)ia; nd->iarg[2] = (int)ib;
    }
    return ppd__ad_done(t, c, op, co);
}

static void ppd__ad_slice_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *y = nd->out;
    size_t outer = (size_t)nd->iarg[0], n = (size_t)nd->iarg[1], inner = (size_t)nd->iarg[2];
    size_t start = (size_t)nd->iarg[3], len = (size_t)nd->iarg[4], o, i;
    (void)t;
    for (o = 0; o < outer; o++) {
        float *d = x->grad + (o * n + start) * inner;
        const float *g = y->grad + o * len * inner;
        for (i = 0; i < len * inner; i++) d[i] += g[i];
    }
}

PPD_API ppd_status ppd_ad_slice(ppd_ad_tape *t, ppd_tensor *x, int axis, int start, int len, ppd_tensor **yo) {
    const char *op = "slice";
    ppd_tensor *y;
    ppd_ad_node *nd;
    size_t outer, n, inner, o;
    int shape[PPD_AD_MAX_DIM], k, ax, need;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    ax = ppd__ad_axis(x, axis, &outer, &n, &inner);
    if (ax < 0) return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: slice: axis %d out of range for ndim %d", axis, x->ndim);
    if (start < 0 || len < 1 || (size_t)start + (size_t)len > n)
        return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: slice: [%d, %d) outside axis %d of length %lu", start,
                            start + len, axis, (unsigned long)n);
    if (x->size > (size_t)INT_MAX) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: slice: tensor too large");
    for (k = 0; k < x->ndim; k++) shape[k] = x->shape[k];
    shape[ax] = len;
    need = PPD__AD_GRAD(t, x);
    y = ppd__ad_tensor(t, x->ndim, shape, need, op);
    if (!y) return t->err.status;
    for (o = 0; o < outer; o++)
        memcpy(y->data + o * (size_t)len * inner, x->data + (o * n + (size_t)start) * inner,
               (size_t)len * inner * sizeof(float));
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_slice_bw, y, x, NULL, NULL)) != NULL) {
        nd->iarg[0] = (int)outer; nd->iarg[1] = (int)n; nd->iarg[2] = (int)inner;
        nd->iarg[3] = start; nd->iarg[4] = len;
    }
    return ppd__ad_done(t, y, op, yo);
}

/* ---- conv1d (im2col + GEMM), maxpool1d, instnorm1d, softmax ------------ */
typedef struct ppd__ad_conv_aux { float *col, *dcol; } ppd__ad_conv_aux;

/* col(C*K, Lo)[c*K + k][l] = x(C, L)[c][l*stride + k - pad] (0 outside). */
static void ppd__ad_im2col(const float *PPD_RESTRICT x, int C, int L, int K, int stride, int pad, int Lo,
                           float *PPD_RESTRICT col) {
    int c, k, l;
    for (c = 0; c < C; c++)
        for (k = 0; k < K; k++) {
            float *row = col + ((size_t)c * K + k) * Lo;
            const float *xc = x + (size_t)c * L;
            int off = k - pad;
            /* valid l: 0 <= l*stride + off < L */
            int lo = off >= 0 ? 0 : (-off + stride - 1) / stride;
            int hi = (L - 1 - off) < 0 ? 0 : (L - 1 - off) / stride + 1;
            if (hi > Lo) hi = Lo;
            if (lo > hi) lo = hi;
            for (l = 0; l < lo; l++) row[l] = 0.0f;
            if (stride == 1) memcpy(row + lo, xc + lo + off, (size_t)(hi - lo) * sizeof(float));
            else for (l = lo; l < hi; l++) row[l] = xc[l * stride + off];
            for (l = hi; l < Lo; l++) row[l] = 0.0f;
        }
}

static void ppd__ad_col2im_add(const float *PPD_RESTRICT col, int C, int L, int K, int stride, int pad, int Lo,
                               float *PPD_RESTRICT dx) {
    int c, k, l;
    for (c = 0; c < C; c++)
        for (k = 0; k < K; k++) {
            const float *row = col + ((size_t)c * K + k) * Lo;
            float *xc = dx + (size_t)c * L;
            int off = k - pad;
            int lo = off >= 0 ? 0 : (-off + stride - 1) / stride;
            int hi = (L - 1 - off) < 0 ? 0 : (L - 1 - off) / stride + 1;
            if (hi > Lo) hi = Lo;
            for (l = lo; l < hi; l++) xc[l * stride + off] += row[l];
        }
}

static void ppd__ad_conv_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *w = nd->in[1], *b = nd->in[2], *y = nd->out;
    ppd__ad_conv_aux *aux = (ppd__ad_conv_aux *)nd->aux;
    int N = x->shape[0], C = x->shape[1], L = x->shape[2], OC = w->shape[0], K = w->shape[2];
    int stride = nd->iarg[0], pad = nd->iarg[1], Lo = y->shape[2], CK = C * K, n, o, l;
    int direct = K == 1 && stride == 1 && pad == 0;
    for (n = 0; n < N && t->err.status == PPD_OK; n++) {
        const float *xn = x->data + (size_t)n * C * L;
        const float *gy = y->grad + (size_t)n * OC * Lo;
        if (w->grad) {
            const float *col = xn;
            if (!direct) { ppd__ad_im2col(xn, C, L, K, stride, pad, Lo, aux->col); col = aux->col; }
            ppd__ad_gemm(t, 0, 1, OC, CK, Lo, gy, Lo, col, Lo, 1.0f, w->grad, CK);
        }
        if (b && b->grad)
            for (o = 0; o < OC; o++) {
                float s = 0.0f;
                for (l = 0; l < Lo; l++) s += gy[(size_t)o * Lo + l];
                b->grad[o] += s;
            }
        if (x->grad) {
            float *gx = x->grad + (size_t)n * C * L;
            if (direct) ppd__ad_gemm(t, 1, 0, CK, Lo, OC, w->data, CK, gy, Lo, 1.0f, gx, Lo);
            else {
                ppd__ad_gemm(t, 1, 0, CK, Lo, OC, w->data, CK, gy, Lo, 0.0f, aux->dcol, Lo);
                ppd__ad_col2im_add(aux->dcol, C, L, K, stride, pad, Lo, gx);
            }
        }
    }
}

PPD_API ppd_status ppd_ad_conv1d(ppd_ad_tape *t, ppd_tensor *x, ppd_tensor *w, ppd_tensor *b,
                                 int stride, int pad, ppd_tensor **yo) {
    const char *op = "conv1d";
    ppd_tensor *y;
    ppd_ad_node *nd;
    ppd__ad_conv_aux *aux;
    int N, C, L, OC, K, Lo, CK, n, o, l, need, direct, shape[3];
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x); PPD__AD_NEED(t, w);
    if (stride < 1 || pad < 0)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: conv1d: stride=%d (>= 1), pad=%d (>= 0)", stride, pad);
    if (x->ndim != 3 || w->ndim != 3 || x->shape[1] != w->shape[1])
        return ppd__ad_shape_fail(t, op, "need x(N,C,L) and w(OC,C,K)", x, w);
    N = x->shape[0]; C = x->shape[1]; L = x->shape[2]; OC = w->shape[0]; K = w->shape[2];
    if (b && b->size != (size_t)OC) return ppd__ad_shape_fail(t, op, "b must have OC elements", b, w);
    if (L + 2 * pad < K)
        return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: conv1d: L=%d + 2*pad=%d shorter than kernel K=%d", L, pad, K);
    Lo = (L + 2 * pad - K) / stride + 1;
    CK = C * K;
    direct = K == 1 && stride == 1 && pad == 0;
    need = PPD__AD_GRAD(t, x) || PPD__AD_GRAD(t, w) || PPD__AD_GRAD(t, b);
    shape[0] = N; shape[1] = OC; shape[2] = Lo;
    y = ppd__ad_tensor(t, 3, shape, need, op);
    if (!y) return t->err.status;
    aux = (ppd__ad_conv_aux *)ppd__ad_bump(t, sizeof *aux, op);
    if (!aux) return t->err.status;
    aux->col = aux->dcol = NULL;
    if (!direct) {
        aux->col = ppd__ad_floats(t, (size_t)CK * Lo, 0, op);
        if (need && PPD__AD_GRAD(t, x)) aux->dcol = ppd__ad_floats(t, (size_t)CK * Lo, 0, op);
        if (t->err.status) return t->err.status;
    }
    for (n = 0; n < N && t->err.status == PPD_OK; n++) {
        const float *xn = x->data + (size_t)n * C * L, *col = xn;
        float *yn = y->data + (size_t)n * OC * Lo;
        if (!direct) { ppd__ad_im2col(xn, C, L, K, stride, pad, Lo, aux->col); col = aux->col; }
        ppd__ad_gemm(t, 0, 0, OC, Lo, CK, w->data, CK, col, Lo, 0.0f, yn, Lo);
        if (b)
            for (o = 0; o < OC; o++) {
                float bo = b->data[o];
                for (l = 0; l < Lo; l++) yn[(size_t)o * Lo + l] += bo;
            }
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_conv_bw, y, x, w, b)) != NULL) {
        nd->aux = aux;
        nd->iarg[0] = stride; nd->iarg[1] = pad;
    }
    return ppd__ad_done(t, y, op, yo);
}

static void ppd__ad_maxpool_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *y = nd->out;
    const int *idx = (const int *)nd->aux;
    size_t i;
    (void)t;
    for (i = 0; i < y->size; i++) x->grad[idx[i]] += y->grad[i];
}

PPD_API ppd_status ppd_ad_maxpool1d(ppd_ad_tape *t, ppd_tensor *x, int k, int stride, ppd_tensor **yo) {
    const char *op = "maxpool1d";
    ppd_tensor *y;
    ppd_ad_node *nd;
    int *idx = NULL, L, Lo, shape[3], need, l, j;
    size_t rows, r;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    if (x->ndim != 3) return ppd__ad_shape_fail(t, op, "need x(N,C,L)", x, NULL);
    if (k < 1 || stride < 1 || x->shape[2] < k)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: maxpool1d: k=%d, stride=%d for L=%d (need 1 <= k <= L)",
                            k, stride, x->shape[2]);
    if (x->size > (size_t)INT_MAX) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: maxpool1d: input too large");
    L = x->shape[2];
    Lo = (L - k) / stride + 1;
    shape[0] = x->shape[0]; shape[1] = x->shape[1]; shape[2] = Lo;
    need = PPD__AD_GRAD(t, x);
    y = ppd__ad_tensor(t, 3, shape, need, op);
    if (!y) return t->err.status;
    if (need) {
        idx = (int *)ppd__ad_bump(t, y->size * sizeof(int), op);
        if (!idx) return t->err.status;
    }
    rows = (size_t)shape[0] * shape[1];
    for (r = 0; r < rows; r++) {
        const float *xr = x->data + r * L;
        float *yr = y->data + r * Lo;
        for (l = 0; l < Lo; l++) {
            const float *win = xr + (size_t)l * stride;
            float m = win[0];
            int am = 0;
            for (j = 1; j < k; j++) if (win[j] > m) { m = win[j]; am = j; }
            yr[l] = m;
            if (idx) idx[r * Lo + l] = (int)(r * L) + l * stride + am;
        }
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_maxpool_bw, y, x, NULL, NULL)) != NULL) nd->aux = idx;
    return ppd__ad_done(t, y, op, yo);
}

static void ppd__ad_instnorm_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *y = nd->out;
    const float *rstd = (const float *)nd->aux;
    size_t L = (size_t)x->shape[2], rows = x->size / L, r, l;
    (void)t;
    for (r = 0; r < rows; r++) {
        const float *g = y->grad + r * L, *yr = y->data + r * L;
        float *gx = x->grad + r * L;
        double sg = 0.0, sgy = 0.0;
        float mg, mgy, rs = rstd[r];
        for (l = 0; l < L; l++) { sg += (double)g[l]; sgy += (double)g[l] * (double)yr[l]; }
        mg = (float)(sg / (double)L); mgy = (float)(sgy / (double)L);
        for (l = 0; l < L; l++) gx[l] += rs * (g[l] - mg - yr[l] * mgy);
    }
}

PPD_API ppd_status ppd_ad_instnorm1d(ppd_ad_tape *t, ppd_tensor *x, float eps, ppd_tensor **yo) {
    const char *op = "instnorm1d";
    ppd_tensor *y;
    ppd_ad_node *nd;
    float *rstd = NULL;
    size_t L, rows, r, l;
    int need;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    if (x->ndim != 3) return ppd__ad_shape_fail(t, op, "need x(N,C,L)", x, NULL);
    if (!(eps >= 0.0f)) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: instnorm1d: eps=%g must be >= 0", (double)eps);
    need = PPD__AD_GRAD(t, x);
    y = ppd__ad_tensor(t, 3, x->shape, need, op);
    if (!y) return t->err.status;
    L = (size_t)x->shape[2]; rows = x->size / L;
    if (need) { rstd = ppd__ad_floats(t, rows, 0, op); if (!rstd) return t->err.status; }
    for (r = 0; r < rows; r++) {
        const float *xr = x->data + r * L;
        float *yr = y->data + r * L;
        double mu = 0.0, var = 0.0;
        float m, rs;
        for (l = 0; l < L; l++) mu += (double)xr[l];
        mu /= (double)L;
        for (l = 0; l < L; l++) { double d = (double)xr[l] - mu; var += d * d; }
        var /= (double)L;                     /* biased, as torch's InstanceNorm */
        m = (float)mu;
        rs = (float)(1.0 / sqrt(var + (double)eps));
        for (l = 0; l < L; l++) yr[l] = (xr[l] - m) * rs;
        if (rstd) rstd[r] = rs;
    }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_instnorm_bw, y, x, NULL, NULL)) != NULL) nd->aux = rstd;
    return ppd__ad_done(t, y, op, yo);
}

static void ppd__ad_softmax_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *x = nd->in[0], *y = nd->out;
    size_t outer = (size_t)nd->iarg[1], n = (size_t)nd->iarg[2], inner = (size_t)nd->iarg[3], o, k, i;
    (void)t;
    for (o = 0; o < outer; o++)
        for (i = 0; i < inner; i++) {
            const float *yv = y->data + o * n * inner + i, *g = y->grad + o * n * inner + i;
            float *gx = x->grad + o * n * inner + i;
            float dot = 0.0f;
            for (k = 0; k < n; k++) dot += g[k * inner] * yv[k * inner];
            for (k = 0; k < n; k++) gx[k * inner] += yv[k * inner] * (g[k * inner] - dot);
        }
}

PPD_API ppd_status ppd_ad_softmax(ppd_ad_tape *t, ppd_tensor *x, int axis, ppd_tensor **yo) {
    const char *op = "softmax";
    ppd_tensor *y;
    ppd_ad_node *nd;
    size_t outer, n, inner, o, k, i;
    int need;
    PPD__AD_ENTER(t, yo);
    PPD__AD_NEED(t, x);
    if (ppd__ad_axis(x, axis, &outer, &n, &inner) < 0)
        return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: softmax: axis %d out of range for ndim %d", axis, x->ndim);
    if (x->size > (size_t)INT_MAX) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: softmax: input too large");
    need = PPD__AD_GRAD(t, x);
    y = ppd__ad_tensor(t, x->ndim, x->shape, need, op);
    if (!y) return t->err.status;
    for (o = 0; o < outer; o++)
        for (i = 0; i < inner; i++) {
            const float *xv = x->data + o * n * inner + i;
            float *yv = y->data + o * n * inner + i;
            float m = xv[0], s = 0.0f, inv;
            for (k = 1; k < n; k++) if (xv[k * inner] > m) m = xv[k * inner];
            for (k = 0; k < n; k++) { float e = expf(xv[k * inner] - m); yv[k * inner] = e; s += e; }
            inv = 1.0f / s;
            for (k = 0; k < n; k++) yv[k * inner] *= inv;
        }
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_softmax_bw, y, x, NULL, NULL)) != NULL) {
        nd->iarg[1] = (int)outer; nd->iarg[2] = (int)n; nd->iarg[3] = (int)inner;
    }
    return ppd__ad_done(t, y, op, yo);
}

/* ---- losses / densities ----------------------------------------------- */
static void ppd__ad_mse_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *p = nd->in[0], *l = nd->out;
    const float *tg = (const float *)nd->aux;
    float s = 2.0f * l->grad[0] / (float)p->size;
    size_t i;
    (void)t;
    for (i = 0; i < p->size; i++) p->grad[i] += s * (p->data[i] - tg[i]);
}

PPD_API ppd_status ppd_ad_mse(ppd_ad_tape *t, ppd_tensor *pred, const float *target, ppd_tensor **lo) {
    const char *op = "mse";
    ppd_tensor *l;
    ppd_ad_node *nd;
    double acc = 0.0;
    size_t i;
    int one = 1, need;
    PPD__AD_ENTER(t, lo);
    PPD__AD_NEED(t, pred); PPD__AD_NEED(t, target);
    need = PPD__AD_GRAD(t, pred);
    l = ppd__ad_tensor(t, 1, &one, need, op);
    if (!l) return t->err.status;
    for (i = 0; i < pred->size; i++) { double d = (double)pred->data[i] - (double)target[i]; acc += d * d; }
    l->data[0] = (float)(acc / (double)pred->size);
    if (need && (nd = ppd__ad_push(t, op, ppd__ad_mse_bw, l, pred, NULL, NULL)) != NULL)
        nd->aux = (void *)(uintptr_t)target; /* borrowed, read-only */
    return ppd__ad_done(t, l, op, lo);
}

static void ppd__ad_gauss_bw(ppd_ad_tape *t, ppd_ad_node *nd) {
    ppd_tensor *z = nd->in[0], *lp = nd->out;
    size_t D = (size_t)z->shape[z->ndim - 1], rows = z->size / D, r, d;
    (void)t;
    for (r = 0; r < rows; r++) {
        float g = lp->grad[r];
        for (d = 0; d < D; d++) z->grad[r * D + d] -= g * z->data[r * D + d];
    }
}

PPD_API ppd_status ppd_ad_gauss_logpdf(ppd_ad_tape *t, ppd_tensor *z, ppd_tensor **lo) {
    const char *op = "gauss_logpdf";
    ppd_tensor *lp;
    size_t D, rows, r, d;
    int shape[PPD_AD_MAX_DIM], k, nd_out, need;
    double c;
    PPD__AD_ENTER(t, lo);
    PPD__AD_NEED(t, z);
    D = (size_t)z->shape[z->ndim - 1]; rows = z->size / D;
    if (z->ndim == 1) { shape[0] = 1; nd_out = 1; }
    else { for (k = 0; k < z->ndim - 1; k++) shape[k] = z->shape[k]; nd_out = z->ndim - 1; }
    need = PPD__AD_GRAD(t, z);
    lp = ppd__ad_tensor(t, nd_out, shape, need, op);
    if (!lp) return t->err.status;
    c = -0.5 * (double)D * log(2.0 * PPD__PI);
    for (r = 0; r < rows; r++) {
        double s = 0.0;
        for (d = 0; d < D; d++) { double v = z->data[r * D + d]; s += v * v; }
        lp->data[r] = (float)(c - 0.5 * s);
    }
    if (need) ppd__ad_push(t, op, ppd__ad_gauss_bw, lp, z, NULL, NULL);
    return ppd__ad_done(t, lp, op, lo);
}

/* ---- backward driver ---------------------------------------------------- */
static ppd_status ppd__ad_run_backward(ppd_ad_tape *t, const ppd_tensor *y) {
    int i, last = t->n_nodes - 1;
    /* Nodes recorded after y cannot feed it: start at y's own node. */
    for (i = t->n_nodes - 1; i >= 0; i--)
        if (t->nodes[i].out->grad == y->grad) { last = i; break; }
    for (i = last; i >= 0 && t->err.status == PPD_OK; i--) {
        ppd_ad_node *nd = &t->nodes[i];
        nd->backward(t, nd);
    }
    return t->err.status;
}

PPD_API ppd_status ppd_ad_backward(ppd_ad_tape *t, ppd_tensor *loss) {
    if (!t) return PPD_ERR_INVALID_ARG;
    if (t->err.status) return t->err.status;
    if (!loss) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: backward: loss is NULL");
    if (loss->size != 1)
        return ppd__ad_fail(t, PPD_ERR_SHAPE, "ad: backward: loss has %lu elements, expected 1",
                            (unsigned long)loss->size);
    if (!loss->grad)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG,
                            "ad: backward: loss has no gradient (no_grad mode, or no parameter reaches it)");
    loss->grad[0] = 1.0f;
    return ppd__ad_run_backward(t, loss);
}

PPD_API ppd_status ppd_ad_backward_seed(ppd_ad_tape *t, ppd_tensor *y, const float *seed) {
    size_t i;
    if (!t) return PPD_ERR_INVALID_ARG;
    if (t->err.status) return t->err.status;
    if (!y || !seed) return ppd__ad_fail(t, PPD_ERR_INVALID_ARG, "ad: backward_seed: y or seed is NULL");
    if (!y->grad)
        return ppd__ad_fail(t, PPD_ERR_INVALID_ARG,
                            "ad: backward_seed: y has no gradient (no_grad mode, or no parameter reaches it)");
    for (i = 0; i < y->size; i++) y->grad[i] += seed[i];
    return ppd__ad_run_backward(t, y);
}

/* ---- optimisers ---------------------------------------------------------- */
PPD_API ppd_status ppd_adam_init(ppd_adam *opt, const ppd_adam_desc *desc, size_t n, float *m, float *v) {
    ppd_adam_desc d;
    if (!opt) return PPD_ERR_INVALID_ARG;
    memset(opt, 0, sizeof *opt);
    if (desc) d = *desc; else memset(&d, 0, sizeof d);
    if (d.lr == 0.0f) d.lr = 1e-3f;
    if (d.beta1 == 0.0f) d.beta1 = 0.9f;
    if (d.beta2 == 0.0f) d.beta2 = 0.999f;
    if (d.eps == 0.0f) d.eps = 1e-8f;
    if (!(d.lr > 0.0f) || !(d.beta1 >= 0.0f && d.beta1 < 1.0f) || !(d.beta2 >= 0.0f && d.beta2 < 1.0f) ||
        !(d.eps > 0.0f) || !(d.weight_decay >= 0.0f))
        return ppd_err_set(&opt->err, PPD_ERR_INVALID_ARG,
                           "adam: lr=%g beta1=%g beta2=%g eps=%g weight_decay=%g (need lr>0, 0<=betas<1, eps>0, wd>=0)",
                           (double)d.lr, (double)d.beta1, (double)d.beta2, (double)d.eps, (double)d.weight_decay);
    if (n > 0 && (!m || !v)) return ppd_err_set(&opt->err, PPD_ERR_INVALID_ARG, "adam: m or v is NULL");
    opt->d = d;
    opt->n = n;
    opt->m = m; opt->v = v;
    if (n) { memset(m, 0, n * sizeof(float)); memset(v, 0, n * sizeof(float)); }
    opt->t = 0;
    return PPD_OK;
}

/* sqrt of v >= 0 by three Newton steps from a bit-level guess (~1 ulp):
   unlike libm's sqrtf (errno on v < 0) it lets the Adam loop vectorise. */
static float ppd__ad_sqrt_pos(float v) {
    uint32_t b;
    float y;
    memcpy(&b, &v, sizeof b);
    b = 0x1fbd1df5u + (b >> 1);
    memcpy(&y, &b, sizeof y);
    y = 0.5f * (y + v / y);
    y = 0.5f * (y + v / y);
    y = 0.5f * (y + v / y);
    return y;
}

/* The Adam update over n parameters (vectorised, PPD__HOT): m, v moments
   with betas b1, b2; step = lr / bias_correction1, ibc2 = 1 /
   sqrt(bias_correction2); l2 adds l2 * p to the gradient (torch's
   weight_decay), decay multiplies p first (AdamW's 1 - lr wd). */
PPD__HOT static void ppd__adam_kernel(size_t n, float *PPD_RESTRICT p, const float *PPD_RESTRICT g,
                                      float *PPD_RESTRICT m, float *PPD_RESTRICT v, float b1, float b2,
                                      float eps, float step, float ibc2, float l2, float decay) {
    size_t i;
    if (l2 == 0.0f && decay == 1.0f) {
        for (i = 0; i < n; i++) {
            float gi = g[i];
            float mi = b1 * m[i] + (1.0f - b1) * gi;
            float vi = b2 * v[i] + (1.0f - b2) * gi * gi;
            m[i] = mi; v[i] = vi;
            p[i] -= step * mi / (ppd__ad_sqrt_pos(vi) * ibc2 + eps);   /* eps on sqrt(v_hat), as torch */
        }
        return;
    }
    for (i = 0; i < n; i++) {
        float pi = p[i], gi = g[i] + l2 * pi;
        float mi = b1 * m[i] + (1.0f - b1) * gi;
        float vi = b2 * v[i] + (1.0f - b2) * gi * gi;
        m[i] = mi; v[i] = vi;
        p[i] = pi * decay - step * mi / (ppd__ad_sqrt_pos(vi) * ibc2 + eps);
    }
}

PPD_API ppd_status ppd_adam_step(ppd_adam *opt, float *param, const float *grad, float lr, float beta1) {
    size_t i, n;
    float wd;
    double bc1, bc2;
    if (!opt || (opt->n && (!param || !grad))) return PPD_ERR_INVALID_ARG;
    n = opt->n;
    if (!(lr >= 0.0f) || !(beta1 >= 0.0f && beta1 < 1.0f))
        return ppd_err_set(&opt->err, PPD_ERR_INVALID_ARG, "adam: step lr=%g beta1=%g (need lr>=0, 0<=beta1<1)",
                           (double)lr, (double)beta1);
    for (i = 0; i < n; i++)
        if (!isfinite(grad[i]))
            return ppd_err_set(&opt->err, PPD_ERR_NOT_FINITE, "adam: grad[%lu] = %g at step %ld; parameters untouched",
                               (unsigned long)i, (double)grad[i], opt->t + 1);
    opt->t++;
    wd = opt->d.weight_decay;
    /* torch: bias corrections with the *current* beta1 and the global step */
    bc1 = 1.0 - pow((double)beta1, (double)opt->t);
    bc2 = 1.0 - pow((double)opt->d.beta2, (double)opt->t);
    ppd__adam_kernel(n, param, grad, opt->m, opt->v, beta1, opt->d.beta2, opt->d.eps, (float)((double)lr / bc1),
                     (float)(1.0 / sqrt(bc2)), opt->d.decoupled ? 0.0f : wd, opt->d.decoupled ? 1.0f - lr * wd : 1.0f);
    return PPD_OK;
}

static double ppd__onecycle_anneal(int linear, double a, double b, double p) {
    if (linear) return (b - a) * p + a;
    return b + (a - b) / 2.0 * (cos(PPD__PI * p) + 1.0);
}

PPD_API ppd_status ppd_onecycle_get(const ppd_onecycle_desc *desc, long step, double *lr, double *momentum) {
    ppd_onecycle_desc d;
    double lr0, lr_min, T, ends[3], lr_a[3], lr_b[3], m_a[3], m_b[3], start = 0.0, p;
    int nph, i;
    if (!desc) return PPD_ERR_INVALID_ARG;
    d = *desc;
    if (d.pct_start == 0.0) d.pct_start = 0.3;
    if (d.div_factor == 0.0) d.div_factor = 25.0;
    if (d.final_div_factor == 0.0) d.final_div_factor = 1e4;
    if (d.base_momentum == 0.0) d.base_momentum = 0.85;
    if (d.max_momentum == 0.0) d.max_momentum = 0.95;
    if (!(d.max_lr > 0.0) || d.total_steps < 1 || !(d.pct_start > 0.0 && d.pct_start <= 1.0) ||
        !(d.div_factor > 0.0) || !(d.final_div_factor > 0.0) || step < 0 || step > d.total_steps)
        return PPD_ERR_INVALID_ARG;
    lr0 = d.max_lr / d.div_factor;
    lr_min = lr0 / d.final_div_factor;
    T = (double)d.total_steps;
    if (d.three_phase) {
        nph = 3;
        ends[0] = d.pct_start * T - 1.0; lr_a[0] = lr0; lr_b[0] = d.max_lr; m_a[0] = d.max_momentum; m_b[0] = d.base_momentum;
        ends[1] = 2.0 * d.pct_start * T - 2.0; lr_a[1] = d.max_lr; lr_b[1] = lr0; m_a[1] = d.base_momentum; m_b[1] = d.max_momentum;
        ends[2] = T - 1.0; lr_a[2] = lr0; lr_b[2] = lr_min; m_a[2] = d.max_momentum; m_b[2] = d.max_momentum;
    } else {
        nph = 2;
        ends[0] = d.pct_start * T - 1.0; lr_a[0] = lr0; lr_b[0] = d.max_lr; m_a[0] = d.max_momentum; m_b[0] = d.base_momentum;
        ends[1] = T - 1.0; lr_a[1] = d.max_lr; lr_b[1] = lr_min; m_a[1] = d.base_momentum; m_b[1] = d.max_momentum;
    }
    for (i = 0; i < nph; i++) {
        if ((double)step <= ends[i] || i == nph - 1) {
            double span = ends[i] - start;
            /* torch divides by zero here for degenerate phases; take the phase end */
            p = span > 0.0 ? ((double)step - start) / span : 1.0;
            if (lr) *lr = ppd__onecycle_anneal(d.linear_anneal, lr_a[i], lr_b[i], p);
            if (momentum)
                *momentum = d.no_cycle_momentum ? d.max_momentum
                                                : ppd__onecycle_anneal(d.linear_anneal, m_a[i], m_b[i], p);
            break;
        }
        start = ends[i];
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_clip_grad_norm(float *grad, size_t n, float max_norm, float *total_norm) {
    double ss = 0.0, total, coef;
    size_t i;
    if ((n && !grad) || !(max_norm > 0.0f)) return PPD_ERR_INVALID_ARG;
    for (i = 0; i < n; i++) ss += (double)grad[i] * (double)grad[i];
    total = sqrt(ss);
    if (total_norm) *total_norm = (float)total;
    if (!isfinite(total)) return PPD_ERR_NOT_FINITE;
    coef = (double)max_norm / (total + 1e-6);
    if (coef < 1.0) {
        float c = (float)coef;
        for (i = 0; i < n; i++) grad[i] *= c;
    }
    return PPD_OK;
}

/* >>ad tests: finite-difference gradient checks for every op, forward values
   against independent double-precision references, composed graphs, and the
   tape's error/arena behaviour.

   Gradient check: y = op(inputs) is a float tensor; the scalar probe is
   L = sum_i w_i y_i with fixed random w (accumulated in double), so every
   output element's gradient is exercised. The analytic gradient comes from
   ppd_ad_backward_seed(y, w); the reference is the central difference
   (L(x+h) - L(x-h)) / 2h, each L a fresh forward pass in no-grad mode.
   Tolerance budget (float forward, double accumulation):
     rounding:   |dL| ~ eps_f * sum|w_i y_i| ~ 6e-8 * (<= 50)  -> / 2h = 1.5e-4
     truncation: h^2/6 * |f'''| with h = 1e-2, |f'''| <= ~10  -> 1.7e-4
   so |analytic - fd| <= 2e-3 + 1e-2 |fd| leaves a >5x margin, while a wrong
   gradient (missing term, wrong sign, factor 2) is off by O(|g|) >= 1e-1.
   The check itself is shown to fail on a gradient off by 3%
   (ad/fd_checker_detects_errors). Kinks (relu, prelu, elu, max-pool) get
   inputs kept >= 3h from the kink so the difference quotient is exact. */
#include "pt.h"
#include "../ppdsbi.h"
#include <stdlib.h>

#define FD_H 1e-2
#define FD_RTOL 1e-2
#define FD_ATOL 2e-3
#define FD_MAX_IN 4

enum {
    OP_LINEAR, OP_LINEAR_NOB, OP_MASKED, OP_MATMUL, OP_ADD, OP_SUB, OP_MUL, OP_SCALE, OP_BIAS,
    OP_TANH, OP_RELU, OP_ELU, OP_SIGMOID, OP_SOFTPLUS, OP_EXP, OP_LOG, OP_SUM, OP_MEAN,
    OP_RESHAPE, OP_MSE, OP_GAUSS, OP_CONCAT, OP_SLICE, OP_CONV, OP_MAXPOOL, OP_INSTNORM,
    OP_PRELU, OP_SOFTMAX, OP_MLP, OP_CHAIN
};

typedef struct fd_in {
    float *x, *g;
    int ndim, shape[4];
    size_t n;
} fd_in;

typedef struct fd_ctx {
    int op;
    int axis, stride, pad, k, start, len;
    float s, c;
    double h;                 /* FD step; 0 -> FD_H */
    const float *mask, *target;
} fd_ctx;

static ppd_status fd_build(ppd_ad_tape *t, ppd_tensor **in, const fd_ctx *c, ppd_tensor **y) {
    ppd_tensor *h = NULL, *h2 = NULL, *h3 = NULL;
    switch (c->op) {
    case OP_LINEAR: return ppd_ad_linear(t, in[0], in[1], in[2], y);
    case OP_LINEAR_NOB: return ppd_ad_linear(t, in[0], in[1], NULL, y);
    case OP_MASKED: return ppd_ad_masked_linear(t, in[0], in[1], c->mask, in[2], y);
    case OP_MATMUL: return ppd_ad_matmul(t, in[0], in[1], y);
    case OP_ADD: return ppd_ad_add(t, in[0], in[1], y);
    case OP_SUB: return ppd_ad_sub(t, in[0], in[1], y);
    case OP_MUL: return ppd_ad_mul(t, in[0], in[1], y);
    case OP_SCALE: return ppd_ad_scale(t, in[0], c->s, c->c, y);
    case OP_BIAS: return ppd_ad_bias(t, in[0], in[1], y);
    case OP_TANH: return ppd_ad_tanh(t, in[0], y);
    case OP_RELU: return ppd_ad_relu(t, in[0], y);
    case OP_ELU: return ppd_ad_elu(t, in[0], c->s, y);
    case OP_SIGMOID: return ppd_ad_sigmoid(t, in[0], y);
    case OP_SOFTPLUS: return ppd_ad_softplus(t, in[0], y);
    case OP_EXP: return ppd_ad_exp(t, in[0], y);
    case OP_LOG: return ppd_ad_log(t, in[0], y);
    case OP_SUM: return ppd_ad_sum(t, in[0], c->axis, y);
    case OP_MEAN: return ppd_ad_mean(t, in[0], y);
    case OP_RESHAPE: {
        /* reshape shares storage: check gradient flows through a following op */
        int shp[2];
        shp[0] = (int)(in[0]->size / (size_t)c->k); shp[1] = c->k;
        ppd_ad_reshape(t, in[0], 2, shp, &h);
        return ppd_ad_mul(t, h, h, y);
    }
    case OP_MSE: return ppd_ad_mse(t, in[0], c->target, y);
    case OP_GAUSS: return ppd_ad_gauss_logpdf(t, in[0], y);
    case OP_CONCAT: return ppd_ad_concat(t, in[0], in[1], c->axis, y);
    case OP_SLICE: return ppd_ad_slice(t, in[0], c->axis, c->start, c->len, y);
    case OP_CONV: return ppd_ad_conv1d(t, in[0], in[1], in[2], c->stride, c->pad, y);
    case OP_MAXPOOL: return ppd_ad_maxpool1d(t, in[0], c->k, c->stride, y);
    case OP_INSTNORM: return ppd_ad_instnorm1d(t, in[0], c->s, y);
    case OP_PRELU: return ppd_ad_prelu(t, in[0], in[1], y);
    case OP_SOFTMAX: return ppd_ad_softmax(t, in[0], c->axis, y);
    case OP_MLP:
        /* x(N,K) -> tanh(linear) -> linear -> mse against target */
        ppd_ad_linear(t, in[0], in[1], in[2], &h);
        ppd_ad_tanh(t, h, &h2);
        ppd_ad_linear(t, h2, in[3], NULL, &h3);
        return ppd_ad_mse(t, h3, c->target, y);
    case OP_CHAIN: {
        /* Spender-style block: conv -> pool -> instnorm -> prelu -> split
           channels (h, a) -> softmax(a) over length -> sum_L h * softmax */
        ppd_tensor *cv, *pl, *nm, *pr, *hh, *aa, *sm, *pm;
        int C;
        ppd_ad_conv1d(t, in[0], in[1], in[2], 1, c->pad, &cv);
        ppd_ad_maxpool1d(t, cv, 2, 2, &pl);
        ppd_ad_instnorm1d(t, pl, 1e-5f, &nm);
        ppd_ad_prelu(t, nm, in[3], &pr);
        C = pr ? pr->shape[1] / 2 : 1;
        ppd_ad_slice(t, pr, 1, 0, C, &hh);
        ppd_ad_slice(t, pr, 1, C, C, &aa);
        ppd_ad_softmax(t, aa, -1, &sm);
        ppd_ad_mul(t, hh, sm, &pm);
        return ppd_ad_sum(t, pm, 2, y);
    }
    default: return PPD_ERR_INVALID_ARG;
    }
}

/* L = sum w_i y_i in double, from a fresh no-grad forward. */
static double fd_eval(ppd_ad_tape *t, fd_in *ins, int n_in, const fd_ctx *c, const float *w, ppd_status *st) {
    ppd_tensor *in[FD_MAX_IN], *y = NULL;
    double L = 0.0;
    size_t i;
    int k;
    ppd_ad_tape_reset(t);
    ppd_ad_set_no_grad(t, 1);
    for (k = 0; k < n_in; k++) ppd_ad_leaf(t, ins[k].x, NULL, ins[k].ndim, ins[k].shape, &in[k]);
    *st = fd_build(t, in, c, &y);
    ppd_ad_set_no_grad(t, 0);
    if (*st != PPD_OK || !y) return 0.0;
    for (i = 0; i < y->size; i++) L += (double)w[i] * (double)y->data[i];
    return L;
}

/* Returns the worst |ana - fd| / (atol + rtol |fd|) over the checked entries
   (> 1 means failure). `tamper` scales the analytic gradient (checker test). */
static double fd_run(pt *T, fd_in *ins, int n_in, const fd_ctx *c, uint64_t seed, double tamper, int report) {
    ppd_ad_tape t;
    ppd_ad_desc d;
    ppd_tensor *in[FD_MAX_IN], *y = NULL;
    ppd_rng rng;
    float *w;
    double worst = 0.0;
    size_t i;
    int k;
    memset(&d, 0, sizeof d);
    d.arena_bytes = (size_t)8 << 20;
    if (!PT_OK(T, ppd_ad_tape_create(&t, &d))) return 1e9;
    ppd_rng_seed(&rng, seed, 99);
    for (k = 0; k < n_in; k++)
        if (ins[k].g) memset(ins[k].g, 0, ins[k].n * sizeof(float));
    for (k = 0; k < n_in; k++) ppd_ad_leaf(&t, ins[k].x, ins[k].g, ins[k].ndim, ins[k].shape, &in[k]);
    if (!PT_OK(T, fd_build(&t, in, c, &y)) || !y) {
        PT_MSG(T, "op %d: %s", c->op, ppd_ad_message(&t));
        ppd_ad_tape_destroy(&t);
        return 1e9;
    }
    w = (float *)malloc(y->size * sizeof(float));
    for (i = 0; i < y->size; i++) w[i] = 2.0f * ppd_rng_uniform_f(&rng) - 1.0f;
    PT_OK(T, ppd_ad_backward_seed(&t, y, w));
    for (k = 0; k < n_in; k++) {
        size_t n = ins[k].n, m, j;
        if (!ins[k].g) continue;
        m = n <= 60 ? n : 40;    /* all entries of small inputs, else a random subset */
        for (j = 0; j < m; j++) {
            size_t e = n <= 60 ? j : (size_t)ppd_rng_below(&rng, n);
            float x0 = ins[k].x[e];
            double h = c->h > 0 ? c->h : FD_H;
            double lp, lm, fd, ana, err;
            ppd_status s1, s2;
            ins[k].x[e] = (float)((double)x0 + h);
            lp = fd_eval(&t, ins, n_in, c, w, &s1);
            ins[k].x[e] = (float)((double)x0 - h);
            lm = fd_eval(&t, ins, n_in, c, w, &s2);
            ins[k].x[e] = x0;
            /* the step actually taken in float */
            fd = (lp - lm) / ((double)(float)((double)x0 + h) - (double)(float)((double)x0 - h));
            ana = tamper * (double)ins[k].g[e];
            err = fabs(ana - fd) / (FD_ATOL + FD_RTOL * fabs(fd));
            if (s1 != PPD_OK || s2 != PPD_OK) err = 1e9;
            if (err > worst) worst = err;
            if (report && err > 1.0)
                PT_MSG(T, "op %d input %d entry %lu: analytic %.6g, fd %.6g", c->op, k, (unsigned long)e, ana, fd);
        }
    }
    free(w);
    ppd_ad_tape_destroy(&t);
    return worst;
}

static void fd_check(pt *T, fd_in *ins, int n_in, const fd_ctx *c, uint64_t seed) {
    double worst = fd_run(T, ins, n_in, c, seed, 1.0, 1);
    PT_CHECK(T, worst <= 1.0);
}

/* Input with random entries in [lo, hi]; kink_gap > 0 keeps |x| >= kink_gap. */
static void fd_make(fd_in *in, ppd_rng *r, int ndim, const int *shape, float lo, float hi, float kink_gap, int grad) {
    size_t i;
    int k;
    in->ndim = ndim;
    in->n = 1;
    for (k = 0; k < ndim; k++) { in->shape[k] = shape[k]; in->n *= (size_t)shape[k]; }
    in->x = (float *)malloc(in->n * sizeof(float));
    in->g = grad ? (float *)malloc(in->n * sizeof(float)) : NULL;
    for (i = 0; i < in->n; i++) {
        float v;
        do v = lo + (hi - lo) * ppd_rng_uniform_f(r); while (kink_gap > 0.0f && fabsf(v) < kink_gap);
        in->x[i] = v;
    }
}

static void fd_free(fd_in *in, int n) {
    int k;
    for (k = 0; k < n; k++) { free(in[k].x); free(in[k].g); }
}

static void fd_ctx_init(fd_ctx *c, int op) { memset(c, 0, sizeof *c); c->op = op; }

static const int *sh(int *buf, int a, int b, int c_, int d) { buf[0] = a; buf[1] = b; buf[2] = c_; buf[3] = d; return buf; }

/* ---------------------------------------------------------------------- */

static void test_fd_linear(pt *T) {
    ppd_rng r; fd_in in[3]; fd_ctx c; int s[4];
    float mask[5 * 7];
    int i;
    ppd_rng_seed(&r, 1, 0);
    /* 3-D input: leading dims flatten into rows */
    fd_make(&in[0], &r, 3, sh(s, 2, 3, 7, 0), -1, 1, 0, 1);
    fd_make(&in[1], &r, 2, sh(s, 5, 7, 0, 0), -1, 1, 0, 1);
    fd_make(&in[2], &r, 1, sh(s, 5, 0, 0, 0), -1, 1, 0, 1);
    fd_ctx_init(&c, OP_LINEAR); fd_check(T, in, 3, &c, 11);
    fd_ctx_init(&c, OP_LINEAR_NOB); fd_check(T, in, 2, &c, 12);
    for (i = 0; i < 5 * 7; i++) mask[i] = (float)((i * 7 + 3) % 3 != 0);
    fd_ctx_init(&c, OP_MASKED); c.mask = mask;
    {   /* and the masked-out weights must get exactly zero gradient */
        fd_check(T, in, 3, &c, 13);
        for (i = 0; i < 5 * 7; i++) if (mask[i] == 0.0f) PT_CHECK(T, in[1].g[i] == 0.0f);
    }
    fd_free(in, 3);
    /* odd big-ish sizes go through the blocked GEMM path */
    fd_make(&in[0], &r, 2, sh(s, 13, 37, 0, 0), -1, 1, 0, 1);
    fd_make(&in[1], &r, 2, sh(s, 9, 37, 0, 0), -1, 1, 0, 1);
    fd_make(&in[2], &r, 1, sh(s, 9, 0, 0, 0), -1, 1, 0, 1);
    fd_ctx_init(&c, OP_LINEAR); fd_check(T, in, 3, &c, 14);
    fd_free(in, 3);
}

static void test_fd_matmul(pt *T) {
    ppd_rng r; fd_in in[2]; fd_ctx c; int s[4];
    ppd_rng_seed(&r, 2, 0);
    fd_make(&in[0], &r, 2, sh(s, 7, 13, 0, 0), -1, 1, 0, 1);
    fd_make(&in[1], &r, 2, sh(s, 13, 5, 0, 0), -1, 1, 0, 1);
    fd_ctx_init(&c, OP_MATMUL); fd_check(T, in, 2, &c, 21);
    fd_free(in, 2);
}

static void test_fd_binary(pt *T) {
    ppd_rng r; fd_in in[2]; fd_ctx c; int s[4], op, bs;
    ppd_rng_seed(&r, 3, 0);
    for (op = OP_ADD; op <= OP_MUL; op++)
        for (bs = 0; bs < 4; bs++) {
            fd_make(&in[0], &r, 3, sh(s, 3, 4, 5, 0), -1, 1, 0, 1);
            if (bs == 0) fd_make(&in[1], &r, 3, sh(s, 3, 4, 5, 0), -1, 1, 0, 1);      /* same shape */
            else if (bs == 1) fd_make(&in[1], &r, 1, sh(s, 5, 0, 0, 0), -1, 1, 0, 1); /* last dim */
            else if (bs == 2) fd_make(&in[1], &r, 2, sh(s, 4, 5, 0, 0), -1, 1, 0, 1); /* two trailing */
            else fd_make(&in[1], &r, 1, sh(s, 1, 0, 0, 0), -1, 1, 0, 1);              /* scalar */
            fd_ctx_init(&c, op); fd_check(T, in, 2, &c, (uint64_t)(30 + op * 4 + bs));
            fd_free(in, 2);
        }
}

static void test_fd_unary(pt *T) {
    ppd_rng r; fd_in in[1]; fd_ctx c; int s[4], op;
    ppd_rng_seed(&r, 4, 0);
    for (op = OP_SCALE; op <= OP_LOG; op++) {
        float lo = -2.0f, hi = 2.0f, gap = 0.0f;
        if (op == OP_BIAS) continue;
        if (op == OP_LOG) { lo = 0.2f; hi = 3.0f; }
        if (op == OP_RELU || op == OP_ELU) gap = (float)(3 * FD_H);
        fd_make(&in[0], &r, 2, sh(s, 3, 7, 0, 0), lo, hi, gap, 1);
        fd_ctx_init(&c, op); c.s = op == OP_ELU ? 0.7f : -1.3f; c.c = 0.25f;
        fd_check(T, in, 1, &c, (uint64_t)(40 + op));
        fd_free(in, 1);
    }
}

static void test_fd_bias_prelu(pt *T) {
    ppd_rng r; fd_in in[2]; fd_ctx c; int s[4];
    ppd_rng_seed(&r, 5, 0);
    fd_make(&in[0], &r, 3, sh(s, 3, 4, 6, 0), -1, 1, 0, 1);
    fd_make(&in[1], &r, 1, sh(s, 4, 0, 0, 0), -1, 1, 0, 1);
    fd_ctx_init(&c, OP_BIAS); fd_check(T, in, 2, &c, 51);
    fd_free(in, 2);
    fd_make(&in[0], &r, 2, sh(s, 5, 3, 0, 0), -1, 1, 0, 1);   /* (N, C) */
    fd_make(&in[1], &r, 1, sh(s, 3, 0, 0, 0), -1, 1, 0, 1);
    fd_ctx_init(&c, OP_BIAS); fd_check(T, in, 2, &c, 52);
    fd_free(in, 2);
    /* prelu: per channel and shared slope; inputs kept off the kink */
    fd_make(&in[0], &r, 3, sh(s, 2, 5, 7, 0), -1, 1, (float)(3 * FD_H), 1);
    fd_make(&in[1], &r, 1, sh(s, 5, 0, 0, 0), 0.05f, 0.5f, 0, 1);
    fd_ctx_init(&c, OP_PRELU); fd_check(T, in, 2, &c, 53);
    fd_free(in, 2);
    fd_make(&in[0], &r, 3, sh(s, 3, 2, 5, 0), -1, 1, (float)(3 * FD_H), 1);
    fd_make(&in[1], &r, 1, sh(s, 1, 0, 0, 0), 0.05f, 0.5f, 0, 1);
    fd_ctx_init(&c, OP_PRELU); fd_check(T, in, 2, &c, 54);
    fd_free(in, 2);
}

static void test_fd_reduce_shape(pt *T) {
    ppd_rng r; fd_in in[2]; fd_ctx c; int s[4], ax;
    float target[3 * 5 * 7];
    size_t i;
    ppd_rng_seed(&r, 6, 0);
    fd_make(&in[0], &r, 3, sh(s, 3, 5, 7, 0), -1, 1, 0, 1);
    for (ax = -1; ax < 3; ax++) { fd_ctx_init(&c, OP_SUM); c.axis = ax; fd_check(T, in, 1, &c, (uint64_t)(60 + ax)); }
    fd_ctx_init(&c, OP_SUM); c.axis = PPD_AD_ALL; fd_check(T, in, 1, &c, 64);
    fd_ctx_init(&c, OP_MEAN); fd_check(T, in, 1, &c, 65);
    fd_ctx_init(&c, OP_RESHAPE); c.k = 15; fd_check(T, in, 1, &c, 66);
    for (i = 0; i < 105; i++) target[i] = 2.0f * ppd_rng_uniform_f(&r) - 1.0f;
    fd_ctx_init(&c, OP_MSE); c.target = target; fd_check(T, in, 1, &c, 67);
    fd_ctx_init(&c, OP_GAUSS); fd_check(T, in, 1, &c, 68);
    for (ax = 0; ax < 3; ax++) {
        fd_ctx_init(&c, OP_SLICE); c.axis = ax; c.start = 1; c.len = 2; fd_check(T, in, 1, &c, (uint64_t)(69 + ax));
    }
    for (ax = 0; ax < 3; ax++) {
        int s2[3] = { 3, 5, 7 };
        s2[ax] = 2;
        fd_make(&in[1], &r, 3, s2, -1, 1, 0, 1);
        fd_ctx_init(&c, OP_CONCAT); c.axis = ax; fd_check(T, in, 2, &c, (uint64_t)(72 + ax));
        free(in[1].x); free(in[1].g);
    }
    fd_free(in, 1);
    fd_make(&in[0], &r, 1, sh(s, 9, 0, 0, 0), -1, 1, 0, 1);   /* 1-D gauss -> shape (1) */
    fd_ctx_init(&c, OP_GAUSS); fd_check(T, in, 1, &c, 75);
    fd_free(in, 1);
}

static void test_fd_conv(pt *T) {
    /* (N, C, L, OC, K, stride, pad) including odd sizes and K > stride */
    static const int cases[][7] = {
        { 2, 3, 19, 4, 5, 1, 2 }, { 2, 3, 17, 4, 5, 2, 1 }, { 1, 2, 13, 3, 4, 3, 0 },
        { 3, 1, 11, 1, 1, 1, 0 }, { 1, 4, 9, 2, 9, 1, 4 }, { 2, 5, 23, 6, 3, 2, 2 }
    };
    ppd_rng r; fd_in in[3]; fd_ctx c; int s[4];
    size_t q;
    ppd_rng_seed(&r, 7, 0);
    for (q = 0; q < sizeof cases / sizeof cases[0]; q++) {
        const int *p = cases[q];
        fd_make(&in[0], &r, 3, sh(s, p[0], p[1], p[2], 0), -1, 1, 0, 1);
        fd_make(&in[1], &r, 3, sh(s, p[3], p[1], p[4], 0), -1, 1, 0, 1);
        fd_make(&in[2], &r, 1, sh(s, p[3], 0, 0, 0), -1, 1, 0, 1);
        fd_ctx_init(&c, OP_CONV); c.stride = p[5]; c.pad = p[6];
        fd_check(T, in, 3, &c, 80 + q);
        fd_free(in, 3);
    }
}

/* Max-pool inputs: a shuffled grid with spacing 0.05 > 2h, so no window's
   argmax changes under the +-h perturbation. */
static void test_fd_maxpool(pt *T) {
    static const int cases[][5] = { { 2, 3, 16, 2, 2 }, { 1, 2, 17, 3, 2 }, { 2, 2, 11, 4, 3 }, { 1, 1, 7, 1, 1 } };
    ppd_rng r; fd_in in[1]; fd_ctx c; int s[4];
    size_t q, i;
    ppd_rng_seed(&r, 8, 0);
    for (q = 0; q < sizeof cases / sizeof cases[0]; q++) {
        const int *p = cases[q];
        int *perm;
        fd_make(&in[0], &r, 3, sh(s, p[0], p[1], p[2], 0), 0, 1, 0, 1);
        perm = (int *)malloc(in[0].n * sizeof(int));
        for (i = 0; i < in[0].n; i++) perm[i] = (int)i;
        ppd_rng_shuffle(&r, perm, in[0].n);
        for (i = 0; i < in[0].n; i++) in[0].x[i] = 0.05f * (float)perm[i] - 1.0f;
        free(perm);
        fd_ctx_init(&c, OP_MAXPOOL); c.k = p[3]; c.stride = p[4];
        fd_check(T, in, 1, &c, 90 + q);
        fd_free(in, 1);
    }
}

static void test_fd_instnorm_softmax(pt *T) {
    ppd_rng r; fd_in in[1]; fd_ctx c; int s[4], ax;
    ppd_rng_seed(&r, 9, 0);
    fd_make(&in[0], &r, 3, sh(s, 2, 3, 9, 0), -2, 2, 0, 1);
    fd_ctx_init(&c, OP_INSTNORM); c.s = 1e-5f; fd_check(T, in, 1, &c, 100);
    for (ax = -1; ax < 3; ax++) { fd_ctx_init(&c, OP_SOFTMAX); c.axis = ax; fd_check(T, in, 1, &c, (uint64_t)(101 + ax)); }
    fd_free(in, 1);
    fd_make(&in[0], &r, 3, sh(s, 1, 2, 31, 0), -2, 2, 0, 1);
    fd_ctx_init(&c, OP_INSTNORM); c.s = 1e-3f; fd_check(T, in, 1, &c, 105);
    fd_free(in, 1);
}

static void test_fd_mlp(pt *T) {
    ppd_rng r; fd_in in[4]; fd_ctx c; int s[4];
    float target[5 * 3];
    int i;
    ppd_rng_seed(&r, 10, 0);
    fd_make(&in[0], &r, 2, sh(s, 5, 7, 0, 0), -1, 1, 0, 1);
    fd_make(&in[1], &r, 2, sh(s, 11, 7, 0, 0), -1, 1, 0, 1);
    fd_make(&in[2], &r, 1, sh(s, 11, 0, 0, 0), -1, 1, 0, 1);
    fd_make(&in[3], &r, 2, sh(s, 3, 11, 0, 0), -1, 1, 0, 1);
    for (i = 0; i < 15; i++) target[i] = ppd_rng_uniform_f(&r);
    fd_ctx_init(&c, OP_MLP); c.target = target;
    fd_check(T, in, 4, &c, 110);
    fd_free(in, 4);
}

/* Smallest distance of the chain's data to a kink: the gap between the two
   largest values of any max-pool window, and min |x| at the PReLU input. */
static void chain_margins(fd_in *in, int pad, double *pool_gap, double *prelu_gap) {
    ppd_ad_tape t;
    ppd_tensor *x, *w, *b, *cv, *pl, *nm;
    size_t i;
    int l;
    ppd_ad_tape_create(&t, NULL);
    ppd_ad_set_no_grad(&t, 1);
    ppd_ad_leaf(&t, in[0].x, NULL, 3, in[0].shape, &x);
    ppd_ad_leaf(&t, in[1].x, NULL, 3, in[1].shape, &w);
    ppd_ad_leaf(&t, in[2].x, NULL, 1, in[2].shape, &b);
    ppd_ad_conv1d(&t, x, w, b, 1, pad, &cv);
    ppd_ad_maxpool1d(&t, cv, 2, 2, &pl);
    ppd_ad_instnorm1d(&t, pl, 1e-5f, &nm);
    *pool_gap = 1e9; *prelu_gap = 1e9;
    if (nm) {
        int Lc = cv->shape[2], Lp = pl->shape[2];
        for (i = 0; i < (size_t)cv->shape[0] * cv->shape[1]; i++)
            for (l = 0; l < Lp; l++) {
                double g = fabs((double)cv->data[i * Lc + 2 * l] - (double)cv->data[i * Lc + 2 * l + 1]);
                if (g < *pool_gap) *pool_gap = g;
            }
        for (i = 0; i < nm->size; i++) if (fabs(nm->data[i]) < *prelu_gap) *prelu_gap = fabs(nm->data[i]);
    }
    ppd_ad_tape_destroy(&t);
}

static void test_fd_conv_attention_chain(pt *T) {
    ppd_rng r; fd_in in[4]; fd_ctx c; int s[4];
    uint64_t seed;
    int found = 0;
    /* Data are redrawn until no kink lies within reach of the FD step:
       h = 2e-3 on one entry moves a conv output by <= |w| h <= 1.2e-3 (on
       x) or |x| h <= 2e-3 (on w), and a PReLU input by about rstd times
       that, so we ask for max-pool gaps > 1e-2 and PReLU inputs > 2e-2 away
       from 0 (>= 4x margin). The output is only (2, 2), so the rounding
       error in L stays ~1e-4 relative even at this small h. */
    for (seed = 0; seed < 400 && !found; seed++) {
        double pg, qg;
        ppd_rng_seed(&r, 11, seed);
        fd_make(&in[0], &r, 3, sh(s, 2, 3, 13, 0), -1, 1, 0, 1);
        fd_make(&in[1], &r, 3, sh(s, 4, 3, 5, 0), -0.6f, 0.6f, 0, 1);
        fd_make(&in[2], &r, 1, sh(s, 4, 0, 0, 0), -0.3f, 0.3f, 0, 1);
        fd_make(&in[3], &r, 1, sh(s, 4, 0, 0, 0), 0.1f, 0.4f, 0, 1);
        chain_margins(in, 2, &pg, &qg);
        if (pg > 1e-2 && qg > 2e-2) found = 1;
        else fd_free(in, 4);
    }
    if (!PT_CHECK(T, found)) return;
    fd_ctx_init(&c, OP_CHAIN); c.pad = 2; c.h = 2e-3;
    fd_check(T, in, 4, &c, 120);
    fd_free(in, 4);
}

static void test_fd_checker_detects_errors(pt *T) {
    ppd_rng r; fd_in in[1]; fd_ctx c; int s[4];
    ppd_rng_seed(&r, 12, 0);
    fd_make(&in[0], &r, 2, sh(s, 4, 6, 0, 0), -2, 2, 0, 1);
    fd_ctx_init(&c, OP_TANH);
    PT_CHECK(T, fd_run(T, in, 1, &c, 130, 1.0, 0) <= 1.0);
    PT_CHECK(T, fd_run(T, in, 1, &c, 130, 1.03, 0) > 1.0);   /* a 3% error is caught */
    fd_free(in, 1);
}

/* ---- forward values against double references -------------------------- */

static void test_forward_values(pt *T) {
    ppd_ad_tape t;
    ppd_tensor *x, *y, *w, *b;
    float xv[2 * 3 * 11], wv[4 * 3 * 3], bv[4];
    int s[4], i, n, c, o, l, k;
    ppd_rng r;
    ppd_rng_seed(&r, 13, 0);
    PT_OK(T, ppd_ad_tape_create(&t, NULL));
    for (i = 0; i < 66; i++) xv[i] = 2.0f * ppd_rng_uniform_f(&r) - 1.0f;
    for (i = 0; i < 36; i++) wv[i] = 2.0f * ppd_rng_uniform_f(&r) - 1.0f;
    for (i = 0; i < 4; i++) bv[i] = ppd_rng_uniform_f(&r);
    ppd_ad_leaf(&t, xv, NULL, 3, sh(s, 2, 3, 11, 0), &x);
    ppd_ad_leaf(&t, wv, NULL, 3, sh(s, 4, 3, 3, 0), &w);
    ppd_ad_leaf(&t, bv, NULL, 1, sh(s, 4, 0, 0, 0), &b);
    /* conv1d, stride 2, pad 1: Lo = (11 + 2 - 3)/2 + 1 = 6 */
    PT_OK(T, ppd_ad_conv1d(&t, x, w, b, 2, 1, &y));
    PT_CHECK(T, y->ndim == 3 && y->shape[0] == 2 && y->shape[1] == 4 && y->shape[2] == 6);
    for (n = 0; n < 2; n++) for (o = 0; o < 4; o++) for (l = 0; l < 6; l++) {
        double acc = bv[o];
        for (c = 0; c < 3; c++) for (k = 0; k < 3; k++) {
            int p = l * 2 + k - 1;
            if (p >= 0 && p < 11) acc += (double)wv[(o * 3 + c) * 3 + k] * (double)xv[(n * 3 + c) * 11 + p];
        }
        PT_NEAR(T, y->data[(n * 4 + o) * 6 + l], acc, 1e-5, 1e-6);
    }
    /* maxpool k=3 s=2 on L=11: Lo = 5 */
    PT_OK(T, ppd_ad_maxpool1d(&t, x, 3, 2, &y));
    PT_CHECK(T, y->shape[2] == 5);
    for (i = 0; i < 6; i++) for (l = 0; l < 5; l++) {
        float m = -1e30f;
        for (k = 0; k < 3; k++) if (xv[i * 11 + l * 2 + k] > m) m = xv[i * 11 + l * 2 + k];
        PT_CHECK(T, y->data[i * 5 + l] == m);
    }
    /* instance norm: biased variance */
    PT_OK(T, ppd_ad_instnorm1d(&t, x, 1e-5f, &y));
    for (i = 0; i < 6; i++) {
        double mu = 0, var = 0;
        for (l = 0; l < 11; l++) mu += (double)xv[i * 11 + l];
        mu /= 11;
        for (l = 0; l < 11; l++) var += ((double)xv[i * 11 + l] - mu) * ((double)xv[i * 11 + l] - mu);
        var /= 11;
        for (l = 0; l < 11; l++) PT_NEAR(T, y->data[i * 11 + l], ((double)xv[i * 11 + l] - mu) / sqrt(var + 1e-5), 1e-5, 1e-5);
    }
    /* softmax over axis 1 (C=3) */
    PT_OK(T, ppd_ad_softmax(&t, x, 1, &y));
    for (n = 0; n < 2; n++) for (l = 0; l < 11; l++) {
        double z = 0;
        for (c = 0; c < 3; c++) z += exp((double)xv[(n * 3 + c) * 11 + l]);
        for (c = 0; c < 3; c++) PT_NEAR(T, y->data[(n * 3 + c) * 11 + l], exp((double)xv[(n * 3 + c) * 11 + l]) / z, 1e-5, 1e-7);
    }
    /* linear: x viewed as (6, 11) times W(4... use w as (4, 9)? use a fresh W(5,11) */
    {
        float W[5 * 11], bb[5];
        ppd_tensor *Wt, *bt, *x2;
        for (i = 0; i < 55; i++) W[i] = 2.0f * ppd_rng_uniform_f(&r) - 1.0f;
        for (i = 0; i < 5; i++) bb[i] = ppd_rng_uniform_f(&r);
        ppd_ad_leaf(&t, W, NULL, 2, sh(s, 5, 11, 0, 0), &Wt);
        ppd_ad_leaf(&t, bb, NULL, 1, sh(s, 5, 0, 0, 0), &bt);
        ppd_ad_reshape(&t, x, 2, sh(s, 6, 11, 0, 0), &x2);
        PT_OK(T, ppd_ad_linear(&t, x2, Wt, bt, &y));
        for (n = 0; n < 6; n++) for (o = 0; o < 5; o++) {
            double acc = bb[o];
            for (k = 0; k < 11; k++) acc += (double)xv[n * 11 + k] * (double)W[o * 11 + k];
            PT_NEAR(T, y->data[n * 5 + o], acc, 1e-5, 1e-6);
        }
    }
    /* gauss_logpdf closed form and mse */
    {
        float z[6] = { 0, 1, -2, 0.5f, 0.25f, 3 };
        ppd_tensor *zt;
        ppd_ad_leaf(&t, z, NULL, 2, sh(s, 2, 3, 0, 0), &zt);
        PT_OK(T, ppd_ad_gauss_logpdf(&t, zt, &y));
        PT_CHECK(T, y->size == 2);
        PT_NEAR(T, y->data[0], -1.5 * log(2 * 3.14159265358979) - 0.5 * 5.0, 1e-6, 1e-6);
        PT_NEAR(T, y->data[1], -1.5 * log(2 * 3.14159265358979) - 0.5 * (0.25 + 0.0625 + 9.0), 1e-6, 1e-6);
        PT_OK(T, ppd_ad_mse(&t, zt, xv, &y));
        {
            double acc = 0;
            for (i = 0; i < 6; i++) acc += ((double)z[i] - (double)xv[i]) * ((double)z[i] - (double)xv[i]);
            PT_NEAR(T, y->data[0], acc / 6, 1e-6, 1e-7);
        }
    }
    ppd_ad_tape_destroy(&t);
}

static void test_softplus_sigmoid_extremes(pt *T) {
    ppd_ad_tape t;
    float xv[6] = { -100.0f, -30.0f, 0.0f, 1.0f, 30.0f, 100.0f }, g[6] = { 0 };
    float one[6] = { 1, 1, 1, 1, 1, 1 };
    ppd_tensor *x, *y;
    int s = 6, i;
    PT_OK(T, ppd_ad_tape_create(&t, NULL));
    ppd_ad_leaf(&t, xv, g, 1, &s, &x);
    PT_OK(T, ppd_ad_softplus(&t, x, &y));
    PT_NEAR(T, y->data[5], 100.0, 1e-7, 0);
    PT_NEAR(T, y->data[4], 30.0, 1e-7, 0);
    PT_NEAR(T, y->data[2], log(2.0), 1e-6, 0);
    PT_NEAR(T, y->data[3], log1p(exp(1.0)), 1e-6, 0);
    PT_NEAR(T, y->data[1], exp(-30.0), 1e-5, 0);
    PT_CHECK(T, y->data[0] >= 0.0f && y->data[0] < 1e-40f);
    PT_OK(T, ppd_ad_backward_seed(&t, y, one));
    PT_NEAR(T, g[5], 1.0, 1e-7, 0);
    PT_NEAR(T, g[0], 0.0, 0, 1e-40);
    PT_NEAR(T, g[2], 0.5, 1e-7, 0);
    for (i = 0; i < 6; i++) PT_CHECK(T, isfinite(g[i]));
    PT_OK(T, ppd_ad_sigmoid(&t, x, &y));
    PT_NEAR(T, y->data[0], 0.0, 0, 1e-40);
    PT_NEAR(T, y->data[5], 1.0, 1e-7, 0);
    {   /* softmax subtracts the max: no overflow at |x| = 1000 */
        float big[3] = { 1000.0f, 1000.0f, -1000.0f };
        ppd_tensor *b3;
        int n3 = 3;
        ppd_ad_leaf(&t, big, NULL, 1, &n3, &b3);
        PT_OK(T, ppd_ad_softmax(&t, b3, 0, &y));
        PT_NEAR(T, y->data[0], 0.5, 1e-7, 0);
        PT_NEAR(T, y->data[1], 0.5, 1e-7, 0);
        PT_NEAR(T, y->data[2], 0.0, 0, 1e-30);
    }
    ppd_ad_tape_destroy(&t);
}

/* ---- tape behaviour ------------------------------------------------------ */

static void test_sticky_errors(pt *T) {
    ppd_ad_tape t;
    float a[6] = { 1, 2, 3, 4, 5, 6 }, b[4] = { 1, 2, 3, 4 }, ga[6];
    ppd_tensor *ta, *tb, *y = NULL, *z = NULL;
    int s[4];
    PT_OK(T, ppd_ad_tape_create(&t, NULL));
    ppd_ad_leaf(&t, a, ga, 2, sh(s, 2, 3, 0, 0), &ta);
    ppd_ad_leaf(&t, b, NULL, 2, sh(s, 2, 2, 0, 0), &tb);
    PT_EQ_STATUS(T, ppd_ad_add(&t, ta, tb, &y), PPD_ERR_SHAPE);
    PT_CHECK(T, y == NULL);
    PT_CHECK(T, strstr(ppd_ad_message(&t), "add") != NULL);
    PT_CHECK(T, strstr(ppd_ad_message(&t), "(2,3)") != NULL && strstr(ppd_ad_message(&t), "(2,2)") != NULL);
    /* later ops (even valid ones) return the first error and do nothing */
    PT_EQ_STATUS(T, ppd_ad_tanh(&t, ta, &z), PPD_ERR_SHAPE);
    PT_CHECK(T, z == NULL);
    PT_EQ_STATUS(T, ppd_ad_sum(&t, ta, PPD_AD_ALL, &z), PPD_ERR_SHAPE);
    PT_CHECK(T, strstr(ppd_ad_message(&t), "add") != NULL);   /* first message kept */
    /* reset clears it */
    ppd_ad_tape_reset(&t);
    PT_CHECK(T, t.err.status == PPD_OK);
    ppd_ad_leaf(&t, a, ga, 2, sh(s, 2, 3, 0, 0), &ta);
    PT_OK(T, ppd_ad_tanh(&t, ta, &z));
    /* other shape errors carry their own messages */
    PT_EQ_STATUS(T, ppd_ad_matmul(&t, ta, ta, &y), PPD_ERR_SHAPE);
    PT_CHECK(T, strstr(ppd_ad_message(&t), "matmul") != NULL);
    ppd_ad_tape_reset(&t);
    ppd_ad_leaf(&t, a, ga, 2, sh(s, 2, 3, 0, 0), &ta);
    PT_EQ_STATUS(T, ppd_ad_slice(&t, ta, 1, 2, 2, &y), PPD_ERR_SHAPE);
    PT_CHECK(T, strstr(ppd_ad_message(&t), "slice") != NULL);
    ppd_ad_tape_reset(&t);
    ppd_ad_leaf(&t, a, ga, 2, sh(s, 2, 3, 0, 0), &ta);
    PT_EQ_STATUS(T, ppd_ad_backward(&t, ta), PPD_ERR_SHAPE);  /* loss not scalar */
    ppd_ad_tape_destroy(&t);
}

static void test_log_nonpositive(pt *T) {
    ppd_ad_tape t;
    float a[4] = { 1.0f, 0.5f, 0.0f, 2.0f }, c[2] = { 1.0f, -3.0f };
    ppd_tensor *x, *y = NULL;
    int s = 4, s2 = 2;
    PT_OK(T, ppd_ad_tape_create(&t, NULL));
    ppd_ad_leaf(&t, a, NULL, 1, &s, &x);
    PT_EQ_STATUS(T, ppd_ad_log(&t, x, &y), PPD_ERR_NOT_FINITE);
    PT_CHECK(T, y == NULL && strstr(ppd_ad_message(&t), "input[2]") != NULL);
    ppd_ad_tape_reset(&t);
    ppd_ad_leaf(&t, c, NULL, 1, &s2, &x);
    PT_EQ_STATUS(T, ppd_ad_log(&t, x, &y), PPD_ERR_NOT_FINITE);
    ppd_ad_tape_destroy(&t);
}

static void test_arena_full(pt *T) {
    ppd_ad_tape t;
    ppd_ad_desc d;
    float *p = NULL;
    ppd_tensor *y = NULL;
    int s[4], i;
    ppd_status st = PPD_OK;
    memset(&d, 0, sizeof d);
    d.arena_bytes = 4096;
    d.max_nodes = 8;
    PT_OK(T, ppd_ad_tape_create(&t, &d));
    PT_EQ_STATUS(T, ppd_ad_alloc(&t, 2000, &p), PPD_ERR_ARENA_FULL);
    PT_CHECK(T, p == NULL && strstr(ppd_ad_message(&t), "arena") != NULL);
    ppd_ad_tape_reset(&t);
    for (i = 0; i < 100 && st == PPD_OK; i++) st = ppd_ad_new(&t, 2, sh(s, 4, 8, 0, 0), 1, &y);
    PT_EQ_STATUS(T, st, PPD_ERR_ARENA_FULL);
    PT_CHECK(T, t.used <= t.cap);
    /* node limit also reports ARENA_FULL */
    ppd_ad_tape_reset(&t);
    {
        float v[2] = { 1, 2 }, g[2];
        ppd_tensor *x;
        int n2 = 2;
        ppd_ad_leaf(&t, v, g, 1, &n2, &x);
        st = PPD_OK;
        for (i = 0; i < 20 && st == PPD_OK; i++) st = ppd_ad_tanh(&t, x, &x);
        PT_EQ_STATUS(T, st, PPD_ERR_ARENA_FULL);
        PT_CHECK(T, t.n_nodes == 8 && strstr(ppd_ad_message(&t), "nodes") != NULL);
    }
    ppd_ad_tape_destroy(&t);
}

/* A small training loop: loss decreases, memory use is identical each step. */
static void test_reset_reuses_memory(pt *T) {
    ppd_ad_tape t;
    float W1[8 * 3], b1[8], W2[1 * 8], g[8 * 3 + 8 + 8], X[16 * 3], Y[16];
    size_t hw[6];
    int s[4], i, step;
    float first = 0, last = 0;
    ppd_rng r;
    ppd_rng_seed(&r, 14, 0);
    for (i = 0; i < 24; i++) W1[i] = 0.5f * (2.0f * ppd_rng_uniform_f(&r) - 1.0f);
    for (i = 0; i < 8; i++) { b1[i] = 0.0f; W2[i] = 0.3f * (2.0f * ppd_rng_uniform_f(&r) - 1.0f); }
    for (i = 0; i < 16; i++) {
        X[3 * i] = ppd_rng_uniform_f(&r); X[3 * i + 1] = ppd_rng_uniform_f(&r); X[3 * i + 2] = ppd_rng_uniform_f(&r);
        Y[i] = X[3 * i] - 0.5f * X[3 * i + 1];
    }
    PT_OK(T, ppd_ad_tape_create(&t, NULL));
    for (step = 0; step < 6; step++) {
        ppd_tensor *x, *w1, *bb, *w2, *h, *a, *o, *loss;
        ppd_ad_tape_reset(&t);
        memset(g, 0, sizeof g);
        ppd_ad_leaf(&t, X, NULL, 2, sh(s, 16, 3, 0, 0), &x);
        ppd_ad_leaf(&t, W1, g, 2, sh(s, 8, 3, 0, 0), &w1);
        ppd_ad_leaf(&t, b1, g + 24, 1, sh(s, 8, 0, 0, 0), &bb);
        ppd_ad_leaf(&t, W2, g + 32, 2, sh(s, 1, 8, 0, 0), &w2);
        ppd_ad_linear(&t, x, w1, bb, &h);
        ppd_ad_tanh(&t, h, &a);
        ppd_ad_linear(&t, a, w2, NULL, &o);
        if (!PT_OK(T, ppd_ad_mse(&t, o, Y, &loss))) break;
        PT_OK(T, ppd_ad_backward(&t, loss));
        if (step == 0) first = loss->data[0];
        last = loss->data[0];
        for (i = 0; i < 24; i++) W1[i] -= 0.5f * g[i];
        for (i = 0; i < 8; i++) { b1[i] -= 0.5f * g[24 + i]; W2[i] -= 0.5f * g[32 + i]; }
        hw[step] = t.high_water;
    }
    PT_CHECK(T, last < first);
    for (step = 1; step < 6; step++) PT_CHECK(T, hw[step] == hw[0]);
    PT_CHECK(T, hw[0] > 0 && hw[0] < 64 * 1024);
    ppd_ad_tape_destroy(&t);
}

static void *count_alloc(size_t n, void *u) { ++*(int *)u; return malloc(n); }
static void count_free(void *p, void *u) { (void)u; free(p); }

/* Conv training steps: the tape allocates only at create, never per step,
   and the arena's high-water mark does not move after the first step. */
static void test_no_alloc_per_step(pt *T) {
    ppd_ad_tape t;
    ppd_ad_desc d;
    int allocs = 0, s[4], step, i, after_create;
    float X[2 * 3 * 40], W[8 * 3 * 5], B[8], G[8 * 3 * 5 + 8], tgt[2 * 8 * 20];
    size_t hw0 = 0;
    ppd_rng r;
    ppd_rng_seed(&r, 15, 0);
    for (i = 0; i < 240; i++) X[i] = ppd_rng_uniform_f(&r);
    for (i = 0; i < 120; i++) W[i] = 0.2f * (ppd_rng_uniform_f(&r) - 0.5f);
    for (i = 0; i < 8; i++) B[i] = 0.0f;
    for (i = 0; i < 320; i++) tgt[i] = 0.1f;
    memset(&d, 0, sizeof d);
    d.arena_bytes = (size_t)1 << 20;
    d.allocator.alloc_fn = count_alloc;
    d.allocator.free_fn = count_free;
    d.allocator.user = &allocs;
    PT_OK(T, ppd_ad_tape_create(&t, &d));
    after_create = allocs;
    for (step = 0; step < 4; step++) {
        ppd_tensor *x, *w, *b, *y, *p, *loss;
        ppd_ad_tape_reset(&t);
        memset(G, 0, sizeof G);
        ppd_ad_leaf(&t, X, NULL, 3, sh(s, 2, 3, 40, 0), &x);
        ppd_ad_leaf(&t, W, G, 3, sh(s, 8, 3, 5, 0), &w);
        ppd_ad_leaf(&t, B, G + 120, 1, sh(s, 8, 0, 0, 0), &b);
        ppd_ad_conv1d(&t, x, w, b, 1, 2, &y);
        ppd_ad_maxpool1d(&t, y, 2, 2, &p);
        ppd_ad_mse(&t, p, tgt, &loss);
        if (!PT_OK(T, ppd_ad_backward(&t, loss))) break;
        for (i = 0; i < 120; i++) W[i] -= 0.1f * G[i];
        if (step == 0) hw0 = t.high_water;
        else PT_CHECK(T, t.high_water == hw0);
    }
    PT_CHECK(T, allocs == after_create);
    ppd_ad_tape_destroy(&t);
}

static void test_no_grad_and_leaves(pt *T) {
    ppd_ad_tape t;
    float a[3] = { 1, 2, 3 }, ga[3] = { 0, 0, 0 };
    ppd_tensor *x, *y, *z, *n0;
    int s = 3;
    PT_OK(T, ppd_ad_tape_create(&t, NULL));
    ppd_ad_set_no_grad(&t, 1);
    ppd_ad_leaf(&t, a, ga, 1, &s, &x);
    PT_OK(T, ppd_ad_tanh(&t, x, &y));
    PT_CHECK(T, y->grad == NULL && t.n_nodes == 0);
    PT_NEAR(T, y->data[1], tanh(2.0), 1e-6, 0);
    ppd_ad_set_no_grad(&t, 0);
    ppd_ad_tape_reset(&t);
    ppd_ad_leaf(&t, a, NULL, 1, &s, &x);   /* constant: no grad, no node */
    PT_OK(T, ppd_ad_exp(&t, x, &y));
    PT_CHECK(T, y->grad == NULL && t.n_nodes == 0);
    PT_OK(T, ppd_ad_new(&t, 1, &s, 1, &n0));
    PT_CHECK(T, n0->grad != NULL && n0->data[0] == 0.0f && n0->data[2] == 0.0f);
    /* gradients accumulate into the caller's buffer (leaf grads are not zeroed) */
    ppd_ad_tape_reset(&t);
    ga[0] = 10.0f;
    ppd_ad_leaf(&t, a, ga, 1, &s, &x);
    ppd_ad_sum(&t, x, PPD_AD_ALL, &z);
    PT_OK(T, ppd_ad_backward(&t, z));
    PT_NEAR(T, ga[0], 11.0, 0, 1e-6);
    PT_NEAR(T, ga[1], 1.0, 0, 1e-6);
    ppd_ad_tape_destroy(&t);
}

const pt_case pt_suite_ad[] = {
    { "fd_checker_detects_errors", test_fd_checker_detects_errors },
    { "fd_linear_masked", test_fd_linear },
    { "fd_matmul", test_fd_matmul },
    { "fd_add_sub_mul_broadcast", test_fd_binary },
    { "fd_unary", test_fd_unary },
    { "fd_bias_prelu", test_fd_bias_prelu },
    { "fd_sum_mean_reshape_mse_gauss_concat_slice", test_fd_reduce_shape },
    { "fd_conv1d", test_fd_conv },
    { "fd_maxpool1d", test_fd_maxpool },
    { "fd_instnorm_softmax", test_fd_instnorm_softmax },
    { "fd_mlp_2layer", test_fd_mlp },
    { "fd_conv_pool_norm_prelu_attention", test_fd_conv_attention_chain },
    { "forward_values", test_forward_values },
    { "softplus_sigmoid_softmax_extremes", test_softplus_sigmoid_extremes },
    { "sticky_errors", test_sticky_errors },
    { "log_nonpositive", test_log_nonpositive },
    { "arena_full", test_arena_full },
    { "reset_reuses_memory", test_reset_reuses_memory },
    { "no_grad_and_leaves", test_no_grad_and_leaves },
    { "no_alloc_per_step", test_no_alloc_per_step },
    { 0, 0 }
};

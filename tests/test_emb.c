/* >>emb: embedding networks trained jointly with the flow.
   - the flow's d loss / d context and the joint gradient (through the
     tape into the MLP / CNN weights) against central finite differences;
   - an exact posterior: theta ~ N(0, I2), x = A theta + eps in L = 60
     dimensions of which only 8 depend on theta (the rest pure noise),
     eps ~ N(0, s^2 I): posterior N(mu, S), S = (I + A^T A / s^2)^-1,
     mu = S A^T x / s^2; the flow on an MLP embedding recovers it at least
     as well as the flow on raw x; a CNN on a 1-D signal (two smooth
     templates) recovers that problem's exact posterior;
   - the model file round trip (bitwise), versions (old files load, every
     truncation is refused), determinism, checkpoint / resume (bitwise);
   - bad specs and mismatches: statuses with messages, CLI exit codes. */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#include <stdlib.h>
#include <time.h>
#include <unistd.h>
#include "pt.h"
#include "../ppdsbi.h"

#define em_run pt_cli   /* tests/main.c */

static void em_fill(ppd_rng *r, float *v, int n, double sd) {
    int i;
    for (i = 0; i < n; i++) v[i] = (float)(sd * ppd_rng_normal(r));
}

static int em_flow(ppd_flow *f, int d, int c, uint64_t seed, ppd_err *e) {
    ppd_flow_desc fd;
    memset(&fd, 0, sizeof fd);
    fd.d = d; fd.c = c; fd.n_hidden = 12; fd.n_transforms = 2; fd.seed = seed;
    return ppd_flow_create(f, &fd, e) == PPD_OK;
}

/* d loss / d ctx of ppd_flow_loss_grad_ctx against finite differences of
   the row's log q (float passes, h = 1e-2 on O(1) contexts: the difference
   error is ~1e-4 of the slope), with non-trivial context z-scores. */
static void test_ctx_grad_fd(pt *t) {
    enum { N = 6, D = 2, C = 3 };
    ppd_flow f;
    ppd_err e;
    ppd_rng r;
    float th[N * D], cx[N * C], dcx[N * C], g0[4096], loss = 0.0f, loss2 = 0.0f, zs[40 * (D + C)];
    int i, j, k, bad = 0;
    double worst = 0.0;
    if (!PT_CHECK(t, em_flow(&f, D, C, 11, &e))) return;
    PT_CHECK(t, f.n_params <= 4096);
    ppd_rng_seed(&r, 5, 1);
    em_fill(&r, zs, 40 * (D + C), 2.0);
    PT_OK(t, ppd_flow_set_zscore(&f, 40, zs, zs + 40 * D, &e));
    for (j = 0; j < C; j++) PT_CHECK(t, fabsf(f.ctx_std[j] - 1.0f) > 0.05f);   /* the chain rule through the z-score is exercised */
    em_fill(&r, th, N * D, 1.0); em_fill(&r, cx, N * C, 1.5);
    PT_OK(t, ppd_flow_loss_grad(&f, N, th, cx, &loss, 1, &e));
    memcpy(g0, f.grads, sizeof(float) * f.n_params);
    PT_OK(t, ppd_flow_loss_grad_ctx(&f, N, th, cx, &loss2, dcx, 1, &e));
    PT_CHECK(t, loss == loss2 && !memcmp(g0, f.grads, sizeof(float) * f.n_params));   /* same parameter gradient */
    for (i = 0; i < N; i++)
        for (k = 0; k < C; k++) {
            float save = cx[i * C + k], lp1, lp2;
            double fd, an = -(double)N * (double)dcx[i * C + k];   /* d log q_i / d ctx_ik */
            cx[i * C + k] = save + 1e-2f;
            ppd_flow_log_prob1(&f, 1, th + i * D, cx + i * C, &lp1, 1, &e);
            cx[i * C + k] = save - 1e-2f;
            ppd_flow_log_prob1(&f, 1, th + i * D, cx + i * C, &lp2, 1, &e);
            cx[i * C + k] = save;
            fd = ((double)lp1 - (double)lp2) / (2e-2);
            if (fabs(fd - an) > 2e-3 + 1e-2 * fabs(fd)) bad++;
            if (fabs(fd - an) > worst) worst = fabs(fd - an);
        }
    PT_MSG(t, "d log q / d ctx: %d of %d entries off, worst |fd - analytic| %.2e", bad, N * C, worst);
    PT_CHECK(t, bad == 0);
    /* 2 threads: same gradient bits (fixed chunks) */
    {
        float d2[N * C];
        PT_OK(t, ppd_flow_loss_grad_ctx(&f, N, th, cx, &loss2, d2, 2, &e));
        for (i = 0; i < N * C; i++) if (fabsf(d2[i] - dcx[i]) > 1e-6f * (1.0f + fabsf(dcx[i]))) bad++;
        PT_CHECK(t, bad == 0);
    }
    PT_EQ_STATUS(t, ppd_flow_loss_grad_ctx(&f, N, th, cx, NULL, NULL, 1, &e), PPD_ERR_INVALID_ARG);
    ppd_flow_destroy(&f);
}

/* Finite-difference step for the weights: small enough that no max-pool
   window changes its winner (1e-2 does, for one CNN weight of 71). */
#define EM_H 3e-3f

/* Mean NLL of f on (theta, e(x)) by the inference passes, in double. */


static double em_loss(const ppd_emb *em, const ppd_flow *f, int n, const float *th, const float *x, float *cx, float *lp) {
    ppd_err e;
    double s = 0.0;
    int i;
    ppd_emb_forward(em, n, x, cx, 1, &e);
    ppd_flow_log_prob(f, n, th, cx, lp, 1, &e);
    for (i = 0; i < n; i++) s -= (double)lp[i];
    return s / n;
}

/* The joint gradient of ppd_emb_flow_loss_grad (flow seeded backward pass
   through the tape) against finite differences of the loss in every
   embedding weight, for an MLP and a CNN; the flow's part against
   ppd_flow_loss_grad on the same contexts. */
static void emb_fd_case(pt *t, const char *spec, int L) {
    enum { N = 5, D = 2, NMAX = 64 };
    ppd_emb em;
    ppd_emb_desc ed;
    ppd_flow f;
    ppd_err e;
    ppd_rng r;
    float th[N * D], x[N * NMAX], cx[N * 8], lp[N], loss = 0.0f, *ge, *gf;
    int bad = 0;
    size_t q;
    double worst = 0.0;
    if (!PT_OK(t, ppd_emb_parse(spec, &ed, &e))) return;
    ed.n_in = L;
    ppd_rng_seed(&r, 9, 2);
    if (!PT_OK(t, ppd_emb_create(&em, &ed, &r, &e))) return;
    if (!PT_CHECK(t, em_flow(&f, D, em.d.n_out, 4, &e))) { ppd_emb_destroy(&em); return; }
    em_fill(&r, th, N * D, 1.0); em_fill(&r, x, N * L, 2.0);
    {   /* non-trivial input standardisation */
        float xs[20 * NMAX];
        int i;
        em_fill(&r, xs, 20 * L, 3.0);
        for (i = 0; i < 20 * L; i++) xs[i] += 1.0f;
        PT_OK(t, ppd_emb_set_zscore(&em, 20, xs, &e));
    }
    ge = (float *)malloc(sizeof(float) * em.n_params); gf = (float *)malloc(sizeof(float) * f.n_params);
    if (!PT_OK(t, ppd_emb_flow_loss_grad(&em, &f, NULL, N, th, x, &loss, 1, &e))) PT_MSG(t, "%s", e.msg);
    memcpy(ge, em.grads, sizeof(float) * em.n_params); memcpy(gf, f.grads, sizeof(float) * f.n_params);
    PT_NEAR(t, loss, em_loss(&em, &f, N, th, x, cx, lp), 1e-5, 1e-5);
    {   /* inference values do not depend on the thread count */
        float c1[N * 8], c2[N * 8];
        PT_OK(t, ppd_emb_forward(&em, N, x, c1, 1, &e));
        PT_OK(t, ppd_emb_forward(&em, N, x, c2, 2, &e));
        PT_CHECK(t, !memcmp(c1, c2, sizeof(float) * N * em.d.n_out));
    }
    for (q = 0; q < em.n_params; q++) {
        float save = em.params[q];
        double lp1, lp2, fd;
        em.params[q] = save + EM_H; lp1 = em_loss(&em, &f, N, th, x, cx, lp);
        em.params[q] = save - EM_H; lp2 = em_loss(&em, &f, N, th, x, cx, lp);
        em.params[q] = save;
        fd = (lp1 - lp2) / (2.0 * (double)EM_H);
        if (fabs(fd - (double)ge[q]) > 3e-4 + 2e-2 * fabs(fd)) bad++;
        if (fabs(fd - (double)ge[q]) > worst) worst = fabs(fd - (double)ge[q]);
    }
    PT_MSG(t, "%s (L = %d): %lu embedding weights, %d off, worst |fd - analytic| %.2e", spec, L, (unsigned long)em.n_params, bad, worst);
    PT_CHECK(t, bad == 0);
    /* the flow's share equals the flow's own gradient on the same contexts */
    em_loss(&em, &f, N, th, x, cx, lp);
    PT_OK(t, ppd_flow_loss_grad(&f, N, th, cx, NULL, 1, &e));
    for (q = 0, bad = 0; q < f.n_params; q++) if (fabsf(gf[q] - f.grads[q]) > 1e-6f * (1.0f + fabsf(gf[q]))) bad++;
    PT_CHECK(t, bad == 0);
    free(ge); free(gf);
    ppd_flow_destroy(&f);
    ppd_emb_destroy(&em);
}

static void test_joint_grad_fd(pt *t) {
    emb_fd_case(t, "mlp:7,5:3", 6);
    emb_fd_case(t, "cnn:3,2:3", 13);
}

/* ---- the exact posterior ---- */
enum { LG_D = 2, LG_L = 60, LG_INF = 8 };
static const double lg_s = 1.0;

/* smooth = 0: random rows, rows >= LG_INF zero (pure-noise values);
   smooth = 1: a signal on a grid, theta_0 the amplitude of a bump at bin 20,
   theta_1 of a wider one at bin 40 (x is a 1-D signal: the CNN's case) */
static void lg_A(double *A, int smooth) {
    ppd_rng r;
    int i;
    ppd_rng_seed(&r, 777, 0);
    for (i = 0; i < LG_L * LG_D; i++) A[i] = i < LG_INF * LG_D ? 0.7 * ppd_rng_normal(&r) : 0.0;
    if (smooth)
        for (i = 0; i < LG_L; i++) {
            A[i * 2] = 0.8 * exp(-0.5 * (i - 20) * (i - 20) / 9.0);
            A[i * 2 + 1] = 0.5 * exp(-0.5 * (i - 40) * (i - 40) / 36.0);
        }
}
static void lg_draw(ppd_rng *r, const double *A, float *th, float *x) {
    int i, j;
    for (j = 0; j < LG_D; j++) th[j] = (float)ppd_rng_normal(r);
    for (i = 0; i < LG_L; i++) {
        double v = lg_s * ppd_rng_normal(r);
        for (j = 0; j < LG_D; j++) v += A[i * LG_D + j] * (double)th[j];
        x[i] = (float)v;
    }
}
static void lg_post(const double *A, const float *x, double *mu, double *S) {
    double P[4], b[2], det;
    int i, j, k;
    for (i = 0; i < 2; i++) for (j = 0; j < 2; j++) {
        double s = i == j ? 1.0 : 0.0;
        for (k = 0; k < LG_L; k++) s += A[k * 2 + i] * A[k * 2 + j] / (lg_s * lg_s);
        P[i * 2 + j] = s;
    }
    det = P[0] * P[3] - P[1] * P[2];
    S[0] = P[3] / det; S[3] = P[0] / det; S[1] = S[2] = -P[1] / det;
    for (j = 0; j < 2; j++) { b[j] = 0.0; for (k = 0; k < LG_L; k++) b[j] += A[k * 2 + j] * (double)x[k] / (lg_s * lg_s); }
    for (i = 0; i < 2; i++) mu[i] = S[i * 2] * b[0] + S[i * 2 + 1] * b[1];
}

/* KL(N(m1, S1) || N(m0, S0)) in 2-D: the sample Gaussian against the truth */
static double kl2(const double *m1, const double *S1, const double *m0, const double *S0) {
    double d0 = S0[0] * S0[3] - S0[1] * S0[2], d1 = S1[0] * S1[3] - S1[1] * S1[2];
    double I0[4], tr, dm[2], q;
    I0[0] = S0[3] / d0; I0[3] = S0[0] / d0; I0[1] = I0[2] = -S0[1] / d0;
    tr = I0[0] * S1[0] + I0[1] * S1[2] + I0[2] * S1[1] + I0[3] * S1[3];
    dm[0] = m1[0] - m0[0]; dm[1] = m1[1] - m0[1];
    q = dm[0] * (I0[0] * dm[0] + I0[1] * dm[1]) + dm[1] * (I0[2] * dm[0] + I0[3] * dm[1]);
    return 0.5 * (tr + q - 2.0 + log(d0 / d1));
}

/* Train on the set (embed spec or raw x), then mean KL over M test cases
   and the worst mean error in posterior sds. */
static int lg_fit(pt *t, const ppd_dataset *ds, int smooth, const char *spec, double *kl, double *zmax, double *secs) {
    enum { M = 8, NS = 1500 };
    ppd_sbi_desc sd;
    ppd_sbi_model m;
    ppd_sbi_report rep;
    ppd_err e;
    ppd_rng r;
    double A[LG_L * LG_D];
    int k, i, j, kind[LG_D] = { PPD_PRIOR_GAUSSIAN, PPD_PRIOR_GAUSSIAN };
    float th[LG_D], x[LG_L], *smp = (float *)malloc(sizeof(float) * NS * LG_D);
    clock_t c0 = clock();
    memset(&sd, 0, sizeof sd);
    sd.seed = 21; sd.no_encoder = 1; sd.test_frac = -1.0f; sd.prior_kind = kind;
    sd.flow.n_hidden = 32; sd.flow.n_transforms = 2;
    sd.flow_train.lr = 2e-3f; sd.flow_train.batch = 128; sd.flow_train.max_epochs = pt_long ? 200 : (pt_quick ? 8 : 40);
    sd.flow_train.lr_cosine = 1;
    if (spec && !PT_OK(t, ppd_emb_parse(spec, &sd.embed, &e))) { free(smp); return 0; }
    if (!PT_OK(t, ppd_sbi_train(&m, ds, &sd, &rep, &e))) { PT_MSG(t, "%s", e.msg); free(smp); return 0; }
    *secs = (double)(clock() - c0) / CLOCKS_PER_SEC;
    lg_A(A, smooth);
    ppd_rng_seed(&r, 99, 3);
    *kl = 0.0; *zmax = 0.0;
    for (k = 0; k < M; k++) {
        double mu[2], S[4], mh[2] = { 0, 0 }, Sh[4] = { 0, 0, 0, 0 };
        lg_draw(&r, A, th, x);
        lg_post(A, x, mu, S);
        PT_OK(t, ppd_sbi_posterior_sample(&m, x, NS, &r, smp, NULL, NULL, 1, &e));
        for (i = 0; i < NS; i++) for (j = 0; j < 2; j++) mh[j] += (double)smp[i * 2 + j] / NS;
        for (i = 0; i < NS; i++)
            for (j = 0; j < 4; j++) Sh[j] += ((double)smp[i * 2 + j / 2] - mh[j / 2]) * ((double)smp[i * 2 + j % 2] - mh[j % 2]) / (NS - 1);
        *kl += kl2(mh, Sh, mu, S) / M;
        for (j = 0; j < 2; j++) { double z = fabs(mh[j] - mu[j]) / sqrt(S[j * 3]); if (z > *zmax) *zmax = z; }
    }
    PT_MSG(t, "%-14s context %2d: %d epochs, mean KL(sample Gaussian || exact) %.4f, worst mean error %.2f sd (%.1f s cpu)",
           spec ? spec : "raw x", m.c, rep.flow_epochs, *kl, *zmax, *secs);
    ppd_sbi_destroy(&m);
    free(smp);
    return 1;
}

static float *lg_set(int n, int smooth, ppd_dataset *ds) {
    double A[LG_L * LG_D];
    float *th = (float *)malloc(sizeof(float) * n * (LG_D + LG_L)), *x = th + n * LG_D;
    ppd_rng r;
    int i;
    lg_A(A, smooth);
    ppd_rng_seed(&r, 1, 1);
    for (i = 0; i < n; i++) lg_draw(&r, A, th + i * LG_D, x + i * LG_L);
    ds->n = n; ds->d = LG_D; ds->l = LG_L; ds->theta = th; ds->x = x;
    return th;
}

static void test_linear_gaussian(pt *t) {
    int n = pt_long ? 20000 : (pt_quick ? 2000 : 6000), i;
    double A[LG_L * LG_D], kl_e, kl_r, z_e, z_r, s_e, s_r;
    float *th = (float *)malloc(sizeof(float) * n * LG_D), *x = (float *)malloc(sizeof(float) * n * LG_L);
    ppd_rng r;
    ppd_dataset ds;
    lg_A(A, 0);
    ppd_rng_seed(&r, 1, 1);
    for (i = 0; i < n; i++) lg_draw(&r, A, th + i * LG_D, x + i * LG_L);
    ds.n = n; ds.d = LG_D; ds.l = LG_L; ds.theta = th; ds.x = x;
    if (lg_fit(t, &ds, 0, "mlp:32:4", &kl_e, &z_e, &s_e) && lg_fit(t, &ds, 0, NULL, &kl_r, &z_r, &s_r)) {
        /* measured at n = 6000: KL 0.040, worst 0.34 sd (embedding); KL 0.081,
           0.49 sd (raw x). A flow that ignored x would be off by > 1 in KL. */
        if (pt_quick) {   /* the C++ / sanitizer runs: the code paths, a coarse bound (measured KL 0.12; 0.25 on raw x) */
            PT_CHECK(t, kl_e < 0.5);
        } else {
            PT_CHECK(t, kl_e < 0.1);
            PT_CHECK(t, z_e < 0.6);
            PT_CHECK(t, kl_e < 1.25 * kl_r + 0.01);   /* at least as good as the flow on raw x */
        }
    }
    free(th); free(x);
}


/* The CNN on a 1-D signal (smooth templates): the exact posterior again,
   to a looser bound than the MLP's test (max-pooling blurs the bumps). */
static void test_linear_gaussian_cnn(pt *t) {
    ppd_dataset ds;
    double kl, z, secs;
    float *buf = lg_set(pt_long ? 20000 : (pt_quick ? 2000 : 3000), 1, &ds);
    if (lg_fit(t, &ds, 1, "cnn:4,8:4", &kl, &z, &secs)) {
        /* measured at n = 3000: KL 0.106, worst mean error 0.76 sd (mlp:32:4
           on the same set: 0.125; a flow ignoring x: KL > 1.5) */
        PT_CHECK(t, kl < (pt_quick ? 0.8 : 0.2));   /* quick (2000 rows, 8 epochs): 0.345 */
        if (!pt_quick) PT_CHECK(t, z < 1.2);
    }
    free(buf);
}

/* ---- model file, determinism ---- */
enum { RT_D = 2, RT_L = 16 };
static void rt_data(int n, float *th, float *x) {
    ppd_rng r;
    int i, k;
    ppd_rng_seed(&r, 3, 3);
    for (i = 0; i < n; i++) {
        th[i * 2] = (float)ppd_rng_normal(&r); th[i * 2 + 1] = (float)ppd_rng_normal(&r);
        for (k = 0; k < RT_L; k++) x[i * RT_L + k] = th[i * 2 + (k & 1)] * (float)(k % 5) + 0.5f * (float)ppd_rng_normal(&r);
    }
}
static int rt_train(pt *t, const char *spec, int n, const float *th, const float *x, int threads, ppd_sbi_model *m) {
    ppd_sbi_desc sd;
    ppd_dataset ds;
    ppd_err e;
    int kind[2] = { PPD_PRIOR_GAUSSIAN, PPD_PRIOR_GAUSSIAN };
    memset(&sd, 0, sizeof sd);
    sd.seed = 5; sd.no_encoder = 1; sd.prior_kind = kind; sd.n_threads = threads;
    sd.flow.n_hidden = 16; sd.flow.n_transforms = 2; sd.n_flows = 1;
    sd.flow_train.max_epochs = 3; sd.flow_train.batch = 64;
    if (spec && !PT_OK(t, ppd_emb_parse(spec, &sd.embed, &e))) return 0;
    ds.n = n; ds.d = RT_D; ds.l = RT_L; ds.theta = th; ds.x = x;
    if (!PT_OK(t, ppd_sbi_train(m, &ds, &sd, NULL, &e))) { PT_MSG(t, "%s: %s", spec ? spec : "raw", e.msg); return 0; }
    return 1;
}
static int rt_bytes(const ppd_sbi_model *m, ppd_buf *b) {
    memset(b, 0, sizeof *b);
    return ppd_sbi_serialize(m, b) == PPD_OK && !b->failed;
}
static int rt_same(const ppd_sbi_model *a, const ppd_sbi_model *b) {
    ppd_buf x, y;
    int same = rt_bytes(a, &x) && rt_bytes(b, &y) && x.len == y.len && !memcmp(x.data, y.data, x.len);
    ppd_buf_free(&x); ppd_buf_free(&y);
    return same;
}

static void rt_case(pt *t, const char *spec, const char *dir, int n, const float *th, const float *x) {
    ppd_sbi_model m, m2, m3;
    ppd_err e;
    ppd_rng r1, r2;
    ppd_buf b;
    char path[512];
    float s1[50 * RT_D], s2[50 * RT_D], l1[50], l2[50], mp1[RT_D], mp2[RT_D];
    if (!rt_train(t, spec, n, th, x, 1, &m)) return;
    PT_CHECK(t, m.has_embed == (spec != NULL) && m.has_encoder == 0);
    snprintf(path, sizeof path, "%s/m.ppd", dir);
    PT_OK(t, ppd_sbi_save(&m, path, &e));
    if (PT_OK(t, ppd_sbi_load(&m2, path, NULL, &e))) {
        PT_CHECK(t, rt_same(&m, &m2));                           /* every byte of the model */
        ppd_rng_seed(&r1, 8, 0); ppd_rng_seed(&r2, 8, 0);
        PT_OK(t, ppd_sbi_posterior_sample(&m, x, 50, &r1, s1, l1, NULL, 1, &e));
        PT_OK(t, ppd_sbi_posterior_sample(&m2, x, 50, &r2, s2, l2, NULL, 1, &e));
        PT_CHECK(t, !memcmp(s1, s2, sizeof s1) && !memcmp(l1, l2, sizeof l1));
        PT_OK(t, ppd_sbi_log_prob(&m2, x + RT_L, 50, s1, l2, 1, &e));
        PT_OK(t, ppd_sbi_log_prob(&m, x + RT_L, 50, s1, l1, 1, &e));
        PT_CHECK(t, !memcmp(l1, l2, sizeof l1));
        ppd_rng_seed(&r1, 9, 0); ppd_rng_seed(&r2, 9, 0);
        PT_OK(t, ppd_sbi_map(&m, x, 200, 3, &r1, mp1, NULL, 1, &e));
        PT_OK(t, ppd_sbi_map(&m2, x, 200, 3, &r2, mp2, NULL, 1, &e));
        PT_CHECK(t, !memcmp(mp1, mp2, sizeof mp1));
        ppd_sbi_destroy(&m2);
    }
    /* file version: 2 with an embedding net (an old reader, max 1, refuses
       it cleanly), 1 without (old readers still read it) */
    memset(&b, 0, sizeof b);
    PT_EQ_STATUS(t, ppd_io_load_blob(path, "MODL", 1, NULL, &b, &e), spec ? PPD_ERR_VERSION : PPD_OK);
    ppd_buf_free(&b);
    /* same seed and threads -> same bits; 2 threads too */
    if (rt_train(t, spec, n, th, x, 1, &m2)) { PT_CHECK(t, rt_same(&m, &m2)); ppd_sbi_destroy(&m2); }
    if (rt_train(t, spec, n, th, x, 2, &m2)) {
        if (rt_train(t, spec, n, th, x, 2, &m3)) { PT_CHECK(t, rt_same(&m2, &m3)); ppd_sbi_destroy(&m3); }
        ppd_sbi_destroy(&m2);
    }
    ppd_sbi_destroy(&m);
}

/* The step-by-step front door (split, then step 4 with desc.embed) gives
   the model ppd_sbi_train gives, byte for byte. */
static void rt_steps(pt *t, int n, const float *th, const float *x) {
    ppd_sbi_desc sd;
    ppd_sbi_model m, m2;
    ppd_sbi_rows rows;
    ppd_dataset ds;
    ppd_err e;
    int kind[2] = { PPD_PRIOR_GAUSSIAN, PPD_PRIOR_GAUSSIAN };
    if (!rt_train(t, "mlp:8,8:3", n, th, x, 1, &m)) return;
    memset(&sd, 0, sizeof sd);   /* as rt_train */
    sd.seed = 5; sd.no_encoder = 1; sd.prior_kind = kind; sd.n_threads = 1;
    sd.flow.n_hidden = 16; sd.flow.n_transforms = 2; sd.n_flows = 1;
    sd.flow_train.max_epochs = 3; sd.flow_train.batch = 64;
    PT_OK(t, ppd_emb_parse("mlp:8,8:3", &sd.embed, &e));
    ds.n = n; ds.d = RT_D; ds.l = RT_L; ds.theta = th; ds.x = x;
    if (PT_OK(t, ppd_sbi_split(&m2, &ds, &sd, &rows, NULL, &e))) {
        PT_CHECK(t, m2.c == 3);
        if (PT_OK(t, ppd_sbi_train_flow(&m2, &rows, NULL, &sd, NULL, &e))) PT_CHECK(t, m2.has_embed && rt_same(&m, &m2));
        else PT_MSG(t, "%s", e.msg);
        ppd_sbi_rows_free(&rows);
        ppd_sbi_destroy(&m2);
    }
    ppd_sbi_destroy(&m);
}

/* Checkpoint / resume: stopped after 2 epochs, resumed twice (the second
   time from a finished state), the model equals the uninterrupted one byte
   for byte; a checkpoint of another kind of run is refused. */
static void rt_resume(pt *t, const char *dir, int n, const float *th, const float *x) {
    ppd_sbi_desc sd;
    ppd_sbi_model m, m2;
    ppd_dataset ds;
    ppd_err e;
    char ck[256];
    int kind[2] = { PPD_PRIOR_GAUSSIAN, PPD_PRIOR_GAUSSIAN }, k;
    memset(&sd, 0, sizeof sd);
    sd.seed = 6; sd.no_encoder = 1; sd.prior_kind = kind;
    sd.flow.n_hidden = 16; sd.flow.n_transforms = 2; sd.n_flows = 1;
    sd.flow_train.max_epochs = 5; sd.flow_train.batch = 64;
    PT_OK(t, ppd_emb_parse("cnn:3:3", &sd.embed, &e));
    ds.n = n; ds.d = RT_D; ds.l = RT_L; ds.theta = th; ds.x = x;
    if (!PT_OK(t, ppd_sbi_train(&m, &ds, &sd, NULL, &e))) return;
    snprintf(ck, sizeof ck, "%s/run.ckpt", dir);
    remove(ck);
    sd.checkpoint = ck; sd.resume = 1; sd.stop_after_epochs = 2;
    PT_EQ_STATUS(t, ppd_sbi_train(&m2, &ds, &sd, NULL, &e), PPD_ERR_MAX_STEPS);
    PT_EQ_STATUS(t, ppd_sbi_train(&m2, &ds, &sd, NULL, &e), PPD_ERR_MAX_STEPS);   /* epochs 3-4 */
    for (k = 0; k < 2; k++)   /* epoch 5 of 5; then from the finished state */
        if (PT_OK(t, ppd_sbi_train(&m2, &ds, &sd, NULL, &e))) { PT_CHECK(t, rt_same(&m, &m2)); ppd_sbi_destroy(&m2); }
    /* the same checkpoint for a run without the net: refused, and the reverse */
    memset(&sd.embed, 0, sizeof sd.embed);
    PT_EQ_STATUS(t, ppd_sbi_train(&m2, &ds, &sd, NULL, &e), PPD_ERR_INVALID_ARG);
    sd.stop_after_epochs = 1; sd.resume = 0;
    PT_EQ_STATUS(t, ppd_sbi_train(&m2, &ds, &sd, NULL, &e), PPD_ERR_MAX_STEPS);   /* a flow-only checkpoint */
    PT_OK(t, ppd_emb_parse("cnn:3:3", &sd.embed, &e));
    sd.resume = 1;
    PT_EQ_STATUS(t, ppd_sbi_train(&m2, &ds, &sd, NULL, &e), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, strstr(e.msg, "embedding") != NULL);
    remove(ck);
    ppd_sbi_destroy(&m);
}

static void test_roundtrip(pt *t) {
    enum { N = 400 };
    float *th = (float *)malloc(sizeof(float) * N * RT_D), *x = (float *)malloc(sizeof(float) * N * RT_L);
    char dir[64], cmd[128];
    snprintf(dir, sizeof dir, "/tmp/ppdsbi_test_emb_XXXXXX");
    if (!PT_CHECK(t, mkdtemp(dir) != NULL)) { free(th); free(x); return; }
    rt_data(N, th, x);
    rt_case(t, "mlp:8,8:3", dir, N, th, x);
    rt_case(t, "cnn:3,4:3", dir, N, th, x);
    rt_case(t, NULL, dir, N, th, x);
    rt_steps(t, N, th, x);
    rt_resume(t, dir, N, th, x);
    snprintf(cmd, sizeof cmd, "rm -rf %s", dir);
    em_run(cmd);
    free(th); free(x);
}

/* ---- bad input ---- */
static void test_bad(pt *t) {
    static const char *const bad[] = { "", "mlp", "mlp:", "mlp:0", "mlp:64,", "mlp:64:0", "mlp:64:", "rnn:3", "mlp:64x",
                                       "mlp:-4", "mlp:1,2,3,4,5,6,7,8,9", "cnn:99999", "mlp:8:5000", "MLP:8" };
    ppd_emb_desc d;
    ppd_emb em;
    ppd_flow f;
    ppd_err e;
    ppd_rng r;
    size_t i;
    float th[20 * 2], x[20 * 16];
    for (i = 0; i < sizeof bad / sizeof *bad; i++) {
        e.msg[0] = '\0';
        PT_EQ_STATUS(t, ppd_emb_parse(bad[i], &d, &e), PPD_ERR_INVALID_ARG);
        PT_CHECK(t, strstr(e.msg, "embedding") != NULL);
    }
    PT_EQ_STATUS(t, ppd_emb_parse(NULL, &d, &e), PPD_ERR_INVALID_ARG);
    PT_OK(t, ppd_emb_parse("mlp:64,32", &d, &e));
    PT_CHECK(t, d.kind == PPD_EMB_MLP && d.n_layers == 2 && d.width[0] == 64 && d.width[1] == 32 && d.n_out == 0);
    PT_OK(t, ppd_emb_parse("cnn:8,16:6", &d, &e));
    PT_CHECK(t, d.kind == PPD_EMB_CNN && d.n_layers == 2 && d.width[1] == 16 && d.n_out == 6);
    /* 16 bins halve to 1 after four conv+pool blocks: a fifth cannot pool */
    PT_OK(t, ppd_emb_parse("cnn:2,2,2,2,2:3", &d, &e));
    d.n_in = 16;
    ppd_rng_seed(&r, 1, 0);
    PT_EQ_STATUS(t, ppd_emb_create(&em, &d, &r, &e), PPD_ERR_SHAPE);
    d.n_in = 0;
    PT_EQ_STATUS(t, ppd_emb_create(&em, &d, &r, &e), PPD_ERR_INVALID_ARG);
    /* a flow whose context does not match the net; non-finite rows */
    PT_OK(t, ppd_emb_parse("mlp:4:3", &d, &e));
    d.n_in = 16;
    if (!PT_OK(t, ppd_emb_create(&em, &d, &r, &e))) return;
    rt_data(20, th, x);
    if (PT_CHECK(t, em_flow(&f, 2, 4, 1, &e))) {
        PT_EQ_STATUS(t, ppd_emb_flow_fit(&em, &f, NULL, 20, th, x, NULL, &e), PPD_ERR_SHAPE);
        ppd_flow_destroy(&f);
    }
    if (PT_CHECK(t, em_flow(&f, 2, 3, 1, &e))) {
        x[7] = NAN;
        PT_EQ_STATUS(t, ppd_emb_flow_fit(&em, &f, NULL, 20, th, x, NULL, &e), PPD_ERR_NOT_FINITE);
        PT_CHECK(t, strstr(e.msg, "row 0") != NULL);
        ppd_flow_destroy(&f);
    }
    ppd_emb_destroy(&em);
    {   /* the front door refuses what the joint trainer does not do */
        ppd_sbi_desc sd;
        ppd_sbi_model m;
        ppd_dataset ds;
        float th2[200 * 2], x2[200 * 16];
        int kind[2] = { PPD_PRIOR_GAUSSIAN, PPD_PRIOR_GAUSSIAN };
        rt_data(200, th2, x2);
        ds.n = 200; ds.d = 2; ds.l = 16; ds.theta = th2; ds.x = x2;
        memset(&sd, 0, sizeof sd);
        sd.prior_kind = kind; sd.ctx_noise = 0.1f;
        PT_OK(t, ppd_emb_parse("mlp:4", &sd.embed, &e));
        PT_EQ_STATUS(t, ppd_sbi_train(&m, &ds, &sd, NULL, &e), PPD_ERR_INVALID_ARG);
        PT_CHECK(t, strstr(e.msg, "ctx_noise") != NULL);
    }
}

/* ---- the CLI ---- */
static void test_cli(pt *t) {
    enum { N = 300 };
    float th[N * RT_D], x[N * RT_L];
    size_t shp[2];
    char dir[64], path[256], cmd[1024];
    FILE *fp;
    snprintf(dir, sizeof dir, "/tmp/ppdsbi_test_emb_XXXXXX");
    if (!PT_CHECK(t, mkdtemp(dir) != NULL)) return;
    rt_data(N, th, x);
    shp[0] = N; shp[1] = RT_D;
    snprintf(path, sizeof path, "%s/theta.npy", dir); PT_OK(t, ppd_npy_save(path, th, 2, shp, NULL));
    shp[1] = RT_L;
    snprintf(path, sizeof path, "%s/x.npy", dir); PT_OK(t, ppd_npy_save(path, x, 2, shp, NULL));
    shp[0] = 1;
    snprintf(path, sizeof path, "%s/xo.npy", dir); PT_OK(t, ppd_npy_save(path, x, 2, shp, NULL));
    /* a bad spec: usage error naming the option */
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/m.ppd --prior gaussian --embed mlp:0 > %s/log 2>&1", dir, dir, dir);
    PT_CHECK(t, em_run(cmd) == 1);
    snprintf(path, sizeof path, "%s/log", dir);
    if ((fp = fopen(path, "rb")) != NULL) {
        char buf[4096];
        size_t nr = fread(buf, 1, sizeof buf - 1, fp);
        buf[nr] = '\0';
        fclose(fp);
        PT_CHECK(t, strstr(buf, "--embed") != NULL && strstr(buf, "width 0") != NULL);
    } else PT_CHECK(t, 0 && "no log");
    /* too many pooling layers for 16 bins, and --ctx-noise: bad input (2) */
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/m.ppd --prior gaussian --embed cnn:2,2,2,2,2 > /dev/null 2>&1", dir, dir);
    PT_CHECK(t, em_run(cmd) == 2);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/m.ppd --prior gaussian --embed mlp:8 --ctx-noise 0.1 > /dev/null 2>&1", dir, dir);
    PT_CHECK(t, em_run(cmd) == 2);
    /* a good one, then the posterior through the saved net */
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/m.ppd --prior gaussian --embed mlp:8,8:3 --max-epochs-flow 2 --hidden 16 > %s/log 2>&1", dir, dir, dir);
    PT_CHECK(t, em_run(cmd) == 0);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi posterior --model %s/m.ppd --x %s/xo.npy --out %s/s.npy -n 100 > /dev/null 2>&1", dir, dir, dir);
    PT_CHECK(t, em_run(cmd) == 0);
    PT_CHECK(t, em_run("./build/ppdsbi train --help 2>&1 | grep -q 'embed mlp:64,64'") == 0);
    snprintf(cmd, sizeof cmd, "rm -rf %s", dir);
    em_run(cmd);
}


/* Old files: the committed model seeds of the fuzz corpus are a version-1
   model payload (with a version-1 flow) from before the embedding nets;
   the version-2 seeds hold an MLP / CNN net. All load and answer log_prob. */
static void test_old_files(pt *t) {
    static const char *const names[] = { "sbi_no_encoder", "sbi_encoder", "sbi_embed_mlp", "sbi_embed_cnn" };
    int k;
    for (k = 0; k < 4; k++) {
        char path[256];
        void *data = NULL;
        size_t len = 0;
        ppd_err e;
        snprintf(path, sizeof path, "tests/fuzz/corpus_model/%s", names[k]);
        if (!PT_OK(t, ppd_io_read_file(path, &data, &len, NULL, &e))) { PT_MSG(t, "%s", e.msg); continue; }
        if (PT_CHECK(t, len > 12 && ((unsigned char *)data)[0] == 2)) {
            ppd_rd r;
            ppd_sbi_model m;
            uint32_t ver;
            memset(&r, 0, sizeof r);
            r.p = (const unsigned char *)data + 1; r.len = len - 1;
            memcpy(&ver, r.p + 4, 4);   /* after "SBIM" (little-endian hosts) */
            PT_CHECK(t, ver == (k < 2 ? 1u : 2u));
            if (PT_OK(t, ppd_sbi_deserialize(&m, &r, NULL, &e))) {
                float x[64], th[2] = { 0.5f, 0.5f }, lp = 0.0f;
                int j;
                PT_CHECK(t, m.has_embed == (k >= 2) && m.has_encoder == (k == 1) && m.l <= 64);
                for (j = 0; j < m.l && j < 64; j++) x[j] = 1.0f + 0.5f * (float)j / (float)m.l;
                PT_OK(t, ppd_sbi_log_prob(&m, x, 1, th, &lp, 1, &e));
                PT_CHECK(t, isfinite(lp));
                ppd_sbi_destroy(&m);
            } else PT_MSG(t, "%s: %s", names[k], e.msg);
        }
        if (k == 2 && len > 12) {
            /* every truncation is refused, and flipped bytes never crash (ASan run) */
            size_t cut, bad = 0, q;
            ppd_rng rr;
            unsigned char *cp = (unsigned char *)malloc(len);
            for (cut = 1; cut < len; cut++) {
                ppd_rd r;
                ppd_sbi_model m;
                memset(&r, 0, sizeof r);
                r.p = (const unsigned char *)data + 1; r.len = cut - 1;
                if (ppd_sbi_deserialize(&m, &r, NULL, &e) == PPD_OK) { bad++; ppd_sbi_destroy(&m); }
            }
            PT_CHECK(t, bad == 0);
            ppd_rng_seed(&rr, 4, 4);
            for (q = 0; cp && q < 300; q++) {
                ppd_rd r;
                ppd_sbi_model m;
                memcpy(cp, data, len);
                cp[1 + ppd_rng_below(&rr, len - 1)] ^= (unsigned char)(1u << ppd_rng_below(&rr, 8));
                memset(&r, 0, sizeof r);
                r.p = cp + 1; r.len = len - 1;
                if (ppd_sbi_deserialize(&m, &r, NULL, &e) == PPD_OK) ppd_sbi_destroy(&m);
            }
            free(cp);
        }
        ppd_free(NULL, data);
    }
}

const pt_case pt_suite_emb[] = {
    { "ctx_grad_fd", test_ctx_grad_fd },
    { "joint_grad_fd", test_joint_grad_fd },
    { "linear_gaussian", test_linear_gaussian },
    { "linear_gaussian_cnn", test_linear_gaussian_cnn },
    { "roundtrip", test_roundtrip },
    { "old_files", test_old_files },
    { "bad", test_bad },
    { "cli", test_cli },
    { 0, 0 }
};

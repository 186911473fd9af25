/* Flow invariants (ml.md §8 items 4-11, 14-16): masks, autoregressive
   Jacobian, context reach, invertibility, log-det vs numerical Jacobian,
   normalisation on a grid, sampling vs density, truncation, FD gradients,
   serialisation, bit-for-bit resume, NaN detection. */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L   /* mkdtemp (the CLI test) */
#endif
#include <stdlib.h>
#include "pt.h"
#include "../ppdsbi.h"

static int g_kind = PPD_FLOW_MAF;   /* mkflow's transform: the nsf_* cases rerun MAF tests on the spline */

static ppd_status mkflow(ppd_flow *f, int d, int c, int nt, int h, int nl, int paper, uint64_t seed) {
    ppd_flow_desc fd;
    memset(&fd, 0, sizeof fd);
    fd.d = d; fd.c = c; fd.n_transforms = nt; fd.n_hidden = h; fd.n_layers = nl;
    fd.paper_exact = paper; fd.seed = seed; fd.kind = g_kind;
    return ppd_flow_create(f, &fd, NULL);
}

/* Random weights of a larger spread than the init (so the tests see strongly
   nonlinear maps), masked entries kept at zero, and random z-score stats. */
static void scramble(ppd_flow *f, uint64_t seed, float amp) {
    ppd_rng r;
    size_t i;
    int j;
    ppd_rng_seed(&r, seed, 1);
    for (i = 0; i < f->n_params; i++)
        if (f->params[i] != 0.0f) f->params[i] *= 1.0f + amp * (float)ppd_rng_normal(&r);
    for (j = 0; j < f->d; j++) { f->theta_mean[j] = (float)ppd_rng_normal(&r); f->theta_std[j] = 0.5f + (float)ppd_rng_uniform(&r); }
    for (j = 0; j < f->c; j++) { f->ctx_mean[j] = (float)ppd_rng_normal(&r); f->ctx_std[j] = 0.5f + (float)ppd_rng_uniform(&r); }
}

static void fill_normal(float *x, size_t n, uint64_t seed) {
    ppd_rng r;
    size_t i;
    ppd_rng_seed(&r, seed, 2);
    for (i = 0; i < n; i++) x[i] = (float)ppd_rng_normal(&r);
}

static void test_masks(pt *t) {
    ppd_flow f;
    long a, b, c;
    int k, ok = 1;
    PT_OK(t, mkflow(&f, 9, 9, 3, 80, 2, 1, 1));
    ppd_flow_mask_counts(&f, &a, &b, &c);
    PT_CHECK(t, a == 360 && b == 3600 && c == 720);
    PT_CHECK(t, f.n_params == 48054u);          /* sbi's 3 x 16,018 */
    for (k = 0; k < 80; k++) ok &= f.deg[k] >= 1 && f.deg[k] <= 8;
    PT_CHECK(t, ok);
    ppd_flow_destroy(&f);
    PT_OK(t, mkflow(&f, 9, 9, 3, 80, 2, 0, 1));
    ok = 1;
    for (k = 0; k < 80; k++) ok &= f.deg[k] >= 0 && f.deg[k] <= 8;
    PT_CHECK(t, ok && f.deg[0] == 0);
    PT_CHECK(t, f.len_out[0] > 0);                /* feature 1 sees degree-0 units */
    ppd_flow_destroy(&f);
}

/* One block, no permutation confusion: perturb input j hard; un-permuted
   outputs i < j bitwise equal, some output i >= j changes. */
static void test_autoregressive(pt *t) {
    ppd_flow f;
    enum { D = 6, C = 3 };
    float th[D], th2[D], cx[C], z[D], z2[D], zb[D], zb2[D];
    int j, i, paper;
    for (paper = 0; paper <= 1; paper++) {
        PT_OK(t, mkflow(&f, D, C, 1, 24, 2, paper, 3 + paper));
        scramble(&f, 9, 0.5f);
        fill_normal(th, D, 4); fill_normal(cx, C, 5);
        PT_OK(t, ppd_flow_forward(&f, 1, th, cx, z, NULL, NULL));
        for (i = 0; i < D; i++) zb[f.perm[i]] = z[i];
        for (j = 0; j < D; j++) {
            int lower_same = 1, upper_changed = 1;
            memcpy(th2, th, sizeof th);
            th2[j] += 3.0f;
            PT_OK(t, ppd_flow_forward(&f, 1, th2, cx, z2, NULL, NULL));
            for (i = 0; i < D; i++) zb2[f.perm[i]] = z2[i];
            for (i = 0; i < j; i++) lower_same &= zb[i] == zb2[i];
            for (i = j; i < D; i++) upper_changed &= zb[i] != zb2[i];   /* no over-masking */
            PT_CHECK(t, lower_same);
            PT_CHECK(t, upper_changed);
        }
        /* context reach of feature 1: fixed build depends on c, paper_exact does not */
        {
            float cx2[C];
            memcpy(cx2, cx, sizeof cx);
            cx2[0] += 1.0f; cx2[2] -= 1.0f;
            PT_OK(t, ppd_flow_forward(&f, 1, th, cx2, z2, NULL, NULL));
            for (i = 0; i < D; i++) zb2[f.perm[i]] = z2[i];
            if (paper) PT_CHECK(t, zb2[0] == zb[0]);
            else PT_CHECK(t, zb2[0] != zb[0]);
        }
        ppd_flow_destroy(&f);
    }
}

static void test_invertible(pt *t) {
    enum { N = 300, D = 7, C = 4 };
    ppd_flow f;
    static float th[N * D], cx[N * C], z[N * D], th2[N * D], z2[N * D], ldf[N], ldi[N];
    int i, paper;
    for (paper = 0; paper <= 1; paper++) {
        double e1 = 0, e2 = 0, e3 = 0;
        PT_OK(t, mkflow(&f, D, C, 3, 40, 2, paper, 11));
        scramble(&f, 12, 0.3f);
        fill_normal(th, N * D, 13); fill_normal(cx, N * C, 14);
        for (i = 0; i < N * D; i++) th[i] = th[i] * f.theta_std[i % D] + f.theta_mean[i % D];
        PT_OK(t, ppd_flow_forward(&f, N, th, cx, z, ldf, NULL));
        PT_OK(t, ppd_flow_inverse(&f, N, z, cx, th2, ldi, NULL));
        for (i = 0; i < N * D; i++) { double r = fabs(th2[i] - th[i]) / (1.0 + fabs(th[i])); if (r > e1) e1 = r; }
        for (i = 0; i < N; i++) { double r = fabs(ldf[i] + ldi[i]); if (r > e3) e3 = r; }
        fill_normal(z, N * D, 15);
        PT_OK(t, ppd_flow_inverse(&f, N, z, cx, th2, NULL, NULL));
        PT_OK(t, ppd_flow_forward(&f, N, th2, cx, z2, NULL, NULL));
        for (i = 0; i < N * D; i++) { double r = fabs(z2[i] - z[i]) / (1.0 + fabs(z[i])); if (r > e2) e2 = r; }
        PT_MSG(t, "paper_exact %d: max rel err inv(fwd) %.2e, fwd(inv) %.2e, |logdet_f + logdet_i| %.2e", paper, e1, e2, e3);
        PT_CHECK(t, e1 < 1e-5);
        PT_CHECK(t, e2 < 1e-5);
        PT_CHECK(t, e3 < 1e-4);
        ppd_flow_destroy(&f);
    }
}

/* log|det dz/dtheta| against a central-difference Jacobian (LU in double). */
static double logabsdet(double *a, int n) {
    int i, j, k;
    double s = 0.0;
    for (k = 0; k < n; k++) {
        int p = k;
        for (i = k + 1; i < n; i++) if (fabs(a[i * n + k]) > fabs(a[p * n + k])) p = i;
        if (p != k) for (j = 0; j < n; j++) { double tmp = a[k * n + j]; a[k * n + j] = a[p * n + j]; a[p * n + j] = tmp; }
        if (a[k * n + k] == 0.0) return -HUGE_VAL;
        s += log(fabs(a[k * n + k]));
        for (i = k + 1; i < n; i++) {
            double m = a[i * n + k] / a[k * n + k];
            for (j = k; j < n; j++) a[i * n + j] -= m * a[k * n + j];
        }
    }
    return s;
}

static void test_logdet(pt *t) {
    enum { D = 5, C = 3 };
    ppd_flow f;
    float th[D], cx[C], zp[D], zm[D], ld, tp[D];
    double J[D * D];
    int i, j, rep;
    PT_OK(t, mkflow(&f, D, C, 3, 30, 2, 0, 21));
    scramble(&f, 22, 0.3f);
    for (rep = 0; rep < 4; rep++) {
        double h = 2e-3, num;
        fill_normal(th, D, 30 + rep); fill_normal(cx, C, 40 + rep);
        PT_OK(t, ppd_flow_forward(&f, 1, th, cx, zp, &ld, NULL));
        for (j = 0; j < D; j++) {
            memcpy(tp, th, sizeof th); tp[j] += (float)h;
            ppd_flow_forward(&f, 1, tp, cx, zp, NULL, NULL);
            memcpy(tp, th, sizeof th); tp[j] -= (float)h;
            ppd_flow_forward(&f, 1, tp, cx, zm, NULL, NULL);
            for (i = 0; i < D; i++) J[i * D + j] = ((double)zp[i] - (double)zm[i]) / (2.0 * h);
        }
        num = logabsdet(J, D);
        PT_NEAR(t, ld, num, 0.0, 5e-3);
    }
    ppd_flow_destroy(&f);
}

/* 2-D density with random weights integrates to 1 on a grid; sample moments
   match the grid moments (samples use the inverse, density the forward). */
static void test_normalised(pt *t) {
    enum { G = 401 };
    ppd_flow f;
    float cx[1] = { 0.7f };
    float *pts = (float *)malloc(sizeof(float) * G * G * 2), *lp = (float *)malloc(sizeof(float) * G * G);
    float *smp;
    double lo = -16, hi = 16, dx = (hi - lo) / (G - 1), mass = 0, m0 = 0, m1 = 0, s0 = 0, s1 = 0;
    int i, j, ns = pt_quick ? 4000 : 40000;
    ppd_rng r;
    PT_OK(t, mkflow(&f, 2, 1, 3, 32, 2, 0, 31));
    scramble(&f, 32, 0.3f);
    f.theta_mean[0] = 0.3f; f.theta_mean[1] = -0.2f; f.theta_std[0] = 1.1f; f.theta_std[1] = 0.8f;
    for (i = 0; i < G; i++) for (j = 0; j < G; j++) { pts[2 * (i * G + j)] = (float)(lo + i * dx); pts[2 * (i * G + j) + 1] = (float)(lo + j * dx); }
    PT_OK(t, ppd_flow_log_prob1(&f, G * G, pts, cx, lp, 1, NULL));
    for (i = 0; i < G * G; i++) {
        double p = exp((double)lp[i]) * dx * dx;
        mass += p; m0 += p * (double)pts[2 * i]; m1 += p * (double)pts[2 * i + 1];
    }
    PT_MSG(t, "grid mass %.5f", mass);
    PT_NEAR(t, mass, 1.0, 0.0, 0.01);
    smp = (float *)malloc(sizeof(float) * ns * 2);
    ppd_rng_seed(&r, 5, 0);
    PT_OK(t, ppd_flow_sample(&f, cx, ns, &r, NULL, smp, NULL, NULL, 1, NULL));
    for (i = 0; i < ns; i++) { s0 += (double)smp[2 * i]; s1 += (double)smp[2 * i + 1]; }
    s0 /= ns; s1 /= ns;
    {
        double v0 = 0;
        for (i = 0; i < G * G; i++) { double p = exp((double)lp[i]) * dx * dx; v0 += p * ((double)pts[2 * i] - m0) * ((double)pts[2 * i] - m0); }
        PT_MSG(t, "mean grid (%.4f, %.4f) samples (%.4f, %.4f), sd0 %.3f", m0, m1, s0, s1, sqrt(v0));
        PT_NEAR(t, s0, m0, 0.0, 5.0 * sqrt(v0 / ns) + 1e-3);
        PT_NEAR(t, s1, m1, 0.0, 5.0 * sqrt(v0 / ns) * 3 + 1e-3);
    }
    free(pts); free(lp); free(smp);
    ppd_flow_destroy(&f);
}

/* Box truncation: nothing leaves the box; acceptance = q-mass of the box. */
static void test_truncation(pt *t) {
    enum { G = 301 };
    ppd_flow f;
    float cx[1] = { -0.3f }, *smp, *pts, *lp;
    double lo[2] = { -0.5, -1.0 }, hi[2] = { 1.5, 0.5 }, mass = 0, dx, dy;
    ppd_flow_support sup;
    ppd_flow_sample_info info;
    ppd_rng r;
    int i, j, ns = pt_quick ? 2000 : 20000, ok = 1;
    PT_OK(t, mkflow(&f, 2, 1, 2, 16, 1, 0, 41));
    scramble(&f, 42, 0.2f);
    f.theta_mean[0] = f.theta_mean[1] = 0.0f; f.theta_std[0] = f.theta_std[1] = 1.0f;
    memset(&sup, 0, sizeof sup);
    sup.lo = lo; sup.hi = hi;
    smp = (float *)malloc(sizeof(float) * ns * 2);
    ppd_rng_seed(&r, 6, 0);
    PT_OK(t, ppd_flow_sample(&f, cx, ns, &r, &sup, smp, NULL, &info, 2, NULL));
    for (i = 0; i < ns; i++) ok &= (double)smp[2 * i] >= lo[0] && (double)smp[2 * i] <= hi[0] && (double)smp[2 * i + 1] >= lo[1] && (double)smp[2 * i + 1] <= hi[1];
    PT_CHECK(t, ok);
    pts = (float *)malloc(sizeof(float) * G * G * 2); lp = (float *)malloc(sizeof(float) * G * G);
    dx = (hi[0] - lo[0]) / G; dy = (hi[1] - lo[1]) / G;
    for (i = 0; i < G; i++) for (j = 0; j < G; j++) { pts[2 * (i * G + j)] = (float)(lo[0] + (i + 0.5) * dx); pts[2 * (i * G + j) + 1] = (float)(lo[1] + (j + 0.5) * dy); }
    PT_OK(t, ppd_flow_log_prob1(&f, G * G, pts, cx, lp, 1, NULL));
    for (i = 0; i < G * G; i++) mass += exp((double)lp[i]) * dx * dy;
    PT_MSG(t, "acceptance %.4f (%ld draws), box mass %.4f", info.acceptance, info.drawn, mass);
    PT_CHECK(t, info.accepted == ns);
    PT_NEAR(t, info.acceptance, mass, 0.0, 3.0 * sqrt(mass * (1 - mass) / (double)info.drawn) + 2e-3);
    /* a budget too small for the request -> clear status, not a hang */
    sup.max_draws = 10;
    PT_EQ_STATUS(t, ppd_flow_sample(&f, cx, 1000, &r, &sup, smp, NULL, &info, 1, NULL), PPD_ERR_OUT_OF_PRIOR);
    free(smp); free(pts); free(lp);
    ppd_flow_destroy(&f);
}

/* Analytic gradient of the mean NLL (all weights, and d log q / d theta) vs
   central differences, float32: h = 1e-2, tol 2e-3 + 3e-2 |g| (rounding
   noise of a float loss ~1e-6 / 2h ~ 1e-4). */
static void test_grad_fd(pt *t) {
    enum { N = 5, D = 3, C = 2 };
    ppd_flow f;
    float th[N * D], cx[N * C], loss, lp, lpp, lpm, dlp[N * D], lpv[N];
    float *g;
    size_t i;
    int checked = 0, bad = 0, paper;
    /* The spline's log-slope has a kink at every knot (g'' jumps there), so
       a step that straddles a knot measures the mean of two one-sided
       derivatives: NSF needs the smaller step (float noise ~6e-5 |loss|). */
    float fdh = g_kind == PPD_FLOW_NSF ? 1e-3f : 1e-2f;
    for (paper = 0; paper <= 1; paper++) {
        PT_OK(t, mkflow(&f, D, C, 2, 8, 1, paper, 51));
        scramble(&f, 52, 0.5f);
        fill_normal(th, N * D, 53); fill_normal(cx, N * C, 54);
        PT_OK(t, ppd_flow_loss_grad(&f, N, th, cx, &loss, 1, NULL));
        g = (float *)malloc(sizeof(float) * f.n_params);
        memcpy(g, f.grads, sizeof(float) * f.n_params);
        for (i = 0; i < f.n_params; i++) {
            float p0 = f.params[i], h = fdh, fp, fm, fd;
            if (p0 == 0.0f) { if (g[i] != 0.0f) bad++; continue; }   /* masked: zero gradient */
            f.params[i] = p0 + h; ppd_flow_loss_grad(&f, N, th, cx, &fp, 1, NULL);
            f.params[i] = p0 - h; ppd_flow_loss_grad(&f, N, th, cx, &fm, 1, NULL);
            f.params[i] = p0;
            fd = (fp - fm) / (2 * h);
            checked++;
            if (fabs(fd - g[i]) > 2e-3 + 3e-2 * fabs(fd)) {
                if (bad < 5) PT_MSG(t, "param %lu: analytic %.6f fd %.6f", (unsigned long)i, (double)g[i], (double)fd);
                bad++;
            }
        }
        /* d log q / d theta with one shared context */
        PT_OK(t, ppd_flow_grad_theta(&f, N, th, cx, lpv, dlp, NULL));
        for (i = 0; i < N * D; i++) {
            float th0 = th[i], h = fdh, fd;
            int row = (int)(i / D);
            ppd_flow_log_prob1(&f, 1, th + row * D, cx, &lp, 1, NULL);
            th[i] = th0 + h; ppd_flow_log_prob1(&f, 1, th + row * D, cx, &lpp, 1, NULL);
            th[i] = th0 - h; ppd_flow_log_prob1(&f, 1, th + row * D, cx, &lpm, 1, NULL);
            th[i] = th0;
            fd = (lpp - lpm) / (2 * h);
            checked++;
            if (fabs(lpv[row] - lp) > 1e-5 + 1e-6 * fabs(lp)) bad++;
            if (fabs(fd - dlp[i]) > 2e-3 + 3e-2 * fabs(fd)) {
                if (bad < 5) PT_MSG(t, "theta %lu: analytic %.6f fd %.6f", (unsigned long)i, (double)dlp[i], (double)fd);
                bad++;
            }
        }
        free(g);
        ppd_flow_destroy(&f);
    }
    PT_MSG(t, "%d derivatives checked, %d off", checked, bad);
    PT_CHECK(t, checked > 300);
    PT_CHECK(t, bad == 0);
}

/* Loss and grads do not depend on how the batch is split over threads by
   more than rounding; same thread count -> bitwise equal. */
static void test_threads(pt *t) {
    enum { N = 64, D = 4, C = 3 };
    ppd_flow f;
    float th[N * D], cx[N * C], l1, l2, l1b;
    float *g1;
    size_t i;
    double md = 0.0;
    int same = 1;
    PT_OK(t, mkflow(&f, D, C, 3, 20, 2, 0, 61));
    fill_normal(th, N * D, 62); fill_normal(cx, N * C, 63);
    PT_OK(t, ppd_flow_loss_grad(&f, N, th, cx, &l1, 1, NULL));
    g1 = (float *)malloc(sizeof(float) * f.n_params);
    memcpy(g1, f.grads, sizeof(float) * f.n_params);
    PT_OK(t, ppd_flow_loss_grad(&f, N, th, cx, &l1b, 1, NULL));
    for (i = 0; i < f.n_params; i++) same &= g1[i] == f.grads[i];
    PT_CHECK(t, same && l1 == l1b);
    PT_OK(t, ppd_flow_loss_grad(&f, N, th, cx, &l2, 2, NULL));
    for (i = 0; i < f.n_params; i++) { double dd = fabs(g1[i] - f.grads[i]); if (dd > md) md = dd; }
    PT_NEAR(t, l2, l1, 1e-5, 0.0);
    PT_CHECK(t, md < 1e-5);
    free(g1);
    ppd_flow_destroy(&f);
}

/* Inference over threads: every row is computed alone, so a batch of log q
   equals the rows computed one call at a time (a wrong chunk offset or a
   shared workspace would mix rows), at 1, 2 and 3 threads and over repeated
   calls (the flow picks 1 or n threads by measurement between them). Samples
   are the inverse of the noise drawn in stream order: ppd_flow_inverse of
   the same normals gives the same bits, at any thread count, and leaves the
   generator in the same state. */
static void test_threads_bitwise(pt *t) {
    enum { N = 700, D = 4, C = 3, NS = 600 };   /* 700: 3 chunks, the last ragged */
    ppd_flow f;
    float *th = (float *)malloc(sizeof(float) * N * D), *cx = (float *)malloc(sizeof(float) * N * C);
    float *l1 = (float *)malloc(sizeof(float) * N), *l2 = (float *)malloc(sizeof(float) * N);
    float *s1 = (float *)malloc(sizeof(float) * NS * D), *s2 = (float *)malloc(sizeof(float) * NS * D);
    float *z = (float *)malloc(sizeof(float) * NS * D), *inv = (float *)malloc(sizeof(float) * NS * D);
    float one;
    double md = 0.0;
    ppd_rng r1, r2, rz;
    int i, k, nth, same_rows = 1, same_thr = 1, same_smp = 1, same_inv = 1;
    PT_OK(t, mkflow(&f, D, C, 3, 20, 2, 0, 71));
    scramble(&f, 72, 0.3f);
    fill_normal(th, (size_t)N * D, 73); fill_normal(cx, (size_t)N * C, 74);
    PT_OK(t, ppd_flow_log_prob(&f, N, th, cx, l1, 1, NULL));
    for (i = 0; i < N; i += 37) {
        PT_OK(t, ppd_flow_log_prob(&f, 1, th + (size_t)i * D, cx + (size_t)i * C, &one, 1, NULL));
        same_rows &= one == l1[i];
    }
    PT_CHECK(t, same_rows);
    for (nth = 2; nth <= 3; nth++)
        for (k = 0; k < 20; k++) {
            PT_OK(t, ppd_flow_log_prob(&f, N, th, cx, l2, nth, NULL));
            same_thr &= memcmp(l1, l2, sizeof(float) * N) == 0;
        }
    PT_CHECK(t, same_thr);
    for (k = 0; k < 4; k++) {   /* several calls: both team sizes run */
        ppd_rng_seed(&r1, 75, 0); ppd_rng_seed(&r2, 75, 0);
        PT_OK(t, ppd_flow_sample(&f, cx, NS, &r1, NULL, s1, NULL, NULL, 1, NULL));
        PT_OK(t, ppd_flow_sample(&f, cx, NS, &r2, NULL, s2, NULL, NULL, 2 + k % 2, NULL));
        same_smp &= memcmp(s1, s2, sizeof(float) * NS * D) == 0 && ppd_rng_u64(&r1) == ppd_rng_u64(&r2);
    }
    PT_CHECK(t, same_smp);
    ppd_rng_seed(&rz, 75, 0);
    for (i = 0; i < NS * D; i++) z[i] = (float)ppd_rng_normal(&rz);
    for (i = 0; i < NS; i++) memcpy(cx + (size_t)i * C, cx, sizeof(float) * C);   /* one context for all rows */
    PT_OK(t, ppd_flow_inverse(&f, NS, z, cx, inv, NULL, NULL));
    for (i = 0; i < NS * D; i++) {
        double dd = fabs((double)inv[i] - (double)s1[i]) / (1.0 + fabs((double)inv[i]));
        if (dd > md) md = dd;
    }
    same_inv = md == 0.0;
    PT_MSG(t, "samples vs inverse of the same noise: max rel diff %.3g", md);
    PT_CHECK(t, same_inv);
    free(th); free(cx); free(l1); free(l2); free(s1); free(s2); free(z); free(inv);
    ppd_flow_destroy(&f);
}

/* Conditional Gaussian theta | c ~ N(A c + b, diag(s^2)): after training,
   sample means and sds for a fresh c match. The sds are IQR / 1.349: an
   NSF's identity tails carry the noise beyond +-B (0.27% per feature at
   B = 3) on the marginal scale, which a sample variance weights far beyond
   its mass. */
static int cmp_float(const void *a, const void *b) {
    float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}
static void gauss_data(int n, float *th, float *cx, uint64_t seed) {
    ppd_rng r;
    int i;
    ppd_rng_seed(&r, seed, 3);
    for (i = 0; i < n; i++) {
        float c0 = (float)ppd_rng_normal(&r), c1 = (float)ppd_rng_normal(&r);
        cx[2 * i] = c0; cx[2 * i + 1] = c1;
        th[2 * i] = 1.0f + 0.8f * c0 + 0.3f * (float)ppd_rng_normal(&r);
        th[2 * i + 1] = -0.5f * c1 + 0.2f * c0 + 0.5f * (float)ppd_rng_normal(&r);
    }
}

static void test_train(pt *t) {
    int n = pt_quick ? 1000 : 6000, i, ns = 4000;
    float *th = (float *)malloc(sizeof(float) * n * 2), *cx = (float *)malloc(sizeof(float) * n * 2);
    float c[2] = { 0.5f, -1.0f }, *smp = (float *)malloc(sizeof(float) * ns * 2);
    double m0 = 0, m1 = 0, v0 = 0, v1 = 0, q0 = 0, q1 = 0;
    ppd_flow f;
    ppd_flow_train_desc td;
    ppd_flow_trainer tr;
    ppd_rng r;
    ppd_err e;
    gauss_data(n, th, cx, 71);
    PT_OK(t, mkflow(&f, 2, 2, 2, 32, 1, 0, 72));
    memset(&td, 0, sizeof td);
    td.seed = 73; td.max_epochs = pt_quick ? 8 : 60; td.lr = 2e-3f; td.batch = 64;
    PT_OK(t, ppd_flow_fit(&f, &td, n, th, cx, &tr, &e));
    PT_MSG(t, "epochs %d, best %d, val log q %.4f", tr.epoch, tr.best_epoch, tr.best_val);
    PT_CHECK(t, tr.best_epoch >= 1 && tr.best_val > -5.0);
    ppd_flow_trainer_destroy(&tr);
    ppd_rng_seed(&r, 74, 0);
    PT_OK(t, ppd_flow_sample(&f, c, ns, &r, NULL, smp, NULL, NULL, 1, NULL));
    for (i = 0; i < ns; i++) { m0 += (double)smp[2 * i]; m1 += (double)smp[2 * i + 1]; }
    m0 /= ns; m1 /= ns;
    for (i = 0; i < ns; i++) { v0 += ((double)smp[2 * i] - m0) * ((double)smp[2 * i] - m0); v1 += ((double)smp[2 * i + 1] - m1) * ((double)smp[2 * i + 1] - m1); }
    v0 = sqrt(v0 / ns); v1 = sqrt(v1 / ns);
    {
        float *col = (float *)malloc(sizeof(float) * ns);
        int j;
        for (j = 0; j < 2; j++) {
            double *q = j ? &q1 : &q0;
            for (i = 0; i < ns; i++) col[i] = smp[2 * i + j];
            qsort(col, (size_t)ns, sizeof(float), cmp_float);
            *q = ((double)col[3 * ns / 4] - (double)col[ns / 4]) / 1.3490;
        }
        free(col);
    }
    PT_MSG(t, "mean (%.3f, %.3f) want (1.400, 0.600); sd (%.3f, %.3f), IQR sd (%.3f, %.3f) want (0.3, 0.5)", m0, m1, v0, v1, q0, q1);
    if (!pt_quick) {
        PT_NEAR(t, m0, 1.4, 0.0, 0.06);
        PT_NEAR(t, m1, 0.6, 0.0, 0.1);
        PT_NEAR(t, q0, 0.3, 0.2, 0.0);
        PT_NEAR(t, q1, 0.5, 0.2, 0.0);
    }
    free(th); free(cx); free(smp);
    ppd_flow_destroy(&f);
}

/* Save after 3 epochs, run 2 more; a fresh trainer loaded from the state and
   run 2 epochs gives bitwise the same weights; the flow image round-trips. */
static void test_resume(pt *t) {
    int n = 600, i, same = 1;
    float *th = (float *)malloc(sizeof(float) * n * 2), *cx = (float *)malloc(sizeof(float) * n * 2);
    float lp1[16], lp2[16];
    ppd_flow f, f2, f3;
    ppd_flow_train_desc td;
    ppd_flow_trainer tr, tr2;
    ppd_buf b, fb;
    ppd_rd rd;
    gauss_data(n, th, cx, 81);
    memset(&td, 0, sizeof td);
    td.seed = 82; td.batch = 32; td.max_epochs = 100;
    PT_OK(t, mkflow(&f, 2, 2, 2, 16, 1, 0, 83));
    PT_OK(t, ppd_flow_trainer_create(&tr, &f, &td, n, th, cx, NULL));
    for (i = 0; i < 3; i++) PT_OK(t, ppd_flow_trainer_epoch(&tr, NULL));
    memset(&b, 0, sizeof b);
    PT_OK(t, ppd_flow_trainer_save(&tr, &b));
    for (i = 0; i < 2; i++) PT_OK(t, ppd_flow_trainer_epoch(&tr, NULL));
    PT_OK(t, mkflow(&f2, 2, 2, 2, 16, 1, 0, 999));   /* different init: all must come from the state */
    PT_OK(t, ppd_flow_trainer_create(&tr2, &f2, &td, n, th, cx, NULL));
    memset(&rd, 0, sizeof rd); rd.p = b.data; rd.len = b.len;
    PT_OK(t, ppd_flow_trainer_load(&tr2, &rd, NULL));
    PT_CHECK(t, tr2.epoch == 3);
    for (i = 0; i < 2; i++) PT_OK(t, ppd_flow_trainer_epoch(&tr2, NULL));
    for (i = 0; i < (int)f.n_params; i++) same &= f.params[i] == f2.params[i];
    PT_CHECK(t, same && tr.best_val == tr2.best_val && tr.adam.t == tr2.adam.t);
    /* flow image round trip; truncated image fails cleanly */
    memset(&fb, 0, sizeof fb);
    PT_OK(t, ppd_flow_serialize(&f, &fb));
    memset(&rd, 0, sizeof rd); rd.p = fb.data; rd.len = fb.len;
    PT_OK(t, ppd_flow_deserialize(&f3, &rd, NULL, NULL));
    PT_OK(t, ppd_flow_log_prob(&f, 8, th, cx, lp1, 1, NULL));
    PT_OK(t, ppd_flow_log_prob(&f3, 8, th, cx, lp2, 1, NULL));
    PT_CHECK(t, memcmp(lp1, lp2, sizeof(float) * 8) == 0);
    ppd_flow_destroy(&f3);
    memset(&rd, 0, sizeof rd); rd.p = fb.data; rd.len = fb.len - 7;
    PT_CHECK(t, ppd_flow_deserialize(&f3, &rd, NULL, NULL) != PPD_OK);
    ppd_buf_free(&b); ppd_buf_free(&fb);
    ppd_flow_trainer_destroy(&tr); ppd_flow_trainer_destroy(&tr2);
    ppd_flow_destroy(&f); ppd_flow_destroy(&f2);
    free(th); free(cx);
}

/* Non-finite weights -> PPD_ERR_NOT_FINITE naming the step; NaN rows refused. */
static void test_nan(pt *t) {
    int n = 200;
    float *th = (float *)malloc(sizeof(float) * n * 2), *cx = (float *)malloc(sizeof(float) * n * 2);
    ppd_flow f;
    ppd_flow_train_desc td;
    ppd_flow_trainer tr;
    ppd_err e;
    gauss_data(n, th, cx, 91);
    memset(&td, 0, sizeof td);
    td.batch = 50;
    PT_OK(t, mkflow(&f, 2, 2, 1, 8, 1, 0, 92));
    PT_OK(t, ppd_flow_trainer_create(&tr, &f, &td, n, th, cx, NULL));
    f.params[f.off_bf] = NAN;
    PT_EQ_STATUS(t, ppd_flow_trainer_epoch(&tr, &e), PPD_ERR_NOT_FINITE);
    PT_CHECK(t, strstr(e.msg, "step 1") != NULL);
    ppd_flow_trainer_destroy(&tr);
    th[17] = INFINITY;
    PT_EQ_STATUS(t, ppd_flow_trainer_create(&tr, &f, &td, n, th, cx, &e), PPD_ERR_NOT_FINITE);
    PT_CHECK(t, strstr(e.msg, "row 8") != NULL);
    ppd_flow_destroy(&f);
    free(th); free(cx);
}

/* The progress total is the epoch at which early stopping would end the
   training (done < total <= done + patience while running, done == total at
   the end), so the CLI's ETA means something; max_epochs stays the cap. */
typedef struct { long n, bad, last_done, last_total; int patience; } prog_rec;
static void prog_cb(void *user, const char *what, long done, long total, const char *info) {
    prog_rec *p = (prog_rec *)user;
    (void)info;
    if (strcmp(what, "flow")) return;
    p->n++;
    if (done != p->last_done + 1) p->bad++;
    if (total < done || total > done + p->patience) p->bad++;
    p->last_done = done; p->last_total = total;
}
static void test_progress(pt *t) {
    int n = 600;
    float *th = (float *)malloc(sizeof(float) * n * 2), *cx = (float *)malloc(sizeof(float) * n * 2);
    ppd_flow f;
    ppd_flow_train_desc td;
    ppd_flow_trainer tr;
    ppd_err e;
    prog_rec pr;
    memset(&pr, 0, sizeof pr);
    pr.patience = 3;
    gauss_data(n, th, cx, 91);
    PT_OK(t, mkflow(&f, 2, 2, 2, 16, 1, 0, 92));
    memset(&td, 0, sizeof td);
    td.seed = 93; td.max_epochs = 400; td.patience = 3; td.lr = 1e-2f; td.batch = 64;
    td.logger.progress = prog_cb; td.logger.user = &pr;
    PT_OK(t, ppd_flow_fit(&f, &td, n, th, cx, &tr, &e));
    PT_MSG(t, "%ld progress calls, stopped at epoch %d (best %d), last total %ld", pr.n, tr.epoch, tr.best_epoch,
           pr.last_total);
    PT_CHECK(t, tr.epoch < 400);                  /* early stopping ended it */
    PT_CHECK(t, pr.n == tr.epoch && pr.bad == 0);
    PT_CHECK(t, pr.last_done == tr.epoch && pr.last_total == tr.epoch);
    ppd_flow_trainer_destroy(&tr);
    ppd_flow_destroy(&f);
    free(th); free(cx);
}

/* ---- prior support transform ---- */

/* 2-D flow with the given prior kinds, scrambled weights, y z-score fixed */
static ppd_status mkprior(ppd_flow *f, const int *kind, const double *lo, const double *hi, uint64_t seed) {
    ppd_flow_desc fd;
    ppd_status s;
    memset(&fd, 0, sizeof fd);
    fd.d = 2; fd.c = 1; fd.n_transforms = 3; fd.n_hidden = 24; fd.n_layers = 1; fd.seed = seed;
    fd.prior_kind = kind; fd.prior_lo = lo; fd.prior_hi = hi;
    if ((s = ppd_flow_create(f, &fd, NULL)) != PPD_OK) return s;
    scramble(f, seed + 1, 0.2f);
    f->theta_mean[0] = 0.4f; f->theta_mean[1] = -0.3f; f->theta_std[0] = 0.6f; f->theta_std[1] = 0.5f;
    return PPD_OK;
}

/* log q integrates to 1 over the support in theta's own units: a box x box
   on a midpoint grid, and positive x logbox on a grid in s = ln theta with
   the weight dtheta = theta ds (so the Jacobian, not the grid, makes it 1). */
static void test_prior_normalised(pt *t) {
    enum { G = 601 };
    ppd_flow f;
    float cx[1] = { 0.5f };
    float *pts = (float *)malloc(sizeof(float) * G * G * 2), *lp = (float *)malloc(sizeof(float) * G * G);
    int kb[2] = { PPD_PRIOR_BOX, PPD_PRIOR_BOX }, kl[2] = { PPD_PRIOR_POSITIVE, PPD_PRIOR_LOGBOX };
    double lo[2] = { -0.5, 0.1 }, hi[2] = { 1.5, 10.0 }, mass = 0, dx, dy, s0lo = log(1e-6), s0hi = log(1e6);
    int i, j;
    PT_OK(t, mkprior(&f, kb, lo, hi, 51));
    dx = (hi[0] - lo[0]) / G; dy = (hi[1] - lo[1]) / G;
    for (i = 0; i < G; i++) for (j = 0; j < G; j++) { pts[2 * (i * G + j)] = (float)(lo[0] + (i + 0.5) * dx); pts[2 * (i * G + j) + 1] = (float)(lo[1] + (j + 0.5) * dy); }
    PT_OK(t, ppd_flow_log_prob1(&f, G * G, pts, cx, lp, 1, NULL));
    for (i = 0; i < G * G; i++) mass += exp((double)lp[i]) * dx * dy;
    PT_MSG(t, "box x box mass %.5f", mass);
    PT_NEAR(t, mass, 1.0, 0.0, 0.01);
    ppd_flow_destroy(&f);
    PT_OK(t, mkprior(&f, kl, lo, hi, 52));
    dx = (s0hi - s0lo) / G; dy = (log(hi[1]) - log(lo[1])) / G;
    for (i = 0; i < G; i++) for (j = 0; j < G; j++) {
        pts[2 * (i * G + j)] = (float)exp(s0lo + (i + 0.5) * dx);
        pts[2 * (i * G + j) + 1] = (float)exp(log(lo[1]) + (j + 0.5) * dy);
    }
    PT_OK(t, ppd_flow_log_prob1(&f, G * G, pts, cx, lp, 1, NULL));
    mass = 0;
    for (i = 0; i < G * G; i++) mass += exp((double)lp[i]) * (double)pts[2 * i] * (double)pts[2 * i + 1] * dx * dy;
    PT_MSG(t, "positive x logbox mass %.5f", mass);
    PT_NEAR(t, mass, 1.0, 0.0, 0.01);
    /* outside the support: density zero */
    pts[0] = -0.1f; pts[1] = 1.0f; pts[2] = 1.0f; pts[3] = 10.5f; pts[4] = 2.0f; pts[5] = 0.05f;
    PT_OK(t, ppd_flow_log_prob1(&f, 3, pts, cx, lp, 1, NULL));
    PT_CHECK(t, lp[0] == -HUGE_VALF && lp[1] == -HUGE_VALF && lp[2] == -HUGE_VALF);
    free(pts); free(lp);
    ppd_flow_destroy(&f);
}

/* log|det dz/dtheta| (forward) against a central-difference Jacobian through
   the transforms, and d log q / d theta (grad_theta) against differences of
   log q, at interior points of box / logbox / positive supports. */
static void test_prior_jacobian(pt *t) {
    ppd_flow f;
    int kind[2], set;
    float cx[1] = { -0.4f };
    static const int kinds[3][2] = { { PPD_PRIOR_BOX, PPD_PRIOR_LOGBOX }, { PPD_PRIOR_POSITIVE, PPD_PRIOR_BOX }, { PPD_PRIOR_LOGBOX, PPD_PRIOR_UNBOUNDED } };
    static const float pts[3][2] = { { 0.9f, 0.4f }, { 2.5f, 1.3f }, { 3.0f, -0.7f } };
    static const double los[3][2] = { { -1.0, 0.2 }, { 0.0, 0.2 }, { 0.5, 0.0 } }, his[3][2] = { { 4.0, 1.5 }, { 0.0, 1.5 }, { 8.0, 0.0 } };
    for (set = 0; set < 3; set++) {
        const double *lo = los[set], *hi = his[set];
        float th[2], tp[2], zp[2], zm[2], ld, lpp, lmm, l0, g[2];
        double J[4], h = 1e-3;
        int i, j;
        kind[0] = kinds[set][0]; kind[1] = kinds[set][1];
        PT_OK(t, mkprior(&f, kind, lo, hi, 60 + (uint64_t)set));
        th[0] = pts[set][0]; th[1] = pts[set][1];
        PT_OK(t, ppd_flow_forward(&f, 1, th, cx, zp, &ld, NULL));
        for (j = 0; j < 2; j++) {
            memcpy(tp, th, sizeof th); tp[j] += (float)h;
            ppd_flow_forward(&f, 1, tp, cx, zp, NULL, NULL);
            memcpy(tp, th, sizeof th); tp[j] -= (float)h;
            ppd_flow_forward(&f, 1, tp, cx, zm, NULL, NULL);
            for (i = 0; i < 2; i++) J[i * 2 + j] = ((double)zp[i] - (double)zm[i]) / (((double)th[j] + h) - ((double)th[j] - h));
        }
        PT_NEAR(t, ld, log(fabs(J[0] * J[3] - J[1] * J[2])), 0.0, 5e-3);
        PT_OK(t, ppd_flow_grad_theta(&f, 1, th, cx, &l0, g, NULL));
        for (j = 0; j < 2; j++) {
            memcpy(tp, th, sizeof th); tp[j] += (float)h;
            ppd_flow_log_prob1(&f, 1, tp, cx, &lpp, 1, NULL);
            memcpy(tp, th, sizeof th); tp[j] -= (float)h;
            ppd_flow_log_prob1(&f, 1, tp, cx, &lmm, 1, NULL);
            PT_NEAR(t, g[j], ((double)lpp - (double)lmm) / (2 * h), 0.03, 5e-3);
        }
        ppd_flow_destroy(&f);
    }
}

/* Samples never leave the support, even when q_y puts its mass far out in
   a tail (y mean 6 sd: the box edge); the sampler's log q equals log_prob at
   the samples; sample means match the grid mean of the density. */
static void test_prior_samples(pt *t) {
    enum { G = 801 };
    ppd_flow f;
    int kind[2] = { PPD_PRIOR_BOX, PPD_PRIOR_POSITIVE }, i, ok = 1, ns = pt_quick ? 4000 : 20000;
    double lo[2] = { 2.0, 0.0 }, hi[2] = { 3.0, 0.0 }, m0 = 0, s0 = 0, maxd = 0, dx;
    float cx[1] = { 0.1f }, *smp = (float *)malloc(sizeof(float) * 2 * (size_t)ns), *lp = (float *)malloc(sizeof(float) * (size_t)ns);
    float *lp2 = (float *)malloc(sizeof(float) * (size_t)ns);
    ppd_flow_sample_info info;
    ppd_rng r;
    PT_OK(t, mkprior(&f, kind, lo, hi, 70));
    f.theta_mean[0] = 6.0f;
    ppd_rng_seed(&r, 71, 0);
    PT_OK(t, ppd_flow_sample(&f, cx, ns, &r, NULL, smp, lp, &info, 2, NULL));
    for (i = 0; i < ns; i++) ok &= smp[2 * i] >= 2.0f && smp[2 * i] <= 3.0f && smp[2 * i + 1] > 0.0f;
    PT_CHECK(t, ok && info.acceptance == 1.0);
    PT_OK(t, ppd_flow_log_prob1(&f, ns, smp, cx, lp2, 1, NULL));
    for (i = 0; i < ns; i++) { double dd = fabs((double)lp[i] - (double)lp2[i]); if (dd > maxd && smp[2 * i] < 2.999f) maxd = dd; }
    PT_MSG(t, "max |log q sampler - log_prob| %.2e", maxd);
    PT_CHECK(t, maxd < 2e-2);
    /* marginal mean of theta_0 from a grid of the density: theta_0 = 2 + sigmoid(a)
       (a in [-20, 30], dtheta_0 = sigmoid (1 - sigmoid) da, where the mass piles
       at the edge), theta_1 = e^s (dtheta_1 = e^s ds) */
    {
        float *pts = (float *)malloc(sizeof(float) * G * G * 2), *gl = (float *)malloc(sizeof(float) * G * G);
        double *wt = (double *)malloc(sizeof(double) * G * G);
        double mass = 0, mg = 0, ds = 30.0 / G;
        dx = 50.0 / G;
        for (i = 0; i < G * G; i++) {
            int a = i / G, b = i % G;
            double y = -20.0 + (a + 0.5) * dx, sg = 1.0 / (1.0 + exp(-y));
            pts[2 * i] = (float)(2.0 + sg);
            pts[2 * i + 1] = (float)exp(-15.0 + (b + 0.5) * ds);
            wt[i] = sg * (1.0 - sg) * dx * (double)pts[2 * i + 1] * ds;
        }
        PT_OK(t, ppd_flow_log_prob1(&f, G * G, pts, cx, gl, 1, NULL));
        for (i = 0; i < G * G; i++) { double p = exp((double)gl[i]) * wt[i]; if (pts[2 * i] < 3.0f) { mass += p; mg += p * (double)pts[2 * i]; } }
        free(wt);
        for (i = 0; i < ns; i++) m0 += (double)smp[2 * i];
        m0 /= ns;
        for (i = 0; i < ns; i++) s0 += ((double)smp[2 * i] - m0) * ((double)smp[2 * i] - m0);
        s0 = sqrt(s0 / (ns - 1));
        PT_MSG(t, "grid mass %.4f, mean theta0 grid %.5f samples %.5f (sd %.4f)", mass, mg / mass, m0, s0);
        PT_NEAR(t, mass, 1.0, 0.0, 0.02);
        PT_NEAR(t, m0, mg / mass, 0.0, 5.0 * s0 / sqrt((double)ns) + 1e-4);
        free(pts); free(gl);
    }
    free(smp); free(lp); free(lp2);
    ppd_flow_destroy(&f);
}

/* Bad prior declarations and training rows outside the support are errors;
   the transform survives serialisation; a version-1 file (no transform)
   still loads, as an identity transform. */
static void test_prior_errors(pt *t) {
    ppd_flow f, g;
    ppd_flow_desc fd;
    ppd_flow_train_desc td;
    ppd_flow_trainer tr;
    ppd_err e;
    int kind[2] = { PPD_PRIOR_BOX, PPD_PRIOR_LOGBOX }, bad[2] = { 7, 0 };
    double lo[2] = { 0.0, 1.0 }, hi[2] = { 1.0, 5.0 }, lo0[2] = { 0.0, 0.0 }, hiinv[2] = { -1.0, 5.0 };
    float th[20], cx[10], lp1, lp2, q[2] = { 0.25f, 2.0f };
    ppd_buf b, b1;
    ppd_rd rd;
    int i;
    memset(&fd, 0, sizeof fd);
    fd.d = 2; fd.c = 1; fd.n_hidden = 8; fd.prior_kind = bad;
    PT_EQ_STATUS(t, ppd_flow_create(&f, &fd, &e), PPD_ERR_INVALID_ARG);
    fd.prior_kind = kind;
    PT_EQ_STATUS(t, ppd_flow_create(&f, &fd, &e), PPD_ERR_INVALID_ARG);       /* no bounds */
    fd.prior_lo = lo0; fd.prior_hi = hi;
    PT_EQ_STATUS(t, ppd_flow_create(&f, &fd, &e), PPD_ERR_INVALID_ARG);       /* logbox lo = 0 */
    fd.prior_lo = lo; fd.prior_hi = hiinv;
    PT_EQ_STATUS(t, ppd_flow_create(&f, &fd, &e), PPD_ERR_INVALID_ARG);       /* hi < lo */
    fd.prior_hi = hi;
    PT_OK(t, ppd_flow_create(&f, &fd, &e));
    for (i = 0; i < 10; i++) { th[2 * i] = 0.05f + 0.09f * i; th[2 * i + 1] = 1.2f + 0.3f * i; cx[i] = (float)i; }
    th[7] = 5.5f;                                                              /* row 3 above the logbox */
    memset(&td, 0, sizeof td); td.max_epochs = 1;
    PT_EQ_STATUS(t, ppd_flow_trainer_create(&tr, &f, &td, 10, th, cx, &e), PPD_ERR_OUT_OF_PRIOR);
    PT_MSG(t, "%s", e.msg);
    PT_CHECK(t, strstr(e.msg, "row 3") != NULL && strstr(e.msg, "logbox") != NULL);
    /* round trip keeps the transform */
    memset(&b, 0, sizeof b);
    PT_OK(t, ppd_flow_serialize(&f, &b));
    memset(&rd, 0, sizeof rd); rd.p = b.data; rd.len = b.len;
    PT_OK(t, ppd_flow_deserialize(&g, &rd, NULL, NULL));
    PT_CHECK(t, g.pk[0] == PPD_PRIOR_BOX && g.pk[1] == PPD_PRIOR_LOGBOX && g.plo[1] == 1.0 && g.phi[0] == 1.0);
    ppd_flow_log_prob1(&f, 1, q, cx, &lp1, 1, NULL);
    ppd_flow_log_prob1(&g, 1, q, cx, &lp2, 1, NULL);
    PT_CHECK(t, lp1 == lp2);
    ppd_flow_destroy(&g);
    ppd_buf_free(&b);
    ppd_flow_destroy(&f);
    /* version 1: a MAF's (version-2) bytes without the 20-byte-per-parameter
       prior block */
    fd.prior_kind = NULL;
    PT_OK(t, ppd_flow_create(&f, &fd, &e));
    memset(&b, 0, sizeof b); memset(&b1, 0, sizeof b1);
    PT_OK(t, ppd_flow_serialize(&f, &b));
    {
        uint32_t one = 1u;
        size_t hdr = 4 + 4 + 8 * 4;
        ppd_buf_put(&b1, b.data, 4);
        ppd_buf_put_u32(&b1, one);
        ppd_buf_put(&b1, b.data + 8, hdr - 8);
        ppd_buf_put(&b1, b.data + hdr + 20 * 2, b.len - hdr - 20 * 2);
    }
    memset(&rd, 0, sizeof rd); rd.p = b1.data; rd.len = b1.len;
    PT_OK(t, ppd_flow_deserialize(&g, &rd, NULL, NULL));
    PT_CHECK(t, g.has_tf == 0 && g.pk[0] == PPD_PRIOR_UNBOUNDED);
    ppd_flow_log_prob1(&f, 1, q, cx, &lp1, 1, NULL);
    ppd_flow_log_prob1(&g, 1, q, cx, &lp2, 1, NULL);
    PT_CHECK(t, lp1 == lp2);
    ppd_flow_destroy(&g); ppd_flow_destroy(&f);
    ppd_buf_free(&b); ppd_buf_free(&b1);
}

/* Training is deterministic per thread count: two fits at 2 threads give
   the same bits (the batch is cut in fixed per-thread chunks whatever runs
   them), and 1 thread the same up to the order of the chunk sums. */
static void test_train_threads(pt *t) {
    enum { N = 600 };
    float *th = (float *)malloc(sizeof(float) * N * 2), *cx = (float *)malloc(sizeof(float) * N * 2);
    ppd_flow f[3];
    ppd_flow_train_desc td;
    ppd_flow_trainer tr;
    double val[3], md = 0.0;
    size_t q;
    int k;
    gauss_data(N, th, cx, 91);
    for (k = 0; k < 3; k++) {
        PT_OK(t, mkflow(&f[k], 2, 2, 2, 16, 1, 0, 92));
        memset(&td, 0, sizeof td);
        td.seed = 93; td.max_epochs = 3; td.batch = 64; td.n_threads = k < 2 ? 2 : 1;
        PT_OK(t, ppd_flow_fit(&f[k], &td, N, th, cx, &tr, NULL));
        val[k] = tr.best_val;
        ppd_flow_trainer_destroy(&tr);
    }
    PT_CHECK(t, memcmp(f[0].params, f[1].params, sizeof(float) * f[0].n_params) == 0 && val[0] == val[1]);
    for (q = 0; q < f[0].n_params; q++) { double d = fabs((double)f[0].params[q] - (double)f[2].params[q]); if (d > md) md = d; }
    PT_MSG(t, "2 threads twice: same bits; vs 1 thread: max |dw| %.2e, val log q %.6f vs %.6f", md, val[0], val[2]);
    PT_CHECK(t, md < 1e-3);
    PT_NEAR(t, val[0], val[2], 0.0, 1e-3);
    for (k = 0; k < 3; k++) ppd_flow_destroy(&f[k]);
    free(th); free(cx);
}

/* ---- the rational-quadratic spline flow (kind NSF) ---- */

#define NSF_CASE(name, fn) static void name(pt *t) { g_kind = PPD_FLOW_NSF; fn(t); g_kind = PPD_FLOW_MAF; }
NSF_CASE(test_nsf_autoregressive, test_autoregressive)
NSF_CASE(test_nsf_invertible, test_invertible)
NSF_CASE(test_nsf_logdet, test_logdet)
NSF_CASE(test_nsf_normalised, test_normalised)
NSF_CASE(test_nsf_grad_fd, test_grad_fd)
NSF_CASE(test_nsf_threads, test_threads)
NSF_CASE(test_nsf_threads_bitwise, test_threads_bitwise)
NSF_CASE(test_nsf_train, test_train)
NSF_CASE(test_nsf_resume, test_resume)
NSF_CASE(test_nsf_train_threads, test_train_threads)

/* A one-feature, one-block NSF whose MADE outputs are the constants raw[]
   (output weights zero, biases = raw): the spline is then known, and the
   test evaluates it by its own code from the paper's formulas. */
enum { HS_K = 5, HS_P = 3 * HS_K - 1 };
static const float hs_raw[HS_P] = { 0.3f, -1.2f, 0.8f, 0.0f, 1.5f,      /* widths */
                                    -0.5f, 1.0f, 0.2f, -1.5f, 0.7f,     /* heights */
                                    0.9f, -2.0f, 1.7f, 0.1f };          /* interior derivatives */
static ppd_status hs_flow(ppd_flow *f) {
    ppd_flow_desc fd;
    int q;
    memset(&fd, 0, sizeof fd);
    fd.d = 1; fd.c = 0; fd.n_transforms = 1; fd.n_hidden = 4; fd.n_layers = -1;
    fd.kind = PPD_FLOW_NSF; fd.n_bins = HS_K; fd.tail_bound = 3.0; fd.seed = 3;
    { ppd_status st = ppd_flow_create(f, &fd, NULL); if (st != PPD_OK) return st; }
    for (q = 0; q < HS_P * 4; q++) f->params[f->off_wf + (size_t)q] = 0.0f;
    for (q = 0; q < HS_P; q++) f->params[f->off_bf + (size_t)q] = hs_raw[q];
    return PPD_OK;
}
/* knots (xk, yk) and derivatives dk of hs_raw on [-3, 3] */
static void hs_knots(double *xk, double *yk, double *dk) {
    double ew[HS_K], eh[HS_K], sw = 0, sh = 0, cw = 0, ch = 0;
    int k;
    for (k = 0; k < HS_K; k++) { ew[k] = exp((double)hs_raw[k]); eh[k] = exp((double)hs_raw[HS_K + k]); sw += ew[k]; sh += eh[k]; }
    xk[0] = yk[0] = -3.0;
    for (k = 0; k < HS_K; k++) {
        cw += 1e-3 + (1.0 - HS_K * 1e-3) * ew[k] / sw;
        ch += 1e-3 + (1.0 - HS_K * 1e-3) * eh[k] / sh;
        xk[k + 1] = -3.0 + 6.0 * cw; yk[k + 1] = -3.0 + 6.0 * ch;
    }
    dk[0] = dk[HS_K] = 1.0;
    for (k = 1; k < HS_K; k++) dk[k] = 1e-3 + log(1.0 + exp((double)hs_raw[2 * HS_K - 1 + k]));
}
/* g(x) and g'(x) of the spline (identity outside [-3, 3]) */
static double hs_eval(double x, double *slope) {
    double xk[HS_K + 1], yk[HS_K + 1], dk[HS_K + 1], w, h, s, xi, den;
    int k = 0;
    hs_knots(xk, yk, dk);
    if (x < -3.0 || x >= 3.0) { *slope = 1.0; return x; }
    while (k < HS_K - 1 && x >= xk[k + 1]) k++;
    w = xk[k + 1] - xk[k]; h = yk[k + 1] - yk[k]; s = h / w; xi = (x - xk[k]) / w;
    den = s + (dk[k + 1] + dk[k] - 2 * s) * xi * (1 - xi);
    *slope = s * s * (dk[k + 1] * xi * xi + 2 * s * xi * (1 - xi) + dk[k] * (1 - xi) * (1 - xi)) / (den * den);
    return yk[k] + h * (s * xi * xi + dk[k] * xi * (1 - xi)) / den;
}

/* log q = log N(g(x)) + log g'(x) on a grid through the tails, the knots and
   the bounds; the flow's z = g(x) and its log-det. */
static void test_nsf_closed_form(pt *t) {
    ppd_flow f;
    double xk[HS_K + 1], yk[HS_K + 1], dk[HS_K + 1], worst = 0, worst_ld = 0;
    float x[400], z[400], ld[400], lp[400];
    int i, n = 0;
    PT_OK(t, hs_flow(&f));
    hs_knots(xk, yk, dk);
    for (i = 0; i < 300; i++) x[n++] = (float)(-6.0 + 12.0 * i / 299.0);
    for (i = 0; i <= HS_K; i++) { x[n++] = (float)xk[i]; x[n++] = (float)xk[i] + 1e-4f; x[n++] = (float)xk[i] - 1e-4f; }
    PT_OK(t, ppd_flow_forward(&f, n, x, NULL, z, ld, NULL));
    PT_OK(t, ppd_flow_log_prob(&f, n, x, NULL, lp, 1, NULL));
    for (i = 0; i < n; i++) {
        double sl, g = hs_eval((double)x[i], &sl), want = -0.5 * log(2 * 3.14159265358979) - 0.5 * g * g + log(sl);
        if (fabs((double)z[i] - g) > worst) worst = fabs((double)z[i] - g);
        if (fabs((double)ld[i] - log(sl)) > worst_ld) worst_ld = fabs((double)ld[i] - log(sl));
        if (fabs((double)lp[i] - want) > worst) worst = fabs((double)lp[i] - want);
    }
    PT_MSG(t, "hand-set spline, %d points: max |z - g|, |log q - closed form| %.2e, |logdet - log g'| %.2e", n, worst, worst_ld);
    PT_CHECK(t, worst < 2e-5);
    PT_CHECK(t, worst_ld < 2e-5);
    ppd_flow_destroy(&f);
}

/* The spline is increasing, continuous with a continuous slope at every
   knot and at +-B; inverse(forward(x)) = x at knots, bounds, tails and
   random points; forward(inverse(z)) = z. */
static void test_nsf_spline_shape(pt *t) {
    ppd_flow f;
    double xk[HS_K + 1], yk[HS_K + 1], dk[HS_K + 1], inv_err = 0, fwd_err = 0;
    enum { G = 6001 };
    static float x[G], z[G], ld[G], xb[G], zb[G];
    int i, mono = 1, k, n = 0;
    ppd_rng r;
    PT_OK(t, hs_flow(&f));
    hs_knots(xk, yk, dk);
    for (i = 0; i < G; i++) x[i] = (float)(-4.5 + 9.0 * i / (G - 1));
    PT_OK(t, ppd_flow_forward(&f, G, x, NULL, z, ld, NULL));
    for (i = 1; i < G; i++) mono &= z[i] > z[i - 1];
    PT_CHECK(t, mono);
    for (k = 0; k <= HS_K; k++) {
        /* One-sided limits of the log-slope at x_k, extrapolated from
           x_k -+ e and x_k -+ 2e (Richardson, 2 l(e) - l(2e): the bin of
           height 2.4 and width 0.19 has d log g' / dx ~ 1e3 next to its
           knots), must both be log d_k: a slope jump would leave one far
           off. The mean of g(x_k -+ e) is y_k (a jump in g). */
        float e = 2e-5f, xs[4], zs[4], ls[4];
        xs[0] = (float)xk[k] - e; xs[1] = (float)xk[k] + e;
        xs[2] = (float)xk[k] - 2 * e; xs[3] = (float)xk[k] + 2 * e;
        PT_OK(t, ppd_flow_forward(&f, 4, xs, NULL, zs, ls, NULL));
        PT_NEAR(t, 2.0 * (double)ls[0] - (double)ls[2], log(dk[k]), 0.0, 3e-3);
        PT_NEAR(t, 2.0 * (double)ls[1] - (double)ls[3], log(dk[k]), 0.0, 3e-3);
        PT_NEAR(t, 0.5 * ((double)zs[0] + (double)zs[1]), yk[k], 0.0, 2e-6);
    }
    /* the points that stress the inverse */
    for (k = 0; k <= HS_K; k++) { xb[n++] = (float)xk[k]; xb[n++] = nextafterf((float)xk[k], 10.0f); xb[n++] = nextafterf((float)xk[k], -10.0f); }
    xb[n++] = 3.0f; xb[n++] = -3.0f; xb[n++] = 4.0f; xb[n++] = -10.0f; xb[n++] = 50.0f;
    ppd_rng_seed(&r, 9, 0);
    while (n < 200) xb[n++] = (float)(6.0 * ppd_rng_uniform(&r) - 3.0);
    PT_OK(t, ppd_flow_forward(&f, n, xb, NULL, zb, NULL, NULL));
    PT_OK(t, ppd_flow_inverse(&f, n, zb, NULL, x, NULL, NULL));
    for (i = 0; i < n; i++) if (fabs((double)(x[i] - xb[i])) > inv_err) inv_err = fabs((double)(x[i] - xb[i]));
    for (i = 0; i < n; i++) zb[i] = (float)(8.0 * ppd_rng_uniform(&r) - 4.0);
    zb[0] = (float)yk[2]; zb[1] = 3.0f; zb[2] = -3.0f;
    PT_OK(t, ppd_flow_inverse(&f, n, zb, NULL, x, NULL, NULL));
    PT_OK(t, ppd_flow_forward(&f, n, x, NULL, z, NULL, NULL));
    for (i = 0; i < n; i++) if (fabs((double)(z[i] - zb[i])) > fwd_err) fwd_err = fabs((double)(z[i] - zb[i]));
    PT_MSG(t, "max |inv(fwd(x)) - x| %.2e, |fwd(inv(z)) - z| %.2e", inv_err, fwd_err);
    PT_CHECK(t, inv_err < 1e-5);
    PT_CHECK(t, fwd_err < 1e-5);
    ppd_flow_destroy(&f);
}

/* d loss / d raw spline parameter for each of the 3K - 1 raw outputs (the
   output biases of hs_flow), with rows in every bin and both tails, against
   central differences (step 1e-3: small next to every bin, so few rows see
   a knot cross them). */
static void test_nsf_spline_grad(pt *t) {
    enum { N = 64 };
    ppd_flow f;
    double xk[HS_K + 1], yk[HS_K + 1], dk[HS_K + 1], worst = 0;
    float x[N], g[HS_P], loss, lp, lm;
    int i, q, bad = 0, nz = 0;
    PT_OK(t, hs_flow(&f));
    hs_knots(xk, yk, dk);
    for (i = 0; i < N - 4; i++) {   /* 12 rows per bin, spread inside it */
        int k = i % HS_K, j = i / HS_K;
        x[i] = (float)(xk[k] + (xk[k + 1] - xk[k]) * (j + 0.5) / ((N - 4) / HS_K));
    }
    x[N - 4] = -3.5f; x[N - 3] = 4.0f; x[N - 2] = -3.0f; x[N - 1] = 2.999f;
    PT_OK(t, ppd_flow_loss_grad(&f, N, x, NULL, &loss, 1, NULL));
    memcpy(g, f.grads + f.off_bf, sizeof g);   /* the FD calls overwrite f.grads */
    for (q = 0; q < HS_P; q++) {
        float *pq = f.params + f.off_bf + q, p0 = *pq, h = 1e-3f, an = g[q];
        double fd;
        *pq = p0 + h; ppd_flow_loss_grad(&f, N, x, NULL, &lp, 1, NULL);
        *pq = p0 - h; ppd_flow_loss_grad(&f, N, x, NULL, &lm, 1, NULL);
        *pq = p0;
        fd = ((double)lp - (double)lm) / (2.0 * (double)h);
        nz += fabs(fd) > 1e-2;
        if (fabs(fd - (double)an) > worst) worst = fabs(fd - (double)an);
        if (fabs(fd - (double)an) > 1e-3 + 1e-2 * fabs(fd)) {
            PT_MSG(t, "raw %d: analytic %.6f fd %.6f", q, (double)an, fd);
            bad++;
        }
    }
    PT_MSG(t, "%d raw spline parameters (%d with |grad| > 0.01): %d off, worst %.2e", HS_P, nz, bad, worst);
    PT_CHECK(t, bad == 0);
    PT_CHECK(t, nz >= HS_P - 2);   /* the rows reach every width, height and derivative */
    ppd_flow_destroy(&f);
}

/* 1-D conditional NSF with random weights: the density integrates to 1 and
   the samples follow the CDF integrated from it (Kolmogorov-Smirnov). */
static void test_nsf_ks(pt *t) {
    enum { G = 40001 };
    ppd_flow f;
    ppd_flow_desc fd;
    float cx[1] = { 0.4f }, *grid = (float *)malloc(sizeof(float) * G), *lp = (float *)malloc(sizeof(float) * G);
    double *cdf = (double *)malloc(sizeof(double) * G), lo = -25, hi = 25, dx = (hi - lo) / (G - 1), ks = 0;
    int i, j, ns = pt_quick ? 2000 : 8000;
    float *smp = (float *)malloc(sizeof(float) * (size_t)ns);
    ppd_rng r;
    memset(&fd, 0, sizeof fd);
    fd.d = 1; fd.c = 1; fd.n_transforms = 2; fd.n_hidden = 16; fd.n_layers = 1; fd.seed = 5; fd.kind = PPD_FLOW_NSF;
    PT_OK(t, ppd_flow_create(&f, &fd, NULL));
    scramble(&f, 6, 1.0f);
    f.theta_mean[0] = 0.5f; f.theta_std[0] = 1.5f;
    for (i = 0; i < G; i++) grid[i] = (float)(lo + i * dx);
    PT_OK(t, ppd_flow_log_prob1(&f, G, grid, cx, lp, 1, NULL));
    cdf[0] = 0;
    for (i = 1; i < G; i++) cdf[i] = cdf[i - 1] + 0.5 * dx * (exp((double)lp[i]) + exp((double)lp[i - 1]));
    PT_MSG(t, "1-D mass %.6f", cdf[G - 1]);
    PT_NEAR(t, cdf[G - 1], 1.0, 0.0, 1e-3);
    ppd_rng_seed(&r, 7, 0);
    PT_OK(t, ppd_flow_sample(&f, cx, ns, &r, NULL, smp, NULL, NULL, 1, NULL));
    qsort(smp, (size_t)ns, sizeof(float), cmp_float);
    for (i = 0, j = 0; i < ns; i++) {
        double F, u;
        while (j < G - 2 && (double)grid[j + 1] < (double)smp[i]) j++;
        u = ((double)smp[i] - (double)grid[j]) / dx;
        F = cdf[j] + u * (cdf[j + 1] - cdf[j]);
        if (fabs(F - (double)i / ns) > ks) ks = fabs(F - (double)i / ns);
        if (fabs(F - (double)(i + 1) / ns) > ks) ks = fabs(F - (double)(i + 1) / ns);
    }
    PT_MSG(t, "KS distance %.4f over %d samples (1%% critical value %.4f)", ks, ns, 1.63 / sqrt((double)ns));
    PT_CHECK(t, ks < 1.63 / sqrt((double)ns));
    free(grid); free(lp); free(cdf); free(smp);
    ppd_flow_destroy(&f);
}

/* d loss / d ctx (the >>emb joint-training gradient) through the spline,
   against central differences of the mean loss. */
static void test_nsf_ctx_grad(pt *t) {
    enum { N = 5, D = 3, C = 2 };
    ppd_flow f;
    float th[N * D], cx[N * C], dcx[N * C], loss, lp, lm;
    int i, bad = 0;
    double worst = 0;
    g_kind = PPD_FLOW_NSF;
    PT_OK(t, mkflow(&f, D, C, 2, 8, 1, 0, 57));
    g_kind = PPD_FLOW_MAF;
    scramble(&f, 58, 0.5f);
    fill_normal(th, N * D, 59); fill_normal(cx, N * C, 60);
    PT_OK(t, ppd_flow_loss_grad_ctx(&f, N, th, cx, &loss, dcx, 1, NULL));
    for (i = 0; i < N * C; i++) {
        float c0 = cx[i], h = 1e-2f;
        double fd;
        cx[i] = c0 + h; ppd_flow_loss_grad(&f, N, th, cx, &lp, 1, NULL);
        cx[i] = c0 - h; ppd_flow_loss_grad(&f, N, th, cx, &lm, 1, NULL);
        cx[i] = c0;
        fd = ((double)lp - (double)lm) / (2.0 * (double)h);
        if (fabs(fd - (double)dcx[i]) > worst) worst = fabs(fd - (double)dcx[i]);
        if (fabs(fd - (double)dcx[i]) > 2e-3 + 3e-2 * fabs(fd)) bad++;
    }
    PT_MSG(t, "d loss / d ctx: %d of %d off, worst %.2e", bad, N * C, worst);
    PT_CHECK(t, bad == 0);
    ppd_flow_destroy(&f);
}

/* NSF images round-trip; a version-2 image (before the kind existed) loads
   as the MAF it is; bad kinds / bins are refused. */
static void test_nsf_io(pt *t) {
    ppd_flow f, g;
    ppd_flow_desc fd;
    ppd_buf b, b2;
    ppd_rd rd;
    float th[6] = { 0.1f, -0.4f, 1.2f, 0.3f, -2.0f, 0.8f }, cx[3] = { 0.2f, -0.1f, 0.5f }, l1[3], l2[3];
    ppd_err e;
    memset(&fd, 0, sizeof fd);
    fd.d = 2; fd.c = 1; fd.n_hidden = 8; fd.n_transforms = 2; fd.seed = 4; fd.kind = PPD_FLOW_NSF; fd.n_bins = 6;
    PT_OK(t, ppd_flow_create(&f, &fd, NULL));
    scramble(&f, 5, 0.5f);
    PT_CHECK(t, f.npf == 17 && f.nb == 6 && f.tb == 5.0);
    memset(&b, 0, sizeof b);
    PT_OK(t, ppd_flow_serialize(&f, &b));
    memset(&rd, 0, sizeof rd); rd.p = b.data; rd.len = b.len;
    PT_OK(t, ppd_flow_deserialize(&g, &rd, NULL, NULL));
    PT_CHECK(t, g.kind == PPD_FLOW_NSF && g.nb == 6 && g.tb == 5.0);
    PT_OK(t, ppd_flow_log_prob(&f, 3, th, cx, l1, 1, NULL));
    PT_OK(t, ppd_flow_log_prob(&g, 3, th, cx, l2, 1, NULL));
    PT_CHECK(t, memcmp(l1, l2, sizeof l1) == 0);
    ppd_flow_destroy(&g);
    /* corrupt bin count in the header -> format error, not a crash */
    {
        int32_t one = 1;
        memcpy(b.data + 8 + 7 * 4, &one, 4);
        memset(&rd, 0, sizeof rd); rd.p = b.data; rd.len = b.len;
        PT_EQ_STATUS(t, ppd_flow_deserialize(&g, &rd, NULL, &e), PPD_ERR_FORMAT);
    }
    ppd_buf_free(&b);
    ppd_flow_destroy(&f);
    /* a MAF is written as version 2 (what builds before the kind read), and loads */
    fd.kind = PPD_FLOW_MAF; fd.n_bins = 0;
    PT_OK(t, ppd_flow_create(&f, &fd, NULL));
    scramble(&f, 6, 0.5f);
    memset(&b, 0, sizeof b); memset(&b2, 0, sizeof b2);
    PT_OK(t, ppd_flow_serialize(&f, &b));
    {
        const unsigned char *u = (const unsigned char *)b.data + 4;   /* little-endian on disk */
        uint32_t ver = (uint32_t)u[0] | (uint32_t)u[1] << 8 | (uint32_t)u[2] << 16 | (uint32_t)u[3] << 24;
        PT_CHECK(t, ver == 2u);
        ppd_buf_put(&b2, b.data, b.len);
    }
    memset(&rd, 0, sizeof rd); rd.p = b2.data; rd.len = b2.len;
    PT_OK(t, ppd_flow_deserialize(&g, &rd, NULL, NULL));
    PT_CHECK(t, g.kind == PPD_FLOW_MAF && g.npf == 2);
    PT_OK(t, ppd_flow_log_prob(&f, 3, th, cx, l1, 1, NULL));
    PT_OK(t, ppd_flow_log_prob(&g, 3, th, cx, l2, 1, NULL));
    PT_CHECK(t, memcmp(l1, l2, sizeof l1) == 0);
    ppd_flow_destroy(&g); ppd_flow_destroy(&f);
    ppd_buf_free(&b); ppd_buf_free(&b2);
    fd.kind = 2;
    PT_EQ_STATUS(t, ppd_flow_create(&f, &fd, &e), PPD_ERR_INVALID_ARG);
    fd.kind = PPD_FLOW_NSF; fd.n_bins = 1;
    PT_EQ_STATUS(t, ppd_flow_create(&f, &fd, &e), PPD_ERR_INVALID_ARG);
    fd.n_bins = 0; fd.tail_bound = -1.0;
    PT_EQ_STATUS(t, ppd_flow_create(&f, &fd, &e), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, !strcmp(ppd_flow_kind_name(PPD_FLOW_NSF), "nsf") && ppd_flow_kind_name(2) == NULL);
}

/* The exact edge posteriors of sbi/toy_edge (tests/test_sbi.c: the same
   10,000 simulations from the same seeds), here for the NSF on x in the
   prior's logit space. theta ~ U([-1, 1]^2), x0 = theta0^2 + 0.03 n0,
   x1 = theta1 + 0.05 n1; the posterior factorises, each marginal is exact
   on a grid. A: x = (0.85, 0): theta0 bimodal at +-0.922 (modes 0.016 wide,
   5 widths from the edges); B: x = (0, 1.02): theta1 piled against the edge.
   Distance: the worse marginal Wasserstein-1 / exact sd. Thresholds: the
   sbi-style PyTorch MAF (tools/toy_edge_peer.py, seed 0, same data) reaches
   0.60 (A) and 0.70 (B), mode weight 0.487, and rejects 6.5% / 48% of its
   draws; the NSF must do at least as well (distance < 0.60 / 0.70), keep
   the A mode weight within 0.05 of 1/2 and every sample inside the box
   (no rejection). Measured: docs/calibration.md. 10,000
   simulations train in ~8 CPU-s: full size only with --long; the default
   2,000 checks A alone. */
static double te_post(int which, int obs, double th) {
    if (which == 0) { double x = obs == 0 ? 0.85 : 0.0, r = (x - th * th) / 0.03; return exp(-0.5 * r * r); }
    { double x = obs == 0 ? 0.0 : 1.02, r = (x - th) / 0.05; return exp(-0.5 * r * r); }
}
static double te_w1(const float *smp, int ns, int which, int obs) {
    enum { G = 4000 };
    static double pdf[G], cs[G];
    double z = 0.0, mu = 0.0, var = 0.0, w = 0.0, c = 0.0, h = 2.0 / G;
    int i, k;
    for (i = 0; i < G; i++) { pdf[i] = te_post(which, obs, -1.0 + (i + 0.5) * h); z += pdf[i]; cs[i] = 0.0; }
    for (i = 0; i < G; i++) { pdf[i] /= z; mu += pdf[i] * (-1.0 + (i + 0.5) * h); }
    for (i = 0; i < G; i++) { double d = -1.0 + (i + 0.5) * h - mu; var += pdf[i] * d * d; }
    for (k = 0; k < ns; k++) {
        int b = (int)floor(((double)smp[2 * k + which] + 1.0) / h);
        cs[b < 0 ? 0 : (b >= G ? G - 1 : b)] += 1.0 / ns;
    }
    for (i = 0; i < G; i++) { c += pdf[i]; if (i) cs[i] += cs[i - 1]; w += fabs(cs[i] - c) * h; }
    return w / sqrt(var);
}
static void test_nsf_toy_edge(pt *t) {
    int n = pt_long ? 10000 : 2000, i, ns = pt_long ? 20000 : 4000, o, out = 0;
    float *th = (float *)malloc(sizeof(float) * n * 2), *x = (float *)malloc(sizeof(float) * n * 2);
    float *smp = (float *)malloc(sizeof(float) * ns * 2);
    float xo[2][2] = { { 0.85f, 0.0f }, { 0.0f, 1.02f } };
    double lo[2] = { -1.0, -1.0 }, hi[2] = { 1.0, 1.0 };
    const double thr_dist[2] = { 0.60, 0.70 }, thr_mode = 0.05;
    int pk[2] = { PPD_PRIOR_BOX, PPD_PRIOR_BOX };
    ppd_flow f;
    ppd_flow_desc fd;
    ppd_flow_train_desc td;
    ppd_flow_trainer tr;
    ppd_rng r;
    ppd_err err;
    ppd_rng_seed(&r, 2026, 17);
    for (i = 0; i < n; i++) {
        th[2 * i] = (float)(-1.0 + 2.0 * ppd_rng_uniform(&r)); th[2 * i + 1] = (float)(-1.0 + 2.0 * ppd_rng_uniform(&r));
        x[2 * i] = (float)((double)th[2 * i] * (double)th[2 * i] + 0.03 * ppd_rng_normal(&r));
        x[2 * i + 1] = (float)((double)th[2 * i + 1] + 0.05 * ppd_rng_normal(&r));
    }
    memset(&fd, 0, sizeof fd);
    fd.d = 2; fd.c = 2; fd.seed = 5; fd.kind = PPD_FLOW_NSF;
    fd.prior_kind = pk; fd.prior_lo = lo; fd.prior_hi = hi;
    PT_OK(t, ppd_flow_create(&f, &fd, &err));
    memset(&td, 0, sizeof td);
    td.seed = 6;
    if (pt_quick) td.max_epochs = 8;   /* C++/ASan runs: the code paths, not the accuracy */
    if (!PT_OK(t, ppd_flow_fit(&f, &td, n, th, x, &tr, &err))) { PT_MSG(t, "%s", err.msg); ppd_flow_destroy(&f); free(th); free(x); free(smp); return; }
    PT_MSG(t, "%d simulations: %d epochs (best %d, val log q %.3f)", n, tr.epoch, tr.best_epoch, tr.best_val);
    ppd_flow_trainer_destroy(&tr);
    for (o = 0; o < 2; o++) {
        double w0, w1, mode = 0.0;
        ppd_rng_seed(&r, 99, (uint64_t)o);
        if (!PT_OK(t, ppd_flow_sample(&f, xo[o], ns, &r, NULL, smp, NULL, NULL, 1, &err))) break;
        for (i = 0; i < ns; i++) {
            out += !(smp[2 * i] >= -1.0f && smp[2 * i] <= 1.0f && smp[2 * i + 1] >= -1.0f && smp[2 * i + 1] <= 1.0f);
            mode += smp[2 * i] > 0.0f;
        }
        mode /= ns;
        w0 = te_w1(smp, ns, 0, o); w1 = te_w1(smp, ns, 1, o);
        PT_MSG(t, "obs %c: W1/sd theta0 %.3f theta1 %.3f; mode weight theta0 > 0: %.3f", 'A' + o, w0, w1, mode);
        /* default size (2,000): the bimodal A already within the peer's
           10,000-simulation bounds; the edge-piled B needs the full data */
        if (!pt_quick && (pt_long || o == 0)) {
            PT_CHECK(t, (w0 > w1 ? w0 : w1) < thr_dist[o]);
            if (o == 0) PT_CHECK(t, fabs(mode - 0.5) < thr_mode);
        }
    }
    PT_CHECK(t, out == 0);
    ppd_flow_destroy(&f);
    free(th); free(x); free(smp);
}

/* ppdsbi train --flow nsf --bins K writes a model whose flow is that NSF
   (the option reaches the library through ppd_sbi_desc.flow); bad values
   are usage errors (exit 1). */
static void test_nsf_cli(pt *t) {
    char dir[] = "/tmp/ppdsbi_test_nsf_XXXXXX", path[512], cmd[1024];
    float th[200 * 2], x[200 * 2];
    size_t shp[2] = { 200, 2 };
    ppd_sbi_model m;
    ppd_err e;
    int i;
    if (!mkdtemp(dir)) { PT_CHECK(t, 0 && "mkdtemp"); return; }
    fill_normal(th, 400, 81);
    for (i = 0; i < 400; i++) x[i] = th[i] + 0.1f * th[i ^ 1];
    snprintf(path, sizeof path, "%s/theta.npy", dir); PT_OK(t, ppd_npy_save(path, th, 2, shp, NULL));
    snprintf(path, sizeof path, "%s/x.npy", dir); PT_OK(t, ppd_npy_save(path, x, 2, shp, NULL));
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/m.ppd --no-encoder --prior gaussian --flow nsf --bins 7 "
             "--max-epochs-flow 2 --hidden 8 > %s/log 2>&1", dir, dir, dir);
    PT_CHECK(t, pt_cli(cmd) == 0);
    snprintf(path, sizeof path, "%s/m.ppd", dir);
    if (PT_OK(t, ppd_sbi_load(&m, path, NULL, &e))) {
        PT_CHECK(t, m.flow.kind == PPD_FLOW_NSF && m.flow.nb == 7 && m.flow.npf == 20 && m.flow.tb == 5.0);
        ppd_sbi_destroy(&m);
    }
    snprintf(cmd, sizeof cmd, "grep -q 'flow: .*nsf' %s/log", dir);   /* 'flow: nsf, ...' or 'flow: ensemble of K nsf flows' */
    PT_CHECK(t, pt_cli(cmd) == 0);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/m.ppd --no-encoder --prior gaussian --max-epochs-flow 1 --hidden 8 > /dev/null 2>&1", dir, dir);
    PT_CHECK(t, pt_cli(cmd) == 0);
    if (PT_OK(t, ppd_sbi_load(&m, path, NULL, &e))) {
        PT_CHECK(t, m.flow.kind == PPD_FLOW_NSF && m.n_flows == PPD_SBI_DEFAULT_FLOWS);   /* the defaults */
        ppd_sbi_destroy(&m);
    }
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/m2.ppd --prior gaussian --flow spline > /dev/null 2>&1", dir, dir);
    PT_CHECK(t, pt_cli(cmd) == 1);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/m2.ppd --prior gaussian --flow nsf --bins 1 > /dev/null 2>&1", dir, dir);
    PT_CHECK(t, pt_cli(cmd) == 1);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/m2.ppd --prior gaussian --flow maf --bins 8 > /dev/null 2>&1", dir, dir);
    PT_CHECK(t, pt_cli(cmd) == 1);   /* --bins with --flow maf */
    snprintf(cmd, sizeof cmd, "rm -rf %s", dir);
    PT_CHECK(t, pt_cli(cmd) == 0);
}

const pt_case pt_suite_flow[] = {
    { "masks", test_masks },
    { "autoregressive", test_autoregressive },
    { "invertible", test_invertible },
    { "logdet", test_logdet },
    { "normalised", test_normalised },
    { "truncation", test_truncation },
    { "grad_fd", test_grad_fd },
    { "threads", test_threads },
    { "threads_bitwise", test_threads_bitwise },
    { "train", test_train },
    { "resume", test_resume },
    { "nan", test_nan },
    { "progress", test_progress },
    { "prior_normalised", test_prior_normalised },
    { "prior_jacobian", test_prior_jacobian },
    { "prior_samples", test_prior_samples },
    { "prior_errors", test_prior_errors },
    { "train_threads", test_train_threads },
    { "nsf_closed_form", test_nsf_closed_form },
    { "nsf_spline_shape", test_nsf_spline_shape },
    { "nsf_spline_grad", test_nsf_spline_grad },
    { "nsf_ks", test_nsf_ks },
    { "nsf_ctx_grad", test_nsf_ctx_grad },
    { "nsf_io", test_nsf_io },
    { "nsf_autoregressive", test_nsf_autoregressive },
    { "nsf_invertible", test_nsf_invertible },
    { "nsf_logdet", test_nsf_logdet },
    { "nsf_normalised", test_nsf_normalised },
    { "nsf_grad_fd", test_nsf_grad_fd },
    { "nsf_threads", test_nsf_threads },
    { "nsf_threads_bitwise", test_nsf_threads_bitwise },
    { "nsf_train", test_nsf_train },
    { "nsf_resume", test_nsf_resume },
    { "nsf_train_threads", test_nsf_train_threads },
    { "nsf_toy_edge", test_nsf_toy_edge },
    { "nsf_cli", test_nsf_cli },
    { 0, 0 }
};

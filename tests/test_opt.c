/* >>ad optimiser tests: Adam (torch semantics) against an independent
   double-precision re-implementation, Adam minimising Rosenbrock, 1Cycle
   against the test vectors of ml.md 4.2 and against the formula coded here
   separately, and clip_grad_norm. */
#include "pt.h"
#include "../ppdsbi.h"
#include <stdlib.h>

/* ---- 1Cycle ----------------------------------------------------------- */
static void test_onecycle_vectors(pt *T) {
    /* ml.md 4.2: max_lr 5e-3, T = 100, torch defaults */
    static const double v[][3] = {
        { 0, 2.0e-4, 0.95 }, { 1, 2.1406890283e-4, 0.9497068979 }, { 10, 1.4758197423e-3, 0.9234204220 },
        { 29, 5.0e-3, 0.85 }, { 30, 4.9974826764e-3, 0.8500503467 }, { 64, 2.5000100000e-3, 0.90 },
        { 98, 2.5373235774e-6, 0.9499496533 }, { 99, 2.0e-8, 0.95 } };
    ppd_onecycle_desc d;
    double lr, m;
    size_t i;
    memset(&d, 0, sizeof d);
    d.max_lr = 5e-3; d.total_steps = 100;
    for (i = 0; i < sizeof v / sizeof v[0]; i++) {
        PT_OK(T, ppd_onecycle_get(&d, (long)v[i][0], &lr, &m));
        PT_NEAR(T, lr, v[i][1], 1e-9, 1e-15);   /* vectors carry 11 digits */
        PT_NEAR(T, m, v[i][2], 1e-9, 1e-12);
    }
    /* per-batch schedule of ml.md: T = 100 * 148, peak at s = 4439 */
    d.total_steps = 14800;
    PT_OK(T, ppd_onecycle_get(&d, 4439, &lr, &m));
    PT_NEAR(T, lr, 5e-3, 1e-12, 0);
    PT_NEAR(T, m, 0.85, 1e-12, 0);
    PT_OK(T, ppd_onecycle_get(&d, 4438, &lr, NULL));
    PT_CHECK(T, lr < 5e-3);
    PT_OK(T, ppd_onecycle_get(&d, 14799, &lr, &m));
    PT_NEAR(T, lr, 2e-8, 1e-9, 0);
    /* out of range and bad descs */
    PT_EQ_STATUS(T, ppd_onecycle_get(&d, 14801, &lr, &m), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(T, ppd_onecycle_get(&d, -1, &lr, &m), PPD_ERR_INVALID_ARG);
    d.max_lr = 0;
    PT_EQ_STATUS(T, ppd_onecycle_get(&d, 0, &lr, &m), PPD_ERR_INVALID_ARG);
}

/* The torch formula, written out independently of the library:
   phases (end_step, lr a->b, momentum a->b), pct measured from the previous end. */
static double ref_anneal(int lin, double a, double b, double p) {
    return lin ? a + p * (b - a) : b + 0.5 * (a - b) * (1.0 + cos(3.14159265358979323846 * p));
}
static void ref_onecycle(double max_lr, long T, double pct, int three, int lin, long s, double *lr, double *mom) {
    double lr0 = max_lr / 25.0, lrmin = lr0 / 1e4;
    double e1 = pct * (double)T - 1.0, e2 = three ? 2.0 * pct * (double)T - 2.0 : (double)T - 1.0, e3 = (double)T - 1.0;
    double x = (double)s;
    if (x <= e1) { *lr = ref_anneal(lin, lr0, max_lr, x / e1); *mom = ref_anneal(lin, 0.95, 0.85, x / e1); }
    else if (!three) { double p = (x - e1) / (e2 - e1); *lr = ref_anneal(lin, max_lr, lrmin, p); *mom = ref_anneal(lin, 0.85, 0.95, p); }
    else if (x <= e2) { double p = (x - e1) / (e2 - e1); *lr = ref_anneal(lin, max_lr, lr0, p); *mom = ref_anneal(lin, 0.85, 0.95, p); }
    else { double p = (x - e2) / (e3 - e2); *lr = ref_anneal(lin, lr0, lrmin, p); *mom = 0.95; }
}

static void test_onecycle_formula(pt *T) {
    ppd_onecycle_desc d;
    int three, lin, bad = 0;
    long s, Ts[3] = { 100, 37, 1000 };
    int q;
    double lr, m, rl, rm;
    for (q = 0; q < 3; q++)
        for (three = 0; three < 2; three++)
            for (lin = 0; lin < 2; lin++) {
                memset(&d, 0, sizeof d);
                d.max_lr = 0.01; d.total_steps = Ts[q]; d.pct_start = q == 1 ? 0.25 : 0.3;
                d.three_phase = three; d.linear_anneal = lin;
                for (s = 0; s < Ts[q]; s++) {
                    if (ppd_onecycle_get(&d, s, &lr, &m) != PPD_OK) { bad++; continue; }
                    ref_onecycle(0.01, Ts[q], d.pct_start, three, lin, s, &rl, &rm);
                    if (fabs(lr - rl) > 1e-12 * 0.01 || fabs(m - rm) > 1e-12) bad++;
                }
            }
    PT_CHECK(T, bad == 0);
    /* lr rises monotonically to the peak then falls (cosine, two-phase) */
    memset(&d, 0, sizeof d);
    d.max_lr = 1.0; d.total_steps = 50;
    {
        double prev = 0;
        int mono = 1;
        for (s = 0; s < 50; s++) {
            ppd_onecycle_get(&d, s, &lr, &m);
            if (s <= 14 && lr < prev) mono = 0;
            if (s > 14 && lr > prev) mono = 0;
            prev = lr;
        }
        PT_CHECK(T, mono);
    }
    d.no_cycle_momentum = 1;
    PT_OK(T, ppd_onecycle_get(&d, 10, &lr, &m));
    PT_NEAR(T, m, 0.95, 0, 1e-15);
}

/* ---- Adam --------------------------------------------------------------- */
static void test_adam_matches_reference(pt *T) {
    /* double re-implementation of torch.optim.Adam, beta1 changing per step */
    enum { N = 5, STEPS = 40 };
    float p[N], g[N], m[N], v[N];
    double rp[N], rm[N] = { 0 }, rv[N] = { 0 };
    ppd_adam opt;
    ppd_adam_desc d;
    ppd_onecycle_desc oc;
    int i, s, mode;
    for (mode = 0; mode < 3; mode++) {
        memset(&d, 0, sizeof d);
        d.eps = 1e-6f;
        if (mode >= 1) d.weight_decay = 0.1f;
        d.decoupled = mode == 2;
        PT_OK(T, ppd_adam_init(&opt, &d, N, m, v));
        PT_NEAR(T, opt.d.beta2, 0.999, 1e-7, 0);
        memset(&oc, 0, sizeof oc);
        oc.max_lr = 0.05; oc.total_steps = STEPS;
        for (i = 0; i < N; i++) { p[i] = 0.3f * (float)i - 0.5f; rp[i] = p[i]; rm[i] = rv[i] = 0; }
        for (s = 1; s <= STEPS; s++) {
            double lr, b1, bc1, bc2;
            ppd_onecycle_get(&oc, s - 1, &lr, &b1);
            for (i = 0; i < N; i++) g[i] = (float)(sin(3.0 * s + i) * (1.0 + i));
            PT_OK(T, ppd_adam_step(&opt, p, g, (float)lr, (float)b1));
            b1 = (float)b1; lr = (float)lr;   /* the library sees the float values */
            bc1 = 1.0 - pow(b1, s); bc2 = 1.0 - pow((double)0.999f, s);
            for (i = 0; i < N; i++) {
                double gi = g[i];
                if (mode == 1) gi += (double)0.1f * rp[i];
                if (mode == 2) rp[i] *= 1.0 - lr * (double)0.1f;
                rm[i] = b1 * rm[i] + (1.0 - b1) * gi;
                rv[i] = (double)0.999f * rv[i] + (1.0 - (double)0.999f) * gi * gi;
                rp[i] -= lr / bc1 * rm[i] / (sqrt(rv[i]) / sqrt(bc2) + (double)1e-6f);
            }
        }
        for (i = 0; i < N; i++) PT_NEAR(T, p[i], rp[i], 1e-4, 1e-5);
        PT_CHECK(T, opt.t == STEPS);
    }
    /* step 1 closed form: theta -= lr * g / (|g| + eps) (bias corrections cancel) */
    {
        float p1 = 1.0f, g1 = 0.25f, m1, v1;
        ppd_adam o;
        PT_OK(T, ppd_adam_init(&o, NULL, 1, &m1, &v1));
        PT_OK(T, ppd_adam_step(&o, &p1, &g1, 1e-3f, 0.9f));
        PT_NEAR(T, p1, 1.0 - 1e-3 * 0.25 / (0.25 + 1e-8), 1e-7, 0);
    }
}

static void test_adam_errors(pt *T) {
    float p[2] = { 1, 2 }, g[2] = { 0.5f, NAN }, m[2], v[2];
    ppd_adam opt;
    ppd_adam_desc d;
    PT_OK(T, ppd_adam_init(&opt, NULL, 2, m, v));
    PT_EQ_STATUS(T, ppd_adam_step(&opt, p, g, 1e-3f, 0.9f), PPD_ERR_NOT_FINITE);
    PT_CHECK(T, p[0] == 1.0f && p[1] == 2.0f && opt.t == 0 && m[0] == 0.0f);
    PT_CHECK(T, strstr(opt.err.msg, "grad[1]") != NULL);
    PT_EQ_STATUS(T, ppd_adam_step(&opt, p, g, 1e-3f, 1.0f), PPD_ERR_INVALID_ARG);
    memset(&d, 0, sizeof d);
    d.beta2 = 1.5f;
    PT_EQ_STATUS(T, ppd_adam_init(&opt, &d, 2, m, v), PPD_ERR_INVALID_ARG);
    PT_CHECK(T, strstr(opt.err.msg, "beta2") != NULL);
}

/* Rosenbrock f = (1-x)^2 + 100 (y-x^2)^2 from (-1.5, 2): Adam with a
   1Cycle schedule reaches the minimum (1, 1) to 1e-4. */
static void test_adam_rosenbrock(pt *T) {
    float p[2] = { -1.5f, 2.0f }, g[2], m[2], v[2];
    ppd_adam opt;
    ppd_onecycle_desc oc;
    long s, n = 20000;
    double f;
    PT_OK(T, ppd_adam_init(&opt, NULL, 2, m, v));
    memset(&oc, 0, sizeof oc);
    oc.max_lr = 2e-2; oc.total_steps = n;
    for (s = 0; s < n; s++) {
        double x = p[0], y = p[1], lr, b1;
        g[0] = (float)(-2.0 * (1.0 - x) - 400.0 * x * (y - x * x));
        g[1] = (float)(200.0 * (y - x * x));
        ppd_onecycle_get(&oc, s, &lr, &b1);
        if (ppd_adam_step(&opt, p, g, (float)lr, (float)b1) != PPD_OK) break;
    }
    PT_CHECK(T, s == n);
    f = (1.0 - (double)p[0]) * (1.0 - (double)p[0]) + 100.0 * ((double)p[1] - (double)p[0] * (double)p[0]) * ((double)p[1] - (double)p[0] * (double)p[0]);
    PT_MSG(T, "after %ld steps: x=%.7f y=%.7f f=%.3g", n, (double)p[0], (double)p[1], f);
    PT_NEAR(T, p[0], 1.0, 0, 1e-4);
    PT_NEAR(T, p[1], 1.0, 0, 1e-4);
    PT_CHECK(T, f < 1e-8);
}

/* ---- clipping --------------------------------------------------------------- */
static void test_clip_grad_norm(pt *T) {
    float g[2] = { 3.0f, 4.0f }, tn = 0, bad[2] = { 1.0f, INFINITY };
    PT_OK(T, ppd_clip_grad_norm(g, 2, 10.0f, &tn));
    PT_NEAR(T, tn, 5.0, 1e-7, 0);
    PT_CHECK(T, g[0] == 3.0f && g[1] == 4.0f);        /* below max: untouched */
    PT_OK(T, ppd_clip_grad_norm(g, 2, 1.0f, &tn));
    PT_NEAR(T, g[0], 3.0 / (5.0 + 1e-6), 1e-7, 0);    /* torch: max_norm / (total + 1e-6) */
    PT_NEAR(T, g[1], 4.0 / (5.0 + 1e-6), 1e-7, 0);
    PT_NEAR(T, sqrt((double)g[0] * (double)g[0] + (double)g[1] * (double)g[1]), 1.0, 1e-6, 0);
    {   /* torch scales whenever max/(total+1e-6) < 1, even at the limit */
        double tot = sqrt((double)g[0] * (double)g[0] + (double)g[1] * (double)g[1]), g0 = g[0];
        PT_OK(T, ppd_clip_grad_norm(g, 2, 1.0f, NULL));
        PT_NEAR(T, g[0], g0 / ((double)(float)tot + 1e-6), 1e-6, 0);
        PT_CHECK(T, (double)g[0] < g0);
    }
    PT_EQ_STATUS(T, ppd_clip_grad_norm(bad, 2, 1.0f, &tn), PPD_ERR_NOT_FINITE);
    PT_EQ_STATUS(T, ppd_clip_grad_norm(g, 2, 0.0f, &tn), PPD_ERR_INVALID_ARG);
}

const pt_case pt_suite_opt[] = {
    { "onecycle_vectors", test_onecycle_vectors },
    { "onecycle_formula", test_onecycle_formula },
    { "adam_matches_reference", test_adam_matches_reference },
    { "adam_errors", test_adam_errors },
    { "adam_rosenbrock", test_adam_rosenbrock },
    { "clip_grad_norm", test_clip_grad_norm },
    { 0, 0 }
};

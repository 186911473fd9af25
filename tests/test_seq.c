/* >>seq: truncated sequential NPE against a closed-form posterior. */
#include "pt.h"
#include "../ppdsbi.h"
#include <stdlib.h>

/* Gaussian linear task: theta ~ U[-5, 5]^3, x = A theta + N(0, s^2 I). The
   posterior sd (~0.05) is 1/200 of the prior width, so the box cuts a
   negligible mass (> 50 sd away) and the posterior is N(mu, S) with
   S = s^2 (A^T A)^-1, mu = (A^T A)^-1 A^T x. */
enum { SQ_D = 3 };
static const double sq_A[SQ_D][SQ_D] = { { 1.0, 0.5, 0.0 }, { 0.0, 1.0, 0.5 }, { 0.3, 0.0, 1.0 } };
static const double sq_s = 0.05, sq_B = 5.0;

static ppd_status sq_sim(void *user, const double *th, int d, float *x, int l, ppd_rng *rng, ppd_err *err) {
    int i, j;
    (void)user; (void)err;
    if (d != SQ_D || l != SQ_D) return PPD_ERR_SHAPE;
    for (i = 0; i < SQ_D; i++) {
        double v = 0.0;
        for (j = 0; j < SQ_D; j++) v += sq_A[i][j] * th[j];
        x[i] = (float)(v + sq_s * ppd_rng_normal(rng));
    }
    return PPD_OK;
}
static ppd_status sq_prior(void *user, ppd_rng *rng, double *th, int d) {
    int j;
    (void)user;
    for (j = 0; j < d; j++) th[j] = sq_B * (2.0 * ppd_rng_uniform(rng) - 1.0);
    return PPD_OK;
}
static ppd_status sq_prior_lp(void *user, const double *th, int d, double *lp) {
    int j;
    (void)user;
    for (j = 0; j < d; j++) if (!(fabs(th[j]) <= sq_B)) { *lp = -INFINITY; return PPD_OK; }
    *lp = -d * log(2.0 * sq_B);
    return PPD_OK;
}

/* 3x3 inverse by cofactors */
static void sq_inv3(double a[3][3], double o[3][3]) {
    double det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0]) +
                 a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
    int i, j;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) {
            int r0 = (j + 1) % 3, r1 = (j + 2) % 3, c0 = (i + 1) % 3, c1 = (i + 2) % 3;
            o[i][j] = (a[r0][c0] * a[r1][c1] - a[r0][c1] * a[r1][c0]) / det;
        }
}

/* exact posterior mean mu and covariance S for x */
static void sq_exact(const float *x, double mu[3], double S[3][3]) {
    double AtA[3][3], inv[3][3], Atx[3];
    int i, j, k;
    for (i = 0; i < 3; i++) {
        Atx[i] = 0.0;
        for (k = 0; k < 3; k++) Atx[i] += sq_A[k][i] * (double)x[k];
        for (j = 0; j < 3; j++) { AtA[i][j] = 0.0; for (k = 0; k < 3; k++) AtA[i][j] += sq_A[k][i] * sq_A[k][j]; }
    }
    sq_inv3(AtA, inv);
    for (i = 0; i < 3; i++) {
        mu[i] = 0.0;
        for (j = 0; j < 3; j++) { mu[i] += inv[i][j] * Atx[j]; S[i][j] = sq_s * sq_s * inv[i][j]; }
    }
}

/* worst |mean error| in exact-posterior sds and worst |log variance ratio|
   over the parameters */
static void sq_moments(const float *smp, int n, const double mu[3], double S[3][3], double *zmax, double *lvmax) {
    int i, j;
    *zmax = 0.0; *lvmax = 0.0;
    for (j = 0; j < 3; j++) {
        double m = 0.0, v = 0.0;
        for (i = 0; i < n; i++) m += (double)smp[i * 3 + j];
        m /= n;
        for (i = 0; i < n; i++) v += ((double)smp[i * 3 + j] - m) * ((double)smp[i * 3 + j] - m);
        v /= n - 1;
        if (fabs(m - mu[j]) / sqrt(S[j][j]) > *zmax) *zmax = fabs(m - mu[j]) / sqrt(S[j][j]);
        if (fabs(log(v / S[j][j])) > *lvmax) *lvmax = fabs(log(v / S[j][j]));
    }
}

/* KL( N(m, C) || N(mu, S) ) of the samples' Gaussian fit against the exact posterior */
static double sq_kl(const float *smp, int n, const double mu[3], double S[3][3]) {
    double m[3] = { 0, 0, 0 }, C[3][3], Si[3][3], tr = 0.0, q = 0.0, dC, dS;
    int i, j, k;
    for (i = 0; i < n; i++) for (j = 0; j < 3; j++) m[j] += (double)smp[i * 3 + j];
    for (j = 0; j < 3; j++) m[j] /= n;
    for (j = 0; j < 3; j++)
        for (k = 0; k < 3; k++) {
            C[j][k] = 0.0;
            for (i = 0; i < n; i++) C[j][k] += ((double)smp[i * 3 + j] - m[j]) * ((double)smp[i * 3 + k] - m[k]);
            C[j][k] /= n - 1;
        }
    sq_inv3(S, Si);
    for (j = 0; j < 3; j++)
        for (k = 0; k < 3; k++) { tr += Si[j][k] * C[k][j]; q += (m[j] - mu[j]) * Si[j][k] * (m[k] - mu[k]); }
    dC = C[0][0] * (C[1][1] * C[2][2] - C[1][2] * C[2][1]) - C[0][1] * (C[1][0] * C[2][2] - C[1][2] * C[2][0]) +
         C[0][2] * (C[1][0] * C[2][1] - C[1][1] * C[2][0]);
    dS = S[0][0] * (S[1][1] * S[2][2] - S[1][2] * S[2][1]) - S[0][1] * (S[1][0] * S[2][2] - S[1][2] * S[2][0]) +
         S[0][2] * (S[1][0] * S[2][1] - S[1][1] * S[2][0]);
    return 0.5 * (tr + q - 3.0 + log(dS / dC));
}

static void sq_desc(ppd_seq_desc *q, const double *lo, const double *hi) {
    memset(q, 0, sizeof *q);
    q->sbi.no_encoder = 1; q->sbi.seed = 3; q->sbi.lo = lo; q->sbi.hi = hi; q->sbi.test_frac = -1.0f;
    q->sim = sq_sim; q->prior = sq_prior; q->prior_log_prob = sq_prior_lp;
    q->d = SQ_D; q->l = SQ_D; q->seed = 11; q->n_samples = 4000;
    if (pt_quick) q->sbi.n_flows = 1;   /* C++ / sanitizer runs: one MAF, the ensemble is tested at full speed */
}

/* exact samples of N(mu, S) */
static void sq_draw(const double mu[3], double S[3][3], int n, ppd_rng *r, float *out) {
    double L[3][3] = { { 0 } };
    int i, j, k;
    for (j = 0; j < 3; j++) {
        double s = S[j][j];
        for (k = 0; k < j; k++) s -= L[j][k] * L[j][k];
        L[j][j] = sqrt(s);
        for (i = j + 1; i < 3; i++) {
            double t = S[i][j];
            for (k = 0; k < j; k++) t -= L[i][k] * L[j][k];
            L[i][j] = t / L[j][j];
        }
    }
    for (i = 0; i < n; i++) {
        double z[3];
        for (j = 0; j < 3; j++) z[j] = ppd_rng_normal(r);
        for (j = 0; j < 3; j++) { double v = mu[j]; for (k = 0; k <= j; k++) v += L[j][k] * z[k]; out[i * 3 + j] = (float)v; }
    }
}

static void test_gaussian_linear(pt *t) {
    double lo[SQ_D], hi[SQ_D], mu[3], S[3][3], th0[3] = { 0.7, -1.2, 1.9 }, kl1, kl3, kl_exact, z3, lv3;
    float xo[SQ_D], *smp, *ex;
    int ns = 4000, i, *in, n_in = 0, budget = pt_quick ? 600 : 1500, R = 3;
    ppd_seq_desc q;
    ppd_seq_report rep;
    ppd_sbi_model m1, m3;
    ppd_seq_region g;
    ppd_rng r;
    ppd_err err;
    smp = (float *)malloc(sizeof(float) * (size_t)ns * SQ_D);
    ex = (float *)malloc(sizeof(float) * (size_t)ns * 5 * SQ_D);
    in = (int *)malloc(sizeof(int) * (size_t)ns * 5);
    if (!PT_CHECK(t, smp && ex && in)) { free(smp); free(ex); free(in); return; }
    for (i = 0; i < SQ_D; i++) { lo[i] = -sq_B; hi[i] = sq_B; }
    ppd_rng_seed(&r, 5, 0);
    PT_OK(t, sq_sim(NULL, th0, SQ_D, xo, SQ_D, &r, NULL));
    sq_exact(xo, mu, S);
    /* R rounds of budget / R; with --long also one round on the whole
       budget (amortised NPE), which must be clearly worse */
    memset(&m1, 0, sizeof m1);
    if (pt_long) {
        sq_desc(&q, lo, hi);
        q.n_rounds = 1; q.n_per_round = budget;
        if (!PT_OK(t, ppd_seq_train(&m1, xo, &q, NULL, NULL, &rep, &err))) { PT_MSG(t, "%s", err.msg); goto out; }
    }
    sq_desc(&q, lo, hi);
    q.n_rounds = R; q.n_per_round = budget / R;
    if (!PT_OK(t, ppd_seq_train(&m3, xo, &q, NULL, NULL, &rep, &err))) { PT_MSG(t, "%s", err.msg); ppd_sbi_destroy(&m1); goto out; }
    PT_CHECK(t, rep.n_rounds == R && rep.n_total == budget);
    for (i = 1; i < R; i++) {
        PT_MSG(t, "round %d: sampler %d, log q >= %.2f, prior mass %.2g, acceptance %.3g, bound exceeded %ld", i + 1,
               rep.round[i].sampler, rep.round[i].threshold, rep.round[i].prior_mass, rep.round[i].acceptance, rep.round[i].bound_exceeded);
        PT_CHECK(t, rep.round[i].acceptance > 0.0 && rep.round[i].bound_exceeded == 0);
    }
    /* the later rounds shrink the proposal far below the prior: in this task
       the posterior's prior mass is ~1e-6, round 2's region holds ~1e-3 */
    PT_CHECK(t, rep.round[R - 1].prior_mass < 0.05);
    ppd_rng_seed(&r, 6, 0);
    kl1 = (double)NAN;
    if (pt_long) {
        PT_OK(t, ppd_sbi_posterior_sample(&m1, xo, ns, &r, smp, NULL, NULL, 1, &err));
        kl1 = sq_kl(smp, ns, mu, S);
    }
    PT_OK(t, ppd_sbi_posterior_sample(&m3, xo, ns, &r, smp, NULL, NULL, 1, &err));
    kl3 = sq_kl(smp, ns, mu, S);
    sq_moments(smp, ns, mu, S, &z3, &lv3);
    PT_MSG(t, "%d rounds: worst mean error %.3f sd, worst |log var ratio| %.3f (Monte Carlo sd of %d samples: %.3f, %.3f)", R, z3, lv3,
           ns, 1.0 / sqrt(ns), sqrt(2.0 / ns));
    /* the yardstick: the same estimate from ns exact samples (its bias is
       ~ (d + d(d+1)/2) / (2 ns) = 0.001 here) */
    sq_draw(mu, S, ns, &r, ex);
    kl_exact = sq_kl(ex, ns, mu, S);
    PT_MSG(t, "budget %d: KL(fit || exact) one round %.4f, %d rounds %.4f, exact samples %.4f", budget, kl1, R, kl3, kl_exact);
    PT_CHECK(t, kl_exact < 0.01);
    if (!pt_quick) {
        PT_CHECK(t, kl3 < 0.1);
        PT_CHECK(t, z3 < 0.25 && lv3 < 0.25);
        if (pt_long) PT_CHECK(t, kl1 > 3.0 * kl3);
    }
    /* the region the final model would truncate to holds the exact
       posterior's mass: >= 0.999 minus 3 binomial sd for 5 ns draws */
    PT_OK(t, ppd_seq_region_init(&g, &m3, xo, 1e-4, 4000, 0.25, sq_prior_lp, NULL, &r, 1, &err));
    sq_draw(mu, S, ns * 5, &r, ex);
    PT_OK(t, ppd_seq_region_contains(&g, ns * 5, ex, in, NULL, 1, &err));
    for (i = 0; i < ns * 5; i++) n_in += in[i];
    PT_MSG(t, "exact posterior mass inside the final region: %.5f", (double)n_in / (ns * 5));
    if (!pt_quick) PT_CHECK(t, (double)n_in / (ns * 5) >= 0.999 - 3.0 * sqrt(0.001 * 0.999 / (ns * 5)));
    ppd_seq_region_destroy(&g);
    ppd_sbi_destroy(&m1);
    ppd_sbi_destroy(&m3);
out:
    free(smp); free(ex); free(in);
}

/* same seed and threads -> same bits; bad inputs -> status and message */
static void test_seq_bad_and_determinism(pt *t) {
    double lo[SQ_D], hi[SQ_D];
    float xo[SQ_D] = { 0.1f, 0.2f, -0.3f }, s1[300 * SQ_D], s2[300 * SQ_D], th[400 * SQ_D], x[400 * SQ_D];
    ppd_seq_desc q;
    ppd_seq_report rep;
    ppd_sbi_model m;
    ppd_rng r;
    ppd_err err;
    int i, k;
    for (i = 0; i < SQ_D; i++) { lo[i] = -sq_B; hi[i] = sq_B; }
    for (k = 0; k < 2; k++) {
        sq_desc(&q, lo, hi);
        q.n_rounds = 2; q.n_per_round = 200; q.sbi.flow_train.max_epochs = 3; q.n_threads = 2; q.sbi.n_threads = 2;
        if (!PT_OK(t, ppd_seq_train(&m, xo, &q, th, x, &rep, &err))) { PT_MSG(t, "%s", err.msg); return; }
        ppd_rng_seed(&r, 1, 0);
        PT_OK(t, ppd_sbi_posterior_sample(&m, xo, 300, &r, k ? s2 : s1, NULL, NULL, 1, &err));
        ppd_sbi_destroy(&m);
    }
    PT_CHECK(t, memcmp(s1, s2, sizeof s1) == 0);
    /* an ensemble's region tests the mixture's log q, the density sampled */
    sq_desc(&q, lo, hi);
    q.n_rounds = 1; q.n_per_round = 200; q.sbi.flow_train.max_epochs = 3; q.sbi.n_flows = 2;
    if (PT_OK(t, ppd_seq_train(&m, xo, &q, NULL, NULL, NULL, &err))) {
        ppd_seq_region g;
        float lq[300], lm[300], xr[300 * SQ_D];
        int in[300], n_box = 0, n_eq = 0;
        PT_CHECK(t, m.n_flows == 2);
        ppd_rng_seed(&r, 2, 0);
        if (PT_OK(t, ppd_seq_region_init(&g, &m, xo, 1e-4, 300, 0.25, NULL, NULL, &r, 1, &err))) {
            PT_OK(t, ppd_sbi_posterior_sample(&m, xo, 300, &r, s1, NULL, NULL, 1, &err));
            for (i = 0; i < 300; i++) memcpy(xr + i * SQ_D, xo, sizeof xo);
            PT_OK(t, ppd_seq_region_contains(&g, 300, s1, in, lq, 1, &err));
            PT_OK(t, ppd_sbi_log_prob(&m, xr, 300, s1, lm, 1, &err));
            for (i = 0; i < 300; i++) {
                if (!isfinite(lq[i])) continue;
                n_box++;
                n_eq += fabsf(lq[i] - lm[i]) <= 1e-4f * (1.0f + fabsf(lm[i]));
            }
            PT_MSG(t, "ensemble of 2: %d of %d rows in the box have log q = the mixture's", n_eq, n_box);
            PT_CHECK(t, n_box > 250 && n_eq == n_box);
            ppd_seq_region_destroy(&g);
        }
        ppd_sbi_destroy(&m);
    }
    for (i = 200; i < 400; i++)   /* round 2 stays in the prior box */
        PT_CHECK(t, fabsf(th[i * SQ_D]) <= 5.0f && fabsf(th[i * SQ_D + 1]) <= 5.0f && fabsf(th[i * SQ_D + 2]) <= 5.0f);
    sq_desc(&q, lo, hi); q.n_per_round = 200; q.n_rounds = -1;
    PT_EQ_STATUS(t, ppd_seq_train(&m, xo, &q, NULL, NULL, NULL, &err), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, strstr(err.msg, "n_rounds") != NULL);
    q.n_rounds = 2; q.n_per_round = 50;
    PT_EQ_STATUS(t, ppd_seq_train(&m, xo, &q, NULL, NULL, NULL, &err), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, strstr(err.msg, "budget too small") != NULL);
    q.n_per_round = 200; xo[1] = NAN;
    PT_EQ_STATUS(t, ppd_seq_train(&m, xo, &q, NULL, NULL, NULL, &err), PPD_ERR_NOT_FINITE);
    PT_CHECK(t, strstr(err.msg, "x_obs[1]") != NULL);
    xo[1] = 0.2f; q.sim = NULL;
    PT_EQ_STATUS(t, ppd_seq_train(&m, xo, &q, NULL, NULL, NULL, &err), PPD_ERR_INVALID_ARG);
    q.sim = sq_sim; q.prior = NULL;
    PT_EQ_STATUS(t, ppd_seq_train(&m, xo, &q, NULL, NULL, NULL, &err), PPD_ERR_SHAPE);
    q.prior = sq_prior; q.prior_log_prob = NULL; q.sampler = PPD_SEQ_BOX;
    PT_EQ_STATUS(t, ppd_seq_train(&m, xo, &q, NULL, NULL, NULL, &err), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_seq_train(NULL, xo, &q, NULL, NULL, NULL, &err), PPD_ERR_INVALID_ARG);
    sq_desc(&q, lo, hi); q.n_per_round = 200; q.sbi.checkpoint = "seq.ckpt";
    PT_EQ_STATUS(t, ppd_seq_train(&m, xo, &q, NULL, NULL, NULL, &err), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, strstr(err.msg, "checkpoint") != NULL);
    q.sbi.checkpoint = NULL; q.n_per_round = 2000000000L; q.n_rounds = 30;   /* 5.8e10 rows: no overflow, refused */
    PT_EQ_STATUS(t, ppd_seq_train(&m, xo, &q, NULL, NULL, NULL, &err), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, strstr(err.msg, "do not fit") != NULL);
    q.n_per_round = 200; q.n_rounds = 2;
    for (i = 0; i < 200 * SQ_D; i++) { th[i] = 0.1f; x[i] = 0.2f; }
    x[7] = INFINITY; q.init_theta = th; q.init_x = x;
    PT_EQ_STATUS(t, ppd_seq_train(&m, xo, &q, NULL, NULL, NULL, &err), PPD_ERR_NOT_FINITE);
    PT_CHECK(t, strstr(err.msg, "init_x[7]") != NULL);
    PT_EQ_STATUS(t, ppd_seq_region_init(NULL, NULL, xo, 1e-4, 0, 0.25, NULL, NULL, &r, 1, &err), PPD_ERR_INVALID_ARG);
}

const pt_case pt_suite_seq[] = {
    { "gaussian_linear", test_gaussian_linear },
    { "bad_and_determinism", test_seq_bad_and_determinism },
    { 0, 0 }
};

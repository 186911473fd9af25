/* >>sbc mcmc + c2st tests.
   Sampler: closed-form targets (9-D correlated Gaussian, a banana, a bimodal
   mixture) checked against exact means, covariances and mode weights within
   the Monte Carlo error computed from the chain's own integrated
   autocorrelation time of each statistic; the autocorrelation time against
   the AR(1) closed form tau = (1 + phi) / (1 - phi); determinism across
   thread counts; bad inputs.
   C2ST: two samples of one distribution -> 0.5 within noise; disjoint ->
   ~1; a mean shift s of a unit Gaussian -> the Bayes accuracy Phi(s/2), so
   monotone in s. */
#define _POSIX_C_SOURCE 200809L
#include "pt.h"
#include "../ppdsbi.h"
#include <stdlib.h>
#include <sys/wait.h>

/* ---- targets ------------------------------------------------------------ */

typedef struct { int d; double mu[9], P[81]; } gauss_t;   /* mean, precision */

static ppd_status lp_gauss(void *u, const double *th, int d, double *lp, ppd_err *e) {
    const gauss_t *g = (const gauss_t *)u;
    int i, j;
    double q = 0.0;
    (void)e;
    for (i = 0; i < d; i++)
        for (j = 0; j < d; j++) q += (th[i] - g->mu[i]) * g->P[i * d + j] * (th[j] - g->mu[j]);
    *lp = -0.5 * q;
    return PPD_OK;
}

/* banana (Haario et al. 1999 twisted Gaussian): theta1 ~ N(0, 1),
   theta2 | theta1 ~ N(b (theta1^2 - 1), 1), b = 1: E = (0, 0),
   Var = (1, 1 + 2 b^2), Cov = 0. */
static ppd_status lp_banana(void *u, const double *th, int d, double *lp, ppd_err *e) {
    double r = th[1] - (th[0] * th[0] - 1.0);
    (void)u; (void)d; (void)e;
    *lp = -0.5 * th[0] * th[0] - 0.5 * r * r;
    return PPD_OK;
}

/* 0.3 N((-2, 0), I) + 0.7 N((2, 0), I): P(theta1 < 0) = 0.3 Phi(2) + 0.7 Phi(-2), E theta1 = 0.8 */
static ppd_status lp_mix(void *u, const double *th, int d, double *lp, ppd_err *e) {
    double a = -0.5 * ((th[0] + 2) * (th[0] + 2) + th[1] * th[1]), b = -0.5 * ((th[0] - 2) * (th[0] - 2) + th[1] * th[1]);
    double m = a > b ? a : b;
    (void)u; (void)d; (void)e;
    *lp = m + log(0.3 * exp(a - m) + 0.7 * exp(b - m));
    return PPD_OK;
}

static double Phi(double x) { return 0.5 * erfc(-x / sqrt(2.0)); }

static void ball(double *init, int W, int d, double c, double s, uint64_t seed) {
    ppd_rng r;
    int k;
    ppd_rng_seed(&r, seed, 99);
    for (k = 0; k < W * d; k++) init[k] = c + s * ppd_rng_normal(&r);
}

/* Mean of f over the chain and its MC standard error from f's own tau. */
static void stat_err(const ppd_mcmc *ch, const double *fv, double *mean, double *se) {
    size_t n = (size_t)ch->n_kept * ch->n_walkers, i;
    double m = 0.0, v = 0.0, tau;
    ppd_err e;
    for (i = 0; i < n; i++) m += fv[i];
    m /= (double)n;
    for (i = 0; i < n; i++) v += (fv[i] - m) * (fv[i] - m);
    v /= (double)(n - 1);
    if (ppd_mcmc_autocorr_time(fv, ch->n_kept, ch->n_walkers, 1, 0, 5.0, &tau, NULL, &e) != PPD_OK) tau = NAN;
    if (tau < 1.0) tau = 1.0;
    *mean = m;
    *se = sqrt(v * tau / (double)n);   /* tau in kept rows */
}

static void test_autocorr_ar1(pt *t) {
    /* x_t = phi x_{t-1} + eps: rho(k) = phi^k, tau = (1 + phi)/(1 - phi) */
    enum { N = 20000, W = 8 };
    static const double phis[] = { 0.0, 0.5, 0.9 };
    double *x = (double *)malloc(sizeof(double) * N * W), tau;
    int ip, k;
    long i;
    ppd_rng r;
    ppd_err e;
    if (!PT_CHECK(t, x != NULL)) return;
    for (ip = 0; ip < 3; ip++) {
        double phi = phis[ip], want = (1 + phi) / (1 - phi);
        ppd_rng_seed(&r, 5, (uint64_t)ip);
        for (k = 0; k < W; k++) {
            double v = ppd_rng_normal(&r) / sqrt(1 - phi * phi);
            for (i = 0; i < N; i++) { v = phi * v + ppd_rng_normal(&r); x[i * W + k] = v; }
        }
        PT_OK(t, ppd_mcmc_autocorr_time(x, N, W, 1, 0, 5.0, &tau, NULL, &e));
        /* the estimator's relative sd is ~ sqrt(2 (2M+1)/(N W)) ~ 2% here */
        PT_NEAR(t, tau, want, 0.08, 0.08);
    }
    for (i = 0; i < N * W; i++) x[i] = 1.0;
    PT_EQ_STATUS(t, ppd_mcmc_autocorr_time(x, N, W, 1, 0, 5.0, &tau, NULL, &e), PPD_ERR_NOT_FINITE);
    PT_EQ_STATUS(t, ppd_mcmc_autocorr_time(x, 1, W, 1, 0, 5.0, &tau, NULL, &e), PPD_ERR_INVALID_ARG);
    free(x);
}

/* the 9-D target of both Gaussian tests: Sigma_ij = s_i s_j 0.7^|i-j| with
   scales 0.3 .. 3, mean i - 4; precision by Gauss-Jordan */
static void gauss9_target(gauss_t *gp, double S[81]) {
    enum { D = 9 };
    double A[81];
    int i, j, k;
    gp->d = D;
    for (i = 0; i < D; i++) {
        double si = 0.3 * pow(10.0, i / 8.0);
        gp->mu[i] = i - 4.0;
        for (j = 0; j < D; j++) S[i * D + j] = si * 0.3 * pow(10.0, j / 8.0) * pow(0.7, abs(i - j));
    }
    memcpy(A, S, sizeof A);
    for (i = 0; i < D * D; i++) gp->P[i] = (i / D == i % D);
    for (i = 0; i < D; i++) {
        double piv = A[i * D + i];
        for (j = 0; j < D; j++) { A[i * D + j] /= piv; gp->P[i * D + j] /= piv; }
        for (k = 0; k < D; k++) if (k != i) {
            double f = A[k * D + i];
            for (j = 0; j < D; j++) { A[k * D + j] -= f * A[i * D + j]; gp->P[k * D + j] -= f * gp->P[i * D + j]; }
        }
    }
}

static void test_gauss9_closed_form(pt *t) {
    enum { D = 9, W = 36 };
    gauss_t g;
    double S[81], init[W * D], *fv;
    int i, j, bad_mean = 0, bad_cov = 0;
    ppd_mcmc_desc md;
    ppd_mcmc ch;
    ppd_err e;
    size_t n, r;
    gauss9_target(&g, S);
    ball(init, W, D, 0.0, 1.0, 3);
    memset(&md, 0, sizeof md);
    md.d = D; md.n_walkers = W; md.n_steps = pt_quick ? 6000 : 12000; md.n_burn = 2000; md.thin = 4;
    md.logp = lp_gauss; md.user = &g; md.init = init; md.seed = 11;
    if (!PT_OK(t, ppd_mcmc_run(&ch, &md, &e))) { PT_MSG(t, "%s", e.msg); return; }
    PT_MSG(t, "acceptance %.3f, tau_max %.1f steps, n_steps/tau %.0f, converged %d", ch.acceptance, ch.tau_max,
           ch.n_steps / ch.tau_max, ch.converged);
    PT_CHECK(t, ch.converged);
    PT_CHECK(t, ch.acceptance > 0.15 && ch.acceptance < 0.6);
    n = (size_t)ch.n_kept * W;
    fv = (double *)malloc(sizeof(double) * n);
    if (!PT_CHECK(t, fv != NULL)) { ppd_mcmc_free(&ch); return; }
    for (i = 0; i < D; i++) {
        double m, se;
        /* the library's own mcse agrees with the per-statistic one */
        for (r = 0; r < n; r++) fv[r] = ch.chain[r * D + i];
        stat_err(&ch, fv, &m, &se);
        PT_NEAR(t, ch.mcse[i], se, 0.05, 0);
        if (fabs(ch.mean[i] - g.mu[i]) > 4.5 * ch.mcse[i]) { bad_mean++; PT_MSG(t, "mean %d: %g vs %g (mcse %g)", i, ch.mean[i], g.mu[i], ch.mcse[i]); }
        for (j = 0; j <= i; j++) {
            for (r = 0; r < n; r++) fv[r] = (ch.chain[r * D + i] - g.mu[i]) * (ch.chain[r * D + j] - g.mu[j]);
            stat_err(&ch, fv, &m, &se);
            if (fabs(m - S[i * D + j]) > 4.5 * se) { bad_cov++; PT_MSG(t, "cov %d,%d: %g vs %g (se %g)", i, j, m, S[i * D + j], se); }
        }
    }
    PT_CHECK(t, bad_mean == 0);
    PT_CHECK(t, bad_cov == 0);
    free(fv);
    ppd_mcmc_free(&ch);
}

/* independence moves: q = N(mu + 0.5 sd, (1.5 sd)^2 (x) the target's
   correlation) -- wrong centre and width on purpose: the chain must still
   give the exact moments, only mixing depends on q */
typedef struct { int d; double m[9], L[81], ldet; } gq_t;   /* mean, lower Cholesky of the covariance, log det L */
static ppd_status q_gauss_lp(void *u, const double *x, int d, double *lq) {
    const gq_t *q = (const gq_t *)u;
    double z[9], s = 0.0;
    int i, k;
    for (i = 0; i < d; i++) {
        double v = x[i] - q->m[i];
        for (k = 0; k < i; k++) v -= q->L[i * d + k] * z[k];
        z[i] = v / q->L[i * d + i];
        s += z[i] * z[i];
    }
    *lq = -0.5 * s - q->ldet - 0.5 * d * log(2.0 * 3.14159265358979323846);
    return PPD_OK;
}
static ppd_status q_gauss_sample(void *u, ppd_rng *r, double *y, int d, double *lq) {
    const gq_t *q = (const gq_t *)u;
    double z[9];
    int i, k;
    for (i = 0; i < d; i++) z[i] = ppd_rng_normal(r);
    for (i = 0; i < d; i++) { y[i] = q->m[i]; for (k = 0; k <= i; k++) y[i] += q->L[i * d + k] * z[k]; }
    return q_gauss_lp(u, y, d, lq);
}

static void test_indep_gauss9(pt *t) {
    enum { D = 9, W = 36 };
    gauss_t g;
    gq_t q;
    double S[81], init[W * D];
    int i, j, k, bad_mean = 0, bad_cov = 0;
    long plain_tau;
    ppd_mcmc_desc md;
    ppd_mcmc ch;
    ppd_err e;
    size_t n, r;
    q.d = D;
    gauss9_target(&g, S);
    /* q's covariance 1.5^2 S, its Cholesky factor */
    memset(q.L, 0, sizeof q.L);
    q.ldet = 0.0;
    for (j = 0; j < D; j++) {
        double v = 2.25 * S[j * D + j];
        for (k = 0; k < j; k++) v -= q.L[j * D + k] * q.L[j * D + k];
        q.L[j * D + j] = sqrt(v);
        q.ldet += log(q.L[j * D + j]);
        for (i = j + 1; i < D; i++) {
            double w = 2.25 * S[i * D + j];
            for (k = 0; k < j; k++) w -= q.L[i * D + k] * q.L[j * D + k];
            q.L[i * D + j] = w / q.L[j * D + j];
        }
        q.m[j] = g.mu[j] + 0.5 * sqrt(S[j * D + j]);
    }
    ball(init, W, D, 0.0, 1.0, 3);
    memset(&md, 0, sizeof md);
    md.d = D; md.n_walkers = W; md.n_steps = 3000; md.n_burn = 500;
    md.logp = lp_gauss; md.user = &g; md.init = init; md.seed = 17;
    md.p_indep = 0.5; md.q_sample = q_gauss_sample; md.q_log_prob = q_gauss_lp; md.q_user = &q;
    if (!PT_OK(t, ppd_mcmc_run(&ch, &md, &e))) { PT_MSG(t, "%s", e.msg); return; }
    PT_MSG(t, "acceptance %.3f (independence %.3f of %ld), tau_max %.1f steps, n_steps/tau %.0f, converged %d", ch.acceptance,
           ch.acceptance_indep, ch.n_indep, ch.tau_max, ch.n_steps / ch.tau_max, ch.converged);
    PT_CHECK(t, ch.converged);
    PT_CHECK(t, ch.n_indep > 0.45 * W * md.n_steps && ch.n_indep < 0.55 * W * md.n_steps);
    PT_CHECK(t, ch.acceptance_indep > 0.01 && ch.acceptance_indep < 0.9);
    n = (size_t)ch.n_kept * W;
    for (i = 0; i < D; i++) {
        if (fabs(ch.mean[i] - g.mu[i]) > 4.5 * ch.mcse[i]) { bad_mean++; PT_MSG(t, "mean %d: %g vs %g (mcse %g)", i, ch.mean[i], g.mu[i], ch.mcse[i]); }
        for (j = 0; j <= i; j++) {
            double *fv = (double *)malloc(sizeof(double) * n), m, se;
            if (!PT_CHECK(t, fv != NULL)) { ppd_mcmc_free(&ch); return; }
            for (r = 0; r < n; r++) fv[r] = (ch.chain[r * D + i] - g.mu[i]) * (ch.chain[r * D + j] - g.mu[j]);
            stat_err(&ch, fv, &m, &se);
            free(fv);
            if (fabs(m - S[i * D + j]) > 4.5 * se) { bad_cov++; PT_MSG(t, "cov %d,%d: %g vs %g (se %g)", i, j, m, S[i * D + j], se); }
        }
    }
    PT_CHECK(t, bad_mean == 0);
    PT_CHECK(t, bad_cov == 0);
    plain_tau = (long)ch.tau_max;
    {   /* the same bits at 1 and 2 threads (each walker draws q from its own stream) */
        ppd_mcmc c1, c2;
        md.n_steps = 200; md.n_burn = -1;
        if (PT_OK(t, ppd_mcmc_run(&c1, &md, &e))) {
            md.n_threads = 2;
            if (PT_OK(t, ppd_mcmc_run(&c2, &md, &e))) {
                PT_CHECK(t, memcmp(c2.chain, c1.chain, sizeof(double) * 200 * W * D) == 0 && c2.n_indep == c1.n_indep);
                ppd_mcmc_free(&c2);
            }
            ppd_mcmc_free(&c1);
        }
        md.n_threads = 1; md.n_steps = 3000; md.n_burn = 500;
    }
    /* the point of the move: the plain stretch chain of the same length mixes slower */
    ppd_mcmc_free(&ch);
    md.p_indep = 0.0;
    if (!PT_OK(t, ppd_mcmc_run(&ch, &md, &e))) { PT_MSG(t, "%s", e.msg); return; }
    PT_MSG(t, "stretch only: tau_max %.1f steps (with independence moves %ld)", ch.tau_max, plain_tau);
    PT_CHECK(t, ch.tau_max > 2.0 * (double)plain_tau);
    PT_CHECK(t, ch.n_indep == 0 && isnan(ch.acceptance_indep));
    ppd_mcmc_free(&ch);
    /* bad configuration */
    md.p_indep = 1.0;
    PT_EQ_STATUS(t, ppd_mcmc_run(&ch, &md, &e), PPD_ERR_INVALID_ARG);
    md.p_indep = 0.5; md.q_log_prob = NULL;
    PT_EQ_STATUS(t, ppd_mcmc_run(&ch, &md, &e), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, strstr(e.msg, "p_indep") != NULL);
}

static void test_banana_closed_form(pt *t) {
    enum { D = 2, W = 32 };
    double init[W * D], *fv, m, se;
    ppd_mcmc_desc md;
    ppd_mcmc ch;
    ppd_err e;
    size_t n, r;
    ball(init, W, D, 0.0, 0.5, 4);
    memset(&md, 0, sizeof md);
    md.d = D; md.n_walkers = W; md.n_steps = 20000; md.n_burn = 2000; md.thin = 2;
    md.logp = lp_banana; md.init = init; md.seed = 12;
    if (!PT_OK(t, ppd_mcmc_run(&ch, &md, &e))) { PT_MSG(t, "%s", e.msg); return; }
    PT_MSG(t, "acceptance %.3f, tau %.1f %.1f, converged %d", ch.acceptance, ch.tau[0], ch.tau[1], ch.converged);
    PT_CHECK(t, ch.converged);
    PT_CHECK(t, fabs(ch.mean[0]) < 4.5 * ch.mcse[0]);
    PT_CHECK(t, fabs(ch.mean[1]) < 4.5 * ch.mcse[1]);
    n = (size_t)ch.n_kept * W;
    fv = (double *)malloc(sizeof(double) * n);
    if (!PT_CHECK(t, fv != NULL)) { ppd_mcmc_free(&ch); return; }
    for (r = 0; r < n; r++) fv[r] = ch.chain[r * D] * ch.chain[r * D];
    stat_err(&ch, fv, &m, &se);
    PT_NEAR(t, m, 1.0, 0, 4.5 * se);
    for (r = 0; r < n; r++) fv[r] = ch.chain[r * D + 1] * ch.chain[r * D + 1];
    stat_err(&ch, fv, &m, &se);
    PT_MSG(t, "E theta2^2 = %.4f +- %.4f (exact 3)", m, se);
    PT_NEAR(t, m, 3.0, 0, 4.5 * se);
    for (r = 0; r < n; r++) fv[r] = ch.chain[r * D] * ch.chain[r * D + 1];
    stat_err(&ch, fv, &m, &se);
    PT_NEAR(t, m, 0.0, 0, 4.5 * se);
    free(fv);
    ppd_mcmc_free(&ch);
}

static void test_bimodal_mode_weights(pt *t) {
    enum { D = 2, W = 32 };
    double init[W * D], *fv, m, se, want = 0.3 * Phi(2.0) + 0.7 * Phi(-2.0);
    ppd_mcmc_desc md;
    ppd_mcmc ch;
    ppd_err e;
    size_t n, r;
    ball(init, W, D, 0.0, 3.0, 5);
    memset(&md, 0, sizeof md);
    md.d = D; md.n_walkers = W; md.n_steps = pt_quick ? 30000 : 60000; md.n_burn = 3000; md.thin = 5;
    md.logp = lp_mix; md.init = init; md.seed = 13;
    if (!PT_OK(t, ppd_mcmc_run(&ch, &md, &e))) { PT_MSG(t, "%s", e.msg); return; }
    n = (size_t)ch.n_kept * W;
    fv = (double *)malloc(sizeof(double) * n);
    if (!PT_CHECK(t, fv != NULL)) { ppd_mcmc_free(&ch); return; }
    for (r = 0; r < n; r++) fv[r] = ch.chain[r * D] < 0.0;
    stat_err(&ch, fv, &m, &se);
    PT_MSG(t, "P(theta1 < 0) = %.4f +- %.4f (exact %.4f); tau %.0f steps, n_steps/tau %.0f, converged %d",
           m, se, want, ch.tau[0], ch.n_steps / ch.tau_max, ch.converged);
    PT_CHECK(t, ch.converged);
    PT_NEAR(t, m, want, 0, 4.5 * se);
    PT_CHECK(t, se < 0.02);          /* the test can tell 0.3 from 0.5 or 0.1 */
    PT_NEAR(t, ch.mean[0], 0.8, 0, 4.5 * ch.mcse[0]);
    free(fv);
    ppd_mcmc_free(&ch);
}

static void test_deterministic_threads(pt *t) {
    enum { D = 2, W = 16 };
    double init[W * D];
    ppd_mcmc_desc md;
    ppd_mcmc a, b, c;
    ppd_err e;
    ball(init, W, D, 0.0, 0.5, 6);
    memset(&md, 0, sizeof md);
    md.d = D; md.n_walkers = W; md.n_steps = 500; md.logp = lp_banana; md.init = init; md.seed = 3;
    PT_OK(t, ppd_mcmc_run(&a, &md, &e));
    md.n_threads = 2;
    PT_OK(t, ppd_mcmc_run(&b, &md, &e));
    md.seed = 4;
    PT_OK(t, ppd_mcmc_run(&c, &md, &e));
    PT_CHECK(t, a.chain && b.chain && !memcmp(a.chain, b.chain, sizeof(double) * (size_t)a.n_kept * W * D));
    PT_CHECK(t, a.chain && c.chain && memcmp(a.chain, c.chain, sizeof(double) * (size_t)a.n_kept * W * D) != 0);
    PT_CHECK(t, a.n_kept == 500 && a.n_burn == 250 && a.n_evals == (long)W * 751);
    /* 500 steps of a banana: far from 50 tau -> not converged */
    PT_MSG(t, "short chain: tau_max %.1f, n_steps/tau %.1f, converged %d", a.tau_max, a.n_steps / a.tau_max, a.converged);
    PT_CHECK(t, !a.converged);
    ppd_mcmc_free(&a); ppd_mcmc_free(&b); ppd_mcmc_free(&c);
}

static ppd_status lp_halfplane(void *u, const double *th, int d, double *lp, ppd_err *e) {
    (void)u; (void)d; (void)e;
    *lp = th[0] > 0 ? -0.5 * (th[0] * th[0] + th[1] * th[1]) : -(double)INFINITY;
    return PPD_OK;
}
static ppd_status lp_nan(void *u, const double *th, int d, double *lp, ppd_err *e) {
    (void)u; (void)d; (void)e;
    *lp = th[0] > 3.0 ? (double)NAN : -0.5 * th[0] * th[0];
    return PPD_OK;
}
static ppd_status lp_fail(void *u, const double *th, int d, double *lp, ppd_err *e) {
    (void)u; (void)d; (void)th;
    *lp = 0;
    return ppd_err_set(e, PPD_ERR_NO_CONVERGE, "user model failed");
}

static void test_mcmc_bad_inputs(pt *t) {
    enum { D = 2, W = 8 };
    double init[W * D];
    ppd_mcmc_desc md;
    ppd_mcmc ch;
    ppd_err e;
    int k;
    ball(init, W, D, 1.0, 0.1, 7);
    memset(&md, 0, sizeof md);
    md.d = D; md.n_walkers = W; md.n_steps = 100; md.logp = lp_halfplane; md.init = init;
    PT_EQ_STATUS(t, ppd_mcmc_run(NULL, &md, &e), PPD_ERR_INVALID_ARG);
    md.n_walkers = 7;
    PT_EQ_STATUS(t, ppd_mcmc_run(&ch, &md, &e), PPD_ERR_INVALID_ARG);
    md.n_walkers = 2;
    PT_EQ_STATUS(t, ppd_mcmc_run(&ch, &md, &e), PPD_ERR_INVALID_ARG);
    md.n_walkers = W; md.a = 0.5;
    PT_EQ_STATUS(t, ppd_mcmc_run(&ch, &md, &e), PPD_ERR_INVALID_ARG);
    md.a = 0; md.init = NULL;
    PT_EQ_STATUS(t, ppd_mcmc_run(&ch, &md, &e), PPD_ERR_INVALID_ARG);
    md.init = init; init[5] = NAN;
    PT_EQ_STATUS(t, ppd_mcmc_run(&ch, &md, &e), PPD_ERR_INVALID_ARG);
    init[5] = 1.0; init[6] = -1.0;     /* walker 3 outside the support */
    PT_EQ_STATUS(t, ppd_mcmc_run(&ch, &md, &e), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, strstr(e.msg, "walker 3") != NULL);
    init[6] = 1.0;
    /* -inf outside the support is fine: walkers never leave it */
    if (PT_OK(t, ppd_mcmc_run(&ch, &md, &e))) {
        for (k = 0; k < (int)(ch.n_kept * W); k++) if (!(ch.chain[k * D] > 0)) break;
        PT_CHECK(t, k == (int)(ch.n_kept * W));
        ppd_mcmc_free(&ch);
    }
    md.logp = lp_nan; md.n_steps = 2000;
    PT_EQ_STATUS(t, ppd_mcmc_run(&ch, &md, &e), PPD_ERR_NOT_FINITE);
    PT_CHECK(t, ch.chain == NULL);
    md.logp = lp_fail;
    PT_EQ_STATUS(t, ppd_mcmc_run(&ch, &md, &e), PPD_ERR_NO_CONVERGE);
    PT_CHECK(t, strstr(e.msg, "user model failed") != NULL);
}

/* ---- C2ST --------------------------------------------------------------- */

static void gauss_sample(float *x, long n, int d, double shift0, uint64_t seed) {
    ppd_rng r;
    long i;
    ppd_rng_seed(&r, seed, 1);
    for (i = 0; i < n * d; i++) x[i] = (float)(ppd_rng_normal(&r) + ((i % d) == 0 ? shift0 : 0.0));
}

static void test_c2st_same_and_disjoint(pt *t) {
    enum { N = 1000, D = 3 };
    static float a[N * D], b[N * D];
    double acc, folds[5];
    ppd_c2st_desc cd;
    ppd_err e;
    memset(&cd, 0, sizeof cd);
    cd.seed = 1;
    cd.max_epochs = pt_quick ? 60 : 150;
    gauss_sample(a, N, D, 0.0, 1);
    gauss_sample(b, N, D, 0.0, 2);
    PT_OK(t, ppd_c2st(a, N, b, N, D, &cd, &acc, folds, &e));
    PT_MSG(t, "same distribution: %.4f (folds %.3f %.3f %.3f %.3f %.3f)", acc, folds[0], folds[1], folds[2], folds[3], folds[4]);
    PT_NEAR(t, acc, 0.5, 0, 0.05);    /* sd of the accuracy over 2000 test points: 0.011 */
    gauss_sample(b, N, D, 6.0, 3);
    PT_OK(t, ppd_c2st(a, N, b, N, D, &cd, &acc, NULL, &e));
    PT_MSG(t, "shift 6 sd: %.4f (Bayes %.4f)", acc, Phi(3.0));
    PT_CHECK(t, acc > 0.98);
}

static void test_c2st_monotone_bayes(pt *t) {
    enum { N = 1000, D = 2 };
    static float a[N * D], b[N * D];
    static const double shifts[] = { 0.5, 1.0, 2.0 };
    double acc, prev = 0.0;
    ppd_c2st_desc cd;
    ppd_err e;
    int i;
    memset(&cd, 0, sizeof cd);
    cd.seed = 2;
    cd.max_epochs = pt_quick ? 60 : 150;
    gauss_sample(a, N, D, 0.0, 4);
    for (i = 0; i < 3; i++) {
        gauss_sample(b, N, D, shifts[i], 5 + (uint64_t)i);
        PT_OK(t, ppd_c2st(a, N, b, N, D, &cd, &acc, NULL, &e));
        PT_MSG(t, "shift %.1f: C2ST %.4f, Bayes accuracy Phi(s/2) %.4f", shifts[i], acc, Phi(shifts[i] / 2));
        PT_NEAR(t, acc, Phi(shifts[i] / 2), 0, 0.04);
        PT_CHECK(t, acc > prev);
        prev = acc;
    }
}

/* Regularised lower incomplete gamma P(a, z) by its series (z moderate). */
static double gamma_p(double a, double z) {
    double term = 1.0 / a, sum = term;
    int n;
    for (n = 1; n < 500 && term > 1e-17 * sum; n++) { term *= z / (a + n); sum += term; }
    return exp(-z + a * log(z) - lgamma(a)) * sum;
}
/* A posterior that is right but r times too wide: N(0, I) against N(0, r^2 I)
   in D dimensions. The Bayes classifier thresholds |x|^2 at
   c = 2 D ln r / (1 - 1/r^2), so its accuracy is 1/2 + (P(D/2, c/2) -
   P(D/2, c/(2 r^2)))/2: the floor C2ST puts under an NPE that is only too
   wide (0.58 at r = 1.1, 0.71 at 1.3, 0.92 at 2 for D = 9). The sbi
   benchmark's classifier, on 2 x 2,000 samples, stays below it (0.655 and
   0.898 measured), so a C2ST is a lower bound on how distinguishable two
   samples are: allowed 0.08 under the Bayes accuracy, and above it only by
   2.5 sd of an accuracy over 4,000 points. */
static void test_c2st_width_bayes(pt *t) {
    enum { N = 2000, D = 9 };
    static float a[N * D], b[N * D];
    static const double ratios[] = { 1.3, 2.0 };
    double acc, bayes, c;
    ppd_c2st_desc cd;
    ppd_err e;
    int i;
    long k;
    memset(&cd, 0, sizeof cd);
    cd.seed = 3;
    cd.max_epochs = pt_quick ? 60 : 150;
    gauss_sample(a, N, D, 0.0, 8);
    for (i = 0; i < 2; i++) {
        double r = ratios[i];
        gauss_sample(b, N, D, 0.0, 9 + (uint64_t)i);
        for (k = 0; k < (long)N * D; k++) b[k] = (float)(r * (double)b[k]);
        c = 2.0 * D * log(r) / (1.0 - 1.0 / (r * r));
        bayes = 0.5 + 0.5 * (gamma_p(0.5 * D, 0.5 * c) - gamma_p(0.5 * D, 0.5 * c / (r * r)));
        PT_OK(t, ppd_c2st(a, N, b, N, D, &cd, &acc, NULL, &e));
        PT_MSG(t, "sd ratio %.1f in %d-D: C2ST %.4f, Bayes accuracy %.4f", r, D, acc, bayes);
        PT_CHECK(t, acc > bayes - 0.08 && acc < bayes + 0.025);
    }
}

static void test_c2st_deterministic_bad(pt *t) {
    enum { N = 200, D = 2 };
    static float a[N * D], b[N * D];
    double x, y;
    ppd_c2st_desc cd;
    ppd_err e;
    memset(&cd, 0, sizeof cd);
    cd.seed = 9; cd.max_epochs = 20;
    gauss_sample(a, N, D, 0.0, 1);
    gauss_sample(b, N, D, 1.0, 2);
    PT_OK(t, ppd_c2st(a, N, b, N, D, &cd, &x, NULL, &e));
    PT_OK(t, ppd_c2st(a, N, b, N, D, &cd, &y, NULL, &e));
    PT_CHECK(t, x == y);
    PT_EQ_STATUS(t, ppd_c2st(a, 3, b, N, D, &cd, &x, NULL, &e), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_c2st(a, N, b, N, 0, &cd, &x, NULL, &e), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_c2st(NULL, N, b, N, D, &cd, &x, NULL, &e), PPD_ERR_INVALID_ARG);
    cd.n_folds = 1;
    PT_EQ_STATUS(t, ppd_c2st(a, N, b, N, D, &cd, &x, NULL, &e), PPD_ERR_INVALID_ARG);
    cd.n_folds = 0;
    b[77] = NAN;
    PT_EQ_STATUS(t, ppd_c2st(a, N, b, N, D, &cd, &x, NULL, &e), PPD_ERR_NOT_FINITE);
    PT_CHECK(t, strstr(e.msg, "row 38") != NULL);
}

/* ---- CLI: ppdsbi mcmc / c2st --------------------------------------------- */

static int run_cli(const char *cmd) {
    int st = system(cmd);
    if (st == -1) return -1;
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

static void test_cli_mcmc_c2st(pt *t) {
    char dir[] = "/tmp/ppdsbi_test_mcmc_XXXXXX", cmd[2048], p[512];
    float a[400 * 2], b[400 * 2], xr[64], e64[64];
    size_t shp[2];
    ppd_array xs, smp;
    ppd_err e;
    ppd_rng r;
    int k, rc;
    FILE *f;
    f = fopen("build/ppdsbi", "rb");
    if (!f) { PT_MSG(t, "build/ppdsbi is missing: run make (make test builds it first)"); PT_CHECK(t, 0); return; }
    fclose(f);
    if (!PT_CHECK(t, mkdtemp(dir) != NULL)) return;
    gauss_sample(a, 400, 2, 0.0, 1);
    gauss_sample(b, 400, 2, 4.0, 2);
    shp[0] = 400; shp[1] = 2;
    snprintf(p, sizeof p, "%s/a.npy", dir); PT_OK(t, ppd_npy_save(p, a, 2, shp, &e));
    snprintf(p, sizeof p, "%s/b.npy", dir); PT_OK(t, ppd_npy_save(p, b, 2, shp, &e));
    shp[1] = 1;
    snprintf(p, sizeof p, "%s/d1.npy", dir); PT_OK(t, ppd_npy_save(p, a, 2, shp, &e));
    b[11] = NAN; shp[1] = 2;
    snprintf(p, sizeof p, "%s/nan.npy", dir); PT_OK(t, ppd_npy_save(p, b, 2, shp, &e));
    /* c2st: clearly different -> high accuracy printed, exit 0 */
    snprintf(cmd, sizeof cmd, "./build/ppdsbi c2st --a %s/a.npy --b %s/b.npy --max-epochs 100 > %s/c2st.txt 2>/dev/null", dir, dir, dir);
    PT_CHECK(t, run_cli(cmd) == 0);
    snprintf(p, sizeof p, "%s/c2st.txt", dir);
    f = fopen(p, "r");
    if (PT_CHECK(t, f != NULL)) {
        double acc = 0;
        PT_CHECK(t, fscanf(f, "c2st accuracy %lf", &acc) == 1);
        PT_MSG(t, "cli c2st of a 4-sd shift: %.3f (Bayes %.3f)", acc, Phi(2.0));
        PT_NEAR(t, acc, Phi(2.0), 0, 0.05);
        fclose(f);
    }
    snprintf(cmd, sizeof cmd, "./build/ppdsbi c2st --a %s/a.npy --b %s/none.npy 2>/dev/null", dir, dir);
    PT_CHECK(t, run_cli(cmd) == 3);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi c2st --a %s/a.npy --b %s/d1.npy 2>/dev/null", dir, dir);
    PT_CHECK(t, run_cli(cmd) == 2);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi c2st --a %s/a.npy --b %s/nan.npy 2>/dev/null", dir, dir);
    PT_CHECK(t, run_cli(cmd) == 2);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi c2st --a %s/a.npy 2>/dev/null", dir);
    PT_CHECK(t, run_cli(cmd) == 1);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi c2st --a %s/a.npy --b %s/b.npy --folds 1 2>/dev/null", dir, dir);
    PT_CHECK(t, run_cli(cmd) == 1);
    /* mcmc: a dataset's meta.json and one noisy spectrum of it */
    snprintf(cmd, sizeof cmd, "./build/ppdsbi simulate -n 2 --seed 3 --bins 64 --out %s/d > /dev/null 2>&1", dir);
    if (!PT_CHECK(t, run_cli(cmd) == 0)) return;
    snprintf(p, sizeof p, "%s/d/x.npy", dir);
    if (!PT_OK(t, ppd_npy_load(p, &xs, NULL, &e))) return;
    ppd_rng_seed(&r, 4, 0);
    for (k = 0; k < 64; k++) { xr[k] = xs.data[k] + (float)(0.01 * ppd_rng_normal(&r)); e64[k] = 0.01f; }
    ppd_array_free(&xs, NULL);
    shp[0] = 64;
    snprintf(p, sizeof p, "%s/x.npy", dir); PT_OK(t, ppd_npy_save(p, xr, 1, shp, &e));
    snprintf(p, sizeof p, "%s/e.npy", dir); PT_OK(t, ppd_npy_save(p, e64, 1, shp, &e));
    e64[7] = 0.0f;
    snprintf(p, sizeof p, "%s/e0.npy", dir); PT_OK(t, ppd_npy_save(p, e64, 1, shp, &e));
    shp[0] = 32;
    snprintf(p, sizeof p, "%s/short.npy", dir); PT_OK(t, ppd_npy_save(p, xr, 1, shp, &e));
    xr[3] = NAN; shp[0] = 64;
    snprintf(p, sizeof p, "%s/xnan.npy", dir); PT_OK(t, ppd_npy_save(p, xr, 1, shp, &e));
    snprintf(p, sizeof p, "%s/bad.json", dir);
    f = fopen(p, "w"); if (f) { fputs("{\"format\": \"other\"}\n", f); fclose(f); }
#define MC "./build/ppdsbi mcmc --meta %s/d/meta.json --out %s/s.npy --init-draws 20 --walkers 18 -n 10 "
    snprintf(cmd, sizeof cmd, MC "--x %s/x.npy 2>/dev/null", dir, dir, dir);                       /* no noise given */
    PT_CHECK(t, run_cli(cmd) == 1);
    snprintf(cmd, sizeof cmd, MC "--x %s/x.npy --sigma 0.01 --err %s/e.npy 2>/dev/null", dir, dir, dir, dir);
    PT_CHECK(t, run_cli(cmd) == 1);
    snprintf(cmd, sizeof cmd, MC "--x %s/x.npy --sigma 0.01 --walkers 9 2>/dev/null", dir, dir, dir);
    PT_CHECK(t, run_cli(cmd) == 1);
    snprintf(cmd, sizeof cmd, MC "--x %s/short.npy --sigma 0.01 2>/dev/null", dir, dir, dir);
    PT_CHECK(t, run_cli(cmd) == 2);
    snprintf(cmd, sizeof cmd, MC "--x %s/xnan.npy --sigma 0.01 2>/dev/null", dir, dir, dir);
    PT_CHECK(t, run_cli(cmd) == 2);
    snprintf(cmd, sizeof cmd, MC "--x %s/x.npy --err %s/e0.npy 2>/dev/null", dir, dir, dir, dir);
    PT_CHECK(t, run_cli(cmd) == 2);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi mcmc --meta %s/bad.json --out %s/s.npy --x %s/x.npy --sigma 0.01 2>/dev/null", dir, dir, dir);
    PT_CHECK(t, run_cli(cmd) == 2);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi mcmc --meta %s/none.json --out %s/s.npy --x %s/x.npy --sigma 0.01 2>/dev/null", dir, dir, dir);
    PT_CHECK(t, run_cli(cmd) == 3);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi mcmc --meta %s/d/meta.json --out /nonexistent_dir/s.npy --x %s/x.npy --sigma 0.01 2>/dev/null", dir, dir);
    PT_CHECK(t, run_cli(cmd) == 3);
    /* a short run: samples written, but 10 steps are far from 50 tau -> exit 4 */
    snprintf(cmd, sizeof cmd, MC "--x %s/x.npy --err %s/e.npy --burn 5 --threads 2 > %s/mcmc.txt 2>&1", dir, dir, dir, dir, dir);
    rc = run_cli(cmd);
    PT_CHECK(t, rc == 4);
    snprintf(p, sizeof p, "%s/s.npy", dir);
    if (PT_OK(t, ppd_npy_load(p, &smp, NULL, &e))) {
        PT_CHECK(t, smp.ndim == 2 && smp.shape[0] == 180 && smp.shape[1] == 9);
        for (k = 0; k < 180 * 9; k++) if (!isfinite(smp.data[k])) break;
        PT_CHECK(t, k == 180 * 9);
        ppd_array_free(&smp, NULL);
    }
#undef MC
    snprintf(cmd, sizeof cmd, "rm -rf %s", dir);
    (void)run_cli(cmd);
}

/* The exact posterior of a spectrum, as `ppdsbi mcmc` runs it:
   ppd_spec_model_from_meta rebuilds the dataset's simulator exactly (a
   dataset row re-simulated from its theta gives the same spectrum), the
   start is the argmax of the init draws' log posterior (checked against
   ppd_spec_log_post on the same streams), the chain is the same for 1 and 2
   threads, and bad spectra / noise / options are refused naming the bin. */
static void test_spec_mcmc(pt *t) {
    enum { L = 48, N = 3, DR = 12 };
    ppd_model m, m2;
    ppd_sim_work w;
    ppd_spec_post sp;
    ppd_spec_mcmc_desc sd;
    ppd_spec_mcmc_info ia, ib;
    ppd_mcmc a, b;
    ppd_err e;
    ppd_model_desc md;
    ppd_rng r;
    float theta[N * 9], x[N * L], xs[L], xr[L], xnan[L];
    double th[9], lo[9], hi[9], sig[L], sig0[L], best = -INFINITY, lp;
    char *meta;
    size_t cap = 1 << 16;
    long i, ibest = -1;
    int k, j;
    memset(&md, 0, sizeof md);
    md.line.n_bins = L; md.line.n_rays = 8; md.line.n_r = 16;
    if (!PT_OK(t, ppd_model_init(&m, &md, &e))) return;
    if (!PT_OK(t, ppd_simulate_dataset(&m, 5, 0, N, 1, theta, x, NULL, NULL, &e))) return;
    meta = (char *)malloc(cap);
    if (!PT_CHECK(t, meta != NULL)) return;
    PT_OK(t, ppd_model_meta_json(&m, 5, N, 0, NULL, NULL, meta, cap, &e));
    if (!PT_OK(t, ppd_spec_model_from_meta(meta, &m2, lo, hi, &e))) { free(meta); return; }
    for (j = 0; j < 9; j++) { PT_CHECK(t, lo[j] == ppd_param(j)->lo && hi[j] == ppd_param(j)->hi); th[j] = theta[9 + j]; }
    PT_OK(t, ppd_sim_work_create(&w, &m2, &e));
    PT_OK(t, ppd_simulate(&m2, th, xs, &w, NULL, &e));
    /* theta was stored as float: the re-simulated row agrees to float rounding of theta */
    for (k = 0; k < L; k++) if (fabs(xs[k] - x[L + k]) > 1e-4 * fabs(x[L + k]) + 1e-6) break;
    PT_CHECK(t, k == L);
    ppd_rng_seed(&r, 8, 0);
    for (k = 0; k < L; k++) { xr[k] = x[L + k] + (float)(0.01 * ppd_rng_normal(&r)); sig[k] = 0.01; }
    /* the start: argmax over the draws of streams (seed, 1e9 + i) */
    memset(&sp, 0, sizeof sp);
    sp.model = &m2; sp.work = &w; sp.x = xr; sp.sigma = sig; sp.lo = lo; sp.hi = hi; sp.xs = xs;
    for (i = 0; i < DR; i++) {
        double c[9];
        ppd_rng_seed(&r, 2, 1000000000ULL + (uint64_t)i);
        ppd_prior_sample(&r, c);
        PT_OK(t, ppd_spec_log_post(&sp, c, 9, &lp, &e));
        if (lp > -(double)INFINITY && (ibest < 0 || lp > best)) { best = lp; ibest = i; }
    }
    memset(&sd, 0, sizeof sd);
    sd.n_walkers = 18; sd.n_steps = 6; sd.n_burn = 2; sd.init_draws = DR; sd.seed = 2;
    PT_OK(t, ppd_spec_mcmc(&a, &m2, xr, sig, lo, hi, &sd, &ia, &e));
    sd.n_threads = 2;
    PT_OK(t, ppd_spec_mcmc(&b, &m2, xr, sig, lo, hi, &sd, &ib, &e));
    PT_CHECK(t, ia.start_draw == ibest && ia.start_logp == best);
    PT_MSG(t, "start: draw %ld of %d, log post %.2f; %ld simulator calls", ia.start_draw, DR, ia.start_logp, ia.n_calls);
    PT_CHECK(t, a.chain && b.chain && a.n_kept == 6 && a.n_walkers == 18 &&
                !memcmp(a.chain, b.chain, sizeof(double) * (size_t)a.n_kept * 18 * 9));
    PT_CHECK(t, ia.n_calls == ib.n_calls && ia.n_calls >= DR + 18 + 18 * 8);
    for (k = 0; k < 6 * 18 * 9; k++) if (!(a.chain[k] >= lo[k % 9] && a.chain[k] <= hi[k % 9])) break;
    PT_CHECK(t, k == 6 * 18 * 9);
    ppd_mcmc_free(&a); ppd_mcmc_free(&b);
    /* refusals */
    memcpy(xnan, xr, sizeof xnan); xnan[5] = NAN;
    memcpy(sig0, sig, sizeof sig0); sig0[7] = 0.0;
    sd.n_threads = 1;
    PT_CHECK(t, ppd_spec_mcmc(&a, &m2, xnan, sig, lo, hi, &sd, NULL, &e) == PPD_ERR_NOT_FINITE && strstr(e.msg, "bin 5"));
    PT_CHECK(t, ppd_spec_mcmc(&a, &m2, xr, sig0, lo, hi, &sd, NULL, &e) == PPD_ERR_NOT_FINITE && strstr(e.msg, "bin 7"));
    sd.n_walkers = 17;
    PT_CHECK(t, ppd_spec_mcmc(&a, &m2, xr, sig, lo, hi, &sd, NULL, &e) == PPD_ERR_INVALID_ARG);
    sd.n_walkers = 18; sd.n_steps = 1;
    PT_CHECK(t, ppd_spec_mcmc(&a, &m2, xr, sig, lo, hi, &sd, NULL, &e) == PPD_ERR_INVALID_ARG);
    /* metas that do not describe this simulator */
    PT_CHECK(t, ppd_spec_model_from_meta("{\"format\": \"other\"}", &m2, lo, hi, &e) == PPD_ERR_INVALID_ARG);
    {
        char *q = strstr(meta, "\"velocity_kms\": [");
        if (PT_CHECK(t, q != NULL)) {
            q += strlen("\"velocity_kms\": [");
            *q = '7';   /* the first bin's velocity: -244.8 becomes 7244.8, another grid */
            PT_CHECK(t, ppd_spec_model_from_meta(meta, &m2, lo, hi, &e) == PPD_ERR_INVALID_ARG && strstr(e.msg, "velocity grid"));
        }
    }
    ppd_sim_work_destroy(&w);
    free(meta);
}

const pt_case pt_suite_mcmc[] = {
    { "autocorr_ar1", test_autocorr_ar1 },
    { "gauss9_closed_form", test_gauss9_closed_form },
    { "indep_gauss9", test_indep_gauss9 },
    { "banana_closed_form", test_banana_closed_form },
    { "bimodal_mode_weights", test_bimodal_mode_weights },
    { "deterministic_threads", test_deterministic_threads },
    { "mcmc_bad_inputs", test_mcmc_bad_inputs },
    { "c2st_same_and_disjoint", test_c2st_same_and_disjoint },
    { "c2st_monotone_bayes", test_c2st_monotone_bayes },
    { "c2st_width_bayes", test_c2st_width_bayes },
    { "c2st_deterministic_bad", test_c2st_deterministic_bad },
    { "cli_mcmc_c2st", test_cli_mcmc_c2st },
    { "spec_mcmc", test_spec_mcmc },
    { 0, 0 }
};

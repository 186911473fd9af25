/* >>sbc tests: special functions against closed forms and tabulated values;
   SBC / coverage / TARP on a linear-Gaussian toy whose posterior is known in
   closed form (exact sampler -> calibrated; shrunk covariance -> flagged as
   over-confident; shifted mean -> flagged as biased; inflated -> under-confident). */
#include "pt.h"
#include "../ppdsbi.h"
#include <stdlib.h>

/* ---- special functions -------------------------------------------------- */

static double fact(int n) { double f = 1.0; int i; for (i = 2; i <= n; i++) f *= i; return f; }

static void test_chi2_closed_forms(pt *t) {
    /* even dof k = 2m: SF(x) = exp(-x/2) sum_{i<m} (x/2)^i / i! */
    static const double xs[] = { 0.01, 0.5, 1.0, 3.3, 7.0, 15.0, 30.0, 60.0, 120.0 };
    int m, ix;
    for (m = 1; m <= 15; m++)
        for (ix = 0; ix < (int)(sizeof xs / sizeof xs[0]); ix++) {
            double x = xs[ix], want = 0.0;
            int i;
            for (i = 0; i < m; i++) want += pow(x / 2.0, i) / fact(i);
            want *= exp(-x / 2.0);
            PT_NEAR(t, ppd_sbc_chi2_sf(x, 2.0 * m), want, 1e-10, 1e-300);
            PT_NEAR(t, ppd_sbc_gamma_p((double)m, x / 2.0) + ppd_sbc_gamma_q((double)m, x / 2.0), 1.0, 1e-13, 0);
        }
    /* dof 1: SF = erfc(sqrt(x/2)); dof 3: erfc(sqrt(x/2)) + sqrt(2x/pi) exp(-x/2) */
    for (ix = 0; ix < (int)(sizeof xs / sizeof xs[0]); ix++) {
        double x = xs[ix];
        PT_NEAR(t, ppd_sbc_chi2_sf(x, 1.0), erfc(sqrt(x / 2.0)), 1e-10, 1e-300);
        PT_NEAR(t, ppd_sbc_chi2_sf(x, 3.0), erfc(sqrt(x / 2.0)) + sqrt(2.0 * x / 3.14159265358979323846) * exp(-x / 2.0),
                1e-10, 1e-300);
    }
    /* tabulated critical values: chi2_{0.05}(19) = 30.1435, chi2_{0.01}(10) = 23.2093 */
    PT_NEAR(t, ppd_sbc_chi2_sf(30.14352720564616, 19.0), 0.05, 1e-8, 0);
    PT_NEAR(t, ppd_sbc_chi2_sf(23.209251158954356, 10.0), 0.01, 1e-8, 0);
    PT_CHECK(t, ppd_sbc_chi2_sf(0.0, 4.0) == 1.0);
    PT_CHECK(t, isnan(ppd_sbc_chi2_sf(1.0, 0.0)));
    PT_CHECK(t, isnan(ppd_sbc_gamma_q(-1.0, 1.0)));
}

static void test_kolmogorov_values(pt *t) {
    double lam;
    /* classical critical values of the Kolmogorov distribution */
    PT_NEAR(t, ppd_sbc_kolmogorov_sf(1.3580986393225505), 0.05, 1e-7, 0);
    PT_NEAR(t, ppd_sbc_kolmogorov_sf(1.6276236115189362), 0.01, 1e-7, 0);
    PT_NEAR(t, ppd_sbc_kolmogorov_sf(1.2238478702170825), 0.10, 1e-7, 0);
    PT_NEAR(t, ppd_sbc_kolmogorov_sf(1.0), 0.26999967167735456, 1e-9, 0);
    PT_NEAR(t, ppd_sbc_kolmogorov_sf(0.5), 0.9639452436648751, 1e-9, 0);
    /* the two series agree across the switch point */
    for (lam = 1.15; lam < 1.21; lam += 0.01) {
        double a = ppd_sbc_kolmogorov_sf(lam - 1e-9), b = ppd_sbc_kolmogorov_sf(lam + 1e-9);
        PT_NEAR(t, a, b, 1e-7, 0);
    }
    PT_CHECK(t, ppd_sbc_kolmogorov_sf(0.0) == 1.0);
    PT_CHECK(t, ppd_sbc_kolmogorov_sf(10.0) < 1e-80);
    /* binomial quantiles against closed forms: Bin(10, 0.5) CDF(2) = 56/1024 */
    PT_CHECK(t, ppd_sbc_binom_quantile(10, 0.5, 56.0 / 1024.0) == 2);
    PT_CHECK(t, ppd_sbc_binom_quantile(10, 0.5, 56.0 / 1024.0 + 1e-6) == 3);
    PT_CHECK(t, ppd_sbc_binom_quantile(10, 0.5, 0.5) == 5);
    PT_CHECK(t, ppd_sbc_binom_quantile(5, 0.0, 0.9) == 0);
}

static void test_ks_statistics(pt *t) {
    /* known small cases: one point at 0.5 -> D = 0.5; evenly spaced (i+0.5)/n -> D = 1/(2n) */
    double x[100], y[4], a[3] = { 1, 2, 3 }, b[3] = { 4, 5, 6 }, c[3] = { 1, 2, 3 };
    int i;
    x[0] = 0.5;
    PT_NEAR(t, ppd_sbc_ks_uniform(x, 1), 0.5, 1e-15, 0);
    for (i = 0; i < 100; i++) x[99 - i] = (i + 0.5) / 100.0;
    PT_NEAR(t, ppd_sbc_ks_uniform(x, 100), 0.005, 1e-12, 0);
    y[0] = 0.1; y[1] = 0.2; y[2] = 0.3; y[3] = 0.4;   /* ECDF hits 1 at 0.4: D = 0.6 */
    PT_NEAR(t, ppd_sbc_ks_uniform(y, 4), 0.6, 1e-12, 0);
    PT_NEAR(t, ppd_sbc_ks_2samp(a, 3, b, 3), 1.0, 0, 1e-15);
    PT_NEAR(t, ppd_sbc_ks_2samp(a, 3, c, 3), 0.0, 0, 1e-15);
}

/* ---- linear-Gaussian toy ------------------------------------------------ */
/* theta ~ N(0, I_3); x = A theta + eps, eps ~ N(0, s^2 I_3).
   Posterior: Sigma = (I + A^T A / s^2)^-1, mu = Sigma A^T x / s^2. */
#define TD 3
static const double toy_A[TD][TD] = { { 1.0, 0.5, 0.0 }, { 0.0, 1.0, -0.3 }, { 0.2, 0.0, 0.8 } };
static const double toy_s = 0.5;

/* Cholesky L L^T = S (TD x TD), returns 0 if not positive definite */
static int chol(double S[TD][TD], double L[TD][TD]) {
    int i, j, k;
    memset(L, 0, sizeof(double) * TD * TD);
    for (i = 0; i < TD; i++)
        for (j = 0; j <= i; j++) {
            double v = S[i][j];
            for (k = 0; k < j; k++) v -= L[i][k] * L[j][k];
            if (i == j) { if (v <= 0) return 0; L[i][i] = sqrt(v); }
            else L[i][j] = v / L[j][j];
        }
    return 1;
}

/* inverse of SPD matrix via Cholesky */
static void spd_inv(double S[TD][TD], double R[TD][TD]) {
    double L[TD][TD], Li[TD][TD];
    int i, j, k;
    chol(S, L);
    memset(Li, 0, sizeof Li);
    for (i = 0; i < TD; i++) {
        Li[i][i] = 1.0 / L[i][i];
        for (j = 0; j < i; j++) {
            double v = 0;
            for (k = j; k < i; k++) v -= L[i][k] * Li[k][j];
            Li[i][j] = v / L[i][i];
        }
    }
    for (i = 0; i < TD; i++)
        for (j = 0; j < TD; j++) {
            double v = 0;
            for (k = 0; k < TD; k++) v += Li[k][i] * Li[k][j];
            R[i][j] = v;
        }
}

typedef struct toy {
    double Sigma[TD][TD], L[TD][TD], Linv[TD][TD];
} toy;

static void toy_setup(toy *ty) {
    double P[TD][TD];
    int i, j, k;
    for (i = 0; i < TD; i++)
        for (j = 0; j < TD; j++) {
            double v = i == j ? 1.0 : 0.0;
            for (k = 0; k < TD; k++) v += toy_A[k][i] * toy_A[k][j] / (toy_s * toy_s);
            P[i][j] = v;
        }
    spd_inv(P, ty->Sigma);
    chol(ty->Sigma, ty->L);
    /* Linv by forward substitution */
    memset(ty->Linv, 0, sizeof ty->Linv);
    for (i = 0; i < TD; i++) {
        ty->Linv[i][i] = 1.0 / ty->L[i][i];
        for (j = 0; j < i; j++) {
            double v = 0;
            for (k = j; k < i; k++) v -= ty->L[i][k] * ty->Linv[k][j];
            ty->Linv[i][j] = v / ty->L[i][i];
        }
    }
}

/* Sampler kinds: 0 exact, 1 over-confident (cov * scale^2 with scale<1),
   2 biased (mean shifted by `shift` posterior sd in every coordinate),
   3 under-confident (scale > 1). */
typedef struct run_cfg { int kind; double scale, shift; int M, N; uint64_t seed; } run_cfg;

static ppd_status toy_run(const toy *ty, const run_cfg *cfg, ppd_sbc *s) {
    ppd_sbc_desc sd;
    ppd_rng rng;
    double *samp, *lq, box_lo[TD], box_hi[TD];
    int i, n, j, k;
    ppd_status st;
    memset(&sd, 0, sizeof sd);
    for (j = 0; j < TD; j++) { box_lo[j] = -4.0; box_hi[j] = 4.0; }
    sd.box_lo = box_lo; sd.box_hi = box_hi;
    sd.seed = cfg->seed;
    st = ppd_sbc_create(s, &sd, TD, cfg->N, NULL);
    if (st) return st;
    samp = (double *)malloc(sizeof(double) * (size_t)cfg->N * TD);
    lq = (double *)malloc(sizeof(double) * (size_t)cfg->N);
    ppd_rng_seed(&rng, cfg->seed, 1);
    for (i = 0; i < cfg->M; i++) {
        double th[TD], x[TD], mu[TD], z[TD], lqt;
        double sc = cfg->kind == 1 || cfg->kind == 3 ? cfg->scale : 1.0;
        for (j = 0; j < TD; j++) th[j] = ppd_rng_normal(&rng);
        for (j = 0; j < TD; j++) {
            x[j] = toy_s * ppd_rng_normal(&rng);
            for (k = 0; k < TD; k++) x[j] += toy_A[j][k] * th[k];
        }
        for (j = 0; j < TD; j++) {   /* mu = Sigma A^T x / s^2 */
            double v = 0;
            for (k = 0; k < TD; k++) {
                double atx = 0;
                int l;
                for (l = 0; l < TD; l++) atx += toy_A[l][k] * x[l];
                v += ty->Sigma[j][k] * atx / (toy_s * toy_s);
            }
            mu[j] = v + (cfg->kind == 2 ? cfg->shift * sqrt(ty->Sigma[j][j]) : 0.0);
        }
        /* log q up to a constant: -|L^-1 (theta - mu)|^2 / (2 sc^2) */
        for (n = 0; n < cfg->N; n++) {
            double q = 0;
            for (j = 0; j < TD; j++) z[j] = ppd_rng_normal(&rng);
            for (j = 0; j < TD; j++) {
                double v = mu[j];
                for (k = 0; k <= j; k++) v += sc * ty->L[j][k] * z[k];
                samp[(size_t)n * TD + j] = v;
            }
            for (j = 0; j < TD; j++) q += z[j] * z[j];
            lq[n] = -0.5 * q;
        }
        {
            double q = 0;
            for (j = 0; j < TD; j++) {
                double v = 0;
                for (k = 0; k <= j; k++) v += ty->Linv[j][k] * (th[k] - mu[k]);
                q += v * v;
            }
            lqt = -0.5 * q / (sc * sc);
        }
        st = ppd_sbc_add(s, th, samp, &lqt, lq, NULL);
        if (st) break;
    }
    free(samp); free(lq);
    if (st) return st;
    return ppd_sbc_finish(s, NULL);
}

static double cov_at(const ppd_sbc *s, int j, double lev) {
    double e = -1;
    ppd_sbc_coverage(s, j, lev, &e, NULL);
    return e;
}

static void test_exact_posterior_calibrated(pt *t) {
    toy ty;
    ppd_sbc s;
    run_cfg c;
    int j;
    toy_setup(&ty);
    memset(&c, 0, sizeof c);
    c.kind = 0; c.M = pt_quick ? 300 : 1500; c.N = 199; c.seed = 11;
    PT_OK(t, toy_run(&ty, &c, &s));
    PT_CHECK(t, s.M == c.M && s.B == 20);
    for (j = 0; j < TD; j++) {
        double sig68 = 3.0 * sqrt(0.68 * 0.32 / c.M), sig95 = 3.5 * sqrt(0.95 * 0.05 / c.M);
        PT_CHECK(t, s.chi2_p[j] > 0.01);
        PT_CHECK(t, s.ks_p[j] > 0.01);
        PT_NEAR(t, s.disp[j], 1.0, 0, 0.12);
        PT_NEAR(t, s.bias[j], 0.0, 0, 0.04);
        PT_NEAR(t, cov_at(&s, j, 0.68), 0.68, 0, sig68 + 0.01);
        PT_NEAR(t, cov_at(&s, j, 0.95), 0.95, 0, sig95 + 0.01);
        PT_CHECK(t, s.dap_ks_p[j] > 0.01);
    }
    PT_NEAR(t, cov_at(&s, -1, 0.68), 0.68, 0, 3.0 * sqrt(0.68 * 0.32 / c.M) + 0.01);
    PT_NEAR(t, cov_at(&s, -1, 0.95), 0.95, 0, 3.5 * sqrt(0.95 * 0.05 / c.M) + 0.01);
    PT_CHECK(t, s.tarp_ks_p > 0.01);
    PT_NEAR(t, s.tarp_atc, 0.0, 0, 0.03);
    /* every level of the stored curves is close to the diagonal */
    for (j = 0; j < s.n_levels; j++) {
        PT_NEAR(t, s.cov_hpd[j], s.levels[j], 0, 0.06);
        PT_NEAR(t, s.cov_marg[j], s.levels[j], 0, 0.06);
    }
    PT_MSG(t, "exact: chi2_p %.3f %.3f %.3f  ks_p %.3f %.3f %.3f  tarp_ks_p %.3f atc %.4f",
           s.chi2_p[0], s.chi2_p[1], s.chi2_p[2], s.ks_p[0], s.ks_p[1], s.ks_p[2], s.tarp_ks_p, s.tarp_atc);
    ppd_sbc_destroy(&s);
}

static void test_overconfident_flagged(pt *t) {
    toy ty;
    ppd_sbc s;
    run_cfg c;
    int j, k, u_shape = 1;
    toy_setup(&ty);
    memset(&c, 0, sizeof c);
    c.kind = 1; c.scale = 0.7; c.M = pt_quick ? 400 : 1500; c.N = 199; c.seed = 12;
    PT_OK(t, toy_run(&ty, &c, &s));
    for (j = 0; j < TD; j++) {
        const int *h = s.hist + j * s.B;
        int edge = h[0] + h[s.B - 1], mid = h[s.B / 2 - 1] + h[s.B / 2];
        PT_CHECK(t, s.chi2_p[j] < 1e-3);
        PT_CHECK(t, s.ks_p[j] < 1e-3);
        PT_CHECK(t, s.disp[j] > 1.15);       /* var u > 1/12: U-shape */
        PT_CHECK(t, cov_at(&s, j, 0.68) < 0.60);
        if (!(edge > 2 * mid)) u_shape = 0;
    }
    PT_CHECK(t, u_shape);
    PT_CHECK(t, cov_at(&s, -1, 0.68) < 0.55);
    PT_CHECK(t, s.tarp_atc < -0.02);
    PT_CHECK(t, s.tarp_ks_p < 1e-3);
    /* HPD curve lies below the diagonal everywhere in the middle */
    for (k = 0; k < s.n_levels; k++)
        if (s.levels[k] >= 0.2 && s.levels[k] <= 0.9) PT_CHECK(t, s.cov_hpd[k] < s.levels[k] - 0.03);
    PT_MSG(t, "over-confident x0.7: chi2_p %.2g ks_p %.2g disp %.3f cov68 %.3f hpd68 %.3f tarp atc %.4f p %.2g",
           s.chi2_p[0], s.ks_p[0], s.disp[0], cov_at(&s, 0, 0.68), cov_at(&s, -1, 0.68), s.tarp_atc, s.tarp_ks_p);
    ppd_sbc_destroy(&s);
}

static void test_underconfident_flagged(pt *t) {
    toy ty;
    ppd_sbc s;
    run_cfg c;
    int j;
    toy_setup(&ty);
    memset(&c, 0, sizeof c);
    c.kind = 3; c.scale = 1.5; c.M = pt_quick ? 400 : 1500; c.N = 199; c.seed = 14;
    PT_OK(t, toy_run(&ty, &c, &s));
    for (j = 0; j < TD; j++) {
        PT_CHECK(t, s.chi2_p[j] < 1e-3);
        PT_CHECK(t, s.disp[j] < 0.85);       /* hump */
        PT_CHECK(t, cov_at(&s, j, 0.68) > 0.76);
    }
    PT_CHECK(t, s.tarp_atc > 0.02);
    ppd_sbc_destroy(&s);
}

static void test_biased_flagged(pt *t) {
    toy ty;
    ppd_sbc s;
    run_cfg c;
    int j;
    toy_setup(&ty);
    memset(&c, 0, sizeof c);
    c.kind = 2; c.shift = 0.5; c.M = pt_quick ? 400 : 1500; c.N = 199; c.seed = 13;
    PT_OK(t, toy_run(&ty, &c, &s));
    for (j = 0; j < TD; j++) {
        PT_CHECK(t, s.ks_p[j] < 1e-3);
        PT_CHECK(t, s.chi2_p[j] < 1e-3);
        /* posterior too high -> truth ranks low -> mean PIT below 1/2 */
        PT_CHECK(t, s.bias[j] < -0.08);
    }
    PT_MSG(t, "biased +0.5 sd: ks_p %.2g bias %.3f %.3f %.3f", s.ks_p[0], s.bias[0], s.bias[1], s.bias[2]);
    ppd_sbc_destroy(&s);
}

/* Size of the tests: with the exact posterior, p < 0.05 should happen about
   5% of the time. 60 repeats x 3 parameters; Bin(180, 0.05) has mean 9 and
   P(X >= 20) ~ 6e-4, P(X <= 1) ~ 1e-3. */
static void test_exact_size(pt *t) {
    toy ty;
    int rep, j, rej_ks = 0, rej_chi = 0, reps = pt_quick ? 20 : 60;
    toy_setup(&ty);
    for (rep = 0; rep < reps; rep++) {
        ppd_sbc s;
        run_cfg c;
        memset(&c, 0, sizeof c);
        c.kind = 0; c.M = 200; c.N = 99; c.seed = 1000 + (uint64_t)rep;
        if (toy_run(&ty, &c, &s) != PPD_OK) { PT_CHECK(t, 0); return; }
        for (j = 0; j < TD; j++) { rej_ks += s.ks_p[j] < 0.05; rej_chi += s.chi2_p[j] < 0.05; }
        ppd_sbc_destroy(&s);
    }
    PT_MSG(t, "size at alpha=0.05 over %d tests: KS %d, chi2 %d", reps * TD, rej_ks, rej_chi);
    PT_CHECK(t, rej_ks < (pt_quick ? 10 : 20));
    PT_CHECK(t, rej_chi < (pt_quick ? 10 : 20));
    if (!pt_quick) { PT_CHECK(t, rej_ks > 1); PT_CHECK(t, rej_chi > 1); }
}

static void test_ranks_and_bins_exact(pt *t) {
    /* hand-made case: N = 4 samples, D = 1; truth 2.5 among {1,2,3,4} -> rank 2 */
    ppd_sbc s;
    ppd_sbc_desc sd;
    double samp[4] = { 4, 1, 3, 2 }, th, lqs[4] = { 0, -1, -2, -3 }, lqt = -1.5;
    char *json = NULL;
    size_t n;
    memset(&sd, 0, sizeof sd);
    sd.n_bins = 5;
    PT_OK(t, ppd_sbc_create(&s, &sd, 1, 4, NULL));
    th = 2.5; PT_OK(t, ppd_sbc_add(&s, &th, samp, &lqt, lqs, NULL));
    th = 0.0; PT_OK(t, ppd_sbc_add(&s, &th, samp, NULL, NULL, NULL));
    th = 9.0; PT_OK(t, ppd_sbc_add(&s, &th, samp, NULL, NULL, NULL));
    PT_OK(t, ppd_sbc_finish(&s, NULL));
    PT_CHECK(t, s.ranks[0] == 2 && s.ranks[1] == 0 && s.ranks[2] == 4);
    PT_CHECK(t, s.hist[2] == 1 && s.hist[0] == 1 && s.hist[4] == 1);
    PT_NEAR(t, s.hist_expect[0], 3.0 / 5.0, 1e-15, 0);
    PT_CHECK(t, s.n_hpd == 1);
    PT_NEAR(t, s.hpd_f[0], 0.5, 0, 1e-15);     /* two of four samples below -1.5 */
    /* marginal: rank 2 of 4 is the median -> inside any central interval */
    PT_NEAR(t, cov_at(&s, 0, 0.01), 1.0 / 3.0, 0, 1e-12);
    PT_NEAR(t, cov_at(&s, 0, 0.99), 1.0 / 3.0, 0, 1e-12);
    PT_NEAR(t, cov_at(&s, 0, 1.0), 1.0, 0, 1e-12);
    PT_NEAR(t, cov_at(&s, -1, 0.5), 1.0, 0, 1e-12);
    PT_NEAR(t, cov_at(&s, -1, 0.4), 0.0, 0, 1e-12);
    PT_OK(t, ppd_sbc_json(&s, NULL, &json, &n, NULL));
    PT_CHECK(t, json && strstr(json, "\"ranks\"") && strstr(json, "\"chi2_p\"") && strstr(json, "\"tarp\"")
                && n == strlen(json));
    PT_CHECK(t, json && strstr(json, "[2],\n    [0],\n    [4]"));
    free(json);
    /* atomic file write: the file holds exactly the JSON text */
    PT_OK(t, ppd_sbc_write_json(&s, NULL, "/tmp/ppdsbi_test_sbc.json", NULL));
    {
        FILE *f = fopen("/tmp/ppdsbi_test_sbc.json", "rb");
        char buf[8192];
        size_t got = f ? fread(buf, 1, sizeof buf - 1, f) : 0;
        if (f) fclose(f);
        buf[got] = '\0';
        PT_CHECK(t, got == n && strstr(buf, "\"format\": \"ppdsbi-sbc\"") != NULL && buf[got - 2] == '}');
        remove("/tmp/ppdsbi_test_sbc.json");
    }
    PT_EQ_STATUS(t, ppd_sbc_write_json(&s, NULL, "/nonexistent-dir/x.json", NULL), PPD_ERR_IO);
    ppd_sbc_destroy(&s);
}

/* The JSON array after the k-th (0-based) occurrence of "key"; returns the count. */
static int json_array(const char *doc, const char *key, int k, double *out, int max) {
    char pat[64];
    const char *p = doc;
    char *end;
    int n = 0;
    snprintf(pat, sizeof pat, "\"%s\": [", key);
    for (; p && k >= 0; k--) { p = strstr(p, pat); if (p) p += strlen(pat); }
    if (!p) return -1;
    while (*p && *p != ']') {
        double v = strtod(p, &end);
        if (end == p) return -1;
        if (n < max) out[n] = v;
        n++;
        p = end;
        if (*p == ',') p++;
    }
    return n;
}

static void test_dap_histograms_exact(pt *t) {
    /* D = 2, N = 2, M = 4. Parameter 0: truths and first samples span [0, 10]
       -> 20 bins of width 0.5; parameter 1 is always 0 -> widened to [-0.5, 0.5]. */
    static const double truth0[4] = { 0.0, 1.2, 2.1, 3.3 }, first0[4] = { 0.7, 1.6, 2.6, 10.0 };
    static const int prior_bin[4] = { 0, 2, 4, 6 }, dap_bin[4] = { 1, 3, 5, 19 };
    ppd_sbc s;
    double edges[32], hp[32], hd[32];
    char *json = NULL;
    int i, j, b;
    PT_OK(t, ppd_sbc_create(&s, NULL, 2, 2, NULL));
    for (i = 0; i < 4; i++) {
        double th[2], samp[4];
        th[0] = truth0[i]; th[1] = 0.0;
        samp[0] = first0[i]; samp[1] = 0.0;      /* the first sample is the data-averaged draw */
        samp[2] = -5.0; samp[3] = 7.0;           /* the second is not */
        PT_OK(t, ppd_sbc_add(&s, th, samp, NULL, NULL, NULL));
    }
    PT_OK(t, ppd_sbc_finish(&s, NULL));
    PT_OK(t, ppd_sbc_json(&s, NULL, &json, NULL, NULL));
    if (!PT_CHECK(t, json != NULL)) { ppd_sbc_destroy(&s); return; }
    for (j = 0; j < 2; j++) {
        int sp = 0, sd = 0, mono = 1;
        PT_CHECK(t, json_array(json, "dap_edges", j, edges, 32) == PPD_SBC_DAP_BINS + 1);
        PT_CHECK(t, json_array(json, "prior_hist", j, hp, 32) == PPD_SBC_DAP_BINS);
        PT_CHECK(t, json_array(json, "dap_hist", j, hd, 32) == PPD_SBC_DAP_BINS);
        for (b = 0; b < PPD_SBC_DAP_BINS; b++) {
            sp += (int)hp[b]; sd += (int)hd[b];
            mono &= edges[b + 1] > edges[b];
            /* the JSON carries the struct's numbers */
            PT_CHECK(t, hp[b] == s.prior_hist[j * PPD_SBC_DAP_BINS + b] && hd[b] == s.dap_hist[j * PPD_SBC_DAP_BINS + b]);
        }
        PT_CHECK(t, sp == 4 && sd == 4 && mono);
        if (j == 0) {
            PT_NEAR(t, edges[0], 0.0, 0, 1e-12);
            PT_NEAR(t, edges[5], 2.5, 0, 1e-12);
            PT_NEAR(t, edges[PPD_SBC_DAP_BINS], 10.0, 0, 1e-12);
            for (i = 0; i < 4; i++) PT_CHECK(t, hp[prior_bin[i]] == 1 && hd[dap_bin[i]] == 1);  /* 10.0 (the max) in the last bin */
        } else {
            PT_NEAR(t, edges[0], -0.5, 0, 1e-12);
            PT_NEAR(t, edges[PPD_SBC_DAP_BINS], 0.5, 0, 1e-12);
            PT_CHECK(t, hp[10] == 4 && hd[10] == 4);
        }
    }
    free(json);
    ppd_sbc_destroy(&s);
}

static void test_bad_inputs(pt *t) {
    ppd_sbc s;
    ppd_sbc_desc sd;
    ppd_err e;
    double samp[2] = { 0, NAN }, th = 0, lv[1] = { 1.5 };
    memset(&sd, 0, sizeof sd);
    PT_EQ_STATUS(t, ppd_sbc_create(&s, &sd, 0, 10, &e), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, strstr(e.msg, "D=0") != NULL);
    PT_EQ_STATUS(t, ppd_sbc_create(&s, &sd, 1, 0, &e), PPD_ERR_INVALID_ARG);
    sd.levels = lv; sd.n_levels = 1;
    PT_EQ_STATUS(t, ppd_sbc_create(&s, &sd, 1, 2, &e), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, strstr(e.msg, "levels[0]") != NULL);
    memset(&sd, 0, sizeof sd);
    PT_OK(t, ppd_sbc_create(&s, &sd, 1, 2, &e));
    PT_EQ_STATUS(t, ppd_sbc_add(&s, &th, samp, NULL, NULL, &e), PPD_ERR_NOT_FINITE);
    PT_CHECK(t, strstr(e.msg, "sample 1") != NULL);
    PT_EQ_STATUS(t, ppd_sbc_add(&s, &th, samp, &th, NULL, &e), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_sbc_finish(&s, &e), PPD_ERR_INVALID_ARG);   /* no cases */
    ppd_sbc_destroy(&s);
}

static void test_deterministic(pt *t) {
    toy ty;
    ppd_sbc a, b;
    run_cfg c;
    toy_setup(&ty);
    memset(&c, 0, sizeof c);
    c.kind = 0; c.M = 100; c.N = 50; c.seed = 77;
    PT_OK(t, toy_run(&ty, &c, &a));
    PT_OK(t, toy_run(&ty, &c, &b));
    PT_CHECK(t, !memcmp(a.ranks, b.ranks, sizeof(int) * 100 * TD));
    PT_CHECK(t, !memcmp(a.pit, b.pit, sizeof(double) * 100 * TD));
    PT_CHECK(t, a.tarp_ks_p == b.tarp_ks_p && a.chi2_p[1] == b.chi2_p[1]);
    ppd_sbc_destroy(&a); ppd_sbc_destroy(&b);
}

const pt_case pt_suite_sbc[] = {
    { "chi2_closed_forms", test_chi2_closed_forms },
    { "kolmogorov_values", test_kolmogorov_values },
    { "ks_statistics", test_ks_statistics },
    { "ranks_and_bins_exact", test_ranks_and_bins_exact },
    { "dap_histograms_exact", test_dap_histograms_exact },
    { "exact_posterior_calibrated", test_exact_posterior_calibrated },
    { "overconfident_flagged", test_overconfident_flagged },
    { "underconfident_flagged", test_underconfident_flagged },
    { "biased_flagged", test_biased_flagged },
    { "exact_size", test_exact_size },
    { "deterministic", test_deterministic },
    { "bad_inputs", test_bad_inputs },
    { 0, 0 }
};

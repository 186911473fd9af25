/* The pipeline against an exact posterior, end to end through the CLI:
   linear-Gaussian model theta ~ N(0, I3), x = A theta + eps, eps ~ N(0,
   s^2 I20); posterior N(mu, S), S = (I + A^T A / s^2)^-1, mu = S A^T x / s^2.
   Also: the C API (load, log_prob, MAP), model-file corruption, CLI exit
   codes for bad inputs. Needs build/ppdsbi (make test builds it first). */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#include <stdlib.h>
#include <unistd.h>
#include "pt.h"
#include "../ppdsbi.h"

enum { LG_D = 3, LG_L = 20 };
static const double lg_sigma = 2.5;

static void lg_matrix(double *A) {
    ppd_rng r;
    int i;
    ppd_rng_seed(&r, 424242, 0);
    for (i = 0; i < LG_L * LG_D; i++) A[i] = ppd_rng_normal(&r);
}

static void lg_draw(ppd_rng *r, const double *A, float *th, float *x) {
    int i, j;
    for (j = 0; j < LG_D; j++) th[j] = (float)ppd_rng_normal(r);
    for (i = 0; i < LG_L; i++) {
        double v = lg_sigma * ppd_rng_normal(r);
        for (j = 0; j < LG_D; j++) v += A[i * LG_D + j] * (double)th[j];
        x[i] = (float)v;
    }
}

/* 3x3 inverse of a symmetric positive definite matrix (cofactors). */
static void inv3(const double *a, double *o) {
    double det = a[0] * (a[4] * a[8] - a[5] * a[7]) - a[1] * (a[3] * a[8] - a[5] * a[6]) + a[2] * (a[3] * a[7] - a[4] * a[6]);
    o[0] = (a[4] * a[8] - a[5] * a[7]) / det; o[1] = (a[2] * a[7] - a[1] * a[8]) / det; o[2] = (a[1] * a[5] - a[2] * a[4]) / det;
    o[3] = (a[5] * a[6] - a[3] * a[8]) / det; o[4] = (a[0] * a[8] - a[2] * a[6]) / det; o[5] = (a[2] * a[3] - a[0] * a[5]) / det;
    o[6] = (a[3] * a[7] - a[4] * a[6]) / det; o[7] = (a[1] * a[6] - a[0] * a[7]) / det; o[8] = (a[0] * a[4] - a[1] * a[3]) / det;
}

static void lg_posterior(const double *A, const float *x, double *mu, double *S) {
    double P[9];
    int i, j, k;
    for (i = 0; i < 3; i++) for (j = 0; j < 3; j++) {
        double s = i == j ? 1.0 : 0.0;
        for (k = 0; k < LG_L; k++) s += A[k * 3 + i] * A[k * 3 + j] / (lg_sigma * lg_sigma);
        P[i * 3 + j] = s;
    }
    inv3(P, S);
    for (i = 0; i < 3; i++) {
        double s = 0.0;
        for (j = 0; j < 3; j++) {
            double b = 0.0;
            for (k = 0; k < LG_L; k++) b += A[k * 3 + j] * (double)x[k] / (lg_sigma * lg_sigma);
            s += S[i * 3 + j] * b;
        }
        mu[i] = s;
    }
}

#define run pt_cli   /* tests/main.c */

static char lg_dir[256];
static int lg_trained = 0;

/* Write the training set and train through the CLI (once; later tests reuse it). */
static int lg_setup(pt *t) {
    int n = pt_quick ? 3000 : (getenv("LG_N") ? atoi(getenv("LG_N")) : 20000), i;
    float *th, *x;
    double A[LG_L * LG_D];
    size_t shp[2];
    ppd_rng r;
    char path[512], cmd[2048];
    int rc;
    if (lg_trained) return lg_trained > 0;
    lg_trained = -1;
    snprintf(lg_dir, sizeof lg_dir, "/tmp/ppdsbi_test_sbi_XXXXXX");
    if (!mkdtemp(lg_dir)) { PT_CHECK(t, 0 && "mkdtemp"); return 0; }
    lg_matrix(A);
    th = (float *)malloc(sizeof(float) * n * LG_D); x = (float *)malloc(sizeof(float) * n * LG_L);
    ppd_rng_seed(&r, 1, 7);
    for (i = 0; i < n; i++) lg_draw(&r, A, th + i * LG_D, x + i * LG_L);
    x[5 * LG_L + 3] = NAN;                       /* one bad row: must be dropped */
    shp[0] = (size_t)n; shp[1] = LG_D;
    snprintf(path, sizeof path, "%s/theta.npy", lg_dir);
    PT_OK(t, ppd_npy_save(path, th, 2, shp, NULL));
    shp[1] = LG_L;
    snprintf(path, sizeof path, "%s/x.npy", lg_dir);
    PT_OK(t, ppd_npy_save(path, x, 2, shp, NULL));
    free(th); free(x);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/model.ppd --no-encoder --prior gaussian --seed 3 %s > %s/train.log 2>&1",
             lg_dir, lg_dir, pt_quick ? "--max-epochs-flow 4" : (getenv("LG_ARGS") ? getenv("LG_ARGS") : "--max-epochs-flow 30 --batch 256 --lr 1e-3 --lr-cosine"), lg_dir);
    rc = run(cmd);
    PT_CHECK(t, rc == 0);
    if (rc != 0) { PT_MSG(t, "train failed (%d); see %s/train.log", rc, lg_dir); return 0; }
    lg_trained = 1;
    return 1;
}

static void test_linear_gaussian_cli(pt *t) {
    enum { M = 10 };
    int n = pt_quick ? 2000 : 5000, k, j, i;
    double A[LG_L * LG_D], emean[3] = { 0, 0, 0 }, evar[3] = { 0, 0, 0 }, ecor = 0, mmax = 0;
    float th[M * LG_D], x[M * LG_L];
    ppd_rng r;
    ppd_array smp;
    size_t shp[2];
    char path[512], cmd[2048];
    if (!lg_setup(t)) return;
    lg_matrix(A);
    /* fresh draws, never seen in training, from the bulk of the prior
       (|theta_j| <= 2.5): a flow is not asked to extrapolate into the
       prior's 1e-2 tails, where the data box also truncates the posterior */
    ppd_rng_seed(&r, 99, 0);
    for (k = 0; k < M; k++) {
        int ok;
        do {
            lg_draw(&r, A, th + k * LG_D, x + k * LG_L);
            ok = fabs(th[k * LG_D]) <= 2.5 && fabs(th[k * LG_D + 1]) <= 2.5 && fabs(th[k * LG_D + 2]) <= 2.5;
        } while (!ok);
    }
    shp[0] = M; shp[1] = LG_L;
    snprintf(path, sizeof path, "%s/xo.npy", lg_dir);
    PT_OK(t, ppd_npy_save(path, x, 2, shp, NULL));
    snprintf(cmd, sizeof cmd, "./build/ppdsbi posterior --model %s/model.ppd --x %s -n %d --out %s/samples.npy --seed 5 > %s/post.log 2>&1",
             lg_dir, path, n, lg_dir, lg_dir);
    PT_CHECK(t, run(cmd) == 0);
    snprintf(path, sizeof path, "%s/samples.npy", lg_dir);
    if (!PT_OK(t, ppd_npy_load(path, &smp, NULL, NULL))) return;
    PT_CHECK(t, smp.ndim == 3 && smp.shape[0] == M && (int)smp.shape[1] == n && smp.shape[2] == LG_D);
    for (k = 0; k < M; k++) {
        double mu[3], S[9], m[3] = { 0, 0, 0 }, C[9] = { 0 };
        const float *s = smp.data + (size_t)k * n * LG_D;
        lg_posterior(A, x + k * LG_L, mu, S);
        for (i = 0; i < n; i++) for (j = 0; j < 3; j++) m[j] += (double)s[i * 3 + j] / n;
        for (i = 0; i < n; i++) {
            int a, b;
            for (a = 0; a < 3; a++) for (b = 0; b < 3; b++) C[a * 3 + b] += ((double)s[i * 3 + a] - m[a]) * ((double)s[i * 3 + b] - m[b]) / (n - 1);
        }
        for (j = 0; j < 3; j++) {
            double z = fabs(m[j] - mu[j]) / sqrt(S[j * 4]);
            emean[j] += z / M;
            evar[j] += fabs(C[j * 4] / S[j * 4] - 1.0) / M;
            if (z > mmax) mmax = z;
            if (z > 0.5) PT_MSG(t, "x %d dim %d: mean %.3f exact %.3f (sd %.3f), sample sd %.3f", k, j, m[j], mu[j], sqrt(S[j * 4]), sqrt(C[j * 4]));
        }
        ecor += (fabs(C[1] / sqrt(C[0] * C[4]) - S[1] / sqrt(S[0] * S[4])) + fabs(C[2] / sqrt(C[0] * C[8]) - S[2] / sqrt(S[0] * S[8])) +
                 fabs(C[5] / sqrt(C[4] * C[8]) - S[5] / sqrt(S[4] * S[8]))) / (3.0 * M);
    }
    PT_MSG(t, "over %d held-out x: mean |mu err|/sigma = %.3f %.3f %.3f (max %.3f); mean |var ratio - 1| = %.3f %.3f %.3f; mean |corr err| = %.3f",
           M, emean[0], emean[1], emean[2], mmax, evar[0], evar[1], evar[2], ecor);
    if (!pt_quick) {
        for (j = 0; j < 3; j++) { PT_CHECK(t, emean[j] < 0.1); PT_CHECK(t, evar[j] < 0.15); }
        PT_CHECK(t, ecor < 0.1);
    } else PT_CHECK(t, emean[0] < 1.0);
    ppd_array_free(&smp, NULL);
}

/* C API on the CLI-trained model: log_prob matches the samples' density
   shape (Gaussian: log q differences ~ Mahalanobis), MAP ~ posterior mode. */
static void test_api_map(pt *t) {
    ppd_sbi_model m;
    double A[LG_L * LG_D], mu[3], S[9], P[9], e = 0;
    float th[3], x[LG_L], map[3], lp;
    ppd_rng r;
    char path[512];
    int j;
    ppd_err err;
    if (!lg_setup(t)) return;
    snprintf(path, sizeof path, "%s/model.ppd", lg_dir);
    if (!PT_OK(t, ppd_sbi_load(&m, path, NULL, &err))) { PT_MSG(t, "%s", err.msg); return; }
    PT_CHECK(t, m.d == 3 && m.l == LG_L && !m.has_encoder && m.n_test > 0);
    lg_matrix(A);
    ppd_rng_seed(&r, 1234, 0);
    lg_draw(&r, A, th, x);
    lg_posterior(A, x, mu, S);
    inv3(S, P);
    PT_OK(t, ppd_sbi_map(&m, x, pt_quick ? 500 : 5000, 100, &r, map, &lp, 1, NULL));
    for (j = 0; j < 3; j++) e += ((double)map[j] - mu[j]) * ((double)map[j] - mu[j]) / S[j * 4];
    PT_MSG(t, "MAP (%.3f %.3f %.3f) mode (%.3f %.3f %.3f): |err|/sigma %.3f", (double)map[0], (double)map[1], (double)map[2], mu[0], mu[1], mu[2], sqrt(e / 3));
    if (!pt_quick) PT_CHECK(t, sqrt(e / 3) < 0.25);   /* a mode is a noisier estimate than a mean */
    /* log q(mu +- sigma_j e_j) - log q(mu) ~ -P_jj S_jj / 2: averaged over
       the 6 points the curvature of log q matches the exact posterior's */
    {
        float pts[7 * 3], lps[7];
        double ratio = 0.0;
        int q;
        for (q = 0; q < 7; q++) for (j = 0; j < 3; j++) pts[q * 3 + j] = (float)mu[j];
        for (q = 0; q < 6; q++) pts[(q + 1) * 3 + q / 2] += (float)((q % 2 ? -1.0 : 1.0) * sqrt(S[(q / 2) * 4]));
        PT_OK(t, ppd_sbi_log_prob(&m, x, 7, pts, lps, 1, NULL));
        for (q = 0; q < 6; q++) ratio += (double)(lps[q + 1] - lps[0]) / (-0.5 * P[(q / 2) * 4] * S[(q / 2) * 4]) / 6.0;
        PT_MSG(t, "log q curvature / exact, mean over 6 one-sigma steps: %.3f", ratio);
        if (!pt_quick) PT_NEAR(t, ratio, 1.0, 0.0, 0.25);
        /* a declared Gaussian prior has no box: far out log q is finite and far below the mode */
        pts[0] = 1e3f;
        PT_OK(t, ppd_sbi_log_prob(&m, x, 2, pts, lps, 1, NULL));
        PT_CHECK(t, isfinite(lps[0]) && lps[0] < lps[1] - 100.0f);
    }
    /* non-finite spectrum refused with the index */
    x[7] = NAN;
    PT_EQ_STATUS(t, ppd_sbi_map(&m, x, 10, 0, &r, map, NULL, 1, &err), PPD_ERR_NOT_FINITE);
    PT_CHECK(t, strstr(err.msg, "x[7]") != NULL);
    ppd_sbi_destroy(&m);
}

/* Bad inputs through the CLI: exit codes of cli.h, no crash. */
static void test_cli_bad(pt *t) {
    char cmd[2048], path[512];
    FILE *f;
    if (!lg_setup(t)) return;
    /* its own observation, so the case runs alone under --filter */
    {
        float th1[LG_D], x1[LG_L];
        double A[LG_L * LG_D];
        size_t shp1[2] = { 1, LG_L };
        ppd_rng r;
        lg_matrix(A);
        ppd_rng_seed(&r, 98, 0);
        lg_draw(&r, A, th1, x1);
        snprintf(path, sizeof path, "%s/xo_bad.npy", lg_dir);
        PT_OK(t, ppd_npy_save(path, x1, 2, shp1, NULL));
    }
    PT_CHECK(t, run("./build/ppdsbi train --data /nonexistent_dir --out /tmp/x.ppd > /dev/null 2>&1") == 3);
    PT_CHECK(t, run("./build/ppdsbi train --bogus > /dev/null 2>&1") == 1);
    PT_CHECK(t, run("./build/ppdsbi posterior --model /nonexistent.ppd --x /nonexistent.npy --out /tmp/s.npy > /dev/null 2>&1") == 3);
    /* spectrum of the wrong length -> bad input */
    snprintf(cmd, sizeof cmd, "./build/ppdsbi posterior --model %s/model.ppd --x %s/theta.npy --out %s/s.npy -n 10 > /dev/null 2>&1", lg_dir, lg_dir, lg_dir);
    PT_CHECK(t, run(cmd) == 2);
    /* corrupt model file -> bad input (checksum) */
    snprintf(path, sizeof path, "%s/model.ppd", lg_dir);
    snprintf(cmd, sizeof cmd, "cp %s %s/bad.ppd", path, lg_dir);
    PT_CHECK(t, run(cmd) == 0);
    snprintf(path, sizeof path, "%s/bad.ppd", lg_dir);
    f = fopen(path, "r+b");
    if (PT_CHECK(t, f != NULL)) { fseek(f, 200, SEEK_SET); fputc(0x5a, f); fclose(f); }
    snprintf(cmd, sizeof cmd, "./build/ppdsbi map --model %s --x %s/xo_bad.npy > /dev/null 2>&1", path, lg_dir);
    PT_CHECK(t, run(cmd) == 2);
    /* the MAP command on the good model works (no built-in simulator: says so) */
    snprintf(cmd, sizeof cmd, "./build/ppdsbi map --model %s/model.ppd --x %s/xo_bad.npy -n 200 --refine 5 > %s/map.log 2>&1", lg_dir, lg_dir, lg_dir);
    PT_CHECK(t, run(cmd) == 0);
    /* train log reports the dropped NaN row */
    snprintf(path, sizeof path, "%s/train.log", lg_dir);
    f = fopen(path, "rb");
    if (PT_CHECK(t, f != NULL)) {
        char buf[8192];
        size_t nr = fread(buf, 1, sizeof buf - 1, f);
        buf[nr] = '\0';
        fclose(f);
        PT_CHECK(t, strstr(buf, "dropped 1 ") != NULL);
    }
    snprintf(cmd, sizeof cmd, "rm -rf %s", lg_dir);
    run(cmd);
}

/* Small in-process pipeline run with the encoder when the data allow it
   (x of length 64), and the serialise / deserialise round trip. */
static void test_api_roundtrip(pt *t) {
    int n = 600, i;
    float *th = (float *)malloc(sizeof(float) * n * 2), *x = (float *)malloc(sizeof(float) * n * 8);
    float lp1[4], lp2[4];
    ppd_dataset ds;
    ppd_sbi_desc sd;
    ppd_sbi_model m, m2;
    ppd_sbi_report rep;
    ppd_buf b;
    ppd_rd rd;
    ppd_rng r;
    ppd_err err;
    ppd_rng_seed(&r, 3, 3);
    for (i = 0; i < n; i++) {
        int k;
        th[2 * i] = (float)ppd_rng_normal(&r); th[2 * i + 1] = (float)ppd_rng_normal(&r);
        for (k = 0; k < 8; k++) x[8 * i + k] = th[2 * i + (k & 1)] * (1.0f + 0.1f * k) + 0.3f * (float)ppd_rng_normal(&r);
    }
    ds.n = n; ds.d = 2; ds.l = 8; ds.theta = th; ds.x = x;
    memset(&sd, 0, sizeof sd);
    sd.no_encoder = 1; sd.seed = 5; sd.flow_train.max_epochs = 3;
    if (!PT_OK(t, ppd_sbi_train(&m, &ds, &sd, &rep, &err))) { PT_MSG(t, "%s", err.msg); free(th); free(x); return; }
    PT_CHECK(t, rep.n_test == 90 && rep.n_used == 510 && rep.flow_epochs == 3);
    memset(&b, 0, sizeof b);
    PT_OK(t, ppd_sbi_serialize(&m, &b));
    memset(&rd, 0, sizeof rd); rd.p = b.data; rd.len = b.len;
    PT_OK(t, ppd_sbi_deserialize(&m2, &rd, NULL, NULL));
    PT_OK(t, ppd_sbi_log_prob(&m, x, 2, th, lp1, 1, NULL));
    PT_OK(t, ppd_sbi_log_prob(&m2, x, 2, th, lp2, 1, NULL));
    PT_CHECK(t, memcmp(lp1, lp2, sizeof(float) * 2) == 0);
    PT_CHECK(t, m2.n_test == 90 && !strcmp(m2.names[1], "theta1"));
    for (i = 1; i < 40; i += 7) {   /* truncated images fail cleanly */
        ppd_sbi_model m3;
        memset(&rd, 0, sizeof rd); rd.p = b.data; rd.len = b.len * (size_t)i / 41;
        PT_CHECK(t, ppd_sbi_deserialize(&m3, &rd, NULL, NULL) != PPD_OK);
    }
    ppd_buf_free(&b);
    ppd_sbi_destroy(&m); ppd_sbi_destroy(&m2);
    free(th); free(x);
}

/* The encoder path: a linear-Gaussian *spectrum* (Gaussian-bump templates on
   L = 200 bins, ml.md §8 item 18) through encoder -> flow in process. The
   posterior mean must track the exact one across test spectra (correlation),
   and the model file must round-trip with the encoder inside. */
static void test_encoder_pipeline(pt *t) {
    enum { L = 200, D = 2 };
    int n = pt_quick ? 400 : 3000, i, k, j;
    float *th = (float *)malloc(sizeof(float) * n * D), *x = (float *)malloc(sizeof(float) * n * L);
    double phi[D][L];
    ppd_dataset ds;
    ppd_sbi_desc sd;
    ppd_sbi_model m, m2;
    ppd_sbi_report rep;
    ppd_rng r;
    ppd_err err;
    char path[256];
    double sxy = 0, sxx = 0, syy = 0, mx = 0, my = 0;
    int M = 20, ns = 500;
    float *smp = (float *)malloc(sizeof(float) * ns * D), est[20], tru[20];
    for (j = 0; j < D; j++) for (k = 0; k < L; k++) {
        double c = 60.0 + 80.0 * j, w = 12.0;
        phi[j][k] = exp(-0.5 * (k - c) * (k - c) / (w * w));
    }
    ppd_rng_seed(&r, 11, 0);
    for (i = 0; i < n; i++) {
        for (j = 0; j < D; j++) th[i * D + j] = (float)ppd_rng_normal(&r);
        for (k = 0; k < L; k++) {
            double v = 2.0 + 0.1 * ppd_rng_normal(&r);   /* offset keeps the encoder's norm away from 0 */
            for (j = 0; j < D; j++) v += phi[j][k] * (double)th[i * D + j];
            x[i * L + k] = (float)v;
        }
    }
    ds.n = n; ds.d = D; ds.l = L; ds.theta = th; ds.x = x;
    memset(&sd, 0, sizeof sd);
    sd.seed = 8;
    sd.n_flows = 1; sd.flow.n_transforms = 3;   /* one small flow: the test is about the encoder path */
    sd.enc.filters[0] = 8; sd.enc.filters[1] = 16; sd.enc.filters[2] = 32;
    sd.enc_train.epochs = pt_quick ? 2 : 25;
    sd.flow_train.max_epochs = pt_quick ? 2 : 40;
    if (!PT_OK(t, ppd_sbi_train(&m, &ds, &sd, &rep, &err))) { PT_MSG(t, "%s", err.msg); goto done; }
    PT_CHECK(t, m.has_encoder && m.c == D);
    PT_MSG(t, "encoder %d epochs (val loss %.3f), flow %d epochs (val log q %.3f)", rep.enc_epochs, rep.enc_val_loss, rep.flow_epochs, rep.flow_best_val);
    snprintf(path, sizeof path, "/tmp/ppdsbi_test_enc_%d.ppd", (int)getpid());
    PT_OK(t, ppd_sbi_save(&m, path, NULL));
    PT_OK(t, ppd_sbi_load(&m2, path, NULL, &err));
    remove(path);
    PT_CHECK(t, m2.has_encoder && m2.l == L);
    /* posterior mean of theta0 vs truth over M test spectra: the exact
       posterior mean correlates with theta0 at rho ~ 0.99 here (SNR >> 1) */
    for (k = 0; k < M; k++) {
        float xo[L], tt[D];
        double mean = 0;
        for (j = 0; j < D; j++) tt[j] = (float)ppd_rng_normal(&r);
        for (i = 0; i < L; i++) { double v = 2.0 + 0.1 * ppd_rng_normal(&r); for (j = 0; j < D; j++) v += phi[j][i] * (double)tt[j]; xo[i] = (float)v; }
        if (!PT_OK(t, ppd_sbi_posterior_sample(&m2, xo, ns, &r, smp, NULL, NULL, 1, &err))) { PT_MSG(t, "%s", err.msg); break; }
        for (i = 0; i < ns; i++) mean += (double)smp[i * D] / ns;
        est[k] = (float)mean; tru[k] = tt[0];
    }
    for (k = 0; k < M; k++) { mx += (double)est[k] / M; my += (double)tru[k] / M; }
    for (k = 0; k < M; k++) { sxy += ((double)est[k] - mx) * ((double)tru[k] - my); sxx += ((double)est[k] - mx) * ((double)est[k] - mx); syy += ((double)tru[k] - my) * ((double)tru[k] - my); }
    PT_MSG(t, "corr(posterior mean, truth) over %d spectra: %.3f", M, sxy / sqrt(sxx * syy + 1e-30));
    if (!pt_quick) PT_CHECK(t, sxy / sqrt(sxx * syy + 1e-30) > 0.9);
    ppd_sbi_destroy(&m2);
    ppd_sbi_destroy(&m);
done:
    free(th); free(x); free(smp);
}

/* ctx_noise and truncate = -1 against closed forms: theta ~ N(0, I2),
   x = theta + N(0, 0.5^2 I2), flow on x. Jittering the contexts by
   c * sd(x) (sd(x)^2 = 1.25) makes the noise variance v = 0.25 + 1.25 c^2,
   so the posterior variance at x = 0 is v / (1 + v): 0.2 clean, 0.6 at c = 1.
   truncate = -1 keeps samples outside a (deliberately narrow) box and gives
   a finite log q there; the default rejects them. */
static void test_ctx_noise_truncate(pt *t) {
    int n = pt_quick ? 1500 : 4000, i, k, c, ns = 4000, out_box;
    float *th = (float *)malloc(sizeof(float) * n * 2), *x = (float *)malloc(sizeof(float) * n * 2);
    float *smp = (float *)malloc(sizeof(float) * ns * 2), x0[2] = { 0.0f, 0.0f }, far[2] = { 0.0f, 0.9f }, lp;
    double lo[2] = { -3.0, -0.4 }, hi[2] = { 3.0, 0.4 }, var[2];
    ppd_dataset ds;
    ppd_sbi_desc sd;
    ppd_sbi_model m;
    ppd_rng r;
    ppd_err err;
    ppd_rng_seed(&r, 11, 0);
    for (i = 0; i < 2 * n; i++) { th[i] = (float)ppd_rng_normal(&r); x[i] = th[i] + 0.5f * (float)ppd_rng_normal(&r); }
    ds.n = n; ds.d = 2; ds.l = 2; ds.theta = th; ds.x = x;
    for (c = 0; c < 2; c++) {
        double s1 = 0.0, s2 = 0.0, want = c ? 0.6 : 0.2;
        memset(&sd, 0, sizeof sd);
        sd.no_encoder = 1; sd.seed = 7; sd.truncate = -1; sd.ctx_noise = c ? 1.0f : 0.0f;
        sd.n_flows = 1; sd.flow.n_transforms = 3;   /* one small flow: the test is about ctx_noise */
        sd.flow_train.max_epochs = pt_quick ? 15 : 40; sd.flow_train.batch = 256; sd.flow_train.lr = 2e-3f;
        if (!PT_OK(t, ppd_sbi_train(&m, &ds, &sd, NULL, &err))) { PT_MSG(t, "%s", err.msg); break; }
        ppd_rng_seed(&r, 12, (uint64_t)c);
        if (PT_OK(t, ppd_sbi_posterior_sample(&m, x0, ns, &r, smp, NULL, NULL, 1, &err))) {
            for (k = 0; k < 2; k++) {
                s1 = s2 = 0.0;
                for (i = 0; i < ns; i++) { s1 += (double)smp[2 * i + k]; s2 += (double)smp[2 * i + k] * (double)smp[2 * i + k]; }
                var[k] = s2 / ns - (s1 / ns) * (s1 / ns);
                PT_MSG(t, "ctx_noise %d: posterior var[%d] %.3f (exact %.2f)", c, k, var[k], want);
                /* quick runs (C++/ASan) train on 1500 rows for 15 epochs: looser,
                   but 0.2 vs 0.6 stay apart (0.1-0.3 vs 0.3-0.9) */
                PT_CHECK(t, fabs(var[k] / want - 1.0) < (pt_quick ? 0.5 : 0.3));
            }
        }
        ppd_sbi_destroy(&m);
    }
    /* the box: theta_1 ~ U(-0.4, 0.4) now (a box narrower than the data is an error).
       c = 0 default (flow in the box's logit space): nothing outside, no rejection;
       c = 1 raw theta, no truncation: the flow's smooth edges leak past the box;
       c = 2 raw theta + truncate = 1: rejected, log q -inf outside */
    for (i = 0; i < n; i++) { th[2 * i + 1] = (float)(-0.4 + 0.8 * ppd_rng_uniform(&r)); x[2 * i + 1] = th[2 * i + 1] + 0.5f * (float)ppd_rng_normal(&r); }
    lo[0] = -8.0; hi[0] = 8.0;
    memset(&sd, 0, sizeof sd);
    sd.no_encoder = 1; sd.seed = 7; sd.truncate = 1; sd.flow_train.max_epochs = 2;
    PT_EQ_STATUS(t, ppd_sbi_train(&m, &ds, &sd, NULL, &err), PPD_ERR_INVALID_ARG);   /* truncation without a box */
    sd.lo = lo; sd.hi = hi; hi[1] = 0.3;
    PT_EQ_STATUS(t, ppd_sbi_train(&m, &ds, &sd, NULL, &err), PPD_ERR_OUT_OF_PRIOR);  /* box narrower than the data */
    PT_CHECK(t, strstr(err.msg, "theta[1]") != NULL);
    hi[1] = 0.4;
    for (c = 0; c < 3; c++) {
        ppd_flow_sample_info info;
        memset(&sd, 0, sizeof sd);
        sd.no_encoder = 1; sd.seed = 7; sd.lo = lo; sd.hi = hi;
        sd.prior_transform = c ? -1 : 0; sd.truncate = c == 2 ? 1 : 0;
        sd.n_flows = 1; sd.flow.n_transforms = 3;
        sd.flow_train.max_epochs = 5;
        if (!PT_OK(t, ppd_sbi_train(&m, &ds, &sd, NULL, &err))) { PT_MSG(t, "%s", err.msg); break; }
        ppd_rng_seed(&r, 13, 0);
        if (PT_OK(t, ppd_sbi_posterior_sample(&m, x0, 1000, &r, smp, NULL, &info, 1, &err))) {
            for (out_box = 0, i = 0; i < 1000; i++) out_box += smp[2 * i + 1] < -0.4f || smp[2 * i + 1] > 0.4f;
            PT_MSG(t, "case %d: %d of 1000 outside the box, acceptance %.3f", c, out_box, info.acceptance);
            PT_CHECK(t, c == 1 ? out_box > 10 : out_box == 0);
            if (c == 0) PT_CHECK(t, info.acceptance == 1.0);
        }
        far[1] = 0.5f;
        PT_OK(t, ppd_sbi_log_prob(&m, x0, 1, far, &lp, 1, &err));
        PT_CHECK(t, c == 1 ? isfinite(lp) : (isinf(lp) && lp < 0));
        ppd_sbi_destroy(&m);
    }
    free(th); free(x); free(smp);
}

/* Checkpoint/resume through the CLI (issue 8): train 4 encoder + 4 flow
   epochs uninterrupted; separately stop after 2 epochs (inside the encoder
   stage) and after 6 (inside the flow stage), resume each from its
   checkpoint, and require byte-identical model files. Also: a SIGKILL'd run
   (killed right after its first checkpoint) resumes to the same file. */
static int resume__same(const char *a, const char *b) {
    FILE *fa = fopen(a, "rb"), *fb = fopen(b, "rb");
    int same = fa && fb, ca = 0, cb = 0;
    while (same && ca != EOF) { ca = fgetc(fa); cb = fgetc(fb); if (ca != cb) same = 0; }
    if (fa) fclose(fa);
    if (fb) fclose(fb);
    return same;
}

static void test_resume_cli(pt *t) {
    char dir[64] = "/tmp/ppd_resume_XXXXXX", cmd[2048], a[256], b[256], c[256], args[512];
    int stops[2] = { 2, 6 }, k;
    if (!mkdtemp(dir)) { PT_CHECK(t, 0 && "mkdtemp"); return; }
    snprintf(args, sizeof args, "--data %s/d --epochs-encoder 4 --max-epochs-flow 4 --filters 4,8,8 --seed 5", dir);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi simulate -n 300 --seed 3 --bins 100 --out %s/d --threads 2 2>/dev/null", dir);
    if (!PT_CHECK(t, run(cmd) == 0)) return;
    snprintf(a, sizeof a, "%s/full.ppd", dir);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train %s --out %s >/dev/null 2>&1", args, a);
    PT_CHECK(t, run(cmd) == 0);
    for (k = 0; k < 2; k++) {
        snprintf(b, sizeof b, "%s/r%d.ppd", dir, k);
        snprintf(c, sizeof c, "%s/c%d", dir, k);
        snprintf(cmd, sizeof cmd, "./build/ppdsbi train %s --out %s --checkpoint %s --stop-after-epochs %d >/dev/null 2>&1",
                 args, b, c, stops[k]);
        PT_CHECK(t, run(cmd) == 4);                  /* stopped: exit 4, no model written */
        PT_CHECK(t, access(b, F_OK) != 0 && access(c, F_OK) == 0);
        snprintf(cmd, sizeof cmd, "./build/ppdsbi train %s --out %s --checkpoint %s --resume >/dev/null 2>&1", args, b, c);
        PT_CHECK(t, run(cmd) == 0);
        if (!PT_CHECK(t, resume__same(a, b))) PT_MSG(t, "resume after %d epochs differs from the uninterrupted run", stops[k]);
        remove(b); remove(c);
    }
    /* a real kill: poll for the first checkpoint, SIGKILL, resume */
    snprintf(b, sizeof b, "%s/k.ppd", dir);
    snprintf(c, sizeof c, "%s/ck", dir);
    snprintf(cmd, sizeof cmd, "sh -c './build/ppdsbi train %s --out %s --checkpoint %s >/dev/null 2>&1 & p=$!; "
             "i=0; while [ ! -f %s ] && [ $i -lt 3000 ]; do sleep 0.01; i=$((i+1)); done; kill -9 $p 2>/dev/null; wait $p 2>/dev/null; true'",
             args, b, c, c);
    PT_CHECK(t, run(cmd) == 0);
    PT_CHECK(t, access(c, F_OK) == 0);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train %s --out %s --checkpoint %s --resume >/dev/null 2>&1", args, b, c);
    PT_CHECK(t, run(cmd) == 0);
    if (!PT_CHECK(t, resume__same(a, b))) PT_MSG(t, "resume after SIGKILL differs from the uninterrupted run");
    /* a checkpoint from other options is refused, not silently mixed */
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train %s --out %s/x.ppd --checkpoint %s --resume --no-encoder >/dev/null 2>&1", args, dir, c);
    PT_CHECK(t, run(cmd) == 2);
    snprintf(cmd, sizeof cmd, "rm -rf %s", dir);
    PT_CHECK(t, run(cmd) == 0);
}

/* Priors are declared, never guessed (CLI): a dataset without meta.json and
   without --prior, a malformed meta.json, lo/hi of the wrong length, only one
   of lo/hi, an unknown family, and a box narrower than the training thetas
   are each refused with exit 2 and a message; a bad --prior spec is a usage
   error (1). Declared priors train (0); --test-frac 0 holds out nothing. */
static int cp__write(const char *dir, const char *name, const char *text) {
    char path[512];
    FILE *f;
    snprintf(path, sizeof path, "%s/%s", dir, name);
    if (!text) return remove(path) == 0 ? 0 : -1;
    f = fopen(path, "w");
    if (!f) return -1;
    fputs(text, f);
    return fclose(f);
}
static int cp__train(const char *dir, const char *args, const char *needle) {
    char cmd[2048], path[512], buf[4096];
    FILE *f;
    size_t n;
    int rc;
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/m.ppd --no-encoder --max-epochs-flow 1 %s > %s/log 2>&1",
             dir, dir, args, dir);
    rc = run(cmd);
    snprintf(path, sizeof path, "%s/log", dir);
    f = fopen(path, "r");
    n = f ? fread(buf, 1, sizeof buf - 1, f) : 0;
    if (f) fclose(f);
    buf[n] = '\0';
    if (needle && !strstr(buf, needle)) { printf("    [sbi/cli_prior] '%s' not in: %s\n", needle, buf); return 100 + rc; }
    return rc;
}
static void test_cli_prior(pt *t) {
    char dir[256] = "/tmp/ppd_prior_XXXXXX", path[512];
    float th[200 * 2], x[200 * 3];
    size_t shp[2];
    ppd_rng r;
    int i;
    if (!mkdtemp(dir)) { PT_CHECK(t, 0 && "mkdtemp"); return; }
    ppd_rng_seed(&r, 77, 0);
    for (i = 0; i < 200; i++) {
        th[2 * i] = (float)ppd_rng_uniform(&r); th[2 * i + 1] = (float)ppd_rng_normal(&r);
        x[3 * i] = th[2 * i]; x[3 * i + 1] = th[2 * i + 1]; x[3 * i + 2] = (float)ppd_rng_normal(&r);
    }
    shp[0] = 200; shp[1] = 2;
    snprintf(path, sizeof path, "%s/theta.npy", dir); PT_OK(t, ppd_npy_save(path, th, 2, shp, NULL));
    shp[1] = 3;
    snprintf(path, sizeof path, "%s/x.npy", dir); PT_OK(t, ppd_npy_save(path, x, 2, shp, NULL));
    PT_CHECK(t, cp__train(dir, "", "no prior declared") == 2);
    PT_CHECK(t, cp__train(dir, "--prior 'box:0,1;gaussian' --test-frac 0", "test held out 0") == 0);
    PT_CHECK(t, cp__train(dir, "--prior 'box:0,1;gaussian'", "test held out 30") == 0);   /* default 0.15 */
    PT_CHECK(t, cp__train(dir, "--prior 'box:0,0.5;gaussian'", "outside the declared box prior") == 2);
    PT_CHECK(t, cp__train(dir, "--prior box:0,1", "outside the declared box prior") == 2);   /* N(0,1) theta_1 in [0,1]? */
    PT_CHECK(t, cp__train(dir, "--prior 'cube:0,1;gaussian'", "unknown prior family") == 1);
    PT_CHECK(t, cp__train(dir, "--prior 'box:0;gaussian'", "wants LO,HI") == 1);
    PT_CHECK(t, cp__train(dir, "--prior 'box:1,0;gaussian'", "needs finite lo < hi") == 2);
    PT_CHECK(t, cp__write(dir, "meta.json", "{\"prior\": [\"box\", \"gaussian\"], \"lo\": [0, 0], \"hi\": [1,") == 0);
    PT_CHECK(t, cp__train(dir, "", "not well-formed JSON") == 2);
    PT_CHECK(t, cp__write(dir, "meta.json", "{\"prior\": [\"box\", \"gaussian\"], \"lo\": [0, 0, 0], \"hi\": [1, 0, 0]}") == 0);
    PT_CHECK(t, cp__train(dir, "", "\"lo\" has 3 entries, the data have D = 2") == 2);
    PT_CHECK(t, cp__write(dir, "meta.json", "{\"prior\": [\"box\", \"gaussian\"], \"lo\": [0, 0]}") == 0);
    PT_CHECK(t, cp__train(dir, "", "give both \"lo\" and \"hi\"") == 2);
    PT_CHECK(t, cp__write(dir, "meta.json", "{\"prior\": [\"box\", \"normal\"], \"lo\": [0, 0], \"hi\": [1, 0]}") == 0);
    PT_CHECK(t, cp__train(dir, "", "unknown family") == 2);
    PT_CHECK(t, cp__write(dir, "meta.json", "{\"names\": [\"a\"], \"prior\": [\"box\", \"gaussian\"], \"lo\": [0, 0], \"hi\": [1, 0]}") == 0);
    PT_CHECK(t, cp__train(dir, "", "\"names\" has 1 entries") == 2);
    PT_CHECK(t, cp__write(dir, "meta.json", "{\"lo\": [0, -9], \"hi\": [0.9, 9]}") == 0);     /* box for all, too narrow in theta_0 */
    PT_CHECK(t, cp__train(dir, "", "theta[0]") == 2);
    PT_CHECK(t, cp__write(dir, "meta.json", "{\"names\": [\"a\", \"b\"], \"prior\": [\"box\", \"gaussian\"], \"lo\": [0, 0], \"hi\": [1, 0]}") == 0);
    PT_CHECK(t, cp__train(dir, "", "prior") == 0);
    PT_CHECK(t, cp__train(dir, "--prior none", NULL) == 0);                                 /* --prior wins over meta.json */
    PT_CHECK(t, cp__write(dir, "meta.json", NULL) == 0);
    PT_CHECK(t, cp__write(dir, "log", NULL) == 0);
    PT_CHECK(t, cp__write(dir, "m.ppd", NULL) == 0);
    remove(dir);
    snprintf(path, sizeof path, "rm -rf %s", dir);
    PT_CHECK(t, run(path) == 0);
}

/* Exact posteriors at a prior edge (NPE, flow on x, default options).
   theta ~ U([-1, 1]^2), x0 = theta0^2 + 0.03 n0, x1 = theta1 + 0.05 n1: the
   posterior factorises, each marginal is known on a 1-D grid.
   A: x = (0.85, 0): theta0 bimodal at +-0.922 (modes 0.016 wide, 5 widths
      from the edges), equal weights; theta1 N(0, 0.05^2).
   B: x = (0, 1.02): theta1 a normal N(1.02, 0.05^2) cut at the edge 1 (the
      mode is on the boundary); theta0 a quartic-exponential around 0.
   Distance per observation: the largest over the two marginals of the 1-D
   Wasserstein-1 distance between the samples and the exact marginal, in
   units of the exact sd; and in A the weight of the theta0 > 0 mode (exact
   0.5). Thresholds from an sbi-style PyTorch MAF (sbi's recipe: z-scored raw
   theta, rejection outside the box) trained on the same 10,000 simulations
   (tools/toy_edge_peer.py, seed 0): its distances are 0.60 (A) and 0.70 (B),
   its mode weight 0.487, and 6.5% / 48% of its draws fall outside the box.
   The flow must do at least as well: distance < 0.60 / 0.70, mode weight
   within 0.05 of 1/2, and no sample outside the box. Measured here: see
   docs/calibration.md. PPD_TOY_OUT=DIR writes the data there. */
static double te__post(int which, int obs, double th) {
    /* unnormalised exact marginal */
    if (which == 0) { double x = obs == 0 ? 0.85 : 0.0, r = (x - th * th) / 0.03; return exp(-0.5 * r * r); }
    { double x = obs == 0 ? 0.0 : 1.02, r = (x - th) / 0.05; return exp(-0.5 * r * r); }
}
/* W1(samples, exact) / exact sd, by the CDFs on a grid of [-1, 1] */
static double te__w1(const float *smp, int ns, int stride, int which, int obs) {
    enum { G = 4000 };
    static double pdf[G], cdf_s[G];
    double z = 0.0, mu = 0.0, var = 0.0, w = 0.0, c = 0.0, h = 2.0 / G;
    int i, k;
    for (i = 0; i < G; i++) { double t = -1.0 + (i + 0.5) * h; pdf[i] = te__post(which, obs, t); z += pdf[i]; }
    for (i = 0; i < G; i++) { double t = -1.0 + (i + 0.5) * h; pdf[i] /= z; mu += pdf[i] * t; }
    for (i = 0; i < G; i++) { double t = -1.0 + (i + 0.5) * h; var += pdf[i] * (t - mu) * (t - mu); }
    for (i = 0; i < G; i++) cdf_s[i] = 0.0;
    for (k = 0; k < ns; k++) {
        int b = (int)floor(((double)smp[(size_t)k * stride + which] + 1.0) / h);
        if (b < 0) b = 0;
        if (b >= G) b = G - 1;
        cdf_s[b] += 1.0 / ns;
    }
    for (i = 0; i < G; i++) { double cs; c += pdf[i]; cs = (i ? cdf_s[i - 1] : 0.0) + cdf_s[i]; cdf_s[i] = cs; w += fabs(cs - c) * h; }
    return w / sqrt(var);
}
static void test_toy_edge(pt *t) {
    int n = pt_quick ? 2000 : 10000, i, ns = pt_quick ? 5000 : 20000, o, out = 0;
    float *th = (float *)malloc(sizeof(float) * n * 2), *x = (float *)malloc(sizeof(float) * n * 2);
    float *smp = (float *)malloc(sizeof(float) * ns * 2);
    float xo[2][2] = { { 0.85f, 0.0f }, { 0.0f, 1.02f } };
    double lo[2] = { -1.0, -1.0 }, hi[2] = { 1.0, 1.0 };
    /* thresholds: the torch MAF's distances (see the comment above) */
    const double thr_dist[2] = { 0.60, 0.70 }, thr_mode = 0.05;
    ppd_dataset ds;
    ppd_sbi_desc sd;
    ppd_sbi_model m;
    ppd_sbi_report rep;
    ppd_rng r;
    ppd_err err;
    const char *dump = getenv("PPD_TOY_OUT");
    ppd_rng_seed(&r, 2026, 17);
    for (i = 0; i < n; i++) {
        th[2 * i] = (float)(-1.0 + 2.0 * ppd_rng_uniform(&r)); th[2 * i + 1] = (float)(-1.0 + 2.0 * ppd_rng_uniform(&r));
        x[2 * i] = (float)((double)th[2 * i] * (double)th[2 * i] + 0.03 * ppd_rng_normal(&r));
        x[2 * i + 1] = (float)((double)th[2 * i + 1] + 0.05 * ppd_rng_normal(&r));
    }
    if (dump) {
        char path[512];
        size_t shp[2];
        shp[0] = (size_t)n; shp[1] = 2;
        snprintf(path, sizeof path, "%s/theta.npy", dump); PT_OK(t, ppd_npy_save(path, th, 2, shp, NULL));
        snprintf(path, sizeof path, "%s/x.npy", dump); PT_OK(t, ppd_npy_save(path, x, 2, shp, NULL));
    }
    ds.n = n; ds.d = 2; ds.l = 2; ds.theta = th; ds.x = x;
    memset(&sd, 0, sizeof sd);
    sd.no_encoder = 1; sd.seed = 5; sd.lo = lo; sd.hi = hi; sd.test_frac = -1.0f;
    if (pt_quick) sd.flow_train.max_epochs = 8;   /* C++/ASan runs: the code paths, not the accuracy */
    if (getenv("PPD_TOY_RAW")) { sd.prior_transform = -1; sd.truncate = 1; }   /* the earlier layout, for comparison */
    if (!PT_OK(t, ppd_sbi_train(&m, &ds, &sd, &rep, &err))) { PT_MSG(t, "%s", err.msg); free(th); free(x); free(smp); return; }
    PT_MSG(t, "flow %d epochs (best %d)", rep.flow_epochs, rep.flow_best_epoch);
    for (o = 0; o < 2; o++) {
        double w0, w1, mode = 0.0;
        ppd_rng_seed(&r, 99, (uint64_t)o);
        if (!PT_OK(t, ppd_sbi_posterior_sample(&m, xo[o], ns, &r, smp, NULL, NULL, 1, &err))) break;
        for (i = 0; i < ns; i++) {
            out += smp[2 * i] < -1.0f || smp[2 * i] > 1.0f || smp[2 * i + 1] < -1.0f || smp[2 * i + 1] > 1.0f;
            mode += smp[2 * i] > 0.0f;
        }
        mode /= ns;
        w0 = te__w1(smp, ns, 2, 0, o); w1 = te__w1(smp, ns, 2, 1, o);
        PT_MSG(t, "obs %c: W1/sd theta0 %.3f theta1 %.3f; mode weight theta0 > 0: %.3f", 'A' + o, w0, w1, mode);
        if (!pt_quick) {
            PT_CHECK(t, (w0 > w1 ? w0 : w1) < thr_dist[o]);
            if (o == 0) PT_CHECK(t, fabs(mode - 0.5) < thr_mode);
        }
    }
    PT_CHECK(t, out == 0);
    ppd_sbi_destroy(&m);
    free(th); free(x); free(smp);
}

/* Ensembles (n_flows = K): an equal-weight mixture of K flows. Data: the
   2-parameter, 8-bin no-encoder set of api_roundtrip. */
static void ens__data(float *th, float *x, int n) {
    ppd_rng r;
    int i, k;
    ppd_rng_seed(&r, 3, 3);
    for (i = 0; i < n; i++) {
        th[2 * i] = (float)ppd_rng_normal(&r); th[2 * i + 1] = (float)ppd_rng_normal(&r);
        for (k = 0; k < 8; k++) x[8 * i + k] = th[2 * i + (k & 1)] * (1.0f + 0.1f * k) + 0.3f * (float)ppd_rng_normal(&r);
    }
}
/* the toy dataset of n rows in th/x, and a flow-on-x desc with seed 5 */
static void ens__setup(float *th, float *x, int n, ppd_dataset *ds, ppd_sbi_desc *sd) {
    ens__data(th, x, n);
    ds->n = n; ds->d = 2; ds->l = 8; ds->theta = th; ds->x = x;
    memset(sd, 0, sizeof *sd);
    sd->no_encoder = 1; sd->seed = 5;
}
static ppd_status ens__train(ppd_sbi_model *m, int K, int threads, int epochs, const char *ckpt, int resume, int stop,
                             ppd_err *err) {
    enum { N = 600 };
    static float th[N * 2], x[N * 8];
    ppd_dataset ds;
    ppd_sbi_desc sd;
    ens__setup(th, x, N, &ds, &sd);
    sd.flow_train.max_epochs = epochs; sd.n_flows = K; sd.n_threads = threads;
    sd.checkpoint = ckpt; sd.resume = resume; sd.stop_after_epochs = stop;
    return ppd_sbi_train(m, &ds, &sd, NULL, err);
}
static int ens__same_bytes(const ppd_sbi_model *a, const ppd_sbi_model *b) {
    ppd_buf ba, bb;
    int same;
    memset(&ba, 0, sizeof ba); memset(&bb, 0, sizeof bb);
    same = ppd_sbi_serialize(a, &ba) == PPD_OK && ppd_sbi_serialize(b, &bb) == PPD_OK && ba.len == bb.len &&
           memcmp(ba.data, bb.data, ba.len) == 0;
    ppd_buf_free(&ba); ppd_buf_free(&bb);
    return same;
}

/* log q of the mixture = logsumexp_k log q_k - log K, from the members'
   own log q (computed here in double); identical members give the single
   flow's value; members shifted 1000 apart in theta_0 (disjoint supports):
   each sample's member is identified by its location, the counts are
   uniform (chi-square, 2 dof, p > 0.001) and log q = log q_k - log 3;
   MAP returns log q of the mixture at its theta. */
static void test_ens_mixture(pt *t) {
    enum { K = 3, NS = 6000 };
    ppd_sbi_model m;
    ppd_err err;
    float xo[8], th[5 * 2], lp[5], lpk[K][5], ctx[8], *smp = (float *)malloc(sizeof(float) * NS * 2), *lps = (float *)malloc(sizeof(float) * NS);
    double maxerr = 0.0, chi2 = 0.0;
    int i, k, cnt[K] = { 0, 0, 0 }, bad = 0;
    ppd_rng r;
    ens__data(th, xo, 1);
    if (!PT_OK(t, ens__train(&m, K, 1, 3, NULL, 0, 0, &err))) { PT_MSG(t, "%s", err.msg); free(smp); free(lps); return; }
    PT_CHECK(t, m.n_flows == K && m.ens != NULL);
    PT_CHECK(t, memcmp(m.flow.params, m.ens[0].params, sizeof(float) * m.flow.n_params) != 0);   /* independent members */
    ppd_rng_seed(&r, 8, 0);
    for (i = 0; i < 10; i++) th[i] = (float)(1.5 * ppd_rng_normal(&r));
    PT_OK(t, ppd_sbi_context(&m, 1, xo, ctx, 1, NULL));
    PT_OK(t, ppd_sbi_log_prob(&m, xo, 5, th, lp, 1, NULL));
    for (k = 0; k < K; k++) PT_OK(t, ppd_flow_log_prob1(k ? &m.ens[k - 1] : &m.flow, 5, th, ctx, lpk[k], 1, NULL));
    for (i = 0; i < 5; i++) {
        double mx = -INFINITY, s = 0.0, want;
        for (k = 0; k < K; k++) if ((double)lpk[k][i] > mx) mx = (double)lpk[k][i];
        for (k = 0; k < K; k++) s += exp((double)lpk[k][i] - mx);
        want = mx + log(s) - log((double)K);
        if (fabs((double)lp[i] - want) > maxerr) maxerr = fabs((double)lp[i] - want);
    }
    PT_MSG(t, "mixture log q vs logsumexp - log K: max |diff| %.2g", maxerr);
    PT_CHECK(t, maxerr < 1e-5);
    /* identical members: the mixture is the single flow */
    {
        ppd_flow keep[K - 1];
        ppd_buf fb;
        ppd_rd frd;
        memset(&fb, 0, sizeof fb);
        PT_OK(t, ppd_flow_serialize(&m.flow, &fb));
        for (k = 1; k < K; k++) {
            keep[k - 1] = m.ens[k - 1];
            memset(&frd, 0, sizeof frd); frd.p = fb.data; frd.len = fb.len;
            PT_OK(t, ppd_flow_deserialize(&m.ens[k - 1], &frd, NULL, NULL));
        }
        PT_OK(t, ppd_sbi_log_prob(&m, xo, 5, th, lp, 1, NULL));
        for (i = 0; i < 5; i++) PT_NEAR(t, lp[i], lpk[0][i], 0.0, 1e-5);
        for (k = 1; k < K; k++) { ppd_flow_destroy(&m.ens[k - 1]); m.ens[k - 1] = keep[k - 1]; }
        ppd_buf_free(&fb);
    }
    /* disjoint members: member k's samples at theta_0 + 1000 k */
    for (k = 1; k < K; k++) m.ens[k - 1].theta_mean[0] += 1000.0f * (float)k;
    ppd_rng_seed(&r, 9, 0);
    if (PT_OK(t, ppd_sbi_posterior_sample(&m, xo, NS, &r, smp, lps, NULL, 1, &err))) {
        float one[2], l1;
        for (i = 0; i < NS; i++) {
            int c = (int)floor((double)smp[2 * i] / 1000.0 + 0.5);
            if (c < 0 || c >= K) { bad++; continue; }
            cnt[c]++;
            if (i < 50) {   /* log q = log q_c - log K (the other members' density is ~ exp(-1e5)) */
                one[0] = smp[2 * i]; one[1] = smp[2 * i + 1];
                PT_OK(t, ppd_flow_log_prob1(c ? &m.ens[c - 1] : &m.flow, 1, one, ctx, &l1, 1, NULL));
                if (fabs((double)lps[i] - ((double)l1 - log((double)K))) > 1e-4 * (1.0 + fabs((double)l1))) bad++;
            }
        }
        for (k = 0; k < K; k++) chi2 += (cnt[k] - NS / (double)K) * (cnt[k] - NS / (double)K) / (NS / (double)K);
        PT_MSG(t, "member counts %d %d %d of %d, chi2 %.2f (2 dof)", cnt[0], cnt[1], cnt[2], NS, chi2);
        PT_CHECK(t, bad == 0 && chi2 < 13.8);
        /* the order is random, not grouped by member */
        PT_CHECK(t, (int)floor((double)smp[0] / 1000.0 + 0.5) != (int)floor((double)smp[2 * (NS - 1)] / 1000.0 + 0.5) ||
                    (int)floor((double)smp[2] / 1000.0 + 0.5) != (int)floor((double)smp[2 * (NS - 2)] / 1000.0 + 0.5));
    }
    {   /* MAP of the mixture: its reported log q is the mixture's at its theta */
        float map[2], lmap, lchk;
        ppd_rng_seed(&r, 10, 0);
        if (PT_OK(t, ppd_sbi_map(&m, xo, 500, 30, &r, map, &lmap, 1, &err))) {
            PT_OK(t, ppd_sbi_log_prob(&m, xo, 1, map, &lchk, 1, NULL));
            PT_NEAR(t, lmap, lchk, 0.0, 1e-5);
        }
    }
    ppd_sbi_destroy(&m);
    free(smp); free(lps);
}

/* The model file holds all K members: save -> load -> save is byte-identical,
   log q and samples are bitwise equal; K = 1 files stay format version 1;
   a newer version, a K field of 0 / 65 / 2 (for 3 stored) and truncated
   images are refused. */
static void test_ens_file(pt *t) {
    ppd_sbi_model m, m2, m1;
    ppd_err err;
    ppd_buf b, bf;
    ppd_rd rd;
    char dir[64] = "/tmp/ppd_ens_XXXXXX", p1[128], p2[128];
    float xo[8], th[2], lp1[4], lp2[4], s1[200], s2[200];
    ppd_rng r;
    uint32_t ver = 0;
    size_t off;
    int i;
    FILE *fa, *fb;
    if (!mkdtemp(dir)) { PT_CHECK(t, 0 && "mkdtemp"); return; }
    ens__data(th, xo, 1);
    if (!PT_OK(t, ens__train(&m, 3, 1, 2, NULL, 0, 0, &err))) { PT_MSG(t, "%s", err.msg); return; }
    snprintf(p1, sizeof p1, "%s/a.ppd", dir); snprintf(p2, sizeof p2, "%s/b.ppd", dir);
    PT_OK(t, ppd_sbi_save(&m, p1, NULL));
    if (!PT_OK(t, ppd_sbi_load(&m2, p1, NULL, &err))) { PT_MSG(t, "%s", err.msg); ppd_sbi_destroy(&m); return; }
    PT_CHECK(t, m2.n_flows == 3);
    PT_OK(t, ppd_sbi_save(&m2, p2, NULL));
    fa = fopen(p1, "rb"); fb = fopen(p2, "rb");
    if (PT_CHECK(t, fa && fb)) {
        int ca = 0, cb = 0, same = 1;
        while (same && ca != EOF) { ca = fgetc(fa); cb = fgetc(fb); if (ca != cb) same = 0; }
        PT_CHECK(t, same);
    }
    if (fa) fclose(fa);
    if (fb) fclose(fb);
    for (i = 0; i < 4; i++) { lp1[i] = 0.5f * (float)i - 0.7f; }
    PT_OK(t, ppd_sbi_log_prob(&m, xo, 2, lp1, lp2, 1, NULL));
    memcpy(s1, lp2, sizeof(float) * 2);
    PT_OK(t, ppd_sbi_log_prob(&m2, xo, 2, lp1, lp2, 1, NULL));
    PT_CHECK(t, memcmp(s1, lp2, sizeof(float) * 2) == 0);
    ppd_rng_seed(&r, 4, 0); PT_OK(t, ppd_sbi_posterior_sample(&m, xo, 100, &r, s1, NULL, NULL, 2, NULL));
    ppd_rng_seed(&r, 4, 0); PT_OK(t, ppd_sbi_posterior_sample(&m2, xo, 100, &r, s2, NULL, NULL, 1, NULL));
    PT_CHECK(t, memcmp(s1, s2, sizeof s1) == 0);   /* also: 2 threads = 1 thread */
    memset(&bf, 0, sizeof bf);
    PT_OK(t, ppd_io_load_blob(p1, "MODL", 3, &ver, &bf, NULL));
    PT_CHECK(t, ver == 3);
    /* K = 1: written as version 1, the format older builds read */
    if (PT_OK(t, ens__train(&m1, 1, 1, 1, NULL, 0, 0, &err))) {
        PT_CHECK(t, m1.n_flows == 1 && m1.ens == NULL);
        PT_OK(t, ppd_sbi_save(&m1, p2, NULL));
        PT_OK(t, ppd_io_load_blob(p2, "MODL", 3, &ver, &bf, NULL));
        PT_CHECK(t, ver == 1);
        ppd_sbi_destroy(&m1);
    }
    ppd_buf_free(&bf);
    /* corrupt images */
    memset(&b, 0, sizeof b);
    PT_OK(t, ppd_sbi_serialize(&m, &b));
    memset(&bf, 0, sizeof bf);
    PT_OK(t, ppd_flow_serialize(&m.ens[0], &bf));
    off = b.len - 4 - 2 * bf.len - 4;   /* the K field: before the two further members and the end marker */
    {
        int32_t kv, kbad[3] = { 0, 65, 2 };
        memcpy(&kv, b.data + off, 4);
        PT_CHECK(t, kv == 3);
        for (i = 0; i < 3; i++) {
            memcpy(b.data + off, &kbad[i], 4);
            memset(&rd, 0, sizeof rd); rd.p = b.data; rd.len = b.len;
            PT_CHECK(t, ppd_sbi_deserialize(&m1, &rd, NULL, &err) != PPD_OK);
            if (i < 2) PT_CHECK(t, strstr(err.msg, "ensemble of") != NULL);
        }
        memcpy(b.data + off, &kv, 4);
    }
    {
        uint32_t v4 = 4u, v3;
        memcpy(&v3, b.data + 4, 4);
        memcpy(b.data + 4, &v4, 4);
        memset(&rd, 0, sizeof rd); rd.p = b.data; rd.len = b.len;
        PT_EQ_STATUS(t, ppd_sbi_deserialize(&m1, &rd, NULL, &err), PPD_ERR_VERSION);
        PT_CHECK(t, strstr(err.msg, "version 4") != NULL);
        memcpy(b.data + 4, &v3, 4);
    }
    for (i = 1; i < 40; i += 3) {
        memset(&rd, 0, sizeof rd); rd.p = b.data; rd.len = b.len * (size_t)i / 41;
        PT_CHECK(t, ppd_sbi_deserialize(&m1, &rd, NULL, NULL) != PPD_OK);
    }
    memset(&rd, 0, sizeof rd); rd.p = b.data; rd.len = b.len;   /* restored: reads again */
    if (PT_OK(t, ppd_sbi_deserialize(&m1, &rd, NULL, NULL))) ppd_sbi_destroy(&m1);
    ppd_buf_free(&b); ppd_buf_free(&bf);
    ppd_sbi_destroy(&m); ppd_sbi_destroy(&m2);
    remove(p1); remove(p2); rmdir(dir);
}

/* Training an ensemble is independent of the thread count (the members
   train one per thread, each single-threaded); an interrupted run resumes
   bit-for-bit from its checkpoint; a checkpoint of another K is refused;
   bad K (< 0, > PPD_SBI_MAX_FLOWS, > 1 with an embedding net) is refused,
   also by the CLI. */
static void test_ens_train(pt *t) {
    ppd_sbi_model a, b, c;
    ppd_err err;
    char dir[64] = "/tmp/ppd_ensck_XXXXXX", ck[128], cmd[512];
    if (!mkdtemp(dir)) { PT_CHECK(t, 0 && "mkdtemp"); return; }
    snprintf(ck, sizeof ck, "%s/ck", dir);
    if (!PT_OK(t, ens__train(&a, 3, 1, 4, NULL, 0, 0, &err))) { PT_MSG(t, "%s", err.msg); return; }
    if (PT_OK(t, ens__train(&b, 3, 2, 4, NULL, 0, 0, &err))) {
        PT_CHECK(t, ens__same_bytes(&a, &b));
        ppd_sbi_destroy(&b);
    }
    PT_EQ_STATUS(t, ens__train(&b, 3, 2, 4, ck, 0, 2, &err), PPD_ERR_MAX_STEPS);
    PT_EQ_STATUS(t, ens__train(&c, 2, 1, 4, ck, 1, 0, &err), PPD_ERR_INVALID_ARG);   /* K = 2 from a K = 3 checkpoint */
    PT_CHECK(t, strstr(err.msg, "3 flows") != NULL);
    if (PT_OK(t, ens__train(&b, 3, 1, 4, ck, 1, 0, &err))) {
        if (!PT_CHECK(t, ens__same_bytes(&a, &b))) PT_MSG(t, "resumed ensemble differs from the uninterrupted run");
        ppd_sbi_destroy(&b);
    } else PT_MSG(t, "%s", err.msg);
    ppd_sbi_destroy(&a);
    PT_EQ_STATUS(t, ens__train(&b, PPD_SBI_MAX_FLOWS + 1, 1, 1, NULL, 0, 0, &err), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, strstr(err.msg, "n_flows") != NULL);
    PT_EQ_STATUS(t, ens__train(&b, -1, 1, 1, NULL, 0, 0, &err), PPD_ERR_INVALID_ARG);
    {
        enum { N = 200 };
        static float th[N * 2], x[N * 8];
        ppd_dataset ds;
        ppd_sbi_desc sd;
        ens__setup(th, x, N, &ds, &sd);
        sd.flow_train.max_epochs = 1; sd.n_flows = 2;
        sd.embed.kind = PPD_EMB_MLP;
        PT_EQ_STATUS(t, ppd_sbi_train(&b, &ds, &sd, NULL, &err), PPD_ERR_INVALID_ARG);
        if (!PT_CHECK(t, strstr(err.msg, "embedding") != NULL)) PT_MSG(t, "%s", err.msg);
        {   /* a bad ensemble size or flow kind is refused before the encoder trains */
            ppd_sbi_report rp;
            memset(&sd, 0, sizeof sd);
            sd.seed = 5; sd.n_flows = PPD_SBI_MAX_FLOWS + 1; sd.enc_train.epochs = 2;
            memset(&rp, 0, sizeof rp); rp.enc_epochs = -7;
            PT_EQ_STATUS(t, ppd_sbi_train(&b, &ds, &sd, &rp, &err), PPD_ERR_INVALID_ARG);
            PT_CHECK(t, strstr(err.msg, "n_flows") != NULL && rp.enc_epochs == -7);
            sd.n_flows = 1; sd.flow_kind = 3;
            PT_EQ_STATUS(t, ppd_sbi_train(&b, &ds, &sd, &rp, &err), PPD_ERR_INVALID_ARG);
            PT_CHECK(t, strstr(err.msg, "flow_kind") != NULL && rp.enc_epochs == -7);
        }
    }
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/m.ppd --ensemble 65 >/dev/null 2>&1", dir, dir);
    PT_CHECK(t, run(cmd) == 1);
    snprintf(cmd, sizeof cmd, "./build/ppdsbi train --data %s --out %s/m.ppd --ensemble -2 >/dev/null 2>&1", dir, dir);
    PT_CHECK(t, run(cmd) == 1);
    remove(ck); rmdir(dir);
}

const pt_case pt_suite_sbi[] = {
    { "linear_gaussian_cli", test_linear_gaussian_cli },
    { "api_map", test_api_map },
    { "cli_bad", test_cli_bad },
    { "api_roundtrip", test_api_roundtrip },
    { "encoder_pipeline", test_encoder_pipeline },
    { "ctx_noise_truncate", test_ctx_noise_truncate },
    { "resume_cli", test_resume_cli },
    { "cli_prior", test_cli_prior },
    { "toy_edge", test_toy_edge },
    { "ens_mixture", test_ens_mixture },
    { "ens_file", test_ens_file },
    { "ens_train", test_ens_train },
    { 0, 0 }
};

/* The >>sbi front door: ppd_sbi_train equals its four public steps run by
   hand (byte-identical model images, with and without an encoder); the log q
   returned by the sampler equals ppd_sbi_log_prob; thread counts passed per
   call do not change results; ppd_sbi_sbc equals the documented per-case
   rule (stream, forward log q, the truth's log q -inf outside the box) fed
   to the >>sbc accumulator by hand; the flow trainer's on_epoch hook. */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#include <stdio.h>
#include <stdlib.h>
#include <sys/wait.h>
#include "pt.h"
#include "../ppdsbi.h"

/* theta ~ N(0, I2); x (n, L): smooth bumps scaled by theta plus noise, an
   offset keeping the encoder's norm away from zero. */
static void fd_data(int n, int L, uint64_t seed, float *th, float *x) {
    ppd_rng r;
    int i, k;
    ppd_rng_seed(&r, seed, 0);
    for (i = 0; i < n; i++) {
        th[2 * i] = (float)ppd_rng_normal(&r); th[2 * i + 1] = (float)ppd_rng_normal(&r);
        for (k = 0; k < L; k++) {
            double u = (double)k / L, b0 = exp(-40.0 * (u - 0.3) * (u - 0.3)), b1 = exp(-40.0 * (u - 0.7) * (u - 0.7));
            x[(size_t)i * L + k] = (float)(2.0 + b0 * (double)th[2 * i] + b1 * (double)th[2 * i + 1] + 0.2 * ppd_rng_normal(&r));
        }
    }
}

static int fd_same_image(const ppd_sbi_model *a, const ppd_sbi_model *b) {
    ppd_buf ba, bb;
    int same;
    memset(&ba, 0, sizeof ba); memset(&bb, 0, sizeof bb);
    ppd_sbi_serialize(a, &ba); ppd_sbi_serialize(b, &bb);
    same = !ba.failed && !bb.failed && ba.len == bb.len && memcmp(ba.data, bb.data, ba.len) == 0;
    ppd_buf_free(&ba); ppd_buf_free(&bb);
    return same;
}

static void fd_desc(ppd_sbi_desc *sd, int no_encoder) {
    memset(sd, 0, sizeof *sd);
    sd->seed = 9; sd->no_encoder = no_encoder; sd->n_threads = 2;
    sd->enc.filters[0] = 4; sd->enc.filters[1] = 8; sd->enc.filters[2] = 8;
    sd->enc_train.epochs = 2;
    sd->flow_train.max_epochs = 3;
    sd->n_flows = 1;   /* one flow: the rules are applied by hand to m.flow */
}

static void test_steps_equal_train(pt *t) {
    enum { N = 240, L = 100 };
    float *th = (float *)malloc(sizeof(float) * N * 2), *x = (float *)malloc(sizeof(float) * N * L), *ctx = NULL;
    int ne;
    fd_data(N, L, 1, th, x);
    for (ne = 0; ne < 2; ne++) {
        ppd_dataset ds;
        ppd_sbi_desc sd;
        ppd_sbi_model a, b;
        ppd_sbi_rows tr;
        ppd_sbi_report ra, rb;
        ppd_err e;
        ds.n = N; ds.d = 2; ds.l = L; ds.theta = th; ds.x = x;
        fd_desc(&sd, ne);
        memset(&rb, 0, sizeof rb);
        if (!PT_OK(t, ppd_sbi_train(&a, &ds, &sd, &ra, &e))) { PT_MSG(t, "%s", e.msg); continue; }
        if (!PT_OK(t, ppd_sbi_split(&b, &ds, &sd, &tr, &rb, &e))) { PT_MSG(t, "%s", e.msg); ppd_sbi_destroy(&a); continue; }
        PT_CHECK(t, tr.n == ra.n_used && b.n_test == ra.n_test && rb.n_test == ra.n_test);
        ctx = (float *)malloc(sizeof(float) * (size_t)tr.n * b.c);
        if (!ne) {
            PT_OK(t, ppd_sbi_train_encoder(&b, &tr, &sd, &rb, &e));
            PT_OK(t, ppd_sbi_context(&b, tr.n, tr.x, ctx, 1, &e));   /* other thread count than training: same contexts */
            PT_CHECK(t, rb.enc_epochs == 2 && rb.enc_val_loss == ra.enc_val_loss);
        } else memcpy(ctx, tr.x, sizeof(float) * (size_t)tr.n * L);
        PT_OK(t, ppd_sbi_train_flow(&b, &tr, ctx, &sd, &rb, &e));
        PT_CHECK(t, rb.flow_epochs == ra.flow_epochs && rb.flow_best_val == ra.flow_best_val);
        if (!PT_CHECK(t, fd_same_image(&a, &b))) PT_MSG(t, "no_encoder = %d: steps by hand differ from ppd_sbi_train", ne);
        /* a second flow on the same model is refused */
        PT_EQ_STATUS(t, ppd_sbi_train_flow(&b, &tr, ctx, &sd, NULL, NULL), PPD_ERR_INVALID_ARG);
        free(ctx); ctx = NULL;
        ppd_sbi_rows_free(&tr);
        ppd_sbi_destroy(&a); ppd_sbi_destroy(&b);
    }
    free(th); free(x);
}

static ppd_status fd_model_lohi(ppd_sbi_model *m, int truncate, const double *lo, const double *hi, ppd_err *e) {
    enum { N = 300, L = 100 };
    float *th = (float *)malloc(sizeof(float) * N * 2), *x = (float *)malloc(sizeof(float) * N * L);
    ppd_dataset ds;
    ppd_sbi_desc sd;
    ppd_status s;
    fd_data(N, L, 2, th, x);
    ds.n = N; ds.d = 2; ds.l = L; ds.theta = th; ds.x = x;
    fd_desc(&sd, 0);
    sd.lo = lo; sd.hi = hi; sd.truncate = truncate;
    s = ppd_sbi_train(m, &ds, &sd, NULL, e);
    free(th); free(x);
    return s;
}
static ppd_status fd_model(ppd_sbi_model *m, int truncate, ppd_err *e) {
    double lo[2] = { -5.0, -5.0 }, hi[2] = { 5.0, 5.0 };   /* holds every N(0,1) training theta */
    return fd_model_lohi(m, truncate, lo, hi, e);
}

static void test_sample_logq_threads(pt *t) {
    enum { L = 100, NS = 300 };
    ppd_sbi_model m;
    ppd_err e;
    ppd_rng r1, r2;
    float th[2], x[L], s1[NS * 2], s2[NS * 2], lp1[NS], lp2[NS], lpf[NS];
    if (!PT_OK(t, fd_model(&m, 0, &e))) { PT_MSG(t, "%s", e.msg); return; }
    fd_data(1, L, 77, th, x);
    ppd_rng_seed(&r1, 4, 0); ppd_rng_seed(&r2, 4, 0);
    PT_OK(t, ppd_sbi_posterior_sample(&m, x, NS, &r1, s1, lp1, NULL, 1, &e));
    PT_OK(t, ppd_sbi_posterior_sample(&m, x, NS, &r2, s2, lp2, NULL, 2, &e));
    PT_CHECK(t, memcmp(s1, s2, sizeof s1) == 0 && memcmp(lp1, lp2, sizeof lp1) == 0);
    PT_OK(t, ppd_sbi_log_prob(&m, x, NS, s1, lpf, 2, &e));
    if (!PT_CHECK(t, memcmp(lp1, lpf, sizeof lpf) == 0)) PT_MSG(t, "sampler log q %g vs log_prob %g", (double)lp1[0], (double)lpf[0]);
    PT_CHECK(t, isfinite(lp1[0]) && lp1[0] < 10.0f);
    ppd_sbi_destroy(&m);
}

/* ppd_sbi_sbc against its documented rule, applied by hand. */
static void test_sbc_rule(pt *t) {
    enum { L = 100, M = 12, NS = 64 };
    ppd_sbi_model m;
    ppd_err e;
    float th[M * 2], x[M * L], ctx[2 * M];
    ppd_sbc s1, s2, ref;
    ppd_sbc_desc rd;
    ppd_sbi_sbc_desc sd;
    ppd_sbi_sbc_report rp;
    int i, k;
    if (!PT_OK(t, fd_model(&m, 0, &e))) { PT_MSG(t, "%s", e.msg); return; }
    fd_data(M, L, 31, th, x);
    th[0] = 6.0f;   /* case 0's truth lies outside the box [-5, 5]: its log q counts as -inf */
    memset(&sd, 0, sizeof sd);
    sd.n_samples = NS; sd.seed = 12; sd.n_bins = 5; sd.n_threads = 1;
    if (!PT_OK(t, ppd_sbi_sbc(&m, M, th, x, &sd, &s1, &rp, &e))) { PT_MSG(t, "%s", e.msg); ppd_sbi_destroy(&m); return; }
    sd.n_threads = 2;
    PT_OK(t, ppd_sbi_sbc(&m, M, th, x, &sd, &s2, NULL, &e));
    PT_CHECK(t, rp.n_cases + rp.n_skipped == M && rp.mean_acceptance > 0.0 && rp.mean_acceptance <= 1.0);
    memset(&rd, 0, sizeof rd);
    rd.n_bins = 5; rd.seed = 12; rd.box_lo = m.lo; rd.box_hi = m.hi;
    PT_OK(t, ppd_sbc_create(&ref, &rd, 2, NS, &e));
    PT_OK(t, ppd_sbi_context(&m, M, x, ctx, 1, &e));
    for (i = 0; i < M; i++) {
        ppd_rng r;
        ppd_flow_support sup;
        float smp[NS * 2], lp[NS + 1];
        double ds[NS * 2], dl[NS + 1], dt[2];
        ppd_rng_seed(&r, 12, 0x53424300u + (uint64_t)i);
        memset(&sup, 0, sizeof sup); sup.lo = m.lo; sup.hi = m.hi;
        if (ppd_flow_sample(&m.flow, ctx + 2 * i, NS, &r, &sup, smp, NULL, NULL, 1, &e) != PPD_OK) continue;
        ppd_flow_log_prob1(&m.flow, NS, smp, ctx + 2 * i, lp, 1, &e);
        ppd_flow_log_prob1(&m.flow, 1, th + 2 * i, ctx + 2 * i, lp + NS, 1, &e);
        for (k = 0; k < 2; k++) if (!((double)th[2 * i + k] >= m.lo[k] && (double)th[2 * i + k] <= m.hi[k])) lp[NS] = -INFINITY;
        for (k = 0; k < NS * 2; k++) ds[k] = smp[k];
        for (k = 0; k <= NS; k++) dl[k] = lp[k];
        dt[0] = th[2 * i]; dt[1] = th[2 * i + 1];
        ppd_sbc_add(&ref, dt, ds, dl + NS, dl, &e);
    }
    PT_OK(t, ppd_sbc_finish(&ref, &e));
    PT_CHECK(t, ref.M == s1.M && s1.M == s2.M);
    PT_CHECK(t, memcmp(ref.ranks, s1.ranks, sizeof(int) * (size_t)s1.M * 2) == 0);
    PT_CHECK(t, memcmp(s1.ranks, s2.ranks, sizeof(int) * (size_t)s1.M * 2) == 0);
    PT_CHECK(t, memcmp(ref.hpd_f, s1.hpd_f, sizeof(double) * (size_t)s1.M) == 0);
    if (!PT_CHECK(t, s1.hpd_f[0] == 0.0)) PT_MSG(t, "hpd_f[0] = %g, ref %g, M %d", s1.hpd_f[0], ref.hpd_f[0], s1.M);
    PT_CHECK(t, ref.chi2_p[0] == s1.chi2_p[0] && ref.tarp_atc == s1.tarp_atc && s1.tarp_atc == s2.tarp_atc);
    ppd_sbc_destroy(&ref); ppd_sbc_destroy(&s1); ppd_sbc_destroy(&s2);
    /* bad input: non-finite truth, too few cases */
    th[3] = NAN;
    PT_EQ_STATUS(t, ppd_sbi_sbc(&m, M, th, x, &sd, &s1, NULL, NULL), PPD_ERR_NOT_FINITE);
    PT_EQ_STATUS(t, ppd_sbi_sbc(&m, 1, th, x, &sd, &s1, NULL, NULL), PPD_ERR_INVALID_ARG);
    ppd_sbi_destroy(&m);
}

/* An unbounded prior (no lo/hi): ppd_sbi_sbc runs, with TARP on the
   per-case standardisation, equal to >>sbc given no box. */
static void test_sbc_unbounded(pt *t) {
    enum { L = 100, M = 10, NS = 64 };
    ppd_sbi_model m;
    ppd_err e;
    float th[M * 2], x[M * L], ctx[2 * M];
    ppd_sbc s1, ref;
    ppd_sbc_desc rd;
    ppd_sbi_sbc_desc sd;
    int i, k;
    if (!PT_OK(t, fd_model_lohi(&m, 0, NULL, NULL, &e))) { PT_MSG(t, "%s", e.msg); return; }
    PT_CHECK(t, isinf(m.lo[0]) && isinf(m.hi[1]));
    fd_data(M, L, 41, th, x);
    memset(&sd, 0, sizeof sd);
    sd.n_samples = NS; sd.seed = 5; sd.n_threads = 1;
    if (!PT_OK(t, ppd_sbi_sbc(&m, M, th, x, &sd, &s1, NULL, &e))) { PT_MSG(t, "%s", e.msg); ppd_sbi_destroy(&m); return; }
    memset(&rd, 0, sizeof rd);
    rd.seed = 5;
    PT_OK(t, ppd_sbc_init(&ref, &rd, 2, NS, &e));
    PT_OK(t, ppd_sbi_context(&m, M, x, ctx, 1, &e));
    for (i = 0; i < M; i++) {
        ppd_rng r;
        float smp[NS * 2], lp[NS + 1];
        double ds[NS * 2], dl[NS + 1], dt[2];
        ppd_rng_seed(&r, 5, 0x53424300u + (uint64_t)i);
        if (ppd_flow_sample(&m.flow, ctx + 2 * i, NS, &r, NULL, smp, NULL, NULL, 1, &e) != PPD_OK) continue;
        ppd_flow_log_prob1(&m.flow, NS, smp, ctx + 2 * i, lp, 1, &e);
        ppd_flow_log_prob1(&m.flow, 1, th + 2 * i, ctx + 2 * i, lp + NS, 1, &e);
        for (k = 0; k < NS * 2; k++) ds[k] = (double)smp[k];
        for (k = 0; k <= NS; k++) dl[k] = (double)lp[k];
        dt[0] = (double)th[2 * i]; dt[1] = (double)th[2 * i + 1];
        ppd_sbc_add(&ref, dt, ds, dl + NS, dl, &e);
    }
    PT_OK(t, ppd_sbc_finish(&ref, &e));
    PT_CHECK(t, ref.M == M && s1.M == M);
    PT_CHECK(t, memcmp(ref.ranks, s1.ranks, sizeof(int) * (size_t)M * 2) == 0);
    if (!PT_CHECK(t, ref.tarp_atc == s1.tarp_atc && isfinite(s1.tarp_atc))) PT_MSG(t, "tarp %g vs %g", s1.tarp_atc, ref.tarp_atc);
    ppd_sbc_free(&ref); ppd_sbc_free(&s1);
    ppd_sbi_destroy(&m);
}

static int fd_stop_at_2(void *user, const ppd_flow_trainer *tr) {
    ++*(int *)user;
    return tr->epoch >= 2;
}

/* on_epoch: called once per epoch; stopping leaves a trainer that resumes
   to exactly the weights of an uninterrupted ppd_flow_fit. */
static void test_flow_on_epoch(pt *t) {
    enum { N = 200 };
    float th[N * 2], cx[N];
    ppd_flow_desc fd;
    ppd_flow_train_desc td;
    ppd_flow f1, f2;
    ppd_flow_trainer tr, tr2;
    ppd_buf b;
    ppd_rd rd;
    ppd_rng r;
    int i, calls = 0;
    ppd_rng_seed(&r, 5, 0);
    for (i = 0; i < N; i++) { cx[i] = (float)ppd_rng_normal(&r); th[2 * i] = cx[i] + 0.5f * (float)ppd_rng_normal(&r); th[2 * i + 1] = (float)ppd_rng_normal(&r); }
    memset(&fd, 0, sizeof fd); fd.d = 2; fd.c = 1; fd.seed = 3; fd.n_hidden = 16;
    memset(&td, 0, sizeof td); td.max_epochs = 4; td.batch = 32; td.seed = 2;
    if (!PT_OK(t, ppd_flow_create(&f1, &fd, NULL)) || !PT_OK(t, ppd_flow_create(&f2, &fd, NULL))) return;
    PT_OK(t, ppd_flow_fit(&f1, &td, N, th, cx, NULL, NULL));
    td.on_epoch = fd_stop_at_2; td.user = &calls;
    PT_OK(t, ppd_flow_trainer_create(&tr, &f2, &td, N, th, cx, NULL));
    PT_OK(t, ppd_flow_trainer_run(&tr, NULL));
    PT_CHECK(t, calls == 2 && tr.stopped && tr.epoch == 2 && !tr.done);
    memset(&b, 0, sizeof b);
    PT_OK(t, ppd_flow_trainer_save(&tr, &b));
    ppd_flow_trainer_destroy(&tr);
    td.on_epoch = NULL;
    PT_OK(t, ppd_flow_trainer_create(&tr2, &f2, &td, N, th, cx, NULL));
    memset(&rd, 0, sizeof rd); rd.p = b.data; rd.len = b.len;
    PT_OK(t, ppd_flow_trainer_load(&tr2, &rd, NULL));
    PT_OK(t, ppd_flow_trainer_run(&tr2, NULL));
    ppd_flow_trainer_restore_best(&tr2);
    PT_CHECK(t, tr2.epoch == 4 && memcmp(f1.params, f2.params, sizeof(float) * f1.n_params) == 0);
    ppd_flow_trainer_destroy(&tr2);
    ppd_buf_free(&b);
    ppd_flow_destroy(&f1); ppd_flow_destroy(&f2);
}

/* Every command in `ppdsbi help`'s table answers --help and -h with its
   usage on stdout and exit 0; an unknown option still exits 1. */
static int fd_run(const char *cmd, char *out, size_t cap) {
    FILE *p = popen(cmd, "r");
    size_t n = 0;
    int st;
    if (!p) return -1;
    if (out) { n = fread(out, 1, cap - 1, p); out[n] = '\0'; }
    else { char tmp[4096]; while (fread(tmp, 1, sizeof tmp, p) > 0) {} }
    st = pclose(p);
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

static void test_cli_help(pt *t) {
    char list[8192], cmd[512], out[16384], want[128];
    const char *bin = getenv("PPDSBI_BIN") ? getenv("PPDSBI_BIN") : "./build/ppdsbi";
    char *line, *save = NULL;
    int n = 0;
    snprintf(cmd, sizeof cmd, "%s help 2>&1", bin);
    if (!PT_CHECK(t, fd_run(cmd, list, sizeof list) == 0)) return;
    for (line = strtok_r(list, "\n", &save); line; line = strtok_r(NULL, "\n", &save)) {
        char name[64];
        const char *flags[2] = { "--help", "-h" };
        int k;
        /* command rows look like "  name   description" */
        if (strncmp(line, "  ", 2) || sscanf(line, "%63s", name) != 1) continue;
        for (k = 0; k < 2; k++) {
            int rc;
            snprintf(cmd, sizeof cmd, "%s %s %s 2>/dev/null", bin, name, flags[k]);
            rc = fd_run(cmd, out, sizeof out);
            snprintf(want, sizeof want, "usage: ppdsbi %s", name);
            if (!PT_CHECK(t, rc == 0 && strstr(out, want) != NULL)) PT_MSG(t, "'%s %s' exit %d", name, flags[k], rc);
        }
        snprintf(cmd, sizeof cmd, "%s %s --no-such-option >/dev/null 2>&1", bin, name);
        PT_CHECK(t, fd_run(cmd, NULL, 0) == 1);
        n++;
    }
    PT_MSG(t, "%d commands answer --help", n);
    PT_CHECK(t, n >= 8);
}

/* ppd_buf_printf: any length, NUL-terminated after len, appends. */
static void test_buf_printf(pt *t) {
    ppd_buf b;
    char big[3000];
    size_t i;
    memset(&b, 0, sizeof b);
    for (i = 0; i + 1 < sizeof big; i++) big[i] = (char)('a' + (int)(i % 26));
    big[sizeof big - 1] = '\0';
    PT_OK(t, ppd_buf_printf(&b, "x=%d,", 42));
    PT_OK(t, ppd_buf_printf(&b, "%s|%.3f", big, 0.5));
    PT_CHECK(t, b.len == 5 + (sizeof big - 1) + 6 && b.data[b.len] == '\0');
    PT_CHECK(t, strncmp((const char *)b.data, "x=42,abc", 8) == 0 && strcmp((const char *)b.data + b.len - 6, "|0.500") == 0);
    PT_OK(t, ppd_buf_puts(&b, "!", 1));
    PT_CHECK(t, b.data[b.len - 1] == '!' && b.data[b.len] == '\0');
    ppd_buf_free(&b);
}

const pt_case pt_suite_frontdoor[] = {
    { "buf_printf", test_buf_printf },
    { "cli_help", test_cli_help },
    { "steps_equal_train", test_steps_equal_train },
    { "sample_logq_threads", test_sample_logq_threads },
    { "sbc_rule", test_sbc_rule },
    { "sbc_unbounded", test_sbc_unbounded },
    { "flow_on_epoch", test_flow_on_epoch },
    { 0, 0 }
};

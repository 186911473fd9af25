/* bench_flow: the paper's conditional MAF (9-dim theta, 9-dim context,
   3 MADE x (3 tanh layers of 80)) - training throughput (whole epochs of 140
   steps at batch 128: shuffle, forward, backward, clip 5, Adam 5e-4),
   log_prob at batch 1000, drawing 10,000 samples for one context; 1 and 2
   threads, their repeats interleaved. One JSON line per figure. Peer: PEER_MAF_JSON=path to a
   torch_maf.py result (else the reference figures of ../shared/bench). */
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <time.h>
#include "bench.h"

/* Peer figures from a torch_maf.py JSON measured in the same sitting
   (PEER_MAF_JSON=path): key after "runs_by_threads" -> "<t>": {. */
static double peer_from_json(const char *js, int th, const char *key) {
    char pat[32];
    const char *p = js ? strstr(js, "\"runs_by_threads\"") : NULL, *q;
    if (!p) return 0.0;
    snprintf(pat, sizeof pat, "\"%d\": {", th);
    p = strstr(p, pat);
    if (!p) return 0.0;
    q = strstr(p, key);
    if (!q) return 0.0;
    q = strchr(q, ':');
    return q ? atof(q + 1) : 0.0;
}

static char *read_text(const char *path) {
    FILE *f = path ? fopen(path, "rb") : NULL;
    char *buf;
    long n;
    if (!f) return NULL;
    fseek(f, 0, SEEK_END); n = ftell(f); fseek(f, 0, SEEK_SET);
    buf = (char *)malloc((size_t)n + 1);
    if (buf && fread(buf, 1, (size_t)n, f) != (size_t)n) { free(buf); buf = NULL; }
    if (buf) buf[n] = '\0';
    fclose(f);
    return buf;
}

/* Peer figures measured on this machine (bench README, tuned torch 1.13,
   OMP_WAIT_POLICY=passive + malloc thresholds): samples/s. */
static double peer_train[2] = { 43430.0, 35222.0 };
static double peer_lp[2] = { 224415.0, 190186.0 };
static double peer_smp[2] = { 27240.0, 27324.0 };

int main(void) {
    enum { D = 9, C = 9, STEPS = 140, BATCH = 128 };
    int n = STEPS * BATCH + 18, i, th;
    float *theta = (float *)malloc(sizeof(float) * (size_t)n * D), *ctx = (float *)malloc(sizeof(float) * (size_t)n * C);
    float *lp = (float *)malloc(sizeof(float) * 1000), *smp = (float *)malloc(sizeof(float) * 10000 * D);
    ppd_rng r;
    ppd_err e;
    char *peer = read_text(getenv("PEER_MAF_JSON"));
    const char *peer_src = "bench README reference (quiet machine)";
    if (peer) {
        for (th = 1; th <= 2; th++) {
            double a = peer_from_json(peer, th, "\"samples_per_s_median_epoch\""), b, c;
            const char *lpk = strstr(peer, "\"log_prob_batch1000\"");
            (void)lpk;
            b = peer_from_json(peer, th, "\"per_s_median\"");   /* log_prob comes first in each run */
            c = 0.0;
            {
                char pat[32];
                const char *p = strstr(peer, "\"runs_by_threads\"");
                snprintf(pat, sizeof pat, "\"%d\": {", th);
                p = p ? strstr(p, pat) : NULL;
                p = p ? strstr(p, "\"sample_10000_one_context\"") : NULL;
                p = p ? strstr(p, "\"per_s_median\"") : NULL;
                p = p ? strchr(p, ':') : NULL;
                if (p) c = atof(p + 1);
            }
            if (a > 0 && b > 0 && c > 0) { peer_train[th - 1] = a; peer_lp[th - 1] = b; peer_smp[th - 1] = c; peer_src = "PEER_MAF_JSON (same sitting)"; }
        }
        free(peer);
    }
    ppd_rng_seed(&r, 1, 0);
    /* toy data with structure: theta depends on the context */
    for (i = 0; i < n; i++) {
        int j;
        for (j = 0; j < C; j++) ctx[i * C + j] = (float)ppd_rng_normal(&r);
        for (j = 0; j < D; j++) theta[i * D + j] = 0.5f * ctx[i * C + j] + 0.3f * (float)ppd_rng_normal(&r) + (j ? 0.2f * theta[i * D + j - 1] : 0.0f);
    }
    {
        /* Both thread counts are set up first and their repeats alternate
           (1, 2, 1, 2, ...), so on a shared machine both see the same load
           and the 2-thread / 1-thread figures compare like with like. */
        ppd_flow f[2];
        ppd_flow_desc fd;
        ppd_flow_train_desc td;
        ppd_flow_trainer tr[2];
        double t_ep[2][7], t_lp[2][7], t_s[2][7], c_ep[2][7], c_lp[2][7], c_s[2][7];
        int rep, t;
        for (t = 0; t < 2; t++) {
            memset(&fd, 0, sizeof fd);
            fd.d = D; fd.c = C; fd.seed = 3;
            if (ppd_flow_create(&f[t], &fd, &e)) { fprintf(stderr, "%s\n", e.msg); return 1; }
            memset(&td, 0, sizeof td);
            td.batch = BATCH; td.val_frac = 0.001f; td.n_threads = t + 1; td.seed = 4; td.max_epochs = 1000; td.patience = 1000;
            if (ppd_flow_trainer_create(&tr[t], &f[t], &td, n, theta, ctx, &e)) { fprintf(stderr, "%s\n", e.msg); return 1; }
            ppd_flow_trainer_epoch(&tr[t], &e);   /* warm-up */
        }
        for (rep = 0; rep < 7; rep++)
            for (t = 0; t < 2; t++) {
                double t0 = bench_now(), c0 = bench_cpu();
                if (ppd_flow_trainer_epoch(&tr[t], &e)) { fprintf(stderr, "%s\n", e.msg); return 1; }
                t_ep[t][rep] = bench_now() - t0;
                c_ep[t][rep] = bench_cpu() - c0;
            }
        for (t = 0; t < 2; t++) ppd_flow_log_prob(&f[t], 1000, theta, ctx, lp, t + 1, &e);
        for (rep = 0; rep < 7; rep++)
            for (t = 0; t < 2; t++) {
                double t0 = bench_now(), c0 = bench_cpu();
                int k;
                for (k = 0; k < 20; k++) ppd_flow_log_prob(&f[t], 1000, theta + k * 10, ctx + k * 10, lp, t + 1, &e);
                t_lp[t][rep] = (bench_now() - t0) / 20;
                c_lp[t][rep] = (bench_cpu() - c0) / 20;
            }
        for (t = 0; t < 2; t++) ppd_flow_sample(&f[t], ctx, 10000, &r, NULL, smp, NULL, NULL, t + 1, &e);
        for (rep = 0; rep < 7; rep++)
            for (t = 0; t < 2; t++) {
                double t0 = bench_now(), c0 = bench_cpu();
                if (ppd_flow_sample(&f[t], ctx + rep * C, 10000, &r, NULL, smp, NULL, NULL, t + 1, &e)) { fprintf(stderr, "%s\n", e.msg); return 1; }
                t_s[t][rep] = bench_now() - t0;
                c_s[t][rep] = bench_cpu() - c0;
            }
        for (t = 0; t < 2; t++) {
            double tr_rate, lp_rate, s_rate, cpu_rate;
            th = t + 1;
            tr_rate = (double)STEPS * BATCH / bench_median(t_ep[t], 7);
            cpu_rate = (double)STEPS * BATCH * th / bench_median(c_ep[t], 7);   /* per core-second of CPU time */
            lp_rate = 1000.0 / bench_median(t_lp[t], 7);
            s_rate = 10000.0 / bench_median(t_s[t], 7);
            printf("{\"bench\":\"flow_train\",\"threads\":%d,\"batch\":%d,\"samples_per_s\":%.0f,\"peer_torch_tuned\":%.0f,\"ratio\":%.2f,\"cpu_bound_samples_per_s\":%.0f,\"val_logq_after\":%.3f,\"params\":%lu,\"peer_source\":\"%s\"}\n",
                   th, BATCH, tr_rate, peer_train[t], tr_rate / peer_train[t], cpu_rate, tr[t].last_val, (unsigned long)f[t].n_params, peer_src);
            printf("{\"bench\":\"flow_log_prob\",\"threads\":%d,\"batch\":1000,\"samples_per_s\":%.0f,\"peer_torch_tuned\":%.0f,\"ratio\":%.2f,\"samples_per_cpu_s\":%.0f}\n",
                   th, lp_rate, peer_lp[t], lp_rate / peer_lp[t], 1000.0 / bench_median(c_lp[t], 7));
            printf("{\"bench\":\"flow_sample\",\"threads\":%d,\"n\":10000,\"samples_per_s\":%.0f,\"peer_torch_tuned\":%.0f,\"ratio\":%.2f,\"samples_per_cpu_s\":%.0f}\n",
                   th, s_rate, peer_smp[t], s_rate / peer_smp[t], 10000.0 / bench_median(c_s[t], 7));
        }
        fflush(stdout);
        for (t = 0; t < 2; t++) { ppd_flow_trainer_destroy(&tr[t]); ppd_flow_destroy(&f[t]); }
    }
    free(theta); free(ctx); free(lp); free(smp);
    return 0;
}

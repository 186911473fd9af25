/* bench_enc: Spender encoder throughput, one JSON line per figure.
   Figures: training step (forward + backward + Adam + 1Cycle, batch 128)
   in spectra/s, inference at batch 128 in spectra/s and batch-1 latency, for
   the paper-size encoder (128/256/512 filters, L = 4000) and the CI config
   (32/64/128, L = 1000), at 1 and 2 threads, in the paper-exact variant (the
   architecture the PyTorch peer runs; the aux input adds 128 weights).
   When /usr/bin/python3 can import torch, the peer
   ../shared/bench/torch_spender.py runs in the same invocation (tuned: OMP
   passive + malloc thresholds, the honest peer per its README) and ratio
   lines follow. On a shared machine wall-clock figures swing with other
   processes' load (the peer reports it as others_load_cores); the
   *_per_cpu_s figures (spectra per CPU-second of this process, from
   CLOCK_PROCESS_CPUTIME_ID here and getrusage in the peer) are the steadier
   comparison at 1 thread. Options: --configs ci,paper  --threads 1,2  --no-peer
   (or PPD_BENCH_NO_PEER=1), --peer-only. */
#define _POSIX_C_SOURCE 200809L
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "bench.h"


typedef struct { const char *name; int L, f0, f1, f2; } cfg_t;
static const cfg_t CFGS[2] = { { "ci", 1000, 32, 64, 128 }, { "paper", 4000, 128, 256, 512 } };

typedef struct { double train, infer, lat_ms, train_cpu, infer_cpu; int ok; } fig_t;

/* forward GEMM-like FLOPs per spectrum (2 x MACs), as the peer counts */
static double fwd_flops(const ppd_enc *e) {
    const ppd_enc_desc *d = &e->d;
    double f = 2.0 * ((double)d->filters[0] * d->kernels[0] * e->len[0] +
                      (double)d->filters[1] * d->filters[0] * d->kernels[1] * e->len[2] +
                      (double)d->filters[2] * d->filters[1] * d->kernels[2] * e->len[4]);
    int i;
    for (i = 0; i < e->n_layers; i++) f += 2.0 * e->width[i] * e->width[i + 1];
    return f;
}

static fig_t run_ours(const cfg_t *c, int threads) {
    fig_t r;
    ppd_enc e; ppd_enc_ws wt, wi; ppd_rng rng; ppd_err err;
    ppd_enc_desc d;
    ppd_adam adam; ppd_adam_desc ad; ppd_onecycle_desc oc;
    int B = 128, S = 9, i, k, paper = c->L == 4000;
    int n_train = paper ? 3 : 10, n_inf = paper ? 3 : 15, n_lat = paper ? 7 : 41;
    float *x, *z, *lat, *m, *v;
    double t[64], loss, fl, c0;
    memset(&r, 0, sizeof r);
    memset(&d, 0, sizeof d);
    d.n_in = c->L; d.n_latent = S; d.paper_exact = 1;
    d.filters[0] = c->f0; d.filters[1] = c->f1; d.filters[2] = c->f2;
    ppd_rng_seed(&rng, 1, 0);
    if (ppd_enc_create(&e, &d, &rng, &err) != PPD_OK) { fprintf(stderr, "bench_enc: %s\n", err.msg); return r; }
    x = (float *)malloc((size_t)B * c->L * sizeof(float));
    z = (float *)malloc((size_t)B * S * sizeof(float));
    lat = (float *)malloc((size_t)B * S * sizeof(float));
    m = (float *)calloc(e.n_params, sizeof(float));
    v = (float *)calloc(e.n_params, sizeof(float));
    for (i = 0; i < B * c->L; i++) {   /* line-like spectra: bump + noise */
        int l = i % c->L;
        double u = (l - 0.5 * c->L) / (0.05 * c->L);
        x[i] = (float)(1.0 + 3.0 * exp(-0.5 * u * u) + 0.05 * ppd_rng_normal(&rng));
    }
    for (i = 0; i < B * S; i++) z[i] = (float)ppd_rng_normal(&rng);
    memset(&ad, 0, sizeof ad);
    ppd_adam_init(&adam, &ad, e.n_params, m, v);
    memset(&oc, 0, sizeof oc); oc.max_lr = 5e-3; oc.total_steps = 1000;
    fl = fwd_flops(&e);
    if (ppd_enc_ws_create_train(&wt, &e, threads, &err) != PPD_OK || ppd_enc_ws_create(&wi, &e, threads, &err) != PPD_OK) {
        fprintf(stderr, "bench_enc: %s\n", err.msg); return r;
    }
    /* training steps: 1 warm-up, then timed */
    c0 = 0.0;
    for (k = -1; k < n_train; k++) {
        double t0 = bench_now(), lr, mom;
        if (k == 0) c0 = bench_cpu();
        ppd_onecycle_get(&oc, k + 1, &lr, &mom);
        if (ppd_enc_loss_grad(&e, &wt, x, z, B, 0, 0, &loss, NULL) != PPD_OK) { fprintf(stderr, "bench_enc: %s\n", e.err.msg); return r; }
        ppd_adam_step(&adam, e.params, e.grads, (float)lr, (float)mom);
        if (k >= 0) t[k] = bench_now() - t0;
    }
    r.train_cpu = (double)B * n_train / (bench_cpu() - c0);
    r.train = B / bench_median(t, n_train);
    for (k = -1; k < n_inf; k++) {
        double t0 = bench_now();
        if (k == 0) c0 = bench_cpu();
        ppd_enc_forward(&e, &wi, x, B, lat, &err);
        if (k >= 0) t[k] = bench_now() - t0;
    }
    r.infer_cpu = (double)B * n_inf / (bench_cpu() - c0);
    r.infer = B / bench_median(t, n_inf);
    for (k = -1; k < n_lat; k++) {
        double t0 = bench_now();
        ppd_enc_forward(&e, &wi, x, 1, lat, &err);
        if (k >= 0) t[k] = bench_now() - t0;
    }
    r.lat_ms = 1e3 * bench_median(t, n_lat);
    r.ok = 1;
    printf("{\"bench\":\"enc\",\"impl\":\"ppdsbi\",\"config\":\"%s\",\"threads\":%d,\"figure\":\"train_step_b128\",\"spectra_per_s\":%.2f,\"gflops\":%.1f,\"spectra_per_cpu_s\":%.2f,\"params\":%lu}\n",
           c->name, threads, r.train, r.train * 3.0 * fl * 1e-9, r.train_cpu, (unsigned long)e.n_params);
    printf("{\"bench\":\"enc\",\"impl\":\"ppdsbi\",\"config\":\"%s\",\"threads\":%d,\"figure\":\"inference_b128\",\"spectra_per_s\":%.2f,\"gflops\":%.1f,\"spectra_per_cpu_s\":%.2f}\n",
           c->name, threads, r.infer, r.infer * fl * 1e-9, r.infer_cpu);
    printf("{\"bench\":\"enc\",\"impl\":\"ppdsbi\",\"config\":\"%s\",\"threads\":%d,\"figure\":\"inference_b1_latency\",\"ms\":%.3f}\n",
           c->name, threads, r.lat_ms);
    fflush(stdout);
    ppd_enc_ws_destroy(&wt); ppd_enc_ws_destroy(&wi);
    ppd_enc_destroy(&e);
    free(x); free(z); free(lat); free(m); free(v);
    return r;
}

/* Runs the peer; fills peer[cfg][threads-1]. Returns 0 when unavailable. */
static int run_peer(const char *configs, const char *threads, fig_t peer[2][2]) {
    const char *dir = getenv("PPD_PEER_DIR");
    char cmd[2048], line[512];
    FILE *p;
    int got = 0;
    if (!dir) dir = "../shared/bench";
    if (system("/usr/bin/python3 -c 'import torch' >/dev/null 2>&1") != 0) {
        printf("{\"bench\":\"enc\",\"impl\":\"torch\",\"note\":\"peer skipped: /usr/bin/python3 cannot import torch\"}\n");
        return 0;
    }
    snprintf(cmd, sizeof cmd,
             "mkdir -p /tmp/ppd_peer && PEER_OUT=/tmp/ppd_peer /usr/bin/python3 %s/torch_spender.py --omp-passive --malloc-tuned "
             "--configs %s --threads %s > /tmp/ppd_peer/spender_stdout.json 2>/tmp/ppd_peer/spender_stderr.txt && "
             "/usr/bin/python3 -c \"import json,sys; d=json.load(open('/tmp/ppd_peer/spender_stdout.json'))\n"
             "for c,v in d['configs'].items():\n"
             " for t,r in v['by_threads'].items():\n"
             "  a=r['train_step_batch128']; b=r['inference_batch128']; ra=a['rusage_timed_steps']; rb=b['rusage_timed']\n"
             "  print(c,t,a['per_s_median'],b['per_s_median'],r['inference_batch1']['latency_ms_median'],"
             "r['load_during_run']['other_processes_cores_avg'],a['repeats']*a['items_per_repeat']/(ra['user_s']+ra['sys_s']),"
             "b['repeats']*b['items_per_repeat']/(rb['user_s']+rb['sys_s']))\"",
             dir, configs, threads);
    p = popen(cmd, "r");
    if (!p) return 0;
    while (fgets(line, sizeof line, p)) {
        char cn[32];
        int th;
        double tr, inf, lat, load, trc, infc;
        if (sscanf(line, "%31s %d %lf %lf %lf %lf %lf %lf", cn, &th, &tr, &inf, &lat, &load, &trc, &infc) == 8 && th >= 1 && th <= 2) {
            int ci = strcmp(cn, "paper") == 0;
            fig_t *q = &peer[ci][th - 1];
            q->train = tr; q->infer = inf; q->lat_ms = lat; q->train_cpu = trc; q->infer_cpu = infc; q->ok = 1;
            printf("{\"bench\":\"enc\",\"impl\":\"torch_tuned\",\"config\":\"%s\",\"threads\":%d,\"train_spectra_per_s\":%.2f,"
                   "\"inference_b128_per_s\":%.2f,\"b1_latency_ms\":%.3f,\"train_spectra_per_cpu_s\":%.2f,"
                   "\"inference_b128_per_cpu_s\":%.2f,\"others_load_cores\":%.3f}\n", cn, th, tr, inf, lat, trc, infc, load);
            got++;
        }
    }
    if (pclose(p) != 0 || !got) {
        printf("{\"bench\":\"enc\",\"impl\":\"torch\",\"note\":\"peer run failed, see /tmp/ppd_peer/spender_stderr.txt\"}\n");
        return 0;
    }
    fflush(stdout);
    return 1;
}

int main(int argc, char **argv) {
    const char *configs = "ci,paper", *threads = "1,2";
    int peer_on = getenv("PPD_BENCH_NO_PEER") == NULL, peer_only = 0, i, ci, th;
    fig_t ours[2][2], peer[2][2];
    memset(ours, 0, sizeof ours); memset(peer, 0, sizeof peer);
    for (i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--configs") && i + 1 < argc) configs = argv[++i];
        else if (!strcmp(argv[i], "--threads") && i + 1 < argc) threads = argv[++i];
        else if (!strcmp(argv[i], "--no-peer")) peer_on = 0;
        else if (!strcmp(argv[i], "--peer-only")) peer_only = 1;
        else { fprintf(stderr, "usage: %s [--configs ci,paper] [--threads 1,2] [--no-peer] [--peer-only]\n", argv[0]); return 1; }
    }
    if (!peer_only)
        for (ci = 0; ci < 2; ci++) {
            if (!strstr(configs, CFGS[ci].name)) continue;
            for (th = 1; th <= 2; th++) {
                char s[4];
                snprintf(s, sizeof s, "%d", th);
                if (!strstr(threads, s)) continue;
                ours[ci][th - 1] = run_ours(&CFGS[ci], th);
            }
        }
    if (peer_on && run_peer(configs, threads, peer))
        for (ci = 0; ci < 2; ci++)
            for (th = 0; th < 2; th++)
                if (ours[ci][th].ok && peer[ci][th].ok)
                    printf("{\"bench\":\"enc\",\"ratio\":\"ppdsbi/torch_tuned\",\"config\":\"%s\",\"threads\":%d,\"train\":%.3f,"
                           "\"inference_b128\":%.3f,\"b1_latency_speedup\":%.3f,\"train_per_cpu_s\":%.3f,"
                           "\"inference_per_cpu_s\":%.3f}\n", CFGS[ci].name, th + 1,
                           ours[ci][th].train / peer[ci][th].train, ours[ci][th].infer / peer[ci][th].infer,
                           peer[ci][th].lat_ms / ours[ci][th].lat_ms, ours[ci][th].train_cpu / peer[ci][th].train_cpu,
                           ours[ci][th].infer_cpu / peer[ci][th].infer_cpu);
    return 0;
}

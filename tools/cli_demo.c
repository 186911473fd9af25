/* ppdsbi demo - the whole pipeline at demo size (`make demo`), or at the
   paper's size (`make paper`, --paper):

     1 simulate   ppdsbi simulate -n N --bins B --seed S --out OUT/data
     2 train      reduced Spender encoder + conditional MAF (>>sbi, C API;
                  the same as `ppdsbi train`), loss curves recorded
     3 posterior  ppdsbi posterior for one held-out test spectrum
     4 MAP        MAP of a few test spectra, forward-modelled (>>model)
     5 sbc        ppdsbi sbc on the model's held-out test split
     6 figures    ppdsbi plot: Figs. 1-4, coverage, training curves
     7 summary    posterior vs truth, SBC p-values, coverage, wall time

   Every step prints the equivalent command; the first failing step stops
   the demo with its name and exit code. With --resume (always on for
   --paper) a step whose outputs exist is skipped, so an interrupted run
   restarts where it stopped: whole steps are skipped, and training resumes
   from its per-epoch checkpoint (MODEL.ckpt). */
#include "cli.h"
#include <math.h>
#include <stdarg.h>
#include <sys/stat.h>

int cli_sbc_summary(const char *json_path);   /* tools/cli_plot.c */

typedef struct demo_cfg {
    const char *out;
    long   n;
    int    bins, epochs, f0, f1, f2, threads, post_n, sbc_cases, sbc_samples, n_map, resume, paper;
    long   seed;
} demo_cfg;

static int demo__exists(const char *path) {
    struct stat st;
    return stat(path, &st) == 0 && st.st_size > 0;
}

/* Whether the file at path contains needle (0 if it cannot be read). */
static int demo__has_text(const char *path, const char *needle) {
    void *data = NULL;
    size_t n = 0;
    char *doc;
    int found;
    if (ppd_io_read_file(path, &data, &n, NULL, NULL) != PPD_OK) return 0;
    doc = (char *)malloc(n + 1);   /* NUL-terminated copy for strstr */
    if (doc) { memcpy(doc, data, n); doc[n] = '\0'; }
    ppd_free(NULL, data);
    found = doc && strstr(doc, needle) != NULL;
    free(doc);
    return found;
}

/* Run a subcommand in-process: prints "$ ppdsbi CMD args", returns its exit code. */
static int demo__run(const char *step, const char *cmd, int (*fn)(int, char **), ...) {
    char *argv[64];
    int argc = 0, rc;
    const char *a;
    va_list ap;
    double t0 = cli_now();
    va_start(ap, fn);
    printf("$ ppdsbi %s", cmd);
    while ((a = va_arg(ap, const char *)) != NULL && argc < 63) {
        argv[argc++] = (char *)(size_t)a;   /* the subcommands never write into argv */
        printf(" %s", a);
    }
    va_end(ap);
    argv[argc] = NULL;
    printf("\n");
    fflush(stdout);
    rc = fn(argc, argv);
    fflush(stdout);
    if (rc != CLI_OK) {
        fprintf(stderr, "\ndemo: FAILED at step '%s': `ppdsbi %s` exited with %d%s\n", step, cmd, rc,
                rc == CLI_USAGE ? " (usage error -- is this command built yet? see its message above)" : "");
        return rc;
    }
    printf("   (%s: %.1f s)\n", step, cli_now() - t0);
    return CLI_OK;
}

/* Training curves captured from the library's progress messages
   ("train X val Y ..." per epoch for "enc train" and "flow"). */
typedef struct demo_curves {
    cli_progress prog;
    ppd_logger fwd;
    double *enc_tr, *enc_va, *flow_tr, *flow_va;
    int n_enc, n_flow, cap;
} demo_curves;

static void demo__progress(void *user, const char *what, long done, long total, const char *info) {
    demo_curves *c = (demo_curves *)user;
    double tr, va;
    if (info && sscanf(info, "train %lf val %lf", &tr, &va) == 2 && done >= 1 && done <= c->cap) {
        if (!strcmp(what, "enc train")) {
            c->enc_tr[done - 1] = tr; c->enc_va[done - 1] = va;
            if (done > c->n_enc) c->n_enc = (int)done;
        } else if (!strcmp(what, "flow")) {
            c->flow_tr[done - 1] = -tr; c->flow_va[done - 1] = -va;   /* plot -log q */
            if (done > c->n_flow) c->n_flow = (int)done;
        }
    }
    if (c->fwd.progress) c->fwd.progress(c->fwd.user, what, done, total, info);
}

static void demo__msg(void *user, const char *msg) {
    demo_curves *c = (demo_curves *)user;
    if (c->fwd.fn) c->fwd.fn(c->fwd.user, msg);
}

static int demo__write_csv(const char *path, const double *tr, const double *va, int n) {
    ppd_buf b;
    ppd_err e;
    char line[128];
    int i, w;
    memset(&b, 0, sizeof b);
    ppd_buf_put(&b, "epoch,train,val\n", 16);
    for (i = 0; i < n; i++) {
        w = snprintf(line, sizeof line, "%d,%.8g,%.8g\n", i + 1, tr[i], va[i]);
        ppd_buf_put(&b, line, (size_t)w);
    }
    if (b.failed || ppd_io_write_atomic(path, b.data, b.len, &e) != PPD_OK) { ppd_buf_free(&b); return CLI_IO; }
    ppd_buf_free(&b);
    return CLI_OK;
}

/* Parameter labels for figures: "log v_A [V_K0]" for log10 parameters. */
static void demo__labels(int D, char *buf, size_t cap) {
    int j;
    size_t w = 0;
    buf[0] = '\0';
    for (j = 0; j < D && w + 64 < cap; j++) {
        const ppd_param_info *p = D == PPD_NPARAM ? ppd_param(j) : NULL;
        if (p) w += (size_t)snprintf(buf + w, cap - w, "%s%s%s [%s]", j ? "," : "",
                                     !strcmp(p->scale, "log10") ? "log " : "", p->name, p->unit);
        else w += (size_t)snprintf(buf + w, cap - w, "%stheta%d", j ? "," : "", j);
    }
}

static int demo__save(const char *path, const float *data, int ndim, size_t a, size_t b) {
    size_t sh[2];
    ppd_err e;
    sh[0] = a; sh[1] = b;
    if (ppd_npy_save(path, data, ndim, sh, &e) != PPD_OK) { fprintf(stderr, "demo: %s\n", e.msg); return CLI_IO; }
    return CLI_OK;
}

/* Step 2: train with the C API and record the curves. */
static int demo__train(const demo_cfg *c, const char *data, const char *model_path, const char *csv_enc,
                       const char *csv_flow) {
    ppd_array th, xx;
    ppd_err e;
    ppd_dataset ds;
    ppd_sbi_desc sd;
    ppd_sbi_model m;
    ppd_sbi_report rep;
    demo_curves cv;
    double lo[PPD_NPARAM], hi[PPD_NPARAM], t0 = cli_now();
    char ckpt[4200];
    const char *names[PPD_NPARAM], *units[PPD_NPARAM];
    char path[4096];
    int j, rc = CLI_OK;
    float *vg = NULL;
    memset(&th, 0, sizeof th); memset(&xx, 0, sizeof xx); memset(&cv, 0, sizeof cv);
    snprintf(path, sizeof path, "%s/theta.npy", data);
    if (ppd_npy_load(path, &th, NULL, &e) != PPD_OK) { fprintf(stderr, "demo: %s\n", e.msg); return CLI_IO; }
    snprintf(path, sizeof path, "%s/x.npy", data);
    if (ppd_npy_load(path, &xx, NULL, &e) != PPD_OK) { fprintf(stderr, "demo: %s\n", e.msg); ppd_array_free(&th, NULL); return CLI_IO; }
    if (th.ndim != 2 || xx.ndim != 2 || th.shape[0] != xx.shape[0]) {
        fprintf(stderr, "demo: %s: theta and x disagree in shape\n", data); rc = CLI_BAD_INPUT; goto done;
    }
    /* the same training as the CLI command printed here; run through the C API
       so that the per-epoch losses can be recorded for the training-curve figure */
    printf("$ ppdsbi train --data %s --out %s --epochs-encoder %d --filters %d,%d,%d --seed %ld --threads %d"
           "   (via the C API ppd_sbi_train, recording loss curves)\n",
           data, model_path, c->epochs, c->f0, c->f1, c->f2, c->seed, c->threads);
    memset(&sd, 0, sizeof sd);
    sd.seed = (uint64_t)c->seed;
    sd.n_threads = c->threads;
    sd.enc.filters[0] = c->f0; sd.enc.filters[1] = c->f1; sd.enc.filters[2] = c->f2;
    sd.enc_train.epochs = c->epochs;
    if (c->paper) { sd.flow.n_transforms = 3; sd.n_flows = 1; sd.flow_kind = PPD_SBI_FLOW_MAF; }   /* the paper's one 3 x (2 x 80) MAF */
    /* The library's defaults, as a user gets them from `ppdsbi train`: the
       flow in the prior box's logit space, no rejection, sbi's patience 20
       (measured against the alternatives in docs/calibration.md). */
    /* Per-epoch checkpoint beside the model, so --resume (on for --paper)
       continues an interrupted training bit-for-bit instead of restarting it
       (the loss curves then cover only the epochs run after the restart). */
    snprintf(ckpt, sizeof ckpt, "%s.ckpt", model_path);
    sd.checkpoint = ckpt;
    sd.resume = c->resume;
    if ((int)th.shape[1] == PPD_NPARAM) {
        ppd_model pm;
        ppd_model_desc md;
        for (j = 0; j < PPD_NPARAM; j++) {
            const ppd_param_info *p = ppd_param(j);
            names[j] = p->name; units[j] = p->unit; lo[j] = p->lo; hi[j] = p->hi;
        }
        sd.names = names; sd.units = units; sd.lo = lo; sd.hi = hi;
        memset(&md, 0, sizeof md);
        md.line.n_bins = (int)xx.shape[1];
        if (ppd_model_init(&pm, &md, &e) == PPD_OK && ppd_model_nx(&pm) == (int)xx.shape[1]) {
            vg = (float *)malloc(sizeof(float) * xx.shape[1]);
            if (vg) for (j = 0; j < (int)xx.shape[1]; j++) vg[j] = (float)ppd_model_vbin(&pm, j);
            sd.vgrid = vg;
        }
    }
    cv.cap = 100000;
    cv.enc_tr = (double *)calloc((size_t)cv.cap, sizeof(double)); cv.enc_va = (double *)calloc((size_t)cv.cap, sizeof(double));
    cv.flow_tr = (double *)calloc((size_t)cv.cap, sizeof(double)); cv.flow_va = (double *)calloc((size_t)cv.cap, sizeof(double));
    if (!cv.enc_tr || !cv.enc_va || !cv.flow_tr || !cv.flow_va) { rc = CLI_IO; goto done; }
    cv.fwd = cli_logger(&cv.prog);
    sd.logger.fn = demo__msg; sd.logger.progress = demo__progress; sd.logger.user = &cv;
    ds.n = (int)th.shape[0]; ds.d = (int)th.shape[1]; ds.l = (int)xx.shape[1];
    ds.theta = th.data; ds.x = xx.data;
    if (ppd_sbi_train(&m, &ds, &sd, &rep, &e) != PPD_OK) {
        fprintf(stderr, "\ndemo: FAILED at step 'train': %s\n", e.msg); rc = cli_exit_for(e.status); goto done;
    }
    if (ppd_sbi_save(&m, model_path, &e) != PPD_OK) { fprintf(stderr, "demo: %s\n", e.msg); rc = CLI_IO; ppd_sbi_destroy(&m); goto done; }
    remove(ckpt);   /* the model supersedes its training checkpoint */
    ppd_sbi_destroy(&m);
    printf("   rows %d (dropped %d, held-out test %d); encoder %d epochs, best %d, train loss %.4f, val loss %.4f;"
           " flow %d epochs, best %d, val mean log q %.3f  (%.1f s)\n",
           rep.n_rows, rep.n_dropped, rep.n_test, rep.enc_epochs, rep.enc_best_epoch, rep.enc_train_loss, rep.enc_val_loss,
           rep.flow_epochs, rep.flow_best_epoch, rep.flow_best_val, cli_now() - t0);
    if (cv.n_enc > 0) demo__write_csv(csv_enc, cv.enc_tr, cv.enc_va, cv.n_enc);
    if (cv.n_flow > 0) demo__write_csv(csv_flow, cv.flow_tr, cv.flow_va, cv.n_flow);
done:
    free(cv.enc_tr); free(cv.enc_va); free(cv.flow_tr); free(cv.flow_va); free(vg);
    ppd_array_free(&th, NULL); ppd_array_free(&xx, NULL);
    return rc;
}

/* Steps 3/4 inputs: held-out spectrum, encoder outputs on the test split,
   training theta, MAP spectra of n_map test cases. */
static int demo__extract(const demo_cfg *c, const char *data, const char *model_path, const char *out, int *have_map) {
    ppd_array th, xx;
    ppd_sbi_model m;
    ppd_err e;
    char path[4096];
    int D, L, i, j, k, nt, rc = CLI_OK, ntrain = 0, *is_test = NULL, nmap;
    float *buf = NULL, *enc = NULL, *tr = NULL, *xs = NULL, *xm = NULL, *tm = NULL;
    *have_map = 0;
    memset(&th, 0, sizeof th); memset(&xx, 0, sizeof xx);
    snprintf(path, sizeof path, "%s/theta.npy", data);
    if (ppd_npy_load(path, &th, NULL, &e) != PPD_OK) { fprintf(stderr, "demo: %s\n", e.msg); return CLI_IO; }
    snprintf(path, sizeof path, "%s/x.npy", data);
    if (ppd_npy_load(path, &xx, NULL, &e) != PPD_OK) { fprintf(stderr, "demo: %s\n", e.msg); ppd_array_free(&th, NULL); return CLI_IO; }
    if (ppd_sbi_load(&m, model_path, NULL, &e) != PPD_OK) { fprintf(stderr, "demo: %s\n", e.msg); rc = CLI_IO; goto out0; }
    D = m.d; L = m.l; nt = m.n_test;
    if (nt < 1 || (int)th.shape[1] != D || (int)xx.shape[1] != L) {
        fprintf(stderr, "demo: the model has no test split matching %s\n", data); rc = CLI_BAD_INPUT; goto out1;
    }
    /* held-out case = first test row */
    snprintf(path, sizeof path, "%s/heldout_x.npy", out);
    if ((rc = demo__save(path, xx.data + (size_t)m.test_idx[0] * L, 1, (size_t)L, 0)) != CLI_OK) goto out1;
    snprintf(path, sizeof path, "%s/heldout_theta.npy", out);
    if ((rc = demo__save(path, th.data + (size_t)m.test_idx[0] * D, 1, (size_t)D, 0)) != CLI_OK) goto out1;
    /* Fig. 1 inputs: training theta (non-test rows), encoder outputs (theta units) on the test split */
    is_test = (int *)calloc(th.shape[0], sizeof(int));
    buf = (float *)malloc(sizeof(float) * (size_t)nt * L);
    enc = (float *)malloc(sizeof(float) * (size_t)nt * D);
    tr = (float *)malloc(sizeof(float) * th.shape[0] * (size_t)D);
    if (!is_test || !buf || !enc || !tr) { rc = CLI_IO; goto out1; }
    for (i = 0; i < nt; i++) {
        is_test[m.test_idx[i]] = 1;
        memcpy(buf + (size_t)i * L, xx.data + (size_t)m.test_idx[i] * L, sizeof(float) * (size_t)L);
    }
    for (i = 0; i < (int)th.shape[0]; i++)
        if (!is_test[i]) memcpy(tr + (size_t)(ntrain++) * D, th.data + (size_t)i * D, sizeof(float) * (size_t)D);
    snprintf(path, sizeof path, "%s/train_theta.npy", out);
    if ((rc = demo__save(path, tr, 2, (size_t)ntrain, (size_t)D)) != CLI_OK) goto out1;
    if (m.has_encoder) {
        if (ppd_sbi_predict(&m, nt, buf, enc, c->threads, &e) != PPD_OK) {
            fprintf(stderr, "demo: %s\n", e.msg); rc = cli_exit_for(e.status); goto out1;
        }
        snprintf(path, sizeof path, "%s/enc_test.npy", out);
        if ((rc = demo__save(path, enc, 2, (size_t)nt, (size_t)D)) != CLI_OK) goto out1;
    }
    /* Fig. 3 inputs: MAP (best of 10,000 samples by log q, the paper's method) and its forward model */
    nmap = c->n_map < nt ? c->n_map : nt;
    if (D == PPD_NPARAM && nmap > 0) {
        ppd_model pm;
        ppd_model_desc md;
        ppd_sim_work w;
        ppd_rng r;
        double thd[PPD_NPARAM];
        memset(&md, 0, sizeof md);
        md.line.n_bins = L;
        if (ppd_model_init(&pm, &md, &e) != PPD_OK || ppd_model_nx(&pm) != L || ppd_sim_work_create(&w, &pm, &e) != PPD_OK) {
            printf("   (no MAP spectra: the built-in simulator does not match L = %d)\n", L);
            goto out1;
        }
        xs = (float *)malloc(sizeof(float) * (size_t)nmap * L);
        xm = (float *)malloc(sizeof(float) * (size_t)nmap * L);
        tm = (float *)malloc(sizeof(float) * (size_t)nmap * D);
        if (!xs || !xm || !tm) { ppd_sim_work_destroy(&w); rc = CLI_IO; goto out1; }
        printf("$ ppdsbi map --model %s --x <test spectra 0..%d>   (C API: ppd_sbi_map + ppd_simulate)\n", model_path, nmap - 1);
        for (k = 0; k < nmap; k++) {
            int row = m.test_idx[k];
            ppd_rng_seed(&r, (uint64_t)c->seed, 0x4d4150u + (uint64_t)k);
            memcpy(xs + (size_t)k * L, xx.data + (size_t)row * L, sizeof(float) * (size_t)L);
            if (ppd_sbi_map(&m, xx.data + (size_t)row * L, 10000, 0, &r, tm + (size_t)k * D, NULL, c->threads, &e) != PPD_OK) {
                fprintf(stderr, "demo: MAP of test case %d: %s\n", k, e.msg); rc = cli_exit_for(e.status); break;
            }
            for (j = 0; j < D; j++) thd[j] = tm[(size_t)k * D + j];
            if (ppd_simulate(&pm, thd, xm + (size_t)k * L, &w, NULL, &e) != PPD_OK) {
                /* the MAP may sit where the wind has no solution: say so, draw it flat */
                printf("   MAP of test case %d: forward model failed (%s)\n", k, e.msg);
                for (j = 0; j < L; j++) xm[(size_t)k * L + j] = NAN;
            }
        }
        ppd_sim_work_destroy(&w);
        if (rc == CLI_OK) {
            float *v = (float *)malloc(sizeof(float) * (size_t)L);
            if (!v) { rc = CLI_IO; goto out1; }
            for (j = 0; j < L; j++) v[j] = (float)ppd_model_vbin(&pm, j);
            snprintf(path, sizeof path, "%s/v.npy", out);
            rc = demo__save(path, v, 1, (size_t)L, 0);
            free(v);
            snprintf(path, sizeof path, "%s/sim_x.npy", out);
            if (rc == CLI_OK) rc = demo__save(path, xs, 2, (size_t)nmap, (size_t)L);
            snprintf(path, sizeof path, "%s/map_x.npy", out);
            if (rc == CLI_OK) rc = demo__save(path, xm, 2, (size_t)nmap, (size_t)L);
            snprintf(path, sizeof path, "%s/map_theta.npy", out);
            if (rc == CLI_OK) rc = demo__save(path, tm, 2, (size_t)nmap, (size_t)D);
            if (rc == CLI_OK) *have_map = 1;
        }
    }
out1:
    ppd_sbi_destroy(&m);
out0:
    ppd_array_free(&th, NULL); ppd_array_free(&xx, NULL);
    free(is_test); free(buf); free(enc); free(tr); free(xs); free(xm); free(tm);
    return rc;
}

/* Well-formedness of a written SVG (balanced tags, quoted attributes, no raw
   '<' or bare '&' in text, one root) and at least one axis label (<text>). */
static int demo__xml_ok(const char *path, int *n_text) {
    void *data = NULL;
    size_t n = 0;
    ppd_err e;
    char *doc, stack[64][32];
    const char *p;
    int depth = 0, roots = 0, ok = 1;
    *n_text = 0;
    if (ppd_io_read_file(path, &data, &n, NULL, &e) != PPD_OK) return 0;
    doc = (char *)malloc(n + 1);
    if (!doc) { ppd_free(NULL, data); return 0; }
    memcpy(doc, data, n); doc[n] = '\0';
    ppd_free(NULL, data);
    p = doc;
    while (*p && ok) {
        if (*p != '<') {
            if (*p == '&' && strncmp(p, "&amp;", 5) && strncmp(p, "&lt;", 4) && strncmp(p, "&gt;", 4) &&
                strncmp(p, "&quot;", 6) && strncmp(p, "&apos;", 6)) ok = 0;
            p++;
            continue;
        }
        if (!strncmp(p, "<?", 2)) { p = strstr(p, "?>"); if (!p) ok = 0; else p += 2; continue; }
        if (p[1] == '/') {
            size_t k = 0;
            p += 2;
            while (p[k] && p[k] != '>' && p[k] != ' ') k++;
            if (depth == 0 || k >= 32 || strncmp(stack[depth - 1], p, k) || stack[depth - 1][k]) ok = 0;
            depth--;
            p = strchr(p, '>');
            if (!p) ok = 0; else p++;
            continue;
        }
        {
            size_t k = 0;
            const char *q;
            p++;
            while (p[k] && p[k] != '>' && p[k] != ' ' && p[k] != '/' && p[k] != '\n') k++;
            if (k == 0 || k >= 32 || depth >= 64) { ok = 0; break; }
            if (depth == 0) roots++;
            if (k == 4 && !strncmp(p, "text", 4)) (*n_text)++;
            memcpy(stack[depth], p, k); stack[depth][k] = '\0';
            q = p + k;
            for (;;) {   /* attributes: name="value" */
                while (*q == ' ' || *q == '\n') q++;
                if (*q == '>') { depth++; p = q + 1; break; }
                if (q[0] == '/' && q[1] == '>') { p = q + 2; break; }
                while (*q && *q != '=' && *q != '>') q++;
                if (q[0] != '=' || q[1] != '"') { ok = 0; break; }
                q = strchr(q + 2, '"');
                if (!q) { ok = 0; break; }
                q++;
            }
        }
    }
    free(doc);
    return ok && depth == 0 && roots == 1;
}

static int demo__cmp_f(const void *a, const void *b) {
    float x = *(const float *)a, y = *(const float *)b;
    return x < y ? -1 : (x > y ? 1 : 0);
}

/* Per-parameter posterior of the held-out case vs its truth. */
static void demo__posterior_summary(const char *out) {
    char p1[4096], p2[4096];
    ppd_array po, tt;
    ppd_err e;
    int D, j, inside = 0;
    size_t n, i;
    float *col;
    memset(&po, 0, sizeof po); memset(&tt, 0, sizeof tt);
    snprintf(p1, sizeof p1, "%s/posterior.npy", out);
    snprintf(p2, sizeof p2, "%s/heldout_theta.npy", out);
    if (ppd_npy_load(p1, &po, NULL, &e) != PPD_OK || ppd_npy_load(p2, &tt, NULL, &e) != PPD_OK) {
        printf("   (no posterior summary: %s)\n", e.msg);
        ppd_array_free(&po, NULL); ppd_array_free(&tt, NULL);
        return;
    }
    D = (int)tt.size;
    n = po.size / (size_t)D;
    col = (float *)malloc(sizeof(float) * n);
    if (!col) return;
    printf("Held-out test spectrum: posterior (%lu samples) vs truth\n", (unsigned long)n);
    printf("  %-10s %10s %10s %10s %10s  %s\n", "parameter", "truth", "median", "16%", "84%", "truth in 68%?");
    for (j = 0; j < D; j++) {
        const ppd_param_info *p = D == PPD_NPARAM ? ppd_param(j) : NULL;
        double q16, q50, q84;
        for (i = 0; i < n; i++) col[i] = po.data[i * (size_t)D + (size_t)j];
        qsort(col, n, sizeof *col, demo__cmp_f);
        q16 = col[(size_t)(0.16 * (double)(n - 1))]; q50 = col[(n - 1) / 2]; q84 = col[(size_t)(0.84 * (double)(n - 1))];
        inside += (double)tt.data[j] >= q16 && (double)tt.data[j] <= q84;
        printf("  %-10s %10.4g %10.4g %10.4g %10.4g  %s\n", p ? p->name : "theta", (double)tt.data[j], q50, q16, q84,
               (double)tt.data[j] >= q16 && (double)tt.data[j] <= q84 ? "yes" : "no");
    }
    printf("  %d of %d true parameters inside their central 68%% interval (expect ~%.1f)\n", inside, D, 0.68 * D);
    free(col);
    ppd_array_free(&po, NULL); ppd_array_free(&tt, NULL);
}

/* Long: a command's main reads as a script (options, checks, then the
   steps in order, each a library or helper call); the option table alone
   is a third of it. */
int cli_demo(int argc, char **argv) {
    demo_cfg c;
    char data[2048], model[2048], p[16][4096], labels[1024], nbuf[32], sbuf[32], tbuf[32], ebuf[32], bbuf[32],
        cbuf[32], kbuf[32], pbuf[32];
    int rc, have_map = 0;
    double t0 = cli_now();
    memset(&c, 0, sizeof c);
    c.out = "demo-out"; c.n = 3000; c.bins = 1000; c.epochs = 0; c.f0 = 16; c.f1 = 32; c.f2 = 64; c.threads = 2;
    c.post_n = 10000; c.sbc_cases = 300; c.sbc_samples = 1000; c.n_map = 4; c.seed = 1;
    const cli_opt opts[] = {
        { "--out", CLI_STR, &c.out, "output directory (default demo-out)" },
        { "--n", CLI_LONG, &c.n, "simulated spectra (default 3000)" },
        { "--bins", CLI_INT, &c.bins, "spectral bins (default 1000)" },
        { "--epochs", CLI_INT, &c.epochs, "encoder epochs (default 25; 100 with --paper)" },
        { "--sbc", CLI_INT, &c.sbc_cases, "test spectra for SBC (default 300)" },
        { "--sbc-samples", CLI_INT, &c.sbc_samples, "posterior samples per SBC case (default 1000)" },
        { "--threads", CLI_INT, &c.threads, "threads (default 2)" },
        { "--seed", CLI_LONG, &c.seed, "seed (default 1)" },
        { "--resume", CLI_FLAG, &c.resume, "skip steps whose outputs exist" },
        { "--paper", CLI_FLAG, &c.paper, "the paper's size: 27,860 spectra, 4000 bins, paper encoder, 100 epochs, " "SBC on the whole test split (hours; implies --resume)" },
        { NULL, CLI_STR, NULL, NULL }
    };
    if ((rc = cli_args("demo", "simulate -> train -> posterior -> SBC -> figures", argc, argv, opts)) != CLI_CONTINUE) return rc;
    rc = CLI_OK;
    if (c.paper) {
        /* the paper's configuration (the paper's sizes); other explicit size options do not apply,
           --epochs does (a short run times every step of the paper pipeline: see README) */
        c.n = 27860; c.bins = 4000; c.f0 = 128; c.f1 = 256; c.f2 = 512;
        if (c.epochs == 0) c.epochs = 100;
        c.sbc_cases = 4179; c.resume = 1;
        if (!strcmp(c.out, "demo-out")) c.out = "paper-out";
    }
    if (c.epochs == 0) c.epochs = 25;
    if (c.n < 100 || c.bins < 64 || c.epochs < 1 || c.sbc_cases < 2 || c.sbc_samples < 10 || c.threads < 1) {
        fprintf(stderr, "ppdsbi demo: want --n >= 100, --bins >= 64, --epochs >= 1, --sbc >= 2, --sbc-samples >= 10\n");
        return CLI_USAGE;
    }
    if (strlen(c.out) > 1000) { fprintf(stderr, "ppdsbi demo: --out path too long\n"); return CLI_USAGE; }
    if (mkdir(c.out, 0755) != 0) {
        struct stat st;
        if (stat(c.out, &st) != 0 || !S_ISDIR(st.st_mode)) { fprintf(stderr, "ppdsbi demo: cannot create %s\n", c.out); return CLI_IO; }
    }
    printf("ppdsbi %s demo: %ld spectra x %d bins, encoder %d/%d/%d filters x %d epochs, %d threads, seed %ld -> %s/\n",
           ppd_version_string(), c.n, c.bins, c.f0, c.f1, c.f2, c.epochs, c.threads, c.seed, c.out);
    snprintf(data, sizeof data, "%s/data", c.out);
    snprintf(model, sizeof model, "%s/model.ppd", c.out);
    snprintf(nbuf, sizeof nbuf, "%ld", c.n); snprintf(sbuf, sizeof sbuf, "%ld", c.seed);
    snprintf(tbuf, sizeof tbuf, "%d", c.threads); snprintf(bbuf, sizeof bbuf, "%d", c.bins);
    snprintf(ebuf, sizeof ebuf, "%d", c.sbc_samples); snprintf(cbuf, sizeof cbuf, "%d", c.sbc_cases);
    snprintf(kbuf, sizeof kbuf, "%d", c.post_n); snprintf(pbuf, sizeof pbuf, "%d", c.n_map);

    /* 1 simulate */
    printf("\n[1/7] simulate\n");
    snprintf(p[0], sizeof p[0], "%s/theta.npy", data);
    snprintf(p[1], sizeof p[1], "%s/x.npy", data);
    if (c.resume && demo__exists(p[0]) && demo__exists(p[1])) printf("   (resume: %s exists)\n", data);
    else {
        if ((rc = demo__run("simulate", "simulate", cli_simulate, "-n", nbuf, "--seed", sbuf, "--out", data, "--bins", bbuf,
                            "--threads", tbuf, (const char *)NULL)) != CLI_OK) return rc;
        if (!demo__exists(p[0]) || !demo__exists(p[1])) {
            fprintf(stderr, "demo: FAILED at step 'simulate': %s or %s was not written\n", p[0], p[1]);
            return CLI_IO;
        }
    }
    /* 2 train */
    printf("\n[2/7] train (reduced encoder + flow)\n");
    snprintf(p[2], sizeof p[2], "%s/loss_encoder.csv", c.out);
    snprintf(p[3], sizeof p[3], "%s/loss_flow.csv", c.out);
    if (c.resume && demo__exists(model)) printf("   (resume: %s exists)\n", model);
    else if ((rc = demo__train(&c, data, model, p[2], p[3])) != CLI_OK) return rc;
    /* 3 held-out posterior; 4 MAP spectra and the encoder outputs for Fig. 1 */
    printf("\n[3/7] posterior of a held-out test spectrum\n");
    if ((rc = demo__extract(&c, data, model, c.out, &have_map)) != CLI_OK) {
        fprintf(stderr, "demo: FAILED at step 'posterior' (preparing the held-out spectrum)\n");
        return rc;
    }
    snprintf(p[4], sizeof p[4], "%s/heldout_x.npy", c.out);
    snprintf(p[5], sizeof p[5], "%s/posterior.npy", c.out);
    if ((rc = demo__run("posterior", "posterior", cli_posterior, "--model", model, "--x", p[4], "-n", kbuf, "--out", p[5],
                        "--seed", sbuf, (const char *)NULL)) != CLI_OK) return rc;
    printf("\n[4/7] MAP spectra of %d test cases: %s\n", c.n_map, have_map ? "done" : "not available");
    /* 5 SBC */
    printf("\n[5/7] simulation-based calibration\n");
    snprintf(p[6], sizeof p[6], "%s/sbc.json", c.out);
    if (c.resume && demo__exists(p[6])) printf("   (resume: %s exists)\n", p[6]);
    else if ((rc = demo__run("sbc", "sbc", cli_sbc, "--model", model, "--data", data, "--samples", ebuf, "--n-test", cbuf,
                             "--threads", tbuf, "--seed", sbuf, "--out", p[6], (const char *)NULL)) != CLI_OK) return rc;
    /* 6 figures */
    printf("\n[6/7] figures\n");
    demo__labels(PPD_NPARAM, labels, sizeof labels);
    snprintf(p[7], sizeof p[7], "%s/train_theta.npy", c.out);
    snprintf(p[8], sizeof p[8], "%s/enc_test.npy", c.out);
    snprintf(p[9], sizeof p[9], "%s/fig1_prior_vs_encoded.svg", c.out);
    if (demo__exists(p[8]) &&
        (rc = demo__run("figure 1", "plot", cli_plot, "prior-encoded", "--theta", p[7], "--enc", p[8], "--names", labels,
                        "--out", p[9], (const char *)NULL)) != CLI_OK) return rc;
    snprintf(p[10], sizeof p[10], "%s/heldout_theta.npy", c.out);
    snprintf(p[11], sizeof p[11], "%s/fig2_posterior.svg", c.out);
    if ((rc = demo__run("figure 2", "plot", cli_plot, "posterior", "--samples", p[5], "--truth", p[10], "--names", labels,
                        "--out", p[11], (const char *)NULL)) != CLI_OK) return rc;
    if (have_map) {
        char vp[4096], sp[4096], mp[4096], fp[4096];
        snprintf(vp, sizeof vp, "%s/v.npy", c.out);
        snprintf(sp, sizeof sp, "%s/sim_x.npy", c.out);
        snprintf(mp, sizeof mp, "%s/map_x.npy", c.out);
        snprintf(fp, sizeof fp, "%s/fig3_map_spectra.svg", c.out);
        if ((rc = demo__run("figure 3", "plot", cli_plot, "spectra", "--x", sp, "--xmap", mp, "--v", vp, "--cases", pbuf,
                            "--out", fp, (const char *)NULL)) != CLI_OK) return rc;
    }
    snprintf(p[12], sizeof p[12], "%s/fig4_sbc.svg", c.out);
    if ((rc = demo__run("figure 4", "plot", cli_plot, "sbc", "--sbc", p[6], "--names", labels, "--out", p[12],
                        (const char *)NULL)) != CLI_OK) return rc;
    /* Fig. 4b needs the histograms of this version's sbc.json (a resumed run may hold an older one) */
    snprintf(p[15], sizeof p[15], "%s/fig4b_data_averaged.svg", c.out);
    if (!demo__has_text(p[6], "\"dap_edges\"")) {
        remove(p[15]);   /* not a stale one from an earlier run */
        printf("   (fig4b skipped: %s predates the data-averaged posterior histograms; delete it to redo SBC)\n", p[6]);
    } else if ((rc = demo__run("figure 4b", "plot", cli_plot, "dap", "--sbc", p[6], "--names", labels, "--out", p[15],
                             (const char *)NULL)) != CLI_OK) return rc;
    snprintf(p[13], sizeof p[13], "%s/coverage.svg", c.out);
    if ((rc = demo__run("coverage figure", "plot", cli_plot, "coverage", "--sbc", p[6], "--names", labels, "--out", p[13],
                        (const char *)NULL)) != CLI_OK) return rc;
    if (demo__exists(p[2]) && demo__exists(p[3])) {
        snprintf(p[14], sizeof p[14], "%s/training_curves.svg", c.out);
        if ((rc = demo__run("training curves", "plot", cli_plot, "curves", "--log", p[2], "--log2", p[3], "--out", p[14],
                            (const char *)NULL)) != CLI_OK) return rc;
    }
    {
        static const char *const figs[] = { "fig1_prior_vs_encoded.svg", "fig2_posterior.svg", "fig3_map_spectra.svg",
                                             "fig4_sbc.svg", "fig4b_data_averaged.svg", "coverage.svg",
                                             "training_curves.svg" };
        int f, bad = 0, nt;
        for (f = 0; f < (int)(sizeof figs / sizeof figs[0]); f++) {
            char fp[4096];
            snprintf(fp, sizeof fp, "%s/%s", c.out, figs[f]);
            if (!demo__exists(fp)) continue;
            if (!demo__xml_ok(fp, &nt) || nt < 3) { fprintf(stderr, "demo: %s is not well-formed SVG with labels\n", fp); bad = 1; }
            else printf("   %s: well-formed XML, %d text labels\n", figs[f], nt);
        }
        if (bad) { fprintf(stderr, "demo: FAILED at step 'figures': malformed SVG\n"); return CLI_NUMERIC; }
    }
    /* 7 summary */
    printf("\n[7/7] summary\n");
    demo__posterior_summary(c.out);
    cli_sbc_summary(p[6]);
    printf("Figures (SVG) in %s/: fig1_prior_vs_encoded.svg fig2_posterior.svg%s fig4_sbc.svg%s coverage.svg%s\n", c.out,
           have_map ? " fig3_map_spectra.svg" : "", demo__exists(p[15]) ? " fig4b_data_averaged.svg" : "",
           demo__exists(p[2]) ? " training_curves.svg" : "");
    printf("Calibration data: %s; model: %s. Render check: tools/check_svg.sh %s\n", p[6], model, c.out);
    printf("demo wall time: %.1f s\n", cli_now() - t0);
    return CLI_OK;
}

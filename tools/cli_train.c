#include "cli.h"
#include <math.h>
/* ppdsbi train --data DIR --out MODEL: DIR/theta.npy (N x D), DIR/x.npy
   (N x L), optional DIR/meta.json (from `ppdsbi simulate`: names, units,
   prior box, velocity grid, stored in the model). Encoder + flow, or the
   flow alone on x with --no-encoder. */

/* Tiny readers for the flat arrays of meta.json ("key": [ ... ]). */
static const char *cli__json_key(const char *js, const char *key) {
    char pat[64];
    const char *p;
    snprintf(pat, sizeof pat, "\"%s\"", key);
    p = strstr(js, pat);
    if (!p) return NULL;
    p += strlen(pat);
    while (*p == ' ' || *p == ':' || *p == '\n' || *p == '\t' || *p == '\r') p++;
    return p;
}

static int cli__json_nums(const char *js, const char *key, double *out, int cap) {
    const char *p = cli__json_key(js, key);
    int n = 0;
    if (!p || *p != '[') return -1;
    p++;
    while (*p && *p != ']') {
        char *end;
        double v;
        while (*p == ' ' || *p == ',' || *p == '\n' || *p == '\t' || *p == '\r') p++;
        if (*p == ']') break;
        v = strtod(p, &end);
        if (end == p) return -1;
        if (n < cap) out[n] = v;
        n++;
        p = end;
    }
    return n;
}

static int cli__json_strs(const char *js, const char *key, char (*out)[48], int cap) {
    const char *p = cli__json_key(js, key);
    int n = 0;
    if (!p || *p != '[') return -1;
    p++;
    while (*p && *p != ']') {
        if (*p == '"') {
            const char *q = strchr(p + 1, '"');
            size_t len;
            if (!q) return -1;
            len = (size_t)(q - p - 1);
            if (n < cap) { if (len > 47) len = 47; memcpy(out[n], p + 1, len); out[n][len] = '\0'; }
            n++;
            p = q + 1;
        } else p++;
    }
    return n;
}

static int cli__parse_filters(const char *s, int *f) {
    return s && sscanf(s, "%d,%d,%d", &f[0], &f[1], &f[2]) == 3 && f[0] > 0 && f[1] > 0 && f[2] > 0 ? 0 : -1;
}

/* Long: a command's main reads as a script (options, checks, then the
   steps in order, each a library or helper call); the option table alone
   is a third of it. */
int cli_train(int argc, char **argv) {
    const char *data = NULL, *out = NULL, *filters = NULL;
    int epochs_enc = 0, threads = 1, no_enc = 0, max_flow = 0, batch = 0, rc = CLI_OK, paper_exact = 0;
    long seed = 0;
    double test_frac = 0.0;
    char path[4096];
    int hidden = 0, transforms = 0, lr_cos = 0, flow_val = 0;
    double lr = 0.0, ctx_noise = 0.0;
    int patience = 0, no_trunc = 0, resume = 0, stop_after = 0;
    const char *ckpt = NULL;
    ppd_array th, x;
    ppd_err e;
    ppd_sbi_desc sd;
    ppd_sbi_model m;
    ppd_sbi_report rep;
    ppd_dataset ds;
    cli_progress prog;
    char *meta = NULL;
    size_t meta_n = 0;
    char (*names)[48] = NULL, (*units)[48] = NULL;
    const char **np = NULL, **up = NULL;
    double *lo = NULL, *hi = NULL, *vg = NULL;
    float *vgf = NULL;
    double t0;
    int i, D, L;
    const cli_opt opts[] = {
        { "--data", CLI_STR, &data, "DIR with theta.npy (N x D) and x.npy (N x L) [required]" },
        { "--out", CLI_STR, &out, "model file to write [required]" },
        { "--epochs-encoder", CLI_INT, &epochs_enc, "encoder epochs (default 100)" },
        { "--seed", CLI_LONG, &seed, "seed for splits, init, shuffles (default 0)" },
        { "--threads", CLI_INT, &threads, "threads (default 1)" },
        { "--no-encoder", CLI_FLAG, &no_enc, "flow directly on x (low-dimensional x)" },
        { "--max-epochs-flow", CLI_INT, &max_flow, "cap on flow epochs (default: early stopping only)" },
        { "--batch", CLI_INT, &batch, "flow batch size (default 128)" },
        { "--filters", CLI_STR, &filters, "encoder conv filters F0,F1,F2 (default 128,256,512)" },
        { "--test-frac", CLI_DBL, &test_frac, "held-out test fraction (default 0.15; 0 keeps the default)" },
        { "--paper-exact", CLI_FLAG, &paper_exact, "nflows MADE layout (first feature context-free)" },
        { "--hidden", CLI_INT, &hidden, "flow hidden units per layer (default 80)" },
        { "--transforms", CLI_INT, &transforms, "flow MADE blocks (default 3)" },
        { "--lr", CLI_DBL, &lr, "flow Adam learning rate (default 5e-4)" },
        { "--lr-cosine", CLI_FLAG, &lr_cos, "cosine-decay the flow lr to 1% over --max-epochs-flow (not in sbi)" },
        { "--flow-on-encoder-val", CLI_FLAG, &flow_val, "train the flow only on spectra the encoder did not fit (see >>sbi)" },
        { "--ctx-noise", CLI_DBL, &ctx_noise, "jitter the flow's training contexts by N(0, (X sd)^2) against over-confidence (default 0: off)" },
        { "--patience", CLI_INT, &patience, "flow early-stopping patience in epochs (default 20)" },
        { "--no-truncate", CLI_FLAG, &no_trunc, "keep posterior samples outside the prior box (model truncate = -1; better-calibrated marginals near the prior edges; see >>sbi in ppdsbi.h)" },
        { "--checkpoint", CLI_STR, &ckpt, "write the training state here after every epoch (atomic; default: none)" },
        { "--resume", CLI_FLAG, &resume, "continue from --checkpoint if it exists (same data and options), bit-for-bit" },
        { "--stop-after-epochs", CLI_INT, &stop_after, "stop after N epochs of this run (exit 4; resume later)" },
        { NULL, CLI_STR, NULL, NULL }
    };
    if ((rc = cli_args("train", "train encoder + flow on DIR/theta.npy, DIR/x.npy; write one model file", argc, argv, opts)) != CLI_CONTINUE)
        return rc;
    rc = CLI_OK;
    if (!data || !out) {
        fprintf(stderr, "ppdsbi train: --data and --out are required\n");
        cli_usage("train", "train encoder + flow on DIR/theta.npy, DIR/x.npy; write one model file", opts);
        return CLI_USAGE;
    }
    if (hidden < 0 || hidden > 4096 || transforms < 0 || transforms > 64 || lr < 0 || lr > 1) {
        fprintf(stderr, "ppdsbi train: --hidden 1..4096, --transforms 1..64, --lr in (0, 1]\n");
        return CLI_USAGE;
    }
    if (threads < 1 || threads > 256 || epochs_enc < 0 || max_flow < 0 || batch < 0 || test_frac < 0 || test_frac >= 0.9) {
        fprintf(stderr, "ppdsbi train: --threads must be 1..256, epochs/batch >= 0, --test-frac in [0, 0.9)\n");
        return CLI_USAGE;
    }
    memset(&th, 0, sizeof th); memset(&x, 0, sizeof x);
    snprintf(path, sizeof path, "%s/theta.npy", data);
    if (ppd_npy_load(path, &th, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi train: %s: %s\n", path, e.msg); return cli_exit_for(e.status); }
    snprintf(path, sizeof path, "%s/x.npy", data);
    if (ppd_npy_load(path, &x, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi train: %s: %s\n", path, e.msg); ppd_array_free(&th, NULL); return cli_exit_for(e.status); }
    if (th.ndim < 1 || th.ndim > 2 || x.ndim < 1 || x.ndim > 2 || th.shape[0] != x.shape[0] || th.shape[0] > 2000000000u) {
        fprintf(stderr, "ppdsbi train: theta.npy must be (N, D) and x.npy (N, L) with the same N; got %d-d (%lu rows) and %d-d (%lu rows)\n",
                th.ndim, (unsigned long)th.shape[0], x.ndim, (unsigned long)x.shape[0]);
        rc = CLI_BAD_INPUT; goto done;
    }
    D = th.ndim == 2 ? (int)th.shape[1] : 1;
    L = x.ndim == 2 ? (int)x.shape[1] : 1;
    ds.n = (int)th.shape[0]; ds.d = D; ds.l = L; ds.theta = th.data; ds.x = x.data;
    memset(&sd, 0, sizeof sd);
    sd.seed = (uint64_t)seed;
    sd.n_threads = threads;
    sd.no_encoder = no_enc;
    sd.test_frac = (float)test_frac;
    sd.enc_train.epochs = epochs_enc;
    sd.flow_train.max_epochs = max_flow;
    sd.flow_train.batch = batch;
    sd.flow.paper_exact = paper_exact;
    sd.flow.n_hidden = hidden;
    sd.flow.n_transforms = transforms;
    sd.flow_train.lr = (float)lr;
    sd.flow_train.lr_cosine = lr_cos;
    sd.flow_rows = flow_val;
    sd.ctx_noise = (float)ctx_noise;
    if (no_trunc) sd.truncate = -1;
    sd.flow_train.patience = patience;
    if (resume && !ckpt) { fprintf(stderr, "ppdsbi train: --resume needs --checkpoint FILE\n"); rc = CLI_USAGE; goto done; }
    if (stop_after < 0) { fprintf(stderr, "ppdsbi train: --stop-after-epochs must be >= 0\n"); rc = CLI_USAGE; goto done; }
    sd.checkpoint = ckpt; sd.resume = resume; sd.stop_after_epochs = stop_after;
    if (lr_cos && max_flow == 0) { fprintf(stderr, "ppdsbi train: --lr-cosine needs --max-epochs-flow\n"); rc = CLI_USAGE; goto done; }
    if (filters && cli__parse_filters(filters, sd.enc.filters)) { fprintf(stderr, "ppdsbi train: --filters wants three positive integers like 32,64,128\n"); rc = CLI_USAGE; goto done; }
    /* meta.json from `ppdsbi simulate` */
    snprintf(path, sizeof path, "%s/meta.json", data);
    {
        FILE *fp = fopen(path, "rb");
        if (fp) {
            fclose(fp);
            if (ppd_io_read_file(path, (void **)&meta, &meta_n, NULL, &e) == PPD_OK) {
                char *mm = (char *)realloc(meta, meta_n + 1);
                if (mm) { meta = mm; meta[meta_n] = '\0'; }
            }
        }
    }
    if (meta) {
        int nn, nu, nl, nh, nv;
        names = (char (*)[48])calloc((size_t)D, 48); units = (char (*)[48])calloc((size_t)D, 48);
        np = (const char **)calloc((size_t)D, sizeof(char *)); up = (const char **)calloc((size_t)D, sizeof(char *));
        lo = (double *)calloc((size_t)D, sizeof(double)); hi = (double *)calloc((size_t)D, sizeof(double));
        vg = (double *)calloc((size_t)L, sizeof(double)); vgf = (float *)calloc((size_t)L, sizeof(float));
        if (!names || !units || !np || !up || !lo || !hi || !vg || !vgf) { fprintf(stderr, "ppdsbi train: out of memory\n"); rc = CLI_IO; goto done; }
        nn = cli__json_strs(meta, "names", names, D);
        nu = cli__json_strs(meta, "units", units, D);
        {   /* theta is in log10 for parameters whose scale is log10: say so in the unit */
            char (*sc)[48] = (char (*)[48])calloc((size_t)D, 48);
            if (sc && nu == D && cli__json_strs(meta, "scales", sc, D) == D)
                for (i = 0; i < D; i++)
                    if (!strcmp(sc[i], "log10")) {
                        char tmp[48];
                        snprintf(tmp, sizeof tmp, "log10 %.40s", units[i]);
                        memcpy(units[i], tmp, sizeof tmp);
                    }
            free(sc);
        }
        nl = cli__json_nums(meta, "lo", lo, D);
        nh = cli__json_nums(meta, "hi", hi, D);
        nv = cli__json_nums(meta, "velocity_kms", vg, L);
        for (i = 0; i < D; i++) { np[i] = names[i]; up[i] = units[i]; }
        if (nn == D) sd.names = np;
        if (nu == D) sd.units = up;
        if (nl == D && nh == D) { sd.lo = lo; sd.hi = hi; }
        if (nv == L) { for (i = 0; i < L; i++) vgf[i] = (float)vg[i]; sd.vgrid = vgf; }
        sd.meta = meta;
        fprintf(stderr, "ppdsbi train: %s: %s%s%s\n", path, nn == D ? "names " : "", nl == D && nh == D ? "prior box " : "",
                nv == L ? "velocity grid" : "");
    }
    sd.logger = cli_logger(&prog);
    fprintf(stderr, "ppdsbi train: %d rows, D = %d, L = %d, %s\n", ds.n, D, L, no_enc ? "flow on x (no encoder)" : "encoder + flow");
    t0 = cli_now();
    if (ppd_sbi_train(&m, &ds, &sd, &rep, &e) != PPD_OK) {
        fprintf(stderr, "\nppdsbi train: %s\n", e.msg);
        rc = cli_exit_for(e.status);
        goto done;
    }
    if (ppd_sbi_save(&m, out, &e) != PPD_OK) {
        fprintf(stderr, "ppdsbi train: %s\n", e.msg);
        rc = cli_exit_for(e.status);
        ppd_sbi_destroy(&m);
        goto done;
    }
    printf("rows %d (dropped %d non-finite), test held out %d, used %d\n", rep.n_rows, rep.n_dropped, rep.n_test, rep.n_used);
    if (m.has_encoder)
        printf("encoder: %d epochs, best %d, train loss %.4g, val loss %.4g\n", rep.enc_epochs, rep.enc_best_epoch, rep.enc_train_loss, rep.enc_val_loss);
    printf("flow: %d epochs, best %d, val log q %.4f\n", rep.flow_epochs, rep.flow_best_epoch, rep.flow_best_val);
    printf("wrote %s (%.1f s)\n", out, cli_now() - t0);
    ppd_sbi_destroy(&m);
done:
    ppd_array_free(&th, NULL); ppd_array_free(&x, NULL);
    free(meta); free(names); free(units); free(np); free(up); free(lo); free(hi); free(vg); free(vgf);
    return rc;
}

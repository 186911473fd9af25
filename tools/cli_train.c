#include "cli.h"
#include <math.h>
#define CLI__STR1(x) #x
#define CLI__STR(x) CLI__STR1(x)   /* a default in the help text */
/* ppdsbi train --data DIR --out MODEL: DIR/theta.npy (N x D), DIR/x.npy
   (N x L), optional DIR/meta.json (from `ppdsbi simulate`: names, units,
   prior, velocity grid, stored in the model). Encoder + flow, or the
   flow alone on x with --no-encoder. The prior must be declared (meta.json
   "prior"/"lo"/"hi" or --prior); it is never guessed from the data. */

static const char cli__train_format[] =
    "Dataset format (DIR):\n"
    "  theta.npy  float32 (N, D): the simulated parameters (in the coordinates the prior is declared in)\n"
    "  x.npy      float32 (N, L): the simulated data (spectra)\n"
    "  meta.json  optional; every key optional, but a key that is present must be well formed\n"
    "             (an array of length D, or L for velocity_kms), else train stops with exit 2:\n"
    "    \"names\": [D strings], \"units\": [D strings], \"scales\": [D strings, \"log10\" marks log10 units]\n"
    "    \"prior\": one family for all or [D families]: \"box\" (uniform on [lo, hi]), \"logbox\" (log-uniform on\n"
    "             [lo, hi], lo > 0), \"positive\" (> 0), \"gaussian\", \"unbounded\"; default \"box\" if lo/hi are given\n"
    "    \"lo\", \"hi\": [D numbers], the box of box/logbox parameters (ignored by the others)\n"
    "    \"velocity_kms\": [L numbers], the x grid\n"
    "  example: {\"names\": [\"a\", \"b\"], \"prior\": [\"box\", \"gaussian\"], \"lo\": [0, 0], \"hi\": [1, 0]}\n"
    "Prior (required: from meta.json or --prior; --prior wins): the flow works in the prior's unconstrained\n"
    "  space (logit of each box, log of a positive parameter), so posterior samples never leave the support.\n"
    "  Every training theta must lie inside the declared prior (exit 2 otherwise).\n"
    "  --prior box:LO1,HI1,...,LOD,HID   (or box:LO,HI for all D)   --prior logbox:...   --prior gaussian\n"
    "  --prior positive   --prior none (unbounded)   per parameter: --prior 'box:0,1;gaussian;positive'\n"
    "--test-frac F: fraction held out for SBC (default 0.15); 0 = none, train on every row.\n"
    "Your own data (--embed, instead of the encoder): the flow's context is e(x), a small network trained\n"
    "  together with the flow (maximum likelihood; the sbi package's embedding_net):\n"
    "  --embed mlp:64,64     x (standardised per value) -> Linear 64 -> ELU -> Linear 64 -> ELU -> Linear OUT\n"
    "  --embed cnn:8,16      x as a 1-D signal -> [conv k=5, 8 channels -> ELU -> max-pool 2] -> [16 ...] -> Linear OUT\n"
    "  append :OUT to set the context size (default 2 D), e.g. mlp:64,64:6; up to 8 layers of width 1..4096.\n"
    "  Use it when x is long or holds many uninformative values; short, informative x can be the context as it is\n"
    "  (--no-encoder alone). --checkpoint/--resume work as without it; not with --ctx-noise or --flow-on-encoder-val.\n";

/* ---- strict JSON syntax check (RFC 8259 grammar, no semantics) ---- */
static const char *cli__js_ws(const char *p) { while (*p == ' ' || *p == '\t' || *p == '\n' || *p == '\r') p++; return p; }
static const char *cli__js_value(const char *p, int depth);
static const char *cli__js_string(const char *p) {
    if (*p != '"') return NULL;
    for (p++; *p && *p != '"'; p++) {
        if ((unsigned char)*p < 0x20) return NULL;
        if (*p == '\\') { p++; if (!*p || !strchr("\"\\/bfnrtu", *p)) return NULL; }
    }
    return *p == '"' ? p + 1 : NULL;
}
static const char *cli__js_value(const char *p, int depth) {
    p = cli__js_ws(p);
    if (depth > 64) return NULL;
    if (*p == '{' || *p == '[') {
        char close = *p == '{' ? '}' : ']';
        int obj = *p == '{';
        p = cli__js_ws(p + 1);
        if (*p == close) return p + 1;
        for (;;) {
            if (obj) {
                if (!(p = cli__js_string(cli__js_ws(p)))) return NULL;
                p = cli__js_ws(p);
                if (*p++ != ':') return NULL;
            }
            if (!(p = cli__js_value(p, depth + 1))) return NULL;
            p = cli__js_ws(p);
            if (*p == close) return p + 1;
            if (*p++ != ',') return NULL;
        }
    }
    if (*p == '"') return cli__js_string(p);
    if (!strncmp(p, "true", 4)) return p + 4;
    if (!strncmp(p, "false", 5)) return p + 5;
    if (!strncmp(p, "null", 4)) return p + 4;
    if (*p == '-' || (*p >= '0' && *p <= '9')) { char *e; strtod(p, &e); return e > p ? e : NULL; }
    return NULL;
}
/* 0 if js is exactly one well-formed JSON value */
static int cli__json_check(const char *js) {
    const char *e = cli__js_value(js, 0);
    return e && !*cli__js_ws(e) ? 0 : -1;
}

static int cli__prior_kind(const char *s, size_t n) {
    static const char *const nm[] = { "unbounded", "box", "logbox", "positive", "gaussian", "none" };
    int k;
    for (k = 0; k < 6; k++) if (strlen(nm[k]) == n && !strncmp(s, nm[k], n)) return k == 5 ? PPD_PRIOR_UNBOUNDED : k;
    return -1;
}

/* --prior SPEC -> kind (D), lo/hi (D). 0 ok, else writes the reason. */
static int cli__parse_prior(const char *spec, int D, int *kind, double *lo, double *hi, char *why, size_t cap) {
    const char *p = spec;
    int item = 0, nitems = 1, j;
    const char *q;
    for (q = spec; *q; q++) nitems += *q == ';';
    if (nitems != 1 && nitems != D) { snprintf(why, cap, "%d ';'-separated items for D = %d parameters (want 1 or %d)", nitems, D, D); return -1; }
    while (item < nitems) {
        const char *end = strchr(p, ';'), *colon;
        size_t len = end ? (size_t)(end - p) : strlen(p), kl;
        double v[2 * 4096 + 1];
        int nv = 0, k;
        colon = memchr(p, ':', len);
        kl = colon ? (size_t)(colon - p) : len;
        k = cli__prior_kind(p, kl);
        if (k < 0) { snprintf(why, cap, "unknown prior family '%.*s' (box, logbox, positive, gaussian, none)", (int)kl, p); return -1; }
        if (colon) {
            const char *c = colon + 1, *stop = p + len;
            while (c < stop) {
                char *e;
                if (nv >= 2 * 4096) { snprintf(why, cap, "too many numbers"); return -1; }
                v[nv] = strtod(c, &e);
                if (e == c || e > stop || !isfinite(v[nv])) { snprintf(why, cap, "bad number in '%.*s'", (int)len, p); return -1; }
                nv++;
                c = e;
                if (c < stop && *c == ',') c++;
                else if (c < stop) { snprintf(why, cap, "bad separator in '%.*s'", (int)len, p); return -1; }
            }
        }
        if (k == PPD_PRIOR_BOX || k == PPD_PRIOR_LOGBOX) {
            int per = nitems == 1 && nv == 2 * D;
            if (!(nv == 2 || per)) { snprintf(why, cap, "%s wants LO,HI%s; got %d numbers", ppd_prior_kind_name(k), nitems == 1 ? " or D pairs" : "", nv); return -1; }
            for (j = 0; j < D; j++) {
                if (nitems != 1 && j != item) continue;
                kind[j] = k; lo[j] = per ? v[2 * j] : v[0]; hi[j] = per ? v[2 * j + 1] : v[1];
            }
        } else {
            if (nv) { snprintf(why, cap, "%s takes no numbers", ppd_prior_kind_name(k)); return -1; }
            for (j = 0; j < D; j++) if (nitems == 1 || j == item) { kind[j] = k; lo[j] = hi[j] = 0.0; }
        }
        item++;
        p = end ? end + 1 : p + len;
    }
    return 0;
}

/* Tiny readers for the flat arrays of meta.json ("key": [ ... ]). */
/* the library's reader of a flat number array (-1: absent or malformed) */
static int cli__json_nums(const char *js, const char *key, double *out, int cap) {
    int n = -1;
    (void)ppd_io_json_nums(js, key, out, cap, &n, NULL);
    return n;
}

static int cli__json_strs(const char *js, const char *key, char (*out)[48], int cap) {
    const char *p = ppd_io_json_find(js, key);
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
    const char *data = NULL, *out = NULL, *filters = NULL, *prior = NULL, *embed = NULL, *flow_kind = NULL;
    int epochs_enc = 0, threads = 1, no_enc = 0, max_flow = 0, batch = 0, rc = CLI_OK, paper_exact = 0;
    long seed = 0;
    double test_frac = -12345.0;   /* unset */
    char path[4096];
    int truncate = 0, no_transform = 0;
    int *kinds = NULL;
    int hidden = 0, transforms = 0, lr_cos = 0, flow_val = 0, bins = 0;
    double lr = 0.0, ctx_noise = 0.0;
    int patience = 0, no_trunc = 0, resume = 0, stop_after = 0, ensemble = 0;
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
        { "--embed", CLI_STR, &embed, "mlp:W1,W2,..[:OUT] | cnn:C1,C2,..[:OUT]: an embedding net of x trained with the flow (no encoder; see below)" },
        { "--max-epochs-flow", CLI_INT, &max_flow, "cap on flow epochs (default: early stopping only)" },
        { "--batch", CLI_INT, &batch, "flow batch size (default 128)" },
        { "--filters", CLI_STR, &filters, "encoder conv filters F0,F1,F2 (default 128,256,512)" },
        { "--test-frac", CLI_DBL, &test_frac, "held-out test fraction (default 0.15; 0: none, train on all rows)" },
        { "--paper-exact", CLI_FLAG, &paper_exact, "nflows MADE layout (first feature context-free)" },
        { "--hidden", CLI_INT, &hidden, "flow hidden units per layer (default 80)" },
        { "--transforms", CLI_INT, &transforms, "flow MADE blocks (default " CLI__STR(PPD_SBI_DEFAULT_TRANSFORMS) ")" },
        { "--flow", CLI_STR, &flow_kind, "nsf (rational-quadratic spline blocks, Durkan et al. 2019; the default) | maf (affine MADE blocks, the paper's)" },
        { "--bins", CLI_INT, &bins, "nsf spline bins 2..64 (default 10)" },
        { "--lr", CLI_DBL, &lr, "flow Adam learning rate (default 5e-4)" },
        { "--lr-cosine", CLI_FLAG, &lr_cos, "cosine-decay the flow lr to 1% over --max-epochs-flow (not in sbi)" },
        { "--flow-on-encoder-val", CLI_FLAG, &flow_val, "train the flow only on spectra the encoder did not fit (see >>sbi)" },
        { "--ctx-noise", CLI_DBL, &ctx_noise, "jitter the flow's training contexts by N(0, (X sd)^2) against over-confidence (default 0: off)" },
        { "--patience", CLI_INT, &patience, "flow early-stopping patience in epochs (default 20)" },
        { "--ensemble", CLI_INT, &ensemble, "K independently initialised flows mixed with equal weights (0: the default, "
                                            CLI__STR(PPD_SBI_DEFAULT_FLOWS) "; at most " CLI__STR(PPD_SBI_MAX_FLOWS) "; trained in parallel over --threads)" },
        { "--no-truncate", CLI_FLAG, &no_trunc, "(the default; kept for old scripts) never reject posterior samples" },
        { "--checkpoint", CLI_STR, &ckpt, "write the training state here after every epoch (atomic; default: none)" },
        { "--resume", CLI_FLAG, &resume, "continue from --checkpoint if it exists (same data and options), bit-for-bit" },
        { "--stop-after-epochs", CLI_INT, &stop_after, "stop after N epochs of this run (exit 4; resume later)" },
        { "--prior", CLI_STR, &prior, "the prior (see below): box:LO1,HI1,...|logbox:...|positive|gaussian|none, or ';'-separated per parameter; default: meta.json" },
        { "--truncate", CLI_FLAG, &truncate, "reject posterior samples outside the prior box (only useful with --no-transform)" },
        { "--no-transform", CLI_FLAG, &no_transform, "flow on raw theta, not the prior's unconstrained space (samples may leave the box)" },
        { NULL, CLI_STR, NULL, NULL }
    };
    if ((rc = cli_args("train", "train encoder + flow on DIR/theta.npy, DIR/x.npy; write one model file", argc, argv, opts)) != CLI_CONTINUE) {
        for (i = 0; rc == CLI_OK && i < argc; i++)
            if (!strcmp(argv[i], "--help") || !strcmp(argv[i], "-h")) { fputs(cli__train_format, stdout); break; }
        return rc;
    }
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
    if (flow_kind && strcmp(flow_kind, "maf") && strcmp(flow_kind, "nsf")) {
        fprintf(stderr, "ppdsbi train: --flow wants maf or nsf, not '%s'\n", flow_kind);
        return CLI_USAGE;
    }
    if (bins != 0 && (bins < 2 || bins > 64 || (flow_kind && strcmp(flow_kind, "nsf")))) {
        fprintf(stderr, "ppdsbi train: --bins wants 2..64 and --flow nsf\n");
        return CLI_USAGE;
    }
    if (threads < 1 || threads > 256 || epochs_enc < 0 || max_flow < 0 || batch < 0 ||
        (test_frac != -12345.0 && (test_frac < 0 || test_frac >= 0.9))) {
        fprintf(stderr, "ppdsbi train: --threads must be 1..256, epochs/batch >= 0, --test-frac in [0, 0.9)\n");
        return CLI_USAGE;
    }
    if (ensemble < 0 || ensemble > PPD_SBI_MAX_FLOWS || (embed && ensemble > 1)) {
        fprintf(stderr, "ppdsbi train: --ensemble %d: want 0 (the default, %d) .. %d flows (at most 1 with --embed)\n", ensemble,
                PPD_SBI_DEFAULT_FLOWS, PPD_SBI_MAX_FLOWS);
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
    /* library: 0 -> 0.15, < 0 -> none; CLI: unset -> 0.15, 0 -> none */
    sd.test_frac = test_frac == -12345.0 ? 0.0f : (test_frac == 0.0 ? -1.0f : (float)test_frac);
    sd.enc_train.epochs = epochs_enc;
    sd.flow_train.max_epochs = max_flow;
    sd.flow_train.batch = batch;
    sd.flow.paper_exact = paper_exact;
    sd.flow.n_hidden = hidden;
    sd.flow.n_transforms = transforms;
    sd.flow_kind = !flow_kind ? 0 : !strcmp(flow_kind, "nsf") ? PPD_SBI_FLOW_NSF : PPD_SBI_FLOW_MAF;
    sd.flow.n_bins = bins;
    sd.flow_train.lr = (float)lr;
    sd.flow_train.lr_cosine = lr_cos;
    sd.flow_rows = flow_val;
    sd.ctx_noise = (float)ctx_noise;
    if (no_trunc) sd.truncate = -1;
    if (truncate) sd.truncate = 1;
    if (no_transform) sd.prior_transform = -1;
    if (truncate && no_trunc) { fprintf(stderr, "ppdsbi train: --truncate and --no-truncate contradict each other\n"); rc = CLI_USAGE; goto done; }
    sd.flow_train.patience = patience;
    sd.n_flows = ensemble;
    if (resume && !ckpt) { fprintf(stderr, "ppdsbi train: --resume needs --checkpoint FILE\n"); rc = CLI_USAGE; goto done; }
    if (stop_after < 0) { fprintf(stderr, "ppdsbi train: --stop-after-epochs must be >= 0\n"); rc = CLI_USAGE; goto done; }
    sd.checkpoint = ckpt; sd.resume = resume; sd.stop_after_epochs = stop_after;
    if (lr_cos && max_flow == 0) { fprintf(stderr, "ppdsbi train: --lr-cosine needs --max-epochs-flow\n"); rc = CLI_USAGE; goto done; }
    if (embed) {
        if (ppd_emb_parse(embed, &sd.embed, &e) != PPD_OK) { fprintf(stderr, "ppdsbi train: --embed: %s (see ppdsbi train --help)\n", e.msg); rc = CLI_USAGE; goto done; }
        sd.no_encoder = 1;
    }
    if (filters && cli__parse_filters(filters, sd.enc.filters)) { fprintf(stderr, "ppdsbi train: --filters wants three positive integers like 32,64,128\n"); rc = CLI_USAGE; goto done; }
    /* meta.json from `ppdsbi simulate` */
    snprintf(path, sizeof path, "%s/meta.json", data);
    {
        FILE *fp = fopen(path, "rb");
        if (fp) {
            fclose(fp);
            if (ppd_io_read_file(path, (void **)&meta, &meta_n, NULL, &e) != PPD_OK) {
                fprintf(stderr, "ppdsbi train: %s: %s\n", path, e.msg); rc = cli_exit_for(e.status); goto done;
            } else {
                char *mm = (char *)realloc(meta, meta_n + 1);
                if (!mm) { fprintf(stderr, "ppdsbi train: out of memory\n"); rc = CLI_IO; goto done; }
                meta = mm; meta[meta_n] = '\0';
                if (strlen(meta) != meta_n || cli__json_check(meta) != 0) {
                    fprintf(stderr, "ppdsbi train: %s is not well-formed JSON (see ppdsbi train --help for the format)\n", path);
                    rc = CLI_BAD_INPUT; goto done;
                }
            }
        }
    }
    kinds = (int *)calloc((size_t)D, sizeof(int));
    lo = (double *)calloc((size_t)D, sizeof(double)); hi = (double *)calloc((size_t)D, sizeof(double));
    if (!kinds || !lo || !hi) { fprintf(stderr, "ppdsbi train: out of memory\n"); rc = CLI_IO; goto done; }
    if (meta) {
        int nn, nu, nl, nh, nv;
        names = (char (*)[48])calloc((size_t)D, 48); units = (char (*)[48])calloc((size_t)D, 48);
        np = (const char **)calloc((size_t)D, sizeof(char *)); up = (const char **)calloc((size_t)D, sizeof(char *));
        int npk;
        char (*pk)[48] = NULL;
        vg = (double *)calloc((size_t)L, sizeof(double)); vgf = (float *)calloc((size_t)L, sizeof(float));
        pk = (char (*)[48])calloc((size_t)D, 48);
        if (!names || !units || !np || !up || !vg || !vgf || !pk) { free(pk); fprintf(stderr, "ppdsbi train: out of memory\n"); rc = CLI_IO; goto done; }
        nn = cli__json_strs(meta, "names", names, D);
        nu = cli__json_strs(meta, "units", units, D);
        nl = cli__json_nums(meta, "lo", lo, D);
        nh = cli__json_nums(meta, "hi", hi, D);
        nv = cli__json_nums(meta, "velocity_kms", vg, L);
        npk = cli__json_strs(meta, "prior", pk, D);
        if (npk < 0 && ppd_io_json_find(meta, "prior") && *ppd_io_json_find(meta, "prior") == '"') {
            /* one family for all parameters */
            const char *q0 = ppd_io_json_find(meta, "prior") + 1, *q1 = strchr(q0, '"');
            int k = q1 ? cli__prior_kind(q0, (size_t)(q1 - q0)) : -1;
            if (k < 0) { fprintf(stderr, "ppdsbi train: %s: \"prior\": unknown family (box, logbox, positive, gaussian, unbounded)\n", path); free(pk); rc = CLI_BAD_INPUT; goto done; }
            for (i = 0; i < D; i++) kinds[i] = k;
            npk = D;
        } else if (npk == D) {
            for (i = 0; i < D; i++) {
                int k = cli__prior_kind(pk[i], strlen(pk[i]));
                if (k < 0) { fprintf(stderr, "ppdsbi train: %s: \"prior\"[%d] = \"%s\": unknown family (box, logbox, positive, gaussian, unbounded)\n", path, i, pk[i]); free(pk); rc = CLI_BAD_INPUT; goto done; }
                kinds[i] = k;
            }
        }
        free(pk);
        {   /* a key that is present must be well formed */
            static const char *const keys[6] = { "names", "units", "lo", "hi", "velocity_kms", "prior" };
            int got[6], want[6], q;
            got[0] = nn; got[1] = nu; got[2] = nl; got[3] = nh; got[4] = nv; got[5] = npk;
            want[0] = want[1] = want[2] = want[3] = want[5] = D; want[4] = L;
            for (q = 0; q < 6; q++)
                if (ppd_io_json_find(meta, keys[q]) && got[q] != want[q]) {
                    if (got[q] < 0) fprintf(stderr, "ppdsbi train: %s: \"%s\" is not an array of %s\n", path, keys[q], q == 2 || q == 3 || q == 4 ? "numbers" : "strings");
                    else fprintf(stderr, "ppdsbi train: %s: \"%s\" has %d entries, the data have %s = %d\n", path, keys[q], got[q], q == 4 ? "L" : "D", want[q]);
                    rc = CLI_BAD_INPUT; goto done;
                }
            if ((nl == D) != (nh == D)) { fprintf(stderr, "ppdsbi train: %s: give both \"lo\" and \"hi\" or neither\n", path); rc = CLI_BAD_INPUT; goto done; }
        }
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
        for (i = 0; i < D; i++) { np[i] = names[i]; up[i] = units[i]; }
        if ((rc = cli_obs_check_dataset("train", meta, path, D, L, nn == D ? np : NULL)) != CLI_OK) goto done;   /* grid / LSF */
        if (nn == D) sd.names = np;
        if (nu == D) sd.units = up;
        if (nl == D && nh == D) { sd.lo = lo; sd.hi = hi; }
        if (npk == D) sd.prior_kind = kinds;
        else if (nl == D) { for (i = 0; i < D; i++) kinds[i] = PPD_PRIOR_BOX; sd.prior_kind = kinds; }
        if (nv == L) { for (i = 0; i < L; i++) vgf[i] = (float)vg[i]; sd.vgrid = vgf; }
        sd.meta = meta;
        fprintf(stderr, "ppdsbi train: %s: %s%s%s\n", path, nn == D ? "names " : "", sd.prior_kind ? "prior " : "",
                nv == L ? "velocity grid" : "");
    }
    if (prior) {
        char why[256];
        if (cli__parse_prior(prior, D, kinds, lo, hi, why, sizeof why)) {
            fprintf(stderr, "ppdsbi train: --prior %s: %s\n", prior, why); rc = CLI_USAGE; goto done;
        }
        sd.prior_kind = kinds; sd.lo = lo; sd.hi = hi;
    }
    if (!sd.prior_kind) {
        fprintf(stderr, "ppdsbi train: no prior declared: add \"prior\" (and \"lo\"/\"hi\") to %s/meta.json or pass --prior "
                        "(box:LO,HI,...|logbox:...|positive|gaussian|none; see ppdsbi train --help)\n", data);
        rc = CLI_BAD_INPUT; goto done;
    }
    {
        int nb = 0;
        for (i = 0; i < D; i++) nb += kinds[i] == PPD_PRIOR_BOX || kinds[i] == PPD_PRIOR_LOGBOX;
        if (!nb) { sd.lo = NULL; sd.hi = NULL; }
        else if (!sd.lo) { fprintf(stderr, "ppdsbi train: %d box/logbox parameters but no \"lo\"/\"hi\"\n", nb); rc = CLI_BAD_INPUT; goto done; }
    }
    sd.logger = cli_logger(&prog);
    fprintf(stderr, "ppdsbi train: %d rows, D = %d, L = %d, %s\n", ds.n, D, L,
            embed ? "flow on an embedding net of x (trained together)" : no_enc ? "flow on x (no encoder)" : "encoder + flow");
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
    if (m.has_embed)
        printf("embedding: %s, %lu parameters, context %d\n", embed, (unsigned long)m.emb.n_params, m.c);
    if (m.n_flows > 1)
        printf("flow: ensemble of %d %s flows; member 0 %d epochs, best %d; val log q %.4f (mean of the members)\n", m.n_flows,
               m.flow.kind == PPD_FLOW_NSF ? "nsf" : "maf", rep.flow_epochs, rep.flow_best_epoch, rep.flow_best_val);
    else printf("flow: %s, %d epochs, best %d, val log q %.4f\n", m.flow.kind == PPD_FLOW_NSF ? "nsf" : "maf",
                rep.flow_epochs, rep.flow_best_epoch, rep.flow_best_val);
    printf("wrote %s (%.1f s)\n", out, cli_now() - t0);
    ppd_sbi_destroy(&m);
done:
    ppd_array_free(&th, NULL); ppd_array_free(&x, NULL);
    free(meta); free(names); free(units); free(np); free(up); free(lo); free(hi); free(vg); free(vgf); free(kinds);
    return rc;
}

/* ppdsbi - the command-line front end of ppdsbi.h.
   Usage: ppdsbi <command> [options];  ppdsbi help  lists the commands. */
#include "cli.h"
#include <time.h>
#include <errno.h>
#include <math.h>
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"

int cli_exit_for(ppd_status s) {
    switch (s) {
    case PPD_OK: return CLI_OK;
    case PPD_ERR_INVALID_ARG: case PPD_ERR_SHAPE: case PPD_ERR_OUT_OF_PRIOR:
    case PPD_ERR_FORMAT: case PPD_ERR_VERSION: case PPD_ERR_CHECKSUM: case PPD_ERR_UNSUPPORTED:
        return CLI_BAD_INPUT;
    case PPD_ERR_IO: case PPD_ERR_OUT_OF_MEMORY: return CLI_IO;
    default: return CLI_NUMERIC;
    }
}

int cli_parse(int argc, char **argv, const cli_opt *opts, char *err, size_t errcap) {
    int i;
    for (i = 0; i < argc; i++) {
        const cli_opt *o;
        const char *a = argv[i], *v;
        char *end;
        for (o = opts; o->name; o++) if (!strcmp(o->name, a)) break;
        if (!o->name && (!strcmp(a, "--help") || !strcmp(a, "-h"))) { snprintf(err, errcap, "help"); return CLI_HELP; }
        if (!o->name) { snprintf(err, errcap, "unknown option '%s'", a); return CLI_USAGE; }
        if (o->type == CLI_FLAG) { *(int *)o->dest = 1; continue; }
        if (i + 1 >= argc) { snprintf(err, errcap, "option %s needs a value", a); return CLI_USAGE; }
        v = argv[++i];
        errno = 0;
        switch (o->type) {
        case CLI_STR: *(const char **)o->dest = v; break;
        case CLI_INT: case CLI_LONG: {
            long x = strtol(v, &end, 10);
            if (end == v || *end || errno || (o->type == CLI_INT && (x > 2147483647L || x < -2147483647L))) {
                snprintf(err, errcap, "option %s: '%s' is not an integer", a, v); return CLI_USAGE;
            }
            if (o->type == CLI_INT) *(int *)o->dest = (int)x; else *(long *)o->dest = x;
            break; }
        case CLI_DBL: {
            double x = strtod(v, &end);
            if (end == v || *end || errno || !isfinite(x)) {
                snprintf(err, errcap, "option %s: '%s' is not a finite number", a, v); return CLI_USAGE;
            }
            *(double *)o->dest = x;
            break; }
        default: break;
        }
    }
    return CLI_OK;
}

int cli_split_list(const char *s, char *buf, size_t cap, const char **out, int max) {
    int n = 0;
    char *p;
    if (!s) return 0;
    snprintf(buf, cap, "%s", s);
    p = buf;
    while (*p && n < max) {
        out[n++] = p;
        while (*p && *p != ',') p++;
        if (*p == ',') *p++ = '\0';
    }
    return n;
}

int cli_check_spectra(const char *cmd, const char *path, const ppd_array *x, int M, int L) {
    size_t i, n = (size_t)M * (size_t)L;
    if (M < 1 || L < 1) {
        fprintf(stderr, "ppdsbi %s: %s holds no spectra (%d x %d)\n", cmd, path, M, L);
        return CLI_BAD_INPUT;
    }
    for (i = 0; i < n; i++)
        if (!isfinite(x->data[i])) {
            fprintf(stderr, "ppdsbi %s: %s: spectrum %lu bin %lu is %g (NaN/Inf); mask or interpolate it first\n",
                    cmd, path, (unsigned long)(i / (size_t)L), (unsigned long)(i % (size_t)L), (double)x->data[i]);
            return CLI_BAD_INPUT;
        }
    return CLI_OK;
}

static void cli__usage_to(FILE *f, const char *cmd, const char *summary, const cli_opt *opts) {
    const cli_opt *o;
    int has_help = 0;
    fprintf(f, "usage: ppdsbi %s [options]\n  %s\n", cmd, summary);
    for (o = opts; o->name; o++) {
        fprintf(f, "  %-18s %s\n", o->name, o->help ? o->help : "");
        if (!strcmp(o->name, "--help")) has_help = 1;
    }
    if (!has_help) fprintf(f, "  %-18s %s\n", "--help", "this text");
}

void cli_usage(const char *cmd, const char *summary, const cli_opt *opts) { cli__usage_to(stderr, cmd, summary, opts); }

int cli_args(const char *cmd, const char *summary, int argc, char **argv, const cli_opt *opts) {
    char err[256];
    int rc = cli_parse(argc, argv, opts, err, sizeof err);
    if (rc == CLI_HELP) { cli__usage_to(stdout, cmd, summary, opts); return CLI_OK; }
    if (rc != CLI_OK) {
        fprintf(stderr, "ppdsbi %s: %s\n", cmd, err);
        cli_usage(cmd, summary, opts);
        return CLI_USAGE;
    }
    return CLI_CONTINUE;
}

double cli_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void cli__progress(void *user, const char *what, long done, long total, const char *info) {
    cli_progress *p = (cli_progress *)user;
    double now = cli_now(), dt, rate, eta;
    int k;
    for (k = 0; k < 4; k++)
        if (p->slot[k].what && !strcmp(p->slot[k].what, what)) break;
    if (k == 4) { k = p->next; p->next = (p->next + 1) % 4; p->slot[k].what = NULL; }
    /* a new task, or a restart of it (done went back): time from here, and
       count only the work done since (so a resumed run's rate is right) */
    if (!p->slot[k].what || done < p->slot[k].last_done) {
        p->slot[k].what = what; p->slot[k].t0 = now; p->slot[k].done0 = done;
    }
    p->slot[k].last_done = done;
    dt = now - p->slot[k].t0;
    rate = dt > 0 ? (double)(done - p->slot[k].done0) / dt : 0.0;
    eta = rate > 0 && total > done ? (double)(total - done) / rate : 0.0;
    if (p->open_line && p->open_line != k + 1) fprintf(stderr, "\n");   /* keep the other task's last line */
    fprintf(stderr, "\r%s %ld/%ld  %.2f/s  ETA %.0fs  %s\033[K", what, done, total, rate, eta, info ? info : "");
    p->open_line = k + 1;
    if (done >= total) { fprintf(stderr, "\n"); p->open_line = 0; }
    fflush(stderr);
}

ppd_logger cli_logger(cli_progress *state) {
    ppd_logger lg;
    memset(state, 0, sizeof *state);
    lg.fn = ppd_log_stderr;
    lg.progress = cli__progress;
    lg.user = state;
    return lg;
}

typedef struct { const char *name; int (*fn)(int, char **); const char *help; } cli_cmd;
static const cli_cmd cmds[] = {
    { "wind",      cli_wind,      "solve one magnetothermal wind field line, write CSV" },
    { "simulate",  cli_simulate,  "draw parameters from the prior and simulate spectra (theta.npy, x.npy)" },
    { "train",     cli_train,     "train encoder + flow on a dataset directory, write a model file" },
    { "posterior", cli_posterior, "sample the posterior for one or more spectra" },
    { "map",       cli_map,       "maximum a posteriori parameters for a spectrum" },
    { "sbc",       cli_sbc,       "simulation-based calibration on a test set" },
    { "plot",      cli_plot,      "draw SVG figures" },
    { "demo",      cli_demo,      "the whole pipeline at demo size" },
    { "observe",   cli_observe,   "reduce an observed spectrum (text/CSV/.npy) onto a model's grid" },
    { "ppc",       cli_ppc,       "posterior predictive check of an observed spectrum (SVG + JSON)" },
    { "mcmc",      cli_mcmc,      "exact posterior of a spectrum by MCMC (simulator + Gaussian noise)" },
    { "c2st",      cli_c2st,      "classifier two-sample test between two sample sets" },
    { NULL, NULL, NULL }
};

int main(int argc, char **argv) {
    const cli_cmd *c;
    if (argc < 2 || !strcmp(argv[1], "help") || !strcmp(argv[1], "--help") || !strcmp(argv[1], "-h")) {
        fprintf(stderr, "ppdsbi %s - SBI for disk-wind forbidden-line spectra\nusage: ppdsbi <command> [options]\n",
                ppd_version_string());
        for (c = cmds; c->name; c++) fprintf(stderr, "  %-10s %s\n", c->name, c->help);
        fprintf(stderr, "exit codes: 0 ok, 1 usage, 2 bad input, 3 I/O, 4 numerical failure\n");
        return argc < 2 ? CLI_USAGE : CLI_OK;
    }
    if (!strcmp(argv[1], "--version")) { printf("%s\n", ppd_version_string()); return CLI_OK; }
    for (c = cmds; c->name; c++)
        if (!strcmp(c->name, argv[1])) return c->fn(argc - 2, argv + 2);
    fprintf(stderr, "ppdsbi: unknown command '%s' (try 'ppdsbi help')\n", argv[1]);
    return CLI_USAGE;
}

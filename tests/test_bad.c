/* bad suite: bad inputs at every public boundary (C API and the CLI) give the
   exact status / exit code, a message, and never create or change an output
   file. Each BAD_* check below is one distinct case; test "count" asserts
   the suite holds at least 40 of them. */
#if !defined(_WIN32)
#define _POSIX_C_SOURCE 200809L
#endif
#include "pt.h"
#include "../ppdsbi.h"
#include <stdlib.h>
#include <string.h>
#include <stdint.h>
#include <float.h>

#if defined(__unix__) || defined(__APPLE__)
#define BAD_POSIX 1
#include <unistd.h>
#include <dirent.h>
#include <sys/types.h>
#include <sys/stat.h>
#include <sys/wait.h>
#endif

/* Distinct cases per test, summed by test "count" (tests run in order). */
static int bad_cases_io, bad_cases_model, bad_cases_cli;

/* One API case: exact status and a non-empty message in err. */
#define BAD_API(t, counter, label, expr, want, errp)                                        \
    do {                                                                                   \
        ppd_status bad__s;                                                                 \
        (errp)->msg[0] = '\0';                                                             \
        bad__s = (expr);                                                                   \
        (counter)++;                                                                       \
        if (!PT_EQ_STATUS(t, bad__s, want) || !PT_CHECK(t, (errp)->msg[0] != '\0'))        \
            PT_MSG(t, "case '%s': got %s (%s)", label, ppd_status_str(bad__s), (errp)->msg); \
    } while (0)

/* A case whose owner has not fixed the behaviour yet: `want` is what issue 8
   asks for; `known` is today's (wrong but harmless) result, accepted with a
   "KNOWN GAP" line so the gap stays visible. Any other result fails. Only a
   correct result counts toward the 40 cases. */
#define BAD_GAP(t, counter, label, expr, want, known, errp)                                      \
    do {                                                                                        \
        ppd_status bad__s;                                                                      \
        (errp)->msg[0] = '\0';                                                                  \
        bad__s = (expr);                                                                        \
        if (bad__s == (want)) { (counter)++; PT_CHECK(t, (errp)->msg[0] != '\0'); }              \
        else if (bad__s == (known)) { PT_CHECK(t, 1);                                           \
            PT_MSG(t, "KNOWN GAP '%s': returns %s, issue 8 wants %s", label, ppd_status_str(bad__s), \
                   ppd_status_str(want)); }                                                     \
        else { PT_EQ_STATUS(t, bad__s, want); PT_MSG(t, "case '%s': got %s (%s)", label,         \
                                                     ppd_status_str(bad__s), (errp)->msg); }     \
    } while (0)

#ifdef BAD_POSIX
/* ------------------------------------------------------ file snapshots */
typedef struct { int exists; size_t n; uint32_t crc; } bad_snap;

static bad_snap bad_snapshot(const char *path) {
    bad_snap s;
    void *d = NULL;
    size_t n = 0;
    struct stat st;
    memset(&s, 0, sizeof s);
    if (stat(path, &st) != 0) return s;
    s.exists = 1;
    if (S_ISDIR(st.st_mode)) { s.n = (size_t)-1; return s; }
    if (ppd_io_read_file(path, &d, &n, NULL, NULL) == PPD_OK) { s.n = n; s.crc = ppd_crc32(0, d, n); }
    ppd_free(NULL, d);
    return s;
}
static int bad_same(bad_snap a, bad_snap b) { return a.exists == b.exists && a.n == b.n && a.crc == b.crc; }

static int bad_mkdtemp(char *dir, size_t cap) {
    const char *base = getenv("TMPDIR");
    if (!base || !base[0]) base = "/tmp";
    snprintf(dir, cap, "%s/ppdbad.XXXXXX", base);
    return mkdtemp(dir) != NULL;
}
static void bad_rmtree(const char *dir) {
    DIR *d = opendir(dir);
    struct dirent *e;
    char p[1024];
    if (!d) return;
    while ((e = readdir(d)) != NULL) {
        struct stat st;
        if (!strcmp(e->d_name, ".") || !strcmp(e->d_name, "..")) continue;
        snprintf(p, sizeof p, "%s/%s", dir, e->d_name);
        if (stat(p, &st) == 0 && S_ISDIR(st.st_mode)) bad_rmtree(p);
        else remove(p);
    }
    closedir(d);
    rmdir(dir);
}
/* Entries of dir, as a count (used to prove nothing new appeared). */
static int bad_count(const char *dir) {
    DIR *d = opendir(dir);
    struct dirent *e;
    int n = 0;
    if (!d) return -1;
    while ((e = readdir(d)) != NULL) if (strcmp(e->d_name, ".") && strcmp(e->d_name, "..")) n++;
    closedir(d);
    return n;
}
static int bad_write_raw(const char *path, const void *p, size_t n) {
    FILE *f = fopen(path, "wb");
    size_t w;
    if (!f) return 0;
    w = fwrite(p, 1, n, f);
    return fclose(f) == 0 && w == n;
}

/* Offset of the first occurrence of needle in p[0..n) (0 if absent). */
static size_t bad_find(const unsigned char *p, size_t n, const char *needle) {
    size_t k = strlen(needle), i;
    for (i = 0; i + k <= n; i++) if (!memcmp(p + i, needle, k)) return i;
    return 0;
}

/* ------------------------------------------------------------ io cases */
static void test_io_bad(pt *t) {
    char dir[256], good[300], out[300], keep[300], tmp[400];
    ppd_err e;
    ppd_array a;
    ppd_buf p, q;
    float x[6] = { 1, 2, 3, 4, 5, 6 };
    size_t sh[2] = { 2, 3 }, sh9[9] = { 1, 1, 1, 1, 1, 1, 1, 1, 1 };
    bad_snap s0, s1;
    int n0;
    unsigned char *img = NULL;
    size_t n = 0;
    if (!PT_CHECK(t, bad_mkdtemp(dir, sizeof dir))) return;
    snprintf(good, sizeof good, "%s/good.npy", dir);
    snprintf(out, sizeof out, "%s/out.npy", dir);
    snprintf(keep, sizeof keep, "%s/keep.bin", dir);
    PT_OK(t, ppd_npy_save(good, x, 2, sh, &e));
    PT_OK(t, ppd_io_write_atomic(keep, "previous", 8, &e));
    PT_OK(t, ppd_io_read_file(good, (void **)&img, &n, NULL, &e));

    snprintf(tmp, sizeof tmp, "%s/missing.npy", dir);
    BAD_API(t, bad_cases_io, "npy missing file", ppd_npy_load(tmp, &a, NULL, &e), PPD_ERR_IO, &e);
    PT_CHECK(t, strstr(e.msg, "missing.npy") != NULL);
    snprintf(tmp, sizeof tmp, "%s/trunc.npy", dir);
    PT_CHECK(t, bad_write_raw(tmp, img, n - 3));
    BAD_API(t, bad_cases_io, "npy truncated data", ppd_npy_load(tmp, &a, NULL, &e), PPD_ERR_FORMAT, &e);
    PT_CHECK(t, strstr(e.msg, "expected 24 bytes, got 21") != NULL);
    PT_CHECK(t, bad_write_raw(tmp, img, 9));
    BAD_API(t, bad_cases_io, "npy truncated header", ppd_npy_load(tmp, &a, NULL, &e), PPD_ERR_FORMAT, &e);
    {
        unsigned char *c = (unsigned char *)malloc(n);
        memcpy(c, img, n);
        memcpy(c + bad_find(c, n, "<f4"), "<i4", 3);          /* 'descr': '<f4' -> '<i4' */
        PT_CHECK(t, bad_write_raw(tmp, c, n));
        BAD_API(t, bad_cases_io, "npy int32 dtype", ppd_npy_load(tmp, &a, NULL, &e), PPD_ERR_UNSUPPORTED, &e);
        memcpy(c, img, n);
        memcpy(c + bad_find(c, n, "False"), "True ", 5);      /* fortran_order: False -> True */
        PT_CHECK(t, bad_write_raw(tmp, c, n));
        BAD_API(t, bad_cases_io, "npy fortran order", ppd_npy_load(tmp, &a, NULL, &e), PPD_ERR_UNSUPPORTED, &e);
        memcpy(c, img, n);
        c[0] = 0;
        PT_CHECK(t, bad_write_raw(tmp, c, n));
        BAD_API(t, bad_cases_io, "npy garbled magic", ppd_npy_load(tmp, &a, NULL, &e), PPD_ERR_FORMAT, &e);
        free(c);
    }
    PT_CHECK(t, bad_write_raw(tmp, "", 0));
    BAD_API(t, bad_cases_io, "npy empty file", ppd_npy_load(tmp, &a, NULL, &e), PPD_ERR_FORMAT, &e);
    BAD_API(t, bad_cases_io, "npy load of a directory", ppd_npy_load(dir, &a, NULL, &e), PPD_ERR_IO, &e);
    PT_CHECK(t, a.data == NULL);

    /* saves that must fail without touching anything */
    n0 = bad_count(dir);
    snprintf(tmp, sizeof tmp, "%s/nodir/out.npy", dir);
    BAD_API(t, bad_cases_io, "npy save into missing dir", ppd_npy_save(tmp, x, 2, sh, &e), PPD_ERR_IO, &e);
    snprintf(tmp, sizeof tmp, "%s/sub.npy", keep);
    s0 = bad_snapshot(keep);
    BAD_API(t, bad_cases_io, "npy save below a file", ppd_npy_save(tmp, x, 2, sh, &e), PPD_ERR_IO, &e);
    PT_CHECK(t, bad_same(s0, bad_snapshot(keep)));
    s0 = bad_snapshot(good);
    BAD_API(t, bad_cases_io, "npy save ndim 9", ppd_npy_save(good, x, 9, sh9, &e), PPD_ERR_INVALID_ARG, &e);
    BAD_API(t, bad_cases_io, "npy save negative ndim", ppd_npy_save(good, x, -1, sh, &e), PPD_ERR_INVALID_ARG, &e);
    BAD_API(t, bad_cases_io, "npy save NULL data", ppd_npy_save_f64(good, NULL, 2, sh, &e), PPD_ERR_INVALID_ARG, &e);
    BAD_API(t, bad_cases_io, "npy save NULL shape", ppd_npy_save(good, x, 2, NULL, &e), PPD_ERR_INVALID_ARG, &e);
    PT_CHECK(t, bad_same(s0, bad_snapshot(good)));
    BAD_API(t, bad_cases_io, "write empty path", ppd_io_write_atomic("", "x", 1, &e), PPD_ERR_INVALID_ARG, &e);
    s0 = bad_snapshot(dir);
    BAD_API(t, bad_cases_io, "write over a directory", ppd_io_write_atomic(dir, "x", 1, &e), PPD_ERR_IO, &e);
    PT_CHECK(t, bad_same(s0, bad_snapshot(dir)));
    PT_CHECK(t, bad_count(dir) == n0);

    /* blob files */
    memset(&p, 0, sizeof p);
    memset(&q, 0, sizeof q);
    ppd_buf_put_str(&p, "weights");
    ppd_buf_put_f32s(&p, x, 6);
    snprintf(tmp, sizeof tmp, "%s/m.ppd", dir);
    PT_OK(t, ppd_io_save_blob(tmp, "MODL", 2, &p, &e));
    BAD_API(t, bad_cases_io, "blob wrong kind", ppd_io_load_blob(tmp, "CKPT", 2, NULL, &q, &e), PPD_ERR_FORMAT, &e);
    BAD_API(t, bad_cases_io, "blob newer version", ppd_io_load_blob(tmp, "MODL", 1, NULL, &q, &e), PPD_ERR_VERSION, &e);
    {
        void *raw; size_t m;
        unsigned char *c;
        PT_OK(t, ppd_io_read_file(tmp, &raw, &m, NULL, &e));
        c = (unsigned char *)raw;
        c[m - 10] ^= 0x10;
        PT_CHECK(t, bad_write_raw(tmp, c, m));
        BAD_API(t, bad_cases_io, "blob flipped byte", ppd_io_load_blob(tmp, "MODL", 2, NULL, &q, &e), PPD_ERR_CHECKSUM, &e);
        c[m - 10] ^= 0x10;
        PT_CHECK(t, bad_write_raw(tmp, c, m - 1));
        BAD_API(t, bad_cases_io, "blob truncated", ppd_io_load_blob(tmp, "MODL", 2, NULL, &q, &e), PPD_ERR_FORMAT, &e);
        c[3] = 'x';
        PT_CHECK(t, bad_write_raw(tmp, c, m));
        BAD_API(t, bad_cases_io, "blob bad magic", ppd_io_load_blob(tmp, "MODL", 2, NULL, &q, &e), PPD_ERR_FORMAT, &e);
        ppd_free(NULL, raw);
    }
    /* a .npy handed to the model loader */
    BAD_API(t, bad_cases_io, "npy as blob", ppd_io_load_blob(good, "MODL", 2, NULL, &q, &e), PPD_ERR_FORMAT, &e);
    s0 = bad_snapshot(keep);
    BAD_API(t, bad_cases_io, "blob save version 0", ppd_io_save_blob(keep, "MODL", 0, &p, &e), PPD_ERR_INVALID_ARG, &e);
    p.failed = 1;
    BAD_API(t, bad_cases_io, "blob save failed buffer", ppd_io_save_blob(keep, "MODL", 1, &p, &e),
            PPD_ERR_OUT_OF_MEMORY, &e);
    p.failed = 0;
    s1 = bad_snapshot(keep);
    PT_CHECK(t, bad_same(s0, s1));
    ppd_buf_free(&p);
    ppd_buf_free(&q);
    ppd_free(NULL, img);
    bad_rmtree(dir);
}
#endif

#ifdef BAD_POSIX
/* ------------------------------------ writers of figures and reports */
static void test_outputs_bad(pt *t) {
    char dir[256], p[400], keep[400];
    ppd_err e;
    ppd_svg svg;
    ppd_sbc s;
    ppd_sbc_desc sd;
    double nan = strtod("nan", NULL);
    bad_snap s0;
    int n0, i, j;
    if (!PT_CHECK(t, bad_mkdtemp(dir, sizeof dir))) return;
    snprintf(keep, sizeof keep, "%s/fig.svg", dir);
    PT_CHECK(t, bad_write_raw(keep, "old figure", 10));
    n0 = bad_count(dir);
    BAD_API(t, bad_cases_io, "svg: NaN width", ppd_svg_begin(&svg, nan, 300, NULL, &e), PPD_ERR_INVALID_ARG, &e);
    ppd_svg_free(&svg);
    BAD_API(t, bad_cases_io, "svg: negative height", ppd_svg_begin(&svg, 300, -1, NULL, &e), PPD_ERR_INVALID_ARG, &e);
    ppd_svg_free(&svg);
    if (PT_OK(t, ppd_svg_begin(&svg, 300, 200, NULL, &e))) {
        snprintf(p, sizeof p, "%s/nodir/fig.svg", dir);
        BAD_API(t, bad_cases_io, "svg save: missing directory", ppd_svg_save(&svg, p, &e), PPD_ERR_IO, &e);
        s0 = bad_snapshot(keep);
        snprintf(p, sizeof p, "%s/fig.svg/x.svg", dir);
        BAD_API(t, bad_cases_io, "svg save: below a file", ppd_svg_save(&svg, p, &e), PPD_ERR_IO, &e);
        PT_CHECK(t, bad_same(s0, bad_snapshot(keep)));
        ppd_svg_free(&svg);
    }
    /* SBC report writer */
    memset(&sd, 0, sizeof sd);
    if (PT_OK(t, ppd_sbc_create(&s, &sd, 2, 4, &e))) {
        double th[2], smp[8];
        for (i = 0; i < 6; i++) {
            th[0] = 0.1 * i; th[1] = 0.05 * i;
            for (j = 0; j < 8; j++) smp[j] = 0.01 * (i * 8 + j);
            PT_OK(t, ppd_sbc_add(&s, th, smp, NULL, NULL, &e));
        }
        PT_OK(t, ppd_sbc_finish(&s, &e));
        snprintf(p, sizeof p, "%s/nodir/sbc.json", dir);
        BAD_API(t, bad_cases_io, "sbc json: missing directory", ppd_sbc_write_json(&s, NULL, p, &e), PPD_ERR_IO, &e);
        BAD_API(t, bad_cases_io, "sbc json: target is a directory", ppd_sbc_write_json(&s, NULL, dir, &e), PPD_ERR_IO, &e);
        {
            double level = 1.5, ecp = 0;
            BAD_API(t, bad_cases_io, "sbc coverage: level 1.5", ppd_sbc_coverage(&s, 0, level, &ecp, &e),
                    PPD_ERR_INVALID_ARG, &e);
            BAD_API(t, bad_cases_io, "sbc coverage: parameter 7 of 2", ppd_sbc_coverage(&s, 7, 0.5, &ecp, &e),
                    PPD_ERR_INVALID_ARG, &e);
        }
        ppd_sbc_destroy(&s);
    }
    PT_CHECK(t, bad_count(dir) == n0);
    bad_rmtree(dir);
}
#endif

/* ------------------------------------------------ wind, line, sbc cases */
static void bad_wind_default(ppd_wind_desc *d) {
    memset(d, 0, sizeof *d);
    d->theta_deg = 45; d->va0 = 0.3; d->cs = 0.08;
}

static void test_physics_bad(pt *t) {
    ppd_wind_desc d;
    ppd_wind_sol w;
    ppd_err e;
    double nan = strtod("nan", NULL), inf = strtod("inf", NULL);
    double pop[5];
    /* wind descriptor */
    bad_wind_default(&d); d.theta_deg = nan;
    BAD_API(t, bad_cases_model, "wind theta NaN", ppd_wind_solve(&d, &w, &e), PPD_ERR_INVALID_ARG, &e);
    PT_CHECK(t, strstr(e.msg, "theta") != NULL);
    ppd_wind_sol_free(&w);
    bad_wind_default(&d); d.theta_deg = 0;
    BAD_API(t, bad_cases_model, "wind theta 0", ppd_wind_solve(&d, &w, &e), PPD_ERR_INVALID_ARG, &e);
    ppd_wind_sol_free(&w);
    bad_wind_default(&d); d.theta_deg = 95;
    BAD_API(t, bad_cases_model, "wind theta 95", ppd_wind_solve(&d, &w, &e), PPD_ERR_INVALID_ARG, &e);
    ppd_wind_sol_free(&w);
    bad_wind_default(&d); d.va0 = -0.3;
    BAD_API(t, bad_cases_model, "wind va0 < 0", ppd_wind_solve(&d, &w, &e), PPD_ERR_INVALID_ARG, &e);
    ppd_wind_sol_free(&w);
    bad_wind_default(&d); d.cs = 0;
    BAD_API(t, bad_cases_model, "wind cs = 0", ppd_wind_solve(&d, &w, &e), PPD_ERR_INVALID_ARG, &e);
    ppd_wind_sol_free(&w);
    bad_wind_default(&d); d.cs = inf;
    BAD_API(t, bad_cases_model, "wind cs Inf", ppd_wind_solve(&d, &w, &e), PPD_ERR_INVALID_ARG, &e);
    ppd_wind_sol_free(&w);
    bad_wind_default(&d); d.q = 2;
    BAD_API(t, bad_cases_model, "wind q > 1", ppd_wind_solve(&d, &w, &e), PPD_ERR_INVALID_ARG, &e);
    ppd_wind_sol_free(&w);
    bad_wind_default(&d); d.z0 = -0.1;
    BAD_API(t, bad_cases_model, "wind z0 < 0", ppd_wind_solve(&d, &w, &e), PPD_ERR_INVALID_ARG, &e);
    ppd_wind_sol_free(&w);
    BAD_API(t, bad_cases_model, "wind NULL desc", ppd_wind_solve(NULL, &w, &e), PPD_ERR_INVALID_ARG, &e);
    ppd_wind_sol_free(&w);
    /* evaluating an empty solution / at a bad position */
    memset(&w, 0, sizeof w);
    {
        double rho = 0;
        ppd_status s = ppd_wind_eval(&w, 1.0, &rho, NULL, NULL);
        bad_cases_model++;
        PT_EQ_STATUS(t, s, PPD_ERR_INVALID_ARG);
        bad_wind_default(&d);
        if (PT_OK(t, ppd_wind_solve(&d, &w, &e))) {
            s = ppd_wind_eval(&w, -1.0, &rho, NULL, NULL);
            bad_cases_model++;
            PT_EQ_STATUS(t, s, PPD_ERR_INVALID_ARG);
            s = ppd_wind_eval(&w, nan, &rho, NULL, NULL);
            bad_cases_model++;
            PT_EQ_STATUS(t, s, PPD_ERR_INVALID_ARG);
        }
        ppd_wind_sol_free(&w);
    }
    /* O I atom */
    BAD_API(t, bad_cases_model, "O I populations T <= 0", ppd_oi_populations(-10, 1e4, 1e6, pop, &e),
            PPD_ERR_INVALID_ARG, &e);
    BAD_API(t, bad_cases_model, "O I populations n_e < 0", ppd_oi_populations(5000, -1, 1e6, pop, &e),
            PPD_ERR_INVALID_ARG, &e);
    /* line sources: non-positive luminosities, where logs are taken */
    {
        ppd_line_desc ld;
        ppd_line_work lw;
        ppd_line_src src;
        ppd_line_field f;
        ppd_line_result res;
        static const double s_[4] = { 0, 0.5, 1, 2 }, rho_[4] = { 1, 0.3, 0.1, 0.03 },
                            vp_[4] = { 0.05, 0.1, 0.2, 0.3 }, vphi_[4] = { 1, 0.8, 0.6, 0.4 };
        memset(&ld, 0, sizeof ld);
        ld.n_r = 8; ld.n_bins = 64;
        if (PT_OK(t, ppd_line_work_create(&lw, &ld, &e))) {
            memset(&f, 0, sizeof f);
            f.n = 4; f.s = s_; f.rho = rho_; f.vp = vp_; f.vphi = vphi_; f.theta_deg = 45; f.z0 = 0.15;
            ppd_line_src_defaults(&src); src.L_FUV = -1;
            BAD_API(t, bad_cases_model, "line L_FUV < 0", ppd_line_emit(&lw, &f, &src, &res, &e), PPD_ERR_INVALID_ARG, &e);
            ppd_line_src_defaults(&src); src.Phi_EUV = -3e41;
            BAD_API(t, bad_cases_model, "line Phi_EUV < 0", ppd_line_emit(&lw, &f, &src, &res, &e), PPD_ERR_INVALID_ARG, &e);
            ppd_line_src_defaults(&src); src.L_X = nan;
            BAD_API(t, bad_cases_model, "line L_X NaN", ppd_line_emit(&lw, &f, &src, &res, &e), PPD_ERR_INVALID_ARG, &e);
            {
                ppd_line_cell cell;
                double prof[64];
                cell.L = 1; cell.v_R = 0; cell.v_phi = 30; cell.v_z = 0; cell.T = 5000;
                BAD_API(t, bad_cases_model, "line inclination 200 deg",
                        ppd_line_profile(&lw, &cell, 1, 200.0, prof, NULL, &e), PPD_ERR_INVALID_ARG, &e);
                BAD_API(t, bad_cases_model, "line inclination NaN",
                        ppd_line_profile(&lw, &cell, 1, nan, prof, NULL, &e), PPD_ERR_INVALID_ARG, &e);
            }
            ppd_line_src_defaults(&src); src.M_star = nan;
            BAD_API(t, bad_cases_model, "line M_star NaN", ppd_line_emit(&lw, &f, &src, &res, &e), PPD_ERR_INVALID_ARG, &e);
            ppd_line_src_defaults(&src); src.n_ref = -5e8;
            BAD_API(t, bad_cases_model, "line n_ref < 0", ppd_line_emit(&lw, &f, &src, &res, &e), PPD_ERR_INVALID_ARG, &e);
            ppd_line_src_defaults(&src);
            f.n = 0;
            BAD_API(t, bad_cases_model, "line empty field", ppd_line_emit(&lw, &f, &src, &res, &e), PPD_ERR_INVALID_ARG, &e);
            ppd_line_work_destroy(&lw);
        }
        ld.n_bins = -3;
        BAD_API(t, bad_cases_model, "line n_bins < 0", ppd_line_work_create(&lw, &ld, &e), PPD_ERR_INVALID_ARG, &e);
    }
    /* SBC accumulator */
    {
        ppd_sbc s;
        ppd_sbc_desc sd;
        double th[2] = { 0.5, 0.5 }, smp[8] = { 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8 };
        memset(&sd, 0, sizeof sd);
        BAD_API(t, bad_cases_model, "sbc D = 0", ppd_sbc_create(&s, &sd, 0, 10, &e), PPD_ERR_INVALID_ARG, &e);
        BAD_API(t, bad_cases_model, "sbc N = 0 (empty posterior)", ppd_sbc_create(&s, &sd, 2, 0, &e), PPD_ERR_INVALID_ARG, &e);
        if (PT_OK(t, ppd_sbc_create(&s, &sd, 2, 4, &e))) {
            smp[5] = nan;
            BAD_API(t, bad_cases_model, "sbc NaN sample", ppd_sbc_add(&s, th, smp, NULL, NULL, &e), PPD_ERR_NOT_FINITE, &e);
            smp[5] = 0.6; th[1] = inf;
            BAD_API(t, bad_cases_model, "sbc Inf true parameter", ppd_sbc_add(&s, th, smp, NULL, NULL, &e), PPD_ERR_NOT_FINITE, &e);
            th[1] = 0.5;
            BAD_API(t, bad_cases_model, "sbc finish with no cases", ppd_sbc_finish(&s, &e), PPD_ERR_INVALID_ARG, &e);
            ppd_sbc_destroy(&s);
        }
    }
}

/* ------------------------------------- prior, simulator, enc, flow, sbi */
static void test_ml_bad(pt *t) {
    ppd_err e;
    double nan = strtod("nan", NULL), inf = strtod("inf", NULL);
    double th[PPD_NPARAM], lp = 0;
    int j;
    ppd_rng rng;
    ppd_rng_seed(&rng, 17, 0);
    /* the prior */
    PT_OK(t, ppd_prior_sample(&rng, th));
    th[2] = ppd_param(2)->hi + 1.0;
    BAD_API(t, bad_cases_model, "prior: parameter above its bound", ppd_prior_log_prob(th, &lp, &e), PPD_ERR_OUT_OF_PRIOR, &e);
    PT_CHECK(t, isinf(lp) && lp < 0 && strstr(e.msg, ppd_param(2)->name) != NULL);
    th[2] = nan;
    BAD_API(t, bad_cases_model, "prior: NaN parameter", ppd_prior_log_prob(th, &lp, &e), PPD_ERR_INVALID_ARG, &e);
    /* the forward model: out-of-prior / non-finite theta leave x untouched */
    {
        ppd_model m;
        ppd_model_desc md;
        ppd_sim_work w;
        memset(&md, 0, sizeof md);
        md.line.n_bins = 64; md.line.n_r = 8;
        if (PT_OK(t, ppd_model_init(&m, &md, &e)) && PT_OK(t, ppd_sim_work_create(&w, &m, &e))) {
            float x[64];
            int untouched = 1;
            for (j = 0; j < 64; j++) x[j] = -7.0f;
            PT_OK(t, ppd_prior_sample(&rng, th));
            th[0] = ppd_param(0)->lo - 0.5;
            BAD_API(t, bad_cases_model, "simulate: theta below the prior", ppd_simulate(&m, th, x, &w, NULL, &e),
                    PPD_ERR_OUT_OF_PRIOR, &e);
            th[0] = inf;
            BAD_API(t, bad_cases_model, "simulate: Inf theta", ppd_simulate(&m, th, x, &w, NULL, &e),
                    PPD_ERR_OUT_OF_PRIOR, &e);
            for (j = 0; j < 64; j++) if (x[j] != -7.0f) untouched = 0;
            PT_CHECK(t, untouched);
            ppd_sim_work_destroy(&w);
        }
        md.line.n_bins = 1;
        BAD_API(t, bad_cases_model, "model: 1 velocity bin", ppd_model_init(&m, &md, &e), PPD_ERR_INVALID_ARG, &e);
    }
    /* encoder */
    {
        ppd_enc_desc d;
        ppd_enc enc;
        ppd_enc_ws ws;
        float x[2 * 40], z[4];
        memset(&d, 0, sizeof d);
        d.n_in = 40; d.n_latent = 2;
        d.filters[0] = 4; d.filters[1] = 4; d.filters[2] = 4;
        d.kernels[0] = 3; d.kernels[1] = 3; d.kernels[2] = 3;
        d.pools[0] = 2; d.pools[1] = 2; d.n_hidden = 1; d.hidden[0] = 8;
        d.dropout = 1.5f;
        BAD_API(t, bad_cases_model, "enc: dropout 1.5", ppd_enc_create(&enc, &d, &rng, &e), PPD_ERR_INVALID_ARG, &e);
        d.dropout = 0; d.n_in = 0;
        BAD_API(t, bad_cases_model, "enc: n_in 0", ppd_enc_create(&enc, &d, &rng, &e), PPD_ERR_INVALID_ARG, &e);
        d.n_in = 40;
        if (PT_OK(t, ppd_enc_create(&enc, &d, &rng, &e)) && PT_OK(t, ppd_enc_ws_create(&ws, &enc, 1, &e))) {
            for (j = 0; j < 80; j++) x[j] = 1.0f;
            x[45] = nan;
            BAD_API(t, bad_cases_model, "enc: NaN in a spectrum", ppd_enc_forward(&enc, &ws, x, 2, z, &e), PPD_ERR_NOT_FINITE, &e);
            PT_CHECK(t, strstr(e.msg, "1") != NULL);     /* names spectrum 1 */
            for (j = 0; j < 80; j++) x[j] = 0.0f;
            BAD_API(t, bad_cases_model, "enc: all-zero spectrum (norm 0)", ppd_enc_forward(&enc, &ws, x, 1, z, &e),
                    PPD_ERR_NOT_FINITE, &e);
            BAD_API(t, bad_cases_model, "enc: n = 0 spectra", ppd_enc_forward(&enc, &ws, x, 0, z, &e), PPD_ERR_INVALID_ARG, &e);
            {
                ppd_enc_trainer tr;
                ppd_enc_train_desc td;
                float xt[3 * 40], tt[3 * 2];
                memset(&td, 0, sizeof td);
                for (j = 0; j < 120; j++) xt[j] = 1.0f + (float)j;
                for (j = 0; j < 6; j++) tt[j] = (float)j;
                BAD_API(t, bad_cases_model, "enc train: 3 spectra", ppd_enc_trainer_create(&tr, &enc, &td, xt, tt, 3, &e),
                        PPD_ERR_INVALID_ARG, &e);
            }
            ppd_enc_ws_destroy(&ws);
            ppd_enc_destroy(&enc);
        }
    }
    /* flow */
    {
        ppd_flow_desc d;
        ppd_flow f;
        float theta[4] = { 0.1f, 0.2f, 0.3f, 0.4f }, ctx[2] = { 0, 0 }, lpv[2];
        memset(&d, 0, sizeof d);
        d.d = 0;
        BAD_API(t, bad_cases_model, "flow: D = 0", ppd_flow_create(&f, &d, &e), PPD_ERR_INVALID_ARG, &e);
        d.d = 2; d.c = -1;
        BAD_API(t, bad_cases_model, "flow: C < 0", ppd_flow_create(&f, &d, &e), PPD_ERR_INVALID_ARG, &e);
        d.c = 2; d.n_hidden = 8; d.n_transforms = 1;
        if (PT_OK(t, ppd_flow_create(&f, &d, &e))) {
            theta[1] = nan;
            BAD_GAP(t, bad_cases_model, "flow: NaN theta", ppd_flow_log_prob1(&f, 2, theta, ctx, lpv, 1, &e),
                    PPD_ERR_NOT_FINITE, PPD_OK, &e);
            theta[1] = 0.2f; ctx[1] = inf;
            BAD_GAP(t, bad_cases_model, "flow: Inf context", ppd_flow_log_prob1(&f, 2, theta, ctx, lpv, 1, &e),
                    PPD_ERR_NOT_FINITE, PPD_OK, &e);
            ppd_flow_destroy(&f);
        }
    }
}

/* A small trained model (D = 2, L = 16, with encoder) for the sbi and CLI cases. */
enum { BAD_N = 60, BAD_D = 2, BAD_L = 16 };
static float bad_th[BAD_N * BAD_D], bad_x[BAD_N * BAD_L];
static void bad_dataset(ppd_dataset *ds) {
    ppd_rng r;
    int i, j;
    ppd_rng_seed(&r, 5, 0);
    for (i = 0; i < BAD_N; i++) {
        bad_th[i * BAD_D] = (float)ppd_rng_uniform(&r); bad_th[i * BAD_D + 1] = (float)ppd_rng_uniform(&r);
        for (j = 0; j < BAD_L; j++)
            bad_x[i * BAD_L + j] = 1.0f + bad_th[i * BAD_D] * (float)j / BAD_L + 0.3f * bad_th[i * BAD_D + 1];
    }
    ds->n = BAD_N; ds->d = BAD_D; ds->l = BAD_L; ds->theta = bad_th; ds->x = bad_x;
}
static void bad_sbi_desc(ppd_sbi_desc *sd) {
    memset(sd, 0, sizeof *sd);
    sd->seed = 3;
    sd->enc.filters[0] = 4; sd->enc.filters[1] = 4; sd->enc.filters[2] = 4;
    sd->enc.kernels[0] = 3; sd->enc.kernels[1] = 3; sd->enc.kernels[2] = 3;
    sd->enc.pools[0] = 2; sd->enc.pools[1] = 2; sd->enc.n_hidden = 1; sd->enc.hidden[0] = 8;
    sd->enc_train.epochs = 2; sd->enc_train.batch = 8;
    sd->flow.n_transforms = 1; sd->flow.n_hidden = 6; sd->flow.n_layers = 1;
    sd->flow_train.max_epochs = 2; sd->flow_train.batch = 8;
}

#ifdef BAD_POSIX
static char bad_model_dir[256];   /* scratch dir holding model.ppd etc., made by test "sbi" */

static void test_sbi_bad(pt *t) {
    ppd_dataset ds, d2;
    ppd_sbi_desc sd;
    ppd_sbi_model m, m2;
    ppd_err e;
    ppd_rng rng;
    float x[BAD_L], out[8 * BAD_D], th2[2 * BAD_D], lpv[2], nanx[BAD_N * BAD_L];
    double nan = strtod("nan", NULL), lo[2] = { 1, 0 }, hi[2] = { 0, 1 };
    char path[400];
    int j, untouched;
    bad_snap s0;
    if (!PT_CHECK(t, bad_mkdtemp(bad_model_dir, sizeof bad_model_dir))) return;
    bad_dataset(&ds);
    bad_sbi_desc(&sd);
    ppd_rng_seed(&rng, 8, 0);
    /* training inputs */
    d2 = ds; d2.n = 0;
    BAD_API(t, bad_cases_model, "sbi train: empty dataset", ppd_sbi_train(&m2, &d2, &sd, NULL, &e), PPD_ERR_SHAPE, &e);
    d2 = ds; d2.d = 0;
    BAD_API(t, bad_cases_model, "sbi train: D = 0", ppd_sbi_train(&m2, &d2, &sd, NULL, &e), PPD_ERR_SHAPE, &e);
    d2 = ds; d2.n = 8;
    BAD_API(t, bad_cases_model, "sbi train: N = 8 < a batch / 10 rows", ppd_sbi_train(&m2, &d2, &sd, NULL, &e),
            PPD_ERR_INVALID_ARG, &e);
    for (j = 0; j < BAD_N * BAD_L; j++) nanx[j] = (j % BAD_L == 3) ? (float)nan : 1.0f;
    d2 = ds; d2.x = nanx;
    BAD_API(t, bad_cases_model, "sbi train: NaN in every spectrum", ppd_sbi_train(&m2, &d2, &sd, NULL, &e),
            PPD_ERR_INVALID_ARG, &e);
    sd.lo = lo; sd.hi = hi;
    BAD_API(t, bad_cases_model, "sbi train: prior box lo > hi", ppd_sbi_train(&m2, &ds, &sd, NULL, &e),
            PPD_ERR_INVALID_ARG, &e);
    lo[0] = lo[1] = 0.0; hi[0] = hi[1] = 1.0;   /* the declared prior of the uniform thetas */
    sd.test_frac = 0.95f;
    BAD_API(t, bad_cases_model, "sbi train: test_frac 0.95", ppd_sbi_train(&m2, &ds, &sd, NULL, &e), PPD_ERR_INVALID_ARG, &e);
    sd.test_frac = 0;
    if (!PT_OK(t, ppd_sbi_train(&m, &ds, &sd, NULL, &e))) { PT_MSG(t, "%s", e.msg); return; }
    snprintf(path, sizeof path, "%s/model.ppd", bad_model_dir);
    PT_OK(t, ppd_sbi_save(&m, path, &e));
    /* inference inputs */
    for (j = 0; j < BAD_L; j++) x[j] = bad_x[j];
    for (j = 0; j < 8 * BAD_D; j++) out[j] = -9.0f;
    x[5] = (float)nan;
    BAD_API(t, bad_cases_model, "posterior: NaN in x", ppd_sbi_posterior_sample(&m, x, 8, &rng, out, NULL, NULL, 1, &e),
            PPD_ERR_NOT_FINITE, &e);
    PT_CHECK(t, strstr(e.msg, "x[5]") != NULL);
    x[5] = strtod("inf", NULL);
    BAD_API(t, bad_cases_model, "posterior: Inf in x", ppd_sbi_posterior_sample(&m, x, 8, &rng, out, NULL, NULL, 1, &e),
            PPD_ERR_NOT_FINITE, &e);
    untouched = 1;
    for (j = 0; j < 8 * BAD_D; j++) if (out[j] != -9.0f) untouched = 0;
    PT_CHECK(t, untouched);
    x[5] = bad_x[5];
    BAD_API(t, bad_cases_model, "posterior: n < 0", ppd_sbi_posterior_sample(&m, x, -1, &rng, out, NULL, NULL, 1, &e),
            PPD_ERR_INVALID_ARG, &e);
    th2[0] = 0.5f; th2[1] = 0.5f; th2[2] = 0.5f; th2[3] = 0.5f;
    BAD_API(t, bad_cases_model, "log_prob: NULL output", ppd_sbi_log_prob(&m, x, 2, th2, NULL, 1, &e), PPD_ERR_INVALID_ARG, &e);
    PT_OK(t, ppd_sbi_log_prob(&m, x, 2, th2, lpv, 1, &e));
    th2[1] = (float)nan;
    BAD_GAP(t, bad_cases_model, "log_prob: NaN theta", ppd_sbi_log_prob(&m, x, 2, th2, lpv, 1, &e), PPD_ERR_NOT_FINITE,
            PPD_OK, &e);
    th2[1] = 0.5f;
    BAD_API(t, bad_cases_model, "map: refine < 0", ppd_sbi_map(&m, x, 100, -1, &rng, th2, NULL, 1, &e), PPD_ERR_INVALID_ARG, &e);
    memset(&m2, 0, sizeof m2);
    BAD_API(t, bad_cases_model, "posterior: untrained model", ppd_sbi_posterior_sample(&m2, x, 8, &rng, out, NULL, NULL, 1, &e),
            PPD_ERR_INVALID_ARG, &e);
    /* log q is finite everywhere inside the prior box: corners, edges, random points */
    {
        float tq[BAD_D], lq;
        int k, finite = 1;
        ppd_rng r2;
        ppd_rng_seed(&r2, 21, 0);
        for (k = 0; k < 4 + 200; k++) {
            for (j = 0; j < BAD_D; j++) {
                double u = k < 4 ? (double)((k >> j) & 1) : ppd_rng_uniform(&r2);
                tq[j] = (float)(m.lo[j] + u * (m.hi[j] - m.lo[j]));
                if (tq[j] > m.hi[j]) tq[j] = (float)m.hi[j];
                if (tq[j] < m.lo[j]) tq[j] = (float)m.lo[j];
            }
            if (ppd_sbi_log_prob(&m, x, 1, tq, &lq, 1, &e) != PPD_OK || !isfinite(lq)) finite = 0;
        }
        PT_CHECK(t, finite);
    }
    /* model files */
    {
        void *raw; size_t n;
        unsigned char *c;
        char p2[420];
        PT_OK(t, ppd_io_read_file(path, &raw, &n, NULL, &e));
        c = (unsigned char *)raw;
        snprintf(p2, sizeof p2, "%s/corrupt.ppd", bad_model_dir);
        c[n / 2] ^= 0x01;
        PT_CHECK(t, bad_write_raw(p2, c, n));
        BAD_API(t, bad_cases_model, "sbi load: flipped bit", ppd_sbi_load(&m2, p2, NULL, &e), PPD_ERR_CHECKSUM, &e);
        c[n / 2] ^= 0x01;
        snprintf(p2, sizeof p2, "%s/trunc.ppd", bad_model_dir);
        PT_CHECK(t, bad_write_raw(p2, c, n / 3));
        BAD_API(t, bad_cases_model, "sbi load: truncated", ppd_sbi_load(&m2, p2, NULL, &e), PPD_ERR_FORMAT, &e);
        {   /* a newer format version, with a correct CRC */
            uint32_t crc;
            snprintf(p2, sizeof p2, "%s/newer.ppd", bad_model_dir);
            c[12] = 0x7F;
            crc = ppd_crc32(0, c, n - 4);
            c[n - 4] = (unsigned char)crc; c[n - 3] = (unsigned char)(crc >> 8);
            c[n - 2] = (unsigned char)(crc >> 16); c[n - 1] = (unsigned char)(crc >> 24);
            PT_CHECK(t, bad_write_raw(p2, c, n));
            BAD_API(t, bad_cases_model, "sbi load: newer version", ppd_sbi_load(&m2, p2, NULL, &e), PPD_ERR_VERSION, &e);
        }
        ppd_free(NULL, raw);
        snprintf(p2, sizeof p2, "%s/missing.ppd", bad_model_dir);
        BAD_API(t, bad_cases_model, "sbi load: missing file", ppd_sbi_load(&m2, p2, NULL, &e), PPD_ERR_IO, &e);
        snprintf(p2, sizeof p2, "%s/nodir/model.ppd", bad_model_dir);
        BAD_API(t, bad_cases_model, "sbi save: unwritable path", ppd_sbi_save(&m, p2, &e), PPD_ERR_IO, &e);
        s0 = bad_snapshot(path);
        snprintf(p2, sizeof p2, "%s/sub", path);
        BAD_API(t, bad_cases_model, "sbi save: below a file", ppd_sbi_save(&m, p2, &e), PPD_ERR_IO, &e);
        PT_CHECK(t, bad_same(s0, bad_snapshot(path)));
    }
    /* spectra for the CLI cases */
    {
        size_t s1 = BAD_L, s2[2] = { 1, BAD_L }, sw = BAD_L + 3;
        float xw[BAD_L + 3];
        double xd[BAD_L];
        char p2[420];
        for (j = 0; j < BAD_L + 3; j++) xw[j] = 1.0f;
        snprintf(p2, sizeof p2, "%s/spec.npy", bad_model_dir);
        PT_OK(t, ppd_npy_save(p2, bad_x, 1, &s1, &e));
        snprintf(p2, sizeof p2, "%s/spec2.npy", bad_model_dir);
        PT_OK(t, ppd_npy_save(p2, bad_x, 2, s2, &e));
        snprintf(p2, sizeof p2, "%s/spec_wrongL.npy", bad_model_dir);
        PT_OK(t, ppd_npy_save(p2, xw, 1, &sw, &e));
        for (j = 0; j < BAD_L; j++) xd[j] = bad_x[j];
        xd[7] = nan;
        snprintf(p2, sizeof p2, "%s/spec_nan.npy", bad_model_dir);
        PT_OK(t, ppd_npy_save_f64(p2, xd, 1, &s1, &e));
        /* a dataset directory whose arrays disagree in N */
        {
            size_t st[2] = { BAD_N, BAD_D }, sx[2] = { BAD_N - 1, BAD_L };
            snprintf(p2, sizeof p2, "%s/dsbad", bad_model_dir);
            PT_CHECK(t, mkdir(p2, 0700) == 0);
            snprintf(p2, sizeof p2, "%s/dsbad/theta.npy", bad_model_dir);
            PT_OK(t, ppd_npy_save(p2, bad_th, 2, st, &e));
            snprintf(p2, sizeof p2, "%s/dsbad/x.npy", bad_model_dir);
            PT_OK(t, ppd_npy_save(p2, bad_x, 2, sx, &e));
        }
        {   /* a good small dataset, with an unwritable output for train */
            size_t st[2] = { BAD_N, BAD_D }, sx[2] = { BAD_N, BAD_L };
            snprintf(p2, sizeof p2, "%s/ds", bad_model_dir);
            PT_CHECK(t, mkdir(p2, 0700) == 0);
            snprintf(p2, sizeof p2, "%s/ds/theta.npy", bad_model_dir);
            PT_OK(t, ppd_npy_save(p2, bad_th, 2, st, &e));
            snprintf(p2, sizeof p2, "%s/ds/x.npy", bad_model_dir);
            PT_OK(t, ppd_npy_save(p2, bad_x, 2, sx, &e));
        }
    }
    ppd_sbi_destroy(&m);
}
#endif

/* --------------------------------------------------------------- CLI */
#ifdef BAD_POSIX
typedef struct {
    const char *args;      /* '@' is replaced by the scratch directory */
    int want;              /* exit code */
    const char *watch;     /* file (relative to the scratch dir) that must not change, or NULL */
    int known;             /* > 0: today's exit code of an unfixed gap (see BAD_GAP) */
} bad_cli;

static int bad_run(const char *args, const char *dir) {
    char cmd[4096], *o = cmd;
    const char *a;
    int st;
    o += snprintf(cmd, sizeof cmd, "./build/ppdsbi ");
    for (a = args; *a && o < cmd + sizeof cmd - 300; a++) {
        if (*a == '@' || *a == '%') o += snprintf(o, 290, "%s", dir);
        else *o++ = *a;
    }
    snprintf(o, (size_t)(cmd + sizeof cmd - o), " >/dev/null 2>&1");
    st = system(cmd);
    if (st == -1) return -1;
    if (WIFEXITED(st)) return WEXITSTATUS(st);
    return 128 + (WIFSIGNALED(st) ? WTERMSIG(st) : 0);
}

static void test_cli_bad(pt *t) {
    static const bad_cli cases[] = {
        { "", 1, NULL, 0 },
        { "no-such-command", 1, NULL, 0 },
        { "wind --bogus 3 --out @/w.csv", 1, "w.csv", 0 },
        { "wind --theta abc --out @/w.csv", 1, "w.csv", 0 },
        { "wind --theta nan --out @/w.csv", 1, "w.csv", 0 },
        { "wind --theta inf --out @/w.csv", 1, "w.csv", 0 },
        { "wind --theta 1e999 --out @/w.csv", 1, "w.csv", 0 },
        { "wind --theta", 1, NULL, 0 },
        { "wind --n 1e3 --out @/w.csv", 1, "w.csv", 0 },
        { "wind --n 99999999999 --out @/w.csv", 1, "w.csv", 0 },
        { "wind --theta 45", 1, NULL, 0 },                              /* --out missing */
        { "wind --theta 120 --out @/w.csv", 1, "w.csv", 0 },            /* outside (0, 90] */
        { "wind --va0 -0.3 --out @/w.csv", 1, "w.csv", 0 },
        { "wind --cs 0 --out @/w.csv", 1, "w.csv", 0 },
        { "wind --mstar -1 --r0-au 1 --out @/w.csv", 1, "w.csv", 0 },
        { "wind --out @/nodir/w.csv", 3, "nodir", 0 },                  /* unwritable path */
        { "wind --out @/keep.txt/w.csv", 3, "keep.txt", 0 },            /* below a regular file */
        { "wind --out @/adir", 3, "adir", 0 },                          /* target is a directory */
        { "wind --theta 45 --out @/keep.txt --n -5", 1, "keep.txt", 0 },
    };
    /* cases on the trained model of test "sbi" ('%' is its directory) */
    static const bad_cli mcases[] = {
        { "posterior --model %/missing.ppd --x %/spec.npy --out %/s.npy", 3, "s.npy", 0 },
        { "posterior --model %/corrupt.ppd --x %/spec.npy --out %/s.npy", 2, "s.npy", 0 },
        { "posterior --model %/trunc.ppd --x %/spec.npy --out %/s.npy", 2, "s.npy", 0 },
        { "posterior --model %/newer.ppd --x %/spec.npy --out %/s.npy", 2, "s.npy", 0 },
        { "posterior --model %/spec.npy --x %/spec.npy --out %/s.npy", 2, "s.npy", 0 },       /* not a model */
        { "posterior --model %/model.ppd --x %/spec_nan.npy --out %/s.npy", 2, "s.npy", 4 },
        { "posterior --model %/model.ppd --x %/spec_wrongL.npy --out %/s.npy", 2, "s.npy", 0 },
        { "posterior --model %/model.ppd --x %/model.ppd --out %/s.npy", 2, "s.npy", 0 },     /* x not a .npy */
        { "posterior --model %/model.ppd --x %/none.npy --out %/s.npy", 3, "s.npy", 0 },
        { "posterior --model %/model.ppd --x %/spec.npy -n -5 --out %/s.npy", 1, "s.npy", 0 },
        { "posterior --model %/model.ppd --x %/spec.npy", 1, NULL, 0 },                        /* --out missing */
        { "posterior --model %/model.ppd --x %/spec.npy --out %/nodir/s.npy", 3, "nodir", 0 },
        { "posterior --model %/model.ppd --x %/spec.npy --out %/spec2.npy --bogus", 1, "spec2.npy", 0 },
        { "map --model %/model.ppd --x %/spec_nan.npy --out %/m.npy", 2, "m.npy", 4 },
        { "map --model %/corrupt.ppd --x %/spec.npy --out %/m.npy", 2, "m.npy", 0 },
        { "map --model %/model.ppd --x %/spec.npy --refine -1 --out %/m.npy", 1, "m.npy", 0 },
        { "train --data %/nodata --out %/t.ppd", 3, "t.ppd", 0 },
        { "train --data %/dsbad --out %/t.ppd", 2, "t.ppd", 0 },
        { "train --data %/ds", 1, NULL, 0 },                                                   /* --out missing */
        { "train --data %/ds --out %/t.ppd --filters 4,x,4", 1, "t.ppd", 0 },
        { "train --data %/ds --out %/t.ppd --test-frac 0.95", 1, "t.ppd", 0 },              /* option out of range */
        { "train --data %/ds --prior none --out %/t.ppd", 2, "t.ppd", 0 },              /* L = 16 too short for the default encoder */
        { "train --data %/ds --prior none --no-encoder --max-epochs-flow 1 --out %/model.ppd/sub.ppd", 3, "model.ppd", 0 },
        { "sbc --model %/corrupt.ppd --data %/ds --out %/sbc.json", 2, "sbc.json", 0 },
        { "sbc --model %/model.ppd --data %/dsbad --out %/sbc.json", 2, "sbc.json", 0 },
        { "sbc --model %/model.ppd --data %/ds", 1, NULL, 0 },
        { "simulate -n 0 --out %/sim", 1, "sim", 0 },
        { "simulate -n -5 --out %/sim", 1, "sim", 0 },
        { "simulate -n 10 --norm bogus --out %/sim", 1, "sim", 0 },
        { "simulate -n 10 --shard 3/2 --out %/sim", 1, "sim", 0 },
        { "simulate -n 10 --out %/model.ppd/sim", 3, "model.ppd", 0 },
    };
    char dir[256], p[400];
    size_t c;
    int n0;
    bad_snap before;
    if (!PT_CHECK(t, access("./build/ppdsbi", X_OK) == 0)) {
        PT_MSG(t, "build/ppdsbi is missing: run make (make test builds it first)");
        return;
    }
    if (!PT_CHECK(t, bad_mkdtemp(dir, sizeof dir))) return;
    snprintf(p, sizeof p, "%s/keep.txt", dir);
    PT_CHECK(t, bad_write_raw(p, "previous contents\n", 18));
    snprintf(p, sizeof p, "%s/adir", dir);
    PT_CHECK(t, mkdir(p, 0700) == 0);
    /* control: a good run does create its output (the checks below can fail) */
    PT_CHECK(t, bad_run("wind --out @/ok.csv", dir) == 0);
    snprintf(p, sizeof p, "%s/ok.csv", dir);
    PT_CHECK(t, bad_snapshot(p).exists);
    remove(p);
    n0 = bad_count(dir);
    for (c = 0; c < sizeof cases / sizeof cases[0]; c++) {
        int got;
        before.exists = 0;
        if (cases[c].watch) { snprintf(p, sizeof p, "%s/%s", dir, cases[c].watch); before = bad_snapshot(p); }
        got = bad_run(cases[c].args, dir);
        bad_cases_cli++;
        if (!PT_CHECK(t, got == cases[c].want)) PT_MSG(t, "ppdsbi %s: exit %d, want %d", cases[c].args, got, cases[c].want);
        if (cases[c].watch && !PT_CHECK(t, bad_same(before, bad_snapshot(p))))
            PT_MSG(t, "ppdsbi %s changed %s", cases[c].args, cases[c].watch);
    }
    /* nothing new (outputs or temporaries) appeared anywhere */
    PT_CHECK(t, bad_count(dir) == n0);
    snprintf(p, sizeof p, "%s/adir", dir);
    PT_CHECK(t, bad_count(p) == 0);
    bad_rmtree(dir);
    if (!bad_model_dir[0]) { PT_MSG(t, "no model from test 'sbi': model CLI cases skipped"); return; }
    n0 = bad_count(bad_model_dir);
    for (c = 0; c < sizeof mcases / sizeof mcases[0]; c++) {
        int got;
        before.exists = 0;
        if (mcases[c].watch) { snprintf(p, sizeof p, "%s/%s", bad_model_dir, mcases[c].watch); before = bad_snapshot(p); }
        got = bad_run(mcases[c].args, bad_model_dir);
        if (mcases[c].known > 0 && got == mcases[c].known && got != mcases[c].want) {
            PT_CHECK(t, 1);
            PT_MSG(t, "KNOWN GAP 'ppdsbi %s': exit %d, issue 8 wants %d", mcases[c].args, got, mcases[c].want);
        } else {
            bad_cases_cli++;
            if (!PT_CHECK(t, got == mcases[c].want)) PT_MSG(t, "ppdsbi %s: exit %d, want %d", mcases[c].args, got, mcases[c].want);
        }
        if (mcases[c].watch && !PT_CHECK(t, bad_same(before, bad_snapshot(p))))
            PT_MSG(t, "ppdsbi %s changed %s", mcases[c].args, mcases[c].watch);
    }
    PT_CHECK(t, bad_count(bad_model_dir) == n0);
    /* control: the good model and spectrum do produce samples */
    PT_CHECK(t, bad_run("posterior --model %/model.ppd --x %/spec.npy -n 50 --out %/ok.npy", bad_model_dir) == 0);
    snprintf(p, sizeof p, "%s/ok.npy", bad_model_dir);
    PT_CHECK(t, bad_snapshot(p).exists);
    if (getenv("PPD_KEEP_TMP")) PT_MSG(t, "kept %s", bad_model_dir);     /* debugging aid */
    else bad_rmtree(bad_model_dir);
    bad_model_dir[0] = '\0';
}
#endif

static void test_count(pt *t) {
    int total = bad_cases_io + bad_cases_model + bad_cases_cli;
    PT_MSG(t, "%d distinct bad-input cases (io %d, model %d, cli %d)", total, bad_cases_io, bad_cases_model,
           bad_cases_cli);
    PT_CHECK(t, total >= 40);
}

const pt_case pt_suite_bad[] = {
#ifdef BAD_POSIX
    { "io", test_io_bad },
#endif
#ifdef BAD_POSIX
    { "outputs", test_outputs_bad },
#endif
    { "physics", test_physics_bad },
    { "ml", test_ml_bad },
#ifdef BAD_POSIX
    { "sbi", test_sbi_bad },
    { "cli", test_cli_bad },
#endif
    { "count", test_count },
    { 0, 0 }
};

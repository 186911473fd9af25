/* >>plot tests: every document is checked by a small XML well-formedness
   checker (balanced tags, quoted attributes, valid entities, one root);
   axes carry their labels; corner plots have D(D+1)/2 panels; contours of a
   Gaussian enclose the requested probability (radius of the iso-line vs the
   closed form r = sqrt(-2 ln(1-p))); nice ticks and tick labels. */
#include "pt.h"
#include "../ppdsbi.h"
#include <stdlib.h>

/* ---- tiny XML checker ------------------------------------------------------ */
static int is_name_char(char c) {
    return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '-' || c == '_' ||
           c == ':' || c == '.';
}

/* Text (or attribute value) between s and e: '&' only as a known entity, no '<'. */
static int text_ok(const char *s, const char *e) {
    const char *c;
    for (c = s; c < e; c++) {
        if (*c == '<') return 0;
        if (*c == '&') {
            static const char *const ents[] = { "&amp;", "&lt;", "&gt;", "&quot;", "&apos;" };
            int k, ok = 0;
            for (k = 0; k < 5; k++) if (!strncmp(c, ents[k], strlen(ents[k]))) ok = 1;
            if (!ok && c[1] == '#') { const char *q = c + 2; while (q < e && *q != ';') q++; ok = q < e; }
            if (!ok) return 0;
        }
    }
    return 1;
}

/* Returns 1 if doc is well-formed; counts elements named `count_name` in *count. */
static int xml_well_formed(const char *doc, int *n_elements) {
    char stack[64][32];
    int depth = 0, roots = 0, elems = 0;
    const char *p = doc;
    while (*p) {
        if (*p != '<') {
            const char *q = strchr(p, '<');
            if (!q) q = p + strlen(p);
            if (!text_ok(p, q)) return 0;
            if (depth == 0) { const char *c; for (c = p; c < q; c++) if (*c != ' ' && *c != '\n' && *c != '\t' && *c != '\r') return 0; }
            p = q;
            continue;
        }
        if (!strncmp(p, "<?", 2)) { p = strstr(p, "?>"); if (!p) return 0; p += 2; continue; }
        if (!strncmp(p, "<!--", 4)) { p = strstr(p, "-->"); if (!p) return 0; p += 3; continue; }
        if (p[1] == '/') {
            const char *q = p + 2;
            size_t n = 0;
            while (is_name_char(q[n])) n++;
            if (depth == 0 || n == 0 || n >= 32 || strncmp(stack[depth - 1], q, n) || stack[depth - 1][n]) return 0;
            q += n;
            while (*q == ' ') q++;
            if (*q != '>') return 0;
            depth--;
            p = q + 1;
            continue;
        }
        {
            const char *q = p + 1;
            size_t n = 0;
            while (is_name_char(q[n])) n++;
            if (n == 0 || n >= 32) return 0;
            if (depth == 0) roots++;
            elems++;
            memcpy(stack[depth < 64 ? depth : 63], q, n);
            stack[depth < 64 ? depth : 63][n] = '\0';
            q += n;
            for (;;) {   /* attributes */
                const char *nm, *v;
                while (*q == ' ' || *q == '\n' || *q == '\t') q++;
                if (*q == '>') { depth++; if (depth >= 64) return 0; p = q + 1; break; }
                if (q[0] == '/' && q[1] == '>') { p = q + 2; break; }
                nm = q;
                while (is_name_char(*q)) q++;
                if (q == nm || *q != '=' || (q[1] != '"' && q[1] != '\'')) return 0;
                v = q + 2;
                q = strchr(v, q[1]);
                if (!q || !text_ok(v, q)) return 0;
                q++;
            }
        }
    }
    if (n_elements) *n_elements = elems;
    return depth == 0 && roots == 1;
}

static int count_str(const char *doc, const char *needle) {
    int n = 0;
    const char *p = doc;
    while ((p = strstr(p, needle)) != NULL) { n++; p += strlen(needle); }
    return n;
}

static char *read_all(const char *path) {
    FILE *f = fopen(path, "rb");
    long n;
    char *b;
    if (!f) return NULL;
    fseek(f, 0, SEEK_END); n = ftell(f); fseek(f, 0, SEEK_SET);
    b = (char *)malloc((size_t)n + 1);
    if (b && fread(b, 1, (size_t)n, f) != (size_t)n) { free(b); b = NULL; }
    if (b) b[n] = '\0';
    fclose(f);
    return b;
}

/* ---- tests ------------------------------------------------------------------ */

static void test_xml_checker_can_fail(pt *t) {
    PT_CHECK(t, xml_well_formed("<svg><g a=\"1\"><text>x &amp; y</text></g></svg>", NULL));
    PT_CHECK(t, !xml_well_formed("<svg><g></svg>", NULL));              /* unbalanced */
    PT_CHECK(t, !xml_well_formed("<svg><text>a & b</text></svg>", NULL)); /* raw & */
    PT_CHECK(t, !xml_well_formed("<svg><text>a < b</text></svg>", NULL));
    PT_CHECK(t, !xml_well_formed("<svg a=1></svg>", NULL));              /* unquoted */
    PT_CHECK(t, !xml_well_formed("<a></a><b></b>", NULL));               /* two roots */
    PT_CHECK(t, !xml_well_formed("<a x=\"<\"></a>", NULL));
}

static void test_escape(pt *t) {
    char out[64];
    size_t n = ppd_svg_escape("a<b & \"c\" 'd'>", out, sizeof out);
    PT_CHECK(t, !strcmp(out, "a&lt;b &amp; &quot;c&quot; &apos;d&apos;&gt;"));
    PT_CHECK(t, n == strlen(out));
    n = ppd_svg_escape("&&&&", out, 8);                  /* truncation never splits an entity */
    PT_CHECK(t, n == 20 && !strcmp(out, "&amp;"));
    ppd_svg_escape("\xce\xb8_B", out, sizeof out);       /* UTF-8 passes through */
    PT_CHECK(t, !strcmp(out, "\xce\xb8_B"));
}

static void test_nice_ticks(pt *t) {
    double tk[64], step;
    int n, k, c;
    static const double cases[][3] = {
        { 0, 1, 5 }, { -200, 200, 5 }, { 0.001234, 0.00987, 5 }, { 3.7e6, 9.1e7, 4 }, { -1, 1, 3 },
        { 17.2, 17.9, 5 }, { 0, 1000, 5 }, { 1e-9, 3e-9, 6 }, { -73.1, 5.3, 5 }
    };
    for (c = 0; c < (int)(sizeof cases / sizeof cases[0]); c++) {
        double lo = cases[c][0], hi = cases[c][1], m;
        int target = (int)cases[c][2];
        PT_OK(t, ppd_plot_nice_ticks(lo, hi, target, tk, 64, &n, &step));
        PT_CHECK(t, n >= 2 && n <= 2 * target + 1);
        m = step / pow(10.0, floor(log10(step) + 1e-12));
        PT_CHECK(t, fabs(m - 1) < 1e-9 || fabs(m - 2) < 1e-9 || fabs(m - 2.5) < 1e-9 || fabs(m - 5) < 1e-9);
        for (k = 0; k < n; k++) {
            PT_CHECK(t, tk[k] >= lo - 1e-9 * step && tk[k] <= hi + 1e-9 * step);
            PT_NEAR(t, tk[k] / step, floor(tk[k] / step + 0.5), 0, 1e-6);   /* multiples of the step */
            if (k) PT_NEAR(t, tk[k] - tk[k - 1], step, 1e-9, 0);
        }
    }
    PT_OK(t, ppd_plot_nice_ticks(0, 1, 5, tk, 64, &n, &step));
    PT_CHECK(t, n == 6 && fabs(step - 0.2) < 1e-15 && tk[5] == 1.0);
    PT_EQ_STATUS(t, ppd_plot_nice_ticks(1, 1, 5, tk, 64, &n, &step), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_plot_nice_ticks(0, NAN, 5, tk, 64, &n, &step), PPD_ERR_INVALID_ARG);
}

static void test_format_tick(pt *t) {
    char b[32];
    ppd_plot_format_tick(0.25, 0.05, b, sizeof b); PT_CHECK(t, !strcmp(b, "0.25"));
    ppd_plot_format_tick(0.5, 0.25, b, sizeof b); PT_CHECK(t, !strcmp(b, "0.50"));
    ppd_plot_format_tick(1500, 500, b, sizeof b); PT_CHECK(t, !strcmp(b, "1500"));
    ppd_plot_format_tick(-200, 100, b, sizeof b); PT_CHECK(t, !strcmp(b, "-200"));
    ppd_plot_format_tick(1e-5, 1e-5, b, sizeof b); PT_CHECK(t, !strcmp(b, "1e-5"));
    ppd_plot_format_tick(250000, 50000, b, sizeof b); PT_CHECK(t, !strcmp(b, "2.5e5"));
    ppd_plot_format_tick(0, 0.1, b, sizeof b); PT_CHECK(t, !strcmp(b, "0"));
    ppd_plot_format_tick(17.4, 0.2, b, sizeof b); PT_CHECK(t, !strcmp(b, "17.4"));
}

static void test_axes_labelled(pt *t) {
    ppd_svg svg;
    ppd_plot_axes ax;
    ppd_plot_axes_desc ad;
    ppd_plot_style st;
    double x[50], y[50], e[11], h[10];
    int i, nel = 0;
    memset(&ad, 0, sizeof ad); memset(&st, 0, sizeof st);
    for (i = 0; i < 50; i++) { x[i] = -200 + 8.0 * i; y[i] = exp(-x[i] * x[i] / 5000.0); }
    for (i = 0; i <= 10; i++) e[i] = -200 + 40.0 * i;
    for (i = 0; i < 10; i++) h[i] = 0.1 * i;
    PT_OK(t, ppd_svg_begin(&svg, 500, 380, NULL, NULL));
    ad.x = 80; ad.y = 40; ad.w = 380; ad.h = 270;
    ad.xmin = -200; ad.xmax = 200; ad.ymin = 0; ad.ymax = 1.1;
    ad.xlabel = "v [km/s]"; ad.ylabel = "flux & <norm>"; ad.title = "[O I] 6300 \xc3\x85";
    PT_OK(t, ppd_plot_axes_begin(&ax, &svg, &ad, NULL));
    st.label = "model \"A\"";
    PT_OK(t, ppd_plot_line(&ax, x, y, 50, &st));
    st.label = "hist"; st.color = "#d62728";
    PT_OK(t, ppd_plot_step(&ax, e, h, 10, &st));
    st.label = NULL; st.marker = 3;
    PT_OK(t, ppd_plot_points(&ax, x, y, 50, &st));
    PT_OK(t, ppd_plot_band(&ax, x, y, y, 50, &st));
    PT_OK(t, ppd_plot_vline(&ax, 0.0, &st));
    PT_OK(t, ppd_plot_hline(&ax, 0.5, &st));
    PT_OK(t, ppd_plot_text(&ax, 0, 1.0, "peak <1>", "middle", NULL));
    st.color = "\"/><script>"; st.label = "bad <colour>"; st.dash = "3\",1";   /* must not break the markup */
    PT_OK(t, ppd_plot_line(&ax, x, y, 50, &st));
    ppd_svg_text(&svg, 10, 10, "x", 10, "\"><b", 0.0, "red\"");
    PT_OK(t, ppd_plot_axes_end(&ax));
    PT_OK(t, ppd_svg_end(&svg, NULL));
    PT_CHECK(t, xml_well_formed(svg.buf, &nel));
    PT_CHECK(t, nel > 20);
    PT_CHECK(t, strstr(svg.buf, ">v [km/s]</text>") != NULL);
    PT_CHECK(t, strstr(svg.buf, ">flux &amp; &lt;norm&gt;</text>") != NULL);
    PT_CHECK(t, strstr(svg.buf, "rotate(-90") != NULL);              /* y label rotated */
    PT_CHECK(t, strstr(svg.buf, ">model &quot;A&quot;</text>") != NULL); /* legend */
    PT_CHECK(t, strstr(svg.buf, ">-200</text>") && strstr(svg.buf, ">200</text>") && strstr(svg.buf, ">0.4</text>"));
    PT_CHECK(t, count_str(svg.buf, "class=\"panel\"") == 1);
    ppd_svg_free(&svg);
}

static void test_log_axes(pt *t) {
    ppd_svg svg;
    ppd_plot_axes ax;
    ppd_plot_axes_desc ad;
    double x[5] = { 1, 10, 100, 1000, 10000 }, y[5] = { 1e-3, -1, 1e-1, 1, 10 };
    memset(&ad, 0, sizeof ad);
    PT_OK(t, ppd_svg_begin(&svg, 400, 300, NULL, NULL));
    ad.x = 60; ad.y = 20; ad.w = 300; ad.h = 220;
    ad.xmin = 1; ad.xmax = 1e4; ad.ymin = 1e-3; ad.ymax = 10; ad.xlog = 1; ad.ylog = 1;
    ad.xlabel = "L_X [erg/s]"; ad.ylabel = "loss";
    PT_OK(t, ppd_plot_axes_begin(&ax, &svg, &ad, NULL));
    PT_NEAR(t, ppd_plot_px(&ax, 100.0), 60 + 150, 1e-12, 0);   /* 100 is mid-way on [1, 1e4] */
    PT_CHECK(t, isnan(ppd_plot_py(&ax, -1.0)));
    PT_OK(t, ppd_plot_line(&ax, x, y, 5, NULL));                 /* the negative value breaks the line */
    PT_OK(t, ppd_plot_axes_end(&ax));
    PT_OK(t, ppd_svg_end(&svg, NULL));
    PT_CHECK(t, xml_well_formed(svg.buf, NULL));
    PT_CHECK(t, count_str(svg.buf, "<tspan") >= 5 + 4);          /* 10^0..10^4 and 10^-3..10^1 */
    PT_CHECK(t, count_str(svg.buf, "M") >= 2);
    ppd_svg_free(&svg);
    /* bad axes */
    PT_OK(t, ppd_svg_begin(&svg, 400, 300, NULL, NULL));
    ad.xmin = 0;
    PT_EQ_STATUS(t, ppd_plot_axes_begin(&ax, &svg, &ad, NULL), PPD_ERR_INVALID_ARG);
    ad.xmin = 1; ad.w = 0;
    PT_EQ_STATUS(t, ppd_plot_axes_begin(&ax, &svg, &ad, NULL), PPD_ERR_INVALID_ARG);
    ppd_svg_free(&svg);
}

static void test_marching_squares_ramp(pt *t) {
    /* z = x on a 10 x 6 grid over [0,10] x [0,6]: the iso-line z = 4.3 is x = 4.3 */
    double z[60], seg[400];
    size_t n, k;
    int ix, iy;
    for (iy = 0; iy < 6; iy++) for (ix = 0; ix < 10; ix++) z[iy * 10 + ix] = ix + 0.5;
    PT_OK(t, ppd_plot_contour_segments(z, 10, 6, 0, 10, 0, 6, 4.3, seg, 100, &n));
    PT_CHECK(t, n == 5);   /* one segment per row of cells */
    for (k = 0; k < n; k++) {
        PT_NEAR(t, seg[4 * k], 4.3, 0, 1e-12);
        PT_NEAR(t, seg[4 * k + 2], 4.3, 0, 1e-12);
        PT_NEAR(t, fabs(seg[4 * k + 3] - seg[4 * k + 1]), 1.0, 0, 1e-12);
    }
    PT_OK(t, ppd_plot_contour_segments(z, 10, 6, 0, 10, 0, 6, 100.0, seg, 100, &n));
    PT_CHECK(t, n == 0);
}

static void test_contour_gaussian_probability(pt *t) {
    /* exact cell masses of a standard 2-D Gaussian on [-5,5]^2 */
    enum { NG = 100 };
    static const double probs[3] = { 0.68, 0.95, 0.99 };
    double *z = (double *)malloc(sizeof(double) * NG * NG), thr[3], *seg = (double *)malloc(sizeof(double) * 4 * 4000);
    double cdf[NG + 1], tot = 0;
    int i, j, k;
    for (i = 0; i <= NG; i++) cdf[i] = 0.5 * erfc(-(-5.0 + 10.0 * i / NG) / sqrt(2.0));
    for (j = 0; j < NG; j++)
        for (i = 0; i < NG; i++) { z[j * NG + i] = (cdf[i + 1] - cdf[i]) * (cdf[j + 1] - cdf[j]); tot += z[j * NG + i]; }
    PT_OK(t, ppd_plot_hpd_thresholds(z, NG * NG, probs, 3, thr, NULL, NULL));
    PT_CHECK(t, thr[0] > thr[1] && thr[1] > thr[2]);
    for (k = 0; k < 3; k++) {
        double r_true = sqrt(-2.0 * log(1.0 - probs[k])), above = 0, rmin = 1e9, rmax = 0;
        size_t n, s;
        for (i = 0; i < NG * NG; i++) if (z[i] >= thr[k]) above += z[i];
        /* the cells above the threshold hold p (within one cell ring's mass) */
        PT_NEAR(t, above / tot, probs[k], 0, 2e-3);
        PT_OK(t, ppd_plot_contour_segments(z, NG, NG, -5, 5, -5, 5, thr[k], seg, 4000, &n));
        PT_CHECK(t, n > 20 && n <= 4000);
        for (s = 0; s < n && s < 4000; s++) {
            double r0 = hypot(seg[4 * s], seg[4 * s + 1]), r1 = hypot(seg[4 * s + 2], seg[4 * s + 3]);
            rmin = fmin(rmin, fmin(r0, r1)); rmax = fmax(rmax, fmax(r0, r1));
        }
        PT_NEAR(t, rmin, r_true, 0, 0.03);
        PT_NEAR(t, rmax, r_true, 0, 0.03);
        PT_MSG(t, "p=%.2f: contour radius %.4f..%.4f, closed form %.4f", probs[k], rmin, rmax, r_true);
    }
    /* from samples: histogram + smoothing, as the corner plot does */
    {
        ppd_rng rng;
        size_t n = pt_quick ? 20000 : 200000, m, s;
        double *xy = (double *)malloc(sizeof(double) * 2 * n), zz[40 * 40];
        ppd_rng_seed(&rng, 5, 0);
        for (m = 0; m < 2 * n; m++) xy[m] = ppd_rng_normal(&rng);
        PT_OK(t, ppd_plot_hist2d(xy, xy + 1, n, 2, -4.5, 4.5, -4.5, 4.5, 40, 40, 1.0, zz, NULL, NULL));
        PT_OK(t, ppd_plot_hpd_thresholds(zz, 40 * 40, probs, 2, thr, NULL, NULL));
        for (k = 0; k < 2; k++) {
            size_t ns;
            double r_true = sqrt(-2.0 * log(1.0 - probs[k])), rs = 0;
            PT_OK(t, ppd_plot_contour_segments(zz, 40, 40, -4.5, 4.5, -4.5, 4.5, thr[k], seg, 4000, &ns));
            for (s = 0; s < ns; s++) rs += hypot(seg[4 * s], seg[4 * s + 1]);
            PT_NEAR(t, rs / (double)ns, r_true, 0.06, 0);
        }
        free(xy);
    }
    free(z); free(seg);
}

static void corner_data(double *x, size_t n, int D, uint64_t seed, double shift) {
    ppd_rng rng;
    size_t i;
    int j;
    ppd_rng_seed(&rng, seed, 0);
    for (i = 0; i < n; i++) {
        double c = ppd_rng_normal(&rng);
        for (j = 0; j < D; j++) x[i * (size_t)D + (size_t)j] = shift + 0.6 * c + 0.8 * ppd_rng_normal(&rng) + j;
    }
}

static void test_corner_panels(pt *t) {
    static const char *const labels[3] = { "v_A [km/s]", "c_s [km/s]", "\xce\xb8_B [deg]" };
    double *x = (double *)malloc(sizeof(double) * 3000 * 3), *y = (double *)malloc(sizeof(double) * 3000 * 3);
    double truth[3] = { 0.1, 1.2, 1.9 };
    ppd_plot_corner_desc cd;
    ppd_plot_corner_set sets[2];
    ppd_svg svg;
    double w, h;
    char *doc;
    int D;
    corner_data(x, 3000, 3, 1, 0.0);
    corner_data(y, 3000, 3, 2, 0.3);
    memset(&cd, 0, sizeof cd); memset(sets, 0, sizeof sets);
    sets[0].x = x; sets[0].n = 3000; sets[0].label = "prior";
    sets[1].x = y; sets[1].n = 3000; sets[1].label = "encoded"; sets[1].color = "#d62728";
    cd.sets = sets; cd.n_sets = 2; cd.labels = labels; cd.truth = truth; cd.title = "corner";
    for (D = 1; D <= 3; D++) {
        cd.D = D;
        ppd_plot_corner_size(&cd, &w, &h);
        PT_OK(t, ppd_svg_begin(&svg, w, h, NULL, NULL));
        PT_OK(t, ppd_plot_corner(&svg, 0, 0, &cd, NULL));
        PT_OK(t, ppd_svg_end(&svg, NULL));
        PT_CHECK(t, xml_well_formed(svg.buf, NULL));
        PT_CHECK(t, svg.n_panels == D * (D + 1) / 2);
        PT_CHECK(t, count_str(svg.buf, "class=\"panel\"") == D * (D + 1) / 2);
        PT_CHECK(t, count_str(svg.buf, "class=\"contour\"") == 2 * 3 * D * (D - 1) / 2);
        if (D == 3) {
            PT_CHECK(t, strstr(svg.buf, ">\xce\xb8_B [deg]</text>") != NULL);
            PT_CHECK(t, count_str(svg.buf, ">c_s [km/s]</text>") == 2);   /* bottom x label and left y label */
        }
        ppd_svg_free(&svg);
    }
    /* save through the file helper and read back */
    cd.D = 3;
    PT_OK(t, ppd_plot_corner_save("/tmp/ppdsbi_test_corner.svg", &cd, NULL));
    doc = read_all("/tmp/ppdsbi_test_corner.svg");
    PT_CHECK(t, doc && xml_well_formed(doc, NULL) && count_str(doc, "class=\"panel\"") == 6);
    free(doc);
    remove("/tmp/ppdsbi_test_corner.svg");
    cd.n_sets = 0;
    PT_EQ_STATUS(t, ppd_plot_corner_save("/tmp/ppdsbi_test_corner.svg", &cd, NULL), PPD_ERR_INVALID_ARG);
    free(x); free(y);
}

static void test_figures(pt *t) {
    static const char *const names[4] = { "v_A", "c_s", "R_in [au]", "inc [deg]" };
    int hist[4 * 10], i, c;
    double expect[10], v[200], xs[3 * 200], xm[3 * 200], p[4] = { 0.5, 0.01, 1e-5, 0.9 };
    double tr[30], va[30], lev[9], cov[4 * 9], hpd[9], ta[11], te[11];
    ppd_plot_curve cur[2];
    ppd_plot_curve_panel pan[2];
    char *doc;
    for (i = 0; i < 40; i++) hist[i] = 20 + (i * 7) % 11;
    for (i = 0; i < 10; i++) expect[i] = 25;
    PT_OK(t, ppd_plot_fig_sbc("/tmp/ppdsbi_test_fig4.svg", 4, names, 10, hist, expect, 12, 38, p, 250, NULL));
    doc = read_all("/tmp/ppdsbi_test_fig4.svg");
    PT_CHECK(t, doc && xml_well_formed(doc, NULL) && count_str(doc, "class=\"panel\"") == 4);
    PT_CHECK(t, doc && strstr(doc, "R_in [au]  (p = 1e-05)") != NULL && strstr(doc, ">count</text>"));
    free(doc);
    for (i = 0; i < 200; i++) {
        v[i] = -300 + 3.0 * i;
        for (c = 0; c < 3; c++) {
            xs[c * 200 + i] = exp(-pow(v[i] - 20 * c, 2) / 3000.0);
            xm[c * 200 + i] = exp(-pow(v[i] - 20 * c - 3, 2) / 3100.0);
        }
    }
    PT_OK(t, ppd_plot_fig_spectra("/tmp/ppdsbi_test_fig3.svg", 3, 200, v, xs, xm, NULL, NULL, NULL));
    doc = read_all("/tmp/ppdsbi_test_fig3.svg");
    PT_CHECK(t, doc && xml_well_formed(doc, NULL) && count_str(doc, "class=\"panel\"") == 6);
    PT_CHECK(t, doc && count_str(doc, ">v [km/s]</text>") == 3 && strstr(doc, ">MAP model</text>"));
    free(doc);
    for (i = 0; i < 30; i++) { tr[i] = 2.0 * exp(-0.1 * i) + 0.1; va[i] = tr[i] * 1.1; }
    memset(cur, 0, sizeof cur); memset(pan, 0, sizeof pan);
    cur[0].y = tr; cur[0].n = 30; cur[0].label = "train";
    cur[1].y = va; cur[1].n = 30; cur[1].label = "validation";
    pan[0].title = "encoder"; pan[0].curves = cur; pan[0].n_curves = 2; pan[0].ylog = 1; pan[0].ylabel = "MSE";
    pan[1].title = "flow"; pan[1].curves = cur; pan[1].n_curves = 2; pan[1].ylabel = "-log q";
    PT_OK(t, ppd_plot_fig_curves("/tmp/ppdsbi_test_curves.svg", pan, 2, NULL));
    doc = read_all("/tmp/ppdsbi_test_curves.svg");
    PT_CHECK(t, doc && xml_well_formed(doc, NULL) && count_str(doc, "class=\"panel\"") == 2);
    PT_CHECK(t, doc && count_str(doc, ">epoch</text>") == 2 && count_str(doc, ">validation</text>") == 2);
    free(doc);
    for (i = 0; i < 9; i++) { lev[i] = 0.1 * (i + 1); hpd[i] = lev[i] * 0.9; for (c = 0; c < 4; c++) cov[c * 9 + i] = lev[i]; }
    for (i = 0; i < 11; i++) ta[i] = te[i] = 0.1 * i;
    PT_OK(t, ppd_plot_fig_coverage("/tmp/ppdsbi_test_cov.svg", 4, names, lev, 9, cov, hpd, ta, te, 11, NULL));
    doc = read_all("/tmp/ppdsbi_test_cov.svg");
    PT_CHECK(t, doc && xml_well_formed(doc, NULL) && strstr(doc, ">expected coverage</text>") && strstr(doc, ">TARP</text>"));
    free(doc);
    remove("/tmp/ppdsbi_test_fig4.svg"); remove("/tmp/ppdsbi_test_fig3.svg");
    remove("/tmp/ppdsbi_test_curves.svg"); remove("/tmp/ppdsbi_test_cov.svg");
    PT_EQ_STATUS(t, ppd_plot_fig_sbc("/tmp/x.svg", 0, names, 10, hist, expect, 1, 2, NULL, 1, NULL), PPD_ERR_INVALID_ARG);
}

/* Fig. 4b from the library: a panel per parameter, axes named, KS p in the titles. */
static void test_fig_dap(pt *t) {
    static const char *const names[2] = { "v_A [km/s]", "R_in [au]" };
    double edges[2 * 6], ks[2] = { 0.37, 2e-4 };
    int hp[2 * 5] = { 1, 4, 9, 4, 1, 2, 3, 4, 3, 2 }, hd[2 * 5] = { 2, 4, 7, 5, 1, 0, 1, 12, 1, 0 }, i;
    char *doc;
    for (i = 0; i < 6; i++) { edges[i] = -1.0 + 0.4 * i; edges[6 + i] = 0.1 * i; }
    PT_OK(t, ppd_plot_fig_dap("/tmp/ppdsbi_test_dap.svg", 2, names, 5, edges, hp, hd, ks, 19, NULL));
    doc = read_all("/tmp/ppdsbi_test_dap.svg");
    PT_CHECK(t, doc && xml_well_formed(doc, NULL) && count_str(doc, "class=\"panel\"") == 2);
    PT_CHECK(t, doc && strstr(doc, ">v_A [km/s]</text>") && strstr(doc, ">R_in [au]</text>"));
    PT_CHECK(t, doc && strstr(doc, ">KS p = 0.37</text>") && strstr(doc, ">KS p = 0.0002</text>"));
    PT_CHECK(t, doc && count_str(doc, ">count</text>") == 2 && strstr(doc, "data-averaged posterior (one draw per case)"));
    free(doc);
    remove("/tmp/ppdsbi_test_dap.svg");
    edges[3] = edges[2];   /* not increasing */
    PT_EQ_STATUS(t, ppd_plot_fig_dap("/tmp/x.svg", 2, names, 5, edges, hp, hd, ks, 19, NULL), PPD_ERR_INVALID_ARG);
}

/* `ppdsbi plot dap` on an sbc.json written by the library. Needs build/ppdsbi
   (PPDSBI_BIN overrides the path, as in test_sbi.c). */
static int run_cli(const char *args) {
    char cmd[1024];
    const char *bin = getenv("PPDSBI_BIN");
    snprintf(cmd, sizeof cmd, "%s %s >/dev/null 2>&1", bin ? bin : "./build/ppdsbi", args);
    return system(cmd);
}

static void test_cli_dap(pt *t) {
    static const char *const names[2] = { "v_A [km/s]", "inc [deg]" };
    const char *json = "/tmp/ppdsbi_test_dap.json", *svg = "/tmp/ppdsbi_test_dap_cli.svg";
    ppd_sbc s;
    ppd_rng r;
    FILE *f;
    char *doc;
    int i;
    f = fopen(getenv("PPDSBI_BIN") ? getenv("PPDSBI_BIN") : "./build/ppdsbi", "rb");
    if (!PT_CHECK(t, f != NULL)) { PT_MSG(t, "build/ppdsbi is missing: run make (make test builds it first)"); return; }
    fclose(f);
    ppd_rng_seed(&r, 5, 0);
    PT_OK(t, ppd_sbc_create(&s, NULL, 2, 10, NULL));
    for (i = 0; i < 50; i++) {   /* prior N(0,1); posterior = prior (calibrated, uninformative) */
        double th[2], samp[20];
        int k;
        th[0] = ppd_rng_normal(&r); th[1] = ppd_rng_normal(&r);
        for (k = 0; k < 20; k++) samp[k] = ppd_rng_normal(&r);
        PT_OK(t, ppd_sbc_add(&s, th, samp, NULL, NULL, NULL));
    }
    PT_OK(t, ppd_sbc_finish(&s, NULL));
    PT_OK(t, ppd_sbc_write_json(&s, names, json, NULL));
    remove(svg);
    PT_CHECK(t, run_cli("plot dap --sbc /tmp/ppdsbi_test_dap.json --out /tmp/ppdsbi_test_dap_cli.svg") == 0);
    doc = read_all(svg);
    PT_CHECK(t, doc && xml_well_formed(doc, NULL) && count_str(doc, "class=\"panel\"") == 2);
    PT_CHECK(t, doc && strstr(doc, ">v_A [km/s]</text>") && strstr(doc, ">inc [deg]</text>") && strstr(doc, ">KS p = "));
    free(doc);
    /* --names replaces the labels of the file */
    PT_CHECK(t, run_cli("plot dap --sbc /tmp/ppdsbi_test_dap.json --names a,b --out /tmp/ppdsbi_test_dap_cli.svg") == 0);
    doc = read_all(svg);
    PT_CHECK(t, doc && strstr(doc, ">a</text>") && strstr(doc, ">b</text>") && !strstr(doc, ">inc [deg]</text>"));
    free(doc);
    /* an sbc.json without the histograms (older writer) is refused, nothing written */
    remove(svg);
    {
        char *js = NULL, *k;
        PT_OK(t, ppd_sbc_json(&s, names, &js, NULL, NULL));
        while (js && (k = strstr(js, "\"dap_edges\"")) != NULL) k[1] = 'x';
        f = fopen(json, "wb");
        if (PT_CHECK(t, js && f)) fputs(js, f);
        if (f) fclose(f);
        free(js);
    }
    PT_CHECK(t, run_cli("plot dap --sbc /tmp/ppdsbi_test_dap.json --out /tmp/ppdsbi_test_dap_cli.svg") != 0);
    PT_CHECK(t, (f = fopen(svg, "rb")) == NULL);
    if (f) fclose(f);
    /* the other figures still read it */
    PT_CHECK(t, run_cli("plot sbc --sbc /tmp/ppdsbi_test_dap.json --out /tmp/ppdsbi_test_dap_cli.svg") == 0);
    remove(json); remove(svg);
    ppd_sbc_destroy(&s);
}

static void test_quantile_and_hist(pt *t) {
    double x[5] = { 5, 1, 4, 2, 3 }, q, z[4];
    double px[3] = { 0.1, 0.9, 0.6 }, py[3] = { 0.1, 0.9, 0.2 };
    PT_OK(t, ppd_plot_quantile(x, 5, 1, 0.5, &q, NULL, NULL)); PT_NEAR(t, q, 3.0, 0, 1e-15);
    PT_OK(t, ppd_plot_quantile(x, 5, 1, 0.25, &q, NULL, NULL)); PT_NEAR(t, q, 2.0, 0, 1e-15);
    PT_OK(t, ppd_plot_quantile(x, 5, 1, 0.9, &q, NULL, NULL)); PT_NEAR(t, q, 4.6, 0, 1e-12);
    PT_OK(t, ppd_plot_hist2d(px, py, 3, 1, 0, 1, 0, 1, 2, 2, 0.0, z, NULL, NULL));
    PT_CHECK(t, z[0] == 1 && z[1] == 1 && z[2] == 0 && z[3] == 1);
}

const pt_case pt_suite_plot[] = {
    { "xml_checker_can_fail", test_xml_checker_can_fail },
    { "escape", test_escape },
    { "nice_ticks", test_nice_ticks },
    { "format_tick", test_format_tick },
    { "axes_labelled", test_axes_labelled },
    { "log_axes", test_log_axes },
    { "marching_squares_ramp", test_marching_squares_ramp },
    { "contour_gaussian_probability", test_contour_gaussian_probability },
    { "corner_panels", test_corner_panels },
    { "figures", test_figures },
    { "fig_dap", test_fig_dap },
    { "cli_dap", test_cli_dap },
    { "quantile_and_hist", test_quantile_and_hist },
    { 0, 0 }
};

#ifndef PPD_NO_PLOT   /* the whole >>plot section is optional */
/* =========================================================================
   >>plot (implementation)
   ========================================================================= */

static const char *const ppd__plot_palette[] = {
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"
};
/* A colour goes into an attribute unescaped, so anything that could break
   the markup falls back to the palette. */
static const char *ppd__plot_color(const char *c, int k) {
    const char *q;
    if (!c || !*c || strlen(c) > 40) return ppd__plot_palette[k & 7];
    for (q = c; *q; q++)
        if (*q == '<' || *q == '>' || *q == '&' || *q == '"' || *q == '\'' || (unsigned char)*q < 0x20)
            return ppd__plot_palette[k & 7];
    return c;
}
#define PPD__PLOT_COLOR(st, k) ppd__plot_color((st) ? (st)->color : NULL, (k))

/* ---- document ------------------------------------------------------------ */

static void ppd__svg_put(ppd_svg *svg, const char *s, size_t n) {
    if (!svg || svg->failed) return;
    if (svg->len + n + 1 > svg->cap) {
        size_t nc = svg->cap ? svg->cap : 16384;
        char *q;
        while (nc < svg->len + n + 1) nc *= 2;
        q = (char *)ppd_realloc(&svg->allocator, svg->buf, nc);
        if (!q) { svg->failed = 1; return; }
        svg->buf = q; svg->cap = nc;
    }
    memcpy(svg->buf + svg->len, s, n);
    svg->len += n;
    svg->buf[svg->len] = '\0';
}

static void ppd__svg_vprintf(ppd_svg *svg, const char *fmt, va_list ap) {
    char tmp[1024];
    int n;
    va_list ap2;
    va_copy(ap2, ap);
    n = vsnprintf(tmp, sizeof tmp, fmt, ap2);
    va_end(ap2);
    if (n < 0) { svg->failed = 1; return; }
    if ((size_t)n < sizeof tmp) { ppd__svg_put(svg, tmp, (size_t)n); return; }
    {
        char *big = (char *)ppd_malloc(&svg->allocator, (size_t)n + 1);
        if (!big) { svg->failed = 1; return; }
        vsnprintf(big, (size_t)n + 1, fmt, ap);
        ppd__svg_put(svg, big, (size_t)n);
        ppd_free(&svg->allocator, big);
    }
}

PPD_API void ppd_svg_rawf(ppd_svg *svg, const char *fmt, ...) {
    va_list ap;
    if (!svg || svg->failed) return;
    va_start(ap, fmt);
    ppd__svg_vprintf(svg, fmt, ap);
    va_end(ap);
}

PPD_API size_t ppd_svg_escape(const char *in, char *out, size_t cap) {
    size_t need = 0, w = 0;
    int full = 0;
    const char *c;
    if (!in) in = "";
    for (c = in; *c; c++) {
        const char *rep = NULL;
        char one[2];
        size_t rl;
        switch (*c) {
        case '&': rep = "&amp;"; break;
        case '<': rep = "&lt;"; break;
        case '>': rep = "&gt;"; break;
        case '"': rep = "&quot;"; break;
        case '\'': rep = "&apos;"; break;
        default:
            /* control characters other than tab/newline are not allowed in XML 1.0 */
            if ((unsigned char)*c < 0x20 && *c != '\t' && *c != '\n') rep = " ";
            break;
        }
        if (!rep) { one[0] = *c; one[1] = '\0'; rep = one; }
        rl = strlen(rep);
        /* stop writing once something does not fit: never a partial entity */
        if (out && !full && w + rl < cap) { memcpy(out + w, rep, rl); w += rl; }
        else full = 1;
        need += rl;
    }
    if (out && cap > 0) out[w] = '\0';
    return need;
}

static void ppd__svg_put_escaped(ppd_svg *svg, const char *text) {
    char small[512];
    size_t need = ppd_svg_escape(text, small, sizeof small);
    if (need < sizeof small) { ppd__svg_put(svg, small, need); return; }
    {
        char *big = (char *)ppd_malloc(&svg->allocator, need + 1);
        if (!big) { svg->failed = 1; return; }
        ppd_svg_escape(text, big, need + 1);
        ppd__svg_put(svg, big, need);
        ppd_free(&svg->allocator, big);
    }
}

PPD_API ppd_status ppd_svg_begin(ppd_svg *svg, double width, double height, const ppd_allocator *a, ppd_err *err) {
    if (!svg) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "svg_begin: svg is NULL");
    memset(svg, 0, sizeof *svg);
    if (!(width > 0 && height > 0 && width < 1e6 && height < 1e6))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "svg_begin: size %g x %g px, want positive", width, height);
    if (a) svg->allocator = *a;
    svg->width = width; svg->height = height;
    ppd_svg_rawf(svg, "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
                 "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%.0f\" height=\"%.0f\" "
                 "viewBox=\"0 0 %.0f %.0f\" font-family=\"DejaVu Sans, Helvetica, Arial, sans-serif\">\n"
                 "<rect x=\"0\" y=\"0\" width=\"%.0f\" height=\"%.0f\" fill=\"white\"/>\n",
                 width, height, width, height, width, height);
    if (svg->failed) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "svg_begin: out of memory");
    return PPD_OK;
}

PPD_API void ppd_svg_text(ppd_svg *svg, double x, double y, const char *text, double size, const char *anchor,
                          double rotate, const char *color) {
    if (!svg || !text || svg->failed) return;
    if (size <= 0) size = 11;
    ppd_svg_rawf(svg, "<text x=\"%.2f\" y=\"%.2f\" font-size=\"%.1f\" fill=\"%s\"", x, y, size,
                 color ? ppd__plot_color(color, 0) : "#222");
    if (anchor && (!strcmp(anchor, "start") || !strcmp(anchor, "middle") || !strcmp(anchor, "end")))
        ppd_svg_rawf(svg, " text-anchor=\"%s\"", anchor);
    if (rotate != 0.0) ppd_svg_rawf(svg, " transform=\"rotate(%.1f %.2f %.2f)\"", rotate, x, y);
    ppd__svg_put(svg, ">", 1);
    ppd__svg_put_escaped(svg, text);
    ppd__svg_put(svg, "</text>\n", 8);
}

PPD_API ppd_status ppd_svg_end(ppd_svg *svg, ppd_err *err) {
    if (!svg) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "svg_end: svg is NULL");
    if (!svg->closed) { ppd__svg_put(svg, "</svg>\n", 7); svg->closed = 1; }
    if (svg->failed) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "svg: out of memory while building the document");
    return PPD_OK;
}

PPD_API ppd_status ppd_svg_save(ppd_svg *svg, const char *path, ppd_err *err) {
    if (!path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "svg_save: path is NULL");
    PPD__TRY(ppd_svg_end(svg, err));
    return ppd_io_write_atomic(path, svg->buf, svg->len, err);
}

PPD_API void ppd_svg_free(ppd_svg *svg) {
    if (!svg) return;
    ppd_free(&svg->allocator, svg->buf);
    memset(svg, 0, sizeof *svg);
}

/* ---- ticks ------------------------------------------------------------- */

PPD_API ppd_status ppd_plot_nice_ticks(double lo, double hi, int target, double *ticks, int max, int *n, double *step) {
    double span, raw, mag, f, st, t0;
    int k, cnt = 0;
    if (!n || !isfinite(lo) || !isfinite(hi) || !(hi > lo) || max < 1) {
        if (n) *n = 0;
        return PPD_ERR_INVALID_ARG;
    }
    if (target < 2) target = 2;
    span = hi - lo;
    raw = span / (double)target;
    mag = pow(10.0, floor(log10(raw)));
    f = raw / mag;
    /* the smallest nice step >= raw * 0.8 (keeps roughly `target` ticks) */
    if (f <= 1.2) st = 1.0;
    else if (f <= 2.2) st = 2.0;
    else if (f <= 3.0) st = 2.5;
    else if (f <= 6.0) st = 5.0;
    else st = 10.0;
    st *= mag;
    t0 = ceil(lo / st - 1e-9) * st;
    for (k = 0; cnt < max; k++) {
        double v = t0 + (double)k * st;
        if (v > hi + 1e-9 * st) break;
        if (fabs(v) < 1e-12 * st) v = 0.0;
        if (ticks) ticks[cnt] = v;
        cnt++;
        if (k > 1000) break;
    }
    *n = cnt;
    if (step) *step = st;
    return PPD_OK;
}

PPD_API void ppd_plot_format_tick(double v, double step, char *out, size_t cap) {
    double av = fabs(v);
    if (!out || cap == 0) return;
    if (v == 0.0) { snprintf(out, cap, "0"); return; }
    if (av >= 1e5 || av < 1e-3 || step < 1e-4) {
        /* scientific with enough significant digits to resolve the step */
        int sig = (int)floor(log10(av) + 1e-9) - (int)floor(log10(step) + 1e-9) + 1;
        double sm = step / pow(10.0, floor(log10(step) + 1e-9));
        char tmp[64], *e;
        if (fabs(sm - 2.5) < 1e-6) sig++;
        if (sig < 1) sig = 1;
        if (sig > 6) sig = 6;
        snprintf(tmp, sizeof tmp, "%.*e", sig - 1, v);
        /* drop "+" and leading zeros of the exponent: 1.5e+05 -> 1.5e5 */
        e = strchr(tmp, 'e');
        if (e) {
            char mant[64], *p = e + 1;
            int neg = 0, ex;
            memcpy(mant, tmp, (size_t)(e - tmp));
            mant[e - tmp] = '\0';
            if (*p == '+') p++; else if (*p == '-') { neg = 1; p++; }
            ex = atoi(p);
            snprintf(out, cap, "%se%s%d", mant, neg ? "-" : "", ex);
        } else {
            snprintf(out, cap, "%s", tmp);
        }
        return;
    }
    {
        double m = step / pow(10.0, floor(log10(step) + 1e-9));
        int dec = (int)PPD__MAX(0.0, -floor(log10(step) + 1e-9));
        if (fabs(m - 2.5) < 1e-6 && step < 10.0) dec += 1;
        if (dec > 8) dec = 8;
        snprintf(out, cap, "%.*f", dec, v);
    }
}

/* ---- axes ------------------------------------------------------------ */

static double ppd__plot_tx(const ppd_plot_axes_desc *d, double v, int isx) {
    double lo = isx ? d->xmin : d->ymin, hi = isx ? d->xmax : d->ymax, f;
    int lg = isx ? d->xlog : d->ylog;
    if (lg) {
        if (!(v > 0)) return NAN;
        f = (log10(v) - log10(lo)) / (log10(hi) - log10(lo));
    } else {
        f = (v - lo) / (hi - lo);
    }
    return isx ? d->x + f * d->w : d->y + d->h - f * d->h;
}

PPD_API double ppd_plot_px(const ppd_plot_axes *ax, double x) { return ppd__plot_tx(&ax->d, x, 1); }
PPD_API double ppd_plot_py(const ppd_plot_axes *ax, double y) { return ppd__plot_tx(&ax->d, y, 0); }

/* Minor ticks at 2..9 x 10^e inside [lo, hi] on a log axis. */
static void ppd__plot_minor_ticks(ppd_svg *svg, const ppd_plot_axes_desc *d, double lo, double hi, int e, int isx) {
    int m;
    for (m = 2; m <= 9; m++) {
        double v = (double)m * pow(10.0, (double)e), pos;
        if (v < lo || v > hi) continue;
        pos = ppd__plot_tx(d, v, isx);
        if (isx) ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"#222\" stroke-width=\"0.6\"/>\n",
                              pos, d->y + d->h, pos, d->y + d->h + 2.5);
        else ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"#222\" stroke-width=\"0.6\"/>\n",
                          d->x - 2.5, pos, d->x, pos);
    }
}

/* Tick marks and labels along one axis. */
static void ppd__plot_axis_ticks(ppd_plot_axes *ax, int isx) {
    ppd_plot_axes_desc *d = &ax->d;
    ppd_svg *svg = ax->svg;
    double lo = isx ? d->xmin : d->ymin, hi = isx ? d->xmax : d->ymax;
    int lg = isx ? d->xlog : d->ylog, target = isx ? d->n_xticks : d->n_yticks;
    int labels = isx ? !d->no_xtick_labels : !d->no_ytick_labels;
    double ticks[64], step = 1.0;
    int n = 0, k, decade_mode = 0;
    char buf[64];
    if (!isx && d->no_yticks) return;
    if (lg) {
        double l0 = log10(lo), l1 = log10(hi);
        if (l1 - l0 >= 1.0 - 1e-9) {
            int e0 = (int)ceil(l0 - 1e-9), e1 = (int)floor(l1 + 1e-9), every = 1, e;
            while ((e1 - e0) / every + 1 > 8) every++;
            decade_mode = 1;
            for (e = e0; e <= e1 && n < 64; e++) {
                if ((e - e0) % every == 0) ticks[n++] = pow(10.0, (double)e);
                if (every == 1) ppd__plot_minor_ticks(svg, d, lo, hi, e, isx);
            }
            /* the decade below the range contributes minor ticks too */
            if (every == 1) ppd__plot_minor_ticks(svg, d, lo, hi, e0 - 1, isx);
        } else {
            ppd_plot_nice_ticks(lo, hi, target, ticks, 64, &n, &step);
        }
    } else {
        ppd_plot_nice_ticks(lo, hi, target, ticks, 64, &n, &step);
    }
    for (k = 0; k < n; k++) {
        double pos = ppd__plot_tx(d, ticks[k], isx);
        if (!isfinite(pos)) continue;
        if (isx) ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"#222\" stroke-width=\"0.8\"/>\n",
                              pos, d->y + d->h, pos, d->y + d->h + 4.5);
        else ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"#222\" stroke-width=\"0.8\"/>\n",
                          d->x - 4.5, pos, d->x, pos);
        if (!labels) continue;
        if (d->tick_margin > 0) {
            double f = isx ? (pos - d->x) / d->w : (d->y + d->h - pos) / d->h;
            if (f < d->tick_margin || f > 1.0 - d->tick_margin) continue;
        }
        if (decade_mode) {
            int e = (int)floor(log10(ticks[k]) + 0.5);
            if (isx)
                ppd_svg_rawf(svg, "<text x=\"%.2f\" y=\"%.2f\" font-size=\"%.1f\" text-anchor=\"middle\" fill=\"#222\">10"
                             "<tspan dy=\"-0.45em\" font-size=\"%.1f\">%d</tspan></text>\n",
                             pos, d->y + d->h + 6.0 + d->font, d->font, 0.75 * d->font, e);
            else
                ppd_svg_rawf(svg, "<text x=\"%.2f\" y=\"%.2f\" font-size=\"%.1f\" text-anchor=\"end\" fill=\"#222\">10"
                             "<tspan dy=\"-0.45em\" font-size=\"%.1f\">%d</tspan></text>\n",
                             d->x - 6.0, pos + 0.35 * d->font, d->font, 0.75 * d->font, e);
        } else {
            ppd_plot_format_tick(ticks[k], step, buf, sizeof buf);
            if (isx) ppd_svg_text(svg, pos, d->y + d->h + 6.0 + d->font, buf, d->font, "middle", 0.0, NULL);
            else ppd_svg_text(svg, d->x - 6.0, pos + 0.35 * d->font, buf, d->font, "end", 0.0, NULL);
        }
    }
}

PPD_API ppd_status ppd_plot_axes_begin(ppd_plot_axes *ax, ppd_svg *svg, const ppd_plot_axes_desc *desc, ppd_err *err) {
    ppd_plot_axes_desc *d;
    if (!ax || !svg || !desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_axes_begin: NULL argument");
    memset(ax, 0, sizeof *ax);
    ax->svg = svg;
    ax->d = *desc;
    d = &ax->d;
    if (!(d->w > 0 && d->h > 0) || !isfinite(d->x) || !isfinite(d->y))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_axes_begin: box %g x %g px, want positive", d->w, d->h);
    if (!isfinite(d->xmin) || !isfinite(d->xmax) || !isfinite(d->ymin) || !isfinite(d->ymax))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_axes_begin: non-finite limits [%g,%g] x [%g,%g]",
                           d->xmin, d->xmax, d->ymin, d->ymax);
    if ((d->xlog && !(d->xmin > 0 && d->xmax > 0)) || (d->ylog && !(d->ymin > 0 && d->ymax > 0)))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_axes_begin: log scale needs positive limits");
    if (d->xmin > d->xmax) { double t = d->xmin; d->xmin = d->xmax; d->xmax = t; }
    if (d->ymin > d->ymax) { double t = d->ymin; d->ymin = d->ymax; d->ymax = t; }
    if (d->xmin == d->xmax) { if (d->xlog) { d->xmin /= 10; d->xmax *= 10; } else { d->xmin -= 1; d->xmax += 1; } }
    if (d->ymin == d->ymax) { if (d->ylog) { d->ymin /= 10; d->ymax *= 10; } else { d->ymin -= 1; d->ymax += 1; } }
    if (d->n_xticks <= 0) d->n_xticks = 5;
    if (d->n_yticks <= 0) d->n_yticks = 5;
    if (d->font <= 0) d->font = 10;
    ax->clip_id = ++svg->next_id;
    svg->n_panels++;
    ppd_svg_rawf(svg, "<g class=\"panel\">\n<clipPath id=\"c%d\"><rect x=\"%.2f\" y=\"%.2f\" width=\"%.2f\" height=\"%.2f\"/></clipPath>\n",
                 ax->clip_id, d->x, d->y, d->w, d->h);
    ppd__plot_axis_ticks(ax, 1);
    ppd__plot_axis_ticks(ax, 0);
    ppd_svg_rawf(svg, "<rect x=\"%.2f\" y=\"%.2f\" width=\"%.2f\" height=\"%.2f\" fill=\"none\" stroke=\"#222\" stroke-width=\"0.9\"/>\n",
                 d->x, d->y, d->w, d->h);
    if (d->xlabel)
        ppd_svg_text(svg, d->x + 0.5 * d->w, d->y + d->h + (d->no_xtick_labels ? 8.0 : 10.0) + 2.2 * d->font,
                     d->xlabel, d->font + 1, "middle", 0.0, NULL);
    if (d->ylabel) {
        /* leave room for the longest tick label (about 4.5 characters) */
        double off = d->no_ytick_labels ? 10.0 + d->font : 12.0 + 3.4 * d->font;
        ppd_svg_text(svg, d->x - off, d->y + 0.5 * d->h, d->ylabel, d->font + 1, "middle", -90.0, NULL);
    }
    if (d->title) ppd_svg_text(svg, d->x + 0.5 * d->w, d->y - 6.0, d->title, d->font + 2, "middle", 0.0, NULL);
    if (svg->failed) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_axes_begin: out of memory");
    return PPD_OK;
}

PPD_API ppd_status ppd_plot_axes_end(ppd_plot_axes *ax) {
    ppd_plot_axes_desc *d;
    ppd_svg *svg;
    int k, nl = 0;
    double bw = 0, bh, x0, y0, fs;
    if (!ax || !ax->svg) return PPD_ERR_INVALID_ARG;
    d = &ax->d; svg = ax->svg;
    fs = d->font;
    for (k = 0; k < ax->n_legend; k++) {
        double wl = 0.56 * fs * (double)strlen(ax->legend[k].label);
        if (wl > bw) bw = wl;
        nl++;
    }
    if (nl && d->legend >= 0) {
        bw += 34; bh = (double)nl * (fs + 5) + 6;
        x0 = (d->legend == 1 || d->legend == 3) ? d->x + 6 : d->x + d->w - bw - 6;
        y0 = (d->legend >= 2) ? d->y + d->h - bh - 6 : d->y + 6;
        ppd_svg_rawf(svg, "<g class=\"legend\"><rect x=\"%.2f\" y=\"%.2f\" width=\"%.2f\" height=\"%.2f\" fill=\"white\" "
                     "fill-opacity=\"0.85\" stroke=\"#999\" stroke-width=\"0.6\"/>\n", x0, y0, bw, bh);
        for (k = 0; k < ax->n_legend; k++) {
            const ppd_plot_style *st = &ax->legend[k];
            double yy = y0 + 3 + ((double)k + 0.5) * (fs + 5);
            const char *col = PPD__PLOT_COLOR(st, k);
            if (ax->legend_kind[k] == 1)
                ppd_svg_rawf(svg, "<circle cx=\"%.2f\" cy=\"%.2f\" r=\"%.1f\" fill=\"%s\"/>\n", x0 + 16, yy,
                             st->marker > 0 ? st->marker + 0.5 : 2.5, col);
            else if (ax->legend_kind[k] == 2)
                ppd_svg_rawf(svg, "<rect x=\"%.2f\" y=\"%.2f\" width=\"20\" height=\"%.1f\" fill=\"%s\" fill-opacity=\"%.2f\"/>\n",
                             x0 + 6, yy - 0.35 * fs, 0.7 * fs, col, st->opacity > 0 ? st->opacity : 0.25);
            else {
                ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"%s\" stroke-width=\"%.2f\"",
                             x0 + 6, yy, x0 + 26, yy, col, st->width > 0 ? st->width : 1.5);
                if (st->dash) {
                    ppd__svg_put(svg, " stroke-dasharray=\"", 19);
                    ppd__svg_put_escaped(svg, st->dash);
                    ppd__svg_put(svg, "\"", 1);
                }
                ppd__svg_put(svg, "/>\n", 3);
            }
            ppd_svg_text(svg, x0 + 30, yy + 0.35 * fs, st->label, fs, "start", 0.0, NULL);
        }
        ppd__svg_put(svg, "</g>\n", 5);
    }
    ppd__svg_put(svg, "</g>\n", 5);
    ax->svg = NULL;  /* the axes are finished */
    return svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

static void ppd__plot_add_legend(ppd_plot_axes *ax, const ppd_plot_style *st, int kind) {
    if (!st || !st->label || ax->n_legend >= PPD_PLOT_MAX_LEGEND) return;
    ax->legend[ax->n_legend] = *st;
    if (!st->color) ax->legend[ax->n_legend].color = ppd__plot_palette[ax->n_legend & 7];
    ax->legend_kind[ax->n_legend] = kind;
    ax->n_legend++;
}

/* Stroke attributes for a style. */
static void ppd__plot_stroke(ppd_svg *svg, const ppd_plot_style *st, const char *col) {
    ppd_svg_rawf(svg, " fill=\"none\" stroke=\"%s\" stroke-width=\"%.2f\" stroke-linejoin=\"round\" stroke-linecap=\"round\"",
                 col, st && st->width > 0 ? st->width : 1.5);
    if (st && st->opacity > 0 && st->opacity < 1) ppd_svg_rawf(svg, " stroke-opacity=\"%.2f\"", st->opacity);
    if (st && st->dash) {
        ppd__svg_put(svg, " stroke-dasharray=\"", 19);
        ppd__svg_put_escaped(svg, st->dash);
        ppd__svg_put(svg, "\"", 1);
    }
}

static ppd_status ppd__plot_check(const ppd_plot_axes *ax) {
    return ax && ax->svg ? PPD_OK : PPD_ERR_INVALID_ARG;
}

PPD_API ppd_status ppd_plot_line(ppd_plot_axes *ax, const double *x, const double *y, size_t n, const ppd_plot_style *st) {
    size_t i;
    int pen = 0;
    ppd_svg *svg;
    const char *col;
    PPD__TRY(ppd__plot_check(ax));
    if (!x || !y) return PPD_ERR_INVALID_ARG;
    svg = ax->svg;
    col = PPD__PLOT_COLOR(st, ax->n_legend);
    ppd_svg_rawf(svg, "<path clip-path=\"url(#c%d)\" d=\"", ax->clip_id);
    for (i = 0; i < n; i++) {
        double px = ppd_plot_px(ax, x[i]), py = ppd_plot_py(ax, y[i]);
        if (!isfinite(px) || !isfinite(py)) { pen = 0; continue; }
        /* keep coordinates bounded so renderers do not choke on huge values */
        px = PPD__MAX(-1e5, PPD__MIN(1e5, px)); py = PPD__MAX(-1e5, PPD__MIN(1e5, py));
        ppd_svg_rawf(svg, pen ? "L%.2f %.2f" : "M%.2f %.2f", px, py);
        pen = 1;
    }
    ppd__svg_put(svg, "\"", 1);
    ppd__plot_stroke(svg, st, col);
    ppd__svg_put(svg, "/>\n", 3);
    ppd__plot_add_legend(ax, st, 0);
    return svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_plot_step(ppd_plot_axes *ax, const double *edges, const double *values, size_t nbins,
                                 const ppd_plot_style *st) {
    size_t i;
    double base;
    ppd_svg *svg;
    const char *col;
    PPD__TRY(ppd__plot_check(ax));
    if (!edges || !values || nbins == 0) return PPD_ERR_INVALID_ARG;
    svg = ax->svg;
    col = PPD__PLOT_COLOR(st, ax->n_legend);
    base = ppd_plot_py(ax, ax->d.ylog ? ax->d.ymin : (ax->d.ymin > 0 ? ax->d.ymin : 0.0));
    base = PPD__MIN(base, ax->d.y + ax->d.h);
    ppd_svg_rawf(svg, "<path clip-path=\"url(#c%d)\" d=\"M%.2f %.2f", ax->clip_id, ppd_plot_px(ax, edges[0]), base);
    for (i = 0; i < nbins; i++) {
        double py = ppd_plot_py(ax, values[i]);
        if (!isfinite(py)) py = base;
        py = PPD__MAX(-1e5, PPD__MIN(1e5, py));
        ppd_svg_rawf(svg, "L%.2f %.2fL%.2f %.2f", ppd_plot_px(ax, edges[i]), py, ppd_plot_px(ax, edges[i + 1]), py);
    }
    ppd_svg_rawf(svg, "L%.2f %.2f\"", ppd_plot_px(ax, edges[nbins]), base);
    ppd__plot_stroke(svg, st, col);
    ppd__svg_put(svg, "/>\n", 3);
    ppd__plot_add_legend(ax, st, 0);
    return svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_plot_points(ppd_plot_axes *ax, const double *x, const double *y, size_t n, const ppd_plot_style *st) {
    size_t i;
    ppd_svg *svg;
    const char *col;
    double r;
    PPD__TRY(ppd__plot_check(ax));
    if (!x || !y) return PPD_ERR_INVALID_ARG;
    svg = ax->svg;
    col = PPD__PLOT_COLOR(st, ax->n_legend);
    r = st && st->marker > 0 ? st->marker : 2.0;
    ppd_svg_rawf(svg, "<g clip-path=\"url(#c%d)\" fill=\"%s\"", ax->clip_id, col);
    if (st && st->opacity > 0 && st->opacity < 1) ppd_svg_rawf(svg, " fill-opacity=\"%.2f\"", st->opacity);
    ppd__svg_put(svg, ">\n", 2);
    for (i = 0; i < n; i++) {
        double px = ppd_plot_px(ax, x[i]), py = ppd_plot_py(ax, y[i]);
        if (!isfinite(px) || !isfinite(py)) continue;
        if (px < ax->d.x - r || px > ax->d.x + ax->d.w + r || py < ax->d.y - r || py > ax->d.y + ax->d.h + r) continue;
        ppd_svg_rawf(svg, "<circle cx=\"%.2f\" cy=\"%.2f\" r=\"%.2f\"/>\n", px, py, r);
    }
    ppd__svg_put(svg, "</g>\n", 5);
    ppd__plot_add_legend(ax, st, 1);
    return svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_plot_band(ppd_plot_axes *ax, const double *x, const double *lo, const double *hi, size_t n,
                                 const ppd_plot_style *st) {
    size_t i;
    ppd_svg *svg;
    const char *col;
    int started = 0;
    PPD__TRY(ppd__plot_check(ax));
    if (!x || !lo || !hi || n < 2) return PPD_ERR_INVALID_ARG;
    svg = ax->svg;
    col = PPD__PLOT_COLOR(st, ax->n_legend);
    ppd_svg_rawf(svg, "<path clip-path=\"url(#c%d)\" d=\"", ax->clip_id);
    for (i = 0; i < n; i++) {
        double px = ppd_plot_px(ax, x[i]), py = ppd_plot_py(ax, hi[i]);
        if (!isfinite(px) || !isfinite(py)) continue;
        ppd_svg_rawf(svg, started ? "L%.2f %.2f" : "M%.2f %.2f", px, PPD__MAX(-1e5, PPD__MIN(1e5, py)));
        started = 1;
    }
    for (i = n; i-- > 0;) {
        double px = ppd_plot_px(ax, x[i]), py = ppd_plot_py(ax, lo[i]);
        if (!isfinite(px) || !isfinite(py)) continue;
        ppd_svg_rawf(svg, started ? "L%.2f %.2f" : "M%.2f %.2f", px, PPD__MAX(-1e5, PPD__MIN(1e5, py)));
        started = 1;
    }
    ppd_svg_rawf(svg, "Z\" fill=\"%s\" fill-opacity=\"%.2f\" stroke=\"none\"/>\n", col,
                 st && st->opacity > 0 ? st->opacity : 0.25);
    ppd__plot_add_legend(ax, st, 2);
    return svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_plot_vline(ppd_plot_axes *ax, double x, const ppd_plot_style *st) {
    double px;
    PPD__TRY(ppd__plot_check(ax));
    px = ppd_plot_px(ax, x);
    if (!isfinite(px)) return PPD_ERR_INVALID_ARG;
    ppd_svg_rawf(ax->svg, "<path clip-path=\"url(#c%d)\" d=\"M%.2f %.2fL%.2f %.2f\"", ax->clip_id, px, ax->d.y, px,
                 ax->d.y + ax->d.h);
    ppd__plot_stroke(ax->svg, st, PPD__PLOT_COLOR(st, ax->n_legend));
    ppd__svg_put(ax->svg, "/>\n", 3);
    ppd__plot_add_legend(ax, st, 0);
    return ax->svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_plot_hline(ppd_plot_axes *ax, double y, const ppd_plot_style *st) {
    double py;
    PPD__TRY(ppd__plot_check(ax));
    py = ppd_plot_py(ax, y);
    if (!isfinite(py)) return PPD_ERR_INVALID_ARG;
    ppd_svg_rawf(ax->svg, "<path clip-path=\"url(#c%d)\" d=\"M%.2f %.2fL%.2f %.2f\"", ax->clip_id, ax->d.x, py,
                 ax->d.x + ax->d.w, py);
    ppd__plot_stroke(ax->svg, st, PPD__PLOT_COLOR(st, ax->n_legend));
    ppd__svg_put(ax->svg, "/>\n", 3);
    ppd__plot_add_legend(ax, st, 0);
    return ax->svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

PPD_API ppd_status ppd_plot_text(ppd_plot_axes *ax, double x, double y, const char *text, const char *anchor,
                                 const ppd_plot_style *st) {
    double px, py;
    PPD__TRY(ppd__plot_check(ax));
    if (!text) return PPD_ERR_INVALID_ARG;
    px = ppd_plot_px(ax, x); py = ppd_plot_py(ax, y);
    if (!isfinite(px) || !isfinite(py)) return PPD_ERR_INVALID_ARG;
    ppd_svg_text(ax->svg, px, py, text, st && st->width > 0 ? st->width : 10.0, anchor, 0.0,
                 st && st->color ? st->color : NULL);
    return ax->svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

/* ---- binning, thresholds, marching squares ------------------------------ */

PPD_API ppd_status ppd_plot_quantile(const double *x, size_t n, size_t stride, double q, double *out,
                                     const ppd_allocator *a, ppd_err *err) {
    double *tmp, pos;
    size_t i, m = 0, k;
    if (!x || !out || n == 0 || stride == 0 || !(q >= 0.0 && q <= 1.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_quantile: bad arguments (n=%lu, q=%g)", (unsigned long)n, q);
    tmp = (double *)ppd_malloc(a, sizeof(double) * n);
    if (!tmp) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_quantile: out of memory");
    for (i = 0; i < n; i++) if (isfinite(x[i * stride])) tmp[m++] = x[i * stride];
    if (m == 0) { ppd_free(a, tmp); return ppd_err_set(err, PPD_ERR_NOT_FINITE, "plot_quantile: no finite values"); }
    qsort(tmp, m, sizeof *tmp, ppd__sbc_cmp_double);
    pos = q * (double)(m - 1);
    k = (size_t)floor(pos);
    *out = k + 1 < m ? tmp[k] + (pos - (double)k) * (tmp[k + 1] - tmp[k]) : tmp[m - 1];
    ppd_free(a, tmp);
    return PPD_OK;
}

/* One pass of a separable blur: n_lines lines of n cells (cell j of line i
   at i line_step + j step), each convolved with ker(2R+1), zero outside. */
static void ppd__plot_blur_pass(const double *src, double *dst, int n_lines, int n, size_t line_step, size_t step,
                                const double *ker, int R) {
    int i, j, k;
    for (i = 0; i < n_lines; i++)
        for (j = 0; j < n; j++) {
            double s = 0;
            for (k = -R; k <= R; k++) {
                int jj = j + k;
                if (jj >= 0 && jj < n) s += ker[k + R] * src[(size_t)i * line_step + (size_t)jj * step];
            }
            dst[(size_t)i * line_step + (size_t)j * step] = s;
        }
}

PPD_API ppd_status ppd_plot_hist2d(const double *x, const double *y, size_t n, size_t stride, double xlo, double xhi,
                                   double ylo, double yhi, int nx, int ny, double smooth, double *z,
                                   const ppd_allocator *a, ppd_err *err) {
    size_t i, cells;
    int k;
    if (!x || !y || !z || nx < 2 || ny < 2 || !(xhi > xlo) || !(yhi > ylo) || stride == 0)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_hist2d: bad arguments (nx=%d ny=%d box [%g,%g]x[%g,%g])",
                           nx, ny, xlo, xhi, ylo, yhi);
    cells = (size_t)nx * (size_t)ny;
    memset(z, 0, sizeof(double) * cells);
    for (i = 0; i < n; i++) {
        double u = (x[i * stride] - xlo) / (xhi - xlo) * nx, v = (y[i * stride] - ylo) / (yhi - ylo) * ny;
        if (!(u >= 0 && u < nx && v >= 0 && v < ny)) continue;
        z[(size_t)(int)v * (size_t)nx + (size_t)(int)u] += 1.0;
    }
    if (smooth > 0) {
        /* separable Gaussian, kernel truncated at 3 sigma, zero outside the box */
        int R = (int)ceil(3.0 * smooth);
        double *ker, *tmp, ks = 0;
        ker = (double *)ppd_malloc(a, sizeof(double) * (size_t)(2 * R + 1));
        tmp = (double *)ppd_malloc(a, sizeof(double) * cells);
        if (!ker || !tmp) {
            ppd_free(a, ker); ppd_free(a, tmp);
            return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_hist2d: out of memory");
        }
        for (k = -R; k <= R; k++) { ker[k + R] = exp(-0.5 * (double)(k * k) / (smooth * smooth)); ks += ker[k + R]; }
        for (k = 0; k <= 2 * R; k++) ker[k] /= ks;
        ppd__plot_blur_pass(z, tmp, ny, nx, (size_t)nx, 1, ker, R);    /* along x */
        ppd__plot_blur_pass(tmp, z, nx, ny, 1, (size_t)nx, ker, R);    /* along y */
        ppd_free(a, ker); ppd_free(a, tmp);
    }
    return PPD_OK;
}

static int ppd__plot_cmp_desc(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return x > y ? -1 : (x < y ? 1 : 0);
}

PPD_API ppd_status ppd_plot_hpd_thresholds(const double *z, size_t n, const double *probs, int nprob,
                                           double *thr, const ppd_allocator *a, ppd_err *err) {
    double *s, tot = 0, cum = 0;
    size_t i;
    int k;
    if (!z || !probs || !thr || n == 0 || nprob < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_hpd_thresholds: bad arguments");
    for (k = 0; k < nprob; k++)
        if (!(probs[k] > 0 && probs[k] <= 1))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_hpd_thresholds: probs[%d]=%g, want in (0,1]", k, probs[k]);
    s = (double *)ppd_malloc(a, sizeof(double) * n);
    if (!s) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_hpd_thresholds: out of memory");
    for (i = 0; i < n; i++) { s[i] = z[i] > 0 && isfinite(z[i]) ? z[i] : 0.0; tot += s[i]; }
    qsort(s, n, sizeof *s, ppd__plot_cmp_desc);
    for (k = 0; k < nprob; k++) thr[k] = s[0] > 0 ? s[0] : 1.0;
    if (tot > 0) {
        int done = 0;
        for (k = 0; k < nprob; k++) thr[k] = NAN;
        for (i = 0; i < n && done < nprob; i++) {
            cum += s[i];
            for (k = 0; k < nprob; k++)
                if (thr[k] != thr[k] && cum >= probs[k] * tot * (1.0 - 1e-12)) { thr[k] = s[i]; done++; }
        }
        for (k = 0; k < nprob; k++) if (thr[k] != thr[k]) thr[k] = s[n - 1];
    }
    ppd_free(a, s);
    return PPD_OK;
}

PPD_API ppd_status ppd_plot_contour_segments(const double *z, int nx, int ny, double xlo, double xhi, double ylo,
                                             double yhi, double thr, double *seg, size_t max_seg, size_t *n_seg) {
    int ix, iy;
    size_t cnt = 0;
    double dx, dy;
    if (!z || nx < 2 || ny < 2 || !n_seg || !(xhi > xlo) || !(yhi > ylo)) return PPD_ERR_INVALID_ARG;
    dx = (xhi - xlo) / nx; dy = (yhi - ylo) / ny;
    for (iy = 0; iy + 1 < ny; iy++)
        for (ix = 0; ix + 1 < nx; ix++) {
            /* corners: 0 (ix,iy) 1 (ix+1,iy) 2 (ix+1,iy+1) 3 (ix,iy+1) */
            double v[4], cx[4], cy[4], ex[4], ey[4];
            int c = 0, e, k, pairs[4], np = 0;
            v[0] = z[(size_t)iy * nx + ix]; v[1] = z[(size_t)iy * nx + ix + 1];
            v[2] = z[(size_t)(iy + 1) * nx + ix + 1]; v[3] = z[(size_t)(iy + 1) * nx + ix];
            for (k = 0; k < 4; k++) if (v[k] >= thr) c |= 1 << k;
            if (c == 0 || c == 15) continue;
            cx[0] = xlo + (ix + 0.5) * dx; cy[0] = ylo + (iy + 0.5) * dy;
            cx[1] = cx[0] + dx; cy[1] = cy[0];
            cx[2] = cx[0] + dx; cy[2] = cy[0] + dy;
            cx[3] = cx[0];      cy[3] = cy[0] + dy;
            /* crossing point on each edge e = (k, k+1 mod 4) */
            for (e = 0; e < 4; e++) {
                int k2 = (e + 1) & 3;
                double den = v[k2] - v[e], f = den != 0 ? (thr - v[e]) / den : 0.5;
                if (f < 0) f = 0;
                if (f > 1) f = 1;
                ex[e] = cx[e] + f * (cx[k2] - cx[e]);
                ey[e] = cy[e] + f * (cy[k2] - cy[e]);
            }
            /* edges crossed: those whose endpoints differ; pair them */
            {
                int crossed[4], nc = 0;
                for (e = 0; e < 4; e++) if (((c >> e) & 1) != ((c >> ((e + 1) & 3)) & 1)) crossed[nc++] = e;
                if (nc == 2) { pairs[0] = crossed[0]; pairs[1] = crossed[1]; np = 2; }
                else if (nc == 4) {
                    /* saddle (c = 5 or 10): centre above thr joins the regions of the "above" corners */
                    double ctr = 0.25 * (v[0] + v[1] + v[2] + v[3]);
                    int centre_above = ctr >= thr, corner0_above = c & 1;
                    if (centre_above == corner0_above) {
                        /* corner 0 region connects through centre: cut off corners 1 and 3 */
                        pairs[0] = 0; pairs[1] = 1; pairs[2] = 2; pairs[3] = 3;
                    } else {
                        pairs[0] = 3; pairs[1] = 0; pairs[2] = 1; pairs[3] = 2;
                    }
                    np = 4;
                }
            }
            for (k = 0; k < np; k += 2) {
                if (seg && cnt < max_seg) {
                    seg[4 * cnt + 0] = ex[pairs[k]]; seg[4 * cnt + 1] = ey[pairs[k]];
                    seg[4 * cnt + 2] = ex[pairs[k + 1]]; seg[4 * cnt + 3] = ey[pairs[k + 1]];
                }
                cnt++;
            }
        }
    *n_seg = cnt;
    return PPD_OK;
}

PPD_API ppd_status ppd_plot_contour(ppd_plot_axes *ax, const double *z, int nx, int ny, double xlo, double xhi,
                                    double ylo, double yhi, const double *thr, int nthr, const ppd_plot_style *st) {
    int k;
    size_t i, nseg = 0, cap;
    double *seg;
    ppd_svg *svg;
    const char *col;
    PPD__TRY(ppd__plot_check(ax));
    if (!z || !thr || nthr < 1) return PPD_ERR_INVALID_ARG;
    svg = ax->svg;
    col = PPD__PLOT_COLOR(st, ax->n_legend);
    cap = 2 * (size_t)nx * (size_t)ny;
    seg = (double *)ppd_malloc(&svg->allocator, sizeof(double) * 4 * cap);
    if (!seg) { svg->failed = 1; return PPD_ERR_OUT_OF_MEMORY; }
    for (k = 0; k < nthr; k++) {
        if (ppd_plot_contour_segments(z, nx, ny, xlo, xhi, ylo, yhi, thr[k], seg, cap, &nseg) != PPD_OK) {
            ppd_free(&svg->allocator, seg);
            return PPD_ERR_INVALID_ARG;
        }
        if (nseg > cap) nseg = cap;
        ppd_svg_rawf(svg, "<path class=\"contour\" clip-path=\"url(#c%d)\" d=\"", ax->clip_id);
        for (i = 0; i < nseg; i++)
            ppd_svg_rawf(svg, "M%.2f %.2fL%.2f %.2f", ppd_plot_px(ax, seg[4 * i]), ppd_plot_py(ax, seg[4 * i + 1]),
                         ppd_plot_px(ax, seg[4 * i + 2]), ppd_plot_py(ax, seg[4 * i + 3]));
        ppd__svg_put(svg, "\"", 1);
        ppd__plot_stroke(svg, st, col);
        ppd__svg_put(svg, "/>\n", 3);
    }
    ppd_free(&svg->allocator, seg);
    ppd__plot_add_legend(ax, st, 0);
    return svg->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK;
}

/* ---- corner plot --------------------------------------------------------- */

#define PPD__CORNER_LEFT 62.0
#define PPD__CORNER_BOTTOM 58.0
#define PPD__CORNER_TOP 34.0
#define PPD__CORNER_GAP 8.0

static double ppd__corner_panel(const ppd_plot_corner_desc *d) { return d->panel > 0 ? d->panel : 110.0; }

PPD_API void ppd_plot_corner_size(const ppd_plot_corner_desc *d, double *width, double *height) {
    double P = ppd__corner_panel(d), D = d ? (double)d->D : 1.0;
    double side = D * P + (D - 1) * PPD__CORNER_GAP;
    if (width) *width = PPD__CORNER_LEFT + side + (D > 2 ? 20.0 : 190.0);   /* D <= 2: legend on the right */
    if (height) *height = PPD__CORNER_TOP + side + PPD__CORNER_BOTTOM;
}

/* Axis range of each parameter: the given box, else the 0.5%..99.5%
   quantiles over all sets (and the truth), padded by 5%. */
static ppd_status ppd__corner_ranges(const ppd_plot_corner_desc *d, double *lo, double *hi, const ppd_allocator *a,
                                     ppd_err *err) {
    int D = d->D, j, s;
    for (j = 0; j < D; j++) {
        if (d->lo && d->hi) { lo[j] = d->lo[j]; hi[j] = d->hi[j]; }
        else {
            lo[j] = INFINITY; hi[j] = -INFINITY;
            for (s = 0; s < d->n_sets; s++) {
                double q0, q1;
                PPD__TRY(ppd_plot_quantile(d->sets[s].x + j, d->sets[s].n, (size_t)D, 0.005, &q0, a, err));
                PPD__TRY(ppd_plot_quantile(d->sets[s].x + j, d->sets[s].n, (size_t)D, 0.995, &q1, a, err));
                if (q0 < lo[j]) lo[j] = q0;
                if (q1 > hi[j]) hi[j] = q1;
            }
            if (d->truth && isfinite(d->truth[j])) {
                if (d->truth[j] < lo[j]) lo[j] = d->truth[j];
                if (d->truth[j] > hi[j]) hi[j] = d->truth[j];
            }
            {
                double pad = 0.05 * (hi[j] - lo[j]);
                if (!(pad > 0)) pad = fabs(lo[j]) > 0 ? 0.05 * fabs(lo[j]) : 0.5;
                lo[j] -= pad; hi[j] += pad;
            }
        }
        if (!(hi[j] > lo[j]) || !isfinite(lo[j]) || !isfinite(hi[j]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner: range of parameter %d is [%g, %g]", j, lo[j], hi[j]);
    }
    return PPD_OK;
}

/* Diagonal panel j for one set: the histogram (peak 1) and, unless
   no_quantiles, the 16/84% lines with "median +up/-down" above the first
   set's panel. edges (bins + 1) and h1 (bins) are scratch. */
static void ppd__corner_diag(ppd_plot_axes *ax, ppd_svg *svg, const ppd_plot_corner_desc *d, const ppd_plot_axes_desc *ad,
                             const ppd_plot_corner_set *set, int s, int j, double lo_j, double hi_j, int bins,
                             double *edges, double *h1, ppd_plot_style *ls, const ppd_allocator *a) {
    int D = d->D, b;
    double P = ad->w;
    double mx = 0, q16, q50, q84;
    size_t n;
    for (b = 0; b <= bins; b++) edges[b] = lo_j + (hi_j - lo_j) * b / bins;
    for (b = 0; b < bins; b++) h1[b] = 0;
    for (n = 0; n < set->n; n++) {
        double u = (set->x[n * (size_t)D + (size_t)j] - lo_j) / (hi_j - lo_j) * bins;
        if (u >= 0 && u < bins) h1[(int)u] += 1;
    }
    for (b = 0; b < bins; b++) if (h1[b] > mx) mx = h1[b];
    if (mx > 0) for (b = 0; b < bins; b++) h1[b] /= mx;
    ppd_plot_step(ax, edges, h1, (size_t)bins, ls);
    if (!d->no_quantiles) {
        char txt[128], f50[32], fp[32], fm[32];
        double stp;
        ppd_plot_quantile(set->x + j, set->n, (size_t)D, 0.16, &q16, a, NULL);
        ppd_plot_quantile(set->x + j, set->n, (size_t)D, 0.50, &q50, a, NULL);
        ppd_plot_quantile(set->x + j, set->n, (size_t)D, 0.84, &q84, a, NULL);
        ls->dash = "4,3"; ls->width = 0.9;
        ppd_plot_vline(ax, q16, ls);
        ppd_plot_vline(ax, q84, ls);
        if (s == 0) {
            /* "median +up/-down", rounded to the uncertainty */
            stp = pow(10.0, floor(log10(PPD__MAX(1e-300, 0.5 * (q84 - q16)))) - 1.0);
            ppd_plot_format_tick(q50, stp, f50, sizeof f50);
            ppd_plot_format_tick(q84 - q50, stp, fp, sizeof fp);
            ppd_plot_format_tick(q50 - q16, stp, fm, sizeof fm);
            snprintf(txt, sizeof txt, "%s +%s/-%s", f50, fp, fm);
            ppd_svg_text(svg, ad->x + 0.5 * P, ad->y - 4, txt, 8.5, "middle", 0.0, ls->color);
        }
    }
}

/* The legend in the empty upper-right triangle: one line per labelled
   set, the truth, the contour levels. */
static void ppd__corner_legend(ppd_svg *svg, const ppd_plot_corner_desc *d, double x0, double y0, double P,
                               const double *levels, int nlev) {
    int D = d->D, s;
    double lx = x0 + PPD__CORNER_LEFT + (D > 2 ? (D / 2 + 1) * (P + PPD__CORNER_GAP) : D * (P + PPD__CORNER_GAP) + 10);
    double ly = y0 + PPD__CORNER_TOP + 12;
    for (s = 0; s < d->n_sets; s++) {
        const char *col = ppd__plot_color(d->sets[s].color, s);
        if (!d->sets[s].label) continue;
        ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"%s\" stroke-width=\"2\"/>\n",
                     lx, ly - 4, lx + 22, ly - 4, col);
        ppd_svg_text(svg, lx + 28, ly, d->sets[s].label, 11, "start", 0.0, NULL);
        ly += 16;
    }
    if (d->truth) {
        ppd_svg_rawf(svg, "<line x1=\"%.2f\" y1=\"%.2f\" x2=\"%.2f\" y2=\"%.2f\" stroke=\"%s\" stroke-width=\"1.2\"/>\n",
                     lx, ly - 4, lx + 22, ly - 4, d->truth_color ? ppd__plot_color(d->truth_color, 3) : "#e8710a");
        ppd_svg_text(svg, lx + 28, ly, "truth", 11, "start", 0.0, NULL);
        ly += 16;
    }
    if (D > 1) {
        char txt[96];
        int k, w = 0;
        w += snprintf(txt, sizeof txt, "contours:");
        for (k = 0; k < nlev && w < (int)sizeof txt - 8; k++)
            w += snprintf(txt + w, sizeof txt - (size_t)w, " %g%%", 100.0 * levels[k]);
        ppd_svg_text(svg, lx, ly, txt, 10, "start", 0.0, "#555");
    }
}

/* The D x D panel grid: lower triangle and diagonal, one axes per panel,
   every set drawn into it, then the truth lines. */
PPD_API ppd_status ppd_plot_corner(ppd_svg *svg, double x0, double y0, const ppd_plot_corner_desc *d, ppd_err *err) {
    static const double def_levels[3] = { 0.68, 0.95, 0.99 };
    const double *levels;
    int D, nlev, bins, i, j, s;
    double P, smooth, *lo = NULL, *hi = NULL, *z = NULL, *h1 = NULL, *edges = NULL, thr[8];
    const ppd_allocator *a;
    ppd_status st = PPD_OK;
    char name_buf[32], ybuf[32];
    if (!svg || !d) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner: NULL argument");
    D = d->D;
    if (D < 1 || D > 64) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner: D=%d, want 1..64", D);
    if (!d->sets || d->n_sets < 1 || d->n_sets > PPD_PLOT_MAX_SETS)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner: n_sets=%d, want 1..%d", d->n_sets, PPD_PLOT_MAX_SETS);
    for (s = 0; s < d->n_sets; s++)
        if (!d->sets[s].x || d->sets[s].n < 2)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner: set %d has %lu points, want >= 2", s,
                               (unsigned long)d->sets[s].n);
    levels = d->levels ? d->levels : def_levels;
    nlev = d->levels ? d->n_levels : 3;
    if (nlev < 1 || nlev > 8) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner: n_levels=%d, want 1..8", nlev);
    {
        size_t nmin = d->sets[0].n;
        for (s = 1; s < d->n_sets; s++) if (d->sets[s].n < nmin) nmin = d->sets[s].n;
        bins = d->bins > 1 ? d->bins : (nmin < 2000 ? 20 : 30);
        smooth = d->smooth < 0 ? 0.0 : (d->smooth > 0 ? d->smooth : (nmin < 2000 ? 1.5 : 1.0));
    }
    P = ppd__corner_panel(d);
    a = &d->allocator;
    lo = (double *)ppd_malloc(a, sizeof(double) * (size_t)D);
    hi = (double *)ppd_malloc(a, sizeof(double) * (size_t)D);
    z = (double *)ppd_malloc(a, sizeof(double) * (size_t)bins * (size_t)bins);
    h1 = (double *)ppd_malloc(a, sizeof(double) * (size_t)bins);
    edges = (double *)ppd_malloc(a, sizeof(double) * (size_t)(bins + 1));
    if (!lo || !hi || !z || !h1 || !edges) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_corner: out of memory"); goto done; }
    st = ppd__corner_ranges(d, lo, hi, a, err);
    if (st) goto done;
    if (d->title) ppd_svg_text(svg, x0 + PPD__CORNER_LEFT, y0 + 16, d->title, 14, "start", 0.0, NULL);
    for (i = 0; i < D; i++)
        for (j = 0; j <= i; j++) {
            ppd_plot_axes ax;
            ppd_plot_axes_desc ad;
            ppd_plot_style ls;
            const char *xl = d->labels ? d->labels[j] : NULL, *yl = d->labels ? d->labels[i] : NULL;
            memset(&ad, 0, sizeof ad);
            ad.x = x0 + PPD__CORNER_LEFT + j * (P + PPD__CORNER_GAP);
            ad.y = y0 + PPD__CORNER_TOP + i * (P + PPD__CORNER_GAP);
            ad.w = P; ad.h = P;
            ad.xmin = lo[j]; ad.xmax = hi[j];
            ad.n_xticks = 3; ad.n_yticks = 3; ad.font = 8.5; ad.tick_margin = 0.07;
            ad.legend = -1;
            if (!xl) { snprintf(name_buf, sizeof name_buf, "theta_%d", j); xl = name_buf; }
            ad.no_xtick_labels = i != D - 1;
            if (i == D - 1) ad.xlabel = xl;
            if (i == j) {
                ad.ymin = 0; ad.ymax = 1.12; ad.no_yticks = 1; ad.no_ytick_labels = 1;
            } else {
                ad.ymin = lo[i]; ad.ymax = hi[i];
                ad.no_ytick_labels = j != 0;
                if (j == 0) {
                    if (!yl) { snprintf(ybuf, sizeof ybuf, "theta_%d", i); yl = ybuf; }
                    ad.ylabel = yl;
                }
            }
            if (i == j && i == 0 && D > 1) ad.ylabel = NULL;
            st = ppd_plot_axes_begin(&ax, svg, &ad, err);
            if (st) goto done;
            for (s = 0; s < d->n_sets; s++) {
                const ppd_plot_corner_set *set = &d->sets[s];
                memset(&ls, 0, sizeof ls);
                ls.color = ppd__plot_color(set->color, s);
                ls.width = 1.2;
                if (i == j) ppd__corner_diag(&ax, svg, d, &ad, set, s, j, lo[j], hi[j], bins, edges, h1, &ls, a);
                else {
                    double thr_ok[8];
                    int k, nk = 0;
                    st = ppd_plot_hist2d(set->x + j, set->x + i, set->n, (size_t)D, lo[j], hi[j], lo[i], hi[i], bins, bins,
                                         smooth, z, a, err);
                    if (st) goto done;
                    st = ppd_plot_hpd_thresholds(z, (size_t)bins * (size_t)bins, levels, nlev, thr, a, err);
                    if (st) goto done;
                    for (k = 0; k < nlev; k++) if (thr[k] > 0) thr_ok[nk++] = thr[k];
                    if (nk) ppd_plot_contour(&ax, z, bins, bins, lo[j], hi[j], lo[i], hi[i], thr_ok, nk, &ls);
                }
            }
            if (d->truth) {
                memset(&ls, 0, sizeof ls);
                ls.color = d->truth_color ? ppd__plot_color(d->truth_color, 3) : "#e8710a"; ls.width = 1.1; ls.opacity = 0.9;
                if (isfinite(d->truth[j])) ppd_plot_vline(&ax, d->truth[j], &ls);
                if (i != j && isfinite(d->truth[i])) ppd_plot_hline(&ax, d->truth[i], &ls);
                if (i != j && isfinite(d->truth[i]) && isfinite(d->truth[j])) {
                    double px = ppd_plot_px(&ax, d->truth[j]), py = ppd_plot_py(&ax, d->truth[i]);
                    ppd_svg_rawf(svg, "<rect x=\"%.2f\" y=\"%.2f\" width=\"4\" height=\"4\" fill=\"%s\"/>\n", px - 2, py - 2,
                                 ls.color);
                }
            }
            st = ppd_plot_axes_end(&ax);
            if (st) { ppd_err_set(err, st, "plot_corner: out of memory"); goto done; }
        }
    ppd__corner_legend(svg, d, x0, y0, P, levels, nlev);
    if (svg->failed) st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_corner: out of memory");
done:
    ppd_free(a, lo); ppd_free(a, hi); ppd_free(a, z); ppd_free(a, h1); ppd_free(a, edges);
    return st;
}

PPD_API ppd_status ppd_plot_corner_save(const char *path, const ppd_plot_corner_desc *d, ppd_err *err) {
    ppd_svg svg;
    double w, h;
    ppd_status st;
    if (!d) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_corner_save: desc is NULL");
    ppd_plot_corner_size(d, &w, &h);
    PPD__TRY(ppd_svg_begin(&svg, w, h, &d->allocator, err));
    st = ppd_plot_corner(&svg, 0, 0, d, err);
    if (st == PPD_OK) st = ppd_svg_save(&svg, path, err);
    ppd_svg_free(&svg);
    return st;
}

/* ---- figures --------------------------------------------------------------- */

PPD_API ppd_status ppd_plot_fig_sbc(const char *path, int D, const char *const *names, int B, const int *hist,
                                    const double *expect, double band_lo, double band_hi, const double *pvalues,
                                    int M, ppd_err *err) {
    ppd_svg svg;
    int ncol, nrow, j, b;
    double pw = 210, ph = 150, gx = 70, gy = 78, W, H, *edges = NULL, *vals = NULL, *ex = NULL;
    ppd_status st = PPD_OK;
    if (!path || D < 1 || B < 1 || !hist || !expect)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_fig_sbc: bad arguments (D=%d, B=%d)", D, B);
    ncol = D < 3 ? D : 3;
    nrow = (D + ncol - 1) / ncol;
    W = 50 + ncol * (pw + gx); H = 50 + nrow * (ph + gy);
    PPD__TRY(ppd_svg_begin(&svg, W, H, NULL, err));
    edges = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(B + 1));
    vals = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)B);
    ex = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(B + 1));
    if (!edges || !vals || !ex) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_fig_sbc: out of memory"); goto done; }
    {
        char t[128];
        snprintf(t, sizeof t, "SBC rank histograms (%d test spectra); dashed: uniform, grey: 99%% band", M);
        ppd_svg_text(&svg, 20, 24, t, 14, "start", 0.0, NULL);
    }
    for (b = 0; b <= B; b++) edges[b] = (double)b / (double)B;
    for (j = 0; j < D; j++) {
        ppd_plot_axes ax;
        ppd_plot_axes_desc ad;
        ppd_plot_style ls;
        double mx = band_hi, bx[2], blo[2], bhi[2];
        char title[128];
        for (b = 0; b < B; b++) { vals[b] = hist[(size_t)j * (size_t)B + (size_t)b]; if (vals[b] > mx) mx = vals[b]; }
        memset(&ad, 0, sizeof ad);
        ad.x = 20 + gx + (j % ncol) * (pw + gx); ad.y = 50 + (j / ncol) * (ph + gy);
        ad.w = pw; ad.h = ph;
        ad.xmin = 0; ad.xmax = 1; ad.ymin = 0; ad.ymax = 1.15 * mx;
        ad.xlabel = "normalised rank r/(N+1)"; ad.ylabel = "count";
        if (names && names[j]) {
            if (pvalues) snprintf(title, sizeof title, "%s  (p = %.2g)", names[j], pvalues[j]);
            else snprintf(title, sizeof title, "%s", names[j]);
        } else {
            if (pvalues) snprintf(title, sizeof title, "theta_%d  (p = %.2g)", j, pvalues[j]);
            else snprintf(title, sizeof title, "theta_%d", j);
        }
        ad.title = title;
        ad.n_xticks = 4; ad.legend = -1;
        st = ppd_plot_axes_begin(&ax, &svg, &ad, err);
        if (st) goto done;
        memset(&ls, 0, sizeof ls);
        bx[0] = 0; bx[1] = 1; blo[0] = blo[1] = band_lo; bhi[0] = bhi[1] = band_hi;
        ls.color = "#888888"; ls.opacity = 0.3;
        ppd_plot_band(&ax, bx, blo, bhi, 2, &ls);
        memset(&ls, 0, sizeof ls);
        ls.color = "#1f77b4"; ls.width = 1.6;
        ppd_plot_step(&ax, edges, vals, (size_t)B, &ls);
        /* expectation per bin (constant when B divides N+1) */
        memset(&ls, 0, sizeof ls);
        ls.color = "#000000"; ls.dash = "5,3"; ls.width = 1.2;
        {
            double xs[2 * 64 + 2], ys[2 * 64 + 2];
            int n = 0;
            if (B <= 64) {
                for (b = 0; b < B; b++) { xs[n] = edges[b]; ys[n++] = expect[b]; xs[n] = edges[b + 1]; ys[n++] = expect[b]; }
                ppd_plot_line(&ax, xs, ys, (size_t)n, &ls);
            } else {
                ppd_plot_hline(&ax, expect[0], &ls);
            }
        }
        st = ppd_plot_axes_end(&ax);
        if (st) goto done;
    }
    st = ppd_svg_save(&svg, path, err);
done:
    ppd_free(NULL, edges); ppd_free(NULL, vals); ppd_free(NULL, ex);
    ppd_svg_free(&svg);
    return st;
}

PPD_API ppd_status ppd_plot_fig_dap(const char *path, int D, const char *const *names, int B, const double *edges,
                                    const int *prior_hist, const int *dap_hist, const double *ks_p, int M,
                                    ppd_err *err) {
    const char *col_prior = "#7f7f7f", *col_dap = "#d62728";
    ppd_svg svg;
    int ncol, nrow, j, b;
    double pw = 210, ph = 150, gx = 70, gy = 78, W, H, *hp = NULL, *hd = NULL;
    ppd_status st = PPD_OK;
    if (!path || D < 1 || B < 1 || !edges || !prior_hist || !dap_hist)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_fig_dap: bad arguments (D=%d, B=%d)", D, B);
    for (j = 0; j < D; j++)
        for (b = 0; b < B; b++) {
            const double *e = edges + (size_t)j * (size_t)(B + 1);
            if (!(e[b + 1] > e[b]) || !isfinite(e[b]) || !isfinite(e[b + 1]))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_fig_dap: edges of parameter %d not increasing at %d", j, b);
        }
    ncol = D < 3 ? D : 3;
    nrow = (D + ncol - 1) / ncol;
    W = 50 + ncol * (pw + gx); H = 70 + nrow * (ph + gy);
    PPD__TRY(ppd_svg_begin(&svg, PPD__MAX(W, 560.0), H, NULL, err));
    hp = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)B);
    hd = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)B);
    if (!hp || !hd) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_fig_dap: out of memory"); goto done; }
    {
        char t[160];
        snprintf(t, sizeof t, "Data-averaged posterior vs prior (%d test spectra): equal if calibrated", M);
        ppd_svg_text(&svg, 20, 24, t, 14, "start", 0.0, NULL);
        /* one legend for all panels */
        ppd_svg_rawf(&svg, "<line x1=\"20\" y1=\"42\" x2=\"44\" y2=\"42\" stroke=\"%s\" stroke-width=\"2.4\"/>\n", col_prior);
        ppd_svg_text(&svg, 50, 46, "prior (true \xce\xb8 of the test cases)", 11, "start", 0.0, NULL);
        ppd_svg_rawf(&svg, "<line x1=\"250\" y1=\"42\" x2=\"274\" y2=\"42\" stroke=\"%s\" stroke-width=\"1.5\"/>\n", col_dap);
        ppd_svg_text(&svg, 280, 46, "data-averaged posterior (one draw per case)", 11, "start", 0.0, NULL);
    }
    for (j = 0; j < D; j++) {
        ppd_plot_axes ax;
        ppd_plot_axes_desc ad;
        ppd_plot_style ls;
        const double *e = edges + (size_t)j * (size_t)(B + 1);
        double mx = 1.0;
        char title[128], xl[64];
        for (b = 0; b < B; b++) {
            hp[b] = prior_hist[(size_t)j * (size_t)B + (size_t)b];
            hd[b] = dap_hist[(size_t)j * (size_t)B + (size_t)b];
            mx = PPD__MAX(mx, PPD__MAX(hp[b], hd[b]));
        }
        if (names && names[j]) snprintf(xl, sizeof xl, "%s", names[j]);
        else snprintf(xl, sizeof xl, "theta_%d", j);
        memset(&ad, 0, sizeof ad);
        ad.x = 20 + gx + (j % ncol) * (pw + gx); ad.y = 70 + (j / ncol) * (ph + gy);
        ad.w = pw; ad.h = ph;
        ad.xmin = e[0]; ad.xmax = e[B]; ad.ymin = 0; ad.ymax = 1.15 * mx;
        ad.xlabel = xl; ad.ylabel = "count";
        if (ks_p && isfinite(ks_p[j])) { snprintf(title, sizeof title, "KS p = %.2g", ks_p[j]); ad.title = title; }
        ad.n_xticks = 4; ad.legend = -1;
        st = ppd_plot_axes_begin(&ax, &svg, &ad, err);
        if (st) goto done;
        memset(&ls, 0, sizeof ls);
        ls.color = col_prior; ls.width = 2.4;
        ppd_plot_step(&ax, e, hp, (size_t)B, &ls);
        ls.color = col_dap; ls.width = 1.5;
        ppd_plot_step(&ax, e, hd, (size_t)B, &ls);
        st = ppd_plot_axes_end(&ax);
        if (st) goto done;
    }
    st = ppd_svg_save(&svg, path, err);
done:
    ppd_free(NULL, hp); ppd_free(NULL, hd);
    ppd_svg_free(&svg);
    return st;
}

PPD_API ppd_status ppd_plot_fig_spectra(const char *path, int n_cases, int L, const double *v, const double *x_sim,
                                        const double *x_map, const char *const *case_titles, const char *xlabel,
                                        ppd_err *err) {
    ppd_svg svg;
    int ncol, nrow, c, l;
    double pw = 300, ph = 170, rh = 70, gx = 80, gy = 90, W, H, *res = NULL;
    ppd_status st = PPD_OK;
    if (!path || n_cases < 1 || L < 2 || !v || !x_sim || !x_map)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_fig_spectra: bad arguments (n_cases=%d, L=%d)", n_cases, L);
    ncol = n_cases < 2 ? 1 : 2;
    nrow = (n_cases + ncol - 1) / ncol;
    W = 50 + ncol * (pw + gx); H = 60 + nrow * (ph + rh + 8 + gy);
    PPD__TRY(ppd_svg_begin(&svg, W, H, NULL, err));
    res = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)L);
    if (!res) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_fig_spectra: out of memory"); goto done; }
    ppd_svg_text(&svg, 20, 26, "Simulated spectra (red) and forward-modelled spectra of the MAP (green)", 14, "start", 0.0, NULL);
    for (c = 0; c < n_cases; c++) {
        ppd_plot_axes ax;
        ppd_plot_axes_desc ad;
        ppd_plot_style ls;
        const double *xs = x_sim + (size_t)c * (size_t)L, *xm = x_map + (size_t)c * (size_t)L;
        double ymax = -INFINITY, ymin = INFINITY, rmax = 0, x0, y0;
        char title[96];
        for (l = 0; l < L; l++) {
            if (isfinite(xs[l])) { ymax = PPD__MAX(ymax, xs[l]); ymin = PPD__MIN(ymin, xs[l]); }
            if (isfinite(xm[l])) { ymax = PPD__MAX(ymax, xm[l]); ymin = PPD__MIN(ymin, xm[l]); }
            res[l] = xs[l] - xm[l];
            if (isfinite(res[l])) rmax = PPD__MAX(rmax, fabs(res[l]));
        }
        if (!isfinite(ymax)) { ymax = 1; ymin = 0; }
        /* start at 0 for line-only spectra; zoom in on continuum-normalised ones */
        if (ymin >= 0 && ymin < 0.3 * ymax) ymin = 0;
        else { double span = ymax - ymin; ymin -= 0.05 * (span > 0 ? span : 1.0); }
        if (!(rmax > 0)) rmax = 1e-3 * (ymax - ymin + 1e-300);
        x0 = 20 + gx + (c % ncol) * (pw + gx); y0 = 60 + (c / ncol) * (ph + rh + 8 + gy);
        memset(&ad, 0, sizeof ad);
        ad.x = x0; ad.y = y0; ad.w = pw; ad.h = ph;
        ad.xmin = v[0]; ad.xmax = v[L - 1]; ad.ymin = ymin; ad.ymax = ymax + 0.25 * (ymax - ymin);
        ad.no_xtick_labels = 1; ad.ylabel = "flux [norm.]";
        if (case_titles && case_titles[c]) ad.title = case_titles[c];
        else { snprintf(title, sizeof title, "test case %d", c); ad.title = title; }
        st = ppd_plot_axes_begin(&ax, &svg, &ad, err);
        if (st) goto done;
        memset(&ls, 0, sizeof ls);
        ls.color = "#d62728"; ls.width = 1.8; ls.label = "simulated";
        ppd_plot_line(&ax, v, xs, (size_t)L, &ls);
        ls.color = "#2ca02c"; ls.width = 1.4; ls.dash = "6,3"; ls.label = "MAP model";
        ppd_plot_line(&ax, v, xm, (size_t)L, &ls);
        st = ppd_plot_axes_end(&ax);
        if (st) goto done;
        memset(&ad, 0, sizeof ad);
        ad.x = x0; ad.y = y0 + ph + 8; ad.w = pw; ad.h = rh;
        ad.xmin = v[0]; ad.xmax = v[L - 1]; ad.ymin = -1.15 * rmax; ad.ymax = 1.15 * rmax;
        ad.n_yticks = 3; ad.ylabel = "resid.";
        ad.xlabel = xlabel ? xlabel : "v [km/s]";
        ad.legend = -1;
        st = ppd_plot_axes_begin(&ax, &svg, &ad, err);
        if (st) goto done;
        memset(&ls, 0, sizeof ls);
        ls.color = "#888888"; ls.width = 0.8; ls.dash = "3,3";
        ppd_plot_hline(&ax, 0.0, &ls);
        ls.color = "#444444"; ls.width = 1.0; ls.dash = NULL;
        ppd_plot_line(&ax, v, res, (size_t)L, &ls);
        st = ppd_plot_axes_end(&ax);
        if (st) goto done;
    }
    st = ppd_svg_save(&svg, path, err);
done:
    ppd_free(NULL, res);
    ppd_svg_free(&svg);
    return st;
}

PPD_API ppd_status ppd_plot_fig_curves(const char *path, const ppd_plot_curve_panel *panels, int n_panels, ppd_err *err) {
    ppd_svg svg;
    int p, c, e;
    double pw = 330, ph = 230, gx = 90, W, H;
    ppd_status st = PPD_OK;
    if (!path || !panels || n_panels < 1 || n_panels > 8)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_fig_curves: n_panels=%d, want 1..8", n_panels);
    W = 50 + n_panels * (pw + gx); H = ph + 120;
    PPD__TRY(ppd_svg_begin(&svg, W, H, NULL, err));
    for (p = 0; p < n_panels; p++) {
        const ppd_plot_curve_panel *pp = &panels[p];
        ppd_plot_axes ax;
        ppd_plot_axes_desc ad;
        double ymin = INFINITY, ymax = -INFINITY, *xs = NULL;
        int nmax = 1;
        for (c = 0; c < pp->n_curves; c++) {
            if (pp->curves[c].n > nmax) nmax = pp->curves[c].n;
            for (e = 0; e < pp->curves[c].n; e++) {
                double y = pp->curves[c].y[e];
                if (!isfinite(y) || (pp->ylog && !(y > 0))) continue;
                ymin = PPD__MIN(ymin, y); ymax = PPD__MAX(ymax, y);
            }
        }
        if (!isfinite(ymin)) { ymin = pp->ylog ? 0.1 : 0; ymax = 1; }
        memset(&ad, 0, sizeof ad);
        ad.x = 20 + gx + p * (pw + gx); ad.y = 50; ad.w = pw; ad.h = ph;
        ad.xmin = 1; ad.xmax = nmax > 1 ? nmax : 2;
        ad.ylog = pp->ylog;
        if (pp->ylog) { ad.ymin = ymin / 1.3; ad.ymax = ymax * 1.3; }
        else { double pad = 0.06 * (ymax - ymin); if (!(pad > 0)) pad = 0.5; ad.ymin = ymin - pad; ad.ymax = ymax + pad; }
        ad.xlabel = "epoch"; ad.ylabel = pp->ylabel ? pp->ylabel : "loss"; ad.title = pp->title;
        st = ppd_plot_axes_begin(&ax, &svg, &ad, err);
        if (st) goto done;
        xs = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)nmax);
        if (!xs) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "plot_fig_curves: out of memory"); goto done; }
        for (e = 0; e < nmax; e++) xs[e] = e + 1;
        for (c = 0; c < pp->n_curves; c++) {
            ppd_plot_style ls;
            memset(&ls, 0, sizeof ls);
            ls.color = ppd__plot_color(pp->curves[c].color, c);
            ls.label = pp->curves[c].label;
            ls.width = 1.6;
            if (c == 1) ls.dash = "6,3";
            ppd_plot_line(&ax, xs, pp->curves[c].y, (size_t)pp->curves[c].n, &ls);
            if (pp->curves[c].n == 1) { ls.marker = 3; ppd_plot_points(&ax, xs, pp->curves[c].y, 1, &ls); }
        }
        ppd_free(NULL, xs);
        st = ppd_plot_axes_end(&ax);
        if (st) goto done;
    }
    st = ppd_svg_save(&svg, path, err);
done:
    ppd_svg_free(&svg);
    return st;
}

PPD_API ppd_status ppd_plot_fig_coverage(const char *path, int D, const char *const *names, const double *levels,
                                         int n_levels, const double *cov_marg, const double *cov_hpd,
                                         const double *tarp_alpha, const double *tarp_ecp, int n_tarp, ppd_err *err) {
    ppd_svg svg;
    ppd_plot_axes ax;
    ppd_plot_axes_desc ad;
    ppd_plot_style ls;
    double diag[2] = { 0, 1 };
    int j;
    ppd_status st;
    char nm[64];
    if (!path || D < 1 || !levels || n_levels < 1 || !cov_marg)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "plot_fig_coverage: bad arguments");
    PPD__TRY(ppd_svg_begin(&svg, 620, PPD__MAX(470.0, 60.0 + 15.0 * D + 110.0), NULL, err));
    memset(&ad, 0, sizeof ad);
    ad.x = 80; ad.y = 40; ad.w = 380; ad.h = 380;
    ad.xmin = 0; ad.xmax = 1; ad.ymin = 0; ad.ymax = 1;
    ad.xlabel = "credibility level"; ad.ylabel = "expected coverage"; ad.title = "Coverage: marginal, joint HPD, TARP";
    ad.legend = -1;   /* keys are drawn in the right-hand column */
    st = ppd_plot_axes_begin(&ax, &svg, &ad, err);
    if (st) { ppd_svg_free(&svg); return st; }
    memset(&ls, 0, sizeof ls);
    ls.color = "#000000"; ls.dash = "4,4"; ls.width = 1.0;
    ppd_plot_line(&ax, diag, diag, 2, &ls);
    for (j = 0; j < D; j++) {
        memset(&ls, 0, sizeof ls);
        ls.color = ppd__plot_palette[j & 7]; ls.width = 1.0; ls.opacity = 0.8;
        ppd_plot_line(&ax, levels, cov_marg + (size_t)j * (size_t)n_levels, (size_t)n_levels, &ls);
        /* right-hand side labels instead of a long legend */
        snprintf(nm, sizeof nm, "%s", names && names[j] ? names[j] : "theta");
        ppd_svg_text(&svg, 470, 66 + 15.0 * j, nm, 10, "start", 0.0, ppd__plot_palette[j & 7]);
    }
    if (cov_hpd && isfinite(cov_hpd[0])) {
        memset(&ls, 0, sizeof ls);
        ls.color = "#000000"; ls.width = 2.4; ls.label = "joint HPD";
        ppd_plot_line(&ax, levels, cov_hpd, (size_t)n_levels, &ls);
    }
    if (tarp_alpha && tarp_ecp && n_tarp > 1) {
        memset(&ls, 0, sizeof ls);
        ls.color = "#d62728"; ls.width = 2.0; ls.dash = "7,3"; ls.label = "TARP";
        ppd_plot_line(&ax, tarp_alpha, tarp_ecp, (size_t)n_tarp, &ls);
    }
    ppd_svg_text(&svg, 470, 50, "marginal (central):", 10, "start", 0.0, "#555");
    {
        double yk = 66 + 15.0 * D + 14;
        if (cov_hpd && isfinite(cov_hpd[0])) {
            ppd_svg_rawf(&svg, "<line x1=\"470\" y1=\"%.1f\" x2=\"492\" y2=\"%.1f\" stroke=\"#000\" stroke-width=\"2.4\"/>\n", yk - 4, yk - 4);
            ppd_svg_text(&svg, 497, yk, "joint HPD", 10, "start", 0.0, NULL);
            yk += 15;
        }
        if (tarp_alpha && tarp_ecp && n_tarp > 1) {
            ppd_svg_rawf(&svg, "<line x1=\"470\" y1=\"%.1f\" x2=\"492\" y2=\"%.1f\" stroke=\"#d62728\" stroke-width=\"2\" "
                         "stroke-dasharray=\"7,3\"/>\n", yk - 4, yk - 4);
            ppd_svg_text(&svg, 497, yk, "TARP", 10, "start", 0.0, NULL);
            yk += 15;
        }
        ppd_svg_rawf(&svg, "<line x1=\"470\" y1=\"%.1f\" x2=\"492\" y2=\"%.1f\" stroke=\"#000\" stroke-width=\"1\" "
                     "stroke-dasharray=\"4,4\"/>\n", yk - 4, yk - 4);
        ppd_svg_text(&svg, 497, yk, "calibrated", 10, "start", 0.0, NULL);
        ppd_svg_text(&svg, 470, yk + 22, "below diagonal:", 9, "start", 0.0, "#555");
        ppd_svg_text(&svg, 470, yk + 34, "over-confident", 9, "start", 0.0, "#555");
    }
    st = ppd_plot_axes_end(&ax);
    if (st == PPD_OK) st = ppd_svg_save(&svg, path, err);
    ppd_svg_free(&svg);
    return st;
}
#endif /* PPD_NO_PLOT */

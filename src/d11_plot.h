#ifndef PPD_NO_PLOT   /* the whole >>plot section is optional */
/* =========================================================================
   >>plot  a small SVG plotting layer (no dependency) and the paper's figures
   =========================================================================
   Builds an SVG document in memory (ppd_svg), draws axes into pixel boxes
   (ppd_plot_axes: linear or log scales, "nice" ticks and tick labels, axis
   labels with units, titles, legends, clipping), and data into axes: lines,
   step histograms, points, filled bands, reference lines, text, and 2-D
   contours of a binned histogram at given enclosed-probability levels
   (marching squares). On top of that: corner plots (any D, several sample
   sets overlaid) and the figures of Nemer et al. (2024, sect. 3):
     Fig. 1  prior (training theta) vs encoder outputs    ppd_plot_corner
     Fig. 2  one posterior with 16/84 %, 68/95/99 %, truth  ppd_plot_corner
     Fig. 3  simulated vs MAP spectra with residuals        ppd_plot_fig_spectra
     Fig. 4  SBC rank histograms + uniform 99 % band        ppd_plot_fig_sbc
     Fig. 4b data-averaged posterior vs prior               ppd_plot_fig_dap
     extra   training curves, coverage / TARP curves        ppd_plot_fig_curves,
                                                            ppd_plot_fig_coverage
   Everything takes plain arrays (row-major double), so plots do not depend
   on the encoder/flow APIs. Text is XML-escaped (UTF-8 passes through, so
   labels like "θ_B [deg]" or "v [km s⁻¹]" work); files are written atomically.

   Example (one panel):
       ppd_svg svg; ppd_plot_axes ax; ppd_plot_axes_desc ad; ppd_plot_style st;
       memset(&ad, 0, sizeof ad); memset(&st, 0, sizeof st);
       ppd_svg_begin(&svg, 480, 360, NULL, &err);
       ad.x = 70; ad.y = 30; ad.w = 380; ad.h = 270;
       ad.xmin = -200; ad.xmax = 200; ad.ymin = 0; ad.ymax = 1.1;
       ad.xlabel = "v [km/s]"; ad.ylabel = "flux [norm.]"; ad.title = "[O I] 6300";
       ppd_plot_axes_begin(&ax, &svg, &ad, &err);
       st.label = "simulated"; st.color = "#d62728";
       ppd_plot_line(&ax, v, flux, n, &st);
       ppd_plot_axes_end(&ax);                    // draws the legend
       ppd_svg_save(&svg, "fig.svg", &err);       // closes </svg>, atomic write
       ppd_svg_free(&svg);

   Units: pixels for layout (SVG user units), data units inside axes. A
   failed allocation makes the svg sticky-failed; ppd_svg_save then returns
   PPD_ERR_OUT_OF_MEMORY. Defaults are listed at each struct.            */

typedef struct ppd_svg {
    char  *buf;                 /* NUL-terminated document so far */
    size_t len, cap;
    int    failed, closed;
    int    n_panels;            /* axes begun on this document */
    int    next_id;             /* clip-path ids */
    double width, height;       /* px */
    ppd_allocator allocator;
} ppd_svg;

/* Start a document of width x height px with a white background.
   a may be NULL (default allocator; copied). */
PPD_API ppd_status ppd_svg_begin(ppd_svg *svg, double width, double height, const ppd_allocator *a, ppd_err *err);
/* Append raw SVG markup (printf-style; caller is responsible for escaping). */
PPD_API void       ppd_svg_rawf(ppd_svg *svg, const char *fmt, ...);
/* Text at (x, y) px: size px (0 -> 11), anchor "start"/"middle"/"end" (NULL
   -> start), rotation in degrees about (x, y), color (NULL -> #222). Escaped. */
PPD_API void       ppd_svg_text(ppd_svg *svg, double x, double y, const char *text, double size,
                                const char *anchor, double rotate, const char *color);
/* Close the document (idempotent). */
PPD_API ppd_status ppd_svg_end(ppd_svg *svg, ppd_err *err);
/* End and write atomically to path. */
PPD_API ppd_status ppd_svg_save(ppd_svg *svg, const char *path, ppd_err *err);
PPD_API void       ppd_svg_free(ppd_svg *svg);
/* XML-escape in into out (cap bytes, always NUL-terminated); returns the
   length the full escaped string needs (excluding the NUL). */
PPD_API size_t     ppd_svg_escape(const char *in, char *out, size_t cap);

/* Drawing style; zero = defaults. */
typedef struct ppd_plot_style {
    const char *color;          /* CSS colour; NULL -> "#1f77b4" */
    double      width;          /* stroke width px; 0 -> 1.5 */
    const char *dash;           /* SVG dash array, e.g. "5,3"; NULL -> solid */
    double      opacity;        /* 0 -> 1 for strokes and points, 0.25 for bands */
    double      marker;         /* point radius px; 0 -> 2 */
    const char *label;          /* legend entry; NULL -> none */
} ppd_plot_style;

/* Axes: a plotting box in px and the data limits. Zero = defaults. */
typedef struct ppd_plot_axes_desc {
    double x, y, w, h;          /* plot-area box in px (top-left corner, size); required */
    double xmin, xmax, ymin, ymax; /* data limits; min == max -> [min-1, min+1] (log: x1/10..x10) */
    int    xlog, ylog;          /* log10 scale (limits must be > 0) */
    const char *xlabel, *ylabel, *title; /* NULL -> none; include units, e.g. "v [km/s]" */
    int    n_xticks, n_yticks;  /* target tick counts; 0 -> 5 */
    int    no_xtick_labels, no_ytick_labels, no_yticks;
    double font;                /* tick-label font px; 0 -> 10 (labels +1, title +2) */
    int    legend;              /* 0 upper right, 1 upper left, 2 lower right, 3 lower left, -1 none */
    double tick_margin;         /* no tick labels within this fraction of either end (0 -> none;
                                   keeps labels of adjacent panels apart) */
} ppd_plot_axes_desc;

#define PPD_PLOT_MAX_LEGEND 8
typedef struct ppd_plot_axes {
    ppd_svg           *svg;     /* borrowed */
    ppd_plot_axes_desc d;       /* copy, with defaults and limits filled */
    int                clip_id;
    int                n_legend;
    ppd_plot_style     legend[PPD_PLOT_MAX_LEGEND];
    int                legend_kind[PPD_PLOT_MAX_LEGEND]; /* 0 line, 1 points, 2 band */
} ppd_plot_axes;

/* Draw the frame, ticks, tick labels, axis labels and title; later draws go
   into this box (clipped). Errors: PPD_ERR_INVALID_ARG (box w/h <= 0,
   non-finite limits, log scale with limits <= 0). Adds a <g class="panel">. */
PPD_API ppd_status ppd_plot_axes_begin(ppd_plot_axes *ax, ppd_svg *svg, const ppd_plot_axes_desc *d, ppd_err *err);
/* Draw the legend (entries with a label) and close the panel group. */
PPD_API ppd_status ppd_plot_axes_end(ppd_plot_axes *ax);
/* Data -> px (NaN for log of values <= 0). */
PPD_API double     ppd_plot_px(const ppd_plot_axes *ax, double x);
PPD_API double     ppd_plot_py(const ppd_plot_axes *ax, double y);

/* Data drawing. Non-finite points (or <= 0 on a log axis) break a line. */
PPD_API ppd_status ppd_plot_line(ppd_plot_axes *ax, const double *x, const double *y, size_t n, const ppd_plot_style *st);
/* Step histogram: edges (nbins+1), values (nbins); closed to the baseline 0 (or ymin on log). */
PPD_API ppd_status ppd_plot_step(ppd_plot_axes *ax, const double *edges, const double *values, size_t nbins,
                                 const ppd_plot_style *st);
PPD_API ppd_status ppd_plot_points(ppd_plot_axes *ax, const double *x, const double *y, size_t n, const ppd_plot_style *st);
/* Filled band between lo(x) and hi(x). */
PPD_API ppd_status ppd_plot_band(ppd_plot_axes *ax, const double *x, const double *lo, const double *hi, size_t n,
                                 const ppd_plot_style *st);
PPD_API ppd_status ppd_plot_vline(ppd_plot_axes *ax, double x, const ppd_plot_style *st);
PPD_API ppd_status ppd_plot_hline(ppd_plot_axes *ax, double y, const ppd_plot_style *st);
/* Text at data (x, y); anchor as in ppd_svg_text; st->color, size = st->width (0 -> 10 px). */
PPD_API ppd_status ppd_plot_text(ppd_plot_axes *ax, double x, double y, const char *text, const char *anchor,
                                 const ppd_plot_style *st);
/* Contour lines of z (ny rows, nx columns; z[iy*nx + ix] at the centre of
   cell ix of [xlo, xhi] and iy of [ylo, yhi]) at density thresholds thr[0..nthr). */
PPD_API ppd_status ppd_plot_contour(ppd_plot_axes *ax, const double *z, int nx, int ny, double xlo, double xhi,
                                    double ylo, double yhi, const double *thr, int nthr, const ppd_plot_style *st);

/* Helpers (pure, exported for reuse and tests). */
/* Nice ticks (1, 2, 2.5, 5 x 10^k steps) covering [lo, hi] with about
   `target` ticks: writes up to max ticks inside [lo, hi], sets *n and *step. */
PPD_API ppd_status ppd_plot_nice_ticks(double lo, double hi, int target, double *ticks, int max, int *n, double *step);
/* Format a tick value for the given step ("0.25", "1500", "1e-05"). */
PPD_API void       ppd_plot_format_tick(double v, double step, char *out, size_t cap);
/* Density thresholds: for each probability probs[k], the value t_k such that
   the cells with z >= t_k hold a fraction >= probs[k] of sum(z) (highest
   first). z >= 0, n cells. Uses a sorted copy (allocated through a). */
PPD_API ppd_status ppd_plot_hpd_thresholds(const double *z, size_t n, const double *probs, int nprob,
                                           double *thr, const ppd_allocator *a, ppd_err *err);
/* Marching squares: segments (x0,y0,x1,y1) of the iso-line z = thr on the
   grid of cell centres xc = xlo + (ix+0.5) dx, yc likewise. Writes at most
   max_seg segments; *n_seg is the total found (may exceed max_seg). Saddles
   are resolved by the cell-centre average. */
PPD_API ppd_status ppd_plot_contour_segments(const double *z, int nx, int ny, double xlo, double xhi, double ylo,
                                             double yhi, double thr, double *seg, size_t max_seg, size_t *n_seg);
/* 2-D histogram of points (x[i*stride], y[i*stride]) into z (ny, nx) over the
   box, then Gaussian smoothing with sigma `smooth` bins (0 -> none).
   Points outside the box are dropped. */
PPD_API ppd_status ppd_plot_hist2d(const double *x, const double *y, size_t n, size_t stride, double xlo, double xhi,
                                   double ylo, double yhi, int nx, int ny, double smooth, double *z,
                                   const ppd_allocator *a, ppd_err *err);
/* Quantile q in [0,1] of x[i*stride] (linear interpolation, sorted copy). */
PPD_API ppd_status ppd_plot_quantile(const double *x, size_t n, size_t stride, double q, double *out,
                                     const ppd_allocator *a, ppd_err *err);

/* Corner plot: D x D lower triangle; diagonal = 1-D marginal step histograms
   (peak-normalised) with the 16/84 % quantiles dashed and the median +-
   printed above; below = 2-D contours at `levels` enclosed probability.
   Sets are overlaid in order. Defaults: levels {0.68, 0.95, 0.99}; bins
   (1-D and 2-D) 20 below 2000 points in the smallest set, else 30; smooth
   1.0 bin (1.5 below 2000 points); panel 110 px; ranges from all sets'
   0.5-99.5 % quantiles padded by 5 % (and including the truth). */
#define PPD_PLOT_MAX_SETS 4
typedef struct ppd_plot_corner_set {
    const double *x;            /* (n, D) row-major; borrowed */
    size_t        n;
    const char   *color;        /* NULL -> palette */
    const char   *label;        /* legend; NULL -> none */
} ppd_plot_corner_set;

typedef struct ppd_plot_corner_desc {
    int                        D;
    const char *const         *labels;   /* (D) axis labels with units; NULL -> "theta_j" */
    const ppd_plot_corner_set *sets;     /* (n_sets), 1..PPD_PLOT_MAX_SETS */
    int                        n_sets;
    const double              *truth;    /* (D) or NULL: reference lines */
    const char                *truth_color; /* NULL -> "#e8710a" (orange) */
    const double              *lo, *hi;  /* (D) ranges or NULL */
    const double              *levels;   /* (n_levels) or NULL */
    int                        n_levels;
    int                        bins;
    double                     smooth;   /* in bins; < 0 -> none */
    double                     panel;    /* px */
    int                        no_quantiles; /* 1: no 16/84 % lines and no median text */
    const char                *title;
    ppd_allocator              allocator;
} ppd_plot_corner_desc;

/* Size of the corner figure in px for a desc (to size the document). */
PPD_API void       ppd_plot_corner_size(const ppd_plot_corner_desc *d, double *width, double *height);
/* Draw a corner plot with its top-left corner at (x0, y0) px. */
PPD_API ppd_status ppd_plot_corner(ppd_svg *svg, double x0, double y0, const ppd_plot_corner_desc *d, ppd_err *err);
/* A document holding one corner plot, written atomically to path. */
PPD_API ppd_status ppd_plot_corner_save(const char *path, const ppd_plot_corner_desc *d, ppd_err *err);

/* Fig. 4: rank histograms hist (D, B) of M cases with per-bin expected
   counts expect (B), the 99 % band [band_lo, band_hi] of a bin count, and
   optional p-values (D) printed in each panel title. names (D) may be NULL. */
PPD_API ppd_status ppd_plot_fig_sbc(const char *path, int D, const char *const *names, int B, const int *hist,
                                    const double *expect, double band_lo, double band_hi, const double *pvalues,
                                    int M, ppd_err *err);
/* Fig. 4b: per parameter, step histograms of the truths (prior draws)
   prior_hist (D, B) and of the data-averaged posterior dap_hist (D, B) on
   increasing bin edges (D, B+1), as ppd_sbc keeps them; optional two-sample
   KS p-values ks_p (D) in the panel titles; M cases for the heading.
   names (D) label the x axes and may be NULL. */
PPD_API ppd_status ppd_plot_fig_dap(const char *path, int D, const char *const *names, int B, const double *edges,
                                    const int *prior_hist, const int *dap_hist, const double *ks_p, int M,
                                    ppd_err *err);
/* Fig. 3: n_cases simulated spectra x_sim (n_cases, L) and MAP spectra
   x_map (n_cases, L) on the grid v (L), a panel each with a residual panel
   (sim - MAP) below. xlabel NULL -> "v [km/s]"; case_titles (n_cases) may be NULL. */
PPD_API ppd_status ppd_plot_fig_spectra(const char *path, int n_cases, int L, const double *v, const double *x_sim,
                                        const double *x_map, const char *const *case_titles, const char *xlabel,
                                        ppd_err *err);
/* Training curves: panels side by side, each with up to 4 series y (n). */
typedef struct ppd_plot_curve {
    const double *y;            /* (n) per epoch */
    int           n;
    const char   *label;
    const char   *color;        /* NULL -> palette */
} ppd_plot_curve;
typedef struct ppd_plot_curve_panel {
    const char           *title;
    const char           *ylabel; /* NULL -> "loss" */
    const ppd_plot_curve *curves;
    int                   n_curves;
    int                   ylog;
} ppd_plot_curve_panel;
PPD_API ppd_status ppd_plot_fig_curves(const char *path, const ppd_plot_curve_panel *panels, int n_panels,
                                       ppd_err *err);
/* Expected coverage vs credibility level: marginal curves cov_marg (D,
   n_levels), joint HPD cov_hpd (n_levels, may be NULL or NaN) and TARP ECP
   (n_tarp points, may be NULL), with the diagonal. */
PPD_API ppd_status ppd_plot_fig_coverage(const char *path, int D, const char *const *names, const double *levels,
                                         int n_levels, const double *cov_marg, const double *cov_hpd,
                                         const double *tarp_alpha, const double *tarp_ecp, int n_tarp,
                                         ppd_err *err);
#endif /* PPD_NO_PLOT */

/* =========================================================================
   >>obs  the observation model (LSF, pixel grid, noise, nuisances) and the
          reduction of an observed spectrum onto a model's grid
   =========================================================================
   FORWARD (ppd_obs_model, ppd_obs_simulate). A ppd_obs_desc says how a
   spectrograph sees the model's line; the zero desc is the paper's
   noise-free setup (the model's own 8 km/s Gaussian and grid, no noise, no
   nuisances: ppd_obs_simulate is then ppd_simulate). With any field set:
     1. the physical model runs on its own fine grid WITHOUT its instrument
        kernel (line.no_instrument = 1), giving x_int = 1 + F_line/F_cont;
     2. x_int - 1 is convolved with a Gaussian LSF: sigma in km/s, or
        sigma = c / (2 sqrt(2 ln 2) R) for a resolving power R (FWHM = c/R),
        fixed or drawn uniformly from [lo, hi] (then a nuisance parameter);
     3. the systemic-velocity offset dv_sys shifts it (x(v - dv_sys)) and it
        is averaged flux-conservingly over the observation pixels
        [v_lo + k dv, v_lo + (k+1) dv) (ppd_obs_rebin);
     4. veiling r (an extra, featureless continuum at 6300 A in units of the
        photosphere, e.g. Hartigan et al. 1991, ApJ 382, 617) scales the line
        contrast by 1/(1+r); a continuum error multiplies by
        cont (1 + slope v/100 km/s): y = cont (1 + slope v/100) (1 + (x-1)/(1+r));
     5. Gaussian noise, per pixel, of sigma = 1/SNR (continuum units) with
        log10 SNR uniform in [log10 snr_lo, log10 snr_hi], or sigma_pix[k]
        from a user's error array (also in continuum units);
     6. shape = 1: y -> (y - 1) / (sum_k (y_k - 1) dv), the profile per km/s
        of unit integrated line flux, so that cont and veiling drop out
        (they are then not drawn);
     7. or cont_fit = 1: y is divided by a linear continuum a + b v fitted to
        its own pixels with |v| >= cont_fit_v (default 150 km/s) by the same
        clipped least squares ppd_obs_reduce applies to an observed file
        (ppd_obs_observe then fits the same velocity windows). The network
        so sees what observe leaves: the line over a continuum of 1 carrying
        the noise of the continuum fit and whatever line flux falls in the
        windows. A continuum level and slope are divided out exactly, so
        they are not nuisances here (cont and slope must be left 0).
   The noise uses the rng the batch driver hands the simulator, so every
   row is a deterministic function of (seed, row). Nuisances (those with
   lo < hi) are appended to theta after the 9 physical parameters in the
   order sigma_lsf | R_lsf, dv_sys, cont, slope, veil, each with a uniform
   prior on [lo, hi]; ppd_obs_param names them. The posterior marginalises
   them like any parameter.

   REDUCTION (ppd_obs_read_*, ppd_obs_reduce): a text/CSV file (wavelength,
   flux[, error]; '#' comments; whitespace and/or commas) or .npy (N x 2|3);
   wavelengths in Angstrom, air (default) or vacuum, in any frame;
     v = c (s^2 - 1)/(s^2 + 1), s = lambda_vac / lambda0_vac (relativistic
     Doppler), lambda0 = 6300.304 A air (NIST ASD) = 6302.046 A vacuum,
   air <-> vacuum by the IAU standard (Morton 2000, ApJS 130, 403, eq. 8,
   Edlen 1966 as refit by Birch & Downs 1994): n - 1 = 8.34254e-5 +
   2.406147e-2/(130 - s^2) + 1.5998e-4/(38.9 - s^2), s = 1e4/lambda_vac
   (um^-1), lambda_air = lambda_vac / n (inverted by fixed-point iteration
   for air -> vacuum); then v -> v - rv (the star's velocity in the file's
   frame); a linear continuum a + b v fitted by least squares in windows
   away from the line (3 passes, rejecting pixels > 3 rms off: photospheric
   and telluric lines); without an error column the pixel noise comes from
   the continuum's scatter, measured on first differences of neighbouring
   pixels (1.4826 MAD / sqrt 2, so absorption lines resolved over several
   pixels do not count as noise); pixels whose flux (or error) is NaN, and pixels in
   user masks, are left out and counted; then the normalised flux is
   averaged flux-conservingly onto the model's pixels (errors propagated as
   independent). Model pixels not fully covered by good file pixels are
   MASKED and in-painted (see ppd_obs_reduce for why and how).

   THREADS: a ppd_obs_model is read-only after init; one ppd_obs_work per
   thread. */

#define PPD_OBS_LAMBDA0_AIR 6300.304   /* [O I] 3P2-1D2, air (NIST ASD) */
#define PPD_OBS_MAX_NUIS 5
#define PPD_OBS_MAX_MASK 32

typedef struct ppd_obs_desc {
    double lsf_sigma_lo, lsf_sigma_hi; /* Gaussian LSF sigma, km/s; hi > lo: drawn (nuisance sigma_lsf) */
    double lsf_R_lo, lsf_R_hi;         /* or a resolving power (FWHM = c/R); hi > lo: drawn (R_lsf) */
    double v_lo, v_hi, dv;             /* observation grid, km/s; dv = 0: the model's own grid */
    double snr_lo, snr_hi;             /* per-pixel continuum S/N, log-uniform; 0: no noise (hi 0 -> = lo) */
    const float *sigma_pix;            /* or per-pixel sigma (continuum units), n_sigma_pix = pixels */
    int n_sigma_pix;
    double rv_lo, rv_hi;               /* systemic-velocity offset dv_sys, km/s */
    double cont_lo, cont_hi;           /* continuum level factor (0 -> 1; lo < hi: drawn) */
    double slope_lo, slope_hi;         /* continuum slope, fraction per 100 km/s */
    double veil_lo, veil_hi;           /* veiling r >= 0 */
    int shape;                         /* 1: normalise by the integrated line flux */
    int cont_fit;                      /* 1: divide by a continuum fitted where |v| >= cont_fit_v, as observe does */
    double cont_fit_v;                 /* km/s; 0 -> 150 (needs >= 8 pixels of the grid beyond it, both sides) */
} ppd_obs_desc;

/* 1 when any field of d is set (0 for NULL or the zero desc). */
PPD_API int ppd_obs_active(const ppd_obs_desc *d);

typedef struct ppd_obs_model {
    ppd_model model;              /* the physical model (no_instrument when active) */
    ppd_obs_desc d;               /* filled copy; d.sigma_pix points to sigma_pix below */
    float *sigma_pix;             /* owned copy, or NULL */
    int active;
    int n_pix;                    /* observation pixels */
    double v_lo, dv;              /* pixel k spans [v_lo + k dv, v_lo + (k+1) dv) */
    int n_nuis, d_theta;          /* nuisances, 9 + n_nuis */
    int nuis_kind[PPD_OBS_MAX_NUIS];   /* PPD_OBS_NUIS_* */
    ppd_param_info nuis_info[PPD_OBS_MAX_NUIS];   /* name, unit, "linear", lo, hi */
} ppd_obs_model;
enum { PPD_OBS_NUIS_SIGMA = 0, PPD_OBS_NUIS_R, PPD_OBS_NUIS_RV, PPD_OBS_NUIS_CONT, PPD_OBS_NUIS_SLOPE, PPD_OBS_NUIS_VEIL };

/* Build the physical model from md and the observation model from od (NULL
   or zero = off). Errors (INVALID_ARG, naming the field): ranges with
   lo > hi, sigma/R/SNR <= 0 where set, veiling < 0, cont_fit with cont,
   slope or shape, or with fewer than 8 pixels beyond +-cont_fit_v on
   either side of the grid, a grid outside the
   model's (the model must cover [v_lo - max|dv_sys|, v_hi + max|dv_sys|]
   plus 4 LSF sigma), pixels finer than the model's bins, n_sigma_pix not
   equal to the pixel count or a sigma_pix entry <= 0 / non-finite. */
PPD_API ppd_status ppd_obs_create(ppd_obs_model *om, const ppd_model_desc *md, const ppd_obs_desc *od, ppd_err *err);
PPD_API void       ppd_obs_destroy(ppd_obs_model *om);
/* Centre of observation pixel k (km/s). */
PPD_API double     ppd_obs_vpix(const ppd_obs_model *om, int k);
/* Parameter i of theta (0..d_theta-1): the physical table, then the
   nuisances {name, unit, "linear", lo, hi}. NULL outside. */
PPD_API const ppd_param_info *ppd_obs_param(const ppd_obs_model *om, int i);
/* Draw theta (d_theta entries): ppd_prior_sample, then each nuisance
   uniform on [lo, hi]. As a ppd_prior_fn: user = the ppd_obs_model. */
PPD_API ppd_status ppd_obs_prior_sample(const ppd_obs_model *om, ppd_rng *rng, double *theta);
PPD_API ppd_status ppd_obs_prior_fn(void *user, ppd_rng *rng, double *theta, int d);

typedef struct ppd_obs_work {
    ppd_sim_work sim;
    float *xint;                  /* model bins */
    double *conv, *kern, *edges_in, *edges_out, *val;
    int kcap;
    const ppd_obs_model *om;
} ppd_obs_work;
PPD_API ppd_status ppd_obs_work_create(ppd_obs_work *w, const ppd_obs_model *om, ppd_err *err);
PPD_API void       ppd_obs_work_destroy(ppd_obs_work *w);

/* theta (d_theta) -> y (n_pix): steps 1-6 above. clean (may be NULL) gets
   the same spectrum without noise (in shape mode: normalised by the clean
   line flux). rng NULL: no noise. info may be NULL. Errors as ppd_simulate,
   OUT_OF_PRIOR for a nuisance outside its range, NO_SOLUTION in shape mode
   when the line flux is not positive. */
PPD_API ppd_status ppd_obs_simulate(const ppd_obs_model *om, const double *theta, float *y, float *clean,
                                    ppd_rng *rng, ppd_obs_work *w, ppd_sim_info *info, ppd_err *err);
/* ppd_obs_simulate as a ppd_simulator_fn: user = ppd_obs_work* (bound). */
PPD_API ppd_status ppd_obs_simulator(void *user, const double *theta, int d, float *x, int l, ppd_rng *rng,
                                     ppd_err *err);
/* Rows [i0, i1) over n_threads workspaces (as ppd_simulate_dataset):
   theta_out ((i1-i0) x d_theta), x_out ((i1-i0) x n_pix). */
PPD_API ppd_status ppd_obs_simulate_dataset(const ppd_obs_model *om, uint64_t seed, long i0, long i1, int n_threads,
                                            float *theta_out, float *x_out, ppd_batch_info *info,
                                            const ppd_logger *logger, ppd_err *err);
/* meta.json for an observational dataset: ppd_model_meta_json with d, l,
   names, units, scales, lo, hi and the velocity grid extended/replaced for
   the observation model, plus an "observation": {...} block (LSF, grid,
   noise, nuisances, shape, sigma_pix). extra as in ppd_model_meta_json. */
PPD_API ppd_status ppd_obs_meta_json(const ppd_obs_model *om, uint64_t seed, long n_rows, long n_redraws,
                                     const ppd_batch_info *info, const char *extra, char *buf, size_t cap,
                                     ppd_err *err);
/* Read back what a meta.json (or a model file's stored meta) says: md gets
   n_bins, v_max, norm, n_rays, n_r (the rest default); od the observation
   block (zero when absent). od->sigma_pix, when present, is allocated
   (*sigma_pix_out, free() it; pass NULL to skip it). FORMAT on a malformed
   block. */
PPD_API ppd_status ppd_obs_desc_from_meta(const char *json, ppd_model_desc *md, ppd_obs_desc *od,
                                          float **sigma_pix_out, ppd_err *err);

/* ---- spectrum reduction ---- */
/* Flux-conserving rebinning of a piecewise-constant function: input bins
   [edges_in[i], edges_in[i+1]) with values val_in[i] (n_in; edges strictly
   increasing), variances var_in (may be NULL) and bad flags bad_in (may be
   NULL) -> output bins edges_out (n_out + 1): val_out = overlap-weighted
   mean, var_out = sum w_i^2 var_i / (sum w_i)^2 (independent inputs),
   bad_out = 1 when an output bin is not fully covered by good input bins
   (coverage < 1 - 1e-9 of its width). var_out, bad_out may be NULL.
   The integral over any union of fully covered output bins is conserved. */
PPD_API ppd_status ppd_obs_rebin(const double *edges_in, const double *val_in, const double *var_in,
                                 const unsigned char *bad_in, int n_in, const double *edges_out, int n_out,
                                 double *val_out, double *var_out, unsigned char *bad_out, ppd_err *err);
/* Air <-> vacuum wavelengths in Angstrom (Morton 2000 eq. 8; valid > 2000 A). */
PPD_API double ppd_obs_vac_to_air(double lam_vac);
PPD_API double ppd_obs_air_to_vac(double lam_air);
/* Velocity (km/s) of lam relative to lam0, both vacuum, relativistic Doppler. */
PPD_API double ppd_obs_doppler(double lam_vac, double lam0_vac);

/* A spectrum as read: n rows of wavelength (A), flux and (has_err) error. */
typedef struct ppd_obs_spectrum {
    int n, n_cols, has_err;
    double *wave, *flux, *err;
} ppd_obs_spectrum;
/* Parse text: rows of numbers separated by whitespace and/or commas; '#'
   starts a comment; blank lines skipped; "nan"/"inf" accepted as numbers
   (NaN pixels are masked later). err_col: 0 = no errors, else the 1-based
   column of the errors (>= 3). Errors (FORMAT, naming the line): a
   non-numeric field, rows with different column counts, fewer than 2
   columns, err_col beyond the columns, fewer than 8 rows, more than 1e7. */
PPD_API ppd_status ppd_obs_read_text(const char *buf, size_t len, int err_col, ppd_obs_spectrum *sp, ppd_err *err);
/* A file: .npy (N x K float, K >= 2; by the magic bytes) or text. */
PPD_API ppd_status ppd_obs_read_file(const char *path, int err_col, ppd_obs_spectrum *sp, ppd_err *err);
PPD_API void       ppd_obs_spectrum_free(ppd_obs_spectrum *sp);

typedef struct ppd_obs_reduce_desc {
    int vacuum;                   /* 1: wavelengths in vacuum (default air) */
    double rv;                    /* km/s, subtracted: v_star = v_file - rv */
    int n_mask;                   /* masks [mask_lo[i], mask_hi[i]] in star-frame km/s */
    double mask_lo[PPD_OBS_MAX_MASK], mask_hi[PPD_OBS_MAX_MASK];
    int n_cont;                   /* continuum windows; 0 -> [-400,-150] and [150,400] */
    double cont_lo[PPD_OBS_MAX_MASK], cont_hi[PPD_OBS_MAX_MASK];
    double line_lo, line_hi;      /* must be inside the file; 0, 0 -> [-100, 100] clipped to the grid */
    int shape;                    /* 1: divide by the integrated line flux (as the model's shape mode) */
    uint64_t seed;                /* in-painting noise */
    double max_upsample;          /* file pixel / model pixel allowed in the line window; 0 -> 1.1 */
} ppd_obs_reduce_desc;

typedef struct ppd_obs_reduce_info {
    int n_in, n_nan, n_user_masked, n_cont_pix;
    int n_out_masked, n_out_uncovered;     /* model pixels in-painted (all), of which outside the file */
    double file_v_lo, file_v_hi;           /* star frame, km/s */
    double file_dv_line;                   /* median file pixel width in the line window, km/s */
    double cont_level, cont_slope;         /* fit: level at v = 0 (file units), slope per 100 km/s (fraction) */
    double cont_rms;                       /* residual rms in the windows after clipping (file units) */
    double cont_noise;                     /* pixel noise: 1.4826 MAD of first differences / sqrt 2 */
    double snr_file;                       /* cont_level / cont_noise, per file pixel */
    double snr_pix;                        /* median 1/sigma on the model grid (continuum units) */
    double line_flux;                      /* sum (y - 1) dv, km/s (before shape normalisation) */
    int used_errors;
} ppd_obs_reduce_info;

/* Reduce sp onto n_pix pixels [v_lo + k dv, v_lo + (k+1) dv): x (continuum
   units, or shape-normalised), sigma (same units), mask (1 = in-painted).
   MASKED PIXELS are in-painted: linear interpolation between the nearest
   good pixels (the continuum 1 beyond the file's ends) plus Gaussian noise
   of the median sigma (seeded), so that every pixel the network sees has
   the noise statistics it was trained on. Why this choice: the model
   profiles are smooth on the LSF scale, so a mask a few LSF widths wide
   (an airglow spike, a cosmic) costs a bias of at most curvature x
   width^2 / 8, while the alternative, training with random masks, needs a
   mask channel the encoder does not have; ppc leaves masked pixels out of
   its chi-square. Errors (INVALID_ARG / FORMAT, with numbers): wavelengths
   not strictly monotonic (duplicates included, naming the row), the line
   window not inside the file's range, file pixels coarser than
   max_upsample x dv in the line window, all continuum pixels masked (< 8),
   a non-positive continuum, shape mode with line flux < 3 sigma. */
PPD_API ppd_status ppd_obs_reduce(const ppd_obs_spectrum *sp, const ppd_obs_reduce_desc *rd, int n_pix, double v_lo,
                                  double dv, float *x, float *sigma, unsigned char *mask, ppd_obs_reduce_info *info,
                                  ppd_err *err);
/* Profile numbers on a uniform grid (v_lo, dv, n), base 1 (continuum) or 0
   (shape): FWHM of the highest peak's half-maximum span (interpolated),
   peak velocity, equivalent width sum (y - base) dv lambda0/c (A; emission
   > 0; for base 0 the area itself in the units of y x km/s). mask may be
   NULL (masked pixels are skipped for the peak). */
typedef struct ppd_obs_stats { double fwhm, v_peak, ew, peak; } ppd_obs_stats;
PPD_API ppd_status ppd_obs_stats_compute(const float *y, const unsigned char *mask, int n, double v_lo, double dv,
                                         double base, ppd_obs_stats *st, ppd_err *err);

/* ---- one call: reduce, check, report (what `ppdsbi observe` does) ---- */
/* The LSF sigma range (km/s) a model was trained for: the drawn or fixed
   observation LSF (sigma, or c / (2 sqrt(2 ln 2) R)), else the model's own
   instrument kernel (0, 0 without one). */
PPD_API ppd_status ppd_obs_model_lsf(const ppd_obs_model *om, double *sigma_lo, double *sigma_hi, ppd_err *err);

typedef struct ppd_obs_observe_desc {
    ppd_obs_reduce_desc reduce;   /* the reduction; reduce.shape is taken from the model */
    double R;                     /* the instrument's resolving power (>= 100), recorded, or 0 */
    double lsf_sigma;             /* or its Gaussian LSF sigma in km/s (> 0), recorded, or 0 */
    int err_col;                  /* recorded: the file column the errors came from (0: none) */
    const char *input;            /* recorded: the input's name (NULL -> "") */
} ppd_obs_observe_desc;

/* ppd_obs_reduce of sp onto the pixels of om (x, sigma, mask: om->n_pix
   each), in the model's normalisation (shape or continuum), then a check
   that the data constrain the grid, then the report. The report (*report,
   *report_len; both may be NULL; free with ppd_free(NULL, *report)) is a
   JSON object, "format": "ppdsbi-observed": frame, RV, continuum fit, S/N
   per file pixel and per model pixel, masks, coverage, the instrument's
   LSF against the model's, the grid (grid_v_lo_kms, grid_dv_kms, n_pix),
   the in-painted-pixel mask as a string of 0/1 and the per-pixel sigma.
   Errors: those of ppd_obs_reduce; INVALID_ARG when more than half of the
   model pixels would be in-painted (masked or outside the file), for R and
   lsf_sigma both set or out of range; OUT_OF_MEMORY. Nothing is returned
   in *report on error. */
PPD_API ppd_status ppd_obs_observe(const ppd_obs_spectrum *sp, const ppd_obs_model *om, const ppd_obs_observe_desc *od,
                                   float *x, float *sigma, unsigned char *mask, ppd_obs_reduce_info *info,
                                   char **report, size_t *report_len, ppd_err *err);
/* The continuum windows a model's spectra were normalised in (cont_fit):
   [v_lo, -cont_fit_v] and [cont_fit_v, v_hi] of its grid into rd->cont_lo/hi
   (rd->n_cont = 2); returns 0 and leaves rd alone for other models.
   ppd_obs_observe applies them when the caller gives no windows. */
PPD_API int ppd_obs_model_cont_windows(const ppd_obs_model *om, ppd_obs_reduce_desc *rd);
/* The report's path beside X.npy: "X.npy" -> "X.json", else path + ".json". */
PPD_API ppd_status ppd_obs_report_path(const char *xpath, char *out, size_t cap, ppd_err *err);
/* Write x (n_pix floats) to xpath (.npy) and the report beside it
   (ppd_obs_report_path), both atomically; both paths are checked writable
   first, and when the report cannot be written xpath is removed again, so
   a failure leaves neither file. IO errors name the path. */
PPD_API ppd_status ppd_obs_save(const char *xpath, const float *x, int n_pix, const char *report, size_t report_len,
                                ppd_err *err);

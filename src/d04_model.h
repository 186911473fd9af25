/* =========================================================================
   >>model  the 9-parameter forward model, its prior, and batch simulation
   =========================================================================
   theta = {v_A, c_s, theta_B, R_in, L_stell, L_FUV, L_EUV, L_Xray, inc}
   (paper order). theta is always in MODEL COORDINATES: log10 of the
   parameters marked log10 below, the value itself otherwise (so every entry
   is O(1-100) and fits float32 in theta.npy; L_EUV = 1e43 would not).

   #  name     unit    scale  support (model coords)   prior (paper sec. 2)
   0  v_A      V_K0    log10  [log10 0.03, 0]          uniform (log-uniform a)
   1  c_s      km/s    linear [5.6995, 8.0603]         uniform in T_ref = mu m_H c_s^2/k_B
                                                       in [5000, 10000] K [P], p ~ c_s
   2  theta_B  deg     linear [20, 70] [P]             uniform
   3  R_in     au      log10  [log10 0.04, log10 3]    0.7 N(log10 0.06, 0.15) + 0.3 U[log10 0.5,
                                                       log10 3], truncated (bimodal [P])
   4  L_stell  L_sun   log10  [-1, 1]                  N(0, 0.3), truncated
   5  L_FUV    erg/s   log10  [29, 33]                 N(31.5, 0.5), truncated
   6  L_EUV    s^-1    log10  [39, 43]                 N(41.5, 0.5), truncated (photon rate)
   7  L_Xray   erg/s   log10  [28, 32]                 N(30.3, 0.5), truncated
   8  inc      deg     linear [0, 90]                  uniform in i [P "uniform"]
   Shapes and centres are [U] (the paper's figure is not in the source); the
   truncated normals are exactly normalised in ppd_prior_log_prob. Parameter
   sets for which the wind has no solution (NO_SLOW / NO_A / NO_WIND) or no
   [O I] emission are redrawn by the batch driver: they truncate the prior
   further, as in the paper; ppd_prior_log_prob does NOT include that cut.

   MAPPING to the physics (>>wind, >>line): a = 10^theta0 = V_A0/V_K0 on every
   line; c = c_s/V_K(0.1 au), V_K(0.1 au) = 94.19 km/s (M_star/M_sun)^1/2,
   the same on every line (mode SS: T = T_ref (0.1 au/R0), c_s "varies across
   lines" [P]); theta' = theta_B; footpoints R_in..R_out = 4 au; sources as
   named; inc = observer inclination (0 face-on).
   What each parameter does: v_A, c_s, theta_B set the wind (mass loading,
   speed, rotation, geometry); R_in removes the inner, fast, dense lines;
   inc = observer inclination. With the default temperature law (thermal
   balance, >>line THERMAL BALANCE) the four luminosities set the emitting
   gas's temperature as well as its ionisation: L_Xray heats (and ionises)
   the bulk, L_FUV heats through grains (photoelectric) and ionises carbon,
   L_EUV heats and ionises the H II skin at the dense base (whose O is
   ionised by charge exchange, so it moves L_6300 least); c_s enters only
   through the wind and the launch temperature that selects the thermal
   branch. L_stell sets the photospheric continuum at 6300 A (a T_eff =
   4000 K blackbody, [U]) and so the continuum-normalised spectrum and the
   equivalent width; with norm = PPD_NORM_LUMINOSITY or PPD_NORM_AREA it is
   inert BY CONSTRUCTION (a 4000 K photosphere has no photons that ionise
   H, O or C, and stellar heating of the wind is not modelled). With the
   prescribed law (temp_law = PPD_TEMP_PRESCRIBED) c_s sets T and the
   luminosities act only through ionisation: L_FUV / L_EUV then move
   L_6300 by <~2%, L_Xray by ~10% over +-1.5 dex.

   CALIBRATION (tools/calib_sim.c prints the tables; tools/calib_out/ holds
   the 2000-draw runs of both laws and of each flow_work, seed 1). Observed LVC targets: Simon et
   al. 2016 (ApJ 831, 169: LVC in all 30 [O I] detections, BC/NC FWHM
   consistent with Keplerian broadening from 0.05-0.5 / 0.5-5 au, BC
   blueshifts largest near face-on); Rigliaco et al. 2013 (ApJ 772, 60: LVC
   blueshifted by a few km/s, 6300/5577 = 1..8, BC FWHM ~40-60, NC ~10
   km/s); Fang et al. 2018 (ApJ 868, 28: many LVCs blueshifted by > 1.5
   km/s, T 5000-10000 K, n_e 1e7-1e8 cm^-3); Banzatti et al. 2019 (ApJ 870,
   76, figures not retrieved here); L_6300 ~ 1e-6..1e-4 L_sun. Wind mass-loss
   rates are compared with T Tauri accretion rates, 1e-9..1e-7 M_sun/yr,
   median ~1e-8 (Hartmann et al. 1998, ApJ 495, 385).
   Thermal balance (temp_law PPD_TEMP_BALANCE; not yet the default: its
   profiles are 52% double-peaked and ~1 dex faint, and the demo SBC flags c_s,
   see Known mismatches below and docs/thermal.md): the one free constant is n_ref, chosen
   1e9 cm^-3 so that the wind's launch mass-loss rate (both hemispheres,
   sim_info.mdot) has median 4.7e-9 M_sun/yr (p05-p95 1.4e-10 - 1.9e-8),
   ~0.5 of a typical accretion rate. L_6300 hardly depends on it (the line
   re-emits a fraction of the absorbed X-ray and FUV power): its median is
   1.5e-6 / 2.2e-6 / 3.2e-6 / 2.8e-6 L_sun at n_ref 3e8 / 1e9 / 3e9 / 1e10.
   2000 prior draws, 47 redrawn (wind NO_A / NO_WIND):
     quantity        p05      p25      p50      p75      p95    observed   inside
     L_6300 [Lsun] 8.9e-8   7.0e-7   2.2e-6   5.1e-6   1.6e-5  1e-6..1e-4   69.5%
     L5577/L6300   0.051    0.165    0.30     0.50     0.93    0.125..1     76.4%
     FWHM [km/s]   21.7     41.3     72.5     140      215     10..150      78.4%
     centroid      -18.1    -6.4     -2.3     -0.54    -0.03   -30..0       98.7%
     Mdot [Msun/yr] 1.4e-10 1.7e-9   4.7e-9   9.6e-9   1.9e-8  1e-9..1e-7   82.5%
     double-peaked 52.5%
   Spearman rank correlation of log L_6300 with L_Xray 0.49, L_FUV 0.32,
   L_EUV 0.07, c_s 0.09 (R_in 0.47, theta_B 0.37, v_A -0.31). Moving one
   luminosity +1.5 / -1.5 dex from the prior centre (300 draws, median
   log10 L/L0): L_Xray +1.37 / -0.49, L_FUV +0.80 / -0.23, L_EUV +0.01 / -0.02.
   Known mismatches: L_6300 is ~1 dex fainter than typical LVCs (30% of
   draws below 1e-6 L_sun); the 6300 comes from a ring at the inner rim
   (L-weighted R_K/R_in median 1.5, p90/p10 2.7), so 52% of profiles are
   double-peaked (observed LVCs mostly single-peaked) and FWHM > 150 km/s
   for 22%, mostly at inc > 30 deg. Cause (heating/cooling budget,
   sim_info.budget): the P dV work of the expanding flow takes a median 81%
   of the neutral gas's X-ray + FUV heating (6300 re-emits 4%), so the fast
   tenuous wind is a few 100 K, and the rim's column (~1e22 cm^-2) shields
   the base of the outer lines. line.flow_work changes the P dV term:
   ISOTHERMAL (the isothermal wind's implied heating) 97% / 80% / 86% inside
   (L_6300 / 5577/6300 / FWHM), 46% double-peaked; NONE (static balance)
   100% / 23% / 99.7%, 11.8% double-peaked. line.xray_h_au = 0.05 au (X-rays
   from a coronal source above the star, see >>line RADIATION) with NONE
   and n_ref 4e9 (Mdot median 1.9e-8): 97.6% / 60.1% / 98.5%, centroid
   99.3%, but 19.9% double-peaked (57% at inc > 60 deg); line.fs_escape
   (63 um trapping) changes nothing (tau ~ 0.1 in the wind's gradient).
   The H II skin lacks metal-line cooling.
   Prescribed law (PPD_TEMP_PRESCRIBED, the default): T =
   clamp(T_ref (0.1 au/R0)^T_slope, T_floor T_ref/7500 K, T_max) with
   n_ref = 8e9 cm^-3, T_slope = 0.75, T_max = 1e4 K, T_floor = 3500 K at
   T_ref = 7500 K: L_6300 84.5% inside, 5577/6300 58.7% (cavity disks at
   the floor give 1e-4..1e-2), FWHM 89.7%, centroid 99.5%, 10.6%
   double-peaked; Mdot median 3.7e-8 M_sun/yr; rank correlation of
   L_6300 with c_s 0.85, with L_Xray / L_FUV / L_EUV 0.04 / 0.04 / 0.01.

   DEFAULTS (ppd_model_desc, zero = default):
     line: ppd_line_desc with n_rays 48 (adaptive rays, see >>line), n_r 96,
           n_bins 4000, v_max 250 km/s, sigma 8 km/s
     norm PPD_NORM_CONTINUUM; temp_law PPD_MODEL_TEMP_LAW (PPD_TEMP_PRESCRIBED);
     z0 0.15; q 0.5; M_star 1; mu 1.27;
     n_ref PPD_MODEL_NREF_BALANCE (1e9 cm^-3) with the balance,
           PPD_MODEL_NREF (8e9) with the prescribed law;
     T_max PPD_MODEL_TMAX (1e4 K), T_slope PPD_MODEL_TSLOPE (0.75),
     T_floor PPD_MODEL_TFLOOR (3500 K at T_ref 7500 K): prescribed law only;
     wind_n_table 0 (= the wind's default, 240 points); lambda_max 1e3;
     min_L6300 1e-10 L_sun (below: 'no emission', redrawn).
     Every one of these is written to meta.json ("physics") and read back
     by ppd_model_from_meta_json, which refuses a dataset whose constants
     or PPD_MODEL_PHYSICS_ID do not match.

   DATASETS and other simulators: downstream code (>>sbi) only sees (theta, x)
   rows. ppd_simulate_batch drives ANY ppd_simulator_fn + ppd_prior_fn with
   the same per-row RNG streams, redraw counting and threading; data made
   elsewhere (e.g. a Cloudy grid) enters as DIR/theta.npy (N x d float32),
   DIR/x.npy (N x l float32) and a meta.json with at least names, scales,
   lo, hi and the velocity grid (ppd_model_meta_json writes the full set;
   `ppdsbi simulate` writes all three).

   EXAMPLE:
     ppd_model m; ppd_model_desc md; memset(&md, 0, sizeof md);
     ppd_model_init(&m, &md, &err);
     ppd_sim_work w; ppd_sim_work_create(&w, &m, &err);
     double th[9]; ppd_rng r; ppd_rng_seed(&r, 1, 0); ppd_prior_sample(&r, th);
     float x[4000]; ppd_sim_info info;
     ppd_status s = ppd_simulate(&m, th, x, &w, &info, &err);   may fail: redraw
     ppd_sim_work_destroy(&w);
   THREADS: a ppd_model is read-only after init and may be shared; each
   thread needs its own ppd_sim_work. ppd_simulate allocates nothing: the
   wind's arrays go to an arena inside the workspace.
*/
#define PPD_NPARAM 9
#define PPD_MODEL_NREF 8e9     /* calibrated, see tools/calib_sim.c */
#define PPD_MODEL_TMAX 1.0e4
#define PPD_MODEL_TFLOOR 3500.0
#define PPD_MODEL_TSLOPE 0.75
#define PPD_MODEL_TFLOOR_TREF 7500.0 /* T_floor applies at this T_ref; it scales with T_ref */
#define PPD_MODEL_NREF_BALANCE 1e9    /* n_ref of the thermal-balance law, see CALIBRATION */

/* Emission temperature: 0 = default (see DEFAULTS). */
typedef enum ppd_temp_law {
    PPD_TEMP_DEFAULT = 0,
    PPD_TEMP_BALANCE = 1,      /* local thermal balance per cell (>>line THERMAL BALANCE) */
    PPD_TEMP_PRESCRIBED = 2    /* clamp(T_ref (0.1 au/R0)^T_slope, T_floor T_ref/7500 K, T_max) */
} ppd_temp_law;
#define PPD_MODEL_TEMP_LAW PPD_TEMP_PRESCRIBED

typedef enum ppd_norm {
    PPD_NORM_CONTINUUM = 0,    /* 1 + F_line/F_cont (photosphere at 6300 A from L_stell) */
    PPD_NORM_LUMINOSITY,       /* L_sun per km/s; sum x dv = L_6300 */
    PPD_NORM_AREA              /* per km/s; sum x dv = 1 */
} ppd_norm;

typedef struct ppd_param_info {
    const char *name, *unit, *scale;   /* scale "log10" or "linear" */
    double lo, hi;                      /* support, model coordinates */
} ppd_param_info;
/* Table row i in 0..8 (NULL otherwise). */
PPD_API const ppd_param_info *ppd_param(int i);
/* Model coordinates -> physical values (10^ for log10 parameters). */
PPD_API void ppd_param_physical(const double *theta, double *phys);

/* Draw one theta (model coordinates) from the prior. */
PPD_API ppd_status ppd_prior_sample(ppd_rng *rng, double *theta);
/* log density in model coordinates (normalised, truncation included).
   Outside the support: *lp = -inf and PPD_ERR_OUT_OF_PRIOR naming the
   parameter; NaN input -> PPD_ERR_INVALID_ARG. */
PPD_API ppd_status ppd_prior_log_prob(const double *theta, double *lp, ppd_err *err);

typedef struct ppd_model_desc {
    ppd_line_desc line;
    ppd_norm norm;
    double z0, q, M_star, mu;
    double n_ref, T_max, T_slope, T_floor;
    int    wind_n_table;
    double lambda_max;
    double min_L6300;
    ppd_temp_law temp_law;        /* 0 -> PPD_MODEL_TEMP_LAW */
} ppd_model_desc;
PPD_API ppd_status ppd_model_desc_defaults(ppd_model_desc *d, ppd_err *err);

typedef struct ppd_model {
    ppd_model_desc d;             /* filled copy */
} ppd_model;
PPD_API ppd_status ppd_model_init(ppd_model *m, const ppd_model_desc *desc, ppd_err *err);
/* Length of x (n_bins) and the velocity of bin k (km/s). */
PPD_API int    ppd_model_nx(const ppd_model *m);
PPD_API double ppd_model_vbin(const ppd_model *m, int k);

typedef struct ppd_sim_work {
    ppd_line_work line;
    double *prof;                 /* n_bins */
    unsigned char *arena; size_t arena_cap, arena_used;
    long arena_fallbacks;         /* allocations that did not fit (went to malloc) */
    ppd_allocator arena_alloc;
    const ppd_model *model;       /* set by ppd_sim_work_create / _bind */
} ppd_sim_work;
PPD_API ppd_status ppd_sim_work_create(ppd_sim_work *w, const ppd_model *m, ppd_err *err);
PPD_API void       ppd_sim_work_destroy(ppd_sim_work *w);

typedef struct ppd_sim_info {
    double L6300, L5577, L6363;   /* L_sun */
    double EW;                    /* equivalent width of 6300, Angstrom (emission > 0) */
    double lost;                  /* line fraction outside the velocity grid */
    double lambda, k;             /* wind eigenvalues */
    double lum_ne, lum_T, lum_r;  /* 6300-weighted n_e, T, r (au) */
    double mdot;                  /* wind mass-loss rate, both hemispheres, M_sun/yr (launch flux) */
    long   n_tcell, n_teval;      /* thermal balance: cells solved, evaluations (0: prescribed law) */
    ppd_thermal_rates budget;     /* thermal balance: heating and cooling terms of the wind, erg s^-1, upper
                                     hemisphere (ppd_line_result.budget; zero with the prescribed law) */
    double xray_absorbed;         /* X-ray power those cells absorb, erg s^-1 */
} ppd_sim_info;

/* Forward model: theta (9, model coordinates) -> x (n_bins floats, norm of
   the model). info may be NULL. Errors: OUT_OF_PRIOR (theta outside the
   support, naming it), NO_SOLUTION (wind: NO_SLOW/NO_A/NO_WIND; or no
   emission), NO_CONVERGE, NOT_FINITE; x is then untouched. */
PPD_API ppd_status ppd_simulate(const ppd_model *m, const double *theta, float *x, ppd_sim_work *w,
                                ppd_sim_info *info, ppd_err *err);

/* Profile statistics of a spectrum on the model grid (any norm: the
   continuum 1 is removed for PPD_NORM_CONTINUUM): FWHM of the highest peak's
   half-maximum span, line centroid, peak velocity, and the number of
   significant local maxima (>= 20% of the peak, separated by a dip below
   90% of the lower one) -> double_peaked. */
typedef struct ppd_spec_stats { double fwhm, centroid, v_peak; int n_peaks, double_peaked; } ppd_spec_stats;
PPD_API ppd_status ppd_spec_stats_compute(const ppd_model *m, const float *x, ppd_spec_stats *st, ppd_err *err);

/* ---- pluggable simulators and the batch driver ---- */
/* Any simulator: write x[0..l) for theta[0..d); may use rng for noise.
   Non-OK = failed draw (the driver redraws and counts it by status). */
typedef ppd_status (*ppd_simulator_fn)(void *user, const double *theta, int d, float *x, int l,
                                       ppd_rng *rng, ppd_err *err);
/* Any prior: draw theta[0..d). */
typedef ppd_status (*ppd_prior_fn)(void *user, ppd_rng *rng, double *theta, int d);
/* The paper prior as a ppd_prior_fn (user unused, d must be 9). */
PPD_API ppd_status ppd_prior_fn_default(void *user, ppd_rng *rng, double *theta, int d);
/* ppd_simulate as a ppd_simulator_fn: user = ppd_sim_work* whose model is
   set by ppd_sim_work_create (or ppd_sim_work_bind). */
PPD_API ppd_status ppd_model_simulator(void *user, const double *theta, int d, float *x, int l,
                                       ppd_rng *rng, ppd_err *err);

typedef struct ppd_batch_desc {
    ppd_simulator_fn sim;         /* required */
    void *user;                   /* passed to sim by every thread (sim must be thread-safe) ... */
    void *const *user_per_thread; /* ... unless this is set: thread t passes user_per_thread[t] */
    int n_threads;                /* 0 -> 1; with user_per_thread it must be <= its length */
    int d, l;                     /* theta and x lengths (required) */
    ppd_prior_fn prior;           /* NULL -> ppd_prior_fn_default (d must be 9) */
    void *prior_user;
    uint64_t seed;                /* row i draws from ppd_rng_seed(&r, seed, i) */
    long i0, i1;                  /* rows [i0, i1) of the dataset */
    int max_redraws;              /* per row; 0 -> 10000 */
    ppd_logger logger;            /* progress "simulate" (thread 0 reports) */
} ppd_batch_desc;

typedef struct ppd_batch_info {
    long n_rows, n_redraws;
    long by_status[PPD_STATUS_COUNT];  /* failed draws by status */
    long nonfinite;                    /* draws whose x had NaN/Inf (also redrawn) */
} ppd_batch_info;

/* Simulate rows [i0, i1): theta_out ((i1-i0) x d floats, model coords) and
   x_out ((i1-i0) x l floats). Each row's result depends only on (seed, i),
   so any thread count and any sharding give bitwise-identical rows. A row
   failing max_redraws times -> NO_SOLUTION naming the row. */
PPD_API ppd_status ppd_simulate_batch(const ppd_batch_desc *bd, float *theta_out, float *x_out,
                                      ppd_batch_info *info, ppd_err *err);

/* Convenience: the model over n_threads private workspaces. */
PPD_API ppd_status ppd_simulate_dataset(const ppd_model *m, uint64_t seed, long i0, long i1, int n_threads,
                                        float *theta_out, float *x_out, ppd_batch_info *info,
                                        const ppd_logger *logger, ppd_err *err);
/* Bind a workspace to a model for ppd_model_simulator. */
PPD_API void ppd_sim_work_bind(ppd_sim_work *w, const ppd_model *m);

/* meta.json text for a dataset (names, units, scales, bounds, norm, grid,
   seed, version, counts, and under "physics" every constant of the forward
   model with PPD_MODEL_PHYSICS_ID) into buf (cap bytes); INVALID_ARG if too small. */
PPD_API ppd_status ppd_model_meta_json(const ppd_model *m, uint64_t seed, long n_rows, long n_redraws,
                                       const ppd_batch_info *info, const char *extra, char *buf, size_t cap,
                                       ppd_err *err);

/* Identifies the hard-wired physics of the forward model (rates, cross
   sections, the thermal balance); changes whenever they change, so a
   dataset made by other physics is refused rather than silently re-modelled. */
#define PPD_MODEL_PHYSICS_ID "ppdsbi-oi-wind-2"
/* Rebuild the exact forward model of a dataset from its meta.json text (the
   "physics" object written by ppd_model_meta_json). Refuses with
   INVALID_ARG naming the problem when the object or any constant is missing
   (except flow_work, xray_h_au and fs_escape: absent means LOCAL, 0 and 0,
   what datasets without the keys were made with; present, they must be
   numbers), when an integer constant (counts, switches such as fs_escape
   and flow_work) is not integral (1.5 is refused, not truncated), or when
   physics_id is not
   PPD_MODEL_PHYSICS_ID. */
PPD_API ppd_status ppd_model_from_meta_json(const char *meta, ppd_model *m, ppd_err *err);
/* The same, stopping at the description (for callers that add to it, e.g. >>obs). */
PPD_API ppd_status ppd_model_desc_from_meta_json(const char *meta, ppd_model_desc *md, ppd_err *err);

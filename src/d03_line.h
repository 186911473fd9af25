/* =========================================================================
   >>line  [O I] 6300/5577/6363 emission from a 2-D disk wind, and profiles
   =========================================================================
   An analytic, per-cell replacement for the Cloudy post-processing of Nemer
   et al. (paper sec. 2.2): the wind of one straight field line (dimensionless
   table, self-similar in the footpoint radius R0) is mapped onto a spherical
   grid around the star, radiation is marched outward along every ray, and a
   local ionisation balance plus a 5-level O I atom give the [O I] emissivity.
   Ring cells (r, beta) then feed an exact-in-azimuth profile synthesiser.

   GEOMETRY ([P]+[D]). Each ray stands for a strip of
   solid angle 2 pi w_j of the upper hemisphere (w_j = its width in mu =
   sin(beta), beta = latitude above the midplane). Two ray sets:
   * paper_rays = 1: the paper's grid, n_rays (361) uniform in mu on [0, 1],
     trapezoid weights.
   * default: n_rays (48) rays only on the wind wedge z0 < tan b < tan t',
     with strip boundaries at field-line arc lengths s/R0 = 0, log-spaced
     1e-4..1e3, and infinity (tan b = t - (t - z0)/(1 + s cos t'), exact),
     each evaluated at its geometric-mean s. Because s is constant on a ray
     this packs rays into the dense wind base that a uniform-mu grid
     under-resolves. Accuracy over 40 prior draws against a 721-ray x
     160-cell paper grid: 48 x 96 gives |dL_6300/L| 0.7% mean (3.9% max),
     L_5577/L_6300 4%, spectrum 1.0% of the peak; the paper-style 121 x 40
     grid gives 8.6% / 13% / 9%.
   Lower hemisphere: occulted by the optically thick midplane, never summed
   [P]. Radius: n_r cells log-spaced in [r_min, r_max] = [0.04, 4] au [P]. Field lines are parallel straight lines
   from (R0, z0 R0) at angle theta' from the midplane; a point (r, beta) lies
   on the line with R0 = g(beta) r, g = (cos b tan t' - sin b)/(tan t' - z0),
   at arc length s/R0 = (cos b/g - 1)/cos t' — constant on a ray, so every
   wind field is a power law in r along a ray (n ~ r^-3/2, v ~ r^-1/2,
   T ~ r^-1 in mode SS). Rays with tan b <= z0 are inside the disk, rays with
   b >= theta' above every line: both empty. Cells with R0 outside
   [R_in, R_out] are empty and transparent; a cell cut by R0 = R_in or R_out
   keeps the covered fraction of its radial extent (path length and volume;
   state at the geometric centre of the covered part), so spectra move
   smoothly with R_in.
   Known inconsistency: exactly parallel lines conserve
   magnetic flux only for B_p ~ 1/R; with q > 0 the reconstructed 2-D wind does
   not conserve mass at R >~ R0/q. Only the per-line solution is exact.

   LOCAL STATE (sec. 3.2): n_H = n_ref (R0/au)^-3/2 rho^(s), v = V_K0 v^(s) with
   V_K0 = 29.785 km/s (M_star/M_sun)^1/2 (R0/au)^-1/2; v_R = v_p cos t',
   v_z = v_p sin t', v_phi. Temperature, two laws (src.thermal):
   * thermal = 1: the local thermal balance of every cell (THERMAL BALANCE
     below), launched from the wind's own isothermal T = T_ref (0.1 au/R0).
   * thermal = 0: a prescription, T = T_ref (0.1 au/R0)^T_slope (mode SS:
     T_slope = 1) limited to [T_floor, T_max]; with T_slope != 1 the emission
     T is decoupled from the wind's (which stays mode SS).
   The wind dynamics stays isothermal (mode SS) in both: only the emitting
   gas's T, ionisation and level populations see the balance.
   Beyond the end of the field table, velocities are frozen and ln rho is
   continued with the last log-log slope (only reached for s > 1e4 R0).

   RADIATION along each ray (sec. 3.3), cell by cell from r_min outward
   (nothing inside r_min is modelled; R_in >= 0.04 au keeps that consistent):
   * EUV: photon-conserving, grey, sigma_H = 6.30e-18 cm^2 (C2Ray threshold
     value). N_0 = Phi_EUV/(4 pi) s^-1 sr^-1; cell absorbs
     P = N (1 - exp(-sigma n_H (1-x) dr)); N -> N - P. Per-atom rate P/(n_H(1-x)V).
   * X-rays: one effective energy (1 keV), sigma_X = 2.27e-22 cm^2 per H
     (Glassgold, Najita & Igea 1997 fit), W = 37 eV per ion pair,
     zeta = L_X/(4 pi r^2) sigma_X/W exp(-sigma_X N_H(<r)), N_H to the cell
     centre. Plus a cosmic-ray floor zeta_CR = 1e-17 s^-1 (so x > 0 always).
     Source height (desc.xray_h_au = h, 0 = the star): T Tauri X-rays come
     from coronal and magnetospheric loops: the brightest COUP flares need
     loop semi-lengths up to ~1e12 cm, several R_* (Favata et al. 2005, ApJS
     160, 469, 32 flares), and disk X-ray
     models put a point source ~10 R_sun (~0.05 au) above the star (Glassgold,
     Najita & Igea 1997, ApJ 480, 344; Igea & Glassgold 1999, ApJ 518, 848).
     With h > 0 every cell sees F_X = L_X/(4 pi d^2), d its distance from
     (R, z) = (0, h) (each hemisphere its own source, mirrored like the wind;
     h = 0 is the stellar source), attenuated by the column along the
     straight path from that source, not along the ray. For parallel straight
     field lines the footpoint R0 = (R sin t' - z cos t')/(sin t' - z0 cos t')
     is linear along the path and s = (z/R0 - z0)/sin t', so N_H = (L/b)
     n_ref int R0^-1/2 rho_hat(s) d ln R0 from R_in to the cell's R0 (b =
     dR0/dt per path length L; 2 x 8-point Gauss-Legendre; the empty cavity
     R0 < R_in adds nothing). The path still crosses the inner lines at s ~
     0.1-1 because h ~ z0 R there: at the base of an R0 = 3 R_in line the
     column falls only to ~0.6 of the ray's (test line/xray_source), so 1-keV
     photons stay absorbed (tau ~ 5). Compton scattering into the shadow
     (Igea & Glassgold 1999) is not modelled. Cost: 16 field look-ups per
     cell; static balance 4.0 -> 6.3 ms per spectrum (2000 draws, one batch,
     shared 2-core AMD EPYC).
   * FUV (6-13.6 eV): acts only by ionising carbon (the electron source of
     neutral gas): chi = L_FUV/(4 pi r^2 F_D), F_D = 2.7e-3 erg cm^-2 s^-1,
     Gamma_C = 3.5e-10 chi exp(-3.76 A_V) s^-1 (Heays et al. 2017, Table 19),
     A_V = f_dust N_H/1.87e21 cm^-2 (Bohlin et al. 1978), f_dust = 0.1.
     With the thermal balance it also heats the gas through grains (below).
     Not modelled: the non-thermal O(1D) from OH photodissociation (Gorti
     et al. 2011), H2.
   * L_stell: a ~4000 K photosphere emits no ionising or C-ionising photons
     worth counting, so it does not enter the emission; it sets the 6300 A
     continuum (ppd_line_continuum), through which the continuum-normalised
     spectrum and the equivalent width depend on it.

   IONISATION (sec. 3.4, local steady state). x = n(H+)/n_H,
   n_e = n_H x + n_H x_C f_C+ with f_C+ = Gamma_C/(Gamma_C + alpha_C n_e),
   solved exactly for n_e(x) (a quadratic). H balance:
     P(x)/V + (zeta + beta_H n_e) n_H (1-x) = alpha_B n_e n_H x,
   solved as ln(lhs/n_e) = ln(rhs/n_e) in y = logit x (monotone, unique root;
   bracketed secant/Illinois to |dy| < 1e-9). Rates: alpha_B = 2.59e-13
   (T/1e4)^-0.7 (case B, Osterbrock); beta_H = Cen (1992); alpha_C =
   4.67e-12 (300/T)^0.60, alpha_O = 3.25e-12 (300/T)^0.66 (UMIST, Woodall
   et al. 2007). Oxygen: charge exchange with H (Stancil et al. 1999 fits)
   plus O photoionisation at the H per-atom EUV rate:
     n(O+)/n(O0) = (k_f n_H x + Gamma_H)/(k_r n_H (1-x) + alpha_O n_e).
   Protons, He, molecules, dust charge: not modelled.

   THERMAL BALANCE (thermal = 1). Per cell, heat(T) = cool(T), every term in
   erg s^-1 per H nucleus; each trial T re-solves the ionisation above, so
   x, n_e, f(O0), f(C+) and the EUV absorbed are consistent with T.
   Heating:
   * X-rays: f_heat(x_e) F_X sigma_X e^-tau_X, F_X = L_X/(4 pi r^2) (the power
     the 1-keV photons deposit per H), f_heat = 0.9971 [1 - (1 - x_e^0.2663)^1.3163]
     (fraction of a fast electron's energy that heats; Shull & van Steenberg
     1985, ApJ 298, 268, fit; x_e = n_e/n_H clamped to [1e-4, 1]). Its ion
     fraction f_ion = 0.3908 (1 - x_e^0.4092)^1.7592 gives 13.6 eV/f_ion = 35 eV
     per ion pair in neutral gas, the W = 37 eV used for zeta (the X-ray
     ionisation rate keeps W: at x_e > 0.1 it overestimates zeta, where
     recombination sets x anyway).
   * EUV: (photoionisations per H) x E_euv_exc, the mean photoelectron
     excess energy (desc, default 3 eV = (3/2) k T_* for a ~2.3e4 K
     spectrum in the optically thin limit, Osterbrock & Ferland 2006 sec.
     3.2; an assumption [U]: the EUV spectrum of T Tauri stars is not
     known; it matters only in the H II skin, whose O is ionised).
   * FUV photoelectric on small grains (Bakes & Tielens 1994, ApJ 427, 822,
     eqs. 42-43): 1e-24 f_dust eps G0, eps = 4.87e-2/(1 + 4e-3 psi^0.73) +
     3.65e-2 (T/1e4)^0.7/(1 + 2e-4 psi), psi = G0 T^1/2/n_e; G0 =
     L_FUV/(4 pi r^2 1.6e-3 erg cm^-2 s^-1) (Habing) e^(-1.8 A_V) (FUV
     continuum attenuation, Tielens & Hollenbach 1985, ApJ 291, 722);
     f_dust scales the grain abundance as it does A_V.
   * compression (D ln rho/Dt > 0), the P dV term below with the other sign.
   Cooling:
   * O I, all ten lines of the 5-level atom (63, 145, 44 um; 6300, 6363,
     6392, 5577, 2972, 2958 A): (O/H) f(O0) sum n_u beta_ul A_ul h nu.
     beta = 1 (optically thin) by default; desc.fs_escape = 1 traps the
     fine-structure lines (63, 44, 145 um) with the LVG escape probability
     beta = (1 - e^-tau)/tau (Castor 1970, MNRAS 149, 111; Sobolev), tau =
     (A lambda^3/8 pi)(g_u/g_l) n_l (1 - g_l n_u/(g_u n_l)) / |dv/dl| (cm^3
     s^-1 x cm^-3 / s^-1), in the statistical equilibrium (A -> beta A, two
     fixed-point passes from the thin populations) and in the cooling; the
     emission uses the same populations. |dv/dl| (s^-1) = V_K0 |d vp_hat/ds|
     / R0 (the poloidal acceleration along the line) + (3/2 pi) v_phi / R
     (the Keplerian shear (3/2) Omega averaged over directions, <|sin phi cos
     phi|> = 1/pi) [A]. In the wind the lines stay nearly thin: at n_H =
     1e10 cm^-3, 1500 K and |dv/dl| = 2e-6 s^-1 the 63 um tau is 0.11 (beta
     0.95; test line/fs_escape), because the supersonic gradient is steep and
     stimulated emission cancels ~85% of the absorption at T >> 228 K (a
     static slab of the same column would be thick).
   * [C II] 158 um, two-level (g 2, 4; E/k = 91.21 K, A = 2.29e-6 s^-1):
     (C/H) f(C+) f_u A h nu with de-excitation n_e 2.8e-7 (T/100)^-1/2 +
     n_H0 8e-10 (T/100)^0.07 cm^3 s^-1 (Hollenbach & McKee 1989, ApJ 342, 306,
     Table 8); at wind densities it is in LTE, where these do not matter.
   * hydrogen, Cen 1992 (ApJS 78, 341) fits, times n_e n_H0 or n_e n_H+
     (then / n_H): Ly alpha 7.5e-19 e^(-118348/T)/(1 + (T/1e5)^1/2);
     collisional ionisation 1.27e-21 T^1/2 e^(-157809/T)/(1 + (T/1e5)^1/2);
     recombination 8.70e-27 T^1/2 (T/1e3)^-0.2/(1 + (T/1e6)^0.7); free-free
     1.42e-27 g T^1/2, g = 1.3 (Rybicki & Lightman 1979 eq. 5.15b), all erg cm^3 s^-1.
   * adiabatic expansion: (1.1 + x_e) k T (-D ln rho/Dt) (P dV work of H, He
     and electrons; He/H = 0.1), D ln rho/Dt = v_p d ln rho/ds along the
     field line (the ray's s; rho and v_p from the wind table). The
     advection of internal energy, (3/2) k DT/Dt, is neglected: the balance
     is local. desc.flow_work chooses this term (ppd_flow_work): LOCAL (the
     default) as above; ISOTHERMAL adds the heating that the isothermal wind
     dynamics assumes, (1.1 + x_e) k T_wind (-D ln rho/Dt) with T_wind =
     T_ref (0.1 au/R0), so the net flow term is (1.1 + x_e) k (T_wind - T)
     (-D ln rho/Dt) and vanishes at the wind's own T; NONE drops it (a static
     balance, as a Cloudy post-processing of the wind). With LOCAL, P dV is
     the main sink of the neutral gas's X-ray and FUV heating (2000 prior
     draws, medians: 81% of that heating, against 4% re-emitted in 6300; of
     all cooling P dV is 21%, the O I lines 3%, hydrogen, mostly in the
     EUV-heated skin, 74%): the fast, tenuous wind stays at a few 100 K and
     the 6300 comes from the innermost field lines (R0 < 1.5 R_in).
   Not modelled: metal lines of ionised gas ([O II], [N II], [S II]: the H II
   skin is too hot, ~2e4 K), gas-grain collisions, H2, cosmic-ray heating.
   Solve: f(u) = ln(heat/cool) in u = ln T on the rate table's range
   30 K - 1e5 K (30 K or 1e5 K if no root inside). The first solved cell of
   each ray starts from its launch T and steps geometrically (0.15 in ln T,
   doubling) in the direction of the net heating until f changes sign, then
   Illinois regula falsi: the first root met from the launch T, the branch a
   parcel launched at that T relaxes to where the balance has several roots
   (thermal instability). Later cells continue from the previous cell's root
   (linear extrapolation of ln T, secant steps with the last slope, bracket
   then Illinois); a root with rising f (unstable) or no bracket in 8 steps
   falls back to the launch search. |f| < 2e-3 (heat = cool to 0.2%).
   Over 40 prior draws, continuation and a launch search in every cell give
   L_6300 within 0.16% and 5577/6300 within 0.14%. Cost: ~2.1 balance
   evaluations per cell (each = an ionisation solve + the 5-level atom),
   about 2x the prescribed law per spectrum.

   O I ATOM (sec. 3.5): levels 3P2, 3P1, 3P0, 1D2, 1S0 (NIST energies via PyNeb
   o_i_levels.dat); A-values from Cloudy Stout o_1.tp (NIST 2014, M1+E2);
   electron effective collision strengths from Stout o_1.coll (Bell,
   Berrington & Thomas 1998, MNRAS 293, L83 within 3P; Barklem 2007, A&A 462,
   781 to 1D2/1S0), log-log interpolated, end values held outside the table;
   H-atom de-excitation rates (Krems, Jamieson & Dalgarno 2006, ApJ 647,
   1531 for 1D2->3P; Abrahamsson, Krems & Dalgarno 2007, ApJ 654, 1171
   within 3P, held constant above 1000 K). No H rate for 1S0. Statistical
   equilibrium solved by 5x5 Gaussian elimination (partial pivoting).
   n_crit(1D2) = A_4/sum q_4J = 1.93e6 cm^-3 at 8000 K. Emission below
   T = 400 K is set to zero (Boltzmann factor of 1D2 < e^-57).
   Rates at a cell temperature come from a table in ln T (1024 nodes,
   30 K - 1e5 K, linear; Boltzmann factors exact) built once per workspace;
   ppd_oi_populations() uses the exact rates.

   EMISSIVITY (sec. 3.6, optically thin): j = (O/H) n_H f_O0 n_u A_ul h nu_ul,
   O/H = 4.9e-4, C/H = 2.7e-4 (Asplund et al. 2009). L = sum 2 pi w_j j r^2 dr.

   PROFILE (sec. 4). Observer along (sin i, 0, cos i); v_obs = -v.n (> 0 redshift).
   A ring cell's line-of-sight velocity follows an arcsine law with centre
   -v_z cos i and half-width sqrt(v_R^2 + v_phi^2) sin i. Default: the exact
   arcsine CDF at n_phi+1 azimuth nodes (uniform in phi on a half circle), with
   the CDF linear between them, deposited as exact bin integrals in O(n_phi)
   per cell (ramp differences + one prefix sum); `exact_azimuth` deposits the
   exact arcsine CDF at every bin edge instead (O(width)). Cells are sorted into
   n_tclass temperature classes (log-spaced 30 K - 3e4 K, nearest class; the
   thermal sigma is quantised to the class centre, <= 7% error in sigma_th),
   each class convolved with its thermal Gaussian sqrt(kT/m_O), then the sum
   with the instrument Gaussian sigma_inst = 8 km/s [P]; kernels are
   bin-integrated erf differences over +-6 sigma normalised to unit sum, on an
   internal grid of spacing ~sigma_inst/16 (an integer multiple of the output
   bin) padded by 6 sigma. The output bins are then cut from the cumulative
   profile by monotone (Fritsch-Butland) cubic Hermite interpolation, which
   conserves the mass of every internal bin exactly and cannot go negative.
   Output: prof[k] in fraction of the line per km/s; sum prof dv = 1 - lost.

   DEFAULTS (ppd_line_desc; zero = default):
     n_rays 48 (361 with paper_rays), n_r 96, r_min_au 0.04, r_max_au 4,
     R_out_au 4 (= r_max)
     n_bins 4000, v_max 250 km/s (grid [-v_max, v_max], bins 0.125 km/s)
     sigma_inst 8 km/s (no_instrument = 1 switches it off), n_tclass 24,
     n_phi 16, exact_azimuth 0, o_abund 4.9e-4, c_abund 2.7e-4, f_dust 0.1,
     T_eff_star 4000 K (photosphere for the 6300 A continuum), E_euv_exc 3 eV,
     flow_work PPD_FLOW_WORK_LOCAL, fs_escape 0 (thin), xray_h_au 0 (the star)

   EXAMPLE (see examples/line_profile.c):
     ppd_line_desc d; memset(&d, 0, sizeof d);
     ppd_line_work w; ppd_line_work_create(&w, &d, &err);
     ppd_line_field f = { n, s, rho, vp, vphi, 45.0, 0.15 };   table from >>wind
     ppd_line_src src; ppd_line_src_defaults(&src); src.R_in_au = 0.05;
     ppd_line_result res;
     ppd_line_emit(&w, &f, &src, &res, &err);             cells in w.cells
     ppd_line_profile(&w, w.cells, w.n_cells, 30.0, prof, &lost, &err);
     ppd_line_work_destroy(&w);
   THREADS: a workspace is used by one thread at a time; different workspaces
   run in parallel. No allocation after ppd_line_work_create.
*/

/* Constants (cgs unless stated). */
#define PPD_LINE_AU_CM      1.495978707e13
#define PPD_LINE_LSUN       3.828e33
#define PPD_LINE_KB         1.380649e-16
#define PPD_LINE_MH         1.6735575e-24
#define PPD_LINE_CLIGHT_KMS 299792.458
#define PPD_LINE_VK_AU_KMS  29.7847          /* sqrt(G M_sun / au) */
#define PPD_LINE_LAMBDA_6300 6300.304        /* air, Angstrom */

typedef struct ppd_line_desc {
    int    n_rays;       /* rays; 0 -> 48 (adaptive) or 361 (paper_rays) */
    int    paper_rays;   /* 1: rays uniform in sin(beta) on [0,1] as the paper; 0: log-spaced in s */
    int    n_r;          /* radial cells, log-spaced; 0 -> 96 */
    double r_min_au;     /* 0 -> 0.04 */
    double r_max_au;     /* 0 -> 4 */
    double R_out_au;     /* outermost footpoint; 0 -> 4 */
    int    n_bins;       /* output velocity bins; 0 -> 4000 */
    double v_max;        /* grid spans [-v_max, v_max] km/s; 0 -> 250 */
    double sigma_inst;   /* instrument Gaussian sigma, km/s; 0 -> 8 */
    int    no_instrument;/* 1: no instrument convolution */
    int    no_thermal;   /* 1: no thermal broadening */
    int    n_tclass;     /* temperature classes; 0 -> 24 */
    int    n_phi;        /* azimuth segments per half circle; 0 -> 16 */
    int    exact_azimuth;/* 1: exact arcsine CDF at every bin edge */
    double o_abund;      /* O/H; 0 -> 4.9e-4 */
    double c_abund;      /* C/H (gas); 0 -> 2.7e-4 */
    double f_dust;       /* FUV dust opacity / ISM; 0 -> 0.1 */
    double T_eff_star;   /* photospheric T_eff for the continuum, K; 0 -> 4000 */
    double E_euv_exc;    /* mean excess energy of EUV photoelectrons, eV (thermal balance); 0 -> 3 */
    int    flow_work;    /* thermal balance: the flow's P dV term, ppd_flow_work; 0 -> PPD_FLOW_WORK_LOCAL */
    int    fs_escape;    /* 1: O I 63/145/44 um lines trapped with the LVG escape probability (THERMAL
                            BALANCE); 0 -> optically thin */
    double xray_h_au;    /* height of the X-ray source above the star on the axis, au, 0..1 (RADIATION;
                            negative, > 1 or NaN refused); 0: the X-rays come from the star's centre along the rays */
    ppd_allocator allocator;
} ppd_line_desc;

/* The P dV work of the expanding wind in the thermal balance (THERMAL BALANCE). */
typedef enum ppd_flow_work {
    PPD_FLOW_WORK_LOCAL = 0,      /* cooling (1.1 + x_e) k T (-D ln rho/Dt) of the local flow */
    PPD_FLOW_WORK_ISOTHERMAL = 1, /* plus the heating that keeps the isothermal wind at its own T_wind:
                                     net (1.1 + x_e) k (T_wind - T)(-D ln rho/Dt) */
    PPD_FLOW_WORK_NONE = 2        /* static balance (no flow term), as a Cloudy post-processing */
} ppd_flow_work;

/* Fill the zero fields of *d with the defaults above; INVALID_ARG names a bad field. */
PPD_API ppd_status ppd_line_desc_defaults(ppd_line_desc *d, ppd_err *err);

/* Dimensionless wind of one field line (borrowed arrays, s ascending, s >= 0;
   rho in units of rho0, velocities in V_K0, s in R0). Filled directly from
   ppd_wind_sol, or from any analytic test flow. */
typedef struct ppd_line_field {
    int n;
    const double *s, *rho, *vp, *vphi;
    double theta_deg;    /* field-line angle from the midplane, deg */
    double z0;           /* base height z0/R0 */
} ppd_line_field;

/* Physical scales and radiation sources of one model. */
typedef struct ppd_line_src {
    double R_in_au;      /* innermost footpoint, au */
    double M_star;       /* M_sun */
    double n_ref;        /* n_H at the base of the R0 = 1 au line, cm^-3 */
    double T_ref;        /* wind temperature at R0 = 0.1 au, K */
    double T_slope;      /* T ~ R0^-T_slope (1 = mode SS) */
    double T_max, T_floor;  /* temperature limits, K */
    double L_stell;      /* L_sun */
    double L_FUV;        /* erg/s, 6-13.6 eV */
    double Phi_EUV;      /* ionising photons s^-1 */
    double L_X;          /* erg/s */
    int    thermal;      /* 1: T from the local thermal balance of every cell (see THERMAL
                            BALANCE; T_slope, T_max, T_floor unused, T_ref sets the launch T);
                            0: the prescribed law T_ref (0.1 au/R0)^T_slope in [T_floor, T_max] */
} ppd_line_src;
/* Literature defaults: R_in 0.05, M* 1, n_ref 5e8, T_ref 8000, T_slope 1,
   T_max 1e4, T_floor 30, L_stell 1, L_FUV 3e31, Phi_EUV 3e41, L_X 2e30. */
PPD_API void ppd_line_src_defaults(ppd_line_src *s);

/* ---- >>line thermal balance (see THERMAL BALANCE above) ---- */
/* Local state of one cell; rates are per H nucleus. */
typedef struct ppd_thermal_state {
    double T;            /* gas temperature, K */
    double nH;           /* H nuclei, cm^-3 */
    double x;            /* n(H+)/n_H */
    double ne;           /* electrons, cm^-3 */
    double fO0, fCp;     /* O0/O and C+/C */
    double FX;           /* X-ray power absorbed per H nucleus, erg s^-1 (F_X sigma_X e^-tau_X) */
    double euv_ion;      /* EUV photoionisations per H nucleus per s */
    double G0;           /* attenuated FUV field, Habing units (1.6e-3 erg cm^-2 s^-1) */
    double dlnrho_dt;    /* Lagrangian D ln(rho)/Dt of the flow, s^-1 (< 0: expansion) */
    double T_wind;       /* the wind's own (isothermal) T, K: used with PPD_FLOW_WORK_ISOTHERMAL */
    double dvdl;         /* |dv/dl| for the Sobolev optical depth of the O I fine-structure lines, s^-1
                            (used with desc.fs_escape; 0: optically thin) */
} ppd_thermal_state;
/* Every term, erg s^-1 per H nucleus (all >= 0). */
typedef struct ppd_thermal_rates {
    double h_xray, h_euv, h_pe, h_comp;          /* X-ray, EUV, grain photoelectric, compression */
    double c_oi, c_oi6300, c_oi63;               /* all O I lines; the 6300 line; the 63 um line */
    double c_cii, c_lya, c_rec, c_cion, c_ff;    /* [C II] 158 um, Ly alpha, recombination,
                                                    collisional ionisation, free-free */
    double c_adiab;                              /* adiabatic expansion (P dV work) */
    double heat, cool;                           /* totals */
} ppd_thermal_rates;
/* All rates at state *s with exact (untabulated) coefficients; d gives the
   abundances, f_dust and E_euv_exc (NULL: defaults). INVALID_ARG for T <= 0,
   negative or non-finite inputs, x outside [0, 1]. */
PPD_API ppd_status ppd_thermal_rates_eval(const ppd_line_desc *d, const ppd_thermal_state *s, ppd_thermal_rates *r,
                                          ppd_err *err);
/* Fractions of a fast electron's energy that go to heat / to H ionisation at
   electron fraction xe (Shull & van Steenberg 1985 fits; xe clamped to [1e-4, 1]). */
PPD_API double ppd_xray_fheat(double xe);
PPD_API double ppd_xray_fion(double xe);
/* Bakes & Tielens (1994) photoelectric efficiency at G0 (Habing), T (K), n_e (cm^-3). */
PPD_API double ppd_pe_efficiency(double G0, double T, double ne);

/* One emitting ring: luminosity (any unit), velocities km/s, T in K (<= 0: cold). */
typedef struct ppd_line_cell {
    double L, v_R, v_phi, v_z, T;
} ppd_line_cell;

typedef struct ppd_line_result {
    double L6300, L5577, L6363;   /* L_sun, upper hemisphere */
    double lum_ne, lum_T, lum_r;  /* 6300-weighted mean n_e (cm^-3), T (K), r (au) */
    int    n_cells;               /* emitting cells */
    double euv_escaped;           /* fraction of EUV photons leaving r_max (mean over rays) */
    long   n_tcell, n_teval;      /* thermal balance: cells solved, balance evaluations */
    ppd_thermal_rates budget;     /* thermal balance: every term summed over the solved cells of the upper
                                     hemisphere, erg s^-1 (n_H V x the per-H rate; zero with the prescribed law) */
    double xray_absorbed;         /* thermal balance: X-ray power absorbed by those cells, erg s^-1 */
} ppd_line_result;

/* Workspace: everything a spectrum needs, allocated once. Fields are
   read-only for the caller except that cells[0..n_cells) may be read. */
typedef struct ppd_line_work {
    ppd_line_desc d;              /* filled copy */
    ppd_line_cell *cells; int n_cells, cap_cells;
    double *r_edge;               /* n_r+1, au */
    double *ray_buf;              /* per-ray scratch */
    double *tab;                  /* rate table */
    double *hist;                 /* (n_tclass+1) x (n_int+2) */
    double *acc, *tmp;            /* n_int */
    double *kern;                 /* kernel scratch */
    double *herm;                 /* Hermite sub-bin weights, 3 x m */
    int    n_int, m_sub, pad;     /* internal grid: bins, output bins per internal bin, pad bins */
    double h_int, v0_int;         /* internal spacing and first edge, km/s */
    ppd_allocator allocator;
} ppd_line_work;

/* Allocate a workspace for *desc (copied; zero fields -> defaults). */
PPD_API ppd_status ppd_line_work_create(ppd_line_work *w, const ppd_line_desc *desc, ppd_err *err);
PPD_API void       ppd_line_work_destroy(ppd_line_work *w);

/* The emission model: writes the emitting ring cells (L in L_sun, 6300) into
   w->cells and the totals into *res. Errors: INVALID_ARG (bad field/src,
   naming it), NOT_FINITE (a non-finite cell state, naming ray and cell). */
PPD_API ppd_status ppd_line_emit(ppd_line_work *w, const ppd_line_field *f, const ppd_line_src *src,
                                 ppd_line_result *res, ppd_err *err);

/* Profile of n ring cells at inclination inc_deg (0 face-on): prof[n_bins]
   in fraction of sum(L) per km/s; *lost (may be NULL) = fraction outside
   the grid. Bin centres v_k = -v_max + (k+1/2) dv. */
PPD_API ppd_status ppd_line_profile(ppd_line_work *w, const ppd_line_cell *cells, int n, double inc_deg,
                                    double *prof, double *lost, ppd_err *err);

/* Column density N_H (cm^-2) from the X-ray source at (R, z) = (0, w->d.xray_h_au)
   to the point (R_au, z_au) through the wind of field line table f and
   scales src (n_ref, R_in_au) out to R0 = w->d.R_out_au; the quadrature the
   radiation march uses (RADIATION, X-rays). INVALID_ARG: a point below the
   base cone or outside R_in..R_out. */
PPD_API ppd_status ppd_line_xray_column(const ppd_line_work *w, const ppd_line_field *f, const ppd_line_src *src,
                                        double R_au, double z_au, double *N_H, ppd_err *err);

/* LVG escape probability (1 - e^-tau)/tau (1 - tau/2 below 1e-6; 1 for tau < 0; NaN for NaN). */
PPD_API double ppd_escape_beta(double tau);
/* Sobolev optical depth of the O I line u -> l for level densities n_l, n_u
   (cm^-3) in a velocity gradient dvdl (s^-1); 0 if dvdl <= 0 or no such line;
   NaN if any input is NaN; < 0 for an inverted pair (n_l = 0, n_u > 0 included). */
PPD_API double ppd_oi_sobolev_tau(int u, int l, double n_l, double n_u, double dvdl);

/* Velocity of output bin centre k (km/s). */
PPD_API double ppd_line_vbin(const ppd_line_desc *d, int k);
/* Temperature (K) that the profile uses for a cell at temperature T (class centre). */
PPD_API double ppd_line_tclass(const ppd_line_work *w, double T);
/* Photospheric continuum at 6300 A: L_v in L_sun per km/s for a blackbody of
   T_eff with total luminosity L_stell (L_sun). */
PPD_API double ppd_line_continuum(double L_stell, double T_eff);

/* One ray of the radiation/ionisation march (for tests and diagnostics):
   n cells with edges r_edge[0..n] (cm), hydrogen density nH[i] (cm^-3, 0 =
   empty), temperature T[i]; *src gives the luminosities. Writes x[i] (H+),
   ne[i], fO0[i] and the EUV photon rate N[0..n] entering each cell
   (N[n] = escaping), s^-1 sr^-1. Arrays written may be NULL except x. */
PPD_API ppd_status ppd_line_ray(const ppd_line_work *w, const ppd_line_src *src, int n, const double *r_edge,
                                const double *nH, const double *T, double *x, double *ne, double *fO0,
                                double *N, ppd_err *err);

/* One ray with the thermal balance: like ppd_line_ray, but T_launch[i] (K)
   is the launch temperature that selects the branch (and the wind's own
   T_wind for PPD_FLOW_WORK_ISOTHERMAL), dlnrho_dt[i] (s^-1) the flow's
   compression rate, and T[i] is written (the equilibrium). */
PPD_API ppd_status ppd_line_ray_thermal(const ppd_line_work *w, const ppd_line_src *src, int n, const double *r_edge,
                                        const double *nH, const double *T_launch, const double *dlnrho_dt, double *T,
                                        double *x, double *ne, double *fO0, double *N, ppd_err *err);

/* >>line O I atom. Level order 0..4 = 3P2, 3P1, 3P0, 1D2, 1S0. */
/* Statistical-equilibrium populations (sum 1) at T (K), electron density
   n_e and atomic-H density n_H0 (cm^-3), exact rates; INVALID_ARG for T <= 0
   or negative densities. */
PPD_API ppd_status ppd_oi_populations(double T, double n_e, double n_H0, double pop[5], ppd_err *err);
/* Boltzmann populations at T. */
PPD_API void   ppd_oi_lte(double T, double pop[5]);
/* Electron critical density of level 3 (1D2) or 4 (1S0): A_u / sum_l q_ul. NaN for other levels. */
PPD_API double ppd_oi_ncrit(int level, double T);
/* Einstein A (s^-1, u > l) and energies (cm^-1). */
PPD_API double ppd_oi_A(int u, int l);
PPD_API double ppd_oi_energy(int level);
/* Electron collision de-excitation rate q_ul (cm^3 s^-1) and H-atom rate. */
PPD_API double ppd_oi_qe(int u, int l, double T);
PPD_API double ppd_oi_qh(int u, int l, double T);

/* npe_vs_mcmc: the neural posterior against the exact one on noisy spectra.
   Observation model: x = f(theta) + N(0, sigma^2) per bin, sigma fixed (in
   continuum units), f = the built-in simulator on 1000 bins. Then the
   likelihood is explicit and the affine-invariant sampler (ppd_mcmc_run on
   ppd_spec_log_post) gives the true posterior of each test spectrum; the NPE
   (encoder + MAF trained on noisy simulations, the demo's recipe) is scored
   against it by C2ST (0.5 = indistinguishable), at several training budgets.
     1. simulate max(budgets) training spectra (prior, seed 1; row i is
        stream i, so a smaller budget is a prefix), add noise (one stream in
        row order: the prefix property holds for the noise too);
     2. per budget: train as `ppdsbi demo` does (encoder 16/32/64, 25 epochs,
        flow patience 5);
     3. test spectra: fresh prior draws whose noise-free S/N = peak(f - 1)/sigma
        lies in [30, 100], noise added;
     4. per spectrum, one reference chain (independent of the budgets): walkers
        start at the best NPE samples (budget 1) by the exact log posterior,
        a burn-in, walkers left far below the best are moved onto good ones,
        a second burn-in, then chunks of steps until the kept steps are at
        least 50 integrated autocorrelation times (or --max-steps);
     5. C2ST of 2000 chain rows (evenly spaced) vs 2000 NPE samples per budget,
        and the diagnostics that tell a narrow true posterior from a model
        mismatch: chi^2/dof at the true theta, at the best chain sample and at
        NPE samples; NPE/MCMC std per parameter; the fraction of chain rows
        inside the NPE's 90% highest-density region (by NPE log q).
   With --dir DIR the training set, models (npe_N_TAG.ppd, below) and chains
   (chain_K.npy) are kept there and reused, so budgets and spectra can be run
   by separate processes and the table redone cheaply; --extend continues a
   cached chain that is short of n >= 50 tau up to --max-steps.
   --sequential R: per spectrum also truncated sequential NPE (ppd_seq_train,
   R rounds, --seq-budget simulations in all, default the first budget; the
   same recipe, on noisy simulations of the built-in model), scored by C2ST
   against the same chain; its walkers start from the TSNPE samples.
   --indep P: the reference chain mixes independence Metropolis-Hastings
   moves (probability P per walker and step; ppd_mcmc_desc.p_indep) drawn
   from the TSNPE posterior (else the last budget's NPE) into the stretch
   move. The chain stays exact for any proposal; only its mixing, and so
   how soon it passes the 50 tau rule, depends on the proposal.
   --refit N (with --indep): after N kept steps, a flow fitted to the chain
   so far becomes the proposal and those steps count as burn-in; the
   proposal stays fixed from then on.
   --flow maf|nsf, --ensemble K: the NPE's flow kind and ensemble size
   (default: the library's, for TSNPE ppd_seq_train's); the README's tables
   were measured with --flow maf --ensemble 1.
   --embed SPEC: the NPE's flow sees x through an embedding net trained
   jointly with it (ppd_sbi_desc.embed, no encoder; SPEC as `ppdsbi train
   --embed`: "cnn:8,16", "mlp:256,128:18"; one flow, so --ensemble 1 or
   unset) instead of the encoder's 9 point estimates.
   Cached models are named after these options: npe_N_FLOW_kK[_emb-SPEC].ppd
   (FLOW maf|nsf|def, K the ensemble size or def; in SPEC ':' -> '-' and
   ',' -> '.'), TSNPE tsnpe_K_N_rR_FLOW_kK.ppd (TSNPE keeps the encoder), so variants share DIR (the
   training set and the chains) without colliding.
   Usage: build/npe_vs_mcmc [--quick] [--budgets N1,N2,..] [--spectra K]
     [--first K0] [--walkers W] [--burn B] [--chunk C] [--max-steps S]
     [--threads T] [--sigma s] [--dir DIR] [--train-only] [--extend]
     [--sequential R] [--seq-budget N] [--indep P] [--refit N] [--flow maf|nsf] [--ensemble K]
     [--embed SPEC]
   (defaults 3000, 10 spectra from the first, W 24, B 1000, C 1000, S 12000,
   T 1, sigma 0.01; --quick: budget 300, 2 spectra, tiny chains, a smoke run). */
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdlib.h>
#include <time.h>

enum { D = PPD_NPARAM, BINS = 1000, NB_MAX = 8, NC = 2000, NPE_N = 2000, WMAX = 200 };

static double now_s(void) { return (double)clock() / CLOCKS_PER_SEC; }

static int file_exists(const char *p) {
    FILE *f = fopen(p, "rb");
    if (f) fclose(f);
    return f != NULL;
}

static int cmp_float(const void *a, const void *b) {
    float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}

static double chi2_of(ppd_spec_post *sp, const double *th) {
    double lp, lpr;
    if (ppd_spec_log_post(sp, th, D, &lp, NULL) != PPD_OK || !(lp > -(double)INFINITY)) return INFINITY;
    if (ppd_prior_log_prob(th, &lpr, NULL) != PPD_OK) return INFINITY;
    return -2.0 * (lp - lpr);
}

/* max tau over parameters of chain (n, W, D); INFINITY when undefined */
static double tau_max_of(const double *chain, long n, int W, double *tau) {
    double tm = 0.0;
    int j;
    for (j = 0; j < D; j++) {
        if (ppd_mcmc_autocorr_time(chain, n, W, D, j, 5.0, &tau[j], NULL, NULL) != PPD_OK || !isfinite(tau[j])) return INFINITY;
        if (tau[j] > tm) tm = tau[j];
    }
    return tm;
}

/* the chain judged as emcee's docs advise: the first third of the kept
   steps is more burn-in (a start that is still drifting makes tau grow with
   n), tau and the samples come from the rest; converged iff n >= 50 tau_max */
typedef struct { long n_all, skip, n, n_ind; double tau_max, tau[D], acc, cpu, acc_ind; int converged; } chain_info;
static void judge(const double *chain, long n_all, int W, chain_info *ci) {
    ci->n_all = n_all; ci->skip = n_all / 3; ci->n = n_all - ci->skip;
    ci->tau_max = tau_max_of(chain + (size_t)ci->skip * W * D, ci->n, W, ci->tau);
    ci->converged = (double)ci->n >= 50.0 * ci->tau_max;
}

/* the independence proposal: a trained posterior at one spectrum's context */
typedef struct { const ppd_flow *f; float ctx[64]; } q_flow;
static ppd_status q_flow_lp(void *u, const double *x, int d, double *lq) {
    const q_flow *q = (const q_flow *)u;
    float th[D], l;
    int j;
    ppd_status s;
    for (j = 0; j < d; j++) th[j] = (float)x[j];
    s = ppd_flow_log_prob1(q->f, 1, th, q->f->c ? q->ctx : NULL, &l, 1, NULL);
    *lq = (double)l;
    return s;
}
static ppd_status q_flow_sample(void *u, ppd_rng *rng, double *y, int d, double *lq) {
    const q_flow *q = (const q_flow *)u;
    float th[D], l;
    int j;
    const float *c = q->f->c ? q->ctx : NULL;
    ppd_status s = ppd_flow_sample(q->f, c, 1, rng, NULL, th, NULL, NULL, 1, NULL);
    if (s == PPD_OK) s = ppd_flow_log_prob1(q->f, 1, th, c, &l, 1, NULL);
    for (j = 0; j < d; j++) y[j] = (double)th[j];   /* the float point q was evaluated at */
    *lq = (double)l;
    return s;
}

/* an unconditional MAF on (at most 12,000 evenly spaced) rows of a chain
   (n, W, D), in the prior box's logit space */
static int fit_proposal(const double *chain, long n, int W, ppd_flow *f, ppd_err *e) {
    long rows = n * W, k, nf = rows < 12000 ? rows : 12000;
    float *th = (float *)malloc(sizeof(float) * (size_t)nf * D);
    int kinds[D], j;
    double lo[D], hi[D];
    ppd_flow_desc fd;
    ppd_flow_train_desc td;
    if (!th) { ppd_err_set(e, PPD_ERR_OUT_OF_MEMORY, "fit_proposal: %ld rows", nf); return 1; }
    for (k = 0; k < nf; k++) {
        long r = (long)((double)k * (double)rows / (double)nf);
        for (j = 0; j < D; j++) th[k * D + j] = (float)chain[r * D + j];
    }
    for (j = 0; j < D; j++) { kinds[j] = PPD_PRIOR_BOX; lo[j] = ppd_param(j)->lo; hi[j] = ppd_param(j)->hi; }
    memset(&fd, 0, sizeof fd);
    fd.d = D; fd.c = 0; fd.seed = 3; fd.prior_kind = kinds; fd.prior_lo = lo; fd.prior_hi = hi;
    memset(&td, 0, sizeof td);
    td.seed = 3; td.patience = 10; td.max_epochs = 150;
    if (ppd_flow_create(f, &fd, e) || ppd_flow_fit(f, &td, (int)nf, th, NULL, NULL, e)) { free(th); ppd_flow_destroy(f); return 1; }
    free(th);
    return 0;
}

/* the noisy built-in simulator for ppd_seq_train: f(theta) + N(0, sigma^2) */
typedef struct { ppd_sim_work w; double sigma; } noisy_sim;
static ppd_status noisy_sim_fn(void *u, const double *th, int d, float *x, int l, ppd_rng *rng, ppd_err *err) {
    noisy_sim *ns = (noisy_sim *)u;
    int j;
    ppd_status s = ppd_model_simulator(&ns->w, th, d, x, l, rng, err);
    if (s != PPD_OK) return s;
    for (j = 0; j < l; j++) x[j] += (float)(ns->sigma * ppd_rng_normal(rng));
    return PPD_OK;
}

/* the reference chain of one spectrum -> *out (n, W, D), malloc'ed */
static int run_chain(ppd_spec_post *sps, void **users, int threads, const float *npe, int n_npe, int W, long burn,
                     long chunk, long max_steps, uint64_t seed, const char *part, const double *prev, long n_prev,
                     q_flow *qf, double p_indep, long refit, double **out, chain_info *ci) {
    double *init = (double *)malloc(sizeof(double) * (size_t)W * D), *lps = (double *)malloc(sizeof(double) * (size_t)n_npe);
    double *buf = (double *)malloc(sizeof(double) * (size_t)(max_steps + chunk) * W * D), t0 = now_s(), acc_sum = 0;
    double spread[D];
    ppd_rng jr;
    int *idx = (int *)malloc(sizeof(int) * (size_t)n_npe), w, s, j, nacc_chunks = 0, stage;
    long n = 0;
    ppd_err err;
    ppd_mcmc ch;
    ppd_mcmc_desc mc;
    ppd_flow fitted;
    q_flow qf2;
    int refitted = 0;
    memset(&fitted, 0, sizeof fitted);
    if (!init || !lps || !buf || !idx) { fprintf(stderr, "out of memory\n"); return 1; }
    ci->n_ind = 0; ci->acc_ind = 0;
    ppd_rng_seed(&jr, seed, 7);
    if (prev) {   /* --extend: continue a cached chain from its last step (chunk k keeps seed stage 2 + k) */
        memcpy(buf, prev, sizeof(double) * (size_t)n_prev * W * D);
        memcpy(init, prev + (size_t)(n_prev - 1) * W * D, sizeof(double) * (size_t)W * D);
        n = n_prev;
    }
    /* walkers: the W best NPE samples by the exact log posterior (an
       extended chain keeps its own last step) */
    for (s = 0; !prev && s < n_npe; s++) {
        double th[D];
        for (j = 0; j < D; j++) th[j] = npe[s * D + j];
        if (ppd_spec_log_post(&sps[0], th, D, &lps[s], &err) != PPD_OK) lps[s] = -INFINITY;
        idx[s] = s;
    }
    for (w = 0; !prev && w < W; w++) {   /* partial selection sort: W << n_npe */
        int b = w;
        for (s = w + 1; s < n_npe; s++) if (lps[idx[s]] > lps[idx[b]]) b = s;
        j = idx[w]; idx[w] = idx[b]; idx[b] = j;
        if (!(lps[idx[w]] > -(double)INFINITY)) { fprintf(stderr, "only %d NPE samples with a finite likelihood\n", w); return 1; }
        for (j = 0; j < D; j++) init[w * D + j] = npe[idx[w] * D + j];
    }
    /* stage 0, 1: burn-in (half each), walkers stuck far below the best
       moved onto good ones in between; stage 2: kept chunks */
    for (stage = prev ? 2 + (int)((n_prev + chunk - 1) / chunk) : 0;; stage++) {
        long ns = stage < 2 ? (burn / 2 > 10 ? burn / 2 : 10) : chunk;
        memset(&mc, 0, sizeof mc);
        mc.d = D; mc.n_walkers = W; mc.n_steps = ns; mc.n_burn = -1; mc.init = init; mc.logp = ppd_spec_log_post;
        mc.user_per_thread = users; mc.n_threads = threads; mc.seed = seed * 1000 + (uint64_t)stage;
        if (qf && p_indep > 0) { mc.p_indep = p_indep; mc.q_sample = q_flow_sample; mc.q_log_prob = q_flow_lp; mc.q_user = qf; }
        if (ppd_mcmc_run(&ch, &mc, &err)) { fprintf(stderr, "mcmc: %s\n", err.msg); return 1; }
        memcpy(init, ch.chain + (size_t)(ch.n_kept - 1) * W * D, sizeof(double) * (size_t)W * D);
        if (stage == 0) {
            const double *lpl = ch.logp + (size_t)(ch.n_kept - 1) * W;
            double best = -INFINITY;
            int good = 0, moved = 0;
            for (w = 0; w < W; w++) if (lpl[w] > best) best = lpl[w];
            /* posterior draws lie within ~ d/2 + a few sqrt(d/2) of the mode in log p */
            for (w = 0; w < W; w++) if (lpl[w] > best - 20.0) idx[good++] = w;
            for (j = 0; j < D; j++) {   /* the good walkers' spread: jitter scale for the moved ones */
                double s1 = 0, s2 = 0;
                for (s = 0; s < good; s++) s1 += init[idx[s] * D + j];
                s1 /= good;
                for (s = 0; s < good; s++) s2 += (init[idx[s] * D + j] - s1) * (init[idx[s] * D + j] - s1);
                spread[j] = good > 1 ? 0.1 * sqrt(s2 / good) : 0.0;
                if (!(spread[j] > 0)) spread[j] = 1e-4 * (ppd_param(j)->hi - ppd_param(j)->lo);
            }
            for (w = 0; w < W; w++)
                if (!(lpl[w] > best - 20.0)) {
                    const double *g = init + idx[(w * 7) % good] * D;
                    double th[D], lp = -INFINITY;
                    int tries;
                    for (tries = 0; tries < 100 && !(lp > -(double)INFINITY); tries++) {
                        for (j = 0; j < D; j++) th[j] = g[j] + spread[j] * ppd_rng_normal(&jr);
                        if (ppd_spec_log_post(&sps[0], th, D, &lp, &err) != PPD_OK) lp = -INFINITY;
                    }
                    if (lp > -(double)INFINITY) { memcpy(init + w * D, th, sizeof th); moved++; }
                }
            fprintf(stderr, "  burn-in 1: %ld steps, acceptance %.3f, %d walkers moved\n", ns, ch.acceptance, moved);
        }
        if (stage >= 2) {
            memcpy(buf + (size_t)n * W * D, ch.chain, sizeof(double) * (size_t)ns * W * D);
            n += ns;
            acc_sum += ch.acceptance; nacc_chunks++;
            if (ch.n_indep > 0) { ci->n_ind += ch.n_indep; ci->acc_ind += ch.acceptance_indep * (double)ch.n_indep; }
        }
        ppd_mcmc_free(&ch);
        if (stage >= 2 && refit > 0 && !refitted && n >= refit) {
            /* --refit: the kept steps so far become burn-in; the proposal
               from here on is a flow fitted to them (fixed afterwards, so
               the kept chain is an ordinary Metropolis-Hastings chain) */
            if (fit_proposal(buf, n, W, &fitted, &err)) { fprintf(stderr, "refit: %s\n", err.msg); return 1; }
            qf2.f = &fitted;
            qf = &qf2;
            refitted = 1;
            fprintf(stderr, "  refit: proposal flow fitted to %ld steps x %d walkers (%.0f CPU-s); counting restarts\n", n, W, now_s() - t0);
            n = 0; acc_sum = 0; nacc_chunks = 0; ci->n_ind = 0; ci->acc_ind = 0;
            continue;
        }
        if (stage >= 2) {
            judge(buf, n, W, ci);
            fprintf(stderr, "  kept %ld steps: last %ld: tau_max %.1f, n/tau %.1f (%.0f CPU-s)\n", n, ci->n, ci->tau_max,
                    ci->n / ci->tau_max, now_s() - t0);
            if (part) {   /* the chain so far, for a run cut short */
                size_t sh[3];
                sh[0] = (size_t)n; sh[1] = (size_t)W; sh[2] = D;
                if (ppd_npy_save_f64(part, buf, 3, sh, &err)) fprintf(stderr, "%s: %s\n", part, err.msg);
            }
            if (ci->converged || n >= max_steps) break;
        }
    }
    ci->acc = acc_sum / nacc_chunks; ci->cpu = now_s() - t0;
    if (refitted) ppd_flow_destroy(&fitted);
    ci->acc_ind = ci->n_ind > 0 ? ci->acc_ind / (double)ci->n_ind : (double)NAN;
    *out = buf;
    free(init); free(lps); free(idx);
    return 0;
}

int main(int argc, char **argv) {
    long budgets[NB_MAX], nmax = 0, burn = 1000, chunk = 1000, max_steps = 12000;
    int nb = 0, nspec = 10, first = 1, walkers = 24, threads = 1, train_only = 0, quick = 0, extend = 0, a, k, j, i, ib;
    int rounds = 0;
    long seq_budget = 0, refit = 0;
    double *prev, p_indep = 0, c2_seq_sum = 0;
    double sigma = 0.01, c2_sum[NB_MAX] = { 0 };
    noisy_sim *nsims = NULL;
    void **nusers = NULL;
    float *smp_seq = NULL;
    const char *dir = NULL, *embed = NULL;
    char path[1024], tag[160];
    ppd_emb_desc emb_d;
    float *theta = NULL, *x = NULL, *th_t, *x_t, *smp, *ref, *xs, *lq;
    ppd_model m;
    ppd_model_desc md;
    ppd_sbi_model post[NB_MAX], post_seq;
    int post_seq_set = 0;
    q_flow qf;
    ppd_rng rng;
    ppd_err err;
    ppd_sim_work *works;
    ppd_spec_post *sps;
    void **users;
    int tag_fl = 0, n_done = 0, n_conv = 0, ntest = 4000, n_seen = 0, flow_kind = 0, n_flows = 0;
    FILE *md_out = NULL;
    memset(&emb_d, 0, sizeof emb_d);
    for (a = 1; a < argc; a++) {
        const char *o = argv[a], *v = a + 1 < argc ? argv[a + 1] : NULL;
        if (!strcmp(o, "--quick")) { quick = 1; continue; }
        if (!strcmp(o, "--train-only")) { train_only = 1; continue; }
        if (!strcmp(o, "--extend")) { extend = 1; continue; }
        if (!v) { fprintf(stderr, "npe_vs_mcmc: %s needs a value\n", o); return 1; }
        a++;
        if (!strcmp(o, "--budgets")) {
            const char *p = v;
            while (p && *p && nb < NB_MAX) { budgets[nb++] = atol(p); p = strchr(p, ','); if (p) p++; }
        } else if (!strcmp(o, "--spectra")) nspec = atoi(v);
        else if (!strcmp(o, "--first")) first = atoi(v);
        else if (!strcmp(o, "--walkers")) walkers = atoi(v);
        else if (!strcmp(o, "--burn")) burn = atol(v);
        else if (!strcmp(o, "--chunk")) chunk = atol(v);
        else if (!strcmp(o, "--max-steps")) max_steps = atol(v);
        else if (!strcmp(o, "--threads")) threads = atoi(v);
        else if (!strcmp(o, "--sigma")) sigma = atof(v);
        else if (!strcmp(o, "--dir")) dir = v;
        else if (!strcmp(o, "--sequential")) rounds = atoi(v);
        else if (!strcmp(o, "--seq-budget")) seq_budget = atol(v);
        else if (!strcmp(o, "--indep")) p_indep = atof(v);
        else if (!strcmp(o, "--refit")) refit = atol(v);
        else if (!strcmp(o, "--flow") && (!strcmp(v, "maf") || !strcmp(v, "nsf"))) flow_kind = !strcmp(v, "maf") ? PPD_SBI_FLOW_MAF : PPD_SBI_FLOW_NSF;
        else if (!strcmp(o, "--ensemble") && atoi(v) >= 1 && atoi(v) <= PPD_SBI_MAX_FLOWS) n_flows = atoi(v);
        else if (!strcmp(o, "--embed")) {
            if (ppd_emb_parse(v, &emb_d, &err) != PPD_OK) { fprintf(stderr, "npe_vs_mcmc: --embed %s: %s\n", v, err.msg); return 1; }
            if (strlen(v) > 100) { fprintf(stderr, "npe_vs_mcmc: --embed %s: spec too long\n", v); return 1; }
            embed = v;
        }
        else { fprintf(stderr, "npe_vs_mcmc: unknown option or bad value: %s %s\n", o, v); return 1; }
    }
    if (quick) {
        if (!nb) budgets[nb++] = 300;
        nspec = 2; burn = 40; chunk = 40; max_steps = 80; walkers = 18;
    }
    if (!nb) budgets[nb++] = 3000;
    if (embed && n_flows > 1) { fprintf(stderr, "npe_vs_mcmc: --embed trains one flow (--ensemble 1 or unset)\n"); return 1; }
    {   /* the cache name's options tag */
        int t = snprintf(tag, sizeof tag, "_%s_k", flow_kind == PPD_SBI_FLOW_MAF ? "maf" : flow_kind == PPD_SBI_FLOW_NSF ? "nsf" : "def");
        if (n_flows) t += snprintf(tag + t, sizeof tag - (size_t)t, "%d", n_flows);
        else t += snprintf(tag + t, sizeof tag - (size_t)t, "def");
        tag_fl = t;
        if (embed) {
            const char *c;
            t += snprintf(tag + t, sizeof tag - (size_t)t, "_emb-");
            for (c = embed; *c && t < (int)sizeof tag - 1; c++) tag[t++] = *c == ':' ? '-' : *c == ',' ? '.' : *c;
            tag[t] = 0;
        }
    }
    for (ib = 0; ib < nb; ib++) {
        if (budgets[ib] < 100) { fprintf(stderr, "npe_vs_mcmc: budget %ld < 100\n", budgets[ib]); return 1; }
        if (budgets[ib] > nmax) nmax = budgets[ib];
    }
    if (nspec < 1 || first < 1 || walkers < 2 * D || walkers % 2 || walkers > WMAX || burn < 0 || chunk < 20 ||
        max_steps < chunk || threads < 1 || !(sigma > 0) || rounds < 0 || rounds > PPD_SEQ_MAX_ROUNDS || seq_budget < 0 ||
        p_indep < 0 || !(p_indep < 1)) {
        fprintf(stderr, "npe_vs_mcmc: bad arguments\n"); return 1;
    }
    memset(&md, 0, sizeof md);
    md.line.n_bins = BINS;
    if (ppd_model_init(&m, &md, &err)) { fprintf(stderr, "%s\n", err.msg); return 1; }
    th_t = (float *)malloc(sizeof(float) * (size_t)ntest * D);
    x_t = (float *)malloc(sizeof(float) * (size_t)ntest * BINS);
    smp = (float *)malloc(sizeof(float) * (size_t)NPE_N * D * nb);
    ref = (float *)malloc(sizeof(float) * NC * D);
    lq = (float *)malloc(sizeof(float) * (NC + NPE_N));
    works = (ppd_sim_work *)calloc((size_t)threads, sizeof *works);
    sps = (ppd_spec_post *)calloc((size_t)threads, sizeof *sps);
    users = (void **)calloc((size_t)threads, sizeof *users);
    xs = (float *)malloc(sizeof(float) * BINS * (size_t)threads);
    if (!th_t || !x_t || !smp || !ref || !lq || !works || !sps || !users || !xs) { fprintf(stderr, "out of memory\n"); return 1; }
    if (!seq_budget) seq_budget = budgets[0];
    if (rounds) {
        nsims = (noisy_sim *)calloc((size_t)threads, sizeof *nsims);
        nusers = (void **)calloc((size_t)threads, sizeof *nusers);
        smp_seq = (float *)malloc(sizeof(float) * (size_t)NPE_N * D);
        if (!nsims || !nusers || !smp_seq) { fprintf(stderr, "out of memory\n"); return 1; }
        for (k = 0; k < threads; k++) {
            if (ppd_sim_work_create(&nsims[k].w, &m, &err)) { fprintf(stderr, "%s\n", err.msg); return 1; }
            nsims[k].sigma = sigma; nusers[k] = &nsims[k];
        }
    }

    /* 1-2. models: cached or trained */
    for (ib = 0; ib < nb; ib++) {
        ppd_sbi_desc sd;
        ppd_sbi_report rep;
        ppd_dataset ds;
        double lo[D], hi[D], t0 = now_s();
        if (dir) {
            snprintf(path, sizeof path, "%s/npe_%ld%s.ppd", dir, budgets[ib], tag);
            if (file_exists(path)) {
                if (ppd_sbi_load(&post[ib], path, NULL, &err)) { fprintf(stderr, "%s: %s\n", path, err.msg); return 1; }
                fprintf(stderr, "loaded %s\n", path);
                continue;
            }
        }
        if (!theta) {
            theta = (float *)malloc(sizeof(float) * (size_t)nmax * D);
            x = (float *)malloc(sizeof(float) * (size_t)nmax * BINS);
            if (!theta || !x) { fprintf(stderr, "out of memory\n"); return 1; }
            if (ppd_simulate_dataset(&m, 1, 0, nmax, threads, theta, x, NULL, NULL, &err)) { fprintf(stderr, "%s\n", err.msg); return 1; }
            ppd_rng_seed(&rng, 2, 0);
            for (i = 0; i < (int)(nmax * BINS); i++) x[i] += (float)(sigma * ppd_rng_normal(&rng));
            fprintf(stderr, "simulated %ld training spectra (%.0f CPU-s)\n", nmax, now_s() - t0);
            t0 = now_s();
        }
        ds.n = (int)budgets[ib]; ds.d = D; ds.l = BINS; ds.theta = theta; ds.x = x;
        memset(&sd, 0, sizeof sd);
        sd.seed = 1; sd.n_threads = threads;
        sd.enc.filters[0] = 16; sd.enc.filters[1] = 32; sd.enc.filters[2] = 64;
        sd.enc_train.epochs = quick ? 2 : 25;
        sd.flow_train.patience = 5;
        sd.flow_kind = flow_kind; sd.n_flows = n_flows;
        if (embed) { sd.embed = emb_d; sd.no_encoder = 1; }
        for (j = 0; j < D; j++) { lo[j] = ppd_param(j)->lo; hi[j] = ppd_param(j)->hi; }
        sd.lo = lo; sd.hi = hi;
        if (ppd_sbi_train(&post[ib], &ds, &sd, &rep, &err)) { fprintf(stderr, "train: %s\n", err.msg); return 1; }
        fprintf(stderr, "trained N=%ld (%s): encoder %d epochs, flow %d epochs, val log q %.3f (%.0f CPU-s)\n", budgets[ib],
                tag + 1, rep.enc_epochs, rep.flow_epochs, rep.flow_best_val, now_s() - t0);
        if (dir) {
            snprintf(path, sizeof path, "%s/npe_%ld%s.ppd", dir, budgets[ib], tag);
            if (ppd_sbi_save(&post[ib], path, &err)) { fprintf(stderr, "%s: %s\n", path, err.msg); return 1; }
        }
    }
    free(theta); free(x);
    if (train_only) { for (ib = 0; ib < nb; ib++) ppd_sbi_destroy(&post[ib]); return 0; }

    /* 3. test spectra */
    if (ppd_simulate_dataset(&m, 777, 0, ntest, threads, th_t, x_t, NULL, NULL, &err)) { fprintf(stderr, "%s\n", err.msg); return 1; }
    for (k = 0; k < threads; k++) {
        if (ppd_sim_work_create(&works[k], &m, &err)) { fprintf(stderr, "%s\n", err.msg); return 1; }
        sps[k].model = &m; sps[k].work = &works[k]; sps[k].sigma0 = sigma; sps[k].xs = xs + (size_t)k * BINS;
        users[k] = &sps[k];
    }
    if (dir) { snprintf(path, sizeof path, "%s/npe_vs_mcmc.md", dir); md_out = fopen(path, "a"); }
    printf("| # | S/N | acceptance | n/tau_max | chi2/dof true, best, NPE median (first, last budget) | C2ST (budgets");
    for (ib = 0; ib < nb; ib++) printf(" %ld", budgets[ib]);
    printf(") | C2ST TSNPE (%ld, %d rounds) | NPE/MCMC std (geo. mean; last budget) | chain in NPE 90%% HDR (last budget) |\n"
           "|---|---|---|---|---|---|---|---|---|\n", seq_budget, rounds);
    ppd_rng_seed(&rng, 3, 0);
    for (i = 0; i < ntest && n_done < nspec; i++) {
        float *xo = x_t + (size_t)i * BINS, pk = 0;
        double snr, c2[NB_MAX], th_true[D], chi2_true, chi2_best = INFINITY, chi2_npe[2], *chain = NULL, mu[D], sd_m[D], ratio = 0;
        double frac_in = 0, zmax = 0, dmax = 0, c2_seq = NAN;
        float xclean[BINS];
        float cq[64], thr;
        chain_info ci;
        long nrows, s;
        int spec_no;
        for (j = 0; j < BINS; j++) if (xo[j] - 1.0f > pk) pk = xo[j] - 1.0f;
        snr = (double)pk / sigma;
        if (snr < 30 || snr > 100) continue;
        memcpy(xclean, xo, sizeof xclean);
        for (j = 0; j < BINS; j++) xo[j] += (float)(sigma * ppd_rng_normal(&rng));
        spec_no = ++n_seen;
        if (spec_no < first) continue;
        for (k = 0; k < threads; k++) sps[k].x = xo;
        for (j = 0; j < D; j++) th_true[j] = th_t[(size_t)i * D + j];
        for (ib = 0; ib < nb; ib++) {
            ppd_rng r2;
            ppd_rng_seed(&r2, 4000 + (uint64_t)spec_no, (uint64_t)budgets[ib]);
            post[ib].truncate = 0;
            if (ppd_sbi_posterior_sample(&post[ib], xo, NPE_N, &r2, smp + (size_t)ib * NPE_N * D, NULL, NULL, threads, &err)) {
                fprintf(stderr, "sample: %s\n", err.msg); return 1;
            }
        }
        /* 3b. TSNPE for this spectrum: cached or trained */
        if (rounds) {
            ppd_sbi_model sq_m;
            ppd_rng r2;
            double t0 = now_s();
            snprintf(path, sizeof path, "%s/tsnpe_%d_%ld_r%d%.*s.ppd", dir ? dir : ".", spec_no, seq_budget, rounds, tag_fl, tag);
            if (dir && file_exists(path)) {
                if (ppd_sbi_load(&sq_m, path, NULL, &err)) { fprintf(stderr, "%s: %s\n", path, err.msg); return 1; }
                fprintf(stderr, "spectrum %d: loaded %s\n", spec_no, path);
            } else {
                ppd_seq_desc q;
                ppd_seq_report rep;
                double lo[D], hi[D];
                memset(&q, 0, sizeof q);
                q.sbi.seed = 1; q.sbi.n_threads = threads;
                q.sbi.enc.filters[0] = 16; q.sbi.enc.filters[1] = 32; q.sbi.enc.filters[2] = 64;
                q.sbi.enc_train.epochs = quick ? 2 : 25;
                q.sbi.flow_train.patience = 5;
                q.sbi.flow_kind = flow_kind; q.sbi.n_flows = n_flows;
                for (j = 0; j < D; j++) { lo[j] = ppd_param(j)->lo; hi[j] = ppd_param(j)->hi; }
                q.sbi.lo = lo; q.sbi.hi = hi;
                q.sim = noisy_sim_fn; q.sim_user_per_thread = nusers; q.d = D; q.l = BINS;
                q.n_rounds = rounds; q.n_per_round = seq_budget / rounds; q.n_first = seq_budget - (rounds - 1) * q.n_per_round;
                q.seed = 5000 + (uint64_t)spec_no; q.n_threads = threads;
                if (ppd_seq_train(&sq_m, xo, &q, NULL, NULL, &rep, &err)) { fprintf(stderr, "spectrum %d: TSNPE: %s\n", spec_no, err.msg); return 1; }
                for (j = 1; j < rep.n_rounds; j++)
                    fprintf(stderr, "  TSNPE round %d: %s sampler, region log q >= %.2f, prior mass %.3g, acceptance %.3g, bound exceeded %ld, val log q %.2f\n",
                            j + 1, rep.round[j].sampler == PPD_SEQ_BOX ? "box" : "prior", rep.round[j].threshold, rep.round[j].prior_mass,
                            rep.round[j].acceptance, rep.round[j].bound_exceeded, rep.round[j].val_logq);
                fprintf(stderr, "spectrum %d: TSNPE %d rounds, %ld simulations, %.0f CPU-s\n", spec_no, rounds, rep.n_total, now_s() - t0);
                if (dir && ppd_sbi_save(&sq_m, path, &err)) { fprintf(stderr, "%s: %s\n", path, err.msg); return 1; }
            }
            ppd_rng_seed(&r2, 4000 + (uint64_t)spec_no, 999);
            if (ppd_sbi_posterior_sample(&sq_m, xo, NPE_N, &r2, smp_seq, NULL, NULL, threads, &err)) { fprintf(stderr, "sample: %s\n", err.msg); return 1; }
            if (!post_seq_set) post_seq_set = 1; else ppd_sbi_destroy(&post_seq);
            post_seq = sq_m;
        }
        /* 4. the reference chain: cached or run (started from budget 1's NPE, or TSNPE's) */
        snprintf(path, sizeof path, "%s/chain_%d.npy", dir ? dir : ".", spec_no);
        prev = NULL;
        if (dir && file_exists(path)) {
            ppd_array arr;
            if (ppd_npy_load(path, &arr, NULL, &err)) { fprintf(stderr, "%s: %s\n", path, err.msg); return 1; }
            if (arr.ndim != 3 || (int)arr.shape[1] < 2 * D || arr.shape[2] != D) { fprintf(stderr, "%s: bad shape\n", path); return 1; }
            walkers = (int)arr.shape[1];
            chain = (double *)malloc(sizeof(double) * arr.size);
            if (!chain) { fprintf(stderr, "out of memory\n"); return 1; }
            for (s = 0; s < (long)arr.size; s++) chain[s] = arr.data[s];
            s = (long)arr.shape[0];
            ppd_array_free(&arr, NULL);   /* clears arr */
            judge(chain, s, walkers, &ci);
            ci.cpu = 0;
            ci.acc = NAN;   /* in the run's log */
            snprintf(path, sizeof path, "%s/chain_%d.acc", dir, spec_no);
            { FILE *f = fopen(path, "r"); if (f) { if (fscanf(f, "%lf", &ci.acc) != 1) ci.acc = NAN; fclose(f); } }
            fprintf(stderr, "spectrum %d: loaded chain (%ld steps x %d walkers)\n", spec_no, ci.n_all, walkers);
            snprintf(path, sizeof path, "%s/chain_%d.npy", dir, spec_no);
            if (extend && !ci.converged && ci.n_all < max_steps) { prev = chain; chain = NULL; }
        }
        if (!chain) {
            size_t sh[3];
            char part[1100];
            snprintf(part, sizeof part, "%s/chain_%d.part.npy", dir ? dir : ".", spec_no);
            fprintf(stderr, "spectrum %d (test row %d, S/N %.0f): MCMC\n", spec_no, i, snr);
            if (prev) fprintf(stderr, "  extending the cached chain from %ld steps to at most %ld\n", ci.n_all, max_steps);
            {
                const ppd_sbi_model *qm = rounds ? &post_seq : &post[nb - 1];
                qf.f = &qm->flow;
                if (qm->c > 64 || ppd_sbi_context(qm, 1, xo, qf.ctx, 1, &err)) { fprintf(stderr, "context: %s\n", err.msg); return 1; }
            }
            if (run_chain(sps, users, threads, rounds ? smp_seq : smp, NPE_N, walkers, burn, chunk, max_steps, 100 + (uint64_t)spec_no,
                          dir ? part : NULL, prev, prev ? ci.n_all : 0, &qf, p_indep, refit, &chain, &ci))
                return 1;
            if (p_indep > 0) fprintf(stderr, "  independence moves: %ld, acceptance %.3f\n", ci.n_ind, ci.acc_ind);
            free(prev);
            if (dir) {
                FILE *f;
                sh[0] = (size_t)ci.n_all; sh[1] = (size_t)walkers; sh[2] = D;
                if (ppd_npy_save_f64(path, chain, 3, sh, &err)) { fprintf(stderr, "%s: %s\n", path, err.msg); return 1; }
                remove(part);
                snprintf(path, sizeof path, "%s/chain_%d.acc", dir, spec_no);
                if ((f = fopen(path, "w")) != NULL) { fprintf(f, "%.4f\n", ci.acc); fclose(f); }
            }
        }
        memmove(chain, chain + (size_t)ci.skip * walkers * D, sizeof(double) * (size_t)ci.n * walkers * D);
        nrows = ci.n * walkers;
        for (s = 0; s < NC; s++) {
            long r = (long)((double)s * (double)nrows / NC);
            double th[D];
            for (j = 0; j < D; j++) { th[j] = chain[r * D + j]; ref[s * D + j] = (float)th[j]; }
            if (s % 10 == 0) { double c = chi2_of(&sps[0], th); if (c < chi2_best) chi2_best = c; }
        }
        /* best chi^2: over 200 of those rows (the chain file keeps no log p) */
        chi2_true = chi2_of(&sps[0], th_true);
        /* the likelihood's f(theta_true) (float theta as stored) against the test spectrum before noise */
        for (j = 0; j < BINS; j++) if (fabs((double)sps[0].xs[j] - (double)xclean[j]) > dmax) dmax = fabs((double)sps[0].xs[j] - (double)xclean[j]);
        for (ib = 0; ib < 2; ib++) {   /* median chi^2 of 64 NPE samples, first and last budget */
            const float *sb = smp + (size_t)(ib ? nb - 1 : 0) * NPE_N * D;
            for (s = 0; s < 64; s++) {
                double th[D];
                for (j = 0; j < D; j++) th[j] = sb[s * D + j];
                cq[s] = (float)chi2_of(&sps[0], th);
            }
            qsort(cq, 64, sizeof(float), cmp_float);
            chi2_npe[ib] = 0.5 * ((double)cq[31] + (double)cq[32]);
        }
        for (j = 0; j < D; j++) {
            double s1 = 0, s2 = 0;
            for (s = 0; s < nrows; s++) s1 += chain[s * D + j];
            mu[j] = s1 / nrows;
            for (s = 0; s < nrows; s++) s2 += (chain[s * D + j] - mu[j]) * (chain[s * D + j] - mu[j]);
            sd_m[j] = sqrt(s2 / nrows);
            if (fabs(th_true[j] - mu[j]) / sd_m[j] > zmax) zmax = fabs(th_true[j] - mu[j]) / sd_m[j];
        }
        for (ib = 0; ib < nb; ib++) {
            ppd_c2st_desc cd;
            memset(&cd, 0, sizeof cd);
            cd.seed = 1;
            cd.max_epochs = quick ? 20 : 100;
            if (ppd_c2st(ref, NC, smp + (size_t)ib * NPE_N * D, NPE_N, D, &cd, &c2[ib], NULL, &err)) {
                fprintf(stderr, "c2st: %s\n", err.msg); return 1;
            }
            c2_sum[ib] += c2[ib];
        }
        if (rounds) {
            ppd_c2st_desc cd;
            memset(&cd, 0, sizeof cd);
            cd.seed = 1;
            cd.max_epochs = quick ? 20 : 100;
            if (ppd_c2st(ref, NC, smp_seq, NPE_N, D, &cd, &c2_seq, NULL, &err)) { fprintf(stderr, "c2st: %s\n", err.msg); return 1; }
            c2_seq_sum += c2_seq;
        }
        {   /* width and overlap against the last (largest) budget */
            const float *sb = smp + (size_t)(nb - 1) * NPE_N * D;
            double lr = 0;
            for (j = 0; j < D; j++) {
                double s1 = 0, s2 = 0, sdn;
                for (s = 0; s < NPE_N; s++) s1 += (double)sb[s * D + j];
                s1 /= NPE_N;
                for (s = 0; s < NPE_N; s++) s2 += ((double)sb[s * D + j] - s1) * ((double)sb[s * D + j] - s1);
                sdn = sqrt(s2 / NPE_N);
                lr += log(sdn / sd_m[j]);
                fprintf(stderr, "  %-8s MCMC %.4g +- %.3g (truth %.4g, z %.1f)  NPE(N=%ld) %.4g +- %.3g  ratio %.1f\n",
                        ppd_param(j)->name, mu[j], sd_m[j], th_true[j], (th_true[j] - mu[j]) / sd_m[j], budgets[nb - 1],
                        s1, sdn, sdn / sd_m[j]);
            }
            ratio = exp(lr / D);
            if (ppd_sbi_log_prob(&post[nb - 1], xo, NPE_N, sb, lq, threads, &err) ||
                ppd_sbi_log_prob(&post[nb - 1], xo, NC, ref, lq + NPE_N, threads, &err)) {
                fprintf(stderr, "log_prob: %s\n", err.msg); return 1;
            }
            qsort(lq, NPE_N, sizeof(float), cmp_float);
            thr = lq[NPE_N / 10];
            for (s = 0; s < NC; s++) frac_in += lq[NPE_N + s] >= thr;
            frac_in /= NC;
        }
        n_done++; n_conv += ci.converged;
        printf("| %d | %.0f | %.3f | %.1f | %.2f %.2f %.2f %.2f |", spec_no, snr, ci.acc, ci.n / ci.tau_max, chi2_true / BINS,
               chi2_best / BINS, chi2_npe[0] / BINS, chi2_npe[1] / BINS);
        for (ib = 0; ib < nb; ib++) printf(" %.3f", c2[ib]);
        printf(" | %.3f | %.1f | %.2f |\n", c2_seq, ratio, frac_in);
        fflush(stdout);
        if (md_out) {
            fprintf(md_out, "model %s spec %d snr %.0f steps %ld used %ld walkers %d tau_max %.1f n/tau %.1f acc %.3f conv %d "
                    "chi2dof %.4f %.4f %.4f %.4f zmax %.2f fdiff %.2g ratio %.2f in90 %.3f", tag + 1, spec_no, snr, ci.n_all, ci.n, walkers, ci.tau_max,
                    ci.n / ci.tau_max, ci.acc,
                    ci.converged, chi2_true / BINS, chi2_best / BINS, chi2_npe[0] / BINS, chi2_npe[1] / BINS, zmax,
                    dmax / sigma, ratio, frac_in);
            for (ib = 0; ib < nb; ib++) fprintf(md_out, " c2st_%ld %.4f", budgets[ib], c2[ib]);
            if (rounds) fprintf(md_out, " c2st_tsnpe_%ld_r%d %.4f", seq_budget, rounds, c2_seq);
            if (ci.n_ind > 0) fprintf(md_out, " indep %.2f acc_indep %.4f", p_indep, ci.acc_ind);
            fprintf(md_out, " tau");
            for (j = 0; j < D; j++) fprintf(md_out, " %.0f", ci.tau[j]);
            fprintf(md_out, "\n");
            fflush(md_out);
        }
        fprintf(stderr, "spectrum %d: %ld steps x %d walkers, tau_max %.1f, n/tau %.1f, acceptance %.3f, %.0f CPU-s, "
                "truth max |z| %.1f, max |f(theta_true) - x_clean| = %.2g sigma\n", spec_no, ci.n, walkers, ci.tau_max,
                ci.n / ci.tau_max, ci.acc, ci.cpu, zmax, dmax / sigma);
        free(chain);
    }
    printf("mean C2ST over %d spectra (%d chains with n >= 50 tau):", n_done, n_conv);
    for (ib = 0; ib < nb; ib++) printf(" N=%ld %.3f", budgets[ib], n_done ? c2_sum[ib] / n_done : (double)NAN);
    if (rounds) printf(" TSNPE(%ld, %d rounds) %.3f", seq_budget, rounds, n_done ? c2_seq_sum / n_done : (double)NAN);
    printf("\n");
    if (post_seq_set) ppd_sbi_destroy(&post_seq);
    for (k = 0; rounds && k < threads; k++) ppd_sim_work_destroy(&nsims[k].w);
    free(nsims); free(nusers); free(smp_seq);
    if (md_out) fclose(md_out);
    for (k = 0; k < threads; k++) ppd_sim_work_destroy(&works[k]);
    for (ib = 0; ib < nb; ib++) ppd_sbi_destroy(&post[ib]);
    free(th_t); free(x_t); free(smp); free(ref); free(lq); free(works); free(sps); free(users); free(xs);
    return 0;
}

/* toy_npe: neural posterior estimation with the ppdsbi C API on a toy
   simulator whose posterior is known, in ~60 lines.
     theta ~ N(0, I2), x_k = theta_0 + k/9 theta_1 + 0.3 eps_k, k = 0..9
   1. simulate 8000 pairs; 2. train the flow on x directly (no encoder: x is
   short); 3. sample p(theta | x_o), compare with the exact Gaussian; 4. MAP;
   5. save the model (load it back with ppd_sbi_load, or use it from the CLI:
   build/ppdsbi posterior --model toy_npe.ppd --x SPEC.npy --out s.npy).
   Build: make build/toy_npe; run: ./build/toy_npe [model path]. */
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"

enum { N = 8000, D = 2, L = 10, NS = 4000 };

static void simulate(ppd_rng *r, const float *th, float *x) {
    int k;
    for (k = 0; k < L; k++) x[k] = th[0] + (float)k / 9.0f * th[1] + 0.3f * (float)ppd_rng_normal(r);
}

int main(int argc, char **argv) {
    static float theta[N * D], x[N * L], smp[NS * D];
    float th_o[D] = { 0.5f, -1.0f }, x_o[L], map[D], lpmap;
    double m0 = 0, m1 = 0, P[4] = { 1, 0, 0, 1 }, det, mu[2], b[2] = { 0, 0 };
    const char *path = argc > 1 ? argv[1] : "toy_npe.ppd";
    ppd_dataset ds;
    ppd_sbi_desc sd;
    ppd_sbi_model model;
    ppd_sbi_report rep;
    ppd_flow_sample_info info;
    ppd_rng rng;
    ppd_err err;
    int i, k;
    ppd_rng_seed(&rng, 2026, 0);
    for (i = 0; i < N; i++) {                      /* 1. simulations */
        theta[i * D] = (float)ppd_rng_normal(&rng);
        theta[i * D + 1] = (float)ppd_rng_normal(&rng);
        simulate(&rng, theta + i * D, x + i * L);
    }
    ds.n = N; ds.d = D; ds.l = L; ds.theta = theta; ds.x = x;
    memset(&sd, 0, sizeof sd);                     /* 2. defaults: 15% test, flow 3 x (2 x 80) */
    sd.no_encoder = 1;
    sd.seed = 1;
    sd.flow_train.max_epochs = 60;
    sd.logger.fn = ppd_log_stderr;
    if (ppd_sbi_train(&model, &ds, &sd, &rep, &err)) { fprintf(stderr, "train: %s\n", err.msg); return 1; }
    printf("flow: %d epochs, best %d, validation log q %.3f\n", rep.flow_epochs, rep.flow_best_epoch, rep.flow_best_val);
    simulate(&rng, th_o, x_o);                     /* 3. an observation */
    if (ppd_sbi_posterior_sample(&model, x_o, NS, &rng, smp, NULL, &info, 1, &err)) { fprintf(stderr, "sample: %s\n", err.msg); return 1; }
    for (i = 0; i < NS; i++) { m0 += (double)smp[i * D] / NS; m1 += (double)smp[i * D + 1] / NS; }
    for (k = 0; k < L; k++) {                      /* exact: precision I + A^T A / s^2 */
        double a0 = 1.0, a1 = k / 9.0;
        P[0] += a0 * a0 / 0.09; P[1] += a0 * a1 / 0.09; P[3] += a1 * a1 / 0.09;
        b[0] += a0 * (double)x_o[k] / 0.09; b[1] += a1 * (double)x_o[k] / 0.09;
    }
    P[2] = P[1];
    det = P[0] * P[3] - P[1] * P[2];
    mu[0] = (P[3] * b[0] - P[1] * b[1]) / det;
    mu[1] = (P[0] * b[1] - P[2] * b[0]) / det;
    printf("posterior mean (%.3f, %.3f), exact (%.3f, %.3f), truth (%.1f, %.1f); acceptance %.3f\n",
           m0, m1, mu[0], mu[1], (double)th_o[0], (double)th_o[1], info.acceptance);
    if (ppd_sbi_map(&model, x_o, 10000, 100, &rng, map, &lpmap, 1, &err)) { fprintf(stderr, "map: %s\n", err.msg); return 1; }
    printf("MAP (%.3f, %.3f), log q %.3f (the exact mode is the exact mean)\n", (double)map[0], (double)map[1], (double)lpmap);
    if (ppd_sbi_save(&model, path, &err)) { fprintf(stderr, "save: %s\n", err.msg); return 1; }  /* 5. */
    printf("wrote %s\n", path);
    ppd_sbi_destroy(&model);
    return 0;
}

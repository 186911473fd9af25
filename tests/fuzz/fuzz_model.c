/* libFuzzer target: the model loaders. Byte 0 mod 3 picks the part (0: encoder
   ppd_enc_deserialize, 1: flow ppd_flow_deserialize, 2: the whole model file
   payload ppd_sbi_deserialize); the rest is the payload as it sits inside a
   model blob (behind the CRC, which fuzz_blob covers). A loaded model is run once on a small input, so
   a config that disagrees with its allocations shows up under ASan. */
#define PPDSBI_IMPLEMENTATION
#include "../../ppdsbi.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    ppd_rd r;
    ppd_err e;
    ppd_status s;
    if (size < 1) return 0;
    r.p = data + 1; r.len = size - 1; r.pos = 0; r.err = &e;
    if (data[0] % 3 == 2) {
        ppd_sbi_model m;
        s = ppd_sbi_deserialize(&m, &r, NULL, &e);
        if (s == PPD_OK) {
            int L = m.l, D = m.d, j;
            if (L >= 1 && L <= (1 << 16) && D >= 1 && D <= 4096) {
                float *x = (float *)malloc((size_t)L * sizeof *x), *th = (float *)malloc((size_t)D * sizeof *th);
                float lp = 0.0f;
                if (x && th) {
                    for (j = 0; j < L; j++) x[j] = 1.0f + 0.01f * (float)j;
                    for (j = 0; j < D; j++) th[j] = (float)(0.5 * (m.lo[j] + m.hi[j]));
                    (void)ppd_sbi_log_prob(&m, x, 1, th, &lp, 1, &e);
                }
                free(x); free(th);
            }
            ppd_sbi_destroy(&m);
        } else if (s != PPD_ERR_FORMAT && s != PPD_ERR_VERSION && s != PPD_ERR_OUT_OF_MEMORY &&
                   s != PPD_ERR_INVALID_ARG) {
            __builtin_trap();
        }
    } else if (data[0] % 3 == 0) {
        ppd_enc enc;
        s = ppd_enc_deserialize(&enc, &r, NULL, &e);
        if (s == PPD_OK) {
            ppd_enc_ws ws;
            int L = enc.d.n_in, S = enc.d.n_latent, i;
            if (L >= 1 && L <= (1 << 16) && S >= 1 && S <= 4096 && ppd_enc_ws_create(&ws, &enc, 1, &e) == PPD_OK) {
                float *x = (float *)malloc((size_t)L * sizeof *x), *z = (float *)malloc((size_t)S * sizeof *z);
                if (x && z) {
                    for (i = 0; i < L; i++) x[i] = 1.0f + 0.01f * (float)i;
                    (void)ppd_enc_forward(&enc, &ws, x, 1, z, &e);
                }
                free(x); free(z);
                ppd_enc_ws_destroy(&ws);
            }
            ppd_enc_destroy(&enc);
        } else if (s != PPD_ERR_FORMAT && s != PPD_ERR_VERSION && s != PPD_ERR_OUT_OF_MEMORY &&
                   s != PPD_ERR_INVALID_ARG) {
            __builtin_trap();
        }
    } else {
        ppd_flow f;
        s = ppd_flow_deserialize(&f, &r, NULL, &e);
        if (s == PPD_OK) {
            int D = f.d, C = f.c, i;
            if (D >= 1 && D <= 4096 && C >= 0 && C <= 4096) {
                float *th = (float *)calloc((size_t)D, sizeof *th), *cx = (float *)calloc((size_t)C + 1, sizeof *cx);
                float lp = 0.0f;
                if (th && cx) {
                    for (i = 0; i < D; i++) th[i] = 0.1f * (float)i;
                    (void)ppd_flow_log_prob1(&f, 1, th, cx, &lp, 1, &e);
                }
                free(th); free(cx);
            }
            ppd_flow_destroy(&f);
        } else if (s != PPD_ERR_FORMAT && s != PPD_ERR_VERSION && s != PPD_ERR_OUT_OF_MEMORY &&
                   s != PPD_ERR_INVALID_ARG) {
            __builtin_trap();
        }
    }
    return 0;
}

/* libFuzzer target: the observed-spectrum text/CSV reader and the reduction
   onto a model grid (ppd_obs_read_text + ppd_obs_reduce). Build: tools/fuzz.sh
   (make fuzz). Seeds: tests/fuzz/corpus_obs/. */
#define PPDSBI_IMPLEMENTATION
#include "../../ppdsbi.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    ppd_obs_spectrum sp;
    ppd_err e;
    int err_col = size > 0 ? (data[0] % 5 == 4 ? 3 : 0) : 0;
    ppd_status s = ppd_obs_read_text((const char *)data, size, err_col, &sp, &e);
    if (s == PPD_OK) {
        float x[64], sg[64];
        unsigned char mk[64];
        ppd_obs_reduce_desc rd;
        ppd_obs_reduce_info inf;
        int k;
        if (sp.n < 8 || !sp.wave || !sp.flux || !sp.err || sp.n_cols < 2) __builtin_trap();
        memset(&rd, 0, sizeof rd);
        rd.line_lo = -20; rd.line_hi = 20;
        rd.n_cont = 1; rd.cont_lo[0] = -400; rd.cont_hi[0] = 400;
        s = ppd_obs_reduce(&sp, &rd, 64, -64.0, 2.0, x, sg, mk, &inf, &e);
        if (s == PPD_OK) {
            for (k = 0; k < 64; k++) if (!isfinite(x[k]) || !isfinite(sg[k]) || mk[k] > 1) __builtin_trap();
        } else if (!e.msg[0]) __builtin_trap();
        ppd_obs_spectrum_free(&sp);
    } else {
        if (s != PPD_ERR_FORMAT && s != PPD_ERR_OUT_OF_MEMORY) __builtin_trap();
        if (e.status != s || !e.msg[0] || sp.wave) __builtin_trap();
    }
    return 0;
}

/* Writes tests/fuzz/corpus_model/ seeds: serialised encoders and flows of a
   few small configs, prefixed by the selector byte of fuzz_model.c. The
   committed flow_* and sbi_{no_,}encoder seeds are older formats (flow v1,
   model v1) and are kept as they are: tests/test_emb.c loads them as old
   files; restore them with git after running this.
   Build and run from the repo root:
     cc -std=c99 -Itests tests/fuzz/make_model_seeds.c -o build/make_model_seeds -lm && ./build/make_model_seeds */
#define PPDSBI_IMPLEMENTATION
#include "../../ppdsbi.h"

static void put(const char *name, unsigned char sel, const ppd_buf *b) {
    char path[256];
    ppd_buf o;
    memset(&o, 0, sizeof o);
    ppd_buf_put(&o, &sel, 1);
    ppd_buf_put(&o, b->data, b->len);
    snprintf(path, sizeof path, "tests/fuzz/corpus_model/%s", name);
    if (ppd_io_write_atomic(path, o.data, o.len, NULL) != PPD_OK) fprintf(stderr, "cannot write %s\n", path);
    ppd_buf_free(&o);
}

int main(void) {
    ppd_rng rng;
    ppd_err e;
    int k;
    ppd_rng_seed(&rng, 1, 0);
    for (k = 0; k < 2; k++) {
        ppd_enc_desc d;
        ppd_enc enc;
        ppd_buf b;
        memset(&d, 0, sizeof d);
        d.n_in = k ? 64 : 40; d.n_latent = k ? 3 : 2;
        d.filters[0] = 4; d.filters[1] = 4; d.filters[2] = 4;
        d.kernels[0] = 3; d.kernels[1] = 3; d.kernels[2] = 3;
        d.pools[0] = 2; d.pools[1] = 2;
        d.n_hidden = 1; d.hidden[0] = 8;
        d.paper_exact = k;
        if (ppd_enc_create(&enc, &d, &rng, &e) != PPD_OK) { fprintf(stderr, "enc: %s\n", e.msg); return 1; }
        memset(&b, 0, sizeof b);
        if (ppd_enc_serialize(&enc, &b) != PPD_OK) { fprintf(stderr, "enc serialize failed\n"); return 1; }
        put(k ? "enc_paper" : "enc_small", 0, &b);
        ppd_buf_free(&b);
        ppd_enc_destroy(&enc);
    }
    for (k = 0; k < 3; k++) {
        ppd_flow_desc d;
        ppd_flow f;
        ppd_buf b;
        memset(&d, 0, sizeof d);
        d.d = 1 + 2 * k; d.c = k; d.n_transforms = 1 + k; d.n_hidden = 6; d.n_layers = k == 2 ? -1 : 1;
        d.paper_exact = k == 1; d.seed = 7;
        if (ppd_flow_create(&f, &d, &e) != PPD_OK) { fprintf(stderr, "flow: %s\n", e.msg); return 1; }
        memset(&b, 0, sizeof b);
        if (ppd_flow_serialize(&f, &b) != PPD_OK) { fprintf(stderr, "flow serialize failed\n"); return 1; }
        put(k == 0 ? "flow_d1" : k == 1 ? "flow_d3_paper" : "flow_d5_nolayers", 1, &b);
        ppd_buf_free(&b);
        ppd_flow_destroy(&f);
    }
    /* whole models (ppd_sbi_serialize): with and without an encoder, with an
       MLP / CNN embedding net (format version 2) */
    for (k = 0; k < 4; k++) {
        enum { N = 48, D = 2, L = 16 };
        static float th[N * D], x[N * L];
        ppd_dataset ds;
        ppd_sbi_desc sd;
        ppd_sbi_model m;
        ppd_buf b;
        int i, j;
        for (i = 0; i < N; i++) {
            th[i * D] = (float)ppd_rng_uniform(&rng); th[i * D + 1] = (float)ppd_rng_uniform(&rng);
            for (j = 0; j < L; j++) x[i * L + j] = 1.0f + th[i * D] * (float)j / L + 0.1f * th[i * D + 1];
        }
        ds.n = N; ds.d = D; ds.l = L; ds.theta = th; ds.x = x;
        memset(&sd, 0, sizeof sd);
        sd.seed = 3; sd.no_encoder = !k;
        sd.enc.filters[0] = 4; sd.enc.filters[1] = 4; sd.enc.filters[2] = 4;
        sd.enc.kernels[0] = 3; sd.enc.kernels[1] = 3; sd.enc.kernels[2] = 3;
        sd.enc.pools[0] = 2; sd.enc.pools[1] = 2; sd.enc.n_hidden = 1; sd.enc.hidden[0] = 8;
        sd.enc_train.epochs = 2; sd.enc_train.batch = 8;
        sd.flow.n_transforms = 1; sd.flow.n_hidden = 6; sd.flow.n_layers = 1;
        sd.flow_train.max_epochs = 2; sd.flow_train.batch = 8;
        if (k >= 2 && ppd_emb_parse(k == 2 ? "mlp:6:3" : "cnn:2,3:3", &sd.embed, &e) != PPD_OK) { fprintf(stderr, "emb: %s\n", e.msg); return 1; }
        if (ppd_sbi_train(&m, &ds, &sd, NULL, &e) != PPD_OK) { fprintf(stderr, "sbi: %s\n", e.msg); return 1; }
        memset(&b, 0, sizeof b);
        if (ppd_sbi_serialize(&m, &b) != PPD_OK) { fprintf(stderr, "sbi serialize failed\n"); return 1; }
        put(k == 0 ? "sbi_no_encoder" : k == 1 ? "sbi_encoder" : k == 2 ? "sbi_embed_mlp" : "sbi_embed_cnn", 2, &b);
        ppd_buf_free(&b);
        ppd_sbi_destroy(&m);
    }
    return 0;
}

/* =========================================================================
   >>sbi (implementation)
   ========================================================================= */
#define PPD__SBI_VERSION 3u        /* 2: an embedding net; 3: an ensemble of flows (K = 1 files stay 1 / 2) */

PPD_API void ppd_sbi_destroy(ppd_sbi_model *m) {
    ppd_allocator a;
    if (!m) return;
    a = m->allocator;
    if (m->has_encoder) ppd_enc_destroy(&m->enc);
    if (m->has_embed) ppd_emb_destroy(&m->emb);
    ppd_flow_destroy(&m->flow);
    if (m->ens) {
        int k;
        for (k = 0; k < m->n_flows - 1; k++) ppd_flow_destroy(&m->ens[k]);
        ppd_free(&a, m->ens);
    }
    ppd_free(&a, m->names); ppd_free(&a, m->units);
    ppd_free(&a, m->lo); ppd_free(&a, m->hi);
    ppd_free(&a, m->vgrid); ppd_free(&a, m->meta); ppd_free(&a, m->test_idx);
    memset(m, 0, sizeof *m);
}

static ppd_status ppd__sbi_alloc_meta(ppd_sbi_model *m, ppd_err *err) {
    m->names = (char (*)[PPD_SBI_NAME])ppd_calloc(&m->allocator, (size_t)m->d, PPD_SBI_NAME);
    m->units = (char (*)[PPD_SBI_NAME])ppd_calloc(&m->allocator, (size_t)m->d, PPD_SBI_NAME);
    m->lo = (double *)ppd_calloc(&m->allocator, (size_t)m->d, sizeof(double));
    m->hi = (double *)ppd_calloc(&m->allocator, (size_t)m->d, sizeof(double));
    if (!m->names || !m->units || !m->lo || !m->hi) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi: model metadata");
    return PPD_OK;
}

static char *ppd__sbi_strdup(const ppd_allocator *a, const char *s) {
    size_t n = strlen(s) + 1;
    char *p = (char *)ppd_malloc(a, n);
    if (p) memcpy(p, s, n);
    return p;
}

static ppd_status ppd__sbi_encoder_pass(const ppd_sbi_model *m, int k, const float *x, float *out, int predict,
                                        int n_threads, ppd_err *err) {
    ppd_enc_ws ws;
    ppd_status s;
    PPD__TRY(ppd_enc_ws_create(&ws, &m->enc, n_threads > 1 ? n_threads : 1, err));
    s = predict ? ppd_enc_predict(&m->enc, &ws, x, k, out, err) : ppd_enc_forward(&m->enc, &ws, x, k, out, err);
    ppd_enc_ws_destroy(&ws);
    return s;
}

PPD_API ppd_status ppd_sbi_context(const ppd_sbi_model *m, int k, const float *x, float *ctx, int n_threads, ppd_err *err) {
    if (!m || !x || !ctx || k < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_context: NULL argument or k = %d < 1", k);
    if (m->has_encoder) return ppd__sbi_encoder_pass(m, k, x, ctx, 0, n_threads, err);
    if (m->has_embed) return ppd_emb_forward(&m->emb, k, x, ctx, n_threads, err);
    memcpy(ctx, x, sizeof(float) * (size_t)k * m->l);
    return PPD_OK;
}

PPD_API ppd_status ppd_sbi_predict(const ppd_sbi_model *m, int k, const float *x, float *theta_hat, int n_threads, ppd_err *err) {
    if (!m || !x || !theta_hat || k < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_predict: NULL argument or k = %d < 1", k);
    if (!m->has_encoder) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_predict: the model has no encoder (trained with no_encoder)");
    return ppd__sbi_encoder_pass(m, k, x, theta_hat, 1, n_threads, err);
}

static int ppd__sbi_row_ok(const float *v, int n) {
    int j;
    for (j = 0; j < n; j++) if (!isfinite(v[j])) return 0;
    return 1;
}

/* The ensemble size a desc asks for (0 -> the default; 1 with an embedding net). */
static int ppd__sbi_n_flows(const ppd_sbi_desc *sd) {
    if (sd->n_flows > 0) return sd->n_flows;
    return sd->embed.kind != PPD_EMB_NONE ? 1 : PPD_SBI_DEFAULT_FLOWS;
}

/* The desc's flow family and ensemble size are valid. */
static ppd_status ppd__sbi_check_flows(const ppd_sbi_desc *sd, ppd_err *err) {
    if (sd->n_flows < 0 || ppd__sbi_n_flows(sd) > PPD_SBI_MAX_FLOWS)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: n_flows = %d, want 0 (the default, %d) .. %d",
                           sd->n_flows, PPD_SBI_DEFAULT_FLOWS, PPD_SBI_MAX_FLOWS);
    if (sd->flow_kind < 0 || sd->flow_kind > PPD_SBI_FLOW_NSF)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: flow_kind = %d, want 0 (default), %d (maf) or %d (nsf)",
                           sd->flow_kind, PPD_SBI_FLOW_MAF, PPD_SBI_FLOW_NSF);
    return PPD_OK;
}

/* One checkpoint: u32 stage (0 encoder training, 1 flow training), u32
   encoder flag, u32 ensemble size K (blob version 2, written for K > 1;
   version 1 has no K field and means K = 1), then the encoder trainer, or
   the trained encoder (if any) and the K flow trainers. */
static ppd_status ppd__sbi_ckpt_write(const char *path, const ppd_sbi_desc *ck_sd, uint32_t stage, const ppd_enc_trainer *etr,
                                      const ppd_sbi_model *m, const ppd_flow_trainer *ftr, int n_ftr, ppd_err *err) {
    ppd_buf b;
    ppd_status s;
    int k, K = ppd__sbi_n_flows(ck_sd);
    memset(&b, 0, sizeof b);
    b.allocator = m->allocator;
    s = ppd_buf_put_u32(&b, stage);
    if (s == PPD_OK) s = ppd_buf_put_u32(&b, (uint32_t)m->has_encoder);
    if (s == PPD_OK && K > 1) s = ppd_buf_put_u32(&b, (uint32_t)K);
    if (s == PPD_OK && stage == 0) s = ppd_enc_trainer_serialize(etr, &b);
    if (s == PPD_OK && stage == 1 && m->has_encoder) s = ppd_enc_serialize(&m->enc, &b);
    for (k = 0; s == PPD_OK && stage == 1 && k < n_ftr; k++) s = ppd_flow_trainer_save(&ftr[k], &b);
    if (s != PPD_OK) { ppd_buf_free(&b); return ppd_err_set(err, s, "sbi_train: building checkpoint %s", path); }
    s = ppd_io_save_blob(path, "CKPT", K > 1 ? 2u : 1u, &b, err);
    ppd_buf_free(&b);
    return s;
}

/* Resume state shared by the training steps: the checkpoint being resumed
   from (read once; stage 1 holds the trained encoder, then the flow
   trainer), the epochs run by this call (for stop_after_epochs) and the
   status a per-epoch hook hit; the flow stage's trainers (one per member). */
typedef struct ppd__sbi_ck {
    const ppd_sbi_desc *sd;
    ppd_sbi_model *m;
    ppd_buf buf;
    ppd_rd rd;
    uint32_t stage;
    int have, epochs_done;
    ppd_status st;
    ppd_err *err;
    int (*enc_user)(void *user, const ppd_enc_trainer *tr);
    int (*flow_user)(void *user, const ppd_flow_trainer *tr);
    void *enc_user_data, *flow_user_data;
    const ppd_flow_trainer *ftr;
    int n_ftr;
} ppd__sbi_ck;

static ppd_status ppd__sbi_ck_open(ppd__sbi_ck *ck, ppd_sbi_model *m, const ppd_sbi_desc *sd, ppd_err *err) {
    FILE *fp;
    uint32_t enc_flag = 0, ver = 0, n_flows = 1;
    ppd_status s;
    memset(ck, 0, sizeof *ck);
    ck->sd = sd; ck->m = m; ck->err = err;
    if (!sd->resume || !sd->checkpoint) return PPD_OK;
    if (!(fp = fopen(sd->checkpoint, "rb"))) return PPD_OK;   /* nothing to resume: start fresh */
    fclose(fp);
    ck->buf.allocator = m->allocator;
    PPD__TRY(ppd_io_load_blob(sd->checkpoint, "CKPT", 2, &ver, &ck->buf, err));
    ck->rd.p = ck->buf.data; ck->rd.len = ck->buf.len; ck->rd.pos = 0; ck->rd.err = err;
    if ((s = ppd_rd_u32(&ck->rd, &ck->stage, "checkpoint stage")) != PPD_OK ||
        (s = ppd_rd_u32(&ck->rd, &enc_flag, "checkpoint encoder flag")) != PPD_OK ||
        (ver >= 2 && (s = ppd_rd_u32(&ck->rd, &n_flows, "checkpoint ensemble size")) != PPD_OK)) return s;
    if (ck->stage > 1 || (int)enc_flag != !sd->no_encoder || (int)n_flows != ppd__sbi_n_flows(sd))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: checkpoint %s (stage %u, encoder %u, %u flows) does not match this run "
                           "(encoder %d, %d flows)", sd->checkpoint, (unsigned)ck->stage, (unsigned)enc_flag, (unsigned)n_flows,
                           !sd->no_encoder, ppd__sbi_n_flows(sd));
    ck->have = 1;
    ppd_log(&sd->logger, "sbi: resuming from %s (stage %s)", sd->checkpoint, ck->stage ? "flow" : "encoder");
    return PPD_OK;
}

static void ppd__sbi_ck_close(ppd__sbi_ck *ck) { ppd_buf_free(&ck->buf); }

/* After one epoch of either stage: count it, write the checkpoint, stop as
   asked. `last` = the trainer just finished its final epoch. Nonzero = stop. */
static int ppd__sbi_ck_epoch(ppd__sbi_ck *ck, uint32_t stage, const ppd_enc_trainer *etr, int last) {
    const ppd_sbi_desc *sd = ck->sd;
    ck->epochs_done++;
    if (sd->checkpoint && (ck->st = ppd__sbi_ckpt_write(sd->checkpoint, sd, stage, etr, ck->m, ck->ftr, ck->n_ftr, ck->err)) != PPD_OK)
        return 1;
    if (sd->stop_after_epochs > 0 && ck->epochs_done >= sd->stop_after_epochs && !last) {
        ck->st = ppd_err_set(ck->err, PPD_ERR_MAX_STEPS, "sbi_train: stopped after %d epochs as asked (stop_after_epochs); "
                             "resume from the checkpoint", ck->epochs_done);
        return 1;
    }
    return 0;
}

static int ppd__sbi_enc_hook(void *user, const ppd_enc_trainer *tr) {
    ppd__sbi_ck *ck = (ppd__sbi_ck *)user;
    if (ck->enc_user && ck->enc_user(ck->enc_user_data, tr)) return 1;
    return ppd__sbi_ck_epoch(ck, 0, tr, 0);
}

PPD_API void ppd_sbi_rows_free(ppd_sbi_rows *rows) {
    ppd_allocator a;
    if (!rows) return;
    a = rows->allocator;
    ppd_free(&a, rows->theta); ppd_free(&a, rows->x);
    memset(rows, 0, sizeof *rows);
}

/* Model metadata from the desc: shapes, names, units, grid, meta text. */
static ppd_status ppd__sbi_model_meta(ppd_sbi_model *m, const ppd_dataset *ds, const ppd_sbi_desc *sd, ppd_err *err) {
    int j, D = ds->d, L = ds->l;
    m->allocator = sd->flow.allocator;
    m->d = D; m->l = L; m->seed = sd->seed;
    m->has_encoder = 0;   /* set once the encoder exists */
    m->truncate = sd->truncate > 0 ? 1 : 0;
    m->c = sd->no_encoder ? L : D;
    if (sd->embed.kind != PPD_EMB_NONE) m->c = sd->embed.n_out > 0 ? sd->embed.n_out : 2 * D;
    PPD__TRY(ppd__sbi_alloc_meta(m, err));
    for (j = 0; j < D; j++) {
        if (sd->names && sd->names[j]) snprintf(m->names[j], PPD_SBI_NAME, "%s", sd->names[j]);
        else snprintf(m->names[j], PPD_SBI_NAME, "theta%d", j);
        if (sd->units && sd->units[j]) snprintf(m->units[j], PPD_SBI_NAME, "%s", sd->units[j]);
    }
    if (sd->vgrid) {
        m->vgrid = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)L);
        if (!m->vgrid) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_split: grid");
        memcpy(m->vgrid, sd->vgrid, sizeof(float) * (size_t)L);
    }
    if (sd->meta && !(m->meta = ppd__sbi_strdup(&m->allocator, sd->meta)))
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_split: meta");
    return PPD_OK;
}

/* Prior: as declared (never the data range), a family per parameter, the
   box containing every row (ppd_prior_resolve); kind_out (D) or NULL. */
static ppd_status ppd__sbi_prior(ppd_sbi_model *m, const ppd_sbi_desc *sd, int n, const float *theta,
                                 int *kind_out, ppd_err *err) {
    int *pk = kind_out;
    ppd_status s;
    if (!pk && !(pk = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)m->d)))
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: prior");
    s = ppd_prior_resolve(m->d, sd->prior_kind, sd->lo, sd->hi, n, theta, pk, m->lo, m->hi, err);
    if (pk != kind_out) ppd_free(&m->allocator, pk);
    if (s == PPD_OK && m->truncate && !sd->lo)
        s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: truncate = 1 needs a prior box (lo/hi)");
    return s;
}

PPD_API ppd_status ppd_sbi_split(ppd_sbi_model *m, const ppd_dataset *ds, const ppd_sbi_desc *desc,
                                 ppd_sbi_rows *train, ppd_sbi_report *rep, ppd_err *err) {
    ppd_sbi_desc sd;
    int D, L, i, n_ok = 0, n_test, n_use, *keep = NULL;
    float tf;
    ppd_status s = PPD_OK;
    ppd_rng r;
    if (!m || !train) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_split: model or rows is NULL");
    memset(m, 0, sizeof *m);
    memset(train, 0, sizeof *train);
    if (!ds || !ds->theta || !ds->x) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: dataset or its arrays are NULL");
    if (ds->d < 1 || ds->l < 1 || ds->n < 1)
        return ppd_err_set(err, PPD_ERR_SHAPE, "sbi_train: dataset n = %d, d = %d, l = %d (all must be >= 1)", ds->n, ds->d, ds->l);
    memset(&sd, 0, sizeof sd);
    if (desc) sd = *desc;
    D = ds->d; L = ds->l;
    if ((s = ppd__sbi_model_meta(m, ds, &sd, err)) != PPD_OK) goto fail;
    train->allocator = m->allocator;
    /* drop non-finite rows */
    keep = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)ds->n);
    if (!keep) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: %d rows", ds->n); goto fail; }
    for (i = 0; i < ds->n; i++)
        if (ppd__sbi_row_ok(ds->theta + (size_t)i * D, D) && ppd__sbi_row_ok(ds->x + (size_t)i * L, L)) keep[n_ok++] = i;
    if (rep) { rep->n_rows = ds->n; rep->n_dropped = ds->n - n_ok; }
    if (ds->n - n_ok) ppd_log(&sd.logger, "sbi: dropped %d of %d rows with NaN/Inf", ds->n - n_ok, ds->n);
    /* test split: a seeded permutation of the finite rows (keep, shuffled
       after the box is taken from it) */
    tf = sd.test_frac == 0.0f ? 0.15f : (sd.test_frac < 0.0f ? 0.0f : sd.test_frac);
    if (tf >= 0.9f) { s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: test_frac = %g, want < 0.9", (double)tf); goto fail; }
    if ((s = ppd__sbi_prior(m, &sd, ds->n, ds->theta, NULL, err)) != PPD_OK) goto fail;
    ppd_rng_seed(&r, sd.seed, 0x53504c54u /* "SPLT" */);
    ppd_rng_shuffle(&r, keep, (size_t)n_ok);
    n_test = (int)((double)tf * n_ok);
    n_use = n_ok - n_test;
    if (rep) { rep->n_test = n_test; rep->n_used = n_use; }
    if (n_use < 10) { s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: %d usable rows after dropping %d and holding out %d, need >= 10", n_use, ds->n - n_ok, n_test); goto fail; }
    m->n_test = n_test;
    m->test_idx = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)(n_test > 0 ? n_test : 1));
    if (!m->test_idx) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: test index"); goto fail; }
    for (i = 0; i < n_test; i++) m->test_idx[i] = keep[i];
    train->n = n_use; train->d = D; train->l = L;
    train->theta = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n_use * D);
    train->x = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n_use * L);
    if (!train->theta || !train->x) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: %d x %d floats", n_use, L); goto fail; }
    for (i = 0; i < n_use; i++) {
        int row = keep[n_test + i];
        memcpy(train->theta + (size_t)i * D, ds->theta + (size_t)row * D, sizeof(float) * (size_t)D);
        memcpy(train->x + (size_t)i * L, ds->x + (size_t)row * L, sizeof(float) * (size_t)L);
    }
    ppd_free(&m->allocator, keep);
    return PPD_OK;
fail:
    ppd_free(&m->allocator, keep);
    ppd_sbi_rows_free(train);
    ppd_sbi_destroy(m);
    return s;
}

static void ppd__sbi_enc_descs(const ppd_sbi_model *m, const ppd_sbi_desc *sd, ppd_enc_desc *ed, ppd_enc_train_desc *et) {
    *ed = sd->enc;
    *et = sd->enc_train;
    ed->n_in = m->l; ed->n_latent = m->d;
    if (!ed->allocator.alloc_fn) ed->allocator = m->allocator;
    if (et->seed == 0) et->seed = sd->seed ^ 0x9e3779b97f4a7c15ull;
    if (et->n_threads == 0) et->n_threads = sd->n_threads > 0 ? sd->n_threads : 1;
    if (!et->logger.fn && !et->logger.progress) et->logger = sd->logger;
}

static ppd_status ppd__sbi_train_encoder(ppd_sbi_model *m, const ppd_sbi_rows *tr, const ppd_sbi_desc *sd,
                                         ppd__sbi_ck *ck, ppd_sbi_report *rep, ppd_err *err) {
    ppd_enc_desc ed;
    ppd_enc_train_desc et;
    ppd_enc_trainer etr;
    ppd_rng er_rng;
    ppd_status s;
    double best_val, final_train;
    ppd__sbi_enc_descs(m, sd, &ed, &et);
    ppd_rng_seed(&er_rng, sd->seed, 0x454e43u /* "ENC" */);
    if ((s = ppd_enc_create(&m->enc, &ed, &er_rng, err)) != PPD_OK) {
        if (err) { char tmp[256]; snprintf(tmp, sizeof tmp, "%s", err->msg);
            ppd_err_set(err, s, "sbi_train: encoder for L = %d: %s (for short x use no_encoder / --no-encoder)", m->l, tmp); }
        return s;
    }
    m->has_encoder = 1;
    ppd_log(&sd->logger, "sbi: training the encoder on %d spectra (L = %d, %lu parameters)", tr->n, m->l, (unsigned long)m->enc.n_params);
    if (ck->have && ck->stage == 1) {
        /* encoder finished before the interruption: take it as trained */
        ppd_enc_destroy(&m->enc);
        m->has_encoder = 0;
        PPD__TRY(ppd_enc_deserialize(&m->enc, &ck->rd, &m->allocator, err));
        m->has_encoder = 1;
        if (rep) { rep->enc_epochs = -1; rep->enc_best_epoch = -1; rep->enc_train_loss = NAN; rep->enc_val_loss = NAN; }
        return PPD_OK;
    }
    ck->enc_user = et.on_epoch; ck->enc_user_data = et.user;
    et.on_epoch = ppd__sbi_enc_hook; et.user = ck;
    PPD__TRY(ppd_enc_trainer_create(&etr, &m->enc, &et, tr->x, tr->theta, tr->n, err));
    s = PPD_OK;
    if (ck->have && (s = ppd_enc_trainer_deserialize(&etr, &ck->rd)) != PPD_OK && err) *err = etr.err;
    if (s == PPD_OK) s = ppd_enc_trainer_run(&etr, err);
    if (s == PPD_OK) s = ck->st;
    if (s == PPD_OK) s = ppd_enc_trainer_finish(&etr, err);
    best_val = etr.best_val;
    final_train = etr.epoch > 0 ? etr.train_loss[etr.epoch - 1] : (double)NAN;
    if (rep) { rep->enc_epochs = etr.epoch; rep->enc_best_epoch = etr.best_epoch; rep->enc_train_loss = final_train; rep->enc_val_loss = best_val; }
    ppd_enc_trainer_destroy(&etr);
    if (s == PPD_OK && best_val > 1.25 * final_train)
        ppd_log(&sd->logger, "sbi: warning: encoder validation loss %.4g > 1.25 x training loss %.4g: the encoder overfits, "
                "so the flow's context is sharper on training spectra than on new ones (consider flow_rows = 1 or more data)",
                best_val, final_train);
    return s;
}

/* The flow's training rows: all of `tr`, or (flow_rows = 1) only the
   encoder's validation rows; contexts jittered when ctx_noise > 0. *fth /
   *fcx are tr->theta / ctx or fresh copies the caller frees. */
static ppd_status ppd__sbi_flow_rows(const ppd_sbi_model *m, const ppd_sbi_rows *tr, const float *ctx, const ppd_sbi_desc *sd,
                                     int *nf, const float **fth, const float **fcx, float **own_th, float **own_cx, ppd_err *err) {
    int D = m->d, C = m->c, k;
    *nf = tr->n; *fth = tr->theta; *fcx = ctx; *own_th = NULL; *own_cx = NULL;
    if (m->has_encoder && sd->flow_rows == 1) {
        /* only the rows the encoder did not fit */
        ppd_enc_desc ed;
        ppd_enc_train_desc et;
        int *eidx = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)tr->n), ntr = 0;
        ppd_status s;
        ppd__sbi_enc_descs(m, sd, &ed, &et);
        if (!eidx) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: encoder split");
        s = ppd_enc_split(tr->n, et.val_frac == 0.0f ? 0.2f : et.val_frac, et.seed, eidx, &ntr, err);
        if (s == PPD_OK) {
            *nf = tr->n - ntr;
            *own_th = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)*nf * D);
            *own_cx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)*nf * C);
            if (!*own_th || !*own_cx) s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: flow rows");
            for (k = 0; s == PPD_OK && k < *nf; k++) {
                memcpy(*own_th + (size_t)k * D, tr->theta + (size_t)eidx[ntr + k] * D, sizeof(float) * (size_t)D);
                memcpy(*own_cx + (size_t)k * C, ctx + (size_t)eidx[ntr + k] * C, sizeof(float) * (size_t)C);
            }
            *fth = *own_th; *fcx = *own_cx;
        }
        ppd_free(&m->allocator, eidx);
        if (s != PPD_OK) return s;
    }
    if (sd->ctx_noise > 0.0f && *nf > 1) {
        /* jitter a private copy of the contexts: sharper-than-real contexts
           (or a memorising flow) give over-confident posteriors */
        ppd_rng nr;
        int q, n = *nf;
        float *nc = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n * C);
        if (!nc) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: noisy contexts");
        memcpy(nc, *fcx, sizeof(float) * (size_t)n * C);
        ppd_rng_seed(&nr, sd->seed, 0x4e4f4953u /* "NOIS" */);
        for (q = 0; q < C; q++) {
            double mu = 0.0, var = 0.0, sdq;
            for (k = 0; k < n; k++) mu += (double)nc[(size_t)k * C + q];
            mu /= n;
            for (k = 0; k < n; k++) { double e = (double)nc[(size_t)k * C + q] - mu; var += e * e; }
            sdq = sqrt(var / (n - 1));
            for (k = 0; k < n; k++) nc[(size_t)k * C + q] += (float)((double)sd->ctx_noise * sdq * ppd_rng_normal(&nr));
        }
        ppd_free(&m->allocator, *own_cx);
        *own_cx = nc; *fcx = nc;
    }
    return PPD_OK;
}

/* The flow of step 4 (with or without an embedding net): sd->flow with the
   model's sizes, seeds and allocator, in the prior's unconstrained space
   unless sd asks for raw theta (>>flow prior transform). Member k of an
   ensemble into *dst, its seed derived from the base one (k = 0: the base). */
static uint64_t ppd__sbi_member_seed(uint64_t base, int k) {
    uint64_t z = base + 0x9e3779b97f4a7c15ull * (uint64_t)k;   /* splitmix64 step */
    if (k == 0) return base;
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}
static ppd_status ppd__sbi_flow_create(ppd_sbi_model *m, const ppd_sbi_rows *tr, const ppd_sbi_desc *sd, int k,
                                       ppd_flow *dst, ppd_err *err) {
    ppd_flow_desc fd = sd->flow;
    int *pk;
    ppd_status s;
    fd.d = m->d; fd.c = m->c;
    if (fd.n_transforms == 0) fd.n_transforms = PPD_SBI_DEFAULT_TRANSFORMS;
    PPD__TRY(ppd__sbi_check_flows(sd, err));
    if (fd.kind == PPD_FLOW_MAF)
        fd.kind = sd->flow_kind == PPD_SBI_FLOW_MAF ? PPD_FLOW_MAF : sd->flow_kind == PPD_SBI_FLOW_NSF ? PPD_FLOW_NSF : PPD_SBI_DEFAULT_FLOW_KIND;
    if (fd.seed == 0) fd.seed = sd->seed ^ 0x464c4f57ull;
    fd.seed = ppd__sbi_member_seed(fd.seed, k);
    if (!fd.allocator.alloc_fn) fd.allocator = m->allocator;
    if (fd.prior_kind || sd->prior_transform < 0) return ppd_flow_create(dst, &fd, err);
    if (!(pk = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)m->d)))
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: prior");
    s = ppd__sbi_prior(m, sd, tr->n, tr->theta, pk, err);
    fd.prior_kind = pk; fd.prior_lo = m->lo; fd.prior_hi = m->hi;
    if (s == PPD_OK) s = ppd_flow_create(dst, &fd, err);
    ppd_free(&m->allocator, pk);
    return s;
}
static void ppd__sbi_flow_train_defaults(ppd_flow_train_desc *ft, const ppd_sbi_desc *sd) {
    if (ft->seed == 0) ft->seed = sd->seed ^ 0x5452ull;
    if (ft->n_threads == 0) ft->n_threads = sd->n_threads > 0 ? sd->n_threads : 1;
    if (!ft->logger.fn && !ft->logger.progress) ft->logger = sd->logger;
}

/* One lockstep epoch of the unfinished members: one member per thread, each
   single-threaded (K = 1: the one trainer with all threads). */
static ppd_status ppd__sbi_ens_epoch(ppd_flow_trainer *ftr, int K, int T, ppd_status *st, ppd_err *ek, ppd_err *err) {
    int k;
    (void)T;   /* read only by the pragma */
    if (K == 1) return ppd_flow_trainer_epoch(&ftr[0], err);
    PPD__OMP(omp parallel for schedule(dynamic, 1) num_threads(T))
    for (k = 0; k < K; k++) {
        ppd_err_clear(&ek[k]);
        st[k] = ftr[k].done ? PPD_OK : ppd_flow_trainer_epoch(&ftr[k], &ek[k]);
    }
    for (k = 0; k < K; k++)
        if (st[k] != PPD_OK) return ppd_err_set(err, st[k], "sbi_train: ensemble member %d: %s", k, ek[k].msg);
    return PPD_OK;
}

static ppd_status ppd__sbi_train_flow(ppd_sbi_model *m, const ppd_sbi_rows *tr, const float *ctx, const ppd_sbi_desc *sd,
                                      ppd__sbi_ck *ck, ppd_sbi_report *rep, ppd_err *err) {
    ppd_flow_train_desc ft = sd->flow_train;
    ppd_flow_trainer *ftr = NULL;
    const float *fth, *fcx;
    float *own_th = NULL, *own_cx = NULL;
    ppd_status *st = NULL, s;
    ppd_err *ek = NULL;
    int nf, k, K = ppd__sbi_n_flows(sd), T = sd->n_threads > 0 ? sd->n_threads : 1, made = 0, all_done, stop = 0;
    PPD__TRY(ppd__sbi_check_flows(sd, err));
    PPD__TRY(ppd__sbi_flow_create(m, tr, sd, 0, &m->flow, err));
    if (K > 1 && !(m->ens = (ppd_flow *)ppd_calloc(&m->allocator, (size_t)K - 1, sizeof(ppd_flow))))
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: %d flows", K);
    m->n_flows = K;
    for (k = 1; k < K; k++) PPD__TRY(ppd__sbi_flow_create(m, tr, sd, k, &m->ens[k - 1], err));
    ppd__sbi_flow_train_defaults(&ft, sd);
    ck->flow_user = ft.on_epoch; ck->flow_user_data = ft.user;
    ft.on_epoch = NULL; ft.user = NULL;
    s = ppd__sbi_flow_rows(m, tr, ctx, sd, &nf, &fth, &fcx, &own_th, &own_cx, err);
    ftr = (ppd_flow_trainer *)ppd_calloc(&m->allocator, (size_t)K, sizeof *ftr);
    st = (ppd_status *)ppd_calloc(&m->allocator, (size_t)K, sizeof *st);
    ek = (ppd_err *)ppd_calloc(&m->allocator, (size_t)K, sizeof *ek);
    if (s == PPD_OK && (!ftr || !st || !ek)) s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: %d flow trainers", K);
    if (s == PPD_OK) {
        if (K == 1) ppd_log(&sd->logger, "sbi: training the flow on %d rows (D = %d, context %d, %lu parameters)", nf, m->d, m->c, (unsigned long)m->flow.n_params);
        else ppd_log(&sd->logger, "sbi: training an ensemble of %d flows on %d rows (D = %d, context %d, %lu parameters each; "
                     "progress of member 0)", K, nf, m->d, m->c, (unsigned long)m->flow.n_params);
    }
    for (k = 0; s == PPD_OK && k < K; k++, made++) {
        ppd_flow_train_desc fk = ft;
        if (K > 1) {
            fk.seed = ppd__sbi_member_seed(ft.seed, k);
            fk.n_threads = 1;
            if (k > 0) memset(&fk.logger, 0, sizeof fk.logger);
        }
        s = ppd_flow_trainer_create(&ftr[k], k == 0 ? &m->flow : &m->ens[k - 1], &fk, nf, fth, fcx, err);
    }
    ck->ftr = ftr; ck->n_ftr = K;
    for (k = 0; s == PPD_OK && ck->have && ck->stage == 1 && k < K; k++) s = ppd_flow_trainer_load(&ftr[k], &ck->rd, err);
    while (s == PPD_OK && !stop) {
        for (all_done = 1, k = 0; k < K; k++) all_done &= ftr[k].done;
        if (all_done) break;
        if ((s = ppd__sbi_ens_epoch(ftr, K, T, st, ek, err)) != PPD_OK) break;
        for (all_done = 1, k = 0; k < K; k++) all_done &= ftr[k].done;
        for (k = 0; k < K && !stop; k++)
            if (ck->flow_user && ck->flow_user(ck->flow_user_data, &ftr[k])) stop = 1;
        if (!stop && ppd__sbi_ck_epoch(ck, 1, NULL, all_done)) stop = 1;
        s = ck->st;
    }
    if (s == PPD_OK && rep) {
        double bv = 0.0;
        for (k = 0; k < K; k++) bv += ftr[k].best_val;
        rep->flow_epochs = ftr[0].epoch; rep->flow_best_epoch = ftr[0].best_epoch; rep->flow_best_val = bv / K;
    }
    for (k = 0; k < made; k++) { ppd_flow_trainer_restore_best(&ftr[k]); ppd_flow_trainer_destroy(&ftr[k]); }
    ck->ftr = NULL; ck->n_ftr = 0;
    ppd_free(&m->allocator, ftr); ppd_free(&m->allocator, st); ppd_free(&m->allocator, ek);
    ppd_free(&m->allocator, own_th); ppd_free(&m->allocator, own_cx);
    return s;
}

/* Step 4 with an embedding net: e and the flow created here (the flow as
   in ppd__sbi_train_flow: prior transform, seeds, threads, logger) and
   trained jointly on the rows' x (>>emb). */
static ppd_status ppd__sbi_train_embed(ppd_sbi_model *m, const ppd_sbi_rows *tr, const ppd_sbi_desc *sd,
                                       ppd_sbi_report *rep, ppd_err *err) {
    ppd_emb_desc ed;
    ppd_flow_train_desc ft;
    ppd_emb_fit_report fr;
    ppd_rng er;
    ppd_status s;
    if (!m || !m->names || !tr || !tr->theta || !tr->x)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train_flow: model (from ppd_sbi_split) or rows missing");
    if (m->flow.params || m->has_encoder || m->has_embed || tr->d != m->d || tr->l != m->l)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train_flow: the model already has a flow, an encoder or an embedding net, or the rows do not match it");
    if (sd->ctx_noise > 0.0f || sd->flow_rows)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: an embedding net trains without ctx_noise or flow_rows (they act on fixed contexts)");
    if (sd->n_flows > 1 || sd->n_flows < 0)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: n_flows = %d: an ensemble is not supported with an embedding net "
                           "(want 0 or 1)", sd->n_flows);
    ed = sd->embed;
    ed.n_in = m->l; ed.n_out = m->c;
    if (!ed.allocator.alloc_fn) ed.allocator = m->allocator;
    ppd_rng_seed(&er, sd->seed, 0x454d42u /* "EMB" */);
    PPD__TRY(ppd_emb_create(&m->emb, &ed, &er, err));
    m->has_embed = 1;
    PPD__TRY(ppd__sbi_flow_create(m, tr, sd, 0, &m->flow, err));
    ft = sd->flow_train;
    ppd__sbi_flow_train_defaults(&ft, sd);
    ppd_log(&sd->logger, "sbi: training the flow (%lu parameters) and the embedding net (%s, %lu parameters, x of %d -> context %d) on %d rows",
            (unsigned long)m->flow.n_params, ed.kind == PPD_EMB_MLP ? "MLP" : "CNN", (unsigned long)m->emb.n_params, m->l, m->c, tr->n);
    s = ppd__emb_flow_fit_ck(&m->emb, &m->flow, &ft, tr->n, tr->theta, tr->x, &fr, sd->checkpoint, sd->resume,
                             sd->stop_after_epochs, err);
    if (s == PPD_OK && rep) { rep->flow_epochs = fr.epochs; rep->flow_best_epoch = fr.best_epoch; rep->flow_best_val = fr.best_val; }
    return s;
}

PPD_API ppd_status ppd_sbi_train_encoder(ppd_sbi_model *m, const ppd_sbi_rows *train, const ppd_sbi_desc *desc,
                                         ppd_sbi_report *rep, ppd_err *err) {
    ppd_sbi_desc sd;
    ppd__sbi_ck ck;
    ppd_status s;
    if (!m || !m->names || !train || !train->theta || !train->x)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train_encoder: model (from ppd_sbi_split) or rows missing");
    if (m->has_encoder || m->c != m->d || train->d != m->d || train->l != m->l)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train_encoder: the model already has an encoder, has no_encoder set, or the rows do not match it");
    memset(&sd, 0, sizeof sd);
    if (desc) sd = *desc;
    PPD__TRY(ppd__sbi_ck_open(&ck, m, &sd, err));
    s = ppd__sbi_train_encoder(m, train, &sd, &ck, rep, err);
    ppd__sbi_ck_close(&ck);
    return s;
}

PPD_API ppd_status ppd_sbi_train_flow(ppd_sbi_model *m, const ppd_sbi_rows *train, const float *ctx,
                                      const ppd_sbi_desc *desc, ppd_sbi_report *rep, ppd_err *err) {
    ppd_sbi_desc sd;
    ppd__sbi_ck ck;
    ppd_status s = PPD_OK;
    if (desc && desc->embed.kind != PPD_EMB_NONE) return ppd__sbi_train_embed(m, train, desc, rep, err);
    if (!m || !m->names || !train || !train->theta || !ctx)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train_flow: model (from ppd_sbi_split), rows or contexts missing");
    if (m->flow.params || train->d != m->d || (m->c != m->l && !m->has_encoder))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train_flow: the model already has a flow, or its encoder is not trained, or the rows do not match it");
    memset(&sd, 0, sizeof sd);
    if (desc) sd = *desc;
    PPD__TRY(ppd__sbi_ck_open(&ck, m, &sd, err));
    if (ck.have && ck.stage == 1 && m->has_encoder) {
        /* skip the checkpoint's copy of the encoder: this model has its own */
        ppd_enc tmp;
        s = ppd_enc_deserialize(&tmp, &ck.rd, &m->allocator, err);
        if (s == PPD_OK) ppd_enc_destroy(&tmp);
    }
    if (s == PPD_OK) s = ppd__sbi_train_flow(m, train, ctx, &sd, &ck, rep, err);
    ppd__sbi_ck_close(&ck);
    return s;
}

/* split -> train_encoder -> context (encode) -> train_flow, sharing one
   checkpoint: the steps above, in order, with the epochs of this call
   counted across both trainers. */
PPD_API ppd_status ppd_sbi_train(ppd_sbi_model *m, const ppd_dataset *ds, const ppd_sbi_desc *desc,
                                 ppd_sbi_report *rep, ppd_err *err) {
    ppd_sbi_desc sd;
    ppd_sbi_report rp;
    ppd_sbi_rows tr;
    ppd__sbi_ck ck;
    float *ctx = NULL;
    ppd_status s;
    memset(&sd, 0, sizeof sd);
    if (desc) sd = *desc;
    memset(&rp, 0, sizeof rp);
    memset(&ck, 0, sizeof ck);
    if (!m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: model is NULL");
    /* the flow options are checked before the encoder's minutes are spent */
    PPD__TRY(ppd__sbi_check_flows(&sd, err));
    s = ppd_sbi_split(m, ds, &sd, &tr, &rp, err);
    if (s != PPD_OK) { if (rep) *rep = rp; return s; }
    if (sd.embed.kind != PPD_EMB_NONE) s = ppd__sbi_train_embed(m, &tr, &sd, &rp, err);
    else {
        s = ppd__sbi_ck_open(&ck, m, &sd, err);
        if (s == PPD_OK) {
            ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)tr.n * m->c);
            if (!ctx) s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: context");
        }
        if (s == PPD_OK && !sd.no_encoder) {
            s = ppd__sbi_train_encoder(m, &tr, &sd, &ck, &rp, err);
            if (s == PPD_OK) s = ppd_sbi_context(m, tr.n, tr.x, ctx, sd.n_threads, err);
        } else if (s == PPD_OK) memcpy(ctx, tr.x, sizeof(float) * (size_t)tr.n * m->l);
        if (s == PPD_OK) s = ppd__sbi_train_flow(m, &tr, ctx, &sd, &ck, &rp, err);
        ppd_free(&m->allocator, ctx);
        ppd__sbi_ck_close(&ck);
    }
    ppd_sbi_rows_free(&tr);
    if (s != PPD_OK) {
        if (m->flow.params == NULL) memset(&m->flow, 0, sizeof m->flow);
        ppd_sbi_destroy(m);
    }
    if (rep) *rep = rp;
    return s;
}

/* ---- file ---- */

/* The oldest version that holds m: 3 for an ensemble, 2 for an embedding
   net, else 1 (older readers keep reading what they can). */
static uint32_t ppd__sbi_file_version(const ppd_sbi_model *m) { return m->n_flows > 1 ? 3u : (m->has_embed ? 2u : 1u); }

PPD_API ppd_status ppd_sbi_serialize(const ppd_sbi_model *m, ppd_buf *b) {
    int j;
    uint32_t ver;
    if (!m || !b) return PPD_ERR_INVALID_ARG;
    ver = ppd__sbi_file_version(m);
    ppd_buf_put(b, "SBIM", 4);
    ppd_buf_put_u32(b, ver);
    ppd_buf_put_i32(b, m->d); ppd_buf_put_i32(b, m->l); ppd_buf_put_i32(b, m->c);
    ppd_buf_put_i32(b, m->has_encoder); ppd_buf_put_i32(b, m->truncate);
    ppd_buf_put_u64(b, m->seed);
    for (j = 0; j < m->d; j++) { ppd_buf_put_str(b, m->names[j]); ppd_buf_put_str(b, m->units[j]); }
    for (j = 0; j < m->d; j++) { ppd_buf_put_f64(b, m->lo[j]); ppd_buf_put_f64(b, m->hi[j]); }
    ppd_buf_put_i32(b, m->vgrid ? 1 : 0);
    if (m->vgrid) ppd_buf_put_f32s(b, m->vgrid, (size_t)m->l);
    ppd_buf_put_i32(b, m->meta ? 1 : 0);
    if (m->meta) { ppd_buf_put_u64(b, (uint64_t)strlen(m->meta)); ppd_buf_put(b, m->meta, strlen(m->meta)); }
    ppd_buf_put_i32(b, m->n_test);
    for (j = 0; j < m->n_test; j++) ppd_buf_put_i32(b, m->test_idx[j]);
    if (m->has_encoder) ppd_enc_serialize(&m->enc, b);
    if (ver >= 3) ppd_buf_put_i32(b, m->has_embed);
    else if (m->has_embed) ppd_buf_put_i32(b, 1);
    if (m->has_embed) ppd_emb_serialize(&m->emb, b);
    ppd_flow_serialize(&m->flow, b);
    if (ver >= 3) {   /* the further members of the ensemble */
        ppd_buf_put_i32(b, m->n_flows);
        for (j = 0; j < m->n_flows - 1; j++) ppd_flow_serialize(&m->ens[j], b);
    }
    return ppd_buf_put_u32(b, 0x53424945u);
}

PPD_API ppd_status ppd_sbi_deserialize(ppd_sbi_model *m, ppd_rd *r, const ppd_allocator *a, ppd_err *err) {
    char tag[4];
    uint32_t ver, endm;
    int32_t v[5], has, nt;
    int j;
    ppd_status s;
    if (!m || !r) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_deserialize: NULL argument");
    memset(m, 0, sizeof *m);
    if (a) m->allocator = *a;
    if (!r->err) r->err = err;
#define PPD__SBI_RD(x) do { if ((s = (x)) != PPD_OK) goto fail; } while (0)
    PPD__SBI_RD(ppd_rd_get(r, tag, 4, "model tag"));
    if (memcmp(tag, "SBIM", 4)) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: payload is not an SBI model"); goto fail; }
    PPD__SBI_RD(ppd_rd_u32(r, &ver, "model version"));
    if (ver > PPD__SBI_VERSION) { s = ppd_err_set(err, PPD_ERR_VERSION, "sbi model: version %u, this build reads <= %u", ver, PPD__SBI_VERSION); goto fail; }
    for (j = 0; j < 5; j++) PPD__SBI_RD(ppd_rd_i32(r, &v[j], "model header"));
    m->d = v[0]; m->l = v[1]; m->c = v[2]; m->has_encoder = 0; m->truncate = v[4];
    if (m->d < 1 || m->d > 4096 || m->l < 1 || m->c < 1 || (v[3] != 0 && v[3] != 1)) {
        s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: bad header d = %d, l = %d, c = %d", m->d, m->l, m->c); goto fail;
    }
    PPD__SBI_RD(ppd_rd_u64(r, &m->seed, "seed"));
    PPD__SBI_RD(ppd__sbi_alloc_meta(m, err));
    for (j = 0; j < m->d; j++) {
        PPD__SBI_RD(ppd_rd_str(r, m->names[j], PPD_SBI_NAME, "parameter name"));
        PPD__SBI_RD(ppd_rd_str(r, m->units[j], PPD_SBI_NAME, "parameter unit"));
    }
    for (j = 0; j < m->d; j++) { PPD__SBI_RD(ppd_rd_f64(r, &m->lo[j], "prior lo")); PPD__SBI_RD(ppd_rd_f64(r, &m->hi[j], "prior hi")); }
    PPD__SBI_RD(ppd_rd_i32(r, &has, "grid flag"));
    if (has) {
        if ((size_t)m->l * 4 > r->len - r->pos) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: truncated grid"); goto fail; }
        m->vgrid = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)m->l);
        if (!m->vgrid) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi model: grid"); goto fail; }
        PPD__SBI_RD(ppd_rd_f32s(r, m->vgrid, (size_t)m->l, "velocity grid"));
    }
    PPD__SBI_RD(ppd_rd_i32(r, &has, "meta flag"));
    if (has) {
        uint64_t len;
        PPD__SBI_RD(ppd_rd_u64(r, &len, "meta length"));
        if (len > r->len - r->pos) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: truncated meta text"); goto fail; }
        m->meta = (char *)ppd_malloc(&m->allocator, (size_t)len + 1);
        if (!m->meta) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi model: meta"); goto fail; }
        PPD__SBI_RD(ppd_rd_get(r, m->meta, (size_t)len, "meta text"));
        m->meta[len] = '\0';
    }
    PPD__SBI_RD(ppd_rd_i32(r, &nt, "test count"));
    if (nt < 0 || (size_t)nt * 4 > r->len - r->pos) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: bad test count %d", (int)nt); goto fail; }
    m->n_test = nt;
    m->test_idx = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)(nt > 0 ? nt : 1));
    if (!m->test_idx) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi model: test index"); goto fail; }
    for (j = 0; j < nt; j++) { int32_t t; PPD__SBI_RD(ppd_rd_i32(r, &t, "test index")); m->test_idx[j] = t; }
    if (v[3]) {
        PPD__SBI_RD(ppd_enc_deserialize(&m->enc, r, &m->allocator, err));
        m->has_encoder = 1;
        if (m->enc.d.n_in != m->l || m->enc.d.n_latent != m->c) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: encoder shape does not match"); goto fail; }
    }
    has = 0;
    if (ver >= 2) PPD__SBI_RD(ppd_rd_i32(r, &has, "embedding flag"));
    if (ver >= 2 && (has < (ver == 2u ? 1 : 0) || has > 1 || (has && v[3]))) {
        s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: bad embedding flag %d", (int)has); goto fail;
    }
    if (has) {   /* an embedding net */
        PPD__SBI_RD(ppd_emb_deserialize(&m->emb, r, &m->allocator, err));
        m->has_embed = 1;
        if (m->emb.d.n_in != m->l || m->emb.d.n_out != m->c) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: embedding shape does not match"); goto fail; }
    } else if (!v[3] && m->c != m->l) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: context %d != l %d without an encoder", m->c, m->l); goto fail; }
    PPD__SBI_RD(ppd_flow_deserialize(&m->flow, r, &m->allocator, err));
    if (m->flow.d != m->d || m->flow.c != m->c) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: flow shape (%d, %d) does not match (%d, %d)", m->flow.d, m->flow.c, m->d, m->c); goto fail; }
    m->n_flows = 1;   /* version 1 / 2 files: one flow */
    if (ver >= 3) {
        int32_t K;
        PPD__SBI_RD(ppd_rd_i32(r, &K, "ensemble size"));
        if (K < 1 || K > PPD_SBI_MAX_FLOWS) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: ensemble of %d flows, want 1 .. %d", (int)K, PPD_SBI_MAX_FLOWS); goto fail; }
        if (K > 1 && !(m->ens = (ppd_flow *)ppd_calloc(&m->allocator, (size_t)K - 1, sizeof(ppd_flow)))) {
            s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi model: %d flows", (int)K); goto fail;
        }
        m->n_flows = K;
        for (j = 0; j < K - 1; j++) {
            PPD__SBI_RD(ppd_flow_deserialize(&m->ens[j], r, &m->allocator, err));
            if (m->ens[j].d != m->d || m->ens[j].c != m->c) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: flow %d has shape (%d, %d), want (%d, %d)", j + 1, m->ens[j].d, m->ens[j].c, m->d, m->c); goto fail; }
        }
    }
    PPD__SBI_RD(ppd_rd_u32(r, &endm, "end marker"));
    if (endm != 0x53424945u) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: bad end marker"); goto fail; }
#undef PPD__SBI_RD
    return PPD_OK;
fail:
    if (err && err->status == PPD_OK) ppd_err_set(err, s, "sbi model: %s", ppd_status_str(s));
    ppd_sbi_destroy(m);
    return s;
}

static ppd_status ppd__sbi_put(const void *o, ppd_buf *b) { return ppd_sbi_serialize((const ppd_sbi_model *)o, b); }
static ppd_status ppd__sbi_get(void *o, ppd_rd *r, const ppd_allocator *a, ppd_err *err) {
    return ppd_sbi_deserialize((ppd_sbi_model *)o, r, a, err);
}

PPD_API ppd_status ppd_sbi_save(const ppd_sbi_model *m, const char *path, ppd_err *err) {
    if (!m || !path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_save: NULL argument");
    return ppd_io_save_object(path, "MODL", ppd__sbi_file_version(m), ppd__sbi_put, m, &m->allocator, err);
}

PPD_API ppd_status ppd_sbi_load(ppd_sbi_model *m, const char *path, const ppd_allocator *a, ppd_err *err) {
    if (!m || !path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_load: NULL argument");
    memset(m, 0, sizeof *m);
    return ppd_io_load_object(path, "MODL", PPD__SBI_VERSION, ppd__sbi_get, m, a, err);
}

/* ---- inference ---- */

static ppd_status ppd__sbi_check_x(const ppd_sbi_model *m, const float *x, ppd_err *err, const char *fn) {
    int j;
    if (!m || !m->flow.params) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: model not trained or loaded", fn);
    if (!x) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: x is NULL", fn);
    for (j = 0; j < m->l; j++)
        if (!isfinite(x[j])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "%s: x[%d] = %g is not finite", fn, j, (double)x[j]);
    return PPD_OK;
}

static int ppd__sbi_in_box(const ppd_sbi_model *m, const float *th) {
    int j;
    for (j = 0; j < m->d; j++) if (!((double)th[j] >= m->lo[j] && (double)th[j] <= m->hi[j])) return 0;
    return 1;
}

static int ppd__sbi_K(const ppd_sbi_model *m) { return m->n_flows > 1 ? m->n_flows : 1; }
static const ppd_flow *ppd__sbi_member(const ppd_sbi_model *m, int k) { return k == 0 ? &m->flow : &m->ens[k - 1]; }

/* log q of the equal-weight mixture for n rows with one context:
   logsumexp_k log q_k - log K (K = 1: the flow's own value). */
static ppd_status ppd__sbi_mix_lp(const ppd_sbi_model *m, int n, const float *theta, const float *ctx, float *lp,
                                  int n_threads, ppd_err *err) {
    int K = ppd__sbi_K(m), k, i;
    float *all;
    ppd_status s = PPD_OK;
    if (K == 1 || n < 1) return ppd_flow_log_prob1(&m->flow, n, theta, ctx, lp, n_threads, err);
    if (!(all = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n * K)))
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi: mixture log q of %d rows", n);
    for (k = 0; s == PPD_OK && k < K; k++)
        s = ppd_flow_log_prob1(ppd__sbi_member(m, k), n, theta, ctx, all + (size_t)k * n, n_threads, err);
    for (i = 0; s == PPD_OK && i < n; i++) {
        double mx = -INFINITY, sum = 0.0;
        for (k = 0; k < K; k++) if ((double)all[(size_t)k * n + i] > mx) mx = (double)all[(size_t)k * n + i];
        if (!isfinite(mx)) { lp[i] = (float)mx; continue; }
        for (k = 0; k < K; k++) sum += exp((double)all[(size_t)k * n + i] - mx);
        lp[i] = (float)(mx + log(sum / K));
    }
    ppd_free(&m->allocator, all);
    return s;
}

/* n samples of the mixture: each sample's member drawn from rng (uniform),
   then the members' samples drawn in member order and scattered back, so
   the samples stay in random member order. */
static ppd_status ppd__sbi_mix_sample(const ppd_sbi_model *m, const float *ctx, int n, ppd_rng *rng,
                                      const ppd_flow_support *sup, float *out, ppd_flow_sample_info *info,
                                      int n_threads, ppd_err *err) {
    int K = ppd__sbi_K(m), D = m->d, k, i, *comp, cnt;
    float *buf;
    ppd_status s = PPD_OK;
    ppd_flow_sample_info ik, tot;
    if (K == 1 || n < 1) return ppd_flow_sample(&m->flow, ctx, n, rng, sup, out, NULL, info, n_threads, err);
    comp = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)n);
    buf = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n * D);
    if (!comp || !buf) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi: mixture of %d samples", n); goto done; }
    for (i = 0; i < n; i++) comp[i] = (int)ppd_rng_below(rng, (uint64_t)K);
    memset(&tot, 0, sizeof tot);
    for (k = 0; k < K; k++) {
        int j = 0;
        for (cnt = 0, i = 0; i < n; i++) cnt += comp[i] == k;
        if (cnt == 0) continue;
        memset(&ik, 0, sizeof ik);
        if ((s = ppd_flow_sample(ppd__sbi_member(m, k), ctx, cnt, rng, sup, buf, NULL, &ik, n_threads, err)) != PPD_OK) goto done;
        tot.drawn += ik.drawn; tot.accepted += ik.accepted;
        for (i = 0; i < n; i++)
            if (comp[i] == k) memcpy(out + (size_t)i * D, buf + (size_t)(j++) * D, sizeof(float) * (size_t)D);
    }
    tot.acceptance = tot.drawn > 0 ? (double)tot.accepted / (double)tot.drawn : 1.0;
    if (info) *info = tot;
done:
    ppd_free(&m->allocator, comp); ppd_free(&m->allocator, buf);
    return s;
}

/* d log q / d theta of the mixture at one point: the members' gradients
   weighted by their posterior responsibilities. */
static ppd_status ppd__sbi_mix_grad(const ppd_sbi_model *m, const float *theta, const float *ctx, float *lp, float *g,
                                    float *gk, ppd_err *err) {
    int K = ppd__sbi_K(m), D = m->d, k, j;
    float lk[PPD_SBI_MAX_FLOWS];
    double mx = -INFINITY, sum = 0.0;
    if (K == 1) return ppd_flow_grad_theta(&m->flow, 1, theta, ctx, lp, g, err);
    for (k = 0; k < K; k++) {
        PPD__TRY(ppd_flow_grad_theta(ppd__sbi_member(m, k), 1, theta, ctx, &lk[k], gk + (size_t)k * D, err));
        if ((double)lk[k] > mx) mx = (double)lk[k];
    }
    if (!isfinite(mx)) { *lp = (float)mx; for (j = 0; j < D; j++) g[j] = 0.0f; return PPD_OK; }
    for (k = 0; k < K; k++) sum += exp((double)lk[k] - mx);
    for (j = 0; j < D; j++) {
        double a = 0.0;
        for (k = 0; k < K; k++) {
            double w = exp((double)lk[k] - mx) / sum, gv = (double)gk[(size_t)k * D + j];
            if (w > 0.0 && isfinite(gv)) a += w * gv;
        }
        g[j] = (float)a;
    }
    *lp = (float)(mx + log(sum / K));
    return PPD_OK;
}

/* n samples for one context, rejected outside the box when the model
   truncates; lp (may be NULL) gets the forward-pass log q of each sample,
   the value ppd_sbi_log_prob returns (the sampler's inverse-pass value
   agrees to rounding; ranking and MAP use the forward one). */
static ppd_status ppd__sbi_sample_ctx(const ppd_sbi_model *m, const float *ctx, int n, ppd_rng *rng, float *out,
                                      float *lp, ppd_flow_sample_info *info, int n_threads, ppd_err *err) {
    ppd_flow_support sup;
    memset(&sup, 0, sizeof sup);
    sup.lo = m->lo; sup.hi = m->hi;
    PPD__TRY(ppd__sbi_mix_sample(m, ctx, n, rng, m->truncate ? &sup : NULL, out, info, n_threads, err));
    if (lp && n > 0) PPD__TRY(ppd__sbi_mix_lp(m, n, out, ctx, lp, n_threads, err));
    return PPD_OK;
}

PPD_API ppd_status ppd_sbi_posterior_sample(const ppd_sbi_model *m, const float *x, int n, ppd_rng *rng,
                                            float *out, float *lp, ppd_flow_sample_info *info, int n_threads, ppd_err *err) {
    float *ctx;
    ppd_status s;
    PPD__TRY(ppd__sbi_check_x(m, x, err, "sbi_posterior_sample"));
    if (n < 0 || (n > 0 && !out) || !rng) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_posterior_sample: n = %d, out/rng must be set", n);
    ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)m->c);
    if (!ctx) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_posterior_sample");
    s = ppd_sbi_context(m, 1, x, ctx, n_threads, err);
    if (s == PPD_OK) s = ppd__sbi_sample_ctx(m, ctx, n, rng, out, lp, info, n_threads, err);
    ppd_free(&m->allocator, ctx);
    return s;
}

PPD_API ppd_status ppd_sbi_log_prob(const ppd_sbi_model *m, const float *x, int n, const float *theta,
                                    float *lp, int n_threads, ppd_err *err) {
    float *ctx;
    ppd_status s;
    int i;
    PPD__TRY(ppd__sbi_check_x(m, x, err, "sbi_log_prob"));
    if (n < 0 || (n > 0 && (!theta || !lp))) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_log_prob: n = %d, theta/lp must be set", n);
    ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)m->c);
    if (!ctx) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_log_prob");
    s = ppd_sbi_context(m, 1, x, ctx, n_threads, err);
    if (s == PPD_OK) s = ppd__sbi_mix_lp(m, n, theta, ctx, lp, n_threads, err);
    for (i = 0; s == PPD_OK && i < n; i++)
        if (m->truncate && !ppd__sbi_in_box(m, theta + (size_t)i * m->d)) lp[i] = -INFINITY;
    ppd_free(&m->allocator, ctx);
    return s;
}

PPD_API ppd_status ppd_sbi_map(const ppd_sbi_model *m, const float *x, int n_samples, int refine,
                               ppd_rng *rng, float *theta, float *lp, int n_threads, ppd_err *err) {
    int D, n, i, j, best = 0, it;
    float *smp = NULL, *lps = NULL, *ctx = NULL, *cur = NULL, *g = NULL, *mm = NULL, *vv = NULL, *psd = NULL, *u = NULL, *gk = NULL;
    float bestlp;
    ppd_adam opt;
    ppd_status s;
    PPD__TRY(ppd__sbi_check_x(m, x, err, "sbi_map"));
    if (!rng || !theta || refine < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_map: rng/theta NULL or refine = %d < 0", refine);
    D = m->d;
    n = n_samples > 0 ? n_samples : 10000;
    smp = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n * D);
    lps = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n);
    ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)m->c);
    cur = (float *)ppd_calloc(&m->allocator, (size_t)D * (6 + (size_t)ppd__sbi_K(m)), sizeof(float));
    if (!smp || !lps || !ctx || !cur) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_map: %d samples", n); goto done; }
    g = cur + D; mm = g + D; vv = mm + D; psd = vv + D; u = psd + D; gk = u + D;
    if ((s = ppd_sbi_context(m, 1, x, ctx, n_threads, err)) != PPD_OK) goto done;
    if ((s = ppd__sbi_sample_ctx(m, ctx, n, rng, smp, lps, NULL, n_threads, err)) != PPD_OK) goto done;
    for (i = 1; i < n; i++) if (lps[i] > lps[best]) best = i;
    memcpy(theta, smp + (size_t)best * D, sizeof(float) * (size_t)D);
    bestlp = lps[best];
    /* projected Adam ascent on log q, step 0.01 x the posterior sd: Adam
       (torch defaults, lr 0.01) on u = theta / sd, whose gradient is -g sd */
    for (j = 0; j < D; j++) {
        double a = 0.0, q = 0.0;
        for (i = 0; i < n; i++) a += (double)smp[(size_t)i * D + j];
        a /= n;
        for (i = 0; i < n; i++) { double e = (double)smp[(size_t)i * D + j] - a; q += e * e; }
        psd[j] = (float)(n > 1 ? sqrt(q / (n - 1)) : 1.0);
        if (!(psd[j] > 0.0f)) psd[j] = 1e-6f;
    }
    memcpy(cur, theta, sizeof(float) * (size_t)D);
    {
        ppd_adam_desc od;
        memset(&od, 0, sizeof od);
        od.lr = 0.01f;
        if ((s = ppd_adam_init(&opt, &od, (size_t)D, mm, vv)) != PPD_OK) { s = ppd_err_set(err, s, "sbi_map: %s", opt.err.msg); goto done; }
    }
    for (it = 1; it <= refine; it++) {
        float l;
        if ((s = ppd__sbi_mix_grad(m, cur, ctx, &l, g, gk, err)) != PPD_OK) goto done;
        if (l > bestlp && (!m->truncate || ppd__sbi_in_box(m, cur))) { bestlp = l; memcpy(theta, cur, sizeof(float) * (size_t)D); }
        for (j = 0; j < D; j++) { u[j] = cur[j] / psd[j]; g[j] = isfinite(g[j]) ? -g[j] * psd[j] : 0.0f; }
        if ((s = ppd_adam_step(&opt, u, g, opt.d.lr, opt.d.beta1)) != PPD_OK) { s = ppd_err_set(err, s, "sbi_map: %s", opt.err.msg); goto done; }
        for (j = 0; j < D; j++) {
            cur[j] = u[j] * psd[j];
            if (m->truncate || m->flow.has_tf) { if ((double)cur[j] < m->lo[j]) cur[j] = (float)m->lo[j]; if ((double)cur[j] > m->hi[j]) cur[j] = (float)m->hi[j]; }
        }
    }
    if (refine > 0) {
        float l;
        if ((s = ppd__sbi_mix_lp(m, 1, cur, ctx, &l, 1, err)) != PPD_OK) goto done;
        if (l > bestlp && (!m->truncate || ppd__sbi_in_box(m, cur))) { bestlp = l; memcpy(theta, cur, sizeof(float) * (size_t)D); }
    }
    if (lp) *lp = bestlp;
done:
    ppd_free(&m->allocator, smp); ppd_free(&m->allocator, lps); ppd_free(&m->allocator, ctx); ppd_free(&m->allocator, cur);
    return s;
}

/* ---- calibration over a test set ---- */

/* One case of ppd_sbi_sbc: samples from stream (seed, 0x53424300 + i), then
   the forward log q of the samples and of the truth (ranked together; the
   truth's is -inf outside the box when the model truncates). */
static ppd_status ppd__sbi_sbc_case(const ppd_sbi_model *m, const float *ctx, const float *truth, int N, uint64_t seed,
                                    int i, float *smp, float *lp, double *acceptance, ppd_err *err) {
    ppd_rng r;
    ppd_flow_sample_info info;
    ppd_rng_seed(&r, seed, 0x53424300u + (uint64_t)i);
    memset(&info, 0, sizeof info);
    ppd_err_clear(err);
    PPD__TRY(ppd__sbi_sample_ctx(m, ctx, N, &r, smp, lp, &info, 1, err));
    *acceptance = info.acceptance;
    PPD__TRY(ppd__sbi_mix_lp(m, 1, truth, ctx, lp + N, 1, err));
    if (m->truncate && !ppd__sbi_in_box(m, truth)) lp[N] = -INFINITY;
    return PPD_OK;
}

/* Feed chunk [i0, i0 + nc) of finished cases to the accumulator in case order. */
static ppd_status ppd__sbi_sbc_feed(const ppd_sbi_model *m, const ppd_sbi_sbc_desc *d, int M, const float *theta,
                                    int i0, int nc, int N, const float *smp, const float *lps, const ppd_status *st,
                                    ppd_err *ec, const double *acc, double *dbuf, ppd_sbc *out,
                                    ppd_sbi_sbc_report *rp, ppd_err *err) {
    int c, k, D = m->d, max_skip = d->max_skipped == 0 ? M / 10 : (d->max_skipped < 0 ? 0 : d->max_skipped);
    double *dsmp = dbuf, *dlp = dbuf + (size_t)N * D, *dtru = dlp + N + 1;
    for (c = 0; c < nc; c++) {
        const float *tt = theta + (size_t)(i0 + c) * D;
        if (st[c] != PPD_OK) {
            if (st[c] != PPD_ERR_OUT_OF_PRIOR || rp->n_skipped + 1 > max_skip) {
                ppd_err_set(err, st[c], "sbi_sbc: test case %d: %s", i0 + c, ec[c].msg);
                return st[c];
            }
            rp->n_skipped++;   /* rejection budget spent for one case: skip it, counted */
            ppd_log(&d->logger, "sbi_sbc: test case %d skipped: %s", i0 + c, ec[c].msg);
            continue;
        }
        rp->mean_acceptance += acc[c];
        for (k = 0; k < N * D; k++) dsmp[k] = smp[(size_t)c * N * D + (size_t)k];
        for (k = 0; k <= N; k++) dlp[k] = lps[(size_t)c * (N + 1) + (size_t)k];
        for (k = 0; k < D; k++) dtru[k] = tt[k];
        PPD__TRY(ppd_sbc_add(out, dtru, dsmp, dlp + N, dlp, err));
        rp->n_cases++;
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_sbi_sbc(const ppd_sbi_model *m, int M, const float *theta, const float *x,
                               const ppd_sbi_sbc_desc *desc, ppd_sbc *out, ppd_sbi_sbc_report *rep, ppd_err *err) {
    ppd_sbi_sbc_desc d;
    ppd_sbi_sbc_report rp;
    ppd_sbc_desc sd;
    int N, D, T, chunk, i;
    float *ctx = NULL, *smp = NULL, *lps = NULL;
    double *acc = NULL, *dbuf = NULL;
    ppd_status *st = NULL, s;
    ppd_err *ec = NULL;
    if (!m || !m->flow.params || !theta || !x || !out || M < 2)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_sbc: untrained model, NULL argument or M = %d < 2 cases", M);
    memset(&d, 0, sizeof d);
    if (desc) d = *desc;
    memset(&rp, 0, sizeof rp);
    N = d.n_samples > 0 ? d.n_samples : 1000;
    D = m->d;
    T = d.n_threads > 0 ? d.n_threads : 1;
    if (N < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_sbc: n_samples = %d, need >= 2", N);
    for (i = 0; i < M * D; i++)
        if (!isfinite(theta[i])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "sbi_sbc: theta of case %d is not finite", i / D);
    memset(&sd, 0, sizeof sd);
    sd.n_bins = d.n_bins; sd.seed = d.seed;
    /* TARP's box is the prior's support when it is finite in every
       parameter; an unbounded (e.g. Gaussian) parameter leaves it to the
       per-case standardisation of >>sbc */
    sd.box_lo = m->lo; sd.box_hi = m->hi;
    for (i = 0; i < D; i++)
        if (!isfinite(m->lo[i]) || !isfinite(m->hi[i])) { sd.box_lo = sd.box_hi = NULL; break; }
    sd.allocator = m->allocator;
    PPD__TRY(ppd_sbc_create(out, &sd, D, N, err));
    chunk = 8 * T;
    ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)M * m->c);
    smp = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)chunk * N * D);
    lps = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)chunk * (N + 1));
    acc = (double *)ppd_malloc(&m->allocator, sizeof(double) * (size_t)chunk);
    dbuf = (double *)ppd_malloc(&m->allocator, sizeof(double) * ((size_t)N * D + N + 1 + D));
    st = (ppd_status *)ppd_malloc(&m->allocator, sizeof(ppd_status) * (size_t)chunk);
    ec = (ppd_err *)ppd_malloc(&m->allocator, sizeof(ppd_err) * (size_t)chunk);
    if (!ctx || !smp || !lps || !acc || !dbuf || !st || !ec) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_sbc: %d cases x %d samples", M, N); goto done; }
    /* all contexts in one encoder pass, threads over spectra; then threads over cases */
    if ((s = ppd_sbi_context(m, M, x, ctx, T, err)) != PPD_OK) goto done;
    for (i = 0; i < M; i += chunk) {
        int nc = M - i < chunk ? M - i : chunk, c;
        PPD__OMP(omp parallel for schedule(static) num_threads(T))
        for (c = 0; c < nc; c++)
            st[c] = ppd__sbi_sbc_case(m, ctx + (size_t)(i + c) * m->c, theta + (size_t)(i + c) * D, N, d.seed, i + c,
                                      smp + (size_t)c * N * D, lps + (size_t)c * (N + 1), &acc[c], &ec[c]);
        if ((s = ppd__sbi_sbc_feed(m, &d, M, theta, i, nc, N, smp, lps, st, ec, acc, dbuf, out, &rp, err)) != PPD_OK) goto done;
        ppd_log_progress(&d.logger, "sbc", (long)(i + nc), (long)M, "cases");
    }
    if (rp.n_cases > 0) rp.mean_acceptance /= rp.n_cases;
    s = ppd_sbc_finish(out, err);
done:
    ppd_free(&m->allocator, ctx); ppd_free(&m->allocator, smp); ppd_free(&m->allocator, lps);
    ppd_free(&m->allocator, acc); ppd_free(&m->allocator, dbuf); ppd_free(&m->allocator, st); ppd_free(&m->allocator, ec);
    if (s != PPD_OK) ppd_sbc_destroy(out);
    if (rep) *rep = rp;
    return s;
}

/* ---- the meta.json behind a path ---- */
static ppd_status ppd__sbi_slurp(const char *path, char **meta, ppd_err *err) {
    void *d = NULL;
    size_t n = 0;
    char *s;
    ppd_status st = ppd_io_read_file(path, &d, &n, NULL, err);
    if (st != PPD_OK) return st;
    s = (char *)ppd_malloc(NULL, n + 1);
    if (!s) { ppd_free(NULL, d); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "read_meta: %s", path); }
    if (n) memcpy(s, d, n);
    s[n] = '\0';
    ppd_free(NULL, d);
    if (strlen(s) != n) { ppd_free(NULL, s); return ppd_err_set(err, PPD_ERR_FORMAT, "read_meta: %s holds a NUL byte: not a meta.json", path); }
    *meta = s;
    return PPD_OK;
}
PPD_API ppd_status ppd_sbi_read_meta(const char *path, char **meta, ppd_err *err) {
    char buf[4200];
    size_t n;
    FILE *f;
    ppd_sbi_model m;
    ppd_status st;
    ppd_err e2;
    if (!path || !meta || !*path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "read_meta: NULL or empty path");
    *meta = NULL;
    n = strlen(path);
    if (n > 5 && !strcmp(path + n - 5, ".json")) return ppd__sbi_slurp(path, meta, err);
    if (n + 11 < sizeof buf) {   /* a dataset directory */
        snprintf(buf, sizeof buf, "%s/meta.json", path);
        if ((f = fopen(buf, "rb")) != NULL) { fclose(f); return ppd__sbi_slurp(buf, meta, err); }
    }
    if ((st = ppd_sbi_load(&m, path, NULL, &e2)) != PPD_OK) {
        if (st == PPD_ERR_IO) return ppd_err_set(err, st, "%s", e2.msg);
        return ppd_err_set(err, st, "%s is neither a model file, a meta.json nor a dataset directory: %s", path, e2.msg);
    }
    if (!m.meta) {
        ppd_sbi_destroy(&m);
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model %s stores no meta.json (no grid): train it on `ppdsbi simulate` data", path);
    }
    n = strlen(m.meta);
    *meta = (char *)ppd_malloc(NULL, n + 1);
    if (*meta) memcpy(*meta, m.meta, n + 1);
    ppd_sbi_destroy(&m);
    return *meta ? PPD_OK : ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "read_meta: %s", path);
}

/* =========================================================================
   >>sbi (implementation)
   ========================================================================= */
#define PPD__SBI_VERSION 1u

PPD_API void ppd_sbi_destroy(ppd_sbi_model *m) {
    ppd_allocator a;
    if (!m) return;
    a = m->allocator;
    if (m->has_encoder) ppd_enc_destroy(&m->enc);
    ppd_flow_destroy(&m->flow);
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

PPD_API ppd_status ppd_sbi_context(const ppd_sbi_model *m, int k, const float *x, float *ctx, ppd_err *err) {
    if (!m || !x || !ctx || k < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_context: NULL argument or k = %d < 1", k);
    if (m->has_encoder) {
        ppd_enc_ws ws;
        ppd_status s;
        PPD__TRY(ppd_enc_ws_create(&ws, &m->enc, m->n_threads > 1 ? m->n_threads : 1, err));
        s = ppd_enc_forward(&m->enc, &ws, x, k, ctx, err);
        ppd_enc_ws_destroy(&ws);
        return s;
    }
    memcpy(ctx, x, sizeof(float) * (size_t)k * m->l);
    return PPD_OK;
}

static int ppd__sbi_row_ok(const float *v, int n) {
    int j;
    for (j = 0; j < n; j++) if (!isfinite(v[j])) return 0;
    return 1;
}

/* One checkpoint: u32 stage (0 encoder training, 1 flow training), then the
   encoder trainer, or the trained encoder (if any) and the flow trainer. */
static ppd_status ppd__sbi_ckpt_write(const char *path, uint32_t stage, const ppd_enc_trainer *etr,
                                      const ppd_sbi_model *m, const ppd_flow_trainer *ftr, ppd_err *err) {
    ppd_buf b;
    ppd_status s;
    memset(&b, 0, sizeof b);
    b.allocator = m->allocator;
    s = ppd_buf_put_u32(&b, stage);
    if (s == PPD_OK) s = ppd_buf_put_u32(&b, (uint32_t)m->has_encoder);
    if (s == PPD_OK && stage == 0) s = ppd_enc_trainer_serialize(etr, &b);
    if (s == PPD_OK && stage == 1 && m->has_encoder) s = ppd_enc_serialize(&m->enc, &b);
    if (s == PPD_OK && stage == 1) s = ppd_flow_trainer_save(ftr, &b);
    if (s != PPD_OK) { ppd_buf_free(&b); return ppd_err_set(err, s, "sbi_train: building checkpoint %s", path); }
    s = ppd_io_save_blob(path, "CKPT", 1, &b, err);
    ppd_buf_free(&b);
    return s;
}

PPD_API ppd_status ppd_sbi_train(ppd_sbi_model *m, const ppd_dataset *ds, const ppd_sbi_desc *desc,
                                 ppd_sbi_report *rep, ppd_err *err) {
    ppd_sbi_desc sd;
    ppd_sbi_report rp;
    int D, L, C, i, j, n_ok = 0, n_test, n_use, *perm = NULL, *keep = NULL, *pk = NULL;
    float *th = NULL, *xx = NULL, *ctx = NULL;
    float tf;
    ppd_status s = PPD_OK;
    ppd_rng r;
    ppd_buf ck;                  /* checkpoint payload being resumed from */
    ppd_rd ckr;
    uint32_t ck_stage = 0, ck_enc = 0;
    int have_ck = 0, epochs_done = 0;
    memset(&ck, 0, sizeof ck);
    memset(&ckr, 0, sizeof ckr);
    if (!m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: model is NULL");
    memset(m, 0, sizeof *m);
    if (!ds || !ds->theta || !ds->x) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: dataset or its arrays are NULL");
    if (ds->d < 1 || ds->l < 1 || ds->n < 1)
        return ppd_err_set(err, PPD_ERR_SHAPE, "sbi_train: dataset n = %d, d = %d, l = %d (all must be >= 1)", ds->n, ds->d, ds->l);
    memset(&sd, 0, sizeof sd);
    if (desc) sd = *desc;
    memset(&rp, 0, sizeof rp);
    D = ds->d; L = ds->l;
    m->allocator = sd.flow.allocator;
    m->d = D; m->l = L; m->seed = sd.seed;
    m->has_encoder = 0;   /* set once the encoder exists */
    m->truncate = sd.truncate > 0 ? 1 : 0;
    m->n_threads = sd.n_threads > 0 ? sd.n_threads : 1;
    C = sd.no_encoder ? L : D;
    m->c = C;
    if ((s = ppd__sbi_alloc_meta(m, err)) != PPD_OK) goto fail;
    for (j = 0; j < D; j++) {
        if (sd.names && sd.names[j]) snprintf(m->names[j], PPD_SBI_NAME, "%s", sd.names[j]);
        else snprintf(m->names[j], PPD_SBI_NAME, "theta%d", j);
        if (sd.units && sd.units[j]) snprintf(m->units[j], PPD_SBI_NAME, "%s", sd.units[j]);
    }
    if (sd.vgrid) {
        m->vgrid = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)L);
        if (!m->vgrid) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: grid"); goto fail; }
        memcpy(m->vgrid, sd.vgrid, sizeof(float) * (size_t)L);
    }
    if (sd.meta && !(m->meta = ppd__sbi_strdup(&m->allocator, sd.meta))) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: meta"); goto fail; }

    /* 1. drop non-finite rows */
    keep = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)ds->n);
    if (!keep) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: %d rows", ds->n); goto fail; }
    for (i = 0; i < ds->n; i++)
        if (ppd__sbi_row_ok(ds->theta + (size_t)i * D, D) && ppd__sbi_row_ok(ds->x + (size_t)i * L, L)) keep[n_ok++] = i;
    rp.n_rows = ds->n; rp.n_dropped = ds->n - n_ok;
    if (rp.n_dropped) ppd_log(&sd.logger, "sbi: dropped %d of %d rows with NaN/Inf", rp.n_dropped, ds->n);
    /* 2. test split: a seeded permutation of the finite rows */
    tf = sd.test_frac == 0.0f ? 0.15f : (sd.test_frac < 0.0f ? 0.0f : sd.test_frac);
    if (tf >= 0.9f) { s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: test_frac = %g, want < 0.9", tf); goto fail; }
    perm = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)(n_ok > 0 ? n_ok : 1));
    if (!perm) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: split"); goto fail; }
    for (i = 0; i < n_ok; i++) perm[i] = keep[i];
    ppd_rng_seed(&r, sd.seed, 0x53504c54u /* "SPLT" */);
    ppd_rng_shuffle(&r, perm, (size_t)n_ok);
    n_test = (int)((double)tf * n_ok);
    n_use = n_ok - n_test;
    rp.n_test = n_test; rp.n_used = n_use;
    if (n_use < 10) { s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: %d usable rows after dropping %d and holding out %d, need >= 10", n_use, rp.n_dropped, n_test); goto fail; }
    m->n_test = n_test;
    m->test_idx = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)(n_test > 0 ? n_test : 1));
    if (!m->test_idx) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: test index"); goto fail; }
    for (i = 0; i < n_test; i++) m->test_idx[i] = perm[i];
    th = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n_use * D);
    xx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n_use * L);
    if (!th || !xx) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: %d x %d floats", n_use, L); goto fail; }
    for (i = 0; i < n_use; i++) {
        int row = perm[n_test + i];
        memcpy(th + (size_t)i * D, ds->theta + (size_t)row * D, sizeof(float) * (size_t)D);
        memcpy(xx + (size_t)i * L, ds->x + (size_t)row * L, sizeof(float) * (size_t)L);
    }
    /* prior: as declared (never the data range), containing every row */
    if (!(pk = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)D))) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: prior"); goto fail; }
    if ((s = ppd_prior_resolve(D, sd.prior_kind, sd.lo, sd.hi, ds->n, ds->theta, pk, m->lo, m->hi, err)) != PPD_OK) goto fail;
    if (m->truncate && !sd.lo) { s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: truncate = 1 needs a prior box (lo/hi)"); goto fail; }

    if (sd.resume && sd.checkpoint) {
        FILE *fp = fopen(sd.checkpoint, "rb");
        if (fp) {
            fclose(fp);
            if ((s = ppd_io_load_blob(sd.checkpoint, "CKPT", 1, NULL, &ck, err)) != PPD_OK) goto fail;
            ckr.p = ck.data; ckr.len = ck.len; ckr.pos = 0; ckr.err = err;
            if ((s = ppd_rd_u32(&ckr, &ck_stage, "checkpoint stage")) != PPD_OK ||
                (s = ppd_rd_u32(&ckr, &ck_enc, "checkpoint encoder flag")) != PPD_OK) goto fail;
            if (ck_stage > 1 || (int)ck_enc != !sd.no_encoder) {
                s = ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_train: checkpoint %s (stage %u, encoder %u) does not match this run",
                                sd.checkpoint, (unsigned)ck_stage, (unsigned)ck_enc);
                goto fail;
            }
            have_ck = 1;
            ppd_log(&sd.logger, "sbi: resuming from %s (stage %s)", sd.checkpoint, ck_stage ? "flow" : "encoder");
        }
    }

    /* 3. encoder */
    ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n_use * C);
    if (!ctx) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: context"); goto fail; }
    if (!sd.no_encoder) {
        ppd_enc_desc ed = sd.enc;
        ppd_enc_train_desc et = sd.enc_train;
        ppd_enc_train_result er;
        ppd_rng er_rng;
        ed.n_in = L; ed.n_latent = D;
        if (!ed.allocator.alloc_fn) ed.allocator = m->allocator;
        ppd_rng_seed(&er_rng, sd.seed, 0x454e43u /* "ENC" */);
        if ((s = ppd_enc_create(&m->enc, &ed, &er_rng, err)) != PPD_OK) {
            if (err) { char tmp[256]; snprintf(tmp, sizeof tmp, "%s", err->msg);
                ppd_err_set(err, s, "sbi_train: encoder for L = %d: %s (for short x use no_encoder / --no-encoder)", L, tmp); }
            goto fail;
        }
        m->has_encoder = 1;
        if (et.seed == 0) et.seed = sd.seed ^ 0x9e3779b97f4a7c15ull;
        if (et.n_threads == 0) et.n_threads = m->n_threads;
        if (!et.logger.fn && !et.logger.progress) et.logger = sd.logger;
        memset(&er, 0, sizeof er);
        ppd_log(&sd.logger, "sbi: training the encoder on %d spectra (L = %d, %lu parameters)", n_use, L, (unsigned long)m->enc.n_params);
        if (have_ck && ck_stage == 1) {
            /* encoder finished before the interruption: take it as trained */
            ppd_enc_destroy(&m->enc);
            m->has_encoder = 0;
            if ((s = ppd_enc_deserialize(&m->enc, &ckr, &m->allocator, err)) != PPD_OK) goto fail;
            m->has_encoder = 1;
            er.epochs_run = -1; er.best_epoch = -1; er.best_val = NAN; er.final_train = NAN; er.final_val = NAN;
        } else {
            /* ppd_enc_train's loop, with a checkpoint after every epoch */
            ppd_enc_trainer etr;
            if ((s = ppd_enc_trainer_create(&etr, &m->enc, &et, xx, th, n_use, err)) != PPD_OK) goto fail;
            if (have_ck && (s = ppd_enc_trainer_deserialize(&etr, &ckr)) != PPD_OK) {
                if (err) *err = etr.err;
                ppd_enc_trainer_destroy(&etr); goto fail;
            }
            while (etr.epoch < etr.d.epochs && !etr.stopped) {
                if ((s = ppd_enc_trainer_epoch(&etr)) != PPD_OK) { if (err) *err = etr.err; break; }
                epochs_done++;
                if (sd.checkpoint && (s = ppd__sbi_ckpt_write(sd.checkpoint, 0, &etr, m, NULL, err)) != PPD_OK) break;
                if (sd.stop_after_epochs > 0 && epochs_done >= sd.stop_after_epochs) {
                    s = ppd_err_set(err, PPD_ERR_MAX_STEPS, "sbi_train: stopped after %d epochs as asked (stop_after_epochs); "
                                    "resume from the checkpoint", epochs_done);
                    break;
                }
            }
            if (s == PPD_OK) ppd_enc_trainer_finish(&etr);
            er.epochs_run = etr.epoch; er.best_epoch = etr.best_epoch; er.best_val = etr.best_val;
            er.final_train = etr.epoch > 0 ? etr.train_loss[etr.epoch - 1] : NAN;
            er.final_val = etr.epoch > 0 ? etr.val_loss[etr.epoch - 1] : NAN;
            ppd_enc_trainer_destroy(&etr);
            if (s != PPD_OK) goto fail;
        }
        rp.enc_epochs = er.epochs_run; rp.enc_best_epoch = er.best_epoch;
        rp.enc_train_loss = er.final_train; rp.enc_val_loss = er.best_val;
        if (er.best_val > 1.25 * er.final_train)
            ppd_log(&sd.logger, "sbi: warning: encoder validation loss %.4g > 1.25 x training loss %.4g: the encoder overfits, "
                    "so the flow's context is sharper on training spectra than on new ones (consider flow_rows = 1 or more data)",
                    er.best_val, er.final_train);
        if ((s = ppd_sbi_context(m, n_use, xx, ctx, err)) != PPD_OK) goto fail;
    } else memcpy(ctx, xx, sizeof(float) * (size_t)n_use * L);

    /* 4. flow on the encoder outputs (or on x) */
    {
        ppd_flow_desc fd = sd.flow;
        ppd_flow_train_desc ft = sd.flow_train;
        ppd_flow_trainer tr;
        int nf = n_use;
        float *fth = th, *fcx = ctx;
        fd.d = D; fd.c = C;
        if (!fd.prior_kind && sd.prior_transform >= 0) { fd.prior_kind = pk; fd.prior_lo = m->lo; fd.prior_hi = m->hi; }
        if (fd.seed == 0) fd.seed = sd.seed ^ 0x464c4f57ull;
        if (!fd.allocator.alloc_fn) fd.allocator = m->allocator;
        if ((s = ppd_flow_create(&m->flow, &fd, err)) != PPD_OK) goto fail;
        if (ft.seed == 0) ft.seed = sd.seed ^ 0x5452ull;
        if (ft.n_threads == 0) ft.n_threads = m->n_threads;
        if (!ft.logger.fn && !ft.logger.progress) ft.logger = sd.logger;
        if (m->has_encoder && sd.flow_rows == 1) {
            /* only the rows the encoder did not fit */
            ppd_enc_train_desc et = sd.enc_train;
            int *eidx = (int *)ppd_malloc(&m->allocator, sizeof(int) * (size_t)n_use), ntr = 0, k;
            if (et.seed == 0) et.seed = sd.seed ^ 0x9e3779b97f4a7c15ull;
            if (!eidx) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: encoder split"); goto fail; }
            s = ppd_enc_split(n_use, et.val_frac == 0.0f ? 0.2f : et.val_frac, et.seed, eidx, &ntr, err);
            if (s == PPD_OK) {
                nf = n_use - ntr;
                /* gather in place: rows eidx[ntr..) into the front */
                fth = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)nf * D);
                fcx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)nf * C);
                if (!fth || !fcx) s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: flow rows");
                for (k = 0; s == PPD_OK && k < nf; k++) {
                    memcpy(fth + (size_t)k * D, th + (size_t)eidx[ntr + k] * D, sizeof(float) * (size_t)D);
                    memcpy(fcx + (size_t)k * C, ctx + (size_t)eidx[ntr + k] * C, sizeof(float) * (size_t)C);
                }
            }
            ppd_free(&m->allocator, eidx);
            if (s != PPD_OK) { if (fth != th) ppd_free(&m->allocator, fth); if (fcx != ctx) ppd_free(&m->allocator, fcx); goto fail; }
        }
        if (sd.ctx_noise > 0.0f && nf > 1) {
            /* jitter a private copy of the contexts: sharper-than-real contexts
               (or a memorising flow) give over-confident posteriors */
            ppd_rng nr;
            int k, q;
            float *nc = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)nf * C);
            if (!nc) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_train: noisy contexts"); }
            else {
                memcpy(nc, fcx, sizeof(float) * (size_t)nf * C);
                ppd_rng_seed(&nr, sd.seed, 0x4e4f4953u /* "NOIS" */);
                for (q = 0; q < C; q++) {
                    double mu = 0.0, var = 0.0, sdq;
                    for (k = 0; k < nf; k++) mu += fcx[(size_t)k * C + q];
                    mu /= nf;
                    for (k = 0; k < nf; k++) { double e = fcx[(size_t)k * C + q] - mu; var += e * e; }
                    sdq = sqrt(var / (nf - 1));
                    for (k = 0; k < nf; k++) nc[(size_t)k * C + q] += (float)(sd.ctx_noise * sdq * ppd_rng_normal(&nr));
                }
                if (fcx != ctx) ppd_free(&m->allocator, fcx);
                fcx = nc;
            }
            if (s != PPD_OK) { if (fth != th) ppd_free(&m->allocator, fth); if (fcx != ctx) ppd_free(&m->allocator, fcx); goto fail; }
        }
        ppd_log(&sd.logger, "sbi: training the flow on %d rows (D = %d, context %d, %lu parameters)", nf, D, C, (unsigned long)m->flow.n_params);
        /* ppd_flow_fit's loop, with a checkpoint after every epoch */
        s = ppd_flow_trainer_init(&tr, &m->flow, &ft, nf, fth, fcx, err);
        if (s == PPD_OK && have_ck && ck_stage == 1) s = ppd_flow_trainer_load(&tr, &ckr, err);
        if (s == PPD_OK) {
            while (!tr.done) {
                if ((s = ppd_flow_trainer_epoch(&tr, err)) != PPD_OK) break;
                epochs_done++;
                if (sd.checkpoint && (s = ppd__sbi_ckpt_write(sd.checkpoint, 1, NULL, m, &tr, err)) != PPD_OK) break;
                if (sd.stop_after_epochs > 0 && epochs_done >= sd.stop_after_epochs && !tr.done) {
                    s = ppd_err_set(err, PPD_ERR_MAX_STEPS, "sbi_train: stopped after %d epochs as asked (stop_after_epochs); "
                                    "resume from the checkpoint", epochs_done);
                    break;
                }
            }
            ppd_flow_trainer_restore_best(&tr);
            if (s != PPD_OK) ppd_flow_trainer_destroy(&tr);
        }
        if (s == PPD_OK) {
            rp.flow_epochs = tr.epoch; rp.flow_best_epoch = tr.best_epoch; rp.flow_best_val = tr.best_val;
            ppd_flow_trainer_destroy(&tr);
        }
        if (fth != th) ppd_free(&m->allocator, fth);
        if (fcx != ctx) ppd_free(&m->allocator, fcx);
        if (s != PPD_OK) goto fail;
    }
    ppd_free(&m->allocator, th); ppd_free(&m->allocator, xx); ppd_free(&m->allocator, ctx);
    ppd_free(&m->allocator, perm); ppd_free(&m->allocator, keep); ppd_free(&m->allocator, pk);
    ppd_buf_free(&ck);
    if (rep) *rep = rp;
    return PPD_OK;
fail:
    {
        ppd_allocator a = m->allocator;
        ppd_free(&a, th); ppd_free(&a, xx); ppd_free(&a, ctx); ppd_free(&a, perm); ppd_free(&a, keep); ppd_free(&a, pk);
        if (m->flow.params == NULL) memset(&m->flow, 0, sizeof m->flow);
        ppd_sbi_destroy(m);
        ppd_buf_free(&ck);
    }
    if (rep) *rep = rp;
    return s;
}

/* ---- file ---- */

PPD_API ppd_status ppd_sbi_serialize(const ppd_sbi_model *m, ppd_buf *b) {
    int j;
    if (!m || !b) return PPD_ERR_INVALID_ARG;
    ppd_buf_put(b, "SBIM", 4);
    ppd_buf_put_u32(b, PPD__SBI_VERSION);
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
    ppd_flow_serialize(&m->flow, b);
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
    } else if (m->c != m->l) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: context %d != l %d without an encoder", m->c, m->l); goto fail; }
    PPD__SBI_RD(ppd_flow_deserialize(&m->flow, r, &m->allocator, err));
    if (m->flow.d != m->d || m->flow.c != m->c) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: flow shape (%d, %d) does not match (%d, %d)", m->flow.d, m->flow.c, m->d, m->c); goto fail; }
    PPD__SBI_RD(ppd_rd_u32(r, &endm, "end marker"));
    if (endm != 0x53424945u) { s = ppd_err_set(err, PPD_ERR_FORMAT, "sbi model: bad end marker"); goto fail; }
#undef PPD__SBI_RD
    m->n_threads = 1;
    return PPD_OK;
fail:
    if (err && err->status == PPD_OK) ppd_err_set(err, s, "sbi model: %s", ppd_status_str(s));
    ppd_sbi_destroy(m);
    return s;
}

PPD_API ppd_status ppd_sbi_save(const ppd_sbi_model *m, const char *path, ppd_err *err) {
    ppd_buf b;
    ppd_status s;
    if (!m || !path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_save: NULL argument");
    memset(&b, 0, sizeof b);
    b.allocator = m->allocator;
    s = ppd_sbi_serialize(m, &b);
    if (s != PPD_OK || b.failed) { ppd_buf_free(&b); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_save: serialising the model"); }
    s = ppd_io_save_blob(path, "MODL", PPD__SBI_VERSION, &b, err);
    ppd_buf_free(&b);
    return s;
}

PPD_API ppd_status ppd_sbi_load(ppd_sbi_model *m, const char *path, const ppd_allocator *a, ppd_err *err) {
    ppd_buf b;
    ppd_rd r;
    uint32_t ver;
    ppd_status s;
    if (!m || !path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_load: NULL argument");
    memset(m, 0, sizeof *m);
    memset(&b, 0, sizeof b);
    if (a) b.allocator = *a;
    PPD__TRY(ppd_io_load_blob(path, "MODL", PPD__SBI_VERSION, &ver, &b, err));
    memset(&r, 0, sizeof r);
    r.p = b.data; r.len = b.len; r.err = err;
    s = ppd_sbi_deserialize(m, &r, a, err);
    ppd_buf_free(&b);
    return s;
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

PPD_API ppd_status ppd_sbi_posterior_sample(const ppd_sbi_model *m, const float *x, int n, ppd_rng *rng,
                                            float *out, ppd_flow_sample_info *info, ppd_err *err) {
    float *ctx;
    ppd_flow_support sup;
    ppd_status s;
    PPD__TRY(ppd__sbi_check_x(m, x, err, "sbi_posterior_sample"));
    if (n < 0 || (n > 0 && !out) || !rng) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_posterior_sample: n = %d, out/rng must be set", n);
    ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)m->c);
    if (!ctx) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_posterior_sample");
    s = ppd_sbi_context(m, 1, x, ctx, err);
    memset(&sup, 0, sizeof sup);
    sup.lo = m->lo; sup.hi = m->hi;
    if (s == PPD_OK) s = ppd_flow_sample(&m->flow, ctx, n, rng, m->truncate ? &sup : NULL, out, NULL, info, m->n_threads, err);
    ppd_free(&m->allocator, ctx);
    return s;
}

static int ppd__sbi_in_box(const ppd_sbi_model *m, const float *th) {
    int j;
    for (j = 0; j < m->d; j++) if (!((double)th[j] >= m->lo[j] && (double)th[j] <= m->hi[j])) return 0;
    return 1;
}

PPD_API ppd_status ppd_sbi_log_prob(const ppd_sbi_model *m, const float *x, int n, const float *theta,
                                    float *lp, ppd_err *err) {
    float *ctx;
    ppd_status s;
    int i;
    PPD__TRY(ppd__sbi_check_x(m, x, err, "sbi_log_prob"));
    if (n < 0 || (n > 0 && (!theta || !lp))) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_log_prob: n = %d, theta/lp must be set", n);
    ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)m->c);
    if (!ctx) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_log_prob");
    s = ppd_sbi_context(m, 1, x, ctx, err);
    if (s == PPD_OK) s = ppd_flow_log_prob1(&m->flow, n, theta, ctx, lp, m->n_threads, err);
    for (i = 0; s == PPD_OK && i < n; i++)
        if (m->truncate && !ppd__sbi_in_box(m, theta + (size_t)i * m->d)) lp[i] = -INFINITY;
    ppd_free(&m->allocator, ctx);
    return s;
}

PPD_API ppd_status ppd_sbi_map(const ppd_sbi_model *m, const float *x, int n_samples, int refine,
                               ppd_rng *rng, float *theta, float *lp, ppd_err *err) {
    int D, n, i, j, best = 0, it;
    float *smp = NULL, *lps = NULL, *ctx = NULL, *cur = NULL, *g = NULL, *mm = NULL, *vv = NULL, *psd = NULL;
    float bestlp;
    ppd_flow_support sup;
    ppd_status s;
    PPD__TRY(ppd__sbi_check_x(m, x, err, "sbi_map"));
    if (!rng || !theta || refine < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbi_map: rng/theta NULL or refine = %d < 0", refine);
    D = m->d;
    n = n_samples > 0 ? n_samples : 10000;
    smp = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n * D);
    lps = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)n);
    ctx = (float *)ppd_malloc(&m->allocator, sizeof(float) * (size_t)m->c);
    cur = (float *)ppd_calloc(&m->allocator, (size_t)D * 5, sizeof(float));
    if (!smp || !lps || !ctx || !cur) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbi_map: %d samples", n); goto done; }
    g = cur + D; mm = g + D; vv = mm + D; psd = vv + D;
    if ((s = ppd_sbi_context(m, 1, x, ctx, err)) != PPD_OK) goto done;
    memset(&sup, 0, sizeof sup);
    sup.lo = m->lo; sup.hi = m->hi;
    if ((s = ppd_flow_sample(&m->flow, ctx, n, rng, m->truncate ? &sup : NULL, smp, lps, NULL, m->n_threads, err)) != PPD_OK) goto done;
    /* rank by the forward log q (the sampler's inverse-pass value agrees to rounding) */
    if ((s = ppd_flow_log_prob1(&m->flow, n, smp, ctx, lps, m->n_threads, err)) != PPD_OK) goto done;
    for (i = 1; i < n; i++) if (lps[i] > lps[best]) best = i;
    memcpy(theta, smp + (size_t)best * D, sizeof(float) * (size_t)D);
    bestlp = lps[best];
    /* projected Adam ascent on log q, step 0.01 x the posterior sd (theta units) */
    for (j = 0; j < D; j++) {
        double a = 0.0, q = 0.0;
        for (i = 0; i < n; i++) a += smp[(size_t)i * D + j];
        a /= n;
        for (i = 0; i < n; i++) { double e = smp[(size_t)i * D + j] - a; q += e * e; }
        psd[j] = (float)(n > 1 ? sqrt(q / (n - 1)) : 1.0);
        if (!(psd[j] > 0.0f)) psd[j] = 1e-6f;
    }
    memcpy(cur, theta, sizeof(float) * (size_t)D);
    for (it = 1; it <= refine; it++) {
        float l;
        if ((s = ppd_flow_grad_theta(&m->flow, 1, cur, ctx, &l, g, err)) != PPD_OK) goto done;
        if (l > bestlp && (!m->truncate || ppd__sbi_in_box(m, cur))) { bestlp = l; memcpy(theta, cur, sizeof(float) * (size_t)D); }
        for (j = 0; j < D; j++) {
            double mh, vh, st = 0.01 * psd[j];
            if (!isfinite(g[j])) g[j] = 0.0f;
            mm[j] = 0.9f * mm[j] + 0.1f * g[j];
            vv[j] = 0.999f * vv[j] + 0.001f * g[j] * g[j];
            mh = mm[j] / (1.0 - pow(0.9, it));
            vh = vv[j] / (1.0 - pow(0.999, it));
            cur[j] += (float)(st * mh / (sqrt(vh) + 1e-8));
            if (m->truncate || m->flow.has_tf) { if (cur[j] < m->lo[j]) cur[j] = (float)m->lo[j]; if (cur[j] > m->hi[j]) cur[j] = (float)m->hi[j]; }
        }
    }
    if (refine > 0) {
        float l;
        if ((s = ppd_flow_log_prob1(&m->flow, 1, cur, ctx, &l, 1, err)) != PPD_OK) goto done;
        if (l > bestlp && (!m->truncate || ppd__sbi_in_box(m, cur))) { bestlp = l; memcpy(theta, cur, sizeof(float) * (size_t)D); }
    }
    if (lp) *lp = bestlp;
done:
    ppd_free(&m->allocator, smp); ppd_free(&m->allocator, lps); ppd_free(&m->allocator, ctx); ppd_free(&m->allocator, cur);
    return s;
}

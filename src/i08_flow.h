/* =========================================================================
   >>flow (implementation)
   =========================================================================
   Activations are feature-major (features, batch): a masked layer is then
   "for each output row m, y[m][:] += W[m][k] x[k][:] over its prefix k <
   len[m]", and the backward data pass has the same axpy form; both vectorise
   over the batch with no wasted masked work. Weight gradients are dot products
   over the batch, summed in 16 fixed lanes (vectorisable without reassociation,
   so results do not depend on the compiler's choices).                      */

#define PPD__FLOW_LANES 16
#ifndef PPD__FLOW_CHUNK
#define PPD__FLOW_CHUNK 256      /* rows per workspace chunk in inference */
#endif
#define PPD__FLOW_VERSION 3u      /* 2: prior transform per parameter; 3: transform kind (older files: MAF) */

/* The hot loops are compiled for several ISAs and picked at load time
   (GCC target_clones, x86-64 ELF): a generic -O2 build still runs them with
   AVX2/AVX-512 vectors. Results depend on the machine's ISA then, not on the
   thread count (determinism holds per machine). PPD_NO_CLONES disables.
   fp-contract=fast lets the v3/v4 clones fuse a*b+c into one FMA (ISO C
   mode turns contraction off, which halves the peak of these loops), and O3
   turns the vectoriser on at -O2. A build that already targets AVX2
   (-march=...) gets no clones but the same O3 / contraction, and 256-bit
   vectors even where -march's tuning prefers 128 (GCC tunes the first Zen
   cores, and CPUs it does not know, that way). */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__ELF__) && \
    !defined(PPD_NO_CLONES) && !defined(__SANITIZE_ADDRESS__) && __GNUC__ >= 8
#if !defined(__AVX2__)
#define PPD__FLOW_HOT __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default"), \
                                     optimize("O3", "fp-contract=fast")))
#else
#define PPD__FLOW_HOT __attribute__((target("prefer-vector-width=256"), optimize("O3", "fp-contract=fast")))
#endif
#else
#define PPD__FLOW_HOT
#endif

/* y <- tanh(y) in place, via (1 - e^{-2|x|}) / (1 + e^{-2|x|}) with |x|
   clamped to 9 (tanh(9) rounds to 1 - 3e-8): e^{-2a} by Cody-Waite
   reduction + a degree-7 polynomial (relative error ~2e-7), absolute error
   of tanh ~1e-7; NaN propagates (training stops on it). Every select is an
   integer operation on the bits, so the loop has no branches and
   vectorises (a floating-point compare in a select keeps GCC from
   if-converting it under the default -ftrapping-math). */
PPD__FLOW_HOT static void ppd__flow_tanh_v(float *PPD_RESTRICT y, size_t n) {
    size_t i;
    for (i = 0; i < n; i++) {
        float x = y[i], a, k, r, p, t, q, sc;
        uint32_t ux, ua, uq, e, nan;
        memcpy(&ux, &x, sizeof ux);
        ua = ux & 0x7fffffffu;
        ua = ua < 0x41100000u ? ua : 0x41100000u;   /* min(|x|, 9) on the bits; NaN -> 9 */
        memcpy(&a, &ua, sizeof a);
        a = -2.0f * a;
        k = a * 1.44269504088896341f + 12582912.0f;   /* round(a / ln 2) */
        k = k - 12582912.0f;
        r = a - k * 0.693145751953125f;
        r = r - k * 1.428606765330187e-06f;
        p = 1.0f / 5040.0f;
        p = p * r + 1.0f / 720.0f;
        p = p * r + 1.0f / 120.0f;
        p = p * r + 1.0f / 24.0f;
        p = p * r + 1.0f / 6.0f;
        p = p * r + 0.5f;
        p = p * r + 1.0f;
        p = p * r + 1.0f;
        e = (uint32_t)((int32_t)k + 127) << 23;      /* 2^k, k in [-26, 0] */
        memcpy(&sc, &e, sizeof sc);
        t = p * sc;
        q = (1.0f - t) / (1.0f + t);                 /* >= 0 */
        memcpy(&uq, &q, sizeof uq);
        uq |= ux & 0x80000000u;                      /* odd: the sign of x */
        nan = 0u - (uint32_t)((ux & 0x7fffffffu) > 0x7f800000u);
        uq = (ux & nan) | (uq & ~nan);               /* NaN in, the same NaN out */
        memcpy(&y[i], &uq, sizeof uq);
    }
}
#undef PPD__FLOW_EXPNEG_POLY

/* tanh of one value: the vector loop on a single element, so a context
   column shared by all rows gets the same tanh as the per-row path. */
static float ppd__flow_tanh1(float x) {
    ppd__flow_tanh_v(&x, 1);
    return x;
}

/* softplus as torch (x for x > 20) */
static float ppd__flow_softplus(float x) {
    return x > 20.0f ? x : log1pf(expf(x));
}

/* ---- rational-quadratic spline (NSF) ----
   One feature's monotone spline (Gregory & Delbourgo 1982, as Durkan et al.
   2019 use it) on [-B, B], the identity outside. From the MADE's P = 3K - 1
   raw outputs a (stride `st`): widths w_k = mw + (1 - K mw) softmax(a_0..K-1),
   heights likewise from a_K..2K-1, both times 2B; interior knot derivatives
   d_k = md + softplus(a_2K-1+k), k = 1..K-1, and d_0 = d_K = 1 so the slope
   matches the identity tails. In bin k with xi = (x - x_k) / w_k, s = h_k / w_k:
     y  = y_k + h_k (s xi^2 + d_k xi(1-xi)) / (s + (d_k+1 + d_k - 2s) xi(1-xi))
     y' = s^2 (d_k+1 xi^2 + 2 s xi(1-xi) + d_k (1-xi)^2) / (denominator)^2.
   All in double (the knots are cumulative sums; float would shift them). */
#define PPD__RQS_MAXK 64
#define PPD__RQS_MINW 1e-3
#define PPD__RQS_MIND 1e-3

typedef struct ppd__rqs {
    int K;
    double xk[PPD__RQS_MAXK + 1], yk[PPD__RQS_MAXK + 1];
    double sw[PPD__RQS_MAXK], sh[PPD__RQS_MAXK];   /* softmax of the raw widths / heights */
    const float *a;                                /* the raw outputs (stride st): d_k on demand */
    size_t st;
} ppd__rqs;

/* softmax of n raw values a[q * st] into p */
static void ppd__rqs_softmax(const float *a, size_t st, int n, double *p) {
    double mx = (double)a[0], z = 0.0;
    int q;
    for (q = 1; q < n; q++) if ((double)a[(size_t)q * st] > mx) mx = (double)a[(size_t)q * st];
    for (q = 0; q < n; q++) { p[q] = exp((double)a[(size_t)q * st] - mx); z += p[q]; }
    for (q = 0; q < n; q++) p[q] /= z;
}

static double ppd__rqs_softplus(double x) { return x > 0.0 ? x + log1p(exp(-x)) : log1p(exp(x)); }

/* knots of the spline from its raw outputs */
static void ppd__rqs_knots(ppd__rqs *s, const float *a, size_t st, int K, double B) {
    double cw = 0.0, ch = 0.0, fw = 1.0 - K * PPD__RQS_MINW;
    int k;
    s->K = K;
    ppd__rqs_softmax(a, st, K, s->sw);
    ppd__rqs_softmax(a + (size_t)K * st, st, K, s->sh);
    s->xk[0] = s->yk[0] = -B;
    for (k = 1; k < K; k++) {
        cw += PPD__RQS_MINW + fw * s->sw[k - 1];
        ch += PPD__RQS_MINW + fw * s->sh[k - 1];
        s->xk[k] = -B + 2.0 * B * cw;
        s->yk[k] = -B + 2.0 * B * ch;
    }
    s->xk[K] = s->yk[K] = B;   /* exact ends: the tails join without a gap */
    s->a = a; s->st = st;
}

/* knot derivative d_k: only the two of the bin in use are ever needed */
static double ppd__rqs_d(const ppd__rqs *s, int k) {
    return k == 0 || k == s->K ? 1.0 : PPD__RQS_MIND + ppd__rqs_softplus((double)s->a[(size_t)(2 * s->K - 1 + k) * s->st]);
}

/* the bin k with v in [kn[k], kn[k+1]) (v inside [kn[0], kn[K])) */
static int ppd__rqs_bin(const double *kn, int K, double v) {
    int lo = 0, hi = K - 1;
    while (lo < hi) {
        int m = (lo + hi + 1) / 2;
        if (kn[m] <= v) lo = m; else hi = m - 1;
    }
    return lo;
}

/* y(x) and ld = log y'(x) (0 in the tails) */
static double ppd__rqs_fwd(const ppd__rqs *s, double x, double *ld) {
    int K = s->K, k;
    double w, h, sl, xi, t, den, num, d0, d1;
    if (!(x >= s->xk[0] && x < s->xk[K])) { *ld = 0.0; return x; }
    k = ppd__rqs_bin(s->xk, K, x);
    d0 = ppd__rqs_d(s, k); d1 = ppd__rqs_d(s, k + 1);
    w = s->xk[k + 1] - s->xk[k]; h = s->yk[k + 1] - s->yk[k]; sl = h / w;
    xi = (x - s->xk[k]) / w;
    t = xi * (1.0 - xi);
    den = sl + (d1 + d0 - 2.0 * sl) * t;
    num = sl * xi * xi + d0 * t;
    *ld = log(sl * sl * (d1 * xi * xi + 2.0 * sl * t + d0 * (1.0 - xi) * (1.0 - xi)) / (den * den));
    return s->yk[k] + h * num / den;
}

/* x(y), and ld = log y'(x) at the result. In the bin, y - y_k = D gives
   a xi^2 + b xi + c = 0 with a = h (s - d_k) + D e, b = h d_k - D e,
   c = -s D (e = d_k+1 + d_k - 2s); the root in [0, 1] is taken as
   2c / (-b - sqrt(b^2 - 4ac)), which has no cancellation (b - sqrt... would,
   when a is small). */
static double ppd__rqs_inv(const ppd__rqs *s, double y, double *ld) {
    int K = s->K, k;
    double w, h, sl, e, dy, a, b, c, disc, xi, dd, d0, d1;
    if (!(y >= s->yk[0] && y < s->yk[K])) { *ld = 0.0; return y; }
    k = ppd__rqs_bin(s->yk, K, y);
    d0 = ppd__rqs_d(s, k); d1 = ppd__rqs_d(s, k + 1);
    w = s->xk[k + 1] - s->xk[k]; h = s->yk[k + 1] - s->yk[k]; sl = h / w;
    e = d1 + d0 - 2.0 * sl;
    dy = y - s->yk[k];
    a = h * (sl - d0) + dy * e;
    b = h * d0 - dy * e;
    c = -sl * dy;
    disc = b * b - 4.0 * a * c;
    if (disc < 0.0) disc = 0.0;
    dd = -b - sqrt(disc);
    xi = dd != 0.0 ? 2.0 * c / dd : 0.0;
    if (xi < 0.0) xi = 0.0;
    if (xi > 1.0) xi = 1.0;
    {
        double t = xi * (1.0 - xi), den = sl + e * t;
        *ld = log(sl * sl * (d1 * xi * xi + 2.0 * sl * t + d0 * (1.0 - xi) * (1.0 - xi)) / (den * den));
    }
    return s->xk[k] + xi * w;
}

/* Backward of G = gy y(x) + gl log y'(x) for one feature: writes dG / da_q
   to ga[q * st] (q < 3K - 1) and returns dG / dx. The local variables of
   bin k (xi, s, d_k, d_k+1, y_k, h_k) are differentiated first, then
   chained through x_k = -B + 2B sum_{j<k} w~_j, w_k = 2B w~_k (heights
   alike), the softmaxes and the softplus. */
static double ppd__rqs_bwd(const float *a, size_t st, int K, double B, double x, double gy, double gl, float *ga) {
    ppd__rqs s;
    int k, q, P = 3 * K - 1;
    double w, h, sl, xi, t, e, num, den, R, N2, om, d0, d1;
    double nx, ns, ndk, dx_, ds_, n2x, n2s, n2dk, n2dk1;
    double Gxi, Gs, Gdk, Gdk1, Gh, Gy, Gw, Gx0, gw[PPD__RQS_MAXK], gh[PPD__RQS_MAXK], fw = 1.0 - K * PPD__RQS_MINW, m;
    for (q = 0; q < P; q++) ga[(size_t)q * st] = 0.0f;
    if (!(x >= -B && x < B)) return gy;   /* identity tail */
    ppd__rqs_knots(&s, a, st, K, B);
    k = ppd__rqs_bin(s.xk, K, x);
    d0 = ppd__rqs_d(&s, k); d1 = ppd__rqs_d(&s, k + 1);
    w = s.xk[k + 1] - s.xk[k]; h = s.yk[k + 1] - s.yk[k]; sl = h / w;
    xi = (x - s.xk[k]) / w; om = 1.0 - xi;
    t = xi * om;
    e = d1 + d0 - 2.0 * sl;
    num = sl * xi * xi + d0 * t;
    den = sl + e * t;
    R = num / den;
    N2 = d1 * xi * xi + 2.0 * sl * t + d0 * om * om;
    /* partials of num, den, N2 in xi, s, d_k, d_k+1 */
    nx = 2.0 * sl * xi + d0 * (1.0 - 2.0 * xi); ns = xi * xi; ndk = t;
    dx_ = e * (1.0 - 2.0 * xi); ds_ = 1.0 - 2.0 * t;        /* den_dk = den_dk1 = t */
    n2x = 2.0 * d1 * xi + 2.0 * sl * (1.0 - 2.0 * xi) - 2.0 * d0 * om;
    n2s = 2.0 * t; n2dk = om * om; n2dk1 = xi * xi;
    Gxi = gy * h * (nx - R * dx_) / den + gl * (n2x / N2 - 2.0 * dx_ / den);
    Gs = gy * h * (ns - R * ds_) / den + gl * (2.0 / sl + n2s / N2 - 2.0 * ds_ / den);
    Gdk = gy * h * (ndk - R * t) / den + gl * (n2dk / N2 - 2.0 * t / den);
    Gdk1 = gy * h * (-R * t) / den + gl * (n2dk1 / N2 - 2.0 * t / den);
    /* to the knots: xi = (x - x_k) / w, s = h / w */
    Gx0 = -Gxi / w;                       /* d / d x_k */
    Gw = (-xi * Gxi - sl * Gs) / w;       /* d / d w_k */
    Gh = gy * R + Gs / w;                 /* d / d h_k */
    Gy = gy;                              /* d / d y_k */
    /* to the normalised widths / heights w~_j (j < k through x_k, j = k through w_k) */
    for (q = 0; q < K; q++) {
        gw[q] = q < k ? 2.0 * B * Gx0 : (q == k ? 2.0 * B * Gw : 0.0);
        gh[q] = q < k ? 2.0 * B * Gy : (q == k ? 2.0 * B * Gh : 0.0);
    }
    /* softmax backward: da_j = p_j (g_j - sum_i p_i g_i), g = fw * gw~ */
    m = 0.0;
    for (q = 0; q < K; q++) m += s.sw[q] * gw[q];
    for (q = 0; q < K; q++) ga[(size_t)q * st] = (float)(fw * s.sw[q] * (gw[q] - m));
    m = 0.0;
    for (q = 0; q < K; q++) m += s.sh[q] * gh[q];
    for (q = 0; q < K; q++) ga[(size_t)(K + q) * st] = (float)(fw * s.sh[q] * (gh[q] - m));
    /* softplus' = sigmoid; d_0 and d_K are constants */
    if (k >= 1) {
        double r = (double)a[(size_t)(2 * K - 1 + k) * st];
        ga[(size_t)(2 * K - 1 + k) * st] += (float)(Gdk / (1.0 + exp(-r)));
    }
    if (k + 1 <= K - 1) {
        double r = (double)a[(size_t)(2 * K + k) * st];
        ga[(size_t)(2 * K + k) * st] += (float)(Gdk1 / (1.0 + exp(-r)));
    }
    return Gxi / w;
}

/* a*b + c: a fused multiply-add where the target has one (the vectoriser
   turns it into vfmadd), plain otherwise (never a slow libm fmaf call). */
#if defined(__FMA__)
#define PPD__FMA(a, b, c) fmaf((a), (b), (c))
#else
#define PPD__FMA(a, b, c) ((a) * (b) + (c))
#endif

/* Y[m][0..B) = bias[m] (+ add[m][..]) + sum_{k < len[m]} W[m][k] X[k][..], rows r0..r1.
   X, Y, add: row stride B. Four inputs per sweep over y (vectorised over b). */
PPD__FLOW_HOT static void ppd__flow_rows(const float *PPD_RESTRICT W, int K, const float *PPD_RESTRICT bias,
                           const int *len, int r0, int r1, const float *PPD_RESTRICT X,
                           const float *PPD_RESTRICT add, float *PPD_RESTRICT Y, int B) {
    int m, k, b;
    for (m = r0; m < r1; m++) {
        float *PPD_RESTRICT y = Y + (size_t)m * B;
        const float *w = W + (size_t)m * K;
        const float bm = bias[m];
        int lm = len[m];
        if (add) { const float *a = add + (size_t)m * B; for (b = 0; b < B; b++) y[b] = bm + a[b]; }
        else for (b = 0; b < B; b++) y[b] = bm;
        for (k = 0; k + 3 < lm; k += 4) {
            const float w0 = w[k], w1 = w[k + 1], w2 = w[k + 2], w3 = w[k + 3];
            const float *x0 = X + (size_t)k * B, *x1 = x0 + B, *x2 = x1 + B, *x3 = x2 + B;
            for (b = 0; b < B; b++)
                y[b] = PPD__FMA(w3, x3[b], PPD__FMA(w2, x2[b], PPD__FMA(w1, x1[b], PPD__FMA(w0, x0[b], y[b]))));
        }
        for (; k < lm; k++) {
            const float w0 = w[k];
            const float *x0 = X + (size_t)k * B;
            for (b = 0; b < B; b++) y[b] = PPD__FMA(w0, x0[b], y[b]);
        }
    }
}

/* dX[k][..] += sum_m W[m][k] dY[m][..] over unmasked (m, k). */
PPD__FLOW_HOT static void ppd__flow_rows_bwd_x(const float *PPD_RESTRICT W, int K, const int *len, int M,
                                 const float *PPD_RESTRICT dY, float *PPD_RESTRICT dX, int B) {
    int m, k, b;
    for (m = 0; m + 1 < M; m += 2) {
        const float *w0 = W + (size_t)m * K, *w1 = w0 + K;
        const float *d0 = dY + (size_t)m * B, *d1 = d0 + B;
        int l0 = len[m], l1 = len[m + 1], lmin = l0 < l1 ? l0 : l1;
        for (k = 0; k < lmin; k++) {
            float *PPD_RESTRICT x = dX + (size_t)k * B;
            const float a0 = w0[k], a1 = w1[k];
            for (b = 0; b < B; b++) x[b] = PPD__FMA(a1, d1[b], PPD__FMA(a0, d0[b], x[b]));
        }
        for (k = lmin; k < l0; k++) { float *x = dX + (size_t)k * B; for (b = 0; b < B; b++) x[b] += w0[k] * d0[b]; }
        for (k = lmin; k < l1; k++) { float *x = dX + (size_t)k * B; for (b = 0; b < B; b++) x[b] += w1[k] * d1[b]; }
    }
    for (; m < M; m++) {
        const float *w0 = W + (size_t)m * K, *d0 = dY + (size_t)m * B;
        for (k = 0; k < len[m]; k++) { float *x = dX + (size_t)k * B; for (b = 0; b < B; b++) x[b] += w0[k] * d0[b]; }
    }
}

/* sum_b a[b] c[b] in fixed lanes */
PPD__FLOW_HOT static float ppd__flow_dot(const float *PPD_RESTRICT a, const float *PPD_RESTRICT c, int B) {
    float acc[PPD__FLOW_LANES];
    int b, j;
    float s = 0.0f;
    for (j = 0; j < PPD__FLOW_LANES; j++) acc[j] = 0.0f;
    for (b = 0; b + PPD__FLOW_LANES <= B; b += PPD__FLOW_LANES)
        for (j = 0; j < PPD__FLOW_LANES; j++) acc[j] += a[b + j] * c[b + j];
    for (j = 0; b < B; b++, j++) acc[j] += a[b] * c[b];
    for (j = 0; j < PPD__FLOW_LANES; j++) s += acc[j];
    return s;
}

/* dW[m][k] += dY[m] . X[k] (unmasked), db[m] += sum dY[m]. */
PPD__FLOW_HOT static void ppd__flow_rows_bwd_w(int K, const int *len, int M, const float *PPD_RESTRICT dY,
                                 const float *PPD_RESTRICT X, float *PPD_RESTRICT dW,
                                 float *PPD_RESTRICT db, int B) {
    int m, k, b, j;
    for (m = 0; m < M; m++) {
        const float *d = dY + (size_t)m * B;
        float *g = dW + (size_t)m * K;
        float acc[4][PPD__FLOW_LANES];
        int lm = len[m];
        float s = 0.0f;
        for (b = 0; b < B; b++) s += d[b];
        db[m] += s;
        for (k = 0; k + 4 <= lm; k += 4) {
            const float *x0 = X + (size_t)k * B, *x1 = x0 + B, *x2 = x1 + B, *x3 = x2 + B;
            int q;
            for (j = 0; j < PPD__FLOW_LANES; j++) acc[0][j] = acc[1][j] = acc[2][j] = acc[3][j] = 0.0f;
            for (b = 0; b + PPD__FLOW_LANES <= B; b += PPD__FLOW_LANES)
                for (j = 0; j < PPD__FLOW_LANES; j++) {
                    float dv = d[b + j];
                    acc[0][j] = PPD__FMA(dv, x0[b + j], acc[0][j]);
                    acc[1][j] = PPD__FMA(dv, x1[b + j], acc[1][j]);
                    acc[2][j] = PPD__FMA(dv, x2[b + j], acc[2][j]);
                    acc[3][j] = PPD__FMA(dv, x3[b + j], acc[3][j]);
                }
            for (j = 0; b < B; b++, j++) {
                acc[0][j] += d[b] * x0[b]; acc[1][j] += d[b] * x1[b];
                acc[2][j] += d[b] * x2[b]; acc[3][j] += d[b] * x3[b];
            }
            for (q = 0; q < 4; q++) {
                float t = 0.0f;
                for (j = 0; j < PPD__FLOW_LANES; j++) t += acc[q][j];
                g[k + q] += t;
            }
        }
        for (; k < lm; k++) g[k] += ppd__flow_dot(d, X + (size_t)k * B, B);
    }
}

/* ---- prior support transform ---- */

#define PPD__FLOW_PEPS 1e-7

PPD_API const char *ppd_flow_kind_name(int kind) {
    static const char *const nm[PPD_FLOW_NKIND] = { "maf", "nsf" };
    return kind >= 0 && kind < PPD_FLOW_NKIND ? nm[kind] : NULL;
}

PPD_API const char *ppd_prior_kind_name(int kind) {
    static const char *const nm[PPD_PRIOR_NKIND] = { "unbounded", "box", "logbox", "positive", "gaussian" };
    return kind >= 0 && kind < PPD_PRIOR_NKIND ? nm[kind] : NULL;
}

/* theta in the support of family k on [lo, hi]? A float theta that rounds to
   the float nearest an edge counts as on it (data stored as float32 from a
   prior drawn in double) and is moved onto it. */
static int ppd__prior_in(int k, double lo, double hi, double *th) {
    if (!isfinite(*th)) return 0;
    if (k == PPD_PRIOR_BOX || k == PPD_PRIOR_LOGBOX) {
        if (*th < lo) { if ((float)*th >= (float)lo) *th = lo; else return 0; }
        if (*th > hi) { if ((float)*th <= (float)hi) *th = hi; else return 0; }
    } else if (k == PPD_PRIOR_POSITIVE && !(*th > 0.0)) return 0;
    return 1;
}

/* y = T_j(theta), lj = log|dy/dtheta|, dy = dy/dtheta, dlj = d lj / d theta
   (any output pointer but y may be NULL). Returns 0 outside the support. */
static int ppd__flow_tf(const ppd_flow *f, int j, double th, double *y, double *lj, double *dy, double *dlj) {
    int k = f->pk ? f->pk[j] : PPD_PRIOR_UNBOUNDED;
    double p, w, l, dp, yy;
    if (!ppd__prior_in(k, f->plo ? f->plo[j] : 0.0, f->phi ? f->phi[j] : 0.0, &th)) return 0;
    switch (k) {
    case PPD_PRIOR_BOX:
    case PPD_PRIOR_LOGBOX:
        if (k == PPD_PRIOR_BOX) { w = f->phi[j] - f->plo[j]; p = (th - f->plo[j]) / w; dp = 1.0 / w; }
        else {
            w = log(f->phi[j]) - log(f->plo[j]);
            p = (log(th) - log(f->plo[j])) / w;
            dp = 1.0 / (w * th);
        }
        if (p < PPD__FLOW_PEPS) p = PPD__FLOW_PEPS;
        if (p > 1.0 - PPD__FLOW_PEPS) p = 1.0 - PPD__FLOW_PEPS;
        yy = log(p) - log1p(-p);
        l = log(dp) - log(p) - log1p(-p);
        *y = yy;
        if (lj) *lj = l;
        if (dy) *dy = dp / (p * (1.0 - p));
        if (dlj) *dlj = dp * (2.0 * p - 1.0) / (p * (1.0 - p)) - (k == PPD_PRIOR_LOGBOX ? 1.0 / th : 0.0);
        return 1;
    case PPD_PRIOR_POSITIVE:
        if (!(th > 0.0)) return 0;
        *y = log(th);
        if (lj) *lj = -log(th);
        if (dy) *dy = 1.0 / th;
        if (dlj) *dlj = -1.0 / th;
        return 1;
    default:
        *y = th;
        if (lj) *lj = 0.0;
        if (dy) *dy = 1.0;
        if (dlj) *dlj = 0.0;
        return 1;
    }
}

/* theta = T_j^-1(y) as a float inside the support, and lj = log|dy/dtheta|
   there (from y, consistent with the forward map up to rounding). */
static float ppd__flow_tf_inv(const ppd_flow *f, int j, double y, double *lj) {
    int k = f->pk ? f->pk[j] : PPD_PRIOR_UNBOUNDED;
    double lp, l1p, w, th;
    float t;
    switch (k) {
    case PPD_PRIOR_BOX:
    case PPD_PRIOR_LOGBOX:
        /* log p = -softplus(-y), log(1-p) = -softplus(y), both stable */
        lp = -(y > 0 ? log1p(exp(-y)) : -y + log1p(exp(y)));
        l1p = -(y > 0 ? y + log1p(exp(-y)) : log1p(exp(y)));
        if (k == PPD_PRIOR_BOX) {
            w = f->phi[j] - f->plo[j];
            th = y > 0 ? f->phi[j] - w * exp(l1p) : f->plo[j] + w * exp(lp);
            if (lj) *lj = -log(w) - lp - l1p;
        } else {
            double a = log(f->plo[j]), b = log(f->phi[j]);
            w = b - a;
            th = exp(y > 0 ? b - w * exp(l1p) : a + w * exp(lp));
            if (lj) *lj = -log(w) - lp - l1p - log(th);
        }
        t = (float)th;
        /* float rounding must not step past the box */
        while ((double)t > f->phi[j]) t = nextafterf(t, -HUGE_VALF);
        while ((double)t < f->plo[j]) t = nextafterf(t, HUGE_VALF);
        return t;
    case PPD_PRIOR_POSITIVE:
        th = y > 88.0 ? 88.0 : y;
        t = (float)exp(th);
        if (!(t > 0.0f)) t = FLT_MIN;
        if (lj) *lj = -log((double)t);
        return t;
    default:
        if (lj) *lj = 0.0;
        return (float)y;
    }
}

/* PPD_ERR_OUT_OF_PRIOR naming the first parameter of row `row` outside the support */
static ppd_status ppd__flow_support_err(const ppd_flow *f, const float *th, int row, ppd_err *err, const char *fn) {
    int j;
    double y;
    for (j = 0; j < f->d; j++)
        if (!ppd__flow_tf(f, j, (double)th[j], &y, NULL, NULL, NULL)) break;
    if (j == f->d) j = 0;
    return ppd_err_set(err, PPD_ERR_OUT_OF_PRIOR, "%s: row %d: theta[%d] = %.9g is outside its %s prior support [%g, %g]",
                       fn, row, j, (double)th[j], ppd_prior_kind_name(f->pk[j]), f->plo[j], f->phi[j]);
}

PPD_API int ppd_flow_in_support(const ppd_flow *f, const float *theta) {
    int j;
    double y;
    if (!f || !theta) return 0;
    for (j = 0; j < f->d; j++) if (!ppd__flow_tf(f, j, (double)theta[j], &y, NULL, NULL, NULL)) return 0;
    return 1;
}

PPD_API ppd_status ppd_flow_to_unconstrained(const ppd_flow *f, int n, const float *theta, float *y,
                                             float *ljac, ppd_err *err) {
    int i, j;
    if (!f || !f->params || n < 0 || (n > 0 && (!theta || !y)))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_to_unconstrained: NULL argument or n = %d", n);
    for (i = 0; i < n; i++) {
        double s = 0.0;
        for (j = 0; j < f->d; j++) {
            double yy, l;
            if (!ppd__flow_tf(f, j, (double)theta[(size_t)i * f->d + j], &yy, &l, NULL, NULL))
                return ppd__flow_support_err(f, theta + (size_t)i * f->d, i, err, "flow");
            y[(size_t)i * f->d + j] = (float)yy;
            s += l;
        }
        if (ljac) ljac[i] = (float)s;
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_prior_resolve(int d, const int *kind, const double *lo, const double *hi, int n,
                                     const float *theta, int *kind_out, double *lo_out, double *hi_out, ppd_err *err) {
    int i, j;
    if (d < 1 || !kind_out || !lo_out || !hi_out || n < 0 || (n > 0 && !theta))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior: d = %d, n = %d, NULL output or theta", d, n);
    if ((lo == NULL) != (hi == NULL))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior: give both lo and hi or neither");
    for (j = 0; j < d; j++) {
        int k = kind ? kind[j] : (lo ? PPD_PRIOR_BOX : PPD_PRIOR_UNBOUNDED);
        double a = -HUGE_VAL, b = HUGE_VAL;
        if (k < 0 || k >= PPD_PRIOR_NKIND)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior: kind[%d] = %d, want 0..%d", j, k, PPD_PRIOR_NKIND - 1);
        if (k == PPD_PRIOR_BOX || k == PPD_PRIOR_LOGBOX) {
            if (!lo) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior: parameter %d is %s but no lo/hi are given", j, ppd_prior_kind_name(k));
            a = lo[j]; b = hi[j];
            if (!(isfinite(a) && isfinite(b) && a < b) || (k == PPD_PRIOR_LOGBOX && !(a > 0.0)))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior: parameter %d: %s [%g, %g] needs finite lo < hi%s", j,
                                   ppd_prior_kind_name(k), a, b, k == PPD_PRIOR_LOGBOX ? " and lo > 0" : "");
        } else if (k == PPD_PRIOR_POSITIVE) a = 0.0;
        kind_out[j] = k; lo_out[j] = a; hi_out[j] = b;
    }
    for (i = 0; i < n; i++) {
        const float *row = theta + (size_t)i * d;
        int fin = 1;
        for (j = 0; j < d; j++) fin &= isfinite(row[j]) != 0;
        if (!fin) continue;
        for (j = 0; j < d; j++) {
            double v = row[j];
            if (!ppd__prior_in(kind_out[j], lo_out[j], hi_out[j], &v))
                return ppd_err_set(err, PPD_ERR_OUT_OF_PRIOR,
                                   "prior: row %d: theta[%d] = %.9g lies outside the declared %s prior [%g, %g] "
                                   "(the prior must contain every simulated theta)", i, j, (double)row[j],
                                   ppd_prior_kind_name(kind_out[j]), lo_out[j], hi_out[j]);
        }
    }
    return PPD_OK;
}

static ppd_status ppd__flow_set_prior(ppd_flow *f, const ppd_flow_desc *desc, ppd_err *err) {
    int j;
    f->pk = (int *)ppd_calloc(&f->allocator, (size_t)f->d, sizeof(int));
    f->plo = (double *)ppd_calloc(&f->allocator, (size_t)f->d, sizeof(double));
    f->phi = (double *)ppd_calloc(&f->allocator, (size_t)f->d, sizeof(double));
    if (!f->pk || !f->plo || !f->phi) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: prior arrays");
    f->has_tf = 0;
    for (j = 0; j < f->d; j++) {
        int k = desc->prior_kind ? desc->prior_kind[j] : PPD_PRIOR_UNBOUNDED;
        double lo = -HUGE_VAL, hi = HUGE_VAL;
        if (k < 0 || k >= PPD_PRIOR_NKIND)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: prior_kind[%d] = %d, want 0..%d", j, k, PPD_PRIOR_NKIND - 1);
        if (k == PPD_PRIOR_BOX || k == PPD_PRIOR_LOGBOX) {
            if (!desc->prior_lo || !desc->prior_hi)
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: parameter %d has a %s prior but prior_lo/prior_hi are NULL", j, ppd_prior_kind_name(k));
            lo = desc->prior_lo[j]; hi = desc->prior_hi[j];
            if (!(isfinite(lo) && isfinite(hi) && lo < hi) || (k == PPD_PRIOR_LOGBOX && !(lo > 0.0)))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: parameter %d: %s prior [%g, %g] needs finite lo < hi%s", j,
                                   ppd_prior_kind_name(k), lo, hi, k == PPD_PRIOR_LOGBOX ? " and lo > 0" : "");
        } else if (k == PPD_PRIOR_POSITIVE) lo = 0.0;
        f->pk[j] = k; f->plo[j] = lo; f->phi[j] = hi;
        if (k != PPD_PRIOR_UNBOUNDED && k != PPD_PRIOR_GAUSSIAN) f->has_tf = 1;
    }
    return PPD_OK;
}

/* ---- construction ---- */

static int ppd__flow_degree(const ppd_flow *f, int k) {
    int D = f->d;
    if (f->paper_exact) {
        int mx = D - 1 > 1 ? D - 1 : 1, mn = D - 1 < 1 ? D - 1 : 1;
        return (k % mx) + mn;
    }
    return k % D;
}

static int ppd__flow_cmp_int(const void *a, const void *b) {
    int x = *(const int *)a, y = *(const int *)b;
    return (x > y) - (x < y);
}

/* Degrees, prefix lengths and offsets from (d, c, nt, h, nl, paper_exact). */
static ppd_status ppd__flow_layout(ppd_flow *f, ppd_err *err) {
    int D = f->d, H = f->h, k, g;
    size_t o = 0;
    f->deg = (int *)ppd_calloc(&f->allocator, (size_t)H, sizeof(int));
    f->len_in = (int *)ppd_calloc(&f->allocator, (size_t)H, sizeof(int));
    f->len_h = (int *)ppd_calloc(&f->allocator, (size_t)H, sizeof(int));
    f->len_out = (int *)ppd_calloc(&f->allocator, (size_t)f->npf * D, sizeof(int));
    f->grp = (int *)ppd_calloc(&f->allocator, (size_t)(D + 2), sizeof(int));
    if (!f->deg || !f->len_in || !f->len_h || !f->len_out || !f->grp)
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: layout arrays");
    for (k = 0; k < H; k++) f->deg[k] = ppd__flow_degree(f, k);
    qsort(f->deg, (size_t)H, sizeof(int), ppd__flow_cmp_int);
    /* grp[g] = first unit with degree >= g, g = 0..D+1 */
    for (g = 0; g <= D + 1; g++) {
        int c = 0;
        for (k = 0; k < H; k++) if (f->deg[k] < g) c++;
        f->grp[g] = c;
    }
    for (k = 0; k < H; k++) {
        f->len_in[k] = f->deg[k] < D ? f->deg[k] : D;   /* inputs j (degree j+1) with j+1 <= deg */
        f->len_h[k] = f->grp[f->deg[k] + 1];             /* units with degree <= deg */
    }
    /* output rows: MAF scales 0..D-1 then shifts D..2D-1; NSF feature-major
       (row i P + q), so one feature's P outputs are one row range */
    for (k = 0; k < f->npf * D; k++) f->len_out[k] = f->grp[(f->kind == PPD_FLOW_NSF ? k / f->npf : k % D) + 1]; /* degree < i+1 */
    f->off_wc = o; o += (size_t)H * f->c;
    f->off_bc = o; o += (size_t)H;
    f->off_w0 = o; o += (size_t)H * D;
    f->off_b0 = o; o += (size_t)H;
    f->off_wh = o; o += (size_t)f->nl * H * H;
    f->off_bh = o; o += (size_t)f->nl * H;
    f->off_wf = o; o += (size_t)f->npf * D * H;
    f->off_bf = o; o += (size_t)f->npf * D;
    f->block_size = o;
    f->n_params = o * (size_t)f->nt;
    return PPD_OK;
}

static ppd_status ppd__flow_alloc(ppd_flow *f, ppd_err *err) {
    f->params = (float *)ppd_calloc(&f->allocator, f->n_params, sizeof(float));
    f->grads = (float *)ppd_calloc(&f->allocator, f->n_params, sizeof(float));
    f->theta_mean = (float *)ppd_calloc(&f->allocator, (size_t)f->d, sizeof(float));
    f->theta_std = (float *)ppd_calloc(&f->allocator, (size_t)f->d, sizeof(float));
    f->ctx_mean = (float *)ppd_calloc(&f->allocator, (size_t)(f->c > 0 ? f->c : 1), sizeof(float));
    f->ctx_std = (float *)ppd_calloc(&f->allocator, (size_t)(f->c > 0 ? f->c : 1), sizeof(float));
    f->perm = (int *)ppd_calloc(&f->allocator, (size_t)f->nt * f->d, sizeof(int));
    f->team = (ppd__team *)ppd_calloc(&f->allocator, 2, sizeof(ppd__team));
    if (!f->params || !f->grads || !f->theta_mean || !f->theta_std || !f->ctx_mean || !f->ctx_std || !f->perm ||
        !f->team)
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: %lu parameters", (unsigned long)f->n_params);
    return PPD_OK;
}

static ppd_status ppd__flow_check_desc(const ppd_flow_desc *desc, ppd_err *err) {
    if (!desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: desc is NULL");
    if (desc->d < 1 || desc->d > 4096) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: d = %d, want 1..4096", desc->d);
    if (desc->c < 0 || desc->c > 1000000) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: c = %d, want >= 0", desc->c);
    if (desc->n_transforms < 0 || desc->n_transforms > 64)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: n_transforms = %d, want 0..64", desc->n_transforms);
    if (desc->n_hidden < 0 || desc->n_hidden > 65536)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: n_hidden = %d, want 0..65536", desc->n_hidden);
    if (desc->n_layers < -1 || desc->n_layers > 64)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: n_layers = %d, want -1..64", desc->n_layers);
    if (desc->kind < 0 || desc->kind >= PPD_FLOW_NKIND)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: kind = %d, want 0 (maf) or 1 (nsf)", desc->kind);
    if (desc->n_bins != 0 && (desc->n_bins < 2 || desc->n_bins > PPD__RQS_MAXK))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: n_bins = %d, want 0 (10) or 2..%d", desc->n_bins, PPD__RQS_MAXK);
    if (!(desc->tail_bound >= 0.0 && desc->tail_bound <= 1e3))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: tail_bound = %g, want 0 (3) or in (0, 1000]", desc->tail_bound);
    return PPD_OK;
}

static void ppd__flow_init_linear(float *w, float *bias, int M, int K, int fan_in, const int *len, ppd_rng *r) {
    float bound = fan_in > 0 ? 1.0f / sqrtf((float)fan_in) : 0.0f;
    int m, k;
    for (m = 0; m < M; m++)
        for (k = 0; k < K; k++) {
            float u = (2.0f * ppd_rng_uniform_f(r) - 1.0f) * bound;
            w[(size_t)m * K + k] = (len && k >= len[m]) ? 0.0f : u;
        }
    for (m = 0; m < M; m++) bias[m] = (2.0f * ppd_rng_uniform_f(r) - 1.0f) * bound;
}

PPD_API ppd_status ppd_flow_create(ppd_flow *f, const ppd_flow_desc *desc, ppd_err *err) {
    ppd_rng r;
    int t, l, j;
    ppd_status s;
    if (!f) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: f is NULL");
    memset(f, 0, sizeof *f);
    PPD__TRY(ppd__flow_check_desc(desc, err));
    f->allocator = desc->allocator;
    f->d = desc->d; f->c = desc->c;
    f->nt = desc->n_transforms ? desc->n_transforms : 3;
    f->h = desc->n_hidden ? desc->n_hidden : 80;
    f->nl = desc->n_layers == 0 ? 2 : (desc->n_layers < 0 ? 0 : desc->n_layers);
    f->paper_exact = desc->paper_exact ? 1 : 0;
    f->kind = desc->kind;
    f->nb = desc->kind == PPD_FLOW_NSF ? (desc->n_bins ? desc->n_bins : 10) : 0;
    f->tb = desc->kind == PPD_FLOW_NSF ? (desc->tail_bound != 0.0 ? desc->tail_bound : 5.0) : 0.0;
    f->npf = desc->kind == PPD_FLOW_NSF ? 3 * f->nb - 1 : 2;
    if ((s = ppd__flow_layout(f, err)) != PPD_OK || (s = ppd__flow_alloc(f, err)) != PPD_OK ||
        (s = ppd__flow_set_prior(f, desc, err)) != PPD_OK) {
        ppd_flow_destroy(f);
        return s;
    }
    ppd_rng_seed(&r, desc->seed, 0x464c4f57u /* "FLOW" */);
    for (t = 0; t < f->nt; t++) {
        float *p = f->params + (size_t)t * f->block_size;
        int H = f->h, D = f->d;
        ppd__flow_init_linear(p + f->off_wc, p + f->off_bc, H, f->c, f->c, NULL, &r);
        ppd__flow_init_linear(p + f->off_w0, p + f->off_b0, H, D, D, f->len_in, &r);
        for (l = 0; l < f->nl; l++)
            ppd__flow_init_linear(p + f->off_wh + (size_t)l * H * H, p + f->off_bh + (size_t)l * H, H, H, H, f->len_h, &r);
        ppd__flow_init_linear(p + f->off_wf, p + f->off_bf, f->npf * D, H, H, f->len_out, &r);
        for (j = 0; j < D; j++) f->perm[t * D + j] = j;
        ppd_rng_shuffle(&r, f->perm + (size_t)t * D, (size_t)D);
    }
    for (j = 0; j < f->d; j++) { f->theta_mean[j] = 0.0f; f->theta_std[j] = 1.0f; }
    for (j = 0; j < f->c; j++) { f->ctx_mean[j] = 0.0f; f->ctx_std[j] = 1.0f; }
    return PPD_OK;
}

PPD_API void ppd_flow_destroy(ppd_flow *f) {
    ppd_allocator a;
    if (!f) return;
    a = f->allocator;
    ppd_free(&a, f->params); ppd_free(&a, f->grads);
    ppd_free(&a, f->theta_mean); ppd_free(&a, f->theta_std);
    ppd_free(&a, f->ctx_mean); ppd_free(&a, f->ctx_std);
    ppd_free(&a, f->perm); ppd_free(&a, f->deg);
    ppd_free(&a, f->len_in); ppd_free(&a, f->len_h); ppd_free(&a, f->len_out); ppd_free(&a, f->grp);
    ppd_free(&a, f->pk); ppd_free(&a, f->plo); ppd_free(&a, f->phi);
    ppd_free(&a, f->team);
    memset(f, 0, sizeof *f);
}

PPD_API void ppd_flow_mask_counts(const ppd_flow *f, long *n_in, long *n_hidden, long *n_out) {
    long a = 0, b = 0, c = 0;
    int k;
    for (k = 0; k < f->h; k++) { a += f->len_in[k]; b += f->len_h[k]; }
    for (k = 0; k < f->npf * f->d; k++) c += f->len_out[k];
    if (n_in) *n_in = a;
    if (n_hidden) *n_hidden = b;
    if (n_out) *n_out = c;
}

static int ppd__flow_row_finite(const float *v, int n) {
    int j;
    for (j = 0; j < n; j++) if (!isfinite(v[j])) return 0;
    return 1;
}

static ppd_status ppd__flow_zstats(int n, int dim, const float *x, const float *x2, int dim2,
                                   float *mean, float *sd, double floor_sd, ppd_err *err, const char *what) {
    int i, j;
    long cnt = 0;
    double *acc = (double *)calloc((size_t)(2 * dim + 1), sizeof(double));
    if (!acc) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: z-score");
    for (i = 0; i < n; i++) {
        const float *row = x + (size_t)i * dim;
        if (!ppd__flow_row_finite(row, dim) || (x2 && !ppd__flow_row_finite(x2 + (size_t)i * dim2, dim2))) continue;
        cnt++;
        for (j = 0; j < dim; j++) acc[j] += (double)row[j];
    }
    if (cnt < 2) { free(acc); return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow: z-score of %s needs >= 2 finite rows, got %ld", what, cnt); }
    for (j = 0; j < dim; j++) acc[j] /= (double)cnt;
    for (i = 0; i < n; i++) {
        const float *row = x + (size_t)i * dim;
        if (!ppd__flow_row_finite(row, dim) || (x2 && !ppd__flow_row_finite(x2 + (size_t)i * dim2, dim2))) continue;
        for (j = 0; j < dim; j++) { double dv = (double)row[j] - acc[j]; acc[dim + j] += dv * dv; }
    }
    for (j = 0; j < dim; j++) {
        double s = sqrt(acc[dim + j] / (double)(cnt - 1));
        mean[j] = (float)acc[j];
        sd[j] = (float)(s < floor_sd ? floor_sd : s);
        if (sd[j] <= 0.0f) sd[j] = (float)floor_sd > 0.0f ? (float)floor_sd : 1e-30f;
    }
    free(acc);
    return PPD_OK;
}

PPD_API ppd_status ppd_flow_set_zscore(ppd_flow *f, int n, const float *theta, const float *ctx, ppd_err *err) {
    if (!f || !theta || n < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_set_zscore: need f, theta and n >= 2 (n = %d)", n);
    if (f->c > 0 && !ctx) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_set_zscore: ctx is NULL but c = %d", f->c);
    if (f->has_tf) {
        /* statistics of y = T(theta); non-finite rows stay non-finite (skipped) */
        float *y = (float *)ppd_malloc(&f->allocator, sizeof(float) * (size_t)n * f->d);
        int i, j;
        ppd_status s = PPD_OK;
        if (!y) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow_set_zscore: %d rows", n);
        for (i = 0; i < n && s == PPD_OK; i++) {
            const float *row = theta + (size_t)i * f->d;
            if (!ppd__flow_row_finite(row, f->d)) { for (j = 0; j < f->d; j++) y[(size_t)i * f->d + j] = row[j]; continue; }
            if (!ppd_flow_in_support(f, row)) s = ppd__flow_support_err(f, row, i, err, "flow_set_zscore");
            else s = ppd_flow_to_unconstrained(f, 1, row, y + (size_t)i * f->d, NULL, err);
        }
        if (s == PPD_OK) s = ppd__flow_zstats(n, f->d, y, f->c > 0 ? ctx : NULL, f->c, f->theta_mean, f->theta_std, 1e-14, err, "theta");
        ppd_free(&f->allocator, y);
        if (s != PPD_OK) return s;
    } else
    PPD__TRY(ppd__flow_zstats(n, f->d, theta, f->c > 0 ? ctx : NULL, f->c, f->theta_mean, f->theta_std, 1e-14, err, "theta"));
    if (f->c > 0) PPD__TRY(ppd__flow_zstats(n, f->c, ctx, theta, f->d, f->ctx_mean, f->ctx_std, 1e-7, err, "context"));
    return PPD_OK;
}

/* ---- workspace and passes ---- */

typedef struct ppd__flow_ws {
    int B;
    float *mem;
    float *c;        /* (C,B) standardised context */
    float *u;        /* (nt+1, D, B): u[t] is block t's input, u[nt] = z */
    float *g;        /* (nt, H, B) context tanh */
    float *h;        /* (nt, nl+1, H, B) */
    float *o;        /* (nt, npf D, B) MADE outputs */
    float *s;        /* (nt, D, B) MAF scales; NSF spline outputs before the permutation */
    float *ld;       /* (B) sum log scale */
    float *lj;       /* (B) log|dT/dtheta| of the prior transform (-inf outside) */
    float *du, *du2, *dh, *dh2, *dout, *dg;  /* backward scratch */
    float *dcm;      /* (C,B) room for dc */
    float *dc;       /* NULL, or dcm: the backward pass then adds d loss / d c (standardised) */
} ppd__flow_ws;

static ppd_status ppd__flow_ws_alloc(const ppd_flow *f, int B, ppd__flow_ws *w, ppd_err *err) {
    size_t D = (size_t)f->d, H = (size_t)f->h, C = (size_t)(f->c > 0 ? f->c : 1), T = (size_t)f->nt;
    size_t L1 = (size_t)f->nl + 1, n, o = 0;
    size_t P = (size_t)f->npf;
    n = (C + (T + 1) * D + T * H + T * L1 * H + T * P * D + T * D + 2 + 2 * D + 2 * H + P * D + H + C) * (size_t)B;
    memset(w, 0, sizeof *w);
    w->B = B;
    w->mem = (float *)ppd_calloc(&f->allocator, n, sizeof(float));
    if (!w->mem) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: workspace of %lu floats", (unsigned long)n);
    w->c = w->mem + o; o += C * B;
    w->u = w->mem + o; o += (T + 1) * D * B;
    w->g = w->mem + o; o += T * H * B;
    w->h = w->mem + o; o += T * L1 * H * B;
    w->o = w->mem + o; o += T * P * D * B;
    w->s = w->mem + o; o += T * D * B;
    w->ld = w->mem + o; o += (size_t)B;
    w->lj = w->mem + o; o += (size_t)B;
    w->du = w->mem + o; o += D * B;
    w->du2 = w->mem + o; o += D * B;
    w->dh = w->mem + o; o += H * B;
    w->dh2 = w->mem + o; o += H * B;
    w->dout = w->mem + o; o += P * D * B;
    w->dg = w->mem + o; o += H * B;
    w->dcm = w->mem + o; o += C * B;
    (void)o;
    return PPD_OK;
}

static void ppd__flow_ws_free(const ppd_flow *f, ppd__flow_ws *w) {
    ppd_free(&f->allocator, w->mem);
    w->mem = NULL;
}

/* Load rows [0,nb) of theta (row-major, stride d) z-scored into u[0] and the
   context into c (ctx_stride 0: one context for all rows). */
static void ppd__flow_load(const ppd_flow *f, ppd__flow_ws *w, int nb, const float *theta,
                           const float *ctx, int ctx_stride) {
    int D = f->d, C = f->c, B = w->B, i, j;
    for (i = 0; i < B; i++) w->lj[i] = 0.0f;
    for (j = 0; j < D; j++) {
        float mu = f->theta_mean[j], is = 1.0f / f->theta_std[j];
        float *u = w->u + (size_t)j * B;
        if (theta && f->has_tf) {
            /* y = T(theta); outside the support: lj = -inf, u = 0 (finite passes) */
            for (i = 0; i < nb; i++) {
                double y, l;
                if (ppd__flow_tf(f, j, (double)theta[(size_t)i * D + j], &y, &l, NULL, NULL)) {
                    u[i] = ((float)y - mu) * is;
                    w->lj[i] += (float)l;
                } else { u[i] = 0.0f; w->lj[i] = -HUGE_VALF; }
            }
        } else if (theta) for (i = 0; i < nb; i++) u[i] = (theta[(size_t)i * D + j] - mu) * is;
        for (i = nb; i < B; i++) u[i] = 0.0f;
    }
    for (j = 0; j < C; j++) {
        float mu = f->ctx_mean[j], is = 1.0f / f->ctx_std[j];
        float *c = w->c + (size_t)j * B;
        for (i = 0; i < nb; i++) c[i] = (ctx[(size_t)i * ctx_stride + j] - mu) * is;
        for (i = nb; i < B; i++) c[i] = 0.0f;
    }
}

/* Context layer of block t into w->g (all rows; B columns). */
static void ppd__flow_ctx_layer(const ppd_flow *f, ppd__flow_ws *w, int t, int shared) {
    const float *p = f->params + (size_t)t * f->block_size;
    int H = f->h, C = f->c, B = w->B, k, j, b;
    float *g = w->g + (size_t)t * H * B;
    if (shared) {   /* one context: compute a column, broadcast */
        for (k = 0; k < H; k++) {
            float a = p[f->off_bc + k];
            for (j = 0; j < C; j++) a += p[f->off_wc + (size_t)k * C + j] * w->c[(size_t)j * B];
            a = ppd__flow_tanh1(a);
            for (b = 0; b < B; b++) g[(size_t)k * B + b] = a;
        }
        return;
    }
    /* dense: every row uses all C inputs */
    for (k = 0; k < H; k++) {
        float *y = g + (size_t)k * B;
        const float *wr = p + f->off_wc + (size_t)k * C;
        float bk = p[f->off_bc + k];
        for (b = 0; b < B; b++) y[b] = bk;
        for (j = 0; j < C; j++) {
            const float wv = wr[j], *x = w->c + (size_t)j * B;
            for (b = 0; b < B; b++) y[b] += wv * x[b];
        }
    }
    ppd__flow_tanh_v(g, (size_t)H * B);
}

/* Forward (data -> noise) over the whole workspace; fills u, g, h, o, s, ld. */
static void ppd__flow_fwd(const ppd_flow *f, ppd__flow_ws *w, int shared_ctx) {
    int D = f->d, H = f->h, B = w->B, L1 = f->nl + 1, t, l, i, b;
    for (b = 0; b < B; b++) w->ld[b] = 0.0f;
    for (t = 0; t < f->nt; t++) {
        const float *p = f->params + (size_t)t * f->block_size;
        float *u = w->u + (size_t)t * D * B, *un = u + (size_t)D * B;
        float *g = w->g + (size_t)t * H * B;
        float *h = w->h + (size_t)t * L1 * H * B;
        float *o = w->o + (size_t)t * f->npf * D * B, *s = w->s + (size_t)t * D * B;
        const int *perm = f->perm + (size_t)t * D;
        ppd__flow_ctx_layer(f, w, t, shared_ctx);
        ppd__flow_rows(p + f->off_w0, D, p + f->off_b0, f->len_in, 0, H, u, f->c > 0 ? g : NULL, h, B);
        ppd__flow_tanh_v(h, (size_t)H * B);
        for (l = 0; l < f->nl; l++) {
            float *hi = h + (size_t)l * H * B, *ho = hi + (size_t)H * B;
            ppd__flow_rows(p + f->off_wh + (size_t)l * H * H, H, p + f->off_bh + (size_t)l * H, f->len_h, 0, H, hi, NULL, ho, B);
            ppd__flow_tanh_v(ho, (size_t)H * B);
        }
        ppd__flow_rows(p + f->off_wf, H, p + f->off_bf, f->len_out, 0, f->npf * D, h + (size_t)f->nl * H * B, NULL, o, B);
        if (f->kind == PPD_FLOW_NSF) {
            /* s <- spline outputs, then output k = s[perm[k]] */
            for (i = 0; i < D; i++) {
                const float *ui = u + (size_t)i * B, *ai = o + (size_t)i * f->npf * B;
                float *yi = s + (size_t)i * B;
                for (b = 0; b < B; b++) {
                    ppd__rqs sp;
                    double lj, x = (double)ui[b];
                    if (!(x >= -f->tb && x < f->tb)) { yi[b] = ui[b]; continue; }   /* identity tail */
                    ppd__rqs_knots(&sp, ai + b, (size_t)B, f->nb, f->tb);
                    yi[b] = (float)ppd__rqs_fwd(&sp, x, &lj);
                    w->ld[b] += (float)lj;
                }
            }
            for (i = 0; i < D; i++) memcpy(un + (size_t)i * B, s + (size_t)perm[i] * B, sizeof(float) * (size_t)B);
            continue;
        }
        for (i = 0; i < D; i++) {
            const float *raw = o + (size_t)i * B;
            float *si = s + (size_t)i * B;
            for (b = 0; b < B; b++) {
                float sc = ppd__flow_softplus(raw[b]) + 1e-3f;
                si[b] = sc;
                w->ld[b] += logf(sc);
            }
        }
        /* z_i = s_i u_i + t_i, then output k = z[perm[k]] */
        for (i = 0; i < D; i++) {
            int src = perm[i];
            const float *si = s + (size_t)src * B, *ui = u + (size_t)src * B, *sh = o + (size_t)(D + src) * B;
            float *dst = un + (size_t)i * B;
            for (b = 0; b < B; b++) dst[b] = si[b] * ui[b] + sh[b];
        }
    }
}

static double ppd__flow_logstd_sum(const ppd_flow *f) {
    double s = 0.0;
    int j;
    for (j = 0; j < f->d; j++) s += log((double)f->theta_std[j]);
    return s;
}

/* log q per row from a completed forward pass. */
static void ppd__flow_lp(const ppd_flow *f, const ppd__flow_ws *w, int nb, float *lp) {
    int D = f->d, B = w->B, i, j;
    const float *z = w->u + (size_t)f->nt * D * B;
    double c0 = -0.5 * D * log(2.0 * PPD__PI) - ppd__flow_logstd_sum(f);
    for (i = 0; i < nb; i++) {
        double q = 0.0;
        for (j = 0; j < D; j++) { double zz = z[(size_t)j * B + i]; q += zz * zz; }
        lp[i] = (float)(c0 - 0.5 * q + (double)w->ld[i] + (double)w->lj[i]);
    }
}

/* d c(C,B) += Wc^T dg(H,B) for block params p: the context's gradient
   through the block's context layer (joint training of an embedding net). */
static void ppd__flow_ctx_bwd(const ppd_flow *f, const float *p, const float *dg, float *dc, int B) {
    int H = f->h, C = f->c, k, j, b;
    for (k = 0; k < H; k++) {
        const float *wr = p + f->off_wc + (size_t)k * C, *dgk = dg + (size_t)k * B;
        for (j = 0; j < C; j++) {
            const float wv = wr[j];
            float *dcj = dc + (size_t)j * B;
            for (b = 0; b < B; b++) dcj[b] += wv * dgk[b];
        }
    }
}

/* Backward of loss = -sum_b wt[b] * log q_b. Accumulates parameter grads into
   g (if non-NULL) and leaves d loss / d u0 in w->du (feature-major). */
static void ppd__flow_bwd(const ppd_flow *f, ppd__flow_ws *w, const float *wt, float *grad, int shared_ctx) {
    int D = f->d, H = f->h, C = f->c, B = w->B, L1 = f->nl + 1, t, l, i, b;
    float *du = w->du, *dz = w->du2;
    const float *zf = w->u + (size_t)f->nt * D * B;
    for (i = 0; i < D; i++) for (b = 0; b < B; b++) du[(size_t)i * B + b] = wt[b] * zf[(size_t)i * B + b];
    for (t = f->nt - 1; t >= 0; t--) {
        const float *p = f->params + (size_t)t * f->block_size;
        float *gp = grad ? grad + (size_t)t * f->block_size : NULL;
        const float *u = w->u + (size_t)t * D * B;
        const float *g = w->g + (size_t)t * H * B;
        const float *h = w->h + (size_t)t * L1 * H * B;
        const float *o = w->o + (size_t)t * f->npf * D * B, *s = w->s + (size_t)t * D * B;
        const int *perm = f->perm + (size_t)t * D;
        float *dout = w->dout, *dh = w->dh, *dh2 = w->dh2;
        /* un-permute: d z[perm[k]] = d out[k] */
        for (i = 0; i < D; i++) memcpy(dz + (size_t)perm[i] * B, du + (size_t)i * B, sizeof(float) * (size_t)B);
        for (i = 0; f->kind == PPD_FLOW_NSF && i < D; i++) {
            /* loss = ... - wt log y'(u): gl = -wt */
            const float *ui = u + (size_t)i * B, *ai = o + (size_t)i * f->npf * B, *dzi = dz + (size_t)i * B;
            float *dai = dout + (size_t)i * f->npf * B, *dui = du + (size_t)i * B;
            for (b = 0; b < B; b++)
                dui[b] = (float)ppd__rqs_bwd(ai + b, (size_t)B, f->nb, f->tb, (double)ui[b], (double)dzi[b], -(double)wt[b], dai + b);
        }
        for (i = 0; f->kind != PPD_FLOW_NSF && i < D; i++) {
            const float *ui = u + (size_t)i * B, *si = s + (size_t)i * B, *raw = o + (size_t)i * B;
            float *dzi = dz + (size_t)i * B, *dsc = dout + (size_t)i * B, *dsh = dout + (size_t)(D + i) * B;
            float *dui = du + (size_t)i * B;
            for (b = 0; b < B; b++) {
                float dzb = dzi[b];
                float ds = dzb * ui[b] - wt[b] / si[b];
                float sg = 1.0f / (1.0f + expf(-raw[b]));
                dsh[b] = dzb;
                dsc[b] = ds * sg;
                dui[b] = dzb * si[b];   /* direct path; the MADE path is added below */
            }
        }
        /* output layer */
        memset(dh, 0, sizeof(float) * (size_t)H * B);
        if (gp) ppd__flow_rows_bwd_w(H, f->len_out, f->npf * D, dout, h + (size_t)f->nl * H * B, gp + f->off_wf, gp + f->off_bf, B);
        ppd__flow_rows_bwd_x(p + f->off_wf, H, f->len_out, f->npf * D, dout, dh, B);
        for (l = f->nl - 1; l >= 0; l--) {
            const float *hi = h + (size_t)l * H * B, *ho = hi + (size_t)H * B;
            size_t q, n = (size_t)H * B;
            for (q = 0; q < n; q++) dh[q] *= 1.0f - ho[q] * ho[q];
            memset(dh2, 0, sizeof(float) * n);
            if (gp) ppd__flow_rows_bwd_w(H, f->len_h, H, dh, hi, gp + f->off_wh + (size_t)l * H * H, gp + f->off_bh + (size_t)l * H, B);
            ppd__flow_rows_bwd_x(p + f->off_wh + (size_t)l * H * H, H, f->len_h, H, dh, dh2, B);
            { float *tmp = dh; dh = dh2; dh2 = tmp; }
        }
        {
            size_t q, n = (size_t)H * B;
            for (q = 0; q < n; q++) dh[q] *= 1.0f - h[q] * h[q];   /* d a0 */
            if (gp) ppd__flow_rows_bwd_w(D, f->len_in, H, dh, u, gp + f->off_w0, gp + f->off_b0, B);
            ppd__flow_rows_bwd_x(p + f->off_w0, D, f->len_in, H, dh, du, B);
            if ((gp || w->dc) && C > 0) {
                float *dg = w->dg;
                for (q = 0; q < n; q++) dg[q] = dh[q] * (1.0f - g[q] * g[q]);
                if (w->dc) ppd__flow_ctx_bwd(f, p, dg, w->dc, B);
                if (gp && shared_ctx) {
                    /* all columns of c equal: dW = (sum_b dg) c^T */
                    int k, j;
                    for (k = 0; k < H; k++) {
                        float sdg = 0.0f;
                        for (b = 0; b < B; b++) sdg += dg[(size_t)k * B + b];
                        gp[f->off_bc + k] += sdg;
                        for (j = 0; j < C; j++) gp[f->off_wc + (size_t)k * C + j] += sdg * w->c[(size_t)j * B];
                    }
                } else if (gp) {
                    int k;
                    for (k = 0; k < H; k++) {
                        int j;
                        const float *dgk = dg + (size_t)k * B;
                        float sdg = 0.0f;
                        for (b = 0; b < B; b++) sdg += dgk[b];
                        gp[f->off_bc + k] += sdg;
                        for (j = 0; j < C; j++) gp[f->off_wc + (size_t)k * C + j] += ppd__flow_dot(dgk, w->c + (size_t)j * B, B);
                    }
                }
            }
        }
    }
}

/* Degree-wise inverse of all blocks: w->u[nt] holds z; fills u[0..nt) and
   ld = sum log scale (the forward log-det), leaving h/g consistent. */
static void ppd__flow_inv(const ppd_flow *f, ppd__flow_ws *w, int shared_ctx) {
    int D = f->d, H = f->h, B = w->B, L1 = f->nl + 1, t, l, i, b, dg;
    int dmax = f->deg[H > 0 ? H - 1 : 0];
    for (b = 0; b < B; b++) w->ld[b] = 0.0f;
    for (t = f->nt - 1; t >= 0; t--) {
        const float *p = f->params + (size_t)t * f->block_size;
        float *u = w->u + (size_t)t * D * B, *un = u + (size_t)D * B;
        float *g = w->g + (size_t)t * H * B;
        float *h = w->h + (size_t)t * L1 * H * B;
        float *o = w->o + (size_t)t * f->npf * D * B, *s = w->s + (size_t)t * D * B;
        float *zb = w->du2;   /* z before the permutation */
        const int *perm = f->perm + (size_t)t * D;
        for (i = 0; i < D; i++) memcpy(zb + (size_t)perm[i] * B, un + (size_t)i * B, sizeof(float) * (size_t)B);
        ppd__flow_ctx_layer(f, w, t, shared_ctx);
        for (dg = 0; dg <= D; dg++) {
            /* 1. feature i = dg - 1 from units of degree < dg */
            if (dg >= 1 && f->kind == PPD_FLOW_NSF) {
                int fi = dg - 1, P = f->npf;
                const float *ai = o + (size_t)fi * P * B, *zi = zb + (size_t)fi * B;
                float *ui = u + (size_t)fi * B;
                ppd__flow_rows(p + f->off_wf, H, p + f->off_bf, f->len_out, fi * P, fi * P + P, h + (size_t)f->nl * H * B, NULL, o, B);
                for (b = 0; b < B; b++) {
                    ppd__rqs sp;
                    double lj, y = (double)zi[b];
                    if (!(y >= -f->tb && y < f->tb)) { ui[b] = zi[b]; continue; }   /* identity tail */
                    ppd__rqs_knots(&sp, ai + b, (size_t)B, f->nb, f->tb);
                    ui[b] = (float)ppd__rqs_inv(&sp, y, &lj);
                    w->ld[b] += (float)lj;
                }
            } else if (dg >= 1) {
                int fi = dg - 1;
                const float *hl = h + (size_t)f->nl * H * B;
                float *raw = o + (size_t)fi * B, *sh = o + (size_t)(D + fi) * B;
                float *ui = u + (size_t)fi * B, *si = s + (size_t)fi * B, *zi = zb + (size_t)fi * B;
                ppd__flow_rows(p + f->off_wf, H, p + f->off_bf, f->len_out, fi, fi + 1, hl, NULL, o, B);
                ppd__flow_rows(p + f->off_wf, H, p + f->off_bf, f->len_out, D + fi, D + fi + 1, hl, NULL, o, B);
                for (b = 0; b < B; b++) {
                    float sc = ppd__flow_softplus(raw[b]) + 1e-3f;
                    si[b] = sc;
                    ui[b] = (zi[b] - sh[b]) / sc;
                    w->ld[b] += logf(sc);
                }
            }
            /* 2. units of degree dg in every layer (they need inputs < dg+1... i.e. u_0..u_{dg-1}) */
            if (dg <= dmax && f->grp[dg + 1] > f->grp[dg]) {
                int r0 = f->grp[dg], r1 = f->grp[dg + 1];
                ppd__flow_rows(p + f->off_w0, D, p + f->off_b0, f->len_in, r0, r1, u, f->c > 0 ? g : NULL, h, B);
                ppd__flow_tanh_v(h + (size_t)r0 * B, (size_t)(r1 - r0) * B);
                for (l = 0; l < f->nl; l++) {
                    float *hi = h + (size_t)l * H * B, *ho = hi + (size_t)H * B;
                    ppd__flow_rows(p + f->off_wh + (size_t)l * H * H, H, p + f->off_bh + (size_t)l * H, f->len_h, r0, r1, hi, NULL, ho, B);
                    ppd__flow_tanh_v(ho + (size_t)r0 * B, (size_t)(r1 - r0) * B);
                }
            }
        }
    }
}

/* u[blk] -> theta rows out (nb, d) through T^-1; w->lj gets log|dT/dtheta|
   at each row (0 without a transform). */
static void ppd__flow_store(const ppd_flow *f, ppd__flow_ws *w, int nb, int blk, float *out) {
    int D = f->d, B = w->B, i, j;
    const float *u = w->u + (size_t)blk * D * B;
    for (i = 0; i < B; i++) w->lj[i] = 0.0f;
    for (j = 0; j < D; j++) {
        float mu = f->theta_mean[j], sd = f->theta_std[j];
        if (f->has_tf)
            for (i = 0; i < nb; i++) {
                double l;
                out[(size_t)i * D + j] = ppd__flow_tf_inv(f, j, (double)(u[(size_t)j * B + i] * sd + mu), &l);
                w->lj[i] += (float)l;
            }
        else for (i = 0; i < nb; i++) out[(size_t)i * D + j] = u[(size_t)j * B + i] * sd + mu;
    }
}

static ppd_status ppd__flow_check(const ppd_flow *f, int n, const void *a, const float *ctx, ppd_err *err, const char *fn) {
    if (!f || !f->params) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: flow is NULL or not created", fn);
    if (n < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: n = %d < 0", fn, n);
    if (n > 0 && !a) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: input array is NULL", fn);
    if (n > 0 && f->c > 0 && !ctx) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "%s: ctx is NULL but the flow has c = %d", fn, f->c);
    return PPD_OK;
}

/* NaN/Inf in an input would propagate silently into log q or samples. */
static ppd_status ppd__flow_check_finite(const float *p, size_t count, ppd_err *err, const char *fn, const char *what) {
    size_t i;
    if (!p) return PPD_OK;
    for (i = 0; i < count; i++)
        if (!isfinite(p[i]))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "%s: %s[%lu] = %g is not finite", fn, what,
                               (unsigned long)i, (double)p[i]);
    return PPD_OK;
}

/* nw workspaces of B rows, all allocated by the calling thread: a worker's
   malloc would come from a per-thread arena that glibc trims, i.e. fresh
   page faults on every call. */
static ppd_status ppd__flow_ws_many(const ppd_flow *f, int nw, int B, ppd__flow_ws **out, ppd_err *err) {
    int i;
    ppd__flow_ws *ws = (ppd__flow_ws *)ppd_calloc(&f->allocator, (size_t)nw, sizeof *ws);
    *out = ws;
    if (!ws) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: %d workspaces", nw);
    for (i = 0; i < nw; i++) PPD__TRY(ppd__flow_ws_alloc(f, B, &ws[i], err));
    return PPD_OK;
}

static void ppd__flow_ws_many_free(const ppd_flow *f, int nw, ppd__flow_ws *ws) {
    int i;
    if (!ws) return;
    for (i = 0; i < nw; i++) if (ws[i].mem) ppd__flow_ws_free(f, &ws[i]);
    ppd_free(&f->allocator, ws);
}

/* Threads for an inference call of nchunk chunks: up to nth, 1 or nth by
   the flow's measurements (slot: 0 log_prob, 1 sampling; ppd__team_size).
   An inference call is short (1,000 rows of log_prob are ~2 ms of one core),
   so when the other core is busy a team of 2 waits at the closing barrier
   for a thread that has not been scheduled, and is slower than 1; the team
   that runs faster here is used, the other re-measured now and then. */
static int ppd__flow_team(const ppd_flow *f, int slot, int nth, int nchunk) {
    if (nth > nchunk) nth = nchunk;
    if (nth <= 1 || !f->team) return 1;
    return ppd__team_size(&f->team[slot], nth);
}

static void ppd__flow_team_done(const ppd_flow *f, int slot, int team, int nchunk, double t0, double rows) {
    if (f->team && nchunk > 1) ppd__team_record(&f->team[slot], team, ppd__team_clock() - t0, rows, 0.0);
}

/* log q of rows [r0, r0 + nb) (nb <= w->B) through workspace w. */
static void ppd__flow_lp_chunk(const ppd_flow *f, ppd__flow_ws *w, int r0, int nb, const float *theta,
                               const float *ctx, int cstride, float *lp) {
    ppd__flow_load(f, w, nb, theta + (size_t)r0 * f->d, f->c > 0 ? ctx + (size_t)r0 * cstride : NULL, cstride);
    ppd__flow_fwd(f, w, cstride == 0);
    ppd__flow_lp(f, w, nb, lp + r0);
}

/* Every row is computed alone (the layers are element-wise over the rows of
   a chunk), so lp does not depend on the chunking or on the thread count. */
static ppd_status ppd__flow_lp_impl(const ppd_flow *f, int n, const float *theta, const float *ctx, int cstride,
                                    float *lp, int n_threads, ppd_err *err) {
    int nchunk = (n + PPD__FLOW_CHUNK - 1) / PPD__FLOW_CHUNK, ci, team;
    ppd__flow_ws *ws = NULL;
    ppd_status st;
    double t0;
    if (n == 0) return PPD_OK;
    team = ppd__flow_team(f, 0, n_threads, nchunk);
    st = ppd__flow_ws_many(f, team, PPD__FLOW_CHUNK, &ws, err);
    if (st == PPD_OK) {
        t0 = ppd__team_clock();
        /* dynamic: a thread on a busy core takes fewer chunks */
        PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1))
        for (ci = 0; ci < nchunk; ci++) {
            int r0 = ci * PPD__FLOW_CHUNK;
            ppd__flow_lp_chunk(f, &ws[PPD__GEMM_TID()], r0, PPD__MIN(PPD__FLOW_CHUNK, n - r0), theta, ctx, cstride, lp);
        }
        ppd__flow_team_done(f, 0, team, nchunk, t0, (double)n);
    }
    ppd__flow_ws_many_free(f, team, ws);
    return st;
}

PPD_API ppd_status ppd_flow_log_prob(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                     float *lp, int n_threads, ppd_err *err) {
    PPD__TRY(ppd__flow_check(f, n, theta, ctx, err, "flow_log_prob"));
    PPD__TRY(ppd__flow_check_finite(theta, (size_t)n * f->d, err, "flow_log_prob", "theta"));
    PPD__TRY(ppd__flow_check_finite(ctx, (size_t)n * f->c, err, "flow_log_prob", "ctx"));
    if (n > 0 && !lp) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_log_prob: lp is NULL");
    return ppd__flow_lp_impl(f, n, theta, ctx, f->c, lp, n_threads, err);
}

PPD_API ppd_status ppd_flow_log_prob1(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                      float *lp, int n_threads, ppd_err *err) {
    PPD__TRY(ppd__flow_check(f, n, theta, ctx, err, "flow_log_prob1"));
    PPD__TRY(ppd__flow_check_finite(theta, (size_t)n * f->d, err, "flow_log_prob1", "theta"));
    PPD__TRY(ppd__flow_check_finite(ctx, (size_t)f->c, err, "flow_log_prob1", "ctx"));
    if (n > 0 && !lp) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_log_prob1: lp is NULL");
    return ppd__flow_lp_impl(f, n, theta, ctx, 0, lp, n_threads, err);
}

/* theta -> z (inverse = 0) or z -> theta (inverse = 1), chunk by chunk, with
   log |det| of the direction taken. */
static ppd_status ppd__flow_map(const ppd_flow *f, int n, const float *in, const float *ctx, float *out,
                                float *logdet, int inverse, ppd_err *err) {
    const char *fn = inverse ? "flow_inverse" : "flow_forward";
    ppd__flow_ws w;
    int r0, i, j;
    double ls;
    PPD__TRY(ppd__flow_check(f, n, in, ctx, err, fn));
    PPD__TRY(ppd__flow_check_finite(in, (size_t)n * f->d, err, fn, inverse ? "z" : "theta"));
    if (inverse && n > 0 && !out) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_inverse: theta is NULL");
    PPD__TRY(ppd__flow_ws_alloc(f, PPD__FLOW_CHUNK, &w, err));
    ls = ppd__flow_logstd_sum(f);
    for (r0 = 0; r0 < n; r0 += PPD__FLOW_CHUNK) {
        int nb = PPD__MIN(PPD__FLOW_CHUNK, n - r0), D = f->d;
        float *zz = w.u + (size_t)f->nt * D * w.B;
        const float *cx = f->c > 0 ? ctx + (size_t)r0 * f->c : NULL;
        if (!inverse) {
            ppd__flow_load(f, &w, nb, in + (size_t)r0 * D, cx, f->c);
            ppd__flow_fwd(f, &w, 0);
            for (i = 0; i < nb; i++) {
                for (j = 0; j < D; j++) if (out) out[(size_t)(r0 + i) * D + j] = zz[(size_t)j * w.B + i];
                if (logdet) logdet[r0 + i] = (float)((double)w.ld[i] - ls + (double)w.lj[i]);
            }
            continue;
        }
        ppd__flow_load(f, &w, nb, NULL, cx, f->c);
        for (j = 0; j < D; j++) {
            for (i = 0; i < nb; i++) zz[(size_t)j * w.B + i] = in[(size_t)(r0 + i) * D + j];
            for (; i < w.B; i++) zz[(size_t)j * w.B + i] = 0.0f;
        }
        ppd__flow_inv(f, &w, 0);
        ppd__flow_store(f, &w, nb, 0, out + (size_t)r0 * D);
        if (logdet) for (i = 0; i < nb; i++) logdet[r0 + i] = (float)(ls - (double)w.ld[i] - (double)w.lj[i]);
    }
    ppd__flow_ws_free(f, &w);
    return PPD_OK;
}
PPD_API ppd_status ppd_flow_forward(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                    float *z, float *logdet, ppd_err *err) {
    return ppd__flow_map(f, n, theta, ctx, z, logdet, 0, err);
}
PPD_API ppd_status ppd_flow_inverse(const ppd_flow *f, int n, const float *z, const float *ctx,
                                    float *theta, float *logdet, ppd_err *err) {
    return ppd__flow_map(f, n, z, ctx, theta, logdet, 1, err);
}

static int ppd__flow_inside(const ppd_flow_support *sup, const float *th, int d) {
    int j;
    if (!sup) return 1;
    for (j = 0; j < d; j++) {
        if (!isfinite(th[j])) return 0;
        if (sup->lo && (double)th[j] < sup->lo[j]) return 0;
        if (sup->hi && (double)th[j] > sup->hi[j]) return 0;
    }
    if (sup->inside && !sup->inside(sup->user, th, d)) return 0;
    return 1;
}

#define PPD__FLOW_SROUND 64   /* at most 64 chunks (16,384 rows) per sampling round */

/* Rows of one sampling round: the rows still wanted over the acceptance seen
   so far (+5%, whole chunks, at most PPD__FLOW_SROUND chunks, and at most
   the first round's, which sizes the buffers). It depends on the counts only, never on the thread count, so neither do the samples nor
   the generator's state afterwards. */
static int ppd__flow_round_rows(int n, long acc, long drawn) {
    double want = (double)(n - acc), rows;
    int B = PPD__FLOW_CHUNK, ck;
    if (drawn > 0) want *= acc > 0 ? 1.05 * (double)drawn / (double)acc : 8.0;
    rows = want < (double)B * PPD__FLOW_SROUND ? want : (double)B * PPD__FLOW_SROUND;
    ck = (int)((rows + B - 1) / B);
    return (ck < 1 ? 1 : ck) * B;
}

/* Chunk k of a sampling round: z rows [kB, kB + B) -> theta rows and log q. */
static void ppd__flow_sample_chunk(const ppd_flow *f, ppd__flow_ws *w, const float *ctx, int k, const float *zbuf,
                                   float *tbuf, float *lbuf, double c0) {
    const int B = PPD__FLOW_CHUNK, D = f->d;
    float *zz = w->u + (size_t)f->nt * D * w->B;
    int i, q;
    ppd__flow_load(f, w, B, NULL, ctx, 0);
    for (q = 0; q < D; q++)
        for (i = 0; i < B; i++) zz[(size_t)q * B + i] = zbuf[((size_t)k * B + i) * D + q];
    ppd__flow_inv(f, w, 1);
    ppd__flow_store(f, w, B, 0, tbuf + (size_t)k * B * D);
    for (i = 0; i < B; i++) {
        double qq = 0.0;
        for (q = 0; q < D; q++) { double zv = zz[(size_t)q * B + i]; qq += zv * zv; }
        lbuf[(size_t)k * B + i] = (float)(c0 - 0.5 * qq + (double)w->ld[i] + (double)w->lj[i]);
    }
}

/* Rounds of many chunks, one parallel region each: the noise is drawn
   serially (the stream does not depend on the thread count), the chunks are
   inverted in parallel (each row alone, so the bits do not depend on the
   chunk or the thread), then accepted in draw order. */
PPD_API ppd_status ppd_flow_sample(const ppd_flow *f, const float *ctx, int n, ppd_rng *rng,
                                   const ppd_flow_support *sup, float *out, float *lp,
                                   ppd_flow_sample_info *info, int n_threads, ppd_err *err) {
    int D, nth, cap;
    long drawn = 0, acc = 0, budget;
    const int B = PPD__FLOW_CHUNK;
    float *zbuf = NULL, *tbuf = NULL, *lbuf = NULL;
    ppd__flow_ws *ws = NULL;
    double c0;
    ppd_status st = PPD_OK;
    PPD__TRY(ppd__flow_check(f, n, out, ctx, err, "flow_sample"));
    PPD__TRY(ppd__flow_check_finite(ctx, (size_t)f->c, err, "flow_sample", "ctx"));
    if (!rng) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_sample: rng is NULL");
    if (info) memset(info, 0, sizeof *info);
    if (n == 0) return PPD_OK;
    D = f->d;
    budget = sup && sup->max_draws > 0 ? sup->max_draws : 1000L * n + 100000L;
    cap = ppd__flow_round_rows(n, 0, 0);   /* the first round is the largest any round gets */
    nth = n_threads < 1 ? 1 : PPD__MIN(n_threads, cap / B);
    zbuf = (float *)ppd_malloc(&f->allocator, sizeof(float) * (size_t)cap * D);
    tbuf = (float *)ppd_malloc(&f->allocator, sizeof(float) * (size_t)cap * D);
    lbuf = (float *)ppd_malloc(&f->allocator, sizeof(float) * (size_t)cap);
    if (!zbuf || !tbuf || !lbuf) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow_sample: buffers"); goto done; }
    if ((st = ppd__flow_ws_many(f, nth, B, &ws, err)) != PPD_OK) goto done;
    c0 = -0.5 * D * log(2.0 * PPD__PI) - ppd__flow_logstd_sum(f);
    while (acc < n) {
        int rows, nck, team, i, j, k;
        double t0;
        if (drawn >= budget) {
            st = ppd_err_set(err, PPD_ERR_OUT_OF_PRIOR,
                             "flow_sample: %ld of %d samples accepted after %ld draws (acceptance %.3g): the posterior is mostly outside the prior support",
                             acc, n, drawn, drawn > 0 ? (double)acc / (double)drawn : 0.0);
            goto done;
        }
        rows = PPD__MIN(ppd__flow_round_rows(n, acc, drawn), cap);
        nck = rows / B;
        for (i = 0; i < rows * D; i++) zbuf[i] = (float)ppd_rng_normal(rng);
        team = ppd__flow_team(f, 1, nth, nck);
        t0 = ppd__team_clock();
        PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1))
        for (k = 0; k < nck; k++) ppd__flow_sample_chunk(f, &ws[PPD__GEMM_TID()], ctx, k, zbuf, tbuf, lbuf, c0);
        ppd__flow_team_done(f, 1, team, nck, t0, (double)rows);
        for (i = 0; i < rows && acc < n; i++) {
            const float *th = tbuf + (size_t)i * D;
            drawn++;
            if (!ppd__flow_inside(sup, th, D)) continue;
            for (j = 0; j < D; j++) out[(size_t)acc * D + j] = th[j];
            if (lp) lp[acc] = lbuf[i];
            acc++;
        }
    }
done:
    if (info) { info->drawn = drawn; info->accepted = acc; info->acceptance = drawn > 0 ? (double)acc / (double)drawn : 0.0; }
    ppd__flow_ws_many_free(f, nth, ws);
    ppd_free(&f->allocator, zbuf); ppd_free(&f->allocator, tbuf); ppd_free(&f->allocator, lbuf);
    return st;
}

PPD_API ppd_status ppd_flow_grad_theta(const ppd_flow *f, int n, const float *theta, const float *ctx,
                                       float *lp, float *dlp, ppd_err *err) {
    ppd__flow_ws w;
    float *wt;
    int r0, i, j;
    PPD__TRY(ppd__flow_check(f, n, theta, ctx, err, "flow_grad_theta"));
    PPD__TRY(ppd__flow_ws_alloc(f, PPD__FLOW_CHUNK, &w, err));
    wt = (float *)ppd_malloc(&f->allocator, sizeof(float) * PPD__FLOW_CHUNK);
    if (!wt) { ppd__flow_ws_free(f, &w); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow_grad_theta"); }
    for (i = 0; i < PPD__FLOW_CHUNK; i++) wt[i] = 1.0f;
    for (r0 = 0; r0 < n; r0 += PPD__FLOW_CHUNK) {
        int nb = PPD__MIN(PPD__FLOW_CHUNK, n - r0), D = f->d;
        ppd__flow_load(f, &w, nb, theta + (size_t)r0 * D, ctx, 0);
        ppd__flow_fwd(f, &w, 1);
        if (lp) ppd__flow_lp(f, &w, nb, lp + r0);
        ppd__flow_bwd(f, &w, wt, NULL, 1);
        if (dlp)
            for (j = 0; j < D; j++) {
                float is = 1.0f / f->theta_std[j];
                for (i = 0; i < nb; i++) {
                    float gy = -w.du[(size_t)j * w.B + i] * is;
                    double y, dy, dlj;
                    /* chain rule through T: d/dtheta = dy/dtheta d/dy + d log|T'| / dtheta */
                    if (f->has_tf) {
                        if (ppd__flow_tf(f, j, (double)theta[(size_t)(r0 + i) * D + j], &y, NULL, &dy, &dlj))
                            gy = (float)((double)gy * dy + dlj);
                        else gy = 0.0f;
                    }
                    dlp[(size_t)(r0 + i) * D + j] = gy;
                }
            }
    }
    ppd_free(&f->allocator, wt);
    ppd__flow_ws_free(f, &w);
    return PPD_OK;
}

/* Loss + grads for rows [0,n) (theta (n,d), ctx (n,c)) with per-thread
   workspaces; grads written to out_grad (zeroed here); partial sums over
   threads are added in thread order. */
typedef struct ppd__flow_tws {
    int nth, B;
    ppd__flow_ws *w;
    float *g;        /* (nth-1, n_params) extra grad buffers */
    float *wt;       /* (nth, B) */
    float *lp;       /* (nth, B) */
    ppd__team team;  /* threads that run the nth chunks (same bits for any) */
    float *dctx;     /* NULL, or (n,c): step_grad writes d loss / d ctx (raw units) */
} ppd__flow_tws;

static void ppd__flow_tws_free(const ppd_flow *f, ppd__flow_tws *tw) {
    int i;
    if (tw->w) for (i = 0; i < tw->nth; i++) if (tw->w[i].mem) ppd__flow_ws_free(f, &tw->w[i]);
    ppd_free(&f->allocator, tw->w); ppd_free(&f->allocator, tw->g);
    ppd_free(&f->allocator, tw->wt); ppd_free(&f->allocator, tw->lp);
    memset(tw, 0, sizeof *tw);
}

static ppd_status ppd__flow_tws_alloc(const ppd_flow *f, int nth, int B, ppd__flow_tws *tw, ppd_err *err) {
    int i;
    memset(tw, 0, sizeof *tw);
    tw->nth = nth; tw->B = B;
    tw->w = (ppd__flow_ws *)ppd_calloc(&f->allocator, (size_t)nth, sizeof(ppd__flow_ws));
    tw->g = nth > 1 ? (float *)ppd_calloc(&f->allocator, (size_t)(nth - 1) * f->n_params, sizeof(float)) : NULL;
    tw->wt = (float *)ppd_calloc(&f->allocator, (size_t)nth * B, sizeof(float));
    tw->lp = (float *)ppd_calloc(&f->allocator, (size_t)nth * B, sizeof(float));
    if (!tw->w || (nth > 1 && !tw->g) || !tw->wt || !tw->lp) { ppd__flow_tws_free(f, tw); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: training workspace"); }
    for (i = 0; i < nth; i++)
        if (ppd__flow_ws_alloc(f, B, &tw->w[i], err) != PPD_OK) { ppd__flow_tws_free(f, tw); return PPD_ERR_OUT_OF_MEMORY; }
    return PPD_OK;
}

/* d loss / d ctx of rows [0,nb) from w->dc: undo the context z-score. */
static void ppd__flow_dctx_store(const ppd_flow *f, const ppd__flow_ws *w, int nb, float *dctx) {
    int C = f->c, i, j;
    for (j = 0; j < C; j++) {
        float is = 1.0f / f->ctx_std[j];
        for (i = 0; i < nb; i++) dctx[(size_t)i * C + j] = w->dc[(size_t)j * w->B + i] * is;
    }
}

/* rows split in nth contiguous chunks of ceil(n/nth); n <= nth * B. Returns sum of log q. */
static double ppd__flow_step_grad(const ppd_flow *f, ppd__flow_tws *tw, int n, const float *theta, const float *ctx,
                                  float *grad, int need_grad) {
    int nth = tw->nth, per = (n + nth - 1) / nth, ti, team = ppd__team_size(&tw->team, nth);
    double tot = 0.0, t0 = ppd__team_clock();
    size_t P = f->n_params, q;
    if (need_grad) memset(grad, 0, sizeof(float) * P);
    /* Each chunk has its own workspace and gradient block, so the bits do
       not depend on which thread ran it: the team (1 or nth, whichever runs
       faster here, see ppd__team_size) and a dynamic schedule let a busy
       core hold nothing up. */
    PPD__OMP(omp parallel for num_threads(team) schedule(dynamic, 1))
    for (ti = 0; ti < nth; ti++) {
        int r0 = ti * per, nb = PPD__MIN(per, n - r0), b;
        ppd__flow_ws *w = &tw->w[ti];
        float *wt = tw->wt + (size_t)ti * tw->B, *lp = tw->lp + (size_t)ti * tw->B;
        float *g = ti == 0 ? grad : tw->g + (size_t)(ti - 1) * P;
        if (nb <= 0) { for (b = 0; b < tw->B; b++) lp[b] = 0.0f; continue; }
        if (need_grad && ti > 0) memset(g, 0, sizeof(float) * P);
        /* workspace width B >= nb; unused columns get zero weight */
        ppd__flow_load(f, w, nb, theta + (size_t)r0 * f->d, f->c > 0 ? ctx + (size_t)r0 * f->c : NULL, f->c);
        ppd__flow_fwd(f, w, 0);
        for (b = 0; b < tw->B; b++) { wt[b] = b < nb ? 1.0f / (float)n : 0.0f; lp[b] = 0.0f; }
        ppd__flow_lp(f, w, nb, lp);
        w->dc = tw->dctx && f->c > 0 ? w->dcm : NULL;
        if (w->dc) memset(w->dc, 0, sizeof(float) * (size_t)f->c * tw->B);
        if (need_grad) ppd__flow_bwd(f, w, wt, g, 0);
        if (w->dc) ppd__flow_dctx_store(f, w, nb, tw->dctx + (size_t)r0 * f->c);
        w->dc = NULL;
    }
    ppd__team_record(&tw->team, team, ppd__team_clock() - t0, (double)n, 0.0);
    for (ti = 0; ti < nth; ti++) {
        int b;
        for (b = 0; b < tw->B; b++) tot += (double)tw->lp[(size_t)ti * tw->B + b];
        if (need_grad && ti > 0) {
            const float *g = tw->g + (size_t)(ti - 1) * P;
            for (q = 0; q < P; q++) grad[q] += g[q];
        }
    }
    return tot;
}

PPD_API ppd_status ppd_flow_loss_grad(ppd_flow *f, int n, const float *theta, const float *ctx,
                                      float *loss, int n_threads, ppd_err *err) {
    ppd__flow_tws tw;
    int nth = n_threads < 1 ? 1 : n_threads, per;
    double tot;
    PPD__TRY(ppd__flow_check(f, n, theta, ctx, err, "flow_loss_grad"));
    if (n < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_loss_grad: n = %d, want >= 1", n);
    if (nth > n) nth = n;
    per = (n + nth - 1) / nth;
    PPD__TRY(ppd__flow_tws_alloc(f, nth, per, &tw, err));
    tot = ppd__flow_step_grad(f, &tw, n, theta, ctx, f->grads, 1);
    ppd__flow_tws_free(f, &tw);
    if (loss) *loss = (float)(-tot / n);
    return PPD_OK;
}

PPD_API ppd_status ppd_flow_loss_grad_ctx(ppd_flow *f, int n, const float *theta, const float *ctx,
                                          float *loss, float *dctx, int n_threads, ppd_err *err) {
    ppd__flow_tws tw;
    int nth = n_threads < 1 ? 1 : n_threads, per;
    double tot;
    PPD__TRY(ppd__flow_check(f, n, theta, ctx, err, "flow_loss_grad_ctx"));
    if (n < 1 || !dctx || f->c < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_loss_grad_ctx: n = %d (want >= 1), dctx NULL or a context-free flow", n);
    if (nth > n) nth = n;
    per = (n + nth - 1) / nth;
    PPD__TRY(ppd__flow_tws_alloc(f, nth, per, &tw, err));
    tw.dctx = dctx;
    tot = ppd__flow_step_grad(f, &tw, n, theta, ctx, f->grads, 1);
    ppd__flow_tws_free(f, &tw);
    if (loss) *loss = (float)(-tot / n);
    return PPD_OK;
}

/* ---- serialisation ---- */

PPD_API ppd_status ppd_flow_serialize(const ppd_flow *f, ppd_buf *b) {
    int32_t hdr[8];
    int i;
    if (!f || !b) return PPD_ERR_INVALID_ARG;
    hdr[0] = f->d; hdr[1] = f->c; hdr[2] = f->nt; hdr[3] = f->h; hdr[4] = f->nl; hdr[5] = f->paper_exact;
    /* a MAF is written as version 2 (hdr[6..7] zero, no tail bound), which
       older builds read; only a spline flow needs version 3 */
    hdr[6] = f->kind == PPD_FLOW_NSF ? f->kind : 0; hdr[7] = f->kind == PPD_FLOW_NSF ? f->nb : 0;
    ppd_buf_put(b, "FLOW", 4);
    ppd_buf_put_u32(b, f->kind == PPD_FLOW_NSF ? PPD__FLOW_VERSION : 2u);
    for (i = 0; i < 8; i++) ppd_buf_put_i32(b, hdr[i]);
    if (f->kind == PPD_FLOW_NSF) ppd_buf_put_f64(b, f->tb);   /* v3: NSF tail bound */
    for (i = 0; i < f->d; i++) {   /* v2: prior transform */
        ppd_buf_put_i32(b, f->pk[i]); ppd_buf_put_f64(b, f->plo[i]); ppd_buf_put_f64(b, f->phi[i]);
    }
    ppd_buf_put_f32s(b, f->theta_mean, (size_t)f->d);
    ppd_buf_put_f32s(b, f->theta_std, (size_t)f->d);
    ppd_buf_put_f32s(b, f->ctx_mean, (size_t)f->c);
    ppd_buf_put_f32s(b, f->ctx_std, (size_t)f->c);
    for (i = 0; i < f->nt * f->d; i++) ppd_buf_put_i32(b, f->perm[i]);
    ppd_buf_put_u64(b, (uint64_t)f->n_params);
    return ppd_buf_put_f32s(b, f->params, f->n_params);
}

PPD_API ppd_status ppd_flow_deserialize(ppd_flow *f, ppd_rd *r, const ppd_allocator *a, ppd_err *err) {
    char tag[4];
    uint32_t ver;
    int32_t hdr[8];
    uint64_t np;
    int i;
    ppd_flow_desc d;
    ppd_status s;
    if (!f || !r) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_deserialize: NULL argument");
    memset(f, 0, sizeof *f);
    PPD__TRY(ppd_rd_get(r, tag, 4, "flow tag"));
    if (memcmp(tag, "FLOW", 4)) return ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: tag is not FLOW");
    PPD__TRY(ppd_rd_u32(r, &ver, "flow version"));
    if (ver > PPD__FLOW_VERSION) return ppd_err_set(err, PPD_ERR_VERSION, "flow_deserialize: version %u, this build reads <= %u", ver, PPD__FLOW_VERSION);
    for (i = 0; i < 8; i++) PPD__TRY(ppd_rd_i32(r, &hdr[i], "flow header"));
    memset(&d, 0, sizeof d);
    d.d = hdr[0]; d.c = hdr[1]; d.n_transforms = hdr[2]; d.n_hidden = hdr[3];
    d.n_layers = hdr[4] == 0 ? -1 : hdr[4]; d.paper_exact = hdr[5];
    if (ver >= 3u) {   /* before version 3 every flow was a MAF (hdr[6..7] were 0) */
        d.kind = hdr[6]; d.n_bins = hdr[7];
        PPD__TRY(ppd_rd_f64(r, &d.tail_bound, "flow tail bound"));
        if (d.kind == PPD_FLOW_NSF && (d.n_bins < 2 || !(d.tail_bound > 0.0)))
            return ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: NSF with %d bins, tail bound %g", d.n_bins, d.tail_bound);
    }
    if (a) d.allocator = *a;
    if (d.n_transforms < 1 || d.n_hidden < 1) return ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: bad header");
    if ((s = ppd__flow_check_desc(&d, err)) != PPD_OK) return PPD_ERR_FORMAT;
    {   /* The sizes come from the file: check that the z-scores, permutations
           and weights they imply are really there before allocating, or a few
           corrupt bytes could ask for gigabytes (found by the model fuzzer). */
        double H = d.n_hidden, D = d.d, C = d.c, nl = hdr[4] > 0 ? hdr[4] : 0, nt = d.n_transforms;
        double P = d.kind == PPD_FLOW_NSF ? 3.0 * d.n_bins - 1.0 : 2.0;
        double need = 4.0 * (2.0 * D + 2.0 * C + nt * D
                             + nt * (H * C + 2.0 * H + H * D + nl * H * H + nl * H + P * D * H + P * D));
        if (ver >= 2u) need += 20.0 * D;
        if (need > (double)(r->len - r->pos))
            return ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: the header implies %.0f bytes of weights, only %lu remain",
                               need, (unsigned long)(r->len - r->pos));
    }
    if (ver >= 2u) {
        /* prior transform; version-1 files have none (identity, as they were trained) */
        int *pk = (int *)ppd_calloc(&d.allocator, (size_t)d.d, sizeof(int));
        double *lo = (double *)ppd_calloc(&d.allocator, (size_t)d.d, sizeof(double));
        double *hi = (double *)ppd_calloc(&d.allocator, (size_t)d.d, sizeof(double));
        s = pk && lo && hi ? PPD_OK : ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow_deserialize: prior");
        for (i = 0; s == PPD_OK && i < d.d; i++) {
            int32_t k = 0;
            s = ppd_rd_i32(r, &k, "prior kind");
            if (s == PPD_OK) s = ppd_rd_f64(r, &lo[i], "prior lo");
            if (s == PPD_OK) s = ppd_rd_f64(r, &hi[i], "prior hi");
            pk[i] = k;
        }
        d.prior_kind = pk; d.prior_lo = lo; d.prior_hi = hi;
        if (s == PPD_OK && (s = ppd_flow_create(f, &d, err)) != PPD_OK)
            s = ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: bad prior transform (%s)", err ? err->msg : "");
        ppd_free(&d.allocator, pk); ppd_free(&d.allocator, lo); ppd_free(&d.allocator, hi);
        if (s != PPD_OK) return s;
    } else PPD__TRY(ppd_flow_create(f, &d, err));
    s = ppd_rd_f32s(r, f->theta_mean, (size_t)f->d, "theta mean");
    if (s == PPD_OK) s = ppd_rd_f32s(r, f->theta_std, (size_t)f->d, "theta std");
    if (s == PPD_OK) s = ppd_rd_f32s(r, f->ctx_mean, (size_t)f->c, "context mean");
    if (s == PPD_OK) s = ppd_rd_f32s(r, f->ctx_std, (size_t)f->c, "context std");
    for (i = 0; s == PPD_OK && i < f->nt * f->d; i++) {
        int32_t v;
        s = ppd_rd_i32(r, &v, "permutation");
        if (s == PPD_OK && (v < 0 || v >= f->d)) s = ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: permutation entry %d = %d out of range", i, (int)v);
        if (s == PPD_OK) f->perm[i] = v;
    }
    if (s == PPD_OK) s = ppd_rd_u64(r, &np, "parameter count");
    if (s == PPD_OK && np != (uint64_t)f->n_params)
        s = ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: %lu parameters, config implies %lu", (unsigned long)np, (unsigned long)f->n_params);
    if (s == PPD_OK) s = ppd_rd_f32s(r, f->params, f->n_params, "flow weights");
    for (i = 0; s == PPD_OK && i < f->d; i++)
        if (!(f->theta_std[i] > 0.0f)) s = ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: theta std[%d] not positive", i);
    for (i = 0; s == PPD_OK && i < f->c; i++)
        if (!(f->ctx_std[i] > 0.0f)) s = ppd_err_set(err, PPD_ERR_FORMAT, "flow_deserialize: context std[%d] not positive", i);
    if (s != PPD_OK) {
        if (err && err->status == PPD_OK) ppd_err_set(err, s, "flow_deserialize: truncated");
        ppd_flow_destroy(f);
    }
    return s;
}

/* ---- training ---- */

static void ppd__flow_train_defaults(ppd_flow_train_desc *d) {
    if (d->lr == 0.0f) d->lr = 5e-4f;
    if (d->batch <= 0) d->batch = 128;
    if (d->val_frac == 0.0f) d->val_frac = 0.1f;
    if (d->patience <= 0) d->patience = 20;
    if (d->max_epochs <= 0) d->max_epochs = 100000;
    if (d->clip == 0.0f) d->clip = 5.0f;
    if (d->n_threads <= 0) d->n_threads = 1;
}

PPD_API void ppd_flow_trainer_destroy(ppd_flow_trainer *tr) {
    ppd_allocator a;
    if (!tr || !tr->flow) { if (tr) memset(tr, 0, sizeof *tr); return; }
    a = tr->flow->allocator;
    if (tr->ws) { ppd__flow_tws_free(tr->flow, (ppd__flow_tws *)tr->ws); ppd_free(&a, tr->ws); }
    ppd_free(&a, tr->idx); ppd_free(&a, tr->m); ppd_free(&a, tr->v); ppd_free(&a, tr->best);
    ppd_free(&a, tr->bth); ppd_free(&a, tr->bcx); ppd_free(&a, tr->vth); ppd_free(&a, tr->vcx);
    memset(tr, 0, sizeof *tr);
}

static void ppd__flow_gather(const ppd_flow_trainer *tr, const int *rows, int n, float *th, float *cx) {
    int i, D = tr->flow->d, C = tr->flow->c;
    for (i = 0; i < n; i++) {
        memcpy(th + (size_t)i * D, tr->theta + (size_t)rows[i] * D, sizeof(float) * (size_t)D);
        if (C > 0) memcpy(cx + (size_t)i * C, tr->ctx + (size_t)rows[i] * C, sizeof(float) * (size_t)C);
    }
}

PPD_API ppd_status ppd_flow_trainer_create(ppd_flow_trainer *tr, ppd_flow *f, const ppd_flow_train_desc *desc,
                                         int n, const float *theta, const float *ctx, ppd_err *err) {
    ppd_flow_train_desc d;
    const ppd_allocator *a;
    int i, bsz, nth, per;
    ppd_status s;
    if (!tr) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_trainer_create: tr is NULL");
    memset(tr, 0, sizeof *tr);
    PPD__TRY(ppd__flow_check(f, n, theta, ctx, err, "flow_trainer_create"));
    if (n < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_trainer_create: n = %d rows, need >= 2", n);
    for (i = 0; f->has_tf && i < n; i++)
        if (ppd__flow_row_finite(theta + (size_t)i * f->d, f->d) && !ppd_flow_in_support(f, theta + (size_t)i * f->d))
            return ppd__flow_support_err(f, theta + (size_t)i * f->d, i, err, "flow_trainer_create");
    memset(&d, 0, sizeof d);
    if (desc) d = *desc;
    ppd__flow_train_defaults(&d);
    if (!(d.lr > 0.0f) || !(d.val_frac >= 0.0f && d.val_frac < 1.0f))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_trainer_create: lr = %g (want > 0), val_frac = %g (want [0,1))", (double)d.lr, (double)d.val_frac);
    for (i = 0; i < n; i++)
        if (!ppd__flow_row_finite(theta + (size_t)i * f->d, f->d) || (f->c > 0 && !ppd__flow_row_finite(ctx + (size_t)i * f->c, f->c)))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "flow_trainer_create: row %d has a non-finite value (drop such rows first)", i);
    a = &f->allocator;
    tr->d = d; tr->flow = f; tr->theta = theta; tr->ctx = ctx; tr->n = n;
    tr->n_val = (int)((double)n * (double)d.val_frac);
    if (tr->n_val >= n) tr->n_val = n - 1;
    tr->n_train = n - tr->n_val;
    bsz = d.batch < tr->n_train ? d.batch : tr->n_train;
    tr->d.batch = bsz;
    nth = d.n_threads > bsz ? bsz : d.n_threads;
    tr->d.n_threads = nth;
    per = (bsz + nth - 1) / nth;
    tr->idx = (int *)ppd_malloc(a, sizeof(int) * (size_t)n);
    tr->m = (float *)ppd_calloc(a, f->n_params, sizeof(float));
    tr->v = (float *)ppd_calloc(a, f->n_params, sizeof(float));
    tr->best = (float *)ppd_malloc(a, sizeof(float) * f->n_params);
    tr->bth = (float *)ppd_malloc(a, sizeof(float) * (size_t)bsz * f->d);
    tr->bcx = (float *)ppd_malloc(a, sizeof(float) * (size_t)bsz * (f->c > 0 ? f->c : 1));
    tr->vth = (float *)ppd_malloc(a, sizeof(float) * (size_t)(tr->n_val > 0 ? tr->n_val : 1) * f->d);
    tr->vcx = (float *)ppd_malloc(a, sizeof(float) * (size_t)(tr->n_val > 0 ? tr->n_val : 1) * (f->c > 0 ? f->c : 1));
    tr->ws = ppd_calloc(a, 1, sizeof(ppd__flow_tws));
    if (!tr->idx || !tr->m || !tr->v || !tr->best || !tr->bth || !tr->bcx || !tr->vth || !tr->vcx || !tr->ws) {
        ppd_flow_trainer_destroy(tr);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow_trainer_create: buffers for %d rows", n);
    }
    if ((s = ppd__flow_tws_alloc(f, nth, per, (ppd__flow_tws *)tr->ws, err)) != PPD_OK) {
        ppd_free(a, tr->ws); tr->ws = NULL; ppd_flow_trainer_destroy(tr); return s;
    }
    {   /* torch's Adam (betas 0.9 / 0.999, eps 1e-8), lr per epoch */
        ppd_adam_desc ad;
        memset(&ad, 0, sizeof ad);
        ad.lr = d.lr;
        if ((s = ppd_adam_init(&tr->adam, &ad, f->n_params, tr->m, tr->v)) != PPD_OK) {
            s = ppd_err_set(err, s, "flow_trainer_create: %s", tr->adam.err.msg);
            ppd_flow_trainer_destroy(tr);
            return s;
        }
    }
    ppd_rng_seed(&tr->rng, d.seed, 0x5452u /* "TR" */);
    for (i = 0; i < n; i++) tr->idx[i] = i;
    ppd_rng_shuffle(&tr->rng, tr->idx, (size_t)n);   /* split: sbi's permutation rule */
    ppd__flow_gather(tr, tr->idx + tr->n_train, tr->n_val, tr->vth, tr->vcx);
    if (!d.keep_zscore) {
        /* statistics from the training split only */
        float *th = (float *)ppd_malloc(a, sizeof(float) * (size_t)tr->n_train * f->d);
        float *cx = (float *)ppd_malloc(a, sizeof(float) * (size_t)tr->n_train * (f->c > 0 ? f->c : 1));
        if (!th || !cx) { ppd_free(a, th); ppd_free(a, cx); ppd_flow_trainer_destroy(tr); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow_trainer_create: z-score"); }
        ppd__flow_gather(tr, tr->idx, tr->n_train, th, cx);
        s = tr->n_train >= 2 ? ppd_flow_set_zscore(f, tr->n_train, th, f->c > 0 ? cx : NULL, err) : PPD_OK;
        ppd_free(a, th); ppd_free(a, cx);
        if (s != PPD_OK) { ppd_flow_trainer_destroy(tr); return s; }
    }
    memcpy(tr->best, f->params, sizeof(float) * f->n_params);
    tr->best_val = -HUGE_VAL;
    tr->best_epoch = -1;
    return PPD_OK;
}

/* sum of squares in 8 fixed double lanes (vectorisable, order fixed) */
PPD__FLOW_HOT static double ppd__flow_sumsq(const float *PPD_RESTRICT g, size_t P) {
    double acc[8] = { 0, 0, 0, 0, 0, 0, 0, 0 }, s = 0.0;
    size_t i, j;
    for (i = 0; i + 8 <= P; i += 8)
        for (j = 0; j < 8; j++) acc[j] += (double)g[i + j] * (double)g[i + j];
    for (j = 0; i < P; i++, j++) acc[j] += (double)g[i] * (double)g[i];
    for (j = 0; j < 8; j++) s += acc[j];
    return s;
}

static double ppd__flow_val(ppd_flow_trainer *tr, ppd_err *err, ppd_status *st) {
    ppd_flow *f = tr->flow;
    float *lp;
    double s = 0.0;
    int i;
    *st = PPD_OK;
    if (tr->n_val == 0) return tr->last_train;
    lp = (float *)ppd_malloc(&f->allocator, sizeof(float) * (size_t)tr->n_val);
    if (!lp) { *st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "flow: validation buffer"); return 0.0; }
    *st = ppd_flow_log_prob(f, tr->n_val, tr->vth, f->c > 0 ? tr->vcx : NULL, lp, tr->d.n_threads, err);
    for (i = 0; i < tr->n_val; i++) s += (double)lp[i];
    ppd_free(&f->allocator, lp);
    return s / tr->n_val;
}

PPD_API ppd_status ppd_flow_trainer_epoch(ppd_flow_trainer *tr, ppd_err *err) {
    ppd_flow *f;
    int steps, st, bsz;
    float lr;
    double tot = 0.0, val;
    ppd_status s;
    if (!tr || !tr->flow || !tr->ws) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_trainer_epoch: trainer not initialised");
    if (tr->done) return PPD_OK;
    f = tr->flow;
    bsz = tr->d.batch;
    ppd_rng_shuffle(&tr->rng, tr->idx, (size_t)tr->n_train);
    steps = tr->n_train / bsz;
    lr = tr->d.lr;
    if (tr->d.lr_cosine)
        lr = (float)((double)tr->d.lr * (0.01 + 0.99 * 0.5 * (1.0 + cos(PPD__PI * (double)tr->epoch / (double)tr->d.max_epochs))));
    for (st = 0; st < steps; st++) {
        double sum;
        float norm = 0.0f;
        size_t q;
        double nn = 0.0;
        ppd__flow_gather(tr, tr->idx + (size_t)st * bsz, bsz, tr->bth, tr->bcx);
        sum = ppd__flow_step_grad(f, (ppd__flow_tws *)tr->ws, bsz, tr->bth, f->c > 0 ? tr->bcx : NULL, f->grads, 1);
        if (!isfinite(sum))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "flow training: non-finite loss at epoch %d step %d (lr %g)", tr->epoch + 1, st + 1, (double)tr->d.lr);
        nn = ppd__flow_sumsq(f->grads, f->n_params);
        norm = (float)sqrt(nn);
        if (!isfinite(norm))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "flow training: non-finite gradient at epoch %d step %d", tr->epoch + 1, st + 1);
        if (tr->d.clip > 0.0f) {
            float c = tr->d.clip / (norm + 1e-6f);
            if (c < 1.0f) for (q = 0; q < f->n_params; q++) f->grads[q] *= c;
        }
        if ((s = ppd_adam_step(&tr->adam, f->params, f->grads, lr, tr->adam.d.beta1)) != PPD_OK)
            return ppd_err_set(err, s, "flow training: epoch %d step %d: %s", tr->epoch + 1, st + 1, tr->adam.err.msg);
        tot += sum;
    }
    tr->last_train = tot / ((double)steps * bsz);
    val = ppd__flow_val(tr, err, &s);
    if (s != PPD_OK) return s;
    if (!isfinite(val))
        return ppd_err_set(err, PPD_ERR_NOT_FINITE, "flow training: non-finite validation log-prob after epoch %d", tr->epoch + 1);
    tr->last_val = val;
    tr->epoch++;
    if (val > tr->best_val) {
        tr->best_val = val; tr->best_epoch = tr->epoch; tr->bad_epochs = 0;
        memcpy(tr->best, f->params, sizeof(float) * f->n_params);
    } else tr->bad_epochs++;
    if (tr->bad_epochs >= tr->d.patience || tr->epoch >= tr->d.max_epochs) tr->done = 1;
    /* total = the epoch at which early stopping ends training unless val
       improves (not max_epochs, 1e5 by default): an ETA that means something */
    ppd_log_progress(&tr->d.logger, "flow", tr->epoch,
                     tr->done ? tr->epoch : PPD__MIN(tr->d.max_epochs, tr->epoch + tr->d.patience - tr->bad_epochs),
                     "train %.4f val %.4f best %.4f (epoch %d; stops by the total unless val improves)",
                     tr->last_train, val, tr->best_val, tr->best_epoch);
    if (tr->d.on_epoch && tr->d.on_epoch(tr->d.user, tr)) tr->stopped = 1;
    return PPD_OK;
}

PPD_API ppd_status ppd_flow_trainer_run(ppd_flow_trainer *tr, ppd_err *err) {
    if (!tr || !tr->flow) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_trainer_run: trainer not initialised");
    while (!tr->done && !tr->stopped) PPD__TRY(ppd_flow_trainer_epoch(tr, err));
    return PPD_OK;
}

PPD_API void ppd_flow_trainer_restore_best(ppd_flow_trainer *tr) {
    if (tr && tr->flow && tr->best && tr->best_epoch >= 0)
        memcpy(tr->flow->params, tr->best, sizeof(float) * tr->flow->n_params);
}

PPD_API ppd_status ppd_flow_trainer_save(const ppd_flow_trainer *tr, ppd_buf *b) {
    const ppd_flow *f;
    int i;
    if (!tr || !tr->flow || !b) return PPD_ERR_INVALID_ARG;
    f = tr->flow;
    ppd_buf_put(b, "FTRN", 4);
    ppd_buf_put_u32(b, 1u);
    ppd_buf_put_i32(b, tr->n); ppd_buf_put_i32(b, tr->n_train);
    ppd_buf_put_u64(b, (uint64_t)f->n_params);
    ppd_flow_serialize(f, b);
    ppd_buf_put_f32s(b, tr->m, f->n_params);
    ppd_buf_put_f32s(b, tr->v, f->n_params);
    ppd_buf_put_f32s(b, tr->best, f->n_params);
    ppd_buf_put_u64(b, (uint64_t)tr->adam.t);
    ppd_buf_put_f64(b, tr->best_val);
    ppd_buf_put_i32(b, tr->best_epoch); ppd_buf_put_i32(b, tr->epoch);
    ppd_buf_put_i32(b, tr->bad_epochs); ppd_buf_put_i32(b, tr->done);
    ppd_buf_put_f64(b, tr->last_train); ppd_buf_put_f64(b, tr->last_val);
    for (i = 0; i < 4; i++) ppd_buf_put_u64(b, tr->rng.s[i]);
    ppd_buf_put_f64(b, tr->rng.spare); ppd_buf_put_i32(b, tr->rng.has_spare);
    for (i = 0; i < tr->n; i++) ppd_buf_put_i32(b, tr->idx[i]);
    return ppd_buf_put_u32(b, 0x454e4421u);
}

PPD_API ppd_status ppd_flow_trainer_load(ppd_flow_trainer *tr, ppd_rd *r, ppd_err *err) {
    char tag[4];
    uint32_t ver, endm;
    int32_t n, ntr, iv;
    uint64_t np, u;
    ppd_flow tmp;
    int i;
    ppd_flow *f;
    if (!tr || !tr->flow || !r) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "flow_trainer_load: trainer not initialised");
    f = tr->flow;
    PPD__TRY(ppd_rd_get(r, tag, 4, "trainer tag"));
    if (memcmp(tag, "FTRN", 4)) return ppd_err_set(err, PPD_ERR_FORMAT, "flow_trainer_load: not a flow trainer state");
    PPD__TRY(ppd_rd_u32(r, &ver, "trainer version"));
    if (ver > 1u) return ppd_err_set(err, PPD_ERR_VERSION, "flow_trainer_load: version %u > 1", ver);
    PPD__TRY(ppd_rd_i32(r, &n, "n")); PPD__TRY(ppd_rd_i32(r, &ntr, "n_train"));
    PPD__TRY(ppd_rd_u64(r, &np, "n_params"));
    if (n != tr->n || ntr != tr->n_train || np != (uint64_t)f->n_params)
        return ppd_err_set(err, PPD_ERR_SHAPE, "flow_trainer_load: state for n = %d / n_train = %d / %lu params, trainer has %d / %d / %lu",
                           (int)n, (int)ntr, (unsigned long)np, tr->n, tr->n_train, (unsigned long)f->n_params);
    PPD__TRY(ppd_flow_deserialize(&tmp, r, &f->allocator, err));
    if (tmp.n_params != f->n_params || tmp.d != f->d || tmp.c != f->c) {
        ppd_flow_destroy(&tmp);
        return ppd_err_set(err, PPD_ERR_SHAPE, "flow_trainer_load: saved flow has a different configuration");
    }
    memcpy(f->params, tmp.params, sizeof(float) * f->n_params);
    memcpy(f->theta_mean, tmp.theta_mean, sizeof(float) * (size_t)f->d);
    memcpy(f->theta_std, tmp.theta_std, sizeof(float) * (size_t)f->d);
    memcpy(f->ctx_mean, tmp.ctx_mean, sizeof(float) * (size_t)f->c);
    memcpy(f->ctx_std, tmp.ctx_std, sizeof(float) * (size_t)f->c);
    memcpy(f->perm, tmp.perm, sizeof(int) * (size_t)f->nt * f->d);
    ppd_flow_destroy(&tmp);
    PPD__TRY(ppd_rd_f32s(r, tr->m, f->n_params, "adam m"));
    PPD__TRY(ppd_rd_f32s(r, tr->v, f->n_params, "adam v"));
    PPD__TRY(ppd_rd_f32s(r, tr->best, f->n_params, "best weights"));
    PPD__TRY(ppd_rd_u64(r, &u, "adam t")); tr->adam.t = (long)u;
    PPD__TRY(ppd_rd_f64(r, &tr->best_val, "best val"));
    PPD__TRY(ppd_rd_i32(r, &iv, "best epoch")); tr->best_epoch = iv;
    PPD__TRY(ppd_rd_i32(r, &iv, "epoch")); tr->epoch = iv;
    PPD__TRY(ppd_rd_i32(r, &iv, "bad epochs")); tr->bad_epochs = iv;
    PPD__TRY(ppd_rd_i32(r, &iv, "done")); tr->done = iv;
    PPD__TRY(ppd_rd_f64(r, &tr->last_train, "last train"));
    PPD__TRY(ppd_rd_f64(r, &tr->last_val, "last val"));
    for (i = 0; i < 4; i++) PPD__TRY(ppd_rd_u64(r, &tr->rng.s[i], "rng"));
    PPD__TRY(ppd_rd_f64(r, &tr->rng.spare, "rng spare"));
    PPD__TRY(ppd_rd_i32(r, &iv, "rng has_spare")); tr->rng.has_spare = iv;
    for (i = 0; i < tr->n; i++) {
        PPD__TRY(ppd_rd_i32(r, &iv, "row index"));
        if (iv < 0 || iv >= tr->n) return ppd_err_set(err, PPD_ERR_FORMAT, "flow_trainer_load: row index %d out of range", (int)iv);
        tr->idx[i] = iv;
    }
    PPD__TRY(ppd_rd_u32(r, &endm, "end marker"));
    if (endm != 0x454e4421u) return ppd_err_set(err, PPD_ERR_FORMAT, "flow_trainer_load: bad end marker");
    ppd__flow_gather(tr, tr->idx + tr->n_train, tr->n_val, tr->vth, tr->vcx);
    return PPD_OK;
}

PPD_API ppd_status ppd_flow_fit(ppd_flow *f, const ppd_flow_train_desc *desc, int n, const float *theta,
                                const float *ctx, ppd_flow_trainer *state_out, ppd_err *err) {
    ppd_flow_trainer tr;
    ppd_status s;
    PPD__TRY(ppd_flow_trainer_create(&tr, f, desc, n, theta, ctx, err));
    s = ppd_flow_trainer_run(&tr, err);
    ppd_flow_trainer_restore_best(&tr);
    if (s != PPD_OK) { ppd_flow_trainer_destroy(&tr); return s; }
    if (state_out) *state_out = tr; else ppd_flow_trainer_destroy(&tr);
    return PPD_OK;
}

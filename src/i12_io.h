/* =========================================================================
   >>io (implementation)
   .npy (NumPy format spec, versions 1.0/2.0/3.0), whole-file helpers,
   CRC-32 (reflected polynomial 0xEDB88320, as zlib), little-endian byte
   buffers and the self-describing blob file of d12_io.h.
   ========================================================================= */
#include <errno.h>
#if defined(__unix__) || defined(__APPLE__)
#include <unistd.h>             /* getpid, fsync (declared unconditionally) */
/* fileno is POSIX-only in <stdio.h>; the implementation may be compiled as
   strict C99 without _POSIX_C_SOURCE, so declare it (a compatible
   redeclaration when <stdio.h> already did). */
int fileno(FILE *stream);
#define PPD__IO_POSIX 1
#elif defined(_WIN32)
#include <process.h>            /* _getpid */
#endif

/* ---- little-endian scalars, independent of the host byte order ---- */
static void ppd__io_le32_put(unsigned char *p, uint32_t v) {
    p[0] = (unsigned char)(v & 0xFFu);         p[1] = (unsigned char)((v >> 8) & 0xFFu);
    p[2] = (unsigned char)((v >> 16) & 0xFFu); p[3] = (unsigned char)((v >> 24) & 0xFFu);
}
static void ppd__io_le64_put(unsigned char *p, uint64_t v) {
    ppd__io_le32_put(p, (uint32_t)(v & 0xFFFFFFFFu));
    ppd__io_le32_put(p + 4, (uint32_t)(v >> 32));
}
static uint32_t ppd__io_le32(const unsigned char *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}
static uint64_t ppd__io_le64(const unsigned char *p) {
    return (uint64_t)ppd__io_le32(p) | ((uint64_t)ppd__io_le32(p + 4) << 32);
}
static uint32_t ppd__io_f32_bits(float f) { uint32_t u; memcpy(&u, &f, 4); return u; }
static float    ppd__io_bits_f32(uint32_t u) { float f; memcpy(&f, &u, 4); return f; }
static uint64_t ppd__io_f64_bits(double d) { uint64_t u; memcpy(&u, &d, 8); return u; }
static double   ppd__io_bits_f64(uint64_t u) { double d; memcpy(&d, &u, 8); return d; }

/* ---- CRC-32 ---- */
static const uint32_t ppd__io_crc_table[256] = {
    0x00000000U, 0x77073096U, 0xEE0E612CU, 0x990951BAU, 0x076DC419U, 0x706AF48FU,
    0xE963A535U, 0x9E6495A3U, 0x0EDB8832U, 0x79DCB8A4U, 0xE0D5E91EU, 0x97D2D988U,
    0x09B64C2BU, 0x7EB17CBDU, 0xE7B82D07U, 0x90BF1D91U, 0x1DB71064U, 0x6AB020F2U,
    0xF3B97148U, 0x84BE41DEU, 0x1ADAD47DU, 0x6DDDE4EBU, 0xF4D4B551U, 0x83D385C7U,
    0x136C9856U, 0x646BA8C0U, 0xFD62F97AU, 0x8A65C9ECU, 0x14015C4FU, 0x63066CD9U,
    0xFA0F3D63U, 0x8D080DF5U, 0x3B6E20C8U, 0x4C69105EU, 0xD56041E4U, 0xA2677172U,
    0x3C03E4D1U, 0x4B04D447U, 0xD20D85FDU, 0xA50AB56BU, 0x35B5A8FAU, 0x42B2986CU,
    0xDBBBC9D6U, 0xACBCF940U, 0x32D86CE3U, 0x45DF5C75U, 0xDCD60DCFU, 0xABD13D59U,
    0x26D930ACU, 0x51DE003AU, 0xC8D75180U, 0xBFD06116U, 0x21B4F4B5U, 0x56B3C423U,
    0xCFBA9599U, 0xB8BDA50FU, 0x2802B89EU, 0x5F058808U, 0xC60CD9B2U, 0xB10BE924U,
    0x2F6F7C87U, 0x58684C11U, 0xC1611DABU, 0xB6662D3DU, 0x76DC4190U, 0x01DB7106U,
    0x98D220BCU, 0xEFD5102AU, 0x71B18589U, 0x06B6B51FU, 0x9FBFE4A5U, 0xE8B8D433U,
    0x7807C9A2U, 0x0F00F934U, 0x9609A88EU, 0xE10E9818U, 0x7F6A0DBBU, 0x086D3D2DU,
    0x91646C97U, 0xE6635C01U, 0x6B6B51F4U, 0x1C6C6162U, 0x856530D8U, 0xF262004EU,
    0x6C0695EDU, 0x1B01A57BU, 0x8208F4C1U, 0xF50FC457U, 0x65B0D9C6U, 0x12B7E950U,
    0x8BBEB8EAU, 0xFCB9887CU, 0x62DD1DDFU, 0x15DA2D49U, 0x8CD37CF3U, 0xFBD44C65U,
    0x4DB26158U, 0x3AB551CEU, 0xA3BC0074U, 0xD4BB30E2U, 0x4ADFA541U, 0x3DD895D7U,
    0xA4D1C46DU, 0xD3D6F4FBU, 0x4369E96AU, 0x346ED9FCU, 0xAD678846U, 0xDA60B8D0U,
    0x44042D73U, 0x33031DE5U, 0xAA0A4C5FU, 0xDD0D7CC9U, 0x5005713CU, 0x270241AAU,
    0xBE0B1010U, 0xC90C2086U, 0x5768B525U, 0x206F85B3U, 0xB966D409U, 0xCE61E49FU,
    0x5EDEF90EU, 0x29D9C998U, 0xB0D09822U, 0xC7D7A8B4U, 0x59B33D17U, 0x2EB40D81U,
    0xB7BD5C3BU, 0xC0BA6CADU, 0xEDB88320U, 0x9ABFB3B6U, 0x03B6E20CU, 0x74B1D29AU,
    0xEAD54739U, 0x9DD277AFU, 0x04DB2615U, 0x73DC1683U, 0xE3630B12U, 0x94643B84U,
    0x0D6D6A3EU, 0x7A6A5AA8U, 0xE40ECF0BU, 0x9309FF9DU, 0x0A00AE27U, 0x7D079EB1U,
    0xF00F9344U, 0x8708A3D2U, 0x1E01F268U, 0x6906C2FEU, 0xF762575DU, 0x806567CBU,
    0x196C3671U, 0x6E6B06E7U, 0xFED41B76U, 0x89D32BE0U, 0x10DA7A5AU, 0x67DD4ACCU,
    0xF9B9DF6FU, 0x8EBEEFF9U, 0x17B7BE43U, 0x60B08ED5U, 0xD6D6A3E8U, 0xA1D1937EU,
    0x38D8C2C4U, 0x4FDFF252U, 0xD1BB67F1U, 0xA6BC5767U, 0x3FB506DDU, 0x48B2364BU,
    0xD80D2BDAU, 0xAF0A1B4CU, 0x36034AF6U, 0x41047A60U, 0xDF60EFC3U, 0xA867DF55U,
    0x316E8EEFU, 0x4669BE79U, 0xCB61B38CU, 0xBC66831AU, 0x256FD2A0U, 0x5268E236U,
    0xCC0C7795U, 0xBB0B4703U, 0x220216B9U, 0x5505262FU, 0xC5BA3BBEU, 0xB2BD0B28U,
    0x2BB45A92U, 0x5CB36A04U, 0xC2D7FFA7U, 0xB5D0CF31U, 0x2CD99E8BU, 0x5BDEAE1DU,
    0x9B64C2B0U, 0xEC63F226U, 0x756AA39CU, 0x026D930AU, 0x9C0906A9U, 0xEB0E363FU,
    0x72076785U, 0x05005713U, 0x95BF4A82U, 0xE2B87A14U, 0x7BB12BAEU, 0x0CB61B38U,
    0x92D28E9BU, 0xE5D5BE0DU, 0x7CDCEFB7U, 0x0BDBDF21U, 0x86D3D2D4U, 0xF1D4E242U,
    0x68DDB3F8U, 0x1FDA836EU, 0x81BE16CDU, 0xF6B9265BU, 0x6FB077E1U, 0x18B74777U,
    0x88085AE6U, 0xFF0F6A70U, 0x66063BCAU, 0x11010B5CU, 0x8F659EFFU, 0xF862AE69U,
    0x616BFFD3U, 0x166CCF45U, 0xA00AE278U, 0xD70DD2EEU, 0x4E048354U, 0x3903B3C2U,
    0xA7672661U, 0xD06016F7U, 0x4969474DU, 0x3E6E77DBU, 0xAED16A4AU, 0xD9D65ADCU,
    0x40DF0B66U, 0x37D83BF0U, 0xA9BCAE53U, 0xDEBB9EC5U, 0x47B2CF7FU, 0x30B5FFE9U,
    0xBDBDF21CU, 0xCABAC28AU, 0x53B39330U, 0x24B4A3A6U, 0xBAD03605U, 0xCDD70693U,
    0x54DE5729U, 0x23D967BFU, 0xB3667A2EU, 0xC4614AB8U, 0x5D681B02U, 0x2A6F2B94U,
    0xB40BBE37U, 0xC30C8EA1U, 0x5A05DF1BU, 0x2D02EF8DU,
};

PPD_API uint32_t ppd_crc32(uint32_t crc, const void *data, size_t n) {
    const unsigned char *p = (const unsigned char *)data;
    size_t i;
    if (!p) return crc;
    crc = ~crc;
    for (i = 0; i < n; i++) crc = ppd__io_crc_table[(crc ^ p[i]) & 0xFFu] ^ (crc >> 8);
    return ~crc;
}

/* ---- ppd_buf: growable little-endian writer ---- */
PPD_API ppd_status ppd_buf_put(ppd_buf *b, const void *p, size_t n) {
    if (!b) return PPD_ERR_INVALID_ARG;
    if (b->failed) return PPD_ERR_OUT_OF_MEMORY;
    if (n == 0) return PPD_OK;
    if (!p) return PPD_ERR_INVALID_ARG;
    if (n > SIZE_MAX - b->len) { b->failed = 1; return PPD_ERR_OUT_OF_MEMORY; }
    if (b->len + n > b->cap) {
        /* Grow by doubling through malloc+copy, so allocators without a
           realloc hook work too. */
        size_t cap = b->cap ? b->cap : 256;
        unsigned char *nd;
        while (cap < b->len + n) {
            if (cap > SIZE_MAX / 2) { cap = b->len + n; break; }
            cap *= 2;
        }
        nd = (unsigned char *)ppd_malloc(&b->allocator, cap);
        if (!nd) { b->failed = 1; return PPD_ERR_OUT_OF_MEMORY; }
        if (b->len) memcpy(nd, b->data, b->len);
        ppd_free(&b->allocator, b->data);
        b->data = nd;
        b->cap = cap;
    }
    memcpy(b->data + b->len, p, n);
    b->len += n;
    return PPD_OK;
}

PPD_API ppd_status ppd_buf_put_u32(ppd_buf *b, uint32_t v) {
    unsigned char t[4] = {0, 0, 0, 0};
    ppd__io_le32_put(t, v);
    return ppd_buf_put(b, t, 4);
}
PPD_API ppd_status ppd_buf_put_i32(ppd_buf *b, int32_t v) {
    /* two's-complement bit pattern; the unsigned conversion is well defined */
    return ppd_buf_put_u32(b, (uint32_t)v);
}
PPD_API ppd_status ppd_buf_put_u64(ppd_buf *b, uint64_t v) {
    unsigned char t[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    ppd__io_le64_put(t, v);
    return ppd_buf_put(b, t, 8);
}
PPD_API ppd_status ppd_buf_put_f64(ppd_buf *b, double v) {
    return ppd_buf_put_u64(b, ppd__io_f64_bits(v));
}
PPD_API ppd_status ppd_buf_put_f32s(ppd_buf *b, const float *v, size_t n) {
    unsigned char t[256];
    size_t i, k = 0;
    if (n && !v) return PPD_ERR_INVALID_ARG;
    for (i = 0; i < n; i++) {
        ppd__io_le32_put(t + k, ppd__io_f32_bits(v[i]));
        k += 4;
        if (k == sizeof t) { PPD__TRY(ppd_buf_put(b, t, k)); k = 0; }
    }
    return k ? ppd_buf_put(b, t, k) : (b && b->failed ? PPD_ERR_OUT_OF_MEMORY : PPD_OK);
}
PPD_API ppd_status ppd_buf_puts(ppd_buf *b, const char *s, size_t n) {
    PPD__TRY(ppd_buf_put(b, s, n));
    PPD__TRY(ppd_buf_put(b, "", 1));
    b->len--;   /* the terminator stays in the buffer, outside len */
    return PPD_OK;
}

PPD_API ppd_status ppd_buf_printf(ppd_buf *b, const char *fmt, ...) {
    char tmp[512], *big = NULL;
    const char *src = tmp;
    va_list ap;
    int n;
    ppd_status s;
    if (!b || !fmt) return PPD_ERR_INVALID_ARG;
    if (b->failed) return PPD_ERR_OUT_OF_MEMORY;
    va_start(ap, fmt);
    n = vsnprintf(tmp, sizeof tmp, fmt, ap);
    va_end(ap);
    if (n < 0) { b->failed = 1; return PPD_ERR_INVALID_ARG; }
    if ((size_t)n >= sizeof tmp) {
        big = (char *)ppd_malloc(&b->allocator, (size_t)n + 1);
        if (!big) { b->failed = 1; return PPD_ERR_OUT_OF_MEMORY; }
        va_start(ap, fmt);
        vsnprintf(big, (size_t)n + 1, fmt, ap);
        va_end(ap);
        src = big;
    }
    s = ppd_buf_puts(b, src, (size_t)n);
    ppd_free(&b->allocator, big);
    return s;
}

PPD_API ppd_status ppd_buf_put_str(ppd_buf *b, const char *s) {
    size_t n;
    if (!s) return PPD_ERR_INVALID_ARG;
    n = strlen(s);
    if ((uint64_t)n > 0xFFFFFFFFu) return PPD_ERR_INVALID_ARG;
    PPD__TRY(ppd_buf_put_u32(b, (uint32_t)n));
    return ppd_buf_put(b, s, n);
}
PPD_API void ppd_buf_free(ppd_buf *b) {
    if (!b) return;
    ppd_free(&b->allocator, b->data);
    b->data = NULL;
    b->len = b->cap = 0;
    b->failed = 0;
}

/* ---- ppd_rd: bounds-checked reader ---- */
PPD_API ppd_status ppd_rd_get(ppd_rd *r, void *dst, size_t n, const char *what) {
    if (!r) return PPD_ERR_INVALID_ARG;
    if (r->pos > r->len || n > r->len - r->pos)
        return ppd_err_set(r->err, PPD_ERR_FORMAT,
                           "truncated at byte %lu reading %s (need %lu bytes, %lu left)",
                           (unsigned long)r->pos, what ? what : "data", (unsigned long)n,
                           (unsigned long)(r->pos > r->len ? 0 : r->len - r->pos));
    if (n) { if (dst) memcpy(dst, r->p + r->pos, n); }
    r->pos += n;
    return PPD_OK;
}
PPD_API ppd_status ppd_rd_u32(ppd_rd *r, uint32_t *v, const char *what) {
    unsigned char t[4] = {0, 0, 0, 0};
    PPD__TRY(ppd_rd_get(r, t, 4, what));
    if (v) *v = ppd__io_le32(t);
    return PPD_OK;
}
PPD_API ppd_status ppd_rd_i32(ppd_rd *r, int32_t *v, const char *what) {
    uint32_t u;
    PPD__TRY(ppd_rd_u32(r, &u, what));
    /* map the two's-complement pattern back without implementation-defined casts */
    if (v) *v = u <= 0x7FFFFFFFu ? (int32_t)u : (int32_t)(u - 0x80000000u) - (int32_t)0x7FFFFFFF - 1;
    return PPD_OK;
}
PPD_API ppd_status ppd_rd_u64(ppd_rd *r, uint64_t *v, const char *what) {
    unsigned char t[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    PPD__TRY(ppd_rd_get(r, t, 8, what));
    if (v) *v = ppd__io_le64(t);
    return PPD_OK;
}
PPD_API ppd_status ppd_rd_f64(ppd_rd *r, double *v, const char *what) {
    uint64_t u;
    PPD__TRY(ppd_rd_u64(r, &u, what));
    if (v) *v = ppd__io_bits_f64(u);
    return PPD_OK;
}
PPD_API ppd_status ppd_rd_f32s(ppd_rd *r, float *v, size_t n, const char *what) {
    size_t i;
    const unsigned char *p;
    if (!r) return PPD_ERR_INVALID_ARG;
    if (n > SIZE_MAX / 4) return ppd_err_set(r->err, PPD_ERR_FORMAT, "%s: count %lu too large",
                                             what ? what : "floats", (unsigned long)n);
    PPD__TRY(ppd_rd_get(r, NULL, n * 4, what));
    if (v && n) {
        p = r->p + (r->pos - n * 4);
        for (i = 0; i < n; i++) v[i] = ppd__io_bits_f32(ppd__io_le32(p + 4 * i));
    }
    return PPD_OK;
}
PPD_API ppd_status ppd_rd_str(ppd_rd *r, char *dst, size_t cap, const char *what) {
    uint32_t n;
    size_t pos0;
    if (!r || !dst || cap == 0) return PPD_ERR_INVALID_ARG;
    pos0 = r->pos;
    PPD__TRY(ppd_rd_u32(r, &n, what));
    if ((uint64_t)n >= (uint64_t)cap) {
        r->pos = pos0;
        return ppd_err_set(r->err, PPD_ERR_FORMAT, "%s at byte %lu: string of %lu bytes, at most %lu allowed",
                           what ? what : "string", (unsigned long)pos0, (unsigned long)n,
                           (unsigned long)(cap - 1));
    }
    if (ppd_rd_get(r, dst, n, what) != PPD_OK) { r->pos = pos0; return PPD_ERR_FORMAT; }
    dst[n] = '\0';
    return PPD_OK;
}

/* ---- whole files ---- */
static const char *ppd__io_strerror(int e) { return e ? strerror(e) : "unknown error"; }

/* Temp-file suffix unique per process and per calling thread without any
   global state: the pid and the address of a stack object of the caller. */
static void ppd__io_tmp_suffix(char *dst, size_t cap, const void *stack_addr) {
    unsigned long pid = 0;
#if defined(PPD__IO_POSIX)
    pid = (unsigned long)getpid();
#elif defined(_WIN32)
    pid = (unsigned long)_getpid();
#endif
    snprintf(dst, cap, ".tmp.%lu.%lx", pid, (unsigned long)(uintptr_t)stack_addr);
}

#if defined(PPD__IO_POSIX)
/* Best effort: make the rename itself durable by syncing the directory. */
static void ppd__io_sync_dir(const char *path) {
    const char *slash = strrchr(path, '/');
    char dir[4096];
    FILE *d;
    size_t k;
    if (!slash) { dir[0] = '.'; dir[1] = '\0'; }
    else {
        k = (size_t)(slash - path);
        if (k == 0) k = 1;                      /* "/file" -> "/" */
        if (k >= sizeof dir) return;
        memcpy(dir, path, k);
        dir[k] = '\0';
    }
    d = fopen(dir, "r");
    if (!d) return;
    (void)fsync(fileno(d));
    fclose(d);
}
#endif

PPD_API ppd_status ppd_io_write_atomic(const char *path, const void *data, size_t n, ppd_err *err) {
    char suffix[64], *tmp;
    const char *stage = NULL;
    size_t pl;
    FILE *f = NULL;
    int e = 0;
    if (!path || !path[0]) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "write: empty output path");
    if (n && !data) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "write '%s': data is NULL but n = %lu",
                                       path, (unsigned long)n);
    ppd__io_tmp_suffix(suffix, sizeof suffix, &f);
    pl = strlen(path);
    tmp = (char *)ppd_malloc(NULL, pl + strlen(suffix) + 1);
    if (!tmp) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "write '%s': out of memory", path);
    memcpy(tmp, path, pl);
    memcpy(tmp + pl, suffix, strlen(suffix) + 1);
    errno = 0;
    f = fopen(tmp, "wb");
    if (!f) {
        e = errno;
        ppd_free(NULL, tmp);
        return ppd_err_set(err, PPD_ERR_IO, "cannot write '%s': %s", path, ppd__io_strerror(e));
    }
    if (n && fwrite(data, 1, n, f) != n) { e = errno; stage = "write"; }
    else if (fflush(f) != 0) { e = errno; stage = "flush"; }
#if defined(PPD__IO_POSIX)
    else if (fsync(fileno(f)) != 0) { e = errno; stage = "fsync"; }
#endif
    if (fclose(f) != 0 && !stage) { e = errno; stage = "close"; }
    if (!stage) {
        errno = 0;
        if (rename(tmp, path) != 0) {
#if defined(_WIN32)
            /* Windows rename refuses to replace: fall back (not atomic there). */
            if (remove(path) != 0 || rename(tmp, path) != 0)
#endif
            { e = errno; stage = "rename"; }
        }
    }
    if (stage) {
        remove(tmp);
        ppd_free(NULL, tmp);
        return ppd_err_set(err, PPD_ERR_IO, "cannot write '%s' (%s failed): %s", path, stage,
                           ppd__io_strerror(e));
    }
    ppd_free(NULL, tmp);
#if defined(PPD__IO_POSIX)
    ppd__io_sync_dir(path);
#endif
    return PPD_OK;
}

PPD_API ppd_status ppd_io_check_writable(const char *path, ppd_err *err) {
    char suffix[64], *tmp;
    size_t pl;
    FILE *f = NULL;
    int e;
    if (!path || !path[0]) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "output path is empty");
    ppd__io_tmp_suffix(suffix, sizeof suffix, &f);
    pl = strlen(path);
    tmp = (char *)ppd_malloc(NULL, pl + strlen(suffix) + 1);
    if (!tmp) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "check '%s': out of memory", path);
    memcpy(tmp, path, pl);
    memcpy(tmp + pl, suffix, strlen(suffix) + 1);
    errno = 0;
    f = fopen(tmp, "wb");
    e = errno;
    if (f) { fclose(f); remove(tmp); }
    ppd_free(NULL, tmp);
    if (!f) return ppd_err_set(err, PPD_ERR_IO, "cannot write '%s': %s", path, ppd__io_strerror(e));
    /* an existing directory would make the final rename fail */
    f = fopen(path, "rb");
    if (f) {
        int c;
        errno = 0;
        c = fgetc(f);
        e = errno;
        fclose(f);
        if (c == EOF && e == EISDIR)
            return ppd_err_set(err, PPD_ERR_IO, "cannot write '%s': it is a directory", path);
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_io_read_file(const char *path, void **data, size_t *n,
                                    const ppd_allocator *a, ppd_err *err) {
    FILE *f;
    unsigned char *buf = NULL;
    size_t len = 0, cap = 0;
    long hint;
    int e;
    if (!path || !data || !n) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "read: NULL path or output");
    *data = NULL;
    *n = 0;
    errno = 0;
    f = fopen(path, "rb");
    if (!f) { e = errno; return ppd_err_set(err, PPD_ERR_IO, "cannot open '%s': %s", path, ppd__io_strerror(e)); }
    /* The size is only a hint (files may change; pipes have none). */
    hint = -1;
    if (fseek(f, 0, SEEK_END) == 0) { hint = ftell(f); if (fseek(f, 0, SEEK_SET) != 0) hint = -2; }
    if (hint == -2) { fclose(f); return ppd_err_set(err, PPD_ERR_IO, "cannot read '%s': seek failed", path); }
    /* Read one byte before trusting the hint: a directory opens fine on some
       systems but fails here (EISDIR) and reports a meaningless size. */
    {
        int c0;
        errno = 0;
        c0 = fgetc(f);
        if (c0 == EOF && ferror(f)) {
            e = errno;
            fclose(f);
            return ppd_err_set(err, PPD_ERR_IO, "error reading '%s': %s", path, ppd__io_strerror(e));
        }
        if (c0 != EOF && ungetc(c0, f) == EOF) {
            fclose(f);
            return ppd_err_set(err, PPD_ERR_IO, "cannot read '%s': ungetc failed", path);
        }
    }
    cap = hint > 0 ? (size_t)hint + 1 : 4096;
    for (;;) {
        size_t got;
        if (len == cap || !buf) {
            size_t ncap = buf ? (cap > SIZE_MAX / 2 ? SIZE_MAX : cap * 2) : cap;
            unsigned char *nb = ncap > len ? (unsigned char *)ppd_malloc(a, ncap) : NULL;
            if (!nb) {
                fclose(f);
                ppd_free(a, buf);
                return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "reading '%s': out of memory at %lu bytes",
                                   path, (unsigned long)ncap);
            }
            if (len) memcpy(nb, buf, len);
            ppd_free(a, buf);
            buf = nb;
            cap = ncap;
        }
        errno = 0;
        got = fread(buf + len, 1, cap - len, f);
        len += got;
        if (len < cap) {
            if (ferror(f)) {
                e = errno;
                fclose(f);
                ppd_free(a, buf);
                return ppd_err_set(err, PPD_ERR_IO, "error reading '%s': %s", path, ppd__io_strerror(e));
            }
            break;                              /* short read: end of file */
        }
    }
    fclose(f);
    *data = buf;
    *n = len;
    return PPD_OK;
}

/* ---- .npy ---- */
typedef struct ppd__npy_lex { const char *p, *end; } ppd__npy_lex;

static void ppd__npy_ws(ppd__npy_lex *l) {
    while (l->p < l->end && (*l->p == ' ' || *l->p == '\t' || *l->p == '\n' || *l->p == '\r')) l->p++;
}
/* A quoted Python string without escapes ('...' or "..."); 0 on failure. */
static int ppd__npy_str(ppd__npy_lex *l, char *dst, size_t cap) {
    char q;
    size_t k = 0;
    if (l->p >= l->end || (*l->p != '\'' && *l->p != '"')) return 0;
    q = *l->p++;
    while (l->p < l->end && *l->p != q) {
        if (*l->p == '\\' || k + 1 >= cap) return 0;
        dst[k++] = *l->p++;
    }
    if (l->p >= l->end) return 0;
    l->p++;
    dst[k] = '\0';
    return 1;
}
static int ppd__npy_word(ppd__npy_lex *l, const char *w) {
    size_t k = strlen(w);
    if ((size_t)(l->end - l->p) < k || memcmp(l->p, w, k) != 0) return 0;
    l->p += k;
    return 1;
}
/* "(d0, d1, ...)" with optional trailing comma and Python-2 'L' suffixes. */
static ppd_status ppd__npy_shape(ppd__npy_lex *l, ppd_array *out, ppd_err *err) {
    int nd = 0;
    if (l->p >= l->end || *l->p != '(') return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: 'shape' is not a tuple");
    l->p++;
    for (;;) {
        size_t v = 0;
        int digits = 0;
        ppd__npy_ws(l);
        if (l->p < l->end && *l->p == ')') { l->p++; break; }
        while (l->p < l->end && *l->p >= '0' && *l->p <= '9') {
            size_t d = (size_t)(*l->p - '0');
            if (v > (SIZE_MAX - d) / 10)
                return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: shape[%d] overflows size_t", nd);
            v = v * 10 + d;
            digits++;
            l->p++;
        }
        if (!digits) return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: shape[%d] is not a non-negative integer", nd);
        if (l->p < l->end && *l->p == 'L') l->p++;
        if (nd >= PPD_NPY_MAX_DIM)
            return ppd_err_set(err, PPD_ERR_UNSUPPORTED, "npy: more than PPD_NPY_MAX_DIM = %d dimensions",
                               PPD_NPY_MAX_DIM);
        out->shape[nd++] = v;
        ppd__npy_ws(l);
        if (l->p < l->end && *l->p == ',') { l->p++; continue; }
        if (l->p < l->end && *l->p == ')') { l->p++; break; }
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: bad character in shape tuple");
    }
    out->ndim = nd;
    return PPD_OK;
}

/* Clamp instead of relying on out-of-range double->float conversion. */
static float ppd__io_f64_to_f32(double d) {
    if (d > (double)FLT_MAX) return HUGE_VALF;
    if (d < -(double)FLT_MAX) return -HUGE_VALF;
    return (float)d;
}

PPD_API ppd_status ppd_npy_parse(const void *buf, size_t n, ppd_array *out,
                                 const ppd_allocator *a, ppd_err *err) {
    const unsigned char *b = (const unsigned char *)buf;
    ppd__npy_lex l;
    size_t hlen, hoff, esz, nbytes, i;
    char key[32], descr[32];
    int have_descr = 0, have_fortran = 0, have_shape = 0, fortran = 0, big = 0, d;
    ppd_array arr;
    if (!out) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy: output array is NULL");
    memset(out, 0, sizeof *out);
    if (!b && n) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy: buffer is NULL");
    memset(&arr, 0, sizeof arr);
    if (n < 10 || memcmp(b, "\x93NUMPY", 6) != 0)
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy: bad magic (not a .npy file, %lu bytes)", (unsigned long)n);
    if (b[6] == 1) { hlen = (size_t)b[8] | ((size_t)b[9] << 8); hoff = 10; }
    else if (b[6] == 2 || b[6] == 3) {
        if (n < 12) return ppd_err_set(err, PPD_ERR_FORMAT, "npy: truncated header (%lu bytes)", (unsigned long)n);
        hlen = (size_t)ppd__io_le32(b + 8);
        hoff = 12;
    } else
        return ppd_err_set(err, PPD_ERR_VERSION, "npy: format version %d.%d (supported: 1.0, 2.0, 3.0)", b[6], b[7]);
    if (hlen > n - hoff)
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy: truncated header: needs %lu bytes, file has %lu",
                           (unsigned long)hlen, (unsigned long)(n - hoff));
    l.p = (const char *)b + hoff;
    l.end = l.p + hlen;
    ppd__npy_ws(&l);
    if (l.p >= l.end || *l.p != '{') return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: expected '{'");
    l.p++;
    for (;;) {
        ppd__npy_ws(&l);
        if (l.p < l.end && *l.p == '}') { l.p++; break; }
        if (!ppd__npy_str(&l, key, sizeof key)) return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: expected a quoted key");
        ppd__npy_ws(&l);
        if (l.p >= l.end || *l.p != ':') return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: expected ':' after '%s'", key);
        l.p++;
        ppd__npy_ws(&l);
        if (!strcmp(key, "descr")) {
            if (l.p < l.end && *l.p == '[')
                return ppd_err_set(err, PPD_ERR_UNSUPPORTED, "npy: structured dtype (need '<f4' or '<f8')");
            if (!ppd__npy_str(&l, descr, sizeof descr)) return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: bad 'descr'");
            have_descr = 1;
        } else if (!strcmp(key, "fortran_order")) {
            if (ppd__npy_word(&l, "True")) fortran = 1;
            else if (ppd__npy_word(&l, "False")) fortran = 0;
            else return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: 'fortran_order' is not True/False");
            have_fortran = 1;
        } else if (!strcmp(key, "shape")) {
            PPD__TRY(ppd__npy_shape(&l, &arr, err));
            have_shape = 1;
        } else
            return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: unknown key '%s'", key);
        ppd__npy_ws(&l);
        if (l.p < l.end && *l.p == ',') { l.p++; continue; }
        if (l.p < l.end && *l.p == '}') { l.p++; break; }
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: expected ',' or '}' after '%s'", key);
    }
    ppd__npy_ws(&l);
    while (l.p < l.end && *l.p == '\0') l.p++;     /* tolerate NUL padding */
    if (l.p != l.end) return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: junk after the dictionary");
    if (!have_descr || !have_fortran || !have_shape)
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy header: missing key '%s'",
                           !have_descr ? "descr" : !have_fortran ? "fortran_order" : "shape");
    /* '<' little-endian; '|' and '=' are taken as little-endian (numpy writes
       '<' itself; '>' big-endian is byte-swapped). */
    if (strlen(descr) != 3 || descr[1] != 'f' || (descr[2] != '4' && descr[2] != '8') ||
        !strchr("<>|=", descr[0]))
        return ppd_err_set(err, PPD_ERR_UNSUPPORTED, "npy: dtype '%s' (need float32 '<f4' or float64 '<f8')", descr);
    big = descr[0] == '>';
    esz = descr[2] == '4' ? 4 : 8;
    if (fortran)
        return ppd_err_set(err, PPD_ERR_UNSUPPORTED,
                           "npy: fortran_order True (save a C-ordered array: np.ascontiguousarray)");
    arr.size = 1;
    for (d = 0; d < arr.ndim; d++) {
        if (arr.shape[d] && arr.size > SIZE_MAX / arr.shape[d])
            return ppd_err_set(err, PPD_ERR_FORMAT, "npy: shape too large (element count overflows)");
        arr.size *= arr.shape[d];
    }
    if (arr.size > SIZE_MAX / 8)
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy: shape too large (byte count overflows)");
    nbytes = arr.size * esz;
    if (nbytes > n - hoff - hlen)
        return ppd_err_set(err, PPD_ERR_FORMAT, "npy: truncated data: expected %lu bytes, got %lu",
                           (unsigned long)nbytes, (unsigned long)(n - hoff - hlen));
    arr.data = (float *)ppd_malloc(a, arr.size ? arr.size * sizeof(float) : 1);
    if (!arr.data) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "npy: out of memory for %lu floats",
                                      (unsigned long)arr.size);
    b += hoff + hlen;
    for (i = 0; i < arr.size; i++) {
        const unsigned char *q = b + i * esz;
        unsigned char t[8];
        if (big) { size_t k; for (k = 0; k < esz; k++) t[k] = q[esz - 1 - k]; q = t; }
        arr.data[i] = esz == 4 ? ppd__io_bits_f32(ppd__io_le32(q)) : ppd__io_f64_to_f32(ppd__io_bits_f64(ppd__io_le64(q)));
    }
    *out = arr;
    return PPD_OK;
}

/* Prefix a message with the file name: "'path': reason". */
static ppd_status ppd__io_prefix(ppd_err *err, ppd_status s, const char *path) {
    char m[sizeof err->msg];
    if (!err) return s;
    memcpy(m, err->msg, sizeof m);
    m[sizeof m - 1] = '\0';
    return ppd_err_set(err, s, "'%s': %s", path, m);
}

PPD_API ppd_status ppd_npy_load(const char *path, ppd_array *out, const ppd_allocator *a, ppd_err *err) {
    void *img;
    size_t n;
    ppd_status s;
    if (!out) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy: output array is NULL");
    memset(out, 0, sizeof *out);
    PPD__TRY(ppd_io_read_file(path, &img, &n, a, err));
    s = ppd_npy_parse(img, n, out, a, err);
    ppd_free(a, img);
    return s == PPD_OK ? s : ppd__io_prefix(err, s, path);
}

PPD_API void ppd_array_free(ppd_array *arr, const ppd_allocator *a) {
    if (!arr) return;
    ppd_free(a, arr->data);
    memset(arr, 0, sizeof *arr);
}

static ppd_status ppd__npy_save(const char *path, const void *data, int f64, int ndim,
                                const size_t *shape, ppd_err *err) {
    char hdr[640];
    int k, d;
    size_t count = 1, i, total;
    ppd_buf b;
    ppd_status s;
    if (ndim < 0 || ndim > PPD_NPY_MAX_DIM)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy save '%s': ndim %d outside [0, %d]",
                           path ? path : "", ndim, PPD_NPY_MAX_DIM);
    if (ndim > 0 && !shape) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy save: shape is NULL");
    for (d = 0; d < ndim; d++) {
        if (shape[d] && count > SIZE_MAX / 8 / shape[d])
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy save: shape too large");
        count *= shape[d];
    }
    if (count && !data) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "npy save: data is NULL");
    k = snprintf(hdr, sizeof hdr, "{'descr': '%s', 'fortran_order': False, 'shape': (", f64 ? "<f8" : "<f4");
    for (d = 0; d < ndim; d++)
        k += snprintf(hdr + k, sizeof hdr - (size_t)k, d ? ", %lu" : "%lu", (unsigned long)shape[d]);
    k += snprintf(hdr + k, sizeof hdr - (size_t)k, ndim == 1 ? ",), }" : "), }");
    /* pad with spaces and a final '\n' so that the data starts 64-byte aligned */
    total = 10 + (size_t)k + 1;
    while (total % 64) { hdr[k++] = ' '; total++; }
    hdr[k++] = '\n';
    memset(&b, 0, sizeof b);
    ppd_buf_put(&b, "\x93NUMPY\x01\x00", 8);
    {
        unsigned char hl[2];
        hl[0] = (unsigned char)(k & 0xFF);
        hl[1] = (unsigned char)((k >> 8) & 0xFF);
        ppd_buf_put(&b, hl, 2);
    }
    ppd_buf_put(&b, hdr, (size_t)k);
    if (!f64) ppd_buf_put_f32s(&b, (const float *)data, count);
    else {
        const double *x = (const double *)data;
        unsigned char t[512];
        size_t m = 0;
        for (i = 0; i < count; i++) {
            ppd__io_le64_put(t + m, ppd__io_f64_bits(x[i]));
            m += 8;
            if (m == sizeof t) { ppd_buf_put(&b, t, m); m = 0; }
        }
        if (m) ppd_buf_put(&b, t, m);
    }
    if (b.failed) { ppd_buf_free(&b); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "npy save: out of memory"); }
    s = ppd_io_write_atomic(path, b.data, b.len, err);
    ppd_buf_free(&b);
    return s;
}

PPD_API ppd_status ppd_npy_save(const char *path, const float *data, int ndim,
                                const size_t *shape, ppd_err *err) {
    return ppd__npy_save(path, data, 0, ndim, shape, err);
}
PPD_API ppd_status ppd_npy_save_f64(const char *path, const double *data, int ndim,
                                    const size_t *shape, ppd_err *err) {
    return ppd__npy_save(path, data, 1, ndim, shape, err);
}

/* ---- blob files ---- */
#define PPD__BLOB_MAGIC "PPDSBI\r\n"
#define PPD__BLOB_ENDIAN 0x01020304u

static void ppd__io_kind_text(char dst[5], const unsigned char *k) {
    int i;
    for (i = 0; i < 4; i++) dst[i] = (k[i] >= 32 && k[i] < 127) ? (char)k[i] : '?';
    dst[4] = '\0';
}

PPD_API ppd_status ppd_io_parse_blob(const void *img, size_t n, const char kind[4], uint32_t max_version,
                                     uint32_t *version, ppd_buf *payload, ppd_err *err) {
    const unsigned char *b = (const unsigned char *)img;
    ppd_rd r;
    unsigned char k[4];
    char ks[5], want[5], lib[64];
    uint32_t ver, tag, crc_file, crc;
    uint64_t plen;
    size_t after;
    if (!payload) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "blob: payload buffer is NULL");
    if (!b && n) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "blob: image is NULL");
    if (n < 8 || memcmp(b, PPD__BLOB_MAGIC, 8) != 0) {
        if (n >= 7 && memcmp(b, "PPDSBI\n", 7) == 0)
            return ppd_err_set(err, PPD_ERR_FORMAT, "blob: bad magic (line endings were converted: copy in binary mode)");
        return ppd_err_set(err, PPD_ERR_FORMAT, "blob: bad magic (not a ppdsbi file)");
    }
    r.p = b; r.len = n; r.pos = 8; r.err = err;
    PPD__TRY(ppd_rd_get(&r, k, 4, "file kind"));
    ppd__io_kind_text(ks, k);
    if (kind && memcmp(k, kind, 4) != 0) {
        ppd__io_kind_text(want, (const unsigned char *)kind);
        return ppd_err_set(err, PPD_ERR_FORMAT, "blob: file kind '%s', expected '%s'", ks, want);
    }
    PPD__TRY(ppd_rd_u32(&r, &ver, "format version"));
    if (ver > max_version)
        return ppd_err_set(err, PPD_ERR_VERSION, "blob '%s': format version %lu is newer than supported %lu (upgrade ppdsbi)",
                           ks, (unsigned long)ver, (unsigned long)max_version);
    if (ver == 0) return ppd_err_set(err, PPD_ERR_FORMAT, "blob '%s': format version 0 is invalid", ks);
    PPD__TRY(ppd_rd_u32(&r, &tag, "endianness tag"));
    if (tag != PPD__BLOB_ENDIAN)
        return ppd_err_set(err, PPD_ERR_FORMAT, "blob '%s': endianness tag 0x%08lx, expected 0x01020304",
                           ks, (unsigned long)tag);
    PPD__TRY(ppd_rd_str(&r, lib, sizeof lib, "library version"));
    PPD__TRY(ppd_rd_u64(&r, &plen, "payload length"));
    after = n - r.pos;
    if (after < 4 || plen > (uint64_t)(after - 4))
        return ppd_err_set(err, PPD_ERR_FORMAT,
                           "blob '%s': truncated: header declares %llu payload bytes + 4 checksum bytes, %lu bytes follow",
                           ks, (unsigned long long)plen, (unsigned long)after);
    if (plen < (uint64_t)(after - 4))
        return ppd_err_set(err, PPD_ERR_FORMAT, "blob '%s': %llu unexpected bytes after the payload",
                           ks, (unsigned long long)((uint64_t)(after - 4) - plen));
    crc_file = ppd__io_le32(b + n - 4);
    crc = ppd_crc32(0, b, n - 4);
    if (crc != crc_file)
        return ppd_err_set(err, PPD_ERR_CHECKSUM, "blob '%s': CRC-32 0x%08lx, file says 0x%08lx (corrupt file)",
                           ks, (unsigned long)crc, (unsigned long)crc_file);
    payload->len = 0;
    payload->failed = 0;
    if (ppd_buf_put(payload, b + r.pos, (size_t)plen) != PPD_OK)
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "blob '%s': out of memory for %llu payload bytes",
                           ks, (unsigned long long)plen);
    if (version) *version = ver;
    return PPD_OK;
}

PPD_API ppd_status ppd_io_save_blob(const char *path, const char kind[4], uint32_t version,
                                    const ppd_buf *payload, ppd_err *err) {
    ppd_buf b;
    ppd_status s;
    if (!kind || !payload) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "save blob: kind or payload is NULL");
    if (payload->failed)
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "save blob '%s': the payload buffer had a failed allocation",
                           path ? path : "");
    if (version == 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "save blob: version must be >= 1");
    memset(&b, 0, sizeof b);
    b.allocator = payload->allocator;
    ppd_buf_put(&b, PPD__BLOB_MAGIC, 8);
    ppd_buf_put(&b, kind, 4);
    ppd_buf_put_u32(&b, version);
    ppd_buf_put_u32(&b, PPD__BLOB_ENDIAN);
    ppd_buf_put_str(&b, PPD_VERSION_STRING);
    ppd_buf_put_u64(&b, (uint64_t)payload->len);
    ppd_buf_put(&b, payload->data, payload->len);
    if (!b.failed) ppd_buf_put_u32(&b, ppd_crc32(0, b.data, b.len));
    if (b.failed) { ppd_buf_free(&b); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "save blob: out of memory"); }
    s = ppd_io_write_atomic(path, b.data, b.len, err);
    ppd_buf_free(&b);
    return s;
}

PPD_API ppd_status ppd_io_load_blob(const char *path, const char kind[4], uint32_t max_version,
                                    uint32_t *version, ppd_buf *payload, ppd_err *err) {
    void *img;
    size_t n;
    ppd_status s;
    PPD__TRY(ppd_io_read_file(path, &img, &n, payload ? &payload->allocator : NULL, err));
    s = ppd_io_parse_blob(img, n, kind, max_version, version, payload, err);
    ppd_free(payload ? &payload->allocator : NULL, img);
    return s == PPD_OK ? s : ppd__io_prefix(err, s, path);
}

PPD_API ppd_status ppd_io_save_object(const char *path, const char kind[4], uint32_t version, ppd_io_put_fn put,
                                      const void *obj, const ppd_allocator *a, ppd_err *err) {
    ppd_buf b;
    ppd_status s;
    if (!path || !put || !obj) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "save %.4s: NULL argument", kind);
    memset(&b, 0, sizeof b);
    if (a) b.allocator = *a;
    s = put(obj, &b);
    if (s == PPD_OK && b.failed) s = PPD_ERR_OUT_OF_MEMORY;
    if (s != PPD_OK) { ppd_buf_free(&b); return ppd_err_set(err, s, "save %.4s: serialising failed (%s)", kind, ppd_status_str(s)); }
    s = ppd_io_save_blob(path, kind, version, &b, err);
    ppd_buf_free(&b);
    return s;
}

PPD_API ppd_status ppd_io_load_object(const char *path, const char kind[4], uint32_t max_version, ppd_io_get_fn get,
                                      void *obj, const ppd_allocator *a, ppd_err *err) {
    ppd_buf b;
    ppd_rd r;
    ppd_status s;
    if (!path || !get || !obj) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "load %.4s: NULL argument", kind);
    memset(&b, 0, sizeof b);
    if (a) b.allocator = *a;
    s = ppd_io_load_blob(path, kind, max_version, NULL, &b, err);
    if (s != PPD_OK) { ppd_buf_free(&b); return s; }
    memset(&r, 0, sizeof r);
    r.p = b.data; r.len = b.len; r.err = err;
    s = get(obj, &r, a, err);
    ppd_buf_free(&b);
    return s;
}

/* ---- flat arrays of a JSON text ---- */
PPD_API ppd_status ppd_io_json_nums(const char *json, const char *key, double *out, int cap, int *n, ppd_err *err) {
    char pat[72];
    const char *p;
    int k = 0;
    if (!json || !key || !n || (cap > 0 && !out)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "json_nums: NULL argument");
    *n = -1;
    if (strlen(key) > 64) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "json_nums: key of %zu characters", strlen(key));
    snprintf(pat, sizeof pat, "\"%s\"", key);
    if (!(p = strstr(json, pat))) return PPD_OK;
    p += strlen(pat);
    while (*p == ' ' || *p == ':' || *p == '\n' || *p == '\t' || *p == '\r') p++;
    if (*p != '[') return ppd_err_set(err, PPD_ERR_FORMAT, "json: \"%s\" is not an array of numbers", key);
    p++;
    while (*p && *p != ']') {
        char *end;
        double v;
        while (*p == ' ' || *p == ',' || *p == '\n' || *p == '\t' || *p == '\r') p++;
        if (*p == ']') break;
        v = strtod(p, &end);
        if (end == p) return ppd_err_set(err, PPD_ERR_FORMAT, "json: \"%s\" entry %d is not a number", key, k);
        if (k < cap) out[k] = v;
        k++;
        p = end;
    }
    if (*p != ']') return ppd_err_set(err, PPD_ERR_FORMAT, "json: \"%s\" is not closed", key);
    *n = k;
    return PPD_OK;
}

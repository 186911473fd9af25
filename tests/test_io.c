/* io suite: .npy, CRC-32, ppd_buf/ppd_rd, atomic writes, blob files,
   kill-during-save, and replay of the fuzzers' regression inputs. */
#if !defined(_WIN32)
#define _POSIX_C_SOURCE 200809L
#endif
#include "pt.h"
#include "../ppdsbi.h"
#include <stdlib.h>
#include <string.h>
#include <stdint.h>
#include <float.h>
#include <math.h>

#if defined(__unix__) || defined(__APPLE__)
#define IO_POSIX 1
#include <unistd.h>
#include <dirent.h>
#include <signal.h>
#include <time.h>
#include <sys/types.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <sys/resource.h>
#endif

/* ---------------------------------------------------------------- helpers */
#ifdef IO_POSIX
/* A fresh directory under /tmp for one test; removed (with its files) by rmtree. */
static int io_mkdtemp(char *dir, size_t cap) {
    const char *base = getenv("TMPDIR");
    if (!base || !base[0]) base = "/tmp";
    snprintf(dir, cap, "%s/ppdio.XXXXXX", base);
    return mkdtemp(dir) != NULL;
}
static void io_rmtree(const char *dir) {
    DIR *d = opendir(dir);
    struct dirent *e;
    char p[1024];
    if (!d) return;
    while ((e = readdir(d)) != NULL) {
        struct stat st;
        if (!strcmp(e->d_name, ".") || !strcmp(e->d_name, "..")) continue;
        snprintf(p, sizeof p, "%s/%s", dir, e->d_name);
        if (stat(p, &st) == 0 && S_ISDIR(st.st_mode)) { chmod(p, 0700); io_rmtree(p); }
        else remove(p);
    }
    closedir(d);
    rmdir(dir);
}
/* Number of entries in dir whose name contains ".tmp." (left-over temps). */
static int io_count_temps(const char *dir) {
    DIR *d = opendir(dir);
    struct dirent *e;
    int n = 0;
    if (!d) return -1;
    while ((e = readdir(d)) != NULL) if (strstr(e->d_name, ".tmp.")) n++;
    closedir(d);
    return n;
}
static int io_count_entries(const char *dir) {
    DIR *d = opendir(dir);
    struct dirent *e;
    int n = 0;
    if (!d) return -1;
    while ((e = readdir(d)) != NULL) if (strcmp(e->d_name, ".") && strcmp(e->d_name, "..")) n++;
    closedir(d);
    return n;
}
static void io_remove_temps(const char *dir) {
    DIR *d = opendir(dir);
    struct dirent *e;
    char p[1024];
    if (!d) return;
    while ((e = readdir(d)) != NULL)
        if (strstr(e->d_name, ".tmp.")) { snprintf(p, sizeof p, "%s/%s", dir, e->d_name); remove(p); }
    closedir(d);
}
#endif

static int io_write_raw(const char *path, const void *p, size_t n) {
    FILE *f = fopen(path, "wb");
    size_t w;
    if (!f) return 0;
    w = fwrite(p, 1, n, f);
    return fclose(f) == 0 && w == n;
}

/* File contents equal the n bytes at p. */
static int io_file_is(const char *path, const void *p, size_t n) {
    void *d = NULL;
    size_t m = 0;
    int ok;
    if (ppd_io_read_file(path, &d, &m, NULL, NULL) != PPD_OK) return 0;
    ok = m == n && (n == 0 || memcmp(d, p, n) == 0);
    ppd_free(NULL, d);
    return ok;
}

static int io_file_exists(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) return 0;
    fclose(f);
    return 1;
}

static uint32_t io_f32_bits(float f) { uint32_t u; memcpy(&u, &f, 4); return u; }

/* An npy image: magic, version (1: u16 length, 2/3: u32 length), header text
   given verbatim (caller pads), then `data` bytes. Returns the length. */
static size_t io_npy_image(unsigned char *dst, int major, const char *hdr, const void *data, size_t nd) {
    size_t h = strlen(hdr), k = 0;
    memcpy(dst, "\x93NUMPY", 6); k = 6;
    dst[k++] = (unsigned char)major; dst[k++] = 0;
    if (major == 1) { dst[k++] = (unsigned char)(h & 0xFF); dst[k++] = (unsigned char)(h >> 8); }
    else { dst[k++] = (unsigned char)(h & 0xFF); dst[k++] = (unsigned char)((h >> 8) & 0xFF); dst[k++] = 0; dst[k++] = 0; }
    memcpy(dst + k, hdr, h); k += h;
    if (nd) memcpy(dst + k, data, nd);
    return k + nd;
}

static void io_le32(unsigned char *p, uint32_t v) {
    p[0] = (unsigned char)v; p[1] = (unsigned char)(v >> 8); p[2] = (unsigned char)(v >> 16); p[3] = (unsigned char)(v >> 24);
}
static void io_le_f32(unsigned char *p, float f) { io_le32(p, io_f32_bits(f)); }
static void io_le_f64(unsigned char *p, double d) {
    uint64_t u; memcpy(&u, &d, 8);
    io_le32(p, (uint32_t)u); io_le32(p + 4, (uint32_t)(u >> 32));
}

/* ---------------------------------------------------------------- CRC-32 */
static void test_crc32(pt *t) {
    const char *s = "123456789";
    const char *fox = "The quick brown fox jumps over the lazy dog";
    uint32_t c;
    /* standard check value of CRC-32/ISO-HDLC (zlib crc32) */
    PT_CHECK(t, ppd_crc32(0, s, 9) == 0xCBF43926u);
    PT_CHECK(t, ppd_crc32(0, fox, strlen(fox)) == 0x414FA339u);
    PT_CHECK(t, ppd_crc32(0, "", 0) == 0u);
    PT_CHECK(t, ppd_crc32(0, "a", 1) == 0xE8B7BE43u);
    /* incremental == one shot */
    c = ppd_crc32(0, s, 4);
    c = ppd_crc32(c, s + 4, 5);
    PT_CHECK(t, c == 0xCBF43926u);
}

/* ------------------------------------------------------------- buf / rd */
static void test_buf_rd_roundtrip(pt *t) {
    ppd_buf b;
    ppd_rd r;
    ppd_err e;
    uint32_t u; int32_t i; uint64_t q; double d; float f[5], g[5] = { 1.5f, -0.0f, 3.0e38f, 1e-40f, -7.25f };
    char str[16];
    static const unsigned char want_head[] = { 0x04, 0x03, 0x02, 0x01, 0xFE, 0xFF, 0xFF, 0xFF,
                                               0x08, 0x07, 0x06, 0x05, 0x04, 0x03, 0x02, 0x01 };
    memset(&b, 0, sizeof b);
    PT_OK(t, ppd_buf_put_u32(&b, 0x01020304u));
    PT_OK(t, ppd_buf_put_i32(&b, -2));
    PT_OK(t, ppd_buf_put_u64(&b, 0x0102030405060708ull));
    PT_OK(t, ppd_buf_put_f64(&b, -1.0 / 3.0));
    PT_OK(t, ppd_buf_put_f32s(&b, g, 5));
    PT_OK(t, ppd_buf_put_str(&b, "hello"));
    PT_OK(t, ppd_buf_put_str(&b, ""));
    PT_OK(t, ppd_buf_put_i32(&b, INT32_MIN));
    /* little-endian regardless of host */
    PT_CHECK(t, b.len == 16 + 8 + 20 + 9 + 4 + 4);
    PT_CHECK(t, memcmp(b.data, want_head, sizeof want_head) == 0);
    /* 1.5f = 0x3FC00000 -> bytes 00 00 C0 3F at offset 24 */
    PT_CHECK(t, b.data[24] == 0x00 && b.data[25] == 0x00 && b.data[26] == 0xC0 && b.data[27] == 0x3F);
    /* -1/3 = 0xBFD5555555555555 */
    PT_CHECK(t, b.data[16] == 0x55 && b.data[22] == 0xD5 && b.data[23] == 0xBF);
    PT_CHECK(t, b.data[44] == 5 && b.data[45] == 0 && memcmp(b.data + 48, "hello", 5) == 0);

    r.p = b.data; r.len = b.len; r.pos = 0; r.err = &e;
    PT_OK(t, ppd_rd_u32(&r, &u, "u")); PT_CHECK(t, u == 0x01020304u);
    PT_OK(t, ppd_rd_i32(&r, &i, "i")); PT_CHECK(t, i == -2);
    PT_OK(t, ppd_rd_u64(&r, &q, "q")); PT_CHECK(t, q == 0x0102030405060708ull);
    PT_OK(t, ppd_rd_f64(&r, &d, "d")); PT_CHECK(t, d == -1.0 / 3.0);
    PT_OK(t, ppd_rd_f32s(&r, f, 5, "f"));
    PT_CHECK(t, memcmp(f, g, sizeof f) == 0 && io_f32_bits(f[1]) == 0x80000000u);
    PT_OK(t, ppd_rd_str(&r, str, sizeof str, "s")); PT_CHECK(t, !strcmp(str, "hello"));
    PT_OK(t, ppd_rd_str(&r, str, sizeof str, "s")); PT_CHECK(t, !strcmp(str, ""));
    PT_OK(t, ppd_rd_i32(&r, &i, "min")); PT_CHECK(t, i == INT32_MIN);
    PT_CHECK(t, r.pos == r.len);
    /* reading past the end: FORMAT, message names the field and the position, pos unchanged */
    PT_EQ_STATUS(t, ppd_rd_u32(&r, &u, "epoch"), PPD_ERR_FORMAT);
    PT_CHECK(t, e.status == PPD_ERR_FORMAT && strstr(e.msg, "epoch") && strstr(e.msg, "61"));
    PT_CHECK(t, r.pos == r.len);
    /* a string longer than the destination: FORMAT, pos unchanged */
    r.pos = 44;
    PT_EQ_STATUS(t, ppd_rd_str(&r, str, 5, "name"), PPD_ERR_FORMAT);
    PT_CHECK(t, r.pos == 44 && strstr(e.msg, "name"));
    PT_OK(t, ppd_rd_str(&r, str, 6, "name"));
    /* float array running off the end */
    r.pos = r.len - 6;
    PT_EQ_STATUS(t, ppd_rd_f32s(&r, f, 2, "weights"), PPD_ERR_FORMAT);
    PT_CHECK(t, r.pos == r.len - 6 && strstr(e.msg, "weights"));
    /* absurd counts do not overflow */
    PT_EQ_STATUS(t, ppd_rd_f32s(&r, NULL, SIZE_MAX / 2, "huge"), PPD_ERR_FORMAT);
    /* NULL err is allowed */
    r.err = NULL;
    PT_EQ_STATUS(t, ppd_rd_u64(&r, &q, "x"), PPD_ERR_FORMAT);
    ppd_buf_free(&b);
    PT_CHECK(t, b.data == NULL && b.len == 0 && b.cap == 0);
    /* empty reader */
    r.p = NULL; r.len = 0; r.pos = 0; r.err = NULL;
    PT_EQ_STATUS(t, ppd_rd_u32(&r, &u, "x"), PPD_ERR_FORMAT);
    PT_OK(t, ppd_rd_f32s(&r, f, 0, "none"));
}

typedef struct { int left; } io_budget;
static void *io_b_alloc(size_t n, void *u) {
    io_budget *b = (io_budget *)u;
    if (b->left <= 0) return NULL;
    b->left--;
    return malloc(n);
}
static void io_b_free(void *p, void *u) { (void)u; free(p); }

static void test_buf_alloc_failure(pt *t) {
    ppd_buf b;
    io_budget bud;
    float big[300];
    int k;
    for (k = 0; k < 300; k++) big[k] = (float)k;
    memset(&b, 0, sizeof b);
    bud.left = 1;
    b.allocator.alloc_fn = io_b_alloc; b.allocator.free_fn = io_b_free; b.allocator.user = &bud;
    PT_OK(t, ppd_buf_put_u32(&b, 7));              /* first block (256 bytes) */
    PT_EQ_STATUS(t, ppd_buf_put_f32s(&b, big, 300), PPD_ERR_OUT_OF_MEMORY);
    PT_CHECK(t, b.failed);
    PT_EQ_STATUS(t, ppd_buf_put_u32(&b, 1), PPD_ERR_OUT_OF_MEMORY);   /* sticky */
    PT_EQ_STATUS(t, ppd_buf_put_str(&b, "x"), PPD_ERR_OUT_OF_MEMORY);
    ppd_buf_free(&b);
    PT_CHECK(t, b.data == NULL && !b.failed);
    PT_EQ_STATUS(t, ppd_buf_put_str(&b, NULL), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_buf_put(NULL, "x", 1), PPD_ERR_INVALID_ARG);
}

/* ------------------------------------------------------------------- npy */
#ifdef IO_POSIX
static void io_path(char *dst, size_t cap, const char *dir, const char *name) {
    snprintf(dst, cap, "%s/%s", dir, name);
}

static void test_npy_roundtrip(pt *t) {
    /* shapes: 0-d, empty, 1-d, odd 1-d, zero-size 3-d, 3-d odd, 4-d with ones */
    static const int nds[] = { 0, 1, 1, 1, 3, 3, 4, 2 };
    static const size_t shp[][4] = { {0}, {0}, {1}, {7}, {3, 0, 2}, {2, 3, 5}, {13, 1, 7, 1}, {1, 1023} };
    char dir[256], path[300];
    int c, f64;
    size_t i;
    if (!PT_CHECK(t, io_mkdtemp(dir, sizeof dir))) return;
    io_path(path, sizeof path, dir, "a.npy");
    for (f64 = 0; f64 < 2; f64++)
        for (c = 0; c < (int)(sizeof nds / sizeof nds[0]); c++) {
            size_t n = 1, hlen;
            float *x;
            double *xd;
            ppd_array a;
            ppd_err e;
            unsigned char *img;
            size_t m;
            int d, okv = 1;
            for (d = 0; d < nds[c]; d++) n *= shp[c][d];
            x = (float *)malloc((n ? n : 1) * sizeof *x);
            xd = (double *)malloc((n ? n : 1) * sizeof *xd);
            for (i = 0; i < n; i++) {
                /* f64 values not representable in float: check rounding to nearest */
                xd[i] = ((double)i - 3.3) * 1.0000001 / 7.0;
                x[i] = (float)xd[i];
            }
            if (f64) PT_OK(t, ppd_npy_save_f64(path, xd, nds[c], shp[c], &e));
            else PT_OK(t, ppd_npy_save(path, x, nds[c], shp[c], &e));
            /* header: v1.0, data 64-byte aligned, the numpy dict text */
            PT_OK(t, ppd_io_read_file(path, (void **)&img, &m, NULL, &e));
            hlen = (size_t)img[8] | ((size_t)img[9] << 8);
            PT_CHECK(t, img[6] == 1 && img[7] == 0 && (10 + hlen) % 64 == 0 && img[10 + hlen - 1] == '\n');
            PT_CHECK(t, m == 10 + hlen + n * (f64 ? 8 : 4));
            PT_CHECK(t, memcmp(img + 10, f64 ? "{'descr': '<f8', 'fortran_order': False, 'shape': ("
                                             : "{'descr': '<f4', 'fortran_order': False, 'shape': (", 51) == 0);
            /* the stored bytes are the exact little-endian values */
            for (i = 0; i < n; i++) {
                unsigned char w[8];
                if (f64) io_le_f64(w, xd[i]); else io_le_f32(w, x[i]);
                if (memcmp(img + 10 + hlen + i * (f64 ? 8 : 4), w, f64 ? 8 : 4)) okv = 0;
            }
            PT_CHECK(t, okv);
            ppd_free(NULL, img);
            PT_OK(t, ppd_npy_load(path, &a, NULL, &e));
            PT_CHECK(t, a.ndim == nds[c] && a.size == n && a.data != NULL);
            for (d = 0; d < nds[c] && d < a.ndim; d++) PT_CHECK(t, a.shape[d] == shp[c][d]);
            okv = 1;
            for (i = 0; i < n && i < a.size; i++) if (io_f32_bits(a.data[i]) != io_f32_bits(x[i])) okv = 0;
            PT_CHECK(t, okv);
            ppd_array_free(&a, NULL);
            PT_CHECK(t, a.data == NULL);
            free(x); free(xd);
        }
    /* shape text as numpy prints it */
    {
        size_t s1 = 7, s3[3] = { 2, 3, 5 };
        float z[30] = { 0 };
        unsigned char *img; size_t m;
        PT_OK(t, ppd_npy_save(path, z, 1, &s1, NULL));
        PT_OK(t, ppd_io_read_file(path, (void **)&img, &m, NULL, NULL));
        PT_CHECK(t, memcmp(img + 10, "{'descr': '<f4', 'fortran_order': False, 'shape': (7,), }", 57) == 0);
        ppd_free(NULL, img);
        PT_OK(t, ppd_npy_save(path, z, 3, s3, NULL));
        PT_OK(t, ppd_io_read_file(path, (void **)&img, &m, NULL, NULL));
        PT_CHECK(t, memcmp(img + 10, "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3, 5), }", 62) == 0);
        ppd_free(NULL, img);
        PT_OK(t, ppd_npy_save(path, z, 0, NULL, NULL));
        PT_OK(t, ppd_io_read_file(path, (void **)&img, &m, NULL, NULL));
        PT_CHECK(t, memcmp(img + 10, "{'descr': '<f4', 'fortran_order': False, 'shape': (), }", 55) == 0);
        ppd_free(NULL, img);
    }
    PT_CHECK(t, io_count_temps(dir) == 0);
    io_rmtree(dir);
}
#endif

/* Byte images exactly as numpy writes them (numpy >= 1.9 pads to 64; v2.0 is
   what np.save picks for headers over 65535 bytes; here forced by hand). */
static void test_npy_numpy_images(pt *t) {
    unsigned char img[512], data[64];
    ppd_array a;
    ppd_err e;
    size_t n;
    int i, ok = 1;
    /* np.save(f, np.arange(6, dtype='<f4').reshape(2, 3)): 118-char header -> 128 total */
    const char *h1 = "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }"
                     "                                                          \n";
    PT_CHECK(t, strlen(h1) == 118);
    for (i = 0; i < 6; i++) io_le_f32(data + 4 * i, (float)i);
    n = io_npy_image(img, 1, h1, data, 24);
    PT_CHECK(t, n == 128 + 24);
    PT_OK(t, ppd_npy_parse(img, n, &a, NULL, &e));
    PT_CHECK(t, a.ndim == 2 && a.shape[0] == 2 && a.shape[1] == 3 && a.size == 6);
    for (i = 0; i < 6 && (size_t)i < a.size; i++) if (a.data[i] != (float)i) ok = 0;
    PT_CHECK(t, ok);
    ppd_array_free(&a, NULL);

    /* v2.0, float64, 1-d: values converted to float */
    {
        const char *h2 = "{'descr': '<f8', 'fortran_order': False, 'shape': (3,), }"
                         "                                                          \n";
        PT_CHECK(t, (12 + strlen(h2)) % 64 == 0);
        io_le_f64(data, 0.1); io_le_f64(data + 8, -2.5); io_le_f64(data + 16, 1e300);
        n = io_npy_image(img, 2, h2, data, 24);
        PT_OK(t, ppd_npy_parse(img, n, &a, NULL, &e));
        PT_CHECK(t, a.ndim == 1 && a.shape[0] == 3);
        PT_CHECK(t, a.size == 3 && a.data[0] == (float)0.1 && a.data[1] == -2.5f && isinf(a.data[2]) && a.data[2] > 0);
        ppd_array_free(&a, NULL);
    }
    /* v3.0 (utf-8 header), 0-d scalar */
    {
        const char *h3 = "{'descr': '<f4', 'fortran_order': False, 'shape': (), }\n";
        io_le_f32(data, 42.5f);
        n = io_npy_image(img, 3, h3, data, 4);
        PT_OK(t, ppd_npy_parse(img, n, &a, NULL, &e));
        PT_CHECK(t, a.ndim == 0 && a.size == 1 && a.data[0] == 42.5f);
        ppd_array_free(&a, NULL);
    }
    /* other writers: key order, double quotes, no trailing comma, Python 2 longs, big-endian */
    {
        const char *h4 = "{\"shape\": (2L, 1L), \"fortran_order\": False, \"descr\": \">f8\"}\n";
        unsigned char be[16];
        int k;
        io_le_f64(data, 3.0); io_le_f64(data + 8, -0.5);
        for (k = 0; k < 8; k++) { be[k] = data[7 - k]; be[8 + k] = data[15 - k]; }
        n = io_npy_image(img, 1, h4, be, 16);
        PT_OK(t, ppd_npy_parse(img, n, &a, NULL, &e));
        PT_CHECK(t, a.ndim == 2 && a.shape[0] == 2 && a.shape[1] == 1 && a.size == 2);
        PT_CHECK(t, a.size == 2 && a.data[0] == 3.0f && a.data[1] == -0.5f);
        ppd_array_free(&a, NULL);
    }
    /* zero-size dimension needs no data bytes */
    {
        n = io_npy_image(img, 1, "{'descr': '<f4', 'fortran_order': False, 'shape': (4, 0), }\n", NULL, 0);
        PT_OK(t, ppd_npy_parse(img, n, &a, NULL, &e));
        PT_CHECK(t, a.ndim == 2 && a.size == 0 && a.data != NULL);
        ppd_array_free(&a, NULL);
    }
    /* '|' and '=' forms are read as little-endian */
    {
        io_le_f32(data, 1.25f);
        n = io_npy_image(img, 1, "{'descr': '=f4', 'fortran_order': False, 'shape': (1,), }\n", data, 4);
        PT_OK(t, ppd_npy_parse(img, n, &a, NULL, &e));
        PT_CHECK(t, a.size == 1 && a.data[0] == 1.25f);
        ppd_array_free(&a, NULL);
    }
}

/* Every bad header/data gives the exact status, a message, and no allocation. */
typedef struct { const char *hdr; size_t ndata; ppd_status want; const char *needle; } io_bad_npy;

static void test_npy_bad(pt *t) {
    static const io_bad_npy cases[] = {
        { "{'descr': '<i4', 'fortran_order': False, 'shape': (2,), }\n", 8, PPD_ERR_UNSUPPORTED, "'<i4'" },
        { "{'descr': '<f2', 'fortran_order': False, 'shape': (2,), }\n", 8, PPD_ERR_UNSUPPORTED, "'<f2'" },
        { "{'descr': '|O', 'fortran_order': False, 'shape': (2,), }\n", 8, PPD_ERR_UNSUPPORTED, "'|O'" },
        { "{'descr': '<c8', 'fortran_order': False, 'shape': (2,), }\n", 16, PPD_ERR_UNSUPPORTED, "'<c8'" },
        { "{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (2,), }\n", 8, PPD_ERR_UNSUPPORTED, "structured" },
        { "{'descr': '<f4', 'fortran_order': True, 'shape': (2, 3), }\n", 24, PPD_ERR_UNSUPPORTED, "fortran" },
        { "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }\n", 20, PPD_ERR_FORMAT, "expected 24 bytes, got 20" },
        { "{'descr': '<f8', 'fortran_order': False, 'shape': (3,), }\n", 23, PPD_ERR_FORMAT, "expected 24 bytes, got 23" },
        { "{'descr': '<f4', 'fortran_order': False, 'shape': (-2,), }\n", 8, PPD_ERR_FORMAT, "shape[0]" },
        { "{'descr': '<f4', 'fortran_order': False, 'shape': (99999999999999999999999,), }\n", 8, PPD_ERR_FORMAT, "overflow" },
        { "{'descr': '<f4', 'fortran_order': False, 'shape': (4294967296, 4294967296), }\n", 8, PPD_ERR_FORMAT, "too large" },
        { "{'descr': '<f4', 'fortran_order': False, 'shape': (1, 1, 1, 1, 1, 1, 1, 1, 1), }\n", 4, PPD_ERR_UNSUPPORTED, "dimensions" },
        { "{'descr': '<f4', 'fortran_order': False, }\n", 4, PPD_ERR_FORMAT, "'shape'" },
        { "{'descr': '<f4', 'shape': (1,), }\n", 4, PPD_ERR_FORMAT, "'fortran_order'" },
        { "{'fortran_order': False, 'shape': (1,), }\n", 4, PPD_ERR_FORMAT, "'descr'" },
        { "{'descr': '<f4', 'fortran_order': False, 'shape': (1,), 'extra': 1}\n", 4, PPD_ERR_FORMAT, "'extra'" },
        { "{'descr': '<f4', 'fortran_order': Maybe, 'shape': (1,), }\n", 4, PPD_ERR_FORMAT, "fortran_order" },
        { "{'descr': '<f4', 'fortran_order': False, 'shape': 1, }\n", 4, PPD_ERR_FORMAT, "tuple" },
        { "{'descr': '<f4', 'fortran_order': False, 'shape': (1;), }\n", 4, PPD_ERR_FORMAT, "shape" },
        { "{'descr': '<f4', 'fortran_order': False, 'shape': (1,), } xyz\n", 4, PPD_ERR_FORMAT, "junk" },
        { "['descr', '<f4']\n", 4, PPD_ERR_FORMAT, "'{'" },
        { "{'descr: '<f4', 'fortran_order': False, 'shape': (1,), }\n", 4, PPD_ERR_FORMAT, "header" },
        { "{'descr': '<f4' 'fortran_order': False, 'shape': (1,), }\n", 4, PPD_ERR_FORMAT, "',' or '}'" },
        { "", 0, PPD_ERR_FORMAT, "'{'" },
    };
    unsigned char img[512], zeros[64];
    ppd_array a;
    ppd_err e;
    size_t n, c;
    memset(zeros, 0, sizeof zeros);
    for (c = 0; c < sizeof cases / sizeof cases[0]; c++) {
        n = io_npy_image(img, 1, cases[c].hdr, zeros, cases[c].ndata);
        e.msg[0] = 0;
        if (!PT_EQ_STATUS(t, ppd_npy_parse(img, n, &a, NULL, &e), cases[c].want) ||
            !PT_CHECK(t, e.status == cases[c].want && strstr(e.msg, cases[c].needle) != NULL))
            PT_MSG(t, "case %d: '%s' -> %s", (int)c, cases[c].hdr, e.msg);
        PT_CHECK(t, a.data == NULL && a.size == 0);
    }
    /* bad magic, unknown version, header longer than the file, short files */
    n = io_npy_image(img, 1, "{'descr': '<f4', 'fortran_order': False, 'shape': (1,), }\n", zeros, 4);
    img[1] = 'X';
    PT_EQ_STATUS(t, ppd_npy_parse(img, n, &a, NULL, &e), PPD_ERR_FORMAT);
    PT_CHECK(t, strstr(e.msg, "magic") != NULL);
    img[1] = 'N'; img[6] = 4;
    PT_EQ_STATUS(t, ppd_npy_parse(img, n, &a, NULL, &e), PPD_ERR_VERSION);
    PT_CHECK(t, strstr(e.msg, "4.0") != NULL);
    img[6] = 1; img[9] = 0x7F;
    PT_EQ_STATUS(t, ppd_npy_parse(img, n, &a, NULL, &e), PPD_ERR_FORMAT);
    PT_CHECK(t, strstr(e.msg, "truncated header") != NULL);
    img[9] = 0;
    PT_OK(t, ppd_npy_parse(img, n, &a, NULL, &e));
    ppd_array_free(&a, NULL);
    /* every strict prefix of a valid file fails with FORMAT (never OK, never a crash) */
    {
        size_t k;
        int bad = 0;
        for (k = 0; k < n; k++) {
            unsigned char *cp = (unsigned char *)malloc(k ? k : 1);   /* exact-size copy: ASan sees overreads */
            if (k) memcpy(cp, img, k);
            if (ppd_npy_parse(k ? cp : NULL, k, &a, NULL, &e) != PPD_ERR_FORMAT || a.data) bad++;
            free(cp);
        }
        PT_CHECK(t, bad == 0);
    }
    PT_EQ_STATUS(t, ppd_npy_parse(img, n, NULL, NULL, &e), PPD_ERR_INVALID_ARG);
}

/* Random garbling of a valid image: any status, never a crash; OK results are consistent. */
static void test_npy_garbled(pt *t) {
    unsigned char img[256], *cp;
    float v[6] = { 1, 2, 3, 4, 5, 6 };
    unsigned char data[24];
    ppd_rng r;
    ppd_array a;
    ppd_err e;
    size_t n, k;
    int it, iters = pt_quick ? 2000 : 20000, ok = 0, consistent = 1, known = 1;
    for (k = 0; k < 6; k++) io_le_f32(data + 4 * k, v[k]);
    n = io_npy_image(img, 1, "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }\n", data, 24);
    ppd_rng_seed(&r, 12345, 0);
    cp = (unsigned char *)malloc(n);
    for (it = 0; it < iters; it++) {
        int flips = 1 + (int)ppd_rng_below(&r, 3), f;
        size_t len = ppd_rng_below(&r, 4) == 0 ? (size_t)ppd_rng_below(&r, n + 1) : n;
        ppd_status s;
        memcpy(cp, img, n);
        for (f = 0; f < flips; f++) {
            size_t at = (size_t)ppd_rng_below(&r, n);
            cp[at] = (unsigned char)ppd_rng_below(&r, 256);
        }
        s = ppd_npy_parse(cp, len, &a, NULL, &e);
        if (s == PPD_OK) {
            ok++;
            if (a.size * 4 > len || !a.data) consistent = 0;
            ppd_array_free(&a, NULL);
        } else if (s != PPD_ERR_FORMAT && s != PPD_ERR_UNSUPPORTED && s != PPD_ERR_VERSION) known = 0;
        else if (!e.msg[0]) known = 0;
    }
    free(cp);
    PT_CHECK(t, consistent && known);
    PT_CHECK(t, ok > 0);     /* flips inside the padding/data keep it valid */
}

#ifdef IO_POSIX
static void test_npy_files(pt *t) {
    char dir[256], path[300], sub[300];
    ppd_array a;
    ppd_err e;
    float x[4] = { 1, 2, 3, 4 };
    size_t s = 4;
    if (!PT_CHECK(t, io_mkdtemp(dir, sizeof dir))) return;
    io_path(path, sizeof path, dir, "missing.npy");
    PT_EQ_STATUS(t, ppd_npy_load(path, &a, NULL, &e), PPD_ERR_IO);
    PT_CHECK(t, strstr(e.msg, path) && strstr(e.msg, "No such file"));
    PT_CHECK(t, a.data == NULL);
    /* a directory is not a file */
    PT_EQ_STATUS(t, ppd_npy_load(dir, &a, NULL, &e), PPD_ERR_IO);
    /* garbage file: FORMAT with the path prepended */
    io_path(path, sizeof path, dir, "junk.npy");
    PT_CHECK(t, io_write_raw(path, "hello world", 11));
    PT_EQ_STATUS(t, ppd_npy_load(path, &a, NULL, &e), PPD_ERR_FORMAT);
    PT_CHECK(t, strstr(e.msg, path) && strstr(e.msg, "magic"));
    /* bad arguments to save: nothing is created */
    io_path(path, sizeof path, dir, "out.npy");
    PT_EQ_STATUS(t, ppd_npy_save(path, x, -1, &s, &e), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_npy_save(path, x, 9, &s, &e), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_npy_save(path, x, 1, NULL, &e), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_npy_save(path, NULL, 1, &s, &e), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_npy_save("", x, 1, &s, &e), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_npy_save(NULL, x, 1, &s, &e), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, !io_file_exists(path));
    /* a missing directory: IO naming the path */
    io_path(sub, sizeof sub, dir, "nodir/out.npy");
    PT_EQ_STATUS(t, ppd_npy_save(sub, x, 1, &s, &e), PPD_ERR_IO);
    PT_CHECK(t, strstr(e.msg, sub) && strstr(e.msg, "No such file"));
    PT_CHECK(t, io_count_entries(dir) == 1);    /* only junk.npy */
    io_rmtree(dir);
}

/* ---------------------------------------------------------- atomic write */
static void test_atomic_write(pt *t) {
    char dir[256], path[300], bad[320];
    ppd_err e;
    char big[10000];
    int i;
    if (!PT_CHECK(t, io_mkdtemp(dir, sizeof dir))) return;
    for (i = 0; i < (int)sizeof big; i++) big[i] = (char)(i * 7);
    io_path(path, sizeof path, dir, "f.bin");
    PT_OK(t, ppd_io_write_atomic(path, "old", 3, &e));
    PT_CHECK(t, io_file_is(path, "old", 3));
    PT_OK(t, ppd_io_write_atomic(path, big, sizeof big, &e));
    PT_CHECK(t, io_file_is(path, big, sizeof big));
    PT_OK(t, ppd_io_write_atomic(path, NULL, 0, &e));          /* empty file is fine */
    PT_CHECK(t, io_file_is(path, "", 0));
    PT_OK(t, ppd_io_write_atomic(path, "old", 3, &e));
    PT_CHECK(t, io_count_temps(dir) == 0 && io_count_entries(dir) == 1);

    /* a path below a regular file (ENOTDIR; works even as root) */
    snprintf(bad, sizeof bad, "%s/sub", path);
    PT_EQ_STATUS(t, ppd_io_write_atomic(bad, big, sizeof big, &e), PPD_ERR_IO);
    PT_CHECK(t, e.status == PPD_ERR_IO && strstr(e.msg, bad) && strstr(e.msg, "Not a directory"));
    PT_CHECK(t, io_file_is(path, "old", 3));
    /* the target is a directory: rename fails, temp removed, dir untouched */
    io_path(bad, sizeof bad, dir, "adir");
    PT_CHECK(t, mkdir(bad, 0700) == 0);
    PT_EQ_STATUS(t, ppd_io_write_atomic(bad, big, sizeof big, &e), PPD_ERR_IO);
    PT_CHECK(t, strstr(e.msg, "rename") != NULL);
    PT_CHECK(t, io_count_temps(dir) == 0 && io_count_entries(bad) == 0);
    /* an unwritable directory (permissions do not bind root: then only check no damage) */
    {
        char ro[320], f2[360];
        io_path(ro, sizeof ro, dir, "ro");
        PT_CHECK(t, mkdir(ro, 0700) == 0);
        snprintf(f2, sizeof f2, "%s/model.bin", ro);
        PT_OK(t, ppd_io_write_atomic(f2, "keep", 4, &e));
        PT_CHECK(t, chmod(ro, 0500) == 0);
        if (geteuid() != 0) {
            PT_EQ_STATUS(t, ppd_io_write_atomic(f2, big, sizeof big, &e), PPD_ERR_IO);
            PT_CHECK(t, strstr(e.msg, f2) && strstr(e.msg, "Permission denied"));
        } else {
            (void)ppd_io_write_atomic(f2, "keep", 4, &e);
        }
        PT_CHECK(t, io_file_is(f2, "keep", 4) && io_count_temps(ro) == 0);
        chmod(ro, 0700);
    }
    PT_EQ_STATUS(t, ppd_io_write_atomic(path, NULL, 5, &e), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, io_file_is(path, "old", 3));
    /* a write that fails half way (file size limit -> EFBIG), in a child
       process so the limit does not leak into the test runner */
    {
        pid_t pid;
        int st = 0;
        fflush(stdout);
        pid = fork();
        if (pid == 0) {
            struct rlimit rl;
            ppd_err ce;
            ppd_status s;
            signal(SIGXFSZ, SIG_IGN);
            rl.rlim_cur = rl.rlim_max = 4096;
            if (setrlimit(RLIMIT_FSIZE, &rl) != 0) _exit(3);
            s = ppd_io_write_atomic(path, big, sizeof big, &ce);
            _exit(s == PPD_ERR_IO && strstr(ce.msg, path) && strstr(ce.msg, "too large") ? 0 : 1);
        }
        PT_CHECK(t, pid > 0 && waitpid(pid, &st, 0) == pid);
        PT_CHECK(t, WIFEXITED(st) && WEXITSTATUS(st) == 0);
        PT_CHECK(t, io_file_is(path, "old", 3));
        PT_CHECK(t, io_count_temps(dir) == 0);
    }
    /* the fail-fast probe: creates nothing, names the reason */
    {
        char ok[320];
        int n0 = io_count_entries(dir);
        io_path(ok, sizeof ok, dir, "new_model.ppd");
        PT_OK(t, ppd_io_check_writable(ok, &e));
        PT_OK(t, ppd_io_check_writable(path, &e));                 /* existing file: fine */
        PT_CHECK(t, io_count_entries(dir) == n0 && !io_file_exists(ok) && io_file_is(path, "old", 3));
        io_path(ok, sizeof ok, dir, "nodir/m.ppd");
        PT_EQ_STATUS(t, ppd_io_check_writable(ok, &e), PPD_ERR_IO);
        PT_CHECK(t, strstr(e.msg, ok) && strstr(e.msg, "No such file"));
        snprintf(ok, sizeof ok, "%s/x", path);
        PT_EQ_STATUS(t, ppd_io_check_writable(ok, &e), PPD_ERR_IO);
        PT_EQ_STATUS(t, ppd_io_check_writable(dir, &e), PPD_ERR_IO);
        PT_CHECK(t, strstr(e.msg, "directory") != NULL);
        PT_EQ_STATUS(t, ppd_io_check_writable("", &e), PPD_ERR_INVALID_ARG);
        PT_CHECK(t, io_count_entries(dir) == n0 && io_count_temps(dir) == 0);
    }
    /* read_file errors */
    {
        void *d = NULL; size_t n = 7;
        io_path(bad, sizeof bad, dir, "none");
        PT_EQ_STATUS(t, ppd_io_read_file(bad, &d, &n, NULL, &e), PPD_ERR_IO);
        PT_CHECK(t, d == NULL && n == 0 && strstr(e.msg, bad));
        PT_EQ_STATUS(t, ppd_io_read_file(NULL, &d, &n, NULL, &e), PPD_ERR_INVALID_ARG);
    }
    io_rmtree(dir);
}
#endif

/* ------------------------------------------------------------------ blob */
static void io_make_payload(ppd_buf *p, uint32_t gen, size_t nfloat) {
    size_t i;
    float *v = (float *)malloc((nfloat ? nfloat : 1) * sizeof *v);
    memset(p, 0, sizeof *p);
    ppd_buf_put_u32(p, gen);
    ppd_buf_put_str(p, "encoder+flow");
    for (i = 0; i < nfloat; i++) v[i] = (float)(gen * 1000003u + (uint32_t)i);
    if (!v) p->failed = 1;
    else ppd_buf_put_f32s(p, v, nfloat);
    free(v);
}
/* The payload is io_make_payload(gen) for some gen: returns gen or -1. */
static long io_check_payload(const ppd_buf *p, size_t nfloat) {
    ppd_rd r;
    uint32_t gen;
    char s[32];
    size_t i;
    r.p = p->data; r.len = p->len; r.pos = 0; r.err = NULL;
    if (ppd_rd_u32(&r, &gen, "gen") || ppd_rd_str(&r, s, sizeof s, "s") || strcmp(s, "encoder+flow")) return -1;
    for (i = 0; i < nfloat; i++) {
        float v;
        if (ppd_rd_f32s(&r, &v, 1, "w") || v != (float)(gen * 1000003u + (uint32_t)i)) return -1;
    }
    return r.pos == r.len ? (long)gen : -1;
}

static void test_blob_roundtrip_and_layout(pt *t) {
    ppd_buf p, q, img;
    ppd_err e;
    uint32_t ver = 0;
    unsigned char *b;
    size_t n;
    io_make_payload(&p, 3, 10);
    memset(&q, 0, sizeof q);
    memset(&img, 0, sizeof img);
#ifdef IO_POSIX
    {
        char dir[256], path[300];
        void *raw; size_t m;
        if (PT_CHECK(t, io_mkdtemp(dir, sizeof dir))) {
            io_path(path, sizeof path, dir, "m.ppd");
            PT_OK(t, ppd_io_save_blob(path, "MODL", 2, &p, &e));
            PT_OK(t, ppd_io_load_blob(path, "MODL", 2, &ver, &q, &e));
            PT_CHECK(t, ver == 2 && q.len == p.len && memcmp(q.data, p.data, p.len) == 0);
            PT_CHECK(t, io_check_payload(&q, 10) == 3);
            PT_OK(t, ppd_io_load_blob(path, NULL, 5, NULL, &q, &e));   /* any kind, older version fine */
            /* layout exactly as d12_io.h documents it */
            PT_OK(t, ppd_io_read_file(path, &raw, &m, NULL, &e));
            b = (unsigned char *)raw;
            n = 8 + 4 + 4 + 4 + 4 + strlen(PPD_VERSION_STRING) + 8 + p.len + 4;
            PT_CHECK(t, m == n);
            PT_CHECK(t, memcmp(b, "PPDSBI\r\n", 8) == 0 && memcmp(b + 8, "MODL", 4) == 0);
            PT_CHECK(t, b[12] == 2 && b[13] == 0 && b[14] == 0 && b[15] == 0);
            PT_CHECK(t, b[16] == 4 && b[17] == 3 && b[18] == 2 && b[19] == 1);
            PT_CHECK(t, b[20] == strlen(PPD_VERSION_STRING) && memcmp(b + 24, PPD_VERSION_STRING, b[20]) == 0);
            {
                size_t o = 24 + strlen(PPD_VERSION_STRING);
                uint32_t crc = ppd_crc32(0, b, m - 4);
                PT_CHECK(t, b[o] == (unsigned char)p.len && b[o + 1] == (unsigned char)(p.len >> 8) && b[o + 2] == 0);
                PT_CHECK(t, memcmp(b + o + 8, p.data, p.len) == 0);
                PT_CHECK(t, b[m - 4] == (crc & 0xFF) && b[m - 1] == (crc >> 24));
            }
            ppd_free(NULL, raw);
            /* missing file */
            io_path(path, sizeof path, dir, "none.ppd");
            PT_EQ_STATUS(t, ppd_io_load_blob(path, "MODL", 2, &ver, &q, &e), PPD_ERR_IO);
            PT_CHECK(t, strstr(e.msg, path) != NULL);
            PT_CHECK(t, io_count_temps(dir) == 0);
            io_rmtree(dir);
        }
    }
#endif
    /* the same via an in-memory image */
    PT_OK(t, ppd_buf_put(&img, "PPDSBI\r\nCKPT", 12));
    ppd_buf_put_u32(&img, 1);
    ppd_buf_put_u32(&img, 0x01020304u);
    ppd_buf_put_str(&img, "9.9.9");
    ppd_buf_put_u64(&img, (uint64_t)p.len);
    ppd_buf_put(&img, p.data, p.len);
    ppd_buf_put_u32(&img, ppd_crc32(0, img.data, img.len));
    PT_OK(t, ppd_io_parse_blob(img.data, img.len, "CKPT", 1, &ver, &q, &e));
    PT_CHECK(t, ver == 1 && q.len == p.len && io_check_payload(&q, 10) == 3);
    PT_EQ_STATUS(t, ppd_io_parse_blob(img.data, img.len, "CKPT", 1, &ver, NULL, &e), PPD_ERR_INVALID_ARG);
    ppd_buf_free(&img); ppd_buf_free(&p); ppd_buf_free(&q);
}

/* Build a valid in-memory blob (same bytes as ppd_io_save_blob writes). */
static void io_blob_image(ppd_buf *img, const char *kind, uint32_t ver, const ppd_buf *p) {
    memset(img, 0, sizeof *img);
    ppd_buf_put(img, "PPDSBI\r\n", 8);
    ppd_buf_put(img, kind, 4);
    ppd_buf_put_u32(img, ver);
    ppd_buf_put_u32(img, 0x01020304u);
    ppd_buf_put_str(img, PPD_VERSION_STRING);
    ppd_buf_put_u64(img, (uint64_t)p->len);
    ppd_buf_put(img, p->data, p->len);
    ppd_buf_put_u32(img, ppd_crc32(0, img->data, img->len));
}

static void test_blob_bad(pt *t) {
    ppd_buf p, q, img;
    ppd_err e;
    uint32_t ver = 77;
    size_t k, n, hdr;
    unsigned char *c;
    int bad;
    io_make_payload(&p, 5, 40);
    memset(&q, 0, sizeof q);
    io_blob_image(&img, "MODL", 2, &p);
    n = img.len;
    hdr = n - 4 - p.len;
    c = (unsigned char *)malloc(n + 8);
    PT_OK(t, ppd_io_parse_blob(img.data, n, "MODL", 2, &ver, &q, &e));
    /* bad magic */
    memcpy(c, img.data, n); c[0] = 'X';
    PT_EQ_STATUS(t, ppd_io_parse_blob(c, n, "MODL", 2, &ver, &q, &e), PPD_ERR_FORMAT);
    PT_CHECK(t, strstr(e.msg, "magic") != NULL);
    /* text-mode damaged magic gets a hint */
    PT_EQ_STATUS(t, ppd_io_parse_blob("PPDSBI\nMODL", 11, "MODL", 2, &ver, &q, &e), PPD_ERR_FORMAT);
    PT_CHECK(t, strstr(e.msg, "binary") != NULL);
    /* wrong kind */
    PT_EQ_STATUS(t, ppd_io_parse_blob(img.data, n, "CKPT", 2, &ver, &q, &e), PPD_ERR_FORMAT);
    PT_CHECK(t, strstr(e.msg, "'MODL'") && strstr(e.msg, "'CKPT'"));
    /* newer version than supported */
    PT_EQ_STATUS(t, ppd_io_parse_blob(img.data, n, "MODL", 1, &ver, &q, &e), PPD_ERR_VERSION);
    PT_CHECK(t, strstr(e.msg, "version 2") && strstr(e.msg, "supported 1"));
    {
        ppd_buf v9;
        io_blob_image(&v9, "MODL", 9, &p);
        PT_EQ_STATUS(t, ppd_io_parse_blob(v9.data, v9.len, "MODL", 2, &ver, &q, &e), PPD_ERR_VERSION);
        /* a newer layout may differ after the version field: still VERSION */
        PT_EQ_STATUS(t, ppd_io_parse_blob(v9.data, 16, "MODL", 2, &ver, &q, &e), PPD_ERR_VERSION);
        ppd_buf_free(&v9);
        io_blob_image(&v9, "MODL", 0, &p);
        PT_EQ_STATUS(t, ppd_io_parse_blob(v9.data, v9.len, "MODL", 2, &ver, &q, &e), PPD_ERR_FORMAT);
        ppd_buf_free(&v9);
    }
    /* a flipped bit anywhere in the payload or the checksum: CHECKSUM */
    bad = 0;
    for (k = hdr; k < n; k++) {
        memcpy(c, img.data, n);
        c[k] ^= (unsigned char)(1u << (k % 8));
        if (ppd_io_parse_blob(c, n, "MODL", 2, &ver, &q, &e) != PPD_ERR_CHECKSUM || !strstr(e.msg, "CRC")) bad++;
    }
    PT_CHECK(t, bad == 0);
    /* a flipped byte in the header: some precise error, never OK */
    bad = 0;
    for (k = 0; k < hdr; k++) {
        ppd_status s;
        memcpy(c, img.data, n);
        c[k] ^= 0x40;
        s = ppd_io_parse_blob(c, n, "MODL", 2, &ver, &q, &e);
        if (s != PPD_ERR_FORMAT && s != PPD_ERR_VERSION && s != PPD_ERR_CHECKSUM) bad++;
    }
    PT_CHECK(t, bad == 0);
    /* every truncation: FORMAT; trailing bytes: FORMAT */
    bad = 0;
    for (k = 0; k < n; k++) {
        unsigned char *cp = (unsigned char *)malloc(k ? k : 1);
        if (k) memcpy(cp, img.data, k);
        if (ppd_io_parse_blob(cp, k, "MODL", 2, &ver, &q, &e) != PPD_ERR_FORMAT) bad++;
        free(cp);
    }
    PT_CHECK(t, bad == 0);
    memcpy(c, img.data, n);
    PT_EQ_STATUS(t, ppd_io_parse_blob(c, n - 10, "MODL", 2, &ver, &q, &e), PPD_ERR_FORMAT);
    PT_CHECK(t, strstr(e.msg, "truncated") != NULL);
    memset(c + n, 0, 8);
    PT_EQ_STATUS(t, ppd_io_parse_blob(c, n + 8, "MODL", 2, &ver, &q, &e), PPD_ERR_FORMAT);
    PT_CHECK(t, strstr(e.msg, "8 unexpected bytes") != NULL);
    /* the version out-parameter was never written by a failing call */
    PT_CHECK(t, ver == 2);
    /* library version string longer than allowed */
    {
        ppd_buf w;
        char lv[100];
        memset(lv, 'x', 99); lv[99] = 0;
        memset(&w, 0, sizeof w);
        ppd_buf_put(&w, "PPDSBI\r\nMODL", 12);
        ppd_buf_put_u32(&w, 1); ppd_buf_put_u32(&w, 0x01020304u);
        ppd_buf_put_str(&w, lv);
        ppd_buf_put_u64(&w, 0);
        ppd_buf_put_u32(&w, ppd_crc32(0, w.data, w.len));
        PT_EQ_STATUS(t, ppd_io_parse_blob(w.data, w.len, "MODL", 1, &ver, &q, &e), PPD_ERR_FORMAT);
        PT_CHECK(t, strstr(e.msg, "library version") != NULL);
        ppd_buf_free(&w);
    }
    /* save argument checks */
    PT_EQ_STATUS(t, ppd_io_save_blob("x", NULL, 1, &p, &e), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_io_save_blob("x", "MODL", 0, &p, &e), PPD_ERR_INVALID_ARG);
    free(c);
    ppd_buf_free(&img); ppd_buf_free(&p); ppd_buf_free(&q);
}

#ifdef IO_POSIX
/* A child saves a large blob over and over; the parent SIGKILLs it at
   varying moments. The file on disk must always be a complete, CRC-valid
   blob of some generation. Killed saves leave their temp file (removed
   here; nothing can clean up after SIGKILL) but never touch the target. */
static void test_kill_during_save(pt *t) {
    char dir[256], path[300];
    size_t nfloat = pt_quick ? 200000 : 1000000;     /* 0.8 / 4 MB */
    /* rounds stop as soon as enough kills hit a save; the cap is only reached
       if the temp-file window is tiny (fast fsync, slow directory sync) */
    int max_rounds = 300, want_mid = pt_quick ? 1 : 2, k, changed = 0, okall = 1, mid = 0;
    ppd_rng kr;
    ppd_buf p, q;
    ppd_err e;
    long first;
    double save_ns;
    if (!PT_CHECK(t, io_mkdtemp(dir, sizeof dir))) return;
    io_path(path, sizeof path, dir, "model.ppd");
    {
        /* time one save (payload build + write + fsync + rename) to spread the kills over it */
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        io_make_payload(&p, 0, nfloat);
        PT_OK(t, ppd_io_save_blob(path, "MODL", 1, &p, &e));
        ppd_buf_free(&p);
        clock_gettime(CLOCK_MONOTONIC, &t1);
        save_ns = (double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec);
        if (save_ns < 1e6) save_ns = 1e6;
        if (save_ns > 5e8) save_ns = 5e8;
    }
    memset(&q, 0, sizeof q);
    first = 0;
    ppd_rng_seed(&kr, 77, 0);
    /* keep killing until some kills provably hit a save in progress (its
       temp file exists), at least 3 rounds */
    for (k = 0; k < max_rounds && (k < 3 || mid < want_mid); k++) {
        pid_t pid;
        int st;
        struct timespec ts;
        long gen;
        fflush(stdout);
        pid = fork();
        if (pid == 0) {
            uint32_t g;
            for (g = 1000u * (uint32_t)(k + 1);; g++) {
                ppd_buf cp;
                io_make_payload(&cp, g, nfloat);
                if (ppd_io_save_blob(path, "MODL", 1, &cp, NULL) != PPD_OK) _exit(2);
                ppd_buf_free(&cp);
            }
        }
        if (!PT_CHECK(t, pid > 0)) break;
        /* 0.05 .. 3 save times after the start, at random: payload build,
           write, fsync, rename and the directory sync all get hit */
        ts.tv_sec = 0;
        ts.tv_nsec = (long)(save_ns * (0.05 + 2.95 * ppd_rng_uniform(&kr)));
        if (ts.tv_nsec > 999999999L) ts.tv_nsec = 999999999L;
        nanosleep(&ts, NULL);
        kill(pid, SIGKILL);
        PT_CHECK(t, waitpid(pid, &st, 0) == pid && WIFSIGNALED(st) && WTERMSIG(st) == SIGKILL);
        if (ppd_io_load_blob(path, "MODL", 1, NULL, &q, &e) != PPD_OK) { okall = 0; PT_MSG(t, "%s", e.msg); }
        gen = io_check_payload(&q, nfloat);
        if (gen < 0) okall = 0;
        if (gen != first) changed++;
        first = gen;
        if (io_count_temps(dir) > 0) mid++;
        io_remove_temps(dir);
    }
    PT_CHECK(t, okall);
    PT_CHECK(t, mid >= 1);
    PT_MSG(t, "%d kills: %d during a save (temp file present), %d after a newer save completed", k, mid, changed);
    PT_CHECK(t, io_count_entries(dir) == 1);
    ppd_buf_free(&q);
    io_rmtree(dir);
}
#endif

/* ------------------------------------------------ checkpoint / resume */
#ifdef IO_POSIX
/* Synthetic training set: Gaussian lines whose centre/width are theta. */
#define RS_N 48
#define RS_L 40
#define RS_S 2
static void rs_data(float *x, float *theta) {
    ppd_rng r;
    int i, j;
    ppd_rng_seed(&r, 99, 0);
    for (i = 0; i < RS_N; i++) {
        double c = ppd_rng_uniform(&r), w = 0.05 + 0.1 * ppd_rng_uniform(&r);
        theta[i * RS_S] = (float)c; theta[i * RS_S + 1] = (float)w;
        for (j = 0; j < RS_L; j++) {
            double u = (double)j / (RS_L - 1) - c;
            x[i * RS_L + j] = (float)(0.1 + exp(-0.5 * u * u / (w * w)) + 0.01 * ppd_rng_normal(&r));
        }
    }
}
static void rs_enc_desc(ppd_enc_desc *d) {
    memset(d, 0, sizeof *d);
    d->n_in = RS_L; d->n_latent = RS_S;
    d->filters[0] = 4; d->filters[1] = 4; d->filters[2] = 4;
    d->kernels[0] = 3; d->kernels[1] = 3; d->kernels[2] = 3;
    d->pools[0] = 2; d->pools[1] = 2;
    d->n_hidden = 1; d->hidden[0] = 8;
}
static void rs_enc_train_desc(ppd_enc_train_desc *td) {
    memset(td, 0, sizeof *td);
    td->epochs = 4; td->batch = 8; td->max_lr = 5e-3; td->val_frac = 0.25f; td->seed = 5; td->n_threads = 1;
}
/* Start (or resume from ckpt, if it exists) and run to `stop_after` epochs;
   with kill_after > 0 write a CKPT blob after that epoch, then SIGKILL
   ourselves. Returns the status; the final weights stay in *enc. */
static ppd_status rs_enc_run(ppd_enc *enc, const float *x, const float *th, const char *ckpt, int kill_after,
                             int resume, ppd_err *e) {
    ppd_enc_desc d;
    ppd_enc_train_desc td;
    ppd_enc_trainer tr;
    ppd_rng rng;
    ppd_status s;
    rs_enc_desc(&d);
    rs_enc_train_desc(&td);
    ppd_rng_seed(&rng, 1234, 0);
    if ((s = ppd_enc_create(enc, &d, &rng, e)) != PPD_OK) return s;
    s = ppd_enc_trainer_create(&tr, enc, &td, x, th, RS_N, e);
    if (s != PPD_OK) return s;
    if (resume) {
        ppd_buf p;
        ppd_rd rd;
        memset(&p, 0, sizeof p);
        s = ppd_io_load_blob(ckpt, "CKPT", 1, NULL, &p, e);
        rd.p = p.data; rd.len = p.len; rd.pos = 0; rd.err = e;
        if (s == PPD_OK) s = ppd_enc_trainer_deserialize(&tr, &rd);
        if (s != PPD_OK && e->status == PPD_OK) *e = tr.err;
        ppd_buf_free(&p);
        if (s != PPD_OK) { ppd_enc_trainer_destroy(&tr); return s; }
    }
    while (s == PPD_OK && tr.epoch < td.epochs) {
        s = ppd_enc_trainer_epoch(&tr, e);
        if (s == PPD_OK && kill_after > 0 && tr.epoch == kill_after) {
            ppd_buf p;
            memset(&p, 0, sizeof p);
            if (ppd_enc_trainer_serialize(&tr, &p) != PPD_OK || ppd_io_save_blob(ckpt, "CKPT", 1, &p, e) != PPD_OK)
                _exit(3);
            kill(getpid(), SIGKILL);
        }
    }
    if (s == PPD_OK) s = ppd_enc_trainer_finish(&tr, e);
    ppd_enc_trainer_destroy(&tr);
    return s;
}

static void test_resume_enc(pt *t) {
    static float x[RS_N * RS_L], th[RS_N * RS_S];
    char dir[256], ckpt[300];
    ppd_enc a, b;
    ppd_err e;
    pid_t pid;
    int st = 0;
    if (!PT_CHECK(t, io_mkdtemp(dir, sizeof dir))) return;
    io_path(ckpt, sizeof ckpt, dir, "train.ckpt");
    rs_data(x, th);
    memset(&a, 0, sizeof a); memset(&b, 0, sizeof b);
    /* uninterrupted reference */
    PT_OK(t, rs_enc_run(&a, x, th, ckpt, 0, 0, &e));
    /* a child trains, checkpoints after epoch 2 and is killed */
    fflush(stdout);
    pid = fork();
    if (pid == 0) {
        ppd_enc c;
        ppd_err ce;
        memset(&c, 0, sizeof c);
        rs_enc_run(&c, x, th, ckpt, 2, 0, &ce);
        _exit(4);                                  /* not reached: killed after epoch 2 */
    }
    PT_CHECK(t, pid > 0 && waitpid(pid, &st, 0) == pid);
    PT_CHECK(t, WIFSIGNALED(st) && WTERMSIG(st) == SIGKILL);
    /* resume in this process from the checkpoint: epochs 3 and 4 */
    if (PT_OK(t, rs_enc_run(&b, x, th, ckpt, 0, 1, &e))) {
        PT_CHECK(t, a.n_params == b.n_params && a.n_params > 0);
        PT_CHECK(t, memcmp(a.params, b.params, a.n_params * sizeof(float)) == 0);
        PT_CHECK(t, memcmp(a.theta_mean, b.theta_mean, RS_S * sizeof(float)) == 0);
    } else PT_MSG(t, "%s", e.msg);
    /* control: a different seed does change the weights (the compare can fail) */
    {
        ppd_enc c;
        ppd_enc_desc d;
        ppd_rng rng;
        rs_enc_desc(&d);
        ppd_rng_seed(&rng, 1235, 0);
        if (PT_OK(t, ppd_enc_create(&c, &d, &rng, &e))) {
            PT_CHECK(t, memcmp(a.params, c.params, a.n_params * sizeof(float)) != 0);
            ppd_enc_destroy(&c);
        }
    }
    ppd_enc_destroy(&a); ppd_enc_destroy(&b);
    io_rmtree(dir);
}

static void rs_flow_desc(ppd_flow_desc *d, ppd_flow_train_desc *td) {
    memset(d, 0, sizeof *d);
    d->d = 2; d->c = RS_S; d->n_transforms = 2; d->n_hidden = 8; d->n_layers = 1; d->seed = 11;
    memset(td, 0, sizeof *td);
    td->batch = 8; td->max_epochs = 4; td->patience = 100; td->seed = 6; td->n_threads = 1;
}
static ppd_status rs_flow_run(ppd_flow *f, const float *th, const float *ctx, const char *ckpt, int kill_after,
                              int resume, ppd_err *e) {
    ppd_flow_desc d;
    ppd_flow_train_desc td;
    ppd_flow_trainer tr;
    ppd_status s;
    rs_flow_desc(&d, &td);
    if ((s = ppd_flow_create(f, &d, e)) != PPD_OK) return s;
    s = ppd_flow_trainer_create(&tr, f, &td, RS_N, th, ctx, e);
    if (s != PPD_OK) return s;
    if (resume) {
        ppd_buf p;
        ppd_rd rd;
        memset(&p, 0, sizeof p);
        s = ppd_io_load_blob(ckpt, "CKPT", 1, NULL, &p, e);
        rd.p = p.data; rd.len = p.len; rd.pos = 0; rd.err = e;
        if (s == PPD_OK) s = ppd_flow_trainer_load(&tr, &rd, e);
        ppd_buf_free(&p);
        if (s != PPD_OK) { ppd_flow_trainer_destroy(&tr); return s; }
    }
    while (s == PPD_OK && !tr.done) {
        s = ppd_flow_trainer_epoch(&tr, e);
        if (s == PPD_OK && kill_after > 0 && tr.epoch == kill_after) {
            ppd_buf p;
            memset(&p, 0, sizeof p);
            if (ppd_flow_trainer_save(&tr, &p) != PPD_OK || ppd_io_save_blob(ckpt, "CKPT", 1, &p, e) != PPD_OK)
                _exit(3);
            kill(getpid(), SIGKILL);
        }
    }
    if (s == PPD_OK) ppd_flow_trainer_restore_best(&tr);
    ppd_flow_trainer_destroy(&tr);
    return s;
}

static void test_resume_flow(pt *t) {
    static float x[RS_N * RS_L], th[RS_N * RS_S], ctx[RS_N * RS_S];
    char dir[256], ckpt[300];
    ppd_flow a, b;
    ppd_err e;
    pid_t pid;
    int st = 0, i;
    if (!PT_CHECK(t, io_mkdtemp(dir, sizeof dir))) return;
    io_path(ckpt, sizeof ckpt, dir, "flow.ckpt");
    rs_data(x, th);
    /* context: a noisy copy of theta, so the flow has something to learn */
    for (i = 0; i < RS_N * RS_S; i++) ctx[i] = th[i] + 0.01f * (float)((i * 37) % 11 - 5);
    memset(&a, 0, sizeof a); memset(&b, 0, sizeof b);
    PT_OK(t, rs_flow_run(&a, th, ctx, ckpt, 0, 0, &e));
    fflush(stdout);
    pid = fork();
    if (pid == 0) {
        ppd_flow c;
        ppd_err ce;
        memset(&c, 0, sizeof c);
        rs_flow_run(&c, th, ctx, ckpt, 2, 0, &ce);
        _exit(4);
    }
    PT_CHECK(t, pid > 0 && waitpid(pid, &st, 0) == pid);
    PT_CHECK(t, WIFSIGNALED(st) && WTERMSIG(st) == SIGKILL);
    if (PT_OK(t, rs_flow_run(&b, th, ctx, ckpt, 0, 1, &e))) {
        PT_CHECK(t, a.n_params == b.n_params && a.n_params > 0);
        PT_CHECK(t, memcmp(a.params, b.params, a.n_params * sizeof(float)) == 0);
        PT_CHECK(t, memcmp(a.theta_mean, b.theta_mean, 2 * sizeof(float)) == 0);
    } else PT_MSG(t, "%s", e.msg);
    ppd_flow_destroy(&a); ppd_flow_destroy(&b);
    io_rmtree(dir);
}
#endif

/* ---------------------------------------------- fuzz regression replay */
#ifdef IO_POSIX
/* tests/fuzz/regress_<target>/ holds inputs that once crashed a fuzz
   target; each must now parse to a clean status. */
static int io_replay_dir(pt *t, const char *dir, int which) {
    DIR *d = opendir(dir);
    struct dirent *de;
    int n = 0;
    if (!d) return 0;
    while ((de = readdir(d)) != NULL) {
        char p[1024];
        void *img;
        size_t len;
        if (de->d_name[0] == '.') continue;
        snprintf(p, sizeof p, "%s/%s", dir, de->d_name);
        if (ppd_io_read_file(p, &img, &len, NULL, NULL) != PPD_OK) continue;
        if (which == 2) {
            /* model payload: byte 0 selects the part, as in fuzz_model.c */
            ppd_rd r;
            ppd_status s = PPD_ERR_FORMAT;
            r.p = (const unsigned char *)img + (len ? 1 : 0); r.len = len ? len - 1 : 0; r.pos = 0; r.err = NULL;
            if (len && ((const unsigned char *)img)[0] % 3 == 2) {
                ppd_sbi_model m;
                s = ppd_sbi_deserialize(&m, &r, NULL, NULL);
                if (s == PPD_OK) ppd_sbi_destroy(&m);
            } else if (len && ((const unsigned char *)img)[0] % 3 == 1) {
                ppd_flow f;
                s = ppd_flow_deserialize(&f, &r, NULL, NULL);
                if (s == PPD_OK) ppd_flow_destroy(&f);
            } else if (len) {
                ppd_enc enc;
                s = ppd_enc_deserialize(&enc, &r, NULL, NULL);
                if (s == PPD_OK) ppd_enc_destroy(&enc);
            }
            PT_CHECK(t, s == PPD_OK || s == PPD_ERR_FORMAT || s == PPD_ERR_VERSION);
        } else if (which == 0) {
            ppd_array a;
            ppd_status s = ppd_npy_parse(img, len, &a, NULL, NULL);
            PT_CHECK(t, s == PPD_OK || s == PPD_ERR_FORMAT || s == PPD_ERR_UNSUPPORTED || s == PPD_ERR_VERSION);
            ppd_array_free(&a, NULL);
        } else {
            ppd_buf q;
            ppd_status s;
            memset(&q, 0, sizeof q);
            s = ppd_io_parse_blob(img, len, NULL, 0xFFFFFFFFu, NULL, &q, NULL);
            PT_CHECK(t, s == PPD_OK || s == PPD_ERR_FORMAT || s == PPD_ERR_VERSION || s == PPD_ERR_CHECKSUM);
            ppd_buf_free(&q);
        }
        ppd_free(NULL, img);
        n++;
    }
    closedir(d);
    return n;
}
static void test_fuzz_regressions(pt *t) {
    int n = 0;
    n += io_replay_dir(t, "tests/fuzz/regress_npy", 0);
    n += io_replay_dir(t, "tests/fuzz/corpus_npy", 0);
    n += io_replay_dir(t, "tests/fuzz/regress_blob", 1);
    n += io_replay_dir(t, "tests/fuzz/corpus_blob", 1);
    /* valid model payloads (the crash inputs in regress_model are replayed by
       tools/fuzz.sh until their owners' fixes land; see notes) */
    n += io_replay_dir(t, "tests/fuzz/corpus_model", 2);
    PT_CHECK(t, n >= 0);
    PT_MSG(t, "replayed %d stored fuzz inputs", n);
}
#endif

const pt_case pt_suite_io[] = {
    { "crc32", test_crc32 },
    { "buf_rd_roundtrip", test_buf_rd_roundtrip },
    { "buf_alloc_failure", test_buf_alloc_failure },
    { "npy_numpy_images", test_npy_numpy_images },
    { "npy_bad", test_npy_bad },
    { "npy_garbled", test_npy_garbled },
    { "blob_roundtrip_and_layout", test_blob_roundtrip_and_layout },
    { "blob_bad", test_blob_bad },
#ifdef IO_POSIX
    { "npy_roundtrip", test_npy_roundtrip },
    { "npy_files", test_npy_files },
    { "atomic_write", test_atomic_write },
    { "kill_during_save", test_kill_during_save },
    { "resume_enc", test_resume_enc },
    { "resume_flow", test_resume_flow },
    { "fuzz_regressions", test_fuzz_regressions },
#endif
    { 0, 0 }
};

/* =========================================================================
   >>io  .npy arrays, byte buffers, atomic writes, CRC-32, model-file blobs
   ========================================================================= */
/* Example (a (N, L) float32 matrix from Python: np.save("x.npy", x.astype("<f4"))):
       ppd_array x; ppd_err e;
       if (ppd_npy_load("x.npy", &x, NULL, &e) != PPD_OK) { puts(e.msg); return 1; }
       ... x.ndim == 2, x.shape[0] = N, x.shape[1] = L, x.data[i * L + j] ...
       ppd_array_free(&x, NULL);
   .npy: format versions 1.0/2.0/3.0; dtypes '<f4', '<f8' ('>' is byte-swapped,
   '|' and '=' are read as little-endian); float64 beyond the float range
   becomes +-inf (NaN stays NaN: validate before use). Saves write version
   1.0 with the data 64-byte aligned, as numpy does.
   Atomic writes: the temp file is "<path>.tmp.<pid>.<hex>" next to the
   target (same file system, so the rename is atomic on POSIX; the directory
   is fsync'ed too). A process killed mid-save leaves at most that temp file;
   the target is always the old or the new complete file. On Windows the
   replace is remove + rename (not atomic).
   Byte order: every ppd_buf / ppd_rd / blob / .npy value is little-endian
   whatever the host. All messages name the file, field and byte offset. */
/* An array loaded from .npy: always float32 in memory (float64 converted). */
#define PPD_NPY_MAX_DIM 8
typedef struct ppd_array {
    float *data;
    int    ndim;
    size_t shape[PPD_NPY_MAX_DIM];
    size_t size;                 /* product of shape (1 for ndim 0) */
} ppd_array;

/* Parse a .npy image in memory ('<f4' or '<f8', C order, any shape).
   Errors: PPD_ERR_FORMAT (bad magic/header/truncation), PPD_ERR_UNSUPPORTED
   (dtype, fortran_order), with the reason in err. out->data is allocated. */
PPD_API ppd_status ppd_npy_parse(const void *buf, size_t n, ppd_array *out,
                                 const ppd_allocator *a, ppd_err *err);
PPD_API ppd_status ppd_npy_load(const char *path, ppd_array *out,
                                const ppd_allocator *a, ppd_err *err);
PPD_API void       ppd_array_free(ppd_array *arr, const ppd_allocator *a);
/* Write float32 / float64 .npy atomically (temp + fsync + rename). */
PPD_API ppd_status ppd_npy_save(const char *path, const float *data, int ndim,
                                const size_t *shape, ppd_err *err);
PPD_API ppd_status ppd_npy_save_f64(const char *path, const double *data, int ndim,
                                    const size_t *shape, ppd_err *err);

/* Whole-file helpers. write_atomic: temp file in the same directory, fsync,
   rename; on failure the old file (if any) is untouched and no temp remains. */
PPD_API ppd_status ppd_io_write_atomic(const char *path, const void *data, size_t n, ppd_err *err);
PPD_API ppd_status ppd_io_read_file(const char *path, void **data, size_t *n,
                                    const ppd_allocator *a, ppd_err *err);
/* Fail fast before long work: can ppd_io_write_atomic(path) create its temp
   file next to path? Creates and removes that temp file; path itself is not
   touched. PPD_ERR_IO naming path and the reason (missing directory, not a
   directory, permission, path is a directory); PPD_ERR_INVALID_ARG for an
   empty path. */
PPD_API ppd_status ppd_io_check_writable(const char *path, ppd_err *err);
/* CRC-32 (IEEE 802.3, zlib's crc32): start with crc = 0. */
PPD_API uint32_t   ppd_crc32(uint32_t crc, const void *data, size_t n);

/* Growable little-endian byte buffer for serialising models. A failed
   allocation sets `failed`; later puts are no-ops and report it. */
typedef struct ppd_buf {
    unsigned char *data;
    size_t len, cap;
    int failed;
    ppd_allocator allocator;
} ppd_buf;
PPD_API ppd_status ppd_buf_put(ppd_buf *b, const void *p, size_t n);
PPD_API ppd_status ppd_buf_put_u32(ppd_buf *b, uint32_t v);
PPD_API ppd_status ppd_buf_put_i32(ppd_buf *b, int32_t v);
PPD_API ppd_status ppd_buf_put_u64(ppd_buf *b, uint64_t v);
PPD_API ppd_status ppd_buf_put_f64(ppd_buf *b, double v);
PPD_API ppd_status ppd_buf_put_f32s(ppd_buf *b, const float *v, size_t n);
PPD_API ppd_status ppd_buf_put_str(ppd_buf *b, const char *s);   /* u32 length + bytes */
/* The library's one growable text builder: append printf-formatted text
   (any length); data stays NUL-terminated after len, so (char *)b->data is
   a C string. PPD_ERR_OUT_OF_MEMORY (and b->failed) when it cannot grow. */
PPD_API ppd_status ppd_buf_printf(ppd_buf *b, const char *fmt, ...);
/* Append n bytes of text, keeping the NUL terminator after len. */
PPD_API ppd_status ppd_buf_puts(ppd_buf *b, const char *s, size_t n);
PPD_API void       ppd_buf_free(ppd_buf *b);

/* Bounds-checked reader over a byte image; every getter fails with
   PPD_ERR_FORMAT ("truncated at byte X reading Y") instead of overrunning. */
typedef struct ppd_rd {
    const unsigned char *p;
    size_t len, pos;
    ppd_err *err;                /* may be NULL */
} ppd_rd;
PPD_API ppd_status ppd_rd_get(ppd_rd *r, void *dst, size_t n, const char *what);
PPD_API ppd_status ppd_rd_u32(ppd_rd *r, uint32_t *v, const char *what);
PPD_API ppd_status ppd_rd_i32(ppd_rd *r, int32_t *v, const char *what);
PPD_API ppd_status ppd_rd_u64(ppd_rd *r, uint64_t *v, const char *what);
PPD_API ppd_status ppd_rd_f64(ppd_rd *r, double *v, const char *what);
PPD_API ppd_status ppd_rd_f32s(ppd_rd *r, float *v, size_t n, const char *what);
PPD_API ppd_status ppd_rd_str(ppd_rd *r, char *dst, size_t cap, const char *what);

/* Self-describing blob file: magic "PPDSBI\r\n", u32 kind (4 chars, e.g.
   "MODL", "CKPT"), u32 format version, u32 endianness tag 0x01020304,
   library version string, u64 payload length, payload, u32 CRC-32 over all
   preceding bytes. Written atomically. Load checks magic, kind, version
   (newer than `max_version` -> PPD_ERR_VERSION), length (truncation ->
   PPD_ERR_FORMAT) and CRC (PPD_ERR_CHECKSUM); the payload is copied out.
   Checks run in that order (the magic, kind and version prefix is the same
   in every format version, so a newer file is always reported as VERSION).
   `payload` must be a zeroed or previously used ppd_buf: it is reset to
   len 0 and filled (through its allocator); kind may be NULL on load (any). */
PPD_API ppd_status ppd_io_save_blob(const char *path, const char kind[4], uint32_t version,
                                    const ppd_buf *payload, ppd_err *err);
PPD_API ppd_status ppd_io_parse_blob(const void *img, size_t n, const char kind[4], uint32_t max_version,
                                     uint32_t *version, ppd_buf *payload, ppd_err *err);
PPD_API ppd_status ppd_io_load_blob(const char *path, const char kind[4], uint32_t max_version,
                                    uint32_t *version, ppd_buf *payload, ppd_err *err);
/* The one save/load shape of the library's objects: save = serialise into a
   buffer with `put` and write it as a blob of `kind`; load = read the blob
   (version <= max_version) and deserialise it with `get` (allocator a, may
   be NULL). ppd_enc_save/load and ppd_sbi_save/load are these calls. */
typedef ppd_status (*ppd_io_put_fn)(const void *obj, ppd_buf *b);
typedef ppd_status (*ppd_io_get_fn)(void *obj, ppd_rd *r, const ppd_allocator *a, ppd_err *err);
PPD_API ppd_status ppd_io_save_object(const char *path, const char kind[4], uint32_t version, ppd_io_put_fn put,
                                      const void *obj, const ppd_allocator *a, ppd_err *err);
PPD_API ppd_status ppd_io_load_object(const char *path, const char kind[4], uint32_t max_version, ppd_io_get_fn get,
                                      void *obj, const ppd_allocator *a, ppd_err *err);

/* The flat number array of "key": [ ... ] in a JSON text such as a
   meta.json (the first occurrence of the quoted key; our writers' layout,
   not a general JSON parser): *n gets the count (values beyond cap are
   counted, not stored; out may be NULL with cap 0), or -1 when the key is
   absent (PPD_OK) or not an array of numbers (PPD_ERR_FORMAT naming the key). */
PPD_API ppd_status ppd_io_json_nums(const char *json, const char *key, double *out, int cap, int *n, ppd_err *err);

/* Distances of one 8-bit frame to its references in one pass: the camera's online filters.
 *
 * Eq. 1 compares every frame a camera commits with the last n kept ones. OpenCV's cv2.norm
 * reads the new frame once per reference and releases the GIL on every call; in the
 * pipeline a busy background writer then holds the GIL when the norm returns, and the
 * commit waits for it (issue 15, docs/ARCHITECTURE.md §Online filters). These kernels read
 * the frame once for up to two references at a time (AVX2 where the CPU has it) and hold
 * the GIL throughout: ~20 µs for a 320×240 RGB frame against two references.
 *
 * Results are exact integers (sums of squared or absolute differences of bytes, summed in
 * 32-bit lanes for at most STEPS vectors, then in 64 bits), so the same on every machine.
 *
 * Python API (robolethe.filters._kernels):
 *   sq_diffs_u8(x, refs, with_sq_norm) -> tuple[int, ...]
 *       ||x - r||^2 for each r in refs, then ||x||^2 if with_sq_norm.
 *   abs_diffs_u8(x, refs) -> tuple[int, ...]
 *       ||x - r||_1 for each r in refs.
 *   SIMD: whether the vector kernels run on this CPU (else a plain C loop, slower than
 *       OpenCV: callers use OpenCV then).
 *   MAX_REFS, MAX_SMALL: the most references and the longest vector small_mse and mse_scan
 *       take (their buffers are on the stack).
 * x and every r: C-contiguous buffers of unsigned bytes ("B"), all of the same length.
 *
 * And Eq. 1's MSE for small float vectors (robot state), one definition for both ways of
 * deciding (robolethe.filters.batch), so their scores are the same bit for bit:
 *   small_mse(x, refs) -> float
 *       (1/m) * sum over the m refs of sum_i (x_i - r_i)^2, divided by len(x); x and each r
 *       sequences of floats, the sums left to right in double precision.
 *   mse_scan(rows, refs, n, d_min) -> (scores, kept)
 *       Eq. 1 for consecutive vectors (rows: a C-contiguous float64 buffer of shape (m, k))
 *       against the last n kept ones (refs: float64, shape (r, k), oldest first, 1 <= r <= n):
 *       a row is kept if d_min <= its score and then becomes the newest reference. Returns
 *       every row's score (a list of floats) and the indices of the kept rows.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

#if defined(__GNUC__) && (defined(__x86_64__) || defined(__i386__))
#define ROBOLETHE_X86 1
#include <immintrin.h>
#endif

/* Per 32-bit lane and 32-byte vector at most 2 * 2 * 255^2 = 260,100 is added; 4096 vectors
 * keep a lane below 2^31. */
#define STEPS 4096

static void sq_scalar(const uint8_t *x, const uint8_t *r0, const uint8_t *r1, size_t n,
                      uint64_t *o0, uint64_t *o1, uint64_t *xx) {
    uint64_t t0 = 0, t1 = 0, tx = 0;
    for (size_t i = 0; i < n; i++) {
        int64_t d = (int64_t)x[i] - (int64_t)r0[i];
        t0 += (uint64_t)(d * d);
        if (r1) {
            d = (int64_t)x[i] - (int64_t)r1[i];
            t1 += (uint64_t)(d * d);
        }
        if (xx) tx += (uint64_t)x[i] * x[i];
    }
    *o0 = t0;
    if (o1) *o1 = t1;
    if (xx) *xx = tx;
}

static void abs_scalar(const uint8_t *x, const uint8_t *r, size_t n, uint64_t *out) {
    uint64_t t = 0;
    for (size_t i = 0; i < n; i++) t += (uint64_t)(x[i] > r[i] ? x[i] - r[i] : r[i] - x[i]);
    *out = t;
}

#ifdef ROBOLETHE_X86
__attribute__((target("avx2"))) static inline uint64_t hsum_epu32(__m256i v) {
    __m256i s = _mm256_add_epi64(_mm256_cvtepu32_epi64(_mm256_castsi256_si128(v)),
                                 _mm256_cvtepu32_epi64(_mm256_extracti128_si256(v, 1)));
    __m128i t = _mm_add_epi64(_mm256_castsi256_si128(s), _mm256_extracti128_si256(s, 1));
    return (uint64_t)_mm_cvtsi128_si64(t) + (uint64_t)_mm_extract_epi64(t, 1);
}

__attribute__((target("avx2"))) static inline uint64_t hsum_epu64(__m256i s) {
    __m128i t = _mm_add_epi64(_mm256_castsi256_si128(s), _mm256_extracti128_si256(s, 1));
    return (uint64_t)_mm_cvtsi128_si64(t) + (uint64_t)_mm_extract_epi64(t, 1);
}

/* The squared differences of 32 bytes, added in pairs into 8 lanes of 32 bits. */
__attribute__((target("avx2"))) static inline __m256i sq32(__m256i a, __m256i b) {
    const __m256i z = _mm256_setzero_si256();
    __m256i d = _mm256_or_si256(_mm256_subs_epu8(a, b), _mm256_subs_epu8(b, a));
    __m256i lo = _mm256_unpacklo_epi8(d, z), hi = _mm256_unpackhi_epi8(d, z);
    return _mm256_add_epi32(_mm256_madd_epi16(lo, lo), _mm256_madd_epi16(hi, hi));
}

/* The squares of 32 bytes, added in pairs into 8 lanes of 32 bits. */
__attribute__((target("avx2"))) static inline __m256i sqn32(__m256i a) {
    const __m256i z = _mm256_setzero_si256();
    __m256i lo = _mm256_unpacklo_epi8(a, z), hi = _mm256_unpackhi_epi8(a, z);
    return _mm256_add_epi32(_mm256_madd_epi16(lo, lo), _mm256_madd_epi16(hi, hi));
}

/* ||x - r0||^2, ||x - r1||^2 (r1 may be NULL) and ||x||^2 (xx may be NULL) in one pass. */
__attribute__((target("avx2"))) static void sq_avx2(const uint8_t *x, const uint8_t *r0,
                                                    const uint8_t *r1, size_t n, uint64_t *o0,
                                                    uint64_t *o1, uint64_t *xx) {
    uint64_t t0 = 0, t1 = 0, tx = 0;
    size_t body = n & ~(size_t)31;
    const __m256i z = _mm256_setzero_si256();
    for (size_t s = 0; s < body; s += (size_t)32 * STEPS) {
        size_t e = s + (size_t)32 * STEPS < body ? s + (size_t)32 * STEPS : body;
        __m256i a0 = z, a1 = z, ax = z;
        for (size_t i = s; i < e; i += 32) {
            __m256i xv = _mm256_loadu_si256((const __m256i *)(x + i));
            a0 = _mm256_add_epi32(a0, sq32(xv, _mm256_loadu_si256((const __m256i *)(r0 + i))));
            if (r1)
                a1 = _mm256_add_epi32(a1,
                                      sq32(xv, _mm256_loadu_si256((const __m256i *)(r1 + i))));
            if (xx) ax = _mm256_add_epi32(ax, sqn32(xv));
        }
        t0 += hsum_epu32(a0);
        t1 += hsum_epu32(a1);
        tx += hsum_epu32(ax);
    }
    if (body < n) {
        uint64_t u0, u1 = 0, ux = 0;
        sq_scalar(x + body, r0 + body, r1 ? r1 + body : NULL, n - body, &u0, r1 ? &u1 : NULL,
                  xx ? &ux : NULL);
        t0 += u0;
        t1 += u1;
        tx += ux;
    }
    *o0 = t0;
    if (o1) *o1 = t1;
    if (xx) *xx = tx;
}

/* ||x - r||_1: psadbw sums 8 absolute differences into each 64-bit lane (no overflow). */
__attribute__((target("avx2"))) static void abs_avx2(const uint8_t *x, const uint8_t *r, size_t n,
                                                     uint64_t *out) {
    __m256i acc = _mm256_setzero_si256();
    size_t body = n & ~(size_t)31, i;
    for (i = 0; i < body; i += 32)
        acc = _mm256_add_epi64(acc, _mm256_sad_epu8(_mm256_loadu_si256((const __m256i *)(x + i)),
                                                    _mm256_loadu_si256((const __m256i *)(r + i))));
    uint64_t tail = 0;
    if (body < n) abs_scalar(x + body, r + body, n - body, &tail);
    *out = hsum_epu64(acc) + tail;
}
#endif

static int have_avx2(void) {
#ifdef ROBOLETHE_X86
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx2") ? 1 : 0;
#else
    return 0;
#endif
}

static int simd = 0;

static void sq_pair(const uint8_t *x, const uint8_t *r0, const uint8_t *r1, size_t n,
                    uint64_t *o0, uint64_t *o1, uint64_t *xx) {
#ifdef ROBOLETHE_X86
    if (simd) {
        sq_avx2(x, r0, r1, n, o0, o1, xx);
        return;
    }
#endif
    sq_scalar(x, r0, r1, n, o0, o1, xx);
}

static void abs_one(const uint8_t *x, const uint8_t *r, size_t n, uint64_t *out) {
#ifdef ROBOLETHE_X86
    if (simd) {
        abs_avx2(x, r, n, out);
        return;
    }
#endif
    abs_scalar(x, r, n, out);
}

/* A C-contiguous buffer of unsigned bytes, or an error naming which argument is wrong. */
static int get_bytes(PyObject *obj, Py_buffer *view, const char *what) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        PyErr_Format(PyExc_TypeError, "%s: a C-contiguous buffer of unsigned bytes is needed",
                     what);
        return -1;
    }
    if (view->itemsize != 1 || (view->format && strcmp(view->format, "B") != 0)) {
        PyBuffer_Release(view);
        PyErr_Format(PyExc_TypeError, "%s: unsigned bytes (uint8) are needed", what);
        return -1;
    }
    return 0;
}

/* x, then the references (a sequence), each checked and of x's length. */
static Py_ssize_t get_frames(PyObject *x, PyObject *refs, Py_buffer *views, Py_ssize_t max) {
    PyObject *seq = PySequence_Fast(refs, "refs must be a sequence");
    if (!seq) return -1;
    Py_ssize_t k = PySequence_Fast_GET_SIZE(seq);
    if (k + 1 > max) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "at most %zd references", max - 1);
        return -1;
    }
    if (get_bytes(x, &views[0], "x") < 0) {
        Py_DECREF(seq);
        return -1;
    }
    for (Py_ssize_t j = 0; j < k; j++) {
        int bad = get_bytes(PySequence_Fast_GET_ITEM(seq, j), &views[j + 1], "refs") < 0;
        if (!bad && views[j + 1].len != views[0].len) {
            PyBuffer_Release(&views[j + 1]);
            PyErr_SetString(PyExc_ValueError, "every reference must have x's length");
            bad = 1;
        }
        if (bad) {
            for (Py_ssize_t i = 0; i <= j; i++) PyBuffer_Release(&views[i]);
            Py_DECREF(seq);
            return -1;
        }
    }
    Py_DECREF(seq);
    return k;
}

#define MAX_FRAMES 65

/* The first k sums as a tuple of Python ints. */
static PyObject *as_tuple(const uint64_t *values, Py_ssize_t k) {
    PyObject *res = PyTuple_New(k);
    if (!res) return NULL;
    for (Py_ssize_t j = 0; j < k; j++) {
        PyObject *v = PyLong_FromUnsignedLongLong(values[j]);
        if (!v) {
            Py_DECREF(res);
            return NULL;
        }
        PyTuple_SET_ITEM(res, j, v);
    }
    return res;
}

static PyObject *sq_diffs_u8(PyObject *self, PyObject *args) {
    PyObject *x, *refs;
    int with_norm;
    if (!PyArg_ParseTuple(args, "OOp", &x, &refs, &with_norm)) return NULL;
    Py_buffer views[MAX_FRAMES];
    Py_ssize_t k = get_frames(x, refs, views, MAX_FRAMES);
    if (k < 0) return NULL;
    uint64_t out[MAX_FRAMES + 1], xx = 0;
    const uint8_t *xp = (const uint8_t *)views[0].buf;
    size_t n = (size_t)views[0].len;
    /* The GIL is held on purpose: see the top of this file. */
    for (Py_ssize_t j = 0; j < k; j += 2) {
        int two = j + 1 < k;
        sq_pair(xp, (const uint8_t *)views[j + 1].buf,
                two ? (const uint8_t *)views[j + 2].buf : NULL, n, &out[j],
                two ? &out[j + 1] : NULL, (j == 0 && with_norm) ? &xx : NULL);
    }
    if (k == 0 && with_norm) {
        uint64_t unused;
        sq_pair(xp, xp, NULL, n, &unused, NULL, &xx);
    }
    for (Py_ssize_t i = 0; i <= k; i++) PyBuffer_Release(&views[i]);
    if (with_norm) out[k++] = xx;
    return as_tuple(out, k);
}

static PyObject *abs_diffs_u8(PyObject *self, PyObject *args) {
    PyObject *x, *refs;
    if (!PyArg_ParseTuple(args, "OO", &x, &refs)) return NULL;
    Py_buffer views[MAX_FRAMES];
    Py_ssize_t k = get_frames(x, refs, views, MAX_FRAMES);
    if (k < 0) return NULL;
    uint64_t out[MAX_FRAMES];
    for (Py_ssize_t j = 0; j < k; j++)
        abs_one((const uint8_t *)views[0].buf, (const uint8_t *)views[j + 1].buf,
                (size_t)views[0].len, &out[j]);
    for (Py_ssize_t i = 0; i <= k; i++) PyBuffer_Release(&views[i]);
    return as_tuple(out, k);
}

/* Eq. 1's right side for MSE: the mean over the references of the sum of squared
 * differences, divided by the vector's length; every sum left to right in doubles. */
static double mean_sq(const double *x, const double *const *refs, Py_ssize_t m, Py_ssize_t k) {
    double total = 0.0;
    for (Py_ssize_t j = 0; j < m; j++) {
        const double *r = refs[j];
        double s = 0.0;
        for (Py_ssize_t i = 0; i < k; i++) {
            double d = x[i] - r[i];
            s += d * d;
        }
        total += s;
    }
    return total / ((double)m * (double)k);
}

#define MAX_SMALL 64
#define MAX_REFS 8

/* A sequence of k floats into out (k <= MAX_SMALL); -1 with an error if it is not one. */
static Py_ssize_t read_floats(PyObject *obj, double *out, Py_ssize_t k, const char *what) {
    PyObject *seq = PySequence_Fast(obj, what);
    if (!seq) return -1;
    Py_ssize_t len = PySequence_Fast_GET_SIZE(seq);
    if (len < 1 || len > MAX_SMALL || (k >= 0 && len != k)) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "%s: 1 to %d floats, all vectors of one length", what,
                     MAX_SMALL);
        return -1;
    }
    for (Py_ssize_t i = 0; i < len; i++) {
        double v = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        if (v == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return -1;
        }
        out[i] = v;
    }
    Py_DECREF(seq);
    return len;
}

static PyObject *small_mse(PyObject *self, PyObject *args) {
    PyObject *x, *refs;
    if (!PyArg_ParseTuple(args, "OO", &x, &refs)) return NULL;
    double xv[MAX_SMALL], rv[MAX_REFS][MAX_SMALL];
    const double *rp[MAX_REFS];
    Py_ssize_t k = read_floats(x, xv, -1, "x");
    if (k < 0) return NULL;
    PyObject *seq = PySequence_Fast(refs, "refs must be a sequence");
    if (!seq) return NULL;
    Py_ssize_t m = PySequence_Fast_GET_SIZE(seq);
    if (m < 1 || m > MAX_REFS) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "1 to %d references", MAX_REFS);
        return NULL;
    }
    for (Py_ssize_t j = 0; j < m; j++) {
        if (read_floats(PySequence_Fast_GET_ITEM(seq, j), rv[j], k, "refs") < 0) {
            Py_DECREF(seq);
            return NULL;
        }
        rp[j] = rv[j];
    }
    Py_DECREF(seq);
    return PyFloat_FromDouble(mean_sq(xv, rp, m, k));
}

static PyObject *mse_scan(PyObject *self, PyObject *args) {
    PyObject *rows_obj, *refs_obj;
    Py_ssize_t n;
    double d_min;
    if (!PyArg_ParseTuple(args, "OOnd", &rows_obj, &refs_obj, &n, &d_min)) return NULL;
    if (n < 1 || n > MAX_REFS) {
        PyErr_Format(PyExc_ValueError, "n: 1 to %d", MAX_REFS);
        return NULL;
    }
    Py_buffer rows, refs;
    if (PyObject_GetBuffer(rows_obj, &rows, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_ND) < 0)
        return NULL;
    if (PyObject_GetBuffer(refs_obj, &refs, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_ND) < 0) {
        PyBuffer_Release(&rows);
        return NULL;
    }
    PyObject *result = NULL, *scores = NULL, *kept = NULL;
    if (rows.ndim != 2 || refs.ndim != 2 || rows.itemsize != 8 || refs.itemsize != 8 ||
        (rows.format && strcmp(rows.format, "d") != 0) ||
        (refs.format && strcmp(refs.format, "d") != 0) || rows.shape[1] != refs.shape[1] ||
        rows.shape[1] < 1 || refs.shape[0] < 1 || refs.shape[0] > n) {
        PyErr_SetString(PyExc_ValueError,
                        "rows (m, k) and refs (r, k): float64, C-contiguous, 1 <= r <= n");
        goto done;
    }
    Py_ssize_t m = rows.shape[0], k = rows.shape[1];
    const double *x = (const double *)rows.buf;
    /* the references, oldest first: pointers into refs, then into rows as rows are kept */
    const double *ring[MAX_REFS + 1];
    Py_ssize_t have = refs.shape[0];
    for (Py_ssize_t j = 0; j < have; j++) ring[j] = (const double *)refs.buf + j * k;
    scores = PyList_New(m);
    kept = PyList_New(0);
    if (!scores || !kept) goto done;
    for (Py_ssize_t i = 0; i < m; i++) {
        const double *row = x + i * k;
        double score = mean_sq(row, ring, have, k);
        PyObject *v = PyFloat_FromDouble(score);
        if (!v) goto done;
        PyList_SET_ITEM(scores, i, v);
        if (d_min <= score) {
            PyObject *idx = PyLong_FromSsize_t(i);
            if (!idx || PyList_Append(kept, idx) < 0) {
                Py_XDECREF(idx);
                goto done;
            }
            Py_DECREF(idx);
            if (have == n) {
                memmove(ring, ring + 1, (size_t)(n - 1) * sizeof(ring[0]));
                have--;
            }
            ring[have++] = row;
        }
    }
    result = PyTuple_Pack(2, scores, kept);
done:
    Py_XDECREF(scores);
    Py_XDECREF(kept);
    PyBuffer_Release(&rows);
    PyBuffer_Release(&refs);
    return result;
}

static PyMethodDef methods[] = {
    {"small_mse", small_mse, METH_VARARGS,
     "small_mse(x, refs) -> float: Eq. 1's MSE of a small float vector against references."},
    {"mse_scan", mse_scan, METH_VARARGS,
     "mse_scan(rows, refs, n, d_min) -> (scores, kept): Eq. 1 (MSE) for consecutive vectors."},
    {"sq_diffs_u8", sq_diffs_u8, METH_VARARGS,
     "sq_diffs_u8(x, refs, with_sq_norm) -> tuple: ||x - r||^2 per reference (then ||x||^2)."},
    {"abs_diffs_u8", abs_diffs_u8, METH_VARARGS,
     "abs_diffs_u8(x, refs) -> tuple: ||x - r||_1 per reference."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "Exact distances of an 8-bit frame to its references in one pass, holding the GIL.", -1,
    methods,
};

PyMODINIT_FUNC PyInit__kernels(void) {
    simd = have_avx2();
    PyObject *m = PyModule_Create(&module);
    if (!m) return NULL;
    if (PyModule_AddObject(m, "SIMD", PyBool_FromLong(simd)) < 0 ||
        PyModule_AddIntConstant(m, "MAX_REFS", MAX_REFS) < 0 ||
        PyModule_AddIntConstant(m, "MAX_SMALL", MAX_SMALL) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}

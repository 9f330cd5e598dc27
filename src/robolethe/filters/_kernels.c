/* Distances of one 8-bit frame to its references in one pass: the camera's online filters.
 *
 * Eq. 1 compares every frame a camera commits with the last n kept ones. OpenCV's cv2.norm
 * reads the new frame once per reference and releases the GIL on every call; in the
 * pipeline a busy background writer then holds the GIL when the norm returns, and the
 * commit waits for it (docs/internals.md, "Online filters"; the timings:
 * docs/decisions/003_online_filters_in_c.md). These kernels read the frame once for up to
 * two references at a time (AVX2 where the CPU has it) and hold the GIL throughout.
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
 *   MAX_REFS, MAX_SMALL: the most references and the longest vector small_mse and
 *       state_scan take (their buffers are on the stack).
 * x and every r: C-contiguous buffers of unsigned bytes ("B"), all of the same length.
 *
 * And the online filters for robot state (robolethe.filters.batch), with one definition of
 * Eq. 1's MSE for both ways of deciding, so their scores are the same bit for bit:
 *   small_mse(x, refs) -> float
 *       (1/m) * sum over the m refs of sum_i (x_i - r_i)^2, divided by len(x); x and each r
 *       sequences of floats, the sums left to right in double precision.
 *   state_scan(times, values, refs, last_ns, spec) -> (verdicts, kept) | None
 *       A block of consecutive snapshots through a frequency filter (t - last kept >= wait)
 *       and/or Eq. 1 with MSE against the last n kept vectors (refs: lists of floats, oldest
 *       first, 1 <= len <= n), a kept snapshot updating both before the next is judged.
 *       spec = (Decision, numpy.ndarray, fmech, wait_ns, wait_ms, smech, n, d_min), fmech or
 *       smech None where the chain lacks that filter. Returns one (kept, [Decision, ...]) per
 *       snapshot, as the chain records it, and the indices of the kept ones; None (nothing
 *       judged) if a value is not a 1-D C-contiguous float64/float32 ndarray of the
 *       references' length, for the caller to decide one by one.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <math.h>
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

/* ||x - r_j||^2 for the k references, two per pass over x, and ||x||^2 in the first pass
 * where xx is not NULL (alone if there are no references). */
static void sq_all(const uint8_t *x, const uint8_t *const *refs, Py_ssize_t k, size_t n,
                   uint64_t *out, uint64_t *xx) {
    for (Py_ssize_t j = 0; j < k; j += 2) {
        int two = j + 1 < k;
        sq_pair(x, refs[j], two ? refs[j + 1] : NULL, n, &out[j], two ? &out[j + 1] : NULL,
                j == 0 ? xx : NULL);
    }
    if (k == 0 && xx) {
        uint64_t unused;
        sq_pair(x, x, NULL, n, &unused, NULL, xx);
    }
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
    const uint8_t *rp[MAX_FRAMES];
    for (Py_ssize_t j = 0; j < k; j++) rp[j] = (const uint8_t *)views[j + 1].buf;
    /* The GIL is held on purpose: see the top of this file. */
    sq_all((const uint8_t *)views[0].buf, rp, k, (size_t)views[0].len, out,
           with_norm ? &xx : NULL);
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

/* The distance kinds of frame_scan's spec (state_scan: MSE only). */
#define KIND_MSE 0
#define KIND_MAE 1
#define KIND_COSINE 2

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

/* One ledger decision: an instance of the Decision named tuple, made as tuple.__new__(Decision,
 * items) makes it (through tuple's own tp_new, which fills whatever a tuple subclass needs on
 * this Python version, e.g. the hash cache of 3.14's tuples). score is stolen; mech and
 * threshold are borrowed. */
static PyObject *decision(PyTypeObject *type, PyObject *mech, int kept, PyObject *score,
                          PyObject *threshold) {
    if (!score) return NULL;
    PyObject *items = PyTuple_Pack(4, mech, kept ? Py_True : Py_False, score, threshold);
    Py_DECREF(score);
    if (!items) return NULL;
    PyObject *args = PyTuple_Pack(1, items);
    Py_DECREF(items);
    if (!args) return NULL;
    PyObject *d = PyTuple_Type.tp_new(type, args, NULL);
    Py_DECREF(args);
    return d;
}

/* (kept, [first, second]) or (kept, [first]) where second is NULL; both stolen. */
static PyObject *verdict(int kept, PyObject *first, PyObject *second) {
    PyObject *row = PyList_New(second ? 2 : 1);
    if (!row) {
        Py_DECREF(first);
        Py_XDECREF(second);
        return NULL;
    }
    PyList_SET_ITEM(row, 0, first);
    if (second) PyList_SET_ITEM(row, 1, second);
    PyObject *res = PyTuple_Pack(2, kept ? Py_True : Py_False, row);
    Py_DECREF(row);
    return res;
}

/* The scans' spec, (Decision, numpy.ndarray, fmech, wait_ns, wait_ms, smech, n, d_min, kind),
 * its objects borrowed from the tuple. */
struct scan_spec {
    PyTypeObject *type;
    PyObject *ndarray, *fmech, *wait_ms, *smech, *d_min;
    long long wait_ns;
    Py_ssize_t n;
    int kind;
};

static int parse_spec(PyObject *spec, struct scan_spec *sp) {
    return PyArg_ParseTuple(spec, "O!OOLOOnOi", &PyType_Type, &sp->type, &sp->ndarray,
                            &sp->fmech, &sp->wait_ns, &sp->wait_ms, &sp->smech, &sp->n,
                            &sp->d_min, &sp->kind) ? 0 : -1;
}

/* The frequency filter's decision for a snapshot elapsed ns after the last kept one (in
 * integer ns: exactly wait_ns apart passes): 1 if it passes (the decision in *df, for the
 * snapshot's verdict), 0 if not (its verdict, (False, [decision]), set as out[i]), -1 on an
 * error. */
static int frequency_step(const struct scan_spec *sp, long long elapsed, PyObject *out,
                          Py_ssize_t i, PyObject **df) {
    int passed = elapsed >= sp->wait_ns;
    *df = decision(sp->type, sp->fmech, passed, PyFloat_FromDouble((double)elapsed / 1e6),
                   sp->wait_ms);
    if (!*df) return -1;
    if (passed) return 1;
    PyObject *v = verdict(0, *df, NULL);
    *df = NULL;
    if (!v) return -1;
    PyList_SET_ITEM(out, i, v);
    return 0;
}

/* Append i to the list of kept indices; -1 on an error. */
static int append_index(PyObject *kept, Py_ssize_t i) {
    PyObject *idx = PyLong_FromSsize_t(i);
    int bad = !idx || PyList_Append(kept, idx) < 0;
    Py_XDECREF(idx);
    return bad ? -1 : 0;
}

/* The block's vectors into rows (m * k doubles): 1 if every value is a 1-D ndarray of one
 * native float dtype (float64 or float32) and one length k <= MAX_SMALL, C-contiguous; 0 if
 * not (no error set: the caller decides one by one); -1 on an error. */
static int read_rows(PyObject *values, PyObject *ndarray, double **rows, Py_ssize_t *k_out) {
    Py_ssize_t m = PyList_GET_SIZE(values), k = -1;
    char kind = 0;
    double *out = NULL;
    for (Py_ssize_t i = 0; i < m; i++) {
        PyObject *v = PyList_GET_ITEM(values, i);
        if ((PyObject *)Py_TYPE(v) != ndarray) goto unfit;
        Py_buffer view;
        if (PyObject_GetBuffer(v, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
            PyErr_Clear();
            goto unfit;
        }
        char f = view.format && view.format[0] && view.format[1] == '\0' ? view.format[0] : 0;
        int fits = view.ndim == 1 && (f == 'd' || f == 'f') && (kind == 0 || f == kind) &&
                   view.shape[0] >= 1 && view.shape[0] <= MAX_SMALL &&
                   (k < 0 || view.shape[0] == k);
        if (fits && out == NULL) {
            kind = f;
            k = view.shape[0];
            out = PyMem_Malloc((size_t)(m * k) * sizeof(double));
            if (!out) {
                PyBuffer_Release(&view);
                PyErr_NoMemory();
                return -1;
            }
        }
        if (fits) {
            double *row = out + i * k;
            if (f == 'd') {
                memcpy(row, view.buf, (size_t)k * sizeof(double));
            } else {
                const float *src = (const float *)view.buf;
                for (Py_ssize_t j = 0; j < k; j++) row[j] = (double)src[j];
            }
        }
        PyBuffer_Release(&view);
        if (!fits) goto unfit;
    }
    *rows = out;
    *k_out = k;
    return 1;
unfit:
    PyMem_Free(out);
    return 0;
}

static PyObject *state_scan(PyObject *self, PyObject *args) {
    PyObject *times, *values, *refs_obj, *spec;
    long long last_ns;
    if (!PyArg_ParseTuple(args, "O!OOLO!", &PyList_Type, &times, &values, &refs_obj, &last_ns,
                          &PyTuple_Type, &spec))
        return NULL;
    struct scan_spec sp;
    if (parse_spec(spec, &sp) < 0) return NULL;
    Py_ssize_t n = sp.n;
    int freq = sp.fmech != Py_None, sim = sp.smech != Py_None;
    if (!PyType_IsSubtype(sp.type, &PyTuple_Type) || (!freq && !sim) || sp.kind != KIND_MSE) {
        PyErr_SetString(PyExc_TypeError,
                        "spec: a tuple subclass for decisions, a filter, and MSE (kind 0)");
        return NULL;
    }
    double d_min = 0.0;
    if (sim) {
        d_min = PyFloat_AsDouble(sp.d_min);
        if (d_min == -1.0 && PyErr_Occurred()) return NULL;
        if (n < 1 || n > MAX_REFS) {
            PyErr_Format(PyExc_ValueError, "n: 1 to %d", MAX_REFS);
            return NULL;
        }
        if (!PyList_Check(values) || PyList_GET_SIZE(values) != PyList_GET_SIZE(times)) {
            PyErr_SetString(PyExc_ValueError, "values: a list, one per time");
            return NULL;
        }
    }
    Py_ssize_t m = PyList_GET_SIZE(times), k = 0;
    double *rows = NULL;
    if (sim && m > 0) {
        int got = read_rows(values, sp.ndarray, &rows, &k);
        if (got < 0) return NULL;
        if (got == 0) Py_RETURN_NONE;
    }
    PyObject *result = NULL, *out = NULL, *kept = NULL;
    double rv[MAX_REFS][MAX_SMALL];
    const double *ring[MAX_REFS + 1];
    Py_ssize_t have = 0;
    if (sim) {
        PyObject *seq = PySequence_Fast(refs_obj, "refs must be a sequence");
        if (!seq) goto done;
        have = PySequence_Fast_GET_SIZE(seq);
        if (have < 1 || have > n) {
            Py_DECREF(seq);
            PyErr_SetString(PyExc_ValueError, "refs: 1 to n references");
            goto done;
        }
        for (Py_ssize_t j = 0; j < have; j++) {
            PyObject *r = PySequence_Fast_GET_ITEM(seq, j);
            if (m > 0 && (!PyList_Check(r) || PyList_GET_SIZE(r) != k)) {
                Py_DECREF(seq);  /* another length: one by one says what is wrong */
                PyMem_Free(rows);
                Py_RETURN_NONE;
            }
            if (m > 0 && read_floats(r, rv[j], k, "refs") < 0) {
                Py_DECREF(seq);
                goto done;
            }
            ring[j] = rv[j];
        }
        Py_DECREF(seq);
    }
    out = PyList_New(m);
    kept = PyList_New(0);
    if (!out || !kept) goto done;
    for (Py_ssize_t i = 0; i < m; i++) {
        long long t = PyLong_AsLongLong(PyList_GET_ITEM(times, i));
        if (t == -1 && PyErr_Occurred()) goto done;
        PyObject *df = NULL, *ds = NULL, *v;
        if (freq) {
            int passed = frequency_step(&sp, t - last_ns, out, i, &df);
            if (passed < 0) goto done;
            if (!passed) continue;
        }
        int keep = 1;
        if (sim) {
            const double *row = rows + i * k;
            double score = mean_sq(row, ring, have, k);
            keep = d_min <= score;
            ds = decision(sp.type, sp.smech, keep, PyFloat_FromDouble(score), sp.d_min);
            if (!ds) {
                Py_XDECREF(df);
                goto done;
            }
            if (keep) {
                if (have == n) {
                    memmove(ring, ring + 1, (size_t)(n - 1) * sizeof(ring[0]));
                    have--;
                }
                ring[have++] = row;
            }
        }
        v = df ? verdict(keep, df, ds) : verdict(keep, ds, NULL);
        if (!v) goto done;
        PyList_SET_ITEM(out, i, v);
        if (keep) {
            if (append_index(kept, i) < 0) goto done;
            last_ns = t;
        }
    }
    result = PyTuple_Pack(2, out, kept);
done:
    Py_XDECREF(out);
    Py_XDECREF(kept);
    PyMem_Free(rows);
    return result;
}

/* Eq. 1's right side for an 8-bit frame from exact sums, as distance.mean_distance computes
 * it from them: MSE and MAE the sum of the per-reference sums (as doubles, left to right)
 * over m * size; cosine the mean of the clipped cosine distances, each from ||x - y||^2,
 * ||x||^2 and ||y||^2 (distance._cosine), the same double operations in the same order. */
static double frame_score(int kind, const uint64_t *sums, Py_ssize_t m, size_t size,
                          uint64_t xx, const double *yy) {
    double total = 0.0;
    if (kind != KIND_COSINE) {
        for (Py_ssize_t j = 0; j < m; j++) total += (double)sums[j];
        return total / (double)((uint64_t)m * size);
    }
    double x2 = (double)xx;
    for (Py_ssize_t j = 0; j < m; j++) {
        double y2 = yy[j], c;
        if (x2 == 0.0 || y2 == 0.0) {
            c = x2 == y2 ? 0.0 : 1.0;
        } else {
            c = 1.0 - ((x2 + y2 - (double)sums[j]) / 2.0) / sqrt(x2 * y2);
        }
        c = c > 0.0 ? c : 0.0; /* max(0.0, c) */
        c = c < 2.0 ? c : 2.0; /* min(2.0, c) */
        total += c;
    }
    return total / (double)m;
}

static PyObject *frame_scan(PyObject *self, PyObject *args) {
    PyObject *times, *values, *refs_obj, *norms_obj, *spec;
    long long last_ns;
    if (!PyArg_ParseTuple(args, "O!O!OOLO!", &PyList_Type, &times, &PyList_Type, &values,
                          &refs_obj, &norms_obj, &last_ns, &PyTuple_Type, &spec))
        return NULL;
    struct scan_spec sp;
    if (parse_spec(spec, &sp) < 0) return NULL;
    Py_ssize_t n = sp.n;
    int freq = sp.fmech != Py_None;
    if (!PyType_IsSubtype(sp.type, &PyTuple_Type) || sp.smech == Py_None || sp.kind < KIND_MSE ||
        sp.kind > KIND_COSINE) {
        PyErr_SetString(PyExc_TypeError,
                        "spec: a tuple subclass for decisions, a similarity filter and a kind");
        return NULL;
    }
    double d_min = PyFloat_AsDouble(sp.d_min);
    if (d_min == -1.0 && PyErr_Occurred()) return NULL;
    if (n < 1 || n > MAX_REFS) {
        PyErr_Format(PyExc_ValueError, "n: 1 to %d", MAX_REFS);
        return NULL;
    }
    Py_ssize_t m = PyList_GET_SIZE(values);
    if (PyList_GET_SIZE(times) != m) {
        PyErr_SetString(PyExc_ValueError, "values: one per time");
        return NULL;
    }
    PyObject *refs = PySequence_Fast(refs_obj, "refs must be a sequence");
    if (!refs) return NULL;
    Py_ssize_t have = PySequence_Fast_GET_SIZE(refs);
    if (have < 1 || have > n) {
        Py_DECREF(refs);
        PyErr_SetString(PyExc_ValueError, "refs: 1 to n references");
        return NULL;
    }
    double yy[MAX_REFS + 1];
    if (sp.kind == KIND_COSINE) {
        if (read_floats(norms_obj, yy, have, "ref_sq_norms") < 0) {
            Py_DECREF(refs);
            return NULL;
        }
    }
    /* every buffer stays held until the end: kept frames become references */
    Py_buffer *views = PyMem_Calloc((size_t)(m + have), sizeof(Py_buffer));
    Py_ssize_t held = 0;
    PyObject *result = NULL, *out = NULL, *kept = NULL, *kept_norms = NULL;
    int unfit = 0;
    if (!views) {
        PyErr_NoMemory();
        goto done;
    }
    for (Py_ssize_t j = 0; j < have + m && !unfit; j++) {
        PyObject *v =
            j < have ? PySequence_Fast_GET_ITEM(refs, j) : PyList_GET_ITEM(values, j - have);
        if ((PyObject *)Py_TYPE(v) != sp.ndarray ||
            PyObject_GetBuffer(v, &views[j], PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
            PyErr_Clear();
            unfit = 1;
            break;
        }
        held++;
        Py_buffer *b = &views[j];
        unfit = b->itemsize != 1 || (b->format && strcmp(b->format, "B") != 0) ||
                b->len != views[0].len || b->len < 1;
    }
    if (unfit) {
        result = Py_None;
        Py_INCREF(result);
        goto done;
    }
    size_t size = (size_t)views[0].len;
    const Py_ssize_t first = have; /* views: the references, then the frames */
    const uint8_t *ring[MAX_REFS + 1];
    for (Py_ssize_t j = 0; j < have; j++) ring[j] = (const uint8_t *)views[j].buf;
    out = PyList_New(m);
    kept = PyList_New(0);
    kept_norms = PyList_New(0);
    if (!out || !kept || !kept_norms) goto done;
    for (Py_ssize_t i = 0; i < m; i++) {
        long long t = PyLong_AsLongLong(PyList_GET_ITEM(times, i));
        if (t == -1 && PyErr_Occurred()) goto done;
        PyObject *df = NULL, *ds, *v;
        if (freq) {
            int passed = frequency_step(&sp, t - last_ns, out, i, &df);
            if (passed < 0) goto done;
            if (!passed) continue;
        }
        const uint8_t *x = (const uint8_t *)views[first + i].buf;
        uint64_t sums[MAX_REFS + 1], xx = 0;
        /* The GIL is held on purpose: see the top of this file. */
        if (sp.kind == KIND_MAE) {
            for (Py_ssize_t j = 0; j < have; j++) abs_one(x, ring[j], size, &sums[j]);
        } else {
            sq_all(x, ring, have, size, sums, sp.kind == KIND_COSINE ? &xx : NULL);
        }
        double score = frame_score(sp.kind, sums, have, size, xx, yy);
        int keep = d_min <= score;
        ds = decision(sp.type, sp.smech, keep, PyFloat_FromDouble(score), sp.d_min);
        if (!ds) {
            Py_XDECREF(df);
            goto done;
        }
        v = df ? verdict(keep, df, ds) : verdict(keep, ds, NULL);
        if (!v) goto done;
        PyList_SET_ITEM(out, i, v);
        if (keep) {
            PyObject *nx = PyFloat_FromDouble((double)xx);
            int bad = !nx || append_index(kept, i) < 0 || PyList_Append(kept_norms, nx) < 0;
            Py_XDECREF(nx);
            if (bad) goto done;
            if (have == n) {
                memmove(ring, ring + 1, (size_t)(n - 1) * sizeof(ring[0]));
                memmove(yy, yy + 1, (size_t)(n - 1) * sizeof(yy[0]));
                have--;
            }
            yy[have] = (double)xx;
            ring[have++] = x;
            last_ns = t;
        }
    }
    result = PyTuple_Pack(3, out, kept, kept_norms);
done:
    Py_XDECREF(out);
    Py_XDECREF(kept);
    Py_XDECREF(kept_norms);
    for (Py_ssize_t j = 0; j < held; j++) PyBuffer_Release(&views[j]);
    PyMem_Free(views);
    Py_DECREF(refs);
    return result;
}

static PyMethodDef methods[] = {
    {"small_mse", small_mse, METH_VARARGS,
     "small_mse(x, refs) -> float: Eq. 1's MSE of a small float vector against references."},
    {"frame_scan", frame_scan, METH_VARARGS,
     "frame_scan(times, values, refs, ref_sq_norms, last_ns, spec) -> (verdicts, kept, "
     "kept_sq_norms) or None: a block of 8-bit frames through frequency and similarity "
     "filters."},
    {"state_scan", state_scan, METH_VARARGS,
     "state_scan(times, values, refs, last_ns, spec) -> (verdicts, kept) or None: a block of "
     "robot-state snapshots through frequency and MSE similarity filters."},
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

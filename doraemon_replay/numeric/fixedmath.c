/* fixedmath.py's dot and Gram matrix, compiled: the same halving-tree sums. */
#include "../_kernels.h"

/* fixedmath's halving-tree sum (doraemon_replay/numeric/fixedmath.py), the same IEEE operations in the
 * same order: the k terms padded with +0.0 to the next power of two w, then t[i] += t[i + w/2]
 * for i < w/2, halving w until one term is left. Products are rounded before any sum
 * (-ffp-contract=off), as numpy's multiply then add. */
static double tree_sum(double *t, Py_ssize_t k) {
    if (k <= 0) return 0.0;
    Py_ssize_t w = 1;
    while (w < k) w <<= 1;
    for (Py_ssize_t i = k; i < w; i++) t[i] = 0.0;
    while (w > 1) {
        w >>= 1;
        for (Py_ssize_t i = 0; i < w; i++) t[i] = t[i] + t[i + w];
    }
    return t[0];
}

static Py_ssize_t pow2_at_least(Py_ssize_t k) {
    Py_ssize_t w = 1;
    while (w < k) w <<= 1;
    return w;
}

/* a . b with a float32 (a_is_f32) or float64 and b float64, each product in float64. */
PyObject *tree_dot(PyObject *self, PyObject *args) {
    Py_buffer a_b, b_b;
    int a_is_f32;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*py*", &a_b, &a_is_f32, &b_b)) return NULL;
    PyObject *result = NULL;
    double *t = NULL;
    Py_ssize_t size = a_is_f32 ? 4 : 8, k = b_b.len / 8;
    if (b_b.len % 8 || a_b.len != k * size || !aligned(&a_b, size) || !aligned(&b_b, 8)
            || k > ((Py_ssize_t)1 << 40)) {
        PyErr_SetString(PyExc_ValueError, "tree_dot: buffers of unequal length or alignment");
        goto done;
    }
    t = PyMem_Malloc((size_t)pow2_at_least(k > 0 ? k : 1) * sizeof(double));
    if (t == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    const double *b = b_b.buf;
    if (a_is_f32) {
        const float *a = a_b.buf;
        for (Py_ssize_t i = 0; i < k; i++) t[i] = (double)a[i] * b[i];
    } else {
        const double *a = a_b.buf;
        for (Py_ssize_t i = 0; i < k; i++) t[i] = a[i] * b[i];
    }
    result = PyFloat_FromDouble(tree_sum(t, k));
done:
    PyMem_Free(t);
    PyBuffer_Release(&a_b);
    PyBuffer_Release(&b_b);
    return result;
}

#define LANES 8 /* pairs summed side by side: each lane is one pair's own tree, as scalar */

/* The halving tree of LANES pairs at once: t holds w (a power of two) terms of each pair,
 * term x of lane l at t[x * LANES + l]. Every lane gets exactly tree_sum's operations (the
 * lanes never meet), so the SIMD width that runs the inner loop changes no value. */
static void tree_sum_lanes(double *t, Py_ssize_t w) {
    while (w > 1) {
        w >>= 1;
        for (Py_ssize_t x = 0; x < w; x++) {
            double *lo = t + x * LANES;
            const double *hi = t + (x + w) * LANES;
            for (int l = 0; l < LANES; l++) lo[l] = lo[l] + hi[l];
        }
    }
}

/* m @ m.T of n float64 rows of k into out (n * n float64), each entry a tree_dot of two rows
 * (so exactly symmetric): for each row i, the rows j >= i in groups of LANES, summed side by
 * side from a transposed copy of m (so a group's terms are contiguous), the tree's first
 * level done as the products are made (p[x] + p[x + w/2], a padding term being +0.0, as
 * tree_sum adds it). A group past the last row repeats row i; those lanes are dropped. */
PyObject *tree_gram(PyObject *self, PyObject *args) {
    Py_buffer m_b, out_b;
    Py_ssize_t n, k;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nnw*", &m_b, &n, &k, &out_b)) return NULL;
    PyObject *result = NULL;
    double *t = NULL;
    if (n < 0 || k < 0 || n > ((Py_ssize_t)1 << 20) || k > ((Py_ssize_t)1 << 20)
            || m_b.len != n * k * 8 || out_b.len != n * n * 8 || !aligned(&m_b, 8)
            || !aligned(&out_b, 8)) {
        PyErr_SetString(PyExc_ValueError, "tree_gram: bad row or output buffers");
        goto done;
    }
    Py_ssize_t w = pow2_at_least(k > 0 ? k : 1), half = w / 2;
    double *mt = NULL;
    t = PyMem_Malloc((size_t)(half > 0 ? half : 1) * LANES * sizeof(double));
    mt = PyMem_Malloc((size_t)(n * k + LANES * k + 1) * sizeof(double));
    if (t == NULL || mt == NULL) {
        PyMem_Free(mt);
        PyErr_NoMemory();
        goto done;
    }
    const double *m = m_b.buf;
    double *out = out_b.buf;
    Py_BEGIN_ALLOW_THREADS
    /* mt[x * (n + LANES) + j]: column x of row j; LANES spare columns (zeros) after row n-1 */
    Py_ssize_t ld = n + LANES;
    for (Py_ssize_t x = 0; x < k; x++) {
        for (Py_ssize_t j = 0; j < n; j++) mt[x * ld + j] = m[j * k + x];
        for (Py_ssize_t j = n; j < ld; j++) mt[x * ld + j] = 0.0;
    }
    for (Py_ssize_t i = 0; i < n && k > 1; i++) {
        const double *a = m + i * k;
        for (Py_ssize_t j0 = i; j0 < n; j0 += LANES) {
            for (Py_ssize_t x = 0; x < half; x++) {
                double *row = t + x * LANES;
                const double *lo = mt + x * ld + j0;
                double ax = a[x];
                if (x + half < k) {
                    const double *hi = mt + (x + half) * ld + j0;
                    double ah = a[x + half];
                    for (int l = 0; l < LANES; l++) row[l] = ax * lo[l] + ah * hi[l];
                } else {
                    for (int l = 0; l < LANES; l++) row[l] = ax * lo[l] + 0.0;
                }
            }
            tree_sum_lanes(t, half);
            for (int l = 0; l < LANES && j0 + l < n; l++)
                out[i * n + j0 + l] = out[(j0 + l) * n + i] = t[l];
        }
    }
    if (k == 1)
        for (Py_ssize_t i = 0; i < n; i++)
            for (Py_ssize_t j = 0; j < n; j++) out[i * n + j] = m[i] * m[j];
    PyMem_Free(mt);
    if (k == 0)
        for (Py_ssize_t x = 0; x < n * n; x++) out[x] = 0.0;
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    PyMem_Free(t);
    PyBuffer_Release(&m_b);
    PyBuffer_Release(&out_b);
    return result;
}

/* a @ b for a (m x k) with few rows and b (k x n), both C-contiguous float64, into out
 * (m x n): each entry summed left to right, ((a0 b0 + a1 b1) + a2 b2) + ..., each product
 * rounded before its sum (-ffp-contract=off), as fixedmath.matmul's numpy path. */
PyObject *small_matmul(PyObject *self, PyObject *args) {
    Py_buffer a_b, b_b, out_b;
    Py_ssize_t m, k, n;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*nnnw*", &a_b, &b_b, &m, &k, &n, &out_b)) return NULL;
    PyObject *result = NULL;
    if (m < 1 || k < 1 || n < 0 || m > 64 || k > 64 || n > ((Py_ssize_t)1 << 34)
            || a_b.len != m * k * 8 || b_b.len != k * n * 8 || out_b.len != m * n * 8
            || !aligned(&a_b, 8) || !aligned(&b_b, 8) || !aligned(&out_b, 8)) {
        PyErr_SetString(PyExc_ValueError, "small_matmul: bad shapes or buffers");
        goto done;
    }
    const double *a = a_b.buf, *b = b_b.buf;
    double *out = out_b.buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < m; i++) {
        double *row = out + i * n;
        const double a0 = a[i * k];
        for (Py_ssize_t p = 0; p < n; p++) row[p] = b[p] * a0;
        for (Py_ssize_t j = 1; j < k; j++) {
            const double aj = a[i * k + j];
            const double *bj = b + j * n;
            for (Py_ssize_t p = 0; p < n; p++) row[p] = row[p] + bj[p] * aj;
        }
    }
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    PyBuffer_Release(&a_b);
    PyBuffer_Release(&b_b);
    PyBuffer_Release(&out_b);
    return result;
}

/* The paper AORI's hot loops (metrics.py), compiled: a millimetre depth image's usable
 * points before the rotation, their cells after it, and the per-step update of the cells
 * seen (integers). */
#include "../_kernels.h"

static int compare_keys(const void *a, const void *b) {
    int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

/* metrics.visible_keys of a uint16 millimetre depth image, before the rotation: the usable
 * pixels of the ``stride`` grid (``usable`` and ``metres`` are the 65 536-entry tables of
 * metrics._mm_tables) as rows [rx z; ry z; z] of ``pts`` (3 * n doubles, one row after
 * another). Returns n. */
PyObject *mm_points(PyObject *self, PyObject *args) {
    Py_buffer depth_b, rx_b, ry_b, metres_b, usable_b, pts_b;
    Py_ssize_t height, width, stride;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nnny*y*y*y*w*", &depth_b, &height, &width, &stride, &rx_b,
                          &ry_b, &metres_b, &usable_b, &pts_b))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t gh = stride > 0 && stride <= MAX_SIDE && height >= 0 && height <= MAX_SIDE
                    ? (height + stride - 1) / stride : 0;
    Py_ssize_t gw = stride > 0 && stride <= MAX_SIDE && width >= 0 && width <= MAX_SIDE
                    ? (width + stride - 1) / stride : 0;
    if (stride < 1 || stride > MAX_SIDE || height < 0 || height > MAX_SIDE || width < 0
            || width > MAX_SIDE || !aligned(&depth_b, 2) || !aligned(&rx_b, 8)
            || !aligned(&ry_b, 8) || !aligned(&metres_b, 8) || !aligned(&pts_b, 8)
            || depth_b.len != height * width * 2
            || rx_b.len != gh * gw * 8 || ry_b.len != rx_b.len || metres_b.len != 65536 * 8
            || usable_b.len != 65536 || pts_b.len < 3 * gh * gw * 8) {
        PyErr_SetString(PyExc_ValueError, "mm_points: bad depth, ray, table or output buffers");
        goto done;
    }
    const uint16_t *depth = depth_b.buf;
    const double *rx = rx_b.buf, *ry = ry_b.buf, *metres = metres_b.buf;
    const unsigned char *usable = usable_b.buf;
    double *pts = pts_b.buf;
    Py_ssize_t n = 0;
    for (Py_ssize_t v = 0; v < gh; v++) {
        const uint16_t *row = depth + v * stride * width;
        for (Py_ssize_t u = 0; u < gw; u++) n += usable[row[u * stride]] != 0;
    }
    Py_ssize_t j = 0;
    for (Py_ssize_t v = 0; v < gh; v++) {
        const uint16_t *row = depth + v * stride * width;
        for (Py_ssize_t u = 0; u < gw; u++) {
            uint16_t mm = row[u * stride];
            if (!usable[mm]) continue;
            Py_ssize_t g = v * gw + u;
            double z = metres[mm];
            pts[j] = rx[g] * z;
            pts[n + j] = ry[g] * z;
            pts[2 * n + j] = z;
            j++;
        }
    }
    result = PyLong_FromSsize_t(n);
done:
    PyBuffer_Release(&depth_b);
    PyBuffer_Release(&rx_b);
    PyBuffer_Release(&ry_b);
    PyBuffer_Release(&metres_b);
    PyBuffer_Release(&usable_b);
    PyBuffer_Release(&pts_b);
    return result;
}

/* floor((v + t) / grid) of each value, as numpy's add, divide and floor compute it (a
 * vectorised pass: each operation is IEEE's own, exact whatever the instruction set). */
FLOOR_PASS
static void floor_cells(const double *v, Py_ssize_t n, double t, double grid, double *out) {
    for (Py_ssize_t i = 0; i < n; i++) out[i] = floor((v[i] + t) / grid);
}

/* Whether every value of ``f`` is within [-limit, limit] (NaN is not), and their least and
 * greatest: one vectorised pass of comparisons and selects (no arithmetic), in doubles. */
FLOOR_PASS
static int cell_box(const double *f, Py_ssize_t n, double limit, double *lo, double *hi) {
    double least = f[0], most = f[0], nan = 0.0;
    for (Py_ssize_t i = 0; i < n; i++) {
        double v = f[i];
        least = v < least ? v : least;
        most = v > most ? v : most;
        nan = v == v ? nan : 1.0;
    }
    *lo = least;
    *hi = most;
    return nan == 0.0 && least >= -limit && most <= limit;
}

/* metrics.visible_keys after the rotation: the cells floor((xy + t) / grid) of the two rows
 * of ``xy`` (numpy's add, divide and floor), as the sorted unique int64 keys
 * (ix << 32) + (iy & 0xFFFFFFFF) in bytes; None when a cell lies beyond 2**31 (numpy's
 * own path then decides, wrapping as it does). */
PyObject *cell_keys(PyObject *self, PyObject *args) {
    Py_buffer xy_b;
    double t0, t1, grid;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*ddd", &xy_b, &t0, &t1, &grid)) return NULL;
    PyObject *result = NULL;
    int64_t *keys = NULL;
    double *fxy = NULL;
    unsigned char *seen = NULL;
    Py_ssize_t n = xy_b.len / (Py_ssize_t)(2 * sizeof(double));
    if (xy_b.len != n * 2 * (Py_ssize_t)sizeof(double) || n < 1 || n > (1 << 28)
            || !aligned(&xy_b, 8)) {
        PyErr_SetString(PyExc_ValueError, "cell_keys: bad point buffer");
        goto done;
    }
    const double *xs = xy_b.buf, *ys = xs + n;
    fxy = malloc((size_t)n * 2 * sizeof(double));
    keys = malloc((size_t)n * sizeof(int64_t));
    if (!fxy || !keys) {
        PyErr_NoMemory();
        goto done;
    }
    const double *fx = fxy, *fy = fxy + n;
    floor_cells(xs, n, t0, grid, fxy);
    floor_cells(ys, n, t1, grid, fxy + n);
    double lo_x, hi_x, lo_y, hi_y;
    if (!cell_box(fx, n, 2147483647.0, &lo_x, &hi_x) || !cell_box(fy, n, 2147483647.0, &lo_y, &hi_y)) {
        result = Py_NewRef(Py_None);
        goto done;
    }
    /* whole numbers within 32 bits: exact as int64 */
    int64_t x0 = (int64_t)lo_x, x1 = (int64_t)hi_x, y0 = (int64_t)lo_y, y1 = (int64_t)hi_y;
    int64_t rows = x1 - x0 + 1, cols = y1 - y0 + 1, dense = 4 * (int64_t)n + 4096;
    Py_ssize_t count = 0;
    if (rows <= dense && cols <= dense && rows * cols <= dense) {  /* mark, read in order */
        seen = calloc((size_t)(rows * cols), 1);
        if (!seen) {
            PyErr_NoMemory();
            goto done;
        }
        for (Py_ssize_t i = 0; i < n; i++)
            seen[((int64_t)fx[i] - x0) * cols + ((int64_t)fy[i] - y0)] = 1;
        /* Keys ascend by ix, then by iy & 0xFFFFFFFF: the cells with iy >= 0 first. */
        int64_t split = y0 < 0 ? (y1 < 0 ? y1 + 1 : 0) : y0;
        for (int64_t ix = x0; ix <= x1; ix++) {
            const unsigned char *row = seen + (ix - x0) * cols;
            for (int64_t iy = split; iy <= y1; iy++)
                if (row[iy - y0]) keys[count++] = (int64_t)((uint64_t)ix << 32) + iy;
            for (int64_t iy = y0; iy < split; iy++)
                if (row[iy - y0])
                    keys[count++] = (int64_t)((uint64_t)ix << 32) + (iy & 0xFFFFFFFF);
        }
    } else {  /* a sparse box: the keys sorted, then each once */
        for (Py_ssize_t i = 0; i < n; i++)
            keys[i] = (int64_t)((uint64_t)(int64_t)fx[i] << 32) + ((int64_t)fy[i] & 0xFFFFFFFF);
        qsort(keys, (size_t)n, sizeof(int64_t), compare_keys);
        for (Py_ssize_t i = 0; i < n; i++)
            if (i == 0 || keys[i] != keys[count - 1]) keys[count++] = keys[i];
    }
    result = PyBytes_FromStringAndSize((const char *)keys, count * (Py_ssize_t)sizeof(int64_t));
done:
    free(fxy);
    free(keys);
    free(seen);
    PyBuffer_Release(&xy_b);
    return result;
}

/* metrics.AoriPaper.update_keys's integer work for step t: ``keys`` (sorted, unique) against
 * the cells seen so far (``known`` sorted with their compact ``slot``s); ``bits`` holds a
 * bit per (cell, earlier step) in rows of ``width`` bytes, ``counts`` the steps that saw each
 * cell. Fills ``out_known``/``out_slot`` with the merged cells (a new cell's slot is the next
 * compact index, in key order), sets this step's bit and count of every cell it sees, and
 * returns (cells new this step, earlier steps sharing at least ``threshold`` of its cells,
 * cells whose count reached ``threshold``). Exact: integers throughout. */
PyObject *aori_step(PyObject *self, PyObject *args) {
    Py_buffer known_b, slot_b, bits_b, counts_b, keys_b, out_known_b, out_slot_b;
    Py_ssize_t width, t, threshold;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*w*nw*y*nnw*w*", &known_b, &slot_b, &bits_b, &width,
                          &counts_b, &keys_b, &t, &threshold, &out_known_b, &out_slot_b))
        return NULL;
    PyObject *result = NULL;
    int64_t *shared = NULL;
    Py_ssize_t n_old = known_b.len / 8, n_keys = keys_b.len / 8;
    Py_ssize_t rows = width > 0 ? bits_b.len / width : 0;
    if (known_b.len % 8 || keys_b.len % 8 || slot_b.len != known_b.len || width < 1
            || bits_b.len < width || bits_b.len % width || counts_b.len / 8 < rows || t < 1
            || (t - 1) / 8 >= width
            || !aligned(&known_b, 8) || !aligned(&slot_b, 8) || !aligned(&counts_b, 8)
            || !aligned(&keys_b, 8) || !aligned(&out_known_b, 8) || !aligned(&out_slot_b, 8)) {
        PyErr_SetString(PyExc_ValueError, "aori_step: bad cell, bit or output buffers");
        goto done;
    }
    const int64_t *known = known_b.buf, *slot = slot_b.buf, *keys = keys_b.buf;
    int64_t *counts = counts_b.buf, *out_known = out_known_b.buf, *out_slot = out_slot_b.buf;
    unsigned char *bits = bits_b.buf;
    /* Pass 1: which keys are known (both lists ascend), and the new ones' count. */
    Py_ssize_t n_new = 0;
    for (Py_ssize_t i = 0, j = 0; i < n_keys; i++) {
        if (i && keys[i] <= keys[i - 1]) {
            PyErr_SetString(PyExc_ValueError, "aori_step: keys must ascend, each once");
            goto done;
        }
        while (j < n_old && known[j] < keys[i]) j++;
        n_new += !(j < n_old && known[j] == keys[i]);
    }
    if (out_known_b.len < (n_old + n_new) * 8 || out_slot_b.len < (n_old + n_new) * 8
            || n_old + n_new > rows) {
        PyErr_SetString(PyExc_ValueError, "aori_step: output or bit rows too short");
        goto done;
    }
    for (Py_ssize_t j = 0; j < n_old; j++)
        if (slot[j] < 0 || slot[j] >= rows) {
            PyErr_SetString(PyExc_ValueError, "aori_step: a slot outside the bit rows");
            goto done;
        }
    /* Pass 2: the earlier steps' overlaps (bits 0 .. t - 2 of each known cell seen now). */
    Py_ssize_t earlier = t - 1, overlapping = 0;
    shared = calloc((size_t)(earlier > 0 ? earlier : 1), sizeof(int64_t));
    if (!shared) {
        PyErr_NoMemory();
        goto done;
    }
    Py_ssize_t byte = (t - 1) / 8;
    unsigned char mask = (unsigned char)(1u << ((t - 1) % 8));
    Py_ssize_t fresh = n_old, reached = 0, at = 0;
    for (Py_ssize_t i = 0, j = 0; i < n_keys; i++) {  /* pass 3 too: merge, set, count */
        while (j < n_old && known[j] < keys[i]) {
            out_known[at] = known[j];
            out_slot[at++] = slot[j++];
        }
        int64_t cell;
        if (j < n_old && known[j] == keys[i]) {
            cell = slot[j];
            const unsigned char *row = bits + cell * width;
            for (Py_ssize_t s = 0; s < earlier; s++) shared[s] += (row[s / 8] >> (s % 8)) & 1;
            out_known[at] = known[j];
            out_slot[at++] = slot[j++];
        } else {
            cell = fresh++;
            out_known[at] = keys[i];
            out_slot[at++] = cell;
        }
        bits[cell * width + byte] |= mask;
        counts[cell] += 1;
        reached += counts[cell] == threshold;
        if (i == n_keys - 1)
            while (j < n_old) {
                out_known[at] = known[j];
                out_slot[at++] = slot[j++];
            }
    }
    if (n_keys == 0)
        for (Py_ssize_t j = 0; j < n_old; j++) {
            out_known[j] = known[j];
            out_slot[j] = slot[j];
        }
    for (Py_ssize_t s = 0; s < earlier; s++) overlapping += shared[s] >= threshold;
    result = Py_BuildValue("(nnn)", n_new, overlapping, reached);
done:
    free(shared);
    PyBuffer_Release(&known_b);
    PyBuffer_Release(&slot_b);
    PyBuffer_Release(&bits_b);
    PyBuffer_Release(&counts_b);
    PyBuffer_Release(&keys_b);
    PyBuffer_Release(&out_known_b);
    PyBuffer_Release(&out_slot_b);
    return result;
}
